"""ADSRewardWrapper: info contract, reward alignment, scaling, views, encoders, vec envs, errors."""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from ads_wrappers import ADSRewardWrapper, DemoSet, OTRewarder, RewardScale, UnclaimedRewardsError
from ads_wrappers.contract import INFO_KEY, PAYLOAD_KEYS, check_payload, claim_key, claim_rewards
from ads_wrappers.progress import ProgressRecognizer
from ads_wrappers.wrapper import UNCLAIMED_MESSAGE, demos_outside_bounds, resolve_metric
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
    with pytest.raises(TypeError, match="reward_scale"):  # the wrapper never scales: the learner's buffer does
        ADSRewardWrapper(PointReach(), demos, reward_scale=3.0)
    with pytest.raises(ValueError, match="finite positive"):
        RewardScale(value=-1.0)


def _episode_and_a_step(env):
    """One episode, then the first step of the next: where the unclaimed check runs."""
    *_, info = run_episode(env)
    env.reset(seed=1)
    env.step(env.action_space.sample())
    return info


def test_unclaimed_rewards_warn_once_raise_or_ignore(demos):
    env = ADSRewardWrapper(PointReach(horizon=5), demos)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        *_, info = run_episode(env)  # the episode's consumer may still claim it: no verdict yet
    assert isinstance(info[claim_key()], str)
    with pytest.warns(UserWarning, match=rf"no consumer of info\[{INFO_KEY!r}\].*ADSReplayBuffer.*ADSCallback.*README"):
        env.reset()
        env.step(env.action_space.sample())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        info = _episode_and_a_step(env)  # once only
        assert claim_key() not in info  # the token comes with the first episode only
        registered = ADSRewardWrapper(PointReach(horizon=5), demos)
        registered.register_consumer("my-loop")
        assert claim_key() not in _episode_and_a_step(registered)
        _episode_and_a_step(ADSRewardWrapper(PointReach(horizon=5), demos, on_unclaimed="ignore"))
    with pytest.raises(UnclaimedRewardsError, match="register_consumer"):
        _episode_and_a_step(ADSRewardWrapper(PointReach(horizon=5), demos, on_unclaimed="raise"))
    with pytest.raises(ValueError, match="on_unclaimed"):
        ADSRewardWrapper(PointReach(), demos, on_unclaimed="loud")


def test_a_consumer_claims_the_first_episode_through_its_token(demos):
    env = ADSRewardWrapper(PointReach(horizon=5), demos, on_unclaimed="raise")
    *_, info = run_episode(env)
    assert claim_rewards(info[claim_key()], "my-loop") and env.consumers == {"my-loop"}
    _episode_and_a_step(env)  # claimed: no UnclaimedRewardsError
    assert not claim_rewards("a token of another process", "x") and not claim_rewards(None, "x")
    other = ADSRewardWrapper(PointReach(horizon=5), demos)
    *_, other_info = run_episode(other)
    token = pickle.loads(pickle.dumps(other_info))[claim_key()]  # a plain string, as from a SubprocVecEnv worker
    assert token == other_info[claim_key()] != info[claim_key()]


def test_unclaimed_warning_names_the_subproc_false_alarm(demos):
    venv = SubprocVecEnv([lambda: ADSRewardWrapper(PointReach(horizon=3), demos)], start_method="fork")
    try:
        venv.reset()
        for _ in range(3):
            *_, infos = venv.step(np.zeros((1, 2), dtype=np.float32))
        assert not claim_rewards(infos[0][claim_key()], "ADSReplayBuffer")  # the wrapper lives in the worker
        venv.env_method("register_consumer", "ADSReplayBuffer")  # what the warning tells to do
        assert venv.get_attr("consumers") == [{"ADSReplayBuffer"}]
    finally:
        venv.close()
    assert "SubprocVecEnv" in UNCLAIMED_MESSAGE and "env_method('register_consumer'" in UNCLAIMED_MESSAGE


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
    from ads_wrappers.demo_checks import DemoValidationError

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
    assert rec.metric == "euclidean" and rec.max_k == 21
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


