"""Multi-person scoring: predicted tracks against ground-truth people, frame by frame.

Inputs: predicted rows ``pred (R, J, 3)`` mm with their frame ``pred_frame (R,)`` (a frame
index of the ground truth), track id ``pred_track (R,)`` and ranking score ``pred_score (R,)``;
ground truth ``gt (F, G, J, 3)`` mm (NaN where a person is absent) with ``gt_frame (F,)``.
A ground-truth person is *present* in a frame when any of its joints is finite.

Stages (COCOeval-like: evaluate per frame -> accumulate -> summarize; every threshold in
:class:`PeopleParams`):

1. **Matching** per frame: the cost of (prediction r, GT person g) is their MPJPE (mean of
   ``|pred - gt|`` over the joints finite in both; +inf when none); Hungarian assignment
   (``scipy.optimize.linear_sum_assignment``) on the costs; a pair whose MPJPE exceeds
   ``max_distance_mm`` (default 500) is no match.  Unmatched predictions are false positives.
2. **Per GT person**: ``mpjpe`` over its matched frames (joint-weighted over finite
   entries); PCP over the skeleton's bones ``(parent, child)`` with GT length ``L``: a bone
   is correct when ``(e_a + e_b) / 2 <= alpha L`` (the multi-view benchmarks' rule, ``pcp``)
   or when ``e_a <= alpha L`` and ``e_b <= alpha L`` (strict, ``pcp_strict``), alpha =
   ``pcp_alpha`` (0.5); in a frame where the person is present but unmatched, every bone is
   incorrect (as in the Shelf / Campus evaluation); a NaN predicted endpoint is incorrect; a
   bone whose GT is undefined is not counted.  ``recall`` = matched / present frames.
   ``id_switches`` (CLEAR-MOT): a matched frame whose track id differs from the one of this
   person's previous matched frame.
3. **Overall**: ``mpjpe`` pooled over all matched pairs, ``pcp`` / ``pcp_strict`` = the
   mean of the per-person values (the benchmarks' "average PCP"; ``*_pooled`` = pooled
   over all (frame, person, bone)), ``fp_per_frame`` = unmatched predictions / F,
   ``id_switches`` summed, and ``ap@T`` / ``recall@T`` for T in ``ap_thresholds_mm``
   (25, 50, ..., 150): every prediction of every frame, ranked by ``pred_score``
   (descending; ties keep row order), is a true positive when its nearest GT person of that
   frame (least MPJPE) is within T and not yet claimed by a higher-ranked prediction, else a
   false positive (the VoxelPose / Panoptic protocol; independent of the Hungarian
   matching); ``recall@T`` = TP / present GT instances; ``ap@T`` = area under the precision
   envelope, ``sum_i (r_i - r_{i-1}) max_{k >= i} p_k``.

The score (a caller's choice, :func:`row_scores`): ``extra["score"]`` when the tracks have
it, else the mean over joints of ``extra["n_views"]`` (views used by the triangulation),
else 1 for every row (AP then follows row order).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import InputError

AP_THRESHOLDS = (25.0, 50.0, 75.0, 100.0, 125.0, 150.0)


@dataclass(frozen=True)
class PeopleParams:
    """Every threshold of multi-person scoring (module doc)."""

    max_distance_mm: float = 500.0
    pcp_alpha: float = 0.5
    ap_thresholds_mm: tuple = AP_THRESHOLDS

    def validate(self) -> "PeopleParams":
        if not (np.isfinite(self.max_distance_mm) and self.max_distance_mm > 0):
            raise InputError(f"max_distance_mm: expected a value > 0, got {self.max_distance_mm}")
        if not (np.isfinite(self.pcp_alpha) and self.pcp_alpha > 0):
            raise InputError(f"pcp_alpha: expected a value > 0, got {self.pcp_alpha}")
        t = tuple(float(x) for x in self.ap_thresholds_mm)
        if not t or not all(np.isfinite(x) and x > 0 for x in t):
            raise InputError(f"ap_thresholds_mm: expected thresholds > 0, got {self.ap_thresholds_mm}")
        return self

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ap_thresholds_mm"] = [float(x) for x in self.ap_thresholds_mm]
        return d


def threshold_label(t: float) -> str:
    return f"{t:g}"


@dataclass
class PeopleScore:
    """Result of :func:`score_people`.

    ``match (F, G)`` the matched prediction row per (frame, GT person) or -1; ``match_error
    (F, G)`` its MPJPE mm (NaN unmatched); ``present (F, G)`` bool; ``track (F, G)`` the
    matched track id or -1; ``pcp (F, G, B)`` / ``pcp_strict`` 1/0/NaN; ``fp (F,)`` unmatched
    predictions per frame; ``switch (F, G)`` bool; ``persons`` the per-person rows; ``overall``
    the overall values; ``ap`` ``{"thresholds_mm", "ap", "recall"}``.
    """

    params: PeopleParams
    gt_ids: list
    match: np.ndarray
    match_error: np.ndarray
    present: np.ndarray
    track: np.ndarray
    pcp: np.ndarray
    pcp_strict: np.ndarray
    fp: np.ndarray
    switch: np.ndarray
    persons: list = field(default_factory=list)
    overall: dict = field(default_factory=dict)
    ap: dict = field(default_factory=dict)


def _mpjpe_matrix(P, Gt):
    """``(R, G)`` MPJPE between rows ``P (R, J, 3)`` and ``Gt (G, J, 3)`` (inf: no common joint)."""
    d = np.sqrt(((P[:, None] - Gt[None]) ** 2).sum(-1))  # (R, G, J)
    ok = np.isfinite(d)
    n = ok.sum(-1)
    s = np.where(ok, d, 0.0).sum(-1)
    return np.where(n > 0, s / np.maximum(n, 1), np.inf), d


def bone_correct(err_a, err_b, length, alpha):
    """``(mean rule, strict rule)`` 1/0 arrays; NaN where ``length`` is NaN; NaN errors -> 0."""
    with np.errstate(invalid="ignore"):
        mean_ok = 0.5 * (err_a + err_b) <= alpha * length
        strict_ok = (err_a <= alpha * length) & (err_b <= alpha * length)
    undef = ~np.isfinite(length)
    return np.where(undef, np.nan, mean_ok.astype(float)), np.where(undef, np.nan, strict_ok.astype(float))


def average_precision(is_tp: np.ndarray, n_gt: int) -> tuple[float, float]:
    """``(AP, recall)`` of ranked detections ``is_tp (N,)`` bool against ``n_gt`` GT instances."""
    if n_gt == 0:
        return float("nan"), float("nan")
    tp = np.cumsum(is_tp)
    fp = np.cumsum(~is_tp)
    if len(tp) == 0:
        return 0.0, 0.0
    recall = tp / n_gt
    precision = tp / (tp + fp)
    env = np.maximum.accumulate(precision[::-1])[::-1]
    r_prev = np.concatenate([[0.0], recall[:-1]])
    return float(np.sum((recall - r_prev) * env)), float(recall[-1])


def score_people(
    pred,
    pred_frame,
    pred_track,
    gt,
    skeleton,
    *,
    gt_frame=None,
    pred_score=None,
    gt_ids=None,
    params: PeopleParams | None = None,
) -> PeopleScore:
    """Match, then compute the multi-person metrics (module doc).

    Shapes: ``pred (R, J, 3)`` mm, ``pred_frame (R,)`` int (values of ``gt_frame``),
    ``pred_track (R,)`` int, ``gt (F, G, J, 3)`` mm, ``gt_frame (F,)`` (default 0..F-1),
    ``pred_score (R,)`` (default 1).
    """
    from scipy.optimize import linear_sum_assignment

    pp = (params or PeopleParams()).validate()
    P = np.asarray(pred, float)
    Gt = np.asarray(gt, float)
    if Gt.ndim != 4 or Gt.shape[-1] != 3:
        raise InputError(f"gt: expected joints3d_gt (F, G, J, 3), got {Gt.shape}")
    F, G, J, _ = Gt.shape
    if P.ndim != 3 or P.shape[1:] != (J, 3):
        raise InputError(f"pred: expected (R, {J}, 3) to match the ground truth's J = {J}, got {P.shape}")
    R = len(P)
    pf = np.asarray(pred_frame).reshape(-1)
    pt = np.asarray(pred_track).reshape(-1).astype(np.int64)
    sc = np.ones(R) if pred_score is None else np.asarray(pred_score, float).reshape(-1)
    for name, a in (("pred_frame", pf), ("pred_track", pt), ("pred_score", sc)):
        if len(a) != R:
            raise InputError(f"{name}: expected {R} values (one per predicted row), got {len(a)}")
    gf = np.arange(F) if gt_frame is None else np.asarray(gt_frame).reshape(-1)
    if len(gf) != F:
        raise InputError(f"gt_frame: expected {F} values, got {len(gf)}")
    pos = {int(x): i for i, x in enumerate(gf)}
    try:
        row_f = np.array([pos[int(x)] for x in pf], dtype=np.int64)
    except KeyError as e:
        raise InputError(
            f"pred_frame: frame_index {e.args[0]} of the tracks is not a frame of the ground truth "
            f"(its frame_index runs {int(gf.min()) if F else 0}..{int(gf.max()) if F else 0}): the files are not aligned"
        ) from None
    bones = np.asarray(skeleton.bones).reshape(-1, 2)
    ia, ib = bones[:, 0], bones[:, 1]
    present = np.isfinite(Gt).all(-1).any(-1)  # (F, G)
    if not present.any():
        raise InputError(f"gt: no ground-truth person is present in any of the {F} frames; nothing scored")
    L = np.sqrt(((Gt[:, :, ia] - Gt[:, :, ib]) ** 2).sum(-1))  # (F, G, B)

    match = np.full((F, G), -1, np.int64)
    merr = np.full((F, G), np.nan)
    track = np.full((F, G), -1, np.int64)
    fp = np.zeros(F, np.int64)
    jerr = np.full((F, G, J), np.nan)  # joint errors of the matched prediction
    nearest = np.full(R, -1, np.int64)  # AP: nearest present GT of each row, and its MPJPE
    nearest_d = np.full(R, np.inf)
    order = np.argsort(row_f, kind="stable")
    bounds = np.searchsorted(row_f[order], np.arange(F + 1))
    gate = pp.max_distance_mm
    for f in range(F):
        rows = order[bounds[f] : bounds[f + 1]]
        if len(rows) == 0:
            continue
        gidx = np.flatnonzero(present[f])
        if len(gidx) == 0:
            fp[f] += len(rows)
            continue
        C, D = _mpjpe_matrix(P[rows], Gt[f, gidx])
        k = np.argmin(C, axis=1)
        nearest[rows] = gidx[k]
        nearest_d[rows] = C[np.arange(len(rows)), k]
        big = np.where(np.isfinite(C), C, 0.0).max(initial=0.0) * 2 + gate * 2 + 1.0
        ri, ci = linear_sum_assignment(np.where(np.isfinite(C) & (C <= gate), C, big))
        good = np.isfinite(C[ri, ci]) & (C[ri, ci] <= gate)
        ri, ci = ri[good], ci[good]
        g = gidx[ci]
        match[f, g] = rows[ri]
        merr[f, g] = C[ri, ci]
        track[f, g] = pt[rows[ri]]
        jerr[f, g] = D[ri, ci]
        fp[f] += len(rows) - len(ri)

    e_a, e_b = jerr[:, :, ia], jerr[:, :, ib]  # NaN where unmatched -> incorrect
    pcp_m, pcp_s = bone_correct(e_a, e_b, L, pp.pcp_alpha)
    pcp_m = np.where(present[..., None], pcp_m, np.nan)
    pcp_s = np.where(present[..., None], pcp_s, np.nan)

    switch = np.zeros((F, G), bool)
    for g in range(G):
        last = None
        for fm in np.flatnonzero(match[:, g] >= 0):
            if last is not None and track[fm, g] != last:
                switch[fm, g] = True
            last = track[fm, g]

    ids = [str(x) for x in (gt_ids if gt_ids is not None else [f"gt_{g}" for g in range(G)])]
    if len(ids) != G:
        raise InputError(f"gt_ids: expected {G} ids, got {len(ids)}")

    def mean_of(x):
        f = np.isfinite(x)
        return float(x[f].mean()) if f.any() else None

    persons = []
    for g in range(G):
        m = match[:, g] >= 0
        tracks = sorted({int(t) for t in track[m, g]})
        persons.append(
            {
                "person": ids[g],
                "n_frames": int(present[:, g].sum()),
                "n_matched": int(m.sum()),
                "recall": float(m.sum() / present[:, g].sum()) if present[:, g].any() else None,
                "mpjpe": mean_of(jerr[:, g]),
                "pcp": mean_of(pcp_m[:, g]),
                "pcp_strict": mean_of(pcp_s[:, g]),
                "id_switches": int(switch[:, g].sum()),
                "n_tracks": len(tracks),
                "tracks": tracks,
            }
        )

    n_gt = int(present.sum())
    rank = np.argsort(-sc, kind="stable")
    ap, rec = [], []
    for t in pp.ap_thresholds_mm:
        claimed = np.zeros((F, G), bool)
        is_tp = np.zeros(R, bool)
        for r in rank:
            gn = nearest[r]
            if gn >= 0 and nearest_d[r] <= t and not claimed[row_f[r], gn]:
                claimed[row_f[r], gn] = True
                is_tp[r] = True
        ap_t, rec_t = average_precision(is_tp[rank], n_gt)
        ap.append(ap_t)
        rec.append(rec_t)

    pers_pcp = [p["pcp"] for p in persons if p["pcp"] is not None]
    pers_pcps = [p["pcp_strict"] for p in persons if p["pcp_strict"] is not None]
    overall = {
        "n_frames": int(F),
        "n_gt_people": int(G),
        "n_gt": n_gt,
        "n_pred": int(R),
        "n_tracks": int(len(np.unique(pt))),
        "n_matched": int((match >= 0).sum()),
        "recall": float((match >= 0).sum() / n_gt),
        "mpjpe": mean_of(jerr),
        "pcp": float(np.mean(pers_pcp)) if pers_pcp else None,
        "pcp_strict": float(np.mean(pers_pcps)) if pers_pcps else None,
        "pcp_pooled": mean_of(pcp_m),
        "pcp_strict_pooled": mean_of(pcp_s),
        "fp_per_frame": float(fp.sum() / F) if F else None,
        "n_fp": int(fp.sum()),
        "id_switches": int(switch.sum()),
    }
    for t, ap_t in zip(pp.ap_thresholds_mm, ap):
        overall[f"ap@{threshold_label(t)}"] = None if not np.isfinite(ap_t) else ap_t
    for t, rec_t in zip(pp.ap_thresholds_mm, rec):
        overall[f"recall@{threshold_label(t)}"] = None if not np.isfinite(rec_t) else rec_t
    return PeopleScore(
        pp,
        ids,
        match,
        merr,
        present,
        track,
        pcp_m,
        pcp_s,
        fp,
        switch,
        persons,
        overall,
        {"thresholds_mm": [float(t) for t in pp.ap_thresholds_mm], "ap": ap, "recall": rec},
    )


PERSON_FIELDS = ["person", "n_frames", "n_matched", "recall", "mpjpe", "pcp", "pcp_strict", "id_switches", "n_tracks"]


def people_fields(params: PeopleParams) -> list[str]:
    """The overall fields of a multi-person report, in their fixed order."""
    ts = [threshold_label(t) for t in params.ap_thresholds_mm]
    return (
        ["n_frames", "n_gt_people", "n_gt", "n_pred", "n_tracks", "n_matched", "recall", "mpjpe", "pcp", "pcp_strict"]
        + ["pcp_pooled", "pcp_strict_pooled", "fp_per_frame", "n_fp", "id_switches"]
        + [f"ap@{t}" for t in ts]
        + [f"recall@{t}" for t in ts]
    )


def row_scores(extra: dict, n_rows: int) -> tuple[np.ndarray, str]:
    """Ranking score ``(R,)`` of predicted rows and its source (module doc)."""
    if "score" in extra and np.shape(extra["score"]) == (n_rows,):
        return np.asarray(extra["score"], float), "score"
    nv = extra.get("n_views")
    if nv is not None and np.shape(nv)[:1] == (n_rows,):
        a = np.asarray(nv, float).reshape(n_rows, -1)
        return a.mean(1), "mean n_views"
    return np.ones(n_rows), "constant 1"


def people_frame_table(res: PeopleScore, frame_index) -> dict:
    """Per (frame, GT person present) rows: ``frame, person, track, mpjpe, pcp, pcp_strict, id_switch``."""
    import warnings

    f, g = np.nonzero(res.present)
    fi = np.asarray(frame_index)[f]
    nb = res.pcp.shape[-1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a person whose bones are all undefined: NaN
        pcp = np.nanmean(res.pcp[f, g], axis=-1) if nb else np.full(len(f), np.nan)
        pcps = np.nanmean(res.pcp_strict[f, g], axis=-1) if nb else np.full(len(f), np.nan)
    return {
        "frame": fi,
        "person": np.array(res.gt_ids)[g],
        "track": res.track[f, g],
        "mpjpe": res.match_error[f, g],
        "pcp": pcp,
        "pcp_strict": pcps,
        "id_switch": res.switch[f, g].astype(int),
    }


def association_scores(gt_person, frame, slot) -> dict:
    """Precision / recall of a cross-view association against the simulation's ``gt_person``.

    ``gt_person (F, V, P)`` the true person of each detection (-1: false positive / empty);
    groups as :func:`ppp_toolkit.association.associate` returns them: ``frame (N,)`` and
    ``slot (N, V)`` (the detection slot of each view, -1 = none).  A group's label is the most
    common true person among its members (ties: the smaller index; -1 when it has no true
    member); when several groups of a frame get one person, the one with most of its
    detections keeps it and the others get -1 (a split person costs precision and recall).
    ``precision`` = members whose true person is their group's label / all members;
    ``recall`` = true detections in a group labelled with their own person / all true
    detections in views where that person is detected in at least 2 views of the frame (a
    person seen by one camera cannot be associated); ``pure_groups`` = share of groups whose
    members all share one true person; ``people_found`` = share of (frame, person) seen in at
    least 2 views that some group is labelled with.
    """
    gp = np.asarray(gt_person)
    F, V, P = gp.shape
    fr = np.asarray(frame, np.int64).reshape(-1)
    sl = np.asarray(slot, np.int64).reshape(len(fr), V)
    G = int(gp.max(initial=-1)) + 1
    seen = np.zeros((F, max(G, 1)), np.int64)  # views in which each person is detected
    for g in range(G):
        seen[:, g] = (gp == g).any(-1).sum(-1)
    member = np.where(sl >= 0, gp[fr[:, None], np.arange(V)[None], np.maximum(sl, 0)], -2)  # (N, V); -2 = no member
    n_members = int((member > -2).sum())
    label = np.full(len(fr), -1, np.int64)
    for n in range(len(fr)):
        m = member[n][member[n] >= 0]
        if len(m):
            label[n] = np.bincount(m).argmax()
    # one group per (frame, person): the one with most of its detections keeps the label, a
    # split-off remainder counts as wrong (precision and recall both pay for a split)
    count = ((member == label[:, None]) & (label[:, None] >= 0)).sum(1)
    best: dict = {}
    for n in np.argsort(-count, kind="stable"):
        if label[n] >= 0:
            key = (int(fr[n]), int(label[n]))
            if key in best:
                label[n] = -1
            else:
                best[key] = n
    agree = (member == label[:, None]) & (label[:, None] >= 0)
    eligible = (gp >= 0) & (seen[np.arange(F)[:, None, None], np.maximum(gp, 0)] >= 2)  # (F, V, P)
    n_true = int(eligible.sum())
    pure = [len(set(member[n][member[n] > -2].tolist())) == 1 and label[n] >= 0 for n in range(len(fr))]
    present2 = seen[:, :G] >= 2
    found = np.zeros_like(present2)
    ok = label >= 0
    found[fr[ok], label[ok]] = True
    return {
        "groups": int(len(fr)),
        "precision": float(agree.sum() / n_members) if n_members else None,
        "recall": float(agree.sum() / n_true) if n_true else None,
        "pure_groups": float(np.mean(pure)) if len(pure) else None,
        "people_found": float((found & present2).sum() / present2.sum()) if present2.any() else None,
    }
