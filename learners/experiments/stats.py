"""Few-seed statistics of rliable (Agarwal et al., NeurIPS 2021), in NumPy: IQM, probability of improvement, bootstrap intervals.

rliable itself would pull pandas, SciPy, statsmodels, arch and seaborn into the
environment, so the same estimators are written here. Scores come per task:
a list with one 1-D array of run scores (one per seed) for each task, tasks
may have different numbers of runs. Every interval is a percentile bootstrap
(rliable's default method) with its own fixed seed, so a report computed twice
gives the same digits; across tasks the bootstrap is stratified: each task's
runs are resampled with replacement within that task.

The statistics take arrays whose last axis holds the runs and any leading axes
(the bootstrap's resamples), so one vectorized call evaluates every resample.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Tasks = Sequence[np.ndarray]  # one 1-D array of run scores per task


@dataclass(frozen=True)
class Estimate:
    value: float
    low: float
    high: float

    def __str__(self) -> str:
        return f"{self.value:.2f} [{self.low:.2f}, {self.high:.2f}]"


def iqm(scores: np.ndarray) -> np.ndarray:
    """Interquartile mean over the last axis: the mean after cutting floor(n / 4) scores off each end (scipy's trim_mean(x, 0.25))."""
    ordered = np.sort(np.asarray(scores, dtype=np.float64), axis=-1)
    n = ordered.shape[-1]
    cut = n // 4
    return ordered[..., cut : n - cut].mean(axis=-1)


def pooled_iqm(tasks: Tasks) -> np.ndarray:
    """IQM of all tasks' runs together (rliable's aggregate over a runs x tasks table)."""
    return iqm(np.concatenate([np.asarray(t, dtype=np.float64) for t in tasks], axis=-1))


def probability_of_improvement(x_tasks: Tasks, y_tasks: Tasks) -> np.ndarray:
    """P(X > Y): per task the share of run pairs where X scores higher (ties count half), averaged over tasks."""
    per_task = []
    for x, y in zip(x_tasks, y_tasks, strict=True):
        x, y = np.asarray(x, dtype=np.float64)[..., :, None], np.asarray(y, dtype=np.float64)[..., None, :]
        per_task.append(((x > y) + 0.5 * (x == y)).mean(axis=(-2, -1)))
    return np.mean(per_task, axis=0)


def performance_profile(tasks: Tasks, thresholds: np.ndarray) -> np.ndarray:
    """Share of runs scoring above each threshold, averaged over tasks (each task weighs the same); thresholds on the last axis."""
    shares = [(np.asarray(t, dtype=np.float64)[..., :, None] > thresholds).mean(axis=-2) for t in tasks]
    return np.mean(shares, axis=0)


def _resample(tasks: Tasks, rng: np.random.Generator, resamples: int) -> list[np.ndarray]:
    """Each task's runs drawn with replacement within the task: one (resamples, runs) array per task."""
    out = []
    for t in tasks:
        t = np.asarray(t, dtype=np.float64)
        out.append(t[rng.integers(0, len(t), size=(resamples, len(t)))])
    return out


def _percentile_interval(
    statistic: Callable[..., np.ndarray], samples: tuple[Tasks, ...], resamples: int, seed: int, confidence: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(value, low, high) of `statistic(*samples)`, elementwise, from a stratified percentile bootstrap."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    for tasks in samples:
        if not tasks or any(len(t) == 0 for t in tasks):
            raise ValueError("every task needs at least one run")
    rng = np.random.default_rng(seed)
    values = statistic(*[_resample(tasks, rng, resamples) for tasks in samples])
    tail = 50 * (1 - confidence)
    low, high = np.percentile(values, [tail, 100 - tail], axis=0)
    return statistic(*samples), low, high


def bootstrap(
    statistic: Callable[..., np.ndarray],
    *samples: Tasks,
    resamples: int = 10_000,
    seed: int = 0,
    confidence: float = 0.95,
) -> Estimate:
    """`statistic(*samples)` and its percentile interval from a stratified bootstrap; every sample is resampled independently."""
    value, low, high = _percentile_interval(statistic, samples, resamples, seed, confidence)
    return Estimate(float(value), float(low), float(high))


def mean_estimate(scores: np.ndarray, **options) -> Estimate:
    """The mean of one task's runs with its bootstrap interval."""
    return bootstrap(lambda tasks: np.mean(tasks[0], axis=-1), [np.asarray(scores)], **options)


def iqm_estimate(tasks: Tasks, **options) -> Estimate:
    """The IQM across tasks with its stratified-bootstrap interval."""
    return bootstrap(pooled_iqm, tasks, **options)


def improvement_estimate(x_tasks: Tasks, y_tasks: Tasks, **options) -> Estimate:
    """P(X > Y) with its stratified-bootstrap interval (X's and Y's runs resampled independently)."""
    return bootstrap(probability_of_improvement, x_tasks, y_tasks, **options)


def profile_band(
    tasks: Tasks, thresholds: np.ndarray, resamples: int = 10_000, seed: int = 0, confidence: float = 0.95
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The performance profile at each threshold and its pointwise bootstrap interval (value, low, high)."""
    return _percentile_interval(lambda t: performance_profile(t, thresholds), (tasks,), resamples, seed, confidence)
