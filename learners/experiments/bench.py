"""A pre-registered benchmark: a protocol file, a results store committed run by run, and a report made from the store alone.

The protocol is a Markdown file (e.g. ``examples/results/mamujoco/benchmark/PROTOCOL.md``)
whose last fenced ``json`` block is the machine-readable protocol: an amendment
repeats the whole block, changed, in a dated section below the first one, so
the block in force is always the last. It names the learners, the groups of
(datasets, seeds, learners) with their role ("decisive", "descriptive",
"arm"), the training budget (fields of `TrainConfig`), the order of the cells,
the score rule, the statistics and the decision rule.

Every finished run becomes one JSON file in the store, ``STORE/<dataset>/<learner>-seed<k>.json``:
its cell, full learner config, TrainConfig, the dataset's ID, sha256 and
reference scores, every evaluation row (the controls' columns included), CPU
and wall seconds, the CPU model, the package versions, the git commit of every
attempt (a killed run resumes, perhaps under later code), and a
sha256 over its own canonical content. Reading the store recomputes that sha256
and checks the file against the protocol's cell, so a tampered or misplaced
file is refused. Runs train in a scratch folder (``runs/bench/<name>/...``)
that resumes from its checkpoint after a kill; only the store is committed, and
the report never reads the scratch folders. `rerun` trains a stored run again,
in a folder of its own, and names every number in which it differs from the file.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from learners.experiments import stats
from learners.experiments.runs import ERROR_LOG, die_with_parent, line_colors, plot_curves, slug, versions
from ma_offline_envs.data.files import contained, write_atomic

if TYPE_CHECKING:
    from learners.common.training import TrainConfig

STORE_FORMAT = "ma-offline-bench-run/1"
ROLES = ("decisive", "descriptive", "arm")
ORDER_KEYS = ("seed", "group", "dataset", "learner")
PROTOCOL_KEYS = ("name", "preset", "train", "learners", "groups", "order", "score", "statistics", "decision")
JSON_BLOCK = re.compile(r"^```json[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)
REPORT = "report.md"


class ProtocolError(ValueError):
    """A protocol file that cannot be read or is incomplete."""


class StoreError(ValueError):
    """A store file that fails its checksum, lies in the wrong place or does not match the protocol's cell."""


@dataclass(frozen=True)
class Cell:
    """One run of the protocol: a learner (by its protocol name) on a dataset with a seed."""

    role: str
    dataset: str
    name: str  # the protocol's name of the learner entry, e.g. "CAST-BCQ (state)"
    learner: str  # registry name
    hyperparameters: dict[str, Any] = field(hash=False)
    requires: dict[str, Any] = field(hash=False)
    seed: int = 0

    @property
    def key(self) -> str:
        return f"{slug(self.dataset)}/{slug(self.name)}-seed{self.seed}"

    def describe(self) -> str:
        return f"{self.name} on {self.dataset} seed {self.seed}"

    def summary(self) -> dict[str, Any]:
        return {"role": self.role, "dataset": self.dataset, "name": self.name, "learner": self.learner, "seed": self.seed}


@dataclass(frozen=True)
class Protocol:
    path: Path
    spec: dict[str, Any] = field(hash=False)
    sha256: str  # of the json block in force
    cells: tuple[Cell, ...]

    @property
    def name(self) -> str:
        return self.spec["name"]

    def train_config(self, seed: int) -> TrainConfig:
        """The run's `TrainConfig`: the protocol's budget and evaluation schedule, with the cell's seed."""
        from learners.common.training import TrainConfig

        try:
            return TrainConfig(**self.spec["train"], seed=seed)
        except TypeError as err:
            raise ProtocolError(f"{self.path}: its 'train' does not fit this tree's TrainConfig ({err})") from None

    def controls(self, name: str) -> list[str]:
        return list(self.spec["learners"][name].get("controls", []))


