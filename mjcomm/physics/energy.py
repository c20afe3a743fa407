"""The energy Phi of a rollout, in the kinds mjcomm knows, and each kind's natural unit.

Computed from what the simulator did (its actuator forces and joint velocities), never from the
controller's output; jit-, vmap- and grad-able like `mjcomm.physics.arm`'s rollouts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from mjcomm.physics.arm import Arm, Trajectory

ENERGY_KINDS = ("torque_sq", "work", "kinematic")
"""Energy measures: ``torque_sq`` is sum_t sum_a tau_a^2 dt in N^2 m^2 s; ``work`` is the
mechanical work sum_t sum_a |tau_a * omega_a| dt in joules (N m); ``kinematic`` is the paper's
eq. 2, sum_t sum_i (I_i (omega_t,i - omega_t-1,i))^2 over the T policy steps (omega_0 = 0:
episodes start at rest), with I_i = `Arm.dof_inertia`, in (N m s)^2: the squared angular
impulse that changes each joint's velocity, so it charges every change of motion an observer
sees, whatever moved the arm."""


def energy(
    traj: Trajectory,
    timestep: float,
    kind: str = "torque_sq",
    inertia: np.ndarray | None = None,
    negative_cost: float = 1.0,
) -> jax.Array:
    """The energy Phi(tau) of a trajectory that started at rest (see `ENERGY_KINDS`).

    Args:
        traj: a trajectory; extra leading (batch) axes are kept.
        timestep: physics step in seconds.
        kind: ``torque_sq`` (sum tau^2 dt, N^2 m^2 s, from the simulator's actuator forces),
            ``work`` (sum |tau * omega| dt, J) or ``kinematic`` (sum (I d omega)^2, (N m s)^2,
            from the joint velocities after each policy step).
        inertia: (nv,) `Arm.dof_inertia`; needed for ``kinematic`` only.
        negative_cost: ``torque_sq`` only: a negative actuator force costs this many times a
            positive one (1: the even energy).

    Returns:
        Array of shape traj's leading axes (a scalar for one episode).
    """
    if kind == "kinematic":
        if inertia is None:
            raise ValueError("kinematic energy needs the arm's dof_inertia")
        before = jnp.concatenate(
            [jnp.zeros_like(traj.qvel[..., :1, :]), traj.qvel[..., :-1, :]], axis=-2
        )
        return jnp.sum(kinematic_step_energy(before, traj.qvel, inertia), axis=-1)
    return step_energy(traj.actuator_force, traj.actuator_velocity, timestep, kind, negative_cost)


def kinematic_step_energy(
    qvel_before: jax.Array, qvel_after: jax.Array, inertia: np.ndarray
) -> jax.Array:
    """sum_i (I_i (omega_after,i - omega_before,i))^2 of one policy step, (N m s)^2; the inputs
    (..., nv), the result their leading axes."""
    return jnp.sum((jnp.asarray(inertia) * (qvel_after - qvel_before)) ** 2, axis=-1)


def step_energy(
    actuator_force: jax.Array,
    actuator_velocity: jax.Array,
    timestep: float,
    kind: str,
    negative_cost: float = 1.0,
) -> jax.Array:
    """Phi of the physics steps in ``actuator_force`` and ``actuator_velocity`` (..., T, k, nu),
    summed over the last three axes (see `energy`; ``torque_sq`` and ``work`` only;
    ``negative_cost`` as there)."""
    if kind == "torque_sq":
        per_step = actuator_force**2
        if negative_cost != 1.0:
            per_step = jnp.where(actuator_force < 0, negative_cost * per_step, per_step)
    elif kind == "work":
        per_step = jnp.abs(actuator_force * actuator_velocity)
    else:
        raise ValueError(f"energy kind {kind!r} is not a sum over physics steps: use `energy`")
    return jnp.sum(per_step, axis=(-3, -2, -1)) * timestep


def energy_scale(arm: Arm, horizon: int, substeps: int, kind: str = "torque_sq") -> float:
    """A natural unit of energy for the arm: full torque on every actuator for the whole episode.

    For ``work`` the unit is full torque at 1 rad/s; for ``kinematic``, the angular impulse of
    full torque held for one policy step on every degree of freedom, squared, summed over the
    T steps. Receivers read Phi divided by this and the energy penalty weighs Phi divided by
    this, so lambda is dimensionless across arms.
    """
    tau_max = np.maximum(np.abs(arm.ctrl_low), np.abs(arm.ctrl_high))
    duration = horizon * substeps * arm.timestep
    if kind == "torque_sq":
        return float(np.sum(tau_max**2) * duration)
    if kind == "work":
        return float(np.sum(tau_max) * duration)
    if kind == "kinematic":
        impulse = np.abs(arm.actuator_moment()).T @ tau_max * substeps * arm.timestep  # (nv,)
        return float(horizon * np.sum(impulse**2))
    raise ValueError(f"unknown energy kind {kind!r}: use one of {ENERGY_KINDS}")
