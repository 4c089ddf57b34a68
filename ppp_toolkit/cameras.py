"""Pinhole cameras with OpenCV distortion, and camera rigs.

Conventions (see ``../shared/GUIDE.md``):

- world -> camera: ``x_cam = R @ X + t``; pixels ``= K @ (distort(x_cam / z))``.
- distortion ``[k1, k2, p1, p2, k3]`` (OpenCV's radial-tangential model).
- A :class:`Rig` carries its world ``units`` (``"mm"`` or ``"m"``); ``t`` is stored in
  those units so that reading and writing a file is exact.  The library works in
  millimetres: use :meth:`Rig.in_units` ("mm") before triangulating.

Calibration files (Human3.6M JSON, anipose / Pose2Sim TOML) are read and written by
:mod:`ppp_toolkit.io.calibration` (``read_rig``, ``read_h36m_json``, ``read_toml``,
``write_toml``); this module holds the geometry only and imports no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import distortion as _distortion
from .errors import InputError

UNIT_SCALE_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def unit_scale(src: str, dst: str = "mm", what: str = "units") -> float:
    """Factor that converts a length in ``src`` units to ``dst`` units."""
    for u in (src, dst):
        if u not in UNIT_SCALE_TO_MM:
            raise InputError(f"{what}: unknown unit '{u}'; expected one of {', '.join(UNIT_SCALE_TO_MM)}")
    return UNIT_SCALE_TO_MM[src] / UNIT_SCALE_TO_MM[dst]


def rodrigues_to_matrix(rvec) -> np.ndarray:
    """Rotation vector ``(3,)`` (axis * angle, radians) -> rotation matrix ``(3, 3)``."""
    r = np.asarray(rvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-15:
        return np.eye(3)
    k = r / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * Kx + (1 - math.cos(theta)) * (Kx @ Kx)


def matrix_to_rodrigues(R) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` -> rotation vector ``(3,)`` (robust near 0 and pi)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Attributes: ``K (3,3)``, ``R (3,3)`` world->camera, ``t (3,)`` in the rig's units,
    ``dist (5,)`` OpenCV ``[k1,k2,p1,p2,k3]``, ``image_size (2,)`` = (width, height) px,
    ``name``.  ``rvec`` keeps the Rodrigues vector a file gave, so writing it back is exact.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    image_size: np.ndarray = field(default_factory=lambda: np.array([np.nan, np.nan]))
    name: str = "cam"
    rvec: np.ndarray | None = None
    #: format-specific extras kept only so that writing a file back is exact
    #: (TOML: ``key`` = section name, ``n_dist`` = number of distortion values given,
    #: ``extra`` = unknown keys of the section).  Never used by the geometry.
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        n = f"camera '{self.name}'"
        arrs = {}
        for key in ("K", "R", "t", "dist", "image_size"):
            try:
                arrs[key] = np.asarray(getattr(self, key), dtype=float)
            except (TypeError, ValueError):
                raise InputError(f"{n}: {key} is not an array of numbers ({getattr(self, key)!r})") from None
        K, R = arrs["K"], arrs["R"]
        t = arrs["t"].reshape(-1)
        d = arrs["dist"].reshape(-1)
        if d.size < 5:
            d = np.concatenate([d, np.zeros(5 - d.size)])
        size = arrs["image_size"].reshape(-1)
        object.__setattr__(self, "name", str(self.name))
        meta = dict(self.meta or {})
        R = _orthonormalized(R, n, meta)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "dist", d)
        object.__setattr__(self, "image_size", size)
        object.__setattr__(self, "meta", meta)
        self.validate()
        if self.rvec is not None:
            rv = np.asarray(self.rvec, dtype=float).reshape(-1)
            if rv.shape != (3,) or not np.all(np.isfinite(rv)):
                raise InputError(f"{n}: rvec must be 3 finite values (a Rodrigues vector), got {rv.tolist()}")
            # keep the file's Rodrigues vector only while it still describes R
            if np.abs(rodrigues_to_matrix(rv) - self.R).max() > 1e-9:
                rv = None
            object.__setattr__(self, "rvec", rv)

    def validate(self) -> None:
        """Raise :class:`InputError` naming the camera if any parameter is invalid.

        Checks: shapes ``K (3,3)``, ``R (3,3)``, ``t (3,)``, ``dist (5,)``,
        ``image_size (2,)``; finite values; ``K`` upper triangular with last row
        ``[0, 0, 1]`` and non-zero focal lengths; ``R`` a proper rotation
        (``|R^T R - I| <= 1e-6`` and ``det R = 1 +- 1e-6``; a matrix off by up to
        :data:`ROTATION_TOLERANCE` was already re-orthonormalised when the camera was made);
        image size positive (or NaN = unknown).
        """
        n = f"camera '{self.name}'"
        for key, a, shape in (("K", self.K, (3, 3)), ("R", self.R, (3, 3)), ("t", self.t, (3,))):
            if a.shape != shape:
                raise InputError(f"{n}: {key}: expected shape {shape}, got {a.shape}")
        if self.dist.shape != (5,):
            raise InputError(f"{n}: dist: distortion must have at most 5 values [k1,k2,p1,p2,k3], got {self.dist.size}")
        if self.image_size.shape != (2,):
            raise InputError(
                f"{n}: image_size: expected 2 values (width, height) in pixels, got {self.image_size.size}"
            )
        for key, a in (("K", self.K), ("R", self.R), ("t", self.t), ("dist", self.dist)):
            if not np.all(np.isfinite(a)):
                raise InputError(f"{n}: {key} has non-finite values ({a.tolist()})")
        if self.K[0, 0] == 0 or self.K[1, 1] == 0:
            raise InputError(f"{n}: K has zero focal length (fx={self.K[0, 0]}, fy={self.K[1, 1]})")
        if np.abs(self.K[2] - [0.0, 0.0, 1.0]).max() > 1e-12 or self.K[1, 0] != 0:
            raise InputError(
                f"{n}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]; got rows {self.K[1].tolist()}, {self.K[2].tolist()}"
            )
        err = np.abs(self.R.T @ self.R - np.eye(3)).max()
        det = np.linalg.det(self.R)
        if err > 1e-6 or abs(det - 1) > 1e-6:
            raise InputError(
                f"{n}: R is not a rotation (|R^T R - I| = {err:.2e}, det = {det:.6f}; expected 0 and 1, "
                f"|R^T R - I| <= {ROTATION_TOLERANCE:g} is accepted and re-orthonormalised)"
            )
        sz = self.image_size
        if np.any(np.isinf(sz)) or np.any(sz[np.isfinite(sz)] <= 0):
            raise InputError(
                f"{n}: image_size must be positive (width, height) in pixels or NaN if unknown, got {sz.tolist()}"
            )

    @property
    def width(self) -> float:
        return float(self.image_size[0])

    @property
    def height(self) -> float:
        return float(self.image_size[1])

    def in_image(self, uv, margin: float = 0.0) -> np.ndarray:
        """``(...,)`` bool: pixel ``(..., 2)`` lies in ``[-margin, size + margin]`` (False for NaN).

        With an unknown image size (NaN) every finite pixel counts as inside.
        """
        uv = np.asarray(uv, dtype=float)
        w, h = self.image_size
        w = np.inf if np.isnan(w) else w
        h = np.inf if np.isnan(h) else h
        u, v = uv[..., 0], uv[..., 1]
        return (u >= -margin) & (u <= w + margin) & (v >= -margin) & (v <= h + margin)

    # ----------------------------------------------------------------- geometry
    @property
    def P(self) -> np.ndarray:
        """Projection matrix ``K [R | t]`` ``(3, 4)`` (ignores distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates ``(3,)``: ``-R^T t``."""
        return -self.R.T @ self.t

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    def world_to_camera(self, X) -> np.ndarray:
        """``(..., 3)`` world points -> ``(..., 3)`` camera coordinates."""
        return np.asarray(X, dtype=float) @ self.R.T + self.t

    def distort_normalized(self, xy) -> np.ndarray:
        """Apply the OpenCV model to normalised coordinates ``(..., 2)`` -> ``(..., 2)``
        (:func:`ppp_toolkit.distortion.distort`)."""
        return _distortion.distort(xy, self.dist)

    def normalized_to_pixel(self, xy) -> np.ndarray:
        """Normalised coordinates ``(..., 2)`` -> pixels ``(..., 2)`` (applies ``K``)."""
        xy = np.asarray(xy, dtype=float)
        K = self.K
        u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
        v = K[1, 1] * xy[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def distort_points(self, uv) -> np.ndarray:
        """Ideal (undistorted) pixels ``(..., 2)`` -> distorted pixels ``(..., 2)``.

        The inverse of :meth:`undistort_points`; ``project(X) ==
        distort_points(project(X, distort=False))``.
        """
        uv = np.asarray(uv, dtype=float)
        if not self.has_distortion:
            return uv.copy()
        return self.normalized_to_pixel(self.distort_normalized(self.pixel_to_normalized(uv)))

    def project(self, X, distort: bool = True) -> np.ndarray:
        """Project world points ``(..., 3)`` (rig units) to pixels ``(..., 2)``.

        Any leading axes are kept.  Points behind the camera (z <= 0) and NaN points give
        NaN.  ``distort=False`` gives the ideal pinhole projection ``P @ [X; 1]``.
        """
        X = np.asarray(X, dtype=float)
        if X.shape[-1:] != (3,):
            raise InputError(f"camera '{self.name}': project expects points (..., 3), got shape {X.shape}")
        xc = self.world_to_camera(X)
        z = xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = xc[..., :2] / z[..., None]
        xy = np.where((z > 0)[..., None], xy, np.nan)
        if distort and self.has_distortion:
            xy = self.distort_normalized(xy)
        return self.normalized_to_pixel(xy)

    def pixel_to_normalized(self, uv) -> np.ndarray:
        """Pixels ``(..., 2)`` -> distorted normalised coordinates (inverse of ``K``)."""
        uv = np.asarray(uv, dtype=float)
        K = self.K
        y = (uv[..., 1] - K[1, 2]) / K[1, 1]
        x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=-1)

    def undistort_normalized(self, xd, iterations: int = 50, tol: float = 1e-12) -> np.ndarray:
        """Distorted normalised coordinates ``(..., 2)`` -> ideal normalised ``(..., 2)``.

        :func:`ppp_toolkit.distortion.undistort`: fixed-point iteration (as OpenCV's
        ``undistortPoints``) to get close, then Newton steps with the analytic Jacobian until
        ``|distort(x) - xd| <= tol``.  Points where the model cannot be inverted (residual >
        1e-3 px) become NaN, as do NaN inputs.
        """
        xd = np.asarray(xd, dtype=float)
        if not self.has_distortion:
            return xd.copy()
        focal = max(abs(self.K[0, 0]), abs(self.K[1, 1]))
        return _distortion.undistort(xd, self.dist, iterations, tol, focal)

    def undistort_points(self, uv, iterations: int = 50, tol: float = 1e-12) -> np.ndarray:
        """Remove lens distortion from pixels ``(..., 2)``; returns ideal pixels ``(..., 2)``.

        See :meth:`undistort_normalized` (``tol`` is in normalised units, 1e-12 is about
        1e-9 px).  ``distort_points(undistort_points(uv))`` returns ``uv`` to < 1e-6 px over
        the whole image on the Human3.6M and Pose2Sim rigs (tested).  NaN stays NaN.
        """
        uv = np.asarray(uv, dtype=float)
        if not self.has_distortion:
            return uv.copy()
        x = self.undistort_normalized(self.pixel_to_normalized(uv), iterations, tol)
        return self.normalized_to_pixel(x)

    def scaled(self, world_scale: float = 1.0, pixel_scale: float = 1.0) -> "Camera":
        """Camera for a world scaled by ``world_scale`` and images by ``pixel_scale``."""
        S = np.diag([pixel_scale, pixel_scale, 1.0])
        return replace(
            self, K=S @ self.K, t=self.t * world_scale, image_size=self.image_size * pixel_scale, rvec=self.rvec
        )


#: largest ``max|R^T R - I|`` of a camera rotation that is accepted (and re-orthonormalised by the
#: polar decomposition: real calibration files store rotations to ~6 decimals); beyond it R is refused
ROTATION_TOLERANCE = 1e-3
#: rotations closer than this to orthonormal are used exactly as given (bit-identical results)
ROTATION_EXACT = 1e-6


def _orthonormalized(R: np.ndarray, where: str, meta: dict) -> np.ndarray:
    """``R`` unchanged when it is a rotation to :data:`ROTATION_EXACT`; the nearest rotation
    (polar decomposition ``U V^T`` of its SVD) when it is off by at most :data:`ROTATION_TOLERANCE`
    and ``det R > 0`` (recorded in ``meta["orthonormalized"]``); else unchanged (``validate`` refuses it)."""
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return R
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if (err <= ROTATION_EXACT and abs(det - 1) <= ROTATION_EXACT) or err > ROTATION_TOLERANCE or det <= 0:
        return R
    U, _, Vt = np.linalg.svd(R)
    Rn = U @ Vt
    if np.linalg.det(Rn) < 0:  # cannot happen for det R > 0; kept for safety
        return R
    meta["orthonormalized"] = {"max_abs_RtR_minus_I": err, "max_change": float(np.abs(Rn - R).max())}
    return Rn


@dataclass(frozen=True, eq=False)
class Rig:
    """Ordered cameras sharing one world frame with ``units`` ("mm", "cm" or "m").

    ``meta`` keeps file-level extras for exact round trips (the TOML ``[metadata]`` table).
    """

    cameras: tuple[Camera, ...]
    units: str = "mm"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "meta", dict(self.meta or {}))
        if not isinstance(self.units, str) or self.units not in UNIT_SCALE_TO_MM:
            names = ", ".join(getattr(c, "name", "?") for c in self.cameras)
            raise InputError(
                f"rig (cameras {names}): unknown unit {self.units!r}; expected one of {', '.join(UNIT_SCALE_TO_MM)}"
            )
        if len(self.cameras) == 0:
            raise InputError("rig: needs at least one camera")
        for i, c in enumerate(self.cameras):
            if not isinstance(c, Camera):
                raise InputError(f"rig: camera {i} is a {type(c).__name__}, expected a Camera")

    def __len__(self):
        return len(self.cameras)

    def __getitem__(self, i):
        return self.cameras[i]

    def __iter__(self):
        return iter(self.cameras)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def orthonormalized(self) -> dict:
        """``{camera name: {"max_abs_RtR_minus_I", "max_change"}}`` for every camera whose rotation
        was re-orthonormalised when it was read (empty when all were exact rotations); for provenance."""
        return {c.name: dict(c.meta["orthonormalized"]) for c in self.cameras if "orthonormalized" in c.meta}

    def index(self, name: str) -> int:
        """View index of the camera called ``name``."""
        try:
            return self.names.index(str(name))
        except ValueError:
            raise InputError(f"rig: no camera '{name}'; cameras: {', '.join(self.names)}") from None

    def in_units(self, units: str = "mm") -> "Rig":
        """The same rig with ``t`` expressed in ``units`` (world scaled, pixels unchanged)."""
        s = unit_scale(self.units, units, "rig")
        if units == self.units:
            return self
        return Rig(tuple(c.scaled(world_scale=s) for c in self.cameras), units, self.meta)

    def select(self, views) -> "Rig":
        """Sub-rig of the given view indices (in that order)."""
        views = list(views)
        try:
            return Rig(tuple(self.cameras[int(v)] for v in views), self.units, self.meta)
        except (IndexError, TypeError, ValueError):
            raise InputError(f"rig has {len(self)} cameras; cannot select views {views}") from None

    @property
    def P(self) -> np.ndarray:
        """``(V, 3, 4)`` projection matrices ``K [R | t]`` (rig units, no distortion)."""
        return np.stack([c.P for c in self.cameras])

    @property
    def centers(self) -> np.ndarray:
        """``(V, 3)`` camera centres in world coordinates (rig units): ``R c + t = 0``."""
        return np.stack([c.center for c in self.cameras])

    def project(self, X, distort: bool = True) -> np.ndarray:
        """World points ``(..., J, 3)`` -> pixels ``(..., V, J, 2)``; e.g. ``(F, J, 3) -> (F, V, J, 2)``.

        A single point ``(3,)`` gives ``(V, 2)``.
        """
        X = np.asarray(X, dtype=float)
        if X.shape[-1:] != (3,):
            raise InputError(f"rig: project expects points (..., J, 3), got shape {X.shape}")
        out = [c.project(X, distort) for c in self.cameras]
        return np.stack(out, axis=-3 if X.ndim >= 2 else 0)

    def undistort(self, uv) -> np.ndarray:
        """Pixels ``(..., V, J, 2)`` -> ideal (undistorted) pixels, same shape."""
        uv = np.asarray(uv, dtype=float)
        if uv.ndim < 3 or uv.shape[-3] != len(self) or uv.shape[-1] != 2:
            raise InputError(f"rig: undistort expects pixels (..., V={len(self)}, J, 2), got shape {uv.shape}")
        return np.stack([c.undistort_points(uv[..., v, :, :]) for v, c in enumerate(self.cameras)], axis=-3)

    def distort(self, uv) -> np.ndarray:
        """Ideal pixels ``(..., V, J, 2)`` -> distorted pixels, same shape."""
        uv = np.asarray(uv, dtype=float)
        if uv.ndim < 3 or uv.shape[-3] != len(self) or uv.shape[-1] != 2:
            raise InputError(f"rig: distort expects pixels (..., V={len(self)}, J, 2), got shape {uv.shape}")
        return np.stack([c.distort_points(uv[..., v, :, :]) for v, c in enumerate(self.cameras)], axis=-3)

    # arrays as stored in predictions files
    def to_arrays(self) -> dict:
        return {
            "K": np.stack([c.K for c in self.cameras]),
            "R": np.stack([c.R for c in self.cameras]),
            "t": np.stack([c.t for c in self.cameras]),
            "dist": np.stack([c.dist for c in self.cameras]),
            "image_size": np.stack([c.image_size for c in self.cameras]),
            "camera_names": np.array(self.names),
            "units": self.units,
        }

    @classmethod
    def from_arrays(cls, K, R, t, dist=None, image_size=None, camera_names=None, units="mm") -> "Rig":
        """Rig from stacked arrays ``K (V,3,3)``, ``R (V,3,3)``, ``t (V,3)``, ``dist (V,5)``,
        ``image_size (V,2)``, ``camera_names (V,)`` (as in predictions files)."""
        K, R, t = np.asarray(K, float), np.asarray(R, float), np.asarray(t, float)
        V = len(K)
        for key, a in (("R", R), ("t", t), ("dist", dist), ("image_size", image_size), ("camera_names", camera_names)):
            if a is not None and len(a) != V:
                raise InputError(f"rig: key '{key}': {len(a)} cameras but K has {V}")
        cams = []
        for v in range(V):
            cams.append(
                Camera(
                    K[v],
                    R[v],
                    t[v],
                    dist[v] if dist is not None else np.zeros(5),
                    image_size[v] if image_size is not None else np.array([np.nan, np.nan]),
                    str(camera_names[v]) if camera_names is not None else f"cam{v}",
                )
            )
        return cls(tuple(cams), units)


# ---------------------------------------------------------------------- files
#: calibration readers moved to :mod:`ppp_toolkit.io.calibration`; still reachable here
