"""The array-level conveniences of the public API (numpy in, numpy / result objects out).

Re-exported by :mod:`ppp_toolkit`; see the README's "Python API" section.
"""

from __future__ import annotations

import numpy as np

from .workflows import triangulate_points  # noqa: F401  (public here)


def score(poses, gt=None, *, skeleton="h36m17", prior=None, R=(0.2,), subject=None, action=None, **params):
    """Score 3D poses: MPJPE family, PCK/AUC, PCP (with ``gt``) and PPP@R (always).

    Args:
        poses: a :class:`~ppp_toolkit.types.Poses` or an array ``(F, J, 3)`` mm.
        gt: ground truth ``(F, J, 3)`` mm, a :class:`~ppp_toolkit.types.Poses`, or None
            (PPP then uses the poses' own median bone lengths as reference).
        skeleton: for an array input (name or :class:`~ppp_toolkit.skeleton.Skeleton`).
        prior: prior bundle (or path; None = the shipped prior) for PPP's occupancy matrices.
        R: PPP bone-length tolerances; subject, action: ``(F,)`` labels (groups); **params:
            other fields of :class:`~ppp_toolkit.metrics.params.Params` (thresholds).

    Returns:
        the report as a dict (the same as ``ppp score --json`` writes, without provenance):
        ``summary`` per group with a ``COMBINED`` row, per-joint tables, ...
    """
    from .metrics.params import Params
    from .metrics.scoring import evaluate, summarize
    from .priors.bundle import PriorBundle, load_prior
    from .priors.plausibility import PlausibilityPrior
    from .skeleton import Skeleton, load_skeleton
    from .types import Poses

    if isinstance(poses, Poses):
        X, sk = poses.joints3d, poses.skeleton
        subject = poses.subject if subject is None else subject
        action = poses.action if action is None else action
    else:
        X = np.asarray(poses, float)
        sk = skeleton if isinstance(skeleton, Skeleton) else load_skeleton(skeleton)
    G = gt.joints3d if isinstance(gt, Poses) else gt
    bundle = prior if isinstance(prior, PriorBundle) else load_prior(prior)
    fm = evaluate(
        X,
        sk,
        gt=G,
        prior=PlausibilityPrior.from_bundle(bundle),
        params=Params(R=R, **params),
        subject=subject,
        action=action,
    )
    return summarize(fm).to_dict()
