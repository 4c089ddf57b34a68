"""Multi-person scenes: several ground-truth pose sequences -> per-view detection lists.

``simulate_people(poses_list, rig, noise, seed, params)`` puts every :class:`Poses` of
``poses_list`` (one person each) into one scene seen by ``rig`` and returns
:class:`~ppp_toolkit.people.PeoplePredictions`: in every (frame, view) an unordered list of
2D detections without identity.  Every number below is a field of :class:`SceneParams`
(defaults in brackets), recorded in ``meta["scene"]``; ``data_specs/people.md`` has the table.

1. **Placement.**  The poses (z-up, mm) are rotated so their z goes to the rig's up (as
   :func:`ppp_toolkit.simulate.place_poses`); the scene centre is the point of the ground
   plane nearest to every optical axis (:func:`ppp_toolkit.simulate.look_at_point`: where the
   axes meet).  People (or close pairs) get *slots*: on a circle of ``radius_mm`` about the
   centre (``layout="circle"``, evenly spaced, starting at angle ``phase_deg``) or on a square
   grid of spacing ``radius_mm`` centred on it (``"grid"``).  ``radius_mm=None`` [default]
   takes the largest of 1500, 1500*0.85, ... mm at which every slot's standing body (feet,
   head at 1.8 m, +-500 mm sideways at 0.9 m) projects inside every image (10 px margin).
   Each person's mean pelvis is moved along the ground onto its slot; its own motion is
   kept (``paths="own"`` [default]).
2. **Crossing paths** (``paths="cross"``): each person's own ground motion is removed (the
   pelvis stays at its mean ground point: motion in place) and replaced by a straight walk
   from its slot through the centre to the opposite point of the circle, shifted sideways by
   ``cross_offset_mm`` [400] to its right, so that everybody passes everybody near the middle
   frame.
3. **Close interaction** (``close_pairs`` [0]): the first ``2 * close_pairs`` people form pairs
   sharing one slot, in place (own ground motion removed), their pelvises
   ``close_distance_mm`` [700] apart along the circle's tangent.
4. **Detections.**  Every person is projected and corrupted by the single-person
   detector-error model (:mod:`ppp_toolkit.simulate`, ``noise``), each person with its own
   random stream.
5. **Occlusion** (``occlusion`` [True]).  Per (frame, view) people are ordered by the camera
   depth of their pelvis; a joint of a farther person whose clean projection lies within
   ``occlusion_radius_px`` [12 px at 1150 px focal length, scaled per camera as the noise
   model's pixels] of a bone segment of a nearer person's clean projected skeleton is lost
   (NaN, confidence 0).
6. **Missed people**: a person's whole detection in a view is dropped with probability
   ``miss_person_rate`` [0.02] per (frame, view, person); a detection with fewer than
   ``min_joints`` [3] joints left is not reported either.
7. **False positives** per (frame, view): with probability ``ghost_rate`` [0.02] a *ghost*
   (a random pose of a random person at a random frame, turned by a random yaw and stood at
   a uniform random ground point within ``ghost_radius_mm`` [2500] of the centre, projected
   into that view only and corrupted by the noise model); with probability ``partial_rate``
   [0.02] a *partial person* (the same, keeping a uniform random subset of
   ``partial_min_joints`` [3] .. ``J // 2`` joints).  Their confidences are multiplied by
   ``fp_confidence_scale`` [0.7].
8. **Lists.**  The detections of a (frame, view) are shuffled (``shuffle`` [True]) into
   slots ``0 .. P-1`` (``P`` = the most detections of any (frame, view); NaN padding);
   ``gt_person (F, V, P)`` records the true person (-1: a false positive or an empty slot).

Ground truth: ``joints3d_gt (F, G, J, 3)`` mm after placement (and the joint convention), NaN
where a person is absent (a person's sequence shorter than the scene's ``F`` = the longest
one); ``gt_ids (G,)`` = ``gt_0 .. gt_{G-1}``.  ``meta["sim_counts"]`` counts what was
injected.

Randomness: ``numpy.random.SeedSequence(seed)`` spawns independent streams for the
detector noise of each person, the missed people, the ghosts, the partial people and the
shuffle; each stream draws fixed-shape arrays whatever the rates, so the same seed gives the
same scene bit for bit, ``rate = 0`` means never, and changing the false-positive rates does
not change the true detections.  A single person goes through
:func:`ppp_toolkit.simulate.simulate_predictions`; this module never changes that path.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from .cameras import Rig
from .conventions import DEFAULT_CONVENTION, Convention, check_skeleton, load_convention
from .errors import InputError
from .people import PeoplePredictions
from .simulate import (
    SIM_CHUNK,
    NoiseModel,
    _corrupt,
    _pixel_scale,
    check_seed,
    limb_groups,
    load_noise_model,
    look_at_point,
    rotation_between,
)
from .types import Poses, check_world_bound
from .up import estimate_rig_up, parse_up

LAYOUTS = ("circle", "grid")
PATHS = ("own", "cross")


@dataclass(frozen=True)
class SceneParams:
    """Every parameter of a multi-person scene (module doc; lengths mm, pixels at 1150 px focal)."""

    layout: str = "circle"
    radius_mm: float | None = None  # None: the largest of 1500 * 0.85^k that keeps slots in view
    phase_deg: float = 90.0
    paths: str = "own"
    cross_offset_mm: float = 400.0
    close_pairs: int = 0
    close_distance_mm: float = 700.0
    occlusion: bool = True
    occlusion_radius_px: float = 12.0
    miss_person_rate: float = 0.02
    min_joints: int = 3
    ghost_rate: float = 0.02
    partial_rate: float = 0.02
    partial_min_joints: int = 3
    ghost_radius_mm: float = 2500.0
    fp_confidence_scale: float = 0.7
    shuffle: bool = True

    def to_dict(self) -> dict:
        return asdict(self)

    def validate(self, n_people: int, n_joints: int) -> "SceneParams":
        bad = lambda k, why: InputError(f"{k}: {why}, got {getattr(self, k)!r}")
        if self.layout not in LAYOUTS:
            raise bad("layout", f"expected one of {', '.join(LAYOUTS)}")
        if self.paths not in PATHS:
            raise bad("paths", f"expected one of {', '.join(PATHS)}")
        for k in ("miss_person_rate", "ghost_rate", "partial_rate", "fp_confidence_scale"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise bad(k, "expected a probability in [0, 1]")
        for k in ("cross_offset_mm", "occlusion_radius_px", "phase_deg"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise bad(k, "expected a finite value >= 0")
        for k in ("close_distance_mm", "ghost_radius_mm"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise bad(k, "expected a finite value > 0")
        if self.radius_mm is not None and not (math.isfinite(self.radius_mm) and self.radius_mm > 0):
            raise bad("radius_mm", "expected a finite value > 0 (or None: automatic)")
        if not isinstance(self.close_pairs, int) or not 0 <= 2 * self.close_pairs <= n_people:
            raise bad("close_pairs", f"expected an integer in [0, {n_people // 2}] for {n_people} people")
        if not isinstance(self.min_joints, int) or not 1 <= self.min_joints <= n_joints:
            raise bad("min_joints", f"expected an integer in [1, {n_joints}]")
        if not isinstance(self.partial_min_joints, int) or not 1 <= self.partial_min_joints <= max(n_joints // 2, 1):
            raise bad("partial_min_joints", f"expected an integer in [1, {max(n_joints // 2, 1)}]")
        return self


def scene_params_from_dict(d: dict, source: str = "<dict>") -> SceneParams:
    """:class:`SceneParams` from a dict (e.g. JSON); unknown keys -> :class:`InputError`."""
    if not isinstance(d, dict):
        raise InputError(f"{source}: expected an object of scene parameters, got {type(d).__name__}")
    known = {f.name for f in fields(SceneParams)}
    extra = set(d) - known
    if extra:
        raise InputError(f"{source}: unknown key '{sorted(extra)[0]}'; valid keys: {', '.join(sorted(known))}")
    return SceneParams(**d)


# ---------------------------------------------------------------------- people from one file
def split_people(poses: Poses, n: int) -> list[Poses]:
    """``n`` people from one poses file: its first ``n`` sequences (distinct subject/action, in
    order of appearance) when it has at least ``n``, else ``n`` equal consecutive segments
    (``F // n`` frames each, the remainder dropped)."""
    n = int(n)
    if n < 2:
        raise InputError(f"people: expected at least 2 people, got {n}")
    keys = np.char.add(np.char.add(poses.labels("subject").astype(str), "\x1f"), poses.labels("action").astype(str))
    _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    if len(first) >= n:
        order = np.argsort(first)[:n]
        return [poses.select(inv == k) for k in order]
    m = poses.n_frames // n
    if m < 2:
        raise InputError(
            f"people: {n} people from {poses.n_frames} frames of {len(first)} sequence(s) leave fewer than 2 frames each"
        )
    return [poses.select(slice(k * m, (k + 1) * m)) for k in range(n)]


# ---------------------------------------------------------------------- placement
def _ground_basis(up):
    """``(up, b1, b2)``: ground axes ``b1`` = world x projected on the ground (y if x is up),
    ``b2 = up x b1`` (for a z-up world: x, y)."""
    u = np.asarray(up, float) / np.linalg.norm(up)
    a = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
    b1 = a - (a @ u) * u
    b1 /= np.linalg.norm(b1)
    return u, b1, np.cross(u, b1)


def slot_offsets(n: int, layout: str, radius: float, phase_deg: float = 90.0) -> np.ndarray:
    """``(n, 2)`` ground offsets (mm) of ``n`` slots about the centre: a circle or a square grid."""
    if n == 1:
        return np.zeros((1, 2))
    if layout == "circle":
        a = np.deg2rad(phase_deg) + 2 * np.pi * np.arange(n) / n
        return radius * np.stack([np.cos(a), np.sin(a)], -1)
    k = int(math.ceil(math.sqrt(n)))
    ij = np.array([(i, j) for i in range(k) for j in range(k)][:n], float)
    ij -= ij.mean(0)
    return radius * ij


def _slots_in_view(rig_mm: Rig, centre, up, b1, b2, offsets, margin=-10.0) -> bool:
    """Every slot's standing body (feet, head at 1.8 m, +-500 mm sideways at 0.9 m) inside every
    image, ``-margin`` px from its border."""
    pts = []
    for o in offsets:
        g = centre + o[0] * b1 + o[1] * b2
        pts += [g, g + 1800 * up]
        pts += [g + s * 500 * b + 900 * up for b in (b1, b2) for s in (-1, 1)]
    P = np.array(pts)
    for c in rig_mm.cameras:
        uv = c.project(P)
        if not (np.isfinite(uv).all() and c.in_image(uv, margin).all()):
            return False
    return True


def _place(poses_list, rig_mm, up, sp: SceneParams, F: int):
    """Every person in the rig's world: ``(G, F, J, 3)`` mm (NaN where absent) and a record."""
    rig_up = parse_up(up)
    up_source = "given"
    if rig_up is None:
        rig_up, up_source = estimate_rig_up(rig_mm), "estimated from the cameras"
    u, b1, b2 = _ground_basis(rig_up)
    Rw = rotation_between((0.0, 0.0, 1.0), u)
    centre = look_at_point(rig_mm, u)
    G = len(poses_list)
    n_units = G - sp.close_pairs
    unit_of = [i // 2 if i < 2 * sp.close_pairs else i - sp.close_pairs for i in range(G)]
    auto = sp.radius_mm is None
    radius = 1500.0 if sp.radius_mm is None else float(sp.radius_mm)
    if auto:
        for _ in range(12):
            if _slots_in_view(rig_mm, centre, u, b1, b2, slot_offsets(n_units, sp.layout, radius, sp.phase_deg)):
                break
            radius *= 0.85
    offs = slot_offsets(n_units, sp.layout, float(radius), sp.phase_deg)
    in_view = _slots_in_view(rig_mm, centre, u, b1, b2, offs)
    out = np.full((G, F, poses_list[0].skeleton.n_joints, 3), np.nan)
    root = poses_list[0].skeleton.root
    t = np.linspace(0.0, 1.0, F)[:, None]
    people = []
    for g, p in enumerate(poses_list):
        X = np.asarray(p.joints3d, float) @ Rw.T
        pel = X[:, root]
        ok = np.isfinite(pel).all(-1)
        m = pel[ok].mean(0) if ok.any() else np.zeros(3)
        slot = offs[unit_of[g]]
        in_place = sp.paths == "cross" or g < 2 * sp.close_pairs
        if in_place:  # own ground motion removed: the pelvis stays over its mean ground point
            d = np.where(ok[:, None], pel - m, 0.0)
            d = d - (d @ u)[:, None] * u
            d = _fill_gaps(d, ok)
            X = X - d[:, None, :]
        target = slot.copy()
        if g < 2 * sp.close_pairs:
            a = np.arctan2(slot[1], slot[0]) if np.linalg.norm(slot) > 0 else 0.0
            tang = np.array([-np.sin(a), np.cos(a)])
            target = slot + (0.5 if g % 2 == 0 else -0.5) * sp.close_distance_mm * tang
        shift = centre + target[0] * b1 + target[1] * b2 - m
        shift = shift - (shift @ u) * u  # along the ground only: keep the height
        n = min(len(X), F)
        Xg = X[:n] + shift
        if sp.paths == "cross" and g >= 2 * sp.close_pairs:
            rad = np.linalg.norm(target)
            dirn = -target / rad if rad > 0 else np.array([1.0, 0.0])
            side = np.array([dirn[1], -dirn[0]]) * sp.cross_offset_mm  # to the walker's right
            path = (side - 2 * target)[None, :] * t[:n] + side[None, :] * (1 - t[:n])  # slot+side -> -slot+side
            path3 = path[:, :1] * b1 + path[:, 1:] * b2
            Xg = Xg + path3[:, None, :]
        out[g, :n] = Xg
        people.append(
            {
                "slot_mm": [float(x) for x in target],
                "in_place": bool(in_place),
                "n_frames": int(len(X)),
                "subject": str(p.labels("subject")[0]) if p.n_frames else "",
                "action": str(p.labels("action")[0]) if p.n_frames else "",
            }
        )
    info = {
        "centre_mm": centre.tolist(),
        "up": u.tolist(),
        "up_source": up_source,
        "rotation": Rw.tolist(),
        "layout": sp.layout,
        "radius_mm": float(radius),
        "radius_auto": bool(auto),
        "slots_in_view": bool(in_view),
        "people": people,
    }
    return out, info


def _fill_gaps(d, ok):
    """Linear interpolation of rows ``d (F, 3)`` where ``ok`` is False (ends held)."""
    if ok.all() or not ok.any():
        return d
    i = np.arange(len(d))
    return np.stack([np.interp(i, i[ok], d[ok, k]) for k in range(d.shape[1])], -1)


# ---------------------------------------------------------------------- occlusion
def _segment_distance(p, a, b):
    """Distance of points ``p (..., 2)`` to segments ``a, b (..., 2)`` (broadcast), NaN-safe."""
    ab = b - a
    den = (ab * ab).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.clip(((p - a) * ab).sum(-1) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    q = a + s[..., None] * ab
    return np.sqrt(((p - q) ** 2).sum(-1))


def occlusion_mask(uv_gt, depth, bones, radius_px) -> np.ndarray:
    """``(G, F, V, J)`` bool: the joint's clean projection lies within ``radius_px (V,)`` of a bone
    segment of a nearer person's clean projected skeleton.

    ``uv_gt (G, F, V, J, 2)`` clean pixels (NaN where not visible), ``depth (G, F, V)`` camera
    depth of each person's pelvis (NaN: absent), ``bones (B, 2)`` joint pairs.  Only the
    (frame, view) pairs where a joint falls in the occluder's bounding box (grown by the radius)
    are measured, in blocks of :data:`OCCLUSION_BLOCK`.
    """
    G, F, V, J, _ = uv_gt.shape
    occ = np.zeros((G, F, V, J), bool)
    a, b = bones[:, 0], bones[:, 1]
    r_fv = np.broadcast_to(np.asarray(radius_px, float)[None, :], (F, V))
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduce(uv_gt, axis=3) - r_fv[None, ..., None]  # (G, F, V, 2) NaN when nothing visible
        hi = np.fmax.reduce(uv_gt, axis=3) + r_fv[None, ..., None]
    for h in range(G):  # the occluder
        for g in range(G):
            if g == h:
                continue
            with np.errstate(invalid="ignore"):
                nearer = depth[h] < depth[g]  # (F, V); False where either is NaN
                inbox = ((uv_gt[g] >= lo[h][:, :, None]) & (uv_gt[g] <= hi[h][:, :, None])).all(-1)  # (F, V, J)
            cand = np.flatnonzero((nearer[..., None] & inbox).any(-1))
            for k0 in range(0, len(cand), OCCLUSION_BLOCK):
                idx = np.unravel_index(cand[k0 : k0 + OCCLUSION_BLOCK], (F, V))
                p = uv_gt[g][idx]  # (n, J, 2)
                q = uv_gt[h][idx]  # (n, J, 2)
                d = _segment_distance(p[:, :, None, :], q[:, None, a, :], q[:, None, b, :])  # (n, J, B)
                d = np.where(np.isfinite(d), d, np.inf).min(-1)
                occ[g][idx] |= (d <= r_fv[idx][:, None]) & inbox[idx]
    return occ


#: (frame, view) pairs per block of :func:`occlusion_mask` (bounded memory)
OCCLUSION_BLOCK = 8192


# ---------------------------------------------------------------------- the scene
def simulate_people(
    poses_list: list[Poses],
    rig: Rig,
    noise: NoiseModel | str = "typical",
    seed: int = 0,
    params: SceneParams | None = None,
    views: list[int] | None = None,
    up=None,
    convention: Convention | str = DEFAULT_CONVENTION,
) -> PeoplePredictions:
    """Several people in one scene -> multi-person 2D detections with ground truth (module doc).

    Args:
        poses_list: one :class:`Poses` per person (``joints3d (F_g, J, 3)`` mm, z-up, one
            skeleton and one fps for all); at least 2.
        rig: cameras in any units; the output keeps them (``joints3d_gt`` is in mm).
        noise: the detector-error model of every detection (a :class:`NoiseModel`, a preset
            name or a JSON path).
        seed: seed of the scene's random streams.
        params: :class:`SceneParams` (None: defaults).
        views: indices of the cameras to use (default all; at least 2); placement uses all.
        up: the rig's up (None: estimated from the cameras).
        convention: joint convention applied to the placed ground truth before projection.

    Returns:
        :class:`~ppp_toolkit.people.PeoplePredictions` ``keypoints2d (F, V, P, J, 2)``,
        ``confidence (F, V, P, J)``, ``joints3d_gt (F, G, J, 3)``, ``gt_ids (G,)``,
        ``gt_person (F, V, P)``, ``frame_index = 0 .. F-1``; ``meta`` = noise, seed, views,
        scene params, placement, convention, counts.
    """
    noise = load_noise_model(noise)
    conv = load_convention(convention)
    seed = check_seed(seed)
    poses_list = list(poses_list)
    if len(poses_list) < 2:
        raise InputError(f"poses_list: a multi-person scene needs at least 2 people, got {len(poses_list)}")
    sk = poses_list[0].skeleton
    for i, p in enumerate(poses_list):
        if not p.skeleton.same_as(sk):
            raise InputError(f"poses_list[{i}]: skeleton '{p.skeleton.name}' differs from person 0's '{sk.name}'")
        if not math.isclose(p.fps, poses_list[0].fps, rel_tol=1e-6):
            raise InputError(f"poses_list[{i}]: fps {p.fps:g} differs from person 0's {poses_list[0].fps:g}")
        X = np.asarray(p.joints3d, float)
        if X.ndim != 3 or X.shape[1:] != (sk.n_joints, 3) or X.shape[0] == 0:
            raise InputError(f"poses_list[{i}]: expected joints3d (F > 0, {sk.n_joints}, 3), got {X.shape}")
        check_world_bound(f"poses_list[{i}]", "joints3d", X, sk.joint_names)
        if not np.isfinite(X).any():
            raise InputError(f"poses_list[{i}]: every joint is NaN; nothing to simulate")
    check_skeleton(conv, sk)
    sp = (params or SceneParams()).validate(len(poses_list), sk.n_joints)
    if views is None:
        views = list(range(len(rig)))
    views = [int(v) for v in views]
    bad = [v for v in views if not 0 <= v < len(rig)]
    if bad:
        raise InputError(f"rig has {len(rig)} cameras (views 0..{len(rig) - 1}); cannot select view {bad[0]}")
    if len(set(views)) != len(views) or len(views) < 2:
        raise InputError(f"views: need at least 2 distinct cameras, got {views}")
    rig_all = rig.in_units("mm")
    sel = rig.select(views)
    rig_mm = sel.in_units("mm")
    G, J = len(poses_list), sk.n_joints
    F = max(p.n_frames for p in poses_list)
    V = len(sel)

    X, placement = _place(poses_list, rig_all, up, sp, F)  # (G, F, J, 3)
    world_up = np.asarray(placement["up"])
    conv_meta: dict = {"name": conv.name, "up": None, "definition": conv.to_dict()}
    if not conv.is_identity:
        X = conv.apply(X.reshape(G * F, J, 3), up=world_up).reshape(G, F, J, 3)
        conv_meta["up"] = [float(x) for x in world_up]

    ss = np.random.SeedSequence(seed)
    s_noise, s_miss, s_ghost, s_part, s_shuf = ss.spawn(5)
    noise_rngs = [np.random.default_rng(s) for s in s_noise.spawn(G)]
    sigmas = noise.sigmas(sk)
    scale = _pixel_scale(rig_mm, noise)  # (V,)
    limbs = limb_groups(sk)

    # --- the true people
    uv_gt = np.stack([rig_mm.project(X[g]) for g in range(G)])  # (G, F, V, J, 2)
    uv = np.empty_like(uv_gt)
    conf = np.empty(uv_gt.shape[:-1])
    flags = np.empty(uv_gt.shape[:-1], np.uint8)
    for g in range(G):
        for f0 in range(0, F, SIM_CHUNK):  # the single-person model's fixed chunks (bounded memory)
            sl = slice(f0, min(f0 + SIM_CHUNK, F))
            uv[g, sl], conf[g, sl], flags[g, sl] = _corrupt(
                uv_gt[g, sl], rig_mm, noise, sigmas, scale, limbs, noise_rngs[g]
            )
    clean_vis = np.isfinite(uv_gt).all(-1)
    for v, c in enumerate(rig_mm.cameras):
        clean_vis[:, :, v] &= c.in_image(uv_gt[:, :, v])
    uv_vis = np.where(clean_vis[..., None], uv_gt, np.nan)
    occluded = np.zeros(conf.shape, bool)
    if sp.occlusion and sp.occlusion_radius_px > 0:
        root = sk.root
        depth = np.stack([(X[:, :, root] @ c.R.T + c.t)[..., 2] for c in rig_mm.cameras], axis=-1)  # (G, F, V)
        occluded = occlusion_mask(uv_vis, depth, np.asarray(sk.bones).reshape(-1, 2), sp.occlusion_radius_px * scale)
        occluded &= np.isfinite(uv).all(-1)
        uv = np.where(occluded[..., None], np.nan, uv)
        conf = np.where(occluded, 0.0, conf)
    u_miss = np.random.default_rng(s_miss).random((G, F, V))
    dropped = u_miss < sp.miss_person_rate
    n_vis = np.isfinite(uv).all(-1).sum(-1)  # (G, F, V)
    present = n_vis >= 1
    reported = (n_vis >= sp.min_joints) & ~dropped

    # --- false positives: ghosts and partial people (one candidate of each per (frame, view))
    centre = np.asarray(placement["centre_mm"])
    fps_out = []
    for kind, s, rate in (("ghost", s_ghost, sp.ghost_rate), ("partial", s_part, sp.partial_rate)):
        kp_fp, cf_fp, ok_fp = _false_positives(
            kind, s, rate, X, rig_mm, noise, sigmas, scale, limbs, sp, centre, world_up
        )
        fps_out.append((kp_fp, cf_fp, ok_fp))

    # --- the lists: candidates (F, V, C) = G people + 1 ghost + 1 partial, shuffled
    cand_kp = np.concatenate([np.moveaxis(uv, 0, 2)] + [k[:, :, None] for k, _, _ in fps_out], axis=2)
    cand_cf = np.concatenate([np.moveaxis(conf, 0, 2)] + [c[:, :, None] for _, c, _ in fps_out], axis=2)
    cand_ok = np.concatenate([np.moveaxis(reported, 0, 2)] + [o[:, :, None] for _, _, o in fps_out], axis=2)
    label = np.concatenate([np.arange(G), [-1, -1]])
    keys = np.random.default_rng(s_shuf).random(cand_ok.shape)
    if not sp.shuffle:
        keys = np.broadcast_to(np.arange(cand_ok.shape[2], dtype=float), cand_ok.shape).copy()
    keys = np.where(cand_ok, keys, np.inf)
    order = np.argsort(keys, axis=2, kind="stable")
    P = max(int(cand_ok.sum(2).max(initial=0)), 1)
    order = order[:, :, :P]
    ok = np.take_along_axis(cand_ok, order, 2)
    kp = np.take_along_axis(cand_kp, order[..., None, None], 2)
    cf = np.take_along_axis(cand_cf, order[..., None], 2)
    kp = np.where(ok[..., None, None], kp, np.nan)
    cf = np.where(ok[..., None], cf, 0.0)
    gt_person = np.where(ok, label[order], -1).astype(np.int64)

    counts = {
        "detections": int(ok.sum()),
        "true_detections": int((gt_person >= 0).sum()),
        "visible_person_views": int(present.sum()),
        "missed_people": int((dropped & present).sum()),
        "too_few_joints": int((present & ~dropped & (n_vis < sp.min_joints)).sum()),
        "occluded_joints": int(occluded.sum()),
        "ghosts": int(fps_out[0][2].sum()),
        "partial_people": int(fps_out[1][2].sum()),
        "max_detections_per_view": P,
    }
    meta = {
        "simulated": True,
        "multi_person": True,
        "noise": noise.to_dict(),
        "seed": int(seed),
        "views": views,
        "camera_names": sel.names,
        "pixel_scale": scale.tolist(),
        "scene": sp.to_dict(),
        "placement": placement,
        "convention": conv_meta,
        "sim_counts": counts,
    }
    gt = np.moveaxis(X, 0, 1)  # (F, G, J, 3)
    return PeoplePredictions(
        kp,
        cf,
        sel,
        sk,
        fps=float(poses_list[0].fps),
        frame_index=np.arange(F, dtype=np.int64),
        joints3d_gt=gt,
        gt_ids=np.array([f"gt_{g}" for g in range(G)]),
        gt_person=gt_person,
        meta=meta,
    )


def _false_positives(kind, seq, rate, X, rig_mm, noise, sigmas, scale, limbs, sp, centre, up):
    """One candidate false positive per (frame, view): ``kp (F, V, J, 2)``, ``conf (F, V, J)``,
    ``ok (F, V)`` (drawn and with enough joints).  Fixed-shape draws (module doc)."""
    G, F, J, _ = X.shape
    V = len(rig_mm)
    rng = np.random.default_rng(seq)
    u = rng.random((F, V))
    g_pick = rng.integers(0, G, (F, V))
    f_pick = rng.integers(0, F, (F, V))
    yaw = rng.random((F, V)) * 2 * np.pi
    rad = sp.ghost_radius_mm * np.sqrt(rng.random((F, V)))
    ang = rng.random((F, V)) * 2 * np.pi
    keep_u = rng.random((F, V, J))
    n_keep = rng.integers(sp.partial_min_joints, max(J // 2, sp.partial_min_joints) + 1, (F, V))
    noise_rng = np.random.default_rng(rng.integers(0, 2**63 - 1))
    drawn = u < rate
    kp = np.full((F, V, J, 2), np.nan)
    cf = np.zeros((F, V, J))
    if not drawn.any():
        return kp, cf, np.zeros((F, V), bool)
    u_ax, b1, b2 = _ground_basis(up)
    pose = X[g_pick, f_pick]  # (F, V, J, 3)
    root = pose[:, :, :1]
    rel = pose - root
    rel_up = rel @ u_ax
    r1, r2 = rel @ b1, rel @ b2
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    q1, q2 = c * r1 - s * r2, s * r1 + c * r2
    root_h = (root[..., 0, :] - centre) @ u_ax  # keep the pelvis height
    pos = centre + (rad * np.cos(ang))[..., None] * b1 + (rad * np.sin(ang))[..., None] * b2
    pos = pos + root_h[..., None] * u_ax
    W = pos[:, :, None, :] + q1[..., None] * b1 + q2[..., None] * b2 + rel_up[..., None] * u_ax
    uv_gt = np.stack([cam.project(W[:, v]) for v, cam in enumerate(rig_mm.cameras)], axis=1)  # (F, V, J, 2)
    uv_n, conf_n, _ = _corrupt(uv_gt, rig_mm, noise, sigmas, scale, limbs, noise_rng)
    if kind == "partial":
        rank = np.argsort(np.argsort(keep_u, axis=-1), axis=-1)  # a uniform random subset of n_keep joints
        keep = rank < n_keep[..., None]
        uv_n = np.where(keep[..., None], uv_n, np.nan)
        conf_n = np.where(keep, conf_n, 0.0)
    n_vis = np.isfinite(uv_n).all(-1).sum(-1)
    min_j = min(sp.min_joints, sp.partial_min_joints) if kind == "partial" else sp.min_joints
    ok = drawn & (n_vis >= min_j)
    kp = np.where(ok[..., None, None], uv_n, np.nan)
    cf = np.where(ok[..., None], conf_n * sp.fp_confidence_scale, 0.0)
    return kp, cf, ok
