"""Replaying a dataset episode in its environment, for pictures, videos and checks.

`render_episode` streams the replay's frames into a video (.mp4, .gif) or a
filmstrip (.png) as they are made; `replay_frames` is the generator beneath
it. Memory does not grow with the episode's length.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from ma_offline_envs.data.dataset import Episode, MultiAgentDataset
from ma_offline_envs.video import VIDEO_SUFFIXES, VideoWriter, behavior_label, frame_source, label_frame, render_fps

PICKS = ("auto", "best", "longest", "success")
FILMSTRIP_FRAMES = 48  # a longer episode is sampled for a .png filmstrip


def pick_episode(dataset: MultiAgentDataset, pick: str = "auto") -> int:
    """The index of an informative episode.

    "auto": the best successful episode where the task has a goal and one
    reached it, else the longest (ties: the higher return), never a
    one-step fall when there is more; "best": the highest return (ties: the
    longer); "longest": the longest (ties: the higher return); "success": the
    best successful one (an error when none is).
    """
    returns, lengths = dataset.episode_returns, dataset.episode_lengths
    success = getattr(dataset, "episode_success", None)
    if pick in ("auto", "success") and success is not None and np.any(success):
        candidates = np.flatnonzero(success)
        return int(candidates[np.lexsort((-lengths[candidates], returns[candidates]))[-1]])
    if pick == "success":
        raise ValueError(f"no episode of {dataset.dataset_id} is successful; pick 'auto', 'best' or 'longest'")
    if pick == "best":
        return int(np.lexsort((lengths, returns))[-1])
    if pick in ("auto", "longest"):
        return int(np.lexsort((returns, lengths))[-1])
    raise ValueError(f"pick must be one of {', '.join(PICKS)}, got {pick!r}")


def _make_env(dataset: MultiAgentDataset) -> Any:
    """The dataset's environment with its recorded arguments, made as every other reader makes it (a 'module:callable'
    ID only from a trusted module); "rgb_array" only where it renders itself (MaMuJoCo is rendered by `MujocoFrames`)."""
    env = dataset.make_env()
    if getattr(getattr(env, "unwrapped", env), "mamujoco_env", None) is not None:
        return env
    env.close()
    return dataset.make_env(render_mode="rgb_array")


@dataclasses.dataclass
class ReplayView:
    """How to look at a replay: every `every`-th step from the start, at most `max_steps` steps, camera and size (MuJoCo)."""

    every: int = 1
    max_steps: int | None = None
    camera: str | None = None
    width: int | None = None
    height: int | None = None
    shadows: bool = False
    label: bool = True

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ValueError(f"every must be a positive integer, got {self.every}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {self.max_steps}")


def replay_frames(dataset: MultiAgentDataset, episode: Episode, view: ReplayView | None = None, env: Any = None) -> Iterator[np.ndarray]:
    """Frames of `episode` replayed from its seed and actions, made one at a time: the first state, then after every
    `view.every`-th step. Multi-agent episodes carry their behavior labels ("agent_0: medium, agent_1: expert").

    Raises `RuntimeError` if the replay's states drift from the recorded ones,
    which would mean the dataset does not match the environment.
    """
    view = view or ReplayView()
    own = env is None
    env = _make_env(dataset) if own else env
    try:
        env.reset(seed=episode.seed)
        source, release = frame_source(env, camera=view.camera, width=view.width, height=view.height, shadows=view.shadows)
        text = behavior_label(episode.behavior) if view.label else None
        try:
            steps = len(episode) if view.max_steps is None else min(len(episode), view.max_steps)
            yield label_frame(source(), text) if text else source()
            for t in range(steps):
                if not np.array_equal(env.state(), episode.states[t]):
                    raise RuntimeError(f"replay of episode {episode.index} drifted at step {t}: {env.state()} != {episode.states[t]}")
                env.step({a: episode.actions[a][t] for a in dataset.agents})
                if (t + 1) % view.every == 0:
                    yield label_frame(source(), text) if text else source()
        finally:
            release()
    finally:
        if own:
            env.close()


def replay_episode(dataset: MultiAgentDataset, episode: Episode, render_mode: str = "rgb_array") -> list:
    """All frames of `episode` as a list (short episodes; `render_episode` streams long ones)."""
    if render_mode != "rgb_array":
        raise ValueError(f"replay_episode renders 'rgb_array' frames, got render_mode={render_mode!r}")
    return list(replay_frames(dataset, episode, ReplayView(label=False)))


def render_episode(
    dataset: MultiAgentDataset, episode: Episode, out: str | os.PathLike, view: ReplayView | None = None, fps: float | None = None
) -> tuple[Path, int]:
    """Stream `episode`'s replay into `out`: .mp4 or .gif (at `fps`, default the environment's render_fps) or .png
    (a filmstrip, of at most `FILMSTRIP_FRAMES` frames evenly spaced unless `view.every` is more than 1); returns the
    path and the number of frames."""
    view = view or ReplayView()
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (*VIDEO_SUFFIXES, ".png"):
        raise ValueError(f"--out must end in .mp4, .gif or .png (a filmstrip), got {out.name!r}")
    steps = len(episode) if view.max_steps is None else min(len(episode), view.max_steps)
    if suffix == ".png" and view.every == 1 and steps + 1 > FILMSTRIP_FRAMES:  # a 1000-frame filmstrip is a 200 MB picture
        view = dataclasses.replace(view, every=-(-steps // (FILMSTRIP_FRAMES - 1)))
    env = _make_env(dataset)
    try:
        frames = replay_frames(dataset, episode, view, env=env)
        if suffix == ".png":
            return save_filmstrip(frames, out, count=1 + steps // view.every), 1 + steps // view.every
        with VideoWriter(out, fps or render_fps(env, view.every)) as video:
            for frame in frames:
                video.write(frame)
        return out, video.frames
    finally:
        env.close()


def save_filmstrip(frames: Any, path: str | os.PathLike, columns: int = 8, gap: int = 4, count: int | None = None) -> Path:
    """All frames in a grid on one PNG, left to right, top to bottom.

    `frames`: a list, or any iterable with `count` saying how many it yields
    (then each frame is pasted as it comes and none is kept).
    """
    path = Path(path)
    iterator = iter(frames)
    if count is None:
        frames = list(iterator)
        count, iterator = len(frames), iter(frames)
    first = next(iterator)
    h, w, _ = first.shape
    cols = min(columns, count)
    rows = -(-count // cols)
    sheet = Image.new("RGB", (cols * w + (cols - 1) * gap, rows * h + (rows - 1) * gap), (255, 255, 255))
    for i, frame in enumerate(itertools.chain([first], iterator)):
        sheet.paste(Image.fromarray(frame), ((i % cols) * (w + gap), (i // cols) * (h + gap)))
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path


def save_gif(frames: list[np.ndarray], path: str | os.PathLike, fps: float = 4) -> Path:
    """Frames (any iterable) into an animated GIF, streamed."""
    path = Path(path)
    with VideoWriter(path, fps) as video:
        for frame in frames:
            video.write(frame)
    return path
