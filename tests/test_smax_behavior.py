"""SMAX behavior policies and datasets by ID (issue 14): IPPO training, the numpy actor, the selection rule, the recipes.

Needs the optional extra `smax`; one tiny IPPO run (a few updates on 3s_vs_3z, the smallest map) feeds every test.
"""

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("jaxmarl")

from safetensors.numpy import load_file, save_file  # noqa: E402

from ma_offline_envs import load_dataset  # noqa: E402
from ma_offline_envs.data import api, storage  # noqa: E402
from ma_offline_envs.data.recipes import (  # noqa: E402
    DATASETS,
    SMAX_DATASET_MAPS,
    smax_episodes,
    smax_kinds,
    smax_levels,
    smax_policies_shipped,
    smax_policy_name,
    smax_recipe,
)
from ma_offline_envs.smax import DEFAULT_ACTION  # noqa: E402
from ma_offline_envs.smax.policy import MASKED_LOGIT, SMAXPolicy, load_smax_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MAP = "3s_vs_3z"
ALLIES = 3


def load_script(name: str):
    """A script of datasets/behavior (not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "datasets" / "behavior" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def train_module():
    return load_script("train_ippo_smax")


@pytest.fixture(scope="module")
def tiny_run(train_module, tmp_path_factory):
    config = train_module.Config(
        map_name=MAP, updates=2, num_envs=4, num_steps=8, hidden=(16,), epochs=1, minibatches=2, checkpoint_every=1, eval_episodes=4
    )
    run = tmp_path_factory.mktemp("ippo")
    return config, run, train_module.train(config, run, log=False)


def read_state(train_module, trainer, run: Path) -> dict:
    """The run's training state: {"update", "params", "opt_state"}."""
    import flax.serialization
    import jax

    params, opt_state = trainer.init(jax.random.PRNGKey(1))
    template = {"update": 0, "params": params, "opt_state": opt_state}
    return flax.serialization.from_bytes(template, (run / train_module.STATE_FILE).read_bytes())


def test_a_checkpoint_cut_short_is_retrained_and_another_config_is_refused(tiny_run, train_module, tmp_path):
    import shutil

    import flax.serialization

    config, run, records = tiny_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    trainer = train_module.Trainer(config)
    state = read_state(train_module, trainer, copy)
    assert int(state["update"]) == 2
    # killed after logging update 2 but before its state was written: the state still says update 1
    (copy / train_module.STATE_FILE).write_bytes(flax.serialization.to_bytes(state | {"update": 1}))
    resumed = train_module.train(config, copy, log=False)
    assert [r["update"] for r in resumed] == [1, 2]  # update 2 retrained and logged once, not twice
    assert len((copy / "checkpoints.jsonl").read_text().splitlines()) == 2
    assert resumed[0] == records[0] and resumed[1]["cpu_s"] > records[0]["cpu_s"]
    assert int(read_state(train_module, trainer, copy)["update"]) == 2
    # a folder of another run is refused, not resumed into
    with pytest.raises(ValueError, match="another config.*updates"):
        train_module.train(dataclasses.replace(config, updates=4), copy, log=False)
    assert not list(copy.glob(".*.tmp"))  # atomic writes leave no temporary files behind


