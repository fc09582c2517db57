"""Bad ``device`` values and path keys given a number or a list: one line, exit 2, nothing written, for
``reconstruct`` and ``evaluate`` (and the helpers they share, :mod:`ems_lightning.utils.checks`)."""

import json
import shutil

import cv2
import pytest
import skimage.data
import torch
from omegaconf import OmegaConf

from conftest import run_cli
from ems_lightning.errors import ConfigError
from ems_lightning.utils.checks import check_device, check_pipeline_params, config_path, config_path_key
from ems_lightning.weights import weights_dir

HAS_WEIGHTS = (weights_dir() / "manifest.json").is_file()
needs_weights = pytest.mark.skipif(not HAS_WEIGHTS, reason="no bundled weights")
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here")


# ---------------------------------------------------------------- helpers


@pytest.mark.parametrize("value,expected", [(None, None), ("cpu", torch.device("cpu")),
                                            ("cpu:0", torch.device("cpu", 0))])
def test_check_device_accepts_null_and_cpu(value, expected):
    assert check_device(value, "device") == expected


@pytest.mark.parametrize("value,shown", [("cudaa", "'cudaa'"), ("", "''"), ("cuda:x", "'cuda:x'"), ("CUDA", "'CUDA'"),
                                         (True, "True"), (1.5, "1.5"), (-1, "-1"), (["a"], "['a']"),
                                         (OmegaConf.create(["a"]), "['a']"), (OmegaConf.create({"a": 1}), "{'a': 1}")])
def test_check_device_rejects_what_torch_cannot_parse(value, shown):
    with pytest.raises(ConfigError) as err:
        check_device(value, "pipeline.roots.params.device")
    assert str(err.value) == f"pipeline.roots.params.device must be a torch device such as cpu or cuda, got {shown}"


