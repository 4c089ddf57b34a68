"""``TriangulationConfig``: every hyper-parameter of :func:`ppp_toolkit.triangulation.triangulate`.

One frozen object, validated once when it is made, written into every output (``to_dict``),
built by the CLI from its options and read by ``refine``'s HT layer.  A method's own defaults
(robust or not, its IRLS schedule, its row normalisation) come from the method registry
(:mod:`.methods`); :meth:`TriangulationConfig.resolved` fills them in.

The default backend can be set for a whole process with the environment variable
``PPP_BACKEND`` (``numba`` or ``numpy``), e.g. to run a test suite with the reference
implementation.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .methods import get_method

BACKENDS = ("numba", "numpy")
#: the spatio-temporal method's own fields (None = its defaults; refused for other methods)
TEMPORAL_FIELDS = (
    "temporal_cutoff",
    "temporal_order",
    "bone_weight",
    "prior_weight",
    "temporal_rounds",
    "temporal_window",
    "temporal_overlap",
    "temporal_lag",
)
NORMALIZATIONS = ("angle", "metric")
ROOTINGS = ("self", "at")
KERNELS = ("cauchy", "huber")
#: option names of older releases accepted by :meth:`TriangulationConfig.from_options`
ALIASES = {"tol": "cg_tol"}
#: largest accepted prior weight λ_s (the tuned values are 0.03 .. 0.3; beyond ~1e2 the prior
#: alone decides the pose, beyond 1e4 the solve is numerically meaningless)
LAMBDA_MAX = 1e4
#: largest accepted robust scale (normalised image units = rad; the measured scales are ~0.01)
ROBUST_SCALE_MAX = 1.0


def check_lambdas(lambdas, hops=None) -> None:
    """Each λ finite and in ``[0, LAMBDA_MAX]`` (InputError naming the hop and the range)."""
    for i, lam in enumerate(lambdas):
        hop = f"hop {hops[i]}" if hops is not None else f"value {i + 1}"
        if not (np.isfinite(lam) and 0 <= lam <= LAMBDA_MAX):
            raise InputError(f"lambdas: {hop}: expected a finite value in [0, {LAMBDA_MAX:g}], got {lam:g}")


def _default_backend() -> str:
    return os.environ.get("PPP_BACKEND", "numba") or "numba"


def _tuple(v, kind, name):
    if v is None:
        return None
    try:
        return tuple(kind(x) for x in (v if np.ndim(v) else [v]))
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a list of numbers, got {v!r}") from None


@dataclass(frozen=True)
class TriangulationConfig:
    """Every hyper-parameter of a triangulation, with its default.

    Method and views
        method: a registered method name (:func:`.methods.method_names`: ``lt``, ``at``, ``ht``).
        min_views: views a joint needs (>= 2); below it LT/AT give NaN and HT fills the joint.
    Robust IRLS view down-weighting (AT and HT)
        robust: on/off; None = the method's default (on for HT).
        robust_kernel: ``cauchy`` or ``huber``.
        robust_scale: the kernel's scale in normalised image units (rad), or ``"auto"``:
            measured from the data (:func:`.calibrate.residual_scale`).
        robust_iters: ``(AT steps, HT steps)``; None = the method's schedule.
        irls_cg_steps: CG steps of the intermediate HT solves of the IRLS schedule (0 =
            solve each to ``cg_tol``).
    Data term
        normalization: ``angle`` (rows scaled to angular residual × mean depth) or ``metric``;
            a method may force one (LT: metric).
    HT prior (read from the prior bundle unless given)
        lambdas, hops, dims: λ_s, which hops, D_s per hop; None = the prior's defaults.
        rooting: ``self`` (prior on the pose minus its own pelvis) or ``at`` (the paper's).
        up: the world up ``(3,)``; None = the rig's, else estimated from the first-pass poses.
        adapt, adapt_min_frames: self-calibrate the prior's mean per sequence (>= that many frames).
        ppca_beta: probabilistic-PCA weight inside the prior's subspaces (0 = the paper's prior).
        confidence_reference: median squared confidence HT's data term is scaled to (0 = raw).
    Spatio-temporal HT (``sht``; None = :data:`.spatiotemporal.DEFAULTS`)
        temporal_cutoff: the temporal term's equivalent cut-off in Hz (dimensionless weight
            that means the same at any frame rate and unit); temporal_order: 1 or 2 (the
            finite difference); bone_weight: β, dimensionless (0 = no bone term);
            prior_weight: the anatomy prior's weight in the joint solve, a factor on λ (1 =
            per-frame HT's; 0 = none: the per-frame start keeps the full prior);
        temporal_rounds: re-linearisations (IRLS weights, yaw, bone directions and lengths);
        temporal_window, temporal_overlap: frames per solve window and context on each side.
        temporal_lag: None = offline (whole sequences); N = online, causal fixed-lag: frame
            t uses frames up to t + N only (and temporal_overlap frames of the past).
    Solver and execution
        cg_tol (mm), cg_max_iter: conjugate-gradient tolerance and step limit (then dense).
        block_frames, chunk_frames: frames per numpy block / per chunk (chunk: a multiple of
            the compiled kernels' 64-frame HT group).
        backend: ``numba`` (compiled kernels) or ``numpy`` (the reference); threads: numba
            threads, 0 = every core.  Neither changes the result beyond 1e-6 mm.
    """

    method: str = "ht"
    min_views: int = 2
    robust: bool | None = None
    robust_kernel: str = "cauchy"
    robust_scale: float | str = "auto"
    robust_iters: tuple | None = None
    irls_cg_steps: int = 3
    normalization: str = "angle"
    lambdas: tuple | None = None
    hops: tuple | None = None
    dims: tuple | None = None
    rooting: str = "self"
    up: tuple | None = None
    adapt: bool = True
    adapt_min_frames: int = 20
    ppca_beta: float = 1.0
    confidence_reference: float = 0.81
    temporal_cutoff: float | None = None
    temporal_order: int | None = None
    bone_weight: float | None = None
    prior_weight: float | None = None
    temporal_rounds: int | None = None
    temporal_window: int | None = None
    temporal_overlap: int | None = None
    temporal_lag: int | None = None
    cg_tol: float = 1e-7
    cg_max_iter: int = 40
    block_frames: int = 1024
    chunk_frames: int = 20480
    backend: str = field(default_factory=_default_backend)
    threads: int = 0

    def __post_init__(self):  # normalise types, then validate every field once
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        spec = get_method(self.method)
        set_("method", spec.name)
        set_("lambdas", _tuple(self.lambdas, float, "lambdas"))
        set_("hops", _tuple(self.hops, int, "hops"))
        set_("dims", _tuple(self.dims, int, "dims"))
        if self.lambdas is not None:
            hops_given = self.hops if self.hops is not None and len(self.hops) == len(self.lambdas) else None
            check_lambdas(self.lambdas, hops_given)
        if self.hops is not None and any(h < 0 for h in self.hops):
            raise InputError(f"hops: expected integers >= 0 (0 = joints, 1 = bones, ...), got {list(self.hops)}")
        if self.dims is not None and any(d < 1 for d in self.dims):
            raise InputError(
                f"dims: expected positive integers (D >= 1 principal components per hop, as fit-prior), "
                f"got {list(self.dims)}"
            )
        if not spec.needs_prior:
            given = [k for k in ("lambdas", "hops", "dims") if getattr(self, k) is not None]
            if given:
                raise InputError(
                    f"{', '.join(given)}: method '{spec.name}' uses no prior; "
                    f"{'they apply' if len(given) > 1 else 'it applies'} only to a method with a prior (ht)"
                )
        temporal_given = [k for k in TEMPORAL_FIELDS if getattr(self, k) is not None]
        if temporal_given and "temporal" not in spec.stages:
            raise InputError(
                f"{', '.join(temporal_given)}: method '{spec.name}' has no temporal term; "
                f"{'they apply' if len(temporal_given) > 1 else 'it applies'} only to a spatio-temporal method (sht)"
            )
        self._check_temporal()
        if self.robust_iters is not None:
            it = _tuple(self.robust_iters, int, "robust_iters")
            if len(it) != 2 or min(it) < 0:
                raise InputError(f"robust_iters: expected (AT steps, HT steps) >= 0, got {self.robust_iters!r}")
            set_("robust_iters", it)
        if self.robust is not None:
            set_("robust", bool(self.robust))
        if self.up is not None:
            u = np.asarray(self.up, float).reshape(-1)
            if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) == 0:
                raise InputError(f"up: expected a finite non-zero 3-vector, got {np.asarray(self.up).tolist()}")
            set_("up", tuple(float(a) for a in u / np.linalg.norm(u)))
        mv = int(self.min_views)
        if mv < 2:
            raise InputError(f"min_views: expected >= 2 (a 3D point needs two rays), got {self.min_views}")
        set_("min_views", mv)
        if self.normalization not in NORMALIZATIONS:
            raise InputError(f"normalization: expected one of {', '.join(NORMALIZATIONS)}, got '{self.normalization}'")
        if self.rooting not in ROOTINGS:
            raise InputError(f"rooting: expected one of {', '.join(ROOTINGS)}, got '{self.rooting}'")
        if self.robust_kernel not in KERNELS:
            raise InputError(f"robust kernel: expected one of {', '.join(KERNELS)}, got '{self.robust_kernel}'")
        if isinstance(self.robust_scale, str):
            if self.robust_scale != "auto":
                raise InputError(f"robust_scale: expected a number > 0 or 'auto', got '{self.robust_scale}'")
        else:
            s = float(self.robust_scale)
            if not (np.isfinite(s) and 0 < s <= ROBUST_SCALE_MAX):
                raise InputError(
                    f"robust_scale: expected a number in (0, {ROBUST_SCALE_MAX:g}] (normalised image units, rad; "
                    f"typical 0.01) or 'auto', got {s:g}"
                )
            set_("robust_scale", s)
        if int(self.irls_cg_steps) < 0:
            raise InputError(f"irls_cg_steps: expected >= 0 (0 = solve to cg_tol), got {self.irls_cg_steps}")
        set_("irls_cg_steps", int(self.irls_cg_steps))
        set_("adapt", bool(self.adapt))
        if int(self.adapt_min_frames) < 1:
            raise InputError(f"adapt_min_frames: expected >= 1, got {self.adapt_min_frames}")
        set_("adapt_min_frames", int(self.adapt_min_frames))
        b = float(self.ppca_beta)
        if not np.isfinite(b) or b < 0:
            raise InputError(f"ppca_beta: expected a finite value >= 0, got {b}")
        set_("ppca_beta", b)
        r = float(self.confidence_reference)
        if not np.isfinite(r) or r < 0:
            raise InputError(f"confidence_reference: expected a finite value >= 0 (0 = raw confidences), got {r}")
        set_("confidence_reference", r)
        t = float(self.cg_tol)
        if not (np.isfinite(t) and t > 0):
            raise InputError(f"cg_tol: expected a finite value > 0 (mm), got {t}")
        set_("cg_tol", t)
        if int(self.cg_max_iter) < 1:
            raise InputError(f"cg_max_iter: expected >= 1, got {self.cg_max_iter}")
        set_("cg_max_iter", int(self.cg_max_iter))
        if int(self.block_frames) < 1 or int(self.chunk_frames) < 1:
            raise InputError(f"block_frames, chunk_frames: expected >= 1, got {self.block_frames}, {self.chunk_frames}")
        set_("block_frames", int(self.block_frames))
        set_("chunk_frames", max(int(self.block_frames), int(self.chunk_frames)))
        if self.backend not in BACKENDS:
            raise InputError(f"backend: expected one of {', '.join(BACKENDS)}, got '{self.backend}'")
        if int(self.threads) < 0:
            raise InputError(f"threads: expected >= 0 (0 = all cores), got {self.threads}")
        set_("threads", int(self.threads))

    def _check_temporal(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        if self.temporal_cutoff is not None:
            c = float(self.temporal_cutoff)
            if not (np.isfinite(c) and c > 0):
                raise InputError(f"temporal_cutoff: expected an equivalent cut-off > 0 Hz (< fps/2), got {c:g}")
            set_("temporal_cutoff", c)
        if self.temporal_order is not None:
            if int(self.temporal_order) not in (1, 2) or int(self.temporal_order) != self.temporal_order:
                raise InputError(f"temporal_order: expected 1 or 2 (the finite difference), got {self.temporal_order}")
            set_("temporal_order", int(self.temporal_order))
        if self.bone_weight is not None:
            b = float(self.bone_weight)
            if not (np.isfinite(b) and 0 <= b <= LAMBDA_MAX):
                raise InputError(f"bone_weight: expected a value in [0, {LAMBDA_MAX:g}] (dimensionless), got {b:g}")
            set_("bone_weight", b)
        if self.prior_weight is not None:
            g = float(self.prior_weight)
            if not (np.isfinite(g) and 0 <= g <= LAMBDA_MAX):
                raise InputError(f"prior_weight: expected a factor on λ in [0, {LAMBDA_MAX:g}], got {g:g}")
            set_("prior_weight", g)
        if self.temporal_rounds is not None:
            if not 1 <= int(self.temporal_rounds) <= 50:
                raise InputError(f"temporal_rounds: expected 1 .. 50, got {self.temporal_rounds}")
            set_("temporal_rounds", int(self.temporal_rounds))
        if self.temporal_window is not None and int(self.temporal_window) < 16:
            raise InputError(f"temporal_window: expected >= 16 frames, got {self.temporal_window}")
        if self.temporal_overlap is not None and int(self.temporal_overlap) < 0:
            raise InputError(f"temporal_overlap: expected >= 0 frames, got {self.temporal_overlap}")
        if self.temporal_lag is not None and not 0 <= int(self.temporal_lag) <= 10000:
            raise InputError(f"temporal_lag: expected 0 .. 10000 frames of look-ahead, got {self.temporal_lag}")

    def temporal(self) -> dict:
        """The spatio-temporal settings with their defaults (:data:`.spatiotemporal.DEFAULTS`)."""
        from .spatiotemporal import DEFAULTS

        given = {
            "cutoff_hz": self.temporal_cutoff,
            "order": self.temporal_order,
            "bone_weight": self.bone_weight,
            "prior_weight": self.prior_weight,
            "rounds": self.temporal_rounds,
            "window": self.temporal_window,
            "overlap": self.temporal_overlap,
        }
        lag = None if self.temporal_lag is None else int(self.temporal_lag)
        out: dict = dict(DEFAULTS)
        out.update({k: v for k, v in given.items() if v is not None})
        if not 0 <= int(out["overlap"]) < int(out["window"]) // 2:
            raise InputError(
                f"temporal_overlap: expected 0 <= overlap < window/2 = {int(out['window']) // 2}, got {out['overlap']}"
            )
        out["lag"] = lag
        return out

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_options(cls, base: "TriangulationConfig | None" = None, **options) -> "TriangulationConfig":
        """``base`` (default: all defaults) with the given options; None values are ignored
        (= keep the default), unknown names are an :class:`InputError` listing the fields."""
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {}
        for k, v in options.items():
            k = ALIASES.get(k, k)
            if k not in names:
                raise InputError(f"unknown triangulation option '{k}'; expected one of {', '.join(sorted(names))}")
            if v is not None:
                kw[k] = v
        return dataclasses.replace(base, **kw) if base is not None else cls(**kw)

    def replace(self, **options) -> "TriangulationConfig":
        """A copy with some fields changed (validated again)."""
        return self.from_options(self, **options)

    # ------------------------------------------------------------------ resolution
    @property
    def spec(self):
        """The registry entry of :attr:`method` (:class:`.methods.Method`)."""
        return get_method(self.method)

    @property
    def robust_on(self) -> bool:
        """IRLS on: the given ``robust`` or the method's default, and the method supports it."""
        m = self.spec
        return m.supports_robust and (m.robust_default if self.robust is None else bool(self.robust))

    @property
    def irls(self) -> tuple[int, int]:
        """``(AT steps, HT steps)`` actually run (0, 0 when not robust)."""
        if not self.robust_on:
            return (0, 0)
        return tuple(self.robust_iters) if self.robust_iters is not None else self.spec.irls

    @property
    def row_normalization(self) -> str:
        """The data term's normalisation the method uses (LT: always ``metric``)."""
        return self.spec.normalization or self.normalization

    def to_dict(self) -> dict:
        """Plain JSON-able dict of every field (for provenance)."""
        d = dataclasses.asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
