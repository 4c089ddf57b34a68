"""Held-out-camera reprojection: a ground-truth-free accuracy estimate for real recordings.

For every camera ``v`` of the rig, triangulate with ``v`` held out (the other ``V - 1``
cameras, through the public :func:`ppp_toolkit.triangulation.triangulate`), project the 3D
joints into ``v`` with its lens distortion and measure the distance in pixels to ``v``'s
own 2D detection.  Camera ``v`` took no part in the triangulation, so the error measures
how well a method predicts an independent view -- the closest a recording without ground
truth gets to an accuracy number.  It needs ``V >= 3`` (two cameras left).

Method specs (``methods=``): ``NAME[:VARIANT]`` with ``NAME`` one of ``lt``, ``at``,
``ht`` and ``VARIANT`` ``robust`` (Cauchy IRLS view down-weighting) or ``plain``; without
a variant the method runs with :func:`triangulate`'s default (AT plain, HT robust).  The
canonical label drops a variant equal to the default: ``at``, ``at:robust``, ``ht``,
``ht:plain``, ``lt`` (LT has no robust variant).

Which points count: a (held-out camera ``v``, frame ``f``, joint ``j``) is evaluated for a
method when ``v``'s detection is finite with confidence ``> 0`` and ``>= min_confidence``,
and the method's held-out 3D joint is finite and in front of ``v``.  HT joints filled from
the prior (fewer than ``min_views`` of the remaining cameras) are finite and evaluated;
they are counted separately (``filled``).  Because the methods can evaluate different point
sets, :meth:`HeldOutResult.common` also gives every method's error on the points that all
of them evaluated, and :meth:`HeldOutResult.best` ranks on those.

Shapes: ``V`` held-out cameras (all cameras of the rig, in rig order), ``F`` frames,
``J`` joints; errors in (distorted) image pixels.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import DataError, InputError
from .triangulation.methods import get_method as _get_method
from .triangulation.methods import method_names as _method_names
from .types import Predictions

#: triangulation methods a spec may name (the method registry), and the variants of each
SPEC_NAMES = _method_names()
SPEC_VARIANTS = ("robust", "plain")
DEFAULT_METHODS = ("at", "ht")
#: keyword arguments of triangulate() that the method spec sets (not allowed in **kwargs)
_SPEC_KEYS = ("method", "robust")


@dataclass(frozen=True)
class MethodSpec:
    """One parsed method spec: ``name`` (lt/at/ht), ``robust`` (True/False, or None =
    triangulate's default for the method) and the canonical ``label``."""

    name: str
    robust: bool | None
    label: str


def _default_robust(name: str) -> bool:
    from .triangulation import get_method

    m = get_method(name)
    return m.supports_robust and m.robust_default


def parse_method_spec(spec: str) -> MethodSpec:
    """Parse ``"at"``, ``"at:robust"``, ``"ht"``, ``"ht:plain"``, ``"lt"`` (see module doc).

    Raises:
        InputError: unknown name or variant, or ``lt:robust``.
    """
    s = str(spec).strip().lower()
    name, sep, variant = s.partition(":")
    if name not in SPEC_NAMES or (sep and variant not in SPEC_VARIANTS):
        raise InputError(
            f"methods: expected NAME[:robust|:plain] with NAME one of {', '.join(SPEC_NAMES)} "
            f"(e.g. at, at:robust, ht, ht:plain), got '{spec}'"
        )
    robust = None if not sep else variant == "robust"
    if robust and not _get_method(name).supports_robust:
        raise InputError(
            f"methods: '{spec}': {name} has no robust variant (it ignores confidences and weights); use at:robust"
        )
    default = _default_robust(name)
    eff = default if robust is None else robust
    label = name if eff == default else f"{name}:{'robust' if eff else 'plain'}"
    return MethodSpec(name, None if name == "lt" else eff, label)


def parse_method_specs(specs) -> list[MethodSpec]:
    """Parse several specs (a string or a sequence); refuses duplicates after canonicalisation."""
    if isinstance(specs, (str, MethodSpec)):
        specs = [specs]
    out, seen = [], {}
    for s in specs:
        m = s if isinstance(s, MethodSpec) else parse_method_spec(s)
        if m.label in seen:
            raise InputError(
                f"methods: '{s}' is the same method as '{seen[m.label]}' ({m.label}); give each method once"
            )
        seen[m.label] = s
        out.append(m)
    if not out:
        raise InputError("methods: give at least one method (e.g. at, ht)")
    return out


def _stats(err: np.ndarray, axis) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n``, ``mean``, ``median`` of the finite entries of ``err`` over ``axis`` (NaN when n = 0)."""
    ok = np.isfinite(err)
    n = ok.sum(axis=axis)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(err, axis=axis)
        median = np.nanmedian(err, axis=axis)
    return n, mean, median


def _num(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _row(key: str, name: str, n, mean, median, filled=None) -> dict:
    r = {key: name, "n": int(n), "mean_px": _num(mean), "median_px": _num(median)}
    if filled is not None:
        r["filled"] = int(filled)
    return r


@dataclass
class HeldOutResult:
    """Output of :func:`held_out_reprojection`.

    Attributes:
        methods: the method labels, in the order asked (e.g. ``["at", "ht"]``).
        specs: ``{label: MethodSpec}``.
        camera_names: ``(V,)`` names of the held-out cameras (rig order).
        joint_names: ``(J,)``.
        errors: ``{label: (V, F, J)}`` float px: distance between camera ``v``'s detection
            and the projection (with ``v``'s distortion) of the joint triangulated without
            ``v``; NaN where the point is not evaluated (no usable detection, or a NaN /
            behind-the-camera held-out joint).
        filled: ``{label: (V, F, J)}`` bool, the held-out joint was filled from the prior
            (HT only).
        nan: ``{label: (V, F, J)}`` bool, the held-out triangulation gave NaN.
        detected: ``(V, F, J)`` bool, camera ``v`` has a usable detection (finite,
            confidence ``> 0`` and ``>= min_confidence``).
        params: ``min_confidence``, the triangulate keyword arguments, and per method the
            ``params`` triangulate reported (``{"methods": {label: {...}}}``).
        seconds: ``{label: seconds}`` spent triangulating the ``V`` held-out problems.
    """

    methods: list
    specs: dict
    camera_names: list
    joint_names: list
    errors: dict
    filled: dict
    nan: dict
    detected: np.ndarray
    params: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(V, F, J)``."""
        return tuple(self.detected.shape)

    # ------------------------------------------------------------------ tables
    def overall(self) -> dict:
        """``{label: {"n", "mean_px", "median_px", "filled"}}`` over every evaluated point."""
        out = {}
        for m in self.methods:
            e = self.errors[m]
            n, mean, med = _stats(e.reshape(-1), axis=0)
            fl = int((self.filled[m] & np.isfinite(e)).sum())
            out[m] = {"n": int(n), "mean_px": _num(mean), "median_px": _num(med), "filled": fl}
        return out

    def per_camera(self) -> dict:
        """``{label: [{"camera", "n", "mean_px", "median_px", "filled"} per held-out camera]}``."""
        V, F, J = self.shape
        out = {}
        for m in self.methods:
            e = self.errors[m].reshape(V, F * J)
            n, mean, med = _stats(e, axis=1)
            fl = (self.filled[m] & np.isfinite(self.errors[m])).reshape(V, -1).sum(1)
            out[m] = [_row("camera", c, n[v], mean[v], med[v], fl[v]) for v, c in enumerate(self.camera_names)]
        return out

    def per_joint(self) -> dict:
        """``{label: [{"joint", "n", "mean_px", "median_px", "filled"} per joint]}``, pooled
        over the held-out cameras and frames."""
        V, F, J = self.shape
        out = {}
        for m in self.methods:
            e = self.errors[m].reshape(V * F, J)
            n, mean, med = _stats(e, axis=0)
            fl = (self.filled[m] & np.isfinite(self.errors[m])).reshape(-1, J).sum(0)
            out[m] = [_row("joint", j, n[k], mean[k], med[k], fl[k]) for k, j in enumerate(self.joint_names)]
        return out

    def common_mask(self) -> np.ndarray:
        """``(V, F, J)`` bool: points evaluated by every method."""
        ok = np.ones(self.shape, bool)
        for m in self.methods:
            ok &= np.isfinite(self.errors[m])
        return ok

    def common(self) -> dict:
        """Every method on the points that all methods evaluated: ``{"n", "per_camera":
        {camera: {label: {"mean_px", "median_px"}}}, "overall": {label: {...}}}``."""
        V, F, J = self.shape
        ok = self.common_mask()
        n_cam = ok.reshape(V, -1).sum(1)
        per_cam = {c: {"n": int(n_cam[v])} for v, c in enumerate(self.camera_names)}
        overall = {}
        for m in self.methods:
            e = np.where(ok, self.errors[m], np.nan)
            _, mean, med = _stats(e.reshape(V, -1), axis=1)
            for v, c in enumerate(self.camera_names):
                per_cam[c][m] = {"mean_px": _num(mean[v]), "median_px": _num(med[v])}
            _, mean, med = _stats(e.reshape(-1), axis=0)
            overall[m] = {"mean_px": _num(mean), "median_px": _num(med)}
        return {"n": int(ok.sum()), "per_camera": per_cam, "overall": overall}

    def best(self) -> dict:
        """The method with the lowest mean error on the common points (``common()``);
        falls back to each method's own points when no point is common.

        Returns ``{"method", "mean_px", "median_px", "basis"}`` (``basis`` = ``"common"`` or
        ``"own"``), or ``{"method": None, ...}`` when no method evaluated any point."""
        com = self.common()
        basis, src = ("common", com["overall"]) if com["n"] > 0 else ("own", self.overall())
        cand = [(src[m]["mean_px"], i, m) for i, m in enumerate(self.methods) if src[m]["mean_px"] is not None]
        if not cand:
            return {"method": None, "mean_px": None, "median_px": None, "basis": basis}
        _, _, m = min(cand)
        return {"method": m, "mean_px": src[m]["mean_px"], "median_px": src[m]["median_px"], "basis": basis}

    def triangulated(self) -> dict:
        """``{label: {"joints", "nan", "filled"}}``: held-out 3D joints (``V·F·J``), NaN ones
        and ones filled from the prior."""
        return {
            m: {"joints": int(self.nan[m].size), "nan": int(self.nan[m].sum()), "filled": int(self.filled[m].sum())}
            for m in self.methods
        }

    def rows(self) -> list[dict]:
        """Flat rows ``{"method", "camera", "joint", "n", "mean_px", "median_px", "filled"}``:
        per (method, camera, joint), then ``joint = "COMBINED"`` per (method, camera),
        ``camera = "COMBINED"`` per (method, joint), and the (COMBINED, COMBINED) overall row."""
        V, F, J = self.shape
        out = []
        for m in self.methods:
            e = self.errors[m]
            fe = self.filled[m] & np.isfinite(e)
            n, mean, med = _stats(np.moveaxis(e, 1, 2), axis=2)  # (V, J)
            fl = fe.sum(1)
            for v, c in enumerate(self.camera_names):
                for k, j in enumerate(self.joint_names):
                    out.append({"method": m, "camera": c, **_row("joint", j, n[v, k], mean[v, k], med[v, k], fl[v, k])})
            for r in self.per_camera()[m]:
                out.append(
                    {
                        "method": m,
                        "camera": r["camera"],
                        "joint": "COMBINED",
                        **{k: r[k] for k in ("n", "mean_px", "median_px", "filled")},
                    }
                )
            for r in self.per_joint()[m]:
                out.append(
                    {
                        "method": m,
                        "camera": "COMBINED",
                        "joint": r["joint"],
                        **{k: r[k] for k in ("n", "mean_px", "median_px", "filled")},
                    }
                )
            o = self.overall()[m]
            out.append({"method": m, "camera": "COMBINED", "joint": "COMBINED", **o})
        return out

    def to_dict(self, provenance: dict | None = None) -> dict:
        """The JSON report (``data_specs/validate.md``); NaN -> None.  ``provenance``: the
        record of :func:`ppp_toolkit.io.store.provenance` to embed (toolkit, version, time,
        command, inputs with SHA-256)."""
        V, F, J = self.shape
        d = {"format": "ppp-validate", "format_version": 1, "units": "px"}
        if provenance is not None:
            d["toolkit"] = {"name": provenance.get("toolkit", "ppp_toolkit"), "version": provenance.get("version")}
            d["time"] = provenance.get("time")
            d["command"] = provenance.get("command")
            d["inputs"] = provenance.get("inputs", [])
        d.update(
            {
                "params": self.params,
                "frames": F,
                "cameras": list(self.camera_names),
                "joints": list(self.joint_names),
                "methods": list(self.methods),
                "detected_points": int(self.detected.sum()),
                "overall": self.overall(),
                "per_camera": self.per_camera(),
                "per_joint": self.per_joint(),
                "triangulated": self.triangulated(),
                "common": self.common(),
                "best": self.best(),
                "seconds": {m: float(s) for m, s in self.seconds.items()},
            }
        )
        return d


def _usable(kp: np.ndarray, conf: np.ndarray, lt: bool) -> np.ndarray:
    with np.errstate(all="ignore"):
        ok = np.isfinite(kp[..., 0] + kp[..., 1])
    if not lt:
        ok &= conf > 0
    return ok


def check_inputs(preds: Predictions, methods=DEFAULT_METHODS, min_confidence: float = 0.0, **triangulate_kwargs):
    """Validate the arguments of :func:`held_out_reprojection` without triangulating.

    Returns ``(specs, keypoints2d (F, V, J, 2), confidence (F, V, J) with NaN -> 0,
    min_confidence)``.  Raises :class:`InputError` as :func:`held_out_reprojection` does.
    """
    specs = parse_method_specs(methods)
    bad = [k for k in _SPEC_KEYS if k in triangulate_kwargs]
    if bad:
        raise InputError(
            f"{bad[0]}: set by the method specs (e.g. 'at:robust'), not as a keyword of held_out_reprojection"
        )
    kp = np.asarray(preds.keypoints2d, dtype=float)
    if kp.ndim != 4 or kp.shape[-1] != 2:
        raise InputError(f"keypoints2d: expected shape (F, V, J, 2), got {kp.shape}")
    F, V, J, _ = kp.shape
    if V < 3:
        raise InputError(
            f"keypoints2d: held-out-camera validation needs at least 3 cameras (2 left to triangulate "
            f"when one is held out), got V = {V}"
        )
    if len(preds.rig) != V:
        raise InputError(f"keypoints2d has V = {V} views but the rig has {len(preds.rig)} cameras")
    if preds.skeleton.n_joints != J:
        raise InputError(
            f"keypoints2d has J = {J} joints but skeleton '{preds.skeleton.name}' has {preds.skeleton.n_joints}"
        )
    conf = np.ones((F, V, J)) if preds.confidence is None else np.asarray(preds.confidence, dtype=float)
    if conf.shape != (F, V, J):
        raise InputError(f"confidence: expected shape {(F, V, J)}, got {conf.shape}")
    conf = np.where(np.isnan(conf), 0.0, conf)
    mc = float(min_confidence)
    if not 0.0 <= mc <= 1.0:
        raise InputError(
            f"min_confidence: expected a value in [0, 1] (0 = every detection with confidence > 0), got {min_confidence}"
        )
    mv = int(triangulate_kwargs.get("min_views", 2) or 2)
    if mv > V - 1:
        raise InputError(f"min_views: {mv} exceeds the V - 1 = {V - 1} cameras left when one is held out")
    return specs, kp, conf, mc


#: triangulate() options that only a method with a prior takes (given to another they are refused)
PRIOR_OPTIONS = ("lambdas", "hops", "dims")


def _method_kwargs(name: str, kw: dict) -> dict:
    """``kw`` for method ``name``: the prior's options only for a method that needs a prior."""
    if _get_method(name).needs_prior:
        return kw
    return {k: v for k, v in kw.items() if k not in PRIOR_OPTIONS}


def held_out_reprojection(
    preds: Predictions, methods=DEFAULT_METHODS, min_confidence: float = 0.0, **triangulate_kwargs
) -> HeldOutResult:
    """Held-out-camera reprojection error of each method, per camera, frame and joint.

    For each camera ``v`` (a loop over ``V``, and over methods; frames vectorised):
    triangulate ``preds`` without ``v`` (``triangulate(preds minus v, method=..., robust=...,
    **triangulate_kwargs)``), project the 3D joints ``(F, J, 3)`` mm into ``v`` with its
    distortion ``(F, J, 2)`` px and take ``‖projection − detection_v‖``.

    Args:
        preds: :class:`~ppp_toolkit.types.Predictions`, ``keypoints2d (F, V, J, 2)`` px
            (NaN = missing), ``confidence (F, V, J)``, a rig of ``V >= 3`` cameras.
        methods: method specs, e.g. ``("at", "at:robust", "ht")`` (module doc).
        min_confidence: a held-out detection is compared when its confidence is ``> 0``
            and ``>= min_confidence`` (in [0, 1]; 0 = every detection with confidence > 0).
            Only selects the reference points; the triangulation uses every point.
        **triangulate_kwargs: passed to every :func:`~ppp_toolkit.triangulation.triangulate`
            call (``prior``, ``lambdas``, ``min_views``, ``up``, ``backend``, ...), except
            ``method`` and ``robust``, which the specs set.  A ``prior`` given as a path or
            None is loaded once.

    Returns:
        :class:`HeldOutResult` (errors ``(V, F, J)`` px per method).

    Raises:
        InputError: ``V < 3``, bad shapes, a bad spec, ``min_confidence`` outside [0, 1],
            ``min_views > V - 1``, or ``method`` / ``robust`` among the kwargs.
        DataError: no held-out point could be evaluated by any method.
    """
    from .triangulation import triangulate

    specs, kp, conf, mc = check_inputs(preds, methods, min_confidence, **triangulate_kwargs)
    F, V, J, _ = kp.shape

    kw = dict(triangulate_kwargs)
    if any(_get_method(s.name).needs_prior for s in specs) and not _is_bundle(kw.get("prior")):
        from .priors.bundle import load_prior

        kw["prior"] = load_prior(kw.get("prior"))  # once, not once per held-out camera

    rig_mm = preds.rig.in_units("mm")
    with np.errstate(all="ignore"):
        detected = np.isfinite(kp[..., 0] + kp[..., 1]) & (conf > 0) & (conf >= mc)  # (F, V, J)
    detected = np.moveaxis(detected, 1, 0)  # (V, F, J)

    errors = {s.label: np.full((V, F, J), np.nan) for s in specs}
    filled = {s.label: np.zeros((V, F, J), bool) for s in specs}
    nan = {s.label: np.ones((V, F, J), bool) for s in specs}
    seconds = {s.label: 0.0 for s in specs}
    run_params: dict = {s.label: None for s in specs}
    for v in range(V):
        keep = [u for u in range(V) if u != v]
        sub = replace(
            preds,
            keypoints2d=kp[:, keep],
            confidence=conf[:, keep],
            rig=preds.rig.select(keep),
            keypoints2d_gt=None,
            extra={},
        )
        ref = kp[:, v]  # (F, J, 2) camera v's detections
        cam = rig_mm.cameras[v]
        for s in specs:
            if not _usable(sub.keypoints2d, sub.confidence, s.name == "lt").any():
                continue  # nothing left to triangulate without v: every point of v stays unevaluated
            t0 = time.perf_counter()
            res = triangulate(sub, method=s.name, robust=s.robust, **_method_kwargs(s.name, kw))
            seconds[s.label] += time.perf_counter() - t0
            if run_params[s.label] is None:
                run_params[s.label] = _jsonable(res.params)
            X = res.poses  # (F, J, 3) mm
            uv = cam.project(X)  # (F, J, 2) px, distorted; NaN for NaN or behind the camera
            e = np.linalg.norm(uv - ref, axis=-1)
            errors[s.label][v] = np.where(detected[v], e, np.nan)
            filled[s.label][v] = res.filled
            nan[s.label][v] = np.isnan(X).any(-1)
    if not any(np.isfinite(e).any() for e in errors.values()):
        raise DataError(
            "keypoints2d: no held-out point to compare: no camera has a detection (confidence > 0"
            + (f", >= {mc:g}" if mc > 0 else "")
            + ") where the other cameras triangulate the joint"
        )
    params = {
        "min_confidence": mc,
        "triangulate": {k: _jsonable(v) for k, v in triangulate_kwargs.items() if k != "prior"},
        "methods": {
            s.label: {"method": s.name, "robust": s.robust, "triangulate_params": run_params[s.label]} for s in specs
        },
    }
    prior = kw.get("prior")
    if _is_bundle(prior):
        params["prior"] = _jsonable(prior.identity())
    return HeldOutResult(
        [s.label for s in specs],
        {s.label: s for s in specs},
        list(preds.rig.names),
        list(preds.skeleton.joint_names),
        errors,
        filled,
        nan,
        detected,
        params,
        seconds,
    )


def _is_bundle(p) -> bool:
    return p is not None and hasattr(p, "pca") and hasattr(p, "skeleton")


def _jsonable(x):
    """Plain JSON types (arrays -> lists, numpy scalars -> Python, NaN -> None)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return _num(x)
    if x is None or isinstance(x, str):
        return x
    return str(x)
