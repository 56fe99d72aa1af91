"""Medium-replay data: what the SAC run that made a medium policy had collected by then, recorded by rerunning it.

D4RL's medium-replay datasets are the replay buffer of the SAC run up to the
medium checkpoint. Shipping buffers would cost tens to hundreds of MB per task;
instead the recipe reruns that run, with the settings that
``datasets/behavior/train_sac.py`` takes from this module (`make_sac`,
`XLA_FLAGS`), and stops it at the medium step. An uninterrupted sbx run is
deterministic on a CPU (a rerun reproduces every checkpoint's bytes), and the
recipe checks, rather than assumes, that the rerun is the run: the actor it
holds at that step is compared with the shipped medium file's sha256. Another
CPU or library version can compute other floats, and then the data is the
replay of another run of the same recipe, not of the one behind the shipped
file, and SAC runs of one recipe learn at different speeds (HalfCheetah's
rerun here was well behind the shipped run at the medium step; the cards
compare the two): the build
warns (`RerunDivergedWarning`) and the dataset's metadata says which it is
(``recipe.build_notes.sac_rerun``), as the card does.

While SAC runs, a wrapper records MuJoCo's data (``qpos``, ``qvel`` and the body
quantities some partitions observe) after every reset and step. Each
partition's observations are then computed by gymnasium-robotics' own
observation function from that exact simulator data, the bits a rollout in the
partition would have observed, so one rerun serves every partition of a task.
The recorded stream is cached (``~/.cache/ma_offline_envs/sac-replay``, or
``$MA_OFFLINE_CACHE``), for the task's other partitions.

Needs the ``train`` extra (sbx, stable-baselines3) at build time only.
"""

from __future__ import annotations

import hashlib
import os
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ma_offline_envs.data.dataset import Episode
from ma_offline_envs.data.files import atomic_path

SAC_LEARNING_STARTS = 10_000  # RL-Zoo's MuJoCo setting for SAC: uniformly random warm-up steps
# The fields of MuJoCo's data that gymnasium-robotics' observations read (obsk.build_obs and its extra_obs).
DATA_FIELDS = ("qpos", "qvel", "qfrc_actuator", "cvel", "cinert", "cfrc_ext")
REPLAY_LABEL = "medium-replay"  # every agent's behavior label: the SAC policy of the moment, no single level
TRAIN_EXTRA_HINT = "pip install -e '.[train]'"
# One XLA thread, as the behavior policies were trained: a run's floats may depend on how XLA splits its work.
XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
RERUN, TRAINING = "rerun", "training"  # who recorded a cached stream: a rerun of the run, or the run's own training
TRAINING_STREAM_FILE = "simulation.npz"  # in a train_sac.py run folder: what the uninterrupted run simulated


class RerunDivergedWarning(UserWarning):
    """The SAC rerun did not reproduce the shipped medium policy: its data is another run's replay, not that run's."""


def make_sac(env: gym.Env, seed: int) -> Any:
    """The behavior policies' SAC: sbx's defaults (RL-Zoo's for MuJoCo) with a 10k-step random warm-up."""
    if "jax" not in sys.modules:  # XLA reads its flags when jax starts
        os.environ.setdefault("XLA_FLAGS", XLA_FLAGS)
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
    try:
        from sbx import SAC
    except ImportError as error:
        raise ImportError(f"rerunning SAC needs sbx and stable-baselines3: {TRAIN_EXTRA_HINT}") from error
    return SAC("MlpPolicy", env, learning_starts=SAC_LEARNING_STARTS, seed=seed, verbose=0)


def export_actor(model: Any) -> dict[str, np.ndarray]:
    """Flax actor params -> torch-layout arrays (weight is out x in): the shipped policy files' layout.

    sbx's SquashedGaussianActor is Dense layers with ReLU, then a mean head and
    a log-std head; the deterministic action is tanh(mean).
    """
    params = model.policy.actor_state.params["params"]
    names = sorted(params, key=lambda n: int(n.split("_")[1]))
    *hidden, mean_head, _log_std_head = names
    tensors: dict[str, np.ndarray] = {}
    for i, name in enumerate(hidden):
        tensors[f"hidden.{i}.weight"] = np.asarray(params[name]["kernel"]).T.copy()
        tensors[f"hidden.{i}.bias"] = np.asarray(params[name]["bias"]).copy()
    tensors["mean.weight"] = np.asarray(params[mean_head]["kernel"]).T.copy()
    tensors["mean.bias"] = np.asarray(params[mean_head]["bias"]).copy()
    return {k: v.astype(np.float32) for k, v in tensors.items()}


def actor_sha256(tensors: dict[str, np.ndarray]) -> str:
    """sha256 of the safetensors file these tensors are saved as (what a shipped policy file's hash covers)."""
    from safetensors.numpy import save

    return hashlib.sha256(save(tensors)).hexdigest()


