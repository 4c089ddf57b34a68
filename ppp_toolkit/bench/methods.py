"""The triangulation methods the bench compares, ours and aniposelib's, behind one call.

:class:`Method` names a configuration; :func:`run_method` returns ``(poses (F, J, 3) mm,
seconds)`` for a :class:`~ppp_toolkit.io.formats.Predictions`.  Ours go through the public
:func:`ppp_toolkit.triangulation.triangulate`; aniposelib (optional, the ``bench`` extra)
through :mod:`.peers` and is imported only when such a method runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Method:
    key: str
    label: str
    kwargs: dict = field(default_factory=dict, hash=False, compare=False)
    peer: str | None = None  # None = ours; "anipose_tri" | "anipose_optim"
    tag: str = ""  # short role name for picking rows ("ht_0_plain", "ht_012_rob"); "" = key

    @property
    def name(self) -> str:
        return self.tag or self.key

    @property
    def is_ours(self) -> bool:
        return self.peer is None


def hop_label(hops) -> str:
    hops = list(hops)
    return f"hop {hops[0]}" if len(hops) == 1 else "hops " + "+".join(str(h) for h in hops)


def ht(hops, lambdas, dims, robust: bool, note: str = "") -> Method:
    """An HT configuration; ``key`` is unique per (hops, λ, D, robust), ``tag`` names the role."""
    hops, lambdas, dims = list(hops), [float(x) for x in lambdas], [int(d) for d in dims]
    tag = "ht_" + "".join(str(h) for h in hops) + ("_rob" if robust else "_plain")
    key = tag + "_l" + "_".join(f"{x:g}" for x in lambdas) + "_d" + "_".join(str(d) for d in dims)
    lam = ", ".join(f"λ{h}={l:g}" for h, l in zip(hops, lambdas))
    label = f"HT {hop_label(hops)} {'robust' if robust else 'plain'} ({lam}{'; ' + note if note else ''})"
    return Method(key, label, dict(method="ht", hops=hops, lambdas=lambdas, dims=dims, robust=robust), tag=tag)


def baseline_methods() -> list[Method]:
    """Every registered method that needs no prior (the method registry), plain and, where it
    has one, its robust variant: keys ``name`` / ``name_rob`` (``lt``, ``at``, ``at_rob``)."""
    from ..triangulation.methods import REGISTRY

    out = []
    for m in REGISTRY.values():
        if m.needs_prior:
            continue
        if not m.supports_robust:
            out.append(Method(m.name, f"{m.name.upper()} ({m.description})", dict(method=m.name)))
            continue
        out.append(Method(m.name, f"{m.name.upper()} plain ({m.description})", dict(method=m.name, robust=False)))
        out.append(Method(f"{m.name}_rob", f"{m.name.upper()} robust (Cauchy IRLS)", dict(method=m.name, robust=True)))
    return out


LT, AT, AT_ROB = (m for m in baseline_methods() if m.key in ("lt", "at", "at_rob"))
HT_DEFAULT = Method("ht_default", "HT default (prior's hops, λ, D; robust)", dict(method="ht"))
ANI_TRI = Method("ani_tri", "aniposelib triangulate (DLT)", {}, peer="anipose_tri")
#: spatio-temporal HT with its defaults (one robust solve per sequence; limb lengths + time)
SHT_DEFAULT = Method("sht_default", "STHT default (spatio-temporal HT, whole sequence)", dict(method="sht"))


def run_method(m: Method, pred, prior=None, ctx_cache: dict | None = None) -> tuple[np.ndarray, float]:
    """Triangulate ``pred`` with ``m``; returns ``(poses (F, J, 3) mm, wall seconds)``."""
    if m.peer == "anipose_tri":
        from .peers import anipose_triangulate

        return anipose_triangulate(pred, cache=ctx_cache)
    if m.peer is not None:
        raise ValueError(f"run_method: peer method '{m.peer}' runs through bench.peers")
    from ..triangulation import triangulate
    from ..triangulation.kernels import warm_up

    kw = dict(m.kwargs)
    if kw.get("method") in ("ht", "sht"):
        kw["prior"] = prior
    if kw.get("backend", "numba") == "numba":
        warm_up()  # the first call of a process would otherwise time the kernels' loading (~0.5 s)
    t = time.perf_counter()
    r = triangulate(pred, **kw)
    return r.poses, time.perf_counter() - t


def default_ht(prior) -> Method:
    """HT's default configuration (the prior's hops, λ, D; robust) as an explicit Method, so
    that its key equals the matching row of table 1 and runs are shared."""
    hops = sorted(prior.lambdas) if prior.lambdas else prior.hops
    lams = [float(prior.lambdas.get(h, 0.0)) for h in hops]
    dims = [int(prior.dims.get(h, prior.pca[h].dim)) for h in hops]
    m = ht(hops, lams, dims, robust=True, note="prior's λ; = the default")
    return Method(m.key, m.label, m.kwargs, tag="ht_default")
