"""Energy diagnostics: Phi per pair and intent, the overlap of neighbouring intents, and the
orders of frequency and energy (Spearman, Kendall tau)."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from mjcomm.game import rules as G


def intent_energies(
    game: G.Game,
    senders,
    key: jax.Array,
    n: int,
    per_intent: int,
    condition: G.Condition | None = None,
) -> jax.Array:
    """Phi of ``per_intent`` fresh episodes of each intent 0..n-1 for every sender: (P, n, M)
    (sender p's episodes drawn with the p-th key of ``jax.random.split(key, P)``, with the
    action noise of ``condition``, default the game's own)."""
    intents = jnp.repeat(jnp.arange(n, dtype=jnp.int32), per_intent)
    n_actors = jax.tree_util.tree_leaves(senders)[0].shape[0]
    phi = jax.vmap(lambda s, k: G.generate(game, s, intents, k, condition).energy)(
        senders, jax.random.split(key, n_actors)
    )
    return phi.reshape(n_actors, n, per_intent)


def bhattacharyya(mu1, sd1, mu2, sd2) -> np.ndarray:
    """Bhattacharyya coefficient of N(mu1, sd1^2) and N(mu2, sd2^2): 1 identical, 0 disjoint."""
    v1, v2 = np.square(sd1), np.square(sd2)
    v = np.maximum(v1 + v2, 1e-300)
    d = 0.25 * np.square(mu1 - mu2) / v + 0.5 * np.log(v / np.maximum(2 * np.sqrt(v1 * v2), 1e-300))
    return np.exp(-d)


def _ranks(x: np.ndarray) -> np.ndarray:
    """Average ranks (0-based) of a 1-D array (ties share their mean rank)."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    for v in np.unique(x):
        idx = x == v
        ranks[idx] = ranks[idx].mean()
    return ranks


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    rx, ry = _ranks(np.asarray(x, float)), _ranks(np.asarray(y, float))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    denom = np.sqrt(np.sum(rx**2) * np.sum(ry**2))
    return float(np.sum(rx * ry) / denom) if denom > 0 else float("nan")


def kendall_tau(x: np.ndarray, y: np.ndarray) -> float:
    """Kendall's tau-a between two orderings."""
    n = len(x)
    s = 0.0
    for i, j in itertools.combinations(range(n), 2):
        s += np.sign(x[i] - x[j]) * np.sign(y[i] - y[j])
    return float(s / (n * (n - 1) / 2))


def energy_diagnostics(phi: np.ndarray) -> dict:
    """Diagnostics of per-pair, per-intent energies ``phi`` (P, N, M); intent 0 most frequent.

    Returns:
        mean, std (P, N); neighbour_overlap (P, N-1) Bhattacharyya coefficients of intents
        (i, i+1); spearman (P,) between frequency rank (intent index) and energy rank of the
        means (+1: energy rises exactly as frequency falls); inverse_order_share (share of pairs
        whose means strictly increase with the intent index); kendall_tau_mean over all pairs of
        pairs of their energy orders.
    """
    phi = np.asarray(phi, dtype=np.float64)
    mean, std = phi.mean(axis=2), phi.std(axis=2)
    n_pairs, n = mean.shape
    overlap = bhattacharyya(mean[:, :-1], std[:, :-1], mean[:, 1:], std[:, 1:])
    rank = np.arange(n)
    rho = [spearman(rank, mean[p]) for p in range(n_pairs)]
    inverse = [bool(np.all(np.diff(mean[p]) > 0)) for p in range(n_pairs)]
    taus = [kendall_tau(mean[a], mean[b]) for a, b in itertools.combinations(range(n_pairs), 2)]
    return {
        "mean": mean.tolist(),
        "std": std.tolist(),
        "neighbour_overlap": overlap.tolist(),
        "spearman": rho,
        "spearman_mean": float(np.mean(rho)),
        "inverse_order_share": float(np.mean(inverse)),
        "kendall_tau_mean": float(np.mean(taus)) if taus else float("nan"),
    }


def energy_over_training(metrics_lines: list[dict]) -> dict:
    """Per-intent mean energy over training from metrics.jsonl records: iterations and
    energy_per_intent (L, P, N) (null where an intent was absent from a batch)."""
    return {
        "iteration": [r["iteration"] for r in metrics_lines],
        "phase": [r["phase"] for r in metrics_lines],
        "energy_per_intent": [r["energy_per_intent"] for r in metrics_lines],
    }
