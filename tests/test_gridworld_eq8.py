"""The grid-world Eq. 8 re-run's store and report (examples/gridworld_eq8.py, issue 27): outcomes, clustered intervals, sealing."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from learners.experiments.bench import canonical_sha256
from learners.experiments.runs import RunsFailed

SCRIPT = Path(__file__).resolve().parent.parent / "examples" / "gridworld_eq8.py"


@pytest.fixture(scope="module")
def eq8():
    spec = importlib.util.spec_from_file_location("gridworld_eq8", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    del sys.modules[spec.name]


def record(successes: str, controls: str | None = None) -> dict:
    """A run whose policy reached the goal at the evaluations marked x (250, 500, ..., 2000 updates)."""
    history = []
    for k, mark in enumerate(successes, 1):
        row = {"step": 250 * k, "success_rate": float(mark == "x")}
        if controls is not None:
            row["joint_greedy_success_rate"] = float(controls[k - 1] == "x")
        history.append(row)
    return {"part": "random-100", "variant": "CAST-BCQ (joint)", "dataset_seed": 2, "goal_episodes": 1, "history": history}


def test_outcomes_are_reached_at_1000_at_2000_and_held(eq8):
    assert eq8.outcomes(record("..xx....")) == (True, False, False)  # found by 1000 updates, lost by 2000
    assert eq8.outcomes(record("....xxxx")) == (False, True, True)  # a late success that holds to the end
    assert eq8.outcomes(record(".x.xxxxx")) == (True, True, False)  # lost once after its first success: not held
    assert eq8.outcomes(record("....xxxx", controls="xxxxxxx.")) == (False, True, True)
    assert eq8.outcomes(record("....xxxx", controls="xxxxxxx."), "joint_greedy_") == (True, False, False)
    assert eq8.outcomes(record("xxxxxxxx"), "joint_greedy_") is None  # a control the run did not log


def test_intervals_pool_runs_and_resample_whole_datasets(eq8):
    assert eq8.clustered_interval({0: [True, True], 3: [True]}) == (1.0, 1.0, 1.0)
    # two datasets, one all successes and one all failures: resamples give 1, 1/2 or 0
    assert eq8.clustered_interval({0: [True, True], 1: [False, False]}) == (0.5, 0.0, 1.0)
    # the point estimate pools runs (1 of 4), it is not the mean of the datasets' rates (1/2)
    fraction, low, high = eq8.clustered_interval({0: [True], 1: [False, False, False]})
    assert fraction == 0.25 and (low, high) == (0.0, 1.0)
    assert eq8.cell({0: [(True, False, False), (True, True, True)], 1: [(False, False, False)]}, 0) == "2/3 (0.67 [0.00, 1.00])"


def test_the_report_refuses_an_edited_run_file(eq8, tmp_path, monkeypatch):
    monkeypatch.setattr(eq8, "RESULTS", tmp_path)
    sealed = record("..xxxxxx")
    sealed["sha256"] = canonical_sha256(sealed)
    path = tmp_path / "store" / "random-100" / "cast-bcq-joint" / "data2-seed0.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(sealed))
    assert eq8.read_store() == [sealed]
    sealed["history"][0]["success_rate"] = 1.0
    path.write_text(json.dumps(sealed))
    with pytest.raises(SystemExit, match="edited after it was written"):
        eq8.read_store()


def test_a_failed_run_does_not_keep_the_next_part_from_running(eq8, tmp_path, monkeypatch):
    monkeypatch.setattr(eq8, "RESULTS", tmp_path)
    attempted = []

    def run_part(part, workers, scratch):
        attempted.append(part)
        if part == "random-100":
            raise RunsFailed("1 of 3 runs failed (I-ICQ on cliffnav/random-v0 seed 0: boom)")
        return 0

    monkeypatch.setattr(eq8, "run_part", run_part)
    monkeypatch.setattr(sys, "argv", ["gridworld_eq8.py", "--parts", "random-100", "random-1000", "--scratch", str(tmp_path / "runs")])
    with pytest.raises(SystemExit, match="error: random-100: 1 of 3 runs failed"):
        eq8.main()
    assert attempted == ["random-100", "random-1000"]
    assert (tmp_path / "results.md").is_file()  # the report of what is stored is written all the same


def test_paired_rows_count_who_held_and_resample_the_differences_by_dataset(eq8):
    def run(variant, dataset_seed, seed, successes, controls=None):
        return {**record(successes, controls), "variant": variant, "dataset_seed": dataset_seed, "seed": seed}

    runs = [
        run("CAST-BCQ (joint)", 2, 0, "....xxxx", controls="xxxxxxxx"),
        run("CAST-BCQ (joint)", 3, 0, "........", controls="........"),
        run("CAST-BCQ (joint)", 3, 1, "..xxxxxx", controls="xxxxxxxx"),
        run("BCQ (centralized)", 2, 0, "........"),
        run("BCQ (centralized)", 3, 0, "xxxxxxxx"),
        run("BCQ (centralized)", 3, 1, "xxxxxxxx"),
        run("I-BCQ", 4, 0, "xxxxxxxx"),  # no CAST-BCQ run on this dataset: nothing to pair with
    ]
    lines = eq8.paired_lines(runs, "CAST-BCQ (joint)", eq8.PARTS["random-100"])
    # differences by dataset: {2: [+1], 3: [-1, 0]}, pooled mean 0; resamples of the two datasets give 1, 0 or -1/2
    assert lines[-3:] == [
        "| CAST-BCQ (joint), joint-greedy | 3 | 2 | 0 | 0 | +0.00 [+0.00, +0.00] | +0.00 [+0.00, +0.00] |",
        "| BCQ (centralized) | 3 | 1 | 1 | 1 | +0.00 [-0.50, +1.00] | +0.00 [-0.50, +1.00] |",
        "",
    ]
    assert not any(line.startswith(("| CAST-BCQ (policy)", "| I-BCQ")) for line in lines)
