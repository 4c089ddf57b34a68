"""Multi-person scenes: placement, identities, missed people, occlusion, false positives, seeds."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.cameras import Camera, Rig
from ppp_toolkit.errors import InputError
from ppp_toolkit.simulate import synthetic_walk
from ppp_toolkit.simulate_people import SceneParams, occlusion_mask, simulate_people, split_people

CENTRE = np.array([500.0, -300.0, 0.0])
QUIET = SceneParams(occlusion=False, miss_person_rate=0.0, ghost_rate=0.0, partial_rate=0.0, min_joints=1)


def ring_rig(n=4, dist=5000.0, h=1500.0, f=1150.0):
    """``n`` cameras on a circle about CENTRE, aimed at CENTRE + 1 m of height, 1000 x 1000 px."""
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = CENTRE + [dist * np.cos(a), dist * np.sin(a), h]
        fwd = CENTRE - c
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(fwd, right), fwd])
        K = np.array([[f, 0, 500.0], [0, f, 500.0], [0, 0, 1]])
        cams.append(Camera(K, R, -R @ c, image_size=(1000, 1000), name=f"cam{k}"))
    return Rig(tuple(cams), "mm")


@pytest.fixture(scope="module")
def walkers():
    return [synthetic_walk(40, seed=s, radius_mm=300.0) for s in range(3)]


def test_shapes_identity_and_placement(walkers):
    rig = ring_rig()
    p = simulate_people(walkers, rig, "clean", seed=1, params=QUIET)
    F, V, P, J, _ = p.keypoints2d.shape
    assert (F, V, J) == (40, 4, 17) and P == 3 and p.joints3d_gt.shape == (40, 3, 17, 3)
    p.validate()
    pl = p.meta["placement"]
    np.testing.assert_allclose(pl["centre_mm"], CENTRE, atol=1e-6)  # where the optical axes meet
    assert pl["slots_in_view"] and pl["radius_auto"]
    # every person visible in every view, each exactly once; gt_person names the projected person
    for f in (0, 20, 39):
        for v in range(V):
            assert sorted(p.gt_person[f, v].tolist()) == [0, 1, 2]
            for s in range(P):
                g = p.gt_person[f, v, s]
                uv = rig.cameras[v].project(p.joints3d_gt[f, g])
                inside = rig.cameras[v].in_image(uv)
                np.testing.assert_allclose(p.keypoints2d[f, v, s][inside], uv[inside], atol=1e-9)  # clean: exact
                assert np.isnan(p.keypoints2d[f, v, s][~inside]).all()
    # mean pelvis ground positions on a circle of the chosen radius about the centre
    pel = np.nanmean(p.joints3d_gt[:, :, 0, :2], axis=0) - CENTRE[:2]
    np.testing.assert_allclose(np.linalg.norm(pel, axis=1), pl["radius_mm"], rtol=1e-6)
    # the order of the list carries no identity: it changes between frames / views
    assert len({tuple(x) for x in p.gt_person.reshape(-1, P).tolist()}) > 1
    no_shuffle = simulate_people(walkers, rig, "clean", seed=1, params=replace(QUIET, shuffle=False))
    assert (no_shuffle.gt_person == np.arange(3)).all()


def test_seed_reproducible_and_fp_streams_independent(walkers):
    rig = ring_rig()
    a = simulate_people(walkers, rig, "typical", seed=4)
    b = simulate_people(walkers, rig, "typical", seed=4)
    np.testing.assert_array_equal(a.keypoints2d, b.keypoints2d)
    np.testing.assert_array_equal(a.gt_person, b.gt_person)
    c = simulate_people(walkers, rig, "typical", seed=5)
    assert not np.array_equal(a.keypoints2d, c.keypoints2d, equal_nan=True)
    # more false positives do not change the true people's detections
    d = simulate_people(walkers, rig, "typical", seed=4, params=SceneParams(ghost_rate=0.5, partial_rate=0.5))
    assert d.meta["sim_counts"]["ghosts"] > a.meta["sim_counts"]["ghosts"]

    def true_dets(p):
        out = {}
        for f, v, s in zip(*np.nonzero(p.gt_person >= 0)):
            out[(f, v, p.gt_person[f, v, s])] = p.keypoints2d[f, v, s]
        return out

    ta, td = true_dets(a), true_dets(d)
    assert ta.keys() == td.keys()
    for k in ta:
        np.testing.assert_array_equal(ta[k], td[k])


def test_false_positives_and_missed_people(walkers):
    rig = ring_rig()
    sp = replace(QUIET, ghost_rate=1.0, partial_rate=1.0, miss_person_rate=0.3, min_joints=3)
    p = simulate_people(walkers, rig, "clean", seed=2, params=sp)
    c = p.meta["sim_counts"]
    fp = p.gt_person == -1
    n_joints = np.isfinite(p.keypoints2d).all(-1).sum(-1)  # (F, V, P)
    real_fp = fp & (n_joints > 0)
    assert real_fp.sum() == c["ghosts"] + c["partial_people"] > 0.8 * 2 * 40 * 4
    assert (n_joints[real_fp] >= 3).all()
    small = real_fp & (n_joints <= 17 // 2)
    assert small.sum() >= c["partial_people"] * 0.9  # partial people: 3 .. J // 2 joints
    assert (p.confidence[real_fp] <= 0.7 + 1e-12).all()  # fp_confidence_scale
    true = (p.gt_person >= 0).sum()
    assert c["missed_people"] + true == c["visible_person_views"]
    assert 0.2 < c["missed_people"] / c["visible_person_views"] < 0.4
    none = simulate_people(walkers, rig, "clean", seed=2, params=QUIET)
    assert (none.gt_person >= 0).sum() == 3 * 40 * 4 and none.meta["sim_counts"]["ghosts"] == 0


def test_occlusion_mask_golden():
    """Occluder h (depth 3 m): one vertical bone from (0, 0) to (0, 100) px; person g (depth 5 m)
    has joints at 5 px (inside a 10 px band), 15 px (outside) and at (0, 150) (beyond the end
    of the segment by 50 px): only the first is occluded; h itself is never occluded by g."""
    uv = np.full((2, 1, 1, 3, 2), np.nan)
    uv[0, 0, 0, 0], uv[0, 0, 0, 1] = (0, 0), (0, 100)  # h: joints 0-1 form the bone
    uv[1, 0, 0] = [(5, 50), (15, 50), (0, 150)]
    depth = np.array([[[3000.0]], [[5000.0]]])
    occ = occlusion_mask(uv, depth, np.array([[0, 1]]), np.array([10.0]))
    assert occ[1, 0, 0].tolist() == [True, False, False]
    assert not occ[0].any()


def test_occlusion_in_a_scene(walkers):
    """Two people on the line of sight of camera 0: the farther loses joints in that view only."""
    rig = ring_rig()
    sp = replace(QUIET, close_pairs=1, close_distance_mm=900.0, phase_deg=0.0, radius_mm=1e-3)
    pair = walkers[:2]
    off = simulate_people(pair, rig, "clean", seed=0, params=sp)
    on = simulate_people(pair, rig, "clean", seed=0, params=replace(sp, occlusion=True))
    assert off.meta["sim_counts"]["occluded_joints"] == 0
    n = on.meta["sim_counts"]["occluded_joints"]
    assert n > 0
    lost = np.isnan(on.keypoints2d).all(-1) & ~np.isnan(off.keypoints2d).all(-1)
    assert lost.sum() == n
    # pair at distance 900 mm along the tangent (the y axis at phase 0): cameras 1 and 3 look along it
    per_view = lost.sum(axis=(0, 2, 3))
    assert per_view[1] + per_view[3] > per_view[0] + per_view[2]


def test_close_pairs_and_crossing(walkers):
    rig = ring_rig()
    p = simulate_people(walkers, rig, "clean", seed=0, params=replace(QUIET, close_pairs=1, close_distance_mm=600.0))
    pel = p.joints3d_gt[:, :, 0, :2]
    d01 = np.linalg.norm(pel[:, 0] - pel[:, 1], axis=-1)
    np.testing.assert_allclose(d01, 600.0, atol=30.0)  # in place: the walk's own sway only
    assert p.meta["placement"]["people"][0]["in_place"] and not p.meta["placement"]["people"][2]["in_place"]
    sp = replace(QUIET, paths="cross", radius_mm=1500.0, cross_offset_mm=400.0)
    x = simulate_people(walkers[:2], rig, "clean", seed=0, params=sp)
    pel = x.joints3d_gt[:, :, 0, :2] - CENTRE[:2]
    d = np.linalg.norm(pel[:, 0] - pel[:, 1], axis=-1)
    # start and end: opposite slots, each shifted 400 mm to its walker's right
    assert d[0] == pytest.approx(2 * np.hypot(1500, 400), abs=1) and d[-1] == pytest.approx(d[0], abs=1)
    assert d.min() == pytest.approx(800.0, abs=40)  # they pass each other 2 x 400 mm apart
    np.testing.assert_allclose(pel[-1, 0] - pel[0, 0], [0, -3000.0], atol=1e-6)  # slot (0, 1500) -> (0, -1500)


def test_absent_after_a_short_sequence_and_errors(walkers):
    rig = ring_rig()
    p = simulate_people([walkers[0], walkers[1].select(slice(0, 25))], rig, "clean", params=QUIET)
    assert np.isnan(p.joints3d_gt[25:, 1]).all() and np.isfinite(p.joints3d_gt[:25, 1]).all()
    assert not (p.gt_person[25:] == 1).any()
    with pytest.raises(InputError, match="at least 2 people"):
        simulate_people(walkers[:1], rig)
    with pytest.raises(InputError, match="close_pairs"):
        simulate_people(walkers[:2], rig, params=SceneParams(close_pairs=2))
    with pytest.raises(InputError, match="layout"):
        simulate_people(walkers[:2], rig, params=SceneParams(layout="spiral"))
    slow = walkers[1].select(slice(None))
    slow.fps = 60.0
    with pytest.raises(InputError, match="fps"):
        simulate_people([walkers[0], slow], rig)


def test_split_people(walkers):
    one = walkers[0]
    parts = split_people(one, 3)
    assert [x.n_frames for x in parts] == [13, 13, 13]
    np.testing.assert_array_equal(parts[1].joints3d, one.joints3d[13:26])
    with pytest.raises(InputError, match="people"):
        split_people(one, 50)


def test_occlusion_mask_equals_brute_force():
    """The bounding-box-pruned mask equals every point against every segment of every nearer person."""
    rng = np.random.default_rng(0)
    G, F, V, J = 3, 7, 2, 5
    uv = rng.uniform(0, 200, (G, F, V, J, 2))
    uv[rng.random((G, F, V, J)) < 0.2] = np.nan
    depth = rng.uniform(1000, 5000, (G, F, V))
    depth[0, 3] = np.nan
    bones = np.array([[0, 1], [1, 2], [2, 3], [1, 4]])
    r = np.array([15.0, 30.0])
    got = occlusion_mask(uv, depth, bones, r)
    want = np.zeros_like(got)
    for g in range(G):
        for h in range(G):
            for f in range(F):
                for v in range(V):
                    if g == h or not depth[h, f, v] < depth[g, f, v]:
                        continue
                    for j in range(J):
                        for a, b in bones:
                            p, A, B = uv[g, f, v, j], uv[h, f, v, a], uv[h, f, v, b]
                            if not (np.isfinite(p).all() and np.isfinite(A).all() and np.isfinite(B).all()):
                                continue
                            s = np.clip((p - A) @ (B - A) / max((B - A) @ (B - A), 1e-300), 0, 1)
                            if np.linalg.norm(p - (A + s * (B - A))) <= r[v]:
                                want[g, f, v, j] = True
    np.testing.assert_array_equal(got, want)
    assert want.sum() > 10
