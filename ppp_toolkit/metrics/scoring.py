"""Scoring: evaluate per frame -> accumulate per sequence -> combine -> derive -> summarize.

Follows pycocotools' COCOeval stages and TrackEval's metric contract:

1. :func:`evaluate` computes per-frame (and per-frame-per-joint) quantities
   (:class:`FrameMetrics`); every threshold comes from one :class:`~.params.Params` object.
2. :func:`accumulate` reduces the frames of each *sequence* (one subject / action pair,
   :mod:`ppp_toolkit.sequences`) to additive sufficient statistics: each registry row
   (:mod:`.registry`) contributes its sums and counts (:data:`STAT_KEYS`).
3. :func:`combine` adds statistics of several sequences; :func:`derive` turns statistics
   into the declared output fields (:func:`~.registry.output_fields`, a fixed column order).
   Every summary table ends with a ``COMBINED`` row = ``derive(combine(all sequences))``,
   which is exactly the pooled value over all frames (frame-weighted; joint-weighted for MPJPE).
4. :func:`summarize` builds the :class:`~.schema.Report` (overall, per group, per joint, per
   bone, per angle joint, per limb, worst failures); :func:`frame_table` the per-frame CSV.

Shapes of the per-frame arrays (F frames, J joints, B bones, A angle joints, L PCP limbs,
V views): errors ``(F, J)`` mm; PPP ``(F,)`` bool per R, bone failures ``(F, B)``, angle
failures ``(F, A)``; JDR ``(F, V, J)``; PCP ``(F, L)``.

NaN policy (never silently dropped): a NaN predicted joint is left out of the error means
and counted in ``n_joints_nan`` (frames with any: ``n_frames_nan``); such a frame is not
plausible (PPP counts it in the denominator; ``n_frames_unevaluable`` counts frames whose
bones/angles are undefined) and NaN predictions are misses for JDR and PCP.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError, InputError
from ..sequences import ALL, sequence_ids, sequence_labels
from ..skeleton import Skeleton
from ..types import beyond_world_bound, check_world_bound
from . import jdr as _jdr
from . import mpjpe as _mp
from . import pcp as _pcp
from . import ppp as _ppp
from . import registry
from . import temporal as _tm
from .params import Params, fmt_r, param_error
from .registry import expand, field_spec, output_fields
from .schema import COMBINED, Report
from .stats import Grouper, num, ratio


# ----------------------------------------------------------------------------- evaluate
@dataclass
class FrameMetrics:
    """Per-frame results of :func:`evaluate` (shapes in the module docstring)."""

    params: Params
    skeleton: Skeleton
    n_frames: int
    subject: np.ndarray  # (F,) str
    action: np.ndarray  # (F,) str
    pred_nan: np.ndarray  # (F, J) bool
    err: np.ndarray | None = None  # (F, J) mm
    rr: np.ndarray | None = None
    pa: np.ndarray | None = None
    nm: np.ndarray | None = None
    deviation: np.ndarray | None = None  # (F, B)
    angles: np.ndarray | None = None  # (F, A, 2) rad
    inside: np.ndarray | None = None  # (F, A) bool
    ppp: dict = field(default_factory=dict)  # {R: PPPResult}
    jdr: np.ndarray | None = None  # (F, V, J) 1/0/NaN
    pcp: np.ndarray | None = None  # (F, L) 1/0/NaN
    bone_reference: str | None = None
    angle_names: tuple = ()
    temporal: dict | None = None  # per-frame sums of the GT-free measures over time (.temporal.frame_stats)
    pred: np.ndarray | None = None  # (F, J, 3) mm, the inputs (for metrics computed later)
    gt: np.ndarray | None = None  # (F, J, 3) mm

    @property
    def has_gt(self) -> bool:
        return self.err is not None

    @property
    def has_ppp(self) -> bool:
        return bool(self.ppp)

    @property
    def has_2d(self) -> bool:
        return self.jdr is not None

    def sequence(self) -> np.ndarray:
        """``(F,)`` sequence label of each frame (:func:`ppp_toolkit.sequences.sequence_labels`)."""
        return sequence_labels(self.subject, self.action, self.n_frames)

    def groups(self) -> np.ndarray:
        if self.params.by == "sequence":
            return self.sequence()
        return self.subject if self.params.by == "subject" else self.action


def _labels(x, F, what):
    if x is None:
        return np.full(F, ALL)
    a = np.asarray(x).astype(str)
    if a.shape != (F,):
        raise InputError(f"{what}: expected one label per frame ({F},), got shape {a.shape}")
    return a


def evaluate(
    pred: np.ndarray,
    skeleton: Skeleton,
    *,
    gt: np.ndarray | None = None,
    prior=None,
    params: Params | None = None,
    subject=None,
    action=None,
    pred2d: np.ndarray | None = None,
    gt2d: np.ndarray | None = None,
    require_gt_frames: bool = True,
    fps: float | None = None,
    frame_index=None,
) -> FrameMetrics:
    """Per-frame metrics of predicted poses ``pred (F, J, 3)`` mm.

    Args:
        gt: ground truth ``(F, J, 3)`` mm (MPJPE family, PCP, GT-referenced PPP).
        prior: a :class:`~ppp_toolkit.priors.plausibility.PlausibilityPrior` (PPP); None: no PPP.
        subject, action: labels ``(F,)`` (groups and the self reference).
        pred2d, gt2d: 2D keypoints ``(F, V, J, 2)`` px for JDR.
        require_gt_frames: refuse a ground truth with no frame at all (False: a chunk of a
            streamed score, whose caller checks the whole file).
        fps, frame_index: the rate of the rows (Hz; jitter) and ``(F,)`` frame numbers (a jump
            ends a sequence) for the measures over time (:mod:`.temporal`; no jitter without fps).
    """
    p = (params or Params()).validate()
    X = np.asarray(pred, dtype=float)
    J = skeleton.n_joints
    if X.ndim != 3 or X.shape[1:] != (J, 3):
        raise InputError(f"prediction: expected joints3d (F, {J}, 3) for skeleton '{skeleton.name}', got {X.shape}")
    F = len(X)
    if F == 0:
        raise InputError("prediction: no frames to score")
    # an estimated joint beyond the physical bound is a failed estimate, not data: scored as
    # missing (a NaN joint, counted) so that it cannot poison the means; files are refused on read
    far = beyond_world_bound(X)
    if far.any():
        X = np.where(far[..., None], np.nan, X)
    if gt is not None:
        G = np.asarray(gt, dtype=float)
        if G.shape != X.shape:
            raise InputError(
                f"ground truth has shape {G.shape} but the prediction has {X.shape} (frames F and joints J must match)"
            )
        check_world_bound("ground truth", "joints3d", G, skeleton.joint_names)
        with np.errstate(invalid="ignore"):
            has_gt = np.isfinite(G).all(-1).any(-1)
        if require_gt_frames and not has_gt.any():
            raise DataError(f"ground truth: 0 of {F} frames have ground truth (every joint is NaN): nothing scored")
    else:
        G = None
    fm = FrameMetrics(
        p,
        skeleton,
        F,
        _labels(subject, F, "subject"),
        _labels(action, F, "action"),
        ~np.isfinite(X[..., 0] + X[..., 1] + X[..., 2]),
        pred=X,
        gt=G,
    )
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps: expected the frame rate (> 0 Hz), got {fps}")
    fm.temporal = _tm.frame_stats(X, skeleton, p.R, fm.sequence(), frame_index, fps)
    if G is not None:
        root = skeleton.root
        fm.err = _mp.joint_errors(X, G)
        fm.rr = _mp.root_relative_errors(X, G, root)
        fm.pa = _mp.procrustes_errors(X, G, scale=True)
        fm.nm = _mp.scaled_errors(X, G, root)
        if skeleton.limbs_pcp:
            fm.pcp = _pcp.correct_parts(X, G, skeleton.limbs_pcp, p.pcp_alpha, errors=fm.err)
    if prior is not None:
        _evaluate_ppp(fm, X, G, prior, p)
    if pred2d is not None or gt2d is not None:
        if pred2d is None or gt2d is None:
            raise InputError("JDR needs both the 2D predictions and keypoints2d_gt")
        P2, G2 = np.asarray(pred2d, dtype=float), np.asarray(gt2d, dtype=float)
        if P2.ndim != 4 or P2.shape[0] != F or P2.shape[2] != J or P2.shape != G2.shape:
            raise InputError(
                f"2D predictions {P2.shape} / keypoints2d_gt {G2.shape}: expected (F={F}, V, J={J}, 2) both"
            )
        hs = p.head_size_px if p.head_size_px is not None else _jdr.head_size_2d(G2, skeleton)
        fm.jdr = _jdr.detected(P2, G2, hs, p.jdr_factor)
    return fm


def _evaluate_ppp(fm: FrameMetrics, X, G, prior, p: Params):
    from ..priors.angles import lengths_and_angles
    from ..priors.bones import bone_lengths

    sk = fm.skeleton
    if not prior.skeleton.same_as(sk):
        raise InputError(
            f"prior {prior.source}: skeleton '{prior.skeleton.name}' differs from the prediction's '{sk.name}'"
        )
    ref_kind = p.bone_reference
    if ref_kind == "auto":
        ref_kind = "gt" if G is not None else "self"
    L, fm.angles = lengths_and_angles(X, sk)
    if ref_kind == "gt":
        if G is None:
            raise param_error("bone reference 'gt' needs a ground truth ({p:gt})")
        ref = bone_lengths(G, sk)
    elif ref_kind == "self":
        grp = {"subject": fm.subject, "sequence": fm.sequence(), "all": None}[p.self_reference_by]
        ref = _ppp.self_reference(L, grp)
    else:
        if prior.bones is None:
            raise InputError(f"prior {prior.source}: has no 'bones' section for the prior bone reference")
        if len(prior.bones.median_) != sk.n_bones:
            raise InputError(
                f"prior {prior.source}: bones section has {len(prior.bones.median_)} bones, skeleton has {sk.n_bones}"
            )
        ref = prior.bones.median_
    fm.bone_reference = ref_kind
    fm.deviation = _ppp.bone_deviation(L, ref)
    fm.inside = prior.inside(fm.angles)
    fm.angle_names = tuple(prior.joint_names)
    afin = np.isfinite(fm.angles[..., 0] + fm.angles[..., 1])
    for r in p.R:
        fm.ppp[r] = _ppp.plausibility(fm.deviation, fm.inside, r, afin)


# ----------------------------------------------------------------------------- accumulate / combine
#: additive statistics of a sequence, as the registry rows accumulate them (shapes: J joints,
#: B bones, A angle joints, L limbs, T AUC thresholds, nR values of R)
STAT_KEYS = (
    "n_frames",
    "n_frames_nan",
    "n_joints_nan",
    "nan_per_joint",
    "err_sum",
    "err_n",
    "rr_sum",
    "rr_n",
    "pa_sum",
    "pa_n",
    "nm_sum",
    "nm_n",
    "pck_hit",
    "pck_n",
    "auc_hit",
    "plausible",
    "bones_ok",
    "angles_ok",
    "unevaluable",
    "bone_fail",
    "angle_fail",
    "pcp_hit",
    "pcp_n",
    "jdr_hit",
    "jdr_n",
)


def _metrics(fm: FrameMetrics):
    return [m for m in registry.METRICS if m.available(fm.has_gt, fm.has_ppp, fm.has_2d)]


def accumulate(fm: FrameMetrics, codes: np.ndarray | None = None, n_groups: int | None = None) -> list[dict]:
    """Sufficient statistics per group code ``(F,)`` (default: one group): a list of G dicts."""
    F = fm.n_frames
    if codes is None:
        codes, n_groups = np.zeros(F, dtype=np.int64), 1
    g = Grouper(np.asarray(codes, dtype=np.int64), int(n_groups))
    S: dict[str, np.ndarray] = {}
    for m in _metrics(fm):
        if m.accumulate is not None:
            S.update(m.accumulate(fm, g))
    return [{k: v[i] for k, v in S.items()} for i in range(g.n)]


def combine(stats: list[dict]) -> dict:
    """Add the statistics of several sequences (TrackEval's combine step)."""
    if not stats:
        raise InputError("combine: no statistics to combine")
    out = {k: np.array(v, copy=True) for k, v in stats[0].items()}
    for s in stats[1:]:
        for k in out:
            out[k] = out[k] + s[k]
    return out


def derive(S: dict, params: Params, fields: list[str]) -> dict:
    """Output fields from statistics (overall over joints): ``{field: number | None}``."""
    return {f: _field(S, params, f, joint=None) for f in fields}


def _field(S, p: Params, f: str, joint=None):
    m, ri = field_spec(f, p)
    return m.value(S, p, joint, ri)


# ----------------------------------------------------------------------------- summarize
def summarize(fm: FrameMetrics, meta: dict | None = None) -> Report:
    """Accumulate per sequence, combine into groups and COMBINED, derive every table."""
    # 1) per sequence (ppp_toolkit.sequences: one (subject, action) pair); 2) groups = unions
    # of sequences (a sequence has one subject and one action)
    _, seq_stats, seq_group = sequence_stats(fm)
    return summarize_stats(fm, seq_stats, dict(enumerate(seq_group)), meta)


def sequence_stats(fm: FrameMetrics) -> tuple[list, list, list]:
    """The per-sequence statistics of ``fm`` (:func:`accumulate` by
    :func:`~ppp_toolkit.sequences.sequence_ids`): ``(labels, stats, groups)``, one entry per
    sequence (its label, its statistics, the summary group of its first frame)."""
    seq_codes, seq_names = sequence_ids(fm.subject, fm.action, fm.n_frames)
    seq_stats = accumulate(fm, seq_codes, len(seq_names))
    grp = fm.groups()
    idx_first = np.unique(seq_codes, return_index=True)[1]
    return seq_names, seq_stats, [str(grp[i]) for i in idx_first]


def summarize_stats(fm: FrameMetrics, seq_stats: list, seq_group: dict, meta: dict | None = None) -> Report:
    """:func:`summarize` from the per-sequence statistics ``seq_stats`` (in sequence-label order)
    and each sequence's group ``seq_group {k: name}``; ``fm`` gives only what the data are (the
    params, skeleton, which metrics apply, the prior's angle joints): a streamed score passes
    the statistics its chunks accumulated."""
    p, sk = fm.params, fm.skeleton
    fields = output_fields(p, fm.has_gt, fm.has_2d, fm.has_ppp)
    rows = []
    for gname in sorted(set(seq_group.values())):
        S = combine([seq_stats[k] for k in range(len(seq_stats)) if seq_group[k] == gname])
        rows.append({"group": gname, **derive(S, p, fields)})
    total = combine(seq_stats)
    overall = derive(total, p, fields)
    rows.append({"group": COMBINED, **overall})
    # 3) per joint: the per-joint metrics, counts last
    jm = sorted((m for m in _metrics(fm) if m.per_joint), key=lambda m: m.integer)
    jf = [m.field(p) for m in jm]
    jrows = [
        {"joint": name, **{f: m.value(total, p, j, None) for f, m in zip(jf, jm)}}
        for j, name in enumerate(sk.joint_names)
    ]
    jrows.append({"joint": COMBINED, **{f: (overall[f] if f in overall else None) for f in jf}})
    per_joint = {"fields": ["joint"] + jf, "rows": jrows}
    # 4) per bone / per angle joint / failures (PPP diagnostics)
    per_bone = {"fields": ["bone"], "rows": []}
    per_angle = {"fields": ["joint", "outside", "n_outside"], "rows": []}
    failures = {}
    if fm.has_ppp:
        bf = [f"fail@{fmt_r(r)}" for r in p.R]
        per_bone["fields"] += bf
        n = max(int(total["n_frames"]), 1)
        for b, name in enumerate(sk.bone_names):
            per_bone["rows"].append(
                {"bone": name, **{f: float(total["bone_fail"][i][b]) / n for i, f in enumerate(bf)}}
            )
        ok = [overall[f"ppp_bones@{fmt_r(r)}"] for r in p.R]
        per_bone["rows"].append(
            {"bone": COMBINED, **{f: float(1.0 - v) if v is not None else None for f, v in zip(bf, ok)}}
        )
        for a, name in enumerate(fm.angle_names):
            per_angle["rows"].append(
                {"joint": name, "outside": float(total["angle_fail"][a]) / n, "n_outside": int(total["angle_fail"][a])}
            )
        pa = overall["ppp_angles"]
        per_angle["rows"].append(
            {
                "joint": COMBINED,
                "outside": None if pa is None else 1.0 - pa,
                "n_outside": int(total["n_frames"] - total["angles_ok"]),
            }
        )
        for i, r in enumerate(p.R):
            order = np.argsort(-total["bone_fail"][i], kind="stable")
            failures[f"bones@{fmt_r(r)}"] = [
                {"bone": sk.bone_names[b], "rate": float(total["bone_fail"][i][b]) / n}
                for b in order[:5]
                if total["bone_fail"][i][b] > 0
            ]
        order = np.argsort(-total["angle_fail"], kind="stable")
        failures["angles"] = [
            {"joint": fm.angle_names[a], "rate": float(total["angle_fail"][a]) / n}
            for a in order[:5]
            if total["angle_fail"][a] > 0
        ]
    per_limb = {"fields": ["limb", "pcp"], "rows": []}
    if fm.pcp is not None:
        for k, (a, b) in enumerate(sk.limbs_pcp):
            per_limb["rows"].append(
                {
                    "limb": f"{sk.joint_names[a]}-{sk.joint_names[b]}",
                    "pcp": num(ratio(total["pcp_hit"][k], total["pcp_n"][k])),
                }
            )
        per_limb["rows"].append({"limb": COMBINED, "pcp": overall["pcp"]})
    return Report(
        p,
        fields,
        overall,
        p.by,
        rows,
        per_joint,
        per_bone,
        per_angle,
        per_limb,
        failures,
        fm.bone_reference,
        sk.name,
        dict(meta or {}),
    )


# ----------------------------------------------------------------------------- per-frame table
def frame_table(fm: FrameMetrics) -> dict[str, np.ndarray]:
    """One row per frame (for CSV), columns in a fixed order: ``{name: (F,) array}``.

    ``frame``, ``subject``, ``action``, then each available registry row's columns.
    """
    cols: dict[str, np.ndarray] = {"frame": np.arange(fm.n_frames), "subject": fm.subject, "action": fm.action}
    for m, r in expand(_metrics(fm), fm.params.R):
        if m.frame is not None:
            cols.update(m.frame(fm, r))
    return cols
