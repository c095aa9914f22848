"""Progress recognizer of ADS and the discount mapping ``gamma = alpha ** (1 / k)``.

The recognizer keeps ``k``, the number of leading steps the agent already follows. Its test at
prefix length ``q`` compares the agent's LIS score against the demos (``LIS(argmin_j C[:q, :q])``)
with a reference score from demo pairs. Two rules are implemented:

``"paper"`` (section 4.2, eq. 6)
    each received episode is tested at ``q = k + 1``: ``max over demos >= lam * min over demo
    pairs``; ``k`` grows by at most one per episode; ``k`` starts at 1.
``"reference"`` (the authors' public code, which produced the paper's curves)
    episodes of one update are pooled and tested at ``q = k``: ``90th percentile over all
    (episode, demo) pairs >= int(lam * median over ordered demo pairs)``; ``k`` grows by up to 5
    per update; ``k`` starts at ``int(0.2 * T)``.

Every ingredient can be overridden. The reference table (score of every prefix length over all
ordered demo pairs) is built once with vectorised running arg-minima (``O(N^2 T^2)``) and one
bit-parallel LIS pass over all (pair, prefix) sequences (``O(N^2 T^2 ceil(T / 64))`` word
operations), instead of the naive ``O(N^2 T^3)`` (arg-mins) plus ``O(N^2 T^3)`` (quadratic LIS).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch

from ads_wrappers.costs import Metric, check_metric, pairwise_costs
from ads_wrappers.lis import prefix_lis_table


def check_alpha(alpha: Any, what: str = "alpha") -> float:
    """``float(alpha)`` when it lies in (0, 1), else ``ValueError`` naming ``what``: the one check of ADS's
    alpha, the weight ``gamma = alpha ** (1/k)`` leaves for rewards after step k (the recognizer, the CLI)."""
    try:
        value = float(alpha)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number in (0, 1), got {alpha!r}.") from None
    if not 0.0 < value < 1.0:
        raise ValueError(f"{what} must lie in (0, 1), got {alpha!r} (the paper: 0.2).")
    return value


def gamma_from_progress(k: int, alpha: float = 0.2) -> float:
    """The ADS discount ``f(k) = alpha ** (1 / k)``, with ``k`` clipped to at least 1.

    :param k: progress (number of leading steps the agent follows)
    :param alpha: weight left for rewards after step ``k``, in ``(0, 1)``
    :return: discount factor in ``(0, 1)``
    """
    check_alpha(alpha)
    gamma = float(alpha ** (1.0 / max(int(k), 1)))
    return min(gamma, np.nextafter(1.0, 0.0))


class Recognizer(Protocol):
    """What the discount side of ADS calls on a progress recognizer (:class:`ProgressRecognizer` is one).

    ``sb3_integration.discount.DiscountController`` reads ``k`` and ``gamma``, feeds ``update`` the cost
    matrices of finished episodes and saves / restores the state. ``ADSCallback`` also reads, where present,
    ``rule_name`` (the progress rule, which pairs with an update mode), ``max_k`` and ``matched_prefix(costs)``
    (``demo_progress``, ``prefix_fraction``), ``last_agent_score`` and ``last_ref_score`` (logged).
    """

    @property
    def k(self) -> int: ...

    @property
    def gamma(self) -> float: ...

    def update(self, episode_costs: Sequence[np.ndarray]) -> object: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass(frozen=True)
class RecognizerRule:
    """All choices that distinguish the paper's progress rule from the reference code's.

    :param prefix_offset: test prefix length ``q = k + prefix_offset``
    :param agent_aggregate: ``"max"`` or a percentile in ``[0, 100]`` over (episode, demo) scores
    :param ref_aggregate: ``"min"`` or a percentile over ordered demo pairs (50 = median)
    :param floor_threshold: compare against ``int(lam * ref)`` instead of ``lam * ref``
    :param max_increments: largest growth of ``k`` per tested batch
    :param pool_episodes: test all episodes of one update together (else one by one)
    :param start_fraction: ``k`` starts at ``max(1, int(start_fraction * T))``
    """

    prefix_offset: int
    agent_aggregate: str | float
    ref_aggregate: str | float
    floor_threshold: bool
    max_increments: int
    pool_episodes: bool
    start_fraction: float


RULES: dict[str, RecognizerRule] = {
    "paper": RecognizerRule(
        prefix_offset=1,
        agent_aggregate="max",
        ref_aggregate="min",
        floor_threshold=False,
        max_increments=1,
        pool_episodes=False,
        start_fraction=0.0,
    ),
    "reference": RecognizerRule(
        prefix_offset=0,
        agent_aggregate=90.0,
        ref_aggregate=50.0,
        floor_threshold=True,
        max_increments=5,
        pool_episodes=True,
        start_fraction=0.2,
    ),
}

# the LIS of a non-empty sequence is at least 1: a threshold at or below it rejects no episode
_LOWEST_SCORE = 1.0


def _ranges(values: Sequence[int]) -> str:
    """``[1, 2, 3, 7, 9, 10]`` -> ``"1-3, 7, 9-10"`` (sorted integers)."""
    parts: list[str] = []
    start: int | None = None
    prev: int | None = None
    for v in [*values, None]:
        if start is not None and prev is not None and (v is None or v != prev + 1):
            parts.append(str(start) if start == prev else f"{start}-{prev}")
            start = None
        if start is None:
            start = v
        prev = v
    return ", ".join(parts)


def _aggregate(values: np.ndarray, how: str | float) -> np.ndarray:
    """``max``, ``min`` or a percentile (NumPy's default linear interpolation) along axis 0."""
    if how == "max":
        return np.max(values, axis=0)
    if how == "min":
        return np.min(values, axis=0)
    ordered = np.sort(values, axis=0)  # as np.percentile(values, how, axis=0), without its overhead
    pos = float(how) / 100.0 * (len(ordered) - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


class ProgressRecognizer:
    """Tracks how many leading steps ``k`` of the demos the agent follows, and the ADS discount.

    :param demo_features: one ``(T_i, d)`` feature array per demo (the same features as the cost
        of the reward wrapper), at least two demos
    :param metric: cost metric, ``"cosine"`` or ``"euclidean"``
    :param lam: strictness lambda of the test (paper: 0.9)
    :param alpha: discount weight beyond step k, ``gamma = alpha ** (1/k)`` (paper: 0.2)
    :param rule: ``"reference"`` (default) or ``"paper"``, see the module docstring
    :param overrides: replace single fields of the rule, e.g. ``max_increments=1``

    Where a prefix length the rule will test has a threshold of at most 1, the score of any episode
    (demos that do not follow each other, or very short prefixes), ``k`` grows there whatever the
    agent does: such prefixes are listed, sorted, in ``unrejectable_prefixes`` and one ``UserWarning``
    naming them is emitted when the recognizer is built.

    Example::

        >>> import numpy as np
        >>> from ads_wrappers.ot import OTRewarder
        >>> t = np.linspace(0.0, 1.0, 20)[:, None]
        >>> demos = [np.hstack([t, t**2]) + 0.01 * i for i in range(3)]  # three agreeing demos
        >>> recognizer = ProgressRecognizer(demos)  # reference rule: k starts at int(0.2 * 20)
        >>> recognizer.k, round(recognizer.gamma, 4), recognizer.unrejectable_prefixes
        (4, 0.6687, [])
        >>> costs = OTRewarder(demos, metric="euclidean").compute(demos[1]).costs  # an expert-like episode
        >>> recognizer.update([costs]), round(recognizer.gamma, 4)  # at most 5 increments per update
        (9, 0.8363)
    """

    def __init__(
        self,
        demo_features: Sequence[np.ndarray],
        *,
        metric: Metric = "euclidean",
        lam: float = 0.9,
        alpha: float = 0.2,
        rule: str = "reference",
        **overrides: Any,
    ) -> None:
        check_metric(metric)
        if rule not in RULES:
            raise ValueError(f"Unknown progress rule {rule!r}: use one of {sorted(RULES)}.")
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"lam must lie in [0, 1], got {lam}.")
        gamma_from_progress(1, alpha)  # validates alpha
        if len(demo_features) < 2:
            raise ValueError(
                f"The progress recognizer compares demos with each other and needs at least 2, got "
                f"{len(demo_features)}: record more demos."
            )
        unknown = set(overrides) - set(RecognizerRule.__dataclass_fields__)
        if unknown:
            valid = list(RecognizerRule.__dataclass_fields__)
            raise TypeError(f"Unknown rule fields {sorted(unknown)}; valid fields: {valid}.")
        self.metric: Metric = metric
        self.lam = float(lam)
        self.alpha = float(alpha)
        self.rule_name = rule
        self.rule = RecognizerRule(**{**asdict(RULES[rule]), **overrides})
        feats = [torch.as_tensor(np.asarray(f, dtype=np.float32)).reshape(len(f), -1) for f in demo_features]
        self.num_demos = len(feats)
        self.max_k = int(min(len(f) for f in feats))  # k never exceeds the shortest demo's frame count
        if self.max_k < 2:
            raise ValueError("Demos need at least 2 frames each for the progress recognizer.")
        self.ref_scores = self._reference_table(feats)  # (T,) score of prefix length q at [q - 1]
        self.k = max(1, int(self.rule.start_fraction * self.max_k))
        self.unrejectable_prefixes = self._unrejectable_prefixes()
        if self.unrejectable_prefixes:
            warnings.warn(self._unrejectable_message(), UserWarning, stacklevel=2)
        self.num_updates = 0
        self.last_agent_score = float("nan")
        self.last_ref_score = float("nan")

    @property
    def gamma(self) -> float:
        """Current discount ``alpha ** (1 / k)``."""
        return gamma_from_progress(self.k, self.alpha)

    def _reference_table(self, feats: list[torch.Tensor]) -> np.ndarray:
        n, t = len(feats), self.max_k
        flat = torch.cat([f[:t] for f in feats])  # (N*T, d): one 2-D product, no (N, N, T, d) broadcast
        costs = pairwise_costs(flat, flat, self.metric).reshape(n, t, n, t).transpose(0, 2, 1, 3)  # float64
        first, second = np.nonzero(~np.eye(n, dtype=bool))  # all ordered pairs a != b
        table = prefix_lis_table(costs[first, second], np.arange(1, self.max_k + 1))  # (P, T)
        return _aggregate(table.astype(np.float64), self.rule.ref_aggregate)

    def tested_prefixes(self) -> range:
        """Prefix lengths the rule can test from the start ``k`` on, up to ``max_k``."""
        return range(self.k + self.rule.prefix_offset, self.max_k + 1)

    def _unrejectable_prefixes(self) -> list[int]:
        """Tested prefixes whose threshold every episode reaches (``<= 1``, the LIS of one frame)."""
        return [q for q in self.tested_prefixes() if self.threshold(q) <= _LOWEST_SCORE]

    def _unrejectable_message(self) -> str:
        tested = self.tested_prefixes()
        bad = self.unrejectable_prefixes
        rule = "int(lam * ref)" if self.rule.floor_threshold else "lam * ref"
        return (
            f"Progress recognizer ({self.rule_name!r} rule, lam={self.lam}): at prefix lengths {_ranges(bad)} "
            f"({len(bad)} of the {len(tested)} it tests, {tested.start}-{tested.stop - 1}) the threshold {rule} "
            "is at most 1, a score every episode reaches, so k will grow there whatever the agent does (see "
            "recognizer.unrejectable_prefixes). The demos' reference scores (how well they follow each other) are "
            "too low there. Demos must show the same behaviour in the same order: record them from one "
            "task-variation distribution with a consistent expert, drop outlier demos, use more frames per demo, "
            "or use a cost encoder under which the demos agree. Demos that go to different goals (a "
            "goal-conditioned env such as Reacher) disagree by construction: compare goal-relative features "
            "(e.g. a cost on the effector-to-goal vector, through an encoder) or record demos for one goal."
        )

    def threshold(self, prefix: int) -> float:
        """Score the agent must reach at prefix length ``prefix``."""
        value = self.lam * float(self.ref_scores[prefix - 1])
        return float(int(value)) if self.rule.floor_threshold else value

    def update(self, episode_costs: Sequence[np.ndarray]) -> int:
        """Test finished episodes and grow ``k`` where they pass.

        :param episode_costs: per episode, the ``(N, n, L)`` cost matrix against every demo
            (``info["ads"]["costs"]`` of the reward wrapper, ``inf`` in padded demo columns)
        :return: the new ``k``
        :raises ValueError: on a matrix of another shape, or one holding NaN
        """
        costs = [np.asarray(c) for c in episode_costs]
        for i, c in enumerate(costs):
            if c.ndim != 3 or c.shape[0] != self.num_demos:
                raise ValueError(
                    f"Expected an ({self.num_demos}, n, L) cost matrix per episode (one row block per demo), "
                    f"got shape {c.shape}: pass info['ads']['costs'] of a wrapper built on the same demos."
                )
            if np.isnan(c).any():
                raise ValueError(
                    f"The cost matrix of episode {i} holds NaN: costs are finite, or inf beyond each demo's "
                    "length, never NaN. NaN comes from NaN observations or encoder features: fix them (the "
                    "ADSRewardWrapper refuses them)."
                )
        if not costs:
            return self.k
        self.num_updates += 1
        groups = [costs] if self.rule.pool_episodes else [[c] for c in costs]
        for group in groups:
            self._test_group(group)
        return self.k

    def _test_group(self, group: list[np.ndarray]) -> None:
        r = self.rule
        first = self.k + r.prefix_offset
        n_frames = min(min(c.shape[1] for c in group), min(c.shape[2] for c in group))
        last = min(first + r.max_increments - 1, self.max_k, n_frames)
        if last < first:
            return
        prefixes = np.arange(first, last + 1)
        # every (episode, demo) pair in one batch: (episodes * N, q, q)
        stacked = np.concatenate([c[:, :last, :last] for c in group])
        scores = prefix_lis_table(stacked, prefixes).astype(np.float64)  # (episodes * N, Q)
        agent_scores = _aggregate(scores, r.agent_aggregate)  # (Q,)
        for agent, prefix in zip(agent_scores.tolist(), prefixes.tolist()):
            self.last_agent_score = agent
            self.last_ref_score = float(self.ref_scores[prefix - 1])
            if agent >= self.threshold(int(prefix)) and self.k < self.max_k:
                self.k += 1
            else:
                break

    def matched_prefix(self, episode_costs: np.ndarray) -> int:
        """The longest prefix ``q`` of the demos that one episode follows: the test passes at every length up
        to ``q`` (scores over the episode's demos aggregated as the rule aggregates (episode, demo) pairs).

        It reads the episode alone, with no cap on the growth per update and whatever ``k`` is now: how far
        along the demos this episode got. ``matched_prefix(costs) / max_k`` is the episode's *matched-prefix
        fraction* (0 when even the first test fails).

        :param episode_costs: the ``(N, n, L)`` costs of the episode against every demo (``info["ads"]["costs"]``)
        """
        costs = np.asarray(episode_costs)
        if costs.ndim != 3 or costs.shape[0] != self.num_demos:
            raise ValueError(
                f"Expected an ({self.num_demos}, n, L) cost matrix (one row block per demo), got shape {costs.shape}."
            )
        last = min(self.max_k, costs.shape[1], costs.shape[2])
        prefixes = np.arange(1, last + 1)
        scores = _aggregate(
            prefix_lis_table(costs[:, :last, :last], prefixes).astype(np.float64), self.rule.agent_aggregate
        )
        passed = scores >= np.array([self.threshold(int(q)) for q in prefixes])
        return int(last if passed.all() else np.argmin(passed))

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume with the same ``k`` (plain Python types, JSON-serialisable)."""
        return {
            "k": int(self.k),
            "num_updates": int(self.num_updates),
            "rule_name": self.rule_name,
            "rule": asdict(self.rule),
            "lam": self.lam,
            "alpha": self.alpha,
            "metric": self.metric,
            "max_k": self.max_k,
            "ref_scores": [float(x) for x in self.ref_scores],
            "last_agent_score": self.last_agent_score,
            "last_ref_score": self.last_ref_score,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore ``k`` and counters; refuses a state made with other demos or settings."""
        mine = self.state_dict()
        if "max_k" not in state and "horizon" in state:  # the name before 0.3
            state = {**state, "max_k": state["horizon"]}
        for key in ("max_k", "metric", "rule", "lam", "alpha"):
            if state.get(key) != mine[key]:
                raise ValueError(
                    f"Recognizer state does not match: {key}={state.get(key)!r} saved, {mine[key]!r} here. "
                    "Build the recognizer from the same demos and settings as the saved run."
                )
        if not np.allclose(state["ref_scores"], mine["ref_scores"]):
            raise ValueError("Recognizer state was computed on other demos: load the demos of the saved run.")
        if not 1 <= int(state["k"]) <= self.max_k:
            raise ValueError(f"Saved k={state['k']} outside [1, {self.max_k}].")
        self.k = int(state["k"])
        self.num_updates = int(state["num_updates"])
        self.last_agent_score = float(state["last_agent_score"])
        self.last_ref_score = float(state["last_ref_score"])


if TYPE_CHECKING:  # where a type checker checks that a ProgressRecognizer is a Recognizer

    def _is_a_recognizer(recognizer: ProgressRecognizer) -> Recognizer:
        return recognizer
