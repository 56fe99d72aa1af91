"""Datasets of your own: recorded from any PettingZoo parallel environment, loaded by ID, trained on (issue 10)."""

import json
import warnings

import minari
import numpy as np
import pettingzoo
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv
from typer.testing import CliRunner

import learners
import ma_offline_envs
from ma_offline_envs import DataCollector, DatasetCorruptedError, create_dataset, load_dataset
from ma_offline_envs.cli import app
from ma_offline_envs.data import storage

runner = CliRunner()


class Rendezvous(ParallelEnv):
    """Two agents on a line of 5 cells must stand on the same cell: a third-party env, written here."""

    metadata = {"name": "rendezvous_v0", "render_modes": []}

    def __init__(self, size: int = 5, max_cycles: int = 8):
        self.size, self.max_cycles = size, max_cycles
        self.possible_agents = ["left", "right"]
        self.agents = []

    def observation_space(self, agent):
        return spaces.Box(0.0, float(self.size - 1), (2,), np.float32)

    def action_space(self, agent):
        return spaces.Discrete(3)  # 0 stay, 1 left, 2 right

    def _obs(self):
        return {a: np.array([self.position[a], self.position[b]], np.float32) for a, b in (("left", "right"), ("right", "left"))}

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self.position = {"left": 0, "right": self.size - 1}
        self.steps = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        for agent, action in actions.items():
            self.position[agent] = int(np.clip(self.position[agent] + (0, -1, 1)[int(action)], 0, self.size - 1))
        self.steps += 1
        met = self.position["left"] == self.position["right"]
        truncated = self.steps >= self.max_cycles and not met
        infos = {a: {"is_success": met} for a in self.agents}
        rewards = {a: 1.0 if met else -0.1 for a in self.agents}
        result = self._obs(), rewards, {a: met for a in self.agents}, {a: truncated for a in self.agents}, infos
        if met or truncated:
            self.agents = []
        return result


def make_rendezvous(**kwargs):
    return Rendezvous(**kwargs)


def test_a_7x5_grid_variant_end_to_end_through_the_public_api(minari_root, monkeypatch):
    dataset = create_dataset(
        "mine/cliff-7x5-random-v0",
        "ma_offline_envs/cliff_nav-v0",
        "random",
        episodes=60,
        seed=1,
        env_kwargs={"width": 7, "height": 5},
        reference_scores={"ref_min_score": -20.0, "ref_max_score": 5.0},
        progress=False,
    )
    again = load_dataset("mine/cliff-7x5-random-v0")
    assert again.num_episodes == 60 and again.env_kwargs == {"width": 7, "height": 5}
    assert again.observation_spaces["agent_0"] == spaces.MultiDiscrete([7, 5])
    assert again.default_actions == {"agent_0": 1, "agent_1": 1} and set(again.episode_behavior["agent_0"]) == {"uniform-random"}
    assert again.normalized_score(5.0) == pytest.approx(100.0)
    env = again.make_env()
    assert (env.width, env.height, env.goal) == (7, 5, (6, 4))

    made = []
    original = ma_offline_envs.make_parallel_env

    def recording(env_id, **kwargs):
        made.append(original(env_id, **kwargs))
        return made[-1]

    monkeypatch.setattr("learners.common.evaluation.make_parallel_env", recording)
    learner = learners.make("cast-bcq", learners.LearnerSpec.from_dataset(again), seed=0)
    history = learners.train(learner, again, learners.TrainConfig(steps=20, eval_every=10, eval_episodes=2), learner_name="cast-bcq")
    assert len(history) == 2 and made and all(e.width == 7 and e.height == 5 for e in made)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        recovered = minari.load_dataset("mine/cliff-7x5-random-v0").recover_environment()
    assert recovered.unwrapped.parallel_env.width == 7  # Minari's own tooling sees the variant too
    assert np.array_equal(dataset.rewards, again.rewards)


def test_third_party_env_records_loads_and_trains(minari_root):
    dataset = create_dataset(
        "mine/rendezvous-v0",
        "test_own_datasets:make_rendezvous",
        {"left": "random", "right": lambda obs, rng: 1},  # a mix: one random, one always stepping left
        episodes=30,
        env_kwargs={"size": 5},
        default_actions={"left": 0, "right": 0},
        progress=False,
    )
    loaded = load_dataset("mine/rendezvous-v0")
    assert loaded.agents == ["left", "right"] and loaded.num_episodes == 30
    assert set(loaded.episode_behavior["left"]) == {"uniform-random"} and set(loaded.episode_behavior["right"]) == {"<lambda>"}
    assert loaded.states.shape[1] == 4  # no state(): the agents' observations side by side
    assert loaded.episode_success is not None and np.array_equal(loaded.actions["right"], np.ones(loaded.num_transitions))
    for name in ("i-bcq", "cast-bcq"):
        learner = learners.make(name, learners.LearnerSpec.from_dataset(loaded), seed=0)
        history = learners.train(learner, loaded, learners.TrainConfig(steps=10, eval_every=5, eval_episodes=1), learner_name=name)
        assert np.isfinite(history[-1]["return_mean"]) and history[-1]["success_rate"] in (0.0, 1.0)
    assert dataset.num_transitions == loaded.num_transitions


