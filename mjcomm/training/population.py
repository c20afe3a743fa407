"""A population of P independently trained sender-receiver pairs, trained at once.

PureJaxRL's pattern: every per-pair array carries a leading (P,) axis and one pair's update is
vmapped over it, so pairs never share parameters, gradients or optimiser state; each pair's key
derives from the run seed. `make_train(game)` returns a pure ``train(keys)``; `train` is the same
computation driven from the host in chunks of ``log_every`` iterations, with a callback for
logging and progress.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm.core import seeds
from mjcomm.core.programs import AheadOfTime, abstract
from mjcomm.game import assignment as A
from mjcomm.game import episodes as E
from mjcomm.game import loss as GL
from mjcomm.game import rules as G


class PopulationState(NamedTuple):
    """Training state; every leaf has a leading (P,) axis.

    Attributes:
        params: `PairParams` of every pair.
        opt_state: Adam state of every pair for protocol training (sender and receiver).
        curriculum_opt_state: Adam state of every sender for the torque curriculum.
        key: (P, 2) uint32 PRNG key of every pair.
        iteration: (P,) int32 iterations each pair has done (curriculum included).
        condition: `mjcomm.game.rules.Condition` of every pair (constant during training).
    """

    params: G.PairParams
    opt_state: Any
    curriculum_opt_state: Any
    key: jax.Array
    iteration: jax.Array
    condition: G.Condition


class Trainer(NamedTuple):
    """Jitted pieces of population training (see `make_trainer`).

    init(keys (P, 2), conditions (P,)) -> PopulationState.
    step(state) -> (state, metrics): ``log_every`` iterations. A pair trains its torque
    curriculum for its first ``curriculum_iterations``, then the protocol, and is left as it is
    once done. Metrics are those of the last iteration, each with a leading (P,) axis, plus
    ``curriculum`` (P,) (the chunk was curriculum training), ``active`` (P,) (the pair trained
    in the chunk), ``finite`` (loss and every gradient finite in every iteration of the chunk)
    and ``first_nonfinite`` (offset in the chunk of the first iteration that was not).
    evaluate(params, conditions, keys (R, 2)) -> (R, P_run, P_run) accuracy matrices of each
    run's sender i with its receiver j, the pairs cut into R runs of ``population_size``
    consecutive pairs (`mjcomm.game.episodes.accuracy_matrices_program`).
    """

    init: Callable[[jax.Array, G.Condition], PopulationState]
    step: Callable[[PopulationState], tuple[PopulationState, dict]]
    evaluate: Callable[[PopulationState, jax.Array], jax.Array]


pair_keys = seeds.pair_keys


def _all_finite(tree: Any) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def make_trainer(game: G.Game, init_params: Callable | None = None) -> Trainer:
    """Builds the jitted init, chunk step and evaluation for ``game``.

    ``init_params(key, condition) -> PairParams`` draws one pair (default: `G.init_pair` with
    the game's config); `mjcomm.training.grid` passes one that draws each run at its own shapes.
    """
    # long: the closures of one trainer (init, iteration, sort, chunk, step) share its game and
    # optimiser, as PureJaxRL's make_train keeps them
    c = game.config
    optimizer = optax.adam(c.learning_rate)
    init_params = init_params or (lambda key, condition: G.init_pair(game, key))

    def init_pair(key, condition):
        key, sub = jax.random.split(key)
        params = init_params(sub, condition)
        return PopulationState(
            params,
            optimizer.init(params),
            optimizer.init(params.sender),
            key,
            jnp.zeros((), jnp.int32),
            condition,
        )

    def iteration(state: PopulationState, _):
        cond = state.condition
        curriculum = state.iteration < cond.curriculum_iterations
        active = state.iteration < cond.curriculum_iterations + cond.iterations
        key, sub = jax.random.split(state.key)
        (loss, metrics), grads = jax.value_and_grad(
            lambda p: GL.pair_loss(
                game, p, cond, sub, curriculum, state.iteration - cond.curriculum_iterations
            ),
            has_aux=True,
        )(state.params)
        # protocol: Adam on sender and receiver
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        protocol = state._replace(
            params=optax.apply_updates(state.params, updates), opt_state=opt_state
        )
        # curriculum: its own Adam on the sender only
        updates, c_state = optimizer.update(grads.sender, state.curriculum_opt_state)
        sender = optax.apply_updates(state.params.sender, updates)
        warmup = state._replace(
            params=state.params._replace(sender=sender), curriculum_opt_state=c_state
        )
        new = G.tree_where(curriculum, warmup, protocol)
        new = new._replace(key=key, iteration=state.iteration + 1)
        new = G.tree_where(active, new, state)
        finite = ~active | (jnp.isfinite(loss) & _all_finite(grads))
        metrics = dict(metrics, loss=loss, finite=finite, curriculum=curriculum, active=active)
        return new, metrics

    def sort_messages(state: PopulationState, protocol: jax.Array) -> PopulationState:
        # after assignment_every protocol steps: each pair's messages sorted onto its intents by
        # cost (`mjcomm.game.assignment`), from a key of its own so the training draws are kept
        cond = state.condition
        step = state.iteration - cond.curriculum_iterations - 1  # the chunk's last step
        key = jax.random.fold_in(state.key, 11)
        energy_only = c.intent_assignment == "energy_sorted"
        params, opt_state, _ = A.sort_pair(
            game, state.params, state.opt_state, cond, key, step, energy_only, c.assignment_min_z
        )
        return G.tree_where(protocol, state._replace(params=params, opt_state=opt_state), state)

    def chunk(state):
        state, metrics = jax.lax.scan(iteration, state, None, length=c.log_every)
        finite = metrics.pop("finite")  # (log_every,): every iteration of the chunk
        last = jax.tree_util.tree_map(lambda x: x[-1], metrics)
        # finite: the whole chunk; first_nonfinite: offset of its first bad iteration
        return state, dict(last, finite=jnp.all(finite), first_nonfinite=jnp.argmin(finite))

    def step(states):
        states, metrics = jax.vmap(chunk)(states)
        if c.intent_assignment == "learned":
            return states, metrics
        # the pairs whose last iteration was protocol step k * assignment_every; the cond sits
        # outside the vmap so that the costs' rollouts run only in chunks where one is due
        steps = states.iteration - states.condition.curriculum_iterations
        due = metrics["active"] & ~metrics["curriculum"] & A.is_due(steps, c.assignment_every)
        states = jax.lax.cond(
            jnp.any(due), lambda s: jax.vmap(sort_messages)(s, due), lambda s: s, states
        )
        return states, metrics

    return Trainer(
        init=jax.jit(jax.vmap(init_pair)),
        step=jax.jit(step),
        # `train` compiles it beside the first chunk; the final evaluation shares it
        evaluate=E.accuracy_matrices_program(game),
    )


def run_lengths(conditions: G.Condition) -> np.ndarray:
    """(P,) total iterations (curriculum plus protocol) of every pair."""
    return np.asarray(conditions.curriculum_iterations) + np.asarray(conditions.iterations)


Callback = Callable[[int, dict], None]
"""callback(iteration, metrics): called after every chunk; ``iteration`` counts the chunks'
iterations done so far (curriculum included); metrics are host numpy arrays with a (P,) axis
(see `Trainer`), plus ``accuracy_matrix`` (R, P_run, P_run) when evaluation keys are given."""

CheckpointFn = Callable[[int, PopulationState], None]
"""checkpoint_fn(iteration, state): called every ``checkpoint_every`` iterations and at the end,
after the callback of that chunk, with the state after ``iteration`` iterations."""


class NonFiniteError(RuntimeError):
    """Training produced a non-finite loss or gradient.

    Attributes:
        iteration: 1-based index (curriculum included) of the first bad iteration.
        phase: 'curriculum' or 'protocol'.
        pairs: indices of the pairs that went non-finite in that chunk.
    """

    def __init__(self, iteration: int, phase: str, pairs: list[int]):
        self.iteration, self.phase, self.pairs = iteration, phase, pairs
        super().__init__(
            f"non-finite loss or gradient at iteration {iteration} ({phase} phase) in pair(s) "
            f"{pairs}"
        )


class Stopped(Exception):
    """Training stopped on request (``stop``) at a chunk boundary, after a checkpoint.

    Attributes:
        iteration: iterations done (curriculum included) when it stopped; the checkpoint passed
            to ``checkpoint_fn`` holds the state after exactly these.
    """

    def __init__(self, iteration: int):
        self.iteration = iteration
        super().__init__(f"stopped on request after iteration {iteration}")


class SignalStop:
    """A ``stop`` for `train`: SIGINT (Ctrl-C) or SIGTERM (e.g. from ``timeout``) received while
    `train` runs asks it to stop at the end of the running chunk, after a checkpoint, so a
    resumed run loses nothing. A second signal, or one outside training, acts at once
    (KeyboardInterrupt). Handlers are installed only while `train` runs, on the main thread.

    Attributes:
        signum: the number of the signal that asked to stop (None: none did).
        boundary: where the work stops, for the announcement (`mjcomm benchmark` stops after
            the running task).
    """

    def __init__(
        self,
        announce: Callable[[str], Any] | None = None,
        boundary: str = "this chunk, with a checkpoint",
    ):
        self.signum: int | None = None
        self._announce = announce
        self.boundary = boundary

    def __call__(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        if self._announce is not None:
            self._announce(
                f"{signal.Signals(signum).name}: stopping after {self.boundary} "
                "(send it again to stop at once)"
            )

    @contextlib.contextmanager
    def armed(self):
        """Installs the handlers for the block (on the main thread; elsewhere a no-op)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


def _any_process(wanted: bool) -> bool:
    """Whether any process asks to stop: in a multi-process run every process must stop after
    the same chunk (or the others would wait in a collective for it), so they agree first."""
    if jax.process_count() == 1:
        return bool(wanted)
    from jax.experimental import multihost_utils

    return bool(np.any(multihost_utils.process_allgather(np.asarray(bool(wanted)))))


def init_state(
    trainer: Trainer, keys: jax.Array, conditions: G.Condition, mesh: Any = None
) -> PopulationState:
    """``trainer.init(keys, conditions)``, with every leaf sharded over ``mesh`` if given."""
    from mjcomm.core import sharding as S

    if mesh is None:
        return trainer.init(keys, conditions)
    state = trainer.init(*S.shard((keys, conditions), mesh))
    # init leaves constant leaves (zero biases, counts) replicated; one layout for every leaf
    # keeps the chunk step from compiling twice
    return S.reshard(state, mesh)


def train(
    game: G.Game,
    keys: jax.Array,
    callback: Callback | None = None,
    trainer: Trainer | None = None,
    *,
    conditions: G.Condition | None = None,
    state: PopulationState | None = None,
    start_iteration: int = 0,
    checkpoint_fn: CheckpointFn | None = None,
    checkpoint_every: int = 0,
    eval_keys: jax.Array | None = None,
    mesh: Any = None,
    started: Callable[[], Any] | None = None,
    stop: Callable[[], bool] | None = None,
    traced: Callable[[], Any] | None = None,
) -> PopulationState:
    """Trains a population from ``keys`` (P, 2): each pair its curriculum (if any), then the
    protocol, until every pair is done.

    Resuming: pass the ``state`` saved after ``start_iteration`` iterations; the remaining chunks
    run exactly as they would have in one uninterrupted call, so the result is bit-for-bit the
    same on the same machine.

    Args:
        game: the game (arm and shared shapes).
        keys: (P, 2) per-pair keys, e.g. `pair_keys(config.seed, config.population_size)`;
            unused when ``state`` is given.
        callback: called after every ``log_every`` iterations (see `Callback`).
        trainer: reuse compiled pieces from `make_trainer` (built when None).
        conditions: (P,) `mjcomm.game.rules.Condition` of every pair (default: the game's own).
        state: a state to continue from (see `CheckpointFn`); None starts from ``keys``.
        start_iteration: iterations already done by ``state`` (a multiple of ``log_every``).
        checkpoint_fn: called every ``checkpoint_every`` iterations and after the last one.
        checkpoint_every: iterations between checkpoints (0: only after the last iteration).
        eval_keys: (R, 2), one per run of ``population_size`` consecutive pairs; if given, after
            every chunk in which some pair trained its protocol, the callback's metrics also
            hold ``accuracy_matrix`` (R, P_run, P_run): each run's senders with its receivers
            on fresh episodes (key fold_in(eval_keys[r], iteration)), the SP and CP curves.
        mesh: a `mjcomm.core.sharding.population_mesh`: the population axis is sharded over its
            devices (None: JAX's default placement, one device).
        started: called once, as soon as the first chunk is compiled and dispatched (before
            waiting for it), to start other work beside the training while this thread waits.
        traced: called once, as soon as the first chunk is traced (it compiles on a thread of
            its own meanwhile), to start other work whose tracing would otherwise hold
            Python's GIL against the chunk's.
        stop: asked after every chunk; when it answers True before the last chunk (in any
            process of a multi-process run: they agree, and all stop after that chunk), the
            state goes to ``checkpoint_fn`` (unless it just did) and `Stopped` is raised, so a
            run cut short (a signal, a time limit) resumes from there without losing a chunk.

    Returns:
        The final `PopulationState`.

    Raises:
        Stopped: ``stop`` answered True; the state was checkpointed first.
        NonFiniteError: a loss or gradient went non-finite; nothing after the last good chunk
            reaches ``callback`` or ``checkpoint_fn``.
    """
    c = game.config
    from mjcomm.core import sharding as S

    if state is None:
        conditions = game.conditions(keys.shape[0]) if conditions is None else conditions
    else:
        conditions = state.condition
    total = int(np.max(run_lengths(conditions)))
    if start_iteration % c.log_every or not 0 <= start_iteration <= total:
        raise ValueError(f"start_iteration={start_iteration} is not a chunk boundary of this run")
    trainer = trainer or make_trainer(game)
    if state is None:
        state = init_state(trainer, keys, conditions, mesh)
    elif mesh is not None:
        state = S.shard(state, mesh)
    fold = jax.jit(jax.vmap(jax.random.fold_in, in_axes=(0, None)))
    step = _start_programs(trainer, state, eval_keys, mesh, traced, start_iteration < total, fold)
    armed = stop.armed() if isinstance(stop, SignalStop) else contextlib.nullcontext()
    with armed:
        for done in range(start_iteration, total, c.log_every):
            state, metrics = step(state)
            if started is not None and done == start_iteration:
                started()
            metrics = S.to_host(metrics)
            _raise_if_nonfinite(metrics, done)
            done += c.log_every
            protocol = np.asarray(metrics["active"]) & ~np.asarray(metrics["curriculum"])
            if eval_keys is not None and np.any(protocol):
                matrix = trainer.evaluate(state.params, state.condition, fold(eval_keys, done))
                metrics = dict(metrics, accuracy_matrix=S.to_host(matrix))
            if callback is not None:
                callback(done, metrics)
            saved = done == total or bool(checkpoint_every and done % checkpoint_every == 0)
            if checkpoint_fn is not None and saved:
                checkpoint_fn(done, state)
            if stop is not None and done < total and _any_process(stop()):
                if checkpoint_fn is not None and not saved:
                    checkpoint_fn(done, state)
                raise Stopped(done)
    return state


def _start_programs(
    trainer: Trainer,
    state: PopulationState,
    eval_keys: jax.Array | None,
    mesh: Any,
    traced: Callable[[], Any] | None,
    to_train: bool,
    fold: Callable,
) -> Callable:
    """`train`'s chunk step, and the training-time evaluation's compile started: with
    ``traced``, the first chunk traces here and compiles on a thread; the evaluation and what
    ``traced`` starts trace beside that compile, then compile beside it (without it, the jitted
    step keeps its own cache across calls of train)."""
    step = trainer.step
    if traced is not None and hasattr(step, "lower") and to_train:
        step = AheadOfTime(step)
        step.start(state)
    if eval_keys is not None and to_train and hasattr(trainer.evaluate, "start"):
        args = (state.params, state.condition, fold(eval_keys, 0))
        # unsharded, lowered for placeholders as `mjcomm.evaluation.metrics.Evaluation` lowers it:
        # the final evaluation then reuses its tracing and its compile (a compilation-cache hit)
        trainer.evaluate.start(*(args if mesh is not None and mesh.size > 1 else abstract(args)))
    if traced is not None:
        traced()
    return step


def _raise_if_nonfinite(metrics: dict, done: int) -> None:
    """Raises `NonFiniteError` for the first bad iteration of the chunk after ``done``."""
    if not np.all(metrics["finite"]):
        bad = np.flatnonzero(~np.asarray(metrics["finite"]))
        first = done + int(np.min(np.asarray(metrics["first_nonfinite"])[bad])) + 1
        phase = "curriculum" if metrics["curriculum"][bad[0]] else "protocol"
        raise NonFiniteError(first, phase, bad.tolist())


def make_train(
    game: G.Game, conditions: G.Condition | None = None
) -> Callable[[jax.Array], tuple[PopulationState, dict]]:
    """A pure ``train(keys) -> (state, metrics)``, the whole run as one jittable function.

    ``metrics`` stacks the per-chunk metrics: leading axes (chunks, P). It runs the same chunk
    function as `train`, in the same order, inside one `lax.scan`; use it to jit or vmap whole
    runs (e.g. over seeds).
    """
    trainer = make_trainer(game)

    def run(keys):
        cond = game.conditions(keys.shape[0]) if conditions is None else conditions
        n_chunks = -(-int(np.max(run_lengths(cond))) // game.config.log_every)
        state = trainer.init(keys, cond)
        return jax.lax.scan(lambda s, _: trainer.step(s), state, None, length=n_chunks)

    return run
