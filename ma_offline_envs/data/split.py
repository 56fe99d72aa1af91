"""Single-agent MuJoCo datasets of Minari, split among the agents of a multi-agent partition.

A single-agent dataset such as Minari's ``mujoco/halfcheetah/medium-v0``
records the v5 task's observation, which is exactly the multi-agent
environment's global state, and the full action vector. Splitting it gives
every agent the observation gymnasium-robotics derives from that state
(`map_global_state_to_local_observations`, a selection of state entries) and
its own joints' part of the action (`action_indices`, never a contiguous
slice). Rewards, terminations, truncations and episode boundaries stay as
recorded.

Walker2d: Gymnasium clips the joint velocities in its observation to
[-10, 10], while the multi-agent environment's own per-agent observations
carry them unclipped; the unclipped values are not in the single-agent data,
so split Walker2d observations are clipped wherever a velocity passed 10.
"""

from __future__ import annotations

import os

import minari
import numpy as np
from gymnasium import spaces

from ma_offline_envs.data import storage
from ma_offline_envs.data.dataset import MultiAgentDataset
from ma_offline_envs.data.errors import DatasetError, UnknownDatasetError

CLIPPED_STATE_SCENARIOS = {"Walker2d": "joint velocities clipped to [-10, 10], as in the single-agent observation"}


def _observation_indices(env) -> dict[str, np.ndarray]:
    """Each agent's indices into the global state, read from gymnasium-robotics' state -> observation map."""
    size = env.state_space.shape[0]
    try:
        probe = env.map_global_state_to_local_observations(np.arange(size, dtype=np.float64))
    except AssertionError as err:  # Reacher and Pusher define no observation structure
        raise ValueError(f"{env.scenario} {env.partition}: gymnasium-robotics cannot map its state to observations ({err})") from None
    indices = {agent: np.asarray(probe[agent]).astype(np.intp) for agent in env.possible_agents}
    check = np.random.default_rng(0).standard_normal(size)
    mapped = env.map_global_state_to_local_observations(check)
    if not all(np.array_equal(mapped[a], check[idx]) for a, idx in indices.items()):
        raise ValueError(f"{env.scenario} {env.partition}: the state -> observation map is not a selection of state entries")
    return indices