def test_recordings_are_byte_identical_and_an_interrupted_one_leaves_nothing(minari_root, tmp_path, monkeypatch):
    digests = []
    for root in (tmp_path / "a", tmp_path / "b"):
        create_dataset("mine/same-v0", "ma_offline_envs/cliff_nav-v0", episodes=20, seed=5, root=root, progress=False)
        digests.append(storage.file_sha256(root / "mine" / "same-v0" / "data" / storage.DATA_FILE))
    assert digests[0] == digests[1]

    calls = []

    def explodes(observations, rng):
        calls.append(1)
        if len(calls) > 25:
            raise KeyboardInterrupt
        return {"agent_0": 2, "agent_1": 1}

    with pytest.raises(KeyboardInterrupt):
        create_dataset("mine/cut-v0", "ma_offline_envs/cliff_nav-v0", explodes, episodes=50, progress=False)
    assert "mine/cut-v0" not in [info.dataset_id for info in ma_offline_envs.list_datasets()]
    assert not (minari_root / "mine" / "cut-v0").exists()


def test_a_trained_learner_records_and_the_collector_wraps_any_loop(minari_root):
    source = load_dataset("cliffnav/random-v0", progress=False)
    learner = learners.make("i-bcq", learners.LearnerSpec.from_dataset(source), seed=0)
    recorded = create_dataset("mine/by-learner-v0", "ma_offline_envs/cliff_nav-v0", learner, episodes=3, progress=False)
    assert set(recorded.episode_behavior["agent_0"]) == {"IndependentBCQDiscrete"}

    collector = DataCollector(pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0"), {"agent_0": "east", "agent_1": "north"})
    observations, _ = collector.reset(seed=0)
    while collector.agents:
        y = observations["agent_1"][1]
        observations, *_ = collector.step({"agent_0": 2, "agent_1": 2 if y < 3 else 1})
    (episode,) = collector.episodes
    assert episode.success and episode.behavior == {"agent_0": "east", "agent_1": "north"} and len(episode) == 5


def test_clear_errors_for_what_cannot_be_recorded_or_encoded(minari_root):
    class DictObservations(Rendezvous):
        def observation_space(self, agent):
            return spaces.Dict({"me": spaces.Discrete(5)})

    with pytest.raises(ValueError, match="default_action"):
        create_dataset("mine/no-default-v0", Rendezvous(), episodes=2, progress=False)
    with pytest.warns(UserWarning, match="cannot rebuild"):
        with pytest.raises(ValueError, match="default_actions lacks"):
            create_dataset("mine/partial-v0", Rendezvous(), episodes=2, default_actions={"left": 0}, progress=False)
    spec = learners.LearnerSpec(
        ["left", "right"],
        {a: DictObservations().observation_space(a) for a in ("left", "right")},
        {a: spaces.Discrete(3) for a in ("left", "right")},
        spaces.Box(0, 1, (2,)),
        {"left": 0, "right": 0},
    )
    with pytest.raises(TypeError, match="Dict.*flatten"):
        learners.make("i-bcq", spec)


def test_metadata_schema_is_checked_on_load(minari_root):
    load_dataset("cliffnav/random-v0", progress=False)
    path = minari_root / "cliffnav" / "random-v0" / "data" / "metadata.json"
    meta = json.loads(path.read_text())
    del meta["ma_offline_envs"]["env_kwargs"]
    path.write_text(json.dumps(meta))
    with pytest.raises(DatasetCorruptedError, match=r"lacks \['env_kwargs'\]"):
        load_dataset("cliffnav/random-v0")


def test_recipe_datasets_say_which_grid_they_were_recorded_on(minari_root):
    dataset = load_dataset("cliffnav/random-v0", progress=False)
    assert dataset.env_kwargs == {"width": 6, "height": 4, "start": [0, 0], "goal": [5, 3], "max_cycles": 30}
    assert dataset.make_env().max_cycles == 30


def test_cli_create(minari_root):
    result = runner.invoke(
        app,
        [
            "create",
            "ma_offline_envs/cliff_nav-v0",
            "--id",
            "mine/cli-v0",
            "--episodes",
            "5",
            "--env-kwarg",
            "width=8",
            "--env-kwarg",
            "max_cycles=12",
        ],
    )
    assert result.exit_code == 0, result.output
    assert load_dataset("mine/cli-v0").env_kwargs == {"width": 8, "max_cycles": 12}
    bad = runner.invoke(app, ["create", "ma_offline_envs/cliff_nav-v0", "--id", "../x-v0", "--episodes", "5"])
    assert bad.exit_code == 1 and "is not a dataset ID" in bad.output


def test_cli_create_with_a_trained_run(minari_root, tmp_path):
    run = tmp_path / "run"
    trained = runner.invoke(
        app, ["train", "i-bcq", "cliffnav/random-v0", "--steps", "4", "--eval-every", "2", "--eval-episodes", "1", "--out", str(run)]
    )
    assert trained.exit_code == 0, trained.output
    result = runner.invoke(
        app, ["create", "ma_offline_envs/cliff_nav-v0", "--id", "mine/from-run-v0", "--episodes", "3", "--policy", str(run)]
    )
    assert result.exit_code == 0, result.output
    assert set(load_dataset("mine/from-run-v0").episode_behavior["agent_0"]) == {"IndependentBCQDiscrete"}
