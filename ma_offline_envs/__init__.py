"""Offline multi-agent RL environments and datasets.

Importing this package registers every environment in PettingZoo's registry
(``pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0")``) and its
Gymnasium joint-MDP view (``gymnasium.make("ma_offline_envs/CliffNav-v0")``),
as each of the two is imported (`ma_offline_envs.registration`): the import
itself imports neither, nor numpy.
Datasets load by ID: ``ma_offline_envs.load_dataset("cliffnav/random-v0")``; your
own are recorded from any PettingZoo parallel environment with
``ma_offline_envs.create_dataset(id, env_id, policy, episodes=...)``;
single-agent Minari MuJoCo datasets split among agents with
``ma_offline_envs.split_minari_dataset("mujoco/halfcheetah/medium-v0", "HalfCheetah", "2x3")``.
"""

from typing import TYPE_CHECKING

__version__ = "0.1.0"

from ma_offline_envs.lazy import lazy_exports  # noqa: E402
from ma_offline_envs.registration import register_all  # noqa: E402

register_all()

# The environment helpers and the dataset API are imported on first use (PEP 562): `import ma_offline_envs` registers
# the environments and no more, so `ma-offline --help` starts fast; `ma_offline_envs.load_dataset` and
# `from ma_offline_envs import ...` work as ever.
_ENVS_API = ("default_action", "make_parallel_env")
_DATA_API = (
    "DataCollector",
    "DatasetCorruptedError",
    "DatasetError",
    "DatasetInfo",
    "DatasetVersionError",
    "Episode",
    "MultiAgentDataset",
    "TorchBatch",
    "TransitionBatch",
    "UnknownDatasetError",
    "build_dataset",
    "create_dataset",
    "delete_dataset",
    "list_datasets",
    "load_dataset",
    "split_minari_dataset",
)
__getattr__, __dir__ = lazy_exports(
    __name__, {**dict.fromkeys(_ENVS_API, "ma_offline_envs.envs"), **dict.fromkeys(_DATA_API, "ma_offline_envs.data")}
)

if TYPE_CHECKING:
    from ma_offline_envs.data import (
        DataCollector,
        DatasetCorruptedError,
        DatasetError,
        DatasetInfo,
        DatasetVersionError,
        Episode,
        MultiAgentDataset,
        TorchBatch,
        TransitionBatch,
        UnknownDatasetError,
        build_dataset,
        create_dataset,
        delete_dataset,
        list_datasets,
        load_dataset,
        split_minari_dataset,
    )
    from ma_offline_envs.envs import default_action, make_parallel_env

__all__ = [
    # environments
    "default_action",
    "make_parallel_env",
    # datasets
    "build_dataset",
    "create_dataset",
    "DataCollector",
    "delete_dataset",
    "list_datasets",
    "load_dataset",
    "split_minari_dataset",
    "MultiAgentDataset",
    "TransitionBatch",
    "TorchBatch",
    "Episode",
    "DatasetInfo",
    # errors
    "DatasetError",
    "UnknownDatasetError",
    "DatasetCorruptedError",
    "DatasetVersionError",
]
