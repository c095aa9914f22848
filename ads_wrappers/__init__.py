"""Framework-agnostic core of ADS: reward sources, schedules, progress recognizer, reward wrapper, demos.

``ads_wrappers`` imports numpy, torch, Gymnasium, OpenCV, threadpoolctl and tqdm; torchvision (to
download the ImageNet ResNet-50 weights), Minari (``DemoSet.from_minari`` / ``to_minari``) and Meta-World
with MuJoCo (``ads_wrappers.envs``) only where they are used, as optional extras. It never imports an
RL library, and POT is only the reference the tests compare the Sinkhorn solver with: any learner can
consume :class:`ADSRewardWrapper` through its ``info["ads"]`` contract. Names are imported lazily on
first access, so ``import ads_wrappers.atomic`` (or plotting code) does not pay for torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .lazy import lazy_exports

#: The public names, each with the module (under ``ads_wrappers``) that defines it: the one listing,
#: from which ``__all__``, ``__getattr__`` and ``__dir__`` are derived.
_EXPORTS: dict[str, str] = {
    "ADSRewardWrapper": "wrapper",
    "UnclaimedRewardsError": "wrapper",
    "NonFiniteActionError": "wrapper",
    "INFO_KEY": "contract",
    "ADSPayload": "contract",
    "PayloadError": "contract",
    "check_payload": "contract",
    "make_payload": "contract",
    "MissingADSInfoError": "contract",
    "EpisodeAccumulator": "episodes",
    "EpisodeRecord": "episodes",
    "RewardScale": "scale",
    "DemoSet": "demos",
    "DemoValidationError": "demo_checks",
    "IdentityEncoder": "encoders",
    "ResNet50Encoder": "encoders",
    "R3MEncoder": "encoders",
    "WeightsUnavailableError": "encoders",
    "make_encoder": "encoders",
    "OTRewarder": "ot",
    "sinkhorn_stabilized": "sinkhorn",
    "ProgressRecognizer": "progress",
    "Recognizer": "progress",
    "gamma_from_progress": "progress",
    "RewardSource": "rewards",
    "RewardResult": "rewards",
    "OTReward": "rewards",
    "GoalReward": "rewards",
    "LISReward": "rewards",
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
    "frames_to_steps": "frames",
    "steps_to_frames": "frames",
}
__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"

if TYPE_CHECKING:  # the table's names, eagerly, for type checkers (test_structure keeps the two equal)
    from .contract import INFO_KEY as INFO_KEY
    from .contract import ADSPayload as ADSPayload
    from .contract import MissingADSInfoError as MissingADSInfoError
    from .contract import PayloadError as PayloadError
    from .contract import check_payload as check_payload
    from .contract import make_payload as make_payload
    from .demo_checks import DemoValidationError as DemoValidationError
    from .demos import DemoSet as DemoSet
    from .encoders import IdentityEncoder as IdentityEncoder
    from .encoders import R3MEncoder as R3MEncoder
    from .encoders import ResNet50Encoder as ResNet50Encoder
    from .encoders import WeightsUnavailableError as WeightsUnavailableError
    from .encoders import make_encoder as make_encoder
    from .episodes import EpisodeAccumulator as EpisodeAccumulator
    from .episodes import EpisodeRecord as EpisodeRecord
    from .frames import frames_to_steps as frames_to_steps
    from .frames import steps_to_frames as steps_to_frames
    from .ot import OTRewarder as OTRewarder
    from .progress import ProgressRecognizer as ProgressRecognizer
    from .progress import Recognizer as Recognizer
    from .progress import gamma_from_progress as gamma_from_progress
    from .rewards import GoalReward as GoalReward
    from .rewards import LISReward as LISReward
    from .rewards import OTReward as OTReward
    from .rewards import RewardResult as RewardResult
    from .rewards import RewardSource as RewardSource
    from .rewards import make_reward_source as make_reward_source
    from .scale import RewardScale as RewardScale
    from .schedules import ADSGamma as ADSGamma
    from .schedules import ConstantGamma as ConstantGamma
    from .schedules import ExponentialGamma as ExponentialGamma
    from .schedules import LinearTruncation as LinearTruncation
    from .schedules import RecognizerTiers as RecognizerTiers
    from .schedules import RecognizerTruncation as RecognizerTruncation
    from .schedules import Schedule as Schedule
    from .schedules import ScheduleValue as ScheduleValue
    from .schedules import TieredTruncation as TieredTruncation
    from .schedules import TrainingProgress as TrainingProgress
    from .schedules import schedule_from_spec as schedule_from_spec
    from .sinkhorn import sinkhorn_stabilized as sinkhorn_stabilized
    from .wrapper import ADSRewardWrapper as ADSRewardWrapper
    from .wrapper import NonFiniteActionError as NonFiniteActionError
    from .wrapper import UnclaimedRewardsError as UnclaimedRewardsError


if not TYPE_CHECKING:  # a type checker sees the names above, so a misspelt one is an error
    __getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
