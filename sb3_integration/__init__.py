"""Stable-Baselines3 integration of ADS: the relabelling replay buffers, the scheduling callback, the learners.

The public API is the table below (name -> module); each name is imported on first access. Everything
else lives in its module (``sb3_integration.discount``, ``.evaluation``, ``.learner_steps``, ``.zoo``, ...).

==========================  ====================================================================
``ADSCallback``             hosts the progress recognizer, applies the schedule's gamma live
``ADSReplayBuffer``         n-step replay buffer whose rewards are written when an episode ends
``ADSFrameReplayBuffer``    the same for frame stacks, each frame stored once
``DrQTD3``, ``DrQSAC``      DrQ(-v2) learners and policies on augmented pixels
``LeanTD3``                 SB3's TD3 update to the bit, without the work whose result is thrown away
``GAIfOReward``, ``BCO``    the paper's ILfO baselines
``LearnerReward``           the Protocol of a learner-side reward (GAIfOReward is one)
``DivergenceGuard``         stops a run on non-finite losses or parameters
``save_run``, ``load_run``  data-only checkpoints (no unpickling)
``parse_method``            the method registry: ``"ot-ads"`` -> a :class:`Method`
==========================  ====================================================================
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ads_wrappers.lazy import lazy_exports

_EXPORTS = {
    "ADSCallback": "callback",
    "ADSReplayBuffer": "buffers",
    "ADS_DEFAULT_N_STEPS": "buffers",
    "NoReadyTransitionsError": "buffers",
    "PayloadOnRunningEpisodeError": "buffers",
    "ADSFrameReplayBuffer": "frame_buffer",
    "NotAFrameStackError": "frame_buffer",
    "DrQEncoder": "drq",
    "DrQSAC": "drq",
    "DrQSACPolicy": "drq",
    "DrQTD3": "drq",
    "DrQTD3Policy": "drq",
    "Discriminator": "gaifo",
    "GAIfOReward": "gaifo",
    "LearnerReward": "learner_steps",
    "BCO": "bco",
    "BCOPolicy": "bco",
    "InverseDynamicsModel": "bco",
    "LeanTD3": "td3_update",
    "DivergedError": "guards",
    "DivergenceGuard": "guards",
    "DRQV2_DEFAULTS": "hyperparams",
    "TABLE1": "hyperparams",
    "cpu_state_preset": "hyperparams",
    "drq_hyperparams": "hyperparams",
    "Method": "methods",
    "UnknownMethodError": "methods",
    "methods_help": "methods",
    "parse_method": "methods",
    "register_learner": "methods",
    "register_reward": "methods",
    "register_schedule": "methods",
    "CheckpointError": "persistence",
    "UntrustedRunError": "persistence",
    "load_run": "persistence",
    "save_run": "persistence",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:  # the table's names, eagerly, for type checkers (test_structure keeps the two equal)
    from .bco import BCO as BCO
    from .bco import BCOPolicy as BCOPolicy
    from .bco import InverseDynamicsModel as InverseDynamicsModel
    from .buffers import ADS_DEFAULT_N_STEPS as ADS_DEFAULT_N_STEPS
    from .buffers import ADSReplayBuffer as ADSReplayBuffer
    from .buffers import NoReadyTransitionsError as NoReadyTransitionsError
    from .buffers import PayloadOnRunningEpisodeError as PayloadOnRunningEpisodeError
    from .callback import ADSCallback as ADSCallback
    from .drq import DrQEncoder as DrQEncoder
    from .drq import DrQSAC as DrQSAC
    from .drq import DrQSACPolicy as DrQSACPolicy
    from .drq import DrQTD3 as DrQTD3
    from .drq import DrQTD3Policy as DrQTD3Policy
    from .frame_buffer import ADSFrameReplayBuffer as ADSFrameReplayBuffer
    from .frame_buffer import NotAFrameStackError as NotAFrameStackError
    from .gaifo import Discriminator as Discriminator
    from .gaifo import GAIfOReward as GAIfOReward
    from .guards import DivergedError as DivergedError
    from .guards import DivergenceGuard as DivergenceGuard
    from .hyperparams import DRQV2_DEFAULTS as DRQV2_DEFAULTS
    from .hyperparams import TABLE1 as TABLE1
    from .hyperparams import cpu_state_preset as cpu_state_preset
    from .hyperparams import drq_hyperparams as drq_hyperparams
    from .learner_steps import LearnerReward as LearnerReward
    from .methods import Method as Method
    from .methods import UnknownMethodError as UnknownMethodError
    from .methods import methods_help as methods_help
    from .methods import parse_method as parse_method
    from .methods import register_learner as register_learner
    from .methods import register_reward as register_reward
    from .methods import register_schedule as register_schedule
    from .persistence import CheckpointError as CheckpointError
    from .persistence import UntrustedRunError as UntrustedRunError
    from .persistence import load_run as load_run
    from .persistence import save_run as save_run
    from .td3_update import LeanTD3 as LeanTD3


if not TYPE_CHECKING:  # a type checker sees the names above, so a misspelt one is an error
    __getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
