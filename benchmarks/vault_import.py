"""Time `import_vault` on a generated OG-MARL vault of 1M steps with HalfCheetah 2x3's shapes, on one core.

The vault holds random float32 data laid out as OG-MARL's 2halfcheetah vaults are (observations 12 per
agent, actions 3, state 17, equal per-agent rewards, 1000-step episodes ending in truncation) and a
cut-off episode at the end. Target: the import takes at most 2 minutes. Needs the extra `vault`.

    python benchmarks/vault_import.py [--steps 1000000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from ma_offline_envs.data.storage import read_metadata
from ma_offline_envs.data.vault import import_vault

ENV = "ma_offline_envs/HalfCheetah-2x3-v0"
TARGET_SECONDS = 120.0


def generate(rel_dir: Path, steps: int, episode_length: int = 1000, cut_off: int = 300) -> Path:
    """A vault og_marl/gymnasium_mamujoco/2halfcheetah.vlt/Replay of `steps` + `cut_off` random steps."""
    from flashbax.buffers.trajectory_buffer import TrajectoryBufferState
    from flashbax.vault import Vault

    rng = np.random.default_rng(0)
    total = steps + cut_off
    truncations = np.zeros((1, total, 2), dtype=bool)
    truncations[0, episode_length - 1 : steps : episode_length] = True
    reward = rng.standard_normal((1, total, 1), dtype=np.float32)
    experience = {
        "observations": rng.standard_normal((1, total, 2, 12), dtype=np.float32),
        "actions": rng.uniform(-1, 1, (1, total, 2, 3)).astype(np.float32),
        "rewards": np.repeat(reward, 2, axis=2),
        "terminals": np.zeros((1, total, 2), dtype=bool),
        "truncations": truncations,
        "infos": {"state": rng.standard_normal((1, total, 17), dtype=np.float32)},
    }
    name = "og_marl/gymnasium_mamujoco/2halfcheetah.vlt"
    with contextlib.redirect_stdout(io.StringIO()):
        vault = Vault(vault_name=name, experience_structure=experience, rel_dir=str(rel_dir), vault_uid="Replay")
        state = TrajectoryBufferState(experience=experience, current_index=np.asarray(total), is_full=np.asarray(False))
        vault.write(state, source_interval=(0, total))
    return rel_dir / name


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--keep", type=Path, default=None, help="Write the vault and the dataset here (default: a temporary folder).")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core, the JAX and TensorStore threads included
    with tempfile.TemporaryDirectory() as scratch:
        base = args.keep or Path(scratch)
        start = time.perf_counter()
        vault = generate(base / "vaults", args.steps)
        size = sum(p.stat().st_size for p in (vault / "Replay").rglob("*") if p.is_file())
        print(f"generated {vault}/Replay: {args.steps + 300:,} steps, {size / 1e6:.1f} MB on disk, in {time.perf_counter() - start:.1f} s")
        start = time.perf_counter()
        folder = import_vault(vault, "Replay", ENV, dataset_id="og_marl/2halfcheetah-replay-v0", root=base / "datasets", overwrite=True)
        seconds = time.perf_counter() - start
        metadata = read_metadata("og_marl/2halfcheetah-replay-v0", base / "datasets")
        print(
            f"import_vault: {metadata['total_episodes']} episodes, {metadata['total_steps']:,} transitions in {seconds:.1f} s on one core"
        )
        print(f"  -> {folder}; os.getloadavg() {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (other work slows it)")
        print(f"target <= {TARGET_SECONDS:.0f} s: {'met' if seconds <= TARGET_SECONDS else 'MISSED'}")


if __name__ == "__main__":
    main()
