"""Fine-tune the ResNet-50 cost encoder on demo frames with BYOL (the paper's appendix).

Reads top to bottom: arguments, data (the demos' cost views), model (ResNet-50 + BYOL heads), loop.
The maths are in :mod:`ads_wrappers.byol`. The output is a torchvision-style ResNet-50 ``state_dict``
(written atomically), so it plugs in like the ImageNet weights::

    python -m examples.finetune_encoder --demos demos/door-unlock-v3-pixels.npz --out encoders/door-unlock.pth \\
        [--steps 1000] [--batch-size 32] [--img-size 64] [--lr 3e-4] [--seed 0] [--init imagenet|random|PATH]
    python -m examples.train --task door-unlock-v3 --obs pixels --cost-encoder resnet50 \\
        --resnet-weights encoders/door-unlock.pth

(``ads-finetune-encoder`` is the same command when the package is installed.) ``--init imagenet`` (the
paper's setting) needs the ImageNet weights (torch hub cache or torchvision download); offline
without them use ``--init random`` or ``--init /path/to/resnet50.pth``. ``--img-size`` resizes the
cost views (default: their own size; 64 px runs on a CPU in minutes). Every ``--checkpoint-every``
steps the whole state (networks, optimiser, step, random generator) goes to ``OUT.ckpt``;
``--resume`` continues from it and ends with the same weights as an uninterrupted run (on the same
machine and torch thread count, as any run of a seed). The checkpoint is removed once the weights
are written (``--keep-checkpoint`` keeps it). Augmentations are BYOL's (``ads_wrappers.byol.augment``);
``--crop-min-scale`` and ``--flip-prob`` make them milder for a fixed-camera scene.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from ads_wrappers.atomic import atomic_write, check_writable_file
from ads_wrappers.byol import BYOL, VIEW1, VIEW2, augment, target_decay
from ads_wrappers.demo_checks import DemoValidationError
from ads_wrappers.demos import DemoSet
from ads_wrappers.encoders import ResNet50Trunk, WeightsUnavailableError, resnet50_state_dict, resnet50_width

from .common import CliParser, seed_arg

__all__ = ["build_parser", "checkpoint_path", "cli", "load_frames", "main", "save_checkpoint"]

CHECKPOINT_FORMAT = 1
#: options that must be equal to resume a checkpoint (anything else would change the result)
RESUME_KEYS = (
    "demos",
    "steps",
    "batch_size",
    "img_size",
    "lr",
    "weight_decay",
    "seed",
    "init",
    "hidden_dim",
    "projection_dim",
    "tau",
    "crop_min_scale",
    "flip_prob",
)


def build_parser(prog: str = "python -m examples.finetune_encoder") -> CliParser:
    """Command-line parser of this script; its errors are one line, exit status 2."""
    parser = CliParser(prog=prog, description="Fine-tune the ResNet-50 cost encoder with BYOL.")
    parser.add_argument("--demos", type=Path, required=True, help="demo .npz with cost views (--obs pixels)")
    parser.add_argument("--out", type=Path, required=True, help="output ResNet-50 state_dict (.pth)")
    parser.add_argument("--steps", type=int, default=1000, help="gradient steps")
    parser.add_argument("--batch-size", type=int, default=32, help="frames per step (two views each)")
    parser.add_argument("--img-size", type=int, default=None, help="resize the cost views (default: their size)")
    parser.add_argument("--lr", type=float, default=3e-4, help="AdamW learning rate")
    parser.add_argument("--weight-decay", type=float, default=1e-6, help="AdamW weight decay")
    parser.add_argument("--tau", type=float, default=0.99, help="base target decay (cosine schedule to 1)")
    parser.add_argument("--hidden-dim", type=int, default=4096, help="projector / predictor hidden width")
    parser.add_argument("--projection-dim", type=int, default=256, help="projector / predictor output size")
    parser.add_argument("--crop-min-scale", type=float, default=0.08, help="smallest crop area (BYOL: 0.08)")
    parser.add_argument("--flip-prob", type=float, default=0.5, help="horizontal flip probability (BYOL: 0.5)")
    parser.add_argument("--seed", type=seed_arg, default=0)
    parser.add_argument("--init", default="imagenet", help="'imagenet', 'random' or a torchvision resnet50 .pth")
    parser.add_argument("--device", default="auto", help="'auto' (cuda when available), 'cpu', 'cuda', ...")
    parser.add_argument("--checkpoint-every", type=int, default=100, help="steps between checkpoints")
    parser.add_argument("--resume", action="store_true", help="continue from OUT.ckpt")
    parser.add_argument("--overwrite", action="store_true", help="start afresh even when OUT.ckpt exists")
    parser.add_argument("--keep-checkpoint", action="store_true", help="keep OUT.ckpt after writing OUT")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def checkpoint_path(out: Path) -> Path:
    """Where the run's checkpoint goes: ``OUT.ckpt`` beside the output."""
    return out.with_name(out.name + ".ckpt")


