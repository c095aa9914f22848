"""A study's budget per task, read off a pilot of the env-reward ceiling by the rule its PLAN.md fixes.

Per task (one pilot run, or the mean over its seeds at each evaluation), with success rates ``s_1 .. s_n`` at
frames ``f_1 .. f_n``:

* the budget is the first ``f_i`` with ``s_i >= level`` (default 0.8);
* if no evaluation reaches it: the start of the plateau, the first ``f_i`` from which the mean success over
  the rest of the run, ``mean(s_j .. s_n)`` for every ``j >= i``, stays within ``tolerance`` (0.1) of the
  final success ``mean(s_{n-2} .. s_n)``; where no evaluation qualifies (the run still moves at its end), the
  pilot's last evaluation;
* capped at ``cap`` frames (500k); a task whose final success is 0 gets no budget (nothing is learnable at
  that budget: it is reported and left out of the study).

Usage::

    python -m benchmarks.budget benchmarks/results/ceiling [--level 0.8] [--tolerance 0.1] [--cap 500k]
        [--out benchmarks/results/ceiling/budgets.json]

A study at those budgets reads its runs through :func:`cut_at_budgets` (``benchmarks.report --budgets``): each
run's evaluations up to its task's budget, so that the pilot's own run serves as a seed of the ceiling up to B.

>>> rows = [{"frames": 10, "success_rate": 0.1}, {"frames": 20, "success_rate": 0.9}]
>>> budget(rows)["frames"], budget(rows)["rule"]
(20, 'reached 0.8')
>>> flat = [{"frames": f, "success_rate": s} for f, s in ((10, 0.0), (20, 0.5), (30, 0.6), (40, 0.5))]
>>> budget(flat)["frames"], budget(flat)["rule"]
(20, 'plateau')
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ads_wrappers.atomic import atomic_write_json
from benchmarks.ceiling import CEILING
from examples.common import FAILED_FILE, CliParser, fraction_arg, frames_arg
from examples.runs import Run, load_runs, seed_values

__all__ = ["apply_budgets", "budget", "budgets", "budgets_markdown", "cut_at_budgets", "main", "read_budgets"]

Rows = Sequence[Mapping[str, Any]]


def budget(rows: Rows, level: float = 0.8, tolerance: float = 0.1, cap: int = 500_000) -> dict[str, Any]:
    """The budget of one task from its pilot's rows (the module docstring's rule): ``frames`` (``None`` when
    the final success is 0), the ``rule`` that gave it, and the final success."""
    points = sorted((int(r["frames"]), float(r["success_rate"])) for r in rows if r.get("success_rate") is not None)
    if not points:
        return {"frames": None, "rule": "no evaluations", "final_success": None}
    frames = np.array([f for f, _ in points])
    success = np.array([s for _, s in points])
    final = float(success[-3:].mean())
    reached = np.flatnonzero(success >= level)
    if reached.size:
        chosen, rule = int(frames[reached[0]]), f"reached {level:g}"
    elif final == 0.0:
        return {"frames": None, "rule": "final success 0: nothing learnable", "final_success": final}
    else:
        rest = np.array([success[j:].mean() for j in range(len(success))])  # mean over the rest of the run
        within = np.abs(rest - final) <= tolerance + 1e-12
        stays = np.flip(np.logical_and.accumulate(np.flip(within)))  # within from j to the end
        if stays.any():
            chosen, rule = int(frames[int(np.argmax(stays))]), "plateau"
        else:  # still moving at its end (the last evaluations disagree): the pilot's whole length
            chosen, rule = int(frames[-1]), "no plateau: the pilot's last evaluation"
    if chosen > cap:
        chosen, rule = cap, f"{rule}, capped"
    return {"frames": chosen, "rule": rule, "final_success": final}


def budgets(root: str | Path, **rule: Any) -> dict[str, dict[str, Any]]:
    """``{task: budget}`` of the ``env`` runs under ``root`` (several seeds: their mean at each evaluation)."""
    out = {}
    runs = load_runs([Path(root)], methods=[CEILING])
    for task in sorted({r.task for r in runs}):
        seeds = [r.rows for r in runs if r.task == task]
        mean_rows = [
            {"frames": f, "success_rate": float(v.mean())} for f, v in seed_values(seeds, "success_rate").items()
        ]
        out[task] = {**budget(mean_rows, **rule), "seeds": len(seeds), "last_frames": mean_rows[-1]["frames"]}
    return out


def read_budgets(path: str | Path) -> dict[str, int | None]:
    """``{task: frames}`` of a ``budgets.json`` that :func:`main` wrote (``None``: no budget for that task).

    :raises ValueError: naming the file, when it cannot be read or is not such a file
    """
    try:
        table = json.loads(Path(path).read_text(encoding="utf-8"))["budgets"]
        out = {str(task): entry["frames"] for task, entry in table.items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise ValueError(
            f"{path}: not a budgets file ({type(err).__name__}: {err}); write one with "
            "python -m benchmarks.budget PILOT_DIR"
        ) from None
    for task, frames in out.items():
        if frames is not None and (isinstance(frames, bool) or not isinstance(frames, int) or frames <= 0):
            raise ValueError(
                f"{path}: the budget of {task} is {frames!r}; expected a positive number of frames or null"
            )
    return out


def _diverged_by(run: Run, limit: int, cut: bool) -> bool:
    """Whether ``run`` diverged at or before ``limit`` frames: it is marked failed, was not ``cut`` (it has no
    evaluation after ``limit``), and its ``failed.json`` does not put the divergence later (one that does not say
    where counts)."""
    if not run.failed or cut:
        return False
    try:
        frames = json.loads((run.directory / FAILED_FILE).read_text(encoding="utf-8")).get("frames")
    except (OSError, ValueError, AttributeError):
        return True
    return not (isinstance(frames, int) and frames > limit)


def cut_at_budgets(runs: Sequence[Run], table: Mapping[str, int | None]) -> tuple[list[Run], list[str]]:
    """Each run of a task with a budget, its evaluations cut at that budget (``frames <= B``); and the tasks left
    out (no budget in ``table``, or none at all), sorted. A run with no evaluation up to B is left out with its
    rows; the others keep their order. A run that diverged only after B is no longer marked failed: up to B it
    did not."""
    kept, left_out = [], set()
    for run in runs:
        limit = table.get(run.task)
        if limit is None:
            left_out.add(run.task)
            continue
        rows = tuple(row for row in run.rows if int(row["frames"]) <= limit)
        cut = len(rows) < len(run.rows)
        failed = _diverged_by(run, limit, cut)
        if rows:
            same = not cut and failed == run.failed
            kept.append(run if same else replace(run, rows=rows, failed=failed))
    return kept, sorted(left_out)


def apply_budgets(runs: Sequence[Run], path: str | Path) -> tuple[list[Run], dict[str, Any], list[Path]]:
    """``benchmarks.report --budgets``: the runs cut at the budgets of the file at ``path``
    (:func:`cut_at_budgets`); what was applied (``file``, ``frames`` per task kept, ``left_out``); and the
    directories of the runs cut or left out, whose media (a video of the last evaluation) come after B.

    :raises ValueError: from :func:`read_budgets`
    """
    table = read_budgets(path)
    kept, left_out = cut_at_budgets(runs, table)
    kept_rows = {r.directory: len(r.rows) for r in kept}  # a run's own directory: one per run
    frames = {task: table[task] for task in sorted({r.task for r in kept})}
    applied = {"file": str(path), "frames": frames, "left_out": left_out}
    return kept, applied, [r.directory for r in runs if kept_rows.get(r.directory) != len(r.rows)]


def budgets_markdown(applied: Mapping[str, Any] | None) -> list[str]:
    """The report's opening line on the budgets :func:`apply_budgets` applied (none: no line)."""
    if not applied:
        return []
    frames = ", ".join(f"{task} {b:,}" for task, b in applied["frames"].items())
    line = f"Every run is read up to its task's budget (`{applied['file']}`): {frames} frames."
    if applied["left_out"]:
        line += f" Left out (no budget): {', '.join(applied['left_out'])}."
    return [line, ""]


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, Any]]:
    """Print the budgets as a table and write them as JSON (atomically)."""
    parser = CliParser(prog="python -m benchmarks.budget", description=__doc__.split("\n")[0])
    parser.add_argument("pilot", type=Path, help="the pilot's results directory (TASK/env/seedK/eval.csv)")
    parser.add_argument("--level", type=fraction_arg("a success level"), default=0.8)
    parser.add_argument("--tolerance", type=fraction_arg("a tolerance"), default=0.1)
    parser.add_argument("--cap", type=frames_arg(1), default=500_000, help="frames")
    parser.add_argument("--out", type=Path, default=None, help="JSON (default: PILOT/budgets.json)")
    args = parser.parse_args(argv)
    result = budgets(args.pilot, level=args.level, tolerance=args.tolerance, cap=args.cap)
    if not result:
        parser.fail(f"no {CEILING} runs under {args.pilot}: expected TASK/{CEILING}/seedK/eval.csv")
    print("| task | seeds | pilot frames | final success | budget (frames) | rule |\n|---|---|---|---|---|---|")
    for task, b in result.items():
        frames = "-" if b["frames"] is None else f"{b['frames']:,}"
        print(f"| {task} | {b['seeds']} | {b['last_frames']:,} | {b['final_success']:.2f} | {frames} | {b['rule']} |")
    out = args.out or args.pilot / "budgets.json"
    settings = {"level": args.level, "tolerance": args.tolerance, "cap": args.cap, "pilot": str(args.pilot)}
    atomic_write_json(out, {"rule": settings, "budgets": result})
    print(out, file=sys.stderr)
    return result


if __name__ == "__main__":
    main()