def read_protocol(path: str | os.PathLike) -> Protocol:
    """The protocol in force: the last ``json`` block of the file, checked, with its cells in the protocol's order."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ProtocolError(f"cannot read the protocol {path}: {err.strerror or err}") from None
    blocks = JSON_BLOCK.findall(text)
    if not blocks:
        raise ProtocolError(f"{path} has no fenced json block (the machine-readable protocol)")
    try:
        spec = json.loads(blocks[-1])
    except json.JSONDecodeError as err:
        raise ProtocolError(f"{path}: the last json block is not valid JSON ({err})") from None
    missing = [key for key in PROTOCOL_KEYS if key not in spec]
    if missing:
        raise ProtocolError(f"{path}: the protocol lacks {', '.join(missing)}")
    if sorted(spec["order"]) != sorted(ORDER_KEYS):
        raise ProtocolError(f"{path}: 'order' must list each of {', '.join(ORDER_KEYS)} once, got {spec['order']}")
    cells = []
    for g, group in enumerate(spec["groups"]):
        if group.get("role") not in ROLES:
            raise ProtocolError(f"{path}: group {g} has role {group.get('role')!r}; roles are {', '.join(ROLES)}")
        if not isinstance(group.get("seeds"), int) or group["seeds"] < 1:
            raise ProtocolError(f"{path}: group {g} needs a positive number of seeds")
        for name in group["learners"]:
            if name not in spec["learners"]:
                raise ProtocolError(f"{path}: group {g} names learner {name!r}, which 'learners' does not define")
        for d, dataset in enumerate(group["datasets"]):
            for n, name in enumerate(group["learners"]):
                entry = spec["learners"][name]
                for seed in range(group["seeds"]):
                    place = {"seed": seed, "group": g, "dataset": d, "learner": n}
                    cell = Cell(
                        group["role"], dataset, name, entry["learner"], entry.get("hyperparameters", {}), entry.get("requires", {}), seed
                    )
                    cells.append((tuple(place[k] for k in spec["order"]), cell))
    ordered = [cell for _, cell in sorted(cells, key=lambda pair: pair[0])]
    keys = [cell.key for cell in ordered]
    if len(set(keys)) != len(keys):
        raise ProtocolError(f"{path}: a (dataset, learner, seed) appears twice")
    digest = hashlib.sha256(blocks[-1].encode()).hexdigest()
    return Protocol(path, spec, digest, tuple(ordered))


# --- the store ----------------------------------------------------------------------------------------------------


def _finite(value: Any) -> Any:
    """JSON without NaN or infinity (the locomotion tasks' success rate is NaN): those become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.generic):
        return _finite(value.item())
    return value


def canonical_sha256(record: dict[str, Any]) -> str:
    """sha256 of the record without its own "sha256", as sorted compact JSON."""
    body = {k: v for k, v in record.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


def store_path(store: Path, cell: Cell) -> Path:
    return contained(store / f"{cell.key}.json", store, "the results store")


def write_record(store: Path, cell: Cell, record: dict[str, Any]) -> Path:
    """Seal the record with its sha256 and write it atomically to the cell's file."""
    record = _finite(record)
    record["sha256"] = canonical_sha256(record)
    path = store_path(store, cell)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(record, indent=1, sort_keys=True, allow_nan=False) + "\n")
    return path


def read_record(path: Path) -> dict[str, Any]:
    """A store file whose sha256 matches its content; else `StoreError`."""
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise StoreError(f"{path}: not a readable JSON store file ({err})") from None
    if not isinstance(record, dict) or record.get("format") != STORE_FORMAT:
        raise StoreError(f"{path}: not a store file of format {STORE_FORMAT}")
    try:
        digest = canonical_sha256(record)
    except ValueError:  # NaN or infinity: never written by `write_record`
        digest = None
    if record.get("sha256") != digest:
        raise StoreError(f"{path}: its content does not match its sha256 (edited or damaged); refusing it")
    return record


def _check_cell(protocol: Protocol, cell: Cell, record: dict[str, Any], path: Path) -> None:
    """The record must be the cell's run, under the protocol's preset, hyperparameters and budget."""
    wanted = {"cell": cell.summary(), "preset": protocol.spec["preset"], "hyperparameters": cell.hyperparameters}
    got = {"cell": record.get("cell"), "preset": record.get("preset"), "hyperparameters": record.get("hyperparameters")}
    differing = [key for key in wanted if _finite(wanted[key]) != got[key]]
    train = record.get("train", {})
    differing += [f"train.{key}" for key, value in {**protocol.spec["train"], "seed": cell.seed}.items() if train.get(key) != value]
    if differing:
        raise StoreError(f"{path}: not the protocol's run of {cell.describe()} (it differs in {', '.join(differing)})")
    rows = record.get("evaluations") or []
    if not rows or rows[-1].get("step") != protocol.spec["train"]["steps"]:
        raise StoreError(f"{path}: the run did not reach step {protocol.spec['train']['steps']}")


def read_store(protocol: Protocol, store: Path) -> tuple[dict[str, dict[str, Any]], list[Path]]:
    """The verified records of the protocol's cells, by cell key, and the store files that belong to no cell."""
    by_key = {cell.key: cell for cell in protocol.cells}
    records, extra = {}, []
    for path in sorted(store.glob("*/*.json")) if store.is_dir() else []:
        key = path.relative_to(store).with_suffix("").as_posix()
        record = read_record(path)
        if key not in by_key:
            extra.append(path)
            continue
        _check_cell(protocol, by_key[key], record, path)
        records[key] = record
    return records, extra


# --- running cells ------------------------------------------------------------------------------------------------


def cpu_model() -> str:
    """The CPU's name, with its family, model, clock and vector units where /proc/cpuinfo gives them: virtual machines
    often name only the vendor ("AMD EPYC"), and hosts behind one name have differed twofold in matmul speed."""
    try:
        fields = {}
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if not key.strip():
                break  # the first processor's block ends at its blank line
            fields[key.strip()] = value.strip()
    except OSError:
        return platform.processor() or platform.machine()
    vectors = " ".join(f for f in ("avx512f", "avx2", "fma", "amx_tile") if f in fields.get("flags", "").split())
    details = [
        f"family {fields['cpu family']} model {fields['model']}" if "cpu family" in fields and "model" in fields else "",
        f"{float(fields['cpu MHz']):.0f} MHz" if "cpu MHz" in fields else "",
        vectors,
    ]
    name = fields.get("model name") or platform.processor() or platform.machine()
    return f"{name} ({', '.join(d for d in details if d)})" if any(details) else name


def matmul_gflops(size: int = 1024, repeats: int = 10) -> float:
    """One thread's fp32 matmul speed now (about a second): the yardstick for comparing CPU seconds across hosts."""
    import torch

    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b  # warm-up
    start = time.process_time()
    for _ in range(repeats):
        a @ b
    return round(2 * size**3 * repeats / max(time.process_time() - start, 1e-9) / 1e9, 1)


def git_state() -> dict[str, Any]:
    """The commit of the tree that ran, and whether its tracked files had changes (None outside a git checkout)."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    changes = git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"commit": commit, "dirty": None if changes is None else bool(changes)}


def _last_row(progress: Path) -> dict[str, str] | None:
    """The last evaluation row of a run folder's progress.csv, or None (no file, or no row yet)."""
    try:
        rows = list(csv.DictReader(progress.read_text().splitlines()))
    except (OSError, csv.Error):
        return None
    return rows[-1] if rows else None


def _logged_step(folder: Path) -> int:
    """The last step a run folder's progress.csv records (0 for a fresh folder): where this attempt's timing starts."""
    row = _last_row(folder / "progress.csv")
    try:
        return int(row["step"]) if row else 0
    except (KeyError, TypeError, ValueError):
        return 0


def default_store(protocol_file: Path) -> Path:
    """Where the results store lies unless told otherwise: `store/` beside the protocol file."""
    return protocol_file.parent / "store"


def default_scratch(protocol: Protocol) -> Path:
    """Where `run` keeps the protocol's run folders unless told otherwise."""
    return Path("runs") / "bench" / slug(protocol.name)


def run_folder(scratch: Path, cell: Cell) -> Path:
    return contained(scratch / slug(cell.dataset) / slug(cell.name) / f"seed{cell.seed}", scratch, "the scratch folder")


def attempts_file(scratch: Path, cell: Cell) -> Path:
    """The cell's attempts log, beside its run folder."""
    return contained(run_folder(scratch, cell).with_name(f"seed{cell.seed}.attempts.json"), scratch, "the scratch folder")


def log_attempt(scratch: Path, cell: Cell, from_step: int) -> list[dict[str, Any]]:
    """Append this attempt (the step it starts from, the tree it runs, when, on which CPU at what one-thread matmul
    speed) to the cell's attempts file beside its run
    folder, and return every attempt so far: a run resumed across sessions may have run several commits' code."""
    path = attempts_file(scratch, cell)
    try:
        attempts = json.loads(path.read_text())
    except (OSError, ValueError):
        attempts = []
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    attempts.append({"from_step": from_step, "git": git_state(), "started": now, "cpu": cpu_model(), "matmul_gflops_fp32": matmul_gflops()})
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(attempts, indent=1) + "\n")
    return attempts


