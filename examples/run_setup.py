"""Setup and validation of ``examples.train``: everything that runs before the first training step.

Argument resolution and checks (:func:`resolve_args`, :func:`resolve_device`, :func:`prepare_run_dir`),
the demos (:func:`load_demos`: loaded, or recorded and saved, then checked against the run), the cost
encoder, the environments (:func:`make_envs`), the learner's class and hyperparameters
(:func:`algo`, :func:`hyperparams`) and the run's ``config.json`` (:func:`run_config`). Bad input
raises :class:`TrainError` before anything is trained.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from ads_wrappers import ADSRewardWrapper
from ads_wrappers.demo_checks import DemoValidationError
from ads_wrappers.demos import AttemptsExhaustedError, DemoSet
from ads_wrappers.encoders import IdentityEncoder, R3MEncoder, ResNet50Encoder, WeightsUnavailableError
from ads_wrappers.envs.metaworld import MetaWorldSettings, make_metaworld_env, metaworld_cost_view
from ads_wrappers.envs.metaworld_tasks import task_spec
from sb3_integration.bco import BCO, BCOPolicy
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.drq import DrQSAC, DrQSACPolicy, DrQTD3, DrQTD3Policy
from sb3_integration.frame_buffer import ADSFrameReplayBuffer
from sb3_integration.gaifo import GAIfOReward
from sb3_integration.hyperparams import cpu_state_preset, drq_hyperparams
from sb3_integration.methods import Method, UnknownMethodError
from sb3_integration.methods import parse_method as _registry_parse_method

from .generate_demos import attempts_summary, check_demo_file, default_fast_render, generate_demos
from .generate_demos import demo_path as checked_demo_path
from .gym_envs import make_gym_env, parse_env_kwargs
from .monitor import EVAL_FILE, find_checkpoint

__all__ = [
    "CONFIG_FILE",
    "RESUME_EXEMPT",
    "Method",
    "TrainError",
    "algo",
    "check_writable",
    "cost_metric",
    "demo_file",
    "demo_fix",
    "env_seed",
    "env_settings",
    "file_digest",
    "hyperparams",
    "learner_reward",
    "load_demos",
    "make_encoder",
    "make_envs",
    "method_params",
    "parse_method",
    "prepare_run_dir",
    "record_command",
    "resolve_args",
    "resolve_device",
    "run_config",
    "torch_threads",
    "uses_cost_view",
    "vec_env_class",
    "versions",
]

CONFIG_FILE = "config.json"

#: Settings that may change when resuming (they do not change what is learnt).
RESUME_EXEMPT = frozenset(
    {
        "frames",
        "resume",
        "overwrite",
        "trust_checkpoint",
        "device",
        "checkpoint_freq",
        "torch_threads",
        "progress",
        "demos",
        "demo_dir",
        "logdir",
        "video",
    }
)


class TrainError(ValueError):
    """Bad input detected before any training starts (reported by ``examples.train.main`` as a usage error)."""


# --------------------------------------------------------------------------------------------------
# Methods
# --------------------------------------------------------------------------------------------------
#: one method of every reward x schedule family, by name (any name of the registry works: see parse_method)


def parse_method(name: str) -> Method:
    """The :class:`~sb3_integration.methods.Method` called ``name`` (``<reward>[-<schedule>]``, e.g. ``ot-ads``).

    :raises TrainError: for an unknown name, naming close matches (see :mod:`sb3_integration.methods`)
    """
    try:
        return _registry_parse_method(name)
    except UnknownMethodError as err:
        raise TrainError(str(err)) from None


# --------------------------------------------------------------------------------------------------
# Arguments
# --------------------------------------------------------------------------------------------------
def resolve_args(args: argparse.Namespace) -> argparse.Namespace:
    """Fill defaults that depend on other arguments; validate combinations."""
    if (args.task is None) == (getattr(args, "env", None) is None):
        raise TrainError("give exactly one of --task (a Meta-World task) or --env (any Gymnasium env id)")
    if args.env is not None:
        _resolve_gym_args(args)
    else:
        _resolve_metaworld_args(args)
    parse_method(args.method)
    if args.preset is None:
        args.preset = "paper" if args.obs == "pixels" else "cpu"
    if not 0.0 < args.ads_alpha < 1.0:
        raise TrainError(f"--ads-alpha must lie in (0, 1), got {args.ads_alpha}")
    if not 0.0 <= args.ads_lambda <= 1.0:
        raise TrainError(f"--ads-lambda must lie in [0, 1], got {args.ads_lambda}")
    if args.lr is not None and not args.lr > 0:
        raise TrainError(f"--lr must be positive, got {args.lr}")
    if args.num_demos < 2:
        raise TrainError("--num-demos must be >= 2: the progress recognizer compares demos with each other")
    if args.resume and args.overwrite:
        raise TrainError("--resume and --overwrite exclude each other")
    demo_file(args)  # a --demos folder or a name numpy would change fails before the log directory is made
    return args


def _resolve_metaworld_args(args: argparse.Namespace) -> None:
    try:
        spec = task_spec(args.task)
    except ValueError as err:
        raise TrainError(str(err)) from None
    if args.cost_encoder is None:
        args.cost_encoder = "resnet50" if args.obs == "pixels" else "identity"
    if args.cost_encoder == "r3m" and str(args.resnet_weights).lower() == "imagenet":
        raise TrainError("--cost-encoder r3m needs --resnet-weights /path/to/model.pt (R3M's ResNet-50 checkpoint)")
    if args.env_kwargs is not None:
        raise TrainError("--env-kwargs goes with --env (Meta-World tasks take their settings as flags)")
    if args.action_repeat is None:
        args.action_repeat = 2
    if args.episode_length is None:
        args.episode_length = spec.episode_length
    if args.camera is None:
        args.camera = spec.camera
    if getattr(args, "fast_render", False) is None:
        args.fast_render = default_fast_render()


def _resolve_gym_args(args: argparse.Namespace) -> None:
    """``--env``: state observations of any registered Gymnasium env; the run is named after the env id."""
    import gymnasium as gym

    if args.obs != "pixels" and args.cost_encoder in (None, "identity"):
        args.cost_encoder = "identity"
    else:
        raise TrainError(
            "--env runs state observations with the identity cost (pixels through an env's own render are "
            "not supported yet): drop --obs pixels / --cost-encoder, or use --task for Meta-World pixels"
        )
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
    args.fast_render = False if args.fast_render is None else args.fast_render
    args.video = False  # the final-evaluation GIF renders Meta-World's cameras


def uses_cost_view(args: argparse.Namespace) -> bool:
    """Whether the cost needs the separately rendered cost view (``--cost-view-size``, 224 px).

    Only an image encoder does; the identity cost compares the agent's own observations (states, or
    the newest 84 px frame of a pixel stack), so nothing more is rendered for it.
    """
    return args.cost_encoder != "identity"


def cost_metric(args: argparse.Namespace) -> str:
    """Cosine between image features or raw pixels, Euclidean between states (as the reference code)."""
    return "cosine" if uses_cost_view(args) or args.obs == "pixels" else "euclidean"


def env_settings(args: argparse.Namespace) -> MetaWorldSettings:
    """The environment settings shared by agent and demos."""
    return MetaWorldSettings(
        action_repeat=args.action_repeat,
        episode_length=args.episode_length,
        camera=args.camera,
        img_size=args.img_size,
        frame_stack=args.frame_stack,
        cost_view_size=args.cost_view_size,
        fast_render=args.fast_render,
    )


_ACCELERATORS = ("cuda", "mps", "xpu")  # device types with a torch.<type>.is_available()


def resolve_device(name: str) -> str:
    """The torch device ``--device`` names (``auto``: cuda if available), checked to exist here.

    :raises TrainError: for a malformed name, an unknown or unsupported device type, a device type this
        machine lacks (e.g. ``cuda`` without CUDA) or an index past the devices present
    """
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    usage = "Use --device auto, cpu, cuda or cuda:N."
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError) as err:
        raise TrainError(f"Invalid --device {name!r}: {err}. {usage}") from None
    if device.type == "cpu":
        return name
    if device.type not in _ACCELERATORS:
        raise TrainError(f"--device {name!r}: device type {device.type!r} is not supported here. {usage}")
    backend = getattr(torch, device.type, None) if device.type != "mps" else getattr(torch.backends, "mps", None)
    if backend is None or not backend.is_available():
        no_cuda_build = device.type == "cuda" and not torch.version.cuda
        why = f" (torch {torch.__version__} is built without CUDA)" if no_cuda_build else ""
        raise TrainError(
            f"--device {name!r}: no {device.type.upper()} device is available on this machine{why}. "
            "Use --device cpu (or auto)."
        )
    count = backend.device_count() if hasattr(backend, "device_count") else 1
    if device.index is not None and device.index >= count:
        raise TrainError(
            f"--device {name!r}: this machine has {count} {device.type} device(s), "
            f"{device.type}:0 to {device.type}:{count - 1}. Use one of those, or --device auto."
        )
    return name


@contextlib.contextmanager
def torch_threads(args: argparse.Namespace) -> Iterator[None]:
    """Set torch's CPU threads for the run (``--torch-threads``; default 1 for state runs); restore them after."""
    threads = args.torch_threads if args.torch_threads is not None else (1 if args.obs == "state" else 0)
    previous = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:  # leave the process as found (matters when train() is called in-process, e.g. by tests)
        torch.set_num_threads(previous)


