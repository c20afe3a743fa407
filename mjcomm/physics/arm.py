"""The physics: an MJCF arm on MuJoCo MJX, torque rollouts and trajectories (their energy is
`mjcomm.physics.energy`'s).

This module knows nothing of games, agents or training. It loads an arm, checks that reverse-mode
gradients can flow through `mjx.step` (no active constraints), and rolls out a torque controller
for ``horizon`` policy steps, each held for ``substeps`` physics steps, with `jax.lax.scan`.
Everything here is jit-, vmap- and grad-able.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjcomm.physics.linalg import with_linalg

with contextlib.redirect_stdout(io.StringIO()):
    # mujoco-mjx prints a notice when the optional Warp backend is absent; mjcomm uses impl='jax'.
    from mujoco import mjx


class ArmError(ValueError):
    """An MJCF arm that mjcomm cannot use; the message names the problem and the fix."""


@dataclasses.dataclass(frozen=True, eq=False)
class Arm:
    """An articulated arm: the C model, its MJX copy and static facts about it.

    Attributes:
        path: where the MJCF came from.
        mj_model: the C `mujoco.MjModel` (reference simulation, rendering).
        model: the `mjx.Model` (impl='jax') used in rollouts.
        joint_body_ids: (J,) ids of the bodies that carry joints; a receiver sees these "joints".
        ctrl_low, ctrl_high: (nu,) actuator control range (N m for the bundled arm's motors).
        timestep: physics step in seconds.
    """

    path: str
    mj_model: mujoco.MjModel
    model: mjx.Model
    joint_body_ids: np.ndarray
    ctrl_low: np.ndarray
    ctrl_high: np.ndarray
    timestep: float
    _cache: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    @property
    def n_joints(self) -> int:
        """J: number of articulated bodies (a receiver sees position and rotation of each)."""
        return int(self.joint_body_ids.shape[0])

    @property
    def nu(self) -> int:
        """Number of actuators (size of a torque command)."""
        return int(self.mj_model.nu)

    @property
    def dof_inertia(self) -> np.ndarray:
        """(nv,) I_i, kg m^2: the moment of inertia about each degree of freedom of everything
        it moves, at the rest pose, armature included (MuJoCo's ``dof_M0``, the diagonal of the
        joint-space mass matrix at qpos0)."""
        return np.asarray(self.mj_model.dof_M0, dtype=np.float64)

    @property
    def nq(self) -> int:
        return int(self.mj_model.nq)

    @property
    def nv(self) -> int:
        return int(self.mj_model.nv)

    def actuator_moment(self) -> np.ndarray:
        """(nu, nv) the generalized force each unit of actuator force exerts (gear on the
        actuator's degree of freedom), for arms whose actuators drive hinge or slide joints.

        Raises:
            ArmError: an actuator with another transmission (tendon, site, ball joint).
        """
        m = self.mj_model
        moment = np.zeros((m.nu, m.nv))
        for a in range(m.nu):
            joint = int(m.actuator_trnid[a, 0])
            ok = int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT) and int(
                m.jnt_type[joint]
            ) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
            if not ok:
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
                raise ArmError(
                    f"actuator {name!r} does not drive a hinge or slide joint, so "
                    "action_noise='disturbance' cannot apply its noise as a joint force; use "
                    "action_noise='command'"
                )
            moment[a, m.jnt_dofadr[joint]] = m.actuator_gear[a, 0]
        return moment

    def mirror_signs(self) -> np.ndarray:
        """(4, nv) the arm's mirror symmetries in joint coordinates: for the identity, the
        reflections x -> -x and y -> -y, and the half turn about the vertical axis, the sign
        each hinge's angle (and torque, and velocity) takes under the map.

        A reflection M = diag(m) maps a rotation about the body axis e_k by theta to one about
        e_k by m_k det(M) theta, so a hinge about x keeps its sign under x -> -x and the y and
        z hinges flip. These are exact symmetries of the dynamics (gravity is along -z) for
        arms built on the vertical axis: hinge joints about body x, y or z, every body, its
        centre of mass and every geom on the axis (x = y = 0) with axis-aligned frames, and
        symmetric actuator ranges (``tests/test_arm.py`` checks the mirrored rollouts against C
        MuJoCo).

        Raises:
            ArmError: an arm for which the maps are not symmetries (it names what breaks them).
        """
        m = self.mj_model

        def fail(what: str):
            raise ArmError(
                f"{what}, so the arm's mirror images are not symmetries; use other_play='none'"
            )

        for j in range(m.njnt):
            if int(m.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE):
                fail(f"joint {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)!r} is not a hinge")
            axis = np.abs(m.jnt_axis[j])
            if np.sort(axis).tolist() != [0.0, 0.0, 1.0] or np.any(
                np.abs(m.jnt_pos[j][:2]) > 1e-12
            ):
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
                fail(f"joint {name!r} has axis {m.jnt_axis[j].tolist()} at {m.jnt_pos[j].tolist()}")

        def mat(quat) -> np.ndarray:
            out = np.zeros(9)
            mujoco.mju_quat2Mat(out, np.asarray(quat, np.float64))
            return out.reshape(3, 3)

        def axis_aligned(rot: np.ndarray) -> bool:  # a signed permutation that keeps z vertical
            return bool(np.allclose(np.abs(rot).round(), np.abs(rot), atol=1e-9)) and bool(
                np.isclose(abs(rot[2, 2]), 1.0)
            )

        for b in range(1, m.nbody):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)
            rot = mat(m.body_iquat[b])
            inertia = rot @ np.diag(m.body_inertia[b]) @ rot.T  # in the body's frame
            off = np.abs(inertia - np.diag(np.diag(inertia))).max()
            on_axis = np.abs(np.concatenate([m.body_pos[b][:2], m.body_ipos[b][:2]])).max()
            if on_axis > 1e-9 or not axis_aligned(mat(m.body_quat[b])) or off > 1e-9:
                fail(f"body {name!r} or its centre of mass is off the vertical axis or turned")
        for g in range(m.ngeom):
            if int(m.geom_bodyid[g]) == 0:
                continue
            if np.abs(m.geom_pos[g][:2]).max() > 1e-9 or not axis_aligned(mat(m.geom_quat[g])):
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
                fail(f"geom {name!r} is off the vertical axis or turned")
        if not np.allclose(self.ctrl_low, -np.asarray(self.ctrl_high)):
            fail("its actuator ranges are not symmetric about zero")
        reflections = np.array([[1, 1, 1], [-1, 1, 1], [1, -1, 1], [-1, -1, 1]], np.float64)
        signs = np.ones((4, m.nv))
        for j in range(m.njnt):
            k = int(np.argmax(np.abs(m.jnt_axis[j])))
            signs[:, m.jnt_dofadr[j]] = reflections[:, k] * np.prod(reflections, axis=1)
        return signs

    def start_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The pose an episode starts from and the actuator forces that hold it still.

        Args:
            name: 'rest' (qpos0: the arm hanging at its equilibrium of zero torque) or the name
                of a keyframe of the arm's MJCF (``<key name=... qpos=...>``).

        Returns:
            qpos (nq,) and hold (nu,), N m: the actuator forces that balance gravity at that
            pose at rest (qfrc_bias = moment^T hold, solved in C MuJoCo), zero for 'rest'.

        Raises:
            ArmError: an unknown keyframe, a pose the actuators cannot hold (a degree of freedom
                without a motor) or one whose holding force leaves an actuator's ctrlrange.
        """
        key = ("start_pose", name)
        if key in self._cache:
            return self._cache[key]
        m = self.mj_model
        if name == "rest":  # no hold: any actuator transmission will do
            self._cache[key] = (np.array(m.qpos0), np.zeros(m.nu))
            return self._cache[key]
        keys = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_KEY, k) for k in range(m.nkey)]
        if name not in keys:
            raise ArmError(
                f"start_pose={name!r}: the arm {self.path!r} has no such keyframe; use "
                f"'rest' or one of {keys}"
            )
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, keys.index(name))
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        moment = self.actuator_moment()
        hold, *_ = np.linalg.lstsq(moment.T, d.qfrc_bias, rcond=None)
        if np.abs(moment.T @ hold - d.qfrc_bias).max() > 1e-9:
            raise ArmError(
                f"start_pose={name!r}: gravity pulls a degree of freedom that no motor drives, "
                "so the motors cannot hold the pose; use a pose the actuators can hold"
            )
        elif np.any(hold <= self.ctrl_low) or np.any(hold >= self.ctrl_high):
            raise ArmError(
                f"start_pose={name!r}: holding it takes {np.round(hold, 3).tolist()} N m, "
                "outside the actuators' ctrlrange; use a lower pose"
            )
        self._cache[key] = (d.qpos.copy(), hold)
        return self._cache[key]

    def init_data(self) -> mjx.Data:
        """The reference pose (qpos0, at rest) as MJX data with kinematics computed."""
        return mjx.kinematics(self.model, mjx.make_data(self.model))

    def rest_data(self) -> mjx.Data:
        """`init_data` as concrete arrays, computed once per arm and float width (even inside
        traced code)."""
        key = ("rest_data", jax.config.jax_enable_x64)
        if key not in self._cache:
            # one compiled call (op by op it takes seconds), concrete even inside a trace
            compiled = jax.jit(self.init_data).lower().compile()
            with jax.ensure_compile_time_eval():
                self._cache[key] = compiled()
        return self._cache[key]


