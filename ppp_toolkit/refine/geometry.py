"""Camera geometry in torch (differentiable): projection, undistortion, pixel rays.

Mirrors :mod:`ppp_toolkit.cameras` (``x_cam = R X + t``, pixels ``= K distort(x/z)``,
OpenCV distortion ``[k1, k2, p1, p2, k3]``; the distortion functions here are the torch
twins of :mod:`ppp_toolkit.distortion`, same names and formulas) so gradients can flow through cameras'
projections inside the MVF / HT layers.  All lengths in the rig's units (mm in the
library).

Shapes: ``K (V, 3, 3)``, ``R (V, 3, 3)``, ``t (V, 3)``, ``dist (V, 5)``; points carry
the view axis third from the end: pixels ``(..., V, N, 2)``, world points ``(..., N, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..cameras import Rig


@dataclass
class TorchRig:
    """A :class:`~ppp_toolkit.cameras.Rig` as tensors (``V`` cameras, units of ``Rig.units``)."""

    K: torch.Tensor  # (V, 3, 3)
    R: torch.Tensor  # (V, 3, 3)
    t: torch.Tensor  # (V, 3)
    dist: torch.Tensor  # (V, 5)

    @classmethod
    def from_rig(cls, rig: Rig, dtype=torch.float32, device=None) -> "TorchRig":
        a = rig.to_arrays()
        f = lambda x: torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=dtype, device=device)
        return cls(f(a["K"]), f(a["R"]), f(a["t"]), f(a["dist"]))

    @property
    def n_views(self) -> int:
        return self.K.shape[0]

    @property
    def centers(self) -> torch.Tensor:
        """``(V, 3)`` camera centres ``-R^T t``."""
        return -torch.einsum("vji,vj->vi", self.R, self.t)

    @property
    def P(self) -> torch.Tensor:
        """``(V, 3, 4)`` projection matrices ``K [R | t]`` (no distortion)."""
        return self.K @ torch.cat([self.R, self.t[:, :, None]], dim=2)

    def to(self, dtype=None, device=None) -> "TorchRig":
        return TorchRig(*(x.to(dtype=dtype, device=device) for x in (self.K, self.R, self.t, self.dist)))

    def select(self, views) -> "TorchRig":
        idx = torch.as_tensor(list(views), dtype=torch.long)
        return TorchRig(self.K[idx], self.R[idx], self.t[idx], self.dist[idx])


def _bc(x: torch.Tensor, nd: int) -> torch.Tensor:
    """Reshape per-view parameters ``(V, *s)`` to broadcast against ``(..., V, N, *s)``."""
    return x.reshape(x.shape[:1] + (1,) + x.shape[1:])


def _coefficients(dist: torch.Tensor):
    """``dist (V, 5)`` -> ``k1, k2, p1, p2, k3``, each ``(V, 1)`` to broadcast against ``(..., V, N)``."""
    d = _bc(dist, 1)
    return tuple(d[..., i] for i in range(5))


def distort_normalized(xy: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """OpenCV model on normalised coordinates ``(..., V, N, 2)`` -> ``(..., V, N, 2)``.

    Torch twin of :func:`ppp_toolkit.distortion.distort` (same formula; ``dist (V, 5)``
    ``[k1, k2, p1, p2, k3]`` per view instead of one camera's ``(5,)``).
    """
    k1, k2, p1, p2, k3 = _coefficients(dist)
    x, y = xy[..., 0], xy[..., 1]
    xy_ = x * y
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + xy_ * (2 * p1) + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + xy_ * (2 * p2)
    return torch.stack([xd, yd], dim=-1)


def distort_jacobian(xy: torch.Tensor, dist: torch.Tensor):
    """Analytic Jacobian ``(a, b, d)`` of :func:`distort_normalized` at ``xy (..., V, N, 2)``,
    ``J = [[a, b], [b, d]]``, each ``(..., V, N)``.

    Torch twin of :func:`ppp_toolkit.distortion.jacobian_terms`.
    """
    k1, k2, p1, p2, k3 = _coefficients(dist)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = 2 * (k1 + r2 * (2 * k2 + 3 * k3 * r2))  # 2 d(radial)/d(r²)
    a = rad + x * x * dr + 2 * p1 * y + 6 * p2 * x
    b = x * y * dr + 2 * p1 * x + 2 * p2 * y
    d = rad + y * y * dr + 6 * p1 * y + 2 * p2 * x
    return a, b, d


def _fixed_point_step(xd: torch.Tensor, x: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """OpenCV's ``undistortPoints`` iteration on ``(..., V, N, 2)``; torch twin of
    :func:`ppp_toolkit.distortion.fixed_point_step`."""
    k1, k2, p1, p2, k3 = _coefficients(dist)
    xx, yy = x[..., 0], x[..., 1]
    r2 = xx * xx + yy * yy
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2 * xx * yy
    xn = (xd[..., 0] - p1 * xy2 - p2 * (r2 + 2 * xx * xx)) / rad
    yn = (xd[..., 1] - p1 * (r2 + 2 * yy * yy) - p2 * xy2) / rad
    return torch.stack([xn, yn], dim=-1)


def normalized_to_pixels(xy: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    Kb = _bc(K, 2)
    u = Kb[..., 0, 0] * xy[..., 0] + Kb[..., 0, 1] * xy[..., 1] + Kb[..., 0, 2]
    v = Kb[..., 1, 1] * xy[..., 1] + Kb[..., 1, 2]
    return torch.stack([u, v], dim=-1)


def pixels_to_normalized(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    Kb = _bc(K, 2)
    y = (uv[..., 1] - Kb[..., 1, 2]) / Kb[..., 1, 1]
    x = (uv[..., 0] - Kb[..., 0, 2] - Kb[..., 0, 1] * y) / Kb[..., 0, 0]
    return torch.stack([x, y], dim=-1)


def project(X: torch.Tensor, rig: TorchRig, distort: bool = True) -> torch.Tensor:
    """World points ``(..., N, 3)`` -> pixels ``(..., V, N, 2)`` (as ``Rig.project``)."""
    xc = torch.einsum("vij,...nj->...vni", rig.R, X) + rig.t[:, None, :]
    z = xc[..., 2:3]
    xy = xc[..., :2] / z
    if distort:
        xy = distort_normalized(xy, rig.dist)
    return normalized_to_pixels(xy, rig.K)


def undistort_normalized(uv: torch.Tensor, rig: TorchRig, iterations: int = 30) -> torch.Tensor:
    """Distorted pixels ``(..., V, N, 2)`` -> ideal normalised coordinates ``(..., V, N, 2)``.

    Unrolled OpenCV fixed-point iteration (differentiable), then two Newton steps with
    the analytic Jacobian: the torch twin of :func:`ppp_toolkit.distortion.undistort`
    (fixed number of steps, no NaN for non-convergence); agrees with
    ``Camera.undistort_points`` to < 1e-6 px on the Human3.6M rigs over the image.
    """
    xd = pixels_to_normalized(uv, rig.K)
    if not bool(torch.any(rig.dist != 0)):
        return xd
    x = xd
    for _ in range(iterations):
        x = _fixed_point_step(xd, x, rig.dist)
    for _ in range(2):  # Newton polish
        f = distort_normalized(x, rig.dist) - xd
        a, b, d = distort_jacobian(x, rig.dist)
        det = a * d - b * b
        s0 = (d * f[..., 0] - b * f[..., 1]) / det
        s1 = (-b * f[..., 0] + a * f[..., 1]) / det
        x = x - torch.stack([s0, s1], dim=-1)
    return x


def undistort_pixels(uv: torch.Tensor, rig: TorchRig) -> torch.Tensor:
    """Distorted pixels ``(..., V, N, 2)`` -> ideal pixels (same shape)."""
    if not bool(torch.any(rig.dist != 0)):
        return uv
    return normalized_to_pixels(undistort_normalized(uv, rig), rig.K)


def pixel_rays(uv: torch.Tensor, rig: TorchRig) -> torch.Tensor:
    """Unit world-frame ray directions ``(..., V, N, 3)`` through distorted pixels ``(..., V, N, 2)``."""
    xy = undistort_normalized(uv, rig)
    d_cam = torch.cat([xy, torch.ones_like(xy[..., :1])], dim=-1)
    d = torch.einsum("vji,...vnj->...vni", rig.R, d_cam)  # R^T d_cam
    return d / torch.linalg.norm(d, dim=-1, keepdim=True)