def random_batch(steps: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(observations, ally indices, masks) of every ally over a random-play episode of the real environment."""
    from ma_offline_envs.smax import parallel_env

    env = parallel_env(MAP, max_cycles=steps)
    rng = np.random.default_rng(0)
    observations, infos = env.reset(seed=0)
    rows = []
    while env.agents:
        rows += [(observations[a], i, infos[a]["action_mask"]) for i, a in enumerate(env.possible_agents)]
        actions = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}
        observations, _, _, _, infos = env.step(actions)
    obs, index, masks = zip(*rows, strict=True)
    return np.stack(obs), np.array(index), np.stack(masks).astype(bool)


def test_a_tiny_ippo_run_exports_evaluated_checkpoints_and_resumes(tiny_run, train_module):
    config, run, records = tiny_run
    assert [r["update"] for r in records] == [1, 2]
    assert all(0.0 <= r["win_rate"] <= 1.0 and np.isfinite(r["return_mean"]) and r["cpu_s"] > 0 for r in records)
    first, second = (load_file(str(run / f"actor_{u:05d}.safetensors")) for u in (1, 2))
    assert sorted(second) == ["hidden.0.bias", "hidden.0.weight", "logits.bias", "logits.weight"]
    assert second["logits.weight"].shape == (5 + 3, 16)  # out x in: 5 movement actions and 3 enemies
    assert not np.array_equal(first["logits.weight"], second["logits.weight"])  # the update changed the actor
    # a finished run resumes to itself: nothing is retrained or logged twice
    assert train_module.train(config, run, log=False) == records
    assert len((run / "checkpoints.jsonl").read_text().splitlines()) == 2


def test_mappo_reads_the_world_state_in_its_critic_and_exports_the_same_actor(train_module, tmp_path):
    import jax

    config = train_module.Config(
        map_name=MAP, updates=1, num_envs=4, num_steps=8, hidden=(16,), epochs=1, minibatches=2, eval_episodes=4, critic="world-state"
    )
    records = train_module.train(config, tmp_path, log=False)
    assert [r["update"] for r in records] == [1] and np.isfinite(records[0]["value_loss"])
    trainer = train_module.Trainer(config)
    params = read_state(train_module, trainer, tmp_path)["params"]
    state_size = trainer.env.state_size
    assert params["critic"]["params"]["hidden_0"]["kernel"].shape == (state_size + ALLIES, 16)
    assert params["actor"]["params"]["hidden_0"]["kernel"].shape == (trainer.input_size, 16)  # the actor still sees its own observation
    states, _, critic_inputs, _ = trainer.reset(jax.random.PRNGKey(0))
    critic_inputs = np.asarray(critic_inputs)
    assert critic_inputs.shape == (4, ALLIES, state_size + ALLIES)
    # every ally's critic reads its environment's world state, told apart by its one-hot only
    world = np.asarray(jax.vmap(trainer.env.get_world_state)(states))
    for ally in range(ALLIES):
        np.testing.assert_array_equal(critic_inputs[:, ally, :state_size], world)
    np.testing.assert_array_equal(critic_inputs[0, :, state_size:], np.eye(ALLIES))
    exported = load_file(str(tmp_path / "actor_00001.safetensors"))
    assert exported["hidden.0.weight"].shape == (16, trainer.input_size)  # the datasets' numpy actor reads it unchanged
    with pytest.raises(ValueError, match="critic must be one of"):
        train_module.Trainer(dataclasses.replace(config, critic="joint"))


def test_the_numpy_actor_matches_the_jax_actor(tiny_run, train_module):

    config, run, _ = tiny_run
    trainer = train_module.Trainer(config)
    params = read_state(train_module, trainer, run)["params"]
    observations, index, masks = random_batch()
    inputs = np.concatenate([observations, np.eye(ALLIES)[index]], axis=1)
    expected = np.asarray(train_module.masked_logits(trainer.actor, params["actor"], inputs, masks))
    policy = load_smax_policy(run / "actor_00002.safetensors")
    got = policy.logits(observations, index, masks)
    assert (got[~masks] == MASKED_LOGIT).all()
    np.testing.assert_allclose(got[masks], expected[masks], rtol=1e-5, atol=1e-6)
    assert np.ptp(got[masks]) > 0  # a real comparison: the logits are not all equal


def test_the_actor_never_picks_an_unavailable_action(train_module):
    import jax

    rng = np.random.default_rng(0)
    layers = ((rng.normal(size=(8, 12)) * 3, rng.normal(size=8)), (rng.normal(size=(6, 8)) * 3, rng.normal(size=6)))
    policy = SMAXPolicy("random-weights", layers, num_allies=2)
    n = 4000
    masks = rng.random((n, 6)) < 0.3
    masks[:, DEFAULT_ACTION] = True
    masks[: n // 2, DEFAULT_ACTION + 1 :] = False  # the last actions unavailable: a uniform near 1 must not run past them
    uniforms = rng.random(n)
    uniforms[:100] = np.nextafter(1.0, 0.0)
    uniforms[100:200] = 0.0
    observations, index = rng.normal(size=(n, 10)), rng.integers(2, size=n)
    actions = policy.act(observations, index, masks, uniforms)
    assert masks[np.arange(n), actions].all()
    # inverse CDF sampling draws with the policy's probabilities
    same = np.repeat(observations[:1], 20000, axis=0)
    draws = policy.act(same, np.zeros(20000, int), np.repeat(masks[-1:], 20000, axis=0), rng.random(20000))
    probabilities = policy.probabilities(same[:1], np.zeros(1, int), masks[-1:])[0]
    np.testing.assert_allclose(np.bincount(draws, minlength=6) / 20000, probabilities, atol=0.015)
    # the training side: jax's categorical over the training code's masked logits
    actor = train_module.MLP((8,), 6, 10.0)
    params = actor.init(jax.random.PRNGKey(0), np.zeros((1, 12)))
    logits = train_module.masked_logits(actor, params, np.concatenate([observations, np.eye(2)[index]], axis=1), masks)
    sampled = np.asarray(jax.random.categorical(jax.random.PRNGKey(0), logits))
    assert masks[np.arange(n), sampled].all()


def stop_policy_file(source: Path, target: Path) -> Path:
    """An actor that (all but) always stops: the trained layers with a logits head of zeros and a large "stop" bias."""
    tensors = load_file(str(source))
    tensors["logits.weight"] = np.zeros_like(tensors["logits.weight"])
    tensors["logits.bias"] = np.where(np.arange(len(tensors["logits.bias"])) == DEFAULT_ACTION, 50.0, 0.0).astype(np.float32)
    save_file(tensors, str(target), metadata={"num_allies": str(ALLIES)})
    return target


def test_a_tiny_dataset_by_recipe_round_trips_with_behavior_labels_and_masks(tiny_run, tmp_path):
    _, run, _ = tiny_run
    expert = run / "actor_00002.safetensors"
    files = {"medium": str(stop_policy_file(expert, tmp_path / "stop.safetensors")), "expert": str(expert)}
    references = {"ref_min_score": 0.0, "ref_max_score": 2.0}
    recipe = dataclasses.replace(
        smax_recipe(MAP, "medium-expert", policy_files=files, max_cycles=15),
        dataset_id="tests/smax-tiny-medium-expert-v0",
        episodes=8,
        reference_scores=lambda: references,
    )
    root = tmp_path / "data"
    api._build(recipe, 0, recipe.dataset_id, root, force=False, progress=False)
    data = load_dataset(recipe.dataset_id, root=root)
    meta = data.metadata["ma_offline_envs"]
    assert meta["action_mask_key"] == "action_mask" and meta["pettingzoo_env_id"] == f"ma_offline_envs/smax-{MAP}-v0"
    assert meta["env_kwargs"] == {"max_cycles": 15} and set(meta["recipe"]["input_files"]) == set(files.values())
    episodes = list(data.episodes())
    assignments = {tuple(ep.behavior[a] for a in data.agents) for ep in episodes}
    assert len(assignments) == 8  # one block: each of the 2^3 medium/expert assignments once
    moved = 0
    for ep in episodes:
        assert ep.states.shape[0] == len(ep) + 1 and ep.success is not None
        for agent in data.agents:
            masks = ep.action_masks[agent]
            assert masks[np.arange(len(ep)), ep.actions[agent]].all()
            if ep.behavior[agent] == "medium":  # the medium file stops whenever it may
                assert (ep.actions[agent] == DEFAULT_ACTION).all()
            else:
                moved += int((ep.actions[agent] != DEFAULT_ACTION).sum())
    assert moved > 0
    # the same recipe and seed give the same bytes, and an episode is regenerated from its seed alone
    again = tmp_path / "again"
    api._build(recipe, 0, recipe.dataset_id, again, force=False, progress=False)
    digest = storage.file_sha256
    assert digest(storage.dataset_dir(recipe.dataset_id, root) / "data" / storage.DATA_FILE) == digest(
        storage.dataset_dir(recipe.dataset_id, again) / "data" / storage.DATA_FILE
    )
    alone = smax_episodes(MAP, "expert", 0, 1, policy_files=files, max_cycles=15)[0]
    expert_only = smax_episodes(MAP, "expert", 0, 2, policy_files=files, max_cycles=15)[0]
    assert all(np.array_equal(alone.actions[a], expert_only.actions[a]) for a in data.agents)


def test_the_selection_rule_on_synthetic_records():
    select = load_script("select_smax_policies").select
    records = [{"update": u, "win_rate": w} for u, w in [(10, 0.05), (20, 0.31), (30, 0.44), (40, 0.62), (50, 0.9)]]
    medium, expert = select(records, 50)
    assert (medium["update"], expert["update"]) == (30, 50)  # closest to 0.45 within [0.3, 0.6]
    with pytest.raises(ValueError, match="no checkpoint has a win rate within"):
        select([{"update": 10, "win_rate": 0.1}, {"update": 50, "win_rate": 0.9}], 50)
    with pytest.raises(ValueError, match="not an expert"):
        select([{"update": 10, "win_rate": 0.2}, {"update": 50, "win_rate": 0.4}], 50)
    with pytest.raises(ValueError, match="final update"):
        select(records[:-1], 50)


def test_the_upper_level_is_called_expert_exactly_when_it_wins_half_its_games():
    select = load_script("select_smax_policies").select
    records = [{"update": u, "win_rate": w} for u, w in [(10, 0.05), (20, 0.14), (30, 0.3), (40, 0.2), (50, 0.22)]]
    poor, medium = select(records, 50, ("poor", "medium"), "best")
    assert (poor["update"], medium["update"]) == (20, 30)  # the best at 30; the lower level before it, closest to 0.15
    with pytest.raises(ValueError, match="not an expert"):
        select(records, 50, ("medium", "expert"), "best")
    winning = [*records, {"update": 60, "win_rate": 0.5}]
    with pytest.raises(ValueError, match="an expert, not 'medium'"):
        select(winning, 60, ("poor", "medium"), "final")
    with pytest.raises(ValueError, match="unknown rule"):
        select(records, 50, ("poor", "medium"), "latest")


def test_a_stopped_run_ships_only_by_its_best_checkpoint(tmp_path):
    script = load_script("select_smax_policies")
    (tmp_path / "config.json").write_text(json.dumps({"updates": 100}))
    lines = [{"update": u, "win_rate": w} for u, w in [(20, 0.1), (40, 0.3), (60, 0.2)]]
    (tmp_path / "checkpoints.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    for update in (20, 40):  # update 60's actor was not kept
        (tmp_path / f"actor_{update:05d}.safetensors").write_bytes(b"")
    with pytest.raises(ValueError, match="has not finished"):
        script.read_run(tmp_path)
    config, records, last = script.read_run(tmp_path, "best")
    assert (config["updates"], [r["update"] for r in records], last) == (100, [20, 40], 60)
    _, records, last = script.read_run(tmp_path, "best", until=30)  # the pick as it stood at update 30
    assert ([r["update"] for r in records], last) == ([20], 20)
    with pytest.raises(ValueError, match="needs --upper best"):
        script.read_run(tmp_path, "final", until=30)


def test_a_map_without_an_expert_names_its_datasets_by_its_levels():
    assert smax_kinds("10m_vs_11m") == ("poor-medium", "poor", "medium")
    recipe = smax_recipe("10m_vs_11m", "poor-medium")
    assert recipe.dataset_id == "smax/10m_vs_11m-poor-medium-v0" and "poor or medium independently" in recipe.description
    assert sorted(recipe.params["behavior_policies"]) == ["medium", "poor"]
    with pytest.raises(ValueError, match="unknown SMAX dataset kind"):
        smax_recipe("10m_vs_11m", "medium-expert")
    with pytest.raises(ValueError, match="unknown behavior level"):
        smax_policy_name("10m_vs_11m", "expert")
    with pytest.raises(ValueError, match="no SMAX datasets for map"):
        smax_kinds("5m_vs_6m")


def test_dataset_ids_exist_exactly_for_the_maps_whose_policies_ship():
    for map_name in SMAX_DATASET_MAPS:
        ids = {f"smax/{map_name}-{kind}-v0" for kind in smax_kinds(map_name)}
        assert (ids <= set(DATASETS)) == smax_policies_shipped(map_name) == bool(ids & set(DATASETS))
        if smax_policies_shipped(map_name):
            upper = smax_levels(map_name)[1]
            card = json.loads((ROOT / "ma_offline_envs" / "policies" / f"smax-{map_name}-{upper}.json").read_text())
            assert (card["training_evaluation"]["win_rate"] >= 0.5) == (upper == "expert")
            assert card["sha256"] == storage.file_sha256(ROOT / "ma_offline_envs" / "policies" / f"smax-{map_name}-{upper}.safetensors")
