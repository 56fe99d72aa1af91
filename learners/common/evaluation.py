"""Runs any learner (anything with `act(observations)`) in its PettingZoo environment."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ma_offline_envs import make_parallel_env  # importing ma_offline_envs registers the environments
from ma_offline_envs.data.create import act_with_action_masks


@dataclass(frozen=True)
class EvalResult:
    returns: list[float]
    successes: list[bool] = field(default_factory=list)  # empty if the env reports no "is_success"

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes)) if self.successes else float("nan")


def evaluate(
    policy: Any,
    env_id: str,
    episodes: int = 10,
    seed: int = 0,
    env_kwargs: dict | None = None,
    *,
    record: str | os.PathLike | None = None,
    record_options: dict[str, Any] | None = None,
) -> EvalResult:
    """`episodes` episodes with reset seeds seed, seed + 1, ...; team return and success per episode.

    `env_id` is a PettingZoo ID or a ``"module:callable"`` entry point, made with `env_kwargs`
    (a dataset's own: ``evaluate(learner, dataset.pettingzoo_env_id, env_kwargs=dataset.env_kwargs)``).
    `record`: a video file (.mp4 or .gif) of the first episode, streamed as it
    plays. A policy whose `act` takes `action_masks` gets each agent's
    ``infos[agent]["action_mask"]`` (SMAX) with its observations.
    `record_options`: `fps` (default the environment's render_fps),
    `every` (keep every K-th frame), `label` (text written into the frames),
    and for MuJoCo `camera` (default the tracking camera), `width`, `height`
    and `shadows` (see `ma_offline_envs.video`).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}")
    env = make_parallel_env(env_id, **(env_kwargs or {}))
    act = act_with_action_masks(policy)
    returns, successes = [], []
    reports_success = False
    for k in range(episodes):
        recorder = _Recorder(env_id, env_kwargs, env, record, record_options or {}) if record is not None and k == 0 else None
        episode_env = recorder.env if recorder is not None else env
        try:
            observations, infos = episode_env.reset(seed=seed + k)
            if recorder is not None:
                recorder.capture(force=True)
            total, success = 0.0, False
            while episode_env.agents:
                actions = act(observations, infos)
                observations, rewards, _, _, infos = episode_env.step(actions)
                if recorder is not None:
                    recorder.capture()
                total += float(next(iter(rewards.values())))
                flags = [info["is_success"] for info in infos.values() if "is_success" in info]
                reports_success |= bool(flags)
                success |= any(flags)
        finally:
            if recorder is not None:
                recorder.close()
        returns.append(total)
        successes.append(success)
    env.close()
    return EvalResult(returns, successes if reports_success else [])


class _Recorder:
    """Frames of one episode into a video as they are made; an environment of its own where rendering needs one."""

    def __init__(self, env_id: str, env_kwargs: dict | None, env: Any, path: str | os.PathLike, options: dict[str, Any]) -> None:
        from ma_offline_envs.video import VideoWriter, frame_source, render_fps

        unknown = sorted(set(options) - RECORD_OPTIONS)
        if unknown:
            raise ValueError(f"unknown record_options {unknown}; known: {sorted(RECORD_OPTIONS)}")
        self.every, self.label, self.steps = int(options.get("every", 1)), options.get("label"), 0
        if self.every < 1:
            raise ValueError(f"every must be a positive integer, got {self.every}")
        self._own = getattr(getattr(env, "unwrapped", env), "mamujoco_env", None) is None  # others render themselves
        self.env = make_parallel_env(env_id, **{**(env_kwargs or {}), "render_mode": "rgb_array"}) if self._own else env
        view = {key: options[key] for key in ("camera", "width", "height", "shadows") if key in options}
        self._frame, self._release = frame_source(self.env, **view)
        self._video = VideoWriter(path, options.get("fps") or render_fps(self.env))

    def capture(self, force: bool = False) -> None:
        if not force:
            self.steps += 1
        if force or self.steps % self.every == 0:
            from ma_offline_envs.video import label_frame

            frame = self._frame()
            self._video.write(label_frame(frame, self.label) if self.label else frame)

    def close(self) -> None:
        try:
            self._video.close()
        finally:
            self._release()
            if self._own:
                self.env.close()


RECORD_OPTIONS = {"fps", "every", "label", "camera", "width", "height", "shadows"}
