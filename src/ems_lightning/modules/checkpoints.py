"""Loading module checkpoints safely (``weights_only``: no code from the file is ever run)."""

from __future__ import annotations

import functools
import re
import zipfile
from pathlib import Path

import torch

from ..errors import ConfigError, DataError
from ..registry import MODULES

MODULE_TYPE_KEY = "ems_module_type"
"""Checkpoint key naming the ``modules`` registry entry that wrote it."""


def read_checkpoint(path: str | Path, mmap: bool = False) -> dict:
    """A Lightning checkpoint as a dict, read with ``torch.load(weights_only=True)`` (no code runs).

    Raises:
        DataError: missing, unreadable or damaged (an entry whose CRC-32 fails) file, or not a Lightning checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        raise DataError(f"{path}: is a folder, not a checkpoint file")
    if not path.is_file():
        raise DataError(f"{path}: checkpoint not found")
    kind = _file_kind(path)
    if kind == "damaged zip":
        raise DataError(f"{path}: cannot load checkpoint safely (a truncated or damaged zip archive)")
    if kind is None:
        raise DataError(f"{path}: not a PyTorch checkpoint (neither a zip archive nor a pickle)")
    if kind == "zip":  # every entry's CRC-32, also for the validators' type checks: a flipped byte loads fine
        _check_zip_crc(path)
    try:  # only torch's zip format can be memory-mapped; its older pickle format is read whole
        ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap and kind == "zip")
    except Exception as err:  # pickle errors, truncated files, refused globals
        raise DataError(f"{path}: cannot load checkpoint safely ({_load_failure(err)})") from None
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise DataError(f"{path}: not a Lightning checkpoint")
    return ckpt


def _check_zip_crc(path: Path) -> None:
    """Raise a DataError naming ``path`` and the entry when an entry's bytes do not match its CRC-32
    (torch's zip format stores one per tensor; ``torch.load`` does not check them). A file checked once
    is not read again while its size and modification time stay (the validators read a checkpoint's type
    once per swept value, then the run loads it)."""
    stat = path.stat()
    bad = _first_bad_zip_entry(str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if bad is not None:
        raise DataError(f"{path}: damaged checkpoint (the bytes of {bad} do not match their CRC-32)")


@functools.lru_cache(maxsize=64)
def _first_bad_zip_entry(path: str, size: int, mtime_ns: int) -> str | None:
    """``ZipFile.testzip`` of ``path`` (cached by its size and modification time)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.testzip()
    except (OSError, zipfile.BadZipFile, EOFError) as err:  # not cached: lru_cache keeps results only
        raise DataError(f"{path}: cannot load checkpoint safely (a damaged zip archive: {err})") from None


def _load_failure_detail(err: Exception) -> str:
    """torch's ``load_state_dict`` error without its heading line ("Error(s) in loading state_dict ..."):
    the line that names the missing, unexpected or mis-shaped key. A list of missing or unexpected keys,
    which torch gives in full (hundreds for another depth), is cut to its count and first key."""
    lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()]
    line = lines[1] if len(lines) > 1 else (lines[0] if lines else type(err).__name__)
    listed = re.match(r"(Missing|Unexpected) key\(s\) in state_dict: (.*)", line)
    if listed:
        keys = re.findall(r'"([^"]+)"', listed.group(2))
        if keys:
            return f"{len(keys)} {listed.group(1).lower()} tensors, first {keys[0]}"
    return line


RESUMABLE_PARAMS = frozenset({"max_epochs"})
"""Module parameters a resume is meant to change (``max_epochs`` follows ``trainer.max_epochs``): never named
as a cause when a checkpoint's weights do not fit."""


def _differing_params(stored: dict, configured) -> str:
    """``"depth 4 in the checkpoint, 3 in module.params; ..."``: the hyper-parameters that the checkpoint and
    the configured module both have but set differently (the first five; not :data:`RESUMABLE_PARAMS`), or
    ``""``."""
    differ = [f"{name} {stored[name]!r} in the checkpoint, {configured[name]!r} in module.params"
              for name in sorted(set(stored) & set(configured) - RESUMABLE_PARAMS) if stored[name] != configured[name]]
    return "; ".join(differ[:5]) + ("; ..." if len(differ) > 5 else "")


