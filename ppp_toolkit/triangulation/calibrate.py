"""Self-calibration of HT from a first pass over the data: robust scale and the person's shape.

Two things HT needs are properties of the *recording*, not of the training data, and are
measured here on a first-pass robust AT over a sample of frames (every sequence's frames,
evenly spaced, at most :data:`SAMPLE_FRAMES` per sequence):

1. **Robust scale** (:func:`residual_scale`): the Cauchy scale of the IRLS view
   down-weighting is ``c × σ̂`` (bounded), ``σ̂`` = the median angular residual of a plain
   AT fit, each point's residual corrected for the degrees of freedom the fit absorbs (a
   joint seen in ``n`` views fits 3 unknowns with ``2n`` rows: ``× √(2n / (2n - 3))``).
   ``c`` (:data:`SCALE_FACTOR`) keeps the scale of the simulated ``typical`` preset at the
   fixed default it had before (10 px at f = 1150); real detections, whose median residual
   is ~1.5-2× larger, get a proportionally wider scale.
2. **The person's mean shape** (:func:`person_means`): the prior's mean pose is the CMU
   training mean, in CMU joint definitions and proportions; a detector's pelvis, hips,
   shoulders and head sit elsewhere, and a person has their own proportions.  Per sequence,
   the robust per-joint median of the first-pass poses in the canonical body frame
   (root-relative, yaw removed, up-aligned; the frame HT applies the prior in) replaces
   every hop's mean (:meth:`.holistic.HolisticModel.q_for`); the subspaces and weights of
   the base prior stay.  Joints seen (in ``min_views`` views) in fewer than
   ``min_frames`` sampled frames keep the base prior's mean; a sequence with fewer than
   ``min_frames`` frames is not adapted at all.

Everything here is numpy on at most a few thousand frames per call (not a hot path).
"""

from __future__ import annotations

import warnings

import numpy as np

#: at most this many evenly spaced frames of each sequence are used for the first pass
SAMPLE_FRAMES = 512
#: robust scale = SCALE_FACTOR × the corrected median angular residual of plain AT; chosen so
#: that the simulated ``typical`` preset (CMU 03 through the S9 rig) keeps the fixed scale of
#: earlier versions, REFERENCE_SCALE (numbers: reports/ht_real.md)
SCALE_FACTOR = 2.43
#: the fixed scale of earlier versions (10 px at f = 1150), which "auto" reproduces on the
#: simulated ``typical`` preset; used where no first pass exists (the torch HT layer)
REFERENCE_SCALE = 0.0087
#: bounds of the data-driven scale, rad (normalised image units): 3.5 px and 60 px at f = 1150
SCALE_BOUNDS = (0.003, 0.052)


def sample_frames(seq_id: np.ndarray, per_sequence: int = SAMPLE_FRAMES) -> np.ndarray:
    """Indices ``(N,)`` (sorted) of at most ``per_sequence`` evenly spaced frames of every
    sequence; ``seq_id (F,)`` int labels (any order, sequences need not be contiguous)."""
    seq_id = np.asarray(seq_id)
    F = len(seq_id)
    if F == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(seq_id, kind="stable")
    ids, start, count = np.unique(seq_id[order], return_index=True, return_counts=True)
    take = np.minimum(count, per_sequence)
    # k-th of take[s] samples of sequence s -> position start + floor(k * count / take)
    rep = np.repeat(np.arange(len(ids)), take)
    k = np.arange(int(take.sum())) - np.repeat(np.cumsum(take) - take, take)
    pos = start[rep] + (k * count[rep]) // take[rep]
    return np.sort(order[pos])


def residual_scale(
    rx: np.ndarray,
    ry: np.ndarray,
    n_views: np.ndarray,
    used: np.ndarray,
    factor: float = SCALE_FACTOR,
    bounds=SCALE_BOUNDS,
) -> tuple[float, dict]:
    """Data-driven robust scale from first-pass residuals.

    ``rx, ry (V, N)`` angular residuals (normalised image units) of every view's point
    against the plain AT joint, ``n_views (N,)`` views that joint was solved with, ``used
    (V, N)`` the points that took part.  Returns ``(scale, info)``; ``info`` has the
    corrected median residual ``median_residual`` (rad), the number of points and which
    bound was hit (None: neither).  With no usable point the scale is the geometric mean of
    the bounds and ``info["points"] == 0``.  (:func:`residual_values` then
    :func:`scale_from_median`: a caller with the residuals in blocks takes the median itself.)
    """
    e = residual_values(rx, ry, n_views, used)
    return scale_from_median(float(np.median(e)) if e.size else None, int(e.size), factor, bounds)


