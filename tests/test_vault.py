"""OG-MARL's Flashbax vaults in and out (the optional extra `vault`; skipped where Flashbax is not installed).

The vaults here are written with Flashbax's own buffer and Vault API, laid out and recorded the way
OG-MARL records them: one row per step holding the observations and infos before the joint action and
the rewards and done flags after it, float32, padded to the widest agent.
"""

import hashlib
import sys
from pathlib import Path

import numpy as np
import pettingzoo
import pytest
from typer.testing import CliRunner

import learners
import ma_offline_envs
from learners import LearnerSpec
from ma_offline_envs.cli import app
from ma_offline_envs.data import vault
from ma_offline_envs.data.vault import VaultError, export_vault, list_uids, read_vault

CHEETAH = "ma_offline_envs/HalfCheetah-2x3-v0"
HOPPER = "ma_offline_envs/Hopper-3x1-v0"
GRID = "ma_offline_envs/cliff_nav-v0"
SMALL_BCQ = {"vae_hidden": (32, 32), "actor_hidden": (32, 32), "critic_hidden": (32, 32), "act_candidates": 8, "device": "cpu"}


def import_vault(*args, **kwargs):
    """`vault.import_vault`, then the dataset it wrote, loaded by its ID."""
    vault.import_vault(*args, **kwargs)
    return ma_offline_envs.load_dataset(kwargs["dataset_id"], root=kwargs["root"])


@pytest.fixture(scope="module")
def fbx():
    return pytest.importorskip("flashbax")


def write_vault(rel_dir: Path, name: str, uid: str, rows: dict) -> Path:
    """`rows` ((T, ...) arrays, ``infos`` nested) as the vault `name`/`uid`, written by Flashbax's Vault from a buffer state."""
    from flashbax.buffers.trajectory_buffer import TrajectoryBufferState
    from flashbax.vault import Vault

    steps = len(rows["rewards"])
    experience = {k: {n: x[None] for n, x in v.items()} if isinstance(v, dict) else v[None] for k, v in rows.items()}
    state = TrajectoryBufferState(experience=experience, current_index=np.asarray(steps), is_full=np.asarray(False))
    vault = Vault(vault_name=name, experience_structure=state.experience, rel_dir=str(rel_dir), vault_uid=uid)
    assert vault.write(state) == steps
    return rel_dir / name


def record(env_id: str, episodes: int, cut_off: int, seed: int, legals: bool = False, **env_kwargs) -> tuple[dict, list[dict]]:
    """OG-MARL-style rows of random play in our environment, padded and float32, plus the true episodes.

    The last `cut_off` rows start an episode that never ends (a vault's cut-off tail). With `legals`, each
    agent's made-up legal actions at every step: the one it takes and each other one with probability 1/2.
    """
    env = pettingzoo.make("parallel", env_id, **env_kwargs)
    agents = env.possible_agents
    rng = np.random.default_rng(seed)
    discrete = hasattr(env.action_space(agents[0]), "n")
    obs_width = max(env.observation_space(a).shape[0] for a in agents)
    act_width = 1 if discrete else max(env.action_space(a).shape[0] for a in agents)

    def pad(values, width):
        return np.stack([np.pad(np.asarray(values[a], np.float32).reshape(-1), (0, width - np.size(values[a]))) for a in agents])

    rows = {k: [] for k in ("observations", "actions", "rewards", "terminals", "truncations", "state", "legals")}
    true_episodes = []
    for episode in range(episodes + 1):
        observations, _ = env.reset(seed=seed + episode)
        truth = {"observations": [pad(observations, obs_width)], "states": [np.asarray(env.state(), np.float32)], "actions": []}
        while env.agents and not (episode == episodes and len(truth["actions"]) == cut_off):
            if discrete:
                actions = {a: int(rng.integers(env.action_space(a).n)) for a in agents}
                legal = np.stack(
                    [(rng.random(env.action_space(a).n) < 0.5) | (np.arange(env.action_space(a).n) == actions[a]) for a in agents]
                )
            else:
                actions = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in agents}
            rows["observations"].append(pad(observations, obs_width))
            rows["state"].append(np.asarray(env.state(), np.float32))
            rows["actions"].append(np.array([actions[a] for a in agents], np.int32) if discrete else pad(actions, act_width))
            if legals:
                rows["legals"].append(legal.astype(np.float32))
            observations, rewards, terminations, truncations, _ = env.step(actions)
            rows["rewards"].append(np.array([rewards[a] for a in agents], np.float32))
            rows["terminals"].append(np.array([terminations[a] for a in agents]))
            rows["truncations"].append(np.array([truncations[a] for a in agents]))
            truth["observations"].append(pad(observations, obs_width))
            truth["states"].append(np.asarray(env.state(), np.float32))
            truth["actions"].append(rows["actions"][-1])
            truth["terminated"] = bool(any(terminations.values()))
        if not env.agents:  # ended (the last one only if it ended before `cut_off` steps)
            true_episodes.append({k: np.asarray(v) if k != "terminated" else v for k, v in truth.items()})
    env.close()
    stacked = {k: np.asarray(v) for k, v in rows.items() if v}
    stacked["infos"] = {k: stacked.pop(k) for k in ("state", "legals") if k in stacked}
    return stacked, true_episodes


