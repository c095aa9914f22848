"""Where one DrQ-v2 update (DrQTD3, ``drqv2_update=True``) spends its time, the reference update against the
fast one.

Two models from the same seed, one with ``reference_update=True`` (the update as it was: ``grid_sample``
shift, contiguous convolutions, for-loop Adam) and one with the default fast update (exact crop,
channels-last convolutions, multi-tensor Adam), on 84 px frames stacked 3 deep (9 channels), action 4
(Meta-World), at two sizes: the CPU pixel preset (batch 128, 256-wide MLPs) and Table 1 (batch 512,
1024-wide). Both draw from a fixed set of random uint8 batches (sampling is not timed; it is about 1 ms).

Per size, for ``--rounds`` rounds, the two models alternate (reference, fast, fast, reference, ...): one
step of the update split into its parts with timers (the same operations as ``DrQTD3.train``, the critic
backward split at the encoder's features), then one whole ``train(1)`` call. The table gives the
median milliseconds of each part and of the whole update, and their ratio. One torch thread.

To tell a slow kernel from a slow machine, each round also times a 256 x 1024 x 4096 float32 matrix product
(the machine's sgemm rate at that moment) and the table sets it beside the update's rate: the
multiply-adds of its convolutions, trunks and heads (:func:`update_gflop`) over its median time.

Usage::

    python -m benchmarks.bench_drq_update [--rounds 5] [--sizes cpu paper]
        [--out benchmarks/results/bench_drq_update.json]

Timings are noisy on a shared machine: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update

from ads_wrappers.atomic import atomic_write_json
from benchmarks.common import machine_info, print_table, recorded_settings
from sb3_integration.drq import DrQTD3, DrQTD3Policy
from sb3_integration.drq.common import _min_q
from sb3_integration.td3_update import no_grad_for, own_parameters, polyak_update_foreach

DEFAULT_OUT = Path("benchmarks/results/bench_drq_update.json")
OBS_SHAPE, ACT = (9, 84, 84), 4
SIZES: dict[str, dict[str, Any]] = {"cpu": {"batch": 128, "hidden": 256}, "paper": {"batch": 512, "hidden": 1024}}
PARTS = (
    "augment (obs, next obs)",
    "encoder fwd, next obs (no grad)",
    "target: actor + target heads",
    "encoder fwd, obs",
    "critic heads fwd + bwd",
    "encoder bwd",
    "critic Adam",
    "actor fwd + bwd",
    "actor Adam",
    "Polyak updates",
)
VARIANTS = ("reference", "fast")
HEADERS = ("size", "part", "reference ms", "fast ms", "speed-up")


class _Shapes(gym.Env):
    observation_space = gym.spaces.Box(0, 255, OBS_SHAPE, np.uint8)
    action_space = gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        return np.zeros(OBS_SHAPE, np.uint8), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return np.zeros(OBS_SHAPE, np.uint8), 0.0, False, False, {}


def make_batches(batch: int, count: int = 3, seed: int = 0) -> list[ReplayBufferSamples]:
    """``count`` fixed random batches: uint8 frames, actions in [-1, 1], 3-step discounts."""
    gen = th.Generator().manual_seed(seed)

    def frames() -> th.Tensor:
        return th.randint(0, 256, (batch, *OBS_SHAPE), generator=gen, dtype=th.uint8)

    def one() -> ReplayBufferSamples:
        actions = th.rand(batch, ACT, generator=gen) * 2 - 1
        rewards = th.randn(batch, 1, generator=gen)
        return ReplayBufferSamples(
            frames(), actions, frames(), th.zeros(batch, 1), rewards, th.full((batch, 1), 0.99**3)
        )

    return [one() for _ in range(count)]


def make_model(batch: int, hidden: int, reference: bool, batches: list[ReplayBufferSamples]) -> DrQTD3:
    """DrQTD3 with DrQ-v2's update at the given sizes (lr 1e-4, tau 0.005, policy delay 1), seed 0, reading
    ``batches`` in turn instead of a replay buffer."""
    model = DrQTD3(
        DrQTD3Policy,
        _Shapes(),
        buffer_size=1,
        batch_size=batch,
        learning_rate=1e-4,
        policy_kwargs={"net_arch": [hidden, hidden], "feature_dim": 50},
        drqv2_update=True,
        policy_delay=1,
        target_policy_noise=0.1,
        target_noise_clip=0.3,
        reference_update=reference,
        seed=0,
        device="cpu",
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    model._sample_batch = lambda _size: batches[model._n_updates % len(batches)]  # type: ignore[method-assign]
    return model


def update_gflop(batch: int, hidden: int) -> float:
    """Floating-point operations (GFLOP, 2 per multiply-add) of one DrQ-v2 update on 84 px frames: the encoder
    forward twice (obs, next obs), its weight gradients and the input gradients of layers 2-4; the 39200 -> 50
    trunks 8 times (critic: forward, input and weight gradient; target: actor and target critic; actor step:
    actor forward and weight gradient, critic forward); the Q heads 12 times, the actor's MLP 4 times."""
    conv = [41 * 41 * 32 * 9 * 9] + [side * side * 32 * 32 * 9 for side in (39, 37, 35)]  # per sample
    encoder = 2 * sum(conv) + sum(conv) + sum(conv[1:])
    trunk = 8 * 32 * 35 * 35 * 50
    q_head = (50 + ACT) * hidden + hidden * hidden + hidden
    mu = 50 * hidden + hidden * hidden + hidden * ACT
    return 2.0 * batch * (encoder + trunk + 12 * q_head + 4 * mu) / 1e9


