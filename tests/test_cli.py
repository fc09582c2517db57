"""The command line: help, one-line user errors with exit code 2, pending tasks, configs."""

import json

import pytest

from conftest import run_cli


def test_help_lists_every_task(isolated_env):
    res = run_cli(["--help"], env=isolated_env)
    assert res.returncode == 0
    for task in ("train", "evaluate", "reconstruct", "synth", "plugins", "tables"):
        assert f"  {task} " in res.stdout


@pytest.mark.parametrize(
    "args,needle",
    [
        (["trian"], "unknown task 'trian'"),
        (["evaluate", "stage=bogus"], "stage must be one of ['roots', 'orientation', 'length', 'full'], got 'bogus'"),
        (["evaluate", "pipeline/roots=nope"], "config option 'pipeline/roots/nope' does not exist"),
        (["reconstruct", "input=x.jpg", "out=o"], "input=x.jpg: no such file or folder"),
        (["reconstruct", "input=x.jpg"], "missing value for out (give out=...)"),
        (["tables"], "missing value for dir (give dir=...)"),
        (["synth", "data.no_such_key=1"], "data.no_such_key"),
        (["train", "module=nope"], "config option 'module/nope' does not exist"),
        (["train", "trainer=tpu", "module=custom", "module.name=x"], "trainer/tpu"),
        (["train"], "You must specify 'module'"),
        (["synth", "data.num_identities=-3"], "data.num_identities must be >= 1, got -3"),
        (["synth", "data.image_width=0"], "data.image_width must be >= 16, got 0"),
        (["synth", "data.num_identities=abc"], "data.num_identities must be of type int"),
        (["train", "module=custom", "module.name=nope"], "unknown modules 'nope'"),
        (["train", "module=custom", "module.name=x", "data.orientation_source=video"], "data.orientation_source"),
        (["train", "module=custom", "module.name=x", "data.augment.rotation_deg=-2"], "data.augment.rotation_deg"),
        (["train", "module=custom", "module.name=x", "data.name=nope"], "unknown datasets 'nope'"),
        (["plugins", "format=xml"], "format must be one of"),
        (["plugins", "plugins=[no_such_pkg_xyz]"], "plugins: cannot import 'no_such_pkg_xyz'"),
    ],
)
def test_user_errors_are_one_line_exit_2(args, needle, isolated_env, tmp_path):
    res = run_cli(args, env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert needle in lines[0]
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "outputs").exists()  # nothing half-written


def test_plugins_json_lists_registries(isolated_env):
    res = run_cli(["plugins", "format=json"], env=isolated_env)
    assert res.returncode == 0, res.stderr
    table = json.loads(res.stdout)
    assert set(table) == {"roots", "orienters", "enders", "modules", "datasets", "orientation_filters",
                                   "face_detectors", "brow_regions", "brow_maskers"}
    assert "gabor" in table["orientation_filters"] and "synth" in table["datasets"]


def test_synth_cli_writes_a_dataset(isolated_env, tmp_path):
    out = tmp_path / "brows"
    args = ["synth", f"out={out}", "data.num_identities=2", "data.val_identities=0", "data.test_identities=1",
            "data.views_per_model=1", "data.image_width=96", "data.image_height=48", "seed=4"]
    res = run_cli(args, env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    index = json.loads((out / "dataset.json").read_text())
    assert index["config"]["seed"] == 4 and index["num_models"] == 4
    assert (out / "preview.png").is_file()
    again = run_cli(args, env=isolated_env, cwd=tmp_path)  # refuses to clobber a finished dataset
    assert again.returncode == 2 and "already exists" in again.stderr


def test_configs_compose_for_every_option():
    """Every option of every config group composes (lightning-hydra-template style)."""
    from hydra import compose, initialize_config_dir

    from ems_lightning.config_paths import config_dir

    root = config_dir()
    with initialize_config_dir(str(root), version_base="1.3"):
        for group in ("data", "trainer", "logger", "callbacks", "experiment", "debug"):
            for option in sorted(p.stem for p in (root / group).glob("*.yaml")):
                cfg = compose("train", overrides=[f"{group}={option}", "module=custom", "module.name=x"])
                assert cfg.task_name == "train"
        cfg = compose("train", overrides=["module=custom", "module.name=x", "debug=fast"])
        assert cfg.trainer.fast_dev_run is True
        paper = compose("train", overrides=["data=synth_paper", "module=custom", "module.name=x"])
        assert (paper.data.num_identities, paper.data.image_width, paper.data.image_height) == (400, 1500, 600)


def test_synth_into_the_cache_is_reused(isolated_env, tmp_path):
    args = ["synth", "data.num_identities=2", "data.val_identities=0", "data.test_identities=1",
            "data.views_per_model=1", "data.image_width=96", "data.image_height=48", "preview=false"]
    first = run_cli(args, env=isolated_env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    second = run_cli(args, env=isolated_env, cwd=tmp_path)
    assert second.returncode == 0 and "reusing the cached dataset" in second.stdout
    cached = list((tmp_path / "cache" / "datasets").glob("synth-*/dataset.json"))
    assert len(cached) == 1
