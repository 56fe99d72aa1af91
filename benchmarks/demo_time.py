"""How long the main job takes: `ma-offline demo`, as a first-time user runs it, against its 3-minute target on 2 cores.

The demo runs in a fresh process with an empty datasets root (so its two grid-world datasets are built, as on a
fresh machine; ``--warm`` keeps your root, where they may already be) and an empty output folder. The report gives
its wall time, its CPU time (user + system, its worker processes included) and the load average around it: on a
busy machine the wall time grows, the CPU time hardly does, and CPU time / 2 is what 2 idle cores would need at
least. The demo's own table and paths follow.

    python benchmarks/demo_time.py [--warm] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 180.0
TABLE_LINES = 13  # the demo's last lines: its table, its footnote and the paths of its table and plot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm", action="store_true", help="Use your datasets root instead of an empty one.")
    parser.add_argument("--workers", type=int, default=2, help="The demo's parallel processes (its default on 2 cores).")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="demo-time-") as scratch:
        env = dict(os.environ)
        if not args.warm:
            env["MINARI_DATASETS_PATH"] = str(Path(scratch) / "datasets")
        command = [sys.executable, "-m", "ma_offline_envs.cli", "demo", "--out", str(Path(scratch) / "out"), "--workers", str(args.workers)]
        load_before = os.getloadavg()[0]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"error: the demo exited with {done.returncode}:\n{done.stderr[-4000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    verdict = "ok" if wall <= TARGET_S else "OVER"
    print(f"ma-offline demo ({'your datasets root' if args.warm else 'empty datasets root'}, --workers {args.workers})")
    print(f"{os.cpu_count()} CPUs, load average {load_before:.1f} before and {os.getloadavg()[0]:.1f} after")
    print(f"wall {wall:.0f} s (target {TARGET_S:.0f} s: {verdict}), CPU {cpu:.0f} s (at least {cpu / 2:.0f} s of wall on 2 idle cores)")
    print("\n".join(done.stdout.rstrip().splitlines()[-TABLE_LINES:]))


if __name__ == "__main__":
    main()
