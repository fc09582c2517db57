"""Command line: ``python -m ems_lightning <task> [hydra overrides]``.

User errors (unknown task, unknown override or config option, invalid value,
missing data) print one line on stderr and exit with code 2. Before Hydra runs a
task, the config is composed and validated here, so a bad command leaves no run
directory behind.

Lightning's DDP launcher re-runs ``python -m ems_lightning.__main__`` with
``sys.argv[1:]``; the task name therefore stays in ``sys.argv`` while a task runs.
"""

from __future__ import annotations

import importlib
import os
import shutil
import sys
from pathlib import Path

from .errors import EMSUserError
from .tasks import TASKS, TaskSpec

# Hydra command-line flags that take a value, and flags that disable pre-validation.
_FLAGS_WITH_VALUE = {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name", "-cn",
                     "--config-dir", "-cd", "--experimental-rerun", "--shell-completion", "-sc"}
_INFO_FLAGS = {"--help", "-h", "--hydra-help", "--version", "--info", "-i", "--shell-completion", "-sc"}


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
        "  python -m ems_lightning synth out=data/brows data.num_identities=10 seed=1",
        "  python -m ems_lightning plugins format=json",
        "  python -m ems_lightning train module=<name> trainer.fast_dev_run=true",
        "",
        "'python -m ems_lightning <task> --help' shows the task's config (Hydra help).",
    ]
    return "\n".join(lines)


def fail(message: str, code: int = 2) -> None:
    """Print one line on stderr and exit."""
    print(f"ems_lightning: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(code)


def _resolve(ref: str):
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def _split_flags(args: list[str]) -> tuple[list[str], bool]:
    """Return (plain overrides, whether an info flag is present)."""
    overrides, info, skip = [], False, False
    for arg in args:
        if skip:
            skip = False
            continue
        if arg in _INFO_FLAGS:
            info = True
        if arg.startswith("-"):
            skip = arg in _FLAGS_WITH_VALUE
            continue
        overrides.append(arg)
    return overrides, info


def _first_of_sweeps(overrides: list[str]) -> list[str]:
    """Replace each sweep override (``a=1,2``) by its first value for pre-validation."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    out = []
    for raw, ov in zip(overrides, parsed, strict=True):
        if ov.is_sweep_override():
            first = next(iter(ov.sweep_string_iterator()))
            out.append(f"{ov.get_key_element()}={first}")
        else:
            out.append(raw)
    return out


def _one_line_hydra_error(err: Exception) -> str:
    from hydra.errors import MissingConfigException

    if isinstance(err, MissingConfigException) and err.options is not None:
        missing = (err.missing_cfg_file or "").strip("'")
        group = missing.rsplit("/", 1)[0] if "/" in missing else missing
        return f"config option '{missing}' does not exist; available options in '{group}': {err.options}"
    text = str(err).split("\nConfig search path")[0]
    return " ".join(text.replace("\t", " ").split())


def compose_config(spec: TaskSpec, overrides: list[str]):
    """Compose (and validate) the task's config the way Hydra will, without running anything.

    Raises:
        SystemExit(2): with a one-line message on any composition or validation error.
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf, open_dict

    from .config_paths import config_dir
    from .utils.resolvers import register_resolvers

    register_resolvers()
    try:
        overrides = _first_of_sweeps(overrides)
        with initialize_config_dir(str(config_dir()), version_base="1.3", job_name=spec.name):
            cfg = compose(spec.config, overrides=overrides, return_hydra_config=True)
            # `${hydra:runtime.output_dir}` only exists once Hydra runs; resolve against a stand-in.
            with open_dict(cfg):
                cfg.hydra.runtime.output_dir = "<run dir>"
            HydraConfig.instance().set_config(cfg)
            task_cfg = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
            OmegaConf.resolve(task_cfg)
            missing = sorted(OmegaConf.missing_keys(task_cfg))
            if missing:
                raise ValueError(f"missing value for {', '.join(missing)} (give {missing[0]}=...)")
    except Exception as err:  # hydra and omegaconf raise several types
        fail(_one_line_hydra_error(err))
    finally:
        GlobalHydra.instance().clear()
        HydraConfig.instance().cfg = None
    if spec.validator:
        try:
            _resolve(spec.validator)(task_cfg)
        except EMSUserError as err:
            fail(str(err))
    return task_cfg


def _run_with_hydra(spec: TaskSpec, args: list[str], original_argv: list[str]) -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from .config_paths import config_dir
    from .utils.resolvers import register_resolvers

    register_resolvers()
    task_fn = _resolve(spec.target)

    def entry(cfg):
        sys.argv = original_argv  # keep the task name for Lightning's DDP relaunch
        out_dir = Path(HydraConfig.get().runtime.output_dir).resolve()
        # a run folder that Hydra just made holds only its .hydra/ and log: remove it on a user
        # error (not in a DDP child, whose folder belongs to rank 0)
        fresh = (
            out_dir != Path.cwd().resolve()
            and "LOCAL_RANK" not in os.environ
            and all(p.name == ".hydra" or p.suffix == ".log" for p in out_dir.iterdir())
        )
        try:
            return task_fn(cfg)
        except EMSUserError as err:
            if fresh:
                shutil.rmtree(out_dir, ignore_errors=True)
            fail(str(err))

    sys.argv = [original_argv[0], *args]
    try:
        hydra.main(version_base="1.3", config_path=str(config_dir()), config_name=spec.config)(entry)()
    finally:
        sys.argv = original_argv


def main(argv: list[str] | None = None) -> int:
    original_argv = list(sys.argv) if argv is None else [sys.argv[0], *argv]
    args = original_argv[1:]
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    name, rest = args[0], args[1:]
    spec = TASKS.get(name)
    if spec is None:
        import difflib

        close = difflib.get_close_matches(name, list(TASKS), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        fail(f"unknown task '{name}'; tasks: {', '.join(TASKS)}{hint}")
    if spec.target is None:
        fail(f"task '{name}' is not available yet: {spec.pending}")
    overrides, info = _split_flags(rest)
    if not info:
        compose_config(spec, overrides)
    os.environ.setdefault("HYDRA_FULL_ERROR", "0")
    _run_with_hydra(spec, rest, original_argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
