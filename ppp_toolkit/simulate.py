"""Detector-error models: turn ground-truth 3D poses into realistic 2D predictions.

``simulate_predictions(poses, rig, noise)`` projects the poses through the real rig (with
its lens distortion) and corrupts the projections the way a 2D keypoint detector does.
The model, applied in this order to every (frame F, view V, joint J), is documented with
every preset's numbers in ``data_specs/noise-models.md``:

1. **Gaussian noise** per coordinate, std ``sigma_px`` (``sigma_extremity_px`` for the
   skeleton's ``extremities`` -- wrists and ankles -- and ``sigma_joint_px[name]`` where set).
2. **Left/right swaps** per (frame, view): with probability ``swap_body_rate`` every
   left/right pair is exchanged (the detector took the person for facing the other way);
   otherwise with probability ``swap_limb_rate`` one limb, chosen uniformly, is exchanged
   (a limb = the left/right pairs connected in the tree: hip-knee-ankle, shoulder-elbow-wrist).
3. **Gross outliers** per point with probability ``outlier_rate``: a displacement of
   uniform length in ``[outlier_min_px, outlier_max_px]`` in a uniform direction.
4. **Missed detections** per point with probability ``miss_rate`` (NaN).
5. **Outside the image**: a point whose clean projection or whose final position is outside
   ``[0, w] x [0, h]`` (or that is behind the camera) is missing (NaN, confidence 0).
6. **Confidence** ``clip(conf_base * exp(-e^2 / (2 conf_scale_px^2)) + N(0, conf_noise),
   conf_min, 1)`` where ``e`` is the point's pixel error.  For a gross error (outlier or
   swap) the detector is *confidently wrong* with probability ``confident_error_rate``: then
   ``e`` is the Gaussian part of the error only, so its score looks like a good point's.

**Pixel scaling.**  Every pixel quantity of a model (``sigma_*``, outlier range,
``conf_scale_px``) is defined for a camera of focal length ``reference_focal_px`` = 1150 px
(Human3.6M: 1000 px images).  With ``focal_scaling`` (default) they are multiplied per
camera by ``f / reference_focal_px`` (``f`` = mean of ``fx``, ``fy``), so a preset means
the same angular error on any rig.

**Placement** (``center=True``).  The rig's *up* is estimated from the cameras (the mean of
their image-up directions, snapped to the nearest axis within 30 deg) unless given, and its
*look-at point* is the point of the ground plane (through the world origin, normal to up)
nearest in least squares to every camera's optical axis.  The poses are z-up; they are
rotated so their z goes to the rig's up (identity for a z-up rig), then each sequence --
each distinct (subject, action) -- is translated along the ground so that its mean pelvis
lies over the look-at point.  Height is kept (the poses' floor is the rig's ground plane),
and the motion within a sequence is kept (no per-frame re-centring).

**Joint convention** (``convention``, default ``mocap`` = identity).  After placement, in
the rig's world, the ground-truth joints are turned into the joints a detector would
report (:mod:`ppp_toolkit.conventions`, ``data_specs/conventions.md``; body-frame up =
the placement's up); those are projected *and* written as ``joints3d_gt``.

Randomness: one ``numpy.random.default_rng(seed)``; frames are processed in fixed chunks of
``SIM_CHUNK`` (4096) frames (bounded memory) and in each chunk every random array is drawn
with the full ``(F_chunk, V, J)`` shape in a fixed order, whatever the rates, so the same
seed gives identical arrays bit for bit and ``rate = 0`` really means never.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .cameras import Rig
from .conventions import DEFAULT_CONVENTION, Convention, check_skeleton, load_convention
from .datafiles import builtin_json, read_user_json
from .errors import InputError
from .skeleton import Skeleton, load_skeleton
from .types import Poses, Predictions, check_world_bound
from .up import estimate_rig_up, parse_up  # noqa: F401  (re-exported: the up rules live in ppp_toolkit.up)

PRESETS = ("clean", "typical", "hard")

# bit flags of ``Predictions.extra['sim_errors']`` (F, V, J) uint8
ERR_OUTLIER = 1
ERR_SWAP_LIMB = 2
ERR_SWAP_BODY = 4
ERR_MISSED = 8
ERR_OUTSIDE = 16
ERR_CONFIDENT = 32  # a gross error whose confidence ignores the gross part


@dataclass(frozen=True)
class NoiseModel:
    """Every parameter of the detector-error model (pixels at ``reference_focal_px``)."""

    name: str = "custom"
    sigma_px: float = 0.0
    sigma_extremity_px: float = 0.0
    sigma_joint_px: dict = field(default_factory=dict)  # {joint name: px} overrides
    swap_limb_rate: float = 0.0
    swap_body_rate: float = 0.0
    outlier_rate: float = 0.0
    outlier_min_px: float = 30.0
    outlier_max_px: float = 150.0
    miss_rate: float = 0.0
    mark_outside: bool = True
    conf_base: float = 1.0
    conf_scale_px: float = 10.0
    conf_noise: float = 0.0
    conf_min: float = 0.01
    confident_error_rate: float = 0.0
    focal_scaling: bool = True
    reference_focal_px: float = 1150.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["sigma_joint_px"] = dict(self.sigma_joint_px)
        return d

    def sigmas(self, skeleton: Skeleton) -> np.ndarray:
        """Per-joint std ``(J,)`` in reference pixels."""
        s = np.full(skeleton.n_joints, float(self.sigma_px))
        s[list(skeleton.extremities)] = self.sigma_extremity_px
        for name, v in self.sigma_joint_px.items():
            if name not in skeleton.joint_names:
                raise InputError(
                    f"noise model '{self.name}': key 'sigma_joint_px': unknown joint '{name}' for skeleton "
                    f"'{skeleton.name}'; valid joints: {', '.join(skeleton.joint_names)}"
                )
            s[skeleton.index(name)] = v
        return s


_RATES = ("swap_limb_rate", "swap_body_rate", "outlier_rate", "miss_rate", "confident_error_rate")
_NONNEG = ("sigma_px", "sigma_extremity_px", "outlier_min_px", "outlier_max_px", "conf_noise")
_BOOLS = ("mark_outside", "focal_scaling")


def noise_model_from_dict(d: dict, source: str = "<dict>") -> NoiseModel:
    """Build and validate a :class:`NoiseModel`; unknown keys or bad values -> InputError."""
    if not isinstance(d, dict):
        raise InputError(f"{source}: expected a JSON object of noise parameters, got {type(d).__name__}")
    known = {f.name for f in fields(NoiseModel)}
    extra = set(d) - known - {"description", "$comment"}
    if extra:
        raise InputError(f"{source}: unknown key '{sorted(extra)[0]}'; valid keys: {', '.join(sorted(known))}")
    kw = {}
    for k, v in d.items():
        if k in ("description", "$comment"):
            continue
        bad = lambda why: InputError(f"{source}: key '{k}': {why}, got {v!r}")
        if k == "name":
            if not isinstance(v, str):
                raise bad("expected a string")
            kw[k] = v
        elif k in _BOOLS:
            if not isinstance(v, bool):
                raise bad("expected true or false")
            kw[k] = v
        elif k == "sigma_joint_px":
            if not isinstance(v, dict) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0
                for x in v.values()
            ):
                raise bad("expected an object {joint name: pixels >= 0}")
            kw[k] = {str(a): float(b) for a, b in v.items()}
        else:
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise bad("expected a finite number")
            v = float(v)
            if k in _RATES and not 0.0 <= v <= 1.0:
                raise bad("expected a probability in [0, 1]")
            if k in _NONNEG and v < 0:
                raise bad("expected a value >= 0")
            if k in ("conf_base", "conf_min") and not 0.0 <= v <= 1.0:
                raise bad("expected a value in [0, 1]")
            if k in ("conf_scale_px", "reference_focal_px") and v <= 0:
                raise bad("expected a value > 0")
            kw[k] = v
    m = NoiseModel(**kw)
    if m.outlier_max_px < m.outlier_min_px:
        raise InputError(
            f"{source}: key 'outlier_max_px': must be >= outlier_min_px ({m.outlier_min_px}), got {m.outlier_max_px}"
        )
    return m


def load_noise_model(name_or_path: str | Path | NoiseModel) -> NoiseModel:
    """A preset by name (``clean``, ``typical``, ``hard``) or a user's JSON file.

    A JSON file may set any subset of the :class:`NoiseModel` fields (the rest keep the
    dataclass defaults, i.e. no noise); it may also start from a preset with
    ``"base": "typical"``.
    """
    if isinstance(name_or_path, NoiseModel):
        return name_or_path
    s = str(name_or_path)
    if s in PRESETS:
        return noise_model_from_dict(builtin_json("noise", s), source=f"noise preset '{s}'")
    p = Path(s)
    if not p.is_file():
        raise InputError(f"noise model '{s}': not a preset ({', '.join(PRESETS)}) and no such file")
    d = read_user_json(p)
    if isinstance(d, dict) and "base" in d:
        base = d.pop("base")
        if base not in PRESETS:
            raise InputError(f"{p}: key 'base': expected one of {', '.join(PRESETS)}, got {base!r}")
        merged = load_noise_model(base).to_dict()
        merged["name"] = p.stem
        merged.update(d)
        d = merged
    elif isinstance(d, dict):
        d.setdefault("name", p.stem)
    return noise_model_from_dict(d, source=str(p))


# ---------------------------------------------------------------------- placement
def look_at_point(rig: Rig, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Point ``(3,)`` of the plane through the origin normal to ``up`` nearest to all optical axes.

    Least squares: minimise ``sum_v |(I - d_v d_v^T)(p - c_v)|^2`` over ``p = B q`` in
    the plane (``c_v`` centre, ``d_v`` optical axis of camera v).  World units of the rig.
    """
    u = np.asarray(up, float)
    u = u / np.linalg.norm(u)
    a = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1)
    B = np.stack([b1, np.cross(u, b1)], axis=1)  # (3, 2)
    A_sum = np.zeros((3, 3))
    b_sum = np.zeros(3)
    for c in rig.cameras:
        d = c.R[2]  # optical axis in world
        A = np.eye(3) - np.outer(d, d)
        A_sum += A
        b_sum += A @ c.center
    M = B.T @ A_sum @ B
    if np.linalg.cond(M) > 1e12:  # all axes parallel to each other and to the ground
        return np.zeros(3)
    q = np.linalg.solve(M, B.T @ b_sum)
    return B @ q


