"""The physics against plain C MuJoCo: trajectories, actuator forces, energy, model checks."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from numpy.testing import assert_allclose

from mjcomm.physics import arm as A
from mjcomm.physics import energy as E

from .conftest import check_jit

T, K = 4, 6


def c_reference(m: mujoco.MjModel, body_ids, torques: np.ndarray, substeps: int, disturbance=None):
    """Plain C MuJoCo rollout of a held torque sequence (float64), with ``disturbance`` (T, nv)
    held in ``qfrc_applied`` if given."""
    d = mujoco.MjData(m)
    out = {"joint_pos": [], "joint_rot": [], "qpos": [], "qvel": [], "force": [], "vel": []}
    for t, tau in enumerate(torques):
        d.ctrl[:] = tau
        if disturbance is not None:
            d.qfrc_applied[:] = disturbance[t]
        for _ in range(substeps):
            mujoco.mj_step(m, d)
            out["force"].append(d.actuator_force.copy())
            out["vel"].append(d.actuator_velocity.copy())
        mujoco.mj_kinematics(m, d)
        out["joint_pos"].append(d.xpos[body_ids].copy())
        rot = []
        for b in body_ids:
            v = np.zeros(3)
            mujoco.mju_quat2Vel(v, d.xquat[b], 1.0)  # rotation vector of the body's orientation
            rot.append(v)
        out["joint_rot"].append(np.array(rot))
        out["qpos"].append(d.qpos.copy())
        out["qvel"].append(d.qvel.copy())
    out = {k: np.array(v) for k, v in out.items()}
    out["force"] = out["force"].reshape(len(torques), substeps, -1)
    out["vel"] = out["vel"].reshape(len(torques), substeps, -1)
    return out


@pytest.fixture(scope="module")
def torques(arm):
    rng = np.random.default_rng(0)
    return rng.uniform(arm.ctrl_low, arm.ctrl_high, size=(T, arm.nu)) * 0.8


@pytest.fixture(scope="module")
def mjx_traj(arm, torques):
    return jax.device_get(check_jit(lambda t: A.rollout_torques(arm, t, K))(jnp.asarray(torques)))


def test_rollout_matches_c_mujoco(arm, torques, mjx_traj):
    ref = c_reference(arm.mj_model, arm.joint_body_ids, torques, K)
    assert_allclose(mjx_traj.qpos, ref["qpos"], atol=2e-4)
    assert_allclose(mjx_traj.qvel, ref["qvel"], atol=2e-3)
    assert_allclose(mjx_traj.joint_pos, ref["joint_pos"], atol=2e-4)
    assert_allclose(mjx_traj.joint_rot, ref["joint_rot"], atol=5e-4)
    assert_allclose(mjx_traj.actuator_force, ref["force"], rtol=1e-6, atol=1e-5)
    assert_allclose(mjx_traj.actuator_velocity, ref["vel"], atol=2e-3)
    assert mjx_traj.substep_qpos.shape == (T, K, arm.nq)
    assert_allclose(mjx_traj.substep_qpos[:, -1], mjx_traj.qpos)
    # the arm really moved: a test on a motionless arm would prove nothing
    assert np.abs(ref["qpos"][-1]).max() > 0.1


def test_disturbed_rollout_matches_c_mujoco_and_leaves_the_actuator_forces_alone(arm, torques):
    """A joint disturbance (qfrc_applied) moves the arm as in C MuJoCo, and the actuators'
    forces, hence the energy, stay the commanded torques."""
    rng = np.random.default_rng(3)
    push = rng.normal(size=(T, arm.nv)) * 2.0
    moment = arm.actuator_moment()
    assert moment.shape == (arm.nu, arm.nv)
    assert_allclose(moment @ moment.T, np.eye(arm.nu))  # arm4: one gear-1 motor per hinge

    def roll(t, p):
        return A.rollout(arm, lambda i, q, v: t[i], T, K, disturbance=p)

    traj = jax.device_get(check_jit(roll)(jnp.asarray(torques), jnp.asarray(push)))
    ref = c_reference(arm.mj_model, arm.joint_body_ids, torques, K, disturbance=push)
    assert_allclose(traj.qpos, ref["qpos"], atol=2e-4)
    assert_allclose(traj.qvel, ref["qvel"], atol=2e-3)
    assert_allclose(traj.actuator_force, np.repeat(torques[:, None], K, 1), rtol=1e-6, atol=1e-5)
    undisturbed = c_reference(arm.mj_model, arm.joint_body_ids, torques, K)
    assert np.abs(ref["qpos"] - undisturbed["qpos"]).max() > 0.05  # the push did move it


def test_energy_from_simulator_forces(arm, torques, mjx_traj):
    ref = c_reference(arm.mj_model, arm.joint_body_ids, torques, K)
    dt = arm.mj_model.opt.timestep
    torque_sq = float(np.sum(ref["force"] ** 2) * dt)
    work = float(np.sum(np.abs(ref["force"] * ref["vel"])) * dt)
    assert_allclose(float(E.energy(mjx_traj, arm.timestep, "torque_sq")), torque_sq, rtol=1e-5)
    assert_allclose(float(E.energy(mjx_traj, arm.timestep, "work")), work, rtol=2e-3)
    assert float(E.energy_scale(arm, T, K)) >= torque_sq


def test_negative_torque_cost_weighs_negative_forces_by_hand(arm, mjx_traj):
    """sum (max(tau, 0)^2 + c min(tau, 0)^2) dt on hand-built forces (T = 1, k = 2, nu = 2),
    and on the MJX rollout the split of the even energy into its two signs."""
    forces = jnp.array([[[1.0, -2.0], [-3.0, 0.5]]])  # (T, k, nu) N m
    hand = A.Trajectory(*[None] * 5, forces, jnp.zeros_like(forces), None)
    even = (1 + 4 + 9 + 0.25) * 0.01
    assert_allclose(float(E.energy(hand, 0.01, "torque_sq")), even, rtol=1e-6)
    assert_allclose(
        float(E.energy(hand, 0.01, "torque_sq", negative_cost=3.0)),
        (1 + 3 * 4 + 3 * 9 + 0.25) * 0.01,
        rtol=1e-6,
    )
    f = np.asarray(mjx_traj.actuator_force)
    neg = float(np.sum(np.minimum(f, 0) ** 2) * arm.timestep)
    pos = float(np.sum(np.maximum(f, 0) ** 2) * arm.timestep)
    assert neg > 0 and pos > 0  # both signs are there
    got = float(E.energy(mjx_traj, arm.timestep, "torque_sq", negative_cost=2.5))
    assert_allclose(got, pos + 2.5 * neg, rtol=1e-5)


def test_kinematic_energy_against_c_mujoco_and_a_closed_form(arm, torques, mjx_traj, tmp_path):
    """The paper's eq. 2, sum_t sum_i (I_i (omega_t,i - omega_t-1,i))^2 from rest: by hand on a
    two-step trajectory; on the MJX rollout, equal to the sum over C MuJoCo's joint velocities
    with C MuJoCo's dof_M0; I_i of a one-hinge pendulum equal to its closed form."""
    hand = A.Trajectory(*[None] * 3, jnp.array([[1.0, 0.0], [1.0, 2.0]]), *[None] * 4)
    # (2 * 1)^2 + 0 in step 1, then 0 + (3 * 2)^2 in step 2
    assert_allclose(float(E.energy(hand, 0.01, "kinematic", np.array([2.0, 3.0]))), 40.0)
    ref = c_reference(arm.mj_model, arm.joint_body_ids, torques, K)
    change = np.diff(np.concatenate([np.zeros((1, arm.nv)), ref["qvel"]]), axis=0)
    expected = float(np.sum((arm.mj_model.dof_M0 * change) ** 2))
    got = float(E.energy(mjx_traj, arm.timestep, "kinematic", arm.dof_inertia))
    assert_allclose(got, expected, rtol=2e-3)
    assert expected > 1.0  # the arm moved: the test compares real motion
    with pytest.raises(ValueError, match="dof_inertia"):
        E.energy(mjx_traj, arm.timestep, "kinematic")
    # a sphere (mass m, radius a) whose centre hangs L below an x hinge with armature r:
    # I = r + 2/5 m a^2 + m L^2 about x; about a z hinge through its centre line, r + 2/5 m a^2
    m, a, L, r = 1.5, 0.05, 0.4, 0.01
    xml = f"""<mujoco><option gravity="0 0 0"/><worldbody><body>
      <joint name="x" type="hinge" axis="1 0 0" armature="{r}"/>
      <joint name="z" type="hinge" axis="0 0 1" armature="{r}"/>
      <geom type="sphere" size="{a}" pos="0 0 -{L}" mass="{m}" contype="0" conaffinity="0"/>
      </body></worldbody><actuator><motor joint="x" ctrlrange="-1 1"/>
      <motor joint="z" ctrlrange="-1 1"/></actuator></mujoco>"""
    (tmp_path / "pendulum.xml").write_text(xml)
    pendulum = A.load_arm(tmp_path / "pendulum.xml")
    sphere = 2 / 5 * m * a**2
    assert_allclose(pendulum.dof_inertia, [r + sphere + m * L**2, r + sphere], rtol=1e-9)


