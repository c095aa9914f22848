"""DrQ-v2-style pixel learners for Stable-Baselines3: encoder, random-shift augmentation, TD3/SAC.

What DrQ-v2 (Yarats et al., 2021) does, and which module holds each piece:

* ``encoder`` -- :class:`DrQEncoder`: 4 conv layers (32 channels, 3x3, strides 2,1,1,1, ReLU
  after each) on ``obs / 255 - 0.5``; 84x84 input gives ``32 * 35 * 35 = 39200`` features.
  Orthogonal init (ReLU gain for convolutions) as in DrQ-v2.
* ``augment`` -- ``crop_shift`` / :class:`RandomShift`: pad 4 (replicate), then an independent
  random integer shift per sample, copied as the crop of the padded image (channels-last);
  ``random_shift`` resamples the same shifts bilinearly with ``grid_sample(align_corners=False)`` as
  DrQ-v2 does (equal up to float rounding; the update of ``reference_update=True``).
* ``networks`` -- :class:`DrQCritic`, :class:`DrQTD3Actor`, :class:`DrQSACActor`. Actor and critic
  each have their own trunk ``Linear -> LayerNorm -> Tanh`` (``feature_dim`` 50; ``encoder``)
  and MLP heads (``net_arch``, ``[1024, 1024]`` by default); twin Q heads.
* The convolutional encoder belongs to the critic (``policy.critic.features_extractor``) and is
  trained by the critic loss only. The actor holds an *unregistered* reference to the same
  encoder and always sees ``features.detach()``: the actor loss never reaches the encoder, and
  ``actor.parameters()`` (hence the actor optimiser and the actor Polyak update) never contains
  encoder weights.
* ``policies`` -- :class:`DrQTD3Policy`, :class:`DrQSACPolicy`. The critic target is a full copy
  (encoder + trunk + Q heads), Polyak-averaged with ``tau`` as SB3 does; for TD3 the actor target
  (trunk + MLP) reads the critic target's encoder.
* ``td3``, ``sac`` -- :class:`DrQTD3`, :class:`DrQSAC`, on what ``common`` holds for both.

Why algorithm subclasses are needed (:class:`DrQTD3`, :class:`DrQSAC`): SB3's ``TD3.train`` /
``SAC.train`` pass the raw replay observations to ``actor``, ``actor_target``, ``critic`` and
``critic_target`` separately, so a policy alone can neither apply one augmentation per batch
shared by the critic and actor updates (it would be re-drawn at every call), nor augment the
target computation (target networks are always in eval mode), nor encode the batch only once.
The subclasses override ``train()`` only: they augment ``observations`` and
``next_observations`` of each sampled batch (independent draws, as DrQ-v2), encode once, and
otherwise follow SB3's update line by line (same losses, logging keys, policy delay, Polyak
updates, n-step ``discounts`` read from every batch, ``self.gamma`` read at every step).
Acting (``predict``, ``collect_rollouts``) never augments.

The policies also run under plain ``TD3`` / ``SAC`` (correct detaching, no augmentation), which is
useful for ablations; use ``DrQTD3`` / ``DrQSAC`` for DrQ.

Observations are expected channels-first, pixel values in ``[0, 255]`` (normally ``uint8``,
e.g. ``(9, 84, 84)`` for 3 stacked RGB frames). The replay buffer keeps ``uint8``; batches are
converted to float on the fly. SB3's own ``/255`` (``normalize_images``) is switched off so that
the scaling happens exactly once, inside the encoder.

``__all__`` holds what a user needs: the encoder, the policies and the algorithms. The critic,
the actors and :class:`RandomShift` are importable from here too; helpers such as
``random_shift`` and ``drq_weight_init`` from their modules.
"""

from __future__ import annotations

from sb3_integration.drq.augment import RandomShift as RandomShift
from sb3_integration.drq.encoder import DrQEncoder
from sb3_integration.drq.networks import DrQCritic as DrQCritic
from sb3_integration.drq.networks import DrQSACActor as DrQSACActor
from sb3_integration.drq.networks import DrQTD3Actor as DrQTD3Actor
from sb3_integration.drq.policies import DrQSACPolicy, DrQTD3Policy
from sb3_integration.drq.sac import DrQSAC
from sb3_integration.drq.td3 import DrQTD3

__all__ = ["DrQEncoder", "DrQTD3Policy", "DrQSACPolicy", "DrQTD3", "DrQSAC"]
