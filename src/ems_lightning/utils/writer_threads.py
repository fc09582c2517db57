"""Background writer threads whose failures reach the CLI once, as its one-line error."""

from __future__ import annotations

import threading

# TensorBoard's event writer (used by torch.utils.tensorboard and Lightning's TensorBoardLogger)
# writes in this thread; a failed write (a full disk) is stored and raised again in the thread that
# logs, flushes or closes next, where the CLI turns it into its one-line error.
_TENSORBOARD_WRITER = ("tensorboard.summary.writer.event_file_writer", "_AsyncWriterThread")


def _is_tensorboard_writer(thread: threading.Thread | None) -> bool:
    return thread is not None and (type(thread).__module__, type(thread).__name__) == _TENSORBOARD_WRITER


def silence_tensorboard_writer_tracebacks() -> None:
    """Do not print the traceback of a TensorBoard writer thread that dies on an :class:`OSError`.

    That error is not lost: the writer raises it again in the logging thread. Any other exception of
    any thread still goes to the previous :data:`threading.excepthook`. Installing twice is a no-op.
    """
    previous = threading.excepthook
    if getattr(previous, "_ems_tensorboard", False):
        return

    def hook(args: threading.ExceptHookArgs) -> None:
        if _is_tensorboard_writer(args.thread) and isinstance(args.exc_value, OSError):
            return
        previous(args)

    hook._ems_tensorboard = True  # type: ignore[attr-defined]
    threading.excepthook = hook
