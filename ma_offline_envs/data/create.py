"""Your own datasets: record any PettingZoo parallel environment with any policy, in the format of our recipes.

    ma_offline_envs.create_dataset("mine/cliff-7x5-random-v0", "ma_offline_envs/cliff_nav-v0", "random",
                                   episodes=200, env_kwargs={"width": 7, "height": 5})

The result loads by ID like the built-in datasets (`load_dataset`), carries the
environment's ID and arguments (`dataset.make_env()` rebuilds it, and the
learners evaluate there), and is byte-identical for the same arguments and seed.
"""

from __future__ import annotations

import inspect
import os
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from pettingzoo import ParallelEnv

from ma_offline_envs.data import storage
from ma_offline_envs.data.collect import DataCollector, episode_seeds, joint_state_space
from ma_offline_envs.data.dataset import MultiAgentDataset
from ma_offline_envs.data.errors import DatasetError

Policy = Any  # "random", a joint callable (observations, rng) -> actions, an object with act(observations), or a dict per agent


def create_dataset(
    dataset_id: str,
    env: str | ParallelEnv,
    policy: Policy = "random",
    *,
    episodes: int,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    behavior: str | Mapping[str, str] | None = None,
    default_actions: Mapping[str, Any] | None = None,
    team_reward: str | None = None,
    reference_scores: Mapping[str, float] | None = None,
    description: str | None = None,
    algorithm_name: str | None = None,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> MultiAgentDataset:
    """Record `episodes` episodes of `policy` in `env` and store them as the dataset `dataset_id`; returns it.

    Args:
        dataset_id: ``namespace/name-vN``.
        env: a PettingZoo ID (``pettingzoo.make("parallel", env, **env_kwargs)``),
            a ``"module:callable"`` entry point, or an environment object (which
            the dataset cannot rebuild: evaluation then needs an environment ID).
        policy: ``"random"`` (uniform over each agent's Discrete or Box space;
            over the available actions where the environment reports
            ``infos[agent]["action_mask"]``, which the dataset then keeps);
            a joint policy ``(observations, rng) -> {agent: action}``; a trained
            learner (anything with ``act(observations)``, given
            ``action_masks=`` too where its `act` takes them); or a dict agent ->
            ``"random"`` or ``(observation, rng) -> action`` for a mix of
            per-agent behaviors.
        episodes, seed: episode k resets with the k-th seed drawn from `seed`,
            and the policy's generator with the same seed.
        behavior: each agent's behavior label (one string for all), stored
            per episode; by default derived from the policy.
        default_actions: each agent's "do nothing" action, for counterfactual
            learners; by default the environment's ``default_action(agent)``,
            else zeros for Box actions; the key ``"*"`` stands for every agent
            not named (CLI: ``--default-action AGENT=VALUE``, ``'*=VALUE'``).
        team_reward: how the stored (team) reward comes from the agents'
            rewards: None or "equal" (they must be equal at every step, else a
            ValueError), "sum", "mean" or an agent's name; recorded in the
            metadata (`dataset.team_reward`), and with any rule but "equal"
            every agent's own reward is kept too (`dataset.agent_rewards`).
        reference_scores: ``{"ref_min_score": ..., "ref_max_score": ...}``
            (and any others), for normalized scores.
    """
    storage.validate_dataset_id(dataset_id)
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}")
    _refuse_recipe_id(dataset_id)
    if storage.dataset_dir(dataset_id, root).exists() and not overwrite:
        raise DatasetError(f"{dataset_id} exists already at {storage.dataset_dir(dataset_id, root)}; pass overwrite=True to replace it")
    storage.ensure_writable(root)  # before the recording, which may take long
    kwargs = dict(env_kwargs or {})
    parallel, env_id = _environment(env, kwargs)
    agents = list(parallel.possible_agents)
    act, labels = _joint_policy(policy, parallel, behavior)
    defaults = _default_actions(parallel, agents, default_actions)

    from ma_offline_envs.data.api import _rich_progress

    advance, close = _rich_progress(episodes, f"recording {dataset_id}") if progress else (lambda: None, lambda: None)
    collector = DataCollector(parallel, labels, team_reward)
    try:
        for episode_seed in episode_seeds(seed, episodes):
            rng = np.random.default_rng(episode_seed)
            observations, infos = collector.reset(seed=episode_seed)
            while parallel.agents:
                observations, *_, infos = collector.step(act(observations, rng, infos))
            advance()
    finally:
        close()
    scores = dict(reference_scores or {})
    observation_space = spaces.Dict({a: parallel.observation_space(a) for a in agents})
    action_space = spaces.Dict({a: parallel.action_space(a) for a in agents})
    storage.write_dataset(
        dataset_id,
        collector.episodes,
        env_id=_gymnasium_view(env_id, kwargs),
        pettingzoo_env_id=env_id,
        algorithm_name=algorithm_name or " / ".join(dict.fromkeys(labels.values())),
        description=description
        or f"{episodes} episodes recorded in {env_id or type(parallel).__name__} with ma_offline_envs.create_dataset",
        ref_min_score=scores.pop("ref_min_score", None),
        ref_max_score=scores.pop("ref_max_score", None),
        reference_scores=scores,
        state_space=joint_state_space(parallel),
        default_actions=defaults,
        team_reward=collector.team_reward,
        recipe={"id": dataset_id, "seed": seed, "episodes": episodes, "params": {"created_by": "ma_offline_envs.create_dataset"}},
        env_kwargs=kwargs,
        observation_space=observation_space,
        action_space=action_space,
        root=root,
        overwrite=overwrite,
    )
    return storage.read_dataset(dataset_id, root)


