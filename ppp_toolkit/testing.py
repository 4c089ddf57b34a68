"""Hand-made poses for tests, examples and sanity studies (no randomness, no files).

``standing_pose`` is an upright h36m17 person in a z-up world (mm), facing +y with the
right side towards +x and the arms hanging; keyword arguments move single joints, e.g.
``standing_pose(l_wrist=(-180, 250, 1170))`` to bend the left elbow forwards.
"""

from __future__ import annotations

import numpy as np

from .skeleton import Skeleton, load_skeleton

#: joint positions (mm) of the upright reference pose, by h36m17 joint name
STANDING_MM = {
    "pelvis": (0, 0, 1000),
    "r_hip": (130, 0, 1000),
    "r_knee": (130, 0, 560),
    "r_ankle": (130, 0, 120),
    "l_hip": (-130, 0, 1000),
    "l_knee": (-130, 0, 560),
    "l_ankle": (-130, 0, 120),
    "spine": (0, 0, 1230),
    "thorax": (0, 0, 1480),
    "neck": (0, 0, 1580),
    "head": (0, 0, 1700),
    "l_shoulder": (-180, 0, 1450),
    "l_elbow": (-180, 0, 1170),
    "l_wrist": (-180, 0, 920),
    "r_shoulder": (180, 0, 1450),
    "r_elbow": (180, 0, 1170),
    "r_wrist": (180, 0, 920),
}


def standing_pose(skeleton: Skeleton | None = None, **moves) -> np.ndarray:
    """The upright pose ``(1, J, 3)`` mm; ``moves`` override joints by name."""
    sk = skeleton or load_skeleton("h36m17")
    P = dict(STANDING_MM, **moves)
    return np.array([P[n] for n in sk.joint_names], float)[None]
