"""The external observer (Bullard et al., "Third-Party Observer Evaluation"): observers that
watch only training actors and are tested on actors they never saw, all folds and both inputs
(trajectory, energy) trained at once on shared episodes; and the grouping of a grid's runs by
episode length that the evaluation shares."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm.core.intents import sample_intents
from mjcomm.game import agents
from mjcomm.game import episodes as E
from mjcomm.game import loss as GL
from mjcomm.game import rules as G

OBSERVER_INPUTS = ("trajectory", "energy")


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
        """The test accuracy after the last iteration (no figure is chosen on the test curve:
        its maximum would be selected on the test set)."""
        final = self.curve[-1]
        return {
            "final_per_fold": final.tolist(),
            "final_mean": float(final.mean()),
            "final_std": float(final.std()),
            "fold0_final": float(final[0]),
            "curve_mean": self.curve.mean(axis=1).tolist(),
        }


SampleFn = Callable[[jax.Array], tuple[dict, jax.Array]]
"""sample(key) -> ({kind: observations (A, B, D_kind)}, intents (A, B)): fresh episodes of every
actor, seen by each observer kind."""


def observer_params(
    key: jax.Array, n_folds: int, input_size: int, n_intents: int, hidden: int, n_max: int = 0
) -> agents.Params:
    """F fresh observers (leading (F,) axis), logits padded with zeros to ``n_max`` (if larger)."""
    params = jax.vmap(lambda k: agents.receiver_init(k, input_size, n_intents, hidden))(
        jax.random.split(key, n_folds)
    )
    pad = max(n_max - n_intents, 0)
    last = params["layers"][-1]
    last["w"] = jnp.pad(last["w"], ((0, 0), (0, 0), (0, pad)))
    last["b"] = jnp.pad(last["b"], ((0, 0), (0, pad)))
    return params


def train_observers(
    sample: SampleFn,
    train_mask: jax.Array,
    params: dict,
    n_intents: jax.Array,
    iterations: int,
    learning_rate: float,
    key: jax.Array,
) -> tuple[dict, dict]:
    """Trains one observer per fold and kind on shared fresh episodes (pure; jit or vmap it).

    Every iteration i draws fresh episodes of all actors with fold_in(k, i) (k from ``key``).
    Fold f tests its observer on the episodes of the actors it never trains on, then trains on
    those of the others. So one draw serves both: the test episodes are fresh to the observer
    (it sees those actors in no iteration), and the test after update i uses the draw of
    iteration i + 1 (a draw after the last update for the final one). The first n iterations
    of a longer run are those of an n-iteration run.

    Args:
        sample: draws fresh episodes of all A actors (see `SampleFn`).
        train_mask: (F, A); fold f trains on actors with 1 and tests on the rest.
        params: {kind: observers with a leading (F,) axis} (see `observer_params`).
        n_intents: () the number of intents (logits beyond it are masked).
        iterations: training iterations (static).
        learning_rate: Adam.
        key: PRNG key.

    Returns:
        ({kind: (iterations, F) test accuracy after each iteration}, {kind: (F,) final test
        accuracy with the test messages shuffled across episodes}).
    """
    key, k_shuffle = jax.random.split(key)
    tested, update = observer_steps(train_mask, n_intents, learning_rate)
    optimizer = optax.adam(learning_rate)
    opt_state = {k: jax.vmap(optimizer.init)(p) for k, p in params.items()}

    def step(carry, i):
        p, s = carry
        obs, intents = sample(jax.random.fold_in(key, i))
        p, s, acc = update(p, s, obs, intents)
        return (p, s), acc

    (p, _), before = jax.lax.scan(step, (params, opt_state), jnp.arange(iterations))
    obs, intents = sample(jax.random.fold_in(key, iterations))
    final = tested(p, obs, intents)
    curves = {kind: jnp.concatenate([before[kind][1:], final[kind][None]]) for kind in p}
    perm = jax.random.permutation(k_shuffle, intents.shape[1])
    shuffled = tested(p, {kind: o[:, perm] for kind, o in obs.items()}, intents)
    return curves, shuffled


def observer_steps(
    train_mask: jax.Array, n_intents: jax.Array, learning_rate: float
) -> tuple[Callable, Callable]:
    """The two steps of `train_observers` (pure): ``tested(p, obs, intents) -> {kind: (F,)}``,
    each fold's accuracy on the actors it does not train on, and ``update(p, opt_state, obs,
    intents) -> (p, opt_state, tested before the update)``, one Adam step per fold and kind.

    Args:
        train_mask: (F, A); fold f trains on actors with 1 and tests on the rest.
        n_intents: () the number of intents (logits beyond it are masked).
        learning_rate: Adam's.
    """
    train_mask = jnp.asarray(train_mask, dtype=jnp.float32)
    optimizer = optax.adam(learning_rate)

    def logits_of(p, obs):
        return GL.mask_logits(agents.receiver_logits(p, obs), n_intents)  # (A, B, N)

    def fold_loss(p, mask, obs, intents):
        logits = logits_of(p, obs)
        ce = GL.cross_entropy(logits.reshape(-1, logits.shape[-1]), intents.reshape(-1))
        ce = ce.reshape(intents.shape).mean(axis=1)  # (A,)
        return jnp.sum(ce * mask) / jnp.sum(mask)

    def test_acc(p, mask, obs, intents):
        correct = (jnp.argmax(logits_of(p, obs), -1) == intents).mean(axis=1)
        test = 1.0 - mask
        return jnp.sum(correct * test) / jnp.sum(test)

    def tested(p, obs, intents):
        return {
            kind: jax.vmap(test_acc, in_axes=(0, 0, None, None))(
                p[kind], train_mask, obs[kind], intents
            )
            for kind in p
        }

    def update(p, s, obs, intents):
        acc = tested(p, obs, intents)  # of the observers before this update
        new_p, new_s = {}, {}
        for kind in p:
            grads = jax.vmap(jax.grad(fold_loss), in_axes=(0, 0, None, None))(
                p[kind], train_mask, obs[kind], intents
            )
            updates, s_k = jax.vmap(optimizer.update)(grads, s[kind], p[kind])
            new_p[kind], new_s[kind] = optax.apply_updates(p[kind], updates), s_k
        return new_p, new_s, acc

    return tested, update


def observer_iterations(config) -> int:
    """The configured observer iterations, or the paper's: 500 for N <= 5, 1000 for N = 10."""
    if config.observer_iterations:
        return config.observer_iterations
    return 500 if config.n_intents <= 5 else 1000


