"""The one JSON writer (ads_wrappers.atomic.atomic_write_json): what it converts, what it refuses, and that every
JSON file of a run, a checkpoint, a demo file and a benchmark goes through it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ads_wrappers.atomic import atomic_write_json, json_plain, json_text
from ads_wrappers.demo_checks import DemoValidationError, check_metadata, metadata_json
from examples.common import write_json

ROOT = Path(__file__).resolve().parents[1]


def test_numpy_values_paths_and_tuples_become_json():
    doc = {
        "f32": np.float32(0.5),
        "i64": np.int64(3),
        "flag": np.bool_(True),
        "array": np.arange(3, dtype=np.int16),
        "nested": [np.zeros((1, 2), np.float32), (1, Path("runs/a"))],
        "path": Path("/tmp/x"),
        np.int64(7): "numpy key",
    }
    plain = json_plain(doc)
    assert plain == {
        "f32": 0.5,
        "i64": 3,
        "flag": True,
        "array": [0, 1, 2],
        "nested": [[[0.0, 0.0]], [1, "runs/a"]],
        "path": "/tmp/x",
        7: "numpy key",
    }
    assert type(plain["i64"]) is int and type(plain["flag"]) is bool and type(plain["f32"]) is float
    assert json.loads(json_text(doc)) == json.loads(json.dumps(plain))


@pytest.mark.parametrize(
    ("doc", "where"),
    [
        ({"hyperparameters": {"replay_buffer_class": dict}}, "hyperparameters.replay_buffer_class"),
        ({"rows": [1, {"noise": object()}]}, r"rows\[1\].noise"),
        ({"tags": {"a", "b"}}, "tags"),
        ({"cost": {(1, 2): 3}}, "cost has a key of type tuple"),
    ],
)
def test_anything_else_raises_naming_the_file_and_the_key(tmp_path, doc, where):
    target = tmp_path / "config.json"
    target.write_text('{"before": 1}\n')
    with pytest.raises(TypeError, match=where) as info:
        atomic_write_json(target, doc)
    assert str(target) in str(info.value)
    assert target.read_text() == '{"before": 1}\n'  # nothing written, the previous file kept
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]
    with pytest.raises(TypeError, match=where):
        write_json(tmp_path / "other.json", doc)  # the run directory's writer is the same one
    assert not (tmp_path / "other.json").exists()


def test_a_document_that_contains_itself_is_refused_naming_where_and_shared_parts_are_not(tmp_path):
    loop: dict = {"a": 1}
    loop["inner"] = {"back": loop}
    with pytest.raises(TypeError, match=r"inner.back contains itself"):
        atomic_write_json(tmp_path / "loop.json", {"hyperparameters": loop})
    rows: list = [1]
    rows.append(rows)
    with pytest.raises(TypeError, match=r"rows\[1\] contains itself"):
        json_plain({"rows": rows})
    holder = np.empty(1, dtype=object)
    holder[0] = holder
    with pytest.raises(TypeError, match=r"x\[0\] contains itself"):
        json_plain({"x": holder})
    shared = [1, 2]  # the same list twice is not a cycle
    assert json_plain({"a": shared, "b": (shared, shared)}) == {"a": [1, 2], "b": [[1, 2], [1, 2]]}
    assert not (tmp_path / "loop.json").exists()


def test_layout_indent_sorted_keys_final_newline(tmp_path):
    write_json(tmp_path / "a.json", {"b": 1, "a": [np.float64(0.25)]})
    assert (tmp_path / "a.json").read_text() == '{\n  "a": [\n    0.25\n  ],\n  "b": 1\n}\n'
    atomic_write_json(tmp_path / "b.json", {"b": 1, "a": 2}, indent=1)
    assert (tmp_path / "b.json").read_text() == '{\n "b": 1,\n "a": 2\n}\n'  # insertion order unless sorted


def test_demo_metadata_follows_the_same_rule():
    assert metadata_json({"b": np.int32(2), "a": Path("x")}) == '{"a": "x", "b": 2}'  # one line, as demo files hold
    with pytest.raises(DemoValidationError, match="metadata is not JSON-serialisable.*env_class"):
        check_metadata({"env_class": dict})


def test_committed_configs_with_repr_strings_are_read_and_rewritten_as_they_are(tmp_path):
    """Configs written before learner settings were data hold ``repr`` strings ("<class ...>"): they stay plain
    strings to every reader, and a rewrite (``collect_runs``' shareable configs) keeps them."""
    old = [p for p in sorted((ROOT / "benchmarks" / "results").rglob("config.json")) if "<class" in p.read_text()]
    assert old
    for path in old[:5]:
        config = json.loads(path.read_text())
        write_json(tmp_path / "config.json", config)
        assert json.loads((tmp_path / "config.json").read_text()) == config


def test_no_other_json_writer_in_the_packages():
    """Every JSON file goes through atomic_write_json: no module dumps JSON text into a file of its own."""
    allowed = {
        "ads_wrappers/atomic.py",  # the writer
        "sb3_integration/persistence.py",  # the header inside replay_buffer.npz, not a file
        "examples/run_learn.py",  # compares two settings, writes nothing
        "examples/learner_settings.py",  # renders today's settings as old records were, writes nothing
        "benchmarks/bench_memory.py",  # a child process's result on stdout
    }
    found = set()
    for package in ("ads_wrappers", "sb3_integration", "examples", "benchmarks"):
        for path in (ROOT / package).rglob("*.py"):
            if "json.dump" in path.read_text():
                found.add(path.relative_to(ROOT).as_posix())
    assert found <= allowed, sorted(found - allowed)
