"""The functional environment against the rules: an episode through `mjcomm.game.envs` is the
rollout `mjcomm.game.rules.play` makes under the same noise, and its rewards add up to the loss's
terms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjcomm.core.config import ConfigError
from mjcomm.game import agents, envs
from mjcomm.game import rules as G

from .conftest import ARM1, check_jit

# the test arm: what is under test is the environment around the physics, not the body
TEST_ARM = {"arm": str(ARM1)}


def _episodes(env, sender, intents, noise, receiver=None):
    def one(intent, command, disturbance):
        state = env.reset_with_noise(intent, command, disturbance, jax.random.PRNGKey(5), receiver)

        def body(st, _):
            st = env.step(st, agents.mlp_sender(sender, st.obs))
            return st, (st.data.qpos, st.reward)

        state, (qpos, rewards) = jax.lax.scan(body, state, None, length=env.config.horizon)
        return qpos, rewards, state

    return check_jit(jax.vmap(one))(intents, noise.command, noise.disturbance)


@pytest.mark.parametrize(
    "action_noise, energy_kind",
    [("disturbance", "torque_sq"), ("command", "torque_sq"), ("disturbance", "kinematic")],
)
def test_episode_equals_play_under_the_same_noise(action_noise, energy_kind):
    over = {**TEST_ARM, "action_noise": action_noise, "energy_kind": energy_kind, "hidden_size": 32}
    env = envs.load("gesture-n5", over)
    game = env.game
    sender = G.init_pair(game, jax.random.PRNGKey(0)).sender
    sender = jax.tree_util.tree_map(lambda x: 3 * x, sender)  # gestures well away from rest
    intents = jnp.array([0, 1, 4], jnp.int32)
    noise = G.action_noise(game, jax.random.PRNGKey(1), 3)
    if noise.disturbance is None:
        noise = noise._replace(disturbance=jnp.zeros((3, game.config.horizon, game.arm.nv)))
    ep = check_jit(lambda s: G.play(game, s, intents, noise))(sender)
    qpos, rewards, final = _episodes(env, sender, intents, noise)
    # the same float32 physics compiled in two programs: equal up to rounding, which fast
    # gestures amplify to ~1e-4 rad; a wrong noise or step would differ by ~0.1 rad
    np.testing.assert_allclose(qpos, ep.trajectory.qpos, atol=5e-4)
    np.testing.assert_allclose(final.info["joint_pos"], ep.trajectory.joint_pos, atol=5e-4)
    np.testing.assert_allclose(final.metrics["energy"], ep.energy, rtol=1e-3)
    assert np.abs(np.asarray(ep.trajectory.qpos)).max() > 0.3
    assert np.all(np.asarray(ep.energy) > 0)
    # without a receiver the rewards are the energy penalty alone: -lambda * Phi / Phi_unit
    expected = -game.config.energy_weight * ep.energy / game.energy_unit
    np.testing.assert_allclose(rewards.sum(axis=1), expected, rtol=1e-3)
    assert np.all(np.asarray(final.done) == 1.0)
    assert final.obs.shape == (3, env.observation_size) and env.action_size == game.arm.nu


def test_terminal_reward_is_the_receivers_log_probability():
    env = envs.load("gesture-n2", {**TEST_ARM, "hidden_size": 16})
    game = env.game
    pair = G.init_pair(game, jax.random.PRNGKey(2))
    intents = jnp.array([0, 1], jnp.int32)
    noise = G.action_noise(game, jax.random.PRNGKey(3), 2)
    _, rewards, final = _episodes(env, pair.sender, intents, noise, pair.receiver)
    logits = jax.vmap(agents.receiver_logits, (None, 0))(pair.receiver, final.info["view"])
    log_p = jax.nn.log_softmax(logits)[jnp.arange(2), intents]
    energy = -game.config.energy_weight * final.metrics["energy"] / game.energy_unit
    np.testing.assert_allclose(rewards.sum(axis=1), log_p + energy, rtol=1e-5, atol=1e-6)
    # the view is the noisy trajectory: near the true poses, not equal to them
    view = np.asarray(final.info["view"]).reshape(2, game.config.horizon, -1, 6)
    err = view[..., :3] - np.asarray(final.info["joint_pos"])
    assert 0.5 * game.config.sigma_pos < err.std() < 2 * game.config.sigma_pos


def test_reset_draws_from_the_task_distribution_and_registry_errors():
    env = envs.load("gesture-n5", {**TEST_ARM, "hidden_size": 16})
    states = check_jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(4), 4000))
    counts = np.bincount(np.asarray(states.info["intent"]), minlength=5) / 4000
    np.testing.assert_allclose(counts, env.game.probs, atol=0.03)
    with pytest.raises(ConfigError, match="unknown environment 'nope'"):
        envs.load("nope")
    with pytest.raises(ConfigError, match="n_intents"):
        envs.load("gesture", {"n_intents": 1})
    # a training schedule of lambda is refused, not silently charged as a constant
    with pytest.raises(ConfigError, match=r"energy_anneal_from=0.01: an environment charges one"):
        envs.load("gesture", {"energy_anneal_from": 0.01, "energy_weight": 0.1})


def test_the_environment_starts_at_the_held_start_pose():
    """start_pose='raised': reset puts the arm at the keyframe, and a zero action (no noise)
    holds it there for a step, as `mjcomm.game.rules.play` does."""
    env = envs.load("gesture", {"start_pose": "raised", "hidden_size": 16})
    arm = env.game.arm
    qpos, hold = arm.start_pose("raised")
    c = env.config
    state = env.reset_with_noise(
        0, jnp.zeros((c.horizon, arm.nu)), jnp.zeros((c.horizon, arm.nv)), jax.random.PRNGKey(0)
    )
    np.testing.assert_allclose(np.asarray(state.data.qpos), qpos, atol=1e-7)
    state = check_jit(env.step)(state, jnp.zeros(arm.nu))
    assert np.abs(np.asarray(state.data.qpos) - qpos).max() < 1e-5
    seconds = c.substeps * arm.timestep
    np.testing.assert_allclose(float(state.metrics["energy"]), seconds * np.sum(hold**2), rtol=1e-5)
