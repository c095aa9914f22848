"""Discount / horizon schedules: what the learner applies at a given point of training.

A method of the paper is a reward source (:mod:`ads_wrappers.rewards`) times a schedule. A
:class:`Schedule` maps the training progress (:class:`TrainingProgress`: agent steps, environment
frames, and for adaptive schedules the progress recognizer's ``k`` and discount) to a
:class:`ScheduleValue`: the discount ``gamma`` (for the model *and* the replay buffer) and the agent
horizon ``L`` (``None``: the full horizon). A horizon ``L`` also truncates the demos to their first
``L + 1`` frames for the rewards (:meth:`ads_wrappers.wrapper.ADSRewardWrapper.set_horizon`).

``T`` is the full horizon in agent steps: the longest demo's frames minus its reset frame
(``ADSRewardWrapper.demo_horizon``). Frame counts are environment frames (agent steps times the
action repeat), as in the paper.

==============================  ======================================================  ==================
schedule                        value                                                   paper
==============================  ======================================================  ==================
:class:`ConstantGamma`          ``gamma = g``                                           Sec. 5.3, A.2 (OT)
:class:`ExponentialGamma`       ``1 - gamma`` decays exponentially, 0.1 -> 0.01         Sec. 5.3
:class:`ADSGamma`               ``gamma = alpha ** (1/k)``                              Sec. 4.2
:class:`LinearTruncation`       ``L = ceil(T f / N)``                                   App. C.4
:class:`RecognizerTruncation`   ``L = k``                                               App. C.4
:class:`TieredTruncation`       ``L`` = 25/50/75/100 % of ``T``, next tier every N      App. C.5
:class:`RecognizerTiers`        ``L`` = the first tier >= ``k``                         App. C.5
==============================  ======================================================  ==================

Every gamma lies in ``(0, 1)`` and every horizon in ``[1, T]``. Schedules hold no state: the value
is a function of the progress alone (``k`` never decreases), so resuming a run needs nothing
beyond the recognizer's state. :meth:`Schedule.spec` / :func:`schedule_from_spec` round-trip a
schedule through plain JSON.
"""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ADSGamma",
    "ConstantGamma",
    "ExponentialGamma",
    "LinearTruncation",
    "RecognizerTiers",
    "RecognizerTruncation",
    "SCHEDULES",
    "Schedule",
    "ScheduleValue",
    "TieredTruncation",
    "TrainingProgress",
    "check_gamma",
    "parse_frames",
    "schedule_from_spec",
]

#: the discount of the truncation curricula and of the OT baseline (Table 1)
BASELINE_GAMMA = 0.99
TIERS = (0.25, 0.5, 0.75, 1.0)


def parse_frames(text: str, minimum: int = 1) -> int:
    """Environment frames written ``500000``, ``500k``, ``1m`` or ``1.5m`` -> int (at least ``minimum``).

    The one reader of frame counts: method names (``ot-exp500k``) and the command lines' frame flags.

    >>> parse_frames("500k"), parse_frames("1.5M"), parse_frames("0", minimum=0)
    (500000, 1500000, 0)

    :raises ValueError: for text that is no frame count, a fraction of a frame, or a count below ``minimum``
    """
    match = re.fullmatch(r"(\d+(?:\.\d+)?)([km]?)", text.strip().lower())
    if not match:
        raise ValueError(f"cannot read a frame count from {text!r}: write e.g. 250000, 250k or 1.5m.")
    value = float(match.group(1)) * {"": 1, "k": 1_000, "m": 1_000_000}[match.group(2)]
    if value != int(value) or value < minimum:
        raise ValueError(f"a frame count must be a whole number >= {minimum}, got {text!r}.")
    return int(value)


def check_gamma(gamma: Any, what: str = "gamma") -> float:
    """``float(gamma)`` when it lies in the open interval (0, 1), else ``ValueError`` naming ``what``: the one
    check of a discount (schedules, the replay buffers, the callback and the method names use it)."""
    try:
        value = float(gamma)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number in the open interval (0, 1), got {gamma!r}.") from None
    if not (0.0 < value < 1.0):
        raise ValueError(
            f"{what} must lie in the open interval (0, 1), got {gamma!r}: with 1 or more the n-step returns and "
            "Q-values grow without bound, with 0 or less the future is ignored or flipped (the baselines use 0.99)."
        )
    return value


