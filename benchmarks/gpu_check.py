"""One short GPU check: the CUDA paths against the CPU, DrQ update rate, pixel-loop frames/s.

Four parts, each with its own time budget (``--budget`` seconds, default 90, and ``--pixel-budget`` 240
for the pixel loop; a part past it stops early and says so), each failing alone (its error is recorded,
the others still run):

* ``sinkhorn`` -- :class:`ads_wrappers.ot.OTRewarder` on ``--device`` against the CPU (NumPy backend) on
  the same seeded episode and demos, for the state cost (Euclidean, 39 dims) and the pixel cost (cosine on
  2048-dim features): costs, transport plans (``sinkhorn_stabilized``), per-frame rewards, demo scores and the
  matched demo. Both sides iterate in float64, so they differ only by the order of floating-point
  reductions (cuBLAS / torch vs BLAS / NumPy): costs agree to ~1e-15 of the largest cost (the check:
  ``1e-12``), and ``epsilon = 0.01`` scales a cost error by ``1 / epsilon`` (100) in the plan's exponent,
  over 100 iterations; the checks use ``rtol 1e-9`` on rewards and scores, ``1e-9`` of the plan's largest
  entry on plans, and require the same matched demo.
* ``encoder`` -- :class:`ads_wrappers.encoders.ResNet50Encoder` with ``weights=None`` (random, seeded,
  the same weights copied to both devices) on seeded uint8 224 px frames: features and their cosine
  cost matrix. Float32 convolutions summed in another order differ by ~1e-6 relative; TF32 (on by
  default for cuDNN convolutions on Ampere and later) by ~1e-3, so the check runs with TF32 off
  (``rtol 1e-3`` on features, ``1e-4`` absolute on cosine costs) and also reports the TF32 difference.
  Frames/s of ``encode`` on both devices.
* ``drq`` -- :class:`sb3_integration.drq.DrQTD3` at Table 1's sizes (:func:`drq_hyperparams`: 1024-wide
  heads, batch 512, feature dim 50, 3-step returns; 84 px frames, stack of 3, 4-dim actions) on a replay
  buffer prefilled with random transitions (SB3's n-step buffer, ``--buffer`` transitions): gradient
  updates per second (after warm-up updates).
* ``pixels`` -- ``python -m examples.train --obs pixels --fast-render --cost-encoder identity`` on
  door-unlock-v3 (Table 1 preset, 12k frames, 4000 seed frames, demos recorded into a temporary folder
  first), as a subprocess under ``--pixel-budget`` seconds: environment frames per second between the
  evaluations past ``learning_starts`` (rendering, relabelling on 224 px cost views, DrQ updates, and one
  evaluation episode every 2000 frames).

Results go to ``benchmarks/results/gpu_check_<device>.json`` (``--out``) and a table is printed.
``--quick`` shrinks every size (a dry run of the script on a CPU: ``--device cpu --quick``).

Usage::

    MUJOCO_GL=egl python -m benchmarks.gpu_check [--device cuda] [--parts sinkhorn encoder drq pixels]
        [--budget 90] [--quick] [--out benchmarks/results/gpu_check_cuda.json]
    benchmarks/gpu_check.sh            # the same, with MUJOCO_GL=egl and an overall timeout
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from ads_wrappers.atomic import atomic_write_json
from benchmarks.common import machine_info, print_table

RESULTS = Path(__file__).resolve().parent / "results"
PARTS = ("sinkhorn", "encoder", "drq", "pixels")
REPO = Path(__file__).resolve().parent.parent


def _max_rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest ``|a - b| / max(|a|, |b|, tiny)`` over finite entries (inf entries must coincide)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    finite = np.isfinite(a) & np.isfinite(b)
    if not np.array_equal(np.isfinite(a), np.isfinite(b)):
        return float("inf")
    scale = np.maximum(np.maximum(np.abs(a[finite]), np.abs(b[finite])), 1e-300)
    return float((np.abs(a[finite] - b[finite]) / scale).max()) if finite.any() else 0.0


def _sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


# --------------------------------------------------------------------------------------------------
# Parts
# --------------------------------------------------------------------------------------------------
def check_sinkhorn(device: str, quick: bool, budget: float) -> dict[str, Any]:
    """OTRewarder and sinkhorn_stabilized on ``device`` against the CPU (NumPy backend), float64."""
    from ads_wrappers.ot import OTRewarder
    from ads_wrappers.sinkhorn import sinkhorn_stabilized

    rng = np.random.default_rng(0)
    n_demos, length = (3, 16) if quick else (10, 64)
    out: dict[str, Any] = {}
    for metric, dim in (("euclidean", 39), ("cosine", 256 if quick else 2048)):
        lengths = [length - (i % 3) for i in range(n_demos)]  # unequal lengths: padded columns too
        demos = [rng.normal(size=(n, dim)).astype(np.float32) for n in lengths]
        episode = (demos[1][: length - 1] + 0.3 * rng.normal(size=(length - 1, dim))).astype(np.float32)
        cpu, dev = OTRewarder(demos, metric=metric, device="cpu"), OTRewarder(demos, metric=metric, device=device)
        started = time.perf_counter()
        a, b = cpu.compute(episode), dev.compute(episode)
        costs_cpu = cpu.costs(episode, pad_value=0.0)
        costs_dev = dev.costs(episode, pad_value=0.0)
        plan_cpu = sinkhorn_stabilized(costs_cpu, cpu.epsilon, cpu.n_iters, cpu.demo_lengths, backend="numpy")
        plan_dev = sinkhorn_stabilized(costs_dev, dev.epsilon, dev.n_iters, dev.demo_lengths, backend="torch")
        plan_cpu, plan_dev = plan_cpu.numpy(), plan_dev.cpu().numpy()
        plan_gap = float(np.abs(plan_cpu - plan_dev).max() / np.abs(plan_cpu).max())
        reps, timed = 0, time.perf_counter()
        while reps < 20 and time.perf_counter() - timed < budget / 8:
            dev.compute(episode)
            reps += 1
        _sync(device)
        ms = (time.perf_counter() - timed) / max(reps, 1) * 1e3
        row = {
            "demos": n_demos,
            "frames": length - 1,
            "dim": dim,
            "cost_max_gap_over_max": float(
                np.abs(costs_cpu.numpy() - costs_dev.cpu().numpy()).max() / np.abs(costs_cpu.numpy()).max()
            ),
            "plan_max_gap_over_max": plan_gap,
            "reward_max_rel": _max_rel(a.frame_rewards, b.frame_rewards),
            "score_max_rel": _max_rel(a.demo_scores, b.demo_scores),
            "same_demo": a.demo_index == b.demo_index,
            "ms_per_episode_device": ms,
            "seconds": time.perf_counter() - started,
        }
        row["ok"] = bool(
            row["same_demo"]
            and row["cost_max_gap_over_max"] <= 1e-12
            and row["plan_max_gap_over_max"] <= 1e-9
            and row["reward_max_rel"] <= 1e-9
            and row["score_max_rel"] <= 1e-9
        )
        out[metric] = row
    out["ok"] = all(v["ok"] for v in out.values() if isinstance(v, dict))
    return out


def check_encoder(device: str, quick: bool, budget: float) -> dict[str, Any]:
    """Random seeded ResNet-50 features and their cosine costs on ``device`` against the CPU."""
    from ads_wrappers.costs import pairwise_costs
    from ads_wrappers.encoders import ResNet50Encoder

    size, batch = (64, 4) if quick else (224, 32)
    torch.manual_seed(0)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "randomly initialised: use it for tests only"
        cpu = ResNet50Encoder(weights=None, device="cpu")
        dev = ResNet50Encoder(weights=None, device=device)
    dev.load_state_dict(cpu.state_dict())
    frames = np.random.default_rng(0).integers(0, 256, size=(batch, 3, size, size), dtype=np.uint8)
    started = time.perf_counter()
    feats_cpu = cpu.encode(frames, batch_size=batch)
    cpu_s = time.perf_counter() - started
    cuda = torch.device(device).type == "cuda"
    tf32 = (torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32) if cuda else None
    out: dict[str, Any] = {"frames": batch, "size": size}
    try:
        if cuda:
            torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
        feats_dev = dev.encode(frames, batch_size=batch)
        if cuda:
            torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = True, True
            out["tf32_feature_max_rel_to_peak"] = float(
                np.abs(dev.encode(frames, batch_size=batch) - feats_cpu).max() / np.abs(feats_cpu).max()
            )
    finally:
        if cuda:
            torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = tf32
    peak = float(np.abs(feats_cpu).max())
    out["feature_max_gap_over_peak"] = float(np.abs(feats_cpu - feats_dev).max() / peak)
    costs_cpu = pairwise_costs(feats_cpu, feats_cpu, "cosine")
    costs_dev = pairwise_costs(feats_dev, feats_dev, "cosine")
    out["cosine_cost_max_abs"] = float(np.abs(costs_cpu - costs_dev).max())
    reps, timed = 0, time.perf_counter()
    while reps < 10 and time.perf_counter() - timed < budget / 3:
        dev.encode(frames, batch_size=batch)
        reps += 1
    _sync(device)
    out["frames_per_s_device"] = batch * max(reps, 1) / (time.perf_counter() - timed)
    out["frames_per_s_cpu"] = batch / cpu_s
    out["ok"] = bool(out["feature_max_gap_over_peak"] <= 1e-3 and out["cosine_cost_max_abs"] <= 1e-4)
    return out


class RandomPixels(gym.Env):
    """Random uint8 frame stacks and 4-dim actions (only its spaces matter: the buffer is filled directly)."""

    def __init__(self, size: int = 84, stack: int = 3) -> None:
        self.observation_space = gym.spaces.Box(0, 255, (3 * stack, size, size), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, False, {}


def check_drq(device: str, quick: bool, budget: float, buffer: int) -> dict[str, Any]:
    """DrQTD3 gradient updates per second at Table 1's sizes on a prefilled buffer."""
    from stable_baselines3.common.logger import Logger

    from sb3_integration.drq import DrQTD3, DrQTD3Policy
    from sb3_integration.hyperparams import drq_hyperparams

    size, stack = (32, 3) if quick else (84, 3)
    env = RandomPixels(size, stack)
    overrides: dict[str, Any] = {"buffer_size": buffer}
    if quick:
        overrides.update(batch_size=16, policy_kwargs={"net_arch": [64, 64]}, buffer_size=min(buffer, 200))
    params = drq_hyperparams("td3", "pixels", env=env, **overrides)
    model = DrQTD3(DrQTD3Policy, env, device=device, seed=0, **params)
    model.set_logger(Logger(folder=None, output_formats=[]))
    buf, rng = model.replay_buffer, np.random.default_rng(0)
    n = buf.buffer_size
    buf.observations[:] = rng.integers(0, 256, size=buf.observations.shape, dtype=np.uint8)
    buf.next_observations[:] = rng.integers(0, 256, size=buf.next_observations.shape, dtype=np.uint8)
    buf.actions[:] = rng.uniform(-1, 1, size=buf.actions.shape)
    buf.rewards[:] = rng.normal(size=buf.rewards.shape)
    buf.dones[:] = 0.0
    buf.dones[62::63] = 1.0  # 63-step episodes
    buf.pos, buf.full = 0, True
    batch = int(params["batch_size"])
    model.train(gradient_steps=3, batch_size=batch)  # warm-up (cuDNN autotuning, allocator)
    _sync(device)
    updates, started = 0, time.perf_counter()
    target = 10 if quick else 2000
    while updates < target and time.perf_counter() - started < budget * 0.6:
        model.train(gradient_steps=10, batch_size=batch)
        updates += 10
    _sync(device)
    seconds = time.perf_counter() - started
    return {
        "batch_size": batch,
        "net_arch": params["policy_kwargs"]["net_arch"],
        "feature_dim": params["policy_kwargs"].get("feature_dim"),
        "obs_shape": [3 * stack, size, size],
        "buffer": n,
        "updates": updates,
        "seconds": seconds,
        "updates_per_s": updates / seconds,
        "stopped_by_budget": updates < target,
        "ok": updates > 0,
    }


