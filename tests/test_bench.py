"""The pre-registered benchmark harness on a tiny protocol: order, resume, the store's checks, the statistics, the report."""

import json
import re
import time
import warnings
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import learners
import ma_offline_envs
from learners.common.training import TrainConfig, train
from learners.experiments import bench, stats
from ma_offline_envs.cli import app

DATASET = "test/hopper-3x1/tiny-v0"
TINY = {
    "name": "tiny",
    "preset": "cpu",
    "train": {"steps": 4, "batch_size": 8, "eval_every": 2, "eval_episodes": 1, "final_eval_from": 2, "final_eval_episodes": 1},
    "learners": {
        "CAST-BCQ": {
            "learner": "cast-bcq",
            "hyperparameters": {},
            "requires": {"partners": "joint"},
            "controls": ["vae_mode", "joint_greedy"],
        },
        "BC": {"learner": "bc", "hyperparameters": {}},
        "BC again": {"learner": "bc", "hyperparameters": {}},
    },
    "groups": [
        {"role": "decisive", "datasets": [DATASET], "seeds": 2, "learners": ["CAST-BCQ", "BC"]},
        {"role": "arm", "datasets": [DATASET], "seeds": 1, "learners": ["BC again"]},
    ],
    "order": ["seed", "group", "dataset", "learner"],
    "score": {"column": "return_mean", "last_evaluations": 2},
    "statistics": {"confidence": 0.95, "bootstrap_resamples": 2000, "bootstrap_seed": 0},
    "decision": {"role": "decisive", "method": "CAST-BCQ", "baselines": ["BC"], "lower_bound_above": 0.5},
    "paper_table2": {DATASET: {"CAST-BCQ": 1234.5}},
}
ORDER = [("CAST-BCQ", 0), ("BC", 0), ("BC again", 0), ("CAST-BCQ", 1), ("BC", 1)]


def write_tiny_dataset() -> None:
    """Four random Hopper 3x1 episodes of at most 20 steps; evaluation runs in the same short episodes."""
    scores = {"ref_min_score": 0.0, "ref_max_score": 100.0}
    hopper = "ma_offline_envs/Hopper-3x1-v0"
    short = {"max_cycles": 20}
    ma_offline_envs.create_dataset(DATASET, hopper, "random", episodes=4, env_kwargs=short, reference_scores=scores, progress=False)


def write_protocol(folder, spec=TINY, amended=None):
    text = "# Tiny protocol\n\nWords.\n\n```json\n" + json.dumps(spec, indent=1) + "\n```\n"
    if amended is not None:
        text += "\n## Amendments\n\n### 2026-12-22: more seeds\n\n```json\n" + json.dumps(amended, indent=1) + "\n```\n"
    path = folder / "PROTOCOL.md"
    path.write_text(text)
    return path


def fake_record(protocol, cell, returns, controls=None):
    """A store record as `run_cell` writes it, with chosen evaluated returns (one per evaluation)."""
    steps = range(2, 2 * len(returns) + 1, 2)
    nan = float("nan")
    rows = [
        {"step": s, "eval_episodes": 1, "return_mean": r, "return_std": 0.0, "success_rate": nan}
        for s, r in zip(steps, returns, strict=True)
    ]
    for name, values in (controls or {}).items():
        for row, value in zip(rows, values, strict=True):
            row[f"{name}_return_mean"] = value
    return {
        "format": bench.STORE_FORMAT,
        "protocol": {"name": protocol.name, "sha256": protocol.sha256},
        "cell": cell.summary(),
        "preset": protocol.spec["preset"],
        "hyperparameters": cell.hyperparameters,
        "learner_config": {},
        "train": {**protocol.spec["train"], "seed": cell.seed, "eval_seed": 10_000, "controls": "final"},
        "dataset": {"id": cell.dataset, "sha256": "ab" * 32, "ref_min_score": 0.0, "ref_max_score": 100.0},
        "evaluations": rows,
        "cpu_seconds": 10.0,
        "wall_seconds": 11.0,
        "timed_from_step": 0,
        "cpu_model": "test CPU",
        "versions": {},
        "git": {"commit": None, "dirty": None},
        "finished": "2026-12-21T00:00:00+00:00",
    }


