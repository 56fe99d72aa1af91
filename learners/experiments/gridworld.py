"""The paper's motivating result (Fig. 1) on the grid-world cliff navigation.

Claim: from 100 uniformly random trajectories, independent learners (I-BCQ,
I-ICQ) fail to learn a policy that reaches the goal, while CAST-BCQ does. With
so little data only some dataset seeds contain a goal-reaching episode at all,
so the comparison has two parts:

- ``random-100``: cliffnav/random-v0 under several dataset seeds. By default
  run k trains on dataset seed k with training seed k (k < `seeds`); with
  `dataset_seeds`, every listed dataset seed gets `seeds` training seeds, and
  (`skip_goalless`) a dataset without a goal episode is not trained on: no
  offline learner can find a goal its data never shows, so those runs count as
  failures in the table without being run. The table reports each dataset's
  number of goal episodes and every learner's success on it, next to
  centralized BCQ (the best a BCQ-style learner can do on that data).
- ``random-1000``: cliffnav/random-1000-v0 (1000 random trajectories), training
  seeds 0..K-1: a comparison that does not hinge on one dataset seed.

Every run writes its own folder (config, progress.csv, checkpoint), so an
interrupted comparison resumes without redoing finished runs.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from learners.common.training import TrainConfig
from learners.experiments.runs import Run, execute_all, output, plot_curves, slug, versions
from ma_offline_envs.data.files import atomic_path, write_atomic

VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {  # in the order a budget-cut comparison runs them
    "CAST-BCQ": ("cast-bcq", {}),  # partners="policy", Algorithm 1 line 5's candidates: the paper's letter
    "CAST-BCQ partners=data": ("cast-bcq", {"partners": "data"}),
    "BCQ (centralized)": ("bcq", {}),
    "I-BCQ": ("i-bcq", {}),
    "I-ICQ": ("i-icq", {}),
    "CAST-BCQ w/o CSAA": ("cast-bcq", {"csaa": False}),
    "CAST-BCQ w/o ST": ("cast-bcq", {"subteams": False}),
    "CAST-BCQ w/o CD": ("cast-bcq", {"clipped_double_q": False}),
    "CAST-BCQ joint support": ("cast-bcq", {"joint_support": True}),
    "CAST-BCQ Eq. 8 on target critics": ("cast-bcq", {"counterfactual_from_target": True}),
    "CAST-BCQ joint support, partners=data": ("cast-bcq", {"joint_support": True, "partners": "data"}),
}
PARTS = {"random-100": ("cliffnav/random-v0", True), "random-1000": ("cliffnav/random-1000-v0", False)}  # (ID, vary dataset seed)
# `ma-offline demo`: the paper's point in about 3 minutes on 2 cores (decentralized CAST-BCQ reaches the goal from 1000
# random episodes like centralized BCQ, the independent learners do not); `--full`: every variant on both parts.
DEMO = {"parts": ("random-1000",), "variants": ("CAST-BCQ", "BCQ (centralized)", "I-BCQ", "I-ICQ"), "seeds": 3, "steps": 1000}
FULL_DEMO = {"parts": tuple(PARTS), "variants": tuple(VARIANTS), "seeds": 5, "steps": 1000}


@dataclass(frozen=True)
class ComparisonConfig:
    seeds: int = 5  # runs per learner and part (training seeds per dataset seed with dataset_seeds)
    steps: int = 3000
    eval_every: int = 250
    eval_episodes: int = 5
    batch_size: int = 128
    workers: int = 1  # processes; each run uses one thread
    parts: tuple[str, ...] = tuple(PARTS)
    variants: tuple[str, ...] = tuple(VARIANTS)
    dataset_seeds: tuple[int, ...] | None = None  # random-100's dataset seeds, each with `seeds` training seeds
    skip_goalless: bool = True  # with dataset_seeds: do not train on datasets without a goal episode (count as failures)

    def __post_init__(self) -> None:
        for name in ("seeds", "steps", "eval_every", "eval_episodes", "batch_size", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.dataset_seeds is not None and not self.dataset_seeds:
            raise ValueError("dataset_seeds, when given, must list at least one seed")


def goal_episodes(dataset_id: str, seed: int | None) -> int:
    """How many episodes of a dataset reach the goal (it is built if missing)."""
    import ma_offline_envs

    return int(ma_offline_envs.load_dataset(dataset_id, seed=seed, progress=False).episode_success.sum())


def pairs(part: str, config: ComparisonConfig) -> list[tuple[int | None, int]]:
    """(dataset seed, training seed) of every run of a part, trained or not."""
    if not PARTS[part][1]:
        return [(None, seed) for seed in range(config.seeds)]
    if config.dataset_seeds is None:
        return [(seed, seed) for seed in range(config.seeds)]
    return [(k, seed) for k in config.dataset_seeds for seed in range(config.seeds)]


def planned_runs(out: Path, config: ComparisonConfig) -> list[Run]:
    unknown = set(config.variants) - set(VARIANTS) | set(config.parts) - set(PARTS)
    if unknown:
        raise ValueError(f"unknown variants or parts {sorted(unknown)}; variants: {list(VARIANTS)}, parts: {list(PARTS)}")
    runs = []
    for part in config.parts:
        dataset_id, vary_dataset = PARTS[part]
        trained = pairs(part, config)
        if vary_dataset and config.dataset_seeds is not None and config.skip_goalless:
            trained = [(k, seed) for k, seed in trained if goal_episodes(dataset_id, k) > 0]
        for variant in config.variants:
            learner, hyperparameters = VARIANTS[variant]
            for dataset_seed, seed in trained:
                train = TrainConfig(config.steps, config.batch_size, config.eval_every, config.eval_episodes, seed=seed)
                name = f"seed{seed}" if config.dataset_seeds is None or not vary_dataset else f"data{dataset_seed}-seed{seed}"
                folder = out / "runs" / part / slug(variant) / name
                runs.append(Run(part, variant, learner, hyperparameters, dataset_id, dataset_seed, seed, str(folder), train))
    return runs


def run_comparison(
    out_dir: str | os.PathLike, config: ComparisonConfig = ComparisonConfig(), progress: bool = True
) -> list[dict[str, Any]]:
    """Train every variant on every part; write results.csv, results.md and curves-<part>.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(output(out, "comparison.json"), json.dumps({"config": asdict(config), "versions": versions()}, indent=2))
    runs = planned_runs(out, config)
    results = [
        {**result, "dataset_seed": run.dataset_seed}
        for run, result in zip(runs, execute_all(runs, config.workers, progress, title="grid-world comparison"), strict=True)
    ]
    missing = [r["dataset"] for r in results if r["goal_episodes"] is None]
    if missing:
        raise ValueError(f"{missing[0]} records no per-episode success; rebuild it: ma-offline build {missing[0]} --force")
    write_results(out, results, config)
    return results


