"""Every threshold of a score run (:class:`Params`, written into the report) and
parameter-named errors.

A library message names the *parameter* (``by``, ``R``, ``gt``); a shell maps it to its own
spelling.  :func:`param_error` keeps the message template so the CLI can render the same
message with its flags (:func:`rename_params`); a Python caller sees the parameter names.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..errors import InputError
from . import ppp as _ppp

BY_CHOICES = ("action", "subject", "sequence")
BONE_REFERENCES = ("auto", "gt", "self", "prior")
PCK_FRAMES = ("absolute", "root_relative")
SELF_REFERENCE_BY = ("subject", "sequence", "all")
#: upper bounds of the scoring thresholds (beyond them every frame passes: nothing is measured)
R_MAX = 10.0  # relative bone-length tolerance
MM_MAX = 1e5  # PCK / AUC thresholds, mm (the world bound of poses files)
PX_MAX = 1e6  # head size, px
FACTOR_MAX = 100.0  # JDR factor, PCP alpha


def param_error(template: str, names: dict[str, str] | None = None, **kwargs) -> InputError:
    """An :class:`InputError` whose message names parameters.

    ``template`` holds ``{p:NAME}`` for the parameter ``NAME`` and ``{k}`` for the values
    in ``kwargs``; the message shows ``NAME`` (or ``names[NAME]``, the library's spelling);
    :func:`rename_params` re-renders it with another spelling (the CLI's flags).
    """
    names = dict(names or {})
    e = InputError(_render(template, names, kwargs))
    e.param_template, e.param_values, e.param_names = template, kwargs, names  # type: ignore[attr-defined]
    return e


def _render(template: str, names: dict, values: dict) -> str:
    class _P:
        def __format__(self, spec):
            return names.get(spec, spec)

    return template.format(p=_P(), **values)


def rename_params(e: Exception, names: dict[str, str]) -> Exception:
    """``e`` re-rendered with ``names`` (parameter -> the caller's spelling, e.g. ``"by": "--by"``)."""
    t = getattr(e, "param_template", None)
    if t is None:
        return e
    return InputError(_render(t, {**e.param_names, **names}, e.param_values))  # type: ignore[attr-defined]


def fmt_r(r: float) -> str:
    """R as it appears in field names (``%g``: ``0.2``, ``0.25``)."""
    return f"{r:g}"


@dataclass
class Params:
    """Every threshold of a score run (written into the report as ``params``)."""

    R: tuple = (0.2,)  # PPP bone-length tolerances |len/ref - 1| <= R
    pck_threshold_mm: float = 150.0  # PCK3D threshold
    auc_thresholds_mm: tuple = tuple(float(t) for t in range(0, 151, 5))  # AUC: mean PCK over these
    pck_frame: str = "absolute"  # PCK/AUC on absolute or root-relative errors
    jdr_factor: float = 0.5  # JDR: detected when error <= factor * head size
    head_size_px: float | None = None  # None: per-frame GT head-neck 2D distance
    pcp_alpha: float = 0.5  # PCP: both endpoints within alpha * limb length
    by: str = "action"  # summary groups: action | subject | sequence
    bone_reference: str = "auto"  # auto (gt if given, else self) | gt | self | prior
    self_reference_by: str = "subject"  # self-referenced PPP: median per subject

    def validate(self) -> "Params":
        """Check and normalise every value (R to a tuple of floats); returns self."""
        R = tuple(float(r) for r in (self.R if isinstance(self.R, (list, tuple)) else [self.R]))
        if not R:
            raise param_error("give at least one R (e.g. {p:R} 0.2)")
        R = tuple(_ppp.check_R(r) for r in R)
        for r in R:
            if r > R_MAX:
                raise param_error(
                    "{p:R} must lie in (0, {m:g}] (a relative bone-length tolerance such as 0.2), got {v:g}",
                    m=R_MAX,
                    v=r,
                )
        if len(set(R)) != len(R):
            raise InputError(f"each R at most once, got {list(R)}")
        self.R = R
        if not (0 < self.pck_threshold_mm <= MM_MAX):
            raise InputError(f"PCK threshold must lie in (0, {MM_MAX:g}] mm, got {self.pck_threshold_mm}")
        self.auc_thresholds_mm = tuple(float(t) for t in self.auc_thresholds_mm)
        if (
            not self.auc_thresholds_mm
            or any(not (0 <= t <= MM_MAX) for t in self.auc_thresholds_mm)
            or list(self.auc_thresholds_mm) != sorted(self.auc_thresholds_mm)
        ):
            raise InputError(f"AUC thresholds must be a non-empty increasing list of values in [0, {MM_MAX:g}] mm")
        if self.pck_frame not in PCK_FRAMES:
            raise InputError(f"pck_frame must be 'absolute' or 'root_relative', got '{self.pck_frame}'")
        if not 0 < self.jdr_factor <= FACTOR_MAX:
            raise InputError(f"JDR factor must lie in (0, {FACTOR_MAX:g}], got {self.jdr_factor}")
        if self.head_size_px is not None and not (0 < self.head_size_px <= PX_MAX):
            raise param_error("{p:head_size_px} must lie in (0, {m:g}] pixels, got {v}", m=PX_MAX, v=self.head_size_px)
        if not 0 < self.pcp_alpha <= FACTOR_MAX:
            raise InputError(f"PCP alpha must lie in (0, {FACTOR_MAX:g}], got {self.pcp_alpha}")
        if self.by not in BY_CHOICES:
            raise param_error("{p:by} must be one of {c}, got '{v}'", c=", ".join(BY_CHOICES), v=self.by)
        if self.bone_reference not in BONE_REFERENCES:
            raise InputError(f"bone reference must be one of {', '.join(BONE_REFERENCES)}, got '{self.bone_reference}'")
        if self.self_reference_by not in SELF_REFERENCE_BY:
            raise InputError(f"self_reference_by must be subject, sequence or all, got '{self.self_reference_by}'")
        return self

    def to_dict(self) -> dict:
        d = asdict(self)
        d["R"] = list(self.R)
        d["auc_thresholds_mm"] = list(self.auc_thresholds_mm)
        return d

    def comparable(self) -> dict:
        """The parameters that change the numbers (``by`` only regroups): for leaderboards."""
        d = self.to_dict()
        d.pop("by")
        return d
