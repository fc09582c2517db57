"""The RootFinder's cell-count loss: the paper's pixel MSE at [1], exact counts on coarser cells."""

import pytest
import torch
import torch.nn.functional as F

from ems_lightning.errors import ConfigError
from ems_lightning.modules.density_loss import cell_count_mse, cell_counts, check_cell_sizes
from ems_lightning.modules.rootfinder import RootFinderModule


def _maps(shape=(2, 1, 13, 22), seed=0):
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=gen), torch.rand(shape, generator=gen)


def test_one_pixel_cells_are_the_papers_pixel_mse():
    pred, target = _maps()
    assert torch.allclose(cell_count_mse(pred, target, [1]), F.mse_loss(pred, target))


@pytest.mark.parametrize("cell", [2, 3, 5, 13, 30])
def test_cell_counts_match_a_loop_over_cells_and_keep_every_total(cell):
    """Cells start at the top-left corner; the partial ones at the bottom and right hold what lies in them."""
    density = _maps()[0]
    counts = cell_counts(density, cell)
    h, w = density.shape[-2:]
    rows, cols = -(-h // cell), -(-w // cell)
    assert counts.shape == (2, 1, rows, cols)
    for i in range(rows):
        for j in range(cols):
            block = density[..., i * cell:(i + 1) * cell, j * cell:(j + 1) * cell].sum((-2, -1))
            assert torch.allclose(counts[..., i, j], block, atol=1e-5)
    assert torch.allclose(counts.sum((2, 3)), density.sum((2, 3)), atol=1e-4)


def test_a_hand_computed_case():
    """4×4 maps, cells of 1 and 2. The prediction moves one root's worth of density (1.0) by one
    pixel inside a 2×2 cell: the pixel term is 2/16, the cell term 0, so L = 0.125. Moving it
    across cells instead adds (1² + 1²) / 4 cells / 2² = 0.125 for the 2-px cells."""
    target = torch.zeros(1, 1, 4, 4)
    target[..., 0, 0] = 1.0
    within = torch.zeros(1, 1, 4, 4)
    within[..., 1, 1] = 1.0
    across = torch.zeros(1, 1, 4, 4)
    across[..., 0, 2] = 1.0
    assert cell_count_mse(within, target, [1, 2]).item() == pytest.approx(0.125)
    assert cell_count_mse(across, target, [1, 2]).item() == pytest.approx(0.25)
    assert cell_count_mse(target, target, [1, 2, 3]).item() == 0.0


def test_a_coarse_cell_weighs_a_smooth_error_more_than_the_pixel_term_and_noise_about_the_same():
    """The point of the loss: a constant offset (an error in the layout at every scale) costs k² more
    on k-px cells, while zero-mean pixel noise costs about the same at every cell size."""
    base = torch.zeros(1, 1, 48, 48)
    offset = base + 0.1
    ratio = (cell_count_mse(offset, base, [8]) / cell_count_mse(offset, base, [1])).item()
    assert ratio == pytest.approx(64.0, rel=1e-5)
    noise = torch.randn(1, 1, 48, 48, generator=torch.Generator().manual_seed(0)) * 0.1
    ratio = (cell_count_mse(noise, base, [8]) / cell_count_mse(noise, base, [1])).item()
    assert 0.4 < ratio < 2.5


def test_maps_of_different_shapes_are_refused():
    with pytest.raises(ValueError, match="differ in shape"):
        cell_count_mse(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 5), [1])


@pytest.mark.parametrize(("sizes", "message"), [
    ([], "at least one cell size"),
    ([1, 0], "positive integers"),
    ([1, 2.5], "positive integers"),
    ([True], "positive integers"),
    ([1, 4, 1], "twice"),
    (3, "must be a list"),
])
def test_bad_cell_sizes_name_the_config_key(sizes, message):
    with pytest.raises(ConfigError, match=rf"module\.params\.loss_cell_sizes.*{message}"):
        check_cell_sizes(sizes)
    with pytest.raises(ConfigError, match=message):
        RootFinderModule(base_channels=4, depth=2, loss_cell_sizes=sizes)


def test_the_module_trains_on_the_cell_loss_and_logs_the_pixel_mse_beside_it(monkeypatch):
    module = RootFinderModule(base_channels=4, depth=2, density_scale=10.0, loss_cell_sizes=(1, 4))
    assert module.hparams.loss_cell_sizes == [1, 4]  # a plain list in the checkpoint's hyper-parameters
    logged = {}
    monkeypatch.setattr(module, "log", lambda name, value, **kwargs: logged.__setitem__(name, value))
    density = torch.rand(2, 1, 16, 24, generator=torch.Generator().manual_seed(0)) * 0.05
    output = torch.randn(2, 1, 16, 24, generator=torch.Generator().manual_seed(1))
    module.net.forward = lambda x: output.clone()
    loss, _ = module._step({"orientation": torch.zeros(2, 3, 16, 24), "density": density}, "val")
    target = 10.0 * density
    assert torch.allclose(loss, F.mse_loss(output, target) + F.mse_loss(cell_counts(output, 4),
                                                                         cell_counts(target, 4)) / 16)
    assert torch.allclose(logged["val/pixel_mse"], F.mse_loss(output, target))
    assert logged["val/loss"] is loss
