"""Command line: ``python -m ems_lightning <task> [hydra overrides]``.

User errors (unknown task, unknown override or config option, invalid value,
missing data) print one line on stderr and exit with code 2. Before Hydra runs a
task, the config is composed and validated here, so a bad command leaves no run
directory behind.

Lightning's DDP launcher re-runs ``python -m ems_lightning.__main__`` with
``sys.argv[1:]``; the task name therefore stays in ``sys.argv`` while a task runs.
"""

from __future__ import annotations

import errno
import importlib
import os
import re
import shutil
import sys
from pathlib import Path

from .errors import EMSUserError, Terminated, did_you_mean, user_error_cause
from .tasks import TASKS, TaskSpec
from .utils import interrupts

# Hydra command-line flags that take a value, and flags that disable pre-validation.
_FLAGS_WITH_VALUE = {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name", "-cn",
                     "--config-dir", "-cd", "--experimental-rerun", "--shell-completion", "-sc"}
_INFO_FLAGS = {"--help", "-h", "--hydra-help", "--version", "--info", "-i", "--shell-completion", "-sc"}
# Hydra runs in one mode: these flags exclude each other (Hydra itself fails with a traceback).
_MODE_FLAGS = {"--run": "--run", "-r": "--run", "--multirun": "--multirun", "-m": "--multirun", "--cfg": "--cfg",
               "-c": "--cfg", "--info": "--info", "-i": "--info", "--shell-completion": "--shell-completion",
               "-sc": "--shell-completion"}


# Hydra's flags that change where the configs come from: the CLI's own checks compose the task's config from
# the project's config folder, so these would make the checks and the run disagree
_SEARCHPATH_HINT = "add a folder of your own configs with hydra.searchpath=[file:///absolute/dir] instead"
_CONFIG_SOURCE_FLAGS = {
    **dict.fromkeys(("--config-dir", "-cd"), f"--config-dir is not supported: {_SEARCHPATH_HINT}"),
    **dict.fromkeys(("--config-path", "-cp"), "--config-path is not supported: the configs are the project's "
                    f"conf/ (or EMS_LIGHTNING_CONFIG_DIR, a full copy of it); {_SEARCHPATH_HINT}"),
    **dict.fromkeys(("--config-name", "-cn"), "--config-name is not supported: each task has its own config; "
                    f"{_SEARCHPATH_HINT} and select your options by group"),
}


def _usage() -> str:
    width = max(len(n) for n in TASKS)
    lines = [
        "usage: python -m ems_lightning <task> [hydra overrides] [-m]",
        "",
        "EMS: fiber-level 3D eyebrow reconstruction from a single portrait.",
        "",
        "tasks:",
    ]
    for spec in TASKS.values():
        note = "" if spec.target else "  (not available yet)"
        lines.append(f"  {spec.name:<{width}}  {spec.summary}{note}")
    lines += [
        "",
        "examples:",
        "  python -m ems_lightning synth out=data/brows data.num_identities=12 seed=1",
        "  python -m ems_lightning plugins format=json",
        "  python -m ems_lightning train module=<name> trainer.fast_dev_run=true",
        "",
        "'python -m ems_lightning <task> --help' shows the task's config (Hydra help).",
    ]
    return "\n".join(lines)


def fail(message: str, code: int = 2) -> None:
    """Print one line on stderr and exit."""
    print(f"ems_lightning: error: {' '.join(worker_message(str(message)).split())}", file=sys.stderr)
    raise SystemExit(code)


def worker_message(message: str) -> str:
    """The error's own message when it was raised in a DataLoader worker process.

    PyTorch re-raises a worker's exception as ``"Caught DataError in DataLoader worker process 0.\nOriginal
    Traceback (most recent call last): ... ems_lightning.errors.DataError: <message>"``; only ``<message>``
    (which names the file) is kept. Other messages pass unchanged.
    """
    if "Original Traceback" not in message:
        return message
    last = [line.strip() for line in message.splitlines() if line.strip()][-1]
    return re.sub(r"^[\w.]*(Error|Exception): ", "", last)