def _eval_rate(path: Path, learning_starts_frames: int, eval_freq: int) -> dict[str, Any]:
    """Frames/s between the first evaluation one period past learning starts and the last one (``eval.csv``)."""
    from examples.common import read_eval_csv

    rows = [r for r in read_eval_csv(path) if r["frames"] >= learning_starts_frames + eval_freq]
    if len(rows) < 2:
        return {"ok": False, "error": f"{len(rows)} evaluations past learning starts: train longer"}
    first, last = rows[0], rows[-1]
    seconds = last["wall_time_s"] - first["wall_time_s"]
    frames = last["frames"] - first["frames"]
    return {
        "ok": seconds > 0,
        "frames_per_s": frames / seconds,
        "from_frames": first["frames"],
        "to_frames": last["frames"],
        "seconds_measured": seconds,
    }


def check_pixels(device: str, quick: bool, budget: float) -> dict[str, Any]:
    """``examples.train --obs pixels --fast-render --cost-encoder identity`` frames/s, as a subprocess.

    The rate is read from the run's ``eval.csv`` (wall time at each evaluation); one evaluation episode per
    ``eval_freq`` frames is included (about 3 % of the steps at the full sizes).
    """
    frames, starts, freq = (400, 100, 100) if quick else (12_000, 4000, 2000)
    size = ["--img-size", "32", "--cost-view-size", "32", "--hidden", "32,32", "--batch-size", "16"] if quick else []
    with tempfile.TemporaryDirectory(prefix="gpu_check_pixels.") as tmp:
        argv = [
            sys.executable,
            "-m",
            "examples.train",
            "--task",
            "door-unlock-v3",
            "--method",
            "ot-ads",
            "--obs",
            "pixels",
            "--fast-render",
            "--cost-encoder",
            "identity",
            "--device",
            device,
            "--frames",
            str(frames),
            "--learning-starts",
            str(starts),
            "--eval-freq",
            str(freq),
            "--eval-episodes",
            "1",
            "--checkpoint-freq",
            "0",
            "--no-save-buffer",
            "--no-video",
            "--no-progress",
            "--num-demos",
            "2" if quick else "10",
            "--demo-dir",
            f"{tmp}/demos",
            "--logdir",
            f"{tmp}/runs",
            *size,
        ]
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        started = time.perf_counter()
        try:
            proc = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=budget)
            status, tail = proc.returncode, (proc.stderr or "")[-800:]
        except subprocess.TimeoutExpired as err:
            raw = err.stderr or b""  # bytes even with text=True
            status, tail = "timeout", (raw.decode(errors="replace") if isinstance(raw, bytes) else raw)[-800:]
        seconds = time.perf_counter() - started
        eval_csv = Path(tmp) / "runs" / "door-unlock-v3" / "ot-ads" / "seed1" / "eval.csv"
        out: dict[str, Any] = {
            "frames": frames,
            "learning_starts_frames": starts,
            "eval_freq": freq,
            "exit": status,
            "seconds": seconds,
        }
        if eval_csv.is_file():
            out.update(_eval_rate(eval_csv, starts, freq))
        else:
            out.update(ok=False, error="no eval.csv (the run stopped before its first evaluation)")
        if status not in (0, "timeout") or not out.get("ok"):
            out["stderr_tail"] = tail
        out["ok"] = bool(out.get("ok")) and status in (0, "timeout")
    return out


