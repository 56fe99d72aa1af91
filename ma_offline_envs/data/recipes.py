"""The known datasets and the recipes that build them.

A recipe turns (seed, episode count) into episodes, deterministically: the same
ID, version and seed always give the same bytes. `DATASETS` maps each known
ID to its recipe; the canonical seed builds the ID itself, other seeds build
``<namespace>/<name>-seed<k>-v<N>`` variants (for studies over dataset seeds).
"""

from __future__ import annotations

import functools
import itertools
import re
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ma_offline_envs.behavior import ACTION_NOISE_STD, LEVELS, POLICY_DIR, RANDOM, policy_card, policy_name, shipped_card

if TYPE_CHECKING:
    import numpy as np

    from ma_offline_envs.data.dataset import Episode

# What the builds run on is imported in them, not here: `ma-offline list` reads `DATASETS` without numpy, Gymnasium or
# PettingZoo (benchmarks/start_and_open.py).


Progress = Callable[[], None]


@dataclass(frozen=True)
class Recipe:
    """How a dataset ID is made."""

    dataset_id: str
    description: str
    env_id: str | None  # the Gymnasium joint-MDP ID stored in Minari's env_spec; None where there is none (SMAX)
    pettingzoo_env_id: str  # the same environment in PettingZoo's registry
    algorithm_name: str
    episodes: int | None  # None: as many as the recipe makes (medium-replay: the episodes of a SAC run)
    build: Callable[[int, int, Progress], list[Episode]]  # (seed, episodes, progress) -> episodes
    reference_scores: Callable[[], dict[str, float]]  # ref_min_score, ref_max_score, ...
    canonical_seed: int = 0
    params: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # recorded: `make_env()` rebuilds the environment with them
    # The files the build reads (behavior policies), as {path relative to the package's parent: sha256 now}.
    # Recorded in the metadata; a local copy whose record differs from the shipped files is stale.
    input_files: Callable[[], dict[str, str]] = dict
    progress_steps: int | None = None  # the progress bar counts this many environment steps instead of episodes

    def variant_id(self, seed: int | None) -> str:
        """The ID that stores this recipe's dataset for `seed`."""
        if seed is None or seed == self.canonical_seed:
            return self.dataset_id
        if not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        stem, version = self.dataset_id.rsplit("-v", 1)
        return f"{stem}-seed{seed}-v{version}"


VARIANT = re.compile(r"^(?P<stem>.+)-seed(?P<seed>\d+)-v(?P<version>\d+)$")


def resolve(dataset_id: str) -> tuple[Recipe, int] | None:
    """(recipe, seed) for a known ID or a seed variant of one; None otherwise."""
    if dataset_id in DATASETS:
        recipe = DATASETS[dataset_id]
        return recipe, recipe.canonical_seed
    match = VARIANT.match(dataset_id)
    if match:
        base = f"{match['stem']}-v{match['version']}"
        if base in DATASETS:
            return DATASETS[base], int(match["seed"])
    return None


# --- grid world ------------------------------------------------------------
def _uniform_random(env) -> Callable[[dict, np.random.Generator], dict]:
    agents = list(env.possible_agents)
    sizes = [env.action_space(a).n for a in agents]

    def act(_obs: dict, rng: np.random.Generator) -> dict:
        return {a: int(rng.integers(n)) for a, n in zip(agents, sizes, strict=True)}

    return act


# The paper's grid, spelled out so that every dataset says which grid it was recorded on.
CLIFF_NAV_ENV = {"width": 6, "height": 4, "start": [0, 0], "goal": [5, 3], "max_cycles": 30}


def _cliff_nav_random(seed: int, episodes: int, progress: Progress) -> list[Episode]:
    from ma_offline_envs.cliff_nav import parallel_env
    from ma_offline_envs.data.collect import collect, episode_seeds

    env = parallel_env(**CLIFF_NAV_ENV)
    labels = {a: "uniform-random" for a in env.possible_agents}
    policy = _uniform_random(env)
    return collect(env, ((labels, policy) for _ in range(episodes)), episode_seeds(seed, episodes), progress)


