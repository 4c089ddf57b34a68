"""PPP@R: the percentage of plausible poses.

A frame is *plausible at R* when

- every bone's length is within ``R`` of its reference: ``|len / ref - 1| <= R``, and
- every selected joint angle lies inside that joint's occupancy matrix.

The reference length is the ground truth's bone length in that frame (when a ground truth
is given), else the per-subject median of the predicted bone lengths ("self-referenced
PPP", :func:`self_reference`), or the prior's median (:class:`~ppp_toolkit.priors.bones.BoneStats`).

Pure functions: shapes ``lengths``/``ref`` ``(F, B)`` mm (``ref`` may be ``(B,)``),
``inside`` ``(F, A)`` bool (angles inside the occupancy; computed by
:class:`~ppp_toolkit.priors.plausibility.PlausibilityPrior`).  A frame with any NaN bone or
angle is *not evaluable*: it is never plausible and is counted separately (``finite``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError


def check_R(R) -> float:
    r = float(R)
    if not (np.isfinite(r) and r > 0):
        raise InputError(f"R must be a number > 0 (a relative bone-length tolerance such as 0.2), got {R}")
    return r


def bone_deviation(lengths: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``|lengths / ref - 1|`` ``(F, B)``; NaN where either is NaN or ``ref <= 0``."""
    L = np.asarray(lengths, dtype=float)
    r = np.asarray(ref, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = L / r
        dev -= 1.0
        np.abs(dev, out=dev)
    bad = ~(r > 0)
    if bad.any():
        dev[np.broadcast_to(bad, dev.shape)] = np.nan
    return dev


def self_reference(lengths: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
    """Reference lengths ``(F, B)``: the median over each group's frames (e.g. per subject)
    of the finite lengths of each bone; NaN where a group has none."""
    L = np.asarray(lengths, dtype=float)
    if groups is None:
        groups = np.zeros(len(L), dtype=int)
    groups = np.asarray(groups)
    import warnings

    names, codes = np.unique(groups, return_inverse=True)
    ref = np.empty_like(L)  # every frame belongs to one group
    for k in range(len(names)):
        m = codes == k if len(names) > 1 else slice(None)
        sub = L[m]
        if np.isfinite(sub).all():
            ref[m] = _median_rows(np.array(sub.T, order="C"))  # much faster than nanmedian
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN bone -> NaN reference
            ref[m] = np.nanmedian(sub, axis=0)
    return ref


def _median_rows(A: np.ndarray) -> np.ndarray:
    """Exact median of every row of a scratch array ``A (B, n)`` (partitioned in place)."""
    n = A.shape[1]
    if n % 2:
        A.partition(n // 2, axis=1)
        return A[:, n // 2].copy()
    A.partition([n // 2 - 1, n // 2], axis=1)
    return 0.5 * (A[:, n // 2 - 1] + A[:, n // 2])


@dataclass
class PPPResult:
    """Per-frame plausibility at one ``R``.

    ``bone_fail (F, B)`` bool: that bone outside ``R`` (or NaN); ``angle_fail (F, A)``
    bool: that angle outside the occupancy (or NaN); ``bones_ok``/``angles_ok``/
    ``plausible``/``finite`` ``(F,)`` bool.  ``finite``: every bone and angle is defined.
    """

    R: float
    bone_fail: np.ndarray
    angle_fail: np.ndarray
    bones_ok: np.ndarray
    angles_ok: np.ndarray
    plausible: np.ndarray
    finite: np.ndarray


def plausibility(
    deviation: np.ndarray, inside: np.ndarray, R: float, angle_finite: np.ndarray | None = None
) -> PPPResult:
    """Per-frame PPP at ``R`` from bone deviations ``(F, B)`` and angle occupancy ``(F, A)``.

    ``angle_finite (F, A)`` marks defined angles (default: all); undefined ones count as
    failing and make the frame not evaluable.
    """
    R = check_R(R)
    dev = np.asarray(deviation, dtype=float)
    ins = np.asarray(inside, dtype=bool)
    if dev.ndim != 2 or ins.ndim != 2 or len(dev) != len(ins):
        raise InputError(f"plausibility: expected deviation (F, B) and inside (F, A), got {dev.shape} and {ins.shape}")
    afin = np.ones_like(ins) if angle_finite is None else np.asarray(angle_finite, dtype=bool)
    bone_fin = np.isfinite(dev)
    with np.errstate(invalid="ignore"):
        bone_fail = ~(dev <= R)  # NaN -> fail
    angle_fail = ~ins | ~afin
    bones_ok = ~bone_fail.any(1)
    angles_ok = ~angle_fail.any(1)
    finite = bone_fin.all(1) & afin.all(1)
    return PPPResult(R, bone_fail, angle_fail, bones_ok, angles_ok, bones_ok & angles_ok, finite)
