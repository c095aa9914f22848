"""What an ``examples.train`` run is built from, once its arguments are resolved (:mod:`examples.run_spec`).

The device (:func:`resolve_device`) and torch threads, the cost encoder (:func:`make_encoder`), the
training and evaluation environments (:func:`make_envs`), the learner's class and hyperparameters
(:func:`algo`, :func:`hyperparams`, GAIfO's :func:`learner_reward`) and the run's ``config.json``
(:func:`run_config`). The run directory is :mod:`examples.run_dir`'s, the demos :mod:`examples.run_demos`'.
Bad input raises :class:`~examples.run_spec.TrainError` before anything is trained.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import math
import platform
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from stable_baselines3 import SAC
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from ads_wrappers import ADSRewardWrapper
from ads_wrappers.demos import DemoSet
from ads_wrappers.encoders import IdentityEncoder, R3MEncoder, ResNet50Encoder, WeightsUnavailableError
from ads_wrappers.envs.metaworld import make_metaworld_env, metaworld_cost_view, metaworld_state_view
from ads_wrappers.frames import frames_to_steps
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.drq import DrQSAC, DrQSACPolicy, DrQTD3, DrQTD3Policy
from sb3_integration.frame_buffer import ADSFrameReplayBuffer
from sb3_integration.hyperparams import cpu_state_preset, drq_hyperparams
from sb3_integration.methods import Method
from sb3_integration.td3_update import LeanTD3

from .gym_envs import make_gym_env, parse_env_kwargs
from .learner_settings import SETTINGS_FORMAT, record
from .run_spec import PATHS_KEY, PATHS_RELATIVE_TO_RUN, RunSpec, TrainError, cost_features, relative_path

__all__ = [
    "algo",
    "EVAL_ENV_INDEX",
    "env_seed",
    "make_env",
    "hyperparams",
    "learner_reward",
    "make_encoder",
    "make_envs",
    "method_params",
    "resolve_device",
    "run_config",
    "torch_threads",
    "vec_env_class",
    "versions",
]


# --------------------------------------------------------------------------------------------------
# Device and threads
# --------------------------------------------------------------------------------------------------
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
def torch_threads(spec: RunSpec) -> Iterator[None]:
    """Set torch's CPU threads for the run (``--torch-threads``; default 1 for state runs); restore them after."""
    threads = spec.torch_threads if spec.torch_threads is not None else (1 if spec.obs == "state" else 0)
    previous = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:  # leave the process as found (matters when train() is called in-process, e.g. by tests)
        torch.set_num_threads(previous)


# --------------------------------------------------------------------------------------------------
# Cost encoder and environments
# --------------------------------------------------------------------------------------------------
def make_encoder(spec: RunSpec, device: str) -> ResNet50Encoder | IdentityEncoder | Callable | None:
    """The cost encoder of ``--cost-features``, or of ``--cost-encoder`` / ``--resnet-weights`` (``None``: raw
    state vectors; pixels with ``identity``: the newest frame of the stack)."""
    if spec.cost_features is not None:  # --env state runs (RunSpec checks it)
        return cost_features(spec.cost_features)
    if spec.cost_encoder == "state":  # the simulator's states (the cost view), compared as they are
        return None
    if spec.cost_encoder == "identity":
        return IdentityEncoder(last_channels=3) if spec.obs == "pixels" else None
    cls = R3MEncoder if spec.cost_encoder == "r3m" else ResNet50Encoder
    try:
        return cls(spec.resnet_weights, device=device, progress=spec.progress)
    except (WeightsUnavailableError, FileNotFoundError, RuntimeError, ValueError) as err:
        raise TrainError(
            f"--resnet-weights {spec.resnet_weights}: {err} (or pass --cost-encoder identity to smoke-test "
            "without weights)"
        ) from None


def _cost_input(spec: RunSpec) -> str:
    """``config.json``'s ``cost.input``: what the cost compares."""
    if spec.cost_view_kind is not None:
        return {"render": "cost_view", "state": "simulator_state"}[spec.cost_view_kind]
    return "newest_frame" if spec.obs == "pixels" else "observation"


#: ``env_seed`` index of the evaluation env (training envs are 0 .. n_envs - 1)
EVAL_ENV_INDEX = 10_000


def env_seed(seed: int, index: int, start_steps: int) -> int:
    """Seed of environment ``index`` of a run (re)started at ``start_steps`` agent steps."""
    return (int(seed) * 10_007 + index * 101 + start_steps * 7) % (2**31 - 1)


