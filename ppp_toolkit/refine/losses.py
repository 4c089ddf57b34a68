"""Training losses of ``ppp refine`` (Wan et al.)::

    L = L_MSE + β_pj L_pj + β_bl L_bl + β_ja L_ja,      β = (0.1, 0.01, 0.01) by default

Every term is made dimensionless so the paper's weights mean the same thing on any rig,
image size or unit (decisions recorded in ``reports/refine.md``):

- ``L_MSE`` heatmap loss: ``Σ_cells (Ĥ − H_gt)² / Σ_cells H_gt²`` averaged over visible
  (frame, view, joint); 1 for an all-zero prediction, 0 for a perfect one.
- ``L_pj`` reprojection loss: the 3D pose (HT output) projected through the real cameras
  (with distortion) vs the ground-truth 2D keypoints, Euclidean distance in heatmap cells
  (pixels / crop pixels per cell), averaged over visible points.
- ``L_bl`` bone-length loss: ``|ℓ̂_b − ℓ_b| / ℓ_b`` averaged over bones and frames, with
  ``ℓ_b`` the ground-truth lengths (or the prior's median lengths when no 3D truth).
- ``L_ja`` joint-angle loss, sigmoid form: ``σ((a_k − log p_k(x_k)) / T)`` averaged over
  angle joints ``k`` and frames, with ``p_k`` the prior's GMM of joint ``k`` on
  ``x = [sin θ, sin φ, cos φ]`` and ``a_k`` its density border (the 1 % quantile of the
  training log-densities): ~1 for an implausible angle, ~0 for a typical one, smooth in
  between (``T = 1`` nat).  ``form="hinge"`` gives ``max(0, a_k − log p_k)`` instead.

The joint angles are the torch twin of :mod:`ppp_toolkit.priors.angles` (same local
frames, same fallbacks; matched to 1e-9 in tests), computed without ``arccos``/``atan2``
(``sin θ = |(a1, a2)|``, ``(sin φ, cos φ) = (a2, a1) / |(a1, a2)|``) so gradients stay
finite for straight limbs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..skeleton import Skeleton
from .geometry import TorchRig, project

EPS = 1e-9


@dataclass
class LossWeights:
    """Weights of the loss terms (paper defaults); 0 switches a term off."""

    mse: float = 1.0
    pj: float = 0.1
    bl: float = 0.01
    ja: float = 0.01
    ja_temperature: float = 1.0
    ja_form: str = "sigmoid"

    def to_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------- terms
def heatmap_loss(pred: torch.Tensor, target: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """Normalised heatmap MSE; ``pred``/``target (..., J, H, W)``, ``visible (..., J)`` bool."""
    num = ((pred - target) ** 2).flatten(-2).sum(-1)
    den = (target**2).flatten(-2).sum(-1).clamp_min(1e-12)
    v = visible.to(pred.dtype)
    return (num / den * v).sum() / v.sum().clamp_min(1.0)


def reprojection_loss(Y: torch.Tensor, uv_gt: torch.Tensor, rig: TorchRig, cell_px: torch.Tensor) -> torch.Tensor:
    """Mean distance in heatmap cells between ``project(Y (B, J, 3))`` and ``uv_gt (B, V, J, 2)``.

    ``cell_px (B, V)`` image pixels per heatmap cell; NaN ground truth is ignored.
    """
    uv = project(Y, rig)
    ok = torch.isfinite(uv_gt).all(-1) & torch.isfinite(uv).all(-1)
    d = torch.where(ok[..., None], uv - torch.nan_to_num(uv_gt), torch.zeros_like(uv))
    dist = torch.sqrt((d**2).sum(-1) + 1e-12) / cell_px[..., None]
    v = ok.to(Y.dtype)
    return (dist * v).sum() / v.sum().clamp_min(1.0)


def bone_lengths(Y: torch.Tensor, skeleton: Skeleton) -> torch.Tensor:
    b = torch.as_tensor(skeleton.bones, dtype=torch.long)
    d = Y[:, b[:, 1]] - Y[:, b[:, 0]]
    return torch.sqrt((d**2).sum(-1) + 1e-12)


def bone_length_loss(Y: torch.Tensor, ref_lengths: torch.Tensor, skeleton: Skeleton) -> torch.Tensor:
    """Mean relative bone-length error; ``ref_lengths (B, nb)`` or ``(nb,)``."""
    L = bone_lengths(Y, skeleton)
    ref = ref_lengths.expand_as(L)
    ok = torch.isfinite(ref) & (ref > 0)
    r = torch.where(
        ok, (L - torch.nan_to_num(ref)).abs() / torch.where(ok, ref, torch.ones_like(ref)), torch.zeros_like(L)
    )
    return r.sum() / ok.sum().clamp_min(1)


# ---------------------------------------------------------------------- angles (torch twin of priors.angles)
def _unit(v):
    return v / torch.linalg.norm(v, dim=-1, keepdim=True).clamp_min(1e-12)


def _torso_frame(X, right, left, a, b):
    x = _unit(X[:, right] - X[:, left])
    up = X[:, b] - X[:, a]
    z = _unit(up - (up * x).sum(-1, keepdim=True) * x)
    y = torch.cross(z, x, dim=-1)
    return x, y, z


def _coords(v, frame):
    x, y, z = frame
    return torch.stack([(v * x).sum(-1), (v * y).sum(-1), (v * z).sum(-1)], dim=-1)


def _swing_apply(d0, u, v, half_turn):
    """Minimal rotation taking unit ``d0 (3,)`` to unit ``u (B, 3)`` applied to ``v (3,)``."""
    d0 = d0.expand_as(u)
    vv = v.expand_as(u)
    w = torch.cross(d0, u, dim=-1)
    c = (u * d0).sum(-1)
    ok = (1.0 + c) > 1e-6
    k = torch.where(ok, 1.0 / torch.where(ok, 1.0 + c, torch.ones_like(c)), torch.zeros_like(c))[:, None]
    wv = torch.cross(w, vv, dim=-1)
    out = vv + wv + torch.cross(w, wv, dim=-1) * k
    return torch.where(ok[:, None], out, half_turn.expand_as(u))


class AngleFeatures:
    """``x = [sin θ, sin φ, cos φ]`` per angle joint: poses ``(B, J, 3)`` -> ``(B, A, 3)``."""

    def __init__(self, skeleton: Skeleton):
        from ..priors.angles import angle_specs

        self.skeleton = skeleton
        self.specs = angle_specs(skeleton)
        spine = [s for s in self.specs if s.kind == "spine"]
        lower, upper = skeleton.fid("lower"), skeleton.fid("upper")
        if spine:
            self._pel = spine[0].parent
            self._che = spine[0].child
        else:
            self._pel = self._che = (lower, upper)

    def __call__(self, X: torch.Tensor) -> torch.Tensor:
        sk = self.skeleton
        frames = {
            "pelvis": _torso_frame(X, sk.fid("right_hip"), sk.fid("left_hip"), *self._pel),
            "chest": _torso_frame(X, sk.fid("right_shoulder"), sk.fid("left_shoulder"), *self._che),
        }
        ex, ey, ez = torch.eye(3, dtype=X.dtype, device=X.device)
        out = []
        for s in self.specs:
            T = frames[s.torso]
            d = _coords(_unit(X[:, s.child[1]] - X[:, s.child[0]]), T)
            if s.kind in ("hip", "shoulder", "spine"):
                if s.kind == "spine":
                    e1, e2 = ez, ey
                else:
                    e1, e2 = -ez, ey
                a1, a2 = d @ e1, d @ e2
            else:
                u = _coords(_unit(X[:, s.parent[1]] - X[:, s.parent[0]]), T)
                if s.kind == "elbow":
                    d0, r1, r2 = s.side * ex, ey, ez
                else:
                    d0, r1, r2 = -ez, -ey, s.side * ex
                e1 = _swing_apply(d0, u, r1, r1)
                e2 = _swing_apply(d0, u, r2, -r2)
                a1, a2 = (d * e1).sum(-1), (d * e2).sum(-1)
            r = torch.sqrt(a1 * a1 + a2 * a2 + 1e-30)
            straight = r < EPS
            sin_t = torch.where(straight, torch.zeros_like(r), r)
            sin_p = torch.where(straight, torch.zeros_like(r), a2 / r)
            cos_p = torch.where(straight, torch.ones_like(r), a1 / r)
            out.append(torch.stack([sin_t, sin_p, cos_p], dim=-1))
        return torch.stack(out, dim=1)


class TorchGMMs:
    """The prior's per-joint angle GMMs as tensors; ``log_prob(x (B, A, 3)) -> (B, A)``."""

    def __init__(self, weights, means, covariances, border, dtype=torch.float64):
        """Lists (one per angle joint, in ``skeleton.angle_joints`` order) of numpy arrays."""
        A = len(weights)
        Kmax = max(len(w) for w in weights)
        W = np.full((A, Kmax), -np.inf)
        Mu = np.zeros((A, Kmax, 3))
        P = np.tile(np.eye(3), (A, Kmax, 1, 1))
        LN = np.zeros((A, Kmax))
        for a in range(A):
            K = len(weights[a])
            L = np.linalg.cholesky(np.asarray(covariances[a], float))
            W[a, :K] = np.log(np.asarray(weights[a], float))
            Mu[a, :K] = means[a]
            P[a, :K] = np.linalg.inv(L)
            LN[a, :K] = -0.5 * 3 * math.log(2 * math.pi) - np.log(np.diagonal(L, axis1=1, axis2=2)).sum(-1)
        self.log_w = torch.tensor(W + LN, dtype=dtype)
        self.means = torch.tensor(Mu, dtype=dtype)
        self.prec_chol = torch.tensor(P, dtype=dtype)
        self.border = torch.tensor(np.asarray(border, float), dtype=dtype)

    @classmethod
    def from_prior(cls, prior, skeleton: Skeleton, dtype=torch.float64) -> "TorchGMMs":
        """From a :class:`~ppp_toolkit.priors.bundle.PriorBundle` with a ``gmm`` section."""
        from ..errors import InputError

        sec = prior.section("gmm")
        ws, ms, cs, bs = [], [], [], []
        for a in skeleton.angle_joints:
            if a.name not in sec:
                raise InputError(f"prior {prior.path}: section 'gmm' has no mixture for angle joint '{a.name}'")
            g = sec[a.name]
            ws.append(np.asarray(g["weights"], float))
            ms.append(np.asarray(g["means"], float))
            cs.append(np.asarray(g["covariances"], float))
            bs.append(float(g["border_a"]))
        return cls(ws, ms, cs, bs, dtype)

    def to(self, dtype):
        for k in ("log_w", "means", "prec_chol", "border"):
            setattr(self, k, getattr(self, k).to(dtype))
        return self

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        d = x[:, :, None, :] - self.means.to(x.dtype)  # (B, A, K, 3)
        y = torch.einsum("akij,bakj->baki", self.prec_chol.to(x.dtype), d)
        lp = self.log_w.to(x.dtype) - 0.5 * (y * y).sum(-1)
        return torch.logsumexp(lp, dim=-1)