def _check_frames(frames: int | float) -> int:
    if frames != int(frames) or int(frames) < 1:
        raise ValueError(f"frames must be a positive int (environment frames), got {frames!r}.")
    return int(frames)


@dataclass(frozen=True)
class TrainingProgress:
    """Where training stands, as a schedule sees it.

    :param steps: agent steps so far (SB3's ``num_timesteps``, summed over the envs)
    :param frames: environment frames so far (``steps * action_repeat``)
    :param k: the progress recognizer's ``k`` (``None`` without a recognizer)
    :param demo_horizon: ``T``, the full horizon in agent steps (``ADSRewardWrapper.demo_horizon``; ``None``
        when unknown)
    :param recognizer_gamma: the recognizer's discount ``alpha ** (1/k)``
    """

    steps: int
    frames: int
    k: int | None = None
    demo_horizon: int | None = None
    recognizer_gamma: float | None = None


@dataclass(frozen=True)
class ScheduleValue:
    """What the learner applies: the discount and the agent horizon (``None``: full, demos untruncated)."""

    gamma: float
    horizon: int | None = None


class Schedule(ABC):
    """A discount / horizon schedule (see the module docstring).

    Class attributes: ``adaptive`` (reads the recognizer's ``k``) and ``truncates`` (sets a horizon).
    ``rule`` (adaptive schedules) is the progress rule the recognizer should use, ``None`` for any.
    """

    adaptive: bool = False
    truncates: bool = False
    rule: str | None = None

    @abstractmethod
    def __call__(self, progress: TrainingProgress) -> ScheduleValue:
        """The discount and horizon at ``progress``."""

    def params(self) -> dict[str, Any]:
        """Constructor arguments (JSON-compatible)."""
        return {}

    def spec(self) -> dict[str, Any]:
        """``{"type": class name, **params}``, rebuilt by :func:`schedule_from_spec`."""
        return {"type": type(self).__name__, **self.params()}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params().items())
        return f"{type(self).__name__}({args})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Schedule) and self.spec() == other.spec()

    def __hash__(self) -> int:
        return hash(repr(self))

    # helpers of adaptive and truncating schedules
    def _k(self, progress: TrainingProgress) -> int:
        if progress.k is None:
            raise ValueError(f"{self!r} follows the progress recognizer's k, but there is none: use ADSCallback.")
        return int(progress.k)

    def _horizon(self, progress: TrainingProgress) -> int:
        if progress.demo_horizon is None or progress.demo_horizon < 1:
            raise ValueError(
                f"{self!r} truncates the demos and needs the full horizon T (in agent steps): wrap the training "
                "envs with ads_wrappers.ADSRewardWrapper (its demo_horizon), or pass TrainingProgress(demo_horizon=T)."
            )
        return int(progress.demo_horizon)


class ConstantGamma(Schedule):
    """``gamma = g`` throughout (the paper's constant discounts 0.9, 0.93, 0.96, 0.99; 0.99 = OT baseline).

    :param gamma: the discount, in ``(0, 1)``
    """

    def __init__(self, gamma: float = BASELINE_GAMMA) -> None:
        self.gamma = check_gamma(gamma)

    def __call__(self, progress: TrainingProgress) -> ScheduleValue:
        return ScheduleValue(self.gamma)

    def params(self) -> dict[str, Any]:
        return {"gamma": self.gamma}


