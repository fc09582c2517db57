"""The command line: help, one-line user errors with exit code 2, pending tasks, configs."""

import csv
import json
import os
import re
import shutil

import pytest
import torch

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
        (["train", "module=rootfindr"], "available options in 'module': ['custom', 'fiberender',"),
        (["train", "module=rootfindr"], "; did you mean 'rootfinder'?"),
        (["train", "trainer=tpu", "module=custom", "module.name=x"], "trainer/tpu"),
        (["train"], "You must specify 'module'"),
        (["synth", "data.num_identities=-3"], "data.num_identities must be >= 1, got -3"),
        (["synth", "data.image_width=0"], "data.image_width must be >= 16, got 0"),
        (["synth", "data.camera_radius=inf"], "data.camera_radius must be a finite number, got inf"),
        (["synth", "data.num_identities=abc"], "data.num_identities must be of type int"),
        (["synth", "seed=-1"], "seed must be an integer in [0, 4294967295], got -1"),  # not data.seed: ${seed}
        (["train", "module=custom", "module.name=nope"], "unknown modules 'nope'"),
        (["train", "module=custom", "module.name=x", "data.orientation_source=video"], "data.orientation_source"),
        (["train", "module=custom", "module.name=x", "data.augment.rotation_deg=-2"], "data.augment.rotation_deg"),
        (["train", "module=custom", "module.name=x", "data.name=nope"], "unknown datasets 'nope'"),
        (["evaluate", "max_views=abc"], "max_views (or null) must be an integer >= 1, got 'abc'"),
        (["evaluate", "radii=[0.04,abc]"], "radii must be a finite number > 0, got 'abc'"),
        (["evaluate", "radii=0.04"], "radii must be a non-empty list of positive numbers, got 0.04"),
        (["evaluate", "radii=[0.04,0.02,0.040000000001]"], "radii must be distinct (as printed in the keys dcd@…)"),
        (["evaluate", "seed=1.5"], "seed must be an integer in [0, 4294967295], got 1.5"),
        (["evaluate", "seed=-1"], "seed must be an integer in [0, 4294967295], got -1"),
        (["train", "module=rootfinder", "seed=4294967296"], "seed must be an integer in [0, 4294967295], got 4294"),
        (["evaluate", "threads=0"], "threads (or null) must be an integer >= 1, got 0"),
        (["evaluate", "stage=full", "pipeline/roots=random", "pipeline/orienter=oracle", "pipeline/ender=lengths"],
         "pipeline/ender=lengths ends fibers at their ground-truth lengths, which the predicted roots of stage=full"),
        (["evaluate", "stage=length", "pipeline/orienter=oracle", "pipeline/ender=lengths",
          "pipeline.ender.params.steps=[1,2]"], "pipeline.ender.params.steps fixes the steps of one set of roots"),
        (["evaluate", "stage=length", "pipeline/orienter=oracle", "pipeline/ender=max_steps",
          "synthesis.theta_deg=abc"],
         "synthesis.theta_deg must be in [0, 180], got 'abc'"),
        (["evaluate", "pipeline/roots=random", "data.density.k=0"], "data.density.k must be an integer >= 1, got 0"),
        (["evaluate", "pipeline/roots=random", "data.density.sigma_max=0.5"],
         "data.density.sigma_max must be >= sigma_min (1.5), got 0.5"),
        (["evaluate", "pipeline/roots=random", "data.batch_size=abc"], "data.batch_size must be an integer >= 1"),
        (["synth", "data.generation_workers=abc"], "data.generation_workers must be an integer >= 1, got 'abc'"),
        (["synth", "out=[a]"], "out must be a path, got ['a']"),
        (["synth", "out=1.5"], "out must be a path, got 1.5 (quote a path that looks like a number: out='1.5')"),
        (["synth", "out=."], "out=. is the working folder or holds it, and the task replaces that folder"),
        (["synth", "out=.."], "out=.. is the working folder or holds it"),
        (["synth", "data.cache_dir=[a]"], "data.cache_dir must be a path, got ['a']"),
        (["train", "module=rootfinder", "data.cache_dir=[a]"], "data.cache_dir must be a path, got ['a']"),
        (["evaluate", "+max_view=2"], "+max_view: no such config key (+ adds a key that nothing reads"),
        (["synth", "+data.foo=1"], "+data.foo: no such config key"),
        (["evaluate", "max_view=2"], "max_view: no such config key for this task"),
        (["evaluate", "pipeline.roots={name:random,params:{spacing:3}}"],  # a mapping with a key the node lacks
         "pipeline.roots: no such config key for this task: pipeline.roots.params.spacing (to replace the whole "
         "node, drop it first: '~pipeline.roots' +pipeline.roots=...)"),
        (["synth", "out=x", "overwrite=no"], "overwrite must be true or false, got 'no'"),
        (["synth", "out=x", "preview=off"], "preview must be true or false, got 'off'"),
        (["evaluate", "resume=maybe"], "resume must be true or false, got 'maybe'"),
        (["train", "module=custom", "module.name=x", "test_after_fit=maybe"], "test_after_fit must be true or false"),
        (["evaluate", "pipeline/roots=random", "hydra.run.dir=/dev/null/run"],
         "hydra.run.dir (paths.log_dir): cannot make /dev/null/run: /dev/null is a file"),
        (["evaluate", "-m", "experiment=table_ablation", "--cfg", "job"], "--multirun and --cfg cannot be combined"),
        (["evaluate", "--info", "-m", "-m"], "--info and --multirun cannot be combined"),
        # the CLI's checks compose from the project's configs: another config source would be checked wrongly
        (["evaluate", "--config-dir", "/tmp", "stage=roots"], "--config-dir is not supported: add a folder of your "
         "own configs with hydra.searchpath=[file:///absolute/dir] instead"),
        (["evaluate", "-cd=/tmp"], "--config-dir is not supported"),
        (["train", "--config-name", "x"], "--config-name is not supported: each task has its own config"),
        (["train", "-cp", "/tmp"], "--config-path is not supported"),
        (["train", "module=rootfinder", "experiment=table_roots"],
         "experiment=table_roots is not an experiment of the train task: it sets 'row'"),
        (["evaluate", "experiment=paper_rootfinder"], "experiment=paper_rootfinder is not an experiment of the"),
        (["evaluate", "-m", "experiment=table_roots", "logger=csv"], "Could not override 'logger'"),  # the user's
        (["evaluate", "stage=rootz"], "got 'rootz'; did you mean 'roots'?"),
        (["train", "module=rootfinder", "data.orientation_source=gabor", "data.gabor.name=gabr"],
         "data.gabor.name: unknown orientation_filters 'gabr'; known: ['gabor']; did you mean 'gabor'?"),
        (["train", "module=rootfinder", "trainer.log_every_n_steps=abc"],
         "trainer.log_every_n_steps must be an integer >= 0, got 'abc'"),
        # a section replaced by a scalar: was a TypeError traceback in the code that reads it
        (["evaluate", "stage=orientation", "pipeline/orienter=image_lift", "synthesis=5"],
         "synthesis must be a mapping of settings (synthesis.<name>=...), got 5"),
        (["evaluate", "pipeline/roots=random", "data.splits=5"], "data.splits must be a mapping of settings"),
        (["evaluate", "pipeline/roots=random", "pipeline.roots.params=5"], "pipeline.roots.params must be a mapping"),
        (["evaluate", "stage=orientation", "pipeline.orienter=5"], "pipeline.orienter must be a mapping of settings"),
        (["synth", f"out={'y' * 300}"], "y: File name too long"),  # os.stat raises ENAMETOOLONG in the checks
        (["evaluate", "pipeline/roots=random", f"data.root={'y' * 300}"], "y: File name too long"),
        (["evaluate", "pipeline/roots=random", "max_views=1,2"],  # Hydra's own is 5 lines of advice, exit 1
         "max_views=1,2: a comma-separated value is a sweep; add -m to run one job per value, or give a list "
         "max_views=[1,2] or a string \"max_views='1,2'\" (the outer quotes keep the inner ones from the shell)"),
    ],
)
def test_user_errors_are_one_line_exit_2(args, needle, cli_check, tmp_path):
    code, stderr = cli_check(args)
    assert code == 2, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert needle in lines[0]
    assert "Traceback" not in stderr
    assert not (tmp_path / "outputs").exists()  # nothing half-written