def rotation_between(a, b) -> np.ndarray:
    """Smallest rotation ``(3, 3)`` taking unit vector ``a`` to unit vector ``b``."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        p = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        p /= np.linalg.norm(p)
        return 2 * np.outer(p, p) - np.eye(3)
    Vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + Vx + Vx @ Vx / (1 + c)


def place_poses(poses: Poses, rig_mm: Rig, up=None, poses_up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, dict]:
    """Poses ``(F, J, 3)`` mm moved into the rig's world (see module doc) and a record of it."""
    X = np.asarray(poses.joints3d, float)
    rig_up = parse_up(up)
    up_source = "given"
    if rig_up is None:
        rig_up, up_source = estimate_rig_up(rig_mm), "estimated from the cameras"
    Rw = rotation_between(poses_up, rig_up)
    X = X @ Rw.T
    target = look_at_point(rig_mm, rig_up)
    root = poses.skeleton.root
    subj, act = poses.labels("subject"), poses.labels("action")
    keys = np.char.add(np.char.add(subj.astype(str), "\x1f"), act.astype(str))
    uniq, inv = np.unique(keys, return_inverse=True)
    offsets = np.zeros((len(uniq), 3))
    groups = []
    for g, k in enumerate(uniq):
        pel = X[inv == g, root]
        pel = pel[np.isfinite(pel).all(-1)]
        m = pel.mean(0) if len(pel) else np.zeros(3)
        d = target - m
        d = d - (d @ rig_up) * rig_up  # along the ground only: keep the height
        offsets[g] = d
        s, a = k.split("\x1f")
        groups.append({"subject": s, "action": a, "offset_mm": d.tolist(), "n_frames": int((inv == g).sum())})
    X = X + offsets[inv][:, None, :]
    info = {
        "center": True,
        "up": rig_up.tolist(),
        "up_source": up_source,
        "poses_up": list(map(float, poses_up)),
        "rotation": Rw.tolist(),
        "look_at_mm": target.tolist(),
        "sequences": groups,
    }
    return X, info