def test_protocol_orders_cells_seed_major_and_the_last_json_block_is_in_force(tmp_path):
    protocol = bench.read_protocol(write_protocol(tmp_path))
    assert [(c.name, c.seed) for c in protocol.cells] == ORDER
    assert [c.role for c in protocol.cells] == ["decisive", "decisive", "arm", "decisive", "decisive"]
    amended = bench.read_protocol(write_protocol(tmp_path, amended={**TINY, "name": "tiny-amended"}))
    assert amended.name == "tiny-amended" and amended.sha256 != protocol.sha256
    bad = tmp_path / "bad"
    bad.mkdir()
    with pytest.raises(bench.ProtocolError, match="names learner 'Nobody'"):
        bench.read_protocol(write_protocol(bad, {**TINY, "groups": [{**TINY["groups"][0], "learners": ["Nobody"]}]}))


def test_dry_run_lists_the_cells_in_order_with_projections(tmp_path):
    path = write_protocol(tmp_path, {**TINY, "projection": {"updates_per_cpu_second": {"bc": {"hopper-3x1": 4.0}}}})
    result = CliRunner().invoke(app, ["bench", "run", str(path), "--dry-run"])
    assert result.exit_code == 0, result.output
    rows = [line.split() for line in result.output.splitlines() if line.strip()[:1].isdigit()]
    assert [(" ".join(r[3:-4]), int(r[-4])) for r in rows] == ORDER
    hours = {(" ".join(r[3:-4]), int(r[-4])): r[-3] for r in rows}
    assert hours[("BC", 0)] == hours[("BC again", 0)] == "0.00" and hours[("CAST-BCQ", 0)] == "?"  # bc: 4 updates at 4/s
    assert "cells without a rate: 2" in result.output


def test_dry_run_scales_the_protocol_rates_by_the_stored_runs_host(tmp_path):
    path = write_protocol(tmp_path, {**TINY, "projection": {"updates_per_cpu_second": {"bc": {"hopper-3x1": 4.0}}}})
    protocol = bench.read_protocol(path)
    (bc,) = [cell for cell in protocol.cells if (cell.name, cell.seed) == ("BC", 0)]
    bench.write_record(tmp_path / "store", bc, fake_record(protocol, bc, [1.0, 2.0]))  # 10 CPU-s where the rate says 1
    result = CliRunner().invoke(app, ["bench", "run", str(path), "--dry-run"])
    assert result.exit_code == 0, result.output
    row = re.compile(r"\s*\d+\s+\S+\s+\S+\s+(.+?)\s+(\d+)\s+\S+\s+(.+)")  # #, role, dataset, learner, seed, core-h, source
    source = {(m[1], int(m[2])): m[3] for line in result.output.splitlines() if (m := row.fullmatch(line))}
    # the same entry's stored run gives its seconds; another entry's rate is scaled by the stored run's 10 / 1
    assert source == {
        ("CAST-BCQ", 0): "no rate",
        ("BC again", 0): "protocol rate x 10.00 (stored runs)",
        ("CAST-BCQ", 1): "no rate",
        ("BC", 1): "measured (1 run)",
    }
    assert "cells without a rate: 2" in result.output  # CAST-BCQ's: no rate, no run of its own


def test_projection_scales_the_runs_of_other_hosts_to_this_one(tmp_path):
    rates = {"bc": {"hopper-3x1": 4.0}, "cast-bcq": {"hopper-3x1": 4 / 100}}  # a run: 1 CPU-s for BC, 100 for CAST-BCQ
    protocol = bench.read_protocol(write_protocol(tmp_path, {**TINY, "projection": {"updates_per_cpu_second": rates}}))
    cells = {(cell.name, cell.seed): cell for cell in protocol.cells}
    slow, fast = "Old CPU (family 23 model 1, 1996 MHz, avx2 fma)", "New CPU (family 26 model 2, 2596 MHz, avx512f avx2 fma)"
    records = {}
    for (name, seed), host, seconds in ((("BC", 0), slow, 10.0), (("BC again", 0), fast, 1.0)):  # the slow host: 10x the rate
        cell = cells[name, seed]
        records[cell.key] = {**fake_record(protocol, cell, [1.0, 2.0]), "cpu_model": host, "cpu_seconds": seconds}

    def projected(name, seed, host):
        seconds, source = bench.projected_seconds(protocol, cells[name, seed], records, host)
        return round(seconds, 6), source

    # BC ran on the slow host only; the fast host needs a tenth of its time (1 s against the same rate's 10 s)
    fast_later = fast.replace("2596 MHz", "2601 MHz")  # the same kind of host a few MHz apart
    assert projected("BC", 1, fast_later) == (1.0, "measured on other hosts (1 run) x 0.10 (this host)")
    assert projected("BC", 1, slow) == (10.0, "measured (1 run)")
    assert projected("BC", 1, "Unknown CPU") == (10.0, "measured (1 run)")  # no run here yet: the runs elsewhere, as they are
    # no run of CAST-BCQ anywhere: the rate, scaled by this host's runs, or by all where this host has none
    assert projected("CAST-BCQ", 0, fast) == (100.0, "protocol rate x 1.00 (this host)")
    assert projected("CAST-BCQ", 0, slow) == (1000.0, "protocol rate x 10.00 (this host)")
    assert projected("CAST-BCQ", 0, "Unknown CPU") == (550.0, "protocol rate x 5.50 (stored runs)")  # median of 10 and 1


