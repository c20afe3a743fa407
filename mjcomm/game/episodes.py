"""Recorded episodes: one compiled rollout program per game that every evaluation reads.

Every evaluation of a trained population rolls the senders out and then reads the episodes: the
accuracy matrices (SP/CP, also during training), the causal check, the energy diagnostics, the
external observer's fresh episodes and the report's gesture clips. Compiled as one program each,
they would hold one copy each of the MJX rollout, which is what costs the tracing and the compile.
Here they share one: `episodes_program` rolls out ``(S, B)`` episodes (S senders, B =
``eval_batch_size``) for intents and action noise drawn outside it, and small programs draw the
inputs and read the `Recorded` outputs. The draws are those the fused functions make
(`mjcomm.game.loss.accuracy_matrix`, `mjcomm.evaluation.metrics.intent_energies`, ...) from the
same keys, so the numbers are theirs.

Shapes: S is the number of pairs of the game's conditions (R runs x P pairs), B the config's
``eval_batch_size``; work of another size is padded or cut into calls of B (`record`).
"""

from __future__ import annotations

import threading
import weakref
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mjcomm.core.intents import sample_intents
from mjcomm.core.programs import AheadOfTime, abstract
from mjcomm.game import agents, budget
from mjcomm.game import loss as GL
from mjcomm.game import rules as G


class Recorded(NamedTuple):
    """What evaluation reads of B episodes of each of S senders (MJX's states, float32).

    Attributes:
        energy: (S, B) Phi of each episode, in the units of the energy kind.
        joint_pos: (S, B, T, J, 3) world position of each articulated body, metres.
        joint_rot: (S, B, T, J, 3) world orientation as a rotation vector, radians.
        substep_qpos: (S, B, T, k, nq) qpos after every physics step (for the gesture clips).
    """

    energy: jax.Array
    joint_pos: jax.Array
    joint_rot: jax.Array
    substep_qpos: jax.Array


class Draws(NamedTuple):
    """The inputs of a batch of episodes of S senders, drawn outside the rollout program.

    Attributes:
        intents: (S, B) int32 intents.
        noise: `mjcomm.game.rules.ActionNoise` with leading (S, B) axes.
        observe_keys: (S, ...) keys of the observation noise, as the reader uses them.
    """

    intents: jax.Array
    noise: G.ActionNoise
    observe_keys: jax.Array


def recorded_episodes(episodes: G.Episodes) -> Recorded:
    """The `Recorded` fields of `mjcomm.game.rules.Episodes` (any leading axes)."""
    traj = episodes.trajectory
    return Recorded(episodes.energy, traj.joint_pos, traj.joint_rot, traj.substep_qpos)


def as_episodes(recorded: Recorded, intents: jax.Array) -> G.Episodes:
    """A `mjcomm.game.rules.Episodes` view of one sender's ``recorded`` (B,) episodes for the
    readers (`mjcomm.game.rules.observe`, `mjcomm.game.rules.receiver_view`); the fields it does not
    record are left empty (zero-size arrays)."""
    b = recorded.energy.shape[0]
    empty = jnp.zeros((b, 0), recorded.energy.dtype)
    traj = G.Trajectory(
        joint_pos=recorded.joint_pos,
        joint_rot=recorded.joint_rot,
        qpos=empty,
        qvel=empty,
        ctrl=empty,
        actuator_force=empty,
        actuator_velocity=empty,
        substep_qpos=recorded.substep_qpos,
    )
    return G.Episodes(intents, traj, recorded.energy)


_EPISODES_PROGRAMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_LOCK = threading.RLock()


def episodes_program(game: G.Game) -> AheadOfTime:
    """The game's rollout program, one per game: ``(senders (S,), intents (S, B), noise (S, B,
    ...)) -> Recorded (S, B)``, each sender played with `mjcomm.game.rules.play`. Compiled ahead
    (`start_episodes`) at a lower CPU priority, beside whatever runs next."""
    with _LOCK:
        if game not in _EPISODES_PROGRAMS:

            def episodes(senders, intents, noise):
                played = jax.vmap(lambda s, i, n: G.play(game, s, i, n))(senders, intents, noise)
                return recorded_episodes(played)

            _EPISODES_PROGRAMS[game] = AheadOfTime(episodes, background=True)
        return _EPISODES_PROGRAMS[game]


