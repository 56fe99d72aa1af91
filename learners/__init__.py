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

from learners.common.checkpoint import CheckpointError
from learners.common.evaluation import EvalResult, evaluate
from learners.common.runs import LoadedRun, RunFolderError, load_run, read_run
from learners.common.training import TrainConfig, train
from learners.interface import Learner, LearnerSpec
from learners.registry import ENTRY_POINT_GROUP, available, make, register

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
