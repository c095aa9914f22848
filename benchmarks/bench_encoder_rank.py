"""Do the cost encoder's features tell *when* a demo frame was taken? A demo-to-demo matching check.

For every ordered pair of demos (a, b), each frame ``i`` of demo a is matched to its nearest frame
``j`` of demo b under the cosine cost (as the OT cost on pixels); a good encoder matches frames of the
same phase of the task, so ``j`` is close to ``i`` (rescaled by ``(L_b - 1) / (L_a - 1)`` when the
lengths differ). The table gives, per encoder, the fraction of matches within ``w`` steps of the true
time index (w = 0, 2, 5) and the mean ``|j - i|``, over all frames of all ordered pairs; "chance" is the
exact expectation for ``j`` drawn uniformly.

Encoders: identity (raw cost-view pixels), a randomly initialised ResNet-50 (layer4, flattened, as the
cost), the same network fine-tuned with BYOL on the demos' frames (``examples.finetune_encoder``, run
here, from random initialisation unless ``--byol-init`` says otherwise), and ImageNet / R3M when their
weights file is given. The BYOL encoder is trained on the very demos it is evaluated on, as in the
paper's appendix (fine-tuning on the expert demonstrations).

Usage::

    MUJOCO_GL=egl python -m benchmarks.bench_encoder_rank [--task door-unlock-v3] [--num-demos 6]
        [--size 64] [--byol-steps 100] [--byol-batch-size 32] [--demos PATH] [--imagenet-weights PATH]
        [--r3m-weights PATH] [--out benchmarks/results/bench_encoder_rank.json]

Without ``--demos``, pixel demos are recorded with the scripted expert (fast rendering, cost views of
``--size`` px) into ``--work-dir``.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ads_wrappers.atomic import atomic_write_json
from ads_wrappers.demos import DemoSet
from ads_wrappers.encoders import R3MEncoder, ResNet50Encoder

from .common import machine_info, print_table, recorded_settings

DEFAULT_OUT = Path("benchmarks/results/bench_encoder_rank.json")
WINDOWS = (0, 2, 5)


def match_errors(features: list[np.ndarray]) -> np.ndarray:
    """``|j - i|`` of every nearest-frame match (cosine), over all ordered pairs of demos.

    :param features: one ``(L_a, D)`` array per demo.
    :return: float64 errors, ``sum over ordered pairs (a, b) of L_a`` values.
    """
    unit = []
    for f in features:
        f = np.asarray(f, dtype=np.float64)
        unit.append(f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12))
    errors = []
    for a, fa in enumerate(unit):
        for b, fb in enumerate(unit):
            if a == b:
                continue
            j = np.argmin(1.0 - fa @ fb.T, axis=1)  # nearest frame of demo b (first on ties)
            truth = np.arange(len(fa)) * (len(fb) - 1) / max(len(fa) - 1, 1)
            errors.append(np.abs(j - truth))
    return np.concatenate(errors)


def chance_errors(lengths: list[int]) -> list[np.ndarray]:
    """For each ordered pair and frame: ``|j - i|`` for every ``j`` of demo b (uniform-match baseline)."""
    out = []
    for a, la in enumerate(lengths):
        for b, lb in enumerate(lengths):
            if a != b:
                truth = np.arange(la)[:, None] * (lb - 1) / max(la - 1, 1)
                out.append(np.abs(np.arange(lb)[None, :] - truth))
    return out


def summarise(errors: np.ndarray) -> dict[str, float]:
    """Fractions within each window and the mean error."""
    row = {f"within_{w}": float(np.mean(errors <= w + 1e-9)) for w in WINDOWS}
    row["mean_abs_error"] = float(np.mean(errors))
    return row


def summarise_chance(lengths: list[int]) -> dict[str, float]:
    """:func:`summarise` in expectation over uniformly drawn matches."""
    tables = chance_errors(lengths)
    row = {f"within_{w}": float(np.mean(np.concatenate([(t <= w + 1e-9).mean(1) for t in tables]))) for w in WINDOWS}
    row["mean_abs_error"] = float(np.mean(np.concatenate([t.mean(1) for t in tables])))
    return row


def record_demos(task: str, num_demos: int, size: int, seed: int, path: Path) -> DemoSet:
    """Scripted-expert pixel demos with ``size`` px cost views (fast rendering), cached at ``path``."""
    if path.is_file():
        demos = DemoSet.load(path)
        meta = demos.metadata
        found = (meta.get("task"), len(demos), meta.get("cost_view_size"), meta.get("seed"))
        if found == (task, num_demos, size, seed):
            return demos
    from examples.generate_demos import generate_demos  # the recorder lives with the example scripts

    demos = generate_demos(
        task, num_demos, "pixels", seed, fast_render=True, cost_view_size=size, img_size=size, progress=False
    )
    demos.save(path)
    return demos


def encode_all(encoder: Any, views: list[np.ndarray]) -> list[np.ndarray]:
    """Features of every demo's cost views (identity: the raw pixels)."""
    if encoder is None:
        return [v.reshape(len(v), -1).astype(np.float32) for v in views]
    return [encoder.encode(v, batch_size=64) for v in views]