def cliff_nav_optimal_return(**env_kwargs: Any) -> float:
    """The best achievable return, by breadth-first search over the deterministic grid."""
    from ma_offline_envs.cliff_nav import parallel_env
    from ma_offline_envs.cliff_nav.cliff_nav import GOAL_REWARD, STEP_REWARD

    env = parallel_env(**env_kwargs)
    frontier, seen = deque([(env.start, 0)]), {env.start}
    while frontier:
        (x, y), steps = frontier.popleft()
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                nxt = (x + dx, y + dy)
                if not (0 <= nxt[0] < env.width and 0 <= nxt[1] < env.height) or nxt in seen:
                    continue
                if nxt == env.goal:
                    if steps + 1 > env.max_cycles:
                        raise ValueError("the goal cannot be reached within max_cycles")
                    return steps * STEP_REWARD + GOAL_REWARD
                seen.add(nxt)
                frontier.append((nxt, steps + 1))
    raise ValueError("the goal cannot be reached within max_cycles")


def _cliff_nav_references() -> dict[str, float]:
    """Random: the mean return of the uniform policy over 1000 fixed-seed episodes."""
    import numpy as np

    random_episodes = _cliff_nav_random(seed=2**31 - 1, episodes=1000, progress=lambda: None)
    return {
        "ref_min_score": float(np.mean([ep.episode_return for ep in random_episodes])),
        "ref_max_score": cliff_nav_optimal_return(**CLIFF_NAV_ENV),
    }


DATASETS: dict[str, Recipe] = {}


def _add(recipe: Recipe) -> None:
    DATASETS[recipe.dataset_id] = recipe


_add(
    Recipe(
        dataset_id="cliffnav/random-v0",
        description=(
            "Grid-world cliff navigation (6 x 4, the paper's Fig. 1): 100 episodes in which both agents act "
            "uniformly at random. Few of them reach the goal; which ones depends on the seed."
        ),
        env_id="ma_offline_envs/CliffNav-v0",
        pettingzoo_env_id="ma_offline_envs/cliff_nav-v0",
        algorithm_name="uniform-random",
        episodes=100,
        build=_cliff_nav_random,
        reference_scores=_cliff_nav_references,
        env_kwargs=CLIFF_NAV_ENV,
    )
)
_add(
    Recipe(
        dataset_id="cliffnav/random-1000-v0",
        description=(
            "Grid-world cliff navigation (6 x 4): 1000 episodes of uniformly random behavior, a larger dataset "
            "whose goal coverage no longer hinges on the seed (the paper's setting is cliffnav/random-v0)."
        ),
        env_id="ma_offline_envs/CliffNav-v0",
        pettingzoo_env_id="ma_offline_envs/cliff_nav-v0",
        algorithm_name="uniform-random",
        episodes=1000,
        build=_cliff_nav_random,
        reference_scores=_cliff_nav_references,
        env_kwargs=CLIFF_NAV_ENV,
    )
)


# --- multi-agent MuJoCo ----------------------------------------------------
# Our task name -> (scenario, partition) of the paper's datasets.
MAMUJOCO_TASKS = {"halfcheetah": ("HalfCheetah", "2x3"), "hopper": ("Hopper", "3x1"), "walker2d": ("Walker2d", "2x3")}
# The partitions the later offline MARL papers report on (OMAR, MADiff, OG-MARL), with the same single-agent policies.
MORE_PARTITIONS = {"halfcheetah": ("6x1",), "ant": ("2x4", "4x2")}
SCENARIOS = {"halfcheetah": "HalfCheetah", "hopper": "Hopper", "walker2d": "Walker2d", "ant": "Ant"}
# D4RL's v2 reference returns (random, expert); our tasks are Gymnasium v5, so ours are the datasets' ref_min/ref_max_score.
D4RL_V2_SCORES = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
    "ant": (-325.6, 3879.7),
}
MAMUJOCO_EPISODES = 1000
MAMUJOCO_MAX_STEPS = 1000
MAMUJOCO_KINDS = ("medium-expert", "medium", "expert", "random")
MEDIUM_REPLAY = "medium-replay"


