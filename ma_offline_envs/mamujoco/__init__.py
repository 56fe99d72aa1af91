"""Gymnasium-Robotics' multi-agent MuJoCo (see `mamujoco.py` for its page)."""

from ma_offline_envs.joint_mdp import joint_env_creator
from ma_offline_envs.mamujoco.mamujoco import (
    PARTITIONS,
    SIZED_SCENARIOS,
    MaMuJoCoEnv,
    action_indices,
    agent_conf,
    env,
    human_render_available,
    parallel_env,
    raw_env,
)

joint_env = joint_env_creator(parallel_env)

# The pendulums fall within 4 random steps (about 40% and 11% of episodes); with a 0.02 s step they cannot, whatever the actions.
_MAX_CYCLES_TEST_FRAME_SKIP = {"InvertedPendulum": 1, "InvertedDoublePendulum": 2}


def max_cycles_test_kwargs(scenario: str, partition: str) -> dict[str, int]:
    """Arguments under which random play cannot end an episode within PettingZoo's 4-step max_cycles_test."""
    return {"frame_skip": _MAX_CYCLES_TEST_FRAME_SKIP[scenario]} if scenario in _MAX_CYCLES_TEST_FRAME_SKIP else {}


__all__ = [
    "PARTITIONS",
    "SIZED_SCENARIOS",
    "MaMuJoCoEnv",
    "action_indices",
    "agent_conf",
    "env",
    "human_render_available",
    "joint_env",
    "max_cycles_test_kwargs",
    "parallel_env",
    "raw_env",
]