def test_check_device_rejects_an_unavailable_accelerator(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    for value in ("cuda", "cuda:1"):
        with pytest.raises(ConfigError, match=rf"^device={value}: CUDA is not available on this machine$"):
            check_device(value, "device")
    with pytest.raises(ConfigError, match=r"^device=mps: MPS is not available on this machine$"):
        check_device("mps", "device")
    with pytest.raises(ConfigError, match=r"^device=meta: meta is not available on this machine$"):
        check_device("meta", "device")


def test_check_device_counts_the_cuda_devices(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert check_device("cuda", "device") == torch.device("cuda")
    assert check_device("cuda:0", "device") == torch.device("cuda", 0)
    with pytest.raises(ConfigError, match=r"^device=cuda:3: this machine has 1 CUDA device\(s\)$"):
        check_device("cuda:3", "device")


@pytest.mark.parametrize("value,expected", [("a/b.ckpt", "a/b.ckpt"), (123, "123"), (0, "0")])
def test_config_path_accepts_strings_and_ints(value, expected, tmp_path):
    assert config_path(value, "ckpt.rootfinder") == expected
    assert config_path(tmp_path, "out") == str(tmp_path)


@pytest.mark.parametrize("value,shown", [(["a"], "['a']"), (OmegaConf.create(["a"]), "['a']"),
                                         (OmegaConf.create({"a": 1}), "{'a': 1}"), (True, "True"), (False, "False"),
                                         ("", "''"), (None, "null")])
def test_config_path_rejects_other_values(value, shown):
    with pytest.raises(ConfigError) as err:
        config_path(value, "ckpt.rootfinder")
    assert str(err.value) == f"ckpt.rootfinder must be a path, got {shown}"


def test_config_path_hints_at_quoting_a_float_and_optional_accepts_null():
    with pytest.raises(ConfigError, match=r"^ckpt.rootfinder must be a path, got 1.5 \(quote a path that looks"):
        config_path(1.5, "ckpt.rootfinder")
    assert config_path(None, "data.root", optional=True) is None
    assert config_path("", "data.root", optional=True) is None
    with pytest.raises(ConfigError, match=r"^data.root must be a path, got \['a'\]$"):
        config_path(["a"], "data.root", optional=True)


def test_config_path_key_writes_an_int_back_as_a_string():
    cfg = OmegaConf.create({"ckpt": {"rootfinder": 123, "oripredictor": None},
                            "pipeline": {"roots": {"params": {"checkpoint": "${ckpt.rootfinder}", "device": None}},
                                         "orienter": {"params": {"checkpoint": 7, "device": "${device}"}}},
                            "device": "cpu"})
    OmegaConf.set_struct(cfg, True)  # as Hydra gives it to a task
    assert config_path_key(cfg, "ckpt.rootfinder", optional=True) == "123"
    assert config_path_key(cfg, "ckpt.oripredictor", optional=True) is None
    assert cfg.ckpt.rootfinder == "123" and cfg.pipeline.roots.params.checkpoint == "123"
    check_pipeline_params(cfg, ("roots", "orienter", "ender"))
    assert cfg.pipeline.orienter.params.checkpoint == "7"
    assert OmegaConf.to_container(cfg)["pipeline"]["roots"]["params"]["checkpoint"] == "${ckpt.rootfinder}"
    cfg.pipeline.roots.params.device = "cudaa"
    with pytest.raises(ConfigError, match=r"^pipeline.roots.params.device must be a torch device such as cpu"):
        check_pipeline_params(cfg, ("roots",))
    check_pipeline_params(cfg, ("orienter",))  # only the stages asked for
    cfg.pipeline.orienter.params.checkpoint = [1]
    with pytest.raises(ConfigError, match=r"^pipeline.orienter.params.checkpoint must be a path, got \[1\]$"):
        check_pipeline_params(cfg, ("orienter",))


# ---------------------------------------------------------------- the command line


def _one_line_error(res, needle, tmp_path):
    """``res``: a completed process of :func:`run_cli`, or ``(returncode, stderr)`` of ``cli_check``."""
    code, stderr = (res.returncode, res.stderr) if hasattr(res, "returncode") else res
    assert code == 2, stderr[-3000:]
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert lines == [f"ems_lightning: error: {needle}"], stderr[-3000:]
    assert "Traceback" not in stderr
    assert not (tmp_path / "outputs").exists()  # no run folder


@pytest.fixture(scope="module")
def photo(tmp_path_factory):
    path = tmp_path_factory.mktemp("photo") / "astronaut.png"
    assert cv2.imwrite(str(path), cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2BGR))
    return path


DEVICE_ERRORS = [
    (["device=cudaa"], "device must be a torch device such as cpu or cuda, got 'cudaa'"),
    (["device=[a]"], "device must be a torch device such as cpu or cuda, got ['a']"),
    pytest.param(["device=cuda"], "device=cuda: CUDA is not available on this machine", marks=no_cuda),
    (["pipeline.roots.params.device=cudaa"],
     "pipeline.roots.params.device must be a torch device such as cpu or cuda, got 'cudaa'"),
]


@needs_weights
@pytest.mark.parametrize("args,needle", [
    *DEVICE_ERRORS,
    pytest.param(["pipeline.ender.params.device=cuda"], "pipeline.ender.params.device=cuda: CUDA is not available "
                 "on this machine", marks=no_cuda),
    (["pipeline.orienter.params.device=cudaa"],
     "pipeline.orienter.params.device must be a torch device such as cpu or cuda, got 'cudaa'"),
    (["ckpt.rootfinder=[a]"], "ckpt.rootfinder must be a path, got ['a']"),
    (["ckpt.fiberender={a:1}"], "ckpt.fiberender must be a path, got {'a': 1}"),
    (["ckpt.oripredictor=true"], "ckpt.oripredictor must be a path, got True"),
    (["ckpt.rootfinder=5"], "5: checkpoint not found"),
    (["pipeline.roots.params.checkpoint=[a]"], "pipeline.roots.params.checkpoint must be a path, got ['a']"),
    (["out=[a]"], "out must be a path, got ['a']"),
    (["out="], "out must be a path, got ''"),
])
def test_reconstruct_bad_device_and_path_values_are_one_line_errors(args, needle, photo, tmp_path, cli_check):
    base = [f"input={photo}", f"out={tmp_path / 'out'}"]
    _one_line_error(cli_check(["reconstruct", *base, *args]), needle, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no out (nor "['a']"), no cache


def test_reconstruct_input_must_be_a_path(tmp_path, cli_check):
    res = cli_check(["reconstruct", "input=[a,b]", f"out={tmp_path / 'out'}"])
    _one_line_error(res, "input must be a path, got ['a', 'b']", tmp_path)


@needs_weights
def test_reconstruct_reads_a_checkpoint_whose_name_hydra_parses_as_an_int(photo, tmp_path, isolated_env):
    shutil.copy(weights_dir() / "rootfinder.ckpt", tmp_path / "123")
    res = run_cli(["reconstruct", f"input={photo}", "out=o", "ckpt.rootfinder=123", "formats=[npz]"],
                  env={**isolated_env, "OMP_NUM_THREADS": "1"}, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads((tmp_path / "o" / "info.json").read_text())
    assert info["checkpoints"]["rootfinder"] == "123" and info["num_fibers"] > 0


def _evaluate_roots(tiny_dataset) -> list[str]:
    """``evaluate`` of the roots stage (``density_count``) on one view of ``tiny_dataset``."""
    return ["evaluate", "stage=roots", "pipeline/roots=density_count", f"data.root={tiny_dataset}", "max_views=1"]


def _evaluate(args, tiny_dataset, cwd, env):
    return run_cli([*_evaluate_roots(tiny_dataset), *args], env={**env, "OMP_NUM_THREADS": "1"}, cwd=cwd)


@needs_weights
@pytest.mark.parametrize("args,needle", [
    *DEVICE_ERRORS,
    (["ckpt.rootfinder=5"], "5: checkpoint not found"),
    (["ckpt.rootfinder=[a]"], "ckpt.rootfinder must be a path, got ['a']"),
    (["data.root=[a]"], "data.root must be a path, got ['a']"),
    (["data.root=5"], "5: dataset folder not found"),
    (["data.root=true"], "data.root must be a path, got True"),
])
def test_evaluate_bad_device_and_path_values_are_one_line_errors(args, needle, tiny_dataset, tmp_path, cli_check):
    ckpt = [] if any(a.startswith("ckpt.rootfinder=") for a in args) else [
        f"ckpt.rootfinder={weights_dir() / 'rootfinder.ckpt'}"]
    _one_line_error(cli_check([*_evaluate_roots(tiny_dataset), *ckpt, *args]), needle, tmp_path)


def test_evaluate_checks_the_devices_of_the_selected_stages_only(tiny_dataset, tmp_path, isolated_env):
    res = _evaluate(["pipeline/roots=random", "pipeline.roots.params.device=cudaa"], tiny_dataset, tmp_path,
                    isolated_env)
    _one_line_error(res, "pipeline.roots.params.device must be a torch device such as cpu or cuda, got 'cudaa'",
                    tmp_path)
    # stage=roots builds no orienter: its device is not used, nor checked
    res = _evaluate(["pipeline/roots=random", "pipeline.orienter.params.device=cudaa"], tiny_dataset, tmp_path,
                    isolated_env)
    assert res.returncode == 0, res.stderr[-3000:]


@needs_weights
def test_evaluate_reads_a_checkpoint_and_a_dataset_whose_names_hydra_parses_as_ints(tiny_dataset, tmp_path,
                                                                                   isolated_env):
    shutil.copy(weights_dir() / "rootfinder.ckpt", tmp_path / "123")
    shutil.copytree(tiny_dataset, tmp_path / "77")
    args = ["evaluate", "stage=roots", "pipeline/roots=density_count", "ckpt.rootfinder=123", "data.root=77",
            "max_views=1"]
    for _ in range(2):  # the second run of the folder is resumed: the hash covers the checkpoint "123"
        res = run_cli([*args, "hydra.run.dir=run"], env={**isolated_env, "OMP_NUM_THREADS": "1"}, cwd=tmp_path)
        assert res.returncode == 0, res.stderr[-3000:]
    assert "already complete for this config" in res.stdout
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["num_views"] == 1 and metrics["roots"] == "density_count"
