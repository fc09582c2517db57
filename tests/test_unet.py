"""The plain U-Net: shapes for any size, norms, upsampling, gradients, determinism, activations."""

import pytest
import torch

from ems_lightning.errors import ConfigError
from ems_lightning.nets import UNet


@pytest.mark.parametrize(("h", "w"), [(37, 53), (160, 384), (16, 16), (1, 1), (5, 130)])
def test_output_shape_any_size(h, w):
    net = UNet(in_channels=4, out_channels=1, base_channels=4, depth=4).eval()
    with torch.no_grad():
        y = net(torch.randn(2, 4, h, w))
    assert y.shape == (2, 1, h, w)


@pytest.mark.parametrize("norm", ["batch", "group", "none"])
@pytest.mark.parametrize("upsample", ["bilinear", "transpose"])
def test_norms_and_upsampling(norm, upsample):
    net = UNet(in_channels=3, out_channels=2, base_channels=4, depth=3, norm=norm, upsample=upsample)
    y = net(torch.randn(2, 3, 37, 53))  # train mode: batch norm needs B > 1
    assert y.shape == (2, 2, 37, 53)
    assert torch.isfinite(y).all()
    has_bn = any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    has_gn = any(isinstance(m, torch.nn.GroupNorm) for m in net.modules())
    assert (has_bn, has_gn) == (norm == "batch", norm == "group")
    transposed = [m for m in net.modules() if isinstance(m, torch.nn.ConvTranspose2d)]
    assert len(transposed) == (3 if upsample == "transpose" else 0)  # one learned ×2 upsampling per level


def test_large_size_and_replicate_padding():
    net = UNet(in_channels=1, out_channels=1, base_channels=2, depth=4, padding_mode="replicate").eval()
    with torch.no_grad():
        assert net(torch.randn(1, 1, 600, 1500)).shape == (1, 1, 600, 1500)


def test_gradients_reach_every_parameter():
    net = UNet(in_channels=4, out_channels=1, base_channels=4, depth=3, norm="group")
    x = torch.randn(2, 4, 24, 40, requires_grad=True)
    net(x).square().mean().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    for name, p in net.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
    assert net.inc[0].weight.grad.abs().sum() > 0


def test_parameter_count_grows_with_base_channels():
    counts = [sum(p.numel() for p in UNet(base_channels=c, depth=3).parameters()) for c in (2, 4, 8)]
    assert counts[0] < counts[1] < counts[2]
    # and with depth
    assert sum(p.numel() for p in UNet(base_channels=4, depth=2).parameters()) < sum(
        p.numel() for p in UNet(base_channels=4, depth=3).parameters()
    )


def test_deterministic_in_eval_mode():
    torch.manual_seed(0)
    net = UNet(base_channels=4, depth=3, norm="batch").eval()
    x = torch.randn(2, 4, 37, 53)
    with torch.no_grad():
        a, b = net(x), net(x)
        single = net(x[:1])
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    torch.testing.assert_close(single, a[:1])  # eval: no batch statistics, samples are independent


def test_same_seed_same_weights():
    torch.manual_seed(3)
    a = UNet(base_channels=4, depth=2)
    torch.manual_seed(3)
    b = UNet(base_channels=4, depth=2)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)


@pytest.mark.parametrize("activation", ["softplus", "relu"])
def test_non_negative_activations(activation):
    net = UNet(base_channels=4, depth=2, final_activation=activation).eval()
    with torch.no_grad():
        y = net(torch.randn(2, 4, 20, 30) * 10)
    assert (y >= 0).all()
    if activation == "softplus":
        assert (y > 0).all()


def test_depth_zero_is_a_plain_block():
    net = UNet(in_channels=2, out_channels=3, base_channels=4, depth=0).eval()
    with torch.no_grad():
        assert net(torch.randn(1, 2, 7, 9)).shape == (1, 3, 7, 9)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"norm": "layer"},
        {"final_activation": "sigmoid"},
        {"upsample": "nearest"},
        {"depth": -1},
        {"base_channels": 0},
        {"padding_mode": "zeros"},
        {"base_channels": 16.5},  # would build 16 channels while the checkpoint records 16.5
        {"depth": True},
        {"in_channels": "3"},
    ],
)
def test_bad_options_raise(kwargs):
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        UNet(**kwargs)


def test_wrong_input_channels():
    with pytest.raises(ValueError, match=r"\(B, 4, H, W\)"):
        UNet(base_channels=2, depth=1)(torch.zeros(1, 3, 8, 8))


def test_skip_connections_carry_the_input_past_a_dead_encoder():
    """With every down block's weights zeroed the bottleneck is constant; the output still follows the
    input only through the skips (a U-Net that dropped them would give one output for every input)."""
    torch.manual_seed(0)
    net = UNet(in_channels=3, out_channels=1, base_channels=4, depth=2, norm="none").eval()
    with torch.no_grad():
        for p in net.downs.parameters():
            p.zero_()
        a, b = torch.randn(2, 1, 3, 16, 24).unbind(0)
        assert not torch.allclose(net(a), net(b), atol=1e-4)
        assert torch.allclose(net(a), net(a))


@pytest.mark.parametrize("padding_mode", ["reflect", "replicate"])
def test_an_odd_size_is_padded_at_the_bottom_right_so_pixels_stay_aligned(padding_mode):
    """Output pixel (i, j) belongs to input pixel (i, j): the net on a 21x27 input equals the net on that
    input padded at the bottom and right to 24x28 (the multiple of 2**depth), cropped back. Padding at the
    top/left and cropping [:h, :w] would shift every output by the padding."""
    import torch.nn.functional as F

    torch.manual_seed(0)
    net = UNet(in_channels=3, out_channels=2, base_channels=4, depth=2, norm="none", padding_mode=padding_mode).eval()
    x = torch.randn(1, 3, 21, 27)
    padded = F.pad(x, (0, 1, 0, 3), mode=padding_mode)
    with torch.no_grad():
        assert torch.allclose(net(x), net(padded)[..., :21, :27], atol=1e-6)
        shifted = F.pad(x, (1, 0, 3, 0), mode=padding_mode)
        assert not torch.allclose(net(x), net(shifted)[..., 3:, 1:], atol=1e-3)
