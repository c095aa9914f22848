"""What ``examples.train`` writes while it learns: progress bar, ``eval.csv``, logs and checkpoints.

* :class:`RunMonitor` -- the children of the run's :class:`~sb3_integration.callback.ADSCallback`
  (``callback_after_eval``), each told of every evaluation with its
  :class:`~sb3_integration.evaluation.EvalResult` and given the callback's hooks after the callback's own
  work, so their order does not matter: :class:`ProgressBar` (stderr), :class:`EvalLog` (one ``eval.csv``
  row and ``eval/*`` log entries per evaluation, ``--stop-at-success``, ``gamma_k.png`` at the end),
  :class:`Checkpoints` (every ``--checkpoint-freq`` frames) and the final evaluation's ``last_eval.gif``
  (:class:`~examples.video.FinalEvalVideo`);
* :func:`make_logger` -- SB3 logger writing ``progress.csv`` (continued on ``--resume`` by
  :class:`ResumableCSVOutputFormat`) and TensorBoard events, nothing on stdout;
* :func:`save_checkpoint` / :func:`find_checkpoint` / :func:`clean_stale_checkpoints` -- ``checkpoint/``
  is written into ``.checkpoint.tmp/`` and swapped in (the previous one, moved to ``.checkpoint.old/``,
  stays until then).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, cast

from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from tqdm.auto import tqdm

from ads_wrappers.atomic import open_no_follow
from ads_wrappers.frames import steps_to_frames
from sb3_integration.callback import ADSCallback
from sb3_integration.evaluation import EvalEventCallback, EvalResult
from sb3_integration.persistence import CheckpointError, save_run

from .common import EVAL_FIELDS, STOPPED_AT_SUCCESS_KEY, atomic_write_text, reaches_stop, write_eval_csv, write_json
from .run_spec import RunSpec
from .video import FinalEvalVideo

__all__ = [
    "CHECKPOINT_DIR",
    "EVAL_FILE",
    "Checkpoints",
    "EvalLog",
    "NoFollowCSVOutputFormat",
    "ProgressBar",
    "TRAIN_STATE_FILE",
    "ResumableCSVOutputFormat",
    "RunMonitor",
    "clean_stale_checkpoints",
    "find_checkpoint",
    "make_logger",
    "read_train_state",
    "save_checkpoint",
]

EVAL_FILE = "eval.csv"
CHECKPOINT_DIR = "checkpoint"
TRAIN_STATE_FILE = "train_state.json"
GAMMA_K_FILE = "gamma_k.png"
TMP_CHECKPOINT = ".checkpoint.tmp"
OLD_CHECKPOINT = ".checkpoint.old"


# --------------------------------------------------------------------------------------------------
# progress.csv and TensorBoard
# --------------------------------------------------------------------------------------------------
class NoFollowCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer, opening its file without following a symbolic link (a planted one is refused)."""

    def __init__(self, filename: str) -> None:  # not super().__init__(): SB3's open() follows links
        self.file = open_no_follow(filename, truncate=True)
        self.keys: list[str] = []
        self.separator = ","
        self.quotechar = '"'


class ResumableCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer continuing an existing file (rows past ``max_step`` agent steps are dropped)."""

    def __init__(self, filename: str, max_step: int) -> None:
        # Not super().__init__(): SB3's opens the file with "w" (truncating it), following links.
        with open_no_follow(filename) as f:
            lines = f.read().splitlines(keepends=True)
        header = next(csv.reader(lines[:1]), [])
        kept = lines[:1]
        if "time/total_timesteps" in header:
            col = header.index("time/total_timesteps")
            for line in lines[1:]:
                cells = next(csv.reader([line]), [])
                try:
                    step = float(cells[col])
                except (IndexError, ValueError):
                    step = 0.0
                if step <= max_step:
                    kept.append(line)
        atomic_write_text(filename, "".join(kept))
        self.file = open_no_follow(filename)  # closed by Logger.close()
        self.file.seek(0, os.SEEK_END)
        self.keys = list(header)
        self.separator = ","
        self.quotechar = '"'


def make_logger(directory: Path, resume_step: int | None) -> Logger:
    """SB3 logger writing ``progress.csv`` (continued on resume) and TensorBoard; nothing on stdout.

    ``progress.csv`` is never opened through a symbolic link (``OSError`` ``ELOOP``); ``examples.train``
    refuses a run directory holding links before it gets here.
    """
    csv_path = directory / "progress.csv"
    if resume_step is not None and csv_path.is_file() and csv_path.lstat().st_size > 0:
        csv_format: CSVOutputFormat = ResumableCSVOutputFormat(str(csv_path), resume_step)
    else:
        csv_format = NoFollowCSVOutputFormat(str(csv_path))
    return Logger(folder=str(directory), output_formats=[csv_format, TensorBoardOutputFormat(str(directory))])


# --------------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------------
def find_checkpoint(directory: Path) -> Path | None:
    """The run's complete checkpoint: ``checkpoint/``, else ``.checkpoint.old/`` (a swap cut short); never
    ``.checkpoint.tmp/`` (possibly half-written)."""
    for name in (CHECKPOINT_DIR, OLD_CHECKPOINT):
        candidate = directory / name
        if (candidate / TRAIN_STATE_FILE).is_file():
            return candidate
    return None


def read_train_state(checkpoint: Path | None) -> dict[str, Any]:
    """The ``train_state.json`` of ``checkpoint`` (frames, agent steps, wall time, ...); ``{}`` for none.

    :raises CheckpointError: naming the file, for one that cannot be read or is not a JSON object whose
        ``frames`` / ``agent_steps`` / ``wall_time_s`` / ``cpu_time_s`` are finite numbers >= 0
    """
    if checkpoint is None:
        return {}
    path = checkpoint / TRAIN_STATE_FILE
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(state, dict):
            raise ValueError(f"a JSON {type(state).__name__}, not an object")
        for key in ("frames", "agent_steps", "wall_time_s", "cpu_time_s"):
            value = state.get(key, 0)
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < 1e15:
                raise ValueError(f"{key} is {str(value)[:40]!r}, not a number of this run")
    except (OSError, ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError are ValueErrors
        reason = "nested too deeply" if isinstance(err, RecursionError) else " ".join(str(err).split())[:120]
        raise CheckpointError(f"{path} cannot be read ({reason}): the checkpoint is damaged") from None
    return state


def clean_stale_checkpoints(directory: Path) -> list[Path]:
    """Remove what a killed checkpoint save left in ``directory``; return the paths removed.

    ``.checkpoint.tmp/`` is always stale when no run is writing; ``.checkpoint.old/`` only once a complete
    ``checkpoint/`` exists (otherwise it is the checkpoint to resume from).
    """
    stale = [directory / TMP_CHECKPOINT]
    if (directory / CHECKPOINT_DIR / TRAIN_STATE_FILE).is_file():
        stale.append(directory / OLD_CHECKPOINT)
    removed = [path for path in stale if path.exists() or path.is_symlink()]
    for path in removed:
        _remove(path)
    return removed


def save_checkpoint(
    directory: Path, model: OffPolicyAlgorithm, ads_callback: ADSCallback, save_buffer: bool, state: dict[str, Any]
) -> Path:
    """``save_run`` into a temporary directory, then swap it in (the previous checkpoint stays until then)."""
    final, tmp, old = directory / CHECKPOINT_DIR, directory / TMP_CHECKPOINT, directory / OLD_CHECKPOINT
    _remove(tmp)  # a link planted at its name is removed, never written through
    save_run(tmp, model, ads_callback, save_replay_buffer=save_buffer)
    write_json(tmp / TRAIN_STATE_FILE, state)
    if final.exists() or final.is_symlink():
        _remove(old)
        os.replace(final, old)
    os.replace(tmp, final)
    _remove(old)
    return final


def _remove(path: Path) -> None:
    """Remove a folder (a link itself, never what it points to); nothing when there is none."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    else:
        shutil.rmtree(path, ignore_errors=True)


# --------------------------------------------------------------------------------------------------
# The ADSCallback's children
# --------------------------------------------------------------------------------------------------
class ProgressBar(EvalEventCallback):
    """The progress bar (stderr): frames, and the last evaluation's success (or return), gamma and k.

    :param spec: the run (:class:`~examples.run_spec.RunSpec`)
    :param total_frames: the frame budget
    """

    def __init__(self, spec: RunSpec, total_frames: int) -> None:
        super().__init__()
        self.spec, self.total_frames = spec, int(total_frames)
        self.action_repeat = int(spec.action_repeat)
        self.pbar: tqdm | None = None

    def _on_training_start(self) -> None:
        self.pbar = tqdm(
            total=self.total_frames,
            initial=steps_to_frames(int(self.model.num_timesteps), self.action_repeat),
            unit="frame",
            unit_scale=True,
            dynamic_ncols=True,
            disable=not self.spec.progress,
            desc=f"{self.spec.task} {self.spec.method} seed{self.spec.seed}",
            smoothing=0.05,
            file=sys.stderr,
        )

    def _on_step(self) -> bool:
        if self.pbar is not None:
            self.pbar.update(steps_to_frames(int(self.model.num_timesteps), self.action_repeat) - self.pbar.n)
        return True

    def _on_eval(self, result: EvalResult) -> bool:
        if self.pbar is not None:
            score = {}
            if result.success_rate is not None:
                score = {"success": f"{result.success_rate:.2f}"}
            else:  # an env that reports no success: its return
                score = {"return": f"{result.env_reward_mean:.1f}"}
            self.pbar.set_postfix(**score, gamma=f"{result.gamma:.4f}", k=result.k, refresh=False)
        return True

    def close(self) -> None:
        """Close the progress bar (also after an interruption)."""
        if self.pbar is not None:
            self.pbar.close()
            self.pbar = None

    def _on_training_end(self) -> None:
        self._on_step()
        self.close()


