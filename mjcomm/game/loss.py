"""What a pair is trained and scored on: the receiver's masked logits, the cross-entropy, one
iteration's loss (`pair_loss`, with the intent curriculum's window) and the accuracy matrices
of self-play and cross-play.

The rollouts and views these read are `mjcomm.game.rules`'; a population vmaps these functions
over its leading pair axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjcomm.core.intents import (
    arrival,
    curriculum_window,
    sample_intents,
    training_draw,
    window_mask,
)
from mjcomm.game import agents
from mjcomm.game.rules import (
    Condition,
    Episodes,
    Game,
    PairParams,
    generate,
    receiver_view,
    split_runs,
    training_mirrors,
)


def mask_logits(logits: jax.Array, n_intents: jax.Array, first: jax.Array | int = 0) -> jax.Array:
    """Logits (..., N_max) with every intent outside [first, first + ``n_intents``) ruled out
    (set to -1e9); by default the intents >= ``n_intents``."""
    return jnp.where(window_mask(logits.shape[-1], n_intents, first), logits, -1e9)


def cross_entropy(logits: jax.Array, intents: jax.Array) -> jax.Array:
    """Per-episode cross-entropy (B,), nats."""
    return -jnp.take_along_axis(jax.nn.log_softmax(logits), intents[:, None], axis=-1)[:, 0]


def energy_per_intent(game: Game, episodes: Episodes) -> jax.Array:
    """Mean Phi per intent (N_max,); NaN for intents absent from the batch."""
    n = game.n_intents
    total = jax.ops.segment_sum(episodes.energy, episodes.intents, num_segments=n)
    count = jax.ops.segment_sum(jnp.ones_like(episodes.energy), episodes.intents, num_segments=n)
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)


def pair_loss(
    game: Game,
    params: PairParams,
    condition: Condition,
    key: jax.Array,
    curriculum: jax.Array | bool = False,
    step: jax.Array | int = 0,
) -> tuple[jax.Array, dict]:
    """One iteration's loss for one pair on a fresh batch, and its metrics.

    Protocol training: intents from ``condition.probs``, loss = mean cross-entropy + lambda *
    mean(Phi) / condition.energy_unit, lambda that of protocol step ``step`` (0-based;
    `energy_weight_at`); with an intent curriculum, that step draws only the k most frequent
    intents, or the k rarest (`active_window`), Zipf
    renormalised over them, and the receiver's logits are masked to them. With
    ``balanced_intents`` the intents are drawn uniformly over those k and each episode's Phi
    is weighted by p_i / u_i, so the penalty is still lambda E_p[Phi] / Phi_unit
    (`mjcomm.core.intents.training_draw`). With ``newest_credit``, in the first half of each
    curriculum stage the episodes of intents other than the stage's newcomer reach the sender
    through their energy alone (`mjcomm.core.intents.arrival`). Torque curriculum
    (``curriculum`` true): intents uniform over the pair's N, loss = mean(Phi) /
    game.energy_unit (the receiver gets no gradient).

    Returns:
        loss (scalar) and metrics: accuracy, cross_entropy (NaN in the curriculum), energy
        (mean Phi), energy_per_intent (N_max,), active_intents (k).
    """
    c = game.config
    ki, ka, ko = jax.random.split(key, 3)
    first, k = active_window(condition, step)
    uniform = (jnp.arange(game.n_intents) < condition.n_intents) / condition.n_intents
    draw, weight = training_draw(condition.probs, k, condition.balanced_intents, first)
    probs = jnp.where(curriculum, uniform, draw)
    k = jnp.where(curriculum, condition.n_intents, k)
    first = jnp.where(curriculum, 0, first)
    intents = sample_intents(ki, probs, c.batch_size)
    # other-play: a key of its own, so that runs without it draw exactly as before
    mirrors = training_mirrors(game, condition, jax.random.fold_in(key, 7), c.batch_size)
    episodes = generate(game, params.sender, intents, ka, condition, mirrors=mirrors)
    obs = receiver_view(game, episodes, ko, condition.energy_input, condition.energy_unit)
    # curriculum_credit = 'newest': while a stage's newcomer arrives, the other intents'
    # episodes reach the sender through their energy alone (the receiver reads them as before)
    if game.holds:
        newest, arriving = arrival(
            jnp.asarray(step), condition.iterations, condition.n_intents, condition.rarest_first
        )
        held = condition.newest_credit & condition.intent_curriculum & arriving & ~curriculum
        held = held & (intents != newest)
        obs = jnp.where(held[:, None], jax.lax.stop_gradient(obs), obs)
    logits = mask_logits(agents.receiver_logits(params.receiver, obs), k, first)
    # balanced draws: the loss reads the logits shifted by log(draw_i / p_i) (logit adjustment),
    # so the receiver's own logits stay the posterior under p (zero shift under 'prior')
    logits = logits - jnp.log(jnp.where(weight > 0, weight, 1.0))
    ce = jnp.mean(cross_entropy(logits, intents))
    mean_phi = jnp.mean(episodes.energy)
    expected_phi = jnp.mean(weight[intents] * episodes.energy)
    penalty = energy_weight_at(condition, step) * (expected_phi / condition.energy_unit)
    loss = jnp.where(curriculum, mean_phi / game.energy_unit, ce + penalty)
    metrics = {
        "accuracy": jnp.where(
            curriculum, jnp.nan, jnp.mean(jnp.argmax(logits, axis=-1) == intents)
        ),
        "cross_entropy": jnp.where(curriculum, jnp.nan, ce),
        "energy": jnp.mean(episodes.energy),
        "energy_per_intent": energy_per_intent(game, episodes),
        "active_intents": k,
    }
    return loss, metrics


def energy_weight_at(condition: Condition, step: jax.Array | int) -> jax.Array:
    """() lambda at protocol step ``step`` (0-based; a step before 0, in the torque curriculum,
    counts as 0): ``energy_weight`` when ``energy_anneal_from`` is 0, else
    ``from * (energy_weight / from) ** min(1, step / (fraction * iterations))``, a geometric
    path from ``energy_anneal_from`` at step 0 to ``energy_weight`` after the first
    ``energy_anneal_fraction`` of the protocol iterations."""
    end, start = condition.energy_weight, condition.energy_anneal_from
    span = jnp.maximum(condition.energy_anneal_fraction * condition.iterations, 1.0)
    done = jnp.clip(jnp.asarray(step, jnp.float32) / span, 0.0, 1.0)
    safe = jnp.where(start > 0, start, 1.0)  # validation: start > 0 only with end > 0
    return jnp.where(start > 0, safe * (end / safe) ** done, end)


def active_window(condition: Condition, step: jax.Array | int) -> tuple[jax.Array, jax.Array]:
    """() int32 (first, k): protocol step ``step`` (0-based) trains on the intents [first,
    first + k): all the pair's N (0, N), or with an intent curriculum
    `mjcomm.core.intents.curriculum_window` (the k most frequent, or the k rarest)."""
    first, staged = curriculum_window(
        jnp.asarray(step), condition.iterations, condition.n_intents, condition.rarest_first
    )
    on = condition.intent_curriculum
    k = jnp.where(on, staged, condition.n_intents).astype(jnp.int32)
    return jnp.where(on, first, 0).astype(jnp.int32), k


def active_intents(condition: Condition, step: jax.Array | int) -> jax.Array:
    """() int32 k: how many intents protocol step ``step`` (0-based) trains on (`active_window`)."""
    return active_window(condition, step)[1]


def accuracy_matrix(
    game: Game,
    senders: agents.Params,
    receivers: agents.Params,
    key: jax.Array,
    batch_size: int,
    condition: Condition | None = None,
) -> jax.Array:
    """Accuracy (P, P) of sender i decoded by receiver j on fresh intents from the distribution.

    The diagonal is self-play; off-diagonal entries are cross-play. Every sender's episodes
    (with its own action and observation noise) are shown to every receiver. All P pairs share
    one ``condition`` (default: the game's own).
    """
    cond = game.condition() if condition is None else condition
    n_pairs = jax.tree_util.tree_leaves(senders)[0].shape[0]
    keys = jax.random.split(key, n_pairs)

    def per_sender(sender, k):
        ki, ka, ko = jax.random.split(k, 3)
        intents = sample_intents(ki, cond.probs, batch_size)
        episodes = generate(game, sender, intents, ka, cond)
        obs = receiver_view(game, episodes, ko, cond.energy_input, cond.energy_unit)
        logits = jax.vmap(agents.receiver_logits, in_axes=(0, None))(receivers, obs)
        logits = mask_logits(logits, cond.n_intents)
        return jnp.mean(jnp.argmax(logits, axis=-1) == intents[None], axis=-1)

    return jax.vmap(per_sender)(senders, keys)


def run_accuracy_matrices(
    game: Game,
    params: PairParams,
    conditions: Condition,
    keys: jax.Array,
    batch_size: int,
) -> jax.Array:
    """`accuracy_matrix` of every run: (R, P_run, P_run) for pairs (R * P_run,) cut into runs of
    ``population_size`` consecutive pairs that share a condition; run r draws with keys[r]."""
    runs, cond = split_runs((params, conditions), game.config.population_size)
    cond = jax.tree_util.tree_map(lambda x: x[:, 0], cond)  # a run's pairs share it

    def one(p, cnd, key):
        return accuracy_matrix(game, p.sender, p.receiver, key, batch_size, cnd)

    return jax.vmap(one)(runs, cond, keys)
