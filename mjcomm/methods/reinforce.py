"""REINFORCE: a model-free sender trained through `mjcomm.game.envs`, its receiver by supervised
learning on the sender's episodes.

A compact JAX implementation, one pure function vmapped over pairs, where Brax's PPO
(`mjcomm.methods.ppo`, the other model-free baseline) trains one pair per call and compiles
anew for each; rlax/distrax would add two dependencies for a Gaussian log-density and a
discounted sum.
Policy: Gaussian around the MLP sender's action with a fixed std; return: the environment's
reward summed from each step on (log p_receiver(intent | view) at the end minus lambda *
dPhi / Phi_unit per step); baseline: the batch's mean return at each step. The physics is
never differentiated.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from mjcomm.game import agents
from mjcomm.game import loss as GL
from mjcomm.game import rules as G
from mjcomm.game.envs import GestureEnv
from mjcomm.methods.api import Agents, Task, register
from mjcomm.methods.gradient import budget_shape


@register("reinforce")
@dataclasses.dataclass
class Reinforce:
    """REINFORCE sender, supervised receiver.

    Attributes:
        name: the method's name in tables.
        policy_std: std of the Gaussian exploration around the sender's action (pre-squash
            units; the rules' action noise comes on top).
        learning_rate: Adam, for sender and receiver.
    """

    name: str = "reinforce"
    policy_std: float = 0.5
    learning_rate: float = 3e-3

    def train(self, task: Task, keys: jax.Array) -> Agents:
        env = GestureEnv(task.config)
        c, arm = task.config, task.game.arm
        batch, iterations = budget_shape(task.episodes)
        optimizer = optax.adam(self.learning_rate)
        std = self.policy_std

        def init(key):
            ks, kr = jax.random.split(key)
            sender = agents.sender_init(ks, arm.nq, arm.nv, arm.nu, c.n_intents, c.hidden_size)
            receiver = agents.receiver_init(kr, task.view_size, c.n_intents, c.hidden_size)
            params = G.PairParams(sender, receiver)
            return params, optimizer.init(params)

        def episode(params, key):
            k0, ks = jax.random.split(key)
            state = env.reset(k0, params.receiver)

            def body(st, k):
                mu = agents.mlp_sender(params.sender, st.obs)
                action = mu + std * jax.random.normal(k, mu.shape)
                new = env.step(st, action)
                return new, (st.obs, action, new.reward)

            final, (obs, actions, rewards) = jax.lax.scan(
                body, state, jax.random.split(ks, c.horizon)
            )
            return obs, actions, rewards, final.info["view"], final.info["intent"]

        def iteration(carry, key):
            params, opt_state = carry
            obs, actions, rewards, views, intents = jax.vmap(episode, in_axes=(None, 0))(
                params, jax.random.split(key, batch)
            )
            returns = jnp.flip(jnp.cumsum(jnp.flip(rewards, -1), -1), -1)  # (B, T)
            advantage = jax.lax.stop_gradient(returns - returns.mean(axis=0))

            def loss(p):
                mu = jax.vmap(jax.vmap(agents.mlp_sender, (None, 0)), (None, 0))(p.sender, obs)
                log_prob = -0.5 * jnp.sum(((actions - mu) / std) ** 2, axis=-1)  # (B, T)
                policy = -jnp.mean(jnp.sum(log_prob * advantage, axis=-1))
                logits = agents.receiver_logits(p.receiver, views)
                return policy + jnp.mean(GL.cross_entropy(logits, intents))

            grads = jax.grad(loss)(params)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), None

        def train_pair(key):
            ki, kt = jax.random.split(key)
            carry = init(ki)
            (params, _), _ = jax.lax.scan(iteration, carry, jax.random.split(kt, iterations))
            return params

        params = jax.jit(jax.vmap(train_pair))(keys)
        return Agents(params.sender, params.receiver, agents.mlp_sender, agents.receiver_logits)
