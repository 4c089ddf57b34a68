"""The one rule for what is one sequence.

A **sequence** is one (subject, action) pair of a poses or predictions file: a trial of one
person.  Frames need not be contiguous or in order.  A file with neither label is one
sequence.  A missing axis (subject only, or action only) counts as one value.

Used by triangulate (the self-calibrated prior, per sequence), ``--smooth`` (never filter
across a boundary; :func:`split_runs` adds ``frame_index`` jumps), score (groups and the
self reference), simulate (placement) and the benchmark (segments inside one trial).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError

#: label of every frame of a file with no subject / action labels
ALL = "all"


def sequence_labels(subject, action, n_frames: int) -> np.ndarray | None:
    """``(F,)`` str labels ``"subject/action"``, or None when neither is given."""
    if subject is None and action is None:
        return None
    F = int(n_frames)
    lab = [np.full(F, ALL) if x is None else np.asarray(x).astype(str).reshape(F) for x in (subject, action)]
    return np.char.add(np.char.add(lab[0], "/"), lab[1])


def sequence_ids(subject, action, n_frames: int) -> tuple[np.ndarray, list[str]]:
    """``ids (F,)`` int in ``[0, S)`` (sorted label order) and the ``S`` labels."""
    F = int(n_frames)
    lab = sequence_labels(subject, action, F)
    if lab is None:
        return np.zeros(F, np.int64), [ALL]
    names, ids = np.unique(lab, return_inverse=True)
    return ids.astype(np.int64).reshape(F), [str(n) for n in names]


def split_runs(n_frames: int, sequences=None, frame_index=None, what: str = "sequences") -> list[tuple[int, int]]:
    """Contiguous runs as ``[(start, stop), ...]`` (``stop`` exclusive), in frame order: a run
    ends where the label ``sequences (F,)`` changes or ``frame_index (F,)`` does not step
    forward by about its median step (a gap of more than 1.5 steps, or going back)."""
    F = int(n_frames)
    if F == 0:
        return []
    cuts = np.zeros(F, bool)  # cuts[f]: a run starts at f
    cuts[0] = True
    if sequences is not None:
        lab = np.asarray(sequences)
        if lab.shape[:1] != (F,):
            raise InputError(f"{what}: expected shape ({F},), got {lab.shape}")
        cuts[1:] |= lab[1:] != lab[:-1]
    if frame_index is not None:
        fi = np.asarray(frame_index)
        if fi.shape != (F,):
            raise InputError(f"frame_index: expected shape ({F},), got {fi.shape}")
        fi = fi.astype(np.int64)
        starts = np.flatnonzero(cuts).tolist() + [F]
        for a, b in zip(starts[:-1], starts[1:]):  # one labelled run at a time (a loop over sequences)
            d = np.diff(fi[a:b])
            pos = d[d > 0]
            if len(pos) == 0:
                cuts[a + 1 : b] = True
                continue
            step = float(np.median(pos))
            cuts[a + 1 : b] |= (d <= 0) | (d > 1.5 * step)
    s = np.flatnonzero(cuts).tolist() + [F]
    return list(zip(s[:-1], s[1:]))
