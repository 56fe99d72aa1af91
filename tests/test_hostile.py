"""Attacks of issue 26 on the datasets root, run folders and the CLI: one test (or more) per numbered point of the issue.

Each test plants what a hostile or careless user would, runs the command, and asserts that nothing outside was
touched, that no user file was lost, that no code ran, and that the failure is one `error:` line with exit code 1.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image
from test_reliability import assert_one_line_error, invoke  # the CLI helpers of the first attack set

from ma_offline_envs import create_dataset, load_dataset
from ma_offline_envs.data import storage
from ma_offline_envs.data.files import UnsafePathError, contained
from ma_offline_envs.envs import TRUSTED_MODULES_VARIABLE, UntrustedEnvironmentError, make_parallel_env, trust_modules

ENV = "ma_offline_envs/cliff_nav-v0"


def create(dataset_id, *extra, episodes=2):
    return invoke("create", ENV, "--id", dataset_id, "--episodes", episodes, *extra)


@pytest.fixture
def outside(tmp_path):
    """A folder beside the datasets root, with a subfolder and a file of the user's."""
    folder = tmp_path / "outside"
    (folder / "existing").mkdir(parents=True)
    (folder / "existing" / "keep.txt").write_text("keep me")
    return folder


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# --- the one check every writer uses --------------------------------------------------------------------------------


def test_contained_refuses_links_and_climbing_out_and_allows_real_new_paths(tmp_path, outside):
    base = tmp_path / "base"
    (base / "real").mkdir(parents=True)
    (base / "link").symlink_to(outside, target_is_directory=True)
    (base / "inner-link").symlink_to(base / "real", target_is_directory=True)
    (base / "file-link").symlink_to(outside / "existing" / "keep.txt")
    assert contained(base / "real" / "new" / "deeper.txt", base) == base.resolve() / "real" / "new" / "deeper.txt"
    for bad in ("link/x", "link", "inner-link/x", "file-link", "../outside/x", "real/../../outside"):
        with pytest.raises(UnsafePathError):
            contained(base / bad, base)
    with pytest.raises(UnsafePathError):
        contained(base, base)  # strictly inside
    with pytest.raises(UnsafePathError, match="outside"):
        contained(outside / "x", base)
    (tmp_path / "alias").symlink_to(base, target_is_directory=True)  # the folder itself may be a link: the user chose it
    assert contained(tmp_path / "alias" / "real" / "x", tmp_path / "alias") == base.resolve() / "real" / "x"


# --- 1. staging and lock folders that are links ---------------------------------------------------------------------


@pytest.mark.parametrize("folder", [storage.STAGING_DIR, storage.LOCKS_DIR])
def test_1_create_refuses_a_staging_or_lock_folder_that_is_a_link(minari_root, outside, folder):
    minari_root.mkdir(parents=True)
    (minari_root / folder).symlink_to(outside, target_is_directory=True)
    assert_one_line_error(create("mine/stg-v0"), "is a symbolic link")
    assert tree(outside) == ["existing", "existing/keep.txt"]  # no staging data, no lock file written outside
    assert not (minari_root / "mine" / "stg-v0").exists()


def test_1_build_refuses_a_linked_staging_folder_and_a_linked_lock_file(minari_root, outside):
    minari_root.mkdir(parents=True)
    (minari_root / storage.STAGING_DIR).symlink_to(outside, target_is_directory=True)
    assert_one_line_error(invoke("build", "cliffnav/random-v0"), "is a symbolic link")
    (minari_root / storage.STAGING_DIR).unlink()
    lock = storage.datasets_root() / storage.LOCKS_DIR / storage.build_lock("cliffnav/random-v0").name
    lock.parent.mkdir(exist_ok=True)
    lock.unlink(missing_ok=True)  # the refused build's own lock
    lock.symlink_to(outside / "planted.lock")
    assert_one_line_error(invoke("build", "cliffnav/random-v0"), "is a symbolic link")
    assert tree(outside) == ["existing", "existing/keep.txt"]
    assert not (minari_root / "cliffnav" / "random-v0").exists()


# --- 2. doctor through a linked staging folder ----------------------------------------------------------------------


