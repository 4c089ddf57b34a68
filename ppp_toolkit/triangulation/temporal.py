"""Optional temporal smoothing of triangulated 3D trajectories (zero-phase Butterworth).

Every triangulation method of the toolkit works frame by frame.  :func:`smooth_poses` is a
post-processing step over time, the one users of the field expect (Pose2Sim filters its
output with a zero-phase Butterworth low-pass):

1. **Sequences.**  Frames are split into contiguous sequences, and nothing is ever filtered
   across a boundary: a boundary is where the ``sequences`` label (e.g. the trial /
   ``action``) changes, or where ``frame_index`` does not advance by the sequence's usual
   step (a step ``<= 0`` or ``> 1.5 x`` the median positive step of that labelled run; the
   usual step may be > 1, e.g. 4 for 120 fps mocap imported at 30 fps).
2. **Robust step** (``robust=True``).  Isolated gross 3D outliers (a joint thrown far away
   for 1-2 frames) are detected per joint with a rotation-invariant, unit-free Hampel-type
   test and treated as missing for the low-pass: for frame ``f`` let
   ``s_f = median_{0<|k|<=h} |X_f - X_{f+k}|`` (3D distances to the ``2h`` neighbours,
   ``h = hampel_window // 2``, mirror padding at the sequence ends); ``f`` is an outlier when
   ``s_f > hampel_k * median_{|k|<=h} s_{f+k}``.  A gross spike is far from all its
   neighbours, while each neighbour is far from only one frame, so one bad frame does not
   hide itself nor flag its neighbours.  Flagged values are replaced (by the low-pass of the
   interpolated trajectory), not set to NaN.  Sequences shorter than ``hampel_window`` frames
   skip this step.
3. **Low-pass.**  Per sequence, the whole ``(n, J*3)`` block at once: missing values (NaN
   input and flagged outliers) are linearly interpolated along time (held constant before
   the first / after the last valid frame of a joint), the least-squares straight line of
   each column is removed, ``scipy.signal.sosfiltfilt`` (Butterworth, ``order``, cut-off
   ``cutoff_hz`` in Hz at ``fps`` frames per second; odd padding) is applied, and the line
   is added back.  Removing the line first makes constant and linear trajectories pass
   exactly (ends included) and removes the ramp transient at the sequence ends; the filter
   is linear with unit DC gain, so the result is equivariant to rigid motions and to a
   change of units.  The zero-phase (forward-backward) filter has amplitude response
   ``|H(f)|^2 = 1 / (1 + (tan(pi f / fps) / tan(pi cutoff / fps))^(2 order))``: -6 dB at the
   cut-off.  Sequences shorter than scipy's default padding (``3 * (2 * sections + 1)``
   frames, 15 for order 4) are filtered with reduced padding ``n - 1``; sequences of fewer
   than 3 frames are returned unchanged.
4. **Missing values.**  NaN in, NaN out: every joint that was NaN in the input is NaN in the
   output (the interpolation is used only to run the filter), unless ``max_gap > 0``, in
   which case interior gaps of at most ``max_gap`` frames are filled with the smoothed
   interpolation (gaps at the ends of a sequence always stay NaN).  NaN never spreads to
   other frames or joints; a joint with fewer than 2 valid frames in a sequence is returned
   as it was.

Units: any (mm in the library); nothing here depends on the unit.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..sequences import split_runs

METHODS = ("butterworth",)
DEFAULTS = {"order": 4, "robust": True, "hampel_window": 7, "hampel_k": 3.0, "max_gap": 0}


def split_sequences(n_frames: int, sequences=None, frame_index=None) -> list[tuple[int, int]]:
    """Contiguous sequences as ``[(start, stop), ...]`` (``stop`` exclusive), in frame order
    (:func:`ppp_toolkit.sequences.split_runs`: labels change or ``frame_index`` jumps)."""
    return split_runs(n_frames, sequences, frame_index, what="smooth_poses: sequences")


def butterworth_gain(freq_hz, fps: float, cutoff_hz: float, order: int = 4):
    """Amplitude response of the zero-phase (forward-backward) digital Butterworth filter."""
    r = np.tan(np.pi * np.asarray(freq_hz, float) / fps) / np.tan(np.pi * cutoff_hz / fps)
    return 1.0 / (1.0 + r ** (2 * order))


def _fill_linear(Y: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation along axis 0 of ``Y (n, C)`` from ``valid`` rows, per column,
    constant beyond the first / last valid row (columns with no valid row -> 0).  Vectorised."""
    n = Y.shape[0]
    ar = np.arange(n)[:, None]
    prev = np.maximum.accumulate(np.where(valid, ar, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(valid, ar, n)[::-1], axis=0)[::-1]
    has_p, has_n = prev >= 0, nxt < n
    p = np.where(has_p, prev, np.where(has_n, nxt, 0))
    q = np.where(has_n, nxt, p)
    p = np.where(has_p, p, q)
    cols = np.arange(Y.shape[1])[None, :]
    Y0 = np.where(valid, Y, 0.0)
    yp, yq = Y0[p, cols], Y0[q, cols]
    span = np.where(q > p, q - p, 1)
    w = np.where(q > p, (ar - p) / span, 0.0)
    out = yp + w * (yq - yp)
    return np.where(valid, Y, out)


def _gap_length(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each missing entry of ``valid (n, C)``: the length of its gap and whether the gap is
    interior (valid entries on both sides)."""
    n = valid.shape[0]
    ar = np.arange(n)[:, None]
    prev = np.maximum.accumulate(np.where(valid, ar, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(valid, ar, n)[::-1], axis=0)[::-1]
    return nxt - prev - 1, (prev >= 0) & (nxt < n)


def hampel_flags(X: np.ndarray, window: int = 7, k: float = 3.0) -> np.ndarray:
    """Isolated 3D outliers of one sequence ``X (n, J, 3)`` -> ``(n, J)`` bool (module doc, step 2).

    NaN joints are ignored (never flagged, never counted as neighbours).
    """
    n = X.shape[0]
    h = int(window) // 2
    if h < 1 or n < 2 * h + 1:
        return np.zeros(X.shape[:2], bool)
    Xp = np.pad(X, ((h, h), (0, 0), (0, 0)), mode="reflect")
    offs = [o for o in range(-h, h + 1) if o != 0]
    D = np.stack([np.linalg.norm(X - Xp[h + o : h + o + n], axis=-1) for o in offs])  # (2h, n, J)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices of missing joints
            s = np.nanmedian(D, axis=0)  # (n, J)
            sp = np.pad(s, ((h, h), (0, 0)), mode="reflect")
            ref = np.nanmedian(np.stack([sp[h + o : h + o + n] for o in range(-h, h + 1)]), axis=0)
        return s > k * ref  # NaN compares False


def _padlen(sos: np.ndarray) -> int:
    ntaps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * ntaps


def smooth_poses(
    poses: np.ndarray,
    fps: float,
    cutoff_hz: float,
    sequences=None,
    frame_index=None,
    method: str = "butterworth",
    order: int = 4,
    robust: bool = True,
    hampel_window: int = 7,
    hampel_k: float = 3.0,
    max_gap: int = 0,
    return_info: bool = False,
):
    """Zero-phase low-pass of 3D trajectories, per contiguous sequence (see the module doc).

    Parameters
    ----------
    poses : (F, J, 3) float, any unit (mm in the library); NaN = missing.
    fps : frames per second of the rows of ``poses``.
    cutoff_hz : cut-off frequency in Hz (``0 < cutoff_hz < fps / 2``): the same meaning at
        any frame rate.
    sequences : (F,) labels or None (one sequence); ``frame_index`` : (F,) ints or None.
    method : "butterworth" (the only one).
    order : Butterworth order (4).
    robust : replace isolated gross outliers first (Hampel-type test, ``hampel_window``
        frames, threshold ``hampel_k``).
    max_gap : interior NaN gaps of at most this many frames are filled (0: NaN stays NaN).
    return_info : also return ``{"sequences", "unfiltered_sequences", "outliers", "filled"}``.

    Returns
    -------
    (F, J, 3) float, the smoothed poses (a new array); ``(poses, info)`` with ``return_info``.
    """
    from scipy.signal import butter, sosfiltfilt

    X = np.asarray(poses, dtype=float)
    if X.ndim != 3 or X.shape[-1] != 3:
        raise InputError(f"smooth_poses: poses: expected shape (F, J, 3), got {X.shape}")
    if method not in METHODS:
        raise InputError(f"smooth_poses: method: expected one of {', '.join(METHODS)}, got '{method}'")
    fps = float(fps)
    cutoff_hz = float(cutoff_hz)
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"smooth_poses: fps: expected a positive number, got {fps}")
    if not (0 < cutoff_hz < fps / 2):
        raise InputError(f"smooth_poses: cutoff: expected 0 < cutoff < fps/2 = {fps / 2:g} Hz, got {cutoff_hz:g} Hz")
    if int(order) < 1:
        raise InputError(f"smooth_poses: order: expected an integer >= 1, got {order}")
    F, J, _ = X.shape
    sos = butter(int(order), cutoff_hz / (fps / 2), btype="low", output="sos")
    pad_default = _padlen(sos)
    out = X.copy()
    seqs = split_sequences(F, sequences, frame_index)
    info = {
        "sequences": len(seqs),
        "unfiltered_sequences": 0,
        "outliers": 0,
        "filled": 0,
        "reduced_padding_sequences": 0,
    }
    for a, b in seqs:  # a loop over sequences only
        n = b - a
        if n < 3:
            info["unfiltered_sequences"] += 1
            continue
        Xs = X[a:b]
        fin = np.isfinite(Xs).all(-1)  # (n, J)
        flags = (
            hampel_flags(np.where(fin[..., None], Xs, np.nan), hampel_window, hampel_k)
            if robust
            else np.zeros_like(fin)
        )
        flags &= fin
        info["outliers"] += int(flags.sum())
        use = fin & ~flags
        ok_joint = use.sum(0) >= 2  # (J,)
        valid = np.repeat(use, 3, axis=1)  # (n, J*3), joint-major like the reshape
        Y = _fill_linear(np.where(valid, Xs.reshape(n, J * 3), 0.0), valid)
        # remove each column's least-squares line (exact pass of linear motion, no end ramp)
        t = np.arange(n, dtype=float) - (n - 1) / 2
        slope = (t @ Y) / (t @ t)
        mean = Y.mean(0)
        trend = mean[None] + t[:, None] * slope[None]
        padlen = pad_default if n > pad_default else n - 1
        if padlen < pad_default:
            info["reduced_padding_sequences"] += 1
        Z = sosfiltfilt(sos, Y - trend, axis=0, padtype="odd", padlen=padlen) + trend
        Z = Z.reshape(n, J, 3)
        keep_nan = ~fin
        if max_gap > 0:
            glen, interior = _gap_length(fin)
            fill = ~fin & interior & (glen <= int(max_gap))
            keep_nan &= ~fill
            info["filled"] += int((fill & ok_joint[None]).sum())
        res = np.where(keep_nan[..., None], np.nan, Z)
        res[:, ~ok_joint] = Xs[:, ~ok_joint]
        out[a:b] = res
    return (out, info) if return_info else out
