"""Tables and curves of a Table-2 sweep's runs as far as they got, also while they are still training or were cut short.

`ma-offline sweep` writes its tables when runs finish; a paper-budget run (2e4
updates) can outlive a working session. This reads every run's progress.csv
under OUT/runs/ and writes OUT/progress.md (each run's last evaluation, its
step, raw and normalized return) and OUT/curves-progress-DATASET.png.

    python examples/paper_budget_report.py examples/results/mamujoco/paper-budget
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from learners.experiments.runs import plot_curves, slug
from ma_offline_envs.data import storage


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    out = parser.parse_args().out
    sweep = json.loads((out / "sweep.json").read_text())
    results, rows = [], []
    for progress in sorted(out.glob("runs/*/*/seed*/progress.csv")):
        config = json.loads((progress.parent / "config.json").read_text())
        dataset_id = config["run_identity"]["dataset"]
        meta = storage.read_metadata(dataset_id)
        lo, hi = meta["ref_min_score"], meta["ref_max_score"]
        history = list(csv.DictReader(progress.open()))
        curve = [(int(r["step"]), float(r["return_mean"]), float("nan"), 100 * (float(r["return_mean"]) - lo) / (hi - lo)) for r in history]
        label, seed = config.get("label", config["learner"]), config["run_identity"]["seed"]
        results.append({"group": dataset_id, "label": label, "seed": seed, "curve": curve})
        step, raw, _, norm = curve[-1]
        target = config["train"]["steps"]
        rows.append(f"| {label} | {seed} | {step} of {target} | {raw:.0f} | {norm:.1f} | {', '.join(f'{p[3]:.0f}' for p in curve)} |")
    text = [
        f"Made by `{sweep['command']}`; this table by `python examples/paper_budget_report.py {out}`.",
        "",
        f"Budget reached: each run's last evaluation ({sweep['config']['eval_episodes']} episodes) at the step shown, of the "
        f"{sweep['config']['steps']} planned (the release: 2e4 updates at batch 1024). Normalized = 100 * (R - random) / "
        "(expert - random) with the dataset's own references.",
        "",
        "| learner | seed | step reached | return | normalized | normalized at every evaluation |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    (out / "progress.md").write_text("\n".join(text))
    labels = list(dict.fromkeys(r["label"] for r in results))
    for dataset_id in dict.fromkeys(r["group"] for r in results):
        mine = [r for r in results if r["group"] == dataset_id]
        # Curves of different lengths: each label is drawn to its own last step.
        for label in labels:
            runs = [r for r in mine if r["label"] == label]
            if runs:
                shortest = min(len(r["curve"]) for r in runs)
                for r in runs:
                    r["curve"] = r["curve"][:shortest]
        plot_curves(
            out / f"curves-progress-{slug(dataset_id)}.png",
            mine,
            labels,
            title=f"{dataset_id} (as far as the runs got)",
            metric="normalized",
        )
    print("\n".join(text))


if __name__ == "__main__":
    main()
