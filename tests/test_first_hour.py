"""A stranger's first hour (issue 29): a plug-in that sweeps, third-party environments that record, rewards kept per agent,
default actions from the CLI, a split that saves by ID, what a resumed run says, and a dataset that opens fast."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import learners
import ma_offline_envs
from learners.experiments.sweep import SweepConfig, markdown_table, planned_runs
from ma_offline_envs.cli import app

REPO = Path(__file__).resolve().parents[1]
GRID = "cliffnav/random-v0"
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def grid_built(tmp_path_factory):
    """cliffnav/random-v0 built once for this module's tests."""
    root = tmp_path_factory.mktemp("grid")
    ma_offline_envs.build_dataset(GRID, root=root, progress=False)
    return root


@pytest.fixture
def grid(grid_built, minari_root):
    """The built grid-world dataset, copied into this test's own datasets folder."""
    shutil.copytree(grid_built, minari_root)
    return GRID


# --- defect 1: the sweep passes `preset` only to learners that take one ------------------------------------------------


@pytest.fixture
def bc_example(monkeypatch):
    """examples/plugin_bc's learner, registered by its entry-point target (a learner without a `preset` parameter)."""
    monkeypatch.syspath_prepend(str(REPO / "examples" / "plugin_bc"))
    monkeypatch.setitem(learners.registry._registered, "bc-example", "bc_plugin:BehaviorCloning")
    return "bc-example"


def test_sweep_gives_the_preset_only_to_learners_that_take_one(bc_example, grid, tmp_path):
    config = SweepConfig(learners=(bc_example, "bc", "cast-bcq", "i-bcq"), datasets=(GRID,), seeds=1, steps=4, eval_every=4)
    presets = {run.label: run.hyperparameters.get("preset") for run in planned_runs(tmp_path, config)}
    # on the grid world: the plug-in, discrete BC and discrete CAST-BCQ have no preset parameter; discrete I-BCQ has one
    assert presets == {"bc-example": None, "BC": None, "CAST-BCQ": None, "I-BCQ": "cpu"}


def test_a_plugin_and_the_grid_world_learners_sweep_from_the_cli(bc_example, grid, tmp_path):
    out = tmp_path / "sweep"
    args = ["sweep", "--out", out, "--dataset", GRID, "--seeds", 1, "--steps", 4, "--eval-every", 4, "--eval-episodes", 1]
    result = invoke(*args, "--learner", bc_example, "--learner", "bc", "--learner", "cast-bcq", "--no-ablations", "--workers", 1)
    assert result.exit_code == 0, result.output
    table = (out / "results.md").read_text()
    assert all(f"| {label} |" in table for label in ("bc-example", "BC", "CAST-BCQ"))
    assert "MuJoCo" not in table  # a grid-world sweep's table says nothing of MuJoCo's budget


def test_a_mujoco_sweep_table_still_names_the_release_budget():
    config = SweepConfig(learners=("bc",), datasets=("mamujoco/hopper-3x1/medium-expert-v0",), seeds=1)
    assert "2e4 on MuJoCo" in markdown_table([], config)


# --- defects 2-4: PettingZoo's own environments record; every agent's reward is kept; default actions from the CLI ------

MULTIWALKER = "pettingzoo.sisl.multiwalker_v10:parallel_env"
THIRD_PARTY = {  # module: arguments that keep a recording short
    "pettingzoo.sisl.multiwalker_v10": {"max_cycles": 20},
    "pettingzoo.sisl.pursuit_v6": {"max_cycles": 10},
    # pistonball records too, but its pixel Boxes' per-pixel bounds make 45 MB of Minari metadata JSON: a minute in a test
    "pettingzoo.butterfly.pistonball_v6": None,
    "pettingzoo.butterfly.cooperative_pong_v6": {"max_cycles": 10},
}


@pytest.fixture
def pettingzoo_extras():
    for module in ("Box2D", "pygame", "pymunk", "scipy"):  # the `test` extra installs them
        pytest.importorskip(module)


@pytest.mark.parametrize("module", THIRD_PARTY)
def test_pettingzoo_environments_that_refuse_state_before_reset_record(pettingzoo_extras, module):
    import importlib

    from ma_offline_envs.data.collect import has_state

    assert has_state(importlib.import_module(module).parallel_env())  # asked before reset(): no AssertionError
    if THIRD_PARTY[module] is None:
        return
    dataset = ma_offline_envs.create_dataset(
        f"mine/{module.rpartition('.')[2].replace('_', '-')}",
        f"{module}:parallel_env",
        "random",
        episodes=1,
        env_kwargs=THIRD_PARTY[module],
        default_actions={"*": 0} if "pursuit" in module or "pong" in module else None,  # Discrete, no default_action
        team_reward="sum",  # pistonball's and pursuit's agents are rewarded apart
        progress=False,
    )
    assert dataset.num_transitions == len(dataset.states) > 0
    assert dataset.states.shape[1:] == dataset.state_space.shape


