"""Where a TD3 gradient step of the CPU state preset spends its time, and which optimiser variants keep what
is learned bit for bit.

A 150k-frame state run spends about 75 % of its wall time in ``TD3.train``. This times SB3's own
``TD3.train`` on the CPU state preset's shapes (256-wide networks, batch 256, 3-step returns, obs 39,
action 4: door-unlock-v3), one thread, and splits one step into its parts with torch's profiler-free
timers: sampling, the target (no grad), critic forward + backward + Adam, actor forward + backward + Adam,
the two Polyak updates, SB3's way and LeanTD3's, step by step in turn. Then it runs the same steps with
Adam's ``foreach`` and ``fused`` implementations, and with :class:`~sb3_integration.td3_update.LeanTD3`
(no critic weight gradients in the actor step, multi-tensor Polyak updates), from the same start, the
variants in turn for ``--rounds`` rounds, and says whether the parameters stay bit-identical to SB3's TD3
with its default (for-loop) Adam.

Usage::

    python -m benchmarks.bench_learner [--steps 600] [--rounds 3] [--out benchmarks/results/bench_learner.json]

Prints a table and writes JSON (atomically). Timings are noisy on a shared machine: compare the ratios
of one run.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from ads_wrappers.atomic import atomic_write_json
from sb3_integration.td3_update import LeanTD3, no_grad_for, own_parameters, polyak_update_foreach

OBS, ACT = 39, 4


class _Shapes(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (OBS,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(OBS, np.float32), {}

    def step(self, action):
        return np.zeros(OBS, np.float32), 0.0, False, False, {}


def make_model(optimizer_kwargs: dict[str, Any] | None = None, transitions: int = 5000, algo: type[TD3] = TD3) -> TD3:
    """TD3 with the CPU state preset's shapes and a replay buffer filled with fixed random transitions."""
    policy_kwargs: dict[str, Any] = {"net_arch": [256, 256]}
    if optimizer_kwargs:
        policy_kwargs["optimizer_kwargs"] = optimizer_kwargs
    model = algo(
        "MlpPolicy",
        _Shapes(),
        batch_size=256,
        learning_rate=3e-4,
        policy_kwargs=policy_kwargs,
        n_steps=3,
        seed=0,
        policy_delay=1,
        target_policy_noise=0.1,
        target_noise_clip=0.3,
        buffer_size=transitions,
        learning_starts=0,
        device="cpu",
    )
    rng = np.random.default_rng(0)
    for i in range(transitions):
        obs, nxt = rng.standard_normal((2, 1, OBS)).astype(np.float32)
        act = rng.uniform(-1, 1, (1, ACT)).astype(np.float32)
        model.replay_buffer.add(obs, nxt, act, np.array([rng.standard_normal()]), np.array([i % 125 == 124]), [{}])
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _train(model: TD3, steps: int) -> float:
    th.manual_seed(1)
    np.random.seed(1)
    started = time.perf_counter()
    model.train(gradient_steps=steps, batch_size=256)
    return (time.perf_counter() - started) / steps


PARTS = ("sample", "target", "critic", "actor", "polyak")


def _step_parts(model: TD3, lean: bool, critic_only: list[th.nn.Parameter]) -> list[float]:
    """Seconds of each part of one TD3 update (as ``TD3.train`` does it, policy delay 1); ``lean``: the actor
    step with ``critic_only``'s weight gradients off and the multi-tensor Polyak update, as ``LeanTD3`` does."""
    polyak = polyak_update_foreach if lean else polyak_update
    t0 = time.perf_counter()
    data = model.replay_buffer.sample(256)
    t1 = time.perf_counter()
    with th.no_grad():
        noise = (th.randn_like(data.actions) * 0.1).clamp(-0.3, 0.3)
        next_actions = (model.actor_target(data.next_observations) + noise).clamp(-1, 1)
        next_q = th.min(th.cat(model.critic_target(data.next_observations, next_actions), 1), 1, keepdim=True)[0]
        target = data.rewards + (1 - data.dones) * data.discounts * next_q
    t2 = time.perf_counter()
    loss = sum(F.mse_loss(q, target) for q in model.critic(data.observations, data.actions))
    model.critic.optimizer.zero_grad()
    loss.backward()
    model.critic.optimizer.step()
    t3 = time.perf_counter()
    with no_grad_for(critic_only if lean else []):
        actor_loss = -model.critic.q1_forward(data.observations, model.actor(data.observations)).mean()
        model.actor.optimizer.zero_grad()
        actor_loss.backward()
    model.actor.optimizer.step()
    t4 = time.perf_counter()
    polyak(model.critic.parameters(), model.critic_target.parameters(), 0.005)
    polyak(model.actor.parameters(), model.actor_target.parameters(), 0.005)
    t5 = time.perf_counter()
    return [t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4]


def _parts(model: TD3, steps: int) -> dict[str, dict[str, float]]:
    """Median seconds per step of each part, SB3's way and LeanTD3's, alternating step by step on one model
    (so that a busy machine slows both alike)."""
    samples: dict[str, list[list[float]]] = {"SB3 TD3": [], "LeanTD3": []}
    critic_only = own_parameters(model.critic, model.actor)  # once, as LeanTD3.train does
    for i in range(steps):
        for name in ("SB3 TD3", "LeanTD3")[:: 1 if i % 2 else -1]:
            samples[name].append(_step_parts(model, name == "LeanTD3", critic_only))
    return {name: dict(zip(PARTS, np.median(np.array(s), axis=0).tolist(), strict=True)) for name, s in samples.items()}


