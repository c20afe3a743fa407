"""A population of P independently trained sender-receiver pairs, trained at once.

PureJaxRL's pattern: every per-pair array carries a leading (P,) axis and one pair's update is
vmapped over it, so pairs never share parameters, gradients or optimiser state; each pair's key
derives from the run seed. `make_train(game)` returns a pure ``train(keys)``; `train` is the same
computation driven from the host in chunks of ``log_every`` iterations, with a callback for
logging and progress.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjcomm import game as G

PHASES = ("curriculum", "protocol")


class PopulationState(NamedTuple):
    """Training state; every leaf has a leading (P,) axis.

    Attributes:
        params: `PairParams` of every pair.
        opt_state: Adam state of every pair for protocol training (sender and receiver).
        curriculum_opt_state: Adam state of every sender for the torque curriculum.
        key: (P, 2) uint32 PRNG key of every pair.
    """

    params: G.PairParams
    opt_state: Any
    curriculum_opt_state: Any
    key: jax.Array


class Trainer(NamedTuple):
    """Jitted pieces of population training (see `make_trainer`).

    init(keys (P, 2)) -> PopulationState.
    step[phase](state) -> (state, metrics): ``log_every`` iterations of that phase; metrics are
    those of the last iteration, each with a leading (P,) axis, except ``finite`` (whether the
    loss and every gradient were finite in every iteration of the chunk) and
    ``first_nonfinite`` (offset in the chunk of the first iteration that was not).
    evaluate(state, key) -> (P, P) accuracy matrix of sender i with receiver j.
    """

    init: Callable[[jax.Array], PopulationState]
    step: dict[str, Callable[[PopulationState], tuple[PopulationState, dict]]]
    evaluate: Callable[[PopulationState, jax.Array], jax.Array]


def pair_keys(seed: int, population_size: int) -> jax.Array:
    """(P, 2) keys: pair i gets fold_in(PRNGKey(seed), i)."""
    root = jax.random.PRNGKey(seed)
    return jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.arange(population_size))


def _all_finite(tree: Any) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def make_trainer(game: G.Game) -> Trainer:
    """Builds the jitted init, phase steps and evaluation for ``game``'s config."""
    c = game.config
    optimizer = optax.adam(c.learning_rate)

    def init_pair(key):
        key, sub = jax.random.split(key)
        params = G.init_pair(game, sub)
        return PopulationState(params, optimizer.init(params), optimizer.init(params.sender), key)

    def protocol_iteration(state: PopulationState, _):
        key, sub = jax.random.split(state.key)
        (loss, metrics), grads = jax.value_and_grad(
            lambda p: G.pair_loss(game, p, sub), has_aux=True
        )(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = dict(metrics, loss=loss, finite=jnp.isfinite(loss) & _all_finite(grads))
        return state._replace(params=params, opt_state=opt_state, key=key), metrics

    def curriculum_iteration(state: PopulationState, _):
        key, sub = jax.random.split(state.key)
        (loss, metrics), grads = jax.value_and_grad(
            lambda s: G.curriculum_loss(game, state.params._replace(sender=s), sub), has_aux=True
        )(state.params.sender)
        updates, opt_state = optimizer.update(grads, state.curriculum_opt_state)
        sender = optax.apply_updates(state.params.sender, updates)
        metrics = dict(metrics, loss=loss, finite=jnp.isfinite(loss) & _all_finite(grads))
        new = state._replace(
            params=state.params._replace(sender=sender), curriculum_opt_state=opt_state, key=key
        )
        return new, metrics

    def chunk(iteration):
        def run(state):
            state, metrics = jax.lax.scan(iteration, state, None, length=c.log_every)
            finite = metrics.pop("finite")  # (log_every,): every iteration of the chunk
            last = jax.tree_util.tree_map(lambda x: x[-1], metrics)
            # finite: the whole chunk; first_nonfinite: offset of its first bad iteration
            return state, dict(last, finite=jnp.all(finite), first_nonfinite=jnp.argmin(finite))

        return jax.jit(jax.vmap(run))

    @jax.jit
    def evaluate(state: PopulationState, key: jax.Array) -> jax.Array:
        return G.accuracy_matrix(
            game, state.params.sender, state.params.receiver, key, c.eval_batch_size
        )

    return Trainer(
        init=jax.jit(jax.vmap(init_pair)),
        step={"curriculum": chunk(curriculum_iteration), "protocol": chunk(protocol_iteration)},
        evaluate=evaluate,
    )


def phase_plan(game: G.Game) -> list[tuple[str, int]]:
    """[(phase, number of chunks)] in order: the curriculum (if any), then protocol training."""
    c = game.config
    plan = []
    if c.curriculum_iterations:
        plan.append(("curriculum", c.curriculum_iterations // c.log_every))
    plan.append(("protocol", c.iterations // c.log_every))
    return plan


Callback = Callable[[str, int, dict], None]
"""callback(phase, iteration, metrics): called after every chunk; ``iteration`` counts all
iterations done so far (curriculum included); metrics are host numpy arrays with a (P,) axis."""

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


def total_iterations(game: G.Game) -> int:
    """Curriculum plus protocol iterations."""
    return game.config.curriculum_iterations + game.config.iterations


def train(
    game: G.Game,
    keys: jax.Array,
    callback: Callback | None = None,
    trainer: Trainer | None = None,
    *,
    state: PopulationState | None = None,
    start_iteration: int = 0,
    checkpoint_fn: CheckpointFn | None = None,
    checkpoint_every: int = 0,
    eval_key: jax.Array | None = None,
    mesh: Any = None,
) -> PopulationState:
    """Trains a population from ``keys`` (P, 2): the curriculum (if configured), then the protocol.

    Resuming: pass the ``state`` saved after ``start_iteration`` iterations; the remaining chunks
    run exactly as they would have in one uninterrupted call, so the result is bit-for-bit the
    same on the same machine.

    Args:
        game: the game (arm and config).
        keys: (P, 2) per-pair keys, e.g. `pair_keys(config.seed, config.population_size)`;
            unused when ``state`` is given.
        callback: called after every ``log_every`` iterations (see `Callback`).
        trainer: reuse compiled pieces from `make_trainer` (built when None).
        state: a state to continue from (see `CheckpointFn`); None starts from ``keys``.
        start_iteration: iterations already done by ``state`` (a multiple of ``log_every``).
        checkpoint_fn: called every ``checkpoint_every`` iterations and after the last one.
        checkpoint_every: iterations between checkpoints (0: only after the last iteration).
        eval_key: if given, after every protocol chunk the callback's metrics also hold
            ``accuracy_matrix`` (P, P), every sender with every receiver on fresh episodes
            (``trainer.evaluate`` with key fold_in(eval_key, iteration)): the SP and CP
            learning curves.
        mesh: a `mjcomm.sharding.population_mesh`: the population axis is sharded over its
            devices (None: JAX's default placement, one device).

    Returns:
        The final `PopulationState`.

    Raises:
        NonFiniteError: a loss or gradient went non-finite; nothing after the last good chunk
            reaches ``callback`` or ``checkpoint_fn``.
    """
    c = game.config
    if start_iteration % c.log_every or not 0 <= start_iteration <= total_iterations(game):
        raise ValueError(f"start_iteration={start_iteration} is not a chunk boundary of this run")
    from mjcomm import sharding as S

    trainer = trainer or make_trainer(game)
    if state is None:
        state = trainer.init(S.shard(keys, mesh) if mesh is not None else keys)
        if mesh is not None:
            # init leaves constant leaves (zero biases, counts) replicated; one layout for
            # every leaf keeps the chunk step from compiling twice
            state = S.reshard(state, mesh)
    elif mesh is not None:
        state = S.shard(state, mesh)
    done = 0
    for phase, n_chunks in phase_plan(game):
        for _ in range(n_chunks):
            if done < start_iteration:
                done += c.log_every
                continue
            state, metrics = trainer.step[phase](state)
            metrics = S.to_host(metrics)
            if not np.all(metrics["finite"]):
                bad = np.flatnonzero(~np.asarray(metrics["finite"]))
                first = done + int(np.min(np.asarray(metrics["first_nonfinite"])[bad])) + 1
                raise NonFiniteError(first, phase, bad.tolist())
            done += c.log_every
            if eval_key is not None and phase == "protocol":
                matrix = trainer.evaluate(state, jax.random.fold_in(eval_key, done))
                metrics = dict(metrics, accuracy_matrix=S.to_host(matrix))
            if callback is not None:
                callback(phase, done, metrics)
            last = done == total_iterations(game)
            if checkpoint_fn is not None and (
                last or (checkpoint_every and done % checkpoint_every == 0)
            ):
                checkpoint_fn(done, state)
    return state


def make_train(game: G.Game) -> Callable[[jax.Array], tuple[PopulationState, dict]]:
    """A pure ``train(keys) -> (state, metrics)``, the whole run as one jittable function.

    ``metrics[phase]`` stacks the per-chunk metrics: leading axes (chunks, P). It runs the same
    chunk functions as `train`, in the same order, inside one `lax.scan` per phase; use it to
    jit or vmap whole runs (e.g. over seeds).
    """
    trainer = make_trainer(game)
    plan = phase_plan(game)

    def run(keys):
        state = trainer.init(keys)
        history = {}
        for phase, n_chunks in plan:
            state, history[phase] = jax.lax.scan(
                lambda s, _, ph=phase: trainer.step[ph](s), state, None, length=n_chunks
            )
        return state, history

    return run
