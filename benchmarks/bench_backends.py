"""Wall time per 100k frames of a training run: SB3's TD3 (torch) against SBX's TD3 (JAX), side by side.

The torch model is what ``examples.train --task TASK --obs state --method METHOD`` builds (the default
``--preset cpu``); the JAX model is SBX's ``TD3`` with the same keywords (optax's Adam without torch's
``foreach`` switch). Both learn through ``ADSRewardWrapper`` (OT relabelling), ``ADSReplayBuffer``
(3-step returns, whose discounts SBX reads) and ``ADSCallback`` (the paper rule: k from every training
episode, so no evaluation episodes enter the clock), with one torch or XLA thread each. Each is warmed
up past ``learning_starts`` (and SBX past its compile); then both are timed in alternating chunks
``A B A B ...`` of ``--steps`` agent steps, so that drifting machine load hits both alike. The table gives
seconds per 100k frames (wall and this process's CPU time, mean over chunks) and the speed-up of SBX.
Needs ``sbx-rl`` (the ``jax`` extra) and Meta-World.

SBX's TD3 is not SB3's update for update: its actor maximises the minimum of the two critics (SB3's
the first critic) and it moves the target networks before the actor step (SB3 after it).

Usage::

    python -m benchmarks.bench_backends [--task door-unlock-v3] [--method ot-ads] [--rounds 4]
        [--steps 1000] [--quick] [--out benchmarks/results/bench_backends.json]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import machine_info, print_table, recorded_settings, write_json_atomic

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_backends.json"
BACKENDS = ("torch", "jax")
XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def sbx_params(params: dict[str, Any]) -> dict[str, Any]:
    """The torch learner's keywords as SBX's TD3 takes them: optax's Adam has no ``foreach`` (a torch speed
    switch that leaves the numbers as they are)."""
    policy_kwargs = {k: v for k, v in params.get("policy_kwargs", {}).items() if k != "optimizer_kwargs"}
    return {**params, "policy_kwargs": policy_kwargs}


def build(backend: str, args: argparse.Namespace, demo_dir: Path) -> tuple[Any, Any, int]:
    """``(model, callback, frames per agent step)``: ``examples.train``'s model, or SBX's TD3 with its settings."""
    from examples.run_demos import load_demos
    from examples.run_setup import algo, hyperparams, make_encoder, make_envs, method_params
    from examples.run_spec import resolve_args
    from examples.train import build_parser
    from sb3_integration import ADSCallback

    argv = ["--task", args.task, "--obs", "state", "--method", args.method, "--num-demos", "10",
            "--demo-dir", str(demo_dir), "--no-progress", "--seed", str(args.seed)]  # fmt: skip
    spec = resolve_args(build_parser().parse_args(argv))
    demos, demo_path = load_demos(spec)
    venv, eval_env = make_envs(spec, demos, demo_path, make_encoder(spec, "cpu"), "cpu", 0)
    eval_env.close()
    algo_class, policy = algo(spec)
    params = method_params(spec.method_spec, hyperparams(spec, venv))
    if backend == "jax":
        os.environ.setdefault("XLA_FLAGS", XLA_ONE_THREAD)  # before JAX starts its CPU backend
        from sbx import TD3 as SbxTD3

        algo_class, params = SbxTD3, sbx_params(params)
    model = algo_class(policy, venv, seed=spec.seed, device="cpu", verbose=0, **params)
    return model, ADSCallback(recognizer_kwargs={"rule": "paper"}), spec.action_repeat


def timed_chunk(model: Any, callback: Any, steps: int) -> tuple[float, float]:
    """Wall and CPU seconds of ``steps`` more agent steps of training."""
    wall, cpu = time.perf_counter(), time.process_time()
    model.learn(steps, callback=callback, reset_num_timesteps=False)
    return time.perf_counter() - wall, time.process_time() - cpu


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="door-unlock-v3", help="a Meta-World v3 task")
    parser.add_argument("--method", default="ot-ads", help="an examples.train method")
    parser.add_argument("--rounds", type=int, default=4, help="alternating A/B rounds")
    parser.add_argument("--steps", type=int, default=1000, help="agent steps per timed chunk")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="2 rounds of 300 steps")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if args.quick:
        args.rounds, args.steps = 2, 300
    import torch

    torch.set_num_threads(1)
    models = {}
    with tempfile.TemporaryDirectory() as demo_dir:
        for backend in BACKENDS:
            model, callback, frames_per_step = build(backend, args, Path(demo_dir))
            model.learn(model.learning_starts + 200, callback=callback)  # past learning_starts and the compile
            models[backend] = (model, callback)
    seconds: dict[str, dict[str, list[float]]] = {b: {"wall": [], "cpu": []} for b in BACKENDS}
    for r in range(args.rounds):
        for backend in BACKENDS:
            wall, cpu = timed_chunk(*models[backend], args.steps)
            seconds[backend]["wall"].append(wall)
            seconds[backend]["cpu"].append(cpu)
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{b} {seconds[b]['wall'][-1]:.1f} s" for b in BACKENDS))
    per_100k = {
        b: {clock: float(np.mean(v)) / (args.steps * frames_per_step) * 1e5 for clock, v in seconds[b].items()}
        for b in BACKENDS
    }
    speedup = {clock: per_100k["torch"][clock] / per_100k["jax"][clock] for clock in ("wall", "cpu")}
    print(f"\n{args.task} {args.method}, state, default preset, {args.rounds} x {args.steps} agent steps each\n")
    rows = [[b, per_100k[b]["wall"], per_100k[b]["cpu"]] for b in BACKENDS]
    rows.append(["speed-up (torch / jax)", speedup["wall"], speedup["cpu"]])
    print_table(["learner", "wall s / 100k frames", "CPU s / 100k frames"], rows)
    result = {
        "settings": recorded_settings(args),
        "seconds_per_chunk": seconds,
        "seconds_per_100k_frames": per_100k,
        "speedup_torch_over_jax": speedup,
        "machine": machine_info(),
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    write_json_atomic(args.out, result)
    return result


if __name__ == "__main__":
    main()