def _aug_label(args: argparse.Namespace) -> str:
    """Label of non-default BYOL augmentations."""
    parts = []
    if args.byol_crop_min_scale != 0.08:
        parts.append(f"crop >= {args.byol_crop_min_scale:g}")
    if args.byol_flip_prob != 0.5:
        parts.append(f"flip {args.byol_flip_prob:g}")
    return "".join(f", {p}" for p in parts)


def build_parser() -> argparse.ArgumentParser:
    """Command-line parser of this benchmark."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_encoder_rank", description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="door-unlock-v3")
    parser.add_argument("--num-demos", type=int, default=6)
    parser.add_argument("--size", type=int, default=64, help="cost-view side (px), also BYOL's image size")
    parser.add_argument("--seed", type=int, default=0, help="demo, network and BYOL seed")
    parser.add_argument("--demos", type=Path, default=None, help="pixel demos with cost views (default: record)")
    parser.add_argument("--work-dir", type=Path, default=Path("/tmp/bench_encoder_rank"), help="demos, weights")
    parser.add_argument("--byol-steps", type=int, default=100)
    parser.add_argument("--byol-batch-size", type=int, default=32)
    parser.add_argument("--byol-lr", type=float, default=3e-4)
    parser.add_argument("--byol-hidden-dim", type=int, default=1024)
    parser.add_argument("--byol-init", default="random", help="'random', 'imagenet' or a resnet50 .pth")
    parser.add_argument("--byol-crop-min-scale", type=float, default=0.08, help="BYOL's smallest crop area")
    parser.add_argument("--byol-flip-prob", type=float, default=0.5, help="BYOL's horizontal flip probability")
    parser.add_argument("--byol-weights", type=Path, default=None, help="use these BYOL weights (skip training)")
    parser.add_argument("--imagenet-weights", type=Path, default=None, help="torchvision resnet50 .pth")
    parser.add_argument("--r3m-weights", type=Path, default=None, help="R3M's model.pt")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    return parser


def load_demos(args: argparse.Namespace) -> DemoSet:
    """``--demos``, or pixel demos recorded into the work directory; refuses demos without cost views."""
    if args.demos is not None:
        demos = DemoSet.load(args.demos)
    else:
        demos = record_demos(
            args.task, args.num_demos, args.size, args.seed, args.work_dir / f"{args.task}-{args.size}px.npz"
        )
    if demos.cost_views is None:
        raise SystemExit("the demos hold no cost views: record them with --obs pixels")
    return demos


def train_byol(args: argparse.Namespace) -> tuple[Path, dict[str, Any]]:
    """BYOL-fine-tune a ResNet-50 on the demos' cost views; returns its weights and what the run did."""
    from examples.finetune_encoder import checkpoint_path
    from examples.finetune_encoder import main as finetune

    byol_path = args.work_dir / f"byol-{args.size}px-{args.byol_steps}steps-seed{args.seed}.pth"
    demo_file = args.demos or args.work_dir / f"{args.task}-{args.size}px.npz"
    t0 = time.perf_counter()
    finetune(
        [
            "--demos",
            str(demo_file),
            "--out",
            str(byol_path),
            "--steps",
            str(args.byol_steps),
            "--batch-size",
            str(args.byol_batch_size),
            "--img-size",
            str(args.size),
            "--lr",
            str(args.byol_lr),
            "--hidden-dim",
            str(args.byol_hidden_dim),
            "--seed",
            str(args.seed),
            "--init",
            args.byol_init,
            "--crop-min-scale",
            str(args.byol_crop_min_scale),
            "--flip-prob",
            str(args.byol_flip_prob),
            "--device",
            "cpu",
            "--overwrite",
            "--keep-checkpoint",
        ]
    )
    ckpt = checkpoint_path(byol_path)
    losses = torch.load(ckpt, weights_only=True)["losses"]
    ckpt.unlink()
    info = {
        "steps": args.byol_steps,
        "batch_size": args.byol_batch_size,
        "img_size": args.size,
        "lr": args.byol_lr,
        "hidden_dim": args.byol_hidden_dim,
        "init": args.byol_init,
        "crop_min_scale": args.byol_crop_min_scale,
        "flip_prob": args.byol_flip_prob,
        "seconds": time.perf_counter() - t0,
        "loss_first_10": float(np.mean(losses[:10])),
        "loss_last_10": float(np.mean(losses[-10:])),
    }
    return byol_path, info


