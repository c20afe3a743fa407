"""A functional environment of the sender's gesture episode, MuJoCo Playground's interface.

``env = mjcomm.game.envs.load("gesture", config_overrides={"n_intents": 5})``; then pure, jit- and
vmap-able ``state = env.reset(rng)`` and ``state = env.step(state, action)``. An episode is T
policy steps; each holds ``squash(action + noise)`` on the motors for k physics steps of
`mjx.step` (the noise as the rules place it, `mjcomm.game.rules.action_noise`). The environment runs
the same policy step as `mjcomm.game.rules.play` (`mjcomm.physics.arm.policy_step_fn`), so an
episode through it is the rollout the rules make.

Reward: ``-lambda * dPhi / Phi_unit`` at every step (dPhi: the step's energy from the actuator
forces), plus, at the last step, the receiver's log-probability of the true intent given the
noisy view, when ``reset`` was given a receiver's parameters or the environment holds a frozen
receiver (``GestureEnv(config, receiver_params=...)``); without either the communication term
is zero and ``info['view']`` carries the view for a learner to use.

The interface is MuJoCo Playground's ``MjxEnv`` (``reset``, ``step``, ``observation_size``,
``action_size``, ``mj_model``, ``mjx_model``, ``dt``, ``n_substeps``, ``unwrapped``) and its
``State`` carries an `mjx.Data` with ``replace``, so Brax's training wrappers and agents take it
(`mjcomm.methods.ppo`). mujoco_playground itself is not imported: importing its ``mjx_env``
clones a repository over the network.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from mjcomm.core import config as C
from mjcomm.core.intents import sample_intents
from mjcomm.game import agents, budget
from mjcomm.game import rules as G
from mjcomm.physics.arm import Trajectory, load_arm, policy_step_fn, rollout_physics
from mjcomm.physics.energy import kinematic_step_energy, step_energy


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """The environment's state (Playground's fields; no batch axis, vmap for a batch).

    Attributes:
        data: `mjx.Data` after the last policy step: qpos (nq,), qvel (nv,), ctrl (nu,) the
            squashed command, qfrc_applied (nv,) the disturbance, actuator_force (nu,) of the
            last physics step, time (s) = t k dt, and the kinematics (xpos, xquat, ...) of the
            current pose; the dynamics' intermediates (mass matrix, ...) are the rest pose's
            (call `mjx.forward` for them).
        obs: (nq + nv + 1 + N,) the sender's observation (`mjcomm.game.agents.sender_observation`).
        reward: () the last step's reward.
        done: () 1.0 after the last policy step, else 0.0.
        metrics: {'energy': () Phi so far, 'log_prob': () the receiver's log-probability of the
            true intent (0 before the end or without a receiver)}.
        info: {'intent': () int32; 'noise_command': (T, nu); 'noise_disturbance': (T, nv);
            'joint_pos', 'joint_rot': (T, J, 3) poses so far; 'view': (T*J*6,) the receiver's
            noisy trajectory view (zeros before the end); 'view_key'; 'receiver_params'}.
    """

    data: mjx.Data
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict
    info: dict

    def replace(self, **fields) -> State:
        """A copy with ``fields`` replaced (as flax's ``struct.dataclass``, which Brax's
        wrappers call)."""
        return dataclasses.replace(self, **fields)


def default_config() -> C.Config:
    """The rules' defaults (`mjcomm.core.config.Config`); only its rule keys matter here."""
    return C.Config()


