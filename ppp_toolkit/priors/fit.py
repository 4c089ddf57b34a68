"""Fit a prior bundle from 3D poses, streaming over the input in chunks.

``fit_prior`` reads poses chunk by chunk (``chunk_size`` frames), normalises each frame
into the canonical body frame (:mod:`ppp_toolkit.priors.canonical`: root-relative, yaw
about ``up`` removed), optionally adds its left/right mirror image, and updates

- one :class:`~ppp_toolkit.priors.pca.MomentAccumulator` per hop (the PCA/KCS part), and
- the *extra accumulators*: objects with ``update(joints3d_world (F, J, 3) mm,
  joints3d_canonical (F, J, 3) mm)`` and ``finalize() -> dict[str, dict]`` whose sections
  are merged into ``PriorBundle.sections``.  They receive the valid original frames only
  (not the mirrored copies) unless they set ``wants_mirrored = True``, in which case the
  mirrored frames follow in the same call (world copies = the mirrored canonical pose
  rotated back and re-rooted, so world and canonical rows correspond).

Memory is bounded by the chunk size and ``O((3K)^2)`` per hop, whatever the frame count.

Mirror augmentation (default on): in the canonical frame ``x -> -x`` then every
left/right pair is swapped (``skeleton.mirror_permutation``) -- the pose a mirror shows,
still facing +y.  It doubles the samples of the PCA.  Frames with any NaN joint, or whose
body frame is undefined, are dropped and counted.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import DataError, InputError
from ..skeleton import Skeleton, load_skeleton
from ..types import Poses, check_world_bound
from .bundle import FORMAT_VERSION, PriorBundle
from .canonical import to_canonical
from .pca import MomentAccumulator, centred_sums, feature_size, hop_features, pca_from_moments

DEFAULT_HOPS = (0, 1, 2)
#: Default D_s of a fitted prior: the fewest components that explain at least this share of
#: the hop's variance.  These are the shares at which D = 25 / 20 / 8 were tuned on subject
#: 03 for the shipped prior (99.68 / 96.75 / 87.76 % there; the thresholds sit between D - 1
#: and D), so refitting the shipped training data gives the shipped D, and a prior fitted on
#: other data (another skeleton, more or fewer joints, other motions) keeps the same amount
#: of detail rather than the same count.  Other hops: 95 %.
DEFAULT_EXPLAINED = {0: 0.9965, 1: 0.965, 2: 0.87}
DEFAULT_EXPLAINED_OTHER = 0.95
#: Default λ_s: tuned on subject 03 (scripts/build_default_prior.sh) for the normalised-DLT
#: holistic solver.  λ is dimensionless (data term and prior both in mm² at the subject,
#: confidences normalised: TriangulationConfig.confidence_reference), so the same
#: values serve any prior of human poses in mm; hop 1 is off (it adds nothing once hops 0 and
#: 2 are on: reports/bench_tables.md, table 3).  Other hops: 0.03.
DEFAULT_LAMBDAS = {0: 0.3, 1: 0.0, 2: 0.03}
DEFAULT_LAMBDA_OTHER = 0.03
DEFAULT_CHUNK = 8192

CANONICAL_FRAME_TEXT = (
    "root-relative (root joint at the origin), yaw about 'up' removed: z = up, "
    "x = left->right (sum of right-left hip and shoulder vectors projected on the ground), "
    "y = z cross x = forward; millimetres"
)
FEATURE_TEXT = "V_s = kron(C_s, I3) @ vec(Y), vec flattens (J, 3) row-major to [x0, y0, z0, x1, ...]"


def default_accumulators(skeleton: Skeleton, params: dict) -> list:
    """The extra accumulators every ``ppp fit-prior`` run fits (occupancy, GMMs, bones, ...).

    :class:`~ppp_toolkit.priors.plausibility.PlausibilityAccumulator`: joint angles ->
    occupancy matrices and GMMs, bone-length statistics (sections ``angles``,
    ``occupancy``, ``gmm``, ``bones``).  It honours ``params['mirror']`` and the keys of
    :class:`~ppp_toolkit.priors.plausibility.PlausibilityParams` (defaults otherwise).
    """
    from .plausibility import PlausibilityAccumulator

    return [PlausibilityAccumulator(skeleton, params)]


def up_vector(up) -> np.ndarray:
    from ..up import parse_up

    v = parse_up(up, "up")
    if v is None:
        raise InputError("up: 'auto' is not supported by fit-prior; give x, y, z, -x, -y, -z or a vector")
    return v


def iter_chunks(sources: Iterable, skeleton: Skeleton, chunk_size: int = DEFAULT_CHUNK):
    """Yield ``(F, J, 3)`` float64 chunks (mm) from Poses objects or arrays of poses."""
    for i, src in enumerate(sources):
        if isinstance(src, Poses):
            if not src.skeleton.same_as(skeleton):
                raise InputError(
                    f"poses #{i + 1}: skeleton '{src.skeleton.name}' ({src.skeleton.n_joints} joints) differs from "
                    f"the prior's skeleton '{skeleton.name}' ({skeleton.n_joints} joints)"
                )
            X = src.joints3d
        else:
            X = np.asarray(src, dtype=float)
        if X.ndim != 3 or X.shape[1:] != (skeleton.n_joints, 3):
            raise InputError(f"poses #{i + 1}: expected joints3d (F, {skeleton.n_joints}, 3) mm, got {X.shape}")
        # a 1e30 joint would swamp every moment ("explained 100 %"): invalid data, refused
        check_world_bound(f"poses #{i + 1}", "joints3d", X, skeleton.joint_names)
        for a in range(0, len(X), chunk_size):
            yield np.asarray(X[a : a + chunk_size], dtype=np.float64)


def mirror_canonical(Y: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Left/right mirror of canonical poses ``(F, J, 3)``: ``x -> -x``, swap left/right joints."""
    M = Y[:, skeleton.mirror_permutation].copy()
    M[..., 0] *= -1.0
    return M