class RunClock:
    """A run's wall and CPU seconds, those before a resume included (``train_state.json`` carries both).

    CPU seconds are this process's (``time.process_time``: every thread; the workers of a ``SubprocVecEnv`` not
    counted). A run resumed from a checkpoint that recorded no CPU time has none (``cpu()`` is ``None``).

    :param wall_offset: wall seconds of the run before this process
    :param cpu_offset: CPU seconds of the run before this process (``None``: unknown)
    """

    def __init__(self, wall_offset: float = 0.0, cpu_offset: float | None = 0.0) -> None:
        self.wall_offset = float(wall_offset)
        self.cpu_offset = None if cpu_offset is None else float(cpu_offset)
        self.wall_started, self.cpu_started = time.time(), time.process_time()

    @classmethod
    def resumed(cls, state: dict[str, Any]) -> RunClock:
        """The clock of a run that continues from the ``train_state.json`` ``state`` (``{}``: a new run)."""
        cpu = state.get("cpu_time_s", None if state.get("frames") else 0.0)
        return cls(state.get("wall_time_s", 0.0), cpu)

    def wall(self) -> float:
        """Wall seconds of training so far."""
        return self.wall_offset + time.time() - self.wall_started

    def cpu(self) -> float | None:
        """CPU seconds of training so far (``None``: unknown, the run began before they were recorded)."""
        if self.cpu_offset is None:
            return None
        return self.cpu_offset + time.process_time() - self.cpu_started


class EvalLog(EvalEventCallback):
    """One ``eval.csv`` row and ``eval/*`` log entries per evaluation; ``--stop-at-success``; ``gamma_k.png``.

    :param directory: the run directory
    :param spec: the run (:class:`~examples.run_spec.RunSpec`)
    :param rows: ``eval.csv`` rows so far (appended to)
    :param clock: the run's wall and CPU seconds (resumed ones included)
    """

    def __init__(self, directory: Path, spec: RunSpec, rows: list[dict[str, Any]], clock: RunClock) -> None:
        super().__init__()
        self.directory, self.spec, self.rows, self.clock = directory, spec, rows, clock
        #: frames of the evaluation whose success reached ``--stop-at-success`` (``None``: not stopped)
        self.stopped_at: int | None = None

    def row(self, result: EvalResult) -> dict[str, Any]:
        """The ``eval.csv`` row of ``result``."""
        rates = result.rates
        return {
            "frames": steps_to_frames(result.step, int(self.spec.action_repeat)),
            "agent_steps": result.step,
            "success_rate": result.success_rate,
            "env_reward_mean": result.env_reward_mean,
            "proxy_reward_mean": result.proxy_reward_mean,
            "gamma": result.gamma,
            "k": result.k,
            "wall_time_s": round(self.clock.wall(), 3),
            "near_object_rate": rates.get("near_object_rate"),
            "grasp_rate": rates.get("grasp_success_rate"),
            "horizon": result.horizon,  # agent steps of training episodes (empty: the task's full horizon)
            "relabel_s": round(result.relabel_s, 4),  # cumulative, also logged as time/relabel_s
            "recognizer_s": round(result.recognizer_s, 4),
            "demo_progress": result.demo_progress,
            "prefix_fraction": result.prefix_fraction,
            **{key: rates.get(key) for key in EVAL_FIELDS if key.startswith("subgoal_")},
            "cpu_time_s": _rounded(self.clock.cpu(), 3),
        }

    def _on_eval(self, result: EvalResult) -> bool:
        row = self.row(result)
        self.rows.append(row)
        write_eval_csv(self.directory / EVAL_FILE, self.rows)
        timers = ("wall_time_s", "relabel_s", "recognizer_s", "cpu_time_s")  # time/*, or cumulative clocks
        for key in (k for k in EVAL_FIELDS[2:] if k not in timers):  # success_rate .. sub-goals, demo progress
            if row[key] is not None:
                self.logger.record(f"eval/{key}", row[key])
        self.logger.record("time/frames", row["frames"])
        self.logger.record("time/total_timesteps", result.step)
        self.logger.dump(step=result.step)
        if not reaches_stop(self.spec.stop_at_success, row["success_rate"]):
            return True
        self.stopped_at = row["frames"]  # training stops here
        return False

    def _on_training_end(self) -> None:
        if self.rows:
            from .plot import plot_run  # matplotlib: imported only here

            plot_run(self.rows, self.directory / GAMMA_K_FILE, title=f"{self.spec.task} {self.spec.method}")


