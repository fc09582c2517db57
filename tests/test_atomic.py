"""Atomic writes name what they could not write, by its final path."""

import errno
import json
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


@pytest.mark.parametrize("writer", [atomic_path, atomic_directory])
def test_a_failed_write_removes_the_parent_folders_it_made_and_keeps_the_others(tmp_path, writer):
    (tmp_path / "kept").mkdir()
    with pytest.raises(OSError), writer(tmp_path / "kept" / "new" / "deeper" / "out"):
        raise _full_disk()
    assert [p.name for p in tmp_path.iterdir()] == ["kept"] and list((tmp_path / "kept").iterdir()) == []
    # a folder that another writer filled meanwhile stays, with its contents
    with pytest.raises(OSError), writer(tmp_path / "kept" / "shared" / "out"):
        (tmp_path / "kept" / "shared" / "other.txt").write_text("not ours")
        raise _full_disk()
    assert [p.name for p in (tmp_path / "kept" / "shared").iterdir()] == ["other.txt"]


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


def test_a_replace_interrupted_between_its_two_renames_puts_the_old_folder_back(tmp_path, monkeypatch):
    """Ctrl-C after the old folder moved aside and before the new one moved in: the old one is back at once."""
    import os

    from ems_lightning.utils import atomic

    target = tmp_path / "out"
    target.mkdir()
    (target / "eyebrow.npz").write_text("previous")
    real_replace, calls = os.replace, []

    def interrupted_second_rename(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", interrupted_second_rename)
    with pytest.raises(KeyboardInterrupt), atomic_directory(target, overwrite=True) as staging:
        (staging / "eyebrow.npz").write_text("new")
    assert len(calls) == 3  # aside, (interrupted) into place, back
    assert (target / "eyebrow.npz").read_text() == "previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def _record_syncs_and_renames(monkeypatch) -> list[tuple[str, str]]:
    """Patch the atomic module's fsync/replace to log ("fsync", synced path) and ("replace", destination)."""
    import os

    from ems_lightning.utils import atomic

    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", str(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    monkeypatch.setattr(atomic.os, "replace", replace)
    return events


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc to name a file descriptor")
def test_an_atomic_file_is_synced_before_it_is_renamed_and_its_folder_after(tmp_path, monkeypatch):
    events = _record_syncs_and_renames(monkeypatch)
    with atomic_path(tmp_path / "metrics.json") as tmp:
        tmp.write_text("{}")
    assert [kind for kind, _ in events] == ["fsync", "replace", "fsync"]
    assert events[0][1] == str(tmp) and events[1][1] == str(tmp_path / "metrics.json")
    assert events[2][1] == str(tmp_path)
    assert (tmp_path / "metrics.json").read_text() == "{}"


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc to name a file descriptor")
def test_an_atomic_folder_syncs_every_file_and_folder_before_the_move_and_its_parent_after(tmp_path, monkeypatch):
    events = _record_syncs_and_renames(monkeypatch)
    with atomic_directory(tmp_path / "out") as staging:
        (staging / "views" / "0").mkdir(parents=True)
        (staging / "dataset.json").write_text("{}")
        (staging / "views" / "0" / "mask.png").write_bytes(b"png")
    moves = [i for i, (kind, _) in enumerate(events) if kind == "replace"]
    assert len(moves) == 1 and events[moves[0]][1] == str(tmp_path / "out")
    before = {Path(p).relative_to(staging) for kind, p in events[: moves[0]] if kind == "fsync"}
    assert before == {Path("."), Path("views"), Path("views/0"), Path("dataset.json"), Path("views/0/mask.png")}
    assert events[moves[0] + 1 :] == [("fsync", str(tmp_path))]


def test_json_is_written_strict_with_non_finite_floats_as_null(tmp_path):
    """A metric with no value (NaN) is ``null``: a bare ``NaN`` is not JSON, and strict readers refuse it."""
    from ems_lightning.utils.atomic import write_json_atomic

    path = tmp_path / "metrics.json"
    write_json_atomic(path, {"dcd@0.04": float("nan"), "rows": [1.5, float("inf"), {"x": -float("inf")}], "n": 3,
                             "pair": (float("nan"), 2.0)})
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text, parse_constant=lambda name: pytest.fail(f"non-JSON constant {name}")) == {
        "dcd@0.04": None, "rows": [1.5, None, {"x": None}], "n": 3, "pair": [None, 2.0]}


def test_a_symlinked_folder_is_replaced_where_it_points_and_the_link_is_kept(tmp_path):
    real = tmp_path / "store" / "results"
    real.mkdir(parents=True)
    (real / "old.txt").write_text("old")
    link = tmp_path / "out"
    link.symlink_to(real, target_is_directory=True)
    with atomic_directory(link, overwrite=True) as staging:
        (staging / "new.txt").write_text("new")
    assert link.is_symlink() and link.resolve() == real.resolve()
    assert sorted(p.name for p in real.iterdir()) == ["new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "store"]  # no .old / .partial left
    assert sorted(p.name for p in real.parent.iterdir()) == ["results"]


def test_a_folder_made_at_the_target_during_the_build_is_kept_and_the_build_refused(tmp_path):
    """The existence check runs again after the build: another writer's folder that appeared meanwhile
    is not replaced (without ``overwrite``), and the build leaves no staging folder behind."""
    target = tmp_path / "run"
    with pytest.raises(FileExistsError, match="already exists"):
        with atomic_directory(target) as staging:
            (staging / "ours.txt").write_text("ours")
            target.mkdir()  # another process finishes first
            (target / "theirs.txt").write_text("theirs")
    assert [p.name for p in target.iterdir()] == ["theirs.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
