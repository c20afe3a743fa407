"""Brax's PPO through mjcomm's environment (`mjcomm.methods.ppo`): Brax's training wrappers run
the episode after episode with fresh draws, and PPO's senders learn to be read, within the
budget the rules count."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from mjcomm import methods as M
from mjcomm.core import config as C
from mjcomm.game import envs
from mjcomm.zs.scoring import self_play

from .conftest import ARM1

pytest.importorskip("brax")
from mjcomm.methods import ppo  # noqa: E402

CONFIG = {"arm": str(ARM1), "n_intents": 2, "hidden_size": 64}


def test_brax_wrappers_run_episode_after_episode_with_fresh_draws():
    env = envs.GestureEnv(C.from_dict({**CONFIG, "n_intents": 3}))
    horizon, n_envs = env.config.horizon, 6
    wrapped = ppo.wrap_for_brax_training(env, episode_length=horizon)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), n_envs))
    assert isinstance(state.data, mjx.Data) and state.obs.shape == (n_envs, env.observation_size)
    step = jax.jit(wrapped.step)
    first = state.info
    action = jnp.zeros((n_envs, env.action_size))
    for t in range(1, horizon + 2):
        state = step(state, action)
        ended = t == horizon
        np.testing.assert_array_equal(np.asarray(state.done), float(ended))
        # an ended episode's state is the next one's start (time 0); otherwise t policy steps
        expected_time = 0.0 if ended else (t % horizon) * env.dt
        np.testing.assert_allclose(np.asarray(state.data.time), expected_time, atol=1e-6)
        if ended:
            assert np.all(np.asarray(state.info["steps"]) == horizon)  # Brax's bookkeeping
            # every next episode draws its own action noise, and somewhere another intent
            fresh = np.zeros(n_envs, bool)
            for k in ("noise_command", "noise_disturbance"):
                now, then = np.asarray(state.info[k]), np.asarray(first[k])
                fresh |= (now != then).any(axis=(1, 2))
            assert fresh.all()
            assert np.any(np.asarray(state.info["intent"] != first["intent"]))
    assert np.all(np.asarray(state.info["steps"]) == 1)


def test_ppo_senders_learn_to_be_read_within_the_budget():
    """Two rounds of PPO against the frozen receiver and its fit, on the one-link arm at N = 2:
    far above the majority (0.667); measured 0.912 at this commit's seed."""
    task = M.Task("t", C.from_dict(CONFIG), episodes=8192, population_size=1)
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    method = ppo.PPO(rounds=2)
    agents, used = M.train_within_budget(method, task, keys, "ppo")
    assert task.episodes - 2 * 256 < used <= task.episodes  # whole PPO steps and fits
    sp = self_play(task, agents, jax.random.PRNGKey(9))
    assert sp[0] > task.majority + 0.15, sp
    with pytest.raises(M.MethodError, match="fewer than one training step"):
        ppo.PPO().ppo_kwargs(M.Task("t", C.from_dict(CONFIG), episodes=100, population_size=1))
