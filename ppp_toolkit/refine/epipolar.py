"""Epipolar layer: the field of a source-view keypoint in a reference view.

For a keypoint ``p'`` of source view ``s`` and a cell ``p = (i, j)`` of reference view
``r`` (Wan et al., MVF)::

    C(p, p') = (1 - |n(p') . d(p)|) ** gamma,    n(p') = unit(d'(p') x unit(c_s - c_r))

with ``d'(p')`` the unit world ray from the source centre ``c_s`` through ``p'``, ``d(p)``
the unit world ray from the reference centre ``c_r`` through the cell centre, and ``n``
the unit normal of the epipolar plane (it contains both centres and the ray of ``p'``).
``n . d = 0`` exactly on the epipolar line, so the field is 1 there and falls off with the
angle between the cell's ray and the plane (``gamma = 10`` by default).  Rays are built from
undistorted pixels (:func:`~ppp_toolkit.refine.geometry.pixel_rays`), so lens distortion
is handled: the field follows the *curved* epipolar line of a distorted image.
"""

from __future__ import annotations

import torch

from .geometry import TorchRig, pixel_rays
from .heatmaps import cell_centers_image


def view_pairs(V: int) -> tuple[torch.Tensor, torch.Tensor]:
    """All ordered (reference, source) pairs with ``source != reference``, grouped by reference.

    Returns ``ref (P,)``, ``src (P,)`` with ``P = V (V - 1)``; pair ``r (V-1) + k`` is the
    ``k``-th source of reference ``r``.
    """
    ref = [r for r in range(V) for s in range(V) if s != r]
    src = [s for r in range(V) for s in range(V) if s != r]
    return torch.tensor(ref, dtype=torch.long), torch.tensor(src, dtype=torch.long)


def cell_rays(crop: torch.Tensor, hw: tuple[int, int], rig: TorchRig) -> torch.Tensor:
    """Unit world rays through every heatmap cell centre: crops ``(B, V, 4)`` -> ``(B, V, H*W, 3)``."""
    uv = cell_centers_image(crop, hw)  # (B, V, HW, 2)
    return pixel_rays(uv, rig)


def epipolar_field(
    src_uv: torch.Tensor,
    crop: torch.Tensor,
    hw: tuple[int, int],
    rig: TorchRig,
    gamma: float = 10.0,
    ref_rays: torch.Tensor | None = None,
) -> torch.Tensor:
    """Epipolar fields of every source keypoint in every other view.

    Args:
        src_uv: ``(B, V, J, 2)`` keypoints (distorted image pixels) of every view.
        crop: ``(B, V, 4)`` crop boxes of the reference heatmaps.
        hw: heatmap size ``(H, W)``.
        rig: the cameras (``V`` views).
        gamma: sharpness exponent.
        ref_rays: optional precomputed :func:`cell_rays` ``(B, V, H*W, 3)``.

    Returns:
        ``(B, P, J, H, W)`` with ``P = V (V - 1)`` pairs ordered as :func:`view_pairs`;
        values in [0, 1].  NaN source keypoints give a field of 0.
    """
    B, V, J, _ = src_uv.shape
    H, W = hw
    ref_idx, src_idx = view_pairs(V)
    ok = torch.isfinite(src_uv).all(-1)
    uv = torch.where(ok[..., None], src_uv, torch.zeros_like(src_uv))
    d_src = pixel_rays(uv, rig)  # (B, V, J, 3)
    c = rig.centers
    base = c[src_idx] - c[ref_idx]
    base = base / torch.linalg.norm(base, dim=-1, keepdim=True)  # (P, 3)
    n = torch.cross(d_src[:, src_idx], base[None, :, None, :].expand(B, -1, J, -1), dim=-1)
    n = n / torch.linalg.norm(n, dim=-1, keepdim=True).clamp_min(1e-12)  # (B, P, J, 3)
    if ref_rays is None:
        ref_rays = cell_rays(crop, hw, rig)
    dots = torch.einsum("bpjc,bpnc->bpjn", n, ref_rays[:, ref_idx])  # (B, P, J, HW)
    field = _power(torch.clamp(1.0 - dots.abs(), min=0.0), gamma)
    field = field * ok[:, src_idx].to(field.dtype)[..., None]
    return field.reshape(B, len(ref_idx), J, H, W)


def _power(x: torch.Tensor, gamma: float) -> torch.Tensor:
    """``x ** gamma``; repeated squaring for integer ``gamma`` (faster on large maps)."""
    g = float(gamma)
    if g.is_integer() and 1 <= g <= 64:
        n, out, base = int(g), None, x
        while n:
            if n & 1:
                out = base if out is None else out * base
            n >>= 1
            if n:
                base = base * base
        return out
    return x**g


def precompute_cell_rays(crop, hw: tuple[int, int], rig: TorchRig, chunk: int = 64) -> torch.Tensor:
    """:func:`cell_rays` for many frames, in chunks: ``crop (F, V, 4)`` -> ``(F, V, H*W, 3)``."""
    out = [cell_rays(crop[s : s + chunk], hw, rig) for s in range(0, crop.shape[0], chunk)]
    return torch.cat(out) if out else crop.new_zeros((0, crop.shape[1], hw[0] * hw[1], 3))
