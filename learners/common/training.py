"""The training loop: sample, update, evaluate every E updates, log, checkpoint, resume.

Resuming from a checkpoint gives the same results as an uninterrupted run: the
checkpoint holds the learner's full state (networks, optimizers, generators),
the batch sampler's generator and the history logged so far, and is written
atomically after every evaluation.

A run folder knows what it is: its checkpoint records the run's identity
(learner, hyperparameters, dataset ID and sha256, dataset seed, training seed,
batch size, evaluation settings) and its target step count, and a resume
proceeds only when they match; a larger `steps` extends the run (and says so),
a smaller one is an error. One process at a time trains in a folder (a lock the
kernel releases when the process dies). A folder is trained into only if it is
missing, empty, or already a run folder (it holds `RUN_MARKER`): the user's
other files are never overwritten, nor their temporary files removed.

Evaluations: every `eval_every` updates over `eval_episodes` episodes, from
`final_eval_from` on over `final_eval_episodes`; the learner's controls (its
`controls()`, if it has one) on the same episodes, at the final evaluations
(`controls="final"`: from `final_eval_from` on, else the last), at every one
("all") or never ("off"), as the columns `<control>_return_mean`, ...
"""

from __future__ import annotations

import contextlib
import csv
import glob
import json
import os
import sys
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learners.common.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from learners.common.evaluation import EvalResult, evaluate
from ma_offline_envs import MultiAgentDataset
from ma_offline_envs.data.files import atomic_path, write_atomic
from ma_offline_envs.data.locks import try_lock

CHECKPOINT = "checkpoint.pt"
PROGRESS = "progress.csv"
LOCK = ".lock"
RUN_MARKER = ".ma_offline_run"  # names a folder as a run folder of this package
ERROR_LOG = "error.log"  # a failed run's traceback (`learners.experiments`), written before training may begin
WRITTEN = (CHECKPOINT, PROGRESS, "config.json")  # the files whose temporaries a killed writer may leave
CONTROLS = ("final", "all", "off")
NOT_IDENTITY = ("device", "resolved_device")  # where a run computes, not what it computes


