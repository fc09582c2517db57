import pytest

from ems_lightning.errors import ConfigError
from ems_lightning.modules.param_keys import params_named
from ems_lightning.nets.mlp import PointMLP


def test_a_network_error_gets_the_module_params_key_it_was_set_under():
    with pytest.raises(ConfigError, match=r"^module\.params\.mlp_norm must be one of none, group, got 'x'$"):
        with params_named(norm="mlp_norm"):
            PointMLP([4, 3], norm="x")
    with pytest.raises(ConfigError, match=r"^module\.params\.mlp_channels\[1\] must be an integer >= 1, got 0$"):
        with params_named(channels="mlp_channels"):
            PointMLP([4, 0])
    with pytest.raises(ConfigError, match=r"^module\.params\.num_groups must be an integer >= 1"):  # not renamed
        with params_named(norm="mlp_norm"):
            PointMLP([4, 3], num_groups=0)


def test_messages_already_naming_the_key_and_other_errors_pass_unchanged():
    with pytest.raises(ConfigError, match=r"^module\.params\.lr must be > 0$"):
        with params_named():
            raise ConfigError("module.params.lr must be > 0")
    with pytest.raises(ConfigError, match=r"^pipeline\.roots\.params\.eps must be > 0$"):
        with params_named(prefix="pipeline.roots.params"):
            raise ConfigError("eps must be > 0")
    with pytest.raises(TypeError, match="not a config error"):
        with params_named():
            raise TypeError("not a config error")
