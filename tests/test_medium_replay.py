"""Medium-replay datasets: the SAC run's stream recorded from MuJoCo's data, cut, cached, checked and split into partitions."""

import importlib.util
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import ma_offline_envs
from ma_offline_envs.behavior import shipped_card
from ma_offline_envs.data import recipes, sac_replay, storage
from ma_offline_envs.data.card import card_rows
from ma_offline_envs.data.sac_replay import RecordSimulation, RerunDivergedWarning, SimulationStream, partition_episodes
from ma_offline_envs.mamujoco import action_indices, parallel_env

HAS_SBX = importlib.util.find_spec("sbx") is not None
ROOT = Path(__file__).resolve().parents[1]


def record_random_run(scenario: str, episodes: int, steps: int, seed: int = 0) -> tuple[SimulationStream, list]:
    """A random-action run recorded by `RecordSimulation`, and the same run stepped live in every partition given."""
    recorder = RecordSimulation(gymnasium.make(f"{scenario}-v5"))
    rng = np.random.default_rng(seed)
    actions = []
    for ep in range(episodes):
        recorder.reset(seed=seed + ep)
        actions.append([])
        for _ in range(steps):
            action = np.clip(rng.normal(0, 2, recorder.action_space.shape), -1, 1).astype(np.float32)  # fast joints, contacts
            actions[-1].append(action)
            _, _, terminated, truncated, _ = recorder.step(action)
            if terminated or truncated:
                break
    return recorder.stream, actions


def same_stream(a: SimulationStream, b: SimulationStream) -> bool:
    return (
        [len(x) for x in a.actions] == [len(x) for x in b.actions]
        and all(np.array_equal(np.stack(x), np.stack(y)) for x, y in zip(a.actions, b.actions, strict=True))
        and all(np.array_equal(np.stack(x[f]), np.stack(y[f])) for x, y in zip(a.data, b.data, strict=True) for f in sac_replay.DATA_FIELDS)
        and (a.rewards, a.terminations, a.truncations) == (b.rewards, b.terminations, b.truncations)
    )


@pytest.mark.parametrize(("scenario", "partition"), [("Ant", "2x4"), ("Ant", "4x2"), ("Walker2d", "2x3"), ("Hopper", "3x1")])
def test_recorded_data_gives_the_partition_observations_bit_for_bit(scenario, partition):
    warnings.filterwarnings("ignore")
    stream, actions = record_random_run(scenario, episodes=2, steps=30)
    episodes = partition_episodes(scenario, partition, stream, max_steps=1000)
    live = parallel_env(scenario, partition, max_cycles=1000)
    indices = action_indices(scenario, partition)
    for ep, (episode, joint) in enumerate(zip(episodes, actions, strict=True)):
        observations, _ = live.reset(seed=ep)
        rows = {a: [o] for a, o in observations.items()}
        states = [live.state()]
        for action in joint:
            observations, rewards, *_ = live.step({a: action[i] for a, i in indices.items()})
            for a, o in observations.items():
                rows[a].append(o)
            states.append(live.state())
        assert len(episode) == len(joint) and set(episode.behavior.values()) == {sac_replay.REPLAY_LABEL}
        assert np.array_equal(episode.states, np.stack(states))
        for a in indices:
            assert np.array_equal(episode.observations[a], np.stack(rows[a]))
            assert np.array_equal(episode.actions[a], np.stack(joint)[:, indices[a]])


def test_keep_first_cuts_the_stream_and_truncates_the_cut_episode():
    stream, _ = record_random_run("HalfCheetah", episodes=3, steps=10)
    lengths = [len(a) for a in stream.actions]
    assert lengths == [10, 10, 10] and not any(any(t) for t in stream.truncations)
    stream.keep_first(14)
    assert [len(a) for a in stream.actions] == [10, 4] and stream.transitions == 14
    assert stream.truncations[1][-1] and not any(stream.truncations[1][:-1])
    assert all(len(v) == 5 for v in stream.data[1].values())  # one more data row than steps
    stream.keep_first(10)  # a cut at an episode's end keeps it whole and drops what follows
    assert [len(a) for a in stream.actions] == [10] and not stream.truncations[0][-1]


def test_the_cache_round_trips_and_a_rerun_that_does_not_reproduce_says_so(tmp_path, monkeypatch):
    monkeypatch.setenv("MA_OFFLINE_CACHE", str(tmp_path))
    stream, _ = record_random_run("Hopper", episodes=3, steps=15)
    stream.keep_first(stream.transitions - 2)
    calls = []

    def fake_rerun(gym_task, steps, seed, progress):
        calls.append(steps)
        return stream, "a" * 64

    monkeypatch.setattr(sac_replay, "rerun_sac", fake_rerun)
    with pytest.warns(RerunDivergedWarning, match="another run of the same recipe"):
        _, sha, recorded_by = sac_replay.medium_replay_stream("Hopper-v5", 100, 0, "b" * 64)
    assert sha == "a" * 64 and recorded_by == sac_replay.RERUN
    with warnings.catch_warnings():
        warnings.simplefilter("error", RerunDivergedWarning)
        first, _, _ = sac_replay.medium_replay_stream("Hopper-v5", 100, 0, "a" * 64)
        again, sha_again, _ = sac_replay.medium_replay_stream("Hopper-v5", 100, 0, "a" * 64)
    assert calls == [100, 100] and sha_again == "a" * 64 and len(list(tmp_path.rglob("*.npz"))) == 2  # the third read the cache
    assert [len(x) for x in first.actions] == [len(x) for x in stream.actions] and same_stream(first, again)