class RunMismatchError(CheckpointError):
    """A run folder holds another run than the one asked for, or is in use by another process."""


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 3000  # gradient updates
    batch_size: int = 128
    eval_every: int = 250  # evaluate (and checkpoint) every this many updates
    eval_episodes: int = 10
    eval_seed: int = 10_000  # evaluation episodes reset with eval_seed, eval_seed + 1, ...
    seed: int = 0  # the batch sampler's seed (the learner has its own)
    final_eval_from: int | None = None  # from this update on, evaluations run final_eval_episodes episodes
    final_eval_episodes: int | None = None
    controls: str = "final"  # the learner's controls: "final" evaluations, "all" or "off"

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "eval_every", "eval_episodes", "final_eval_from", "final_eval_episodes"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if isinstance(self.eval_seed, bool) or not isinstance(self.eval_seed, int) or self.eval_seed < 0:
            raise ValueError(f"eval_seed must be a non-negative integer, got {self.eval_seed!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if (self.final_eval_from is None) != (self.final_eval_episodes is None):
            raise ValueError("final_eval_from and final_eval_episodes go together: give both or neither")
        if self.controls not in CONTROLS:
            raise ValueError(f"controls must be one of {', '.join(CONTROLS)}, got {self.controls!r}")

    def is_final(self, step: int) -> bool:
        """Whether the evaluation at `step` is one of the final ones (from final_eval_from on, else the last)."""
        return step >= self.final_eval_from if self.final_eval_from is not None else step == self.steps

    def episodes_at(self, step: int) -> int:
        return self.final_eval_episodes if self.final_eval_from is not None and step >= self.final_eval_from else self.eval_episodes

    def controls_at(self, step: int) -> bool:
        return self.controls == "all" or (self.controls == "final" and self.is_final(step))

    def evaluation_settings(self) -> dict[str, Any]:
        """What the recorded evaluations depend on: part of a run's identity."""
        names = ("eval_every", "eval_episodes", "eval_seed", "final_eval_from", "final_eval_episodes", "controls")
        return {name: getattr(self, name) for name in names}


def learner_config(learner: Any, run_config: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """Every hyperparameter of the learner plus what it resolved at construction.

    From its ``config`` (a dataclass or a mapping) where it has one; else the
    preset and hyperparameters it was made with (`run_config`), so that a
    plug-in's record is never empty. None only without either.
    """
    config = getattr(learner, "config", None)
    if is_dataclass(config) and not isinstance(config, type):
        record = asdict(config)
    elif isinstance(config, Mapping):
        record = dict(config)
    elif run_config is not None:
        return {"preset": run_config.get("preset"), **run_config.get("hyperparameters", {})}
    else:
        return None
    if hasattr(learner, "device"):
        record["resolved_device"] = str(learner.device)  # "auto" -> "cpu" / "cuda"
    if hasattr(learner, "bf16"):
        record["resolved_bf16"] = bool(learner.bf16)  # None -> whether this hardware has fast bf16
    return record


def run_identity(learner: Any, dataset: MultiAgentDataset, config: TrainConfig, learner_name: str, run_config: dict | None) -> dict:
    """What makes two trainings the same run: resume only into a folder whose identity is this one."""
    hyperparameters = learner_config(learner, run_config or {})
    ours = dataset.metadata.get("ma_offline_envs", {})
    return json.loads(
        json.dumps(
            {
                "learner": learner_name,
                "hyperparameters": {k: v for k, v in hyperparameters.items() if k not in NOT_IDENTITY},
                "dataset": dataset.dataset_id,
                "dataset_sha256": ours.get("checksum", {}).get("digest"),
                "dataset_manifest_sha256": ours.get("checksum", {}).get("metadata_digest"),  # the same data in another task
                "dataset_seed": ours.get("recipe", {}).get("seed"),
                "seed": config.seed,
                "batch_size": config.batch_size,
                "evaluation": config.evaluation_settings(),
            },
            default=str,
        )
    )


def _differences(saved: dict, wanted: dict) -> list[str]:
    fields = sorted(set(saved) | set(wanted))
    lines = []
    for field in fields:
        if saved.get(field) == wanted.get(field):
            continue
        if isinstance(saved.get(field), dict) and isinstance(wanted.get(field), dict):
            lines += [f"{field}.{sub}" for sub in _differences(saved[field], wanted[field])]
        else:
            lines.append(f"{field} (folder: {saved.get(field)!r}, now: {wanted.get(field)!r})")
    return lines


def _resume_state(path: Path, learner_name: str, identity: dict, steps: int) -> dict[str, Any]:
    """The checkpoint's state, after proving it is this run's and `steps` does not go back."""
    state = load_checkpoint(path, learner_name)
    other = "train with --no-resume to start it over, or pass another --out"
    differing = _differences(state.get("run", {}), identity)
    if differing:
        raise RunMismatchError(f"{path.parent} holds another run: it differs in {'; '.join(differing)}; {other}")
    if steps < int(state["target_steps"]):
        raise RunMismatchError(
            f"{path.parent} is a run of {state['target_steps']} steps (at step {state['step']}); steps={steps} would shorten it; {other}"
        )
    return state


@contextlib.contextmanager
def run_folder(out: Path) -> Iterator[None]:
    """Hold the run folder's lock for the block, then remove temporary files a killed writer of ours may have left there.

    Only a missing or empty folder, or one that `RUN_MARKER` names a run folder, is written to.
    """
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise RunMismatchError(f"{out} is not a folder (a link or a file); pass another --out")
    if out.is_dir() and not (out / RUN_MARKER).is_file() and any(entry.name not in (LOCK, ERROR_LOG) for entry in out.iterdir()):
        raise RunMismatchError(f"{out} is not empty and is not a run folder of ma-offline; pass a new or empty --out")
    out.mkdir(parents=True, exist_ok=True)
    with try_lock(out / LOCK) as held:
        if not held:
            raise RunMismatchError(f"{out} is in use by another training process; wait for it or pass another --out")
        if not (out / RUN_MARKER).is_file():
            write_atomic(out / RUN_MARKER, json.dumps({"package": "ma-offline-envs", "kind": "training run"}) + "\n")
        for name in WRITTEN:
            for leftover in out.glob(f".{glob.escape(name)}.*.tmp"):
                leftover.unlink(missing_ok=True)
        yield


def _write_csv(path: Path, history: list[dict[str, Any]]) -> None:
    fields = list(dict.fromkeys(k for row in history for k in row))
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(history)


def _tensorboard(out_dir: Path | None):
    if out_dir is None:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional
        return None
    return SummaryWriter(str(out_dir / "tensorboard"))


def train(
    learner: Any,
    dataset: MultiAgentDataset,
    config: TrainConfig,
    *,
    learner_name: str,
    env_id: str | None = None,
    out_dir: str | os.PathLike | None = None,
    resume: bool = True,
    progress: bool = False,
    run_config: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Train `learner` on `dataset`; returns the evaluation history (one row per evaluation).

    Evaluation runs in the dataset's own environment with its recorded
    arguments (`dataset.make_env()`), unless `env_id` names another.
    With `out_dir`, writes ``progress.csv``, ``config.json`` (with the learner's
    full hyperparameters and the run's identity) and ``checkpoint.pt`` there
    and, if `resume` and a checkpoint exists, continues from it, provided it is
    the same run (else `RunMismatchError`, naming the differing fields).
    """
    if out_dir is None:
        return _train(learner, dataset, config, learner_name, env_id, None, resume, progress, run_config)
    with run_folder(Path(out_dir)):
        return _train(learner, dataset, config, learner_name, env_id, Path(out_dir), resume, progress, run_config)


def _train(
    learner: Any,
    dataset: MultiAgentDataset,
    config: TrainConfig,
    learner_name: str,
    env_id: str | None,
    out: Path | None,
    resume: bool,
    progress: bool,
    run_config: dict[str, Any] | None,
) -> list[dict[str, Any]]:
    env_kwargs = dataset.env_kwargs if env_id is None else {}  # the dataset's own environment, with its arguments
    env_id = env_id or dataset.pettingzoo_env_id
    rng = np.random.default_rng(config.seed)
    history: list[dict[str, Any]] = []
    step = 0
    identity = run_identity(learner, dataset, config, learner_name, run_config)
    if out is not None:
        record = {"learner": learner_name, "dataset": dataset.dataset_id, "train": asdict(config), **(run_config or {})}
        record["learner_config"] = learner_config(learner, run_config)
        record["run_identity"] = identity
        if resume and (out / CHECKPOINT).exists():
            state = _resume_state(out / CHECKPOINT, learner_name, identity, config.steps)
            learner.load_state_dict(state["learner"])
            rng.bit_generator.state = state["sampler"]
            step, history = int(state["step"]), list(state["history"])
            if config.steps > int(state["target_steps"]):
                record["extended_from_steps"] = int(state["target_steps"])
                if progress:
                    print(f"extending {out} from {state['target_steps']} to {config.steps} steps (at step {step})", file=sys.stderr)
        write_atomic(out / "config.json", json.dumps(record, indent=2))
    writer = _tensorboard(out)
    device = getattr(learner, "device", "cpu")
    bar = _progress_bar(config.steps, step, learner_name) if progress else None
    metrics: dict[str, Any] = {}
    sample = _sampler(dataset, config.batch_size, device)
    while step < config.steps:
        metrics = learner.update(sample(rng))
        step += 1
        if bar is not None:
            bar.advance(bar.task_ids[0])
        if step % config.eval_every == 0 or step == config.steps:
            episodes = config.episodes_at(step)
            controls = learner.controls() if config.controls_at(step) and hasattr(learner, "controls") else None
            result = evaluate(learner, env_id, episodes, seed=config.eval_seed, env_kwargs=env_kwargs, controls=controls)
            losses = {key: float(value) for key, value in metrics.items()}  # the only host sync of the update's numbers
            row = {"step": step, "eval_episodes": episodes, **_scores("", result), **losses}
            for name, control in result.controls.items():
                row.update(_scores(f"{name}_", control))
            history.append(row)
            if writer is not None:
                for key, value in row.items():
                    if key != "step":
                        writer.add_scalar(key, value, step)
            if out is not None:
                _write_csv(out / PROGRESS, history)
                state = {
                    "learner": learner.state_dict(),
                    "sampler": rng.bit_generator.state,
                    "step": step,
                    "target_steps": config.steps,
                    "run": identity,
                    "history": history,
                }
                save_checkpoint(out / CHECKPOINT, learner_name, state)
    if bar is not None:
        bar.stop()
    if writer is not None:
        writer.close()
    return history


def _sampler(dataset: Any, batch_size: int, device: Any):
    """rng -> ``dataset.sample(batch_size, rng).to_torch(device)``, from tensors of the whole dataset where it is small."""
    if hasattr(dataset, "torch_sampler"):
        return dataset.torch_sampler(batch_size, device)
    return lambda rng: dataset.sample(batch_size, rng).to_torch(device)


def _scores(prefix: str, result: EvalResult) -> dict[str, float]:
    return {f"{prefix}return_mean": result.mean, f"{prefix}return_std": result.std, f"{prefix}success_rate": result.success_rate}


def _progress_bar(total: int, completed: int, label: str):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=Console(stderr=True))
    bar.add_task(label, total=total, completed=completed)
    bar.start()
    return bar
