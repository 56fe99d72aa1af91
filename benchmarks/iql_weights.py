"""IQL's actor weights min(exp(beta * A), 100) with and without its reward normalization (protocol amendment 4).

Trains IQL (cpu preset, one thread) on a dataset twice, `return_span` 0 (rewards
as stored) and 1000 (its paper's locomotion scale), and prints, at a few update
counts, the median |A| and the shares of weights at the clip and below 0.05 on
fixed probe rows. No evaluation, no score: only what the normalization does to
the weights.

    OMP_NUM_THREADS=1 python benchmarks/iql_weights.py --dataset mamujoco/hopper-3x1/medium-expert-v1
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import learners
import ma_offline_envs
from learners.common.offline import twin
from learners.iql import advantage_weights


def weight_summary(learner, probe) -> str:
    obs, _, actions = learner.views(probe)
    with torch.no_grad():
        q = twin(learner.q_target, torch.cat([obs, actions], dim=-1), learner.members).min(dim=0).values
        advantage = (q - learner.v(obs)[..., 0]).float()
        weights = advantage_weights(advantage, learner.config.beta, learner.config.max_weight)
    at_clip, small = (weights >= learner.config.max_weight).float().mean(), (weights < 0.05).float().mean()
    return f"median |A| {advantage.abs().median():.3f}, at the clip {at_clip:.3f}, below 0.05 {small:.3f}, mean {weights.mean():.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", default="mamujoco/hopper-3x1/medium-expert-v1")
    parser.add_argument("--at", type=int, nargs="+", default=[1000, 2000, 3000], help="update counts to report at")
    parser.add_argument("--probe-rows", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = ma_offline_envs.load_dataset(args.dataset)
    spec = learners.LearnerSpec.from_dataset(data)
    low, high = spec.return_range
    print(f"{args.dataset}: episode returns {low:.1f} to {high:.1f}; return_span 1000 scales rewards by {1000 / (high - low):.3f}")
    probe = data.sample(args.probe_rows, np.random.default_rng(10_000 + args.seed)).to_torch()
    for span in (0.0, 1000.0):
        learner = learners.make("iql", spec, seed=args.seed, preset="cpu", return_span=span, device="cpu")
        rng, start = np.random.default_rng(args.seed), time.process_time()
        for step in range(1, max(args.at) + 1):
            learner.update(data.sample(256, rng).to_torch())
            if step in args.at:
                spent = time.process_time() - start
                print(f"return_span {span:4.0f}, {step:5d} updates: {weight_summary(learner, probe)} ({spent:.0f} CPU-s)", flush=True)


if __name__ == "__main__":
    main()
