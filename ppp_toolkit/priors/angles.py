"""Joint angles in local coordinate systems (after Akhter & Black, CVPR 2015).

Every selected joint (``skeleton.angle_joints``: r/l shoulder, r/l elbow, r/l hip,
r/l knee, spine for ``h36m17``) gets the direction of its *child bone* as polar angle
``theta`` in ``[0, pi]`` and azimuth ``phi`` in ``(-pi, pi]`` (radians) in a local frame
built only from the pose itself, so angles do not change under a global rotation,
translation or uniform scaling of the pose.  The exact construction of every frame is in
``data_specs/angles.md``; in short (all vectors unit length, per frame):

Torso frames (right-handed, ``x`` = body right, ``y`` = forward, ``z`` = up):

- pelvis frame ``P``: ``x = right_hip - left_hip``; ``z`` = the spine joint's parent bone
  (pelvis -> spine) made orthogonal to ``x`` (Gram-Schmidt); ``y = z × x``.
- chest frame ``C``: ``x = right_shoulder - left_shoulder``; ``z`` = the spine joint's
  child bone (spine -> thorax) made orthogonal to ``x``; ``y = z × x``.

Joint kinds (inferred from the skeleton's structure, see :func:`angle_specs`):

- ``hip`` (frame ``P``) and ``shoulder`` (frame ``C``), side ``s`` = +1 right / -1 left:
  polar axis ``s·x`` (outward), ``phi`` measured from ``-z`` (down, ``phi = 0``) towards
  ``+y`` (forward, ``phi = +90°``).
- ``spine`` (frame ``P``): polar axis ``+x``, ``phi`` from ``+z`` (up) towards ``+y``.
- ``elbow`` (torso ``C``) and ``knee`` (torso ``P``): the polar axis is the *upper limb*
  ``u`` (so ``theta`` is the flexion angle, 0 = straight limb) and the azimuth reference
  is the torso frame carried along with the upper limb by the minimal rotation ``S`` that
  takes a rest direction ``d0`` onto ``u`` (elbow: ``d0 = s·x``, ``e1 = S·y``,
  ``e2 = S·z``; knee: ``d0 = -z``, ``e1 = S·(-y)``, ``e2 = S·(s·x)``).

Degenerate cases (documented fallbacks, never NaN for a valid pose):

- a straight limb (``|d·e1|, |d·e2| < EPS``): ``phi`` is undefined at the pole -> ``phi = 0``;
- the upper limb exactly opposite the rest direction (``1 + u·d0 < EPS``; anatomically
  impossible: upper arm pointing into the chest, thigh pointing straight up): ``S`` is the
  half-turn about the first reference axis (``e1 = r1``, ``e2 = -r2``);
- zero-length bones or coincident hips/shoulders, or NaN joints: NaN (missing).

Left and right are mirror-symmetric: the mirror image of a pose (x -> -x, left <-> right)
has the same (theta, phi) on the swapped side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..skeleton import Skeleton

#: below this, a sine / a norm counts as zero (see the fallbacks in the module docstring)
EPS = 1e-9
ANGLES_VERSION = 1
KINDS = ("shoulder", "elbow", "hip", "knee", "spine")


@dataclass(frozen=True)
class AngleSpec:
    """How one joint's angle is measured.

    ``kind`` in :data:`KINDS`; ``side`` +1 right, -1 left, 0 centre; ``torso`` 'pelvis' or
    'chest'; ``parent`` / ``child`` bones as (a, b) joint indices (vector ``b - a``).
    """

    name: str
    kind: str
    side: int
    torso: str
    parent: tuple[int, int]
    child: tuple[int, int]

    def to_dict(self, skeleton: Skeleton) -> dict:
        n = skeleton.joint_names
        return {
            "name": self.name,
            "kind": self.kind,
            "side": self.side,
            "torso": self.torso,
            "parent": [n[i] for i in self.parent],
            "child": [n[i] for i in self.child],
        }


def _side(skeleton: Skeleton, j: int) -> int:
    for left, right in skeleton.left_right:
        if j == left:
            return -1
        if j == right:
            return 1
    return 0


def angle_specs(skeleton: Skeleton) -> list[AngleSpec]:
    """Classify every ``skeleton.angle_joints`` entry (see ``data_specs/angles.md``).

    Rules: a joint whose parent bone starts at the ``lower`` role (pelvis) is a ``hip``
    when it has a left/right side, else the ``spine``; one whose parent bone starts at the
    ``upper`` role (thorax) is a ``shoulder``; one whose parent bone is the child bone of a
    hip / shoulder joint is a ``knee`` / ``elbow``.
    """
    lower, upper = skeleton.fid("lower"), skeleton.fid("upper")
    first = {}
    for a in skeleton.angle_joints:
        pa, _ = a.parent
        joint = a.child[0]
        side = _side(skeleton, joint)
        if pa == lower:
            kind = "hip" if side else "spine"
        elif pa == upper:
            kind = "shoulder"
        else:
            continue
        first[a.name] = AngleSpec(a.name, kind, side, "pelvis" if kind != "shoulder" else "chest", a.parent, a.child)
    specs = []
    for a in skeleton.angle_joints:
        if a.name in first:
            specs.append(first[a.name])
            continue
        up = [s for s in first.values() if s.child == a.parent and s.kind in ("hip", "shoulder")]
        if not up:
            raise InputError(
                f"skeleton '{skeleton.name}': angle joint '{a.name}': cannot classify it (its parent bone is neither "
                "attached to the 'lower'/'upper' frame roles nor the child bone of a hip/shoulder angle joint)"
            )
        s = up[0]
        specs.append(AngleSpec(a.name, "knee" if s.kind == "hip" else "elbow", s.side, s.torso, a.parent, a.child))
    return specs


#: frames per block on the hot path: component-major blocks of this size stay in the CPU cache
CHUNK = 16384


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _unit(v):
    """Unit vectors of ``v (3, n)``; NaN where the norm is 0 or NaN."""
    n = np.sqrt(_dot(v, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, v / n, np.nan)


def _torso_frame(Xc, right, left, a, b):
    """Axes ``(x, y, z)``, each ``(3, n)``, from the across vector and an up bone a->b (``Xc (3, J, n)``)."""
    x = _unit(Xc[:, right] - Xc[:, left])
    up = Xc[:, b] - Xc[:, a]
    perp = up - _dot(up, x) * x
    # the up bone (nearly) parallel to the across vector leaves no frame: NaN
    ok = np.sqrt(_dot(perp, perp)) > EPS * np.sqrt(_dot(up, up))
    z = np.where(ok, _unit(perp), np.nan)
    return x, _cross(z, x), z


def _coords(v, frame):
    x, y, z = frame
    return np.stack([_dot(v, x), _dot(v, y), _dot(v, z)])


def _spine_bones(skeleton, specs):
    spine = [s for s in specs if s.kind == "spine"]
    if spine:
        return spine[0].parent, spine[0].child
    lo, hi = skeleton.fid("lower"), skeleton.fid("upper")
    return (lo, hi), (lo, hi)


def _frames_c(Xc, skeleton, specs):
    (pa, pb), (ca, cb) = _spine_bones(skeleton, specs)
    return {
        "pelvis": _torso_frame(Xc, skeleton.fid("right_hip"), skeleton.fid("left_hip"), pa, pb),
        "chest": _torso_frame(Xc, skeleton.fid("right_shoulder"), skeleton.fid("left_shoulder"), ca, cb),
    }


def _swing_apply(d0, u, ok, k, v, half_turn):
    """``S v`` for the minimal rotation S taking the constant unit ``d0 (3,)`` onto ``u (3, n)``:
    ``v + w × v + w × (w × v) / (1 + c)`` with ``w = d0 × u``, ``c = d0·u``; ``half_turn`` where singular."""
    w = _cross(np.asarray(d0, float)[:, None], u)
    vv = np.asarray(v, float)[:, None]
    wv = _cross(w, vv)
    out = vv + wv + _cross(w, wv) * k
    return np.where(ok, out, np.asarray(half_turn, float)[:, None])


def _angles_block(Xc, skeleton, specs, out):
    """Angles of one component-major block ``Xc (3, J, n)`` into ``out (n, A, 2)``."""
    frames = _frames_c(Xc, skeleton, specs)
    ex, ey, ez = np.eye(3)
    for i, s in enumerate(specs):
        T = frames[s.torso]
        d = _coords(_unit(Xc[:, s.child[1]] - Xc[:, s.child[0]]), T)  # child bone in torso coords (3, n)
        if s.kind == "spine":  # p = +x, e1 = +z, e2 = +y
            cos_t, a1, a2 = d[0], d[2], d[1]
        elif s.kind in ("hip", "shoulder"):  # p = s x, e1 = -z, e2 = +y
            cos_t, a1, a2 = s.side * d[0], -d[2], d[1]
        else:  # elbow / knee: polar axis = upper limb, azimuth frame carried by the swing
            u = _coords(_unit(Xc[:, s.parent[1]] - Xc[:, s.parent[0]]), T)
            if s.kind == "elbow":
                d0, r1, r2 = s.side * ex, ey, ez
            else:
                d0, r1, r2 = -ez, -ey, s.side * ex
            c = _dot(d0[:, None], u)
            ok = (1.0 + c) > 1e-6
            k = 1.0 / np.where(ok, 1.0 + c, 1.0)
            e1 = _swing_apply(d0, u, ok, k, r1, r1)
            e2 = _swing_apply(d0, u, ok, k, r2, -r2)
            cos_t, a1, a2 = _dot(d, u), _dot(d, e1), _dot(d, e2)
        out[:, i, 0] = np.arccos(np.clip(cos_t, -1.0, 1.0))
        straight = (np.abs(a1) < EPS) & (np.abs(a2) < EPS)
        out[:, i, 1] = np.where(straight, 0.0, np.arctan2(a2, a1))


def joint_angles(joints3d: np.ndarray, skeleton: Skeleton, specs: list[AngleSpec] | None = None) -> np.ndarray:
    """Angles ``(F, A, 2)`` = (theta, phi) in radians for poses ``(F, J, 3)`` (any unit).

    ``A = len(skeleton.angle_joints)``, in that order.  NaN where a joint is missing or
    a frame is degenerate (see the module docstring).  Vectorised over frames in
    component-major blocks of :data:`CHUNK` frames.
    """
    X = np.asarray(joints3d, dtype=float)
    if X.ndim != 3 or X.shape[1:] != (skeleton.n_joints, 3):
        raise InputError(f"joint_angles: expected poses of shape (F, {skeleton.n_joints}, 3), got {X.shape}")
    specs = angle_specs(skeleton) if specs is None else specs
    F = X.shape[0]
    out = np.empty((F, len(specs), 2))
    for a in range(0, F, CHUNK):
        Xc = np.ascontiguousarray(X[a : a + CHUNK].transpose(2, 1, 0))
        with np.errstate(invalid="ignore"):
            _angles_block(Xc, skeleton, specs, out[a : a + CHUNK])
    return out


def lengths_and_angles(joints3d: np.ndarray, skeleton: Skeleton, specs: list[AngleSpec] | None = None):
    """Bone lengths ``(F, B)`` and angles ``(F, A, 2)`` in one pass over the frames (the scoring hot path).

    The same numbers as ``priors.bones.bone_lengths`` and :func:`joint_angles`; each block is
    transposed to component-major layout once for both.
    """
    X = np.asarray(joints3d, dtype=float)
    if X.ndim != 3 or X.shape[1:] != (skeleton.n_joints, 3):
        raise InputError(f"expected poses of shape (F, {skeleton.n_joints}, 3), got {X.shape}")
    specs = angle_specs(skeleton) if specs is None else specs
    F = X.shape[0]
    b = skeleton.bones
    ang = np.empty((F, len(specs), 2))
    lengths = np.empty((len(b), F))  # filled bone-major, returned as a (F, B) view
    for a in range(0, F, CHUNK):
        Xc = np.ascontiguousarray(X[a : a + CHUNK].transpose(2, 1, 0))
        d = Xc[:, b[:, 1]] - Xc[:, b[:, 0]]
        np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2], out=lengths[:, a : a + CHUNK])
        with np.errstate(invalid="ignore"):
            _angles_block(Xc, skeleton, specs, ang[a : a + CHUNK])
    return lengths.T, ang


def angle_features(angles: np.ndarray) -> np.ndarray:
    """GMM features ``(..., 3) = [sin theta, sin phi, cos phi]`` of angles ``(..., 2)``."""
    a = np.asarray(angles, dtype=float)
    t, p = a[..., 0], a[..., 1]
    return np.stack([np.sin(t), np.sin(p), np.cos(p)], axis=-1)


def angle_definition(skeleton: Skeleton) -> dict:
    """JSON-able record of the angle construction (stored in the prior's ``angles`` section)."""
    return {"version": ANGLES_VERSION, "joints": [s.to_dict(skeleton) for s in angle_specs(skeleton)]}
