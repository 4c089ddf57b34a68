"""The backbone's state dict is key- and shape-compatible with the published SimpleBaseline
checkpoints (Xiao et al. 2018, ``pose_resnet_{50,101,152}``, 17 joints): a state dict is built
here from the published architecture alone (torchvision ResNet names + ``deconv_layers`` +
``final_layer``, no ``num_batches_tracked`` as in the torch-0.4 era files) and loaded strictly.
Also: ``ppp refine heatmaps`` refuses to run without ``--weights``."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from typer.testing import CliRunner  # noqa: E402

from ppp_toolkit.cli.main import app  # noqa: E402
from ppp_toolkit.errors import InputError  # noqa: E402
from ppp_toolkit.refine.backbone import SimpleBaseline, infer_depth, load_backbone  # noqa: E402

#: Bottleneck blocks per stage of the published networks (He et al. 2016, Table 1)
BLOCKS = {50: [3, 4, 6, 3], 101: [3, 4, 23, 3], 152: [3, 8, 36, 3]}


def _bn(sd, name, c):
    for k in ("weight", "bias", "running_mean", "running_var"):
        sd[f"{name}.{k}"] = (c,)


def published_shapes(depth: int, n_joints: int = 17) -> dict:
    """Key -> shape of a published SimpleBaseline ResNet-``depth`` checkpoint (pose_resnet)."""
    sd: dict = {"conv1.weight": (64, 3, 7, 7)}
    _bn(sd, "bn1", 64)
    inplanes = 64
    for stage, (planes, n) in enumerate(zip((64, 128, 256, 512), BLOCKS[depth]), start=1):
        for b in range(n):
            p = f"layer{stage}.{b}"
            sd[f"{p}.conv1.weight"] = (planes, inplanes, 1, 1)
            _bn(sd, f"{p}.bn1", planes)
            sd[f"{p}.conv2.weight"] = (planes, planes, 3, 3)
            _bn(sd, f"{p}.bn2", planes)
            sd[f"{p}.conv3.weight"] = (planes * 4, planes, 1, 1)
            _bn(sd, f"{p}.bn3", planes * 4)
            if b == 0:
                sd[f"{p}.downsample.0.weight"] = (planes * 4, inplanes, 1, 1)
                _bn(sd, f"{p}.downsample.1", planes * 4)
            inplanes = planes * 4
    c = inplanes
    for i in (0, 3, 6):  # ConvTranspose2d(c, 256, 4, 2, 1, bias=False), BatchNorm2d, ReLU
        sd[f"deconv_layers.{i}.weight"] = (c, 256, 4, 4)
        _bn(sd, f"deconv_layers.{i + 1}", 256)
        c = 256
    sd["final_layer.weight"] = (n_joints, 256, 1, 1)
    sd["final_layer.bias"] = (n_joints,)
    return sd


def _random(shapes: dict, seed: int = 0, device: str = "cpu") -> dict:
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for k, s in shapes.items():
        if device == "meta":  # keys and shapes only (ResNet-101/152: fast)
            sd[k] = torch.empty(s, device="meta")
        else:
            sd[k] = (
                torch.rand(s, generator=g) + 0.5 if k.endswith("running_var") else torch.randn(s, generator=g) * 0.01
            )
    return sd


@pytest.mark.parametrize("depth", [50, 101, 152])
def test_published_checkpoint_layout_loads_strictly(depth, tmp_path):
    shapes = published_shapes(depth)
    device = "cpu" if depth == 50 else "meta"
    with torch.device(device):
        net = SimpleBaseline(depth, 17)
    ours = {k: tuple(v.shape) for k, v in net.state_dict().items() if not k.endswith("num_batches_tracked")}
    assert ours == shapes  # the same keys and the same shapes, nothing more or less
    sd = _random(shapes, device=device)
    # strict: every key of the file used, every parameter and buffer of ours set (no num_batches_tracked
    # in the file: BatchNorm fills it in, as for a torch-0.4 checkpoint)
    net.load_state_dict(sd, strict=True, assign=device == "meta")
    assert infer_depth(sd) == depth
    if depth == 50:  # through the file loader, as MMPose saves it (prefixed keys nested under 'state_dict')
        mm = {
            ("backbone." + k if not k.startswith(("deconv", "final")) else "keypoint_head." + k): v
            for k, v in sd.items()
        }
        torch.save({"state_dict": mm}, tmp_path / "mmpose.pth")
        m = load_backbone(tmp_path / "mmpose.pth", depth=None)  # the depth read from the keys
        assert m.depth == 50 and torch.equal(m.layer4[2].conv3.weight, sd["layer4.2.conv3.weight"])
        with torch.no_grad():
            hm, feats = m.eval()(torch.zeros(1, 3, 256, 192))
        assert hm.shape == (1, 17, 64, 48) and feats.shape == (1, 256, 64, 48)


def test_wrong_depth_is_named(tmp_path):
    torch.save(SimpleBaseline(18, 17).state_dict(), tmp_path / "r18.pth")
    with pytest.raises(InputError, match="ResNet-34"):
        load_backbone(tmp_path / "r18.pth", depth=34)
    assert load_backbone(tmp_path / "r18.pth", depth=None).depth == 18


def test_refine_heatmaps_refuses_without_weights(tmp_path):
    r = CliRunner().invoke(
        app, ["refine", "heatmaps", "a.mp4", "b.mp4", "--rig", "c.toml", "--out", str(tmp_path / "h.npz")]
    )
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--weights" in lines[0] and "random weights" in lines[0], r.output
    assert not (tmp_path / "h.npz").exists()


def test_crop_image_follows_the_heatmap_bookkeeping():
    pytest.importorskip("cv2")
    import numpy as np

    from ppp_toolkit.refine.video import IMAGENET_MEAN, IMAGENET_STD, crop_image

    img = np.zeros((200, 300, 3), np.uint8)
    img[117:124, 177:184] = 255  # a 7 x 7 px square centred on column u = 180, row v = 120
    box = (100.0, 40.0, 260.0, 200.0)  # 160 x 160 px -> 40 x 40 input: 4 px per input pixel
    x = crop_image(img, box, (40, 40))
    assert x.shape == (3, 40, 40)
    rgb = x.transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN
    # input pixel c samples image column u = x0 + (c + 0.5) s: the square (u 177..183) covers c = 19, 20 only
    bright = rgb.sum(-1) > 1.5
    assert set(np.nonzero(bright.any(0))[0]) == {19, 20} and set(np.nonzero(bright.any(1))[0]) == {19, 20}
    assert np.allclose(rgb[:, :2], 0, atol=1e-6)  # outside the dot: black


def test_refine_heatmaps_on_a_written_clip(data, tmp_path):
    pytest.importorskip("mediapipe")
    import numpy as np

    from ppp_toolkit.refine.data import read_heatmaps
    from tests.test_detect import demo_clip

    vids = demo_clip(data, tmp_path, n=2)
    w = tmp_path / "r18.pth"
    torch.manual_seed(0)
    torch.save(SimpleBaseline(18, 17).state_dict(), w)  # your own weights: any depth loads
    out = tmp_path / "hm.npz"
    calib = data / "pose2sim-demo" / "calibration.toml"
    r = CliRunner().invoke(
        app,
        ["refine", "heatmaps", *map(str, vids), "--rig", str(calib), "--weights", str(w), "--input-size", "64x96",
         "--out", str(out), "--threads", "1"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    d = read_heatmaps(out)
    assert d.heatmaps.shape == (2, 4, 17, 24, 16) and d.skeleton.name == "coco17"
    # the boxes hold the person: BlazePose's (COCO-ordered) landmarks lie inside them
    kp = d.keypoints2d
    inside = (kp[..., 0] >= d.crop[..., None, 0]) & (kp[..., 0] <= d.crop[..., None, 2])
    inside &= (kp[..., 1] >= d.crop[..., None, 1]) & (kp[..., 1] <= d.crop[..., None, 3])
    assert inside[np.isfinite(kp[..., 0])].mean() > 0.95


@pytest.mark.parametrize("flag", ["--depth", "--margin", "--max-frames", "--batch-size", "--threads"])
def test_refine_heatmaps_numeric_options_refuse_minus_one(tmp_path, flag):
    pytest.importorskip("mediapipe")  # the checks run after the extra is found
    argv = ["refine", "heatmaps", "a.mp4", "b.mp4", "--rig", "c.toml", "--weights", "w.pth", "--out"]
    r = CliRunner().invoke(app, [*argv, str(tmp_path / "h.npz"), flag, "-1"])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {flag}"), r.output
