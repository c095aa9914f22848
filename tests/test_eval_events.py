"""ADSCallback's evaluation events: children told of every evaluation with its EvalResult, the final one flagged;
their order does not matter; the eval env is never changed; the payload validated once; the discount kept once."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import ads_wrappers.episodes as episodes_module
import sb3_integration.buffers as buffers_module
from ads_wrappers.contract import INFO_KEY, PayloadError, check_payload
from sb3_integration.callback import ADSCallback
from sb3_integration.evaluation import EvalEventCallback, EvalResult
from sb3_integration.persistence import BUFFER_FILE, STATE_FILE, load_run, save_run
from tests.test_buffers import FakeADSEnv, FakeRecognizer, dummy
from tests.test_callback import make_model


class Counting(gym.Wrapper):
    """Counts the resets and steps of the env it wraps."""

    def __init__(self, env):
        super().__init__(env)
        self.resets = self.steps = 0

    def reset(self, **kwargs):
        self.resets += 1
        return self.env.reset(**kwargs)

    def step(self, action):
        self.steps += 1
        return self.env.step(action)


class Listener(EvalEventCallback):
    """Keeps every result; optionally stops at an evaluation or wraps the final evaluation's first env."""

    def __init__(self, log, name, stop_at=None, wrap_final=False):
        super().__init__()
        self.log, self.name, self.stop_at, self.wrap_final = log, name, stop_at, wrap_final
        self.results: list[EvalResult] = []
        self.wrappers: list[Counting] = []
        self.steps_seen = 0

    def _on_step(self):
        self.steps_seen += 1
        return True

    def _on_eval(self, result):
        self.results.append(result)
        self.log.append((self.name, result.index, result.step, result.final))
        return result.index != self.stop_at

    def episode_wrapper(self, final):
        return self._wrap if final and self.wrap_final else None

    def _wrap(self, env):
        self.wrappers.append(Counting(env))
        return self.wrappers[-1]


def _run(steps, children, eval_freq=25, **kwargs):
    model = make_model(env=dummy(horizons=(10,)))
    eval_env = FakeADSEnv(horizons=(6,), success_from=2, tag=9)
    cb = ADSCallback(
        FakeRecognizer(k=2),
        update_mode="eval",
        eval_env=eval_env,
        eval_freq=eval_freq,
        n_eval_episodes=2,
        callback_after_eval=children,
        **kwargs,
    )
    model.learn(steps, callback=cb)
    return model, cb


@pytest.mark.parametrize(("steps", "expected"), [(100, [25, 50, 75, 100]), (90, [25, 50, 75, 90])])
def test_a_child_gets_one_event_per_evaluation_and_only_the_last_is_final(steps, expected):
    log = []
    child = Listener(log, "a")
    model, cb = _run(steps, child)
    assert [r.step for r in child.results] == expected  # 90: the end-of-training evaluation of the final policy
    assert [r.index for r in child.results] == [1, 2, 3, 4] == list(range(1, cb.evaluation.n_evals + 1))
    assert [r.final for r in child.results] == [False, False, False, True]
    last = child.results[-1]
    assert isinstance(last, EvalResult) and last.summary() == cb.evaluation.last_eval
    assert (last.gamma, last.k, last.horizon) == (cb.gamma, cb.k, cb.discount.horizon) and last.success_rate == 1.0
    assert len(last.records) == 2 and last.rates == {} and child.parent is cb
    assert child.steps_seen == steps  # the callback's other hooks reach its children too


def test_the_order_of_the_children_changes_nothing():
    runs = []
    for names in (("a", "b"), ("b", "a")):
        log = []
        children = {name: Listener(log, name, stop_at=None) for name in names}
        model, cb = _run(60, [children[name] for name in names])
        events = {
            name: [(r.step, r.final, r.gamma, r.env_reward_mean) for r in children[name].results] for name in names
        }
        runs.append((events, cb.evaluation.last_eval, model.gamma, int(model.num_timesteps)))
    assert runs[0] == runs[1]
    assert runs[0][0]["a"] == runs[0][0]["b"]


