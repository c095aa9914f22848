"""The demos of an ``examples.train`` run: loaded, or recorded by the scripted expert and saved, then checked.

:func:`load_demos` refuses demos recorded for another task, observation type or environment setting
(and says how to get fitting ones, :func:`demo_fix`); :func:`check_same_demos` refuses, on resume,
demos other than those the run started with.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from ads_wrappers.demo_checks import DemoValidationError
from ads_wrappers.demos import AttemptsExhaustedError, DemoSet
from ads_wrappers.envs.metaworld import MetaWorldSettings

from .generate_demos import attempts_summary, demo_cost_view_kind, generate_demos
from .generate_demos import demo_path as checked_demo_path
from .run_spec import RunSpec, TrainError, demo_file

__all__ = ["check_demo_metadata", "check_same_demos", "demo_fix", "gym_demo_command", "load_demos", "record_command"]


def record_command(spec: RunSpec, path: Path) -> str | None:
    """The ``examples.generate_demos`` command that records demos fit for this run into ``path``
    (``None`` when the run needs a setting that command has no flag for, e.g. ``--action-repeat 4``)."""
    defaults = MetaWorldSettings()
    view, pixels = spec.uses_cost_view, spec.obs == "pixels"
    if (
        spec.action_repeat != defaults.action_repeat
        or (pixels and (spec.img_size, spec.frame_stack) != (defaults.img_size, defaults.frame_stack))
        or (view and spec.cost_view_size != defaults.cost_view_size)
    ):
        return None
    command = f"python -m examples.generate_demos --task {spec.task} --obs {spec.obs} --num-demos {spec.num_demos}"
    command += f" --episode-length {spec.episode_length}"
    if pixels or view:
        command += f" --camera {spec.camera} {'--fast-render' if spec.fast_render else '--no-fast-render'}"
    if view and not pixels:
        command += " --cost-views"
    if spec.cost_view_kind == "state":
        command += " --state-views"
    return f"{command} --out {path}"


def demo_fix(spec: RunSpec, path: Path) -> str:
    """How to get demos that fit the run, true for the path in use: a default path is recorded again by the
    expert once deleted; an explicit ``--demos`` file is recorded with ``examples.generate_demos``."""
    fits = f"demos of {spec.task} ({spec.obs}) recorded with this run's settings"
    if spec.demos is None:
        return f"Pass --demos with {fits}, or delete {path}: the scripted expert then records new ones there."
    command = record_command(spec, path)
    if command is None:
        return f"Pass --demos with {fits}, or omit --demos: the scripted expert then records them in --demo-dir."
    return f"Pass --demos with {fits}, or record new ones with {command}."


def check_demo_metadata(demos: DemoSet, path: Path, spec: RunSpec) -> None:
    """Refuse demos recorded for another task, observation type or environment setting."""
    meta = demos.metadata
    if spec.env is not None:
        return _check_gym_demo_metadata(demos, path, spec)
    hint = demo_fix(spec, path)
    for key, wanted in (("task", spec.task), ("obs_type", spec.obs)):
        if key not in meta:
            raise TrainError(f"Demos {path} have no {key!r} in their metadata, so they cannot be checked. {hint}")
        if meta[key] != wanted:
            raise TrainError(f"Demos {path} were recorded for {key} {meta[key]!r}, not {wanted!r}. {hint}")
    settings = spec.env_settings.as_dict()
    keys = ["action_repeat", "episode_length"]
    if spec.obs == "pixels":
        keys += ["img_size", "frame_stack", "camera", "fast_render"]
    if spec.uses_cost_view:
        keys += ["cost_view_size", "camera", "fast_render"]
        if demos.cost_views is None or demo_cost_view_kind(meta) == "state":
            raise TrainError(f"Demos {path} hold no cost views, which the {spec.cost_encoder} cost needs. {hint}")
    if spec.cost_view_kind == "state" and (demos.cost_views is None or demo_cost_view_kind(meta) != "state"):
        raise TrainError(
            f"Demos {path} hold no simulator states (cost views of kind 'state'), which --cost-encoder state "
            f"compares. {hint}"
        )
    diffs = [
        f"{key}={meta[key]!r} (run: {settings[key]!r})"
        for key in dict.fromkeys(keys)
        if key in meta and meta[key] != settings[key]
    ]
    if diffs:
        raise TrainError(f"Demos {path} were recorded with other environment settings: {', '.join(diffs)}. {hint}")
    if len(demos) < spec.num_demos:
        raise TrainError(
            f"Demos {path} hold {len(demos)} demos, fewer than --num-demos {spec.num_demos}: pass --num-demos "
            f"{len(demos)} to train on all of them. {hint}"
        )


def gym_demo_command(spec: RunSpec, path: Path) -> str:
    """How to record demos for an ``--env`` run: the ``ads-demos`` command (it records pixels at the default
    84 px and 3 frames only)."""
    if spec.obs == "pixels" and (spec.img_size, spec.frame_stack) != (84, 3):
        return (
            f"DemoSet.from_policy on make_gym_env(..., pixels=({spec.img_size}, {spec.frame_stack})) "
            "(ads-demos records 84 px and 3 frames only), or run with the default --img-size and --frame-stack"
        )
    kwargs = f" --env-kwargs '{spec.env_kwargs}'" if spec.env_kwargs else ""
    repeat = f" --action-repeat {spec.action_repeat}" if spec.action_repeat != 1 else ""
    obs = " --obs pixels" if spec.obs == "pixels" else ""
    return f"ads-demos --env {spec.env}{kwargs}{repeat}{obs} --policy MODEL.zip|module:function --out {path}"


def _check_gym_demo_metadata(demos: DemoSet, path: Path, spec: RunSpec) -> None:
    meta, hint = demos.metadata, f"Record demos of this env with {gym_demo_command(spec, path)}."
    wanted_keys = [("task", spec.env), ("obs_type", spec.obs), ("action_repeat", spec.action_repeat)]
    if spec.obs == "pixels":
        wanted_keys += [("img_size", spec.img_size), ("frame_stack", spec.frame_stack)]
    for key, wanted in wanted_keys:
        if key in meta and meta[key] != wanted:
            raise TrainError(f"Demos {path} were recorded with {key} {meta[key]!r}, not {wanted!r}. {hint}")
    if len(demos) < spec.num_demos:
        raise TrainError(
            f"Demos {path} hold {len(demos)} demos, fewer than --num-demos {spec.num_demos}: pass --num-demos "
            f"{len(demos)} to train on all of them, or record more: {gym_demo_command(spec, path)}."
        )


def _record_demos(spec: RunSpec, path: Path) -> DemoSet:
    """Record the run's demos with the scripted expert and save them at ``path`` (the default demo file)."""
    try:  # before recording: a demo folder that cannot be written must not cost the recording
        checked_demo_path(path)
    except ValueError as err:
        raise TrainError(f"{err} Choose another --demo-dir.") from None
    if spec.progress:
        print(f"recording {spec.num_demos} demos of {spec.task} ({spec.obs}) -> {path}", file=sys.stderr)
    try:
        demos = generate_demos(
            spec.task,
            spec.num_demos,
            spec.obs,
            spec.demo_seed,
            settings=spec.env_settings,
            cost_views="state" if spec.cost_view_kind == "state" else spec.uses_cost_view,
            progress=spec.progress,
        )
        demos.save(path)
    except AttemptsExhaustedError as err:
        raise TrainError(
            f"Cannot record the demos: {attempts_summary(err)}. Record them with more attempts (python -m "
            "examples.generate_demos ... --max-attempts N --out FILE.npz) and pass --demos FILE.npz, or lower "
            "--num-demos."
        ) from None
    except OSError as err:
        raise TrainError(f"Cannot save the recorded demos to {path} ({err}): choose another --demo-dir.") from None
    return demos


