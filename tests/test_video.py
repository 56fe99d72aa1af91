"""Videos: the streaming writer, headless OpenGL, the tracking camera, dataset renders."""

import subprocess

import mujoco
import numpy as np
import pettingzoo
import pytest
from typer.testing import CliRunner

import ma_offline_envs
from ma_offline_envs import video
from ma_offline_envs.behavior import load_policy
from ma_offline_envs.cli import app
from ma_offline_envs.replay import ReplayView, pick_episode, replay_frames
from ma_offline_envs.video import MujocoFrames, VideoWriter, behavior_label, label_frame, read_video

runner = CliRunner()


def frame_count(path):
    meta, frames = read_video(path)
    return meta, sum(1 for _ in frames)


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_writer_streams_frames_that_decode_back(tmp_path, suffix):
    colors = [(255, 0, 0), (0, 255, 0), (0, 0, 255)] * 3
    path = tmp_path / f"clip{suffix}"
    with VideoWriter(path, fps=10) as clip:
        for color in colors:
            clip.write(np.full((24, 33, 3), color, dtype=np.uint8))  # odd width: padded for H.264
    meta, frames = read_video(path)
    decoded = list(frames)
    assert len(decoded) == len(colors) and meta["fps"] == pytest.approx(10, rel=0.05)
    for frame, color in zip(decoded, colors, strict=True):
        assert np.abs(frame[12, 16].astype(int) - color).max() < 40


def test_writer_rejects_what_it_cannot_write(tmp_path):
    with pytest.raises(ValueError, match="mp4"):
        VideoWriter(tmp_path / "x.avi", fps=10)
    with pytest.raises(ValueError, match="fps"):
        VideoWriter(tmp_path / "x.mp4", fps=0)
    with VideoWriter(tmp_path / "x.mp4", fps=10) as clip:
        clip.write(np.zeros((16, 16, 3), np.uint8))
        with pytest.raises(ValueError, match="size"):
            clip.write(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ValueError, match="no frames"):
        VideoWriter(tmp_path / "empty.mp4", fps=10).close()


def test_headless_backend_is_found_here_and_its_absence_names_the_package(monkeypatch):
    monkeypatch.setattr(video, "_backend", None)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    assert video.headless_gl_backend() in ("egl", "osmesa")  # the render tests below run, never skip

    monkeypatch.setattr(video, "_backend", None)
    failed = subprocess.CompletedProcess([], 1, "", "ImportError: libOSMesa.so: cannot open shared object file")
    monkeypatch.setattr(video.subprocess, "run", lambda *args, **kwargs: failed)
    with pytest.raises(video.HeadlessGLError, match="apt-get install -y libosmesa6"):
        video.headless_gl_backend()
    monkeypatch.setattr(video, "_backend", None)  # the next test probes again


def robot_pixels(frame):
    """HalfCheetah's body is brown (MuJoCo's "self" material): red well above blue; the floor and sky are not."""
    rgb = frame.astype(int)
    return int(((rgb[..., 0] - rgb[..., 2] > 40) & (rgb[..., 0] > rgb[..., 1])).sum())


def test_tracking_camera_keeps_the_running_cheetah_in_frame():
    env = pettingzoo.make("parallel", "ma_offline_envs/HalfCheetah-2x3-v0")
    inner = env.unwrapped
    robot = inner.mamujoco_env.single_agent_env.unwrapped
    env.reset(seed=0)
    tracking = MujocoFrames(robot.model, robot.data, 80, 60)
    fixed = MujocoFrames(robot.model, robot.data, 80, 60, camera=None)
    mujoco.mjv_defaultFreeCamera(robot.model, fixed.camera)  # a camera that stays where the robot started
    fixed.camera.lookat[:] = robot.data.qpos[0], 0, 0
    fixed.camera.distance = 4
    assert tracking.camera_name == "track"
    first, first_fixed = tracking(), fixed()
    expert = load_policy("halfcheetah", "expert")
    for _ in range(300):
        action = expert.mean_action(env.state()[None])[0].astype(np.float32)
        env.step({a: v.astype(np.float32) for a, v in inner.map_global_action_to_local_actions(action).items()})
    assert robot.data.qpos[0] > 10  # it ran far off the fixed camera's view
    last, last_fixed = tracking(), fixed()
    tracking.close()
    fixed.close()
    env.close()
    assert robot_pixels(first) > 50 and robot_pixels(last) > 50  # about 110 of 4800 pixels at 80x60
    assert robot_pixels(first_fixed) > 30 and robot_pixels(last_fixed) == 0  # without tracking, the robot is gone


