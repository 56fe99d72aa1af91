from typer.testing import CliRunner

from ma_offline_envs import load_dataset
from ma_offline_envs.cli import app

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, list(args))


def test_help_everywhere():
    commands = [
        [],
        ["list"],
        ["show"],
        ["build"],
        ["render"],
        ["check-env"],
        ["demo"],
        ["envs"],
        ["delete"],
        ["learners"],
        ["train"],
        ["compare-gridworld"],
        ["sweep"],
        ["evaluate"],
        ["create"],
        ["doctor"],
    ]
    for command in commands:
        result = invoke(*command, "--help")
        assert result.exit_code == 0 and "Usage" in result.output


def test_list_then_build_then_show():
    assert "cliffnav/random-v0" in invoke("list").output
    built = invoke("build", "cliffnav/random-v0", "--seed", "1", "--seed", "2")
    assert built.exit_code == 0, built.output
    assert "random-seed1-v0" in built.output and "random-seed2-v0" in built.output
    shown = invoke("show", "cliffnav/random-seed2-v0")
    assert shown.exit_code == 0, shown.output
    for field in ("agents", "episodes / transitions", "return", "behavior", "sha256", "Discrete(3)"):
        assert field in shown.output


def test_show_counts_match_the_dataset():
    shown = invoke("show", "cliffnav/random-v0")
    dataset = load_dataset("cliffnav/random-v0")
    assert f"{dataset.num_episodes} / {dataset.num_transitions}" in shown.output


def test_unknown_dataset_exits_1_with_a_suggestion():
    result = invoke("show", "cliffnav/randm-v0")
    assert result.exit_code == 1
    assert "Did you mean" in result.output


def test_show_without_build_does_not_build():
    result = invoke("show", "cliffnav/random-1000-v0", "--no-build")
    assert result.exit_code == 1 and "unknown dataset" in result.output


def test_check_env_passes_on_the_grid_world():
    result = invoke("check-env", "ma_offline_envs/cliff_nav-v0", "--cycles", "50")
    assert result.exit_code == 0, result.output
    assert result.output.count("pass") >= 8 and "FAIL" not in result.output


def test_check_env_unknown_id():
    assert invoke("check-env", "ma_offline_envs/nothing-v0").exit_code == 1


def test_render_png_and_gif(tmp_path):
    png = invoke("render", "cliffnav/random-v0", "--pick", "longest", "--out", str(tmp_path / "e.png"))
    gif = invoke("render", "cliffnav/random-v0", "--episode", "0", "--out", str(tmp_path / "e.gif"))
    assert png.exit_code == 0 and gif.exit_code == 0, png.output + gif.output
    assert (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "e.gif").read_bytes()[:3] == b"GIF"
    assert invoke("render", "cliffnav/random-v0", "--episode", "1000").exit_code == 1


def test_demo_is_the_main_job(tmp_path):
    result = invoke("demo", "--out", str(tmp_path), "--steps", "20", "--seeds", "1", "--workers", "1")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "cliffnav-random-v0-longest-episode.png").exists()
    for name in ("results.md", "results.csv", "curves-random-1000.png"):  # the short demo: 1000 random episodes
        assert (tmp_path / "gridworld" / name).exists()
    assert all(name in result.output for name in ("CAST-BCQ", "BCQ (centralized)", "I-BCQ", "I-ICQ"))
    assert "CAST-BCQ w/o CSAA" not in result.output  # the ablations are --full's
    assert f"plot:  {tmp_path / 'gridworld' / 'curves-random-1000.png'}" in result.output.splitlines()


def test_learner_commands(tmp_path):
    listed = invoke("learners")
    assert all(name in listed.output for name in ("cast-bcq", "bcq", "i-bcq", "i-icq"))
    run = tmp_path / "run"
    args = ["train", "i-bcq", "cliffnav/random-v0", "--out", str(run), "--steps", "40", "--eval-every", "20", "--eval-episodes", "1"]
    result = invoke(*args)
    assert result.exit_code == 0, result.output
    assert (run / "checkpoint.pt").exists() and len((run / "progress.csv").read_text().splitlines()) == 3
    assert invoke("train", "nope", "cliffnav/random-v0").exit_code == 1
    assert invoke("train", "i-bcq", "cliffnav/random-v0", "--hyper", '{"lr": -1, "bogus": 1}').exit_code == 1
    assert invoke("compare-gridworld", "--seeds", "0").exit_code == 1


def test_delete():
    invoke("build", "cliffnav/random-v0")
    assert invoke("delete", "cliffnav/random-v0").exit_code == 0
    assert invoke("delete", "cliffnav/random-v0").exit_code == 1


def test_compare_gridworld_films_each_learner(tmp_path):
    args = ["--out", str(tmp_path), "--seeds", "1", "--steps", "4", "--eval-every", "2", "--eval-episodes", "1", "--workers", "1"]
    result = invoke("compare-gridworld", *args, "--videos")
    assert result.exit_code == 0, result.output
    videos = sorted(p.name for p in tmp_path.glob("video-*.gif"))
    assert "video-random-1000-cast-bcq.gif" in videos and all((tmp_path / v).read_bytes()[:3] == b"GIF" for v in videos)