def load_demos(spec: RunSpec) -> tuple[DemoSet, Path]:
    """Load (or record and save) the demos, check them; returns ``(DemoSet of num_demos, path)``."""
    path = demo_file(spec)
    if path.exists() and not path.is_file():  # a FIFO, a device, a socket: never read, never written over
        raise TrainError(f"Demo file {path} is not a regular file: pass a .npz file saved by DemoSet.save.")
    if path.is_file():
        try:
            demos = DemoSet.load(path)
        except DemoValidationError as err:
            raise TrainError(f"{err} {demo_fix(spec, path)}") from None
    elif spec.env is not None:
        raise TrainError(
            f"Demo file {path} does not exist: an --env run has no scripted expert; record demos with "
            f"{gym_demo_command(spec, path)}"
        )
    elif spec.demos is not None:
        raise TrainError(f"Demo file {path} does not exist (--demos). Omit --demos to record demos on the fly.")
    else:
        demos = _record_demos(spec, path)
    check_demo_metadata(demos, path, spec)
    if len(demos) > spec.num_demos:
        demos = DemoSet(
            demos.observations[: spec.num_demos],
            None if demos.cost_views is None else demos.cost_views[: spec.num_demos],
            demos.metadata,
        )
    return demos, path


def check_same_demos(saved_config: dict[str, Any] | None, path: Path, digest: str, directory: Path) -> None:
    """On ``--resume``, refuse demos other than those the run started with."""
    saved = (saved_config or {}).get("demos", {}).get("sha256")
    if saved not in (None, digest):
        raise TrainError(
            f"--resume: the demos {path} differ from those the run in {directory} was started with "
            f"(sha256 {saved[:12]}..., now {digest[:12]}...)."
        )