def sbx_ms_per_step(steps: int) -> float | None:
    """SBX's (JAX) TD3 on the same shapes, XLA's multi-threaded Eigen off: milliseconds per gradient step
    after its compile, best of 3; ``None`` without ``sbx-rl``. Its ``steps`` steps run in one compiled loop
    (one call, one sample): the update's own cost. A run calls it once per agent step (``train_freq=1``),
    where sampling, conversion and dispatch come on top: ``benchmarks.bench_run_speed`` measures that."""
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")  # XLA's kernels on the calling thread
    try:
        from sbx import TD3 as SbxTD3
    except ImportError:
        return None
    model = SbxTD3(
        "MlpPolicy",
        _Shapes(),
        batch_size=256,
        learning_rate=3e-4,
        policy_kwargs={"net_arch": [256, 256]},
        seed=0,
        policy_delay=1,
        target_policy_noise=0.1,
        target_noise_clip=0.3,
        buffer_size=5000,
        learning_starts=0,
    )
    rng = np.random.default_rng(0)
    for i in range(5000):
        obs, nxt = rng.standard_normal((2, 1, OBS)).astype(np.float32)
        act = rng.uniform(-1, 1, (1, ACT)).astype(np.float32)
        model.replay_buffer.add(obs, nxt, act, np.array([rng.standard_normal()]), np.array([i % 125 == 124]), [{}])
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.train(gradient_steps=50, batch_size=256)  # compile
    times = []
    for _ in range(3):
        started = time.perf_counter()
        model.train(gradient_steps=steps, batch_size=256)
        times.append((time.perf_counter() - started) / steps)
    return 1e3 * min(times)


# (name, algorithm, Adam keywords); the first is the reference the others are compared with, bit for bit
VARIANTS: tuple[tuple[str, type[TD3], dict[str, Any] | None], ...] = (
    ("SB3 TD3, for-loop Adam (torch's CPU default)", TD3, None),
    ("SB3 TD3, foreach Adam", TD3, {"foreach": True}),
    ("SB3 TD3, fused Adam", TD3, {"fused": True}),
    ("LeanTD3, foreach Adam (the CPU state preset)", LeanTD3, {"foreach": True}),
)


def measure_variants(steps: int, rounds: int) -> dict[str, dict[str, Any]]:
    """Each variant's median milliseconds per step over ``rounds`` rounds (variants in turn, each from the same
    start) and whether its parameters after the steps equal the reference's bit for bit."""
    times: dict[str, list[float]] = {name: [] for name, _, _ in VARIANTS}
    params: dict[str, th.Tensor] = {}
    for _ in range(rounds):
        for name, algo, kwargs in VARIANTS:
            model = make_model(kwargs, algo=algo)
            _train(model, 20)  # warm-up (same for every variant, so they stay comparable)
            times[name].append(1e3 * _train(model, steps))
            params[name] = th.cat([p.detach().flatten() for p in model.policy.parameters()])
    reference = params[VARIANTS[0][0]]
    return {
        name: {
            "ms_per_step": float(np.median(times[name])),
            "ms_per_step_rounds": times[name],
            "bit_identical": bool(th.equal(params[name], reference)),
            "max_abs_diff": float((params[name] - reference).abs().max()),
        }
        for name, _, _ in VARIANTS
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the measurements; print the table; write the JSON."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_learner", description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=600, help="gradient steps per measurement")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_learner.json"))
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the variants in turn (median reported)")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    parts = _parts(make_model(), args.steps)
    variants = measure_variants(args.steps, args.rounds)
    base = variants[VARIANTS[0][0]]["ms_per_step"]
    print(f"TD3 gradient step, CPU state preset shapes, 1 thread, {args.steps} steps, median of {args.rounds} rounds")
    print("| part | SB3 TD3 ms / step (median) | share | LeanTD3 ms / step |\n|---|---|---|---|")
    step = sum(parts["SB3 TD3"].values())
    for key, value in parts["SB3 TD3"].items():
        print(f"| {key} | {1e3 * value:.2f} | {value / step:.0%} | {1e3 * parts['LeanTD3'][key]:.2f} |")
    lean_step = sum(parts["LeanTD3"].values())
    print(f"| whole step | {1e3 * step:.2f} | 100% | {1e3 * lean_step:.2f} ({step / lean_step:.2f}x) |")
    print("\n| update | ms / step | speed-up | parameters after the steps |\n|---|---|---|---|")
    for name, v in variants.items():
        same = "bit-identical" if v["bit_identical"] else f"differ (max {v['max_abs_diff']:.2g})"
        print(f"| {name} | {v['ms_per_step']:.2f} | {base / v['ms_per_step']:.2f}x | {same} |")
    sbx = sbx_ms_per_step(args.steps)
    if sbx is not None:
        label = f"SBX TD3 (JAX, its own Adam; {args.steps} steps in one compiled loop)"
        print(f"| {label} | {sbx:.2f} | {base / sbx:.2f}x | - |")
    result = {
        "steps": args.steps,
        "rounds": args.rounds,
        "parts_s_per_step": parts,
        "update_variants": variants,
        "sbx_ms_per_step": sbx,
        "torch": th.__version__,
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    atomic_write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
