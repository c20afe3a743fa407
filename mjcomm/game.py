"""The embodied referential game for one sender-receiver pair.

intents -> sender rollouts on the arm (torques, through MJX) -> trajectory and energy ->
noisy view (or energy alone) -> receiver -> loss = cross-entropy + lambda * Phi / Phi_unit.

Senders learn by backpropagating the loss through the receiver and through the physics
(SVG(inf)). Nothing here knows about populations, files or the CLI; a population vmaps these
functions over its leading pair axis.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjcomm import agents
from mjcomm.arm import Arm, Trajectory, energy, energy_scale, rollout
from mjcomm.config import Config
from mjcomm.intents import intent_probs, sample_intents


@dataclasses.dataclass(frozen=True, eq=False)
class Game:
    """Static description of a game: the arm and everything derived from the config.

    Attributes:
        arm: the arm.
        config: the run configuration.
        probs: (N,) intent probabilities.
        energy_unit: Phi_unit (see `mjcomm.arm.energy_scale`), in the units of Phi.
    """

    arm: Arm
    config: Config
    probs: np.ndarray
    energy_unit: float

    @property
    def n_intents(self) -> int:
        return self.config.n_intents

    def observation_size(self, kind: str) -> int:
        """Size of a receiver's input: T*J*6 for 'trajectory', 1 for 'energy'."""
        if kind == "trajectory":
            return self.config.horizon * self.arm.n_joints * 6
        return 1


def make_game(arm: Arm, config: Config) -> Game:
    probs = intent_probs(config.n_intents, config.distribution, config.zipf_exponent)
    unit = energy_scale(arm, config.horizon, config.substeps, config.energy_kind)
    return Game(arm=arm, config=config, probs=probs, energy_unit=unit)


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


def init_pair(game: Game, key: jax.Array) -> PairParams:
    c = game.config
    ks, kr = jax.random.split(key)
    arm = game.arm
    sender = agents.sender_init(ks, arm.nq, arm.nv, arm.nu, c.n_intents, c.hidden_size)
    receiver = agents.receiver_init(
        kr, game.observation_size(c.receiver_input), c.n_intents, c.hidden_size
    )
    return PairParams(sender, receiver)


def generate(game: Game, sender: agents.Params, intents: jax.Array, key: jax.Array) -> Episodes:
    """Rolls out ``sender`` once per intent in ``intents`` (B,), with action noise from ``key``."""
    c, arm = game.config, game.arm
    noise = c.sigma_action * jax.random.normal(key, (intents.shape[0], c.horizon, arm.nu))
    low, high = jnp.asarray(arm.ctrl_low), jnp.asarray(arm.ctrl_high)

    def one(intent, eps):
        onehot = jax.nn.one_hot(intent, c.n_intents)

        def controller(t, qpos, qvel):
            progress = t.astype(qpos.dtype) / c.horizon
            return agents.sender_torque(sender, qpos, qvel, progress, onehot, eps[t], low, high)

        traj = rollout(arm, controller, c.horizon, c.substeps)
        return traj, energy(traj, arm.timestep, c.energy_kind)

    traj, phi = jax.vmap(one)(intents, noise)
    return Episodes(intents, traj, phi)


def observe(game: Game, episodes: Episodes, key: jax.Array, kind: str) -> jax.Array:
    """What a receiver or observer reads, (B, D).

    'trajectory': joint positions with N(0, sigma_p) noise and rotations with N(0, sigma_r)
    noise, flattened over (T, J, 6). 'energy': Phi / Phi_unit, shape (B, 1).
    """
    c = game.config
    if kind == "energy":
        return (episodes.energy / game.energy_unit)[:, None]
    traj = episodes.trajectory
    kp, kr = jax.random.split(key)
    pos = traj.joint_pos + c.sigma_pos * jax.random.normal(kp, traj.joint_pos.shape)
    rot = traj.joint_rot + c.sigma_rot * jax.random.normal(kr, traj.joint_rot.shape)
    view = jnp.concatenate([pos, rot], axis=-1)
    return view.reshape(view.shape[0], -1)