def finished_results(out_dir: str | os.PathLike, config: ComparisonConfig) -> list[dict[str, Any]]:
    """The planned runs that already finished all `steps`, read back from their checkpoints, without training.

    For a comparison cut short: tables of what ran (each table says how many runs it counts). The history comes
    from each run's checkpoint, whose sha256 is checked, not from progress.csv (a log anyone can edit); a
    checkpoint that fails its check, or holds another run, is a `CheckpointError` naming it.
    """
    import ma_offline_envs
    from learners.common.checkpoint import CheckpointError, load_checkpoint

    results = []
    for run in planned_runs(Path(out_dir), config):
        checkpoint = Path(run.out_dir) / "checkpoint.pt"
        if not checkpoint.exists():
            continue
        state = load_checkpoint(checkpoint, run.learner)
        identity = state.get("run", {})
        if identity.get("seed") != run.seed or identity.get("learner") != run.learner:
            raise CheckpointError(
                f"{checkpoint} holds another run ({identity.get('learner')!r}, seed {identity.get('seed')!r}) "
                f"than the planned {run.label}, seed {run.seed}"
            )
        rows = list(state.get("history", []))
        if not rows or int(rows[-1]["step"]) != config.steps:
            continue
        dataset = ma_offline_envs.load_dataset(run.dataset_id, seed=run.dataset_seed, progress=False)
        curve = [(int(r["step"]), float(r["return_mean"]), float(r["success_rate"]), float("nan")) for r in rows]
        results.append(
            {
                "group": run.group,
                "label": run.label,
                "seed": run.seed,
                "dataset_seed": run.dataset_seed,
                "dataset": dataset.dataset_id,
                "goal_episodes": int(dataset.episode_success.sum()),
                "final_return": curve[-1][1],
                "final_success": curve[-1][2],
                "curve": curve,
            }
        )
    return results


