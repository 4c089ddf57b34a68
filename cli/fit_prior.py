"""``ppp fit-prior``: poses files -> a prior bundle (PCA/KCS per hop and further sections)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import (
    ENGINE_FLAGS,
    EngineOption,
    SchedulerOption,
    WorkersOption,
    console,
    engine_from_options,
    guard,
    parse_float_list,
    parse_int_list,
)


def fit_prior(
    poses: Annotated[
        list[Path], typer.Argument(help="One or more poses files (.npz/.h5, mm), e.g. from `ppp import-mocap`.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output prior bundle (.h5).")],
    hops: Annotated[str, typer.Option("--hops", help="KCS hops to fit, comma-separated.")] = "0,1,2",
    dims: Annotated[
        Optional[str],
        typer.Option(
            "--dims",
            help="Default number of PCA components per hop (one per hop), e.g. 25,20,8 (default: the fewest explaining 99.65 / 96.5 / 87 % of hop 0 / 1 / 2's variance, the shares the shipped prior was tuned at).",
        ),
    ] = None,
    lambdas: Annotated[
        Optional[str],
        typer.Option(
            "--lambdas",
            help="Default weights per hop of holistic triangulation (default 0.3,0,0.03: tuned for the shipped prior, dimensionless).",
        ),
    ] = None,
    skeleton: Annotated[
        str, typer.Option("--skeleton", help="Skeleton of the prior: built-in name or JSON file.")
    ] = "h36m17",
    mirror: Annotated[
        bool, typer.Option("--mirror/--no-mirror", help="Add the left/right mirror image of every training frame.")
    ] = True,
    up: Annotated[str, typer.Option("--up", help="World up axis of the poses: x, y, z, -x, -y, -z.")] = "z",
    chunk_size: Annotated[
        int, typer.Option("--chunk-size", min=1, help="Frames per streamed chunk (one task of --engine dask).")
    ] = 8192,
    engine: EngineOption = "local",
    scheduler: SchedulerOption = None,
    workers: WorkersOption = None,
):
    """Fit the anatomy prior (PCA of KCS hop features in the canonical body frame).

    .h5 poses files are read a chunk at a time (bounded memory); the chunks' moment sums combine
    exactly, so --engine dask gives the same bundle, bit for bit."""
    with guard(ENGINE_FLAGS):
        import time

        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        from ppp_toolkit.errors import InputError
        from ppp_toolkit.io.paths import check_input_files, check_outputs
        from ppp_toolkit.io.store import provenance
        from ppp_toolkit.prior_files import fit_prior_files
        from ppp_toolkit.priors.fit import up_vector, validate_hop_params
        from ppp_toolkit.skeleton import load_skeleton

        if out.suffix.lower() not in (".h5", ".hdf5"):
            raise InputError(f"{out}: a prior bundle is an .h5 file; got suffix '{out.suffix}'")
        check_input_files({"poses": poses})
        check_outputs({"out": out}, poses)
        for p in poses:
            if not p.is_file():
                raise InputError(f"{p}: no such poses file")
        sk = load_skeleton(skeleton)
        hop_list = parse_int_list(hops, "--hops") or []
        dim_list = parse_int_list(dims, "--dims")
        lam_list = parse_float_list(lambdas, "--lambdas")
        params = {
            "skeleton": sk.name,
            "hops": hop_list,
            "dims": dim_list,
            "lambdas": lam_list,
            "mirror": mirror,
            "up": up,
            "chunk_size": chunk_size,
        }
        # validate every option before reading (no output on bad input)
        validate_hop_params(hop_list, dim_list, lam_list, sk)
        up_vector(up)
        with Progress(
            TextColumn("fitting prior"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("frames, {task.fields[fps]} frames/s, ETA"),
            TimeRemainingColumn(),
            console=console,
            transient=True,
        ) as bar:
            task = bar.add_task("fit", total=None, fps="-")
            t0 = time.perf_counter()

            def on_progress(done, total):
                rate = done / max(time.perf_counter() - t0, 1e-9)
                bar.update(task, completed=done, total=total, fps=f"{rate:,.0f}")

            with engine_from_options(engine, scheduler, workers) as eng:
                bundle = fit_prior_files(
                    poses,
                    sk,
                    hop_list,
                    dim_list,
                    lam_list,
                    mirror,
                    up,
                    chunk_size=chunk_size,
                    engine=eng,
                    progress=on_progress,
                    provenance=provenance(inputs=poses, params=params),
                    accumulator_params=params,
                )
        bundle.save(out)
        _summary(bundle, out)


def _summary(bundle, out):
    import numpy as np
    from rich.table import Table

    t = Table(
        title=f"ppp fit-prior -> {out} ({bundle.n_train_frames} training frames"
        + (", mirrored x2" if bundle.params.get("mirror") else "")
        + ")"
    )
    for col in ("hop", "features 3K", "D (default)", "explained @ D", "lambda"):
        t.add_column(col, justify="right")
    for s in bundle.hops:
        h = bundle.pca[s]
        D = bundle.dims[s]
        t.add_row(
            str(s),
            str(h.components.shape[1]),
            str(D),
            f"{100 * float(np.sum(h.explained_variance_ratio[:D])):.2f} %",
            f"{bundle.lambdas[s]:g}",
        )
    console.print(t)
    if bundle.params.get("n_dropped_frames"):
        console.print(f"dropped {bundle.params['n_dropped_frames']} frame(s) with missing joints")
    if bundle.sections:
        console.print("sections: " + ", ".join(sorted(bundle.sections)))
