"""Multi-view triangulation: LT, AT and Holistic Triangulation (HT).

``triangulate(preds, method="ht")`` is the library entry point (``ppp triangulate`` is a
thin wrapper).  The methods (:mod:`.methods`, the registry):

- ``lt``: per-joint DLT, every available view with weight 1;
- ``at``: confidence-weighted DLT (Iskakov et al. 2019);
- ``ht``: the holistic solve of the paper (:mod:`.holistic`): AT's data term plus the
  multi-hop KCS/PCA prior, rotated into each frame's orientation, self-calibrated to each
  sequence's own shape (:mod:`.calibrate`).

Where things are: :mod:`.config` (``TriangulationConfig``, every hyper-parameter with its
default), :mod:`.methods` (the registry), :mod:`.pipeline` (validate -> first pass -> chunks
-> backend -> summary; what λ means), :mod:`.backends` (the numpy reference and its compiled
numba twin, kernels in :mod:`.kernels`), :mod:`.dlt`, :mod:`.holistic`, :mod:`.robust`,
:mod:`.calibrate`, :mod:`.temporal` (``--smooth``).  The lower-level array functions
(``dlt.dlt``, ``dlt.dlt_pixels``, ``holistic.build_model``, ``holistic.ht_block``,
``holistic.ht_direct``) are public for the refine layer and the benchmarks.
"""

from __future__ import annotations

from ..up import rig_up
from .backends.numba import available_cores
from .config import BACKENDS, NORMALIZATIONS, TriangulationConfig
from .methods import REGISTRY, Method, get_method, method_names
from .pipeline import TriangulationResult, triangulate

#: the registered method names (``lt``, ``at``, ``ht``)
METHODS = method_names()

__all__ = [
    "triangulate",
    "TriangulationConfig",
    "TriangulationResult",
    "METHODS",
    "REGISTRY",
    "Method",
    "get_method",
    "method_names",
    "BACKENDS",
    "NORMALIZATIONS",
    "rig_up",
    "available_cores",
]