def run_cell(protocol: Protocol, cell: Cell, store: Path, scratch: Path, progress: bool = False) -> Path:
    """Train one cell in its scratch folder (resuming it if present) and write its store file; returns that file."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    import learners
    from learners.common.training import learner_config
    from learners.experiments.runs import _dataset

    train = protocol.train_config(cell.seed)
    dataset = _dataset(cell.dataset, None)
    preset = protocol.spec["preset"]
    learner = learners.make(cell.learner, learners.LearnerSpec.from_dataset(dataset), seed=cell.seed, preset=preset, **cell.hyperparameters)
    run_config = {"label": cell.name, "preset": preset, "hyperparameters": cell.hyperparameters}
    resolved = learner_config(learner, run_config)
    wrong = {k: resolved.get(k) for k, v in cell.requires.items() if resolved.get(k) != v}
    if wrong:
        raise ProtocolError(f"{cell.describe()}: the protocol requires {cell.requires}, this tree's learner has {wrong}")
    folder = run_folder(scratch, cell)
    timed_from = _logged_step(folder)
    attempts = log_attempt(scratch, cell, timed_from)
    cpu, wall = time.process_time(), time.perf_counter()
    history = learners.train(learner, dataset, train, learner_name=cell.learner, out_dir=folder, progress=progress, run_config=run_config)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    ours = dataset.metadata.get("ma_offline_envs", {})
    record = {
        "format": STORE_FORMAT,
        "protocol": {"name": protocol.name, "sha256": protocol.sha256},
        "cell": cell.summary(),
        "preset": preset,
        "hyperparameters": cell.hyperparameters,
        "learner_config": resolved,
        "train": asdict(train),
        "dataset": {
            "id": dataset.dataset_id,
            "sha256": ours.get("checksum", {}).get("digest"),
            "ref_min_score": dataset.reference_scores.get("ref_min_score"),
            "ref_max_score": dataset.reference_scores.get("ref_max_score"),
        },
        "evaluations": history,
        "cpu_seconds": cpu,
        "wall_seconds": wall,
        "timed_from_step": timed_from,  # a resumed run's earlier attempts are not in the seconds above
        "cpu_model": attempts[-1]["cpu"],  # read once, as this attempt started
        "versions": versions(),
        "git": attempts[-1]["git"],  # the tree as this attempt started (each cell runs in a fresh process)
        "attempts": attempts,  # a killed run's earlier attempts, from the step each resumed at; steps before the first unknown
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    return write_record(store, cell, json.loads(json.dumps(record, default=str)))


def _attempt(
    protocol: Protocol, cell: Cell, store: Path, scratch: Path, deadline: float | None = None
) -> tuple[Path | None, str | None, str | None]:
    """(store file, None, None); (None, the error's line, None) with the traceback in the run folder's error.log; or
    (None, None, why it was deferred) where, with its dataset ready (built first, for minutes, where it was absent:
    the projection does not count a build), the run would no longer finish by the `deadline`."""
    import ma_offline_envs

    try:
        if deadline is not None:
            if cell.dataset not in local_datasets():
                ma_offline_envs.load_dataset(cell.dataset, progress=False)  # builds it; `run_cell` then loads it
            left = wall_seconds_left(protocol, cell, read_store(protocol, store)[0], scratch, cpu_model())
            if not ends_by(left, time.time(), deadline):
                return None, None, deferral(left, deadline, " once its dataset was ready")
        return run_cell(protocol, cell, store, scratch), None, None
    except Exception as err:  # one run's failure must not end the others
        folder = run_folder(scratch, cell)
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(folder / ERROR_LOG, traceback.format_exc())
        return None, f"{type(err).__name__}: {err}", None


def rerun(protocol: Protocol, path: Path, scratch: Path, progress: bool = False) -> tuple[Path, list[str]]:
    """Train a store file's run again from step 0 in a new folder under `scratch`; its new store file and the numbers
    that differ from the stored ones (none: the run reproduced). A run depends only on its seed, dataset and code."""
    stored = read_record(path)
    cell = next((c for c in protocol.cells if c.summary() == stored.get("cell")), None)
    if cell is None:
        raise StoreError(f"{path}: its run ({stored.get('cell')}) is no cell of the protocol in force")
    _check_cell(protocol, cell, stored, path)
    scratch.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f"rerun-{slug(cell.name)}-seed{cell.seed}-", dir=scratch))  # never resumes a run
    fresh = run_cell(protocol, cell, folder / "store", folder, progress=progress)
    return fresh, record_differences(stored, read_record(fresh))


def record_differences(stored: dict[str, Any], fresh: dict[str, Any]) -> list[str]:
    """One line per dataset checksum or evaluation number (return, loss, control) in which two records of a cell differ."""
    lines = []
    if stored["dataset"]["sha256"] != fresh["dataset"]["sha256"]:
        lines.append(f"dataset sha256: {stored['dataset']['sha256']} stored, {fresh['dataset']['sha256']} now")
    left = {row["step"]: row for row in stored["evaluations"]}
    for row in fresh["evaluations"]:
        before = left.pop(row["step"], None)
        if before is None:
            lines.append(f"step {row['step']}: not in the store file")
            continue
        lines += [
            f"step {row['step']} {key}: {before.get(key)!r} stored, {row.get(key)!r} now"
            for key in sorted(set(before) | set(row))
            if before.get(key) != row.get(key)
        ]
    return lines + [f"step {step}: not in the rerun" for step in left]


def host_difference(protocol: Protocol, stored: dict[str, Any], fresh: dict[str, Any]) -> list[str]:
    """Where a rerun ran on another kind of CPU than its stored run: that, and both runs' scores. Another CPU's kernels
    (AVX-512 against AVX2) round a float's last bits otherwise, and training grows the difference, so only the scores
    compare; none where the hosts are of one kind."""
    hosts = [host_kind(r.get("cpu_model", "")) for r in (stored, fresh)]
    if hosts[0] == hosts[1]:
        return []
    score = protocol.spec["score"]
    stored_score, fresh_score = (run_score(r, score["column"], score["last_evaluations"]) for r in (stored, fresh))
    scores = "" if stored_score is None or fresh_score is None else f"; normalized score {stored_score:.2f} stored, {fresh_score:.2f} now"
    return [
        f"the stored run ran on {hosts[0]}, the rerun on {hosts[1]}: another CPU's kernels round the last bits of a float "
        f"otherwise and training grows the difference, so only the scores compare{scores}"
    ]


def pending_cells(protocol: Protocol, store: Path) -> list[Cell]:
    """The protocol's cells without a store file, in the protocol's order."""
    records, _ = read_store(protocol, store)
    return [cell for cell in protocol.cells if cell.key not in records]


class Outcome(NamedTuple):
    """What `run_benchmark` yields for a cell: its store file, or why it failed, or why it was not started."""

    cell: Cell
    path: Path | None = None  # the store file of a finished run
    error: str | None = None  # a failed run's error line (its traceback: the run folder's error.log)
    deferred: str | None = None  # why the cell was not started: it would not have finished before the deadline


def run_benchmark(
    protocol: Protocol,
    store: Path,
    scratch: Path,
    workers: int = 1,
    max_runs: int | None = None,
    progress: bool = True,
    deadline: float | None = None,
) -> Iterator[Outcome]:
    """Run the next pending cells, `workers` single-thread processes at a time, in the protocol's order.

    With a `deadline` (a `time.time()` value) a cell starts only if its projected wall time (`wall_seconds_left`)
    ends before it: a machine that does not outlive the session loses a run still going, so a cell that would not
    finish is passed over for a later, shorter one, and yielded as deferred at the end; the next `run` starts with it.
    A run checks again once its dataset is loaded, since building an absent one takes minutes the projection leaves out.
    """
    import ma_offline_envs

    queue = pending_cells(protocol, store)
    for cell in queue:
        protocol.train_config(cell.seed)  # a protocol this tree cannot train fails before any run starts
    host = cpu_model()

    def next_cell() -> Cell | None:
        """The first queued cell that would finish by the deadline, projected from the store as it is now."""
        if deadline is None:
            return queue[0] if queue else None
        records = read_store(protocol, store)[0]
        now = time.time()
        return next((cell for cell in queue if ends_by(wall_seconds_left(protocol, cell, records, scratch, host), now, deadline)), None)

    # Build the first run's dataset here, with a progress bar, before any worker starts; a later dataset is built by
    # the first run that needs it (under the datasets root's lock, which another run of it waits on) while the other
    # core keeps training.
    first = next_cell()
    if first is not None:
        ma_offline_envs.load_dataset(first.dataset, progress=progress)
    os.environ["OMP_NUM_THREADS"] = "1"  # inherited by the workers
    # One fresh process per cell (Python 3.11+), one worker included, so that a cell runs the tree as it is when it
    # starts, which its record names: a long benchmark process would otherwise run the code it imported at its start.
    fresh = {"max_tasks_per_child": 1} if sys.version_info >= (3, 11) else {}
    running: dict[Future, Cell] = {}
    started = 0
    with ProcessPoolExecutor(max_workers=max(workers, 1), initializer=die_with_parent, **fresh) as pool:
        while True:
            while len(running) < max(workers, 1) and (max_runs is None or started < max_runs):
                cell = next_cell()
                if cell is None:
                    break
                queue.remove(cell)
                running[pool.submit(_attempt, protocol, cell, store, scratch, deadline)] = cell
                started += 1
            if not running:
                break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                yield Outcome(running.pop(future), *future.result())
    if deadline is not None and (max_runs is None or started < max_runs):
        records = read_store(protocol, store)[0]
        for cell in queue:
            yield Outcome(cell, deferred=deferral(wall_seconds_left(protocol, cell, records, scratch, host), deadline))


def deferral(left: float | None, deadline: float, when: str = "") -> str:
    """Why a cell needing `left` wall seconds (None: no projection) `when` was not started before the deadline."""
    why = "no projection" if left is None else f"projected {left / 60:.0f} min"
    return f"{why}{when}, would not finish by {datetime.fromtimestamp(deadline):%H:%M}"


def parse_deadline(text: str, now: datetime | None = None) -> float:
    """A `--deadline` as a `time.time()` value: "HH:MM" (local time) is the next time the clock shows it, tomorrow's
    when today's has passed, so a session that runs past midnight can name its end; an ISO date and time in the past
    is an error."""
    now = now or datetime.now()
    try:
        if re.fullmatch(r"\d{1,2}:\d{2}", text):
            hours, minutes = map(int, text.split(":"))
            when = now.replace(hour=hours, minute=minutes, second=0, microsecond=0)
            if when <= now:
                when += timedelta(days=1)
        else:
            when = datetime.fromisoformat(text)
    except ValueError as err:
        raise ValueError(f"--deadline {text!r}: give HH:MM or an ISO date and time ({err})") from None
    if when.tzinfo is None and now.tzinfo is not None:
        when = when.replace(tzinfo=now.tzinfo)
    if when <= now:
        raise ValueError(f"--deadline {text!r} is past (now {now.isoformat(timespec='minutes')})")
    return when.timestamp()


# --- projection ---------------------------------------------------------------------------------------------------


def evaluation_episodes(protocol: Protocol, controls: int) -> int:
    """Episodes one run evaluates: the policy at every evaluation plus each of its `controls` where they run."""
    train = protocol.train_config(0)
    steps = sorted({*range(train.eval_every, train.steps + 1, train.eval_every), train.steps})
    return sum(train.episodes_at(s) * (1 + (controls if train.controls_at(s) else 0)) for s in steps)


def _rate_seconds(protocol: Protocol, cell: Cell) -> float | None:
    """A cell's CPU seconds from the protocol's projection rates (None where it gives none)."""
    steps = protocol.spec["train"]["steps"]
    projection = protocol.spec.get("projection", {})
    task = cell.dataset.split("/")[1] if cell.dataset.count("/") >= 2 else cell.dataset
    rate = projection.get("updates_per_cpu_second", {}).get(cell.learner, {}).get(task)
    if rate is None:
        return None
    episodes = evaluation_episodes(protocol, len(protocol.controls(cell.name)))
    return steps / rate + episodes * projection.get("evaluation_cpu_seconds_per_episode", 0.0)


def _measured_seconds(protocol: Protocol, record: dict[str, Any]) -> float | None:
    """A stored run's CPU seconds scaled to the whole budget (its attempt's seconds cover the steps it trained)."""
    steps = protocol.spec["train"]["steps"]
    return record["cpu_seconds"] * steps / (steps - record["timed_from_step"]) if record["timed_from_step"] < steps else None


def host_factor(protocol: Protocol, records: dict[str, dict[str, Any]]) -> float | None:
    """How much slower (>1) the stored runs were than the protocol's rates: the median ratio, None without runs."""
    by_key = {cell.key: cell for cell in protocol.cells}
    ratios = []
    for key, record in records.items():
        measured, rated = _measured_seconds(protocol, record), _rate_seconds(protocol, by_key[key])
        if measured is not None and rated:
            ratios.append(measured / rated)
    return float(np.median(ratios)) if ratios else None


