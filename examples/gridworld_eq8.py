"""The grid world (the paper's Fig. 1) re-run with Eq. 8's joint-policy partners and the controls (issue 27).

Two parts, every run 2000 updates (batch 128), evaluated every 250 updates over
one episode (the grid world and the greedy policies are deterministic), with
CAST-BCQ's controls (`vae_mode`, `joint_greedy`) at every evaluation:

- ``random-100``: `cliffnav/random-v0` (the paper's 100 random episodes) under
  the dataset seeds whose data holds a goal episode, 5 training seeds each,
  CAST-BCQ (joint, the new default), CAST-BCQ (policy), centralized BCQ, I-BCQ,
  I-ICQ and the three ablations;
- ``random-1000``: `cliffnav/random-1000-v0` under dataset seeds 0-9, 3 training
  seeds each, CAST-BCQ (joint), centralized BCQ, I-BCQ, I-ICQ, w/o CSAA.

Each finished run becomes one sealed JSON file (its settings, the dataset's
sha256, every evaluation row) under ``examples/results/gridworld/eq8/store/``;
the report (``--report``) reads only that store, refuses an edited file, and
gives successes at 1000 and 2000 updates and "held to the end" with 95%
bootstrap intervals that resample dataset seeds (all runs on one dataset move
together), the joint-greedy control beside each CAST-BCQ row, and then CAST-BCQ
(joint) paired run by run with every other row (who held the goal where the
other did not, and the paired difference with its interval).

    OMP_NUM_THREADS=1 python examples/gridworld_eq8.py --parts random-100 --workers 2
    python examples/gridworld_eq8.py --report
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learners.common.training import TrainConfig
from learners.experiments.bench import canonical_sha256
from learners.experiments.gridworld import VARIANTS as COMPARISON_VARIANTS
from learners.experiments.gridworld import goal_episodes, held
from learners.experiments.runs import Run, RunsFailed, execute_all, slug
from ma_offline_envs.data.files import write_atomic

RESULTS = Path(__file__).resolve().parent / "results" / "gridworld" / "eq8"
TRAIN = TrainConfig(steps=2000, batch_size=128, eval_every=250, eval_episodes=1, controls="all")
HALF = 1000
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "CAST-BCQ (joint)": ("cast-bcq", {"partners": "joint"}),
    "CAST-BCQ (policy)": ("cast-bcq", {"partners": "policy"}),
    **{name: COMPARISON_VARIANTS[name] for name in ("BCQ (centralized)", "I-BCQ", "I-ICQ")},
    **{name: COMPARISON_VARIANTS[name] for name in ("CAST-BCQ w/o CSAA", "CAST-BCQ w/o ST", "CAST-BCQ w/o CD")},
}


@dataclass(frozen=True)
class Part:
    dataset_id: str
    dataset_seeds: tuple[int, ...]  # before dropping those without a goal episode
    training_seeds: int
    variants: tuple[str, ...]


PARTS = {
    "random-100": Part("cliffnav/random-v0", tuple(range(20)), 5, tuple(VARIANTS)),
    "random-1000": Part(
        "cliffnav/random-1000-v0", tuple(range(10)), 3, ("CAST-BCQ (joint)", "BCQ (centralized)", "I-BCQ", "I-ICQ", "CAST-BCQ w/o CSAA")
    ),
}


def holding(part: Part) -> list[int]:
    """The dataset seeds whose data holds a goal episode (no offline learner can find a goal its data never shows)."""
    return [k for k in part.dataset_seeds if goal_episodes(part.dataset_id, k) > 0]


def store_file(part: str, variant: str, dataset_seed: int, seed: int) -> Path:
    return RESULTS / "store" / part / slug(variant) / f"data{dataset_seed}-seed{seed}.json"


def planned(part_name: str, scratch: Path) -> Iterator[tuple[Run, Path]]:
    """Training seed-major, so that a cut comparison is balanced across learners and datasets."""
    part = PARTS[part_name]
    seeds = holding(part)
    for seed in range(part.training_seeds):
        for dataset_seed in seeds:
            for variant in part.variants:
                learner, hyperparameters = VARIANTS[variant]
                out = scratch / part_name / slug(variant) / f"data{dataset_seed}-seed{seed}"
                run = Run(part_name, variant, learner, hyperparameters, part.dataset_id, dataset_seed, seed, str(out), TRAIN)
                yield run, store_file(part_name, variant, dataset_seed, seed)


def run_part(part_name: str, workers: int, scratch: Path) -> int:
    """Train the part's missing runs; each finished one is sealed into the store at once. Returns how many were stored."""
    todo = {run.out_dir: (run, path) for run, path in planned(part_name, scratch) if not path.exists()}
    stored = 0
    for summary in execute_all([run for run, _ in todo.values()], workers=workers, title=f"grid world {part_name}"):
        run, path = todo[summary["out_dir"]]
        record = {
            "part": part_name,
            "variant": run.label,
            "learner": run.learner,
            "hyperparameters": run.hyperparameters,
            "dataset": run.dataset_id,
            "dataset_seed": run.dataset_seed,
            "dataset_sha256": summary["dataset_sha256"],
            "goal_episodes": summary["goal_episodes"],
            "seed": run.seed,
            "train": TRAIN.__dict__ | {"seed": run.seed},
            "history": summary["history"],
        }
        record["sha256"] = canonical_sha256(record)
        write_atomic(path, json.dumps(record, indent=1, allow_nan=False) + "\n")
        stored += 1
    return stored


