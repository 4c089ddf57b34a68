"""Multi-person scoring on hand-made scenes: expected values written as the formulas worked out
by hand (TrackEval style).  Skeleton: a chain a-b-c (bones a-b, b-c), every GT bone 100 mm."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.metrics.people import PeopleParams, average_precision, row_scores, score_people
from ppp_toolkit.skeleton import Skeleton

SK = Skeleton("chain3", ("a", "b", "c"), (-1, 0, 1))
CHAIN = np.array([[0.0, 0, 0], [100, 0, 0], [200, 0, 0]])
A, B = CHAIN, CHAIN + [2000.0, 0, 0]


def dy(*e):
    """Per-joint error of e_j mm along y."""
    return np.array([[0.0, x, 0] for x in e])


def scene():
    """2 frames, 2 GT people.  Frame 0: A with errors (0, 20, 80) as track 7, B exact as track 8,
    a ghost far away as track 9.  Frame 1: A with errors (30, 30, 30) as track 8 (an identity
    switch), B not predicted (a miss)."""
    gt = np.stack([np.stack([A, B]), np.stack([A, B])])  # (F=2, G=2, J=3, 3)
    pred = np.stack([A + dy(0, 20, 80), B, CHAIN + [5000.0, 0, 0], A + dy(30, 30, 30)])
    frame = np.array([0, 0, 0, 1])
    track = np.array([7, 8, 9, 8])
    score = np.array([0.9, 0.8, 0.95, 0.5])
    return pred, frame, track, score, gt


def test_golden_two_frames_two_people():
    pred, frame, track, score, gt = scene()
    r = score_people(pred, frame, track, gt, SK, pred_score=score, gt_ids=["A", "B"])
    pa, pb = r.persons
    # A: matched in both frames; PCP frame 0: a-b mean (0+20)/2 <= 50 ok, strict ok; b-c mean
    # (20+80)/2 = 50 <= 50 ok, strict 80 > 50 wrong; frame 1: every bone within 30 <= 50.
    assert pa["n_frames"] == 2 and pa["n_matched"] == 2 and pa["recall"] == 1.0
    assert pa["mpjpe"] == pytest.approx((0 + 20 + 80 + 3 * 30) / 6)
    assert pa["pcp"] == pytest.approx((2 + 2) / 4)
    assert pa["pcp_strict"] == pytest.approx((1 + 2) / 4)
    assert pa["id_switches"] == 1 and pa["tracks"] == [7, 8]
    # B: exact in frame 0, missed in frame 1 (its bones count as incorrect)
    assert pb["n_matched"] == 1 and pb["recall"] == 1 / 2
    assert pb["mpjpe"] == 0.0
    assert pb["pcp"] == pytest.approx((2 + 0) / 4) and pb["pcp_strict"] == pytest.approx((2 + 0) / 4)
    assert pb["id_switches"] == 0
    o = r.overall
    assert o["n_gt"] == 4 and o["n_pred"] == 4 and o["n_matched"] == 3 and o["recall"] == 3 / 4
    assert o["mpjpe"] == pytest.approx((0 + 20 + 80 + 3 * 30 + 3 * 0) / 9)
    assert o["pcp"] == pytest.approx((1 + 1 / 2) / 2)  # average PCP = mean over people
    assert o["pcp_strict"] == pytest.approx((3 / 4 + 1 / 2) / 2)
    assert o["pcp_pooled"] == pytest.approx((4 + 2) / 8)
    assert o["pcp_strict_pooled"] == pytest.approx((3 + 2) / 8)
    assert o["fp_per_frame"] == 1 / 2 and o["n_fp"] == 1
    assert o["id_switches"] == 1
    # AP: ranked ghost (FP), A@f0 (MPJPE 100/3), B@f0 (0), A@f1 (30)
    # T = 25: FP, FP, TP, FP -> recall 1/4, precisions 0, 0, 1/3, 1/4 -> AP = 1/4 * 1/3
    assert o["ap@25"] == pytest.approx(1 / 4 * 1 / 3) and o["recall@25"] == pytest.approx(1 / 4)
    # T >= 50: FP, TP, TP, TP -> recalls 1/4, 2/4, 3/4 at precisions 1/2, 2/3, 3/4 -> envelope 3/4
    for t in ("50", "75", "100", "125", "150"):
        assert o[f"ap@{t}"] == pytest.approx(3 / 4 * 3 / 4)
        assert o[f"recall@{t}"] == pytest.approx(3 / 4)
    assert r.track.tolist() == [[7, 8], [8, -1]]
    assert r.switch.tolist() == [[False, False], [True, False]]


def test_hungarian_not_greedy_and_gate():
    """GT at x = 0 and x = 300; predictions at x = 140 and x = -100: greedy nearest would give
    140 -> GT0 (cost 140) and -100 -> GT1 (400); the assignment is -100 -> GT0, 140 -> GT1
    (100 + 160 = 260 < 540).  A third prediction 600 mm from everybody is gated out."""
    g0, g1 = CHAIN, CHAIN + [300.0, 0, 0]
    gt = np.stack([g0, g1])[None]
    pred = np.stack([CHAIN + [140.0, 0, 0], CHAIN + [-100.0, 0, 0], CHAIN + [0, 600.0, 0]])
    r = score_people(pred, [0, 0, 0], [1, 2, 3], gt, SK)
    assert r.match.tolist() == [[1, 0]]
    assert r.match_error[0].tolist() == pytest.approx([100.0, 160.0])
    assert r.overall["n_fp"] == 1
    r2 = score_people(pred, [0, 0, 0], [1, 2, 3], gt, SK, params=PeopleParams(max_distance_mm=150.0))
    assert r2.match.tolist() == [[1, -1]] and r2.overall["n_fp"] == 2


def test_absent_person_and_nan_joint():
    """GT person 1 absent in frame 1 (NaN) is not counted; a NaN predicted joint is left out of
    MPJPE and makes its bones incorrect."""
    gt = np.stack([np.stack([A, B]), np.stack([A, np.full((3, 3), np.nan)])])
    p = A + dy(10, 10, 10)
    p[2] = np.nan
    pred = np.stack([A, B, p])
    r = score_people(pred, [0, 0, 1], [0, 1, 0], gt, SK)
    assert r.present.tolist() == [[True, True], [True, False]]
    assert r.overall["n_gt"] == 3
    assert r.persons[0]["mpjpe"] == pytest.approx((0 * 3 + 10 + 10) / 5)
    assert r.persons[0]["pcp"] == pytest.approx((2 + 1) / 4)  # frame 1: a-b ok, b-c has a NaN end
    assert r.persons[1]["n_frames"] == 1 and r.persons[1]["pcp"] == 1.0


def test_average_precision_formula():
    # TP, FP, TP against 3 GT: recalls 1/3, 1/3, 2/3, precisions 1, 1/2, 2/3 -> 1/3 * 1 + 1/3 * 2/3
    ap, rec = average_precision(np.array([True, False, True]), 3)
    assert ap == pytest.approx(1 / 3 + 1 / 3 * 2 / 3) and rec == pytest.approx(2 / 3)
    assert average_precision(np.array([], bool), 2) == (0.0, 0.0)


def test_row_scores_and_errors():
    s, src = row_scores({"n_views": np.array([[2, 4, 3], [2, 2, 2]])}, 2)
    assert s.tolist() == [3.0, 2.0] and src == "mean n_views"
    assert row_scores({}, 2)[1] == "constant 1"
    pred, frame, track, score, gt = scene()
    with pytest.raises(InputError, match="frame_index 5 of the tracks is not a frame"):
        score_people(pred, [0, 0, 0, 5], track, gt, SK)
    with pytest.raises(InputError, match="max_distance_mm"):
        score_people(pred, frame, track, gt, SK, params=PeopleParams(max_distance_mm=-1))


def test_association_scores_golden():
    """1 frame, 3 views, 2 people + false positives.  gt_person per view (slots 0, 1, 2):
    view 0: [0, 1, -1], view 1: [1, 0, -1], view 2: [0, -1, -1].  Groups: {v0 s0, v1 s1, v2 s0}
    = person 0 three times (pure); {v0 s1, v1 s0, v2 s1} = person 1 twice + a false positive
    (a wrong member); {v0 s2} a false positive alone."""
    from ppp_toolkit.metrics.people import association_scores

    gp = np.array([[[0, 1, -1], [1, 0, -1], [0, -1, -1]]])
    frame = np.array([0, 0, 0])
    slot = np.array([[0, 1, 0], [1, 0, 1], [2, -1, -1]])
    s = association_scores(gp, frame, slot)
    # members: 3 (group 0) + 3 (group 1) + 1 (ghost) = 7; agreeing: 3 + 2 = 5
    assert s["precision"] == pytest.approx(5 / 7)
    # true detections of people seen in >= 2 views: person 0 in 3 views, person 1 in 2 -> 5; all 5 agree
    assert s["recall"] == pytest.approx(5 / 5)
    assert s["pure_groups"] == pytest.approx(1 / 3)  # group 1 has an empty-slot member, the ghost no true one
    assert s["people_found"] == 1.0
    # a split person: person 0's view-2 detection in a group of its own; the larger part keeps
    # the label, the remainder is wrong: precision 2 / 3, recall 2 / 5 (person 1 not grouped)
    s2 = association_scores(gp, [0, 0], np.array([[0, 1, -1], [-1, -1, 0]]))
    assert s2["precision"] == pytest.approx(2 / 3) and s2["recall"] == pytest.approx(2 / 5)
    assert s2["pure_groups"] == pytest.approx(1 / 2) and s2["people_found"] == pytest.approx(1 / 2)
