"""The intent -> message assignment as a step of training (beyond the paper).

A trained pair holds a set of messages (the sender's gesture for each one-hot input and the
receiver's logit slot that reads it) and an assignment of intents to them. Gradient descent
moves the messages but never swaps two of them, although a swap can lower the training loss:
the loss is sum_i p_i c_{m(i)}, with c_m the expected cost of message m (its cross-entropy plus
lambda Phi_m / Phi_unit), and by the rearrangement inequality it is least when the most
frequent intent gets the cheapest message, the next the next cheapest, and so on. The cost is
common knowledge, so independently trained pairs that hold the same messages end on the same
assignment: the paper's argument for zero-shot coordination, taken as an exact step.

`relabel` makes the swap exact: the sender's input row of intent i and the receiver's output
column of intent i take those of message perm[i], so the relabelled pair's loss is exactly
sum_i p_i c_{perm[i]}, and its Adam moments are permuted with the parameters.

Sorting by the energy alone (``energy_only``) is the paper's argument itself: the order of the
common-knowledge cost, whether or not it lowers the loss (where the cross-entropies of the
messages differ by more than lambda times their energies, it raises it).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mjcomm.core.intents import window_mask
from mjcomm.game import agents
from mjcomm.game import loss as GL
from mjcomm.game import rules as G

EPISODES_PER_INTENT = 32
"""Episodes per intent with which `message_costs` estimates each message's cost."""


def is_due(protocol_steps: Any, every: int) -> Any:
    """Whether an assignment step follows once ``protocol_steps`` (>= 1) protocol steps are
    done: after every ``every``-th (an int or an integer array, elementwise)."""
    return protocol_steps % every == 0


def rollouts(protocol_iterations: int, every: int, n_intents: int) -> int:
    """Sender episodes the assignment steps of a run roll out: one step after each
    ``every``-th of its ``protocol_iterations`` protocol steps (`is_due`), each
    `EPISODES_PER_INTENT` episodes per intent (`message_costs`)."""
    return protocol_iterations // every * n_intents * EPISODES_PER_INTENT


def message_costs(
    game: G.Game,
    params: G.PairParams,
    condition: G.Condition,
    key: jax.Array,
    first: jax.Array,
    k: jax.Array,
    episodes_per_intent: int = EPISODES_PER_INTENT,
    energy_only: bool = False,
) -> tuple[jax.Array, jax.Array]:
    """(costs, sems), each (N_max,): each message's expected cost in nats, cross-entropy +
    lambda Phi / Phi_unit (``energy_only``: its energy alone, Phi / Phi_unit), and that
    estimate's standard error (the episodes' standard deviation over
    sqrt(episodes_per_intent)).

    Message m is what the pair does for intent m now: ``episodes_per_intent`` episodes of it,
    with the training noise, read by the pair's receiver with its logits masked to the window
    [first, first + k) as in training. Messages outside the window come out as +inf (sem 0).
    """
    n = game.n_intents
    intents = jnp.repeat(jnp.arange(n, dtype=jnp.int32), episodes_per_intent)
    ka, ko = jax.random.split(key)
    episodes = G.generate(game, params.sender, intents, ka, condition)
    obs = G.receiver_view(game, episodes, ko, condition.energy_input, condition.energy_unit)
    logits = GL.mask_logits(agents.receiver_logits(params.receiver, obs), k, first)
    energy = episodes.energy / condition.energy_unit
    cost = (
        energy
        if energy_only
        else GL.cross_entropy(logits, intents) + (condition.energy_weight * energy)
    )
    per_episode = cost.reshape(n, episodes_per_intent)
    per_message = jnp.mean(per_episode, axis=1)
    sem = jnp.std(per_episode, axis=1, ddof=1) / jnp.sqrt(episodes_per_intent)
    inside = window_mask(n, k, first) & jnp.isfinite(per_message)
    return jnp.where(inside, per_message, jnp.inf), jnp.where(inside, sem, 0.0)


def sorted_assignment(
    costs: jax.Array, probs: jax.Array, first: jax.Array | int, k: jax.Array | int
) -> jax.Array:
    """(N_max,) int32 perm: intent i of the window [first, first + k) gets message perm[i], the
    more frequent intent the cheaper message (ties in frequency keep the index order); intents
    outside the window keep their own (perm[i] = i).

    Args:
        costs: (N_max,) each message's cost (`message_costs`).
        probs: (N_max,) the intents' probabilities.
        first, k: the window of intents training draws.
    """
    n = costs.shape[0]
    index = jnp.arange(n, dtype=jnp.int32)
    inside = window_mask(n, k, first)
    cheapest = jnp.argsort(jnp.where(inside, costs, jnp.inf), stable=True)
    # the window's intents, most frequent first; those outside it after them, by index
    frequent = jnp.argsort(jnp.where(inside, -probs, jnp.inf), stable=True)
    chosen = jnp.where(index < k, cheapest, frequent).astype(jnp.int32)
    return index.at[frequent].set(chosen)


