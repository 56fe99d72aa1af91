"""Multi-agent MuJoCo datasets: behavior policies, recipes (tiny builds), and splitting single-agent Minari data."""

import functools
import importlib.util
import json
import shutil
import warnings
from dataclasses import replace
from pathlib import Path

import gymnasium
import minari
import numpy as np
import pettingzoo
import pytest
from gymnasium_robotics import mamujoco_v1
from minari.data_collector import EpisodeBuffer

import ma_offline_envs
from ma_offline_envs import behavior
from ma_offline_envs.behavior import ACTION_NOISE_STD, POLICY_DIR, RANDOM, load_policy, policy_card
from ma_offline_envs.data import recipes, storage
from ma_offline_envs.data.collect import episode_seeds
from ma_offline_envs.data.recipes import MAMUJOCO_TASKS, MORE_PARTITIONS, SCENARIOS, balanced_assignments, mamujoco_episodes
from ma_offline_envs.mamujoco import action_indices, agent_conf

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [task for task in MAMUJOCO_TASKS if (behavior.POLICY_DIR / f"{task}-expert.json").is_file()]
KINDS = ("medium-expert", "medium", "expert", "random")
# (task, partition) of every dataset family: the paper's three, then the later papers' partitions.
FAMILIES = [(task, p) for task, (_, p) in MAMUJOCO_TASKS.items()] + [
    (t, p) for t, parts in MORE_PARTITIONS.items() if recipes.policies_shipped(t) for p in parts
]
# Tiny builds: every family's random data, every kind on the paper's tasks, medium-expert on the others.
TINY = (
    [(task, p, "random") for task, p in FAMILIES]
    + [(task, MAMUJOCO_TASKS[task][1], kind) for task in SHIPPED for kind in KINDS if kind != "random"]
    + [(task, p, "medium-expert") for task, p in FAMILIES[len(MAMUJOCO_TASKS) :]]
)


@functools.cache
def tiny(task: str, partition: str, kind: str, episodes: int = 4, max_steps: int = 25) -> tuple:
    return tuple(mamujoco_episodes(task, kind, seed=0, episodes=episodes, max_steps=max_steps, partition=partition))


def gymnasium_robotics_env(task: str, partition: str):
    scenario = SCENARIOS[task]
    return mamujoco_v1.parallel_env(scenario, agent_conf(scenario, partition))


# --- IDs -------------------------------------------------------------------
# Every version of each family: v0, and the version of a task's revised policies once they ship.
VERSIONS = {
    (task, p): [0] + [v for t, (v, _) in recipes.POLICY_REVISIONS.items() if t == task and recipes.revision_shipped(t)]
    for task, p in FAMILIES
}


def test_mamujoco_ids_follow_one_pattern():
    ids = {i for i in recipes.DATASETS if i.startswith("mamujoco/")}
    expected = {f"mamujoco/{task}-{p}/{kind}-v{v}" for task, p in FAMILIES for v in VERSIONS[task, p] for kind in (*KINDS, "medium-replay")}
    assert ids == expected and "mamujoco/halfcheetah-2x3/medium-expert-v0" in ids
    for dataset_id in ids:
        recipe = recipes.DATASETS[dataset_id]
        replay = "/medium-replay-v" in dataset_id
        assert recipe.episodes == (None if replay else 1000) and recipe.params["max_steps"] == 1000
        assert gymnasium.spec(recipe.env_id) and recipe.pettingzoo_env_id in pettingzoo.parallel_registry
    assert recipes.DATASETS["mamujoco/hopper-3x1/expert-v0"].params["action_noise_std"] == ACTION_NOISE_STD


def test_seed_variant_ids():
    recipe = recipes.DATASETS["mamujoco/walker2d-2x3/medium-expert-v0"]
    assert recipe.variant_id(3) == "mamujoco/walker2d-2x3/medium-expert-seed3-v0"
    assert recipes.resolve("mamujoco/walker2d-2x3/medium-expert-seed3-v0") == (recipe, 3)