@pytest.fixture(scope="module")
def cheetah_vault(fbx, tmp_path_factory):
    """HalfCheetah 2x3 (12 and 12 observations, 3 and 3 actions): every episode truncated after 20 steps."""
    rows, truth = record(CHEETAH, episodes=3, cut_off=7, seed=10, max_cycles=20)
    path = write_vault(tmp_path_factory.mktemp("vaults"), "og_marl/gymnasium_mamujoco/2halfcheetah.vlt", "Replay", rows)
    write_vault(path.parent.parent.parent, "og_marl/gymnasium_mamujoco/2halfcheetah.vlt", "Good", rows)
    return path, rows, truth


@pytest.fixture(scope="module")
def hopper_vault(fbx, tmp_path_factory):
    """Hopper 3x1 (8, 9 and 8 observations padded to 9): random play falls, so its episodes terminate."""
    rows, truth = record(HOPPER, episodes=4, cut_off=3, seed=20, max_cycles=60)
    assert any(t["terminated"] for t in truth)
    path = write_vault(tmp_path_factory.mktemp("vaults"), "og_marl/gymnasium_mamujoco/3hopper.vlt", "Replay", rows)
    return path, rows, truth


@pytest.fixture(scope="module")
def grid_vault(fbx, tmp_path_factory):
    rows, truth = record(GRID, episodes=12, cut_off=2, seed=30, legals=True)
    path = write_vault(tmp_path_factory.mktemp("vaults"), "og_marl/cliff_nav/cliff_nav.vlt", "Random", rows)
    return path, rows, truth


def check_against_truth(dataset, truth, obs_widths, terminated_repeat: bool):
    """Every array of `dataset` against the recorded episodes (float32 as in the vault)."""
    assert dataset.num_episodes == len(truth)
    for index, expected in enumerate(truth):
        episode = dataset.episode(index)
        steps = len(expected["actions"]) if expected["terminated"] else len(expected["actions"]) - 1
        assert len(episode) == steps
        observations = expected["observations"][: steps + 1].copy()
        states = expected["states"][: steps + 1].copy()
        if expected["terminated"] and terminated_repeat:  # the vault has no observation after the last action
            observations[-1], states[-1] = observations[-2], states[-2]
        for i, agent in enumerate(dataset.agents):
            assert np.array_equal(episode.observations[agent], observations[:, i, : obs_widths[i]])
            assert episode.observations[agent].dtype == dataset.observation_spaces[agent].dtype
            actions = expected["actions"][:steps, i]
            assert np.array_equal(
                episode.actions[agent], actions[:, : dataset.action_spaces[agent].shape[0]] if actions.ndim > 1 else actions
            )
        assert np.array_equal(episode.states, states)
        assert episode.terminations.tolist() == [False] * (steps - 1) + [expected["terminated"]]
        assert episode.truncations.tolist() == [False] * (steps - 1) + [not expected["terminated"]]


def vault_sha256(folder: Path) -> str:
    lines = "".join(
        f"{p.relative_to(folder).as_posix()}\0{hashlib.sha256(p.read_bytes()).hexdigest()}\n"
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    )
    return hashlib.sha256(lines.encode()).hexdigest()


