"""Headless MuJoCo video speed and memory: HalfCheetah 2x3 at 320x240, one 1000-step episode into a 30 fps MP4.

The shipped expert SAC policy drives the cheetah (it runs hundreds of metres
in 1000 steps, so a camera that does not follow it loses it); every step is
rendered with the default tracking camera and streamed to the H.264 encoder.
Prints the rendering rate alone (frames/s of `MujocoFrames`), the whole
episode's wall time (simulate + render + encode), the process's peak resident
memory, and whether the robot is in the first and last frames.
Targets: under 60 s and under 500 MB.

    python benchmarks/render_speed.py [--steps 1000] [--width 320 --height 240] [--out /tmp/halfcheetah.mp4] [--shadows]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pettingzoo

import ma_offline_envs  # noqa: F401  (registers the IDs)
from ma_offline_envs.behavior import load_policy
from ma_offline_envs.video import MujocoFrames, VideoWriter, headless_gl_backend, read_video

TARGET_SECONDS, TARGET_MB = 60.0, 500.0


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def robot_pixels(frame: np.ndarray) -> int:
    """The cheetah's brown body: red well above blue (the floor and sky are grey, green-white and black)."""
    rgb = frame.astype(int)
    return int(((rgb[..., 0] - rgb[..., 2] > 40) & (rgb[..., 0] > rgb[..., 1])).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--fps", type=float, default=30)
    parser.add_argument("--shadows", action="store_true", help="draw shadows (slow in software OpenGL)")
    parser.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "halfcheetah-expert.mp4")
    args = parser.parse_args()

    env = pettingzoo.make("parallel", "ma_offline_envs/HalfCheetah-2x3-v0", max_cycles=args.steps)
    inner = env.unwrapped
    robot = inner.mamujoco_env.single_agent_env.unwrapped
    expert = load_policy("halfcheetah", "expert")
    env.reset(seed=0)
    frames = MujocoFrames(robot.model, robot.data, args.width, args.height, shadows=args.shadows)
    print(f"OpenGL backend: {headless_gl_backend()}; camera: {frames.camera_name}; {args.width}x{args.height}, shadows {args.shadows}")
    before = peak_mb()

    render_seconds, first, last, steps = 0.0, None, None, 0
    start = time.perf_counter()
    with VideoWriter(args.out, fps=args.fps) as video:
        tick = time.perf_counter()
        frame = frames()
        render_seconds += time.perf_counter() - tick
        first = frame
        video.write(frame)
        while env.agents:
            action = expert.mean_action(env.state()[None])[0].astype(np.float32)
            env.step({a: v.astype(np.float32) for a, v in inner.map_global_action_to_local_actions(action).items()})
            steps += 1
            tick = time.perf_counter()
            frame = frames()
            render_seconds += time.perf_counter() - tick
            video.write(frame)
        last = frame
    total = time.perf_counter() - start
    distance = float(robot.data.qpos[0])
    frames.close()
    env.close()

    meta, decoded = read_video(args.out)
    count = sum(1 for _ in decoded)
    print(f"rendering: {(steps + 1) / render_seconds:.1f} frames/s ({args.width}x{args.height}, headless)")
    print(f"episode: {steps} steps, {count} frames decoded from {args.out} ({meta['fps']:g} fps, {args.out.stat().st_size / 1e6:.2f} MB)")
    print(f"wall time: {total:.1f} s (target < {TARGET_SECONDS:.0f} s): {'ok' if total < TARGET_SECONDS else 'MISSED'}")
    print(f"peak memory: {peak_mb():.0f} MB (before rendering {before:.0f} MB; target < {TARGET_MB:.0f} MB): "
          f"{'ok' if peak_mb() < TARGET_MB else 'MISSED'}")  # fmt: skip
    in_frame = robot_pixels(first) > 0 and robot_pixels(last) > 0
    print(f"robot in the first and last frames ({robot_pixels(first)} and {robot_pixels(last)} pixels, after {distance:.0f} m): "
          f"{'yes' if in_frame else 'NO'}")  # fmt: skip


if __name__ == "__main__":
    main()
