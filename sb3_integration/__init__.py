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
``DivergenceGuard``         stops a run on non-finite losses or parameters
``save_run``, ``load_run``  data-only checkpoints (no unpickling)
``parse_method``            the method registry: ``"ot-ads"`` -> a :class:`Method`
==========================  ====================================================================
"""

from __future__ import annotations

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


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
