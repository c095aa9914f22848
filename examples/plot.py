"""Plot the runs written by ``examples.train``: success rate, discount and progress k against frames.

Usage (``ads-plot`` is the same command when the package is installed)::

    python -m examples.plot runs/ [more_runs/ ...] [--out plots/] [--band std|minmax|none]
                            [--tasks door-unlock-v3 ...] [--methods ot ot-ads ...]

It reads every ``<logdir>/<task>/<method>/seed<k>/eval.csv`` and writes (atomically) into ``--out``
(default ``<first logdir>/plots``):

* ``success.png`` -- evaluation success rate vs environment frames, one panel per task, one line per
  method: the mean over seeds, with a band (``std``: mean +- one standard deviation, clipped to
  [0, 1]; ``minmax``: between the worst and best seed; ``none``);
* ``gamma.png`` and ``progress_k.png`` -- the discount and ADS's progress k at each evaluation,
  same layout (``ot`` runs keep gamma at 0.99 and track k without using it);
* ``summary.csv`` -- per task and method: seeds, last frames, final success (mean, std), best mean
  success, final gamma and k.

:func:`plot_run` draws one run's gamma and k (``examples.train`` writes it as ``RUN_DIR/gamma_k.png`` at the
end of training).

Seeds are aggregated at equal frame counts (evaluations happen at the same frames for runs with the
same ``--eval-freq``); a point averages the seeds that reached it, and the legend gives the number of
seeds. The paths written are printed, one a line.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter, MaxNLocator

from ads_wrappers.atomic import atomic_write, check_writable_file

from .common import CliParser, EvalCsvError, RunInfo, atomic_write_text, int_arg
from .runs import Groups, aggregate, any_logged, group_runs, load_runs, method_order, seed_band

__all__ = [
    "CEILING_COLOR",
    "aggregate",
    "build_parser",
    "cli",
    "is_ceiling",
    "main",
    "method_colors",
    "plot_metric",
    "plot_run",
    "task_grid",
]

METRICS = {
    "success_rate": ("success.png", "success rate"),
    "env_reward_mean": ("return.png", "env return per episode"),
    "gamma": ("gamma.png", "discount $\\gamma$"),
    "k": ("progress_k.png", "progress k"),
}


class PlotError(ValueError):
    """Nothing to plot, or bad arguments."""


def build_parser(prog: str = "python -m examples.plot") -> CliParser:
    """Command-line parser of ``python -m examples.plot`` (``ads-plot``); its errors are one line, exit status 2."""
    parser = CliParser(
        prog=prog,
        description="Plot success rate, gamma and progress k vs environment frames of examples.train runs.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("logdirs", nargs="+", type=Path, help="log directories (LOGDIR/TASK/METHOD/seedK/eval.csv)")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default: FIRST_LOGDIR/plots)")
    parser.add_argument("--band", choices=("std", "minmax", "none"), default="std", help="spread over seeds")
    parser.add_argument("--tasks", nargs="+", default=None, help="only these tasks")
    parser.add_argument("--methods", nargs="+", default=None, help="only these methods (also sets their order)")
    parser.add_argument("--dpi", type=int_arg(10), default=120)
    return parser


# --------------------------------------------------------------------------------------------------
# Data (examples.runs) and figures
# --------------------------------------------------------------------------------------------------
def _warn_skipped(run: RunInfo, err: Exception) -> None:
    """A run whose ``eval.csv`` cannot be read is left out of the plots, with a warning naming it."""
    if isinstance(err, EvalCsvError):  # its message starts with the path
        print(f"warning: skipped {err}", file=sys.stderr)
    else:
        print(f"warning: skipped {run.path}: {err}", file=sys.stderr)


#: the env-reward reference (the ceiling of every method imitating from observations): always black
CEILING_COLOR: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


def method_colors(methods: Sequence[str]) -> dict[str, tuple]:
    """A ``tab10`` colour per method, in order (the same method keeps its colour across a script's figures);
    the env-reward methods (``env``, ``env-<schedule>``) are black, every other method keeps its place."""
    cmap = matplotlib.colormaps["tab10"]
    others = [m for m in methods if not is_ceiling(m)]
    return {m: CEILING_COLOR if is_ceiling(m) else cmap(others.index(m) % 10) for m in methods}


def is_ceiling(method: str) -> bool:
    """Whether ``method`` trains on the env's own reward (``env`` or ``env-<schedule>``, a labelled twin too)."""
    return method == "env" or method.startswith(("env-", "env ", "env("))


def task_grid(n_panels: int, panel: tuple[float, float]) -> tuple[Figure, np.ndarray]:
    """A bare ``Figure`` (no pyplot: Agg whatever the importer's backend, nothing to close) with up to three
    panels a row, each ``panel`` inches; the axes (2-D) beyond ``n_panels`` are hidden."""
    ncols = min(3, n_panels)
    nrows = math.ceil(n_panels / ncols)
    fig = Figure(figsize=(panel[0] * ncols, panel[1] * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.flat[n_panels:]:
        ax.set_visible(False)
    return fig, axes


def _savefig(fig: Figure, path: Path, dpi: int) -> Path:
    """Save ``fig`` as PNG atomically (never a half-written image)."""
    return atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi))


def _style_axis(ax: Axes, key: str, title: str, ylabel: str) -> None:
    """Title, labels, frame ticks, limits and grid of one panel of ``key``."""
    ax.set_title(title)
    ax.set_xlabel("environment frames")
    ax.set_ylabel(ylabel)
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.set_xlim(left=0)
    if key == "success_rate":
        ax.set_ylim(-0.03, 1.03)
    if key == "k":
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(True, alpha=0.3)


def plot_run(rows: Sequence[dict], path: str | os.PathLike[str], *, title: str = "", dpi: int = 100) -> Path | None:
    """Gamma and k at each evaluation of one run (its ``eval.csv`` rows), two panels; saved atomically to ``path``.

    :return: the path, or ``None`` when no row has a gamma or k
    """
    series: dict[str, np.ndarray] = {}
    for key in ("gamma", "k"):
        pairs = [(int(r["frames"]), float(r[key])) for r in rows if r.get(key) is not None]
        if pairs:
            series[key] = np.array(pairs)
    if not series:
        return None
    fig = Figure(figsize=(4.6 * len(series), 3.2))
    axes = fig.subplots(1, len(series), squeeze=False)[0]
    try:
        for ax, (key, points) in zip(axes, series.items()):
            marker = "o" if len(points) < 15 else None
            ax.plot(points[:, 0], points[:, 1], lw=1.8, marker=marker, ms=3, drawstyle="steps-post")
            _style_axis(ax, key, f"{title} {METRICS[key][1]}".strip(), METRICS[key][1])
        fig.tight_layout()
        return _savefig(fig, Path(path), dpi)
    finally:
        fig.clear()


def plot_metric(
    data: Groups,
    key: str,
    path: Path,
    *,
    ylabel: str,
    band: str = "std",
    methods: Sequence[str] | None = None,
    dpi: int = 120,
) -> Path:
    """One panel per task, one line per method (mean over seeds, optional band); saved atomically to ``path``."""
    tasks = sorted(data)
    order = method_order(data, methods)
    colors = method_colors(order)
    fig, axes = task_grid(len(tasks), (4.6, 3.4))
    clip = (0.0, 1.0) if key == "success_rate" else None
    try:
        for ax, task in zip(axes.flat, tasks):
            for method in order:
                seeds = data[task].get(method)
                if not seeds:
                    continue
                x, mean, low, high = seed_band([run.rows for run in seeds], key, band, clip=clip)
                if x.size == 0:
                    continue
                label = f"{method} ({len(seeds)} seed{'s' if len(seeds) != 1 else ''})"
                color = colors[method]
                style = "steps-post" if key in ("gamma", "k") else "default"  # both change at evaluations only
                marker = "o" if x.size < 15 else None
                ax.plot(x, mean, color=color, label=label, lw=1.8, marker=marker, ms=3, drawstyle=style)
                if band != "none" and len(seeds) > 1:
                    step = "post" if style == "steps-post" else None
                    ax.fill_between(x, low, high, color=color, alpha=0.2, lw=0, step=step)
            _style_axis(ax, key, task, ylabel)
            if ax.get_legend_handles_labels()[0]:  # a panel without lines (e.g. no run logs k) gets no legend
                ax.legend(fontsize="small", loc="best")
        spread = {"std": "mean ± std over seeds", "minmax": "mean, min-max over seeds", "none": "mean over seeds"}
        fig.suptitle(f"{ylabel} ({spread[band]})", fontsize="medium")
        fig.tight_layout()
        return _savefig(fig, path, dpi)
    finally:
        fig.clear()


def _summary(data: Groups, methods: Sequence[str] | None) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(
        [
            "task",
            "method",
            "seeds",
            "last_frames",
            "final_success_mean",
            "final_success_std",
            "best_success_mean",
            "final_gamma_mean",
            "final_k_mean",
        ]
    )
    for task in sorted(data):
        for method in method_order({task: data[task]}, methods):
            seeds = [run.rows for run in data[task][method]]
            last = [rows[-1] for rows in seeds]
            final = [r["success_rate"] for r in last if r.get("success_rate") is not None]
            agg = aggregate(seeds, "success_rate")
            gammas = [r["gamma"] for r in last if r.get("gamma") is not None]
            ks = [r["k"] for r in last if r.get("k") is not None]
            writer.writerow(
                [
                    task,
                    method,
                    len(seeds),
                    min(int(r["frames"]) for r in last),
                    f"{np.mean(final):.4f}" if final else "",
                    f"{np.std(final):.4f}" if final else "",
                    f"{agg['mean'].max():.4f}" if agg["mean"].size else "",
                    f"{np.mean(gammas):.6f}" if gammas else "",
                    f"{np.mean(ks):.2f}" if ks else "",
                ]
            )
    return buf.getvalue()


def make_plots(
    logdirs: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str] | None = None,
    *,
    band: str = "std",
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    dpi: int = 120,
) -> list[Path]:
    """Write ``success.png`` (when any run logged a success rate), ``return.png``, ``gamma.png``,
    ``progress_k.png`` and ``summary.csv``; return their paths.

    :raises PlotError: when no run with an evaluation is found, or ``out`` cannot be written
    """
    logdirs = [Path(d) for d in logdirs]
    missing = [str(d) for d in logdirs if not d.is_dir()]
    if missing:
        raise PlotError(f"not a directory: {', '.join(missing)}")
    data = group_runs(load_runs(logdirs, tasks=tasks, methods=methods, on_error=_warn_skipped))
    if not data:
        raise PlotError(
            f"no evaluations found under {', '.join(str(d) for d in logdirs)}: expected "
            "LOGDIR/TASK/METHOD/seedK/eval.csv files with at least one row (written by examples.train)"
        )
    out_dir = Path(out) if out is not None else logdirs[0] / "plots"
    try:  # before drawing: a bad --out must not cost the figures
        check_writable_file(out_dir / "summary.csv")
    except ValueError as err:
        raise PlotError(f"--out: {err} Choose another --out.") from None
    written = []
    seeds = [run.rows for by_method in data.values() for runs in by_method.values() for run in runs]
    for key, (filename, ylabel) in METRICS.items():
        if not any_logged(seeds, key):  # e.g. no success plot for an env that reports no success
            continue
        written.append(plot_metric(data, key, out_dir / filename, ylabel=ylabel, band=band, methods=methods, dpi=dpi))
    written.append(atomic_write_text(out_dir / "summary.csv", _summary(data, methods)))
    return written


def main(argv: Sequence[str] | None = None, prog: str = "python -m examples.plot") -> list[Path]:
    """Command-line entry point; returns the files written. Errors exit with status 2 and a message."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    try:
        paths = make_plots(args.logdirs, args.out, band=args.band, tasks=args.tasks, methods=args.methods, dpi=args.dpi)
    except PlotError as err:
        parser.fail(err)
    for path in paths:
        print(path)
    return paths


def cli() -> None:
    """Console entry point ``ads-plot``."""
    main(prog="ads-plot")


if __name__ == "__main__":
    main()