def test_stable_at_full_torque_bang_bang(arm):
    """Full-range torques switching sign for 300 physics steps stay finite and bounded (C MuJoCo
    with the same integrator, damping and armature that MJX uses)."""
    m = arm.mj_model
    d = mujoco.MjData(m)
    for t in range(300):
        d.ctrl[:] = np.where(
            np.sin(t / (1 + t % 5) + np.arange(m.nu)) > 0, arm.ctrl_high, arm.ctrl_low
        )
        mujoco.mj_step(m, d)
        assert np.all(np.isfinite(d.qvel))
    assert np.abs(d.qvel).max() < 50.0


def test_quat_to_rotvec_matches_mujoco_and_is_smooth_at_identity():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ours = np.asarray(A.quat_to_rotvec(jnp.asarray(q)))
    for qi, oi in zip(q, ours, strict=True):
        v = np.zeros(3)
        mujoco.mju_quat2Vel(v, qi if qi[0] >= 0 else -qi, 1.0)
        assert_allclose(oi, v, atol=1e-5)
    g = jax.grad(lambda w: jnp.sum(A.quat_to_rotvec(jnp.array([1.0, 0.0, 0.0, 0.0]) + w)))(
        jnp.zeros(4)
    )
    assert np.all(np.isfinite(g))