def test_a_child_that_returns_false_stops_training_at_that_evaluation():
    log = []
    model, cb = _run(100, [Listener(log, "a", stop_at=2), Listener(log, "b")])
    assert model.num_timesteps == 50 and cb.evaluation.last_eval_step == 50  # no evaluation at the end
    assert log == [("a", 1, 25, False), ("b", 1, 25, False), ("a", 2, 50, False), ("b", 2, 50, False)]


def test_the_final_evaluation_is_wrapped_without_changing_the_eval_env():
    log = []
    plain = Listener(log, "plain")
    _, cb_plain = _run(60, plain)
    recorder = Listener(log, "recorder", wrap_final=True)
    model, cb = _run(60, recorder)
    vec = cb.evaluation.vec
    assert len(vec.envs) == 1 and isinstance(vec.envs[0], FakeADSEnv)  # never swapped, never wrapped
    assert len(recorder.wrappers) == 1  # the final evaluation only
    wrapped = recorder.wrappers[0]
    assert wrapped.env is vec.envs[0] and wrapped.resets >= 2 and wrapped.steps == 2 * 6  # its 2 episodes of 6
    assert [r.summary() for r in recorder.results] == [r.summary() for r in plain.results]  # the same episodes


def test_each_payload_is_validated_once(monkeypatch):
    calls = []

    def counting(payload):
        calls.append(payload)
        return check_payload(payload)

    monkeypatch.setattr(episodes_module, "check_payload", counting)
    monkeypatch.setattr(buffers_module, "check_payload", counting)
    _, cb = _run(60, [])
    n_eval_episodes = 2 * cb.evaluation.n_evals
    assert cb.n_train_episodes == 6 and len(calls) == cb.n_train_episodes + n_eval_episodes


class BadPayload(FakeADSEnv):
    """Its payload's rewards are float64, against the contract."""

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        if INFO_KEY in info:
            info[INFO_KEY] = {**info[INFO_KEY], "rewards": info[INFO_KEY]["rewards"].astype(np.float64)}
        return obs, reward, terminated, truncated, info


def test_a_bad_payload_is_still_refused_with_a_clear_error():
    from stable_baselines3.common.vec_env import DummyVecEnv

    model = make_model(env=DummyVecEnv([lambda: BadPayload(horizons=(5,))]))
    with pytest.raises(PayloadError, match="float32"):
        model.learn(10, callback=ADSCallback(FakeRecognizer(k=2)))


def test_a_checkpoint_holds_the_discount_once_and_load_recomputes_it(tmp_path):
    _, cb = _run(60, [])
    model = cb.model
    save_run(tmp_path / "run", model, cb)
    state = json.loads((tmp_path / "run" / STATE_FILE).read_text())
    assert state["gamma"] == cb.gamma and "gamma" not in state["model"]
    with np.load(tmp_path / "run" / BUFFER_FILE, allow_pickle=False) as data:
        header = json.loads(bytes(data["__header__"]).decode())
    assert "_gamma" not in header["state"] and "gamma" not in header["state"]
    state["gamma"] = state["model"]["gamma"] = 0.5  # an older checkpoint's copies, edited: never read back
    (tmp_path / "run" / STATE_FILE).write_text(json.dumps(state))
    fresh = make_model(env=dummy(horizons=(10,)), gamma=0.3)
    loaded, cb2 = load_run(tmp_path / "run", fresh, eval_env=FakeADSEnv(horizons=(6,)), recognizer=FakeRecognizer())
    assert loaded.gamma == loaded.replay_buffer.gamma == cb2.gamma == cb.gamma == 0.2 ** (1 / cb.k) != 0.5


def test_a_child_that_is_no_eval_event_callback_is_refused():
    from stable_baselines3.common.callbacks import StopTrainingOnRewardThreshold

    with pytest.raises(TypeError, match="not an EvalEventCallback.*learn\\(callback=\\[ads, yours\\]\\)"):
        ADSCallback(FakeRecognizer(k=2), callback_after_eval=StopTrainingOnRewardThreshold(1.0))
