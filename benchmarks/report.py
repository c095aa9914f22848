"""Summarise a study of ``examples.train`` runs: a Markdown table, JSON and PNG curves with confidence bands.

Usage::

    python -m benchmarks.report benchmarks/results/study [MORE_DIRS[:LABEL] ...] [--out DIR]
        [--reference ot-ads [gaifo-ads ...]] [--threshold 0.5] [--compare benchmarks/results/study_utd1]
        [--budgets benchmarks/results/ceiling/budgets.json]

It reads every ``DIR/TASK/METHOD/seedK/eval.csv`` (``DIR:LABEL`` names that directory's methods
``LABEL/METHOD``) and writes into ``--out`` (default: the first ``DIR``):

* ``report.md`` -- per task and method: seeds; mean success over all evaluations (area under the
  curve); final success (mean of the last three evaluations); median frames to reach ``--threshold``
  success (runs that never reach it count as infinite, so the median is infinite when fewer than half
  do); the task's real sub-goal rates (``subgoal_<stage>_rate``, from
  ``ads_wrappers.envs.metaworld_subgoals``) and Meta-World's own ``near_object`` / ``grasp_success`` flags
  where they are not on by construction; the demo progress (the recognizer's k over the demo length, and
  the evaluation episodes' matched-prefix fraction); wall-clock per 100k frames; each with a 95 %
  stratified-bootstrap interval over seeds. Where a task has runs of the env-reward method ``env``, every
  other method as a fraction of that ceiling (:mod:`benchmarks.ceiling`). Then the
  probability that ``--reference`` (OT+ADS) beats every other method on a seed (by mean success, over
  all tasks and per task; per task also by each sub-goal rate and the demo progress; each further
  reference, e.g. ``gaifo-ads``, against the methods not compared yet), the interquartile mean over all
  tasks, and every seed's numbers; the runs that diverged (``failed.json``: counted with the evaluations they reached,
  flagged in the table and listed); where the runs logged the cost timers
  (``eval.csv`` columns ``relabel_s`` / ``recognizer_s``), the share of the wall-clock spent in reward
  relabelling and in the recognizer; and each run's ``last_eval.gif`` (the final evaluation's first
  episode beside its matched demo) and ``gamma_k.png``, embedded when present;
* ``report.json`` -- the same numbers;
* ``curves_success.png`` (mean over seeds with a 95 % bootstrap band), ``curves_gamma.png``,
  ``curves_k.png``, ``curves_progress.png`` (k / T), ``curves_return.png`` (the env's return) and, when
  logged, ``curves_prefix.png``, ``curves_subgoal_<stage>.png``, ``curves_grasp.png`` / ``curves_near.png``:
  one panel per task, one line per method (a grid of panels; the ceiling ``env`` in black);
* ``performance_profile.png``: per method, the fraction of runs whose mean success exceeds each level
  (all tasks, equal weight per task), with a stratified-bootstrap band.

With ``--budgets FILE`` (``python -m benchmarks.budget``) every run is read up to its task's budget and the
tasks without one are left out (:func:`benchmarks.budget.apply_budgets`): a study at those budgets reads the
pilot's ceiling run as one of its seeds, its evaluations after B unread.

With ``--compare STUDY_DIR`` the report also places each run among that study's seeds of the same task
and method, cut at the run's frames (:mod:`benchmarks.placement`): one seed is a coin toss, the study over
seeds is the result.

Two runs of the same task, method and seed (from two unlabelled directories) stop the report: one would
replace the other. Everything is written atomically; the bootstrap is seeded, so the report is reproducible.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ads_wrappers.atomic import atomic_write_json, atomic_write_text, check_writable_file
from benchmarks.budget import apply_budgets, budgets_markdown
from benchmarks.ceiling import ceiling_fractions, ceiling_markdown
from benchmarks.placement import placement, placement_markdown
from benchmarks.report_plots import plot_curves, plot_profile, score_key
from benchmarks.run_notes import failed_runs, short_runs
from benchmarks.stats import (
    final_success,
    frames_to_threshold,
    interquartile_mean,
    mean_success,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from examples.common import CliParser, RunInfo, find_runs, fraction_arg, int_arg
from examples.runs import Rows, Run, group_runs, load_runs, seed_rows

__all__ = [
    "ReportError",
    "build_parser",
    "collect",
    "cost_shares",
    "failed_runs",
    "load_study",
    "main",
    "run_media",
    "summarise",
]

#: sub-goal rates: the task's real stages (``ads_wrappers.envs.metaworld_subgoals``), then Meta-World's own
#: flags (blank on the tasks where they are on by construction: :func:`examples.runs.meaningful_rows`)
SUBGOALS = {
    "subgoal_reach_rate": "reach",
    "subgoal_grasp_rate": "grasp",
    "subgoal_move_rate": "move",
    "near_object_rate": "near_object flag",
    "grasp_rate": "grasp_success flag",
}
#: how far along the demos the agent gets: the recognizer's k over T, and the episodes' matched prefix
PROGRESS = {"demo_progress": "demo progress k/T", "prefix_fraction": "matched-prefix fraction"}
SCORE_LABELS = {**SUBGOALS, **PROGRESS}


class ReportError(ValueError):
    """Input the report cannot use: a damaged ``eval.csv``, no runs, an unwritable ``--out`` (the message says)."""


def collect(directories: Sequence[str | Path]) -> dict[str, dict[str, dict[int, Rows]]]:
    """``{task: {method: {seed: eval rows}}}`` of every run with at least one evaluation (:mod:`examples.runs`).

    :param directories: study directories; ``PATH:LABEL`` names the methods of that directory
        ``LABEL/METHOD`` (to compare, e.g., two presets' runs of the same method side by side)
    :raises ReportError: for an ``eval.csv`` that cannot be read, naming it and why
    """
    return _by_seed(load_study(directories))


def _by_seed(runs: Sequence[Run]) -> dict[str, dict[str, dict[int, Rows]]]:
    groups = group_runs(runs)
    return {task: {method: seed_rows(of) for method, of in by_method.items()} for task, by_method in groups.items()}


def load_study(directories: Sequence[str | Path]) -> list[Run]:
    """Every run of ``directories`` (``PATH:LABEL`` as in :func:`collect`), each (task, method, seed) once.

    :raises ReportError: for an unreadable ``eval.csv``, or two runs of the same task, method and seed (one
        would silently replace the other), naming both and the fix
    """
    runs: list[Run] = []
    for entry in directories:
        path, _, label = str(entry).partition(":")
        runs += load_runs([Path(path)], label=label, on_error=_refuse)
    seen: dict[tuple[str, str, int], Run] = {}
    for run in runs:
        first = seen.setdefault((run.task, run.method, run.seed), run)
        if first is not run:
            raise ReportError(
                f"two runs of {run.task} {run.method} seed {run.seed}: {first.directory} and {run.directory}. "
                "Label one directory (DIR:LABEL) to compare them, or move one away."
            )
    return runs


def _refuse(run: RunInfo, err: Exception) -> None:
    """A report never drops a seed silently: an ``eval.csv`` it cannot read stops it, naming the file."""
    raise ReportError(
        f"{err}. Fix or move away {run.path.parent} (a report over fewer seeds would change its numbers)."
    ) from None


def _per_100k(rows: Sequence[dict], clock: str = "wall_time_s") -> float:
    """Seconds of ``clock`` (``wall_time_s`` or ``cpu_time_s``) per 100k frames over the whole run."""
    last = rows[-1]
    seconds, frames = last.get(clock), last.get("frames")
    return float(seconds) / float(frames) * 1e5 if seconds and frames else math.nan


def cost_shares(data: dict) -> list[dict]:
    """Per task and method: mean over seeds of the shares of the wall-clock in relabelling and in the recognizer.

    Only seeds whose last ``eval.csv`` row has both timers count (older runs have none).
    """
    out = []
    for task in sorted(data):
        for method in sorted(data[task]):
            shares = []
            for rows in data[task][method].values():
                last = rows[-1]
                wall = last.get("wall_time_s")
                if wall and last.get("relabel_s") is not None and last.get("recognizer_s") is not None:
                    shares.append((last["relabel_s"] / wall, last["recognizer_s"] / wall))
            if shares:
                relabel, recognizer = np.mean(shares, axis=0)
                out.append(
                    {
                        "task": task,
                        "method": method,
                        "seeds": len(shares),
                        "relabel_share": float(relabel),
                        "recognizer_share": float(recognizer),
                    }
                )
    return out


def run_media(directories: Sequence[str | Path], out: Path, skip: Iterable[Path] = ()) -> list[dict]:
    """Each run's ``last_eval.gif`` (else ``final_policy.gif``, from ``python -m examples.video``) and
    ``gamma_k.png`` that exist, as paths relative to ``out`` (for Markdown), except the runs in ``skip``
    (directories: those cut at a budget, whose video comes after it, or left out)."""
    skipped = {Path(p).resolve() for p in skip}
    media = []
    for entry in directories:
        path, _, label = str(entry).partition(":")
        for run in find_runs([Path(path)]):
            if run.path.parent.resolve() in skipped:
                continue
            files = {}
            for key, name in (("video", "last_eval.gif"), ("video", "final_policy.gif"), ("gamma_k", "gamma_k.png")):
                candidate = run.path.parent / name
                if candidate.is_file() and key not in files:
                    files[key] = Path(os.path.relpath(candidate.resolve(), Path(out).resolve())).as_posix()
            if files:
                method = f"{label}/{run.method}" if label else run.method
                media.append({"task": run.task, "method": method, "seed": run.seed, **files})
    return media


def _media_markdown(media: Sequence[dict]) -> list[str]:
    lines = ["", "Last evaluation of each run (first episode | its matched demo) and its gamma and k:", ""]
    for m in media:
        parts = [f"![{m['task']} {m['method']} seed {m['seed']}]({m['video']})"] if "video" in m else []
        if "gamma_k" in m:
            parts.append(f"[gamma and k]({m['gamma_k']})")
        lines.append(f"* {m['task']} {m['method']} seed {m['seed']}: " + " ".join(parts))
    return lines


def _median(values: np.ndarray) -> float:
    return float(np.quantile(values, 0.5, method="lower")) if len(values) else math.nan


def _per_seed(runs: dict, seeds: list[int], threshold: float, key: str) -> dict[str, np.ndarray]:
    """Each score of each seed; returns (``mean_return``, ``final_return``) for tasks scored by the env's return."""
    if key == "success_rate":
        per_seed = {
            "mean_success": np.array([mean_success(runs[s]) for s in seeds]),
            "final_success": np.array([final_success(runs[s]) for s in seeds]),
            "frames_to_threshold": np.array([frames_to_threshold(runs[s], threshold) for s in seeds]),
        }
    else:
        per_seed = {
            "mean_return": np.array([mean_success(runs[s], key) for s in seeds]),
            "final_return": np.array([final_success(runs[s], key=key) for s in seeds]),
        }
    per_seed["wall_per_100k_frames_s"] = np.array([_per_100k(runs[s]) for s in seeds])
    if all(runs[s][-1].get("cpu_time_s") is not None for s in seeds):  # runs that record their CPU time
        per_seed["cpu_per_100k_frames_s"] = np.array([_per_100k(runs[s], "cpu_time_s") for s in seeds])
    for sub in SCORE_LABELS:
        if all(any(r.get(sub) is not None for r in runs[s]) for s in seeds):
            per_seed[sub] = np.array([mean_success(runs[s], sub) for s in seeds])
    return per_seed


def _references(reference: str | Sequence[str]) -> list[str]:
    return [reference] if isinstance(reference, str) else list(reference)


def _is(method: str, name: str) -> bool:
    """Whether ``method`` is ``name``, or ``name`` with a directory label (``LABEL/name``)."""
    return method == name or method.endswith("/" + name)


def _pairs(methods: Iterable[str], reference: str | Sequence[str]) -> list[tuple[str, str]]:
    """(reference, other) for every other method, reference by reference (a pair whose reverse is already
    there is left out); a labelled reference (``LABEL/ot-ads``) only within its label."""
    methods = sorted(methods)
    pairs: list[tuple[str, str]] = []
    for name in _references(reference):
        for ref in (m for m in methods if _is(m, name)):
            label = ref[: -len(name)]
            others = (m for m in methods if m != ref and (m.startswith(label) if label else True))
            pairs += [(ref, m) for m in others if (m, ref) not in pairs]
    return pairs


def _per_task_improvement(
    scores: dict[str, dict[str, np.ndarray]], reference: str | Sequence[str], reps: int
) -> list[dict]:
    """Per task, P(the reference beats each other method on a seed) on one score (``{method: {task: per seed}}``)."""
    cells = []
    for ref, other in _pairs(scores, reference):
        for task in sorted(set(scores[ref]) & set(scores[other])):
            mine, theirs = {task: scores[ref][task]}, {task: scores[other][task]}
            est, low, high = probability_of_improvement(mine, theirs, reps=reps)
            seeds = [len(scores[ref][task]), len(scores[other][task])]
            cell = {"task": task, "reference": ref, "other": other, "estimate": est, "low": low, "high": high}
            cells.append({**cell, "seeds": seeds})
    return cells


def _p(cell: dict) -> str:
    """A P(improvement) cell, said to be no estimate when a side has one seed (its interval is then empty)."""
    return _fmt(cell) + (" (1 seed: a coin toss, not an estimate)" if min(cell.get("seeds", [2])) < 2 else "")


def summarise(data: dict, reference: str | Sequence[str] = "ot-ads", threshold: float = 0.5, reps: int = 2000) -> dict:
    """All numbers of the report (see the module docstring). Tasks without a success flag are scored by the
    env's return, in their own table and per-task P(improvement) only (returns do not pool across tasks).
    ``reference``: one method, or several (the first is *the* reference: its pooled rows are keyed by the
    other method alone, the others' by ``"OTHER (vs REF)"``)."""
    references = _references(reference)
    scores: dict[str, dict[str, dict[str, np.ndarray]]] = {}  # score -> method -> task -> per-seed
    table = []
    for task in sorted(data):
        key = score_key(data[task])
        for method in sorted(data[task]):
            runs = data[task][method]
            seeds = sorted(runs)
            per_seed = _per_seed(runs, seeds, threshold, key)
            last_frames = [runs[s][-1]["frames"] for s in seeds]
            entry = {"task": task, "method": method, "seeds": seeds, "last_frames": last_frames, "score": key}
            for name, values in per_seed.items():
                stat = _median if name == "frames_to_threshold" else np.mean
                est, low, high = stratified_bootstrap_ci({task: values}, stat, reps=reps)
                entry[name] = {"estimate": est, "low": low, "high": high, "per_seed": values.tolist()}
                scores.setdefault(name, {}).setdefault(method, {})[task] = values
            entry["final_k"] = [runs[s][-1].get("k") for s in seeds]
            table.append(entry)
    improvement = {}
    auc = scores.get("mean_success", {})
    for ref, other in _pairs(auc, reference):
        tasks = sorted(set(auc[ref]) & set(auc[other]))
        if not tasks:  # run on other tasks only: nothing to compare
            continue
        est, low, high = probability_of_improvement(auc[ref], auc[other], reps=reps)
        key = other if ref == references[0] else f"{other} (vs {ref})"
        seeds = [min(len(auc[m][t]) for t in tasks) for m in (ref, other)]  # the fewest of any task
        improvement[key] = {"estimate": est, "low": low, "high": high, "tasks": tasks, "reference": ref, "seeds": seeds}
    by_task = {
        m: {**scores.get("mean_return", {}).get(m, {}), **auc.get(m, {})}
        for m in set(auc) | set(scores.get("mean_return", {}))
    }
    per_task_improvement = _per_task_improvement(by_task, reference, reps)
    subgoal_improvement = [
        {"score": sub, **cell}
        for sub in SCORE_LABELS
        for cell in _per_task_improvement(scores.get(sub, {}), reference, reps)
    ]
    subgoal_improvement.sort(key=lambda c: c["task"])  # stable: each task's scores in SCORE_LABELS order
    iqm = {}
    for method, per_task in auc.items():
        est, low, high = stratified_bootstrap_ci(per_task, interquartile_mean, reps=reps)
        iqm[method] = {"estimate": est, "low": low, "high": high, "tasks": sorted(per_task)}
    return {
        "reference": references[0],
        "references": references,
        "threshold": threshold,
        "table": table,
        "improvement": improvement,
        "per_task_improvement": per_task_improvement,
        "subgoal_improvement": subgoal_improvement,
        "iqm": iqm,
        "ceiling": ceiling_fractions(data, reps),
        "cost_shares": cost_shares(data),
    }


def _fmt(cell: dict, digits: int = 2, scale: float = 1.0) -> str:
    est, low, high = (cell[k] / scale for k in ("estimate", "low", "high"))
    if not math.isfinite(est):
        return "never" if est == math.inf else "-"
    hi = "inf" if high == math.inf else f"{high:.{digits}f}"
    return f"{est:.{digits}f} [{low:.{digits}f}, {hi}]"


def _diverged(summary: dict) -> dict[tuple[str, str], int]:
    counts: dict[tuple[str, str], int] = {}
    for f in summary.get("failed", []):
        counts[f["task"], f["method"]] = counts.get((f["task"], f["method"]), 0) + 1
    return counts


def _seeds(entry: dict, diverged: dict[tuple[str, str], int]) -> str:
    n = diverged.get((entry["task"], entry["method"]), 0)
    return f"{len(entry['seeds'])} ({n} diverged)" if n else str(len(entry["seeds"]))


def _score_tables(summary: dict) -> list[str]:
    """The per-task table of success (and, for tasks without a success flag, of return)."""
    thr, diverged = summary["threshold"], _diverged(summary)
    lines = []
    extra = [key for key in SCORE_LABELS if any(key in e for e in summary["table"])]  # logged by some run
    cpu = any("cpu_per_100k_frames_s" in e for e in summary["table"])  # runs that record their CPU time
    if any("mean_success" in e for e in summary["table"]):
        lines = [
            "| task | method | seeds | mean success over evals [95% CI] | final success (last 3) | "
            f"median frames to {thr:.0%} (k frames) | {''.join(SCORE_LABELS[k] + ' | ' for k in extra)}"
            "wall s / 100k frames |" + (" CPU s / 100k frames |" if cpu else ""),
            "|---|---|---|---|---|---|" + "---|" * len(extra) + "---|" + ("---|" if cpu else ""),
        ]
    for e in (e for e in summary["table"] if "mean_success" in e):
        sub = "".join((_fmt(e[key]) if key in e else "-") + " | " for key in extra)
        lines.append(
            f"| {e['task']} | {e['method']} | {_seeds(e, diverged)} | {_fmt(e['mean_success'])} | "
            f"{_fmt(e['final_success'])} | {_fmt(e['frames_to_threshold'], 0, 1000.0)} | {sub}"
            f"{_fmt(e['wall_per_100k_frames_s'], 0)} |"
            + (f" {_fmt(e['cpu_per_100k_frames_s'], 0) if 'cpu_per_100k_frames_s' in e else '-'} |" if cpu else "")
        )
    returns = [e for e in summary["table"] if "mean_return" in e]
    if returns:
        lines += ["", "Tasks whose env reports no success, scored by the env's return per evaluation episode:", ""]
        lines += [
            "| task | method | seeds | mean return over evals [95% CI] | final return (last 3) |",
            "|---|---|---|---|---|",
        ]
        for e in returns:
            cells = f"{_fmt(e['mean_return'])} | {_fmt(e['final_return'])}"
            lines.append(f"| {e['task']} | {e['method']} | {_seeds(e, diverged)} | {cells} |")
    return lines


def _improvement_tables(summary: dict) -> list[str]:
    """P(improvement) pooled, per task and per sub-goal, then the IQM across tasks."""
    ref, lines = summary["reference"], []
    if summary["improvement"]:
        more = "; a row 'METHOD (vs REF)': REF against METHOD" if len(summary.get("references", [])) > 1 else ""
        lines += [
            "",
            f"Probability that {ref} beats each method on a seed (mean success over evaluations; a "
            f"labelled {ref} against its own group{more}):",
            "",
        ]
        lines += ["| other method | tasks | P(improvement) [95% CI] |", "|---|---|---|"]
        for other, cell in summary["improvement"].items():
            lines.append(f"| {other} | {', '.join(cell['tasks'])} | {_p(cell)} |")
    if summary.get("per_task_improvement"):
        lines += ["", "Per task, the probability that the reference beats each method on a seed:", ""]
        lines += ["| task | reference | other method | P(improvement) [95% CI] |", "|---|---|---|---|"]
        for c in summary["per_task_improvement"]:
            lines.append(f"| {c['task']} | {c['reference']} | {c['other']} | {_p(c)} |")
    if summary.get("subgoal_improvement"):
        title = "Per task, the same on the sub-goal rates and the demo progress (mean over evaluations of each seed):"
        lines += ["", title, ""]
        lines += ["| task | score | reference | other method | P(improvement) [95% CI] |", "|---|---|---|---|---|"]
        for c in summary["subgoal_improvement"]:
            lines.append(f"| {c['task']} | {SCORE_LABELS[c['score']]} | {c['reference']} | {c['other']} | {_p(c)} |")
    if summary["iqm"]:
        lines += ["", "Interquartile mean of the mean success over all runs of all tasks:", ""]
        lines += ["| method | tasks | IQM [95% CI] |", "|---|---|---|"]
        for method, cell in sorted(summary["iqm"].items()):
            lines.append(f"| {method} | {len(cell['tasks'])} | {_fmt(cell)} |")
    return lines


def _run_lists(summary: dict) -> list[str]:
    """Every seed's numbers, the diverged runs, and where the wall-clock went."""
    lines = ["", "Per seed (mean over evals / final (last 3) / final k; of the success, or of the env's return", ""]
    lines[1] += " where the env reports no success, marked 'return'):"
    for e in summary["table"]:
        mean, final = ("mean_success", "final_success") if "mean_success" in e else ("mean_return", "final_return")
        cells = [
            f"s{s}: {m:.2f} / {f:.2f} / k {k}"
            for s, m, f, k in zip(e["seeds"], e[mean]["per_seed"], e[final]["per_seed"], e["final_k"], strict=True)
        ]
        what = "" if mean == "mean_success" else " (return)"
        lines.append(f"* {e['task']} {e['method']}{what}: " + "; ".join(cells))
    if summary.get("short"):
        lines += ["", "Runs whose last evaluation comes before their planned frames (their numbers stop there):", ""]
        for r in summary["short"]:
            level = r["stopped_at_success"]
            why = "cut short or still running" if level is None else f"stopped at --stop-at-success {level}"
            where = f"{r['last_frames']} of {r['planned']} frames"
            lines.append(f"* {r['task']} {r['method']} seed {r['seed']}: {where}, {why}")
    if summary.get("failed"):
        title = "Runs that diverged (`failed.json`); their evaluations up to then count in every number above:"
        lines += ["", title, ""]
        lines += [
            f"* {f['task']} {f['method']} seed {f['seed']}: last evaluation at {f['last_frames']} frames"
            for f in summary["failed"]
        ]
    if summary.get("cost_shares"):
        title = "Share of the wall-clock (whole run, mean over seeds) in reward relabelling and in the recognizer:"
        lines += ["", title, ""]
        lines += ["| task | method | seeds | relabelling | recognizer |", "|---|---|---|---|---|"]
        for c in summary["cost_shares"]:
            lines.append(
                f"| {c['task']} | {c['method']} | {c['seeds']} | {100 * c['relabel_share']:.2f} % | "
                f"{100 * c['recognizer_share']:.2f} % |"
            )
    return lines


def to_markdown(summary: dict) -> str:
    """The report as Markdown: scores, probabilities of improvement, per-seed lists, media."""
    lines = budgets_markdown(summary.get("budgets")) + _score_tables(summary)
    lines += ceiling_markdown(summary.get("ceiling", []))
    lines += _improvement_tables(summary) + _run_lists(summary)
    if summary.get("media"):
        lines += _media_markdown(summary["media"])
    return "\n".join(lines) + "\n"


def build_parser() -> CliParser:
    """Command-line parser of ``python -m benchmarks.report``; its errors are one line, exit status 2."""
    parser = CliParser(prog="python -m benchmarks.report", description=__doc__.split("\n")[0])
    parser.add_argument(
        "directories",
        nargs="+",
        help="study directories (DIR/TASK/METHOD/seedK/eval.csv); DIR:LABEL prefixes "
        "that directory's method names with LABEL/",
    )
    parser.add_argument("--out", type=Path, default=None, help="where to write (default: the first directory)")
    parser.add_argument(
        "--reference",
        nargs="+",
        default=None,
        metavar="METHOD",
        help="method compared against every other one (default ot-ads); more methods: each against those not "
        "compared yet (e.g. ot-ads gaifo-ads; the first one places --compare's runs)",
    )
    success_level = fraction_arg("a success level")
    parser.add_argument("--threshold", type=success_level, default=0.5, help="success level for 'frames to reach'")
    parser.add_argument("--reps", type=int_arg(1), default=2000, help="bootstrap resamples")
    parser.add_argument(
        "--budgets",
        type=Path,
        default=None,
        metavar="BUDGETS_JSON",
        help="cut every run at its task's budget from this file (python -m benchmarks.budget) and leave out the "
        "tasks without one: a pilot's run then serves as a seed up to B",
    )
    parser.add_argument(
        "--compare",
        type=Path,
        default=None,
        metavar="STUDY_DIR",
        help="also place each run among the seeds of this committed study (same task and method, same frames)",
    )
    return parser


def _inputs(args: argparse.Namespace) -> tuple[dict, dict[str, Any], list[Path], Path]:
    """The runs' data (cut at ``--budgets``), the runs that diverged or stopped short, the run directories whose
    media are not shown, and the output folder, checked before any number is computed.

    :raises ReportError: for a damaged ``eval.csv``, no runs, a ``--reference`` without runs, or an ``--out``
        that cannot be written
    """
    runs, budgets, skip = load_study(args.directories), None, []
    if args.budgets is not None:
        try:
            runs, budgets, skip = apply_budgets(runs, args.budgets)
        except ValueError as err:
            raise ReportError(f"--budgets: {err}") from None
    data = _by_seed(runs)
    if not data:
        raise ReportError(
            f"no runs with evaluations under {', '.join(args.directories)}: expected DIR/TASK/METHOD/seedK/eval.csv "
            "files written by examples.train"
        )
    methods = sorted({m for by_method in data.values() for m in by_method})
    for ref in args.reference or ():  # the default, ot-ads, may be absent: a study of other methods
        if not any(_is(m, ref) for m in methods):
            raise ReportError(
                f"--reference {ref}: no runs of that method under {', '.join(args.directories)} (methods: "
                f"{', '.join(methods)}). Name one of those."
            )
    out = args.out or Path(args.directories[0].partition(":")[0])
    try:
        check_writable_file(out / "report.md")
    except ValueError as err:
        raise ReportError(f"--out: {err} Choose another --out.") from None
    caps = budgets["frames"] if budgets else None
    notes: dict[str, Any] = {"failed": failed_runs(runs), "short": short_runs(runs, caps)}
    if budgets:
        notes["budgets"] = budgets
    return data, notes, skip, out


def main(argv: Sequence[str] | None = None) -> dict:
    """Write the report; return its numbers. Bad input exits with status 2 and a one-line message."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        data, notes, skip, out = _inputs(args)
    except ReportError as err:
        parser.fail(err)
    references = args.reference or ["ot-ads"]
    summary = summarise(data, references, args.threshold, args.reps)
    summary.update(notes)  # the runs that diverged, and those short of their planned frames
    summary["media"] = run_media(args.directories, out, skip)
    markdown = to_markdown(summary)
    if args.compare is not None:
        try:
            study = collect([args.compare])
        except ReportError as err:
            parser.fail(f"--compare: {err}")
        summary["placement"] = placement(data, study, references[0], args.reps)
        markdown += "\n".join(placement_markdown(summary["placement"], str(args.compare))) + "\n"
    atomic_write_text(out / "report.md", markdown)
    atomic_write_json(out / "report.json", summary)
    profile = plot_profile(data, out, reps=min(args.reps, 1000))
    paths = [out / "report.md", out / "report.json", *plot_curves(data, out), *([profile] if profile else [])]
    print(markdown)
    for path in paths:
        print(path, file=sys.stderr)
    return summary


if __name__ == "__main__":
    main()