def _resolve(ref: str):
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def _split_flags(args: list[str]) -> tuple[list[str], list[str], bool, bool]:
    """Split the arguments after the task into (plain overrides, Hydra's flags with their values, whether an
    info flag is present, whether ``-m``/``--multirun`` is); two of Hydra's modes are a user error.

    Hydra's argparse takes the overrides as one trailing list, so ``a=1 -m b=2`` would be "unrecognized
    arguments"; the caller hands Hydra the flags first and the overrides after them.
    """
    overrides, flags, info, takes_value, modes = [], [], False, False, []
    for arg in args:
        flag = arg.split("=", 1)[0]
        if flag in _CONFIG_SOURCE_FLAGS:
            fail(_CONFIG_SOURCE_FLAGS[flag])
        if takes_value:
            flags.append(arg)
            takes_value = False
            continue
        if arg in _MODE_FLAGS and _MODE_FLAGS[arg] not in modes:
            modes.append(_MODE_FLAGS[arg])
        if arg in _INFO_FLAGS:
            info = True
        if arg.startswith("-"):
            flags.append(arg)
            takes_value = arg in _FLAGS_WITH_VALUE
            continue
        overrides.append(arg)
    if len(modes) > 1:
        fail(f"{' and '.join(modes)} cannot be combined: Hydra runs one of --run, --multirun, --cfg, --info")
    return overrides, flags, info, "--multirun" in modes


