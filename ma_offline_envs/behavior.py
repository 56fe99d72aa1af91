"""The behavior policies of the multi-agent MuJoCo datasets, run with torch alone.

Each shipped policy is the actor of an sbx SAC run on the single-agent v5 task
(``datasets/behavior/``), exported to safetensors in torch layout: ReLU hidden
layers, then a mean head; the deterministic action is ``tanh(mean(x))``. The
export has no log-std head, so the *behavior* policy of every task and level is
that deterministic action plus Gaussian noise of standard deviation
`ACTION_NOISE_STD`, clipped to the action bounds: one rule for all datasets.

The network runs in float64 and the action is rounded to float32 at the end,
so a state's action does not depend on the other rows of the batch (float32
matrix products on CPUs differ in the last bits with the batch size), and an
episode can be regenerated from its seed alone however episodes were batched.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy is imported where it computes: the dataset recipes read this module's names at `ma-offline list`
    import numpy as np

POLICY_DIR = Path(__file__).resolve().parent / "policies"
ACTION_NOISE_STD = 0.1  # std of the Gaussian noise added to the deterministic actor, before clipping to the bounds
LEVELS = ("medium", "expert")
RANDOM = "uniform-random"  # the behavior label of uniformly random actions
# Our task name (dataset IDs, policy files) -> the single-agent Gymnasium task SAC was trained on.
TASKS = {"halfcheetah": "HalfCheetah-v5", "hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "ant": "Ant-v5"}


def policy_name(task: str, level: str) -> str:
    """The shipped files' stem, e.g. ``halfcheetah-expert``."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; tasks with behavior policies are {list(TASKS)}")
    if level not in (*LEVELS, RANDOM):
        raise ValueError(f"unknown behavior level {level!r}; levels are {[*LEVELS, RANDOM]}")
    return f"{task}-{'random' if level == RANDOM else level}"


def policy_card(task: str, level: str) -> dict[str, Any]:
    """The JSON card shipped next to a policy (for `RANDOM`, the card of uniform actions)."""
    path = POLICY_DIR / f"{policy_name(task, level)}.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"no behavior-policy card {path}: the {TASKS[task]} policies are not shipped yet "
            "(train them with datasets/behavior/train_all.sh, then run datasets/behavior/select_policies.py)"
        )
    return json.loads(path.read_text())


@dataclass(frozen=True)
class BehaviorPolicy:
    """A deterministic MLP actor plus the behavior noise rule."""

    name: str
    layers: tuple[tuple[Any, Any], ...]  # (weight (out x in), bias) float64 tensors; the last one is the mean head
    action_low: np.ndarray
    action_high: np.ndarray

    @property
    def action_dim(self) -> int:
        return int(self.layers[-1][0].shape[0])

    @property
    def observation_dim(self) -> int:
        return int(self.layers[0][0].shape[1])

    def mean_action(self, states: np.ndarray) -> np.ndarray:
        """tanh(mean(states)) in float64, shape (batch, action_dim); `states` is (batch, observation_dim)."""
        import numpy as np
        import torch

        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != self.observation_dim:
            raise ValueError(f"{self.name} takes states of shape (batch, {self.observation_dim}), got {states.shape}")
        with torch.inference_mode():
            x = torch.from_numpy(states)
            for weight, bias in self.layers[:-1]:
                x = torch.relu(torch.nn.functional.linear(x, weight, bias))
            weight, bias = self.layers[-1]
            return torch.tanh(torch.nn.functional.linear(x, weight, bias)).numpy()

    def act(
        self, states: np.ndarray, rng: np.random.Generator | Sequence[np.random.Generator], noise_std: float = ACTION_NOISE_STD
    ) -> np.ndarray:
        """Behavior actions (float32) for a batch of states: the mean action plus clipped Gaussian noise.

        `rng` is one generator for the whole batch, or one per row (each
        episode its own stream, as the dataset recipes use it).
        """
        return add_action_noise(self.mean_action(states), rng, self.action_low, self.action_high, noise_std)


def add_action_noise(
    mean: np.ndarray,
    rng: np.random.Generator | Sequence[np.random.Generator],
    low: np.ndarray,
    high: np.ndarray,
    noise_std: float = ACTION_NOISE_STD,
) -> np.ndarray:
    """clip(mean + noise_std * N(0, 1), low, high) as float32; one generator per row or one for all rows."""
    import numpy as np

    if noise_std < 0:
        raise ValueError(f"noise_std must be non-negative, got {noise_std}")
    if noise_std == 0:
        return np.clip(mean, low, high).astype(np.float32)
    if isinstance(rng, np.random.Generator):
        noise = rng.standard_normal(mean.shape)
    else:
        if len(rng) != len(mean):
            raise ValueError(f"one generator per row is needed: {len(rng)} generators for {len(mean)} rows")
        noise = np.stack([g.standard_normal(mean.shape[1:]) for g in rng]) if len(rng) else np.zeros(mean.shape)
    return np.clip(mean + noise_std * noise, low, high).astype(np.float32)


def load_policy_file(path: str | Path, action_low: np.ndarray, action_high: np.ndarray, name: str | None = None) -> BehaviorPolicy:
    """An exported actor (``hidden.{i}.weight/bias``, ``mean.weight/bias``) from a safetensors file."""
    import numpy as np
    from safetensors.torch import load_file

    tensors = load_file(str(path))
    layers = []
    i = 0
    while f"hidden.{i}.weight" in tensors:
        layers.append((tensors[f"hidden.{i}.weight"].double(), tensors[f"hidden.{i}.bias"].double()))
        i += 1
    if not layers or "mean.weight" not in tensors:
        raise ValueError(f"{path} is not an exported actor: it needs hidden.0.weight ... and mean.weight, has {sorted(tensors)}")
    layers.append((tensors["mean.weight"].double(), tensors["mean.bias"].double()))
    low, high = np.asarray(action_low, dtype=np.float64), np.asarray(action_high, dtype=np.float64)
    if low.shape != (layers[-1][0].shape[0],):
        raise ValueError(f"{path}: action bounds of shape {low.shape} for an actor with {layers[-1][0].shape[0]} outputs")
    return BehaviorPolicy(name or Path(path).stem, tuple(layers), low, high)


def load_policy(task: str, level: str) -> BehaviorPolicy:
    """A shipped behavior policy, e.g. ``load_policy("halfcheetah", "expert")``."""
    if level not in LEVELS:
        raise ValueError(f"shipped policies have the levels {list(LEVELS)}, got {level!r}")
    policy_card(task, level)  # a clear error where the task's policies are not shipped
    return load_shipped_policy(policy_name(task, level))


def shipped_card(name: str) -> dict[str, Any]:
    """The JSON card of a shipped policy by its files' stem (``hopper-medium``, or a revision such as ``hopper-medium-r1``)."""
    path = POLICY_DIR / f"{name}.json"
    if not path.is_file():
        raise FileNotFoundError(f"no shipped behavior policy {name!r} ({path} is missing)")
    return json.loads(path.read_text())


@cache
def load_shipped_policy(name: str) -> BehaviorPolicy:
    """A shipped policy by its files' stem."""
    card = shipped_card(name)
    return load_policy_file(POLICY_DIR / f"{name}.safetensors", card["action_low"], card["action_high"], card["name"])
