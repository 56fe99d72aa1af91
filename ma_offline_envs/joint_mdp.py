"""A Gymnasium view of a cooperative PettingZoo parallel environment.

Centralized baselines (BCQ on the joint MDP) and Minari's own tooling
(`MinariDataset.recover_environment`) expect a single-agent Gymnasium `Env`.
`JointMDPEnv` presents the team as one agent: the observation and the action
are `Dict` spaces keyed by agent name (the same spaces as our datasets), the
reward is the shared team reward, `info["state"]` holds the global state and,
where the task reports it, `info["is_success"]` whether the goal was reached.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class JointMDPEnv(gym.Env):
    """The joint MDP of a fully cooperative parallel environment."""

    def __init__(self, parallel_env: ParallelEnv):
        self.parallel_env = parallel_env
        self.agents = list(parallel_env.possible_agents)
        self.observation_space = spaces.Dict({a: parallel_env.observation_space(a) for a in self.agents})
        self.action_space = spaces.Dict({a: parallel_env.action_space(a) for a in self.agents})
        self.state_space = parallel_env.state_space
        self.render_mode = getattr(parallel_env, "render_mode", None)
        self.metadata = {**getattr(parallel_env, "metadata", {}), "render_modes": parallel_env.metadata.get("render_modes", [])}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        observations, _ = self.parallel_env.reset(seed=seed, options=options)
        return dict(observations), {"state": self.parallel_env.state()}

    def step(self, action: dict[str, Any]):
        if set(action) != set(self.agents):
            raise ValueError(f"the joint action needs exactly the agents {self.agents}, got {sorted(action)}")
        observations, rewards, terminations, truncations, infos = self.parallel_env.step(action)
        team_reward = float(rewards[self.agents[0]])
        if not all(np.isclose(rewards[a], team_reward) for a in self.agents):
            raise RuntimeError(f"JointMDPEnv needs a shared team reward, got {rewards}")
        terminated = any(terminations.values())
        truncated = not terminated and any(truncations.values())
        info = {"state": self.parallel_env.state()}
        reported = [i["is_success"] for i in infos.values() if isinstance(i, dict) and "is_success" in i]
        if reported:  # Gymnasium's (and Minari's) convention for tasks with a goal
            info["is_success"] = bool(any(reported))
        return dict(observations), team_reward, terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("You are calling render method without specifying any render mode; pass render_mode= to gymnasium.make")
            return None
        return self.parallel_env.render()

    def close(self) -> None:
        self.parallel_env.close()


def joint_env_creator(parallel_env_fn: Callable[..., ParallelEnv]) -> Callable[..., JointMDPEnv]:
    """An entry point for `gymnasium.register` that wraps `parallel_env_fn`."""

    def make(**kwargs: Any) -> JointMDPEnv:
        return JointMDPEnv(parallel_env_fn(**kwargs))

    return make
