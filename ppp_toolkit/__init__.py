"""ppp_toolkit: multi-view 3D human pose triangulation and plausibility metrics.

Library layer: no printing, no ``sys.exit``, no argument parsing.  Units are millimetres
inside the library; files state their units and are converted at the edge.

The public API (imported on first use, so ``import ppp_toolkit`` stays light)::

    from ppp_toolkit import triangulate, triangulate_points, score, read_predictions
    preds = read_predictions("preds.npz")           # keypoints2d (F, V, J, 2) px + cameras
    res = triangulate(preds)                        # HT; res.poses (F, J, 3) mm
    res = triangulate_points(points, rig)           # numpy in: (F, V, J, 2) px + a Rig
    report = score(res.poses, preds.joints3d_gt)    # report["overall"]["mpjpe"], ["ppp@0.2"]

=========================  ==========================================================
``triangulate``            predictions -> :class:`TriangulationResult` (LT / AT / HT)
``triangulate_points``     ``(F, V, J, 2)`` pixels + cameras -> :class:`TriangulationResult`
``TriangulationConfig``    every triangulation hyper-parameter (frozen, validated)
``score``                  3D poses (+ GT) -> report dict (MPJPE, PA-MPJPE, PCK, PCP, PPP@R)
``fit_prior``              poses -> :class:`PriorBundle` (PCA per hop, occupancy, GMMs, bones)
``load_prior``             a prior bundle (None = the one shipped with the package)
``simulate``               poses + rig + detector-error model -> :class:`Predictions`
``simulate_people``        several poses + rig -> multi-person detections (a people scene)
``score_people``           tracks (rows per person, frame) + multi-person GT -> the metrics
``read_poses``, ``read_predictions``, ``write_poses``, ``write_predictions``: files
``load_predictions``       a predictions file or OpenPose JSON folders (+ calibration)
``read_rig``               a calibration (anipose / Pose2Sim TOML, Human3.6M JSON)
``Poses``, ``Predictions``, ``Rig``, ``Camera``, ``Skeleton``: the types
``triangulate_file``       file in -> file out, as ``ppp triangulate``
=========================  ==========================================================
"""

__version__ = "0.1.0"

#: public name -> (module, attribute)
_API = {
    "triangulate": ("ppp_toolkit.triangulation", "triangulate"),
    "TriangulationConfig": ("ppp_toolkit.triangulation", "TriangulationConfig"),
    "TriangulationResult": ("ppp_toolkit.triangulation", "TriangulationResult"),
    "triangulate_points": ("ppp_toolkit.workflows", "triangulate_points"),
    "triangulate_file": ("ppp_toolkit.workflows", "triangulate_file"),
    "score": ("ppp_toolkit.api", "score"),
    "fit_prior": ("ppp_toolkit.priors.fit", "fit_prior"),
    "load_prior": ("ppp_toolkit.priors.bundle", "load_prior"),
    "PriorBundle": ("ppp_toolkit.priors.bundle", "PriorBundle"),
    "simulate": ("ppp_toolkit.simulate", "simulate_predictions"),
    "simulate_people": ("ppp_toolkit.simulate_people", "simulate_people"),
    "score_people": ("ppp_toolkit.metrics.people", "score_people"),
    "read_poses": ("ppp_toolkit.io.formats", "read_poses"),
    "read_predictions": ("ppp_toolkit.io.formats", "read_predictions"),
    "write_poses": ("ppp_toolkit.io.formats", "write_poses"),
    "write_predictions": ("ppp_toolkit.io.formats", "write_predictions"),
    "load_predictions": ("ppp_toolkit.io.openpose", "load_predictions_any"),
    "read_rig": ("ppp_toolkit.io.calibration", "read_rig"),
    "Poses": ("ppp_toolkit.types", "Poses"),
    "Predictions": ("ppp_toolkit.types", "Predictions"),
    "Rig": ("ppp_toolkit.cameras", "Rig"),
    "Camera": ("ppp_toolkit.cameras", "Camera"),
    "Skeleton": ("ppp_toolkit.skeleton", "Skeleton"),
    "load_skeleton": ("ppp_toolkit.skeleton", "load_skeleton"),
}

__all__ = ["__version__", *_API]


def __getattr__(name):
    if name in _API:
        import importlib

        mod, attr = _API[name]
        value = getattr(importlib.import_module(mod), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ppp_toolkit' has no attribute '{name}'")


def __dir__():
    return sorted(__all__)
