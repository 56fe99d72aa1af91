"""Pick a SMAX map's two IPPO (or MAPPO) checkpoints, lower and upper level, and ship them, with cards, as package data.

The map's level names come from `SMAX_LEVELS` (``medium`` and ``expert`` on
most maps). The upper level is the final checkpoint of a finished run
(``--upper final``) or the run's best (``--upper best``, which also takes a
run stopped part-way). It is called "expert" only if its win rate is at least
`MIN_EXPERT_WIN_RATE`, and a policy that wins that often must be called
"expert": an error otherwise, so the name always says which side of the bar a
policy is on. The lower level is, among the checkpoints before the upper one
whose win rate lies within [1/3, 2/3] of the upper's, the one closest to half
of it (the earliest on a tie; an error if there is none): the paper's "medium"
is a policy from the middle of training, and this rule makes "middle" a fixed,
checkable quantity; only checkpoints whose actor file is in the run folder
count (a run committed part-way keeps some of them). Win rates are the ones the run logged: every checkpoint's actor over
the same `eval_episodes` (256) fixed-key episodes, sampling as the behavior
policy does. SMAX's return counts damage dealt (a random team deals some), so
the win rate, 0 for random play, is the yardstick.

The two actors are copied to ``ma_offline_envs/policies/smax-<map>-<level>.safetensors``;
each gets a JSON card next to it and a markdown card under ``datasets/cards/policies/``,
with win rate and return measured here by running the shipped numpy actor in the
datasets' PettingZoo environment over `--episodes` fixed-seed episodes. Uniform
random play over the available actions gets a card too (``smax-<map>-random.json``):
its return is the datasets' ``ref_min_score``.

    python datasets/behavior/select_smax_policies.py [--episodes 100] [--run RUN_DIR] [--upper final|best [--until UPDATE]] MAP
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from ma_offline_envs.behavior import POLICY_DIR, RANDOM
from ma_offline_envs.data.collect import collect, episode_seeds
from ma_offline_envs.data.recipes import SMAX_MAX_CYCLES, smax_episodes, smax_levels, smax_policy_name

ROOT = Path(__file__).resolve().parents[2]
RUNS = ROOT / "datasets" / "behavior" / "runs"
CARDS = ROOT / "datasets" / "cards" / "policies"
EVALUATION_SEED = 2**31 - 1  # per-episode seeds from this one; dataset seeds are small integers
MIN_EXPERT_WIN_RATE = 0.5
LOWER_TARGET, LOWER_RANGE = 0.5, (1 / 3, 2 / 3)
UPPER_RULES = {"final": "the final checkpoint", "best": "the checkpoint of the highest win rate (the earliest on a tie)"}


def rule(levels: tuple[str, str], upper_rule: str, until: int | None = None) -> str:
    """The selection rule in words, for the cards."""
    lower, upper = levels
    window = "" if until is None else f" up to update {until}"
    bar = f"at least {MIN_EXPERT_WIN_RATE}" if upper == "expert" else f"under {MIN_EXPERT_WIN_RATE}, so not an expert"
    return (
        f"{upper}: {UPPER_RULES[upper_rule]}{window} (win rate {bar}); {lower}: among earlier checkpoints with a win rate within "
        f"[1/3, 2/3] of the {upper}'s, the closest to {LOWER_TARGET} of it (the run's 256-episode evaluation)"
    )


def read_run(run_dir: Path, upper_rule: str = "final", until: int | None = None) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """(config, records of the checkpoints whose actor is in the folder, last update considered).

    An unfinished run is an error under the final rule. A run committed part-way keeps only some actors
    (every 100th update, say); the others cannot ship, so they are not candidates. `until` (best rule only)
    ignores the checkpoints after that update: it repeats a pick made while the run was still training.
    """
    config = json.loads((run_dir / "config.json").read_text())
    records = [json.loads(line) for line in (run_dir / "checkpoints.jsonl").read_text().splitlines() if line.strip()]
    if until is not None:
        if upper_rule != "best":
            raise ValueError("--until repeats a pick by the best checkpoint: it needs --upper best")
        records = [r for r in records if r["update"] <= until]
    if not records or (upper_rule == "final" and records[-1]["update"] < config["updates"]):
        done = records[-1]["update"] if records else 0
        raise ValueError(f"{run_dir} has not finished ({done} of {config['updates']} updates); --upper best takes a stopped run")
    return config, [r for r in records if actor_path(run_dir, r).is_file()], records[-1]["update"]


def actor_path(run_dir: Path, record: dict[str, Any]) -> Path:
    return run_dir / f"actor_{record['update']:05d}.safetensors"


def select(
    records: list[dict[str, Any]], final_update: int, levels: tuple[str, str] = ("medium", "expert"), upper_rule: str = "final"
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(lower, upper) checkpoint records by the rule in the module docstring, on their ``win_rate``."""
    if upper_rule == "best":
        top = max(records, key=lambda r: (r["win_rate"], -r["update"]))
    elif upper_rule == "final":
        top = next((r for r in records if r["update"] == final_update), None)
        if top is None:
            raise ValueError(f"no checkpoint at the final update {final_update}")
    else:
        raise ValueError(f"unknown rule for the upper level {upper_rule!r}; rules are {list(UPPER_RULES)}")
    best, upper = top["win_rate"], levels[1]
    if upper == "expert" and best < MIN_EXPERT_WIN_RATE:
        raise ValueError(f"the upper checkpoint wins {best:.3f} of its evaluation episodes, under {MIN_EXPERT_WIN_RATE}: not an expert")
    if upper != "expert" and best >= MIN_EXPERT_WIN_RATE:
        raise ValueError(f"the upper checkpoint wins {best:.3f}, at least {MIN_EXPERT_WIN_RATE}: an expert, not {upper!r} (SMAX_LEVELS)")
    lo, hi = LOWER_RANGE[0] * best, LOWER_RANGE[1] * best
    candidates = [r for r in records if r["update"] < top["update"] and lo <= r["win_rate"] <= hi]
    if not candidates:
        evaluated = {r["update"]: round(r["win_rate"], 3) for r in records}
        raise ValueError(f"no checkpoint has a win rate within [{lo:.3f}, {hi:.3f}] (1/3 to 2/3 of the {upper}'s {best:.3f}): {evaluated}")
    return min(candidates, key=lambda r: (abs(r["win_rate"] - LOWER_TARGET * best), r["update"])), top


