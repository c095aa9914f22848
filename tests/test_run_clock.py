"""RunClock: a run's wall and CPU seconds across resumes, as train_state.json carries them."""

from __future__ import annotations

import time

import pytest

from examples.monitor import RunClock


def _spin(seconds: float) -> None:
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_a_new_run_counts_from_zero():
    clock = RunClock.resumed({})
    _spin(0.02)
    cpu = clock.cpu()
    assert cpu is not None and cpu >= 0.02 and clock.wall() > 0  # both counted from the clock's start


def test_a_resumed_run_adds_the_seconds_before_it():
    clock = RunClock.resumed({"frames": 1000, "wall_time_s": 50.0, "cpu_time_s": 30.0})
    _spin(0.01)
    cpu = clock.cpu()
    assert cpu is not None and cpu >= 30.01 and clock.wall() >= 50.0


def test_a_run_resumed_from_a_checkpoint_without_cpu_time_has_none():
    clock = RunClock.resumed({"frames": 1000, "wall_time_s": 50.0})  # written before CPU time was recorded
    assert clock.cpu() is None and clock.wall() == pytest.approx(50.0, abs=5.0)
    assert RunClock.resumed({"frames": 0}).cpu() is not None  # nothing ran before: zero is known