def significant(
    perm: jax.Array,
    costs: jax.Array,
    sems: jax.Array,
    probs: jax.Array,
    first: jax.Array | int,
    k: jax.Array | int,
    min_z: float,
) -> jax.Array:
    """(N_max,) int32: ``perm`` where it lowers the assigned cost by more than ``min_z``
    standard errors, else the identity (keep the assignment).

    The gain of moving intent i from message i to message perm[i] is
    G = sum_i p_i (c_i - c_perm[i]) = sum_m c_m (p_m - q_m), with q_m the probability of the
    intent that takes message m; the messages' cost estimates are independent, so
    sd(G) = sqrt(sum_m (p_m - q_m)^2 s_m^2). ``perm`` applies when G > min_z sd(G) and G > 0.

    Args:
        perm: (N_max,) the sorted assignment (`sorted_assignment`).
        costs, sems: (N_max,) each message's cost and its standard error (`message_costs`).
        probs: (N_max,) the intents' probabilities.
        first, k: the window of intents (outside it perm[i] = i).
        min_z: the standard errors a gain must exceed.
    """
    n = costs.shape[0]
    index = jnp.arange(n, dtype=jnp.int32)
    inside = window_mask(n, k, first)
    q = jnp.zeros_like(probs).at[perm].set(probs)  # q[perm[i]] = p_i
    weight = jnp.where(inside, probs - q, 0.0)
    gain = jnp.sum(weight * jnp.where(inside, costs, 0.0))
    sd = jnp.sqrt(jnp.sum(jnp.square(weight * sems)))
    keep = (gain > 0) & (gain > min_z * sd)
    return jnp.where(keep, perm, index).astype(jnp.int32)


def relabel(params: G.PairParams, perm: jax.Array, intent_offset: int) -> G.PairParams:
    """The pair with intent i on message perm[i]: the sender's one-hot input row of intent i
    (row ``intent_offset + i`` of its first layer) and the receiver's logit i (column i of its
    last layer and bias) become those of intent perm[i]. Works on any pytree of the pair's
    structure (Adam's moments too)."""
    sender = jax.tree_util.tree_map(lambda x: x, params.sender)  # a copy to edit
    receiver = jax.tree_util.tree_map(lambda x: x, params.receiver)
    w = sender["layers"][0]["w"]
    rows = w[intent_offset : intent_offset + perm.shape[0]][perm]
    sender["layers"][0]["w"] = w.at[intent_offset : intent_offset + perm.shape[0]].set(rows)
    last = receiver["layers"][-1]
    last["w"] = last["w"][:, perm]
    last["b"] = last["b"][perm]
    return G.PairParams(sender, receiver)


def relabel_tree(tree: Any, perm: jax.Array, intent_offset: int) -> Any:
    """`relabel` applied to every `PairParams` inside ``tree`` (parameters, optimiser state)."""
    return jax.tree_util.tree_map(
        lambda x: relabel(x, perm, intent_offset) if isinstance(x, G.PairParams) else x,
        tree,
        is_leaf=lambda x: isinstance(x, G.PairParams),
    )


def sort_pair(
    game: G.Game,
    params: G.PairParams,
    opt_state: Any,
    condition: G.Condition,
    key: jax.Array,
    step: jax.Array,
    energy_only: bool = False,
    min_z: float = 0.0,
) -> tuple[G.PairParams, Any, jax.Array]:
    """One pair's assignment step after protocol step ``step`` (0-based): its messages'
    costs over that step's window (`message_costs`; ``energy_only``: their energies alone),
    sorted onto the intents by frequency; with ``min_z`` > 0, only when the sort's gain
    exceeds ``min_z`` standard errors (`significant`).

    Returns:
        (params, opt_state, perm (N_max,)): the relabelled pair, its relabelled Adam state and
        the permutation applied (the identity when the assignment was already sorted).
    """
    first, k = GL.active_window(condition, step)
    # the loss's lambda at this step (`GL.energy_weight_at`: constant unless annealed)
    now = condition._replace(energy_weight=GL.energy_weight_at(condition, step))
    costs, sems = message_costs(game, params, now, key, first, k, energy_only=energy_only)
    perm = sorted_assignment(costs, condition.probs, first, k)
    if min_z > 0:
        perm = significant(perm, costs, sems, condition.probs, first, k, min_z)
    offset = game.arm.nq + game.arm.nv + 1
    return relabel(params, perm, offset), relabel_tree(opt_state, perm, offset), perm