def summarize(episodes: list) -> dict[str, float]:
    returns = np.array([ep.episode_return for ep in episodes])
    return {
        "win_rate": float(np.mean([bool(ep.success) for ep in episodes])),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "length_mean": float(np.mean([len(ep) for ep in episodes])),
    }


def evaluate_random(map_name: str, episodes: int) -> dict[str, float]:
    """Uniform play over each ally's available actions, the datasets' lower reference."""
    from ma_offline_envs.smax import parallel_env

    env = parallel_env(map_name, max_cycles=SMAX_MAX_CYCLES)
    agents = list(env.possible_agents)

    def act(_observations: dict, rng: np.random.Generator) -> dict:
        return {a: int(rng.choice(np.flatnonzero(env.action_mask(a)))) for a in agents}

    behavior = dict.fromkeys(agents, RANDOM)
    return summarize(collect(env, ((behavior, act) for _ in range(episodes)), episode_seeds(EVALUATION_SEED, episodes)))


def evaluation_header(map_name: str, episodes: int) -> dict[str, Any]:
    return {
        "environment": f"ma_offline_envs/smax-{map_name}-v0 (max_cycles {SMAX_MAX_CYCLES})",
        "episodes": episodes,
        "episode_seeds": f"ma_offline_envs.data.collect.episode_seeds({EVALUATION_SEED}, {episodes})",
    }


def markdown(card: dict[str, Any]) -> str:
    ev = card["evaluation"]
    lines = [
        f"# {card['name']}",
        "",
        f"{card['description']}",
        "",
        "| | |",
        "|---|---|",
        f"| win rate ({ev['episodes']} episodes) | {ev['win_rate']:.3f} |",
        f"| return | {ev['return_mean']:.3f} +- {ev['return_std']:.3f} |",
        f"| mean length | {ev['length_mean']:.1f} steps |",
    ]
    if "training_update" in card:
        picked = f"; picked when the run had reached {card['run_reached']}" if "run_reached" in card else ""
        lines += [
            f"| checkpoint | update {card['training_update']} of {card['run_updates']} ({card['env_steps']:,} environment steps{picked}) |",
            f"| training time to it | {card['training_cpu_s']:.0f} s CPU, {card['training_wall_s']:.0f} s wall (one shared core) |",
            f"| training-time win rate | {card['training_evaluation']['win_rate']:.3f} (256 episodes) |",
            f"| sha256 | `{card['sha256']}` |",
            "",
            f"Selection: {card['selection']}.",
        ]
    lines += ["", f"Evaluation: {ev['environment']}, seeds {ev['episode_seeds']}."]
    return "\n".join(lines) + "\n"


