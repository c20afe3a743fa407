"""The discrete-channel domain (the paper's Task 1 and Task 2): its own small referential game.

A sender maps each of N intents to a softmax over A discrete actions; a receiver maps each action
to a softmax over intents. Action a costs Phi(a). Intents follow a Zipf distribution.

Estimator: the **exact expected loss**. With N x A this small, the expectation over intents and
actions is a sum, so

    L = sum_i p(i) sum_a pi(a|i) [ -log rho(i|a) + lambda * Phi(a) ]

is differentiated exactly: no sampling variance and nothing to tune for it (Gumbel-softmax
would add a temperature and bias, REINFORCE variance). Accuracies are exact expectations too:
acc(sender s, receiver r) = sum_i p(i) sum_a pi_s(a|i) rho_r(i|a).

Indexing: actions are numbered 1..A in the paper's Phi(a) = id(a); here action index a = 0..A-1
costs ``a + 1`` in Task 1. Task 2 has 17 actions: one with the unique lowest cost 1, then four
levels (2, 3, 4, 5) of four actions each.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm.core.intents import (
    INTENT_CURRICULA,
    curriculum_window,
    intent_probs,
    staged_probs,
    window_mask,
)

PAPER = {
    1: {"sp": (0.97, 0.97), "cp_zipf": (0.15, 0.12), "cp_energy": (0.58, 0.22), "majority": 0.44},
    2: {"cp_zipf": (0.20, 0.07), "cp_energy": (0.35, 0.2), "majority": 0.44},
}
"""The paper's figures (Bullard et al.): Task 1 SP 0.97 in both conditions, CP 0.15 +- 0.12
(Zipf only) vs 0.58 +- 0.22 (Zipf + energy); Task 2 CP 0.20 +- 0.07 vs 0.35 +- 0.2; the
majority class has probability 0.44."""


def task_energies(task: int) -> np.ndarray:
    """Phi(a) per action: Task 1 (10 actions) costs 1..10; Task 2 (17) 1, 2x4, 3x4, 4x4, 5x4."""
    if task == 1:
        return np.arange(1, 11, dtype=np.float64)
    if task == 2:
        return np.array([1.0] + [float(level) for level in (2, 3, 4, 5) for _ in range(4)])
    raise ValueError(f"task={task}: use 1 or 2")


@dataclasses.dataclass(frozen=True)
class DiscreteConfig:
    """Configuration of the discrete-channel experiment."""

    task: int = 1
    """1 (10 actions, Phi(a) = a + 1 for a = 0..9) or 2 (17 actions: one of energy 1, four
    each of energies 2 to 5); see `task_energies`."""
    n_intents: int = 5
    """N intents, Zipf distributed."""
    zipf_exponent: float = 1.0
    """Zipf exponent."""
    energy_weight: float = 0.1
    """lambda of the Zipf + energy condition (the Zipf-only condition uses 0)."""
    pairs: int = 5
    """Independently trained sender-receiver pairs per seed (the paper: 5)."""
    seeds: int = 10
    """Independent populations; results are reported as mean +- std over seeds."""
    seed: int = 0
    """Root seed; population s, pair i starts from fold_in(fold_in(PRNGKey(seed), s), i)."""
    iterations: int = 5000
    """Adam steps on the exact expected loss."""
    learning_rate: float = 0.01
    """Adam learning rate."""
    init_scale: float = 0.01
    """Std of the initial logits of sender and receiver: small, so that no pair starts with a
    built-in preference and the first gradients (energy, weighted by intent frequency) shape
    the protocol; 1.0 is a plain random start."""
    anneal_from: float = 0.0
    """Energy curriculum of the Zipf + energy condition: lambda starts at this value and decays
    geometrically to ``energy_weight`` over the first ``anneal_fraction`` of training
    (0: constant lambda, plain exact-gradient training)."""
    anneal_fraction: float = 0.5
    """Share of the iterations over which lambda is annealed."""
    intent_curriculum: str = "none"
    """'none', 'frequency' or 'rarest_first': training runs in N equal stages, and stage k
    draws only the k most frequent intents ('frequency') or the k rarest ('rarest_first'),
    Zipf renormalised over them, receivers' logits masked to them, so each new intent must
    find an action the earlier ones left free (see `stage_intents`)."""


def stage_intents(cfg: DiscreteConfig, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The intents [first, first + k) iteration ``t`` trains on, as (first, k): all N (0, N)
    without a curriculum; with one, `mjcomm.core.intents.curriculum_window` (N stages of
    equal length, the last one with every intent)."""
    if cfg.intent_curriculum == "none":
        return jnp.asarray(0), jnp.asarray(cfg.n_intents)
    rarest = cfg.intent_curriculum == "rarest_first"
    return curriculum_window(t, cfg.iterations, cfg.n_intents, rarest)


