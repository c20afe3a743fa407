"""The plain vmapped reference that `mjcomm bench` measures mjcomm's training step against:
stock `mjx.step` on a whole `mjx.Data`, `jax.grad` of the same loss and Adam, none of
mjcomm's rewrites (`mjcomm.cli.perf`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


def plain_rollout(arm, controller, horizon: int, substeps: int, disturbance=None):
    """The reference rollout: stock `mjx.step` on a whole `mjx.Data` carried through two
    `jax.lax.scan` loops, as a user of MJX would write it, with none of mjcomm's rewrites (no
    linalg transform, no rematerialisation, no (qpos, qvel)-only carry).

    Args:
        arm: a `mjcomm.physics.arm.Arm`.
        controller: ``controller(t, qpos, qvel) -> ctrl`` (`mjcomm.physics.arm.Controller`).
        horizon: T policy steps; substeps: k physics steps each command is held for.
        disturbance: (T, nv) joint forces (N m) applied beside the motors during each policy
            step (``qfrc_applied``), or None.

    Returns:
        The `mjcomm.physics.arm.Trajectory` of one episode (no batch axis), every field filled as
        `mjcomm.physics.arm.rollout` fills it.
    """
    from mujoco import mjx

    from mjcomm.physics.arm import Trajectory, quat_to_rotvec

    m = arm.model
    body_ids = jnp.asarray(arm.joint_body_ids)

    push = jnp.zeros((horizon, arm.nv)) if disturbance is None else disturbance

    def policy_step(d, t):
        ctrl = controller(t, d.qpos, d.qvel)

        def physics_step(d, _):
            d = mjx.step(m, d.replace(ctrl=ctrl, qfrc_applied=push[t]))
            impl = getattr(d, "_impl", d)  # actuator_velocity sits behind Data._impl in mjx 3.x
            return d, (d.actuator_force, impl.actuator_velocity, d.qpos)

        d, (force, velocity, sub_qpos) = jax.lax.scan(physics_step, d, None, length=substeps)
        pose = mjx.kinematics(m, d)  # mjx.step leaves xpos/xquat at the pose before the step
        rot = quat_to_rotvec(pose.xquat[body_ids])
        return d, (pose.xpos[body_ids], rot, d.qpos, d.qvel, ctrl, force, velocity, sub_qpos)

    _, outs = jax.lax.scan(policy_step, arm.init_data(), jnp.arange(horizon, dtype=jnp.int32))
    return Trajectory(*outs)


def plain_episodes(game, sender, intents: jax.Array, key: jax.Array):
    """`mjcomm.game.rules.generate` with `plain_rollout` in place of mjcomm's rollout: the same
    sender, noise and energy, (B,) episodes."""
    from mjcomm.game import rules as G
    from mjcomm.physics.energy import energy

    c, arm = game.config, game.arm
    noise = G.action_noise(game, key, intents.shape[0])

    def one(intent, command_noise, push):
        controller = G.sender_controller(game, sender, intent, command_noise)
        traj = plain_rollout(arm, controller, c.horizon, c.substeps, push)
        return traj, energy(traj, arm.timestep, c.energy_kind, arm.dof_inertia)

    traj, phi = jax.vmap(one)(intents, noise.command, noise.disturbance)
    return G.Episodes(intents, traj, phi)


def plain_pair_loss(game, params, key: jax.Array) -> jax.Array:
    """The protocol loss of `mjcomm.game.loss.pair_loss` (mean cross-entropy + lambda * mean(Phi) /
    Phi_unit on a fresh batch of the game's own intents), written on `plain_episodes`; a
    scalar. Equal to ``pair_loss(game, params, game.condition(), key)`` for a game without
    the frequency curriculum."""
    from mjcomm.core.intents import sample_intents
    from mjcomm.game import agents
    from mjcomm.game import loss as GL
    from mjcomm.game import rules as G

    cond = game.condition()
    ki, ka, ko = jax.random.split(key, 3)
    intents = sample_intents(ki, cond.probs, game.config.batch_size)
    episodes = plain_episodes(game, params.sender, intents, ka)
    obs = G.receiver_view(game, episodes, ko, cond.energy_input, cond.energy_unit)
    logits = GL.mask_logits(agents.receiver_logits(params.receiver, obs), cond.n_intents)
    phi = jnp.mean(episodes.energy) / cond.energy_unit
    return jnp.mean(GL.cross_entropy(logits, intents)) + cond.energy_weight * phi


def plain_train_step(game) -> tuple[Callable, Any]:
    """The reference training iteration, jitted, and its optimizer.

    ``step((params, opt_state, keys)) -> ((params, opt_state, keys), loss (P,))`` for P pairs
    (every leaf with a leading (P,) axis): `jax.value_and_grad` of `plain_pair_loss` and one
    Adam update per pair, vmapped over the pairs."""
    import optax

    optimizer = optax.adam(game.config.learning_rate)

    def one(params, opt_state, key):
        key, sub = jax.random.split(key)
        loss, grads = jax.value_and_grad(lambda p: plain_pair_loss(game, p, sub))(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state, key), loss

    step = jax.vmap(one)
    return jax.jit(lambda state: step(*state)), optimizer