def noise_like(game: G.Game, n_senders: int, batch: int) -> G.ActionNoise:
    """Placeholders of the action noise of (n_senders, batch) episodes."""
    c, arm = game.config, game.arm
    command = jax.ShapeDtypeStruct((n_senders, batch, c.horizon, arm.nu), jnp.float32)
    push = (
        jax.ShapeDtypeStruct((n_senders, batch, c.horizon, arm.nv), jnp.float32)
        if game.disturbs
        else None
    )
    return G.ActionNoise(command, push)


def episodes_args_like(game: G.Game, senders: Any) -> tuple:
    """Placeholders of `episodes_program`'s arguments for ``senders`` (leading (S,) axis) at
    B = ``eval_batch_size``: (senders, intents (S, B), noise (S, B, ...))."""
    s = jax.tree_util.tree_leaves(senders)[0].shape[0]
    b = game.config.eval_batch_size
    return abstract(senders), jax.ShapeDtypeStruct((s, b), jnp.int32), noise_like(game, s, b)


def start_episodes(game: G.Game, senders: Any) -> AheadOfTime:
    """Traces `episodes_program` for ``senders`` (or their placeholders, leading (S,) axis) and
    starts its compile (once per game); returns the program."""
    program = episodes_program(game)
    program.start(*episodes_args_like(game, senders))
    return program


def _pad_axis1(x: jax.Array, size: int) -> jax.Array:
    pad = [(0, 0)] * x.ndim
    pad[1] = (0, size - x.shape[1])
    return jnp.pad(x, pad)


def record(
    game: G.Game,
    senders: Any,
    intents: jax.Array,
    noise: G.ActionNoise,
    program: AheadOfTime | None = None,
) -> Recorded:
    """Plays M episodes of each of S senders through ``program`` (default: the game's
    `episodes_program`) in calls of B = ``eval_batch_size`` episodes (the last one padded).

    Args:
        senders: (S,) sender parameters.
        intents: (S, M) int32.
        noise: `mjcomm.game.rules.ActionNoise` with leading (S, M) axes.

    Returns:
        `Recorded` with leading (S, M) axes (device arrays).
    """
    program = program or episodes_program(game)
    b = game.config.eval_batch_size
    m = intents.shape[1]
    if m == b:  # one call, nothing to cut or pad
        return program(senders, intents, noise)
    parts = []
    for start in range(0, m, b):
        stop = min(start + b, m)

        def part(x, start=start, stop=stop):
            return _pad_axis1(x[:, start:stop], b)

        rec = program(senders, part(intents), jax.tree_util.tree_map(part, noise))
        parts.append(jax.tree_util.tree_map(lambda x, n=stop - start: x[:, :n], rec))
    if len(parts) == 1:
        return parts[0]
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=1), *parts)


def run_conditions(conditions: G.Condition, p_run: int) -> G.Condition:
    """(R,) the conditions of runs of ``p_run`` consecutive pairs (a run's pairs share one)."""
    return jax.tree_util.tree_map(lambda x: x[:, 0], G.split_runs(conditions, p_run))


def _flatten_runs(tree: Any) -> Any:
    """Leading (R, P, ...) axes -> (R * P, ...)."""
    return jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), tree)


