"""A SimpleBaseline-style 2D pose network in plain torch (no torchvision).

Xiao, Wu, Wei, "Simple Baselines for Human Pose Estimation and Tracking", ECCV 2018:
a ResNet (depth 18, 34, 50, 101 or 152) without its classifier, three deconvolutions
(``ConvTranspose2d(k=4, s=2, p=1)`` to 256 channels, BatchNorm, ReLU) and a 1x1
convolution to ``J`` heatmaps.  Output stride 4: a ``256 x 256`` crop gives ``64 x 64``
heatmaps.  ``forward`` returns ``(heatmaps (N, J, H/4, W/4), features (N, 256, H/4, W/4))``
— the features (last deconvolution) feed MVF's matching layer.

Parameter names follow the reference implementation (``conv1``, ``bn1``, ``layer1..4``,
``deconv_layers``, ``final_layer``), so its checkpoints load with :func:`load_backbone`.
Images are expected normalised as for ImageNet (RGB, mean/std per channel).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from ..errors import InputError

DEPTHS = {
    18: ("basic", [2, 2, 2, 2]),
    34: ("basic", [3, 4, 6, 3]),
    50: ("bottleneck", [3, 4, 6, 3]),
    101: ("bottleneck", [3, 4, 23, 3]),
    152: ("bottleneck", [3, 8, 36, 3]),
}


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + idt)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + idt)


class SimpleBaseline(nn.Module):
    """ResNet-``depth`` + 3 deconvolutions + 1x1 conv -> ``n_joints`` heatmaps (see module doc)."""

    def __init__(self, depth: int = 50, n_joints: int = 17, deconv_channels: int = 256):
        super().__init__()
        if depth not in DEPTHS:
            raise InputError(f"backbone depth must be one of {sorted(DEPTHS)}, got {depth}")
        kind, layers = DEPTHS[depth]
        block = BasicBlock if kind == "basic" else Bottleneck
        self.depth, self.n_joints = depth, n_joints
        self.inplanes = 64
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._make_layer(block, 64, layers[0])
        self.layer2 = self._make_layer(block, 128, layers[1], 2)
        self.layer3 = self._make_layer(block, 256, layers[2], 2)
        self.layer4 = self._make_layer(block, 512, layers[3], 2)
        mods, c = [], self.inplanes
        for _ in range(3):
            mods += [
                nn.ConvTranspose2d(c, deconv_channels, 4, 2, 1, output_padding=0, bias=False),
                nn.BatchNorm2d(deconv_channels),
                nn.ReLU(inplace=True),
            ]
            c = deconv_channels
        self.deconv_layers = nn.Sequential(*mods)
        self.final_layer = nn.Conv2d(deconv_channels, n_joints, 1)
        self._init_weights()

    def _make_layer(self, block, planes, blocks, stride=1):
        down = None
        if stride != 1 or self.inplanes != planes * block.expansion:
            down = nn.Sequential(
                nn.Conv2d(self.inplanes, planes * block.expansion, 1, stride, bias=False),
                nn.BatchNorm2d(planes * block.expansion),
            )
        layers = [block(self.inplanes, planes, stride, down)]
        self.inplanes = planes * block.expansion
        layers += [block(self.inplanes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def _init_weights(self):
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.ConvTranspose2d):
                nn.init.normal_(m.weight, std=0.001)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.normal_(self.final_layer.weight, std=0.001)
        nn.init.zeros_(self.final_layer.bias)

    def forward(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        feats = self.deconv_layers(x)
        return self.final_layer(feats), feats


class ScriptedBackbone(nn.Module):
    """Wraps a user's TorchScript network returning heatmaps or (heatmaps, features)."""

    def __init__(self, module, n_joints: int | None = None):
        super().__init__()
        self.module = module
        self.n_joints = n_joints

    def forward(self, x):
        out = self.module(x)
        if isinstance(out, (tuple, list)):
            hm, feats = out[0], out[1] if len(out) > 1 else out[0]
        else:
            hm, feats = out, out
        return hm, feats


#: key prefixes of other releases of the same network: DataParallel's ``module.``, MMPose's
#: ``backbone.`` + ``keypoint_head.`` (0.x) / ``head.`` (1.x) around the same names
_PREFIXES = ("module.", "backbone.", "keypoint_head.", "head.")


def _strip(sd: dict) -> dict:
    if "state_dict" in sd and isinstance(sd["state_dict"], dict):
        sd = sd["state_dict"]
    out = {}
    for k, v in sd.items():
        changed = True
        while changed:
            changed = False
            for pre in _PREFIXES:
                if k.startswith(pre):
                    k, changed = k[len(pre) :], True
        out[k] = v
    return out


