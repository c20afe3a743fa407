"""Baseline methods: a sender that ignores its intent (the floor), a scripted sender (no
learning: one fixed gesture per intent, cheaper for more frequent intents), the same gestures
in an intent order of each pair's own (the control for private codes), and REINFORCE, a
model-free sender trained through `mjcomm.game.envs`. Each one's receivers learn by supervised
learning on their sender's episodes (`fit_receivers`)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm.core.intents import sample_intents
from mjcomm.game import agents
from mjcomm.game import loss as GL
from mjcomm.game import rules as G
from mjcomm.methods.api import Agents, SenderFn, Task, register
from mjcomm.methods.gradient import budget_shape


def fit_receivers(
    task: Task,
    sender: SenderFn,
    sender_params: Any,
    receiver_params: Any,
    keys: jax.Array,
    iterations: int,
    batch_size: int,
    learning_rate: float = 3e-3,
) -> tuple[Any, jax.Array]:
    """Receivers (MLPs, leading (A,) axis) trained by cross-entropy on fresh episodes of their
    own sender (one per receiver), ``batch_size`` per iteration; the senders stay as they are.

    Args:
        keys: (A, 2) one key per pair: pair i's episodes at iteration t come from
            ``fold_in(keys[i], t)`` alone, so a pair trains the same alone or in a population.

    Returns:
        (receiver params, (iterations,) mean training accuracy per iteration).
    """
    game = task.game
    optimizer = optax.adam(learning_rate)
    n_actors = jax.tree_util.tree_leaves(receiver_params)[0].shape[0]
    if keys.ndim != 2 or keys.shape[0] != n_actors:
        raise ValueError(f"fit_receivers: keys of shape {keys.shape}: give one per receiver")

    def episodes(s, k):
        ki, ka, ko = jax.random.split(k, 3)
        intents = sample_intents(ki, jnp.asarray(game.probs, jnp.float32), batch_size)
        ep = G.generate(game, s, intents, ka, policy=sender)
        return G.observe(game, ep, ko, task.config.receiver_input), intents

    def loss(r, view, intents):
        logits = agents.receiver_logits(r, view)
        return jnp.mean(GL.cross_entropy(logits, intents)), jnp.mean(
            jnp.argmax(logits, -1) == intents
        )

    def step(carry, t):
        r, s = carry
        step_keys = jax.vmap(lambda k: jax.random.fold_in(k, t))(keys)
        views, intents = jax.vmap(episodes)(sender_params, step_keys)
        grads, acc = jax.vmap(jax.grad(loss, has_aux=True))(r, views, intents)
        updates, s = jax.vmap(optimizer.update)(grads, s, r)
        return (optax.apply_updates(r, updates), s), jnp.mean(acc)

    state = jax.vmap(optimizer.init)(receiver_params)
    (params, _), acc = jax.lax.scan(
        step, (receiver_params, state), jnp.arange(iterations, dtype=jnp.int32)
    )
    return params, acc


def fresh_receivers(task: Task, keys: jax.Array, hidden: int | None = None) -> Any:
    """MLP receivers for ``task``, one per key (leading (A,) axis)."""
    h = hidden or task.config.hidden_size
    return jax.vmap(lambda k: agents.receiver_init(k, task.view_size, task.n_intents, h))(keys)


@dataclasses.dataclass
class SupervisedReceivers:
    """Shared by the baselines: how their receivers are fitted to a fixed sender.

    Attributes:
        receiver_share: the share of the episode budget spent on the receivers.
    """

    receiver_share: float = 1.0

    def fit(self, task: Task, sender: SenderFn, sender_params: Any, keys: jax.Array) -> Any:
        batch, iterations = budget_shape(int(task.episodes * self.receiver_share))
        init_keys, data_keys = jax.vmap(lambda k: jax.random.split(k))(keys).swapaxes(0, 1)
        receivers = fresh_receivers(task, init_keys)  # pair i: from keys[i] alone
        fit = jax.jit(lambda s, r, k: fit_receivers(task, sender, s, r, k, iterations, batch)[0])
        return fit(sender_params, receivers, data_keys)


def intentless_sender(params: Any, observation: jax.Array) -> jax.Array:
    """An MLP sender whose one-hot intent input is cut off: its gestures carry no intent."""
    n_in = params["layers"][0]["w"].shape[0]
    return agents.mlp_sender(params, observation[:n_in])


@register("random")
@dataclasses.dataclass
class RandomSender(SupervisedReceivers):
    """The floor: randomly initialised senders that never learn and never read their intent;
    their receivers can only learn the intent prior (the majority baseline)."""

    name: str = "random"

    def train(self, task: Task, keys: jax.Array) -> Agents:
        arm = task.game.arm
        h = task.config.hidden_size

        def init(k):
            p = agents.mlp_init(k, [arm.nq + arm.nv + 1, h, h, arm.nu])
            return p

        senders = jax.vmap(init)(keys)
        receivers = self.fit(task, intentless_sender, senders, keys)
        return Agents(senders, receivers, intentless_sender, agents.receiver_logits)


def scripted_table(n_intents: int, horizon: int, nu: int, amplitude: float = 1.0) -> np.ndarray:
    """(N, T, nu) pre-squash commands of the scripted sender: intent 0 is rest (no torque);
    intent i >= 1 drives joint (i - 1) mod nu, first forward then (after nu intents) back, held
    for the whole episode, with a strength that grows with i, so rarer intents cost more."""
    table = np.zeros((n_intents, horizon, nu), np.float32)
    for i in range(1, n_intents):
        joint, sweep = (i - 1) % nu, (i - 1) // nu
        sign = 1.0 if sweep % 2 == 0 else -1.0
        table[i, :, joint] = sign * amplitude * (1.0 + 0.25 * (i - 1))
    return table


def scripted_sender(params: Any, observation: jax.Array) -> jax.Array:
    """The scripted sender's action: its table's row for the intent and policy step read from
    the observation (one-hot intent at the end, progress t/T before it)."""
    table = params["table"]  # (N, T, nu)
    n, horizon = table.shape[0], table.shape[1]
    onehot = observation[-n:]
    t = jnp.clip(jnp.round(observation[-n - 1] * horizon).astype(jnp.int32), 0, horizon - 1)
    return onehot @ table[:, t]


@register("scripted")
@dataclasses.dataclass
class ScriptedSender(SupervisedReceivers):
    """A non-learned sender (`scripted_table`) with receivers fitted to it. Every pair holds the
    same code, so it is the benchmark's control for a code shared by construction (CP ≈ SP)."""

    name: str = "scripted"
    amplitude: float = 1.0

    def tables(self, task: Task, keys: jax.Array) -> jax.Array:
        """(P, N, T, nu) each pair's scripted table: `scripted_table` for every pair."""
        c = task.config
        table = scripted_table(c.n_intents, c.horizon, task.action_size, self.amplitude)
        return jnp.broadcast_to(jnp.asarray(table), (keys.shape[0],) + table.shape)

    def train(self, task: Task, keys: jax.Array) -> Agents:
        senders = {"table": self.tables(task, keys)}
        receivers = self.fit(task, scripted_sender, senders, keys)
        return Agents(senders, receivers, scripted_sender, agents.receiver_logits)


