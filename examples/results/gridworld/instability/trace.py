"""Trace CAST-BCQ's joint critic at one cell every 100 updates, with Eq. 8's Delta for "forward" and the greedy policies.

    python trace.py DATASET_SEED TRAIN_SEED X,Y ['{"hyperparameter": value}']

Delta_i(forward) is computed as the learner does for partners="policy" with both subteams
of N = 2: 1/2 [Q(f, pi_j) - Q(s, pi_j)] + 1/2 [Q(f, s) - Q(s, s)] (s = stay, the default).
"""

import json
import sys

import numpy as np
import torch

import learners
import ma_offline_envs
from learners import LearnerSpec

torch.set_num_threads(1)
dataset_seed, seed = int(sys.argv[1]), int(sys.argv[2])
cell = tuple(int(v) for v in sys.argv[3].split(","))
hyperparameters = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
data = ma_offline_envs.load_dataset("cliffnav/random-v0", seed=dataset_seed, progress=False)
learner = learners.make("cast-bcq", LearnerSpec.from_dataset(data), seed=seed, **hyperparameters)
rng = np.random.default_rng(seed)
here = {"agent_0": np.array([cell]), "agent_1": np.array([cell])}
obs, joint_obs = learner.encoder.stacked(here), learner.encoder.joint(here)


def reaches_goal() -> bool:
    position = np.array([0, 0])
    for _ in range(30):
        action = learner.act({"agent_0": position, "agent_1": position})
        position = position + np.array([action["agent_0"] - 1, action["agent_1"] - 1])
        if tuple(position) == (5, 3):
            return True
        if not (0 <= position[0] < 6 and 0 <= position[1] < 4):
            return False
    return False


def delta(q: torch.Tensor, policy: list[int], agent: int) -> float:
    value = (lambda mine, other: float(q[mine, other])) if agent == 0 else (lambda mine, other: float(q[other, mine]))
    partner = policy[1 - agent]
    return 0.5 * (value(2, partner) - value(1, partner)) + 0.5 * (value(2, 1) - value(1, 1))


print("step  Q(f,f) Q(f,s) Q(s,f) Q(s,s) | D0(f) D1(f) | Q~0(f) Q~1(f) | policy | reaches goal")
for step in range(1, 2001):
    learner.update(data.sample(128, rng).to_torch())
    if step % 100 == 0:
        with torch.no_grad():
            q = learner.combined(learner.joint_values(learner.q_joint, joint_obs))[0].view(3, 3)
            policy = learner.policy_actions(obs)[:, 0].tolist()
            q_ind = learner.q_individual(obs)[:, 0]
        print(
            f"{step:5d} {q[2, 2]:6.2f} {q[2, 1]:6.2f} {q[1, 2]:6.2f} {q[1, 1]:6.2f} | "
            f"{delta(q, policy, 0):5.2f} {delta(q, policy, 1):5.2f} | {q_ind[0, 2]:6.2f} {q_ind[1, 2]:6.2f} | {policy} | {reaches_goal()}"
        )
