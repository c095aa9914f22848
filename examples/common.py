"""Helpers shared by ``examples.train`` and ``examples.plot``: run layout, atomic files, ``eval.csv``.

Kept free of torch / Stable-Baselines3 / MuJoCo imports so that plotting starts fast.

Run directory layout (what ``train`` writes and ``plot`` reads)::

    <logdir>/<task>/<method>/seed<k>/
        config.json        the run's settings (resume refuses to continue a run whose settings differ)
        eval.csv           frames, success_rate, env_reward_mean, proxy_reward_mean, gamma, k, sub-goal rates,
                           horizon, relabel_s / recognizer_s (cumulative seconds; empty in older files)
        last_eval.gif      the final evaluation's first episode beside its matched demo (examples.video)
        gamma_k.png        the run's gamma and k at each evaluation (examples.plot.plot_run)
        progress.csv       SB3 logger (train/*, rollout/*, ads/*, eval/*, time/*)
        events.out.tfevents.*   TensorBoard (same keys)
        checkpoint/        sb3_integration.save_run: model.zip, replay_buffer.pkl, ads_state.pkl,
                           manifest.json, plus train_state.json (frames reached)
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ads_wrappers.atomic import atomic_write_bytes, atomic_write_text

__all__ = [
    "EVAL_FIELDS",
    "RunInfo",
    "atomic_write_bytes",
    "atomic_write_text",
    "find_runs",
    "read_eval_csv",
    "run_dir",
    "write_eval_csv",
    "write_json",
]

#: Columns of ``eval.csv``, in order. ``frames`` = agent steps * action repeat (summed over envs).
EVAL_FIELDS: tuple[str, ...] = (
    "frames",
    "agent_steps",
    "success_rate",
    "env_reward_mean",
    "proxy_reward_mean",
    "gamma",
    "k",
    "wall_time_s",
    "near_object_rate",
    "grasp_rate",
    "horizon",
    "relabel_s",
    "recognizer_s",
)

_SEED_DIR = re.compile(r"^seed(-?\d+)$")


def run_dir(logdir: str | os.PathLike[str], task: str, method: str, seed: int) -> Path:
    """``<logdir>/<task>/<method>/seed<seed>``."""
    return Path(logdir) / task / method / f"seed{int(seed)}"


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return repr(value)


def _format(value: Any) -> str:
    if value is None:
        return ""
    if hasattr(value, "item"):  # numpy scalars
        value = value.item()
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def write_eval_csv(path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write all evaluation rows to ``path`` atomically (the whole file is rewritten each time).

    Rewriting the whole (small) file on every evaluation, through :func:`atomic_write_text`, means a
    reader or a crash never sees a half-written row.
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(EVAL_FIELDS)
    for row in rows:
        writer.writerow([_format(row.get(key)) for key in EVAL_FIELDS])
    return atomic_write_text(path, buf.getvalue())


def _parse(value: str) -> float | int | None:
    if value == "":
        return None
    try:
        return int(value)
    except ValueError:
        return float(value)


def read_eval_csv(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Rows of an ``eval.csv`` as dicts of numbers (``None`` for empty cells), sorted by frames.

    :raises ValueError: when the file has no ``frames`` column
    """
    path = Path(path)
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or "frames" not in reader.fieldnames:
            raise ValueError(f"{path} is not an eval.csv written by examples.train (no 'frames' column)")
        rows = [{key: _parse(value or "") for key, value in row.items() if key is not None} for row in reader]
    rows = [row for row in rows if row.get("frames") is not None]
    rows.sort(key=lambda row: row["frames"])
    return rows


class RunInfo:
    """One run found under a log directory: task, method, seed and its ``eval.csv`` path."""

    __slots__ = ("task", "method", "seed", "path")

    def __init__(self, task: str, method: str, seed: int, path: Path) -> None:
        self.task, self.method, self.seed, self.path = task, method, seed, path

    def __repr__(self) -> str:
        return f"RunInfo({self.task!r}, {self.method!r}, seed={self.seed}, path={str(self.path)!r})"


def find_runs(logdirs: Iterable[str | os.PathLike[str]]) -> list[RunInfo]:
    """All ``<logdir>/<task>/<method>/seed<k>/eval.csv`` under the given directories, sorted."""
    runs = []
    for logdir in logdirs:
        for path in Path(logdir).glob("*/*/seed*/eval.csv"):
            match = _SEED_DIR.match(path.parent.name)
            if match is None or not path.is_file():
                continue
            runs.append(RunInfo(path.parent.parent.parent.name, path.parent.parent.name, int(match.group(1)), path))
    runs.sort(key=lambda r: (r.task, r.method, r.seed, str(r.path)))
    return runs
