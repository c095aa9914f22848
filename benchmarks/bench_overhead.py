"""Training speed of TD3 with the ADS stack vs plain SB3 TD3 on the same state-based env.

* ``plain``: ``TD3`` on the env's own reward with SB3's built-in 3-step returns (``n_steps=3``);
* ``ads``: the same ``TD3`` on ``ADSRewardWrapper(env, demos)`` with ``ADSReplayBuffer``
  (3-step) and ``ADSCallback`` (episodes mode: OT relabelling and a recognizer update after every
  episode, live gamma, ``ads/*`` logging).

Same seed, same networks (256 x 256), same batch, same exploration noise. Both models are built
and warmed up first (past ``learning_starts``), then timed in alternating chunks ``A B A B ...`` of
``--steps`` env steps with ``learn(..., reset_num_timesteps=False)``, so that drifting machine load
hits both alike. The table gives env steps per second of this process's CPU time (the primary
figure: insensitive to other processes on a shared machine) and of wall time (mean and standard
deviation over rounds), the ratio ads / plain and the overhead ``1 - ratio``. A second table
times one ``sample(batch)`` of a full 150k buffer (SB3's ``NStepReplayBuffer`` vs
``ADSReplayBuffer`` with one running episode pending).

``--env door-unlock-v3`` (any Meta-World v3 task: 39-dim state, action repeat 2, 63 agent steps per
episode, 10 scripted-expert demos) needs the ``metaworld`` extra; ``--env pointmass`` (the 2-D
reach of ``ads_wrappers/envs/pointmass.py``, 25 steps per episode, 4 demos) needs nothing. Torch runs
with ``--threads`` intra-op threads (default 1: small networks gain nothing from more, and more
threads collapse under CPU oversubscription).

Usage::

    python -m benchmarks.bench_overhead [--env door-unlock-v3|pointmass] [--rounds 8] [--steps 500]
        [--quick] [--out benchmarks/results/bench_overhead.json]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv

from ads_wrappers import ADSRewardWrapper
from ads_wrappers.atomic import atomic_write_json
from benchmarks.common import best_time, machine_info, print_table, recorded_settings
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_overhead.json"


def _has_metaworld() -> bool:
    try:
        import ads_wrappers.envs.metaworld  # noqa: F401
    except ImportError:
        return False
    return True


def make_env_and_demos(name: str, seed: int, n_demos: int) -> tuple[Callable[[], gym.Env], list[np.ndarray]]:
    """A factory of the base env (no ADS wrapper) and expert demos (observation sequences)."""
    if name == "pointmass":
        from ads_wrappers.envs.pointmass import PointMass, expert_demos

        return PointMass, expert_demos(min(n_demos, 4))
    from ads_wrappers.demos import DemoSet
    from ads_wrappers.envs.metaworld import make_metaworld_env
    from ads_wrappers.envs.metaworld_tasks import expert_policy

    def env_fn() -> gym.Env:
        return make_metaworld_env(name, "state", seed=seed, render_cost_view=False)

    env = env_fn()
    try:
        demos = DemoSet.from_policy(
            env, expert_policy(name), n_demos, policy_obs_key="state", seed=10_000, progress=False
        )
    finally:
        env.close()
    return env_fn, list(demos.observations)


def build(variant: str, env_fn, demos, args) -> tuple[TD3, ADSCallback | None]:
    probe = env_fn()
    n_act = probe.action_space.shape[0]
    probe.close()
    common: dict[str, Any] = dict(
        learning_starts=args.learning_starts,
        batch_size=args.batch_size,
        buffer_size=args.buffer_size,
        learning_rate=1e-4,
        action_noise=NormalActionNoise(np.zeros(n_act), 0.4 * np.ones(n_act)),
        policy_kwargs=dict(net_arch=[256, 256]),
        seed=args.seed,
        device="cpu",
    )
    if variant == "plain":
        venv = DummyVecEnv([env_fn])
        return TD3("MlpPolicy", venv, n_steps=3, **common), None
    venv = DummyVecEnv([lambda: ADSRewardWrapper(env_fn(), demos)])
    model = TD3("MlpPolicy", venv, replay_buffer_class=ADSReplayBuffer, replay_buffer_kwargs=dict(n_steps=3), **common)
    return model, ADSCallback(recognizer_kwargs={"rule": "paper"})  # k from every training episode


def steps_per_second(model: TD3, callback, steps: int) -> tuple[float, float]:
    """Env steps per second of process CPU time and of wall time over ``steps`` training steps."""
    cpu, wall = time.process_time(), time.perf_counter()
    model.learn(steps, callback=callback, reset_num_timesteps=False)
    return steps / (time.process_time() - cpu), steps / (time.perf_counter() - wall)


def sample_micro(obs_dim: int, act_dim: int, size: int, batch: int, repeats: int) -> list[list[Any]]:
    """Time one ``sample(batch)`` of a full buffer, SB3's n-step buffer vs ADSReplayBuffer."""
    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = gym.spaces.Box(-1, 1, (act_dim,), np.float32)
    horizon = 63
    rows = []
    for name, cls in [("NStepReplayBuffer", NStepReplayBuffer), ("ADSReplayBuffer", ADSReplayBuffer)]:
        buf = cls(size, obs_space, act_space, device="cpu", n_steps=3, gamma=0.99)
        rng = np.random.default_rng(0)
        obs = rng.standard_normal((size, 1, obs_dim)).astype(np.float32)
        buf.observations[:] = obs
        buf.next_observations[:] = obs
        t = np.arange(size) % horizon
        buf.dones[:, 0] = t == horizon - 1
        buf.timeouts[:, 0] = t == horizon - 1
        buf.rewards[:, 0] = rng.random(size).astype(np.float32)
        buf.full, buf.pos = True, 0
        if isinstance(buf, ADSReplayBuffer):
            last_done = np.flatnonzero(t == horizon - 1)[-1]
            buf.ready[: last_done + 1, 0] = True  # the last partial episode is pending
            buf.n_ready = int(buf.ready.sum())
            buf.reward_scale = 1.0
        np.random.seed(0)
        sec, _ = best_time(lambda b=buf: b.sample(batch), repeats)
        rows.append([name, size, batch, sec * 1e6])
    return rows