@pytest.mark.parametrize(
    "args,needle",
    [
        (["plugins", "format=xml"], "format must be one of"),
        (["tables", "dir=runs", "digits=abc"], "digits must be an integer >= 1, got 'abc'"),
        (["plugins", "plugins=[no_such_pkg_xyz]"], "plugins: cannot import 'no_such_pkg_xyz'"),
    ],
)
def test_errors_of_tasks_without_a_validator_are_one_line_exit_2(args, needle, isolated_env, tmp_path):
    """The plugins and tables tasks check their settings when they run: the same one line."""
    res = run_cli(args, env=isolated_env, cwd=tmp_path)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1 and needle in lines[0], res.stderr
    assert not (tmp_path / "outputs").exists()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["pipeline/roots=random", "pipeline.roots.params.seed=-1"],
         "pipeline.roots.params.seed must be an integer >= 0, got -1"),
        (["stage=orientation", "pipeline/orienter=image_lift", "pipeline.orienter.params.seed=-1"],
         "pipeline.orienter.params.seed must be an integer >= 0, got -1"),
    ],
)
def test_a_stage_seed_out_of_range_is_one_line_exit_2(args, needle, isolated_env, tmp_path, tiny_dataset):
    """A stage's own seed reaches numpy and K-Means: checked when the stage is built, before any view, and
    the run folder goes."""
    res = run_cli(["evaluate", *args, f"data.root={tiny_dataset}", "max_views=1"], env=isolated_env, cwd=tmp_path)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2 and lines == [f"ems_lightning: error: {needle}"], res.stderr[-2000:]
    assert not list(tmp_path.glob("outputs/evaluate/runs/*"))


def test_an_out_that_is_a_dangling_link_is_refused_before_any_work(cli_check, tmp_path):
    """The output is renamed into place at the end, which a link to nowhere made fail after all the work."""
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    code, stderr = cli_check(["synth", "out=dangling"], cwd=tmp_path)
    assert code == 2 and stderr.strip() == (f"ems_lightning: error: out=dangling is a symbolic link to "
                                            f"{tmp_path / 'nowhere'}, which does not exist")


