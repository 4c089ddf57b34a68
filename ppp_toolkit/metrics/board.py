"""CI checks and leaderboards over score reports (parsed JSON, :mod:`.schema`).

Both read the metric registry (:mod:`.registry`): a metric's better direction gives the
check op and the sort direction, its ``flag`` the ``ppp check`` option, ``board`` its
leaderboard column, ``percent`` how it is shown.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from dataclasses import dataclass

from ..errors import InputError
from .params import fmt_r, param_error
from .registry import (
    METRICS,
    NEED_INPUT,
    board_metrics,
    check_metrics,
    expand,
    find,
    get,
    percent_families,
    percent_field,
)

#: fields where lower is better (sorting ascending; ``ppp check`` op ``max``)
LOWER_IS_BETTER = tuple(m.key for m in METRICS if m.lower_is_better)
#: leaderboard columns before and after the metric columns
BOARD_HEAD = ("rank", "report", "method")
BOARD_TAIL = ("bone_reference", "prior_sha256", "params_sha256", "pred_sha256", "gt_sha256", "version", "time")
#: text columns sorted ascending
_ASCENDING_TEXT = ("report", "method", "time", "version")


# ----------------------------------------------------------------------------- CI checks
@dataclass
class Threshold:
    """``value(field) <= limit`` (op 'max') or ``>= limit`` (op 'min') on the report's overall values."""

    field: str
    op: str
    limit: float

    def describe(self) -> str:
        return f"{self.field} {'<=' if self.op == 'max' else '>='} {self.limit:g}"


@dataclass
class CheckResult:
    threshold: Threshold
    value: float | None
    passed: bool


def thresholds(limits: dict | None = None, maxima=(), minima=()) -> list[Threshold]:
    """Thresholds in the check table's order.

    Args:
        limits: ``{metric key: limit}`` for the metrics with a ``ppp check`` flag (the
            registry's op: max for errors and counts, min for shares); a ``per_r`` metric takes
            ``[(R, limit), ...]``.  An unknown key lists the metrics.
        maxima, minima: ``[(field, limit), ...]`` on any report field.
    """
    limits = {k: v for k, v in (limits or {}).items() if v is not None}
    for k in limits:
        if not get(k).flag:
            raise InputError(f"metric '{k}' has no check limit; give it as a field=limit maximum or minimum")
    th = []
    for m in check_metrics():
        v = limits.get(m.key)
        if v is None:
            continue
        if m.per_r:
            th += [Threshold(f"{m.key}@{r:g}", m.op, x) for r, x in v]
        else:
            th.append(Threshold(m.key, m.op, float(v)))
    th += [Threshold(f, "max", v) for f, v in maxima]
    th += [Threshold(f, "min", v) for f, v in minima]
    return th


def resolve_field(report: dict, name: str, source: str = "<report>") -> str:
    """The report field a threshold name refers to (``pck`` -> ``pck@150``, ``ppp@0.20`` -> ``ppp@0.2``)."""
    fields = list(report.get("fields", [])) + [k for k in report["overall"] if k not in report.get("fields", [])]
    if name in fields:
        return name
    if "@" in name:
        base, r = name.split("@", 1)
        try:
            want = fmt_r(float(r))
        except ValueError:
            raise InputError(f"threshold field '{name}': '{r}' is not a number") from None
        cand = f"{base}@{want}"
        if cand in fields:
            return cand
        have = [f.split("@")[1] for f in fields if f.startswith(base + "@")]
        raise InputError(
            f"{source}: has no '{cand}'"
            + (
                f" (scored at {base}@ {', '.join(have)}; re-run ppp score with it)"
                if have
                else f"; fields: {', '.join(fields)}"
            )
        )
    pref = [f for f in fields if f.startswith(name + "@")]
    if len(pref) == 1:
        return pref[0]
    m = find(name)
    need = NEED_INPUT.get(m.needs) if m is not None else None
    raise param_error(
        "{s}: has no field '{n}'" + (" (score with {p:%s})" % need if need else "") + "; fields: {f}",
        s=source,
        n=name,
        f=", ".join(fields),
    )


def check_thresholds(report: dict, thresholds: list[Threshold], source: str = "<report>") -> list[CheckResult]:
    """Evaluate every threshold against ``report['overall']``; a null value fails."""
    if not thresholds:
        raise param_error("no thresholds given (e.g. {p:example})", names={"example": "mpjpe <= 25, ppp@0.2 >= 0.8"})
    out = []
    for t in thresholds:
        if t.op not in ("max", "min"):
            raise InputError(f"threshold op must be 'max' or 'min', got '{t.op}'")
        if not math.isfinite(float(t.limit)):
            raise InputError(f"threshold {t.field}: limit must be a finite number, got {t.limit}")
        f = resolve_field(report, t.field, source)
        v = report["overall"].get(f)
        t = Threshold(f, t.op, float(t.limit))
        if v is None:
            out.append(CheckResult(t, None, False))
            continue
        v = float(v)
        out.append(CheckResult(t, v, v <= t.limit if t.op == "max" else v >= t.limit))
    return out


def failure_message(results: list[CheckResult]) -> str | None:
    """One line naming every failed threshold, or None when all hold."""
    failed = [r for r in results if not r.passed]
    if not failed:
        return None
    return f"{len(failed)} of {len(results)} threshold(s) failed: " + ", ".join(
        f"{r.threshold.describe()} (got {'n/a' if r.value is None else f'{r.value:.4g}'})" for r in failed
    )


