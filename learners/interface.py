"""The learner interface every offline MARL learner implements.

A learner is any object with these members; it need not inherit from anything
of ours (`Learner` is a `typing.Protocol`). It is constructed from a
`LearnerSpec` (the dataset's agents and spaces) and keyword hyperparameters:

    learner = MyLearner(spec, seed=0, **hyperparameters)
    metrics = learner.update(batch)          # one gradient step on a TorchBatch; dict of scalars
    actions = learner.act(observations)      # decentralized: agent i uses only observations[i]
    learner.save(path); learner.load(path)   # weights_only checkpoints

`state_dict()` / `load_state_dict()` return and take everything needed to
resume training exactly (networks, optimizers, random generators); the
training loop checkpoints through them. The full contract (batch fields with
dtypes and shapes, what `act` receives and returns, how hyperparameters and
presets arrive, what a run records) is in learners/CONTRACT.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from ma_offline_envs import MultiAgentDataset, TorchBatch


@dataclass(frozen=True)
class LearnerSpec:
    """What a learner may know about the task: agents, spaces, default actions, whether actions come with masks,
    and what data-dependent normalizations need (IQL's reward scale, TD3+BC's observation moments)."""

    agents: list[str]
    observation_spaces: dict[str, spaces.Space]
    action_spaces: dict[str, spaces.Space]
    state_space: spaces.Space
    default_actions: dict[str, np.ndarray]
    action_masks: bool = False  # the data and the environment report which actions are available (SMAX)
    return_range: tuple[float, float] | None = None  # the data's lowest and highest episode return; None: not known
    observation_moments: dict[str, tuple[np.ndarray, np.ndarray]] | None = None  # per agent: the data's feature-wise mean, std
    state_moments: tuple[np.ndarray, np.ndarray] | None = None  # the global state's feature-wise mean and std

    @classmethod
    def from_dataset(cls, dataset: MultiAgentDataset) -> LearnerSpec:
        return cls(
            agents=list(dataset.agents),
            observation_spaces=dict(dataset.observation_spaces),
            action_spaces=dict(dataset.action_spaces),
            state_space=dataset.state_space,
            default_actions=dataset.default_actions,
            action_masks=dataset.action_masks is not None,
            return_range=(float(dataset.episode_returns.min()), float(dataset.episode_returns.max())),
            observation_moments={a: feature_moments(dataset.observations[a]) for a in dataset.agents},
            state_moments=feature_moments(dataset.states),
        )


def feature_moments(x: np.ndarray, chunk: int = 1 << 16) -> tuple[np.ndarray, np.ndarray]:
    """Feature-wise mean and (population) standard deviation over the rows of `x`: two passes in float64 chunks,
    exact where the mean dwarfs the spread, with no temporary the size of a large dataset's array."""
    rows = max(len(x), 1)
    parts = [slice(start, start + chunk) for start in range(0, len(x), chunk)]
    mean = sum((x[part].sum(axis=0, dtype=np.float64) for part in parts), np.zeros(x.shape[1:])) / rows
    squares = sum((np.square(x[part] - mean).sum(axis=0) for part in parts), np.zeros(x.shape[1:]))
    return mean, np.sqrt(squares / rows)


@runtime_checkable
class Learner(Protocol):
    """Structural interface: see the module docstring and learners/CONTRACT.md.

    An optional attribute ``decentralized`` (default True when absent) says
    whether act() uses each agent's own observation only; centralized
    baselines set it to False.
    """

    def update(self, batch: TorchBatch) -> dict[str, Any]: ...  # floats or 0-d tensors

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, Any]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def save(self, path: Any) -> None: ...

    def load(self, path: Any) -> None: ...
