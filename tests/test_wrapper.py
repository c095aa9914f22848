"""ADSRewardWrapper: info contract, reward alignment, scaling, views, encoders, vec envs, errors."""

import pickle
import warnings

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from ads_wrappers import ADSRewardWrapper, DemoSet, OTRewarder, RewardScale, UnclaimedRewardsError
from ads_wrappers.contract import INFO_KEY, PAYLOAD_KEYS, check_payload
from tests.envs import PointReach, expert, expert_demos


def run_episode(env, policy=None, seed=0):
    obs, _ = env.reset(seed=seed)
    frames, rewards, done = [obs], [], False
    while not done:
        action = policy(obs) if policy else env.action_space.sample()
        obs, r, term, trunc, info = env.step(action)
        frames.append(obs)
        rewards.append(r)
        done = term or trunc
    return np.stack(frames), rewards, info


@pytest.fixture
def demos():
    return expert_demos(PointReach(horizon=20), n=4)


def test_check_env_passes(demos):
    check_env(ADSRewardWrapper(PointReach(), demos), skip_render_check=True)


def test_info_contract_and_alignment(demos):
    env = ADSRewardWrapper(PointReach(horizon=20), demos, on_unclaimed="ignore")
    frames, rewards, info = run_episode(env)
    assert rewards == [0.0] * 20  # placeholders during the episode
    ads = check_payload(info[INFO_KEY])
    assert (
        set(ads)
        == set(PAYLOAD_KEYS)
        == {"rewards", "demo_index", "demo_scores", "costs", "demo_lengths", "episode_length"}
    )
    assert ads["episode_length"] == 20 and ads["rewards"].shape == (20,) and ads["rewards"].dtype == np.float32
    assert ads["costs"].shape == (4, 21, 21) and ads["costs"].dtype == np.float64
    assert ads["demo_lengths"].tolist() == [21] * 4
    # transition t -> t+1 gets the (unscaled) reward of frame t+1 (all T+1 frames enter the OT)
    ref = OTRewarder(demos, metric="euclidean").compute(frames)
    np.testing.assert_allclose(ads["rewards"], ref.frame_rewards[1:], rtol=1e-5)
    assert ads["demo_index"] == ref.demo_index == int(np.argmax(ads["demo_scores"]))
    assert "success" in info and "env_reward" in info


def test_expert_gets_higher_reward_than_random(demos):
    env = ADSRewardWrapper(PointReach(horizon=20), demos, on_unclaimed="ignore")
    *_, expert_info = run_episode(env, expert, seed=11)
    *_, random_info = run_episode(env, seed=11)
    assert expert_info[INFO_KEY]["rewards"].sum() > random_info[INFO_KEY]["rewards"].sum()


def test_reward_scale_is_the_consumers_not_the_wrappers(demos):
    env = ADSRewardWrapper(PointReach(horizon=20), demos, on_unclaimed="ignore")
    assert not hasattr(env, "reward_scale") and not hasattr(env, "set_reward_scale")
    frames, _, info = run_episode(env, seed=3)
    scale = RewardScale(target=10.0)
    total = OTRewarder(demos, metric="euclidean").compute(frames).frame_rewards[1:].sum()  # reset frame excluded
    assert scale.fit(info[INFO_KEY]["rewards"]) == pytest.approx(10.0 / abs(total), rel=1e-5)
    assert float(scale(info[INFO_KEY]["rewards"]).sum(dtype=np.float64)) == pytest.approx(-10.0, rel=1e-6)
    *_, info2 = run_episode(env, seed=4)
    fitted = scale.value
    assert scale.fit(info2[INFO_KEY]["rewards"]) == fitted  # fixed by the first episode, as the reference
    clone = RewardScale()
    clone.load_state_dict(scale.state_dict())
    assert clone.value == fitted and RewardScale(value=2.5).fit(info2[INFO_KEY]["rewards"]) == 2.5
    with pytest.raises(TypeError, match="ADSReplayBuffer"):
        ADSRewardWrapper(PointReach(), demos, reward_scale=3.0)
    with pytest.raises(ValueError, match="finite positive"):
        RewardScale(value=-1.0)


def test_unclaimed_rewards_warn_once_raise_or_ignore(demos):
    env = ADSRewardWrapper(PointReach(horizon=5), demos)
    with pytest.warns(UserWarning, match=rf"no consumer of info\[{INFO_KEY!r}\].*ADSReplayBuffer.*ADSCallback.*README"):
        run_episode(env)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run_episode(env)  # once only
        registered = ADSRewardWrapper(PointReach(horizon=5), demos)
        registered.register_consumer("my-loop")
        run_episode(registered)
        run_episode(ADSRewardWrapper(PointReach(horizon=5), demos, on_unclaimed="ignore"))
    with pytest.raises(UnclaimedRewardsError, match="register_consumer"):
        run_episode(ADSRewardWrapper(PointReach(horizon=5), demos, on_unclaimed="raise"))
    with pytest.raises(ValueError, match="on_unclaimed"):
        ADSRewardWrapper(PointReach(), demos, on_unclaimed="loud")