def held(curve: list[tuple]) -> bool:
    """Reached the goal at some evaluation and at every evaluation after the first success."""
    success = [point[2] == 1.0 for point in curve]
    return any(success) and all(success[success.index(True) :])


def summarize(results: list[dict[str, Any]], config: ComparisonConfig) -> dict[str, list[dict[str, Any]]]:
    """Per part, one row per variant: success counts (final, at half the updates, held) over all planned runs.

    Planned runs on datasets without a goal episode (not trained, `skip_goalless`)
    count as failures. `due` is how many runs should have been trained and
    `trained` how many were (fewer when a comparison was cut short);
    `columns` holds each dataset's (or training seed's) trained runs' successes.
    """
    tables = {}
    half = config.steps // 2
    for part in config.parts:
        dataset_id, vary = PARTS[part]
        planned = pairs(part, config)
        skipping = vary and config.dataset_seeds is not None and config.skip_goalless
        goals = {k: goal_episodes(dataset_id, k) for k in dict.fromkeys(k for k, _ in planned)}
        due = [key for key in planned if not skipping or goals[key[0]] > 0]
        rows = []
        for variant in config.variants:
            mine = {(r["dataset_seed"], r["seed"]): r for r in results if r["group"] == part and r["label"] == variant}
            trained = [mine[key] for key in due if key in mine]
            columns: dict[Any, list[bool]] = {(k if vary else seed): [] for k, seed in due}
            for r in trained:
                columns[r["dataset_seed"] if vary else r["seed"]].append(r["final_success"] == 1.0)
            rows.append(
                {
                    "variant": variant,
                    "planned": len(planned),
                    "due": len(due),
                    "trained": len(trained),
                    "final": sum(r["final_success"] == 1.0 for r in trained),
                    "at_half": sum(any(p[0] == half and p[2] == 1.0 for p in r["curve"]) for r in trained),
                    "held": sum(held(r["curve"]) for r in trained),
                    "columns": columns,
                    "goals": goals if vary else {seed: goals[None] for _, seed in planned},
                }
            )
        tables[part] = rows
    return tables


