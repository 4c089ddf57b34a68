"""Shared pieces of the benchmark: configuration, machine record, data sets, scoring, writers.

Nothing here prints.  The CLI (``cli/bench.py``) passes a ``progress(msg)`` callable.

Protocol (the defaults of :class:`BenchConfig`):

- prior: the shipped default prior (fitted on CMU subjects 01, 35, 49) or ``prior``;
- tuning subject: CMU subject 03 (λ, D and the robust scale were tuned on it by the
  triangulation work; the λ sweep of this bench also picks single-hop λ on it);
- held-out: ``131_01.bvh`` (BVH, ``--units cmu``), never used for any choice;
- rigs: Human3.6M S9 (main) and S11 (second rig), noise presets clean / typical / hard;
- joint conventions (:mod:`ppp_toolkit.conventions`): every table uses the mocap joints
  (``mocap``, the identity); each further convention of ``conventions`` (default
  ``openpose``: detector-style hips, pelvis, shoulders, neck) adds a rig S9 / ``typical``
  plan to table 1 and ``typical`` rows to table 4, simulated and scored against that
  convention's ground truth;
- statistics: mean ± half-width of the 95 % Student-t interval over seeds.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import shlex
import subprocess
import sys
import time
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from .. import __version__
from ..errors import InputError
from ..io.atomic import atomic_write_text

#: parts of the bench (``--only``)
PARTS = ("tables", "peers", "speed")
#: the reference joint convention (identity): every table runs on it
REF_CONVENTION = "mocap"
#: R grid of the PPP@R curves (table 6)
R_GRID = tuple(round(0.1 + 0.05 * i, 2) for i in range(9))
H36M_JSON = Path("cameras") / "h36m-camera-parameters.json"


# ----------------------------------------------------------------------------- config
@dataclass
class BenchConfig:
    """Every knob of ``ppp bench`` (written into every report)."""

    out: Path = Path("reports")
    data: Path | None = None
    prior: Path | None = None
    quick: bool = False
    only: tuple = PARTS
    seeds: tuple = (0, 1, 2)
    noises: tuple = ("clean", "typical", "hard")
    rigs: tuple = ("S9", "S11")
    conventions: tuple = ("mocap", "openpose")  # joint conventions (built-in names or JSON paths); module doc
    s03_fps: float = 30.0  # import rate of the tuning subject (the prior's rate)
    b131_fps: float = 120.0  # held-out BVH at its native rate: all 994 frames
    max_frames: int | None = None  # cap on evaluation frames per set (quick mode)
    lambda_grid: tuple = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0)
    dims_grid: tuple = (51, 35, 30, 25, 20, 15, 10)
    optim_frames: int = 100  # aniposelib optim_points: contiguous frames per seed
    optim_plan: tuple = (("b131", "typical"), ("b131", "hard"), ("s03", "typical"))  # (set, noise) with optim_points
    floor_frames: int = 10_000  # frames of the np.linalg.solve floor
    speed_frames: int = 100_000  # frames of the speed table (tiled real frames)
    scaling_sizes: tuple = (10_000, 100_000, 1_000_000)
    repeats: int = 3  # timing: median of this many runs
    big_repeats: int = 1  # timing runs at sizes >= 1M frames
    scaling_budget_s: float = 240.0  # skip a scaling point predicted to take longer (0 = never skip)
    peer_max_frames: int = 100_000  # aniposelib triangulate is scaled up to this size only (a peer, not the toolkit)
    command: str = ""

    @classmethod
    def quick_preset(cls, **kw) -> "BenchConfig":
        base = dict(
            quick=True,
            seeds=(0, 1),
            max_frames=200,
            lambda_grid=(0.0, 0.1, 1.0),
            dims_grid=(51, 25, 10),
            optim_frames=30,
            floor_frames=2000,
            speed_frames=5000,
            scaling_sizes=(2_000, 10_000),
            repeats=1,
            scaling_budget_s=60.0,
            rigs=("S9", "S11"),
        )
        base.update({k: v for k, v in kw.items() if v is not None})
        return cls(**base)

    def validate(self) -> "BenchConfig":
        bad = [p for p in self.only if p not in PARTS]
        if bad or not self.only:
            raise InputError(
                f"--only: expected a comma-separated subset of {','.join(PARTS)}, got '{','.join(self.only)}'"
            )
        if not self.seeds:
            raise InputError("--seeds: give at least one seed")
        for n in self.noises:
            if n not in ("clean", "typical", "hard"):
                raise InputError(f"noise preset '{n}': expected clean, typical or hard")
        if self.max_frames is not None and self.max_frames < 20:
            raise InputError(f"--max-frames: expected >= 20 frames, got {self.max_frames}")
        if self.optim_frames < 10:
            raise InputError(f"optim_frames: expected >= 10, got {self.optim_frames}")
        if any(s < 100 for s in self.scaling_sizes):
            raise InputError(f"scaling sizes: expected >= 100 frames each, got {list(self.scaling_sizes)}")
        if self.repeats < 1:
            raise InputError(f"--repeats: expected >= 1, got {self.repeats}")
        if not self.conventions:
            raise InputError("--conventions: give at least one joint convention (e.g. mocap,openpose)")
        from ..conventions import load_convention

        for c in self.conventions:
            load_convention(c)  # InputError for an unknown name / a bad file
        return self

    def extra_conventions(self) -> tuple:
        """The conventions other than the reference ``mocap`` one (as given: names or paths)."""
        return tuple(c for c in dict.fromkeys(self.conventions) if str(c) != REF_CONVENTION)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("out", "data", "prior"):
            d[k] = None if d[k] is None else str(d[k])
        return d


# ----------------------------------------------------------------------------- statistics
def t_interval(values, level: float = 0.95) -> dict:
    """Mean and half-width of the Student-t confidence interval of ``values`` (NaN dropped).

    Returns ``{"mean", "half", "n", "values"}``; ``half`` is NaN for n < 2 and 0 when all
    values are equal.
    """
    from scipy import stats

    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    n = len(v)
    if n == 0:
        return {"mean": None, "half": None, "n": 0, "values": []}
    m = float(v.mean())
    if n < 2:
        half = None
    else:
        s = float(v.std(ddof=1))
        half = float(stats.t.ppf(0.5 + level / 2, n - 1) * s / np.sqrt(n)) if s > 0 else 0.0
    return {"mean": m, "half": half, "n": n, "values": [float(x) for x in v]}


def fmt_ci(ci: dict | None, scale: float = 1.0, digits: int = 1) -> str:
    """``"12.3 ± 0.4"`` (``"12.3"`` when n = 1, ``"–"`` when missing)."""
    if not ci or ci.get("mean") is None:
        return "–"
    m = ci["mean"] * scale
    if ci.get("half") is None:
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} ± {ci['half'] * scale:.{digits}f}"


# ----------------------------------------------------------------------------- machine
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
        return r.stdout.strip() if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    """nproc, CPU model, memory, load, versions and the date: the record every report carries."""
    root = Path(__file__).resolve().parents[2]
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        affinity = os.cpu_count()
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    commit = _git(["rev-parse", "--short", "HEAD"], root)
    dirty = _git(["status", "--porcelain", "--untracked-files=no"], root)
    import scipy

    return {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "nproc": affinity,
        "cpu_model": cpu_model(),
        "memory_gib": mem,
        "loadavg": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "toolkit_version": __version__,
        "git_commit": commit,
        "git_dirty": bool(dirty) if dirty is not None else None,
    }


def default_data_dir() -> Path | None:
    """``$PPP_DATA``, else ``../shared/data`` next to the working folder or the repository."""
    env = os.environ.get("PPP_DATA")
    if env:
        return Path(env)
    for base in (Path.cwd(), Path(__file__).resolve().parents[2]):
        p = (base.parent / "shared" / "data").resolve()
        if (p / "README.md").exists():
            return p
    return None


def default_command(argv=None) -> str:
    return shlex.join(["ppp"] + list(sys.argv[1:] if argv is None else argv))


# ----------------------------------------------------------------------------- data
@dataclass
class EvalSet:
    """One evaluation set: ground-truth poses and where they came from."""

    key: str  # "s03" | "b131"
    label: str  # "CMU 03"
    role: str  # "tuning" | "held out"
    poses: object  # Poses
    files: list
    note: str = ""

    @property
    def n_frames(self) -> int:
        return self.poses.n_frames


def load_eval_sets(data: Path, cfg: BenchConfig) -> dict[str, EvalSet]:
    from ..io.mocap import import_mocap

    s03_dir = data / "cmu-asfamc" / "03"
    b131 = data / "cmu-bvh" / "131_01.bvh"
    for p in (s03_dir, b131, data / H36M_JSON):
        if not p.exists():
            raise InputError(f"bench data: {p} not found (expected the real data folder; pass --data or set PPP_DATA)")
    sets = {}
    p03 = import_mocap([s03_dir], fps=cfg.s03_fps)
    p131 = import_mocap([b131], fps=cfg.b131_fps, units="cmu")
    for key, label, role, poses, files, note in (
        (
            "s03",
            "CMU 03",
            "tuning",
            p03,
            sorted(s03_dir.iterdir()),
            f"ASF/AMC, 4 trials, imported at {cfg.s03_fps:g} fps",
        ),
        ("b131", "CMU 131 (BVH)", "held out", p131, [b131], f"BVH --units cmu, imported at {cfg.b131_fps:g} fps"),
    ):
        if cfg.max_frames is not None and poses.n_frames > cfg.max_frames:
            idx = np.unique(np.linspace(0, poses.n_frames - 1, cfg.max_frames).astype(int))
            rate = poses.fps * (len(idx) - 1) / (poses.n_frames - 1)  # the rows' mean rate: time stays time
            poses = replace(poses.select(idx), fps=rate)
            note += f", subsampled to {len(idx)} frames (--max-frames; {rate:.3g} rows/s)"
        sets[key] = EvalSet(key, label, role, poses, [str(f) for f in files], note)
    return sets


def load_rigs(data: Path, names) -> dict:
    from ..io.calibration import read_h36m_json

    return {n: read_h36m_json(data / H36M_JSON, n) for n in names}


def select_views(pred, views):
    """The same 2D inputs restricted to the cameras ``views`` (a copy, arrays sliced)."""
    v = list(views)
    extra = {
        k: (a[:, v] if isinstance(a, np.ndarray) and a.ndim >= 2 and a.shape[1] == pred.keypoints2d.shape[1] else a)
        for k, a in pred.extra.items()
    }
    return replace(
        pred,
        keypoints2d=pred.keypoints2d[:, v],
        confidence=pred.confidence[:, v],
        rig=pred.rig.select(v),
        keypoints2d_gt=None if pred.keypoints2d_gt is None else pred.keypoints2d_gt[:, v],
        extra=extra,
        meta={**pred.meta, "views": v},
    )


def tile_frames(a: np.ndarray, n: int) -> np.ndarray:
    """``a`` repeated along axis 0 and cut to ``n`` rows."""
    rep = -(-n // len(a))
    return np.concatenate([a] * rep, axis=0)[:n] if rep > 1 else a[:n].copy()


# ----------------------------------------------------------------------------- the run context
class Context:
    """Data, rigs, prior and caches shared by every part of one bench run."""

    def __init__(self, cfg: BenchConfig, progress: Callable[[str], None] | None = None):
        from ..priors.bundle import load_prior
        from ..priors.plausibility import PlausibilityPrior

        self.cfg = cfg
        self.progress = progress or (lambda msg: None)
        data = cfg.data or default_data_dir()
        if data is None or not Path(data).exists():
            raise InputError(
                "bench: the real data folder was not found; pass --data PATH or set PPP_DATA "
                "(it must hold cmu-asfamc/03, cmu-bvh/131_01.bvh and cameras/h36m-camera-parameters.json)"
            )
        self.data = Path(data).resolve()
        self.machine = machine_info()
        self.t0 = time.perf_counter()
        self.progress("loading data, rigs and prior")
        self.sets = load_eval_sets(self.data, cfg)
        self.rigs = load_rigs(self.data, cfg.rigs)
        self.prior = load_prior(cfg.prior)
        try:
            self.plaus = PlausibilityPrior.from_bundle(self.prior)
        except Exception as e:  # noqa: BLE001 - a prior without angles: PPP columns are left out
            self.plaus = None
            self.plaus_error = str(e)
        from ..conventions import load_convention

        #: label (the convention's name) -> Convention; the reference one first
        self.conventions = {REF_CONVENTION: load_convention(REF_CONVENTION)}
        for c in cfg.extra_conventions():
            conv = load_convention(c)
            if conv.name in self.conventions:
                raise InputError(f"--conventions: two conventions are named '{conv.name}'")
            self.conventions[conv.name] = conv
        self._sim: dict = {}
        self.notes: list[str] = []

    @property
    def extra_conventions(self) -> list[str]:
        """Labels of the conventions other than ``mocap`` (extra table 1 plan / table 4 rows)."""
        return [c for c in self.conventions if c != REF_CONVENTION]

    # -------------------------------------------------------------- simulation (cached)
    def preds(self, set_key: str, rig: str, noise: str, seed: int, convention: str = REF_CONVENTION):
        """Simulated 2D inputs (cached); ``convention``: a label of :attr:`conventions` (the
        predictions' 2D points and ``joints3d_gt`` follow it)."""
        from ..simulate import simulate_predictions

        if convention not in self.conventions:
            raise InputError(
                f"bench: convention '{convention}' is not one of this run's ({', '.join(self.conventions)})"
            )
        k = (set_key, rig, noise, int(seed), convention)
        if k not in self._sim:
            self._sim[k] = simulate_predictions(
                self.sets[set_key].poses, self.rigs[rig], noise, seed=int(seed), convention=self.conventions[convention]
            )
        return self._sim[k]

    # -------------------------------------------------------------- scoring
    def score(self, poses: np.ndarray, pred, R=(0.2,), by_action: bool = False) -> dict:
        """MPJPE, PA-MPJPE, median joint error (mm), PPP@R (GT bone reference), NaN share;
        per action on request."""
        from ..metrics.report import Params, evaluate, summarize

        params = Params(R=tuple(R), by="action")
        fm = evaluate(
            poses,
            pred.skeleton,
            gt=pred.joints3d_gt,
            prior=self.plaus,
            params=params,
            subject=pred.subject,
            action=pred.action,
        )
        rep = summarize(fm)
        o = rep.overall
        n = max(int(o["n_frames"]), 1) * pred.skeleton.n_joints
        fin = np.isfinite(fm.err)
        out = {
            "mpjpe": o["mpjpe"],
            "pa_mpjpe": o["pa_mpjpe"],
            "nan_joints": o["n_joints_nan"] / n,
            "median_err": float(np.median(fm.err[fin])) if fin.any() else None,
        }
        if self.plaus is not None:
            for r in R:
                out[f"ppp@{r:g}"] = o[f"ppp@{r:g}"]
        if by_action:
            out["actions"] = {g["group"]: g["mpjpe"] for g in rep.groups if g["group"] != "COMBINED"}
        return out

    def inputs_record(self) -> dict:
        """The data used: files with SHA-256, frames per set, rigs, prior identity."""
        from ..io.store import file_sha256

        sets = {}
        for k, s in self.sets.items():
            sets[k] = {
                "label": s.label,
                "role": s.role,
                "frames": s.n_frames,
                "note": s.note,
                "actions": sorted(set(map(str, s.poses.labels("action")))),
                "files": [{"path": f, "sha256": file_sha256(f)} for f in s.files],
            }
        cam = self.data / H36M_JSON
        return {
            "data_dir": str(self.data),
            "sets": sets,
            "rigs": {"file": str(cam), "sha256": file_sha256(cam), "subjects": list(self.rigs)},
            "conventions": {k: {"source": c.source, "identity": c.is_identity} for k, c in self.conventions.items()},
            "prior": self.prior.identity(),
            "prior_lambdas": {str(k): v for k, v in self.prior.lambdas.items()},
            "prior_dims": {str(k): v for k, v in self.prior.dims.items()},
        }


# ----------------------------------------------------------------------------- writers
def header_md(title: str, ctx: Context, extra: list[str] | None = None) -> str:
    m = ctx.machine
    lines = [
        f"# {title}",
        "",
        f"- command: `{ctx.cfg.command or 'ppp bench'}`",
        f"- toolkit: ppp_toolkit {m['toolkit_version']} (git {m['git_commit'] or '?'}{', uncommitted changes' if m['git_dirty'] else ''}), "
        f"python {m['python']}, numpy {m['numpy']}",
        f"- machine: {m['nproc']} CPU(s) ({m['cpu_model']}), {m['memory_gib']} GiB RAM, "
        f"load average at start {m['loadavg']}; date {m['date']}",
        f"- data: `{ctx.data}`: "
        + "; ".join(f"{s.label} ({s.role}, {s.n_frames} frames, {s.note})" for s in ctx.sets.values())
        + f"; rigs Human3.6M {', '.join(ctx.rigs)} from `{H36M_JSON}`",
        "- joint conventions: `mocap` (mocap joint centres; every table)"
        + "".join(
            f", `{k}` ({c.source}; extra plans, see the tables)"
            for k, c in ctx.conventions.items()
            if k != REF_CONVENTION
        ),
        f"- prior: `{ctx.prior.path or '<memory>'}` ({ctx.prior.n_train_frames} training frames, "
        f"hops {ctx.prior.hops}, default D {dict(ctx.prior.dims)}, default λ {dict(ctx.prior.lambdas)})",
    ]
    if ctx.cfg.quick:
        lines.append("- **quick mode** (`--quick`): few frames and seeds; a smoke test, not a result")
    lines += extra or []
    return "\n".join(lines) + "\n"


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating,)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, float):
        return None if not np.isfinite(o) else o
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, Path):
        return str(o)
    return o