def test_statistics_match_hand_computed_values():
    assert stats.iqm(np.arange(1.0, 9.0)) == 4.5  # 8 runs: cut 2 at each end, mean of 3, 4, 5, 6
    assert stats.iqm(np.array([1.0, 2.0, 9.0])) == 4.0  # 3 runs: nothing to cut
    assert stats.pooled_iqm([np.array([1.0, 2.0, 3.0, 4.0]), np.array([5.0, 6.0, 7.0, 8.0])]) == 4.5
    x, y = [np.array([1.0, 2.0, 3.0]), np.array([5.0, 6.0])], [np.array([0.0, 2.0, 4.0]), np.array([1.0, 2.0])]
    # task 1: pairs won 1 + (1 + a tie) + 2 = 4.5 of 9 -> 0.5; task 2: 4 of 4 -> 1; mean 0.75
    assert stats.probability_of_improvement(x, y) == 0.75
    assert stats.probability_of_improvement(y, x) == 0.25

    estimate = stats.improvement_estimate(x, y, resamples=2000, seed=3)
    assert estimate == stats.improvement_estimate(x, y, resamples=2000, seed=3)  # a fixed seed gives the same interval
    assert estimate.low <= estimate.value <= estimate.high and 0.0 <= estimate.low < estimate.high <= 1.0
    assert stats.improvement_estimate([np.array([5.0, 6.0])], [np.array([1.0, 2.0])]) == stats.Estimate(1.0, 1.0, 1.0)
    assert stats.mean_estimate(np.full(4, 7.0)) == stats.Estimate(7.0, 7.0, 7.0)

    # stratified: each task's runs are resampled within that task, so two constant tasks give a constant pooled mean
    pooled_mean = stats.bootstrap(lambda tasks: np.concatenate(tasks, axis=-1).mean(axis=-1), [np.zeros(3), np.full(3, 10.0)])
    assert pooled_mean == stats.Estimate(5.0, 5.0, 5.0)

    # the percentile interval of a mean of 400 evenly spread values: about mean +- 1.96 standard errors
    values = np.linspace(0.0, 1.0, 400)
    mean = stats.mean_estimate(values, resamples=4000, seed=0)
    half = 1.96 * values.std() / np.sqrt(len(values))
    assert (
        mean.value == pytest.approx(0.5)
        and mean.low == pytest.approx(0.5 - half, abs=0.005)
        and mean.high == pytest.approx(0.5 + half, abs=0.005)
    )

    value, low, high = stats.profile_band([np.array([10.0, 20.0]), np.array([30.0])], np.array([0.0, 15.0, 25.0, 40.0]), resamples=500)
    assert value.tolist() == [1.0, 0.75, 0.5, 0.0] and (low <= value).all() and (value <= high).all()