@dataclass
class SimulationStream:
    """A single-agent run's episodes as recorded: per episode, MuJoCo's data after the reset and every step."""

    data: list[dict[str, list[np.ndarray]]]  # per episode: field -> len(actions) + 1 arrays
    actions: list[list[np.ndarray]]
    rewards: list[list[float]]
    terminations: list[list[bool]]
    truncations: list[list[bool]]

    @property
    def transitions(self) -> int:
        return sum(len(a) for a in self.actions)

    def keep_first(self, transitions: int) -> None:
        """Cut the stream after `transitions` steps; a cut episode ends truncated, an episode left empty goes."""
        seen = 0
        for k, actions in enumerate(self.actions):
            if seen + len(actions) >= transitions:
                keep = transitions - seen
                del self.data[k + 1 :], self.actions[k + 1 :], self.rewards[k + 1 :]
                del self.terminations[k + 1 :], self.truncations[k + 1 :]
                if keep == 0:
                    for lists in (self.data, self.actions, self.rewards, self.terminations, self.truncations):
                        lists.pop()
                elif keep < len(actions):
                    self.data[k] = {f: v[: keep + 1] for f, v in self.data[k].items()}
                    self.actions[k], self.rewards[k] = self.actions[k][:keep], self.rewards[k][:keep]
                    self.terminations[k], self.truncations[k] = self.terminations[k][:keep], self.truncations[k][:keep]
                    self.truncations[k][-1] = not self.terminations[k][-1]
                return
            seen += len(actions)


