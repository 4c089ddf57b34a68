"""Built-in demo data: a synthetic ring rig and smooth poses sampled from a prior.

Nothing here is real data.  ``sample_poses`` draws a smooth random walk in the latent
space of the prior's hop-0 PCA (an AR(1) process per component whose stationary spread
equals the component's explained standard deviation), adds a slow walk in position and
heading, and puts the feet on the floor (z-up, millimetres).  The poses are as plausible
as the linear prior makes them; they are a smoke test of the pipeline, not a benchmark.
"""

from __future__ import annotations

import numpy as np

from .cameras import Camera, Rig
from .priors.bundle import PriorBundle
from .types import Poses


def ring_rig(
    n_views: int = 4,
    radius_mm: float = 4500.0,
    height_mm: float = 1600.0,
    target=(0.0, 0.0, 900.0),
    focal_px: float = 1150.0,
    size=(1000, 1000),
) -> Rig:
    """``n_views`` pinhole cameras on a circle, all looking at ``target`` (z-up world, mm)."""
    cams = []
    w, h = size
    K = np.array([[focal_px, 0, w / 2], [0, focal_px, h / 2], [0, 0, 1.0]])
    tgt = np.asarray(target, float)
    for i in range(n_views):
        a = 2 * np.pi * i / n_views + np.pi / 4
        c = np.array([radius_mm * np.cos(a), radius_mm * np.sin(a), height_mm])
        fwd = tgt - c
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd])  # rows: camera x (right), y (down), z (forward)
        cams.append(Camera(K, R, -R @ c, np.zeros(5), np.array(size, float), f"ring{i}"))
    return Rig(tuple(cams), "mm")


def sample_poses(
    prior: PriorBundle,
    n_frames: int = 2000,
    seed: int = 0,
    fps: float = 30.0,
    smoothness: float = 0.97,
    latent_dims: int = 10,
) -> Poses:
    """Smooth synthetic poses ``(F, J, 3)`` mm from the prior's hop-0 PCA (see module doc)."""
    rng = np.random.default_rng(seed)
    sk = prior.skeleton
    J = sk.n_joints
    h0 = prior.hop(0, D=min(latent_dims, prior.pca[0].components.shape[0]))
    D = h0.dim
    sd = np.sqrt(np.maximum(h0.explained_variance, 0.0))
    eps = rng.standard_normal((n_frames, D)) * sd * np.sqrt(1 - smoothness**2)
    z = np.empty((n_frames, D))
    z[0] = rng.standard_normal(D) * sd
    # AR(1): z_t = a z_{t-1} + e_t, written as a cumulative filter (vectorised via lfilter)
    from scipy.signal import lfilter

    z = lfilter([1.0], [1.0, -smoothness], np.vstack([z[:1], eps[1:]]), axis=0)
    canon = (h0.mean + z @ h0.components).reshape(n_frames, J, 3)
    yaw = np.cumsum(rng.normal(0, 0.02, n_frames)) + rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.zeros((n_frames, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    world = np.einsum("fij,fkj->fki", Rz, canon)
    pos = np.cumsum(rng.normal(0, 4.0, (n_frames, 2)), axis=0)
    pos -= pos.mean(0)
    pos = np.clip(pos, -800, 800)
    world[..., :2] += pos[:, None, :]
    ankles = [sk.index(n) for n in sk.joint_names if "ankle" in n] or list(range(J))
    world[..., 2] -= np.nanmin(world[:, ankles, 2], axis=1, keepdims=True)
    return Poses(
        world,
        sk,
        fps,
        np.full(n_frames, "synthetic"),
        np.full(n_frames, "demo"),
        np.arange(n_frames),
        meta={"synthetic": True, "seed": seed, "generator": "ppp_toolkit.demo.sample_poses"},
    )


#: the method rows of the demo comparison: (label, method, robust)
def demo_methods() -> tuple:
    """``(label, method, robust)`` rows of the demo, from the method registry: every per-frame
    method with its defaults, plus the robust variant of a method whose default is not robust.
    Methods with a temporal stage (``sht``) are left out: :func:`sample_poses` is not physical
    motion (its bone lengths change from frame to frame and its shape moves at every frame),
    so a method that assumes constant bones and smooth trajectories would be measured on
    what it is not for (reports/sht.md has its numbers on real motion)."""
    from .triangulation.methods import REGISTRY

    rows = []
    for m in REGISTRY.values():
        if "temporal" in m.stages:
            continue
        if m.robust_default:
            rows.append((f"{m.name.upper()} (default)", m.name, None))
            continue
        rows.append((m.name.upper(), m.name, False))
        if m.supports_robust:
            rows.append((f"{m.name.upper()} robust", m.name, True))
    return tuple(rows)


DEMO_METHODS = demo_methods()


def run_demo(
    n_frames: int = 2000, seed: int = 0, noise: str = "typical", n_views: int = 4, R: float = 0.2, prior=None
) -> dict:
    """The whole pipeline on built-in synthetic data; returns the comparison rows.

    Poses from :func:`sample_poses` (seeded), the :func:`ring_rig`, the ``noise`` preset of
    :mod:`ppp_toolkit.simulate`, then LT / AT / robust AT / HT (defaults of
    :func:`ppp_toolkit.triangulation.triangulate`), each scored against the ground truth
    (MPJPE, PA-MPJPE, GT-referenced PPP@R with the prior's occupancy matrices).
    """
    import time

    from .errors import InputError
    from .metrics.report import Params, evaluate, summarize
    from .priors.bundle import load_prior
    from .priors.plausibility import PlausibilityPrior
    from .simulate import simulate_predictions
    from .triangulation import triangulate

    if n_frames < 1:
        raise InputError(f"--frames must be at least 1, got {n_frames}")
    if n_views < 2:
        raise InputError(f"--views must be at least 2, got {n_views}")
    bundle = load_prior(prior)
    plaus = PlausibilityPrior.from_bundle(bundle)
    t0 = time.perf_counter()
    poses = sample_poses(bundle, n_frames, seed)
    rig = ring_rig(n_views)
    preds = simulate_predictions(poses, rig, noise, seed=seed, center=False)
    t_data = time.perf_counter() - t0
    params = Params(R=(R,)).validate()
    key = f"ppp@{R:g}"
    rows = []
    from .triangulation.kernels import warm_up

    warm_up()  # load (on a fresh install: compile) the kernels outside the timed calls
    for label, method, robust in DEMO_METHODS:
        res = triangulate(preds, method=method, prior=bundle, robust=robust)
        fm = evaluate(
            res.poses,
            bundle.skeleton,
            gt=preds.joints3d_gt,
            prior=plaus,
            params=params,
            subject=preds.subject,
            action=preds.action,
        )
        o = summarize(fm).overall
        rows.append(
            {
                "method": label,
                "mpjpe_mm": o["mpjpe"],
                "pa_mpjpe_mm": o["pa_mpjpe"],
                "ppp": o[key],
                "ppp_bones": o[f"ppp_bones@{R:g}"],
                "fps": res.summary.get("fps"),
            }
        )
    return {
        "rows": rows,
        "frames": n_frames,
        "views": n_views,
        "noise": noise,
        "seed": seed,
        "R": R,
        "prior": bundle.identity(),
        "data_seconds": t_data,
    }
