"""Learner hyperparameters of the paper as keyword arguments for Stable-Baselines3 constructors.

:func:`drq_hyperparams` returns the paper's Table 1 (appendix A.1, "Hyperparameters"; the paper
equips OT, GAIfO and ADS with DrQ-v2), completed where Table 1 is silent by DrQ-v2's defaults
(Yarats et al. 2021, ``facebookresearch/drqv2`` ``config.yaml``). Every value's source:

=======================  ===========  ==================================================================
keyword                  value        source
=======================  ===========  ==================================================================
``buffer_size``          150_000      Table 1 "Replay buffer capacity"
``n_steps``              3            Table 1 "n-step returns"
``batch_size``           512          Table 1 "Mini-batch size"
``gamma``                0.99         Table 1 "Discount (for baselines)"; ADS overrides it live
``learning_rate``        1e-4         Table 1 "Learning rate" (optimiser Adam = SB3's default)
``tau``                  0.005        Table 1 "Critic Q-function soft-update rate"
``net_arch``             [1024, 1024] Table 1 "Hidden dimension" (DrQ-v2: two hidden layers)
``action_noise``         N(0, 0.4)    Table 1 "Exploration noise" (on actions scaled to [-1, 1])
``target_policy_noise``  0.1          Table 1 "Policy noise" clip(N(0, 0.1), -0.3, 0.3)
``target_noise_clip``    0.3          Table 1 "Policy noise"
``policy_delay``         1            Table 1 "Delayed policy update"
``feature_dim``          50           DrQ-v2 ``feature_dim``
``train_freq``           2            DrQ-v2 ``update_every_steps: 2`` (one update every 2 agent steps;
                                      ROT, which the authors' code builds on, uses 2 as well)
``gradient_steps``       1            DrQ-v2 (one update per update step)
``learning_starts``      2000         DrQ-v2 ``num_seed_frames: 4000`` frames / ``action_repeat`` 2
``image_pad``            4            DrQ-v2 random shift ``pad=4`` (DrQTD3 / DrQSAC keyword)
``drqv2_update``         True         DrQ-v2's TD3 update (pixels, TD3 only; :class:`~sb3_integration.drq.DrQTD3`):
                                      the target's next action from the online actor on online-encoder
                                      features, actor loss on the min of both critics, no actor target
=======================  ===========  ==================================================================

``learning_starts`` is in agent steps (SB3 counts calls to ``env.step``), i.e. frames divided by
the action repeat and rounded up (:func:`ads_wrappers.frames.frames_to_steps`): pass ``action_repeat``
if the environment repeats actions differently.

For SAC (not in the paper) the same Table 1 values are used where they apply; the TD3-only keys
(noises, policy delay) are dropped and ``ent_coef="auto_0.1"`` (learned temperature starting at
DrQ's ``init_temperature`` 0.1) and ``target_update_interval=1`` are set.

Usage::

    from sb3_integration.drq import DrQTD3, DrQTD3Policy
    model = DrQTD3(DrQTD3Policy, env, **drq_hyperparams("td3", env=env))

With a custom replay buffer class (e.g. ``ADSReplayBuffer``), SB3 ignores ``n_steps``: also pass
``replay_buffer_kwargs=dict(n_steps=3)`` (or let ``ADSCallback`` copy it).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.noise import NormalActionNoise

from ads_wrappers.frames import frames_to_steps

__all__ = [
    "TABLE1",
    "DRQV2_DEFAULTS",
    "CPU_STATE_LEARNING_RATE",
    "CPU_STATE_SEED_FRAMES",
    "CPU_STATE_TRAIN_FREQ",
    "drq_hyperparams",
    "cpu_state_preset",
]

#: The CPU state preset's departures from Table 1 (see :func:`cpu_state_preset` for the measurements).
CPU_STATE_LEARNING_RATE = 3e-4
CPU_STATE_SEED_FRAMES = 12_000
CPU_STATE_TRAIN_FREQ = 1

#: The paper's Table 1 (learner part), verbatim values.
TABLE1: dict[str, Any] = {
    "replay_buffer_capacity": 150_000,
    "n_step_returns": 3,
    "mini_batch_size": 512,
    "discount_baselines": 0.99,
    "optimizer": "Adam",
    "learning_rate": 1e-4,
    "critic_soft_update_rate": 0.005,
    "hidden_dim": 1024,
    "exploration_noise_std": 0.4,
    "policy_noise_std": 0.1,
    "policy_noise_clip": 0.3,
    "delayed_policy_update": 1,
}

#: DrQ-v2 defaults used where Table 1 is silent (facebookresearch/drqv2 config.yaml).
DRQV2_DEFAULTS: dict[str, Any] = {
    "feature_dim": 50,
    "update_every_steps": 2,
    "num_seed_frames": 4000,
    "action_repeat": 2,
    "image_pad": 4,
}

_ALGOS = ("td3", "sac")
_OBS = ("pixels", "state")


def _resolve_action_dim(action_dim: int | None, env: Any) -> int | None:
    if action_dim is not None:
        if int(action_dim) < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        return int(action_dim)
    if env is not None:
        shape = getattr(env.action_space, "shape", None)
        if not shape:
            raise ValueError("env.action_space has no shape; pass action_dim")
        return int(np.prod(shape))
    return None


def _normal_noise(action_dim: int | None, sigma: float, algo: str) -> NormalActionNoise:
    if action_dim is None:
        raise ValueError(
            f"{algo} exploration noise N(0, {sigma}) needs the action dimension: pass action_dim=... or env=..."
        )
    return NormalActionNoise(mean=np.zeros(action_dim), sigma=sigma * np.ones(action_dim))


def _check(algo: str, obs: str | None = None) -> str:
    algo = algo.lower()
    if algo not in _ALGOS:
        raise ValueError(f"algo must be one of {_ALGOS}, got {algo!r}")
    if obs is not None and obs not in _OBS:
        raise ValueError(f"obs must be one of {_OBS}, got {obs!r}")
    return algo


def _apply_overrides(params: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    policy_overrides = overrides.pop("policy_kwargs", None)
    params.update(overrides)
    if policy_overrides:
        params["policy_kwargs"] = {**params.get("policy_kwargs", {}), **policy_overrides}
    return params


def drq_hyperparams(
    algo: str = "td3",
    obs: str = "pixels",
    action_dim: int | None = None,
    env: Any = None,
    action_repeat: int = DRQV2_DEFAULTS["action_repeat"],
    **overrides: Any,
) -> dict[str, Any]:
    """Paper Table 1 (+ DrQ-v2 defaults) as SB3 constructor keyword arguments.

    :param algo: ``"td3"`` (the paper's DrQ-v2 learner) or ``"sac"``.
    :param obs: ``"pixels"`` -- for :class:`~sb3_integration.drq.DrQTD3` /
        :class:`~sb3_integration.drq.DrQSAC` with the DrQ policies (adds ``feature_dim`` to
        ``policy_kwargs`` and ``image_pad``); ``"state"`` -- for plain ``TD3`` / ``SAC`` with
        ``"MlpPolicy"`` (same learner values, no encoder-specific keys).
    :param action_dim: action dimension, needed for TD3's exploration noise; or give ``env``.
    :param env: environment (Gymnasium or VecEnv) to read the action dimension from.
    :param action_repeat: environment action repeat, to turn DrQ-v2's 4000 seed frames into
        ``learning_starts`` agent steps (default 2, as DrQ-v2 and the paper's Meta-World setup).
    :param overrides: keyword arguments replacing the defaults (``policy_kwargs`` is merged).
    :return: a new dict (safe to modify); does not contain ``policy`` or ``env``.
    """
    algo = _check(algo, obs)
    if action_repeat < 1:
        raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
    dim = _resolve_action_dim(action_dim, env)
    params: dict[str, Any] = {
        "buffer_size": TABLE1["replay_buffer_capacity"],
        "n_steps": TABLE1["n_step_returns"],
        "batch_size": TABLE1["mini_batch_size"],
        "gamma": TABLE1["discount_baselines"],
        "learning_rate": TABLE1["learning_rate"],
        "tau": TABLE1["critic_soft_update_rate"],
        "train_freq": DRQV2_DEFAULTS["update_every_steps"],
        "gradient_steps": 1,
        "learning_starts": frames_to_steps(DRQV2_DEFAULTS["num_seed_frames"], int(action_repeat)),
        "policy_kwargs": {"net_arch": [TABLE1["hidden_dim"], TABLE1["hidden_dim"]]},
    }
    if obs == "pixels":
        params["policy_kwargs"]["feature_dim"] = DRQV2_DEFAULTS["feature_dim"]
        params["image_pad"] = DRQV2_DEFAULTS["image_pad"]
    if algo == "td3":
        params.update(
            action_noise=_normal_noise(dim, TABLE1["exploration_noise_std"], algo),
            target_policy_noise=TABLE1["policy_noise_std"],
            target_noise_clip=TABLE1["policy_noise_clip"],
            policy_delay=TABLE1["delayed_policy_update"],
        )
        if obs == "pixels":  # DrQ-v2's own update (online encoder and actor for the target, no actor target)
            params["drqv2_update"] = True
    else:
        params.update(ent_coef="auto_0.1", target_update_interval=1)
    return _apply_overrides(params, dict(overrides))


def cpu_state_preset(
    algo: str = "td3",
    action_dim: int | None = None,
    env: Any = None,
    action_repeat: int = DRQV2_DEFAULTS["action_repeat"],
    **overrides: Any,
) -> dict[str, Any]:
    """The paper's learner (:func:`drq_hyperparams`) for *state* observations on a CPU (plain
    ``TD3``/``SAC``, ``"MlpPolicy"``): Table 1 and DrQ-v2 except where a CPU budget needs otherwise,
    each departure measured over seeds (README, "Results"; ``benchmarks/results/study*``).

    =======================  ==========  ==========================================================
    keyword                  value       why
    =======================  ==========  ==========================================================
    ``net_arch``             [256, 256]  Table 1's 1024-wide layers train 6-10x slower on a CPU
    ``optimizer_kwargs``     foreach     Adam's multi-tensor step (same parameters bit for bit, 0-8 % faster)
    ``batch_size``           256         Table 1's 512 halved with the width (SB3 zoo size)
    ``learning_rate``        3e-4        Table 1's 1e-4 learns too slowly for 150k frames with the
                                         smaller networks: door-unlock-v3, 150k frames, mean
                                         success over evaluations 0.11 (OT+ADS, 5 seeds) and 0.02
                                         (OT) with 1e-4 and 4000 seed frames, against the values in
                                         the README with 3e-4 and 12k seed frames
    ``learning_starts``      12k frames  with lr 3e-4 (measured together, as above); Table 1 /
                                         DrQ-v2: 4000
    ``train_freq``           1           one update per agent step (DrQ-v2: every 2): with the
                                         values above, door-unlock-v3, 150k frames, mean success
                                         over evaluations 0.25 (OT+ADS) and 0.12 (OT), P(OT+ADS
                                         beats OT) 0.78 (8 x 8 seeds), against 0.15, 0.08 and 0.72
                                         (10 x 5) with an update every 2 steps (README, "Results")
    everything else          Table 1     buffer 150k, 3-step returns, tau 0.005, gamma 0.99,
                                         exploration N(0, 0.4), policy noise 0.1 clipped at 0.3,
                                         policy delay 1; DrQ-v2: one gradient step per update
    =======================  ==========  ==========================================================

    ``overrides`` replace these values; ``policy_kwargs`` is merged over the preset's (``net_arch`` stays
    [256, 256] unless given).
    """
    sizes: dict[str, Any] = {
        "batch_size": 256,
        # Adam's multi-tensor step: bit-identical parameters to the default for-loop step, 0-8 % less
        # time per TD3 update (1.00x-1.08x over three measurements; python -m benchmarks.bench_learner)
        "policy_kwargs": {"net_arch": [256, 256], "optimizer_kwargs": {"foreach": True}},
        "learning_rate": CPU_STATE_LEARNING_RATE,
        "learning_starts": frames_to_steps(CPU_STATE_SEED_FRAMES, int(action_repeat)),
        "train_freq": CPU_STATE_TRAIN_FREQ,
    }
    policy_kwargs = overrides.pop("policy_kwargs", None) or {}
    sizes.update(overrides)
    sizes["policy_kwargs"] = {**sizes["policy_kwargs"], **policy_kwargs}  # net_arch stays 256 unless given
    return drq_hyperparams(algo, "state", action_dim=action_dim, env=env, action_repeat=action_repeat, **sizes)
