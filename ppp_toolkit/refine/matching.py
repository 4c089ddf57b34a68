"""Matching layer: how well every reference cell matches a source keypoint's feature.

Two forms (Wan et al., MVF):

- ``dot``: ``M(i, j) = F_r(i, j) . F_s(p') / N`` (``N`` = feature channels); no parameters.
- ``fcl``: ``M(i, j) = w^T [F_r(i, j); F_s(p')] + b``, one fully connected layer shared by
  all joints and views (``2N + 1`` parameters).  Being linear, it scores the reference
  feature and the source feature separately; it can learn *where a body part is* but not
  *which one matches* — the ablation in ``reports/refine.md`` measures what that costs.

``F_s(p')`` is sampled bilinearly from the source view's feature map at the (sub-cell)
keypoint ``p'`` (:func:`sample_features`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as Fnn
from torch import nn

MATCHING = ("dot", "fcl")


def sample_features(features: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of feature maps at heatmap coordinates.

    Args:
        features: ``(B, V, C, H, W)``.
        xy: ``(B, V, J, 2)`` heatmap coordinates (cell centres at integers) of the same map size.

    Returns:
        ``(B, V, J, C)``; points outside the map get zero-padded samples, NaN points zero.
    """
    B, V, C, H, W = features.shape
    J = xy.shape[2]
    ok = torch.isfinite(xy).all(-1)
    xy = torch.where(ok[..., None], xy, torch.full_like(xy, -10.0))
    g = torch.stack([(xy[..., 0] + 0.5) / W * 2 - 1, (xy[..., 1] + 0.5) / H * 2 - 1], dim=-1)
    out = Fnn.grid_sample(
        features.reshape(B * V, C, H, W),
        g.reshape(B * V, J, 1, 2),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    )  # (BV, C, J, 1)
    return out[..., 0].permute(0, 2, 1).reshape(B, V, J, C)


class MatchingLayer(nn.Module):
    """Matching heatmaps for (reference, source) view pairs.

    ``forward(features (B, V, C, H, W), src_feat (B, V, J, C), ref_idx (P,), src_idx (P,))``
    -> ``(B, P, J, H, W)``.
    """

    def __init__(self, kind: str = "dot", channels: int = 32):
        super().__init__()
        if kind not in MATCHING:
            raise ValueError(f"matching must be one of {MATCHING}, got {kind!r}")
        self.kind = kind
        self.channels = channels
        if kind == "fcl":
            self.fc = nn.Linear(2 * channels, 1)
            with torch.no_grad():  # start as a (symmetric) feature-energy detector
                self.fc.weight.fill_(1.0 / channels)
                self.fc.bias.zero_()

    def forward(self, features, src_feat, ref_idx, src_idx):
        C = features.shape[2]
        if C != self.channels:
            raise ValueError(f"matching layer built for {self.channels} feature channels, got {C}")
        if self.kind == "dot":
            return torch.einsum("bpchw,bpjc->bpjhw", features[:, ref_idx], src_feat[:, src_idx]) / C
        wr, ws = self.fc.weight[0, :C], self.fc.weight[0, C:]
        a = torch.einsum("c,bvchw->bvhw", wr, features)[:, ref_idx]  # (B, P, H, W)
        b = (src_feat @ ws)[:, src_idx] + self.fc.bias[0]  # (B, P, J)
        return a[:, :, None] + b[..., None, None]
