"""Evaluation under one standard protocol: SP/CP, the external observer, energy diagnostics and
the causal check.

- SP and CP: `mjcomm.game.accuracy_matrix` shows each sender's fresh episodes to every
  receiver; `cp_stats` summarises the (P, P) matrix (diagonal: SP; off-diagonal: CP).
- External observer (Bullard et al., "Third-Party Observer Evaluation"): a freshly initialised
  observer watches only training actors, each generating ``observer_batch_size`` fresh episodes
  per iteration, and is tested on fresh episodes of actors it never saw. The population is
  split into ``observer_folds`` disjoint groups; fold f tests on group f and trains on the rest
  (5 folds: the paper's 80/20, every actor tested once). All folds and both observer inputs
  (trajectory, energy) train at once on shared episodes.
- Energy diagnostics: per pair and intent, mean and std of Phi; overlap of neighbouring intents
  (Bhattacharyya coefficient of the two Gaussians); Spearman correlation of intent frequency
  rank and energy rank; the share of pairs whose energy order is exactly the inverse of
  frequency; Kendall tau between pairs' energy orders.
- Causal check (Lowe et al. 2019): messages shuffled across episodes, so they carry no
  information about the intent; accuracy must fall to the majority baseline or below.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm import agents
from mjcomm import game as G
from mjcomm.intents import majority_baseline, sample_intents

OBSERVER_INPUTS = ("trajectory", "energy")


def cp_stats(matrix: np.ndarray) -> dict:
    """SP per pair and CP summary of a (P, P) accuracy matrix (sender i, receiver j).

    Returns:
        sp (P,), sp_mean, cp_mean, cp_std (over the P(P-1) off-diagonal entries), cp_sem
        (cp_std / sqrt(P(P-1))).
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    p = matrix.shape[0]
    off = matrix[~np.eye(p, dtype=bool)]
    return {
        "sp": np.diag(matrix).tolist(),
        "sp_mean": float(np.mean(np.diag(matrix))),
        "cp_mean": float(off.mean()) if off.size else float("nan"),
        "cp_std": float(off.std()) if off.size else float("nan"),
        "cp_sem": float(off.std() / np.sqrt(off.size)) if off.size else float("nan"),
    }


def observer_folds(n_actors: int, n_folds: int, seed: int) -> list[tuple[list[int], list[int]]]:
    """Disjoint test groups covering every actor once: [(train_ids, test_ids)] per fold.

    Actors are shuffled with ``seed`` and cut into ``min(n_folds, n_actors)`` near-equal groups.
    """
    n_folds = min(n_folds, n_actors)
    order = np.random.default_rng(seed).permutation(n_actors)
    groups = np.array_split(order, n_folds)
    folds = []
    for g in groups:
        test = sorted(int(i) for i in g)
        train = sorted(set(range(n_actors)) - set(test))
        folds.append((train, test))
    return folds


class ObserverResult(NamedTuple):
    """curve: (iterations, F) test accuracy of each fold's observer after each iteration."""

    curve: np.ndarray

    def summary(self) -> dict:
        final = self.curve[-1]
        best = self.curve.max(axis=0)
        return {
            "final_per_fold": final.tolist(),
            "best_per_fold": best.tolist(),
            "final_mean": float(final.mean()),
            "final_std": float(final.std()),
            "best_mean": float(best.mean()),
            "best_std": float(best.std()),
            "fold0_final": float(final[0]),
            "curve_mean": self.curve.mean(axis=1).tolist(),
        }


SampleFn = Callable[[jax.Array], tuple[jax.Array, jax.Array]]
"""sample(key) -> (observations (A, B, D), intents (A, B)): fresh episodes of every actor."""


