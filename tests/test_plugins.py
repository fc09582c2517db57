"""Third-party plugins: the README example, entry points, config lists, training through the CLI."""

import json
import re
from pathlib import Path

import pytest

from conftest import REPO, run_cli


def _readme_block(kind: str) -> str:
    text = (REPO / "README.md").read_text()
    match = re.search(rf"<!-- plugin-example:{kind} -->\s*```\w+\n(.*?)```", text, re.S)
    assert match, f"README has no plugin-example:{kind} block"
    return match.group(1)


def _install_plugin(tmp_path: Path, with_entry_point: bool) -> Path:
    """Write the README's plugin package (+ installed-distribution metadata) under tmp_path/site."""
    site = tmp_path / "site"
    pkg = site / "my_brows"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(_readme_block("python"))
    if with_entry_point:
        dist = site / "my_brows-0.1.dist-info"
        dist.mkdir()
        (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-brows\nVersion: 0.1\n")
        (dist / "entry_points.txt").write_text("[ems_lightning.plugins]\nmy_brows = my_brows\n")
    return site


def _env(env: dict, site: Path) -> dict:
    return {**env, "PYTHONPATH": f"{site}:{env['PYTHONPATH']}"}


def test_entry_point_plugin_shows_up_with_its_origin(tmp_path, isolated_env):
    site = _install_plugin(tmp_path, with_entry_point=True)
    env = _env(isolated_env, site)
    res = run_cli(["plugins", "format=json"], env=env)
    assert res.returncode == 0, res.stderr
    assert "tiny_density" in json.loads(res.stdout)["modules"]
    text = run_cli(["plugins"], env=env).stdout
    line = next(ln for ln in text.splitlines() if "tiny_density" in ln)
    assert "my_brows" in line and "entry-point my_brows (my-brows)" in line


def test_a_broken_entry_point_is_skipped_with_a_warning_and_the_others_load(tmp_path, isolated_env):
    site = _install_plugin(tmp_path, with_entry_point=True)
    broken = site / "broken_pkg-0.1.dist-info"
    broken.mkdir()
    (broken / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-pkg\nVersion: 0.1\n")
    (broken / "entry_points.txt").write_text("[ems_lightning.plugins]\nbroken = no_such_module_xyz\n")
    res = run_cli(["plugins", "format=json"], env=_env(isolated_env, site))
    assert res.returncode == 0, res.stderr
    assert "tiny_density" in json.loads(res.stdout)["modules"]  # the working plugin still registers
    assert ("plugin entry point broken = no_such_module_xyz (broken-pkg) failed to load and is skipped: "
            "ModuleNotFoundError") in res.stderr


def test_config_list_plugin_is_loaded(tmp_path, isolated_env):
    site = _install_plugin(tmp_path, with_entry_point=False)
    env = _env(isolated_env, site)
    assert "tiny_density" not in json.loads(run_cli(["plugins", "format=json"], env=env).stdout)["modules"]
    res = run_cli(["plugins", "format=json", "plugins=[my_brows]"], env=env)
    assert res.returncode == 0, res.stderr
    assert "tiny_density" in json.loads(res.stdout)["modules"]
    # the plugins task names where the entry came from: the config list, not an entry point
    text = run_cli(["plugins", "plugins=[my_brows]"], env=env).stdout
    line = next(ln for ln in text.splitlines() if "tiny_density" in ln)
    assert "my_brows" in line and "entry-point" not in line


def test_plugins_given_as_a_string_is_a_one_line_error(tmp_path, isolated_env):
    res = run_cli(["plugins", "plugins=nonexistent_mod"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip() == ("ems_lightning: error: plugins must be a list of module names, got "
                                  "'nonexistent_mod' (write plugins=[nonexistent_mod])")


def test_load_config_plugins_takes_a_list_of_module_names():
    from omegaconf import OmegaConf

    from ems_lightning.errors import ConfigError
    from ems_lightning.plugins import load_config_plugins

    load_config_plugins(None)
    load_config_plugins(OmegaConf.create(["json"]))  # a config list, as composed by Hydra
    for bad in ["json", "", 5, OmegaConf.create({"json": 1})]:
        with pytest.raises(ConfigError, match="^plugins must be a list of module names, got "):
            load_config_plugins(bad)
    for entry in [5, "", ".relative"]:  # each entry is checked before any module is imported
        with pytest.raises(ConfigError, match="^plugins: entries must be module names, got "):
            load_config_plugins(["nonexistent_mod", entry])


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("def broken(:\n",
         r"^plugins: importing 'bad_plugin_\w+' failed: SyntaxError: .*bad_plugin_\w+\.py, line 1\)$"),
        ("raise RuntimeError('no licence\\nfound')\n",
         r"^plugins: importing 'bad_plugin_\w+' failed: RuntimeError: no licence found$"),
    ],
)
def test_a_plugin_that_fails_on_import_is_a_one_line_config_error(tmp_path, monkeypatch, source, expected):
    from ems_lightning.errors import ConfigError
    from ems_lightning.plugins import load_config_plugins

    name = f"bad_plugin_{len(source)}"
    (tmp_path / f"{name}.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match=expected):
        load_config_plugins([name])


def test_readme_command_trains_the_plugin_module(tmp_path, isolated_env, tiny_dataset):
    site = _install_plugin(tmp_path, with_entry_point=False)
    command = " ".join(_readme_block("shell").replace("\\\n", " ").split())
    args = command.split()[3:]  # drop "python -m ems_lightning"
    assert args[0] == "train"
    res = run_cli([*args, f"data.root={tiny_dataset}"], env=_env(isolated_env, site), cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics_files = list((tmp_path / "outputs" / "train" / "runs").glob("*/metrics.json"))
    assert len(metrics_files) == 1
    metrics = json.loads(metrics_files[0].read_text())
    assert "train/loss" in metrics and "val/loss" in metrics


def test_train_writes_checkpoints_tensorboard_and_is_deterministic(tmp_path, isolated_env, tiny_dataset):
    site = _install_plugin(tmp_path, with_entry_point=True)
    env = _env(isolated_env, site)
    args = ["train", "module=custom", "module.name=tiny_density", f"data.root={tiny_dataset}",
            "trainer.max_epochs=2", "trainer.limit_train_batches=2", "trainer.limit_val_batches=1", "seed=3"]
    runs = []
    for _ in range(2):
        res = run_cli(args, env=env, cwd=tmp_path)
        assert res.returncode == 0, res.stderr[-3000:]
    for run in sorted((tmp_path / "outputs" / "train" / "runs").iterdir()):
        runs.append(json.loads((run / "metrics.json").read_text()))
        assert (run / "checkpoints" / "last.ckpt").is_file()
        assert list((run / "checkpoints").glob("best-*.ckpt"))
        assert list((run / "tensorboard").glob("events.out.tfevents.*"))
    assert len(runs) == 2 and runs[0] == runs[1]  # same seed and config, same metrics


def test_ddp_relaunch_keeps_the_task(tmp_path, isolated_env, tiny_dataset):
    """Two CPU processes on gloo train a RootFinder (a BatchNorm U-Net: trainer=ddp leaves SyncBatchNorm,
    which needs CUDA, off on CPU); the child process relaunches the same task."""
    args = ["train", "module=rootfinder", "module.params.base_channels=4", "module.params.depth=2",
            f"data.root={tiny_dataset}", "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2",
            "trainer.max_epochs=1", "trainer.limit_train_batches=2", "trainer.limit_val_batches=1", "logger=csv",
            "callbacks=none", "module.callbacks.root_metrics.num_views=1"]
    res = run_cli(args, env=isolated_env, cwd=tmp_path, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in res.stderr + res.stdout
    assert len(list((tmp_path / "outputs" / "train" / "runs").glob("*/metrics.json"))) == 1


def test_missing_data_root_is_caught_before_the_run(tmp_path, isolated_env):
    site = _install_plugin(tmp_path, with_entry_point=True)
    args = ["train", "module=custom", "module.name=tiny_density", f"data.root={tmp_path / 'nowhere'}"]
    res = run_cli(args, env=_env(isolated_env, site), cwd=tmp_path)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "nowhere: dataset folder not found" in lines[0], res.stderr
    assert not (tmp_path / "outputs").exists()


def test_data_error_during_a_run_leaves_no_run_folder(tmp_path, isolated_env, tiny_dataset):
    import shutil

    import numpy as np

    site = _install_plugin(tmp_path, with_entry_point=True)
    root = tmp_path / "broken"
    shutil.copytree(tiny_dataset, root)
    for fibers in (root / "models").glob("*/fibers.npy"):
        np.save(fibers, np.zeros((3, 7, 3), np.float32))
    args = ["train", "module=custom", "module.name=tiny_density", f"data.root={root}"]
    res = run_cli(args, env=_env(isolated_env, site), cwd=tmp_path)
    assert res.returncode == 2
    errors = [ln for ln in res.stderr.splitlines() if "error" in ln.lower()]
    assert len(errors) == 1 and "fibers.npy: expected shape (N, 20, 3)" in errors[0], res.stderr
    assert "Traceback" not in res.stderr
    runs = tmp_path / "outputs" / "train" / "runs"
    assert not runs.exists() or not any(runs.iterdir())


def _readme_command(kind: str) -> list[list[str]]:
    """The README block's commands as argument lists, ``python -m ems_lightning`` dropped."""
    import shlex

    commands = []
    for line in _readme_block(kind).replace("\\\n", " ").splitlines():
        if line.strip():
            words = shlex.split(line)
            assert words[:3] == ["python", "-m", "ems_lightning"], line
            commands.append(words[3:])
    return commands


def test_readme_strategy_plugins_run_in_the_pipeline_and_in_a_table(tmp_path, isolated_env, tiny_dataset):
    """The README's root strategy, orienter and ender, selected on the command line as it shows, and its own
    table row (a config folder on Hydra's search path) swept beside a built-in row and printed by ``tables``."""
    site = tmp_path / "site"
    (site / "my_strategies").mkdir(parents=True)
    (site / "my_strategies" / "__init__.py").write_text(_readme_block("strategies"))
    env = _env(isolated_env, site)
    (command,) = _readme_command("strategies-shell")
    run = tmp_path / "run"
    res = run_cli([*command, f"data.root={tiny_dataset}", f"hydra.run.dir={run}"], env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())
    assert (metrics["roots"], metrics["orienter"], metrics["ender"]) == ("mask_grid", "lateral", "fixed_steps")
    assert metrics["num_views"] == 2 and metrics["num_fibers"] > 0 and 0 <= metrics["iou"] <= 1

    conf = tmp_path / "my_conf"
    (conf / "pipeline" / "roots").mkdir(parents=True)
    (conf / "pipeline" / "roots" / "mask_grid.yaml").write_text("name: mask_grid\nparams: {spacing: 3}\n")
    (conf / "row").mkdir()
    (conf / "row" / "comparison_grid.yaml").write_text(_readme_block("row"))
    sweep, tables = _readme_command("row-shell")
    weights = {key: str(REPO / "weights" / f"{key.split('.')[1]}.ckpt")
               for key in ("ckpt.rootfinder", "ckpt.oripredictor", "ckpt.fiberender")}
    sweep = [f"hydra.searchpath=[file://{conf}]" if a.startswith("hydra.searchpath=")
             else f"{a.split('=')[0]}={weights[a.split('=')[0]]}" if a.startswith("ckpt.") else a for a in sweep]
    res = run_cli([*sweep, f"data.root={tiny_dataset}"], env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert json.loads((tmp_path / "outputs/tables/default/comparison/grid/metrics.json").read_text())[
        "roots"] == "mask_grid"
    res = run_cli([*tables, '+tables.comparison.rows.grid={label:"Grid roots"}'], env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = [line.split("|")[1].strip() for line in res.stdout.splitlines() if line.startswith("| ")]
    assert "Grid roots" in rows and "Rule-based (paper: Rotger et al. 2019)" in rows, res.stdout
