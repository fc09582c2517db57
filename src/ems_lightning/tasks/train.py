"""``train`` task: fit one registered LightningModule on the configured data.

Builds the DataModule (``data``), the module (``module.name`` from the ``modules``
registry with ``module.params``), the loggers (``logger``), the callbacks
(``callbacks`` plus the module's own ``module.callbacks``, e.g. RootFinder's validation
NDE/DCD; the progress bar is left out with ``trainer.enable_progress_bar=false``) and the
Trainer (``trainer``), seeds everything, fits, optionally
tests, and writes ``metrics.json`` (the final ``callback_metrics``) atomically in
the run directory.
"""

from __future__ import annotations

import os
import warnings
from contextlib import contextmanager
from pathlib import Path

from ..errors import ConfigError, EMSUserError, Terminated, user_error_cause
from ..plugins import load_config_plugins
from ..registry import MODULES
from ..utils.atomic import write_json_atomic
from ..utils.checks import check_paths_and_devices, config_float, config_int, config_seed


def _check_train_paths(cfg) -> None:
    """:func:`~ems_lightning.utils.checks.check_paths_and_devices` of ``data.cache_dir``, ``data.root`` and
    ``ckpt_path``."""
    cache = ("data.cache_dir",) if "cache_dir" in cfg.data else ()
    check_paths_and_devices(cfg, paths=cache, optional_paths=("data.root", "ckpt_path"))


def validate_train(cfg) -> None:
    from ..data.datamodule import EyebrowDataModule
    from ..data.format import read_dataset_index

    _check_train_paths(cfg)
    datamodule = EyebrowDataModule.from_config(cfg.data)  # checks every data.* value, augmentation included
    if datamodule.root is not None:
        read_dataset_index(datamodule.root)
    load_config_plugins(cfg.get("plugins"))
    if datamodule.orientation_source == "gabor":  # its filter's name and parameters (plugins are loaded now)
        datamodule.orientation_filter()
    MODULES.get(cfg.module.name)
    config_seed(cfg.seed)
    _check_trainer_values(cfg.trainer)
    from ..modules.checkpoints import check_checkpoint_param, check_resume_checkpoint

    params = cfg.module.get("params") or {}
    for key, accepted in getattr(MODULES.get(cfg.module.name), "CHECKPOINT_PARAMS", {}).items():
        if params.get(key):  # e.g. the FiberEnder's pseudo-label OriPredictor, read only once fit starts
            check_checkpoint_param(f"module.params.{key}", params[key], accepted)
    module = build_module(cfg)  # the module's own parameter checks (cheap: no checkpoint is read)
    for name, c in (cfg.module.get("callbacks") or {}).items():  # e.g. RootFinder's root_metrics: its names
        if c:
            _instantiate(f"module.callbacks.{name}", c)
    if callable(getattr(module, "check_training", None)):  # settings only fitting reads (RootFinder's schedule)
        module.check_training()
    if cfg.get("ckpt_path") is not None:  # resuming: a training checkpoint of this module, weights that fit
        check_resume_checkpoint(cfg.ckpt_path, module, cfg.module.name)


def _check_trainer_values(trainer) -> None:
    """The Trainer settings that Lightning accepts when it is built but that fail once ``fit`` runs
    (a modulo by zero, a NaN clip value), checked before any run folder is made."""
    max_epochs = trainer.get("max_epochs")
    if max_epochs is not None and (not isinstance(max_epochs, int) or max_epochs < -1 or max_epochs == 0):
        raise ConfigError(f"trainer.max_epochs must be a positive integer or -1, got {max_epochs!r}")
    for key in ("check_val_every_n_epoch", "accumulate_grad_batches"):
        if trainer.get(key) is not None:
            config_int(trainer[key], f"trainer.{key}", minimum=1)
    devices, cores = trainer.get("devices"), os.cpu_count() or 1
    if trainer.get("accelerator") == "cpu" and isinstance(devices, int) and devices > cores:
        warnings.warn(f"trainer.devices={devices} CPU processes on {cores} cores: each process gets a fraction of "
                      "a core (trainer.devices counts processes on CPU)", UserWarning, stacklevel=2)
    if trainer.get("log_every_n_steps") is not None:  # 0 turns step logging off
        config_int(trainer.log_every_n_steps, "trainer.log_every_n_steps", minimum=0)
    if trainer.get("gradient_clip_val") is not None:
        config_float(trainer.gradient_clip_val, "trainer.gradient_clip_val", minimum=0.0)
    if trainer.get("val_check_interval") is not None:
        config_float(trainer.val_check_interval, "trainer.val_check_interval", positive=True)


def build_module(cfg):
    from omegaconf import OmegaConf

    cls = MODULES.get(cfg.module.name)
    params = cfg.module.get("params")
    params = OmegaConf.to_container(params, resolve=True) if params is not None else {}
    try:
        return cls(**params)
    except EMSUserError:  # the module's own check, which names the parameter
        raise
    except (TypeError, ValueError) as err:  # an unknown parameter, or a value the module cannot convert
        _check_numeric_params(cls, params)  # names a parameter given a string for a number, if that was it
        raise ConfigError(f"module.params: {err}") from None


