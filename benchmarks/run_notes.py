"""The runs a report names apart from its numbers: those that diverged, and those short of their planned frames.

>>> from pathlib import Path
>>> from examples.runs import Run
>>> run = Run("t-v3", "ot", 1, Path("."), ({"frames": 2000},), {"total_agent_steps": 2000, "frames_per_agent_step": 2})
>>> [(r["last_frames"], r["planned"]) for r in short_runs([run])], short_runs([run], caps={"t-v3": 2000})
([(2000, 4000)], [])
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from ads_wrappers.frames import steps_to_frames
from examples.runs import Run

__all__ = ["failed_runs", "short_runs"]


def failed_runs(runs: Sequence[Run]) -> list[dict]:
    """The runs that diverged (``failed.json``): they stay in every number, with the evaluations they reached."""
    return [
        {"task": r.task, "method": r.method, "seed": r.seed, "last_frames": int(r.rows[-1]["frames"])}
        for r in runs
        if r.failed
    ]


def _planned_frames(config: Mapping) -> int | None:
    """The frames a ``config.json`` planned (its agent steps times its action repeat); ``None`` if it says none."""
    try:
        return steps_to_frames(config.get("total_agent_steps"), config.get("frames_per_agent_step"))
    except (TypeError, ValueError):  # missing, not whole numbers, or out of range
        return None


def short_runs(runs: Sequence[Run], caps: Mapping[str, int | None] | None = None) -> list[dict]:
    """The runs whose last evaluation comes before the frames their ``config.json`` planned (cut short, or not
    finished yet), diverged runs aside; ``stopped_at_success`` is the level of those ``--stop-at-success`` ended on
    purpose (``None`` for the others). ``caps`` (``{task: budget}``, ``--budgets``) lowers a run's plan to its
    task's budget: a run read up to B is not short."""
    out = []
    for r in runs:
        config = r.config or {}
        planned = _planned_frames(config)
        cap = (caps or {}).get(r.task)
        if planned is not None and cap is not None:
            planned = min(planned, cap)
        last = int(r.rows[-1]["frames"])
        if r.failed or planned is None or last >= planned:
            continue
        level = (config.get("args") or {}).get("stop_at_success")
        success = r.rows[-1].get("success_rate")
        stopped = level is not None and success is not None and success >= level
        entry = {"task": r.task, "method": r.method, "seed": r.seed, "last_frames": last, "planned": planned}
        out.append({**entry, "stopped_at_success": level if stopped else None})
    return out
