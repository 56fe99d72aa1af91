"""Reading and writing multi-agent datasets as Minari (HDF5) datasets.

Layout (Minari's own): ``$MINARI_DATASETS_PATH/<namespace>/<name>-vN/data/``
holding ``metadata.json`` and ``main_data.hdf5``. Each step's observation and
action are `Dict`s keyed by agent; ``infos["state"]`` is the global state and,
where the environment reports action masks, ``infos["action_mask"][agent]`` each
agent's available actions (bool, like the observations one row more than the
actions). Our own metadata sits under the ``"ma_offline_envs"`` key of Minari's metadata.

Writes are atomic: the dataset is created in a hidden staging folder of the
same root (Minari skips hidden folders) and renamed into place only when it is
complete and checksummed, so an interrupted build leaves nothing that breaks
``minari list local``. Each build holds a lock on its staging folder; the next
build (or ``ma-offline doctor``) removes staging folders whose lock is free,
i.e. those of builds that were killed.

Safety: a dataset ID is checked against the ID grammar before any path is made
from it, and every folder or file this module writes, renames or deletes (the
dataset's, the staging and lock folders') is proven to lie inside the datasets
root with no symbolic link on the way (`files.contained`): a link is refused,
never followed. The sha256 manifest
covers the data file and the metadata that changes results (spaces, episode
counts, reference scores, default actions, behavior labels, the evaluation
environment).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import uuid
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import minari
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from minari.data_collector import EpisodeBuffer
from minari.namespace import create_namespace, list_local_namespaces
from minari.serialization import deserialize_space, serialize_space

from ma_offline_envs.data import verified
from ma_offline_envs.data.dataset import Episode, MultiAgentDataset
from ma_offline_envs.data.errors import (
    DatasetCorruptedError,
    DatasetError,
    DatasetVersionError,
    DatasetWriteError,
)
from ma_offline_envs.data.files import UnsafePathError, contained
from ma_offline_envs.data.layout import (  # noqa: F401 - where datasets live, without Minari; re-exported
    DATA_FILE,
    DATASET_ID,
    METADATA_KEY,
    dataset_dir,
    datasets_root,
    is_local,
    read_metadata,
    validate_dataset_id,
)
from ma_offline_envs.data.locks import hold_lock, try_lock

ACTION_MASK_KEY = "action_mask"  # the key of the masks in each step's infos, as in PettingZoo's infos[agent]
# each agent's own reward in each step's infos, where the team reward is a rule's ("sum", "mean", an agent's) and not "equal"
AGENT_REWARDS_KEY = "agent_rewards"
FORMAT_VERSION = 2  # bump when the on-disk layout or our metadata changes incompatibly (2: metadata in the manifest)
STAGING_DIR = ".ma_offline_staging"
LOCKS_DIR = ".ma_offline_locks"
# Our metadata keys (under METADATA_KEY), documented in datasets/README.md; "episode_success", "action_mask_key",
# "team_reward" (absent: "equal") and "agent_rewards_key" are optional.
REQUIRED_KEYS = (
    "format_version",
    "package_version",
    "agents",
    "pettingzoo_env_id",
    "env_kwargs",
    "state_key",
    "state_space",
    "default_actions",
    "recipe",
    "episode_behavior",
    "reference_scores",
    "checksum",
)
# Minari's top-level metadata that changes what a learner trains on or is evaluated in; all of ours is covered too.
MANIFEST_MINARI_FIELDS = (
    "dataset_id",
    "total_episodes",
    "total_steps",
    "observation_space",
    "action_space",
    "env_spec",
    "eval_env_spec",
    "ref_min_score",
    "ref_max_score",
)


def inside_root(path: Path, root: Path) -> Path:
    """`path` under the real `root`, after proving it lies strictly inside it with no symbolic link on the way (`contained`)."""
    try:
        return contained(path, root, "the datasets root")
    except UnsafePathError as err:
        raise DatasetError(str(err)) from None


def build_lock(dataset_id: str, root: str | os.PathLike | None = None) -> Path:
    """The lock file that lets one process at a time build (or create) `dataset_id` under `root` (in a hidden folder Minari skips)."""
    name = hashlib.sha256(validate_dataset_id(dataset_id).encode()).hexdigest()[:16]
    return inside_root(datasets_root(root) / LOCKS_DIR / f"{name}.lock", datasets_root(root))


def manifest_digest(metadata: dict[str, Any]) -> str:
    """sha256 of the result-changing metadata: Minari's `MANIFEST_MINARI_FIELDS` and all of ours but the checksum."""
    ours = {k: v for k, v in metadata.get(METADATA_KEY, {}).items() if k != "checksum"}
    covered = {"minari": {k: metadata.get(k) for k in MANIFEST_MINARI_FIELDS}, METADATA_KEY: ours}
    return hashlib.sha256(json.dumps(covered, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


@contextlib.contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Point Minari's dataset path at `root` for the duration of a call."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if previous is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def _episode_buffer(episode: Episode, index: int) -> EpisodeBuffer:
    return EpisodeBuffer(
        id=index,
        seed=episode.seed,
        observations={a: np.asarray(v) for a, v in episode.observations.items()},
        actions={a: np.asarray(v) for a, v in episode.actions.items()},
        rewards=np.asarray(episode.rewards, dtype=np.float64),
        terminations=np.asarray(episode.terminations, dtype=bool),
        truncations=np.asarray(episode.truncations, dtype=bool),
        infos={
            "state": np.asarray(episode.states),
            # only where there are masks: datasets without them keep their bytes
            **(
                {}
                if episode.action_masks is None
                else {ACTION_MASK_KEY: {a: np.asarray(v, dtype=bool) for a, v in episode.action_masks.items()}}
            ),
            # one row per observation, as Minari aligns infos: the reset's row (no reward yet) is 0
            **(
                {}
                if episode.agent_rewards is None
                else {AGENT_REWARDS_KEY: {a: np.concatenate([[0.0], v]).astype(np.float64) for a, v in episode.agent_rewards.items()}}
            ),
        },
    )


def ensure_writable(root: str | os.PathLike | None = None) -> Path:
    """The datasets root, created if needed, after proving a file can be written there (before a recipe runs for minutes)."""
    root = datasets_root(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / f".ma_offline_write_probe.{os.getpid()}.{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise DatasetWriteError(
            f"the datasets root {root} is not writable ({err.strerror or err}); "
            "point MINARI_DATASETS_PATH (CLI: --root) at a writable folder"
        ) from None
    return root


def stale_staging(root: str | os.PathLike | None = None, *, remove: bool = True) -> list[Path]:
    """Staging folders left by killed builds (their lock is free); removed unless `remove` is False.

    A running build holds the lock of its folder, so it is never touched.
    """
    staging_root = inside_root(datasets_root(root) / STAGING_DIR, datasets_root(root))  # a link there is refused, not followed
    if not staging_root.is_dir():
        return []
    found = []
    for entry in sorted(staging_root.iterdir()):
        if not entry.is_dir() or entry.is_symlink():
            continue
        lock = inside_root(staging_root / f"{entry.name}.lock", staging_root)
        with try_lock(lock) as free:
            if not free:
                continue
            found.append(entry)
            if remove:
                shutil.rmtree(inside_root(entry, staging_root), ignore_errors=True)
                lock.unlink(missing_ok=True)
    if remove:
        with contextlib.suppress(OSError):
            staging_root.rmdir()  # only if empty
    return found


def write_dataset(
    dataset_id: str,
    episodes: Sequence[Episode],
    *,
    env_id: str | EnvSpec | None,
    pettingzoo_env_id: str | None,
    algorithm_name: str,
    description: str,
    ref_min_score: float | None,
    ref_max_score: float | None,
    state_space: spaces.Space,
    default_actions: dict[str, Any],
    recipe: dict[str, Any],
    reference_scores: dict[str, float] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    observation_space: spaces.Dict | None = None,
    action_space: spaces.Dict | None = None,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    team_reward: str | None = None,
) -> Path:
    """Write `episodes` as the Minari dataset `dataset_id`, atomically; returns its folder.

    `env_id` is the Gymnasium joint-MDP view Minari records (`recover_environment`),
    None for an environment without one; `pettingzoo_env_id` (a registry ID or
    ``"module:callable"``) and `env_kwargs` rebuild the environment the data
    came from (`MultiAgentDataset.make_env`). Without `env_id`, pass the joint
    `observation_space` and `action_space` (`Dict`s keyed by agent). `team_reward`: the rule that made the
    episodes' rewards (`ma_offline_envs.data.collect.TEAM_REWARDS`), recorded where given (absent: "equal").
    """
    from ma_offline_envs import __version__

    root = ensure_writable(root)
    with hold_lock(build_lock(dataset_id, root)):  # one writer of an ID at a time: `build` and `create` alike
        final = inside_root(dataset_dir(dataset_id, root), root)  # before anything is written: no link on the way to it
        if final.exists() and not overwrite:
            raise DatasetError(f"{dataset_id} already exists at {final}; pass overwrite=True (CLI: --force) to rebuild it")
        agents = list(episodes[0].observations)
        with_masks = [ep.action_masks is not None for ep in episodes]
        if any(with_masks) and not all(with_masks):
            raise ValueError(
                f"{sum(with_masks)} of {len(episodes)} episodes have action masks; a dataset has them in every episode or none"
            )
        minari_fields = {
            "env": env_id,
            "eval_env": env_id,
            "observation_space": observation_space,  # needed where there is no Gymnasium view (env_id None)
            "action_space": action_space,
            "algorithm_name": algorithm_name,
            "author": "ma_offline_envs",
            "author_email": "ma_offline_envs@users.noreply.invalid",
            # `minari show` prints this next to a "minari download" line that cannot work for a dataset built here.
            "code_permalink": f"built locally by ma_offline_envs, not downloadable: rebuild with `ma-offline build {dataset_id} --force`",
            "ref_min_score": ref_min_score,
            "ref_max_score": ref_max_score,
            "description": description,
            "data_format": "hdf5",
            "requirements": [f"ma_offline_envs=={__version__}"],
        }
        ours = {
            "format_version": FORMAT_VERSION,
            "package_version": __version__,
            "agents": agents,
            "pettingzoo_env_id": pettingzoo_env_id,
            "env_kwargs": env_kwargs or {},
            "state_key": "state",
            "state_space": serialize_space(state_space),
            "default_actions": default_actions,
            "recipe": recipe,
            "episode_behavior": {a: [ep.behavior[a] for ep in episodes] for a in agents},
            **({"episode_success": [bool(ep.success) for ep in episodes]} if episodes[0].success is not None else {}),
            **({"action_mask_key": ACTION_MASK_KEY} if all(with_masks) else {}),
            **({} if team_reward is None else {"team_reward": team_reward}),
            **({"agent_rewards_key": AGENT_REWARDS_KEY} if episodes[0].agent_rewards is not None else {}),
            "reference_scores": {
                **({} if ref_min_score is None else {"ref_min_score": ref_min_score, "ref_max_score": ref_max_score}),
                **(reference_scores or {}),
            },
        }
        staging_root = inside_root(root / STAGING_DIR, root)
        try:
            stale_staging(root)
            staging_root.mkdir(exist_ok=True)  # after the cleaning, which removes it when it is empty
            inside_root(staging_root, root)  # a link planted between the cleaning and the mkdir
            token = uuid.uuid4().hex
            lock = staging_root / f"{token}.lock"
            with try_lock(lock):  # a fresh name: always ours
                staging = staging_root / token
                try:
                    _stage(dataset_id, episodes, staging, minari_fields, ours)
                    namespace = minari.storage.local.parse_dataset_id(dataset_id)[0]
                    with _minari_root(root):
                        if namespace is not None and namespace not in list_local_namespaces():
                            create_namespace(namespace)
                    final.parent.mkdir(parents=True, exist_ok=True)
                    final = inside_root(final, root)  # proven again right before the rename: a link there is never followed
                    if final.exists():
                        os.replace(final, staging / "retired")
                    os.replace(staging / dataset_id, final)
                finally:
                    shutil.rmtree(staging, ignore_errors=True)
                    lock.unlink(missing_ok=True)
        except OSError as err:
            raise DatasetWriteError(f"cannot write {dataset_id} under {root}: {err}") from err
        finally:
            with contextlib.suppress(OSError):
                staging_root.rmdir()
        return final


def _stage(dataset_id: str, episodes: Sequence[Episode], staging: Path, minari_fields: dict[str, Any], ours: dict[str, Any]) -> None:
    """Create the dataset in `staging` with Minari, then add our metadata (`ours`) and its checksums."""
    with _minari_root(staging), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari warns about unset optional fields
        made = minari.create_dataset_from_buffers(
            dataset_id=dataset_id, buffer=[_episode_buffer(ep, i) for i, ep in enumerate(episodes)], **minari_fields
        )
        raw = made.storage.read_raw_metadata(made.storage.data_path)
        as_stored = json.loads(json.dumps({**raw, METADATA_KEY: ours}))  # the digest is of what JSON reads back
        checksum = {
            "algorithm": "sha256",
            "file": DATA_FILE,
            "digest": file_sha256(staging / dataset_id / "data" / DATA_FILE),
            "metadata_digest": manifest_digest(as_stored),
        }
        made.storage.update_metadata({METADATA_KEY: {**ours, "checksum": checksum}})


def verification_key(metadata: dict[str, Any]) -> str:
    """What a remembered verification (and the arrays kept with it) holds for: the data file's and the metadata's digests."""
    checksum = metadata.get(METADATA_KEY, {}).get("checksum", {})
    return f"{checksum.get('digest')}:{checksum.get('metadata_digest')}"


def check_dataset(dataset_id: str, root: str | os.PathLike | None = None, *, verify: bool = False) -> dict[str, Any]:
    """Validate version and checksum without loading the arrays; returns the metadata.

    The data file's sha256 is computed once and remembered with its stat fingerprint (`ma_offline_envs.data.verified`);
    it is computed again when the file changes, or always with `verify` (``ma-offline doctor --verify``).
    """
    metadata = read_metadata(dataset_id, root)
    ours = metadata.get(METADATA_KEY)
    rebuild = f"rebuild it with `ma-offline build {dataset_id} --force`"
    if not isinstance(ours, dict):
        raise DatasetError(
            f"{dataset_id} is a Minari dataset but not a multi-agent one made by ma_offline_envs (no {METADATA_KEY!r} metadata)"
        )
    if ours.get("format_version") != FORMAT_VERSION:
        raise DatasetVersionError(
            f"{dataset_id} has dataset format version {ours.get('format_version')!r} (written by ma_offline_envs "
            f"{ours.get('package_version', '?')}); this version reads format {FORMAT_VERSION}: {rebuild}"
        )
    missing = [key for key in REQUIRED_KEYS if key not in ours]
    if missing:
        raise DatasetCorruptedError(f"{dataset_id}: its {METADATA_KEY!r} metadata lacks {missing} (see datasets/README.md); {rebuild}")
    if metadata.get("minari_version") not in minari.supported_dataset_versions:
        raise DatasetVersionError(
            f"{dataset_id} was written by Minari {metadata.get('minari_version')!r}, "
            f"which Minari {minari.__version__} cannot read: {rebuild}"
        )
    if metadata.get("data_format", "hdf5") != "hdf5":
        raise DatasetCorruptedError(
            f"{dataset_id}: its data_format is {metadata.get('data_format')!r}; this package writes 'hdf5': {rebuild}"
        )
    data_file = dataset_dir(dataset_id, root) / "data" / DATA_FILE
    if not data_file.is_file():
        raise DatasetCorruptedError(f"{dataset_id}: {data_file} is missing; {rebuild}")
    checksum = ours.get("checksum", {})
    if not isinstance(checksum, dict):
        raise DatasetCorruptedError(f"{dataset_id}: its checksum is {type(checksum).__name__}, not the sha256 record; {rebuild}")
    if manifest_digest(metadata) != checksum.get("metadata_digest"):
        raise DatasetCorruptedError(
            f"{dataset_id}: metadata.json fails its sha256 manifest (spaces, episode counts, reference scores, default actions "
            f"or behavior labels were edited); {rebuild}"
        )
    folder, key = dataset_dir(dataset_id, root), verification_key(metadata)
    if verify or not verified.remembered(folder, data_file, key):  # hashed once, then again only when the file changes
        before = verified.fingerprint(data_file)
        if file_sha256(data_file) != checksum.get("digest"):
            verified.forget(folder, datasets_root(root))
            raise DatasetCorruptedError(f"{dataset_id}: {data_file} fails its sha256 checksum (truncated or modified); {rebuild}")
        verified.remember(folder, datasets_root(root), data_file, key, before)
    return metadata


def _check_actions(dataset_id: str, actions: dict[str, np.ndarray], action_spaces: dict[str, spaces.Space]) -> None:
    """Every stored action lies in its agent's space: learners index with discrete actions, and NaN poisons a critic."""
    for agent, values in actions.items():
        space = action_spaces[agent]
        if isinstance(space, spaces.Discrete):
            bad = (values < space.start) | (values >= space.start + space.n) if np.issubdtype(values.dtype, np.integer) else None
        elif isinstance(space, spaces.Box):
            shaped = values.reshape(len(values), -1)
            bad = ~((shaped >= space.low.reshape(-1)) & (shaped <= space.high.reshape(-1))).all(axis=1)  # NaN fails both tests
        else:
            continue
        if bad is None:
            raise DatasetCorruptedError(f"{dataset_id}: {agent}'s actions are {values.dtype}, not integers of {space}")
        if bad.any():
            rows = np.flatnonzero(bad)
            raise DatasetCorruptedError(
                f"{dataset_id}: {len(rows)} of {agent}'s actions lie outside its action space {space} "
                f"(first at transition {rows[0]}: {values[rows[0]]!r}); the dataset cannot be trained on"
            )


def _check_action_masks(
    dataset_id: str,
    actions: dict[str, np.ndarray],
    masks: dict[str, np.ndarray],
    action_spaces: dict[str, spaces.Space],
    starts: np.ndarray,
) -> None:
    """Every stored action is available by its stored mask (the Bellman max and BCQ's filter range over available actions)."""
    for agent, values in actions.items():
        space, mask = action_spaces[agent], masks[agent]
        if not isinstance(space, spaces.Discrete) or mask.ndim != 2 or mask.shape[1] != space.n:
            raise DatasetCorruptedError(
                f"{dataset_id}: {agent}'s action masks have shape {mask.shape[1:]} per step; its action space {space} needs ({space.n},)"
                if isinstance(space, spaces.Discrete)
                else f"{dataset_id}: {agent} has action masks but a {space} action space; masks are for Discrete spaces"
            )
        bad = ~mask[np.arange(len(values)), values - space.start]
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            episode = int(np.searchsorted(starts, row, side="right") - 1)
            raise DatasetCorruptedError(
                f"{dataset_id}: {agent}'s stored action {values[row].item()!r} at episode {episode}, step {row - starts[episode]} "
                f"is not available by its stored action mask ({int(bad.sum())} such actions in all); the dataset cannot be trained on"
            )


def read_dataset(dataset_id: str, root: str | os.PathLike | None = None) -> MultiAgentDataset:
    """Load a dataset written by `write_dataset`, after checking it.

    A verified, unchanged data file is decoded once: its flat arrays are kept beside it and opened memory-mapped
    (`ma_offline_envs.data.verified`), so opening it again takes milliseconds instead of seconds.
    """
    metadata = check_dataset(dataset_id, root)
    ours = metadata[METADATA_KEY]
    agents = list(ours["agents"])
    folder = dataset_dir(dataset_id, root)
    data_file, key = folder / "data" / DATA_FILE, verification_key(metadata)
    try:
        minari_dataset = minari.MinariDataset(folder / "data")
    except (OSError, KeyError, ValueError, AssertionError) as err:
        raise DatasetCorruptedError(f"{dataset_id}: cannot read the HDF5 data ({err})") from None
    obs_space = minari_dataset.observation_space
    act_space = minari_dataset.action_space
    kept = verified.cached_arrays(folder, data_file, key)
    if kept is None:
        arrays, seeds = _decode(dataset_id, minari_dataset, ours)
        verified.cache_arrays(folder, datasets_root(root), data_file, key, arrays, seeds)
    else:
        arrays, seeds = kept

    def per_agent(name: str) -> dict[str, np.ndarray] | None:
        return {a: arrays[f"{name}.{i}"] for i, a in enumerate(agents)} if f"{name}.0" in arrays else None

    actions = per_agent("actions")
    _check_actions(dataset_id, actions, {a: act_space[a] for a in agents})
    masks = per_agent("action_masks")
    if masks is not None:
        _check_action_masks(dataset_id, actions, masks, {a: act_space[a] for a in agents}, arrays["episode_starts"])
    return MultiAgentDataset(
        dataset_id=dataset_id,
        agents=agents,
        observation_spaces={a: obs_space[a] for a in agents},
        action_spaces={a: act_space[a] for a in agents},
        state_space=deserialize_space(ours["state_space"]),
        observations=per_agent("observations"),
        actions=actions,
        rewards=arrays["rewards"],  # as Minari stores them (float64); batches cast to float32 for torch
        next_observations=per_agent("next_observations"),
        terminations=arrays["terminations"],
        truncations=arrays["truncations"],
        states=arrays["states"],
        next_states=arrays["next_states"],
        episode_starts=arrays["episode_starts"],
        episode_seeds=[None if s is None else int(s) for s in seeds],
        episode_behavior={a: list(v) for a, v in ours["episode_behavior"].items()},
        metadata=metadata,
        action_masks=masks,
        next_action_masks=per_agent("next_action_masks"),
        agent_rewards=per_agent("agent_rewards"),
    )


def _decode(dataset_id: str, minari_dataset: minari.MinariDataset, ours: dict[str, Any]) -> tuple[dict[str, np.ndarray], list]:
    """The flat arrays of every episode (per-agent ones named ``name.<agent index>``) and the episode seeds."""
    agents = list(ours["agents"])
    try:
        storage = minari_dataset.storage
        indices = range(storage.total_episodes)
        raw = list(storage.get_episodes(indices))
        seeds = [m.get("seed") for m in storage.get_episode_metadata(indices)]
    except (OSError, KeyError, ValueError, AssertionError) as err:
        raise DatasetCorruptedError(f"{dataset_id}: cannot read the HDF5 data ({err})") from None
    if not raw:
        raise DatasetCorruptedError(f"{dataset_id} holds no episodes")

    def cat(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts) if parts else np.empty(0)

    states = [ep["infos"][ours["state_key"]] for ep in raw]
    lengths = [len(ep["rewards"]) for ep in raw]
    arrays = {
        "rewards": cat([ep["rewards"] for ep in raw]),
        "terminations": cat([ep["terminations"] for ep in raw]).astype(bool),
        "truncations": cat([ep["truncations"] for ep in raw]).astype(bool),
        "states": cat([s[:-1] for s in states]),
        "next_states": cat([s[1:] for s in states]),
        "episode_starts": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
    }
    for i, a in enumerate(agents):
        arrays[f"observations.{i}"] = cat([ep["observations"][a][:-1] for ep in raw])
        arrays[f"next_observations.{i}"] = cat([ep["observations"][a][1:] for ep in raw])
        arrays[f"actions.{i}"] = cat([ep["actions"][a] for ep in raw])
    if ours.get("action_mask_key") is not None:
        key = ours["action_mask_key"]
        try:
            stored = [{a: np.asarray(ep["infos"][key][a]) for a in agents} for ep in raw]
        except (KeyError, TypeError):
            raise DatasetCorruptedError(
                f"{dataset_id}: its metadata records action masks (infos[{key!r}]) but an episode lacks them; "
                f"rebuild it with `ma-offline build {dataset_id} --force`"
            ) from None
        short = [i for i, (m, n) in enumerate(zip(stored, lengths, strict=True)) if any(len(v) != n + 1 for v in m.values())]
        if short:
            raise DatasetCorruptedError(f"{dataset_id}: episode {short[0]}'s action masks do not have one row per observation")
        for i, a in enumerate(agents):
            arrays[f"action_masks.{i}"] = cat([m[a][:-1] for m in stored]).astype(bool)
            arrays[f"next_action_masks.{i}"] = cat([m[a][1:] for m in stored]).astype(bool)
    if ours.get("agent_rewards_key") is not None:
        try:
            for i, a in enumerate(agents):
                arrays[f"agent_rewards.{i}"] = cat([np.asarray(ep["infos"][ours["agent_rewards_key"]][a])[1:] for ep in raw])
        except (KeyError, TypeError):
            raise DatasetCorruptedError(f"{dataset_id}: its metadata records each agent's rewards but an episode lacks them") from None
    return arrays, seeds
