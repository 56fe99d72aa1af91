"""Pick each task's medium and expert SAC checkpoints and ship them, with cards, as package data.

Expert is the final checkpoint of a finished run, or with ``--expert best`` the
checkpoint of the highest return (SAC on Hopper can collapse late: the seed-1
run scored 3200 at steps 260k and 270k and 1195 at 300k). Medium is, among the
earlier checkpoints whose return lies within [1/3, 1/2] of the expert's, the one
closest to 40% of it (an error if there is none): the paper's "medium" is a
policy from the middle of training, and this rule makes "middle" a fixed,
checkable quantity instead of a step count. The returns compared are the
shipped deterministic actor's over ``--screen-episodes`` fixed-seed episodes of
the single-agent task, measured here for every checkpoint: the 10 episodes of
the training-time evaluation are too few on Walker2d, whose expert scored 1396
on them and 2299 over 100 episodes, so a "40%" checkpoint by that yardstick
was an 18% one.

The two actors are copied to ``ma_offline_envs/policies/<task>-<level>.safetensors``
and each gets a JSON card next to it and a markdown card under
``datasets/cards/policies/``. The returns on the cards are measured here by
running the shipped torch actor (deterministic, and as the behavior policy with
its action noise) in the multi-agent environment the datasets use; the
uniformly random behavior gets a card too (``<task>-random.json``), since its
return is the datasets' ``ref_min_score``.

    python datasets/behavior/select_policies.py [--episodes 100] [--screen-episodes 30] [--revision r1 [--seed 1]] [TASK ...]

A dataset's recipe names the policy files it is made from and records their
sha256, so a new pick for a task whose datasets exist ships under a revision
(``--revision r1``: ``hopper-medium-r1.safetensors``) and new dataset versions
(``-v1``) use it; the older versions keep their files and their bytes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from ma_offline_envs.behavior import (  # noqa: E402
    ACTION_NOISE_STD,
    POLICY_DIR,
    RANDOM,
    TASKS,
    load_policy_file,
    load_shipped_policy,
    policy_name,
)
from ma_offline_envs.data.collect import episode_seeds  # noqa: E402
from ma_offline_envs.data.lockstep import rollout_mamujoco  # noqa: E402
from ma_offline_envs.data.recipes import SCENARIOS, evaluation_partition  # noqa: E402
from ma_offline_envs.data.sac_replay import TRAINING_STREAM_FILE, seed_cache_from_training  # noqa: E402
from ma_offline_envs.mamujoco import action_indices  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
RUNS = ROOT / "datasets" / "behavior" / "runs"
CARDS = ROOT / "datasets" / "cards" / "policies"
EVALUATION_SEED = 2**31 - 1  # per-episode seeds from this one; dataset seeds are small integers
SCREEN_SEED = 20_000  # the screening episodes' seeds: SCREEN_SEED + i on the single-agent task
MEDIUM_TARGET, MEDIUM_RANGE = 0.4, (1 / 3, 1 / 2)


def run_dir(task: str, seed: int = 0) -> Path:
    """Where ``train_sac.py --seed`` writes a task's run."""
    return RUNS / f"{TASKS[task]}-seed{seed}"


def read_run(task: str, seed: int = 0) -> tuple[dict[str, Any], list[dict[str, Any]]] | None:
    """(config, checkpoint records) of a finished run; None while it is still training."""
    run = run_dir(task, seed)
    log, config_path = run / "checkpoints.jsonl", run / "config.json"
    if not log.is_file() or not config_path.is_file():
        return None
    config = json.loads(config_path.read_text())
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    if not records or records[-1]["step"] < config["steps"]:
        return None
    return config, records