def test_hydra_flags_may_stand_between_the_overrides(isolated_env, tmp_path):
    """Hydra's argparse wants the overrides after its flags (``a=1 --cfg job b=2`` would be "unrecognized
    arguments"): the CLI hands them over flags first, so both overrides take effect."""
    res = run_cli(["synth", "seed=3", "--cfg", "job", "data.num_identities=40"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "seed: 3" in res.stdout and "num_identities: 40" in res.stdout


def test_the_in_process_checks_match_the_command_line(isolated_env, tmp_path, cli_check):
    """``cli_check`` (used above) gives the same line and code as a real ``python -m ems_lightning``."""
    args = ["evaluate", "+max_view=2"]
    res = run_cli(args, env=isolated_env, cwd=tmp_path)
    assert (res.returncode, res.stderr) == cli_check(args)


def test_synth_into_a_file_is_a_one_line_error_before_any_work(cli_check, tmp_path):
    (tmp_path / "afile").write_text("x")
    for out, needle in (("afile", "out=afile is a file, not a folder"),
                        ("afile/sub", f"out=afile/sub: {tmp_path / 'afile'} is a file, not a folder")):
        args = ["synth", f"out={out}", "data.num_identities=3", "data.val_identities=1", "data.test_identities=1",
                "overwrite=true"]
        code, stderr = cli_check(args, cwd=tmp_path)
        assert code == 2 and stderr.strip().splitlines() == [f"ems_lightning: error: {needle}"]
    assert (tmp_path / "afile").read_text() == "x"


@pytest.mark.parametrize(
    "args,needle",
    [
        (["module=rootfinder", "module.params.lr=abc"], "module.params.lr must be a finite number > 0, got 'abc'"),
        (["module=oripredictor", "module.params.lr_gamma=2"], "module.params.lr_gamma must lie in (0, 1]"),
        (["module=fiberender", "module.params.weight_decay=-1"], "module.params.weight_decay must be a finite number"),
        (["module=fiberender", "module.params.fiber_chunk=abc"], "module.params.fiber_chunk must be an integer >= 1"),
        (["module=rootfinder", "module.params.depth=abc"], "module.params.depth must be an integer >= 0, got 'abc'"),
        (["module=oripredictor", "module.params.point_jitter=abc"], "module.params.point_jitter must be a finite"),
        # the networks' own checks, under the module.params key the user set (the decoder's norm is mlp_norm)
        (["module=rootfinder", "module.params.norm=batchh"], "module.params.norm must be one of batch, group, none"),
        (["module=oripredictor", "module.params.mlp_norm=batch"], "module.params.mlp_norm must be one of none, group"),
        (["module=oripredictor", "module.params.refeed_input=x"], "module.params.refeed_input must be true or false"),
        (["module=fiberender", "module.params.gru_layers=0"], "module.params.gru_layers must be an integer >= 1"),
        (["module=fiberender", "module.params.stem_stride=3"], "module.params.stem_stride must be one of 1, 2, 4"),
        (["module=rootfinder", "+module.params.no_such=1"], "module.params: "),
        (["module=rootfinder", "trainer.max_epochs=null"], "module.params.max_epochs (trainer.max_epochs: lr decays"),
        (["module=rootfinder", "trainer.max_epochs=-1", "+trainer.max_steps=5"],
         "(trainer.max_epochs: lr decays by lr_decay over it) must be an integer >= 1, got -1"),
        (["experiment=paper_fiberender", "trainer=cpu"],
         "module.params.labels=pseudo needs module.params.pseudo_oripredictor (a checkpoint)"),
        (["module=fiberender", "module.params.mlp_channels=[10,1]"], "module.params.mlp_channels must start with"),
        (["module=rootfinder", "trainer.devices=0"], "trainer: `Trainer(devices=0)` value is not a valid input"),
        (["module=rootfinder", "ckpt_path=/no/such.ckpt"], "ckpt_path: /no/such.ckpt: checkpoint not found"),
        (["module=rootfinder", "ckpt_path=[a]"], "ckpt_path must be a path, got ['a']"),
        # accepted when Lightning builds the Trainer, but a crash once fit runs: checked before the task
        (["module=rootfinder", "trainer.check_val_every_n_epoch=0"],
         "trainer.check_val_every_n_epoch must be an integer >= 1, got 0"),
        (["module=rootfinder", "+trainer.accumulate_grad_batches=0"],
         "trainer.accumulate_grad_batches must be an integer >= 1, got 0"),
        (["module=rootfinder", "trainer.gradient_clip_val=nan"],
         "trainer.gradient_clip_val must be a finite number >= 0, got nan"),
        (["module=rootfinder", "+trainer.val_check_interval=0"],
         "trainer.val_check_interval must be a finite number > 0, got 0"),
    ],
)
def test_bad_module_trainer_and_resume_settings_are_one_line_exit_2(args, needle, isolated_env, tmp_path,
                                                                     tiny_dataset, cli_check):
    command = ["train", *args, f"data.root={tiny_dataset}"]
    if needle.startswith("trainer: "):  # Lightning's own check of the Trainer's arguments runs in the task
        res = run_cli(command, env=isolated_env, cwd=tmp_path)
        code, stderr = res.returncode, res.stderr
    else:  # the module's, the checkpoint's and our trainer-setting checks run before the task
        code, stderr = cli_check(command)
    assert code == 2, stderr[-2000:]
    errors = [ln for ln in stderr.splitlines() if ln.startswith("ems_lightning: error:")]
    assert len(errors) == 1 and needle in errors[0], stderr[-2000:]
    assert "Traceback" not in stderr
    # no run folder left behind, nor the outputs/train/runs/ that Hydra made for it
    assert not (tmp_path / "outputs").exists(), sorted(str(p) for p in (tmp_path / "outputs").rglob("*"))


def test_a_failed_run_removes_only_the_folders_it_made(isolated_env, tmp_path, tiny_dataset):
    """A task that stops on a user error removes its run folder and the empty ``<task>/runs/`` Hydra made for
    it, but not a folder that was there before (an empty ``outputs/``, another task's runs)."""
    (tmp_path / "outputs" / "evaluate" / "runs" / "earlier").mkdir(parents=True)
    res = run_cli(["train", "module=rootfinder", "trainer.devices=0", f"data.root={tiny_dataset}"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    assert sorted(str(p.relative_to(tmp_path)) for p in (tmp_path / "outputs").rglob("*")) == [
        "outputs/evaluate", "outputs/evaluate/runs", "outputs/evaluate/runs/earlier"]


def test_a_failed_run_keeps_the_existing_folder_it_was_given(isolated_env, tmp_path, tiny_dataset):
    """``hydra.run.dir`` naming a folder that existed (empty, or with a log of the user's) is the user's: a
    run that stops on a user error inside the task leaves the folder in place, with what was in it."""
    given = tmp_path / "mine"
    given.mkdir()
    (given / "notes.log").write_text("my notes")
    res = run_cli(["train", "module=rootfinder", "trainer.devices=0", f"data.root={tiny_dataset}",
                   f"hydra.run.dir={given}"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    assert (given / "notes.log").read_text() == "my notes"


def test_a_file_system_error_while_hydra_sets_the_run_up_is_one_line(isolated_env, tmp_path, tiny_dataset):
    """What Hydra writes before the task starts (its ``.hydra/`` record, the log) can fail too: a full disk,
    or a file in the way. That is one line naming the path, exit 2, and the run folder Hydra made removed
    (a folder the user gave is kept)."""
    (tmp_path / "blocker").write_text("")
    common = ["evaluate", "stage=roots", "pipeline/roots=random", "max_views=1", f"data.root={tiny_dataset}"]
    res = run_cli([*common, f"hydra.run.dir={tmp_path / 'run'}", "hydra.output_subdir=../blocker"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    assert res.stderr.strip().splitlines() == [f"ems_lightning: error: {tmp_path / 'run'}/../blocker: File exists"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker"]  # no run folder left
    given = tmp_path / "given"
    given.mkdir()
    (given / ".hydra").write_text("")  # Hydra cannot make its .hydra/ folder there
    res = run_cli([*common, f"hydra.run.dir={given}"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    assert res.stderr.strip().splitlines() == [f"ems_lightning: error: {given / '.hydra'}: File exists"]
    assert (given / ".hydra").is_file()


def test_task_of_run_folder_reads_hydras_record_without_resolving_it(tmp_path):
    from ems_lightning.utils.run_folders import task_of_run_folder

    assert task_of_run_folder(tmp_path) is None                          # no .hydra/
    (tmp_path / ".hydra").mkdir()
    record = tmp_path / ".hydra/config.yaml"
    record.write_text("task_name: train\nroot: ${oc.env:EMS_NO_SUCH_VARIABLE}\n")
    assert task_of_run_folder(tmp_path) == "train"                       # the interpolation is never resolved
    for text in ("task_name: [1, 2", "- a list", "task_name: 3", ""):    # not YAML, not a mapping, not a name
        record.write_text(text)
        assert task_of_run_folder(tmp_path) is None, text


def test_a_run_that_fails_after_saving_checkpoints_keeps_them(isolated_env, tmp_path, tiny_dataset):
    """A user error after training (here a truncated test-split file, read by the test loop) still stops
    with one line, but the finished epochs' checkpoints stay, and the line says where."""
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    first_test_model = json.loads((data / "dataset.json").read_text())["splits"]["test"][0]
    broken = data / "models" / first_test_model / "fibers.npy"
    broken.write_bytes(broken.read_bytes()[:100])
    res = run_cli(["train", "module=rootfinder", "module.params.base_channels=4", "module.params.depth=2",
                   f"data.root={data}", "trainer.limit_train_batches=1", "trainer.limit_val_batches=1",
                   "trainer.max_epochs=1", "logger=csv", "trainer.enable_progress_bar=false",
                   "module.callbacks.root_metrics.num_views=1", "test_after_fit=true"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("ems_lightning: error:")]
    assert len(errors) == 1 and "fibers.npy" in errors[0] and "kept in" in errors[0], res.stderr[-2000:]
    (run,) = (tmp_path / "outputs/train/runs").iterdir()
    assert str(run.resolve()) in errors[0]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["best-000.ckpt", "last.ckpt"]


def test_last_checkpoint_is_the_last_epoch_even_when_the_best_is_earlier(isolated_env, tmp_path, tiny_dataset):
    """``last.ckpt`` holds the final epoch and ``best-<epoch>.ckpt`` the best one. Monitoring ``epoch`` (mode
    min) makes epoch 0 the best of three; Lightning's own ``save_last`` would have left ``last.ckpt`` at 0."""
    res = run_cli(["train", "module=rootfinder", "module.params.base_channels=4", "module.params.depth=2",
                   f"data.root={tiny_dataset}", "trainer.limit_train_batches=1", "trainer.limit_val_batches=1",
                   "trainer.max_epochs=3", "logger=csv", "trainer.enable_progress_bar=false",
                   "module.callbacks.root_metrics.num_views=1", "module.monitor=epoch", "module.monitor_mode=min"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    (run,) = (tmp_path / "outputs/train/runs").iterdir()
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["best-000.ckpt", "last.ckpt"]
    assert torch.load(run / "checkpoints/last.ckpt", weights_only=True)["epoch"] == 2
    assert torch.load(run / "checkpoints/best-000.ckpt", weights_only=True)["epoch"] == 0


def test_resume_continues_from_the_checkpoint_epoch(isolated_env, tmp_path, tiny_dataset, cli_check):
    """``ckpt_path=last.ckpt`` of a 1-epoch run with ``max_epochs=2`` trains one more epoch (epoch 1), reading the
    checkpoint weights-only; ``test_after_fit`` then tests the best checkpoint."""
    common = ["train", "module=rootfinder", "module.params.base_channels=4", "module.params.depth=2",
              f"data.root={tiny_dataset}", "trainer.limit_train_batches=2", "trainer.limit_val_batches=1",
              "logger=csv", "trainer.enable_progress_bar=false", "module.callbacks.root_metrics.num_views=1"]
    first = run_cli([*common, "trainer.max_epochs=1"], env=isolated_env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    (run1,) = (tmp_path / "outputs/train/runs").iterdir()
    last = run1 / "checkpoints" / "last.ckpt"
    assert torch.load(last, weights_only=True)["epoch"] == 0
    second = run_cli([*common, "trainer.max_epochs=2", f"ckpt_path={last}", "test_after_fit=true",
                      "+trainer.limit_test_batches=1"], env=isolated_env, cwd=tmp_path)
    assert second.returncode == 0, second.stderr[-2000:]
    assert "Restored all states from the checkpoint" in second.stderr + second.stdout
    (run2,) = [r for r in (tmp_path / "outputs/train/runs").iterdir() if r != run1]
    assert torch.load(run2 / "checkpoints" / "last.ckpt", weights_only=True)["epoch"] == 1
    # the schedule is the resumed run's: lr_decay 0.1 spread over 2 epochs, not the checkpoint's 1 epoch
    (csv_file,) = run2.rglob("metrics.csv")
    rates = [row["lr-Adam"] for row in csv.DictReader(csv_file.open()) if row.get("lr-Adam")]
    assert rates and float(rates[0]) == pytest.approx(1e-3 * 0.1 ** 0.5), rates
    assert "test/loss" in json.loads((run2 / "metrics.json").read_text())
    # the same checkpoint with another architecture, and exported weights, are refused before any folder
    # (the message names the settings that differ; torch's list of every missing tensor is cut to its count)
    code, stderr = cli_check([*common, "module.params.base_channels=8", "trainer.max_epochs=1", f"ckpt_path={last}"])
    (line,) = stderr.strip().splitlines()
    assert code == 2 and line.startswith(
        f"ems_lightning: error: ckpt_path: {last}: its weights do not fit module.params (size mismatch for net.")
    assert line.endswith("; the settings that differ: base_channels 4 in the checkpoint, 8 in module.params")
    code, stderr = cli_check([*common, "module.params.depth=3", "trainer.max_epochs=2", f"ckpt_path={last}"])
    assert code == 2 and stderr.strip().splitlines() == [
        f"ems_lightning: error: ckpt_path: {last}: its weights do not fit module.params (20 missing tensors, first "
        "net.downs.2.0.weight); the settings that differ: depth 2 in the checkpoint, 3 in module.params"]
    # (max_epochs differs too, as a resume means it to: it is not named as a cause)
    weights = tmp_path / "weights.ckpt"
    state = torch.load(last, weights_only=True)
    torch.save({k: state[k] for k in ("state_dict", "hyper_parameters", "ems_module_type", "epoch")}, weights)
    code, stderr = cli_check([*common, f"ckpt_path={weights}"])
    assert code == 2 and stderr.strip().splitlines() == [
        f"ems_lightning: error: ckpt_path: {weights} holds weights only (no pytorch-lightning_version, "
        "optimizer_states, loops), so training cannot resume from it"]
    assert len(list((tmp_path / "outputs/train/runs").iterdir())) == 2
    # resume state of the wrong shape would crash inside Lightning once fit starts: refused by the check
    from ems_lightning.errors import ConfigError
    from ems_lightning.modules.checkpoints import check_resume_checkpoint, load_module_checkpoint

    module = load_module_checkpoint(last, "rootfinder")
    check_resume_checkpoint(last, module, "rootfinder")  # the real one passes
    for key, value, reason in (("optimizer_states", "garbage", "its optimizer_states are not a list of optimiser"),
                               ("loops", {"fit_loop": "x"}, "its loops are not a mapping of loop states"),
                               ("lr_schedulers", [1], "its lr_schedulers are not a list of scheduler state"),
                               ("optimizer_states", [{"state": {}, "param_groups": []}],
                                "its optimiser state 0 does not fit the module's Adam (loaded state dict has a "
                                "different number of parameter groups)"),
                               ("optimizer_states", [], "holds 0 optimiser states, the module configures 1"),
                               ("lr_schedulers", [], "holds 0 learning-rate scheduler states, the module "
                                "configures 1")):
        forged = tmp_path / f"forged_{key}.ckpt"
        torch.save({**state, key: value}, forged)
        with pytest.raises(ConfigError, match=re.escape(f"ckpt_path: {forged}: {reason}")):
            check_resume_checkpoint(forged, module, "rootfinder")


@pytest.mark.parametrize(
    ("module", "key", "kind"),
    [("rootfinder", "ckpt_path", "oripredictor"),  # resuming from another module's checkpoint
     ("fiberender", "module.params.pseudo_oripredictor", "rootfinder"),  # read only once fit starts
     ("fiberender_nope", "module.params.init_from", "rootfinder")],
)
def test_a_checkpoint_of_another_module_is_refused_before_any_work(module, key, kind, cli_check, tmp_path,
                                                                   tiny_dataset):
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}, "ems_module_type": kind}, other)
    extra = ["module.params.labels=pseudo"] if key.endswith("pseudo_oripredictor") else []
    code, stderr = cli_check(["train", f"module={module}", f"data.root={tiny_dataset}", f"{key}={other}", *extra])
    assert code == 2
    expected = module if key == "ckpt_path" else "oripredictor"
    assert stderr.strip().splitlines() == [
        f"ems_lightning: error: {key}: {other} is a checkpoint of module type {kind}, not {expected}"]
    assert not (tmp_path / "outputs").exists()


def test_ctrl_c_is_one_line_and_exit_130(monkeypatch, capsys):
    import ems_lightning.__main__ as cli

    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "main", interrupted)
    assert cli.run_main() == 130
    assert capsys.readouterr().err == "ems_lightning: interrupted\n"


SIGNAL_SELF_CALLBACK = """
import os

import lightning.pytorch as pl


class SignalSelf(pl.Callback):
    def __init__(self, signum):
        self.signum = signum

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.current_epoch == 1:
            os.kill(os.getpid(), self.signum)
"""


@pytest.mark.parametrize(("signum", "code", "line"), [(2, 130, "ems_lightning: interrupted"),
                                                      (15, 143, "ems_lightning: terminated")])
def test_train_stopped_by_a_signal_exits_like_every_task(isolated_env, tmp_path, tiny_dataset, signum, code, line):
    """Ctrl-C (SIGINT) and SIGTERM in the middle of ``fit``: Lightning stops training itself (Ctrl-C then
    calls ``sys.exit(1)``; SIGTERM raises a SystemExit that would exit 0, as if training had finished).
    ``train`` exits 130 / 143 with one line like every task, which says where to resume from, keeps the
    epoch-0 checkpoints, and writes no ``metrics.json``. The callback sends the signal to its own process
    during epoch 1."""
    (tmp_path / "signal_self.py").write_text(SIGNAL_SELF_CALLBACK)
    env = {**isolated_env, "PYTHONPATH": os.pathsep.join([str(tmp_path), isolated_env["PYTHONPATH"]])}
    run = tmp_path / "run"
    res = run_cli(["train", "module=rootfinder", "module.params.base_channels=4", "module.params.depth=2",
                   f"data.root={tiny_dataset}", "trainer.limit_train_batches=2", "trainer.limit_val_batches=1",
                   "trainer.max_epochs=3", "logger=csv", "trainer.enable_progress_bar=false",
                   "module.callbacks.root_metrics.num_views=1", f"hydra.run.dir={run}",
                   "+callbacks.signal_self._target_=signal_self.SignalSelf", f"+callbacks.signal_self.signum={signum}"],
                  env=env, cwd=tmp_path)
    assert res.returncode == code, res.stderr[-2000:]
    assert res.stderr.strip().splitlines()[-1] == f"{line} (resume with ckpt_path={run / 'checkpoints/last.ckpt'})"
    assert "ems_lightning: error" not in res.stderr
    assert not (run / "metrics.json").exists()
    assert torch.load(run / "checkpoints/last.ckpt", weights_only=True)["epoch"] == 0


def test_the_interrupt_line_says_what_the_run_left(tmp_path):
    """After Ctrl-C / SIGTERM: ``train`` points at the ``last.ckpt`` to resume from, ``evaluate`` at its run
    folder when it holds no ``metrics.json``; nothing is added when nothing is left to point at."""
    from ems_lightning.__main__ import _what_an_interrupt_left

    assert _what_an_interrupt_left("train", tmp_path) == ""  # stopped before its first checkpoint
    last = tmp_path / "checkpoints" / "last.ckpt"
    last.parent.mkdir()
    last.write_bytes(b"")
    assert _what_an_interrupt_left("train", tmp_path) == f" (resume with ckpt_path={last})"
    assert _what_an_interrupt_left("evaluate", tmp_path) == f" ({tmp_path} is unfinished: no metrics.json)"
    (tmp_path / "metrics.json").write_text("{}")
    assert _what_an_interrupt_left("evaluate", tmp_path) == ""
    assert _what_an_interrupt_left("evaluate", tmp_path / "gone") == ""
    assert _what_an_interrupt_left("synth", tmp_path) == ""  # its dataset folder is staged and removed


def test_sigterm_cleans_up_like_ctrl_c_and_exits_143(monkeypatch, capsys, tmp_path):
    """``kill`` / SLURM's time limit send SIGTERM: the atomic writes' clean-up runs as for Ctrl-C."""
    import os
    import signal

    import ems_lightning.__main__ as cli
    from ems_lightning.utils.atomic import atomic_directory

    def killed_while_writing():
        with atomic_directory(tmp_path / "out") as staging:
            (staging / "half.txt").write_text("half")
            os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("not reached")

    from ems_lightning.utils import interrupts

    monkeypatch.setattr(cli, "main", killed_while_writing)
    interrupts.install()  # what main() installs for every task but train (the conftest restores the handlers)
    assert cli.run_main() == 143
    assert capsys.readouterr().err == "ems_lightning: terminated\n"
    assert list(tmp_path.iterdir()) == []  # neither out nor its staging folder


def _swallowed(signum: int) -> None:
    """A library's ``except BaseException`` around an import (trimesh's) catching a signal meant for the run."""
    import os

    try:
        os.kill(os.getpid(), signum)
    except BaseException:  # the defect being simulated
        pass


@pytest.mark.parametrize(("signum", "code", "line"), [(2, 130, "ems_lightning: interrupted"),
                                                      (15, 143, "ems_lightning: terminated")])
def test_a_signal_a_library_swallows_still_stops_the_run_before_it_writes(monkeypatch, capsys, tmp_path,
                                                                         signum, code, line):
    """Ctrl-C / SIGTERM caught by third-party code (``reconstruct`` importing trimesh) is not lost: the next
    atomic write raises it with nothing moved into place, and a task that writes nothing after it still does
    not exit 0."""
    import sys

    import ems_lightning.__main__ as cli
    from ems_lightning.utils.atomic import atomic_directory, atomic_path

    def swallow_then_write():
        _swallowed(signum)
        with atomic_directory(tmp_path / "out") as staging:
            (staging / "eyebrow.npz").write_text("after the signal")
        raise AssertionError("not reached")

    monkeypatch.setattr(cli, "_run_with_hydra", lambda *args: swallow_then_write())
    monkeypatch.setattr(sys, "argv", ["ems_lightning", "plugins"])
    assert cli.run_main() == code
    assert capsys.readouterr().err.strip().splitlines()[-1] == line
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(KeyboardInterrupt), atomic_path(tmp_path / "metrics.json") as tmp:  # files too
        tmp.write_text("{}")
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(cli, "_run_with_hydra", lambda *args: _swallowed(signum))  # writes nothing after it
    assert cli.run_main() == code and capsys.readouterr().err.strip().splitlines()[-1] == line


def test_a_folder_given_as_a_checkpoint_says_so(tmp_path):
    from ems_lightning.errors import DataError
    from ems_lightning.modules.checkpoints import read_checkpoint

    with pytest.raises(DataError, match="is a folder, not a checkpoint file"):
        read_checkpoint(tmp_path)


def test_plugins_json_lists_registries(isolated_env):
    res = run_cli(["plugins", "format=json"], env=isolated_env)
    assert res.returncode == 0, res.stderr
    table = json.loads(res.stdout)
    assert set(table) == {"roots", "orienters", "enders", "modules", "datasets", "orientation_filters",
                                   "face_detectors", "brow_regions", "brow_maskers"}
    assert "gabor" in table["orientation_filters"] and "synth" in table["datasets"]


def test_synth_cli_writes_a_dataset(isolated_env, tmp_path, cli_check):
    out = tmp_path / "brows"
    args = ["synth", f"out={out}", "data.num_identities=2", "data.val_identities=0", "data.test_identities=1",
            "data.views_per_model=1", "data.image_width=96", "data.image_height=48", "seed=4"]
    res = run_cli(args, env=isolated_env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    index = json.loads((out / "dataset.json").read_text())
    assert index["config"]["seed"] == 4 and index["num_models"] == 4
    assert (out / "preview.png").is_file()
    # refuses to clobber a finished dataset (or another folder) before the task starts: one line, no progress bar
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    refusals = ((out, "a dataset already exists here"), (tmp_path / "other", "folder exists and is not a dataset"))
    for folder, needle in refusals:
        code, stderr = cli_check([*args[:1], f"out={folder}", *args[2:]])
        assert code == 2 and stderr.splitlines() == [
            f"ems_lightning: error: {folder}: {needle} (pass overwrite=true to replace it)"], stderr
    code, stderr = cli_check([*args, "overwrite=no"])
    assert code == 2 and "overwrite must be true or false, got 'no'" in stderr


def test_configs_compose_for_every_option():
    """Every option of the train and pipeline config groups composes and names a registered entry.

    (The paper-table ``row``/``experiment`` options and the launchers: ``tests/test_tables.py``.)
    """
    import torch
    from hydra import compose, initialize_config_dir
    from hydra.utils import get_class

    import ems_lightning.builtins  # noqa: F401  (registers the built-in entries)
    from ems_lightning.config_paths import config_dir
    from ems_lightning.registry import DATASETS, ENDERS, MODULES, ORIENTERS, ROOTS
    from ems_lightning.utils.resolvers import register_resolvers

    root = config_dir()
    train_experiments = [p.stem for p in (root / "experiment").glob("*.yaml") if not p.stem.startswith("table_")]
    with initialize_config_dir(str(root), version_base="1.3"):
        for group in ("data", "trainer", "logger", "callbacks", "debug"):
            for option in sorted(p.stem for p in (root / group).glob("*.yaml")):
                cfg = compose("train", overrides=[f"{group}={option}", "module=custom", "module.name=x"])
                assert cfg.task_name == "train"
                if group == "data":
                    assert DATASETS.get(cfg.data.name) is not None, option
                # every _target_ of the trainer, the loggers and the callbacks names an importable class
                targets = [cfg.trainer._target_, *(v._target_ for v in (cfg.logger or {}).values()),
                           *(v._target_ for v in (cfg.callbacks or {}).values())]
                for target in targets:
                    assert isinstance(get_class(target), type), (group, option, target)
        ddp = compose("train", overrides=["trainer=ddp", "module=custom", "module.name=x"])
        assert (ddp.trainer.strategy, ddp.trainer.devices) == ("ddp", 2)
        register_resolvers()  # SyncBatchNorm only where the processes run on CUDA
        assert ddp.trainer.sync_batchnorm is torch.cuda.is_available()  # accelerator auto
        for accelerator, sync in (("cpu", False), ("gpu", True)):
            ddp = compose("train", overrides=["trainer=ddp", f"trainer.accelerator={accelerator}", "module=custom",
                                              "module.name=x"])
            assert ddp.trainer.sync_batchnorm is sync, accelerator
        gpu = compose("train", overrides=["trainer=gpu", "module=custom", "module.name=x"])
        assert gpu.trainer.accelerator == "gpu"
        for option in sorted(train_experiments):
            cfg = compose("train", overrides=[f"experiment={option}", "module=rootfinder"])
            assert option in cfg.tags
        for option in sorted(p.stem for p in (root / "module").glob("*.yaml")):
            cfg = compose("train", overrides=[f"module={option}", "module.name=rootfinder"] if option == "custom"
                          else [f"module={option}"])
            assert MODULES.get(cfg.module.name) is not None, option
        for group, registry in (("roots", ROOTS), ("orienter", ORIENTERS), ("ender", ENDERS)):
            for option in sorted(p.stem for p in (root / "pipeline" / group).glob("*.yaml")):
                cfg = compose("evaluate", overrides=[f"pipeline/{group}={option}"])
                assert registry.get(cfg.pipeline[group].name) is not None, option
        cfg = compose("train", overrides=["module=custom", "module.name=x", "debug=fast"])
        assert cfg.trainer.fast_dev_run is True
        paper = compose("train", overrides=["data=synth_paper", "module=custom", "module.name=x"])
        assert (paper.data.num_identities, paper.data.image_width, paper.data.image_height) == (400, 1500, 600)


def test_paper_training_recipes_carry_the_papers_schedules():
    """``experiment=paper_*`` sets what the supplementary gives: module preset, 1500x600 data, GPU, epochs,
    no 2D augmentation, FiberEnder pseudo-labels and encoder from the OriPredictor; validation never runs
    on the test split. Command-line choices still win over the recipe's."""
    from hydra import compose, initialize_config_dir

    from ems_lightning.config_paths import config_dir

    with initialize_config_dir(str(config_dir()), version_base="1.3"):
        rf = compose("train", overrides=["experiment=paper_rootfinder"])
        ori = compose("train", overrides=["experiment=paper_oripredictor"])
        fe = compose("train", overrides=["experiment=paper_fiberender", "module.params.pseudo_oripredictor=/o.ckpt"])
        nope = compose("train", overrides=["experiment=paper_fiberender", "module=fiberender_nope_paper"])
        cpu = compose("train", overrides=["experiment=paper_rootfinder", "trainer=cpu", "trainer.max_epochs=3"])
    for cfg, name, epochs in ((rf, "rootfinder", 300), (ori, "oripredictor", 100), (fe, "fiberender", 100)):
        assert cfg.module.name == name and cfg.trainer.max_epochs == epochs and cfg.trainer.accelerator == "gpu"
        assert (cfg.data.image_width, cfg.data.image_height, cfg.data.num_identities) == (1500, 600, 400)
        assert cfg.data.augment.enabled is False and cfg.data.splits.val != "test"
    assert (rf.module.params.base_channels, rf.module.params.lr, rf.module.params.lr_decay) == (64, 1e-5, 0.01)
    assert rf.data.batch_size == ori.data.batch_size == 4 and fe.data.batch_size == 1
    assert list(ori.module.params.lr_milestones) == [60] and list(fe.module.params.lr_milestones) == [50]
    assert fe.module.params.labels == "pseudo" and fe.module.params.init_from == "/o.ckpt"
    assert nope.module.name == "fiberender_nope" and nope.module.params.labels == "pseudo"
    assert (cpu.trainer.accelerator, cpu.trainer.max_epochs, cpu.module.params.max_epochs) == ("cpu", 3, 3)


def test_synth_into_the_cache_is_reused(isolated_env, tmp_path):
    args = ["synth", "data.num_identities=2", "data.val_identities=0", "data.test_identities=1",
            "data.views_per_model=1", "data.image_width=96", "data.image_height=48", "preview=false"]
    first = run_cli(args, env=isolated_env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    second = run_cli(args, env=isolated_env, cwd=tmp_path)
    assert second.returncode == 0 and "reusing the cached dataset" in second.stdout
    cached = list((tmp_path / "cache" / "datasets").glob("synth-*/dataset.json"))
    assert len(cached) == 1


def test_bad_strategy_params_are_one_line_and_leave_no_run_folder(tiny_dataset, isolated_env, tmp_path):
    """A parameter the strategy does not take surfaces when it is built: one line, its run folder removed.
    (One it takes but cannot convert is named by the strategy's own check: ``test_dense_uniform_num_roots...``.)"""
    res = run_cli(["evaluate", "stage=roots", "pipeline/roots=dense_uniform", f"data.root={tiny_dataset}",
                   "+pipeline.roots.params.no_such=1"], env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith(
        "ems_lightning: error: pipeline/roots=dense_uniform: bad params under pipeline.roots.params ("
    ) and "no_such" in res.stderr.strip().splitlines()[-1]
    assert "Traceback" not in res.stderr
    assert not list(tmp_path.rglob("metrics.json")) and not list(tmp_path.rglob("__main__.log"))


def test_evaluating_an_empty_split_is_one_line_not_nan_metrics(tiny_dataset, isolated_env, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    index = json.loads((data / "dataset.json").read_text())
    index["splits"]["test"] = []
    (data / "dataset.json").write_text(json.dumps(index))
    res = run_cli(["evaluate", "stage=roots", "pipeline/roots=random", f"data.root={data}"],
                  env=isolated_env, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines()[-1] == f"ems_lightning: error: {data}: split 'test' is empty"
    assert not (tmp_path / "outputs").exists()


@pytest.mark.parametrize("override,needle", [
    ("seed=abc", "seed must be an integer in [0, 4294967295], got 'abc'"),
    ("seed=-1", "seed must be an integer in [0, 4294967295], got -1"),
    ("fiber_thickness=-1", "fiber_thickness must be a finite number > 0, got -1"),
    ("synthesis.max_steps=1.5", "synthesis.max_steps must be an integer >= 0, got 1.5"),
    ("head_mesh=no", "head_mesh must be true or false, got 'no'"),
])
def test_reconstruct_refuses_bad_numbers_before_any_work(override, needle, cli_check, tmp_path):
    import cv2
    import numpy as np

    cv2.imwrite(str(tmp_path / "face.png"), np.full((64, 64, 3), 128, np.uint8))
    code, stderr = cli_check(["reconstruct", "input=face.png", "out=result", override], cwd=tmp_path)
    assert code == 2, stderr
    assert stderr.strip().splitlines() == [f"ems_lightning: error: {needle}"]
    assert not (tmp_path / "result").exists()


def test_an_error_raised_in_a_dataloader_worker_keeps_only_its_message():
    from ems_lightning.__main__ import worker_message

    wrapped = ("Caught DataError in DataLoader worker process 0.\nOriginal Traceback (most recent call last):\n"
               '  File "worker.py", line 349, in _worker_loop\n    data = fetcher.fetch(index)\n'
               "ems_lightning.errors.DataError: /data/models/m/views/0/orientation.png: cannot decode image\n")
    assert worker_message(wrapped) == "/data/models/m/views/0/orientation.png: cannot decode image"
    assert worker_message("out=x: plain message") == "out=x: plain message"


def test_more_cpu_processes_than_cores_is_warned_about():
    import os

    from omegaconf import OmegaConf

    from ems_lightning.tasks.train import _check_trainer_values

    cores = os.cpu_count() or 1
    with pytest.warns(UserWarning, match=rf"trainer.devices={cores + 1} CPU processes on {cores} cores"):
        _check_trainer_values(OmegaConf.create({"accelerator": "cpu", "devices": cores + 1}))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _check_trainer_values(OmegaConf.create({"accelerator": "cpu", "devices": cores}))
        _check_trainer_values(OmegaConf.create({"accelerator": "gpu", "devices": cores + 1}))


def test_task_help_without_its_mandatory_group_is_one_line(cli_check):
    """``train --help`` composes the config like Hydra's help would, so a missing ``module=`` is one line,
    exit 2, not Hydra's ConfigCompositionException traceback."""
    for flags in (["--help"], ["--cfg", "job"]):
        code, err = cli_check(["train", *flags])
        assert code == 2 and err.strip().splitlines() == [err.strip()]
        assert err.strip().startswith("ems_lightning: error: You must specify 'module'")


@pytest.mark.parametrize("args", [["--help"], ["plugins"]])
def test_output_into_a_pipe_whose_reader_left_ends_quietly(isolated_env, args):
    """``ems_lightning --help | head -1``: no BrokenPipeError traceback or error line, exit code 141."""
    import subprocess
    import sys

    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first byte
    try:
        res = subprocess.run([sys.executable, "-m", "ems_lightning", *args], stdout=write, stderr=subprocess.PIPE,
                             text=True, env=isolated_env, timeout=120)
    finally:
        os.close(write)
    assert (res.returncode, res.stderr) == (141, "")
