"""State plumbing for our torch learners: state_dict, load_state_dict, save, load.

A third-party learner need not use this; it only has to offer the same methods
(see `learners.interface`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import warnings
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

import torch

from learners.common.checkpoint import CheckpointError, load_checkpoint, load_modules, save_checkpoint


def pick_device(requested: str) -> torch.device:
    """'auto' -> CUDA when present, else CPU; chosen once at construction."""
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(requested)


OBSERVATIONS = ("own", "state")  # what each agent's networks read: its own o_i, or the global state (the release's CAST-BCQ)


def setup_continuous(learner: Any, spec: Any, seed: int, cfg: Any) -> torch.Generator:
    """What every continuous-action learner sets up first: spec, device, precision, generators, encoders.

    Returns the generator for network initialisation; `learner.generator` (on the
    device, saved in checkpoints) drives the sampling during training. With
    ``cfg.observations == "state"`` every agent's networks read the global state
    instead of its own observation (`network_inputs`, `acting_inputs`), as the
    release's CAST-BCQ and MABCQ scripts do; execution then needs the state.
    """
    import numpy as np

    from learners.common.encoding import BoxActions, ObservationEncoder
    from learners.common.precision import resolve_bf16

    if cfg.observations not in OBSERVATIONS:
        raise ValueError(f"observations must be one of {', '.join(map(repr, OBSERVATIONS))}, got {cfg.observations!r}")
    learner.spec, learner.agents = spec, list(spec.agents)
    learner.device = pick_device(cfg.device)
    learner.bf16 = resolve_bf16(cfg.bf16, learner.device)
    init_seed, sample_seed = np.random.SeedSequence(seed).generate_state(2)
    learner.generator = torch.Generator(device=learner.device).manual_seed(int(sample_seed))
    if cfg.observations == "state":
        if spec.state_space is None:
            raise ValueError("observations='state' needs a dataset with a global state")
        learner.decentralized = False
    read = spec.observation_spaces if cfg.observations == "own" else {a: spec.state_space for a in learner.agents}
    learner.encoder = ObservationEncoder(learner.agents, read, learner.device)
    learner.actions = BoxActions(learner.agents, spec.action_spaces, learner.device)
    return torch.Generator().manual_seed(int(init_seed))


def network_inputs(batch: Any, observations: str) -> Any:
    """The batch as the networks read it: with observations="state", every agent's o_i (and o'_i) is the global state."""
    if observations == "own":
        return batch
    agents = list(batch.observations)
    return dataclasses.replace(
        batch, observations={a: batch.states for a in agents}, next_observations={a: batch.next_states for a in agents}
    )


def acting_inputs(observations: Mapping[str, Any], state: Any, source: str) -> Mapping[str, Any]:
    """What an agent's networks read at execution: its own observation, or (observations="state") the global state."""
    if source == "own":
        return observations
    if state is None:
        raise ValueError("this learner reads the global state (observations='state'): call act(observations, state=env.state())")
    return {agent: state for agent in observations}


class TorchLearner:
    """Mixin: subclasses set `name`, `config` (a dataclass), `generator` and list their parts in `components()`."""

    name: str
    config: Any
    generator: torch.Generator

    def components(self) -> dict[str, torch.nn.Module | torch.optim.Optimizer]:
        raise NotImplementedError

    def _config_record(self) -> dict[str, Any]:
        record = asdict(self.config)
        record.pop("device", None)  # a checkpoint may move between devices
        return {k: list(v) if isinstance(v, tuple) else v for k, v in record.items()}

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {name: part.state_dict() for name, part in self.components().items()}
        state["generator"] = self.generator.get_state()
        state["config"] = self._config_record()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        saved = state.get("config")
        if saved != self._config_record():
            raise CheckpointError(
                f"checkpoint of a {self.name} learner with other hyperparameters: saved {saved}, this one {self._config_record()}"
            )
        load_modules(self.components(), state)
        try:
            self.generator.set_state(state["generator"])
        except RuntimeError:  # a CPU generator's state in a CUDA learner or back: the sampler's stream cannot continue
            warnings.warn(f"{self.name}: checkpoint from another device type; its random stream restarts from a seed", stacklevel=2)
            self.generator.manual_seed(int.from_bytes(hashlib.sha256(state["generator"].numpy().tobytes()).digest()[:8], "little"))

    def save(self, path: str | os.PathLike) -> None:
        save_checkpoint(path, self.name, self.state_dict())

    def load(self, path: str | os.PathLike) -> None:
        """Weights written by `save`; a training run's checkpoint.pt is an error that says to use `learners.load_run`."""
        from learners.common.runs import is_run_checkpoint

        try:
            state = load_checkpoint(path, self.name)
        except CheckpointError:
            if is_run_checkpoint(path):
                raise CheckpointError(_RUN_CHECKPOINT.format(path=path, folder=os.path.dirname(os.fspath(path)) or ".")) from None
            raise
        if {"learner", "step", "run"} <= set(state) and "config" not in state:
            raise CheckpointError(_RUN_CHECKPOINT.format(path=path, folder=os.path.dirname(os.fspath(path)) or "."))
        self.load_state_dict(state)


_RUN_CHECKPOINT = (
    "{path} is a training run's checkpoint (weights, optimizers, sampler and history), not a file of learner.save(); "
    "load the run with learners.load_run({folder!r})"
)
