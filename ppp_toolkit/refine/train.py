"""Training and applying the refine model (MVF, optionally followed by the HT layer).

``train(data, config)`` fits a :class:`RefineModel` on a :class:`~.data.HeatmapData` with
ground truth (``keypoints2d_gt``; ``joints3d_gt`` for the bone-length term), minimising
``L = L_MSE + β_pj L_pj + β_bl L_bl + β_ja L_ja`` (:mod:`.losses`).  ``apply(model, data)``
returns refined 2D keypoints as :class:`~ppp_toolkit.types.Predictions` (ready for
``ppp triangulate``) and, when the model has an HT layer, its 3D poses.

Determinism on CPU: :func:`set_determinism` seeds torch, switches on deterministic
algorithms and fixes the thread count; batches are drawn from a seeded generator.  The
same seed, data and thread count give bit-identical models.

Model files (``torch.save`` of a plain dict, loaded with ``weights_only=True``)::

    format="ppp-refine-model", format_version, skeleton (JSON), joint_names, n_joints,
    channels, heatmap_size [W, H], config (dict), state_dict, history, provenance
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import DataError, InputError
from ..skeleton import Skeleton, skeleton_from_json
from ..types import Predictions
from .data import HeatmapData
from .epipolar import precompute_cell_rays
from .geometry import TorchRig
from .heatmaps import cell_size, image_to_heatmap, render_gaussians
from .ht_layer import HTLayer
from .losses import AngleFeatures, LossWeights, TorchGMMs, total_loss
from .matching import MATCHING
from .mvf import MVF, VIEWS

MODEL_FORMAT = "ppp-refine-model"
MODEL_VERSION = 1


@dataclass
class RefineConfig:
    """Every hyper-parameter of ``ppp refine train`` with its default."""

    matching: str = "dot"
    views: str = "all"
    gamma: float = 10.0
    power: float = 8.0
    sigma: float = 2.0  # target heatmap Gaussian, cells
    ht: bool = False  # append the differentiable HT layer (end to end)
    epochs: int = 5
    batch_size: int = 8
    lr: float = 0.01
    seed: int = 0
    threads: int = 1
    calibrate_frames: int = 32
    loss: LossWeights = field(default_factory=LossWeights)
    lambdas: dict | None = None  # initial λ per hop (default: the prior's)
    dims: dict | None = None  # PCA dims per hop (default: the prior's)
    prior: str | None = None  # prior bundle path (None = the shipped default)
    rooting: str = "self"  # HT prior rooting (as `ppp triangulate`)
    normalization: str = "angle"  # HT DLT row normalisation (as `ppp triangulate`)
    up: list | None = None  # world up for HT (None: estimated from AT of the raw keypoints)
    robust: bool = True  # HT IRLS view re-weighting (as `ppp triangulate`)

    def validate(self) -> None:
        if self.matching not in MATCHING:
            raise InputError(f"--matching: expected one of {', '.join(MATCHING)}, got '{self.matching}'")
        if self.views not in VIEWS:
            raise InputError(f"--views: expected one of {', '.join(VIEWS)}, got '{self.views}'")
        for k in ("epochs", "batch_size", "threads"):
            if int(getattr(self, k)) < 1:
                raise InputError(f"--{k.replace('_', '-')}: must be >= 1, got {getattr(self, k)}")
        for k in ("gamma", "power", "sigma", "lr"):
            v = float(getattr(self, k))
            if not (v > 0 and math.isfinite(v)):
                raise InputError(f"--{k}: must be a positive number, got {v}")
        from .ht_layer import NORMALIZATIONS, ROOTINGS

        if self.rooting not in ROOTINGS:
            raise InputError(f"rooting: expected one of {', '.join(ROOTINGS)}, got '{self.rooting}'")
        if self.normalization not in NORMALIZATIONS:
            raise InputError(f"normalization: expected one of {', '.join(NORMALIZATIONS)}, got '{self.normalization}'")
        for k, v in self.loss.to_dict().items():
            if k in ("mse", "pj", "bl", "ja") and not (float(v) >= 0):
                raise InputError(f"loss weight '{k}' must be >= 0, got {v}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["loss"] = self.loss.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RefineConfig":
        d = dict(d)
        loss = LossWeights(**d.pop("loss", {}))
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        for k in ("lambdas", "dims"):
            if kw.get(k) is not None:
                kw[k] = {int(a): b for a, b in kw[k].items()}
        return cls(loss=loss, **kw)


def set_determinism(seed: int, threads: int = 1) -> None:
    """Seed torch, switch on deterministic algorithms, fix the CPU thread count (process-wide)."""
    torch.manual_seed(int(seed))
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(int(threads))


class RefineModel(nn.Module):
    """MVF (+ optional HT layer).  ``forward(batch) -> dict`` (see :meth:`MVF.forward`; adds ``joints3d``)."""

    def __init__(self, skeleton: Skeleton, channels: int, config: RefineConfig, ht: HTLayer | None = None):
        super().__init__()
        self.skeleton, self.config = skeleton, config
        self.mvf = MVF(skeleton.n_joints, channels, config.matching, config.views, config.gamma, config.power)
        self.ht = ht

    def forward(self, heatmaps, features, crop, rig: TorchRig, ref_rays=None) -> dict:
        out = self.mvf(heatmaps, features, crop, rig, ref_rays)
        if self.ht is not None:
            Y = self.ht(out["keypoints"].to(torch.float64), out["confidence"].to(torch.float64), rig.to(torch.float64))
            out["joints3d"] = Y
        return out


# ---------------------------------------------------------------------- helpers
def estimate_data_up(data: HeatmapData, power: float = 8.0, max_frames: int = 512) -> np.ndarray:
    """World up as ``ppp triangulate`` estimates it: :func:`estimate_up` of AT poses of the raw keypoints."""
    from ..priors.canonical import estimate_up
    from ..triangulation import triangulate
    from .heatmaps import keypoints_from_heatmaps

    idx = np.unique(np.linspace(0, data.n_frames - 1, min(data.n_frames, max_frames)).astype(int))
    with torch.no_grad():
        kp, conf = keypoints_from_heatmaps(
            torch.from_numpy(data.heatmaps[idx].astype(np.float32)),
            torch.from_numpy(data.crop[idx].astype(np.float32)),
            power,
        )
    kp, conf = kp.double().numpy(), conf.double().numpy()
    kp[conf <= 0] = np.nan
    p = Predictions(kp, conf, data.rig, data.skeleton)
    try:
        X = triangulate(p, "at", robust=False).poses
    except DataError:
        return np.array([0.0, 0.0, 1.0])
    return estimate_up(X, data.skeleton)


def build_ht(prior, skeleton: Skeleton, data: HeatmapData, config: RefineConfig) -> HTLayer:
    if not prior.skeleton.same_as(skeleton):
        raise InputError(
            f"prior {prior.path}: skeleton '{prior.skeleton.name}' ({prior.skeleton.n_joints} joints) "
            f"differs from the data's '{skeleton.name}' ({skeleton.n_joints} joints)"
        )
    dims = config.dims or prior.dims
    lambdas = config.lambdas or prior.lambdas
    pcas = {}
    for s in prior.hops:
        if s not in lambdas:
            continue
        h = prior.hop(s, dims.get(s))
        pcas[s] = (h.mean, h.components)
    if not pcas:
        raise InputError("HT layer: no hop has a λ; give --lambdas or use a prior with lambdas")
    up = np.asarray(config.up, float) if config.up is not None else estimate_data_up(data, config.power)
    config.up = [float(x) for x in up]
    mean_pose = prior.hop(0, 0).mean if 0 in prior.pca else None
    return HTLayer(
        skeleton,
        pcas,
        lambdas,
        up=up,
        rooting=config.rooting,
        normalization=config.normalization,
        mean_pose=mean_pose,
        robust=config.robust,
    )


class Prepared:
    """Tensors of a whole :class:`HeatmapData` (shared memory) plus the cached cell rays."""

    def __init__(self, data: HeatmapData, rays: bool = True):
        self.data = data
        self.rig = TorchRig.from_rig(data.rig.in_units("mm"), torch.float32)
        self.rig64 = self.rig.to(torch.float64)
        self.hm = torch.from_numpy(np.ascontiguousarray(data.heatmaps, dtype=np.float32))
        self.fe = (
            None if data.features is None else torch.from_numpy(np.ascontiguousarray(data.features, dtype=np.float32))
        )
        self.crop = torch.from_numpy(np.ascontiguousarray(data.crop, dtype=np.float32))
        self.rays = precompute_cell_rays(self.crop, data.hw, self.rig) if rays else None

    def batch(self, idx):
        i = torch.as_tensor(np.asarray(idx), dtype=torch.long)
        return (
            self.hm[i],
            None if self.fe is None else self.fe[i],
            self.crop[i],
            None if self.rays is None else self.rays[i],
        )


def _targets(data: HeatmapData, idx, sigma: float):
    """GT heatmaps ``(B, V, J, H, W)``, visibility ``(B, V, J)``, GT px ``(B, V, J, 2)`` float64."""
    H, W = data.hw
    gt = torch.from_numpy(np.ascontiguousarray(data.keypoints2d_gt[idx], dtype=np.float64))
    crop = torch.from_numpy(np.ascontiguousarray(data.crop[idx], dtype=np.float64))
    xy = image_to_heatmap(gt, crop, (H, W))
    inside = (
        torch.isfinite(xy).all(-1)
        & (xy[..., 0] >= -0.5)
        & (xy[..., 0] <= W - 0.5)
        & (xy[..., 1] >= -0.5)
        & (xy[..., 1] <= H - 0.5)
    )
    xy = torch.where(inside[..., None], xy, torch.full_like(xy, float("nan")))
    target = render_gaussians(xy.to(torch.float32), (H, W), sigma)
    return target, inside, gt


def check_trainable(data: HeatmapData, config: RefineConfig, where: str = "") -> None:
    if data.keypoints2d_gt is None:
        raise InputError(f"{where}training needs 'keypoints2d_gt' (true 2D keypoints) in the heatmap file")
    if data.n_frames < 1:
        raise InputError(f"{where}no frames to train on")


# ---------------------------------------------------------------------- train
def train(
    data: HeatmapData,
    config: RefineConfig | None = None,
    prior=None,
    progress=None,
    checkpoint: str | Path | None = None,
    val: HeatmapData | None = None,
    init: RefineModel | None = None,
) -> tuple[RefineModel, dict]:
    """Train a refine model; returns ``(model, history)``.

    ``init``: a trained model whose MVF weights start this training (e.g. fine-tuning MVF
    end to end with the HT layer); its matching kind and feature channels must agree.

    ``progress(epoch, step, n_steps, loss, terms)`` is called after every step (CLI progress
    bar).  ``checkpoint``: a path written (atomically) after every epoch.  ``prior``: a
    loaded prior bundle (default: ``config.prior`` or the shipped one) for the HT layer's
    PCA, the joint-angle GMMs and the bone lengths when there is no 3D truth.
    """
    config = config or RefineConfig()
    config.validate()
    check_trainable(data, config)
    set_determinism(config.seed, config.threads)
    sk = data.skeleton
    C = data.features.shape[2] if data.features is not None else sk.n_joints
    prep = Prepared(data, rays=config.views != "none")
    prep_val = Prepared(val, rays=config.views != "none") if val is not None else None
    notes = []
    ht = angle_f = gmms = ref_bones = None
    if config.ht:
        if prior is None:
            from ..priors.bundle import load_prior

            prior = load_prior(config.prior)
        ht = build_ht(prior, sk, data, config)
        if config.loss.ja > 0:
            if "gmm" in prior.sections:
                gmms = TorchGMMs.from_prior(prior, sk)
                angle_f = AngleFeatures(sk)
            else:
                notes.append("prior has no 'gmm' section: the joint-angle term L_ja is off")
        if config.loss.bl > 0 and data.joints3d_gt is None:
            if "bones" in prior.sections:
                ref_bones = torch.tensor(np.asarray(prior.section("bones")["median"], float))
            else:
                notes.append("no 3D truth and no 'bones' section in the prior: the bone-length term L_bl is off")
    model = RefineModel(sk, C, config, ht)
    n = data.n_frames
    # calibrate the pseudo-heatmap gain on the first frames
    if init is not None:
        if init.mvf.channels != C or init.mvf.matching.kind != config.matching or not init.skeleton.same_as(sk):
            raise InputError("init model: its skeleton, matching layer or feature channels differ from this training's")
        model.mvf.load_state_dict(init.mvf.state_dict())
    else:
        hm, fe, crop, rays = prep.batch(np.arange(min(n, config.calibrate_frames)))
        model.mvf.calibrate(hm, fe, crop, prep.rig, rays)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=config.lr)
    gen = torch.Generator().manual_seed(int(config.seed))
    steps = math.ceil(n / config.batch_size)
    history = {"epochs": [], "notes": notes, "pseudo_gain": float(torch.exp(model.mvf.log_gain.detach()))}
    t0 = time.time()
    for epoch in range(config.epochs):
        perm = torch.randperm(n, generator=gen).numpy()
        tot, cnt, agg = 0.0, 0, {}
        model.train()
        for k in range(steps):
            idx = np.sort(perm[k * config.batch_size : (k + 1) * config.batch_size])
            loss, terms = _step_loss(model, prep, idx, config, angle_f, gmms, ref_bones)
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(idx)
            cnt += len(idx)
            for a, b in terms.items():
                agg[a] = agg.get(a, 0.0) + b * len(idx)
            if progress is not None:
                progress(epoch, k + 1, steps, float(loss.detach()), terms)
        rec = {
            "epoch": epoch + 1,
            "loss": tot / cnt,
            **{a: b / cnt for a, b in agg.items()},
            "seconds": time.time() - t0,
        }
        if ht is not None:
            rec["lambdas"] = {str(s): v for s, v in ht.lambdas.items()}
            rec["conf_power"] = float(torch.exp(ht.log_conf_power.detach()))
        if val is not None:
            rec["val_loss"] = evaluate_loss(model, prep_val, config, angle_f, gmms, ref_bones)
        history["epochs"].append(rec)
        if checkpoint is not None:
            save_model(checkpoint, model, history=history)
    return model, history


def _step_loss(model, prep: Prepared, idx, config, angle_f, gmms, ref_bones):
    data = prep.data
    hm, fe, crop, rays = prep.batch(idx)
    target, vis, gt = _targets(data, idx, config.sigma)
    out = model(hm, fe, crop, prep.rig, rays)
    kw = dict(fused=out["fused"], target=target, visible=vis)
    if "joints3d" in out:
        cs = cell_size(crop.to(torch.float64), data.hw).mean(-1)
        ref = ref_bones
        if data.joints3d_gt is not None:
            from .losses import bone_lengths

            ref = bone_lengths(torch.from_numpy(data.joints3d_gt[idx].astype(np.float64)), data.skeleton)
        kw.update(
            Y=out["joints3d"],
            uv_gt=gt,
            rig=prep.rig64,
            cell_px=cs,
            ref_lengths=ref,
            skeleton=data.skeleton,
            angle_features=angle_f,
            gmms=gmms,
        )
    return total_loss(config.loss, **kw)


@torch.no_grad()
def evaluate_loss(model, prep: Prepared, config, angle_f=None, gmms=None, ref_bones=None, batch: int = 16) -> float:
    model.eval()
    tot, n = 0.0, prep.data.n_frames
    for s in range(0, n, batch):
        idx = np.arange(s, min(n, s + batch))
        loss, _ = _step_loss(model, prep, idx, config, angle_f, gmms, ref_bones)
        tot += float(loss) * len(idx)
    return tot / max(n, 1)


# ---------------------------------------------------------------------- apply
@torch.no_grad()
def run(model: RefineModel, data: HeatmapData, batch: int = 16, progress=None) -> dict:
    """Run a model over every frame: numpy ``keypoints (F, V, J, 2)`` px, ``confidence (F, V, J)``,
    ``raw_keypoints``, ``raw_confidence`` and, with an HT layer, ``joints3d (F, J, 3)`` mm."""
    check_compatible(model, data)
    prep = Prepared(data, rays=False)
    model.eval()
    outs: dict[str, list] = {}
    n = data.n_frames
    for s in range(0, n, batch):
        idx = np.arange(s, min(n, s + batch))
        hm, fe, crop, _ = prep.batch(idx)
        o = model(hm, fe, crop, prep.rig)
        for k in ("keypoints", "confidence", "raw_keypoints", "raw_confidence", "joints3d"):
            if k in o:
                outs.setdefault(k, []).append(o[k].detach().to(torch.float64).numpy())
        if progress is not None:
            progress(min(n, s + batch), n)
    res = {k: np.concatenate(v) for k, v in outs.items()}
    for a, c in (("keypoints", "confidence"), ("raw_keypoints", "raw_confidence")):
        miss = ~(res[c] > 1e-6)
        res[a][miss] = np.nan
        res[c][miss] = 0.0
    return res


def apply(model: RefineModel, data: HeatmapData, batch: int = 16, progress=None) -> tuple[Predictions, dict]:
    """Refined 2D keypoints as a :class:`Predictions` (rig and truth copied) and the raw outputs."""
    res = run(model, data, batch, progress)
    extra = {}
    if "joints3d" in res:
        extra["joints3d_refine_ht"] = res["joints3d"]
    pred = Predictions(
        res["keypoints"],
        res["confidence"],
        data.rig,
        data.skeleton,
        data.joints3d_gt,
        data.keypoints2d_gt,
        data.subject,
        data.action,
        data.frame_index,
        data.fps,
        extra,
        {"refined": True, "model_config": model.config.to_dict()},
    )
    return pred, res


def check_compatible(model: RefineModel, data: HeatmapData, where: str = "") -> None:
    sk = model.skeleton
    if not sk.same_as(data.skeleton):
        raise InputError(
            f"{where}the model was trained for skeleton '{sk.name}' ({sk.n_joints} joints) but the data "
            f"uses '{data.skeleton.name}' ({data.skeleton.n_joints} joints)"
        )
    C = data.features.shape[2] if data.features is not None else data.skeleton.n_joints
    if C != model.mvf.channels:
        raise InputError(f"{where}the model expects {model.mvf.channels} feature channels, the data has {C}")


# ---------------------------------------------------------------------- model files
def save_model(path, model: RefineModel, history: dict | None = None, provenance: dict | None = None) -> None:
    """Write a model file atomically (see module docstring)."""
    from ..io.atomic import atomic_path

    sk = model.skeleton
    obj = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_VERSION,
        "skeleton": sk.to_json(),
        "joint_names": list(sk.joint_names),
        "n_joints": sk.n_joints,
        "channels": int(model.mvf.channels),
        "config": json.dumps(model.config.to_dict()),
        "ht": None if model.ht is None else model.ht.config(),
        "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
        "history": json.dumps(history or {}),
        "provenance": json.dumps(provenance or {}),
    }
    with atomic_path(path, suffix=".pt") as tmp:
        torch.save(obj, str(tmp))


def _first_line(e: BaseException, n: int) -> str:
    """The first line of an exception's message, at most ``n`` characters ('' -> its type)."""
    lines = str(e).splitlines()
    return (lines[0] if lines else "empty or unreadable file")[:n]


