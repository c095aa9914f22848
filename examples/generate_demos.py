"""Record expert demonstrations of a Meta-World task with its scripted policy.

The demos go through the same environment as the agent (:func:`make_metaworld_env`: action repeat,
horizon, camera, frame stack), the scripted expert acting on ``info["state"]``. Only successful
episodes are kept. Each demo holds ``T + 1`` observations (reset and after every step); pixel demos
also hold the 224 px cost views of the same frames.

Usage::

    python -m examples.generate_demos --task basketball-v3 --num-demos 10 --obs state \\
        --out demos/basketball-v3.npz [--seed 0] [--fast-render]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ads_wrappers.demos import DemoSet
from ads_wrappers.envs.metaworld import (
    OBS_TYPES,
    expert_policy,
    list_tasks,
    make_metaworld_env,
    metaworld_cost_view,
    task_spec,
)


def generate_demos(
    task: str,
    num_demos: int = 10,
    obs_type: str = "state",
    seed: int | None = 0,
    *,
    fast_render: bool = False,
    episode_length: int | None = None,
    camera: str | None = None,
    action_repeat: int = 2,
    img_size: int = 84,
    frame_stack: int = 3,
    cost_view_size: int = 224,
    cost_views: bool | None = None,
    max_attempts: int | None = None,
    progress: bool = True,
) -> DemoSet:
    """Collect ``num_demos`` successful scripted-expert episodes of ``task``.

    :param task: Meta-World v3 task name, e.g. ``"basketball-v3"``
    :param num_demos: number of demos to keep
    :param obs_type: ``"state"`` or ``"pixels"``
    :param seed: episode ``a`` (kept or not) resets with ``seed + a``; ``None``: unseeded
    :param fast_render: render without shadows, reflections and multisampling (the agent must use
        the same setting)
    :param episode_length: episode length in environment steps (default: the task's)
    :param camera: camera name (default: the task's)
    :param action_repeat: environment steps per agent step
    :param img_size: side of the agent frames (pixels)
    :param frame_stack: stacked frames (pixels)
    :param cost_view_size: side of the cost views
    :param cost_views: record cost views (default: for pixel observations only)
    :param max_attempts: episodes to try at most (default ``5 * num_demos``)
    :param progress: show a progress bar
    :return: the demos, with metadata describing the environment
    :raises ValueError: for an unknown task or obs_type
    """
    spec = task_spec(task)
    if obs_type not in OBS_TYPES:
        raise ValueError(f"Unknown obs_type {obs_type!r}; expected one of {list(OBS_TYPES)}.")
    record_views = obs_type == "pixels" if cost_views is None else cost_views
    settings: dict[str, Any] = {
        "action_repeat": action_repeat,
        "episode_length": spec.episode_length if episode_length is None else episode_length,
        "camera": spec.camera if camera is None else camera,
        "img_size": img_size,
        "frame_stack": frame_stack,
        "cost_view_size": cost_view_size,
        "fast_render": fast_render,
    }
    env = make_metaworld_env(task, obs_type, seed=seed, render_cost_view=record_views, **settings)
    try:
        demos = DemoSet.from_policy(
            env,
            expert_policy(task),
            num_demos,
            max_attempts=max_attempts,
            policy_obs_key="state",
            cost_view=metaworld_cost_view if record_views else None,
            seed=seed,
            progress=progress,
            metadata=_metadata(task, obs_type, env.max_agent_steps, record_views, settings),
        )
    finally:
        env.close()
    return demos


def _metadata(task: str, obs_type: str, horizon: int, cost_views: bool, settings: dict[str, Any]) -> dict:
    """Metadata stored with the demos (what is needed to rebuild the same environment)."""
    return {
        "task": task,
        "obs_type": obs_type,
        "horizon": horizon,
        "cost_views": cost_views,
        "policy": "metaworld.policies.ENV_POLICY_MAP",
        "suite": "metaworld-v3",
        **settings,
    }


def build_parser() -> argparse.ArgumentParser:
    """Command-line parser of this script."""
    parser = argparse.ArgumentParser(
        prog="python -m examples.generate_demos",
        description="Record scripted-expert demonstrations of a Meta-World v3 task.",
    )
    parser.add_argument("--task", required=True, help="Meta-World v3 task, e.g. basketball-v3")
    parser.add_argument("--num-demos", type=int, default=10)
    parser.add_argument("--obs", choices=OBS_TYPES, default="state", help="observation type")
    parser.add_argument("--out", type=Path, default=None, help="output .npz (default demos/<task>-<obs>.npz)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fast-render", action="store_true", help="no shadows / reflections / multisampling")
    parser.add_argument("--episode-length", type=int, default=None, help="env steps (default: task's)")
    parser.add_argument("--camera", default=None, help="camera (default: task's)")
    parser.add_argument("--max-attempts", type=int, default=None)
    parser.add_argument(
        "--cost-views",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="record 224 px cost views (default: with --obs pixels only)",
    )
    parser.add_argument("--compress", action="store_true", help="write a compressed .npz")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def main(argv: list[str] | None = None) -> Path:
    """Run the command line; return the path written."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.num_demos < 1:
        parser.error(f"--num-demos must be >= 1, got {args.num_demos}")
    try:
        task_spec(args.task)
    except ValueError as error:
        parser.error(f"{error} ({len(list_tasks())} tasks known, see ads_wrappers.envs.list_tasks())")
    try:
        demos = generate_demos(
            args.task,
            args.num_demos,
            args.obs,
            args.seed,
            fast_render=args.fast_render,
            episode_length=args.episode_length,
            camera=args.camera,
            cost_views=args.cost_views,
            max_attempts=args.max_attempts,
            progress=not args.no_progress,
        )
    except ValueError as error:  # bad camera / episode length
        parser.error(str(error))
    out = args.out if args.out is not None else Path("demos") / f"{args.task}-{args.obs}.npz"
    path = demos.save(out, compressed=args.compress)
    meta = demos.metadata
    print(
        f"saved {len(demos)} demos of {args.task} ({args.obs}, {demos.lengths[0]} frames each, "
        f"success rate {meta['success_rate']:.0%} over {meta['attempts']} episodes) to {path}",
        file=sys.stderr,
    )
    return path


if __name__ == "__main__":
    main()
