"""Multi-View Fusion (MVF): refine each view's heatmaps with pseudo heatmaps from the others.

For a reference view ``r``, joint ``j`` and every source view ``s != r`` (Wan et al.)::

    p'_s        = soft-argmax of the source heatmap (its detected keypoint)
    M_rs(i, j)  = matching(F_r(i, j), F_s(p'_s))                 (matching.py)
    E_rs(i, j)  = epipolar field of p'_s in view r               (epipolar.py)
    P_rs        = g * M_rs * E_rs                                 (pseudo heatmap)

The pseudo heatmaps are aggregated over sources — ``all``: mean weighted by the source
keypoints' confidences; ``most-conf``: the one from the most confident source — and fused
with the reference heatmap by a 1x1 convolution over the ``2J`` channels
``[H_r (J), P_r (J)]`` -> ``J``.  Refined keypoints are the soft-argmax of the fused maps.
``none`` is a control (no pseudo heatmaps: the 1x1 convolution sees the reference
heatmaps only), which separates what the other views bring from what a learned
single-view re-weighting of the heatmaps brings.

``g`` (``pseudo_gain``) is a learnable scale set once from data by :meth:`MVF.calibrate`
so pseudo maps start with peaks near 1 whatever the feature scale; the fusion convolution
starts as the identity on the reference heatmap (an untrained MVF returns the raw
keypoints).  Without feature maps the heatmaps themselves serve as features (``C = J``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as Fnn
from torch import nn

from .epipolar import cell_rays, epipolar_field, view_pairs
from .geometry import TorchRig
from .heatmaps import heatmap_to_image, image_to_heatmap, peak_value, soft_argmax
from .matching import MatchingLayer, sample_features

VIEWS = ("all", "most-conf", "none")


class MVF(nn.Module):
    """Multi-view fusion of heatmaps.

    Args:
        n_joints: ``J``.
        channels: feature channels ``C`` (``J`` when heatmaps double as features).
        matching: ``"dot"`` or ``"fcl"``.
        views: ``"all"`` or ``"most-conf"``.
        gamma: epipolar field exponent.
        power: soft-argmax power (``heatmaps.soft_argmax``).
    """

    def __init__(
        self,
        n_joints: int,
        channels: int,
        matching: str = "dot",
        views: str = "all",
        gamma: float = 10.0,
        power: float = 8.0,
    ):
        super().__init__()
        if views not in VIEWS:
            raise ValueError(f"views must be one of {VIEWS}, got {views!r}")
        self.n_joints, self.channels = n_joints, channels
        self.views, self.gamma, self.power = views, float(gamma), float(power)
        self.matching = MatchingLayer(matching, channels)
        self.log_gain = nn.Parameter(torch.zeros(()))
        J = n_joints
        self.fusion = nn.Conv2d(2 * J, J, kernel_size=1)
        with torch.no_grad():
            self.fusion.weight.zero_()
            self.fusion.bias.zero_()
            self.fusion.weight[torch.arange(J), torch.arange(J), 0, 0] = 1.0

    # -------------------------------------------------------------- pieces
    def source_keypoints(self, heatmaps, crop):
        """Raw keypoints: heatmap coords ``(B, V, J, 2)``, image px ``(B, V, J, 2)``, confidence ``(B, V, J)``."""
        hw = tuple(heatmaps.shape[-2:])
        xy = soft_argmax(heatmaps, self.power)
        return xy, heatmap_to_image(xy, crop, hw), peak_value(heatmaps).clamp(0.0, 1.0)

    def pseudo_heatmaps(self, heatmaps, features, crop, rig: TorchRig, ref_rays=None):
        """Aggregated pseudo heatmaps ``(B, V, J, H, W)`` (before the gain) and raw keypoints."""
        B, V, J, H, W = heatmaps.shape
        if V < 2:
            raise ValueError("MVF needs at least 2 views")
        xy, uv, conf = self.source_keypoints(heatmaps, crop)
        if self.views == "none":
            return torch.zeros_like(heatmaps), uv, conf
        feats = self._features(heatmaps, features)
        f_src = sample_features(feats, xy)  # (B, V, J, C)
        ref_idx, src_idx = view_pairs(V)
        M = self.matching(feats, f_src, ref_idx, src_idx)  # (B, P, J, H, W)
        E = epipolar_field(uv, crop, (H, W), rig, self.gamma, ref_rays)
        P = (M * E).reshape(B, V, V - 1, J, H, W)
        c = conf[:, src_idx].reshape(B, V, V - 1, J)
        if self.views == "all":
            w = c / c.sum(2, keepdim=True).clamp_min(1e-6)
        else:
            w = Fnn.one_hot(c.argmax(2), V - 1).to(P.dtype).permute(0, 1, 3, 2)
        pseudo = (P * w[..., None, None]).sum(2)
        return pseudo, uv, conf

    def _features(self, heatmaps, features):
        if features is None:
            return heatmaps
        H, W = heatmaps.shape[-2:]
        if features.shape[-2:] != (H, W):
            B, V, C = features.shape[:3]
            features = Fnn.interpolate(
                features.reshape(B * V, C, *features.shape[-2:]), size=(H, W), mode="bilinear", align_corners=False
            ).reshape(B, V, C, H, W)
        return features

    @torch.no_grad()
    def calibrate(self, heatmaps, features, crop, rig: TorchRig, ref_rays=None) -> float:
        """Set the pseudo-map gain so the median pseudo peak is 1 (call once before training)."""
        pseudo, _, _ = self.pseudo_heatmaps(heatmaps, features, crop, rig, ref_rays)
        if self.views == "none":
            return 1.0
        med = float(peak_value(pseudo).median())
        gain = 1.0 / med if med > 1e-12 and math.isfinite(med) else 1.0
        self.log_gain.fill_(math.log(gain))
        return gain

    # -------------------------------------------------------------- forward
    def forward(self, heatmaps, features, crop, rig: TorchRig, ref_rays=None) -> dict:
        """Fuse.  Inputs ``heatmaps (B, V, J, H, W)``, ``features (B, V, C, H', W')`` or None,
        ``crop (B, V, 4)`` image px, ``rig`` (V cameras).

        Returns a dict: ``fused (B, V, J, H, W)``, ``keypoints (B, V, J, 2)`` refined image
        pixels, ``confidence (B, V, J)`` (fused peak in [0, 1]), ``raw_keypoints``,
        ``raw_confidence``, ``pseudo (B, V, J, H, W)``.
        """
        B, V, J, H, W = heatmaps.shape
        pseudo, uv, conf = self.pseudo_heatmaps(heatmaps, features, crop, rig, ref_rays)
        pseudo = pseudo * torch.exp(self.log_gain)
        x = torch.cat([heatmaps, pseudo], dim=2).reshape(B * V, 2 * J, H, W)
        fused = self.fusion(x).reshape(B, V, J, H, W)
        xy = soft_argmax(fused, self.power)
        return {
            "fused": fused,
            "keypoints": heatmap_to_image(xy, crop, (H, W)),
            "confidence": peak_value(fused).clamp(0.0, 1.0),
            "raw_keypoints": uv,
            "raw_confidence": conf,
            "pseudo": pseudo,
        }


__all__ = ["MVF", "VIEWS", "cell_rays", "image_to_heatmap"]