def test_a_build_records_whether_the_rerun_reproduced_the_medium_policy(tmp_path, monkeypatch):
    monkeypatch.setenv("MA_OFFLINE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    stream, _ = record_random_run("Hopper", episodes=2, steps=12)
    monkeypatch.setattr(sac_replay, "rerun_sac", lambda *a, **k: (stream, "c" * 64))
    dataset_id = "mamujoco/hopper-3x1/medium-replay-v0"
    with pytest.warns(RerunDivergedWarning):
        data = ma_offline_envs.load_dataset(dataset_id, progress=False)
    assert data.num_transitions == stream.transitions and set(data.episode_behavior["agent_0"]) == {sac_replay.REPLAY_LABEL}
    recipe = data.metadata["ma_offline_envs"]["recipe"]
    assert recipe["build_notes"]["sac_rerun"] == {"actor_sha256": "c" * 64, "reproduces_shipped_medium": False}
    assert recipe["episodes"] == data.num_episodes
    rows = dict(card_rows(data))
    assert rows["SAC rerun reproduced the medium policy"].startswith("no")


def test_a_training_recording_builds_medium_replay_without_a_rerun(tmp_path, monkeypatch):
    """The training run's own recording, cut at the medium step, is the build's stream, and the notes say so."""
    monkeypatch.setenv("MA_OFFLINE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    card = shipped_card("hopper-medium")
    stream, _ = record_random_run("Hopper", episodes=3, steps=10)
    sac_replay.save_training_stream(tmp_path / "simulation.npz", stream)

    def no_rerun(*args, **kwargs):
        raise AssertionError("a cached training recording must spare the rerun")

    monkeypatch.setattr(sac_replay, "rerun_sac", no_rerun)
    steps = 15  # a cut inside the second episode: 14 transitions
    sac_replay.seed_cache_from_training(tmp_path / "simulation.npz", "Hopper-v5", steps, card["seed"], card["sha256"])
    card["training_steps"] = steps  # a copy: the recipe reads the card at build time
    real_card = recipes.shipped_card
    monkeypatch.setattr(recipes, "shipped_card", lambda name: card if name == "hopper-medium" else real_card(name))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RerunDivergedWarning)
        data = ma_offline_envs.load_dataset("mamujoco/hopper-3x1/medium-replay-v0", progress=False)
    stream.keep_first(steps - 1)
    assert data.num_transitions == steps - 1 == stream.transitions and data.num_episodes == 2
    notes = data.metadata["ma_offline_envs"]["recipe"]["build_notes"]["sac_rerun"]
    assert notes == {"actor_sha256": card["sha256"], "reproduces_shipped_medium": True, "recorded_by": "training"}
    assert dict(card_rows(data))["SAC replay"].startswith("recorded by the training run itself")


@pytest.mark.skipif(not HAS_SBX, reason="needs the train extra (sbx)")
def test_train_sac_records_what_a_rerun_repeats(tmp_path, monkeypatch):
    """train_sac.py's recording, cut at a checkpoint past the warm-up, is the rerun's stream, and the actor is the file."""
    warnings.filterwarnings("ignore")
    monkeypatch.setenv("MA_OFFLINE_CACHE", str(tmp_path / "cache"))
    spec = importlib.util.spec_from_file_location("train_sac", ROOT / "datasets" / "behavior" / "train_sac.py")
    train_sac = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train_sac)
    steps = sac_replay.SAC_LEARNING_STARTS + 10
    args = ["--task", "Hopper-v5", "--steps", str(steps + 5), "--seed", "2", "--checkpoint-every", str(steps)]
    train_sac.main([*args, "--eval-episodes", "1", "--out", str(tmp_path)])
    run = tmp_path / "Hopper-v5-seed2"
    actor = storage.file_sha256(run / f"actor_{steps:07d}.safetensors")
    sac_replay.seed_cache_from_training(run / sac_replay.TRAINING_STREAM_FILE, "Hopper-v5", steps, 2, actor)
    recorded, sha, recorded_by = sac_replay.medium_replay_stream("Hopper-v5", steps, 2, actor)
    rerun, rerun_sha = sac_replay.rerun_sac("Hopper-v5", steps, seed=2)
    assert recorded_by == "training" and sha == rerun_sha == actor and same_stream(recorded, rerun)


def test_medium_replay_recipes_name_the_medium_policy_and_have_no_seed_variants():
    for task, (_, partition) in recipes.MAMUJOCO_TASKS.items():
        recipe = recipes.DATASETS[f"mamujoco/{task}-{partition}/medium-replay-v0"]
        card = shipped_card(f"{task}-medium")
        assert recipe.params["sac_steps"] == card["training_steps"] == recipe.progress_steps
        assert list(recipe.input_files()) == [f"ma_offline_envs/policies/{task}-medium.safetensors"]
        with pytest.raises(ValueError, match="no seed variants"):
            recipe.build(1, None, lambda: None)


@pytest.mark.skipif(not HAS_SBX, reason="needs the train extra (sbx)")
def test_a_sac_rerun_is_deterministic(tmp_path):
    """Two reruns just past the warm-up give the same actor bytes and the same stream: what the recipe relies on."""
    warnings.filterwarnings("ignore")
    steps = sac_replay.SAC_LEARNING_STARTS + 20
    first, sha = sac_replay.rerun_sac("Hopper-v5", steps, seed=0)
    second, sha_again = sac_replay.rerun_sac("Hopper-v5", steps, seed=0)
    assert sha == sha_again and first.transitions == second.transitions == steps - 1
    assert all(np.array_equal(np.stack(a), np.stack(b)) for a, b in zip(first.actions, second.actions, strict=True))
    assert all(np.array_equal(np.stack(a["qpos"]), np.stack(b["qpos"])) for a, b in zip(first.data, second.data, strict=True))
