"""Runs any learner (anything with `act(observations)`) in its PettingZoo environment.

A learner may offer `controls()`: named policies made from its own parts (CAST-BCQ's
`vae_mode` and `joint_greedy`), evaluated on the same episodes as the learner itself
so that their difference is the policies' and not the seeds'.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ma_offline_envs import make_parallel_env  # importing ma_offline_envs registers the environments


@dataclass(frozen=True)
class Control:
    """A policy made of a learner's parts, for `evaluate(..., controls=...)`; `act` as a learner's."""

    act: Callable[..., dict[str, Any]]


@dataclass(frozen=True)
class EvalResult:
    returns: list[float]
    successes: list[bool] = field(default_factory=list)  # empty if the env reports no "is_success"
    controls: dict[str, EvalResult] = field(default_factory=dict)  # the learner's controls, on the same episodes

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
    controls: Mapping[str, Any] | None = None,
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
    and `shadows` (see `ma_offline_envs.video`). A policy whose `act` takes `state` gets
    the environment's global state (`env.state()`) too: centralized controls, and learners
    whose networks read the state (``observations="state"``).
    `controls`: named policies run on the same seeds after the policy (never recorded);
    their results are the returned result's `controls`.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}")
    env = make_parallel_env(env_id, **(env_kwargs or {}))
    try:
        result = _episodes(policy, env, env_id, env_kwargs, episodes, seed, record, record_options)
        others = {name: _episodes(control, env, env_id, env_kwargs, episodes, seed) for name, control in (controls or {}).items()}
    finally:
        env.close()
    return EvalResult(result.returns, result.successes, others)


def _acting(policy: Any) -> Callable[[dict, Mapping[str, Mapping[str, Any]], Any], dict]:
    """(observations, infos, env) -> actions: `policy.act`, given the infos' action masks and the global state where it takes them."""
    try:
        parameters = inspect.signature(policy.act).parameters
    except (TypeError, ValueError):  # no introspectable signature
        parameters = {}
    takes_masks, takes_state = "action_masks" in parameters, "state" in parameters

    def act(observations: dict, infos: Mapping[str, Mapping[str, Any]], env: Any) -> dict:
        extra: dict[str, Any] = {}
        if takes_masks:
            extra["action_masks"] = {agent: info["action_mask"] for agent, info in infos.items() if "action_mask" in info} or None
        if takes_state:
            extra["state"] = env.state()
        return policy.act(observations, **extra)

    return act


def _episodes(
    policy: Any,
    env: Any,
    env_id: str,
    env_kwargs: dict | None,
    episodes: int,
    seed: int,
    record: str | os.PathLike | None = None,
    record_options: dict[str, Any] | None = None,
) -> EvalResult:
    act = _acting(policy)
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
                actions = act(observations, infos, episode_env)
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
        self._video = VideoWriter(path, options.get("fps") or render_fps(self.env, self.every))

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
