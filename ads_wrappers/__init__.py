"""Framework-agnostic core of ADS: reward sources, schedules, progress recognizer, reward wrapper, demos.

``ads_wrappers`` depends on numpy, torch, Gymnasium and OpenCV only (never on an RL library; POT is
only the reference the tests compare the Sinkhorn solver with): any learner can consume
:class:`ADSRewardWrapper` through its ``info["ads"]`` contract. Names are imported lazily on first
access, so ``import ads_wrappers.atomic`` (or plotting code) does not pay for torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {
    "ADSRewardWrapper": "wrapper",
    "UnclaimedRewardsError": "wrapper",
    "NonFiniteActionError": "wrapper",
    "INFO_KEY": "contract",
    "ADSPayload": "contract",
    "PayloadError": "contract",
    "check_payload": "contract",
    "make_payload": "contract",
    "RewardScale": "scale",
    "encode_frames": "wrapper",
    "DemoSet": "demos",
    "DemoValidationError": "demo_checks",
    "IdentityEncoder": "encoders",
    "ResNet50Encoder": "encoders",
    "R3MEncoder": "encoders",
    "WeightsUnavailableError": "encoders",
    "make_encoder": "encoders",
    "batched_lis_length": "lis",
    "lis_length": "lis",
    "prefix_lis_table": "lis",
    "OTRewarder": "ot",
    "sinkhorn_stabilized": "sinkhorn",
    "ProgressRecognizer": "progress",
    "gamma_from_progress": "progress",
    "RewardSource": "rewards",
    "RewardResult": "rewards",
    "OTReward": "rewards",
    "GoalReward": "rewards",
    "LISReward": "rewards",
    "lis_members": "rewards",
    "make_reward_source": "rewards",
    "Schedule": "schedules",
    "ScheduleValue": "schedules",
    "TrainingProgress": "schedules",
    "ConstantGamma": "schedules",
    "ExponentialGamma": "schedules",
    "ADSGamma": "schedules",
    "LinearTruncation": "schedules",
    "RecognizerTruncation": "schedules",
    "TieredTruncation": "schedules",
    "RecognizerTiers": "schedules",
    "schedule_from_spec": "schedules",
}
__all__ = [
    "ADSGamma",
    "ADSPayload",
    "ADSRewardWrapper",
    "ConstantGamma",
    "DemoSet",
    "DemoValidationError",
    "ExponentialGamma",
    "GoalReward",
    "INFO_KEY",
    "IdentityEncoder",
    "LISReward",
    "LinearTruncation",
    "OTReward",
    "OTRewarder",
    "PayloadError",
    "ProgressRecognizer",
    "RecognizerTiers",
    "R3MEncoder",
    "RecognizerTruncation",
    "ResNet50Encoder",
    "RewardResult",
    "RewardScale",
    "RewardSource",
    "Schedule",
    "ScheduleValue",
    "TieredTruncation",
    "TrainingProgress",
    "UnclaimedRewardsError",
    "NonFiniteActionError",
    "WeightsUnavailableError",
    "batched_lis_length",
    "check_payload",
    "encode_frames",
    "gamma_from_progress",
    "lis_length",
    "lis_members",
    "make_encoder",
    "make_payload",
    "make_reward_source",
    "prefix_lis_table",
    "schedule_from_spec",
    "sinkhorn_stabilized",
]
__version__ = "0.1.0"

if TYPE_CHECKING:
    from ads_wrappers.contract import INFO_KEY, ADSPayload, PayloadError, check_payload, make_payload
    from ads_wrappers.demo_checks import DemoValidationError
    from ads_wrappers.demos import DemoSet
    from ads_wrappers.encoders import (
        IdentityEncoder,
        R3MEncoder,
        ResNet50Encoder,
        WeightsUnavailableError,
        make_encoder,
    )
    from ads_wrappers.lis import batched_lis_length, lis_length, prefix_lis_table
    from ads_wrappers.ot import OTRewarder
    from ads_wrappers.progress import ProgressRecognizer, gamma_from_progress
    from ads_wrappers.rewards import (
        GoalReward,
        LISReward,
        OTReward,
        RewardResult,
        RewardSource,
        lis_members,
        make_reward_source,
    )
    from ads_wrappers.scale import RewardScale
    from ads_wrappers.schedules import (
        ADSGamma,
        ConstantGamma,
        ExponentialGamma,
        LinearTruncation,
        RecognizerTiers,
        RecognizerTruncation,
        Schedule,
        ScheduleValue,
        TieredTruncation,
        TrainingProgress,
        schedule_from_spec,
    )
    from ads_wrappers.sinkhorn import sinkhorn_stabilized
    from ads_wrappers.wrapper import ADSRewardWrapper, NonFiniteActionError, UnclaimedRewardsError, encode_frames


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'ads_wrappers' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"ads_wrappers.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
