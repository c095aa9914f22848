"""Save and resume an ADS training run as data: nothing a resume reads can run code.

A run directory holds::

    weights.pt          the networks and optimisers (SB3's ``get_parameters()``), torch variables
                        such as SAC's ``log_ent_coef``, and a learner-side reward's state (GAIfO's
                        discriminator) and, for an SBX (JAX) learner, its flax train states
                        (:mod:`sb3_integration.jax_weights`): tensors and plain values only, read
                        with ``torch.load(weights_only=True)``
    ads_state.json      ``ADSCallback.state_dict()`` (recognizer state, gamma, k, counters, config),
                        the buffer's ``RewardScale`` state (saved even without the buffer) and the
                        model's counters (steps, updates, episodes) and shapes; its ``gamma`` is the
                        one copy of the discount a checkpoint holds (the model's and the buffer's are
                        mirrors the ``DiscountController`` writes, not saved)
    replay_buffer.npz   the replay buffer's arrays (``allow_pickle=False``) and a JSON header of its
                        scalars (optional; an ADSFrameReplayBuffer keeps only its filled slots and the
                        frames they need; a warning names the size before more than 1 GB is written)
    model.zip           SB3's own ``model.save``, for SB3 tools (``TD3.load``, the RL Zoo); this library
                        never reads it unless told to trust the directory (it is cloudpickle)
    manifest.json       human-readable summary, written last (format, gamma, k, reward scale, files)

Every file is written to a temporary file in the same directory, flushed, fsynced and moved into
place (:func:`ads_wrappers.atomic.atomic_write`), so an interrupted save never leaves a half-written
file behind.

:func:`load_run` loads into a model *built by the caller with the run's settings* (as
``torch.nn.Module.load_state_dict`` does): the settings come from the caller's own code or config,
the weights and counters from the directory. Run directories of format 2 (``ads_state.pkl``,
``replay_buffer.pkl``, ``model.zip`` only) are pickles: unpickling a file someone planted there runs
their code, so :func:`load_run` refuses them unless ``trust=True``. Resuming restores the recognizer's k
and the step counter, from which the callback's :class:`~sb3_integration.discount.DiscountController` (the
discount's one writer) computes gamma and writes it to the model *and* the buffer when it is attached, and
the reward scale into the buffer's :class:`~ads_wrappers.scale.RewardScale`. A discount older checkpoints
hold elsewhere (the model's counters, the buffer's header) is never read back; SB3's ``model.zip`` keeps its
own copy for SB3 tools. SB3 resets the envs at the next ``learn``; the episodes that were running at save
time are abandoned (their stored transitions stay pending and are never sampled). Continue with
``model.learn(n, callback=callback, reset_num_timesteps=False)``: a ``learn`` that resets the step counter
restarts the callback's evaluation schedule from there, with a warning.
"""

from __future__ import annotations

import json
import os
import pickle
import warnings
import zipfile
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch as th
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import GymEnv

from ads_wrappers.atomic import atomic_write, atomic_write_json
from ads_wrappers.scale import RewardScale
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback
from sb3_integration.jax_weights import JaxWeightsError, is_jax_model, jax_weights, load_jax_weights

__all__ = ["CheckpointError", "UntrustedRunError", "buffer_pickle_nbytes", "load_run", "load_weights", "save_run"]

WEIGHTS_FILE = "weights.pt"
STATE_FILE = "ads_state.json"
BUFFER_FILE = "replay_buffer.npz"
MODEL_FILE = "model.zip"
MANIFEST_FILE = "manifest.json"
LEGACY_STATE_FILE = "ads_state.pkl"
LEGACY_BUFFER_FILE = "replay_buffer.pkl"
_FORMAT = 3
_HEADER = "__header__"  # the npz entry holding a buffer's JSON header
#: ``save_run`` warns before writing a replay buffer larger than this (bytes)
LARGE_BUFFER_BYTES = 1 << 30


class CheckpointError(ValueError):
    """A run directory that cannot be resumed: a damaged or missing file, or one made by another run."""


class UntrustedRunError(CheckpointError):
    """A run directory whose files are pickles (an older format or another tool): refused unless trusted."""


