"""The one frame <-> agent step conversion (ads_wrappers.frames): its rounding rule, and the committed runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ads_wrappers.frames import frames_to_steps, steps_to_frames
from examples.run_spec import resolve_args
from examples.train import build_parser

counts = st.integers(0, 10**12)
repeats = st.integers(1, 64)
RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"


@given(steps=counts, repeat=repeats)
def test_steps_round_trip_exactly(steps, repeat):
    assert steps_to_frames(steps, repeat) == steps * repeat
    assert frames_to_steps(steps_to_frames(steps, repeat), repeat) == steps


@given(frames=counts, repeat=repeats)
def test_frames_round_up_by_less_than_one_step(frames, repeat):
    steps = frames_to_steps(frames, repeat)
    assert frames <= steps_to_frames(steps, repeat) < frames + repeat  # every frame covered, the fewest steps
    assert steps == 0 or steps_to_frames(steps - 1, repeat) < frames


@given(a=counts, b=counts, repeat=repeats)
def test_monotone(a, b, repeat):
    low, high = sorted((a, b))
    assert frames_to_steps(low, repeat) <= frames_to_steps(high, repeat)
    assert steps_to_frames(low, repeat) <= steps_to_frames(high, repeat)


def test_exact_beyond_float_precision():
    frames = 2**60 + 1  # math.ceil(frames / 2) would round the division to an even number first
    assert frames_to_steps(frames, 2) == 2**59 + 1


@pytest.mark.parametrize(
    ("args", "error"),
    [((-1, 2), ValueError), ((5, 0), ValueError), ((5.0, 2), TypeError), ((5, 2.0), TypeError)],
)
def test_refuses_what_is_no_count(args, error):
    for convert in (frames_to_steps, steps_to_frames):
        with pytest.raises(error):
            convert(*args)


def test_a_run_rounds_every_frame_count_up():
    spec = resolve_args(
        build_parser().parse_args(
            ["--task", "door-unlock-v3", "--frames", "1001", "--eval-freq", "301", "--action-repeat", "2"]
        )
    )
    assert (spec.total_steps, spec.eval_freq_steps) == (501, 151)  # eval-freq rounded down to 150 before
    assert spec.env_settings.action_repeat == 2


def _committed_configs() -> list[tuple[Path, dict]]:
    configs = [(p, json.loads(p.read_text())) for p in sorted(RESULTS.rglob("config.json"))]
    return [(p, c) for p, c in configs if "args" in c]  # imported trials keep their own layout


def test_committed_runs_convert_as_the_one_rule_does():
    """Every committed run's budget in steps is ``frames_to_steps``'s, and its other frame counts are multiples
    of its action repeat, so rounding them up (as now) or down (as before) gives the same steps."""
    configs = _committed_configs()
    assert len(configs) > 100
    for path, config in configs:
        args, repeat = config["args"], config["args"]["action_repeat"]
        assert config["total_agent_steps"] == frames_to_steps(args["frames"], repeat), path
        assert config["frames_per_agent_step"] == repeat, path
        for key in ("eval_freq", "learning_starts"):
            assert args[key] is None or args[key] % repeat == 0, (path, key)
