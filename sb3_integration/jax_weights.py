"""The weights of an SBX (JAX) learner as data: flax train states <-> a flat ``{name: tensor}`` dict.

SBX's own ``save`` pickles its policy (flax states included) into the zip; :func:`save_run` keeps run
directories free of pickles, so for an SBX model it stores every array leaf of the model's flax
``TrainState`` s (``policy.actor_state``, ``policy.qf_state``, SAC's ``ent_coef_state``: parameters,
target parameters, optimiser moments, step counters) and its PRNG keys (the model's, and the policy's
``key`` / ``noise_key``) as tensors, named by their path
(``qf_state/params/params/VmapContinuousCritic_0/Dense_0/kernel``), read back with
``torch.load(weights_only=True)``. Loading replaces the leaves of a model built with the run's settings,
all or nothing: a state of another shape is refused, naming the first mismatch, and the model is left as
it was. JAX and flax are imported only here,
and only for an SBX model.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

__all__ = ["JaxWeightsError", "is_jax_model", "jax_weights", "load_jax_weights"]

_KEY = "key"  # the model's PRNG key (SBX draws target-policy noise and dropout from it)


class JaxWeightsError(ValueError):
    """Saved JAX weights that do not fit the model given (the message names the first mismatch)."""


def _states(model: Any) -> dict[str, Any]:
    """``{name: flax TrainState}`` of an SBX model: the policy's ``*_state`` attributes, then the model's."""
    found = {name: value for name, value in vars(model.policy).items() if name.endswith("_state")}
    found.update({name: value for name, value in vars(model).items() if name.endswith("_state") and _is_flax(value)})
    return {name: value for name, value in found.items() if _is_flax(value)}


def _is_flax(value: Any) -> bool:
    return hasattr(value, "apply_fn") and hasattr(value, "params")


def is_jax_model(model: Any) -> bool:
    """Whether ``model`` is an SBX algorithm (its networks live in flax train states, not torch modules)."""
    policy = getattr(model, "policy", None)
    return policy is not None and any(_is_flax(v) for v in vars(policy).values())


def _flat(state: Any) -> dict[str, Any]:
    from flax import serialization, traverse_util

    return traverse_util.flatten_dict(serialization.to_state_dict(state), sep="/", keep_empty_nodes=True)


def _keys(model: Any) -> dict[str, Any]:
    """The PRNG keys SBX keeps: the model's (updates) and its policy's (SAC's exploration: ``key``, ``noise_key``)."""
    found = {_KEY: model.key}
    for name, value in vars(model.policy).items():
        if name.endswith("key") and hasattr(value, "dtype") and hasattr(value, "shape"):
            found[f"policy/{name}"] = value
    return found


def jax_weights(model: Any) -> dict[str, th.Tensor]:
    """Every array leaf of the model's train states, and its PRNG keys, as CPU tensors named by path."""
    out = {}
    for name, state in _states(model).items():
        for path, leaf in _flat(state).items():
            if _is_leaf(leaf):
                out[f"{name}/{path}"] = th.from_numpy(np.array(leaf))
    for name, key in _keys(model).items():
        out[name] = th.from_numpy(np.array(key))
    return out


def load_jax_weights(model: Any, weights: dict[str, th.Tensor]) -> None:
    """Put ``weights`` (from :func:`jax_weights`) into ``model``, built with the run's settings; all or nothing.

    :raises JaxWeightsError: when a leaf is missing, extra, or of another shape or dtype (``model`` unchanged)
    """
    import jax.numpy as jnp
    from flax import serialization, traverse_util

    used, restored = set(), {}
    for name, state in _states(model).items():
        flat = _flat(state)
        for path, leaf in flat.items():
            if _is_leaf(leaf):
                key = f"{name}/{path}"
                flat[path] = jnp.asarray(_fitting(weights, key, leaf))
                used.add(key)
        restored[name] = serialization.from_state_dict(state, traverse_util.unflatten_dict(flat, sep="/"))
    keys = {name: jnp.asarray(_fitting(weights, name, key)) for name, key in _keys(model).items()}
    used |= set(keys)
    extra = sorted(set(weights) - used)
    if extra:
        raise JaxWeightsError(f"the saved weights hold {extra[0]!r}, which the model given does not have")
    for name, state in restored.items():  # everything fits: now change the model
        setattr(model.policy if name in vars(model.policy) else model, name, state)
    model.key = keys.pop(_KEY)
    for name, prng_key in keys.items():
        setattr(model.policy, name.removeprefix("policy/"), prng_key)


def _is_leaf(value: Any) -> bool:
    """An array or a number (a fresh train state counts its steps in a Python int); not an empty node."""
    return hasattr(value, "shape") or isinstance(value, int | float)


def _fitting(weights: dict[str, th.Tensor], key: str, like: Any) -> np.ndarray:
    if key not in weights:
        raise JaxWeightsError(f"the saved weights lack {key!r}")
    value = weights[key].detach().cpu().numpy()
    want = np.asarray(like)
    if value.shape == want.shape == () and value.dtype.kind == want.dtype.kind == "i":
        return value.astype(want.dtype)  # a step counter: a fresh state counts in a Python int, a trained one in int32
    if value.shape != want.shape or (value.dtype != want.dtype and hasattr(like, "dtype")):
        raise JaxWeightsError(
            f"{key!r} was saved as {value.dtype}{list(value.shape)}, the model given has {want.dtype}{list(want.shape)}"
        )
    return value
