"""The method interface: what a benchmarked method implements, and how methods are found.

A method turns a `Task` (the game's rules and a training budget) and P keys into `Agents`: P
independently trained sender-receiver pairs as parameters (leading (P,) axis) plus two pure
functions. The rules (`mjcomm.game.rules`) apply those functions: they add the action noise, squash
the action into the actuator range, step the physics, compute the energy from the actuator
forces and build the receiver's noisy view, so no method can bend them and evaluation sees every
method alike. See ``docs/benchmark.md``.

Methods are found by registered name (`registered`) or by ``package.module:attr`` or
``path/to/file.py:attr`` (`load`), so external code plugs in without editing mjcomm.
"""

from mjcomm.methods import (  # the built-ins register when imported
    baselines,
    gradient,
    ppo,
    reinforce,
)
from mjcomm.methods.api import (
    METHODS,
    RULE_KEYS,
    Agents,
    Method,
    MethodError,
    SenderFn,
    Task,
    check_agents,
    load,
    register,
    registered,
    rules_of,
    train_within_budget,
)

__all__ = [
    "RULE_KEYS",
    "MethodError",
    "Task",
    "Agents",
    "SenderFn",
    "Method",
    "METHODS",
    "registered",
    "register",
    "load",
    "check_agents",
    "rules_of",
    "train_within_budget",
    "baselines",
    "gradient",
    "ppo",
    "reinforce",
]
