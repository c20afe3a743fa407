"""Intent distributions: uniform and Zipf over N intents, and the majority baseline."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

DISTRIBUTIONS = ("uniform", "zipf")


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
