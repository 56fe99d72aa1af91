"""Learners by name: `make("cast-bcq", spec, **hyperparameters)`.

Built-in learners are listed below; "cast-bcq", "bcq", "i-bcq", "mabcq" and "icq-ma" pick their
discrete- or continuous-action class from the task's action spaces, and
"cast-bcq" on a discrete task with more than `MAX_JOINT_ACTIONS` = 4096 joint
actions (SMAX) picks `learners.cast_bcq_many_discrete`, which never lists
them ("cast-bcq-many" names that class on any discrete task). An
installed package adds its own through the entry-point group
``ma_offline_envs.learners``, e.g. in its pyproject::

    [project.entry-points."ma_offline_envs.learners"]
    my-learner = "my_package.my_module:MyLearner"

The target is any callable ``(spec, seed=0, **hyperparameters)`` that returns an
object with the `learners.interface.Learner` methods.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import math
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

from gymnasium import spaces

from learners.common.discrete import MAX_JOINT_ACTIONS
from learners.interface import LearnerSpec

ENTRY_POINT_GROUP = "ma_offline_envs.learners"


class LearnerOptionError(TypeError, ValueError):
    """A learner asked for with options it does not take: a TypeError as Python has it, a bad value for the CLI."""


def _by_action_space(discrete: str | None, continuous: str | None, many_discrete: str | None = None) -> Callable[..., Any]:
    """A factory that picks the discrete-action or the continuous-action class from the spec's action spaces.

    `many_discrete`: the class for discrete tasks with more than `MAX_JOINT_ACTIONS`
    joint actions, where `discrete` would enumerate them, or with action masks,
    which it takes and `discrete` does not (SMAX); None keeps `discrete`. A class
    whose act() takes no `action_masks` is refused on a task with masks.
    """

    def pick(spec: LearnerSpec) -> Callable[..., Any]:
        """The class this learner builds for the task `spec` describes."""
        kinds = {type(space) for space in spec.action_spaces.values()}
        target = {frozenset({spaces.Discrete}): discrete, frozenset({spaces.Box}): continuous}.get(frozenset(kinds))
        if target is None:
            have = ", ".join(sorted(k.__name__ for k in kinds))
            offers = " and ".join(kind for kind, t in (("Discrete", discrete), ("Box", continuous)) if t)
            raise LearnerOptionError(f"this learner is built for {offers} actions (all agents alike); this task has {have}")
        if target == discrete and many_discrete is not None and (_joint_actions(spec) > MAX_JOINT_ACTIONS or spec.action_masks):
            target = many_discrete
        cls = _load(target)
        if spec.action_masks and "action_masks" not in inspect.signature(cls.act).parameters:
            raise LearnerOptionError(
                f"{cls.__name__} does not take action masks, and this task has actions that are not always available "
                "(infos[agent]['action_mask']): it would pick unavailable ones; the masked learners are "
                "cast-bcq, cast-bcq-many, bcq, i-bcq, mabcq and icq-ma"
            )
        return cls

    def factory(spec: LearnerSpec, seed: int = 0, **hyperparameters: Any) -> Any:
        cls = pick(spec)
        if "preset" in hyperparameters and "preset" not in inspect.signature(cls).parameters:
            raise LearnerOptionError(
                "presets are for the continuous-action learners and the discrete ones that scale to many agents "
                "(i-bcq, mabcq, icq-ma, cast-bcq-many); this one takes its defaults and named hyperparameters"
            )
        return cls(spec, seed=seed, **hyperparameters)

    many = f"; more than {MAX_JOINT_ACTIONS} joint actions or action masks: {many_discrete}" if many_discrete else ""
    factory.__doc__ = f"Discrete actions: {discrete}{many}; Box actions: {continuous}."
    factory.pick = pick  # type: ignore[attr-defined]  # for takes_preset
    return factory


def _joint_actions(spec: LearnerSpec) -> int:
    return math.prod(int(spec.action_spaces[a].n) for a in spec.agents)


BUILTIN: dict[str, Callable[..., Any]] = {
    "cast-bcq": _by_action_space(
        "learners.cast_bcq_discrete:CastBCQDiscrete",
        "learners.cast_bcq_continuous:CastBCQContinuous",
        many_discrete="learners.cast_bcq_many_discrete:CastBCQManyDiscrete",
    ),
    "cast-bcq-many": _by_action_space("learners.cast_bcq_many_discrete:CastBCQManyDiscrete", None),
    "bcq": _by_action_space("learners.bcq_discrete:CentralizedBCQDiscrete", "learners.bcq_continuous:CentralizedBCQContinuous"),
    "i-bcq": _by_action_space("learners.bcq_discrete:IndependentBCQDiscrete", "learners.bcq_continuous:IndependentBCQContinuous"),
    "i-icq": _by_action_space("learners.icq_discrete:IndependentICQDiscrete", None),
    "mabcq": _by_action_space("learners.mabcq_discrete:MABCQDiscrete", "learners.mabcq:MABCQ"),
    "icq-ma": _by_action_space("learners.icq_ma_discrete:ICQMADiscrete", "learners.icq_ma:ICQMA"),
    # the offline MARL baselines of today's comparisons (issue 12)
    "bc": _by_action_space("learners.bc:BCDiscrete", "learners.bc:BCContinuous"),
    "matd3bc": _by_action_space(None, "learners.matd3bc:MATD3BC"),
    "iql": _by_action_space(None, "learners.iql:IQL"),
    "omar": _by_action_space(None, "learners.omar:OMAR"),
    "cfcql": _by_action_space(None, "learners.cfcql:CFCQL"),
}

_registered: dict[str, Callable[..., Any] | str] = {}


def register(name: str, factory: Callable[..., Any] | str, *, replace: bool = False) -> None:
    """Add a learner at run time (a callable or a ``"module:attr"`` string).

    A name that is taken (built in, registered, or an installed entry point) is
    refused unless `replace`, so a plug-in cannot shadow "bcq" by accident.
    """
    if not replace and name in available():
        raise ValueError(f"a learner named {name!r} exists already ({available()[name]}); pick another name or pass replace=True")
    _registered[name] = factory


def available() -> dict[str, str]:
    """Every learner name with where it comes from ("builtin", "registered" or the entry point)."""
    names = {name: "builtin" for name in BUILTIN}
    names |= {ep.name: f"entry point {ep.value}" for ep in entry_points(group=ENTRY_POINT_GROUP)}
    names |= {name: "registered" for name in _registered}
    return names


def _load(target: str) -> Callable[..., Any]:
    module, attr = target.split(":")
    return getattr(importlib.import_module(module), attr)


def _resolve(name: str) -> Callable[..., Any]:
    target: Callable[..., Any] | str | None = _registered.get(name)
    if target is None:
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            if ep.name == name:
                return ep.load()
        target = BUILTIN.get(name)
    if target is None:
        close = difflib.get_close_matches(name, list(available()), n=3)
        hint = f" Did you mean {', '.join(map(repr, close))}?" if close else ""
        raise KeyError(f"unknown learner {name!r}.{hint} Available: {', '.join(sorted(available()))}")
    return _load(target) if isinstance(target, str) else target


def takes_preset(name: str, spec: LearnerSpec) -> bool:
    """Whether the learner `name` takes ``preset=`` on the task `spec` describes (learners/CONTRACT.md: only a learner with a
    `preset` parameter does; a built-in one picks its class from the action spaces, and only some of those classes have one)."""
    factory = _resolve(name)
    try:
        target = factory.pick(spec) if hasattr(factory, "pick") else factory
        return "preset" in inspect.signature(target).parameters
    except (LearnerOptionError, TypeError, ValueError):  # not built for this task, or no introspectable signature: make() says why
        return False


def make(name: str, spec: LearnerSpec, seed: int = 0, **hyperparameters: Any) -> Any:
    """Construct the learner `name` for the task described by `spec`."""
    factory = _resolve(name)
    _check_accepts(name, factory, hyperparameters)
    return factory(spec, seed=seed, **hyperparameters)


def _check_accepts(name: str, factory: Callable[..., Any], hyperparameters: dict[str, Any]) -> None:
    """A `LearnerOptionError` naming what the factory takes, instead of Python's "unexpected keyword argument"."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # no introspectable signature: let the call decide
        return
    if any(p.kind is p.VAR_KEYWORD for p in parameters):
        return
    named = {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)} - {"spec", "seed"}
    unknown = sorted(set(hyperparameters) - named)
    if unknown:
        hint = " (presets exist for the built-in continuous-action learners only)" if "preset" in unknown else ""
        raise LearnerOptionError(f"learner {name!r} does not take {unknown}{hint}; it takes {sorted(named) or 'no hyperparameters'}")