def _refuse_recipe_id(dataset_id: str) -> None:
    """A recipe's ID (or a seed variant of one) is the recipe's: `load_dataset` and `--dataset-seed` would take this data for it."""
    from ma_offline_envs.data.recipes import resolve

    owner = resolve(dataset_id)
    if owner is not None:
        raise DatasetError(
            f"{dataset_id} is the ID of a dataset that the recipe {owner[0].dataset_id} builds (`ma-offline build`); "
            "give a dataset of your own another ID, e.g. in a namespace of your own such as mine/"
        )


def _environment(env: str | ParallelEnv, kwargs: dict[str, Any]) -> tuple[ParallelEnv, str | None]:
    from ma_offline_envs.envs import make_parallel_env, trust_modules

    if isinstance(env, str):
        if ":" in env:  # an entry point the caller names is one the caller trusts (a dataset that names it is not proof)
            trust_modules(env.partition(":")[0])
        return make_parallel_env(env, **kwargs), env
    if kwargs:
        raise ValueError("env_kwargs are for an environment given by ID; this environment object is already made")
    warnings.warn(
        "recording an environment object: the dataset cannot rebuild its environment (pass a PettingZoo ID or a "
        "'module:callable' entry point to let learners evaluate in it)",
        stacklevel=3,
    )
    return env, None


def _gymnasium_view(env_id: str | None, kwargs: dict[str, Any]) -> EnvSpec | None:
    """Our Gymnasium joint-MDP view of `env_id` with `kwargs`, for Minari's `recover_environment`; None for other envs."""
    import gymnasium

    from ma_offline_envs.registration import GYMNASIUM_ENVS, PETTINGZOO_ENVS

    entry = PETTINGZOO_ENVS.get(env_id or "")
    if entry is None:
        return None
    for gym_id, (point, gym_kwargs) in GYMNASIUM_ENVS.items():
        if point.split(":")[0] == entry.module and gym_kwargs == entry.kwargs:
            spec = gymnasium.spec(gym_id)
            return EnvSpec(spec.id, spec.entry_point, kwargs={**spec.kwargs, **kwargs})
    return None


def _random_action(space: spaces.Space, agent: str) -> Callable[..., Any]:
    """(observation, rng, info) -> a uniform action; among the available ones where `info` has an ``action_mask``."""
    if isinstance(space, spaces.Discrete):

        def discrete(_obs: Any, rng: np.random.Generator, info: Mapping[str, Any] | None = None) -> int:
            if info is None or "action_mask" not in info:
                return int(space.start + rng.integers(space.n))
            available = np.flatnonzero(np.asarray(info["action_mask"]))
            if not len(available):
                raise ValueError(f"{agent}'s action mask allows no action; policy 'random' has nothing to draw from")
            return int(space.start + available[rng.integers(len(available))])

        return discrete
    if isinstance(space, spaces.Box) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)):
        return lambda _obs, rng, _info=None: rng.uniform(space.low, space.high).astype(space.dtype)
    raise ValueError(f"policy 'random' draws from Discrete or bounded Box spaces; {agent} has {space}")


