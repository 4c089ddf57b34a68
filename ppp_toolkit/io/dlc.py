"""DeepLabCut (and anipose) per-camera 2D output, ``.h5`` or ``.csv`` -> Predictions.

The format and the rules are documented in ``data_specs/dlc-sleap.md``.  One file per
camera, in the calibration's camera order:

- **columns**: a pandas MultiIndex with the levels ``scorer``, ``bodyparts``, ``coords``
  (single animal) or ``scorer``, ``individuals``, ``bodyparts``, ``coords`` (multi-animal
  DLC); ``coords`` are ``x``, ``y`` (pixels) and ``likelihood`` (-> confidence; labelled data
  without it: confidence 1 where x, y are finite);
- **.h5**: written by DLC with ``DataFrame.to_hdf(key="df_with_missing")``, read with
  ``pandas.read_hdf`` (needs PyTables: the ``[dlc]`` extra);
- **.csv**: the same table with the column levels as the first 3 (or 4) rows, the first
  cell of each naming the level, and the index in the first column(s);
- **rows -> frames**: an integer index is the frame index; a string index (image paths of
  labelled data) gives the last run of digits of the file name, or the row order if any
  name has none or two share one;
- **body parts -> skeleton**: a joint map (:func:`~.detections.layout_for_names`) maps the
  body-part names onto ``h36m17`` (or the body parts carry a built-in layout's names);
- **several individuals**: one person per view and frame, chosen as for OpenPose.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..association import PersonSelectionParams
from ..cameras import Rig
from ..errors import InputError, MissingDependencyError
from ..types import Predictions
from .detections import (
    build_predictions,
    camera_inputs_and_rig,
    check_native,
    check_options,
    frame_number_of,
    layout_for_names,
)

LEVELS_SINGLE = ("scorer", "bodyparts", "coords")
LEVELS_MULTI = ("scorer", "individuals", "bodyparts", "coords")


def _read_h5(path: Path):
    import pandas as pd

    try:
        import tables  # noqa: F401 (pandas.read_hdf needs PyTables)
    except ImportError:
        raise MissingDependencyError(
            f"{path}: reading DeepLabCut .h5 files needs PyTables: pip install 'ppp_toolkit[dlc]' (or tables)"
        ) from None
    try:
        with pd.HDFStore(path, mode="r") as st:
            keys = st.keys()
            if not keys:
                raise InputError(f"{path}: no table in the HDF5 file (DeepLabCut writes key 'df_with_missing')")
            key = "/df_with_missing" if "/df_with_missing" in keys else keys[0]
            if len(keys) > 1 and key != "/df_with_missing":
                raise InputError(f"{path}: several tables ({', '.join(keys)}) and none is 'df_with_missing'")
            df = st[key]
    except InputError:
        raise
    except (OSError, ValueError, TypeError, KeyError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"{path}: not a DeepLabCut HDF5 table ({msg})") from None
    if not isinstance(df, pd.DataFrame):
        raise InputError(f"{path}: expected a pandas DataFrame (DeepLabCut output), got {type(df).__name__}")
    return df


def _read_csv(path: Path):
    import pandas as pd

    try:
        with open(path, newline="", encoding="utf-8") as f:
            head = [row for _, row in zip(range(6), csv.reader(f))]
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (DeepLabCut CSV expected)") from None
    except csv.Error as e:
        raise InputError(f"{path}: not a CSV file ({e})") from None
    first = [r[0].strip().lower() if r else "" for r in head]
    n_header = 0
    while n_header < len(first) and first[n_header] in LEVELS_MULTI:
        n_header += 1
    levels = tuple(first[:n_header])
    if levels not in (LEVELS_SINGLE, LEVELS_MULTI):
        raise InputError(
            f"{path}: expected the DeepLabCut header rows 'scorer', 'bodyparts', 'coords' (or 'scorer', 'individuals', "
            f"'bodyparts', 'coords') in the first column, got {', '.join(repr(x) for x in first[:4]) or 'nothing'}"
        )
    coords_row = head[n_header - 1]
    n_index = 1
    while n_index < len(coords_row) and coords_row[n_index].strip() == "":
        n_index += 1
    try:
        df = pd.read_csv(path, header=list(range(n_header)), index_col=list(range(n_index)))
    except (ValueError, pd.errors.ParserError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"{path}: not a DeepLabCut CSV ({msg})") from None
    df.columns = df.columns.set_names(list(levels))
    if n_index > 1:  # labelled data: (labeled-data, video, image) -> the image name
        df.index = [str(ix[-1]) for ix in df.index]
    return df


def read_dlc_file(path, joint_map, file_label: str | None = None):
    """One DeepLabCut file -> ``(frames {index: (P, K, 3)}, layout, frame rule, individuals)``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file" if not path.exists() else f"{path}: is a directory, expected a file")
    suf = path.suffix.lower()
    if suf in (".h5", ".hdf5"):
        df = _read_h5(path)
    elif suf == ".csv":
        df = _read_csv(path)
    else:
        raise InputError(f"{path}: expected a DeepLabCut .h5 or .csv file, got '{suf or '(no suffix)'}'")
    cols = df.columns
    names = tuple(str(n).lower() if n is not None else "" for n in getattr(cols, "names", [None]))
    if names not in (LEVELS_SINGLE, LEVELS_MULTI):
        raise InputError(
            f"{path}: columns: expected the levels (scorer, bodyparts, coords) or (scorer, individuals, bodyparts, "
            f"coords), got ({', '.join(names)})"
        )
    cols = cols.set_names(list(names))
    scorers = list(dict.fromkeys(cols.get_level_values("scorer")))
    if len(scorers) != 1:
        raise InputError(f"{path}: level 'scorer': expected one scorer (one network's output), got {scorers}")
    bodyparts = [str(b) for b in dict.fromkeys(cols.get_level_values("bodyparts"))]
    individuals = (
        [str(i) for i in dict.fromkeys(cols.get_level_values("individuals"))] if "individuals" in names else [""]
    )
    coords = set(str(c) for c in cols.get_level_values("coords"))
    for c in ("x", "y"):
        if c not in coords:
            raise InputError(f"{path}: level 'coords': no '{c}' column (expected x, y, likelihood)")
    extra = coords - {"x", "y", "likelihood"}
    if extra:
        raise InputError(f"{path}: level 'coords': unknown coordinates {sorted(extra)} (expected x, y, likelihood)")
    try:
        values = df.apply(lambda s: s.astype(float)).to_numpy(dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{path}: values must be numbers (x, y in pixels, likelihood in [0, 1])") from None
    if np.isinf(values).any():
        raise InputError(f"{path}: infinite values")
    layout, use = layout_for_names(joint_map, bodyparts, str(path))
    F = len(df)
    P, B = len(individuals), len(bodyparts)
    arr = np.full((F, P, B, 3), np.nan)
    col_list = list(cols)
    pos = {c: i for i, c in enumerate(col_list)}
    has_lik = "likelihood" in coords
    for pi, ind in enumerate(individuals):
        for bi, bp in enumerate(bodyparts):
            for ci, c in enumerate(("x", "y", "likelihood")):
                key = (scorers[0], ind, bp, c) if "individuals" in names else (scorers[0], bp, c)
                j = pos.get(key)
                if j is None:
                    if c == "likelihood" and not has_lik:
                        continue
                    raise InputError(f"{path}: no column {key} (every body part needs x, y, likelihood)")
                arr[:, pi, bi, ci] = values[:, j]
    if not has_lik:  # labelled data: a labelled point is certain
        arr[..., 2] = np.where(np.isfinite(arr[..., :2]).all(-1), 1.0, 0.0)
    arr = arr[:, :, use, :]
    index = list(df.index)
    if all(isinstance(i, (int, np.integer)) for i in index):
        nums = [int(i) for i in index]
        rule = "index"
    else:
        nums = [frame_number_of(str(i)) for i in index]
        rule = "file-name"
    if None in nums or len(set(nums)) != len(nums) or any(n < 0 for n in nums if n is not None):
        nums, rule = list(range(F)), "sorted-order"
    # an individual with no finite point in a frame is not in that frame (multi-animal DLC writes NaN)
    seen = np.isfinite(arr[..., :2]).all(-1).any(-1)  # (F, P)
    frames = {int(n): arr[i][seen[i]] for i, n in enumerate(nums)}
    return frames, layout, rule, individuals


def read_dlc(
    files,
    rig: Rig | str | Path,
    joint_map,
    skeleton: str = "h36m17",
    min_confidence: float = 0.0,
    fps: float = 30.0,
    params: PersonSelectionParams | None = None,
    rig_units: str | None = None,
) -> tuple[Predictions, dict]:
    """Read one DeepLabCut ``.h5`` / ``.csv`` per camera into :class:`Predictions`.

    ``rig``: a :class:`Rig` or a calibration file in any supported format (cameras matched to
    ``files`` in order).  ``joint_map``: a joint map JSON (body-part names -> the target
    skeleton's joints) or a built-in keypoint layout name whose keypoint names the body parts
    carry.  Every camera's file must give the same body parts.  Likelihood -> confidence.
    """
    check_options(min_confidence, fps)
    ps, rig, rig_path = camera_inputs_and_rig(files, rig, "DeepLabCut file", "DeepLabCut files", rig_units)
    per_camera, rules = [], []
    layout = None
    for p in ps:
        frames, lay, rule, _ = read_dlc_file(p, joint_map)
        if layout is not None and lay.keypoints != layout.keypoints:
            raise InputError(
                f"{p}: body parts {', '.join(lay.keypoints)} differ from the first camera's ({', '.join(layout.keypoints)})"
            )
        layout = layout or lay
        per_camera.append(frames)
        rules.append(rule)
    assert layout is not None
    check_native(layout, skeleton, joint_map)
    return build_predictions(
        per_camera,
        rig,
        layout,
        skeleton,
        source="dlc",
        inputs=ps,
        rig_path=rig_path,
        fps=fps,
        min_confidence=min_confidence,
        frame_rule=rules[0] if len(set(rules)) == 1 else ", ".join(rules),
        params=params,
        extra_info={"files_read": len(ps), "joint_map": str(joint_map)},
        extra_params={"joint_map": str(joint_map)},
    )