class ExponentialGamma(Schedule):
    r"""``gamma`` rises from ``start`` to ``end`` over ``frames`` environment frames, then holds ``end``.

    "Exponential" means that ``1 - gamma`` (the effective inverse horizon) decays exponentially:

    .. math::
        1 - \gamma(f) = (1 - \gamma_0) \left(\frac{1 - \gamma_1}{1 - \gamma_0}\right)^{\min(f / N,\, 1)},

    so with the paper's 0.9 -> 0.99, ``1 - gamma`` goes from 0.1 to 0.01, dividing by
    ``sqrt(10)`` every ``N / 2`` frames (the horizon ``1 / (1 - gamma)`` grows from 10 to 100
    geometrically). Monotone for ``start < end``; always inside ``(0, 1)``.

    :param start: discount at frame 0
    :param end: discount from frame ``frames`` on
    :param frames: length of the ramp in environment frames (the paper: 500k and 1M)
    """

    def __init__(self, start: float = 0.9, end: float = BASELINE_GAMMA, frames: int = 1_000_000) -> None:
        self.start = check_gamma(start, "start")
        self.end = check_gamma(end, "end")
        self.frames = _check_frames(frames)

    def __call__(self, progress: TrainingProgress) -> ScheduleValue:
        t = min(max(progress.frames, 0) / self.frames, 1.0)
        gap = (1.0 - self.start) * ((1.0 - self.end) / (1.0 - self.start)) ** t
        return ScheduleValue(1.0 - gap if t < 1.0 else self.end)

    def params(self) -> dict[str, Any]:
        return {"start": self.start, "end": self.end, "frames": self.frames}


class ADSGamma(Schedule):
    """Automatic Discount Scheduling: ``gamma = alpha ** (1/k)``, the progress recognizer's discount.

    ``k`` and ``alpha`` are the recognizer's (``ProgressRecognizer(alpha=...)``); the value is its
    ``gamma`` unchanged. ``rule`` picks the recognizer's rule: ``"paper"`` (Algorithm 1, designed to be
    updated after every training episode) or ``"reference"`` (the authors' code, designed to be updated
    from evaluation rollouts); ``None`` leaves the recognizer as configured. The schedule does not
    decide when the recognizer is updated: the learner does (``ADSCallback``'s ``update_mode``, which
    by default follows the rule and, given explicitly, may differ from it, with a warning).

    :param rule: ``"paper"``, ``"reference"`` or ``None``
    """

    adaptive = True

    def __init__(self, rule: str | None = None) -> None:
        if rule not in (None, "paper", "reference"):
            raise ValueError(f"rule must be 'paper', 'reference' or None, got {rule!r}.")
        self.rule = rule

    def __call__(self, progress: TrainingProgress) -> ScheduleValue:
        if progress.recognizer_gamma is None:
            raise ValueError("ADSGamma needs the progress recognizer's gamma: use it through ADSCallback.")
        return ScheduleValue(check_gamma(progress.recognizer_gamma, "the recognizer's gamma"))

    def params(self) -> dict[str, Any]:
        return {"rule": self.rule}


class _Truncation(Schedule):
    truncates = True

    def __init__(self, gamma: float = BASELINE_GAMMA) -> None:
        self.gamma = check_gamma(gamma)

    @abstractmethod
    def horizon(self, progress: TrainingProgress, full: int) -> int:
        """The horizon before clipping to ``[1, full]``."""

    def __call__(self, progress: TrainingProgress) -> ScheduleValue:
        full = self._horizon(progress)
        return ScheduleValue(self.gamma, min(max(int(self.horizon(progress, full)), 1), full))


class LinearTruncation(_Truncation):
    """Demos truncated to a length growing linearly over ``frames`` frames; the agent's horizon follows.

    ``L(f) = clip(ceil(T * f / N), 1, T)``: 1 step at the start, ``T`` (no truncation) from frame ``N``
    on; ``gamma`` stays fixed (App. C.4: N = 1M).

    :param frames: ``N``, frames until the full horizon
    :param gamma: the fixed discount
    """

    def __init__(self, frames: int = 1_000_000, gamma: float = BASELINE_GAMMA) -> None:
        super().__init__(gamma)
        self.frames = _check_frames(frames)

    def horizon(self, progress: TrainingProgress, full: int) -> int:
        return math.ceil(full * min(max(progress.frames, 0) / self.frames, 1.0))

    def params(self) -> dict[str, Any]:
        return {"frames": self.frames, "gamma": self.gamma}