@dataclasses.dataclass(frozen=True, eq=False)
class GestureEnv:
    """The sender's episode of the embodied referential game.

    Attributes:
        config: the rules (see `mjcomm.methods.RULE_KEYS`).
        receiver: ``receiver(params, view) -> logits (N,)`` for the terminal reward (default:
            mjcomm's MLP receiver).
        receiver_params: a frozen receiver's parameters, used when ``reset`` is given none
            (None: no communication reward unless ``reset`` gives one).
    """

    config: C.Config
    receiver: Callable[[Any, jax.Array], jax.Array] = agents.receiver_logits
    receiver_params: Any = None

    def __post_init__(self):
        if self.config.energy_anneal_from > 0:
            # the schedule runs over protocol iterations, which an episode has no notion of;
            # charging the constant energy_weight instead would ignore it without a word
            raise C.ConfigError(
                f"energy_anneal_from={self.config.energy_anneal_from}: an environment charges "
                "one lambda (energy_weight); set energy_anneal_from = 0 and pass the scheduled "
                "lambda as energy_weight (mjcomm.game.loss.energy_weight_at gives it per step)"
            )
        game = G.make_game(load_arm(self.config.arm), self.config)
        object.__setattr__(self, "game", game)
        d0, physics = rollout_physics(game.arm, None, remat=False, linalg=self.config.linalg)
        object.__setattr__(self, "_d0", d0)
        object.__setattr__(
            self, "_step", policy_step_fn(game.arm, physics, d0, self.config.substeps)
        )

    @property
    def unwrapped(self) -> GestureEnv:
        """The environment itself (wrappers return the one they wrap)."""
        return self

    @property
    def mj_model(self) -> mujoco.MjModel:
        """The arm's C model."""
        return self.game.arm.mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        """The arm's MJX model (impl='jax')."""
        return self.game.arm.model

    @property
    def xml_path(self) -> str:
        """The arm's MJCF file."""
        return str(self.game.arm.path)

    @property
    def n_substeps(self) -> int:
        """k, physics steps per policy step."""
        return self.config.substeps

    @property
    def dt(self) -> float:
        """Seconds per policy step: k times the physics timestep."""
        return self.config.substeps * self.game.arm.timestep

    @property
    def observation_size(self) -> int:
        """nq + nv + 1 + N."""
        arm = self.game.arm
        return arm.nq + arm.nv + 1 + self.config.n_intents

    @property
    def action_size(self) -> int:
        """nu: the pre-squash torque command."""
        return self.game.arm.nu

    def reset(
        self, rng: jax.Array, receiver_params: Any = None, intent: jax.Array | None = None
    ) -> State:
        """A fresh episode: an intent from the task's distribution (or ``intent``), the
        episode's action noise and view noise drawn from ``rng``."""
        game, c, arm = self.game, self.config, self.game.arm
        ki, ka, ko = jax.random.split(rng, 3)
        if intent is None:
            intent = sample_intents(ki, jnp.asarray(game.probs, jnp.float32), 1)[0]
        noise = G.action_noise(game, ka, 1)
        disturbance = (
            noise.disturbance[0]
            if noise.disturbance is not None
            else jnp.zeros((c.horizon, arm.nv))
        )
        return self.reset_with_noise(intent, noise.command[0], disturbance, ko, receiver_params)

    def reset_with_noise(
        self,
        intent: jax.Array,
        noise_command: jax.Array,
        noise_disturbance: jax.Array,
        view_key: jax.Array,
        receiver_params: Any = None,
    ) -> State:
        """An episode of ``intent`` under the given action noise (T, nu) and disturbance (T, nv)
        (see `mjcomm.game.rules.ActionNoise`), the view's noise from ``view_key``."""
        c, arm = self.config, self.game.arm
        qpos, qvel = G.start_state(self.game)
        intent = jnp.asarray(intent, jnp.int32)
        time = self._time(jnp.zeros((), jnp.int32), qpos)
        data = mjx.kinematics(arm.model, self._d0.replace(qpos=qpos, qvel=qvel, time=time))
        n_joints = arm.n_joints
        info = {
            "intent": intent,
            "noise_command": noise_command,
            "noise_disturbance": noise_disturbance,
            "joint_pos": jnp.zeros((c.horizon, n_joints, 3)),
            "joint_rot": jnp.zeros((c.horizon, n_joints, 3)),
            "view": jnp.zeros((c.horizon * n_joints * 6,)),
            "view_key": view_key,
            "receiver_params": receiver_params,
        }
        zero = jnp.zeros(())
        return State(
            data, self._obs(data, intent), zero, zero, {"energy": zero, "log_prob": zero}, info
        )

    def _time(self, t: jax.Array, like: jax.Array) -> jax.Array:
        """() seconds of ``t`` policy steps, in the dtype of ``like``."""
        return (t * self.dt).astype(like.dtype)

    def _t(self, data: mjx.Data) -> jax.Array:
        """() int32 policy steps done, from ``data.time``."""
        return jnp.round(data.time / self.dt).astype(jnp.int32)

    def _obs(self, data: mjx.Data, intent: jax.Array) -> jax.Array:
        progress = self._t(data).astype(data.qpos.dtype) / self.config.horizon
        onehot = jax.nn.one_hot(intent, self.config.n_intents)
        return agents.sender_observation(data.qpos, data.qvel, progress, onehot)

    def step(self, state: State, action: jax.Array) -> State:
        """One policy step: ``squash(action + noise_command[t])`` (offset by the held start
        pose's `mjcomm.game.rules.command_bias`) on the motors for k physics steps, with
        ``noise_disturbance[t]`` on the joints."""
        game, c, arm = self.game, self.config, self.game.arm
        info, t = state.info, self._t(state.data)
        low, high = jnp.asarray(arm.ctrl_low), jnp.asarray(arm.ctrl_high)
        bias = G.command_bias(game)
        command = info["noise_command"][t] if bias is None else info["noise_command"][t] + bias
        ctrl = agents.squash(action + command, low, high)
        out = self._step(state.data.qpos, state.data.qvel, ctrl, info["noise_disturbance"][t])
        if c.energy_kind == "kinematic":
            d_phi = kinematic_step_energy(state.data.qvel, out.qvel, arm.dof_inertia)
        else:
            d_phi = step_energy(
                out.actuator_force[None],
                out.actuator_velocity[None],
                arm.timestep,
                c.energy_kind,
                c.negative_torque_cost,
            )
        data = out.data.replace(  # the policy step's kinematics of the new state
            time=self._time(t + 1, out.qpos),
            ctrl=ctrl,
            qfrc_applied=info["noise_disturbance"][t],
            actuator_force=out.actuator_force[-1],
        )
        done = t + 1 >= c.horizon
        info = dict(
            info,
            joint_pos=info["joint_pos"].at[t].set(out.joint_pos),
            joint_rot=info["joint_rot"].at[t].set(out.joint_rot),
        )
        view = self.view(info["joint_pos"], info["joint_rot"], info["view_key"])
        info["view"] = jnp.where(done, view, info["view"])
        log_prob = jnp.zeros(())
        receiver = info["receiver_params"]
        receiver = self.receiver_params if receiver is None else receiver
        if receiver is not None:
            logits = self.receiver(receiver, view)
            log_prob = jnp.where(done, jax.nn.log_softmax(logits)[info["intent"]], 0.0)
        reward = log_prob - c.energy_weight * d_phi / game.energy_unit
        obs = self._obs(data, info["intent"])
        if budget.counting():  # the benchmark's budget: an episode at its first step
            zero = budget.tally(reward, started=t == 0)
            reward, obs = budget.add_zeros((reward, obs), zero)
        metrics = {"energy": state.metrics["energy"] + d_phi, "log_prob": log_prob}
        return State(data, obs, reward, done.astype(jnp.float32), metrics, info)

    def view(self, joint_pos: jax.Array, joint_rot: jax.Array, key: jax.Array) -> jax.Array:
        """The receiver's noisy trajectory view (T*J*6,) of poses (T, J, 3), as
        `mjcomm.game.rules.observe` makes it for a batch of one."""
        traj = Trajectory(joint_pos[None], joint_rot[None], *([None] * 6))
        episodes = G.Episodes(None, traj, jnp.zeros((1,)))
        return G.observe(self.game, episodes, key, "trajectory")[0]


ENVS: dict[str, Callable[..., GestureEnv]] = {}
"""Registered environments: name -> factory(config) -> env."""


def register(name: str, overrides: dict | None = None) -> None:
    """Registers the gesture environment under ``name`` with rule ``overrides``."""
    ENVS[name] = lambda config: GestureEnv(config)
    ENVS[name].overrides = dict(overrides or {})


register("gesture")
for _n in (2, 5, 10):
    register(f"gesture-n{_n}", {"n_intents": _n})


def load(name: str, config_overrides: dict | None = None) -> GestureEnv:
    """The registered environment ``name`` with its config laid over `default_config`.

    Raises:
        mjcomm.core.config.ConfigError: an unknown name or a bad override.
    """
    if name not in ENVS:
        raise C.ConfigError(f"unknown environment {name!r}: use one of {sorted(ENVS)}")
    factory = ENVS[name]
    config = C.from_dict({**factory.overrides, **(config_overrides or {})}, base=default_config())
    return factory(config)