def infer_depth(sd: dict) -> int | None:
    """The ResNet depth of a SimpleBaseline state dict (from its block count and kind), or None."""
    blocks = {int(k.split(".")[1]) for k in sd if k.startswith("layer3.") and k.split(".")[1].isdigit()}
    layer2 = {int(k.split(".")[1]) for k in sd if k.startswith("layer2.") and k.split(".")[1].isdigit()}
    if not blocks:
        return None
    bottleneck = any(k.startswith("layer1.0.conv3.") for k in sd)
    n3, n2 = max(blocks) + 1, max(layer2, default=-1) + 1
    for depth, (kind, layers) in DEPTHS.items():
        if (kind == "bottleneck") == bottleneck and layers[2] == n3 and layers[1] == n2:
            return depth
    return None


def load_backbone(path, depth: int | None = 50, n_joints: int = 17) -> nn.Module:
    """A backbone from a TorchScript file or a state dict (``.pt``/``.pth``) of :class:`SimpleBaseline`.

    The state-dict keys are those of the published SimpleBaseline checkpoints (Xiao et al.'s
    ``pose_resnet_{50,101,152}``: ``conv1.weight``, ``layer1.0.conv1.weight``, ...,
    ``deconv_layers.0.weight``, ``final_layer.weight``; ``tests/refine/test_backbone_checkpoint.py``).
    A state dict may be nested under ``'state_dict'`` and carry DataParallel's ``module.``
    or MMPose's ``backbone.`` / ``keypoint_head.`` / ``head.`` prefixes; ``depth=None`` reads
    the depth from the keys.  Raises :class:`InputError` for a missing file, an unreadable
    one, or weights for another depth / joint count (naming the expected and the found shapes).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such backbone file")
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            m = torch.jit.load(str(p), map_location="cpu")
        return ScriptedBackbone(m, n_joints)
    except Exception:
        pass
    try:
        sd = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as e:
        raise InputError(f"{p}: neither a TorchScript file nor a torch state dict ({type(e).__name__}: {e})") from None
    if not isinstance(sd, dict):
        raise InputError(
            f"{p}: expected a state dict (a mapping of parameter names to tensors), got {type(sd).__name__}"
        )
    sd = _strip(sd)
    fw = sd.get("final_layer.weight")
    if fw is None:
        raise InputError(f"{p}: not a SimpleBaseline state dict (no key 'final_layer.weight')")
    if fw.shape[0] != n_joints:
        raise InputError(
            f"{p}: key 'final_layer.weight': the network predicts {fw.shape[0]} joints, expected {n_joints}"
        )
    if depth is None:
        depth = infer_depth(sd)
        if depth is None:
            raise InputError(f"{p}: cannot tell the ResNet depth from the keys (layer1..layer4); give --depth")
    net = SimpleBaseline(depth, n_joints, deconv_channels=fw.shape[1])
    try:
        missing, unexpected = net.load_state_dict(sd, strict=False)
    except RuntimeError as e:
        first = [ln.strip() for ln in str(e).splitlines() if "size mismatch" in ln][:1]
        raise InputError(
            f"{p}: weights do not fit a ResNet-{depth} SimpleBaseline ({first[0] if first else e}); is --depth right?"
        ) from None
    if missing or unexpected:
        raise InputError(
            f"{p}: weights do not fit a ResNet-{depth} SimpleBaseline "
            f"(missing {missing[:3]}{'...' if len(missing) > 3 else ''}, "
            f"unexpected {unexpected[:3]}{'...' if len(unexpected) > 3 else ''}); is --depth right?"
        )
    return net


@torch.no_grad()
def run_backbone(net: nn.Module, crops, batch: int = 16):
    """Heatmaps and features of image crops with a backbone (eval mode, no gradients).

    ``crops``: ``(N, 3, H_in, W_in)`` float array or tensor, ImageNet-normalised RGB.
    Returns numpy ``heatmaps (N, J, H, W)`` and ``features (N, C, H, W)`` float32 — reshape
    to ``(F, V, ...)`` and write them with :func:`ppp_toolkit.refine.data.write_heatmaps`
    (``crop`` = the image boxes the crops were cut from, ``data_specs/heatmaps.md``).
    """
    import numpy as np

    x = torch.as_tensor(np.asarray(crops, dtype=np.float32))
    if x.ndim != 4 or x.shape[1] != 3:
        raise InputError(f"crops: expected (N, 3, H, W) RGB images, got {tuple(x.shape)}")
    net.eval()
    hms, feats = [], []
    for s in range(0, x.shape[0], batch):
        h, f = net(x[s : s + batch])
        hms.append(h.numpy())
        feats.append(f.numpy())
    return np.concatenate(hms), np.concatenate(feats)
