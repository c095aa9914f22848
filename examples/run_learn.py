"""The learning part of ``examples.train``: the learner built, a checkpoint resumed, ``learn()`` and its endings.

* :func:`build_model` -- the learner, with the run's hyperparameters (a replay buffer that cannot be
  allocated is a :class:`~examples.run_spec.TrainError` naming ``--buffer-size``);
* :func:`checkpoint_to_resume` / :func:`resumed_run` -- the checkpoint, its ``train_state.json``, the
  model and callback loaded from it and the evaluations logged up to it;
* :func:`learn_run` -- SB3's ``learn()`` with the guard, the ADS callback and the monitor: a diverged
  run is marked failed (``failed.json``, :class:`RunFailed`), Ctrl-C ends it as :class:`RunInterrupted`.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import CallbackList

from ads_wrappers.frames import steps_to_frames
from ads_wrappers.wrapper import NonFiniteActionError
from sb3_integration.callback import ADSCallback
from sb3_integration.guards import DivergedError, DivergenceGuard, first_non_finite
from sb3_integration.persistence import STATE_FILE, CheckpointError, load_run

from .common import FAILED_FILE, LOCK_FILE, EvalCsvError, read_eval_csv, write_eval_csv, write_json
from .monitor import EVAL_FILE, RunMonitor, clean_stale_checkpoints, find_checkpoint, make_logger, read_train_state
from .run_setup import env_seed
from .run_spec import RunSpec, TrainError

__all__ = [
    "RunFailed",
    "RunInterrupted",
    "build_model",
    "callback_settings",
    "check_same_ads_settings",
    "checkpoint_to_resume",
    "clear_run_dir",
    "learn_run",
    "read_rows",
    "resumed_run",
]


class RunFailed(RuntimeError):
    """The run started but could not give a result (training diverged)."""


class RunInterrupted(RuntimeError):
    """Training was interrupted (Ctrl-C); the message says where a ``--resume`` continues from."""


def build_model(algo_class: type, policy: Any, venv: Any, spec: RunSpec, device: str, params: dict) -> Any:
    """The learner, built with the run's settings.

    :raises TrainError: when its replay buffer cannot be allocated (naming ``--buffer-size``)
    """
    try:
        return algo_class(policy, venv, seed=spec.seed, device=device, verbose=0, **params)
    except MemoryError as err:
        size = params.get("buffer_size", spec.buffer_size)
        raise TrainError(
            f"cannot allocate the replay buffer of {size} transitions ({' '.join(str(err).split())[:120]}): "
            "pass a smaller --buffer-size (the default holds the whole run)."
        ) from None


def callback_settings(spec: RunSpec) -> dict[str, Any]:
    """The :class:`~sb3_integration.callback.ADSCallback` arguments a run's settings give (envs and the
    learner-side reward aside)."""
    return {
        "eval_freq": spec.eval_freq_steps,
        "n_eval_episodes": spec.eval_episodes,
        "frames_per_step": spec.action_repeat,
        "recognizer_kwargs": {"lam": spec.ads_lambda, "alpha": spec.ads_alpha},
        "subgoal_keys": spec.subgoals,
        **spec.method_spec.callback_kwargs(),
    }


#: ADS settings a checkpoint's ``ads_state.json`` must share with the run's ``config.json``
_COMPARED = ("update_mode", "fixed_gamma", "schedule", "frames_per_step", "recognizer_kwargs")


def check_same_ads_settings(spec: RunSpec, checkpoint: Path, callback: ADSCallback, eval_env: Any) -> None:
    """Refuse a loaded callback whose schedule, update mode or recognizer differ from the run's settings
    (an edited ``ads_state.json``: the run would go on with other settings than its ``config.json`` says).

    :raises TrainError: naming the setting, both values and the fix
    """
    expected, loaded = ADSCallback(eval_env=eval_env, **callback_settings(spec)), callback
    pairs = [(f"config.{key}", expected.config()[key], loaded.config()[key]) for key in _COMPARED]
    mine, theirs = {"lam": float(spec.ads_lambda), "alpha": float(spec.ads_alpha)}, loaded.discount.recognizer_state()
    pairs += [(f"recognizer.{key}", mine[key], (theirs or {})[key]) for key in mine if key in (theirs or {})]
    for name, want, got in pairs:
        if json.dumps(want, sort_keys=True, default=str) != json.dumps(got, sort_keys=True, default=str):
            raise TrainError(
                f"--resume: {checkpoint / STATE_FILE} holds {name} {str(got)[:80]}, but the run's config.json "
                f"gives {str(want)[:80]}: the checkpoint was edited or comes from another run; restore it from a "
                "copy of the run, or start the run again with --overwrite."
            )


def checkpoint_to_resume(spec: RunSpec, directory: Path) -> tuple[Path | None, dict]:
    """The checkpoint to resume from (``None`` for a new run) and its ``train_state.json``."""
    clean_stale_checkpoints(directory)  # a killed save's .checkpoint.tmp/ is never resumed from
    checkpoint = find_checkpoint(directory) if spec.resume else None
    try:
        return checkpoint, read_train_state(checkpoint)
    except CheckpointError as err:
        raise TrainError(f"--resume: {err}; start the run again with --overwrite.") from None


def resumed_run(
    spec: RunSpec, checkpoint: Path, model: Any, eval_env: Any, extra_reward: Any, start_steps: int
) -> tuple[Any, ADSCallback, list[dict]]:
    """The model and callback loaded from ``checkpoint``, and the evaluations logged up to it."""
    try:
        model, ads_callback = load_run(
            checkpoint,
            model,
            eval_env=eval_env,
            trust=spec.trust_checkpoint,
            callback_kwargs=None if extra_reward is None else {"learner_reward": extra_reward},
        )
    except CheckpointError as err:
        raise TrainError(f"--resume: cannot load the checkpoint {checkpoint}: {err}") from None
    check_same_ads_settings(spec, checkpoint, ads_callback, eval_env)
    model.set_random_seed(env_seed(spec.seed, 1, start_steps))
    frames_done = steps_to_frames(int(model.num_timesteps), spec.action_repeat)
    eval_path = checkpoint.parent / EVAL_FILE
    rows = [r for r in read_rows(eval_path) if r["frames"] <= frames_done]
    write_eval_csv(eval_path, rows)
    return model, ads_callback, rows


def _diverged(model: Any, err: BaseException) -> DivergedError | None:
    """``err`` as a divergence when the policy's weights are no longer finite (e.g. SAC's Normal refusing a
    NaN mean), else ``None``."""
    if isinstance(err, DivergedError | NonFiniteActionError):
        return err if isinstance(err, DivergedError) else DivergedError(str(err))
    name = first_non_finite(model.policy.named_parameters())
    if name is None:
        return None
    return DivergedError(
        f"training diverged at step {model.num_timesteps}: the policy's parameter {name} is not finite (NaN or "
        f"inf; {type(err).__name__}: {' '.join(str(err).split())[:120]}). Nothing from this point is a result: "
        "lower the learning rate (--lr) and start the run again."
    )


def learn_run(
    spec: RunSpec, model: Any, ads: ADSCallback, monitor: RunMonitor, total_steps: int, resumed: bool
) -> None:
    """SB3's ``learn()`` with ADS (gamma, k, evaluations) and the monitor, its children (eval.csv, checkpoints).

    :raises RunFailed: training diverged (``failed.json`` is written)
    :raises RunInterrupted: Ctrl-C (the message says where ``--resume`` continues)
    """
    directory = monitor.directory
    model.set_logger(make_logger(directory, int(model.num_timesteps) if resumed else None))
    try:
        model.learn(
            total_steps - int(model.num_timesteps),
            callback=CallbackList([DivergenceGuard(), ads]),  # the monitor's parts are the ADSCallback's children
            reset_num_timesteps=not resumed,
            progress_bar=False,
        )
    except (DivergedError, NonFiniteActionError, ValueError, RuntimeError) as err:
        diverged = _diverged(model, err)
        if diverged is None:
            raise
        monitor.progress.close()
        frames = steps_to_frames(int(model.num_timesteps), spec.action_repeat)
        write_json(directory / FAILED_FILE, {"reason": str(diverged), "frames": frames})
        raise RunFailed(f"{directory}: {diverged}") from None
    except KeyboardInterrupt:
        monitor.progress.close()
        raise RunInterrupted(_resume_hint(directory)) from None
    finally:
        model.logger.close()
    if monitor.checkpoints.is_stale:  # the final evaluation comes after the last periodic checkpoint
        monitor.checkpoints.checkpoint()


def _resume_hint(directory: Path) -> str:
    """Where a ``--resume`` of ``directory`` would continue from."""
    try:
        where = read_train_state(find_checkpoint(directory)).get("frames")
    except CheckpointError:
        where = None
    if where:
        return f"{directory}: continue from {where} frames with --resume"
    return f"{directory}: no checkpoint yet (start it again with --overwrite)"


def clear_run_dir(directory: Path) -> None:
    """Delete everything in ``directory`` but the writer's lock (``--overwrite``); links are removed, never
    followed."""
    for child in directory.iterdir() if directory.is_dir() else ():
        if child.name == LOCK_FILE:
            continue
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()


def read_rows(eval_path: Path) -> list[dict]:
    """The evaluations a resumed run has logged (none without ``eval.csv``).

    :raises TrainError: for a damaged ``eval.csv``
    """
    try:
        return read_eval_csv(eval_path) if eval_path.is_file() else []
    except EvalCsvError as err:
        raise TrainError(f"--resume: {err}: restore the file, or start the run again with --overwrite.") from None