# ---------------------------------------------------------------------- the model
def limb_groups(skeleton: Skeleton) -> list[list[tuple[int, int]]]:
    """Left/right pairs grouped into limbs: pairs whose left joints are connected in the tree."""
    pairs = list(skeleton.left_right)
    left = {a: i for i, (a, _) in enumerate(pairs)}
    parent = list(range(len(pairs)))

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for i, (a, _) in enumerate(pairs):
        p = skeleton.parents[a]
        if p in left:
            parent[find(i)] = find(left[p])
    comps: dict[int, list] = {}
    for i in range(len(pairs)):
        comps.setdefault(find(i), []).append(pairs[i])
    return [comps[k] for k in sorted(comps)]


def _pixel_scale(rig: Rig, noise: NoiseModel) -> np.ndarray:
    if not noise.focal_scaling:
        return np.ones(len(rig))
    f = np.array([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in rig.cameras])
    return f / noise.reference_focal_px


SIM_CHUNK = 4096
"""Frames per chunk of :func:`simulate_predictions` (part of the reproducibility contract:
the random draws are made chunk by chunk, so this constant must not change between runs)."""


def _draws(rng, F: int, V: int, J: int, n_limbs: int) -> tuple:
    """Every random draw of one block of ``F`` frames, full block shape, fixed order (bit-for-bit
    reproducible): ``(z_noise (F, V, J, 2), u_body, u_limb, limb_choice (F, V), u_out,
    out_angle, out_len, u_conf_err, u_miss, z_conf (F, V, J))``.  The one place that draws, so
    :meth:`StreamedSimulation.skip` moves a generator exactly as :func:`_corrupt` does."""
    z_noise = rng.standard_normal((F, V, J, 2))
    u_body = rng.random((F, V))
    u_limb = rng.random((F, V))
    limb_choice = rng.integers(0, max(n_limbs, 1), size=(F, V))
    u_out = rng.random((F, V, J))
    out_angle = rng.random((F, V, J)) * (2 * np.pi)
    out_len = rng.random((F, V, J))
    u_conf_err = rng.random((F, V, J))
    u_miss = rng.random((F, V, J))
    z_conf = rng.standard_normal((F, V, J))
    return z_noise, u_body, u_limb, limb_choice, u_out, out_angle, out_len, u_conf_err, u_miss, z_conf


def _advance_words(bg, n: int) -> None:
    """Move a PCG64 bit generator ``bg`` past ``n`` 64-bit words, keeping its buffered 32-bit half
    (``advance`` clears it; the draws of :func:`_draws` between never touch it)."""
    st = bg.state
    bg.advance(int(n))
    s2 = bg.state
    s2["has_uint32"], s2["uinteger"] = st["has_uint32"], st["uinteger"]
    bg.state = s2


def _skip_draws(rng, F: int, V: int, J: int, n_limbs: int, bufs: dict) -> None:
    """``rng`` moved exactly as :func:`_draws` moves it, cheaper (~2.7x): the uniform doubles take
    one 64-bit word each (numpy's ``next_double``), so they are skipped with ``advance``; the
    normals (ziggurat, a variable number of words) and the bounded integers (32-bit halves,
    rejections) are drawn into reused buffers.  PCG64 only (``default_rng``); tested against
    :func:`_draws`.  ``bufs``: scratch arrays kept between calls."""
    bg = rng.bit_generator
    for key, shape in (("z_noise", (F, V, J, 2)), ("z_conf", (F, V, J))):
        if key not in bufs or bufs[key].shape != shape:
            bufs[key] = np.empty(shape)
    rng.standard_normal(out=bufs["z_noise"])  # z_noise
    _advance_words(bg, 2 * F * V)  # u_body, u_limb
    rng.integers(0, max(n_limbs, 1), size=(F, V))  # limb_choice
    _advance_words(bg, 5 * F * V * J)  # u_out, out_angle, out_len, u_conf_err, u_miss
    rng.standard_normal(out=bufs["z_conf"])  # z_conf