def screen(task: str, records: list[dict[str, Any]], episodes: int, seed: int = 0) -> list[dict[str, Any]]:
    """Each checkpoint record with ``screen_mean``/``screen_std``: its shipped actor's deterministic return."""
    import gymnasium as gym

    run = run_dir(task, seed)
    env = gym.make(TASKS[task])
    low, high = env.action_space.low, env.action_space.high
    no_noise = np.random.default_rng(0)  # act() takes a generator; with noise_std=0 it draws nothing
    screened = []
    for record in records:
        policy = load_policy_file(run / f"actor_{record['step']:07d}.safetensors", low, high)
        returns = []
        for episode in range(episodes):
            obs, _ = env.reset(seed=SCREEN_SEED + episode)
            total, done = 0.0, False
            while not done:
                action = policy.act(obs[None], no_noise, noise_std=0.0)[0]
                obs, reward, terminated, truncated, _ = env.step(action)
                total, done = total + float(reward), terminated or truncated
            returns.append(total)
        mean, std = float(np.mean(returns)), float(np.std(returns))
        screened.append({**record, "screen_mean": mean, "screen_std": std})
        print(f"{task} step {record['step']}: screening return {mean:.1f} +- {std:.1f}", flush=True)
    env.close()
    return screened


EXPERT_RULES = {"final": "the final checkpoint", "best": "the checkpoint of the highest screening return"}


def select(records: list[dict[str, Any]], final_step: int, expert_rule: str = "final") -> tuple[dict[str, Any], dict[str, Any]]:
    """(medium, expert) checkpoint records by the rule in the module docstring, on their ``screen_mean``."""
    if expert_rule == "best":
        expert = max(records, key=lambda r: (r["screen_mean"], -r["step"]))
    elif expert_rule == "final":
        expert = next((r for r in records if r["step"] == final_step), None)
        if expert is None:
            raise ValueError(f"no checkpoint at the final step {final_step}")
    else:
        raise ValueError(f"unknown expert rule {expert_rule!r}; rules are {list(EXPERT_RULES)}")
    best = expert["screen_mean"]
    lo, hi = MEDIUM_RANGE[0] * best, MEDIUM_RANGE[1] * best
    candidates = [r for r in records if r["step"] < expert["step"] and lo <= r["screen_mean"] <= hi]
    if best <= 0 or not candidates:
        evaluated = {r["step"]: round(r["screen_mean"], 1) for r in records}
        raise ValueError(f"no checkpoint has a return within [{lo:.1f}, {hi:.1f}] (1/3 to 1/2 of the expert's {best:.1f}): {evaluated}")
    medium = min(candidates, key=lambda r: (abs(r["screen_mean"] - MEDIUM_TARGET * best), r["step"]))
    return medium, expert


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def evaluate(task: str, level: str, episodes: int, noise_std: float, name: str | None = None) -> dict[str, float]:
    """Mean and std of the return of `level` (the shipped file `name`) acting for every agent, over fixed-seed episodes."""
    scenario, partition = SCENARIOS[task], evaluation_partition(task)
    behavior = dict.fromkeys(action_indices(scenario, partition), level)
    seeds = episode_seeds(EVALUATION_SEED, episodes)
    policies = {level: name} if name else None
    run = rollout_mamujoco(scenario, partition, [behavior] * episodes, seeds, noise_std=noise_std, policies=policies)
    returns = np.array([ep.episode_return for ep in run])
    lengths = np.array([len(ep) for ep in run])
    return {"return_mean": float(returns.mean()), "return_std": float(returns.std()), "length_mean": float(lengths.mean())}


def evaluation_header(task: str, episodes: int) -> dict[str, Any]:
    scenario, partition = SCENARIOS[task], evaluation_partition(task)
    return {
        "environment": f"ma_offline_envs/{scenario}-{partition}-v0, the joint action split by action_indices ({TASKS[task]}'s dynamics)",
        "episodes": episodes,
        "episode_seeds": f"ma_offline_envs.data.collect.episode_seeds({EVALUATION_SEED}, {episodes})",
        "max_steps": 1000,
    }


