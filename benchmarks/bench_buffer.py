"""Memory and sampling speed of the pixel replay buffers: ADSReplayBuffer vs ADSFrameReplayBuffer.

Both buffers get the same pixel episodes, stacked like Meta-World's pixel env (``--frame-stack``
RGB frames of ``--img-size``, reset frame repeated, ``--episode-length`` agent steps per episode,
random frames), ``--transitions`` of them in ``--n-envs`` env columns, every episode ended (all
slots ready). Measured:

* bytes per transition, from the arrays each buffer allocated (``nbytes`` / slots) and from what the
  filled part uses (for the frame buffer: the frames written plus the per-slot arrays), and the
  projection to Table 1's 150k transitions;
* the wall time of ``sample(--batch)`` (3-step returns, uint8 torch batches on the CPU, ``--threads``
  torch threads), median over ``--repeats`` calls alternating ``A B A B`` (drifting machine load hits
  both alike);
* the wall time of ``add`` per transition (median over the fill).

Usage::

    python -m benchmarks.bench_buffer [--transitions 3000] [--batch 512] [--repeats 60] [--quick]
        [--out benchmarks/results/bench_buffer.json]
"""

from __future__ import annotations

import argparse
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from ads_wrappers.atomic import atomic_write_json
from ads_wrappers.contract import INFO_KEY
from benchmarks.common import machine_info, print_table, recorded_settings
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.frame_buffer import ADSFrameReplayBuffer

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_buffer.json"
TABLE1_TRANSITIONS = 150_000
_BUFFERS = {"ADSReplayBuffer (obs + next_obs stacks)": ADSReplayBuffer, "ADSFrameReplayBuffer": ADSFrameReplayBuffer}


def _payload(length: int) -> dict[str, Any]:
    return {
        "rewards": np.ones(length, dtype=np.float32),
        "demo_index": 0,
        "demo_scores": np.zeros(1),
        "costs": np.zeros((1, length + 1, 2)),
        "demo_lengths": np.array([2], dtype=np.int64),
        "episode_length": length,
    }


