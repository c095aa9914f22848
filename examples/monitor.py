"""What ``examples.train`` writes while it learns: progress bar, ``eval.csv``, logs and checkpoints.

* :class:`RunMonitor` -- an SB3 callback: progress bar (stderr), one ``eval.csv`` row and ``eval/*``
  log entries after each evaluation of the :class:`~sb3_integration.callback.ADSCallback`, a
  checkpoint every ``--checkpoint-freq`` frames, ``last_eval.gif`` of the final evaluation
  (:mod:`examples.video`) and ``gamma_k.png`` at the end of training;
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
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from tqdm.auto import tqdm

from ads_wrappers.atomic import open_no_follow
from sb3_integration.callback import ADSCallback
from sb3_integration.persistence import CheckpointError, save_run

from .common import EVAL_FIELDS, STOPPED_AT_SUCCESS_KEY, atomic_write_text, write_eval_csv, write_json
from .run_spec import RunSpec
from .video import FinalEvalVideo

__all__ = [
    "CHECKPOINT_DIR",
    "EVAL_FILE",
    "NoFollowCSVOutputFormat",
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
        ``frames`` / ``agent_steps`` / ``wall_time_s`` are finite numbers >= 0
    """
    if checkpoint is None:
        return {}
    path = checkpoint / TRAIN_STATE_FILE
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(state, dict):
            raise ValueError(f"a JSON {type(state).__name__}, not an object")
        for key in ("frames", "agent_steps", "wall_time_s"):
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
# The callback
# --------------------------------------------------------------------------------------------------
class RunMonitor(BaseCallback):
    """Progress bar, ``eval.csv`` / ``eval/*`` logs after each ADSCallback evaluation, checkpoints.

    :param ads_callback: the run's ADSCallback (evaluations are read from it)
    :param directory: the run directory
    :param spec: the run (:class:`~examples.run_spec.RunSpec`)
    :param total_frames: the frame budget (progress bar)
    :param rows: ``eval.csv`` rows so far (appended to)
    :param wall_offset: wall time of the run before this process (resume)
    :param video: records the first episode of the final evaluation (``None``: no video)
    """

    model: OffPolicyAlgorithm  # the learner the ADSCallback trains

    def __init__(
        self,
        ads_callback: ADSCallback,
        directory: Path,
        spec: RunSpec,
        total_frames: int,
        rows: list[dict[str, Any]],
        wall_offset: float,
        video: FinalEvalVideo | None = None,
    ) -> None:
        super().__init__()
        self.video = video
        self.ads = ads_callback
        self.directory = directory
        self.spec = spec
        self.action_repeat = int(spec.action_repeat)
        self.total_frames = int(total_frames)
        self.rows = rows
        self.wall_offset = float(wall_offset)
        self.started = time.time()
        self.pbar: tqdm | None = None
        self.seen_evals = 0
        self.next_checkpoint: int | None = None
        self.last_checkpoint_frames: int | None = None
        self.last_checkpoint_evals: int | None = None  # ADS evaluations the last checkpoint holds
        #: frames of the evaluation whose success reached ``--stop-at-success`` (``None``: not stopped)
        self.stopped_at: int | None = None

    @property
    def frames(self) -> int:
        """Environment frames so far (agent steps * action repeat)."""
        return int(self.model.num_timesteps) * self.action_repeat

    def wall_time(self) -> float:
        """Seconds of training, including those before a resume."""
        return self.wall_offset + time.time() - self.started

    def _on_training_start(self) -> None:
        self.seen_evals = self.ads.n_evals
        freq = self.spec.checkpoint_freq
        self.next_checkpoint = (self.frames // freq + 1) * freq if freq else None
        self.pbar = tqdm(
            total=self.total_frames,
            initial=self.frames,
            unit="frame",
            unit_scale=True,
            dynamic_ncols=True,
            disable=not self.spec.progress,
            desc=f"{self.spec.task} {self.spec.method} seed{self.spec.seed}",
            smoothing=0.05,
            file=sys.stderr,
        )
        self._arm_video()

    def _arm_video(self) -> None:
        """Arm the video recorder when the ADSCallback's next evaluation is the run's last one."""
        if self.video is None or self.video.armed:
            return
        next_eval, total = self.ads.next_eval_step, self.total_frames // self.action_repeat
        if next_eval is None or total >= next_eval + self.ads.eval_freq:
            return
        if next_eval <= total or self.ads.eval_at_end:  # the scheduled one, or the end-of-training one, is last
            self.video.arm()

    def _on_step(self) -> bool:
        if self.pbar is not None:
            self.pbar.update(self.frames - self.pbar.n)
        if self.ads.n_evals != self.seen_evals:
            self.seen_evals = self.ads.n_evals
            self._log_eval()
            if self.video is not None and self.video.armed:
                self.video.finish()
            self._arm_video()
            return not self._reached_stop_level()
        return True

    def _reached_stop_level(self) -> bool:
        """Whether the evaluation just logged reached ``--stop-at-success`` (then training stops here)."""
        level, success = self.spec.stop_at_success, self.rows[-1]["success_rate"]
        if level is None or success is None or success < level:
            return False
        self.stopped_at = self.frames
        return True

    def _log_eval(self) -> None:
        last = self.ads.last_eval
        row = {
            "frames": self.frames,
            "agent_steps": int(self.model.num_timesteps),
            "success_rate": last.get("env_success_rate"),
            "env_reward_mean": last.get("env_reward_mean"),
            "proxy_reward_mean": last.get("proxy_reward_mean"),
            "gamma": self.ads.gamma,
            "k": self.ads.k,
            "wall_time_s": round(self.wall_time(), 3),
            "near_object_rate": last.get("near_object_rate"),
            "grasp_rate": last.get("grasp_success_rate"),
            "horizon": self.ads.horizon,  # agent steps of training episodes (empty: the task's full horizon)
            "relabel_s": round(self.ads.relabel_seconds(), 4),  # cumulative, also logged as time/relabel_s
            "recognizer_s": round(self.ads.recognizer_seconds, 4),
            "demo_progress": last.get("demo_progress"),
            "prefix_fraction": last.get("prefix_fraction"),
            **{key: last.get(key) for key in EVAL_FIELDS if key.startswith("subgoal_")},
        }
        self.rows.append(row)
        write_eval_csv(self.directory / EVAL_FILE, self.rows)
        timers = ("wall_time_s", "relabel_s", "recognizer_s")  # time/*, logged by the ADSCallback
        for key in (k for k in EVAL_FIELDS[2:] if k not in timers):  # success_rate .. sub-goals, demo progress
            if row[key] is not None:
                self.logger.record(f"eval/{key}", row[key])
        self.logger.record("time/frames", self.frames)
        self.logger.record("time/total_timesteps", int(self.model.num_timesteps))
        self.logger.dump(step=self.model.num_timesteps)
        if self.pbar is not None:
            success, score = row["success_rate"], {}
            if success is not None:
                score = {"success": f"{success:.2f}"}
            elif row["env_reward_mean"] is not None:  # an env that reports no success: its return
                score = {"return": f"{row['env_reward_mean']:.1f}"}
            self.pbar.set_postfix(**score, gamma=f"{row['gamma']:.4f}", k=row["k"], refresh=False)

    def _on_rollout_end(self) -> None:
        # After the rollout's transitions are stored (and before the gradient steps): a consistent cut.
        if self.next_checkpoint is not None and self.frames >= self.next_checkpoint:
            self.checkpoint()
            while self.next_checkpoint <= self.frames:
                self.next_checkpoint += self.spec.checkpoint_freq

    def checkpoint(self) -> Path:
        """Save a checkpoint now (model, buffer, ADS state, ``train_state.json``); return its path."""
        state = {
            "frames": self.frames,
            "agent_steps": int(self.model.num_timesteps),
            "wall_time_s": self.wall_time(),
            "eval_rows": len(self.rows),
            "time": time.strftime("%Y-%m-%d %H:%M:%S"),
            **({STOPPED_AT_SUCCESS_KEY: self.spec.stop_at_success} if self.stopped_at is not None else {}),
        }
        path = save_checkpoint(self.directory, self.model, self.ads, self.spec.save_buffer, state)
        self.last_checkpoint_frames = self.frames
        self.last_checkpoint_evals = self.ads.n_evals
        return path

    @property
    def checkpoint_is_stale(self) -> bool:
        """Whether training or an evaluation (e.g. the final one, which can move k) came after the last checkpoint."""
        return self.last_checkpoint_frames != self.frames or self.last_checkpoint_evals != self.ads.n_evals

    def close_progress_bar(self) -> None:
        """Close the progress bar (also after an interruption)."""
        if self.pbar is not None:
            self.pbar.close()
            self.pbar = None

    def _on_training_end(self) -> None:
        self._on_step()  # logs the ADSCallback's end-of-training evaluation, when it ran one
        self.close_progress_bar()
        if self.video is not None:
            self.video.disarm()  # an evaluation that never came
        if self.rows:
            from .plot import plot_run  # matplotlib: imported only here

            plot_run(self.rows, self.directory / GAMMA_K_FILE, title=f"{self.spec.task} {self.spec.method}")
