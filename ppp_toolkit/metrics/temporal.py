"""Quality over time without ground truth: bone-length variation, jitter, stable bones.

A person's bones do not change length and their joints do not shake.  These measures need
no ground truth, so they apply to real recordings too (``ppp score`` with or without
``--gt``); per-frame methods (AT, HT) show varying bones and jitter that temporal methods
(HT + smoothing, ``--method sht``) remove.

Per sequence (the toolkit's one rule, :func:`ppp_toolkit.sequences.split_runs`: the
(subject, action) label changes or ``frame_index`` jumps), for poses ``X (F, J, 3)`` mm:

- **bone-length variation** ``bone_cv``: ``RMS over (frame, bone) of ℓ_fb / ℓ̄_b − 1`` with
  ``ℓ̄_b`` the sequence's mean length of bone ``b`` (for one bone and one sequence this is its
  coefficient of variation; pooled over bones and frames as the root of the mean square);
  a share (shown in %), lower is better.
- **jitter** ``jitter``: mean over (frame, joint) of ``‖a‖`` mm/s², the acceleration by the
  central second difference ``(X_{t+1} − 2 X_t + X_{t−1}) · fps²`` at the interior frames of
  each sequence (all three frames finite); ``fps`` is the rate of the file's rows.
- **stable bones** ``bone_stable@R``: share of all frames whose every bone is finite and
  within ``|ℓ_fb / med_b − 1| <= R`` of the sequence's median length ``med_b``.

Per-frame statistics are additive (sums and counts per frame), so groups and streamed chunks
of whole sequences combine exactly (:mod:`.scoring`).
"""

from __future__ import annotations

import warnings

import numpy as np

from ..priors.bones import bone_lengths
from ..sequences import split_runs
from ..skeleton import Skeleton


def frame_stats(X: np.ndarray, skeleton: Skeleton, R, sequences=None, frame_index=None, fps=None) -> dict:
    """The per-frame statistics of the module's measures for poses ``X (F, J, 3)`` mm.

    Returns ``{"bcv_sq": (F,), "bcv_n": (F,), "acc_sum": (F,), "acc_n": (F,),
    "stable": (nR, F) bool}``: the sum of ``(ℓ/ℓ̄ − 1)²`` over the frame's finite bones and
    their count, the sum of ``‖a‖`` mm/s² over its joints with a finite acceleration and their
    count (0 everywhere when ``fps`` is None), and whether all its bones are within each R of
    the sequence's median.  ``skeleton``: the poses' (its bones); ``sequences (F,)``: labels;
    ``frame_index (F,)``: jumps end a sequence."""
    X = np.asarray(X, float)
    F = X.shape[0]
    L = bone_lengths(X, skeleton)  # (F, B) mm
    fin = np.isfinite(L)
    runs = split_runs(F, sequences, frame_index, what="sequences")
    mean = np.full_like(L, np.nan)
    med = np.full_like(L, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a bone never finite in a sequence
        for a, b in runs:  # one sequence at a time (vectorised over its frames and bones)
            mean[a:b] = np.nanmean(L[a:b], axis=0)
            med[a:b] = np.nanmedian(L[a:b], axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = L / mean - 1.0
        dev = np.abs(L / med - 1.0)
    ok = fin & np.isfinite(rel)
    out = {
        "bcv_sq": np.where(ok, rel * rel, 0.0).sum(1),
        "bcv_n": ok.sum(1).astype(np.int64),
        "stable": np.stack([(fin & (np.where(np.isfinite(dev), dev, np.inf) <= r)).all(1) for r in R]),
    }
    acc_sum = np.zeros(F)
    acc_n = np.zeros(F, np.int64)
    if fps is not None and F >= 3:
        interior = np.zeros(F, bool)
        for a, b in runs:
            interior[a + 1 : b - 1] = True
        a2 = np.zeros_like(X)
        a2[1:-1] = (X[2:] - 2.0 * X[1:-1] + X[:-2]) * float(fps) ** 2
        acc = np.linalg.norm(a2, axis=-1)  # (F, J) mm/s²
        good = interior[:, None] & np.isfinite(acc)
        acc_sum = np.where(good, acc, 0.0).sum(1)
        acc_n = good.sum(1).astype(np.int64)
    out["acc_sum"] = acc_sum
    out["acc_n"] = acc_n
    return out
