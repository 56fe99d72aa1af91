"""Datasets by ID: `load_dataset`, `build_dataset`, `delete_dataset` (`list_datasets` is in `listing`)."""

from __future__ import annotations

import difflib
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

from ma_offline_envs.data import storage
from ma_offline_envs.data.dataset import MultiAgentDataset
from ma_offline_envs.data.errors import DatasetCorruptedError, StaleDatasetError, UnknownDatasetError
from ma_offline_envs.data.layout import local_dataset_ids
from ma_offline_envs.data.locks import hold_lock
from ma_offline_envs.data.recipes import DATASETS, Recipe, resolve

PathLike = str | os.PathLike


def unknown(dataset_id: str, root: PathLike | None = None) -> UnknownDatasetError:
    """The error for an unknown ID, suggesting close IDs of the same namespace first (a typo rarely changes the task)."""
    candidates = sorted((set(DATASETS) | set(local_dataset_ids(root))) - {dataset_id})  # never "X? Did you mean X?"
    namespace = dataset_id.rpartition("/")[0]
    same_namespace = [c for c in candidates if c.rpartition("/")[0] == namespace]
    close = difflib.get_close_matches(dataset_id, same_namespace, n=3, cutoff=0.6) or difflib.get_close_matches(
        dataset_id, candidates, n=3, cutoff=0.6
    )
    if close:  # the likely fix; the whole catalogue (46 IDs) would bury it
        return UnknownDatasetError(f"unknown dataset {dataset_id!r}. Did you mean {', '.join(map(repr, close))}? (all: `ma-offline list`)")
    return UnknownDatasetError(f"unknown dataset {dataset_id!r}. Known datasets: {', '.join(DATASETS)} (`ma-offline list`).")


