"""SimpleBaseline backbone: shapes, state-dict and TorchScript loading, wrong joint count."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from ppp_toolkit.errors import InputError  # noqa: E402
from ppp_toolkit.refine.backbone import DEPTHS, SimpleBaseline, load_backbone  # noqa: E402


def test_shapes_resnet18():
    net = SimpleBaseline(18, 17).eval()
    with torch.no_grad():
        hm, feats = net(torch.zeros(2, 3, 64, 96))  # H x W divisible by 32
    assert hm.shape == (2, 17, 16, 24) and feats.shape == (2, 256, 16, 24)


def test_depths_build_the_reference_block_counts():
    assert DEPTHS[152] == ("bottleneck", [3, 8, 36, 3])
    net = SimpleBaseline(50, 17)
    assert len(net.layer3) == 6
    # the reference SimpleBaseline ResNet-50 has 34.0 M parameters
    assert sum(p.numel() for p in net.parameters()) == pytest.approx(34.0e6, rel=0.01)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_state_dict_and_torchscript_round_trip(tmp_path):
    torch.manual_seed(0)
    net = SimpleBaseline(18, 17).eval()
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        ref = net(x)[0]
    p = tmp_path / "w.pth"
    torch.save({"state_dict": {"module." + k: v for k, v in net.state_dict().items()}}, p)
    got = load_backbone(p, depth=18, n_joints=17).eval()
    with torch.no_grad():
        assert torch.allclose(got(x)[0], ref)
    ts = tmp_path / "net.ts"
    torch.jit.trace(net, x).save(str(ts))
    got = load_backbone(ts, n_joints=17).eval()
    with torch.no_grad():
        hm, feats = got(x)
    assert torch.allclose(hm, ref, atol=1e-6) and feats.shape[1] == 256


def test_bad_backbone_files(tmp_path):
    net = SimpleBaseline(18, 16)
    p = tmp_path / "w16.pth"
    torch.save(net.state_dict(), p)
    with pytest.raises(InputError, match="predicts 16 joints, expected 17"):
        load_backbone(p, depth=18, n_joints=17)
    with pytest.raises(InputError, match="is --depth right"):
        load_backbone(p, depth=50, n_joints=16)
    bad = tmp_path / "junk.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="neither a TorchScript file nor a torch state dict"):
        load_backbone(bad)
    with pytest.raises(InputError, match="no such backbone file"):
        load_backbone(tmp_path / "missing.pt")


def test_run_backbone_feeds_mvf(rig_s9):
    """Backbone outputs on image crops go straight into MVF (random weights: shapes only)."""
    import numpy as np

    from ppp_toolkit.refine.backbone import run_backbone
    from ppp_toolkit.refine.geometry import TorchRig
    from ppp_toolkit.refine.mvf import MVF

    torch.manual_seed(0)
    net = SimpleBaseline(18, 17)
    hm, feats = run_backbone(net, np.random.default_rng(0).normal(size=(8, 3, 64, 64)), batch=4)
    assert hm.shape == (8, 17, 16, 16) and feats.shape == (8, 256, 16, 16)
    F, V = 2, 4
    out = MVF(17, 256)(
        torch.from_numpy(hm).reshape(F, V, 17, 16, 16),
        torch.from_numpy(feats).reshape(F, V, 256, 16, 16),
        torch.tensor([[[300.0, 300.0, 700.0, 700.0]] * V] * F),
        TorchRig.from_rig(rig_s9),
    )
    assert out["keypoints"].shape == (F, V, 17, 2)
    with pytest.raises(InputError, match=r"\(N, 3, H, W\)"):
        run_backbone(net, np.zeros((2, 64, 64)))