def residual_values(rx: np.ndarray, ry: np.ndarray, n_views: np.ndarray, used: np.ndarray) -> np.ndarray:
    """The corrected angular residuals ``(n,)`` of :func:`residual_scale`'s usable points
    (those its median is taken over)."""
    n = np.asarray(n_views, float)
    with np.errstate(all="ignore"):
        corr = np.sqrt(2 * n / (2 * n - 3))
        e = np.hypot(rx, ry) * corr[None, :]
    ok = used & np.isfinite(e) & (n >= 2)[None, :]
    return e[ok]


def scale_from_median(med: float | None, points: int, factor: float = SCALE_FACTOR, bounds=SCALE_BOUNDS):
    """:func:`residual_scale` from the median ``med`` of the ``points`` residual values (None /
    0 when there are none)."""
    lo, hi = float(bounds[0]), float(bounds[1])
    if not points or med is None:
        return float(np.sqrt(lo * hi)), {"median_residual": None, "points": 0, "bounded": None}
    raw = factor * med
    scale = float(np.clip(raw, lo, hi))
    bounded = None if lo <= raw <= hi else ("lower" if raw < lo else "upper")
    return scale, {"median_residual": float(med), "points": int(points), "bounded": bounded}


def canonical_poses(X: np.ndarray, skeleton, yaw_rotations) -> tuple[np.ndarray, np.ndarray]:
    """``X (F, J, 3)`` poses in an up-aligned world (+z up) -> canonical ``Z (F, J, 3)``
    (root-relative, yaw removed with ``yaw_rotations``, the HT convention) and ``own (F,)``
    (the frame had its own yaw)."""
    c, s, own = yaw_rotations(X, skeleton)
    D = X - X[:, skeleton.root : skeleton.root + 1]
    Z = np.empty_like(D)
    Z[..., 0] = c[:, None] * D[..., 0] + s[:, None] * D[..., 1]
    Z[..., 1] = c[:, None] * D[..., 1] - s[:, None] * D[..., 0]
    Z[..., 2] = D[..., 2]
    return Z, own


def person_means(
    Z: np.ndarray,
    ok: np.ndarray,
    seq_id: np.ndarray,
    n_seq: int,
    seq_frames: np.ndarray,
    base_mean: np.ndarray,
    min_frames: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sequence mean shape: the per-joint, per-coordinate median of canonical poses.

    ``Z (N, J, 3)`` canonical first-pass poses of the sampled frames, ``ok (N, J)`` usable
    joints (finite, root finite, own yaw, seen in ``min_views`` views), ``seq_id (N,)`` the
    sampled frames' sequences in ``[0, n_seq)``, ``seq_frames (n_seq,)`` every sequence's
    total frame count, ``base_mean (J, 3)`` the base prior's mean pose.

    Returns ``means (n_seq, J, 3)`` mm, ``adapted (n_seq,)`` bool (sequence long enough)
    and ``from_data (n_seq, J)`` bool (joint taken from the data, else from ``base_mean``).
    The root is 0 in every mean.  A loop over sequences (not frames).
    """
    N, J, _ = Z.shape
    means = np.broadcast_to(base_mean, (n_seq, J, 3)).copy()
    adapted = np.asarray(seq_frames) >= int(min_frames)
    from_data = np.zeros((n_seq, J), bool)
    order = np.argsort(seq_id, kind="stable")
    ids, start, count = np.unique(seq_id[order], return_index=True, return_counts=True)
    for s, a, k in zip(ids, start, count):
        if not adapted[s]:
            continue
        idx = order[a : a + k]
        Zs = np.where(ok[idx][..., None], Z[idx], np.nan)
        cnt = ok[idx].sum(0)
        enough = cnt >= min(int(min_frames), len(idx))
        if not enough.any():
            adapted[s] = False
            continue
        with warnings.catch_warnings():  # all-NaN joints: their median is not used
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(Zs, axis=0)
        means[s][enough] = med[enough]
        from_data[s] = enough
    return means, adapted, from_data