class RecognizerTruncation(_Truncation):
    """Demos truncated to the recognizer's progress: ``L = clip(k, 1, T)`` agent steps (App. C.4).

    :param rule: the recognizer's rule (``None``: as configured), see :class:`ADSGamma`
    :param gamma: the fixed discount
    """

    adaptive = True

    def __init__(self, rule: str | None = None, gamma: float = BASELINE_GAMMA) -> None:
        super().__init__(gamma)
        self.rule = ADSGamma(rule).rule

    def horizon(self, progress: TrainingProgress, full: int) -> int:
        return self._k(progress)

    def params(self) -> dict[str, Any]:
        return {"rule": self.rule, "gamma": self.gamma}


def _tier_lengths(fractions: Sequence[float], full: int) -> list[int]:
    return [min(max(math.ceil(f * full), 1), full) for f in fractions]


def _check_tiers(fractions: Sequence[float]) -> tuple[float, ...]:
    tiers = tuple(float(f) for f in fractions)
    if not tiers or any(b <= a for a, b in zip(tiers, tiers[1:])) or tiers[0] <= 0 or tiers[-1] != 1.0:
        raise ValueError(f"tiers must increase strictly in (0, 1] and end at 1.0, got {tiers}.")
    return tiers


class TieredTruncation(_Truncation):
    """Tiered curriculum: demos truncated to 25, 50, 75, then 100 % of ``T``, one tier every ``frames`` (App. C.5).

    ``L(f) = ceil(tiers[min(floor(f / N), last)] * T)`` (at least 1); the paper: N = 250k frames.

    :param frames: ``N``, frames per tier
    :param tiers: increasing fractions of ``T`` ending at 1.0
    :param gamma: the fixed discount
    """

    def __init__(self, frames: int = 250_000, tiers: Sequence[float] = TIERS, gamma: float = BASELINE_GAMMA) -> None:
        super().__init__(gamma)
        self.frames = _check_frames(frames)
        self.tiers = _check_tiers(tiers)

    def horizon(self, progress: TrainingProgress, full: int) -> int:
        index = min(max(progress.frames, 0) // self.frames, len(self.tiers) - 1)
        return _tier_lengths(self.tiers, full)[index]

    def params(self) -> dict[str, Any]:
        return {"frames": self.frames, "tiers": list(self.tiers), "gamma": self.gamma}


class RecognizerTiers(_Truncation):
    """Tiered curriculum that advances when the recognizer's ``k`` passes the current tier (App. C.5).

    The tier moves on as soon as ``k`` exceeds its length, so ``L`` is the first tier length
    ``>= k`` (``T`` once ``k`` exceeds every tier); ``k`` never decreases, so neither does ``L``.

    :param rule: the recognizer's rule (``None``: as configured), see :class:`ADSGamma`
    :param tiers: increasing fractions of ``T`` ending at 1.0
    :param gamma: the fixed discount
    """

    adaptive = True

    def __init__(self, rule: str | None = None, tiers: Sequence[float] = TIERS, gamma: float = BASELINE_GAMMA) -> None:
        super().__init__(gamma)
        self.rule = ADSGamma(rule).rule
        self.tiers = _check_tiers(tiers)

    def horizon(self, progress: TrainingProgress, full: int) -> int:
        k = self._k(progress)
        return next((length for length in _tier_lengths(self.tiers, full) if length >= k), full)

    def params(self) -> dict[str, Any]:
        return {"rule": self.rule, "tiers": list(self.tiers), "gamma": self.gamma}


#: schedule classes by name, for :func:`schedule_from_spec` (register a new one here)
SCHEDULES: dict[str, type[Schedule]] = {
    cls.__name__: cls
    for cls in (
        ConstantGamma,
        ExponentialGamma,
        ADSGamma,
        LinearTruncation,
        RecognizerTruncation,
        TieredTruncation,
        RecognizerTiers,
    )
}


def schedule_from_spec(spec: dict[str, Any] | Schedule) -> Schedule:
    """The schedule a :meth:`Schedule.spec` dict describes (a :class:`Schedule` is returned as is)."""
    if isinstance(spec, Schedule):
        return spec
    params = dict(spec)
    name = params.pop("type", None)
    if name not in SCHEDULES:
        raise ValueError(f"Unknown schedule type {name!r} in {spec!r}: use one of {sorted(SCHEDULES)}.")
    return SCHEDULES[name](**params)
