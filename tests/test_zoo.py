"""RL Zoo end to end: ``rl_zoo3.train`` in-process on the shipped YAML (tiny budgets), training and ``-optimize``."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rl_zoo3")
pytest.importorskip("mujoco")
yaml = pytest.importorskip("yaml")

from stable_baselines3 import TD3  # noqa: E402

from ads_wrappers.demos import DemoSet  # noqa: E402
from sb3_integration.zoo import SUMMARY_FILE  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "zoo"
ENV = "Reacher-v5"


@pytest.fixture(scope="module")
def demos_path(tmp_path_factory) -> Path:
    from examples.zoo.reacher_demos import record

    return record(2).save(tmp_path_factory.mktemp("demos") / "reacher.npz")


def _config(tmp_path: Path, demos: Path, **callback: object) -> Path:
    """The shipped YAML with tiny budgets, absolute demos and ``callback`` keywords overridden."""
    params = yaml.safe_load((EXAMPLES / "ads_td3.yml").read_text())[ENV]
    params.update(learning_starts=100, batch_size=32, buffer_size=2000, policy_kwargs="dict(net_arch=[16])")
    params["env_wrapper"][0]["sb3_integration.zoo.ADSZooWrapper"]["demos"] = str(demos)
    cb = params["callback"][0]["sb3_integration.zoo.ADSZooCallback"]
    cb.update(eval_freq=100, n_eval_episodes=2, verbose=0, **callback)
    path = tmp_path / "ads_td3.yml"
    path.write_text(yaml.safe_dump({ENV: params}))
    return path


def _zoo(monkeypatch, *args: str) -> None:
    from rl_zoo3.train import train

    env = [] if "--env" in args else ["--env", ENV]
    argv = ["train", "--algo", "td3", *env, "--seed", "0", "--device", "cpu", "--num-threads", "1", *args]
    monkeypatch.setattr(sys, "argv", argv)
    train()


def _run_dir(tmp_path: Path) -> Path:
    (run,) = (tmp_path / "logs" / "td3").glob(f"{ENV}_*")
    return run


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_zoo_trains_td3_with_ads_rewards_and_reference_updates(tmp_path, demos_path, monkeypatch, capsys):
    conf = _config(tmp_path, demos_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _zoo(monkeypatch, "-conf", str(conf), "--gym-packages", "sb3_integration.zoo", "-n", "300",
             "-f", str(tmp_path / "logs"), "--eval-freq", "150", "--eval-episodes", "1")  # fmt: skip
    assert not [w for w in caught if "no consumer" in str(w.message)]  # the Zoo's EvalCallback env included
    run = _run_dir(tmp_path)
    state = json.loads((run / SUMMARY_FILE).read_text())
    buffer = state["buffer"]
    assert buffer["n_ready"] == 300 and buffer["n_relabelled_episodes"] == 6  # 6 Reacher episodes of 50 steps
    assert buffer["ready_nonzero_rewards"] > 250 and buffer["reward_scale"] is not None  # OT rewards, not zeros
    assert state["update_mode"] == "eval" and state["n_evals"] == 3 and state["n_updates"] == 3
    alpha = state["recognizer_kwargs"]["alpha"]
    assert state["gamma"] == pytest.approx(alpha ** (1 / state["k"])) and state["gamma"] != 0.99
    assert buffer["gamma"] == state["gamma"]
    model = TD3.load(run / f"{ENV}.zip", device="cpu")
    assert model.gamma == pytest.approx(state["gamma"])  # the Zoo saved the ADS discount
    out = capsys.readouterr().out
    assert "| ads/" in out and "progress_k" in out and "| eval/" in out  # SB3's table: a section, then its keys


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_zoo_paper_rule_updates_from_training_episodes(tmp_path, demos_path, monkeypatch):
    conf = _config(tmp_path, demos_path, rule="paper", alpha=0.3, lam=0.8)
    _zoo(monkeypatch, "-conf", str(conf), "--gym-packages", "sb3_integration.zoo", "-n", "200",
         "-f", str(tmp_path / "logs"))  # fmt: skip
    state = json.loads((_run_dir(tmp_path) / SUMMARY_FILE).read_text())
    assert state["update_mode"] == "episodes" and state["n_evals"] == 0
    assert state["n_updates"] == state["n_train_episodes"] == 4
    assert state["recognizer_kwargs"] == {"rule": "paper", "alpha": 0.3, "lam": 0.8}
    assert state["gamma"] == pytest.approx(0.3 ** (1 / state["k"]))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_zoo_optimize_tunes_ads_alpha_and_lambda(tmp_path, demos_path, monkeypatch):
    conf = _config(tmp_path, demos_path, save_path=str(tmp_path / "last_trial"))
    _zoo(monkeypatch, "-conf", str(conf), "--gym-packages", "sb3_integration.zoo_tune", "-n", "150",
         "-f", str(tmp_path / "logs"), "-optimize", "--n-trials", "2", "--n-jobs", "1", "--sampler", "random",
         "--pruner", "none", "--n-evaluations", "1", "--eval-episodes", "1", "--no-optim-plots")  # fmt: skip
    (report,) = (tmp_path / "logs" / "td3").glob("report_*.csv")
    import pandas as pd

    trials = pd.read_csv(report)
    assert len(trials) == 2 and {"params_ads_alpha", "params_ads_lam"} <= set(trials.columns)
    assert trials["state"].eq("COMPLETE").all() and np.isfinite(trials["value"]).all()
    last = json.loads((tmp_path / "last_trial" / SUMMARY_FILE).read_text())  # the second trial's callback
    assert last["recognizer_kwargs"]["alpha"] == pytest.approx(trials["params_ads_alpha"].iloc[-1])
    assert last["recognizer_kwargs"]["lam"] == pytest.approx(trials["params_ads_lam"].iloc[-1])
    assert last["recognizer_kwargs"]["alpha"] != 0.2  # not the YAML's value


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_zoo_metaworld_yaml_runs_with_env_kwargs(tmp_path, monkeypatch):
    pytest.importorskip("metaworld")
    from ads_wrappers.envs import expert_policy, make_metaworld_env

    env = make_metaworld_env("reach-v3")
    demos = DemoSet.from_policy(env, expert_policy("reach-v3"), 2, seed=0, progress=False).save(tmp_path / "d.npz")
    env.close()
    env_id = "ADS/MetaWorld-v0"
    params = yaml.safe_load((EXAMPLES / "ads_td3_metaworld.yml").read_text())[env_id]
    params.update(learning_starts=50, batch_size=16, buffer_size=1000, policy_kwargs="dict(net_arch=[16])")
    params["env_wrapper"][0]["sb3_integration.zoo.ADSZooWrapper"]["demos"] = str(demos)
    params["callback"][0]["sb3_integration.zoo.ADSZooCallback"].update(eval_freq=64, n_eval_episodes=1, verbose=0)
    conf = tmp_path / "mw.yml"
    conf.write_text(yaml.safe_dump({env_id: params}))
    # The Zoo (2.9.2) gives the YAML's env_kwargs to the training envs only: its EvalCallback env needs the flag.
    _zoo(monkeypatch, "--env", env_id, "-conf", str(conf), "--gym-packages", "sb3_integration.zoo", "-n", "128",
         "-f", str(tmp_path / "logs"), "--eval-env-kwargs", "task:'reach-v3'", "obs_type:'state'")  # fmt: skip
    (run,) = (tmp_path / "logs" / "td3").glob("ADS-MetaWorld-v0_*")
    state = json.loads((run / SUMMARY_FILE).read_text())
    assert state["demo_horizon"] == 63 and state["n_evals"] == 2 and state["n_updates"] == 2
    assert state["buffer"]["n_relabelled_episodes"] == 2 and state["buffer"]["ready_nonzero_rewards"] > 100
    assert state["gamma"] == pytest.approx(0.2 ** (1 / state["k"]))


def test_zoo_wrapper_reads_demos_once_and_shares_the_features(demos_path):
    import gymnasium as gym

    from sb3_integration.zoo import ADSZooWrapper

    first = ADSZooWrapper(gym.make(ENV), demos=str(demos_path))
    second = ADSZooWrapper(gym.make(ENV), demos=str(demos_path), on_unclaimed="ignore")
    assert first.rewarder is second.rewarder and first.metric == "euclidean"
    assert second.zoo_kwargs["on_unclaimed"] == "ignore" and second.zoo_env_spec.max_episode_steps == 50
    assert ADSZooWrapper(gym.make(ENV), demos=str(demos_path), metric="cosine").rewarder is not first.rewarder
    with pytest.raises(FileNotFoundError, match="ads-demos"):
        ADSZooWrapper(gym.make(ENV), demos="no/such/demos.npz")


def test_zoo_callback_takes_yaml_values():
    from ads_wrappers.schedules import ConstantGamma
    from sb3_integration.zoo import ADSZooCallback

    callback = ADSZooCallback(rule="paper", alpha="0.3", lam=0.85, schedule="gamma0.95", eval_freq=500.0)
    assert (
        callback.update_mode == "episodes" and callback.evaluation.env is None and callback.evaluation.eval_freq == 500
    )
    assert callback.discount.recognizer_kwargs == {"rule": "paper", "alpha": 0.3, "lam": 0.85}
    assert isinstance(callback.discount.schedule, ConstantGamma) and callback.discount.schedule.spec()["gamma"] == 0.95
    assert ADSZooCallback().update_mode == "eval"  # the reference rule: its evaluation env comes at training start


def test_tuned_trial_params_convert_back_to_buffer_overrides():
    from rl_zoo3 import hyperparams_opt

    from sb3_integration.zoo import register_ads_tuning

    register_ads_tuning(["td3"])
    register_ads_tuning(["td3"])  # idempotent: wrapped once
    params = {"one_minus_gamma": 0.01, "batch_size_pow": 5, "learning_rate": 1e-3, "train_freq": 1, "tau": 0.005,
              "noise_type": None, "noise_std": 0.1, "net_arch": "small", "ads_alpha": 0.1, "ads_lam": 0.8}  # fmt: skip
    converted = hyperparams_opt.HYPERPARAMS_CONVERTER["td3"](params)
    assert converted["replay_buffer_kwargs"] == {"ads_overrides": {"alpha": 0.1, "lam": 0.8}}
    assert "ads_alpha" not in converted and converted["batch_size"] == 32
