"""Sweeps on Ray: every (learner, dataset, seed) run is one Ray task.

Ray Core tasks, not Ray Tune trials: a run here is already a complete,
resumable function call (`runs.execute`) that writes its own folder and returns
a small summary; Tune would add its own trial folders, loggers, checkpointing
and search machinery around it, none of which a fixed grid of runs needs, and
the results tables would no longer be the same files as with the local backend.

Datasets: the driver builds or finds every dataset before it submits a run
(`execute_all`). On the other nodes of a cluster a run's `load_dataset` builds a
missing dataset from its recipe on that node's own disk: the recipes are
deterministic (the same ID, version and seed give the same bytes; the sha256 is
in each dataset's metadata and `ma-offline doctor` checks it), and on one node
a build lock lets a single process build a dataset while the others wait for it.
A datasets root the driver sets (``MINARI_DATASETS_PATH``) is passed to the
tasks. Run folders must be on storage the driver can read (a shared file
system on a cluster) for the tables and for resuming.

    ma-offline sweep --backend ray                      # a local Ray instance with --workers CPUs
    ray start --head; ma-offline sweep --backend ray --address auto --cpus-per-run 1
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any


def ray_outcomes(
    runs: list[Any],
    attempt: Callable[[Any], tuple[dict | None, str | None]],
    *,
    address: str | None = None,
    cpus_per_run: float = 1,
    gpus_per_run: float = 0,
    local_cpus: int | None = None,
) -> Iterator[tuple[dict | None, str | None]]:
    """`attempt(run)` of every run as a Ray task, yielded in the runs' order.

    Without `address`, a local Ray instance with `local_cpus` CPUs is started
    (and shut down at the end); with one, the driver joins that cluster.
    """
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install -e '.[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(
            address=address, num_cpus=None if address else local_cpus, include_dashboard=False, log_to_driver=False, logging_level="ERROR"
        )
    try:
        # Runs read datasets from the driver's datasets root where the driver names one (workers may predate its setting).
        root = os.environ.get("MINARI_DATASETS_PATH")
        runtime_env = {"env_vars": {"MINARI_DATASETS_PATH": root}} if root else None
        task = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0, runtime_env=runtime_env)(attempt)
        pending = [task.remote(run) for run in runs]
        for ref in pending:
            yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()