def cross_entropy(logits: jax.Array, intents: jax.Array) -> jax.Array:
    """Per-episode cross-entropy (B,), nats."""
    return -jnp.take_along_axis(jax.nn.log_softmax(logits), intents[:, None], axis=-1)[:, 0]


def energy_per_intent(game: Game, episodes: Episodes) -> jax.Array:
    """Mean Phi per intent (N,); NaN for intents absent from the batch."""
    n = game.n_intents
    total = jax.ops.segment_sum(episodes.energy, episodes.intents, num_segments=n)
    count = jax.ops.segment_sum(jnp.ones_like(episodes.energy), episodes.intents, num_segments=n)
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)


def pair_loss(game: Game, params: PairParams, key: jax.Array) -> tuple[jax.Array, dict]:
    """One iteration's loss for one pair on a fresh batch, and its metrics.

    Returns:
        loss: mean cross-entropy + lambda * mean(Phi) / Phi_unit (scalar).
        metrics: accuracy, cross_entropy, energy (mean Phi), energy_per_intent (N,).
    """
    c = game.config
    ki, ka, ko = jax.random.split(key, 3)
    intents = sample_intents(ki, jnp.asarray(game.probs), c.batch_size)
    episodes = generate(game, params.sender, intents, ka)
    logits = agents.receiver_logits(params.receiver, observe(game, episodes, ko, c.receiver_input))
    ce = jnp.mean(cross_entropy(logits, intents))
    loss = ce + c.energy_weight * jnp.mean(episodes.energy) / game.energy_unit
    metrics = {
        "accuracy": jnp.mean(jnp.argmax(logits, axis=-1) == intents),
        "cross_entropy": ce,
        "energy": jnp.mean(episodes.energy),
        "energy_per_intent": energy_per_intent(game, episodes),
    }
    return loss, metrics


def curriculum_loss(game: Game, params: PairParams, key: jax.Array) -> tuple[jax.Array, dict]:
    """Torque curriculum: mean Phi / Phi_unit over uniformly drawn intents (receiver untouched)."""
    c = game.config
    ki, ka = jax.random.split(key)
    uniform = jnp.full((c.n_intents,), 1.0 / c.n_intents)
    intents = sample_intents(ki, uniform, c.batch_size)
    episodes = generate(game, params.sender, intents, ka)
    loss = jnp.mean(episodes.energy) / game.energy_unit
    metrics = {
        "accuracy": jnp.nan,
        "cross_entropy": jnp.nan,
        "energy": jnp.mean(episodes.energy),
        "energy_per_intent": energy_per_intent(game, episodes),
    }
    return loss, metrics


def accuracy_matrix(
    game: Game,
    senders: agents.Params,
    receivers: agents.Params,
    key: jax.Array,
    batch_size: int,
) -> jax.Array:
    """Accuracy (P, P) of sender i decoded by receiver j on fresh intents from the distribution.

    The diagonal is self-play; off-diagonal entries are cross-play. Every sender's episodes
    (with its own action and observation noise) are shown to every receiver.
    """
    c = game.config
    n_pairs = jax.tree_util.tree_leaves(senders)[0].shape[0]
    keys = jax.random.split(key, n_pairs)

    def per_sender(sender, k):
        ki, ka, ko = jax.random.split(k, 3)
        intents = sample_intents(ki, jnp.asarray(game.probs), batch_size)
        episodes = generate(game, sender, intents, ka)
        obs = observe(game, episodes, ko, c.receiver_input)
        logits = jax.vmap(agents.receiver_logits, in_axes=(0, None))(receivers, obs)
        return jnp.mean(jnp.argmax(logits, axis=-1) == intents[None], axis=-1)

    return jax.vmap(per_sender)(senders, keys)
