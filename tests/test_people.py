"""Several people: clustering rules by hand, association and tracking on scenes of real motion,
per-person HT against the single-person result, the people file, the CLI, the Pose2Sim demo."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.association import (
    AssociationParams,
    TrackingParams,
    associate,
    cluster_detections,
    track,
)
from ppp_toolkit.errors import InputError
from ppp_toolkit.people import PeoplePredictions, reconstruct_people


# ----------------------------------------------------------------------------- by hand
def _D(V, P, pairs, F=1):
    D = np.full((F, V, P, V, P), np.inf)
    for (a, p, b, q), d in pairs.items():
        D[0, a, p, b, q] = D[0, b, q, a, p] = d
    return D


def test_clusters_one_detection_per_view_and_no_chaining():
    # person A: (0,0) (1,1) (2,0); person B: (0,1) (1,0); a chain (2,1)-(1,0) close but (2,1)-(0,1) far
    pairs = {
        (0, 0, 1, 1): 1.0,
        (0, 0, 2, 0): 2.0,
        (1, 1, 2, 0): 1.5,
        (0, 1, 1, 0): 1.0,
        (1, 0, 2, 1): 3.0,
        (0, 1, 2, 1): 50.0,  # above the threshold: (2,1) may not join B through (1,0)
        (0, 0, 1, 0): 9.0,  # A's view-0 detection vs B's view-1 detection: close, but B's (1,0) is taken first
    }
    got = cluster_detections(_D(3, 2, pairs), thr=10.0)
    clusters = sorted(sorted(c) for _, c in got)
    assert clusters == [[(0, 0), (1, 1), (2, 0)], [(0, 1), (1, 0)]]
    # the 3-cycle needs every pair below the threshold
    pairs2 = {(0, 0, 1, 0): 1.0, (1, 0, 2, 0): 1.0, (0, 0, 2, 0): 20.0}
    got = cluster_detections(_D(3, 1, pairs2), thr=10.0)
    assert sorted(sorted(c) for _, c in got) == [[(0, 0), (1, 0)]]


# ----------------------------------------------------------------------------- scenes
def _scene(data, n_people=3, F=120, seed=0, ghost=True, drop=None):
    """People walking (CMU 03, one trial each, distinct places) through the H36M S9 rig,
    detections shuffled per view and frame; optionally a ghost and a person leaving."""
    from ppp_toolkit.io.calibration import read_h36m_json
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.simulate import simulate_predictions

    rig = read_h36m_json(data / "cameras/h36m-camera-parameters.json", "S9")
    poses = import_mocap([data / "cmu-asfamc/03"], fps=30.0)
    # the two long trials (03_03: 1141 frames, 03_04: 1181), two segments of each: no jump inside
    starts = [200, 1341, 600, 1741]
    assert all(len(set(poses.action[s : s + F])) == 1 for s in starts[:n_people])
    offs = [(-900.0, -400.0), (900.0, 400.0), (0.0, 1100.0), (-1000.0, 900.0)]
    per = []
    for k in range(n_people):
        s = starts[k]
        X = poses.joints3d[s : s + F].copy()
        X[..., :2] += np.array(offs[k]) - np.nanmean(X[:, 0, :2], axis=0)
        p = replace(poses, joints3d=X, subject=None, action=None, frame_index=None)
        per.append(simulate_predictions(p, rig, "typical", seed=seed + k))
    kp = np.stack([p.keypoints2d for p in per], 2)  # (F, V, G, J, 2)
    cf = np.stack([p.confidence for p in per], 2)
    gt = np.stack([p.joints3d_gt for p in per], 1)
    V, G = kp.shape[1], kp.shape[2]
    owner = np.broadcast_to(np.arange(G), (F, V, G)).copy()
    if drop is not None:  # person `drop[0]` absent from frames drop[1]:drop[2] (all views)
        g, a, b = drop
        kp[a:b, :, g] = np.nan
        cf[a:b, :, g] = 0
        gt[a:b, g] = np.nan
    if ghost:  # a partial false positive in view 0: another person's right leg, shifted
        extra = np.full((F, V, 1) + kp.shape[3:], np.nan)
        ec = np.zeros((F, V, 1, kp.shape[3]))
        extra[:, 0, 0, 1:4] = kp[:, 0, 0, 1:4] + 150.0
        ec[:, 0, 0, 1:4] = 0.8
        kp = np.concatenate([kp, extra], 2)
        cf = np.concatenate([cf, ec], 2)
        owner = np.concatenate([owner, -np.ones((F, V, 1), int)], 2)
    rng = np.random.default_rng(seed)
    perm = np.argsort(rng.random(owner.shape), axis=-1)  # person order carries no identity
    fi, vi = np.arange(F)[:, None, None], np.arange(V)[None, :, None]
    kp, cf, owner = kp[fi, vi, perm], cf[fi, vi, perm], owner[fi, vi, perm]
    owner = np.where(np.isfinite(kp).all(-1).any(-1), owner, -1)
    people = PeoplePredictions(kp, cf, rig, per[0].skeleton, fps=30.0, joints3d_gt=gt, gt_person=owner)
    return people, per


@pytest.fixture(scope="module")
def scene3(data):
    return _scene(data, 3)


def test_association_is_pure_and_complete(scene3):
    people, _ = scene3
    g = associate(people)
    F, V = people.keypoints2d.shape[:2]
    owners = np.where(
        g["slot"] >= 0, people.gt_person[g["frame"][:, None], np.arange(V)[None], np.maximum(g["slot"], 0)], -2
    )
    pure = [len(set(row[row != -2].tolist())) == 1 and -1 not in row for row in owners]
    # every group is one true person (no ghost, no mix) -- but for the odd frame where one
    # person hides another in a view and sits on the same epipolar lines in the others
    assert np.mean(pure) >= 0.99, np.mean(pure)
    # recall: nearly every true detection is in a group
    true_det = (people.gt_person >= 0).sum()
    assert (g["slot"] >= 0).sum() >= 0.98 * true_det
    assert g["unassigned"] >= F  # the ghost, every frame
    assert (np.bincount(g["frame"], minlength=F) == 3).mean() > 0.97


def test_tracks_keep_identities_and_poses_match_single_person(scene3):
    people, per = scene3
    poses, res, info = reconstruct_people(people)
    assert info["people"] == 3
    gt = people.joints3d_gt
    for k in np.unique(poses.extra["person"]):
        m = poses.extra["person"] == k
        fi = poses.frame_index[m]
        e = [np.nanmean(np.linalg.norm(poses.joints3d[m] - gt[fi, g], axis=-1)) for g in range(3)]
        g = int(np.argmin(e))
        assert m.sum() >= 0.97 * people.n_frames and e[g] < 40.0
        # the cost of crowding: within a few mm of HT on that person alone
        from ppp_toolkit.triangulation import triangulate

        alone = triangulate(per[g], method="ht")
        e_alone = np.nanmean(np.linalg.norm(alone.poses[fi] - gt[fi, g], axis=-1))
        assert e[g] < e_alone + 3.0, (e[g], e_alone)
    assert set(poses.subject) == {f"person_{k}" for k in np.unique(poses.extra["person"])}
    assert info["people_per_frame"]["max"] == 3


def test_person_leaving_and_reentering_keeps_its_id(data):
    people, _ = _scene(data, 2, F=150, ghost=False, drop=(0, 50, 100))  # gone 50 frames = 1.7 s
    g = associate(people)
    ids = track(g, people, TrackingParams())
    V = people.keypoints2d.shape[1]
    v0 = np.argmax(g["slot"] >= 0, axis=1)  # a view of each group, and its detection
    owner = people.gt_person[g["frame"], v0, g["slot"][np.arange(len(v0)), v0]]
    for o in (0, 1):
        assert len(set(ids[owner == o].tolist())) == 1, "one id per person, before and after the gap"
    assert len(set(ids.tolist())) == 2
    # without re-identification the returning person gets a new id
    ids2 = track(g, people, TrackingParams(reid_bone_tolerance=0.0))
    assert len(set(ids2.tolist())) == 3
    assert V == 4


def test_anatomy_rejects_an_implausible_group(scene3):
    people, _ = scene3
    ap = AssociationParams(reference_bones_mm=tuple([40.0] * people.skeleton.n_bones))  # a tiny "person"
    g = associate(people, ap)
    assert len(g["frame"]) == 0 and g["rejected"] > 0
    with pytest.raises(InputError, match="no person could be reconstructed"):
        reconstruct_people(people, association=ap)


def test_people_file_round_trip_and_cli(scene3, tmp_path):
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app
    from ppp_toolkit.io.formats import read_poses
    from ppp_toolkit.io.people import is_people_file, read_people, write_people

    people, _ = scene3
    src = tmp_path / "scene.npz"
    write_people(src, people)
    assert is_people_file(src)
    back = read_people(src)
    np.testing.assert_array_equal(back.keypoints2d, people.keypoints2d)
    np.testing.assert_array_equal(back.gt_person, people.gt_person)
    np.testing.assert_allclose(back.joints3d_gt, people.joints3d_gt)
    runner = CliRunner()
    out = tmp_path / "tracks.npz"
    r = runner.invoke(app, ["triangulate", str(src), "--out", str(out)])  # a people file: --people implied
    assert r.exit_code == 0, r.output
    assert "3 person track(s)" in r.output
    P = read_poses(out)
    assert P.extra["person"].shape == (P.n_frames,) and len(np.unique(P.extra["person"])) == 3
    assert P.meta["people"]["people"] == 3
    r = runner.invoke(app, ["export", str(out), "--out", str(tmp_path / "t.csv")])
    assert r.exit_code == 0, r.output
    head = (tmp_path / "t.csv").read_text().splitlines()[0]
    assert head.startswith("frame,person,time,joint")
    r = runner.invoke(app, ["export", str(out), "--out", str(tmp_path / "t.trc")])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in tmp_path.glob("t_person*.trc")) == [f"t_person{k}.trc" for k in range(3)]
    # bad people files: one line naming the key
    from ppp_toolkit.io.store import read_arrays, write_arrays

    a = read_arrays(src)
    a["gt_person"] = a["gt_person"][:, :2]
    write_arrays(tmp_path / "bad.npz", a)
    r = runner.invoke(app, ["triangulate", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "x.npz")])
    assert r.exit_code == 1 and "key 'gt_person'" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "x.npz").exists()


def test_pose2sim_demo_static_person_stays_apart(data, tmp_path):
    """The demo: cam_01 and cam_02 also see a second, static person.  It gets its own track and
    never joins the subject's; the subject's 3D is today's single-person result."""
    from ppp_toolkit.io.openpose import load_predictions_any
    from ppp_toolkit.io.people import read_openpose_multi
    from ppp_toolkit.triangulation import triangulate

    P = data / "pose2sim-demo"
    dirs = [P / f"openpose-body25b/cam0{i}_json" for i in (1, 2, 3, 4)]
    people = read_openpose_multi(dirs, P / "calibration.toml", fps=60.0)
    assert people.keypoints2d.shape[2] >= 2
    poses, _, info = reconstruct_people(people)
    single = triangulate(load_predictions_any(dirs, rig=P / "calibration.toml", fps=60.0))
    per = poses.extra["person"]
    dist = {}
    for k in np.unique(per):
        m = per == k
        dist[k] = np.nanmedian(np.linalg.norm(poses.joints3d[m] - single.poses[poses.frame_index[m]], axis=-1))
    subject = min(dist, key=dist.get)
    m = per == subject
    assert m.sum() == 100 and dist[subject] < 5.0  # every frame, and the same poses (median mm)
    others = [k for k in dist if k != subject]
    assert others and all(dist[k] > 1000.0 for k in others)  # the static person is elsewhere