# ---------------------------------------------------------------------------------------------- saving
def save_run(
    path_dir: str | os.PathLike[str],
    model: OffPolicyAlgorithm,
    callback: ADSCallback,
    save_replay_buffer: bool = True,
    export_sb3_zip: bool = True,
) -> Path:
    """Save everything needed to resume an ADS run into ``path_dir`` (created if needed).

    :param path_dir: run directory
    :param model: the off-policy algorithm (with its ADSReplayBuffer)
    :param callback: the run's ADSCallback
    :param save_replay_buffer: also save the replay buffer (large for pixel observations)
    :param export_sb3_zip: also write SB3's ``model.zip`` (for SB3 tools; never read back untrusted)
    :return: the run directory
    """
    path = Path(path_dir)
    path.mkdir(parents=True, exist_ok=True)
    state = callback.state_dict()
    learner_reward = state.pop("learner_reward", None)
    with callback.ungated_gradient_steps():  # never persist the temporary "no ready data" gate
        weights = _model_weights(model)
        if export_sb3_zip:
            atomic_write(path / MODEL_FILE, model.save)
        else:
            (path / MODEL_FILE).unlink(missing_ok=True)
        state["model"] = _model_counters(model)
    weights["learner_reward"] = learner_reward
    atomic_write(path / WEIGHTS_FILE, lambda f: th.save(weights, f))
    buffer = cast(ADSReplayBuffer, model.replay_buffer)  # the buffer ADSCallback checked
    if save_replay_buffer:
        _save_buffer(path / BUFFER_FILE, buffer)
    else:
        (path / BUFFER_FILE).unlink(missing_ok=True)  # a stale buffer from an older save must not be resumed
    state["format"] = _FORMAT
    state["num_timesteps"] = int(model.num_timesteps)
    state["reward_scale"] = buffer.scale.state_dict()
    atomic_write_json(path / STATE_FILE, state, indent=1)
    files = [WEIGHTS_FILE, STATE_FILE] + [BUFFER_FILE] * save_replay_buffer + [MODEL_FILE] * export_sb3_zip
    manifest = {
        "format": _FORMAT,
        "algo": type(model).__name__,
        "num_timesteps": int(model.num_timesteps),
        "gamma": state["gamma"],
        "k": state["k"],
        "reward_scale": buffer.reward_scale,
        "buffer_n_steps": buffer.n_steps,
        "next_eval_step": state["next_eval_step"],
        "update_mode": state["config"]["update_mode"],
        "replay_buffer": bool(save_replay_buffer),
        "files": files,
    }
    atomic_write_json(path / MANIFEST_FILE, manifest)
    for legacy in (LEGACY_STATE_FILE, LEGACY_BUFFER_FILE):
        (path / legacy).unlink(missing_ok=True)  # an older format's pickles must not outlive this save
    return path


def _model_weights(model: OffPolicyAlgorithm) -> dict[str, Any]:
    """State dicts of the networks and optimisers plus the torch variables (SB3's own split)."""
    _, variable_names = model._get_torch_save_params()
    variables = {name: _attr(model, name).detach().clone() for name in variable_names}
    weights = {"parameters": model.get_parameters(), "variables": variables}
    if is_jax_model(model):  # SBX: the networks are flax states, which SB3's split does not see
        weights["jax"] = jax_weights(model)
    return weights


def _model_counters(model: OffPolicyAlgorithm) -> dict[str, Any]:
    return {
        "class": type(model).__name__,
        "library": "sbx" if is_jax_model(model) else "torch",  # SBX's TD3 is not SB3's, though both are TD3
        "num_timesteps": int(model.num_timesteps),
        "n_updates": int(getattr(model, "_n_updates", 0)),
        "episode_num": int(getattr(model, "_episode_num", 0)),
        "progress_remaining": float(getattr(model, "_current_progress_remaining", 1.0)),
        "gradient_steps": getattr(model, "gradient_steps", None),
        "n_envs": int(model.n_envs),
        "observation_shape": list(model.observation_space.shape or ()),
        "action_shape": list(model.action_space.shape or ()),
    }


def _attr(obj: Any, dotted: str) -> Any:
    for name in dotted.split("."):
        obj = getattr(obj, name)
    return obj