def balanced_assignments(agents: list[str], levels: tuple[str, ...], count: int, rng: np.random.Generator) -> list[dict[str, str]]:
    """`count` per-agent level assignments, every one of the len(levels) ** N equally often.

    Episodes come in blocks that hold each assignment once, in a shuffled
    order, so counts differ by at most one at any episode count (exactly
    equal when `count` is a multiple of the number of assignments).
    """
    combos = list(itertools.product(levels, repeat=len(agents)))
    order: list[tuple[str, ...]] = []
    while len(order) < count:
        order += [combos[i] for i in rng.permutation(len(combos))]
    return [dict(zip(agents, combo, strict=True)) for combo in order[:count]]


def mamujoco_episodes(
    task: str,
    kind: str,
    seed: int,
    episodes: int,
    progress: Progress = lambda: None,
    *,
    partition: str | None = None,
    policies: dict[str, str] | None = None,
    max_steps: int = MAMUJOCO_MAX_STEPS,
    slots: int | None = None,
) -> list[Episode]:
    """The episodes of ``mamujoco/<task>-<partition>/<kind>-vN`` (smaller `max_steps` for tests).

    `kind` is ``medium-expert`` (each episode draws every agent's level
    independently, balanced over the assignments), ``medium`` or ``expert``
    (one policy makes the whole joint action) or ``random`` (uniform actions).
    `partition` defaults to the paper's (`MAMUJOCO_TASKS`); `policies` names
    the shipped policy file of a level where a later version uses another.
    """
    import numpy as np

    from ma_offline_envs.data.collect import episode_seeds
    from ma_offline_envs.data.lockstep import SLOTS, rollout_mamujoco
    from ma_offline_envs.mamujoco import action_indices  # imports gymnasium-robotics: not at package import

    if task not in SCENARIOS:
        raise ValueError(f"unknown task {task!r}; tasks are {list(SCENARIOS)}")
    scenario = SCENARIOS[task]
    partition = partition or MAMUJOCO_TASKS[task][1]
    agents = list(action_indices(scenario, partition))
    if kind == "medium-expert":
        schedule = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))  # independent of the episode seeds
        behaviors = balanced_assignments(agents, LEVELS, episodes, schedule)
    elif kind in (*LEVELS, "random"):
        behaviors = [dict.fromkeys(agents, RANDOM if kind == "random" else kind)] * episodes
    else:
        raise ValueError(f"unknown dataset kind {kind!r}; kinds are {list(MAMUJOCO_KINDS)}")
    seeds = episode_seeds(seed, episodes)
    return rollout_mamujoco(
        scenario, partition, behaviors, seeds, max_steps=max_steps, slots=slots or SLOTS, progress=progress, policies=policies
    )


def _mamujoco_references(task: str, expert: str) -> Callable[[], dict[str, float]]:
    """Ours from the shipped cards: uniform actions' and the expert behavior policy's mean returns; D4RL's v2 for comparison."""

    def references() -> dict[str, float]:
        d4rl_random, d4rl_expert = D4RL_V2_SCORES[task]
        return {
            "ref_min_score": float(policy_card(task, RANDOM)["evaluation"]["behavior"]["return_mean"]),
            "ref_max_score": float(shipped_card(expert)["evaluation"]["behavior"]["return_mean"]),
            "d4rl_v2_random_score": d4rl_random,
            "d4rl_v2_expert_score": d4rl_expert,
        }

    return references


def _mamujoco_description(scenario: str, partition: str, kind: str) -> str:
    head = f"Multi-agent MuJoCo {scenario} {partition}: {MAMUJOCO_EPISODES} episodes of up to {MAMUJOCO_MAX_STEPS} steps"
    policy = f"SAC policy of the single-agent task acting on the global state, plus Gaussian action noise (std {ACTION_NOISE_STD}, clipped)"
    if kind == "medium-expert":
        return (
            f"{head} from uncoordinated behavior (the paper's datasets): each episode assigns every agent medium or expert "
            f"independently, all assignments equally often; an agent's joints take its level's {policy}."
        )
    if kind == "random":
        return f"{head} of uniformly random actions."
    return f"{head} from coordinated {kind} behavior: the whole joint action comes from the {kind} {policy}, split among the agents."


def _policy_files(stems: list[str]) -> Callable[[], dict[str, str]]:
    """sha256 of the shipped policy files a dataset is made from, read when called (at build and at load)."""

    def files() -> dict[str, str]:
        from ma_offline_envs.data.storage import file_sha256

        paths = [POLICY_DIR / f"{stem}.safetensors" for stem in stems]
        return {f"ma_offline_envs/policies/{path.name}": file_sha256(path) for path in paths}

    return files