def default_dims(pca: dict) -> dict:
    """``{hop: D}``: the fewest components explaining :data:`DEFAULT_EXPLAINED` of each hop's variance."""
    out = {}
    for h, p in pca.items():
        share = DEFAULT_EXPLAINED.get(h, DEFAULT_EXPLAINED_OTHER)
        cum = np.cumsum(np.asarray(p.explained_variance_ratio, float))
        out[h] = int(min(len(cum), np.searchsorted(cum, share - 1e-12) + 1)) if len(cum) else 0
    return out


def validate_hop_params(hops, dims, lambdas, skeleton):
    hops = [int(h) for h in hops]
    if not hops:
        raise InputError("hops: give at least one hop, e.g. 0,1,2")
    if len(set(hops)) != len(hops):
        raise InputError(f"hops: each hop at most once, got {hops}")
    for h in hops:
        if h < 0:
            raise InputError(f"hops: must be >= 0, got {h}")
        skeleton.C(h)  # raises for a hop with no pairs
    sizes = {h: feature_size(skeleton, h) for h in hops}

    def per_hop(vals, name, default):
        if vals is None:
            return {h: default(h) for h in hops}
        if isinstance(vals, dict):
            vals = [vals[h] if h in vals else None for h in hops]
            if None in vals:
                raise InputError(f"{name}: missing a value for some of hops {hops}")
        vals = list(vals)
        if len(vals) != len(hops):
            raise InputError(f"{name}: {len(vals)} value(s) given for {len(hops)} hop(s) {hops}; give one per hop")
        return dict(zip(hops, vals))

    if dims is None:  # chosen from the explained variance once fitted (default_dims)
        d = {}
    else:
        d = per_hop(dims, "dims", None)
    for h, D in d.items():
        if int(D) != D or D < 1:
            raise InputError(f"dims: hop {h}: expected a positive integer, got {D}")
        if D > sizes[h]:
            raise InputError(
                f"dims: hop {h}: D = {int(D)} exceeds the feature size 3K = {sizes[h]} of skeleton '{skeleton.name}'"
            )
    lam = per_hop(lambdas, "lambdas", lambda h: DEFAULT_LAMBDAS.get(h, DEFAULT_LAMBDA_OTHER))
    for h, v in lam.items():
        if not np.isfinite(v) or v < 0:
            raise InputError(f"lambdas: hop {h}: expected a finite value >= 0, got {v}")
    return hops, {h: int(v) for h, v in d.items()}, {h: float(v) for h, v in lam.items()}, sizes