class DiscretePair(NamedTuple):
    """Logits of one pair (populations add leading axes).

    sender: (N, A) logits of pi(a | i). receiver: (A, N) logits of rho(i | a).
    """

    sender: jax.Array
    receiver: jax.Array


def expected_loss(
    pair: DiscretePair,
    probs: jax.Array,
    energies: jax.Array,
    energy_weight: float,
    n_active: jax.Array | None = None,
    first: jax.Array | int = 0,
) -> jax.Array:
    """Exact expected loss sum_i p(i) sum_a pi(a|i) [-log rho(i|a) + lambda Phi(a)].

    ``n_active``: the receiver's softmax runs over the ``n_active`` intents from ``first`` only
    (the others' logits masked); None: over all. Intents with p(i) = 0 add nothing."""
    pi = jax.nn.softmax(pair.sender, axis=-1)  # (N, A)
    logits = pair.receiver
    if n_active is not None:
        logits = jnp.where(window_mask(logits.shape[-1], n_active, first), logits, -1e9)
    log_rho = jax.nn.log_softmax(logits, axis=-1)  # (A, N)
    ce = -jnp.sum(jnp.where(probs[:, None] > 0, probs[:, None] * pi * log_rho.T, 0.0))
    energy = jnp.sum(probs[:, None] * pi * energies[None, :])
    return ce + energy_weight * energy


def accuracy(sender_logits: jax.Array, receiver_logits: jax.Array, probs: jax.Array) -> jax.Array:
    """Expected accuracy sum_i p(i) sum_a pi(a|i) rho(i|a) of one sender with one receiver."""
    pi = jax.nn.softmax(sender_logits, axis=-1)
    rho = jax.nn.softmax(receiver_logits, axis=-1)
    return jnp.sum(probs[:, None] * pi * rho.T)


def confusion(sender_logits: jax.Array, receiver_logits: jax.Array) -> jax.Array:
    """p(predicted j | true i) (N, N) of one sender with one receiver."""
    pi = jax.nn.softmax(sender_logits, axis=-1)
    rho = jax.nn.softmax(receiver_logits, axis=-1)
    return pi @ rho


def accuracy_matrix(pairs: DiscretePair, probs: jax.Array) -> jax.Array:
    """(P, P) accuracy of sender i with receiver j; pairs have a leading (P,) axis."""
    return jax.vmap(lambda s: jax.vmap(lambda r: accuracy(s, r, probs))(pairs.receiver))(
        pairs.sender
    )


def sp_cp(matrix: np.ndarray) -> dict:
    """Self-play (diagonal) and cross-play (off-diagonal) mean and std of a (P, P) matrix."""
    matrix = np.asarray(matrix)
    off = matrix[~np.eye(matrix.shape[0], dtype=bool)]
    diag = np.diag(matrix)
    return {
        "sp_mean": float(diag.mean()),
        "sp_std": float(diag.std()),
        "cp_mean": float(off.mean()),
        "cp_std": float(off.std()),
    }


def optimal_protocol(energies: np.ndarray, n_intents: int) -> np.ndarray:
    """The energy-optimal zero-shot protocol: intents in order of frequency (0 first) each take
    the cheapest action not yet taken (ties broken by the lowest index). Returns (N,) actions."""
    order = np.argsort(energies, kind="stable")
    return order[:n_intents].copy()


