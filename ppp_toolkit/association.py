"""People across views: which detected person of every view is the same person.

The rule (documented in ``data_specs/openpose.md``, "Several people"): in every frame
where some view has several people, each *combination* of one candidate per view is
scored by triangulating its keypoints with the toolkit's one DLT
(:func:`ppp_toolkit.triangulation.dlt.dlt`, confidence-weighted, on undistorted
normalised points from :func:`~ppp_toolkit.triangulation.dlt.normalize_points`) and
measuring the reprojection error; a Viterbi pass over frames adds 2D continuity so that
the same person is kept across views *and* time.

Used by :func:`ppp_toolkit.io.openpose.read_openpose` (a reader only: it calls
:func:`select_people`).  Arrays: ``people (F, V, P, K, 2)`` px (NaN = missing),
``scores (F, V, P, K)`` in [0, 1], ``n_people (F, V)``; ``P`` people slots, ``K`` keypoints.
"""

from __future__ import annotations

import functools
import itertools
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from .cameras import Rig
from .triangulation import dlt as _dlt


@dataclass
class PersonSelectionParams:
    """Hyper-parameters of :func:`select_people` (all in pixels)."""

    missing_penalty_px: float = 50.0  # added per fraction of keypoints that cannot be triangulated
    continuity_weight: float = 0.5  # weight of the 2D motion term between consecutive frames
    continuity_cap_px: float = 100.0  # per-view motion is capped at this before weighting
    max_candidates: int = 3  # most confident people kept per view and frame
    max_combinations: int = 4096  # per frame; candidates are reduced until below


def _normalised_points(rig_mm: Rig, people: np.ndarray) -> np.ndarray:
    """Undistorted normalised image points ``(F, V, P, K, 2)`` of pixels ``people (F, V, P, K, 2)``."""
    F, V, P, K, _ = people.shape
    ca = _dlt.camera_arrays(rig_mm)
    xn = _dlt.normalize_points(people.reshape(F, V, P * K, 2), ca["K"], ca["dist"], rig_mm.cameras)
    return xn.reshape(F, V, P, K, 2)


