"""# Multi-Agent MuJoCo (MaMuJoCo)

| Import | `pettingzoo.make("parallel", "ma_offline_envs/HalfCheetah-2x3-v0")` |
|---|---|
| Actions | Continuous |
| Parallel API | Yes |
| Manual control | No |
| Agents | `agents = ["agent_0", ..., "agent_{n-1}"]`, n set by the partition |
| Agents count | 1 to 10, see [Scenarios and partitions](#scenarios-and-partitions) |
| Action shape | (joints in the agent's part,) |
| Action values | Box(low, high, float32), the task's: [-1, 1]; Humanoids [-0.4, 0.4], Pusher [-2, 2], InvertedPendulum [-3, 3] |
| Observation shape | (size in the table below,) per agent, for `agent_obsk=1` |
| Observation values | Box(-inf, inf, float64) |
| State shape | (the single-agent task's observation size,) |
| State values | Box(-inf, inf, float64) |
| Gymnasium joint-MDP view | `gymnasium.make("ma_offline_envs/HalfCheetah-2x3-Joint-v0")` |

The multi-agent MuJoCo benchmark of Peng et al., "FACMAC: Factored Multi-Agent
Centralised Policy Gradients" (NeurIPS 2021), as used by Ma & Wu, "Learning to
Coordinate from Offline Datasets with Uncoordinated Behavior Policies"
(AAMAS 2023) on HalfCheetah 2x3, Hopper 3x1 and Walker2d 2x3. A Gymnasium
MuJoCo v5 robot has its joints split among agents: each agent applies the
torques of its own joints, and the team shares the robot's reward.

This environment is Gymnasium-Robotics' MaMuJoCo
(`gymnasium_robotics.mamujoco_v1.parallel_env(scenario, agent_conf)`), not a
re-implementation: every call is forwarded to it, so dynamics, observations and
rewards are the library's. It adds a `state_space`, `default_action(agent)`,
the `max_cycles` step limit, registered IDs for every partition the library
defines, and `action_indices`, the map from agents to single-agent actions.

### Observations
An agent observes the positions and velocities (`qpos`, `qvel`) of its own
joints, plus the scenario's extra local categories (Ant: contact forces;
Humanoid: body inertia, velocities, actuator and contact forces; Reacher: the
fingertip-to-target vector), then the positions of the joints at most
`agent_obsk` hops away in the robot's joint graph, then the global items every
agent sees (the torso's or root's position and velocity). Sizes per agent are in
the table below; `local_categories` and `global_categories` change them (see
Arguments).

The global state, `state()`, is `mamujoco_v1`'s own: the observation of the
single-agent Gymnasium task `{scenario}-v5` (for HalfCheetah 17 values,
`qpos[1:]` then `qvel`; the root's x position is left out, as in Gymnasium).
`state_space` is that task's observation space (`mamujoco_v1` offers `state()`
but no `state_space`). `map_global_state_to_local_observations(state)` and
`map_local_observations_to_global_state(observations)` convert between the two,
forwarded to gymnasium-robotics. They do not work for Reacher and Pusher (their
tasks have no `observation_structure`), nor back from observations for
ManySegmentSwimmer (the observations leave part of the state out); for
ManySegmentAnt the state-to-observation map puts wrong state entries into some of
`agent_1`'s observation, and the reverse fails its own assertion.
In Walker2d the state and the observations disagree once a joint moves faster
than 10: Gymnasium clips the velocities in the state to [-10, 10], while
gymnasium-robotics' Walker2d observations carry them unclipped (it clips them
for Hopper only).

Pusher's observation layout is fixed here: in gymnasium-robotics 1.4.2, three
Pusher joints share the label `"r_wrist_roll_joint"`, and the order of two of
`agent_0`'s joints in its observation changes at random from one instance to the
next; this environment orders such joints by action index.

### Actions
Each agent's action holds the torques of its part's joints in the order of
gymnasium-robotics' partition, which is neither contiguous nor in single-agent
order in general: in Walker2d 2x3 `agent_0` acts on the single-agent indices
`[2, 1, 0]`; in Ant 2x4 `agent_1` acts on `[6, 7, 0, 1]`. `action_indices(scenario,
partition)` gives each agent's indices into the single-agent action vector, read
from gymnasium-robotics' `map_global_action_to_local_actions`, so that
`{a: global_action[..., idx] for a, idx in action_indices(...).items()}` splits a
single-agent policy's (batch of) actions among the agents. The methods
`map_global_action_to_local_actions` and `map_local_actions_to_global_action`
convert one action either way.

Actions are checked before they reach MuJoCo: each must be an array of the
agent's joints (exact shape), finite and within the bounds, else `ValueError`
names the agent and its space (gymnasium-robotics would clip or silently use
part of it, and NaN fails deep in MuJoCo). The AEC `env()` clips out-of-bound
actions first, as PettingZoo's continuous environments do. Stepping after the
episode ended raises `RuntimeError`.

`default_action(agent)` returns a zero vector of the agent's action space (its
joints at rest): the action counterfactual methods substitute for an agent to
measure its contribution.

### Rewards
A shared team reward, identical for all agents: the single-agent task's reward
(forward progress minus control cost, plus a healthy bonus where the task has one).
`infos[agent]` is the task's info dict (reward terms, positions): one dict object
shared by all agents, as gymnasium-robotics returns it.

### Episode end
Terminated when the single-agent task terminates (Hopper, Walker2d, Ant,
Humanoid and the pendulums fall; HalfCheetah, Swimmer, Reacher, Pusher,
HumanoidStandup and the ManySegment robots never terminate).
Truncated after `max_cycles` steps, by default the Gymnasium task's own limit
(1000; Reacher 50, Pusher 100). All agents end together.

### Arguments
```python
parallel_env(scenario, partition, agent_obsk=1, max_cycles=None,
             render_mode=None, **kwargs)
```
`scenario`: the robot, e.g. `"HalfCheetah"`. `partition`: how its joints are
split, e.g. `"2x3"` (2 agents of 3 joints); see the table below. The
ManySegment scenarios take any `"{agents}x{segments per agent}"`.
`agent_obsk`: how many hops of neighboring joints an agent observes (0: only
its own), gymnasium-robotics' default 1. `max_cycles`: the step limit, `None` for
the task's own. `render_mode`: `"human"` (a window), `"rgb_array"` or
`"depth_array"`, as Gymnasium MuJoCo; on a machine without a display offscreen
modes render through EGL unless `MUJOCO_GL` says otherwise (Gymnasium's own
fallback fails there). `kwargs` go to `mamujoco_v1.parallel_env`:
`local_categories`, `global_categories`, and the Gymnasium task's arguments
(e.g. `ctrl_cost_weight`; ones that change the single-agent observation break
gymnasium-robotics' observation mapping). Invalid arguments raise `ValueError`.

### Scenarios and partitions
IDs are `ma_offline_envs/{scenario}-{partition}-v0`. Sizes are per agent, for
`agent_obsk=1`.

| Scenario | Partition | gymnasium-robotics `agent_conf` | Agents | Action sizes | Observation sizes | State size |
|---|---|---|---|---|---|---|
| HalfCheetah | 2x3 | `"2x3"` | 2 | 3, 3 | 12, 12 | 17 |
| HalfCheetah | 6x1 | `"6x1"` | 6 | 1 each | 9, 9, 8, 9, 9, 8 | 17 |
| Hopper | 3x1 | `"3x1"` | 3 | 1 each | 8, 9, 8 | 11 |
| Walker2d | 2x3 | `"2x3"` | 2 | 3, 3 | 12, 12 | 17 |
| Ant | 2x4 | `"2x4"` | 2 | 4, 4 | 63, 63 | 105 |
| Ant | 2x4d | `"2x4d"` | 2 | 4, 4 | 63, 63 | 105 |
| Ant | 4x2 | `"4x2"` | 4 | 2 each | 42 each | 105 |
| Swimmer | 2x1 | `"2x1"` | 2 | 1, 1 | 6, 6 | 8 |
| Reacher | 2x1 | `"2x1"` | 2 | 1, 1 | 7, 10 | 10 |
| Pusher | 3p | `"3p"` | 3 | 3, 1, 3 | 16, 13, 16 | 23 |
| Humanoid | 9-8 | `"9\\|8"` | 2 | 9, 8 | 242, 170 | 348 |
| HumanoidStandup | 9-8 | `"9\\|8"` | 2 | 9, 8 | 242, 170 | 348 |
| InvertedPendulum | 1x1 | `None` | 1 | 1 | 4 | 4 |
| InvertedDoublePendulum | 1x1 | `None` | 1 | 1 | 9 | 9 |
| ManySegmentSwimmer | 10x2 | `"10x2"` | 10 | 2 each | 5, 6 x 8, 5 | 44 |
| ManySegmentAnt | 2x3 | `"2x3"` | 2 | 12, 12 | 165, 167 | 311 |

Names that PettingZoo's ID syntax rejects are mapped: the Humanoids' `"9|8"`
(upper | lower body) is `"9-8"`, and the pendulums, which gymnasium-robotics
offers only unpartitioned (`agent_conf=None`: one agent, full observation), are
`"1x1"`. `parallel_env` accepts gymnasium-robotics' spelling `"9|8"` too. The
ManySegment sizes registered are FACMAC's; gymnasium-robotics writes their robot's
XML into its own package folder and deletes it once loaded, so building one
needs that folder writable, and processes building the same size at the same
moment can trip over each other's file.

Ant 4x1 and 8x1 are not gymnasium-robotics partitions (its documentation builds
8x1 as a custom `agent_factorization`), so they are not offered.

CoupledHalfCheetah (`"1p1"`) is not offered: gymnasium-robotics 1.4.2 reads
MuJoCo's tendon Jacobian `data.ten_J` as a dense (tendons, dofs) matrix, but
MuJoCo 4 stores it sparse, and the environment fails to build (`IndexError`).

### Version history
* v0: initial release, wrapping gymnasium-robotics 1.4's `mamujoco_v1`
  (Gymnasium MuJoCo v5 tasks).
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import re
import sys
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from ma_offline_envs.envs import ActionChecker
from ma_offline_envs.variants import MAMUJOCO_PARTITIONS

# Our partition name -> gymnasium-robotics' agent_conf (kept in `ma_offline_envs.variants`, which imports nothing,
# so that the registration at `import ma_offline_envs` needs none of this module's imports).
PARTITIONS = MAMUJOCO_PARTITIONS
# Scenarios whose robot is built to the partition's size: any "{agents}x{segments per agent}".
SIZED_SCENARIOS = ("ManySegmentSwimmer", "ManySegmentAnt")
_SIZE = re.compile(r"([1-9]\d*)x([1-9]\d*)")
# Arguments of mamujoco_v1.parallel_env that would replace the partition this environment is named after.
_REJECTED_KWARGS = ("agent_factorization", "gym_env", "agent_conf")


def agent_conf(scenario: str, partition: str) -> str | None:
    """gymnasium-robotics' `agent_conf` for our partition name; `ValueError` lists the valid ones."""
    if scenario not in PARTITIONS:
        raise ValueError(f"unknown scenario {scenario!r}; scenarios are {list(PARTITIONS)}")
    table = PARTITIONS[scenario]
    if partition in table:
        return table[partition]
    if partition is not None and partition in table.values():  # gymnasium-robotics' own spelling, e.g. "9|8"
        return partition
    if scenario in SIZED_SCENARIOS and isinstance(partition, str) and _SIZE.fullmatch(partition):
        return partition
    sized = " or any '{agents}x{segments per agent}'" if scenario in SIZED_SCENARIOS else ""
    raise ValueError(f"unknown partition {partition!r} of {scenario}; partitions are {list(table)}{sized}")