def host_kind(model: str) -> str:
    """A `cpu_model` without its clock, which virtual machines of one kind report a few MHz apart."""
    return re.sub(r", \d+ MHz", "", model)


def projected_seconds(
    protocol: Protocol, cell: Cell, records: dict[str, dict[str, Any]], host: str | None = None
) -> tuple[float | None, str]:
    """A cell's CPU seconds on `host` (a `cpu_model`; None: on the stored runs' hosts, pooled).

    Measured in the store (same learner entry and dataset) on `host`; else measured on other hosts, times how much
    `host` needs of their time (the ratio of `host_factor`s: one such host ran these cells 9 times faster than
    another); else the protocol's rates times the `host_factor` of `host`'s stored runs (or of all of them, where
    `host` has none): the rates were measured on one host, and hosts differ.
    """
    kind = None if host is None else host_kind(host)
    here = {k: r for k, r in records.items() if kind is None or host_kind(r.get("cpu_model", "")) == kind}
    others = {k: r for k, r in records.items() if k not in here}

    def measured(runs: dict[str, dict[str, Any]]) -> list[float]:
        return [
            seconds
            for r in runs.values()
            if r["cell"]["name"] == cell.name
            and r["cell"]["dataset"] == cell.dataset
            and (seconds := _measured_seconds(protocol, r)) is not None
        ]

    def runs(n: int) -> str:
        return f"{n} run{'s' * (n > 1)}"

    if own := measured(here):
        return float(np.mean(own)), f"measured ({runs(len(own))})"
    mine, theirs = host_factor(protocol, here), host_factor(protocol, others)
    if elsewhere := measured(others):
        if mine is None or theirs is None:
            return float(np.mean(elsewhere)), f"measured ({runs(len(elsewhere))})"
        ratio = mine / theirs
        return float(np.mean(elsewhere)) * ratio, f"measured on other hosts ({runs(len(elsewhere))}) x {ratio:.2f} (this host)"
    seconds = _rate_seconds(protocol, cell)
    if seconds is None:
        return None, "no rate"
    factor = mine if mine is not None else host_factor(protocol, records)
    if factor is None:
        return seconds, "protocol rate"
    return seconds * factor, f"protocol rate x {factor:.2f} ({'this host' if mine is not None and others else 'stored runs'})"


