"""Heatmap utilities: crop bookkeeping, Gaussian rendering, differentiable soft-argmax.

Coordinate conventions (``data_specs/heatmaps.md``)
---------------------------------------------------
- Image pixels follow OpenCV: the centre of pixel column ``u`` is at ``x = u`` (pixel
  ``u`` covers ``[u - 0.5, u + 0.5]``).
- A crop box is ``crop = [x0, y0, x1, y1]`` in those continuous image coordinates (its
  outer edges).  A heatmap of ``H`` rows by ``W`` columns covers the box exactly: cell
  ``(row i, column j)`` covers ``[x0 + j sx, x0 + (j+1) sx] x [y0 + i sy, y0 + (i+1) sy]``
  with ``sx = (x1 - x0) / W`` and ``sy = (y1 - y0) / H`` image pixels per cell.
- Heatmap coordinates ``(x, y)`` put the centre of cell ``(i, j)`` at ``(j, i)``.  Hence
  the exact affine maps ``u = x0 + (x + 0.5) sx`` and ``x = (u - x0) / sx - 0.5``
  (same for ``v``/``y``), implemented by :func:`heatmap_to_image` / :func:`image_to_heatmap`.

Soft-argmax
-----------
:func:`soft_argmax` returns the mean of the cell-centre coordinates weighted by the
normalised ``relu(h)^p`` (computed stably as ``softmax(p * log(max(h, eps)))``).  For a
Gaussian blob ``exp(-d^2 / 2 sigma^2)`` the weights are again a Gaussian (of width
``sigma / sqrt(p)``), so the result is the blob's centre to ~1e-8 cells whenever
``sigma / sqrt(p) >= 0.7`` cells and the blob lies 3 sigma inside the map; a larger
``p`` approaches the arg-max (a weaker second peak of relative height ``r`` gets weight
``r^p``).
"""

from __future__ import annotations

import torch

from .data import boxes_from_keypoints  # noqa: F401  (numpy; re-exported)

EPS = 1e-12


# ---------------------------------------------------------------------- crops
def cell_size(crop: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """``(..., 2)`` image pixels per heatmap cell ``(sx, sy)`` for boxes ``(..., 4)``."""
    H, W = hw
    return torch.stack([(crop[..., 2] - crop[..., 0]) / W, (crop[..., 3] - crop[..., 1]) / H], dim=-1)


def heatmap_to_image(xy: torch.Tensor, crop: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """Heatmap coordinates ``(..., N, 2)`` -> image pixels, crop boxes ``(..., 4)``."""
    s = cell_size(crop, hw)[..., None, :]
    return crop[..., None, 0:2] + (xy + 0.5) * s


def image_to_heatmap(uv: torch.Tensor, crop: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """Image pixels ``(..., N, 2)`` -> heatmap coordinates (inverse of :func:`heatmap_to_image`)."""
    s = cell_size(crop, hw)[..., None, :]
    return (uv - crop[..., None, 0:2]) / s - 0.5


def cell_centers_image(crop: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """Image-pixel coordinates of every cell centre: ``(..., H*W, 2)`` (row-major)."""
    H, W = hw
    ys, xs = torch.meshgrid(
        torch.arange(H, dtype=crop.dtype, device=crop.device),
        torch.arange(W, dtype=crop.dtype, device=crop.device),
        indexing="ij",
    )
    grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # (HW, 2)
    return heatmap_to_image(grid, crop, hw)


# ---------------------------------------------------------------------- render
def render_gaussians(xy: torch.Tensor, hw: tuple[int, int], sigma: float = 2.0, amplitude=None) -> torch.Tensor:
    """Gaussian heatmaps ``(..., N, H, W)`` with peaks at heatmap coordinates ``xy (..., N, 2)``.

    ``h = a exp(-((x - x0)^2 + (y - y0)^2) / (2 sigma^2))``, ``sigma`` in cells, amplitude
    ``a`` (``(..., N)`` or None = 1).  NaN coordinates give an all-zero map.
    """
    H, W = hw
    xs = torch.arange(W, dtype=xy.dtype, device=xy.device)
    ys = torch.arange(H, dtype=xy.dtype, device=xy.device)
    ok = torch.isfinite(xy).all(-1)
    xy0 = torch.where(ok[..., None], xy, torch.zeros_like(xy))
    gx = torch.exp(-((xs - xy0[..., 0:1]) ** 2) / (2 * sigma**2))  # (..., N, W)
    gy = torch.exp(-((ys - xy0[..., 1:2]) ** 2) / (2 * sigma**2))  # (..., N, H)
    h = gy[..., :, None] * gx[..., None, :]
    a = ok.to(xy.dtype) if amplitude is None else torch.where(ok, amplitude, torch.zeros_like(amplitude))
    return h * a[..., None, None]


# ---------------------------------------------------------------------- soft-argmax
def soft_argmax(heatmaps: torch.Tensor, power: float = 8.0, eps: float = 1e-10) -> torch.Tensor:
    """Differentiable sub-cell peak: ``(..., H, W)`` -> heatmap coordinates ``(..., 2)`` = (x, y).

    Weights ``relu(h)^power`` normalised over the map (see module docstring).  An
    all-zero map returns the map's centre (callers mark it missing via its peak value).
    """
    H, W = heatmaps.shape[-2:]
    logits = power * torch.log(torch.clamp(heatmaps, min=eps)).flatten(-2)
    w = torch.softmax(logits, dim=-1).reshape(heatmaps.shape)
    xs = torch.arange(W, dtype=heatmaps.dtype, device=heatmaps.device)
    ys = torch.arange(H, dtype=heatmaps.dtype, device=heatmaps.device)
    x = (w.sum(-2) * xs).sum(-1)
    y = (w.sum(-1) * ys).sum(-1)
    return torch.stack([x, y], dim=-1)


def peak_value(heatmaps: torch.Tensor) -> torch.Tensor:
    """``(..., H, W)`` -> ``(..., )`` maximum of each map (the detection's confidence)."""
    return heatmaps.flatten(-2).amax(-1)


def keypoints_from_heatmaps(heatmaps: torch.Tensor, crop: torch.Tensor, power: float = 8.0):
    """Heatmaps ``(..., J, H, W)`` + crops ``(..., 4)`` -> image pixels ``(..., J, 2)``, confidence ``(..., J)``.

    Confidence is the peak value clamped to [0, 1].
    """
    hw = tuple(heatmaps.shape[-2:])
    xy = soft_argmax(heatmaps, power)
    return heatmap_to_image(xy, crop, hw), peak_value(heatmaps).clamp(0.0, 1.0)
