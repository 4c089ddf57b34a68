"""The prior bundle: everything ``ppp fit-prior`` learns, saved as one versioned h5 file.

Layout (see ``data_specs/prior.md``)::

    /                      attrs: format="ppp-prior", format_version, skeleton (JSON),
                                  params (JSON: hops, dims, normalisation, mirror, ...),
                                  lambdas (JSON {hop: λ}), n_train_frames, provenance (JSON)
    /pca/hop{s}/           mean (3K_s,), components (D_s, 3K_s), explained_variance (D_s,),
                           explained_variance_ratio (D_s,), total_variance (), n_samples ()
    /<section>/...         further sections (``angles``, ``bones``, ...) are nested dicts of
                           arrays owned by the module that fits them; the bundle stores
                           them verbatim (groups -> dicts, datasets -> arrays, attrs -> JSON).

Features are in the canonical frame (``priors.canonical``) and in millimetres.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import InputError, NotFittedError
from ..io.atomic import atomic_path, create_h5
from ..skeleton import Skeleton, skeleton_from_json

FORMAT = "ppp-prior"
FORMAT_VERSION = 1
DEFAULT_PRIOR_NAME = "default_prior.h5"


@dataclass
class HopPCA:
    """PCA of hop-``hop`` KCS features ``V_s = C_s Y`` (canonical frame, mm).

    ``mean (3K,)``, ``components (D, 3K)`` orthonormal rows (= ``M_s``),
    ``explained_variance (D,)`` mm², ``explained_variance_ratio (D,)``.
    """

    hop: int
    mean: np.ndarray
    components: np.ndarray
    explained_variance: np.ndarray
    explained_variance_ratio: np.ndarray
    total_variance: float
    n_samples: int
    #: mean variance (mm²) of the discarded directions with non-zero variance (the
    #: probabilistic-PCA noise variance σ² of Tipping & Bishop 1999); set by :meth:`truncated`
    noise_variance: float | None = None

    @property
    def dim(self) -> int:
        return self.components.shape[0]

    def truncated(self, D: int) -> "HopPCA":
        """The leading ``D`` components; ``noise_variance`` = mean of the stored variances
        beyond ``D`` that are above ``1e-9`` of the largest (structural zeros such as the
        root's coordinates in hop 0 or hop 2's parity null space do not count)."""
        if D > self.components.shape[0]:
            raise InputError(f"hop {self.hop}: prior stores {self.components.shape[0]} components, asked for D = {D}")
        ev = np.asarray(self.explained_variance, float)
        rest = ev[D:]
        rest = rest[rest > 1e-9 * (ev.max() if ev.size else 0.0)]
        if rest.size:
            sigma2 = float(rest.mean())
        elif self.noise_variance is not None:
            sigma2 = self.noise_variance
        else:  # every stored direction kept: what the stored total leaves over
            sigma2 = max(0.0, float(self.total_variance - ev.sum())) / max(1, self.mean.shape[0] - ev.size)
        return HopPCA(
            self.hop,
            self.mean,
            self.components[:D],
            self.explained_variance[:D],
            self.explained_variance_ratio[:D],
            self.total_variance,
            self.n_samples,
            sigma2,
        )

    def to_arrays(self) -> dict:
        return {
            "mean": self.mean,
            "components": self.components,
            "explained_variance": self.explained_variance,
            "explained_variance_ratio": self.explained_variance_ratio,
            "total_variance": np.float64(self.total_variance),
            "n_samples": np.int64(self.n_samples),
        }

    @classmethod
    def from_arrays(cls, hop: int, d: dict) -> "HopPCA":
        h = cls(
            hop,
            np.asarray(d["mean"], float),
            np.asarray(d["components"], float),
            np.asarray(d["explained_variance"], float),
            np.asarray(d["explained_variance_ratio"], float),
            float(d["total_variance"]),
            int(d["n_samples"]),
        )
        n = h.mean.shape
        if h.mean.ndim != 1 or h.components.ndim != 2 or h.components.shape[1] != n[0]:
            raise InputError(
                f"hop {hop}: expected mean (3K,) and components (D, 3K); got {h.mean.shape} and {h.components.shape}"
            )
        D = h.components.shape[0]
        for key in ("explained_variance", "explained_variance_ratio"):
            if getattr(h, key).shape != (D,):
                raise InputError(f"hop {hop}: expected {key} of shape ({D},), got {getattr(h, key).shape}")
        for key in ("mean", "components", "explained_variance", "explained_variance_ratio"):
            if not np.all(np.isfinite(getattr(h, key))):
                raise InputError(f"hop {hop}: {key} has NaN or infinite values")
        if not np.isfinite(h.total_variance) or h.total_variance < 0:
            raise InputError(f"hop {hop}: total_variance must be a finite value >= 0, got {h.total_variance}")
        from ..types import WORLD_BOUND_MM

        big = float(np.abs(h.mean).max()) if h.mean.size else 0.0
        if big > WORLD_BOUND_MM:  # features are mm (joints / bones): a fit on corrupt poses
            raise InputError(
                f"hop {hop}: mean has a value of {big:.3g} mm, beyond the physical bound {WORLD_BOUND_MM:g} mm "
                "(was the prior fitted on corrupt poses?)"
            )
        return h


@dataclass
class PriorBundle:
    skeleton: Skeleton
    pca: dict[int, HopPCA] = field(default_factory=dict)
    dims: dict[int, int] = field(default_factory=dict)  # D_s used by default
    lambdas: dict[int, float] = field(default_factory=dict)  # default λ_s (tuned)
    params: dict = field(default_factory=dict)
    sections: dict[str, dict] = field(default_factory=dict)  # 'angles', 'bones', ...
    n_train_frames: int = 0
    provenance: dict = field(default_factory=dict)
    path: str = ""

    @property
    def hops(self) -> list[int]:
        return sorted(self.pca)

    def hop(self, s: int, D: int | None = None) -> HopPCA:
        if s not in self.pca:
            raise InputError(f"prior {self.path or '<memory>'}: no PCA for hop {s}; available hops: {self.hops}")
        h = self.pca[s]
        return h.truncated(D if D is not None else self.dims.get(s, h.dim))

    def section(self, name: str) -> dict:
        if name not in self.sections:
            raise NotFittedError(
                f"prior {self.path or '<memory>'}: has no '{name}' section; refit it with a current `ppp fit-prior`"
            )
        return self.sections[name]

    def identity(self) -> dict:
        """Short identity of the prior for reports: path, sha256 of its content, frames."""
        from ..io.store import file_sha256

        sha = file_sha256(self.path) if self.path and Path(self.path).is_file() else None
        return {
            "path": self.path,
            "sha256": sha,
            "skeleton": self.skeleton.name,
            "hops": self.hops,
            "dims": {str(k): v for k, v in self.dims.items()},
            "n_train_frames": self.n_train_frames,
        }

    # ------------------------------------------------------------------ I/O
    def save(self, path) -> None:
        """Write the bundle as one h5 file (atomic; see the module docstring for the layout).

        Section contents are validated before anything is written: keys are non-empty
        strings without '/', values are dicts (groups), strings, or arrays of numbers,
        bools or strings.
        """
        path = Path(path)
        for name, sec in self.sections.items():
            _check_name(name, "section")
            if name == "pca":
                raise InputError(f"{path}: section name 'pca' is reserved for the hop PCAs")
            if not isinstance(sec, dict):
                raise InputError(f"{path}: section '{name}': expected a dict of arrays, got {type(sec).__name__}")
            _check_tree(sec, name)
        for s_, h in self.pca.items():
            if not isinstance(s_, (int, np.integer)) or s_ < 0:
                raise InputError(f"{path}: pca: hop keys must be integers >= 0, got {s_!r}")
        with atomic_path(path, suffix=".h5") as tmp:
            with create_h5(tmp) as f:
                f.attrs["format"] = FORMAT
                f.attrs["format_version"] = FORMAT_VERSION
                f.attrs["skeleton"] = self.skeleton.to_json()
                f.attrs["params"] = json.dumps(self.params, default=_jd)
                f.attrs["dims"] = json.dumps({str(k): int(v) for k, v in self.dims.items()})
                f.attrs["lambdas"] = json.dumps({str(k): float(v) for k, v in self.lambdas.items()})
                f.attrs["n_train_frames"] = int(self.n_train_frames)
                f.attrs["provenance"] = json.dumps(self.provenance, default=_jd)
                g = f.create_group("pca")
                for s_, h in self.pca.items():
                    _write_group(g.create_group(f"hop{int(s_)}"), h.to_arrays())
                for name, sec in self.sections.items():
                    _write_group(f.create_group(name), sec)
        self.path = str(path)


def _jd(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, frozenset)):
        return sorted(o, key=str)
    return str(o)


def _check_name(k, what: str) -> None:
    if not isinstance(k, str) or not k or "/" in k or k in (".", ".."):
        raise InputError(f"prior bundle: {what} name {k!r}: names must be non-empty strings without '/'")


def _check_tree(d: dict, where_: str) -> None:
    for k, v in d.items():
        _check_name(k, f"key in '{where_}'")
        w = f"{where_}/{k}"
        if isinstance(v, dict):
            _check_tree(v, w)
        elif isinstance(v, str):
            continue
        else:
            if v is None:
                raise InputError(f"prior bundle: '{w}': None cannot be stored; omit the key")
            try:
                a = np.asarray(v)
            except ValueError as e:
                raise InputError(f"prior bundle: '{w}': cannot store value as an array ({e})") from None
            if a.dtype.kind == "O" and not all(isinstance(x, str) for x in a.ravel()):
                raise InputError(f"prior bundle: '{w}': cannot store an object array; use numbers, bools or strings")
            if a.dtype.kind not in "biufUSO":
                raise InputError(f"prior bundle: '{w}': unsupported dtype {a.dtype}")


def _write_group(g, d: dict) -> None:
    import h5py

    for k, v in d.items():
        if isinstance(v, dict):
            _write_group(g.create_group(k), v)
        elif isinstance(v, str):
            g.create_dataset(k, data=v, dtype=h5py.string_dtype("utf-8"))
        else:
            a = np.asarray(v)
            if a.dtype.kind == "O":
                a = a.astype(str)
            if a.dtype.kind == "U":
                g.create_dataset(k, data=np.char.encode(a, "utf-8"), dtype=h5py.string_dtype("utf-8"))
            else:
                g.create_dataset(k, data=a)


def _read_group(g) -> dict:
    """Inverse of :func:`_write_group`: groups -> dicts, string datasets -> ``str`` (0-d) or
    ``str`` arrays, numeric datasets -> numpy arrays (0-d ones as numpy scalars)."""
    import h5py

    from ..io.store import read_h5_dataset

    out = {}
    for k, v in g.items():
        if isinstance(v, h5py.Group):
            out[k] = _read_group(v)
        else:
            a = read_h5_dataset(v, v.file.filename, v.name.lstrip("/"))
            if isinstance(a, bytes):
                a = a.decode("utf-8")
            elif isinstance(a, np.ndarray) and a.dtype.kind in ("O", "S"):
                a = np.array([x.decode() if isinstance(x, bytes) else str(x) for x in a.ravel()], dtype=str).reshape(
                    a.shape
                )
            out[k] = a
    return out


def _attr_int(f, key, path) -> int:
    raw = f.attrs.get(key, 0)
    try:
        return int(raw)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{path}: attribute '{key}' is {raw!r}, expected an integer") from None


def _attr_json(f, key, default, path):
    raw = f.attrs.get(key)
    if raw is None:
        return default
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8")
    try:
        return json.loads(str(raw))
    except json.JSONDecodeError:
        raise InputError(f"{path}: attribute '{key}' is not valid JSON") from None


def load_prior(path=None) -> PriorBundle:
    """Load a prior bundle; ``None`` loads the default prior shipped in the package."""
    import h5py

    if path is None:
        ref = resources.files("ppp_toolkit").joinpath(f"data/{DEFAULT_PRIOR_NAME}")
        if not ref.is_file():
            raise InputError(
                "the default prior is not installed; build it with scripts/build_default_prior.sh or pass --prior"
            )
        path = Path(str(ref))
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such prior file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise InputError(f"{path}: not a ppp prior bundle (cannot open it as HDF5: {e})") from None
    with f:
        try:
            return _read_bundle(f, path)
        except InputError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError, TypeError, AttributeError) as e:
            # a corrupt file h5py opened: a damaged dataset, group or attribute deeper in it
            msg = " ".join(str(e).split())
            raise InputError(f"{path}: not a readable ppp prior bundle ({type(e).__name__}: {msg})") from None


def _read_bundle(f, path: Path) -> PriorBundle:
    """The body of :func:`load_prior` on an open h5py file (errors become InputError there)."""
    import h5py

    fmt = f.attrs.get("format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode("utf-8", "replace")
    if fmt != FORMAT:
        raise InputError(
            f"{path}: not a ppp prior bundle (attribute 'format' is {fmt!r}, expected '{FORMAT}'); "
            "make one with `ppp fit-prior`"
        )
    if "format_version" not in f.attrs:
        raise InputError(f"{path}: prior bundle has no 'format_version' attribute")
    try:
        ver = int(f.attrs["format_version"])
    except (TypeError, ValueError):
        raise InputError(
            f"{path}: attribute 'format_version' is {f.attrs['format_version']!r}, expected an integer"
        ) from None
    if ver > FORMAT_VERSION:
        raise InputError(
            f"{path}: prior format version {ver} is newer than this toolkit understands "
            f"(up to {FORMAT_VERSION}); upgrade ppp_toolkit"
        )
    if ver < 1:
        raise InputError(f"{path}: prior format version {ver} is not valid (expected 1..{FORMAT_VERSION})")
    if "skeleton" not in f.attrs:
        raise InputError(f"{path}: prior bundle has no 'skeleton' attribute")
    sk_json = f.attrs["skeleton"]
    if isinstance(sk_json, bytes):
        sk_json = sk_json.decode("utf-8")
    sk = skeleton_from_json(str(sk_json), source=f"{path}: attribute 'skeleton'")
    pca = {}
    if "pca" in f:
        for name, g in f["pca"].items():
            try:
                s = int(name.removeprefix("hop"))
                pca[s] = HopPCA.from_arrays(s, _read_group(g))
            except InputError as e:
                raise InputError(f"{path}: group 'pca/{name}': {e}") from None
            except (KeyError, ValueError, TypeError) as e:
                raise InputError(f"{path}: group 'pca/{name}': not a hop PCA ({type(e).__name__}: {e})") from None
    sections = {k: _read_group(v) for k, v in f.items() if k != "pca" and isinstance(v, h5py.Group)}
    try:
        dims = {int(k): int(v) for k, v in _attr_json(f, "dims", {}, path).items()}
        lambdas = {int(k): float(v) for k, v in _attr_json(f, "lambdas", {}, path).items()}
    except (ValueError, TypeError, AttributeError) as e:
        raise InputError(f"{path}: attributes 'dims' / 'lambdas': expected {{hop: value}} ({e})") from None
    return PriorBundle(
        skeleton=sk,
        pca=pca,
        dims=dims,
        lambdas=lambdas,
        params=_attr_json(f, "params", {}, path),
        sections=sections,
        n_train_frames=_attr_int(f, "n_train_frames", path),
        provenance=_attr_json(f, "provenance", {}, path),
        path=str(path),
    )