def _corrupt(uv_gt, rig_mm: Rig, noise: NoiseModel, sigmas, scale, limbs, rng):
    """The detector-error model on clean pixels ``(F, V, J, 2)`` -> (uv, conf, flags)."""
    F, V, J, _ = uv_gt.shape
    z_noise, u_body, u_limb, limb_choice, u_out, out_angle, out_len, u_conf_err, u_miss, z_conf = _draws(
        rng, F, V, J, len(limbs)
    )

    # 1. Gaussian noise
    sd = sigmas[None, None, :, None] * scale[None, :, None, None]
    gauss = z_noise * sd
    uv = uv_gt + gauss
    # 2. swaps (body swap takes precedence over a limb swap in the same view)
    body = u_body < noise.swap_body_rate
    limb = (u_limb < noise.swap_limb_rate) & ~body & (len(limbs) > 0)
    perm = np.broadcast_to(np.arange(J), (F, V, J)).copy()
    flags = np.zeros((F, V, J), np.uint8)
    for li, group in enumerate(limbs):
        m_limb = limb & (limb_choice == li)
        for a, b in group:
            for m, flag in ((m_limb, ERR_SWAP_LIMB), (body, ERR_SWAP_BODY)):
                perm[m, a], perm[m, b] = b, a
                flags[m, a] |= flag
                flags[m, b] |= flag
    uv = np.take_along_axis(uv, perm[..., None], axis=2)
    gauss_err = np.linalg.norm(np.take_along_axis(gauss, perm[..., None], axis=2), axis=-1)
    # 3. gross outliers
    outl = u_out < noise.outlier_rate
    length = (noise.outlier_min_px + out_len * (noise.outlier_max_px - noise.outlier_min_px)) * scale[None, :, None]
    disp = np.stack([np.cos(out_angle), np.sin(out_angle)], -1) * length[..., None]
    uv = np.where(outl[..., None], uv + disp, uv)
    flags[outl] |= ERR_OUTLIER
    # 4. missed detections
    miss = u_miss < noise.miss_rate
    flags[miss] |= ERR_MISSED
    # 5. outside the image / behind the camera
    outside = ~np.isfinite(uv_gt).all(-1)
    if noise.mark_outside:  # cameras with an unknown image size (NaN) count every point as inside
        inside_gt = np.stack([c.in_image(uv_gt[:, v]) for v, c in enumerate(rig_mm.cameras)], axis=1)
        inside = np.stack([c.in_image(uv[:, v]) for v, c in enumerate(rig_mm.cameras)], axis=1)
        outside = outside | ~inside_gt | ~inside
    flags[outside] |= ERR_OUTSIDE
    missing = miss | outside | ~np.isfinite(uv).all(-1)
    # 6. confidences
    gross = (flags & (ERR_OUTLIER | ERR_SWAP_LIMB | ERR_SWAP_BODY)) != 0
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(uv - uv_gt, axis=-1)
    confident = gross & (u_conf_err < noise.confident_error_rate)
    flags[confident] |= ERR_CONFIDENT
    e_ref = np.where(confident, gauss_err, err) / scale[None, :, None]
    conf = noise.conf_base * np.exp(-(e_ref**2) / (2 * noise.conf_scale_px**2)) + noise.conf_noise * z_conf
    conf = np.clip(conf, noise.conf_min, 1.0)
    conf = np.where(missing, 0.0, conf)
    uv = np.where(missing[..., None], np.nan, uv)
    return uv, conf, flags


#: largest accepted seed (numpy's generators take any integer >= 0; 2**63 - 1 keeps it an int64)
SEED_MAX = 2**63 - 1


def check_seed(seed, name: str = "seed") -> int:
    """``seed`` as an int in ``[0, SEED_MAX]``; :class:`InputError` with the range otherwise."""
    try:
        ok = int(seed) == seed and 0 <= int(seed) <= SEED_MAX
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise InputError(f"{name}: expected an integer in [0, 2**63 - 1], got {seed!r}")
    return int(seed)


