"""Orienters: the bind/call contract, the oracle's exact tangents, the rule-based lift, the learned field."""

import numpy as np
import pytest
import torch

from ems_lightning.errors import ConfigError
from ems_lightning.geometry.camera import Camera, project
from ems_lightning.geometry.head import procedural_head
from ems_lightning.modules.checkpoints import MODULE_TYPE_KEY
from ems_lightning.modules.oripredictor import OriPredictorModule
from ems_lightning.registry import ORIENTERS
from ems_lightning.strategies.orienters import OrientationView, lateral_sign_rule

W, H = 256, 96
NORMAL_SAMPLES = 20_000
TINY = {"num_stacks": 2, "depth": 2, "width": 16, "out_channels": 16, "num_groups": 4, "mlp_channels": [37, 64, 3]}


def _field(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """A known growing-direction field on the skin: lateral and rising with height, tangent to the skin."""
    phi = 0.3 + 1.2 * (points[:, 1] - 0.2)
    ref = np.stack([np.sign(points[:, 0]) * np.cos(phi), np.sin(phi), np.zeros(len(points))], 1)
    t = ref - (ref * normals).sum(1, keepdims=True) * normals
    return t / np.linalg.norm(t, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def scene():
    """The procedural head seen slightly from above-right, with an orientation map rendered from ``_field``.

    The map is splatted from dense skin points (≈ 3 per pixel): each pixel holds the double angle of
    the projected field direction ``π(p + ε t) − π(p)`` of a skin point that projects into it.
    """
    head = procedural_head()
    cam = Camera.from_look_at([0.1, 0.55, 4.95], [0.0, 0.35, 0.95], 1.7 * W, W, H)
    xs, ys = np.meshgrid(np.linspace(-0.75, 0.75, 500), np.linspace(0.1, 0.55, 150))
    pts, nrm = head.front_points(np.stack([xs.ravel(), ys.ravel()], 1))
    t = _field(pts, nrm)
    uv, _ = project(pts, cam.P)
    d = project(pts + 1e-3 * t, cam.P)[0] - uv
    theta = np.arctan2(d[:, 1], d[:, 0])
    px = np.rint(uv).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
    px, theta = px[inside], theta[inside]
    image = np.zeros((3, H, W), np.float32)
    image[:, px[:, 1], px[:, 0]] = np.stack([np.ones_like(theta), np.cos(2 * theta), np.sin(2 * theta)])
    rng = np.random.default_rng(0)
    qxy = np.stack([rng.uniform(0.15, 0.68, 200) * rng.choice([-1, 1], 200), rng.uniform(0.18, 0.52, 200)], 1)
    q, qn = head.front_points(qxy)
    gt = _field(q, qn)
    fibers = q[:, None] + np.linspace(0.0, 0.05, 20)[None, :, None] * gt[:, None]  # straight, root first
    view = OrientationView(torch.from_numpy(image), cam, head, gt_fibers=torch.from_numpy(fibers).float())
    return view, torch.from_numpy(q).float(), gt, qn


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(1), -1.0, 1.0)))


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    module = OriPredictorModule(**TINY)
    ckpt = {"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}
    module.on_save_checkpoint(ckpt)
    path = tmp_path_factory.mktemp("ckpt") / "oripredictor.ckpt"
    torch.save(ckpt, path)
    return path, module.eval()


def _orienter(name: str, checkpoint=None):
    params = {
        "learned": {"checkpoint": str(checkpoint) if checkpoint else None},
        "oracle": {},
        "image_lift": {"normal_samples": NORMAL_SAMPLES},
    }[name]
    return ORIENTERS.get(name)(**params)


# --- the contract --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["learned", "oracle", "image_lift"])
def test_contract(name, scene, tiny_checkpoint):
    view, q, _, _ = scene
    field = _orienter(name, tiny_checkpoint[0]).bind(view)
    for points in (q, q.double(), q[:1]):
        d = field(points)
        assert isinstance(d, torch.Tensor) and d.shape == points.shape and d.dtype == torch.float32
        assert torch.allclose(d.norm(dim=-1), torch.ones(len(points)), atol=1e-5)
    assert field(q[:0]).shape == (0, 3)
    off = q + torch.tensor([0.0, 0.0, 0.02])  # off the skin and the fibers: still unit directions
    assert torch.allclose(field(off).norm(dim=-1), torch.ones(len(q)), atol=1e-5)
    assert torch.equal(field(q), field(q))  # deterministic
    with pytest.raises(ValueError, match="points of shape \\(m, 3\\)"):
        field(q[None])


# --- oracle --------------------------------------------------------------------------------------


def test_oracle_returns_exact_tangents_on_ground_truth_points():
    rng = np.random.default_rng(1)
    s = np.linspace(0, 1, 20)[None, :, None]
    roots = rng.uniform(-0.5, 0.5, (50, 1, 3))
    bend = rng.normal(0, 0.02, (50, 1, 3))
    fibers = roots + s * rng.normal(0, 0.05, (50, 1, 3)) + s**2 * bend  # curved, root first
    view = OrientationView(torch.zeros(3, 8, 8), Camera.from_look_at([0, 0, 5], [0, 0, 0], 10, 8, 8),
                           procedural_head(), gt_fibers=torch.from_numpy(fibers))
    field = ORIENTERS.get("oracle")().bind(view)
    seg = rng.integers(0, 19, 500)
    fib = rng.integers(0, 50, 500)
    t = rng.uniform(0.05, 0.95, (500, 1))
    a, b = fibers[fib, seg], fibers[fib, seg + 1]
    pts = torch.from_numpy(a + t * (b - a))
    expected = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    np.testing.assert_allclose(field(pts).numpy(), expected, atol=1e-6)


def test_oracle_needs_ground_truth_fibers(scene):
    view, *_ = scene
    bare = OrientationView(view.orientation, view.camera, view.head)
    with pytest.raises(ConfigError, match="ground-truth fibers"):
        ORIENTERS.get("oracle")().bind(bare)


# --- image_lift ----------------------------------------------------------------------------------


def test_image_lift_recovers_rendered_directions_tangent_to_the_skin(scene):
    view, q, gt, qn = scene
    d = ORIENTERS.get("image_lift")(normal_samples=NORMAL_SAMPLES).bind(view)(q).double().numpy()
    err = _angles_deg(d, gt)
    assert np.median(err) < 1.5 and err.max() < 5.0, (np.median(err), err.max())
    # tangent to the skin: exactly ⊥ the normals it uses, and within ~2° of the mesh's vertex normals
    _, normals, _ = view.head.brow_samples(NORMAL_SAMPLES, seed=0).closest(q.double().numpy(), exact_below=0.0)
    assert np.abs((d * normals).sum(1)).max() < 1e-5
    assert np.abs((d * qn).sum(1)).max() < 0.05


def test_image_lift_falls_back_to_the_lateral_tangent_off_the_mask(scene):
    view, q, _, _ = scene
    empty = OrientationView(torch.zeros_like(view.orientation), view.camera, view.head)
    d = ORIENTERS.get("image_lift")(normal_samples=NORMAL_SAMPLES).bind(empty)(q).double().numpy()
    _, n, _ = view.head.brow_samples(NORMAL_SAMPLES, seed=0).closest(q.double().numpy(), exact_below=0.0)
    lateral = np.zeros_like(n)
    lateral[:, 0] = np.sign(q[:, 0].numpy())
    expected = lateral - (lateral * n).sum(1, keepdims=True) * n
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(d, expected, atol=1e-5)


def test_lateral_sign_rule():
    t = torch.tensor([[1.0, 0.2, 0.0], [1.0, 0.2, 0.0], [0.0, -1.0, 0.0], [0.6, -0.8, 0.0], [-0.3, 0.95, 0.0]])
    p = torch.tensor([[0.5, 0.3, 1.0], [-0.5, 0.3, 1.0], [0.5, 0.3, 1.0], [0.0, 0.3, 1.0], [0.4, 0.3, 1.0]])
    out = lateral_sign_rule(t, p)
    assert out[0].tolist() == t[0].tolist()  # right brow: +x is lateral
    assert out[1].tolist() == (-t[1]).tolist()  # left brow: −x is lateral
    assert out[2].tolist() == [0.0, 1.0, 0.0]  # vertical: a tie, broken upward
    assert out[3].tolist() == (-t[3]).tolist()  # on the midline: up
    assert out[4].tolist() == (-t[4]).tolist()  # lateral wins over up with up_weight = 0 ...
    assert lateral_sign_rule(t, p, up_weight=1.0)[4].tolist() == t[4].tolist()  # ... not with up_weight = 1


# --- learned -------------------------------------------------------------------------------------


def test_learned_orienter_matches_the_module_and_encodes_once_per_view(scene, tiny_checkpoint):
    view, q, _, _ = scene
    path, module = tiny_checkpoint
    orienter = ORIENTERS.get("learned")(checkpoint=str(path))
    calls = []
    orienter.module.net.encoder.register_forward_hook(lambda *args: calls.append(1))
    field = orienter.bind(view)
    d1, d2 = field(q), field(q[:10])
    assert len(calls) == 1
    P = torch.as_tensor(view.camera.P, dtype=torch.float32)[None]
    ref = module.net.predict_directions(view.orientation[None], P, q)
    assert torch.allclose(d1, ref, atol=1e-5) and torch.allclose(d2, ref[:10], atol=1e-5)
    small_chunks = ORIENTERS.get("learned")(checkpoint=str(path), chunk=7).bind(view)
    assert torch.allclose(small_chunks(q), d1, atol=1e-5)


def test_learned_orienter_needs_a_checkpoint(tiny_checkpoint, tmp_path):
    with pytest.raises(ConfigError, match=r"pipeline\.orienter\.params\.checkpoint \(ckpt\.oripredictor\)"):
        ORIENTERS.get("learned")()
    ckpt = torch.load(tiny_checkpoint[0], weights_only=True)
    ckpt[MODULE_TYPE_KEY] = "rootfinder"
    other = tmp_path / "rootfinder.ckpt"
    torch.save(ckpt, other)
    from ems_lightning.errors import DataError

    with pytest.raises(DataError, match="expected oripredictor"):
        ORIENTERS.get("learned")(checkpoint=str(other))


@pytest.mark.parametrize(
    ("name", "params", "message"),
    [
        ("image_lift", {"mask_threshold": float("nan")}, "mask_threshold must be a finite number"),
        ("image_lift", {"up_weight": "up"}, "up_weight must be a finite number"),
        ("image_lift", {"normal_samples": 2.5}, "normal_samples must be an integer >= 3"),
        ("oracle", {"candidates": True}, "candidates must be an integer >= 1"),
    ],
)
def test_orienter_settings_are_checked_and_named(name, params, message):
    """A NaN threshold would compare false everywhere and silently drop the image; 2.5 or true are not counts."""
    with pytest.raises(ConfigError, match=rf"^pipeline\.orienter\.params\.{message}, got "):
        ORIENTERS.get(name)(**params)
