"""Files that are never half-written: a crash or a full disk leaves the old file or the whole new one."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch


def atomic_save(payload: dict, path: str | Path) -> None:
    """Writes ``payload`` with ``torch.save`` so that ``path`` is either the old file or the whole new one."""
    _atomic_write(path, "wb", lambda stream: torch.save(payload, stream))


def atomic_write_text(text: str, path: str | Path) -> None:
    """Writes a text file atomically."""
    _atomic_write(path, "w", lambda stream: stream.write(text))


def _atomic_write(path: str | Path, mode: str, write) -> None:
    """Calls ``write(stream)`` on a temporary file beside ``path``, flushes it to disk, renames it over ``path``.

    A crash or a full disk leaves any earlier file at ``path`` untouched, and no temporary file behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
