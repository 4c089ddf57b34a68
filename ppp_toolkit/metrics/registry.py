"""The metric registry: one row per metric drives the report, ``ppp check``, the
leaderboard, the CLI tables and the per-frame CSV.

Each :class:`Metric` row declares what the metric is (key, description, unit, better
direction, percent or not, when it exists), how it is computed (``accumulate``: additive
statistics per group of frames from the per-frame results; ``value``: the number from those
statistics, overall or for one joint; ``frame``: its per-frame CSV columns) and where it
shows (its ``ppp check`` flag, its leaderboard column, its terminal tables).

The order of :data:`METRICS` is the fixed column order of the report's ``fields``, the CSV
and the leaderboard.  Consecutive rows with ``per_r`` expand together per R
(``ppp@0.1, ppp_bones@0.1, ppp@0.2, ...``).

Adding a metric = its module (the per-frame computation, arrays in, arrays out) + its row
here.  Names: :func:`metric_names` is the one list used for validation, docs and messages.

Shapes in the callbacks: F frames, J joints, G groups, nR values of R; statistics ``S`` are
``{key: (...,)}`` of one group (after :func:`~.scoring.combine`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from ..errors import InputError
from .params import Params, fmt_r
from .stats import fin_sum, num, ratio

#: units: ``mm`` (an error), ``share`` (a fraction in [0, 1], shown in %), ``count`` (int),
#: ``mm/s2`` (an acceleration, mm/s²)
UNITS = ("mm", "share", "count", "mm/s2")
#: when a metric exists: always, with ground truth, with a prior (PPP), with 2D predictions
NEEDS = ("", "gt", "ppp", "2d")
#: the score input each need comes from (named in messages; the CLI maps it to its flag)
NEED_INPUT = {"gt": "gt", "2d": "preds2d"}
#: the headline metric family: named first in the leaderboard's unit note
HEADLINE = "ppp"


@dataclass(frozen=True)
class Metric:
    """One metric (one or, with ``per_r``, one per R report field).

    Attributes:
        key: base name (``mpjpe``); the field is ``key``, ``key@suffix(params)`` (``pck@150``)
            or, with ``per_r``, ``key@R`` for each R (``ppp@0.2``).
        description: one line (docs, ``--help``).
        title: short human name used in the ``ppp check`` help (``Root-relative MPJPE``).
        unit: one of :data:`UNITS`.
        lower_is_better: sorting direction and the ``ppp check`` op (max if lower is better).
        needs: one of :data:`NEEDS`.
        per_r: one field per PPP tolerance R.
        suffix: ``params -> str`` for a parametrised field name (``pck@150``).
        flag: the ``ppp check`` option (``--max-mpjpe``) or None; ``check_order`` its place
            in the check table (flags, then ``--max``/``--min``).
        board: a leaderboard column (``key``, or ``key@R`` per R found).
        per_joint: also derived per joint (the report's ``per_joint`` table).
        tables: terminal tables it shows in: ``groups`` (score per group), ``joints`` (score
            per joint), ``board`` (leaderboard).
        short: terminal header (default: the field).
        accumulate: ``(fm, g: Grouper) -> {stat: (G, ...)}``, additive statistics.
        value: ``(S, params, joint: int | None, ri: int | None) -> number | None`` (``ri``: index
            of R for ``per_r``).
        frame: ``(fm, r) -> {column: (F,)}``, its per-frame CSV columns (``r``: R or None).
    """

    key: str
    description: str
    title: str
    unit: str
    lower_is_better: bool
    value: Callable
    needs: str = ""
    per_r: bool = False
    suffix: Callable | None = None
    flag: str | None = None
    check_order: int = 100
    board: bool = False
    per_joint: bool = False
    tables: tuple = ()
    short: str | None = None
    accumulate: Callable | None = None
    frame: Callable | None = None

    @property
    def percent(self) -> bool:
        return self.unit == "share"

    @property
    def integer(self) -> bool:
        return self.unit == "count"

    @property
    def op(self) -> str:
        """``ppp check`` op: ``max`` (value <= limit) or ``min`` (value >= limit)."""
        return "max" if self.lower_is_better else "min"

    def field(self, params: Params | None = None, r: float | None = None) -> str:
        if self.per_r:
            if r is None:
                raise ValueError(f"metric {self.key}: a per-R field needs R")
            return f"{self.key}@{fmt_r(r)}"
        if self.suffix is not None:
            return f"{self.key}@{self.suffix(params or Params())}"
        return self.key

    def available(self, has_gt: bool, has_ppp: bool, has_2d: bool) -> bool:
        return {"": True, "gt": has_gt, "ppp": has_ppp, "2d": has_2d}[self.needs]


# ----------------------------------------------------------------------------- callbacks
def _sel(a, joint):
    return a.sum(-1) if joint is None else a[..., joint]


def _frame_mean(attr):
    def frame(fm, r):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return {attr[1]: np.nanmean(getattr(fm, attr[0]), 1)}

    return frame


def _error_metric(attr: str, stat: str):
    """accumulate / value / frame of a mean joint error ``fm.<attr> (F, J)`` mm."""

    def acc(fm, g):
        s, n = fin_sum(getattr(fm, attr), g)
        return {f"{stat}_sum": s, f"{stat}_n": n}

    def value(S, p, joint, ri):
        return num(ratio(_sel(S[f"{stat}_sum"], joint), _sel(S[f"{stat}_n"], joint)))

    return acc, value


def _pck_errors(fm):
    return fm.err if fm.params.pck_frame == "absolute" else fm.rr


def _acc_pck(fm, g):
    p, E = fm.params, _pck_errors(fm)
    fin = np.isfinite(E)
    return {"pck_hit": g.sum(fin & (np.where(fin, E, np.inf) <= p.pck_threshold_mm)), "pck_n": g.sum(fin)}


def _frame_pck(fm, r):
    p, E = fm.params, _pck_errors(fm)
    fin = np.isfinite(E)
    return {f"pck@{p.pck_threshold_mm:g}": ratio((np.where(fin, E, np.inf) <= p.pck_threshold_mm).sum(1), fin.sum(1))}


def _acc_auc(fm, g):
    p, E = fm.params, _pck_errors(fm)
    fin = np.isfinite(E)
    T = np.asarray(p.auc_thresholds_mm)
    k = np.searchsorted(T, np.where(fin, E, np.inf), side="left")  # e <= T[i]  <=>  i >= k
    J = E.shape[1]
    flat = (np.asarray(g.codes, dtype=np.int64)[:, None] * J + np.arange(J)) * (len(T) + 1) + k
    hist = np.bincount(flat.ravel(), minlength=g.n * J * (len(T) + 1)).reshape(g.n, J, len(T) + 1)
    return {"auc_hit": np.cumsum(hist, axis=-1)[..., : len(T)].transpose(0, 2, 1)}  # (G, T, J)


def _acc_ppp(fm, g):
    return {"plausible": np.stack([g.sum(fm.ppp[r].plausible) for r in fm.params.R], 1)}  # (G, nR)


def _acc_ppp_bones(fm, g):
    R = fm.params.R
    return {
        "bones_ok": np.stack([g.sum(fm.ppp[r].bones_ok) for r in R], 1),  # (G, nR)
        "bone_fail": np.stack([g.sum(fm.ppp[r].bone_fail) for r in R], 1),
    }  # (G, nR, B)


def _acc_angles(fm, g):
    first = fm.ppp[fm.params.R[0]]
    return {"angles_ok": g.sum(first.angles_ok), "angle_fail": g.sum(first.angle_fail)}  # (G,), (G, A)


def _frame_unevaluable(fm, r):
    first = fm.ppp[fm.params.R[0]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        dev = np.nanmax(np.where(np.isfinite(fm.deviation), fm.deviation, np.nan), 1)
    return {
        "max_bone_deviation": dev,
        "n_angles_outside": first.angle_fail.sum(1),
        "evaluable": first.finite.astype(int),
    }


def _acc_pcp(fm, g):
    if fm.pcp is None:  # a skeleton without PCP limbs
        return {}
    s, n = fin_sum(fm.pcp, g)
    return {"pcp_hit": s, "pcp_n": n}


def _frame_pcp(fm, r):
    return {} if fm.pcp is None else _frame_mean(("pcp", "pcp"))(fm, r)


def _acc_jdr(fm, g):
    s, n = fin_sum(fm.jdr, g)  # (G, V, J)
    return {"jdr_hit": s.sum(1), "jdr_n": n.sum(1)}  # over views -> (G, J)


def _frame_jdr(fm, r):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {"jdr": np.nanmean(fm.jdr.reshape(fm.n_frames, -1), 1)}


def _acc_temporal(fm, g):
    if fm.temporal is None:
        return {}
    T = fm.temporal
    return {
        "bcv_sq": g.sum(T["bcv_sq"]),
        "bcv_n": g.sum(T["bcv_n"]),
        "acc_sum": g.sum(T["acc_sum"]),
        "acc_n": g.sum(T["acc_n"]),
    }


def _bone_cv(S, p, j, ri):
    if "bcv_sq" not in S:
        return None
    v = ratio(S["bcv_sq"], S["bcv_n"])
    return num(np.sqrt(v)) if v is not None else None


def _frame_bone_cv(fm, r):
    if fm.temporal is None:
        return {}
    with np.errstate(invalid="ignore", divide="ignore"):
        return {"bone_cv": np.sqrt(fm.temporal["bcv_sq"] / fm.temporal["bcv_n"])}


def _frame_jitter(fm, r):
    if fm.temporal is None:
        return {}
    with np.errstate(invalid="ignore", divide="ignore"):
        return {"jitter": fm.temporal["acc_sum"] / fm.temporal["acc_n"]}


def _acc_stable(fm, g):
    if fm.temporal is None:
        return {}
    return {"bones_stable": np.stack([g.sum(st) for st in fm.temporal["stable"]], 1)}  # (G, nR)


_mp_acc, _mp_val = _error_metric("err", "err")
_rr_acc, _rr_val = _error_metric("rr", "rr")
_pa_acc, _pa_val = _error_metric("pa", "pa")
_nm_acc, _nm_val = _error_metric("nm", "nm")

# ----------------------------------------------------------------------------- the rows
METRICS: tuple[Metric, ...] = (
    Metric(
        "n_frames",
        "frames scored",
        "Frames",
        "count",
        False,
        lambda S, p, j, ri: int(S["n_frames"]),
        board=True,
        tables=("groups",),
        short="frames",
        accumulate=lambda fm, g: {"n_frames": g.counts.astype(np.int64)},
    ),
    Metric(
        "n_frames_nan",
        "frames with at least one NaN predicted joint (counted, never dropped)",
        "Frames with a NaN joint",
        "count",
        True,
        lambda S, p, j, ri: int(S["n_frames_nan"]),
        flag="--max-nan-frames",
        check_order=9,
        board=True,
        accumulate=lambda fm, g: {"n_frames_nan": g.sum(fm.pred_nan.any(1))},
    ),
    Metric(
        "n_joints_nan",
        "NaN predicted joint entries (of F·J)",
        "NaN joints",
        "count",
        True,
        lambda S, p, j, ri: int(S["n_joints_nan"] if j is None else S["nan_per_joint"][j]),
        per_joint=True,
        tables=("joints",),
        accumulate=lambda fm, g: (lambda n: {"nan_per_joint": n, "n_joints_nan": n.sum(1)})(g.sum(fm.pred_nan)),
        frame=lambda fm, r: {"n_joints_nan": fm.pred_nan.sum(1)},
    ),
    Metric(
        "mpjpe",
        "mean over finite (frame, joint) of ‖pred − gt‖",
        "MPJPE",
        "mm",
        True,
        _mp_val,
        needs="gt",
        flag="--max-mpjpe",
        check_order=0,
        board=True,
        per_joint=True,
        tables=("groups", "joints", "board"),
        accumulate=_mp_acc,
        frame=_frame_mean(("err", "mpjpe")),
    ),
    Metric(
        "rr_mpjpe",
        "MPJPE after moving each pose's root to the origin",
        "Root-relative MPJPE",
        "mm",
        True,
        _rr_val,
        needs="gt",
        flag="--max-rr-mpjpe",
        check_order=1,
        board=True,
        per_joint=True,
        accumulate=_rr_acc,
        frame=_frame_mean(("rr", "rr_mpjpe")),
    ),
    Metric(
        "pa_mpjpe",
        "MPJPE after the per-frame similarity transform (Procrustes)",
        "PA-MPJPE",
        "mm",
        True,
        _pa_val,
        needs="gt",
        flag="--max-pa-mpjpe",
        check_order=2,
        board=True,
        per_joint=True,
        tables=("joints", "board"),
        short="pa-mpjpe",
        accumulate=_pa_acc,
        frame=_frame_mean(("pa", "pa_mpjpe")),
    ),
    Metric(
        "n_mpjpe",
        "root-relative MPJPE with the prediction scaled to the GT",
        "N-MPJPE",
        "mm",
        True,
        _nm_val,
        needs="gt",
        flag="--max-n-mpjpe",
        check_order=3,
        board=True,
        per_joint=True,
        accumulate=_nm_acc,
        frame=_frame_mean(("nm", "n_mpjpe")),
    ),
    Metric(
        "pck",
        "share of finite joint errors <= the PCK threshold",
        "PCK3D",
        "share",
        False,
        lambda S, p, j, ri: num(ratio(_sel(S["pck_hit"], j), _sel(S["pck_n"], j))),
        needs="gt",
        suffix=lambda p: f"{p.pck_threshold_mm:g}",
        flag="--min-pck",
        check_order=4,
        board=True,
        per_joint=True,
        tables=("joints",),
        accumulate=_acc_pck,
        frame=_frame_pck,
    ),
    Metric(
        "auc",
        "mean of PCK over the AUC thresholds",
        "AUC",
        "share",
        False,
        lambda S, p, j, ri: num(np.mean(ratio(_sel(S["auc_hit"], j), _sel(S["pck_n"], j)))),
        needs="gt",
        flag="--min-auc",
        check_order=5,
        board=True,
        per_joint=True,
        accumulate=_acc_auc,
    ),
    Metric(
        "ppp",
        "share of all frames plausible at R (bones within R, angles inside the occupancy)",
        "PPP@R",
        "share",
        False,
        lambda S, p, j, ri: num(ratio(S["plausible"][ri], S["n_frames"])),
        needs="ppp",
        per_r=True,
        flag="--min-ppp",
        check_order=10,
        board=True,
        tables=("groups", "board"),
        accumulate=_acc_ppp,
        frame=lambda fm, r: {f"plausible@{fmt_r(r)}": fm.ppp[r].plausible.astype(int)},
    ),
    Metric(
        "ppp_bones",
        "share of frames whose bones all pass at R",
        "PPP bones@R",
        "share",
        False,
        lambda S, p, j, ri: num(ratio(S["bones_ok"][ri], S["n_frames"])),
        needs="ppp",
        per_r=True,
        accumulate=_acc_ppp_bones,
        frame=lambda fm, r: {f"bones_ok@{fmt_r(r)}": fm.ppp[r].bones_ok.astype(int)},
    ),
    Metric(
        "ppp_angles",
        "share of frames whose angles are all inside the occupancy",
        "Share of frames with all angles inside the occupancy",
        "share",
        False,
        lambda S, p, j, ri: num(ratio(S["angles_ok"], S["n_frames"])),
        needs="ppp",
        flag="--min-ppp-angles",
        check_order=6,
        board=True,
        short="angles",
        accumulate=_acc_angles,
        frame=lambda fm, r: {"angles_ok": fm.ppp[fm.params.R[0]].angles_ok.astype(int)},
    ),
    Metric(
        "n_frames_unevaluable",
        "frames where a bone length or an angle is undefined (NaN joints)",
        "Unevaluable frames",
        "count",
        True,
        lambda S, p, j, ri: int(S["unevaluable"]),
        needs="ppp",
        accumulate=lambda fm, g: {"unevaluable": g.sum(~fm.ppp[fm.params.R[0]].finite)},
        frame=_frame_unevaluable,
    ),
    Metric(
        "pcp",
        "share of (frame, limb) with both endpoints within alpha x the limb length",
        "PCP",
        "share",
        False,
        lambda S, p, j, ri: num(ratio(S["pcp_hit"].sum(), S["pcp_n"].sum())) if "pcp_hit" in S else None,
        needs="gt",
        flag="--min-pcp",
        check_order=8,
        board=True,
        accumulate=_acc_pcp,
        frame=_frame_pcp,
    ),
    Metric(
        "jdr",
        "share of 2D (frame, view, joint) within factor x head size of the GT",
        "JDR",
        "share",
        False,
        lambda S, p, j, ri: num(ratio(_sel(S["jdr_hit"], j), _sel(S["jdr_n"], j))),
        needs="2d",
        flag="--min-jdr",
        check_order=7,
        board=True,
        per_joint=True,
        tables=("groups", "joints", "board"),
        accumulate=_acc_jdr,
        frame=_frame_jdr,
    ),
    # GT-free measures over time (.temporal): bones that keep their length, joints that do not shake
    Metric(
        "bone_cv",
        "bone-length variation: RMS over (frame, bone) of length / the sequence's mean length - 1 (no GT needed)",
        "Bone-length variation (CV)",
        "share",
        True,
        _bone_cv,
        flag="--max-bone-cv",
        check_order=11,
        accumulate=_acc_temporal,
        frame=_frame_bone_cv,
    ),
    Metric(
        "jitter",
        "mean ‖acceleration‖ of the joints (central second difference x fps², interior frames; no GT needed)",
        "Jitter",
        "mm/s2",
        True,
        lambda S, p, j, ri: num(ratio(S["acc_sum"], S["acc_n"])) if "acc_sum" in S else None,
        flag="--max-jitter",
        check_order=12,
        accumulate=lambda fm, g: {},  # the sums come with bone_cv's (one accumulator for both)
        frame=_frame_jitter,
    ),
    Metric(
        "bone_stable",
        "share of all frames whose bones are all within R of the sequence's median length (no GT needed)",
        "Stable bones@R",
        "share",
        False,
        lambda S, p, j, ri: num(ratio(S["bones_stable"][ri], S["n_frames"])) if "bones_stable" in S else None,
        per_r=True,
        flag="--min-bone-stable",
        check_order=13,
        accumulate=_acc_stable,
        frame=lambda fm, r: (
            {}
            if fm.temporal is None
            else {f"bone_stable@{fmt_r(r)}": fm.temporal["stable"][list(fm.params.R).index(r)].astype(int)}
        ),
    ),
)


# ----------------------------------------------------------------------------- look-ups
def metric_names() -> list[str]:
    """The one list of metric names (keys), in the fixed column order."""
    return [m.key for m in METRICS]


def get(name: str) -> Metric:
    """The row of a metric key or field (``pck@150`` -> ``pck``); unknown names list the choices."""
    m = find(name)
    if m is None:
        raise InputError(f"unknown metric '{name}'; metrics: {', '.join(metric_names())}")
    return m


def find(name: str) -> Metric | None:
    """The row of a metric key or field (``ppp@0.2`` -> ``ppp``), or None."""
    by_key = {m.key: m for m in METRICS}
    name = str(name)
    return by_key.get(name) or (by_key.get(name.split("@", 1)[0]) if "@" in name else None)


def expand(metrics, R) -> Iterator[tuple[Metric, float | None]]:
    """``(metric, r)`` in column order: consecutive ``per_r`` rows expand together for each R."""
    block: list[Metric] = []
    for m in list(metrics) + [None]:
        if m is not None and m.per_r:
            block.append(m)
            continue
        for r in R if block else ():
            for b in block:
                yield b, r
        block = []
        if m is not None:
            yield m, None


def output_fields(params: Params, has_gt: bool = True, has_2d: bool = False, has_ppp: bool = True) -> list[str]:
    """Declared output fields in their fixed column order."""
    ms = [m for m in METRICS if m.available(has_gt, has_ppp, has_2d)]
    return [m.field(params, r) for m, r in expand(ms, params.R)]


def field_spec(field: str, params: Params) -> tuple[Metric, int | None]:
    """``(metric, R index)`` of an output field (``ppp@0.2`` -> ppp, index of 0.2 in ``params.R``)."""
    m = find(field)
    if m is None:
        raise InputError(f"unknown output field '{field}'; metrics: {', '.join(metric_names())}")
    if not m.per_r:
        return m, None
    r = float(field.split("@")[1])
    return m, [fmt_r(x) for x in params.R].index(fmt_r(r))


def percent_field(field: str) -> bool:
    """Whether a field (or leaderboard column) is a share shown in %."""
    m = find(field)
    return m is not None and m.percent


def check_metrics() -> list[Metric]:
    """Rows with a ``ppp check`` flag, in the check table's order."""
    return sorted((m for m in METRICS if m.flag), key=lambda m: m.check_order)


def board_metrics() -> list[Metric]:
    """Leaderboard metric columns, in column order."""
    return [m for m in METRICS if m.board]


def percent_families() -> list[str]:
    """Leaderboard share families (``ppp, pck, auc, pcp, jdr``): the headline first."""
    fam = list(dict.fromkeys(m.key.split("_")[0] for m in board_metrics() if m.percent))
    return sorted(fam, key=lambda f: f != HEADLINE)


def units() -> dict[str, str]:
    """Field -> unit label for the terminal (errors in mm)."""
    return {m.key: ("mm/s²" if m.unit == "mm/s2" else m.unit) for m in METRICS if m.unit in ("mm", "mm/s2")}


def docs_table() -> str:
    """The metrics as a markdown table (key, unit, better, ``ppp check`` flag, description)."""
    lines = ["| metric | unit | better | `ppp check` | description |", "|---|---|---|---|---|"]
    for m in METRICS:
        name = m.field(None, 0.2).replace("0.2", "R") if m.per_r else (f"{m.key}@T" if m.suffix else m.key)
        lines.append(
            f"| `{name}` | {m.unit} | {'lower' if m.lower_is_better else 'higher'} | "
            f"{'`' + m.flag + '`' if m.flag else ''} | {m.description} |"
        )
    return "\n".join(lines) + "\n"


def validate_rows(rows=None) -> None:
    """Check the registry rows (unique keys and flags, known units and needs); raises InputError."""
    rows = METRICS if rows is None else rows
    keys = [m.key for m in rows]
    flags = [m.flag for m in rows if m.flag]
    if len(set(keys)) != len(keys) or len(set(flags)) != len(flags):
        raise InputError(f"metric registry: keys and flags must be unique, got {keys} / {flags}")
    for m in rows:
        if m.unit not in UNITS or m.needs not in NEEDS or "@" in m.key:
            raise InputError(
                f"metric registry: row '{m.key}': unit must be one of {UNITS}, needs one of {NEEDS}, "
                "and the key has no '@'"
            )
        if m.per_r and m.suffix is not None:
            raise InputError(f"metric registry: row '{m.key}': per_r and suffix exclude each other")


validate_rows()