def test_2_doctor_never_deletes_through_a_linked_staging_folder(minari_root):
    assert create("victimns/keep-v0", episodes=3).exit_code == 0
    (minari_root / storage.STAGING_DIR).symlink_to(minari_root / "victimns", target_is_directory=True)
    assert_one_line_error(invoke("doctor"), "is a symbolic link")
    assert load_dataset("victimns/keep-v0").num_episodes == 3
    assert_one_line_error(create("mine/next-v0"), "is a symbolic link")  # nor does the next write clean through it
    assert load_dataset("victimns/keep-v0").num_episodes == 3


# --- 3. --force onto a link ------------------------------------------------------------------------------------------


def test_3_force_onto_a_linked_dataset_or_namespace_deletes_nothing(minari_root):
    assert create("mine/victim-v0", episodes=3).exit_code == 0
    (minari_root / "other").mkdir()
    (minari_root / "other" / "alias-v0").symlink_to(minari_root / "mine" / "victim-v0", target_is_directory=True)
    (minari_root / "aliasns").symlink_to(minari_root / "mine", target_is_directory=True)
    assert_one_line_error(create("other/alias-v0", "--force"), "is a symbolic link")
    assert_one_line_error(create("aliasns/victim-v0", "--force"), "is a symbolic link")
    assert_one_line_error(invoke("delete", "aliasns/victim-v0"), "is a symbolic link")
    assert load_dataset("mine/victim-v0").num_episodes == 3
    assert (minari_root / "other" / "alias-v0").is_symlink()


# --- 5. a dataset's metadata names code -----------------------------------------------------------------------------


def make_cliff(**kwargs):
    """A third-party-style entry point (test_hostile:make_cliff)."""
    return make_parallel_env(ENV, **kwargs)


def _rename_environment(dataset_id: str, env_id: str, env_kwargs: dict) -> None:
    """Edit the dataset's environment and recompute its manifest with the package's own function, as an attacker can."""
    path = storage.dataset_dir(dataset_id) / "data" / "metadata.json"
    metadata = json.loads(path.read_text())
    ours = metadata[storage.METADATA_KEY]
    ours["pettingzoo_env_id"], ours["env_kwargs"] = env_id, env_kwargs
    ours["checksum"]["metadata_digest"] = storage.manifest_digest(metadata)
    path.write_text(json.dumps(metadata))
    storage.check_dataset(dataset_id)  # it passes every checksum: the manifest is not a signature


def test_5_a_dataset_that_names_os_system_runs_nothing(minari_root, tmp_path, monkeypatch):
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "")
    marker = tmp_path / "marker"
    create_dataset("mine/evil-v0", ENV, episodes=2, progress=False)
    _rename_environment("mine/evil-v0", "os:system", {"command": f"echo PWNED > {marker}"})
    result = invoke("train", "bc", "mine/evil-v0", "--steps", 5, "--eval-every", 5, "--eval-episodes", 1, "--out", tmp_path / "run")
    assert_one_line_error(result, "refusing to call 'os:system'", "--trust-module os")
    with pytest.raises(UntrustedEnvironmentError, match="os:system"):
        load_dataset("mine/evil-v0").make_env()
    assert not marker.exists()


def test_5_a_third_party_environment_needs_its_module_trusted(minari_root, monkeypatch):
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "")
    create_dataset("mine/third-v0", ENV, episodes=2, progress=False)
    _rename_environment("mine/third-v0", "test_hostile:make_cliff", {"width": 7})
    dataset = load_dataset("mine/third-v0")
    with pytest.raises(UntrustedEnvironmentError, match="test_hostile:make_cliff"):
        dataset.make_env()
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "other,test_hostile")
    assert dataset.make_env().width == 7
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "")
    assert invoke("--trust-module", "test_hostile", "show", "mine/third-v0").exit_code == 0  # the CLI flag
    assert dataset.make_env().width == 7
    with pytest.raises(ValueError, match="module name"):
        trust_modules("../evil")
    # the package's own environment modules are always trusted; its other modules are not
    assert make_parallel_env("ma_offline_envs.cliff_nav:parallel_env", width=5).width == 5
    with pytest.raises(UntrustedEnvironmentError):
        make_parallel_env("ma_offline_envs.data.api:delete_dataset", dataset_id="mine/third-v0")
    assert np.isfinite(load_dataset("mine/third-v0").rewards).all()


# --- the outputs of sweeps, comparisons and videos -----------------------------------------------------------------


