import numpy as np
import pytest
import torch

from ems_lightning.errors import RegistryError
from ems_lightning.registry import ALL_REGISTRIES, Registry, registration_origin
from ems_lightning.strategies.enders import Ender


def test_register_get_and_origin():
    reg = Registry("things")

    @reg.register("alpha")
    class Alpha:
        pass

    with registration_origin("config plugins: my_pkg"):
        reg.register("beta", lambda: 1)
    assert reg.get("alpha") is Alpha
    assert reg.names() == ["alpha", "beta"]
    assert reg.entry("alpha").origin == "builtin"
    assert reg.entry("beta").origin == "config plugins: my_pkg"
    assert reg.entry("alpha").module == __name__


def test_duplicate_name_is_an_error_naming_both_registrations():
    """With several plugins loaded, the message says which one tried to take the name."""
    reg = Registry("things")

    class Alpha:
        pass

    reg.register("alpha", Alpha)
    with registration_origin("config plugins: my_pkg"), pytest.raises(RegistryError) as err:
        reg.register("alpha", lambda: 1)
    assert str(err.value) == (f"registry 'things': {__name__} (config plugins: my_pkg) registers the name 'alpha', "
                              f"which is already registered by {__name__} (builtin)")


def test_unknown_name_lists_known_and_closest():
    reg = Registry("orienters")
    reg.register("learned", object())
    reg.register("oracle", object())
    with pytest.raises(RegistryError) as info:
        reg.get("lerned")
    msg = str(info.value)
    assert "unknown orienters 'lerned'" in msg
    assert "['learned', 'oracle']" in msg
    assert "did you mean 'learned'" in msg
    assert "\n" not in msg


def test_named_registries_exist():
    assert set(ALL_REGISTRIES) == {"roots", "orienters", "enders", "modules", "datasets", "orientation_filters",
                                   "face_detectors", "brow_regions", "brow_maskers"}


def test_a_root_strategy_that_returns_no_root_result_is_named():
    """The ``roots`` contract: ``obj(view) -> RootResult``. A plugin returning a bare (n, 3) array stops the
    pipeline with a ConfigError naming it, not an AttributeError deep in the growing."""
    import numpy as np
    import torch

    from ems_lightning.errors import ConfigError
    from ems_lightning.geometry.camera import Camera
    from ems_lightning.geometry.head import procedural_head
    from ems_lightning.pipeline import EyebrowPipeline
    from ems_lightning.registry import ROOTS

    name = "test_bare_array_roots"
    if name not in ROOTS:
        ROOTS.register(name)(lambda: (lambda view: np.zeros((3, 3))))
    pipe = EyebrowPipeline(roots={"name": name, "params": {}}, orienter={"name": "mean_direction",
                           "params": {"direction": [1.0, 0.0, 0.0]}}, ender={"name": "max_steps", "params": {}})
    camera = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 731.4, 384, 160)
    with pytest.raises(ConfigError, match=f"pipeline/roots={name} returned a ndarray, not a RootResult"):
        pipe.reconstruct(torch.zeros(3, 160, 384), camera, procedural_head())


class _Lateral:
    """A well-behaved plugin orienter: every direction +x."""

    def bind(self, view):
        return lambda points: torch.tensor([1.0, 0.0, 0.0], dtype=points.dtype).expand_as(points).clone()


class _BadField:
    def bind(self, view):
        return lambda points: points[:, :2]


class _NotAField:
    def bind(self, view):
        return "field"


class _FloatStops(Ender):
    def should_stop(self, tips, last_dirs, step, active):
        return torch.full((len(active),), 0.3)


class _NoStart:
    def should_stop(self, tips, last_dirs, step, active):
        return torch.ones(len(active), dtype=torch.bool)


