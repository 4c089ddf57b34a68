"""Synthetic scenes for the triangulation tests: a distorted ring rig, poses, priors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ppp_toolkit.cameras import Rig
from ppp_toolkit.demo import ring_rig
from ppp_toolkit.priors.bundle import HopPCA, PriorBundle
from ppp_toolkit.types import Predictions

# a canonical (root at origin, right = +x, forward = +y, z up) standing pose, mm
BASE = {
    "pelvis": (0, 0, 0),
    "r_hip": (120, 0, 0),
    "r_knee": (125, 10, -440),
    "r_ankle": (130, -20, -870),
    "l_hip": (-120, 0, 0),
    "l_knee": (-125, 10, -440),
    "l_ankle": (-130, -20, -870),
    "spine": (0, 10, 230),
    "thorax": (0, 20, 480),
    "neck": (0, 25, 580),
    "head": (0, 40, 700),
    "l_shoulder": (-170, 15, 500),
    "l_elbow": (-200, 40, 230),
    "l_wrist": (-210, 120, 0),
    "r_shoulder": (170, 15, 500),
    "r_elbow": (200, 40, 230),
    "r_wrist": (210, 120, 0),
}


def base_pose(sk) -> np.ndarray:
    return np.array([BASE[n] for n in sk.joint_names], float)


def constraint_basis(sk) -> np.ndarray:
    """Orthonormal basis (51, r) of canonical pose offsets keeping root = 0 and the
    across vector (r_hip - l_hip + r_shoulder - l_shoulder) along x."""
    J = sk.n_joints
    rows = []
    for k in range(3):
        e = np.zeros((J, 3))
        e[sk.root, k] = 1
        rows.append(e.ravel())
    e = np.zeros((J, 3))
    e[sk.fid("right_hip"), 1] += 1
    e[sk.fid("left_hip"), 1] -= 1
    e[sk.fid("right_shoulder"), 1] += 1
    e[sk.fid("left_shoulder"), 1] -= 1
    rows.append(e.ravel())
    A = np.array(rows)
    _, _, vt = np.linalg.svd(A)
    return vt[len(rows) :].T


def hop_pca(feats: np.ndarray, hop: int) -> HopPCA:
    mean = feats.mean(0)
    _, s, vt = np.linalg.svd(feats - mean, full_matrices=True)
    var = np.zeros(vt.shape[0])
    var[: len(s)] = s**2 / (len(feats) - 1)
    return HopPCA(hop, mean, vt, var, var / max(var.sum(), 1e-30), float(var.sum()), len(feats))


def make_prior(sk, canon: np.ndarray, dims: dict, lambdas: dict, hops=(0, 1, 2)) -> PriorBundle:
    pca = {}
    for h in hops:
        C = sk.C(h)
        f = np.einsum("kj,fjc->fkc", C, canon).reshape(len(canon), -1)
        pca[h] = hop_pca(f, h)
    return PriorBundle(sk, pca, dict(dims), dict(lambdas), {"up": [0, 0, 1]}, n_train_frames=len(canon))


def subspace_poses(sk, n: int, rank: int, seed: int, coef_seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Canonical poses in a rank-``rank`` affine subspace (exactly canonical), and its directions."""
    rng = np.random.default_rng(seed)
    B = constraint_basis(sk)
    D = B @ np.linalg.qr(rng.standard_normal((B.shape[1], rank)))[0]  # (51, rank)
    a = np.random.default_rng(coef_seed if coef_seed is not None else seed + 1000).normal(0, 60, (n, rank))
    return base_pose(sk)[None] + (a @ D.T).reshape(n, sk.n_joints, 3), D


def place(canon: np.ndarray, seed: int, spread: float = 400.0) -> np.ndarray:
    """Random yaw + ground translation of canonical poses (pelvis ~ 950 mm above ground)."""
    rng = np.random.default_rng(seed)
    F = len(canon)
    th = rng.uniform(-np.pi, np.pi, F)
    c, s = np.cos(th), np.sin(th)
    R = np.zeros((F, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1
    X = np.einsum("fab,fjb->fja", R, canon)
    X[..., :2] += rng.uniform(-spread, spread, (F, 1, 2))
    X[..., 2] += 950.0
    return X


def distorted_ring(n_views=4) -> Rig:
    rig = ring_rig(n_views)
    dists = [
        [-0.2, 0.24, -0.0014, -0.001, -0.003],
        [0, 0, 0, 0, 0],
        [-0.19, 0.22, 0.0015, -0.0006, 0.007],
        [0.05, -0.02, 0, 0, 0],
    ]
    cams = tuple(replace(c, dist=np.array(dists[i % 4], float)) for i, c in enumerate(rig.cameras))
    return Rig(cams, "mm")


def predictions(X: np.ndarray, rig: Rig, sk, seed: int = 0, noise_px: float = 0.0) -> Predictions:
    rng = np.random.default_rng(seed)
    uv = rig.project(X)
    if noise_px:
        uv = uv + rng.normal(0, noise_px, uv.shape)
    conf = rng.uniform(0.5, 1.0, uv.shape[:3])
    conf[np.isnan(uv).any(-1)] = 0
    return Predictions(uv, conf, rig, sk, joints3d_gt=X)