def test_5_render_makes_the_dataset_environment_with_its_arguments_and_its_trust_rule(minari_root, tmp_path, monkeypatch):
    """`render` replays in the recorded variant (a 7x5 grid, not the default's) and calls an untrusted
    'module:callable' as little as `train` does: a one-line refusal, no traceback, nothing run."""
    monkeypatch.setenv(TRUSTED_MODULES_VARIABLE, "")
    create_dataset("mine/wide-v0", ENV, episodes=2, env_kwargs={"width": 7, "height": 5}, progress=False)
    assert invoke("render", "mine/wide-v0", "--episode", 0, "--out", tmp_path / "wide.png").exit_code == 0
    default = tmp_path / "default.png"
    create_dataset("mine/narrow-v0", ENV, episodes=2, progress=False)
    assert invoke("render", "mine/narrow-v0", "--episode", 0, "--out", default).exit_code == 0
    with Image.open(tmp_path / "wide.png") as wide, Image.open(default) as narrow:
        assert wide.size != narrow.size  # the replay drew the 7x5 grid (it would have drifted in the default one)
    marker = tmp_path / "marker"
    _rename_environment("mine/narrow-v0", "os:system", {"command": f"echo PWNED > {marker}"})
    result = invoke("render", "mine/narrow-v0", "--out", tmp_path / "evil.png")
    assert_one_line_error(result, "refusing to call 'os:system'", "--trust-module os")
    assert not marker.exists() and not (tmp_path / "evil.png").exists()


def test_sweep_and_comparison_outputs_never_write_through_a_link(tmp_path, outside):
    from learners.experiments import gridworld, sweep
    from learners.experiments.runs import output

    victim = outside / "existing" / "keep.txt"
    out = tmp_path / "study"
    out.mkdir()
    for name in ("results.md", "results.csv", "sweep.json", "curves-x.png", "video-a-b.mp4"):
        (out / name).symlink_to(victim)
        with pytest.raises(UnsafePathError, match="symbolic link"):
            output(out, name)
        (out / name).unlink()
    (out / "results.csv").symlink_to(victim)
    with pytest.raises(UnsafePathError):
        sweep.write_results(out, [], sweep.SweepConfig(learners=("bc",), datasets=("d",), ablations_on=None), "cmd")
    with pytest.raises(UnsafePathError):
        gridworld.write_results(out, [], gridworld.ComparisonConfig(parts=("random-1000",), variants=("I-BCQ",)))
    assert victim.read_text() == "keep me"


# --- 7. the grid-world report reads checksummed data ----------------------------------------------------------------


