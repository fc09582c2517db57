"""Named registries of pluggable strategies (fvcore-sized).

A :class:`Registry` maps a name to an object (usually a class or a factory).
Calling contract of the built-in registries:

==================== ====================================================================
registry             what an entry is
==================== ====================================================================
``roots``            ``cls(**params)``; ``obj(view: RootView) -> RootResult`` (points (n, 3), uv, info)
``orienters``        ``cls(**params)``; ``obj.bind(view)(points (n, 3)) -> unit directions (n, 3)``
``enders``           ``cls(**params)``; ``start(roots, context)`` then ``should_stop(...)`` once per step
``modules``          a ``LightningModule`` subclass built with ``cls(**module_params)``
``datasets``         a dataset generator / reader selected by ``data.name``
``orientation_filters`` ``cls(**params)``; ``obj(gray (B,1,H,W)) -> OrientationField``
``face_detectors``   ``cls(**params)``; ``obj(image, source) -> FaceDetection`` (photo preparation)
``brow_regions``     ``cls(**params)``; ``obj(image, detection, source) -> BrowRegion`` (canonical crop)
``brow_maskers``     ``cls(**params)``; ``obj(crop (H,W), source, eyes=None) -> BrowMask`` (fiber mask)
==================== ====================================================================

The three photo-preparation registries (:mod:`ems_lightning.prepare`) are collected in
:data:`PREPARE_REGISTRIES`; :data:`ALL_REGISTRIES` holds all nine.

Entries from third-party packages arrive through the ``ems_lightning.plugins``
entry-point group (see :mod:`ems_lightning.plugins`) or the config list
``plugins: [pkg.module, ...]``. Each entry remembers where it came from, which
``python -m ems_lightning plugins`` prints.

Example:
    >>> reg = Registry("demo")
    >>> @reg.register("double")
    ... def double(x):
    ...     return 2 * x
    >>> reg.get("double")(3)
    6
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from .errors import RegistryError, did_you_mean

_ORIGIN: contextvars.ContextVar[str] = contextvars.ContextVar("ems_registry_origin", default="builtin")


@contextlib.contextmanager
def registration_origin(origin: str) -> Iterator[None]:
    """Tag every entry registered inside this block with ``origin`` (e.g. ``entry-point:pkg``)."""
    token = _ORIGIN.set(origin)
    try:
        yield
    finally:
        _ORIGIN.reset(token)


@dataclass(frozen=True)
class Entry:
    """One registered object and where it came from."""

    name: str
    obj: Any
    module: str
    origin: str


class Registry:
    """A name → object mapping with decorator registration and helpful errors."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._entries: dict[str, Entry] = {}

    def register(self, name: str | None = None, obj: Any = None) -> Callable[[Any], Any] | Any:
        """Register ``obj`` under ``name``; usable as ``@reg.register("x")`` or ``reg.register("x", f)``.

        Raises:
            RegistryError: if ``name`` is already taken.
        """

        def _do(target: Any) -> Any:
            key = name or getattr(target, "__name__", None)
            if not key:
                raise RegistryError(f"registry '{self.name}': an entry needs a name")
            module = getattr(target, "__module__", None) or type(target).__module__
            if key in self._entries:
                prev = self._entries[key]
                raise RegistryError(
                    f"registry '{self.name}': {module} ({_ORIGIN.get()}) registers the name '{key}', which is "
                    f"already registered by {prev.module} ({prev.origin})"
                )
            self._entries[key] = Entry(key, target, module, _ORIGIN.get())
            return target

        if obj is not None:
            return _do(obj)
        return _do

    def get(self, name: str) -> Any:
        """Return the object registered as ``name``.

        Raises:
            RegistryError: naming the known entries and the closest match.
        """
        if name not in self._entries:
            from .plugins import load_entry_point_plugins

            load_entry_point_plugins()
        try:
            return self._entries[name].obj
        except KeyError:
            raise RegistryError(self._unknown_message(name)) from None

    def entry(self, name: str) -> Entry:
        self.get(name)
        return self._entries[name]

    def _unknown_message(self, name: str) -> str:
        known = sorted(self._entries)
        return f"unknown {self.name} '{name}'; known: {known or '(none registered)'}{did_you_mean(name, known)}"

    def names(self) -> list[str]:
        return sorted(self._entries)

    def entries(self) -> list[Entry]:
        return [self._entries[k] for k in sorted(self._entries)]

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.name!r}, {self.names()})"


ROOTS = Registry("roots")
ORIENTERS = Registry("orienters")
ENDERS = Registry("enders")
MODULES = Registry("modules")
DATASETS = Registry("datasets")
ORIENTATION_FILTERS = Registry("orientation_filters")

FACE_DETECTORS = Registry("face_detectors")
BROW_REGIONS = Registry("brow_regions")
BROW_MASKERS = Registry("brow_maskers")

PREPARE_REGISTRIES: dict[str, Registry] = {r.name: r for r in (FACE_DETECTORS, BROW_REGIONS, BROW_MASKERS)}
"""The photo-preparation stages (see :mod:`ems_lightning.prepare`)."""
ALL_REGISTRIES: dict[str, Registry] = {
    **{r.name: r for r in (ROOTS, ORIENTERS, ENDERS, MODULES, DATASETS, ORIENTATION_FILTERS)},
    **PREPARE_REGISTRIES,
}