def read_store() -> list[dict[str, Any]]:
    records = []
    for path in sorted((RESULTS / "store").rglob("*.json")):
        record = json.loads(path.read_text())
        if record.get("sha256") != canonical_sha256(record):
            raise SystemExit(f"error: {path} was edited after it was written (its sha256 does not match); delete it to rerun that run")
        records.append(record)
    return records


def outcomes(record: dict[str, Any], prefix: str = "") -> tuple[bool, bool, bool] | None:
    """(reached at 1000, reached at 2000, held to the end) of a run's policy, or of a control (`prefix`); None if not logged."""
    column = f"{prefix}success_rate"
    rows = [row for row in record["history"] if row.get(column) is not None]
    if len(rows) != len(record["history"]):
        return None
    curve = [(row["step"], None, row[column] > 0.5) for row in rows]
    at = {step: success for step, _, success in curve}
    return at[HALF], at[TRAIN.steps], held(curve)


def clustered_interval(flags: dict[int, list[float]], resamples: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
    """Mean over runs (a success fraction for flags, a mean paired difference for -1/0/1) and its 95% percentile-bootstrap
    interval, resampling dataset seeds (clusters) with replacement."""
    clusters = [np.asarray(v, dtype=float) for _, v in sorted(flags.items())]
    sums, counts = np.array([c.sum() for c in clusters]), np.array([len(c) for c in clusters])
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(clusters), size=(resamples, len(clusters)))
    fractions = sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    low, high = np.percentile(fractions, [2.5, 97.5])
    return float(sums.sum() / counts.sum()), float(low), float(high)


def cell(flags: dict[int, list[bool]], index: int) -> str:
    per_seed = {k: [v[index] for v in runs] for k, runs in flags.items()}
    total = sum(len(v) for v in per_seed.values())
    fraction, low, high = clustered_interval(per_seed)
    return f"{round(fraction * total)}/{total} ({fraction:.2f} [{low:.2f}, {high:.2f}])"


def rows_of(variant: str) -> list[tuple[str, str]]:
    """(label, column prefix) of a variant's rows: its policy, and for CAST-BCQ its two controls."""
    rows = [(variant, "")]
    if VARIANTS[variant][0] == "cast-bcq":
        rows += [(f"{variant}, joint-greedy", "joint_greedy_"), (f"{variant}, vae-mode", "vae_mode_")]
    return rows


def paired_lines(runs: list[dict[str, Any]], ours: str, part: Part) -> list[str]:
    """CAST-BCQ (joint) against every other row on the same runs (dataset seed, training seed): how often each held the
    goal where the other did not, and the paired difference in the rates, its interval resampling dataset seeds."""
    keyed = {(r["variant"], r["dataset_seed"], r["seed"]): r for r in runs}
    mine = {(r["dataset_seed"], r["seed"]): outcomes(r) for r in runs if r["variant"] == ours}
    others = [(ours, label, prefix) for label, prefix in rows_of(ours)[1:] if prefix != "vae_mode_"]
    others += [(variant, *rows_of(variant)[0]) for variant in part.variants if variant != ours]
    lines = [
        f"Paired with {ours} on the same runs (dataset seed, training seed): held to the end by both, by {ours} only, by the",
        f"other only; the difference in the rates ({ours} minus the other; > 0 favours {ours}), at {TRAIN.steps} updates and held.",
        "",
        f"| {ours} against | paired runs | both held | only {ours} | only the other | difference at {TRAIN.steps} | difference held |",
        "|---|---|---|---|---|---|---|",
    ]
    for variant, label, prefix in others:
        pairs: dict[int, list[tuple[tuple[bool, bool, bool], tuple[bool, bool, bool]]]] = {}
        for (dataset_seed, seed), ours_outcome in mine.items():
            other = keyed.get((variant, dataset_seed, seed))
            theirs = None if other is None else outcomes(other, prefix)
            if ours_outcome is not None and theirs is not None:
                pairs.setdefault(dataset_seed, []).append((ours_outcome, theirs))
        if not pairs:
            continue
        flat = [pair for runs_of_seed in pairs.values() for pair in runs_of_seed]
        both = sum(a[2] and b[2] for a, b in flat)
        only_ours = sum(a[2] and not b[2] for a, b in flat)
        only_theirs = sum(b[2] and not a[2] for a, b in flat)
        differences = []
        for index in (1, 2):
            mean, low, high = clustered_interval({k: [float(a[index]) - float(b[index]) for a, b in v] for k, v in pairs.items()})
            differences.append(f"{mean:+.2f} [{low:+.2f}, {high:+.2f}]")
        lines.append(f"| {label} | {len(flat)} | {both} | {only_ours} | {only_theirs} | {differences[0]} | {differences[1]} |")
    return lines + [""]