def fill(buffers: dict[str, Any], args: argparse.Namespace, space: spaces.Box) -> dict[str, list[float]]:
    """Add ``args.transitions`` transitions of frame-stacked random episodes to every buffer."""
    rng = np.random.default_rng(args.seed)
    k, n = args.frame_stack, args.n_envs
    frame_shape = (3, args.img_size, args.img_size)
    stacks = [deque(maxlen=k) for _ in range(n)]
    steps = np.zeros(n, dtype=int)
    for e in range(n):  # envs start at different points of their episodes
        stacks[e].extend([rng.integers(0, 256, frame_shape, dtype=np.uint8)] * k)
    add_s: dict[str, list[float]] = {name: [] for name in buffers}
    per_env = -(-args.transitions // n)
    for _ in range(per_env):
        obs = np.stack([np.concatenate(list(s)) for s in stacks])
        steps += 1
        for s in stacks:
            s.append(rng.integers(0, 256, frame_shape, dtype=np.uint8))
        next_obs = np.stack([np.concatenate(list(s)) for s in stacks])
        done = steps >= args.episode_length
        infos = [{INFO_KEY: _payload(args.episode_length), "TimeLimit.truncated": True} if d else {} for d in done]
        action = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        for name, buffer in buffers.items():
            t0 = time.perf_counter()
            buffer.add(obs, next_obs, action, np.zeros(n, np.float32), done, infos)
            add_s[name].append(time.perf_counter() - t0)
        for e in np.flatnonzero(done):
            steps[e] = 0
            stacks[e].extend([rng.integers(0, 256, frame_shape, dtype=np.uint8)] * k)
    return add_s


def buffer_bytes(buffer: Any) -> tuple[int, int]:
    """``(allocated bytes, bytes of the filled part)`` of a buffer's arrays."""
    if isinstance(buffer, ADSFrameReplayBuffer):
        allocated = buffer.nbytes
        frame = int(np.prod(buffer.frame_shape))
        per_slot = allocated - buffer.frames.nbytes
        used = int(buffer.n_frames.sum()) * frame + per_slot * buffer.size() // buffer.buffer_size
        return allocated, used
    arrays = [
        buffer.observations,
        buffer.next_observations,
        buffer.actions,
        buffer.rewards,
        buffer.dones,
        buffer.timeouts,
        buffer.ready,
    ]
    allocated = sum(a.nbytes for a in arrays)
    return allocated, allocated * buffer.size() // buffer.buffer_size


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--transitions", type=int, default=3000, help="buffer capacity = transitions added")
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--episode-length", type=int, default=63, help="agent steps (Meta-World: 125 frames / 2)")
    parser.add_argument("--frame-stack", type=int, default=3)
    parser.add_argument("--img-size", type=int, default=84)
    parser.add_argument("--batch", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=60, help="sample() calls per buffer (alternating)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (as training's default)")
    parser.add_argument("--quick", action="store_true", help="1000 transitions, 10 repeats")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if args.quick:
        args.transitions, args.repeats = 1000, 10
    return args


def sample_seconds(buffers: dict[str, Any], batch: int, repeats: int) -> dict[str, list[float]]:
    """Wall seconds of each ``sample(batch)``, the buffers alternating, after one warm-up call each."""
    seconds: dict[str, list[float]] = {name: [] for name in buffers}
    for buffer in buffers.values():
        buffer.sample(batch)
    for _ in range(repeats):
        for name, buffer in buffers.items():
            t0 = time.perf_counter()
            buffer.sample(batch)
            seconds[name].append(time.perf_counter() - t0)
    return seconds


def results_rows(
    buffers: dict[str, Any], add_s: dict[str, list[float]], sample_s: dict[str, list[float]]
) -> tuple[dict[str, dict[str, Any]], list[list[Any]]]:
    """Bytes per transition, sample and add times per buffer, as JSON results and table rows."""
    rows, results = [], {}
    base = None
    for name, buffer in buffers.items():
        allocated, used = buffer_bytes(buffer)
        per_alloc = allocated / buffer.buffer_size / buffer.n_envs
        per_used = used / (buffer.size() * buffer.n_envs)
        base = base or per_alloc
        sample_ms = 1e3 * float(np.median(sample_s[name]))
        add_us = 1e6 * float(np.median(add_s[name]))
        results[name] = {
            "bytes_per_transition_allocated": per_alloc,
            "bytes_per_transition_filled": per_used,
            "ratio_vs_plain": per_alloc / base,
            "table1_150k_gb": per_alloc * TABLE1_TRANSITIONS / 1e9,
            "sample_ms_median": sample_ms,
            "sample_ms_all": [1e3 * s for s in sample_s[name]],
            "add_us_median": add_us,
        }
        gb = results[name]["table1_150k_gb"]
        rows.append([name, per_alloc / 1e3, per_used / 1e3, per_alloc / base, gb, sample_ms, add_us])
    return results, rows


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark, print the table, write the JSON results; returns the payload."""
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    space = spaces.Box(0, 255, (3 * args.frame_stack, args.img_size, args.img_size), np.uint8)
    action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
    capacity = -(-args.transitions // args.n_envs) * args.n_envs
    buffers = {
        name: cls(capacity, space, action_space, device="cpu", n_envs=args.n_envs, n_steps=3, gamma=0.99)
        for name, cls in _BUFFERS.items()
    }
    add_s = fill(buffers, args, space)
    for buffer in buffers.values():
        assert buffer.n_ready > 0.9 * buffer.size() * buffer.n_envs
    results, rows = results_rows(buffers, add_s, sample_seconds(buffers, args.batch, args.repeats))
    print(
        f"\n{args.transitions} transitions ({args.n_envs} env(s), episodes of {args.episode_length} steps) of "
        f"{tuple(space.shape)} uint8 stacks; sample({args.batch}), 3-step returns, median of {args.repeats}"
    )
    headers = [
        "buffer",
        "KB/transition (allocated)",
        "KB/transition (filled)",
        "ratio",
        "GB for 150k",
        f"sample({args.batch}) ms",
        "add() us",
    ]
    table = print_table(headers, rows)
    payload = {
        "benchmark": "bench_buffer",
        "settings": recorded_settings(args),
        "machine": machine_info(),
        "results": results,
        "table": table,
    }
    path = atomic_write_json(args.out, payload)
    print(f"wrote {path}")
    return payload


if __name__ == "__main__":
    main()