# --- behavior assignments --------------------------------------------------
def test_balanced_assignments_cover_every_combination_equally():
    rng = np.random.default_rng(0)
    three = balanced_assignments(["a", "b", "c"], ("medium", "expert"), 1000, rng)
    combos = [tuple(d.values()) for d in three]
    assert len(set(combos)) == 8 and all(combos.count(c) == 125 for c in set(combos))
    assert len({tuple(tuple(d.values()) for d in three[i : i + 8]) for i in range(0, 64, 8)}) > 1  # shuffled, not one order repeated
    odd = [tuple(d.values()) for d in balanced_assignments(["a", "b"], ("medium", "expert"), 10, rng)]
    assert sorted(odd.count(c) for c in set(odd)) == [2, 2, 3, 3]


@pytest.mark.skipif(not SHIPPED, reason="no MuJoCo behavior policy shipped")
def test_medium_expert_labels_every_agent_and_balances_assignments():
    episodes = tiny(SHIPPED[0], MAMUJOCO_TASKS[SHIPPED[0]][1], "medium-expert", episodes=8, max_steps=5)
    combos = [tuple(ep.behavior.values()) for ep in episodes]
    assert all(combos.count(c) == 2 for c in {("medium", "medium"), ("medium", "expert"), ("expert", "medium"), ("expert", "expert")})
    assert [ep.seed for ep in episodes] == episode_seeds(0, 8)


# --- the stored data is what the environment does -----------------------
@pytest.mark.parametrize("task, partition, kind", TINY)
def test_replaying_seed_and_actions_in_pettingzoo_gives_the_stored_episode(task, partition, kind):
    scenario = SCENARIOS[task]
    env = pettingzoo.make("parallel", f"ma_offline_envs/{scenario}-{partition}-v0")
    episodes = tiny(task, partition, kind)[:3]
    if scenario == "Walker2d":  # the observations were not derived from the state, which clips joint velocities at 10
        fastest = max(np.abs(ep.observations[a]).max() for ep in episodes for a in ep.observations)
        assert fastest > 10 >= max(np.abs(ep.states).max() for ep in episodes)
    for ep in episodes:
        obs, _ = env.reset(seed=ep.seed)
        assert all(np.array_equal(obs[a], ep.observations[a][0]) for a in env.possible_agents)
        for t in range(len(ep)):
            obs, rewards, terminated, _, _ = env.step({a: ep.actions[a][t] for a in env.possible_agents})
            # Walker2d: the state clips joint velocities, the observations do not; both are stored as the env gives them.
            assert all(np.array_equal(obs[a], ep.observations[a][t + 1]) for a in env.possible_agents)
            assert np.array_equal(env.state(), ep.states[t + 1])
            assert rewards["agent_0"] == ep.rewards[t] and any(terminated.values()) == ep.terminations[t]
        assert ep.terminations[-1] or ep.truncations[-1]


@pytest.mark.parametrize("task, partition, kind", TINY)
def test_agents_actions_are_gymnasium_robotics_split_of_the_behavior_action(task, partition, kind):
    """Regenerate each step's single-agent action from the seed and split it with gymnasium-robotics' own map."""
    theirs = gymnasium_robotics_env(task, partition)
    space = theirs.single_agent_env.action_space
    policies = {} if kind == "random" else {level: load_policy(task, level) for level in ("medium", "expert")}
    for ep in tiny(task, partition, kind)[:2]:
        rng = np.random.default_rng(ep.seed)
        for t in range(len(ep)):
            if kind == "random":
                expected = rng.uniform(space.low, space.high).astype(np.float32)
            else:
                means = {level: p.mean_action(ep.states[t : t + 1])[0] for level, p in policies.items()}
                parts = {a: theirs.map_global_action_to_local_actions(means[ep.behavior[a]])[a] for a in theirs.possible_agents}
                mean = theirs.map_local_actions_to_global_action(parts)
                expected = np.clip(mean + ACTION_NOISE_STD * rng.standard_normal(mean.shape), space.low, space.high).astype(np.float32)
            local = theirs.map_global_action_to_local_actions(expected)
            assert all(np.array_equal(ep.actions[a][t], local[a]) for a in theirs.possible_agents)