def _rich_progress(total: int, label: str, *, transient: bool = False) -> tuple[Callable[[], None], Callable[[], None]]:
    """(advance, close) of a rich progress bar on stderr; a `transient` one is erased when closed."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=transient,
    )
    bar.start()
    task = bar.add_task(label, total=total)
    return (lambda: bar.advance(task)), bar.stop


def _target(dataset_id: str, seed: int | None) -> tuple[Recipe | None, int | None, str]:
    """(recipe, seed, stored ID) for an ID and an optional seed variant."""
    resolved = resolve(dataset_id)
    if resolved is None:
        if seed is not None:
            raise ValueError(f"seed= needs a known recipe ID; {dataset_id!r} is not one")
        return None, None, dataset_id
    recipe, id_seed = resolved
    if seed is not None and dataset_id != recipe.dataset_id and seed != id_seed:
        raise ValueError(f"{dataset_id!r} already names seed {id_seed}, but seed={seed} was given")
    seed = id_seed if seed is None else seed
    return recipe, seed, recipe.variant_id(seed)


def build_dataset(
    dataset_id: str,
    *,
    seed: int | None = None,
    root: PathLike | None = None,
    force: bool = False,
    progress: bool = True,
) -> Path:
    """Build a known dataset from its recipe and store it; returns its folder.

    A dataset already on disk is kept unless `force`. `seed` builds the
    recipe's variant for that seed (stored as ``<name>-seed<k>-vN``).
    """
    recipe, seed, target_id = _target(dataset_id, seed)
    if recipe is None and storage.is_local(dataset_id, root):
        raise UnknownDatasetError(
            f"{dataset_id} is a dataset of your own, not one of a recipe: `build` makes recipes' datasets; "
            "record it again with `ma-offline create ... --force`"
        )
    if recipe is None:
        raise unknown(dataset_id, root)
    if storage.is_local(target_id, root) and not force:
        return storage.dataset_dir(target_id, root)
    storage.ensure_writable(root)  # before the recipe runs (minutes for MuJoCo), not after
    with hold_lock(storage.build_lock(target_id, root)):  # one builder per dataset; the others wait, then find it built
        if storage.is_local(target_id, root) and not force:
            return storage.dataset_dir(target_id, root)
        if storage.dataset_dir(target_id, root).exists() and not force:
            raise _half_present(target_id, root)
        return _build(recipe, seed, target_id, root, force, progress)


def _build(recipe: Recipe, seed: int | None, target_id: str, root: PathLike | None, force: bool, progress: bool) -> Path:
    from ma_offline_envs.envs import default_action  # imports PettingZoo's wrappers, which a build needs and a load does not

    count = recipe.episodes
    input_files = recipe.input_files()  # hashed before the build reads them
    label = f"building {target_id}" + (" (environment steps)" if recipe.progress_steps else "")
    bar = _rich_progress(recipe.progress_steps or count, label) if progress else None
    advance, close = bar or (lambda: None, lambda: None)
    try:
        data = recipe.build(seed, count, advance)
    finally:
        close()
    if recipe.env_id is not None:
        parallel = gym.make(recipe.env_id).unwrapped.parallel_env
        spaces_kwargs = {}
    else:  # no Gymnasium joint view (SMAX): the spaces come from the PettingZoo environment itself
        from ma_offline_envs.envs import make_parallel_env

        parallel = make_parallel_env(recipe.pettingzoo_env_id, **recipe.env_kwargs)
        agents = list(parallel.possible_agents)
        spaces_kwargs = {
            "observation_space": gym.spaces.Dict({a: parallel.observation_space(a) for a in agents}),
            "action_space": gym.spaces.Dict({a: parallel.action_space(a) for a in agents}),
        }
    defaults = {a: np.asarray(default_action(parallel, a)).tolist() for a in parallel.possible_agents}
    return storage.write_dataset(
        target_id,
        data,
        env_id=recipe.env_id,
        pettingzoo_env_id=recipe.pettingzoo_env_id,
        algorithm_name=recipe.algorithm_name,
        description=recipe.description,
        state_space=parallel.state_space,
        default_actions=defaults,
        recipe={
            "id": recipe.dataset_id,
            "seed": seed,
            "episodes": len(data),
            "params": recipe.params,
            "input_files": input_files,
            **({"build_notes": data.notes} if getattr(data, "notes", None) else {}),
        },
        env_kwargs=recipe.env_kwargs,
        root=root,
        overwrite=force,
        **spaces_kwargs,
        **_split_references(recipe),
    )


def _split_references(recipe: Recipe) -> dict:
    scores = dict(recipe.reference_scores())
    return {"ref_min_score": scores.pop("ref_min_score"), "ref_max_score": scores.pop("ref_max_score"), "reference_scores": scores}


def load_dataset(
    dataset_id: str,
    *,
    seed: int | None = None,
    root: PathLike | None = None,
    build: bool = True,
    progress: bool = True,
) -> MultiAgentDataset:
    """The dataset `dataset_id`, built from its recipe first if it is not on disk.

    Args:
        dataset_id: a known ID (`list_datasets()`), a seed variant of one, or a
            local multi-agent Minari dataset.
        seed: build or load the recipe's variant for this seed instead.
        root: Minari's datasets folder (default: ``$MINARI_DATASETS_PATH``).
        build: build a missing known dataset (else raise `UnknownDatasetError`).
        progress: show a progress bar while building.
    """
    recipe, seed, target_id = _target(dataset_id, seed)
    if storage.is_local(target_id, root):
        if recipe is not None:
            check_input_files(target_id, recipe, storage.read_metadata(target_id, root))
        return storage.read_dataset(target_id, root)
    if storage.dataset_dir(target_id, root).exists():
        raise _half_present(target_id, root)
    if recipe is None or not build:
        raise unknown(target_id, root)
    build_dataset(target_id, root=root, progress=progress)
    return storage.read_dataset(target_id, root)


def check_input_files(dataset_id: str, recipe: Recipe, metadata: dict) -> None:
    """Refuse a local copy of a known dataset that was not built from the files its recipe reads now.

    The recipe records the sha256 of every file it reads (the behavior
    policies); a copy built from other policies (an older release, an edited
    file) would otherwise load silently under the same ID.
    """
    made = metadata.get(storage.METADATA_KEY, {}).get("recipe", {})
    rebuild = f"rebuild it with `ma-offline build {dataset_id} --force`"
    params = made.get("params") if isinstance(made, dict) else None
    if not isinstance(made, dict) or made.get("id") != recipe.dataset_id or (isinstance(params, dict) and "created_by" in params):
        raise StaleDatasetError(
            f"{dataset_id} has the ID of a dataset of the recipe {recipe.dataset_id} but was not built by it "
            f"(recorded by `ma-offline create`, or edited); {rebuild}"
        )
    recorded = made.get("input_files", {})
    current = recipe.input_files()
    if recorded == current:
        return
    differing = sorted(path for path in set(recorded) | set(current) if recorded.get(path) != current.get(path))
    details = "; ".join(
        f"{path}: built from {_short(recorded.get(path, 'no record'))}, shipped {_short(current.get(path, 'none'))}" for path in differing
    )
    raise StaleDatasetError(
        f"{dataset_id} is stale: it was built from other behavior policies than the shipped ones ({details}); {rebuild}"
    )


def _short(digest: str) -> str:
    return digest[:12]


def _half_present(dataset_id: str, root: PathLike | None) -> DatasetCorruptedError:
    """A dataset folder without its metadata: neither loadable nor to be overwritten silently."""
    path = storage.dataset_dir(dataset_id, root)
    return DatasetCorruptedError(
        f"{dataset_id}: {path} exists but {path / 'data' / 'metadata.json'} is missing; "
        f"rebuild it with `ma-offline build {dataset_id} --force` (or delete it with `ma-offline delete {dataset_id}`)"
    )


def delete_dataset(dataset_id: str, root: PathLike | None = None) -> None:
    """Remove a local dataset (it is rebuilt on the next load of a known ID).

    Only a real folder inside the datasets root, with no symbolic link on the
    way to it, is removed (`storage.inside_root`).
    """
    path = storage.dataset_dir(dataset_id, root)
    if not (path / "data").is_dir():
        raise unknown(dataset_id, root)
    shutil.rmtree(storage.inside_root(path, storage.datasets_root(root)))
