"""The two backends of the triangulation pipeline, one interface.

:mod:`.numpy` is the vectorised reference implementation; :mod:`.numba` runs the compiled
kernels of :mod:`ppp_toolkit.triangulation.kernels` (its tested twin; results agree to 1e-6 mm).
Both take a :class:`.common.Plan` (everything the pipeline resolved: cameras, method, robust
schedule, model, per-sequence prior) and expose ``chunk(kp, conf, out, c0)`` plus the counters
``nfail``, ``t_at``, ``t_ht``.
"""
