"""Heavy checks (``pytest -m slow``): the default-sized dataset's statistics, the installed wheel."""

import subprocess
import sys
import zipfile

import numpy as np
import pytest

from conftest import REPO
from ems_lightning.data.generate import generate_dataset
from ems_lightning.data.lengths import PAPER_FIBERS_PER_MODEL, PAPER_MEAN_LENGTH, level_histogram, total_variation
from ems_lightning.data.synth_config import SynthConfig
from ems_lightning.geometry.fibers import fiber_lengths, length_levels

pytestmark = pytest.mark.slow


def test_default_dataset_matches_the_paper_length_table(tmp_path):
    cfg = SynthConfig()  # the default size: 60 identities x 2 flips
    index = generate_dataset(cfg, tmp_path / "default", workers=2)
    lengths, counts = [], []
    for split in index["splits"].values():
        for model in split:
            f = np.load(tmp_path / "default" / "models" / model / "fibers.npy")
            lengths.append(fiber_lengths(f))
            counts.append(len(f))
    lengths = np.concatenate(lengths)
    assert total_variation(level_histogram(length_levels(lengths))) <= 0.05
    assert lengths.mean() == pytest.approx(PAPER_MEAN_LENGTH, abs=0.004)
    assert np.mean(counts) == pytest.approx(PAPER_FIBERS_PER_MODEL, rel=0.15)


def test_wheel_carries_the_configs(tmp_path):
    import importlib.util

    # with the build backend at hand, build without an isolated environment (which pip fills from the index)
    offline = ["--no-build-isolation"] if importlib.util.find_spec("hatchling") else []
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", *offline, "-q", "-w", str(tmp_path / "dist"),
                    str(REPO)], check=True, capture_output=True)
    wheel = next((tmp_path / "dist").glob("ems_lightning-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "ems_lightning/conf/train.yaml" in names and "ems_lightning/conf/data/synth.yaml" in names
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    probe = "import ems_lightning.config_paths as c; print(c.config_dir())"
    out = subprocess.run([sys.executable, "-c", probe], env=env, cwd=tmp_path, capture_output=True, text=True)
    assert out.stdout.strip() == str(target / "ems_lightning" / "conf"), out.stderr
    res = subprocess.run([sys.executable, "-m", "ems_lightning", "plugins", "format=json"], env=env, cwd=tmp_path,
                         capture_output=True, text=True)
    assert res.returncode == 0 and '"gabor"' in res.stdout, res.stderr
    assert "ems_lightning/weights/manifest.json" in names  # reconstruct's default weights travel with the wheel
    probe = "import ems_lightning.weights as w; print(w.default_weight('fiberender'))"
    out = subprocess.run([sys.executable, "-c", probe], env=env, cwd=tmp_path, capture_output=True, text=True)
    assert out.stdout.strip().startswith(str(target / "ems_lightning" / "weights")), out.stderr


def test_reproduce_script_runs_every_stage_end_to_end(tmp_path):
    """tools/reproduce.sh smoke: a few batches of each network, one view per table row, results markdown."""
    import os

    out = tmp_path / "repro"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHON=sys.executable, EMS_LIGHTNING_CACHE=str(tmp_path / "cache"),
               PYTHONPATH=str(REPO / "src"))
    res = subprocess.run(["bash", str(REPO / "tools/reproduce.sh"), "smoke", str(out), "data.num_identities=4",
                          "data.val_identities=1", "data.test_identities=1"],
                         env=env, cwd=tmp_path, capture_output=True, text=True, timeout=1500)
    assert res.returncode == 0, res.stderr[-3000:]
    text = (out / "results.md").read_text()
    for title in ("Localization of fiber roots", "Determination of fiber length", "Comparison with related",
                  "Ablation study"):
        assert title in text
    lines = [line.split("\t") for line in (out / "timings.tsv").read_text().splitlines()]
    stages = [line[0] for line in lines]
    assert stages[0] == "dataset"
    assert stages[-4:] == ["table_roots", "table_length", "table_comparison", "table_ablation"]
    commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=REPO, capture_output=True, text=True)
    assert all(len(line) == 3 and line[2].startswith(commit.stdout.strip()) for line in lines)  # the commit column
    commit_of = {line[0]: line[2] for line in lines}
    assert (out / "train/rootfinder/DONE").read_text().strip() == commit_of["train_rootfinder"]
    again = subprocess.run(["bash", str(REPO / "tools/reproduce.sh"), "smoke", str(out), "data.num_identities=4",
                            "data.val_identities=1", "data.test_identities=1"],
                           env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "not retrained" in again.stdout and "already complete" in again.stdout
    assert [line.split("\t")[0] for line in (out / "timings.tsv").read_text().splitlines()] == stages  # order kept


def test_photo_weights_script_trains_both_networks_and_adds_them_with_their_commands(tmp_path, tiny_dataset):
    """tools/train_photo_weights.sh: OriPredictor then FiberEnder on Gabor maps, resumable, exported with --add."""
    import json
    import os
    import shutil

    import torch

    from ems_lightning.weights import weights_dir

    out, weights = tmp_path / "photo", tmp_path / "weights"
    shutil.copytree(weights_dir(), weights)
    for name in ("oripredictor_photo", "fiberender_photo"):  # the script adds them back
        (weights / f"{name}.ckpt").unlink()
    manifest = json.loads((weights / "manifest.json").read_text())
    manifest["files"] = {k: v for k, v in manifest["files"].items() if not k.endswith("_photo")}
    (weights / "manifest.json").write_text(json.dumps(manifest))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHON=sys.executable, EMS_LIGHTNING_CACHE=str(tmp_path / "cache"),
               PYTHONPATH=str(REPO / "src"), EXPORT_TO=str(weights))
    args = ["bash", str(REPO / "tools/train_photo_weights.sh"), str(out), f"data.root={tiny_dataset}",
            "trainer.max_epochs=1", "trainer.limit_train_batches=1", "trainer.limit_val_batches=1"]
    res = subprocess.run(args, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    files = json.loads((weights / "manifest.json").read_text())["files"]
    ori_ckpt = out / "train/oripredictor_photo/checkpoints/best.ckpt"
    for name, module_type in (("oripredictor_photo", "oripredictor"), ("fiberender_photo", "fiberender")):
        entry = files[name]
        assert entry["module_type"] == module_type and "experiment=gabor_orientation" in entry["command"]
        assert entry["trained_at_commit"] == (out / "train" / name / "DONE").read_text().strip()
        ckpt = torch.load(weights / entry["file"], weights_only=True)
        assert ckpt["ems_module_type"] == module_type
    assert f"module.params.pseudo_oripredictor={ori_ckpt}" in files["fiberender_photo"]["command"]
    hparams = torch.load(out / "train/fiberender_photo/checkpoints/best.ckpt", weights_only=True)["hyper_parameters"]
    assert hparams["pseudo_oripredictor"] == str(ori_ckpt) and hparams["labels"] == "pseudo"
    again = subprocess.run(args, env={**env, "EXPORT_TO": ""}, cwd=tmp_path, capture_output=True, text=True,
                           timeout=300)
    assert again.returncode == 0 and again.stdout.count("not retrained") == 2
