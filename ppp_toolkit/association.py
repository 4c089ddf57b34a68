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