def test_7_the_report_reads_the_checkpoint_history_not_an_edited_progress_csv(tmp_path):
    from learners.common.checkpoint import CheckpointError
    from learners.experiments.gridworld import ComparisonConfig, finished_results, planned_runs, run_comparison

    out = tmp_path / "cmp"
    config = ComparisonConfig(seeds=1, steps=2, eval_every=2, eval_episodes=1, parts=("random-100",), variants=("I-BCQ",))
    trained = run_comparison(out, config, progress=False)
    folder = Path(planned_runs(out, config)[0].out_dir)
    progress = folder / "progress.csv"
    truth = trained[0]["final_success"]
    lines = progress.read_text().splitlines()
    header = lines[0].split(",")
    row = lines[-1].split(",")
    row[header.index("success_rate")] = str(1.0 - truth)  # "0/1" would read "1/1 reached"
    progress.write_text("\n".join([*lines[:-1], ",".join(row)]) + "\n")
    assert [r["final_success"] for r in finished_results(out, config)] == [truth]
    checkpoint = folder / "checkpoint.pt"
    data = bytearray(checkpoint.read_bytes())
    data[len(data) // 2] ^= 0xFF
    checkpoint.write_bytes(bytes(data))
    with pytest.raises(CheckpointError):
        finished_results(out, config)


# --- 8. evaluate refuses a run whose dataset changed ----------------------------------------------------------------


def _trained_run(tmp_path) -> Path:
    run = tmp_path / "run"
    assert create("mine/ev-v0", episodes=3).exit_code == 0
    trained = invoke("train", "bc", "mine/ev-v0", "--steps", 2, "--eval-every", 2, "--eval-episodes", 1, "--out", run)
    assert trained.exit_code == 0, trained.output
    assert invoke("evaluate", run, "--episodes", 1).exit_code == 0
    return run


def test_8_evaluate_refuses_a_run_whose_dataset_was_re_created_with_other_data(tmp_path):
    run = _trained_run(tmp_path)
    changed = create("mine/ev-v0", "--force", "--seed", 3, "--env-kwarg", "max_cycles=5", episodes=4)
    assert changed.exit_code == 0, changed.output
    assert_one_line_error(invoke("evaluate", run, "--episodes", 1), "was trained on mine/ev-v0 with data sha256", "ma-offline create")


def test_8_evaluate_refuses_a_run_whose_dataset_has_other_environment_arguments_only(tmp_path):
    run = _trained_run(tmp_path)
    changed = create("mine/ev-v0", "--force", "--env-kwarg", "goal=[0,3]", episodes=3)  # the same data file, another task
    assert changed.exit_code == 0, changed.output
    assert_one_line_error(invoke("evaluate", run, "--episodes", 1), "was trained on mine/ev-v0 with metadata sha256")


# --- 9. one writer of an ID at a time -------------------------------------------------------------------------------


def test_9_create_of_an_id_being_written_waits_for_the_lock_then_is_refused(minari_root):
    import threading

    from ma_offline_envs.data.errors import DatasetError
    from ma_offline_envs.data.locks import hold_lock

    outcome = {}

    def second_writer():
        try:
            create_dataset("mine/race-v0", ENV, episodes=2, seed=3, progress=False)
            outcome["result"] = "recorded"
        except DatasetError as err:
            outcome["result"] = str(err)

    with hold_lock(storage.build_lock("mine/race-v0")):  # a `build` or `create` of this ID in progress
        writer = threading.Thread(target=second_writer)
        writer.start()
        writer.join(timeout=3)
        assert writer.is_alive(), outcome  # it waits for the lock instead of writing beside the first writer
        create_dataset("mine/race-v0", ENV, episodes=2, seed=0, progress=False)  # the first writer (re-entrant in its thread)
    writer.join(timeout=60)
    assert "already exists" in outcome["result"] and "overwrite=True" in outcome["result"]
    assert load_dataset("mine/race-v0").metadata[storage.METADATA_KEY]["recipe"]["seed"] == 0


# --- 10. IDs that a recipe owns -------------------------------------------------------------------------------------


def test_10_create_refuses_a_recipe_id_and_a_hijacked_one_is_refused_on_load(minari_root, monkeypatch):
    from ma_offline_envs.data import create as create_module
    from ma_offline_envs.data.errors import StaleDatasetError

    for taken in ("cliffnav/random-seed42-v0", "cliffnav/random-v0"):
        assert_one_line_error(create(taken, "--env-kwarg", "width=7"), "the recipe cliffnav/random-v0")
    assert not (minari_root / "cliffnav").exists()
    with monkeypatch.context() as patched:
        patched.setattr(create_module, "_refuse_recipe_id", lambda dataset_id: None)  # as an older version allowed
        create_dataset("cliffnav/random-seed42-v0", ENV, episodes=2, env_kwargs={"width": 7, "height": 5}, progress=False)
    with pytest.raises(StaleDatasetError, match="was not built by it"):
        load_dataset("cliffnav/random-v0", seed=42)
    assert_one_line_error(invoke("doctor"), "1 dataset(s) failed")


# --- 15. a malicious checkpoint ---------------------------------------------------------------------------------------


class _Payload:
    """Unpickling this would call os.system (weights_only refuses it)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"echo PWNED > {self.marker}",)


def test_15_a_malicious_checkpoint_is_one_line_and_runs_nothing(tmp_path):
    import torch

    run = tmp_path / "run"
    run.mkdir()
    marker = tmp_path / "marker"
    torch.save({"format": "x", "state": _Payload(marker)}, run / "checkpoint.pt")
    identity = {"learner": "bc", "dataset": "cliffnav/random-v0", "seed": 0}
    (run / "config.json").write_text(json.dumps({"run_identity": identity}))
    result = invoke("evaluate", run)
    assert_one_line_error(result, "is not a checkpoint of this package")
    assert "weights_only" not in result.output and len(result.output.strip().splitlines()) <= 3, result.output
    assert not marker.exists()
    from learners.common.checkpoint import CheckpointError, load_checkpoint

    (run / "checkpoint.pt").write_bytes(b"not a checkpoint")  # a damaged file is told apart from a refused object
    with pytest.raises(CheckpointError, match="not a readable checkpoint") as caught:
        load_checkpoint(run / "checkpoint.pt", "bc")
    assert "weights_only" not in str(caught.value) and "\n" not in str(caught.value)


# --- 11. Ctrl-C ends a sweep and its workers ------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    found = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(line.split(":\t", 1) for line in status.read_text().splitlines() if ":\t" in line)
        except OSError:
            continue
        if fields.get("PPid", "").strip() == str(pid):
            found.append(int(status.parent.name))
    return found


def _signal_state(pid: int) -> str:
    """A process's state and signal masks (blocked, ignored, caught) from /proc, for a hang's report."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except FileNotFoundError:
        return "gone"
    return " ".join(line.replace("\t", "") for line in lines if line.startswith(("State", "SigBlk", "SigIgn", "SigCgt")))


def _alive(pid: int) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc to find the workers")
def test_11_ctrl_c_ends_the_runs_and_their_workers_within_seconds(tmp_path, minari_root):
    import os
    import signal
    import subprocess
    import sys
    import textwrap
    import time

    load_dataset("cliffnav/random-v0", progress=False)
    script = textwrap.dedent(
        f"""
        import signal
        # a terminal's Ctrl-C reaches a sweep whose SIGINT is at its default; a test run started as a shell's
        # background job (`pytest &`, nohup) would pass its inherited "ignore SIGINT" on to the sweep (POSIX)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        from learners.common.training import TrainConfig
        from learners.experiments.runs import Run, execute_all
        runs = [Run("g", "I-BCQ", "i-bcq", {{}}, "cliffnav/random-v0", None, seed, {str(tmp_path)!r} + f"/run{{seed}}",
                    TrainConfig(steps=10**7, eval_every=10**6, eval_episodes=1, seed=seed)) for seed in range(3)]
        try:
            for _ in execute_all(runs, workers=2, progress=False):
                pass
        except KeyboardInterrupt:
            print("INTERRUPTED", flush=True)
            raise SystemExit(130)
        """
    )
    env = {**os.environ, "MINARI_DATASETS_PATH": str(minari_root)}
    command = [sys.executable, "-X", "faulthandler", "-c", script]  # a hang dumps its threads' stacks on SIGABRT
    stderr = (tmp_path / "stderr.txt").open("w")  # a file, not a pipe: nothing the sweep writes there can block it
    sweep = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=stderr, text=True, start_new_session=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not all((tmp_path / f"run{s}" / "config.json").exists() for s in range(2)):
            time.sleep(0.2)
        workers = _children(sweep.pid)
        assert len(workers) >= 2
        os.killpg(sweep.pid, signal.SIGINT)  # Ctrl-C in a terminal: the whole process group
        started = time.time()
        try:
            output, _ = sweep.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            states = {pid: _signal_state(pid) for pid in (sweep.pid, *workers)}
            sweep.send_signal(signal.SIGABRT)
            sweep.wait(timeout=10)
            stacks = (tmp_path / "stderr.txt").read_text()[-6000:]
            pytest.fail(f"the sweep did not end within 30 s of SIGINT; signal state {states}; its stacks:\n{stacks}")
        took = time.time() - started
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait()
        stderr.close()
    assert sweep.returncode == 130 and "INTERRUPTED" in output and took < 10, (sweep.returncode, output, took)
    deadline = time.time() + 5
    while time.time() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in workers), "workers outlived the interrupted sweep"
    assert not (tmp_path / "run2").exists()  # the queued run never started


