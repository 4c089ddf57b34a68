"""The triangulation method registry: one entry per method.

Every place that offers or describes methods reads this table: the CLI's choices and help
(``ppp triangulate --method``, ``ppp validate``), the benchmark, the demo and the
validation of :class:`~.config.TriangulationConfig`.

A method is a list of **stages** run by both backends (the numpy reference in
:mod:`.backends.numpy` and its compiled twin in :mod:`.backends.numba`, kernels in
:mod:`.kernels`):

- ``"algebraic"``: undistortion + per-joint DLT (weights: 1 or the squared confidence,
  depth-normalised rows, optional IRLS) -- LT and AT;
- ``"holistic"``: the HT solve with the prior (:mod:`.holistic`), started from the
  algebraic stage's pose;
- ``"temporal"``: the spatio-temporal solve over whole sequences (:mod:`.spatiotemporal`,
  numpy/BLAS), started from the holistic stage's poses; run by the pipeline after the backend.

Adding a method: its registry entry here, its numpy stage in ``backends/numpy.py`` and its
kernel in ``kernels.py`` (called from ``backends/numba.py``); see CONTRIBUTING.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import InputError


@dataclass(frozen=True)
class Method:
    """One triangulation method.

    Attributes:
        name: the key (``--method`` value).
        description: one line for help texts and reports.
        stages: the backend stages it runs, in order (``"algebraic"``, ``"holistic"``).
        uses_confidence: weights rows by the squared confidence and drops points of
            confidence 0 (LT: every finite point, weight 1).
        needs_prior: reads a prior bundle (the holistic stage).
        supports_robust: IRLS view down-weighting is possible.
        robust_default: IRLS on unless the caller says otherwise.
        irls: ``(AT steps, HT steps)`` of the robust schedule.
        normalization: a row normalisation the method always uses (None = the config's).
    """

    name: str
    description: str
    stages: tuple
    uses_confidence: bool
    needs_prior: bool
    supports_robust: bool
    robust_default: bool
    irls: tuple
    normalization: str | None = None

    @property
    def holistic(self) -> bool:
        return "holistic" in self.stages


#: IRLS steps (on AT, on HT).  AT alone converges in about 6 steps; for HT one AT step then
#: 4 HT steps (the prior makes HT's residuals the better outlier test; each HT step costs
#: ~10 % of robust HT's time; measurements in reports/triangulation.md)
REGISTRY: dict[str, Method] = {
    m.name: m
    for m in (
        Method(
            "lt",
            "linear triangulation: per-joint DLT, every view with weight 1",
            ("algebraic",),
            uses_confidence=False,
            needs_prior=False,
            supports_robust=False,
            robust_default=False,
            irls=(0, 0),
            normalization="metric",
        ),
        Method(
            "at",
            "algebraic triangulation: DLT weighted by confidence (Iskakov et al. 2019)",
            ("algebraic",),
            uses_confidence=True,
            needs_prior=False,
            supports_robust=True,
            robust_default=False,
            irls=(6, 0),
        ),
        Method(
            "ht",
            "holistic triangulation: AT's data term + the multi-hop KCS/PCA pose prior (Wan et al.)",
            ("algebraic", "holistic"),
            uses_confidence=True,
            needs_prior=True,
            supports_robust=True,
            robust_default=True,
            irls=(1, 4),
        ),
        Method(
            "sht",
            "spatio-temporal HT: HT over whole sequences with a temporal term and the person's own bone lengths",
            ("algebraic", "holistic", "temporal"),
            uses_confidence=True,
            needs_prior=True,
            supports_robust=True,
            robust_default=True,
            # the per-frame start needs fewer HT re-weightings: the temporal rounds re-weight again
            # (1, 2) vs HT's (1, 4): MPJPE within 0.04 mm on CMU 03 at 30 and 120 fps (reports/sht.md)
            irls=(1, 2),
        ),
    )
}


def method_names() -> tuple[str, ...]:
    """The registered method names, in registry order."""
    return tuple(REGISTRY)


def get_method(name: str) -> Method:
    """The registry entry of ``name``; an :class:`InputError` listing the choices otherwise."""
    m = REGISTRY.get(name)
    if m is None:
        raise InputError(f"method: expected one of {', '.join(REGISTRY)}, got '{name}'")
    return m
