"""Skeletons as data: h36m17 layout, KCS hop matrices, mirror permutation, validation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppp_toolkit.errors import InputError
from ppp_toolkit.skeleton import Skeleton, load_skeleton, resolve_skeleton, skeleton_from_dict, skeleton_from_json

H36M_ORDER = [
    "pelvis",
    "r_hip",
    "r_knee",
    "r_ankle",
    "l_hip",
    "l_knee",
    "l_ankle",
    "spine",
    "thorax",
    "neck",
    "head",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
]


@pytest.fixture(scope="module")
def sk() -> Skeleton:
    return load_skeleton("h36m17")


def _pose(sk, seed=0, F=None):
    rng = np.random.default_rng(seed)
    shape = (sk.n_joints, 3) if F is None else (F, sk.n_joints, 3)
    return rng.normal(0, 300, shape) + [100, -50, 900]


# ---------------------------------------------------------------------- h36m17 layout
def test_h36m17_joint_order_root_and_bones(sk):
    assert list(sk.joint_names) == H36M_ORDER
    assert sk.n_joints == 17
    assert sk.root == 0 and sk.joint_names[sk.root] == "pelvis"
    assert sk.n_bones == 16 and sk.bones.shape == (16, 2)
    # every bone is (parent, child) with parent[child] == parent
    for p, c in sk.bones:
        assert sk.parents[c] == p
    n = sk.joint_names
    bones = {(n[p], n[c]) for p, c in sk.bones}
    assert ("thorax", "l_shoulder") in bones and ("neck", "head") in bones and ("pelvis", "spine") in bones


def test_h36m17_angle_joints(sk):
    names = sk.angle_joint_names
    assert sorted(names) == sorted(
        ["r_shoulder", "l_shoulder", "r_elbow", "l_elbow", "r_hip", "l_hip", "r_knee", "l_knee", "spine"]
    )
    n = sk.joint_names
    by = {a.name: a for a in sk.angle_joints}
    assert (n[by["r_elbow"].parent[0]], n[by["r_elbow"].parent[1]]) == ("r_shoulder", "r_elbow")
    assert (n[by["r_elbow"].child[0]], n[by["r_elbow"].child[1]]) == ("r_elbow", "r_wrist")
    assert (n[by["spine"].parent[0]], n[by["spine"].child[1]]) == ("pelvis", "thorax")
    bones = {tuple(b) for b in sk.bones.tolist()}
    for a in sk.angle_joints:  # in h36m17 both defining bones are real bones, sharing the angle joint
        assert a.parent in bones and a.child in bones
        assert a.parent[1] == a.child[0] == sk.index(a.name)


def test_index_unknown_joint(sk):
    assert sk.index("head") == 10
    with pytest.raises(InputError, match="unknown joint 'nose'"):
        sk.index("nose")
    assert sk.fid("left_hip") == sk.index("l_hip")


def test_builtin_is_cached_and_same(sk):
    assert load_skeleton("h36m17") is sk
    assert load_skeleton(sk) is sk


# ---------------------------------------------------------------------- mirror
def test_mirror_permutation_involution(sk):
    m = sk.mirror_permutation
    assert np.array_equal(m[m], np.arange(sk.n_joints))
    n = sk.joint_names
    for j, name in enumerate(n):
        if name.startswith("l_"):
            assert n[m[j]] == "r_" + name[2:]
        elif name.startswith("r_"):
            assert n[m[j]] == "l_" + name[2:]
        else:
            assert m[j] == j  # pelvis, spine, thorax, neck, head


# ---------------------------------------------------------------------- KCS hops
def test_hop0_identity(sk):
    assert np.array_equal(sk.C(0), np.eye(17)) and np.array_equal(sk.G(0), np.eye(17))


def test_hop1_bone_vectors_golden(sk):
    C1 = sk.C(1)
    assert C1.shape == (16, 17)
    # row of bone r_hip -> r_knee: +1 at r_knee (2), -1 at r_hip (1)
    b = [tuple(x) for x in sk.bones.tolist()].index((1, 2))
    assert C1[b, 2] == 1 and C1[b, 1] == -1 and np.abs(C1[b]).sum() == 2
    Y = _pose(sk)
    V = C1 @ Y
    assert np.allclose(V[b], Y[2] - Y[1])


@given(st.integers(0, 2**31 - 1))
@settings(max_examples=25, deadline=None)
def test_hop1_reconstructs_root_relative_exactly(seed):
    sk = load_skeleton("h36m17")
    Y = np.round(_pose(sk, seed), 3)  # exact binary-ish values; sums of ±1 terms
    rel = Y - Y[sk.root]
    rec = sk.G(1) @ (sk.C(1) @ Y)
    assert np.allclose(rec, rel, atol=1e-9, rtol=0)
    # the 3D (kron) form on the stacked pose vector gives the same
    y = Y.reshape(-1)
    rec3 = sk.G3(1) @ (sk.C3(1) @ y)
    assert np.allclose(rec3.reshape(17, 3), rel, atol=1e-9, rtol=0)


def test_hop1_G_is_integer_path_matrix(sk):
    G1 = sk.G(1)
    assert set(np.unique(G1)) <= {0.0, 1.0}
    # head is reached through pelvis-spine, spine-thorax, thorax-neck, neck-head: 4 bones
    assert G1[sk.index("head")].sum() == 4
    assert G1[sk.root].sum() == 0
    assert np.allclose(sk.C(1) @ G1, np.eye(16))  # G_1 is a right inverse of C_1


def test_hop2_pairs_are_graph_distance_2(sk):
    pairs = sk.hop_pairs(2)
    D = sk.graph_distance
    got = {tuple(p) for p in pairs.tolist()}
    want = {(a, b) for a in range(17) for b in range(a + 1, 17) if D[a, b] == 2}
    assert got == want
    n = lambda *names: tuple(sorted(sk.index(x) for x in names))
    # by hand: grand-parent / grand-child and siblings
    for pair in [
        ("pelvis", "r_knee"),
        ("r_hip", "r_ankle"),
        ("r_hip", "l_hip"),
        ("r_hip", "spine"),
        ("spine", "neck"),
        ("l_shoulder", "r_shoulder"),
        ("neck", "l_shoulder"),
        ("thorax", "head"),
        ("thorax", "l_elbow"),
        ("spine", "r_shoulder"),
        ("pelvis", "thorax"),
    ]:
        assert n(*pair) in got, pair
    for pair in [
        ("pelvis", "r_hip"),
        ("pelvis", "r_ankle"),
        ("head", "l_shoulder"),
        ("r_knee", "l_knee"),
        ("neck", "l_elbow"),
    ]:  # distances 1, 3, 3, 4, 3
        assert n(*pair) not in got, pair
    # count by hand: 13 grand-parent pairs (one per joint of depth >= 2: r/l knee, r/l ankle, thorax,
    # neck, head, r/l shoulder, r/l elbow, r/l wrist) + 6 sibling pairs (3 among the pelvis's children
    # r_hip, l_hip, spine; 3 among the thorax's children neck, l_shoulder, r_shoulder) = 19
    assert int((sk.depth >= 2).sum()) == 13
    assert len(got) == 19
    assert all(a < b for a, b in pairs)


def test_hop2_pinv_properties(sk):
    C2, G2 = sk.C(2), sk.G(2)
    assert C2.shape == (19, 17) and G2.shape == (17, 19)
    assert np.allclose(C2 @ G2 @ C2, C2, atol=1e-12)
    P = G2 @ C2
    assert np.allclose(P, P.T, atol=1e-12)  # symmetric
    assert np.allclose(P @ P, P, atol=1e-12)  # idempotent
    # it is the projector removing the mean of each depth-parity class
    assert np.allclose(P, sk.parity_projector(), atol=1e-12)
    Y = _pose(sk, 3)
    out = P @ Y
    even = sk.depth % 2 == 0
    expect = Y.copy()
    expect[even] -= Y[even].mean(0)
    expect[~even] -= Y[~even].mean(0)
    assert np.allclose(out, expect, atol=1e-9)
    # rank: J - 2 (one translation per parity class)
    assert np.linalg.matrix_rank(C2) == 15


def test_hop2_features_see_parity_translation_only(sk):
    """C_2 cannot see a translation of the odd-depth joints alone (its null space), C_1 can."""
    Y = _pose(sk, 4)
    odd = sk.depth % 2 == 1
    Y2 = Y.copy()
    Y2[odd] += [10.0, -20.0, 5.0]
    assert np.allclose(sk.C(2) @ Y, sk.C(2) @ Y2)
    assert not np.allclose(sk.C(1) @ Y, sk.C(1) @ Y2)


def test_kron_shapes(sk):
    for hop, K in ((0, 17), (1, 16), (2, 19)):
        assert sk.C3(hop).shape == (3 * K, 51)
        assert sk.G3(hop).shape == (51, 3 * K)
        assert sk.n_features(hop) == K


def test_bad_hop(sk):
    with pytest.raises(InputError, match="hop"):
        sk.C(-1)
    with pytest.raises(InputError, match="hop"):
        sk.G(1.5)


# ---------------------------------------------------------------------- files
def _h36m_dict():
    return load_skeleton("h36m17").to_dict()


def test_dict_round_trip(sk):
    sk2 = skeleton_from_dict(sk.to_dict())
    assert sk2.same_as(sk)
    assert sk2.left_right == sk.left_right and sk2.frame == sk.frame
    assert [(a.name, a.parent, a.child) for a in sk2.angle_joints] == [
        (a.name, a.parent, a.child) for a in sk.angle_joints
    ]
    sk3 = skeleton_from_json(sk.to_json())
    assert sk3.same_as(sk)


def test_user_skeleton_file_loads(tmp_path):
    d = {
        "name": "tiny5",
        "joints": ["root", "l_leg", "r_leg", "chest", "head"],
        "parents": {"root": None, "l_leg": "root", "r_leg": "root", "chest": "root", "head": "chest"},
        "left_right": [["l_leg", "r_leg"]],
        "frame": {"left_hip": "l_leg", "right_hip": "r_leg", "lower": "root", "upper": "chest"},
        "angle_joints": [{"name": "chest", "parent": ["root", "chest"], "child": ["chest", "head"]}],
    }
    p = tmp_path / "tiny.json"
    p.write_text(json.dumps(d))
    sk = load_skeleton(p)
    assert sk.n_joints == 5 and sk.name == "tiny5" and sk.n_bones == 4
    assert sk.mirror_permutation.tolist() == [0, 2, 1, 3, 4]
    assert {tuple(x) for x in sk.hop_pairs(2).tolist()} == {(0, 4), (1, 2), (1, 3), (2, 3)}
    Y = np.arange(15, dtype=float).reshape(5, 3) ** 1.5
    assert np.allclose(sk.G(1) @ sk.C(1) @ Y, Y - Y[0])
    # parents given as a list in joint order works too
    d2 = dict(d, parents=[None, "root", "root", "root", "chest"])
    assert skeleton_from_dict(d2).same_as(sk)
    # resolve_skeleton: embedded JSON
    assert resolve_skeleton(sk.to_json()).same_as(sk)


BAD = [
    ("unknown parent", lambda d: d["parents"].update({"head": "hat"}), r"joint 'head' has unknown parent 'hat'"),
    ("two roots", lambda d: d["parents"].update({"spine": None}), r"exactly one joint.*2 roots: pelvis, spine"),
    ("cycle", lambda d: d["parents"].update({"pelvis": "thorax"}), r"cycle"),
    ("self parent", lambda d: d["parents"].update({"neck": "neck"}), r"own parent|cycle"),
    ("duplicate names", lambda d: d["joints"].__setitem__(10, "neck"), r"unique; duplicated: neck"),
    (
        "unknown in left_right",
        lambda d: d["left_right"].append(["l_ear", "r_ear"]),
        r"key 'left_right': unknown joint 'l_ear'",
    ),
    (
        "joint twice in left_right",
        lambda d: d["left_right"].append(["l_hip", "r_wrist"]),
        r"left_right.*at most one pair",
    ),
    ("missing parents key", lambda d: d.pop("parents"), r"missing key 'parents'"),
    ("parent entry missing", lambda d: d["parents"].pop("r_wrist"), r"one entry per joint; missing: r_wrist"),
    ("unknown in frame", lambda d: d["frame"].update({"upper": "chest"}), r"frame.upper.*unknown joint 'chest'"),
    (
        "unknown in angle_joints",
        lambda d: d["angle_joints"][0].update({"child": ["r_shoulder", "r_hand"]}),
        r"angle_joints.*unknown joint 'r_hand'",
    ),
    ("bad angle bone", lambda d: d["angle_joints"][0].update({"child": ["r_elbow"]}), r"expected a bone"),
    ("empty joints", lambda d: d.update({"joints": [], "parents": {}}), r"non-empty list"),
]


@pytest.mark.parametrize("label,mutate,msg", BAD, ids=[b[0] for b in BAD])
def test_bad_skeleton_files(tmp_path, label, mutate, msg):
    d = _h36m_dict()
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match=msg) as e:
        load_skeleton(p)
    assert str(p) in str(e.value)  # names the file


def test_not_json_and_missing_file(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_skeleton(p)
    with pytest.raises(InputError, match="not a built-in skeleton"):
        load_skeleton(tmp_path / "nope.json")
    with pytest.raises(InputError, match="not valid JSON"):
        skeleton_from_json("{oops", source="file.h5: key 'skeleton'")


def test_direct_constructor_validates():
    with pytest.raises(InputError, match="roots"):
        Skeleton("x", ("a", "b"), (-1, -1))
    with pytest.raises(InputError, match="cycle"):
        Skeleton("x", ("a", "b", "c"), (-1, 2, 1))
    s = Skeleton("x", ["a", "b"], [-1, 0])  # lists are accepted and stored as tuples
    assert s.joint_names == ("a", "b") and s.parents == (-1, 0)


def test_resolve_skeleton_by_joint_names(sk):
    assert resolve_skeleton(None, list(sk.joint_names), source="f.npz") is sk
    with pytest.raises(InputError, match="f.npz"):
        resolve_skeleton(None, ["a", "b"], source="f.npz")
    with pytest.raises(InputError, match="f.npz: key 'skeleton'"):
        resolve_skeleton("no_such_skeleton", None, source="f.npz")
