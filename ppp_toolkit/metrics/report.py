"""Compatibility face of the scoring package: the names ``ppp_toolkit.metrics.report`` had
before it was split (kept so that existing imports keep working).

- :mod:`.params`: :class:`Params` (every threshold), :func:`fmt_r`;
- :mod:`.registry`: the metric rows, :func:`output_fields`;
- :mod:`.scoring`: :func:`evaluate` -> :func:`accumulate` -> :func:`combine` -> :func:`derive`,
  :func:`summarize`, :func:`frame_table`;
- :mod:`.schema`: :class:`Report`, :func:`validate_report`;
- :mod:`.board`: CI thresholds and the leaderboard.
"""

from __future__ import annotations

from .board import LOWER_IS_BETTER, CheckResult, Threshold, check_thresholds, leaderboard, resolve_field  # noqa: F401
from .params import BONE_REFERENCES, BY_CHOICES, Params, fmt_r  # noqa: F401
from .registry import output_fields  # noqa: F401
from .schema import COMBINED, REPORT_FORMAT, REPORT_VERSION, Report, validate_report  # noqa: F401
from .scoring import STAT_KEYS, FrameMetrics, accumulate, combine, derive, evaluate, frame_table, summarize  # noqa: F401
