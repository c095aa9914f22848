"""The GPU check script's dry run on the CPU (``--device cpu --quick``), one part."""

from __future__ import annotations

import json

import numpy as np

from benchmarks import gpu_check


def test_sinkhorn_part_dry_run_on_cpu_writes_json(tmp_path, capsys):
    out = tmp_path / "gpu_check_cpu.json"
    payload = gpu_check.main(["--device", "cpu", "--quick", "--parts", "sinkhorn", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["device"] == "cpu" and saved["quick"] is True and list(saved["results"]) == ["sinkhorn"]
    result = payload["results"]["sinkhorn"]
    assert result["ok"] is True
    for metric in ("euclidean", "cosine"):
        row = result[metric]
        assert row["same_demo"] and row["reward_max_rel"] <= 1e-9 and row["plan_max_gap_over_max"] <= 1e-9
    assert "| sinkhorn | ok" in capsys.readouterr().out


def test_a_failing_part_is_recorded_and_the_others_still_run(tmp_path, monkeypatch):
    def broken(*_args):
        raise RuntimeError("no EGL")

    monkeypatch.setattr(gpu_check, "check_encoder", broken)
    payload = gpu_check.main(
        ["--device", "cpu", "--quick", "--parts", "encoder", "sinkhorn", "--out", str(tmp_path / "r.json")]
    )
    assert payload["results"]["encoder"] == {
        **payload["results"]["encoder"],
        "ok": False,
        "error": "RuntimeError: no EGL",
    }
    assert payload["results"]["sinkhorn"]["ok"] is True


def test_max_rel_flags_mismatched_infinities():
    a = np.array([1.0, np.inf, 2.0])
    assert gpu_check._max_rel(a, a) == 0.0
    assert gpu_check._max_rel(a, np.array([1.0, 5.0, 2.0])) == np.inf
    assert np.isclose(gpu_check._max_rel(np.array([1.0]), np.array([1.0 + 1e-6])), 1e-6)
