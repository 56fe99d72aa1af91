"""Safe file writes: atomic (a kill or an error leaves the old file or the new one, never half of one) and contained.

Learner checkpoints and logs, the behavior-policy trainers' files and the SAC stream cache go through
`atomic_path`, so two processes writing beside each other never share a temporary name. (A dataset is
staged as a whole folder and renamed into place by `storage`.)

Every path the package creates, writes, renames or deletes inside a folder it manages (the datasets root
and its staging and lock folders, dataset folders, sweep and comparison outputs, videos) first goes through
`contained`: it must lie strictly inside that folder, and no part of it below the folder may be a symbolic
link, so a link planted there can neither lead a write outside nor turn a deletion onto something else.
The folder itself may be a link: choosing it is the user's decision.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class UnsafePathError(ValueError):
    """A path to write, rename or delete that leaves its folder or passes through a symbolic link."""


def contained(path: str | os.PathLike, folder: str | os.PathLike, what: str = "its folder") -> Path:
    """`path` under `folder`'s real location, after proving it lies strictly inside `folder` with no symbolic link on the way.

    Checked lexically first (no ``..`` may climb out), then part by part on disk: every existing part below
    `folder`, `path` itself included, must be a real file or folder, not a link. Parts that do not exist yet
    are fine (the caller creates them). `what` names the folder in the error (e.g. "the datasets root").
    """
    base = Path(folder).resolve()
    absolute = Path(os.path.abspath(path))
    relative = None
    for start in (Path(os.path.abspath(folder)), base):
        try:
            relative = absolute.relative_to(start)
            break
        except ValueError:
            continue
    if relative is None or not relative.parts or ".." in Path(path).parts:
        raise UnsafePathError(f"refusing to touch {path}: it lies outside {what} {base}")
    current = base
    for part in relative.parts:
        current = current / part
        if current.is_symlink():
            target = current.resolve()
            where = "" if base == target or base in target.parents else f", outside {what}"
            raise UnsafePathError(
                f"refusing to touch {path}: {current} is a symbolic link (to {target}){where}; "
                f"{what} {base} is only ever written through real folders (remove the link if it is yours)"
            )
        if not current.exists():
            break
    return base.joinpath(*relative.parts)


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