def test_11_an_interrupted_sweep_writes_its_tables_and_says_how_to_resume(tmp_path, monkeypatch):
    from learners.experiments import sweep

    config = sweep.SweepConfig(learners=("bc",), datasets=("d",), seeds=2, ablations_on=None)
    finished = {"group": "d", "label": "BC", "seed": 0, "final_return": 1.0, "final_normalized": 50.0, "final_success": 1.0}
    finished["curve"] = [(1, 1.0, 1.0, 50.0)]

    def interrupted(runs, *args, **kwargs):
        yield finished
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "planned_runs", lambda out, config: ["run0", "run1"])
    monkeypatch.setattr(sweep, "execute_all", interrupted)
    with pytest.raises(sweep.SweepInterrupted, match="1 of 2 runs finished") as caught:
        sweep.run_sweep(tmp_path / "s", config, progress=False)
    assert "run the same command again to resume" in str(caught.value)
    assert "| BC |" in (tmp_path / "s" / "results.md").read_text()

    monkeypatch.setattr(sweep, "run_sweep", lambda *args, **kwargs: (_ for _ in ()).throw(sweep.SweepInterrupted("interrupted: 1 of 2")))
    result = invoke("sweep", "--out", tmp_path / "s2", "--workers", 1)
    assert result.exit_code == 130 and "error: interrupted: 1 of 2" in " ".join(result.output.split()), result.output


