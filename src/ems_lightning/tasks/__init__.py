"""Task table of the command line: ``python -m ems_lightning <task> [hydra overrides]``.

Each task names its config (``conf/<config>.yaml``), its implementation as a lazy
``"module:function"`` reference (so ``--help`` imports nothing heavy) and an
optional validator run on the composed config before Hydra creates any output.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskSpec:
    name: str
    summary: str
    target: str | None
    """``"package.module:function(cfg)"``, or None for a task that has not landed yet."""
    config: str | None = None
    validator: str | None = None
    """``"package.module:function(cfg)"`` raising ConfigError on invalid values."""
    pending: str = ""
    """Why the task is not available yet (shown when ``target`` is None)."""
    run_folder_check: str | None = None
    """``"package.module:function(folder: Path)"`` raising ConfigError when an existing ``hydra.run.dir`` holds
    what the task must not replace; called before Hydra writes anything there."""


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec(
            "train",
            "train a network (module=<name>) on a dataset (data=<preset>)",
            "ems_lightning.tasks.train:run_train",
            "train",
            "ems_lightning.tasks.train:validate_train",
        ),
        TaskSpec(
            "synth",
            "generate the procedural EBStore-like dataset (out=DIR data.num_identities=K seed=S)",
            "ems_lightning.tasks.synth:run_synth",
            "synth",
            "ems_lightning.tasks.synth:validate_synth",
        ),
        TaskSpec(
            "plugins",
            "list every registry entry and where it came from (format=text|json)",
            "ems_lightning.tasks.plugins:run_plugins",
            "plugins",
        ),
        TaskSpec(
            "evaluate",
            "evaluate a strategy on a split and write metrics.json (stage=roots pipeline/roots=<name>)",
            "ems_lightning.tasks.evaluate:run_evaluate",
            "evaluate",
            "ems_lightning.tasks.evaluate:validate_evaluate",
            run_folder_check="ems_lightning.tasks.evaluate:check_run_folder_is_evaluates",
        ),
        TaskSpec(
            "tables",
            "aggregate paper-table runs into markdown beside the paper's numbers (dir=outputs/tables/default)",
            "ems_lightning.tasks.tables:run_tables",
            "tables",
        ),
        TaskSpec(
            "reconstruct",
            "reconstruct a 3D eyebrow from a portrait or a folder of them (input=photo.jpg out=DIR)",
            "ems_lightning.tasks.reconstruct:run_reconstruct",
            "reconstruct",
            "ems_lightning.tasks.reconstruct:validate_reconstruct",
        ),
    )
}