def episode_sampler(
    game: G.Game, senders: agents.Params, condition: G.Condition, batch: int, kinds
) -> SampleFn:
    """Fresh episodes of every actor from ``condition``'s intent distribution, seen as each of
    ``kinds``; the kinds share the episodes."""
    n_actors = jax.tree_util.tree_leaves(senders)[0].shape[0]

    def sample(key):
        def one(sender, k):
            ki, ka, ko = jax.random.split(k, 3)
            intents = sample_intents(ki, condition.probs, batch)
            episodes = G.generate(game, sender, intents, ka, condition)
            unit = condition.energy_unit
            return {kind: G.observe(game, episodes, ko, kind, unit) for kind in kinds}, intents

        return jax.vmap(one)(senders, jax.random.split(key, n_actors))

    return sample


def length_groups(lengths: np.ndarray) -> dict[int, np.ndarray]:
    """{n: indices of the items of length n}, for every distinct length n, in increasing n."""
    lengths = np.asarray(lengths)
    return {int(n): np.flatnonzero(lengths == n) for n in np.unique(lengths)}


def pack_runs(per_group: dict[int, Any], groups: dict[int, np.ndarray]) -> tuple[Any, list[int]]:
    """The draws of R runs, made per group of runs (`length_groups`), as one batch.

    Args:
        per_group: {n: pytree whose leaves have leading axes (len(groups[n]), P, M_n)}.
        groups: {n: the indices of its runs}; together they are 0 .. R-1.

    Returns:
        The pytree with leading axes (R * P, M), M the largest M_n, run r's pairs at rows
        r*P .. (r+1)*P - 1 and its M_r draws first along axis 1, then zeros; and [M_r] in run
        order (the columns to keep).
    """
    width = max(jax.tree_util.tree_leaves(t)[0].shape[2] for t in per_group.values())
    parts, order, widths = [], [], {}
    for n, idx in groups.items():
        m = jax.tree_util.tree_leaves(per_group[n])[0].shape[2]

        def pad(x, m=m):
            return jnp.pad(x, [(0, 0), (0, 0), (0, width - m)] + [(0, 0)] * (x.ndim - 3))

        parts.append(jax.tree_util.tree_map(pad, per_group[n]))
        order.extend(idx.tolist())
        widths.update({int(r): m for r in idx})
    back = np.argsort(np.asarray(order))  # run r's place in group order
    packed = jax.tree_util.tree_map(
        lambda *xs: jnp.concatenate(xs)[back].reshape(-1, width, *xs[0].shape[3:]), *parts
    )
    return packed, [widths[r] for r in range(len(order))]


def by_length(lengths: np.ndarray, fn: Callable[[int, np.ndarray], Any]) -> list:
    """Runs ``fn(n, idx)`` once per distinct length n, for the items ``idx`` of that length.

    ``fn`` returns a pytree whose leaves have a leading axis over ``idx``; the result is one
    pytree per item (leading axis removed), in the order of ``lengths``.
    """
    out: list = [None] * len(np.asarray(lengths))
    for n, idx in length_groups(lengths).items():
        result = fn(n, idx)
        for j, item in enumerate(idx):
            out[item] = jax.tree_util.tree_map(lambda x, j=j: x[j], result)
    return out