def matrix_draws(
    game: G.Game, conditions: G.Condition, keys: jax.Array, batch: int, shuffled: bool = False
) -> Draws:
    """The draws of `mjcomm.game.loss.run_accuracy_matrices`: run r splits keys[r] into one key per
    sender, and each sender splits its key into intents, action noise and observation keys.
    With ``shuffled``, the draws of the causal check (`mjcomm.evaluation.metrics.Evaluation`): each
    sender's key splits in four, the last for the permutation of its observations.

    Args:
        conditions: (R * P,) the pairs' conditions; keys: (R, 2).

    Returns:
        `Draws` with leading (R * P,) axes; observe_keys (R * P, 2), or (R * P, 2, 2) (the
        observation key, then the permutation key) with ``shuffled``.
    """
    p_run = game.config.population_size
    run_cond = run_conditions(conditions, p_run)

    def per_run(cond, key):
        def per_sender(k):
            ks = jax.random.split(k, 4 if shuffled else 3)
            intents = sample_intents(ks[0], cond.probs, batch)
            return intents, G.action_noise(game, ks[1], batch, cond), ks[2:] if shuffled else ks[2]

        return jax.vmap(per_sender)(jax.random.split(key, p_run))

    return Draws(*_flatten_runs(jax.vmap(per_run)(run_cond, keys)))


def read_matrices(
    game: G.Game,
    receivers: Any,
    recorded: Recorded,
    draws: Draws,
    conditions: G.Condition,
    shuffled: bool = False,
) -> jax.Array:
    """Accuracy (R, P, P) of each run's sender i decoded by its receiver j on ``recorded``
    (drawn by `matrix_draws`), as `mjcomm.game.loss.accuracy_matrix` reads them. With
    ``shuffled`` (draws of ``matrix_draws(..., shuffled=True)``), instead (R, P): each pair's
    self-play accuracy with its observations permuted across the batch (the causal check)."""
    p_run = game.config.population_size
    run_cond = run_conditions(conditions, p_run)
    runs = G.split_runs((receivers, recorded, draws), p_run)

    def per_run(run, cond):
        receivers_r, recorded_r, draws_r = run

        def view(rec, intents, ko):
            ep = as_episodes(rec, intents)
            return G.receiver_view(game, ep, ko, cond.energy_input, cond.energy_unit)

        keys = draws_r.observe_keys
        obs = jax.vmap(view)(recorded_r, draws_r.intents, keys[:, 0] if shuffled else keys)
        if not shuffled:
            logits = jax.vmap(
                lambda o: jax.vmap(agents.receiver_logits, in_axes=(0, None))(receivers_r, o)
            )(obs)  # (P senders, P receivers, B, N)
            logits = GL.mask_logits(logits, cond.n_intents)
            return jnp.mean(jnp.argmax(logits, -1) == draws_r.intents[:, None], axis=-1)

        def one(receiver, o, intents, kp):
            o = o[jax.random.permutation(kp, o.shape[0])]
            logits = GL.mask_logits(agents.receiver_logits(receiver, o), cond.n_intents)
            return jnp.mean(jnp.argmax(logits, -1) == intents)

        return jax.vmap(one)(receivers_r, obs, draws_r.intents, keys[:, 1])

    return jax.vmap(per_run)(runs, run_cond)


class StagedProgram:
    """Programs run one after another (draws -> the game's rollouts -> reads), each compiled
    ahead (`mjcomm.core.programs.AheadOfTime`) for the output shapes of the one before.

    Subclasses give ``_stages(*args, run)``, which runs the stages with ``run(stage,
    *stage_args)``, and list them in ``stages()``. `start` runs ``_stages`` on placeholders:
    each ``run`` then traces the stage, starts its compile and returns its output shapes.
    """

    def _stages(self, *args: Any, run: Any) -> Any:
        raise NotImplementedError

    def stages(self) -> list[AheadOfTime]:
        raise NotImplementedError

    def start(self, *args: Any) -> None:
        """Traces every stage for ``args`` (values or placeholders) and starts their compiles."""
        self._stages(*args, run=lambda stage, *a: stage.start(*a))

    @property
    def started(self) -> bool:
        """Whether calls run the stages compiled by `start` (see `AheadOfTime.started`)."""
        return all(stage.started for stage in self.stages())

    def ready(self) -> bool:
        return all(stage.ready() for stage in self.stages())

    def wait(self) -> float:
        """Waits for every stage's compile; returns the seconds waited."""
        return sum(stage.wait() for stage in self.stages())

    def jitted(self, *args: Any) -> Any:
        """The same stages through their plain `jax.jit` functions (nothing compiled ahead)."""
        return self._stages(*args, run=lambda stage, *a: stage.jitted(*a))

    def __call__(self, *args: Any) -> Any:
        return self._stages(*args, run=lambda stage, *a: stage(*a))


