"""Sender, receiver and observer networks: 3-layer ReLU MLPs as plain pytrees (init/apply).

Parameters are dicts ``{"layers": [{"w": (in, out), "b": (out,)}, ...]}``; three linear layers
with ReLU after the first two (the paper's "3-layer feed-forward networks").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

Params = dict


def mlp_init(key: jax.Array, sizes: list[int]) -> Params:
    """He-initialised MLP with layer sizes ``sizes`` (input, hidden..., output)."""
    keys = jax.random.split(key, len(sizes) - 1)
    layers = []
    for k, (n_in, n_out) in zip(keys, zip(sizes[:-1], sizes[1:], strict=True), strict=True):
        w = jax.random.normal(k, (n_in, n_out)) * jnp.sqrt(2.0 / n_in)
        layers.append({"w": w, "b": jnp.zeros((n_out,))})
    return {"layers": layers}


def mlp_apply(params: Params, x: jax.Array) -> jax.Array:
    """Applies the MLP to ``x`` (..., in) -> (..., out); no activation on the last layer."""
    layers = params["layers"]
    for layer in layers[:-1]:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x @ layers[-1]["w"] + layers[-1]["b"]


def sender_input_size(nq: int, nv: int, n_intents: int) -> int:
    """Sender input: qpos (nq), qvel (nv), progress t/T (1), one-hot intent (N)."""
    return nq + nv + 1 + n_intents


def sender_init(key: jax.Array, nq: int, nv: int, nu: int, n_intents: int, hidden: int) -> Params:
    """A sender: (joint state, intent) -> pre-squash torque command (nu,)."""
    params = mlp_init(key, [sender_input_size(nq, nv, n_intents), hidden, hidden, nu])
    # Start near zero torque so every sender begins from the same gentle behaviour.
    params["layers"][-1]["w"] = params["layers"][-1]["w"] * 0.1
    return params


def sender_observation(
    qpos: jax.Array, qvel: jax.Array, progress: jax.Array, intent_onehot: jax.Array
) -> jax.Array:
    """What every sender reads, (nq + nv + 1 + N,): qpos, qvel, progress t/T, one-hot intent."""
    return jnp.concatenate([qpos, qvel, jnp.atleast_1d(progress), intent_onehot])


def mlp_sender(params: Params, observation: jax.Array) -> jax.Array:
    """The MLP sender's action (nu,): pre-squash torque command from `sender_observation`."""
    return mlp_apply(params, observation)


def squash(action: jax.Array, ctrl_low: jax.Array, ctrl_high: jax.Array) -> jax.Array:
    """Torque (nu,) inside the actuator range: ``mid + half * tanh(action)``, so the simulator
    never clamps it and gradients stay smooth."""
    mid = 0.5 * (ctrl_high + ctrl_low)
    half = 0.5 * (ctrl_high - ctrl_low)
    return mid + half * jnp.tanh(action)


def unsquash(torque: np.ndarray, ctrl_low: np.ndarray, ctrl_high: np.ndarray) -> np.ndarray:
    """The pre-squash command (nu,) whose `squash` is ``torque`` (strictly inside the range)."""
    mid = 0.5 * (np.asarray(ctrl_high) + np.asarray(ctrl_low))
    half = 0.5 * (np.asarray(ctrl_high) - np.asarray(ctrl_low))
    return np.arctanh((np.asarray(torque) - mid) / half)


def receiver_init(key: jax.Array, input_size: int, n_intents: int, hidden: int) -> Params:
    """A receiver (or external observer): observation (input_size,) -> logits (N,)."""
    return mlp_init(key, [input_size, hidden, hidden, n_intents])


def receiver_logits(params: Params, observation: jax.Array) -> jax.Array:
    """Logits (..., N) over intents; softmax of these is the receiver's prediction."""
    return mlp_apply(params, observation)