def test_demos_outside_the_observation_space_warn_naming_dims_and_distance(demos):
    space = PointReach().observation_space
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ADSRewardWrapper(PointReach(), demos)  # demos of this env: silent
    far = [d.copy() for d in demos]
    far[1][:, 0] = space.high[0] + 3.0 * (space.high[0] - space.low[0])  # dim 0 far above its bound
    with pytest.warns(UserWarning, match=r"outside the env's observation space in 1 of \d+ dims \(dim 0: .* beyond"):
        ADSRewardWrapper(PointReach(), far)
    assert demos_outside_bounds(far, space) is not None and demos_outside_bounds(demos, space) is None
    near = [d.copy() for d in demos]
    near[0][:, 1] = space.low[1] - 0.01 * (space.high[1] - space.low[1])  # within the 5 % margin
    assert demos_outside_bounds(near, space) is None
    half_open = gym.spaces.Box(np.array([0.0, -np.inf]), np.array([np.inf, np.inf]), dtype=np.float64)
    below = [np.array([[-2.0, -1e9], [1.0, 5.0]])]
    assert demos_outside_bounds(below, half_open).startswith("1 of 2 dims (dim 0: ")  # dim 1 has no bound


def test_metric_defaults_agree_and_auto_is_visible(demos):
    env = ADSRewardWrapper(PointReach(horizon=20), demos, on_unclaimed="ignore")
    assert env.metric == env.rewarder.metric == "euclidean"  # 'auto' on states
    assert OTRewarder(demos).metric == ProgressRecognizer(demos).metric == env.make_recognizer().metric == env.metric
    frames, _, info = run_episode(env, seed=5)
    np.testing.assert_array_equal(info[INFO_KEY]["costs"], OTRewarder(demos).compute(frames).costs)
    encoded = ADSRewardWrapper(PointReach(), demos, encoder=lambda x: np.asarray(x) * 2.0, on_unclaimed="ignore")
    assert encoded.metric == encoded.make_recognizer().metric == "cosine"  # 'auto' with an encoder
    assert resolve_metric("auto", 1, None) == "euclidean" and resolve_metric("auto", 3, None) == "cosine"
    with pytest.raises(ValueError, match="Unknown metric"):
        resolve_metric("manhattan", 1, None)


def test_env_reward_source_passes_the_envs_own_rewards(demos):
    """``reward="env"``: the payload's rewards are the env's own, step by step; the costs are the OT ones."""
    env = ADSRewardWrapper(PointReach(horizon=20), demos, reward="env", on_unclaimed="ignore")
    ot = ADSRewardWrapper(PointReach(horizon=20), demos, on_unclaimed="ignore")
    obs, _ = env.reset(seed=3)
    ot.reset(seed=3)
    env_rewards, done = [], False
    while not done:
        action = expert(obs)
        obs, placeholder, term, trunc, info = env.step(action)
        ot_info = ot.step(action)[4]
        assert placeholder == 0.0
        env_rewards.append(info["env_reward"])
        done = term or trunc
    ads = check_payload(info[INFO_KEY])
    np.testing.assert_array_equal(ads["rewards"], np.asarray(env_rewards, dtype=np.float32))
    assert np.ptp(env_rewards) > 0  # a real signal, not a constant
    np.testing.assert_array_equal(ads["costs"], ot_info[INFO_KEY]["costs"])  # the recognizer sees the same costs
    with pytest.raises(ValueError, match="needs the env's reward of each of the 3 steps"):
        env.relabel(np.zeros((4, 2), dtype=np.float32))


def test_an_observation_of_another_shape_is_named_at_the_step_that_returned_it(demos):
    class Shifty(PointReach):
        def step(self, action):
            obs, r, term, trunc, info = super().step(action)
            return (np.append(obs, 0.0) if self.t == 3 else obs), r, term, trunc, info

    env = ADSRewardWrapper(Shifty(horizon=20), demos, on_unclaimed="ignore")
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match=r"step 3 of the episode has shape \(5,\), the episode.s first \(4,\)"):
        env.step(np.zeros(2, dtype=np.float32))
