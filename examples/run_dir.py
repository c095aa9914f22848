"""The run directory of ``examples.train``: writable, and holding no other run (or the same run, to resume).

:func:`prepare_run_dir` refuses to start over an existing run without ``--overwrite`` and to resume
one whose settings differ (``RESUME_EXEMPT`` lists those that may change: they do not change what is
learnt).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from .monitor import EVAL_FILE, find_checkpoint
from .run_spec import RunSpec, TrainError

__all__ = ["CONFIG_FILE", "RESUME_EXEMPT", "check_writable", "file_digest", "prepare_run_dir"]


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


def _comparable(args: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in args.items() if k not in RESUME_EXEMPT}


def prepare_run_dir(spec: RunSpec, directory: Path) -> dict[str, Any] | None:
    """Check the run directory; for ``--resume`` return the saved config (refusing when it differs)."""
    check_writable(spec.logdir)
    config_path = directory / CONFIG_FILE
    if spec.resume:
        if not config_path.is_file():
            raise TrainError(f"--resume: {directory} holds no run ({CONFIG_FILE} missing); start it without --resume.")
        saved = json.loads(config_path.read_text())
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
                saved_obs = json.loads(config_path.read_text()).get("args", {}).get("obs")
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