class AccuracyMatrices(StagedProgram):
    """`mjcomm.game.loss.run_accuracy_matrices` at the config's ``eval_batch_size`` as three staged
    programs: ``(params (R * P,), conditions (R * P,), keys (R, 2)) -> (R, P, P)``, the same
    numbers. With ``shuffled``, the causal check's (R, P) self-play accuracies on permuted
    observations instead (`read_matrices`). One per game (`accuracy_matrices_program`):
    training's evaluation and `mjcomm.evaluation.metrics.Evaluation` share it, and all of them share
    the game's rollout program (`episodes_program`)."""

    def __init__(self, game: G.Game, shuffled: bool = False):
        batch = game.config.eval_batch_size
        self.draw = AheadOfTime(
            lambda cond, keys: matrix_draws(game, cond, keys, batch, shuffled), background=True
        )
        self.episodes = episodes_program(game)
        self.read = AheadOfTime(
            lambda receivers, rec, draws, cond: read_matrices(
                game, receivers, rec, draws, cond, shuffled
            ),
            background=True,
        )

    def stages(self) -> list[AheadOfTime]:
        return [self.draw, self.episodes, self.read]

    def _stages(self, params, conditions, keys, *, run):
        draws = run(self.draw, conditions, keys)
        rec = run(self.episodes, params.sender, draws.intents, draws.noise)
        return run(self.read, params.receiver, rec, draws, conditions)


_MATRICES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def forget_programs() -> None:
    """Drops every game's compiled episode and accuracy programs (`episodes_program`,
    `accuracy_matrices_program`): the next call traces them anew (`mjcomm.game.budget`)."""
    with _LOCK:
        _EPISODES_PROGRAMS.clear()
        _MATRICES.clear()


budget.forget_on_entry(forget_programs)


def accuracy_matrices_program(game: G.Game, shuffled: bool = False) -> AccuracyMatrices:
    """The game's `AccuracyMatrices` (one per game and ``shuffled``)."""
    with _LOCK:
        per_game = _MATRICES.setdefault(game, {})
        if shuffled not in per_game:
            per_game[shuffled] = AccuracyMatrices(game, shuffled)
        return per_game[shuffled]


def energy_draws(game: G.Game, key: jax.Array, n: int, per_intent: int, n_senders: int, condition):
    """The draws of `mjcomm.evaluation.metrics.intent_energies`: intents 0..n-1 ``per_intent`` times
    each, sender p's action noise from the p-th key of ``jax.random.split(key, n_senders)``.

    Returns:
        intents (n_senders, n * per_intent) and the noise with those leading axes.
    """
    m = n * per_intent
    intents = jnp.repeat(jnp.arange(n, dtype=jnp.int32), per_intent)
    noise = jax.vmap(lambda k: G.action_noise(game, k, m, condition))(
        jax.random.split(key, n_senders)
    )
    return jnp.broadcast_to(intents, (n_senders, m)), noise


def gesture_draws(game: G.Game, intents: jax.Array, key: jax.Array, n_senders: int):
    """The draws of `mjcomm.game.rules.generate` for ``intents`` (I,) with ``key``, the same for
    each of ``n_senders`` senders: intents (n_senders, I) and their noise (n_senders, I, ...)."""
    noise = G.action_noise(game, key, intents.shape[0])
    tile = lambda x: jnp.broadcast_to(x, (n_senders, *x.shape))  # noqa: E731
    return tile(intents), jax.tree_util.tree_map(tile, noise)
