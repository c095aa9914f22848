"""The per-run video of ``examples.train``: the last evaluation's first episode beside its matched demo.

``RUN_DIR/last_eval.gif`` shows, frame by frame, the task camera of the first episode of the run's last
evaluation (the final one, or the one that ``--stop-at-success`` stopped the run at; left) beside the demo
that episode matched best (right: the demo with the largest OT score, ``info["ads"]["demo_index"]``;
:func:`matched_demo`), with a caption (frame index, success so far, demo index). Off with ``--no-video``.

* Agent side: :class:`EpisodeRecorder`, a Gymnasium wrapper around the first env of the final evaluation's
  episodes only (every evaluation's under ``--stop-at-success``; :class:`FinalEvalVideo`, a child of the
  run's ADSCallback, hands it to that evaluation, which runs its episodes through it without changing the
  eval env), renders the reset frame and every step of one episode with its own small renderer (``size``
  px, no shadows or reflections).
  State runs render nothing else, so only that episode (about 64 frames) pays for rendering.
* Demo side (:func:`demo_frames`): the demos' stored cost views (pixel demos), resized; else, for demos
  recorded by the scripted expert (``examples.generate_demos``: ``metadata["seed"]``, attempt ``a`` reset
  with ``seed + a``), a replay: the attempt whose reset observation equals the demo's first one is reset
  again and the expert replayed and rendered (the replayed observations are checked against the demo's).
  Where neither is possible the GIF holds the agent side alone and the reason is logged.

The GIF is written atomically (:func:`ads_wrappers.atomic.atomic_write`, Pillow).

Runs that finished before this video existed (or ran with ``--no-video``) get the same picture of
their *final policy* from their last checkpoint::

    python -m examples.video RUN_DIR [--out RUN_DIR/final_policy.gif]   # the checkpoint's weights, nothing unpickled
    python -m examples.video RUN_DIR --model other.zip --trust-checkpoint  # an SB3 zip (unpickled: trusted only)

It plays one deterministic episode on the first task variation of the run's evaluation env (the
evaluation seed of ``examples.train``), which is not necessarily the variation of the run's last
evaluation: hence its own file name, ``final_policy.gif``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, SupportsFloat

import cv2
import gymnasium as gym
import numpy as np

from ads_wrappers.atomic import atomic_write, check_writable_file
from ads_wrappers.contract import INFO_KEY
from ads_wrappers.demos import DemoSet
from sb3_integration.evaluation import EvalEventCallback, EvalResult

from .common import CliParser, int_arg, reaches_stop

if TYPE_CHECKING:
    from io import BufferedWriter

    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

__all__ = [
    "VIDEO_FILE",
    "EpisodeRecorder",
    "FinalEvalVideo",
    "VideoError",
    "compose",
    "demo_frames",
    "matched_demo",
    "read_gif",
    "write_gif",
]

VIDEO_FILE = "last_eval.gif"
FINAL_POLICY_FILE = "final_policy.gif"
CAPTION_HEIGHT = 16


def _log(message: str) -> None:
    print(f"video: {message}", file=sys.stderr)


class EpisodeRecorder(gym.Wrapper):
    """Renders the task camera after the next reset and every step of that one episode.

    :param env: an env made by :func:`~ads_wrappers.envs.metaworld.make_metaworld_env`, wrapped or not
    :param size: side of the rendered frames (pixels)
    """

    def __init__(self, env: gym.Env, size: int = 128) -> None:
        from ads_wrappers.envs.metaworld import find_metaworld_wrapper
        from ads_wrappers.envs.mujoco_render import CameraRenderer

        super().__init__(env)
        self._world = find_metaworld_wrapper(env)
        self._renderer = CameraRenderer(self._world.base_env.model, self._world.camera, size, fast=True)
        self.frames: list[np.ndarray] = []
        self.successes: list[bool] = []  # info["success"] after each frame (False at the reset)
        self.final_info: dict[str, Any] | None = None  # the info of the episode's last step
        self._recording = False

    @property
    def done(self) -> bool:
        """Whether the recorded episode has ended."""
        return self.final_info is not None

    def _render(self) -> np.ndarray:
        return self._renderer.render(self._world.base_env.data)

    def render_now(self) -> np.ndarray:
        """One frame of the simulator's current state (checks that the renderer works; nothing is recorded)."""
        return self._render()

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        if not self.done:
            self._recording = True
            self.frames, self.successes = [self._render()], [False]
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._recording:
            self.frames.append(self._render())
            self.successes.append(bool(info.get("success", False)))
            if terminated or truncated:
                self._recording = False
                self.final_info = dict(info)
        return obs, reward, terminated, truncated, info

    def close_renderer(self) -> None:
        """Free the render context (the wrapped env stays open)."""
        self._renderer.close()