def write_report(out: Path, stem: str, md: str, payload: dict, ctx: Context) -> list[Path]:
    """Write ``<stem>.md`` and ``<stem>.json`` (atomic) with the run record."""
    out.mkdir(parents=True, exist_ok=True)
    rec = {
        "format": "ppp-bench",
        "format_version": 1,
        "part": stem,
        "command": ctx.cfg.command,
        "machine": ctx.machine,
        "machine_end": {"loadavg": [round(x, 2) for x in os.getloadavg()]},
        "config": ctx.cfg.to_dict(),
        "inputs": ctx.inputs_record(),
        **payload,
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        text = json.dumps(_jsonable(rec), indent=1, allow_nan=False)
    atomic_write_text(out / f"{stem}.json", text + "\n")
    atomic_write_text(out / f"{stem}.md", md)
    return [out / f"{stem}.md", out / f"{stem}.json"]


def md_table(header: list[str], rows: list[list], align: str | None = None) -> str:
    al = align or ("l" + "r" * (len(header) - 1))
    sep = ["---" if a == "l" else "---:" for a in al]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    for r in rows:
        lines.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(lines) + "\n"


__all__ = [
    "BenchConfig",
    "Context",
    "EvalSet",
    "PARTS",
    "R_GRID",
    "REF_CONVENTION",
    "t_interval",
    "fmt_ci",
    "machine_info",
    "write_report",
    "md_table",
    "header_md",
    "select_views",
    "tile_frames",
    "default_data_dir",
]
