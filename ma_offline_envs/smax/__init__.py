"""SMAX, JaxMARL's re-implementation of the StarCraft Multi-Agent Challenge (see `smax.py` for its page).

An optional extra: ``pip install -e '.[smax]'`` installs `jaxmarl` (and jax).
Nothing here imports jax; `parallel_env` does, on first use, and raises
`ImportError` naming the extra when it is not installed.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from ma_offline_envs.envs import CheckedActionsWrapper
from ma_offline_envs.variants import SMAX_MAPS

# Our maps, with the unit types of each side (kept in `ma_offline_envs.variants`, which imports nothing).
MAPS = SMAX_MAPS
NUM_MOVEMENT_ACTIONS = 5  # north, east, south, west, stop
DEFAULT_ACTION = 4  # "stop": SMAX has no no-op; stop is available to every unit, alive or dead
EXTRA_INSTALL_HINT = "pip install -e '.[smax]'"


def action_meanings(num_enemies: int) -> tuple[str, ...]:
    """The meaning of each action index of an ally on a map with `num_enemies` enemies."""
    return ("north", "east", "south", "west", "stop", *(f"attack enemy_{j}" for j in range(num_enemies)))


def default_action(agent: str) -> int:
    """The "stop" action, the same index for every agent of every map."""
    if not isinstance(agent, str) or not agent.startswith("ally_"):
        raise ValueError(f"unknown agent {agent!r}; SMAX agents are 'ally_0', 'ally_1', ...")
    return DEFAULT_ACTION


def parallel_env(map_name: str, **kwargs: Any):
    """The environment with PettingZoo's parallel API (imports jax)."""
    try:
        from ma_offline_envs.smax.smax import SMAXEnv
    except ImportError as err:
        missing = getattr(err, "name", None) or str(err)
        raise ImportError(
            f"the SMAX environments need the optional extra `smax` (jaxmarl and jax): {EXTRA_INSTALL_HINT} ({missing} is missing)"
        ) from err
    return SMAXEnv(map_name, **kwargs)


def raw_env(map_name: str, **kwargs: Any):
    """The AEC version without input checks."""
    return parallel_to_aec_wrapper(parallel_env(map_name, **kwargs))


def env(map_name: str, **kwargs: Any):
    """The AEC version, wrapped as PettingZoo's own discrete environments are."""
    aec = raw_env(map_name, **kwargs)
    aec = CheckedActionsWrapper(aec)  # a ValueError naming the agent, where PettingZoo asserts
    return wrappers.OrderEnforcingWrapper(aec)


# PettingZoo's seed, state and max-cycles tests sample actions without the mask: under these arguments SMAX treats an
# unavailable attack as it does itself (no effect) instead of refusing it (see `ma_offline_envs.checks`).
UNMASKED_SAMPLING_KWARGS: dict[str, Any] = {"check_action_mask": False}


def human_render_available() -> bool:
    """False: these environments have no renderer, so "human" never opens a window (`ma-offline check-env` reads this)."""
    return False


def max_cycles_test_kwargs(map_name: str) -> dict[str, Any]:
    """Arguments for PettingZoo's max_cycles_test: random play cannot end a battle in 4 steps, but it ignores the masks."""
    return dict(UNMASKED_SAMPLING_KWARGS)


def __getattr__(name: str):
    if name == "SMAXEnv":  # lazily, so that importing this package does not import jax
        from ma_offline_envs.smax.smax import SMAXEnv

        return SMAXEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DEFAULT_ACTION",
    "EXTRA_INSTALL_HINT",
    "MAPS",
    "NUM_MOVEMENT_ACTIONS",
    "SMAXEnv",
    "UNMASKED_SAMPLING_KWARGS",
    "action_meanings",
    "default_action",
    "env",
    "human_render_available",
    "max_cycles_test_kwargs",
    "parallel_env",
    "raw_env",
]
