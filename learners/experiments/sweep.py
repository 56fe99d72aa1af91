"""The paper's Table 2 benchmark: learners x datasets x seeds on multi-agent MuJoCo.

Every (dataset, learner, seed) run trains in its own folder under ``runs/`` and
is evaluated every `eval_every` updates; the sweep then writes, for each
dataset, learning curves of the normalized score (mean and band over seeds,
like the paper's Fig. 4), a table of raw and normalized final returns
(mean +- std over seeds) and the raw per-seed CSV. The normalization is
D4RL's formula with *our* references, stored in each dataset:
100 * (R - random) / (expert - random), random = the uniform policy's mean
return, expert = the dataset's ref_max_score: our expert behavior policy's
return, or the upper behavior level's where a dataset has no expert (SMAX
10m_vs_11m). An interrupted sweep resumes
without redoing finished runs; seeds, configs and package versions are recorded
in ``sweep.json`` and each run's ``config.json``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shlex
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learners.common.config import TRAIN_PRESETS
from learners.common.training import TrainConfig
from learners.experiments.runs import BACKENDS, Run, execute_all, output, plot_curves, slug, versions
from ma_offline_envs.data.files import atomic_path, write_atomic

LEARNERS = {"cast-bcq": "CAST-BCQ", "bcq": "BCQ", "i-bcq": "I-BCQ", "mabcq": "MABCQ", "icq-ma": "ICQ-MA"}
# opt-in (`--learner bc --learner iql ...`): the default sweep stays the paper's Table 2 set above
BASELINES = {"bc": "BC", "matd3bc": "MA-TD3+BC", "iql": "IQL", "omar": "OMAR", "cfcql": "CFCQL"}
ABLATIONS = {"CAST-BCQ w/o CSAA": {"csaa": False}, "CAST-BCQ w/o ST": {"subteams": False}, "CAST-BCQ w/o CD": {"clipped_double_q": False}}
MEDIUM_EXPERT = (
    "mamujoco/halfcheetah-2x3/medium-expert-v0",
    "mamujoco/hopper-3x1/medium-expert-v0",
    "mamujoco/walker2d-2x3/medium-expert-v0",
)


class SweepInterrupted(RuntimeError):
    """Ctrl-C ended a sweep: its workers are ended, the finished runs' tables written; the same command resumes it."""