def _split_sweeps(overrides: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    """Overrides without the sweeps, and each sweep (``a=1,2``) as key → its single-value overrides."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except Exception as err:  # hydra's OverrideParseException and others
        fail(_one_line_hydra_error(err))
    fixed, swept = [], {}
    for raw, ov in zip(overrides, parsed, strict=True):
        if ov.is_add() and _closed_parent(ov.key_or_group):
            fail(_unknown_added_key(ov.key_or_group))
        if ov.is_sweep_override():
            key = ov.get_key_element()
            swept[key] = [f"{key}={v}" for v in ov.sweep_string_iterator()]
        else:
            fixed.append(raw)
    return fixed, swept


# Config nodes whose keys are fixed: ``+key=...`` can only add a key that no code reads (e.g. a typo
# of ``max_views``). Nodes whose additions are checked by their consumer (``+trainer.*`` by Lightning,
# ``+module.params.*`` and ``+pipeline.*.params.*`` by the classes they build) or that legitimately take
# new entries (``+callbacks.*``, ``+logger.*``, ``+hydra.*``, ``+paths.*``) are left open.
_CLOSED_NODES = ("", "data")

# Top-level switches of the tasks: a string such as ``overwrite=no`` would otherwise count as true.
_BOOLEAN_KEYS = ("overwrite", "preview", "resume", "test_after_fit", "deterministic", "head_mesh")


def _closed_parent(key: str) -> bool:
    """True when ``+key`` would add a key under a closed node; ``+group=option`` (a config group, e.g.
    ``+prepare=default``) adds a config, not a key, and stays allowed."""
    from .config_paths import config_dir

    if "/" in key or ("." not in key and (config_dir() / key).is_dir()):
        return False
    return key.rpartition(".")[0] in _CLOSED_NODES


def _unknown_added_key(key: str) -> str:
    return f"+{key}: no such config key (+ adds a key that nothing reads; set an existing key without +)"


def check_top_level_switches(cfg) -> None:
    """Each of ``_BOOLEAN_KEYS`` present at the top of the task config is true or false
    (``deterministic`` may also be Lightning's ``warn``).

    Raises:
        ConfigError: ``"overwrite must be true or false, got 'no'"``.
    """
    from .errors import ConfigError

    for key in _BOOLEAN_KEYS:
        if key not in cfg:
            continue
        value = cfg[key]
        if isinstance(value, bool) or (key == "deterministic" and value == "warn"):
            continue
        also = " (or warn)" if key == "deterministic" else ""
        raise ConfigError(f"{key} must be true or false{also}, got {value!r}")


def os_error_message(err: OSError) -> str:
    """``"<path>: <reason>"`` for a file-system error (permission, missing folder, name too long, ...)."""
    reason = err.strerror or type(err).__name__
    if err.filename is None:
        return f"{reason}: {err}" if str(err) and str(err) != reason else reason
    target = f"{err.filename} -> {err.filename2}" if err.filename2 else str(err.filename)
    return f"{target}: {reason}"


def check_run_folder(cfg, folder_check=None) -> None:
    """The folder Hydra will make for this run (``hydra.run.dir``, or ``hydra.sweep.dir`` of a multirun)
    must be creatable (:func:`~ems_lightning.utils.checks.folder_problem`). Hydra would otherwise fail with
    a traceback when it makes it. An existing ``hydra.run.dir`` must not be another task's run folder (say a
    ``train`` run's given to ``evaluate``), whose ``.hydra/`` record of its config Hydra would overwrite, and
    ``folder_check(folder)`` (the task's ``run_folder_check``), when given, must accept it.

    Raises:
        ConfigError: naming the key (``paths.log_dir`` sets both by default) and the folder.
    """
    from omegaconf import OmegaConf

    from .errors import ConfigError
    from .utils.checks import folder_problem, nearest_existing
    from .utils.run_folders import task_of_run_folder

    global _folder_before_run, _planned_run_folder
    _folder_before_run = _planned_run_folder = None  # nothing left from an earlier command of this process
    multirun = OmegaConf.select(cfg, "hydra.mode", default=None)
    key = "hydra.sweep.dir" if str(multirun).endswith("MULTIRUN") else "hydra.run.dir"
    folder = OmegaConf.select(cfg, key, default=None)
    problem = None if folder is None else folder_problem(folder)
    if problem:
        raise ConfigError(f"{key} (paths.log_dir): cannot make {Path(str(folder)).absolute()}: {problem}")
    if folder is not None and key == "hydra.run.dir":
        _folder_before_run = nearest_existing(folder).resolve()
        run_dir = Path(str(folder)).absolute()
        _planned_run_folder = run_dir.resolve()
        writes_config = OmegaConf.select(cfg, "hydra.output_subdir", default=None) is not None  # hydra=quiet: no
        other = task_of_run_folder(run_dir) if writes_config else None
        this = OmegaConf.select(cfg, "task_name", default=None)
        if other is not None and this is not None and other != this:
            raise ConfigError(f"hydra.run.dir: {run_dir} is the run folder of a {other} run, "
                              f"whose .hydra/ config this {this} run would overwrite: give it a folder of its own")
        if folder_check is not None and run_dir.is_dir():
            folder_check(run_dir)


# the nearest ancestor of the run folder that existed before Hydra ran (set by check_run_folder; the run
# folder's own name holds the time, so only its ancestors are known in advance): the folders below it are
# this run's own, and are removed with the run folder when the task stops on a user error
_folder_before_run: Path | None = None
# the run folder of a single run (set by check_run_folder), for an error raised while Hydra sets it up
_planned_run_folder: Path | None = None


def _remove_fresh_run_folder(out_dir: Path) -> None:
    """Remove a run folder that holds only Hydra's ``.hydra/`` and log, and the empty folders above it
    that Hydra made for it (``outputs/<task>/runs/``), up to the nearest one that existed before."""
    shutil.rmtree(out_dir, ignore_errors=True)
    for parent in out_dir.parents:
        if _folder_before_run is None or _folder_before_run not in parent.parents:
            break  # reached the folder that existed before (or nothing is known)
        try:
            parent.rmdir()  # only if empty
        except OSError:
            break


# Hydra launcher configs that conf/launcher/<name>.yaml selects, and the extra that installs their plugin.
_LAUNCHER_EXTRAS = {"hydra/launcher/joblib": ("joblib", "sweep"), "hydra/launcher/submitit_slurm": ("slurm", "slurm")}


def _one_line_hydra_error(err: Exception) -> str:
    from hydra.errors import MissingConfigException

    if isinstance(err, MissingConfigException) and err.options is not None:
        missing = (err.missing_cfg_file or "").strip("'")
        if missing in _LAUNCHER_EXTRAS:  # launcher=<name> selects a Hydra plugin that is not installed
            name, extra = _LAUNCHER_EXTRAS[missing]
            plugin = missing.rsplit("/", 1)[-1]
            return f"launcher={name} needs Hydra's {plugin} launcher plugin: pip install 'ems_lightning[{extra}]'"
        group = missing.rsplit("/", 1)[0] if "/" in missing else missing
        hint = did_you_mean(missing.rsplit("/", 1)[-1], err.options)
        return f"config option '{missing}' does not exist; available options in '{group}': {err.options}{hint}"
    text = str(err).split("\nConfig search path")[0]
    unknown = re.match(r"Could not override '([^']+)'\.\s+To append to your config use \+", text)
    if unknown:  # Hydra's advice to add the key with + would make it a key that nothing reads
        nested = re.search(r"full_key: (\S+)", str(err.__cause__ or ""))
        key = unknown.group(1)
        if nested and nested.group(1) != key:  # a mapping given for an existing node, with a key it lacks
            return (f"{key}: no such config key for this task: {nested.group(1)} (to replace the whole node, "
                    f"drop it first: '~{key}' +{key}=...)")
        return f"{key}: no such config key for this task"
    return " ".join(text.replace("\t", " ").split())


def _experiment_of_another_task(spec: TaskSpec, overrides: list[str], err: Exception) -> str | None:
    """The message for ``experiment=<name>`` of another task (a paper table under ``train``, a training
    recipe under ``evaluate``): its defaults override a config group this task does not have."""
    from .config_paths import config_dir

    group = re.search(r"Could not override '([^']+)'\. No match in the defaults list", str(err))
    names = [o.split("=", 1)[1] for o in overrides if o.startswith("experiment=")]
    if not group or not names:
        return None
    try:  # only when the experiment itself overrides that group (not the user's own `logger=...`)
        text = (config_dir() / "experiment" / f"{names[-1]}.yaml").read_text()
    except OSError:
        return None
    # `- override /module: ...` in its defaults, or `row: a,b` in its sweep
    if not re.search(rf"^\s*(-\s*override\s+/)?{re.escape(group.group(1))}\s*:", text, re.MULTILINE):
        return None
    return (f"experiment={names[-1]} is not an experiment of the {spec.name} task: it sets '{group.group(1)}', "
            f"which {spec.name} has no config group for (see the usage line in conf/experiment/{names[-1]}.yaml)")


def compose_config(spec: TaskSpec, overrides: list[str], multirun: bool = True):
    """Compose (and validate) the task's config the way Hydra will, without running anything.

    A sweep is checked run by run: every value of every swept key, the other swept keys at their first
    value. That covers sweeps on the command line (``a=1,2``) and the sweep a config defines itself
    (``hydra.sweeper.params``, e.g. the ``row`` of a paper-table experiment; the command line replaces
    a key it also sweeps), so a row needing a checkpoint that was not given stops the sweep before any
    row runs. A config that sweeps itself puts each run in a fixed folder, so sweeping any other key with
    it is refused.

    Without ``multirun`` (no ``-m`` on the command line) a sweep on the command line is refused: Hydra would
    stop with its several-line "Ambiguous value" advice.

    Raises:
        SystemExit(2): with a one-line message on any composition or validation error.
    """
    fixed, swept = _split_sweeps(overrides)
    if swept and not multirun:
        raw = next(o for o in overrides if o not in fixed)
        key, _, value = raw.partition("=")
        fail(f"{raw}: a comma-separated value is a sweep; add -m to run one job per value, or give a list "
             f"{key}=[{value}] or a string \"{key}='{value}'\" (the outer quotes keep the inner ones from the shell)")
    _, config_sweep, folders = _compose_one(spec, _at_first_values(fixed, swept), validate=False)
    # keys the sweep's folders are made of (`tables_name`, `paths.log_dir`) give each value its own folder
    extra = [key for key in swept if key not in config_sweep and "${" + key not in folders]
    if config_sweep and extra:
        # a config that sweeps itself (a paper table's rows) writes each of its runs to a fixed folder
        # (hydra.sweep.subdir), so the runs of another swept key would overwrite each other there
        own = ", ".join(sorted(config_sweep))
        fail(f"this config sweeps {own} into one fixed folder per value, so sweeping {', '.join(extra)} as well "
             f"would write several runs into each; run one sweep per value of {extra[0]} "
             f"(each with its own tables_name=... or hydra.sweep.dir=...)")
    for key, values in config_sweep.items():
        if key not in swept:
            swept[key] = _split_sweeps([f"{key}={values}"])[1].get(key, [f"{key}={values}"])
    firsts = {key: values[0] for key, values in swept.items()}
    task_cfg = _compose_one(spec, [*fixed, *firsts.values()])[0]  # the first run (the only one without sweeps)
    for key, values in swept.items():  # then each other value of each key, the rest at their first
        others = [first for k, first in firsts.items() if k != key]
        for value in values[1:]:
            _compose_one(spec, [*fixed, *others, value])
    return task_cfg


def _at_first_values(fixed: list[str], swept: dict[str, list[str]]) -> list[str]:
    """The overrides of a sweep's first run: the fixed ones and each swept key at its first value."""
    return [*fixed, *(first for values in swept.values() for first in values[:1])]


def _compose_one(spec: TaskSpec, overrides: list[str], validate: bool = True):
    """The task config of one run (checked by the task's validator unless ``validate=False``), the config's
    own sweep (``hydra.sweeper.params``, key → comma-separated values) and, when it has one, the unresolved
    ``hydra.sweep.dir`` and ``subdir`` its runs go to (e.g. ``${paths.log_dir}/tables/${tables_name}/roots``)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf, open_dict

    from .config_paths import config_dir
    from .utils.resolvers import register_resolvers

    register_resolvers()
    try:
        with initialize_config_dir(str(config_dir()), version_base="1.3", job_name=spec.name):
            cfg = compose(spec.config, overrides=overrides, return_hydra_config=True)
            # `${hydra:runtime.output_dir}` only exists once Hydra runs; resolve against a stand-in.
            with open_dict(cfg):
                cfg.hydra.runtime.output_dir = "<run dir>"
            HydraConfig.instance().set_config(cfg)
            task_cfg = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
            OmegaConf.resolve(task_cfg)
            missing = sorted(OmegaConf.missing_keys(task_cfg))
            if missing and validate:
                raise ValueError(f"missing value for {', '.join(missing)} (give {missing[0]}=...)")
            params = OmegaConf.select(cfg, "hydra.sweeper.params", default=None)
            sweep_params = {str(k): str(v) for k, v in (params or {}).items()}
            folders = ""
            if sweep_params:
                raw = OmegaConf.to_container(cfg.hydra.sweep, resolve=False)
                folders = f"{raw.get('dir', '')} {raw.get('subdir', '')}"
            if validate:
                check_top_level_switches(task_cfg)
                check_run_folder(cfg, _resolve(spec.run_folder_check) if spec.run_folder_check else None)
    except EMSUserError as err:
        fail(str(err))
    except Exception as err:  # hydra and omegaconf raise several types
        cause = user_error_cause(err)  # e.g. a DataError of a resolver (${ems_weights:...}) that OmegaConf wraps
        fail(str(cause) if cause else _experiment_of_another_task(spec, overrides, err) or _one_line_hydra_error(err))
    finally:
        GlobalHydra.instance().clear()
        HydraConfig.instance().cfg = None
    if spec.validator and validate:
        try:
            _resolve(spec.validator)(task_cfg)
        except EMSUserError as err:
            fail(str(err))
        except OSError as err:  # a path the checks could not even look at, e.g. a name over 255 bytes
            fail(os_error_message(err))
    return task_cfg, sweep_params, folders


def _run_with_hydra(spec: TaskSpec, args: list[str], original_argv: list[str]) -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from .config_paths import config_dir
    from .utils.resolvers import register_resolvers
    from .utils.writer_threads import silence_tensorboard_writer_tracebacks

    register_resolvers()
    task_fn = _resolve(spec.target)

    def entry(cfg):
        sys.argv = original_argv  # keep the task name for Lightning's DDP relaunch
        out_dir = Path(HydraConfig.get().runtime.output_dir).resolve()
        fresh = _is_fresh_run_folder(out_dir)
        silence_tensorboard_writer_tracebacks()  # their error is raised again here, and reported once
        try:
            return task_fn(cfg)
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM: run_main prints the line, with what is left where
            global _interrupted_note
            _interrupted_note = _what_an_interrupt_left(spec.name, out_dir)
            raise
        except BrokenPipeError:  # its output's reader left (`| head`): past Hydra's report, run_main ends quietly
            raise _OutputReaderLeft from None
        except (EMSUserError, OSError, MemoryError) as err:  # OSError: a file or folder it could not read or write
            if isinstance(err, MemoryError):  # e.g. numpy's "Unable to allocate 74.5 GiB for an array ..."
                message = f"out of memory: {' '.join(str(err).split()) or 'an allocation failed'}"
            else:
                message = str(err) if isinstance(err, EMSUserError) else os_error_message(err)
            if isinstance(err, OSError) and err.filename is None and err.errno in (errno.ENOSPC, errno.EDQUOT):
                message = f"{out_dir}: {err.strerror} (writing this run's logs)"  # e.g. TensorBoard's event file
            if fresh and any(out_dir.rglob("*.ckpt")):  # finished epochs (e.g. before a failing test loop)
                message += f" (the checkpoints this run saved are kept in {out_dir})"
            elif fresh:
                _remove_fresh_run_folder(out_dir)
            fail(message)

    sys.argv = [original_argv[0], *args]
    user_full_error = os.environ.get("HYDRA_FULL_ERROR")
    # Hydra prints a traceback for an error of its own and exits 1; with this set it raises it instead, so
    # that a file-system error in what Hydra writes before the task (its .hydra/ config, the log file: a full
    # disk, a file in the way) becomes one line here. A task's own errors never reach Hydra (`entry`).
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        hydra.main(version_base="1.3", config_path=str(config_dir()), config_name=spec.config)(entry)()
    except OSError as err:
        _fail_in_hydra_setup(err)
    finally:
        sys.argv = original_argv
        if user_full_error is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = user_full_error


class _OutputReaderLeft(BaseException):
    """A task's stdout went into a pipe whose reader closed it. Not an ``Exception``, so Hydra lets it pass
    without its "Error executing job" report, as it does Ctrl-C."""


# what an interrupted task left, for run_main's line (set by _run_with_hydra's entry): "" when nothing
_interrupted_note = ""


def _what_an_interrupt_left(task: str, out_dir: Path) -> str:
    """The end of the line for a task stopped by Ctrl-C or SIGTERM: where ``train`` can resume from, or the
    ``evaluate`` run folder that holds no ``metrics.json`` (a rerun into it recomputes the run); ``""`` when
    nothing of the run is left to point at."""
    last = out_dir / "checkpoints" / "last.ckpt"
    if task == "train" and last.is_file():
        return f" (resume with ckpt_path={last})"
    if task == "evaluate" and out_dir.is_dir() and not (out_dir / "metrics.json").exists():
        return f" ({out_dir} is unfinished: no metrics.json)"
    return ""


def _is_fresh_run_folder(out_dir: Path) -> bool:
    """Whether ``out_dir`` is a run folder that Hydra just made and that holds only its ``.hydra/`` and log,
    so that it is removed when the run stops on an error: not the working folder, not a folder that existed
    before (the user's to keep), not a DDP child's (it belongs to rank 0)."""
    return (
        out_dir.is_dir()
        and out_dir != Path.cwd().resolve()
        and out_dir != _folder_before_run
        and "LOCAL_RANK" not in os.environ
        and all(p.name == ".hydra" or p.suffix == ".log" for p in out_dir.iterdir())
    )


def _fail_in_hydra_setup(err: OSError) -> None:
    """One line for a file-system error raised while Hydra set the run up, and the half-made run folder
    removed."""
    out_dir = _planned_run_folder
    message = os_error_message(err)
    if err.filename is None and out_dir is not None:  # a failed write names no file: name the run folder
        message = f"{out_dir}: {err.strerror or type(err).__name__} (writing Hydra's record of this run)"
    if out_dir is not None and _is_fresh_run_folder(out_dir):
        _remove_fresh_run_folder(out_dir)
    fail(message)


def main(argv: list[str] | None = None) -> int:
    original_argv = list(sys.argv) if argv is None else [sys.argv[0], *argv]
    args = original_argv[1:]
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    name, rest = args[0], args[1:]
    spec = TASKS.get(name)
    if spec is None:
        fail(f"unknown task '{name}'; tasks: {', '.join(TASKS)}{did_you_mean(name, TASKS)}")
    if spec.target is None:
        fail(f"task '{name}' is not available yet: {spec.pending}")
    if name != "train":
        # SIGTERM as Ctrl-C, and both recorded, so that one a library swallows still stops the run before it
        # commits an output (utils/interrupts.py). Not for train: Lightning's own handlers (a graceful stop at
        # the end of a batch, in step across DDP ranks) would call these; run_train turns the stop into
        # Terminated
        interrupts.reset()
        interrupts.install()
    overrides, flags, info, multirun = _split_flags(rest)
    from .config_paths import config_dir

    try:
        config_dir()  # EMS_LIGHTNING_CONFIG_DIR pointing at no configs
    except EMSUserError as err:
        fail(str(err))
    if not info:
        compose_config(spec, overrides, multirun)
    else:  # --help, --cfg, ...: Hydra composes too, and answers a missing module=... with a traceback
        _compose_one(spec, _at_first_values(*_split_sweeps(overrides)), validate=False)
    os.environ.setdefault("HYDRA_FULL_ERROR", "0")
    _run_with_hydra(spec, [*flags, *overrides], original_argv)
    interrupts.raise_if_interrupted()  # a signal some library swallowed: not a success
    return 0


def run_main() -> int:
    """``main`` with Ctrl-C as one line and exit code 130, SIGTERM as one line and 143 (128 + 15); writes are
    atomic, so nothing half-written stays. Output into a pipe its reader closed ends quietly with 141."""
    global _interrupted_note
    _interrupted_note = ""
    try:
        return main()
    except Terminated:
        print(f"ems_lightning: terminated{_interrupted_note}", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"ems_lightning: interrupted{_interrupted_note}", file=sys.stderr)
        return 130
    except (BrokenPipeError, _OutputReaderLeft):  # `ems_lightning --help | head -1`: the reader left, say nothing
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at the final flush
        return 141  # 128 + SIGPIPE, as a tool killed by the closed pipe


if __name__ == "__main__":
    sys.exit(run_main())
