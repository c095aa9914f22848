"""Framework-agnostic core of ADS: reward sources, schedules, progress recognizer, reward wrapper, demos.

``ads_wrappers`` imports numpy, torch, Gymnasium, OpenCV, threadpoolctl and tqdm; torchvision (to
download the ImageNet ResNet-50 weights), Minari (``DemoSet.from_minari`` / ``to_minari``) and Meta-World
with MuJoCo (``ads_wrappers.envs``) only where they are used, as optional extras. It never imports an
RL library, and POT is only the reference the tests compare the Sinkhorn solver with: any learner can
consume :class:`ADSRewardWrapper` through its ``info["ads"]`` contract. Names are imported lazily on
first access, so ``import ads_wrappers.atomic`` (or plotting code) does not pay for torch.
"""

from __future__ import annotations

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


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
