"""Where people wait: `ma-offline --help`, `list` and `show` of a built dataset, and opening a verified dataset.

Each command runs in a fresh process (interpreter start and imports included), `--repeat` times; the table
gives the median wall time and the median CPU time (user + system) of those runs. Opening a dataset is timed
inside a fresh process too, imports excluded: our `load_dataset` (every array read into memory, the data
file's sha256 remembered from an earlier verification, see `ma_offline_envs.data.verified`) next to Minari's
own `minari.load_dataset` of the same folder (which reads metadata only) and next to our first, hashing open
(`check_dataset(..., verify=True)` plus the read). Targets: 0.5 s for each command, 0.3 s for a verified open.

    python benchmarks/start_and_open.py [--dataset ID] [--repeat 5]

The default dataset, ``mamujoco/hopper-3x1/medium-expert-v1`` (482k transitions), is built first if it is not
on disk (minutes: `ma-offline build` rolls the shipped policies); ``--dataset`` picks another one.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

TARGET_COMMAND_S = 0.5
TARGET_OPEN_S = 0.3
CLI = [sys.executable, "-m", "ma_offline_envs.cli"]

OPEN_CODE = """
import json, sys, time
kind, dataset_id = sys.argv[1], sys.argv[2]
if kind == "minari":
    import minari
    start = time.perf_counter()
    minari.load_dataset(dataset_id)
else:
    import ma_offline_envs
    from ma_offline_envs.data import storage
    start = time.perf_counter()
    if kind == "hashing":
        storage.check_dataset(dataset_id, verify=True)
    ma_offline_envs.load_dataset(dataset_id, build=False)
print(json.dumps(time.perf_counter() - start))
"""


def timed(command: list[str]) -> tuple[float, float, str]:
    """(wall seconds, CPU seconds of the child, its stdout) of one run of `command`."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), done.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="mamujoco/hopper-3x1/medium-expert-v1", help="a dataset ID (built first if missing)")
    parser.add_argument("--repeat", type=int, default=5, help="runs of each measurement (the medians are reported)")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    import ma_offline_envs
    from ma_offline_envs.data import storage, verified

    if not storage.is_local(args.dataset):
        ma_offline_envs.build_dataset(args.dataset)
    data_file = storage.dataset_dir(args.dataset) / "data" / storage.DATA_FILE
    fresh = time.time_ns() - data_file.stat().st_ctime_ns
    if fresh < verified.RACY_NS:  # just built: a verification is remembered only once the file is past the racy window
        time.sleep((verified.RACY_NS - fresh) / 1e9)
    dataset = ma_offline_envs.load_dataset(args.dataset)  # verified (hashed) once, and remembered
    size_mb = data_file.stat().st_size / 1e6
    print(f"{args.dataset}: {dataset.num_transitions} transitions, {dataset.num_episodes} episodes, {size_mb:.0f} MB data file")
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; medians of {args.repeat} fresh processes\n")

    rows = []
    for name, command in (
        ("ma-offline --help", [*CLI, "--help"]),
        ("ma-offline list", [*CLI, "list"]),
        (f"ma-offline show {args.dataset}", [*CLI, "show", args.dataset]),
    ):
        runs = [timed(command) for _ in range(args.repeat)]
        wall, cpu = statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)
        rows.append((name, wall, cpu, TARGET_COMMAND_S))
    for name, kind in (("open, verified (load_dataset)", "ours"), ("open, Minari (minari.load_dataset)", "minari")):
        runs = [timed([sys.executable, "-c", OPEN_CODE, kind, args.dataset]) for _ in range(args.repeat)]
        inner = statistics.median(json.loads(r[2]) for r in runs)
        rows.append((name, inner, None, TARGET_OPEN_S if kind == "ours" else None))
    wall, _, out = timed([sys.executable, "-c", OPEN_CODE, "hashing", args.dataset])
    rows.append(("open, hashing (first open / doctor --verify)", json.loads(out), None, None))

    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'wall s':>7}  {'CPU s':>6}  target")
    for name, wall, cpu, target in rows:
        cpu_text = f"{cpu:6.2f}" if cpu is not None else "     -"
        verdict = "" if target is None else f"{target:.1f} s " + ("ok" if wall <= target else "OVER")
        print(f"{name:<{width}}  {wall:7.3f}  {cpu_text}  {verdict}")
    print("\nopen times exclude the interpreter start and imports; command times include them")


if __name__ == "__main__":
    main()
