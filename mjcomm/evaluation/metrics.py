"""Evaluation under one standard protocol: SP/CP, the external observer, energy diagnostics and
the causal check.

- SP and CP: `mjcomm.game.loss.accuracy_matrix` shows each sender's fresh episodes to every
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

The observer lives in `mjcomm.evaluation.observer` and the energy diagnostics in
`mjcomm.evaluation.energy`; this module runs them with SP/CP as one evaluation and re-exports
their public names.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm.core.intents import majority_baseline
from mjcomm.core.programs import AheadOfTime, abstract
from mjcomm.evaluation.energy import (  # noqa: F401  (part of the evaluation's interface)
    bhattacharyya,
    energy_diagnostics,
    energy_over_training,
    intent_energies,
    kendall_tau,
    spearman,
)
from mjcomm.evaluation.observer import (  # noqa: F401
    OBSERVER_INPUTS,
    ObserverResult,
    by_length,
    episode_sampler,
    length_groups,
    observer_block,
    observer_draws,
    observer_folds,
    observer_iterations,
    observer_params,
    observer_steps,
    pack_runs,
    train_observers,
)
from mjcomm.game import episodes as E
from mjcomm.game import rules as G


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


def shared_codes(matrix: np.ndarray, majority: float, min_gain: float = 0.05) -> dict:
    """Which pairs of a population hold one code: blocks of pairs that read each other.

    Pairs i and j share a code when each reads the other's sender above the midpoint between
    the majority baseline and the lower of their two SPs:
    ``min(A[i, j], A[j, i]) > (majority + min(A[i, i], A[j, j])) / 2``. The blocks are the
    connected components of that relation, so a block's members need not all read each other
    directly. A pair whose SP does not beat the majority by ``min_gain`` says nothing and is
    listed as silent, in no block.

    Args:
        matrix: (P, P) accuracy, sender i (rows) read by receiver j (columns).
        majority: the accuracy of always guessing the most frequent intent.
        min_gain: how far above the majority a pair's SP must be for it to count as speaking.

    Returns:
        ``blocks``: lists of pair indices, largest first (ties by first index);
        ``block_cp``: the mean off-diagonal accuracy within each block (NaN for a block of one);
        ``between_cp``: the mean accuracy between the two largest blocks, both directions (NaN
        with fewer than two); ``silent``: the pairs that say nothing.
    """
    a = np.asarray(matrix, dtype=np.float64)
    p = a.shape[0]
    sp = np.diag(a)
    speaking = [i for i in range(p) if sp[i] > majority + min_gain]
    label = {}
    blocks = []
    for start in speaking:
        if start in label:
            continue
        label[start] = len(blocks)
        block, stack = [start], [start]
        while stack:
            i = stack.pop()
            for j in speaking:
                if j not in label and min(a[i, j], a[j, i]) > (majority + min(sp[i], sp[j])) / 2:
                    label[j] = label[start]
                    block.append(j)
                    stack.append(j)
        blocks.append(sorted(block))
    blocks.sort(key=lambda b: (-len(b), b[0]))
    block_cp = [cp_mean(a[np.ix_(b, b)]) for b in blocks]
    between = float("nan")
    if len(blocks) >= 2:
        b0, b1 = blocks[0], blocks[1]
        across = [a[np.ix_(b0, b1)].ravel(), a[np.ix_(b1, b0)].ravel()]
        between = float(np.concatenate(across).mean())
    return {
        "blocks": blocks,
        "block_cp": block_cp,
        "between_cp": between,
        "silent": [i for i in range(p) if i not in label],
    }


class Evaluation:
    """The full evaluation (what `mjcomm eval` writes to eval.json) of R runs at once, its
    programs lowered and compiling before the trained parameters exist.

    Every rollout runs in the game's one rollout program (`mjcomm.game.episodes.episodes_program`,
    (R * P, eval_batch_size) episodes a call); small programs draw its inputs and read its
    outputs: the accuracy matrices (shared with training's evaluation), the causal check, the
    energy diagnostics and the external observer, ``eval_batch_size // observer_batch_size``
    of its iterations a call. The draws are the fused functions'
    (`mjcomm.game.loss.accuracy_matrix`, `intent_energies`, `train_observers` with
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
        p_run = game.config.population_size
        self.game, self.configs, self.seconds = game, list(configs), {}
        self._done = False
        params_like = abstract(params_like)
        self._conditions = conditions
        self._run_cond = E.run_conditions(conditions, p_run)  # (R,): one per run
        sub = jax.vmap(lambda k: jax.random.split(k, 5))(keys)
        self._k_cp, k_obs, k_init, self._k_shuf, self._k_phi = (sub[:, i] for i in range(5))

        self._setup_observer(k_init, k_obs)
        self._build_programs()
        self._start(params_like)

    def _setup_observer(self, k_init: jax.Array, k_obs: jax.Array) -> None:
        """The external observer's folds, masks, iterations, initial state and keys: every
        run's folds and both kinds, on shared episodes."""
        game, configs = self.game, self.configs
        c = game.config
        p_run, n_runs = c.population_size, len(configs)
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

    def _build_programs(self) -> None:
        """Every program, traced when started and compiled on a worker thread
        (`mjcomm.core.programs`)."""
        game, configs = self.game, self.configs
        c = game.config
        p_run, per_block, obs_batch = c.population_size, self._per_block, self._obs_batch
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
