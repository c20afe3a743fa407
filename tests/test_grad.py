"""Reverse-mode gradients through mjx.step against central finite differences in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjcomm.core import config as C
from mjcomm.game import loss as GL
from mjcomm.game import rules as G
from mjcomm.physics import arm as A
from mjcomm.physics import energy as E

from .conftest import REPO, check_jit


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def test_rollout_gradient_matches_central_differences(x64):
    """With remat (the default of training) here, on the bundled arm4's physics; the game-loss
    test below composes the same step on the test arm without remat, so both backward passes
    are checked against finite differences (remat changes no value). arm4's float64 gradient
    compiles in about half the time with remat as without (27 s against 46 s on 2 cores)."""
    arm = A.load_arm("arm4")  # loaded under x64: the MJX model is float64
    assert arm.model.body_mass.dtype == jnp.float64
    rng = np.random.default_rng(0)
    torques = jnp.asarray(rng.uniform(arm.ctrl_low, arm.ctrl_high, size=(3, arm.nu)) * 0.7)
    w = jnp.asarray(rng.normal(size=(3, arm.n_joints, 6)))

    def loss(tq):
        traj = A.rollout(arm, lambda t, qpos, qvel: tq[t], tq.shape[0], 3, remat=True)
        view = jnp.concatenate([traj.joint_pos, traj.joint_rot], axis=-1)
        return jnp.sum(w * view) + 1e-3 * E.energy(traj, arm.timestep)

    f = check_jit(loss)
    grad = np.asarray(check_jit(jax.grad(loss))(torques))
    assert np.abs(grad).max() > 1e-4  # not trivially zero
    h = 1e-5
    fd = np.zeros_like(grad)
    flat = np.asarray(torques).ravel()
    for i in range(flat.size):
        e = np.zeros_like(flat)
        e[i] = h
        fd.ravel()[i] = (
            f((flat + e).reshape(torques.shape)) - f((flat - e).reshape(torques.shape))
        ) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7)


def test_game_loss_gradient_matches_directional_differences(x64):
    """The whole pair loss (sender -> physics -> noisy view -> receiver -> CE + lambda energy),
    differentiated with respect to sender and receiver parameters, on the test arm and without
    remat (arm4's physics gradient is checked above, with remat; this checks what the game
    composes around it, and the backward pass that keeps every step's intermediates)."""
    cfg = C.from_dict(
        dict(
            n_intents=3,
            horizon=2,
            substeps=2,
            batch_size=6,
            hidden_size=8,
            population_size=1,
            energy_weight=0.3,
            iterations=1,
            log_every=1,
            remat=False,
        )
    )
    arm = A.load_arm(REPO / "tests" / "assets" / "arm1.xml")
    game = G.make_game(arm, cfg)
    params = G.init_pair(game, jax.random.PRNGKey(0))
    # Make the sender's output layer non-trivial so the physics path matters.
    params.sender["layers"][-1]["w"] = params.sender["layers"][-1]["w"] * 10
    key = jax.random.PRNGKey(3)
    cond = game.condition()
    loss = check_jit(lambda p: GL.pair_loss(game, p, cond, key)[0])
    grad = check_jit(jax.grad(lambda p: GL.pair_loss(game, p, cond, key)[0]))(params)
    sender_grad = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(grad.sender)])
    assert np.abs(sender_grad).max() > 1e-6  # gradient reaches the sender through the physics
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(3):
        v = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=x.shape)), params)
        plus = jax.tree_util.tree_map(lambda p, d: p + h * d, params, v)
        minus = jax.tree_util.tree_map(lambda p, d: p - h * d, params, v)
        fd = (loss(plus) - loss(minus)) / (2 * h)
        analytic = sum(
            jnp.vdot(g, d)
            for g, d in zip(
                jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(v), strict=True
            )
        )
        np.testing.assert_allclose(float(analytic), float(fd), rtol=1e-5)