def test_a_tampered_or_misplaced_store_file_is_refused(tmp_path):
    protocol = bench.read_protocol(write_protocol(tmp_path))
    store = tmp_path / "store"
    first = protocol.cells[0]
    path = bench.write_record(store, first, fake_record(protocol, first, [10.0, 20.0]))
    assert path == store / "test-hopper-3x1-tiny-v0" / "cast-bcq-seed0.json"
    records, _ = bench.read_store(protocol, store)
    assert list(records) == [first.key] and records[first.key]["evaluations"][0]["success_rate"] is None  # NaN stored as null

    record = json.loads(path.read_text())
    record["evaluations"][1]["return_mean"] = 99.0
    path.write_text(json.dumps(record))
    with pytest.raises(bench.StoreError, match="does not match its sha256"):
        bench.read_store(protocol, store)
    result = CliRunner().invoke(app, ["bench", "report", str(protocol.path)])
    assert result.exit_code == 1 and "error:" in result.output and "sha256" in result.output

    path.unlink()
    other = protocol.cells[1]  # BC seed 0's record, filed under CAST-BCQ seed 0's name
    moved = bench.write_record(store, other, fake_record(protocol, other, [1.0, 2.0]))
    moved.rename(path)
    with pytest.raises(bench.StoreError, match="not the protocol's run of CAST-BCQ"):
        bench.read_store(protocol, store)