@pytest.mark.skipif(not SHIPPED, reason="no MuJoCo behavior policy shipped")
def test_an_episode_does_not_depend_on_the_batch_it_ran_in():
    task = SHIPPED[0]
    alone = mamujoco_episodes(task, "medium-expert", seed=0, episodes=4, max_steps=25, slots=1)
    for a, b in zip(alone, tiny(task, MAMUJOCO_TASKS[task][1], "medium-expert"), strict=True):
        assert a.behavior == b.behavior and np.array_equal(a.states, b.states)
        assert all(np.array_equal(a.actions[k], b.actions[k]) for k in a.actions)


# --- tiny datasets through build_dataset --------------------------------
@pytest.fixture
def tiny_recipe(monkeypatch):
    """The recipe of `dataset_id`, registered with 4 episodes of 20 steps."""

    def make(dataset_id: str) -> recipes.Recipe:
        recipe = recipes.DATASETS[dataset_id]
        small = replace(recipe, episodes=4, build=functools.partial(recipe.build, max_steps=20))
        monkeypatch.setitem(recipes.DATASETS, dataset_id, small)
        return small

    return make


@pytest.mark.skipif(not SHIPPED, reason="no MuJoCo behavior policy shipped")
def test_tiny_build_round_trips_with_its_metadata(tiny_recipe, tmp_path):
    task = SHIPPED[0]
    scenario, partition = MAMUJOCO_TASKS[task]
    dataset_id = f"mamujoco/{task}-{partition}/medium-expert-v0"
    tiny_recipe(dataset_id)
    data = ma_offline_envs.load_dataset(dataset_id, progress=False)
    assert data.num_episodes == 4 and data.num_transitions == 80 and data.agents == list(action_indices(scenario, partition))
    assert data.pettingzoo_env_id == f"ma_offline_envs/{scenario}-{partition}-v0"
    assert all(not v.any() for v in data.default_actions.values())
    assert data.states.shape[1] == gymnasium.make(f"{scenario}-v5").observation_space.shape[0]
    refs = data.reference_scores
    assert refs["ref_min_score"] == policy_card(task, RANDOM)["evaluation"]["behavior"]["return_mean"]
    assert refs["ref_max_score"] == policy_card(task, "expert")["evaluation"]["behavior"]["return_mean"]
    assert refs["d4rl_v2_expert_score"] == recipes.D4RL_V2_SCORES[task][1]
    assert data.normalized_score(refs["ref_max_score"]) == pytest.approx(100.0)
    assert data.episode_seeds == episode_seeds(0, 4)
    assert {tuple(data.episode_behavior[a][i] for a in data.agents) for i in range(4)} == {
        ("medium", "medium"),
        ("medium", "expert"),
        ("expert", "medium"),
        ("expert", "expert"),
    }
    assert data.metadata["ma_offline_envs"]["recipe"]["params"]["assignment"].startswith("balanced")
    md = minari.load_dataset(dataset_id)
    assert md.total_steps == 80 and md.recover_environment().spec.id == f"ma_offline_envs/{scenario}-{partition}-Joint-v0"
    again = ma_offline_envs.build_dataset(dataset_id, root=tmp_path, progress=False)
    assert storage.file_sha256(again / "data" / storage.DATA_FILE) == data.metadata["ma_offline_envs"]["checksum"]["digest"]


