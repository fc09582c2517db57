"""Atomic writes name what they could not write, by its final path."""

import errno
from pathlib import Path

import pytest

from ems_lightning.utils.atomic import atomic_directory, atomic_path, naming


def _full_disk(filename=None):
    return OSError(errno.ENOSPC, "No space left on device", *([str(filename)] if filename else []))


def test_naming_fills_in_only_a_missing_file_name(tmp_path):
    with pytest.raises(OSError) as err, naming(tmp_path / "x.json"):
        raise _full_disk()
    assert err.value.filename == str(tmp_path / "x.json") and err.value.errno == errno.ENOSPC
    with pytest.raises(OSError) as err, naming(tmp_path / "x.json"):
        raise _full_disk("/some/other/file")
    assert err.value.filename == "/some/other/file"


def test_a_failed_atomic_file_names_its_destination_and_leaves_nothing(tmp_path):
    target = tmp_path / "metrics.json"
    with pytest.raises(OSError) as err, atomic_path(target) as tmp:
        tmp.write_text("{")
        raise _full_disk()
    assert err.value.filename == str(target) and list(tmp_path.iterdir()) == []


def test_a_failed_atomic_folder_names_files_by_where_they_were_going(tmp_path):
    target = tmp_path / "dataset"
    with pytest.raises(OSError) as err, atomic_directory(target) as staging:
        (staging / "models").mkdir()
        raise _full_disk(staging / "models" / "fibers.npy")
    assert Path(err.value.filename) == target / "models" / "fibers.npy"
    with pytest.raises(OSError) as err, atomic_directory(target):
        raise _full_disk()
    assert err.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []
