"""A dataset's card: its metadata as (field, value) rows, for the CLI and datasets/cards/."""

from __future__ import annotations

import json
from pathlib import PurePosixPath

import numpy as np

from ma_offline_envs.data.dataset import MultiAgentDataset


def _rerun_rows(rerun: dict | None, returns: np.ndarray, medium_file: str | None) -> list[tuple[str, str]]:
    """Whether the SAC rerun was the shipped medium's run, and how good the rerun had become by the medium step.

    A rerun that diverged is another run of the same recipe, which can learn
    faster or slower: its last episodes (SAC's stochastic policy of the moment)
    beside the shipped medium's training-time return say how far it drifted.
    """
    if not rerun:
        return []
    if rerun.get("recorded_by") == "training":
        rows = [("SAC replay", f"recorded by the training run itself, no rerun (actor sha256 {rerun['actor_sha256']})")]
    else:
        verdict = "yes" if rerun["reproduces_shipped_medium"] else "no: the replay of another run of the same recipe, on this machine"
        rows = [("SAC rerun reproduced the medium policy", f"{verdict} (actor sha256 {rerun['actor_sha256']})")]
    last = returns[-11:-1]  # the final episode is cut by the checkpoint
    if len(last) == 0:
        return rows
    rows.append(("return of the replay's last 10 full episodes", f"{last.mean():.1f} +- {last.std():.1f} (SAC's stochastic policy)"))
    if medium_file:
        from ma_offline_envs.behavior import shipped_card

        try:
            trained = shipped_card(PurePosixPath(medium_file).stem)["training_evaluation"]
        except (FileNotFoundError, KeyError):
            return rows
        shipped = f"{trained['return_mean']:.1f} +- {trained['return_std']:.1f} (deterministic actor)"
        rows.append(("shipped medium's return during training", shipped))
    return rows


def card_rows(dataset: MultiAgentDataset) -> list[tuple[str, str]]:
    meta = dataset.metadata
    ours = meta.get("ma_offline_envs", {})
    returns = dataset.episode_returns
    lengths = dataset.episode_lengths
    spec = json.loads(meta["env_spec"]) if meta.get("env_spec") else None
    joint = f"{spec.get('id', '?')} (Gymnasium joint MDP)" if spec else "no Gymnasium joint MDP view"
    rows = [
        ("description", str(meta.get("description", ""))),
        ("environment", f"{dataset.pettingzoo_env_id} (PettingZoo), {joint}"),
        ("agents", ", ".join(dataset.agents)),
    ]
    for agent in dataset.agents:
        rows.append(
            (
                f"  {agent}",
                f"observation {dataset.observation_spaces[agent]}, action {dataset.action_spaces[agent]}, "
                f"default action {dataset.default_actions[agent].tolist()}",
            )
        )
    rows += [
        ("state", str(dataset.state_space)),
        ("episodes / transitions", f"{dataset.num_episodes} / {dataset.num_transitions}"),
        ("episode length", f"mean {lengths.mean():.1f}, min {lengths.min()}, max {lengths.max()}"),
        ("terminated / truncated episodes", f"{int(dataset.terminations.sum())} / {int(dataset.truncations.sum())}"),
        ("return", f"mean {returns.mean():.2f} +- {returns.std():.2f}, min {returns.min():.2f}, max {returns.max():.2f}"),
    ]
    if dataset.episode_success is not None:
        rows.append(("episodes ending in success", str(int(dataset.episode_success.sum()))))
    rows += [(f"reference {name}", f"{value:.3f}") for name, value in dataset.reference_scores.items()]
    recipe = ours.get("recipe", {})
    made_by = f"ma_offline_envs {ours.get('package_version')} (format {ours.get('format_version')}), Minari {meta.get('minari_version')}"
    rows += [
        (
            "recipe",
            f"{recipe.get('id')} seed {recipe.get('seed')}, {recipe.get('episodes')} episodes, algorithm {meta.get('algorithm_name')}",
        ),
        *((f"sha256 of {path}", sha) for path, sha in recipe.get("input_files", {}).items()),
        *_rerun_rows(
            recipe.get("build_notes", {}).get("sac_rerun"),
            returns,
            recipe.get("params", {}).get("behavior_policies", {}).get("medium"),
        ),
        ("written by", made_by),
        ("sha256 of main_data.hdf5", str(ours.get("checksum", {}).get("digest"))),
    ]
    return rows


def behavior_rows(dataset: MultiAgentDataset) -> list[tuple[tuple[str, ...], int, float]]:
    """(per-agent behavior labels, episodes, mean return) for every joint assignment."""
    assignments = list(zip(*(dataset.episode_behavior[a] for a in dataset.agents), strict=True))
    returns = dataset.episode_returns
    rows = []
    for combo in sorted(set(assignments)):
        mask = np.array([c == combo for c in assignments])
        rows.append((combo, int(mask.sum()), float(returns[mask].mean())))
    return rows


def card_markdown(dataset: MultiAgentDataset) -> str:
    lines = [f"# `{dataset.dataset_id}`", "", "| field | value |", "|---|---|"]
    lines += [f"| {name.strip()} | {value} |" for name, value in card_rows(dataset)]
    lines += ["", "## Returns per behavior assignment", "", "| " + " | ".join(dataset.agents) + " | episodes | mean return |"]
    lines.append("|" + "---|" * (len(dataset.agents) + 2))
    lines += ["| " + " | ".join(combo) + f" | {count} | {mean:.2f} |" for combo, count, mean in behavior_rows(dataset)]
    rebuild = f"Rebuild: `ma-offline build {dataset.dataset_id} --force`"
    lines += ["", f"{rebuild} (the same bytes every time on the same CPU and software stack)."]
    return "\n".join(lines) + "\n"