BASE = """<mujoco><option>{flag}</option><worldbody><body>
<joint name="h" type="hinge" axis="1 0 0" {joint}/>
<geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03" {geom}/></body></worldbody>
{act}</mujoco>"""


@pytest.mark.parametrize(
    "parts, message",
    [
        (dict(act=""), "no actuators"),
        (dict(joint='range="-1 1"'), "joint limits"),
        (dict(flag="", geom=""), "can make contacts"),
        (dict(joint='frictionloss="0.1"'), "frictionloss"),
        (dict(act='<actuator><motor joint="h"/></actuator>'), "without ctrlrange"),
    ],
)
def test_model_checks_name_the_problem(tmp_path, parts, message):
    values = dict(
        flag='<flag contact="disable"/>',
        joint="",
        geom='contype="0" conaffinity="0"',
        act='<actuator><motor joint="h" ctrlrange="-1 1"/></actuator>',
    )
    values.update(parts)
    path = tmp_path / "arm.xml"
    path.write_text(BASE.format(**values))
    with pytest.raises(A.ArmError, match=message):
        A.load_arm(str(path))


def test_missing_and_malformed_mjcf(tmp_path):
    with pytest.raises(A.ArmError, match="not found"):
        A.load_arm(str(tmp_path / "nope.xml"))
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body>")
    with pytest.raises(A.ArmError, match="malformed"):
        A.load_arm(str(bad))
    with pytest.raises(A.ArmError, match="no bundled arm"):
        A.load_arm("arm7")