def simulate_predictions(
    poses: Poses,
    rig: Rig,
    noise: NoiseModel | str = "typical",
    seed: int = 0,
    views: list[int] | None = None,
    center: bool = True,
    up=None,
    convention: Convention | str = DEFAULT_CONVENTION,
) -> Predictions:
    """Project ``poses`` through ``rig`` and apply the detector-error model ``noise``.

    Args:
        poses: ground truth, ``joints3d (F, J, 3)`` mm, z-up (as ``import-mocap`` writes).
        rig: cameras in any units (converted to mm internally); the output keeps its units.
        noise: a :class:`NoiseModel`, a preset name or a JSON path.
        seed: seed of ``numpy.random.default_rng``.
        views: indices of the cameras to use (default all); at least 2.
        center: place each sequence under the look-at point of the whole rig (all cameras,
            whatever ``views``; module doc); False
            uses the poses' coordinates as given (they must be in the rig's world, mm).
        up: the rig's up (``'z'``, ``'-y'``, a vector) or None to estimate from cameras.
        convention: a :class:`~ppp_toolkit.conventions.Convention`, a built-in name
            (``mocap`` = identity, ``openpose``) or a JSON path; applied to the placed
            ground truth (body-frame up = the rig's up) before projection.  It must be
            for the poses' skeleton.

    Returns:
        :class:`Predictions` with ``keypoints2d (F, V, J, 2)`` px (NaN missing),
        ``confidence (F, V, J)``, ``rig`` (selected views, original units),
        ``joints3d_gt (F, J, 3)`` mm after placement and the convention,
        ``keypoints2d_gt (F, V, J, 2)`` clean distorted projections of it, labels copied,
        ``extra['sim_errors'] (F, V, J)`` uint8 bit flags (``ERR_*``) and ``meta`` =
        noise params, seed, views, placement, convention (its resolved definition).
    """
    noise = load_noise_model(noise)
    conv = load_convention(convention)
    sk = poses.skeleton
    check_seed(seed)
    check_skeleton(conv, sk)
    if views is None:
        views = list(range(len(rig)))
    views = [int(v) for v in views]
    bad = [v for v in views if not 0 <= v < len(rig)]
    if bad:
        raise InputError(f"rig has {len(rig)} cameras (views 0..{len(rig) - 1}); cannot select view {bad[0]}")
    if len(set(views)) != len(views):
        raise InputError(f"views: each camera at most once, got {views}")
    if len(views) < 2:
        raise InputError(f"views: need at least 2 cameras for a predictions file, got {views}")
    sel = rig.select(views)
    rig_mm = sel.in_units("mm")
    X = np.asarray(poses.joints3d, float)
    if X.ndim != 3 or X.shape[1:] != (sk.n_joints, 3):
        raise InputError(f"poses: expected joints3d (F, {sk.n_joints}, 3), got {X.shape}")
    if X.shape[0] == 0:
        raise InputError("poses: no frames to simulate")
    check_world_bound("poses", "joints3d", X, sk.joint_names)
    if not np.isfinite(X).any():
        raise InputError(f"poses: all {X.shape[0]} frames are NaN (no joint to project); nothing to simulate")
    if center:
        X, placement = place_poses(poses, rig.in_units("mm"), up)  # all cameras: --views does not move the person
    else:
        placement = {"center": False}
    conv_meta = {"name": conv.name, "up": None, "definition": conv.to_dict()}
    if not conv.is_identity:  # identity: X untouched, bit-identical to a run without conventions
        world_up = np.asarray(placement["up"]) if center else parse_up(up)
        if world_up is None:
            world_up = estimate_rig_up(rig.in_units("mm"))  # all cameras, as the placement
        X = conv.apply(X, up=world_up)
        conv_meta["up"] = [float(x) for x in world_up]
    sigmas = noise.sigmas(sk)  # (J,)
    F, J = X.shape[:2]
    V = len(sel)
    scale = _pixel_scale(rig_mm, noise)  # (V,)

    uv_gt = np.empty((F, V, J, 2))
    uv = np.empty((F, V, J, 2))
    conf = np.empty((F, V, J))
    flags = np.empty((F, V, J), np.uint8)
    limbs = limb_groups(sk)
    rng = np.random.default_rng(seed)
    for f0 in range(0, F, SIM_CHUNK):  # fixed chunk size: bounded memory, output independent of F
        sl = slice(f0, min(f0 + SIM_CHUNK, F))
        uv_gt[sl] = rig_mm.project(X[sl])  # distorted pixels; NaN behind the camera
        uv[sl], conf[sl], flags[sl] = _corrupt(uv_gt[sl], rig_mm, noise, sigmas, scale, limbs, rng)

    meta = {
        "simulated": True,
        "noise": noise.to_dict(),
        "seed": int(seed),
        "views": views,
        "camera_names": sel.names,
        "pixel_scale": scale.tolist(),
        "placement": placement,
        "convention": conv_meta,
    }
    return Predictions(
        keypoints2d=uv,
        confidence=conf,
        rig=sel,
        skeleton=sk,
        joints3d_gt=X,
        keypoints2d_gt=uv_gt,
        subject=poses.subject,
        action=poses.action,
        frame_index=poses.frame_index,
        fps=poses.fps,
        extra={"sim_errors": flags},
        meta=meta,
    )


def error_rates(pred: Predictions) -> dict:
    """Measured fractions of the injected errors (from ``extra['sim_errors']``), for summaries."""
    f = pred.extra.get("sim_errors")
    if f is None:
        return {}
    f = np.asarray(f)
    n = f.size
    view_swapped = lambda flag: float(((f & flag) != 0).any(-1).mean()) if f.size else 0.0
    return {
        "missing": float(np.isnan(pred.keypoints2d).any(-1).mean()),
        "outlier": float(((f & ERR_OUTLIER) != 0).sum() / n),
        "missed": float(((f & ERR_MISSED) != 0).sum() / n),
        "outside": float(((f & ERR_OUTSIDE) != 0).sum() / n),
        "swap_limb_views": view_swapped(ERR_SWAP_LIMB),
        "swap_body_views": view_swapped(ERR_SWAP_BODY),
    }