class Trajectory(NamedTuple):
    """A rollout of ``horizon`` (T) policy steps of ``substeps`` (k) physics steps each.

    The per-policy-step fields hold the state after that step (s_1 ... s_T).

    Attributes:
        joint_pos: (T, J, 3) world position of each articulated body's frame, metres.
        joint_rot: (T, J, 3) world orientation of each articulated body as a rotation vector
            (axis times angle, radians, angle in [0, pi]).
        qpos: (T, nq) generalized positions.
        qvel: (T, nv) generalized velocities.
        ctrl: (T, nu) the command held during each policy step.
        actuator_force: (T, k, nu) the force (torque, N m) the simulator applied at each physics
            step; the energy is computed from this, not from the controller's output.
        actuator_velocity: (T, k, nu) actuator velocity (rad/s) at each physics step.
        substep_qpos: (T, k, nq) qpos after every physics step (for rendering at physics rate).
    """

    joint_pos: jax.Array
    joint_rot: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    ctrl: jax.Array
    actuator_force: jax.Array
    actuator_velocity: jax.Array
    substep_qpos: jax.Array


def bundled_file(package: str, folder: str, filename: str) -> Path:
    """A data file installed as ``mjcomm.<package>``, or found in the source tree's ``folder``
    when mjcomm runs from a checkout on PYTHONPATH without being installed."""
    try:
        return Path(str(resources.files(f"mjcomm.{package}").joinpath(filename)))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / folder / filename