def train_observers(
    sample: SampleFn,
    train_mask: np.ndarray,
    n_intents: int,
    input_size: int,
    hidden: int,
    iterations: int,
    learning_rate: float,
    key: jax.Array,
    shuffled_eval: bool = False,
) -> tuple[ObserverResult, np.ndarray | None]:
    """Trains one fresh observer per fold on shared fresh episodes.

    Args:
        sample: draws fresh episodes of all A actors (see `SampleFn`).
        train_mask: (F, A) bool; fold f trains on actors with True and tests on the rest.
        n_intents, input_size, hidden: observer shape.
        iterations: training iterations; learning_rate: Adam.
        key: PRNG key.
        shuffled_eval: also return the final test accuracy with messages shuffled.

    Returns:
        (ObserverResult, shuffled accuracy (F,) or None).
    """
    train_mask = jnp.asarray(train_mask, dtype=jnp.float32)
    n_folds = train_mask.shape[0]
    optimizer = optax.adam(learning_rate)
    k_init, k_run = jax.random.split(key)
    params = jax.vmap(lambda k: agents.receiver_init(k, input_size, n_intents, hidden))(
        jax.random.split(k_init, n_folds)
    )
    opt_state = jax.vmap(optimizer.init)(params)

    def fold_loss(p, mask, obs, intents):
        logits = agents.receiver_logits(p, obs)  # (A, B, N)
        ce = G.cross_entropy(logits.reshape(-1, n_intents), intents.reshape(-1))
        ce = ce.reshape(intents.shape).mean(axis=1)  # (A,)
        return jnp.sum(ce * mask) / jnp.sum(mask)

    def test_acc(p, mask, obs, intents):
        correct = (jnp.argmax(agents.receiver_logits(p, obs), -1) == intents).mean(axis=1)
        test = 1.0 - mask
        return jnp.sum(correct * test) / jnp.sum(test)

    def step(carry, k):
        p, s = carry
        k_train, k_test = jax.random.split(k)
        obs, intents = sample(k_train)
        grads = jax.vmap(jax.grad(fold_loss), in_axes=(0, 0, None, None))(
            p, train_mask, obs, intents
        )
        updates, s = jax.vmap(optimizer.update)(grads, s, p)
        p = optax.apply_updates(p, updates)
        obs_t, intents_t = sample(k_test)
        acc = jax.vmap(test_acc, in_axes=(0, 0, None, None))(p, train_mask, obs_t, intents_t)
        return (p, s), acc

    @jax.jit
    def run(params, opt_state, k):
        (p, _), curve = jax.lax.scan(step, (params, opt_state), jax.random.split(k, iterations))
        shuffled = None
        if shuffled_eval:
            k_s, k_perm = jax.random.split(k)
            obs, intents = sample(k_s)
            perm = jax.random.permutation(k_perm, obs.shape[1])
            shuffled = jax.vmap(test_acc, in_axes=(0, 0, None, None))(
                p, train_mask, obs[:, perm], intents
            )
        return curve, shuffled

    curve, shuffled = run(params, opt_state, k_run)
    return ObserverResult(np.asarray(curve)), None if shuffled is None else np.asarray(shuffled)


def observer_iterations(config) -> int:
    """The configured observer iterations, or the paper's: 500 for N <= 5, 1000 for N = 10."""
    if config.observer_iterations:
        return config.observer_iterations
    return 500 if config.n_intents <= 5 else 1000


def make_episode_sampler(game: G.Game, senders: agents.Params, batch: int, kind: str) -> SampleFn:
    """Fresh episodes of every actor from the intent distribution, observed as ``kind``."""
    n_actors = jax.tree_util.tree_leaves(senders)[0].shape[0]

    def sample(key):
        def one(sender, k):
            ki, ka, ko = jax.random.split(k, 3)
            intents = sample_intents(ki, jnp.asarray(game.probs), batch)
            episodes = G.generate(game, sender, intents, ka)
            return G.observe(game, episodes, ko, kind), intents

        return jax.vmap(one)(senders, jax.random.split(key, n_actors))

    return sample