def test_the_vaults_are_what_og_marl_reads(cheetah_vault):
    path, rows, _ = cheetah_vault
    arrays, metadata = read_vault(path, "Replay")
    assert arrays["observations"].shape == (len(rows["rewards"]), 2, 12) and arrays["observations"].dtype == np.float32
    assert arrays["infos/state"].shape == (len(rows["rewards"]), 17)
    assert list_uids(path) == ["Good", "Replay"]


def test_cheetah_import_checks_every_array_and_records_its_source(cheetah_vault, tmp_path):
    path, rows, truth = cheetah_vault
    dataset = import_vault(path, "Replay", CHEETAH, {"max_cycles": 20}, dataset_id="og/cheetah-replay-v0", root=tmp_path, progress=False)
    check_against_truth(dataset, truth, [12, 12], terminated_repeat=True)
    rewards = np.concatenate([rows["rewards"][:, 0][start : start + 19] for start in range(0, 60, 20)])
    assert np.array_equal(dataset.rewards, rewards.astype(np.float64))
    source = dataset.metadata["ma_offline_envs"]["recipe"]["params"]["vault"]
    assert source["uid"] == "Replay" and source["vault"] == "2halfcheetah.vlt" and source["episodes"] == 3
    assert source["trailing_steps_dropped"] == 7 and source["truncated_last_steps_dropped"] == 3
    assert source["sha256"] == vault_sha256(path / "Replay")
    assert source["team_reward"].startswith("equal")
    assert dataset.pettingzoo_env_id == CHEETAH and dataset.env_kwargs == {"max_cycles": 20}

    learner = learners.make("cast-bcq", LearnerSpec.from_dataset(dataset), seed=0, **SMALL_BCQ)
    rng = np.random.default_rng(0)
    for _ in range(5):
        metrics = learner.update(dataset.sample(32, rng).to_torch())
    assert all(np.isfinite(float(v)) for v in metrics.values())
    result = learners.evaluate(learner, dataset.pettingzoo_env_id, episodes=1, env_kwargs=dataset.env_kwargs)
    assert len(result.returns) == 1 and np.isfinite(result.returns[0])


def test_hopper_import_drops_zero_padding_and_keeps_terminations(hopper_vault, tmp_path):
    path, rows, truth = hopper_vault
    dataset = import_vault(path, "Replay", HOPPER, {"max_cycles": 60}, dataset_id="og/hopper-v0", root=tmp_path, progress=False)
    assert [dataset.observations[a].shape[1] for a in dataset.agents] == [8, 9, 8]
    check_against_truth(dataset, truth, [8, 9, 8], terminated_repeat=True)
    assert dataset.terminations.sum() == sum(t["terminated"] for t in truth)


