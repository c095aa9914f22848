"""Helpers shared by the command lines: run layout, atomic files, ``eval.csv``, argument types, one-line errors.

Kept free of torch / Stable-Baselines3 / MuJoCo imports so that plotting starts fast.

Run directory layout (what ``train`` writes and ``plot`` reads)::

    <logdir>/<task>/<method>/seed<k>/
        config.json        the run's settings (resume refuses to continue a run whose settings differ)
        eval.csv           frames, success_rate, env_reward_mean, proxy_reward_mean, gamma, k, sub-goal rates,
                           horizon, relabel_s / recognizer_s (cumulative seconds; empty in older files)
        last_eval.gif      the final evaluation's first episode beside its matched demo (examples.video)
        gamma_k.png        the run's gamma and k at each evaluation (examples.plot.plot_run)
        progress.csv       SB3 logger (train/*, rollout/*, ads/*, eval/*, time/*)
        events.out.tfevents.*   TensorBoard (same keys)
        checkpoint/        sb3_integration.save_run: weights.pt, ads_state.json, replay_buffer.npz,
                           model.zip (SB3's, never read back), manifest.json, plus train_state.json
        failed.json        only when training diverged: the reason and the frames reached
        .lock              held by the one process writing the run
"""

from __future__ import annotations

import argparse
import csv
import fcntl
import io
import math
import os
import re
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from ads_wrappers.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text, open_no_follow
from ads_wrappers.schedules import parse_frames

__all__ = [
    "DIE_WITH_PARENT_ENV",
    "EVAL_FIELDS",
    "FAILED_FILE",
    "LOCK_FILE",
    "RunDirLocked",
    "UnsafeRunDir",
    "MAX_SEED",
    "MAX_EVAL_ROWS",
    "STOPPED_AT_SUCCESS_KEY",
    "REQUIRED_EVAL_FIELDS",
    "CliParser",
    "EvalCsvError",
    "RunInfo",
    "atomic_write_bytes",
    "atomic_write_text",
    "die_with_parent",
    "find_links",
    "find_runs",
    "lock_run_dir",
    "positive_float",
    "frames_arg",
    "fraction_arg",
    "int_arg",
    "read_eval_csv",
    "reaches_stop",
    "refuse_links",
    "seed_arg",
    "run_path",
    "write_eval_csv",
    "write_json",
]

#: Columns of ``eval.csv``, in order. ``frames`` = agent steps * action repeat (summed over envs).
#: ``near_object_rate`` / ``grasp_rate`` are Meta-World's own flags (on some tasks on by construction:
#: ``ads_wrappers.envs.metaworld_subgoals.BY_CONSTRUCTION``); ``subgoal_<stage>_rate`` the task's real sub-goals;
#: ``demo_progress`` the recognizer's k over the demo length, ``prefix_fraction`` the mean matched-prefix
#: fraction of the evaluation's episodes (:meth:`ads_wrappers.progress.ProgressRecognizer.matched_prefix`);
#: ``wall_time_s`` / ``cpu_time_s`` the run's wall and CPU seconds so far (empty CPU: resumed from an older run).
EVAL_FIELDS: tuple[str, ...] = (
    "frames",
    "agent_steps",
    "success_rate",
    "env_reward_mean",
    "proxy_reward_mean",
    "gamma",
    "k",
    "wall_time_s",
    "near_object_rate",
    "grasp_rate",
    "horizon",
    "relabel_s",
    "recognizer_s",
    "demo_progress",
    "prefix_fraction",
    "subgoal_reach_rate",
    "subgoal_grasp_rate",
    "subgoal_move_rate",
    "cpu_time_s",
)

#: Columns every reader of ``eval.csv`` needs (a file without them is refused, naming the column).
REQUIRED_EVAL_FIELDS: tuple[str, ...] = ("frames", "success_rate")

#: ``train_state.json``'s key, present when ``--stop-at-success`` ended the run (its value: the success level)
STOPPED_AT_SUCCESS_KEY = "stopped_at_success"


def reaches_stop(level: float | None, success_rate: float | None) -> bool:
    """Whether an evaluation of ``success_rate`` ends a run under ``--stop-at-success level`` (``None``: no
    level, or an env without a success signal: never)."""
    return level is not None and success_rate is not None and success_rate >= level


#: The most rows an ``eval.csv`` may hold (a reader refuses more at once, before it spends memory on them).
MAX_EVAL_ROWS = 100_000

#: The largest seed (numpy's seeds lie in ``0 .. 2**32 - 1``).
MAX_SEED = 2**32 - 1

_SEED_DIR = re.compile(r"^seed(-?\d+)$")


def run_path(logdir: str | os.PathLike[str], task: str, method: str, seed: int) -> Path:
    """``<logdir>/<task>/<method>/seed<seed>``."""
    return Path(logdir) / task / method / f"seed{int(seed)}"


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """A run directory's JSON file (``config.json``, ``train_state.json``, ``failed.json``): the one writer,
    :func:`~ads_wrappers.atomic.atomic_write_json`, with sorted keys.

    :raises TypeError: naming the file and the key of a value that is not JSON (numpy values and paths are
        converted; nothing is written as its ``repr``)
    """
    return atomic_write_json(path, obj, sort_keys=True)


