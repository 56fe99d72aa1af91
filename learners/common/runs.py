"""Loading a run folder back: the learner of `learners.train` / `ma-offline train` / `ma-offline sweep`, ready to act.

    learner = learners.load_run("runs/cast-bcq/cliffnav-random-1000-v0/seed0")
    learners.evaluate(learner, "ma_offline_envs/cliff_nav-v0", episodes=10)

A run folder holds ``config.json`` (the learner's registry name, preset and
hyperparameters, `run_identity`) and ``checkpoint.pt`` (the full training
state). The learner is made again from its registry name, the recorded
hyperparameters and the dataset's spaces, then given the checkpoint's state;
a learner of other hyperparameters refuses it (`CheckpointError`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from learners.common.checkpoint import CheckpointError, load_checkpoint

CONFIG = "config.json"
CHECKPOINT = "checkpoint.pt"
NOT_ARGUMENTS = ("resolved_device", "resolved_bf16")  # recorded by the training loop, not taken by a factory


class RunFolderError(CheckpointError):
    """A folder that is not a (finished or interrupted) training run of this project."""


@dataclass(frozen=True)
class LoadedRun:
    """A run folder read back: the learner with the checkpoint's weights, and what the run was."""

    learner: Any
    learner_name: str
    dataset_id: str
    env_id: str  # the PettingZoo environment the dataset came from: evaluate there
    env_kwargs: dict[str, Any]  # ... with the arguments it was recorded with
    step: int  # updates done when the checkpoint was written
    target_steps: int
    config: dict[str, Any]  # config.json
    history: list[dict[str, Any]]
    dataset_metadata: dict[str, Any]  # the dataset's Minari metadata (reference scores, behavior, recipe)

    def normalized_score(self, returns: float) -> float:
        """100 * (R - random) / (expert - random) with the dataset's references; ValueError where it has none."""
        from ma_offline_envs.data.dataset import normalized_score

        return float(normalized_score(self.dataset_metadata, returns, self.dataset_id))


def _dataset_spec(dataset_id: str, root: str | os.PathLike | None, progress: bool) -> tuple[Any, dict[str, Any]]:
    """The learner spec and metadata of a dataset, from its checked metadata and spaces alone when it is on disk
    (a 1M-transition dataset's arrays take a gigabyte); a missing known dataset is built first."""
    import minari
    import numpy as np

    import ma_offline_envs
    from learners.interface import LearnerSpec
    from ma_offline_envs.data import storage

    if not storage.is_local(dataset_id, root):
        dataset = ma_offline_envs.load_dataset(dataset_id, root=root, progress=progress)
        return LearnerSpec.from_dataset(dataset), dict(dataset.metadata)
    metadata = storage.check_dataset(dataset_id, root)  # format, manifest and sha256, as a load would
    ours = metadata[storage.METADATA_KEY]
    spaces = minari.MinariDataset(storage.dataset_dir(dataset_id, root) / "data")
    agents = list(ours["agents"])
    actions = spaces.action_space
    spec = LearnerSpec(
        agents=agents,
        observation_spaces={a: spaces.observation_space[a] for a in agents},
        action_spaces={a: actions[a] for a in agents},
        state_space=storage.deserialize_space(ours["state_space"]),
        default_actions={a: np.asarray(ours["default_actions"][a], dtype=actions[a].dtype) for a in agents},
        action_masks="action_mask_key" in ours,
    )
    return spec, metadata


def _read_config(folder: Path) -> dict[str, Any]:
    if not folder.is_dir():
        raise RunFolderError(f"no run folder {folder}")
    path = folder / CONFIG
    if not path.is_file():
        hint = f"; {folder / CHECKPOINT} alone cannot be loaded without it" if (folder / CHECKPOINT).is_file() else ""
        raise RunFolderError(f"{folder} is not a run folder: it has no {CONFIG} (written by learners.train / ma-offline train){hint}")
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RunFolderError(f"{path} is not valid JSON: {err}") from None
    identity = config.get("run_identity") if isinstance(config, dict) else None
    if not isinstance(identity, dict) or not {"learner", "dataset", "seed"} <= set(identity):
        raise RunFolderError(f"{path} is not the record of a training run of this project (it has no run_identity)")
    if not (folder / CHECKPOINT).is_file():
        raise RunFolderError(f"{folder} has no {CHECKPOINT}: the run never reached its first evaluation; train it again")
    return config