def buffer_pickle_nbytes(buffer: Any) -> int:
    """Bytes of the NumPy arrays a save of ``buffer`` writes (its ``__getstate__``): about its file size."""
    state = buffer.__getstate__() if hasattr(buffer, "__getstate__") else vars(buffer)

    def nbytes(value: Any) -> int:
        if isinstance(value, np.ndarray):
            return int(value.nbytes)
        if isinstance(value, list | tuple):
            return sum(nbytes(v) for v in value)
        if isinstance(value, dict):
            return sum(nbytes(v) for v in value.values())
        return 0

    return nbytes(state)


#: buffer attributes that describe its structure: taken from the freshly built buffer, never saved
_STRUCTURE = ("observation_space", "action_space", "device", "_reward_override")
#: the buffer's discount, a mirror the callback's DiscountController writes: never saved, and never read back
#: from an older file that holds it
_DISCOUNT = ("_gamma", "gamma")


def _encode(value: Any, arrays: dict[str, np.ndarray], name: str) -> Any:
    """A JSON tree for ``value``; its arrays go into ``arrays`` under the name given in the tree."""
    if isinstance(value, np.ndarray):
        arrays[name] = value
        return {"__array__": name}
    if isinstance(value, RewardScale):
        return {"__scale__": value.state_dict()}
    if isinstance(value, tuple | list):
        items = [_encode(v, arrays, f"{name}.{i}") for i, v in enumerate(value)]
        return {"__tuple__": items} if isinstance(value, tuple) else items
    if isinstance(value, dict):
        return {str(k): _encode(v, arrays, f"{name}.{k}") for k, v in value.items()}
    if value is None or isinstance(value, str | bool | int | float | np.generic):
        return value.item() if isinstance(value, np.generic) else value
    raise TypeError(f"cannot save a replay buffer attribute {name} of type {type(value).__name__}")


def _decode(tree: Any, arrays: Any) -> Any:
    if isinstance(tree, dict):
        if "__array__" in tree:
            return arrays[tree["__array__"]]
        if "__scale__" in tree:
            return RewardScale(tree["__scale__"]["target"], tree["__scale__"]["value"])
        if "__tuple__" in tree:
            return tuple(_decode(v, arrays) for v in tree["__tuple__"])
        return {k: _decode(v, arrays) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_decode(v, arrays) for v in tree]
    return tree


def _save_buffer(path: Path, buffer: Any) -> None:
    size = buffer_pickle_nbytes(buffer)
    if size > LARGE_BUFFER_BYTES:
        warnings.warn(
            f"save_run: writing a {size / 1e9:.1f} GB replay buffer to {path} "
            "(skip it with save_replay_buffer=False, --no-save-buffer in examples.train)",
            stacklevel=3,
        )
    state = {k: v for k, v in buffer.__getstate__().items() if k not in _STRUCTURE + _DISCOUNT}
    arrays: dict[str, np.ndarray] = {}
    header = {"class": type(buffer).__name__, "state": _encode(state, arrays, "a")}
    arrays[_HEADER] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    atomic_write(path, lambda f: np.savez(f, **cast(dict[str, Any], arrays)))  # names, never savez's keywords


