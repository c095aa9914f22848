"""Framework-agnostic core of ADS: OT proxy rewards, progress recognizer, reward wrapper, demos.

``ads_wrappers`` depends on numpy, torch, POT, Gymnasium and OpenCV only (never on an RL
library): any learner can consume :class:`ADSRewardWrapper` through its ``info["ads"]`` contract.
"""

from ads_wrappers.demos import DemoSet, DemoValidationError
from ads_wrappers.encoders import IdentityEncoder, ResNet50Encoder, WeightsUnavailableError, make_encoder
from ads_wrappers.lis import batched_lis_length, lis_length, prefix_lis_table
from ads_wrappers.ot import OTRewarder, cost_matrix, sinkhorn_log
from ads_wrappers.progress import ProgressRecognizer, gamma_from_progress
from ads_wrappers.wrapper import INFO_KEY, ADSRewardWrapper, encode_frames

__all__ = [
    "ADSRewardWrapper",
    "DemoSet",
    "DemoValidationError",
    "INFO_KEY",
    "IdentityEncoder",
    "OTRewarder",
    "ProgressRecognizer",
    "ResNet50Encoder",
    "WeightsUnavailableError",
    "batched_lis_length",
    "cost_matrix",
    "encode_frames",
    "gamma_from_progress",
    "lis_length",
    "make_encoder",
    "prefix_lis_table",
    "sinkhorn_log",
]
__version__ = "0.1.0"