def report(records: list[dict[str, Any]]) -> str:
    lines = [
        "# Grid world with Eq. 8's joint-policy partners: successes with 95% intervals clustered by dataset seed",
        "",
        "Made by `python examples/gridworld_eq8.py --report` from the sealed run files in `store/` alone.",
        f"Every run: {TRAIN.steps} updates, batch {TRAIN.batch_size}, one evaluation episode every {TRAIN.eval_every} updates.",
        f"Columns: the greedy policy reached the goal at {HALF} updates, at {TRAIN.steps}, and held to the end (reached it at some",
        "evaluation and at every later one). Intervals: percentile bootstrap over dataset seeds (10,000 resamples, seed 0).",
        "Rows marked *joint-greedy* are the same CAST-BCQ runs executed by the joint critic's greedy joint action",
        "(centralized, a diagnostic); *vae-mode* by every agent's behavior model's most likely action.",
        "",
    ]
    for part_name, part in PARTS.items():
        mine = [r for r in records if r["part"] == part_name]
        if not mine:
            continue
        seeds = sorted({r["dataset_seed"] for r in mine})
        goals = {r["dataset_seed"]: r["goal_episodes"] for r in mine}
        planned_seeds = holding(part)
        lines += [
            f"## {part_name}: `{part.dataset_id}`",
            "",
            f"Planned: dataset seeds {', '.join(map(str, planned_seeds))} (of {part.dataset_seeds[0]}-{part.dataset_seeds[-1]}, those that "
            f"hold a goal episode: no offline learner can find a goal its data never shows) x training seeds 0-{part.training_seeds - 1}.",
            f"Dataset seeds with finished runs (goal episodes in each): {', '.join(f'{k} ({goals[k]})' for k in seeds)}.",
            "",
            f"| learner | runs | at {HALF} | at {TRAIN.steps} | held |",
            "|---|---|---|---|---|",
        ]
        for variant in part.variants:
            runs = [r for r in mine if r["variant"] == variant]
            if not runs:
                lines.append(f"| {variant} | 0 | - | - | - |")
                continue
            planned_runs = len(planned_seeds) * part.training_seeds
            for label, prefix in rows_of(variant):
                flags: dict[int, list[tuple[bool, bool, bool]]] = {}
                for r in runs:
                    result = outcomes(r, prefix)
                    if result is not None:
                        flags.setdefault(r["dataset_seed"], []).append(result)
                if not flags:
                    continue
                done = f"{len(runs)}" + (f" of {planned_runs}" if len(runs) < planned_runs else "")
                lines.append(f"| {label} | {done} | {cell(flags, 0)} | {cell(flags, 1)} | {cell(flags, 2)} |")
        lines.append("")
        lines += paired_lines(mine, part.variants[0], part)
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--parts", nargs="+", choices=list(PARTS), default=list(PARTS))
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--scratch", type=Path, default=Path("runs") / "gridworld-eq8")
    parser.add_argument("--report", action="store_true", help="only write results.md from the store")
    args = parser.parse_args()
    failures = []
    if not args.report:
        for part in args.parts:
            try:  # a failed run must not keep the next part from running; rerunning retries just the failed ones
                print(f"{part}: stored {run_part(part, args.workers, args.scratch)} runs")
            except RunsFailed as err:
                failures.append(f"{part}: {err}")
    text = report(read_store())
    write_atomic(RESULTS / "results.md", text + "\n")
    print(text)
    if failures:
        raise SystemExit("error: " + "; ".join(failures))


if __name__ == "__main__":
    main()