# ----------------------------------------------------------------------------- leaderboard
def _sha(d) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def _comparable_params(rep: dict) -> dict:
    p = dict(rep.get("params", {}))
    p.pop("by", None)
    p.pop("R", None)  # different R lists are fine: the board has a column per R
    return p


def board_columns(Rs) -> list[str]:
    """Leaderboard columns: :data:`BOARD_HEAD`, the board metrics (one ``key@R`` per R), :data:`BOARD_TAIL`."""
    return (
        list(BOARD_HEAD)
        + [m.field(None, r) if m.per_r else m.key for m, r in expand(board_metrics(), Rs)]
        + list(BOARD_TAIL)
    )


def _board_value(m, col, ov):
    if m.suffix is not None:  # pck -> the report's pck@T
        f = [k for k in ov if k.startswith(m.key + "@")]
        return ov.get(f[0]) if f else None
    return ov.get(col)


def leaderboard(reports: list[tuple[str, dict]], sort: str | None = None, allow_mixed: bool = False):
    """Rows of a leaderboard: ``(columns, rows, notes)``.

    One row per report, columns in a fixed order (:func:`board_columns`).  Reports scored
    with different priors, bone references or thresholds are refused (InputError naming what
    differs) unless ``allow_mixed``; then the differences are returned in ``notes``.
    ``sort``: a column; ascending where lower is better (errors, NaN counts) and for text.
    """
    if not reports:
        raise InputError("give at least one report")
    per_r = [m.key for m in board_metrics() if m.per_r]
    Rs = sorted(
        {float(f.split("@")[1]) for _, r in reports for f in r["overall"] if "@" in f and f.split("@")[0] in per_r}
    )
    cols = board_columns(Rs)
    # provenance consistency
    diffs = []
    ident = []
    for name, r in reports:
        ident.append(
            {
                "prior": (r.get("prior") or {}).get("sha256"),
                "bone_reference": r.get("bone_reference"),
                "params": _comparable_params(r),
            }
        )
    base_name = reports[0][0]
    for (name, _), idn in zip(reports[1:], ident[1:]):
        b = ident[0]
        if idn["prior"] != b["prior"]:
            diffs.append(
                f"prior: {name} was scored with prior sha256 {str(idn['prior'])[:12]}, {base_name} with {str(b['prior'])[:12]}"
            )
        if idn["bone_reference"] != b["bone_reference"]:
            diffs.append(f"bone reference: {name} uses '{idn['bone_reference']}', {base_name} '{b['bone_reference']}'")
        for k in sorted(set(idn["params"]) | set(b["params"])):
            if idn["params"].get(k) != b["params"].get(k):
                diffs.append(f"threshold {k}: {name} has {idn['params'].get(k)!r}, {base_name} {b['params'].get(k)!r}")
    if diffs and not allow_mixed:
        raise param_error(
            "reports are not comparable (use {p:allow_mixed} to list them anyway): {d}", d="; ".join(diffs)
        )
    metric_cols = {c: find(c) for c in cols if c not in BOARD_HEAD and c not in BOARD_TAIL}
    rows = []
    for name, r in reports:
        ov = r["overall"]
        row = {"rank": None, "report": name, "method": (r.get("pred_meta") or {}).get("method")}
        row.update({c: _board_value(m, c, ov) for c, m in metric_cols.items()})
        row.update(
            {
                "bone_reference": r.get("bone_reference"),
                "prior_sha256": (str((r.get("prior") or {}).get("sha256") or "")[:12]) or None,
                "params_sha256": _sha(_comparable_params(r))[:12],
                "pred_sha256": (str(((r.get("inputs") or {}).get("pred") or {}).get("sha256") or "")[:12]) or None,
                "gt_sha256": (str(((r.get("inputs") or {}).get("gt") or {}).get("sha256") or "")[:12]) or None,
                "version": (r.get("toolkit") or {}).get("version"),
                "time": r.get("time"),
            }
        )
        rows.append(row)
    if sort is not None:
        key = sort if sort in cols else None
        if key is None and "@" in sort:
            try:
                key = f"{sort.split('@')[0]}@{fmt_r(float(sort.split('@')[1]))}"
            except ValueError:
                key = None
        if key not in cols or key in ("rank",):
            raise param_error(
                "{p:sort}: unknown column '{s}'; columns: {c}", s=sort, c=", ".join(c for c in cols if c != "rank")
            )
        m = metric_cols.get(key)
        asc = m.lower_is_better if m is not None else key in _ASCENDING_TEXT
        have = [r for r in rows if r[key] is not None]
        none = [r for r in rows if r[key] is None]
        have.sort(key=lambda r: r[key], reverse=not asc)
        rows = have + none
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    return cols, rows, diffs


def cell(v, col: str) -> str:
    """A leaderboard cell: shares in % (1 decimal), other floats with 2 decimals, '' for None."""
    if v is None:
        return ""
    if isinstance(v, float):
        if percent_field(col):
            return f"{100 * v:.1f}"
        return f"{v:.2f}"
    return str(v)


def board_markdown(cols: list[str], rows: list[dict]) -> str:
    """The board as a markdown table plus a line on units."""
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(cell(r[c], c) for c in cols) + " |")
    note = f"\n{', '.join(percent_families())} in %; errors in mm.\n"
    return "\n".join(lines) + "\n" + note


def board_csv(cols: list[str], rows: list[dict]) -> str:
    """The board as CSV (raw values, '' for None)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r[c] is None else r[c] for c in cols])
    return buf.getvalue()