def ends_by(left: float | None, start: float, deadline: float) -> bool:
    """Whether a cell needing `left` wall seconds (None: no projection) and starting at `start` ends by `deadline`."""
    return left is not None and start + left <= deadline


def wall_factor(records: dict[str, dict[str, Any]]) -> float:
    """Wall seconds per CPU second of the stored runs (their median, at least 1): what else shared the cores."""
    ratios = [r["wall_seconds"] / r["cpu_seconds"] for r in records.values() if r.get("cpu_seconds", 0) > 0]
    return max(1.0, float(np.median(ratios))) if ratios else 1.0


def wall_seconds_left(
    protocol: Protocol, cell: Cell, records: dict[str, dict[str, Any]], scratch: Path, host: str | None = None
) -> float | None:
    """The wall seconds a cell still needs on `host`: its projected CPU seconds for the steps its run folder has not logged,
    times the stored runs' `wall_factor`; None without a projection. A dataset still to build is not counted (a run
    checks the deadline again once its dataset is ready: `_attempt`)."""
    seconds, _ = projected_seconds(protocol, cell, records, host)
    if seconds is None:
        return None
    steps = protocol.spec["train"]["steps"]
    done = min(_logged_step(run_folder(scratch, cell)), steps)
    return seconds * (steps - done) / steps * wall_factor(records)


def dry_run_lines(protocol: Protocol, store: Path, max_runs: int | None = None) -> list[str]:
    """The cells `run` would train next, in order, with projected core-hours, and the totals by role."""
    records, _ = read_store(protocol, store)
    pending = [cell for cell in protocol.cells if cell.key not in records]
    planned = pending[:max_runs]
    lines = [
        f"protocol {protocol.name} ({protocol.path}): {len(protocol.cells)} cells, {len(records)} in the store, "
        f"{len(pending)} to run; planned now: {len(planned)}",
        f"{'#':>3}  {'role':<11} {'dataset':<42} {'learner':<18} {'seed':>4} {'core-h':>7}  projected from",
    ]
    totals: dict[str, float] = {}
    unknown = 0
    host = cpu_model()
    for i, cell in enumerate(planned, 1):
        seconds, source = projected_seconds(protocol, cell, records, host)
        hours = "?" if seconds is None else f"{seconds / 3600:.2f}"
        lines.append(f"{i:>3}  {cell.role:<11} {cell.dataset:<42} {cell.name:<18} {cell.seed:>4} {hours:>7}  {source}")
        if seconds is None:
            unknown += 1
        else:
            totals[cell.role] = totals.get(cell.role, 0.0) + seconds / 3600
    summary = ", ".join(f"{role} {hours:.1f}" for role, hours in totals.items())
    without = f"; cells without a rate: {unknown}" if unknown else ""
    lines.append(f"projected core-hours: {sum(totals.values()):.1f} ({summary or 'none'}){without}")
    return lines


def deadline_plan(
    protocol: Protocol, store: Path, scratch: Path, workers: int, deadline: float, now: float
) -> list[tuple[Cell, float, float]]:
    """The cells `run --deadline` would start, as (cell, start, end) in seconds from `now`: each free worker takes the
    first pending cell, in the protocol's order, whose `wall_seconds_left` ends by the deadline."""
    records, _ = read_store(protocol, store)
    pending = [cell for cell in protocol.cells if cell.key not in records]
    host = cpu_model()
    queue = [(cell, wall_seconds_left(protocol, cell, records, scratch, host)) for cell in pending]
    free = [0.0] * max(workers, 1)  # when each worker is next free
    plan = []
    while free and queue:
        start = min(free)
        pick = next((i for i, (_, left) in enumerate(queue) if ends_by(left, now + start, deadline)), None)
        free.remove(start)
        if pick is not None:
            cell, left = queue.pop(pick)
            plan.append((cell, start, start + left))
            free.append(start + left)
    return plan


def local_datasets() -> set[str]:
    """The IDs of the datasets on this machine now (a cell whose dataset is not among them builds it first)."""
    import ma_offline_envs

    return {info.dataset_id for info in ma_offline_envs.list_datasets() if info.local}


def deadline_lines(protocol: Protocol, store: Path, scratch: Path, workers: int, deadline: float) -> list[str]:
    """`--dry-run --deadline`: the cells that would start before the deadline, when, and when each would end."""
    now = time.time()
    plan = deadline_plan(protocol, store, scratch, workers, deadline, now)
    left = len(pending_cells(protocol, store)) - len(plan)
    by = datetime.fromtimestamp(deadline).strftime("%H:%M")
    local = local_datasets()
    lines = [f"by {by} with {workers} worker{'s' * (workers > 1)}: {len(plan)} cells start, {left} wait for a later run"]
    for cell, start, end in plan:
        build = "" if cell.dataset in local else "  (builds its dataset first, minutes not counted; it then checks the deadline again)"
        local.add(cell.dataset)
        lines.append(f"  start +{start / 60:>4.0f} min, end +{end / 60:>4.0f} min  {cell.describe()}{build}")
    return lines