def _check_numeric_params(cls, params: dict) -> None:
    """Name a string given for a constructor parameter whose default is a number (``module.params.depth=abc``),
    after the constructor's own ``int()`` failed without saying which parameter it was.

    Raises:
        ConfigError: ``"module.params.depth must be a number (its default is 4), got 'abc'"``.
    """
    import inspect

    for name, param in inspect.signature(cls.__init__).parameters.items():
        default, value = param.default, params.get(name)
        numeric = isinstance(default, int | float) and not isinstance(default, bool)
        if numeric and isinstance(value, str):
            raise ConfigError(f"module.params.{name} must be a number (its default is {default!r}), got {value!r}")


def build_trainer(cfg, loggers: list, callbacks: list):
    """The Lightning Trainer of ``cfg.trainer``; a setting Lightning refuses becomes one ConfigError.

    Checkpoints are written with :class:`AtomicCheckpointIO` unless ``trainer.plugins`` names its own.
    """
    from ..utils.atomic_checkpoint_io import AtomicCheckpointIO

    extra = {} if cfg.trainer.get("plugins") else {"plugins": [AtomicCheckpointIO()]}
    return _instantiate("trainer", cfg.trainer, logger=loggers or False, callbacks=callbacks, **extra)


def _instantiate(key: str, node, **kwargs):
    """Hydra's ``instantiate(node, **kwargs)``. The project's own error inside it (a callback's check, naming
    its setting) comes out as it is; any other failure (a value Lightning refuses) as one ConfigError
    ``"<key>: <message>"``, instead of Hydra's wrapped traceback."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    try:
        return instantiate(node, **kwargs)
    except InstantiationException as err:
        if (cause := user_error_cause(err)) is not None:
            raise cause from None
        raise ConfigError(f"{key}: {' '.join(str(err.__cause__ or err).split())}") from None


@contextmanager
def _interrupts_as_the_cli_reports_them(trainer):
    """Ctrl-C and SIGTERM inside ``fit`` / ``test`` end ``train`` like every task: one line, exit code 130
    or 143, and no ``metrics.json``. The checkpoints written so far stay.

    Lightning handles both itself. Ctrl-C: a graceful shutdown, then ``sys.exit(1)``. SIGTERM: a stop at
    the end of the batch with ``SIGTERMException``, a ``SystemExit`` whose code is None, i.e. exit 0 as if
    training had finished. Re-raise them as ``KeyboardInterrupt`` / :class:`~ems_lightning.errors.Terminated`.
    """
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    try:
        yield
    except SIGTERMException:
        raise Terminated from None
    except SystemExit:
        if trainer.interrupted:
            raise KeyboardInterrupt from None
        raise


def run_train(cfg) -> dict:
    import lightning.pytorch as pl
    from hydra.core.hydra_config import HydraConfig
    from hydra.utils import instantiate

    from ..data.datamodule import EyebrowDataModule

    load_config_plugins(cfg.get("plugins"))
    _check_train_paths(cfg)  # an int path (ckpt_path=123) becomes the string the run reads
    pl.seed_everything(cfg.seed, workers=True, verbose=False)  # the seed is in .hydra/config.yaml
    datamodule = EyebrowDataModule.from_config(cfg.data)
    module = build_module(cfg)
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c]
    callbacks = []
    no_bar = cfg.trainer.get("enable_progress_bar") is False
    own = cfg.module.get("callbacks") or {}
    for name, c in {**(cfg.get("callbacks") or {}), **own}.items():
        if not c or (name == "lr_monitor" and not loggers) or (name == "progress_bar" and no_bar):
            continue
        callbacks.append(_instantiate(f"module.callbacks.{name}" if name in own else f"callbacks.{name}", c))
    trainer = build_trainer(cfg, loggers, callbacks)
    # resuming (and the test loop's best checkpoint) reads tensors and plain containers only: no code runs
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    try:
        with _interrupts_as_the_cli_reports_them(trainer):
            trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"), weights_only=True)
    except MisconfigurationException as err:  # e.g. callbacks.model_checkpoint.monitor naming a key never logged
        raise ConfigError(f"trainer: {' '.join(str(err).split())}") from None
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    if cfg.get("test_after_fit"):
        ckpt = "best" if trainer.checkpoint_callback and trainer.checkpoint_callback.best_model_path else None
        with _interrupts_as_the_cli_reports_them(trainer):
            rows = trainer.test(module, datamodule=datamodule, ckpt_path=ckpt, weights_only=True)
        for row in rows:
            metrics.update({k: float(v) for k, v in row.items()})
    if trainer.is_global_zero:
        out = Path(HydraConfig.get().runtime.output_dir)
        write_json_atomic(out / "metrics.json", metrics)
        print(f"metrics: {out / 'metrics.json'}")
    return metrics
