"""Train an imitation-from-observation agent on a Meta-World task: OT rewards, with or without ADS.

Usage (``ads-train`` is the same command when the package is installed)::

    python -m examples.train --task door-unlock-v3 --method ot-ads --obs state --frames 20000 \\
        --seed 1 --logdir runs/                      # quick CPU run (state, small networks)
    python -m examples.train --task basketball-v3 --method ot-ads --obs pixels --frames 2000000 \\
        --seed 1 --logdir runs/                      # the paper's setting (DrQ-v2, Table 1)
    python -m examples.train ... --resume            # continue a stopped run where it stopped
    python -m examples.plot runs/                    # success / gamma / k curves

What a run does

* **Environment**: :func:`ads_wrappers.envs.metaworld.make_metaworld_env` (reference horizon and
  camera per task, action repeat 2, new task variation per reset), wrapped by
  ``ADSRewardWrapper(Monitor(env), demos, ...)``; the learner only ever sees the proxy rewards. In the
  logs ``rollout/ep_rew_mean`` is the proxy return of training episodes (what the learner optimises)
  and ``rollout/ep_env_rew_mean`` the environment's own return.
* **Demos**: ``--demos PATH``, else ``<demo-dir>/<task>-<obs>.npz``; when that file does not exist the
  scripted expert records ``--num-demos`` successful episodes (``examples.generate_demos``) and they
  are saved there. Their metadata must match the task, the observation type and the environment
  settings (action repeat, horizon, and for images: camera, sizes, fast rendering).
* **Cost** (``--cost-encoder``): state runs compare raw state vectors with the Euclidean cost;
  pixel runs compare frozen ImageNet ResNet-50 features of the 224 px view of the same camera with
  the cosine cost, as the reference code (``identity`` compares the raw pixels of the agent's newest
  84 px frame instead, so no cost view is rendered; use it to smoke-test pixel runs without weights).
  ``--resnet-weights`` takes a local file instead of the ImageNet weights, e.g. one fine-tuned on the
  demos by ``examples.finetune_encoder`` (BYOL); ``--cost-encoder r3m --resnet-weights model.pt``
  uses R3M's pooled ResNet-50 features. ``--cost-encoder state`` (pixels) computes the OT cost and the
  recognizer's on the simulator's 39-d state (Euclidean) while the policy sees only pixels: the pixel learner
  measured apart from the cost encoder's weights (its demos, ``TASK-pixels-state-cost.npz``, hold the states
  as cost views; demos without them are refused).
* **Methods** (``--method``, the registry :mod:`sb3_integration.methods`; ``--help`` lists them with
  their paper sections): a reward source (``ot``, ``goal``, ``lis``) times a schedule, e.g. ``ot`` --
  OT rewards, fixed discount 0.99 (the paper's OT baseline); ``ot-ads`` -- OT rewards with Automatic
  Discount Scheduling (the reference code's progress rule, updated at every evaluation);
  ``ot-ads-paper`` (the paper's rule, updated after every training episode); ``ot-gamma<G>``,
  ``ot-exp<N>`` (constant and exponential discounts), ``ot-trunc-linear<N>``, ``ot-trunc-k``,
  ``ot-tiers<N>``, ``ot-tiers-k`` (truncation curricula), and ``goal-ads``, ``lis-exp1m``, ...;
  ``gaifo``, ``gaifo-ads``, ... -- GAIfO (:mod:`sb3_integration.gaifo`): a discriminator on single
  observations (the critic's encoder + trunk features for pixels, the raw state vector for state runs)
  trained against the replay buffer, one step per gradient step; its logits are the rewards (buffer
  reward scale fixed to 1), the wrapper computes only the costs (reward source ``none``), so the
  logged proxy returns of GAIfO runs are 0.
* **Learner** (``--algo``, ``--preset``): TD3 (the paper's DrQ-v2 learner is TD3-like; for state
  :class:`sb3_integration.td3_update.LeanTD3`, SB3's update to the bit, about 5 % less time) or SAC; for
  pixels the DrQ-v2 policies of :mod:`sb3_integration.drq`. ``--preset paper`` is the paper's Table 1
  (:func:`sb3_integration.hyperparams.drq_hyperparams`), the default for pixels; ``--preset cpu`` is
  :func:`sb3_integration.hyperparams.cpu_state_preset` (256-wide networks, batch 256, lr 3e-4, 12k
  seed frames, one update per agent step), the default for state; for pixels ``cpu`` keeps the DrQ
  policies with 256-wide heads, batch 128 and a 50k buffer.

Frames and steps

``--frames``, ``--eval-freq``, ``--checkpoint-freq`` and ``--learning-starts`` count **environment
frames** as the reference code (DrQ-v2 / ROT): ``frames = agent steps * action_repeat``, summed over
the ``--n-envs`` training envs. With the default action repeat 2, ``--frames 20000`` is 10 000 agent
steps (calls to ``env.step``; SB3's ``num_timesteps``). Evaluation frames are not counted. The
TensorBoard / ``progress.csv`` x axis is SB3's ``num_timesteps`` (agent steps); ``time/frames``
and ``eval.csv`` give frames.

``--stop-at-success RATE`` ends a run at its first evaluation whose success rate reaches RATE (a budget
pilot: the frames at which the env's own reward, ``--method env``, reaches a level); the checkpoint's
``train_state.json`` records it and ``benchmarks.sweep`` counts the run as done.

Evaluation: every ``--eval-freq`` frames, ``--eval-episodes`` deterministic episodes on a separate
environment (``ADSCallback(update_mode="eval")``); an episode is a success when the environment's
success flag is on for more than 3 of its steps, as the reference. ADS's progress recognizer is
updated from these episodes (the reference's schedule), except for ``*-ads-paper`` methods (the
paper's rule, updated after every training episode); runs with other schedules track k too but do
not use it (``*-trunc-k`` and ``*-tiers-k`` truncate to it). Evaluations always use the full horizon
and the full demos; truncation curricula shorten only the training episodes.

Output (``<logdir>/<task>/<method>/seed<seed>/``): ``config.json``, ``eval.csv`` (frames, success
rate, mean env reward, gamma, k, ...; rewritten atomically after every evaluation), ``progress.csv`` and
TensorBoard events (SB3 logger; stdout stays quiet, a progress bar on stderr shows frames/s),
``checkpoint/`` (:func:`sb3_integration.persistence.save_run`: model, replay buffer, recognizer,
gamma, reward scale; written to ``.checkpoint.tmp/`` and swapped in, every ``--checkpoint-freq``
frames and at the end; a save cut short by a kill leaves ``.checkpoint.tmp/``, which is removed, never
resumed from, when the run starts or resumes), ``last_eval.gif`` (the final evaluation's first episode
beside its matched demo, :mod:`examples.video`; ``--no-video``: none) and ``gamma_k.png`` (gamma and k
at each evaluation). ``--resume`` reloads ``checkpoint/`` and continues to
``--frames`` with the same gamma, k, reward scale, replay buffer and frame counter; it refuses when the settings in
``config.json`` differ (only ``--frames``, ``--stop-at-success``, ``--device``, ``--checkpoint-freq``,
``--torch-threads``, the progress bar, ``--no-video`` and the path spelling of ``--demos`` / ``--logdir`` may change).

This file reads top to bottom: the arguments, then :func:`train` (run directory, demos, environment,
learner, loop). Setup and validation are in :mod:`examples.run_setup`; the progress bar, ``eval.csv``,
``progress.csv`` and checkpoints in :mod:`examples.monitor`.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ads_wrappers.frames import steps_to_frames
from sb3_integration.callback import ADSCallback
from sb3_integration.methods import Method, methods_help

from .common import (
    DIE_WITH_PARENT_ENV,
    CliParser,
    RunDirLocked,
    UnsafeRunDir,
    die_with_parent,
    fraction_arg,
    frames_arg,
    int_arg,
    lock_run_dir,
    positive_float,
    refuse_links,
    run_path,
    seed_arg,
    write_json,
)
from .learner_settings import learner_settings
from .monitor import RunClock, RunMonitor
from .run_demos import check_same_demos, load_demos
from .run_dir import CONFIG_FILE, check_writable, file_digest, prepare_run_dir
from .run_learn import (
    RunFailed,
    RunInterrupted,
    build_model,
    callback_settings,
    checkpoint_to_resume,
    clear_run_dir,
    learn_run,
    resumed_run,
)
from .run_setup import (
    algo,
    hyperparams,
    learner_reward,
    make_encoder,
    make_envs,
    method_params,
    resolve_device,
    run_config,
    torch_threads,
)
from .run_spec import RunSpec, TrainError, parse_method, resolve_args
from .video import VIDEO_FILE, FinalEvalVideo

__all__ = ["Method", "TrainError", "build_parser", "cli", "main", "parse_method", "train"]


# --------------------------------------------------------------------------------------------------
# Arguments
# --------------------------------------------------------------------------------------------------
_positive_int = int_arg(1)
_non_negative_int = int_arg(0)


def _hidden(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected comma-separated sizes such as 256,256, got {text!r}") from err
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"expected comma-separated positive sizes such as 256,256, got {text!r}")
    return sizes


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Each default in the help once (not for ``None``, on/off switches, or a help that names its own), and the
    method list (epilog) kept as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "(default" in text
            or default is None
            or default is argparse.SUPPRESS
            or isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction)
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"


def build_parser(prog: str = "python -m examples.train") -> CliParser:
    """Command-line parser of ``python -m examples.train`` (``ads-train``); its errors are one line, exit status 2."""
    parser = CliParser(
        prog=prog,
        description=(
            "Imitation learning from observation with OT proxy rewards, with or without Automatic Discount "
            "Scheduling (ADS), on a Meta-World task (--task, demos recorded by its scripted expert) or any "
            "Gymnasium env with Box states or a render (--env, your demos). Frame counts are environment frames: "
            "frames = agent steps * action repeat (the reference code's convention)."
        ),
        epilog=methods_help(),
        formatter_class=_HelpFormatter,
    )
    for add_group in (_run_args, _demo_args, _cost_args, _learner_args, _evaluation_args, _env_args):
        add_group(parser)
    return parser


def _run_args(parser: CliParser) -> None:
    run = parser.add_argument_group("run")
    run.add_argument("--task", default=None, help="Meta-World v3 task, e.g. basketball-v3 (or --env)")
    run.add_argument(
        "--env",
        default=None,
        help="any registered Gymnasium env id instead of --task, e.g. Reacher-v5: its Box state observations, or "
        "its own render with --obs pixels (needs --demos or DEMO_DIR/ENV-OBS.npz: record them with ads-demos "
        "--env ENV --policy ...)",
    )
    run.add_argument("--env-kwargs", default=None, help="with --env: a JSON object passed to gymnasium.make")
    run.add_argument(
        "--method",
        default="ot-ads",
        help="<reward>[-<schedule>], e.g. ot (fixed gamma 0.99), ot-ads (scheduled gamma), ot-gamma0.9, "
        "goal-ads, ot-exp500k, ot-tiers250k: every method is listed below",
    )
    run.add_argument("--obs", choices=("state", "pixels"), default="state", help="agent observations")
    run.add_argument(
        "--frames",
        type=frames_arg(1),
        default=2_000_000,
        help="training budget in environment frames (agent steps * action repeat; the paper: 2M); "
        "150000, 150k and 1.5m are all accepted, as by every frame flag",
    )
    run.add_argument("--seed", type=seed_arg, default=1, help="seed of the run, 0 to 2**32 - 1")
    run.add_argument("--logdir", type=Path, default=Path("runs"), help="runs go to LOGDIR/TASK/METHOD/seedSEED/")
    run.add_argument("--resume", action="store_true", help="continue the run in its directory from its checkpoint")
    run.add_argument("--overwrite", action="store_true", help="delete an existing run in the run directory first")
    run.add_argument(
        "--trust-checkpoint",
        action="store_true",
        help="with --resume: also read a checkpoint of the older pickled format (ads_state.pkl, "
        "replay_buffer.pkl, model.zip); unpickling runs any code its author planted, so only for your own runs",
    )
    run.add_argument("--device", default="auto", help="torch device (auto: cuda if available)")
    run.add_argument(
        "--torch-threads",
        type=_non_negative_int,
        default=None,
        help="torch CPU threads (default: 1 for state runs -- fastest for small networks; torch's default for pixels)",
    )
    run.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")


def _demo_args(parser: CliParser) -> None:
    demos = parser.add_argument_group("demonstrations")
    demos.add_argument("--demos", type=Path, default=None, help="demo .npz (default DEMO_DIR/TASK-OBS.npz)")
    demos.add_argument("--demo-dir", type=Path, default=Path("demos"), help="where default demos are kept")
    demos.add_argument("--num-demos", type=_positive_int, default=10, help="demos used (recorded when missing)")
    demos.add_argument("--demo-seed", type=seed_arg, default=0, help="seed of demos recorded on the fly")


def _cost_args(parser: CliParser) -> None:
    cost = parser.add_argument_group("reward and schedule")
    cost.add_argument(
        "--cost-encoder",
        choices=("identity", "resnet50", "r3m", "state"),
        default=None,
        help="cost features (default: identity for state, resnet50 for pixels); resnet50 encodes the "
        "224 px cost view (layer4); r3m: R3M's ResNet-50 (2048-d pooled), --resnet-weights = its model.pt; "
        "identity on pixels compares the raw pixels of the agent's newest 84 px frame (no cost view is "
        "rendered, no weights needed); state (pixels only): the OT cost and the recognizer compare the "
        "simulator's states while the policy sees only pixels (demos record the states; no weights needed)",
    )
    cost.add_argument(
        "--resnet-weights",
        default="imagenet",
        help="resnet50: 'imagenet' or a torchvision resnet50 .pth (e.g. from examples.finetune_encoder); "
        "r3m: the path of R3M's model.pt (required)",
    )
    cost.add_argument(
        "--cost-features",
        default=None,
        metavar="MODULE:FUNCTION",
        help="--env state runs: a function mapping a batch of observations (n, obs_dim) to the features (n, d) "
        "that the OT cost and the progress recognizer compare, for demos and agent alike (e.g. "
        "examples.gym_envs:reacher_goal_features: goal-relative features, so that demos reaching different "
        "goals agree); it is imported, so name only code you trust",
    )
    cost.add_argument("--ads-lambda", type=float, default=0.9, help="strictness lambda of the progress test")
    cost.add_argument("--ads-alpha", type=float, default=0.2, help="gamma = alpha ** (1 / k)")


def _learner_args(parser: CliParser) -> None:
    learner = parser.add_argument_group("learner")
    learner.add_argument("--algo", choices=("td3", "sac"), default="td3", help="the off-policy learner")
    learner.add_argument(
        "--preset",
        choices=("cpu", "paper"),
        default=None,
        help="hyperparameters: paper = Table 1 (DrQ-v2; default for pixels), cpu = small networks "
        "(default for state); see sb3_integration.hyperparams",
    )
    learner.add_argument("--batch-size", type=_positive_int, default=None, help="override the preset")
    learner.add_argument("--buffer-size", type=_positive_int, default=None, help="override the preset")
    learner.add_argument("--hidden", type=_hidden, default=None, help="MLP sizes, e.g. 256,256 (override)")
    learner.add_argument("--lr", type=positive_float, default=None, help="learning rate (override the preset)")
    learner.add_argument(
        "--learning-starts",
        type=frames_arg(0),
        default=None,
        help="frames of random actions before learning (override the preset)",
    )
    learner.add_argument(
        "--train-freq",
        type=_positive_int,
        default=None,
        help="agent steps between updates (SB3 train_freq; override the preset: 1 for --preset cpu on "
        "states, DrQ-v2's 2 otherwise)",
    )
    learner.add_argument(
        "--gradient-steps",
        type=_positive_int,
        default=None,
        help="gradient steps per update (override the preset's 1); updates per agent step = "
        "gradient-steps / train-freq",
    )
    learner.add_argument("--n-envs", type=_positive_int, default=1, help="parallel training envs")
    learner.add_argument(
        "--vec-env",
        choices=("auto", "dummy", "subproc"),
        default="auto",
        help="how the --n-envs envs run: auto = SubprocVecEnv (one process each, rendering in parallel) for "
        "pixels with n-envs > 1, else DummyVecEnv (in this process)",
    )


def _evaluation_args(parser: CliParser) -> None:
    evaluation = parser.add_argument_group("evaluation and checkpoints")
    evaluation.add_argument("--eval-freq", type=frames_arg(1), default=10_000, help="frames between evaluations")
    evaluation.add_argument("--eval-episodes", type=_positive_int, default=10, help="deterministic episodes")
    evaluation.add_argument(
        "--checkpoint-freq",
        type=frames_arg(0),
        default=100_000,
        help="frames between checkpoints (0: only at the end)",
    )
    evaluation.add_argument(
        "--stop-at-success",
        type=fraction_arg("a success rate"),
        default=None,
        metavar="RATE",
        help="stop at the first evaluation whose success rate reaches RATE (a budget pilot: frames to a "
        "level); the checkpoint records it, and benchmarks.sweep counts the run as done",
    )
    evaluation.add_argument(
        "--no-save-buffer",
        dest="save_buffer",
        action="store_false",
        help="do not save the replay buffer in checkpoints (smaller; a resumed run starts with an empty buffer)",
    )


def _env_args(parser: CliParser) -> None:
    env = parser.add_argument_group("environment")
    env.add_argument(
        "--action-repeat",
        type=_positive_int,
        default=None,
        help="env steps per action (default 2 for --task, 1 for --env)",
    )
    env.add_argument("--episode-length", type=_positive_int, default=None, help="env steps (default: task's)")
    env.add_argument("--camera", default=None, help="camera (default: task's)")
    env.add_argument("--img-size", type=_positive_int, default=84, help="agent frames (pixels)")
    env.add_argument("--frame-stack", type=_positive_int, default=3, help="stacked frames (pixels)")
    env.add_argument("--cost-view-size", type=_positive_int, default=224, help="cost-encoder frames")
    env.add_argument(
        "--fast-render",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="render without shadows / reflections / multisampling (default: on without a CUDA GPU, where "
        "software rendering makes it about 9x faster; demos must be recorded the same way)",
    )
    env.add_argument(
        "--no-video",
        dest="video",
        action="store_false",
        help="do not write RUN_DIR/last_eval.gif (the last evaluation's first episode beside its matched demo)",
    )


# --------------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------------
def train(args: argparse.Namespace) -> Path:
    """Run (or resume) the training run that parsed ``args`` describe; return its directory.

    :raises TrainError: for bad input, before anything is trained
    """
    spec = resolve_args(args)  # resolved once: everything below reads the frozen spec
    device = resolve_device(spec.device)
    directory = run_path(spec.logdir, spec.task, spec.method, spec.seed)
    check_writable(spec.logdir)
    try:
        with lock_run_dir(directory):  # one writer per run directory
            if not spec.overwrite:  # --overwrite removes every link (never its target) before writing
                refuse_links(directory)
            saved_config = prepare_run_dir(spec, directory)
            with torch_threads(spec):
                return _train(spec, device, directory, saved_config)
    except (RunDirLocked, UnsafeRunDir) as err:
        raise TrainError(str(err)) from None


def _train(spec: RunSpec, device: str, directory: Path, saved_config: dict | None) -> Path:
    method = spec.method_spec
    encoder = make_encoder(spec, device)  # before the demos: missing weights fail fast
    demos, demo_path = load_demos(spec)
    digest = file_digest(demo_path)
    check_same_demos(saved_config, demo_path, digest, directory)
    checkpoint, start_state = checkpoint_to_resume(spec, directory)
    start_steps = int(start_state.get("agent_steps", 0))
    venv, eval_env = make_envs(spec, demos, demo_path, encoder, device, start_steps)  # reseeded when resuming
    algo_class, policy = algo(spec)
    today = method_params(method, hyperparams(spec, venv))  # GAIfO: buffer reward scale fixed to 1
    params = learner_settings(spec, today, saved_config)  # a resumed run: the settings its config.json records
    _note_seed_frames(spec, params)
    extra_reward = learner_reward(method, demos, params)  # GAIfO's discriminator, else None
    model = build_model(algo_class, policy, venv, spec, device, params)
    if checkpoint is None:
        ads_callback = _new_run(spec, method, directory, eval_env, extra_reward)
        config = run_config(spec, method, device, demos, demo_path, digest, algo_class, params, directory)
        write_json(directory / CONFIG_FILE, config)
        rows: list[dict] = []
    else:  # the model above, built with the run's settings, takes the saved weights, counters and buffer
        model, ads_callback, rows = resumed_run(spec, checkpoint, model, eval_env, extra_reward, start_steps)
    learner = spec.method_spec.learner_entry
    if learner is not None and learner.takes_demos:  # e.g. BCO clones the demos (not saved with the model)
        model.set_demos(demos.observations)
    total_steps = spec.total_steps
    if total_steps <= model.num_timesteps:
        if spec.progress:
            done = steps_to_frames(model.num_timesteps, spec.action_repeat)
            print(f"{directory}: already at {done} frames (>= --frames {spec.frames}).", file=sys.stderr)
        return directory
    video = FinalEvalVideo(demos, directory / VIDEO_FILE, stop_at_success=spec.stop_at_success) if spec.video else None
    clock = RunClock.resumed(start_state)
    monitor = RunMonitor(directory, spec, steps_to_frames(total_steps, spec.action_repeat), rows, clock, video)
    ads_callback.add_callback_after_eval(*monitor.callbacks)
    learn_run(spec, model, ads_callback, monitor, total_steps, resumed=checkpoint is not None)
    venv.close()
    eval_env.close()
    if spec.progress:
        last, stopped = (rows[-1] if rows else {}), monitor.log.stopped_at is not None
        print(
            f"{directory}: {steps_to_frames(model.num_timesteps, spec.action_repeat)} frames; last evaluation: success "
            f"{last.get('success_rate')}, gamma {last.get('gamma', float('nan')):.4f}, k {last.get('k')}"
            + (f" (stopped: success reached --stop-at-success {spec.stop_at_success})" if stopped else ""),
            file=sys.stderr,
        )
    return directory


def _note_seed_frames(spec: RunSpec, params: dict[str, Any]) -> None:
    """Say so when the preset's random seed frames take a quarter of the budget or more (a short run on a
    short-horizon env), and how to change them."""
    seed_frames = steps_to_frames(int(params.get("learning_starts", 0)), spec.action_repeat)
    if spec.progress and spec.learning_starts is None and seed_frames >= 0.25 * spec.frames:
        print(
            f"note: --preset {spec.preset} collects {seed_frames} frames with random actions before it learns, "
            f"{seed_frames / spec.frames:.0%} of --frames {spec.frames}: set --learning-starts to change that.",
            file=sys.stderr,
        )


def _new_run(spec: RunSpec, method: Method, directory: Path, eval_env: Any, extra_reward: Any) -> ADSCallback:
    """A fresh run directory and the run's ADS callback."""
    if spec.overwrite:
        clear_run_dir(directory)
    check_writable(directory)
    return ADSCallback(eval_env=eval_env, learner_reward=extra_reward, **callback_settings(spec))