def joint_angle_loss(
    Y: torch.Tensor, features: AngleFeatures, gmms: TorchGMMs, temperature: float = 1.0, form: str = "sigmoid"
) -> torch.Tensor:
    lp = gmms.log_prob(features(Y))
    gap = gmms.border.to(Y.dtype) - lp
    if form == "hinge":
        return torch.relu(gap).mean()
    return torch.sigmoid(gap / temperature).mean()


# ---------------------------------------------------------------------- total
def total_loss(
    weights: LossWeights,
    *,
    fused=None,
    target=None,
    visible=None,
    Y=None,
    uv_gt=None,
    rig=None,
    cell_px=None,
    ref_lengths=None,
    skeleton=None,
    angle_features=None,
    gmms=None,
) -> tuple[torch.Tensor, dict]:
    """Weighted sum of the available terms; returns ``(loss, {term: value})``."""
    terms = {}
    if weights.mse > 0 and fused is not None:
        terms["mse"] = heatmap_loss(fused, target, visible)
    if Y is not None:
        if weights.pj > 0:
            terms["pj"] = reprojection_loss(Y, uv_gt, rig, cell_px)
        if weights.bl > 0 and ref_lengths is not None:
            terms["bl"] = bone_length_loss(Y, ref_lengths, skeleton)
        if weights.ja > 0 and gmms is not None:
            terms["ja"] = joint_angle_loss(Y, angle_features, gmms, weights.ja_temperature, weights.ja_form)
    w = {"mse": weights.mse, "pj": weights.pj, "bl": weights.bl, "ja": weights.ja}
    loss = sum(w[k] * v.to(torch.float64) for k, v in terms.items()) if terms else torch.zeros((), dtype=torch.float64)
    return loss, {k: float(v.detach()) for k, v in terms.items()}