def sgemm_seconds() -> float:
    """Seconds of one 256 x 1024 x 4096 float32 matrix product (2.1 GFLOP)."""
    a, b = th.randn(256, 1024), th.randn(1024, 4096)
    started = time.perf_counter()
    a @ b
    return time.perf_counter() - started


SGEMM_GFLOP = 2 * 256 * 1024 * 4096 / 1e9


def _target_parts(model: DrQTD3, data: ReplayBufferSamples, next_obs: th.Tensor) -> tuple[th.Tensor, list[float]]:
    """``DrQTD3._target_q`` (DrQ-v2's) in two timed parts: the encoder, then the actor and target heads."""
    t0 = time.perf_counter()
    with th.no_grad():
        next_features = model.critic.encode(next_obs)
        t1 = time.perf_counter()
        next_mu = model.actor.forward_features(next_features)
        next_actions = (next_mu + model._target_noise(next_mu)).clamp(-1, 1)
        target = model._td_target(data, _min_q(model.critic_target.forward_features(next_features, next_actions)))
    return target, [t1 - t0, time.perf_counter() - t1]


def step_parts(model: DrQTD3, critic_only: list[th.nn.Parameter]) -> list[float]:
    """Seconds of each part (:data:`PARTS`) of one update, as ``DrQTD3.train`` runs it with policy delay 1."""
    model._n_updates += 1
    data = model._sample_batch(0)
    t0 = time.perf_counter()
    obs, next_obs = model._augment_batch(data)
    t1 = time.perf_counter()
    target, target_times = _target_parts(model, data, next_obs)
    t2 = time.perf_counter()
    features = model.critic.encode(obs)
    t3 = time.perf_counter()
    leaf = features.detach().requires_grad_(True)  # the backward split at the features: the same gradients
    model.critic.optimizer.zero_grad()
    model._critic_loss(leaf, data.actions, target).backward()
    t4 = time.perf_counter()
    features.backward(leaf.grad)
    t5 = time.perf_counter()
    model.critic.optimizer.step()
    t6 = time.perf_counter()
    with no_grad_for(critic_only):
        model.actor.optimizer.zero_grad()
        model._actor_loss(features).backward()
    t7 = time.perf_counter()
    model.actor.optimizer.step()
    t8 = time.perf_counter()
    polyak = polyak_update if model.reference_update else polyak_update_foreach
    polyak(model.critic.parameters(), model.critic_target.parameters(), model.tau)
    polyak(model.actor.parameters(), model.actor_target.parameters(), model.tau)
    t9 = time.perf_counter()
    return [t1 - t0, *target_times, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6, t8 - t7, t9 - t8]