# ---------------------------------------------------------------------------------------------- loading
def load_run(
    path_dir: str | os.PathLike[str],
    model: OffPolicyAlgorithm | type[OffPolicyAlgorithm],
    env: GymEnv | None = None,
    *,
    eval_env: GymEnv | None = None,
    recognizer: Any = None,
    load_replay_buffer: bool = True,
    device: str = "auto",
    callback_kwargs: dict[str, Any] | None = None,
    buffer_size: int | None = None,
    trust: bool = False,
    **load_kwargs: Any,
) -> tuple[OffPolicyAlgorithm, ADSCallback]:
    """Load a run saved by :func:`save_run` -> ``(model, callback)``, ready to ``learn`` on.

    :param path_dir: run directory
    :param model: a model built with the run's settings (algorithm, policy, hyperparameters, env):
        its weights, optimisers, counters and replay buffer are replaced by the saved ones. An
        algorithm *class* instead loads SB3's ``model.zip`` with ``algo_class.load`` (with ``env``,
        ``device`` and ``load_kwargs``), which unpickles: only with ``trust=True``; so does a
        directory of the older pickled format (loaded into the given model's class and env)
    :param env: the training env, when ``model`` is a class
    :param eval_env: eval env for ``update_mode="eval"`` runs
    :param recognizer: an already built recognizer (else built by the env's wrapper, with the
        saved ``recognizer_kwargs``); the saved state is loaded into it
    :param load_replay_buffer: restore the saved replay buffer when there is one
    :param device: torch device for a model loaded from a class
    :param callback_kwargs: override saved ADSCallback settings (e.g. ``verbose``, ``learner_reward``)
    :param buffer_size: when larger than the saved buffer's capacity (a run capped at its own length and
        resumed with more frames), the loaded buffer is enlarged to it (``ADSReplayBuffer.enlarge``) and
        ``model.buffer_size`` set to it
    :param trust: allow unpickling (``model.zip`` from a class, a format-2 directory's ``.pkl`` files):
        only for directories whose author you trust, since a planted pickle runs code
    :raises CheckpointError: a missing, damaged or mismatched file (``UntrustedRunError``: pickles, untrusted)
    """
    path = Path(path_dir)
    state, legacy = _read_state(path, trust)
    if isinstance(model, type):
        model = _load_sb3_zip(path, model, env, device, trust, load_kwargs)
    elif legacy:  # trusted (checked by _read_state): SB3's zip into a model of the given one's class and env
        wanted = int(model.buffer_size)
        model = _load_sb3_zip(path, type(model), model.get_env(), model.device, trust, load_kwargs)
        buffer_size = max(wanted, buffer_size or 0)
    else:
        _load_weights(path, model, state)
    if int(model.num_timesteps) != int(state["num_timesteps"]):
        raise CheckpointError(
            f"{path}: the weights are at step {model.num_timesteps} but the ADS state at {state['num_timesteps']} "
            "(an interrupted save?): resume from an earlier copy or start the run again."
        )
    if load_replay_buffer:
        _load_buffer(path, model, trust, legacy)
    if buffer_size is not None and buffer_size > model.buffer_size:
        model.buffer_size = int(buffer_size)
    enlarge = getattr(model.replay_buffer, "enlarge", None)
    if enlarge is not None:
        enlarge(int(model.buffer_size))
    _restore_scale(model.replay_buffer, state.get("reward_scale"))
    try:
        callback = ADSCallback.from_state_dict(
            state, recognizer=recognizer, eval_env=eval_env, **(callback_kwargs or {})
        )
    except (
        KeyError,
        TypeError,
        ValueError,
        AttributeError,
        OverflowError,
    ) as err:  # a state this version does not read
        raise CheckpointError(f"{path / STATE_FILE}: not an ADS callback state this version reads ({err})") from None
    callback.attach(model)
    return model, callback


def _damaged(file: Path, err: BaseException) -> CheckpointError:
    if isinstance(err, pickle.UnpicklingError):  # torch's weights-only unpickler refused an object
        reason = "it holds objects other than tensors and plain values, which are never unpickled"
    else:
        lines = [line for line in str(err).splitlines() if line.strip()]
        reason = f"{type(err).__name__}: {lines[0][:200] if lines else 'no detail'}"
    return CheckpointError(
        f"{file} cannot be read ({reason}): the checkpoint is damaged or was not written by save_run. Resume "
        "from an earlier copy of the directory, or start the run again (examples.train: --overwrite)."
    )


def _untrusted(path: Path, files: list[str]) -> UntrustedRunError:
    return UntrustedRunError(
        f"{path} holds pickled files ({', '.join(files)}), from an older version of this library or another "
        "tool: unpickling a file runs whatever code its author put in it, so they are not read by default. "
        "If you trust who wrote this directory, pass trust=True (examples.train / examples.video: "
        "--trust-checkpoint)."
    )


