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
import pickle
from pathlib import Path
from typing import Any

import torch

from ma_offline_envs.data.files import atomic_path

FORMAT = "ma-offline-learner-checkpoint/2"  # 2: the state is checksummed


class CheckpointError(ValueError):
    """A checkpoint cannot be read or written, or does not fit the learner."""


def _reason(err: Exception) -> str:
    """Why `torch.load` failed, in one line: for a `weights_only` refusal its own reason, without its advice to load anyway."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()] or [type(err).__name__]
    if "Weights only load failed" not in lines[0]:
        return lines[0]
    reasons = [line for line in lines[1:] if not line.startswith(("Check the documentation", "Please file an issue"))]
    return reasons[0] if reasons else "refused by weights_only loading"


def _refused_object(err: Exception) -> bool:
    """Whether `torch.load(weights_only=True)` stopped at an object it does not allow (not at a damaged file)."""
    return isinstance(err, pickle.UnpicklingError) and "Weights only load failed" in str(err) and "GLOBAL" in str(err)


def _not_ours(path: Path) -> CheckpointError:
    """The refusal of a file that `weights_only` loading stops at: it holds objects a checkpoint of this package never holds."""
    return CheckpointError(
        f"{path} is not a checkpoint of this package (it holds other objects than tensors and numbers; nothing in it was run)"
    )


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
    try:
        with atomic_path(path) as tmp:
            torch.save(payload, tmp)
    except (OSError, RuntimeError) as err:  # torch reports a full disk as a RuntimeError of its zip writer
        raise CheckpointError(f"cannot write the checkpoint {path}: {err}; the previous checkpoint is kept") from None
    return path


def load_checkpoint(path: str | os.PathLike, learner_name: str) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    retrain = "delete it (or train with --no-resume) to start the run again"
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for damaged files
        if _refused_object(err):  # torch's advice to load it anyway is not ours to pass on
            raise _not_ours(path) from None
        raise CheckpointError(f"{path} is not a readable checkpoint (truncated or corrupted?): {_reason(err)}; {retrain}") from None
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
        if _refused_object(err):
            raise _not_ours(path) from None
        raise CheckpointError(f"{path} holds an unreadable state: {_reason(err)}; {retrain}") from None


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
