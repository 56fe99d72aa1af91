"""# Cliff Navigation

| Import | `pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0")` |
|---|---|
| Actions | Discrete |
| Parallel API | Yes |
| Manual control | No |
| Agents | `agents = ["agent_0", "agent_1"]` |
| Agents count | 2 |
| Action shape | (1,) per agent |
| Action values | Discrete(3) |
| Observation shape | (2,) per agent; (width + height,) with `observation_encoding="one_hot"` |
| Observation values | MultiDiscrete([width, height]); Box(0, 1, float32) one-hot |
| State shape | (2,) |
| State values | MultiDiscrete([width, height]) |
| Gymnasium joint-MDP view | `gymnasium.make("ma_offline_envs/CliffNav-v0")` |

The grid world of the motivating example (Fig. 1) of Ma & Wu, "Learning to
Coordinate from Offline Datasets with Uncoordinated Behavior Policies"
(AAMAS 2023). One robot stands on a grid of `width` columns and `height` rows,
surrounded by a cliff. It starts in the lower-left cell and must reach the
upper-right cell. The two agents steer the same robot: `agent_0` moves it along
x (columns), `agent_1` along y (rows). Neither can reach the goal alone, and a
move that leaves the grid ends the episode, so the agents must coordinate.

### Observations
Both agents observe the robot's cell `(x, y)`, with `x = 0` the leftmost column
and `y = 0` the bottom row. The global state (`state()`) is the same cell.
When the robot falls off the grid, the final observation is the last cell it
stood on (the episode has terminated; nothing is observed off the grid).

`observation_encoding="one_hot"` gives the same information as a `Box(0, 1,
(width + height,), float32)`: a one-hot of `x` followed by a one-hot of `y`.
Wrappers that take only `Box` or `Discrete` observations (SuperSuit's frame
stacking, normalization, ...) need it. The datasets are recorded with the
default `"cell"` encoding; the global state is always the cell.

### Actions
Each agent picks one of three actions, the same encoding for both:

| Value | Meaning | Move along the agent's axis |
|---|---|---|
| 0 | backward | -1 |
| 1 | stay (the default action) | 0 |
| 2 | forward | +1 |

`default_action(agent)` returns 1 ("stay"): the action counterfactual methods
substitute for an agent to measure its contribution. `ACTION_MEANINGS` names
the actions.

### Rewards
A shared team reward, identical for both agents: +10 on the step that reaches
the goal, -10 on the step that leaves the grid, -1 for every other step.

### Episode end
Terminated when the goal is reached or the robot leaves the grid; truncated
after `max_cycles` steps (30 by default). Stepping after the end raises
`RuntimeError` (call `reset()`); an action that is not an integer of
`Discrete(3)` (a float, a string, a bool), or actions for other agents than
the acting ones, raise `ValueError` naming the agent. Every step's info holds
`"is_success"`: True on the step that reaches the goal.

### Arguments
```python
parallel_env(width=6, height=4, start=(0, 0), goal=None, max_cycles=30,
             observation_encoding="cell", render_mode=None)
```
`width`, `height`: grid size in cells (defaults are the paper's 6 x 4).
`start`: the starting cell `(x, y)`. `goal`: the goal cell, by default the
upper-right cell `(width - 1, height - 1)`. `max_cycles`: the step limit.
`observation_encoding`: `"cell"` (default) or `"one_hot"` (see Observations).
`render_mode`: `"ansi"` (a text picture), `"rgb_array"` (an RGB image of the
grid, cliff, robot and goal) or `"human"` (prints the text picture); without
one, `render()` warns and returns None, as Gymnasium's environments do.
Invalid arguments raise `ValueError`.

### Version history
* v0: initial release, rules as in the paper. Package 0.1.0 added the
  optional `observation_encoding="one_hot"`; the default observations, rules
  and datasets are unchanged.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from ma_offline_envs.cliff_nav.render import render_ansi, render_rgb
from ma_offline_envs.envs import ActionChecker, CheckedActionsWrapper

AGENTS = ("agent_0", "agent_1")
OBSERVATION_ENCODINGS = ("cell", "one_hot")
ACTION_MEANINGS = ("backward", "stay", "forward")
DEFAULT_ACTION = 1
GOAL_REWARD = 10.0
CLIFF_REWARD = -10.0
STEP_REWARD = -1.0


def default_action(agent: str) -> int:
    """The "stay" action: what an agent does when it does not act."""
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; agents are {list(AGENTS)}")
    return DEFAULT_ACTION


def _cell(value: Any, name: str, width: int, height: int) -> tuple[int, int]:
    try:
        x, y = (int(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair of integers (x, y), got {value!r}") from None
    if not (0 <= x < width and 0 <= y < height):
        raise ValueError(f"{name}={value!r} lies outside the {width} x {height} grid")
    return x, y


class CliffNavEnv(ParallelEnv):
    """Two agents steer one robot across a grid surrounded by a cliff."""

    metadata = {
        "name": "cliff_nav_v0",
        "render_modes": ["ansi", "rgb_array", "human"],
        "render_fps": 4,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        width: int = 6,
        height: int = 4,
        start: tuple[int, int] = (0, 0),
        goal: tuple[int, int] | None = None,
        max_cycles: int = 30,
        observation_encoding: str = "cell",
        render_mode: str | None = None,
    ):
        for name, value in (("width", width), ("height", height), ("max_cycles", max_cycles)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if width * height < 2:
            raise ValueError("the grid needs at least two cells (a start and a goal)")
        self.width, self.height, self.max_cycles = int(width), int(height), int(max_cycles)
        self.start = _cell(start, "start", self.width, self.height)
        self.goal = _cell((self.width - 1, self.height - 1) if goal is None else goal, "goal", self.width, self.height)
        if self.start == self.goal:
            raise ValueError(f"start and goal must differ, both are {self.start}")
        if observation_encoding not in OBSERVATION_ENCODINGS:
            raise ValueError(f"observation_encoding must be one of {OBSERVATION_ENCODINGS}, got {observation_encoding!r}")
        self.observation_encoding = observation_encoding
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode

        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        cell_space = spaces.MultiDiscrete([self.width, self.height])
        observed = cell_space if observation_encoding == "cell" else spaces.Box(0.0, 1.0, (self.width + self.height,), np.float32)
        self.observation_spaces = {a: observed for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(len(ACTION_MEANINGS)) for a in self.possible_agents}
        self._action_checker = ActionChecker(self.action_spaces)
        self.state_space = cell_space
        self._position = np.array(self.start, dtype=np.int64)
        self._steps = 0
        self._fell = False
        self.np_random, _ = seeding.np_random(None)

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def default_action(self, agent: str) -> int:
        """The "stay" action, as the module-level `default_action`."""
        return default_action(agent)

    def state(self) -> np.ndarray:
        return self._position.copy()

    def _observations(self) -> dict[str, np.ndarray]:
        if self.observation_encoding == "cell":
            return {a: self._position.copy() for a in self.agents}
        one_hot = np.zeros(self.width + self.height, dtype=np.float32)
        one_hot[[self._position[0], self.width + self._position[1]]] = 1.0
        return {a: one_hot.copy() for a in self.agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        # The dynamics are deterministic; the generator is kept by the book so
        # that wrappers and future versions draw randomness only from here.
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        self.agents = list(self.possible_agents)
        self._position = np.array(self.start, dtype=np.int64)
        self._steps = 0
        self._fell = False
        infos = {a: {} for a in self.agents}
        if self.render_mode == "human":
            self.render()
        return self._observations(), infos

    def step(self, actions: dict[str, int]):
        self._action_checker.check(actions, self.agents)
        move = np.array([int(actions["agent_0"]) - 1, int(actions["agent_1"]) - 1], dtype=np.int64)
        target = self._position + move
        self._steps += 1
        fell = not (0 <= target[0] < self.width and 0 <= target[1] < self.height)
        reached_goal = False
        if fell:
            reward, terminated = CLIFF_REWARD, True
            self._fell = True
        else:
            self._position = target
            reached_goal = tuple(int(v) for v in target) == self.goal
            reward, terminated = (GOAL_REWARD, True) if reached_goal else (STEP_REWARD, False)
        truncated = not terminated and self._steps >= self.max_cycles

        observations = self._observations()
        rewards = {a: reward for a in self.agents}
        terminations = {a: terminated for a in self.agents}
        truncations = {a: truncated for a in self.agents}
        infos = {a: {"is_success": reached_goal} for a in self.agents}
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def render(self) -> str | np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn(
                "You are calling render method without specifying any render mode: create the env with render_mode='ansi' or 'rgb_array'"
            )
            return None
        args = (self.width, self.height, tuple(int(v) for v in self._position), self.start, self.goal, self._fell)
        if self.render_mode == "rgb_array":
            return render_rgb(*args)
        text = render_ansi(*args)
        if self.render_mode == "human":
            print(text, end="\n\n")
            return None
        return text

    def close(self) -> None:
        pass


def parallel_env(**kwargs: Any) -> CliffNavEnv:
    """The environment with PettingZoo's parallel API."""
    return CliffNavEnv(**kwargs)


def raw_env(**kwargs: Any):
    """The AEC version without input checks."""
    return parallel_to_aec_wrapper(parallel_env(**kwargs))


def env(**kwargs: Any):
    """The AEC version, wrapped as PettingZoo's own environments are."""
    aec = raw_env(**kwargs)
    aec = CheckedActionsWrapper(aec)  # a ValueError naming the agent, where PettingZoo asserts
    return wrappers.OrderEnforcingWrapper(aec)
