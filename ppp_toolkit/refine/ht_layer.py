"""Differentiable Holistic Triangulation (HT) layer, batched, in torch.

Closed form (Wan et al.), for every frame::

    (AᵀA + Σ_s λ_s H_sᵀH_s) Y = Σ_s λ_s H_sᵀH_s (Y_root + Y_mean) − AᵀB,   H_s = G_s N_s C_s,
    N_s = I − M_sᵀM_s

It mirrors the numpy solver (:func:`ppp_toolkit.triangulation.triangulate` with
``method="ht"``, robust or not; :mod:`ppp_toolkit.triangulation.holistic`) equation for
equation, so with fixed parameters the two agree to 1e-6 mm in float64 (tests):

- the data term ``|A Y + B|²`` stacks, for every view ``v`` and joint ``j``, the DLT rows
  on *normalised* undistorted points, ``w (x̃ r_3 − r_1)`` and ``w (ỹ r_3 − r_2)`` (``r_i``
  the rows of ``[R_v | t_v]``) with ``w² = conf²`` (0 for a missing point; a joint seen in
  fewer than ``min_views`` views gets no data term and is filled by the prior);
- ``normalization="angle"`` (default): a first confidence-weighted AT solve gives every
  joint's depth ``z_vj`` per camera and each view's squared weight is multiplied by
  ``(z̄_j / z_vj)²`` (``z̄_j`` the mean depth over the joint's views), so residuals are
  angular errors times a common depth (λ dimensionless; see ``triangulation``);
- the orientation of each frame is the canonical body frame (z = ``up``, x = ground
  projection of ``(r_hip − l_hip) + (r_shoulder − l_shoulder)``) of the AT pose, rotating
  the fixed canonical-frame prior ``P = Σ λ_s H_sᵀH_s``, ``q = Σ λ_s H_sᵀ c_s``
  (``c_s = G_s N_s μ_s``) into the world: ``(D + R̃ᵀ P R̃) Y = −g + R̃ᵀ (q + P (1⊗Z_root))``
  with ``R̃ = I_J ⊗ R_c``;
- ``robust=True`` (default, as ``triangulate``'s HT): Cauchy IRLS view re-weighting,
  unrolled and differentiable, with ``triangulate``'s steps and scale (read from
  ``TriangulationConfig`` and the method registry when the layer is built: IRLS steps on AT, then HT re-solves).
  Every solve here is exact; ``triangulate`` runs its intermediate IRLS solves with a few
  CG steps only, so with ``robust=True`` the two agree to rounding only when those are
  exact too (tests), and to a fraction of a millimetre otherwise;
- ``rooting="self"`` (default, as ``triangulate``) applies the prior to ``Y`` minus its own
  root (``H_s T``, ``T = I − 1⊗e_rootᵀ``); ``rooting="at"`` (the paper's) to ``Y`` minus
  the AT root ``Y_root``.

Learnable: ``λ_s = exp(log_lambda_s)`` (positive) and the confidence exponent ``κ``
(``w = conf^exp(κ)``; κ = 0 uses the confidences as given).  One difference from the numpy
solver, by design: a frame with neither a hip nor a shoulder pair triangulated keeps a
fixed world yaw (numpy borrows a neighbouring frame's).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ..skeleton import Skeleton
from .geometry import TorchRig, undistort_normalized


def canonical_rotations(X: torch.Tensor, skeleton: Skeleton, up=(0.0, 0.0, 1.0)) -> torch.Tensor:
    """Torch twin of :func:`ppp_toolkit.priors.canonical.canonical_rotations`: ``(B, J, 3)`` -> ``(B, 3, 3)``."""
    z = torch.as_tensor(np.asarray(up, float) / np.linalg.norm(up), dtype=X.dtype, device=X.device)
    across = (X[:, skeleton.fid("right_hip")] - X[:, skeleton.fid("left_hip")]) + (
        X[:, skeleton.fid("right_shoulder")] - X[:, skeleton.fid("left_shoulder")]
    )
    across = across - (across @ z)[:, None] * z
    x = across / torch.linalg.norm(across, dim=-1, keepdim=True).clamp_min(1e-9)
    zz = z.expand_as(x)
    y = torch.cross(zz, x, dim=-1)
    return torch.stack([x, y, zz], dim=1)


def dlt_blocks(xn: torch.Tensor, w: torch.Tensor, rig: TorchRig, squared: bool = False):
    """Per-joint normal equations of the weighted DLT rows.

    ``xn (B, V, J, 2)`` normalised points (NaN = missing), ``w (B, V, J)`` row weights
    (``squared=True``: ``w`` already holds ``w²``).  Returns ``Ablk (B, J, 3, 3) = Σ_v w² a aᵀ``
    and ``g (B, J, 3) = Σ_v w² a b`` (so the AT point solves ``Ablk X = −g``).
    """
    ok = torch.isfinite(xn).all(-1) & (w > 0)
    xn = torch.where(ok[..., None], xn, torch.zeros_like(xn))
    w2 = torch.where(ok, w if squared else w * w, torch.zeros_like(w))
    Rt = torch.cat([rig.R, rig.t[:, :, None]], dim=2)  # (V, 3, 4)
    r1, r2, r3 = Rt[:, 0], Rt[:, 1], Rt[:, 2]  # (V, 4)
    rho1 = xn[..., 0:1] * r3[None, :, None, :] - r1[None, :, None, :]  # (B, V, J, 4)
    rho2 = xn[..., 1:2] * r3[None, :, None, :] - r2[None, :, None, :]
    a1, b1 = rho1[..., :3], rho1[..., 3]
    a2, b2 = rho2[..., :3], rho2[..., 3]
    Ablk = torch.einsum("bvj,bvjk,bvjl->bjkl", w2, a1, a1) + torch.einsum("bvj,bvjk,bvjl->bjkl", w2, a2, a2)
    g = torch.einsum("bvj,bvjk,bvj->bjk", w2, a1, b1) + torch.einsum("bvj,bvjk,bvj->bjk", w2, a2, b2)
    return Ablk, g


def _block_diag(Ablk: torch.Tensor) -> torch.Tensor:
    """``(B, J, 3, 3)`` -> ``(B, 3J, 3J)`` block-diagonal."""
    B, J = Ablk.shape[:2]
    out = Ablk.new_zeros(B, J, 3, J, 3)
    idx = torch.arange(J)
    out[:, idx, :, idx, :] = Ablk.permute(1, 0, 2, 3)
    return out.reshape(B, 3 * J, 3 * J)


def kron_rot(R: torch.Tensor, J: int) -> torch.Tensor:
    """``(B, 3, 3)`` -> ``(B, 3J, 3J)`` = ``I_J ⊗ R``."""
    eye = torch.eye(J, dtype=R.dtype, device=R.device)
    return torch.einsum("ij,bkl->bikjl", eye, R).reshape(R.shape[0], 3 * J, 3 * J)


ROOTINGS = ("self", "at")
NORMALIZATIONS = ("angle", "metric")


def prior_operators(skeleton: Skeleton, pcas: dict, rooting: str = "self") -> dict:
    """Canonical-frame operators per hop: ``H_s (3J, 3J)`` and ``c_s = G3 N_s μ_s (3J,)``.

    ``H_s = G3 N_s C3`` (``rooting="at"``) or ``G3 N_s C3 T`` (``"self"``); ``pcas``:
    ``{hop: (mean (3K,), components (D, 3K))}`` (numpy, mm).
    """
    J = skeleton.n_joints
    T = np.eye(3 * J) - np.kron(np.ones((J, 1)) @ np.eye(J)[[skeleton.root]], np.eye(3))
    out = {}
    for s, (mean, comps) in sorted(pcas.items()):
        C3, G3 = skeleton.C3(s), skeleton.G3(s)
        M = np.asarray(comps, float).reshape(-1, C3.shape[0])
        N = np.eye(C3.shape[0]) - M.T @ M
        H = G3 @ N @ C3
        if rooting == "self":
            H = H @ T
        out[int(s)] = (H, G3 @ N @ np.asarray(mean, float))
    return out


def numpy_ht_defaults() -> dict:
    """The IRLS settings ``ppp triangulate`` uses for HT (kept in sync by reading them); the
    robust scale is the fixed reference scale (the layer has no first pass to measure one)."""
    from ..triangulation import TriangulationConfig
    from ..triangulation.calibrate import REFERENCE_SCALE

    cfg = TriangulationConfig(method="ht")
    scale = cfg.robust_scale
    return {
        "robust_scale": REFERENCE_SCALE if isinstance(scale, str) else float(scale),
        "robust_iters": tuple(cfg.spec.irls),
        "robust_kernel": cfg.robust_kernel,
    }


def numpy_equivalent() -> dict:
    """Keyword arguments of :func:`ppp_toolkit.triangulation.triangulate` whose HT this layer
    reproduces: the paper's prior (no per-sequence self-calibration, no PPCA penalty inside
    the subspaces), raw confidences and the fixed robust scale of :func:`numpy_ht_defaults`.
    The layer solves one batch at a time and has no sequences to calibrate on."""
    return {
        "adapt": False,
        "ppca_beta": 0.0,
        "confidence_reference": 0.0,
        "robust_scale": numpy_ht_defaults()["robust_scale"],
    }


def _solve3(A, b, usable):
    """Batched 3×3 solves ``A X = b``; blocks of unusable joints (no data) are replaced by the
    identity (their result is meaningless and masked by callers), no ridge elsewhere."""
    eye3 = torch.eye(3, dtype=A.dtype, device=A.device)
    A = torch.where(usable[..., None, None], A, eye3)
    return torch.linalg.solve(A, b[..., None])[..., 0]


class HTLayer(nn.Module):
    """Holistic triangulation as a layer (see module docstring).

    Args:
        skeleton: the skeleton (frame roles, root, hop matrices).
        pcas: ``{hop: (mean (3K,), components (D, 3K))}`` in the canonical frame, mm.
        lambdas: initial ``{hop: λ}`` (> 0; λ = 0 is stored as 1e-12).
        mean_pose: ``(3J,)`` mean canonical pose (the prior's hop-0 mean; default: from
            ``pcas[0]``), used for the root of a frame whose AT root is missing (``"at"``).
        up: world up vector of the rig (canonical ``z``).
        rooting: ``"self"`` or ``"at"``; normalization: ``"angle"`` or ``"metric"``.
        min_views: views a joint needs for a data term (>= 2).
        learn_lambda / learn_confidence: make ``λ`` / the confidence exponent trainable.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        pcas: dict,
        lambdas: dict,
        up=(0.0, 0.0, 1.0),
        rooting: str = "self",
        normalization: str = "angle",
        min_views: int = 2,
        learn_lambda: bool = True,
        learn_confidence: bool = True,
        mean_pose=None,
        robust: bool = True,
        robust_scale: float | None = None,
        robust_iters: tuple | None = None,
        robust_kernel: str | None = None,
    ):
        super().__init__()
        if rooting not in ROOTINGS:
            raise ValueError(f"rooting must be one of {ROOTINGS}, got {rooting!r}")
        if normalization not in NORMALIZATIONS:
            raise ValueError(f"normalization must be one of {NORMALIZATIONS}, got {normalization!r}")
        self.skeleton = skeleton
        self.hops = sorted(int(s) for s in pcas)
        u = np.asarray(up, float)
        self.up = tuple(float(x) for x in u / np.linalg.norm(u))
        self.rooting, self.normalization, self.min_views = rooting, normalization, int(min_views)
        d = numpy_ht_defaults()
        robust_kernel = robust_kernel or d["robust_kernel"]
        if robust_kernel not in ("cauchy", "huber"):
            raise ValueError(f"robust_kernel must be cauchy or huber, got {robust_kernel!r}")
        self.robust = bool(robust)
        self.robust_scale = float(robust_scale if robust_scale is not None else d["robust_scale"])
        self.robust_iters = tuple(int(x) for x in (robust_iters if robust_iters is not None else d["robust_iters"]))
        self.robust_kernel = robust_kernel
        ops = prior_operators(skeleton, pcas, rooting)
        self.register_buffer("H", torch.tensor(np.stack([ops[s][0] for s in self.hops]), dtype=torch.float64))
        self.register_buffer("c", torch.tensor(np.stack([ops[s][1] for s in self.hops]), dtype=torch.float64))
        if mean_pose is None:
            mean_pose = np.asarray(pcas[0][0], float) if 0 in pcas else np.zeros(3 * skeleton.n_joints)
        self.register_buffer(
            "mean_pose", torch.tensor(np.asarray(mean_pose, float).reshape(skeleton.n_joints, 3), dtype=torch.float64)
        )
        lam = torch.tensor([math.log(max(float(lambdas.get(s, 0.0)), 1e-12)) for s in self.hops], dtype=torch.float64)
        self.log_lambda = nn.Parameter(lam, requires_grad=learn_lambda)
        self.log_conf_power = nn.Parameter(torch.zeros((), dtype=torch.float64), requires_grad=learn_confidence)

    def extra_repr(self) -> str:
        return (
            f"hops={self.hops}, rooting={self.rooting}, normalization={self.normalization}, up={self.up}, "
            f"robust={self.robust}"
        )

    def config(self) -> dict:
        """The fixed (non-learned) settings, as saved in model files."""
        return {
            "hops": list(self.hops),
            "up": list(self.up),
            "rooting": self.rooting,
            "normalization": self.normalization,
            "min_views": self.min_views,
            "robust": self.robust,
            "robust_scale": self.robust_scale,
            "robust_iters": list(self.robust_iters),
            "robust_kernel": self.robust_kernel,
        }

    def _irls(self, Y, xn, rig):
        """IRLS weights ``(B, V, J)`` from normalised residuals of ``Y (B, J, 3)`` (as ``robust.irls_weights``)."""
        xc = torch.einsum("vab,njb->nvja", rig.R, Y) + rig.t[None, :, None, :]
        z = xc[..., 2]
        okz = z > 0
        zs = torch.where(okz, z, torch.ones_like(z))
        r = xn - xc[..., :2] / zs[..., None]
        e2 = (r * r).sum(-1)
        if self.robust_kernel == "cauchy":
            w = 1.0 / (1.0 + e2 / (self.robust_scale**2))
        else:
            e = torch.sqrt(e2 + 1e-300)
            w = torch.clamp(self.robust_scale / e, max=1.0)
        return torch.where(okz, w, torch.ones_like(w))

    @property
    def lambdas(self) -> dict:
        return {s: float(v) for s, v in zip(self.hops, torch.exp(self.log_lambda.detach()).tolist())}

    def weights(self, conf: torch.Tensor) -> torch.Tensor:
        """Row weights ``w = conf^exp(κ)`` (0 where ``conf <= 0``)."""
        p = torch.exp(self.log_conf_power).to(conf.dtype)
        ok = conf > 0
        return torch.where(ok, torch.where(ok, conf, torch.ones_like(conf)) ** p, torch.zeros_like(conf))

    def forward(self, uv: torch.Tensor, conf: torch.Tensor, rig: TorchRig, return_at: bool = False):
        """``uv (B, V, J, 2)`` distorted pixels (NaN = missing), ``conf (B, V, J)`` -> ``Y (B, J, 3)`` mm."""
        ok = torch.isfinite(uv).all(-1) & (conf > 0)
        pp = rig.K[:, :2, 2].to(uv.dtype)[None, :, None, :].expand_as(uv)
        uv = torch.where(ok[..., None], uv, pp)  # NaN-free input keeps gradients finite
        xn = undistort_normalized(uv, rig)
        w = torch.where(ok, self.weights(torch.where(ok, conf, torch.zeros_like(conf))), torch.zeros_like(conf))
        return self.solve_normalized(xn, w, rig, return_at)

    # -------------------------------------------------------------- the solve
    def _depth_factor(self, X, valid, rig):
        """``(z̄_j / z_vj)²`` per (frame, view, joint), 1 where undefined."""
        z = torch.einsum("vk,bjk->bvj", rig.R[:, 2].to(X.dtype), X) + rig.t[:, 2].to(X.dtype)[None, :, None]
        ok = valid & (z > 0)
        zs = torch.where(ok, z, torch.zeros_like(z))
        cnt = ok.sum(1, keepdim=True)
        zbar = zs.sum(1, keepdim=True) / cnt.clamp_min(1)
        f = (zbar / torch.where(ok, z, torch.ones_like(z))) ** 2
        return torch.where(ok, f, torch.ones_like(f))

    def _rotations(self, X, usable):
        """World -> canonical ``R (B, 3, 3)`` from the AT pose (pairs with a missing joint skipped)."""
        sk = self.skeleton
        z = torch.tensor(self.up, dtype=X.dtype, device=X.device)
        acc = torch.zeros_like(X[:, 0])
        for a, b in (("right_hip", "left_hip"), ("right_shoulder", "left_shoulder")):
            ia, ib = sk.fid(a), sk.fid(b)
            ok = (usable[:, ia] & usable[:, ib]).to(X.dtype)[:, None]
            acc = acc + ok * (X[:, ia] - X[:, ib])
        acc = acc - (acc @ z)[:, None] * z
        n = torch.linalg.norm(acc, dim=-1, keepdim=True)
        good = n > 1e-9
        # fallback (no pair): the world axis most orthogonal to up, projected
        e = torch.eye(3, dtype=X.dtype, device=X.device)[int(np.argmin(np.abs(self.up)))]
        e = e - (e @ z) * z
        x = torch.where(good, acc / torch.where(good, n, torch.ones_like(n)), (e / torch.linalg.norm(e)).expand_as(acc))
        zz = z.expand_as(x)
        return torch.stack([x, torch.cross(zz, x, dim=-1), zz], dim=1)

    def solve_normalized(self, xn, w, rig: TorchRig, return_at: bool = False):
        """HT on normalised undistorted points ``xn (B, V, J, 2)`` with row weights ``w (B, V, J)``."""
        B, V, J, _ = xn.shape
        dt = xn.dtype
        rig = rig.to(dt)
        valid = torch.isfinite(xn).all(-1) & (w > 0)
        usable = valid.sum(1) >= self.min_views  # (B, J)
        w2 = torch.where(valid & usable[:, None], w * w, torch.zeros_like(w))
        c2u = w2
        Ablk, g = dlt_blocks(xn, w2, rig, squared=True)
        X = _solve3(Ablk, -g, usable)
        fw = torch.ones_like(w2)
        if self.normalization == "angle":
            fw = self._depth_factor(X, w2 > 0, rig)
            w2 = c2u * fw
            Ablk, g = dlt_blocks(xn, w2, rig, squared=True)
            X = _solve3(Ablk, -g, usable)
        if self.robust:
            for _ in range(self.robust_iters[0]):
                w2 = c2u * fw * self._irls(X, xn, rig)
                Ablk, g = dlt_blocks(xn, w2, rig, squared=True)
                X = _solve3(Ablk, -g, usable)
        lam = torch.exp(self.log_lambda).to(dt)
        H, c = self.H.to(dt), self.c.to(dt)
        P = torch.einsum("s,sji,sjk->ik", lam, H, H)
        P = 0.5 * (P + P.T)
        q = torch.einsum("s,sji,sj->i", lam, H, c)
        Rc = self._rotations(X, usable)
        KR = kron_rot(Rc, J)
        rhs_c = q.expand(B, -1)
        if self.rooting == "at":
            Zat = torch.einsum("bik,bjk->bji", Rc, X)  # (B, J, 3) canonical
            root_ok = usable[:, self.skeleton.root]
            cnt = usable.sum(1, keepdim=True).clamp_min(1).to(dt)
            fb = torch.where(usable[..., None], Zat - self.mean_pose.to(dt), torch.zeros_like(Zat)).sum(1) / cnt
            Zr = torch.where(root_ok[:, None], Zat[:, self.skeleton.root], fb)  # mean-pose fallback (as numpy)
            Zroot = Zr.repeat(1, J)
            rhs_c = rhs_c + Zroot @ P.T
        Pw = KR.transpose(1, 2) @ P @ KR
        prior_rhs = torch.einsum("bji,bj->bi", KR, rhs_c)
        n_ht = 1 + (self.robust_iters[1] if self.robust else 0)
        Y = None  # the current HT pose (set by the first solve, re-weighted from by the next)
        for k in range(n_ht):
            if k > 0:
                w2h = c2u * self._irls(Y, xn, rig) * fw
                Ablk, g = dlt_blocks(xn, w2h, rig, squared=True)
            A = _block_diag(Ablk) + Pw
            rhs = prior_rhs - g.reshape(B, 3 * J)
            Y = torch.linalg.solve(A, rhs[..., None])[..., 0].reshape(B, J, 3)
        if return_at:
            return Y, torch.where(usable[..., None], X, torch.full_like(X, float("nan")))
        return Y
