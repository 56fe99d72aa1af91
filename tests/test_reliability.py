"""Attacks of a hostile or unlucky user (issue 15), one test per kind, each asserting the safe behavior."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pettingzoo
import pytest
from typer.testing import CliRunner

import learners
import ma_offline_envs
from learners.common.checkpoint import CheckpointError
from learners.common.training import RunMismatchError
from ma_offline_envs import DatasetCorruptedError, DatasetError, delete_dataset, load_dataset
from ma_offline_envs.cli import app
from ma_offline_envs.data import recipes, storage
from ma_offline_envs.data.errors import InvalidDatasetIdError
from ma_offline_envs.data.locks import try_lock

ID = "cliffnav/random-v0"
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_one_line_error(result, *fragments):
    """Exit code 1, an `error:` line, no traceback."""
    assert result.exit_code == 1, result.output
    assert "error:" in result.output and "Traceback" not in result.output, result.output
    assert isinstance(result.exception, SystemExit), repr(result.exception)
    text = " ".join(result.output.split())
    for fragment in fragments:
        assert fragment in text, result.output


# --- 1. nothing outside the datasets root is deleted or written -------------------------------------------------


@pytest.fixture
def victim(tmp_path):
    """A folder beside the datasets root that looks like a dataset (it has data/)."""
    folder = tmp_path / "victim"
    (folder / "data").mkdir(parents=True)
    (folder / "data" / "precious.txt").write_text("keep me")
    return folder


@pytest.mark.parametrize("attack", ["../victim", "ABSOLUTE", "cliffnav/../../victim", "./victim", ".hidden-v0", "", "a//b-v0"])
def test_delete_refuses_ids_that_are_paths(tmp_path, victim, attack):
    root = tmp_path / "root"
    root.mkdir()
    dataset_id = str(victim) if attack == "ABSOLUTE" else attack
    assert_one_line_error(invoke("delete", dataset_id, "--root", root), "is not a dataset ID")
    with pytest.raises(InvalidDatasetIdError):
        delete_dataset(dataset_id, root)
    assert (victim / "data" / "precious.txt").read_text() == "keep me"


def test_symlinks_out_of_the_root_are_never_followed(tmp_path, victim):
    root = tmp_path / "root"
    (root / "evil").mkdir(parents=True)
    (root / "evil" / "thing-v0").symlink_to(victim, target_is_directory=True)  # a dataset folder that is a link
    (root / "outside").symlink_to(tmp_path, target_is_directory=True)  # a namespace that is a link
    for dataset_id in ("evil/thing-v0", "outside/victim"):
        with pytest.raises((DatasetError, InvalidDatasetIdError)):
            delete_dataset(dataset_id, root)
    with pytest.raises(DatasetError, match="outside the datasets root"):
        delete_dataset("evil/thing-v0", root)
    (tmp_path / "victim-v0" / "data").mkdir(parents=True)
    with pytest.raises(DatasetError, match="outside the datasets root"):
        delete_dataset("outside/victim-v0", root)
    with pytest.raises(DatasetError, match="outside the datasets root"):
        storage.write_dataset("outside/victim-v0", [], **_write_args(), root=root, overwrite=True)
    assert (victim / "data" / "precious.txt").read_text() == "keep me"
    assert (tmp_path / "victim-v0" / "data").is_dir()


def _write_args() -> dict:
    from gymnasium import spaces

    return {
        "env_id": "ma_offline_envs/CliffNav-v0",
        "pettingzoo_env_id": "ma_offline_envs/cliff_nav-v0",
        "algorithm_name": "test",
        "description": "test",
        "ref_min_score": 0.0,
        "ref_max_score": 1.0,
        "state_space": spaces.MultiDiscrete([6, 4]),
        "default_actions": {"agent_0": 1, "agent_1": 1},
        "recipe": {},
    }


def test_delete_still_removes_a_real_dataset(minari_root):
    load_dataset(ID, progress=False)
    delete_dataset(ID)
    assert not (minari_root / ID).exists() and minari_root.is_dir()


def test_load_refuses_path_ids_before_touching_disk(tmp_path):
    for bad in ("../x-v0", "/etc/passwd-v0", "cliffnav/random"):
        with pytest.raises(InvalidDatasetIdError):
            load_dataset(bad, root=tmp_path / "root")
    assert not (tmp_path / "root").exists()


# --- 2. a run folder resumes only the run it holds -------------------------------------------------------------------


def test_train_never_resumes_into_an_unrelated_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = invoke("train", "cast-bcq", "cliffnav/random-1000-v0", "--steps", 40, "--eval-every", 20, "--eval-episodes", 1)
    assert first.exit_code == 0, first.output
    second = invoke("train", "cast-bcq", "cliffnav/random-v0", "--dataset-seed", 3, "--steps", 40, "--eval-every", 20, "--eval-episodes", 1)
    assert second.exit_code == 0, second.output
    runs = sorted(p.parent.relative_to(tmp_path).as_posix() for p in tmp_path.glob("runs/**/checkpoint.pt"))
    assert runs == ["runs/cast-bcq/cliffnav-random-1000-v0/seed0", "runs/cast-bcq/cliffnav-random-seed3-v0/seed0"]
    record = json.loads((tmp_path / runs[1] / "config.json").read_text())
    assert record["run_identity"]["dataset"] == "cliffnav/random-seed3-v0" and record["run_identity"]["dataset_seed"] == 3

    # the attack of the issue, with one shared --out
    shared = tmp_path / "shared"
    common = ["--steps", 40, "--eval-every", 20, "--eval-episodes", 1, "--out", shared]
    assert invoke("train", "cast-bcq", "cliffnav/random-1000-v0", *common).exit_code == 0
    config_before = (shared / "config.json").read_text()
    mismatch = invoke("train", "cast-bcq", "cliffnav/random-v0", "--dataset-seed", 3, *common)
    assert_one_line_error(mismatch, "holds another run", "dataset (folder: 'cliffnav/random-1000-v0'", "--no-resume")
    assert (shared / "config.json").read_text() == config_before  # the record still describes the folder's run
    for option, fields in ((["--seed", 1], "seed (folder: 0"), (["--batch-size", 64], "batch_size"), (["--hyper", '{"lr": 0.01}'], "lr")):
        assert_one_line_error(invoke("train", "cast-bcq", "cliffnav/random-1000-v0", *common, *option), fields)
    assert invoke("train", "cast-bcq", "cliffnav/random-v0", "--dataset-seed", 3, *common, "--no-resume").exit_code == 0


def test_steps_extend_a_run_or_are_refused(tmp_path, capsys):
    dataset = load_dataset(ID, progress=False)
    spec = learners.LearnerSpec.from_dataset(dataset)
    out = tmp_path / "run"

    def run(steps, learner=None):
        model = learner or learners.make("i-bcq", spec, seed=0)
        config = learners.TrainConfig(steps=steps, eval_every=10, eval_episodes=1)
        return learners.train(model, dataset, config, learner_name="i-bcq", out_dir=out, progress=True)

    assert [row["step"] for row in run(20)] == [10, 20]
    with pytest.raises(RunMismatchError, match="would shorten it"):
        run(10)
    extended = run(30)
    assert [row["step"] for row in extended] == [10, 20, 30]
    assert "extending" in capsys.readouterr().err
    assert json.loads((out / "config.json").read_text())["extended_from_steps"] == 20
    uninterrupted = learners.train(
        learners.make("i-bcq", spec, seed=0),
        dataset,
        learners.TrainConfig(steps=30, eval_every=10, eval_episodes=1),
        learner_name="i-bcq",
        out_dir=tmp_path / "straight",
    )
    assert [r["return_mean"] for r in extended] == [r["return_mean"] for r in uninterrupted]


def test_a_run_folder_has_one_writer(tmp_path):
    dataset = load_dataset(ID, progress=False)
    spec = learners.LearnerSpec.from_dataset(dataset)
    out = tmp_path / "run"
    out.mkdir()

    def train():
        config = learners.TrainConfig(steps=2, eval_every=1, eval_episodes=1)
        learners.train(learners.make("i-bcq", spec), dataset, config, learner_name="i-bcq", out_dir=out)

    with try_lock(out / ".lock") as held:  # another process training there
        assert held
        with pytest.raises(RunMismatchError, match="in use by another training process"):
            train()
    train()
    (out / ".checkpoint.pt.123.abcd.tmp").write_bytes(b"half")  # left by a killed writer of this run folder
    train()
    assert not list(out.glob(".*.tmp")) and (out / "checkpoint.pt").is_file()


# --- 3. a killed sweep takes its workers with it --------------------------------------------------------------------


def _children(pid: int) -> set[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return {int(p) for p in path.read_text().split()} if path.exists() else set()


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "State:\tZ" not in status


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find the workers")
def test_killing_a_sweep_kills_its_workers(tmp_path, minari_root):
    load_dataset(ID, progress=False)  # built before the workers start, as execute_all does
    script = textwrap.dedent(
        f"""
        from learners.common.training import TrainConfig
        from learners.experiments.runs import Run, execute_all
        runs = [Run("g", "I-BCQ", "i-bcq", {{}}, {ID!r}, None, seed, {str(tmp_path)!r} + f"/run{{seed}}",
                    TrainConfig(steps=10**7, eval_every=10**6, eval_episodes=1, seed=seed)) for seed in range(2)]
        for _ in execute_all(runs, workers=2, progress=False):
            pass
        """
    )
    env = {**os.environ, "MINARI_DATASETS_PATH": str(minari_root)}
    sweep = subprocess.Popen([sys.executable, "-c", script], env=env)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not all((tmp_path / f"run{s}" / "config.json").exists() for s in range(2)):
            time.sleep(0.2)
        workers = _children(sweep.pid)
        assert len(workers) >= 2 and all((tmp_path / f"run{s}" / "config.json").exists() for s in range(2))
    finally:
        sweep.send_signal(signal.SIGKILL)
        sweep.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in workers), "the workers outlived the killed sweep"


# --- 4. what a killed build leaves is cleaned ------------------------------------------------------------------------


def test_stale_staging_is_removed_by_the_next_build_and_by_doctor(minari_root):
    staging = minari_root / storage.STAGING_DIR
    killed = staging / ("0" * 32)
    (killed / "cliffnav").mkdir(parents=True)
    (killed / "cliffnav" / "big.hdf5").write_bytes(b"x" * 1000)
    running = staging / ("1" * 32)
    running.mkdir()
    with try_lock(staging / f"{running.name}.lock") as held:  # a build that is still writing
        assert held
        load_dataset(ID, progress=False)
        assert not killed.exists() and running.is_dir()
    killed.mkdir()
    listed = invoke("doctor", "--no-clean")
    assert listed.exit_code == 0 and "found the staging folder" in listed.output and killed.exists()
    cleaned = invoke("doctor")
    assert cleaned.exit_code == 0, cleaned.output
    assert not staging.exists() and "removed" in cleaned.output and ID in cleaned.output and "ok" in cleaned.output


def test_doctor_reports_a_corrupted_dataset(minari_root):
    load_dataset(ID, progress=False)
    data_file = minari_root / ID / "data" / storage.DATA_FILE
    data_file.write_bytes(data_file.read_bytes()[:-10])
    assert_one_line_error(invoke("doctor"), "1 dataset(s) failed")


# --- 5. the checksums cover what changes results --------------------------------------------------------------------


def _edit_metadata(root: Path, edit) -> None:
    path = root / ID / "data" / "metadata.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "edit",
    [
        lambda m: m.update(ref_max_score=m["ref_max_score"] * 2),
        lambda m: m["ma_offline_envs"]["reference_scores"].update(ref_min_score=-99.0),
        lambda m: m["ma_offline_envs"]["default_actions"].update(agent_0=0),
        lambda m: m.update(total_episodes=m["total_episodes"] - 1),
        lambda m: m["ma_offline_envs"].update(pettingzoo_env_id="ma_offline_envs/Hopper-3x1-v0"),
    ],
    ids=["ref_max_score", "reference_scores", "default_actions", "total_episodes", "eval_env"],
)
def test_editing_result_changing_metadata_is_detected(minari_root, edit):
    load_dataset(ID, progress=False)
    _edit_metadata(minari_root, edit)
    with pytest.raises(DatasetCorruptedError, match="manifest.*--force"):
        load_dataset(ID)
    assert_one_line_error(invoke("show", ID), "fails its sha256 manifest")


def test_missing_metadata_is_a_clear_error_not_a_rebuild(minari_root):
    load_dataset(ID, progress=False)
    (minari_root / ID / "data" / "metadata.json").unlink()
    with pytest.raises(DatasetCorruptedError, match="metadata.json is missing.*--force"):
        load_dataset(ID)
    with pytest.raises(DatasetCorruptedError, match="is missing"):
        ma_offline_envs.build_dataset(ID, progress=False)
    ma_offline_envs.build_dataset(ID, progress=False, force=True)
    assert load_dataset(ID).num_episodes == 100


def test_a_flipped_byte_in_a_checkpoint_is_refused(tmp_path):
    dataset = load_dataset(ID, progress=False)
    learner = learners.make("cast-bcq", learners.LearnerSpec.from_dataset(dataset), seed=0)
    path = tmp_path / "model.pt"
    learner.save(path)
    data = bytearray(path.read_bytes())
    flipped = 0
    for offset in range(len(data) // 3, len(data), max(1, len(data) // 50)):  # flips across the file: none may load silently
        changed = bytearray(data)
        changed[offset] ^= 0x01
        path.write_bytes(bytes(changed))
        with pytest.raises(CheckpointError):
            learner.load(path)
        flipped += 1
    assert flipped > 10
    path.write_bytes(bytes(data))
    learner.load(path)


# --- 6. every expected failure is one line ---------------------------------------------------------------------------


def test_unwritable_root_fails_before_the_recipe_runs(tmp_path, monkeypatch):
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("")

    def never(*args, **kwargs):
        raise AssertionError("the recipe ran although the root is not writable")

    monkeypatch.setitem(recipes.DATASETS, ID, dataclasses.replace(recipes.DATASETS[ID], build=never))
    assert_one_line_error(invoke("build", ID, "--root", not_a_folder / "root"), "is not writable")
    assert_one_line_error(invoke("show", ID, "--root", not_a_folder / "root"), "is not writable")


def test_corrupted_checkpoint_on_resume_is_one_line(tmp_path):
    out = tmp_path / "run"
    args = ["train", "i-bcq", ID, "--out", out, "--steps", 4, "--eval-every", 2, "--eval-episodes", 1]
    assert invoke(*args).exit_code == 0
    (out / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert_one_line_error(invoke(*args), "not a readable checkpoint")


def test_a_dataset_with_an_action_outside_its_space_is_refused(minari_root):
    from ma_offline_envs.data.collect import rollout

    env = pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0")
    episodes = [rollout(env, lambda obs, rng: {"agent_0": 2, "agent_1": 1}, 0, {a: "scripted" for a in env.possible_agents}, 0)]
    episodes[0].actions["agent_1"][0] = 7  # what a buggy converter writes
    storage.write_dataset("test/bad-actions-v0", episodes, **_write_args())
    with pytest.raises(DatasetCorruptedError, match="agent_1's actions lie outside its action space Discrete\\(3\\)"):
        load_dataset("test/bad-actions-v0")
    assert_one_line_error(invoke("train", "i-bcq", "test/bad-actions-v0", "--steps", 2), "outside its action space")


# --- 7. environments take only actions of their spaces ---------------------------------------------------------------


@pytest.mark.parametrize("action", [2.7, "2", True, np.bool_(True), 3, -1, np.array([1]), None])
def test_grid_world_refuses_loose_actions(action):
    env = pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_0's action"):
        env.step({"agent_0": action, "agent_1": 1})


def test_grid_world_refuses_extra_agents_and_steps_after_the_end():
    env = pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not acting \\['agent_7'\\]"):
        env.step({"agent_0": 1, "agent_1": 1, "agent_7": 2})
    env.step({"agent_0": 1, "agent_1": 1})  # still fine
    env.step({"agent_0": np.int64(0), "agent_1": np.array(1)})  # off the cliff: NumPy integers are integers
    assert env.agents == []
    position = env.state().copy()
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step({"agent_0": 2, "agent_1": 1})
    assert np.array_equal(env.state(), position)


@pytest.mark.parametrize("bad", [np.inf, 1e30, np.nan, -1.5], ids=["inf", "1e30", "nan", "below"])
def test_mamujoco_refuses_non_finite_and_out_of_bounds_actions(bad):
    env = pettingzoo.make("parallel", "ma_offline_envs/Hopper-3x1-v0")
    env.reset(seed=0)
    actions = {a: np.zeros(1, np.float32) for a in env.agents}
    actions["agent_1"] = np.array([bad], np.float32)
    with pytest.raises(ValueError, match="agent_1's action .* Box"):
        env.step(actions)


def test_mamujoco_refuses_wrong_shapes_and_steps_after_the_end():
    env = pettingzoo.make("parallel", "ma_offline_envs/Hopper-3x1-v0", max_cycles=2)
    env.reset(seed=0)
    zeros = {a: np.zeros(1, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="agent_0's action has shape \\(3,\\)"):
        env.step({**zeros, "agent_0": np.zeros(3)})
    with pytest.raises(ValueError, match="agent_2's action has shape \\(\\) and dtype <U1"):
        env.step({**zeros, "agent_2": "a"})
    env.step({**zeros, "agent_0": [0.5]})  # a list of numbers of the right shape is an action
    env.step({a: np.zeros(1, np.float64) for a in env.agents})  # float64 too
    assert env.agents == []
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(zeros)


def test_mamujoco_aec_env_clips_as_pettingzoo_does():
    from ma_offline_envs.mamujoco import env as aec_env

    env = aec_env("Hopper", "3x1")
    env.reset(seed=0)
    assert env.agent_selection == "agent_0"
    env.step(np.array([5.0], np.float32))  # clipped to the bounds by PettingZoo's wrapper, then valid
    assert env.agent_selection == "agent_1"
