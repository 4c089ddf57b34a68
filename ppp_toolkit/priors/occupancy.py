"""Occupancy matrices of joint angles: which (theta, phi) cells a joint can reach.

One :class:`OccupancyMatrix` per angle joint, a boolean grid over the sphere of child-bone
directions (``theta`` polar in ``[0, 180°]``, ``phi`` azimuth in ``[-180°, 180°)``, see
``priors.angles``), learned from training poses:

1. ``counts_ (n_theta, n_phi)``: training angles per cell (cells of ``bin_deg`` degrees);
2. ``raw = counts_ >= min_count``;
3. ``occupied_ = dilation(closing(raw, disk(closing_radius)), disk(dilation_radius))``
   (``scipy.ndimage``), so the continuous feasible region between training samples is
   covered and a small margin is added around it;
4. ``join_poles``: the first and the last ``theta`` row each touch a pole, where ``phi``
   is meaningless (a straight elbow or knee has ``theta`` ~ 0 and a noise azimuth); their
   cell centres lie within one bin of each other on the sphere, so a polar row with any
   occupied cell is made fully occupied.

The morphology respects the sphere's topology: ``phi`` wraps around, and a step over a
pole (``theta`` < 0 or > 180°) lands on the same ``theta`` row on the opposite azimuth
(``phi + 180°``).  Disks are measured in cells (the grid is equiangular, so a disk is
narrower in true angle near the poles).  Follows scikit-learn conventions:
``__init__`` stores hyper-parameters, ``fit`` returns ``self``, fitted attributes end in
``_``, :meth:`contains` before ``fit`` raises :class:`~ppp_toolkit.errors.NotFittedError`.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..errors import InputError, NotFittedError

#: defaults chosen by measurement on held-out subject 03 (reports/ppp.md)
DEFAULT_BIN_DEG = 10.0
DEFAULT_CLOSING_RADIUS = 2
DEFAULT_DILATION_RADIUS = 1
DEFAULT_MIN_COUNT = 2


def disk(radius: int) -> np.ndarray:
    """Boolean disk footprint ``(2r+1, 2r+1)`` of cells with ``dx² + dy² <= r²``."""
    r = int(radius)
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return (x * x + y * y) <= r * r


def _pad_sphere(A: np.ndarray, r: int) -> np.ndarray:
    """Pad ``A (n_theta, n_phi)`` by ``r`` cells with the sphere's neighbours."""
    if r == 0:
        return A
    n_phi = A.shape[1]
    half = n_phi // 2
    rr = min(r, A.shape[0])
    top = np.roll(A[:rr][::-1], half, axis=1)
    bottom = np.roll(A[-rr:][::-1], half, axis=1)
    B = np.concatenate([top, A, bottom], axis=0)
    if rr < r:  # tiny grids: pad the rest with zeros
        B = np.pad(B, ((r - rr, r - rr), (0, 0)))
    return np.pad(B, ((0, 0), (r, r)), mode="wrap")


