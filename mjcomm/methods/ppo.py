"""PPO through Brax: each pair's sender trained by Brax's PPO against its frozen receiver in
`mjcomm.game.envs`, then the receiver fitted to that sender by supervised learning.

Brax's agents take `mjcomm.game.envs.GestureEnv` as they take a MuJoCo Playground environment
(its ``State`` carries an `mjx.Data` and has ``replace``); `wrap_for_brax_training` is
Playground's wrapper of that name with ``full_reset=True`` (a finished episode is followed by
a fresh one: a new intent, new action noise, new view noise). The receiver is frozen at its
random initialisation while the sender learns, so the sender learns to produce motions that
receiver tells apart (a listener-first scheme); the receiver then learns to read them.

Brax is an optional dependency (``pip install -e ".[ppo]"``): a well-kept PPO with its
normaliser, GAE and clipping that others have tuned, where `mjcomm.methods.reinforce` is our
own 30 lines. Each pair is one call of Brax's ``ppo.train``, which traces and compiles its
programs anew, so P pairs cost P compiles.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjcomm.game import agents
from mjcomm.game.envs import GestureEnv
from mjcomm.methods.api import Agents, MethodError, Task, register
from mjcomm.methods.baselines import fit_receivers
from mjcomm.methods.gradient import budget_shape


def _brax():
    """Brax's PPO modules and training wrappers, or a one-line error naming the install."""
    try:
        from brax.envs.wrappers import training as brax_training
        from brax.training.agents.ppo import networks as ppo_networks
        from brax.training.agents.ppo import train as ppo_train
    except ImportError as e:
        raise MethodError(
            f"method 'ppo' needs brax ({e}): pip install -e '.[ppo]' (or pip install brax)"
        ) from e
    return brax_training, ppo_networks, ppo_train


def _device_put_replicated(value: Any, devices: list) -> Any:
    """JAX's documented drop-in replacement for ``jax.device_put_replicated`` (removed in JAX
    0.10; docs.jax.dev, "migrate_pmap"): ``value`` stacked once per device, one slice each."""
    mesh = jax.sharding.Mesh(np.array(devices), ("replicas",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replicas"))
    return jax.tree.map(lambda x: jax.device_put(jnp.stack([x] * len(devices)), sharding), value)


@contextlib.contextmanager
def _brax_on_this_jax():
    """While Brax runs: ``jax.device_put_replicated``, which Brax 0.14.2 (the newest release)
    calls and JAX 0.10 removed (google/brax#671; fixed on Brax's main branch, not released).
    Only an attribute JAX no longer has is added, and it is removed again afterwards."""
    if hasattr(jax, "device_put_replicated"):  # a JAX or a Brax that needs no help
        yield
        return
    jax.device_put_replicated = _device_put_replicated
    try:
        yield
    finally:
        del jax.device_put_replicated


class FullResetWrapper:
    """Starts a fresh episode (``env.reset`` of a new key: intent, noise and all) wherever one
    has ended, as Playground's ``BraxAutoResetWrapper(full_reset=True)``; the episode
    bookkeeping of Brax's ``EpisodeWrapper`` (``steps``, ``truncation``, ``episode_done``,
    ``episode_metrics``) carries on from the finished state. Wraps a batched environment."""

    KEEP = ("steps", "truncation", "episode_done", "episode_metrics")

    def __init__(self, env: Any):
        self.env = env

    def __getattr__(self, name: str) -> Any:
        if name == "__setstate__":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, rng: jax.Array):
        """Batched reset: ``rng`` (B, 2)."""
        keys = jax.vmap(jax.random.split)(rng)
        state = self.env.reset(keys[:, 1])
        state.info["reset_rng"] = keys[:, 0]
        return state

    def step(self, state, action: jax.Array):
        """Batched step; where an episode ends, the state becomes a fresh episode's start."""
        keys = jax.vmap(jax.random.split)(state.info["reset_rng"])
        fresh = self.env.reset(keys[:, 1])
        if "steps" in state.info:
            state.info["steps"] = jnp.where(state.done, 0, state.info["steps"])
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)

        def where_done(x, y):
            done = jnp.reshape(state.done, (-1,) + (1,) * (jnp.ndim(x) - 1))
            return jnp.where(done > 0, x, y)

        info = {
            k: v
            if k in self.KEEP or k not in fresh.info
            else jax.tree.map(where_done, fresh.info[k], v)
            for k, v in state.info.items()
        }
        info["reset_rng"] = keys[:, 0]
        return state.replace(
            data=jax.tree.map(where_done, fresh.data, state.data),
            obs=where_done(fresh.obs, state.obs),
            info=info,
        )