class _Clock:
    """Accumulates the process CPU time spent in wrapped callables."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def wrap(self, name: str, fn: Callable) -> Callable:
        self.seconds.setdefault(name, 0.0)

        def timed(*args, **kwargs):
            start = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.process_time() - start

        return timed


def component_costs(models: dict[str, tuple[TD3, Any]], steps: int) -> dict[str, Any]:
    """CPU microseconds per env step spent in each ADS component, and in the matching plain parts.

    Instrumented copies of the timed loop (instance attributes only, removed afterwards): the
    overhead estimate is ``wrapper extra + callback + (ADS add - plain add) + (ADS sample - plain
    sample)`` over the plain run's CPU time per step -- a low-noise figure next to the A/B table.
    """
    out: dict[str, Any] = {}
    for variant, (model, cb) in models.items():
        clock, buf = _Clock(), model.replay_buffer
        patched = [(buf, "add", "buffer.add"), (buf, "sample", "buffer.sample")]
        if variant == "ads":
            wrapper = model.get_env().envs[0]
            patched += [(wrapper, "step", "wrapper.step"), (wrapper.env, "step", "inner env.step")]
            patched += [(cb, hook, "callback") for hook in ("on_step", "on_rollout_start", "on_rollout_end")]
        for obj, attr, name in patched:
            setattr(obj, attr, clock.wrap(name, getattr(obj, attr)))
        start = time.process_time()
        model.learn(steps, callback=cb, reset_num_timesteps=False)
        total = time.process_time() - start
        for obj, attr, _ in patched:
            delattr(obj, attr)
        per_step = {k: 1e6 * v / steps for k, v in clock.seconds.items()}
        per_step["total"] = 1e6 * total / steps
        out[variant] = per_step
    plain, ads = out["plain"], out["ads"]
    extra = {
        "wrapper (OT relabel, frame buffer)": ads["wrapper.step"] - ads["inner env.step"],
        "callback (recognizer, gamma, logging)": ads["callback"],
        "buffer.add (vs SB3 add)": ads["buffer.add"] - plain["buffer.add"],
        "buffer.sample (vs SB3 n-step sample)": ads["buffer.sample"] - plain["buffer.sample"],
    }
    out["extra_us_per_step"] = extra
    out["estimated_overhead_pct"] = 100.0 * sum(extra.values()) / plain["total"]
    return out


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    default_env = "door-unlock-v3" if _has_metaworld() else "pointmass"
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default=default_env, help=f"Meta-World v3 task or 'pointmass' (default {default_env})")
    parser.add_argument("--rounds", type=int, default=8, help="alternating A/B rounds")
    parser.add_argument("--steps", type=int, default=500, help="env steps per timed chunk")
    parser.add_argument("--warmup", type=int, default=1000, help="untimed env steps before the rounds")
    parser.add_argument("--learning-starts", type=int, default=500)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--buffer-size", type=int, default=150_000)
    parser.add_argument("--n-demos", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--quick", action="store_true", help="2 rounds of 300 steps, 400 warm-up steps")
    parser.add_argument("--no-micro", action="store_true", help="skip the sample() micro-benchmark")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if args.quick:
        args.rounds, args.steps, args.warmup, args.learning_starts = 2, 300, 400, 200
    return args


def alternating_rounds(models: dict[str, tuple[TD3, Any]], rounds: int, steps: int) -> dict[str, dict[str, list]]:
    """Steps per CPU and wall second of each variant, timed in alternating chunks ``A B A B ...``."""
    speeds: dict[str, dict[str, list[float]]] = {v: {"cpu": [], "wall": []} for v in models}
    for r in range(rounds):
        for variant, (model, cb) in models.items():
            cpu, wall = steps_per_second(model, cb, steps)
            speeds[variant]["cpu"].append(cpu)
            speeds[variant]["wall"].append(wall)
        print(
            f"round {r + 1}/{rounds}: steps/CPU-s plain {speeds['plain']['cpu'][-1]:.1f} "
            f"ads {speeds['ads']['cpu'][-1]:.1f} | steps/wall-s plain {speeds['plain']['wall'][-1]:.1f} "
            f"ads {speeds['ads']['wall'][-1]:.1f}"
        )
    return speeds


def speed_stats(speeds: dict[str, dict[str, list[float]]]) -> dict[str, dict[str, Any]]:
    """Per clock: mean and std steps/s per variant, the ratio ads / plain, overhead and paired ratios."""
    stats: dict[str, dict[str, Any]] = {}
    for clock in ("cpu", "wall"):
        mean = {v: float(np.mean(speeds[v][clock])) for v in speeds}
        paired = [a / p for a, p in zip(speeds["ads"][clock], speeds["plain"][clock], strict=True)]
        stats[clock] = {
            "mean_steps_per_s": mean,
            "std_steps_per_s": {v: float(np.std(speeds[v][clock])) for v in speeds},
            "ratio_ads_over_plain": mean["ads"] / mean["plain"],
            "overhead_pct": 100.0 * (1.0 - mean["ads"] / mean["plain"]),
            "paired_ratios": paired,
            "median_paired_ratio": float(np.median(paired)),
        }
    return stats


def print_speeds(stats: dict[str, dict[str, Any]]) -> str:
    """The A/B table and the paired ratios; returns the table."""
    rows = []
    for clock, label in (("cpu", "CPU"), ("wall", "wall")):
        st = stats[clock]
        mean, std = st["mean_steps_per_s"], st["std_steps_per_s"]
        rows.append([f"plain TD3 (n_steps=3), {label}", mean["plain"], std["plain"], 1.0, 0.0])
        rows.append(
            [
                f"TD3 + ADS wrapper/buffer/callback, {label}",
                mean["ads"],
                std["ads"],
                st["ratio_ads_over_plain"],
                st["overhead_pct"],
            ]
        )
    table = print_table(["variant, clock", "steps/s (mean)", "std", "ratio vs plain", "overhead %"], rows)
    for clock in ("cpu", "wall"):
        paired = stats[clock]["paired_ratios"]
        print(f"paired {clock} ratios: {', '.join(f'{x:.3f}' for x in paired)} (median {np.median(paired):.3f})")
    print("CPU time (this process only) is the primary figure: wall time also counts other processes' load.")
    return table


def print_components(components: dict[str, Any]) -> None:
    plain_us, ads_us = components["plain"]["total"], components["ads"]["total"]
    rows = [[name, us, 100.0 * us / plain_us] for name, us in components["extra_us_per_step"].items()]
    rows.append(["sum (estimated overhead)", sum(r[1] for r in rows), components["estimated_overhead_pct"]])
    print(f"CPU time per env step (instrumented): plain {plain_us:.0f} us, ads {ads_us:.0f} us")
    print_table(["ADS component (instrumented run)", "extra CPU us / step", "% of plain step"], rows)
    print()


def env_sample_micro(env_fn: Callable[[], gym.Env], args: argparse.Namespace) -> list[list[Any]]:
    """:func:`sample_micro` at the env's observation and action sizes, printed."""
    probe = env_fn()
    obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    micro = sample_micro(obs_dim, act_dim, args.buffer_size, args.batch_size, repeats=200)
    print_table(["buffer", "size", "batch", "sample() us (best of 200)"], micro)
    return micro


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    env_fn, demos = make_env_and_demos(args.env, args.seed, args.n_demos)
    models = {}
    for variant in ("plain", "ads"):
        model, cb = build(variant, env_fn, demos, args)
        model.learn(args.warmup, callback=cb)  # past learning_starts: every timed step trains
        models[variant] = (model, cb)
    speeds = alternating_rounds(models, args.rounds, args.steps)
    stats = speed_stats(speeds)
    ads_cb = models["ads"][1]
    print(
        f"\nenv {args.env}, TD3 256x256, batch {args.batch_size}, {args.rounds} x {args.steps} steps per variant, "
        f"{args.threads} torch thread(s)"
    )
    table = print_speeds(stats)
    print(f"ADS run: k={ads_cb.k}, gamma={ads_cb.gamma:.4f}, episodes={ads_cb.n_train_episodes}\n")
    components = component_costs(models, args.steps)
    print_components(components)
    micro = [] if args.no_micro else env_sample_micro(env_fn, args)
    payload = {
        "benchmark": "bench_overhead",
        "env": args.env,
        "settings": recorded_settings(args),
        "machine": machine_info(),
        "steps_per_s": speeds,
        "cpu": stats["cpu"],
        "wall": stats["wall"],
        "overhead_pct": stats["cpu"]["overhead_pct"],
        "components_us_per_step": components,
        "ads_final": {"k": ads_cb.k, "gamma": ads_cb.gamma, "episodes": ads_cb.n_train_episodes},
        "sample_micro_us": [dict(zip(["buffer", "size", "batch", "us"], row, strict=True)) for row in micro],
        "table": table,
    }
    path = atomic_write_json(args.out, payload)
    print(f"wrote {path}")
    return payload


if __name__ == "__main__":
    main()
