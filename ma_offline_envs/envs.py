"""Environment helpers shared by every environment of the package."""

from __future__ import annotations

import functools
import json
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.wrappers import BaseWrapper

from ma_offline_envs.trust import (  # noqa: F401 - re-exported: their old home
    TRUSTED_MODULES_VARIABLE,
    UntrustedEnvironmentError,
    check_trusted,
    trust_modules,
    trusted_modules,
)


def make_parallel_env(env_id: str, **kwargs: Any) -> Any:
    """A PettingZoo parallel environment from its registry ID or from a trusted ``"module:callable"`` entry point.

    Datasets record one of the two (with the keyword arguments) so that they
    can rebuild the environment they were recorded in, ours or a third party's.
    A dataset's metadata is not proof of anything (its manifest is an unkeyed
    sha256 anyone can recompute), so an entry point is called only where its
    module is trusted (`trusted_modules`; docs/security.md).
    """
    import importlib

    import pettingzoo

    if not isinstance(env_id, str):
        raise ValueError(f"an environment ID must be a string, got {env_id!r}")
    if env_id in pettingzoo.parallel_registry:
        factory = functools.partial(pettingzoo.make, "parallel", env_id)
    else:
        module, attr = check_trusted(env_id)
        try:
            factory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"cannot import the environment entry point {env_id!r}: {err}") from None
    try:
        return factory(**kwargs)
    except TypeError as err:  # an argument the environment does not take (--env-kwarg nosuch=1)
        raise ValueError(f"cannot make {env_id} with the arguments {kwargs}: {err}") from None


def parse_env_kwargs(pairs: list[str]) -> dict:
    """The CLI's --env-kwarg KEY=VALUE strings as keyword arguments; VALUE is JSON where it parses (7, [0, 1], true), else the string."""
    kwargs = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"--env-kwarg takes KEY=VALUE, got {pair!r}")
        try:
            kwargs[key] = json.loads(value)
        except json.JSONDecodeError:
            kwargs[key] = value
    return kwargs


def default_action(env: Any, agent: str) -> Any:
    """The action `agent` takes when it "does nothing" in `env`.

    Counterfactual methods replace an agent's action by this one to measure its
    contribution. Environments of this package define ``default_action(agent)``
    ("stay" in the grid world); for other environments a zero vector of a `Box`
    action space is the convention (MuJoCo joints at rest).
    """
    inner = getattr(env, "unwrapped", env)
    for candidate in (env, inner, getattr(inner, "parallel_env", None)):
        method = getattr(candidate, "default_action", None)
        if callable(method):
            return method(agent)
    space = env.action_space(agent) if callable(env.action_space) else env.action_space[agent]
    if isinstance(space, spaces.Box):
        return np.zeros(space.shape, dtype=space.dtype)
    raise ValueError(f"{type(inner).__name__} defines no default_action and its action space {space} has no zero convention")


class ActionChecker:
    """Validates a parallel step's actions the way Gymnasium's spaces define them, with errors that name the agent.

    Discrete: a Python or NumPy integer (not a bool, float or string) in the
    space. Box: a number array of the space's exact shape, every entry finite
    and within the bounds. Fast enough to stay on (about a microsecond for a
    two-agent step): the bounds are compared as Python floats, which for a few
    joints beats NumPy's per-call overhead.
    """

    def __init__(self, action_spaces: dict[str, spaces.Space]):
        self.action_spaces = dict(action_spaces)
        self._all_agents = set(self.action_spaces)
        self._bounds = {
            agent: (space.shape, tuple(zip(space.low.reshape(-1).tolist(), space.high.reshape(-1).tolist(), strict=True)))
            for agent, space in self.action_spaces.items()
            if isinstance(space, spaces.Box)
        }

    def check(self, actions: Any, acting: list[str]) -> None:
        """Raise `RuntimeError` after the episode ended, `ValueError` for a missing, extra or invalid action."""
        if not acting:
            raise RuntimeError("step() called after the episode ended (every agent is done); call reset() first")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict from agent to action, got {type(actions).__name__}")
        if actions.keys() != (self._all_agents if len(acting) == len(self._all_agents) else set(acting)):
            missing = [a for a in acting if a not in actions]
            extra = [a for a in actions if a not in acting]
            raise ValueError(f"actions are needed for exactly the acting agents {acting}; missing {missing}, not acting {extra}")
        for agent, action in actions.items():
            self.check_action(agent, action)

    def check_action(self, agent: str, action: Any) -> None:
        """Raise `ValueError`, naming `agent`, if `action` is not a valid action of its space."""
        bounds = self._bounds.get(agent)
        if bounds is None:
            self._check_discrete(agent, action)
            return
        values = action if type(action) is np.ndarray else np.asarray(action)
        if values.shape != bounds[0] or values.dtype.kind not in "fiu":
            raise ValueError(
                f"{agent}'s action has shape {values.shape} and dtype {values.dtype}; its action space "
                f"{self.action_spaces[agent]} needs numbers of shape {bounds[0]}"
            )
        for value, (low, high) in zip(values.ravel().tolist(), bounds[1], strict=True):
            if not low <= value <= high:  # NaN fails too
                raise ValueError(
                    f"{agent}'s action {values.tolist()} is not finite or lies outside its action space {self.action_spaces[agent]}"
                )

    def _check_discrete(self, agent: str, action: Any) -> None:
        space = self.action_spaces[agent]
        is_integer = isinstance(action, (int, np.integer)) or (
            isinstance(action, np.ndarray) and action.shape == () and action.dtype.kind in "iu"
        )
        if isinstance(action, (bool, np.bool_)) or not is_integer:
            raise ValueError(f"{agent}'s action {action!r} ({type(action).__name__}) is not an integer of its action space {space}")
        if not space.contains(action):
            raise ValueError(f"{agent}'s action {action!r} lies outside its action space {space}")


class CheckedActionsWrapper(BaseWrapper):
    """The AEC view's action check, with `ActionChecker`'s errors: a `ValueError` that names the agent.

    It replaces PettingZoo's `AssertOutOfBoundsWrapper`, whose bare ``assert`` ``python -O`` removes. A done
    agent steps with None, as PettingZoo's AEC API has it.
    """

    def __init__(self, env: Any):
        super().__init__(env)
        self._checker = ActionChecker({agent: env.action_space(agent) for agent in env.possible_agents})

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        done = self.terminations.get(agent, False) or self.truncations.get(agent, False)
        if not (action is None and done):
            self._checker.check_action(agent, action)
        super().step(action)
