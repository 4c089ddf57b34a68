"""Occupancy-matrix parameter study: in-occupancy rate of held-out ground truth vs. coverage.

Fits the occupancy of the 9 angle joints on CMU subjects 01, 35, 49 (at ``--fps``, default 30
as for the shipped default prior)
for a grid of bin sizes / structuring elements / pole joining / mirror augmentation, and
measures on the held-out validation data (subject 03 and BVH 131_01):

- ``s03_all_in``: share of subject-03 frames whose 9 angles are all inside the occupancy
  (the angle part of PPP of the ground truth scored against itself);
- ``s03_min_joint``: the lowest per-joint in-occupancy rate and its joint;
- ``b131_all_in``: the same for 131_01.bvh (another subject, another file format);
- ``area``: mean over joints of the share of the sphere of directions that is occupied
  (the acceptance rate of a uniformly random bone direction: lower = stricter);
- ``rejected``: whether hand-made wrong-way bends (an elbow bent backwards by 90°, a knee
  bent forwards by 90°, arm/thigh hanging) fall outside the occupancy.

Usage:  python scripts/study_occupancy.py [--data ../shared/data] [--fps 30] [--json reports/ppp.json]
Prints a markdown table; with --json merges ``{"occupancy_study": ...}`` into that file.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from ppp_toolkit.io.mocap import import_mocap
from ppp_toolkit.priors.angles import angle_specs, joint_angles
from ppp_toolkit.priors.occupancy import OccupancyMatrix
from ppp_toolkit.skeleton import load_skeleton

ROOT = Path(__file__).resolve().parents[1]


def _implausible(sk) -> dict:
    """Upright pose (z up, facing +y, arms hanging) with one joint bent the wrong way by 90°."""
    from ppp_toolkit.testing import STANDING_MM

    P = dict(STANDING_MM)

    def pose(**m):
        q = dict(P, **m)
        return np.array([q[n] for n in sk.joint_names], float)[None]

    return {
        "r_elbow backwards 90°": pose(r_wrist=(180, -250, 1170)),
        "r_knee forwards 90°": pose(r_ankle=(130, 440, 560)),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--fps",
        type=float,
        default=30.0,
        help="training frame rate (30 = what scripts/build_default_prior.sh imports); held-out data at 120",
    )
    a = ap.parse_args()
    D = Path(a.data)
    sk = load_skeleton("h36m17")
    names = [s.name for s in angle_specs(sk)]
    t0 = time.time()
    train = np.concatenate([import_mocap([D / "cmu-asfamc" / s], fps=a.fps).joints3d for s in ("01", "35", "49")])
    s03 = import_mocap([D / "cmu-asfamc" / "03"], fps=120).joints3d
    b131 = import_mocap([D / "cmu-bvh" / "131_01.bvh"], fps=120).joints3d
    M = train[:, sk.mirror_permutation].copy()
    M[..., 0] *= -1
    A_tr, A_m = joint_angles(train, sk), joint_angles(M, sk)
    A03, A131 = joint_angles(s03, sk), joint_angles(b131, sk)
    bad = _implausible(sk)  # hand-made implausible bends: must fall outside
    A_bad = {k: joint_angles(v, sk)[0] for k, v in bad.items()}
    rows = []
    grid = [
        (b, c, d, True, True, mc)
        for mc in (1, 2)
        for b in (5, 10, 15, 20)
        for (c, d) in ((0, 0), (1, 0), (2, 0), (1, 1), (2, 1), (3, 1), (2, 2))
    ]
    grid += [
        (10, 2, 1, jp, mir, mc)
        for mc in (1, 2, 3)
        for jp in (False, True)
        for mir in (False, True)
        if (jp, mir) != (True, True) or mc == 3
    ]
    for b, c, d, jp, mir, mc in grid:
        in03, in131, area = [], [], []
        rejected = {k: True for k in A_bad}
        for i in range(len(names)):
            x = np.concatenate([A_tr[:, i], A_m[:, i]]) if mir else A_tr[:, i]
            o = OccupancyMatrix(b, c, d, mc, jp).fit(x)
            in03.append(o.contains(A03[:, i]))
            in131.append(o.contains(A131[:, i]))
            area.append(o.area_fraction())
            for k, ang in A_bad.items():
                if k.startswith(names[i] + " "):
                    rejected[k] = not bool(o.contains(ang[i]))
        in03, in131 = np.array(in03).T, np.array(in131).T
        rate = in03.mean(0)
        rows.append(
            {
                "bin_deg": b,
                "closing_radius": c,
                "dilation_radius": d,
                "join_poles": jp,
                "mirror": mir,
                "min_count": mc,
                "rejected": rejected,
                "s03_all_in": float(in03.all(1).mean()),
                "s03_min_joint": float(rate.min()),
                "s03_min_joint_name": names[int(rate.argmin())],
                "s03_per_joint": {n: float(r) for n, r in zip(names, rate)},
                "b131_all_in": float(in131.all(1).mean()),
                "area": float(np.mean(area)),
                "area_per_joint": {n: float(x) for n, x in zip(names, area)},
            }
        )
    print(
        f"train frames {len(train)} at {a.fps:g} fps (+ mirror), s03 {len(s03)}, 131 {len(b131)}; {time.time() - t0:.1f} s\n"
    )
    keys = list(A_bad)
    print(
        "| bin ° | closing r | dilation r | join poles | mirror | min count | s03 all 9 in | s03 worst joint | 131 all 9 in "
        "| area | " + " | ".join(f"rejects {k}" for k in keys) + " |"
    )
    print("|" + "---|" * (10 + len(keys)))
    for r in rows:
        print(
            f"| {r['bin_deg']} | {r['closing_radius']} | {r['dilation_radius']} | {'y' if r['join_poles'] else 'n'} | "
            f"{'y' if r['mirror'] else 'n'} | {r['min_count']} | {r['s03_all_in']:.4f} | {r['s03_min_joint']:.4f} "
            f"{r['s03_min_joint_name']} | {r['b131_all_in']:.4f} | {r['area']:.3f} | "
            + " | ".join("y" if r["rejected"][k] else "**n**" for k in keys)
            + " |"
        )
    if a.json:
        p = Path(a.json)
        doc = json.loads(p.read_text()) if p.exists() else {}
        doc["occupancy_study"] = {
            "command": f"python scripts/study_occupancy.py --fps {a.fps:g} --json {a.json}",
            "train": f"CMU 01, 35, 49 at {a.fps:g} fps",
            "heldout": ["CMU 03 at 120 fps", "131_01.bvh at 120 fps"],
            "n_train": int(len(train)),
            "n_s03": int(len(s03)),
            "n_131": int(len(b131)),
            "rows": rows,
        }
        p.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
