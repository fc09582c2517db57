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


def _dead_pid() -> int:
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_replace_killed_between_its_two_renames_is_undone_by_the_next_build(tmp_path):
    """The old folder of an interrupted replace (``.<name>.old-<dead pid>``, no ``<name>``) is moved back; the
    next build then refuses or replaces it like any existing folder, and a stale old copy beside a newer
    folder is removed."""
    target = tmp_path / "out"
    old = tmp_path / f".out.old-{_dead_pid()}"
    old.mkdir()
    (old / "eyebrow.npz").write_text("previous")
    with pytest.raises(FileExistsError) as err, atomic_directory(target) as staging:
        raise AssertionError("must not start building over the restored folder")
    assert err.value.filename == str(target) and "overwrite=true" in err.value.strerror
    assert (target / "eyebrow.npz").read_text() == "previous" and not old.exists()
    with atomic_directory(target, overwrite=True) as staging:
        (staging / "eyebrow.npz").write_text("new")
    assert (target / "eyebrow.npz").read_text() == "new"
    old.mkdir()  # a stale copy next to a finished newer folder
    with atomic_directory(target, overwrite=True) as staging:
        (staging / "eyebrow.npz").write_text("newer")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_an_atomic_file_is_synced_before_it_is_renamed(tmp_path, monkeypatch):
    import os

    from ems_lightning.utils import atomic

    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(atomic.os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(atomic.os, "replace", lambda a, b: (events.append("replace"), real_replace(a, b))[1])
    with atomic_path(tmp_path / "metrics.json") as tmp:
        tmp.write_text("{}")
    assert events == ["fsync", "replace"] and (tmp_path / "metrics.json").read_text() == "{}"
