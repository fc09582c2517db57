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
