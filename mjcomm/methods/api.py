"""The method interface (`Task`, `Agents`, `Method`) and the method registry (`register`,
`registered`, `load`); `mjcomm.methods` re-exports them and registers the built-in methods."""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import numpy as np

from mjcomm.core.config import Config
from mjcomm.core.intents import intent_probs, majority_baseline
from mjcomm.game import budget
from mjcomm.game import rules as G
from mjcomm.physics.arm import load_arm

SenderFn = G.SenderFn
ReceiverFn = Callable[[Any, jax.Array], jax.Array]
"""receiver(params, view (D_r,)) -> logits (N,) over the intents."""

RULE_KEYS = (
    "arm",
    "horizon",
    "substeps",
    "n_intents",
    "distribution",
    "zipf_exponent",
    "sigma_action",
    "action_noise",
    "sigma_pos",
    "sigma_rot",
    "energy_kind",
    "energy_unit",
    "energy_weight",
    "receiver_input",
    "view",
    "negative_torque_cost",
    "start_pose",
)
"""The `Config` keys that are a task's rules; every other key is a method's own business."""

LATER_RULE_KEYS = ("negative_torque_cost", "start_pose")
"""Rule keys added after the suites were defined: a task's rules (`rules_of`) name one only
when it is set away from its default, so that every earlier suite's hash and pool stay valid."""


class MethodError(ValueError):
    """A method that cannot be found or that broke the interface (one-line message)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """One task of a suite: the rules every method plays by and the training budget.

    Attributes:
        name: the task's name in the suite, e.g. ``"n5"``.
        config: a `Config` whose `RULE_KEYS` are the rules: the arm, T (``horizon``), k
            (``substeps``), N, the intent distribution, sigma_a and where it enters, sigma_p,
            sigma_r, the energy kind, lambda (``energy_weight``, the common-knowledge cost) and
            the receiver's view (``receiver_input``). Its other keys are defaults a method may
            take or override (batch size, learning rate, ...).
        episodes: the training budget, sender episodes per pair (rollouts of the physics that
            a method may use to train one pair).
        population_size: P, the pairs a population of this task holds.
    """

    name: str
    config: Config
    episodes: int
    population_size: int

    @functools.cached_property
    def game(self) -> G.Game:
        """The task's `mjcomm.game.rules.Game` (its arm, shapes and Phi_unit)."""
        return G.make_game(load_arm(self.config.arm), self.config)

    @property
    def n_intents(self) -> int:
        """N."""
        return self.config.n_intents

    @property
    def probs(self) -> np.ndarray:
        """(N,) intent probabilities, most frequent first."""
        c = self.config
        return intent_probs(c.n_intents, c.distribution, c.zipf_exponent)

    @property
    def majority(self) -> float:
        """Accuracy of always guessing the most frequent intent."""
        return majority_baseline(self.probs)

    @property
    def sender_observation_size(self) -> int:
        """D_s = nq + nv + 1 + N: qpos, qvel, progress t/T, one-hot intent."""
        arm = self.game.arm
        return arm.nq + arm.nv + 1 + self.n_intents

    @property
    def action_size(self) -> int:
        """nu, the sender's action (pre-squash torque command) size."""
        return self.game.arm.nu

    @property
    def view_size(self) -> int:
        """D_r, the receiver's view: T * J * 6 for trajectories (T * J * 3 for ``view =
        "positions"``), 1 for energy."""
        return self.game.observation_size(self.config.receiver_input)

    @property
    def energy_unit(self) -> float:
        """Phi_unit under the task's rules (`mjcomm.game.rules.penalty_unit`): full torque on every
        actuator for the episode, or with ``energy_unit = "visible"`` the price of a visible
        message; the penalty is lambda * Phi / Phi_unit."""
        return self.game.energy_unit


class Agents(NamedTuple):
    """P trained pairs: parameters with a leading (P,) axis and two pure functions.

    Attributes:
        sender_params: pytree, every leaf (P, ...).
        receiver_params: pytree, every leaf (P, ...).
        sender: ``sender(params, observation (D_s,)) -> action (nu,)`` for one pair's params;
            the observation is `mjcomm.game.agents.sender_observation` (qpos, qvel, t/T, one-hot).
        receiver: ``receiver(params, view (D_r,)) -> logits (N,)`` for one pair's params.
    """

    sender_params: Any
    receiver_params: Any
    sender: SenderFn
    receiver: ReceiverFn

    @property
    def size(self) -> int:
        """P."""
        return int(jax.tree_util.tree_leaves(self.sender_params)[0].shape[0])


@runtime_checkable
class Method(Protocol):
    """What a benchmarked method implements.

    Attributes:
        name: a short name for tables.
    """

    name: str

    def train(self, task: Task, keys: jax.Array) -> Agents:
        """Trains P independent pairs for ``task``, pair i from ``keys[i]``.

        Args:
            task: the rules and budget (a method must not use more than ``task.episodes``
                sender episodes per pair).
            keys: (P, 2) uint32 PRNG keys.

        Returns:
            `Agents` with a leading (P,) axis on every parameter leaf.
        """
        ...


METHODS: dict[str, Callable[[], Method]] = {}
"""Registered methods: name -> a factory taking no arguments (read it through `registered`)."""


def registered() -> dict[str, Callable[[], Method]]:
    """Every registered method by name: the built-in ones (`mjcomm.methods.baselines`,
    ``gradient``, ``reinforce``, which `mjcomm.methods` imports) and any registered since."""
    return dict(METHODS)


def register(name: str) -> Callable:
    """Decorator: registers a method class or factory under ``name``."""

    def add(factory):
        METHODS[name] = factory
        return factory

    return add


