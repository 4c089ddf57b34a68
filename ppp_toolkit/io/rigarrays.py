"""The cameras stored in a predictions-like file (``K``, ``R``, ``t``, ``dist``, ``image_size``,
``camera_names``, ``units``; data_specs/predictions.md): one reader for every such file."""

from __future__ import annotations

import numpy as np

from ..cameras import UNIT_SCALE_TO_MM, Rig
from ..errors import InputError
from ..types import float_array
from .store import get_str


def rig_from_arrays(d: dict, path, V: int, what: str = "keypoints2d") -> Rig:
    """The :class:`Rig` of the arrays ``d`` read from ``path`` for ``V`` views; every problem is
    one :class:`InputError` naming the file and the key."""
    K = float_array(d, "K", (None, 3, 3), path, allow_nan=False)
    if K.shape[0] != V:
        raise InputError(
            f"{path}: key 'K': expected shape ({V}, 3, 3) (one per view), got {K.shape}: "
            f"{K.shape[0]} cameras but {what} has V = {V} views"
        )
    R = float_array(d, "R", (V, 3, 3), path, allow_nan=False)
    t = float_array(d, "t", (V, 3), path, allow_nan=False)
    dist = float_array(d, "dist", (V, 5), path, allow_nan=False) if "dist" in d else None
    size = float_array(d, "image_size", (V, 2), path) if "image_size" in d else None
    names = d.get("camera_names")
    if names is not None and np.shape(names) != (V,):
        raise InputError(f"{path}: key 'camera_names': expected shape ({V},), got {np.shape(names)}")
    units = get_str(d, "units", path)
    if units is None:
        raise InputError(f"{path}: missing key 'units' (unit of t and joints3d_gt: 'mm' or 'm')")
    if units not in UNIT_SCALE_TO_MM:
        raise InputError(
            f"{path}: key 'units': expected one of {', '.join(map(repr, UNIT_SCALE_TO_MM))}, got '{units}'"
        )
    try:
        return Rig.from_arrays(K, R, t, dist, size, names, units)
    except InputError as e:
        raise InputError(f"{path}: {e}") from None