def make_env(spec: RunSpec, demos: DemoSet, encoder: Any, seed: int, **wrapper_kwargs: Any) -> ADSRewardWrapper:
    """One env of the run (Meta-World ``--task`` or Gymnasium ``--env``), ``ADSRewardWrapper(Monitor(env), demos)``
    with the run's cost (encoder, cost view, metric); ``wrapper_kwargs`` go to the wrapper (device, reward, ...)."""
    view = spec.uses_cost_view
    if spec.env is not None:
        pixels = (spec.img_size, spec.frame_stack) if spec.obs == "pixels" else None
        kwargs = parse_env_kwargs(spec.env_kwargs)
        env = make_gym_env(spec.env, kwargs, seed, spec.action_repeat, spec.episode_length, pixels=pixels)
    else:
        env = make_metaworld_env(spec.task, spec.obs, seed=seed, settings=spec.env_settings, render_cost_view=view)
    return ADSRewardWrapper(
        Monitor(env),
        demos,
        encoder=encoder,
        cost_view={"render": metaworld_cost_view, "state": metaworld_state_view, None: None}[spec.cost_view_kind],
        metric=spec.cost_metric,
        **wrapper_kwargs,
    )


def _make_vec_env(
    spec: RunSpec,
    demos: DemoSet,
    encoder: Any,
    device: str,
    seeds: list[int],
    shared: dict[str, Any],
    training: bool,
) -> DummyVecEnv | SubprocVecEnv:
    reward = spec.method_spec.wrapper_reward  # "none" (zeros, costs only) for learner-side rewards

    def make(seed: int) -> Callable[[], ADSRewardWrapper]:
        def thunk() -> ADSRewardWrapper:
            rewarder = shared.get("rewarder")
            wrapper = make_env(spec, demos, encoder, seed, device=device, reward=reward, rewarder=rewarder)
            shared.setdefault("rewarder", wrapper.rewarder)  # in this process only (not SubprocVecEnv workers)
            return wrapper

        return thunk

    if vec_env_class(spec) is SubprocVecEnv and training:
        return SubprocVecEnv([make(seed) for seed in seeds])
    return DummyVecEnv([make(seed) for seed in seeds])


def vec_env_class(spec: RunSpec) -> type[DummyVecEnv] | type[SubprocVecEnv]:
    """``--vec-env``: ``auto`` is SubprocVecEnv for pixel runs with several envs (rendering spreads
    over the cores), DummyVecEnv otherwise (state envs step faster than inter-process messages)."""
    choice = getattr(spec, "vec_env", "auto")
    if choice == "auto":
        choice = "subproc" if spec.obs == "pixels" and spec.n_envs > 1 else "dummy"
    return SubprocVecEnv if choice == "subproc" else DummyVecEnv


def make_envs(
    spec: RunSpec, demos: DemoSet, demo_path: Path, encoder: Any, device: str, start_steps: int
) -> tuple[DummyVecEnv | SubprocVecEnv, DummyVecEnv | SubprocVecEnv]:
    """``(training envs, evaluation env)``: Meta-World wrapped by ``ADSRewardWrapper(Monitor(env), demos)``.

    The method's reward source (``--method``) relabels both; a truncating schedule later shortens the
    training envs' horizon only (through the callback).
    """
    try:
        seeds = [env_seed(spec.seed, i, start_steps) for i in range(spec.n_envs)]
        shared: dict[str, Any] = {}  # one copy of the demo features per process (train and eval envs)
        venv = _make_vec_env(spec, demos, encoder, device, seeds, shared, training=True)
        eval_seed = [env_seed(spec.seed, EVAL_ENV_INDEX, start_steps)]
        eval_env = _make_vec_env(spec, demos, encoder, device, eval_seed, shared, training=False)
    except ValueError as err:  # e.g. demos that do not fit the observation space
        raise TrainError(f"Cannot build the environment with demos {demo_path}: {err}") from None
    return venv, eval_env


# --------------------------------------------------------------------------------------------------
# Learner
# --------------------------------------------------------------------------------------------------
_PIXEL_CPU: dict[str, Any] = {"buffer_size": 50_000, "batch_size": 128, "policy_kwargs": {"net_arch": [256, 256]}}


def _learner_hyperparams(spec: RunSpec) -> dict[str, Any]:
    """A learner of its own (e.g. BCO): its registry preset with the command-line overrides; a state run
    keeps all the agent's data, a pixel run the pixel preset's capacity (oldest overwritten first)."""
    if spec.buffer_size is not None or spec.obs == "state":
        buffer_size = spec.buffer_size
    else:
        buffer_size = 150_000 if spec.preset == "paper" else _PIXEL_CPU["buffer_size"]
    entry = spec.method_spec.learner_entry
    assert entry is not None and entry.preset is not None, "a learner of its own registers its preset"
    return entry.preset(
        spec.total_steps,
        spec.action_repeat,
        buffer_size=buffer_size,
        learning_starts=spec.learning_starts,
        hidden=spec.hidden,
        lr=spec.lr,
        batch_size=spec.batch_size,
    )