def _from_spec(spec: str) -> Any:
    where, _, attr = spec.rpartition(":")
    if not attr:
        raise MethodError(f"method {spec!r}: give an attribute after ':' (file.py:MyMethod)")
    if where.endswith(".py") or "/" in where:
        path = Path(where)
        if not path.is_file():
            raise MethodError(f"method {spec!r}: no file {where!r}")
        name = f"mjcomm_method_{abs(hash(str(path.resolve())))}"
        loader = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(loader)
        sys.modules[name] = module
        try:
            loader.loader.exec_module(module)
        except Exception as e:  # the user's file: its error, in one line
            raise MethodError(f"method {spec!r}: importing {where} failed: {e!r}") from e
    else:
        try:
            module = importlib.import_module(where)
        except ImportError as e:
            raise MethodError(f"method {spec!r}: cannot import module {where!r} ({e})") from e
    if not hasattr(module, attr):
        raise MethodError(f"method {spec!r}: {where} has no attribute {attr!r}")
    return getattr(module, attr)


def load(spec: str) -> Method:
    """The method named ``spec``: a registered name, ``package.module:attr`` or
    ``path/to/file.py:attr``; a class or factory is called with no arguments.

    Raises:
        MethodError: unknown name, missing file or attribute, or no ``train``.
    """
    methods = registered()
    if ":" in spec:
        obj = _from_spec(spec)
    elif spec in methods:
        obj = methods[spec]
    else:
        known = ", ".join(sorted(methods))
        raise MethodError(f"unknown method {spec!r}: use one of {known}, or file.py:Attr")
    method = obj() if isinstance(obj, type) or not hasattr(obj, "train") else obj
    if not callable(getattr(method, "train", None)):
        raise MethodError(f"method {spec!r}: {method!r} has no train(task, keys) method")
    if not isinstance(getattr(method, "name", None), str):
        try:
            object.__setattr__(method, "name", spec.rpartition(":")[2] or spec)
        except (AttributeError, TypeError):
            pass
    return method


def check_agents(agents: Any, task: Task, n_pairs: int, spec: str) -> Agents:
    """``agents`` checked against the interface for ``task``: P pairs, an action (nu,) per
    observation (D_s,) and logits (N,) per view (D_r,), all finite-shaped (by abstract
    evaluation; nothing runs).

    Raises:
        MethodError: naming what is wrong and what was expected.
    """
    if not isinstance(agents, Agents):
        raise MethodError(
            f"method {spec!r}: train returned {type(agents).__name__},"
            " expected mjcomm.methods.Agents"
        )
    for what, tree in (
        ("sender_params", agents.sender_params),
        ("receiver_params", agents.receiver_params),
    ):
        leaves = jax.tree_util.tree_leaves(tree)
        bad = [np.shape(x) for x in leaves if not np.shape(x) or np.shape(x)[0] != n_pairs]
        if not leaves or bad:
            raise MethodError(
                f"method {spec!r}: {what} leaves must have a leading axis of P={n_pairs} pairs,"
                f" got shapes {bad or 'none'}"
            )

    def one(tree):
        return jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(np.shape(x)[1:], np.asarray(x).dtype), tree
        )

    checks = (
        (
            "sender",
            agents.sender,
            agents.sender_params,
            task.sender_observation_size,
            task.action_size,
        ),
        ("receiver", agents.receiver, agents.receiver_params, task.view_size, task.n_intents),
    )
    for what, fn, params, d_in, d_out in checks:
        x = jax.ShapeDtypeStruct((d_in,), np.float32)
        try:
            out = jax.eval_shape(fn, one(params), x)
        except Exception as e:  # the user's function: its error, in one line
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise MethodError(
                f"method {spec!r}: its {what} fails on an input of shape ({d_in},): {msg}"
            ) from e
        if getattr(out, "shape", None) != (d_out,):
            raise MethodError(
                f"method {spec!r}: its {what} maps ({d_in},) to {getattr(out, 'shape', out)},"
                f" expected ({d_out},)"
            )
    return agents


def train_within_budget(
    method: Method, task: Task, keys: jax.Array, spec: str
) -> tuple[Agents, int]:
    """``method.train(task, keys)`` with every sender episode it rolls out counted by the rules
    (`mjcomm.game.budget.count_episodes`), its result checked (`check_agents`).

    Args:
        method: the method.
        task: the task; its budget is ``task.episodes`` sender episodes per pair.
        keys: (P, 2) PRNG keys, one per pair.
        spec: the method as the user named it (for messages).

    Returns:
        The trained `Agents` and the sender episodes used by all P pairs together.

    Raises:
        MethodError: a broken interface (`check_agents`), or more episodes than P x
            ``task.episodes``, naming the budget and the use.
    """
    n_pairs = int(keys.shape[0])
    with budget.count_episodes() as count:
        agents = check_agents(method.train(task, keys), task, n_pairs, spec)
        jax.block_until_ready((agents.sender_params, agents.receiver_params))
    allowed = n_pairs * task.episodes
    if count.episodes > allowed:
        raise MethodError(
            f"method {spec!r} rolled out {count.episodes} sender episodes for {n_pairs} pairs on"
            f" task {task.name} ({count.episodes / n_pairs:.0f} per pair), over its budget of"
            f" {task.episodes} per pair (task.episodes): train within it"
        )
    return agents, count.episodes


def rules_of(config: Config) -> dict:
    """The `RULE_KEYS` values of ``config`` (a `LATER_RULE_KEYS` key only away from its
    default)."""
    default = Config()
    return {
        k: getattr(config, k)
        for k in RULE_KEYS
        if k not in LATER_RULE_KEYS or getattr(config, k) != getattr(default, k)
    }