def load_frames(path: Path, img_size: int | None) -> torch.Tensor:
    """Every cost-view frame of the demos in ``path``: uint8 ``(N, 3, S, S)``, resized to ``img_size``.

    :raises FileNotFoundError: when ``path`` is missing.
    :raises DemoValidationError: when the file holds no cost views (or they are not RGB frames).
    """
    demos = DemoSet.load(path)
    if demos.cost_views is None:
        raise DemoValidationError(
            f"{path} holds no cost views (frames) to fine-tune on: record pixel demos, e.g. "
            "python -m examples.generate_demos --obs pixels (or --cost-views with state observations)."
        )
    views = np.concatenate(demos.cost_views)
    if views.ndim == 4 and views.shape[-1] % 3 == 0 and views.shape[-1] <= 12:  # (N, H, W, 3k): newest frame
        frames = torch.from_numpy(np.ascontiguousarray(views[..., -3:])).permute(0, 3, 1, 2)
    elif views.ndim == 4 and views.shape[1] % 3 == 0 and views.shape[1] <= 12:  # (N, 3k, H, W)
        frames = torch.from_numpy(np.ascontiguousarray(views[:, -3:]))
    else:
        raise DemoValidationError(f"{path}: cost views of shape {views.shape[1:]} are not RGB frames (H, W, 3).")
    if frames.dtype != torch.uint8:
        raise DemoValidationError(f"{path}: cost views are {frames.dtype}, expected uint8 frames (0..255).")
    if img_size is not None and tuple(frames.shape[2:]) != (img_size, img_size):
        resized = F.interpolate(frames.float(), size=(img_size, img_size), mode="bilinear", antialias=True)
        frames = resized.round().clamp(0, 255).to(torch.uint8)
    return frames.contiguous()


def save_checkpoint(path: Path, payload: dict[str, Any]) -> Path:
    """Write the run's state atomically (a kill mid-write keeps the previous checkpoint)."""
    return atomic_write(path, lambda f: torch.save(payload, f))


def _error(parser: argparse.ArgumentParser, message: str) -> None:
    parser.error(message)  # exits with status 2


def main(argv: list[str] | None = None, prog: str = "python -m examples.finetune_encoder") -> Path:
    """Run the command line; return the path of the weights written."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    out, ckpt, device = _check_args(parser, args)
    config = {key: str(getattr(args, key)) if key == "demos" else getattr(args, key) for key in RESUME_KEYS}
    frames = _frames(parser, args).to(device)
    model, optimizer, generator = _build(parser, args, device)
    start, losses = _resume(parser, args, ckpt, config, model, optimizer, generator, device)
    t0 = time.perf_counter()
    _loop(
        args,
        frames,
        model,
        optimizer,
        generator,
        start,
        losses,
        lambda done: save_checkpoint(
            ckpt,
            {
                "format": CHECKPOINT_FORMAT,
                "config": config,
                "step": done,
                "losses": losses,
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "generator": generator.get_state(),
            },
        ),
    )
    weights = {k: v.detach().cpu() for k, v in model.encoder.state_dict().items()}  # torchvision keys, no fc
    atomic_write(out, lambda f: torch.save(weights, f))
    if not args.keep_checkpoint:
        ckpt.unlink(missing_ok=True)
    first, last = (np.mean(losses[:10]), np.mean(losses[-10:])) if losses else (float("nan"), float("nan"))
    print(
        f"wrote {out} ({args.steps} BYOL steps, {len(frames)} frames at {frames.shape[-1]} px, loss "
        f"{first:.4f} (first 10) -> {last:.4f} (last 10), {time.perf_counter() - t0:.0f} s). Use it with: "
        f"--cost-encoder resnet50 --resnet-weights {out}",
        file=sys.stderr,
    )
    return out


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[Path, Path, torch.device]:
    """The weights file, the checkpoint and the device, after checking every flag (exit 2 on bad input)."""
    for name in ("steps", "batch_size", "hidden_dim", "projection_dim", "checkpoint_every"):
        if getattr(args, name) < 1:
            _error(parser, f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.batch_size < 2:
        _error(parser, f"--batch-size must be >= 2 (BatchNorm needs a batch), got {args.batch_size}")
    if args.img_size is not None and args.img_size < 32:
        _error(parser, f"--img-size must be >= 32 (ResNet-50 downsamples 32x), got {args.img_size}")
    if not args.lr > 0 or not 0.0 <= args.tau <= 1.0:
        _error(parser, f"--lr must be > 0 and --tau in [0, 1], got {args.lr} and {args.tau}")
    if not 0.0 < args.crop_min_scale <= 1.0 or not 0.0 <= args.flip_prob <= 1.0:
        _error(
            parser,
            f"--crop-min-scale must lie in (0, 1] and --flip-prob in [0, 1], got {args.crop_min_scale} and "
            f"{args.flip_prob}",
        )
    if args.resume and args.overwrite:
        _error(parser, "--resume and --overwrite exclude each other")
    if args.init not in ("imagenet", "random") and not Path(args.init).is_file():
        _error(parser, f"--init: no such weights file {args.init}; pass 'imagenet', 'random' or an existing .pth")
    try:
        out = check_writable_file(args.out)
    except ValueError as err:
        _error(parser, f"--out: {err} Choose another --out.")
    ckpt = checkpoint_path(out)
    if ckpt.exists() and not (args.resume or args.overwrite):
        _error(parser, f"{ckpt} exists (an unfinished run): pass --resume to continue it or --overwrite to restart")
    auto = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(auto if args.device == "auto" else args.device)
    except (RuntimeError, ValueError) as err:
        _error(parser, f"--device {args.device!r}: {err}. Use --device auto, cpu, cuda or cuda:N.")
    return out, ckpt, device


def _frames(parser: argparse.ArgumentParser, args: argparse.Namespace) -> torch.Tensor:
    """The demos' cost-view frames, at least a batch of them."""
    try:
        frames = load_frames(args.demos, args.img_size)
    except (FileNotFoundError, DemoValidationError) as err:
        _error(parser, f"--demos: {err}")
    if len(frames) < args.batch_size:
        _error(
            parser,
            f"--demos: only {len(frames)} frames for --batch-size {args.batch_size}: lower --batch-size or "
            "record more demos.",
        )
    return frames