def _grow_one_view(roots, orienter, ender):
    from ems_lightning.geometry.camera import Camera
    from ems_lightning.geometry.head import procedural_head
    from ems_lightning.pipeline import EyebrowPipeline
    from ems_lightning.registry import ENDERS, ORIENTERS, ROOTS

    names = {}
    for registry, stage, obj in ((ROOTS, "roots", roots), (ORIENTERS, "orienter", orienter), (ENDERS, "ender", ender)):
        if isinstance(obj, str):
            names[stage] = obj
            continue
        names[stage] = f"test_contract_{stage}_{obj.__name__ if isinstance(obj, type) else id(obj)}"
        if names[stage] not in registry:
            registry.register(names[stage])(obj)
    params = {"roots": {}, "orienter": {}, "ender": {}}
    if names["orienter"] == "mean_direction":
        params["orienter"] = {"direction": [1.0, 0.0, 0.0]}
    pipe = EyebrowPipeline(**{stage: {"name": names[stage], "params": params[stage]} for stage in names})
    camera = Camera.from_look_at([0, 0.35, 4.95], [0, 0.35, 0.95], 731.4, 384, 160)
    return pipe.reconstruct(torch.zeros(3, 160, 384), camera, procedural_head()), names


def _root_strategy(points, uv, info=None):
    from ems_lightning.strategies.roots import RootResult

    def strategy():
        return lambda view: RootResult(points, uv, {} if info is None else info)

    strategy.__name__ = f"roots_{np.shape(points)}_{np.shape(uv)}_{type(info).__name__}"
    return strategy


GOOD_POINTS = np.array([[0.3, 0.45, 0.9], [-0.3, 0.45, 0.9]])


def test_a_plugin_strategy_that_breaks_its_contract_is_named_in_one_line():
    """Plugin strategies that return the wrong shape or type stop the pipeline with a ConfigError naming
    ``pipeline/<stage>=<name>`` (the CLI's one line and exit 2), not a ValueError or AttributeError from deep in
    the growing, and never silently: a float ``should_stop`` is refused, not cast to bool."""
    from ems_lightning.errors import ConfigError

    eyebrow, _ = _grow_one_view(_root_strategy(GOOD_POINTS, np.zeros((2, 2))), _Lateral, "max_steps")
    assert len(eyebrow.fibers) == 2  # the well-behaved plugins grow
    cases = [
        ((_root_strategy(GOOD_POINTS[:, :2], np.zeros((2, 2))), _Lateral, "max_steps"),
         r"pipeline/roots=\S+ returned points of float64 \(2, 2\), not \(n, 3\) numbers"),
        ((_root_strategy(GOOD_POINTS, np.zeros((1, 2))), _Lateral, "max_steps"),
         r"pipeline/roots=\S+ returned uv of shape \(1, 2\) for its 2 points, not \(2, 2\)"),
        ((_root_strategy(GOOD_POINTS, np.zeros((2, 2)), info=[1]), _Lateral, "max_steps"),
         r"pipeline/roots=\S+ returned info of type list, not a dict"),
        ((_root_strategy(GOOD_POINTS, np.zeros((2, 2))), _BadField, "max_steps"),
         r"pipeline/orienter=\S+: the orienter's field must return a tensor of directions of shape \(2, 3\), "
         r"got \(2, 2\)"),
        ((_root_strategy(GOOD_POINTS, np.zeros((2, 2))), _NotAField, "max_steps"),
         r"pipeline/orienter=\S+: bind\(view\) returned a str, not a field"),
        ((_root_strategy(GOOD_POINTS, np.zeros((2, 2))), _Lateral, _FloatStops),
         r"pipeline/ender=\S+: _FloatStops.should_stop must return a \(2,\) bool tensor, got torch.float32 \(2,\)"),
        ((_root_strategy(GOOD_POINTS, np.zeros((2, 2))), _Lateral, _NoStart),
         r"pipeline/ender=\S+: _NoStart has no start\(\)"),
        ((_root_strategy(GOOD_POINTS, np.zeros((2, 2))), lambda: object(), "max_steps"),
         r"pipeline/orienter=\S+: object has no bind\(\)"),
    ]
    for stages, message in cases:
        with pytest.raises(ConfigError, match=message):
            _grow_one_view(*stages)
