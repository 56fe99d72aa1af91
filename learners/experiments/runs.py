"""Running many (learner, dataset, seed) trainings: in parallel, resumable, with curves.

Each `Run` trains in its own folder (config.json, progress.csv, checkpoint.pt),
so a sweep that is interrupted resumes without redoing finished runs: a run
whose checkpoint is at its last step returns its history at once.
"""

from __future__ import annotations

import ctypes
import math
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from learners.common.training import ERROR_LOG, TrainConfig

if TYPE_CHECKING:
    from ma_offline_envs import MultiAgentDataset

PR_SET_PDEATHSIG = 1  # prctl option, <linux/prctl.h>
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class Run:
    group: str  # runs of one group share a table and a plot (a dataset, a part of a study)
    label: str  # the curve's name: a learner or an ablation
    learner: str  # registry name
    hyperparameters: dict[str, Any]
    dataset_id: str
    dataset_seed: int | None  # a recipe's seed variant, or None for the canonical dataset
    seed: int  # learner and sampler seed
    out_dir: str
    train: TrainConfig = field(repr=False)


def slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text.lower().replace(" ", "-")).strip("-").replace("--", "-")


def _dataset(dataset_id: str, seed: int | None) -> MultiAgentDataset:
    """The run's dataset, opened afresh for every run: a verified dataset opens in a fraction of a second (its decoded
    arrays are kept, `ma_offline_envs.data.verified`), and a dataset re-created or another datasets root is never mistaken
    for the one an earlier run read."""
    import ma_offline_envs

    return ma_offline_envs.load_dataset(dataset_id, seed=seed, progress=False)


def execute(run: Run) -> dict[str, Any]:
    """Train one run (in whatever process calls it) and summarize it."""
    import torch

    torch.set_num_threads(1)
    import learners

    dataset = _dataset(run.dataset_id, run.dataset_seed)
    learner = learners.make(run.learner, learners.LearnerSpec.from_dataset(dataset), seed=run.seed, **run.hyperparameters)
    history = learners.train(
        learner,
        dataset,
        run.train,
        learner_name=run.learner,
        out_dir=run.out_dir,
        run_config={"label": run.label, "hyperparameters": run.hyperparameters},
    )

    def normalized(value: float) -> float:
        try:
            return float(dataset.normalized_score(value))
        except ValueError:  # no reference scores
            return math.nan

    return {
        "group": run.group,
        "label": run.label,
        "seed": run.seed,
        "dataset": dataset.dataset_id,
        "goal_episodes": None if dataset.episode_success is None else int(dataset.episode_success.sum()),
        "final_return": history[-1]["return_mean"],
        "final_normalized": normalized(history[-1]["return_mean"]),
        "final_success": history[-1]["success_rate"],
        "curve": [(row["step"], row["return_mean"], row["success_rate"], normalized(row["return_mean"])) for row in history],
        "out_dir": run.out_dir,
        "dataset_sha256": dataset.metadata.get("ma_offline_envs", {}).get("checksum", {}).get("digest"),
        "history": history,  # every evaluation row, the learner's controls included
    }


def die_with_parent() -> None:
    """Initializer of worker processes: end when the process that started them ends, however it ends (SIGKILL too).

    Otherwise a killed sweep's workers go on training and writing into the run
    folders beside the sweep that resumes them. Linux: the kernel's parent-death
    signal; elsewhere a thread that watches the parent's pid.
    """
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the parent died before the signal was armed
            os._exit(1)
        return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


class RunsFailed(RuntimeError):
    """Some runs of a sweep failed; the others finished and their results were written."""


def _attempt(run: Run) -> tuple[dict[str, Any] | None, str | None]:
    """(summary, None), or (None, the failure's last line) with the traceback in the run folder's error.log."""
    try:
        return execute(run), None
    except Exception as err:  # one run's failure must not end the others
        folder = Path(run.out_dir)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / ERROR_LOG).write_text(traceback.format_exc())
        return None, f"{type(err).__name__}: {err}"


