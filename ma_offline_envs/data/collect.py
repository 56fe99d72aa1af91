"""Recording episodes of any PettingZoo parallel environment: `DataCollector` and `rollout`.

`DataCollector` is the multi-agent counterpart of Minari's single-agent
``DataCollector``: wrap a parallel environment, step it with any policy, and
every finished episode is kept as an `Episode` (per-agent observations and
actions, team reward, terminations, truncations, the global state, behavior
labels, success where the environment reports ``is_success``, and each
agent's available actions where it reports PettingZoo's
``infos[agent]["action_mask"]``). The recipes of
this package record their datasets through it, and so does `create_dataset`.

The team reward is an explicit rule (`TEAM_REWARDS`): by default ("equal") the
agents' rewards must be equal at every step, and that value is the team
reward; where they differ (multiwalker with ``shared_reward=False``), choose
"sum", "mean" or an agent's name, and every agent's own reward is kept beside
the team reward (`Episode.agent_rewards`, stored as ``infos["agent_rewards"]``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import BaseParallelWrapper

from ma_offline_envs.data.dataset import Episode

# (observations, rng) -> joint action; one per episode, built from its behavior labels.
JointPolicy = Callable[[dict[str, np.ndarray], np.random.Generator], dict[str, object]]
# How the team reward comes from the agents' rewards; an agent's name is a rule too (that agent's reward).
TEAM_REWARDS = ("equal", "sum", "mean")


def episode_seeds(seed: int, count: int) -> list[int]:
    """Independent, reproducible per-episode seeds derived from one recipe seed."""
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(count)]


def has_state(env: ParallelEnv) -> bool:
    """Whether `env` offers a global state: a ``state_space`` and a ``state()`` of its own.

    Decided without calling ``state()``, which many environments refuse before ``reset()`` (PettingZoo's own under
    ``OrderEnforcing``: multiwalker, pursuit, pistonball, cooperative_pong; SMAX).
    """
    return getattr(env, "state_space", None) is not None and type(env).state is not ParallelEnv.state


def check_team_reward(rule: str | None, agents: list[str]) -> str:
    """`rule` ("equal" where None) if it is one of `TEAM_REWARDS` or an agent's name, else a ValueError naming the choices."""
    rule = "equal" if rule is None else rule
    if rule not in TEAM_REWARDS and rule not in agents:
        raise ValueError(f"team reward {rule!r} is neither one of {', '.join(TEAM_REWARDS)} nor an agent ({', '.join(agents)})")
    return rule


def team_reward(rewards: dict[str, Any], agents: list[str], rule: str, where: str) -> float:
    """The team reward of one step's `rewards` by `rule` (see `TEAM_REWARDS`); "equal" refuses rewards that differ."""
    values = [float(rewards[a]) for a in agents]
    if rule == "equal":
        if any(v != values[0] for v in values):
            given = ", ".join(f"{a} {v:g}" for a, v in zip(agents, values, strict=True))
            raise ValueError(
                f"the agents' rewards differ {where} ({given}); say how they make the team reward: team_reward='sum', 'mean' "
                "or an agent's name (CLI: --team-reward sum|mean|AGENT); every agent's own reward is kept in the dataset too"
            )
        return values[0]
    if rule == "sum":
        return float(np.sum(values))
    if rule == "mean":
        return float(np.mean(values))
    return float(rewards[rule])


def joint_state_space(env: ParallelEnv) -> spaces.Space:
    """The environment's state space, or, without one, the space of the agents' flattened observations side by side."""
    if has_state(env):
        return env.state_space
    parts = [spaces.flatten_space(env.observation_space(a)) for a in env.possible_agents]
    return spaces.Box(np.concatenate([p.low for p in parts]), np.concatenate([p.high for p in parts]), dtype=np.float64)


