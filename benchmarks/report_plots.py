"""The report's figures: one PNG per logged metric (a panel per task, a line per method) and the performance profile.

:func:`plot_curves` draws each ``eval.csv`` column of :data:`CURVES` that some run logged, mean over seeds
with a 95 % bootstrap band (the env-reward ceiling ``env`` in black, :func:`examples.plot.method_colors`);
:func:`plot_profile` the fraction of runs whose mean success exceeds each level. Files are written atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ads_wrappers.atomic import atomic_write
from benchmarks.stats import mean_success, performance_profile
from examples.runs import any_logged, method_order, seed_band

__all__ = ["CURVES", "RATES", "plot_curves", "plot_profile", "score_key"]

CURVES = {
    "success_rate": ("curves_success.png", "success rate"),
    "gamma": ("curves_gamma.png", "discount $\\gamma$"),
    "k": ("curves_k.png", "progress k"),
    "demo_progress": ("curves_progress.png", "demo progress k / T"),
    "prefix_fraction": ("curves_prefix.png", "matched-prefix fraction"),
    "subgoal_reach_rate": ("curves_subgoal_reach.png", "reach rate"),
    "subgoal_grasp_rate": ("curves_subgoal_grasp.png", "grasp-stage rate"),
    "subgoal_move_rate": ("curves_subgoal_move.png", "move-stage rate"),
    "grasp_rate": ("curves_grasp.png", "grasp_success flag rate"),
    "near_object_rate": ("curves_near.png", "near_object flag rate"),
    "env_reward_mean": ("curves_return.png", "env return per episode"),
}

#: columns drawn on [0, 1]: success and every rate or fraction of the report's scores
RATES = (
    "success_rate",
    "subgoal_reach_rate",
    "subgoal_grasp_rate",
    "subgoal_move_rate",
    "near_object_rate",
    "grasp_rate",
    "demo_progress",
    "prefix_fraction",
)


def score_key(methods: dict) -> str:
    """A task's score: ``success_rate`` when any of its runs logged one, else ``env_reward_mean`` (an env
    without a success flag, e.g. ``examples.train --env Reacher-v5``)."""
    logged = any_logged((rows for by_seed in methods.values() for rows in by_seed.values()), "success_rate")
    return "success_rate" if logged else "env_reward_mean"


def plot_curves(data: dict, out: Path, dpi: int = 110) -> list[Path]:
    """One PNG per logged metric: a panel per task, a line per method (mean, 95 % band)."""
    from examples.plot import method_colors, task_grid  # matplotlib: only when drawing

    written = []
    tasks = sorted(data)
    methods = method_order(data)
    colors = method_colors(methods)
    for key, (name, label) in CURVES.items():
        if not any_logged((rows for t in tasks for by_seed in data[t].values() for rows in by_seed.values()), key):
            continue
        fig, axes = task_grid(len(tasks), (4.2, 3.2))
        for ax, task in zip(axes.flat, tasks):
            for method in methods:
                runs = data[task].get(method)
                if not runs:
                    continue
                frames, mean, low, high = seed_band(list(runs.values()), key, "bootstrap")
                if not len(frames):
                    continue
                logged = sum(any_logged([rows], key) for rows in runs.values())  # seeds with this metric
                ax.plot(frames / 1e3, mean, color=colors[method], label=f"{method} ({logged})")
                ax.fill_between(frames / 1e3, low, high, color=colors[method], alpha=0.2, linewidth=0)
            ax.set_title(task)
            ax.set_xlabel("frames (k)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if key in RATES:  # one scale for every task: a flat 0 reads as 0, not as a zoomed-in line
                ax.set_ylim(-0.03, 1.03)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)  # each panel its own seed counts
        fig.tight_layout()
        written.append(atomic_write(out / name, lambda f, fig=fig: fig.savefig(f, format="png", dpi=dpi)))
        fig.clear()
    return written


def plot_profile(data: dict, out: Path, reps: int = 1000, dpi: int = 110) -> Path | None:
    """``performance_profile.png``: per method, the fraction of runs (all tasks, equal weight per task) whose
    mean success over evaluations exceeds each level, with a 95 % stratified-bootstrap band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from examples.plot import method_colors

    scores: dict[str, dict[str, np.ndarray]] = {}
    for task, methods in ((t, m) for t, m in data.items() if score_key(m) == "success_rate"):
        for method, runs in methods.items():
            scores.setdefault(method, {})[task] = np.array([mean_success(rows) for rows in runs.values()])
    if not scores:
        return None
    taus = np.linspace(0.0, 1.0, 101)
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    colors = method_colors(sorted(scores))
    for method, per_task in sorted(scores.items()):
        profile, low, high = performance_profile(per_task, taus, reps=reps)
        color = colors[method]
        ax.plot(taus, profile, color=color, label=f"{method} ({len(per_task)} tasks)")
        ax.fill_between(taus, low, high, color=color, alpha=0.2, linewidth=0)
    ax.set_xlabel(r"mean success over evaluations $\tau$")
    ax.set_ylabel(r"fraction of runs with score $> \tau$")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = atomic_write(out / "performance_profile.png", lambda f: fig.savefig(f, format="png", dpi=dpi))
    plt.close(fig)
    return path
