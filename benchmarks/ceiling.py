"""Each method against the env-reward ceiling of its task: how much of what is learnable it recovers.

The ``env`` method trains the same learner on the environment's own reward; no method that imitates from
observations should do better at the same budget. Per task, for every other method beside an ``env`` run
(a labelled directory's methods against its own ``LABEL/env``):

* ``mean_fraction`` -- the method's mean success over evaluations over the ceiling's, ``mean(X) / mean(E)``
  over seeds, with a 95 % percentile-bootstrap interval (both groups of seeds resampled, seeded);
* ``final_fraction`` -- the same on the final success (mean of the last three evaluations);
* ``frames_to_half`` -- median over seeds of the frames at which a run first reaches half the ceiling's
  final success (``inf``: fewer than half the seeds ever do); ``None`` when the ceiling's final success is 0.

A ratio is ``None`` when the ceiling's success is 0 at that budget: there, nothing is learnable to recover.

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

__all__ = ["CEILING", "ceiling_fractions", "ceiling_markdown", "ratio_ci"]

#: the env-reward method's name
CEILING = "env"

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
            level = 0.5 * float(env_final.mean())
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
                        "mean_fraction": _cell(ratio_ci(_scores(runs, mean_success), env_mean, reps)),
                        "final_fraction": _cell(ratio_ci(_scores(runs, final_success), env_final, reps)),
                        "frames_to_half": half,
                    }
                )
    return cells


def _fraction(cell: dict[str, float] | None) -> str:
    if cell is None:
        return "- (ceiling 0)"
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
        f"Against the env-reward ceiling (`{CEILING}`: the same learner on the environment's own reward), per task:",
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