def _file_kind(path: Path) -> str | None:
    """``"zip"`` (``torch.save``'s format), ``"damaged zip"``, ``"pickle"`` (its legacy format) or None."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(2)
    except OSError as err:
        raise DataError(f"{path}: cannot read ({err.strerror or err})") from None
    if head == b"PK":
        return "zip" if zipfile.is_zipfile(path) else "damaged zip"
    return "pickle" if head[:1] == b"\x80" else None  # the PROTO opcode starts every pickle of protocol >= 2


def _load_failure(err: Exception) -> str:
    """The line of a ``torch.load`` error that says what failed. A refused global's message starts with
    torch's advice to load with ``weights_only=False``, which would run the file's code: that advice is
    dropped, and the refusal kept."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    if lines and lines[0].startswith("Weights only load failed"):
        detail = next((line for line in lines[1:] if "GLOBAL" in line or "Unsupported" in line), None)
        return f"a weights-only read refused it: {detail or type(err).__name__}"
    return lines[0] if lines else type(err).__name__


def checkpoint_module_type(path: str | Path) -> str | None:
    """The ``modules`` registry name stored in a checkpoint (memory-mapped, weights-only read)."""
    return read_checkpoint(path, mmap=True).get(MODULE_TYPE_KEY)


def check_stage_checkpoint(strategy, label: str, params) -> None:
    """Check the ``checkpoint`` parameter of a pipeline stage against the module types it accepts.

    ``strategy`` is a registered class; its ``checkpoint_modules`` (a tuple of ``modules`` registry
    names, absent for strategies without a network) lists the accepted types; a ``module_type``
    parameter narrows them to one. A strategy that reads its checkpoint only for some settings
    says so with a ``checkpoint_required(params) -> bool`` classmethod (default: always).

    Raises:
        ConfigError: a required checkpoint is null: ``"<label> needs a checkpoint: give ckpt.rootfinder=PATH"``
            (the ``ckpt`` key is named after the first accepted module type, as in ``conf/pipeline/``).
        DataError: ``"<label> needs a checkpoint of module type rootfinder; PATH has module type oripredictor"``.
    """
    accepted = tuple(getattr(strategy, "checkpoint_modules", ()) or ())
    if accepted and params.get("module_type"):
        accepted = (str(params["module_type"]),)
    if not accepted:
        return
    required = getattr(strategy, "checkpoint_required", None)
    if callable(required) and not required(params):
        return
    path = params.get("checkpoint")
    if not path:
        raise ConfigError(f"{label} needs a checkpoint: give ckpt.{accepted[0]}=PATH")
    kind = checkpoint_module_type(path)
    if kind not in accepted:
        raise DataError(
            f"{label} needs a checkpoint of module type {' or '.join(accepted)}; {path} has module type "
            f"{kind or 'unknown'}"
        )


def check_checkpoint_param(key: str, path, accepted: tuple[str, ...]) -> dict:
    """Check the checkpoint named by config ``key`` (e.g. ``ckpt_path``, ``module.params.init_from``): it
    must be readable weights-only and of a module type in ``accepted``. The counterpart of
    :func:`check_stage_checkpoint` for the task-level keys, run before any folder is made or work done.

    Returns:
        the checkpoint (memory-mapped), for checks that need more of it.

    Raises:
        ConfigError: ``"<key>: <read_checkpoint's message>"`` (e.g. ``"<path>: checkpoint not found"``) or
            ``"<key>: <path> is a checkpoint of module type <kind>, not <accepted>"``.
    """
    try:
        ckpt = read_checkpoint(path, mmap=True)
    except DataError as err:
        raise ConfigError(f"{key}: {err}") from None
    kind = ckpt.get(MODULE_TYPE_KEY)
    if kind not in accepted:
        raise ConfigError(f"{key}: {path} is a checkpoint of module type {kind}, not {' or '.join(accepted)}")
    return ckpt


RESUME_KEYS = ("pytorch-lightning_version", "optimizer_states", "loops")
"""Keys of a Lightning checkpoint that training can resume from (bundled weights have none of them)."""