# MuJoCo warnings about the library's robot files that a user can do nothing about.
_LIBRARY_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)
# gymnasium-robotics prints this at import; it concerns its Adroit environments, which this package does not use.
_ADROIT_NOTICE = "AdroitHandRelocateDense-v1"


@contextlib.contextmanager
def _quiet_mujoco() -> Iterator[None]:
    """Build gymnasium-robotics' environment without its notices on stderr or MuJoCo's MUJOCO_LOG.TXT in the working folder.

    MuJoCo warnings go through a handler for the block: the library's own known
    ones are dropped, any other becomes a Python `RuntimeWarning` (MuJoCo's
    default handler prints it and appends it to MUJOCO_LOG.TXT). What
    gymnasium-robotics prints at import, other than its Adroit notice, is
    passed on to stderr.
    """
    import mujoco

    def forward(message: str) -> None:
        if not message.startswith(_LIBRARY_WARNINGS):
            warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)

    previous = mujoco.get_mju_user_warning()
    printed = io.StringIO()
    mujoco.set_mju_user_warning(forward)
    try:
        with contextlib.redirect_stderr(printed):
            import gymnasium_robotics  # noqa: F401  (its import prints the notice, once per process)
        yield
    finally:
        mujoco.set_mju_user_warning(previous)
        passed_on = [line for line in printed.getvalue().splitlines(keepends=True) if _ADROIT_NOTICE not in line]
        sys.stderr.write("".join(passed_on))