# ---------------------------------------------------------------------- synthetic poses
_H36M_TEMPLATE = {  # body frame, mm: x = left -> right, y = forward, z = up (bone vectors)
    "r_hip": (120, 0, 0),
    "r_knee": (0, 0, -430),
    "r_ankle": (0, 0, -430),
    "l_hip": (-120, 0, 0),
    "l_knee": (0, 0, -430),
    "l_ankle": (0, 0, -430),
    "spine": (0, 10, 230),
    "thorax": (0, 10, 250),
    "neck": (0, 0, 100),
    "head": (0, 20, 120),
    "l_shoulder": (-160, 0, -20),
    "l_elbow": (0, 0, -280),
    "l_wrist": (0, 0, -250),
    "r_shoulder": (160, 0, -20),
    "r_elbow": (0, 0, -280),
    "r_wrist": (0, 0, -250),
}


def synthetic_walk(
    n_frames: int = 600,
    seed: int = 0,
    fps: float = 30.0,
    skeleton: Skeleton | None = None,
    jitter_deg: float = 4.0,
    radius_mm: float = 1500.0,
    subject: str = "synthetic",
    action: str = "walk",
) -> Poses:
    """A seeded synthetic ``h36m17`` walk around a circle (z-up mm, feet near z = 0).

    Not real data: legs and arms swing sinusoidally, elbows and knees flex, every bone
    direction gets a small random jitter (``jitter_deg``), bone lengths are constant, and
    the walker follows a circle of ``radius_mm`` about the origin facing its direction of
    travel.  A library helper for tests and smoke runs without mocap files.
    """
    sk = skeleton or load_skeleton("h36m17")
    if sk.name != "h36m17":
        raise InputError(f"synthetic_walk: only the h36m17 skeleton is supported, got '{sk.name}'")
    rng = np.random.default_rng(seed)
    F = int(n_frames)
    t = np.arange(F) / fps
    ph = 2 * np.pi * 0.9 * t + rng.uniform(0, 2 * np.pi)
    swing = np.deg2rad(25) * np.sin(ph)
    knee = np.deg2rad(20) * (1 + np.sin(ph + 1.2))
    knee_l = np.deg2rad(20) * (1 + np.sin(ph + np.pi + 1.2))
    elbow = np.deg2rad(15) * (1 + 0.5 * np.sin(ph))

    def rot_x(a, v):  # rotate (F,) angles about the body x axis applied to vector v (3,)
        c, s = np.cos(a), np.sin(a)
        v = np.asarray(v, float)
        return np.stack([np.full_like(a, v[0]), c * v[1] - s * v[2], s * v[1] + c * v[2]], -1)

    bones = {}
    for name, vec in _H36M_TEMPLATE.items():
        bones[name] = np.broadcast_to(np.asarray(vec, float), (F, 3)).copy()
    # sagittal rotations (about x): positive angle swings a hanging segment forward
    bones["r_knee"] = rot_x(-swing, _H36M_TEMPLATE["r_knee"])
    bones["r_ankle"] = rot_x(-swing - knee, _H36M_TEMPLATE["r_ankle"])
    bones["l_knee"] = rot_x(swing, _H36M_TEMPLATE["l_knee"])
    bones["l_ankle"] = rot_x(swing - knee_l, _H36M_TEMPLATE["l_ankle"])
    bones["r_elbow"] = rot_x(0.8 * swing, _H36M_TEMPLATE["r_elbow"])
    bones["r_wrist"] = rot_x(0.8 * swing + elbow, _H36M_TEMPLATE["r_wrist"])
    bones["l_elbow"] = rot_x(-0.8 * swing, _H36M_TEMPLATE["l_elbow"])
    bones["l_wrist"] = rot_x(-0.8 * swing + elbow, _H36M_TEMPLATE["l_wrist"])
    # jitter every bone direction, keep its length
    X = np.zeros((F, sk.n_joints, 3))
    for j, name in enumerate(sk.joint_names):
        p = sk.parents[j]
        if p < 0:
            continue
        b = bones[name]
        L = np.linalg.norm(b, axis=-1, keepdims=True)
        d = b / L + rng.normal(0, np.deg2rad(jitter_deg), (F, 3))
        X[:, j] = X[:, p] + L * d / np.linalg.norm(d, axis=-1, keepdims=True)
    # walk on a circle, facing the direction of travel (tangent)
    speed = 1100.0  # mm/s
    ang = speed * t / radius_mm + rng.uniform(0, 2 * np.pi)
    pos = np.stack([radius_mm * np.cos(ang), radius_mm * np.sin(ang)], -1)
    fwd = np.stack([-np.sin(ang), np.cos(ang)], -1)  # ground direction the body's +y maps to
    # body x (right) = fwd rotated by -90 deg about z
    right = np.stack([fwd[:, 1], -fwd[:, 0]], -1)
    R = np.zeros((F, 3, 3))  # body -> world columns: right, forward, up
    R[:, :2, 0], R[:, :2, 1], R[:, 2, 2] = right, fwd, 1.0
    W = np.einsum("fij,fkj->fki", R, X)
    W[..., :2] += pos[:, None, :]
    ankles = [sk.index("l_ankle"), sk.index("r_ankle")]
    W[..., 2] -= W[:, ankles, 2].min(axis=1, keepdims=True) - 80.0  # ankle ~80 mm above the floor
    return Poses(
        W,
        sk,
        fps,
        np.full(F, subject),
        np.full(F, action),
        np.arange(F),
        meta={"synthetic": True, "seed": seed, "generator": "ppp_toolkit.simulate.synthetic_walk"},
    )


