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
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm import agents
from mjcomm import game as G
from mjcomm.intents import majority_baseline, sample_intents
from mjcomm.programs import Programs, abstract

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
    train_mask = jnp.asarray(train_mask, dtype=jnp.float32)
    key, k_shuffle = jax.random.split(key)
    optimizer = optax.adam(learning_rate)
    opt_state = {k: jax.vmap(optimizer.init)(p) for k, p in params.items()}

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

    def step(carry, i):
        p, s = carry
        obs, intents = sample(jax.random.fold_in(key, i))
        acc = tested(p, obs, intents)  # of the observers after i updates
        new_p, new_s = {}, {}
        for kind in p:
            grads = jax.vmap(jax.grad(fold_loss), in_axes=(0, 0, None, None))(
                p[kind], train_mask, obs[kind], intents
            )
            updates, s_k = jax.vmap(optimizer.update)(grads, s[kind], p[kind])
            new_p[kind], new_s[kind] = optax.apply_updates(p[kind], updates), s_k
        return (new_p, new_s), acc

    (p, _), before = jax.lax.scan(step, (params, opt_state), jnp.arange(iterations))
    obs, intents = sample(jax.random.fold_in(key, iterations))
    final = tested(p, obs, intents)
    curves = {kind: jnp.concatenate([before[kind][1:], final[kind][None]]) for kind in p}
    perm = jax.random.permutation(k_shuffle, intents.shape[1])
    shuffled = tested(p, {kind: o[:, perm] for kind, o in obs.items()}, intents)
    return curves, shuffled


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
            return {kind: G.observe(game, episodes, ko, kind) for kind in kinds}, intents

        return jax.vmap(one)(senders, jax.random.split(key, n_actors))

    return sample


def length_groups(lengths: np.ndarray) -> dict[int, np.ndarray]:
    """{n: indices of the items of length n}, for every distinct length n, in increasing n."""
    lengths = np.asarray(lengths)
    return {int(n): np.flatnonzero(lengths == n) for n in np.unique(lengths)}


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