# --------------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------------
def _run_part(name: str, fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    print(f"{name} ...", flush=True)
    started = time.perf_counter()
    try:
        result = fn()
    except Exception as err:  # noqa: BLE001 -- one failing part must not hide the others
        result = {"ok": False, "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()[-2000:]}
    result["part_seconds"] = time.perf_counter() - started
    return result


def _summary(name: str, r: dict[str, Any]) -> str:
    if "error" in r and not r.get("ok"):
        return r["error"][:100]
    if name == "sinkhorn":
        return "; ".join(
            f"{m}: plan gap {r[m]['plan_max_gap_over_max']:.1e}, reward rel {r[m]['reward_max_rel']:.1e}, "
            f"{r[m]['ms_per_episode_device']:.2f} ms/episode"
            for m in ("euclidean", "cosine")
        )
    if name == "encoder":
        return (
            f"feature gap {r['feature_max_gap_over_peak']:.1e}, cosine cost gap {r['cosine_cost_max_abs']:.1e}, "
            f"{r['frames_per_s_device']:.0f} frames/s (cpu {r['frames_per_s_cpu']:.0f})"
        )
    if name == "drq":
        return f"{r['updates_per_s']:.1f} updates/s (batch {r['batch_size']}, {r['net_arch']})"
    return f"{r['frames_per_s']:.0f} frames/s" if "frames_per_s" in r else str(r.get("exit"))


def build_parser() -> argparse.ArgumentParser:
    """Command-line parser of ``python -m benchmarks.gpu_check``."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.gpu_check", description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda", help="device checked against the CPU (cpu: a dry run)")
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    parser.add_argument("--budget", type=float, default=90.0, help="seconds per part (pixels: a hard limit)")
    parser.add_argument("--pixel-budget", type=float, default=240.0, help="hard limit of the pixel-loop run (s)")
    parser.add_argument("--buffer", type=int, default=10_000, help="prefilled transitions of the DrQ part")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a dry run)")
    parser.add_argument("--out", type=Path, default=None, help="default: benchmarks/results/gpu_check_<device>.json")
    return parser


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the parts, print the table, write the JSON; return it."""
    args = build_parser().parse_args(argv)
    device = args.device
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device {device}: CUDA is not available here (torch {torch.__version__}); try --device cpu")
    torch.set_num_threads(max(1, min(8, os.cpu_count() or 1)) if not args.quick else 1)
    parts = {
        "sinkhorn": lambda: check_sinkhorn(device, args.quick, args.budget),
        "encoder": lambda: check_encoder(device, args.quick, args.budget),
        "drq": lambda: check_drq(device, args.quick, args.budget, args.buffer),
        "pixels": lambda: check_pixels(device, args.quick, args.pixel_budget),
    }
    results = {name: _run_part(name, parts[name]) for name in args.parts}
    info = machine_info()
    if torch.cuda.is_available():
        info["cuda_device"] = torch.cuda.get_device_name(0)
        info["cuda"] = torch.version.cuda
    rows = [
        [name, "ok" if r.get("ok") else "FAIL", f"{r['part_seconds']:.0f}", _summary(name, r)]
        for name, r in results.items()
    ]
    print(f"\ngpu_check on {device}{' (quick)' if args.quick else ''}:")
    table = print_table(["part", "result", "s", "numbers"], rows)
    payload = {
        "device": device,
        "quick": args.quick,
        "budget_s": args.budget,
        "machine": info,
        "results": results,
        "table": table,
    }
    out = args.out or RESULTS / f"gpu_check_{device.replace(':', '')}{'_quick' if args.quick else ''}.json"
    atomic_write_json(out, payload)
    print(out)
    return payload


if __name__ == "__main__":
    main()
