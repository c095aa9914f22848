"""Record expert demonstrations of a Meta-World task with its scripted policy.

The demos go through the same environment as the agent (:func:`make_metaworld_env`: action repeat,
horizon, camera, frame stack), the scripted expert acting on ``info["state"]``. Only successful
episodes are kept. Each demo holds ``T + 1`` observations (reset and after every step); pixel demos
also hold the 224 px cost views of the same frames.

Usage (``ads-demos`` is the same command when the package is installed)::

    python -m examples.generate_demos --task basketball-v3 --num-demos 10 --obs state \\
        --out demos/basketball-v3.npz [--seed 0] [--fast-render]

The output path is checked before anything is recorded (a usage error when a file stands where a
folder is needed, the path is a folder, or the folder is not writable).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from ads_wrappers.atomic import check_writable_file
from ads_wrappers.demos import AttemptsExhaustedError, DemoCollectionError, DemoSet
from ads_wrappers.envs.metaworld import (
    OBS_TYPES,
    MetaWorldSettings,
    ObsType,
    make_metaworld_env,
    metaworld_cost_view,
    metaworld_state_view,
)
from ads_wrappers.envs.metaworld_tasks import expert_policy, list_tasks, task_spec

from .common import CliParser, int_arg, seed_arg

__all__ = [
    "build_parser",
    "check_demo_file",
    "cli",
    "cost_view_kind",
    "default_fast_render",
    "demo_cost_view_kind",
    "demo_path",
    "generate_demos",
    "main",
]


def generate_demos(
    task: str,
    num_demos: int = 10,
    obs_type: ObsType = "state",
    seed: int | None = 0,
    *,
    settings: MetaWorldSettings | None = None,
    cost_views: bool | str | None = None,
    max_attempts: int | None = None,
    progress: bool = True,
    **overrides: Any,
) -> DemoSet:
    """Collect ``num_demos`` successful scripted-expert episodes of ``task``.

    :param task: Meta-World v3 task name, e.g. ``"basketball-v3"``
    :param num_demos: number of demos to keep
    :param obs_type: ``"state"`` or ``"pixels"``
    :param seed: episode ``a`` (kept or not) resets with ``seed + a``; ``None``: unseeded
    :param settings: the environment settings (:class:`MetaWorldSettings`: action repeat, episode
        length, camera, frame sizes, frame stack, fast rendering; the agent must use the same)
    :param cost_views: record 224 px cost views (default: for pixel observations only); ``"state"``: record the
        simulator's state of every frame as the cost view instead (for ``--cost-encoder state``)
    :param max_attempts: episodes to try at most (default ``5 * num_demos``)
    :param progress: show a progress bar
    :param overrides: fields of :class:`MetaWorldSettings` to replace, e.g. ``fast_render=True``
    :return: the demos, with metadata describing the environment
    :raises ValueError: for an unknown task or obs_type
    """
    task_spec(task)
    if obs_type not in OBS_TYPES:
        raise ValueError(f"Unknown obs_type {obs_type!r}; expected one of {list(OBS_TYPES)}.")
    kind = cost_view_kind(obs_type, cost_views)
    settings = dataclasses.replace(settings or MetaWorldSettings(), **overrides).for_task(task)
    env = make_metaworld_env(task, obs_type, seed=seed, settings=settings, render_cost_view=kind == "render")
    try:
        demos = DemoSet.from_policy(
            env,
            expert_policy(task),
            num_demos,
            max_attempts=max_attempts,
            policy_obs_key="state",
            cost_view={"render": metaworld_cost_view, "state": metaworld_state_view, None: None}[kind],
            seed=seed,
            progress=progress,
            metadata=_metadata(task, obs_type, env.max_agent_steps, kind, settings),
        )
    finally:
        env.close()
    return demos


def cost_view_kind(obs_type: str, cost_views: bool | str | None) -> str | None:
    """What demos record as cost views: ``"render"`` (224 px images), ``"state"`` (the simulator's states) or
    ``None``; ``cost_views=None`` is ``"render"`` for pixel observations, else ``None``."""
    if cost_views == "state":
        return "state"
    if cost_views is None:
        return "render" if obs_type == "pixels" else None
    if isinstance(cost_views, bool):
        return "render" if cost_views else None
    raise ValueError(f"cost_views is True, False, None or 'state', got {cost_views!r}.")


def demo_cost_view_kind(metadata: dict) -> str | None:
    """The kind of cost views a demo file holds, from its metadata (files before ``"cost_view_kind"``: renders)."""
    if "cost_view_kind" in metadata:
        return metadata["cost_view_kind"]
    return "render" if metadata.get("cost_views") else None


def _metadata(task: str, obs_type: str, horizon: int, kind: str | None, settings: MetaWorldSettings) -> dict:
    """Metadata stored with the demos (what is needed to rebuild the same environment)."""
    return {
        "task": task,
        "obs_type": obs_type,
        "horizon": horizon,
        "cost_views": kind is not None,
        "cost_view_kind": kind,
        "policy": "metaworld.policies.ENV_POLICY_MAP",
        "suite": "metaworld-v3",
        **settings.as_dict(),
    }


def check_demo_file(path: str | Path) -> Path:
    """``path`` if it can name a demo file: not a folder, and ending in ``.npz`` (else numpy would write
    and read ``PATH.npz``, beside what was named).

    :raises ValueError: naming the problem and the fix
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not a demo file: name the .npz file, e.g. {path / 'TASK-OBS.npz'}.")
    if path.suffix != ".npz":
        raise ValueError(f"{path} does not end in .npz (numpy would use {path}.npz instead): name the file FILE.npz.")
    return path


def demo_path(path: str | Path) -> Path:
    """``path`` checked to name a demo file (:func:`check_demo_file`) that can be written (:func:`check_writable_file`).

    :raises ValueError: naming what is wrong (callers add which option to change)
    """
    return check_writable_file(check_demo_file(path))


def default_fast_render() -> bool:
    """Fast rendering unless a CUDA GPU is present (without one, MuJoCo renders in software)."""
    import torch

    return not torch.cuda.is_available()


def build_parser(prog: str = "python -m examples.generate_demos") -> CliParser:
    """Command-line parser of this script; its errors are one line, exit status 2."""
    parser = CliParser(
        prog=prog,
        description="Record expert demonstrations: of a Meta-World v3 task by its scripted expert (--task), or "
        "of any Gymnasium env by your policy (--env with --policy: an SB3 zip or module:function).",
    )
    parser.add_argument("--task", default=None, help="Meta-World v3 task, e.g. basketball-v3 (or --env)")
    parser.add_argument("--env", default=None, help="a registered Gymnasium env id instead of --task, e.g. Reacher-v5")
    parser.add_argument("--env-kwargs", default=None, help="with --env: a JSON object passed to gymnasium.make")
    parser.add_argument(
        "--policy",
        default=None,
        help="with --env: the expert, an SB3 model zip (MODEL.zip[:td3], e.g. trained by the RL Zoo; it is "
        "unpickled, so only a file you trust) or module:function taking an observation",
    )
    parser.add_argument("--action-repeat", type=int_arg(1), default=1, help="with --env: env steps per action")
    parser.add_argument(
        "--require-success",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with --env: keep only episodes whose info reports success (default: when the env reports it)",
    )
    parser.add_argument("--num-demos", type=int_arg(1), default=10)
    parser.add_argument("--obs", choices=OBS_TYPES, default="state", help="observation type")
    parser.add_argument("--out", type=Path, default=None, help="output .npz (default demos/<task>-<obs>.npz)")
    parser.add_argument("--seed", type=seed_arg, default=0, help="episode a resets with seed + a")
    parser.add_argument(
        "--fast-render",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="render without shadows / reflections / multisampling (default: on without a CUDA GPU; "
        "the agent must use the same setting)",
    )
    parser.add_argument("--episode-length", type=int_arg(1), default=None, help="env steps (default: task's)")
    parser.add_argument("--camera", default=None, help="camera (default: task's)")
    parser.add_argument("--max-attempts", type=int_arg(1), default=None, help="episodes to try (default 5 x num-demos)")
    parser.add_argument(
        "--cost-views",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="record 224 px cost views (default: with --obs pixels only)",
    )
    parser.add_argument(
        "--state-views",
        action="store_true",
        help="record the simulator's state of every frame as the cost view, for pixel runs with "
        "--cost-encoder state (instead of 224 px renders)",
    )
    parser.add_argument("--compress", action="store_true", help="write a compressed .npz")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def attempts_summary(err: AttemptsExhaustedError) -> str:
    """What the scripted expert achieved before it ran out of attempts (for the command lines' messages)."""
    rate = err.successes / err.attempts if err.attempts else 0.0
    return (
        f"the scripted expert succeeded in {err.successes} of {err.attempts} episodes ({rate:.0%}), "
        f"so only {err.kept} of {err.wanted} demos were kept"
    )


def _record(args: argparse.Namespace, parser: CliParser) -> DemoSet:
    """The demos the parsed ``args`` ask for; bad settings and too few successes exit with a one-line error."""
    if args.state_views and args.cost_views:
        parser.fail("--state-views records states as the cost views, --cost-views 224 px renders: give one")
    try:
        return generate_demos(
            args.task,
            args.num_demos,
            args.obs,
            args.seed,
            fast_render=default_fast_render() if args.fast_render is None else args.fast_render,
            episode_length=args.episode_length,
            camera=args.camera,
            cost_views="state" if args.state_views else args.cost_views,
            max_attempts=args.max_attempts,
            progress=not args.no_progress,
        )
    except AttemptsExhaustedError as err:
        parser.fail(f"{attempts_summary(err)}: raise --max-attempts (default 5 x --num-demos) or lower --num-demos.")
    except ValueError as err:  # bad camera / episode length
        parser.fail(err)


def _reports_success(env: Any, seed: int) -> bool:
    """Whether one step of ``env`` (a random action after a reset) reports ``info["success"]``."""
    env.reset(seed=seed)
    info = env.step(env.action_space.sample())[-1]
    return "success" in info


def record_gym_demos(args: argparse.Namespace, parser: CliParser) -> DemoSet:
    """Demos of ``--env`` from ``--policy`` (any Gymnasium env with Box state observations; with ``--obs pixels``
    the observations are its render, :class:`~examples.gym_envs.PixelObservation`, and the policy reads the
    state in ``info["state"]``)."""
    from .gym_envs import load_policy, make_gym_env, parse_env_kwargs

    if args.policy is None:
        parser.fail("--env needs --policy: an SB3 model zip (MODEL.zip[:algo]) or module:function")
    settings = MetaWorldSettings()  # the pixel layout every run uses by default (84 px, 3 frames)
    pixels = (settings.img_size, settings.frame_stack) if args.obs == "pixels" else None
    try:
        kwargs = parse_env_kwargs(args.env_kwargs)
        env = make_gym_env(args.env, kwargs, args.seed, args.action_repeat, args.episode_length, pixels=pixels)
        policy = load_policy(args.policy, env)
    except ValueError as err:
        parser.fail(err)
    required = _reports_success(env, args.seed) if args.require_success is None else args.require_success
    meta = {
        "task": args.env,
        "obs_type": args.obs,
        "action_repeat": args.action_repeat,
        "suite": "gymnasium",
        "env_kwargs": kwargs,
        "policy": args.policy,
    }
    if pixels is not None:
        meta.update(img_size=pixels[0], frame_stack=pixels[1])
    try:
        demos = DemoSet.from_policy(
            env,
            policy,
            args.num_demos,
            max_attempts=args.max_attempts,
            require_success=required,
            seed=args.seed,
            progress=not args.no_progress,
            metadata=meta,
            policy_obs_key="state" if pixels else None,
        )
    except AttemptsExhaustedError as err:
        parser.fail(f"{attempts_summary(err)}: raise --max-attempts (default 5 x --num-demos) or lower --num-demos.")
    except (DemoCollectionError, ValueError) as err:
        parser.fail(err)
    return demos


def main(argv: list[str] | None = None, prog: str = "python -m examples.generate_demos") -> Path:
    """Run the command line; return the path written. Bad input exits with status 2 and a one-line message."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if (args.task is None) == (args.env is None):
        parser.fail("give exactly one of --task (a Meta-World task) or --env (any Gymnasium env id)")
    if args.env is None:
        try:
            task_spec(args.task)
        except ValueError as error:
            parser.fail(f"{error} ({len(list_tasks())} tasks known, see ads_wrappers.envs.list_tasks())")
    try:  # before recording: a bad --out must not cost the recording
        name = args.task or args.env
        out = demo_path(args.out if args.out is not None else Path("demos") / f"{name}-{args.obs}.npz")
    except ValueError as error:
        parser.fail(f"--out: {error} Choose another --out.")
    demos = _record(args, parser) if args.env is None else record_gym_demos(args, parser)
    try:
        path = demos.save(out, compressed=args.compress)
    except OSError as error:
        parser.fail(f"--out: cannot write {out} ({error}): choose another --out.")
    meta = demos.metadata
    rate = meta.get("success_rate")
    rate_text = f"success rate {rate:.0%}" if isinstance(rate, float | int) else "success not reported by the env"
    print(
        f"saved {len(demos)} demos of {args.task or args.env} ({args.obs}, {demos.lengths[0]} frames each, "
        f"{rate_text} over {meta.get('attempts')} episodes) to {path}",
        file=sys.stderr,
    )
    return path


def cli() -> None:
    """Console entry point ``ads-demos``."""
    main(prog="ads-demos")


if __name__ == "__main__":
    main()
