"""Runs that fail loudly: divergence stops training, the final policy is always evaluated, one writer per
run directory, sweep children die with the sweep, a reset step counter after load_run is announced."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from ads_wrappers import ADSRewardWrapper, NonFiniteActionError
from examples.common import FAILED_FILE, RunDirLocked, lock_run_dir, read_eval_csv
from sb3_integration.callback import ADSCallback
from sb3_integration.guards import DivergedError, DivergenceGuard, first_non_finite
from sb3_integration.persistence import load_run, save_run
from tests.test_e2e_training import PointMass, expert_demos, make_td3
from tests.test_resume import make_venv


@pytest.fixture(scope="module")
def demos():
    return expert_demos()


class PoisonActor(BaseCallback):
    """Sets one actor weight to NaN at step ``at`` (what a learning rate of inf does after one update)."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at:
            with th.no_grad():
                next(self.model.actor.parameters()).view(-1)[0] = float("nan")
        return True


def test_first_non_finite_names_the_culprit():
    assert first_non_finite({"a": np.ones(3), "b": th.tensor([1.0, float("inf")])}) == "b"
    assert first_non_finite([("x", 1.0), ("y", float("nan"))]) == "y"
    assert first_non_finite({"a": np.zeros(2), "b": th.zeros(2)}) is None


def test_nan_weights_stop_training_before_the_next_evaluation(demos):
    model = make_td3(make_venv(demos, 1), learning_starts=20)
    evals = []

    class Counting(ADSCallback):
        def evaluate(self, final=False):
            evals.append(self.num_timesteps)
            return super().evaluate(final)

    ads = Counting(eval_env=ADSRewardWrapper(PointMass(), demos), eval_freq=40, n_eval_episodes=1)
    # the ADS wrapper refuses the NaN action before the env sees it (PointMass would turn it into NaN states)
    with pytest.raises(NonFiniteActionError, match="the policy diverged .* lower the learning rate"):
        model.learn(200, callback=CallbackList([DivergenceGuard(), PoisonActor(at=30), ads]))
    assert evals == []  # the NaN policy was never evaluated (first evaluation due at step 40)


