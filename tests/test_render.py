"""PNG renders (evaluation/render.py): which fibers are drawn, where, and in which shade."""

import numpy as np
import torch

from ems_lightning.evaluation.render import overlay_fibers, render_comparison, render_viewpoints
from ems_lightning.geometry.camera import Camera
from ems_lightning.geometry.fibers import PaddedFibers


def _line(x: float, count: int, length: float = 0.2, t: int = 20) -> torch.Tensor:
    """``(t, 3)``: a vertical fiber at height 0.3–0.5, ``count`` valid points, padded with its tip."""
    pts = torch.zeros(t, 3)
    pts[:, 0] = x
    pts[:, 1] = 0.3 + torch.cat([torch.linspace(0, length, count), torch.full((t - count,), length)])
    pts[:, 2] = 1.0
    return pts


def _ink(img: np.ndarray) -> np.ndarray:
    return img.min(-1) < 250


def test_viewpoints_draw_every_drawable_fiber_and_skip_the_rest():
    left, right = _line(-0.3, 20), _line(0.3, 20)
    broken = _line(0.0, 20)
    broken[7] = float("nan")  # a non-finite point drops the whole fiber (its finite points aim the views)
    for fibers, counts in ((torch.stack([left, right]), [20, 20]), (torch.stack([left, broken, right]), [20] * 3)):
        sheet = render_viewpoints(PaddedFibers(fibers, torch.tensor(counts)))
        assert sheet.shape == (600, 480, 3)
        front = _ink(sheet[:200])
        cols = np.flatnonzero(front.any(0))
        assert cols.min() < 200 and cols.max() > 280 and not front[:, 230:250].any()  # one fiber each side
    single = render_viewpoints(PaddedFibers(_line(0.0, 1)[None], torch.tensor([1])))  # one point: no line
    assert (single == 255).all()
    empty = render_viewpoints(PaddedFibers(torch.zeros(0, 20, 3), torch.zeros(0, dtype=torch.long)))
    assert (empty == 255).all()


def _ink_ends(view: np.ndarray) -> tuple[int, int]:
    cols = np.flatnonzero(_ink(view).any(0))
    return int(cols.min()), int(cols.max())


def test_viewpoints_keep_lopsided_and_wide_fibers_on_the_canvas():
    """A dense brow on the left and one fiber far right (a photo's sparse brow, or a stray lock): the mean
    point sits near the dense side and would put the lone fiber 1.45 right of the view's axis, beyond
    the canvas' 0.91; the bounding box's centre keeps both, at the fixed focal. Fibers wider than the
    canvas can show at that focal are zoomed out until they fit, in all three views."""
    lopsided = torch.stack([_line(-0.6 + 0.005 * i, 20) for i in range(30)] + [_line(0.9, 20)])
    wide = torch.stack([_line(-1.3, 20), _line(1.3, 20)])
    for fibers in (lopsided, wide):
        sheet = render_viewpoints(PaddedFibers(fibers, torch.full((len(fibers),), 20)))
        for view in np.split(sheet, 3):
            first, last = _ink_ends(view)
            assert 5 <= first < 200 and 280 < last <= 474, (first, last)  # both ends drawn, off the edges
    # the lopsided pair needs no zoom: the front view keeps the fixed focal's scale (1.5 apart = 396 px)
    first, last = _ink_ends(render_viewpoints(PaddedFibers(lopsided, torch.full((31,), 20)))[:200])
    assert abs((last - first) - 1.5 * 2.2 * 480 / 4.0) < 6
    # the wide pair is zoomed out: 2.6 apart would be 686 px at the fixed focal, and spans < 480 here
    first, last = _ink_ends(render_viewpoints(PaddedFibers(wide, torch.full((2,), 20)))[:200])
    assert last - first < 460


def test_long_fibers_are_darker_and_short_ones_drawn_on_top():
    short, long = _line(-0.3, 20, length=0.06), _line(0.3, 4)
    img = render_viewpoints(PaddedFibers(torch.stack([short, long]), torch.tensor([20, 4])))[:200]
    left, right = img[:, :240][_ink(img[:, :240])], img[:, 240:][_ink(img[:, 240:])]
    assert right[:, 0].min() < left[:, 0].min()  # the long fiber is darker: arc length, not its point count
    # a long fiber running up and down one short segment three times, and that segment as a short fiber on
    # the same pixels: the short one's lighter shade covers the long one
    zigzag = _line(0.0, 20, length=0.06)
    t = torch.linspace(0, 3, 20)
    zigzag[:, 1] = 0.3 + 0.06 * torch.where(t % 2 <= 1, t % 2, 2 - t % 2)
    long_first = (torch.stack([zigzag, _line(0.0, 20, length=0.06)]), torch.tensor([20, 20]))
    short_first = (long_first[0].flip(0), long_first[1].flip(0))
    alone = render_viewpoints(PaddedFibers(zigzag[None], torch.tensor([20])))[:200]
    darkest_alone = alone[alone.min(-1) < 200][:, 0].min()
    for fibers, counts in (long_first, short_first):  # whatever the fiber order
        over = render_viewpoints(PaddedFibers(fibers, counts))[:200]
        core = over[over.min(-1) < 200]
        assert len(core) and core[:, 0].min() > darkest_alone + 50, (core[:, 0].min(), darkest_alone)


def test_comparison_sheet_puts_prediction_left_and_truth_right(tmp_path):
    pred = PaddedFibers(_line(-0.3, 20)[None], torch.tensor([20]))
    truth = PaddedFibers(_line(0.3, 20)[None], torch.tensor([20]))
    sheet = render_comparison(pred, truth, tmp_path / "sheet.png")
    assert sheet.shape == (600, 960, 3) and (tmp_path / "sheet.png").is_file()
    ink = _ink(sheet)
    ink[:22] = False  # the labels
    left_cols, right_cols = np.flatnonzero(ink[:200, :480].any(0)), np.flatnonzero(ink[:200, 480:].any(0))
    # both views aim at the truth: the prediction sits 0.6 to its left
    assert left_cols.mean() < 240 - 100 and abs(right_cols.mean() - 240) < 5


def test_comparison_sheet_shades_both_columns_on_one_length_scale(tmp_path):
    """A reconstruction of half the true length is lighter than the truth, not the darkest of its column."""
    half = PaddedFibers(_line(0.0, 20, length=0.1)[None], torch.tensor([20]))
    truth = PaddedFibers(_line(0.0, 20, length=0.2)[None], torch.tensor([20]))
    sheet = render_comparison(half, truth, tmp_path / "sheet.png")[22:200]
    pred_ink, truth_ink = sheet[:, :480][_ink(sheet[:, :480])], sheet[:, 480:][_ink(sheet[:, 480:])]
    assert pred_ink[:, 0].min() > truth_ink[:, 0].min() + 50


def test_overlay_draws_the_projection_over_the_image():
    cam = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 731.4, 384, 160)
    fiber = _line(0.1, 20)
    image = np.full((160, 384), 0.5)
    out = overlay_fibers(PaddedFibers(fiber[None], torch.tensor([20])), cam, image)
    assert out.shape == (160, 384, 3) and out.dtype == np.uint8
    changed = np.argwhere((out != 128).any(-1))
    uv = cam.P @ np.c_[fiber.numpy().astype(np.float64), np.ones(20)].T
    u = uv[0] / uv[2]
    assert len(changed) and abs(changed[:, 1].mean() - u.mean()) < 2
