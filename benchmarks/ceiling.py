"""Each method against the env-reward ceiling of its task: how much of what is learnable it recovers.

The ``env`` method trains the same learner on the environment's own reward; no method that imitates from
observations should do better at the same budget. Per task, for every other method beside an ``env`` run
(a labelled directory's methods against its own ``LABEL/env``):

* ``mean_fraction`` -- the method's mean success over evaluations over the ceiling's, ``mean(X) / mean(E)``
  over seeds, with a 95 % percentile-bootstrap interval (both groups of seeds resampled, seeded);
* ``final_fraction`` -- the same on the final success (mean of the last three evaluations);
* ``frames_to_half`` -- median over seeds of the frames at which a run first reaches half the ceiling's
  final success (``inf``: fewer than half the seeds ever do); ``None`` when that final success is below
  :data:`MIN_CEILING`.

A ratio is ``None`` when the ceiling's score is below :data:`MIN_CEILING` at that budget: there, little is
learnt to recover, and one lucky episode in the denominator turns the ratio into noise (a mean success of 0.01
makes 0.25 read "25x the ceiling"). The ceiling's own scores stay in the table.

>>> env = {1: ({"frames": 10, "success_rate": 0.5}, {"frames": 20, "success_rate": 1.0})}
>>> ot = {1: ({"frames": 10, "success_rate": 0.0}, {"frames": 20, "success_rate": 0.5})}
>>> cell = ceiling_fractions({"t": {"env": env, "ot": ot}}, reps=10)[0]
>>> cell["method"], round(cell["mean_fraction"]["estimate"], 3), cell["frames_to_half"]
('ot', 0.333, 20.0)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from benchmarks.stats import final_success, frames_to_threshold, mean_success

__all__ = ["CEILING", "MIN_CEILING", "ceiling_fractions", "ceiling_markdown", "ratio_ci"]

#: the env-reward method's name
CEILING = "env"
#: the least ceiling score (mean over its seeds) that a ratio is taken against: one episode in ten
MIN_CEILING = 0.1

Rows = Sequence[Mapping[str, Any]]


def _label(method: str) -> tuple[str, str]:
    """``("LABEL/", "ot")`` for ``LABEL/ot``, ``("", "ot")`` for ``ot``."""
    head, _, name = method.rpartition("/")
    return (head + "/" if head else ""), name


def ratio_ci(x: np.ndarray, y: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, float, float] | None:
    """``mean(x) / mean(y)`` and its 95 % percentile-bootstrap interval (``x`` and ``y`` resampled apart);
    ``None`` when ``mean(y)`` is 0 (resamples whose denominator is 0 are left out of the interval)."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if not len(x) or not len(y) or y.mean() <= 0:
        return None
    rng = np.random.default_rng(seed)
    num = x[rng.integers(0, len(x), (reps, len(x)))].mean(1)
    den = y[rng.integers(0, len(y), (reps, len(y)))].mean(1)
    ratios = num[den > 0] / den[den > 0]
    low, high = np.quantile(ratios, [0.025, 0.975])
    return float(x.mean() / y.mean()), float(low), float(high)


def _cell(values: tuple[float, float, float] | None) -> dict[str, float] | None:
    return None if values is None else dict(zip(("estimate", "low", "high"), values, strict=True))


def _scores(runs: Mapping[int, Rows], score: Callable[[Rows], float]) -> np.ndarray:
    return np.array([score(runs[s]) for s in sorted(runs)])


def _fraction_of(runs: np.ndarray, ceiling: np.ndarray, reps: int) -> dict[str, float] | None:
    """:func:`ratio_ci` as a cell, ``None`` below :data:`MIN_CEILING`."""
    return None if ceiling.mean() < MIN_CEILING else _cell(ratio_ci(runs, ceiling, reps))


def ceiling_fractions(data: Mapping[str, Mapping[str, Mapping[int, Rows]]], reps: int = 2000) -> list[dict]:
    """Per task and method beside its ceiling, the numbers of the module docstring (``{task: {method: {seed:
    rows}}}`` in, as :func:`benchmarks.report.collect` gives)."""
    cells = []
    for task in sorted(data):
        methods = data[task]
        for ceiling in sorted(m for m in methods if _label(m)[1] == CEILING):
            label = _label(ceiling)[0]
            env = methods[ceiling]
            env_mean, env_final = _scores(env, mean_success), _scores(env, final_success)
            level = 0.5 * float(env_final.mean()) if env_final.mean() >= MIN_CEILING else 0.0
            for method in sorted(m for m in methods if m != ceiling and _label(m)[0] == label):
                runs = methods[method]
                half = None
                if level > 0:
                    half = float(np.median([frames_to_threshold(runs[s], level) for s in sorted(runs)]))
                cells.append(
                    {
                        "task": task,
                        "method": method,
                        "ceiling": ceiling,
                        "seeds": len(runs),
                        "ceiling_seeds": len(env),
                        "ceiling_mean": float(env_mean.mean()),
                        "ceiling_final": float(env_final.mean()),
                        "mean_fraction": _fraction_of(_scores(runs, mean_success), env_mean, reps),
                        "final_fraction": _fraction_of(_scores(runs, final_success), env_final, reps),
                        "frames_to_half": half,
                    }
                )
    return cells


def _fraction(cell: dict[str, float] | None) -> str:
    if cell is None:
        return f"- (ceiling < {MIN_CEILING:.2f})"
    return f"{cell['estimate']:.2f} [{cell['low']:.2f}, {cell['high']:.2f}]"


def _frames(value: float | None) -> str:
    if value is None:
        return "-"
    return "never" if math.isinf(value) else f"{value / 1000:.0f}k"


def ceiling_markdown(cells: Sequence[dict]) -> list[str]:
    """The table of :func:`ceiling_fractions` (no lines when no task has an ``env`` run)."""
    if not cells:
        return []
    lines = [
        "",
        f"Against the env-reward ceiling (`{CEILING}`: the same learner on the environment's own reward), per task "
        f"(a ratio only where the ceiling's score is at least {MIN_CEILING:.2f}: below it, one lucky episode is the "
        "denominator):",
        "",
        "| task | method | seeds | ceiling: mean / final success (seeds) | mean success / ceiling's [95% CI] | "
        "final success / ceiling's [95% CI] | median frames to half the ceiling's final |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        lines.append(
            f"| {c['task']} | {c['method']} | {c['seeds']} | {c['ceiling_mean']:.2f} / {c['ceiling_final']:.2f} "
            f"({c['ceiling_seeds']}) | {_fraction(c['mean_fraction'])} | {_fraction(c['final_fraction'])} | "
            f"{_frames(c['frames_to_half'])} |"
        )
    return lines