def human_render_available() -> bool:
    """Whether "human" can open a window here: on Linux it needs a display (without one GLFW aborts the process)."""
    return sys.platform != "linux" or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class MaMuJoCoEnv(ParallelEnv):
    """Gymnasium-Robotics' MaMuJoCo with a state space, default actions and a step limit."""

    metadata = {
        "name": "mamujoco_v0",
        "render_modes": ["human", "rgb_array", "depth_array"],
        "is_parallelizable": True,
        "has_manual_policy": False,
    }

    def __init__(
        self,
        scenario: str,
        partition: str,
        agent_obsk: int = 1,
        max_cycles: int | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        conf = agent_conf(scenario, partition)
        if isinstance(agent_obsk, bool) or not isinstance(agent_obsk, (int, np.integer)) or agent_obsk < 0:
            raise ValueError(f"agent_obsk must be a non-negative integer, got {agent_obsk!r}")
        if max_cycles is not None and (isinstance(max_cycles, bool) or not isinstance(max_cycles, (int, np.integer)) or max_cycles < 1):
            raise ValueError(f"max_cycles must be a positive integer or None, got {max_cycles!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        rejected = [k for k in (*_REJECTED_KWARGS, "max_episode_steps") if k in kwargs]
        if rejected:
            raise ValueError(f"{rejected} are not arguments of this environment: pick a partition, and set the step limit with max_cycles")
        if max_cycles is not None:
            kwargs["max_episode_steps"] = int(max_cycles)  # gymnasium.make's TimeLimit, the library's own truncation
        if render_mode == "human" and not human_render_available():
            raise ValueError("render_mode='human' opens a window and this machine has no display; use 'rgb_array'")
        if render_mode in ("rgb_array", "depth_array") and not human_render_available():
            os.environ.setdefault("MUJOCO_GL", "egl")

        with _quiet_mujoco():
            # Imported here: gymnasium_robotics loads all of its environments (~0.1 s), which `import ma_offline_envs` must not pay.
            from gymnasium_robotics import mamujoco_v1

            self.mamujoco_env = mamujoco_v1.parallel_env(scenario, conf, agent_obsk=int(agent_obsk), render_mode=render_mode, **kwargs)
        if conf is not None:
            # gymnasium-robotics orders the joints an agent observes by label, and gives three Pusher joints the same label
            # ("r_wrist_roll_joint"): their order then follows set iteration (memory addresses) and changes from one instance
            # to the next. Breaking ties by action index fixes the layout; with distinct labels nothing moves. (Pusher has no
            # observation_structure, so no state <-> observation map was built from the old order.)
            for k_dict in self.mamujoco_env.k_dicts:
                for nodes in k_dict.values():
                    nodes.sort(key=lambda node: (node.label, -1 if node.act_ids is None else node.act_ids))
        single = self.mamujoco_env.single_agent_env
        self.scenario = scenario
        # Our name for the partition, also when it came in gymnasium-robotics' spelling ("9|8" is "9-8").
        self.partition = next((name for name, c in PARTITIONS[scenario].items() if c == conf), partition)
        self.agent_obsk = int(agent_obsk)
        self.max_cycles = single.spec.max_episode_steps
        self.render_mode = render_mode
        # The modes that work here: Gymnasium's checker opens each one the metadata lists, and "human" needs a display.
        modes = [m for m in self.metadata["render_modes"] if m != "human" or human_render_available()]
        self.metadata = {**self.metadata, "render_fps": single.metadata["render_fps"], "render_modes": modes}

        self.possible_agents = list(self.mamujoco_env.possible_agents)
        self.agents: list[str] = []
        self.observation_spaces = dict(self.mamujoco_env.observation_spaces)
        self.action_spaces = dict(self.mamujoco_env.action_spaces)
        self._action_checker = ActionChecker(self.action_spaces)
        self.state_space = single.observation_space

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def default_action(self, agent: str) -> np.ndarray:
        """Zero torques: the agent's joints at rest."""
        if agent not in self.action_spaces:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        space = self.action_spaces[agent]
        return np.zeros(space.shape, dtype=space.dtype)

    def state(self) -> np.ndarray:
        return self.mamujoco_env.state()

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.mamujoco_env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return observations, infos

    def step(self, actions: dict[str, np.ndarray]):
        self._action_checker.check(actions, self.agents)
        observations, rewards, terminations, truncations, infos = self.mamujoco_env.step(actions)
        if not self.mamujoco_env.agents:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        return self.mamujoco_env.render()

    def close(self) -> None:
        self.mamujoco_env.close()

    def action_indices(self) -> dict[str, np.ndarray]:
        """Each agent's indices into the single-agent action vector, read from gymnasium-robotics' own mapping."""
        size = self.mamujoco_env.single_agent_env.action_space.shape[0]
        local = self.mamujoco_env.map_global_action_to_local_actions(np.arange(size))
        return {agent: np.asarray(local[agent], dtype=np.intp) for agent in self.possible_agents}

    def map_global_action_to_local_actions(self, action: np.ndarray) -> dict[str, np.ndarray]:
        """Split a single-agent action among the agents (gymnasium-robotics' function)."""
        return self.mamujoco_env.map_global_action_to_local_actions(action)

    def map_local_actions_to_global_action(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        """The single-agent action the agents' actions make up (gymnasium-robotics' function)."""
        return self.mamujoco_env.map_local_actions_to_global_action(actions)

    def map_global_state_to_local_observations(self, state: np.ndarray) -> dict[str, np.ndarray]:
        """The agents' observations contained in a global state (gymnasium-robotics' function)."""
        return self.mamujoco_env.map_global_state_to_local_observations(state)

    def map_local_observations_to_global_state(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        """The global state the agents' observations cover together (gymnasium-robotics' function)."""
        return self.mamujoco_env.map_local_observations_to_global_state(observations)


@functools.cache
def _action_indices(scenario: str, partition: str) -> tuple[tuple[str, tuple[int, ...]], ...]:
    env = MaMuJoCoEnv(scenario, partition)
    try:
        return tuple((agent, tuple(int(i) for i in idx)) for agent, idx in env.action_indices().items())
    finally:
        env.close()


def action_indices(scenario: str, partition: str) -> dict[str, np.ndarray]:
    """Each agent's indices into the single-agent action vector of `scenario`.

    Datasets built from a single-agent policy split its action with these
    (``action[..., idx]``): agents' joints are neither contiguous nor in
    single-agent order in general, so a slice like ``action[i * d:(i + 1) * d]``
    gives agents the wrong joints.
    """
    return {agent: np.array(idx, dtype=np.intp) for agent, idx in _action_indices(scenario, partition)}


def parallel_env(scenario: str, partition: str, **kwargs: Any) -> MaMuJoCoEnv:
    """The environment with PettingZoo's parallel API."""
    return MaMuJoCoEnv(scenario, partition, **kwargs)


def raw_env(scenario: str, partition: str, **kwargs: Any):
    """The AEC version without input checks."""
    return parallel_to_aec_wrapper(parallel_env(scenario, partition, **kwargs))


def env(scenario: str, partition: str, **kwargs: Any):
    """The AEC version, wrapped as PettingZoo's own continuous environments are."""
    aec = raw_env(scenario, partition, **kwargs)
    aec = wrappers.ClipOutOfBoundsWrapper(aec)
    return wrappers.OrderEnforcingWrapper(aec)
