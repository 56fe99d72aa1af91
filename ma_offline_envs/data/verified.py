"""Remembering a dataset's sha256 verification, so an unchanged data file is hashed and decoded once, not on every open.

As git's index does for a work tree, the verification is remembered with the data file's stat fingerprint
(size, mtime_ns, ctime_ns, inode, device) in a small JSON file inside the dataset's folder, written
atomically; any write to the data file, a rebuild (a new file, a new inode) or a copy changes the
fingerprint, and the next open hashes the file again. Like git, a file changed within `RACY_NS` of its
verification is not remembered (a write in the same clock tick could leave its fingerprint unchanged).
`ma-offline doctor --verify` (``check_dataset(..., verify=True)``) hashes every file whatever is remembered.
A folder that cannot be written (a read-only copy) simply verifies on every open.

Decoding Minari's HDF5 episode by episode costs far more than the hash (seconds for 500k transitions), so a
verified file's decoded flat arrays are kept too, as ``.npy`` files in ``.ma_offline_arrays/`` beside the data
(about the data file's size again), each remembered with its own fingerprint and opened memory-mapped and
read-only; any change to the data file or to one of them and the next open decodes the HDF5 again.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from ma_offline_envs.data.files import UnsafePathError, atomic_path, contained, write_atomic

RECORD = ".ma_offline_verified.json"  # in the dataset's folder, beside data/ (Minari reads only data/)
ARRAYS = ".ma_offline_arrays"  # the decoded flat arrays, one .npy per name
RACY_NS = 2_000_000_000  # a file changed less than this before its verification is verified again next time


def fingerprint(path: Path) -> list[int]:
    """What changes whenever the file's bytes do (git's index keeps the same fields)."""
    st = path.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev]


def _record(folder: Path, data_file: Path, digest: str) -> dict | None:
    """The remembered verification of `data_file` against `digest`, if the file has not changed since."""
    try:
        record = json.loads((folder / RECORD).read_text())
        mine = {"file": data_file.name, "digest": digest, "fingerprint": fingerprint(data_file)}
        return record if isinstance(record, dict) and all(record.get(k) == v for k, v in mine.items()) else None
    except (OSError, ValueError):
        return None


def remembered(folder: Path, data_file: Path, digest: str) -> bool:
    """Whether `data_file` was verified against `digest` and has not changed since."""
    return _record(folder, data_file, digest) is not None


def cached_arrays(folder: Path, data_file: Path, digest: str) -> tuple[dict[str, np.ndarray], list] | None:
    """The decoded arrays (memory-mapped, read-only) and the episode seeds kept for the verified, unchanged `data_file`;
    None if there are none or any of them changed."""
    record = _record(folder, data_file, digest)
    kept = (record or {}).get("arrays")
    if not isinstance(kept, dict) or not kept:
        return None
    arrays = {}
    try:
        for name, stamp in kept.items():
            path = folder / ARRAYS / f"{name}.npy"
            if fingerprint(path) != stamp:
                return None
            arrays[name] = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError):
        return None
    return arrays, list(record.get("episode_seeds", []))


def cache_arrays(folder: Path, root: Path, data_file: Path, digest: str, arrays: dict[str, np.ndarray], seeds: list) -> None:
    """Keep `arrays` (names made of letters, digits, '_', '-', '.' and '/') and `seeds` for `data_file`, if its
    verification is remembered (so only arrays decoded from a verified file are kept)."""
    record = _record(folder, data_file, digest)
    if record is None:
        return
    try:
        base = contained(folder / ARRAYS, root, "the datasets root")
        stamps = {}
        for name, values in arrays.items():
            path = contained(base / f"{name}.npy", root, "the datasets root")
            with atomic_path(path) as tmp, open(tmp, "wb") as f:
                np.save(f, np.ascontiguousarray(values), allow_pickle=False)
            stamps[name] = fingerprint(path)
        write_atomic(
            contained(folder / RECORD, root, "the datasets root"),
            json.dumps({**record, "arrays": stamps, "episode_seeds": [None if s is None else int(s) for s in seeds]}),
        )
    except (OSError, UnsafePathError):  # a read-only dataset folder, a full disk: decoded again on the next open
        pass


def remember(folder: Path, root: Path, data_file: Path, digest: str, before: list[int]) -> None:
    """Record that `data_file` matched `digest`, if its fingerprint did not move during the hashing (`before`) and
    it was not written just now (a racy fingerprint); only inside the datasets `root`, through real folders."""
    after = fingerprint(data_file)
    if after != before or time.time_ns() - max(after[1], after[2]) < RACY_NS:
        return
    kept = _record(folder, data_file, digest) or {}  # verified again (doctor --verify), unchanged: its kept arrays stay valid
    try:
        record = contained(folder / RECORD, root, "the datasets root")
        write_atomic(record, json.dumps({**kept, "file": data_file.name, "digest": digest, "fingerprint": after}))
    except (OSError, UnsafePathError):  # a read-only (or linked) dataset folder: it is verified on every open
        pass


def forget(folder: Path, root: Path) -> None:
    """Drop what is remembered (a check that failed), the kept arrays too."""
    try:
        os.unlink(contained(folder / RECORD, root, "the datasets root"))
    except (OSError, UnsafePathError):
        pass
    try:
        shutil.rmtree(contained(folder / ARRAYS, root, "the datasets root"))
    except (OSError, UnsafePathError):
        pass