class Checkpoints(EvalEventCallback):
    """A checkpoint every ``--checkpoint-freq`` frames (at a rollout end), and whether one is stale.

    :param directory: the run directory
    :param spec: the run (:class:`~examples.run_spec.RunSpec`)
    :param log: the run's :class:`EvalLog` (rows, wall time and stop, recorded in ``train_state.json``)
    """

    def __init__(self, directory: Path, spec: RunSpec, log: EvalLog) -> None:
        super().__init__()
        self.directory, self.spec, self.log = directory, spec, log
        self.next_checkpoint: int | None = None
        self.last_checkpoint_frames: int | None = None
        self.evals_since_checkpoint = 0

    @property
    def frames(self) -> int:
        """Environment frames so far (agent steps * action repeat)."""
        return steps_to_frames(int(self.model.num_timesteps), int(self.spec.action_repeat))

    def _on_training_start(self) -> None:
        freq = self.spec.checkpoint_freq
        self.next_checkpoint = (self.frames // freq + 1) * freq if freq else None

    def _on_eval(self, result: EvalResult) -> bool:
        self.evals_since_checkpoint += 1  # e.g. the final one, which can move k
        return True

    def _on_rollout_end(self) -> None:
        # After the rollout's transitions are stored and the ADSCallback's own rollout end (before the gradient
        # steps): a consistent cut.
        if self.next_checkpoint is not None and self.frames >= self.next_checkpoint:
            self.checkpoint()
            while self.next_checkpoint <= self.frames:
                self.next_checkpoint += self.spec.checkpoint_freq

    def checkpoint(self) -> Path:
        """Save a checkpoint now (model, buffer, ADS state, ``train_state.json``); return its path."""
        log = self.log
        state = {
            "frames": self.frames,
            "agent_steps": int(self.model.num_timesteps),
            "wall_time_s": log.clock.wall(),
            **({"cpu_time_s": cpu} if (cpu := log.clock.cpu()) is not None else {}),
            "eval_rows": len(log.rows),
            "time": time.strftime("%Y-%m-%d %H:%M:%S"),
            **({STOPPED_AT_SUCCESS_KEY: self.spec.stop_at_success} if log.stopped_at is not None else {}),
        }
        ads = self.parent
        if not isinstance(ads, ADSCallback):
            raise RuntimeError("Checkpoints saves the run of its parent, an ADSCallback (add_callback_after_eval)")
        path = save_checkpoint(self.directory, cast(OffPolicyAlgorithm, self.model), ads, self.spec.save_buffer, state)
        self.last_checkpoint_frames = self.frames
        self.evals_since_checkpoint = 0
        return path

    @property
    def is_stale(self) -> bool:
        """Whether training or an evaluation came after the last checkpoint."""
        return self.last_checkpoint_frames != self.frames or self.evals_since_checkpoint > 0


class RunMonitor:
    """What ``examples.train`` writes while it learns: the children of the run's ADSCallback, in any order.

    :param directory: the run directory
    :param spec: the run (:class:`~examples.run_spec.RunSpec`)
    :param total_frames: the frame budget (progress bar)
    :param rows: ``eval.csv`` rows so far (appended to)
    :param clock: the run's wall and CPU seconds (resumed ones included)
    :param video: records the first episode of the final evaluation (``None``: no video)
    """

    model: OffPolicyAlgorithm  # the learner the ADSCallback trains

    def __init__(
        self,
        directory: Path,
        spec: RunSpec,
        total_frames: int,
        rows: list[dict[str, Any]],
        clock: RunClock,
        video: FinalEvalVideo | None = None,
    ) -> None:
        self.directory = directory
        self.progress = ProgressBar(spec, total_frames)
        self.log = EvalLog(directory, spec, rows, clock)
        self.checkpoints = Checkpoints(directory, spec, self.log)
        self.video = video

    @property
    def callbacks(self) -> list[EvalEventCallback]:
        """The children to add to the ADSCallback (``add_callback_after_eval``)."""
        return [c for c in (self.progress, self.log, self.checkpoints, self.video) if c is not None]


def _rounded(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)
