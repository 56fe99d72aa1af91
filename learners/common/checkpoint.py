"""Checkpoints: torch.save of plain state (tensors, numbers, dicts), loaded with weights_only=True and checksummed.

Nothing is unpickled beyond what `weights_only` allows. The file holds the
serialized state as a byte tensor next to its sha256, so a flipped byte is a
`CheckpointError` on load rather than silently different weights. Writes are
atomic (a temporary file with a name unique to the writing process, renamed
into place), and a corrupted or mismatched file is a `CheckpointError` that
says which file and why.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any

import torch

from ma_offline_envs.data.files import atomic_path

FORMAT = "ma-offline-learner-checkpoint/2"  # 2: the state is checksummed


class CheckpointError(ValueError):
    """A checkpoint cannot be read or does not fit the learner."""


def save_checkpoint(path: str | os.PathLike, learner_name: str, state: dict[str, Any]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    blob = buffer.getbuffer()
    payload = {
        "format": FORMAT,
        "learner": learner_name,
        "sha256": hashlib.sha256(blob).hexdigest(),
        "state": torch.frombuffer(blob, dtype=torch.uint8) if len(blob) else torch.empty(0, dtype=torch.uint8),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_checkpoint(path: str | os.PathLike, learner_name: str) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    retrain = "delete it (or train with --no-resume) to start the run again"
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for damaged files
        raise CheckpointError(f"{path} is not a readable checkpoint (truncated or corrupted?): {err}; {retrain}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a learner checkpoint of this version of the project; {retrain}")
    if payload.get("learner") != learner_name:
        raise CheckpointError(f"{path} holds a {payload.get('learner')!r} learner, not {learner_name!r}")
    blob = payload.get("state")
    if not isinstance(blob, torch.Tensor) or blob.dtype != torch.uint8:
        raise CheckpointError(f"{path} is not a learner checkpoint of this version of the project; {retrain}")
    data = blob.numpy().tobytes()
    if hashlib.sha256(data).hexdigest() != payload.get("sha256"):
        raise CheckpointError(f"{path} fails its sha256 checksum (modified or corrupted); {retrain}")
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(f"{path} holds an unreadable state: {err}; {retrain}") from None


def load_modules(modules: dict[str, torch.nn.Module | torch.optim.Optimizer], state: dict[str, Any], source: str = "checkpoint") -> None:
    """Load each module's state, turning shape/key mismatches into CheckpointError."""
    missing = sorted(set(modules) - set(state))
    if missing:
        raise CheckpointError(f"{source} lacks {missing}; was it saved by a learner with other settings?")
    for name, module in modules.items():
        try:
            module.load_state_dict(state[name])
        except (RuntimeError, ValueError, KeyError) as err:
            raise CheckpointError(f"{source}: {name} does not match this learner's networks ({err})") from None