def bundled_arm_path(name: str = "arm4") -> Path:
    """Path of an MJCF model shipped with mjcomm (``assets/NAME.xml``)."""
    return bundled_file("assets", "assets", f"{name}.xml")


def resolve_arm_path(arm: str) -> Path:
    """A bundled arm's name (e.g. ``arm4``) or a path to an MJCF file."""
    if "/" not in arm and not arm.endswith(".xml"):
        path = bundled_arm_path(arm)
        if not path.exists():
            raise ArmError(f"no bundled arm named {arm!r}: use 'arm4' or a path to an MJCF file")
        return path
    return Path(arm)


def check_model(m: mujoco.MjModel, where: str = "the arm") -> None:
    """Raises ArmError if the model has no actuators or has constraints that break gradients."""
    if m.nu == 0:
        raise ArmError(f"{where} has no actuators: add a <motor> per joint degree of freedom")
    contacts_off = bool(m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT)
    colliding = np.flatnonzero((m.geom_contype != 0) | (m.geom_conaffinity != 0))
    if not contacts_off and (colliding.size or m.npair):
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or str(i) for i in colliding]
        raise ArmError(
            f"{where} can make contacts (geoms {names[:4]}): contacts break gradients through "
            'mjx.step; add <flag contact="disable"/> to <option> or set contype=conaffinity=0'
        )
    limited = np.flatnonzero(m.jnt_limited)
    if limited.size:
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in limited]
        raise ArmError(
            f"{where} has joint limits on {names[:4]}: limits are constraints that break "
            "gradients; remove range/limited from these joints"
        )
    if m.neq:
        raise ArmError(f"{where} has {m.neq} equality constraint(s): remove them")
    if m.ntendon and np.any(m.tendon_limited):
        raise ArmError(f"{where} has tendon limits: remove them")
    if np.any(m.dof_frictionloss > 0):
        raise ArmError(f"{where} has joint frictionloss (a constraint): set frictionloss=0")
    if not np.all(m.actuator_ctrllimited):
        bad = np.flatnonzero(m.actuator_ctrllimited == 0)
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in bad]
        raise ArmError(
            f"{where} has actuators without ctrlrange ({names[:4]}): the policy bounds its "
            'torques to ctrlrange, so give every actuator ctrlrange="lo hi"'
        )


