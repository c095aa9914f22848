"""Frames per second of the whole pixel training loop, and where a frame's time goes.

Each configuration is a real ``examples.train`` pixel run (DrQ-v2 TD3, the CPU preset unless
``--preset paper``; 84 px frames stacked 3 deep) on door-unlock-v3 with 1 or 2 training envs (2:
one SubprocVecEnv worker each). Timers are patched onto the parts of a frame:

* ``render``: the agent's 84 px frame (and the 224 px cost view when the cost encoder needs it);
* ``encoder``: cost features of each finished episode (``ADSRewardWrapper._encode``);
* ``ot``: costs against the demos and the reward source (relabelling minus encoding);
* ``update``: the learner's gradient steps (``train()`` minus sampling);
* ``sampling``: the replay buffer's ``sample``;
* ``other``: the rest (physics, SB3's loop, the callback, inter-process messages).

Env-side parts run in the workers with 2 envs; the workers are started with ``spawn``, which
imports this module in each of them (as ``__mp_main__``) and so installs the same timers there
(forked workers would inherit them, but a fork of this process hangs in the renderer); they report
their totals through ``env_method``. Their shares there are worker seconds
divided by the loop's wall time, summed over workers (so shares can add up to more than 1: the
workers run in parallel). The run has no evaluations (``--eval-freq`` past the end). The first
half of the frames is collected with random actions (``--learning-starts``), the second half
trains.

``--updates fast reference`` runs each configuration with the DrQ learner's default (fast) update and with
``reference_update=True`` (the update as it was before it), alternating for ``--rounds`` rounds on the same
machine (fast, reference, reference, fast, ...), and reports the median frames per second of each and their
ratio.

Usage::

    python -m benchmarks.bench_pixels [--frames 2000] [--n-envs 1 2] [--cost-encoder identity]
        [--preset cpu] [--updates fast [reference]] [--rounds 1] [--out benchmarks/results/bench_pixels.json]
"""

from __future__ import annotations

import argparse
import functools
import os
import tempfile
import time
import warnings
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from stable_baselines3.common.base_class import BaseAlgorithm  # noqa: E402
from stable_baselines3.common.vec_env import SubprocVecEnv  # noqa: E402

import examples.run_setup as run_setup  # noqa: E402
import examples.train as train_module  # noqa: E402
from ads_wrappers.atomic import atomic_write_json  # noqa: E402
from ads_wrappers.envs.metaworld import MetaWorldWrapper  # noqa: E402
from ads_wrappers.frames import steps_to_frames  # noqa: E402
from ads_wrappers.wrapper import ADSRewardWrapper  # noqa: E402
from benchmarks.common import machine_info, print_table, recorded_settings  # noqa: E402
from examples.train import main as train_main  # noqa: E402
from sb3_integration.drq import DrQSAC, DrQTD3  # noqa: E402
from sb3_integration.frame_buffer import ADSFrameReplayBuffer  # noqa: E402

DEFAULT_OUT = Path("benchmarks/results/bench_pixels.json")
PARTS = ("render", "encoder", "ot", "update", "sampling")

_TOTALS: dict[str, float] = defaultdict(float)  # seconds per timer key, in this process