class RecordSimulation(gym.Wrapper):
    """Records MuJoCo's data after every reset and step, and each step's action and outcome; changes nothing."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.stream = SimulationStream([], [], [], [], [])

    def _snapshot(self) -> dict[str, np.ndarray]:
        data = self.env.unwrapped.data
        return {f: np.array(getattr(data, f), copy=True) for f in DATA_FIELDS}

    def reset(self, **kwargs: Any):
        result = self.env.reset(**kwargs)
        s = self.stream
        s.data.append({f: [v] for f, v in self._snapshot().items()})
        s.actions.append([]), s.rewards.append([]), s.terminations.append([]), s.truncations.append([])
        return result

    def step(self, action: np.ndarray):
        obs, reward, terminated, truncated, info = self.env.step(action)
        s = self.stream
        for f, v in self._snapshot().items():
            s.data[-1][f].append(v)
        s.actions[-1].append(np.array(action, dtype=np.float32, copy=True))
        s.rewards[-1].append(float(reward))
        s.terminations[-1].append(bool(terminated))
        s.truncations[-1].append(bool(truncated) and not terminated)
        return obs, reward, terminated, truncated, info


def rerun_sac(gym_task: str, steps: int, seed: int, progress: Callable[[], None] = lambda: None) -> tuple[SimulationStream, str]:
    """Rerun SAC on `gym_task` to environment step `steps`: (the stream its replay buffer then holds, the actor's sha256).

    Stops where ``train_sac.py``'s checkpoint callback exported the actor at
    `steps` (before that step's transition is stored and trained on) and keeps
    the first ``steps - 1`` transitions: the buffer the checkpoint learned from.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    env = RecordSimulation(gym.make(gym_task))
    model = make_sac(env, seed)
    found: dict[str, str] = {}

    class StopAtCheckpoint(BaseCallback):
        def _on_step(self) -> bool:
            progress()
            if self.num_timesteps < steps:
                return True
            found["sha256"] = actor_sha256(export_actor(self.model))
            return False

    model.learn(steps, callback=StopAtCheckpoint())
    env.close()
    stream = env.stream
    stream.keep_first(steps - 1)
    return stream, found["sha256"]


def cache_dir() -> Path:
    return Path(os.environ.get("MA_OFFLINE_CACHE", Path.home() / ".cache" / "ma_offline_envs")) / "sac-replay"


def _cache_path(gym_task: str, steps: int, seed: int, expected_sha256: str) -> Path:
    return cache_dir() / f"{gym_task}-seed{seed}-step{steps}-for-{expected_sha256[:16]}.npz"


def _save_stream(path: Path, stream: SimulationStream, sha256: str, recorded_by: str = RERUN) -> None:
    lengths = np.array([len(a) for a in stream.actions], dtype=np.int64)
    arrays = {
        "actor_sha256": np.array(sha256),
        "recorded_by": np.array(recorded_by),
        "lengths": lengths,
        "actions": np.concatenate([np.stack(a) for a in stream.actions]),
        "rewards": np.concatenate([np.asarray(r, dtype=np.float64) for r in stream.rewards]),
        "terminations": np.concatenate([np.asarray(t, dtype=bool) for t in stream.terminations]),
        "truncations": np.concatenate([np.asarray(t, dtype=bool) for t in stream.truncations]),
    }
    for f in DATA_FIELDS:
        arrays[f"data_{f}"] = np.concatenate([np.stack(d[f]) for d in stream.data])  # len + 1 rows per episode
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def _load_stream(path: Path) -> tuple[SimulationStream, str, str]:
    with np.load(path, allow_pickle=False) as z:
        lengths = z["lengths"]
        ends, data_ends = np.cumsum(lengths), np.cumsum(lengths + 1)
        split = lambda a: np.split(a, ends[:-1])  # noqa: E731
        fields = {f: np.split(z[f"data_{f}"], data_ends[:-1]) for f in DATA_FIELDS}
        stream = SimulationStream(
            data=[{f: list(fields[f][k]) for f in DATA_FIELDS} for k in range(len(lengths))],
            actions=[list(a) for a in split(z["actions"])],
            rewards=[list(map(float, r)) for r in split(z["rewards"])],
            terminations=[list(map(bool, t)) for t in split(z["terminations"])],
            truncations=[list(map(bool, t)) for t in split(z["truncations"])],
        )
        recorded_by = str(z["recorded_by"]) if "recorded_by" in z.files else RERUN  # caches from before the field: reruns
        return stream, str(z["actor_sha256"]), recorded_by


def medium_replay_stream(
    gym_task: str, steps: int, seed: int, expected_sha256: str, progress: Callable[[], None] = lambda: None
) -> tuple[SimulationStream, str, str]:
    """`rerun_sac`'s (stream, actor sha256, recorded by), from the cache after a first build; warns if the actor is not `expected_sha256`.

    "recorded by" is ``rerun``, or ``training`` where the run's own training
    recorded the stream on this machine (`seed_cache_from_training`).
    """
    path = _cache_path(gym_task, steps, seed, expected_sha256)
    stream = sha256 = None
    recorded_by = RERUN
    if path.is_file():
        try:
            stream, sha256, recorded_by = _load_stream(path)
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a damaged cache entry: rerun
    if stream is None:
        stream, sha256 = rerun_sac(gym_task, steps, seed, progress)
        _save_stream(path, stream, sha256)
    if sha256 != expected_sha256:
        warnings.warn(
            f"rerunning SAC on {gym_task} (seed {seed}) to step {steps} gave an actor with sha256 {sha256}, not the "
            f"shipped medium policy's {expected_sha256}: this CPU or software stack computes other floats, so the data "
            "is the replay of another run of the same recipe, not of the one behind the shipped policy, and it may have "
            "learned faster or slower (the card compares their returns); the metadata records this",
            RerunDivergedWarning,
            stacklevel=2,
        )
    return stream, sha256, recorded_by


def save_training_stream(path: Path, stream: SimulationStream) -> None:
    """What a training run recorded (``train_sac.py``), for `seed_cache_from_training` once a checkpoint is picked."""
    _save_stream(path, stream, "", TRAINING)


def seed_cache_from_training(training_stream: Path, gym_task: str, steps: int, seed: int, actor_sha256: str) -> Path:
    """Cache the replay up to checkpoint `steps` from the training run's own recording, sparing this machine a rerun.

    The training run and a rerun are the same computation on the same machine
    (an uninterrupted sbx run is deterministic), so the first ``steps - 1``
    transitions of the recording are what `rerun_sac` would return; the build
    records that the stream came from training instead of a rerun.
    """
    stream, _, _ = _load_stream(training_stream)
    stream.keep_first(steps - 1)
    path = _cache_path(gym_task, steps, seed, actor_sha256)
    _save_stream(path, stream, actor_sha256, TRAINING)
    return path


def partition_episodes(scenario: str, partition: str, stream: SimulationStream, max_steps: int) -> list[Episode]:
    """The stream's episodes as the partition's agents observed them: observations from the recorded MuJoCo data."""
    from ma_offline_envs.mamujoco import action_indices, parallel_env

    indices = action_indices(scenario, partition)
    env = parallel_env(scenario, partition, max_cycles=max_steps)
    env.reset(seed=0)
    mamujoco = env.mamujoco_env
    data = mamujoco.single_agent_env.unwrapped.data
    episodes = []
    for k in range(len(stream.actions)):
        observations: dict[str, list[np.ndarray]] = {a: [] for a in indices}
        states = []
        for row in range(len(stream.actions[k]) + 1):
            for f in DATA_FIELDS:
                getattr(data, f)[...] = stream.data[k][f][row]
            for agent, obs in mamujoco._get_obs().items():
                observations[agent].append(obs)
            states.append(env.state())
        joint = np.stack(stream.actions[k]).astype(np.float32)
        episodes.append(
            Episode(
                index=k,
                seed=None,  # only the run's first reset is seeded; the others continue its generator
                behavior=dict.fromkeys(indices, REPLAY_LABEL),
                observations={a: np.asarray(v) for a, v in observations.items()},
                actions={a: joint[:, idx] for a, idx in indices.items()},
                rewards=np.asarray(stream.rewards[k], dtype=np.float64),
                terminations=np.asarray(stream.terminations[k], dtype=bool),
                truncations=np.asarray(stream.truncations[k], dtype=bool),
                states=np.asarray(states),
            )
        )
    env.close()
    return episodes
