"""Joint conventions: where a 2D detector (or an annotator) puts each joint, as data.

Mocap ground truth places joints at marker-derived joint centres; a 2D detector places
them elsewhere (OpenPose's hips sit higher and wider than the hip-joint centres, its
MidHip pelvis is the mean of its hips, its shoulders sit higher, ...).  A *convention*
turns ground-truth joints into the joints such a detector would report, so that
``ppp simulate --convention openpose`` produces 2D points (and a matching 3D ground
truth) the way a real detector would; see ``data_specs/conventions.md``.

A convention is a JSON file (built-ins in ``ppp_toolkit/data/conventions/``: ``mocap``,
the identity and the default, and ``openpose``).  For every *listed* output joint ``o``::

    out[f, o] = sum_j w[o, j] * X[f, j]  +  B[f] @ offset_mm[o]

with weights ``w[o, :]`` summing to 1 (an affine combination, so the result moves with
the body) and ``B[f] (3, 3)`` the columns *right*, *forward*, *up* of the body frame of
frame ``f``.  Joints not listed are copied unchanged.  **Every output is computed from the
original joints** ``X``: a convention whose pelvis is "the mean of its own, offset hips"
writes that out in terms of the original hips (``0.5 r_hip + 0.5 l_hip`` plus the hips'
mean offset).

Body frame (per frame, from the original pose; :func:`ppp_toolkit.priors.canonical.canonical_rotations`):
*up* = the world's up (``+z`` for poses files; the placement's up inside ``simulate``);
*right* = the ground projection of ``(r_hip - l_hip) + (r_shoulder - l_shoulder)``
(the skeleton's ``frame`` roles), normalised; *forward* = ``up x right`` (a walking
subject's forward is its walking direction).  Where the body frame is undefined (a
NaN hip or shoulder, or an across-body vector parallel to up) the joints with a non-zero
offset are NaN; a joint whose sources include a NaN joint is NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .datafiles import builtin_json, builtin_names, read_user_json
from .errors import InputError
from .skeleton import BUILTIN_SKELETONS, Skeleton, load_skeleton

DEFAULT_CONVENTION = "mocap"
_TOP_KEYS = ("name", "skeleton", "description", "notes", "joints", "$comment")
_JOINT_KEYS = ("from", "offset_mm", "note")
_TOL = 1e-6


def builtin_conventions() -> tuple[str, ...]:
    """Names of the built-in conventions (``ppp_toolkit/data/conventions/*.json``)."""
    return builtin_names("conventions")


@dataclass(frozen=True, eq=False)
class Convention:
    """A validated joint convention for one skeleton.

    Attributes:
        name: shown in summaries and written to ``meta``.
        skeleton: the :class:`~ppp_toolkit.skeleton.Skeleton` whose joints it maps.
        joints: ``{output joint: ({source joint: weight}, (right, forward, up) mm)}`` for
            the listed joints only, in skeleton order; weights sum to 1.
        description, notes: free text from the file.
        source: ``"built-in convention 'NAME'"`` or the file's path.
    """

    name: str
    skeleton: Skeleton
    joints: dict = field(default_factory=dict)
    description: str = ""
    notes: object = None
    source: str = ""

    @property
    def is_identity(self) -> bool:
        """True when every listed joint is itself with weight 1 and a zero offset."""
        return all(w == {o: 1.0} and not any(off) for o, (w, off) in self.joints.items())

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(idx (K,), weights (K, J), offsets (K, 3) mm)`` of the K listed joints."""
        sk = self.skeleton
        idx = np.array([sk.index(o) for o in self.joints], dtype=int)
        W = np.zeros((len(idx), sk.n_joints))
        O = np.zeros((len(idx), 3))
        for k, (w, off) in enumerate(self.joints.values()):
            for j, v in w.items():
                W[k, sk.index(j)] = v
            O[k] = off
        return idx, W, O

    def to_dict(self) -> dict:
        """The fully resolved definition (JSON-ready; what ``simulate`` writes to ``meta``)."""
        return {
            "name": self.name,
            "skeleton": self.skeleton.name,
            "description": self.description,
            "notes": self.notes,
            "source": self.source,
            "joints": {o: {"from": dict(w), "offset_mm": list(off)} for o, (w, off) in self.joints.items()},
        }

    def apply(self, joints3d: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
        """The convention's joints ``(F, J, 3)`` from ground-truth joints ``(F, J, 3)`` (mm).

        ``up`` is the world's up ``(3,)`` (the body frame's third axis).  An identity
        convention returns ``joints3d`` itself (same object, bit-identical).  Everything
        is computed from the input joints (module doc); the input is not modified.
        """
        X = np.asarray(joints3d, dtype=float)
        sk = self.skeleton
        if X.ndim != 3 or X.shape[1:] != (sk.n_joints, 3):
            raise InputError(
                f"convention '{self.name}': expected joints (F, {sk.n_joints}, 3) for skeleton '{sk.name}', got {X.shape}"
            )
        if self.is_identity:
            return joints3d
        idx, W, O = self.matrices()
        finite = np.isfinite(X).all(-1)  # (F, J)
        X0 = np.where(finite[..., None], X, 0.0)
        out = X.copy()
        val = np.einsum("kj,fjc->fkc", W, X0)  # (F, K, 3)
        has_off = np.any(O != 0, axis=1)  # (K,)
        if has_off.any():
            from .priors.canonical import canonical_rotations

            R = canonical_rotations(X, sk, up)  # (F, 3, 3), rows right, forward, up (NaN where undefined)
            val[:, has_off] += np.einsum("kc,fcd->fkd", O[has_off], R)
        missing = (~finite).astype(float) @ (W != 0).T.astype(float) > 0  # (F, K): a NaN source
        val[missing] = np.nan
        out[:, idx] = val
        return out


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def convention_from_dict(d, source: str = "<dict>", base_dir: Path | None = None) -> Convention:
    """Build and validate a :class:`Convention`; any problem -> one-line :class:`InputError`.

    ``base_dir``: folder against which a relative skeleton path is resolved (the file's).
    """

    def fail(msg):
        raise InputError(f"{source}: {msg}")

    if not isinstance(d, dict):
        fail(f"expected a JSON object (a joint convention), got {type(d).__name__}")
    extra = [k for k in d if k not in _TOP_KEYS]
    if extra:
        fail(f"unknown key '{extra[0]}'; valid keys: {', '.join(_TOP_KEYS)}")
    for k in ("skeleton", "joints"):
        if k not in d:
            fail(f"missing key '{k}' (a convention needs skeleton and joints)")
    for k in ("name", "description"):
        if k in d and not isinstance(d[k], str):
            fail(f"key '{k}': expected a string, got {d[k]!r}")
    if "notes" in d and not (
        isinstance(d["notes"], str) or (isinstance(d["notes"], list) and all(isinstance(x, str) for x in d["notes"]))
    ):
        fail(f"key 'notes': expected a string or a list of strings, got {d['notes']!r}")
    skn = d["skeleton"]
    if not isinstance(skn, str) or not skn:
        fail(
            f"key 'skeleton': expected a skeleton name ({', '.join(BUILTIN_SKELETONS)}) or a skeleton JSON path, got {skn!r}"
        )
    if (
        skn not in BUILTIN_SKELETONS
        and base_dir is not None
        and not Path(skn).is_absolute()
        and (base_dir / skn).is_file()
    ):
        skn = str(base_dir / skn)
    if skn not in BUILTIN_SKELETONS and not Path(skn).is_file():
        fail(
            f"key 'skeleton': unknown skeleton '{d['skeleton']}'; expected {', '.join(BUILTIN_SKELETONS)} or a skeleton JSON file"
        )
    try:
        sk = load_skeleton(skn)
    except InputError as e:
        fail(f"key 'skeleton': {e}")
    joints = d["joints"]
    if not isinstance(joints, dict):
        fail(f"key 'joints': expected an object {{joint name: definition}}, got {type(joints).__name__}")
    valid = ", ".join(sk.joint_names)
    resolved = {}
    for o, spec in joints.items():
        key = f"joints.{o}"
        if o not in sk.joint_names:
            fail(f"key '{key}': unknown joint '{o}' for skeleton '{sk.name}'; valid joints: {valid}")
        if not isinstance(spec, dict):
            fail(f"key '{key}': expected an object with 'from' and/or 'offset_mm', got {spec!r}")
        bad = [k for k in spec if k not in _JOINT_KEYS]
        if bad:
            fail(f"key '{key}': unknown key '{bad[0]}'; valid keys: {', '.join(_JOINT_KEYS)}")
        src = spec.get("from", o)
        if isinstance(src, str):
            src = {src: 1.0}
        if not isinstance(src, dict) or not src:
            fail(
                f"key '{key}.from': expected a joint name or a non-empty object {{joint name: weight}}, got {spec.get('from')!r}"
            )
        w = {}
        for j, v in src.items():
            if j not in sk.joint_names:
                fail(f"key '{key}.from': unknown joint '{j}' for skeleton '{sk.name}'; valid joints: {valid}")
            if not _number(v):
                fail(f"key '{key}.from.{j}': expected a finite number (weight), got {v!r}")
            if v != 0:
                w[j] = float(v)
        total = sum(w.values())
        if abs(total - 1.0) > _TOL:
            fail(f"key '{key}.from': weights must sum to 1, got {total:g}")
        off = spec.get("offset_mm", [0.0, 0.0, 0.0])
        if not isinstance(off, list) or len(off) != 3 or not all(_number(x) for x in off):
            fail(f"key '{key}.offset_mm': expected 3 finite numbers [right, forward, up] in mm, got {off!r}")
        if "note" in spec and not isinstance(spec["note"], str):
            fail(f"key '{key}.note': expected a string, got {spec['note']!r}")
        resolved[o] = (w, tuple(float(x) for x in off))
    order = {n: i for i, n in enumerate(sk.joint_names)}
    resolved = dict(sorted(resolved.items(), key=lambda kv: order[kv[0]]))
    return Convention(
        name=str(d.get("name", "custom")),
        skeleton=sk,
        joints=resolved,
        description=str(d.get("description", "")),
        notes=d.get("notes"),
        source=source,
    )


def load_convention(name_or_path: str | Path | Convention = DEFAULT_CONVENTION) -> Convention:
    """A built-in convention by name (``mocap``, ``openpose``) or a user's JSON file."""
    if isinstance(name_or_path, Convention):
        return name_or_path
    s = str(name_or_path)
    names = builtin_conventions()
    if s in names:
        return convention_from_dict(builtin_json("conventions", s), source=f"built-in convention '{s}'")
    p = Path(s)
    if not p.is_file():
        raise InputError(f"convention '{s}': not a built-in convention ({', '.join(names)}) and no such file")
    d = read_user_json(p, "joint convention")
    if isinstance(d, dict):
        d = {"name": p.stem, **d}
    return convention_from_dict(d, source=str(p), base_dir=p.parent)


def check_skeleton(conv: Convention, skeleton: Skeleton, what: str = "poses") -> None:
    """InputError unless ``conv`` is for ``skeleton`` (same joint names and tree)."""
    if not conv.skeleton.same_as(skeleton):
        raise InputError(
            f"{conv.source}: key 'skeleton': the convention is for skeleton '{conv.skeleton.name}', "
            f"the {what} use skeleton '{skeleton.name}'"
        )