def _add_mamujoco(task: str, partition: str, kind: str, version: int = 0, policies: dict[str, str] | None = None) -> None:
    """Register ``mamujoco/<task>-<partition>/<kind>-v<version>``; `policies` overrides a level's policy file stem."""
    scenario = SCENARIOS[task]
    stems = {level: policy_name(task, level) for level in LEVELS} | (policies or {})
    levels = {"medium-expert": list(LEVELS), "random": []}.get(kind, [kind])
    algorithm = {"random": RANDOM, "medium-expert": "sbx SAC (medium or expert per agent)"}.get(kind, f"sbx SAC ({kind})")
    _add(
        Recipe(
            dataset_id=f"mamujoco/{task}-{partition}/{kind}-v{version}",
            description=_mamujoco_description(scenario, partition, kind),
            env_id=f"ma_offline_envs/{scenario}-{partition}-Joint-v0",
            pettingzoo_env_id=f"ma_offline_envs/{scenario}-{partition}-v0",
            algorithm_name=algorithm,
            episodes=MAMUJOCO_EPISODES,
            build=functools.partial(
                mamujoco_episodes, task, kind, partition=partition, policies={level: stems[level] for level in levels} or None
            ),
            reference_scores=_mamujoco_references(task, stems["expert"]),
            params={
                "scenario": scenario,
                "partition": partition,
                "max_steps": MAMUJOCO_MAX_STEPS,
                "behavior_policies": {level: f"ma_offline_envs/policies/{stems[level]}.safetensors" for level in levels},
                "action_noise_std": 0.0 if kind == "random" else ACTION_NOISE_STD,
                "assignment": "balanced over all per-agent assignments, shuffled in blocks" if kind == "medium-expert" else "coordinated",
            },
            env_kwargs={"max_cycles": MAMUJOCO_MAX_STEPS},
            input_files=_policy_files([stems[level] for level in levels]),
        )
    )


def medium_replay_episodes(
    task: str, seed: int, episodes: int | None, progress: Progress = lambda: None, *, partition: str, medium: str
) -> list[Episode]:
    """The episodes of ``mamujoco/<task>-<partition>/medium-replay-vN``: the replay of the SAC run behind `medium`.

    Reruns that run (`sac_replay`), so it takes minutes to an hour and needs the
    ``train`` extra; `episodes` is ignored (the run decides how many there are).
    The notes say whether the rerun reproduced the shipped medium actor.
    """
    from ma_offline_envs.data.dataset import NotedEpisodes
    from ma_offline_envs.data.sac_replay import RERUN, SAC_LEARNING_STARTS, medium_replay_stream, partition_episodes

    card = shipped_card(medium)
    config = card["training_config"]
    if seed != 0:
        raise ValueError(
            f"medium-replay is the replay of the one SAC run (seed {config['seed']}) that made {medium}; it has no seed variants"
        )
    if config.get("algo") != "sbx.SAC" or config.get("learning_starts") != SAC_LEARNING_STARTS:
        raise ValueError(f"{medium} was not trained with this recipe's SAC settings ({config}); its run cannot be rerun here")
    stream, rerun_sha256, recorded_by = medium_replay_stream(
        card["task"], int(card["training_steps"]), int(config["seed"]), card["sha256"], progress
    )
    rerun = {"actor_sha256": rerun_sha256, "reproduces_shipped_medium": rerun_sha256 == card["sha256"]}
    if recorded_by != RERUN:  # older builds' notes have no such key: a rerun's notes keep their bytes
        rerun["recorded_by"] = recorded_by
    return NotedEpisodes(partition_episodes(SCENARIOS[task], partition, stream, MAMUJOCO_MAX_STEPS), {"sac_rerun": rerun})


