"""The runs of a log directory, in one shape: find and load them, group them, aggregate a metric over seeds.

``examples.plot`` and ``benchmarks.report`` both read runs through this module. A run is the directory
``<root>/<task>/<method>/seed<k>/`` that ``examples.train`` writes (:mod:`examples.common` has the layout);
:func:`load_runs` reads each one with at least one evaluation into a :class:`Run`, :func:`group_runs`
orders them by task and method, and :func:`aggregate` / :func:`seed_band` summarise one ``eval.csv``
column over seeds at each frame count (seeds evaluated at the same frames line up).

Example::

    >>> rows = [[{"frames": 10, "success_rate": 0.0}], [{"frames": 10, "success_rate": 1.0}]]
    >>> frames, mean, low, high = seed_band(rows, "success_rate", "minmax")
    >>> frames.tolist(), mean.tolist(), low.tolist(), high.tolist()
    ([10], [0.5], [0.0], [1.0])
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .common import FAILED_FILE, EvalCsvError, RunInfo, find_runs, read_eval_csv

__all__ = [
    "Groups",
    "OnError",
    "Rows",
    "Run",
    "aggregate",
    "any_logged",
    "group_runs",
    "LEGACY_FLAG_COLUMNS",
    "read_run",
    "load_runs",
    "meaningful_rows",
    "method_order",
    "seed_band",
    "seed_rows",
    "seed_values",
]

#: Evaluation rows of one run (:func:`examples.common.read_eval_csv`), sorted by frames.
Rows = tuple[dict[str, Any], ...]
#: A run that could not be read and why; may raise to stop loading.
OnError = Callable[[RunInfo, Exception], None]
#: ``{task: {method: [runs in seed order]}}`` (:func:`group_runs`).
Groups = dict[str, dict[str, list["Run"]]]


@dataclass(frozen=True)
class Run:
    """One run: where it lies, its evaluations, its settings and whether training diverged.

    ``method`` carries the label a run was loaded under (``LABEL/METHOD``, :func:`load_runs`).
    ``config`` is ``None`` when ``config.json`` is missing or unreadable (nothing here needs it);
    ``failed`` says ``failed.json`` is there (the run diverged; its rows up to then still count).
    """

    task: str
    method: str
    seed: int
    directory: Path
    rows: Rows
    config: Mapping[str, Any] | None = None
    failed: bool = False

    def file(self, name: str) -> Path | None:
        """``directory / name`` when that file exists (``last_eval.gif``, ``gamma_k.png``, ...), else ``None``."""
        path = self.directory / name
        return path if path.is_file() else None


def _read_config(directory: Path) -> dict[str, Any] | None:
    try:
        config = json.loads((directory / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return config if isinstance(config, dict) else None


#: ``eval.csv``'s columns of Meta-World's own flags, by info key
LEGACY_FLAG_COLUMNS: dict[str, str] = {"near_object": "near_object_rate", "grasp_success": "grasp_rate"}


def meaningful_rows(task: str, rows: Sequence[Mapping[str, Any]], config: Mapping[str, Any] | None) -> Rows:
    """``rows`` as a reader should see them: Meta-World's flags blanked on the tasks where they are on by
    construction (``ads_wrappers.envs.metaworld_subgoals.BY_CONSTRUCTION``), and ``demo_progress`` (k over the
    shortest demo's length) filled in from ``k`` and ``config.json``'s demo lengths where a run predates it."""
    from ads_wrappers.envs.metaworld_subgoals import BY_CONSTRUCTION  # plain data: no simulator imported

    blank = [LEGACY_FLAG_COLUMNS[key] for key in BY_CONSTRUCTION.get(task, ())]
    lengths = ((config or {}).get("demos") or {}).get("lengths") or []
    max_k = min(lengths) if lengths and all(isinstance(n, int) and n > 0 for n in lengths) else None
    out = []
    for row in rows:
        row = {**row, **dict.fromkeys(blank)}
        if row.get("demo_progress") is None and row.get("k") is not None and max_k is not None:
            row["demo_progress"] = float(row["k"]) / max_k
        out.append(row)
    return tuple(out)


def read_run(info: RunInfo, method: str | None = None) -> Run:
    """Read the run ``info`` found (:func:`examples.common.find_runs`); ``method`` renames its method.

    Its rows are :func:`meaningful_rows`: flags that are on by construction are blank, demo progress is filled in.

    :raises OSError: when its ``eval.csv`` cannot be opened
    :raises EvalCsvError: when its ``eval.csv`` is damaged (the message starts with the path)
    """
    directory = info.path.parent
    config = _read_config(directory)
    rows = meaningful_rows(info.task, read_eval_csv(info.path), config)
    failed = (directory / FAILED_FILE).is_file()
    return Run(info.task, method or info.method, info.seed, directory, rows, config, failed)


def load_runs(
    roots: Iterable[str | os.PathLike[str]],
    *,
    label: str = "",
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    on_error: OnError | None = None,
) -> list[Run]:
    """Every run under ``roots`` with at least one evaluation, sorted by task, method, seed and path.

    :param label: names the methods ``LABEL/METHOD`` (``tasks`` and ``methods`` filter the names on disk)
    :param on_error: called with a run whose ``eval.csv`` cannot be read and the error (to warn and go on,
        or to raise its own error); without it the error propagates
    """
    runs = []
    for info in find_runs(roots):
        if (tasks is not None and info.task not in tasks) or (methods is not None and info.method not in methods):
            continue
        try:
            run = read_run(info, f"{label}/{info.method}" if label else None)
        except (OSError, EvalCsvError) as err:
            if on_error is None:
                raise
            on_error(info, err)
            continue
        if run.rows:
            runs.append(run)
    return runs


def group_runs(runs: Iterable[Run]) -> Groups:
    """``{task: {method: [runs]}}``, keeping the order of ``runs`` (tasks and methods in order of appearance)."""
    groups: Groups = {}
    for run in runs:
        groups.setdefault(run.task, {}).setdefault(run.method, []).append(run)
    return groups


def seed_rows(runs: Iterable[Run]) -> dict[int, Rows]:
    """``{seed: rows}`` of runs (of one task and method); a later run of the same seed replaces an earlier one."""
    return {run.seed: run.rows for run in runs}


def method_order(groups: Mapping[str, Mapping[str, object]], only: Sequence[str] | None = None) -> list[str]:
    """The methods found in ``groups``, sorted; or those of ``only`` that were found, in its order."""
    found = sorted({method for per_task in groups.values() for method in per_task})
    return found if only is None else [m for m in only if m in found]


def any_logged(seeds: Iterable[Iterable[Mapping[str, Any]]], key: str) -> bool:
    """Whether any row of any seed has a value for ``key``."""
    return any(row.get(key) is not None for rows in seeds for row in rows)


def seed_values(seeds: Iterable[Iterable[Mapping[str, Any]]], key: str) -> dict[int, np.ndarray]:
    """``{frames: values of key over the seeds that have one}``, frames ascending (empty and NaN cells skipped)."""
    values: dict[int, list[float]] = {}
    for rows in seeds:
        for row in rows:
            value = row.get(key)
            if value is None or (isinstance(value, float) and math.isnan(value)):
                continue
            values.setdefault(int(row["frames"]), []).append(float(value))
    return {frames: np.asarray(values[frames]) for frames in sorted(values)}


def aggregate(seeds: Iterable[Iterable[Mapping[str, Any]]], key: str) -> dict[str, np.ndarray]:
    """Mean, std, min, max and count over seeds of ``key`` at each frame count any seed reached.

    :param seeds: each seed's evaluation rows
    :return: arrays ``frames``, ``mean``, ``std``, ``min``, ``max``, ``n`` (frames without a value are left out)
    """
    values = seed_values(seeds, key)
    stacks = list(values.values())
    return {
        "frames": np.array(list(values), dtype=np.int64),
        "mean": np.array([s.mean() for s in stacks]),
        "std": np.array([s.std() for s in stacks]),
        "min": np.array([s.min() for s in stacks]),
        "max": np.array([s.max() for s in stacks]),
        "n": np.array([len(s) for s in stacks]),
    }


def _bootstrap(values: dict[int, np.ndarray], reps: int) -> tuple[np.ndarray, np.ndarray]:
    """95 % percentile-bootstrap interval of the mean at each frame count (seeded: the same band every time)."""
    low, high = np.empty(len(values)), np.empty(len(values))
    rng = np.random.default_rng(0)
    for i, v in enumerate(values.values()):
        boots = v[rng.integers(0, len(v), (reps, len(v)))].mean(1)
        low[i], high[i] = np.quantile(boots, [0.025, 0.975])
    return low, high


def seed_band(
    seeds: Iterable[Iterable[Mapping[str, Any]]],
    key: str,
    how: str = "bootstrap",
    *,
    reps: int = 1000,
    clip: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frames, mean over seeds of ``key``, and a band around it at each frame count any seed reached.

    :param how: ``std`` (mean +- one standard deviation), ``minmax`` (worst to best seed), ``bootstrap``
        (95 % bootstrap interval of the mean, ``reps`` resamples) or ``none`` (the mean itself)
    :param clip: bounds of the ``std`` band (e.g. ``(0, 1)`` for a rate)
    """
    values = seed_values(seeds, key)
    frames = np.array(list(values), dtype=np.int64)
    mean = np.array([v.mean() for v in values.values()])
    if how == "bootstrap":
        low, high = _bootstrap(values, reps)
    elif how == "std":
        std = np.array([v.std() for v in values.values()])
        low, high = mean - std, mean + std
        if clip is not None:
            low, high = np.clip(low, *clip), np.clip(high, *clip)
    elif how == "minmax":
        low, high = np.array([v.min() for v in values.values()]), np.array([v.max() for v in values.values()])
    elif how == "none":
        low, high = mean, mean
    else:
        raise ValueError(f"band must be std, minmax, bootstrap or none, got {how!r}")
    return frames, mean, low, high
