"""OG-MARL's datasets in, ours out: Flashbax Vaults.

OG-MARL keeps each dataset as a Flashbax Vault, ``<rel_dir>/<source>/<env>/<scenario>.vlt/<uid>``, one uid
per quality (Good, Medium, Poor, Replay, ...). A vault is a dict of arrays with a batch axis of 1 and a
time axis T: ``observations`` (1, T, N, obs), ``actions`` (1, T, N, act) or, for discrete tasks, integers
(1, T, N), ``rewards``, ``terminals`` and ``truncations`` (1, T, N), ``infos/state`` (1, T, S) and, for
discrete tasks, ``infos/legals`` (1, T, N, A). Row t holds the observations and infos before the joint
action and the reward and done flags after it; an episode ends on the row where every agent is done,
and the observation after an episode's last action is not stored. OG-MARL's MaMuJoCo wrapper pads every
agent's observation and action with zeros to the widest agent's size, in float32.

Import rules (each recorded in the dataset's metadata, ``recipe.params.vault``):
- A trailing episode that was cut off (no row where every agent is done) is dropped; its steps are counted.
- The observation after an episode's last action: a vault written by `export_vault` keeps it in its
  metadata; otherwise a terminated episode repeats its last observation, state and mask (a terminal
  transition never bootstraps from it), and a truncated one drops its last step, whose real next
  observation then ends the episode.
- Team reward: equal per-agent rewards give that value; others need `team_reward` "sum" or "mean".

Flashbax (and JAX) come with the optional extra ``vault`` and are imported only here, when called.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from ma_offline_envs.data import storage
from ma_offline_envs.data.dataset import Episode, MultiAgentDataset
from ma_offline_envs.data.errors import DatasetError

# OG-MARL's gymnasium_mamujoco scenarios (agent_obsk=1) that are exactly partitions we register.
OG_MARL_MAMUJOCO = {
    "2halfcheetah": "ma_offline_envs/HalfCheetah-2x3-v0",
    "6halfcheetah": "ma_offline_envs/HalfCheetah-6x1-v0",
    "2ant": "ma_offline_envs/Ant-2x4-v0",
    "4ant": "ma_offline_envs/Ant-4x2-v0",
    "3hopper": "ma_offline_envs/Hopper-3x1-v0",
    "2walker": "ma_offline_envs/Walker2d-2x3-v0",
}
OG_MARL_MAMUJOCO_ENV = "gymnasium_mamujoco"  # OG-MARL's environment folder of those scenarios
TEAM_REWARD_RULES = ("sum", "mean")
METADATA_KEY = storage.METADATA_KEY  # our part of an exported vault's metadata: what the vault format itself cannot hold
PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")  # a vault folder name: no separators, no '..', not hidden
EXPORT_CHUNK = 100_000  # steps per vault write: the progress bar's step
REQUIRED_LEAVES = ("observations", "actions", "rewards", "terminals", "truncations")


class VaultError(DatasetError):
    """A vault that cannot become a dataset of the target environment, or a dataset that cannot become a vault."""


def _vault_class() -> Any:
    try:
        from flashbax.vault import Vault
    except ImportError:
        raise VaultError("OG-MARL's vaults need Flashbax: pip install 'ma-offline-envs[vault]'") from None
    return Vault


@contextlib.contextmanager
def _jax_x64(enabled: bool) -> Iterator[None]:
    """64-bit JAX for the block: Flashbax reads and writes through JAX, which otherwise turns float64 into float32."""
    if not enabled:
        yield
        return
    import jax

    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)


def list_uids(path: str | os.PathLike) -> list[str]:
    """The datasets (uids) of the vault folder `path`, e.g. ``['Good', 'Medium', 'Poor']``."""
    folder = Path(path)
    if not folder.is_dir():
        raise VaultError(f"{folder} is not a vault folder (expected <source>/<env>/<scenario>.vlt holding one folder per uid)")
    return sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".") and (p / "metadata.json").is_file())


def vault_digest(folder: Path) -> tuple[str, dict[str, str]]:
    """sha256 of every file under a vault's uid folder, and one digest of them all (of their sorted names and digests)."""
    files = {
        p.relative_to(folder).as_posix(): storage.file_sha256(p) for p in sorted(folder.rglob("*")) if p.is_file() and not p.is_symlink()
    }
    combined = hashlib.sha256("".join(f"{name}\0{digest}\n" for name, digest in files.items()).encode()).hexdigest()
    return combined, files