def _build(
    parser: argparse.ArgumentParser, args: argparse.Namespace, device: torch.device
) -> tuple[BYOL, torch.optim.Optimizer, torch.Generator]:
    """BYOL around a ResNet-50 trunk (``--init``), its optimizer and the generator of batches and views."""
    torch.manual_seed(args.seed)
    if args.init == "random":
        trunk = ResNet50Trunk()  # torchvision's initialisation: the "random" start
    else:
        try:
            state = resnet50_state_dict(args.init, progress=not args.no_progress)
            trunk = ResNet50Trunk(width=resnet50_width(state))  # the file's width (64: ResNet-50)
            trunk.load_torchvision_state_dict(state)
        except WeightsUnavailableError as err:
            _error(parser, f"--init imagenet: {err} For this command: --init random or --init /path/to/resnet50.pth.")
        except (FileNotFoundError, RuntimeError) as err:
            _error(parser, f"--init: {err}")
    model = BYOL(trunk, trunk.feature_channels, hidden_dim=args.hidden_dim, projection_dim=args.projection_dim)
    model.to(device)
    model.train()
    optimizer = torch.optim.AdamW(model.online_parameters(), lr=args.lr, weight_decay=args.weight_decay)
    return model, optimizer, torch.Generator(device=device).manual_seed(args.seed)


def _resume(
    parser: argparse.ArgumentParser,
    args: argparse.Namespace,
    ckpt: Path,
    config: dict[str, Any],
    model: BYOL,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
    device: torch.device,
) -> tuple[int, list[float]]:
    """With ``--resume`` and a checkpoint of the same options: its step and losses, the state restored."""
    if not args.resume:
        return 0, []
    if not ckpt.exists():
        print(f"--resume: no checkpoint at {ckpt}, starting at step 0", file=sys.stderr)
        return 0, []
    state = torch.load(ckpt, map_location=device, weights_only=True)
    saved = state.get("config", {})
    changed = [f"--{k.replace('_', '-')} ({saved.get(k)!r} -> {v!r})" for k, v in config.items() if saved.get(k) != v]
    if state.get("format") != CHECKPOINT_FORMAT or changed:
        _error(parser, f"cannot resume {ckpt}: options differ from the checkpoint's: {', '.join(changed)}")
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    generator.set_state(state["generator"].cpu())
    start = int(state["step"])
    print(f"resuming {ckpt} at step {start}/{args.steps}", file=sys.stderr)
    return start, list(state["losses"])


def _loop(
    args: argparse.Namespace,
    frames: torch.Tensor,
    model: BYOL,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
    start: int,
    losses: list[float],
    checkpoint: Callable[[int], Any],
) -> None:
    """BYOL steps ``start`` .. ``--steps`` (losses appended), a checkpoint every ``--checkpoint-every``."""
    crop_scale = (args.crop_min_scale, 1.0)
    bar = tqdm(range(start, args.steps), initial=start, total=args.steps, desc="BYOL", disable=args.no_progress)
    for step in bar:
        index = torch.randperm(len(frames), generator=generator, device=frames.device)[: args.batch_size]
        x = frames[index].float() / 255.0
        views = [
            augment(x, generator, **view, crop_scale=crop_scale, flip_prob=args.flip_prob) for view in (VIEW1, VIEW2)
        ]
        loss = model.loss(*views)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        model.update_target(target_decay(step, args.steps, args.tau))
        losses.append(float(loss.detach()))
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
        done = step + 1
        if done % args.checkpoint_every == 0 or done == args.steps:
            checkpoint(done)
    bar.close()


def cli() -> None:
    """Console entry point ``ads-finetune-encoder``."""
    main(prog="ads-finetune-encoder")


if __name__ == "__main__":
    main()
