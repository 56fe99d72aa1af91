"""What CAST-BCQ's controls (vae_mode, joint_greedy) cost, as a share of a whole run, on one thread.

Measures, in CPU-seconds of this process (fair on a loaded machine): one update
of CAST-BCQ (the `cpu` preset, batch 256, `partners="joint"`), and one evaluation
episode of HalfCheetah 2x3 (1000 steps, it never terminates early: the worst
case) for the policy and for each control. Then projects, for a run of the
pre-registered benchmark's schedule (1e4 updates, evaluation every 1000 over 5
episodes, over 10 from 8000 on, controls at those three) and for the training
loop's defaults with `controls="all"`, the share of the run's CPU time that the
controls take. The issue's target: under 20%.

    OMP_NUM_THREADS=1 python benchmarks/controls_cost.py
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from learner_speed import synthetic  # the speed benchmark's random arrays in the task's spaces (run from benchmarks/)

import learners
from learners.common.evaluation import evaluate
from learners.common.training import TrainConfig

ENV = "ma_offline_envs/HalfCheetah-2x3-v0"
PROTOCOL = TrainConfig(steps=10_000, batch_size=256, eval_every=1000, eval_episodes=5, final_eval_from=8000, final_eval_episodes=10)
DEFAULTS_ALL = TrainConfig(steps=3000, batch_size=256, eval_every=250, eval_episodes=10, controls="all")


def cpu_seconds(work) -> float:
    start = time.process_time()
    work()
    return time.process_time() - start


def episodes_of(config: TrainConfig) -> tuple[int, int]:
    """(policy episodes, control episodes per control) over a run's evaluations."""
    steps = [s for s in range(config.eval_every, config.steps + 1, config.eval_every)]
    steps += [] if config.steps in steps else [config.steps]
    policy = sum(config.episodes_at(s) for s in steps)
    return policy, sum(config.episodes_at(s) for s in steps if config.controls_at(s))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=20, help="timed updates")
    parser.add_argument("--episodes", type=int, default=1, help="timed evaluation episodes per policy")
    args = parser.parse_args()
    torch.set_num_threads(1)
    dataset = synthetic(ENV, transitions=20_000)  # speed does not depend on the values
    spec = learners.LearnerSpec.from_dataset(dataset)
    learner = learners.make("cast-bcq", spec, seed=0, preset="cpu", device="cpu")
    rng = np.random.default_rng(0)
    learner.update(dataset.sample(256, rng).to_torch())  # warm-up
    update = cpu_seconds(lambda: [learner.update(dataset.sample(256, rng).to_torch()) for _ in range(args.updates)]) / args.updates
    per_episode = {"policy": cpu_seconds(lambda: evaluate(learner, ENV, args.episodes)) / args.episodes}
    for name, control in learner.controls().items():
        per_episode[name] = cpu_seconds(lambda control=control: evaluate(control, ENV, args.episodes)) / args.episodes
    print(f"CAST-BCQ (cpu preset, partners=joint) on {ENV}: {update:.3f} CPU-s per update (batch 256)")
    for name, seconds in per_episode.items():
        print(f"  one 1000-step episode, {name:<13} {seconds:6.2f} CPU-s")
    controls = sum(v for k, v in per_episode.items() if k != "policy")
    for label, config in (("benchmark protocol (controls at 8000-10000)", PROTOCOL), ("defaults, controls='all'", DEFAULTS_ALL)):
        policy_episodes, control_episodes = episodes_of(config)
        total = config.steps * update + policy_episodes * per_episode["policy"] + control_episodes * controls
        share = control_episodes * controls / total
        print(f"{label}: {config.steps} updates, {policy_episodes} policy episodes, {control_episodes} per control: "
              f"controls {100 * share:.1f}% of the run ({total / 3600:.2f} CPU-h)")  # fmt: skip


if __name__ == "__main__":
    main()