def test_report_lists_missing_cells_and_applies_the_decision_rule(tmp_path):
    protocol = bench.read_protocol(write_protocol(tmp_path))
    store = tmp_path / "store"
    returns = {("CAST-BCQ", 0): [40.0, 60.0], ("BC", 0): [10.0, 20.0], ("CAST-BCQ", 1): [70.0, 70.0]}
    for cell in protocol.cells:
        if (cell.name, cell.seed) in returns:
            controls = {"vae_mode": [5.0, 5.0]} if cell.name == "CAST-BCQ" else None
            bench.write_record(store, cell, fake_record(protocol, cell, returns[cell.name, cell.seed], controls))
    text = bench.write_report(protocol, store, tmp_path).read_text()
    assert "INTERIM: 3 of 5 cells in the store" in text
    assert "- BC again on test/hopper-3x1/tiny-v0 seed 0 (arm)" in text and "- BC on test/hopper-3x1/tiny-v0 seed 1 (decisive)" in text
    # CAST-BCQ's runs score 50 and 70, BC's one run 15: every pair won, so even the interval's lower bound is 1
    assert "INTERIM (1 decisive cells missing; 1-2 of 2 seeds per task and learner): on the runs so far" in text
    assert "the paper's claim **holds**" in text
    assert "- P(CAST-BCQ > BC) = 1.00 [1.00, 1.00]: lower bound above 0.5" in text
    # scores: CAST-BCQ 50 and 70 (mean 60), its VAE-mode control 5, BC 15; the paper's number beside ours
    assert "| CAST-BCQ | 2 | 60.0 | 1234.5 | 60.00 [50.00, 70.00] | 50.0, 70.0 |" in text
    assert "| CAST-BCQ [vae_mode] | 2 | 5.0 |  | 5.00 [5.00, 5.00] | 5.0, 5.0 |" in text
    assert "| BC | 1 | 15.0 |  | 15.00 [15.00, 15.00] | 15.0 |" in text
    assert "| CAST-BCQ [joint_greedy] | 0 |  |  |  |  |" in text  # planned, but no run recorded that control
    # paired by seed: 50 - 5 and 70 - 5, mean 55 with the two differences as the interval's ends, ahead on both seeds
    assert f"| CAST-BCQ - CAST-BCQ [vae_mode] | `{DATASET}` | 2 | 55.00 [45.00, 65.00] | 2 of 2 |" in text
    assert "CAST-BCQ - CAST-BCQ [joint_greedy]" not in text  # no run recorded it
    assert f"| CAST-BCQ on {DATASET} seed 0 | 0 | 10 | 11 | test CPU | ? | abababababab |" in text  # timed from step 0
    assert (tmp_path / "performance-profile.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "curves-test-hopper-3x1-tiny-v0.png").read_bytes()[:4] == b"\x89PNG"

    later = {("BC", 1): [80.0, 80.0], ("BC again", 0): [0.0, 0.0]}
    for cell in protocol.cells:
        if (cell.name, cell.seed) in later:
            bench.write_record(store, cell, fake_record(protocol, cell, later[cell.name, cell.seed]))
    records, extra = bench.read_store(protocol, store)
    text = bench.report_markdown(protocol, records, extra, figures=[])
    assert "INTERIM" not in text and "None: the protocol is complete." in text
    # BC now scores 15 and 80: CAST-BCQ (50, 70) wins half the pairs, so the lower bound is below 0.5
    assert "- P(CAST-BCQ > BC) = 0.50 [" in text and "the paper's claim **does not hold at this budget**" in text


def test_no_profile_figure_and_no_warning_until_an_entry_has_runs_on_every_task(tmp_path):
    two_tasks = json.loads(json.dumps(TINY))
    two_tasks["groups"][0]["datasets"] = [DATASET, "test/walker2d-2x3/tiny-v0"]
    protocol = bench.read_protocol(write_protocol(tmp_path, two_tasks))
    store = tmp_path / "store"
    first = protocol.cells[0]
    bench.write_record(store, first, fake_record(protocol, first, [40.0, 60.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib's "No artists with labels found" was one
        text = bench.write_report(protocol, store, tmp_path).read_text()
    assert not (tmp_path / "performance-profile.png").exists() and "performance-profile.png" not in text
    assert (tmp_path / f"curves-{DATASET.replace('/', '-')}.png").exists()  # the run's own curve is drawn


def test_run_stores_each_run_skips_finished_cells_and_resumes_a_killed_one(tmp_path, monkeypatch):
    write_tiny_dataset()
    protocol = bench.read_protocol(write_protocol(tmp_path))
    store, scratch = tmp_path / "store", tmp_path / "runs"

    # the arm's run was killed at step 2: its scratch folder holds a checkpoint there
    arm = protocol.cells[2]
    dataset = ma_offline_envs.load_dataset(DATASET, progress=False)
    learner = learners.make("bc", learners.LearnerSpec.from_dataset(dataset), seed=0, preset="cpu")
    partial = TrainConfig(**{**protocol.spec["train"], "steps": 2}, seed=0)
    run_config = {"label": arm.name, "preset": "cpu", "hyperparameters": {}}
    train(learner, dataset, partial, learner_name="bc", out_dir=bench.run_folder(scratch, arm), run_config=run_config)

    status = bench.status_lines(protocol, store, scratch)
    assert status[0] == "protocol tiny: 0 of 5 cells in the store (decisive 0/4, arm 0/1)"
    assert any(line.startswith("  BC again on test/hopper-3x1/tiny-v0 seed 0: step 2 of 4, return ") for line in status)
    assert status[-4:-1] == ["next to start:", f"  CAST-BCQ on {DATASET} seed 0 (decisive)", f"  BC on {DATASET} seed 0 (decisive)"]

    done = list(bench.run_benchmark(protocol, store, scratch, workers=2, max_runs=2, progress=False))
    assert sorted((o.cell.name, o.cell.seed, o.error, o.deferred) for o in done) == [("BC", 0, None, None), ("CAST-BCQ", 0, None, None)]
    records, _ = bench.read_store(protocol, store)
    cast = records[protocol.cells[0].key]
    assert cast["learner_config"]["partners"] == "joint" and cast["learner_config"]["critic_hidden"] == [256, 256]
    assert [row["step"] for row in cast["evaluations"]] == [2, 4] and "vae_mode_return_mean" in cast["evaluations"][-1]
    assert cast["train"]["batch_size"] == 8 and cast["dataset"]["id"] == DATASET and len(cast["dataset"]["sha256"]) == 64
    assert cast["cpu_seconds"] > 0 and cast["wall_seconds"] > 0 and cast["cpu_model"] and cast["versions"]["torch"]
    (attempt,) = cast["attempts"]  # one attempt, from step 0, with the tree it ran
    assert attempt["from_step"] == 0 and set(attempt["git"]) == {"commit", "dirty"} and cast["git"] == attempt["git"]
    assert attempt["cpu"] and attempt["matmul_gflops_fp32"] > 0  # which host, and how fast it was then

    # the next run skips the stored cells and resumes the killed one from its checkpoint, in a fresh process even with
    # one worker (so that it runs the tree its record names): this process's patched git_state is not the one it sees
    stamps = {key: (store / f"{key}.json").stat().st_mtime_ns for key in records}
    monkeypatch.setattr(bench, "git_state", lambda: {"commit": "the code this process imported", "dirty": False})
    (again,) = bench.run_benchmark(protocol, store, scratch, max_runs=1, progress=False)
    assert again.cell == arm and again.error is None
    resumed = bench.read_record(again.path)
    assert resumed["git"]["commit"] != "the code this process imported"
    assert resumed["timed_from_step"] == 2 and [row["step"] for row in resumed["evaluations"]] == [2, 4]
    assert [a["from_step"] for a in resumed["attempts"]] == [2]  # the kill's attempt ran outside the harness: not logged
    assert {key: (store / f"{key}.json").stat().st_mtime_ns for key in records} == stamps
    assert [c.key for c in bench.pending_cells(protocol, store)] == [protocol.cells[3].key, protocol.cells[4].key]


def test_a_deadline_passes_over_the_cells_that_would_not_finish_by_it_and_defers_them(tmp_path):
    spec = json.loads(json.dumps(TINY))
    # the protocol's rates: a CAST-BCQ run takes 1e6 CPU seconds, a BC run 60; once a BC run is stored its host factor
    # (its measured seconds over 60, a few hundredths here) scales the rates: CAST-BCQ still cannot fit
    spec["projection"] = {"updates_per_cpu_second": {"cast-bcq": {"hopper-3x1": 4 / 1e6}, "bc": {"hopper-3x1": 4 / 60}}}
    protocol = bench.read_protocol(write_protocol(tmp_path, spec))
    store, scratch = tmp_path / "store", tmp_path / "runs"
    cast = protocol.cells[0]
    assert bench.wall_seconds_left(protocol, cast, {}, scratch) == pytest.approx(1e6)
    folder = bench.run_folder(scratch, protocol.cells[3])  # CAST-BCQ seed 1 logged step 2 of 4 before a kill
    folder.mkdir(parents=True)
    (folder / "progress.csv").write_text("step,return_mean\n2,1.0\n")
    assert bench.wall_seconds_left(protocol, protocol.cells[3], {}, scratch) == pytest.approx(5e5)

    # the dry run's plan: two workers take the first cells that fit, in the protocol's order, as each frees
    plan = bench.deadline_plan(protocol, store, scratch, workers=2, deadline=1000.0 + 150, now=1000.0)
    assert [(c.name, c.seed, start, end) for c, start, end in plan] == [("BC", 0, 0, 60), ("BC again", 0, 0, 60), ("BC", 1, 60, 120)]
    # it says which cells build their dataset first, since the projection leaves a build's minutes out
    build = "(builds its dataset first, minutes not counted; it then checks the deadline again)"
    lines = bench.deadline_lines(protocol, store, scratch, workers=2, deadline=time.time() + 150)
    assert len(lines) == 4 and lines[1].endswith(build) and not any(build in line for line in lines[2:])  # the first builds it
    write_tiny_dataset()
    lines = bench.deadline_lines(protocol, store, scratch, workers=2, deadline=time.time() + 150)
    assert len(lines) == 4 and not any(build in line for line in lines)

    # a worker checks the deadline again once its dataset is loaded: a cell that no longer fits is not trained
    path, error, deferred = bench._attempt(protocol, cast, store, scratch, deadline=time.time() + 600)
    assert path is None and error is None and not bench.run_folder(scratch, cast).exists()
    assert re.fullmatch(r"projected \d+ min once its dataset was ready, would not finish by \d\d:\d\d", deferred)

    outcomes = list(bench.run_benchmark(protocol, store, scratch, workers=1, progress=False, deadline=time.time() + 600))
    ran = [(o.cell.name, o.cell.seed, o.error) for o in outcomes if o.deferred is None]
    assert ran == [("BC", 0, None), ("BC again", 0, None), ("BC", 1, None)]  # the protocol's order, CAST-BCQ passed over
    deferred = [o for o in outcomes if o.deferred is not None]
    assert [(o.cell.name, o.cell.seed, o.path) for o in deferred] == [("CAST-BCQ", 0, None), ("CAST-BCQ", 1, None)]
    assert all(re.fullmatch(r"projected \d+ min, would not finish by \d\d:\d\d", o.deferred) for o in deferred)
    assert [c.key for c in bench.pending_cells(protocol, store)] == [cast.key, protocol.cells[3].key]  # the next run's first

    # nothing left fits: nothing starts, both cells are deferred again, and the command says which is first in line
    when = datetime.now() + timedelta(minutes=10)
    args = ["bench", "run", str(protocol.path), "--store", str(store), "--scratch", str(scratch), "--deadline", when.isoformat()]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    out = " ".join(result.output.split())
    assert f"2 cells left for the next run; the first, CAST-BCQ on {DATASET} seed 0: projected" in out
    assert f"would not finish by {when:%H:%M}" in out and "0 runs stored" in out
    assert [c.key for c in bench.pending_cells(protocol, store)] == [cast.key, protocol.cells[3].key]


def test_deadline_parses_the_next_local_time_or_an_iso_time_and_refuses_a_past_iso_one():
    """HH:MM is the next time the clock shows it, so 00:30 named at 22:00 is tomorrow's; an ISO time is taken as given."""
    now = datetime(2026, 12, 22, 14, 0)
    assert bench.parse_deadline("16:30", now) == datetime(2026, 12, 22, 16, 30).timestamp()
    assert bench.parse_deadline("13:59", now) == datetime(2026, 12, 23, 13, 59).timestamp()
    assert bench.parse_deadline("00:30", datetime(2026, 12, 23, 22, 0)) == datetime(2026, 12, 24, 0, 30).timestamp()
    assert bench.parse_deadline("2026-12-23T09:15", now) == datetime(2026, 12, 23, 9, 15).timestamp()
    with pytest.raises(ValueError, match="is past"):
        bench.parse_deadline("2026-12-22T13:59", now)
    with pytest.raises(ValueError, match="give HH:MM or an ISO date and time"):
        bench.parse_deadline("soon", now)
    with pytest.raises(ValueError, match="give HH:MM or an ISO date and time"):
        bench.parse_deadline("25:00", now)


def test_rerun_reproduces_a_stored_run_and_names_each_number_that_differs(tmp_path):
    write_tiny_dataset()
    protocol = bench.read_protocol(write_protocol(tmp_path))
    store, scratch = tmp_path / "store", tmp_path / "runs"
    bc = protocol.cells[1]
    stored = bench.run_cell(protocol, bc, store, scratch)
    result = CliRunner().invoke(app, ["bench", "rerun", str(protocol.path), str(stored), "--scratch", str(scratch)])
    assert result.exit_code == 0, result.output
    assert "reproduced: the rerun (" in result.output and "in every number of its 2 evaluations" in result.output

    record = bench.read_record(stored)
    record["evaluations"][1]["return_mean"] += 1.0  # as if the code had changed what the last evaluation returns
    bench.write_record(store, bc, record)
    fresh, differences = bench.rerun(protocol, stored, scratch)
    now = bench.read_record(fresh)["evaluations"][1]["return_mean"]
    assert differences == [f"step 4 return_mean: {now + 1.0!r} stored, {now!r} now"]
    assert len(list(scratch.glob("rerun-bc-seed0-*"))) == 2  # each rerun in a folder of its own: never one resumed
    result = CliRunner().invoke(app, ["bench", "rerun", str(protocol.path), str(stored), "--scratch", str(scratch)])
    assert result.exit_code == 1 and "differs from" in result.output and "step 4 return_mean" in result.output
    assert "the rerun on" not in result.output  # one host: nothing to say about hosts
    # a stored run of another kind of CPU: the rerun says so and compares the scores (the last 2 returns' mean here)
    elsewhere = {**record, "cpu_model": "Old CPU (family 23 model 1, 1996 MHz, avx2 fma)"}
    fresh_record = {**bench.read_record(fresh), "cpu_model": "New CPU (family 26 model 2, 2596 MHz, avx512f)"}
    (line,) = bench.host_difference(protocol, elsewhere, fresh_record)
    scores = [np.mean([row["return_mean"] for row in r["evaluations"]]) for r in (elsewhere, fresh_record)]
    assert line.startswith("the stored run ran on Old CPU (family 23 model 1, avx2 fma), the rerun on New CPU (family 26 model 2")
    assert line.endswith(f"normalized score {scores[0]:.2f} stored, {scores[1]:.2f} now")

    record["cell"]["seed"] = 7
    bench.write_record(store, bc, record)
    with pytest.raises(bench.StoreError, match="is no cell of the protocol in force"):
        bench.rerun(protocol, stored, scratch)


def test_the_committed_benchmark_store_verifies_against_its_protocol_in_force():
    """Every committed run file passes the checks the report makes, under the protocol's last amendment; a file that
    no amendment keeps (a superseded run) is listed as belonging to no cell, never scored."""
    folder = Path(__file__).resolve().parents[1] / "examples" / "results" / "mamujoco" / "benchmark"
    protocol = bench.read_protocol(folder / "PROTOCOL.md")
    records, extra = bench.read_store(protocol, folder / "store")
    assert all(path.name.endswith(".superseded.json") for path in extra)
    for key, record in records.items():
        cell = next(c for c in protocol.cells if c.key == key)
        learner_config = record["learner_config"]
        assert all(learner_config[k] == v for k, v in cell.hyperparameters.items()), key  # the run used what the cell names


def test_paired_entries_are_each_learner_against_its_controls_and_an_arm_against_its_plain_entry(tmp_path):
    arm = json.loads(json.dumps(TINY))
    arm["learners"]["BC again"]["hyperparameters"] = {"observations": "state"}
    protocol = bench.read_protocol(write_protocol(tmp_path, arm))
    assert bench.paired_entries(protocol) == [
        ("CAST-BCQ", "CAST-BCQ [vae_mode]"),
        ("CAST-BCQ", "CAST-BCQ [joint_greedy]"),
        ("BC again", "BC"),
    ]


def test_the_report_compares_a_variant_of_the_method_with_every_entry(tmp_path):
    spec = json.loads(json.dumps(TINY))
    spec["learners"]["CAST-BCQ (state)"] = {"learner": "cast-bcq", "hyperparameters": {"observations": "state"}}
    spec["groups"][1]["learners"] = ["BC again", "CAST-BCQ (state)"]
    protocol = bench.read_protocol(write_protocol(tmp_path, spec))
    store = tmp_path / "store"
    returns = {("CAST-BCQ", 0): [40.0, 60.0], ("BC", 0): [10.0, 20.0], ("CAST-BCQ (state)", 0): [30.0, 30.0]}
    for cell in protocol.cells:
        if (cell.name, cell.seed) in returns:
            bench.write_record(store, cell, fake_record(protocol, cell, returns[cell.name, cell.seed]))
    text = bench.report_markdown(protocol, *bench.read_store(protocol, store), figures=[])
    section = text.split("## Variants of CAST-BCQ: P(V > X) on the decisive tasks")[1].split("## ")[0]
    # the variant's one run scores 30: below CAST-BCQ's 50, above BC's 15; never against itself
    rows = [line for line in section.splitlines() if line.startswith("| ")]
    assert rows[0] == "| X | CAST-BCQ (state) |" and not any(row.startswith("| CAST-BCQ (state) |") for row in rows)
    assert "| CAST-BCQ | 0.00 [0.00, 0.00] |" in section and "| BC | 1.00 [1.00, 1.00] |" in section
    without = bench.report_markdown(bench.read_protocol(write_protocol(tmp_path)), *bench.read_store(protocol, store), figures=[])
    assert "## Variants" not in without  # no variant of the method in the protocol, no section


def test_figures_give_each_entry_its_own_color_beyond_ten():
    import matplotlib

    from learners.experiments.runs import line_colors

    labels = [f"learner {i}" for i in range(12)]  # the benchmark's report draws 12 entries
    colors = line_colors(labels)
    assert len({matplotlib.colors.to_hex(c) for c in colors.values()}) == 12  # the default cycle repeats after 10
    default = [matplotlib.colors.to_hex(c) for c in matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]]
    assert [matplotlib.colors.to_hex(colors[label]) for label in labels[:10]] == default  # figures of up to 10 keep their colors


def test_status_tells_the_minutes_left_at_the_last_attempts_pace(tmp_path):
    protocol = bench.read_protocol(write_protocol(tmp_path))
    cell = protocol.cells[0]
    attempts = bench.attempts_file(tmp_path, cell)
    attempts.parent.mkdir(parents=True)
    earlier, last = {"from_step": 0, "started": "2026-12-21T00:00:00+00:00"}, {"from_step": 2000, "started": "2026-12-21T10:00:00+00:00"}
    attempts.write_text(json.dumps([earlier, last]))
    start = datetime.fromisoformat("2026-12-21T10:00:00+00:00").timestamp()
    # the last attempt went from step 2000 to 4000 in 20 minutes: 6000 steps more take 60, 5 of them passed since its log
    assert bench.minutes_left(tmp_path, cell, 4000, 10_000, start + 1200, start + 1500) == ", about 55 min to go"
    assert bench.minutes_left(tmp_path, cell, 2000, 10_000, start + 60, start + 90) == ""  # no step of its own yet
    assert bench.minutes_left(tmp_path, protocol.cells[1], 4000, 10_000, start, start) == ""  # no attempts file