def fit_params(sk: Skeleton, hops, dims, lambdas, mirror: bool, up, chunk_size: int):
    """Validate the options of a fit (before any data is read) -> ``(params, hops, dims,
    lambdas, sizes, up (3,))``; ``params`` is the bundle's ``params`` record."""
    hops, dims, lams, sizes = validate_hop_params(hops, dims, lambdas, sk)
    up_v = up_vector(up)
    if chunk_size < 1:
        raise InputError(f"chunk_size: expected >= 1, got {chunk_size}")
    params = {
        "hops": hops,
        "up": up_v.tolist(),
        "canonical_frame": CANONICAL_FRAME_TEXT,
        "rooting": f"root-relative: joint '{sk.joint_names[sk.root]}' at the origin",
        "features": FEATURE_TEXT,
        "units": "mm",
        "mirror": bool(mirror),
        "mirror_text": "x -> -x in the canonical frame, then left/right joints swapped (skeleton.mirror_permutation)",
        "covariance_ddof": 1,
        "chunk_size": int(chunk_size),
        "feature_sizes": {str(h): sizes[h] for h in hops},
        "format_version": FORMAT_VERSION,
    }
    return params, hops, dims, lams, sizes, up_v


def fit_prior(
    sources: Iterable,
    skeleton: Skeleton | str = "h36m17",
    hops=DEFAULT_HOPS,
    dims=None,
    lambdas=None,
    mirror: bool = True,
    up="z",
    extra_accumulators: list | None = None,
    chunk_size: int = DEFAULT_CHUNK,
    progress: Callable[[int], None] | None = None,
    provenance: dict | None = None,
) -> PriorBundle:
    """Fit the PCA/KCS prior (and any extra accumulators) from poses.

    Args:
        sources: iterable of :class:`~ppp_toolkit.types.Poses` or arrays ``(F, J, 3)`` mm
            (a generator is fine: it is consumed once, chunk by chunk).
        skeleton: the prior's skeleton (name or object); every source must use it.
        hops: KCS hops to fit, e.g. ``(0, 1, 2)``.
        dims: default number of components ``D_s`` per hop (list aligned with ``hops`` or
            ``{hop: D}``); None = the fewest explaining :data:`DEFAULT_EXPLAINED` of each
            hop's variance (:func:`default_dims`); all ``3K_s`` components are stored regardless.
        lambdas: default HT weights ``λ_s`` per hop (list or dict); None =
            :data:`DEFAULT_LAMBDAS` (the values tuned for the shipped prior).
        mirror: add the left/right mirror image of every frame.
        up: world up of the poses (``'z'``, ``'-y'``, a 3-vector).
        extra_accumulators: objects with ``update(world, canonical)`` / ``finalize()``;
            None -> :func:`default_accumulators`; ``[]`` -> none.
        chunk_size: frames per chunk.
        progress: called with the number of frames processed after each chunk.
        provenance: stored as the bundle's provenance.

    Returns:
        :class:`~ppp_toolkit.priors.bundle.PriorBundle` with ``pca[s]`` (all components),
        ``dims``, ``lambdas``, ``params`` (normalisation convention), ``n_train_frames``
        (valid input frames, before mirroring).
    """
    sk = load_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    params, hops, dims, lams, sizes, up_v = fit_params(sk, hops, dims, lambdas, mirror, up, chunk_size)
    extras = default_accumulators(sk, params) if extra_accumulators is None else list(extra_accumulators)
    fit = _Fit(sk, up_v, hops, sizes, bool(mirror), extras)
    for X in iter_chunks(sources, sk, chunk_size):
        fit.absorb(chunk_part(X, fit.plan()))
        if progress is not None:
            progress(fit.n_in)
    return fit.finish(params, dims, lams, provenance)