def load_arm(arm: str | Path = "arm4") -> Arm:
    """Loads an MJCF arm (a bundled name or a path), checks it and puts it on MJX (impl='jax').

    Args:
        arm: ``"arm4"`` (bundled) or a path to an MJCF file.

    Returns:
        An `Arm`.

    Raises:
        ArmError: missing or malformed file, no actuators, or constraints that break gradients.
    """
    path = resolve_arm_path(str(arm))
    if not path.is_file():
        raise ArmError(f"MJCF file not found: {str(path)!r}; pass 'arm4' or an existing .xml path")
    try:
        mj_model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else "parse error"
        raise ArmError(f"malformed MJCF {str(path)!r}: {first}") from None
    check_model(mj_model, where=f"MJCF {str(path)!r}")
    joint_bodies = sorted({int(b) for b in mj_model.jnt_bodyid})
    model = mjx.put_model(mj_model, impl="jax")
    return Arm(
        path=str(path),
        mj_model=mj_model,
        model=model,
        joint_body_ids=np.asarray(joint_bodies, dtype=np.int32),
        ctrl_low=np.asarray(mj_model.actuator_ctrlrange[:, 0], dtype=np.float64),
        ctrl_high=np.asarray(mj_model.actuator_ctrlrange[:, 1], dtype=np.float64),
        timestep=float(mj_model.opt.timestep),
    )


def quat_to_rotvec(quat: jax.Array) -> jax.Array:
    """Unit quaternions (..., 4) in MuJoCo's (w, x, y, z) order to rotation vectors (..., 3).

    Smooth at the identity (where the naive formula divides by zero), angle in [0, pi].
    """
    sign = jnp.where(quat[..., :1] < 0, -1.0, 1.0)
    q = quat * sign
    w, v = q[..., 0], q[..., 1:]
    s2 = jnp.sum(v * v, axis=-1)
    small = s2 < 1e-12
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    scale = jnp.where(small, 2.0 / jnp.maximum(w, 1e-12), 2.0 * jnp.arctan2(s, w) / s)
    return v * scale[..., None]


Controller = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
"""controller(t, qpos, qvel) -> ctrl: t is the policy step index (int32 scalar), qpos (nq,),
qvel (nv,), ctrl (nu,). Noise, intents and parameters live in the closure."""


def physics_step_fn(arm: Arm, d0: mjx.Data) -> Callable:
    """One `mjx.step` of ``arm`` from ``d0`` with its state and command replaced, as the
    function ``(qpos (nq,), qvel (nv,), ctrl (nu,), qfrc (nv,)) -> (qpos, qvel,
    actuator_force (nu,), actuator_velocity (nu,))`` of one example (rad, rad/s, N m); ``qfrc``
    is an applied generalized force (a disturbance that no actuator exerts, N m)."""

    def physics(qpos, qvel, ctrl, qfrc):
        d = mjx.step(arm.model, d0.replace(qpos=qpos, qvel=qvel, ctrl=ctrl, qfrc_applied=qfrc))
        impl = getattr(d, "_impl", d)  # actuator_velocity moved behind Data._impl in mjx 3.x
        return d.qpos, d.qvel, d.actuator_force, impl.actuator_velocity

    return physics