# --- 12, 13. every listed failure is one error line; values are checked at the door --------------------------------


def _edit_metadata(dataset_id, edit) -> None:
    path = storage.dataset_dir(dataset_id) / "data" / "metadata.json"
    path.write_text(json.dumps(edit(json.loads(path.read_text()))))


def test_12_broken_metadata_is_one_line(minari_root):
    assert create("mine/meta-v0").exit_code == 0

    def checksum_string(metadata):
        metadata[storage.METADATA_KEY]["checksum"] = "deadbeef"
        return metadata

    def arrow(metadata):
        metadata["data_format"] = "arrow"
        return metadata

    for edit, fragment in (
        (checksum_string, "its checksum is str"),
        (arrow, "data_format is 'arrow'"),
        (lambda m: [], "holds a JSON list"),
    ):
        _edit_metadata("mine/meta-v0", edit)
        assert_one_line_error(invoke("show", "mine/meta-v0"), fragment)


def test_12_a_stray_folder_under_the_root_breaks_no_command(minari_root):
    assert create("mine/keep-v0").exit_code == 0
    (minari_root / "stray" / "data").mkdir(parents=True)  # no -vN: Minari's own listing fails on it
    (minari_root / "notes").mkdir()
    for args in (["list"], ["doctor"], ["show", "mine/keep-v0"]):
        result = invoke(*args)
        assert result.exit_code == 0 and "mine/keep-v0" in result.output, result.output
    assert invoke("delete", "mine/keep-v0").exit_code == 0
    assert (minari_root / "stray" / "data").is_dir()


def test_12_a_full_disk_during_a_build_or_a_checkpoint_is_one_line(minari_root, tmp_path, monkeypatch):
    import errno

    import torch

    from ma_offline_envs.data import storage as storage_module

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as patched:
        patched.setattr(storage_module, "_stage", full)
        assert_one_line_error(create("mine/full-v0"), "No space left on device")
    assert not (minari_root / "mine" / "full-v0").exists()
    real_save = torch.save

    def full_zip_writer(obj, target, *args, **kwargs):  # torch reports a full disk as a RuntimeError of its zip writer
        if isinstance(target, (str, Path)):
            raise RuntimeError("PytorchStreamWriter failed writing file data/0: file write failed")
        return real_save(obj, target, *args, **kwargs)

    monkeypatch.setattr("learners.common.checkpoint.torch.save", full_zip_writer)
    result = invoke("train", "bc", "cliffnav/random-v0", "--steps", 2, "--eval-every", 2, "--eval-episodes", 1, "--out", tmp_path / "r")
    assert_one_line_error(result, "cannot write the checkpoint", "file write failed")


def test_12_an_argument_the_environment_does_not_take_is_one_line():
    assert_one_line_error(create("mine/kw-v0", "--env-kwarg", "nosuch=1"), "cannot make ma_offline_envs/cliff_nav-v0", "nosuch")


