"""Sweeps on Ray give the same results as the local process pool, isolate failures and resume (issue 13)."""

import dataclasses
import json
from pathlib import Path

import pytest

from learners.common.training import TrainConfig
from learners.experiments.runs import ERROR_LOG, Run, RunsFailed, execute_all

pytest.importorskip("ray")
pytestmark = pytest.mark.xdist_group("ray")  # one worker, one Ray instance for the module

ID = "cliffnav/random-v0"


def grid_runs(out: Path, hyperparameters=None) -> list[Run]:
    """Four small grid-world runs: two learners x two seeds."""
    runs = []
    for label, learner in (("I-BCQ", "i-bcq"), ("BCQ", "bcq")):
        for seed in range(2):
            config = TrainConfig(steps=30, eval_every=15, eval_episodes=2, seed=seed)
            hyper = (hyperparameters or {}).get((learner, seed), {})
            runs.append(Run("g", label, learner, hyper, ID, None, seed, str(out / learner / f"seed{seed}"), config))
    return runs


def table(results) -> list[tuple]:
    return [(r["label"], r["seed"], r["final_return"], r["final_success"], tuple(map(tuple, r["curve"]))) for r in results]


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance with 2 CPUs for the module (starting one takes seconds).

    Its workers at the driver's priority: Ray starts them at nice 15, where any other
    load on a 2-core machine starves them (beside two busy processes this module took
    about 600 s instead of about 90 s).
    """
    import ray

    with pytest.MonkeyPatch.context() as env:
        env.setenv("RAY_worker_niceness", "0")
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


def test_ray_and_the_process_pool_give_identical_tables(tmp_path, ray_instance):
    local = list(execute_all(grid_runs(tmp_path / "local"), workers=2, progress=False))
    on_ray = list(execute_all(grid_runs(tmp_path / "ray"), workers=2, progress=False, backend="ray"))
    assert len(local) == 4 and table(local) == table(on_ray)


def test_a_failed_run_is_reported_and_a_rerun_completes_only_it(tmp_path, ray_instance, capsys):
    broken = {("bcq", 1): {"no_such_hyperparameter": 1}}
    with pytest.raises(RunsFailed, match="1 of 4 runs failed .*BCQ on cliffnav/random-v0 seed 1"):
        list(execute_all(grid_runs(tmp_path, broken), workers=2, progress=False, backend="ray"))
    log = tmp_path / "bcq" / "seed1" / ERROR_LOG
    assert "Traceback" in log.read_text() and "no_such_hyperparameter" in log.read_text()
    finished = {p: p.stat().st_mtime_ns for p in tmp_path.glob("*/seed*/checkpoint.pt")}
    assert len(finished) == 3

    results = list(execute_all(grid_runs(tmp_path), workers=2, progress=False, backend="ray"))
    assert len(results) == 4
    assert all(p.stat().st_mtime_ns == stamp for p, stamp in finished.items())  # finished runs were not redone
    assert (tmp_path / "bcq" / "seed1" / "checkpoint.pt").exists()


def test_sweep_command_on_ray(tmp_path, ray_instance, minari_root):
    from test_sweep import DATASET, write_tiny_dataset

    from learners.experiments.sweep import SweepConfig, run_sweep

    write_tiny_dataset(minari_root)
    config = SweepConfig(
        learners=("i-bcq",), datasets=(DATASET,), seeds=2, steps=2, eval_every=2, eval_episodes=1, ablations_on=None, workers=2
    )
    local = run_sweep(tmp_path / "local", config, progress=False)
    ray_config = dataclasses.replace(config, backend="ray")
    on_ray = run_sweep(tmp_path / "ray", ray_config, progress=False)
    assert (tmp_path / "local" / "results.csv").read_text() == (tmp_path / "ray" / "results.csv").read_text()
    assert json.loads((tmp_path / "ray" / "sweep.json").read_text())["config"]["backend"] == "ray"
    assert [r["final_return"] for r in local] == [r["final_return"] for r in on_ray]
