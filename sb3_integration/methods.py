"""The method registry: a method is a reward source times a discount / horizon schedule.

A method name is ``<reward>`` or ``<reward>-<schedule>``:

* rewards (:mod:`ads_wrappers.rewards`): ``ot``, ``goal``, ``lis``; ``env``, the environment's own reward
  (unscaled: buffer reward scale 1), the reference every other method is measured against; and ``gaifo``,
  a *learner-side* reward (:mod:`sb3_integration.gaifo`: a discriminator's logits, written by the replay buffer's
  reward override; its wrapper source is ``"none"``, zeros, and its buffer reward scale is fixed to 1);
* schedules (:mod:`ads_wrappers.schedules`): none (gamma 0.99), ``ads``, ``ads-paper``, ``gamma<G>``,
  ``exp<N>``, ``trunc-linear<N>``, ``trunc-k``, ``tiers<N>``, ``tiers-k``; ``<N>`` counts environment
  frames, with an optional ``k`` or ``m`` suffix (``500k``, ``1m``).

Every reward combines with every schedule (``ot-ads``, ``goal-ads``, ``lis-exp1m``, ...). A new
reward is one :func:`register_reward` call (its source registered in ``ads_wrappers.rewards``), a
new schedule one :func:`register_schedule` call. Methods that are no reward x schedule but a learner
of their own (``bco``: BCO(alpha), :mod:`sb3_integration.bco`) are :func:`register_learner` entries
that carry their algorithm, policy and preset (:attr:`Method.learner_entry`); a learner-side reward
(``gaifo``) carries the factory of its reward object (:meth:`Method.make_learner_reward`). The
recognizer's update mode follows each schedule's progress rule (one pairing:
:func:`~sb3_integration.discount.update_mode_for_rule`).
:func:`parse_method` turns a name into a
:class:`Method`, which says what to give the wrapper (``reward``) and the callback
(:meth:`Method.callback_kwargs`)::

    method = parse_method("ot-exp500k")
    env = ADSRewardWrapper(env, demos, reward=method.reward)
    callback = ADSCallback(eval_env=eval_env, frames_per_step=2, **method.callback_kwargs())

Schedules whose recognizer follows the reference rule (every schedule but ``ads-paper``) update it
from the evaluation rollouts (``update_mode="eval"``, needs ``eval_env``), as the authors' code;
``ads-paper`` updates it after every training episode (Algorithm 1). Non-adaptive schedules track
``k`` the same way, for the logs.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from ads_wrappers.rewards import REWARD_SOURCES
from ads_wrappers.schedules import (
    ADSGamma,
    ConstantGamma,
    ExponentialGamma,
    LinearTruncation,
    RecognizerTiers,
    RecognizerTruncation,
    Schedule,
    TieredTruncation,
    check_gamma,
    parse_frames,
)
from sb3_integration.bco import BCO, BCOPolicy, bco_preset
from sb3_integration.discount import DEFAULT_RULE, update_mode_for_rule
from sb3_integration.gaifo import gaifo_reward
from sb3_integration.learner_steps import LearnerReward

__all__ = [
    "REWARDS",
    "SCHEDULE_KINDS",
    "LEARNERS",
    "LearnerEntry",
    "Method",
    "RewardEntry",
    "ScheduleEntry",
    "UnknownMethodError",
    "example_methods",
    "methods_help",
    "parse_frames",
    "parse_method",
    "register_learner",
    "register_reward",
    "register_schedule",
]


#: ``factory(expert_observations, hidden)`` -> a learner-side reward (``hidden``: the learner's MLP sizes or None)
LearnerRewardFactory = Callable[[Sequence[Any], "Sequence[int] | None"], LearnerReward]


class UnknownMethodError(ValueError):
    """A method name the registry cannot parse (the message names close matches and the grammar)."""


@dataclass(frozen=True)
class RewardEntry:
    """A registered reward: ``name``, what it is, where the paper has it.

    :param source: the wrapper's reward source (``ADSRewardWrapper(reward=source)``; ``""``: ``name``)
    :param reward_scale: a fixed reward scale for the replay buffer (``None``: fitted on the first episode)
    :param learner_reward: for a reward the learner computes (e.g. GAIfO's discriminator), its factory
        ``learner_reward(expert_observations, hidden)`` (``hidden``: the learner's MLP sizes or ``None``);
        the run hands the object to ``ADSCallback(learner_reward=...)``
    """

    name: str
    description: str
    section: str
    source: str = ""
    reward_scale: float | None = None
    learner_reward: LearnerRewardFactory | None = field(default=None, repr=False)

    @property
    def wrapper_reward(self) -> str:
        return self.source or self.name


@dataclass(frozen=True)
class ScheduleEntry:
    """A registered schedule family.

    :param usage: how it is written, e.g. ``"exp<N>"`` (``""``: no schedule suffix)
    :param pattern: regular expression the suffix must match in full
    :param example: a valid suffix, e.g. ``"exp500k"`` (used by tests, ``--help`` and error hints)
    :param section: where the paper has it
    :param build: ``build(match) -> (schedule, description)``; the recognizer's update mode follows the
        schedule's progress rule (:func:`~sb3_integration.discount.update_mode_for_rule`)
    """

    usage: str
    pattern: str
    example: str
    section: str
    build: Callable[[re.Match], tuple[Schedule, str]] = field(repr=False)


@dataclass(frozen=True)
class LearnerEntry:
    """A method that is a learner of its own, not a reward x schedule (e.g. ``bco``).

    ``reward`` is the wrapper's reward source (its rewards go unused; its costs let the callback track
    ``k`` at the evaluations); the callback logs the constant discount 0.99.

    :param algorithm: the algorithm class (an SB3 ``OffPolicyAlgorithm`` that takes the method's place)
    :param policy: its policy (class or SB3 alias)
    :param preset: ``preset(total_steps, action_repeat, *, buffer_size=, learning_starts=, hidden=, lr=,
        batch_size=)`` (each override ``None``: its default): the algorithm's keyword arguments
    :param takes_demos: the algorithm reads the demos' observations (``model.set_demos(observations)``,
        after building or loading it)
    """

    name: str
    description: str
    section: str
    reward: str = "ot"
    algorithm: type[OffPolicyAlgorithm] | None = field(default=None, repr=False)
    policy: Any = field(default=None, repr=False)
    preset: Callable[..., dict[str, Any]] | None = field(default=None, repr=False)
    takes_demos: bool = False


@dataclass(frozen=True)
class Method:
    """A parsed method: the reward source's name, the schedule, and how the recognizer is updated.

    ``learner`` names a learner entry (``"bco"``) whose algorithm replaces the RL learner of ``--algo``
    (:attr:`learner_entry`); ``None`` for every reward x schedule method.
    """

    name: str
    reward: str
    schedule: Schedule
    update_mode: str
    description: str
    section: str
    learner: str | None = None
    #: the wrapper's reward source (``ADSRewardWrapper(reward=method.wrapper_reward)``); ``""``: ``reward``
    source: str = ""
    #: fixed replay-buffer reward scale (``ADSReplayBuffer(reward_scale=...)``); ``None``: auto
    reward_scale: float | None = None
    #: the factory of the reward the learner computes (``ADSCallback(learner_reward=...)``, e.g. GAIfO)
    learner_reward: LearnerRewardFactory | None = field(default=None, repr=False)

    @property
    def learner_side(self) -> bool:
        """Whether the learner computes the rewards (the wrapper then gives costs only)."""
        return self.learner_reward is not None

    @property
    def learner_entry(self) -> LearnerEntry | None:
        """The registry entry of a learner of its own (``None`` for reward x schedule methods)."""
        return None if self.learner is None else LEARNERS[self.learner]

    def make_learner_reward(
        self, expert_observations: Sequence[Any], hidden: Sequence[int] | None = None
    ) -> LearnerReward | None:
        """The learner-side reward object for these demos (``None`` for wrapper-side rewards such as OT)."""
        return None if self.learner_reward is None else self.learner_reward(expert_observations, hidden)

    @property
    def wrapper_reward(self) -> str:
        """The reward source the env wrapper computes: the reward itself, or ``"none"`` for learner-side rewards."""
        return self.source or self.reward

    @property
    def fixed_gamma(self) -> float | None:
        """The constant discount of a :class:`ConstantGamma` schedule, else ``None``."""
        return self.schedule.gamma if isinstance(self.schedule, ConstantGamma) else None

    def callback_kwargs(self) -> dict[str, Any]:
        """``schedule`` and ``update_mode`` for :class:`~sb3_integration.callback.ADSCallback`."""
        return {"schedule": self.schedule, "update_mode": self.update_mode}

    def config(self) -> dict[str, Any]:
        """The ``"method"`` block of a run's ``config.json``."""
        return {
            "name": self.name,
            "fixed_gamma": self.fixed_gamma,
            "description": self.description,
            "reward": self.reward,
            "schedule": self.schedule.spec(),
            "update_mode": self.update_mode,
            "section": self.section,
            "wrapper_reward": self.wrapper_reward,
            "reward_scale": self.reward_scale,
            "learner_side": self.learner_side,
            **({"learner": self.learner} if self.learner is not None else {}),
        }


REWARDS: dict[str, RewardEntry] = {}
SCHEDULE_KINDS: list[ScheduleEntry] = []
LEARNERS: dict[str, LearnerEntry] = {}


def register_learner(name: str, description: str, section: str, reward: str = "ot", **entry: Any) -> None:
    """Add a method that is a learner of its own (``entry``: ``algorithm``, ``policy``, ``preset``,
    ``takes_demos``; see :class:`LearnerEntry`), e.g. ``"bco"``."""
    LEARNERS[name] = LearnerEntry(name, description, section, reward, **entry)


def register_reward(
    name: str,
    description: str,
    section: str,
    *,
    source: str | None = None,
    reward_scale: float | None = None,
    learner_reward: LearnerRewardFactory | None = None,
) -> None:
    """Add a reward to the method names (its wrapper source must be in ``ads_wrappers.rewards.REWARD_SOURCES``).

    :param name: the reward's name, e.g. ``"gaifo"``
    :param description: one line, e.g. ``"GAIfO discriminator rewards"``
    :param section: where the paper has it, e.g. ``"App. A.2"``
    :param source: the wrapper's reward source when it is not ``name`` (``"none"`` for learner-side rewards)
    :param reward_scale: a fixed replay-buffer reward scale (``None``: fitted on the first episode)
    :param learner_reward: the factory of a reward the learner computes (see :class:`RewardEntry`)
    """
    wrapper = source or name
    if wrapper not in REWARD_SOURCES:
        raise ValueError(
            f"Reward {name!r} has no source {wrapper!r}: register one first with ads_wrappers.rewards.register_reward."
        )
    REWARDS[name] = RewardEntry(name, description, section, source or "", reward_scale, learner_reward)


def register_schedule(
    usage: str, pattern: str, example: str, section: str, build: Callable[[re.Match], tuple[Schedule, str]]
) -> None:
    """Add a schedule family to the method names (see :class:`ScheduleEntry` for the arguments)."""
    entry = ScheduleEntry(usage, pattern, example, section, build)
    if not re.fullmatch(pattern, example):
        raise ValueError(f"The example {example!r} does not match the pattern {pattern!r}.")
    SCHEDULE_KINDS.append(entry)


_FRAMES = r"(\d+(?:\.\d+)?[km]?)"


def _frames_text(frames: int) -> str:
    return f"{frames / 1e6:g}M" if frames >= 1_000_000 else f"{frames / 1e3:g}k" if frames >= 1000 else str(frames)


def _constant(match: re.Match) -> tuple[Schedule, str]:
    gamma = check_gamma(match.group(1), "gamma<G>'s G")
    return ConstantGamma(gamma), f"constant discount {gamma}"


def _exp(match: re.Match) -> tuple[Schedule, str]:
    frames = parse_frames(match.group(1))
    text = f"gamma 0.9 -> 0.99 exponentially over {_frames_text(frames)} frames"
    return ExponentialGamma(0.9, 0.99, frames), text


def _trunc_linear(match: re.Match) -> tuple[Schedule, str]:
    frames = parse_frames(match.group(1))
    text = f"demos truncated to a length growing linearly to T over {_frames_text(frames)} frames, gamma 0.99"
    return LinearTruncation(frames), text


def _tiers(match: re.Match) -> tuple[Schedule, str]:
    frames = parse_frames(match.group(1))
    text = f"demos truncated to 25/50/75/100 % of T, next tier every {_frames_text(frames)} frames, gamma 0.99"
    return TieredTruncation(frames), text


register_reward("ot", "OT proxy rewards", "Sec. 2.2, App. A.2")
register_reward("goal", "goal-only rewards r_t = -c(o_t, o^e_T)", "App. C.2")
register_reward("lis", "LIS rewards (1 if the frame is in the LIS, else 0)", "App. C.3")
register_reward(
    "gaifo",
    "GAIfO rewards log D - log(1 - D) of a discriminator on single observations (learner-side)",
    "Sec. 5.1, App. A.2; with a schedule: App. C.1",
    source="none",
    reward_scale=1.0,
    learner_reward=gaifo_reward,
)

register_reward(
    "env",
    "the environment's own reward (no demos in the reward: the ceiling of every method imitating from observations)",
    "reference, not in the paper",
    reward_scale=1.0,
)
register_learner(
    "bco",
    "BCO(alpha): inverse dynamics model + behavioural cloning (sb3_integration.bco)",
    "Sec. 5.1, App. A.2",
    algorithm=BCO,
    policy=BCOPolicy,
    preset=bco_preset,
    takes_demos=True,
)
register_schedule(
    "", "", "", "Sec. 5.2, App. A.2", lambda m: (ConstantGamma(0.99), "fixed discount 0.99 (the baseline)")
)
register_schedule(
    "ads",
    "ads",
    "ads",
    "Sec. 4.2",
    lambda m: (ADSGamma("reference"), "ADS, gamma = alpha ** (1/k); reference rule, updated at evaluations"),
)
register_schedule(
    "ads-paper",
    "ads-paper",
    "ads-paper",
    "Sec. 4.2, Algorithm 1",
    lambda m: (ADSGamma("paper"), "ADS, gamma = alpha ** (1/k); paper rule, updated every episode"),
)
register_schedule("gamma<G>", r"gamma(\d*\.?\d+)", "gamma0.9", "Sec. 5.3", _constant)
register_schedule("exp<N>", rf"exp{_FRAMES}", "exp500k", "Sec. 5.3", _exp)
register_schedule("trunc-linear<N>", rf"trunc-linear{_FRAMES}", "trunc-linear1m", "App. C.4", _trunc_linear)
register_schedule(
    "trunc-k",
    "trunc-k",
    "trunc-k",
    "App. C.4",
    lambda m: (RecognizerTruncation("reference"), "demos truncated to the recognizer's k, gamma 0.99"),
)
register_schedule("tiers<N>", rf"tiers{_FRAMES}", "tiers250k", "App. C.5", _tiers)
register_schedule(
    "tiers-k",
    "tiers-k",
    "tiers-k",
    "App. C.5",
    lambda m: (
        RecognizerTiers("reference"),
        "demos truncated to 25/50/75/100 % of T, next tier when k passes the current one, gamma 0.99",
    ),
)


def _join(reward: str, suffix: str) -> str:
    return f"{reward}-{suffix}" if suffix else reward


def example_methods() -> list[str]:
    """One valid name per reward and schedule family (``ot``, ``ot-ads``, ..., ``lis-tiers-k``)."""
    return [_join(r, s.example) for r in REWARDS for s in SCHEDULE_KINDS]


def _section(reward: RewardEntry, schedule: ScheduleEntry) -> str:
    if not schedule.usage:
        return reward.section
    return schedule.section if reward.name == "ot" else f"{reward.section} + {schedule.section}"


def _unknown(name: str, why: str = "") -> UnknownMethodError:
    close = difflib.get_close_matches(name, example_methods() + list(LEARNERS), n=3, cutoff=0.5)
    hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    usages = ", ".join(s.usage for s in SCHEDULE_KINDS if s.usage)
    return UnknownMethodError(
        f"Unknown method {name!r}{why}.{hint} A method is <reward> or <reward>-<schedule>: rewards "
        f"{', '.join(REWARDS)}; schedules {usages} (<N> in environment frames, e.g. 500k or 1m; 0 < G < 1), "
        f"e.g. ot-ads, goal-ads, ot-gamma0.9, ot-exp500k. See --help for the list."
    )


def _update_mode(schedule: Schedule) -> str:
    """The recognizer's update mode: the one the schedule's progress rule was designed with (the
    recognizer's default rule, the reference one, for schedules that name none)."""
    return update_mode_for_rule(schedule.rule if schedule.rule is not None else DEFAULT_RULE)


def parse_method(name: str) -> Method:
    """The :class:`Method` called ``name`` (``<reward>`` or ``<reward>-<schedule>``, see the module docstring).

    :raises UnknownMethodError: for a name the registry cannot parse, naming close matches
    """
    if name in LEARNERS:
        learner = LEARNERS[name]
        schedule: Schedule = ConstantGamma(0.99)
        return Method(
            name, learner.reward, schedule, _update_mode(schedule), learner.description, learner.section, name
        )
    rewards = sorted((r for r in REWARDS if name == r or name.startswith(r + "-")), key=len, reverse=True)
    if not rewards:
        raise _unknown(name)
    reward = REWARDS[rewards[0]]
    suffix = name[len(reward.name) + 1 :]
    for entry in SCHEDULE_KINDS:
        match = re.fullmatch(entry.pattern, suffix)
        if match is None:
            continue
        try:
            schedule, description = entry.build(match)
        except ValueError as err:
            raise _unknown(name, f" ({str(err).rstrip('.')})") from None
        return Method(
            name=name,
            reward=reward.name,
            schedule=schedule,
            update_mode=_update_mode(schedule),
            description=f"{reward.description}, {description}",
            section=_section(reward, entry),
            source=reward.source,
            reward_scale=reward.reward_scale,
            learner_reward=reward.learner_reward,
        )
    raise _unknown(name)


def methods_help() -> str:
    """Every reward and schedule family with its paper section, for ``--help`` and the README."""
    lines = ["methods: <reward> or <reward>-<schedule>; <N> = environment frames (500k, 1m)", "  rewards:"]
    lines += [f"    {r.name:<18} {r.description} [{r.section}]" for r in REWARDS.values()]
    lines.append("  schedules:")
    for entry in SCHEDULE_KINDS:
        example = re.fullmatch(entry.pattern, entry.example)
        assert example is not None, f"the example {entry.example!r} of a schedule kind matches its pattern"
        _, description = entry.build(example)
        usage = f"-{entry.usage}" if entry.usage else "(none)"
        lines.append(f"    {usage:<18} {description} (e.g. {_join('ot', entry.example)}) [{entry.section}]")
    if LEARNERS:
        lines.append("  other methods (no reward x schedule):")
        lines += [f"    {e.name:<18} {e.description} [{e.section}]" for e in LEARNERS.values()]
    return "\n".join(lines)