# --------------------------------------------------------------------------------------------------
# The demo side
# --------------------------------------------------------------------------------------------------
def _resize(frames: np.ndarray, size: int) -> np.ndarray:
    return np.stack([cv2.resize(np.asarray(f), (size, size), interpolation=cv2.INTER_AREA) for f in frames])


def demo_frames(demos: DemoSet, index: int, size: int = 128) -> tuple[np.ndarray | None, str]:
    """Frames ``(L, size, size, 3)`` uint8 of demo ``index`` and how they were obtained (or why not: ``None``).

    :param demos: the run's demos (their metadata as written by ``examples.generate_demos``)
    :param index: the demo
    :param size: side of the frames
    """
    if demos.cost_views is not None:
        views = np.asarray(demos.cost_views[index])
        if views.ndim == 4 and views.shape[-1] == 3:
            return _resize(views, size), "stored cost views"
    meta = demos.metadata
    if meta.get("source") != "policy" or meta.get("seed") is None or "task" not in meta:
        return None, "the demo file has no cost views and no record of the expert's reset seeds"
    try:
        from ads_wrappers.envs.metaworld import MetaWorldSettings, make_metaworld_env
        from ads_wrappers.envs.metaworld_tasks import expert_policy
        from ads_wrappers.envs.mujoco_render import CameraRenderer

        fields = {f.name for f in dataclasses.fields(MetaWorldSettings)}
        settings = MetaWorldSettings(**{k: v for k, v in meta.items() if k in fields})
        env = make_metaworld_env(meta["task"], "state", settings=settings, render_cost_view=False)
    except (ImportError, ValueError, TypeError) as err:
        return None, f"cannot rebuild the demos' environment ({err})"
    try:
        target = np.asarray(demos.observations[index])
        attempts = int(meta.get("attempts", len(demos)))
        policy = expert_policy(meta["task"])
        state_obs = meta.get("obs_type", "state") == "state"
        # demo i was kept at attempt i or later: the attempt whose reset state is the demo's first one
        # (pixel demos: only when every attempt was kept, then attempt i)
        candidates = range(index, attempts) if state_obs else range(index, index + int(meta.get("success_rate") == 1.0))
        for attempt in candidates:
            obs, info = env.reset(seed=int(meta["seed"]) + attempt)
            if not state_obs or np.allclose(obs, target[0], atol=1e-6):
                break
        else:
            return None, f"no recorded reset seed is known to reproduce demo {index}"
        renderer = CameraRenderer(env.base_env.model, env.camera, size, fast=True)
        try:
            frames, states = [renderer.render(env.base_env.data)], [obs]
            for _ in range(len(target) - 1):
                obs, _, terminated, truncated, info = env.step(policy(info["state"]))
                frames.append(renderer.render(env.base_env.data))
                states.append(obs)
                if terminated or truncated:
                    break
        finally:
            renderer.close()
    finally:
        env.close()
    how = f"replayed from reset seed {int(meta['seed']) + attempt}"
    if state_obs:
        gap = float(np.abs(np.stack(states) - target[: len(states)]).max()) if len(states) == len(target) else np.inf
        if not gap <= 1e-4:
            how += f" (diverges from the recorded demo: max |state diff| {gap:.3g})"
    return np.stack(frames), how


def matched_demo(payload: dict[str, Any] | None) -> int | None:
    """The demo an episode matched best: the payload's ``demo_index``; when every demo scored alike (the wrapper
    of a learner-side reward such as GAIfO's scores nothing), the OT match computed from the payload's costs.
    """
    if not payload:
        return None
    scores = np.asarray(payload.get("demo_scores", []), dtype=np.float64)
    if scores.size > 1 and np.all(scores == scores[0]):
        from ads_wrappers.rewards import make_reward_source

        return int(make_reward_source("ot")(payload["costs"], payload["demo_lengths"]).demo_index)
    return int(payload["demo_index"])