def test_mirror_images_are_symmetries_of_c_mujoco(arm, torques):
    """Each of arm4's mirror images (`Arm.mirror_signs`) maps a rollout to a rollout: C MuJoCo
    driven by the mirrored torques s * tau moves every hinge by s * q, at large amplitude
    (80% of full torque, 24 steps), and the energy from the actuator forces is unchanged. A
    map that is not a symmetry (flipping the x hinges alone) fails the same check."""
    m = arm.mj_model
    body_ids = list(range(1, m.nbody))
    signs = arm.mirror_signs()
    assert signs.shape == (4, arm.nv) and np.all(signs[0] == 1)
    act = np.abs(arm.actuator_moment()) > 0  # (nu, nv)
    ref = c_reference(m, body_ids, torques, K)
    for s in [*signs, np.where(np.arange(arm.nv) % 3 == 0, -1.0, 1.0)]:
        mirrored = c_reference(m, body_ids, torques * (act @ s), K)
        gap = np.abs(mirrored["qpos"] - ref["qpos"] * s).max()
        if s.tolist() in signs.tolist():
            assert gap < 1e-9, s
            assert_allclose(np.sum(mirrored["force"] ** 2), np.sum(ref["force"] ** 2), rtol=1e-9)
        else:
            assert gap > 1e-3  # x hinges alone: not a symmetry, and the check sees it


def test_mirror_signs_refuse_an_arm_off_the_vertical_axis(tmp_path):
    path = tmp_path / "arm.xml"
    off_axis = 'contype="0" conaffinity="0"/><geom type="sphere" pos="0.1 0 -0.3" size="0.05"'
    path.write_text(
        BASE.format(
            flag='<flag contact="disable"/>',
            joint="",
            geom=off_axis + ' contype="0" conaffinity="0"',
            act='<actuator><motor joint="h" ctrlrange="-1 1"/></actuator>',
        )
    )
    with pytest.raises(A.ArmError, match="off the vertical axis.*use other_play='none'"):
        A.load_arm(str(path)).mirror_signs()
    assert A.load_arm("arm4_notwist").mirror_signs().shape == (4, 8)


def test_a_held_start_pose_stays_still_in_c_mujoco_and_has_no_mirror_image(arm):
    """The 'raised' keyframe held by `Arm.start_pose`'s torque stays still in plain C MuJoCo
    (and falls without it); no mirror image or half turn of it is the pose itself."""
    qpos, hold = arm.start_pose("raised")
    m = arm.mj_model
    for ctrl, still in ((hold, True), (np.zeros(m.nu), False)):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("raised").id)
        d.ctrl[:] = ctrl
        for _ in range(T * K):
            mujoco.mj_step(m, d)
        moved = np.abs(d.qpos - qpos).max()
        assert (moved < 1e-9) if still else (moved > 1e-2)
    for signs in arm.mirror_signs()[1:]:
        assert np.abs(signs * qpos - qpos).max() > 0.1
    rest, no_hold = arm.start_pose("rest")
    assert_allclose(rest, m.qpos0, atol=0)
    assert_allclose(no_hold, 0.0, atol=0)


def test_start_poses_the_motors_cannot_hold_are_refused(arm, tmp_path):
    with pytest.raises(A.ArmError, match="start_pose='up': .* no such keyframe; use 'rest' or"):
        arm.start_pose("up")
    text = (A.bundled_arm_path("arm4")).read_text()
    flat = tmp_path / "flat.xml"
    flat.write_text(text.replace('qpos="0.2 0 0 ', 'qpos="1.5 0 0 '))
    with pytest.raises(A.ArmError, match="holding it takes .* outside the actuators' ctrlrange"):
        A.load_arm(str(flat)).start_pose("raised")
    loose = tmp_path / "loose.xml"
    loose.write_text(text.replace('<motor name="j1_z" joint="j1_z" ctrlrange="-4 4"/>', ""))
    with pytest.raises(A.ArmError, match="no motor drives, so the motors cannot hold the pose"):
        A.load_arm(str(loose)).start_pose("raised")