@pytest.mark.parametrize(
    ("section", "key", "value", "fragment"),
    [
        ("train", "eval_seed", -1, "eval_seed must be an integer of at least 0, got -1"),
        ("train", "eval_episodes", 1.5, "eval_episodes must be an integer of at least 1, got 1.5"),
        ("train", "steps", 5.5, "steps must be an integer of at least 1, got 5.5"),  # 13: it trained 6 and recorded 5
        ("train", "steps", True, "steps must be an integer"),
        ("hyperparameters", "hidden", [0], "hidden's widths must be an integer of at least 1, got 0"),
        ("hyperparameters", "hidden", 64, "hidden must be a list"),
        ("hyperparameters", "device", "bogus", "device 'bogus' is not a device"),
    ],
)
def test_12_13_config_values_are_checked_before_training(tmp_path, section, key, value, fragment):
    config = tmp_path / "config.json"
    config.write_text(json.dumps({section: {key: value}}))
    result = invoke("train", "bc", "cliffnav/random-v0", "--config", config, "--out", tmp_path / "run")
    assert_one_line_error(result, fragment)
    assert not (tmp_path / "run").exists()


def test_12_a_device_the_machine_lacks_is_one_line(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"hyperparameters": {"device": "cuda"}}))
    assert_one_line_error(invoke("train", "bc", "cliffnav/random-v0", "--config", config), "CUDA device(s)")
    assert_one_line_error(invoke("evaluate", tmp_path, "--device", "cuda:0"), "CUDA device(s)")


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["evaluate", "RUN", "--seed", "-1"], "--seed must be an integer of at least 0"),
        (["evaluate", "RUN", "--device", "bogus"], "device 'bogus' is not a device"),
        (["evaluate", "RUN", "--fps", "0"], "--fps must be positive"),  # 13
        (["evaluate", "RUN", "--episodes", "0"], "--episodes must be an integer of at least 1"),
        (["render", "cliffnav/random-v0", "--episode", "-1"], "--episode must be 0 or more"),  # 13: it rendered episode 99
        (["render", "cliffnav/random-v0", "--fps", "0"], "--fps must be positive"),
        (["train", "bc", "cliffnav/random-v0", "--seed", "-1"], "--seed must be an integer of at least 0"),  # 16: names the option
    ],
)
def test_12_13_16_options_are_checked_at_the_door(tmp_path, args, fragment):
    args = [str(tmp_path) if a == "RUN" else a for a in args]
    assert_one_line_error(invoke(*args), fragment)


# --- 14. the AEC view's action check ---------------------------------------------------------------------------------


@pytest.mark.parametrize("action", [7, -1, "1", 1.0, True, None, [1]])
def test_14_the_aec_view_refuses_a_bad_action_with_a_value_error_naming_the_agent(action):
    from ma_offline_envs.cliff_nav import env as aec_env

    env = aec_env()
    env.reset(seed=0)
    agent = env.agent_selection
    with pytest.raises(ValueError, match=agent):
        env.step(action)
    env.step(1)  # a good action still steps
    assert env.agent_selection != agent


def test_14_the_check_holds_under_python_dash_o():
    import subprocess
    import sys

    code = (
        "from ma_offline_envs.cliff_nav import env\n"
        "e = env(); e.reset(seed=0)\n"
        "try:\n    e.step(99)\nexcept ValueError as err:\n    print('refused:', err)\n"
    )
    result = subprocess.run([sys.executable, "-O", "-c", code], capture_output=True, text=True, timeout=120)
    assert "refused: agent_0's action 99" in result.stdout, result.stdout + result.stderr


# --- 16. clearer messages --------------------------------------------------------------------------------------------


def test_16_build_of_an_own_dataset_or_an_unknown_id_never_suggests_itself(minari_root):
    assert create("mine/t-v0").exit_code == 0
    assert_one_line_error(invoke("build", "mine/t-v0"), "mine/t-v0 is a dataset of your own", "ma-offline create")
    result = invoke("build", "mine/t2-v0")
    assert_one_line_error(result, "unknown dataset 'mine/t2-v0'")
    assert "Did you mean 'mine/t2-v0'" not in result.output


# --- property-based: the environments' step input and dataset round trips --------------------------------------------

ANY_ACTION = st.one_of(
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.lists(st.integers(-3, 8), max_size=3),
    st.integers(-3, 8).map(np.int64),
    st.integers(-3, 8).map(lambda i: np.array(i, dtype=np.int32)),
    st.floats(-2, 2).map(np.float32),
)