def check_resume_checkpoint(path, module, module_type: str) -> None:
    """Check that ``ckpt_path`` can resume training of ``module``: a Lightning training checkpoint (with
    its optimiser and loop state, not exported weights) of ``module_type`` whose weights fit ``module``'s
    architecture (``module`` is built from the run's ``module.params``). Read weights-only, before any folder is made.

    Raises:
        ConfigError: ``"ckpt_path: <path>: ..."`` naming what does not fit.
    """
    key = "ckpt_path"
    ckpt = check_checkpoint_param(key, path, (module_type,))
    missing = [k for k in RESUME_KEYS if k not in ckpt]
    if missing:
        raise ConfigError(f"{key}: {path} holds weights only (no {', '.join(missing)}), so training cannot resume "
                          "from it")
    states, loops = ckpt["optimizer_states"], ckpt["loops"]
    if not isinstance(states, list) or not all(isinstance(s, dict) and {"state", "param_groups"} <= s.keys()
                                               for s in states):
        raise ConfigError(f"{key}: {path}: its optimizer_states are not a list of optimiser state dicts")
    if not isinstance(loops, dict) or not all(isinstance(v, dict) for v in loops.values()):
        raise ConfigError(f"{key}: {path}: its loops are not a mapping of loop states")
    schedulers = ckpt.get("lr_schedulers", [])
    if not isinstance(schedulers, list) or not all(isinstance(s, dict) for s in schedulers):
        raise ConfigError(f"{key}: {path}: its lr_schedulers are not a list of scheduler state dicts")
    try:
        module.load_state_dict(ckpt["state_dict"])
    except (KeyError, RuntimeError, TypeError, AttributeError) as err:
        detail = _load_failure_detail(err)
        stored = ckpt.get("hyper_parameters")
        differ = _differing_params(stored, dict(module.hparams)) if isinstance(stored, dict) else ""
        raise ConfigError(f"{key}: {path}: its weights do not fit module.params ({detail})"
                          + (f"; the settings that differ: {differ}" if differ else "")) from None
    _check_optimizer_states(key, path, module, states, schedulers)


def _configured(conf, kind: type) -> list:
    """The instances of ``kind`` in a ``configure_optimizers`` result, in order: an optimiser (or scheduler), a
    list or tuple of them, a dict with ``"optimizer"`` / ``"lr_scheduler"`` (itself a scheduler or a dict with
    ``"scheduler"``), or a list of such dicts — the forms Lightning accepts."""
    if isinstance(conf, kind):
        return [conf]
    if isinstance(conf, dict):
        return [x for value in conf.values() for x in _configured(value, kind)]
    if isinstance(conf, list | tuple):
        return [x for item in conf for x in _configured(item, kind)]
    return []


def _check_optimizer_states(key: str, path, module, states: list, schedulers: list) -> None:
    """The checkpoint's optimiser and scheduler states must load into the ones ``module`` configures (the same
    number of each; per optimiser the same parameter groups and sizes). Lightning restores them only once fit
    has started, where a mismatch (another optimiser layout, a hand-edited file) fails with a traceback.
    The trial optimisers are throwaway: the module's own are built again by the Trainer. A module whose
    ``configure_optimizers`` needs its Trainer (``self.trainer.estimated_stepping_batches``) is not checked.

    Raises:
        ConfigError: ``"<key>: <path>: ..."`` naming what does not fit.
    """
    try:
        conf = module.configure_optimizers()
    except (RuntimeError, AttributeError):  # a plugin's that reads self.trainer: left to Lightning's restore
        return
    optimizers = _configured(conf, torch.optim.Optimizer)
    configured_schedulers = _configured(conf, torch.optim.lr_scheduler.LRScheduler)
    if len(states) != len(optimizers):
        raise ConfigError(f"{key}: {path}: holds {len(states)} optimiser states, the module configures "
                          f"{len(optimizers)} optimisers")
    for index, (optimizer, state) in enumerate(zip(optimizers, states, strict=True)):
        try:
            optimizer.load_state_dict(state)
        except (KeyError, ValueError, TypeError, RuntimeError) as err:
            raise ConfigError(f"{key}: {path}: its optimiser state {index} does not fit the module's "
                              f"{type(optimizer).__name__} ({' '.join(str(err).split())})") from None
    if len(schedulers) != len(configured_schedulers):
        raise ConfigError(f"{key}: {path}: holds {len(schedulers)} learning-rate scheduler states, the module "
                          f"configures {len(configured_schedulers)} schedulers")


