"""`list_datasets`: the known recipes and the local multi-agent datasets, found without Minari, h5py or numpy.

Apart from `ma_offline_envs.data.api` (which loads and builds datasets and imports all of them), so that
``ma-offline list`` starts fast; `api` re-exports both names.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ma_offline_envs.data import layout
from ma_offline_envs.data.errors import DatasetError
from ma_offline_envs.data.recipes import DATASETS

PathLike = str | os.PathLike


@dataclass(frozen=True)
class DatasetInfo:
    """A line of `list_datasets()`: a known recipe, a local dataset, or both."""

    dataset_id: str
    description: str
    known: bool  # a recipe of this package can build it
    local: bool  # it is on disk now
    path: Path


def list_datasets(root: PathLike | None = None) -> list[DatasetInfo]:
    """Every known dataset ID (local or not) and every local multi-agent dataset."""
    local = set(layout.local_dataset_ids(root))
    ids = sorted(set(DATASETS) | local)
    infos = []
    for dataset_id in ids:
        recipe = DATASETS.get(dataset_id)
        description = recipe.description if recipe else _local_description(dataset_id, root)
        infos.append(DatasetInfo(dataset_id, description, recipe is not None, dataset_id in local, layout.dataset_dir(dataset_id, root)))
    return infos


def _local_description(dataset_id: str, root: PathLike | None) -> str:
    try:
        return str(layout.read_metadata(dataset_id, root).get("description", ""))
    except DatasetError as err:
        return f"(unreadable: {err})"