def check_uid(path: str | os.PathLike, uid: str) -> Path:
    """The resolved vault folder, after proving `uid` is one of its datasets (else the error lists those it holds)."""
    folder = Path(path).resolve()
    uids = list_uids(folder)
    if uid not in uids:
        raise VaultError(f"{uid!r} is not a uid of the vault {folder}; it holds {', '.join(uids) or 'none'}")
    return folder


def read_vault(path: str | os.PathLike, uid: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays of one dataset of a vault, batch axis removed (``infos/state`` for nested leaves), and its metadata."""
    folder = check_uid(path, uid)
    vault_class = _vault_class()
    metadata = json.loads((folder / uid / "metadata.json").read_text())
    wide = any(dtype in ("float64", "int64", "uint64") for dtype in _leaves(metadata.get("structure_dtype", {})).values())
    with _jax_x64(wide), contextlib.redirect_stdout(io.StringIO()):  # Flashbax prints where it found the vault
        experience = vault_class(vault_name=folder.name, rel_dir=str(folder.parent), vault_uid=uid).read().experience
        arrays = {name: np.asarray(leaf) for name, leaf in _leaves(experience).items()}
    for name, leaf in arrays.items():
        if leaf.ndim < 2 or leaf.shape[0] != 1:
            raise VaultError(f"the vault's {name} has shape {leaf.shape}; OG-MARL's vaults hold (1, T, ...) arrays")
    return {name: leaf[0] for name, leaf in arrays.items()}, metadata


def _leaves(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in tree.items():
        if isinstance(value, Mapping):
            flat.update(_leaves(value, f"{prefix}{key}/"))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _width(space: spaces.Space, what: str) -> int:
    """Entries of one row of a per-agent array in a vault: a flat Box, MultiDiscrete or MultiBinary."""
    if isinstance(space, (spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)) and len(space.shape) == 1:
        return int(space.shape[0])
    raise VaultError(f"{what} space {space} has no flat row in a vault (a 1-D Box, MultiDiscrete or MultiBinary is needed)")


def _as_dtype(values: np.ndarray, dtype: np.dtype, what: str) -> np.ndarray:
    """`values` in the environment's dtype; integer spaces refuse values that are not whole numbers."""
    converted = values.astype(dtype)
    if np.issubdtype(dtype, np.integer) and not np.array_equal(converted, values):
        raise VaultError(f"{what} holds values that are not whole numbers, but its space is of {np.dtype(dtype).name}")
    return converted


def _unpad(values: np.ndarray, widths: list[int], agents: list[str], what: str, env_id: str) -> list[np.ndarray]:
    """Each agent's first `widths[i]` entries of a (T, N, W) array, after proving the padding beyond them is zero."""
    if values.ndim != 3 or values.shape[2] != max(widths):
        sizes = ", ".join(f"{a} {w}" for a, w in zip(agents, widths, strict=True))
        raise VaultError(
            f"the vault's {what} have width {values.shape[2:] or '()'} per agent; {env_id} needs {max(widths)} "
            f"(its widest agent; {sizes}): the vault is of another environment or partition"
        )
    parts = []
    for i, (agent, width) in enumerate(zip(agents, widths, strict=True)):
        padding = values[:, i, width:]
        if padding.size and np.any(padding != 0):
            step = int(np.flatnonzero(np.any(padding != 0, axis=1))[0])
            raise VaultError(
                f"{agent}'s {what} padding (entries {width} to {max(widths) - 1}) is not zero at step {step}: "
                f"the vault is not padded as OG-MARL pads, or it is of another environment than {env_id}"
            )
        parts.append(values[:, i, :width])
    return parts


def _team_rewards(rewards: np.ndarray, rule: str | None) -> tuple[np.ndarray, str]:
    """One reward per step from (T, N) per-agent rewards, and the rule used."""
    rewards = rewards.astype(np.float64)
    if rule is None:
        unequal = np.flatnonzero(np.any(rewards != rewards[:, :1], axis=1))
        if len(unequal):
            raise VaultError(
                f"the agents' rewards differ at {len(unequal)} steps (first at step {unequal[0]}: {rewards[unequal[0]].tolist()}); "
                "choose how they make the team reward: team_reward='sum' or 'mean' (CLI: --team-reward sum|mean)"
            )
        return rewards[:, 0], "equal per-agent rewards: that value"
    if rule not in TEAM_REWARD_RULES:
        raise VaultError(f"team_reward must be one of {', '.join(TEAM_REWARD_RULES)}, got {rule!r}")
    return (rewards.sum(axis=1) if rule == "sum" else rewards.mean(axis=1)), f"{rule} of the per-agent rewards"


def _check_actions(actions: list[np.ndarray], action_spaces: list[spaces.Space], agents: list[str]) -> None:
    for agent, values, space in zip(agents, actions, action_spaces, strict=True):
        if isinstance(space, spaces.Discrete):
            bad = (values < space.start) | (values >= space.start + space.n)
        else:
            bad = ~((values >= space.low) & (values <= space.high)).all(axis=1)  # NaN fails both
        if bad.any():
            step = int(np.flatnonzero(bad)[0])
            raise VaultError(f"{agent}'s action {values[step].tolist()} at step {step} lies outside its action space {space}")


def _actions(arrays: dict[str, np.ndarray], action_spaces: list[spaces.Space], agents: list[str], env_id: str) -> list[np.ndarray]:
    values, n_agents = arrays["actions"], len(agents)
    if all(isinstance(s, spaces.Discrete) for s in action_spaces):
        if values.ndim == 3 and values.shape[2] == 1:
            values = values[:, :, 0]
        if values.ndim != 2:
            raise VaultError(f"the vault's actions have shape {values.shape[1:]} per step; {env_id}'s Discrete actions need ({n_agents},)")
        parts = [
            _as_dtype(values[:, i], space.dtype, f"{agent}'s actions")
            for i, (agent, space) in enumerate(zip(agents, action_spaces, strict=True))
        ]
    elif all(isinstance(s, spaces.Box) for s in action_spaces):
        widths = [_width(s, f"{a}'s action") for a, s in zip(agents, action_spaces, strict=True)]
        parts = [
            part.astype(space.dtype) for part, space in zip(_unpad(values, widths, agents, "actions", env_id), action_spaces, strict=True)
        ]
    else:
        raise VaultError(f"{env_id} mixes action spaces ({action_spaces}); a vault holds all-Discrete or all-Box actions")
    _check_actions(parts, action_spaces, agents)
    return parts


def _masks(legals: np.ndarray, actions: list[np.ndarray], action_spaces: list[spaces.Space], agents: list[str], env_id: str):
    if not all(isinstance(s, spaces.Discrete) for s in action_spaces):
        raise VaultError(f"the vault has infos/legals but {env_id}'s actions are not Discrete; legals are for discrete tasks")
    masks = [part != 0 for part in _unpad(legals, [int(s.n) for s in action_spaces], agents, "legals", env_id)]
    for agent, mask, values, space in zip(agents, masks, actions, action_spaces, strict=True):
        forbidden = ~mask[np.arange(len(values)), values - space.start]
        if forbidden.any():
            step = int(np.flatnonzero(forbidden)[0])
            raise VaultError(
                f"{agent}'s action {int(values[step])} at step {step} is forbidden by the vault's legals "
                f"(legal there: {(np.flatnonzero(mask[step]) + space.start).tolist()}; {int(forbidden.sum())} such actions in all)"
            )
    return masks


def _episode_ends(terminals: np.ndarray, truncations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The last row of every episode (every agent done there) and whether it terminated (else it was truncated)."""
    done = terminals.astype(bool) | truncations.astype(bool)
    ends = np.flatnonzero(done.all(axis=1))
    partial = np.flatnonzero(done.any(axis=1) & ~done.all(axis=1))
    if len(partial):
        raise VaultError(
            f"some agents are done at step {partial[0]} and others not ({len(partial)} such steps); "
            "our datasets hold joint transitions, every agent acting until the episode ends for all"
        )
    return ends, terminals.astype(bool)[ends].any(axis=1)


def import_vault(
    path: str | os.PathLike,
    uid: str,
    env_id: str,
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    dataset_id: str,
    team_reward: str | None = None,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write the dataset `uid` of the OG-MARL vault folder `path` (``.../<scenario>.vlt``) as `dataset_id`; returns its folder.

    `env_id` (with `env_kwargs`) is the registered environment the data is of: its spaces say where the
    padding lies and what the data must fit, and learners evaluate in it. `team_reward`: "sum" or "mean"
    where the agents' rewards differ (see the module's rules). Load the dataset with `load_dataset(dataset_id)`.
    """
    from ma_offline_envs.data.api import _rich_progress
    from ma_offline_envs.data.collect import has_state, joint_state_space
    from ma_offline_envs.data.create import _default_actions, _gymnasium_view, _refuse_recipe_id
    from ma_offline_envs.envs import make_parallel_env

    _vault_class()  # before anything else: without the extra, say so and nothing more
    check_uid(path, uid)
    storage.validate_dataset_id(dataset_id)
    _refuse_recipe_id(dataset_id)  # a recipe's ID would make its users load OG-MARL's data instead
    if storage.dataset_dir(dataset_id, root).exists() and not overwrite:
        raise DatasetError(f"{dataset_id} exists already at {storage.dataset_dir(dataset_id, root)}; pass overwrite=True (CLI: --force)")
    storage.ensure_writable(root)
    kwargs = dict(env_kwargs or {})
    env = make_parallel_env(env_id, **kwargs)
    agents = list(env.possible_agents)
    observation_spaces = [env.observation_space(a) for a in agents]
    action_spaces = [env.action_space(a) for a in agents]
    # transient: an error is then the only line left
    advance, close = _rich_progress(4, f"importing {Path(path).name}/{uid}", transient=True) if progress else (lambda: None, lambda: None)
    try:
        arrays, vault_metadata = read_vault(path, uid)
        advance()
        missing = [name for name in REQUIRED_LEAVES if name not in arrays]
        if missing:
            raise VaultError(f"the vault lacks {missing}; it holds {sorted(arrays)}")
        observations = arrays["observations"]
        if observations.ndim != 3 or observations.shape[1] != len(agents):
            raise VaultError(
                f"the vault holds {observations.shape[1] if observations.ndim > 1 else '?'} agents; {env_id} has {len(agents)} ({agents})"
            )
        widths = [_width(s, f"{a}'s observation") for a, s in zip(agents, observation_spaces, strict=True)]
        per_agent_obs = [
            _as_dtype(part, space.dtype, f"{agent}'s observations")
            for agent, part, space in zip(
                agents, _unpad(observations, widths, agents, "observations", env_id), observation_spaces, strict=True
            )
        ]
        actions = _actions(arrays, action_spaces, agents, env_id)
        masks = _masks(arrays["infos/legals"], actions, action_spaces, agents, env_id) if "infos/legals" in arrays else None
        state_space = joint_state_space(env)
        if "infos/state" not in arrays:
            raise VaultError("the vault has no infos/state; our datasets keep the global state at every step")
        if not has_state(env):
            raise VaultError(f"the vault has a global state but {env_id} has none (no state())")
        states = arrays["infos/state"]
        if states.ndim != 2 or states.shape[1] != _width(state_space, "the state"):
            raise VaultError(f"the vault's state has shape {states.shape[1:]} per step; {env_id}'s state space is {state_space}")
        states = _as_dtype(states, state_space.dtype, "the state")
        rewards, reward_rule = _team_rewards(arrays["rewards"], team_reward)
        ends, terminated = _episode_ends(arrays["terminals"], arrays["truncations"])
        if not len(ends):
            raise VaultError(f"no episode ends in the vault's {len(rewards)} steps (no step where every agent is terminal or truncated)")
        advance()
        ours = vault_metadata.get(METADATA_KEY) if isinstance(vault_metadata.get(METADATA_KEY), dict) else {}
        finals = _exported_finals(ours, agents, len(ends))
        if finals is not None and finals.get("legals_allow_everything"):
            masks = None  # export_vault's all-ones legals for a dataset without masks
        episodes, short_dropped = [], 0
        for index, (last, ended) in enumerate(zip(ends, terminated, strict=True)):
            first = 0 if index == 0 else int(ends[index - 1]) + 1
            stop = int(last) + 1
            if finals is None and not ended:  # truncated: its last real next observation ends the episode
                stop -= 1
                short_dropped += 1
                if stop == first:
                    continue
            final_row = stop - 1 if finals is None and ended else stop  # repeat the last row of a terminated episode
            rows = slice(first, stop)
            kept = None if finals is None else {key: finals[key][index] for key in ("observations", "states", "action_masks")}
            before_last = np.zeros(stop - first - 1, dtype=bool)
            episodes.append(
                Episode(
                    index=len(episodes),
                    seed=None if finals is None else finals["seeds"][index],
                    behavior={a: f"og-marl {uid}" if finals is None else finals["behavior"][a][index] for a in agents},
                    observations={
                        a: _with_final(o, rows, final_row, kept and kept["observations"][a]).reshape(-1, *s.shape)
                        for a, o, s in zip(agents, per_agent_obs, observation_spaces, strict=True)
                    },
                    actions={a: v[rows] for a, v in zip(agents, actions, strict=True)},
                    rewards=rewards[rows],
                    terminations=np.append(before_last, bool(ended)),
                    truncations=np.append(before_last, not ended),
                    states=_with_final(states, rows, final_row, kept and kept["states"]),
                    action_masks=None
                    if masks is None
                    else {a: _with_final(m, rows, final_row, kept and kept["action_masks"][a]) for a, m in zip(agents, masks, strict=True)},
                )
            )
        if not episodes:
            raise VaultError("every episode of the vault is a single truncated step; nothing is left to import")
        advance()
        digest, files = vault_digest(Path(path).resolve() / uid)
        trailing = len(rewards) - int(ends[-1]) - 1
        source = {
            "path": str(Path(path).resolve()),
            "vault": Path(path).name,
            "uid": uid,
            "sha256": digest,
            "files_sha256": files,
            "steps": len(rewards),
            "episodes": len(episodes),
            "trailing_steps_dropped": trailing,
            "truncated_last_steps_dropped": short_dropped,
            "team_reward": reward_rule,
            "final_observation": "kept by export_vault in the vault's metadata"
            if finals is not None
            else "terminated episodes repeat their last observation, state and mask; truncated ones drop their last step",
            "flashbax_vault_version": vault_metadata.get("version"),
        }
        scores = dict(ours.get("reference_scores") or {})
        folder = storage.write_dataset(
            dataset_id,
            episodes,
            env_id=_gymnasium_view(env_id, kwargs),
            pettingzoo_env_id=env_id,
            algorithm_name=f"OG-MARL vault {Path(path).name}/{uid}",
            description=f"{len(episodes)} episodes imported from the Flashbax vault {Path(path).name}/{uid} into {env_id}",
            ref_min_score=scores.pop("ref_min_score", None),
            ref_max_score=scores.pop("ref_max_score", None),
            reference_scores=scores,
            state_space=state_space,
            default_actions=_default_actions(env, agents, ours.get("default_actions")),
            recipe={
                "id": dataset_id,
                "seed": None,
                "episodes": len(episodes),
                "input_files": {f"{Path(path).name}/{uid}": digest},
                "params": {"created_by": "ma_offline_envs.import_vault", "vault": source},
            },
            env_kwargs=kwargs,
            observation_space=spaces.Dict(dict(zip(agents, observation_spaces, strict=True))),
            action_space=spaces.Dict(dict(zip(agents, action_spaces, strict=True))),
            root=root,
            overwrite=overwrite,
        )
        advance()
    finally:
        close()
        env.close()
    return folder


def _with_final(values: np.ndarray, rows: slice, final_row: int, stored: Any) -> np.ndarray:
    """`values[rows]` and the row after the episode's last action: `stored` (export_vault kept it) or `values[final_row]`."""
    final = values[final_row] if stored is None else np.asarray(stored, dtype=values.dtype).reshape(values.shape[1:])
    return np.concatenate([values[rows], final[None]])


def _exported_finals(ours: Mapping[str, Any], agents: list[str], episodes: int) -> dict[str, Any] | None:
    """The final observations, states and masks `export_vault` kept, where they fit this vault's episodes."""
    finals = ours.get("finals")
    if not isinstance(finals, dict) or ours.get("agents") != agents or len(finals.get("states") or []) != episodes:
        return None
    return {**finals, "action_masks": finals.get("action_masks") or [None] * episodes}


def _names(dataset: MultiAgentDataset, source: str, env_name: str | None, scenario: str | None, uid: str | None) -> list[str]:
    """<source>/<env>/<scenario>.vlt/<uid>: OG-MARL's names for the MaMuJoCo scenarios it shares with us, else ours."""
    env_id = dataset.pettingzoo_env_id or "unknown"
    og_marl = {our: name for name, our in OG_MARL_MAMUJOCO.items()}.get(env_id)
    default_env, default_scenario = (OG_MARL_MAMUJOCO_ENV, og_marl) if og_marl else (env_id.split("/")[-1],) * 2
    names = [source, env_name or default_env, f"{scenario or default_scenario}.vlt", uid or dataset.dataset_id.split("/")[-1]]
    for name in names:
        if not PLAIN_NAME.fullmatch(name):
            raise VaultError(f"{name!r} cannot name a vault folder: use letters, digits, '_', '-' and '.' (not first), no '/'")
    return names


def export_vault(
    dataset: str | MultiAgentDataset,
    out_dir: str | os.PathLike,
    *,
    source: str = "ma_offline_envs",
    env_name: str | None = None,
    scenario: str | None = None,
    uid: str | None = None,
    exact: bool = False,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write `dataset` (an ID or a loaded dataset) as an OG-MARL vault under `out_dir`; returns the uid folder.

    The layout is ``<out_dir>/<source>/<env>/<scenario>.vlt/<uid>``, so OG-MARL's loaders read it with
    ``rel_dir=out_dir`` (MaMuJoCo scenarios we share get OG-MARL's names, e.g. gymnasium_mamujoco/2halfcheetah).
    Observations and actions are zero-padded to the widest agent's and stored in float32, as OG-MARL's
    MaMuJoCo wrapper does; `exact` keeps the dataset's own dtypes (float64), for a round trip bit for bit.
    The observation after each episode's last action, which the vault format has no row for, goes in the
    vault's metadata with what `import_vault` needs to restore the dataset.
    """
    vault_class = _vault_class()
    if isinstance(dataset, str):
        from ma_offline_envs.data.api import load_dataset

        dataset = load_dataset(dataset, root=root)
    out = Path(out_dir)
    names = _names(dataset, source, env_name, scenario, uid)
    out.mkdir(parents=True, exist_ok=True)
    final = out.joinpath(*names)
    storage.inside_root(final, out)
    if final.exists() and not overwrite:
        raise VaultError(f"{final} exists already; pass overwrite=True (CLI: --force) to replace it")
    experience, finals = _vault_arrays(dataset, exact)
    info = dataset.metadata.get(storage.METADATA_KEY, {})
    metadata = {
        METADATA_KEY: {
            "dataset_id": dataset.dataset_id,
            "pettingzoo_env_id": dataset.pettingzoo_env_id,
            "env_kwargs": dataset.env_kwargs,
            "agents": dataset.agents,
            "default_actions": info.get("default_actions"),
            "reference_scores": dataset.reference_scores,
            "finals": finals,
        }
    }
    staging = final.with_name(f".{final.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.staging")
    storage.inside_root(staging, out)
    from ma_offline_envs.data.api import _rich_progress

    steps = dataset.num_transitions
    chunks = range(0, steps, EXPORT_CHUNK)
    label = f"exporting {dataset.dataset_id}"
    advance, close = _rich_progress(len(chunks), label, transient=True) if progress else (lambda: None, lambda: None)
    try:
        from flashbax.buffers.trajectory_buffer import TrajectoryBufferState

        with _jax_x64(exact), contextlib.redirect_stdout(io.StringIO()):  # Flashbax prints where it made the vault
            vault = vault_class(
                vault_name="/".join(names[:3]),
                rel_dir=str(out.resolve()),
                vault_uid=staging.name,
                experience_structure=experience,
                metadata=metadata,
            )
            state = TrajectoryBufferState(experience=experience, current_index=np.asarray(steps), is_full=np.asarray(False))
            written = 0
            for start in chunks:  # each write appends at the vault's index
                written += vault.write(state, source_interval=(start, min(start + EXPORT_CHUNK, steps)))
                advance()
        if written != steps:
            raise VaultError(f"Flashbax wrote {written} of {steps} steps")
        retired = staging.with_suffix(".retired")
        if final.exists():
            os.replace(storage.inside_root(final, out), retired)  # the old vault steps aside whole, then goes
        os.replace(staging, final)
        shutil.rmtree(retired, ignore_errors=True)
    finally:
        close()
        if staging.exists():
            shutil.rmtree(storage.inside_root(staging, out), ignore_errors=True)
    return final


def _vault_arrays(dataset: MultiAgentDataset, exact: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    """(1, T, ...) arrays in OG-MARL's layout, and the episodes' final rows the layout cannot hold."""
    agents = dataset.agents
    lasts = dataset.episode_starts[1:] - 1
    ended = dataset.terminations[lasts] | dataset.truncations[lasts]
    if not ended.all():
        episode = int(np.flatnonzero(~ended)[0])
        raise VaultError(
            f"episode {episode} of {dataset.dataset_id} ends neither terminated nor truncated; a vault could not tell where it ends"
        )

    def wide(dtypes: list[np.dtype]) -> np.dtype:
        return np.result_type(*dtypes) if exact else np.dtype(np.float32)

    def padded(per_agent: dict[str, np.ndarray], dtype: np.dtype) -> np.ndarray:
        flat = [per_agent[a].reshape(len(per_agent[a]), -1) for a in agents]
        out = np.zeros((len(flat[0]), len(agents), max(f.shape[1] for f in flat)), dtype=dtype)
        for i, values in enumerate(flat):
            out[:, i, : values.shape[1]] = values
        return out

    obs_dtype = wide([dataset.observations[a].dtype for a in agents])
    discrete = all(isinstance(dataset.action_spaces[a], spaces.Discrete) for a in agents)
    if discrete:
        actions = np.stack([dataset.actions[a] for a in agents], axis=1).astype(np.int64 if exact else np.int32)
    else:
        actions = padded(dataset.actions, wide([dataset.actions[a].dtype for a in agents]))
    reward_dtype, state_dtype = wide([dataset.rewards.dtype]), wide([dataset.states.dtype])
    infos = {"state": dataset.states.reshape(len(dataset.states), -1).astype(state_dtype)}
    masks = dataset.action_masks
    if masks is None and discrete:  # OG-MARL's discrete learners read legals: without masks, every action is legal
        masks = {a: np.ones((dataset.num_transitions, dataset.action_spaces[a].n), bool) for a in agents}
    if masks is not None:
        infos["legals"] = padded(masks, np.dtype(np.float32))  # OG-MARL's SMAC legals are float32

    def per_agent(flags: np.ndarray, dtype: Any) -> np.ndarray:
        return np.repeat(flags.astype(dtype)[:, None], len(agents), axis=1)

    experience = {
        "observations": padded(dataset.observations, obs_dtype),
        "actions": actions,
        "rewards": per_agent(dataset.rewards, reward_dtype),
        "terminals": per_agent(dataset.terminations, bool),
        "truncations": per_agent(dataset.truncations, bool),
        "infos": infos,
    }
    experience = {k: ({n: v[None] for n, v in x.items()} if isinstance(x, dict) else x[None]) for k, x in experience.items()}
    finals = {
        "observations": [{a: dataset.next_observations[a][row].astype(obs_dtype).tolist() for a in agents} for row in lasts],
        "states": [dataset.next_states[row].astype(state_dtype).tolist() for row in lasts],
        "action_masks": None
        if dataset.next_action_masks is None
        else [{a: dataset.next_action_masks[a][row].tolist() for a in agents} for row in lasts],
        "seeds": dataset.episode_seeds,
        "behavior": dataset.episode_behavior,
        "legals_allow_everything": dataset.action_masks is None and discrete,  # legals made for OG-MARL, no masks of ours
    }
    return experience, finals