def _timed(key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            _TOTALS[key] += time.perf_counter() - start

    return wrapper


def _worker_totals(self: Any) -> dict[str, float]:
    return dict(_TOTALS)


def _worker_reset(self: Any) -> None:
    _TOTALS.clear()


def _timed_learn(learn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(learn)
    def wrapper(self: BaseAlgorithm, *args: Any, **kwargs: Any) -> Any:
        env = self.get_env()
        env.env_method("bench_reset")  # setup (demo encoding, buffer allocation) is not the loop
        _TOTALS.clear()
        start = time.perf_counter()
        try:
            return learn(self, *args, **kwargs)
        finally:
            _TOTALS["wall"] = time.perf_counter() - start
            workers = env.env_method("bench_totals")
            _TOTALS["workers"] = workers  # type: ignore[assignment]
            _TOTALS["num_timesteps"] = float(self.num_timesteps)

    return wrapper


def install_env_timers() -> None:
    """Patch the env-side timers onto the classes (in the main process and in every worker)."""
    MetaWorldWrapper._observe = _timed("render", MetaWorldWrapper._observe)
    MetaWorldWrapper.cost_view = _timed("render", MetaWorldWrapper.cost_view)
    MetaWorldWrapper.bench_totals = _worker_totals
    MetaWorldWrapper.bench_reset = _worker_reset
    ADSRewardWrapper._encode = _timed("encoder", ADSRewardWrapper._encode)
    ADSRewardWrapper.relabel = _timed("relabel", ADSRewardWrapper.relabel)


def install_timers() -> None:
    """Patch all timers onto the classes (main process); workers get the env-side ones on import."""
    install_env_timers()
    ADSFrameReplayBuffer.sample = _timed("sampling", ADSFrameReplayBuffer.sample)
    for cls in (DrQTD3, DrQSAC):
        cls.train = _timed("train", cls.train)
        cls.learn = _timed_learn(cls.learn)
    run_setup.SubprocVecEnv = functools.partial(SubprocVecEnv, start_method="spawn")


_HYPERPARAMS = train_module.hyperparams
UPDATES = ("fast", "reference")


def use_update(update: str) -> None:
    """Make the runs that follow build their DrQ learner with the ``update`` (``"fast"``, the default, or
    ``"reference"``: ``reference_update=True``)."""
    if update not in UPDATES:
        raise ValueError(f"update must be one of {UPDATES}, got {update!r}")

    def hyperparams(spec: Any, venv: Any) -> dict[str, Any]:
        params = _HYPERPARAMS(spec, venv)
        if spec.obs == "pixels":
            params["reference_update"] = update == "reference"
        return params

    train_module.hyperparams = hyperparams


def run_case(n_envs: int, frames: int, cost_encoder: str, preset: str, demo_dir: Path, seed: int) -> dict[str, Any]:
    """One timed training run; per-part seconds, shares of the wall time and frames per second.

    ``resnet50`` runs with randomly initialised weights written to a temporary file (the timing does
    not depend on the weights' values; ImageNet's cannot be downloaded here).
    """
    with tempfile.TemporaryDirectory(prefix="bench_pixels_") as logdir:
        weights: list[str] = []
        if cost_encoder == "resnet50":
            import torch

            from ads_wrappers.encoders import ResNet50Encoder

            path = Path(logdir) / "random_resnet50.pth"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                torch.save(ResNet50Encoder(weights=None).state_dict(), path)
            weights = ["--resnet-weights", str(path)]
        train_main(
            [
                "--task",
                "door-unlock-v3",
                "--method",
                "ot-ads",
                "--obs",
                "pixels",
                "--seed",
                str(seed),
                "--frames",
                str(frames),
                "--learning-starts",
                str(frames // 2),
                "--n-envs",
                str(n_envs),
                "--cost-encoder",
                cost_encoder,
                "--preset",
                preset,
                "--eval-freq",
                str(10 * frames),
                "--checkpoint-freq",
                "0",
                "--no-save-buffer",
                "--no-progress",
                "--logdir",
                logdir,
                "--demo-dir",
                str(demo_dir),
                "--fast-render",
                *weights,
            ]
        )
    wall = _TOTALS["wall"]
    steps = _TOTALS["num_timesteps"]
    workers: list[dict[str, float]] = _TOTALS["workers"]  # type: ignore[assignment]
    seconds = {
        "render": sum(w.get("render", 0.0) for w in workers),
        "encoder": sum(w.get("encoder", 0.0) for w in workers),
        "ot": sum(w.get("relabel", 0.0) - w.get("encoder", 0.0) for w in workers),
        "update": _TOTALS["train"] - _TOTALS["sampling"],
        "sampling": _TOTALS["sampling"],
    }
    frames_done = steps_to_frames(steps, 2)  # action repeat 2
    in_loop = sum(seconds.values()) if n_envs == 1 else seconds["update"] + seconds["sampling"]
    return {
        "n_envs": n_envs,
        "cost_encoder": cost_encoder,
        "frames": frames_done,
        "wall_s": wall,
        "frames_per_s": frames_done / wall,
        "ms_per_frame": {k: 1000.0 * v / frames_done for k, v in seconds.items()},
        "share": {k: v / wall for k, v in seconds.items()},
        "other_share": max(0.0, 1.0 - in_loop / wall),
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_pixels", description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=2000, help="frames per run (half random, half training)")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 2])
    parser.add_argument(
        "--cost-encoder",
        choices=("identity", "resnet50"),
        default="identity",
        help="identity needs no weights; resnet50 runs with random weights (same cost as ImageNet's)",
    )
    parser.add_argument("--preset", choices=("cpu", "paper"), default="cpu")
    parser.add_argument("--demo-dir", type=Path, default=Path("demos"), help="pixel demos (recorded if missing)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--updates",
        nargs="+",
        choices=UPDATES,
        default=["fast"],
        help="the DrQ updates to run, in turn (fast: the default; reference: reference_update=True)",
    )
    parser.add_argument("--rounds", type=int, default=1, help="rounds of all configurations (order flipped each round)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    return parser


def run_rounds(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Every (envs, update) configuration once per round; the order is reversed every other round."""
    cases = [(n, update) for n in args.n_envs for update in args.updates]
    results = []
    for i in range(args.rounds):
        for n_envs, update in cases if i % 2 == 0 else cases[::-1]:
            use_update(update)
            result = run_case(n_envs, args.frames, args.cost_encoder, args.preset, args.demo_dir, args.seed)
            results.append({"update": update, "round": i, **result})
    return results


def summary(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Median frames per second of each (envs, update) over the rounds, and the fast update's speed-up."""
    rows = []
    for n_envs in sorted({r["n_envs"] for r in results}):
        medians = {
            update: float(
                np.median([r["frames_per_s"] for r in results if r["n_envs"] == n_envs and r["update"] == update])
            )
            for update in UPDATES
            if any(r["n_envs"] == n_envs and r["update"] == update for r in results)
        }
        ratio = medians["fast"] / medians["reference"] if len(medians) == 2 else None
        rows.append({"n_envs": n_envs, "median_frames_per_s": medians, "fast_over_reference": ratio})
    return rows


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = build_parser().parse_args(argv)
    install_timers()
    results = run_rounds(args)
    headers = ["envs", "update", "round", "frames/s", *(f"{p} ms/frame" for p in PARTS)]
    headers += [*(f"{p} share" for p in PARTS), "other share"]
    rows = [
        [r["n_envs"], r["update"], r["round"], r["frames_per_s"], *(r["ms_per_frame"][p] for p in PARTS)]
        + [*(r["share"][p] for p in PARTS), r["other_share"]]
        for r in results
    ]
    table = print_table(headers, rows)
    medians = summary(results)
    for row in medians:
        ratio = row["fast_over_reference"]
        extra = f", fast / reference {ratio:.2f}x" if ratio is not None else ""
        print(f"{row['n_envs']} env(s): median frames/s {row['median_frames_per_s']}{extra}")
    payload = {
        "machine": machine_info(),
        "settings": recorded_settings(args),
        "results": results,
        "summary": medians,
        "table": table,
    }
    atomic_write_json(args.out, payload)
    print(f"wrote {args.out}")
    return payload


if __name__ == "__mp_main__":  # a spawned SubprocVecEnv worker importing this script
    install_env_timers()

if __name__ == "__main__":
    main()