# ---------------------------------------------------------------------- streamed
class StreamedSimulation:
    """:func:`simulate_predictions` a frame range at a time, bit for bit (``ppp simulate`` on an
    ``.h5`` poses file; :func:`ppp_toolkit.workflows.simulate_file`).

    Two passes: :meth:`add_placement` gets every range of raw poses in frame order (the
    per-sequence pelvis sums of the placement, added in the same order as the in-memory mean),
    then :meth:`frames` simulates each range in frame order.  The random stream is the one
    ``numpy.random.default_rng(seed)`` of the in-memory path, drawn in the same
    :data:`SIM_CHUNK` blocks and carried from range to range (ranges are multiples of
    ``SIM_CHUNK``): the output is identical to the in-memory one whatever the range size.

    As tasks (``ppp simulate --engine dask``, :mod:`ppp_toolkit.simulate_files`): pass 1 splits
    into :meth:`placement_part` (pure, per range, on a worker) and :meth:`add_placement_part`
    (in frame order, here).  Pass 2 needs each range's generator state: which uint64 words a
    block consumes depends only on the seed and the block's shape ``(SIM_CHUNK, V, J)``, never
    on the poses, so :meth:`skip` replays a range's draws (:func:`_skip_draws`: the draws of
    :func:`_draws`, the uniform ones skipped by ``advance``, the rest made and discarded) to find the next range's state
    (:meth:`rng_state`), and ``frames(..., rng_state=state)`` simulates a range on its own,
    anywhere.  The replay costs ~7 % of a range's work and is serial: the floor of a distributed run.
    """

    def __init__(self, skeleton, rig: Rig, noise="typical", seed: int = 0, views=None, center: bool = True,
                 up=None, convention=DEFAULT_CONVENTION):  # fmt: skip
        self.noise = load_noise_model(noise)
        self.conv = load_convention(convention)
        self.sk = skeleton
        check_seed(seed)
        check_skeleton(self.conv, skeleton)
        views = list(range(len(rig))) if views is None else [int(v) for v in views]
        bad = [v for v in views if not 0 <= v < len(rig)]
        if bad:
            raise InputError(f"rig has {len(rig)} cameras (views 0..{len(rig) - 1}); cannot select view {bad[0]}")
        if len(set(views)) != len(views):
            raise InputError(f"views: each camera at most once, got {views}")
        if len(views) < 2:
            raise InputError(f"views: need at least 2 cameras for a predictions file, got {views}")
        self.seed = int(seed)
        self.views = views
        self.rig = rig
        self.sel = rig.select(views)
        self.rig_mm = self.sel.in_units("mm")
        self.center = bool(center)
        self.up = up
        self.sigmas = self.noise.sigmas(skeleton)
        self.scale = _pixel_scale(self.rig_mm, self.noise)
        self.limbs = limb_groups(skeleton)
        self.rng = np.random.default_rng(seed)
        self.any_finite = False
        self.frames_seen = 0
        if self.center:
            rig_all = rig.in_units("mm")
            rig_up = parse_up(up)
            self.up_source = "given"
            if rig_up is None:
                rig_up, self.up_source = estimate_rig_up(rig_all), "estimated from the cameras"
            self.rig_up = rig_up
            self.Rw = rotation_between((0.0, 0.0, 1.0), rig_up)
            self.target = look_at_point(rig_all, rig_up)
        self._sums: dict = {}  # sequence key -> [sum of finite pelvis (3,) or None, count, frames]
        self.offsets: Any = None
        self._keys: Any = None

    @staticmethod
    def _keys_of(n, subject, action) -> np.ndarray:
        subj = np.full(n, "all") if subject is None else np.asarray(subject)
        act = np.full(n, "all") if action is None else np.asarray(action)
        return np.char.add(np.char.add(subj.astype(str), "\x1f"), act.astype(str))

    def add_placement(self, joints3d, subject=None, action=None) -> None:
        """Pass 1 over a range of raw poses ``(n, J, 3)`` mm (in frame order)."""
        self.add_placement_part(self.placement_part(joints3d, subject, action))

    def placement_part(self, joints3d, subject=None, action=None) -> dict:
        """Pass 1's work on one range of raw poses ``(n, J, 3)`` mm, in any order (a task): the
        checks, and per sequence its rotated finite pelvis rows ``(m, 3)`` (what
        :meth:`add_placement_part` sums, in frame order, as the in-memory mean does).
        ``{"n", "any_finite", "groups": [(sequence key, pelvis rows, frames)]}``."""
        X = np.asarray(joints3d, float)
        J = self.sk.n_joints
        if X.ndim != 3 or X.shape[1:] != (J, 3):
            raise InputError(f"poses: expected joints3d (F, {J}, 3), got {X.shape}")
        check_world_bound("poses", "joints3d", X, self.sk.joint_names)
        part: dict = {"n": len(X), "any_finite": bool(np.isfinite(X).any()), "groups": []}
        if not self.center or not len(X):
            return part
        root = self.sk.root
        X = X @ self.Rw.T  # the whole array, as the in-memory placement rotates it (the same rounding)
        keys = self._keys_of(len(X), subject, action)
        uniq, inv = np.unique(keys, return_inverse=True)
        for g, k in enumerate(uniq.tolist()):
            pel = X[inv == g, root]
            part["groups"].append((k, pel[np.isfinite(pel).all(-1)], int((inv == g).sum())))
        return part

    def add_placement_part(self, part: dict) -> None:
        """Add one :meth:`placement_part` (call in frame order: the sums are those of the in-memory mean)."""
        self.any_finite = self.any_finite or part["any_finite"]
        self.frames_seen += part["n"]
        for k, pel, nf in part["groups"]:
            acc = self._sums.setdefault(k, [None, 0, 0])
            acc[2] += nf
            if len(pel):
                acc[0] = pel.sum(0) if acc[0] is None else np.concatenate([acc[0][None], pel]).sum(0)
                acc[1] += len(pel)

    def rng_state(self) -> dict:
        """The generator's state now (the start of the next range of pass 2): a small dict."""
        return self.rng.bit_generator.state

    def skip(self, n_frames: int) -> None:
        """Move the generator past ``n_frames`` frames of pass 2 without simulating them, exactly as
        :meth:`frames` would: the draws of their :data:`SIM_CHUNK` blocks (:func:`_skip_draws`:
        the uniform ones skipped by ``advance``, the rest drawn and discarded)."""
        V, J = len(self.sel), self.sk.n_joints
        fast = type(self.rng.bit_generator).__name__ == "PCG64"
        bufs: dict = {}
        for f0 in range(0, int(n_frames), SIM_CHUNK):
            n = min(SIM_CHUNK, int(n_frames) - f0)
            if fast:
                _skip_draws(self.rng, n, V, J, len(self.limbs), bufs)
            else:  # pragma: no cover (default_rng is PCG64)
                _draws(self.rng, n, V, J, len(self.limbs))

    def placement(self) -> dict:
        """The placement record (after pass 1), as :func:`place_poses` gives it."""
        if self.frames_seen == 0:
            raise InputError("poses: no frames to simulate")
        if not self.any_finite:
            raise InputError(f"poses: all {self.frames_seen} frames are NaN (no joint to project); nothing to simulate")
        if not self.center:
            return {"center": False}
        keys = sorted(self._sums)
        self._keys = np.asarray(keys)
        self.offsets = np.zeros((len(keys), 3))
        groups = []
        for g, k in enumerate(keys):
            s, n, nf = self._sums[k]
            m = s / n if n else np.zeros(3)
            d = self.target - m
            d = d - (d @ self.rig_up) * self.rig_up
            self.offsets[g] = d
            su, ac = k.split("\x1f")
            groups.append({"subject": su, "action": ac, "offset_mm": d.tolist(), "n_frames": nf})
        return {
            "center": True,
            "up": self.rig_up.tolist(),
            "up_source": self.up_source,
            "poses_up": [0.0, 0.0, 1.0],
            "rotation": self.Rw.tolist(),
            "look_at_mm": self.target.tolist(),
            "sequences": groups,
        }

    def meta(self, placement: dict) -> dict:
        conv = self.conv
        conv_meta: dict[str, Any] = {"name": conv.name, "up": None, "definition": conv.to_dict()}
        if not conv.is_identity:
            conv_meta["up"] = [float(x) for x in self._world_up(placement)]
        return {
            "simulated": True,
            "noise": self.noise.to_dict(),
            "seed": self.seed,
            "views": self.views,
            "camera_names": self.sel.names,
            "pixel_scale": self.scale.tolist(),
            "placement": placement,
            "convention": conv_meta,
        }

    def _world_up(self, placement):
        world_up = np.asarray(placement["up"]) if self.center else parse_up(self.up)
        if world_up is None:
            world_up = estimate_rig_up(self.rig.in_units("mm"))
        return world_up

    def frames(self, joints3d, placement: dict, subject=None, action=None, rng_state: dict | None = None):
        """Pass 2: simulate a range of raw poses ``(n, J, 3)`` mm (in frame order; ``n`` a multiple
        of :data:`SIM_CHUNK` but for the last range).  Returns ``(joints3d_gt (n, J, 3) mm,
        keypoints2d_gt, keypoints2d (n, V, J, 2) px, confidence (n, V, J), sim_errors (n, V, J))``.
        ``rng_state``: the range's generator state (:meth:`rng_state` after :meth:`skip` of the
        frames before it): the range is then simulated alone (the run's generator untouched);
        None: the run's generator carries on (ranges in frame order)."""
        rng = self.rng
        if rng_state is not None:
            rng = np.random.default_rng()
            rng.bit_generator.state = rng_state
        X = np.asarray(joints3d, float)
        if self.center:
            X = X @ self.Rw.T
            keys = self._keys_of(len(X), subject, action)
            inv = np.searchsorted(self._keys, keys)
            X = X + self.offsets[inv][:, None, :]
        if not self.conv.is_identity:
            X = self.conv.apply(X, up=self._world_up(placement))
        F, J = X.shape[:2]
        V = len(self.sel)
        uv_gt = np.empty((F, V, J, 2))
        uv = np.empty((F, V, J, 2))
        conf = np.empty((F, V, J))
        flags = np.empty((F, V, J), np.uint8)
        for f0 in range(0, F, SIM_CHUNK):
            sl = slice(f0, min(f0 + SIM_CHUNK, F))
            uv_gt[sl] = self.rig_mm.project(X[sl])
            uv[sl], conf[sl], flags[sl] = _corrupt(
                uv_gt[sl], self.rig_mm, self.noise, self.sigmas, self.scale, self.limbs, rng
            )
        return X, uv_gt, uv, conf, flags
