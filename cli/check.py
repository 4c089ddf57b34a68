"""``ppp check``: CI thresholds on a score report (exit 0 all pass, 3 any fails, 1 bad input).

One option per metric of the registry that has a ``flag`` (``ppp_toolkit.metrics.registry``),
plus ``--max FIELD=V`` / ``--min FIELD=V`` for any report field.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Annotated, Optional

import typer

from ppp_toolkit.metrics.registry import check_metrics

from .common import console, guard
from .score import flags

#: library parameter -> flag (for messages naming parameters; ``gt``/``preds2d`` are ``ppp score``'s)
FLAGS = {"gt": "--gt", "preds2d": "--preds2d", "example": "--max-mpjpe 25 --min-ppp 0.2=0.8"}


def _pairs(values, what):
    """'R=V' strings -> (R, V) floats."""
    from ppp_toolkit.errors import InputError

    out = []
    for s in values or []:
        if "=" not in s:
            raise InputError(f"{what}: expected R=VALUE like 0.2=0.8, got '{s}'")
        a, b = s.split("=", 1)
        try:
            out.append((float(a), float(b)))
        except ValueError:
            raise InputError(f"{what}: expected numbers in R=VALUE, got '{s}'") from None
    return out


def _named(values, what):
    """'FIELD=V' strings -> (field, V)."""
    from ppp_toolkit.errors import InputError

    out = []
    for s in values or []:
        if "=" not in s:
            raise InputError(f"{what}: expected FIELD=VALUE like mpjpe=25, got '{s}'")
        a, b = s.rsplit("=", 1)
        try:
            out.append((a.strip(), float(b)))
        except ValueError:
            raise InputError(f"{what}: expected a number after '=', got '{s}'") from None
    return out


def _share(flag: str, v: float) -> None:
    """A share threshold above 1 is a percentage typed by mistake (the report stores shares)."""
    from ppp_toolkit.errors import InputError

    if v > 1:
        raise InputError(
            f"{flag}: {v:g} is not a share in 0..1 (the report stores shares); did you mean {v / 100:.2f}?"
        )
    if v < 0:
        raise InputError(f"{flag}: a share in 0..1, got {v:g}")


def _param(m) -> str:
    return m.flag.lstrip("-").replace("-", "_")


def _help(m) -> str:
    sym = "<=" if m.op == "max" else ">="
    unit = "0..1" if m.percent else m.unit
    if m.per_r:
        return f"R=VALUE: {m.title} ({unit}) must be {sym} VALUE, e.g. 0.2=0.80; repeatable."
    return f"{m.title}" + ("" if m.integer else f" ({unit})") + f" must be {sym} this."


def check(report: Path, max_field=None, min_field=None, **limits):
    """Check a score report against CI thresholds; exit 3 when any threshold fails."""
    with guard(), flags(FLAGS):
        from rich.table import Table

        from ppp_toolkit.errors import CheckFailed
        from ppp_toolkit.io.paths import check_input_files
        from ppp_toolkit.metrics.board import failure_message, thresholds
        from ppp_toolkit.metrics.workflow import check_file

        check_input_files({"report": report})

        given = {}
        for m in check_metrics():
            v = limits.get(_param(m))
            if v is not None:
                given[m.key] = _pairs(v, m.flag) if m.per_r else v
                if m.percent:
                    for x in [b for _, b in given[m.key]] if m.per_r else [v]:
                        _share(m.flag, x)
        from ppp_toolkit.metrics.registry import percent_field

        for flag, pairs in (("--max", _named(max_field, "--max")), ("--min", _named(min_field, "--min"))):
            for field, x in pairs:
                if percent_field(field):
                    _share(f"{flag} {field}", x)
        th = thresholds(given, _named(max_field, "--max"), _named(min_field, "--min"))
        results = check_file(report, th)
        t = Table(title=f"ppp check — {report}")
        for c in ("threshold", "value", "result"):
            t.add_column(c, justify="right" if c == "value" else "left")
        for r in results:
            val = "n/a" if r.value is None else (f"{r.value:.4g}")
            t.add_row(r.threshold.describe(), val, "[green]pass[/]" if r.passed else "[red]FAIL[/]")
        console.print(t)
        msg = failure_message(results)
        if msg:
            raise CheckFailed(msg)
        console.print(f"all {len(results)} threshold(s) hold", highlight=False)


def _signature() -> inspect.Signature:
    """``check``'s options, one per flagged registry metric (Typer reads this signature)."""
    P = inspect.Parameter
    params = [
        P(
            "report",
            P.POSITIONAL_OR_KEYWORD,
            annotation=Annotated[Path, typer.Argument(help="Report JSON written by `ppp score --json`.")],
        )
    ]
    for m in check_metrics():
        typ = Optional[list[str]] if m.per_r else Optional[int] if m.integer else Optional[float]
        params.append(
            P(_param(m), P.KEYWORD_ONLY, default=None, annotation=Annotated[typ, typer.Option(m.flag, help=_help(m))])
        )
    for name, flag, sym in (("max_field", "--max", "<="), ("min_field", "--min", ">=")):
        params.append(
            P(
                name,
                P.KEYWORD_ONLY,
                default=None,
                annotation=Annotated[
                    Optional[list[str]],
                    typer.Option(flag, help=f"FIELD=VALUE: any report field must be {sym} VALUE; repeatable."),
                ],
            )
        )
    return inspect.Signature(params)


check.__signature__ = _signature()  # type: ignore[attr-defined]