def act_with_action_masks(policy: Any) -> Callable[[dict, Mapping[str, Mapping[str, Any]]], dict]:
    """(observations, infos) -> actions: `policy.act`, given the infos' action masks where its `act` takes `action_masks`."""
    try:
        takes_masks = "action_masks" in inspect.signature(policy.act).parameters
    except (TypeError, ValueError):  # no introspectable signature
        takes_masks = False
    if not takes_masks:
        return lambda observations, infos: policy.act(observations)

    def act(observations: dict, infos: Mapping[str, Mapping[str, Any]]) -> dict:
        masks = {agent: info["action_mask"] for agent, info in infos.items() if "action_mask" in info}
        return policy.act(observations, action_masks=masks or None)

    return act


def _joint_policy(policy: Policy, env: ParallelEnv, behavior: str | Mapping[str, str] | None) -> tuple[Callable, dict[str, str]]:
    """(observations, rng, infos) -> joint action, and each agent's behavior label.

    The infos' masks reach "random" and an object whose `act` takes `action_masks`.
    """
    agents = list(env.possible_agents)
    if policy == "random" or isinstance(policy, Mapping):
        chosen = {a: "random" for a in agents} if policy == "random" else dict(policy)
        missing = [a for a in agents if a not in chosen]
        if missing:
            raise ValueError(f"the per-agent policy dict lacks {missing}")
        # every per-agent policy as (observation, rng, info) -> action; only "random" reads the info (its action mask)
        per_agent = {
            a: _random_action(env.action_space(a), a) if p == "random" else (lambda obs, rng, _info, p=p: p(obs, rng))
            for a, p in chosen.items()
        }
        derived = {a: "uniform-random" if chosen[a] == "random" else getattr(chosen[a], "__name__", "policy") for a in agents}

        def act(observations: dict, rng: np.random.Generator, infos: dict) -> dict:
            return {a: per_agent[a](observations[a], rng, infos.get(a)) for a in agents}

    elif callable(getattr(policy, "act", None)):
        derived = {a: type(policy).__name__ for a in agents}
        learner_act = act_with_action_masks(policy)

        def act(observations: dict, rng: np.random.Generator, infos: dict) -> dict:
            return learner_act(observations, infos)

    elif callable(policy):
        derived = {a: getattr(policy, "__name__", "policy") for a in agents}

        def act(observations: dict, rng: np.random.Generator, infos: dict) -> dict:
            return policy(observations, rng)

    else:
        raise ValueError(f"policy must be 'random', a callable, an object with act() or a dict per agent; got {policy!r}")
    if behavior is None:
        labels = derived
    elif isinstance(behavior, str):
        labels = {a: behavior for a in agents}
    else:
        labels = {a: str(behavior[a]) for a in agents}
    return act, labels


def _default_actions(env: ParallelEnv, agents: list[str], given: Mapping[str, Any] | None) -> dict[str, Any]:
    from ma_offline_envs.envs import default_action

    if given is not None:
        unknown = sorted(set(given) - set(agents) - {"*"})
        missing = [a for a in agents if a not in given and "*" not in given]
        if unknown or missing:
            wrong = f"names no agent {unknown}" if unknown else f"lacks {missing}"
            raise ValueError(f"default_actions {wrong} (CLI: --default-action AGENT=VALUE or '*=VALUE'); the agents are {agents}")
        chosen = {a: given[a] if a in given else given["*"] for a in agents}
    else:
        try:
            chosen = {a: default_action(env, a) for a in agents}
        except ValueError as err:
            raise ValueError(
                f"{err}; pass default_actions={{agent: action}} (e.g. the no-op action; CLI: --default-action AGENT=VALUE, "
                "repeated, or --default-action '*=VALUE' for every agent)"
            ) from None
    for agent, action in chosen.items():
        if not env.action_space(agent).contains(np.asarray(action, dtype=env.action_space(agent).dtype)):
            raise ValueError(f"default action {action!r} of {agent} is not in its action space {env.action_space(agent)}")
    return {a: np.asarray(v).tolist() for a, v in chosen.items()}
