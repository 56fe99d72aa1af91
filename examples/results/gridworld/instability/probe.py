"""Instability probe: CAST-BCQ variants on goal-holding 100-episode datasets; each run's success at every evaluation.

    python probe.py '{"label": ["cast-bcq", {"lr": 0.0003}]}' '[2, 3, 4, 5, 9]' '[0, 1]' [steps]

Prints per variant: final successes, successes at 1000 updates, and one string per run
(dataset seed major, training seed minor), 'x' = the greedy policy reached the goal at that
evaluation (every 250 updates, one episode: the grid world and the policy are deterministic);
for CAST-BCQ a second line the same for its joint-greedy control (the joint critic's greedy
joint action, evaluated on the same episodes).
The same runs as the comparison's (same seeds, batch 128), so overlapping variants match it.
"""

import json
import sys
import time

import torch

import learners
import ma_offline_envs
from learners import LearnerSpec, TrainConfig

torch.set_num_threads(1)
variants = json.loads(sys.argv[1])  # {label: [learner, {hyperparameters}]}
dataset_seeds, train_seeds = json.loads(sys.argv[2]), json.loads(sys.argv[3])
steps = int(sys.argv[4]) if len(sys.argv) > 4 else 2000
datasets = {k: ma_offline_envs.load_dataset("cliffnav/random-v0", seed=k, progress=False) for k in dataset_seeds}


def line(label: str, curves: list[str], seconds: float) -> str:
    final, at_1000 = sum(c[-1] == "x" for c in curves), sum(c[3] == "x" for c in curves)
    return f"{label:30s} final {final}/{len(curves)}  at 1000 {at_1000}  {' '.join(curves)}  {seconds:.0f}s"


for label, (name, hyperparameters) in variants.items():
    start, curves = time.time(), {"": [], "joint_greedy_": []}
    for k in dataset_seeds:
        for seed in train_seeds:
            learner = learners.make(name, LearnerSpec.from_dataset(datasets[k]), seed=seed, **hyperparameters)
            controls = "all" if "joint_greedy" in getattr(learner, "controls", dict)() else "off"
            config = TrainConfig(steps=steps, batch_size=128, eval_every=250, eval_episodes=1, seed=seed, controls=controls)
            history = learners.train(learner, datasets[k], config, learner_name=name)
            for prefix in curves if controls == "all" else [""]:
                curves[prefix].append("".join("x" if row[f"{prefix}success_rate"] == 1.0 else "." for row in history))
    print(line(label, curves[""], time.time() - start), flush=True)
    if curves["joint_greedy_"]:
        print(line("  its joint-greedy", curves["joint_greedy_"], time.time() - start), flush=True)
