"""The rules count every sender episode a method rolls out (`mjcomm.game.budget`), and the
benchmark refuses a method over its budget (`mjcomm.methods.train_within_budget`).

Hand-built cases with known counts, on the one-link test arm: batches vmapped over pairs,
scanned over iterations and differentiated; environment episodes, whole, cut short and back
to back; a method that spends twice its budget."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjcomm import methods as M
from mjcomm.core import config as C
from mjcomm.game import budget, envs
from mjcomm.game import rules as G
from mjcomm.game.agents import mlp_sender, receiver_logits

from .conftest import ARM1, check_jit

CONFIG = {"arm": str(ARM1), "n_intents": 3, "hidden_size": 8}
P, B, S = 3, 4, 5  # pairs, episodes per batch, iterations


@pytest.fixture(scope="module")
def game(test_arm):
    return G.make_game(test_arm, C.from_dict(CONFIG))


def _train(game, senders, key):
    """S gradient steps of P pairs, each on a fresh batch of B episodes: P * B * S episodes."""

    def loss(sender, k):
        ki, ka = jax.random.split(k)
        intents = jax.random.randint(ki, (B,), 0, game.n_intents)
        return jnp.mean(G.generate(game, sender, intents, ka).energy)

    def body(s, k):
        value, grad = jax.vmap(jax.value_and_grad(loss))(s, jax.random.split(k, P))
        return jax.tree_util.tree_map(lambda p, g: p - 1e-3 * g, s, grad), value

    return jax.lax.scan(body, senders, jax.random.split(key, S))


def test_a_vmapped_scanned_differentiated_rollout_counts_each_episode_once(game):
    keys = jax.random.split(jax.random.key(0), P)
    senders = jax.vmap(lambda k: G.init_pair(game, k).sender)(keys)
    key = jax.random.key(1)
    plain = check_jit(_train, static_argnums=0)(game, senders, key)
    with budget.count_episodes() as count:
        counted = jax.block_until_ready(check_jit(_train, static_argnums=0)(game, senders, key))
    assert count.episodes == P * B * S  # the backward pass replays no episode
    # the same numbers up to float rounding (XLA fuses around the callback differently)
    for a, b in zip(
        jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(counted), strict=True
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # a program traced inside the block and run after it adds nothing to the block's count
    again = check_jit(_train, static_argnums=0)(game, senders, key)
    jax.block_until_ready(again)
    assert count.episodes == P * B * S


def test_outside_a_block_nothing_is_traced_and_blocks_do_not_nest(game):
    sender = G.init_pair(game, jax.random.key(0)).sender
    intents = jnp.zeros((B,), jnp.int32)

    def roll(k):
        return G.generate(game, sender, intents, k).energy

    assert "callback" not in str(jax.make_jaxpr(roll)(jax.random.key(2)))
    with budget.count_episodes():
        assert "callback" in str(jax.make_jaxpr(roll)(jax.random.key(2)))
        with pytest.raises(RuntimeError, match="nest"):
            with budget.count_episodes():
                pass
    with pytest.raises(RuntimeError, match="outside"):
        budget.tally(jnp.zeros(3))


def test_the_environment_counts_an_episode_at_its_first_step():
    env = envs.GestureEnv(C.from_dict(CONFIG))
    horizon = env.config.horizon

    def episodes(key, steps):
        """``steps`` policy steps from a reset, starting a new episode after each end."""

        def body(st, k):
            st = jax.lax.cond(st.done > 0, lambda: env.reset(k), lambda: st)
            st = env.step(st, jnp.zeros(env.action_size))
            return st, st.reward

        return jax.lax.scan(body, env.reset(key), jax.random.split(key, steps))[1]

    keys = jax.random.split(jax.random.key(3), 7)
    for steps, per_env in ((2, 1), (2 * horizon + 1, 3)):  # cut short; two whole and one begun
        with budget.count_episodes() as count:
            program = check_jit(jax.vmap(episodes, in_axes=(0, None)), static_argnums=1)
            jax.block_until_ready(program(keys, steps))
        assert count.episodes == 7 * per_env, (steps, count.episodes)


class _Spender:
    """A method that rolls out ``per_pair`` episodes of each pair's untrained sender and keeps
    only the receiver's view of them (their energy is never read: the count must survive
    XLA's dead-code elimination)."""

    name = "spender"

    def __init__(self, per_pair: int):
        self.per_pair = per_pair

    def train(self, task, keys):
        game = task.game
        pairs = jax.vmap(lambda k: G.init_pair(game, k))(keys)

        def roll(sender, k):
            intents = jnp.zeros((self.per_pair,), jnp.int32)
            episodes = G.generate(game, sender, intents, k)
            return G.observe(game, episodes, k, "trajectory")

        jax.block_until_ready(check_jit(jax.vmap(roll))(pairs.sender, keys))
        return M.Agents(pairs.sender, pairs.receiver, mlp_sender, receiver_logits)


def test_a_method_over_its_budget_is_refused_in_one_line():
    task = M.Task("t", C.from_dict(CONFIG), episodes=6, population_size=2)
    keys = jax.random.split(jax.random.key(4), 2)
    agents, used = M.train_within_budget(_Spender(6), task, keys, "spender")
    assert used == 12 and agents.size == 2
    with pytest.raises(M.MethodError) as err:
        M.train_within_budget(_Spender(7), task, keys, "spender")
    msg = str(err.value)
    assert "\n" not in msg
    assert "14 sender episodes for 2 pairs on task t (7 per pair)" in msg
    assert "budget of 6 per pair" in msg
