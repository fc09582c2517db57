"""Paper-table sweeps: row/experiment configs, resumable and deterministic evaluate runs, the tables task."""

import json
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from conftest import run_cli
from ems_lightning.config_paths import config_dir
from ems_lightning.tasks.tables import check_ordering

TABLES = {"table_roots": "roots", "table_length": "length", "table_comparison": "comparison",
          "table_ablation": "ablation"}
TIMING_KEYS = {"seconds_per_view"}


def _metrics(path):
    data = json.loads(path.read_text())
    return {k: v for k, v in data.items() if k not in TIMING_KEYS}


def test_every_table_row_composes_and_names_its_pipeline():
    root = config_dir()
    tables_cfg = OmegaConf.load(root / "tables.yaml")
    with initialize_config_dir(str(root), version_base="1.3"):
        for experiment, table in TABLES.items():
            exp = compose("evaluate", overrides=[f"experiment={experiment}"], return_hydra_config=True)
            rows = exp.hydra.sweeper.params.row.split(",")
            assert exp.hydra.sweep.dir.endswith(f"/{table}") and exp.hydra.mode.name == "MULTIRUN"
            for row in rows:
                cfg = compose("evaluate", overrides=[f"experiment={experiment}", f"row={row}"])
                assert cfg.table == table and f"{table}_{cfg.table_row}" == row
                assert cfg.table_row in tables_cfg.tables[table].rows  # the tables task knows its label/paper
            labelled = {r for o in tables_cfg.tables[table].orderings for r in o.rows}
            assert labelled <= {r.split("_", 1)[1] for r in rows}
        svr = compose("evaluate", overrides=["row=comparison_scalp_svr"])
        assert (svr.pipeline.roots.name, svr.pipeline.orienter.name, svr.pipeline.ender.name) == (
            "dense_uniform", "learned", "mesh_cut")
        assert svr.pipeline.ender.params.remove_outside_roots is True
        rule = compose("evaluate", overrides=["row=comparison_rule_based"])
        assert (rule.pipeline.roots.name, rule.pipeline.orienter.name, rule.pipeline.ender.name) == (
            "random", "image_lift", "mask_exit")
        nope = compose("evaluate", overrides=["row=length_nope", "ckpt.fiberender_nope=/x.ckpt"])
        assert nope.pipeline.ender.params.checkpoint == "/x.ckpt"
        assert nope.pipeline.ender.params.module_type == "fiberender_nope"


@pytest.mark.parametrize(
    ("launcher", "plugin"),
    [("joblib", "hydra_plugins.hydra_joblib_launcher"),  # in [dev]: always checked
     ("slurm", "hydra_plugins.hydra_submitit_launcher")],  # the optional [slurm] extra: skipped without it
)
def test_launcher_configs_select_the_plugins_launcher(launcher, plugin):
    pytest.importorskip(plugin, reason=f"launcher={launcher} needs its Hydra plugin ({plugin})")
    from hydra.utils import get_class

    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        cfg = compose("evaluate", overrides=[f"launcher={launcher}"], return_hydra_config=True)
    target = cfg.hydra.launcher._target_
    assert target.startswith(plugin + ".") and get_class(target).__name__.endswith("Launcher")


def test_a_launcher_without_its_plugin_names_the_extra_to_install(monkeypatch, capsys):
    """Without hydra-submitit-launcher (the optional [slurm] extra), launcher=slurm says what to install."""
    import importlib.util

    if importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is not None:
        pytest.skip("the [slurm] extra is installed here")
    from ems_lightning.__main__ import TASKS, compose_config

    with pytest.raises(SystemExit) as err:
        compose_config(TASKS["evaluate"], ["launcher=slurm"])
    assert err.value.code == 2
    assert capsys.readouterr().err.strip().endswith(
        "launcher=slurm needs Hydra's submitit_slurm launcher plugin: pip install 'ems_lightning[slurm]'")


def test_check_ordering_hand_cases():
    assert check_ordering({"a": 0.9, "b": 0.5, "c": 0.4}, ["a", "b", "c"], "higher") is True
    assert check_ordering({"a": 0.9, "b": 0.95, "c": 0.4}, ["a", "b", "c"], "higher") is False
    assert check_ordering({"a": 1.0, "b": 2.0}, ["a", "b"], "lower") is True
    assert check_ordering({"a": 1.0, "b": 1.0}, ["a", "b"], "lower") is False  # ties do not keep an order
    assert check_ordering({"a": 1.0}, ["a", "b"], "lower") is None
    assert check_ordering({"a": 1.0, "b": float("nan")}, ["a", "b"], "lower") is None