def rollout_step_fn(arm: Arm, d0: mjx.Data, remat: bool = True, linalg: str = "xla") -> Callable:
    """`physics_step_fn` as `rollout` runs it: through ``linalg``
    (`mjcomm.physics.linalg.with_linalg`) and, with ``remat``, rematerialised in reverse mode
    (`jax.checkpoint`; ``fused_batch_last`` always recomputes the step, so it needs none). ``d0``
    must be concrete for ``fused_batch_last``."""
    physics = with_linalg(physics_step_fn(arm, d0), linalg)
    if linalg == "fused_batch_last":  # it recomputes in reverse mode anyway
        return physics
    physics = jax.jit(physics)  # traced once per process for every program that calls it
    return jax.checkpoint(physics) if remat else physics


class PolicyStep(NamedTuple):
    """One policy step's outcome (no batch axis): the state after it and what happened during it.

    Attributes:
        qpos: (nq,) and qvel: (nv,) the state after the step.
        joint_pos: (J, 3) and joint_rot: (J, 3) world poses after the step (see `Trajectory`).
        actuator_force: (k, nu) and actuator_velocity: (k, nu) at each physics step.
        substep_qpos: (k, nq) qpos after each physics step.
        data: the `mjx.Data` of the kinematics of the new state (qpos, qvel, xpos, xquat, ...),
            the one the poses are read from (`mjcomm.game.envs` carries it in its state).
    """

    qpos: jax.Array
    qvel: jax.Array
    joint_pos: jax.Array
    joint_rot: jax.Array
    actuator_force: jax.Array
    actuator_velocity: jax.Array
    substep_qpos: jax.Array
    data: mjx.Data


def policy_step_fn(arm: Arm, physics: Callable, d0: mjx.Data, substeps: int) -> Callable:
    """One policy step: ``ctrl`` held for ``substeps`` calls of ``physics`` (a
    `rollout_step_fn`), as ``(qpos, qvel, ctrl (nu,), qfrc (nv,)) -> PolicyStep``. `rollout` and
    `mjcomm.game.envs` both step through this, so an environment episode is a rollout."""
    m = arm.model
    body_ids = jnp.asarray(arm.joint_body_ids)

    def physics_step(carry, _):
        qpos, qvel, ctrl, qfrc = carry
        qpos, qvel, force, velocity = physics(qpos, qvel, ctrl, qfrc)
        return (qpos, qvel, ctrl, qfrc), (force, velocity, qpos)

    def step(qpos, qvel, ctrl, qfrc):
        (qpos, qvel, _, _), (force, velocity, sub_qpos) = jax.lax.scan(
            physics_step, (qpos, qvel, ctrl, qfrc), None, length=substeps
        )
        # world poses of the new state (mjx.step leaves xpos/xquat at the pre-step pose)
        d = mjx.kinematics(m, d0.replace(qpos=qpos, qvel=qvel))
        return PolicyStep(
            qpos,
            qvel,
            d.xpos[body_ids],
            quat_to_rotvec(d.xquat[body_ids]),
            force,
            velocity,
            sub_qpos,
            d,
        )

    return step


def rollout_physics(
    arm: Arm, data0: mjx.Data | None = None, remat: bool = True, linalg: str = "xla"
) -> tuple[mjx.Data, Callable]:
    """The start state and physics step function `rollout` uses: for ``data0``, or for the
    rest pose (None) one step function per arm and settings, cached on the arm."""
    if data0 is not None:
        return data0, rollout_step_fn(arm, data0, remat, linalg)
    # the rest pose as constants and one step function per arm, so every program of a process
    # traces the same step: JAX caches the jitted step's tracing and transformations, and
    # fused_batch_last's traced jaxpr (its step must close over no tracer) serves them all
    d0 = arm.rest_data()
    key = ("rest_step_fn", remat, linalg, jax.config.jax_enable_x64)
    if key not in arm._cache:
        arm._cache[key] = rollout_step_fn(arm, d0, remat, linalg)
    return d0, arm._cache[key]