def hyperparams(spec: RunSpec, venv: Any) -> dict[str, Any]:
    """Keyword arguments of the algorithm: the preset, then the command-line overrides."""
    if spec.method_spec.learner_entry is not None:
        return _learner_hyperparams(spec)
    if spec.preset == "paper":
        params = drq_hyperparams(spec.algo, spec.obs, env=venv, action_repeat=spec.action_repeat)
    elif spec.obs == "state":
        params = cpu_state_preset(spec.algo, env=venv, action_repeat=spec.action_repeat)
    else:
        params = drq_hyperparams(spec.algo, "pixels", env=venv, action_repeat=spec.action_repeat, **_PIXEL_CPU)
    if spec.batch_size is not None:
        params["batch_size"] = spec.batch_size
    if spec.buffer_size is not None:
        params["buffer_size"] = spec.buffer_size
    else:  # the preset's capacity, never more slots than the run stores transitions (nothing is overwritten)
        params["buffer_size"] = min(int(params["buffer_size"]), run_transitions(spec))
    if spec.hidden is not None:
        params["policy_kwargs"] = {**params.get("policy_kwargs", {}), "net_arch": list(spec.hidden)}
    if spec.lr is not None:
        params["learning_rate"] = spec.lr
    if spec.learning_starts is not None:
        params["learning_starts"] = frames_to_steps(spec.learning_starts, spec.action_repeat)
    if spec.train_freq is not None:
        params["train_freq"] = spec.train_freq
    if spec.gradient_steps is not None:
        params["gradient_steps"] = spec.gradient_steps
    # SB3 counts train_freq in steps of the VecEnv, each of which stores n_envs transitions: scale the
    # gradient steps so that the updates per stored transition stay the preset's at any --n-envs
    params["gradient_steps"] = int(params.get("gradient_steps", 1)) * spec.n_envs
    n_steps = int(params.pop("n_steps", 3))
    params["replay_buffer_class"] = ADSFrameReplayBuffer if spec.obs == "pixels" else ADSReplayBuffer
    params["replay_buffer_kwargs"] = {"n_steps": n_steps}
    return params


def run_transitions(spec: RunSpec) -> int:
    """Transitions the run stores: its agent steps summed over envs, rounded up to whole steps of all envs."""
    per_env = math.ceil(spec.total_steps / spec.n_envs)
    return max(1, per_env) * spec.n_envs


def algo(spec: RunSpec) -> tuple[type[OffPolicyAlgorithm], Any]:
    """``(algorithm class, policy)`` for the observation type and ``--algo`` (the registry's, for a learner of
    its own such as ``--method bco``)."""
    entry = spec.method_spec.learner_entry
    if entry is not None:
        assert entry.algorithm is not None, "a learner of its own registers its algorithm"
        return entry.algorithm, entry.policy
    if spec.obs == "pixels":
        return (DrQTD3, DrQTD3Policy) if spec.algo == "td3" else (DrQSAC, DrQSACPolicy)
    return (LeanTD3, "MlpPolicy") if spec.algo == "td3" else (SAC, "MlpPolicy")


def method_params(method: Method, params: dict[str, Any]) -> dict[str, Any]:
    """``params`` (of :func:`hyperparams`) with what the method fixes: the buffer's reward scale (1 for GAIfO)."""
    if method.reward_scale is None:
        return params
    kwargs = {**params.get("replay_buffer_kwargs", {}), "reward_scale": float(method.reward_scale)}
    return {**params, "replay_buffer_kwargs": kwargs}


def learner_reward(method: Method, demos: DemoSet, params: dict[str, Any]) -> Any:
    """The learner-side reward of ``method`` (e.g. GAIfO's discriminator, as wide as the learner's MLP:
    ``policy_kwargs["net_arch"]``); ``None`` for wrapper-side rewards such as OT."""
    net_arch = params.get("policy_kwargs", {}).get("net_arch")
    plain = isinstance(net_arch, (list, tuple)) and net_arch and all(isinstance(h, int) for h in net_arch)
    return method.make_learner_reward(list(demos.observations), tuple(net_arch) if plain else None)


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
    spec: RunSpec,
    method: Method,
    device: str,
    demos: DemoSet,
    demo_path: Path,
    digest: str,
    algo_class: type,
    params: dict[str, Any],
    directory: Path,
) -> dict[str, Any]:
    """The run's ``config.json``: arguments, method, environment, cost, demos, learner, versions; its paths
    relative to the run ``directory``."""
    return {
        PATHS_KEY: PATHS_RELATIVE_TO_RUN,
        "args": spec.as_dict(relative_to=directory),
        "method": method.config(),
        "frames_per_agent_step": spec.action_repeat,
        "total_agent_steps": spec.total_steps,
        "env": spec.env_settings.as_dict(),
        "cost": {
            "encoder": spec.cost_encoder,
            **({"features": spec.cost_features} if spec.cost_features is not None else {}),
            "input": _cost_input(spec),
            "metric": spec.cost_metric,
        },
        "demos": {
            "path": relative_path(demo_path, directory),
            "sha256": digest,
            "num_demos": len(demos),
            "lengths": demos.lengths,
        },
        "algo": algo_class.__name__,
        "algo_module": algo_class.__module__,
        "hyperparameters": record(params),  # data: rebuilt by examples.learner_settings on resume
        "hyperparameters_format": SETTINGS_FORMAT,
        "device": device,
        "versions": versions(),
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
