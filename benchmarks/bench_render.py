"""Frames per second of Meta-World pixel environments: default vs fast rendering.

Each configuration steps an environment (agent frames ``img_size`` px, optionally also the
224 px cost view every step) with random actions and reports agent steps per second; a state-only
environment gives the simulation-only ceiling. One agent step is ``action_repeat`` (2) simulator
steps plus one render per view.

Usage::

    python -m benchmarks.bench_render [--task basketball-v3] [--steps 100] [--rounds 3]
        [--out benchmarks/results/bench_render.json]

The configurations are timed in interleaved rounds (each round runs every configuration once), so
that load from other processes biases no configuration; the best round (the least disturbed) is
reported, the median is kept in the JSON too.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ads_wrappers.atomic import atomic_write_json
from ads_wrappers.envs.metaworld import MetaWorldWrapper, make_metaworld_env, metaworld_cost_view

DEFAULT_OUT = Path("benchmarks/results/bench_render.json")


@dataclass
class Case:
    """One benchmark configuration.

    :param name: label in the table
    :param obs_type: ``"state"`` or ``"pixels"``
    :param fast_render: shadows, reflections and multisampling off
    :param cost_view: also render the 224 px cost view every step
    """

    name: str
    obs_type: str
    fast_render: bool
    cost_view: bool


CASES: tuple[Case, ...] = (
    Case("state (no rendering)", "state", False, False),
    Case("pixels default", "pixels", False, False),
    Case("pixels fast", "pixels", True, False),
    Case("pixels default + cost view", "pixels", False, True),
    Case("pixels fast + cost view", "pixels", True, True),
)


def make_env(case: Case, task: str, img_size: int, seed: int = 0) -> MetaWorldWrapper:
    """Environment of one configuration.

    :param case: the configuration
    :param task: Meta-World task
    :param img_size: side of the agent frames
    :param seed: environment seed
    :return: the environment
    """
    return make_metaworld_env(task, case.obs_type, seed=seed, img_size=img_size, fast_render=case.fast_render)


def time_steps(env: MetaWorldWrapper, case: Case, steps: int, rng: np.random.Generator) -> float:
    """Seconds taken by ``steps`` agent steps (episodes are reset as needed; resets are timed too).

    :param env: environment of ``case``
    :param case: the configuration
    :param steps: agent steps
    :param rng: generator of the random actions
    :return: elapsed wall-clock seconds
    """
    start = time.perf_counter()
    _run_steps(env, rng, steps, case.cost_view)
    return time.perf_counter() - start


def run_benchmark(task: str, steps: int, rounds: int, img_size: int, warmup: int = 5) -> list[dict]:
    """Time every configuration in interleaved rounds.

    :param task: Meta-World task
    :param steps: timed agent steps per configuration and round
    :param rounds: number of rounds
    :param img_size: side of the agent frames
    :param warmup: untimed steps per configuration first (context creation, caches)
    :return: one row per configuration: its fields, ``steps``, ``rounds``, ``seconds`` (per round),
        ``steps_per_s`` (best round), ``steps_per_s_median``
    """
    envs = [make_env(case, task, img_size) for case in CASES]
    rngs = [np.random.default_rng(i) for i in range(len(CASES))]
    for env, case, rng in zip(envs, CASES, rngs):
        _run_steps(env, rng, warmup, case.cost_view)
    seconds: list[list[float]] = [[] for _ in CASES]
    for _ in range(rounds):
        for i, (env, case, rng) in enumerate(zip(envs, CASES, rngs)):
            seconds[i].append(time_steps(env, case, steps, rng))
    for env in envs:
        env.close()
    return [
        {
            **asdict(case),
            "steps": steps,
            "rounds": rounds,
            "seconds": secs,
            "steps_per_s": float(max(steps / s for s in secs)),
            "steps_per_s_median": float(np.median([steps / s for s in secs])),
        }
        for case, secs in zip(CASES, seconds)
    ]


def _run_steps(env: MetaWorldWrapper, rng: np.random.Generator, steps: int, cost_view: bool) -> None:
    """Step ``env`` with uniform random actions, resetting at episode ends."""
    env.reset()
    if cost_view:
        metaworld_cost_view(env)
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, size=4).astype(np.float32)
        _, _, terminated, truncated, _ = env.step(action)
        if cost_view:
            metaworld_cost_view(env)
        if terminated or truncated:
            env.reset()


def format_table(rows: list[dict]) -> str:
    """Plain-text table of the results.

    :param rows: output of :func:`run_benchmark`
    :return: the table
    """
    base = next((r["steps_per_s"] for r in rows if r["name"] == "pixels default"), None)
    lines = [f"{'configuration':32s} {'steps/s':>9s} {'ms/step':>9s} {'vs default':>11s} {'median/s':>9s}"]
    for row in rows:
        ratio = f"{row['steps_per_s'] / base:10.2f}x" if base else ""
        rate = row["steps_per_s"]
        median = row["steps_per_s_median"]
        lines.append(f"{row['name']:32s} {rate:9.1f} {1000 / rate:9.2f} {ratio:>11s} {median:9.1f}")
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="basketball-v3")
    parser.add_argument("--steps", type=int, default=100, help="timed agent steps per configuration")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best reported)")
    parser.add_argument("--img-size", type=int, default=84)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    load_before = os.getloadavg()[0]
    rows = run_benchmark(args.task, args.steps, args.rounds, args.img_size)
    print(format_table(rows))
    payload = {
        "benchmark": "bench_render",
        "task": args.task,
        "img_size": args.img_size,
        "cost_view_size": 224,
        "action_repeat": 2,
        "steps": args.steps,
        "rounds": args.rounds,
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "results": rows,
    }
    out = atomic_write_json(args.out, payload)
    print(f"wrote {out}")
    return payload


if __name__ == "__main__":
    main()