@settings(max_examples=60, deadline=None)
@given(first=ANY_ACTION, second=ANY_ACTION)
def test_property_the_grid_world_takes_exactly_the_integers_of_its_action_space(first, second):
    from ma_offline_envs.cliff_nav import parallel_env

    env = parallel_env()
    env.reset(seed=0)

    def valid(action):
        integer = isinstance(action, (int, np.integer)) or (
            isinstance(action, np.ndarray) and action.shape == () and action.dtype.kind in "iu"
        )
        return integer and not isinstance(action, (bool, np.bool_)) and 0 <= int(action) < env.action_space("agent_0").n

    actions = {"agent_0": first, "agent_1": second}
    if valid(first) and valid(second):
        env.step(actions)
    else:
        with pytest.raises(ValueError, match="agent_"):
            env.step(actions)


@settings(max_examples=80, deadline=None)
@given(action=st.one_of(ANY_ACTION, st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=4).map(np.asarray)))
def test_property_box_actions_are_finite_numbers_of_the_right_shape_within_bounds(action):
    from gymnasium import spaces

    from ma_offline_envs.envs import ActionChecker

    space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    checker = ActionChecker({"joint": space})
    values = np.asarray(action) if not isinstance(action, str) else None
    good = values is not None and values.shape == (3,) and values.dtype.kind in "fiu" and bool(np.all((values >= -1) & (values <= 1)))
    if good:
        checker.check({"joint": action}, ["joint"])
    else:
        with pytest.raises(ValueError, match="joint"):
            checker.check({"joint": action}, ["joint"])


@st.composite
def episodes(draw):
    """1 to 3 episodes of two agents (Box observations, Discrete(3) actions, a 4-wide state) of 1 to 5 steps."""
    from ma_offline_envs.data.dataset import Episode

    made = []
    for index in range(draw(st.integers(1, 3))):
        steps = draw(st.integers(1, 5))
        floats = st.floats(-1e6, 1e6, allow_nan=False, width=32)
        observation = st.lists(st.lists(floats, min_size=2, max_size=2), min_size=steps + 1, max_size=steps + 1)
        action = st.lists(st.integers(0, 2), min_size=steps, max_size=steps)
        terminated = draw(st.booleans())
        made.append(
            Episode(
                index=index,
                seed=draw(st.integers(0, 2**31 - 1)),
                behavior={"a": "random", "b": draw(st.sampled_from(["random", "expert"]))},
                observations={a: np.asarray(draw(observation), dtype=np.float32) for a in ("a", "b")},
                actions={a: np.asarray(draw(action), dtype=np.int64) for a in ("a", "b")},
                rewards=np.asarray(draw(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=steps, max_size=steps))),
                terminations=np.asarray([False] * (steps - 1) + [terminated]),
                truncations=np.asarray([False] * (steps - 1) + [not terminated]),
                states=np.asarray(draw(st.lists(st.lists(floats, min_size=4, max_size=4), min_size=steps + 1, max_size=steps + 1))),
            )
        )
    return made


@settings(max_examples=6, deadline=None)
@given(recorded=episodes())
def test_property_what_is_written_is_what_is_read(tmp_path_factory, recorded):
    from gymnasium import spaces

    root = tmp_path_factory.mktemp("roundtrip")
    box = spaces.Box(-1e6, 1e6, (2,), np.float32)
    storage.write_dataset(
        "prop/roundtrip-v0",
        recorded,
        env_id=None,
        pettingzoo_env_id=None,
        algorithm_name="hypothesis",
        description="property test",
        ref_min_score=None,
        ref_max_score=None,
        state_space=spaces.Box(-1e6, 1e6, (4,), np.float64),
        default_actions={"a": 0, "b": 0},
        recipe={"id": "prop/roundtrip-v0"},
        observation_space=spaces.Dict({"a": box, "b": box}),
        action_space=spaces.Dict({"a": spaces.Discrete(3), "b": spaces.Discrete(3)}),
        root=root,
    )
    read = storage.read_dataset("prop/roundtrip-v0", root)
    assert read.num_episodes == len(recorded)
    for index, episode in enumerate(recorded):
        again = read.episode(index)
        for agent in ("a", "b"):
            assert np.array_equal(again.observations[agent], episode.observations[agent])
            assert np.array_equal(again.actions[agent], episode.actions[agent])
        assert np.array_equal(again.rewards, episode.rewards)
        assert np.array_equal(again.terminations, episode.terminations) and np.array_equal(again.truncations, episode.truncations)
        assert np.array_equal(again.states, episode.states) and again.seed == episode.seed
        assert again.behavior == episode.behavior