# --------------------------------------------------------------------------- chunk tasks
@dataclass(frozen=True)
class ChunkPlan:
    """What a chunk task needs (small, picklable): the skeleton, ``up (3,)``, the hops, the
    mirror flag, the shifts of the moment sums per hop (None until the first chunk with a valid
    frame fixed them: the sums of every later chunk are taken about the same shift, so adding
    them in chunk order gives bit for bit the sequential result) and ``extras``: the params of
    :func:`default_accumulators`, whose stateless part (``prepare(X)``) then runs in the task
    (``None``: the caller feeds its accumulators the chunk itself)."""

    skeleton: Skeleton
    up: tuple
    hops: tuple
    mirror: bool
    shifts: dict | None = None
    extras: dict | None = None


def chunk_part(X: np.ndarray, plan: ChunkPlan) -> dict:
    """The moment sums of one chunk of poses ``X (F, J, 3)`` mm (what a task returns):
    ``{"n_in", "n_valid", "shifts" {hop: (3K,)}, "sums" {hop: [(n, s1 (3K,), s2 (3K, 3K)), ...]}
    (the original frames, then the mirrored ones), "extras" [prepared, ...] | None}`` — a few
    kB of sums, plus the extras' prepared rows (the plausibility accumulator's finite angles
    and bone lengths: ~420 bytes a frame), or, in an in-process fit (``plan.extras`` None),
    ``"frames"``: the valid ``(X, Y, R, Ym)`` for the caller's accumulators.  The
    BLAS of ``Z^T Z`` runs on one thread here (same numbers as more threads; on a busy
    2-core machine two threads made it ~100x slower)."""
    from threadpoolctl import threadpool_limits

    sk = plan.skeleton
    X = np.asarray(X, dtype=np.float64)
    n_in = len(X)
    Y, R = to_canonical(X, sk, np.asarray(plan.up, dtype=float))
    ok = np.isfinite(X).all(axis=(1, 2)) & np.isfinite(R).all(axis=(1, 2))
    if not ok.all():
        X, Y, R = X[ok], Y[ok], R[ok]
    part: dict = {"n_in": n_in, "n_valid": len(X), "shifts": plan.shifts, "sums": {}, "extras": None}
    if not len(X):
        return part
    Ym = mirror_canonical(Y, sk) if plan.mirror else None
    shifts = dict(plan.shifts) if plan.shifts is not None else {}
    with threadpool_limits(limits=1, user_api="blas"):
        for h in plan.hops:
            f = hop_features(Y, sk, h)
            if h not in shifts:
                shifts[h] = f.mean(0)  # as MomentAccumulator.update does on its first chunk
            sums = [centred_sums(f, shifts[h])]
            if Ym is not None:
                sums.append(centred_sums(hop_features(Ym, sk, h), shifts[h]))
            part["sums"][h] = sums
    part["shifts"] = shifts
    if plan.extras is not None:
        part["extras"] = [acc.prepare(X) for acc in _preparers(sk, plan.extras)]
    else:  # an in-process fit feeds its extra accumulators itself (any accumulator, not only prepare/absorb ones)
        part["frames"] = (X, Y, R, Ym)
    return part


_PREPARERS: dict = {}