class Evaluation:
    """The full evaluation (what `mjcomm eval` writes to eval.json) of R runs at once, its
    programs lowered and compiling before the trained parameters exist.

    Building it traces every program for placeholders of the parameters and compiles each on
    a worker thread (`mjcomm.programs`), so it can be built beside training (e.g. on a thread
    of its own) and its compiles overlap the training; `run` then evaluates the trained
    parameters. ``Evaluation(...).run(params)`` gives what `evaluate_runs` gives.

    Args:
        game: the game every run shares (`mjcomm.game.make_game` with all ``configs``).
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
        params_like = abstract(params_like)
        run_cond = G.split_runs(conditions, p_run)
        run_cond = jax.tree_util.tree_map(lambda x: x[:, 0], run_cond)  # (R,): one per run
        self._run_cond = run_cond
        sub = jax.vmap(lambda k: jax.random.split(k, 5))(keys)
        k_cp, k_obs, k_init, k_shuf, k_phi = (sub[:, i] for i in range(5))
        batch = c.eval_batch_size

        def senders_of(params, idx: np.ndarray):
            """(len(idx), P) senders of the runs ``idx``, from (R * P,) pairs (in a program)."""
            return jax.tree_util.tree_map(lambda x: x[idx], G.split_runs(params.sender, p_run))

        # the external observer: every run's folds and both kinds, on shared episodes
        self.folds = [observer_folds(p_run, cfg.observer_folds, cfg.seed) for cfg in configs]
        n_folds = len(self.folds[0])
        if any(len(f) != n_folds for f in self.folds):
            raise ValueError("the runs of one evaluation must share observer_folds")
        mask = np.zeros((n_runs, n_folds, p_run), dtype=bool)
        for r, run_folds in enumerate(self.folds):
            for f, (train, _) in enumerate(run_folds):
                mask[r, f, train] = True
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

        # every program is lowered here and compiled on a worker thread at once (mjcomm.programs):
        # they are all different rollouts, each run once, so compiling dominates on a GPU
        self._programs = programs = Programs()

        def on_runs(idx: np.ndarray, fn: Callable, *args) -> int:
            """``fn(senders, *args)`` vmapped over the runs ``idx`` (``args`` with leading (R,)
            axes), queued for the parameters."""
            taken = jax.tree_util.tree_map(lambda x: x[idx], args)
            program = jax.jit(lambda p, *a: jax.vmap(fn)(senders_of(p, idx), *a))
            return programs.add(program, params_like, *taken)

        def observe_run(senders, cnd, m, p, k, n_iterations):
            sample = episode_sampler(game, senders, cnd, obs_batch, kinds)
            return train_observers(sample, m, p, cnd.n_intents, n_iterations, c.learning_rate, k)

        # one program per observer length (e.g. 500 for N <= 5, 1000 for N = 10), so no run's
        # observers sit out the iterations of a longer one
        self._observers = {
            n: on_runs(
                idx,
                lambda *a, n=n: observe_run(*a, n),
                run_cond,
                jnp.asarray(mask),
                init,
                k_obs,
            )
            for n, idx in length_groups(self.iters).items()
        }

        def shuffled_sp(p, cnd, k):
            def one(sender, receiver, k1):
                ki, ka, ko, kp = jax.random.split(k1, 4)
                intents = sample_intents(ki, cnd.probs, batch)
                episodes = G.generate(game, sender, intents, ka, cnd)
                obs = G.receiver_view(game, episodes, ko, cnd.energy_input)
                obs = obs[jax.random.permutation(kp, batch)]
                logits = G.mask_logits(agents.receiver_logits(receiver, obs), cnd.n_intents)
                return jnp.mean(jnp.argmax(logits, -1) == intents)

            return jax.vmap(one)(p.sender, p.receiver, jax.random.split(k, p_run))

        self._shuffled = programs.add(
            jax.jit(lambda p, cnd, k: jax.vmap(shuffled_sp)(G.split_runs(p, p_run), cnd, k)),
            params_like,
            run_cond,
            k_shuf,
        )

        # energy diagnostics at each run's own N (one program per N), as when it is evaluated alone
        self.n_intents = np.array([cfg.n_intents for cfg in configs])
        self._energies = {
            n: on_runs(
                idx,
                lambda senders, cnd, k, n=n: intent_energies(
                    game, senders, k, n, self.per_intent_of(n), cnd
                ),
                run_cond,
                k_phi,
            )
            for n, idx in length_groups(self.n_intents).items()
        }
        # the accuracy matrices last: training's evaluation shares the program
        # (`mjcomm.game.accuracy_matrices_program`), so built beside the training it is
        # compiled by then and comes from the compilation cache
        self._matrices = programs.add(
            G.accuracy_matrices_program(game), params_like, conditions, k_cp
        )

    def per_intent_of(self, n: int) -> int:
        """Episodes per intent of the energy diagnostics at N = n."""
        return max(64, self.game.config.eval_batch_size // n)

    def ready(self) -> bool:
        """Whether every program has compiled."""
        return self._programs.done()

    def close(self) -> None:
        """Waits for queued compiles and stops the worker threads."""
        self._programs.close()

    def run(self, params: G.PairParams) -> list[dict]:
        """Evaluates ``params`` (of the shapes given at construction); once per `Evaluation`.

        Returns:
            One eval dict per run (see `evaluate_population`).
        """
        programs, configs, kinds = self._programs, self.configs, OBSERVER_INPUTS
        try:
            matrices = np.asarray(programs.run(self._matrices, params))
            observed = by_length(self.iters, lambda n, _: programs.run(self._observers[n], params))
            receivers_shuffled = np.asarray(programs.run(self._shuffled, params))
            phi = by_length(self.n_intents, lambda n, _: programs.run(self._energies[n], params))
        finally:
            self.close()
        self.seconds = {
            k: float(sum(t[k] for t in programs.seconds.values()))
            for k in ("compile_wait_s", "run_s")
        }
        results = []
        for r, cfg in enumerate(configs):
            probs = np.asarray(self._run_cond.probs[r])[: cfg.n_intents]
            observer = {
                "folds": [{"train": tr, "test": te} for tr, te in self.folds[r]],
                "iterations": int(self.iters[r]),
                "batch_per_actor": self._obs_batch,
            }
            curves, shuffled = observed[r]
            for kind in kinds:
                observer[kind] = ObserverResult(np.asarray(curves[kind])).summary()
                observer[kind]["shuffled_messages"] = float(np.mean(shuffled[kind]))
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
                    "energy": energy_diagnostics(np.asarray(phi[r])),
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
        game: the game every run shares (`mjcomm.game.make_game` with all ``configs``).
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
        key: the evaluation key (stream ``evaluation`` of `mjcomm.seeds` in `mjcomm eval`).
        metrics_lines: the run's metrics.jsonl lines (for ``energy_over_training``).
        evaluation: an `Evaluation` of this game built ahead with ``key`` (e.g. on a thread
            beside the training, `mjcomm.run.start_evaluation`); None builds one here.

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
