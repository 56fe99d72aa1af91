"""Where datasets live and how their metadata is read: the part of `ma_offline_envs.data.storage` that needs no Minari.

Importing nothing but the standard library (and our errors), it serves ``ma-offline list`` without importing Minari,
h5py, Gymnasium or numpy (`benchmarks/start_and_open.py`); `storage` re-exports every name, so
``storage.dataset_dir`` and the others work as before.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

from ma_offline_envs.data.errors import DatasetCorruptedError, InvalidDatasetIdError

METADATA_KEY = "ma_offline_envs"
DATA_FILE = "main_data.hdf5"
# Minari's grammar, ``[namespace/]name-vN``, with every part a plain file name: no "", "." or "..", no leading dot.
DATASET_ID = re.compile(r"(?:[A-Za-z0-9_][A-Za-z0-9_.-]*/)*[A-Za-z0-9_][A-Za-z0-9_.-]*-v\d+")


def datasets_root(root: str | os.PathLike | None = None) -> Path:
    """Minari's datasets folder (``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``), created if missing.

    The rule of Minari's `minari.storage.datasets_root_dir.get_dataset_path`, spelled out so that finding a dataset
    does not import Minari (tests/test_startup.py holds the two to the same answer).
    """
    if root is not None:
        return Path(root)
    path = os.environ.get("MINARI_DATASETS_PATH")
    if path is None:
        path = os.path.join(os.path.expanduser("~"), ".minari", "datasets")
    os.makedirs(path, exist_ok=True)
    return Path(path)


def validate_dataset_id(dataset_id: str) -> str:
    """`dataset_id` if it follows the ID grammar, else `InvalidDatasetIdError` (before any path is formed)."""
    if not isinstance(dataset_id, str) or not DATASET_ID.fullmatch(dataset_id):
        raise InvalidDatasetIdError(
            f"{dataset_id!r} is not a dataset ID: expected '[namespace/]name-vN' made of letters, digits, '_', '-' and '.' "
            "(no absolute paths, '..' or hidden parts), e.g. 'cliffnav/random-v0'"
        )
    return dataset_id


def dataset_dir(dataset_id: str, root: str | os.PathLike | None = None) -> Path:
    return datasets_root(root) / validate_dataset_id(dataset_id)


def is_local(dataset_id: str, root: str | os.PathLike | None = None) -> bool:
    return (dataset_dir(dataset_id, root) / "data" / "metadata.json").is_file()


def read_metadata(dataset_id: str, root: str | os.PathLike | None = None) -> dict[str, Any]:
    path = dataset_dir(dataset_id, root) / "data" / "metadata.json"
    try:
        metadata = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetCorruptedError(f"{dataset_id}: {path} is missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetCorruptedError(
            f"{dataset_id}: {path} is not valid JSON ({err}); rebuild it with `ma-offline build {dataset_id} --force`"
        ) from None
    if not isinstance(metadata, dict):
        raise DatasetCorruptedError(
            f"{dataset_id}: {path} holds a JSON {type(metadata).__name__}, not an object; "
            f"rebuild it with `ma-offline build {dataset_id} --force`"
        )
    return metadata


def local_dataset_ids(root: str | os.PathLike | None = None) -> list[str]:
    """Local Minari datasets that carry our metadata, or whose metadata cannot be read (so that `doctor` reports them).

    Found as Minari lays them out (a folder with ``data/metadata.json``; hidden folders skipped, links not followed),
    without Minari's own listing, which fails on a stray folder whose name is not a dataset ID.
    """
    base = datasets_root(root)
    found = []
    for folder, subfolders, _ in os.walk(base):
        subfolders[:] = sorted(name for name in subfolders if not name.startswith("."))
        metadata_file = Path(folder) / "data" / "metadata.json"
        if "data" not in subfolders or not metadata_file.is_file():
            continue
        subfolders[:] = []  # a dataset holds no datasets
        dataset_id = Path(folder).relative_to(base).as_posix()
        if not DATASET_ID.fullmatch(dataset_id):
            continue
        try:
            metadata = json.loads(metadata_file.read_text())
        except (OSError, ValueError):
            found.append(dataset_id)
            continue
        if not isinstance(metadata, dict) or METADATA_KEY in metadata:
            found.append(dataset_id)
    return sorted(found)
