"""A run directory is data: a payload planted in any file a resume reads never runs, and is refused by name."""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3

from sb3_integration.callback import ADSCallback
from sb3_integration.persistence import (
    BUFFER_FILE,
    LEGACY_BUFFER_FILE,
    LEGACY_STATE_FILE,
    MODEL_FILE,
    STATE_FILE,
    WEIGHTS_FILE,
    CheckpointError,
    UntrustedRunError,
    load_run,
    save_run,
)
from tests.test_e2e_training import expert_demos, make_td3
from tests.test_resume import make_venv


class Payload:
    """Unpickling this object runs ``touch MARKER`` (what an attacker plants in a shared run directory)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    demos = expert_demos()
    model = make_td3(make_venv(demos, 1), learning_starts=20)
    callback = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(60, callback=callback)
    run = save_run(tmp_path_factory.mktemp("run") / "run", model, callback)
    return run, demos


def _copy(run, tmp_path):
    import shutil

    target = tmp_path / "shared_run"
    shutil.copytree(run, target)
    return target


def _fresh(demos):
    return make_td3(make_venv(demos, 1), learning_starts=20)


def test_a_clean_save_holds_no_pickle_that_a_resume_reads(saved_run, tmp_path):
    run, demos = saved_run
    with np.load(run / BUFFER_FILE, allow_pickle=False) as data:  # every array loads without pickle
        assert all(data[name].dtype != object for name in data.files)
    th.load(run / WEIGHTS_FILE, weights_only=True)
    json.loads((run / STATE_FILE).read_text())
    model, callback = load_run(_copy(run, tmp_path), _fresh(demos))
    assert model.num_timesteps == 60 and callback.k >= 1


@pytest.mark.parametrize("file", [WEIGHTS_FILE, BUFFER_FILE, STATE_FILE])
def test_a_planted_pickle_never_runs(saved_run, tmp_path, file):
    run, demos = saved_run
    shared = _copy(run, tmp_path)
    marker = tmp_path / "marker"
    if file == WEIGHTS_FILE:
        th.save({"parameters": Payload(str(marker))}, shared / file)  # torch's own (pickle) format
    elif file == BUFFER_FILE:
        np.savez(shared / file, __header__=np.array([Payload(str(marker))], dtype=object))
    else:
        (shared / file).write_bytes(pickle.dumps(Payload(str(marker))))
    with pytest.raises(CheckpointError, match=f"{file}.*damaged"):
        load_run(shared, _fresh(demos))
    assert not marker.exists()


def test_sb3_zip_and_older_pickles_are_refused_unless_trusted(saved_run, tmp_path):
    run, demos = saved_run
    shared = _copy(run, tmp_path)
    marker = tmp_path / "marker"
    (shared / STATE_FILE).unlink()
    (shared / LEGACY_STATE_FILE).write_bytes(pickle.dumps(Payload(str(marker))))
    (shared / LEGACY_BUFFER_FILE).write_bytes(pickle.dumps(Payload(str(marker))))
    with pytest.raises(UntrustedRunError, match=r"ads_state.pkl, replay_buffer.pkl, model.zip.*trust=True"):
        load_run(shared, _fresh(demos))
    with pytest.raises(UntrustedRunError, match="model.zip"):
        load_run(run, TD3, make_venv(demos, 1))  # the class form unpickles SB3's zip: never untrusted
    assert not marker.exists()
    # trusted, SB3's zip loads as SB3 loads it (the directory's own, clean one)
    model, _ = load_run(run, TD3, make_venv(demos, 1), device="cpu", trust=True)
    assert model.num_timesteps == 60


def test_a_truncated_file_is_named(saved_run, tmp_path):
    run, demos = saved_run
    for file in (WEIGHTS_FILE, BUFFER_FILE, STATE_FILE):
        shared = _copy(run, tmp_path / file)
        data = (shared / file).read_bytes()
        (shared / file).write_bytes(data[: len(data) // 2])
        with pytest.raises(CheckpointError, match=f"{file}.*damaged"):
            load_run(shared, _fresh(demos))


def test_a_model_built_with_other_settings_is_refused(saved_run, tmp_path):
    run, demos = saved_run
    wider = make_td3(make_venv(demos, 1), policy_kwargs=dict(net_arch=[32, 32]))
    with pytest.raises(CheckpointError, match="does not fit the model"):
        load_run(_copy(run, tmp_path), wider)
    assert (run / MODEL_FILE).is_file()  # SB3's zip is still exported for SB3 tools


@pytest.mark.slow
def test_cli_resume_refuses_planted_and_damaged_checkpoints(tmp_path, capsys):
    pytest.importorskip("metaworld")
    import shutil

    from examples.train import main as train_main
    from tests.test_train_cli import _state_args

    directory = train_main(_state_args(tmp_path, frames=256))
    checkpoint = directory / "checkpoint"
    pristine = tmp_path / "pristine"
    shutil.copytree(checkpoint, pristine)
    marker = tmp_path / "marker"

    def resume_error() -> str:
        with pytest.raises(SystemExit) as info:
            train_main(_state_args(tmp_path, "--resume", frames=384))
        err = capsys.readouterr().err
        assert info.value.code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        return err

    (checkpoint / STATE_FILE).unlink()  # an older-format (or planted) pickle in its place
    (checkpoint / LEGACY_STATE_FILE).write_bytes(pickle.dumps(Payload(str(marker))))
    assert "pickled files" in resume_error() and not marker.exists()
    for file in (WEIGHTS_FILE, BUFFER_FILE, STATE_FILE):
        shutil.rmtree(checkpoint)
        shutil.copytree(pristine, checkpoint)
        data = (checkpoint / file).read_bytes()
        (checkpoint / file).write_bytes(data[: len(data) // 3])
        err = resume_error()
        assert file in err and "damaged" in err and "--overwrite" in err


def test_formats_and_rules_are_checked_on_load(saved_run, tmp_path):
    from sb3_integration.callback import STATE_VERSION
    from sb3_integration.discount import update_mode_for_rule

    run, demos = saved_run
    shared = _copy(run, tmp_path)
    state = json.loads((shared / STATE_FILE).read_text())
    assert state["format"] == 3 and state["version"] == STATE_VERSION
    assert "recognizer_class" not in state and "horizon" not in state  # nothing is saved that is never read
    (shared / STATE_FILE).write_text(json.dumps({**state, "format": 99}))
    with pytest.raises(CheckpointError, match="format 99.*newer version"):
        load_run(shared, _fresh(demos))
    (shared / STATE_FILE).write_text(json.dumps({**state, "version": STATE_VERSION + 1}))
    with pytest.raises(CheckpointError, match="newer version"):
        load_run(shared, _fresh(demos))
    assert update_mode_for_rule("paper") == "episodes" and update_mode_for_rule("reference") == "eval"
    assert update_mode_for_rule(None) == "episodes"
    with pytest.raises(ValueError, match="unknown progress rule 'papr'"):
        update_mode_for_rule("papr")


def test_a_trusted_older_format_directory_resumes_into_a_built_model(saved_run, tmp_path):
    """Format 2 (model.zip + ads_state.pkl + replay_buffer.pkl): refused untrusted, loaded when trusted."""
    run, demos = saved_run
    model, callback = load_run(_copy(run, tmp_path / "a"), _fresh(demos))
    old = tmp_path / "old"
    old.mkdir()
    model.save(old / MODEL_FILE)
    model.save_replay_buffer(old / LEGACY_BUFFER_FILE)
    state = callback.state_dict()
    state.update(num_timesteps=int(model.num_timesteps), reward_scale=model.replay_buffer.scale.state_dict())
    (old / LEGACY_STATE_FILE).write_bytes(pickle.dumps(state))
    with pytest.raises(UntrustedRunError):
        load_run(old, _fresh(demos))
    resumed, cb = load_run(old, _fresh(demos), trust=True)
    assert resumed.num_timesteps == model.num_timesteps and cb.k == callback.k
    assert resumed.replay_buffer.n_ready == model.replay_buffer.n_ready
    for a, b in zip(resumed.policy.parameters(), model.policy.parameters(), strict=True):
        assert th.equal(a, b)


# ---------------------------------------------------------------------- links planted in a run directory
def _cli_error(capsys, argv: list[str], code: int = 2) -> str:
    from examples.train import main as train_main

    with pytest.raises(SystemExit) as info:
        train_main(argv)
    err = capsys.readouterr().err
    assert info.value.code == code and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """A tiny finished state run of examples.train (its checkpoint at 256 frames)."""
    pytest.importorskip("metaworld")
    from examples.train import main as train_main
    from tests.test_train_cli import _state_args

    tmp = tmp_path_factory.mktemp("cli_run")
    return tmp, train_main(_state_args(tmp, frames=256))


@pytest.mark.slow
@pytest.mark.parametrize("name", [".lock", "progress.csv", "checkpoint/weights.pt", ".checkpoint.tmp"])
@pytest.mark.parametrize("resume", [False, True])
def test_a_planted_link_never_makes_a_run_write_outside_its_directory(cli_run, tmp_path, capsys, name, resume):
    import shutil

    from tests.test_train_cli import _state_args

    source_tmp, source = cli_run
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    logdir = tmp_path / "runs"
    run = logdir / source.relative_to(source_tmp / "runs")
    if resume:
        shutil.copytree(source, run)
    argv = _state_args(source_tmp, *(["--resume"] if resume else []), frames=384)
    argv[argv.index("--logdir") + 1] = str(logdir)
    (run / name).parent.mkdir(parents=True, exist_ok=True)
    (run / name).unlink(missing_ok=True)
    (run / name).symlink_to(victim)
    err = _cli_error(capsys, argv)
    assert f"{run / name} is a symbolic link (to {victim})" in err and f"rm {run / name}" in err
    assert victim.read_text() == "precious\n" and (run / name).is_symlink()


def test_writers_in_a_run_directory_never_follow_links(tmp_path):
    from ads_wrappers.atomic import atomic_write_text, open_no_follow
    from examples.common import UnsafeRunDir, lock_run_dir
    from examples.monitor import ResumableCSVOutputFormat, make_logger

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    run = tmp_path / "run"
    run.mkdir()
    (run / "progress.csv").symlink_to(victim)
    for resume in (None, 10):  # SB3's CSV writer (fresh) and the resuming one
        with pytest.raises(OSError):
            make_logger(run, resume)
    with pytest.raises(OSError):
        ResumableCSVOutputFormat(str(run / "progress.csv"), 10)
    with pytest.raises(OSError):
        open_no_follow(run / "progress.csv", truncate=True)
    (run / ".lock").symlink_to(victim)
    with pytest.raises(UnsafeRunDir, match="is a symbolic link"), lock_run_dir(run):
        pass
    os.mkfifo(run / "fifo")
    with pytest.raises(OSError, match="not a regular file"):
        open_no_follow(run / "fifo")
    # the atomic writer replaces a link planted at its destination: the target stays as it was
    atomic_write_text(run / "progress.csv", "new\n")
    assert victim.read_text() == "precious\n" and (run / "progress.csv").read_text() == "new\n"
    assert not (run / "progress.csv").is_symlink()


def test_a_checkpoint_save_removes_planted_links_instead_of_following_them(tmp_path):
    from examples.monitor import OLD_CHECKPOINT, TMP_CHECKPOINT, clean_stale_checkpoints

    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "keep.txt").write_text("precious\n")
    run = tmp_path / "run"
    run.mkdir()
    (run / TMP_CHECKPOINT).symlink_to(outside, target_is_directory=True)
    (run / OLD_CHECKPOINT).symlink_to(outside, target_is_directory=True)
    (run / "checkpoint").mkdir()
    (run / "checkpoint" / "train_state.json").write_text("{}")
    assert len(clean_stale_checkpoints(run)) == 2
    assert not (run / TMP_CHECKPOINT).exists() and not (run / OLD_CHECKPOINT).is_symlink()
    assert sorted(p.name for p in outside.iterdir()) == ["keep.txt"]


# ---------------------------------------------------------------------- damaged values, through load_run
def _deep(levels: int) -> str:
    return "[" * levels + "]" * levels


DAMAGED_STATES = {
    "k_text": lambda s: {**s, "k": "abc"},
    "steps_inf": lambda s: json.dumps({**s, "num_timesteps": 1}).replace(
        '"num_timesteps": 1', '"num_timesteps": 1e400'
    ),
    "nested": lambda s: json.dumps({**s, "k": "@"}).replace('"@"', _deep(300_000)),
    "format_text": lambda s: {**s, "format": "three"},
    "a_list": lambda s: [s],
    "gamma_text": lambda s: {**s, "gamma": "high"},
    "config_list": lambda s: {**s, "config": [1, 2]},
    "alpha_edited": lambda s: {
        **s,
        "config": {**s["config"], "recognizer_kwargs": {**s["config"]["recognizer_kwargs"], "alpha": 0.2}},
        "recognizer": {**s["recognizer"], "alpha": 0.999},
    },
}


@pytest.mark.parametrize("case", sorted(DAMAGED_STATES))
def test_a_damaged_ads_state_value_is_a_checkpoint_error_naming_the_file(saved_run, tmp_path, case):
    run, demos = saved_run
    shared = _copy(run, tmp_path)
    damaged = DAMAGED_STATES[case](json.loads((shared / STATE_FILE).read_text()))
    (shared / STATE_FILE).write_text(damaged if isinstance(damaged, str) else json.dumps(damaged))
    with pytest.raises(CheckpointError, match=STATE_FILE):
        load_run(shared, _fresh(demos))


@pytest.mark.parametrize("value", [10**30, -5, "x", 1.5])
def test_a_damaged_buffer_header_is_a_checkpoint_error_naming_the_file(saved_run, tmp_path, value):
    run, demos = saved_run
    shared = _copy(run, tmp_path)
    with np.load(shared / BUFFER_FILE, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    header = json.loads(bytes(arrays["__header__"]).decode())
    header["state"]["pos"] = value
    arrays["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with open(shared / BUFFER_FILE, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(CheckpointError, match=BUFFER_FILE):
        load_run(shared, _fresh(demos))


def _edit_json(path, edit) -> None:
    value = edit(json.loads(path.read_text()))
    path.write_text(value if isinstance(value, str) else json.dumps(value))


def _swap_schedule(state: dict) -> dict:
    state["config"]["schedule"] = {"type": "ConstantGamma", "gamma": 0.5}
    return state


def _alpha(state: dict) -> dict:  # consistent within the file: only config.json tells
    state["config"]["recognizer_kwargs"]["alpha"] = state["recognizer"]["alpha"] = 0.999
    return state


CLI_DAMAGE = {
    "state_k_text": ("checkpoint/ads_state.json", DAMAGED_STATES["k_text"], "ads_state.json"),
    "state_steps_inf": ("checkpoint/ads_state.json", DAMAGED_STATES["steps_inf"], "ads_state.json"),
    "state_nested": ("checkpoint/ads_state.json", DAMAGED_STATES["nested"], "ads_state.json"),
    "state_format_text": ("checkpoint/ads_state.json", DAMAGED_STATES["format_text"], "format three"),
    "state_schedule": ("checkpoint/ads_state.json", _swap_schedule, "config.schedule"),
    "state_alpha": ("checkpoint/ads_state.json", _alpha, "'alpha': 0.999"),
    "train_state_text": ("checkpoint/train_state.json", lambda s: '"frames"', "train_state.json"),
    "train_state_list": ("checkpoint/train_state.json", lambda s: [s], "train_state.json"),
    "config_text": ("config.json", lambda s: "{not json", "is not a config.json"),
    "config_list": ("config.json", lambda s: [s], "is not a config.json"),
}


@pytest.mark.parametrize("case", sorted(CLI_DAMAGE))
def test_cli_resume_refuses_damaged_and_edited_checkpoint_values(cli_run, tmp_path, capsys, case):
    import shutil

    from tests.test_train_cli import _state_args

    source_tmp, source = cli_run
    logdir = tmp_path / "runs"
    run = logdir / source.relative_to(source_tmp / "runs")
    shutil.copytree(source, run)
    file, edit, needle = CLI_DAMAGE[case]
    _edit_json(run / file, edit)
    argv = _state_args(source_tmp, "--resume", frames=384)
    argv[argv.index("--logdir") + 1] = str(logdir)
    err = _cli_error(capsys, argv)
    assert needle in err and "--overwrite" in err, err


def test_cli_resume_refuses_a_damaged_buffer_position(cli_run, tmp_path, capsys):
    import shutil

    from tests.test_train_cli import _state_args

    source_tmp, source = cli_run
    logdir = tmp_path / "runs"
    run = logdir / source.relative_to(source_tmp / "runs")
    shutil.copytree(source, run)
    file = run / "checkpoint" / BUFFER_FILE
    with np.load(file, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    header = json.loads(bytes(arrays["__header__"]).decode())
    header["state"]["pos"] = 10**30
    arrays["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with open(file, "wb") as f:
        np.savez(f, **arrays)
    argv = _state_args(source_tmp, "--resume", frames=384)
    argv[argv.index("--logdir") + 1] = str(logdir)
    err = _cli_error(capsys, argv)
    assert BUFFER_FILE in err and "pos" in err and "--overwrite" in err, err


def test_a_model_gamma_outside_0_1_is_refused_before_any_step(saved_run):
    _, demos = saved_run
    model = make_td3(make_venv(demos, 1), gamma=1.5)
    with pytest.raises(ValueError, match=r"TD3\(gamma=...\) must lie in the open interval \(0, 1\), got 1.5"):
        model.learn(10, callback=ADSCallback(recognizer_kwargs=dict(rule="paper")))
    assert model.num_timesteps == 0
    with pytest.raises(ValueError, match="Pass gamma in"):
        ADSCallback(recognizer_kwargs=dict(rule="paper")).attach(model)