def minutes_left(scratch: Path, cell: Cell, step: int, steps: int, logged_at: float, now: float) -> str:
    """ ", about N min to go" at the pace of the cell's last attempt (its steps over the time from its start to its last
    log, evaluations included), less the time since that log; "" before the attempt has logged a step."""
    try:
        attempts = json.loads(attempts_file(scratch, cell).read_text())
        last = attempts[-1]
        started = datetime.fromisoformat(last["started"]).timestamp()
        done = step - int(last["from_step"])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return ""
    if done <= 0 or logged_at <= started:
        return ""
    left = (steps - step) * (logged_at - started) / done - (now - logged_at)
    return f", about {max(left, 0.0) / 60:.0f} min to go"


def status_lines(protocol: Protocol, store: Path, scratch: Path) -> list[str]:
    """Where the benchmark stands: the cells stored, by role, and every unstored cell that has a run folder, with its
    last logged step and return and how long ago it last logged (a folder that stopped logging is a killed run's, which
    `run` resumes), then the next cells to start."""
    records, extra = read_store(protocol, store)
    roles = dict.fromkeys(cell.role for cell in protocol.cells)
    counts = ", ".join(
        f"{role} {sum(c.key in records for c in protocol.cells if c.role == role)}/{sum(c.role == role for c in protocol.cells)}"
        for role in roles
    )
    lines = [f"protocol {protocol.name}: {len(records)} of {len(protocol.cells)} cells in the store ({counts})"]
    if extra:
        lines.append(f"store files of no cell (superseded, unscored): {len(extra)}")
    steps, now = protocol.spec["train"]["steps"], time.time()
    begun, fresh = [], []
    for cell in protocol.cells:
        if cell.key in records:
            continue
        progress = run_folder(scratch, cell) / "progress.csv"
        row = _last_row(progress)
        if row is None:
            fresh.append(cell)
            continue
        logged_at = progress.stat().st_mtime
        minutes = (now - logged_at) / 60
        try:
            score = f"{float(row.get('return_mean') or 'nan'):.1f}"
        except ValueError:
            score = "?"
        pace = minutes_left(scratch, cell, int(row.get("step") or 0), steps, logged_at, now)
        begun.append(f"  {cell.describe()}: step {row.get('step')} of {steps}, return {score}, logged {minutes:.0f} min ago{pace}")
    lines += [f"begun, not stored ({scratch}):", *begun] if begun else [f"no unstored cell has a run folder in {scratch}"]
    lines += ["next to start:", *[f"  {cell.describe()} ({cell.role})" for cell in fresh[:3]]] if fresh else ["every cell has begun"]
    return lines


# --- the report ---------------------------------------------------------------------------------------------------


def run_score(record: dict[str, Any], column: str, last: int) -> float | None:
    """The normalized mean of `column` over the run's last `last` evaluations (None where a row lacks it)."""
    values = [row.get(column) for row in record["evaluations"][-last:]]
    if len(values) < last or any(v is None for v in values):
        return None
    lo, hi = record["dataset"]["ref_min_score"], record["dataset"]["ref_max_score"]
    if lo is None or hi is None:
        raise StoreError(f"{record['cell']['dataset']} has no reference scores in the store; cannot normalize")
    return 100.0 * (float(np.mean(values)) - lo) / (hi - lo)


@dataclass
class Scores:
    """Normalized run scores by (dataset, entry) and each run's curve; an entry is a learner or "LEARNER [control]"."""

    runs: dict[tuple[str, str], dict[int, float]] = field(default_factory=dict)
    raw: dict[tuple[str, str], dict[int, float]] = field(default_factory=dict)
    curves: dict[tuple[str, str], list[dict[str, Any]]] = field(default_factory=dict)
    entries: list[str] = field(default_factory=list)

    def tasks(self, entry: str, datasets: list[str]) -> list[np.ndarray] | None:
        """The entry's scores on each dataset, or None if it lacks runs on one of them."""
        found = [np.array(list(self.runs.get((d, entry), {}).values())) for d in datasets]
        return found if all(len(f) for f in found) else None


def collect_scores(protocol: Protocol, records: dict[str, dict[str, Any]]) -> Scores:
    column, last = protocol.spec["score"]["column"], protocol.spec["score"]["last_evaluations"]
    scores = Scores()
    for cell in protocol.cells:
        record = records.get(cell.key)
        if record is None:
            continue
        for entry, col in [(cell.name, column)] + [(f"{cell.name} [{c}]", f"{c}_{column}") for c in protocol.controls(cell.name)]:
            value = run_score(record, col, last)
            if value is None:
                continue
            if entry not in scores.entries:
                scores.entries.append(entry)
            scores.runs.setdefault((cell.dataset, entry), {})[cell.seed] = value
            scores.raw.setdefault((cell.dataset, entry), {})[cell.seed] = float(np.mean([r[col] for r in record["evaluations"][-last:]]))
            lo, hi = record["dataset"]["ref_min_score"], record["dataset"]["ref_max_score"]
            curve = [
                (r["step"], r[col], math.nan, 100.0 * (r[col] - lo) / (hi - lo)) for r in record["evaluations"] if r.get(col) is not None
            ]
            scores.curves.setdefault((cell.dataset, entry), []).append({"label": entry, "seed": cell.seed, "curve": curve})
    return scores


def _datasets(protocol: Protocol, role: str | None = None) -> list[str]:
    groups = [g for g in protocol.spec["groups"] if role is None or g["role"] == role]
    return list(dict.fromkeys(d for g in groups for d in g["datasets"]))


def _planned_entries(protocol: Protocol, dataset: str) -> list[str]:
    """The learners the protocol trains on `dataset`, each followed by its controls, in the protocol's order."""
    names = dict.fromkeys(cell.name for cell in protocol.cells if cell.dataset == dataset)
    return [entry for name in names for entry in [name, *(f"{name} [{c}]" for c in protocol.controls(name))]]


def verdict(protocol: Protocol, scores: Scores, options: dict[str, Any]) -> tuple[bool | None, list[str]]:
    """The decision rule on the runs in the store: (holds, lines); holds is None while a named learner lacks a decisive task."""
    rule = protocol.spec["decision"]
    datasets = _datasets(protocol, rule["role"])
    mine = scores.tasks(rule["method"], datasets)
    lines, outcomes = [], []
    for baseline in rule["baselines"]:
        theirs = scores.tasks(baseline, datasets)
        if mine is None or theirs is None:
            lines.append(f"- P({rule['method']} > {baseline}): not computable yet (a {rule['role']} task has no run of one of them)")
            outcomes.append(None)
            continue
        estimate = stats.improvement_estimate(mine, theirs, **options)
        outcomes.append(estimate.low > rule["lower_bound_above"])
        relation = "above" if outcomes[-1] else "not above"
        lines.append(f"- P({rule['method']} > {baseline}) = {estimate}: lower bound {relation} {rule['lower_bound_above']}")
    holds = False if False in outcomes else None if None in outcomes else True
    return holds, lines