def _fake_row(folder, table, row, **metrics):
    run = folder / table / row
    run.mkdir(parents=True)
    data = {"stage": "full", "table": table, "table_row": row, "num_views": 36, **metrics}
    (run / "metrics.json").write_text(json.dumps(data))


def test_tables_task_prints_paper_numbers_and_checks_orderings(tmp_path, isolated_env):
    runs = tmp_path / "runs"
    _fake_row(runs, "ablation", "baseline", iou=0.40, fdo=0.21)
    _fake_row(runs, "ablation", "rootfinder", iou=0.45, fdo=0.20)
    _fake_row(runs, "ablation", "fiberender", iou=0.47, fdo=0.22)  # breaks the paper's IoU order
    _fake_row(runs, "ablation", "full", iou=0.50, fdo=0.19)
    (runs / "unlabelled").mkdir()
    (runs / "unlabelled/metrics.json").write_text(json.dumps({"stage": "roots", "nde@0.04": 1.0}))
    out = tmp_path / "docs/results.md"
    header = tmp_path / "header.md"
    header.write_text("# Results\n\nMade by a test.\n")
    footer = tmp_path / "why.md"
    footer.write_text("## Why\n\nHand-written.\n")
    res = run_cli(["tables", f"dir={runs}", f"out={out}", f"header={header}", f"footer={footer}"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    text = out.read_text()
    assert text.startswith("# Results") and "Ablation study" in text and text.endswith("## Why\n\nHand-written.\n")
    assert "| Baseline + RootFinder (integral count) | 0.45 | 0.844 | 0.2 | 0.2655 |" in text
    assert ("- ✗ iou: expected Full (RootFinder integral count) (0.5) > Baseline + RootFinder (integral count) "
            "(0.45) > Baseline + FiberEnder (0.47) > Baseline (random roots + mean length) (0.4); does not hold"
            ) in text
    assert "Views per row: 36." in text and not list(tmp_path.glob("outputs"))  # no run folder


def test_tables_note_rows_whose_views_gave_no_roots(tmp_path):
    from ems_lightning.tasks.tables import collect_runs

    runs = tmp_path / "runs"
    _fake_row(runs, "roots", "random", **{"dcd@0.04": 0.06, "views_without_roots": 0})
    _fake_row(runs, "roots", "rootfinder", **{"dcd@0.04": 1.4, "views_without_roots": 3})
    found, notes = collect_runs([runs])
    assert set(found) == {("roots", "random"), ("roots", "rootfinder")}
    assert notes == ["roots/rootfinder: 3 of 36 views gave no roots; its DCD, NDE and FDO are means over the "
                     "other views (its IoU counts them as 0)"]


def test_tables_count_a_file_found_through_two_given_folders_once(tmp_path):
    from ems_lightning.tasks.tables import collect_runs

    runs = tmp_path / "runs"
    _fake_row(runs, "roots", "random", **{"dcd@0.04": 0.06})
    found, notes = collect_runs([runs, runs / "roots", runs])
    assert list(found) == [("roots", "random")] and notes == []


@pytest.mark.parametrize(("value", "text"), [(0.54421, "0.5442"), (1054.4, "1054"), (9999.7, "10000"),
                                             (12345.6, "12346"), (-9999.7, "-10000"), (1.234e-5, "1.234e-05")])
def test_table_cells_print_significant_digits_or_whole_numbers(value, text):
    from ems_lightning.tasks.tables import _fmt

    assert _fmt(value, 4) == text


def test_tables_task_without_rows_is_a_one_line_error(tmp_path, isolated_env):
    (tmp_path / "empty").mkdir()
    res = run_cli(["tables", f"dir={tmp_path / 'empty'}"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2 and "no metrics.json of a table row" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def _one_line_error(res) -> str:
    """The single stderr line of a user error (exit code 2, no traceback)."""
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr[-2000:]
    return lines[0]


def test_tables_out_that_is_a_folder_stops_before_any_work(tmp_path, isolated_env):
    runs = tmp_path / "runs"
    _fake_row(runs, "ablation", "full", iou=0.5, fdo=0.19)
    folder = tmp_path / "docs"
    folder.mkdir()
    res = run_cli(["tables", f"dir={runs}", f"out={folder}"], env=isolated_env, cwd=tmp_path)
    assert _one_line_error(res) == f"ems_lightning: error: out: {folder} is a folder, not a file"
    assert not list(folder.iterdir())  # no temporary file left beside it
    blocked = tmp_path / "notes.txt"
    blocked.write_text("a file where out's folder would go\n")
    res = run_cli(["tables", f"dir={runs}", f"out={blocked / 'results.md'}"], env=isolated_env, cwd=tmp_path)
    assert _one_line_error(res).startswith(f"ems_lightning: error: out: {blocked} is a file, not a folder")


def test_tables_out_that_exists_is_kept_unless_overwrite(tmp_path, isolated_env):
    """Like ``synth`` and ``reconstruct``: the README's ``out=docs/results.md`` in a checkout must not replace
    the committed results by accident."""
    runs = tmp_path / "runs"
    _fake_row(runs, "ablation", "full", iou=0.5, fdo=0.19)
    out = tmp_path / "results.md"
    out.write_text("committed results\n")
    res = run_cli(["tables", f"dir={runs}", f"out={out}"], env=isolated_env, cwd=tmp_path)
    assert _one_line_error(res) == f"ems_lightning: error: out={out} already exists (overwrite=true replaces it)"
    assert out.read_text() == "committed results\n"
    res = run_cli(["tables", f"dir={runs}", f"out={out}", "overwrite=true"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "| Full (RootFinder integral count) | 0.5 |" in out.read_text()


@pytest.mark.parametrize("key", ["header", "footer"])
@pytest.mark.parametrize("kind", ["not_utf8", "folder"])
def test_tables_header_or_footer_that_is_not_a_text_file_is_a_one_line_error(tmp_path, isolated_env, key, kind):
    runs = tmp_path / "runs"
    _fake_row(runs, "ablation", "full", iou=0.5, fdo=0.19)
    given = tmp_path / f"{key}.md"
    if kind == "folder":
        given.mkdir()
        expected = f"{given}: {key} is a folder, not a file"
    else:
        given.write_bytes(b"\xff\xfe# R\x00e\x00s\x00")  # UTF-16 with its byte-order mark
        expected = f"{given}: {key} file is not UTF-8 text"
    out = tmp_path / "results.md"
    res = run_cli(["tables", f"dir={runs}", f"out={out}", f"{key}={given}"], env=isolated_env, cwd=tmp_path)
    assert _one_line_error(res).startswith(f"ems_lightning: error: {expected}")
    assert not out.exists() and not list(tmp_path.glob(".results.md*"))  # nothing half-written


@pytest.mark.parametrize("value", ["abc", [0.4]])
def test_tables_non_numeric_metric_names_the_file_and_the_key(tmp_path, isolated_env, value):
    runs = tmp_path / "runs"
    _fake_row(runs, "ablation", "baseline", iou=0.40, fdo=0.21)
    _fake_row(runs, "ablation", "full", iou=value, fdo=0.19)
    out = tmp_path / "results.md"
    res = run_cli(["tables", f"dir={runs}", f"out={out}"], env=isolated_env, cwd=tmp_path)
    bad = runs / "ablation/full/metrics.json"
    assert _one_line_error(res) == (
        f"ems_lightning: error: {bad}: metric 'iou' must be a number or null, got {value!r}")
    assert not out.exists()


def test_tables_null_and_nan_metrics_are_missing_and_other_types_are_errors(tmp_path):
    from ems_lightning.errors import DataError
    from ems_lightning.tasks.tables import check_metrics, collect_runs, render_table

    spec = {"columns": ["iou", "fdo"], "better": {"iou": "higher"},
            "orderings": [{"rows": ["full", "baseline"], "metrics": ["iou", "fdo"]}]}
    runs_dir = tmp_path / "runs"
    _fake_row(runs_dir, "ablation", "baseline", iou=0.40, fdo=0.21)
    run = runs_dir / "ablation/full/metrics.json"
    run.parent.mkdir(parents=True)
    run.write_text('{"table": "ablation", "table_row": "full", "num_views": 36, "iou": null, "fdo": NaN}')
    runs, _ = collect_runs([runs_dir])
    check_metrics(runs, {"ablation": spec})  # null and NaN pass: they are missing values
    text, checks = render_table("ablation", spec, runs, 4)
    assert "full (n/a)" in text and "| full | n/a | n/a |" in text and [c["held"] for c in checks] == [None, None]
    for key, value in [("iou", True), ("fdo", {"mean": 0.2})]:  # a shown and an ordered-only metric
        runs[("ablation", "full")].metrics[key] = value
        with pytest.raises(DataError, match=rf"{run}: metric '{key}' must be a number or null"):
            check_metrics(runs, {"ablation": {"columns": ["iou"], "orderings": spec["orderings"]}})
        runs[("ablation", "full")].metrics[key] = None
    run.write_text('{"table": "ablation", "table_row": "full", "num_views": "36"}')
    with pytest.raises(DataError, match=rf"{run}: num_views must be an integer >= 0 or null, got '36'"):
        collect_runs([runs_dir])
    run.write_text("[1, 2, 3]")  # valid JSON but not a run's metrics: the row must not silently vanish
    with pytest.raises(DataError, match=rf"{run}: unreadable metrics \(a JSON list, not an object\)"):
        collect_runs([runs_dir])
    run.write_text('{"epoch": 3}')  # an object without a table (a training run's metrics.json) is skipped
    assert ("ablation", "full") not in collect_runs([runs_dir])[0]


def _evaluate_args(tiny_dataset, run_dir, *extra):
    return ["evaluate", "stage=full", f"data.root={tiny_dataset}", "max_views=3", "render_views=3",
            "pipeline/roots=random", "pipeline/orienter=oracle", "pipeline/ender=mean_length",
            f"hydra.run.dir={run_dir}", *extra]


def test_resume_skips_finished_runs_and_same_seed_gives_same_metrics(tiny_dataset, isolated_env, tmp_path):
    env = {**isolated_env, "OMP_NUM_THREADS": "1"}
    first = run_cli(_evaluate_args(tiny_dataset, tmp_path / "a"), env=env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    stamp = (tmp_path / "a/metrics.json").stat().st_mtime_ns
    again = run_cli(_evaluate_args(tiny_dataset, tmp_path / "a"), env=env, cwd=tmp_path)
    assert again.returncode == 0 and "already complete" in again.stdout
    assert (tmp_path / "a/metrics.json").stat().st_mtime_ns == stamp  # not rewritten
    other = run_cli(_evaluate_args(tiny_dataset, tmp_path / "b"), env=env, cwd=tmp_path)
    assert other.returncode == 0
    assert _metrics(tmp_path / "a/metrics.json") == _metrics(tmp_path / "b/metrics.json")
    changed = run_cli(_evaluate_args(tiny_dataset, tmp_path / "a", "seed=3"), env=env, cwd=tmp_path)
    assert changed.returncode == 0 and "already complete" not in changed.stdout  # another config: recomputed
    assert _metrics(tmp_path / "a/metrics.json")["iou"] != _metrics(tmp_path / "b/metrics.json")["iou"]


def test_killed_run_restarted_gives_the_uninterrupted_metrics(tiny_dataset, isolated_env, tmp_path):
    env = {**isolated_env, "OMP_NUM_THREADS": "1"}
    whole = run_cli(_evaluate_args(tiny_dataset, tmp_path / "whole"), env=env, cwd=tmp_path)
    assert whole.returncode == 0, whole.stderr[-2000:]
    run = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "ems_lightning", *_evaluate_args(tiny_dataset, run)],
                            env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while not list((run / "renders").glob("*.png")) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(signal.SIGKILL)  # halfway: after its first view, before its metrics
    proc.wait()
    assert not (run / "metrics.json").exists() and not list(run.glob(".metrics.json*"))
    restarted = run_cli(_evaluate_args(tiny_dataset, run), env=env, cwd=tmp_path)
    assert restarted.returncode == 0, restarted.stderr[-2000:]
    assert _metrics(run / "metrics.json") == _metrics(tmp_path / "whole/metrics.json")
    assert len(list((run / "tensorboard").glob("events.out.tfevents*"))) == 1  # the killed run's log was cleared


def test_evaluate_replaces_only_what_an_earlier_evaluate_wrote(tmp_path):
    from ems_lightning.errors import ConfigError
    from ems_lightning.tasks.evaluate import RUN_MARKER, check_run_folder_is_evaluates

    check_run_folder_is_evaluates(tmp_path / "new")            # a fresh folder: nothing to replace
    (tmp_path / ".hydra").mkdir()
    check_run_folder_is_evaluates(tmp_path)                    # Hydra's own files are not evaluate's outputs
    (tmp_path / "tensorboard").mkdir()                         # e.g. a training run's logs
    (tmp_path / "metrics.json").write_text('{"val/loss": 0.1}')  # and its metrics
    foreign = rf"^{re.escape(str(tmp_path))}: holds metrics.json, tensorboard that evaluate did not write"
    with pytest.raises(ConfigError, match=foreign):
        check_run_folder_is_evaluates(tmp_path)
    (tmp_path / "metrics.json").write_text('{"stage": "roots", "config_sha256": "ab"}')  # an evaluate run's
    check_run_folder_is_evaluates(tmp_path)
    (tmp_path / "metrics.json").unlink()                       # an interrupted evaluate run leaves its marker
    (tmp_path / RUN_MARKER).write_text("")
    check_run_folder_is_evaluates(tmp_path)


def test_evaluate_in_a_training_run_folder_or_beside_foreign_logs_stops_and_touches_nothing(
        tiny_dataset, isolated_env, tmp_path):
    train_run = tmp_path / "train_run"
    (train_run / ".hydra").mkdir(parents=True)
    (train_run / ".hydra/config.yaml").write_text("task_name: train\nseed: ${oc.env:HOME}\n")
    (train_run / "tensorboard").mkdir()
    (train_run / "tensorboard/events.out.tfevents.1").write_text("training logs")
    before = sorted(p.relative_to(train_run) for p in train_run.rglob("*"))
    res = run_cli(["evaluate", "stage=roots", "pipeline/roots=random", f"data.root={tiny_dataset}",
                   f"hydra.run.dir={train_run}"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip() == (f"ems_lightning: error: hydra.run.dir: {train_run} is the run folder of a train run, "
                                  "whose .hydra/ config this evaluate run would overwrite: give it a folder of its own")
    own = tmp_path / "own"                                      # hydra=quiet: the current folder, no .hydra/
    (own / "tensorboard").mkdir(parents=True)
    quiet = run_cli(["evaluate", "stage=roots", "pipeline/roots=random", f"data.root={tiny_dataset}", "hydra=quiet"],
                    env=isolated_env, cwd=own)
    assert quiet.returncode == 2 and quiet.stderr.count("\n") == 1
    assert f"error: {own}: holds tensorboard that evaluate did not write" in quiet.stderr
    assert [p.name for p in own.iterdir()] == ["tensorboard"]
    given = run_cli(["evaluate", "stage=roots", "pipeline/roots=random", f"data.root={tiny_dataset}",
                     f"hydra.run.dir={own}"], env=isolated_env, cwd=tmp_path)   # checked before Hydra writes there
    assert given.returncode == 2 and f"error: {own}: holds tensorboard that evaluate did not write" in given.stderr
    assert [p.name for p in own.iterdir()] == ["tensorboard"]                   # no .hydra/, no log
    assert sorted(p.relative_to(train_run) for p in train_run.rglob("*")) == before
    assert (train_run / ".hydra/config.yaml").read_text().startswith("task_name: train")


def test_checkpoint_of_another_module_stops_before_any_work(tiny_dataset, isolated_env, tmp_path, cli_check):
    fake = tmp_path / "rootfinder.ckpt"
    torch.save({"state_dict": {}, "ems_module_type": "rootfinder"}, fake)
    res = run_cli(["evaluate", "stage=orientation", f"data.root={tiny_dataset}", f"ckpt.oripredictor={fake}"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip() == (
        f"ems_lightning: error: pipeline/orienter=learned needs a checkpoint of module type oripredictor; {fake} has "
        "module type rootfinder"
    )
    assert not (tmp_path / "outputs").exists()
    code, stderr = cli_check(["evaluate", "row=length_nope", f"data.root={tiny_dataset}",
                              f"ckpt.oripredictor={fake}", f"ckpt.fiberender_nope={fake}"])
    assert code == 2 and "needs a checkpoint of module type oripredictor" in stderr


def test_every_row_of_a_table_sweep_is_checked_before_any_row_runs(tmp_path, monkeypatch, capsys):
    """``-m experiment=table_length`` checks each of its five rows, not the evaluate defaults: it needs no
    RootFinder (every length row grows the ground-truth roots), and a FiberEnder variant that only a later
    row needs stops the sweep up front."""
    from ems_lightning.__main__ import TASKS, compose_config

    monkeypatch.chdir(tmp_path)
    ckpts = {}
    for kind in ("oripredictor", "fiberender", "fiberender_nope", "fiberender_norecurrent"):
        ckpts[kind] = tmp_path / f"{kind}.ckpt"
        torch.save({"state_dict": {}, "ems_module_type": kind}, ckpts[kind])
    given = [f"ckpt.{kind}={path}" for kind, path in ckpts.items()]
    spec = TASKS["evaluate"]
    cfg = compose_config(spec, ["experiment=table_length", *given])
    assert cfg.table == "length" and cfg.ckpt.rootfinder is None
    for missing in ("fiberender_norecurrent", "fiberender_nope"):
        partial = [g for g in given if not g.startswith(f"ckpt.{missing}=")]
        with pytest.raises(SystemExit) as err:
            compose_config(spec, ["experiment=table_length", *partial])
        assert err.value.code == 2
        assert capsys.readouterr().err.strip().endswith(f"give ckpt.{missing}=PATH")
    # a command-line sweep replaces the config's: only its rows are checked
    compose_config(spec, ["experiment=table_length", "row=length_full,length_mean_length", *given[:2]])
    # and each of its values is checked, not only the first
    with pytest.raises(SystemExit):
        compose_config(spec, ["stage=roots", "pipeline/roots=random,density"])
    message = capsys.readouterr().err.strip()
    assert message.endswith("pipeline/roots=density needs a checkpoint: give ckpt.rootfinder=PATH")
    # a table's rows go to fixed folders: another swept key would write two runs into each row's folder
    with pytest.raises(SystemExit) as err:
        compose_config(spec, ["experiment=table_length", "seed=0,1", *given])
    assert err.value.code == 2 and "sweeping seed as well" in capsys.readouterr().err
    # a key the sweep's folders are named by gives each value its own folders
    compose_config(spec, ["experiment=table_length", "tables_name=a,b", *given])
    assert not (tmp_path / "outputs").exists()


@pytest.mark.parametrize("launcher", ["joblib"])
def test_multirun_with_the_parallel_launcher(tiny_dataset, isolated_env, tmp_path, launcher):
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    res = run_cli(["evaluate", "-m", "stage=roots", "pipeline/roots=random", f"data.root={tiny_dataset}",
                   "max_views=1", "seed=0,1", f"launcher={launcher}", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                  env={**isolated_env, "OMP_NUM_THREADS": "1"}, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    found = sorted((tmp_path / "sweep").glob("*/metrics.json"))
    assert len(found) == 2
    seeds = [json.loads(p.read_text())["dcd@0.04"] for p in found]
    assert seeds[0] != seeds[1]


def test_threads_null_after_a_pinned_job_of_a_sequential_multirun_gets_torchs_default(tiny_dataset, isolated_env,
                                                                                       tmp_path):
    """``torch.set_num_threads`` is process-wide and Hydra's basic launcher runs the jobs in one process."""
    res = run_cli(["evaluate", "-m", "stage=roots", "pipeline/roots=random", f"data.root={tiny_dataset}",
                   "max_views=1", "threads=1,null", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                  env={**isolated_env, "OMP_NUM_THREADS": "2"}, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    jobs = sorted((tmp_path / "sweep").glob("*/metrics.json"), key=lambda p: int(p.parent.name))
    assert [json.loads(p.read_text())["torch_threads"] for p in jobs] == [1, 2]


def test_a_checkpoint_or_mesh_replaced_in_place_changes_the_run_identity(tmp_path):
    from ems_lightning.tasks.evaluate import config_sha256, input_files

    ckpt = tmp_path / "rootfinder.ckpt"
    ckpt.write_bytes(b"first weights")
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        cfg = compose("evaluate", overrides=["pipeline/roots=density_count", f"ckpt.rootfinder={ckpt}",
                                             f"paths.log_dir={tmp_path}"])
    files = input_files(OmegaConf.to_container(cfg, resolve=True))
    assert list(files) == [str(ckpt)] and len(files[str(ckpt)]) == 64  # from ckpt.* and the stage's checkpoint
    first = config_sha256(cfg)
    assert config_sha256(cfg) == first
    ckpt.write_bytes(b"retrained weights")  # same path, same config text, other bytes
    assert config_sha256(cfg) != first
    ckpt.write_bytes(b"first weights")
    assert config_sha256(cfg) == first
    # any other file the config names counts too, e.g. the mesh of pipeline/ender=mesh_cut
    mesh = tmp_path / "cut.ply"
    mesh.write_bytes(b"ply one")
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        cfg = compose("evaluate", overrides=["stage=length", "pipeline/ender=mesh_cut",
                                             f"pipeline.ender.params.mesh={mesh}", f"paths.log_dir={tmp_path}"])
    assert str(mesh) in input_files(OmegaConf.to_container(cfg, resolve=True))
    before = config_sha256(cfg)
    mesh.write_bytes(b"ply two")
    assert config_sha256(cfg) != before


def test_run_identity_counts_only_the_pipeline_stages_and_checkpoints_the_stage_uses(tmp_path):
    """Retraining the FiberEnder (or choosing another ender) leaves a ``stage=roots`` row's identity alone;
    the RootFinder it reads does not."""
    from ems_lightning.tasks.evaluate import config_sha256

    rootfinder, fiberender = tmp_path / "rootfinder.ckpt", tmp_path / "fiberender.ckpt"
    rootfinder.write_bytes(b"rootfinder")
    fiberender.write_bytes(b"fiberender one")

    def digest(*extra):
        with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
            cfg = compose("evaluate", overrides=["pipeline/roots=density_count", f"ckpt.rootfinder={rootfinder}",
                                                 f"paths.log_dir={tmp_path}", *extra])
        return config_sha256(cfg)

    roots = digest("stage=roots")
    assert digest("stage=roots", f"ckpt.fiberender={fiberender}", "pipeline/ender=mean_length") == roots
    full = digest("stage=full", f"ckpt.fiberender={fiberender}")
    fiberender.write_bytes(b"fiberender two")
    assert digest("stage=roots", f"ckpt.fiberender={fiberender}") == roots
    assert digest("stage=full", f"ckpt.fiberender={fiberender}") != full  # the full pipeline reads it
    random = digest("stage=roots", "pipeline/roots=random")  # the oracle count: the RootFinder is not read
    density_random = digest("stage=roots", "pipeline/roots=random", "pipeline.roots.params.count_source=density")
    rootfinder.write_bytes(b"rootfinder retrained")
    assert digest("stage=roots") != roots
    assert digest("stage=roots", "pipeline/roots=random") == random
    counted = digest("stage=roots", "pipeline/roots=random", "pipeline.roots.params.count_source=density")
    assert counted != density_random


def test_run_identity_ignores_threads_null_and_files_named_like_config_words(tmp_path, monkeypatch):
    """``threads: null`` (torch's default) hashes as a config without the key, so runs made before it keep
    their identity; a file that happens to be named like a config value (``split: test``) is no input."""
    from ems_lightning.tasks.evaluate import config_sha256, input_files

    monkeypatch.chdir(tmp_path)
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        cfg = compose("evaluate", overrides=["stage=roots", f"paths.log_dir={tmp_path}"])
        pinned = compose("evaluate", overrides=["stage=roots", f"paths.log_dir={tmp_path}", "threads=2"])
    digest = config_sha256(cfg)
    without = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    del without["threads"]
    assert config_sha256(without) == digest and config_sha256(pinned) != digest
    for word in ("test", "density_count", "gt"):
        (tmp_path / word).write_bytes(b"not an input")
    assert input_files(OmegaConf.to_container(cfg, resolve=True)) == {} and config_sha256(cfg) == digest


def test_a_new_metrics_format_changes_the_run_identity(tmp_path, monkeypatch):
    """A stored metrics.json whose metrics meant something else (an older METRICS_FORMAT) is recomputed."""
    from ems_lightning.tasks import evaluate

    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        cfg = compose("evaluate", overrides=["stage=length", f"paths.log_dir={tmp_path}"])
    current = evaluate.config_sha256(cfg)
    monkeypatch.setattr(evaluate, "METRICS_FORMAT", evaluate.METRICS_FORMAT - 1)
    assert evaluate.config_sha256(cfg) != current


def test_a_dataset_regenerated_in_place_is_recomputed(tiny_dataset, isolated_env, tmp_path):
    """Same config, same ``data.root``, other data (here: another seed's dataset in the same folder)."""
    import shutil

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    env = {**isolated_env, "OMP_NUM_THREADS": "1"}
    args = ["evaluate", "stage=roots", "pipeline/roots=random", f"data.root={data}", "max_views=2",
            f"hydra.run.dir={tmp_path / 'run'}"]
    first = run_cli(args, env=env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    before = _metrics(tmp_path / "run/metrics.json")
    shutil.rmtree(data)
    regen = run_cli(["synth", f"out={data}", "data.num_identities=3", "data.val_identities=1",
                     "data.test_identities=1", "data.views_per_model=1", "seed=9"], env=env, cwd=tmp_path)
    assert regen.returncode == 0, regen.stderr[-2000:]
    again = run_cli(args, env=env, cwd=tmp_path)
    assert again.returncode == 0 and "already complete" not in again.stdout, again.stdout
    assert _metrics(tmp_path / "run/metrics.json")["dcd@0.04"] != before["dcd@0.04"]


def test_a_recompute_that_fails_leaves_no_stale_metrics(tiny_dataset, isolated_env, tmp_path):
    """A folder's metrics.json of another config goes when a recompute starts: if that run then dies, the
    folder must not offer the old numbers beside the new run's config (``tables`` would read them)."""
    import shutil

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    env = {**isolated_env, "OMP_NUM_THREADS": "1"}
    args = ["evaluate", "stage=roots", "pipeline/roots=random", f"data.root={data}",
            f"hydra.run.dir={tmp_path / 'run'}"]
    first = run_cli([*args, "max_views=1"], env=env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    assert (tmp_path / "run/metrics.json").is_file() and (tmp_path / "run/per_view.csv").is_file()
    test_model = json.loads((data / "dataset.json").read_text())["splits"]["test"][0]
    (data / "models" / test_model / "views" / "1" / "mask.png").write_bytes(b"")  # the split's second view
    failed = run_cli([*args, "max_views=2"], env=env, cwd=tmp_path)
    assert failed.returncode != 0, failed.stdout[-2000:]
    assert not (tmp_path / "run/metrics.json").exists() and not (tmp_path / "run/per_view.csv").exists()


def test_a_table_whose_rows_saw_different_views_names_each_rows_count(tmp_path):
    from ems_lightning.tasks.tables import collect_runs, render_table

    runs = tmp_path / "runs"
    _fake_row(runs, "roots", "random", **{"dcd@0.04": 0.06})
    _fake_row(runs, "roots", "rootfinder", **{"dcd@0.04": 0.04, "num_views": 2})
    spec = {"columns": ["dcd@0.04"], "rows": {"random": {"label": "Random"}, "rootfinder": {"label": "RootFinder"}}}
    text, _ = render_table("roots", spec, collect_runs([runs])[0], 4)
    assert text.rstrip().endswith("Views per row: Random: 36, RootFinder: 2.")
    (runs / "roots/rootfinder").rename(tmp_path / "gone")
    text, _ = render_table("roots", spec, collect_runs([runs])[0], 4)
    assert text.rstrip().endswith("Views per row: 36.")


def test_the_dataset_identity_is_its_bytes_as_they_are_now(tiny_dataset, tmp_path):
    """``content_hash`` is stored at generation and never checked: the identity hashes the files as they
    are now. An edited ``fibers.npy`` or head changes it, also through a symbolic link or in a head kept
    outside the folder; a copy with new file times and the preview picture do not."""
    import shutil

    from ems_lightning.tasks.evaluate import dataset_identity

    original = dataset_identity(tiny_dataset)
    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy, copy_function=shutil.copy)  # new modification times
    assert dataset_identity(copy) == original
    (copy / "preview.png").write_bytes(b"another picture")
    assert dataset_identity(copy) == original
    fibers = next((copy / "models").glob("*/fibers.npy"))
    saved = fibers.read_bytes()
    np.save(fibers, np.load(fibers) + 0.05)
    assert dataset_identity(copy) != original
    fibers.write_bytes(saved)
    assert dataset_identity(copy) == original
    # a model folder linked in from elsewhere is read through the link
    model = fibers.parent
    shutil.move(model, tmp_path / model.name)
    model.symlink_to(tmp_path / model.name, target_is_directory=True)
    assert dataset_identity(copy) == original
    np.save(tmp_path / model.name / "fibers.npy", np.load(fibers) + 0.05)
    assert dataset_identity(copy) != original
    # a head that a meta.json names outside heads/
    (tmp_path / model.name / "fibers.npy").write_bytes(saved)
    meta = json.loads((model / "meta.json").read_text())
    head = copy / meta["head"]
    outside = tmp_path / "elsewhere" / head.name
    outside.parent.mkdir()
    shutil.copy(head, outside)
    shutil.copy(head.with_suffix(".brow.npy"), outside.with_suffix(".brow.npy"))
    (model / "meta.json").write_text(json.dumps({**meta, "head": str(outside)}))
    with_outside = dataset_identity(copy)
    outside.write_bytes(outside.read_bytes() + b"\n")
    assert dataset_identity(copy) != with_outside


def test_run_identity_counts_a_plugin_strategys_source(tmp_path, monkeypatch):
    """A plugin's strategy edited in place (same name, same settings) is another run: its source file is part
    of the identity. The project's own strategies are not hashed (METRICS_FORMAT versions them)."""
    import importlib

    from ems_lightning.tasks.evaluate import config_sha256, plugin_sources

    source = tmp_path / "identity_plugin.py"
    source.write_text("from ems_lightning.registry import ENDERS\nfrom ems_lightning.strategies.enders import "
                      "MaxStepsEnder\n\n\n@ENDERS.register('identity_plugin_ender')\nclass Mine(MaxStepsEnder):\n"
                      "    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.import_module("identity_plugin")

    def digest():
        with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
            cfg = compose("evaluate", overrides=["stage=length", "~pipeline/ender",
                                                 "+pipeline.ender.name=identity_plugin_ender",
                                                 f"paths.log_dir={tmp_path}"])
        return config_sha256(cfg)

    first = digest()
    assert digest() == first
    source.write_text(source.read_text() + "\n# a fix\n")
    assert digest() != first
    assert plugin_sources({"ender": {"name": "identity_plugin_ender"}}).keys() == {"ender"}
    assert plugin_sources({"ender": {"name": "max_steps"}, "roots": {"name": "density_count"}}) == {}
