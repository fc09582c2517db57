"""Content hashes of files (checkpoint identity for resumable evaluation, the weights manifest)."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path


def combined_sha256(digests: Mapping[str, str]) -> str:
    """Hex SHA-256 of a set of files given as ``{relative name: hex SHA-256 of its bytes}``, in sorted name
    order: a dataset's ``content_hash`` (:class:`~ems_lightning.data.format.ContentWriter`) and the resume
    identity of the dataset an evaluation reads."""
    digest = hashlib.sha256()
    for name in sorted(digests):
        digest.update(name.encode() + b"\0" + digests[name].encode() + b"\n")
    return digest.hexdigest()


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of the bytes of ``path``, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
