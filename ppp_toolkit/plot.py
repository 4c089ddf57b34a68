"""Pictures: 3D skeletons (plausible / implausible), reprojections over 2D detections, PPP@R curves.

Needs the optional ``plot`` extra (matplotlib), imported lazily inside each function, so
the rest of the toolkit works without it.  Every function writes one PNG (atomic) and
returns its path; nothing is shown on screen (the ``Agg`` backend).

Colours (as in the paper's qualitative figure): green = plausible pose, red = implausible,
blue = plausibility unknown; ground truth dashed grey; 2D detections as dots with their
skeleton in the camera's image, reprojections as lines.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError, MissingDependencyError
from .io.atomic import atomic_path

PLAUSIBLE, IMPLAUSIBLE, UNKNOWN, GT = "#1a9850", "#d73027", "#4575b4", "#7f7f7f"


def pyplot():
    try:
        import matplotlib
    except ImportError:
        raise MissingDependencyError(
            "plotting needs matplotlib: install the plot extra: pip install 'ppp_toolkit[plot]'"
        ) from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> Path:
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def parse_frames(spec: str | None, n_frames: int) -> np.ndarray:
    """Frames from ``'start:stop:step'`` (Python slice), ``'0,10,20'`` or None (<= 6 evenly spaced)."""
    if n_frames <= 0:
        raise InputError("no frames to plot")
    if spec is None or spec == "":
        return np.unique(np.linspace(0, n_frames - 1, min(6, n_frames)).round().astype(int))
    try:
        if ":" in spec:
            parts = [int(x) if x.strip() else None for x in spec.split(":")]
            if len(parts) > 3:
                raise ValueError
            idx = np.arange(n_frames)[slice(*parts)]
        else:
            idx = np.array([int(x) for x in spec.split(",") if x.strip()])
    except ValueError:
        raise InputError(f"--frames: expected start:stop:step or a comma list like 0,10,20, got '{spec}'") from None
    if len(idx) == 0:
        raise InputError(f"--frames '{spec}' selects no frame (the file has {n_frames})")
    bad = idx[(idx < 0) | (idx >= n_frames)]
    if len(bad):
        raise InputError(f"--frames: frame {int(bad[0])} out of range (the file has {n_frames} frames)")
    return idx


def display_up(X: np.ndarray, skeleton, snap_deg: float = 45.0) -> np.ndarray:
    """Up direction for display: the body's median trunk direction, snapped to the nearest
    world axis when within ``snap_deg`` (a leaning subject must not tilt the picture)."""
    try:
        from .priors.canonical import estimate_up

        u = estimate_up(X, skeleton)
    except Exception:  # frame roles missing: assume z-up
        return np.array([0.0, 0.0, 1.0])
    k = int(np.argmax(np.abs(u)))
    if abs(u[k]) >= np.cos(np.deg2rad(snap_deg)):
        s = np.zeros(3)
        s[k] = np.sign(u[k])
        return s
    return u


def _display_rotation(X: np.ndarray, skeleton, up=None) -> np.ndarray:
    """Rotation ``(3, 3)`` taking the world's up direction to +z for display."""
    if up is None:
        up = display_up(X, skeleton)
    u = np.asarray(up, float)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(u, z)
    s, c = np.linalg.norm(v), float(u @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * ((1 - c) / s**2)


def _frame_name(f: int, frame_labels) -> str:
    """Row ``f`` of the file (what ``--frames`` selects), with the file's own ``frame_index``
    in brackets when that differs (e.g. a mocap source frame at a lower rate)."""
    if frame_labels is None or int(frame_labels[f]) == int(f):
        return str(int(f))
    return f"{int(f)} (frame_index {int(frame_labels[f])})"


def plot_skeletons_3d(
    joints3d,
    skeleton,
    frames,
    path,
    gt=None,
    plausible=None,
    up=None,
    units: str = "mm",
    title: str | None = None,
    frame_labels=None,
    ncols: int = 3,
) -> Path:
    """3D skeleton views of ``frames`` (one panel each) of poses ``(F, J, 3)`` mm.

    ``plausible (F,)`` bool (or None = unknown) colours the skeleton; ``gt (F, J, 3)`` mm is
    drawn dashed grey.  The world is rotated so that ``up`` (estimated when None) points
    up (``up=None``: :func:`display_up`); each panel is centred on its pose with equal axes
    and the same scale.  ``units`` 'mm' or 'm' for the axis labels.
    """
    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    X = np.asarray(joints3d, float)
    frames = np.asarray(frames, int)
    R = _display_rotation(X, skeleton, up)
    s = 0.001 if units == "m" else 1.0
    Xd = X @ R.T * s
    G = np.asarray(gt, float) @ R.T * s if gt is not None else None
    n = len(frames)
    ncols = min(ncols, n)
    nrows = int(np.ceil(n / ncols))
    fig = plt.figure(figsize=(4.2 * ncols, 4.4 * nrows))
    bones = skeleton.bones
    with np.errstate(all="ignore"):
        ext = (
            np.nanmax(np.nanmax(Xd[frames], axis=1) - np.nanmin(Xd[frames], axis=1))
            if np.isfinite(Xd[frames]).any()
            else 0
        )
    half = max(0.55 * float(ext), 500 * s) if np.isfinite(ext) else 1000 * s
    for i, f in enumerate(frames):
        ax = fig.add_subplot(nrows, ncols, i + 1, projection="3d")
        P = Xd[f]
        ok = np.isfinite(P).all(-1)
        c = np.nanmean(P[ok], axis=0) if ok.any() else np.zeros(3)
        if plausible is None or not np.isfinite(plausible[f]):
            col, lab = UNKNOWN, "plausibility unknown"
        else:
            col, lab = (PLAUSIBLE, "plausible") if bool(plausible[f]) else (IMPLAUSIBLE, "implausible")
        if G is not None:
            for a, b in bones:
                ax.plot(*np.stack([G[f, a], G[f, b]]).T, color=GT, ls="--", lw=1.2)
        for a, b in bones:
            ax.plot(*np.stack([P[a], P[b]]).T, color=col, lw=2.2)
        ax.scatter(*P[ok].T, color=col, s=8, depthshade=False)
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] - half, c[1] + half)
        ax.set_zlim(c[2] - half, c[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel(f"x ({units})", fontsize=8, labelpad=-2)
        ax.set_ylabel(f"y ({units})", fontsize=8, labelpad=-2)
        ax.set_zlabel(f"up ({units})", fontsize=8, labelpad=-2)
        ax.tick_params(labelsize=6, pad=0)
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.set_major_locator(MaxNLocator(4))
        ax.set_title(f"frame {_frame_name(f, frame_labels)}: {lab}", fontsize=9, color=col)
        ax.view_init(elev=12, azim=-60)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_reprojection(
    keypoints2d,
    projected,
    skeleton,
    path,
    frame: int = 0,
    camera_names=None,
    image_sizes=None,
    title: str | None = None,
    frame_labels=None,
) -> Path:
    """Per camera: the 2D detections ``(F, V, J, 2)`` px (dots + thin skeleton) and the
    reprojection ``(F, V, J, 2)`` px of the 3D poses (thick lines) at ``frame``.

    The image is drawn with y down (as in the camera); ``image_sizes (V, 2)`` (w, h) sets
    the frame when finite.  The median per-joint reprojection error is in each title.
    ``frame_labels (F,)``: the file's ``frame_index`` (shown next to the row number).
    """
    plt = pyplot()
    kp = np.asarray(keypoints2d, float)[frame]
    pr = np.asarray(projected, float)[frame]
    V = kp.shape[0]
    ncols = min(4, V)
    nrows = int(np.ceil(V / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.4 * ncols, 5.2 * nrows), squeeze=False)
    for v in range(nrows * ncols):
        ax = axes[v // ncols][v % ncols]
        if v >= V:
            ax.axis("off")
            continue
        for a, b in skeleton.bones:
            ax.plot(kp[v, [a, b], 0], kp[v, [a, b], 1], color="#555555", lw=0.8)
            ax.plot(pr[v, [a, b], 0], pr[v, [a, b], 1], color="#e66101", lw=2.0, alpha=0.85)
        ok = np.isfinite(kp[v]).all(-1)
        ax.scatter(kp[v, ok, 0], kp[v, ok, 1], s=10, color="#222222", zorder=3, label="2D detection")
        ax.plot([], [], color="#e66101", lw=2, label="reprojection of 3D")
        e = np.linalg.norm(kp[v] - pr[v], axis=-1)
        med = np.nanmedian(e) if np.isfinite(e).any() else np.nan
        name = camera_names[v] if camera_names is not None else f"view {v}"
        ax.set_title(f"{name}: median error {med:.1f} px", fontsize=9)
        if image_sizes is not None and np.all(np.isfinite(image_sizes[v])):
            w, h = image_sizes[v]
            ax.set_xlim(0, w)
            ax.set_ylim(h, 0)
        else:
            ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.set_xlabel("u (px)", fontsize=8)
        ax.set_ylabel("v (px)", fontsize=8)
        ax.tick_params(labelsize=7)
        if v == 0:
            ax.legend(fontsize=7, loc="lower left")
    fl = _frame_name(frame, frame_labels)
    fig.suptitle(title or f"frame {fl}: 2D detections and reprojected 3D poses", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_ppp_curves(curves, path, title: str | None = None) -> Path:
    """PPP@R curves: ``curves`` = list of ``(label, R (n,), ppp (n,))`` with PPP in [0, 1]
    (or percent) and R the plausibility radius as the report gives it."""
    plt = pyplot()
    if not curves:
        raise InputError("no PPP@R curve to plot (the reports hold none)")
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    unit = None
    for label, r, p, *rest in curves:
        r = np.asarray(r, float)
        p = np.asarray(p, float)
        if np.nanmax(p) <= 1.0 + 1e-9:
            p = 100 * p
        ax.plot(r, p, marker="o", ms=3, lw=1.8, label=label)
        unit = rest[0] if rest else unit
    ax.set_xlabel(f"plausibility radius R ({unit})" if unit else "plausibility radius R")
    ax.set_ylabel("PPP@R (% of poses plausible)")
    ax.set_ylim(0, 101)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "PPP@R")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_joint_errors(
    names, values: dict, path, ylabel: str = "median distance (mm)", title: str | None = None
) -> Path:
    """Grouped bars: per joint (``names``) one bar per series in ``values`` {label: (J,)}."""
    plt = pyplot()
    J = len(names)
    k = len(values)
    fig, ax = plt.subplots(figsize=(min(14.0, max(6.0, 0.32 * J * max(1, k) ** 0.5 + 2)), 4.2))
    w = 0.8 / max(k, 1)
    for i, (lab, v) in enumerate(values.items()):
        ax.bar(np.arange(J) + (i - (k - 1) / 2) * w, np.asarray(v, float), width=w, label=lab)
    ax.set_xticks(np.arange(J))
    ax.set_xticklabels(names, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)