def test_stock_multiwalker_records_the_step_where_a_walker_falls(pettingzoo_extras):
    # remove_on_fall=True (the default): state() fails once a walker has fallen, so the final state repeats the one before
    dataset = ma_offline_envs.create_dataset("mine/multiwalker-v0", MULTIWALKER, "random", episodes=1, progress=False)
    assert dataset.terminations[-1] and not dataset.truncations[-1]
    np.testing.assert_array_equal(dataset.next_states[-1], dataset.states[-1])
    assert dataset.team_reward == "equal" and dataset.agent_rewards is None  # shared_reward=True: one reward for all


def test_unequal_rewards_need_a_rule_and_every_agents_reward_is_kept(pettingzoo_extras):
    kwargs = {"shared_reward": False, "max_cycles": 30}
    with pytest.raises(ValueError, match=r"rewards differ at step 0 of episode 0 \(walker_0 .*--team-reward sum\|mean\|AGENT"):
        ma_offline_envs.create_dataset("mine/walkers-v0", MULTIWALKER, "random", episodes=1, env_kwargs=kwargs, progress=False)
    by_rule = {}
    for rule in ("sum", "mean", "walker_1"):
        by_rule[rule] = ma_offline_envs.create_dataset(
            f"mine/walkers-{rule.replace('_', '')}-v0",
            MULTIWALKER,
            "random",
            episodes=2,
            env_kwargs=kwargs,
            team_reward=rule,
            progress=False,
        )
    dataset = by_rule["sum"]
    own = np.stack([dataset.agent_rewards[a] for a in dataset.agents])
    assert not np.allclose(own[0], own[1])  # the walkers were rewarded apart, and each one's reward is in the dataset
    np.testing.assert_allclose(dataset.rewards, own.sum(axis=0))
    np.testing.assert_allclose(by_rule["mean"].rewards, own.mean(axis=0))  # the same seeds: the same episodes
    np.testing.assert_array_equal(by_rule["walker_1"].rewards, own[1])
    assert [d.team_reward for d in by_rule.values()] == ["sum", "mean", "walker_1"]
    assert dataset.metadata["ma_offline_envs"]["team_reward"] == "sum"
    assert dataset.episode(1).agent_rewards["walker_2"].shape == (len(dataset.episode(1)),)
    with pytest.raises(ValueError, match="neither one of equal, sum, mean nor an agent"):
        ma_offline_envs.create_dataset("mine/walkers-v9", MULTIWALKER, "random", episodes=1, team_reward="max", progress=False)


def test_recipes_record_no_team_reward_rule_and_keep_their_bytes(grid):
    dataset = ma_offline_envs.load_dataset(GRID, progress=False)
    assert dataset.team_reward == "equal" and dataset.agent_rewards is None
    assert "team_reward" not in dataset.metadata["ma_offline_envs"]  # the committed cards' digests hold (test_datasets.py)


def test_cli_create_takes_default_actions_and_a_team_reward(pettingzoo_extras):
    pursuit = "pettingzoo.sisl.pursuit_v6:parallel_env"
    base = ["create", pursuit, "--id", "mine/pursuit-v0", "--episodes", 1, "--env-kwarg", "max_cycles=5", "--team-reward", "sum"]
    refused = invoke(*base)
    assert refused.exit_code == 1 and "--default-action AGENT=VALUE" in refused.output and "Traceback" not in refused.output
    bad = invoke(*base, "--default-action", "pursuer_0")
    assert bad.exit_code == 1 and "--default-action takes AGENT=VALUE" in bad.output
    done = invoke(*base, "--default-action", "*=0", "--default-action", "pursuer_3=4")
    assert done.exit_code == 0, done.output
    dataset = ma_offline_envs.load_dataset("mine/pursuit-v0")
    assert dataset.default_actions["pursuer_0"] == 0 and dataset.default_actions["pursuer_3"] == 4
    assert dataset.team_reward == "sum" and set(dataset.agent_rewards) == set(dataset.agents)


# --- defect 5: a split single-agent dataset is written by ID, loads by ID and trains from the CLI -----------------------


