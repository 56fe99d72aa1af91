"""The plug-in contract and the conventions users check first (issue 16)."""

import ast
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import parallel_api_test
from typer.testing import CliRunner

import learners
import ma_offline_envs
from ma_offline_envs.cli import app

REPO = Path(__file__).resolve().parents[1]
ID = "cliffnav/random-v0"
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


# --- the contract, followed by a stranger -----------------------------------------------------------------------------


@pytest.fixture
def bc_plugin(tmp_path, monkeypatch):
    """examples/plugin_bc installed as a real distribution with its entry point (importlib.metadata finds it)."""
    dist = tmp_path / "bc_plugin_example-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: bc-plugin-example\nVersion: 0.1.0\n")
    pyproject = (REPO / "examples" / "plugin_bc" / "pyproject.toml").read_text()
    declared = pyproject.split(f'[project.entry-points."{learners.ENTRY_POINT_GROUP}"]')[1].split("[")[0]
    lines = [line.replace('"', "") for line in declared.strip().splitlines()]  # TOML strings -> entry_points.txt
    (dist / "entry_points.txt").write_text(f"[{learners.ENTRY_POINT_GROUP}]\n" + "\n".join(lines) + "\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(REPO / "examples" / "plugin_bc"))
    return "bc-example"


def test_the_example_plugin_follows_the_contract(bc_plugin, tmp_path):
    assert "entry point bc_plugin:BehaviorCloning" == learners.available()[bc_plugin]
    dataset = ma_offline_envs.load_dataset(ID, progress=False)
    spec = learners.LearnerSpec.from_dataset(dataset)
    learner = learners.make(bc_plugin, spec, seed=0, hidden=32)
    assert isinstance(learner, learners.Learner)
    config = learners.TrainConfig(steps=20, eval_every=10, eval_episodes=1)
    history = learners.train(learner, dataset, config, learner_name=bc_plugin, out_dir=tmp_path / "run")
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["learner_config"] == {"hidden": 32, "lr": 1e-3}
    assert "bc_loss" in history[-1]
    again = learners.make(bc_plugin, spec, seed=0, hidden=32)
    again.load_state_dict(learner.state_dict())
    observations, _ = pettingzoo.make("parallel", dataset.pettingzoo_env_id).reset(seed=0)
    assert again.act(observations) == learner.act(observations)


def test_a_learner_without_the_optional_attributes_is_a_learner(tmp_path):
    class Minimal:
        def __init__(self, spec, seed=0, speed=1):
            self.spec = spec

        def update(self, batch):
            return {}

        def act(self, observations):
            return {a: 1 for a in self.spec.agents}

        def state_dict(self):
            return {}

        def load_state_dict(self, state):
            pass

        def save(self, path):
            pass

        def load(self, path):
            pass

    dataset = ma_offline_envs.load_dataset(ID, progress=False)
    spec = learners.LearnerSpec.from_dataset(dataset)
    assert isinstance(Minimal(spec), learners.Learner)  # no `decentralized`, no `config`
    learners.register("minimal-test", Minimal)
    learner = learners.make("minimal-test", spec, speed=2)
    learners.train(
        learner,
        dataset,
        learners.TrainConfig(steps=2, eval_every=1, eval_episodes=1),
        learner_name="minimal-test",
        out_dir=tmp_path / "run",
        run_config={"preset": None, "hyperparameters": {"speed": 2}},
    )
    assert json.loads((tmp_path / "run" / "config.json").read_text())["learner_config"] == {"preset": None, "speed": 2}
    with pytest.raises(learners.registry.LearnerOptionError, match=r"does not take \['preset'\].*it takes \['speed'\]"):
        learners.make("minimal-test", spec, preset="cpu")


def test_preset_for_a_plugin_is_a_one_line_error(bc_plugin):
    result = invoke("train", bc_plugin, ID, "--preset", "cpu", "--steps", 2)
    assert result.exit_code == 1 and "does not take ['preset']" in result.output and "Traceback" not in result.output


def test_builtin_names_cannot_be_shadowed_by_accident():
    with pytest.raises(ValueError, match="'bcq' exists already"):
        learners.register("bcq", lambda spec, seed=0: None)
    learners.register("bcq-replaced-test", lambda spec, seed=0: "mine")
    learners.register("bcq-replaced-test", lambda spec, seed=0: "newer", replace=True)
    assert learners.make("bcq-replaced-test", None) == "newer"


# --- environments by the book ---------------------------------------------------------------------------------------


def test_one_hot_observations_work_with_supersuit():
    supersuit = pytest.importorskip("supersuit")
    env = pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0", observation_encoding="one_hot")
    assert env.observation_space("agent_0") == gymnasium.spaces.Box(0.0, 1.0, (10,), np.float32)
    observations, _ = env.reset(seed=0)
    assert np.array_equal(np.flatnonzero(observations["agent_0"]), [0, 6])  # x = 0, y = 0
    parallel_api_test(pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0", observation_encoding="one_hot"), num_cycles=50)
    stacked = supersuit.frame_stack_v2(pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0", observation_encoding="one_hot"), 3)
    observations, _ = stacked.reset(seed=0)
    observations, *_ = stacked.step({"agent_0": 2, "agent_1": 1})
    assert observations["agent_0"].shape == (30,)
    with pytest.raises(ValueError, match="observation_encoding"):
        pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0", observation_encoding="pixels")


def test_render_without_a_mode_warns_and_returns_none():
    for env in (pettingzoo.make("parallel", "ma_offline_envs/cliff_nav-v0"), gymnasium.make("ma_offline_envs/CliffNav-v0").unwrapped):
        env.reset(seed=0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert env.render() is None
        assert any("render mode" in str(w.message) for w in caught)


def test_joint_view_reports_is_success():
    joint = gymnasium.make("ma_offline_envs/CliffNav-v0")
    joint.reset(seed=0)
    infos = []
    for action in [(2, 1)] * 5 + [(1, 2)] * 3:
        _, _, terminated, _, info = joint.step({"agent_0": action[0], "agent_1": action[1]})
        infos.append(info)
    assert terminated and infos[-1]["is_success"] is True and not any(i["is_success"] for i in infos[:-1])


def test_mujoco_joint_view_passes_gymnasium_checker_with_its_render_check():
    from gymnasium.utils.env_checker import check_env

    from ma_offline_envs.mamujoco import human_render_available

    joint = gymnasium.make("ma_offline_envs/Hopper-3x1-Joint-v0").unwrapped
    assert ("human" in joint.metadata["render_modes"]) == human_render_available()
    check_env(joint)  # render check included: the metadata lists the modes that work here


def test_creating_a_mujoco_env_is_quiet(tmp_path):
    code = "import pettingzoo, ma_offline_envs; pettingzoo.make('parallel', 'ma_offline_envs/HalfCheetah-2x3-v0').reset(seed=0)"
    done = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "Adroit" not in done.stderr and "settotalmass" not in done.stdout + done.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_minari_show_says_how_to_rebuild():
    import minari

    ma_offline_envs.load_dataset(ID, progress=False)
    assert f"ma-offline build {ID} --force" in minari.load_dataset(ID).storage.metadata["code_permalink"]


# --- command line ---------------------------------------------------------------------------------------------------


def test_typos_get_close_suggestions():
    checked = invoke("check-env", "ma_offline_envs/cliffnav-v0")
    assert checked.exit_code == 1 and "Did you mean 'ma_offline_envs/cliff_nav-v0'" in checked.output
    shown = invoke("show", "cliffnav/randm-v0")
    suggestion = shown.output.split("Did you mean")[1].split("?")[0]
    assert "cliffnav/random-v0" in suggestion and "hopper" not in suggestion


def test_list_is_compact_unless_long():
    compact, long = invoke("list"), invoke("list", "--long")
    assert compact.exit_code == 0 and long.exit_code == 0
    assert "description" not in compact.output and "description" in long.output


def test_delete_argument_has_help():
    assert "not a path" in " ".join(invoke("delete", "--help").output.split())


def test_train_takes_a_root_and_mujoco_runs_print_no_nan_success(tmp_path):
    from test_sweep import DATASET, write_tiny_dataset

    root = tmp_path / "elsewhere"
    write_tiny_dataset(root)
    args = ["--steps", 2, "--eval-every", 2, "--eval-episodes", 1, "--preset", "cpu", "--out", tmp_path / "run"]
    result = invoke("train", "i-bcq", DATASET, "--root", root, *args)
    assert result.exit_code == 0, result.output
    assert "return" in result.output and "nan" not in result.output
    assert invoke("train", "i-bcq", DATASET, *args).exit_code == 1  # not in the default root


def test_the_environment_package_imports_no_learner_code():
    for path in (REPO / "ma_offline_envs").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            names += [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
            assert not any(n == "learners" or n.startswith("learners.") for n in names), f"{path} imports {names}"
    code = (
        "import importlib.metadata as m, sys; m.entry_points = lambda group=None, **k: [];"
        "from ma_offline_envs.cli import app; from typer.testing import CliRunner;"
        "r = CliRunner().invoke(app, ['list']); assert r.exit_code == 0, r.output; assert 'learners' not in sys.modules"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ})
    assert done.returncode == 0, done.stderr