def _check_weights_fit_hyper_parameters(path, kind: str, hparams: dict, state_dict) -> None:
    """Build the module of ``hparams`` on PyTorch's ``meta`` device (shapes only, no memory) and compare its
    tensor names and shapes with the stored weights, before the real build allocates anything: the
    hyper-parameters of a damaged or hand-edited file (``base_channels=10**6``, ``depth=50``) would
    otherwise ask for terabytes, or get the process killed by the kernel.

    Raises:
        DataError: the hyper-parameters do not build the module, or build one whose tensors differ from
            the weights (the first differing name).
    """
    if not isinstance(state_dict, dict):
        raise DataError(f"{path}: its state_dict is a {type(state_dict).__name__}, not a mapping of tensors")
    try:
        with torch.device("meta"):
            skeleton = MODULES.get(kind)(**hparams)
    except (TypeError, ValueError, RuntimeError) as err:  # ConfigError is a ValueError; RuntimeError: sizes
        # that overflow even on meta ("Storage size calculation overflowed")
        raise DataError(f"{path}: its hyper-parameters do not build a {kind} module "
                        f"({' '.join(str(err).split())})") from None
    built = skeleton.state_dict()
    expected = {name: f"shape {tuple(t.shape)}" for name, t in built.items()}
    stored = {name: f"shape {tuple(t.shape)}" if isinstance(t, torch.Tensor) else "not a tensor"
              for name, t in state_dict.items()}
    extra = sorted(set(stored) - set(expected))
    lacking = sorted(set(expected) - set(stored))
    if extra or lacking:
        which = f"{len(lacking)} tensors missing (first: {lacking[0]})" if lacking else \
            f"{len(extra)} unexpected tensors (first: {extra[0]})"
        raise DataError(f"{path}: its hyper-parameters build a {kind} module that does not fit its weights ({which})")
    shaped = next((n for n in expected if stored[n] != expected[n]), None)
    if shaped is not None:
        raise DataError(f"{path}: its hyper-parameters build a {kind} module that does not fit its weights "
                        f"({shaped}: {stored[shaped]} stored, {expected[shaped]} built)")
    # load_state_dict would copy a complex or integer tensor into a float parameter without a word
    kind_of = next((n for n, t in state_dict.items() if t.is_complex()
                    or t.is_floating_point() != built[n].is_floating_point()), None)
    if kind_of is not None:
        raise DataError(f"{path}: {kind_of} holds {state_dict[kind_of].dtype} values where the {kind} module has "
                        f"{built[kind_of].dtype}")


def load_module_checkpoint(path: str | Path, expected: str | tuple[str, ...]):
    """Rebuild a registered module from a Lightning checkpoint written by this project.

    The file is read with ``torch.load(weights_only=True)`` (tensors and plain containers
    only; unpickling arbitrary objects is refused), the module type is checked against
    ``expected`` (a ``modules`` registry name, or a tuple of them, e.g. the FiberEnder variants), and
    the module of the stored type is rebuilt from its saved hyper-parameters and weights.

    Raises:
        DataError: missing/unreadable/damaged file, a checkpoint of another module type, one whose
            hyper-parameters or weights do not fit the module (e.g. written by another version), or weights
            that hold NaN or infinite values.
    """
    ckpt = read_checkpoint(path)
    hparams = ckpt.get("hyper_parameters") or {}
    if not isinstance(hparams, dict):
        raise DataError(f"{path}: its hyper_parameters are a {type(hparams).__name__}, not a mapping")
    kind = ckpt.get(MODULE_TYPE_KEY)
    accepted = (expected,) if isinstance(expected, str) else tuple(expected)
    if kind not in accepted:
        wanted = accepted[0] if len(accepted) == 1 else f"one of {', '.join(accepted)}"
        raise DataError(f"{path}: has module type {kind or 'unknown'}, expected {wanted}")
    _check_weights_fit_hyper_parameters(path, kind, hparams, ckpt["state_dict"])
    try:
        module = MODULES.get(kind)(**hparams)
    except (TypeError, ValueError) as err:  # an EMSUserError (ConfigError) is a ValueError too
        raise DataError(f"{path}: its hyper-parameters do not build a {kind} module ({err})") from None
    try:
        module.load_state_dict(ckpt["state_dict"])
    except (KeyError, RuntimeError, TypeError, AttributeError) as err:  # TypeError: a state_dict not a mapping
        raise DataError(f"{path}: its weights do not fit the {kind} module ({_load_failure_detail(err)})") from None
    # the trained parameters, not the buffers (an uncalibrated FiberEnder's threshold is NaN by design)
    bad = next((name for name, value in module.named_parameters() if not bool(torch.isfinite(value).all())), None)
    if bad is not None:  # a diverged training run: every prediction would be NaN
        raise DataError(f"{path}: its weights hold NaN or infinite values (first: {bad})")
    module.eval()
    return module
