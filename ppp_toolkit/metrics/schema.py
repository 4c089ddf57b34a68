"""The score report schema (``data_specs/report.md``): building the JSON object
(:meth:`Report.to_dict`), reading and validating it (:func:`read_report`, :func:`validate_report`)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError

REPORT_FORMAT = "ppp-report"
REPORT_VERSION = 1
COMBINED = "COMBINED"
PPP_LABELS = {"gt": "GT-referenced PPP", "self": "self-referenced PPP", "prior": "prior-referenced PPP"}


@dataclass
class Report:
    """A score report (``data_specs/report.md``); ``meta`` carries inputs / prior / provenance.

    ``params`` is the :class:`~.params.Params` of the run; ``fields`` the output fields in
    their fixed order; ``overall`` ``{field: number | None}``; ``groups`` the rows per group
    (COMBINED last); the ``per_*`` tables are ``{"fields": [...], "rows": [...]}``.
    """

    params: object
    fields: list
    overall: dict
    by: str
    groups: list
    per_joint: dict
    per_bone: dict
    per_angle_joint: dict
    per_limb: dict
    failures: dict
    bone_reference: str | None
    skeleton: str
    meta: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = {"format": REPORT_FORMAT, "format_version": REPORT_VERSION}
        d.update(self.meta)
        d.update(
            {
                "params": self.params.to_dict(),
                "skeleton": self.skeleton,
                "bone_reference": self.bone_reference,
                "ppp_label": None
                if self.bone_reference is None
                else PPP_LABELS.get(self.bone_reference, PPP_LABELS["prior"]),
                "fields": list(self.fields),
                "overall": self.overall,
                "groups": {"by": self.by, "fields": ["group"] + list(self.fields), "rows": self.groups},
                "per_joint": self.per_joint,
                "per_bone": self.per_bone,
                "per_angle_joint": self.per_angle_joint,
                "per_limb": self.per_limb,
                "failures": self.failures,
            }
        )
        return d


def validate_report(d, source: str = "<report>") -> dict:
    """Check that ``d`` (parsed JSON) is a score report; returns it."""
    if not isinstance(d, dict) or d.get("format") != REPORT_FORMAT:
        got = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise InputError(f"{source}: not a ppp score report (key 'format' is {got!r}, expected '{REPORT_FORMAT}')")
    ver = d.get("format_version")
    if not isinstance(ver, int) or ver > REPORT_VERSION:
        raise InputError(
            f"{source}: report format version {ver!r} is not supported (this toolkit reads <= {REPORT_VERSION})"
        )
    for k in ("params", "overall", "fields"):
        if k not in d:
            raise InputError(f"{source}: report lacks key '{k}'")
    if not isinstance(d["overall"], dict):
        raise InputError(f"{source}: key 'overall' must be an object of metric values")
    if not isinstance(d["params"], dict):
        raise InputError(f"{source}: key 'params' must be an object, got {_json_type(d['params'])}")
    if not isinstance(d["fields"], list) or not all(isinstance(f, str) for f in d["fields"]):
        raise InputError(f"{source}: key 'fields' must be a list of field names (strings)")
    _check_values(d["overall"], source, "overall")
    groups = d.get("groups")
    if groups is not None:
        if not isinstance(groups, dict) or not isinstance(groups.get("rows", []), list):
            raise InputError(f"{source}: key 'groups' must be an object with a list 'rows'")
        for i, row in enumerate(groups.get("rows", [])):
            if not isinstance(row, dict):
                raise InputError(f"{source}: key 'groups.rows[{i}]' must be an object, got {_json_type(row)}")
            _check_values({k: v for k, v in row.items() if k != "group"}, source, f"groups.rows[{i}]")
    return d


def _json_type(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), "a number" if isinstance(v, (int, float)) else type(v).__name__
    )


def _check_values(values: dict, source: str, where: str) -> None:
    """Every metric value a number (int / float, not a boolean) or null (= not available)."""
    for k, v in values.items():
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"{source}: key '{where}.{k}': expected a number or null, got {_json_type(v)} {v!r}")


def read_report(path) -> dict:
    """Read and validate a ``ppp score --json`` report file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such report file")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise InputError(f"{path}: not a JSON report ({type(e).__name__}: {e})") from None
    return validate_report(d, str(path))