def rollout(
    arm: Arm,
    controller: Controller,
    horizon: int,
    substeps: int,
    data0: mjx.Data | None = None,
    remat: bool = True,
    linalg: str = "xla",
    disturbance: jax.Array | None = None,
    start: tuple[jax.Array, jax.Array] | None = None,
) -> Trajectory:
    """Rolls out a closed-loop torque controller from the rest pose (or ``data0``).

    At each of ``horizon`` policy steps the controller reads the current qpos, qvel and returns a
    command that is held for ``substeps`` calls of `mjx.step`.

    The scans carry only (qpos, qvel): with no constraints, `mjx.step` of a time-invariant arm
    depends on nothing else, so every step rebuilds its `mjx.Data` from ``data0``. With
    ``remat`` each physics step is rematerialised (`jax.checkpoint`): reverse mode stores 2 nv
    numbers per step instead of every intermediate of `mjx.step`, and recomputes the step's
    forward pass in the backward pass. The values are the same either way. ``linalg``
    ``"unrolled"`` writes out the step's Cholesky factorisations and triangular solves, and
    ``"fused"`` also its matrix products, gathers and scatters (`mjcomm.physics.linalg`), and
    ``"fused_batch_last"`` evaluates that, once vmapped, with the batch as the last axis of
    every intermediate (`mjcomm.physics.batchlast`; reverse mode then always recomputes the step, so
    ``remat`` changes nothing); the values are the same up to float rounding.

    Args:
        arm: the arm.
        controller: ``controller(t, qpos, qvel) -> ctrl`` (see `Controller`).
        horizon: T, number of policy steps (static).
        substeps: k, physics steps per policy step (static).
        data0: starting state; the rest pose when None.
        remat: rematerialise every physics step in reverse mode.
        linalg: one of `mjcomm.physics.linalg.LINALG_KINDS` (see `mjcomm.physics.linalg`).
        disturbance: (T, nv) generalized forces (N m) applied to the joints during each policy
            step, beside the actuators (``qfrc_applied``); the actuators' forces, and so the
            energy, do not include them. None: no disturbance.
        start: the initial (qpos (nq,), qvel (nv,)); None: ``data0``'s. Under `jax.vmap`,
            passing the start state as a batched argument (though every episode shares it)
            lets the scans be batched in one pass instead of two, which halves their tracing.

    Returns:
        A `Trajectory` for one episode (no batch axis; vmap for a batch).
    """
    m = arm.model
    d0, physics = rollout_physics(arm, data0, remat, linalg)
    if disturbance is None:
        disturbance = jnp.zeros((horizon, m.nv), d0.qpos.dtype)
    step = policy_step_fn(arm, physics, d0, substeps)

    def policy_step(carry, t):
        qpos, qvel = carry
        ctrl = controller(t, qpos, qvel)
        out = step(qpos, qvel, ctrl, disturbance[t])
        return (out.qpos, out.qvel), (
            out.joint_pos,
            out.joint_rot,
            out.qpos,
            out.qvel,
            ctrl,
            out.actuator_force,
            out.actuator_velocity,
            out.substep_qpos,
        )

    carry = (d0.qpos, d0.qvel) if start is None else start
    _, outs = jax.lax.scan(policy_step, carry, jnp.arange(horizon, dtype=jnp.int32))
    return Trajectory(*outs)


def rollout_torques(
    arm: Arm,
    torques: jax.Array,
    substeps: int,
    data0: mjx.Data | None = None,
    linalg: str = "xla",
) -> Trajectory:
    """Rolls out an open-loop torque sequence ``torques`` (T, nu), each held for ``substeps``."""
    torques = jnp.asarray(torques)
    return rollout(
        arm, lambda t, qpos, qvel: torques[t], torques.shape[0], substeps, data0, linalg=linalg
    )
