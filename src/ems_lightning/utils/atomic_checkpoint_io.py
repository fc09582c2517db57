"""Lightning checkpoints written atomically: a ``.ckpt`` appears complete or not at all."""

from __future__ import annotations

import io
import os
from typing import Any

import torch
from fsspec.implementations.local import LocalFileSystem
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.plugins.io import TorchCheckpointIO

from .atomic import atomic_path


class AtomicCheckpointIO(TorchCheckpointIO):
    """Writes each local checkpoint to a temporary file beside it, syncs it, then renames it into place.

    Lightning's own save goes through an fsspec transaction whose temporary file lies in the system
    temp folder. When that is another file system than the run folder, the final move is a copy, and a
    full disk or a kill during it leaves a truncated file under the checkpoint's real name. A rename
    within one folder is atomic, so here an interrupted save leaves the previous file (if any)
    untouched and no temporary behind. Remote paths (``s3://…``) keep Lightning's behaviour.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if not isinstance(get_filesystem(path), LocalFileSystem):
            return super().save_checkpoint(checkpoint, path, storage_options)
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options")
        buffer = io.BytesIO()  # serialise first (as Lightning does): torch's zip writer turns a failed
        torch.save(checkpoint, buffer)  # write into an opaque RuntimeError, a plain write raises OSError
        with atomic_path(os.fspath(path)) as tmp, open(tmp, "wb") as handle:  # synced before the rename
            handle.write(buffer.getbuffer())
        return None