def matches_optimal(sender_logits: np.ndarray, energies: np.ndarray) -> bool:
    """Whether a sender's argmax protocol is energy-optimal: injective and each intent's action
    costs what the optimal protocol's does (so permutations within tied levels count)."""
    protocol = np.argmax(np.asarray(sender_logits), axis=-1)
    n = protocol.shape[0]
    if len(set(protocol.tolist())) != n:
        return False
    best = energies[optimal_protocol(energies, n)]
    return bool(np.allclose(energies[protocol], best))


def train_population(cfg: DiscreteConfig, energy_weight: float) -> DiscretePair:
    """Trains ``seeds x pairs`` pairs at once (vmapped); returns logits with axes (S, P, ...)."""
    energies = jnp.asarray(task_energies(cfg.task))
    probs = jnp.asarray(intent_probs(cfg.n_intents, "zipf", cfg.zipf_exponent))
    n_actions = energies.shape[0]
    optimizer = optax.adam(cfg.learning_rate)

    def train_pair(key):
        ks, kr = jax.random.split(key)
        pair = DiscretePair(
            cfg.init_scale * jax.random.normal(ks, (cfg.n_intents, n_actions)),
            cfg.init_scale * jax.random.normal(kr, (n_actions, cfg.n_intents)),
        )

        def loss(p, t):
            first, k = stage_intents(cfg, t)
            staged = staged_probs(probs, k, first)
            return expected_loss(p, staged, energies, weight_at(t), k, first)

        grad_fn = jax.grad(loss)

        def step(carry, t):
            p, opt_state = carry
            updates, opt_state = optimizer.update(grad_fn(p, t), opt_state, p)
            return (optax.apply_updates(p, updates), opt_state), None

        steps = jnp.arange(cfg.iterations)
        (pair, _), _ = jax.lax.scan(step, (pair, optimizer.init(pair)), steps)
        return pair

    def weight_at(t):
        if energy_weight == 0.0 or cfg.anneal_from <= 0.0:
            return jnp.asarray(energy_weight)
        horizon = max(1.0, cfg.anneal_fraction * cfg.iterations)
        frac = jnp.clip(t / horizon, 0.0, 1.0)
        return cfg.anneal_from * (energy_weight / cfg.anneal_from) ** frac

    root = jax.random.PRNGKey(cfg.seed)
    keys = jax.vmap(
        lambda s: jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(root, s), i))(
            jnp.arange(cfg.pairs)
        )
    )(jnp.arange(cfg.seeds))
    return jax.jit(jax.vmap(jax.vmap(train_pair)))(keys)


def run_experiment(cfg: DiscreteConfig) -> dict:
    """Both conditions (Zipf only, Zipf + energy): per-seed SP/CP, mean +- std over seeds, the
    policies and confusion matrices of seed 0, and how many senders found the optimal protocol."""
    energies = task_energies(cfg.task)
    probs = intent_probs(cfg.n_intents, "zipf", cfg.zipf_exponent)
    out = {
        "task": cfg.task,
        "config": dataclasses.asdict(cfg),
        "energies": energies.tolist(),
        "intent_probs": probs.tolist(),
        "majority_baseline": float(probs.max()),
        "optimal_protocol": optimal_protocol(energies, cfg.n_intents).tolist(),
        "paper": PAPER[cfg.task],
        "conditions": {},
    }
    for name, weight in (("zipf", 0.0), ("zipf_energy", cfg.energy_weight)):
        pairs = jax.device_get(train_population(cfg, weight))
        per_seed = []
        for s in range(cfg.seeds):
            pop = DiscretePair(pairs.sender[s], pairs.receiver[s])
            matrix = np.asarray(accuracy_matrix(pop, jnp.asarray(probs)))
            per_seed.append({"matrix": matrix.tolist(), **sp_cp(matrix)})
        sp = np.array([r["sp_mean"] for r in per_seed])
        cp = np.array([r["cp_mean"] for r in per_seed])
        found = sum(
            matches_optimal(pairs.sender[s, i], energies)
            for s in range(cfg.seeds)
            for i in range(cfg.pairs)
        )
        protocols = np.argmax(np.asarray(pairs.sender), axis=-1)  # (S, P, N)
        shared = int(np.sum(np.all(protocols == protocols[:, :1], axis=(1, 2))))
        seed0 = DiscretePair(pairs.sender[0], pairs.receiver[0])
        out["conditions"][name] = {
            "energy_weight": weight,
            "sp_mean": float(sp.mean()),
            "sp_std_over_seeds": float(sp.std()),
            "cp_mean": float(cp.mean()),
            "cp_std_over_seeds": float(cp.std()),
            "cp_std_within_seed_mean": float(np.mean([r["cp_std"] for r in per_seed])),
            "optimal_protocol_found": int(found),
            "senders": cfg.seeds * cfg.pairs,
            "seeds_with_one_protocol": shared,
            "per_seed": per_seed,
            "seed0": _pair_views(seed0, cfg.pairs),
        }
    return out