@pytest.mark.skipif(not SHIPPED, reason="no MuJoCo behavior policy shipped")
def test_a_build_from_other_policy_bytes_is_stale(tiny_recipe, tmp_path, monkeypatch, request):
    """Swapping one policy file's bytes after a build makes the local copy a named, rebuildable error."""
    task = SHIPPED[0]
    _, partition = MAMUJOCO_TASKS[task]
    dataset_id = f"mamujoco/{task}-{partition}/medium-expert-v0"
    policies = tmp_path / "policies"
    shutil.copytree(POLICY_DIR, policies)
    monkeypatch.setattr(recipes, "POLICY_DIR", policies)
    monkeypatch.setattr(behavior, "POLICY_DIR", policies)
    behavior.load_shipped_policy.cache_clear()  # policies are cached per process: read them from the copy, and forget them after
    request.addfinalizer(behavior.load_shipped_policy.cache_clear)
    tiny_recipe(dataset_id)
    data = ma_offline_envs.load_dataset(dataset_id, progress=False)
    recorded = data.metadata["ma_offline_envs"]["recipe"]["input_files"]
    expert_file = f"ma_offline_envs/policies/{task}-expert.safetensors"
    assert recorded[expert_file] == policy_card(task, "expert")["sha256"]
    assert set(recorded) == {expert_file, f"ma_offline_envs/policies/{task}-medium.safetensors"}

    shutil.copyfile(policies / f"{task}-medium.safetensors", policies / f"{task}-expert.safetensors")  # other bytes
    with pytest.raises(ma_offline_envs.data.StaleDatasetError, match="stale") as err:
        ma_offline_envs.load_dataset(dataset_id, progress=False)
    assert dataset_id in str(err.value) and f"ma-offline build {dataset_id} --force" in str(err.value)
    assert f"{task}-expert.safetensors" in str(err.value) and f"{task}-medium.safetensors" not in str(err.value)

    behavior.load_shipped_policy.cache_clear()  # as a new process would
    ma_offline_envs.build_dataset(dataset_id, force=True, progress=False)  # the rebuild takes the new bytes
    rebuilt = ma_offline_envs.load_dataset(dataset_id, progress=False)
    assert rebuilt.metadata["ma_offline_envs"]["recipe"]["input_files"][expert_file] == storage.file_sha256(
        policies / f"{task}-expert.safetensors"
    )
    assert rebuilt.metadata["ma_offline_envs"]["checksum"]["digest"] != data.metadata["ma_offline_envs"]["checksum"]["digest"]


@pytest.mark.skipif(not SHIPPED, reason="no MuJoCo behavior policy shipped")
def test_a_build_without_a_record_of_its_policies_is_stale(tiny_recipe, minari_root):
    """Copies built before the policies' sha256 were recorded are caught too, by `load_dataset` and `ma-offline doctor`."""
    from typer.testing import CliRunner

    from ma_offline_envs.cli import app

    task = SHIPPED[0]
    dataset_id = f"mamujoco/{task}-{MAMUJOCO_TASKS[task][1]}/expert-v0"
    tiny_recipe(dataset_id)
    ma_offline_envs.build_dataset(dataset_id, progress=False)
    path = storage.dataset_dir(dataset_id) / "data" / "metadata.json"
    metadata = json.loads(path.read_text())
    del metadata["ma_offline_envs"]["recipe"]["input_files"]
    metadata["ma_offline_envs"]["checksum"]["metadata_digest"] = storage.manifest_digest(metadata)  # an old, consistent copy
    path.write_text(json.dumps(metadata))
    with pytest.raises(ma_offline_envs.data.StaleDatasetError, match="no record"):
        ma_offline_envs.load_dataset(dataset_id, progress=False)
    result = CliRunner().invoke(app, ["doctor"])
    assert result.exit_code == 1 and "stale" in result.output


# --- shipped policies ------------------------------------------------------
ALL_SHIPPED = [task for task in behavior.TASKS if recipes.policies_shipped(task)]


