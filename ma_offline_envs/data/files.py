"""Atomic file writes: a kill or an error leaves the old file or the new one, never half of one.

Learner checkpoints and logs, the behavior-policy trainers' files and the SAC stream cache go through
`atomic_path`, so two processes writing beside each other never share a temporary name. (A dataset is
staged as a whole folder and renamed into place by `storage`.)
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def unique_temporary(path: Path) -> Path:
    """A hidden sibling of `path` no other writer uses (process id and a random token)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary sibling of `path` to write; renamed over `path` if the block ends without error, removed otherwise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = unique_temporary(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: str | os.PathLike, data: bytes | str) -> None:
    """Write `data` (text as UTF-8) to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