def _format(value: Any) -> str:
    if value is None:
        return ""
    if hasattr(value, "item"):  # numpy scalars
        value = value.item()
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def write_eval_csv(path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write all evaluation rows to ``path`` atomically (the whole file is rewritten each time).

    Rewriting the whole (small) file on every evaluation, through :func:`atomic_write_text`, means a
    reader or a crash never sees a half-written row.
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(EVAL_FIELDS)
    for row in rows:
        writer.writerow([_format(row.get(key)) for key in EVAL_FIELDS])
    return atomic_write_text(path, buf.getvalue())


class EvalCsvError(ValueError):
    """An ``eval.csv`` that ``examples.train`` did not write, or a damaged one (the message names the file and why)."""


def _parse(value: str) -> float | int | None:
    if value == "":
        return None
    try:
        return int(value)
    except ValueError:
        return float(value)


#: Columns that may hold an infinity (an env's own return); every other number must be finite.
_MAY_BE_INFINITE = frozenset({"env_reward_mean", "proxy_reward_mean"})


def _parse_row(row: dict[str | None, Any], path: Path, line: int) -> dict[str, Any]:
    out = {}
    for key, value in row.items():
        if key is None:  # more cells than the header names
            raise EvalCsvError(f"{path}, line {line}: more cells than the header has columns")
        try:
            out[key] = _parse(value or "")
        except ValueError:
            raise EvalCsvError(f"{path}, line {line}: column {key!r} holds {value!r}, not a number") from None
        number = out[key]
        if isinstance(number, float) and (math.isnan(number) or (math.isinf(number) and key not in _MAY_BE_INFINITE)):
            raise EvalCsvError(f"{path}, line {line}: column {key!r} holds {value!r}, not a finite number")
    return out


def _unique_frames(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``rows`` sorted by frames, one per frame count (the last one written: a row repeated by a copy or
    an interrupted rewrite is counted once)."""
    by_frames = {row["frames"]: row for row in rows}
    return [by_frames[frames] for frames in sorted(by_frames)]


def read_eval_csv(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Rows of an ``eval.csv`` as dicts of numbers (``None`` for empty cells), sorted by frames, one per frame
    count (of rows repeated at the same frames the last one is kept).

    :raises OSError: when the file cannot be opened
    :raises EvalCsvError: naming the file and the problem: not UTF-8 text, a column of
        :data:`REQUIRED_EVAL_FIELDS` missing, a cell that is no number (or NaN, or an infinity outside the
        reward columns), a row longer than the header
    """
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        try:
            fields = reader.fieldnames or []
            missing = [key for key in REQUIRED_EVAL_FIELDS if key not in fields]
            if missing:
                found = f"header {','.join(fields)[:60]!r}" if fields else "an empty file"
                raise EvalCsvError(
                    f"{path}: not an eval.csv written by examples.train (no {' or '.join(map(repr, missing))} "
                    f"column; found {found})"
                )
            rows: list[dict[str, Any]] = []
            for row in reader:
                if len(rows) >= MAX_EVAL_ROWS:
                    raise EvalCsvError(
                        f"{path}: more than {MAX_EVAL_ROWS} rows, more evaluations than any run of examples.train "
                        "makes (a 2M-frame run evaluated every 100 frames has 20000): not an eval.csv it wrote"
                    )
                rows.append(_parse_row(row, path, reader.line_num))
        except UnicodeDecodeError:
            raise EvalCsvError(f"{path}: not an eval.csv written by examples.train (not UTF-8 text)") from None
        except csv.Error as err:
            raise EvalCsvError(f"{path}, line {reader.line_num}: not CSV ({err})") from None
    return _unique_frames([row for row in rows if row.get("frames") is not None])


# --------------------------------------------------------------------------------------------------
# Command lines: argument types and one-line errors
# --------------------------------------------------------------------------------------------------
class CliParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr and exit status 2 (no usage text, no traceback).

    :meth:`error` (argparse's own: an unknown flag, a bad value) adds a pointer to ``--help``;
    :meth:`fail` is for errors found after parsing, whose message names the fix itself.
    """

    def error(self, message: str) -> NoReturn:
        self.fail(f"{message} (see {self.prog} --help)")

    def fail(self, message: object) -> NoReturn:
        """Print ``PROG: error: MESSAGE`` on one line (line breaks in the message become spaces); exit 2."""
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())}\n")


def int_arg(minimum: int) -> Callable[[str], int]:
    """An argparse ``type``: a whole number >= ``minimum``, else an error naming both."""

    def whole_number(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return whole_number


def positive_float(text: str) -> float:
    """An argparse ``type``: a finite number > 0 (e.g. a learning rate), else an error saying so."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def fraction_arg(what: str = "a fraction") -> Callable[[str], float]:
    """An argparse ``type``: a number in ``[0, 1]`` (``what`` names it in the errors, e.g. ``"a success level"``)."""

    def fraction(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what} in [0, 1], got {text!r}") from None
        if not 0.0 <= value <= 1.0:
            raise argparse.ArgumentTypeError(f"{what} lies in [0, 1], got {value}")
        return value

    return fraction


def frames_arg(minimum: int = 1) -> Callable[[str], int]:
    """An argparse ``type``: a frame count (``150000``, ``150k``, ``1.5m``; :func:`parse_frames`) >= ``minimum``."""

    def frames(text: str) -> int:
        try:
            return parse_frames(text, minimum)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    return frames


def seed_arg(text: str) -> int:
    """An argparse ``type``: a seed, a whole number in ``0 .. MAX_SEED``."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number in 0..{MAX_SEED}, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"a seed must lie in 0..{MAX_SEED} (numpy's seed range), got {value}")
    return value


class RunInfo:
    """One run found under a log directory: task, method, seed and its ``eval.csv`` path."""

    __slots__ = ("task", "method", "seed", "path")

    def __init__(self, task: str, method: str, seed: int, path: Path) -> None:
        self.task, self.method, self.seed, self.path = task, method, seed, path

    def __repr__(self) -> str:
        return f"RunInfo({self.task!r}, {self.method!r}, seed={self.seed}, path={str(self.path)!r})"


def find_runs(logdirs: Iterable[str | os.PathLike[str]]) -> list[RunInfo]:
    """All ``<logdir>/<task>/<method>/seed<k>/eval.csv`` under the given directories, sorted."""
    runs = []
    for logdir in logdirs:
        for path in Path(logdir).glob("*/*/seed*/eval.csv"):
            match = _SEED_DIR.match(path.parent.name)
            if match is None or not path.is_file():
                continue
            runs.append(RunInfo(path.parent.parent.parent.name, path.parent.parent.name, int(match.group(1)), path))
    runs.sort(key=lambda r: (r.task, r.method, r.seed, str(r.path)))
    return runs


#: Written into a run directory when the run stopped because training diverged (``{"reason", "frames"}``).
FAILED_FILE = "failed.json"
#: Held (``flock``) by the one process writing a run directory.
LOCK_FILE = ".lock"


class RunDirLocked(RuntimeError):
    """Another process is writing the run directory."""


class UnsafeRunDir(ValueError):
    """A run directory holding a symbolic link (or a special file) where the library writes: refused."""


def _link_message(path: Path, directory: Path) -> str:
    try:
        target = f" (to {os.readlink(path)})"
    except OSError:
        target = ""
    return (
        f"{path} is a symbolic link{target}: a run directory must hold no links, since writing the run "
        f"would change their targets outside {directory}; remove it (rm {path}) or choose another --logdir/--seed."
    )


def find_links(directory: str | os.PathLike[str]) -> list[Path]:
    """The symbolic links inside ``directory`` (at any depth, links to folders not followed), sorted."""
    links = []
    for root, dirs, files in os.walk(directory, followlinks=False):
        for name in dirs + files:
            if os.path.islink(os.path.join(root, name)):
                links.append(Path(root) / name)
    return sorted(links)


def refuse_links(directory: str | os.PathLike[str]) -> None:
    """Refuse a run directory holding a symbolic link (the library writes files, logs and checkpoints there).

    :raises UnsafeRunDir: naming the first link, its target and the fix
    """
    links = find_links(directory)
    if links:
        raise UnsafeRunDir(_link_message(links[0], Path(directory)))


@contextmanager
def lock_run_dir(directory: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold an exclusive lock on ``directory`` (created if needed) while the block runs.

    The lock is ``flock`` on ``directory/.lock``: the kernel releases it when its holder dies, however
    it dies, so a killed run never leaves a stale lock behind. The lock file is never opened through a
    symbolic link (a planted one would have its target truncated).

    :raises RunDirLocked: when another process holds it (its PID is in the message)
    :raises UnsafeRunDir: when ``.lock`` is a symbolic link or not a regular file
    """
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    lock = path / LOCK_FILE
    try:
        f = open_no_follow(lock)
    except OSError:
        if lock.is_symlink():
            raise UnsafeRunDir(_link_message(lock, path)) from None
        if lock.exists() and not lock.is_file():
            raise UnsafeRunDir(f"{lock} is not a regular file: remove it (rm {lock}) and start again.") from None
        raise
    with f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = f.read().strip() or "unknown"
            raise RunDirLocked(
                f"{path} is being written by another process (PID {holder}): wait for it to end, or stop it; "
                "two writers on one run would mix their checkpoints and logs."
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        try:
            yield path
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


#: Set to the parent's PID by ``benchmarks.sweep``: ``examples.train`` then ends when its parent dies.
DIE_WITH_PARENT_ENV = "ADS_DIE_WITH_PARENT"


def die_with_parent(parent_pid: int) -> None:
    """End this process (SIGTERM) when its parent dies, even by ``kill -9`` (Linux ``prctl``; elsewhere a no-op).

    Exits at once when the parent is already gone (it died before the request took effect).
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != int(parent_pid):
        raise SystemExit(f"the parent process {parent_pid} is gone: not starting")
