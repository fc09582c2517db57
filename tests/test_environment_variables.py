"""The EMS_LIGHTNING_* variables: an empty or wrong value is a clear error or the documented default, never a
silent fall-back elsewhere."""

from __future__ import annotations

import json

import pytest

from ems_lightning.config_paths import config_dir
from ems_lightning.errors import ConfigError, DataError
from ems_lightning.utils import resolvers
from ems_lightning.weights import load_manifest


def test_an_empty_cache_variable_means_the_home_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("EMS_LIGHTNING_CACHE", "")  # `EMS_LIGHTNING_CACHE= python -m ...` wrote to /datasets
    assert resolvers._cache_dir() == f"{tmp_path}/.cache/ems_lightning"
    monkeypatch.setenv("EMS_LIGHTNING_CACHE", str(tmp_path / "c"))
    assert resolvers._cache_dir() == str(tmp_path / "c")


def test_a_config_folder_without_configs_is_refused(monkeypatch, tmp_path):
    default = config_dir()
    for bad in (tmp_path / "missing", tmp_path):  # a missing folder, an empty one
        monkeypatch.setenv("EMS_LIGHTNING_CONFIG_DIR", str(bad))
        with pytest.raises(ConfigError, match=f"EMS_LIGHTNING_CONFIG_DIR={bad}: no train.yaml there"):
            config_dir()
    monkeypatch.setenv("EMS_LIGHTNING_CONFIG_DIR", str(default))
    assert config_dir() == default


def test_a_weights_folder_without_a_manifest_or_with_a_bad_one_names_it(monkeypatch, tmp_path):
    monkeypatch.setenv("EMS_LIGHTNING_WEIGHTS_DIR", str(tmp_path))
    with pytest.raises(DataError, match=f"EMS_LIGHTNING_WEIGHTS_DIR={tmp_path}: no manifest.json there"):
        resolvers._default_weight("rootfinder")
    manifest = tmp_path / "manifest.json"
    for content, reason in (([1, 2], "not a weights manifest"), ({"files": {"rootfinder": {"sha256": "ab"}}},
                                                                  "the entry of 'rootfinder' needs the strings")):
        manifest.write_text(json.dumps(content))
        with pytest.raises(DataError, match=f"{manifest}: {reason}"):
            load_manifest(tmp_path)


def test_a_weights_folder_without_the_photo_orienter_says_how_to_give_one(monkeypatch, tmp_path):
    """A folder exported from one's own reproduction has the three reproduction networks only."""
    (tmp_path / "manifest.json").write_text(json.dumps({"files": {"rootfinder": {"file": "r.ckpt", "sha256": "ab"}}}))
    monkeypatch.setenv("EMS_LIGHTNING_WEIGHTS_DIR", str(tmp_path))
    with pytest.raises(DataError, match=r"no default weights for 'oripredictor_photo' \(give the checkpoint as "
                                        r"ckpt.<network>=PATH, or add it with tools/export_weights.py --add"):
        resolvers._default_weight("oripredictor_photo")
