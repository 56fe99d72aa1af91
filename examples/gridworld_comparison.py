"""The paper's motivating result (Fig. 1): CAST-BCQ vs centralized BCQ, I-BCQ and I-ICQ on the grid world.

Trains every learner and ablation (and CAST-BCQ's partners / joint-support
options) on cliffnav/random-v0 under dataset seeds 0-19, 5 training seeds on
each dataset that holds a goal episode (the others cannot be learned from and
count as failures), and on cliffnav/random-1000-v0 with 5 training seeds; it
evaluates every 250 updates and writes learning curves (PNG), results.md and
results.csv to examples/results/gridworld/ (per-run logs and checkpoints
under its runs/ folder, which resumes an interrupted comparison).

    python examples/gridworld_comparison.py [--steps 2000] [--seeds 5] [--dataset-seeds 20] [--workers 1]

`--report-only` trains nothing: it writes the tables and curves of the runs
that have finished (for a comparison cut short; the tables say how many ran).
"""

import argparse
from pathlib import Path

from learners.cli import run_and_report
from learners.experiments.gridworld import ComparisonConfig, finished_results, write_results

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "gridworld")
    parser.add_argument("--seeds", type=int, default=5, help="training seeds per dataset")
    parser.add_argument("--dataset-seeds", type=int, default=20, help="random-100 dataset seeds 0..K-1")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--eval-every", type=int, default=250)
    parser.add_argument("--eval-episodes", type=int, default=1, help="the grid world and the greedy policies are deterministic")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--variants", nargs="*", default=None, help="a subset of learners.experiments.gridworld.VARIANTS")
    parser.add_argument("--parts", nargs="*", default=None, help="random-100 and/or random-1000, in the order to run them")
    parser.add_argument("--report-only", action="store_true", help="tables and curves of the finished runs; train nothing")
    args = parser.parse_args()
    extra = {"variants": tuple(args.variants)} if args.variants else {}
    if args.parts:
        extra["parts"] = tuple(args.parts)
    settings = dict(
        seeds=args.seeds,
        dataset_seeds=tuple(range(args.dataset_seeds)),
        steps=args.steps,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        workers=args.workers,
        **extra,
    )
    if args.report_only:
        config = ComparisonConfig(**settings)
        write_results(args.out, finished_results(args.out, config), config)
        print((args.out / "results.md").read_text())
    else:
        run_and_report(args.out, **settings)
