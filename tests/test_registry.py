import pytest

from ems_lightning.errors import RegistryError
from ems_lightning.registry import ALL_REGISTRIES, Registry, registration_origin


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


def test_duplicate_name_is_an_error():
    reg = Registry("things")
    reg.register("alpha", object())
    with pytest.raises(RegistryError, match="already registered"):
        reg.register("alpha", object())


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
