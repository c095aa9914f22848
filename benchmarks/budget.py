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

>>> rows = [{"frames": 10, "success_rate": 0.1}, {"frames": 20, "success_rate": 0.9}]
>>> budget(rows)["frames"], budget(rows)["rule"]
(20, 'reached 0.8')
>>> flat = [{"frames": f, "success_rate": s} for f, s in ((10, 0.0), (20, 0.5), (30, 0.6), (40, 0.5))]
>>> budget(flat)["frames"], budget(flat)["rule"]
(20, 'plateau')
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ads_wrappers.atomic import atomic_write_json
from benchmarks.ceiling import CEILING
from examples.common import CliParser, fraction_arg, frames_arg
from examples.runs import load_runs, seed_values

__all__ = ["budget", "budgets", "main"]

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
