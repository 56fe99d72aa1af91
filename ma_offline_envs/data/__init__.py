"""Offline multi-agent datasets: the dataset object, storage and recipes."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ma_offline_envs.lazy import lazy_exports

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


__getattr__, __dir__ = lazy_exports(__name__, {name: f"{__name__}.{module}" for name, module in _EXPORTS.items()})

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
