"""Run folders loaded back (`learners.load_run`), `ma-offline evaluate --video`, `evaluate(record=)`."""

import json

import numpy as np
import pettingzoo
import pytest
from typer.testing import CliRunner

import learners
import ma_offline_envs
from ma_offline_envs.cli import app
from ma_offline_envs.video import read_video

runner = CliRunner()


def decoded_frames(path):
    meta, frames = read_video(path)
    return meta, sum(1 for frame in frames if frame.shape == (*meta["size"][::-1], 3))


def episode_length(policy, env_id, seed):
    env = pettingzoo.make("parallel", env_id)
    observations, _ = env.reset(seed=seed)
    steps = 0
    while env.agents:
        observations, *_ = env.step(policy.act(observations))
        steps += 1
    return steps


@pytest.fixture
def run_dir(tmp_path):
    out = tmp_path / "run"
    result = runner.invoke(
        app, ["train", "cast-bcq", "cliffnav/random-v0", "--steps", "6", "--eval-every", "3", "--eval-episodes", "1", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    return out


def test_trained_run_loads_back_and_evaluate_writes_a_playable_mp4(run_dir, tmp_path):
    learner = learners.load_run(run_dir)
    dataset = ma_offline_envs.load_dataset("cliffnav/random-v0", progress=False)
    trained = learners.make("cast-bcq", learners.LearnerSpec.from_dataset(dataset), seed=0)
    trained.load_state_dict(learners.read_run(run_dir).learner.state_dict())
    observations = {agent: np.array([0, 0]) for agent in dataset.agents}
    assert learner.act(observations) == trained.act(observations)

    video = tmp_path / "policy.mp4"
    result = runner.invoke(app, ["evaluate", str(run_dir), "--episodes", "2", "--video", str(video)])
    assert result.exit_code == 0, result.output
    assert "cast-bcq at step 6" in result.output and "return" in result.output
    meta, frames = decoded_frames(video)
    assert frames == episode_length(learner, dataset.pettingzoo_env_id, seed=0) + 1  # the first state, then one per step
    assert meta["fps"] == pytest.approx(4)


def test_a_run_of_the_python_api_loads_back_too(tmp_path):
    dataset = ma_offline_envs.load_dataset("cliffnav/random-v0", progress=False)
    learner = learners.make("i-bcq", learners.LearnerSpec.from_dataset(dataset), seed=1, lr=0.003)
    learners.train(learner, dataset, learners.TrainConfig(steps=2, eval_every=2, eval_episodes=1, seed=1), learner_name="i-bcq",
                   out_dir=tmp_path / "run")  # fmt: skip
    loaded = learners.read_run(tmp_path / "run")
    assert loaded.learner_name == "i-bcq" and loaded.step == 2 and loaded.learner.config.lr == 0.003
    observations = {agent: np.array([1, 2]) for agent in dataset.agents}
    assert loaded.learner.act(observations) == learner.act(observations)


def test_missing_and_foreign_runs_are_clear_errors(run_dir, tmp_path):
    with pytest.raises(learners.RunFolderError, match="no run folder"):
        learners.load_run(tmp_path / "nowhere")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "config.json").write_text(json.dumps({"lr": 0.1}))
    with pytest.raises(learners.RunFolderError, match="run_identity"):
        learners.load_run(tmp_path / "foreign")
    (run_dir / "checkpoint.pt").rename(tmp_path / "checkpoint.pt")
    with pytest.raises(learners.RunFolderError, match="no checkpoint.pt"):
        learners.load_run(run_dir)
    result = runner.invoke(app, ["evaluate", str(tmp_path / "nowhere")])
    assert result.exit_code == 1 and "error:" in result.output and "no run folder" in result.output


def test_learner_load_of_a_run_checkpoint_says_to_use_load_run(run_dir):
    dataset = ma_offline_envs.load_dataset("cliffnav/random-v0", progress=False)
    learner = learners.make("cast-bcq", learners.LearnerSpec.from_dataset(dataset), seed=0)
    with pytest.raises(learners.CheckpointError, match="load_run"):
        learner.load(run_dir / "checkpoint.pt")


def test_evaluate_records_a_mujoco_episode_with_the_tracking_camera(tmp_path):
    class Still:
        def act(self, observations):
            return {agent: np.zeros(3, np.float32) for agent in observations}

    path = tmp_path / "still.gif"
    result = learners.evaluate(
        Still(), "ma_offline_envs/HalfCheetah-2x3-v0", episodes=2, env_kwargs={"max_cycles": 6}, record=path,
        record_options={"width": 48, "height": 32, "every": 2, "label": "still"},
    )  # fmt: skip
    assert len(result.returns) == 2
    meta, frames = decoded_frames(path)
    assert frames == 4 and meta["size"] == (48, 32)  # steps 0, 2, 4, 6
    with pytest.raises(ValueError, match="record_options"):
        learners.evaluate(Still(), "ma_offline_envs/HalfCheetah-2x3-v0", episodes=1, record=path, record_options={"zoom": 2})


def test_one_video_per_learner_for_a_study(run_dir, tmp_path):
    from learners.experiments.runs import Run
    from learners.experiments.videos import write_run_videos

    train = learners.TrainConfig(steps=6)
    runs = [
        Run("random-100", "CAST-BCQ", "cast-bcq", {}, "cliffnav/random-v0", None, 0, str(run_dir), train),
        Run("random-100", "CAST-BCQ", "cast-bcq", {}, "cliffnav/random-v0", None, 1, str(tmp_path / "never-ran"), train),
    ]
    assert write_run_videos(runs, tmp_path / "study", suffix=".gif") == [tmp_path / "study" / "video-random-100-cast-bcq.gif"]
    assert decoded_frames(tmp_path / "study" / "video-random-100-cast-bcq.gif")[1] > 1


def test_evaluate_has_help():
    result = runner.invoke(app, ["evaluate", "--help"])
    assert result.exit_code == 0 and "--video" in result.output and "run_dir" in result.output.lower()
