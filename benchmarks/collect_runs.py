"""Copy a sweep's finished runs into a results directory: the files a study commits, with shareable configs.

A run ``LOGDIR/TASK/METHOD/seedK/`` is finished when its checkpoint reached the frames its ``config.json``
asks for, or ``--stop-at-success`` ended it, or when it diverged (``failed.json``): a study reports every
run it started, so a diverged run is collected too. For each finished run this copies ``eval.csv``,
``config.json``, ``last_eval.gif``, ``gamma_k.png`` and ``failed.json`` (those present) to
``DEST/TASK/METHOD/seedK/``, each atomically, and rewrites the copy's paths relative to the run directory
(:func:`examples.run_dir.shareable_config`: no machine's absolute paths in committed results). Runs still
training are left alone, and nothing under ``LOGDIR`` is changed. It prints each run it copied for the
first time (``new``) or whose files changed (``updated``), so a study can commit each run as it lands.

Usage::

    python -m benchmarks.collect_runs LOGDIR DEST [--dry-run]
"""

from __future__ import annotations

import argparse
import fcntl
import json
from collections.abc import Sequence
from pathlib import Path

from ads_wrappers.atomic import atomic_write
from examples.common import FAILED_FILE, LOCK_FILE, STOPPED_AT_SUCCESS_KEY, find_runs
from examples.monitor import EVAL_FILE, GAMMA_K_FILE, find_checkpoint, read_train_state
from examples.run_dir import CONFIG_FILE, shareable_config

__all__ = ["COLLECTED", "collect_runs", "finished", "main"]

#: The files of a run that a study commits (the checkpoint, logs and event files stay behind).
COLLECTED = (EVAL_FILE, CONFIG_FILE, "last_eval.gif", GAMMA_K_FILE, FAILED_FILE)


def finished(directory: Path) -> bool:
    """Whether the run in ``directory`` diverged, or its checkpoint holds the frames its config asks for (or
    records that ``--stop-at-success`` ended it), and no process is writing it (a run resumed with a larger
    ``--frames`` keeps its first config)."""
    if _being_written(directory):
        return False
    if (directory / FAILED_FILE).is_file():
        return True
    try:
        budget = int(json.loads((directory / CONFIG_FILE).read_text())["args"]["frames"])
        state = read_train_state(find_checkpoint(directory))
        frames = int(state.get("frames", 0))
    except (OSError, ValueError, KeyError, TypeError):
        return False  # no readable config or checkpoint state (yet): not a finished run
    return frames >= budget or state.get(STOPPED_AT_SUCCESS_KEY) is not None  # --stop-at-success ended it


def _being_written(directory: Path) -> bool:
    """Whether a training process holds the run's lock (``examples.common.lock_run_dir``); the lock file is
    only read, never written."""
    try:
        with open(directory / LOCK_FILE, "rb") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except FileNotFoundError:
        return False
    except BlockingIOError:
        return True
    return False


def collect_runs(logdir: Path, dest: Path, dry_run: bool = False) -> list[tuple[str, Path]]:
    """Copy every finished run of ``logdir`` into ``dest``; return ``(new | updated, destination)`` of each
    run whose copy is new or changed (in ``logdir``'s order)."""
    changed = []
    for run in find_runs([logdir]):
        source = run.path.parent
        if not finished(source):
            continue
        target = Path(dest) / source.relative_to(logdir)
        status = _copy(source, target, dry_run)
        if status:
            changed.append((status, target))
    return changed


def _copy(source: Path, target: Path, dry_run: bool) -> str | None:
    """Make ``target`` hold the run's files (a file gone from the run, e.g. the ``failed.json`` of a run
    started again, goes from the copy too); ``new``, ``updated`` or ``None`` (already the same)."""
    before = {name: _read(target / name) for name in COLLECTED}
    wanted = {name: _read(source / name) for name in COLLECTED}
    if dry_run:  # config.json is compared after its paths are rewritten, so only by a real copy
        differ = any(wanted[n] != before[n] for n in COLLECTED if n != CONFIG_FILE)
        return "new" if before[EVAL_FILE] is None else ("updated" if differ else None)
    target.mkdir(parents=True, exist_ok=True)
    for name, data in wanted.items():
        if data is None:
            (target / name).unlink(missing_ok=True)
        elif data != before[name]:
            atomic_write(target / name, lambda f, data=data: f.write(data))
    if (target / CONFIG_FILE).is_file():
        shareable_config(target)
    if before[EVAL_FILE] is None:
        return "new"
    return "updated" if any(_read(target / n) != before[n] for n in COLLECTED) else None


def _read(path: Path) -> bytes | None:
    return path.read_bytes() if path.is_file() else None


def main(argv: Sequence[str] | None = None) -> list[tuple[str, Path]]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.collect_runs", description=__doc__.split("\n")[0])
    parser.add_argument("logdir", type=Path, help="the sweep's log directory (LOGDIR/TASK/METHOD/seedK/)")
    parser.add_argument("dest", type=Path, help="the results directory the finished runs are copied to")
    parser.add_argument("--dry-run", action="store_true", help="only say what would be copied")
    args = parser.parse_args(argv)
    if not args.logdir.is_dir():
        parser.error(f"{args.logdir} is not a directory: give the sweep's --logdir")
    changed = collect_runs(args.logdir, args.dest, args.dry_run)
    for status, target in changed:
        print(f"{status}: {target}")
    if not changed:
        print(f"nothing new under {args.logdir}")
    return changed


if __name__ == "__main__":
    main()
