"""Advisory file locks (``flock``) that the kernel releases when their holder dies.

They tell a running writer from a killed one: the staging folder of a build, a
training run's folder. Where ``fcntl`` does not exist (Windows) every lock is
granted, which keeps the package usable there without the protection.

A lock file is opened without following a symbolic link (``O_NOFOLLOW``): a link
planted in its place is an error, never a file created or locked elsewhere.
Callers prove the lock's folder lies where it should (`files.contained`).
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

OPEN_FLAGS = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
_HELD: set[tuple[int, str]] = set()  # (thread, lock file) of the locks `hold_lock` holds in this process


@contextlib.contextmanager
def try_lock(path: Path) -> Iterator[bool]:
    """Hold an exclusive lock on `path` (created if missing) for the block; yields False if another process holds it.

    The lock is taken on the file that still has this name afterwards (a
    concurrent cleaner may unlink a lock file between our open and our lock).
    """
    while True:
        fd = os.open(path, OPEN_FLAGS, 0o644)
        try:
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    yield False
                    return
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                yield True
                return
        finally:
            os.close(fd)


@contextlib.contextmanager
def hold_lock(path: Path) -> Iterator[None]:
    """Wait for, then hold, an exclusive lock on `path` for the block (e.g. one writer of a dataset per machine).

    Re-entrant within a thread: a build holds its dataset's lock while the write inside it takes the same lock
    (a second ``flock`` of the file in one process would wait for itself).
    """
    key = (threading.get_ident(), os.path.abspath(path))
    if key in _HELD:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, OPEN_FLAGS, 0o644)
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        _HELD.add(key)
        yield
    finally:
        _HELD.discard(key)
        os.close(fd)
