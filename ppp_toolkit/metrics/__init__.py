"""Metrics: pure functions over arrays (mpjpe, jdr, ppp, pcp), the metric registry and the
scoring stages.

- :mod:`.mpjpe`: MPJPE, root-relative, PA (Procrustes), N (scale), PCK3D, AUC;
- :mod:`.ppp`: PPP@R (bone-length ratios and joint angles inside the occupancy);
- :mod:`.jdr`: joint detection rate of 2D keypoints (half the head size);
- :mod:`.pcp`: percentage of correct parts (alpha = 0.5, both endpoints);
- :mod:`.registry`: one row per metric (name, unit, direction, flag, column, how it is
  accumulated and derived) — it drives the report, ``ppp check``, the leaderboard, the tables;
- :mod:`.params`: the :class:`~.params.Params` object holding every threshold;
- :mod:`.scoring`: evaluate -> accumulate per sequence -> combine -> derive -> summarize;
- :mod:`.schema`: the report JSON (:class:`~.schema.Report`, validation);
- :mod:`.board`: CI thresholds and leaderboards over reports;
- :mod:`.workflow`: file in -> file out (score, check, leaderboard), used by the CLI;
- :mod:`.report`: the names of the former single module, re-exported.
"""

from .params import Params  # noqa: F401
from .registry import METRICS, metric_names  # noqa: F401
from .schema import COMBINED, Report  # noqa: F401
from .scoring import evaluate, summarize  # noqa: F401