def measure_size(batch: int, hidden: int, rounds: int) -> dict[str, Any]:
    """Per variant: median seconds of each part and of a whole ``train(1)``, the variants alternating."""
    batches = make_batches(batch)
    models = {name: make_model(batch, hidden, name == "reference", batches) for name in VARIANTS}
    parts: dict[str, list[list[float]]] = {name: [] for name in VARIANTS}
    whole: dict[str, list[float]] = {name: [] for name in VARIANTS}
    sgemm: list[float] = []
    for model in models.values():  # warm-up: oneDNN primitives, Adam state, the foreach setting
        model.train(1, batch)
    for i in range(rounds):
        sgemm.append(sgemm_seconds())
        for name in VARIANTS[:: 1 if i % 2 == 0 else -1]:
            model = models[name]
            model._prepare_optimizers([model.actor.optimizer, model.critic.optimizer])
            th.manual_seed(i)
            parts[name].append(step_parts(model, own_parameters(model.critic, model.actor)))
            started = time.perf_counter()
            model.train(1, batch)
            whole[name].append(time.perf_counter() - started)
    gflop = update_gflop(batch, hidden)
    result: dict[str, Any] = {
        name: {
            "parts_ms": dict(zip(PARTS, (1e3 * np.median(np.array(parts[name]), axis=0)).tolist(), strict=True)),
            "update_ms": 1e3 * float(np.median(whole[name])),
            "update_ms_rounds": [1e3 * t for t in whole[name]],
            "update_gflop_per_s": gflop / float(np.median(whole[name])),
        }
        for name in VARIANTS
    }
    result["update_gflop"] = gflop
    result["sgemm_gflop_per_s"] = SGEMM_GFLOP / float(np.median(sgemm))
    return result


def table_rows(size: str, result: dict[str, Any]) -> list[list[Any]]:
    """Markdown rows: each part and the whole update, reference and fast milliseconds and their ratio."""
    ref, fast = result["reference"], result["fast"]
    rows: list[list[Any]] = [
        [size, part, ref["parts_ms"][part], fast["parts_ms"][part], ref["parts_ms"][part] / fast["parts_ms"][part]]
        for part in PARTS
    ]
    rows.append(
        [size, "whole update (train(1))", ref["update_ms"], fast["update_ms"], ref["update_ms"] / fast["update_ms"]]
    )
    label = f"GFLOP/s of the update ({result['update_gflop']:.0f} GFLOP; sgemm {result['sgemm_gflop_per_s']:.0f})"
    rows.append([size, label, ref["update_gflop_per_s"], fast["update_gflop_per_s"], ""])
    return rows


def table_from_json(path: Path) -> str:
    """The table of a written result (e.g. to print it again)."""
    payload = json.loads(path.read_text())
    return print_table(HEADERS, [row for size, r in payload["results"].items() for row in table_rows(size, r)])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Measure the sizes asked for; print the table; write the JSON atomically."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_drq_update", description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5, help="rounds of the two updates in turn (median reported)")
    parser.add_argument("--sizes", nargs="+", choices=tuple(SIZES), default=list(SIZES))
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    results = {size: measure_size(SIZES[size]["batch"], SIZES[size]["hidden"], args.rounds) for size in args.sizes}
    table = print_table(HEADERS, [row for size in args.sizes for row in table_rows(size, results[size])])
    payload = {
        "machine": machine_info(),
        "settings": recorded_settings(args),
        "sizes": SIZES,
        "results": results,
        "table": table,
    }
    atomic_write_json(args.out, payload)
    print(f"wrote {args.out}")
    return payload


if __name__ == "__main__":
    main()