def _add_medium_replay(task: str, partition: str, version: int = 0, medium: str | None = None, expert: str | None = None) -> None:
    """Register ``mamujoco/<task>-<partition>/medium-replay-v<version>``, the replay behind the `medium` policy file."""
    scenario = SCENARIOS[task]
    medium = medium or policy_name(task, "medium")
    expert = expert or policy_name(task, "expert")
    steps = int(shipped_card(medium)["training_steps"])
    _add(
        Recipe(
            dataset_id=f"mamujoco/{task}-{partition}/{MEDIUM_REPLAY}-v{version}",
            description=(
                f"Multi-agent MuJoCo {scenario} {partition}: every transition the SAC run that made the medium behavior "
                f"policy had collected by its step {steps:,} (its replay buffer, D4RL's medium-replay), split into "
                "episodes and observed by the partition's agents. Rebuilt by rerunning that run, checked against the "
                "shipped medium policy's sha256."
            ),
            env_id=f"ma_offline_envs/{scenario}-{partition}-Joint-v0",
            pettingzoo_env_id=f"ma_offline_envs/{scenario}-{partition}-v0",
            algorithm_name="sbx SAC (its replay buffer up to the medium checkpoint)",
            episodes=None,
            build=functools.partial(medium_replay_episodes, task, partition=partition, medium=medium),
            reference_scores=_mamujoco_references(task, expert),
            params={
                "scenario": scenario,
                "partition": partition,
                "max_steps": MAMUJOCO_MAX_STEPS,
                "behavior_policies": {"medium": f"ma_offline_envs/policies/{medium}.safetensors"},
                "sac_steps": steps,
                "transitions": steps - 1,
                "assignment": "one single-agent SAC policy, changing as it learned (the first 10,000 steps uniformly random)",
            },
            env_kwargs={"max_cycles": MAMUJOCO_MAX_STEPS},
            input_files=_policy_files([medium]),
            progress_steps=steps,
        )
    )


for _task, (_, _partition) in MAMUJOCO_TASKS.items():
    for _kind in MAMUJOCO_KINDS:
        _add_mamujoco(_task, _partition, _kind)
    _add_medium_replay(_task, _partition)


def policies_shipped(task: str) -> bool:
    """Whether the task's behavior policies ship with this package (its datasets are known IDs only then)."""
    return (POLICY_DIR / f"{policy_name(task, 'expert')}.json").is_file()


def evaluation_partition(task: str) -> str:
    """The partition a task's behavior policies are evaluated on for their cards: the paper's, else the first other one."""
    return MAMUJOCO_TASKS[task][1] if task in MAMUJOCO_TASKS else MORE_PARTITIONS[task][0]


for _task, _partitions in MORE_PARTITIONS.items():
    if not policies_shipped(_task):
        continue
    for _partition in _partitions:
        for _kind in MAMUJOCO_KINDS:
            _add_mamujoco(_task, _partition, _kind)
        _add_medium_replay(_task, _partition)


# Revised behavior policies (`select_policies.py --revision`): task -> (dataset version, {level: policy file stem}).
# A revision gets a new version of every dataset of the task; its IDs are known once its files ship.
# Hopper r1: the seed-0 expert lost 30% of its return to the behavior noise (2330 -> 1649) while the medium lost 6%,
# so hopper-3x1/*-v0's behavior policies are 0.67 apart, not the 0.3 to 0.5 of the other tasks.
POLICY_REVISIONS = {"hopper": (1, {"medium": "hopper-medium-r1", "expert": "hopper-expert-r1"})}


def revision_shipped(task: str) -> bool:
    """Whether every policy file of the task's revision ships with this package."""
    _, stems = POLICY_REVISIONS[task]
    return all((POLICY_DIR / f"{stem}.json").is_file() for stem in stems.values())


for _task, (_version, _stems) in POLICY_REVISIONS.items():
    if not revision_shipped(_task):
        continue
    for _partition in (MAMUJOCO_TASKS[_task][1], *MORE_PARTITIONS.get(_task, ())):
        for _kind in MAMUJOCO_KINDS:
            _add_mamujoco(_task, _partition, _kind, _version, _stems)
        _add_medium_replay(_task, _partition, _version, _stems["medium"], _stems["expert"])


