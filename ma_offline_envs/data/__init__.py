"""Offline multi-agent datasets: the dataset object, storage and recipes."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Imported on first use (PEP 562): the errors, the card or the storage alone do not import the rest (Minari, the recipes).
_EXPORTS = {
    **dict.fromkeys(("build_dataset", "delete_dataset", "load_dataset"), "api"),
    **dict.fromkeys(("DatasetInfo", "list_datasets"), "listing"),  # without Minari or numpy: `ma-offline list` starts fast
    "DataCollector": "collect",
    "create_dataset": "create",
    **dict.fromkeys(("Episode", "MultiAgentDataset", "TorchBatch", "TransitionBatch"), "dataset"),
    **dict.fromkeys(("DatasetCorruptedError", "DatasetError", "DatasetVersionError", "StaleDatasetError", "UnknownDatasetError"), "errors"),
    "split_minari_dataset": "split",
}

if TYPE_CHECKING:
    from ma_offline_envs.data.api import build_dataset, delete_dataset, load_dataset
    from ma_offline_envs.data.collect import DataCollector
    from ma_offline_envs.data.create import create_dataset
    from ma_offline_envs.data.dataset import Episode, MultiAgentDataset, TorchBatch, TransitionBatch
    from ma_offline_envs.data.errors import (
        DatasetCorruptedError,
        DatasetError,
        DatasetVersionError,
        StaleDatasetError,
        UnknownDatasetError,
    )
    from ma_offline_envs.data.listing import DatasetInfo, list_datasets
    from ma_offline_envs.data.split import split_minari_dataset


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


__all__ = [
    "DataCollector",
    "DatasetCorruptedError",
    "DatasetError",
    "DatasetInfo",
    "DatasetVersionError",
    "Episode",
    "MultiAgentDataset",
    "StaleDatasetError",
    "TorchBatch",
    "TransitionBatch",
    "UnknownDatasetError",
    "build_dataset",
    "create_dataset",
    "delete_dataset",
    "list_datasets",
    "load_dataset",
    "split_minari_dataset",
]