def _pair_views(pop: DiscretePair, n_pairs: int) -> dict:
    """Per pair of one population: policies and p(predicted | true) in SP and in CP."""
    conf = np.array(
        [
            [np.asarray(confusion(pop.sender[i], pop.receiver[j])) for j in range(n_pairs)]
            for i in range(n_pairs)
        ]
    )  # (P, P, N, N)
    off = ~np.eye(n_pairs, dtype=bool)
    return {
        "sender_policy": np.asarray(jax.nn.softmax(pop.sender, -1)).tolist(),
        "receiver_policy": np.asarray(jax.nn.softmax(pop.receiver, -1)).tolist(),
        "sp_confusion": np.array([conf[i, i] for i in range(n_pairs)]).tolist(),
        "cp_confusion": np.array([conf[i][off[i]].mean(0) for i in range(n_pairs)]).tolist(),
    }


def validate(cfg: DiscreteConfig) -> None:
    """Raises ValueError naming the first bad value and its fix."""
    if cfg.task not in (1, 2):
        raise ValueError(f"--task {cfg.task}: use 1 or 2")
    if cfg.n_intents < 2 or cfg.n_intents > task_energies(cfg.task).shape[0]:
        raise ValueError(f"n_intents={cfg.n_intents}: use 2..{task_energies(cfg.task).shape[0]}")
    for name in ("pairs", "seeds", "iterations"):
        if getattr(cfg, name) <= 0:
            raise ValueError(f"--{name} {getattr(cfg, name)}: must be a positive integer")
    if cfg.pairs < 2:
        raise ValueError(f"--pairs {cfg.pairs}: cross-play needs at least 2 pairs")
    for name in ("energy_weight", "init_scale", "anneal_from"):
        if getattr(cfg, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(cfg, name)}: must be >= 0")
    if cfg.learning_rate <= 0:
        raise ValueError(f"--learning-rate {cfg.learning_rate}: must be > 0")
    if cfg.intent_curriculum not in INTENT_CURRICULA:
        raise ValueError(
            f"--intent-curriculum {cfg.intent_curriculum!r}: use one of {INTENT_CURRICULA}"
        )


def format_result(result: dict) -> str:
    """A readable table of both conditions beside the paper's figures (labelled as the paper's)."""
    paper = result["paper"]
    seeds = result["config"]["seeds"]
    lines = [
        f"discrete channel, task {result['task']}: {result['config']['n_intents']} intents (Zipf), "
        f"{len(result['energies'])} actions, {result['config']['pairs']} pairs x {seeds} seeds",
        f"majority baseline {result['majority_baseline']:.3f} (paper: {paper['majority']})",
        f"{'condition':<14}{'SP (mjcomm)':>16}{'CP (mjcomm)':>16}{'CP (paper)':>14}"
        f"{'optimal found':>16}",
    ]
    for name, key in (("zipf", "cp_zipf"), ("zipf_energy", "cp_energy")):
        c = result["conditions"][name]
        pm, ps = paper[key]
        lines.append(
            f"{name:<14}{c['sp_mean']:>9.3f} ± {c['sp_std_over_seeds']:.3f}"
            f"{c['cp_mean']:>9.3f} ± {c['cp_std_over_seeds']:.3f}{pm:>8.2f} ± {ps:<4}"
            f"{c['optimal_protocol_found']:>10d} / {c['senders']}"
        )
    lines.append("± is the std over seeds of each seed's mean; the paper's ± is over its 5 pairs.")
    return "\n".join(lines)
