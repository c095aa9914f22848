"""One ``examples.train`` run, resolved from its command line once and frozen: :class:`RunSpec`.

:func:`resolve_args` fills what the flags leave open (the cost encoder, the action repeat, the task's
episode length and camera, ``--env``'s settings), refuses combinations that cannot run (bad input
raises :class:`TrainError` before anything is written) and returns the :class:`RunSpec`. Everything
after reads the spec, never the parser's namespace: its fields are the resolved flags, its properties
what follows from them (the method's registry entry, the environment settings shared with the demos,
the cost, the budget in agent steps). ``config.json`` holds :meth:`RunSpec.as_dict` under ``"args"``, its
paths relative to the run directory; :meth:`RunSpec.from_config` reads it back (resume, ``examples.video``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path
from typing import Any

from ads_wrappers.costs import Metric
from ads_wrappers.envs.metaworld import MetaWorldSettings, ObsType
from ads_wrappers.envs.metaworld_subgoals import subgoals_for
from ads_wrappers.envs.metaworld_tasks import task_spec
from ads_wrappers.envs.mujoco_render import METAWORLD_CAMERAS
from ads_wrappers.episodes import DEFAULT_SUBGOAL_KEYS
from ads_wrappers.frames import frames_to_steps
from ads_wrappers.progress import check_alpha
from ads_wrappers.subgoals import SubGoal
from sb3_integration.methods import Method, UnknownMethodError
from sb3_integration.methods import parse_method as _registry_parse_method

from .generate_demos import check_demo_file, default_fast_render
from .gym_envs import load_features, parse_env_kwargs

__all__ = [
    "PATHS_KEY",
    "PATHS_RELATIVE_TO_RUN",
    "RunSpec",
    "TrainError",
    "demo_file",
    "parse_method",
    "relative_path",
    "resolve_args",
]


class TrainError(ValueError):
    """Bad input detected before any training starts (reported by ``examples.train.main`` as a usage error)."""


def parse_method(name: str) -> Method:
    """The :class:`~sb3_integration.methods.Method` called ``name`` (``<reward>[-<schedule>]``, e.g. ``ot-ads``).

    :raises TrainError: for an unknown name, naming close matches (see :mod:`sb3_integration.methods`)
    """
    try:
        return _registry_parse_method(name)
    except UnknownMethodError as err:
        raise TrainError(str(err)) from None


def resolve_args(parsed: argparse.Namespace) -> RunSpec:
    """The run ``parsed`` describes, with the defaults that depend on other flags filled in (``parsed`` is
    left as it is); combinations that cannot run raise :class:`TrainError`."""
    args = argparse.Namespace(**vars(parsed))
    if (args.task is None) == (getattr(args, "env", None) is None):
        raise TrainError("give exactly one of --task (a Meta-World task) or --env (any Gymnasium env id)")
    if args.env is not None:
        _resolve_gym_args(args)
    else:
        _resolve_metaworld_args(args)
    parse_method(args.method)
    if args.preset is None:
        args.preset = "paper" if args.obs == "pixels" else "cpu"
    try:
        check_alpha(args.ads_alpha, "--ads-alpha")
    except ValueError as err:
        raise TrainError(str(err)) from None
    if not 0.0 <= args.ads_lambda <= 1.0:
        raise TrainError(f"--ads-lambda must lie in [0, 1], got {args.ads_lambda}")
    if args.lr is not None and not args.lr > 0:
        raise TrainError(f"--lr must be positive, got {args.lr}")
    if args.num_demos < 2:
        raise TrainError("--num-demos must be >= 2: the progress recognizer compares demos with each other")
    if args.resume and args.overwrite:
        raise TrainError("--resume and --overwrite exclude each other")
    demo_file(args)  # a --demos folder or a name numpy would change fails before the log directory is made
    return RunSpec(**{f.name: getattr(args, f.name) for f in fields(RunSpec)})


def _resolve_metaworld_args(args: argparse.Namespace) -> None:
    try:
        spec = task_spec(args.task)
    except ValueError as err:
        raise TrainError(str(err)) from None
    if args.cost_encoder is None:
        args.cost_encoder = "resnet50" if args.obs == "pixels" else "identity"
    if args.cost_encoder == "state" and args.obs != "pixels":
        raise TrainError(
            "--cost-encoder state compares the simulator's states while the policy sees pixels: it goes with "
            "--obs pixels (a state run compares its states already, with --cost-encoder identity)"
        )
    if args.cost_encoder == "r3m" and str(args.resnet_weights).lower() == "imagenet":
        raise TrainError("--cost-encoder r3m needs --resnet-weights /path/to/model.pt (R3M's ResNet-50 checkpoint)")
    if args.env_kwargs is not None:
        raise TrainError("--env-kwargs goes with --env (Meta-World tasks take their settings as flags)")
    if args.cost_features is not None:
        raise TrainError(
            "--cost-features goes with --env (Meta-World tasks compare their states, or the --cost-encoder "
            "features of the cost view)"
        )
    if args.action_repeat is None:
        args.action_repeat = 2
    if args.episode_length is None:
        args.episode_length = spec.episode_length
    if args.camera is None:
        args.camera = spec.camera
    if args.camera not in METAWORLD_CAMERAS:
        raise TrainError(
            f"--camera {args.camera}: Meta-World has no such camera; use one of {', '.join(METAWORLD_CAMERAS)}"
        )
    if getattr(args, "fast_render", False) is None:
        args.fast_render = default_fast_render()


def cost_features(name: str) -> Callable[[Any], Any]:
    """The function ``--cost-features`` names (:func:`~examples.gym_envs.load_features`).

    :raises TrainError: naming what could not be loaded
    """
    try:
        return load_features(name)
    except ValueError as err:
        raise TrainError(str(err)) from None


def _resolve_gym_args(args: argparse.Namespace) -> None:
    """``--env``: any registered Gymnasium env, state observations or its own render (``--obs pixels``), with
    the identity cost; the run is named after the env id."""
    import gymnasium as gym

    if args.cost_encoder not in (None, "identity"):
        raise TrainError(
            f"--env runs with the identity cost (states, or the newest frame of the pixel stack): --cost-encoder "
            f"{args.cost_encoder} needs a cost view, which only --task (Meta-World) renders; drop --cost-encoder"
        )
    args.cost_encoder = "identity"
    if args.cost_features is not None:
        if args.obs != "state":
            raise TrainError("--cost-features maps state observations: drop it, or use --obs state")
        cost_features(args.cost_features)  # fails before the log directory is made
    try:
        gym.spec(args.env)
        parse_env_kwargs(args.env_kwargs)
    except gym.error.Error as err:
        raise TrainError(f"--env {args.env}: {err}") from None
    except ValueError as err:
        raise TrainError(str(err)) from None
    args.task = args.env
    if args.action_repeat is None:
        args.action_repeat = 1
    _check_gym_episode_length(args, gym.spec(args.env).max_episode_steps)
    args.fast_render = False if args.fast_render is None else args.fast_render
    args.video = False  # the final-evaluation GIF renders Meta-World's cameras


def _check_gym_episode_length(args: argparse.Namespace, env_limit: int | None) -> None:
    """Refuse an ``--env`` run whose episodes would never end (ADS rewards an episode when it ends)."""
    if args.episode_length is None and env_limit is None:
        raise TrainError(
            f"--env {args.env} has no time limit, and ADS rewards an episode only when it ends: pass "
            "--episode-length (env steps per episode, e.g. the length of your demos)"
        )
    if args.episode_length is not None and args.episode_length > args.frames:
        raise TrainError(
            f"--episode-length {args.episode_length} is longer than the whole run (--frames {args.frames}): no "
            "episode would end, and ADS rewards an episode only when it ends; pass an --episode-length up to "
            f"{args.frames} (e.g. the length of your demos) or more --frames"
        )


def demo_file(args: argparse.Namespace | RunSpec) -> Path:
    """The run's demo file: ``--demos`` (a ``.npz`` file, checked), else ``DEMO_DIR/TASK-OBS.npz``.

    :raises TrainError: for a ``--demos`` folder or a name that does not end in ``.npz``
    """
    if args.demos is None:  # pixel demos with states as cost views have a file of their own
        suffix = "-state-cost" if args.cost_encoder == "state" else ""
        return args.demo_dir / f"{args.task}-{args.obs}{suffix}.npz"
    try:
        return check_demo_file(args.demos)
    except ValueError as err:
        raise TrainError(f"--demos: {err}") from None


@dataclass(frozen=True)
class RunSpec:
    """The resolved flags of one run (names and meanings: ``examples.train --help``) and what follows from them."""

    # run
    task: str  #: the Meta-World task, or the ``--env`` id
    env: str | None
    env_kwargs: str | None
    method: str  #: the method's name (its registry entry: :attr:`method_spec`)
    obs: ObsType
    frames: int
    seed: int
    logdir: Path
    resume: bool
    overwrite: bool
    trust_checkpoint: bool
    device: str
    torch_threads: int | None
    progress: bool
    # demonstrations
    demos: Path | None
    demo_dir: Path
    num_demos: int
    demo_seed: int
    # reward and schedule
    cost_encoder: str
    cost_features: str | None
    resnet_weights: str
    ads_lambda: float
    ads_alpha: float
    # learner
    algo: str
    preset: str
    batch_size: int | None
    buffer_size: int | None
    hidden: tuple[int, ...] | None
    lr: float | None
    learning_starts: int | None
    train_freq: int | None
    gradient_steps: int | None
    n_envs: int
    vec_env: str
    # evaluation and checkpoints
    eval_freq: int
    eval_episodes: int
    stop_at_success: float | None
    checkpoint_freq: int
    save_buffer: bool
    # environment
    action_repeat: int
    episode_length: int | None
    camera: str | None
    img_size: int
    frame_stack: int
    cost_view_size: int
    fast_render: bool
    video: bool

    def __post_init__(self) -> None:
        for name in ("logdir", "demo_dir", "demos"):  # from config.json they are strings
            value = getattr(self, name)
            if value is not None and not isinstance(value, Path):
                object.__setattr__(self, name, Path(value))
        if self.hidden is not None:
            object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))

    # ------------------------------------------------------------------ what follows from the flags
    @cached_property
    def method_spec(self) -> Method:
        """The method's registry entry (reward source, schedule, learner)."""
        return parse_method(self.method)

    @property
    def subgoals(self) -> tuple[SubGoal | str, ...]:
        """What each evaluation reports reaching: Meta-World's own flags (``eval.csv``'s ``near_object_rate``,
        ``grasp_rate``; an env without them reports none), then a ``--task``'s real stages
        (:data:`ads_wrappers.envs.metaworld_subgoals.METAWORLD_SUBGOALS`, ``subgoal_<stage>_rate``)."""
        return (*DEFAULT_SUBGOAL_KEYS, *(subgoals_for(self.task) if self.env is None else ()))

    @property
    def uses_cost_view(self) -> bool:
        """Whether the cost needs the separately rendered cost view (``--cost-view-size``, 224 px).

        Only an image encoder does; the identity cost compares the agent's own observations (states, or
        the newest 84 px frame of a pixel stack), and the state cost the simulator's states, so nothing
        more is rendered for them.
        """
        return self.cost_encoder not in ("identity", "state")

    @property
    def cost_view_kind(self) -> str | None:
        """What the cost compares besides the observation: ``"render"`` (the 224 px cost view), ``"state"``
        (the simulator's state, ``--cost-encoder state``: a pixel policy, a state cost) or ``None``."""
        return "render" if self.uses_cost_view else ("state" if self.cost_encoder == "state" else None)

    @property
    def cost_metric(self) -> Metric:
        """Cosine between image features or raw pixels, Euclidean between states (as the reference code)."""
        if self.cost_encoder == "state":
            return "euclidean"
        return "cosine" if self.uses_cost_view or self.obs == "pixels" else "euclidean"

    @cached_property
    def env_settings(self) -> MetaWorldSettings:
        """The environment settings shared by agent and demos."""
        return MetaWorldSettings(
            action_repeat=self.action_repeat,
            episode_length=self.episode_length,
            camera=self.camera,
            img_size=self.img_size,
            frame_stack=self.frame_stack,
            cost_view_size=self.cost_view_size,
            fast_render=self.fast_render,
        )

    @property
    def total_steps(self) -> int:
        """The budget in agent steps (``--frames`` are environment frames; rounded up, :func:`frames_to_steps`)."""
        return frames_to_steps(self.frames, self.action_repeat)

    @property
    def eval_freq_steps(self) -> int:
        """Agent steps between evaluations (``--eval-freq`` frames, rounded up as the budget)."""
        return frames_to_steps(self.eval_freq, self.action_repeat)

    # ------------------------------------------------------------------ config.json
    def as_dict(self, relative_to: Path | None = None) -> dict[str, Any]:
        """The flags as JSON values (``hidden`` as a list, paths as strings): ``config.json``'s ``"args"``.

        :param relative_to: write the paths relative to this directory (the run's: a run directory that is
            moved or shared keeps no machine's absolute paths)
        """
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Path):
                value = relative_path(value, relative_to) if relative_to is not None else str(value)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_config(cls, args: dict[str, Any], base: Path | None = None, **changes: Any) -> RunSpec:
        """The spec a run's ``config.json`` ``"args"`` describe (flags added since it was written get their
        defaults: ``_ADDED_LATER``), with ``changes`` applied.

        :param base: the directory relative paths are relative to (the run directory)
        :raises TrainError: when a flag is missing or unknown
        """
        values = {**_ADDED_LATER, **args}
        if base is not None:
            for name in _PATHS:
                if values.get(name) is not None:
                    values[name] = Path(base) / values[name]  # an absolute path stays as it is
        names = {f.name for f in fields(cls)}
        missing, unknown = sorted(names - set(values)), sorted(set(values) - names)
        if missing or unknown:
            raise TrainError(
                f"config.json: the run's settings miss {missing} and have unknown {unknown}: it was not written "
                "by this version of examples.train."
            )
        return dataclasses.replace(cls(**values), **changes)


_PATHS = ("logdir", "demo_dir", "demos")
#: ``config.json``'s mark that its paths are relative to the run directory (written since 0.3; older
#: configs hold absolute paths, or paths relative to the working directory the run was started from)
PATHS_KEY, PATHS_RELATIVE_TO_RUN = "paths_relative_to", "run"


def relative_path(path: Path, start: Path) -> str:
    """``path`` relative to the directory ``start`` (``..`` where needed, symlinks resolved first, as the OS
    resolves them before it applies ``..``), as ``config.json`` records it."""
    return os.path.relpath(Path(path).resolve(), Path(start).resolve())


#: flags newer than some saved runs, with the value that reproduces those runs
_ADDED_LATER: dict[str, Any] = {
    "stop_at_success": None,
    "cost_features": None,
    "env": None,
    "env_kwargs": None,
    "trust_checkpoint": False,
    "train_freq": None,
    "gradient_steps": None,
    "vec_env": "dummy",  # every run was a DummyVecEnv before --vec-env
    "video": True,
}