# --- SMAX (the optional extra `smax`) ---------------------------------------
# Maps whose IPPO behavior policies are trained by datasets/behavior/train_ippo_smax.py; a map's datasets are known IDs
# only once its policies ship (`smax_policies_shipped`). Each map has two behavior levels, lower then upper. "expert"
# names only a policy that wins at least half of its evaluation games (datasets/behavior/select_smax_policies.py); no
# run on 10m_vs_11m got there (datasets/README.md), so its levels are "poor" (OG-MARL's name) and "medium".
SMAX_LEVELS = {"3s_vs_3z": ("medium", "expert"), "2s3z": ("medium", "expert"), "10m_vs_11m": ("poor", "medium")}
SMAX_DATASET_MAPS = tuple(SMAX_LEVELS)
SMAX_EPISODES = 3000
SMAX_MAX_CYCLES = 100  # the environment's default step limit, recorded in every dataset's env_kwargs


def smax_levels(map_name: str) -> tuple[str, str]:
    """The map's (lower, upper) behavior levels, e.g. ``("medium", "expert")``."""
    if map_name not in SMAX_LEVELS:
        raise ValueError(f"no SMAX datasets for map {map_name!r}; maps with datasets are {list(SMAX_LEVELS)}")
    return SMAX_LEVELS[map_name]


def smax_kinds(map_name: str) -> tuple[str, str, str]:
    """The map's dataset kinds: the uncoordinated mixture (``medium-expert``) and one per level."""
    lower, upper = smax_levels(map_name)
    return f"{lower}-{upper}", lower, upper


def smax_kind_levels(map_name: str, kind: str) -> list[str]:
    """The behavior levels a dataset kind draws from: both for the mixture, one otherwise; an error for an unknown kind."""
    mixture, lower, upper = smax_kinds(map_name)
    if kind not in (mixture, lower, upper):
        raise ValueError(f"unknown SMAX dataset kind {kind!r} for {map_name}; kinds are {[mixture, lower, upper]}")
    return [lower, upper] if kind == mixture else [kind]


def smax_policy_name(map_name: str, level: str) -> str:
    """The shipped files' stem, e.g. ``smax-3s_vs_3z-expert``; `RANDOM` names the card of uniform available actions."""
    if level not in (*smax_levels(map_name), RANDOM):
        raise ValueError(f"unknown behavior level {level!r} for {map_name}; levels are {[*smax_levels(map_name), RANDOM]}")
    return f"smax-{map_name}-{'random' if level == RANDOM else level}"


def smax_policies_shipped(map_name: str) -> bool:
    """Whether both of the map's policies ship with this package (its datasets are known IDs only then)."""
    return all((POLICY_DIR / f"{smax_policy_name(map_name, level)}.json").is_file() for level in smax_levels(map_name))


def smax_episodes(
    map_name: str,
    kind: str,
    seed: int,
    episodes: int,
    progress: Progress = lambda: None,
    *,
    policy_files: dict[str, str] | None = None,
    max_cycles: int = SMAX_MAX_CYCLES,
) -> list[Episode]:
    """The episodes of ``smax/<map>-<kind>-vN``, recorded through the PettingZoo environment (jaxmarl for the env only).

    The mixture (``medium-expert``, or the map's `smax_kinds`) draws every
    ally's level per episode, independently and balanced over all 2^N
    assignments (`balanced_assignments`); a level's name gives every ally that level. An ally samples its level's IPPO
    actor over its available actions, run in numpy on its observation, with the
    episode's generator (seeded by the episode's seed). `policy_files` maps a
    level to its actor file (default: the shipped ones).
    """
    import numpy as np

    from ma_offline_envs.data.collect import collect, episode_seeds
    from ma_offline_envs.smax import parallel_env
    from ma_offline_envs.smax.policy import load_smax_policy

    env = parallel_env(map_name, max_cycles=max_cycles)
    agents = list(env.possible_agents)
    levels = smax_kind_levels(map_name, kind)
    if len(levels) > 1:
        schedule = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))  # independent of the episode seeds
        behaviors = balanced_assignments(agents, levels, episodes, schedule)
    else:
        behaviors = [dict.fromkeys(agents, kind)] * episodes
    files = policy_files or {level: str(POLICY_DIR / f"{smax_policy_name(map_name, level)}.safetensors") for level in levels}
    actors = {level: load_smax_policy(files[level]) for level in {level for b in behaviors for level in b.values()}}

    def joint_policy(labels: dict[str, str]) -> Callable[[dict, np.random.Generator], dict]:
        groups = {level: np.array([i for i, a in enumerate(agents) if labels[a] == level]) for level in set(labels.values())}

        def act(observations: dict, rng: np.random.Generator) -> dict:
            uniforms = rng.random(len(agents))  # one draw per ally and step, whatever the assignment
            obs = np.stack([observations[a] for a in agents])
            masks = np.stack([env.action_mask(a) for a in agents])
            actions = np.empty(len(agents), dtype=np.int64)
            for level, index in groups.items():
                actions[index] = actors[level].act(obs[index], index, masks[index], uniforms[index])
            return {a: int(actions[i]) for i, a in enumerate(agents)}

        return act

    return collect(env, ((b, joint_policy(b)) for b in behaviors), episode_seeds(seed, episodes), progress)