def paired_entries(protocol: Protocol) -> list[tuple[str, str]]:
    """(entry, reference) pairs run on the same seeds, whose per-seed difference says what one change does: a learner
    against each of its controls (its own runs executed otherwise), and an entry with hyperparameters against the entry
    of the same learner without any (the arm: the same learner reading the state)."""
    learners_spec = protocol.spec["learners"]
    plain = {entry["learner"]: name for name, entry in learners_spec.items() if not entry.get("hyperparameters")}
    pairs = [(name, f"{name} [{control}]") for name in learners_spec for control in protocol.controls(name)]
    pairs += [
        (name, plain[entry["learner"]])
        for name, entry in learners_spec.items()
        if entry.get("hyperparameters") and entry["learner"] in plain
    ]
    return pairs


def variant_lines(protocol: Protocol, scores: Scores, options: dict[str, Any]) -> list[str]:
    """P(V > X) on the decision's tasks for each variant V of the rule's method (its learner with other
    hyperparameters: the arm's reading of the global state, as the paper's release ran it) against every other
    entry: how the comparison comes out where the method runs as the release ran it. Descriptive: the rule decides."""
    rule = protocol.spec["decision"]
    variants = [name for name, reference in paired_entries(protocol) if reference == rule["method"]]
    datasets = _datasets(protocol, rule["role"])
    found = {v: tasks for v in variants if (tasks := scores.tasks(v, datasets)) is not None}
    if not found:
        return []
    level = f"{100 * options['confidence']:.0f}%"
    lines = [
        f"## Variants of {rule['method']}: P(V > X) on the {rule['role']} tasks",
        "",
        f"Each variant V is {rule['method']} with other hyperparameters (the arm), against every entry [{level} stratified "
        "bootstrap]. Descriptive: the verdict above is the rule's.",
        "",
        "| X | " + " | ".join(found) + " |",
        "|---|" + "---|" * len(found),
    ]
    for entry in scores.entries:
        theirs = scores.tasks(entry, datasets)
        cells = [
            "" if theirs is None or entry == v else str(stats.improvement_estimate(mine, theirs, **options)) for v, mine in found.items()
        ]
        if any(cells):
            lines.append(f"| {entry} | " + " | ".join(cells) + " |")
    return lines + [""]


def paired_lines(protocol: Protocol, scores: Scores, options: dict[str, Any]) -> list[str]:
    """Per task, the mean over shared seeds of (entry - reference) in normalized score, its interval, and how many
    seeds the entry is ahead in: a paired comparison, tighter than comparing the two entries' spreads."""
    level = f"{100 * options['confidence']:.0f}%"
    lines = [
        "## Paired by seed: what one change does",
        "",
        f"Normalized score of the first minus the second on the same seeds, mean [{level} bootstrap over seeds], and the",
        "seeds on which the first is ahead. A control is the same runs executed otherwise; an arm entry differs from its",
        "learner's plain entry only in its hyperparameters.",
        "",
        "| first - second | task | seeds | mean difference | first ahead |",
        "|---|---|---|---|---|",
    ]
    rows = 0
    for first, second in paired_entries(protocol):
        for dataset in _datasets(protocol):
            a, b = scores.runs.get((dataset, first), {}), scores.runs.get((dataset, second), {})
            seeds = sorted(set(a) & set(b))
            if not seeds:
                continue
            differences = np.array([a[s] - b[s] for s in seeds])
            estimate = stats.mean_estimate(differences, **options)
            lines.append(
                f"| {first} - {second} | `{dataset}` | {len(seeds)} | {estimate} | {int((differences > 0).sum())} of {len(seeds)} |"
            )
            rows += 1
    return lines + ([] if rows else ["| (no pair has runs on a shared seed yet) | | | | |"]) + [""]


def _bootstrap_options(protocol: Protocol) -> dict[str, Any]:
    s = protocol.spec["statistics"]
    return {"resamples": s["bootstrap_resamples"], "seed": s["bootstrap_seed"], "confidence": s["confidence"]}