def _preparers(sk: Skeleton, params: dict) -> list:
    """:func:`default_accumulators` for the ``prepare`` step of chunk tasks (one set per worker
    process and parameters: their reservoirs are never filled there)."""
    import json

    key = (sk.to_json(), json.dumps(params, sort_keys=True, default=str))
    if key not in _PREPARERS:
        _PREPARERS.clear()
        _PREPARERS[key] = default_accumulators(sk, params)
    return _PREPARERS[key]


class _Fit:
    """The client side of a fit: the moment accumulators and the extra accumulators, fed the
    chunk parts in chunk order; ``finish`` builds the bundle."""

    def __init__(self, sk: Skeleton, up_v: np.ndarray, hops, sizes, mirror: bool, extras: list):
        self.sk, self.up, self.hops, self.mirror, self.extras = sk, up_v, list(hops), mirror, extras
        self.accs = {h: MomentAccumulator(sizes[h]) for h in self.hops}
        self.n_in = self.n_valid = 0

    @property
    def shifts(self) -> dict | None:
        s = {h: a.shift for h, a in self.accs.items() if a.shift is not None}
        return s if len(s) == len(self.accs) else None

    def plan(self, extras_params: dict | None = None) -> ChunkPlan:
        """The plan of the next chunk tasks; ``extras_params``: the extra accumulators are the
        :func:`default_accumulators` of these params, prepared in the tasks."""
        up = tuple(float(v) for v in self.up)
        return ChunkPlan(self.sk, up, tuple(self.hops), self.mirror, self.shifts, extras_params)

    def absorb(self, part: dict) -> None:
        """Add a chunk's part (in chunk order): its moment sums, and the extra accumulators'
        prepared values (``absorb``) or, in an in-process fit, its frames (``update``)."""
        self.n_in += part["n_in"]
        self.n_valid += part["n_valid"]
        if not part["n_valid"]:
            return
        for h in self.hops:
            for n, s1, s2 in part["sums"][h]:
                self.accs[h].add_sums(part["shifts"][h], n, s1, s2)
        if part["extras"] is not None:
            for acc, prepared in zip(self.extras, part["extras"]):
                acc.absorb(prepared)
            return
        if not self.extras:
            return
        X, Y, R, Ym = part["frames"]
        sk = self.sk
        for acc in self.extras:
            if self.mirror and getattr(acc, "wants_mirrored", False):
                root = X[:, sk.root : sk.root + 1]
                Xm = np.einsum("fji,fkj->fki", R, Ym) + root  # R^T @ canonical + root
                acc.update(np.concatenate([X, Xm]), np.concatenate([Y, Ym]))
            else:
                acc.update(X, Y)

    def finish(self, params: dict, dims, lams, provenance) -> PriorBundle:
        hops, n_in, n_valid = self.hops, self.n_in, self.n_valid
        if n_valid == 0:
            raise DataError(
                f"no usable training frames ({n_in} frame(s) read, all empty or with NaN joints / undefined body frame)"
            )
        params["n_input_frames"] = int(n_in)
        params["n_dropped_frames"] = int(n_in - n_valid)
        pca = {h: pca_from_moments(self.accs[h], h) for h in hops}
        if not dims:
            dims = default_dims(pca)
            params["dims_rule"] = {
                str(h): f"fewest components explaining >= {100 * DEFAULT_EXPLAINED.get(h, DEFAULT_EXPLAINED_OTHER):g} %"
                for h in hops
            }
        sections: dict[str, dict] = {}
        for acc in self.extras:
            for name, sec in acc.finalize().items():
                if name == "pca" or name in sections:
                    raise InputError(
                        f"extra accumulator {type(acc).__name__}: section '{name}' is reserved or already taken"
                    )
                sections[name] = sec
        return PriorBundle(
            skeleton=self.sk,
            pca=pca,
            dims=dims,
            lambdas=lams,
            params=params,
            sections=sections,
            n_train_frames=int(n_valid),
            provenance=provenance or {},
        )
