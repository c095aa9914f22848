"""A short OT+ADS training run whose evaluations are pinned: refactors must not change results.

``tests/data/golden_ot_ads.json`` holds the evaluation rows of this exact command and the fingerprint
of the machine that recorded them (CPU model and flags, architecture, library versions,
``OPENBLAS_CORETYPE``). MuJoCo amplifies the last bit of every floating-point rounding, and other CPUs
(or BLAS kernels, or library versions) round differently, so the rows are compared exactly only on a
machine with the recorded fingerprint; elsewhere that test skips and says how to record a local
baseline. A second test holds on any machine: the same (shorter) run twice in one process gives
bit-identical rows.

When a change is *meant* to alter results (a fix in the rewards, the recognizer or the learner),
regenerate the file with ``python -m tests.test_golden_run`` and say so in the commit message.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow  # end-to-end: every test here runs training or simulators at length

pytest.importorskip("metaworld")

GOLDEN = Path(__file__).parent / "data" / "golden_ot_ads.json"
KEYS = ("frames", "success_rate", "env_reward_mean", "proxy_reward_mean", "gamma", "k")
FINGERPRINT_PACKAGES = ("numpy", "torch", "mujoco", "stable-baselines3")
RECORD_HINT = "record a local baseline with `python -m tests.test_golden_run` (rewrites tests/data/golden_ot_ads.json)"


def _cpuinfo() -> dict[str, str]:
    """The first value of every ``/proc/cpuinfo`` field (empty where the file is absent)."""
    fields: dict[str, str] = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return fields
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    return fields


def machine_fingerprint() -> dict[str, str]:
    """What decides the rounding of the run: CPU model and flags (hashed), architecture, versions, BLAS core."""
    cpu = _cpuinfo()
    model = cpu.get("model name") or cpu.get("Processor") or cpu.get("CPU part") or platform.processor()
    flags = " ".join(sorted((cpu.get("flags") or cpu.get("Features") or "").split()))
    return {
        "cpu_model": model,
        "cpu_flags_sha256": hashlib.sha256(flags.encode()).hexdigest()[:16],
        "machine": platform.machine(),
        **{package: metadata.version(package) for package in FINGERPRINT_PACKAGES},
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE", ""),
    }


def _args(
    root: Path, frames: int = 3000, eval_freq: int = 1000, learning_starts: int = 600, runs: str = "runs"
) -> list[str]:
    return [
        "--task", "door-unlock-v3", "--method", "ot-ads", "--obs", "state", "--frames", str(frames),
        "--eval-freq", str(eval_freq), "--eval-episodes", "2", "--learning-starts", str(learning_starts),
        "--num-demos", "3", "--lr", "1e-4", "--train-freq", "2",
        "--seed", "3", "--demo-dir", str(root / "demos"), "--logdir", str(root / runs),
        "--checkpoint-freq", "0", "--no-save-buffer", "--no-progress",
    ]  # fmt: skip


def run_rows(root: Path, **kwargs: Any) -> list[dict]:
    from examples.common import read_eval_csv
    from examples.train import main

    directory = main(_args(root, **kwargs))
    return [{key: row[key] for key in KEYS} for row in read_eval_csv(directory / "eval.csv")]


def _differences(fingerprint: dict[str, str], recorded: dict[str, str]) -> list[str]:
    keys = sorted(set(fingerprint) | set(recorded))
    return [
        f"{k}: {recorded.get(k)!r} recorded, {fingerprint.get(k)!r} here"
        for k in keys
        if fingerprint.get(k) != recorded.get(k)
    ]


def test_fingerprint_names_the_machine():
    fingerprint = machine_fingerprint()
    assert set(fingerprint) == {"cpu_model", "cpu_flags_sha256", "machine", "OPENBLAS_CORETYPE", *FINGERPRINT_PACKAGES}
    assert fingerprint["machine"] == platform.machine() and len(fingerprint["cpu_flags_sha256"]) == 16
    assert fingerprint["torch"] == metadata.version("torch") and fingerprint == machine_fingerprint()
    assert _differences(fingerprint, {**fingerprint, "numpy": "0.0"}) == [
        f"numpy: '0.0' recorded, {fingerprint['numpy']!r} here"
    ]


def test_ot_ads_evaluations_are_pinned(tmp_path):
    golden = json.loads(GOLDEN.read_text())
    differences = _differences(machine_fingerprint(), golden["fingerprint"])
    if differences:
        pytest.skip(
            "the pinned rows were recorded on another machine, whose rounding MuJoCo amplifies ("
            + "; ".join(differences) + f"): {RECORD_HINT} to guard refactors here."
        )  # fmt: skip
    got = run_rows(tmp_path)
    from examples.common import read_eval_csv

    full = read_eval_csv(tmp_path / "runs" / "door-unlock-v3" / "ot-ads" / "seed3" / "eval.csv")
    for row in full:  # Meta-World's sub-goal flags are logged at every evaluation
        assert 0.0 <= row["near_object_rate"] <= 1.0 and 0.0 <= row["grasp_rate"] <= 1.0
    expected = golden["rows"]
    assert len(got) == len(expected)
    for row, want in zip(got, expected):
        for key in KEYS:  # same machine, same libraries: the same bits
            assert row[key] == want[key], (key, row, want)


def test_ot_ads_run_is_deterministic(tmp_path):
    """Holds on any CPU: a shorter run of the same command twice in one process gives the same bits (the
    first run records the demos, the second loads them)."""
    short = dict(frames=1000, eval_freq=500, learning_starts=300)
    first = run_rows(tmp_path, runs="first", **short)
    second = run_rows(tmp_path, runs="second", **short)
    assert len(first) == 2 and first[-1]["frames"] == 1000
    assert second == first  # exact equality of every float


if __name__ == "__main__":  # regenerate the golden file
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        rows = run_rows(Path(tmp))
    golden = {"fingerprint": machine_fingerprint(), "rows": rows}
    GOLDEN.write_text(json.dumps(golden, indent=2) + "\n")
    print(f"wrote {GOLDEN}: {golden}", file=sys.stderr)