def test_grid_import_turns_legals_into_action_masks_and_trains(grid_vault, tmp_path):
    path, rows, truth = grid_vault
    dataset = import_vault(path, "Random", GRID, dataset_id="og/grid-v0", root=tmp_path, progress=False)
    check_against_truth(dataset, truth, [2, 2], terminated_repeat=True)
    assert dataset.observations["agent_0"].dtype == np.int64 and dataset.actions["agent_0"].dtype == np.int64
    # the masks are the vault's legals, one row per observation; a terminated episode repeats its last one
    legals, row = rows["infos"]["legals"] != 0, 0
    for index, expected in enumerate(truth):
        episode, steps = dataset.episode(index), len(expected["actions"])
        kept = len(episode)
        for i, agent in enumerate(dataset.agents):
            masks = legals[row : row + steps, i]
            wanted = np.concatenate([masks[:kept], masks[kept - 1 : kept] if expected["terminated"] else masks[kept : kept + 1]])
            assert np.array_equal(episode.action_masks[agent], wanted)
        row += steps
    learner = learners.make("cast-bcq", LearnerSpec.from_dataset(dataset), seed=0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        metrics = learner.update(dataset.sample(32, rng).to_torch())
    assert all(np.isfinite(float(v)) for v in metrics.values())
    result = learners.evaluate(learner, GRID, episodes=2)
    assert len(result.returns) == 2


def test_unequal_rewards_need_a_team_reward_rule(fbx, grid_vault, tmp_path):
    path, rows, _ = grid_vault
    unequal = {**rows, "rewards": rows["rewards"] * np.array([1.0, 3.0], np.float32)}
    vault = write_vault(tmp_path / "v", "og_marl/cliff_nav/cliff_nav.vlt", "Unequal", unequal)
    with pytest.raises(VaultError, match="rewards differ.*--team-reward sum\\|mean"):
        import_vault(vault, "Unequal", GRID, dataset_id="og/unequal-v0", root=tmp_path, progress=False)
    summed = import_vault(vault, "Unequal", GRID, dataset_id="og/sum-v0", team_reward="sum", root=tmp_path, progress=False)
    meaned = import_vault(vault, "Unequal", GRID, dataset_id="og/mean-v0", team_reward="mean", root=tmp_path, progress=False)
    assert np.array_equal(summed.rewards, 2 * meaned.rewards) and summed.rewards.any()
    assert summed.metadata["ma_offline_envs"]["recipe"]["params"]["vault"]["team_reward"] == "sum of the per-agent rewards"


@pytest.mark.parametrize(
    ("change", "env", "message"),
    [
        (None, HOPPER, "the vault holds 2 agents; .* has 3"),
        (None, "ma_offline_envs/Ant-2x4-v0", "observations have width \\(12,\\) per agent; .* needs 63"),
        ("wide_actions", CHEETAH, "actions have width \\(4,\\) per agent; .* needs 3"),
        ("out_of_range", CHEETAH, "agent_0's action .* at step 2 lies outside its action space"),
    ],
)
def test_mismatched_vaults_are_refused_in_one_line(fbx, cheetah_vault, tmp_path, change, env, message):
    path, rows, _ = cheetah_vault
    actions = rows["actions"]
    if change == "wide_actions":
        actions = np.concatenate([actions, np.zeros_like(actions[..., :1])], axis=-1)
    elif change == "out_of_range":
        actions = actions.copy()
        actions[2, 0, 1] = 1.5
    vault = (
        path
        if change is None
        else write_vault(tmp_path / "v", "og_marl/gymnasium_mamujoco/2halfcheetah.vlt", "Bad", {**rows, "actions": actions})
    )
    with pytest.raises(VaultError, match=message):
        import_vault(vault, "Replay" if change is None else "Bad", env, dataset_id="og/bad-v0", root=tmp_path, progress=False)


def test_nonzero_action_padding_is_refused(fbx, tmp_path):
    """Humanoid 9|8: actions 9 and 8 wide, observations 242 and 170, so agent_1's are padded."""
    steps = 10
    rows = {
        "observations": np.zeros((steps, 2, 242), np.float32),
        "actions": np.zeros((steps, 2, 9), np.float32),
        "rewards": np.zeros((steps, 2), np.float32),
        "terminals": np.zeros((steps, 2), bool),
        "truncations": np.repeat((np.arange(steps) == steps - 1)[:, None], 2, axis=1),
        "infos": {"state": np.zeros((steps, 348), np.float32)},
    }
    vault = write_vault(tmp_path / "v", "og_marl/gymnasium_mamujoco/2humanoid.vlt", "Good", rows)
    assert (
        import_vault(vault, "Good", "ma_offline_envs/Humanoid-9-8-v0", dataset_id="og/h-v0", root=tmp_path, progress=False).num_transitions
        == 9
    )
    rows["actions"][5, 1, 8] = 0.5
    vault = write_vault(tmp_path / "w", "og_marl/gymnasium_mamujoco/2humanoid.vlt", "Bad", rows)
    with pytest.raises(VaultError, match="agent_1's actions padding \\(entries 8 to 8\\) is not zero at step 5"):
        import_vault(vault, "Bad", "ma_offline_envs/Humanoid-9-8-v0", dataset_id="og/bad-v0", root=tmp_path, progress=False)


def test_nonzero_observation_padding_and_forbidden_actions_are_refused(fbx, hopper_vault, grid_vault, tmp_path):
    path, rows, _ = hopper_vault
    observations = rows["observations"].copy()
    observations[4, 2, 8] = 0.25  # agent_2 observes 8 numbers: entry 8 is padding
    bad = write_vault(tmp_path / "a", "og_marl/gymnasium_mamujoco/3hopper.vlt", "Bad", {**rows, "observations": observations})
    with pytest.raises(VaultError, match="agent_2's observations padding \\(entries 8 to 8\\) is not zero at step 4"):
        import_vault(bad, "Bad", HOPPER, dataset_id="og/bad-v0", root=tmp_path, progress=False)
    path, rows, _ = grid_vault
    legals = rows["infos"]["legals"].copy()
    legals[3, 1, rows["actions"][3, 1]] = 0
    bad = write_vault(tmp_path / "b", "og_marl/cliff_nav/cliff_nav.vlt", "Bad", {**rows, "infos": {**rows["infos"], "legals": legals}})
    with pytest.raises(VaultError, match="agent_1's action .* at step 3 is forbidden by the vault's legals"):
        import_vault(bad, "Bad", GRID, dataset_id="og/bad-v0", root=tmp_path, progress=False)
    actions = rows["actions"].copy()
    actions[6, 0] = 3
    bad = write_vault(tmp_path / "c", "og_marl/cliff_nav/cliff_nav.vlt", "Bad", {**rows, "actions": actions})
    with pytest.raises(VaultError, match="agent_0's action 3 at step 6 lies outside its action space Discrete\\(3\\)"):
        import_vault(bad, "Bad", GRID, dataset_id="og/bad-v0", root=tmp_path, progress=False)


def test_a_recipe_id_is_refused(cheetah_vault, tmp_path):
    path, _, _ = cheetah_vault
    with pytest.raises(ma_offline_envs.DatasetError, match="the recipe .* builds"):
        vault.import_vault(path, "Replay", CHEETAH, {"max_cycles": 20}, dataset_id="cliffnav/random-v0", root=tmp_path, progress=False)


def test_cli_imports_and_lists_the_uids_of_a_vault(cheetah_vault, tmp_path):
    path, _, _ = cheetah_vault
    runner = CliRunner()
    args = ["import-vault", str(path), "--env", CHEETAH, "--env-kwarg", "max_cycles=20", "--id", "og/cli-v0", "--root", str(tmp_path)]
    missing = runner.invoke(app, [*args, "--uid", "Medium"])
    assert missing.exit_code == 1 and missing.output.strip().startswith("error:")
    assert "'Medium' is not a uid of the vault" in missing.output and "it holds Good, Replay" in missing.output
    assert len(missing.output.strip().splitlines()) == 1
    done = runner.invoke(app, [*args, "--uid", "Good"])
    assert done.exit_code == 0, done.output
    assert "3 episodes, 57 transitions (7 steps of a cut-off last episode dropped" in " ".join(done.output.split())


def test_without_flashbax_the_commands_name_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "flashbax.vault", None)  # as if the extra were not installed
    runner = CliRunner()
    for args in (
        ["import-vault", str(tmp_path), "--uid", "Good", "--env", GRID, "--id", "og/x-v0"],
        ["export-vault", "og/x-v0", str(tmp_path)],
    ):
        (tmp_path / "Good").mkdir(exist_ok=True)
        (tmp_path / "Good" / "metadata.json").write_text("{}")
        result = runner.invoke(app, [*args, "--root", str(tmp_path / "root")])
        assert result.exit_code == 1
        assert result.output.strip() == "error: OG-MARL's vaults need Flashbax: pip install 'ma-offline-envs[vault]'"