def _combination_errors(
    xn: np.ndarray, w: np.ndarray, basis: np.ndarray, R: np.ndarray, t: np.ndarray, Kmat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate every keypoint of every combination and reproject it.

    ``xn (N, V, K, 2)`` normalised points (NaN = missing), ``w (N, V, K)`` confidences (0 =
    unused), ``basis`` from :func:`~ppp_toolkit.triangulation.dlt.camera_basis`, ``R, t,
    Kmat`` the rig (mm).  The DLT rows are weighted by ``sqrt(w)`` (the normal equations by
    ``w``).  Returns the reprojection error ``(N, V, K)`` in ideal pixels (NaN where the
    point is unused or not triangulated) and ``n_views (N, K)``.
    """
    X, nview = _dlt.dlt(xn, np.sqrt(w), basis, min_views=2)  # (N, K, 3)
    res, _ = _dlt.residuals(X, xn, R, t)
    err = _dlt.reprojection_error_px(res, Kmat)
    return err, nview


def select_people(people, scores, n_people, rig: Rig, params: PersonSelectionParams | None = None):
    """Choose one person per view and frame.

    Rule (documented in ``data_specs/openpose.md``): in every frame where some view has
    more than one person, each *combination* (one candidate per view that has any) is
    scored by triangulating every keypoint (confidence-weighted DLT over the combination)
    and taking, per view, the median reprojection error (px) of its candidate (or
    ``missing_penalty_px`` if it has no usable point) plus ``missing_penalty_px`` x the
    fraction of keypoints it lacks, averaged over views, plus ``missing_penalty_px`` x the
    fraction of keypoints seen in fewer than two views.  Over time a Viterbi pass adds, between consecutive frames, for each view
    ``continuity_weight x min(median 2D displacement of the candidate, continuity_cap_px)``
    so the same person is kept across views *and* time; the minimum-cost path is chosen.

    Inputs: ``people (F, V, P, K, 2)`` px, ``scores (F, V, P, K)``, ``n_people (F, V)``.
    Returns ``(choice (F, V) int, index into P or -1 for no person; info dict)``.
    """
    prm = params or PersonSelectionParams()
    people = np.asarray(people, dtype=float)
    F, V, P, K, _ = people.shape
    npl = np.minimum(np.asarray(n_people), P)
    # keep the most confident candidates (order by mean score, descending)
    mean_score = np.where(np.arange(P)[None, None, :] < npl[..., None], scores.mean(-1), -np.inf)
    order = np.argsort(-mean_score, axis=-1, kind="stable")  # (F, V, P)
    cap = max(1, prm.max_candidates)
    while cap > 1 and cap**V > prm.max_combinations:
        cap -= 1
    ncand = np.minimum(npl, cap)
    choice = np.where(npl > 0, order[..., 0], -1)
    need = (npl > 1).any(axis=1)
    info = {
        "frames": int(F),
        "frames_needing_choice": int(need.sum()),
        "max_people_in_a_view": int(npl.max()) if npl.size else 0,
        "frames_choice_not_first": 0,
        "views_choice_not_first": 0,
        "rule": "min reprojection error of the per-view combination + 2D continuity (Viterbi)",
        "params": asdict(prm),
    }
    if not need.any():
        info["per_view_not_first"] = [0] * V
        return choice, info

    rig_mm = rig.in_units("mm")
    ca = _dlt.camera_arrays(rig_mm)
    basis = _dlt.camera_basis(ca["R"], ca["t"])

    # candidate tables: cand[f, v, i] = person index of the i-th candidate (or -1)
    cand = np.where(np.arange(P)[None, None, :] < ncand[..., None], order, -1)
    # per frame the list of states (combinations) and their unary costs
    states: list[np.ndarray] = [None] * F
    unary: list[np.ndarray] = [None] * F
    for f in np.nonzero(~need)[0]:
        states[f] = choice[f][None, :]
        unary[f] = np.zeros(1)
    need_idx = np.nonzero(need)[0]
    sig = [tuple(int(x) for x in np.maximum(ncand[f], 1)) for f in need_idx]
    xn_all = _normalised_points(rig_mm, people[need_idx])  # (Fc, V, P, K, 2)
    for s in sorted(set(sig)):
        grp = np.array([i for i, g in enumerate(sig) if g == s])
        fr = need_idx[grp]
        combos = np.array(list(itertools.product(*[range(n) for n in s])), dtype=int)  # (C, V)
        pid = cand[fr][:, np.arange(V)[None, :], combos]  # (G, C, V) person ids (-1 none)
        has = pid >= 0
        pidc = np.maximum(pid, 0)
        G = len(fr)
        gi = np.arange(G)[:, None, None]
        vi = np.arange(V)[None, None, :]
        xn = xn_all[grp][gi, vi, pidc]  # (G, C, V, K, 2)
        w = scores[fr][gi, vi, pidc] * has[..., None]  # (G, C, V, K)
        ok = np.isfinite(xn).all(-1) & (w > 0)
        w = np.where(ok, w, 0.0)
        Cn = combos.shape[0]
        err, nview = _combination_errors(
            np.where(ok[..., None], xn, np.nan).reshape(G * Cn, V, K, 2),
            w.reshape(G * Cn, V, K),
            basis,
            ca["R"],
            ca["t"],
            ca["K"],
        )
        err = err.reshape(G, Cn, V, K)
        tri = nview.reshape(G, Cn, K) >= 2
        err = np.where(ok & tri[:, :, None, :], err, np.nan)
        with np.errstate(all="ignore"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                e_v = np.nanmedian(err, axis=-1)  # (G, C, V)
        # a view's term: its median error, or the penalty when its candidate adds no usable point;
        # plus the penalty times the fraction of keypoints that candidate lacks (an empty or
        # partial "person" must not win by constraining nothing)
        pen = prm.missing_penalty_px
        term = np.where(np.isfinite(e_v), e_v, pen) + pen * (1.0 - ok.mean(-1))
        nv = np.maximum(has.sum(-1), 1)
        e = np.where(has, term, 0.0).sum(-1) / nv  # (G, C) mean over views with a candidate
        frac_missing = 1.0 - tri.mean(-1)
        cost = e + pen * frac_missing
        for g, f in enumerate(fr):
            states[f] = pid[g]
            unary[f] = cost[g]

    # Viterbi over frames with the continuity term
    def disp(f1, f0):
        """(C1, C0) pairwise cost between the states of frame f1 and frame f0 = f1 - 1."""
        s1, s0 = states[f1], states[f0]
        tot = np.zeros((len(s1), len(s0)))
        for v in range(V):
            p1 = np.unique(s1[:, v])
            p0 = np.unique(s0[:, v])
            if (p1 < 0).all() or (p0 < 0).all():
                continue
            A = people[f1, v][np.maximum(p1, 0)]  # (n1, K, 2)
            B = people[f0, v][np.maximum(p0, 0)]  # (n0, K, 2)
            d = np.linalg.norm(A[:, None] - B[None], axis=-1)  # (n1, n0, K)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                dm = np.nanmedian(d, axis=-1)
            dm = np.where(np.isfinite(dm), np.minimum(dm, prm.continuity_cap_px), 0.0)
            dm[p1 < 0, :] = 0.0
            dm[:, p0 < 0] = 0.0
            i1 = np.searchsorted(p1, s1[:, v])
            i0 = np.searchsorted(p0, s0[:, v])
            tot += dm[i1][:, i0]
        return prm.continuity_weight * tot

    acc = unary[0].copy()
    back = [None] * F
    for f in range(1, F):
        if len(states[f]) == 1 and len(states[f - 1]) == 1:
            back[f] = np.zeros(1, dtype=int)
            acc = unary[f] + acc
            continue
        tot = acc[None, :] + disp(f, f - 1)  # (C_f, C_{f-1})
        back[f] = np.argmin(tot, axis=1)
        acc = unary[f] + tot[np.arange(len(states[f])), back[f]]
    k = int(np.argmin(acc))
    for f in range(F - 1, -1, -1):
        choice[f] = states[f][k]
        if f > 0:
            k = int(back[f][k])
    first = np.where(npl > 0, 0, -1)
    differs = (choice != first) & (npl > 0)
    info["frames_choice_not_first"] = int(differs.any(1).sum())
    info["views_choice_not_first"] = int(differs.sum())
    info["per_view_not_first"] = [int(x) for x in differs.sum(0)]
    return choice, info


# ============================================================================ several people
@dataclass
class AssociationParams:
    """Hyper-parameters of :func:`associate` (pixels are rescaled to a focal length of 1150 px,
    so they mean the same for any camera).

    ``epipolar_px``: two detections of different views may be one person when the trimmed
    mean (best 75 %) of the symmetric epipolar distances of their common joints is below this
    (robust to a few wild joints); ``min_common_joints``
    joints with confidence > 0 in both are needed.  ``reproj_px``: a member of a group whose
    median reprojection error to the group's triangulation exceeds this is dropped (then the
    group is triangulated again).  ``min_views``: a group needs this many views.  Anatomy
    (what only a prior gives): a group is rejected when fewer than ``min_plausible_bones`` of
    its bones (those whose joints reproject within ``reproj_px``) have a length within
    ``bone_ratio`` of the reference (the prior's median bone lengths) -- e.g. two different
    people's halves triangulated together.  ``merge_mm``: two
    groups of one frame whose triangulated poses are within this (median over joints) are one
    person (split by the threshold, or detected twice in a view) and are merged (where both
    have a detection in a view, the one with more joints is kept).
    """

    epipolar_px: float = 40.0
    min_common_joints: int = 4
    reproj_px: float = 40.0
    min_views: int = 2
    bone_ratio: float = 0.5
    min_plausible_bones: float = 0.6
    reference_bones_mm: tuple | None = None  # None: the shipped prior's median bone lengths
    merge_mm: float = 150.0  # groups of one frame whose poses are this close are one person


def prior_bones(prior) -> tuple | None:
    """The median bone lengths (mm) of a prior bundle (None = the shipped prior), or None."""
    if prior is None:
        return _shipped_bones()
    b = getattr(prior, "sections", {}).get("bones")
    return None if b is None else tuple(float(x) for x in np.asarray(b["median"], float))


@functools.lru_cache(maxsize=1)
def _shipped_bones() -> tuple | None:
    from .priors.bundle import load_prior

    return prior_bones(load_prior(None))


def _reference_bones(skeleton, params: AssociationParams) -> np.ndarray:
    ref = params.reference_bones_mm if params.reference_bones_mm is not None else _shipped_bones()
    ref = np.asarray(ref if ref is not None else [], float)
    if ref.shape != (skeleton.n_bones,):
        return np.full(skeleton.n_bones, np.nan)  # another skeleton: no anatomy test
    return ref


def masked_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median over the last axis of the entries where ``mask`` (the lower middle value for an
    even count; NaN where none): a sort, no NaN-aware reductions."""
    s = np.sort(np.where(mask, values, np.inf), axis=-1)
    n = mask.sum(-1)
    k = np.maximum(n - 1, 0) // 2
    m = np.take_along_axis(s, k[..., None], axis=-1)[..., 0]
    return np.where(n > 0, m, np.nan)


def masked_trimmed_mean(values: np.ndarray, mask: np.ndarray, keep: float = 0.75) -> np.ndarray:
    """Mean over the last axis of the smallest ``ceil(keep x n)`` entries where ``mask`` (NaN
    where none): robust to a few wild values, stricter than the median."""
    s = np.sort(np.where(mask, values, np.inf), axis=-1)
    n = mask.sum(-1)
    m = np.maximum(np.ceil(keep * n).astype(np.int64), 1)
    c = np.cumsum(np.where(np.isfinite(s), s, 0.0), axis=-1)
    tot = np.take_along_axis(c, (m - 1)[..., None], axis=-1)[..., 0]
    return np.where(n > 0, tot / m, np.nan)


def _essentials(rig_mm: Rig):
    """``E[a, b] (V, V, 3, 3)`` with ``x_bᵀ E x_a = 0`` for normalised points of one 3D point."""
    R = np.stack([c.R for c in rig_mm.cameras]).astype(float)
    t = np.stack([c.t for c in rig_mm.cameras]).astype(float)
    V = len(R)
    E = np.zeros((V, V, 3, 3))
    for a in range(V):
        for b in range(V):
            if a == b:
                continue
            Rab = R[b] @ R[a].T
            tab = t[b] - Rab @ t[a]
            tx = np.array([[0, -tab[2], tab[1]], [tab[2], 0, -tab[0]], [-tab[1], tab[0], 0]])
            E[a, b] = tx @ Rab
    return E


def epipolar_distances(xn: np.ndarray, ok: np.ndarray, E: np.ndarray, min_common: int) -> np.ndarray:
    """Trimmed-mean symmetric epipolar distance (normalised units; the best 75 % of the common
    joints) between every pair of detections of
    every pair of views: ``xn (F, V, P, J, 2)``, ``ok (F, V, P, J)`` -> ``D (F, V, P, V, P)``
    (inf where fewer than ``min_common`` joints are seen in both, or within one view)."""
    F, V, P, J, _ = xn.shape
    h = np.concatenate([np.where(ok[..., None], xn, 0.0), np.ones((F, V, P, J, 1))], -1)  # (F, V, P, J, 3)
    D = np.full((F, V, P, V, P), np.inf)
    for a in range(V):
        for b in range(a + 1, V):
            la = h[:, a] @ E[a, b].T  # lines in b of a's points (F, P, J, 3)
            lb = h[:, b] @ E[a, b]  # lines in a of b's points (F, Q, J, 3)
            hb = h[:, b][:, None]
            la_ = la[:, :, None]
            num = hb[..., 0] * la_[..., 0]  # x_bᵀ E x_a (F, P, Q, J), three terms (no 5-D temporary)
            num += hb[..., 1] * la_[..., 1]
            num += hb[..., 2] * la_[..., 2]
            np.abs(num, out=num)
            da = num / np.maximum(np.hypot(la[..., 0], la[..., 1]), 1e-12)[:, :, None, :]
            db = num / np.maximum(np.hypot(lb[..., 0], lb[..., 1]), 1e-12)[:, None, :, :]
            both = ok[:, a][:, :, None, :] & ok[:, b][:, None, :, :]  # (F, P, Q, J)
            n = both.sum(-1)
            d = masked_trimmed_mean(0.5 * (da + db), both)  # robust to a few wild joints
            d = np.where(n >= min_common, d, np.inf)
            D[:, a, :, b, :] = d
            D[:, b, :, a, :] = d.transpose(0, 2, 1)
    return D


def cluster_detections(D: np.ndarray, thr: float) -> list[tuple[int, list[tuple[int, int]]]]:
    """Greedy complete-linkage clustering of every frame's detections at once: ``D (F, V, P, V, P)``
    pairwise distances; edges below ``thr`` are taken in increasing order within each frame; a
    cluster holds at most one detection per view and every pair of its members is below
    ``thr`` (cycle consistency across views: no chaining).  Returns ``[(frame, [(view, slot),
    ...]), ...]`` for the clusters of two or more detections.

    The candidate edges of all frames are found and sorted in one vectorised pass; the merge
    is one loop over those edges (a handful per person and frame)."""
    F, V, P = D.shape[:3]
    upper = np.triu(np.ones((V, V), bool), 1)[None, :, None, :, None]
    f, a, p, b, q = np.nonzero(upper & (D < thr))
    order = np.lexsort((D[f, a, p, b, q], f))
    out: list[tuple[int, list[tuple[int, int]]]] = []
    cur = -1
    cid: dict[tuple[int, int], int] = {}
    members: dict[int, list[tuple[int, int]]] = {}
    nxt = 0
    for i in order.tolist():
        fi = int(f[i])
        if fi != cur:
            out.extend((cur, m) for m in members.values())
            cur, cid, members = fi, {}, {}
        u, v = (int(a[i]), int(p[i])), (int(b[i]), int(q[i]))
        cu, cv = cid.get(u, -1), cid.get(v, -1)
        if cu >= 0 and cu == cv:
            continue
        mu = members[cu] if cu >= 0 else [u]
        mv = members[cv] if cv >= 0 else [v]
        if len(mu) > 1 or len(mv) > 1:
            views_u = {m[0] for m in mu}
            if any(m[0] in views_u for m in mv):
                continue  # two detections of one view cannot be one person
            Df = D[fi]
            if not all(Df[x[0], x[1], y[0], y[1]] < thr for x in mu for y in mv):
                continue  # not consistent with every member (no chaining across views)
        for c in (cu, cv):
            if c >= 0:
                members.pop(c)
        new = mu + mv
        members[nxt] = new
        for m in new:
            cid[m] = nxt
        nxt += 1
    out.extend((cur, m) for m in members.values())
    return [(fr, m) for fr, m in out if fr >= 0]


def _merge_coincident(fr, sl, X, merge_mm: float):
    """For groups of one frame whose poses are within ``merge_mm`` (median over joints):
    ``target (N,)`` = the group each merges into (itself if none); None when nothing merges.
    The candidate pairs of all frames are tested at once (groups sorted by frame)."""
    N = len(fr)
    if merge_mm <= 0 or N < 2:
        return None
    n_max = int(np.max(np.bincount(fr - fr.min()))) if N else 1
    pi, pj = [], []
    for k in range(1, n_max):  # pairs (i, i + k) of one frame: k < the most groups in a frame
        i = np.flatnonzero(fr[: N - k] == fr[k:])
        pi.append(i)
        pj.append(i + k)
    if not pi:
        return None
    pi, pj = np.concatenate(pi), np.concatenate(pj)
    e = np.linalg.norm(X[pi] - X[pj], axis=-1)  # (pairs, J)
    close = masked_median(e, np.isfinite(e)) < merge_mm
    if not close.any():
        return None
    target = np.arange(N)
    for a, b in sorted(zip(pi[close].tolist(), pj[close].tolist())):
        ra = target[a]
        if target[b] == b:  # (a view in both: one person detected twice there, e.g. split in two)
            target[b] = ra
    return target


def _merged_slots(sl, target, fr, n_joints):
    """The slots of every group with those of the groups merged into it; where both have a
    detection in a view, the one with more joints (``n_joints (F, V, P)``) is kept."""
    out = sl.copy()
    V = sl.shape[1]
    for j in np.flatnonzero(target != np.arange(len(target))):
        i = target[j]
        nj = np.where(sl[j] >= 0, n_joints[fr[j], np.arange(V), np.maximum(sl[j], 0)], -1)
        ni = np.where(out[i] >= 0, n_joints[fr[i], np.arange(V), np.maximum(out[i], 0)], -1)
        out[i] = np.where(nj > ni, sl[j], out[i])
    return out


def associate(people, params: AssociationParams | None = None) -> dict:
    """Group the 2D people of all views into 3D people, frame by frame.

    ``people``: :class:`ppp_toolkit.people.PeoplePredictions`.  Affinity: the trimmed mean
    (best 75 %) of the symmetric epipolar distances of the common joints (undistorted, in px at f = 1150);
    clusters: greedy complete linkage (one detection per view; every pair consistent); then
    every group is triangulated (confidence-weighted DLT), members with a median reprojection
    error above ``reproj_px`` are dropped, and a group with fewer than ``min_views`` views
    or implausible bone lengths (see :class:`AssociationParams`) is rejected.

    Returns ``{"frame": (N,), "slot": (N, V) person slot per view or -1, "pose": (N, J, 3)
    mm, "views": (N,), "rejected": int, "unassigned": int}``.
    """
    prm = params or AssociationParams()
    kp = np.asarray(people.keypoints2d, float)
    conf = np.asarray(people.confidence, float)
    F, V, P, J, _ = kp.shape
    rig_mm = people.rig.in_units("mm")
    ca = _dlt.camera_arrays(rig_mm)
    scale = 1150.0 / np.mean([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in rig_mm.cameras])
    xn = _normalised_points(rig_mm, kp)
    ok = np.isfinite(xn).all(-1) & (conf > 0)
    E = _essentials(rig_mm)
    D = epipolar_distances(xn, ok, E, prm.min_common_joints) * 1150.0  # px at f = 1150
    present = ok.any(-1)  # (F, V, P)
    clusters = [c for c in cluster_detections(D, prm.epipolar_px) if len(c[1]) >= prm.min_views]
    clusters.sort(key=lambda c: c[0])
    fr = np.array([c[0] for c in clusters], np.int64)
    sl = -np.ones((len(clusters), V), np.int64)
    for i, (_, cl) in enumerate(clusters):
        for v, pp in cl:
            sl[i, v] = pp
    n_det = int(present.sum())
    if len(fr) == 0:
        return {"frame": fr, "slot": sl, "pose": np.zeros((0, J, 3)), "views": fr, "rejected": 0, "unassigned": n_det}
    # verify every group at once: triangulate, drop members that do not fit, anatomy
    basis = _dlt.camera_basis(ca["R"], ca["t"])
    vi = np.arange(V)[None, :]

    def tri(sl):
        s0 = np.maximum(sl, 0)
        x = np.where((sl >= 0)[..., None, None], xn[fr[:, None], vi, s0], np.nan)  # (N, V, J, 2)
        w = np.where((sl >= 0)[..., None], conf[fr[:, None], vi, s0], 0.0)
        w = np.where(np.isfinite(x).all(-1), w, 0.0)
        X, _ = _dlt.dlt(x, np.sqrt(w), basis, min_views=2)
        res, _ = _dlt.residuals(X, x, ca["R"], ca["t"])
        err = _dlt.reprojection_error_px(res, ca["K"]) * scale  # (N, V, J)
        return X, err

    X, err = tri(sl)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(err, axis=-1)  # (N, V)
    drop = (sl >= 0) & ~(med <= prm.reproj_px)
    if drop.any():
        sl = np.where(drop, -1, sl)
        X, err = tri(sl)
    # one person split into groups of disjoint views (a pair just above the epipolar threshold):
    # groups of one frame whose 3D poses coincide are one person
    target = _merge_coincident(fr, sl, X, prm.merge_mm)
    if target is not None:
        keep0 = target == np.arange(len(fr))
        fr, sl = fr[keep0], _merged_slots(sl, target, fr, ok.sum(-1))[keep0]
        X, err = tri(sl)
    nv = (sl >= 0).sum(1)
    keep = nv >= prm.min_views
    ref = _reference_bones(people.skeleton, prm)
    if np.isfinite(ref).all():
        bones = people.skeleton.bones
        L = np.linalg.norm(X[:, bones[:, 1]] - X[:, bones[:, 0]], axis=-1)  # (N, B)
        # only the joints the views agree on (a wild 2D joint makes a wild bone, not a wrong group)
        jerr = masked_median(np.moveaxis(err, 1, -1), np.isfinite(np.moveaxis(err, 1, -1)))  # (N, J)
        jok = jerr <= prm.reproj_px
        with np.errstate(all="ignore"):
            r = L / ref[None]
        known = np.isfinite(L) & jok[:, bones[:, 0]] & jok[:, bones[:, 1]]
        good = known & (np.abs(r - 1) <= prm.bone_ratio)
        frac = good.sum(1) / np.maximum(known.sum(1), 1)
        keep &= (frac >= prm.min_plausible_bones) & (known.sum(1) >= 3)
    rejected = int((~keep).sum())
    fr, sl, X, nv = fr[keep], sl[keep], X[keep], nv[keep]
    used = int((sl >= 0).sum())
    return {"frame": fr, "slot": sl, "pose": X, "views": nv, "rejected": rejected, "unassigned": n_det - used}


@dataclass
class TrackingParams:
    """Hyper-parameters of :func:`track`.

    ``max_distance_mm``: a group may continue a track when the median distance of their
    joints is below this plus ``speed_mm_per_s`` x the time since the track was last seen;
    ``max_gap_s``: a track unseen for longer is closed (a short occlusion keeps the id);
    ``reid_bone_tolerance``, ``max_reid_gap_s``: a tracklet starting at most that long after
    another ended, whose median bone lengths match within this relative tolerance (mean over
    bones), continues it (a person leaving and re-entering keeps the id; 0 = off);
    ``min_track_frames``: a track of fewer groups is spurious (an association error or a
    ghost seen consistently for an instant): its groups get id -1 and are not reconstructed.
    """

    max_distance_mm: float = 400.0
    speed_mm_per_s: float = 3000.0
    max_gap_s: float = 1.0
    reid_bone_tolerance: float = 0.05
    max_reid_gap_s: float = 30.0
    min_track_frames: int = 3


def track(groups: dict, people, params: TrackingParams | None = None) -> np.ndarray:
    """Track ids ``(N,)`` (-1: a spurious short track) for the groups of :func:`associate` (frames in order; Hungarian
    assignment on the median 3D joint distance per frame, gated; see :class:`TrackingParams`)."""
    from scipy.optimize import linear_sum_assignment

    prm = params or TrackingParams()
    fr, X = groups["frame"], groups["pose"]
    N = len(fr)
    ids = -np.ones(N, np.int64)
    if N == 0:
        return ids
    fps = float(people.fps)
    bones = people.skeleton.bones
    with np.errstate(all="ignore"):
        L = np.linalg.norm(X[:, bones[:, 1]] - X[:, bones[:, 0]], axis=-1)  # (N, B)
    active: dict[int, dict] = {}  # id -> {"pose", "frame"}
    nxt = 0
    bounds = np.flatnonzero(np.diff(fr)) + 1
    for idx in np.split(np.arange(N), bounds):  # one frame at a time
        f = int(fr[idx[0]])
        for k in [k for k, tr in active.items() if (f - tr["frame"]) / fps > prm.max_gap_s]:
            active.pop(k)  # closed: only re-identification can continue it (_stitch)
        keys = list(active)
        if keys:
            T = np.stack([active[k]["pose"] for k in keys])  # (K, J, 3)
            e = np.sqrt(((X[idx][:, None] - T[None]) ** 2).sum(-1))  # (n, K, J)
            d = masked_median(e, np.isfinite(e))  # over the joints both have: robust to wild joints
            gap = np.array([(f - active[k]["frame"]) / fps for k in keys])
            gate = prm.max_distance_mm + prm.speed_mm_per_s * gap
            cost = np.where(np.isfinite(d) & (d < gate[None]), d, 1e12)
            r, c = linear_sum_assignment(cost)
            for i, j in zip(r, c):
                if cost[i, j] < 1e12:
                    ids[idx[i]] = keys[j]
        for i in idx[ids[idx] < 0]:  # a new tracklet (maybe someone seen before: stitched below)
            ids[i], nxt = nxt, nxt + 1
        for i in idx:
            k = int(ids[i])
            tr = active.setdefault(k, {})
            prev = tr.get("pose")
            tr["pose"] = np.where(np.isfinite(X[i]), X[i], prev if prev is not None else X[i])
            tr["frame"] = f
    ids = _stitch(ids, fr, L, fps, prm)
    if prm.min_track_frames > 1:
        u, cnt = np.unique(ids, return_counts=True)
        short = u[cnt < prm.min_track_frames]
        if len(short):
            ids = np.where(np.isin(ids, short), -1, ids)
            ok = ids >= 0
            _, first_idx = np.unique(ids[ok], return_index=True)  # renumber the rest 0..
            order = ids[ok][np.sort(first_idx)]
            remap = {int(k): i for i, k in enumerate(order)}
            ids = np.array([remap.get(int(k), -1) for k in ids], np.int64)
    return ids


def _stitch(ids: np.ndarray, fr: np.ndarray, L: np.ndarray, fps: float, prm: TrackingParams) -> np.ndarray:
    """Re-identification: a tracklet that starts after another ended (no overlap in time, a gap
    of at most ``max_reid_gap_s``) continues it when their median bone lengths agree within
    ``reid_bone_tolerance`` (mean relative difference over bones); best matches first, each
    tracklet continued at most once.  Ids are then renumbered 0.. in order of appearance."""
    u = np.unique(ids)
    if len(u) > 1 and prm.reid_bone_tolerance > 0:
        first = {k: fr[ids == k].min() for k in u}
        last = {k: fr[ids == k].max() for k in u}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = {k: np.nanmedian(L[ids == k], axis=0) for k in u}
        cand = []
        for a in u:
            for b in u:
                gap = (first[b] - last[a]) / fps
                if a == b or not 0 < gap <= prm.max_reid_gap_s:
                    continue
                with np.errstate(all="ignore"):
                    r = np.abs(med[b] / med[a] - 1)
                    rel = r[np.isfinite(r)].mean() if np.isfinite(r).any() else np.nan
                if np.isfinite(rel) and rel <= prm.reid_bone_tolerance:
                    cand.append((rel, int(a), int(b)))
        root = {int(k): int(k) for k in u}
        taken_from, taken_to = set(), set()
        for _, a, b in sorted(cand):
            if a in taken_from or b in taken_to or root[a] == root[b]:
                continue
            ca = [k for k in root if root[k] == root[a]]
            cb = [k for k in root if root[k] == root[b]]
            if any(first[x] <= last[y] and first[y] <= last[x] for x in ca for y in cb):
                continue  # the two chains overlap in time: two people
            taken_from.add(a)
            taken_to.add(b)
            for k in cb:
                root[k] = root[a]
        ids = np.array([root[int(k)] for k in ids], np.int64)
    # renumber in order of first appearance
    _, first_idx = np.unique(ids, return_index=True)
    order = ids[np.sort(first_idx)]
    remap = {int(k): i for i, k in enumerate(order)}
    return np.array([remap[int(k)] for k in ids], np.int64)
