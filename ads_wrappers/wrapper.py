"""``ADSRewardWrapper``: relabels every episode with proxy rewards (OT, goal, LIS, ...) against demos."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Literal, cast

import gymnasium as gym
import numpy as np
import torch

from ads_wrappers.contract import INFO_KEY, ADSPayload, claim_key, make_payload, offer_claim
from ads_wrappers.costs import METRICS, Metric
from ads_wrappers.demos import DemoSet
from ads_wrappers.ot import OTRewarder
from ads_wrappers.rewards import RewardSource, make_reward_source

if TYPE_CHECKING:
    from ads_wrappers.progress import ProgressRecognizer

FeatureEncoder = Callable[[np.ndarray], Any]
CostView = Callable[[gym.Env], np.ndarray]
OnUnclaimed = Literal["warn", "raise", "ignore"]
_ON_UNCLAIMED = ("warn", "raise", "ignore")

UNCLAIMED_MESSAGE = (
    "ADSRewardWrapper: an episode ended but no consumer of info[{key!r}] is registered, so the learner "
    "sees only the placeholder reward 0.0 and trains on nothing. With Stable-Baselines3 use "
    "replay_buffer_class=sb3_integration.ADSReplayBuffer and callback=sb3_integration.ADSCallback(...) "
    "(it registers itself); in your own loop read info[{key!r}]['rewards'] at episode end and call "
    "wrapper.register_consumer('my-loop') (or pass on_unclaimed='ignore'). See the README. A false alarm "
    "only if the rewards are read in another process than this wrapper's (ADSReplayBuffer without "
    "ADSCallback claims them itself in a DummyVecEnv, but cannot reach SubprocVecEnv workers): register "
    "there with vec_env.env_method('register_consumer', 'ADSReplayBuffer')."
)


class UnclaimedRewardsError(RuntimeError):
    """An episode ended and nobody consumes the relabelled rewards (``on_unclaimed="raise"``)."""


class NonFiniteActionError(ValueError):
    """``step`` got an action holding NaN or inf: the policy that chose it diverged (or its input did)."""


def encode_frames(
    encoder: FeatureEncoder | torch.nn.Module | None, frames: np.ndarray, batch_size: int = 64
) -> np.ndarray:
    """Features ``(n, d)`` of a stack of frames ``(n, *shape)``, batched and without gradients.

    :param encoder: ``None`` (identity: flattened frames), an object with ``encode(batch, batch_size)``,
        a ``torch.nn.Module`` (fed float32 tensors on its device; integer frames are cast, not scaled)
        or any callable mapping a numpy batch to a ``(B, d)`` array or tensor
    :param frames: frames to encode
    :param batch_size: frames per encoder call
    """
    frames = np.asarray(frames)
    if encoder is None:
        return frames.reshape(len(frames), -1).astype(np.float32, copy=False)
    encode = getattr(encoder, "encode", None)
    if encode is not None:
        return np.asarray(encode(frames, batch_size=batch_size), dtype=np.float32)
    outs = []
    device = None
    if isinstance(encoder, torch.nn.Module):
        param = next(iter(encoder.parameters()), None)
        device = param.device if param is not None else torch.device("cpu")
    with torch.no_grad():
        for start in range(0, len(frames), batch_size):
            batch = frames[start : start + batch_size]
            if isinstance(encoder, torch.nn.Module):  # fed tensors on its device
                tensor = torch.as_tensor(batch, device=device)
                out = encoder(tensor if tensor.is_floating_point() else tensor.float())
            else:
                out = encoder(batch)
            if isinstance(out, torch.Tensor):
                out = out.detach().float().cpu().numpy()
            outs.append(np.asarray(out, dtype=np.float32).reshape(min(batch_size, len(frames) - start), -1))
    return np.concatenate(outs)


def resolve_metric(metric: str, frame_ndim: int, encoder: object | None) -> Metric:
    """The cost metric ``"auto"`` stands for: euclidean for vector frames (``frame_ndim == 1``) without an
    encoder (the reference code on states), cosine otherwise (its choice for ResNet features); other
    values are checked and returned."""
    if metric == "auto":
        metric = "euclidean" if frame_ndim == 1 and encoder is None else "cosine"
    if metric not in METRICS:
        raise ValueError(f"Unknown metric {metric!r}: use 'auto' or one of {METRICS}.")
    return cast(Metric, metric)  # one of METRICS


def demos_outside_bounds(observations: Sequence[np.ndarray], space: gym.spaces.Box, margin: float = 0.05) -> str | None:
    """A description of the dims where demo observations pass the space's finite bounds by more than
    ``margin`` of the bound's range (of ``max(|bound|, 1)`` where only one side is finite), else ``None``."""
    low = np.asarray(space.low, dtype=np.float64).reshape(-1)
    high = np.asarray(space.high, dtype=np.float64).reshape(-1)
    flat = [np.asarray(o).reshape(len(o), -1) for o in observations]  # no copy of (pixel) demos
    lowest = np.min([f.min(axis=0) for f in flat], axis=0).astype(np.float64)
    highest = np.max([f.max(axis=0) for f in flat], axis=0).astype(np.float64)
    both = np.isfinite(low) & np.isfinite(high)
    with np.errstate(invalid="ignore"):  # inf - inf where a side is unbounded: no bound there
        scale = np.where(both, high - low, np.maximum(np.abs(np.where(np.isfinite(low), low, high)), 1.0))
        beyond = np.fmax(
            np.where(np.isfinite(low), low - lowest, 0.0), np.where(np.isfinite(high), highest - high, 0.0)
        )
    bad = np.flatnonzero(beyond > margin * scale)
    if not bad.size:
        return None
    worst = bad[np.argsort(-beyond[bad] / scale[bad])][:5]
    parts = [
        f"dim {d}: demos span [{lowest[d]:.4g}, {highest[d]:.4g}], bounds [{low[d]:.4g}, {high[d]:.4g}], "
        f"{beyond[d]:.4g} beyond"
        for d in worst
    ]
    return f"{bad.size} of {low.size} dims ({'; '.join(parts)}{'; ...' if bad.size > len(worst) else ''})"


