"""The registered variants of the environments, as plain data: MaMuJoCo's partitions and SMAX's maps.

`ma_offline_envs.registration` reads them at ``import ma_offline_envs``, so this module imports nothing
(the environment modules that use them import numpy, Gymnasium and PettingZoo). The environments
re-export them under their old names: ``ma_offline_envs.mamujoco.PARTITIONS`` and ``ma_offline_envs.smax.MAPS``.
"""

from __future__ import annotations

from typing import Any

# MaMuJoCo: our partition name -> gymnasium-robotics' agent_conf, for every partition that
# `gymnasium_robotics.envs.multiagent_mujoco.obsk.get_parts_and_edges` defines.
MAMUJOCO_PARTITIONS: dict[str, dict[str, str | None]] = {
    "HalfCheetah": {"2x3": "2x3", "6x1": "6x1"},
    "Hopper": {"3x1": "3x1"},
    "Walker2d": {"2x3": "2x3"},
    "Ant": {"2x4": "2x4", "2x4d": "2x4d", "4x2": "4x2"},
    "Swimmer": {"2x1": "2x1"},
    "Reacher": {"2x1": "2x1"},
    "Pusher": {"3p": "3p"},
    "Humanoid": {"9-8": "9|8"},
    "HumanoidStandup": {"9-8": "9|8"},
    "InvertedPendulum": {"1x1": None},
    "InvertedDoublePendulum": {"1x1": None},
    "ManySegmentSwimmer": {"10x2": "10x2"},
    "ManySegmentAnt": {"2x3": "2x3"},
}

# SMAX: our maps. `unit_types` lists allies then enemies with SMAX's unit-type indices
# (0 marine, 1 marauder, 2 stalker, 3 zealot, 4 zergling, 5 hydralisk); None: JaxMARL's own built-in scenario.
SMAX_MAPS: dict[str, dict[str, Any]] = {
    "3s_vs_3z": {"unit_types": (2, 2, 2, 3, 3, 3), "num_allies": 3, "num_enemies": 3},
    "2s3z": {"unit_types": None, "num_allies": 5, "num_enemies": 5},
    "10m_vs_11m": {"unit_types": None, "num_allies": 10, "num_enemies": 11},
    # SMAC's MMM less its medivac (SMAX has none): 2 marauders and 7 marines a side. Not SMAC's MMM; hence the name.
    "mmm_no_medivac": {"unit_types": (1, 1, 0, 0, 0, 0, 0, 0, 0) * 2, "num_allies": 9, "num_enemies": 9},
}