def test_cost_view_and_encoder_module():
    """A separate cost view (image of the point) encoded by a torch module, cosine cost."""
    base = PointReach(horizon=10)
    views_of = []

    def view(env):
        return env.unwrapped._obs().astype(np.float32)[:2]  # any frame the env can produce

    demos_obs = expert_demos(PointReach(horizon=10), n=3)
    for d in demos_obs:
        views_of.append(d[:, :2].astype(np.float32))
    demos = DemoSet.from_arrays(demos_obs, cost_views=views_of)
    encoder = torch.nn.Sequential(torch.nn.Linear(2, 8), torch.nn.Tanh())
    calls = []
    encoder.register_forward_hook(lambda m, i, o: calls.append((i[0].shape, torch.is_grad_enabled())))
    env = ADSRewardWrapper(base, demos, cost_view=view, encoder=encoder)
    assert env.metric == "cosine" and len(calls) == 3  # demo features once, at construction
    _, _, info = run_episode(env)
    assert info[INFO_KEY]["rewards"].shape == (10,)
    assert calls[-1] == ((11, 2), False)  # whole episode in one batch, no grad


def test_cost_view_needs_demo_views(demos):
    with pytest.raises(ValueError, match="no cost_views"):
        ADSRewardWrapper(PointReach(), demos, cost_view=lambda env: np.zeros(2))


def test_image_observations(demos):
    image_demos = expert_demos(PointReach(horizon=12, image=True), n=3)
    env = ADSRewardWrapper(PointReach(horizon=12, image=True), image_demos)
    assert env.metric == "cosine"
    _, _, info = run_episode(env)
    assert np.isfinite(info[INFO_KEY]["rewards"]).all()


def test_bad_demos_and_observations(demos):
    from ads_wrappers.demos import DemoValidationError

    with pytest.raises(DemoValidationError):
        ADSRewardWrapper(PointReach(), [d[:, :3] for d in demos])  # wrong shape for the env
    with pytest.raises(DemoValidationError):
        ADSRewardWrapper(PointReach(), [])
    env = ADSRewardWrapper(PointReach(horizon=5), demos)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())
    env.reset(seed=0)
    env.unwrapped.pos[:] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="metric"):
        ADSRewardWrapper(PointReach(), demos, metric="l1")


def test_make_recognizer_uses_same_features(demos):
    env = ADSRewardWrapper(PointReach(horizon=20), demos)
    rec = env.make_recognizer(rule="paper")
    assert rec.metric == "euclidean" and rec.horizon == 21
    _, _, info = run_episode(env, expert)
    k = rec.update([info[INFO_KEY]["costs"]])
    assert k == 2


def make_wrapped(demos):
    return ADSRewardWrapper(PointReach(horizon=15), demos)


@pytest.mark.parametrize("vec_cls", [DummyVecEnv, SubprocVecEnv])
def test_vec_envs(demos, vec_cls):
    short = [d[:16] for d in demos]
    vec = make_vec_env(
        make_wrapped,
        n_envs=2,
        env_kwargs={"demos": short},
        vec_env_cls=vec_cls,
        vec_env_kwargs={"start_method": "spawn"} if vec_cls is SubprocVecEnv else None,
    )
    vec.seed(0)
    vec.reset()
    ended = 0
    for _ in range(15):
        _, rewards, dones, infos = vec.step(np.zeros((2, 2), dtype=np.float32))
        assert (rewards == 0).all()
        for done, info in zip(dones, infos):
            if done:
                ended += 1
                assert info[INFO_KEY]["rewards"].shape == (15,)
    assert ended == 2
    vec.close()


def test_picklable(demos):
    env = ADSRewardWrapper(PointReach(), demos)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.num_demos == 4 and clone.metric == "euclidean"


def test_shared_rewarder_one_copy_same_payloads(demos):
    """Wrappers of one run share the demo features through ``rewarder=`` and relabel exactly alike."""
    first = ADSRewardWrapper(PointReach(), demos, on_unclaimed="ignore")
    second = ADSRewardWrapper(PointReach(), demos, on_unclaimed="ignore", rewarder=first.rewarder)
    alone = ADSRewardWrapper(PointReach(), demos, on_unclaimed="ignore")
    assert second.rewarder is first.rewarder
    for feats in (first.demo_features, second.demo_features):
        assert all(np.shares_memory(f, first.rewarder.demo_features.numpy()) for f in feats)
    action = np.full(alone.action_space.shape, 0.5, dtype=np.float32)
    _, _, info_shared = run_episode(second, policy=lambda obs: action, seed=3)
    _, _, info_alone = run_episode(alone, policy=lambda obs: action, seed=3)
    for key in ("rewards", "costs", "demo_scores"):
        np.testing.assert_array_equal(info_shared[INFO_KEY][key], info_alone[INFO_KEY][key])
    with pytest.raises(ValueError, match="shared rewarder"):
        ADSRewardWrapper(PointReach(), demos[:2], rewarder=first.rewarder)