# --------------------------------------------------------------------------------------------------
# Composition and GIF files
# --------------------------------------------------------------------------------------------------
def _caption(width: int, text: str) -> np.ndarray:
    strip = np.zeros((CAPTION_HEIGHT, width, 3), dtype=np.uint8)
    cv2.putText(strip, text, (3, CAPTION_HEIGHT - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return strip


def compose(
    agent: Sequence[np.ndarray],
    successes: Sequence[bool],
    demo: np.ndarray | None,
    demo_index: int | None,
) -> list[np.ndarray]:
    """One image per agent frame: agent | demo (its frame at the same index, the last one past its end), captioned.

    :param agent: the episode's frames ``(H, W, 3)``
    :param successes: ``info["success"]`` after each frame
    :param demo: the demo's frames (same size), or ``None`` for the agent side alone
    :param demo_index: the matched demo (caption)
    """
    out = []
    seen = False
    for t, frame in enumerate(agent):
        seen = seen or bool(successes[t])
        panels = [np.asarray(frame)]
        if demo is not None:
            panels.append(np.asarray(demo[min(t, len(demo) - 1)]))
        image = np.concatenate(panels, axis=1)
        text = f"agent t {t}/{len(agent) - 1} success {'yes' if seen else 'no'}"
        if demo_index is not None:
            text += f"  | demo {demo_index}" + ("" if demo is not None else " (not shown)")
        out.append(np.concatenate([image, _caption(image.shape[1], text)], axis=0))
    return out


def write_gif(path: str | Path, frames: Sequence[np.ndarray], fps: float = 20.0) -> Path:
    """Write RGB uint8 frames as a looping GIF, atomically."""
    from PIL import Image

    images = [Image.fromarray(np.ascontiguousarray(f)) for f in frames]
    duration = max(20, int(round(1000.0 / fps)))

    def write(f: BufferedWriter) -> None:
        images[0].save(f, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0)

    return atomic_write(path, write)


def read_gif(path: str | Path) -> np.ndarray:
    """All frames of a GIF as ``(n, H, W, 3)`` uint8."""
    from PIL import Image, ImageSequence

    with Image.open(path) as image:
        return np.stack([np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(image)])


# --------------------------------------------------------------------------------------------------
# The final evaluation
# --------------------------------------------------------------------------------------------------
class FinalEvalVideo(EvalEventCallback):
    """A child of the run's ADSCallback: records the first episode of the run's last evaluation and writes the GIF.

    It gives the final evaluation an :class:`EpisodeRecorder` for its first env (:meth:`episode_wrapper`; the
    evaluation runs its episodes through it, the eval env itself is not changed) and writes the GIF when that
    evaluation's result comes (:meth:`on_eval`). Under ``--stop-at-success`` any evaluation can be the last
    (the one whose success reaches the level ends the run), so then every evaluation's first episode is
    recorded (a 128 px fast render of one episode) and the GIF is written by the final one or by the one
    that stops the run (:func:`~examples.common.reaches_stop`).

    :param demos: the run's demos
    :param path: the GIF to write
    :param size: side of each panel (pixels)
    :param fps: GIF frame rate
    :param stop_at_success: the run's ``--stop-at-success`` level (``None``: the run ends at its budget)
    """

    def __init__(
        self,
        demos: DemoSet,
        path: str | Path,
        size: int = 128,
        fps: float = 20.0,
        stop_at_success: float | None = None,
    ) -> None:
        super().__init__()
        self.demos, self.path = demos, Path(path)
        self.size, self.fps = int(size), float(fps)
        self.stop_at_success = stop_at_success
        self._no_success_signal = False  # an env without one never stops at a success level
        self.recorder: EpisodeRecorder | None = None
        self._disabled = False

    def episode_wrapper(self, final: bool) -> Callable[[gym.Env], gym.Env] | None:
        """The recorder for the first env of an evaluation that can be the last; ``None`` for the others (or an
        env it cannot record)."""
        can_be_last = final or (self.stop_at_success is not None and not self._no_success_signal)
        return self._record if can_be_last and not self._disabled else None

    def _record(self, env: gym.Env) -> gym.Env:
        self._close()
        try:
            self.recorder = EpisodeRecorder(env, self.size)
            self.recorder.render_now()  # a renderer that cannot draw (no GL) is found here, not mid-episode
        except Exception as err:  # the video is optional: any failure to render turns it off, never the run
            self._close()
            self._disabled = True
            _log(f"not recorded: {type(err).__name__}: {err}")
            return env
        return self.recorder

    def _close(self) -> None:
        if self.recorder is not None:
            self.recorder.close_renderer()
            self.recorder = None

    def _on_eval(self, result: EvalResult) -> bool:
        self._no_success_signal = result.success_rate is None
        if result.final or reaches_stop(self.stop_at_success, result.success_rate):
            self.write()
        else:
            self._close()  # recorded in case it was the last; it was not
        return True

    def _on_training_end(self) -> None:
        self._close()  # a final evaluation cut short

    def write(self) -> Path | None:
        """Write the GIF of the recorded episode and free the recorder (``None`` when no episode ended)."""
        recorder = self.recorder
        self._close()
        if recorder is None or recorder.final_info is None:  # none ended
            return None
        index = matched_demo(recorder.final_info.get(INFO_KEY))
        if index is None:
            demo, how = None, "no info['ads'] payload"
        else:
            demo, how = demo_frames(self.demos, int(index), self.size)
        if demo is None:
            _log(f"the agent side alone in {self.path.name}: {how}")
        frames = compose(recorder.frames, recorder.successes, demo, None if index is None else int(index))
        return write_gif(self.path, frames, self.fps)


# --------------------------------------------------------------------------------------------------
# A saved run's final policy (command line)
# --------------------------------------------------------------------------------------------------
class VideoError(ValueError):
    """A run, model or output path ``python -m examples.video`` cannot use (the message names it and the fix)."""


def check_gif_path(path: Path) -> Path:
    """``path`` if the GIF can be written there (checked before any rendering).

    :raises VideoError: when a file stands where a folder is needed, ``path`` is a folder, or it is read-only
    """
    try:
        return check_writable_file(path)
    except ValueError as err:
        raise VideoError(f"--out: {err} Choose another --out.") from None


def _read_config(path: Path) -> dict[str, Any]:
    """A run's ``config.json``, checked to hold what the video needs."""
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: pass the directory of an examples.train run.")
    try:
        config = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise VideoError(f"{path} is not a config.json written by examples.train ({err}).") from None
    missing = [key for key in ("args", "demos", "env") if not isinstance(config, dict) or key not in config]
    if missing:
        raise VideoError(f"{path} is not a config.json written by examples.train (no {', '.join(missing)}).")
    return config


def _load_policy(algo_class: type[OffPolicyAlgorithm], path: Path) -> Any:
    """The SB3 model saved at ``path``, on the CPU."""
    try:
        return algo_class.load(path, device="cpu")
    except Exception as err:  # SB3 raises many kinds for a file it cannot read (zipfile, pickle, torch, KeyError)
        reason = " ".join(str(err).split())[:200]
        raise VideoError(
            f"{path} is not a {algo_class.__name__} model saved by examples.train ({type(err).__name__}: {reason}): "
            "pass --model RUN/checkpoint/model.zip of this run."
        ) from None


def _checkpoint_policy(
    checkpoint: Path, spec: Any, algo_class: type, policy_class: Any, env: Any, config: dict[str, Any]
) -> Any:
    """The run's learner, built with the settings its ``config.json`` records (an older record: today's, which
    need only give the weights' shapes), with the checkpoint's weights (nothing unpickled)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_integration.persistence import CheckpointError, load_weights

    from .learner_settings import learner_settings
    from .run_setup import hyperparams
    from .run_spec import TrainError

    venv = DummyVecEnv([lambda: env])
    today = hyperparams(spec, venv)
    try:
        params = learner_settings(spec, today, config)
    except TrainError:  # recorded before settings were data, and today's differ: shapes are what matter here
        params = today
    learner = algo_class(policy_class, venv, device="cpu", **params)
    try:
        load_weights(checkpoint, learner)
    except CheckpointError as err:
        raise VideoError(str(err)) from None
    return learner


def render_final_policy(
    run: str | Path,
    model: str | Path | None = None,
    out: str | Path | None = None,
    size: int = 128,
    trust: bool = False,
) -> Path:
    """Play one deterministic episode of a saved run's policy beside its matched demo; write the GIF.

    :param run: the run directory (``config.json`` of ``examples.train``)
    :param model: an SB3 model zip to play instead of the run's checkpoint (unpickled: needs ``trust``)
    :param out: the GIF (default ``RUN/final_policy.gif``)
    :param size: side of each panel (pixels)
    :param trust: allow unpickling ``model`` (only for a file whose author you trust)
    :raises FileNotFoundError: when the config, the checkpoint or the demos are missing
    :raises VideoError: for an ``out`` that cannot be written, a damaged config or checkpoint, demos that do
        not fit the run, or an untrusted or unreadable model zip
    """
    from .run_demos import load_demos
    from .run_dir import CONFIG_FILE
    from .run_setup import EVAL_ENV_INDEX, algo, env_seed, make_encoder, make_env
    from .run_spec import PATHS_KEY, PATHS_RELATIVE_TO_RUN, RunSpec, TrainError

    run = Path(run)
    out = check_gif_path(Path(out) if out is not None else run / FINAL_POLICY_FILE)
    config = _read_config(run / CONFIG_FILE)
    try:
        base = run if config.get(PATHS_KEY) == PATHS_RELATIVE_TO_RUN else None  # older: as written
        demos_path = Path(config["demos"]["path"]) if base is None else run / config["demos"]["path"]
        spec = RunSpec.from_config(config["args"], base=base, demos=demos_path)
    except (KeyError, TypeError, TrainError) as err:
        raise VideoError(f"{run / CONFIG_FILE} does not describe an examples.train run ({err}).") from None
    if spec.env is not None:
        raise VideoError(f"{run} is an --env run: examples.video renders Meta-World runs (--task) only.")
    if spec.cost_features is not None:  # nothing a run directory names is imported
        raise VideoError(
            f"{run} names --cost-features {spec.cost_features}, a function examples.video does not import from a "
            "run directory: render it in your own code (examples.video.EpisodeRecorder) with that function."
        )
    if model is not None and not Path(model).is_file():
        raise FileNotFoundError(f"{model} not found: pass an SB3 model zip, or leave --model out for the checkpoint.")
    if model is None and not (run / "checkpoint").is_dir():
        raise FileNotFoundError(f"{run / 'checkpoint'} not found: the run saved no checkpoint.")
    if model is not None and not trust:
        raise VideoError(
            f"{model} is an SB3 zip, which is unpickled to load it and so can run any code its author put in "
            "it: pass --trust-checkpoint if you trust who wrote it (the run's own checkpoint needs no trust)."
        )
    if spec.demos is None or not spec.demos.is_file():
        raise FileNotFoundError(f"the run's demos {spec.demos} are missing (they are needed for the matched demo).")
    try:
        demos, _ = load_demos(spec)  # the run's first num_demos demos, checked against its settings
    except TrainError as err:
        raise VideoError(f"the run's demos: {err}") from None
    algo_class, policy_class = algo(spec)
    seed = env_seed(spec.seed, EVAL_ENV_INDEX, 0)  # the run's evaluation env, as examples.train builds it
    wrapped = make_env(spec, demos, make_encoder(spec, "cpu"), seed, on_unclaimed="ignore")
    if model is not None:
        policy = _load_policy(algo_class, Path(model))
    else:
        policy = _checkpoint_policy(run / "checkpoint", spec, algo_class, policy_class, wrapped, config)
    recorder = EpisodeRecorder(wrapped, size)
    obs, _ = recorder.reset()
    while not recorder.done:
        action, _ = policy.predict(obs, deterministic=True)
        obs, *_ = recorder.step(action)
    index = matched_demo((recorder.final_info or {}).get(INFO_KEY))
    demo, how = demo_frames(demos, int(index), size) if index is not None else (None, "no payload")
    if demo is None:
        _log(f"the agent side alone: {how}")
    frames = compose(recorder.frames, recorder.successes, demo, index)
    recorder.close_renderer()
    return write_gif(out, frames)


def main(argv: Sequence[str] | None = None) -> Path:
    """``python -m examples.video RUN_DIR``: the GIF of a saved run's final policy (see the module docstring)."""
    parser = CliParser(prog="python -m examples.video", description=main.__doc__)
    parser.add_argument("run", type=Path, help="an examples.train run directory")
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        help="an SB3 model zip to play instead of RUN/checkpoint's weights (needs --trust-checkpoint)",
    )
    parser.add_argument("--out", type=Path, default=None, help="GIF path (default RUN/final_policy.gif)")
    parser.add_argument("--size", type=int_arg(16), default=128, help="panel side in pixels")
    parser.add_argument(
        "--trust-checkpoint",
        action="store_true",
        help="allow unpickling --model (an SB3 zip can run any code its author put in it)",
    )
    args = parser.parse_args(argv)
    try:
        path = render_final_policy(args.run, args.model, args.out, args.size, trust=args.trust_checkpoint)
    except (FileNotFoundError, VideoError) as err:
        parser.fail(err)
    print(path)
    return path


if __name__ == "__main__":
    main()