def external_observer(
    game: G.Game, senders: agents.Params, key: jax.Array, kinds=OBSERVER_INPUTS
) -> dict:
    """The external-observer evaluation for each observer input in ``kinds``."""
    c = game.config
    n_actors = jax.tree_util.tree_leaves(senders)[0].shape[0]
    folds = observer_folds(n_actors, c.observer_folds, c.seed)
    mask = np.zeros((len(folds), n_actors), dtype=bool)
    for f, (train, _) in enumerate(folds):
        mask[f, train] = True
    iters = observer_iterations(c)
    out = {
        "folds": [{"train": tr, "test": te} for tr, te in folds],
        "iterations": iters,
        "batch_per_actor": c.observer_batch_size,
    }
    for kind in kinds:
        sample = make_episode_sampler(game, senders, c.observer_batch_size, kind)
        result, shuffled = train_observers(
            sample,
            mask,
            c.n_intents,
            game.observation_size(kind),
            c.hidden_size,
            iters,
            c.learning_rate,
            jax.random.fold_in(key, OBSERVER_INPUTS.index(kind)),
            shuffled_eval=True,
        )
        out[kind] = result.summary()
        out[kind]["shuffled_messages"] = float(np.mean(shuffled))
    return out


def shuffled_self_play(game: G.Game, params: G.PairParams, key: jax.Array, batch: int) -> list:
    """Each receiver on its own sender's messages shuffled across episodes: (P,) accuracy."""
    c = game.config

    def one(sender, receiver, k):
        ki, ka, ko, kp = jax.random.split(k, 4)
        intents = sample_intents(ki, jnp.asarray(game.probs), batch)
        obs = G.observe(game, G.generate(game, sender, intents, ka), ko, c.receiver_input)
        obs = obs[jax.random.permutation(kp, batch)]
        return jnp.mean(jnp.argmax(agents.receiver_logits(receiver, obs), -1) == intents)

    n = jax.tree_util.tree_leaves(params.sender)[0].shape[0]
    acc = jax.jit(jax.vmap(one))(params.sender, params.receiver, jax.random.split(key, n))
    return np.asarray(acc).tolist()


def intent_energies(
    game: G.Game, senders: agents.Params, key: jax.Array, per_intent: int
) -> np.ndarray:
    """Phi of ``per_intent`` fresh episodes of every intent for every sender: (P, N, M)."""
    n = game.n_intents
    intents = jnp.repeat(jnp.arange(n, dtype=jnp.int32), per_intent)
    n_actors = jax.tree_util.tree_leaves(senders)[0].shape[0]

    @jax.jit
    def run(senders, keys):
        return jax.vmap(lambda s, k: G.generate(game, s, intents, k).energy)(senders, keys)

    phi = run(senders, jax.random.split(key, n_actors))
    return np.asarray(phi).reshape(n_actors, n, per_intent)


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


def evaluate_population(
    game: G.Game, params: G.PairParams, key: jax.Array, metrics_lines: list[dict] | None = None
) -> dict:
    """The full evaluation of a trained population (what `mjcomm eval` writes to eval.json)."""
    c = game.config
    k_cp, k_obs, k_shuf, k_phi = jax.random.split(key, 4)
    matrix = np.asarray(
        jax.jit(lambda s, r, k: G.accuracy_matrix(game, s, r, k, c.eval_batch_size))(
            params.sender, params.receiver, k_cp
        )
    )
    base = majority_baseline(game.probs)
    per_intent = max(64, c.eval_batch_size // c.n_intents)
    out = {
        "majority_baseline": base,
        "intent_probs": game.probs.tolist(),
        "eval_batch_size": c.eval_batch_size,
        "accuracy_matrix": matrix.tolist(),
        **cp_stats(matrix),
        "observer": external_observer(game, params.sender, k_obs),
        "causal": {
            "receivers_shuffled": shuffled_self_play(game, params, k_shuf, c.eval_batch_size),
        },
        "energy": energy_diagnostics(intent_energies(game, params.sender, k_phi, per_intent)),
        "energy_episodes_per_intent": per_intent,
    }
    out["causal"]["observer_shuffled"] = {
        kind: out["observer"][kind]["shuffled_messages"] for kind in OBSERVER_INPUTS
    }
    if metrics_lines:
        out["energy_over_training"] = energy_over_training(metrics_lines)
    return out