def _smax_references(map_name: str) -> dict[str, float]:
    """Ours from the shipped cards: uniform available actions' and the upper behavior level's mean returns and win rates.

    The upper level's win rate is keyed by its name (``expert_win_rate``, or ``medium_win_rate`` where the map has no expert).
    """
    upper = smax_levels(map_name)[1]
    random_card, upper_card = (shipped_card(smax_policy_name(map_name, level)) for level in (RANDOM, upper))
    return {
        "ref_min_score": float(random_card["evaluation"]["return_mean"]),
        "ref_max_score": float(upper_card["evaluation"]["return_mean"]),
        "random_win_rate": float(random_card["evaluation"]["win_rate"]),
        f"{upper}_win_rate": float(upper_card["evaluation"]["win_rate"]),
    }


def smax_recipe(
    map_name: str, kind: str, version: int = 0, *, policy_files: dict[str, str] | None = None, max_cycles: int = SMAX_MAX_CYCLES
) -> Recipe:
    """The recipe of ``smax/<map>-<kind>-v<version>`` (`policy_files` and `max_cycles` other than the shipped ones: for tests)."""
    levels = smax_kind_levels(map_name, kind)
    mixture, lower, upper = smax_kinds(map_name)
    stems = {level: smax_policy_name(map_name, level) for level in levels}
    files = policy_files or {level: f"ma_offline_envs/policies/{stems[level]}.safetensors" for level in levels}
    head = f"SMAX {map_name} (JaxMARL's heuristic enemy): {SMAX_EPISODES} episodes of up to {max_cycles} steps"
    policy = "IPPO actor (parameter-shared MLP), sampled over the available actions"
    if kind == mixture:
        description = (
            f"{head} from uncoordinated behavior: each episode assigns every ally {lower} or {upper} independently, "
            f"all assignments equally often; an ally acts by its level's {policy}."
        )
    else:
        description = f"{head} in which every ally acts by the {kind} {policy}."

    def input_files() -> dict[str, str]:
        from ma_offline_envs.data.storage import file_sha256

        return {name: file_sha256(POLICY_DIR.parent.parent / name if policy_files is None else name) for name in files.values()}

    return Recipe(
        dataset_id=f"smax/{map_name}-{kind}-v{version}",
        description=description,
        env_id=None,
        pettingzoo_env_id=f"ma_offline_envs/smax-{map_name}-v0",
        algorithm_name=f"IPPO ({f'{lower} or {upper} per ally' if kind == mixture else kind})",
        episodes=SMAX_EPISODES,
        build=functools.partial(
            smax_episodes,
            map_name,
            kind,
            policy_files=None if policy_files is None else {level: str(path) for level, path in policy_files.items()},
            max_cycles=max_cycles,
        ),
        reference_scores=functools.partial(_smax_references, map_name),
        params={
            "map_name": map_name,
            "max_cycles": max_cycles,
            "behavior_policies": dict(files),
            "action_sampling": "the actor's softmax over the available actions, inverse CDF of one uniform per ally and step",
            "assignment": "balanced over all per-agent assignments, shuffled in blocks" if kind == mixture else "coordinated",
        },
        env_kwargs={"max_cycles": max_cycles},
        input_files=input_files,
    )


for _map in SMAX_DATASET_MAPS:
    if smax_policies_shipped(_map):
        for _kind in smax_kinds(_map):
            _add(smax_recipe(_map, _kind))