class ActionBlind(gym.Env):
    """Ignores its actions (as MuJoCo clamps a NaN control with only a warning): only the guard can tell."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):
        return np.zeros(3, np.float32), 0.0, False, False, {}


def test_the_guard_stops_at_the_first_nan_action_of_an_env_that_ignores_it():
    from stable_baselines3 import TD3

    model = TD3("MlpPolicy", ActionBlind(), learning_starts=10, policy_kwargs=dict(net_arch=[8]), seed=0)
    with pytest.raises(DivergedError, match=r"diverged at step 3\d: the action the policy chose is not finite"):
        model.learn(100, callback=CallbackList([DivergenceGuard(), PoisonActor(at=30)]))


def test_nan_parameters_are_found_at_the_periodic_check(demos):
    guard = DivergenceGuard(check_freq=5)
    model = make_td3(make_venv(demos, 1), learning_starts=1000)  # no update: actions come from noise only
    model.learn(10, callback=guard)
    with th.no_grad():
        next(model.critic.parameters()).view(-1)[0] = float("inf")
    with pytest.raises(DivergedError, match="parameter critic"):
        model.learn(10, callback=guard, reset_num_timesteps=False)
    with pytest.raises(ValueError, match="check_freq"):
        DivergenceGuard(check_freq=0)


def test_the_final_policy_is_evaluated_whatever_eval_freq(demos):
    model = make_td3(make_venv(demos, 1), learning_starts=20)
    ads = ADSCallback(eval_env=ADSRewardWrapper(PointMass(), demos), eval_freq=5000, n_eval_episodes=1)
    model.learn(60, callback=ads)
    assert (
        ads.evaluation.n_evals == 1 and ads.evaluation.last_eval_step == 60
    )  # eval_freq never reached: evaluated at the end
    model.learn(40, callback=ads, reset_num_timesteps=False)
    assert ads.evaluation.n_evals == 2 and ads.evaluation.last_eval_step == 100
    off = ADSCallback(eval_env=ADSRewardWrapper(PointMass(), demos), eval_freq=5000, eval_at_end=False)
    make_td3(make_venv(demos, 1), learning_starts=20).learn(30, callback=off)
    assert off.evaluation.n_evals == 0


def test_a_reset_step_counter_after_load_run_is_announced_and_evaluations_go_on(tmp_path, demos):
    model = make_td3(make_venv(demos, 1), learning_starts=20)
    ads = ADSCallback(eval_env=ADSRewardWrapper(PointMass(), demos), eval_freq=50, n_eval_episodes=1)
    model.learn(120, callback=ads)
    run = save_run(tmp_path / "run", model, ads)
    model2, ads2 = load_run(run, make_td3(make_venv(demos, 1), learning_starts=20),
                            eval_env=ADSRewardWrapper(PointMass(), demos))  # fmt: skip
    n = ads2.evaluation.n_evals
    with pytest.warns(UserWarning, match="reset_num_timesteps=False"):
        model2.learn(60, callback=ads2)  # SB3's default resets num_timesteps to 0
    assert ads2.evaluation.n_evals == n + 2  # at step 50 of the new count, and the final policy at 60


def test_one_writer_per_run_directory(tmp_path):
    with lock_run_dir(tmp_path / "run"):
        with pytest.raises(RunDirLocked, match=f"PID {os.getpid()}"):
            with lock_run_dir(tmp_path / "run"):
                pass
    with lock_run_dir(tmp_path / "run"):  # released on exit
        pass
    # a writer killed with -9 leaves no stale lock behind
    code = (
        "from examples.common import lock_run_dir\n"
        f"with lock_run_dir({str(tmp_path / 'k')!r}):\n print('held', flush=True)\n input()"
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "held"
    with pytest.raises(RunDirLocked, match=f"PID {child.pid}"):
        with lock_run_dir(tmp_path / "k"):
            pass
    child.kill()
    child.wait()
    with lock_run_dir(tmp_path / "k"):
        pass


def test_a_child_dies_with_its_parent_even_by_kill_9(tmp_path):
    """The sweep's parent -> examples.train child link: the grandchild here plays examples.train."""
    pid_file = tmp_path / "child.pid"
    parent = textwrap.dedent(f"""
        import os, subprocess, sys, time
        from examples.common import DIE_WITH_PARENT_ENV
        env = dict(os.environ, **{{DIE_WITH_PARENT_ENV: str(os.getpid())}})
        code = ("import os, time; from examples.common import die_with_parent; "
                "die_with_parent(int(os.environ[%r])); "
                "open(%r, 'w').write(str(os.getpid())); time.sleep(60)" % (DIE_WITH_PARENT_ENV, {str(pid_file)!r}))
        subprocess.Popen([sys.executable, "-c", code], env=env)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", parent], cwd=os.getcwd())
    deadline = time.time() + 30
    while not (pid_file.is_file() and pid_file.read_text()) and time.time() < deadline:
        time.sleep(0.05)
    child_pid = int(pid_file.read_text())
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 10
    while time.time() < deadline:
        try:
            os.kill(child_pid, 0)
        except ProcessLookupError:
            break
        try:  # reap it if it was re-parented to us (it is not our child: ignore)
            os.waitpid(child_pid, os.WNOHANG)
        except ChildProcessError:
            pass
        time.sleep(0.05)
    else:
        os.kill(child_pid, signal.SIGKILL)
        pytest.fail("the child outlived its parent")


def test_cli_a_diverged_run_exits_1_and_is_marked_failed(tmp_path, capsys):
    from examples.train import main as train_main
    from tests.test_train_cli import _state_args

    argv = _state_args(tmp_path, "--lr", "1e30", "--learning-starts", "64", frames=512)
    with pytest.raises(SystemExit) as info:
        train_main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 1 and "run failed" in err and "diverged" in err and "Traceback" not in err
    directory = tmp_path / "runs" / "door-unlock-v3" / "ot-ads" / "seed1"
    failed = json.loads((directory / FAILED_FILE).read_text())
    assert "not finite" in failed["reason"] and 64 < failed["frames"] <= 512
    rows = read_eval_csv(directory / "eval.csv") if (directory / "eval.csv").is_file() else []
    assert all(r["frames"] <= failed["frames"] for r in rows)  # nothing evaluated after the divergence
    with pytest.raises(SystemExit) as info:  # a resume would diverge again: refused, with the way out
        train_main([*argv, "--resume"])
    assert info.value.code == 2 and "--overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the parser refuses inf outright
        train_main([*argv, "--lr", "inf"])
    assert "finite number > 0" in capsys.readouterr().err
