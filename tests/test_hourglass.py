"""The stacked Hourglass encoder and the per-point MLP decoder: shapes, gradients, norms, arguments."""

import pytest
import torch

from ems_lightning.errors import ConfigError
from ems_lightning.nets import PointMLP, StackedHourglass

PAPER_MLP = [277, 1024, 512, 256, 128, 3]


def small_hg(**kwargs) -> StackedHourglass:
    args = {"num_stacks": 2, "depth": 3, "width": 16, "out_channels": 8, "num_groups": 4}
    args.update(kwargs)
    return StackedHourglass(**args)


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# --- StackedHourglass -----------------------------------------------------------------------------


@pytest.mark.parametrize("num_stacks", [1, 3])
def test_one_feature_map_per_stack(num_stacks):
    net = small_hg(num_stacks=num_stacks, depth=2).eval()
    with torch.no_grad():
        outs = net(torch.randn(2, 3, 32, 32))
    assert isinstance(outs, list) and len(outs) == num_stacks
    assert all(o.shape == (2, 8, 8, 8) for o in outs)


@pytest.mark.parametrize(("h", "w"), [(37, 53), (160, 384), (1, 1), (5, 130)])
@pytest.mark.parametrize("stem_stride", [1, 2, 4])
def test_output_size_rule_any_size(h, w, stem_stride):
    net = small_hg(stem_stride=stem_stride, width=8, num_stacks=1).eval()
    with torch.no_grad():
        outs = net(torch.randn(1, 3, h, w))
    expected = (-(-h // stem_stride), -(-w // stem_stride))
    assert net.stride == stem_stride
    assert net.multiple == stem_stride * 2**3
    assert net.output_size(h, w) == expected
    assert outs[0].shape == (1, 8, *expected)
    assert torch.isfinite(outs[0]).all()


def test_odd_and_cpu_sizes_stride_4():
    net = small_hg(padding_mode="replicate").eval()
    with torch.no_grad():
        assert [o.shape for o in net(torch.randn(1, 3, 37, 53))] == [(1, 8, 10, 14)] * 2
        assert [o.shape for o in net(torch.randn(1, 3, 160, 384))] == [(1, 8, 40, 96)] * 2


def test_bilinear_upsampling():
    """The same weights with bilinear instead of nearest upsampling: the same shapes, other features."""
    torch.manual_seed(0)
    net = small_hg(upsample="bilinear").eval()
    nearest = small_hg(upsample="nearest").eval()
    nearest.load_state_dict(net.state_dict())
    x = torch.randn(1, 3, 37, 53)
    with torch.no_grad():
        outs, ref = net(x), nearest(x)
    assert [o.shape for o in outs] == [(1, 8, 10, 14)] * 2
    assert not torch.allclose(outs[-1], ref[-1], atol=1e-4)


def test_gradients_flow_from_every_stack_output():
    torch.manual_seed(0)
    net = small_hg(num_stacks=3, depth=2)
    x = torch.randn(2, 3, 24, 40, requires_grad=True)
    outs = net(x)
    for k, out in enumerate(outs):
        params = [p for hg in net.hourglasses for p in hg.parameters()]
        grads = torch.autograd.grad(out.square().mean(), [x, *params], retain_graph=True, allow_unused=True)
        assert grads[0] is not None and grads[0].abs().sum() > 0, f"stack {k}: no gradient at the input"
        offset = 1
        for j, hg in enumerate(net.hourglasses):
            g = grads[offset : offset + len(list(hg.parameters()))]
            offset += len(g)
            reached = any(t is not None and t.abs().sum() > 0 for t in g)
            # stack k's output depends on hourglasses 0..k and on none after it
            assert reached == (j <= k), (k, j)


def test_every_parameter_gets_a_gradient():
    net = small_hg(num_stacks=2, depth=2)
    sum(o.square().mean() for o in net(torch.randn(2, 3, 16, 24))).backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name


def test_group_norm_only_and_group_count_rule():
    net = small_hg(width=24, num_groups=16)
    norms = [m for m in net.modules() if isinstance(m, torch.nn.modules.batchnorm._NormBase)]
    assert not norms, "no BatchNorm/InstanceNorm expected"
    gns = [m for m in net.modules() if isinstance(m, torch.nn.GroupNorm)]
    assert gns
    for gn in gns:
        assert gn.num_channels % gn.num_groups == 0
        # the largest divisor of the channel count that is <= 16
        best = max(g for g in range(1, 17) if gn.num_channels % g == 0)
        assert gn.num_groups == best
    assert {gn.num_channels: gn.num_groups for gn in gns} == {6: 6, 12: 12, 24: 12}


def expected_paper_params(in_ch=3, stacks=4, depth=4, c=256, out=256) -> int:
    """Closed-form parameter count of the architecture described in the module docstring."""

    def res(cin, cout):
        mid = cout // 2
        n = 2 * cin + cin * mid + 2 * mid + 9 * mid * mid + 2 * mid + mid * cout + cout
        return n + (0 if cin == cout else cin * cout + cout)

    c4, c2 = c // 4, c // 2
    stem = in_ch * c4 * 49 + 2 * c4 + res(c4, c2) + res(c2, c2) + res(c2, c)
    hourglass = (3 * depth + 1) * res(c, c)
    stack = hourglass + res(c, c) + c * c + 2 * c + c * out + out
    remap = (c * c + c) + (out * c + c)
    return stem + stacks * stack + (stacks - 1) * remap


def test_paper_config_parameter_count_and_tiny_forward():
    net = StackedHourglass(in_channels=3, num_stacks=4, depth=4, width=256, out_channels=256).eval()
    count = n_params(net)
    assert count == expected_paper_params() == 13_273_408
    assert 5_000_000 < count < 30_000_000  # PIFu's 4-stack HGFilter is in the same range
    with torch.no_grad():
        outs = net(torch.randn(1, 3, 9, 23))  # padded to 64 × 64 inside
    assert [o.shape for o in outs] == [(1, 256, 3, 6)] * 4


def test_hourglass_rejects_wrong_input_shape():
    net = small_hg()
    with pytest.raises(ValueError, match="StackedHourglass expects"):
        net(torch.randn(1, 4, 16, 16))


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"num_stacks": 0}, "num_stacks"),
        ({"depth": 0}, "depth"),
        ({"width": -1}, "width"),
        ({"in_channels": 0}, "in_channels"),
        ({"out_channels": 2.5}, "out_channels"),
        ({"num_groups": 0}, "num_groups"),
        ({"stem_stride": 3}, "stem_stride"),
        ({"stem_stride": 8}, "stem_stride"),
        ({"upsample": "bicubic"}, "upsample"),
        ({"padding_mode": "zeros"}, "padding_mode"),
        ({"depth": True}, "depth"),
    ],
)
def test_hourglass_invalid_arguments(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        small_hg(**kwargs)


def test_hourglass_message_format():
    with pytest.raises(ConfigError, match=r"num_stacks must be an integer >= 1, got 0"):
        StackedHourglass(num_stacks=0)


# --- PointMLP -------------------------------------------------------------------------------------


def test_point_mlp_paper_channels():
    mlp = PointMLP(PAPER_MLP)
    y = mlp(torch.randn(2, 277, 100))
    assert y.shape == (2, 3, 100)
    assert mlp.in_channels == 277 and mlp.out_channels == 3
    assert [m.in_channels for m in mlp.layers] == PAPER_MLP[:-1]
    assert [m.out_channels for m in mlp.layers] == PAPER_MLP[1:]


def test_point_mlp_refeed_in_channels():
    mlp = PointMLP(PAPER_MLP, refeed_input=True)
    ins = [m.in_channels for m in mlp.layers]
    assert ins == [277, 1024 + 277, 512 + 277, 256 + 277, 128 + 277]
    assert [m.out_channels for m in mlp.layers] == PAPER_MLP[1:]
    assert mlp(torch.randn(2, 277, 10)).shape == (2, 3, 10)


def test_point_mlp_refeed_really_feeds_the_input():
    torch.manual_seed(0)
    mlp = PointMLP([6, 8, 8, 2], refeed_input=True)
    with torch.no_grad():  # cut the first layer off: only the refed input can reach the output
        mlp.layers[0].weight.zero_()
        mlp.layers[0].bias.zero_()
        mlp.layers[1].weight[:, :8].zero_()
    x = torch.randn(1, 6, 5, requires_grad=True)
    mlp(x).sum().backward()
    assert x.grad.abs().sum() > 0


def test_point_mlp_points_are_independent_without_norm():
    torch.manual_seed(0)
    mlp = PointMLP([5, 16, 16, 3], refeed_input=True).eval()
    x = torch.randn(2, 5, 7)
    with torch.no_grad():
        full = mlp(x)
        single = torch.cat([mlp(x[:, :, i : i + 1]) for i in range(7)], dim=2)
    torch.testing.assert_close(full, single)


@pytest.mark.parametrize("activation", ["leaky_relu", "relu"])
@pytest.mark.parametrize("norm", ["none", "group"])
def test_point_mlp_activation_and_norm(activation, norm):
    mlp = PointMLP([5, 12, 6, 2], activation=activation, norm=norm, num_groups=4)
    assert mlp(torch.randn(3, 5, 9)).shape == (3, 2, 9)
    # a one-hidden-layer MLP with identity weights shows its activation: relu zeroes negatives, leaky keeps 1 %
    probe = PointMLP([2, 2, 2], activation=activation)
    with torch.no_grad():
        for layer in probe.layers:
            layer.weight.copy_(torch.eye(2)[:, :, None])
            layer.bias.zero_()
        y = probe(torch.tensor([[[-1.0], [2.0]]]))[0, :, 0]
    torch.testing.assert_close(y, torch.tensor([0.0 if activation == "relu" else -0.01, 2.0]))
    gns = [m for m in mlp.modules() if isinstance(m, torch.nn.GroupNorm)]
    if norm == "group":
        assert [(g.num_groups, g.num_channels) for g in gns] == [(4, 12), (3, 6)]
    else:
        assert not gns


def test_point_mlp_final_activations():
    torch.manual_seed(0)
    x = 10 * torch.randn(2, 4, 50)
    y = PointMLP([4, 16, 3], final_activation="normalize")(x)
    torch.testing.assert_close(y.norm(dim=1), torch.ones(2, 50))
    zero = PointMLP([4, 3], final_activation="normalize")
    with torch.no_grad():
        zero.layers[0].weight.zero_()
        zero.layers[0].bias.zero_()
    assert torch.isfinite(zero(x)).all()  # eps keeps a zero vector finite
    s = PointMLP([4, 16, 1], final_activation="sigmoid")(x)
    assert ((s >= 0) & (s <= 1)).all()
    t = PointMLP([4, 16, 1], final_activation="tanh")(x)
    assert ((t >= -1) & (t <= 1)).all()
    assert PointMLP([4, 16, 1], final_activation="none")(x).shape == (2, 1, 50)


def test_point_mlp_rejects_wrong_input_shape():
    with pytest.raises(ValueError, match="PointMLP expects"):
        PointMLP([4, 2])(torch.randn(4, 10))


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"channels": [5]}, "channels"),
        ({"channels": []}, "channels"),
        ({"channels": 5}, "channels"),
        ({"channels": "53"}, "channels"),
        ({"channels": [5, 0, 3]}, r"channels\[1\]"),
        ({"channels": [5, -2]}, r"channels\[1\]"),
        ({"channels": [5.0, 3]}, r"channels\[0\]"),
        ({"channels": [5, 3], "activation": "gelu"}, "activation"),
        ({"channels": [5, 3], "norm": "batch"}, "norm"),
        ({"channels": [5, 3], "final_activation": "softmax"}, "final_activation"),
        ({"channels": [5, 3], "num_groups": 0}, "num_groups"),
        ({"channels": [5, 3], "eps": 0.0}, "eps"),
    ],
)
def test_point_mlp_invalid_arguments(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        PointMLP(**kwargs)
