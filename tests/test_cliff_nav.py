import functools

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo import test as pz_test

import ma_offline_envs
from ma_offline_envs import cliff_nav, cliff_nav_v0
from ma_offline_envs.checks import _max_cycles_module
from ma_offline_envs.data.recipes import cliff_nav_optimal_return

ENV_ID = "ma_offline_envs/cliff_nav-v0"
BACK, STAY, FWD = 0, 1, 2


def make(**kwargs):
    return pettingzoo.make("parallel", ENV_ID, **kwargs)


def test_registry_creates_parallel_and_aec():
    assert isinstance(make(), pettingzoo.ParallelEnv)
    assert isinstance(pettingzoo.make("aec", ENV_ID), pettingzoo.AECEnv)
    # PettingZoo's underscore spelling of the version resolves too
    assert isinstance(pettingzoo.make("parallel", "ma_offline_envs/cliff_nav_v0"), pettingzoo.ParallelEnv)


def test_versioned_module_for_older_code():
    assert isinstance(cliff_nav_v0.parallel_env(), cliff_nav.CliffNavEnv)
    assert isinstance(cliff_nav_v0.env(), pettingzoo.AECEnv)
    assert isinstance(cliff_nav_v0.raw_env(), pettingzoo.AECEnv)
    assert "Cliff Navigation" in cliff_nav_v0.__doc__


def test_parallel_api():
    pz_test.parallel_api_test(make(), num_cycles=300)


def test_aec_api():
    pz_test.api_test(pettingzoo.make("aec", ENV_ID), num_cycles=300)


def test_seeding():
    pz_test.parallel_seed_test(functools.partial(make), num_cycles=300)
    pz_test.seed_test(functools.partial(pettingzoo.make, "aec", ENV_ID), num_cycles=300)


def test_max_cycles():
    pz_test.max_cycles_test(_max_cycles_module(cliff_nav))


def test_render_modes(capsys):
    pz_test.render_test(functools.partial(pettingzoo.make, "aec", ENV_ID))


def test_state():
    pz_test.state_test(pettingzoo.make("aec", ENV_ID), make())


def test_gymnasium_joint_view_passes_checker():
    env = gymnasium.make("ma_offline_envs/CliffNav-v0")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"agent_0", "agent_1"} and np.array_equal(info["state"], [0, 0])
    obs, reward, terminated, truncated, info = env.step({"agent_0": FWD, "agent_1": FWD})
    assert reward == -1.0 and not terminated and not truncated and np.array_equal(info["state"], [1, 1])


def run(env, moves):
    env.reset(seed=0)
    out = []
    for a0, a1 in moves:
        out.append(env.step({"agent_0": a0, "agent_1": a1}))
    return out


def test_rules_goal_step_and_cliff():
    env = make()
    steps = run(env, [(FWD, FWD)] * 3 + [(FWD, STAY)] * 2)
    rewards = [s[1]["agent_0"] for s in steps]
    assert rewards == [-1, -1, -1, -1, 10]
    assert all(s[1]["agent_0"] == s[1]["agent_1"] for s in steps)
    assert steps[-1][2] == {"agent_0": True, "agent_1": True} and env.agents == []
    assert np.array_equal(env.state(), [5, 3])

    steps = run(env, [(STAY, BACK)])  # y below the bottom row: the cliff
    obs, rewards, terms, truncs, _ = steps[0]
    assert rewards["agent_0"] == -10 and terms["agent_1"] and not truncs["agent_1"]
    assert np.array_equal(obs["agent_0"], [0, 0])  # final observation stays on the grid


def test_agent_0_moves_x_and_agent_1_moves_y():
    env = make()
    ((obs, *_),) = run(env, [(FWD, STAY)])
    assert np.array_equal(obs["agent_0"], [1, 0])
    ((obs, *_),) = run(env, [(STAY, FWD)])
    assert np.array_equal(obs["agent_1"], [0, 1])


def test_truncation_after_max_cycles():
    env = make(max_cycles=30)
    steps = run(env, [(STAY, STAY)] * 30)
    assert not any(s[3]["agent_0"] for s in steps[:-1])
    assert steps[-1][3]["agent_0"] and not steps[-1][2]["agent_0"]
    assert sum(s[1]["agent_0"] for s in steps) == -30


def test_optimal_return_is_the_shortest_path():
    assert cliff_nav_optimal_return() == 6.0  # 4 steps at -1, then +10
    assert cliff_nav_optimal_return(width=2, height=1) == 10.0


def test_default_action_is_stay():
    env = make()
    assert cliff_nav.ACTION_MEANINGS[env.default_action("agent_0")] == "stay"
    assert ma_offline_envs.default_action(env, "agent_1") == STAY
    assert cliff_nav.default_action("agent_0") == STAY
    with pytest.raises(ValueError, match="unknown agent"):
        cliff_nav.default_action("agent_9")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"width": 0}, "width"),
        ({"height": 2.5}, "height"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"width": 1, "height": 1}, "two cells"),
        ({"start": (6, 0)}, "outside"),
        ({"goal": (0, 0)}, "differ"),
        ({"start": "corner"}, "pair of integers"),
        ({"render_mode": "video"}, "render_mode"),
    ],
)
def test_invalid_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make(**kwargs)


def test_custom_size_start_and_goal():
    env = make(width=3, height=2, start=(1, 0), goal=(0, 1), max_cycles=5)
    assert env.observation_space("agent_0").nvec.tolist() == [3, 2]
    steps = run(env, [(BACK, FWD)])
    assert steps[0][1]["agent_0"] == 10


def test_rgb_picture_shows_robot_goal_and_cliff():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    from ma_offline_envs.cliff_nav.render import CELL_PX, CLIFF_PX, COLORS

    def center(x, y):
        return frame[CLIFF_PX + (3 - y) * CELL_PX + CELL_PX // 2, CLIFF_PX + x * CELL_PX + CELL_PX // 2]

    assert tuple(center(0, 0)) == COLORS["robot"]
    assert tuple(center(5, 3)) == COLORS["goal"]
    assert tuple(frame[2, 2]) == COLORS["cliff"]
    env.step({"agent_0": FWD, "agent_1": STAY})
    moved = env.render()
    assert tuple(moved[CLIFF_PX + 3 * CELL_PX + CELL_PX // 2, CLIFF_PX + CELL_PX + CELL_PX // 2]) == COLORS["robot"]


def test_ansi_picture():
    env = make(render_mode="ansi")
    env.reset()
    rows = env.render().splitlines()
    assert rows[1] == "#.....G#" and rows[-2] == "#R.....#"


def test_render_without_mode_warns_as_gymnasium_does():
    env = make()
    env.reset()
    with pytest.warns(UserWarning, match="render_mode='ansi'"):
        assert env.render() is None


def test_cli_check_env_runs_every_checker():
    from ma_offline_envs.checks import run_checks

    results = dict(run_checks(ENV_ID, cycles=50))
    assert {"parallel_api_test", "api_test (AEC)", "max_cycles_test", "render_test"} <= set(results)
    assert all(error is None for error in results.values()), results