def load_model(path, skeleton: Skeleton | None = None) -> tuple[RefineModel, dict]:
    """Read a model file; returns ``(model, info)``.  ``skeleton``: raise if the model's differs."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such model file")
    try:
        obj = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as e:
        raise InputError(f"{p}: not a ppp refine model file ({type(e).__name__}: {_first_line(e, 120)})") from None
    if not isinstance(obj, dict) or obj.get("format") != MODEL_FORMAT:
        raise InputError(
            f"{p}: not a ppp refine model file (key 'format' is {obj.get('format') if isinstance(obj, dict) else None!r}, "
            f"expected '{MODEL_FORMAT}')"
        )
    if int(obj.get("format_version", -1)) > MODEL_VERSION:
        raise InputError(f"{p}: model format version {obj['format_version']} is newer than this toolkit understands")
    missing = [k for k in ("skeleton", "config", "state_dict", "channels") if k not in obj]
    if missing:
        raise InputError(f"{p}: not a complete ppp refine model file (missing key(s) {', '.join(missing)})")
    sk = skeleton_from_json(obj["skeleton"], source=f"{p}: key 'skeleton'")
    if skeleton is not None and not skeleton.same_as(sk):
        raise InputError(
            f"{p}: the model was trained for skeleton '{sk.name}' ({sk.n_joints} joints) but the data "
            f"uses '{skeleton.name}' ({skeleton.n_joints} joints)"
        )
    config = RefineConfig.from_dict(json.loads(obj["config"]))
    sd = obj["state_dict"]
    ht = None
    if obj.get("ht"):
        ht = _empty_ht(sk, obj["ht"])
    model = RefineModel(sk, int(obj["channels"]), config, ht)
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as e:
        raise InputError(f"{p}: the weights do not fit the model they declare ({_first_line(e, 160)})") from None
    info = {
        "history": json.loads(obj.get("history", "{}")),
        "provenance": json.loads(obj.get("provenance", "{}")),
        "config": config.to_dict(),
    }
    return model, info


def _empty_ht(sk: Skeleton, info: dict) -> HTLayer:
    """An HT layer with placeholder operators (filled by ``load_state_dict``)."""
    hops = [int(s) for s in info["hops"]]
    pcas = {}
    for s in hops:
        n = 3 * sk.C(s).shape[0]
        pcas[s] = (np.zeros(n), np.zeros((0, n)))
    return HTLayer(
        sk,
        pcas,
        {s: 1.0 for s in hops},
        up=info["up"],
        rooting=info.get("rooting", "self"),
        normalization=info.get("normalization", "angle"),
        min_views=int(info.get("min_views", 2)),
        mean_pose=np.zeros(3 * sk.n_joints),
        robust=bool(info.get("robust", True)),
        robust_scale=float(info.get("robust_scale", 0.0087)),
        robust_iters=tuple(info.get("robust_iters", (4, 2))),
        robust_kernel=info.get("robust_kernel", "cauchy"),
    )