def test_a_split_is_written_by_id_loads_by_id_and_trains(tmp_path):
    from test_mamujoco_datasets import single_agent_minari  # a small single-agent dataset made with Minari's own API

    single_agent_minari("local/halfcheetah-test-v0", "HalfCheetah-v5", episodes=2, steps=10)
    in_memory = ma_offline_envs.split_minari_dataset("local/halfcheetah-test-v0", "HalfCheetah", "2x3")
    saved = ma_offline_envs.split_minari_dataset("local/halfcheetah-test-v0", "HalfCheetah", "2x3", dataset_id="mine/cheetah-split-v0")
    loaded = ma_offline_envs.load_dataset("mine/cheetah-split-v0")
    assert saved.dataset_id == loaded.dataset_id == "mine/cheetah-split-v0"
    for agent in in_memory.agents:
        np.testing.assert_array_equal(loaded.observations[agent], in_memory.observations[agent])
        np.testing.assert_array_equal(loaded.actions[agent], in_memory.actions[agent])
    np.testing.assert_array_equal(loaded.rewards, in_memory.rewards)
    assert loaded.episode_seeds == in_memory.episode_seeds and loaded.reference_scores == in_memory.reference_scores
    assert loaded.pettingzoo_env_id == "ma_offline_envs/HalfCheetah-2x3-v0"
    assert loaded.metadata["ma_offline_envs"]["recipe"]["params"]["minari_dataset"] == "local/halfcheetah-test-v0"
    with pytest.raises(ma_offline_envs.DatasetError, match="exists already"):
        ma_offline_envs.split_minari_dataset("local/halfcheetah-test-v0", "HalfCheetah", "2x3", dataset_id="mine/cheetah-split-v0")
    out = tmp_path / "run"
    args = ["--out", out, "--steps", 2, "--batch-size", 4, "--eval-every", 2, "--eval-episodes", 1]
    trained = invoke("train", "bc", "mine/cheetah-split-v0", *args)
    assert trained.exit_code == 0, trained.output
    assert (out / "checkpoint.pt").is_file()


# --- defect 6: a resumed run says so; Ctrl-C says one line; `render --every K` keeps real time ---------------------------


def test_a_resumed_run_says_it_resumed(grid, tmp_path):
    out = tmp_path / "run"
    args = ["train", "bc", GRID, "--out", out, "--eval-every", 2, "--eval-episodes", 1]
    first = invoke(*args, "--steps", 2)
    assert first.exit_code == 0, first.output
    assert "resuming" not in first.output
    again = invoke(*args, "--steps", 4)
    assert again.exit_code == 0, again.output
    assert f"resuming {out} from its checkpoint at step 2" in " ".join(again.output.split())


def test_ctrl_c_prints_one_line(monkeypatch):
    def interrupted(root=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(ma_offline_envs, "list_datasets", interrupted)
    result = invoke("list")
    assert result.exit_code == 130
    assert result.output.strip().splitlines() == ["interrupted (Ctrl-C); `train` and `sweep` run again resume from their last checkpoints"]


def test_render_every_k_divides_the_frame_rate(grid, tmp_path):
    from ma_offline_envs.video import read_video

    gif = tmp_path / "every.gif"
    result = invoke("render", GRID, "--out", gif, "--every", 2, "--max-steps", 6)
    assert result.exit_code == 0, result.output
    meta, _ = read_video(gif)
    assert meta["fps"] == pytest.approx(4 / 2)  # cliff_nav's render_fps 4, every 2nd frame: real time


# --- speed: a verified dataset is not hashed again until its file changes; the CLI starts without torch ----------------


@pytest.fixture
def hashes(monkeypatch):
    """The data files hashed from now on (and no racy-fingerprint window: these files were all just copied)."""
    from ma_offline_envs.data import storage, verified

    monkeypatch.setattr(verified, "RACY_NS", 0)
    hashed = []
    real = storage.file_sha256
    monkeypatch.setattr(storage, "file_sha256", lambda path: hashed.append(path) or real(path))
    return hashed


def data_file(dataset_id: str) -> Path:
    from ma_offline_envs.data import storage

    return storage.dataset_dir(dataset_id) / "data" / storage.DATA_FILE


def test_a_verified_dataset_is_hashed_once_until_its_file_changes(grid, hashes):
    from ma_offline_envs.data import storage, verified

    storage.check_dataset(grid)
    storage.check_dataset(grid)
    ma_offline_envs.load_dataset(grid)
    assert len(hashes) == 1 and (storage.dataset_dir(grid) / verified.RECORD).is_file()
    storage.check_dataset(grid, verify=True)  # doctor --verify hashes whatever is remembered
    assert len(hashes) == 2
    path = data_file(grid)
    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 1))  # touched: a new fingerprint
    storage.check_dataset(grid)
    assert len(hashes) == 3
    storage.check_dataset(grid)
    assert len(hashes) == 3