def markdown_tables(results: list[dict[str, Any]], config: ComparisonConfig) -> str:
    lines = []
    half = config.steps // 2
    for part, rows in summarize(results, config).items():
        dataset_id, vary = PARTS[part]
        lines += [f"### {part}: `{dataset_id}`" + (" over dataset seeds" if vary else " (one dataset, training seeds)"), ""]
        goals = rows[0]["goals"]
        keys = list(rows[0]["columns"])
        if vary and config.dataset_seeds is not None:
            holding = [k for k in goals if goals[k] > 0]
            skipped = "; the others are not trained on (no learner can find a goal its data never shows) and count as failures"
            lines += [
                f"Dataset seeds {', '.join(map(str, goals))}: {len(holding)} of {len(goals)} hold a goal episode "
                f"({', '.join(map(str, holding))}); {config.seeds} training seeds on each"
                + (skipped if config.skip_goalless else "")
                + ".",
                "",
            ]
        name = "data seed" if vary else "seed"
        headers = [f"{name} {k} ({goals[k]} goal ep.)" for k in keys]
        lines.append(f"| learner | final | at {half} | held | " + " | ".join(headers) + " |")
        lines.append("|---|---|---|---|" + "---|" * len(headers))
        for row in rows:
            marks = []
            for k in keys:
                col = row["columns"][k]
                if not col:
                    marks.append("not run")
                else:
                    marks.append(
                        ("reached" if col[0] else "-") if len(col) == 1 and config.seeds == 1 or not vary else f"{sum(col)}/{len(col)}"
                    )
            final = f"{row['final']}/{row['planned']}"
            if row["trained"] < row["due"]:
                final += f" ({row['trained']} of {row['due']} runs done)"
            lines.append(
                f"| {row['variant']} | {final} | {row['at_half']}/{row['trained']} | {row['held']}/{row['trained']} | "
                + " | ".join(marks)
                + " |"
            )
        lines.append("")
        if vary and any(row["trained"] < row["due"] for row in rows):
            lines += balanced_table(results, part, rows, config) + [""]
    lines.append(
        f"{config.steps} updates (batch {config.batch_size}), evaluated every {config.eval_every} updates over "
        f"{config.eval_episodes} episode(s); success = the evaluated greedy policy reaches the goal (the grid world and the "
        "policies are deterministic, so one episode decides). final: successes at the last evaluation, of all planned runs "
        "(runs not trained count as failures; '(k of n runs done)' where a comparison was cut short); at N: successes at N "
        "updates, of the trained runs; held: runs that reached the goal at some evaluation and at every later one. "
        "Final returns per run are in results.csv (optimal return 6.0)."
    )
    return "\n".join(lines) + "\n"


def balanced_table(results: list[dict[str, Any]], part: str, rows: list[dict[str, Any]], config: ComparisonConfig) -> list[str]:
    """For a comparison cut short: every learner on the same runs, the training seeds that all of them finished."""
    due = [(k, seed) for k, seed in pairs(part, config) if rows[0]["goals"][k] > 0 or not config.skip_goalless]
    done = {(r["label"], r["dataset_seed"], r["seed"]) for r in results if r["group"] == part}

    def finished(variant: str, seed: int) -> bool:
        return all((variant, k, s) in done for k, s in due if s == seed)

    started = [row for row in rows if any(finished(row["variant"], seed) for seed in range(config.seeds))]
    common = [seed for seed in range(config.seeds) if all(finished(row["variant"], seed) for row in started)]
    if not common:
        return []
    half = config.steps // 2
    lines = [
        f"Every learner on the same runs: training seeds {', '.join(map(str, common))} on each goal-holding dataset "
        "(learners that finished no training seed on all of them left out).",
        "",
        f"| learner | final | at {half} | held |",
        "|---|---|---|---|",
    ]
    for row in started:
        mine = [r for r in results if r["group"] == part and r["label"] == row["variant"] and r["seed"] in common]
        final = sum(r["final_success"] == 1.0 for r in mine)
        at_half = sum(any(p[0] == half and p[2] == 1.0 for p in r["curve"]) for r in mine)
        lines.append(
            f"| {row['variant']} | {final}/{len(mine)} | {at_half}/{len(mine)} | {sum(held(r['curve']) for r in mine)}/{len(mine)} |"
        )
    return lines


def write_results(out: Path, results: list[dict[str, Any]], config: ComparisonConfig) -> None:
    with atomic_path(output(out, "results.csv")) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["part", "variant", "dataset_seed", "seed", "dataset", "goal_episodes", "final_return", "final_success", "curve_success"]
        )
        for r in sorted(results, key=lambda r: (r["group"], r["label"], r["dataset_seed"] or 0, r["seed"])):
            curve = "".join("x" if p[2] == 1.0 else "." for p in r["curve"])
            row = [
                r["group"],
                r["label"],
                r["dataset_seed"],
                r["seed"],
                r["dataset"],
                r["goal_episodes"],
                r["final_return"],
                r["final_success"],
            ]
            writer.writerow([*row, curve])
    write_atomic(output(out, "results.md"), markdown_tables(results, config))
    for part in config.parts:
        mine = [r for r in results if r["group"] == part]
        plot_curves(output(out, f"curves-{part}.png"), mine, list(config.variants), title=f"{PARTS[part][0]} ({part})")
