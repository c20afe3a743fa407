"""The embodied referential game for one sender-receiver pair: its rules and rollouts.

intents -> sender rollouts on the arm (torques, through MJX) -> trajectory and energy ->
noisy view (or energy alone) -> receiver -> loss = cross-entropy + lambda * Phi / Phi_unit.

Senders learn by backpropagating the loss through the receiver and through the physics
(SVG(inf)). The loss and the accuracies are `mjcomm.game.loss`'. Nothing here knows about
populations, files or the CLI; a population vmaps these functions over its leading pair axis.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjcomm.core.config import Config, ConfigError
from mjcomm.core.intents import (
    intent_probs,
)
from mjcomm.game import agents, budget
from mjcomm.physics.arm import Arm, Trajectory, rollout
from mjcomm.physics.energy import energy, energy_scale
from mjcomm.physics.price import VIEW_CHANNELS, message_price


class Condition(NamedTuple):
    """One pair's experimental condition as traced data (a population stacks a (P,) axis).

    Runs that differ only in these values share one compiled program and can train as one
    population (see `mjcomm.training.grid`).

    Attributes:
        probs: (N_max,) intent probabilities; zero beyond the pair's own ``n_intents``.
        n_intents: () int32, the pair's N (intents >= N do not exist for it).
        energy_weight: () lambda of the energy penalty (its value at the end of the energy
            schedule, `mjcomm.game.loss.energy_weight_at`).
        energy_anneal_from: () lambda at protocol step 0 (0: lambda constant).
        energy_anneal_fraction: () share of the protocol iterations over which lambda moves
            geometrically from ``energy_anneal_from`` to ``energy_weight``.
        energy_unit: () Phi_unit (`penalty_unit`), in the units of Phi: the penalty divides Phi
            by it, and energy receivers and observers read Phi in it.
        energy_input: () bool, the receiver reads Phi / Phi_unit instead of the trajectory.
        curriculum_iterations: () int32 torque-curriculum iterations before protocol training.
        iterations: () int32 protocol-training iterations.
        sigma_action: () sigma_a, the action noise's std (see `generate`).
        noise_disturbance: () bool, the action noise is a joint disturbance the energy does not
            charge (``action_noise='disturbance'``) instead of part of the command.
        intent_curriculum: () bool, protocol training follows an intent curriculum
            (``frequency`` or ``rarest_first``; `mjcomm.core.intents.curriculum_window`).
        other_play: () bool, ``other_play = 'mirror'``: each training episode's sender acts
            as one of the arm's mirror images, drawn uniformly (`mirror_signs`).
        balanced_intents: () bool, ``intent_weighting = 'balanced'``: protocol training draws
            intents uniformly and weights the energy by p_i / u_i
            (`mjcomm.core.intents.training_draw`).
        rarest_first: () bool, the curriculum's stages train on the k rarest intents, not the
            k most frequent (``intent_curriculum = 'rarest_first'``).
        newest_credit: () bool, ``curriculum_credit = 'newest'``: for the first half of each
            curriculum stage only the newest intent's cross-entropy moves the sender
            (`mjcomm.core.intents.arrival`).
    """

    probs: jax.Array
    n_intents: jax.Array
    energy_weight: jax.Array
    energy_anneal_from: jax.Array
    energy_anneal_fraction: jax.Array
    energy_unit: jax.Array
    energy_input: jax.Array
    curriculum_iterations: jax.Array
    iterations: jax.Array
    sigma_action: jax.Array
    noise_disturbance: jax.Array
    intent_curriculum: jax.Array
    balanced_intents: jax.Array
    other_play: jax.Array
    rarest_first: jax.Array
    newest_credit: jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class Game:
    """Static description of a game: the arm and the shapes every pair shares.

    Attributes:
        arm: the arm.
        config: the run configuration (for a grid of runs: the first run's; only the fields
            the runs share are read from it).
        n_intents: N_max, the intent axis of every per-intent array (the run's N for one run).
        receiver_size: D, a receiver's input size: the trajectory view's size if any receiver
            reads the trajectory (`observation_size`), else 1. Energy receivers of a mixed grid
            read Phi / Phi_unit padded with zeros.
        energy_unit: Phi_unit of ``config`` (`penalty_unit`), in the units of Phi. Each pair
            carries its own (`Condition.energy_unit`): the penalty divides by it and energy
            receivers and observers read Phi in it; this one serves the torque curriculum and
            callers that pass no condition.
        probs: (N,) intent probabilities of ``config`` (its own N).
        disturbs: whether any run applies its action noise as a joint disturbance (only then
            do rollouts carry one).
        mirrors: whether any run trains with other-play over the arm's mirror images (only
            then do training rollouts carry a symmetry per episode).
        holds: whether any run trains with ``curriculum_credit = 'newest'`` (only then does
            the loss hold back the earlier intents' cross-entropy from the sender).
    """

    arm: Arm
    config: Config
    n_intents: int
    receiver_size: int
    energy_unit: float
    probs: np.ndarray
    disturbs: bool = False
    mirrors: bool = False
    holds: bool = False

    def observation_size(self, kind: str) -> int:
        """Size of an observation of one kind: T*J*C for 'trajectory' (C channels per body,
        `mjcomm.physics.price.VIEW_CHANNELS`), 1 for 'energy'."""
        if kind == "trajectory":
            return self.config.horizon * self.arm.n_joints * view_channels(self.config.view)
        return 1

    def condition(self, config: Config | None = None) -> Condition:
        """The `Condition` of ``config`` (default: the game's own), padded to N_max."""
        c = config or self.config
        return make_condition(c, self.n_intents, penalty_unit(self.arm, c))

    def conditions(self, n_pairs: int | None = None) -> Condition:
        """The game's own condition broadcast to (P,) (P = population_size when None)."""
        n = n_pairs or self.config.population_size
        return stack_conditions([self.condition()] * n)


def view_channels(view: str) -> int:
    """Channels a trajectory view shows of each body per policy step (see `observe`)."""
    return VIEW_CHANNELS[view]


def vertical_axis(arm: Arm) -> np.ndarray:
    """(2,) the horizontal position (x, y, metres) of the first articulated body's frame at the
    reference pose: the vertical line through it is the axis the arm's mirror images and turns
    keep (for the bundled arms, the mount's). Computed once per arm (`observe` asks for it on
    every call)."""
    if "vertical_axis" not in arm._cache:
        m = arm.mj_model
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        arm._cache["vertical_axis"] = np.array(d.xpos[arm.joint_body_ids[0], :2])
    return arm._cache["vertical_axis"]


def _norm(x: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis with a finite gradient (zero) at the origin."""
    return jnp.sqrt(jnp.maximum(jnp.sum(x**2, axis=-1), 1e-24))


def mirror_invariant_view(pos: jax.Array, rot: jax.Array, axis: jax.Array) -> jax.Array:
    """What every mirror image of a motion, and every turn of it about the vertical, share.

    Per body: its reach (horizontal distance from the vertical ``axis``), its height, and the
    lengths of the horizontal and vertical parts of its rotation vector. A reflection x -> -x
    maps a rotation vector (a, b, c) to (a, -b, -c) and a turn about the vertical turns its
    horizontal part, so none of these changes; the receiver cannot tell a gesture from its
    mirror images, nor (to first order near rest) +u from -u.

    Args:
        pos: (..., 3) world positions, metres.
        rot: (..., 3) world rotation vectors, radians.
        axis: (2,) the axis' horizontal position, metres (`vertical_axis`).

    Returns:
        (..., 4): reach (m), height (m), |rot_xy| (rad), |rot_z| (rad).
    """
    reach = _norm(pos[..., :2] - axis)
    return jnp.stack([reach, pos[..., 2], _norm(rot[..., :2]), jnp.abs(rot[..., 2])], axis=-1)


def penalty_unit(arm: Arm, config: Config) -> float:
    """Phi_unit under ``config``'s rules: the energy penalty is lambda * Phi / Phi_unit, and
    energy receivers and observers read Phi / Phi_unit.

    ``energy_unit = "full_torque"``: full torque on every actuator for the whole episode
    (`mjcomm.physics.energy.energy_scale`). ``"visible"``: the price of the smallest visible
    message, the energy of the cheapest gesture a receiver tells from rest at d' = 3 under the
    run's view, observation noise and action noise (`mjcomm.physics.price.message_price`), so
    lambda = 1 makes that gesture cost one nat.
    """
    c = config
    if c.energy_unit == "visible":
        price = message_price(
            arm,
            c.horizon,
            c.substeps,
            c.sigma_pos,
            c.sigma_rot,
            c.sigma_action,
            c.view,
            energy_kind=c.energy_kind,
        ).energy
        if not np.isfinite(price):
            raise ConfigError(
                f"energy_unit='visible' with view={c.view!r}: no gesture of this arm moves what "
                "that view shows, so a visible message has no price; use another view or "
                "energy_unit='full_torque'"
            )
        return price
    return energy_scale(arm, c.horizon, c.substeps, c.energy_kind)


def make_condition(config: Config, n_max: int, energy_unit: float) -> Condition:
    """The `Condition` of ``config`` padded to ``n_max`` intents, with the penalty's unit
    ``energy_unit`` (`penalty_unit`)."""
    probs = np.zeros(n_max)
    probs[: config.n_intents] = intent_probs(
        config.n_intents, config.distribution, config.zipf_exponent
    )
    return Condition(
        probs=jnp.asarray(probs, dtype=jnp.float32),
        n_intents=jnp.asarray(config.n_intents, jnp.int32),
        energy_weight=jnp.asarray(config.energy_weight, jnp.float32),
        energy_anneal_from=jnp.asarray(config.energy_anneal_from, jnp.float32),
        energy_anneal_fraction=jnp.asarray(config.energy_anneal_fraction, jnp.float32),
        energy_unit=jnp.asarray(energy_unit, jnp.float32),
        energy_input=jnp.asarray(config.receiver_input == "energy"),
        curriculum_iterations=jnp.asarray(config.curriculum_iterations, jnp.int32),
        iterations=jnp.asarray(config.iterations, jnp.int32),
        sigma_action=jnp.asarray(config.sigma_action, jnp.float32),
        noise_disturbance=jnp.asarray(config.action_noise == "disturbance"),
        intent_curriculum=jnp.asarray(config.intent_curriculum != "none"),
        balanced_intents=jnp.asarray(config.intent_weighting == "balanced"),
        other_play=jnp.asarray(config.other_play == "mirror"),
        rarest_first=jnp.asarray(config.intent_curriculum == "rarest_first"),
        newest_credit=jnp.asarray(config.curriculum_credit == "newest"),
    )


def stack_trees(trees: list):
    """Pytrees of one structure stacked along a new leading axis."""
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def stack_conditions(conditions: list[Condition]) -> Condition:
    """Stacks conditions along a new leading (P,) axis."""
    return stack_trees(conditions)


def tree_where(flag: jax.Array, new, old):
    """``new`` where ``flag`` (a scalar) holds, else ``old``, leaf by leaf."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(flag, a, b), new, old)


def split_runs(tree, p_run: int):
    """Leading (R * P_run,) axis of every leaf cut into (R, P_run): consecutive pairs form a run."""
    return jax.tree_util.tree_map(lambda x: x.reshape((-1, p_run) + x.shape[1:]), tree)


def make_game(arm: Arm, config: Config, configs: list[Config] | None = None) -> Game:
    """The game of ``config``; with ``configs`` (a grid of runs), shapes fit all of them."""
    configs = configs or [config]
    n_max = max(c.n_intents for c in configs)
    kinds = {c.receiver_input for c in configs}
    view_size = config.horizon * arm.n_joints * view_channels(config.view)
    size = view_size if "trajectory" in kinds else 1
    probs = intent_probs(config.n_intents, config.distribution, config.zipf_exponent)
    unit = penalty_unit(arm, config)
    disturbs = any(c.action_noise == "disturbance" for c in configs)
    if disturbs:
        arm.actuator_moment()  # raises ArmError for an arm whose actuators cannot be disturbed
    poses = {c.start_pose for c in configs}
    if len(poses) > 1:
        raise ConfigError(
            f"start_pose differs between the runs of one grid ({sorted(poses)}): it is a rule of "
            "the whole game; run each pose as its own grid"
        )
    arm.start_pose(config.start_pose)  # raises ArmError for an unknown or unholdable pose
    mirrors = any(c.other_play == "mirror" for c in configs)
    if mirrors:
        arm.mirror_signs()  # raises ArmError for an arm whose mirror images are no symmetry
    return Game(
        arm=arm,
        config=config,
        n_intents=n_max,
        receiver_size=size,
        energy_unit=unit,
        probs=probs,
        disturbs=disturbs,
        mirrors=mirrors,
        holds=any(c.curriculum_credit == "newest" for c in configs),
    )


class PairParams(NamedTuple):
    """Parameters of one pair (a population stacks these with a leading (P,) axis)."""

    sender: agents.Params
    receiver: agents.Params


class Episodes(NamedTuple):
    """A batch of B episodes of one sender.

    Attributes:
        intents: (B,) int32 intents communicated.
        trajectory: a Trajectory with leading (B,) axis.
        energy: (B,) Phi(tau) of each episode, in the units of the energy kind.
    """

    intents: jax.Array
    trajectory: Trajectory
    energy: jax.Array


def init_pair(game: Game, key: jax.Array, config: Config | None = None) -> PairParams:
    """A fresh pair for ``config`` (default: the game's), padded to the game's shapes.

    The weights are drawn at the config's own shapes (N, its receiver input) and padded with
    zeros (`pad_pair`), so a pair starts the same whether it trains alone or in a grid.
    """
    c = config or game.config
    ks, kr = jax.random.split(key)
    arm = game.arm
    sender = agents.sender_init(ks, arm.nq, arm.nv, arm.nu, c.n_intents, c.hidden_size)
    receiver = agents.receiver_init(
        kr, game.observation_size(c.receiver_input), c.n_intents, c.hidden_size
    )
    return pad_pair(game, PairParams(sender, receiver), c)


def _resize(x: jax.Array, axis: int, size: int) -> jax.Array:
    """``x`` cut or zero-padded at the end of ``axis`` (negative) to ``size``."""
    n = x.shape[axis]
    if size <= n:
        return jax.lax.slice_in_dim(x, 0, size, axis=x.ndim + axis)
    pad = [(0, 0)] * x.ndim
    pad[axis] = (0, size - n)
    return jnp.pad(x, pad)


def _reshape_pair(params: PairParams, n_sender_in: int, n_receiver_in: int, n_out: int):
    params = jax.tree_util.tree_map(lambda x: x, params)  # a copy to edit
    first = params.sender["layers"][0]
    first["w"] = _resize(first["w"], -2, n_sender_in)
    rfirst, rlast = params.receiver["layers"][0], params.receiver["layers"][-1]
    rfirst["w"] = _resize(rfirst["w"], -2, n_receiver_in)
    rlast["w"] = _resize(rlast["w"], -1, n_out)
    rlast["b"] = _resize(rlast["b"], -1, n_out)
    return params


def pad_pair(game: Game, params: PairParams, config: Config) -> PairParams:
    """``params`` (any leading axes) of ``config``'s own shapes zero-padded to the game's.

    The sender's one-hot input and the receiver's logits grow to N_max, an energy receiver's
    input to D. Padded weights meet only zero inputs or masked logits, so their gradients are
    zero and Adam leaves them at zero.
    """
    arm = game.arm
    n_in = agents.sender_input_size(arm.nq, arm.nv, game.n_intents)
    return _reshape_pair(params, n_in, game.receiver_size, game.n_intents)


def unpad_pair(game: Game, params: PairParams, config: Config) -> PairParams:
    """Inverse of `pad_pair`: ``params`` (any leading axes) at ``config``'s own shapes."""
    arm = game.arm
    n_in = agents.sender_input_size(arm.nq, arm.nv, config.n_intents)
    size = game.observation_size(config.receiver_input)
    return _reshape_pair(params, n_in, size, config.n_intents)


SenderFn = Callable[[Any, jax.Array], jax.Array]
"""sender(params, observation (nq + nv + 1 + N,)) -> action (nu,), the pre-squash command (see
`mjcomm.game.agents.sender_observation`); the rules add the action noise and squash it."""


class ActionNoise(NamedTuple):
    """The action noise of B episodes as the rules apply it (see `action_noise`).

    Attributes:
        command: (B, T, nu) added to the sender's action before the squash (zero where the run
            applies its noise as a disturbance).
        disturbance: (B, T, nv) generalized force on the joints, N m, or None when no run of
            the game disturbs.
    """

    command: jax.Array
    disturbance: jax.Array | None


def action_noise(
    game: Game, key: jax.Array, n_episodes: int, condition: Condition | None = None
) -> ActionNoise:
    """Draws the action noise eps ~ N(0, sigma_a^2) per actuator and policy step of
    ``n_episodes`` episodes and places it as ``condition`` (default: the game's own) says: in
    the command before the squash, or as the joint disturbance half * eps beside the motors,
    which the energy (from the actuator forces) does not include."""
    c, arm = game.config, game.arm
    cond = game.condition() if condition is None else condition
    eps = cond.sigma_action * jax.random.normal(key, (n_episodes, c.horizon, arm.nu))
    in_command = jnp.where(cond.noise_disturbance, 0.0, eps)
    if not game.disturbs:
        return ActionNoise(in_command, None)
    low, high = jnp.asarray(arm.ctrl_low), jnp.asarray(arm.ctrl_high)
    moment = jnp.asarray(arm.actuator_moment(), eps.dtype)  # (nu, nv)
    scale = jnp.where(cond.noise_disturbance, 0.5 * (high - low), 0.0).astype(eps.dtype)
    return ActionNoise(in_command, (eps * scale) @ moment)


def start_state(game: Game) -> tuple[jax.Array, jax.Array]:
    """(qpos (nq,), qvel (nv,)) every episode of the game starts from: the arm still at
    ``config.start_pose`` (`mjcomm.physics.arm.Arm.start_pose`)."""
    rest = game.arm.rest_data()  # for the float width
    qpos, _ = game.arm.start_pose(game.config.start_pose)  # qpos0 for 'rest'
    return jnp.asarray(qpos, rest.qpos.dtype), jnp.zeros_like(rest.qvel)


def command_bias(game: Game) -> np.ndarray | None:
    """(nu,) the pre-squash command that exerts the torque holding ``config.start_pose``
    (`agents.unsquash` of `mjcomm.physics.arm.Arm.start_pose`'s hold), which every command is
    offset by, so that a zero command holds the pose; None at rest (no offset)."""
    if game.config.start_pose == "rest":
        return None
    arm = game.arm
    _, hold = arm.start_pose(game.config.start_pose)
    return np.asarray(agents.unsquash(hold, arm.ctrl_low, arm.ctrl_high), np.float32)


def sender_controller(
    game: Game,
    sender: Any,
    intent: jax.Array,
    command_noise: jax.Array,
    policy: SenderFn = agents.mlp_sender,
    mirror: jax.Array | None = None,
) -> Callable[[jax.Array, jax.Array, jax.Array], jax.Array]:
    """The `mjcomm.physics.arm.Controller` of one episode: ``policy`` with parameters ``sender``
    reads (qpos, qvel, progress t / T, one-hot ``intent``) and its action plus ``command_noise[t]``
    ((T, nu), before the bound) plus the `command_bias` of a held start pose is squashed into
    the actuators' ctrlrange (N m).

    With ``mirror`` ((nv,) signs, a row of `mjcomm.physics.arm.Arm.mirror_signs`) the sender
    acts as its mirror image g: it reads g(qpos, qvel) and its action is mapped by g, so the
    arm moves as the mirror image of what the sender would do from the mirrored state."""
    c, arm = game.config, game.arm
    low, high = jnp.asarray(arm.ctrl_low), jnp.asarray(arm.ctrl_high)
    onehot = jax.nn.one_hot(intent, game.n_intents)
    bias = command_bias(game)
    if bias is not None:
        command_noise = command_noise + bias
    if mirror is not None:
        to_actuators = jnp.asarray(np.abs(arm.actuator_moment()) > 0, mirror.dtype)  # (nu, nv)
        mirror_u = to_actuators @ mirror

    def controller(t, qpos, qvel):
        progress = t.astype(qpos.dtype) / c.horizon
        if mirror is not None:
            qpos, qvel = mirror * qpos, mirror * qvel
        obs = agents.sender_observation(qpos, qvel, progress, onehot)
        action = policy(sender, obs)
        if mirror is not None:
            action = mirror_u * action
        return agents.squash(action + command_noise[t], low, high)

    return controller


def play(
    game: Game,
    sender: Any,
    intents: jax.Array,
    noise: ActionNoise,
    policy: SenderFn = agents.mlp_sender,
    mirrors: jax.Array | None = None,
) -> Episodes:
    """Rolls out ``policy`` with parameters ``sender`` once per intent of ``intents`` (B,) under
    the given ``noise``: torque = squash(action + noise.command), with noise.disturbance on the
    joints; Phi from the simulator's actuator forces. ``mirrors`` (B, nv): each episode's
    mirror image of the sender (`sender_controller`), or None for the sender itself."""
    c, arm = game.config, game.arm

    def one(intent, command_noise, push, start, mirror):
        traj = rollout(
            arm,
            sender_controller(game, sender, intent, command_noise, policy, mirror),
            c.horizon,
            c.substeps,
            remat=c.remat,
            linalg=c.linalg,
            disturbance=push,
            start=start,
        )
        return traj, energy(
            traj, arm.timestep, c.energy_kind, arm.dof_inertia, c.negative_torque_cost
        )

    # every episode starts still at the start pose; the start state goes in batched (`rollout`),
    # plus a zero computed from the sender's parameters: the scans' carry then depends on
    # them from the first step, as it does after it, so JAX's fixpoints over which carries are
    # batched over pairs (vmap) and which have a tangent (grad) hold at their first pass instead
    # of tracing every scan body again (the quickstart's training chunk traced in 26 s instead
    # of 35). For finite parameters adding the zero leaves every value as it was.
    qpos, qvel = start_state(game)
    n = intents.shape[0]
    total = sum(jnp.sum(x) for x in jax.tree_util.tree_leaves(sender))
    zero = (0.0 * jnp.asarray(total)).astype(qpos.dtype)
    start = (jnp.broadcast_to(qpos + zero, (n, arm.nq)), jnp.broadcast_to(qvel + zero, (n, arm.nv)))
    traj, phi = jax.vmap(one)(intents, noise.command, noise.disturbance, start, mirrors)
    if budget.counting():  # the benchmark's budget: B episodes played (`mjcomm.game.budget`)
        # the zeros reach every output, so the count stays whatever the caller reads
        traj, phi = budget.add_zeros((traj, phi), budget.tally(phi))
    return Episodes(intents, traj, phi)


def generate(
    game: Game,
    sender: Any,
    intents: jax.Array,
    key: jax.Array,
    condition: Condition | None = None,
    policy: SenderFn = agents.mlp_sender,
    mirrors: jax.Array | None = None,
) -> Episodes:
    """Rolls out ``sender`` once per intent in ``intents`` (B,), with action noise from ``key``
    (`action_noise`, then `play`). ``policy`` is the sender's function (default: mjcomm's MLP);
    ``mirrors`` (B, nv) as in `play`."""
    noise = action_noise(game, key, intents.shape[0], condition)
    return play(game, sender, intents, noise, policy, mirrors)


def training_mirrors(game: Game, condition: Condition, key: jax.Array, n: int) -> jax.Array | None:
    """(n, nv) each training episode's mirror image of the sender under other-play: one of
    the arm's 4 (`mjcomm.physics.arm.Arm.mirror_signs`) drawn uniformly from ``key``, or the
    identity for pairs without it; None when no run of the game plays it."""
    if not game.mirrors:
        return None
    group = jnp.asarray(game.arm.mirror_signs(), jnp.float32)
    drawn = group[jax.random.randint(key, (n,), 0, group.shape[0])]
    return jnp.where(condition.other_play, drawn, jnp.ones_like(drawn))


def observe(
    game: Game,
    episodes: Episodes,
    key: jax.Array,
    kind: str,
    energy_unit: jax.Array | float | None = None,
) -> jax.Array:
    """What an observer of one kind reads, (B, D).

    'trajectory': joint positions with N(0, sigma_p) noise and, for ``view =
    "positions_rotations"``, rotations with N(0, sigma_r) noise, flattened over (T, J, C); for
    ``"mirror_invariant"``, the `mirror_invariant_view` of those noisy positions and rotations.
    'energy': Phi / ``energy_unit`` (a pair's `Condition.energy_unit`; default the game's own),
    shape (B, 1).
    """
    c = game.config
    if kind == "energy":
        unit = game.energy_unit if energy_unit is None else energy_unit
        return (episodes.energy / unit)[:, None]
    traj = episodes.trajectory
    kp, kr = jax.random.split(key)
    pos = traj.joint_pos + c.sigma_pos * jax.random.normal(kp, traj.joint_pos.shape)
    if c.view == "positions":
        return pos.reshape(pos.shape[0], -1)
    rot = traj.joint_rot + c.sigma_rot * jax.random.normal(kr, traj.joint_rot.shape)
    if c.view == "mirror_invariant":
        axis = jnp.asarray(vertical_axis(game.arm), pos.dtype)
        view = mirror_invariant_view(pos, rot, axis)
        return view.reshape(view.shape[0], -1)
    view = jnp.concatenate([pos, rot], axis=-1)
    return view.reshape(view.shape[0], -1)


def receiver_view(
    game: Game,
    episodes: Episodes,
    key: jax.Array,
    energy_input: jax.Array,
    energy_unit: jax.Array | float | None = None,
) -> jax.Array:
    """What a receiver reads, (B, D = game.receiver_size): its trajectory view, or Phi /
    ``energy_unit`` (the pair's; default the game's own) zero-padded to D when ``energy_input``."""
    phi = observe(game, episodes, key, "energy", energy_unit)
    if game.receiver_size == 1:
        return phi
    view = observe(game, episodes, key, "trajectory")
    padded = jnp.pad(phi, ((0, 0), (0, game.receiver_size - 1)))
    return jnp.where(energy_input, padded, view)