@dataclass(frozen=True)
class SweepConfig:
    learners: tuple[str, ...] = tuple(LEARNERS)
    datasets: tuple[str, ...] = MEDIUM_EXPERT
    seeds: int = 3
    preset: str = "cpu"  # hyperparameter and batch preset of the continuous learners
    steps: int = 5000  # the release used 2e4
    eval_every: int = 1000
    eval_episodes: int = 3
    ablations_on: str | None = MEDIUM_EXPERT[0]  # the three CAST-BCQ ablations run on this dataset too
    workers: int = 1  # runs at a time (local backend; and the size of a local Ray instance)
    backend: str = "local"  # "local" (process pool) or "ray" (learners.experiments.ray_backend)
    ray_address: str | None = None  # join this Ray cluster ("auto": the one `ray start` made here); None: start a local one
    cpus_per_run: float = 1.0  # Ray resources of one run
    gpus_per_run: float = 0.0

    def __post_init__(self) -> None:
        for name in ("seeds", "steps", "eval_every", "eval_episodes", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.preset not in TRAIN_PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; known: {', '.join(TRAIN_PRESETS)}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.cpus_per_run <= 0 or self.gpus_per_run < 0:
            raise ValueError("cpus_per_run must be positive and gpus_per_run non-negative")

    def ray_options(self) -> dict[str, Any]:
        return {"address": self.ray_address, "cpus_per_run": self.cpus_per_run, "gpus_per_run": self.gpus_per_run}

    def variants(self, dataset_id: str) -> list[tuple[str, str, dict[str, Any]]]:
        """(label, learner, hyperparameters) trained on `dataset_id`."""
        chosen = [({**LEARNERS, **BASELINES}.get(name, name), name, {}) for name in self.learners]
        if dataset_id == self.ablations_on and "cast-bcq" in self.learners:
            chosen += [(label, "cast-bcq", hyper) for label, hyper in ABLATIONS.items()]
        return chosen


def planned_runs(out: Path, config: SweepConfig) -> list[Run]:
    """Every (dataset, learner, seed) run; the preset goes only to learners that take one on that dataset (learners/CONTRACT.md)."""
    import ma_offline_envs
    from learners import LearnerSpec
    from learners.registry import takes_preset

    batch = TRAIN_PRESETS[config.preset]["batch_size"]
    runs = []
    for dataset_id in config.datasets:
        spec = LearnerSpec.from_dataset(ma_offline_envs.load_dataset(dataset_id))  # built here if missing, with a progress bar
        for label, learner, hyper in config.variants(dataset_id):
            preset = {"preset": config.preset} if takes_preset(learner, spec) else {}
            for seed in range(config.seeds):
                train = TrainConfig(config.steps, batch, config.eval_every, config.eval_episodes, seed=seed)
                folder = out / "runs" / slug(dataset_id) / slug(label) / f"seed{seed}"
                runs.append(Run(dataset_id, label, learner, {**preset, **hyper}, dataset_id, None, seed, str(folder), train))
    return runs


def run_sweep(out_dir: str | os.PathLike, config: SweepConfig, progress: bool = True, videos: bool = False) -> list[dict[str, Any]]:
    """Train every planned run (skipping finished ones), writing the tables after each; `videos`: one MP4 per learner and dataset."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    command = shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])
    record = {"command": command, "config": asdict(config), "versions": versions()}
    write_atomic(output(out, "sweep.json"), json.dumps(record, indent=2))
    results: list[dict[str, Any]] = []
    runs = planned_runs(out, config)
    try:
        for result in execute_all(runs, config.workers, progress, title="sweep", backend=config.backend, ray_options=config.ray_options()):
            results.append(result)
            write_results(out, results, config, command)  # after every run: an interrupted sweep still leaves its tables
    except KeyboardInterrupt:  # the workers are ended by then (`execute_all`); say what finished and how to go on
        write_results(out, results, config, command)
        raise SweepInterrupted(
            f"interrupted: {len(results)} of {len(runs)} runs finished (tables: {out / 'results.md'}); run the same command "
            "again to resume: finished runs are not redone, interrupted ones go on from their last checkpoint"
        ) from None
    if videos:
        from learners.experiments.videos import write_run_videos

        write_run_videos(runs, out)
    return results


def _with_success(results: list[dict[str, Any]]) -> bool:
    """Whether the environments report success (SMAX: the win flag), so tables give its rate."""
    return bool(results) and all(not math.isnan(r.get("final_success", math.nan)) for r in results)


def summary_table(results: list[dict[str, Any]], config: SweepConfig, key: str = "final_normalized") -> list[str]:
    """Final `key` (mean +- std over seeds) of every learner (rows) on every dataset (columns), best in bold."""
    labels = list(dict.fromkeys(label for d in config.datasets for label, _, _ in config.variants(d)))
    scores: dict[tuple[str, str], list[float]] = {}
    for r in results:
        scores.setdefault((r["group"], r["label"]), []).append(r[key])
    best = {d: max((np.mean(v) for (g, _), v in scores.items() if g == d), default=None) for d in config.datasets}
    short = [d.removeprefix("mamujoco/").removesuffix("-v0") for d in config.datasets]
    lines = ["| learner | " + " | ".join(short) + " |", "|---|" + "---|" * len(short)]
    for label in labels:
        cells = []
        for d in config.datasets:
            v = scores.get((d, label))
            if v is None:
                cells.append("")
                continue
            digits = 2 if key == "final_success" else 1  # rates in [0, 1]
            cell = f"{np.mean(v):.{digits}f} +- {np.std(v):.{digits}f}"
            if len(v) != config.seeds:
                cell += f" ({len(v)} of {config.seeds} seeds)"
            cells.append(f"**{cell}**" if np.mean(v) == best[d] else cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines + [""]


def markdown_table(results: list[dict[str, Any]], config: SweepConfig) -> str:
    mujoco = any(d.startswith("mamujoco/") for d in config.datasets)  # the release's budget is MuJoCo's; say it only there
    lines = [
        f"{config.seeds} seeds, preset `{config.preset}` (for the learners that take one), {config.steps} updates"
        + (" (the CAST-BCQ release: 2e4 on MuJoCo)" if mujoco else "")
        + f", final evaluation over {config.eval_episodes} episodes. Normalized = 100 * (R - random) / (reference - random) "
        "with each dataset's own references (our uniform-random return and its ref_max_score: the expert policy's, "
        "or the upper behavior level's where a dataset has no expert).",
        "",
    ]
    success = _with_success(results)
    if success:
        title = "### Win (success) rate, every learner on every dataset (best mean in bold)"
        lines += [title, "", *summary_table(results, config, "final_success")]
    if len(config.datasets) > 1:
        lines += ["### Normalized score, every learner on every dataset (best mean in bold)", "", *summary_table(results, config)]
    for dataset_id in config.datasets:
        lines += [
            f"### `{dataset_id}`",
            "",
            "| learner | return (mean +- std) | normalized (mean +- std) |"
            + (" win rate (mean +- std) | win rate per seed |" if success else " return per seed |"),
            "|---|---|---|---|" + ("---|" if success else ""),
        ]
        for label, _, _ in config.variants(dataset_id):
            mine = sorted((r for r in results if r["group"] == dataset_id and r["label"] == label), key=lambda r: r["seed"])
            if not mine:
                continue
            raw = np.array([r["final_return"] for r in mine])
            norm = np.array([r["final_normalized"] for r in mine])
            wins = np.array([r["final_success"] for r in mine]) if success else None
            per_seed = ", ".join(f"{v:.2f}" if success else f"{v:.0f}" for v in (wins if success else raw))
            rate = f" {wins.mean():.2f} +- {wins.std():.2f} |" if success else ""
            lines.append(f"| {label} | {raw.mean():.1f} +- {raw.std():.1f} | {norm.mean():.1f} +- {norm.std():.1f} |{rate} {per_seed} |")
        lines.append("")
    return "\n".join(lines)


def write_results(out: Path, results: list[dict[str, Any]], config: SweepConfig, command: str) -> None:
    with atomic_path(output(out, "results.csv")) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["dataset", "learner", "seed", "final_return", "final_normalized", "final_success"])
        for r in sorted(results, key=lambda r: (r["group"], r["label"], r["seed"])):
            writer.writerow([r["group"], r["label"], r["seed"], r["final_return"], r["final_normalized"], r.get("final_success", math.nan)])
    made_by = f"Made by `{command}` (seeds, configs and versions: `sweep.json`).\n\n"
    write_atomic(output(out, "results.md"), made_by + markdown_table(results, config))
    for dataset_id in config.datasets:
        labels = [label for label, _, _ in config.variants(dataset_id)]
        mine = [r for r in results if r["group"] == dataset_id]
        plot_curves(output(out, f"curves-{slug(dataset_id)}.png"), mine, labels, title=dataset_id, metric="normalized")