def _same_dataset(folder: Path, identity: dict[str, Any], metadata: dict[str, Any]) -> None:
    """Refuse a run whose dataset changed since training: its data, or its environment's arguments and spaces.

    The run records the data file's sha256 (``dataset_sha256``) and, where its version records it, the metadata
    manifest's (``dataset_manifest_sha256``: a re-creation with other environment arguments can keep the same data).
    """
    checksum = metadata.get("ma_offline_envs", {}).get("checksum", {})
    changed = [
        (what, recorded, checksum.get(key))
        for what, field, key in (("data", "dataset_sha256", "digest"), ("metadata", "dataset_manifest_sha256", "metadata_digest"))
        if (recorded := identity.get(field)) is not None and recorded != checksum.get(key)
    ]
    if changed:
        dataset_id = identity["dataset"]
        what, recorded, current = changed[0]
        raise RunFolderError(
            f"{folder} was trained on {dataset_id} with {what} sha256 {recorded[:12]}, but {dataset_id} on disk has {str(current)[:12]} "
            "now (rebuilt or re-created since): the learner would be evaluated on something else; rebuild the dataset it was "
            f"trained on (`ma-offline build {dataset_id} --force` for a recipe's dataset, `ma-offline create` with the same "
            "arguments and seed for your own) or train again"
        )


def _hyperparameters(config: dict[str, Any]) -> dict[str, Any]:
    """The factory's keyword arguments as the run was made: the command's preset and hyperparameters where recorded
    (ma-offline train, sweep), else the learner's recorded config (learners.train without run_config)."""
    if "hyperparameters" in config:
        arguments = dict(config.get("hyperparameters") or {})
        if config.get("preset") is not None:
            arguments.setdefault("preset", config["preset"])
        return arguments
    recorded = dict(config.get("learner_config") or {})
    return {k: v for k, v in recorded.items() if k not in NOT_ARGUMENTS}


def read_run(run_dir: str | os.PathLike, *, device: str | None = None, root: str | os.PathLike | None = None,
             progress: bool = False) -> LoadedRun:  # fmt: skip
    """The run in `run_dir` with its learner ready to act; `RunFolderError` for a missing or foreign folder.

    `device` overrides the recorded one (a run trained on CUDA loads on a CPU
    with "cpu"); `root` is the Minari datasets folder. The learner is made from
    the run's dataset's spaces: its metadata is read and checked (sha256), its
    arrays are not loaded; a known dataset that is not on disk is built first.
    """
    import learners

    folder = Path(run_dir)
    config = _read_config(folder)
    identity = config["run_identity"]
    name = identity["learner"]
    state = load_checkpoint(folder / CHECKPOINT, name)
    if not {"learner", "step", "run"} <= set(state):
        raise RunFolderError(f"{folder / CHECKPOINT} is a learner's weights file, not a run checkpoint; load it with learner.load()")
    if state["run"] != identity:
        raise RunFolderError(f"{folder}: {CONFIG} and {CHECKPOINT} are of different runs (a folder edited by hand?)")
    spec, metadata = _dataset_spec(identity["dataset"], root, progress)
    _same_dataset(folder, identity, metadata)
    env_id = metadata.get("ma_offline_envs", {}).get("pettingzoo_env_id")
    if not env_id:
        raise RunFolderError(f"{identity['dataset']} does not record its PettingZoo environment: nowhere to run the learner")
    arguments = _hyperparameters(config)
    if device is not None:
        arguments["device"] = device
    try:
        learner = learners.make(name, spec, seed=int(identity["seed"]), **arguments)
    except KeyError as err:
        raise RunFolderError(f"{folder} is a run of the learner {name!r}, which is not installed here ({err})") from None
    learner.load_state_dict(state["learner"])
    return LoadedRun(
        learner=learner,
        learner_name=name,
        dataset_id=identity["dataset"],
        env_id=str(env_id),
        env_kwargs=dict(metadata.get("ma_offline_envs", {}).get("env_kwargs") or {}),
        step=int(state["step"]),
        target_steps=int(state.get("target_steps", state["step"])),
        config=config,
        history=list(state.get("history", [])),
        dataset_metadata=metadata,
    )


def load_run(run_dir: str | os.PathLike, *, device: str | None = None, root: str | os.PathLike | None = None) -> Any:
    """The learner of the run in `run_dir` (config.json + checkpoint.pt), ready to `act`; see `read_run`."""
    return read_run(run_dir, device=device, root=root).learner


def is_run_checkpoint(path: str | os.PathLike) -> bool:
    """Whether `path` is a training run's checkpoint (whatever its learner), not a weights file of `learner.save`."""
    import torch

    try:
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
        state = load_checkpoint(path, payload.get("learner"))
    except Exception:  # noqa: BLE001 - anything unreadable is simply not one
        return False
    return isinstance(state, dict) and {"learner", "step", "run"} <= set(state)
