"""The report composer: evaluate -> accumulate per sequence -> combine -> summarize."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.metrics.report import (
    COMBINED,
    Params,
    accumulate,
    combine,
    derive,
    evaluate,
    frame_table,
    output_fields,
    summarize,
)
from ppp_toolkit.simulate import synthetic_walk
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.testing import standing_pose

SK = load_skeleton("h36m17")


@pytest.fixture(scope="module")
def prior():
    from ppp_toolkit.priors.bundle import load_prior
    from ppp_toolkit.priors.plausibility import PlausibilityPrior

    return PlausibilityPrior.from_bundle(load_prior())


def standing(**moves):
    """Upright pose (1, J, 3) mm, z up, facing +y, arms hanging; ``moves`` override joints."""
    return standing_pose(SK, **moves)


def test_bone_25_percent_too_long_end_to_end(prior):
    gt = standing()
    pred = standing(r_wrist=(180, 0, 1170 - 1.25 * 250))  # forearm 250 -> 312.5 mm, same direction
    rep = summarize(evaluate(pred, SK, gt=gt, prior=prior, params=Params(R=(0.2, 0.3))))
    assert rep.overall["ppp@0.2"] == 0.0 and rep.overall["ppp@0.3"] == 1.0
    assert rep.overall["ppp_angles"] == 1.0
    assert rep.failures["bones@0.2"] == [{"bone": "r_elbow-r_wrist", "rate": 1.0}]
    assert rep.bone_reference == "gt"
    # MPJPE: one joint of 17 off by 62.5 mm
    assert rep.overall["mpjpe"] == pytest.approx(62.5 / 17)


def test_elbow_bent_backwards_fails_the_angles(prior):
    pred = standing(r_wrist=(180, -250, 1170))
    rep = summarize(evaluate(pred, SK, gt=pred, prior=prior))
    assert rep.overall["ppp@0.2"] == 0.0 and rep.overall["ppp_bones@0.2"] == 1.0
    assert rep.failures["angles"][0]["joint"] == "r_elbow"


def _data(seed=0):
    a = synthetic_walk(120, seed=seed, subject="s1", action="walk").joints3d
    b = synthetic_walk(80, seed=seed + 1, subject="s2", action="walk").joints3d
    c = synthetic_walk(50, seed=seed + 2, subject="s2", action="run").joints3d
    gt = np.concatenate([a, b, c])
    subj = np.array(["s1"] * 120 + ["s2"] * 130)
    act = np.array(["walk"] * 200 + ["run"] * 50)
    rng = np.random.default_rng(seed)
    pred = gt + rng.normal(0, 15, gt.shape)
    pred[7, 3] = np.nan
    pred[9] = np.nan
    return pred, gt, subj, act


def test_combined_is_the_pooled_value(prior):
    pred, gt, subj, act = _data()
    p = Params(R=(0.2, 0.3), by="subject")
    fm = evaluate(pred, SK, gt=gt, prior=prior, params=p, subject=subj, action=act)
    rep = summarize(fm)
    rows = {r["group"]: r for r in rep.groups}
    assert list(rows) == ["s1", "s2", COMBINED]
    assert rows["s1"]["n_frames"] + rows["s2"]["n_frames"] == rows[COMBINED]["n_frames"] == 250
    assert rows[COMBINED] == {"group": COMBINED, **rep.overall}
    # pooled by hand
    assert rep.overall["mpjpe"] == pytest.approx(np.nanmean(fm.err))
    assert rep.overall["pa_mpjpe"] == pytest.approx(np.nanmean(fm.pa))
    assert rep.overall["ppp@0.2"] == pytest.approx(fm.ppp[0.2].plausible.mean())
    assert rep.overall["pck@150"] == pytest.approx(np.mean(fm.err[np.isfinite(fm.err)] <= 150))
    T = np.arange(0, 151, 5)
    e = fm.err[np.isfinite(fm.err)]
    assert rep.overall["auc"] == pytest.approx(np.mean([(e <= t).mean() for t in T]))
    # NaN: counted, never dropped
    assert rep.overall["n_frames_nan"] == 2 and rep.overall["n_joints_nan"] == 17 + 1
    assert not fm.ppp[0.2].plausible[[7, 9]].any()
    assert rep.overall["n_frames_unevaluable"] == 2
    # frame-weighted: COMBINED PPP = weighted mean of the groups
    w = np.array([rows["s1"]["n_frames"], rows["s2"]["n_frames"]])
    assert rep.overall["ppp@0.3"] == pytest.approx((w * [rows["s1"]["ppp@0.3"], rows["s2"]["ppp@0.3"]]).sum() / w.sum())


def test_combine_is_associative_and_matches_one_group(prior):
    pred, gt, subj, act = _data(3)
    p = Params()
    fm = evaluate(pred, SK, gt=gt, prior=prior, params=p, subject=subj, action=act)
    codes = np.arange(250) % 4
    per = accumulate(fm, codes, 4)
    one = accumulate(fm)[0]
    fields = output_fields(p)
    a = derive(combine([combine(per[:2]), combine(per[2:])]), p, fields)
    b = derive(one, p, fields)
    for f in fields:
        assert a[f] == pytest.approx(b[f]), f


def test_fields_in_fixed_order(prior):
    pred, gt, subj, act = _data()
    p = Params(R=(0.3, 0.1))
    assert output_fields(p) == [
        "n_frames",
        "n_frames_nan",
        "n_joints_nan",
        "mpjpe",
        "rr_mpjpe",
        "pa_mpjpe",
        "n_mpjpe",
        "pck@150",
        "auc",
        "ppp@0.3",
        "ppp_bones@0.3",
        "ppp@0.1",
        "ppp_bones@0.1",
        "ppp_angles",
        "n_frames_unevaluable",
        "pcp",
        "bone_cv",
        "jitter",
        "bone_stable@0.3",
        "bone_stable@0.1",
    ]
    rep = summarize(evaluate(pred, SK, prior=prior, params=p, subject=subj, action=act))  # no GT: self-referenced
    assert rep.fields == [
        "n_frames",
        "n_frames_nan",
        "n_joints_nan",
        "ppp@0.3",
        "ppp_bones@0.3",
        "ppp@0.1",
        "ppp_bones@0.1",
        "ppp_angles",
        "n_frames_unevaluable",
        "bone_cv",
        "jitter",
        "bone_stable@0.3",
        "bone_stable@0.1",
    ]
    assert rep.bone_reference == "self" and rep.to_dict()["ppp_label"] == "self-referenced PPP"
    assert [r["group"] for r in rep.groups] == ["run", "walk", COMBINED]
    assert rep.per_joint["rows"][-1]["joint"] == COMBINED
    cols = list(frame_table(evaluate(pred, SK, gt=gt, prior=prior, params=p)))
    assert cols[:8] == ["frame", "subject", "action", "n_joints_nan", "mpjpe", "rr_mpjpe", "pa_mpjpe", "n_mpjpe"]


def test_self_reference_sees_scaled_bones_but_gt_does(prior):
    _, gt, subj, act = _data()
    pred = gt * 1.3  # every bone 30 % too long: self-referenced PPP cannot see it, GT-referenced does
    self_ref = summarize(evaluate(pred, SK, prior=prior, subject=subj))
    gt_ref = summarize(evaluate(pred, SK, gt=gt, prior=prior, subject=subj))
    assert self_ref.overall["ppp_bones@0.2"] == 1.0
    assert gt_ref.overall["ppp_bones@0.2"] == 0.0


def test_jdr_in_the_report(prior):
    pred, gt, subj, act = _data()
    F = len(pred)
    g2 = np.random.default_rng(0).uniform(0, 1000, (F, 2, 17, 2))
    g2[:, :, SK.index("neck")] = g2[:, :, SK.index("head")] + (0, 40)  # head size 40 px -> 20 px tolerance
    p2 = g2.copy()
    p2[:, 0, 0] += 30  # view 0, pelvis: always missed
    rep = summarize(evaluate(pred, SK, gt=gt, prior=prior, pred2d=p2, gt2d=g2))
    assert rep.overall["jdr"] == pytest.approx(1 - 1 / 34)
    pj = {r["joint"]: r for r in rep.per_joint["rows"]}
    assert pj["pelvis"]["jdr"] == pytest.approx(0.5) and pj["head"]["jdr"] == 1.0


def test_bad_inputs(prior):
    pred, gt, subj, act = _data()
    with pytest.raises(InputError, match="frames F and joints J"):
        evaluate(pred, SK, gt=gt[:-1], prior=prior)
    with pytest.raises(InputError, match=r"\(F, 17, 3\)"):
        evaluate(pred[:, :16], SK, prior=prior)
    with pytest.raises(InputError, match="R must be"):
        evaluate(pred, SK, prior=prior, params=Params(R=(0.2, -1)))
    with pytest.raises(InputError, match="^by must be one of action, subject, sequence") as e:
        Params(by="camera").validate()  # the library names the parameter; the CLI maps it to --by
    from ppp_toolkit.metrics.params import rename_params

    assert str(rename_params(e.value, {"by": "--by"})).startswith("--by must be one of")
    with pytest.raises(InputError, match="no frames"):
        evaluate(pred[:0], SK, prior=prior)