def _check_finite(array: np.ndarray, what: str) -> None:
    if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
        raise ValueError(
            f"{what} contains NaN or inf: the OT reward is undefined. Fix the environment or encoder "
            "output (e.g. clip or sanitise observations) before wrapping it."
        )


def _check_on_unclaimed(on_unclaimed: str) -> None:
    """Raise a ``ValueError`` unless ``on_unclaimed`` is ``"warn"``, ``"raise"`` or ``"ignore"``."""
    if on_unclaimed not in _ON_UNCLAIMED:
        raise ValueError(f"on_unclaimed must be one of {_ON_UNCLAIMED}, got {on_unclaimed!r}.")


def _check_box_space(space: gym.spaces.Space) -> gym.spaces.Box:
    """``space`` if the env's observation space is a ``Box`` (the frames OT compares), else a ``TypeError``."""
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(
            f"ADSRewardWrapper needs a Box observation space, got {space}: flatten "
            "dict observations first (gymnasium.wrappers.FlattenObservation)."
        )
    return space


def _demo_cost_frames(
    demos: DemoSet | Sequence[np.ndarray], space: gym.spaces.Box, cost_view: CostView | None
) -> tuple[DemoSet, list[np.ndarray]]:
    """The demos as a :class:`DemoSet` and the frames of theirs that the cost compares.

    Without ``cost_view`` those are the observations, validated against ``space`` (a warning names the
    dims where they pass its bounds, see :func:`demos_outside_bounds`); with it, the demos' cost views,
    which must exist.
    """
    if not isinstance(demos, DemoSet):
        demos = DemoSet.from_arrays(list(demos))
    if cost_view is not None:
        if demos.cost_views is None:
            raise ValueError(
                "cost_view is set but the demos have no cost_views: record the demos with the same "
                "cost_view (DemoSet.from_policy(..., cost_view=...)) or drop cost_view."
            )
        return demos, demos.cost_views
    demos.validate(space)
    outside = demos_outside_bounds(demos.observations, space)
    if outside is not None:
        warnings.warn(
            f"ADSRewardWrapper: the demo observations lie outside the env's observation space in {outside}. "
            "Were the demos recorded in this env, with the same observation wrappers (scaling, "
            "normalisation)? Rewards from such demos measure distances the agent cannot close.",
            UserWarning,
            stacklevel=3,  # the caller of ADSRewardWrapper(...)
        )
    return demos, demos.observations