def assert_same_dataset(back, dataset):
    """Bit for bit: every array, its dtype, the episode boundaries, seeds and behavior labels."""
    assert back.agents == dataset.agents
    for name in ("rewards", "terminations", "truncations", "states", "next_states", "episode_starts"):
        assert getattr(back, name).dtype == getattr(dataset, name).dtype, name
        assert np.array_equal(getattr(back, name), getattr(dataset, name)), name
    for name in ("observations", "next_observations", "actions", "action_masks", "next_action_masks"):
        ours, theirs = getattr(back, name), getattr(dataset, name)
        assert (ours is None) == (theirs is None), name
        for agent in dataset.agents if theirs is not None else []:
            assert ours[agent].dtype == theirs[agent].dtype and np.array_equal(ours[agent], theirs[agent]), (name, agent)
    assert back.episode_seeds == dataset.episode_seeds and back.episode_behavior == dataset.episode_behavior
    assert back.default_actions.keys() == dataset.default_actions.keys()


def test_round_trip_grid_world_bit_for_bit_in_og_marl_layout(fbx, tmp_path, monkeypatch):
    from flashbax.vault import Vault

    monkeypatch.setattr(vault, "EXPORT_CHUNK", 3)  # several appending writes
    dataset = ma_offline_envs.create_dataset("mine/grid-v0", GRID, episodes=8, seed=4, root=tmp_path / "d", progress=False)
    assert dataset.num_transitions > 2 * 3
    folder = export_vault("mine/grid-v0", tmp_path / "vaults", root=tmp_path / "d")
    assert folder == tmp_path / "vaults" / "ma_offline_envs" / "cliff_nav-v0" / "cliff_nav-v0.vlt" / "grid-v0"
    # OG-MARL's loader (replay_buffers.FlashbaxReplayBuffer.populate_from_vault) opens it by these names
    experience = (
        Vault(vault_name="ma_offline_envs/cliff_nav-v0/cliff_nav-v0.vlt", vault_uid="grid-v0", rel_dir=str(tmp_path / "vaults"))
        .read()
        .experience
    )
    assert experience["observations"].shape == (1, dataset.num_transitions, 2, 2) and experience["observations"].dtype == np.float32
    assert experience["rewards"].shape == (1, dataset.num_transitions, 2) and experience["infos"]["state"].shape == (
        1,
        dataset.num_transitions,
        2,
    )
    assert experience["infos"]["legals"].shape == (1, dataset.num_transitions, 2, 3) and (experience["infos"]["legals"] == 1).all()
    back = import_vault(folder.parent, "grid-v0", GRID, dataset_id="mine/grid-back-v0", root=tmp_path / "d", progress=False)
    assert_same_dataset(back, dataset)
    with pytest.raises(VaultError, match="exists already"):
        export_vault(dataset, tmp_path / "vaults")