def main(argv: Sequence[str] | None = None, prog: str = "python -m examples.train") -> Path:
    """Command-line entry point; returns the run directory. Bad input exits with status 2 and a message."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if os.environ.get(DIE_WITH_PARENT_ENV):  # started by benchmarks.sweep: never outlive it
        die_with_parent(int(os.environ[DIE_WITH_PARENT_ENV]))
    try:
        return train(args)
    except TrainError as err:  # a usage error, but not a syntax one: the message alone, without the usage text
        parser.fail(err)
    except RunFailed as err:  # the run is marked failed (failed.json): exit 1, no traceback
        parser.exit(1, f"{parser.prog}: run failed: {' '.join(str(err).split())}\n")
    except (RunInterrupted, KeyboardInterrupt) as err:  # Ctrl-C: 130, as a shell reports SIGINT
        hint = " ".join(str(err).split()) or "nothing was saved after the last checkpoint"
        parser.exit(130, f"{parser.prog}: interrupted; {hint}\n")
    except OSError as err:
        if err.errno != errno.ENOSPC:
            raise
        where = f" ({err.filename})" if err.filename else ""
        parser.fail(  # every file is written atomically: what was saved before is intact
            f"no space left on the device{where}: free some space under --logdir {args.logdir} (or choose another), "
            "then continue with --resume from the last checkpoint, which is intact"
        )
    raise AssertionError("unreachable")


def cli() -> None:
    """Console entry point ``ads-train`` (exit status 0, or 2 for bad input)."""
    main(prog="ads-train")


if __name__ == "__main__":
    main()
