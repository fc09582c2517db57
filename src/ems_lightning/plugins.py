"""Loading third-party registry entries.

Two routes, both tag their entries with an origin shown by ``plugins``:

* the ``ems_lightning.plugins`` entry-point group: each entry point names a module
  (``my_pkg.brows``) or a callable (``my_pkg.brows:register``) that registers entries
  when imported / called;
* the config list ``plugins: [my_pkg.brows, ...]`` of modules imported at task start.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Iterable, Mapping
from importlib.metadata import entry_points

from .errors import ConfigError, EMSUserError
from .registry import registration_origin

ENTRY_POINT_GROUP = "ems_lightning.plugins"
_loaded_entry_points: set[str] = set()
_builtins_loaded = False


def load_builtins() -> None:
    """Import the modules whose import registers the built-in entries."""
    global _builtins_loaded
    if _builtins_loaded:
        return
    _builtins_loaded = True
    from . import builtins  # noqa: F401  (import registers)


def load_entry_point_plugins() -> list[str]:
    """Import every not-yet-loaded entry point of the ``ems_lightning.plugins`` group.

    An entry point that fails to import or to register (a broken or outdated plugin package) is skipped
    with a ``RuntimeWarning`` naming it and its error, so the built-ins and the other plugins still work.

    Returns:
        The names of the entry points loaded by this call.
    """
    load_builtins()
    loaded = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        key = f"{ep.name}={ep.value}"
        if key in _loaded_entry_points:
            continue
        _loaded_entry_points.add(key)
        dist = getattr(ep.dist, "name", None) or ep.value
        try:
            with registration_origin(f"entry-point {ep.name} ({dist})"):
                obj = ep.load()
                if callable(obj) and ":" in ep.value:
                    obj()
        except Exception as err:  # a broken third-party package must not stop every task (nor `plugins`)
            warnings.warn(f"plugin entry point {ep.name} = {ep.value} ({dist}) failed to load and is skipped: "
                          f"{type(err).__name__}: {err}", RuntimeWarning, stacklevel=2)
            continue
        loaded.append(ep.name)
    return loaded


def load_config_plugins(modules: Iterable[str] | None) -> None:
    """Import the modules listed in the config key ``plugins``.

    ``plugins`` is a list of absolute module names (``plugins=[my_pkg.brows]``; ``null`` or ``[]`` for
    none). A single name without the brackets (``plugins=my_pkg.brows``) is an error that says to write
    the list: a string is not taken character by character.

    Raises:
        ConfigError: naming ``plugins`` when it is not a list of module names, or the module that cannot
            be imported.
    """
    if modules is None:
        modules = []
    if isinstance(modules, str | bytes | Mapping) or not isinstance(modules, Iterable):
        hint = f" (write plugins=[{modules}])" if isinstance(modules, str) and modules.strip() else ""
        raise ConfigError(f"plugins must be a list of module names, got {modules!r}{hint}")
    modules = list(modules)
    for name in modules:  # every entry is checked before any is imported
        if not isinstance(name, str) or not name.strip() or name.startswith("."):
            raise ConfigError(f"plugins: entries must be module names, got {name!r}")
    load_entry_point_plugins()
    for name in modules:
        try:
            with registration_origin(f"config plugins: {name}"):
                importlib.import_module(name)
        except EMSUserError:  # e.g. the registry refusing a name the module registers: already one line
            raise
        except ImportError as err:
            raise ConfigError(f"plugins: cannot import '{name}': {err}") from None
        except Exception as err:  # noqa: BLE001  a SyntaxError or any error the module raises on import
            message = " ".join(str(err).split())  # one line; a SyntaxError names its file and line
            raise ConfigError(f"plugins: importing '{name}' failed: {type(err).__name__}: {message}") from None