def _read_state(path: Path, trust: bool) -> tuple[dict[str, Any], bool]:
    """The saved ADS state and whether it came from a format-2 pickle (read only when trusted)."""
    if not path.is_dir():
        raise CheckpointError(f"{path} holds no ADS run (not a directory): save one with save_run first.")
    if (path / STATE_FILE).is_file():
        try:
            state = json.loads((path / STATE_FILE).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
            raise _damaged(path / STATE_FILE, err) from None
        found = state.get("format", _FORMAT) if isinstance(state, dict) else type(state).__name__
        if not isinstance(found, int) or isinstance(found, bool) or found > _FORMAT:
            raise CheckpointError(
                f"{path / STATE_FILE} has format {str(found)[:40]}, this library reads up to {_FORMAT}: it was "
                "written by a newer version (upgrade the library) or is not an ADS state (then start the run again; "
                "examples.train: --overwrite)."
            )
        try:
            _check_state(state)
        except (TypeError, ValueError) as err:
            raise _damaged(path / STATE_FILE, err) from None
        return state, False
    if (path / LEGACY_STATE_FILE).is_file():
        if not trust:
            present = [n for n in (LEGACY_STATE_FILE, LEGACY_BUFFER_FILE, MODEL_FILE) if (path / n).exists()]
            raise _untrusted(path, present)
        try:
            with open(path / LEGACY_STATE_FILE, "rb") as f:
                return pickle.load(f), True
        except Exception as err:  # a trusted pickle can fail in any way; say which file
            raise _damaged(path / LEGACY_STATE_FILE, err) from None
    if (path / WEIGHTS_FILE).is_file():  # the weights are there: a save cut short, or a deleted file
        raise CheckpointError(
            f"{path / STATE_FILE} is missing: the checkpoint is incomplete. Resume from an earlier copy of the "
            "directory, or start the run again (examples.train: --overwrite)."
        )
    raise CheckpointError(f"{path} holds no ADS run (no {STATE_FILE}): save one with save_run first.")


#: ADS state entries and what they must hold: whole numbers >= 0, or objects
_STATE_COUNTERS = ("num_timesteps", "k", "n_updates", "n_train_episodes", "n_evals", "n_learner_reward_steps")
_STATE_OBJECTS = ("config", "recognizer", "model", "reward_scale", "last_eval")
_MAX_COUNT = 2**62


def _whole(value: Any, optional: bool = False) -> bool:
    if optional and value is None:
        return True
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < _MAX_COUNT


def _check_state(state: dict[str, Any]) -> None:
    """Refuse an ADS state whose counters, gamma or sections do not have the types ``save_run`` writes."""
    for key in _STATE_COUNTERS:
        if key in state and not _whole(state[key]):
            raise ValueError(f"{key} is {str(state[key])[:40]!r}, not a whole number >= 0")
    for key in ("next_eval_step", "last_eval_step"):
        if not _whole(state.get(key), optional=True):
            raise ValueError(f"{key} is {str(state[key])[:40]!r}, not a whole number >= 0 or null")
    for key in _STATE_OBJECTS:
        if key in state and not isinstance(state[key], dict | None):
            raise TypeError(f"{key} is a JSON {type(state[key]).__name__}, not an object")
    gamma = state.get("gamma", 0.5)
    if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma is {str(gamma)[:40]!r}, not a discount in [0, 1]")
    recognizer = state.get("recognizer") or {}
    for key in ("k", "num_updates", "max_k"):
        if key in recognizer and not _whole(recognizer[key]):
            raise ValueError(f"recognizer {key} is {str(recognizer[key])[:40]!r}, not a whole number >= 0")
    for key in ("lam", "alpha"):
        value = recognizer.get(key, 0.5)
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
            raise ValueError(f"recognizer {key} is {str(value)[:40]!r}, not a number in [0, 1]")
    _check_recognizer_config(state)


def _check_recognizer_config(state: dict[str, Any]) -> None:
    """Refuse a recognizer state whose lam / alpha differ from those its own config asks for."""
    recognizer, config = state.get("recognizer") or {}, state.get("config") or {}
    wanted = config.get("recognizer_kwargs") or {}
    if not isinstance(wanted, dict):
        raise TypeError("config.recognizer_kwargs is not an object")
    for key in ("lam", "alpha"):
        if key in wanted and key in recognizer and wanted[key] != recognizer[key]:
            raise ValueError(
                f"the recognizer's {key} is {recognizer[key]!r} but its config asks for {wanted[key]!r} "
                "(the state was edited)"
            )


def _load_sb3_zip(
    path: Path, algo: type[OffPolicyAlgorithm], env: GymEnv | None, device: str | th.device, trust: bool, kwargs: dict
) -> OffPolicyAlgorithm:
    if not trust:
        raise _untrusted(path, [MODEL_FILE])
    if not (path / MODEL_FILE).is_file():
        raise CheckpointError(f"{path / MODEL_FILE} is missing: pass a model built with the run's settings instead.")
    try:
        return algo.load(path / MODEL_FILE, env=env, device=device, **kwargs)
    except (OSError, ValueError, KeyError, RuntimeError, zipfile.BadZipFile, pickle.UnpicklingError) as err:
        raise _damaged(path / MODEL_FILE, err) from None


def load_weights(path_dir: str | os.PathLike[str], model: OffPolicyAlgorithm) -> dict[str, Any]:
    """Load the networks and optimisers saved by :func:`save_run` into ``model`` (built with the run's
    settings), without unpickling anything; return the saved weights file's contents.

    Enough to act with a saved policy (``model.predict``); :func:`load_run` restores the rest.

    :raises CheckpointError: a missing or damaged file, or weights that do not fit ``model``
    """
    path = Path(path_dir)
    try:
        weights = th.load(path / WEIGHTS_FILE, map_location=model.device, weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path / WEIGHTS_FILE} is missing: the directory holds no complete save.") from None
    except Exception as err:  # torch raises many kinds for a damaged or non-weights file
        raise _damaged(path / WEIGHTS_FILE, err) from None
    try:
        model.set_parameters(weights["parameters"], exact_match=True, device=model.device)
    except (ValueError, RuntimeError, KeyError, TypeError) as err:
        reason = " ".join(str(err).split())[:300]
        raise CheckpointError(
            f"{path / WEIGHTS_FILE} does not fit the model given ({reason}): build it with the run's settings."
        ) from None
    for name, tensor in weights.get("variables", {}).items():
        _attr(model, name).data.copy_(tensor)
    if is_jax_model(model) or "jax" in weights:
        try:
            if not is_jax_model(model):
                raise JaxWeightsError("they are an SBX (JAX) learner's, the model given is not one")
            load_jax_weights(model, weights.get("jax", {}))
        except JaxWeightsError as err:
            raise CheckpointError(
                f"{path / WEIGHTS_FILE} does not fit the model given ({err}): build it with the run's settings "
                "(an SBX run loads into the same SBX algorithm)."
            ) from None
    return weights


# Classes whose updates learn the same bits as another's: a checkpoint of one loads into the other.
_LEARNS_AS = {"LeanTD3": "TD3"}


def _comparable(key: str, value: Any) -> Any:
    return _LEARNS_AS.get(value, value) if key == "class" else value


def _load_weights(path: Path, model: OffPolicyAlgorithm, state: dict[str, Any]) -> None:
    saved = state.get("model", {})
    mine = _model_counters(model)
    for key in ("class", "library", "n_envs", "observation_shape", "action_shape"):
        if key in saved and _comparable(key, saved[key]) != _comparable(key, mine[key]):
            raise CheckpointError(
                f"{path} was saved from a model with {key} {saved[key]!r}, the model given has {mine[key]!r}: "
                "build the model with the run's settings (the same algorithm, env and number of envs)."
            )
    weights = load_weights(path, model)
    model.num_timesteps = int(saved.get("num_timesteps", state["num_timesteps"]))
    model._n_updates = int(saved.get("n_updates", 0))
    model._episode_num = int(saved.get("episode_num", 0))
    model._current_progress_remaining = float(saved.get("progress_remaining", 1.0))
    if weights.get("learner_reward") is not None:
        state["learner_reward"] = weights["learner_reward"]


def _load_buffer(path: Path, model: OffPolicyAlgorithm, trust: bool, legacy: bool) -> None:
    buffer = cast(ADSReplayBuffer, model.replay_buffer)  # a model of an ADS run
    file = path / (LEGACY_BUFFER_FILE if legacy else BUFFER_FILE)
    if not file.exists():
        return
    if legacy:  # trusted (checked by _read_state)
        try:
            model.load_replay_buffer(file)
        except Exception as err:
            raise _damaged(file, err) from None
        buffer = cast(ADSReplayBuffer, model.replay_buffer)
    else:
        _read_buffer(file, buffer)
    if model.env is not None and buffer.n_envs != model.env.num_envs:
        raise CheckpointError(
            f"The saved replay buffer holds {buffer.n_envs} env columns but the env has "
            f"{model.env.num_envs} envs: resume with the same number of envs or load_replay_buffer=False."
        )
    # SB3 resets the envs at the next learn(): the episodes running at save time never end.
    buffer.abandon_pending_episodes()


def _read_buffer(file: Path, buffer: Any) -> None:
    """Load ``file`` (written by :func:`_save_buffer`) into the freshly built ``buffer``."""
    try:
        with np.load(file, allow_pickle=False) as data:
            header = json.loads(bytes(data[_HEADER]).decode())
            arrays = {name: data[name] for name in data.files if name != _HEADER}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, UnicodeDecodeError) as err:
        raise _damaged(file, err) from None
    if header.get("class") != type(buffer).__name__:
        raise CheckpointError(
            f"{file} holds a {header.get('class')}, the model's replay buffer is a {type(buffer).__name__}: "
            "build the model with the run's replay_buffer_class."
        )
    try:
        saved = _decode(header["state"], arrays)
        _check_buffer_state(buffer, saved)
    except (KeyError, TypeError, ValueError, AttributeError, RecursionError) as err:
        raise _damaged(file, err) from None
    for name in ("observations", "next_observations", "actions"):
        mine, theirs = getattr(buffer, name, None), saved.get(name)
        if isinstance(mine, np.ndarray) and isinstance(theirs, np.ndarray):
            if mine.shape[1:] != theirs.shape[1:] or mine.dtype != theirs.dtype:
                raise CheckpointError(
                    f"{file}: {name} of shape {theirs.shape[1:]} / {theirs.dtype} do not fit the model's buffer "
                    f"({mine.shape[1:]} / {mine.dtype}): build the model with the run's env and settings."
                )
    state = {k: v for k, v in buffer.__dict__.items() if k in _STRUCTURE + _DISCOUNT}
    state.update({k: v for k, v in saved.items() if k not in _DISCOUNT})
    buffer.__setstate__(state)