def ship(
    task: str,
    level: str,
    source: Path,
    record: dict[str, Any],
    config: dict[str, Any],
    rule: str,
    episodes: int,
    screen_episodes: int,
    name: str,
) -> dict[str, Any]:
    target = POLICY_DIR / f"{name}.safetensors"
    shutil.copyfile(source, target)
    import gymnasium as gym

    single = gym.make(TASKS[task])
    card: dict[str, Any] = {
        "name": name,
        "task": TASKS[task],
        "level": level,
        "algorithm": "sbx SAC",
        "training_steps": record["step"],
        "run_steps": config["steps"],
        "seed": config["seed"],
        "training_config": config,
        "source_checkpoint": str(source.relative_to(ROOT)),
        "sha256": sha256(target),
        "selection": rule,
        "observation_dim": int(single.observation_space.shape[0]),
        "action_dim": int(single.action_space.shape[0]),
        "action_low": single.action_space.low.tolist(),
        "action_high": single.action_space.high.tolist(),
        "network": "ReLU MLP on the single-agent observation, deterministic action tanh(mean); weights in torch layout (out x in)",
        "action_noise_std": ACTION_NOISE_STD,
        "training_evaluation": {
            "episodes": len(record["returns"]),
            "return_mean": record["return_mean"],
            "return_std": record["return_std"],
            "note": f"deterministic actor on {TASKS[task]}, episode seeds 10000 + i, during training",
        },
        "screening_evaluation": {
            "episodes": screen_episodes,
            "return_mean": record["screen_mean"],
            "return_std": record["screen_std"],
            "note": f"deterministic shipped actor on {TASKS[task]}, episode seeds {SCREEN_SEED} + i: the selection's yardstick",
        },
    }
    single.close()
    (POLICY_DIR / f"{name}.json").write_text(json.dumps(card, indent=2) + "\n")  # load_policy reads the action bounds from it
    load_shipped_policy.cache_clear()
    card["evaluation"] = {
        **evaluation_header(task, episodes),
        "deterministic": evaluate(task, level, episodes, noise_std=0.0, name=name),
        "behavior": evaluate(task, level, episodes, noise_std=ACTION_NOISE_STD, name=name),
    }
    (POLICY_DIR / f"{name}.json").write_text(json.dumps(card, indent=2) + "\n")
    return card


def ship_random(task: str, episodes: int) -> dict[str, Any]:
    name = policy_name(task, RANDOM)
    card = {
        "name": name,
        "task": TASKS[task],
        "level": RANDOM,
        "algorithm": "uniform random actions over the action bounds",
        "evaluation": {**evaluation_header(task, episodes), "behavior": evaluate(task, RANDOM, episodes, noise_std=0.0)},
    }
    (POLICY_DIR / f"{name}.json").write_text(json.dumps(card, indent=2) + "\n")
    return card


