"""A run's learner settings: recorded as data, rebuilt from the record on resume, older records compared."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stable_baselines3.common.noise import NormalActionNoise

from examples.learner_settings import (
    SETTINGS_FORMAT,
    SettingsError,
    as_written_before_format_2,
    learner_settings,
    rebuild,
    record,
)
from examples.run_spec import TrainError
from sb3_integration.buffers import ADSReplayBuffer
from tests.test_train_cli import TASK, _state_args, train_main

pytest.importorskip("metaworld")


def _same(a, b) -> bool:
    """Equal settings (action noises by their mean and sigma)."""
    if isinstance(a, NormalActionNoise) and isinstance(b, NormalActionNoise):
        return np.array_equal(a._mu, b._mu) and np.array_equal(a._sigma, b._sigma)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b and type(a) is type(b)


@pytest.mark.parametrize(
    "argv",
    [
        ["--obs", "state"],
        ["--obs", "state", "--algo", "sac"],
        ["--obs", "state", "--method", "bco"],
        ["--obs", "state", "--method", "gaifo"],
        ["--obs", "pixels", "--cost-encoder", "identity"],
        ["--obs", "pixels", "--cost-encoder", "identity", "--preset", "cpu", "--algo", "sac"],
    ],
)
def test_every_preset_is_recorded_as_json_and_rebuilt_exactly(argv):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ads_wrappers.envs import make_metaworld_env
    from examples.run_setup import hyperparams, method_params
    from examples.run_spec import resolve_args
    from examples.train import build_parser

    spec = resolve_args(build_parser().parse_args(["--task", TASK, "--frames", "10000", *argv]))
    venv = DummyVecEnv([lambda: make_metaworld_env(TASK, spec.obs, img_size=32, render_cost_view=False)])
    params = method_params(spec.method_spec, hyperparams(spec, venv))
    text = json.dumps(record(params))
    assert "<" not in text and "object at" not in text  # no repr strings
    assert _same(rebuild(json.loads(text)), params)
    venv.close()


def test_unknown_classes_and_objects_are_named():
    with pytest.raises(SettingsError, match="replay_buffer_class: the class builtins:dict cannot be recorded"):
        record({"replay_buffer_class": dict})
    with pytest.raises(SettingsError, match=r"policy_kwargs\.x: object"):
        record({"policy_kwargs": {"x": object()}})
    with pytest.raises(SettingsError, match="os:system"):
        rebuild({"replay_buffer_class": {"class": "os:system"}})  # a run directory names nothing to import
    with pytest.raises(SettingsError, match="malformed action noise"):
        rebuild({"action_noise": {"noise": "normal", "mean": [0.0, 1.0], "sigma": "x"}})


@pytest.mark.slow
def test_resume_trains_with_the_recorded_settings_not_todays(tmp_path, monkeypatch):
    """The record is the truth: a preset changed since the run started does not change a resumed run."""
    directory = train_main(_state_args(tmp_path, "--lr", "0.0005"))
    config = json.loads((directory / "config.json").read_text())
    assert config["hyperparameters_format"] == SETTINGS_FORMAT
    assert config["hyperparameters"]["replay_buffer_class"] == {"class": "sb3_integration.buffers:ADSReplayBuffer"}
    assert config["hyperparameters"]["action_noise"] == {"noise": "normal", "mean": [0.0] * 4, "sigma": [0.4] * 4}
    config["hyperparameters"]["tau"] = 0.02  # as if an older preset had another value
    (directory / "config.json").write_text(json.dumps(config))
    built = {}
    from examples import train

    original = train.build_model

    def spy(algo_class, policy, venv, spec, device, params):
        built.update(params)
        return original(algo_class, policy, venv, spec, device, params)

    monkeypatch.setattr(train, "build_model", spy)
    train_main(_state_args(tmp_path, "--lr", "0.0005", "--resume", frames=384))
    assert built["tau"] == 0.02 and built["learning_rate"] == 0.0005 and built["replay_buffer_class"] is ADSReplayBuffer
    assert built["buffer_size"] >= config["hyperparameters"]["buffer_size"]  # grows with --frames, never shrinks


def test_older_records_resume_only_when_todays_settings_render_the_same():
    spec = type("Spec", (), {"preset": "cpu"})()
    today = {"learning_rate": 3e-4, "replay_buffer_class": ADSReplayBuffer, "buffer_size": 1000}
    old = {
        "hyperparameters": {**as_written_before_format_2(today), "buffer_size": 500}
    }  # repr strings, as versions before 2
    assert learner_settings(spec, today, old) is today  # the same learner (the buffer follows --frames)
    old["hyperparameters"]["learning_rate"] = 1e-4
    with pytest.raises(TrainError, match=r"learning_rate: recorded 0.0001, today 0.0003.*version of the library"):
        learner_settings(spec, today, old)
    assert learner_settings(spec, today, None) is today  # a new run
    bad = {"hyperparameters_format": SETTINGS_FORMAT, "hyperparameters": {"replay_buffer_class": {"class": "x:y"}}}
    with pytest.raises(TrainError, match="cannot build"):
        learner_settings(spec, today, bad)
