"""Where a user's runs fall among the seeds of a committed study (``benchmarks.report --compare DIR``).

One seed is a coin toss: with P(OT+ADS beats OT) = 0.78 over seeds, about one newcomer in five sees OT
win on their single seed. This puts each of the user's runs beside the study's seeds of the same task
and method, on the same budget: every study run is cut at the frames the user's run reached, and the
score is the mean success over the evaluations up to there.

Example::

    >>> rows = lambda *s: [{"frames": 10_000 * (i + 1), "success_rate": v} for i, v in enumerate(s)]
    >>> mine = {"t": {"ot-ads": {1: rows(0.0, 0.5)}}}
    >>> study = {"t": {"ot-ads": {1: rows(0.0, 0.0, 1.0), 2: rows(0.5, 1.0, 1.0)}}}
    >>> p = placement(mine, study)["runs"][0]
    >>> p["score"], p["study_scores"], p["rank"]
    (0.25, [0.0, 0.75], 1.0)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from benchmarks.stats import mean_success, probability_of_improvement
from examples.runs import Rows

__all__ = ["placement", "placement_markdown"]

#: ``{task: {method: {seed: eval rows}}}`` (``benchmarks.report.collect``)
Data = Mapping[str, Mapping[str, Mapping[int, Rows]]]


def _cut(rows: list[dict], frames: int) -> list[dict]:
    return [r for r in rows if r["frames"] <= frames]


def _scores(runs: Mapping[int, list[dict]], frames: int) -> np.ndarray:
    """Mean success up to ``frames`` of each run that reached them and has an evaluation by then."""
    cut = [_cut(r, frames) for r in runs.values() if r[-1]["frames"] >= frames]
    return np.array([mean_success(r) for r in cut if r])


def placement(data: Data, study: Data, reference: str = "ot-ads", reps: int = 2000) -> dict[str, Any]:
    """Each user run's score beside the study's seeds, and the study's P(reference beats each method).

    :param data: the user's runs, ``{task: {method: {seed: eval rows}}}`` (``benchmarks.report.collect``)
    :param study: the committed study, same shape
    :return: ``{"runs": [...], "improvement": [...]}``; a run's ``rank`` counts the study seeds it beats
        (ties half), ``of`` the study seeds compared
    """
    runs, budgets = [], {}
    for task in sorted(set(data) & set(study)):
        for method in sorted(set(data[task]) & set(study[task])):
            for seed, rows in sorted(data[task][method].items()):
                frames = int(rows[-1]["frames"])
                budgets[task] = min(budgets.get(task, frames), frames)
                scores = sorted(_scores(study[task][method], frames).tolist())
                score = mean_success(rows)
                rank = sum(s < score for s in scores) + 0.5 * sum(s == score for s in scores)
                runs.append(
                    {
                        "task": task,
                        "method": method,
                        "seed": seed,
                        "frames": frames,
                        "score": score,
                        "study_scores": scores,
                        "rank": rank,
                        "of": len(scores),
                    }
                )
    improvement = []
    for task, frames in sorted(budgets.items()):
        methods = study[task]
        if reference not in methods:
            continue
        ref = {task: _scores(methods[reference], frames)}
        for other in sorted(m for m in methods if m != reference):
            oth = {task: _scores(methods[other], frames)}
            if not (len(ref[task]) and len(oth[task])):  # no study evaluation up to these frames
                continue
            est, low, high = probability_of_improvement(ref, oth, reps=reps)
            improvement.append(
                {
                    "task": task,
                    "frames": frames,
                    "reference": reference,
                    "other": other,
                    "seeds": [len(ref[task]), len(oth[task])],
                    "estimate": est,
                    "low": low,
                    "high": high,
                }
            )
    return {"runs": runs, "improvement": improvement}


def placement_markdown(result: Mapping[str, Any], study_name: str) -> list[str]:
    """The report section for :func:`placement` (empty when no run matches the study)."""
    if not result["runs"]:
        return []
    lines = [
        "",
        f"Your runs beside the committed study `{study_name}` (mean success over the evaluations up "
        "to your run's frames; the study's runs cut at the same frames):",
        "",
    ]
    lines += [
        "| task | method | seed | frames | yours | study seeds (sorted) | beats |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in result["runs"]:
        study = ", ".join(f"{s:.2f}" for s in r["study_scores"]) or "no study evaluation up to these frames"
        lines.append(
            f"| {r['task']} | {r['method']} | {r['seed']} | {r['frames']} | {r['score']:.2f} | {study} | "
            f"{r['rank']:g} of {r['of']} |"
        )
    for c in result["improvement"]:
        p, seeds = c["estimate"], f"{c['seeds'][0]} x {c['seeds'][1]} seeds, up to {c['frames']} frames"
        lines += [
            "",
            f"In the study ({seeds}), one seed of {c['reference']} beats one seed of {c['other']} with P "
            f"{p:.2f} [{c['low']:.2f}, {c['high']:.2f}]: on a single seed each, about {1 - p:.0%} of "
            "comparisons go the other way. One seed proves nothing; the study over seeds is the result.",
        ]
    return lines