class DataCollector(BaseParallelWrapper):
    """Records every episode stepped through it; `episodes` holds the finished ones.

    ``behavior`` labels each agent's part of the joint action (e.g.
    ``{"agent_0": "medium", "agent_1": "expert"}``) for the episodes that start
    after it is set. Without a global state in the environment, the state is
    the agents' flattened observations side by side. Every agent must act at
    every step until the episode ends for all (the datasets hold joint
    transitions); an environment whose agents leave one by one is refused.

    Where every agent's ``reset()`` infos hold an ``"action_mask"`` (Discrete
    actions only), the masks are recorded as bools at every observation,
    the final one included, and every step must report them and take only
    available actions (checked here, so a recording never ends in a dataset
    that fails to load).

    ``team_reward``: the rule that makes the team reward (see the module
    docstring); with any rule but "equal" each agent's reward is kept too.
    An environment that cannot report its state once an episode has
    terminated (stock multiwalker: its fallen walkers are gone) records the
    state before the last step as the final one; a terminal state is never
    bootstrapped from.
    """

    def __init__(self, env: ParallelEnv, behavior: dict[str, str] | str = "unlabelled", team_reward: str | None = None):
        super().__init__(env)
        self.behavior = behavior
        self.team_reward = check_team_reward(team_reward, list(env.possible_agents))
        self.episodes: list[Episode] = []
        self._with_state = has_state(env)
        self._open: dict[str, Any] | None = None

    def _state(self, observations: dict[str, Any], terminated: bool = False) -> np.ndarray:
        if self._with_state:
            try:
                return np.asarray(self.env.state())
            except Exception:  # whatever an environment raises once its episode is over (multiwalker: AttributeError)
                if not terminated or self._open is None:
                    raise
                return self._open["states"][-1]
        flat = [spaces.flatten(self.env.observation_space(a), observations[a]) for a in self.env.possible_agents]
        return np.concatenate(flat).astype(np.float64)

    def _masks(self, infos: dict[str, Any], when: str) -> dict[str, np.ndarray]:
        """Each agent's ``infos[agent]["action_mask"]`` as bools, checked against its Discrete action space."""
        masks = {}
        for agent in self.env.possible_agents:
            info = infos.get(agent) or {}
            if "action_mask" not in info:
                raise ValueError(
                    f"{agent} reports no infos['action_mask'] {when}, though the episode started with masks; "
                    "an environment with action masks must report them for every agent after every reset and step"
                )
            space, mask = self.env.action_space(agent), np.asarray(info["action_mask"])
            if not isinstance(space, spaces.Discrete) or mask.shape != (space.n,):
                raise ValueError(
                    f"{agent}'s action mask has shape {mask.shape} {when}; masks are recorded for Discrete action spaces only, "
                    f"one entry per action (its space is {space})"
                )
            masks[agent] = mask.astype(bool)
        return masks

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        agents = list(self.env.possible_agents)
        labels = self.behavior if isinstance(self.behavior, dict) else {a: self.behavior for a in agents}
        missing = [a for a in agents if a not in labels]
        if missing:
            raise ValueError(f"behavior labels are missing for {missing}")
        self._open = {
            "seed": seed,
            "behavior": {a: str(labels[a]) for a in agents},
            "observations": {a: [observations[a]] for a in agents},
            "actions": {a: [] for a in agents},
            "states": [self._state(observations)],
            "rewards": [],
            "terminations": [],
            "truncations": [],
            "success": [],
            **({} if self.team_reward == "equal" else {"agent_rewards": {a: [] for a in agents}}),
        }
        if any("action_mask" in (infos.get(a) or {}) for a in agents):
            masks = self._masks(infos, "after reset()")
            self._open["action_masks"] = {a: [masks[a]] for a in agents}
        return observations, infos

    def step(self, actions: dict[str, Any]):
        if self._open is None:
            raise RuntimeError("call reset() before step()")
        record, agents = self._open, list(self.env.possible_agents)
        if "action_masks" in record:
            step = len(record["rewards"])
            for a in agents:
                allowed, index = record["action_masks"][a][-1], int(actions[a]) - self.env.action_space(a).start
                if not 0 <= index < len(allowed) or not allowed[index]:
                    raise ValueError(
                        f"{a}'s action {int(actions[a])} at step {step} is not available by its action mask "
                        f"(available: {np.flatnonzero(allowed).tolist()}); a dataset with masks keeps only available actions"
                    )
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        if self.env.agents and set(self.env.agents) != set(agents):
            gone = sorted(set(agents) - set(self.env.agents))
            raise ValueError(f"agents {gone} left the episode before the others; a multi-agent dataset needs every agent at every step")
        for a in agents:
            record["observations"][a].append(observations[a])
            record["actions"][a].append(actions[a])
        record["states"].append(self._state(observations, terminated=not self.env.agents and any(terminations.values())))
        where = f"at step {len(record['rewards'])} of episode {len(self.episodes)}"
        record["rewards"].append(team_reward(rewards, agents, self.team_reward, where))
        for a in agents if "agent_rewards" in record else ():
            record["agent_rewards"][a].append(float(rewards[a]))
        record["terminations"].append(any(terminations.values()))
        record["truncations"].append(any(truncations.values()) and not any(terminations.values()))
        record["success"] = [info["is_success"] for info in infos.values() if "is_success" in info]
        if "action_masks" in record:
            masks = self._masks(infos, f"after step {len(record['rewards']) - 1}")
            for a in agents:
                record["action_masks"][a].append(masks[a])
        if not self.env.agents:
            self._finish()
        return observations, rewards, terminations, truncations, infos

    def _finish(self) -> None:
        record, self._open = self._open, None
        self.episodes.append(
            Episode(
                index=len(self.episodes),
                seed=record["seed"],
                behavior=record["behavior"],
                observations={a: np.asarray(v) for a, v in record["observations"].items()},
                actions={a: np.asarray(v) for a, v in record["actions"].items()},
                rewards=np.asarray(record["rewards"], dtype=np.float64),
                terminations=np.asarray(record["terminations"], dtype=bool),
                truncations=np.asarray(record["truncations"], dtype=bool),
                states=np.asarray(record["states"]),
                success=bool(any(record["success"])) if record["success"] else None,
                action_masks={a: np.asarray(v, dtype=bool) for a, v in record["action_masks"].items()}
                if "action_masks" in record
                else None,
                agent_rewards={a: np.asarray(v, dtype=np.float64) for a, v in record["agent_rewards"].items()}
                if "agent_rewards" in record
                else None,
            )
        )


def rollout(env: ParallelEnv, policy: JointPolicy, seed: int, behavior: dict[str, str], index: int) -> Episode:
    """One episode; `seed` seeds both the reset and the policy's generator."""
    collector = DataCollector(env, behavior)
    rng = np.random.default_rng(seed)
    observations, _ = collector.reset(seed=seed)
    while env.agents:
        observations, *_ = collector.step(policy(observations, rng))
    return dataclasses.replace(collector.episodes[-1], index=index)


def collect(
    env: ParallelEnv,
    policies: Iterable[tuple[dict[str, str], JointPolicy]],
    seeds: list[int],
    on_episode: Callable[[], None] = lambda: None,
) -> list[Episode]:
    """Roll out one episode per (behavior labels, policy) pair with the given seeds."""
    episodes = []
    for index, ((behavior, policy), seed) in enumerate(zip(policies, seeds, strict=True)):
        episodes.append(rollout(env, policy, seed, behavior, index))
        on_episode()
    return episodes