def build_encoders(args: argparse.Namespace, byol_path: Path) -> dict[str, Any]:
    """The encoders compared, by table label (``None``: raw pixels)."""
    encoders: dict[str, Any] = {"identity (raw pixels)": None}
    torch.manual_seed(args.seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "randomly initialised": on purpose here
        encoders["resnet50 random init"] = ResNet50Encoder(weights=None)
    encoders[f"resnet50 BYOL ({args.byol_init} init{_aug_label(args)})"] = ResNet50Encoder(weights=byol_path)
    if args.imagenet_weights is not None:
        encoders["resnet50 ImageNet"] = ResNet50Encoder(weights=args.imagenet_weights)
    if args.r3m_weights is not None:
        encoders["R3M (pooled)"] = R3MEncoder(weights=args.r3m_weights)
    return encoders


def score_encoders(encoders: dict[str, Any], demos: DemoSet) -> dict[str, dict[str, float]]:
    """The matching score of every encoder on the demos' cost views, and of a uniform match."""
    results: dict[str, dict[str, float]] = {}
    for name, encoder in encoders.items():
        t0 = time.perf_counter()
        features = encode_all(encoder, demos.cost_views)
        results[name] = {**summarise(match_errors(features)), "dim": int(features[0].shape[1])}
        results[name]["encode_seconds"] = time.perf_counter() - t0
    results["chance (uniform match)"] = summarise_chance(demos.lengths)
    return results


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark; print the table and write the JSON."""
    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    args.work_dir.mkdir(parents=True, exist_ok=True)
    demos = load_demos(args)
    views = demos.cost_views
    byol_path, byol_info = (args.byol_weights, {}) if args.byol_weights is not None else train_byol(args)
    results = score_encoders(build_encoders(args, byol_path), demos)
    headers = ["encoder", "dim", *(f"within {w}" for w in WINDOWS), "mean |t err|"]
    rows = [
        [name, r.get("dim", "-"), *(f"{r[f'within_{w}']:.3f}" for w in WINDOWS), f"{r['mean_abs_error']:.2f}"]
        for name, r in results.items()
    ]
    print(
        f"\n{demos.metadata.get('task', '?')}: {len(demos)} demos x {demos.lengths[0]} frames, cost views "
        f"{views[0].shape[1:]}, {len(demos) * (len(demos) - 1)} ordered pairs, cosine nearest frame\n"
    )
    table = print_table(headers, rows)
    payload = {
        "benchmark": "bench_encoder_rank",
        "task": demos.metadata.get("task"),
        "num_demos": len(demos),
        "lengths": demos.lengths,
        "cost_view_shape": list(views[0].shape[1:]),
        "windows": list(WINDOWS),
        "byol": byol_info or {"weights": str(byol_path)},
        "results": results,
        "table": table,
        "machine": machine_info(),
        "argv": recorded_settings(args),
    }
    atomic_write_json(args.out, payload)
    print(f"\nwrote {args.out}")
    return payload


if __name__ == "__main__":
    main()
