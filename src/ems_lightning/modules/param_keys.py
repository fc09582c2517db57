"""Errors of the plain networks, renamed to the ``module.params`` keys a user sets.

The networks under :mod:`ems_lightning.nets` know nothing of the configuration: their :class:`ConfigError`
starts with the name of their own constructor argument (``"norm must be one of ..."``). A LightningModule
builds them from its ``module.params``, sometimes under another name (the OriPredictor's ``mlp_norm`` is its
decoder's ``norm``), so it builds them inside :func:`params_named`, which gives the message the key the user
wrote (``"module.params.mlp_norm must be one of ..."``).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager

from ..errors import ConfigError

_LEADING_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@contextmanager
def params_named(prefix: str = "module.params", **renames: str) -> Iterator[None]:
    """Re-raise a :class:`ConfigError` of the code inside with its leading argument name as ``<prefix>.<key>``.

    Args:
        prefix: the config path of the parameters.
        renames: network argument → parameter name where they differ (``norm="mlp_norm"``); an argument
            not listed keeps its name (``width`` is ``module.params.width``).

    A message that already starts with ``prefix`` (the module's own checks) is left as it is.
    """
    try:
        yield
    except ConfigError as err:
        text = str(err)
        name = _LEADING_NAME.match(text)
        if name is None or text.startswith(f"{prefix}."):
            raise
        key = renames.get(name.group(0), name.group(0))
        raise ConfigError(f"{prefix}.{key}{text[name.end():]}") from None
