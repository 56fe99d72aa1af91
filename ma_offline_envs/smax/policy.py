"""SMAX behavior policies run with numpy alone: the IPPO actors of ``datasets/behavior/train_ippo_smax.py``.

An exported actor is a parameter-shared ReLU MLP over an ally's observation
followed by the one-hot of its index among the allies; its head gives one logit
per action. The behavior policy samples from the softmax of those logits over
the available actions only (unavailable ones get probability exactly 0), as the
policy was trained. The network runs in float64, so an ally's action does not
depend on the other rows of the batch, and each episode draws from its own
generator: an episode is regenerated from its seed alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

MASKED_LOGIT = -1e9  # the logit of an unavailable action, in training (jax) and here: its probability underflows to 0


@dataclass(frozen=True)
class SMAXPolicy:
    """A shared MLP actor: ``layers`` are (weight (out x in), bias) float64 arrays, the last one the logits head."""

    name: str
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    num_allies: int

    @property
    def num_actions(self) -> int:
        return int(self.layers[-1][0].shape[0])

    @property
    def observation_dim(self) -> int:
        return int(self.layers[0][0].shape[1]) - self.num_allies

    def logits(self, observations: np.ndarray, ally_index: np.ndarray, masks: np.ndarray) -> np.ndarray:
        """Masked logits (float64, (batch, actions)) of allies `ally_index` observing `observations` with `masks` available."""
        observations = np.asarray(observations, dtype=np.float64)
        if observations.ndim != 2 or observations.shape[1] != self.observation_dim:
            raise ValueError(f"{self.name} takes observations of shape (batch, {self.observation_dim}), got {observations.shape}")
        x = np.concatenate([observations, np.eye(self.num_allies)[np.asarray(ally_index)]], axis=1)
        for weight, bias in self.layers[:-1]:
            x = np.maximum(x @ weight.T + bias, 0.0)
        weight, bias = self.layers[-1]
        return np.where(np.asarray(masks, dtype=bool), x @ weight.T + bias, MASKED_LOGIT)

    def probabilities(self, observations: np.ndarray, ally_index: np.ndarray, masks: np.ndarray) -> np.ndarray:
        """The behavior policy's action probabilities (0 for every unavailable action)."""
        logits = self.logits(observations, ally_index, masks)
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def act(self, observations: np.ndarray, ally_index: np.ndarray, masks: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Sampled actions by inverse CDF: row i takes the first action whose cumulative probability exceeds `uniforms[i]`."""
        masks = np.asarray(masks, dtype=bool)
        cdf = np.cumsum(self.probabilities(observations, ally_index, masks), axis=1)
        actions = (cdf <= np.asarray(uniforms)[:, None]).sum(axis=1)
        # rounding can leave cdf[-1] a hair below a uniform near 1: fall back to the last available action
        last = masks.shape[1] - 1 - np.argmax(masks[:, ::-1], axis=1)
        return np.minimum(actions, last).astype(np.int64)


def load_smax_policy(path: str | Path, name: str | None = None) -> SMAXPolicy:
    """An exported actor (``hidden.{i}.weight/bias``, ``logits.weight/bias``, metadata ``num_allies``) from safetensors."""
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open has no __iter__)
        meta = f.metadata() or {}
    layers = []
    i = 0
    while f"hidden.{i}.weight" in tensors:
        layers.append((tensors[f"hidden.{i}.weight"].astype(np.float64), tensors[f"hidden.{i}.bias"].astype(np.float64)))
        i += 1
    if not layers or "logits.weight" not in tensors or "num_allies" not in meta:
        raise ValueError(f"{path} is not an exported SMAX actor: it needs hidden.0.weight ..., logits.weight and num_allies")
    layers.append((tensors["logits.weight"].astype(np.float64), tensors["logits.bias"].astype(np.float64)))
    return SMAXPolicy(name or Path(path).stem, tuple(layers), int(meta["num_allies"]))