def wrap_for_brax_training(
    env: GestureEnv,
    episode_length: int,
    action_repeat: int = 1,
    randomization_fn: Any = None,
) -> FullResetWrapper:
    """Brax's ``VmapWrapper`` and ``EpisodeWrapper`` around ``env`` and a `FullResetWrapper`
    (Playground's ``wrap_for_brax_training(..., full_reset=True)``); pass it to Brax's
    ``ppo.train(..., wrap_env_fn=wrap_for_brax_training)``.

    Raises:
        MethodError: a ``randomization_fn`` (the rules fix the arm) or no brax.
    """
    brax_training, _, _ = _brax()
    if randomization_fn is not None:
        raise MethodError("wrap_for_brax_training: the rules fix the arm; pass no randomization_fn")
    wrapped = brax_training.EpisodeWrapper(
        brax_training.VmapWrapper(env), episode_length, action_repeat
    )
    return FullResetWrapper(wrapped)


@register("ppo")
@dataclasses.dataclass
class PPO:
    """Rounds of Brax's PPO sender against a frozen receiver, then that receiver fitted to it.

    Attributes:
        name: the method's name in tables.
        rounds: rounds of (PPO against the frozen receiver, then the receiver's fit); each
            round's PPO goes on from the last round's parameters.
        receiver_share: the share of the episode budget spent fitting the receivers; PPO's
            rollouts spend the rest (both split evenly over the rounds).
        num_envs: parallel environments (episodes per PPO rollout).
        num_minibatches: PPO minibatches per update (each of ``num_envs`` episodes).
        num_updates_per_batch: PPO epochs over each batch.
        learning_rate: Adam, for PPO's policy and value networks.
        entropy_cost: PPO's entropy bonus.
        discounting: gamma (an episode is T steps; the receiver's reward comes at the last).
        hidden: the policy network's hidden layers (the value network's: twice as wide).
    """

    name: str = "ppo"
    rounds: int = 4
    receiver_share: float = 0.25
    num_envs: int = 64
    num_minibatches: int = 4
    num_updates_per_batch: int = 4
    learning_rate: float = 1e-3
    entropy_cost: float = 1e-3
    discounting: float = 0.99
    hidden: tuple[int, ...] = (64, 64)

    def ppo_kwargs(self, task: Task) -> dict:
        """Brax ``ppo.train`` arguments for one pair and round of ``task`` within its PPO share
        of the budget: whole training steps of ``num_envs * num_minibatches`` episodes of T
        steps.

        Raises:
            MethodError: a budget too small for one training step.
        """
        _, ppo_networks, _ = _brax()
        horizon = task.config.horizon
        per_step = self.num_envs * self.num_minibatches  # episodes per training step
        episodes = int(task.episodes * (1.0 - self.receiver_share) / self.rounds)
        steps = episodes // per_step
        if steps < 1:
            raise MethodError(
                f"method {self.name!r}: {episodes} PPO episodes per pair and round (of a budget"
                f" of {task.episodes}) are fewer than one training step of {per_step}"
                " (num_envs x num_minibatches): raise --scale or lower num_envs"
            )
        network = functools.partial(
            ppo_networks.make_ppo_networks,
            policy_hidden_layer_sizes=self.hidden,
            value_hidden_layer_sizes=tuple(2 * h for h in self.hidden),
            distribution_type="normal",  # the rules squash the action; PPO need not
        )
        return dict(
            num_timesteps=steps * per_step * horizon,
            episode_length=horizon,
            unroll_length=horizon,  # one whole episode per environment per rollout
            num_envs=self.num_envs,
            batch_size=self.num_envs,
            num_minibatches=self.num_minibatches,
            num_updates_per_batch=self.num_updates_per_batch,
            learning_rate=self.learning_rate,
            entropy_cost=self.entropy_cost,
            discounting=self.discounting,
            normalize_observations=True,
            network_factory=network,
            wrap_env_fn=wrap_for_brax_training,
            num_evals=1,
            run_evals=False,
        )

    def train_senders(
        self, task: Task, receivers: Any, keys: jax.Array, restore: Any = None
    ) -> tuple[Any, Any]:
        """One round: each pair's sender trained by Brax's PPO against its frozen receiver.

        Args:
            task: the task (its rules; a round spends 1 / ``rounds`` of PPO's share).
            receivers: MLP receiver parameters, every leaf (P, ...).
            keys: (P, 2) PRNG keys; pair i's PPO seed comes from keys[i] alone.
            restore: the previous round's PPO parameters (as returned), or None.

        Returns:
            (PPO's parameters (normaliser, policy, value), every leaf (P, ...); the sender
            function, `Agents.sender`, which reads the first two).
        """
        _, _, ppo_train = _brax()
        kwargs = self.ppo_kwargs(task)
        trained = []
        for i in range(int(keys.shape[0])):
            receiver = jax.tree.map(lambda x, i=i: x[i], receivers)
            env = GestureEnv(task.config, receiver_params=receiver)
            seed = int(jax.random.randint(keys[i], (), 0, np.iinfo(np.int32).max))
            earlier = None if restore is None else jax.tree.map(lambda x, i=i: x[i], restore)
            with _brax_on_this_jax():
                _, params, _ = ppo_train.train(env, seed=seed, restore_params=earlier, **kwargs)
            trained.append(tuple(params))
        networks = kwargs["network_factory"](task.sender_observation_size, task.action_size)
        return _stack(trained), _deterministic_sender(networks)

    def train(self, task: Task, keys: jax.Array) -> Agents:
        h = task.config.hidden_size
        pair_keys = jax.vmap(lambda k: jax.random.split(k, 3))(keys)  # (P, 3, 2): pair i's own
        receivers = jax.vmap(lambda k: agents.receiver_init(k, task.view_size, task.n_intents, h))(
            pair_keys[:, 0]
        )
        batch, iterations = budget_shape(int(task.episodes * self.receiver_share / self.rounds))
        params = None
        for r in range(self.rounds):
            round_keys = jax.vmap(jax.vmap(lambda k, r=r: jax.random.fold_in(k, r)))(pair_keys)
            params, sender = self.train_senders(task, receivers, round_keys[:, 1], params)
            # the receivers learn to read the senders they were frozen for
            fit = functools.partial(fit_receivers, task, sender)
            fit = jax.jit(lambda s, rc, k, fit=fit: fit(s, rc, k, iterations, batch)[0])
            receivers = fit(params, receivers, round_keys[:, 2])
        return Agents(params[:2], receivers, sender, agents.receiver_logits)


def _stack(trees: list) -> Any:
    """One pytree, every leaf stacked over ``trees`` on a new leading axis."""
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def _deterministic_sender(networks: Any):
    """``sender((normaliser, policy), obs) -> action``: the mode of Brax's policy (its mean),
    the action the rules then perturb and squash."""

    def sender(params: Any, observation: jax.Array) -> jax.Array:
        logits = networks.policy_network.apply(params[0], params[1], observation)
        return networks.parametric_action_distribution.mode(logits)

    return sender