def _check_shared_rewarder(rewarder: OTRewarder, num_demos: int, metric: Metric) -> None:
    """Raise a ``ValueError`` unless a shared rewarder holds as many demos as the wrapper, with its metric."""
    if rewarder.num_demos != num_demos or rewarder.metric != metric:
        raise ValueError(
            f"The shared rewarder has {rewarder.num_demos} demos and the {rewarder.metric!r} metric, this "
            f"wrapper {num_demos} demos and {metric!r}: share it only between wrappers of the same "
            "demos, encoder and cost input."
        )


class ADSRewardWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replaces the env's reward with proxy rewards against expert demos, computed per episode.

    During an episode every step returns the placeholder reward ``0.0`` and keeps the frame (the
    observation, or ``cost_view(env)`` when given). On the step that ends the episode
    (``terminated or truncated``) the whole episode is encoded in one batch, its float64 costs against
    every demo are computed in one product, the reward source (``reward``: OT by default, one batched
    Sinkhorn call over all demos; see :mod:`ads_wrappers.rewards`) turns them into per-frame rewards,
    and ``info["ads"]`` receives the payload of
    :mod:`ads_wrappers.contract`: the *unscaled* ``rewards`` (transition ``t -> t+1`` gets the reward
    of frame ``t+1``), ``demo_index``, ``demo_scores``, ``costs``, ``demo_lengths`` and
    ``episode_length``. Every step's ``info["env_reward"]`` keeps the env's own reward; the env's
    other info keys (e.g. ``success``) pass through.

    The wrapper keeps no reward scale: the consumer owns one :class:`~ads_wrappers.scale.RewardScale`
    (in Stable-Baselines3 the ``ADSReplayBuffer`` does). A consumer registers with
    :meth:`register_consumer` (``ADSCallback`` does so at training start; ``ADSReplayBuffer`` claims the
    first episode's payload through its token, :func:`~ads_wrappers.contract.claim_rewards`, when it runs
    in this process); otherwise the first step after the first episode ended warns (``on_unclaimed``),
    because a learner reading only the step reward would train on zeros.

    Demo observations that pass the observation space's finite bounds by more than 5 % of their range
    (demos recorded in another env, or scaled differently) warn once, naming the dims and how far.

    Truncation curricula: after :meth:`set_horizon` ``(L)`` every episode that takes its first step afterwards ends
    (``truncated=True``) after ``L`` agent steps, unless the env ends it earlier, and its rewards come
    from the demos truncated to their first ``L + 1`` frames (the reset frame and ``L`` more). The
    payload's ``costs`` stay against the full demos, so a progress recognizer reading them is
    unaffected. ``set_horizon(None)`` restores the full horizon.

    Your own loop, with the reward scale of the reference code:

    >>> import gymnasium as gym
    >>> import numpy as np
    >>> from ads_wrappers import ADSRewardWrapper, RewardScale
    >>> demos = [np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])] * 2
    >>> env = ADSRewardWrapper(gym.make("Pendulum-v1", max_episode_steps=3), demos)
    >>> env.register_consumer("my-loop")
    >>> scale = RewardScale(target=10.0)
    >>> obs, info = env.reset(seed=0)
    >>> done = False
    >>> while not done:
    ...     obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    ...     done = terminated or truncated
    >>> reward, sorted(info["ads"])
    (0.0, ['costs', 'demo_index', 'demo_lengths', 'demo_scores', 'episode_length', 'rewards'])
    >>> ads = info["ads"]
    >>> ads["episode_length"], ads["rewards"].shape, ads["costs"].shape
    (3, (3,), (2, 4, 3))
    >>> scale.fit(ads["rewards"]) is not None, round(float(scale(ads["rewards"]).sum()), 4)
    (True, -10.0)

    :param env: any env with a ``Box`` observation space (vectors or images)
    :param demos: the expert demos (a :class:`DemoSet` or a list of ``(T_i, *obs_shape)`` arrays)
    :param encoder: features for the cost: ``None`` (identity), a callable or ``torch.nn.Module``
        mapping a batch of frames to ``(B, d)``; demo features are computed once, here
    :param cost_view: optional ``cost_view(env) -> frame`` called after reset and every step (e.g. a
        224 px render); then ``demos.cost_views`` are encoded instead of ``demos.observations``
    :param metric: ``"cosine"``, ``"euclidean"`` or ``"auto"`` (euclidean for vector frames without
        an encoder, as the reference code on states and the default of ``OTRewarder`` and
        ``ProgressRecognizer``; cosine otherwise, as the reference code on ResNet features, so giving an
        ``encoder`` switches ``"auto"`` to cosine). The resolved metric is :attr:`metric`.
    :param epsilon: Sinkhorn regularisation (reference 0.01)
    :param n_iters: Sinkhorn iterations (reference 100)
    :param device: torch device for the encoder and OT
    :param encode_batch_size: frames per encoder call
    :param info_key: key of the episode summary in ``info``
    :param on_unclaimed: with no registered consumer at the first step after the first episode ended (its
        consumer has read that episode's info by then): ``"warn"`` (once), ``"raise"``
        (:class:`UnclaimedRewardsError`) or ``"ignore"``
    :param reward: the reward source: ``"ot"`` (default; built with ``epsilon``, ``n_iters``, ``device``),
        ``"goal"``, ``"lis"``, ``"env"`` (the env's own rewards: the reference no method imitating from
        observations can pass), another name of :data:`ads_wrappers.rewards.REWARD_SOURCES`, or a
        :class:`~ads_wrappers.rewards.RewardSource` instance
    :param rewarder: the demo features and OT settings of another wrapper on the same demos, encoder
        and cost input (``other.rewarder``), shared instead of encoding the demos again: one copy of
        the features for a run's training and evaluation envs (``metric``, ``epsilon``, ``n_iters``
        and ``device`` are then the rewarder's)
    """

    def __init__(
        self,
        env: gym.Env,
        demos: DemoSet | Sequence[np.ndarray],
        *,
        encoder: FeatureEncoder | torch.nn.Module | None = None,
        cost_view: CostView | None = None,
        metric: Metric | Literal["auto"] = "auto",
        epsilon: float = 0.01,
        n_iters: int = 100,
        device: torch.device | str = "cpu",
        encode_batch_size: int = 64,
        info_key: str = INFO_KEY,
        on_unclaimed: OnUnclaimed = "warn",
        reward: str | RewardSource = "ot",
        rewarder: OTRewarder | None = None,
    ) -> None:
        _check_on_unclaimed(on_unclaimed)
        gym.utils.RecordConstructorArgs.__init__(
            self,
            demos=demos,
            encoder=encoder,
            cost_view=cost_view,
            metric=metric,
            epsilon=epsilon,
            n_iters=n_iters,
            device=device,
            encode_batch_size=encode_batch_size,
            info_key=info_key,
            on_unclaimed=on_unclaimed,
            reward=reward,
            rewarder=rewarder,
            _disable_deepcopy=True,  # a deep copy would duplicate the demos (and a shared rewarder)
        )
        gym.Wrapper.__init__(self, env)
        demos, demo_frames = _demo_cost_frames(demos, _check_box_space(env.observation_space), cost_view)
        metric = resolve_metric(metric, demo_frames[0].ndim - 1, encoder)
        self.encoder = encoder
        self.cost_view = cost_view
        #: the cost metric in use (``"auto"`` resolved: see the ``metric`` parameter)
        self.metric: Metric = metric
        self.info_key = info_key
        self.encode_batch_size = int(encode_batch_size)
        self.on_unclaimed: OnUnclaimed = on_unclaimed
        self.consumers: set[str] = set()
        self._checked_consumers = False
        self._claim_pending = False  # the first episode ended unclaimed: check at the next step
        self.num_demos = len(demos)
        if rewarder is None:
            features = [self._encode(frames, f"Features of demo {i}") for i, frames in enumerate(demo_frames)]
            rewarder = OTRewarder(features, metric=metric, epsilon=epsilon, n_iters=n_iters, device=device)
            del features  # the rewarder holds the one copy (below: views of it)
        else:
            _check_shared_rewarder(rewarder, self.num_demos, metric)
        self.rewarder = rewarder
        epsilon, n_iters, device = rewarder.epsilon, rewarder.n_iters, rewarder.device
        self.demo_features = [f.cpu().numpy() for f in rewarder.demo_feature_list()]  # views on the CPU
        self.reward_source = make_reward_source(
            reward, epsilon=epsilon, n_iters=n_iters, device=device, dtype=self.rewarder.dtype
        )
        self.demo_lengths = self.rewarder.demo_lengths.cpu().numpy().astype(np.int64)
        self.horizon: int | None = None  # agent-step limit of the episodes that start from now on
        self._episode_horizon: int | None = None  # the limit of the running episode
        self._frames: list[np.ndarray] = []
        self._env_rewards: list[float] = []  # the episode's own rewards, for a source that uses them ("env")
        self._needs_reset = True
        #: wall-clock seconds spent relabelling ended episodes (encoding, costs, reward source), cumulative
        self.relabel_seconds = 0.0

    @property
    def demo_horizon(self) -> int:
        """Agent steps the longest demo covers (its frames minus the reset frame): the full horizon ``T``."""
        return int(self.demo_lengths.max()) - 1

    def set_horizon(self, horizon: int | None) -> None:
        """Limit the episodes that start from now on to ``horizon`` agent steps, rewarded against truncated demos.

        A running episode that has taken a step keeps the limit it started with; one that has only
        been reset (e.g. by a VecEnv's auto-reset, or before training starts) takes the new one. The
        rewards come from the first ``horizon + 1`` frames of every demo; ``info["ads"]["costs"]``
        stays against the full demos.

        :param horizon: agent steps (>= 1), or ``None`` for the env's own horizon and the full demos
        """
        if horizon is not None:
            if int(horizon) != horizon or horizon < 1:
                raise ValueError(f"horizon must be a positive int or None, got {horizon!r}.")
            horizon = int(horizon)
        self.horizon = horizon
        if not self._needs_reset and len(self._frames) == 1:  # reset, no step yet
            self._episode_horizon = horizon

    # ---------------------------------------------------------------------------- helpers
    def _encode(self, frames: np.ndarray, what: str) -> np.ndarray:
        # frames are already finite: DemoSet validates demos, _record checks every episode frame
        feats = encode_frames(self.encoder, frames, self.encode_batch_size)
        _check_finite(feats, what)
        return feats

    def _record(self, obs: Any) -> None:
        frame = np.asarray(self.cost_view(self.env) if self.cost_view is not None else obs)
        where = f"The frame at step {len(self._frames)} of the episode"
        if self._frames and frame.shape != self._frames[0].shape:
            raise ValueError(
                f"{where} has shape {frame.shape}, the episode's first {self._frames[0].shape}: the env (or its cost "
                "view) must return observations of one shape; check its observation_space and step()."
            )
        _check_finite(frame, where)
        self._frames.append(np.array(frame, copy=True))

    def register_consumer(self, name: str) -> None:
        """Declare that ``name`` reads ``info["ads"]`` (silences the unclaimed-rewards warning).

        :param name: who consumes the payload, e.g. ``"ADSCallback"``
        """
        self.consumers.add(str(name))

    def _offer_claim(self, info: dict[str, Any]) -> None:
        """At the first episode end: nothing to check, or a token for the consumer and a check at the next step."""
        self._checked_consumers = True
        if not self.consumers and self.on_unclaimed != "ignore":
            info[claim_key(self.info_key)] = offer_claim(self)
            self._claim_pending = True

    def _check_claimed(self) -> None:
        self._claim_pending = False
        if self.consumers:
            return
        message = UNCLAIMED_MESSAGE.format(key=self.info_key)
        if self.on_unclaimed == "raise":
            raise UnclaimedRewardsError(message)
        warnings.warn(message, UserWarning, stacklevel=3)

    def make_recognizer(self, **kwargs: Any) -> ProgressRecognizer:
        """A :class:`~ads_wrappers.progress.ProgressRecognizer` on this wrapper's demo features and metric."""
        from ads_wrappers.progress import ProgressRecognizer

        kwargs.setdefault("metric", self.metric)
        return ProgressRecognizer(self.demo_features, **kwargs)

    def relabel(
        self,
        frames: Sequence[np.ndarray] | np.ndarray,
        horizon: int | None = None,
        env_rewards: Sequence[float] | np.ndarray | None = None,
    ) -> ADSPayload:
        """The ``info["ads"]`` payload of a whole episode of ``T + 1`` frames (reset frame first).

        :param frames: the episode's frames
        :param horizon: reward against the demos truncated to their first ``horizon + 1`` frames
            (``None``: the full demos); the payload's ``costs`` are always against the full demos
        :param env_rewards: the env's own ``T`` rewards, needed by a source that uses them (``"env"``)
        """
        frames = np.asarray(frames)
        if len(frames) < 2:
            raise ValueError("An episode needs at least one step (two frames) to be relabelled.")
        if self.reward_source.uses_env_rewards:
            env_rewards = np.asarray(env_rewards if env_rewards is not None else [], dtype=np.float64)
            if env_rewards.shape != (len(frames) - 1,):
                raise ValueError(
                    f"The {type(self.reward_source).__name__} reward source needs the env's reward of each of the "
                    f"{len(frames) - 1} steps, got shape {env_rewards.shape}: pass env_rewards=."
                )
        costs_t = self.rewarder.costs(self._encode(frames, "Features of the episode"), pad_value=np.inf)
        costs = costs_t.cpu().numpy().astype(np.float64, copy=False)
        lengths = self.demo_lengths
        if horizon is None or horizon + 1 >= costs.shape[2]:
            result = self.reward_source(costs, lengths)
        else:
            result = self.reward_source(costs[:, :, : horizon + 1], np.minimum(lengths, horizon + 1))
        rewards = env_rewards if self.reward_source.uses_env_rewards else result.frame_rewards[1:]  # reset frame: none
        return make_payload(
            rewards=np.asarray(rewards, dtype=np.float32),
            demo_index=int(result.demo_index),
            demo_scores=result.demo_scores,
            costs=costs,
            demo_lengths=lengths,
        )

    # ---------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._frames = []
        self._env_rewards = []
        self._record(obs)
        self._needs_reset = False
        self._episode_horizon = self.horizon
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("ADSRewardWrapper.step() called before reset() or after the episode ended: reset first.")
        if self._claim_pending:
            self._check_claimed()
        if isinstance(action, np.ndarray | float) and not np.all(np.isfinite(action)):
            raise NonFiniteActionError(
                "ADSRewardWrapper.step() got an action holding NaN or inf: the policy diverged (non-finite "
                "weights, e.g. a learning rate too large) or its input was not finite. Nothing from this "
                "point is a result: lower the learning rate and start again."
            )
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["env_reward"] = float(env_reward)
        self._env_rewards.append(float(env_reward))
        self._record(obs)
        if self._episode_horizon is not None and len(self._frames) - 1 >= self._episode_horizon and not terminated:
            truncated = True  # the truncation curriculum's horizon
        if terminated or truncated:
            started = time.perf_counter()
            info[self.info_key] = self.relabel(self._frames, self._episode_horizon, self._env_rewards)
            self.relabel_seconds += time.perf_counter() - started
            self._frames, self._env_rewards = [], []
            self._needs_reset = True
            if not self._checked_consumers:
                self._offer_claim(info)
        return obs, 0.0, terminated, truncated, info
