"""A TensorBoard writer thread's failed write is reported once, as the CLI's one-line error."""

import errno
import subprocess
import sys
import threading

from conftest import REPO
from ems_lightning.utils.writer_threads import silence_tensorboard_writer_tracebacks


def _thread_of(module: str, name: str, exc: BaseException) -> threading.Thread:
    def run(self):
        raise exc

    return type(name, (threading.Thread,), {"__module__": module, "run": run})()


def test_only_a_tensorboard_writers_os_error_is_silenced(monkeypatch):
    seen = []
    monkeypatch.setattr(threading, "excepthook", lambda args: seen.append((args.thread.name, args.exc_type)))
    silence_tensorboard_writer_tracebacks()
    silence_tensorboard_writer_tracebacks()  # idempotent: one wrapper
    writer_module = "tensorboard.summary.writer.event_file_writer"
    cases = [
        _thread_of(writer_module, "_AsyncWriterThread", OSError(errno.ENOSPC, "No space left on device")),
        _thread_of(writer_module, "_AsyncWriterThread", ValueError("a bug, not a full disk")),
        _thread_of("somewhere.else", "Worker", OSError(errno.ENOSPC, "No space left on device")),
    ]
    for thread in cases:
        thread.start()
        thread.join()
    assert seen == [(cases[1].name, ValueError), (cases[2].name, OSError)]


def test_a_full_disk_without_a_file_name_names_the_run_folder(tmp_path, tiny_dataset):
    """A write error that names no file (TensorBoard's event writer on a full disk) names the run folder."""
    script = (
        "import errno, sys, ems_lightning.__main__ as cli\n"
        "def task(cfg):\n"
        "    raise OSError(errno.ENOSPC, 'No space left on device')\n"
        "real = cli._resolve\n"
        "cli._resolve = lambda target: task if target == cli.TASKS['evaluate'].target else real(target)\n"
        "sys.exit(cli.main(sys.argv[1:]))\n"
    )
    res = subprocess.run([sys.executable, "-c", script, "evaluate", "stage=roots", "pipeline/roots=random",
                          f"data.root={tiny_dataset}", "hydra.run.dir=run"],
                         capture_output=True, text=True, cwd=tmp_path, env={"PYTHONPATH": str(REPO / "src"),
                                                                           "EMS_LIGHTNING_CACHE": str(tmp_path)},
                         timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert res.stderr.strip().splitlines() == [
        f"ems_lightning: error: {tmp_path / 'run'}: No space left on device (writing this run's logs)"]
    assert not (tmp_path / "run").exists()
