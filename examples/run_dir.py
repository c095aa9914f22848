"""The run directory of ``examples.train``: writable, and holding no other run (or the same run, to resume).

:func:`prepare_run_dir` refuses to start over an existing run without ``--overwrite`` and to resume
one whose settings differ (``RESUME_EXEMPT`` lists those that may change: they do not change what is
learnt). :func:`shareable_config` rewrites the absolute paths of a ``config.json`` written by an older
version relative to its run directory (what this version writes).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from .common import FAILED_FILE, run_path, write_json
from .monitor import EVAL_FILE, find_checkpoint
from .run_spec import PATHS_KEY, PATHS_RELATIVE_TO_RUN, RunSpec, TrainError, relative_path

__all__ = [
    "CONFIG_FILE",
    "RESUME_EXEMPT",
    "check_writable",
    "file_digest",
    "prepare_run_dir",
    "read_config",
    "shareable_config",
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
        "stop_at_success",
        "torch_threads",
        "progress",
        "demos",
        "demo_dir",
        "logdir",
        "video",
    }
)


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


def read_config(path: Path, flag: str = "--resume: ") -> dict[str, Any]:
    """A run's ``config.json``, a JSON object with an ``args`` object.

    :raises TrainError: naming the file and the fix, for one that is not that
    """
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(config, dict) or not isinstance(config.get("args", {}), dict):
            raise ValueError(f"a JSON {type(config).__name__} without an 'args' object, not a run's settings")
    except (OSError, ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError are ValueErrors
        reason = " ".join(str(err).split())[:120] if not isinstance(err, RecursionError) else "nested too deeply"
        raise TrainError(
            f"{flag}{path} is not a config.json written by examples.train ({reason}): restore it from a copy "
            "of the run, or start the run again with --overwrite."
        ) from None
    return config


def _comparable(args: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in args.items() if k not in RESUME_EXEMPT}


def prepare_run_dir(spec: RunSpec, directory: Path) -> dict[str, Any] | None:
    """Check the run directory; for ``--resume`` return the saved config (refusing when it differs)."""
    check_writable(spec.logdir)
    config_path = directory / CONFIG_FILE
    if spec.resume:
        if not config_path.is_file():
            raise TrainError(f"--resume: {directory} holds no run ({CONFIG_FILE} missing); start it without --resume.")
        saved = read_config(config_path)
        old, new = _comparable(saved.get("args", {})), _comparable(spec.as_dict())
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
        if (directory / FAILED_FILE).is_file():  # before "no checkpoint": a run may diverge before its first
            raise TrainError(
                f"--resume: {directory} stopped because training diverged ({FAILED_FILE}); a resume would "
                "diverge again: start it again with --overwrite (e.g. with a lower --lr)."
            )
        if find_checkpoint(directory) is None:
            raise TrainError(
                f"--resume: {directory} has no checkpoint yet (the run stopped before its first one); "
                "restart it with --overwrite."
            )
        return saved
    if config_path.exists() or (directory / EVAL_FILE).exists():
        if not spec.overwrite:
            hint = ""
            if config_path.is_file():
                saved_obs = read_config(config_path, "").get("args", {}).get("obs")
                if saved_obs not in (None, spec.obs):
                    hint = f" (it is a {saved_obs} run: runs of another --obs need another --logdir)"
            raise TrainError(
                f"{directory} already holds a run{hint}: pass --resume to continue it or --overwrite to start it again."
            )
    return None


def file_digest(path: Path) -> str:
    """SHA-256 of a file, in hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def shareable_config(directory: Path, cwd: Path | None = None) -> bool:
    """Rewrite an older ``directory/config.json`` so that its paths (``args``' logdir, demo_dir, demos; the
    demos' path) are relative to where the run was written (``args.logdir/task/method/seedN``), as this
    version writes them, and mark it so; atomically. ``True`` if it changed.

    :param cwd: the working directory the run was started from, for older paths written relative to it
        (default: this process's)
    """
    path = Path(directory) / CONFIG_FILE
    config = json.loads(path.read_text())
    if config.get(PATHS_KEY) == PATHS_RELATIVE_TO_RUN or "logdir" not in config.get("args", {}):
        return False
    start = Path(cwd) if cwd is not None else Path.cwd()
    args, demos = config["args"], config.get("demos", {})
    written_in = run_path(start / args["logdir"], args["task"], args["method"], args["seed"])  # absolute stays
    for holder, key in ((args, "logdir"), (args, "demo_dir"), (args, "demos"), (demos, "path")):
        if holder.get(key) is not None:
            holder[key] = relative_path(start / holder[key], written_in)
    config[PATHS_KEY] = PATHS_RELATIVE_TO_RUN
    write_json(path, config)
    return True