def markdown(card: dict[str, Any]) -> str:
    ev = card["evaluation"]
    rows = [("task", card["task"]), ("behavior level", card["level"]), ("algorithm", card["algorithm"])]
    if "training_steps" in card:
        train, screen = card["training_evaluation"], card["screening_evaluation"]
        rows += [
            ("training steps", f"{card['training_steps']:,} of a {card['run_steps']:,}-step run, seed {card['seed']}"),
            ("selection", card["selection"]),
            ("source checkpoint", f"`{card['source_checkpoint']}`"),
            ("shipped file", f"`ma_offline_envs/policies/{card['name']}.safetensors` (sha256 `{card['sha256']}`)"),
            ("network", f"{card['network']}; {card['observation_dim']} inputs, {card['action_dim']} outputs"),
            (
                "return during training",
                f"{train['return_mean']:.1f} +- {train['return_std']:.1f} over {train['episodes']} episodes ({train['note']})",
            ),
            (
                "screening return",
                f"{screen['return_mean']:.1f} +- {screen['return_std']:.1f} over {screen['episodes']} episodes ({screen['note']})",
            ),
            ("return, deterministic actor", f"{ev['deterministic']['return_mean']:.1f} +- {ev['deterministic']['return_std']:.1f}"),
            (
                "return, behavior policy",
                f"{ev['behavior']['return_mean']:.1f} +- {ev['behavior']['return_std']:.1f} "
                f"(Gaussian action noise, std {card['action_noise_std']}, clipped to the bounds)",
            ),
        ]
    else:
        rows.append(("return", f"{ev['behavior']['return_mean']:.1f} +- {ev['behavior']['return_std']:.1f}"))
    rows += [
        ("evaluated on", f"{ev['environment']}: {ev['episodes']} episodes of up to {ev['max_steps']} steps, seeds `{ev['episode_seeds']}`"),
    ]
    lines = [f"# Behavior policy `{card['name']}`", "", "| field | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tasks", nargs="*", default=list(TASKS), help=f"tasks among {list(TASKS)} (default: all finished ones)")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per policy and noise setting")
    parser.add_argument("--screen-episodes", type=int, default=30, help="episodes per checkpoint for the medium selection")
    parser.add_argument(
        "--revision",
        default=None,
        help="ship as <task>-<level>-REVISION (e.g. r1) beside the files that older dataset versions were built from, "
        "leaving those untouched; a level whose pick has the shipped file's bytes is not shipped again",
    )
    parser.add_argument("--seed", type=int, default=0, help="pick from the run of train_sac.py --seed SEED")
    parser.add_argument("--expert", choices=list(EXPERT_RULES), default="final", help="which checkpoint is the expert")
    args = parser.parse_args(argv)
    if args.seed != 0 and not args.revision:
        parser.error("a run of another seed replaces a task's shipped policies: ship it under a --revision")
    CARDS.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        run = read_run(task, args.seed)
        if run is None:
            print(f"{task}: training not finished, skipped", flush=True)
            continue
        config, records = run
        records = screen(task, records, args.screen_episodes, args.seed)
        medium, expert = select(records, config["steps"], args.expert)
        rule = (
            f"deterministic return over {args.screen_episodes} screening episodes closest to {MEDIUM_TARGET:.0%} of the "
            f"expert's ({expert['screen_mean']:.1f}) among earlier checkpoints within [1/3, 1/2] of it"
        )
        expert_why = EXPERT_RULES[args.expert]
        if args.expert == "best":
            expert_why += f" (deterministic, over {args.screen_episodes} episodes)"
        cards = []
        for level, record, why in (("expert", expert, expert_why), ("medium", medium, rule)):
            name = policy_name(task, level) + (f"-{args.revision}" if args.revision else "")
            source = run_dir(task, args.seed) / f"actor_{record['step']:07d}.safetensors"
            shipped = POLICY_DIR / f"{policy_name(task, level)}.safetensors"
            if args.revision and shipped.is_file() and sha256(shipped) == sha256(source):
                print(f"{task} {level}: the pick (step {record['step']}) is the shipped {shipped.name}, byte for byte: not shipped again")
                continue
            cards.append(ship(task, level, source, record, config, why, args.episodes, args.screen_episodes, name))
        simulation = run_dir(task, args.seed) / TRAINING_STREAM_FILE
        shipped_medium = next((card for card in cards if card.get("level") == "medium"), None)
        if shipped_medium and simulation.is_file():  # medium-replay from the run's own recording: no rerun on this machine
            cached = seed_cache_from_training(simulation, TASKS[task], medium["step"], args.seed, shipped_medium["sha256"])
            print(f"{task}: cached the replay up to step {medium['step']} from the training run's recording ({cached})")
        if not args.revision:  # uniform actions do not change with a revision
            cards.append(ship_random(task, args.episodes))
        for card in cards:
            (CARDS / f"{card['name']}.md").write_text(markdown(card))
            ev = card["evaluation"]
            extra = f", deterministic {ev['deterministic']['return_mean']:.1f}" if "deterministic" in ev else ""
            steps = f" (step {card['training_steps']})" if "training_steps" in card else ""
            behavior = ev["behavior"]
            print(f"{card['name']}{steps}: behavior return {behavior['return_mean']:.1f} +- {behavior['return_std']:.1f}{extra}")


if __name__ == "__main__":
    sys.exit(main())