def write_card(card: dict[str, Any]) -> None:
    (POLICY_DIR / f"{card['name']}.json").write_text(json.dumps(card, indent=2) + "\n")
    CARDS.mkdir(parents=True, exist_ok=True)
    (CARDS / f"{card['name']}.md").write_text(markdown(card))


def algorithm_name(config: dict[str, Any]) -> str:
    """IPPO, or MAPPO where the critic read the world state (runs from before the option have no ``critic`` key: IPPO)."""
    return "MAPPO" if config.get("critic", "local") == "world-state" else "IPPO"


def ship(
    map_name: str,
    level: str,
    record: dict[str, Any],
    config: dict[str, Any],
    run_dir: Path,
    episodes: int,
    selection: str,
    last_update: int,
) -> dict[str, Any]:
    name = smax_policy_name(map_name, level)
    source = actor_path(run_dir, record)
    target = POLICY_DIR / f"{name}.safetensors"
    shutil.copyfile(source, target)
    began = time.perf_counter()
    run = smax_episodes(map_name, level, EVALUATION_SEED, episodes)  # the dataset recipe's own rollout, every ally at this level
    algorithm = algorithm_name(config)
    card = {
        "name": name,
        "description": f"{algorithm} behavior policy ({level}) for SMAX {map_name}: parameter-shared ReLU MLP actor over an ally's "
        "observation and its index one-hot, sampled over the available actions (ma_offline_envs.smax.policy).",
        "map": map_name,
        "level": level,
        "algorithm": f"{algorithm} (datasets/behavior/train_ippo_smax.py, jax)",
        "training_update": record["update"],
        "run_updates": config["updates"],
        **({} if last_update >= config["updates"] else {"run_reached": last_update}),
        "env_steps": record["env_steps"],
        "training_cpu_s": record["cpu_s"],
        "training_wall_s": record["wall_s"],
        "training_config": config,
        "source_checkpoint": str(source.relative_to(ROOT)) if source.is_relative_to(ROOT) else str(source),
        "sha256": hashlib.sha256(target.read_bytes()).hexdigest(),
        "selection": selection,
        "training_evaluation": {k: record[k] for k in ("win_rate", "return_mean")} | {"episodes": config["eval_episodes"]},
        "evaluation": evaluation_header(map_name, episodes) | summarize(run),
        "evaluation_wall_s": round(time.perf_counter() - began, 1),
    }
    write_card(card)
    return card


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("map_name")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--run", type=Path, default=None, help="run folder (default datasets/behavior/runs/smax-<map>-seed0)")
    parser.add_argument("--upper", choices=list(UPPER_RULES), default="final", help="which checkpoint is the upper level")
    parser.add_argument("--until", type=int, default=None, help="with --upper best: only the checkpoints up to this update")
    args = parser.parse_args()
    run_dir = args.run or RUNS / f"smax-{args.map_name}-seed0"
    levels = smax_levels(args.map_name)
    config, records, last_update = read_run(run_dir, args.upper, args.until)
    chosen = select(records, config["updates"], levels, args.upper)
    for level, record in zip(levels, chosen, strict=True):
        card = ship(args.map_name, level, record, config, run_dir, args.episodes, rule(levels, args.upper, args.until), last_update)
        print(f"{card['name']}: update {record['update']}, win rate {card['evaluation']['win_rate']:.3f}", flush=True)
    name = smax_policy_name(args.map_name, RANDOM)
    random_card = {
        "name": name,
        "description": f"Uniformly random play over each ally's available actions in SMAX {args.map_name} (no file ships).",
        "map": args.map_name,
        "level": RANDOM,
        "evaluation": evaluation_header(args.map_name, args.episodes) | evaluate_random(args.map_name, args.episodes),
    }
    write_card(random_card)
    print(f"{name}: win rate {random_card['evaluation']['win_rate']:.3f}", flush=True)


if __name__ == "__main__":
    main()
