"""Which modules may make environments: the rule `make_parallel_env` applies to a ``"module:callable"`` entry point.

A module of its own, importing nothing but the standard library, so that the CLI's ``--trust-module`` option
(read by every command, ``list`` and ``show`` too) costs nothing at start-up; `ma_offline_envs.envs` re-exports it.
"""

from __future__ import annotations

import os

TRUSTED_MODULES_VARIABLE = "MA_OFFLINE_TRUSTED_MODULES"  # comma-separated modules whose callables may make environments


class UntrustedEnvironmentError(ValueError):
    """A ``module:callable`` environment whose module the user has not said to trust (a dataset names it: it would run code)."""


def trusted_modules() -> list[str]:
    """The modules whose callables `make_parallel_env` may call: this package's environments and ``$MA_OFFLINE_TRUSTED_MODULES``."""
    from ma_offline_envs.registration import PETTINGZOO_ENVS

    own = dict.fromkeys(entry.module for entry in PETTINGZOO_ENVS.values())
    given = [m.strip() for m in os.environ.get(TRUSTED_MODULES_VARIABLE, "").split(",") if m.strip()]
    return list(own) + [m for m in given if m not in own]


def trust_modules(*modules: str) -> None:
    """Trust `modules` (and their submodules) for the rest of this process and the processes it starts (the CLI's --trust-module).

    They are added to ``$MA_OFFLINE_TRUSTED_MODULES``, which worker processes inherit.
    """
    for module in modules:
        if not module or not all(part.isidentifier() for part in module.split(".")):
            raise ValueError(f"--trust-module takes a module name such as 'mypackage.envs', got {module!r}")
    current = [m for m in os.environ.get(TRUSTED_MODULES_VARIABLE, "").split(",") if m]
    os.environ[TRUSTED_MODULES_VARIABLE] = ",".join(dict.fromkeys([*current, *modules]))


def check_trusted(env_id: str) -> tuple[str, str]:
    """(module, callable) of a ``"module:callable"`` entry point, after proving its module is trusted (before importing it)."""
    module, _, attr = env_id.partition(":")
    if not attr or not module:
        raise ValueError(f"{env_id!r} is neither a registered PettingZoo ID nor a 'module:callable' entry point")
    if not any(module == m or module.startswith(m + ".") for m in trusted_modules()):
        top = module.split(".")[0]
        raise UntrustedEnvironmentError(
            f"refusing to call {env_id!r}: its module {module!r} is not trusted to make environments (a dataset's metadata "
            f"names it, and calling it could run any code); if you trust it, pass --trust-module {top} or set "
            f"{TRUSTED_MODULES_VARIABLE}={top}"
        )
    return module, attr
