"""Evaluation under one standard protocol: SP/CP, the external observer, energy diagnostics and
the causal check.

- SP and CP: `mjcomm.game.rules.accuracy_matrix` shows each sender's fresh episodes to every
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
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm.core.intents import majority_baseline, sample_intents
from mjcomm.core.programs import AheadOfTime, abstract
from mjcomm.game import agents
from mjcomm.game import episodes as E
from mjcomm.game import rules as G

OBSERVER_INPUTS = ("trajectory", "energy")


def cp_mean(matrix: np.ndarray) -> float:
    """Mean of the off-diagonal entries of a (P, P) matrix (NaN when P < 2)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    off = matrix[~np.eye(matrix.shape[0], dtype=bool)]
    return float(off.mean()) if off.size else float("nan")


def cp_jackknife_sem(matrix: np.ndarray) -> float:
    """Standard error of `cp_mean`, by the delete-one-pair jackknife (NaN when P < 3).

    The P(P-1) cross-play entries are not independent: entry (i, j) shares sender i with its
    row and receiver j with its column, and pair k's sender and receiver were trained together.
    So each replicate leaves out one whole pair, row k and column k, and
    ``sem = sqrt((P-1)/P * sum_k (cp_(k) - mean_k cp_(k))^2)``. The cross-play mean is a
    U-statistic of order 2 over pairs, for which this estimator is consistent; where only the
    sender matters (entry (i, j) = a_i) it equals the usual standard error of the mean of the
    a_i, std(a, ddof=1) / sqrt(P).
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    p = matrix.shape[0]
    if p < 3:
        return float("nan")
    replicates = np.array([cp_mean(np.delete(np.delete(matrix, k, 0), k, 1)) for k in range(p)])
    return float(np.sqrt((p - 1) / p * np.sum((replicates - replicates.mean()) ** 2)))


def cp_stats(matrix: np.ndarray) -> dict:
    """SP per pair and CP summary of a (P, P) accuracy matrix (sender i, receiver j).

    Returns:
        sp (P,), sp_mean, cp_mean and cp_std over the P(P-1) off-diagonal entries, cp_sem the
        standard error of cp_mean by the delete-one-pair jackknife (`cp_jackknife_sem`), which
        respects that the entries share senders and receivers.
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    p = matrix.shape[0]
    off = matrix[~np.eye(p, dtype=bool)]
    return {
        "sp": np.diag(matrix).tolist(),
        "sp_mean": float(np.mean(np.diag(matrix))),
        "cp_mean": cp_mean(matrix),
        "cp_std": float(off.std()) if off.size else float("nan"),
        "cp_sem": cp_jackknife_sem(matrix),
        "cp_sem_method": "delete-one-pair jackknife",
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
        return G.mask_logits(agents.receiver_logits(p, obs), n_intents)  # (A, B, N)

    def fold_loss(p, mask, obs, intents):
        logits = logits_of(p, obs)
        ce = G.cross_entropy(logits.reshape(-1, logits.shape[-1]), intents.reshape(-1))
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


class Evaluation:
    """The full evaluation (what `mjcomm eval` writes to eval.json) of R runs at once, its
    programs lowered and compiling before the trained parameters exist.

    Every rollout runs in the game's one rollout program (`mjcomm.game.episodes.episodes_program`,
    (R * P, eval_batch_size) episodes a call); small programs draw its inputs and read its
    outputs: the accuracy matrices (shared with training's evaluation), the causal check, the
    energy diagnostics and the external observer, ``eval_batch_size // observer_batch_size``
    of its iterations a call. The draws are the fused functions'
    (`mjcomm.game.rules.accuracy_matrix`, `intent_energies`, `train_observers` with
    `episode_sampler`) from the same keys.

    Building it traces every program for placeholders of the parameters and starts their
    compiles on worker threads, so it can be built beside training (e.g. on a thread of its
    own) and its compiles overlap the training; `run` then evaluates the trained parameters.
    ``Evaluation(...).run(params)`` gives what `evaluate_runs` gives.

    Args:
        game: the game every run shares (`mjcomm.game.rules.make_game` with all ``configs``).
        params_like: `PairParams` (or their `abstract` shapes) with a leading (R * P,) axis,
            padded to the game's shapes.
        conditions: (R * P,) the pairs' conditions.
        configs: the R runs' configs, in order.
        keys: (R, 2) evaluation key of every run.

    Attributes:
        seconds: after `run`, {"compile_wait_s", "run_s"}: seconds `run` waited for compiles,
            and ran the programs (their outputs fetched).
    """

    def __init__(
        self,
        game: G.Game,
        params_like: G.PairParams,
        conditions: G.Condition,
        configs: list,
        keys: jax.Array,
    ):
        c = game.config
        p_run, n_runs = c.population_size, len(configs)
        self.game, self.configs, self.seconds = game, list(configs), {}
        self._done = False
        params_like = abstract(params_like)
        self._conditions = conditions
        self._run_cond = E.run_conditions(conditions, p_run)  # (R,): one per run
        sub = jax.vmap(lambda k: jax.random.split(k, 5))(keys)
        self._k_cp, k_obs, k_init, self._k_shuf, self._k_phi = (sub[:, i] for i in range(5))

        # the external observer: every run's folds and both kinds, on shared episodes
        self.folds = [observer_folds(p_run, cfg.observer_folds, cfg.seed) for cfg in configs]
        n_folds = len(self.folds[0])
        if any(len(f) != n_folds for f in self.folds):
            raise ValueError("the runs of one evaluation must share observer_folds")
        mask = np.zeros((n_runs, n_folds, p_run), dtype=bool)
        for r, run_folds in enumerate(self.folds):
            for f, (train, _) in enumerate(run_folds):
                mask[r, f, train] = True
        self._masks = jnp.asarray(mask)
        self.iters = np.array([observer_iterations(cfg) for cfg in configs])
        self._obs_batch = obs_batch = configs[0].observer_batch_size
        kinds = OBSERVER_INPUTS
        init = {
            kind: G.stack_trees(
                [
                    observer_params(
                        jax.random.fold_in(k_init[r], i),
                        n_folds,
                        game.observation_size(kind),
                        cfg.n_intents,
                        c.hidden_size,
                        game.n_intents,
                    )
                    for r, cfg in enumerate(configs)
                ]
            )
            for i, kind in enumerate(kinds)
        }
        optimizer = optax.adam(c.learning_rate)
        opt = {k: jax.vmap(jax.vmap(optimizer.init))(p) for k, p in init.items()}
        self._observer_state = (init, opt)
        # train_observers' keys: the draws' and the shuffled test's
        obs_keys = jax.vmap(jax.random.split)(k_obs)
        self._obs_draw_keys, self._obs_shuffle_keys = obs_keys[:, 0], obs_keys[:, 1]
        self._per_block = per_block = max(1, c.eval_batch_size // obs_batch)
        self._blocks = -(-(int(self.iters.max()) + 1) // per_block)  # draws 0 .. max iterations

        # every program is traced here and compiled on a worker thread (mjcomm.core.programs)
        self._matrices = E.accuracy_matrices_program(game)
        self._shuffled = E.accuracy_matrices_program(game, shuffled=True)
        self._episodes = E.episodes_program(game)
        self._observer_draw = AheadOfTime(
            lambda cond, k, j: observer_draws(game, cond, k, j, per_block, obs_batch),
            background=True,
        )
        self._observer_block = AheadOfTime(
            lambda state, rec, draws, j, cond, masks, n, ks: observer_block(
                game,
                state,
                rec,
                draws,
                j,
                cond,
                masks,
                n,
                ks,
                c.learning_rate,
                per_block,
                obs_batch,
            ),
            background=True,
        )
        # energy diagnostics at each run's own N, as when it is evaluated alone
        self.n_intents = np.array([cfg.n_intents for cfg in configs])
        self._energy_draws = {
            n: AheadOfTime(
                lambda k, cond, n=n: jax.vmap(
                    lambda kr, cr: E.energy_draws(game, kr, n, self.per_intent_of(n), p_run, cr)
                )(k, cond),
                background=True,
            )
            for n in length_groups(self.n_intents)
        }
        self._start(params_like)

    def _start(self, params_like: G.PairParams) -> None:
        """Traces every program for the placeholders and starts its compile."""
        cond, j = self._conditions, jnp.zeros((), jnp.int32)
        self._matrices.start(params_like, cond, self._k_cp)
        self._shuffled.start(params_like, cond, self._k_shuf)
        draws = self._observer_draw.start(self._run_cond, self._obs_draw_keys, j)
        m = self._per_block * self._obs_batch
        rec = self._episodes.start(*E.episodes_args_like(self.game, params_like.sender))
        if m != self.game.config.eval_batch_size:  # record() cuts or pads to the batch
            rec = jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct((x.shape[0], m, *x.shape[2:]), x.dtype), rec
            )
        self._observer_block.start(
            self._observer_state,
            rec,
            draws,
            j,
            self._run_cond,
            self._masks,
            jnp.asarray(self.iters),
            self._obs_shuffle_keys,
        )
        for n, idx in length_groups(self.n_intents).items():
            self._energy_draws[n].start(self._k_phi[idx], self._pick(self._run_cond, idx))
        self._stages = [
            self._matrices,
            self._shuffled,
            self._observer_draw,
            self._observer_block,
            self._episodes,
            *self._energy_draws.values(),
        ]

    @staticmethod
    def _pick(tree, idx):
        return jax.tree_util.tree_map(lambda x: x[idx], tree)

    def per_intent_of(self, n: int) -> int:
        """Episodes per intent of the energy diagnostics at N = n."""
        return max(64, self.game.config.eval_batch_size // n)

    def ready(self) -> bool:
        """Whether every program has compiled."""
        return all(stage.ready() for stage in self._all_stages())

    def _all_stages(self) -> list[AheadOfTime]:
        out = []
        for stage in self._stages:
            out.extend(stage.stages() if isinstance(stage, E.StagedProgram) else [stage])
        return out

    def close(self) -> None:
        """Waits for the compiles started."""
        for stage in self._all_stages():
            stage.wait()

    def _energies(self, params: G.PairParams) -> list:
        """(P, n, per_intent) energies of each run at its own N (`intent_energies`' draws),
        every sender's episodes played in one batch (`pack_runs`)."""
        groups = length_groups(self.n_intents)
        draws = {
            n: self._energy_draws[n](self._k_phi[idx], self._pick(self._run_cond, idx))
            for n, idx in groups.items()
        }
        (intents, noise), widths = pack_runs(draws, groups)
        rec = E.record(self.game, params.sender, intents, noise, self._episodes)
        energy = np.asarray(rec.energy).reshape(len(self.configs), -1, intents.shape[1])
        return [
            energy[r, :, :w].reshape(energy.shape[1], n, -1)
            for r, (n, w) in enumerate(zip(self.n_intents.tolist(), widths, strict=True))
        ]

    def _observers(self, params: G.PairParams) -> tuple[np.ndarray, dict, dict]:
        state = self._observer_state
        accs, shuffled = [], []
        n_iters = jnp.asarray(self.iters)
        for j in range(self._blocks):
            j = jnp.asarray(j, jnp.int32)
            draws = self._observer_draw(self._run_cond, self._obs_draw_keys, j)
            rec = E.record(self.game, params.sender, draws.intents, draws.noise, self._episodes)
            state, acc, shuf = self._observer_block(
                state,
                rec,
                draws,
                j,
                self._run_cond,
                self._masks,
                n_iters,
                self._obs_shuffle_keys,
            )
            accs.append(acc)
            shuffled.append(shuf)
        cat = lambda *xs: np.concatenate([np.asarray(x) for x in xs], axis=1)  # noqa: E731
        return jax.tree_util.tree_map(cat, *accs), jax.tree_util.tree_map(cat, *shuffled)

    def run(self, params: G.PairParams) -> list[dict]:
        """Evaluates ``params`` (of the shapes given at construction); once per `Evaluation`.

        Returns:
            One eval dict per run (see `evaluate_population`).
        """
        if self._done:
            raise ValueError("this Evaluation has already run: build another to run again")
        self._done = True
        configs, kinds = self.configs, OBSERVER_INPUTS
        t0 = time.perf_counter()
        self.close()
        t1 = time.perf_counter()
        cond = self._conditions
        matrices = np.asarray(self._matrices(params, cond, self._k_cp))
        receivers_shuffled = np.asarray(self._shuffled(params, cond, self._k_shuf))
        phi = self._energies(params)
        acc, shuffled_acc = self._observers(params)  # {kind: (R, draws, F)}
        self.seconds = {"compile_wait_s": t1 - t0, "run_s": time.perf_counter() - t1}
        results = []
        for r, cfg in enumerate(configs):
            probs = np.asarray(self._run_cond.probs[r])[: cfg.n_intents]
            n = int(self.iters[r])
            observer = {
                "folds": [{"train": tr, "test": te} for tr, te in self.folds[r]],
                "iterations": n,
                "batch_per_actor": self._obs_batch,
            }
            for kind in kinds:
                # the test at draw i follows i updates: draws 1 .. n, as train_observers
                observer[kind] = ObserverResult(acc[kind][r, 1 : n + 1]).summary()
                observer[kind]["shuffled_messages"] = float(np.mean(shuffled_acc[kind][r, n]))
            results.append(
                {
                    "majority_baseline": majority_baseline(probs),
                    "intent_probs": probs.tolist(),
                    "eval_batch_size": self.game.config.eval_batch_size,
                    "accuracy_matrix": matrices[r].tolist(),
                    **cp_stats(matrices[r]),
                    "observer": observer,
                    "causal": {
                        "receivers_shuffled": receivers_shuffled[r].tolist(),
                        "observer_shuffled": {k: observer[k]["shuffled_messages"] for k in kinds},
                    },
                    "energy": energy_diagnostics(phi[r]),
                    "energy_episodes_per_intent": self.per_intent_of(cfg.n_intents),
                }
            )
        return results


def start_evaluation(
    game: G.Game,
    params_like: G.PairParams,
    conditions: G.Condition,
    configs: list,
    keys: jax.Array,
) -> Future:
    """Builds an `Evaluation` (same arguments) on a thread of its own and returns its future, so
    that its programs trace and compile while this thread trains. Both threads hold Python's
    GIL while they trace, so the later of the two starts a little later; the values are those
    of an evaluation built afterwards."""
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="evaluation")
    future = pool.submit(Evaluation, game, abstract(params_like), conditions, configs, keys)
    pool.shutdown(wait=False)
    return future


def evaluate_runs(
    game: G.Game,
    params: G.PairParams,
    conditions: G.Condition,
    configs: list,
    keys: jax.Array,
) -> list[dict]:
    """The full evaluation (what `mjcomm eval` writes to eval.json) of R runs at once.

    Args:
        game: the game every run shares (`mjcomm.game.rules.make_game` with all ``configs``).
        params: `PairParams` with a leading (R * P,) axis, padded to the game's shapes.
        conditions: (R * P,) their conditions.
        configs: the R runs' configs, in order.
        keys: (R, 2) evaluation key of every run.

    Returns:
        One eval dict per run (see `evaluate_population`).
    """
    return Evaluation(game, params, conditions, configs, keys).run(params)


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


def evaluate_population(
    game: G.Game,
    params: G.PairParams,
    key: jax.Array,
    metrics_lines: list[dict] | None = None,
    evaluation: Evaluation | None = None,
) -> dict:
    """The full evaluation of one trained population (what `mjcomm eval` writes to eval.json).

    Args:
        game, params: the population (P,) and its game.
        key: the evaluation key (stream ``evaluation`` of `mjcomm.core.seeds` in `mjcomm eval`).
        metrics_lines: the run's metrics.jsonl lines (for ``energy_over_training``).
        evaluation: an `Evaluation` of this game built ahead with ``key`` (e.g. on a thread
            beside the training, `mjcomm.training.run.start_evaluation`); None builds one here.

    Returns:
        majority_baseline, intent_probs, accuracy_matrix (P, P) with `cp_stats`, observer (the
        external observer per input kind), causal (shuffled-message checks), energy
        (`energy_diagnostics`) and, given ``metrics_lines``, energy_over_training.
    """
    if evaluation is None:
        evaluation = Evaluation(game, params, game.conditions(), [game.config], key[None])
    out = evaluation.run(params)[0]
    if metrics_lines:
        out["energy_over_training"] = energy_over_training(metrics_lines)
    return out
