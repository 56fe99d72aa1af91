"""Registers our environments with PettingZoo's and Gymnasium's registries, without importing either.

`import ma_offline_envs` runs `register_all()`, and that import is the one documented step before
``pettingzoo.make("parallel" or "aec", "ma_offline_envs/...")`` and ``gymnasium.make("ma_offline_envs/...")``.
PettingZoo 1.28 has no plugin discovery, so the step must register; but importing Gymnasium and PettingZoo
(numpy with them) costs about 0.6 CPU-seconds, more than the start-up budget of ``ma-offline --help``,
``list`` and ``show`` (0.5 s in all, `benchmarks/start_and_open.py`), none of which needs a registry.
So `register_all()` fills each registry when its package is imported:

- a package already imported has its part registered at once;
- for one not yet imported, a finder at the front of `sys.meta_path` (`_RegisterOnImport`) waits for the import
  of exactly ``gymnasium`` or ``pettingzoo``, takes the spec the other finders find for it, and wraps that
  loader's ``exec_module`` so that our part is registered right after the package's own ``__init__`` has run
  (PettingZoo imports Gymnasium inside its ``__init__``: Gymnasium's part registers when Gymnasium finishes,
  PettingZoo's when PettingZoo does). The finder removes itself once both have fired.

What is guaranteed: after ``import ma_offline_envs`` both registries hold every ID of `PETTINGZOO_ENVS` and
`GYMNASIUM_ENVS` from the moment their package is imported, in whichever order the three packages are imported.
`register_all()` is idempotent (registering twice does not warn about overrides) and may be called again, e.g.
after a test emptied a registry.

Environments are data: each `PettingZooEntry` names the module that defines ``parallel_env(**kwargs)`` and
``env(**kwargs)`` and the keyword arguments that select the variant (a MuJoCo scenario and partition, say).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from ma_offline_envs.variants import MAMUJOCO_PARTITIONS, SMAX_MAPS

NAMESPACE = "ma_offline_envs"
# (scenario, partition) of every MaMuJoCo partition; partition names are PettingZoo-safe ("9|8" is "9-8").
_MAMUJOCO_TASKS = [(scenario, partition) for scenario, partitions in MAMUJOCO_PARTITIONS.items() for partition in partitions]


@dataclass(frozen=True)
class PettingZooEntry:
    module: str  # defines parallel_env(**kwargs) and env(**kwargs)
    kwargs: dict[str, Any] = field(default_factory=dict)


PETTINGZOO_ENVS: dict[str, PettingZooEntry] = {
    f"{NAMESPACE}/cliff_nav-v0": PettingZooEntry("ma_offline_envs.cliff_nav"),
    # e.g. ma_offline_envs/HalfCheetah-2x3-v0
    **{f"{NAMESPACE}/{s}-{p}-v0": PettingZooEntry("ma_offline_envs.mamujoco", {"scenario": s, "partition": p}) for s, p in _MAMUJOCO_TASKS},
    # e.g. ma_offline_envs/smax-2s3z-v0; the optional extra `smax` (jaxmarl), imported only when one is made.
    **{f"{NAMESPACE}/smax-{m}-v0": PettingZooEntry("ma_offline_envs.smax", {"map_name": m}) for m in SMAX_MAPS},
}

# Gymnasium joint-MDP ID -> (entry point, kwargs).
_MAMUJOCO_JOINT = "ma_offline_envs.mamujoco:joint_env"
GYMNASIUM_ENVS: dict[str, tuple[str, dict[str, Any]]] = {
    f"{NAMESPACE}/CliffNav-v0": ("ma_offline_envs.cliff_nav:joint_env", {}),
    # e.g. ma_offline_envs/HalfCheetah-2x3-Joint-v0
    **{f"{NAMESPACE}/{s}-{p}-Joint-v0": (_MAMUJOCO_JOINT, {"scenario": s, "partition": p}) for s, p in _MAMUJOCO_TASKS},
}


def _register_pettingzoo(pettingzoo: ModuleType) -> None:
    for env_id, entry in PETTINGZOO_ENVS.items():
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register("parallel", env_id, entry_point=f"{entry.module}:parallel_env", kwargs=dict(entry.kwargs))
        if env_id not in pettingzoo.aec_registry:
            pettingzoo.register("aec", env_id, entry_point=f"{entry.module}:env", kwargs=dict(entry.kwargs))


def _register_gymnasium(gymnasium: ModuleType) -> None:
    for env_id, (entry_point, kwargs) in GYMNASIUM_ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=entry_point, kwargs=dict(kwargs))


_REGISTER = {"gymnasium": _register_gymnasium, "pettingzoo": _register_pettingzoo}


class _RegisterOnImport:
    """A `sys.meta_path` finder that registers our part of a registry right after its package is imported (see above)."""

    def __init__(self) -> None:
        self.pending: set[str] = set()
        self._finding: set[str] = set()  # a finder that asks `importlib.util.find_spec` in turn is not sent back to us

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if fullname not in self.pending or fullname in self._finding:
            return None
        self._finding.add(fullname)
        try:
            spec = self._spec_without_us(fullname, path, target)
        finally:
            self._finding.discard(fullname)
        if spec is None:
            return None
        loader = spec.loader
        exec_module = loader.exec_module

        def exec_then_register(module: ModuleType) -> None:
            try:
                exec_module(module)
            finally:
                del loader.exec_module  # the loader's own method again
            self.fired(fullname, module)

        loader.exec_module = exec_then_register  # on this loader object only (each import finds a new one)
        return spec

    def _spec_without_us(self, fullname: str, path: Any, target: Any) -> Any:
        """The spec the import would have used without this finder."""
        for finder in list(sys.meta_path):
            find = getattr(finder, "find_spec", None) if finder is not self else None
            spec = find(fullname, path, target) if find is not None else None
            if spec is not None:
                return spec
        return None

    def fired(self, name: str, module: ModuleType) -> None:
        _REGISTER[name](module)
        self.pending.discard(name)
        if not self.pending and self in sys.meta_path:
            sys.meta_path.remove(self)


_hook = _RegisterOnImport()


def register_all() -> None:
    """Register our environments in every registry whose package is imported, and in the others once they are.

    Idempotent: registering twice does not warn about overrides.
    """
    for name, register in _REGISTER.items():
        module = sys.modules.get(name)
        if module is not None:
            register(module)
            _hook.pending.discard(name)
        else:
            _hook.pending.add(name)
    if _hook.pending and _hook not in sys.meta_path:
        sys.meta_path.insert(0, _hook)
    elif not _hook.pending and _hook in sys.meta_path:
        sys.meta_path.remove(_hook)
