"""Heatmap bookkeeping: crop/scale round trips are exact; soft-argmax finds a rendered peak."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ppp_toolkit.refine import data as D  # noqa: E402
from ppp_toolkit.refine.heatmaps import (  # noqa: E402
    cell_centers_image,
    heatmap_to_image,
    image_to_heatmap,
    keypoints_from_heatmaps,
    peak_value,
    render_gaussians,
    soft_argmax,
)


def test_crop_round_trip_exact():
    rng = np.random.default_rng(0)
    crop = torch.tensor(np.concatenate([rng.uniform(-50, 300, (5, 4, 2)), rng.uniform(400, 900, (5, 4, 2))], -1))
    uv = torch.tensor(rng.uniform(0, 1000, (5, 4, 17, 2)))
    for hw in ((64, 64), (64, 48), (17, 23)):
        xy = image_to_heatmap(uv, crop, hw)
        assert torch.allclose(heatmap_to_image(xy, crop, hw), uv, atol=1e-10, rtol=0)
        # numpy twins used by the benchmark renderer agree
        np.testing.assert_allclose(D.image_to_cells(uv.numpy(), crop.numpy(), *hw), xy.numpy(), atol=1e-10)
        np.testing.assert_allclose(D.cells_to_image(xy.numpy(), crop.numpy(), *hw), uv.numpy(), atol=1e-10)


def test_cell_centres_by_hand():
    # a 4 x 2 (W x H) heatmap over the box [0, 0, 8, 4]: cells are 2 px wide, centres at 1, 3, 5, 7
    crop = torch.tensor([0.0, 0.0, 8.0, 4.0], dtype=torch.float64)
    c = cell_centers_image(crop, (2, 4))
    assert c[:4, 0].tolist() == [1.0, 3.0, 5.0, 7.0]
    assert c[::4, 1].tolist() == [1.0, 3.0]
    assert image_to_heatmap(torch.tensor([[1.0, 1.0]], dtype=torch.float64), crop, (2, 4)).tolist() == [[0.0, 0.0]]


@pytest.mark.parametrize("power", [1.0, 2.0, 4.0, 8.0])
def test_soft_argmax_returns_rendered_pixel(power):
    """Render at a known image pixel; soft-argmax maps it back to < 0.05 px (here ~1e-6)."""
    rng = np.random.default_rng(1)
    crop = torch.tensor([[120.0, 80.0, 760.0, 720.0]], dtype=torch.float64)  # 10 px per cell
    uv = torch.tensor(rng.uniform(250, 600, (1, 6, 2)))
    hw = (64, 64)
    h = render_gaussians(image_to_heatmap(uv, crop, hw), hw, sigma=2.0)
    back = heatmap_to_image(soft_argmax(h, power), crop, hw)
    assert (back - uv).norm(dim=-1).max() < 0.05
    assert (back - uv).norm(dim=-1).max() < (1e-4 if power <= 4 else 1e-2)  # sigma / sqrt(power) >= 0.7 cells


def test_soft_argmax_float32_and_confidence():
    crop = torch.tensor([[0.0, 0.0, 640.0, 640.0]])
    uv = torch.tensor([[[300.3, 210.7]]])
    h = 0.7 * render_gaussians(image_to_heatmap(uv, crop, (64, 64)), (64, 64), 2.0)
    kp, conf = keypoints_from_heatmaps(h, crop)
    assert (kp - uv).norm() < 0.05
    assert 0.7 * np.exp(-0.5 / 8) <= float(conf) <= 0.7  # the peak sample of a sub-cell Gaussian


def test_render_nan_and_amplitude():
    xy = torch.tensor([[10.0, 12.0], [float("nan"), 3.0]])
    h = render_gaussians(xy, (32, 32), 2.0, amplitude=torch.tensor([0.5, 1.0]))
    assert float(h[1].abs().max()) == 0.0
    assert float(peak_value(h)[0]) == pytest.approx(0.5)
    assert h[0, 12, 10] == pytest.approx(0.5)


def test_soft_argmax_prefers_the_stronger_peak():
    xy = torch.tensor([[10.0, 10.0], [40.0, 40.0]])
    h = render_gaussians(xy, (64, 64), 2.0, amplitude=torch.tensor([1.0, 0.5])).sum(0)
    p1 = soft_argmax(h, 1.0)
    p8 = soft_argmax(h, 8.0)
    # a higher power approaches the arg-max: the weaker peak's pull shrinks like 0.5 ** power
    assert (p8 - xy[0]).norm() < (p1 - xy[0]).norm()
    assert (p8 - xy[0]).norm() < 0.2


def test_boxes_from_keypoints_square_and_margin():
    kp = np.array([[[[100.0, 200.0], [300.0, 600.0], [np.nan, np.nan]]]])  # (1, 1, 3, 2)
    box = D.boxes_from_keypoints(kp, margin=0.25)
    w, h = box[..., 2] - box[..., 0], box[..., 3] - box[..., 1]
    assert w == pytest.approx(h) and h == pytest.approx(400 * 1.5)
    assert (box[..., 0] + box[..., 2]) / 2 == pytest.approx(200.0)
    wide = D.boxes_from_keypoints(kp, margin=0.0, aspect=0.75)
    assert (wide[..., 2] - wide[..., 0]) / (wide[..., 3] - wide[..., 1]) == pytest.approx(0.75)