# --------------------------------------------------------------------------------------------------
# Run directory
# --------------------------------------------------------------------------------------------------
def check_writable(directory: Path) -> None:
    """Create ``directory`` and check that files can be written there.

    :raises TrainError: naming the directory and ``--logdir``
    """
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=directory)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise TrainError(
            f"The log directory {directory} is not writable ({type(err).__name__}: {err}): choose another --logdir."
        ) from None


def _comparable(args_dict: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in args_dict.items() if k not in RESUME_EXEMPT}


def args_dict(args: argparse.Namespace) -> dict[str, Any]:
    """The arguments as JSON-ready values (paths as strings)."""
    return {key: str(value) if isinstance(value, Path) else value for key, value in vars(args).items()}


def prepare_run_dir(args: argparse.Namespace, directory: Path) -> dict[str, Any] | None:
    """Check the run directory; for ``--resume`` return the saved config (refusing when it differs)."""
    check_writable(args.logdir)
    config_path = directory / CONFIG_FILE
    if args.resume:
        if not config_path.is_file():
            raise TrainError(f"--resume: {directory} holds no run ({CONFIG_FILE} missing); start it without --resume.")
        saved = json.loads(config_path.read_text())
        old, new = _comparable(saved.get("args", {})), _comparable(args_dict(args))
        diffs = [
            f"--{key.replace('_', '-')}: saved {old.get(key)!r}, now {new.get(key)!r}"
            for key in sorted(set(old) | set(new))
            if old.get(key) != new.get(key)
        ]
        if diffs:
            raise TrainError(
                f"--resume: the settings differ from the run saved in {directory}: "
                + "; ".join(diffs)
                + ". Resume with the same settings, or start a new run (another --logdir/--seed, or --overwrite)."
            )
        if find_checkpoint(directory) is None:
            raise TrainError(
                f"--resume: {directory} has no checkpoint yet (the run stopped before its first one); "
                "restart it with --overwrite."
            )
        return saved
    if config_path.exists() or (directory / EVAL_FILE).exists():
        if not args.overwrite:
            hint = ""
            if config_path.is_file():
                saved_obs = json.loads(config_path.read_text()).get("args", {}).get("obs")
                if saved_obs not in (None, args.obs):
                    hint = f" (it is a {saved_obs} run: runs of another --obs need another --logdir)"
            raise TrainError(
                f"{directory} already holds a run{hint}: pass --resume to continue it or --overwrite to start it again."
            )
    return None