def execute_all(
    runs: list[Run],
    workers: int = 1,
    progress: bool = True,
    title: str = "runs",
    backend: str = "local",
    ray_options: dict[str, Any] | None = None,
) -> Iterator[dict[str, Any]]:
    """Yield the summary of every run that succeeds, in order, `workers` at a time, with a progress bar.

    A failed run does not stop the others: its traceback goes to its folder's
    ``error.log``; once all have ended, `RunsFailed` names the failed ones (run
    the same command again to retry just those: finished runs return at once).
    `backend` "local" uses a process pool of `workers`; "ray" sends each run to
    Ray as a task (see `learners.experiments.ray_backend`), with `ray_options`
    ``address``, ``cpus_per_run``, ``gpus_per_run``.
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    import ma_offline_envs

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    for dataset_id, seed in dict.fromkeys((run.dataset_id, run.dataset_seed) for run in runs):
        ma_offline_envs.load_dataset(dataset_id, seed=seed, progress=progress)  # build each one once, before workers read them
    console = Console(stderr=True)
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    failed: list[tuple[Run, str]] = []
    with Progress(*columns, console=console, disable=not progress) as bar:
        task = bar.add_task(title, total=len(runs))

        def describe(done: int) -> str:
            running = min(workers, len(runs) - done)
            return f"{title} (running {running}, failed {len(failed)})"

        bar.update(task, description=describe(0))
        for done, (run, (summary, error)) in enumerate(zip(runs, _outcomes(runs, workers, backend, ray_options or {}), strict=True), 1):
            if error is not None:
                failed.append((run, error))
                console.print(
                    f"[red]failed[/] {run.label} on {run.dataset_id} seed {run.seed}: {error} (traceback: {run.out_dir}/{ERROR_LOG})"
                )
            bar.update(task, advance=1, description=describe(done))
            if summary is not None:
                yield summary
    if failed:
        names = "; ".join(f"{run.label} on {run.dataset_id} seed {run.seed}: {error}" for run, error in failed)
        raise RunsFailed(f"{len(failed)} of {len(runs)} runs failed ({names}); tracebacks in each run's {ERROR_LOG}")


def _outcomes(runs: list[Run], workers: int, backend: str, ray_options: dict[str, Any]) -> Iterator[tuple[dict | None, str | None]]:
    """Each run's (summary, error), in order."""
    if backend == "ray":
        from learners.experiments.ray_backend import ray_outcomes

        local_cpus = max(1, math.ceil(workers * ray_options.get("cpus_per_run", 1)))  # a local instance runs `workers` at a time
        yield from ray_outcomes(runs, _attempt, local_cpus=local_cpus, **ray_options)
    elif workers <= 1:
        yield from map(_attempt, runs)
    else:
        pool = ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent)
        try:
            yield from pool.map(_attempt, runs)
        finally:  # Ctrl-C included: end at once instead of training the queued runs (checkpoints resume the running ones)
            stop_pool(pool)


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel a pool's queued runs and end its workers now (a worker that got Ctrl-C itself would take the next run)."""
    workers = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in workers:
        process.terminate()
    for process in workers:
        process.join(timeout=5)


def versions() -> dict[str, str]:
    found = {}
    for package in ("ma-offline-envs", "torch", "numpy", "pettingzoo", "gymnasium", "gymnasium-robotics", "mujoco", "minari"):
        try:
            found[package] = version(package)
        except PackageNotFoundError:
            found[package] = "not installed"
    return found


def output(out: Path, name: str) -> Path:
    """A file of a study's output folder (tables, curves, videos), proven to lie inside it with no symbolic link on the way."""
    from ma_offline_envs.data.files import contained

    return contained(out / name, out, "the output folder")


def line_colors(labels: list[str]) -> dict[str, Any]:
    """A color per label, fixed by its place in `labels` and distinct for up to 20 labels: matplotlib's default cycle
    repeats after 10 (the 11th line took the 1st's color), and a label drawn in several panels keeps one color."""
    import matplotlib

    tab20 = matplotlib.colormaps["tab20"]
    palette = [tab20(i) for i in range(0, 20, 2)] + [tab20(i) for i in range(1, 20, 2)]  # tab10's colors first, then their light tints
    return {label: palette[i % len(palette)] for i, label in enumerate(dict.fromkeys(labels))}


def plot_curves(path: Path, results: list[dict[str, Any]], labels: list[str], title: str, metric: str = "return") -> Path:
    """Mean and band (one std) over seeds per label; metric "return" (+ success panel) or "normalized"."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_success = metric == "return" and any(not math.isnan(p[2]) for r in results for p in r["curve"])
    fig, axes = plt.subplots(1, 2 if with_success else 1, figsize=(12 if with_success else 7, 4.5), squeeze=False)
    column = {"return": 1, "normalized": 3}[metric]
    panels = [(axes[0, 0], column, (-np.inf, np.inf))] + ([(axes[0, 1], 2, (0.0, 1.0))] if with_success else [])
    seeds = 0
    colors = line_colors(labels)
    for label in labels:
        curves = [r["curve"] for r in results if r["label"] == label]
        if not curves:
            continue
        seeds = max(seeds, len(curves))
        steps = np.array([p[0] for p in curves[0]])
        style = "--" if "w/o" in label else "-"
        for ax, index, bounds in panels:
            values = np.array([[p[index] for p in c] for c in curves])
            mean, std = values.mean(axis=0), values.std(axis=0)
            ax.plot(steps, mean, style, color=colors[label], marker="o", markersize=3, label=label)  # markers: one evaluation shows too
            ax.fill_between(steps, *np.clip([mean - std, mean + std], *bounds), color=colors[label], alpha=0.15)
    ylabel = "evaluated return" if metric == "return" else "normalized score (100 = ref_max_score, 0 = random)"
    axes[0, 0].set(xlabel="updates", ylabel=ylabel, title=title)
    if with_success:
        axes[0, 1].set(xlabel="updates", ylabel="success rate", ylim=(-0.05, 1.05), title=f"mean and std over {seeds} seeds")
    axes[0, -1].legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