def test_a_verified_dataset_opens_memory_mapped_and_a_changed_kept_array_is_decoded_again(grid, hashes):
    from ma_offline_envs.data import storage, verified

    decoded = ma_offline_envs.load_dataset(grid)  # verified, decoded from the HDF5, its arrays kept
    kept = ma_offline_envs.load_dataset(grid)
    assert isinstance(kept.rewards, np.memmap) and not kept.rewards.flags.writeable
    for agent in decoded.agents:
        np.testing.assert_array_equal(kept.next_observations[agent], decoded.next_observations[agent])
    np.testing.assert_array_equal(kept.episode_starts, decoded.episode_starts)
    assert kept.episode_seeds == decoded.episode_seeds and len(hashes) == 1
    np.save(storage.dataset_dir(grid) / verified.ARRAYS / "rewards.npy", np.zeros_like(decoded.rewards))  # an edited kept array
    again = ma_offline_envs.load_dataset(grid)
    assert not isinstance(again.rewards, np.memmap)  # decoded from the verified HDF5 again
    np.testing.assert_array_equal(again.rewards, decoded.rewards)


def test_a_byte_edited_after_a_cached_verification_is_caught_on_the_next_open(grid, hashes):
    from ma_offline_envs.data import storage, verified

    ma_offline_envs.load_dataset(grid)  # verified and remembered
    path = data_file(grid)
    before = path.stat()
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))  # the same size
    os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))  # even with the old mtime: the ctime moved
    with pytest.raises(ma_offline_envs.DatasetCorruptedError, match="checksum"):
        ma_offline_envs.load_dataset(grid)
    assert not (storage.dataset_dir(grid) / verified.RECORD).exists()  # forgotten: every open hashes it until it is rebuilt
    assert not (storage.dataset_dir(grid) / verified.ARRAYS).exists()


def test_doctor_verify_hashes_what_a_fingerprint_cannot_see(grid, hashes):
    from ma_offline_envs.data import storage, verified

    path = data_file(grid)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    folder = storage.dataset_dir(grid)
    key = storage.verification_key(storage.read_metadata(grid))
    verified.remember(folder, storage.datasets_root(), path, key, verified.fingerprint(path))  # as if it had passed (bit rot)
    assert invoke("doctor").exit_code == 0  # trusts the remembered verification
    result = invoke("doctor", "--verify")
    assert result.exit_code == 1 and "checksum" in result.output


def test_a_fresh_file_is_not_remembered(grid):
    from ma_offline_envs.data import storage, verified

    storage.check_dataset(grid)  # the copy was written just now: its fingerprint could still change within the clock tick
    assert not (storage.dataset_dir(grid) / verified.RECORD).exists()


def test_the_cli_starts_without_torch_minari_or_the_learners():
    code = "import sys, ma_offline_envs.cli; print(sorted(m for m in ('torch', 'minari', 'h5py', 'learners.registry') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --- the demo: the paper's point in minutes, a table that reads at 80 columns --------------------------------------------


def test_the_demo_table_fits_80_columns_and_casts_learner_keeps_its_own_defaults(monkeypatch):
    from rich.console import Console

    from learners.cli import compact_tables
    from learners.experiments import gridworld

    assert gridworld.DEMO["variants"] == ("CAST-BCQ", "BCQ (centralized)", "I-BCQ", "I-ICQ")
    assert gridworld.VARIANTS["CAST-BCQ"] == ("cast-bcq", {})  # the learner's default partners, whatever they are
    monkeypatch.setattr(gridworld, "goal_episodes", lambda dataset_id, seed: 5)
    config = gridworld.ComparisonConfig(**gridworld.DEMO, eval_every=250, eval_episodes=1)
    curve = [(step, 6.0, 1.0, 0.0) for step in (250, 500, 750, 1000)]
    results = [
        {
            "group": "random-1000",
            "label": label,
            "seed": seed,
            "dataset_seed": None,
            "final_return": 6.0,
            "final_success": 1.0,
            "curve": curve,
        }
        for label in config.variants
        for seed in range(config.seeds)
    ]
    console = Console(width=80, record=True)
    for table in compact_tables(results, config):
        console.print(table)
    text = console.export_text()
    assert all(len(line) <= 80 for line in text.splitlines())
    assert all(f"{label} " in text for label in config.variants)  # every learner's name on one line
    assert "3/3" in text and "6.0" in text
