"""Runs any learner (anything with `act(observations)`) in its PettingZoo environment."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ma_offline_envs import make_parallel_env  # importing ma_offline_envs registers the environments


@dataclass(frozen=True)
class EvalResult:
    returns: list[float]
    successes: list[bool] = field(default_factory=list)  # empty if the env reports no "is_success"

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes)) if self.successes else float("nan")


def evaluate(policy: Any, env_id: str, episodes: int = 10, seed: int = 0, env_kwargs: dict | None = None) -> EvalResult:
    """`episodes` episodes with reset seeds seed, seed + 1, ...; team return and success per episode.

    `env_id` is a PettingZoo ID or a ``"module:callable"`` entry point, made with `env_kwargs`
    (a dataset's own: ``evaluate(learner, dataset.pettingzoo_env_id, env_kwargs=dataset.env_kwargs)``).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}")
    env = make_parallel_env(env_id, **(env_kwargs or {}))
    returns, successes = [], []
    reports_success = False
    for k in range(episodes):
        observations, _ = env.reset(seed=seed + k)
        total, success = 0.0, False
        while env.agents:
            actions = policy.act(observations)
            observations, rewards, _, _, infos = env.step(actions)
            total += float(next(iter(rewards.values())))
            flags = [info["is_success"] for info in infos.values() if "is_success" in info]
            reports_success |= bool(flags)
            success |= any(flags)
        returns.append(total)
        successes.append(success)
    env.close()
    return EvalResult(returns, successes if reports_success else [])