# (task, medium stem, expert stem) of every shipped pick: the first, and each revision.
PICKS = [(task, behavior.policy_name(task, "medium"), behavior.policy_name(task, "expert")) for task in ALL_SHIPPED] + [
    (task, stems["medium"], stems["expert"]) for task, (_, stems) in recipes.POLICY_REVISIONS.items() if recipes.revision_shipped(task)
]


@pytest.mark.parametrize(("task", "medium_stem", "expert_stem"), PICKS)
def test_shipped_policies_and_their_cards(task, medium_stem, expert_stem):
    expert, medium = behavior.shipped_card(expert_stem), behavior.shipped_card(medium_stem)
    for card in (expert, medium):
        path = behavior.POLICY_DIR / f"{card['name']}.safetensors"
        assert path.stat().st_size < 1_000_000 and storage.file_sha256(path) == card["sha256"]
        assert card["algorithm"] == "sbx SAC" and card["action_noise_std"] == ACTION_NOISE_STD
        assert card["seed"] == card["training_config"]["seed"] == expert["seed"] and card["task"] == behavior.TASKS[task]
        assert card["evaluation"]["episodes"] >= 10 and {"deterministic", "behavior"} <= set(card["evaluation"])
        assert (ROOT / card["source_checkpoint"]).name == f"actor_{card['training_steps']:07d}.safetensors"
        assert (ROOT / "datasets" / "cards" / "policies" / f"{card['name']}.md").is_file()
    assert medium["training_steps"] < expert["training_steps"]
    assert expert["training_steps"] == expert["run_steps"] or expert["selection"].startswith("the checkpoint of the highest")
    # the selection rule on the yardstick the card says it used (HalfCheetah's and Hopper's predate the screening)
    yardstick = "screening_evaluation" if "screening_evaluation" in medium else "training_evaluation"
    assert 1 / 3 <= medium[yardstick]["return_mean"] / expert[yardstick]["return_mean"] <= 1 / 2
    # and "roughly a third to a half" over the cards' 100 evaluation episodes (Walker2d's first medium was 0.18)
    deterministic = {level: card["evaluation"]["deterministic"]["return_mean"] for level, card in [("m", medium), ("e", expert)]}
    assert 0.3 <= deterministic["m"] / deterministic["e"] <= 0.55
    random_return = policy_card(task, RANDOM)["evaluation"]["behavior"]["return_mean"]
    assert random_return < medium["evaluation"]["behavior"]["return_mean"] < expert["evaluation"]["behavior"]["return_mean"]


MEDIUM_EXPERT = [i for i, r in recipes.DATASETS.items() if i.startswith("mamujoco/") and "/medium-expert-" in i]
LATEST_MEDIUM_EXPERT = [f"mamujoco/{task}-{p}/medium-expert-v{max(VERSIONS[task, p])}" for task, p in FAMILIES]


def policy_returns(dataset_id: str, evaluation: str) -> dict[str, float]:
    """The medium and expert cards' mean return, "deterministic" or "behavior" (with the action noise), for a dataset."""
    files = recipes.DATASETS[dataset_id].params["behavior_policies"]
    cards = {level: json.loads((POLICY_DIR / f"{Path(path).stem}.json").read_text()) for level, path in files.items()}
    return {level: card["evaluation"][evaluation]["return_mean"] for level, card in cards.items()}


@pytest.mark.parametrize(
    ("dataset_id", "evaluation"),
    [(i, "deterministic") for i in MEDIUM_EXPERT] + [(i, "behavior") for i in LATEST_MEDIUM_EXPERT],
)
def test_medium_expert_datasets_have_a_clear_medium_expert_gap(dataset_id, evaluation):
    """Medium/expert return in [0.3, 0.55]: deterministic for every dataset, and with the behavior noise for the
    latest version of each family (hopper-3x1 v0's noisy ratio was 0.67, hence its r1 policies and v1)."""
    returns = policy_returns(dataset_id, evaluation)
    assert 0.3 <= returns["medium"] / returns["expert"] <= 0.55, returns
    files = recipes.DATASETS[dataset_id].params["behavior_policies"]
    assert set(recipes.DATASETS[dataset_id].input_files()) == set(files.values())


