"""Cost breakdown of each method: wall-clock per 100k frames and the shares of relabelling and the recognizer.

Each method (default ``ot``, ``ot-ads`` and, where registered, ``gaifo``, ``gaifo-ads``, ``bco``) trains one
short state run of ``examples.train`` on ``--task`` (default door-unlock-v3, CPU preset, 1 torch thread),
in this process, one after the other, with evaluations every ``--eval-freq`` frames of
``--eval-episodes`` episodes (default 2 every 2000 frames: the same share of evaluation episodes per frame
as the runs' default of 10 every 10k). The run's ``eval.csv`` holds, at each evaluation, the wall time and
the cumulative seconds the wrappers spent relabelling episodes (``relabel_s``: encoding, costs, Sinkhorn /
reward source, training and eval envs) and the recognizer spent in its updates (``recognizer_s``; the
callback's always-on timers).

The **steady-state** rate is measured between the first evaluation at least one evaluation period past
``learning_starts`` (random actions, no gradient steps, before it) and the last one; wall-clock per 100k
frames is that rate *extrapolated* to 100k frames (a real run's demo loading, env building and learning
starts are left out), and the shares are the relabelling / recognizer seconds of the same segment over its
wall time. The whole run's numbers are given too. On a shared machine the absolute seconds move with the
load; the shares, measured in the same process over the same segment, much less.

Usage::

    python -m benchmarks.bench_cost [--frames 12000] [--methods ot ot-ads ...] [--quick]
        [--out benchmarks/results/bench_cost.json]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ads_wrappers.atomic import atomic_write_json
from benchmarks.common import machine_info, print_table

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_cost.json"
CANDIDATES = ("ot", "ot-ads", "gaifo", "gaifo-ads", "bco")


def registered_methods(candidates: Sequence[str] = CANDIDATES) -> list[str]:
    """The candidates that :mod:`sb3_integration.methods` knows."""
    from sb3_integration.methods import UnknownMethodError, parse_method

    known = []
    for name in candidates:
        try:
            parse_method(name)
        except UnknownMethodError:
            continue
        known.append(name)
    return known


def segment_costs(rows: Sequence[dict[str, Any]], learning_starts_frames: int, eval_freq: int) -> dict[str, Any]:
    """Steady-state numbers of one run's ``eval.csv`` rows (see the module docstring).

    :param rows: the rows, sorted by frames, with ``wall_time_s``, ``relabel_s`` and ``recognizer_s``
    :param learning_starts_frames: frames of random actions before the first gradient step
    :param eval_freq: frames between evaluations
    :return: ``frames``, ``wall_s``, ``relabel_s``, ``recognizer_s`` of the segment, the extrapolated
        ``wall_per_100k_frames_s`` and the two shares
    :raises ValueError: when fewer than two evaluations lie past learning starts
    """
    start = learning_starts_frames + eval_freq
    steady = [r for r in rows if r["frames"] >= start and r.get("relabel_s") is not None]
    if len(steady) < 2:
        raise ValueError(f"need two evaluations at >= {start} frames, got {len(steady)}: train longer")
    first, last = steady[0], steady[-1]
    frames = last["frames"] - first["frames"]
    wall = last["wall_time_s"] - first["wall_time_s"]
    relabel = last["relabel_s"] - first["relabel_s"]
    recognizer = last["recognizer_s"] - first["recognizer_s"]
    return {
        "from_frames": first["frames"],
        "to_frames": last["frames"],
        "frames": frames,
        "wall_s": wall,
        "relabel_s": relabel,
        "recognizer_s": recognizer,
        "wall_per_100k_frames_s": wall / frames * 1e5,
        "relabel_share": relabel / wall,
        "recognizer_share": recognizer / wall,
    }


def run_method(method: str, args: argparse.Namespace, logdir: Path) -> dict[str, Any]:
    """Train one short run of ``method`` in this process; its cost numbers."""
    from examples.common import read_eval_csv
    from examples.train import build_parser, train

    argv = [
        "--task",
        args.task,
        "--method",
        method,
        "--obs",
        "state",
        "--frames",
        str(args.frames),
        "--seed",
        str(args.seed),
        "--logdir",
        str(logdir),
        "--demo-dir",
        str(args.demo_dir),
        "--num-demos",
        str(args.num_demos),
        "--eval-freq",
        str(args.eval_freq),
        "--eval-episodes",
        str(args.eval_episodes),
        "--checkpoint-freq",
        "0",
        "--no-save-buffer",
        "--no-progress",
        "--no-video",
        "--torch-threads",
        "1",
    ]
    if args.learning_starts is not None:
        argv += ["--learning-starts", str(args.learning_starts)]
    parsed = build_parser().parse_args(argv)
    started = time.perf_counter()
    directory = train(parsed)
    total = time.perf_counter() - started
    rows = read_eval_csv(directory / "eval.csv")
    learning_starts = args.learning_starts if args.learning_starts is not None else 4000  # the presets' seed frames
    result = {"method": method, "process_wall_s": total, "steady": segment_costs(rows, learning_starts, args.eval_freq)}
    last = rows[-1]
    result["whole_run"] = {
        "frames": last["frames"],
        "wall_s": last["wall_time_s"],
        "relabel_share": last["relabel_s"] / last["wall_time_s"],
        "recognizer_share": last["recognizer_s"] / last["wall_time_s"],
    }
    result["final"] = {"success_rate": last.get("success_rate"), "gamma": last.get("gamma"), "k": last.get("k")}
    return result


def build_parser() -> argparse.ArgumentParser:
    """Command-line parser of ``python -m benchmarks.bench_cost``."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_cost", description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="door-unlock-v3")
    parser.add_argument("--methods", nargs="+", default=None, help=f"default: those of {CANDIDATES} registered")
    parser.add_argument("--frames", type=int, default=12_000, help="frames per run")
    parser.add_argument("--eval-freq", type=int, default=2000, help="frames between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=2)
    parser.add_argument("--learning-starts", type=int, default=None, help="frames (default: the preset's 4000)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--num-demos", type=int, default=10)
    parser.add_argument("--demo-dir", type=Path, default=Path("demos"), help="demos kept (recorded when missing)")
    parser.add_argument("--quick", action="store_true", help="tiny runs (a smoke test of the script)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    return parser


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the benchmark, print the table, write the JSON; return it."""
    args = build_parser().parse_args(argv)
    if args.quick:
        args.frames, args.eval_freq, args.eval_episodes, args.learning_starts = 1500, 500, 1, 250
    methods = args.methods or registered_methods()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_cost.") as logdir:
        for method in methods:
            print(f"{method}: {args.frames} frames ...", flush=True)
            results.append(run_method(method, args, Path(logdir)))
    rows = [
        [
            r["method"],
            f"{r['steady']['from_frames']}-{r['steady']['to_frames']}",
            r["steady"]["wall_per_100k_frames_s"],
            f"{100 * r['steady']['relabel_share']:.2f} %",
            f"{100 * r['steady']['recognizer_share']:.2f} %",
            f"{100 * r['whole_run']['relabel_share']:.2f} %",
            f"{100 * r['whole_run']['recognizer_share']:.2f} %",
        ]
        for r in results
    ]
    print(
        f"\n{args.task}, state, CPU preset; wall s / 100k frames extrapolated from the steady-state segment "
        f"(evaluations of {args.eval_episodes} episodes every {args.eval_freq} frames included)"
    )
    table = print_table(
        [
            "method",
            "segment (frames)",
            "wall s / 100k frames",
            "relabel",
            "recognizer",
            "relabel (run)",
            "recognizer (run)",
        ],
        rows,
    )
    payload = {
        "benchmark": "bench_cost",
        "task": args.task,
        "frames": args.frames,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
        "quick": args.quick,
        "note": "wall_per_100k_frames_s is extrapolated from the steady-state segment's rate; shares are of "
        "that segment's wall time (whole_run: of the whole run's)",
        "machine": machine_info(),
        "results": results,
        "table": table,
    }
    atomic_write_json(args.out, payload)
    print(args.out)
    return payload


if __name__ == "__main__":
    main()
