"""Statistics for comparing learning curves over seeds: per-run scores, bootstrap intervals, P(improvement).

Every score is computed per run (one seed of one method on one task) from its evaluation rows, then
summarised over seeds. Intervals are percentile bootstraps that resample seeds *within* each task
(stratified), as rliable (Agarwal et al., 2021, "Deep RL at the edge of the statistical precipice")
recommends for few seeds; ``P(X > Y)`` is the probability that a random run of X scores higher than a
random run of Y on the same task (ties count half), averaged over tasks.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

__all__ = [
    "final_success",
    "frames_to_threshold",
    "interquartile_mean",
    "mean_success",
    "probability_of_improvement",
    "performance_profile",
    "stratified_bootstrap_ci",
]

Rows = Sequence[Mapping[str, float | int | None]]


def _successes(rows: Rows, key: str = "success_rate") -> np.ndarray:
    return np.array([float(r[key]) for r in rows if r.get(key) is not None], dtype=np.float64)


def mean_success(rows: Rows, key: str = "success_rate") -> float:
    """Mean success over all evaluations of a run (the normalised area under its curve)."""
    values = _successes(rows, key)
    return float(values.mean()) if values.size else math.nan


def final_success(rows: Rows, last: int = 3, key: str = "success_rate") -> float:
    """Mean success of the last ``last`` evaluations of a run."""
    values = _successes(rows, key)
    return float(values[-last:].mean()) if values.size else math.nan


def frames_to_threshold(rows: Rows, threshold: float = 0.5, key: str = "success_rate") -> float:
    """Frames of the first evaluation with success >= ``threshold``; ``inf`` if the run never got there."""
    for row in rows:
        value = row.get(key)
        if value is not None and float(value) >= threshold:
            return float(row["frames"])
    return math.inf


def interquartile_mean(values: np.ndarray) -> float:
    """Mean of the middle 50 % of ``values`` (rliable's IQM: 25 % trimmed from each end, by position)."""
    flat = np.sort(np.asarray(values, dtype=np.float64).ravel())
    n = flat.size
    if n == 0:
        return math.nan
    lo, hi = int(math.floor(0.25 * n)), int(math.ceil(0.75 * n))
    return float(flat[lo:hi].mean()) if hi > lo else float(flat.mean())


def stratified_bootstrap_ci(
    scores: Mapping[str, np.ndarray],
    statistic: Callable[[np.ndarray], float] = np.mean,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Point estimate and percentile bootstrap interval of ``statistic`` over runs pooled across tasks.

    :param scores: per task, the ``(n_seeds,)`` scores of one method
    :param statistic: maps the pooled scores of all tasks to a number (mean, IQM, ...)
    :param reps: bootstrap resamples (seeds are resampled with replacement within each task)
    :param confidence: coverage of the interval
    :param seed: seed of the resampling (the report is reproducible)
    :return: ``(estimate, low, high)``; infinite scores (never reached) propagate
    """
    tasks = [np.asarray(v, dtype=np.float64) for v in scores.values() if len(v)]
    if not tasks:
        return math.nan, math.nan, math.nan
    estimate = float(statistic(np.concatenate(tasks)))
    rng = np.random.default_rng(seed)
    samples = np.empty(reps)
    for r in range(reps):
        samples[r] = statistic(np.concatenate([t[rng.integers(0, len(t), len(t))] for t in tasks]))
    alpha = (1.0 - confidence) / 2.0
    with np.errstate(invalid="ignore"):
        low, high = np.quantile(samples, [alpha, 1.0 - alpha], method="lower")
    return estimate, float(low), float(high)


def _pairwise_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(a run of x beats a run of y) + 0.5 P(tie), over all (x, y) pairs."""
    greater = (x[:, None] > y[None, :]).mean()
    ties = (x[:, None] == y[None, :]).mean()
    return float(greater + 0.5 * ties)


def probability_of_improvement(
    x: Mapping[str, np.ndarray], y: Mapping[str, np.ndarray], reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """``P(X > Y)`` averaged over the tasks both methods ran, with a stratified bootstrap interval.

    :param x: per task, the scores of method X over its seeds
    :param y: per task, the scores of method Y over its seeds
    :return: ``(estimate, low, high)``
    """
    tasks = [t for t in x if t in y and len(x[t]) and len(y[t])]
    if not tasks:
        return math.nan, math.nan, math.nan
    xs = [np.asarray(x[t], dtype=np.float64) for t in tasks]
    ys = [np.asarray(y[t], dtype=np.float64) for t in tasks]
    estimate = float(np.mean([_pairwise_improvement(a, b) for a, b in zip(xs, ys)]))
    rng = np.random.default_rng(seed)
    samples = np.empty(reps)
    for r in range(reps):
        samples[r] = np.mean(
            [
                _pairwise_improvement(a[rng.integers(0, len(a), len(a))], b[rng.integers(0, len(b), len(b))])
                for a, b in zip(xs, ys)
            ]
        )
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(samples, [alpha, 1.0 - alpha], method="lower")
    return estimate, float(low), float(high)


def performance_profile(
    scores: Mapping[str, np.ndarray], taus: np.ndarray, reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fraction of runs whose score exceeds each ``tau`` (Agarwal et al. 2021's performance profile),
    pooled over tasks with equal weight per task, with a stratified bootstrap band (runs resampled within tasks).

    :param scores: per task, the scores of one method over its seeds
    :param taus: the score levels
    :return: ``(profile, low, high)``, each of ``taus``' shape
    """
    tasks = [np.asarray(v, dtype=np.float64) for v in scores.values() if len(v)]
    taus = np.asarray(taus, dtype=np.float64)
    if not tasks:
        nan = np.full(taus.shape, np.nan)
        return nan, nan.copy(), nan.copy()

    def profile(per_task: list[np.ndarray]) -> np.ndarray:
        return np.mean([(v[:, None] > taus[None, :]).mean(0) for v in per_task], axis=0)

    rng = np.random.default_rng(seed)
    samples = np.stack([profile([v[rng.integers(0, len(v), len(v))] for v in tasks]) for _ in range(reps)])
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(samples, [alpha, 1.0 - alpha], axis=0, method="lower")
    return profile(tasks), low, high
