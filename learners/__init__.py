"""Offline multi-agent RL learners written against the public API of `ma_offline_envs`.

    import ma_offline_envs, learners
    dataset = ma_offline_envs.load_dataset("cliffnav/random-v0")
    learner = learners.make("cast-bcq", learners.LearnerSpec.from_dataset(dataset), seed=0)
    history = learners.train(learner, dataset, learners.TrainConfig(steps=2000), learner_name="cast-bcq")
    result = learners.evaluate(learner, dataset.pettingzoo_env_id, episodes=10, record="first-episode.mp4")
    learner = learners.load_run("runs/cast-bcq/cliffnav-random-v0/seed0")  # a run folder, ready to act

Third-party learners plug in through `learners.register` or the entry-point
group ``ma_offline_envs.learners`` (see `learners.registry`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Imported on first use (PEP 562), so `ma-offline --help` and the dataset commands never import torch.
_EXPORTS = {
    "CheckpointError": "learners.common.checkpoint",
    "EvalResult": "learners.common.evaluation",
    "evaluate": "learners.common.evaluation",
    "LoadedRun": "learners.common.runs",
    "RunFolderError": "learners.common.runs",
    "load_run": "learners.common.runs",
    "read_run": "learners.common.runs",
    "TrainConfig": "learners.common.training",
    "train": "learners.common.training",
    "Learner": "learners.interface",
    "LearnerSpec": "learners.interface",
    "ENTRY_POINT_GROUP": "learners.registry",
    "available": "learners.registry",
    "make": "learners.registry",
    "register": "learners.registry",
}

if TYPE_CHECKING:
    from learners.common.checkpoint import CheckpointError
    from learners.common.evaluation import EvalResult, evaluate
    from learners.common.runs import LoadedRun, RunFolderError, load_run, read_run
    from learners.common.training import TrainConfig, train
    from learners.interface import Learner, LearnerSpec
    from learners.registry import ENTRY_POINT_GROUP, available, make, register


def __getattr__(name: str) -> Any:
    """The public names above, and the submodules (``learners.registry``), imported when first asked for."""
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    else:
        try:
            value = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


__all__ = [
    "ENTRY_POINT_GROUP",
    "CheckpointError",
    "EvalResult",
    "Learner",
    "LearnerSpec",
    "LoadedRun",
    "RunFolderError",
    "TrainConfig",
    "available",
    "evaluate",
    "load_run",
    "make",
    "read_run",
    "register",
    "train",
]