def report_markdown(protocol: Protocol, records: dict[str, dict[str, Any]], extra: list[Path], figures: list[str]) -> str:
    options = _bootstrap_options(protocol)
    scores = collect_scores(protocol, records)
    missing = [cell for cell in protocol.cells if cell.key not in records]
    decisive_missing = [cell for cell in missing if cell.role == protocol.spec["decision"]["role"]]
    level = f"{100 * options['confidence']:.0f}%"
    title = f"# Benchmark report: {protocol.name}"
    if missing:
        title += f" (INTERIM: {len(records)} of {len(protocol.cells)} cells in the store)"
    lines = [
        title,
        "",
        f"Made by `ma-offline bench report {protocol.path}` from the store alone: {len(records)} run files, each verified by "
        f"its sha256 and against its protocol cell. Protocol json sha256 `{protocol.sha256[:16]}`. "
        f"Score: the mean of a run's last {protocol.spec['score']['last_evaluations']} evaluations, normalized "
        "100 * (R - random) / (reference - random) with the dataset's own references. Intervals: "
        f"{level} percentile bootstrap, {options['resamples']} resamples, seed {options['seed']} (stratified across tasks).",
        "",
        "## Verdict",
        "",
    ]
    holds, rule_lines = verdict(protocol, scores, options)
    rule = protocol.spec["decision"]
    statement = "holds" if holds else "does not hold at this budget"
    if holds is None:
        statement = "cannot be decided yet"
    prefix = ""
    if decisive_missing:
        planned = max(g["seeds"] for g in protocol.spec["groups"] if g["role"] == rule["role"])
        counts = [len(scores.runs.get((d, e), {})) for d in _datasets(protocol, rule["role"]) for e in [rule["method"], *rule["baselines"]]]
        seeds = f"{min(counts)}" if min(counts) == max(counts) else f"{min(counts)}-{max(counts)}"
        so_far = f"{seeds} of {planned} seeds per task and learner"
        prefix = f"INTERIM ({len(decisive_missing)} {rule['role']} cells missing; {so_far}): on the runs so far, "
    lines += [
        f"{prefix}the paper's claim **{statement}**: the rule asks that on the {rule['role']} tasks the lower bound of "
        f"P({rule['method']} > X) exceed {rule['lower_bound_above']} for each X of {', '.join(rule['baselines'])}.",
        "",
        *rule_lines,
        "",
    ]
    paper = protocol.spec.get("paper_table2", {})
    for dataset in _datasets(protocol):
        role = next(g["role"] for g in protocol.spec["groups"] if dataset in g["datasets"])
        lines += [
            f"## `{dataset}` ({role})",
            "",
            f"| learner | seeds | return (mean) | paper Table 2 (return) | normalized mean [{level}] | normalized per seed |",
            "|---|---|---|---|---|---|",
        ]
        for entry in _planned_entries(protocol, dataset):
            runs = scores.runs.get((dataset, entry), {})
            published = paper.get(dataset, {}).get(entry)
            cells = [entry, str(len(runs)), "", "" if published is None else f"{published:.1f}", "", ""]
            if runs:
                cells[2] = f"{np.mean(list(scores.raw[(dataset, entry)].values())):.1f}"
                cells[4] = str(stats.mean_estimate(np.array(list(runs.values())), **options))
                cells[5] = ", ".join(f"{runs[s]:.1f}" for s in sorted(runs))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    scopes = [("decisive tasks", _datasets(protocol, rule["role"])), ("all tasks", _datasets(protocol))]
    lines += ["## Across tasks", "", f"Interquartile mean of the runs' normalized scores [{level} stratified bootstrap].", ""]
    lines += ["| learner | " + " | ".join(f"IQM, {name}" for name, _ in scopes) + " |", "|---|" + "---|" * len(scopes)]
    for entry in scores.entries:
        cells = [scores.tasks(entry, datasets) for _, datasets in scopes]
        if all(c is None for c in cells):
            continue
        lines.append(f"| {entry} | " + " | ".join("" if c is None else str(stats.iqm_estimate(c, **options)) for c in cells) + " |")
    lines += ["", f"## Probability of improvement P({rule['method']} > X)", ""]
    lines += ["| X | " + " | ".join(name for name, _ in scopes) + " |", "|---|" + "---|" * len(scopes)]
    for entry in scores.entries:
        if entry == rule["method"]:
            continue
        cells = []
        for _, datasets in scopes:
            mine, theirs = scores.tasks(rule["method"], datasets), scores.tasks(entry, datasets)
            cells.append("" if mine is None or theirs is None else str(stats.improvement_estimate(mine, theirs, **options)))
        if any(cells):
            lines.append(f"| {entry} | " + " | ".join(cells) + " |")
    lines += ["", *variant_lines(protocol, scores, options), *paired_lines(protocol, scores, options)]
    lines += ["## Figures", "", *[f"![{name}]({name})" for name in figures], ""]
    lines += ["## Missing cells", ""]
    lines += [f"- {cell.describe()} ({cell.role})" for cell in missing] or ["None: the protocol is complete."]
    if extra:
        why = "not used; the protocol's amendments say why a run was superseded"
        lines += ["", f"Store files that belong to no cell of the protocol in force ({why}):", ""]
        lines += [f"- `{path.name}` in `{path.parent.name}`" for path in extra]
    lines += ["", "## Runs", "", "Seconds count from the step given to the run's end: a resumed run's earlier attempts went untimed.", ""]
    lines += ["| run | timed from step | CPU s | wall s | CPU model | commit | dataset sha256 |", "|---|---|---|---|---|---|---|"]
    for cell in protocol.cells:
        r = records.get(cell.key)
        if r is not None:
            commit = (r["git"].get("commit") or "?")[:10] + (" (changes)" if r["git"].get("dirty") else "")
            lines.append(
                f"| {cell.describe()} | {r['timed_from_step']} | {r['cpu_seconds']:.0f} | {r['wall_seconds']:.0f} | {r['cpu_model']} | "
                f"{commit} | {(r['dataset']['sha256'] or '?')[:12]} |"
            )
    shas = {}
    for r in records.values():
        shas.setdefault(r["dataset"]["id"], set()).add(r["dataset"]["sha256"])
    for dataset, found in shas.items():
        if len(found) > 1:
            lines += [
                "",
                f"**Warning:** the runs on `{dataset}` trained on {len(found)} different datasets (sha256 {sorted(map(str, found))}).",
            ]
    return "\n".join(lines) + "\n"


def plot_profiles(path: Path, protocol: Protocol, scores: Scores) -> Path | None:
    """Performance profiles (share of runs above each normalized score) per scope, with pointwise bootstrap bands;
    None, and no file, while no entry has runs on every task of a scope."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    options = _bootstrap_options(protocol)
    scopes = [("decisive tasks", _datasets(protocol, protocol.spec["decision"]["role"])), ("all tasks", _datasets(protocol))]
    every = [v for runs in scores.runs.values() for v in runs.values()]
    if not any(scores.tasks(entry, datasets) is not None for entry in scores.entries for _, datasets in scopes):
        return None  # no entry has runs on every task of a scope yet: no curve to draw
    thresholds = np.linspace(min(min(every), 0.0), max(max(every), 100.0), 201)
    fig, axes = plt.subplots(1, len(scopes), figsize=(6 * len(scopes), 4.5), squeeze=False)
    colors = line_colors(scores.entries)  # one color per entry in both panels, which may draw different entries
    for ax, (name, datasets) in zip(axes[0], scopes, strict=True):
        for entry in scores.entries:
            tasks = scores.tasks(entry, datasets)
            if tasks is None:
                continue
            value, low, high = stats.profile_band(tasks, thresholds, **options)
            style = ":" if "[" in entry else "--" if "(" in entry else "-"
            ax.plot(thresholds, value, style, color=colors[entry], label=entry)
            ax.fill_between(thresholds, low, high, color=colors[entry], alpha=0.12)
        ax.set(
            xlabel="normalized score tau", ylabel="share of runs with score > tau", ylim=(-0.02, 1.02), title=f"performance profile, {name}"
        )
    # one legend for both panels: an entry with runs on the decisive tasks only has no line in "all tasks" yet
    labelled = {label: handle for ax in axes[0] for handle, label in zip(*ax.get_legend_handles_labels(), strict=True)}
    axes[0, -1].legend(labelled.values(), labelled.keys(), loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(protocol: Protocol, store: Path, out: Path) -> Path:
    """report.md, performance-profile.png and one curves PNG per dataset in `out`, made from the verified store alone."""
    records, extra = read_store(protocol, store)
    scores = collect_scores(protocol, records)
    out.mkdir(parents=True, exist_ok=True)
    figures = []
    if plot_profiles(contained(out / "performance-profile.png", out, "the report folder"), protocol, scores):
        figures.append("performance-profile.png")
    for dataset in _datasets(protocol):
        results = [run for entry in scores.entries for run in scores.curves.get((dataset, entry), [])]
        if results:
            name = f"curves-{slug(dataset)}.png"
            plot_curves(contained(out / name, out, "the report folder"), results, scores.entries, title=dataset, metric="normalized")
            figures.append(name)
    path = contained(out / REPORT, out, "the report folder")
    write_atomic(path, report_markdown(protocol, records, extra, figures))
    return path