# --------------------------------------------------------------------------------------------------
# Demos
# --------------------------------------------------------------------------------------------------
def file_digest(path: Path) -> str:
    """SHA-256 of a file, in hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def record_command(args: argparse.Namespace, path: Path) -> str | None:
    """The ``examples.generate_demos`` command that records demos fit for this run into ``path``
    (``None`` when the run needs a setting that command has no flag for, e.g. ``--action-repeat 4``)."""
    defaults = MetaWorldSettings()
    view, pixels = uses_cost_view(args), args.obs == "pixels"
    if (
        args.action_repeat != defaults.action_repeat
        or (pixels and (args.img_size, args.frame_stack) != (defaults.img_size, defaults.frame_stack))
        or (view and args.cost_view_size != defaults.cost_view_size)
    ):
        return None
    command = f"python -m examples.generate_demos --task {args.task} --obs {args.obs} --num-demos {args.num_demos}"
    command += f" --episode-length {args.episode_length}"
    if pixels or view:
        command += f" --camera {args.camera} {'--fast-render' if args.fast_render else '--no-fast-render'}"
    if view and not pixels:
        command += " --cost-views"
    return f"{command} --out {path}"


def demo_fix(args: argparse.Namespace, path: Path) -> str:
    """How to get demos that fit the run, true for the path in use: a default path is recorded again by the
    expert once deleted; an explicit ``--demos`` file is recorded with ``examples.generate_demos``."""
    fits = f"demos of {args.task} ({args.obs}) recorded with this run's settings"
    if args.demos is None:
        return f"Pass --demos with {fits}, or delete {path}: the scripted expert then records new ones there."
    command = record_command(args, path)
    if command is None:
        return f"Pass --demos with {fits}, or omit --demos: the scripted expert then records them in --demo-dir."
    return f"Pass --demos with {fits}, or record new ones with {command}."


def check_demo_metadata(demos: DemoSet, path: Path, args: argparse.Namespace) -> None:
    """Refuse demos recorded for another task, observation type or environment setting."""
    meta = demos.metadata
    if args.env is not None:
        return _check_gym_demo_metadata(demos, path, args)
    hint = demo_fix(args, path)
    for key, wanted in (("task", args.task), ("obs_type", args.obs)):
        if key not in meta:
            raise TrainError(f"Demos {path} have no {key!r} in their metadata, so they cannot be checked. {hint}")
        if meta[key] != wanted:
            raise TrainError(f"Demos {path} were recorded for {key} {meta[key]!r}, not {wanted!r}. {hint}")
    settings = env_settings(args).as_dict()
    keys = ["action_repeat", "episode_length"]
    if args.obs == "pixels":
        keys += ["img_size", "frame_stack", "camera", "fast_render"]
    if uses_cost_view(args):
        keys += ["cost_view_size", "camera", "fast_render"]
        if demos.cost_views is None:
            raise TrainError(f"Demos {path} hold no cost views, which the {args.cost_encoder} cost needs. {hint}")
    diffs = [
        f"{key}={meta[key]!r} (run: {settings[key]!r})"
        for key in dict.fromkeys(keys)
        if key in meta and meta[key] != settings[key]
    ]
    if diffs:
        raise TrainError(f"Demos {path} were recorded with other environment settings: {', '.join(diffs)}. {hint}")
    if len(demos) < args.num_demos:
        raise TrainError(f"Demos {path} hold {len(demos)} demos, fewer than --num-demos {args.num_demos}. {hint}")


def gym_demo_command(args: argparse.Namespace, path: Path) -> str:
    """The ``ads-demos`` command that records demos for an ``--env`` run."""
    kwargs = f" --env-kwargs '{args.env_kwargs}'" if args.env_kwargs else ""
    repeat = f" --action-repeat {args.action_repeat}" if args.action_repeat != 1 else ""
    return f"ads-demos --env {args.env}{kwargs}{repeat} --policy MODEL.zip|module:function --out {path}"


def _check_gym_demo_metadata(demos: DemoSet, path: Path, args: argparse.Namespace) -> None:
    meta, hint = demos.metadata, f"Record demos of this env with {gym_demo_command(args, path)}."
    for key, wanted in (("task", args.env), ("obs_type", "state"), ("action_repeat", args.action_repeat)):
        if key in meta and meta[key] != wanted:
            raise TrainError(f"Demos {path} were recorded with {key} {meta[key]!r}, not {wanted!r}. {hint}")
    if len(demos) < args.num_demos:
        raise TrainError(f"Demos {path} hold {len(demos)} demos, fewer than --num-demos {args.num_demos}. {hint}")


def demo_file(args: argparse.Namespace) -> Path:
    """The run's demo file: ``--demos`` (a ``.npz`` file, checked), else ``DEMO_DIR/TASK-OBS.npz``.

    :raises TrainError: for a ``--demos`` folder or a name that does not end in ``.npz``
    """
    if args.demos is None:
        return args.demo_dir / f"{args.task}-{args.obs}.npz"
    try:
        return check_demo_file(args.demos)
    except ValueError as err:
        raise TrainError(f"--demos: {err}") from None


def _record_demos(args: argparse.Namespace, path: Path) -> DemoSet:
    """Record the run's demos with the scripted expert and save them at ``path`` (the default demo file)."""
    try:  # before recording: a demo folder that cannot be written must not cost the recording
        checked_demo_path(path)
    except ValueError as err:
        raise TrainError(f"{err} Choose another --demo-dir.") from None
    if args.progress:
        print(f"recording {args.num_demos} demos of {args.task} ({args.obs}) -> {path}", file=sys.stderr)
    try:
        demos = generate_demos(
            args.task,
            args.num_demos,
            args.obs,
            args.demo_seed,
            settings=env_settings(args),
            cost_views=uses_cost_view(args),
            progress=args.progress,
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


def load_demos(args: argparse.Namespace) -> tuple[DemoSet, Path]:
    """Load (or record and save) the demos, check them; returns ``(DemoSet of num_demos, path)``."""
    path = demo_file(args)
    if path.is_file():
        try:
            demos = DemoSet.load(path)
        except DemoValidationError as err:
            raise TrainError(f"{err} {demo_fix(args, path)}") from None
    elif args.env is not None:
        raise TrainError(
            f"Demo file {path} does not exist: an --env run has no scripted expert; record demos with "
            f"{gym_demo_command(args, path)}"
        )
    elif args.demos is not None:
        raise TrainError(f"Demo file {path} does not exist (--demos). Omit --demos to record demos on the fly.")
    else:
        demos = _record_demos(args, path)
    check_demo_metadata(demos, path, args)
    if len(demos) > args.num_demos:
        demos = DemoSet(
            demos.observations[: args.num_demos],
            None if demos.cost_views is None else demos.cost_views[: args.num_demos],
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


# --------------------------------------------------------------------------------------------------
# Cost encoder and environments
# --------------------------------------------------------------------------------------------------
def make_encoder(args: argparse.Namespace, device: str) -> ResNet50Encoder | IdentityEncoder | None:
    """The cost encoder of ``--cost-encoder`` / ``--resnet-weights`` (``None``: raw state vectors; pixels
    with ``identity``: the newest frame of the stack)."""
    if args.cost_encoder == "identity":
        return IdentityEncoder(last_channels=3) if args.obs == "pixels" else None
    cls = R3MEncoder if args.cost_encoder == "r3m" else ResNet50Encoder
    try:
        return cls(args.resnet_weights, device=device, progress=args.progress)
    except (WeightsUnavailableError, FileNotFoundError, RuntimeError, ValueError) as err:
        raise TrainError(
            f"--resnet-weights {args.resnet_weights}: {err} (or pass --cost-encoder identity to smoke-test "
            "without weights)"
        ) from None


def env_seed(seed: int, index: int, start_steps: int) -> int:
    """Seed of environment ``index`` of a run (re)started at ``start_steps`` agent steps."""
    return (int(seed) * 10_007 + index * 101 + start_steps * 7) % (2**31 - 1)


def _make_vec_env(
    args: argparse.Namespace,
    demos: DemoSet,
    encoder: Any,
    device: str,
    seeds: list[int],
    shared: dict[str, Any],
    training: bool,
) -> DummyVecEnv | SubprocVecEnv:
    view = uses_cost_view(args)
    settings = env_settings(args)
    reward = parse_method(args.method).wrapper_reward  # "none" (zeros, costs only) for learner-side rewards

    def make(seed: int):
        def thunk():
            if args.env is not None:
                env = make_gym_env(args.env, parse_env_kwargs(args.env_kwargs), seed, args.action_repeat,
                                   args.episode_length)  # fmt: skip
            else:
                env = make_metaworld_env(args.task, args.obs, seed=seed, settings=settings, render_cost_view=view)
            wrapper = ADSRewardWrapper(
                Monitor(env),
                demos,
                encoder=encoder,
                cost_view=metaworld_cost_view if view else None,
                metric=cost_metric(args),
                device=device,
                reward=reward,
                rewarder=shared.get("rewarder"),
            )
            shared.setdefault("rewarder", wrapper.rewarder)  # in this process only (not SubprocVecEnv workers)
            return wrapper

        return thunk

    if vec_env_class(args) is SubprocVecEnv and training:
        return SubprocVecEnv([make(seed) for seed in seeds])
    return DummyVecEnv([make(seed) for seed in seeds])


def vec_env_class(args: argparse.Namespace) -> type[DummyVecEnv] | type[SubprocVecEnv]:
    """``--vec-env``: ``auto`` is SubprocVecEnv for pixel runs with several envs (rendering spreads
    over the cores), DummyVecEnv otherwise (state envs step faster than inter-process messages)."""
    choice = getattr(args, "vec_env", "auto")
    if choice == "auto":
        choice = "subproc" if args.obs == "pixels" and args.n_envs > 1 else "dummy"
    return SubprocVecEnv if choice == "subproc" else DummyVecEnv


def make_envs(
    args: argparse.Namespace, demos: DemoSet, demo_path: Path, encoder: Any, device: str, start_steps: int
) -> tuple[DummyVecEnv | SubprocVecEnv, DummyVecEnv]:
    """``(training envs, evaluation env)``: Meta-World wrapped by ``ADSRewardWrapper(Monitor(env), demos)``.

    The method's reward source (``--method``) relabels both; a truncating schedule later shortens the
    training envs' horizon only (through the callback).
    """
    try:
        seeds = [env_seed(args.seed, i, start_steps) for i in range(args.n_envs)]
        shared: dict[str, Any] = {}  # one copy of the demo features per process (train and eval envs)
        venv = _make_vec_env(args, demos, encoder, device, seeds, shared, training=True)
        eval_seed = [env_seed(args.seed, 10_000, start_steps)]
        eval_env = _make_vec_env(args, demos, encoder, device, eval_seed, shared, training=False)
    except ValueError as err:  # e.g. demos that do not fit the observation space
        raise TrainError(f"Cannot build the environment with demos {demo_path}: {err}") from None
    return venv, eval_env


# --------------------------------------------------------------------------------------------------
# Learner
# --------------------------------------------------------------------------------------------------
_PIXEL_CPU = {"buffer_size": 50_000, "batch_size": 128, "policy_kwargs": {"net_arch": [256, 256]}}


def _bco_hyperparams(args: argparse.Namespace) -> dict[str, Any]:
    """BCO(alpha)'s keyword arguments (defaults and sources: :mod:`sb3_integration.bco`), with the overrides.

    ``--learning-starts`` is I_pre (frames of random actions before the first update; default 4000
    frames as the RL learners); the buffer keeps all the agent's data of a state run (pixels: the
    preset's capacity, oldest overwritten first); alpha is BCO's default 0.5.
    """
    total_steps = math.ceil(args.frames / args.action_repeat)
    if args.buffer_size is not None:
        buffer_size = args.buffer_size
    elif args.obs == "state":
        buffer_size = total_steps
    else:
        buffer_size = 150_000 if args.preset == "paper" else _PIXEL_CPU["buffer_size"]
    learning_starts = args.learning_starts if args.learning_starts is not None else 4000
    hidden = list(args.hidden or [256, 256])
    return {
        "pre_demo_steps": max(1, learning_starts // args.action_repeat),
        "alpha": 0.5,
        "learning_rate": args.lr if args.lr is not None else 1e-4,
        "batch_size": args.batch_size if args.batch_size is not None else 256,
        "buffer_size": buffer_size,
        "policy_kwargs": {"net_arch": hidden, "inverse_net_arch": hidden},
        "replay_buffer_class": ADSReplayBuffer,
        "replay_buffer_kwargs": {"n_steps": 1},
    }


def hyperparams(args: argparse.Namespace, venv: Any) -> dict[str, Any]:
    """Keyword arguments of the algorithm: the preset, then the command-line overrides."""
    if parse_method(args.method).learner == "bco":
        return _bco_hyperparams(args)
    if args.preset == "paper":
        params = drq_hyperparams(args.algo, args.obs, env=venv, action_repeat=args.action_repeat)
    elif args.obs == "state":
        params = cpu_state_preset(args.algo, env=venv, action_repeat=args.action_repeat)
    else:
        params = drq_hyperparams(args.algo, "pixels", env=venv, action_repeat=args.action_repeat, **_PIXEL_CPU)
    if args.batch_size is not None:
        params["batch_size"] = args.batch_size
    if args.buffer_size is not None:
        params["buffer_size"] = args.buffer_size
    else:  # the preset's capacity, never more slots than the run stores transitions (nothing is overwritten)
        params["buffer_size"] = min(int(params["buffer_size"]), run_transitions(args))
    if args.hidden is not None:
        params["policy_kwargs"] = {**params.get("policy_kwargs", {}), "net_arch": list(args.hidden)}
    if args.lr is not None:
        params["learning_rate"] = args.lr
    if args.learning_starts is not None:
        params["learning_starts"] = args.learning_starts // args.action_repeat
    if args.train_freq is not None:
        params["train_freq"] = args.train_freq
    if args.gradient_steps is not None:
        params["gradient_steps"] = args.gradient_steps
    # SB3 counts train_freq in steps of the VecEnv, each of which stores n_envs transitions: scale the
    # gradient steps so that the updates per stored transition stay the preset's at any --n-envs
    params["gradient_steps"] = int(params.get("gradient_steps", 1)) * args.n_envs
    n_steps = int(params.pop("n_steps", 3))
    params["replay_buffer_class"] = ADSFrameReplayBuffer if args.obs == "pixels" else ADSReplayBuffer
    params["replay_buffer_kwargs"] = {"n_steps": n_steps}
    return params


def run_transitions(args: argparse.Namespace) -> int:
    """Transitions the run stores: its agent steps summed over envs, rounded up to whole steps of all envs."""
    per_env = math.ceil(math.ceil(args.frames / args.action_repeat) / args.n_envs)
    return max(1, per_env) * args.n_envs


def algo(args: argparse.Namespace) -> tuple[type, Any]:
    """``(algorithm class, policy)`` for the observation type and ``--algo`` (BCO for ``--method bco``)."""
    if parse_method(args.method).learner == "bco":
        return BCO, BCOPolicy
    if args.obs == "pixels":
        return (DrQTD3, DrQTD3Policy) if args.algo == "td3" else (DrQSAC, DrQSACPolicy)
    return (TD3, "MlpPolicy") if args.algo == "td3" else (SAC, "MlpPolicy")


def method_params(method: Method, params: dict[str, Any]) -> dict[str, Any]:
    """``params`` (of :func:`hyperparams`) with what the method fixes: the buffer's reward scale (1 for GAIfO)."""
    if method.reward_scale is None:
        return params
    kwargs = {**params.get("replay_buffer_kwargs", {}), "reward_scale": float(method.reward_scale)}
    return {**params, "replay_buffer_kwargs": kwargs}


def learner_reward(method: Method, demos: DemoSet, params: dict[str, Any]) -> GAIfOReward | None:
    """The learner-side reward of ``method`` (``None`` for wrapper-side rewards such as OT).

    GAIfO: a :class:`~sb3_integration.gaifo.GAIfOReward` whose expert frames are the demos' agent
    observations, with the learner's MLP width (``policy_kwargs["net_arch"]``; Table 1's 1024 by default).
    """
    if not method.learner_side:
        return None
    if method.reward != "gaifo":
        raise TrainError(f"No learner-side reward object is known for {method.reward!r}.")
    net_arch = params.get("policy_kwargs", {}).get("net_arch")
    if isinstance(net_arch, (list, tuple)) and net_arch and all(isinstance(h, int) for h in net_arch):
        return GAIfOReward(list(demos.observations), hidden=tuple(net_arch))
    return GAIfOReward(list(demos.observations))


# --------------------------------------------------------------------------------------------------
# config.json
# --------------------------------------------------------------------------------------------------
#: ``config.json`` "versions" keys and the distributions they name.
_DISTRIBUTIONS = {
    "torch": "torch",
    "stable_baselines3": "stable-baselines3",
    "gymnasium": "gymnasium",
    "metaworld": "metaworld",
    "mujoco": "mujoco",
    "numpy": "numpy",
    "ads_imitation": "ads-imitation",
}


def versions() -> dict[str, str]:
    """Python's version and the installed versions of the packages a run depends on."""
    out = {"python": platform.python_version()}
    for key, distribution in _DISTRIBUTIONS.items():
        try:
            out[key] = importlib.metadata.version(distribution)
        except importlib.metadata.PackageNotFoundError:
            out[key] = "not installed"
    return out


def run_config(
    args: argparse.Namespace,
    method: Method,
    device: str,
    demos: DemoSet,
    demo_path: Path,
    digest: str,
    algo_class: type,
    params: dict[str, Any],
) -> dict[str, Any]:
    """The run's ``config.json``: arguments, method, environment, cost, demos, learner, versions."""
    view = uses_cost_view(args)
    return {
        "args": args_dict(args),
        "method": method.config(),
        "frames_per_agent_step": args.action_repeat,
        "total_agent_steps": math.ceil(args.frames / args.action_repeat),
        "env": env_settings(args).as_dict(),
        "cost": {
            "encoder": args.cost_encoder,
            "input": "cost_view" if view else ("newest_frame" if args.obs == "pixels" else "observation"),
            "metric": cost_metric(args),
        },
        "demos": {"path": str(demo_path), "sha256": digest, "num_demos": len(demos), "lengths": demos.lengths},
        "algo": algo_class.__name__,
        "hyperparameters": params,
        "device": device,
        "versions": versions(),
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
