"""Train the SAC behavior policies of the multi-agent MuJoCo datasets.

The paper's behavior policies are SAC on the single-agent task: "medium" is a
checkpoint from the middle of training, "expert" the final one. This recipe
trains SAC with sbx (the JAX sibling of stable-baselines3, ~2x faster here on
one CPU thread), evaluates a deterministic actor every ``--checkpoint-every``
steps and exports each checkpoint's actor as a safetensors file that
``ma_offline_envs`` runs with torch alone (no sbx or JAX needed to load a
dataset). Full training state is saved at every checkpoint so an interrupted
run resumes where it stopped.

An uninterrupted run is deterministic on a given CPU (a rerun reproduces every
checkpoint's bytes), which the medium-replay datasets rely on: their recipe
reruns this run to the medium checkpoint and checks the actor's sha256. A
resumed run is not (the environment's generator restarts unseeded), so a
policy meant for medium-replay must come from a run that never resumed. An
uninterrupted run also saves what it simulated (``simulation.npz``, MuJoCo's
data at every step), and ``select_policies.py`` caches the medium pick's
replay from it, so that this machine builds medium-replay without rerunning.

Usage (one single-thread process; see datasets/README.md)::

    python datasets/behavior/train_sac.py --task HalfCheetah-v5 --steps 300000

Needs the ``train`` extra: ``pip install -e '.[train]'``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

# One thread: two torch/XLA threads collapse when the other core is busy.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from safetensors.numpy import save_file  # noqa: E402
from sbx import SAC  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

# The SAC settings and the actor export live in the package: the medium-replay recipe reruns this run with them.
from ma_offline_envs.data.files import atomic_path  # noqa: E402
from ma_offline_envs.data.sac_replay import (  # noqa: E402
    SAC_LEARNING_STARTS,
    TRAINING_STREAM_FILE,
    RecordSimulation,
    export_actor,
    make_sac,
    save_training_stream,
)


def numpy_actor(tensors: dict[str, np.ndarray], obs: np.ndarray) -> np.ndarray:
    """The exported actor in numpy, used to evaluate exactly what ships."""
    x = obs.astype(np.float32)
    i = 0
    while f"hidden.{i}.weight" in tensors:
        x = np.maximum(x @ tensors[f"hidden.{i}.weight"].T + tensors[f"hidden.{i}.bias"], 0.0)
        i += 1
    return np.tanh(x @ tensors["mean.weight"].T + tensors["mean.bias"])


def evaluate(task: str, tensors: dict[str, np.ndarray], episodes: int, seed: int) -> list[float]:
    env = gym.make(task)
    returns = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(numpy_actor(tensors, obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return returns


class CheckpointAndEvaluate(BaseCallback):
    def __init__(self, args: argparse.Namespace, out: Path):
        super().__init__()
        self.args, self.out = args, out
        self.log_path = out / "checkpoints.jsonl"
        self.started = time.time()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.args.checkpoint_every == 0:
            self.checkpoint()
        return True

    def checkpoint(self) -> None:
        step = self.num_timesteps
        tensors = export_actor(self.model)
        returns = evaluate(self.args.task, tensors, self.args.eval_episodes, seed=10_000)
        actor_path = self.out / f"actor_{step:07d}.safetensors"
        with atomic_path(actor_path) as tmp:
            save_file(tensors, str(tmp))
        # Resume state: our own files, never loaded from untrusted sources.
        self.model.save(self.out / "model.tmp.zip")
        os.replace(self.out / "model.tmp.zip", self.out / "model.zip")
        self.model.save_replay_buffer(self.out / "replay_buffer.tmp.pkl")
        os.replace(self.out / "replay_buffer.tmp.pkl", self.out / "replay_buffer.pkl")
        record = {
            "step": step,
            "return_mean": float(np.mean(returns)),
            "return_std": float(np.std(returns)),
            "returns": returns,
            "wall_s": time.time() - self.started,
        }
        with open(self.log_path, "a") as f:
            f.write(json.dumps(record) + "\n")
        print(f"[{self.args.task}] step {step}: return {record['return_mean']:.1f} +- {record['return_std']:.1f}", flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, help="single-agent Gymnasium task, e.g. HalfCheetah-v5")
    parser.add_argument("--steps", type=int, default=300_000, help="total environment steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("datasets/behavior/runs"))
    args = parser.parse_args(argv)

    out = args.out / f"{args.task}-seed{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    if (out / "model.zip").exists():
        env = gym.make(args.task)
        model = SAC.load(out / "model.zip", env=env)
        model.load_replay_buffer(out / "replay_buffer.pkl")
        print(f"resuming {args.task} at step {model.num_timesteps}: not recording its simulation (a resumed run has no rerun)", flush=True)
        reset = False
    else:
        env = RecordSimulation(gym.make(args.task))  # passes everything through: the run is the one a rerun repeats
        model = make_sac(env, args.seed)
        reset = True
        (out / "config.json").write_text(
            json.dumps({**vars(args), "out": str(args.out), "algo": "sbx.SAC", "learning_starts": SAC_LEARNING_STARTS}, indent=2)
        )
    remaining = args.steps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=CheckpointAndEvaluate(args, out), reset_num_timesteps=reset)
    if isinstance(env, RecordSimulation):
        save_training_stream(out / TRAINING_STREAM_FILE, env.stream)
    print(f"[{args.task}] done", flush=True)


if __name__ == "__main__":
    sys.exit(main())
