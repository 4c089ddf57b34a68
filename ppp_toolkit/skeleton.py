"""Skeletons as data: joint names, tree, bones, left/right pairs, angle joints, KCS hops.

A skeleton is loaded from a JSON file (built-in: ``h36m17``, shipped in
``ppp_toolkit/data/skeletons/``).  Schema (see ``data_specs/skeleton.md``)::

    {"name": str, "joints": [J names], "parents": {joint: parent | null},
     "left_right": [[left, right], ...], "frame": {...}, "angle_joints": [...], ...}

KCS hop matrices
----------------
The pose vector ``Y`` is ``(3J,)`` = joints stacked ``[x0, y0, z0, x1, ...]``.  All
hop matrices act on every coordinate the same way, so we keep the *joint-level*
matrices ``C_s (K_s, J)`` / ``G_s (J, K_s)`` and the 3D ones are ``kron(C_s, I3)``.

- hop 0: ``C_0 = I_J`` (features = joint positions), ``G_0 = I_J``.
- hop 1: one row per bone ``b = (parent p, child c)``: ``C_1[b, c] = 1, C_1[b, p] = -1``
  (bone vector = child - parent).  ``G_1[j, b] = 1`` when bone ``b`` lies on the path
  from the root to ``j``, so ``G_1 C_1 Y = Y - Y_root`` exactly (root-relative pose).
- hop 2: one row per unordered pair ``(a, b)`` of joints at graph distance exactly 2
  (grand-parent/grand-child and siblings), ``a < b`` in joint order:
  ``C_2[k, b] = 1, C_2[k, a] = -1``.  In a tree such pairs only link joints whose depths
  have the same parity, so ``C_2`` has a 2-dimensional null space per coordinate
  (a translation of the even-depth joints and one of the odd-depth joints); no matrix can
  recover the root-relative pose from hop-2 features alone.  We define
  ``G_2 = pinv(C_2)`` (Moore-Penrose): ``G_2 C_2`` is the orthogonal projector that removes
  the mean of each depth-parity class, and ``C_2 G_2 C_2 = C_2``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from .datafiles import builtin_json, read_user_json
from .errors import InputError

BUILTIN_SKELETONS = ("h36m17",)


@dataclass(frozen=True, eq=False)
class AngleJoint:
    """A joint whose angle is measured: the child bone (a, b) in the frame of parent bone."""

    name: str
    parent: tuple[int, int]
    child: tuple[int, int]


@dataclass(frozen=True, eq=False)
class Skeleton:
    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]  # -1 for the root
    left_right: tuple[tuple[int, int], ...] = ()
    frame: dict = field(default_factory=dict)
    angle_joints: tuple[AngleJoint, ...] = ()
    limbs_pcp: tuple[tuple[int, int], ...] = ()
    extremities: tuple[int, ...] = ()
    source: str = ""

    def __post_init__(self):
        # Accept lists from callers; store tuples so the skeleton is hashable-ish and
        # ``same_as`` compares reliably.  Validate the tree (one root, no cycle).
        set_ = lambda k, v: object.__setattr__(self, k, v)
        set_("joint_names", tuple(str(x) for x in self.joint_names))
        set_("parents", tuple(int(x) for x in self.parents))
        set_("left_right", tuple((int(a), int(b)) for a, b in self.left_right))
        set_("limbs_pcp", tuple((int(a), int(b)) for a, b in self.limbs_pcp))
        set_("extremities", tuple(int(x) for x in self.extremities))
        set_("angle_joints", tuple(self.angle_joints))
        set_("frame", dict(self.frame))
        where_ = self.source or f"skeleton '{self.name}'"
        J = len(self.joint_names)
        if J == 0:
            raise InputError(f"{where_}: a skeleton needs at least one joint")
        if len(set(self.joint_names)) != J:
            dup = sorted({n for n in self.joint_names if self.joint_names.count(n) > 1})
            raise InputError(f"{where_}: key 'joints': joint names must be unique; duplicated: {', '.join(dup)}")
        if len(self.parents) != J:
            raise InputError(f"{where_}: key 'parents': expected {J} parents (one per joint), got {len(self.parents)}")
        _check_tree(self.joint_names, self.parents, where_)
        for key, pairs in (("left_right", self.left_right), ("limbs_pcp", self.limbs_pcp)):
            for a, b in pairs:
                if not (0 <= a < J and 0 <= b < J):
                    raise InputError(f"{where_}: key '{key}': joint index out of range in ({a}, {b}) for J = {J}")
        seen: set[int] = set()
        for a, b in self.left_right:
            if a == b or a in seen or b in seen:
                n = self.joint_names
                raise InputError(
                    f"{where_}: key 'left_right': each joint may appear in at most one pair and a pair needs two "
                    f"different joints; bad pair ({n[a]}, {n[b]})"
                )
            seen.update((a, b))
        for x in self.extremities:
            if not 0 <= x < J:
                raise InputError(f"{where_}: key 'extremities': joint index {x} out of range for J = {J}")
        for role, nm in self.frame.items():
            if nm not in self.joint_names:
                raise InputError(
                    f"{where_}: key 'frame.{role}': unknown joint '{nm}'; valid joints: {', '.join(self.joint_names)}"
                )
        for a in self.angle_joints:
            for i in (*a.parent, *a.child):
                if not 0 <= i < J:
                    raise InputError(
                        f"{where_}: key 'angle_joints' ({a.name}): joint index {i} out of range for J = {J}"
                    )

    # ------------------------------------------------------------------ basics
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def root(self) -> int:
        return self.parents.index(-1)

    def index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise InputError(
                f"skeleton '{self.name}': unknown joint '{name}'; valid joints: " + ", ".join(self.joint_names)
            ) from None

    def fid(self, role: str) -> int:
        """Index of a joint named by its role in ``frame`` (e.g. 'left_hip')."""
        if role not in self.frame:
            raise InputError(f"skeleton '{self.name}': 'frame' has no role '{role}'")
        return self.index(self.frame[role])

    @cached_property
    def bones(self) -> np.ndarray:
        """``(B, 2)`` int: (parent, child) for every non-root joint, in joint order."""
        return np.array([(p, c) for c, p in enumerate(self.parents) if p >= 0], dtype=int)

    @property
    def n_bones(self) -> int:
        return len(self.bones)

    @cached_property
    def children(self) -> tuple[tuple[int, ...], ...]:
        """``children[j]``: indices of the joints whose parent is ``j``."""
        return tuple(tuple(c for c, p in enumerate(self.parents) if p == j) for j in range(self.n_joints))

    @cached_property
    def angle_joint_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.angle_joints)

    def n_features(self, hop: int) -> int:
        """``K_s``: number of hop-``hop`` features (joints, bones, distance-``hop`` pairs)."""
        return self.C(hop).shape[0]

    @cached_property
    def bone_names(self) -> tuple[str, ...]:
        return tuple(f"{self.joint_names[p]}-{self.joint_names[c]}" for p, c in self.bones)

    @cached_property
    def depth(self) -> np.ndarray:
        d = np.zeros(self.n_joints, dtype=int)
        for j in range(self.n_joints):
            k, n = j, 0
            while self.parents[k] >= 0:
                k = self.parents[k]
                n += 1
            d[j] = n
        return d

    @cached_property
    def mirror_permutation(self) -> np.ndarray:
        """``(J,)`` permutation swapping every left/right pair (for mirror augmentation)."""
        perm = np.arange(self.n_joints)
        for a, b in self.left_right:
            perm[a], perm[b] = b, a
        return perm

    # ------------------------------------------------------------------ KCS hops
    @cached_property
    def _adjacency_distance(self) -> np.ndarray:
        J = self.n_joints
        dist = np.full((J, J), np.inf)
        np.fill_diagonal(dist, 0)
        for p, c in self.bones:
            dist[p, c] = dist[c, p] = 1
        for k in range(J):  # Floyd-Warshall, J is small
            dist = np.minimum(dist, dist[:, [k]] + dist[[k], :])
        return dist

    @property
    def graph_distance(self) -> np.ndarray:
        """``(J, J)`` number of bones on the tree path between two joints."""
        return self._adjacency_distance.astype(int)

    def hop_pairs(self, hop: int) -> np.ndarray:
        """``(K, 2)`` (a, b) joint pairs of the hop-``hop`` features (hop >= 1).

        Hop 1: the bones ``(parent, child)`` in joint order; hop ``s >= 2``: every pair at
        graph distance exactly ``s`` with ``a < b``, sorted by ``(a, b)``.
        """
        hop = _check_hop(hop)
        if hop == 0:
            raise InputError("hop_pairs: hop 0 has no pairs (its features are the joints)")
        if hop == 1:
            return self.bones.copy()
        d = self._adjacency_distance
        a, b = np.nonzero(np.triu(d == hop))
        return np.stack([a, b], axis=1)

    def C(self, hop: int) -> np.ndarray:
        """Joint-level feature matrix ``C_s (K_s, J)``; the 3D one is ``kron(C_s, I3)``."""
        J = self.n_joints
        hop = _check_hop(hop)
        if hop == 0:
            return np.eye(J)
        pairs = self.hop_pairs(hop)
        if len(pairs) == 0:
            raise InputError(f"skeleton '{self.name}' has no joint pairs at hop {hop}")
        C = np.zeros((len(pairs), J))
        C[np.arange(len(pairs)), pairs[:, 1]] = 1.0
        C[np.arange(len(pairs)), pairs[:, 0]] = -1.0
        return C

    def G(self, hop: int) -> np.ndarray:
        """Joint-level back-projection ``G_s (J, K_s)`` (see module docstring)."""
        J = self.n_joints
        hop = _check_hop(hop)
        if hop == 0:
            return np.eye(J)
        if hop == 1:
            G = np.zeros((J, self.n_bones))
            for b, (p, c) in enumerate(self.bones):
                # bone b is on the path root -> j for every j in the subtree of c
                for j in range(J):
                    k = j
                    while k >= 0:
                        if k == c:
                            G[j, b] = 1.0
                            break
                        k = self.parents[k]
            return G
        return np.linalg.pinv(self.C(hop))

    def parity_projector(self) -> np.ndarray:
        """``(J, J)`` orthogonal projector removing the mean of each depth-parity class.

        For a tree this equals ``G_2 C_2`` (the hop-2 features see each parity class only
        up to a translation); joints of even and odd depth are centred separately.
        """
        J = self.n_joints
        P = np.eye(J)
        for par in (0, 1):
            m = (self.depth % 2) == par
            n = int(m.sum())
            if n:
                P[np.ix_(m, m)] -= 1.0 / n
        return P

    def C3(self, hop: int) -> np.ndarray:
        """3D feature matrix ``kron(C_s, I3)`` of shape ``(3K_s, 3J)``."""
        return np.kron(self.C(hop), np.eye(3))

    def G3(self, hop: int) -> np.ndarray:
        """3D back-projection ``kron(G_s, I3)`` of shape ``(3J, 3K_s)``."""
        return np.kron(self.G(hop), np.eye(3))

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        n = self.joint_names
        return {
            "name": self.name,
            "joints": list(n),
            "parents": {n[j]: (n[p] if p >= 0 else None) for j, p in enumerate(self.parents)},
            "left_right": [[n[a], n[b]] for a, b in self.left_right],
            "frame": dict(self.frame),
            "angle_joints": [
                {"name": a.name, "parent": [n[i] for i in a.parent], "child": [n[i] for i in a.child]}
                for a in self.angle_joints
            ],
            "limbs_pcp": [[n[a], n[b]] for a, b in self.limbs_pcp],
            "extremities": [n[i] for i in self.extremities],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def same_as(self, other: "Skeleton") -> bool:
        return self.joint_names == other.joint_names and self.parents == other.parents


def _check_hop(hop) -> int:
    if isinstance(hop, bool) or not isinstance(hop, (int, np.integer)):
        raise InputError(f"hop must be an integer >= 0, got {hop!r}")
    if hop < 0:
        raise InputError(f"hop must be >= 0, got {hop}")
    return int(hop)


def _check_tree(names, parents, where_: str) -> None:
    """One root (parent -1), parents in range, no cycle; raises :class:`InputError`."""
    J = len(names)
    for j, p in enumerate(parents):
        if p != -1 and not 0 <= p < J:
            raise InputError(
                f"{where_}: key 'parents': joint '{names[j]}' has parent index {p} out of range for J = {J}"
            )
        if p == j:
            raise InputError(f"{where_}: key 'parents': joint '{names[j]}' is its own parent")
    roots = [names[j] for j, p in enumerate(parents) if p == -1]
    if len(roots) == 0:
        raise InputError(f"{where_}: key 'parents': no root joint (exactly one joint must have parent null)")
    if len(roots) > 1:
        raise InputError(
            f"{where_}: key 'parents': exactly one joint (the root) must have parent null; found {len(roots)} roots: "
            + ", ".join(roots)
        )
    for j in range(J):  # cycle check
        seen, k = [], j
        while k >= 0:
            if k in seen:
                cyc = seen[seen.index(k) :] + [k]
                raise InputError(
                    f"{where_}: key 'parents': cycle "
                    + " -> ".join(names[i] for i in cyc)
                    + " (every joint must lead up to the root)"
                )
            seen.append(k)
            k = parents[k]


def skeleton_from_dict(d: dict, source: str = "<dict>") -> Skeleton:
    """Build and validate a :class:`Skeleton` from the JSON schema (``data_specs/skeleton.md``).

    Raises :class:`InputError` naming ``source`` and the key for: missing keys, duplicate
    joint names, unknown joints anywhere (parents, left_right, frame, angle_joints,
    limbs_pcp, extremities), zero or several roots, cycles, bad left/right pairs.
    """

    def fail(msg):
        raise InputError(f"{source}: {msg}")

    if not isinstance(d, dict):
        fail(f"expected a JSON object with keys name, joints, parents, ...; got {type(d).__name__}")
    for key in ("name", "joints", "parents"):
        if key not in d:
            fail(f"missing key '{key}' (expected name, joints, parents, ...)")
    if not isinstance(d["joints"], list) or not d["joints"] or not all(isinstance(x, str) and x for x in d["joints"]):
        fail("key 'joints': expected a non-empty list of joint names (strings)")
    names = tuple(d["joints"])
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        fail(f"key 'joints': joint names must be unique; duplicated: {', '.join(dup)}")
    idx = {n: i for i, n in enumerate(names)}

    def ix(name, key):
        if not isinstance(name, str) or name not in idx:
            fail(f"key '{key}': unknown joint {name!r}; valid joints: {', '.join(names)}")
        return idx[name]

    def pair_list(key):
        v = d.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, (list, tuple)) and len(x) == 2 for x in v):
            fail(f"key '{key}': expected a list of [joint, joint] pairs")
        return tuple((ix(a, key), ix(b, key)) for a, b in v)

    par = d["parents"]
    if isinstance(par, list):  # parents given in joint order
        if len(par) != len(names):
            fail(f"key 'parents': expected {len(names)} entries (one per joint), got {len(par)}")
        par = dict(zip(names, par))
    if not isinstance(par, dict):
        fail("key 'parents': expected an object {joint: parent or null}")
    missing = [n for n in names if n not in par]
    extra = [n for n in par if n not in idx]
    if missing or extra:
        fail(
            "key 'parents': must have one entry per joint"
            + (f"; missing: {', '.join(missing)}" if missing else "")
            + (f"; not in 'joints': {', '.join(map(str, extra))}" if extra else "")
        )
    parents = []
    for n in names:
        p = par[n]
        if p is None:
            parents.append(-1)
        elif not isinstance(p, str) or p not in idx:
            fail(f"key 'parents': joint '{n}' has unknown parent {p!r}; valid joints: {', '.join(names)}")
        else:
            parents.append(idx[p])
    parents = tuple(parents)
    _check_tree(names, parents, source)
    lr = pair_list("left_right")
    frame = d.get("frame", {})
    if not isinstance(frame, dict):
        fail("key 'frame': expected an object {role: joint}")
    frame = dict(frame)
    for role, name in frame.items():
        ix(name, f"frame.{role}")
    angles = []
    aj = d.get("angle_joints", [])
    if not isinstance(aj, list):
        fail("key 'angle_joints': expected a list of {name, parent: [a, b], child: [a, b]}")
    for i, a in enumerate(aj):
        if not isinstance(a, dict) or not {"name", "parent", "child"} <= set(a):
            fail(f"key 'angle_joints[{i}]': expected an object with keys name, parent, child")
        key = f"angle_joints.{a['name']}"
        for part in ("parent", "child"):
            if not isinstance(a[part], list) or len(a[part]) != 2:
                fail(f"key '{key}.{part}': expected a bone [from_joint, to_joint], got {a[part]!r}")
        p = tuple(ix(x, key + ".parent") for x in a["parent"])
        c = tuple(ix(x, key + ".child") for x in a["child"])
        if p[0] == p[1] or c[0] == c[1]:
            fail(f"key '{key}': a bone needs two different joints")
        angles.append(AngleJoint(str(a["name"]), p, c))
    if len({a.name for a in angles}) != len(angles):
        fail("key 'angle_joints': names must be unique")
    limbs = pair_list("limbs_pcp")
    ext = d.get("extremities", [])
    if not isinstance(ext, list):
        fail("key 'extremities': expected a list of joint names")
    ext = tuple(ix(x, "extremities") for x in ext)
    return Skeleton(str(d["name"]), names, parents, lr, frame, tuple(angles), limbs, ext, source)


@lru_cache(maxsize=None)
def _builtin(name: str) -> Skeleton:
    return skeleton_from_dict(builtin_json("skeletons", name), source=f"built-in skeleton '{name}'")


def load_skeleton(name_or_path: str | Path = "h36m17") -> Skeleton:
    """Load a built-in skeleton by name (``h36m17``) or a user's JSON file (same schema)."""
    if isinstance(name_or_path, Skeleton):
        return name_or_path
    s = str(name_or_path)
    if s in BUILTIN_SKELETONS:
        return _builtin(s)
    if not Path(s).is_file():
        raise InputError(f"skeleton '{s}': not a built-in skeleton ({', '.join(BUILTIN_SKELETONS)}) and no such file")
    return skeleton_from_dict(read_user_json(s), source=s)


def skeleton_from_json(text: str, source: str = "<json>") -> Skeleton:
    try:
        d = json.loads(text)
    except (json.JSONDecodeError, TypeError) as e:
        raise InputError(f"{source}: skeleton is not valid JSON ({e})") from None
    return skeleton_from_dict(d, source=source)


def resolve_skeleton(name: str | None, joint_names=None, source: str = "") -> Skeleton:
    """Skeleton for a file that stores either a skeleton name/JSON or only joint names."""
    if name:
        name = str(name)
        if name.lstrip().startswith("{"):
            return skeleton_from_json(name, source=source or "<embedded skeleton>")
        try:
            return load_skeleton(name)
        except InputError as e:
            if source:
                raise InputError(f"{source}: key 'skeleton': {e}") from None
            raise
    if joint_names is not None:
        sk = load_skeleton("h36m17")
        if tuple(joint_names) == sk.joint_names:
            return sk
        raise InputError(
            f"{source}: joint names {list(joint_names)[:4]}... match no built-in skeleton; "
            "store the skeleton JSON in key 'skeleton'"
        )
    raise InputError(f"{source}: neither 'skeleton' nor 'joint_names' given")