@pytest.mark.skipif(not SHIPPED, reason="no MuJoCo behavior policy shipped")
def test_behavior_policy_is_batched_and_adds_clipped_noise():
    policy = load_policy(SHIPPED[0], "expert")
    states = np.random.default_rng(0).standard_normal((300, policy.observation_dim))
    mean = policy.mean_action(states)
    assert mean.shape == (300, policy.action_dim) and mean.dtype == np.float64
    whole = policy.act(states, np.random.default_rng(1), noise_std=0)
    for rows in (slice(0, 1), slice(5, 37), slice(100, 300)):  # a row's action does not depend on the rest of the batch
        assert np.array_equal(policy.act(states[rows], np.random.default_rng(1), noise_std=0), whole[rows])
    actions = policy.act(states, np.random.default_rng(1))
    assert actions.dtype == np.float32 and np.all(np.abs(actions) <= 1)
    inside = np.abs(mean) < 0.5
    assert np.std((actions - mean)[inside]) == pytest.approx(ACTION_NOISE_STD, rel=0.05)
    per_row = policy.act(states[:3], [np.random.default_rng(s) for s in range(3)])
    assert np.array_equal(per_row[1], policy.act(states[1:2], [np.random.default_rng(1)])[0])
    with pytest.raises(ValueError, match="one generator per row"):
        policy.act(states[:3], [np.random.default_rng(0)])
    with pytest.raises(ValueError, match="states of shape"):
        policy.mean_action(states[:, :3])


def test_unknown_task_or_level_is_a_clear_error():
    with pytest.raises(ValueError, match="tasks with behavior policies"):
        load_policy("swimmer", "expert")
    with pytest.raises(ValueError, match="levels"):
        load_policy("hopper", "novice")