def observer_draws(
    game: G.Game,
    conditions: G.Condition,
    keys: jax.Array,
    block: jax.Array,
    per_block: int,
    batch: int,
) -> E.Draws:
    """The draws of `train_observers` with `episode_sampler` for iterations ``block *
    per_block`` to ``(block + 1) * per_block - 1`` of every run: iteration i of run r draws with
    ``fold_in(keys[r], i)`` one key per actor, and each actor ``batch`` intents, their action
    noise and an observation key from it.

    Args:
        conditions: (R,) the runs' conditions; keys: (R, 2) the observers' draw keys.

    Returns:
        `Draws` with leading (R * P,) axes: intents and noise (R * P, per_block * batch), the
        iterations one after another; observe_keys (R * P, per_block, 2).
    """
    p_run = game.config.population_size

    def per_run(cond, key):
        def per_iteration(t):
            k_i = jax.random.fold_in(key, block * per_block + t)

            def per_actor(k):
                ki, ka, ko = jax.random.split(k, 3)
                intents = sample_intents(ki, cond.probs, batch)
                return intents, G.action_noise(game, ka, batch, cond), ko

            return jax.vmap(per_actor)(jax.random.split(k_i, p_run))

        def join(x):  # (K, P, batch, ...) -> (P, K * batch, ...), the iterations in turn
            return jnp.swapaxes(x, 0, 1).reshape(p_run, per_block * batch, *x.shape[3:])

        intents, noise, ko = jax.vmap(per_iteration)(jnp.arange(per_block))
        return join(intents), jax.tree_util.tree_map(join, noise), ko.swapaxes(0, 1)

    draws = jax.vmap(per_run)(conditions, keys)
    return E.Draws(*jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), draws))


def observer_block(
    game: G.Game,
    state: tuple[dict, dict],
    recorded: E.Recorded,
    draws: E.Draws,
    block: jax.Array,
    conditions: G.Condition,
    masks: jax.Array,
    iterations: jax.Array,
    shuffle_keys: jax.Array,
    learning_rate: float,
    per_block: int,
    batch: int,
) -> tuple[tuple[dict, dict], dict, dict]:
    """``per_block`` iterations of `train_observers` for every run, on episodes drawn by
    `observer_draws` (same ``block``) and played by `mjcomm.game.episodes.episodes_program`.

    Iteration i tests each fold's observers on its draw, the same on the draw with the
    observations permuted across the batch (``jax.random.permutation(shuffle_keys[r], batch)``),
    then updates them if i < ``iterations[r]``; so the tests at draw n are those of
    `train_observers` after n iterations.

    Args:
        state: ({kind: observers (R, F, ...)}, {kind: their Adam states}).
        recorded, draws: (R * P, >= per_block * batch) episodes and their draws.
        conditions: (R,) the runs' conditions; masks: (R, F, P) the folds' training actors;
        iterations: (R,) each run's observer iterations; shuffle_keys: (R, 2).

    Returns:
        the new state, and {kind: (R, per_block, F)} test accuracies and the same on shuffled
        observations.
    """
    p_run, m = game.config.population_size, per_block * batch
    kinds = tuple(state[0])
    rec, intents = G.split_runs((recorded, draws.intents), p_run)
    keys = G.split_runs(draws.observe_keys, p_run)

    def per_run(p, s, rec_r, intents_r, keys_r, cond, mask, n, k_shuffle):
        tested, update = observer_steps(mask, cond.n_intents, learning_rate)
        perm = jax.random.permutation(k_shuffle, batch)

        def split(x):  # (P, >= per_block * batch, ...) -> (per_block, P, batch, ...)
            x = x[:, :m].reshape(p_run, per_block, batch, *x.shape[2:])
            return jnp.swapaxes(x, 0, 1)

        steps = (jax.tree_util.tree_map(split, rec_r), split(intents_r), keys_r.swapaxes(0, 1))

        def step(carry, xs):
            p, s = carry
            (rec_t, intents_t, ko_t), t = xs
            i = block * per_block + t

            def observed(r, it, k):
                ep = E.as_episodes(r, it)
                return {kind: G.observe(game, ep, k, kind, cond.energy_unit) for kind in kinds}

            obs = jax.vmap(observed)(rec_t, intents_t, ko_t)  # {kind: (P, batch, D)}
            shuffled = tested(p, {kind: o[:, perm] for kind, o in obs.items()}, intents_t)
            new_p, new_s, acc = update(p, s, obs, intents_t)
            keep = i < n
            p, s = G.tree_where(keep, (new_p, new_s), (p, s))
            return (p, s), (acc, shuffled)

        (p, s), (acc, shuffled) = jax.lax.scan(step, (p, s), (steps, jnp.arange(per_block)))
        return p, s, acc, shuffled

    p, s, acc, shuffled = jax.vmap(per_run)(
        state[0], state[1], rec, intents, keys, conditions, masks, iterations, shuffle_keys
    )
    return (p, s), acc, shuffled