def _check_buffer_state(buffer: Any, saved: Any) -> None:
    """Refuse a decoded buffer state whose values do not have the types of the freshly built ``buffer``'s
    own, or whose position and counters lie outside its arrays (``ValueError`` / ``TypeError`` naming it)."""
    if not isinstance(saved, dict):
        raise TypeError(f"the buffer state is a {type(saved).__name__}, not an object")
    packed = getattr(type(buffer), "_packed_state", ())  # saved in another shape than held (the frame ring)
    for key, value in saved.items():
        mine = getattr(buffer, key, None) if key not in packed else None
        if isinstance(mine, bool | np.bool_) and not isinstance(value, bool):
            raise TypeError(f"{key} is {str(value)[:40]!r}, not true or false")
        if (
            isinstance(mine, int)
            and not isinstance(mine, bool)
            and (isinstance(value, bool) or not isinstance(value, int))
        ):
            raise TypeError(f"{key} is {str(value)[:40]!r}, not a whole number")
        if isinstance(mine, np.ndarray) and not (isinstance(value, np.ndarray) and value.ndim == mine.ndim):
            raise TypeError(f"{key} is not an array of {mine.ndim} dimensions")
    size: Any = saved.get("buffer_size")  # absent: the comparisons below raise TypeError
    for key in ("pos", "n_ready"):
        if key in saved and not 0 <= saved[key] <= size * max(int(saved.get("n_envs", 1)), 1):
            raise ValueError(f"{key} {saved[key]} lies outside the buffer's {size} rows")
    filled = size if saved.get("full") else saved.get("pos")  # the buffers save their filled slots only
    for name in ("observations", "actions", "rewards", "dones"):
        if isinstance(saved.get(name), np.ndarray) and saved[name].shape[0] not in (size, filled):
            rows = saved[name].shape[0]
            raise ValueError(f"{name} hold {rows} rows, the header says buffer_size {size} with {filled} filled")


def _restore_scale(buffer: Any, saved: Any) -> None:
    if isinstance(saved, dict):
        buffer.scale.load_state_dict(saved)
    elif saved is not None:  # format 1: a bare float
        buffer.scale = RewardScale(buffer.scale.target, saved)