def _morph(op, A: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return A
    P = _pad_sphere(A, radius)
    out = op(P, structure=disk(radius))
    return out[radius:-radius, radius:-radius]


def smooth(raw: np.ndarray, closing_radius: int, dilation_radius: int, join_poles: bool = True) -> np.ndarray:
    """Closing with ``disk(closing_radius)``, dilation with ``disk(dilation_radius)``, then
    (``join_poles``) a polar row with any occupied cell becomes fully occupied."""
    A = np.asarray(raw, dtype=bool)
    A = _morph(ndimage.binary_dilation, A, closing_radius)
    A = _morph(ndimage.binary_erosion, A, closing_radius)
    A = _morph(ndimage.binary_dilation, A, dilation_radius)
    if join_poles:
        A = A.copy()
        for r in (0, -1):
            if A[r].any():
                A[r] = True
    return A


class OccupancyMatrix:
    """Occupancy of one joint's (theta, phi) angles.

    Parameters: ``bin_deg`` cell size in degrees (180 / bin_deg must be an integer and
    360 / bin_deg even), ``closing_radius`` / ``dilation_radius`` disk radii in cells
    (0 = skip), ``min_count`` training samples a cell needs to count as seen,
    ``join_poles`` fill a polar row that has any occupied cell (step 4 above).

    Fitted attributes: ``counts_ (n_theta, n_phi)`` int64, ``occupied_ (n_theta, n_phi)``
    bool, ``n_samples_`` int.
    """

    def __init__(
        self,
        bin_deg: float = DEFAULT_BIN_DEG,
        closing_radius: int = DEFAULT_CLOSING_RADIUS,
        dilation_radius: int = DEFAULT_DILATION_RADIUS,
        min_count: int = DEFAULT_MIN_COUNT,
        join_poles: bool = True,
    ):
        self.bin_deg = bin_deg
        self.closing_radius = closing_radius
        self.dilation_radius = dilation_radius
        self.min_count = min_count
        self.join_poles = join_poles

    # ------------------------------------------------------------------ grid
    def _grid(self) -> tuple[int, int]:
        b = float(self.bin_deg)
        if not (0 < b <= 90):
            raise InputError(f"occupancy: bin_deg must be in (0, 90], got {b}")
        nt, npf = 180.0 / b, 360.0 / b
        if abs(nt - round(nt)) > 1e-9 or round(npf) % 2:
            raise InputError(f"occupancy: 180 / bin_deg must be an integer and 360 / bin_deg even, got bin_deg = {b}")
        for name in ("closing_radius", "dilation_radius"):
            if int(getattr(self, name)) < 0:
                raise InputError(f"occupancy: {name} must be >= 0, got {getattr(self, name)}")
        return int(round(nt)), int(round(npf))

    def cell_index(self, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(i_theta, i_phi, finite)`` for angles ``(..., 2)`` radians (indices are clipped into
        the grid; where an angle is NaN they are meaningless and ``finite`` is False)."""
        nt, npf = self._grid()
        a = np.asarray(angles, dtype=float)
        t, p = a[..., 0], a[..., 1]
        finite = np.isfinite(t + p)
        inv = 1.0 / np.deg2rad(float(self.bin_deg))
        with np.errstate(invalid="ignore"):  # NaN -> int is undefined; masked by ``finite``
            it = np.clip((t * inv).astype(np.int64), 0, nt - 1)  # theta >= 0: truncation = floor
            ip = np.floor((p + np.pi) * inv).astype(np.int64)
        ip = np.where(ip >= npf, ip - npf, ip)  # phi = +180 deg wraps onto -180 deg
        ip = np.clip(ip, 0, npf - 1)
        return it, ip, finite

    # ------------------------------------------------------------------ fit
    def partial_fit(self, angles: np.ndarray) -> "OccupancyMatrix":
        """Add angles ``(N, 2)`` (radians; NaN rows ignored) to the counts and re-smooth."""
        nt, npf = self._grid()
        if not hasattr(self, "counts_"):
            self.counts_ = np.zeros((nt, npf), dtype=np.int64)
            self.n_samples_ = 0
        a = np.asarray(angles, dtype=float).reshape(-1, 2)
        it, ip, finite = self.cell_index(a)
        flat = np.bincount((it * npf + ip)[finite], minlength=nt * npf)
        self.counts_ += flat.reshape(nt, npf)
        self.n_samples_ += int(finite.sum())
        self._smooth()
        return self

    def fit(self, angles: np.ndarray) -> "OccupancyMatrix":
        """Fit on angles ``(N, 2)`` radians; returns ``self``."""
        for k in ("counts_", "occupied_", "n_samples_"):
            self.__dict__.pop(k, None)
        return self.partial_fit(angles)

    def _smooth(self):
        raw = self.counts_ >= max(int(self.min_count), 1)
        self.occupied_ = smooth(raw, int(self.closing_radius), int(self.dilation_radius), bool(self.join_poles))

    # ------------------------------------------------------------------ use
    def _check(self):
        if not hasattr(self, "occupied_"):
            raise NotFittedError("OccupancyMatrix is not fitted yet; call fit(angles) first")

    def contains(self, angles: np.ndarray) -> np.ndarray:
        """Boolean ``(...)``: is each angle pair ``(..., 2)`` inside the occupancy (NaN -> False)."""
        self._check()
        it, ip, finite = self.cell_index(angles)
        return self.occupied_.ravel()[it * self.occupied_.shape[1] + ip] & finite

    def area_fraction(self) -> float:
        """Share of the sphere's solid angle covered by ``occupied_`` (0..1)."""
        self._check()
        nt, npf = self.occupied_.shape
        edges = np.linspace(0.0, np.pi, nt + 1)
        row = (np.cos(edges[:-1]) - np.cos(edges[1:])) / 2.0 / npf  # solid angle / 4π per cell
        return float((self.occupied_ * row[:, None]).sum())

    # ------------------------------------------------------------------ I/O
    def get_params(self) -> dict:
        return {
            "bin_deg": float(self.bin_deg),
            "closing_radius": int(self.closing_radius),
            "dilation_radius": int(self.dilation_radius),
            "min_count": int(self.min_count),
            "join_poles": bool(self.join_poles),
        }

    def to_arrays(self) -> dict:
        self._check()
        d = {
            "occupied": self.occupied_.astype(np.uint8),
            "counts": self.counts_.astype(np.int64),
            "n_samples": np.int64(self.n_samples_),
        }
        d.update({k: np.asarray(v) for k, v in self.get_params().items()})
        d["join_poles"] = np.uint8(self.join_poles)
        return d

    @classmethod
    def from_arrays(cls, d: dict, where: str = "occupancy") -> "OccupancyMatrix":
        try:
            o = cls(
                float(d["bin_deg"]),
                int(d["closing_radius"]),
                int(d["dilation_radius"]),
                int(d["min_count"]),
                bool(d.get("join_poles", 1)),
            )
            occ = np.asarray(d["occupied"]).astype(bool)
            counts = np.asarray(d["counts"]).astype(np.int64)
        except KeyError as e:
            raise InputError(
                f"{where}: missing key {e} (expected occupied, counts, bin_deg, closing_radius, dilation_radius, min_count)"
            ) from None
        nt, npf = o._grid()
        if occ.shape != (nt, npf) or counts.shape != (nt, npf):
            raise InputError(
                f"{where}: expected occupancy of shape ({nt}, {npf}) for bin_deg {o.bin_deg}, got {occ.shape}"
            )
        o.occupied_, o.counts_ = occ, counts
        o.n_samples_ = int(d.get("n_samples", counts.sum()))
        return o