def test_round_trip_with_action_masks(grid_vault, tmp_path):
    path, _, _ = grid_vault
    dataset = import_vault(path, "Random", GRID, dataset_id="og/masked-v0", root=tmp_path, progress=False)
    folder = export_vault(dataset, tmp_path / "vaults", uid="Random")
    back = import_vault(folder.parent, "Random", GRID, dataset_id="og/masked-back-v0", root=tmp_path, progress=False)
    assert back.action_masks is not None
    assert_same_dataset(back, dataset)


def test_round_trip_mujoco_bit_for_bit_exact_and_float32_as_og_marl(fbx, tmp_path):
    dataset = ma_offline_envs.create_dataset(
        "mine/cheetah-v0", CHEETAH, episodes=2, env_kwargs={"max_cycles": 15}, root=tmp_path, progress=False
    )
    exact = export_vault(dataset, tmp_path / "vaults", uid="exact", exact=True)
    assert exact.parent == tmp_path / "vaults" / "ma_offline_envs" / "gymnasium_mamujoco" / "2halfcheetah.vlt"
    assert_same_dataset(
        import_vault(exact.parent, "exact", CHEETAH, {"max_cycles": 15}, dataset_id="mine/exact-v0", root=tmp_path, progress=False), dataset
    )
    single = export_vault(dataset, tmp_path / "vaults", uid="float32")
    arrays, _ = read_vault(single.parent, "float32")
    assert {arrays[k].dtype for k in ("observations", "actions", "rewards", "infos/state")} == {np.dtype(np.float32)}
    back = import_vault(single.parent, "float32", CHEETAH, {"max_cycles": 15}, dataset_id="mine/single-v0", root=tmp_path, progress=False)
    for agent in dataset.agents:
        assert np.array_equal(back.observations[agent], dataset.observations[agent].astype(np.float32).astype(np.float64))
    assert np.array_equal(back.rewards, dataset.rewards.astype(np.float32).astype(np.float64))
