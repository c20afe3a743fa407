"""Intent distributions: uniform and Zipf over N intents, and the majority baseline."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

DISTRIBUTIONS = ("uniform", "zipf")

INTENT_CURRICULA = ("none", "frequency", "rarest_first")
"""``intent_curriculum``: ``none`` trains on every intent throughout; ``frequency`` trains in
N stages of equal length, stage k (1-based) on the k most frequent intents only, so the most
frequent intent enters first; ``rarest_first`` runs the same stages on the k rarest intents,
so the most frequent intent enters last (see `curriculum_window`)."""

CURRICULUM_CREDITS = ("all", "newest")
"""``curriculum_credit``: with an intent curriculum, which episodes' cross-entropy moves the
sender. ``all``: every episode's. ``newest``: for the first half of each stage, only the
episodes of the intent that stage brings in (its energy and the receiver still learn from every
episode), so the newcomer must find a message of its own and the intents before it keep theirs;
then every episode's again (see `arrival`)."""

INTENT_WEIGHTINGS = ("prior", "balanced")
"""``intent_weighting`` of protocol training: ``prior`` draws the training intents from their
distribution, so the loss is E_p[CE] + lambda E_p[Phi] / Phi_unit; ``balanced`` draws them
uniformly (over the intents in training), weights each episode's energy by p_i / u_i, and
shifts the receiver's logits by log(u_i / p_i) in the cross-entropy (logit adjustment), so the
loss is mean_i CE_i + lambda E_p[Phi] / Phi_unit: the sender must tell every intent apart
equally, the energy is still the expected energy under p, and the receiver's own logits are
still the posterior under p (see `training_draw`)."""


def intent_probs(n_intents: int, distribution: str = "zipf", exponent: float = 1.0) -> np.ndarray:
    """Probabilities (N,) of intents 0..N-1.

    Zipf: p_i proportional to 1 / (i + 1)^exponent, so intent 0 is the most frequent
    (N=2, exponent 1: [2/3, 1/3]; N=5 starts 0.438, 0.219; N=10 starts 0.341).
    """
    if n_intents < 2:
        raise ValueError(f"n_intents={n_intents}: need at least 2 intents")
    if distribution == "uniform":
        return np.full(n_intents, 1.0 / n_intents)
    if distribution == "zipf":
        w = 1.0 / np.arange(1, n_intents + 1, dtype=np.float64) ** exponent
        return w / w.sum()
    raise ValueError(f"distribution={distribution!r}: use one of {DISTRIBUTIONS}")


def majority_baseline(probs: np.ndarray) -> float:
    """Accuracy of always guessing the most frequent intent."""
    return float(np.max(probs))


def sample_intents(key: jax.Array, probs: jax.Array, batch_size: int) -> jax.Array:
    """Samples (batch_size,) int32 intents from ``probs`` by inverting the CDF of one uniform
    draw per intent, so trailing zero-probability intents (padding) leave the draws unchanged."""
    probs = jnp.asarray(probs)
    cdf = jnp.cumsum(probs)
    u = jax.random.uniform(key, (batch_size,), dtype=cdf.dtype) * cdf[-1]
    last = jnp.max(jnp.nonzero(probs > 0, size=probs.shape[0], fill_value=0)[0])
    return jnp.minimum(jnp.searchsorted(cdf, u, side="right"), last).astype(jnp.int32)


def curriculum_stage(step: jax.Array, iterations: jax.Array, n_intents: jax.Array) -> jax.Array:
    """How many of the most frequent intents training step ``step`` (0-based) of the frequency
    curriculum draws: k = min(1 + step // ceil(iterations / N), N), N stages of equal length,
    the last one with every intent. Works on Python ints and traced int arrays alike."""
    stage = (iterations + n_intents - 1) // n_intents
    return jnp.minimum(1 + step // stage, n_intents)


def curriculum_window(
    step: jax.Array, iterations: jax.Array, n_intents: jax.Array, rarest_first: jax.Array | bool
) -> tuple[jax.Array, jax.Array]:
    """The intents that step ``step`` (0-based) of a curriculum trains on, as the window
    [first, first + k) of intent indices: k = `curriculum_stage`, and first = 0 (``frequency``:
    the k most frequent) or N - k (``rarest_first``: the k rarest). Returns (first, k)."""
    k = curriculum_stage(step, iterations, n_intents)
    return jnp.where(rarest_first, n_intents - k, 0), k


def arrival(
    step: jax.Array, iterations: jax.Array, n_intents: jax.Array, rarest_first: jax.Array | bool
) -> tuple[jax.Array, jax.Array]:
    """The intent that the curriculum stage of step ``step`` (0-based) brings in, and whether the
    step lies in the first half of that stage (its first ceil(L / 2) steps, L = ceil(iterations /
    N) the stage length) of a stage after the first. Returns (newest, arriving): () int32 and ()
    bool. The newest is k - 1 (``frequency``) or N - k (``rarest_first``), k = `curriculum_stage`.
    """
    first, k = curriculum_window(step, iterations, n_intents, rarest_first)
    newest = jnp.where(rarest_first, first, first + k - 1)
    length = (iterations + n_intents - 1) // n_intents
    arriving = (k > 1) & (step - (k - 1) * length < (length + 1) // 2)
    return newest, arriving


def window_mask(n_max: int, k: jax.Array, first: jax.Array | int = 0) -> jax.Array:
    """(n_max,) bool: the intents first <= i < first + k."""
    i = jnp.arange(n_max)
    return (i >= first) & (i < first + k)


def staged_probs(probs: jax.Array, k: jax.Array, first: jax.Array | int = 0) -> jax.Array:
    """(N,) ``probs`` restricted to the intents [first, first + k) (default: the first ``k``)
    and renormalised over them."""
    kept = jnp.where(window_mask(probs.shape[-1], k, first), probs, 0.0)
    return kept / kept.sum(-1, keepdims=True)


def training_draw(
    probs: jax.Array, k: jax.Array, balanced: jax.Array | bool, first: jax.Array | int = 0
) -> tuple[jax.Array, jax.Array]:
    """The distribution protocol training draws intents from, and each intent's energy weight.

    Args:
        probs: (N,) the intents' distribution p.
        k: () how many intents are in training (`curriculum_window`, or N).
        balanced: () bool, ``intent_weighting = 'balanced'`` (see `INTENT_WEIGHTINGS`).
        first: () the first of them (`curriculum_window`; 0 without a curriculum).

    Returns:
        draw (N,): p restricted to the k intents [first, first + k) and renormalised
        (``prior``), or uniform over them (``balanced``); energy_weight (N,): p_i / draw_i over
        them (1 for ``prior``; 0 elsewhere), so mean(energy_weight[i] * Phi) over draws
        i ~ draw is E_p[Phi].
    """
    target = staged_probs(probs, k, first)
    active = window_mask(probs.shape[-1], k, first)
    uniform = active / jnp.maximum(jnp.sum(active), 1)
    draw = jnp.where(balanced, uniform, target)
    weight = jnp.where(active & (draw > 0), target / jnp.where(draw > 0, draw, 1.0), 0.0)
    return draw, weight
