"""The plausibility part of the prior: joint angles -> occupancy + GMMs, bone statistics.

:class:`PlausibilityAccumulator` is the extra accumulator ``ppp fit-prior`` feeds batch by
batch (``update(joints3d_world, joints3d_canonical)``; poses ``(F, J, 3)`` mm) and whose
``finalize()`` returns the prior-bundle sections (``data_specs/prior.md``)::

    angles/      definition (JSON str: priors.angles.angle_definition), version, joint_names (A,)
    occupancy/<joint>/  occupied (n_theta, n_phi) uint8, counts (n_theta, n_phi) int64,
                        n_samples, bin_deg, closing_radius, dilation_radius, min_count
    gmm/<joint>/        weights (K,), means (K, 3), covariances (K, 3, 3), n_components,
                        bic (n_tried,), border_a, border_quantile, n_samples, features
    bones/       names (B,), median/mad/spread/q01/q99 (B,) mm, n_samples (B,), units

With ``mirror`` (default) the angles of every pose's left/right mirror image (x -> -x, left
and right joints swapped) are learnt too, as the PCA part of the prior does: anatomy is
symmetric, and a subject who happens to use one arm more should not make the other
arm's range look smaller.  Bone statistics use the original poses only.

Memory stays bounded: occupancy counts are histograms; the GMM sees a uniform reservoir
sample (Algorithm R, seeded) of ``gmm_max_samples`` angles per joint and the bone
statistics one of ``bone_reservoir`` frames.

:class:`PlausibilityPrior` is the fitted view used for scoring (``from_bundle``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields

import numpy as np

from ..errors import InputError, NotFittedError
from ..skeleton import Skeleton
from .angles import ANGLES_VERSION, angle_definition, angle_specs, joint_angles
from .bones import BoneStats, bone_lengths
from .gmm import DEFAULT_BORDER_QUANTILE, DEFAULT_MAX_SAMPLES, AngleGMM
from .occupancy import (
    DEFAULT_BIN_DEG,
    DEFAULT_CLOSING_RADIUS,
    DEFAULT_DILATION_RADIUS,
    DEFAULT_MIN_COUNT,
    OccupancyMatrix,
)

SECTIONS = ("angles", "occupancy", "gmm", "bones")


@dataclass
class PlausibilityParams:
    """Every hyper-parameter of the plausibility prior, with its default."""

    bin_deg: float = DEFAULT_BIN_DEG
    closing_radius: int = DEFAULT_CLOSING_RADIUS
    dilation_radius: int = DEFAULT_DILATION_RADIUS
    min_count: int = DEFAULT_MIN_COUNT
    join_poles: bool = True
    mirror: bool = True
    gmm_min_components: int = 1
    gmm_max_components: int = 8
    gmm_max_samples: int = DEFAULT_MAX_SAMPLES
    gmm_border_quantile: float = DEFAULT_BORDER_QUANTILE
    bone_reservoir: int = 200_000
    random_state: int = 0

    @classmethod
    def from_any(cls, params) -> "PlausibilityParams":
        """From ``None``, an instance, or a dict (unknown keys ignored; ``seed`` -> random_state;
        a nested ``plausibility`` dict wins over top-level keys)."""
        if isinstance(params, cls):
            return params
        d = dict(params or {})
        if isinstance(d.get("plausibility"), dict):
            d.update(d["plausibility"])
        if "random_state" not in d and d.get("seed") is not None:
            d["random_state"] = d["seed"]
        names = {f.name: f.type for f in fields(cls)}
        kw = {}
        for k in names:
            if k in d and d[k] is not None:
                kw[k] = d[k]
        p = cls(**kw)
        p.bin_deg, p.gmm_border_quantile = float(p.bin_deg), float(p.gmm_border_quantile)
        p.join_poles, p.mirror = bool(p.join_poles), bool(p.mirror)
        for k in (
            "closing_radius",
            "dilation_radius",
            "min_count",
            "gmm_min_components",
            "gmm_max_components",
            "gmm_max_samples",
            "bone_reservoir",
            "random_state",
        ):
            setattr(p, k, int(getattr(p, k)))
        return p


class Reservoir:
    """Uniform sample of at most ``cap`` rows of width ``shape`` (Algorithm R, vectorised)."""

    def __init__(self, cap: int, shape: tuple, rng: np.random.Generator):
        self.cap, self.rng = int(cap), rng
        self.data = np.empty((self.cap,) + tuple(shape))
        self.seen = 0

    def add(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=float)
        n = len(rows)
        if n == 0:
            return
        filled = min(self.seen, self.cap)
        take = min(self.cap - filled, n)
        if take > 0:
            self.data[filled : filled + take] = rows[:take]
        rest = rows[take:]
        if len(rest):
            idx = self.seen + take + np.arange(len(rest))  # global index of each row
            j = (self.rng.random(len(rest)) * (idx + 1)).astype(np.int64)
            keep = j < self.cap
            self.data[j[keep]] = rest[keep]  # later rows win on collisions, as in the sequential algorithm
        self.seen += n

    def sample(self) -> np.ndarray:
        return self.data[: min(self.seen, self.cap)]


class PlausibilityAccumulator:
    """Streaming fit of occupancy matrices, angle GMMs and bone statistics.

    ``update(joints3d_world (F, J, 3) mm, joints3d_canonical (F, J, 3) mm)``; angles and
    bone lengths are invariant to the canonical transform, so the world poses are used
    (the canonical ones are accepted for the accumulator contract of ``priors.fit``).
    """

    name = "plausibility"

    def __init__(self, skeleton: Skeleton, params=None):
        self.skeleton = skeleton
        self.params = PlausibilityParams.from_any(params)
        p = self.params
        self.specs = angle_specs(skeleton)
        rng = np.random.default_rng(p.random_state)
        self.occupancy = [
            OccupancyMatrix(p.bin_deg, p.closing_radius, p.dilation_radius, p.min_count, p.join_poles)
            for _ in self.specs
        ]
        for o in self.occupancy:
            o._grid()  # validate the parameters now, not after a long pass over the data
        self.angle_samples = [Reservoir(p.gmm_max_samples, (2,), rng) for _ in self.specs]
        self.bone_samples = Reservoir(p.bone_reservoir, (skeleton.n_bones,), rng)
        self.n_frames = 0

    def update(self, joints3d_world: np.ndarray, joints3d_canonical: np.ndarray | None = None) -> None:
        self.absorb(self.prepare(joints3d_world))

    def prepare(self, joints3d_world: np.ndarray) -> tuple:
        """The stateless part of :meth:`update` (a chunk task of ``ppp fit-prior --engine dask``
        runs it where the poses are): ``(angles, bone_lengths, n_frames)`` with the finite angle
        rows ``(N_a, 2)`` per angle joint (mirrored rows after the originals) and the finite
        bone-length rows ``(N_b, B)`` mm.  ``update(X) == absorb(prepare(X))``."""
        X = np.asarray(joints3d_world, dtype=float)
        ang = joint_angles(X, self.skeleton, self.specs)  # (F, A, 2)
        if self.params.mirror:  # mirror augmentation: x -> -x, left <-> right
            M = X[:, self.skeleton.mirror_permutation].copy()
            M[..., 0] *= -1.0
            ang = np.concatenate([ang, joint_angles(M, self.skeleton, self.specs)])
        angles = []
        for i in range(len(self.specs)):
            a = ang[:, i]
            angles.append(a[np.isfinite(a).all(-1)])
        L = bone_lengths(X, self.skeleton)
        return angles, L[np.isfinite(L).all(-1)], len(X)

    def absorb(self, prepared: tuple) -> None:
        """Add what :meth:`prepare` returned (in chunk order: the reservoirs are sequential)."""
        angles, L, n = prepared
        for i, a in enumerate(angles):
            if len(a):
                self.occupancy[i].partial_fit(a)
                self.angle_samples[i].add(a)
        self.bone_samples.add(L)
        self.n_frames += n

    def finalize(self) -> dict[str, dict]:
        p = self.params
        names = [s.name for s in self.specs]
        occ, gmm = {}, {}
        for s, o, r in zip(self.specs, self.occupancy, self.angle_samples):
            if not hasattr(o, "occupied_"):
                raise InputError(f"plausibility prior: joint '{s.name}' has no finite angle in the training poses")
            occ[s.name] = o.to_arrays()
            g = AngleGMM(
                (p.gmm_min_components, p.gmm_max_components), p.random_state, p.gmm_max_samples, p.gmm_border_quantile
            ).fit(r.sample())
            gmm[s.name] = g.to_arrays()
        if self.bone_samples.seen == 0:
            raise InputError("plausibility prior: no training frame with all bones finite")
        bones = BoneStats(self.skeleton.bone_names).fit(self.bone_samples.sample())
        return {
            "angles": {
                "definition": json.dumps(angle_definition(self.skeleton)),
                "version": np.int64(ANGLES_VERSION),
                "joint_names": np.array(names),
                "params": json.dumps(asdict(p)),
                "n_frames": np.int64(self.n_frames),
            },
            "occupancy": occ,
            "gmm": gmm,
            "bones": bones.to_arrays(),
        }


def fit_plausibility(joints3d: np.ndarray, skeleton: Skeleton, params=None, batch: int = 50_000) -> dict[str, dict]:
    """Fit the plausibility sections on poses ``(F, J, 3)`` mm in one call."""
    acc = PlausibilityAccumulator(skeleton, params)
    X = np.asarray(joints3d, dtype=float)
    for i in range(0, len(X), batch):
        acc.update(X[i : i + batch])
    return acc.finalize()


def default_accumulators(skeleton: Skeleton, params=None) -> list:
    """The plausibility accumulator (for ``priors.fit.default_accumulators``)."""
    return [PlausibilityAccumulator(skeleton, params)]


@dataclass
class PlausibilityPrior:
    """Fitted occupancy / GMM / bone statistics, one entry per angle joint (scoring view)."""

    skeleton: Skeleton
    joint_names: tuple[str, ...]
    occupancy: list
    gmm: list
    bones: BoneStats | None
    params: dict
    source: str = "<memory>"

    @classmethod
    def from_sections(cls, sections: dict, skeleton: Skeleton, source: str = "<memory>") -> "PlausibilityPrior":
        for name in ("angles", "occupancy"):
            if name not in sections:
                raise NotFittedError(
                    f"prior {source}: has no '{name}' section (occupancy matrices of the joint angles); "
                    "refit it with a current `ppp fit-prior` or use the shipped default prior"
                )
        ang = sections["angles"]
        ver = int(ang.get("version", -1))
        if ver != ANGLES_VERSION:
            raise InputError(
                f"prior {source}: angles section version {ver}, this toolkit computes version "
                f"{ANGLES_VERSION}; refit the prior"
            )
        want = angle_definition(skeleton)
        got = json.loads(str(ang["definition"]))
        if got != want:
            raise InputError(
                f"prior {source}: its joint-angle definition differs from the skeleton "
                f"'{skeleton.name}' used for scoring; refit the prior"
            )
        names = tuple(s["name"] for s in want["joints"])
        occ, gmm = [], []
        for n in names:
            if n not in sections["occupancy"]:
                raise InputError(f"prior {source}: occupancy section has no joint '{n}'")
            occ.append(OccupancyMatrix.from_arrays(sections["occupancy"][n], where=f"prior {source}: occupancy/{n}"))
            g = sections.get("gmm", {}).get(n)
            gmm.append(AngleGMM.from_arrays(g, where=f"prior {source}: gmm/{n}") if g is not None else None)
        bones = (
            BoneStats.from_arrays(sections["bones"], where=f"prior {source}: bones") if "bones" in sections else None
        )
        params = json.loads(str(ang["params"])) if "params" in ang else {}
        return cls(skeleton, names, occ, gmm, bones, params, source)

    @classmethod
    def from_bundle(cls, bundle) -> "PlausibilityPrior":
        return cls.from_sections(bundle.sections, bundle.skeleton, bundle.path or "<memory>")

    def angles(self, joints3d: np.ndarray) -> np.ndarray:
        """Angles ``(F, A, 2)`` radians of poses ``(F, J, 3)``."""
        return joint_angles(joints3d, self.skeleton)

    def inside(self, angles: np.ndarray) -> np.ndarray:
        """Boolean ``(F, A)``: each joint's angle inside its occupancy (NaN -> False)."""
        a = np.asarray(angles)
        out = np.empty(a.shape[:-1], dtype=bool)
        for i, o in enumerate(self.occupancy):
            out[..., i] = o.contains(a[..., i, :])
        return out

    def log_density(self, angles: np.ndarray) -> np.ndarray:
        """GMM log-density ``(F, A)`` (NaN for joints without a GMM)."""
        a = np.asarray(angles)
        out = np.full(a.shape[:-1], np.nan)
        for i, g in enumerate(self.gmm):
            if g is not None:
                out[..., i] = g.score_samples(a[..., i, :])
        return out

    def identity(self) -> dict:
        return {
            "joints": list(self.joint_names),
            "params": self.params,
            "bin_deg": float(self.occupancy[0].bin_deg) if self.occupancy else None,
        }