def test_unknown_camera_lists_the_cameras():
    env = pettingzoo.make("parallel", "ma_offline_envs/Hopper-3x1-v0")
    robot = env.unwrapped.mamujoco_env.single_agent_env.unwrapped
    with pytest.raises(ValueError, match="'track'"):
        MujocoFrames(robot.model, robot.data, 16, 16, camera="overhead")


def test_labels_say_which_agent_behaved_how():
    assert behavior_label({"agent_0": "medium", "agent_1": "expert"}) == "agent_0: medium, agent_1: expert"
    assert behavior_label({"agent_0": "expert", "agent_1": "expert"}) is None  # nothing to tell apart
    frame = np.full((120, 160, 3), 200, np.uint8)
    labelled = label_frame(frame, "agent_0: medium")
    assert labelled.shape == frame.shape and not np.array_equal(labelled[:10], frame[:10])
    assert np.array_equal(labelled[-60:], frame[-60:])


def test_render_picks_an_informative_grid_world_episode_and_streams_a_video(tmp_path):
    dataset = ma_offline_envs.load_dataset("cliffnav/random-v0", progress=False)
    chosen = pick_episode(dataset)
    assert dataset.episode_lengths[chosen] == dataset.episode_lengths.max() > 1  # not a one-step fall
    frames = replay_frames(dataset, dataset.episode(chosen))
    assert next(frames).dtype == np.uint8  # a generator: frames are made as they are asked for
    frames.close()

    out = tmp_path / "episode.mp4"
    result = runner.invoke(app, ["render", "cliffnav/random-v0", "--out", str(out)])
    assert result.exit_code == 0, result.output
    meta, count = frame_count(out)
    assert count == dataset.episode_lengths[chosen] + 1 and meta["fps"] == pytest.approx(4)  # cliff_nav's render_fps
    gif = tmp_path / "e.gif"
    result = runner.invoke(app, ["render", "cliffnav/random-v0", "--out", str(gif), "--every", "3", "--max-steps", "9", "--fps", "2"])
    assert result.exit_code == 0, result.output
    assert frame_count(gif)[1] == 4  # steps 0, 3, 6, 9
    wrong = runner.invoke(app, ["render", "cliffnav/random-v0", "--out", str(gif), "--camera", "track"])
    assert wrong.exit_code == 1 and "MuJoCo" in wrong.output


def test_replay_view_checks_its_numbers():
    with pytest.raises(ValueError, match="every"):
        ReplayView(every=0)
    with pytest.raises(ValueError, match="max_steps"):
        ReplayView(max_steps=0)


def write_tiny_mujoco_dataset(root):
    from gymnasium import spaces

    from ma_offline_envs.data import storage
    from ma_offline_envs.data.collect import rollout

    env = pettingzoo.make("parallel", "ma_offline_envs/HalfCheetah-2x3-v0", max_cycles=20)
    agents = list(env.possible_agents)

    def policy(_obs, rng):
        return {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in agents}

    episodes = [rollout(env, policy, seed, {"agent_0": "medium", "agent_1": "expert"}, seed) for seed in range(2)]
    storage.write_dataset(
        "test/cheetah-v0",
        episodes,
        env_id="ma_offline_envs/HalfCheetah-2x3-Joint-v0",
        pettingzoo_env_id="ma_offline_envs/HalfCheetah-2x3-v0",
        algorithm_name="uniform-random",
        description="test data",
        ref_min_score=0.0,
        ref_max_score=100.0,
        state_space=spaces.Box(-np.inf, np.inf, env.state_space.shape),
        default_actions={a: np.zeros(env.action_space(a).shape).tolist() for a in agents},
        recipe={"id": "test/cheetah-v0"},
        root=root,
    )


def test_mujoco_episode_renders_with_behavior_labels(minari_root, tmp_path):
    write_tiny_mujoco_dataset(minari_root)
    out = tmp_path / "cheetah.mp4"
    result = runner.invoke(app, ["render", "test/cheetah-v0", "--out", str(out), "--every", "5", "--width", "64", "--height", "48"])
    assert result.exit_code == 0, result.output
    meta, count = frame_count(out)
    # steps 0, 5, ..., 20; HalfCheetah's 20 fps over --every 5, so the video keeps real time
    assert count == 5 and meta["size"] == (64, 48) and meta["fps"] == pytest.approx(20 / 5)

    dataset = ma_offline_envs.load_dataset("test/cheetah-v0")
    episode = dataset.episode(0)
    view = dict(max_steps=3, width=96, height=72)
    labelled = list(replay_frames(dataset, episode, ReplayView(**view)))
    plain = list(replay_frames(dataset, episode, ReplayView(**view, label=False)))
    assert len(labelled) == 4
    assert not np.array_equal(labelled[-1][:6], plain[-1][:6]) and np.array_equal(labelled[-1][-30:], plain[-1][-30:])