def split_minari_dataset(
    minari_id: str,
    scenario: str,
    partition: str,
    *,
    root: str | os.PathLike | None = None,
    dataset_id: str | None = None,
    overwrite: bool = False,
) -> MultiAgentDataset:
    """A local single-agent Minari dataset of ``{scenario}-v5`` as a multi-agent dataset of `partition`.

    Example: ``split_minari_dataset("mujoco/halfcheetah/medium-v0", "HalfCheetah", "2x3")``.
    Nothing is downloaded: fetch the dataset first (``minari download <id>``).
    The behavior label of every agent in every episode is `minari_id`.

    Without `dataset_id` the split lives in memory only (its ID, ``minari_id:Scenario-partition``,
    names it but is no dataset ID). With ``dataset_id="mine/halfcheetah-2x3-medium-v0"`` it is
    also written under `root` as a multi-agent dataset of that ID (`overwrite` replaces one), and
    the dataset returned is the one read back: it loads by ID (`load_dataset`) and trains from the
    CLI (``ma-offline train cast-bcq mine/halfcheetah-2x3-medium-v0``).
    """
    from ma_offline_envs.mamujoco import action_indices, parallel_env

    if dataset_id is not None:
        storage.validate_dataset_id(dataset_id)
        if storage.dataset_dir(dataset_id, root).exists() and not overwrite:
            raise DatasetError(f"{dataset_id} exists already at {storage.dataset_dir(dataset_id, root)}; pass overwrite=True to replace it")

    env = parallel_env(scenario, partition)
    path = storage.dataset_dir(minari_id, root) / "data"
    if not path.is_dir():
        raise UnknownDatasetError(f"no local Minari dataset {minari_id!r} at {path.parent}; fetch it first: `minari download {minari_id}`")
    source = minari.MinariDataset(path)
    task = f"{scenario}-v5"
    if source.spec.env_spec is not None and source.spec.env_spec.id != task:
        raise ValueError(f"{minari_id} was recorded on {source.spec.env_spec.id}, not {task}: it cannot be split as {scenario} {partition}")
    obs_space, act_space = source.observation_space, source.action_space
    size = sum(len(i) for i in action_indices(scenario, partition).values())
    if not isinstance(obs_space, spaces.Box) or obs_space.shape != env.state_space.shape:
        raise ValueError(f"{minari_id}: observations {obs_space} are not {task}'s {env.state_space}")
    if not isinstance(act_space, spaces.Box) or act_space.shape != (size,):
        raise ValueError(f"{minari_id}: actions {act_space} are not {task}'s ({size} joints)")

    storage_ = source.storage
    episodes = list(storage_.get_episodes(range(storage_.total_episodes)))
    if not episodes:
        raise ValueError(f"{minari_id} holds no episodes")
    seeds = [m.get("seed") for m in storage_.get_episode_metadata(range(storage_.total_episodes))]
    observations = [np.asarray(ep["observations"]) for ep in episodes]
    states = np.concatenate([o[:-1] for o in observations])
    next_states = np.concatenate([o[1:] for o in observations])
    actions = np.concatenate([np.asarray(ep["actions"]) for ep in episodes])
    agents = list(env.possible_agents)
    obs_idx, act_idx = _observation_indices(env), action_indices(scenario, partition)
    lengths = [len(ep["rewards"]) for ep in episodes]
    metadata = storage_.metadata
    references = {k: float(metadata[k]) for k in ("ref_min_score", "ref_max_score") if metadata.get(k) is not None}
    dataset = MultiAgentDataset(
        dataset_id=f"{minari_id}:{scenario}-{partition}",
        agents=agents,
        observation_spaces={a: env.observation_space(a) for a in agents},
        action_spaces={a: env.action_space(a) for a in agents},
        state_space=env.state_space,
        observations={a: states[:, obs_idx[a]] for a in agents},
        actions={a: actions[:, act_idx[a]] for a in agents},
        rewards=np.concatenate([ep["rewards"] for ep in episodes]),  # exactly as Minari stores them
        next_observations={a: next_states[:, obs_idx[a]] for a in agents},
        terminations=np.concatenate([ep["terminations"] for ep in episodes]).astype(bool),
        truncations=np.concatenate([ep["truncations"] for ep in episodes]).astype(bool),
        states=states,
        next_states=next_states,
        episode_starts=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        episode_seeds=[None if s is None else int(s) for s in seeds],
        episode_behavior={a: [minari_id] * len(episodes) for a in agents},
        metadata={
            **references,
            "description": f"{minari_id} split among the agents of {scenario} {partition}",
            storage.METADATA_KEY: {
                "agents": agents,
                "pettingzoo_env_id": f"ma_offline_envs/{scenario}-{env.partition}-v0",
                "default_actions": {a: env.default_action(a).tolist() for a in agents},
                "reference_scores": references,
                "source": {
                    "minari_dataset": minari_id,
                    "observations": "gymnasium-robotics' map_global_state_to_local_observations of the single-agent observation",
                    "actions": "the single-agent action at action_indices(scenario, partition)",
                    **({"caveat": CLIPPED_STATE_SCENARIOS[scenario]} if scenario in CLIPPED_STATE_SCENARIOS else {}),
                },
            },
        },
    )
    env.close()
    return dataset if dataset_id is None else _write_split(dataset, dataset_id, root, overwrite)


def _write_split(split: MultiAgentDataset, dataset_id: str, root: str | os.PathLike | None, overwrite: bool) -> MultiAgentDataset:
    """`split` stored as the dataset `dataset_id` (evaluated in its MaMuJoCo environment), read back from disk."""
    from ma_offline_envs.data.create import _gymnasium_view

    ours = split.metadata[storage.METADATA_KEY]
    references = dict(ours["reference_scores"])
    storage.write_dataset(
        dataset_id,
        list(split.episodes()),
        env_id=_gymnasium_view(ours["pettingzoo_env_id"], {}),
        pettingzoo_env_id=ours["pettingzoo_env_id"],
        algorithm_name=ours["source"]["minari_dataset"],
        description=split.metadata["description"],
        ref_min_score=references.pop("ref_min_score", None),
        ref_max_score=references.pop("ref_max_score", None),
        reference_scores=references,
        state_space=split.state_space,
        default_actions=ours["default_actions"],
        recipe={
            "id": dataset_id,
            "seed": None,
            "episodes": split.num_episodes,
            "params": {"created_by": "ma_offline_envs.split_minari_dataset", **ours["source"]},
        },
        observation_space=spaces.Dict(split.observation_spaces),
        action_space=spaces.Dict(split.action_spaces),
        root=root,
        overwrite=overwrite,
    )
    return storage.read_dataset(dataset_id, root)