def load_select_policies():
    spec = importlib.util.spec_from_file_location("select_policies", ROOT / "datasets" / "behavior" / "select_policies.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_medium_selection_rule():
    module = load_select_policies()
    records = [{"step": s, "screen_mean": r} for s, r in [(20, 100.0), (40, 330.0), (60, 420.0), (80, 480.0), (100, 1000.0)]]
    medium, expert = module.select(records, 100)
    assert (medium["step"], expert["step"]) == (60, 100)
    with pytest.raises(ValueError, match="no checkpoint has a return within"):
        module.select([{"step": 20, "screen_mean": 100.0}, {"step": 100, "screen_mean": 1000.0}], 100)


def test_the_best_expert_rule_takes_the_peak_and_an_earlier_medium():
    """A run that collapses late (Hopper seed 1): the peak is the expert, medium comes from before it."""
    module = load_select_policies()
    curve = [(20, 500.0), (40, 1300.0), (60, 3200.0), (80, 1250.0), (100, 1200.0)]
    records = [{"step": s, "screen_mean": r} for s, r in curve]
    medium, expert = module.select(records, 100, "best")
    assert (medium["step"], expert["step"]) == (40, 60)  # 80 is as close to 40% of 3200, but after the expert
    assert [r["step"] for r in module.select(records, 100, "final")] == [20, 100]  # the final rule: the collapsed run
    with pytest.raises(ValueError, match="unknown expert rule"):
        module.select(records, 100, "latest")


def test_screening_measures_each_checkpoint(tmp_path, monkeypatch):
    """The selection's yardstick runs the checkpoint files themselves: the shipped expert outscores the medium."""
    module = load_select_policies()
    run = tmp_path / "Hopper-v5-seed0"
    run.mkdir()
    for step, level in [(10, "medium"), (20, "expert")]:
        shutil.copyfile(POLICY_DIR / f"hopper-{level}.safetensors", run / f"actor_{step:07d}.safetensors")
    monkeypatch.setattr(module, "RUNS", tmp_path)
    screened = module.screen("hopper", [{"step": 10}, {"step": 20}], episodes=2)
    assert [r["step"] for r in screened] == [10, 20]
    assert screened[1]["screen_mean"] > screened[0]["screen_mean"] > 0
    assert module.screen("hopper", [{"step": 10}], episodes=2)[0]["screen_mean"] == screened[0]["screen_mean"]


# --- splitting single-agent Minari datasets ------------------------------
def single_agent_minari(dataset_id: str, task: str, episodes: int = 3, steps: int = 30) -> list[EpisodeBuffer]:
    """A small single-agent dataset made with Minari's own API (random actions, seeded resets)."""
    env = gymnasium.make(task, max_episode_steps=steps)
    rng = np.random.default_rng(0)
    buffers = []
    for i in range(episodes):
        obs, _ = env.reset(seed=100 + i)
        observations, actions, rewards, terms, truncs = [obs], [], [], [], []
        done = False
        while not done:
            action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            obs, reward, terminated, truncated, _ = env.step(action)
            observations.append(obs)
            actions.append(action)
            rewards.append(reward)
            terms.append(terminated)
            truncs.append(truncated)
            done = terminated or truncated
        buffers.append(
            EpisodeBuffer(
                id=i,
                seed=100 + i,
                observations=np.array(observations),
                actions=np.array(actions),
                rewards=np.array(rewards),
                terminations=np.array(terms),
                truncations=np.array(truncs),
            )
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(dataset_id, buffers, env=task, ref_min_score=-1.0, ref_max_score=1.0)
    return buffers


@pytest.mark.parametrize("task", ["halfcheetah", "walker2d"])
def test_split_minari_dataset_gives_each_agent_its_observation_and_joints(task):
    scenario, partition = MAMUJOCO_TASKS[task]
    buffers = single_agent_minari(f"local/{task}-test-v0", f"{scenario}-v5")
    data = ma_offline_envs.split_minari_dataset(f"local/{task}-test-v0", scenario, partition)
    assert data.num_episodes == 3 and data.episode_seeds == [100, 101, 102] and data.normalized_score(1.0) == pytest.approx(100.0)
    assert data.pettingzoo_env_id == f"ma_offline_envs/{scenario}-{partition}-v0"
    env = pettingzoo.make("parallel", data.pettingzoo_env_id)
    theirs = gymnasium_robotics_env(task, partition)
    for ep, buffer in zip(data.episodes(), buffers, strict=True):
        assert np.array_equal(ep.states, buffer.observations) and np.array_equal(ep.rewards, buffer.rewards)  # exact, float64
        obs, _ = env.reset(seed=ep.seed)
        for t in range(len(ep) + 1):
            for a in env.possible_agents:
                # Walker2d's single-agent observation clips velocities at 10; the environment's own observations do not.
                want = np.clip(obs[a], -10, 10) if scenario == "Walker2d" else obs[a]
                assert np.array_equal(ep.observations[a][t], want)
            if t < len(ep):
                local = theirs.map_global_action_to_local_actions(buffer.actions[t])
                assert all(np.array_equal(ep.actions[a][t], local[a]) for a in env.possible_agents)
                obs, *_ = env.step({a: ep.actions[a][t] for a in env.possible_agents})
    if scenario == "Walker2d":
        assert "clipped" in data.metadata["ma_offline_envs"]["source"]["caveat"]


def test_split_refuses_the_wrong_task_and_missing_datasets():
    single_agent_minari("local/hopper-test-v0", "Hopper-v5", episodes=1, steps=5)
    with pytest.raises(ValueError, match="recorded on Hopper-v5"):
        ma_offline_envs.split_minari_dataset("local/hopper-test-v0", "HalfCheetah", "2x3")
    with pytest.raises(ma_offline_envs.UnknownDatasetError, match="minari download"):
        ma_offline_envs.split_minari_dataset("mujoco/halfcheetah/medium-v0", "HalfCheetah", "2x3")
