"""Run-and-score with a cache shared by every part of one bench run."""

from __future__ import annotations

from . import methods as M
from .common import R_GRID, REF_CONVENTION, Context, select_views, t_interval

#: poses of these methods (rig S9, all views) are kept for the peers' segment scoring
KEEP_TAGS = ("lt", "at", "at_rob", "ht_default", "ani_tri")


class Runner:
    """``run(set, rig, noise, seed, method, views, keep, convention)`` -> scored record (cached).

    A record: ``mpjpe``, ``pa_mpjpe``, ``nan_joints``, ``ppp@R`` for every R of
    :data:`~.common.R_GRID`, ``actions`` {action: MPJPE}, ``seconds`` (wall time of the
    triangulation alone), ``frames``, and the keys of the run (``convention``: the joint
    convention of the simulated input and of the ground truth it is scored against).  ``keep=True`` also keeps the
    poses (``poses[key]``) for scoring sub-segments later.
    """

    def __init__(self, ctx: Context):
        self.ctx = ctx
        self.cache: dict = {}
        self.poses: dict = {}
        self.peer_cache: dict = {}
        self.n_runs = 0

    @staticmethod
    def key(set_key, rig, noise, seed, method: M.Method, views=None, convention: str = REF_CONVENTION):
        return (set_key, rig, noise, int(seed), None if views is None else tuple(views), method.key, convention)

    def seeds_for(self, noise: str):
        return self.ctx.cfg.seeds[:1] if noise == "clean" else self.ctx.cfg.seeds

    def pred(self, set_key, rig, noise, seed, views=None, convention: str = REF_CONVENTION):
        pred = self.ctx.preds(set_key, rig, noise, seed, convention)
        if views is not None and len(views) != pred.keypoints2d.shape[1]:
            pred = select_views(pred, views)
        return pred

    def run(
        self,
        set_key,
        rig,
        noise,
        seed,
        method: M.Method,
        views=None,
        keep: bool = False,
        convention: str = REF_CONVENTION,
    ) -> dict:
        k = self.key(set_key, rig, noise, seed, method, views, convention)
        if k in self.cache and (not keep or k in self.poses):
            return self.cache[k]
        pred = self.pred(set_key, rig, noise, seed, views, convention)
        poses, secs = M.run_method(method, pred, self.ctx.prior, self.peer_cache)
        rec = self.ctx.score(poses, pred, R=R_GRID, by_action=True)
        rec.update(
            {
                "set": set_key,
                "rig": rig,
                "noise": noise,
                "seed": int(seed),
                "views": list(k[4]) if k[4] else None,
                "method": method.key,
                "convention": convention,
                "seconds": secs,
                "frames": int(pred.keypoints2d.shape[0]),
            }
        )
        self.cache[k] = rec
        if keep or (
            method.name in KEEP_TAGS
            and rig == "S9"
            and k[4] is None
            and noise != "clean"
            and convention == REF_CONVENTION
        ):
            self.poses[k] = poses
        self.n_runs += 1
        return rec

    @staticmethod
    def agg(recs: list[dict], field: str, scale: float = 1.0) -> dict:
        return t_interval([None if r.get(field) is None else r.get(field) * scale for r in recs])


def runner(ctx: Context) -> Runner:
    """The run's shared :class:`Runner` (created on first use)."""
    r = getattr(ctx, "runner", None)
    if r is None:
        r = ctx.runner = Runner(ctx)
    return r