def permuted_rows(table: jax.Array, keys: jax.Array) -> jax.Array:
    """(P, N, ...) ``table``'s rows (N, ...) in an order of each pair's own: pair i's rows are
    ``table[jax.random.permutation(fold_in(keys[i], PERMUTATION_STREAM), N)]``, so pair i holds
    the same table alone or in a population, and two keys rarely give the same order."""

    def one(k):
        return table[jax.random.permutation(jax.random.fold_in(k, PERMUTATION_STREAM), len(table))]

    return jax.vmap(one)(keys)


PERMUTATION_STREAM = 7
"""`fold_in` index of a pair's key for `permuted_rows` (its receivers' keys are split from the
key itself, `SupervisedReceivers.fit`)."""


@register("scripted_permuted")
@dataclasses.dataclass
class PermutedScriptedSender(ScriptedSender):
    """The benchmark's control for private codes: `scripted`'s gestures, but each pair assigns
    its intents to them in an order of its own (a uniform random permutation from the pair's
    key, `permuted_rows`), with receivers fitted to it. SP is as `scripted`'s; a receiver reads
    another pair's sender only where their orders agree, so CP falls toward chance (at N = 2,
    half the pairs share an order), and the energy no longer follows frequency."""

    name: str = "scripted_permuted"

    def tables(self, task: Task, keys: jax.Array) -> jax.Array:
        """(P, N, T, nu) the scripted table's rows in each pair's own order."""
        return permuted_rows(super().tables(task, keys)[0], keys)
