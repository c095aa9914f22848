"""Wall time per 100k frames of whole training runs, per method and learner, measured side by side.

Each variant is a ``METHOD`` with a learner: ``torch`` is what ``examples.train --task TASK --obs state
--method METHOD`` builds (the default ``--preset cpu``: SB3's TD3); ``jax`` is SBX's TD3 with the same
keywords (optax's Adam without torch's ``foreach`` switch). Every variant runs as a run does:
``ADSRewardWrapper`` relabelling, ``ADSReplayBuffer`` (3-step returns, whose discounts SBX reads too),
``ADSCallback`` with the method's schedule, GAIfO's discriminator where the method has one, and an
evaluation of ``--eval-episodes`` episodes every ``--steps`` agent steps (``examples.train``'s default:
every 10k frames), with one torch thread (SBX: XLA's multi-threaded Eigen off). Each variant is warmed up
past ``learning_starts`` (SBX past its compile); then the variants are timed in turn, round after round, one
chunk of ``--steps`` agent steps each, so that drifting machine load hits all alike. The table gives seconds
per 100k frames (wall and this process's CPU time, mean over rounds) and each variant's time relative to the
first.

SBX's TD3 is not SB3's update for update: its actor maximises the minimum of the two critics (SB3's the
first critic) and it moves the target networks before the actor step (SB3 after it). ``jax`` needs
``sbx-rl`` (the ``jax`` extra); Meta-World is needed for every variant.

Usage::

    python -m benchmarks.bench_run_speed [--task door-unlock-v3] [--methods ot ot-ads gaifo gaifo-ads]
        [--jax-methods ot-ads] [--rounds 3] [--steps 5000] [--quick] [--out benchmarks/results/bench_run_speed.json]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ads_wrappers.atomic import atomic_write_json
from ads_wrappers.frames import steps_to_frames
from benchmarks.common import machine_info, print_table, recorded_settings

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_run_speed.json"
XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false"  # XLA's CPU kernels on the calling thread


def sbx_params(params: dict[str, Any]) -> dict[str, Any]:
    """The torch learner's keywords as SBX's TD3 takes them: optax's Adam has no ``foreach`` (a torch speed
    switch that leaves the numbers as they are)."""
    policy_kwargs = {k: v for k, v in params.get("policy_kwargs", {}).items() if k != "optimizer_kwargs"}
    return {**params, "policy_kwargs": policy_kwargs}


def build(method: str, backend: str, args: argparse.Namespace, demo_dir: Path) -> tuple[Any, Any, int]:
    """``(model, callback, frames per agent step)`` as ``examples.train`` builds them (SBX's TD3 for ``jax``)."""
    from examples.run_demos import load_demos
    from examples.run_setup import algo, hyperparams, learner_reward, make_encoder, make_envs, method_params
    from examples.run_spec import resolve_args
    from examples.train import build_parser
    from sb3_integration import ADSCallback

    argv = [
        "--task",
        args.task,
        "--obs",
        "state",
        "--method",
        method,
        "--num-demos",
        "10",
        "--demo-dir",
        str(demo_dir),
        "--no-progress",
        "--seed",
        str(args.seed),
    ]
    spec = resolve_args(build_parser().parse_args(argv))
    demos, demo_path = load_demos(spec)
    venv, eval_env = make_envs(spec, demos, demo_path, make_encoder(spec, "cpu"), "cpu", 0)
    algo_class, policy = algo(spec)
    params = method_params(spec.method_spec, hyperparams(spec, venv))
    extra_reward = learner_reward(spec.method_spec, demos, params)
    if backend == "jax":
        os.environ.setdefault("XLA_FLAGS", XLA_ONE_THREAD)  # before JAX starts its CPU backend
        from sbx import TD3 as SbxTD3

        algo_class, params = SbxTD3, sbx_params(params)
    model = algo_class(policy, venv, seed=spec.seed, device="cpu", verbose=0, **params)
    callback = ADSCallback(
        eval_env=eval_env,
        eval_freq=args.steps,
        n_eval_episodes=args.eval_episodes,
        frames_per_step=spec.action_repeat,
        learner_reward=extra_reward,
        **spec.method_spec.callback_kwargs(),
    )
    return model, callback, spec.action_repeat


def timed_chunk(model: Any, callback: Any, steps: int) -> tuple[float, float]:
    """Wall and CPU seconds of ``steps`` more agent steps of training."""
    wall, cpu = time.perf_counter(), time.process_time()
    model.learn(steps, callback=callback, reset_num_timesteps=False)
    return time.perf_counter() - wall, time.process_time() - cpu


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="door-unlock-v3", help="a Meta-World v3 task")
    parser.add_argument("--methods", nargs="+", default=["ot", "ot-ads", "gaifo", "gaifo-ads"], help="torch learner")
    parser.add_argument("--jax-methods", nargs="*", default=["ot-ads"], help="these with SBX's TD3 too")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of one chunk per variant")
    parser.add_argument("--steps", type=int, default=5000, help="agent steps per chunk (one evaluation each)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="1 round of 300 steps, 2 evaluation episodes")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    return parser


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = build_parser().parse_args(argv)
    if args.quick:
        args.rounds, args.steps, args.eval_episodes = 1, 300, 2
    import torch

    torch.set_num_threads(1)
    variants = [(m, "torch") for m in args.methods] + [(m, "jax") for m in args.jax_methods]
    names = [f"{m} ({b})" for m, b in variants]
    models = {}
    with tempfile.TemporaryDirectory() as demo_dir:
        for name, (method, backend) in zip(names, variants, strict=True):
            model, callback, frames_per_step = build(method, backend, args, Path(demo_dir))
            model.learn(model.learning_starts + 200, callback=callback)  # past learning_starts and the compile
            models[name] = (model, callback)
    seconds: dict[str, dict[str, list[float]]] = {n: {"wall": [], "cpu": []} for n in names}
    for r in range(args.rounds):
        for name in names:
            wall, cpu = timed_chunk(*models[name], args.steps)
            seconds[name]["wall"].append(wall)
            seconds[name]["cpu"].append(cpu)
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{n} {seconds[n]['wall'][-1]:.1f} s" for n in names))
    frames = steps_to_frames(args.steps, frames_per_step)
    per_100k = {n: {c: float(np.mean(v)) / frames * 1e5 for c, v in seconds[n].items()} for n in names}
    first = names[0]
    print(f"\n{args.task}, state, default preset, {args.rounds} x {args.steps} agent steps per variant\n")
    rows = [[n, per_100k[n]["wall"], per_100k[n]["cpu"], per_100k[n]["cpu"] / per_100k[first]["cpu"]] for n in names]
    print_table(["method (learner)", "wall s / 100k frames", "CPU s / 100k frames", f"CPU vs {first}"], rows)
    result = {
        "settings": recorded_settings(args),
        "seconds_per_chunk": seconds,
        "seconds_per_100k_frames": per_100k,
        "machine": machine_info(),
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    atomic_write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
