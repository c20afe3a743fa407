"""The run configuration: one typed dataclass, TOML files, ``key=value`` overrides, validation.

Every field carries its help text in ``metadata["help"]``; `config_reference()` renders them
for ``--help`` and the README.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mjcomm.core.intents import (
    CURRICULUM_CREDITS,
    DISTRIBUTIONS,
    INTENT_CURRICULA,
    INTENT_WEIGHTINGS,
)
from mjcomm.physics.arm import bundled_file
from mjcomm.physics.energy import ENERGY_KINDS
from mjcomm.physics.linalg import LINALG_KINDS
from mjcomm.physics.price import VIEWS

RECEIVER_INPUTS = ("trajectory", "energy")
ACTION_NOISES = ("command", "disturbance")
ENERGY_UNITS = ("full_torque", "visible")


class ConfigError(ValueError):
    """A bad configuration value; the message names the value and the fix."""


ROLES = ("condition", "experiment", "computation", "logging", "evaluation")
"""What a config field is to an experiment (``metadata["role"]`` of each `Config` field):

- ``condition``: the experimental condition, held per pair as data (`mjcomm.game.rules.Condition`),
  so the runs of one grid may differ in it;
- ``experiment``: the rest of what defines the experiment (arm, episode, noise, networks,
  optimiser), shared by the runs of a grid;
- ``computation``: how the run is computed, never what it computes (the numbers agree up to
  float rounding, and a checkpoint's schedule changes nothing);
- ``logging``: how often training is logged (the metrics.jsonl lines, not the training);
- ``evaluation``: read only by the evaluation (`mjcomm eval --set` may change them).
"""


def _f(default: Any, help: str, role: str = "experiment") -> Any:
    assert role in ROLES, role
    return field(default=default, metadata={"help": help, "role": role})


@dataclass(frozen=True)
class Config:
    """Configuration of one population run (the embodied referential game)."""

    seed: int = _f(
        0,
        "Run seed; pair i's key is fold_in(PRNGKey(seed), i), every other key of the run a "
        "named stream of it (mjcomm.core.seeds).",
        role="condition",
    )
    arm: str = _f("arm4", "Bundled arm name ('arm4') or a path to an MJCF file.")
    n_intents: int = _f(5, "N, the number of intents (>= 2).", role="condition")
    distribution: str = _f("zipf", "Intent distribution: 'zipf' or 'uniform'.", role="condition")
    zipf_exponent: float = _f(
        1.0, "Zipf exponent s: p_i proportional to 1/(i+1)^s.", role="condition"
    )
    energy_weight: float = _f(
        0.0,
        "lambda: loss = cross-entropy + lambda * Phi / Phi_unit (0: no energy penalty).",
        role="condition",
    )
    energy_anneal_from: float = _f(
        0.0,
        "Energy schedule of protocol training (beyond the paper): lambda starts at this value "
        "and moves geometrically to energy_weight over the first energy_anneal_fraction of the "
        "protocol iterations, then stays there (0: lambda = energy_weight throughout). E.g. "
        "0.01 with energy_weight = 0.1 lets pairs learn to speak under a small price before "
        "the full price compresses their gestures.",
        role="condition",
    )
    energy_anneal_fraction: float = _f(
        0.5,
        "Share of the protocol iterations over which lambda moves from energy_anneal_from to "
        "energy_weight (in (0, 1]; read only when energy_anneal_from > 0).",
        role="condition",
    )
    energy_kind: str = _f(
        "torque_sq",
        "Phi: 'torque_sq' (sum tau^2 dt), 'work' (sum |tau omega| dt) or 'kinematic' (the "
        "paper's sum (I d omega)^2 over policy steps, I the rest pose's dof inertia).",
    )
    negative_torque_cost: float = _f(
        1.0,
        "Beyond the paper: 'torque_sq' charges a negative actuator force this many times a "
        "positive one, Phi = sum (max(tau, 0)^2 + c min(tau, 0)^2) dt (1: the even energy), as "
        "for a motor that spends more pushing one way, so that a gesture and its mirror images "
        "or its sign-flip cost differently. energy_unit='visible' prices it as c = 1 (a lower "
        "bound of its own price).",
    )
    start_pose: str = _f(
        "rest",
        "Beyond the paper: the pose every episode starts from, at rest: 'rest' (hanging "
        "straight down, the equilibrium of zero torque) or a keyframe of the arm's MJCF "
        "('raised' on the bundled arms: bent out of every vertical plane, so it has no mirror "
        "image). The motors hold it: a zero command exerts the torque that balances gravity "
        "there (the squash is centred on it, within the same ctrlrange), so sum tau^2 dt is odd "
        "in a gesture about it and lowering the arm is cheaper than raising it. Needs "
        "other_play='none'; energy_unit='visible' prices gestures at rest.",
    )
    energy_unit: str = _f(
        "full_torque",
        "Phi_unit of the energy penalty: 'full_torque' (full torque on every actuator for the "
        "whole episode) or 'visible' (the price of the smallest visible message: the energy of "
        "the cheapest gesture a receiver tells from rest at d' = 3 under the run's view, "
        "observation noise and action noise, mjcomm.physics.price; lambda = 1 then makes it "
        "cost one nat; needs energy_kind 'torque_sq' or 'kinematic'). Energy receivers and "
        "observers read Phi in this unit too.",
        role="condition",
    )
    receiver_input: str = _f(
        "trajectory",
        "What receivers read: 'trajectory' (noisy joint states) or 'energy' (Phi).",
        role="condition",
    )
    horizon: int = _f(5, "T, policy steps per episode.")
    substeps: int = _f(6, "k, physics steps each policy command is held for.")
    sigma_action: float = _f(
        0.3,
        "sigma_a, std of the Gaussian action noise: in pre-squash units of the command "
        "(action_noise='command'), or as a fraction of each actuator's half range of the "
        "disturbance torque (action_noise='disturbance'); the two agree near zero torque.",
        role="condition",
    )
    action_noise: str = _f(
        "disturbance",
        "Where the action noise enters: 'disturbance' (a joint torque applied beside the "
        "motors, which perturbs the motion but is not the sender's effort, so the energy "
        "charges only what the sender commands) or 'command' (added to the sender's command "
        "before the tanh squash, so the motors exert it and the energy charges it, and "
        "saturated commands carry none; the paper's configs, and every record that lacks "
        "the key).",
        role="condition",
    )
    sigma_pos: float = _f(
        0.6096, "sigma_p, std of noise on observed joint positions, metres (paper: 2 ft)."
    )
    sigma_rot: float = _f(0.4, "sigma_r, std of noise on observed joint rotations, radians.")
    view: str = _f(
        "positions_rotations",
        "What a trajectory view shows of each articulated body per policy step: "
        "'positions_rotations' (position and rotation vector, the paper's), 'positions' "
        "(position alone, what a camera sees of a symmetric link; sigma_rot is then unused) or "
        "'mirror_invariant' (of the paper's noisy view, only what the arm's mirror images and "
        "turns about the vertical share: reach, height, |rot_xy|, |rot_z|; priced, under "
        "energy_unit='visible', in the paper's view's unit, a lower bound on its own).",
    )
    remat: bool = _f(
        True,
        "Rematerialise every physics step in the backward pass (less memory and memory "
        "traffic, one more forward step); the numbers are the same either way.",
        role="computation",
    )
    linalg: str = _f(
        "xla",
        "How mjx.step's Cholesky factorisations, triangular solves, matrix products and "
        "indexing run: 'xla' (library calls), 'unrolled' (factorisations and solves written "
        "out as array code, mjcomm.physics.linalg), 'fused' (the products, gathers and scatters "
        "too) or 'fused_batch_last' (fused, run with the batch as the last axis of every "
        "intermediate, mjcomm.physics.batchlast; it always recomputes the step in reverse "
        "mode); the numbers are the same up to float rounding.",
        role="computation",
    )
    hidden_size: int = _f(128, "Width of the two hidden layers of every MLP.")
    population_size: int = _f(10, "P, independently trained sender-receiver pairs.")
    batch_size: int = _f(1024, "Intents (episodes) per pair per iteration.")
    learning_rate: float = _f(1e-3, "Adam learning rate (sender and receiver).")
    iterations: int = _f(2000, "Protocol-training iterations.", role="condition")
    intent_curriculum: str = _f(
        "none",
        "Intent curriculum of protocol training: 'none', 'frequency' (N stages of equal "
        "length; stage k draws only the k most frequent intents, Zipf renormalised over "
        "them, and receivers' logits are masked to them, so the most frequent intent enters "
        "first) or 'rarest_first' (the same stages on the k rarest intents, so the most "
        "frequent enters last; mjcomm.core.intents.curriculum_window).",
        role="condition",
    )
    curriculum_credit: str = _f(
        "all",
        "With an intent curriculum, which episodes' cross-entropy moves the sender (beyond the "
        "paper): 'all', or 'newest' (for the first half of each stage only the episodes of the "
        "intent the stage brings in, so the newcomer finds a message of its own and the "
        "intents before it keep theirs; the energy and the receiver learn from every episode; "
        "mjcomm.core.intents.arrival).",
        role="condition",
    )
    intent_weighting: str = _f(
        "prior",
        "How protocol training weighs the intents: 'prior' (intents drawn from their "
        "distribution: loss E_p[CE] + lambda E_p[Phi]/Phi_unit, the paper's) or 'balanced' "
        "(drawn uniformly, each episode's energy weighted by p_i/u_i and the receiver's "
        "logits shifted by log(u_i/p_i) in the cross-entropy: loss mean_i CE_i + lambda "
        "E_p[Phi]/Phi_unit, and the receiver still learns the posterior under p; "
        "mjcomm.core.intents.training_draw).",
        role="condition",
    )
    other_play: str = _f(
        "none",
        "Other-play over the arm's symmetries in protocol training (beyond the paper): 'none', "
        "or 'mirror' (each training episode's sender acts as one of the arm's 4 mirror images, "
        "drawn uniformly: reflections x -> -x, y -> -y and the half turn about the vertical; "
        "mjcomm.physics.arm.Arm.mirror_signs), so receivers read every mirror image of a "
        "gesture as one intent and pairs cannot tell intents apart by a convention the "
        "physics leaves to chance. Needs an arm built on the vertical axis.",
        role="condition",
    )
    intent_assignment: str = _f(
        "learned",
        "The intent -> message assignment (beyond the paper): 'learned' (what gradient "
        "descent gives) or 'sorted' (every assignment_every protocol iterations, each pair's "
        "messages are relabelled so that the more frequent intent gets the cheaper message, "
        "cost = cross-entropy + lambda Phi/Phi_unit estimated on 32 episodes per intent: an "
        "exact step down the training loss that gradient descent cannot take; "
        "mjcomm.game.assignment) or 'energy_sorted' (the same step with the cost the energy "
        "alone, the paper's common-knowledge order, whether or not it lowers the loss).",
    )
    assignment_every: int = _f(
        50,
        "Protocol iterations between two assignment steps of a sorted intent_assignment (a "
        "multiple of log_every: the step runs at the end of a training chunk).",
    )
    assignment_min_z: float = _f(
        0.0,
        "A sorted intent_assignment's step applies its permutation only when the sorted cost "
        "sum_i p_i c_m(i) is lower than the current one by more than this many standard errors "
        "of that change (the costs are estimated on 32 episodes per intent), so messages whose "
        "costs differ only by noise are not swapped (0: every step applies its sort).",
    )
    curriculum_iterations: int = _f(
        0,
        "Torque curriculum: iterations of pre-training senders to minimise energy (0: off).",
        role="condition",
    )
    log_every: int = _f(
        50, "Log metrics every this many iterations (divides both phases).", role="logging"
    )
    devices: int = _f(
        0,
        "Devices to shard the population over (0: every visible device whose count divides "
        "population_size). Results do not depend on it beyond float rounding.",
        role="computation",
    )
    checkpoint_every: int = _f(
        500,
        "Save a resumable checkpoint every this many iterations (a multiple of log_every; "
        "0: only at the end). The last one is always saved.",
        role="computation",
    )
    eval_batch_size: int = _f(
        4096, "Episodes per pair for end-of-run evaluation.", role="evaluation"
    )
    observer_iterations: int = _f(
        0,
        "External observer: training iterations (0: the paper's 500 for N <= 5, else 1000).",
        role="evaluation",
    )
    observer_batch_size: int = _f(
        1024,
        "External observer: episodes each actor generates per iteration (paper: 1024).",
        role="evaluation",
    )
    observer_folds: int = _f(
        5,
        "External observer: folds of the population split (5: 80/20, each actor tested once).",
        role="evaluation",
    )

    def replace(self, **changes: Any) -> Config:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


FIELDS = {f.name: f for f in dataclasses.fields(Config)}


OTHER_PLAYS = ("none", "mirror")
"""``other_play``: none, or over the arm's mirror images (`mjcomm.game.rules.training_mirrors`)."""

INTENT_ASSIGNMENTS = ("learned", "sorted", "energy_sorted")
"""``intent_assignment``: as learned, or sorted onto the messages by their cost in the loss or
by their energy alone (`mjcomm.game.assignment`)."""

ABSENT_MEANS: dict[str, Any] = {"action_noise": "command"}
"""What a record (a run's config.json, a grid.json) that lacks a key ran with, for the keys
whose default has changed since they were added: the value before the change. A key added
with the default it still has needs no entry (its absence means that default)."""


def absent_value(name: str) -> Any:
    """The value of key ``name`` in a record that lacks it (see `ABSENT_MEANS`)."""
    return ABSENT_MEANS.get(name, FIELDS[name].default)


def from_record(values: dict[str, Any]) -> Config:
    """The Config a record's values ran with: like `from_dict`, but a key the record lacks
    takes `absent_value`, not today's default."""
    absent = {k: v for k, v in ABSENT_MEANS.items() if k not in values}
    return from_dict({**absent, **values})


def as_recorded(values: dict[str, Any], recorded: Iterable[str]) -> dict[str, Any]:
    """``values`` (a `Config.to_dict()`) as a record written by an earlier version holds it: the
    keys that record lacks (fields added since) are left out where they hold the value that
    absence means (`absent_value`).

    A field added since and left at that value changes nothing, so
    ``checkpoint.config_hash(as_recorded(cfg.to_dict(), record))`` still equals the record's
    hash, and a run or grid checkpointed by that version can be resumed.
    """
    recorded = set(recorded)
    return {k: v for k, v in values.items() if k in recorded or v != absent_value(k)}


def keys_of(*roles: str) -> frozenset[str]:
    """The config keys whose role (see `ROLES`) is one of ``roles``."""
    unknown = set(roles) - set(ROLES)
    assert not unknown, unknown
    return frozenset(n for n, f in FIELDS.items() if f.metadata["role"] in roles)


EVAL_KEYS = tuple(n for n in FIELDS if FIELDS[n].metadata["role"] == "evaluation")
"""Config keys that only the evaluation reads (``mjcomm eval --set`` may change them)."""

COMPUTATION_KEYS = keys_of("computation")
"""Config keys that change how a run is computed, not its results: two runs that differ only
in them are the same experiment and the same run (``mjcomm reproduce --runs-from``)."""

NOT_EXPERIMENT_KEYS = keys_of("computation", "logging", "evaluation") | {"seed"}
"""Config keys that do not change which experiment a run is (a paper experiment is run with any
seed, logging, evaluation and computation)."""


def config_reference() -> str:
    """One line per field: name, type, default, help."""
    lines = []
    for f in dataclasses.fields(Config):
        lines.append(f"{f.name} ({f.type}, default {f.default!r}): {f.metadata['help']}")
    return "\n".join(lines)


def config_markdown() -> str:
    """docs/config.md: every field as a Markdown table row (name, type, default, role, help),
    so the page is made from the dataclass and cannot drift from it (a test compares them).
    Regenerate it with ``python -m mjcomm.core.config > docs/config.md``."""
    rows = [
        "# Config keys",
        "",
        "<!-- generated by `python -m mjcomm.core.config > docs/config.md`; do not edit -->",
        "",
        "A run's configuration is one typed dataclass, `mjcomm.core.config.Config`, read from "
        "a TOML file (`--config`) with `key=value` overrides (`--set`). Each key has a role: "
        + "; ".join(f"`{r}`" for r in ROLES)
        + " (see `mjcomm.core.config.ROLES`). The runs of one grid differ only in `condition` keys "
        "(and `checkpoint_every`, `observer_iterations`); a run is the same experiment "
        "whatever its `computation`, `logging` and `evaluation` keys and its seed.",
        "",
        "| key | type | default | role | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for f in dataclasses.fields(Config):
        default = json.dumps(f.default)
        meaning = f.metadata["help"].replace("|", "\\|")
        rows.append(f"| `{f.name}` | {f.type} | `{default}` | {f.metadata['role']} | {meaning} |")
    return "\n".join(rows) + "\n"


def _coerce(name: str, value: Any) -> Any:
    kind = FIELDS[name].type
    if kind == "bool":
        if isinstance(value, bool):
            return value
    elif kind == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif kind == "float":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif kind == "str":
        if isinstance(value, str):
            return value
    raise ConfigError(f"config key {name!r} must be {kind}, got {value!r}")


def from_dict(values: dict[str, Any], base: Config | None = None) -> Config:
    """A validated Config from ``values`` laid over ``base`` (defaults when None)."""
    changes = {}
    for name, value in values.items():
        if name not in FIELDS:
            raise ConfigError(
                f"unknown config key {name!r}: see `mjcomm train --help` for the valid keys"
            )
        changes[name] = _coerce(name, value)
    cfg = (base or Config()).replace(**changes)
    validate(cfg)
    return cfg


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word is a string


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["n_intents=10", "distribution=uniform"]`` -> dict (values parsed as TOML, else str)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not key=value: write e.g. --set n_intents=10")
        key, text = item.split("=", 1)
        out[key.strip()] = _parse_value(text.strip())
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {str(path)!r}")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {e}") from None


def bundled_config_path(name: str) -> Path:
    """Path of a config shipped with mjcomm (``train/configs/NAME.toml``)."""
    return bundled_file("configs", "train/configs", f"{name}.toml")


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults, then the TOML file (if any), then ``key=value`` overrides; validated."""
    values: dict[str, Any] = load_toml(path) if path is not None else {}
    values.update(parse_overrides(overrides or []))
    return from_dict(values)


CHOICES = {
    "distribution": DISTRIBUTIONS,
    "energy_kind": ENERGY_KINDS,
    "energy_unit": ENERGY_UNITS,
    "view": VIEWS,
    "linalg": LINALG_KINDS,
    "action_noise": ACTION_NOISES,
    "intent_curriculum": INTENT_CURRICULA,
    "curriculum_credit": CURRICULUM_CREDITS,
    "intent_weighting": INTENT_WEIGHTINGS,
    "other_play": OTHER_PLAYS,
    "intent_assignment": INTENT_ASSIGNMENTS,
    "receiver_input": RECEIVER_INPUTS,
}
"""The keys whose value is one of a few names, and those names (`validate` checks them)."""

POSITIVE_INTEGERS = (
    "horizon",
    "substeps",
    "hidden_size",
    "population_size",
    "batch_size",
    "iterations",
    "log_every",
    "eval_batch_size",
    "observer_batch_size",
)
"""The keys that must be positive integers."""

NON_NEGATIVE_NUMBERS = ("energy_weight", "sigma_action", "sigma_pos", "sigma_rot", "zipf_exponent")
"""The keys that must be finite numbers >= 0."""


def _need(ok: bool, msg: str) -> None:
    if not ok:
        raise ConfigError(msg)


def validate(cfg: Config) -> None:
    """Raises ConfigError naming the first bad value and its fix: each key alone (its choices,
    its sign), then the rules' combinations, then training's."""
    _need(cfg.n_intents >= 2, f"n_intents={cfg.n_intents}: need at least 2 intents")
    for name, choices in CHOICES.items():
        value = getattr(cfg, name)
        _need(value in choices, f"{name}={value!r}: use one of {choices}")
    for name in POSITIVE_INTEGERS:
        value = getattr(cfg, name)
        _need(value > 0, f"{name}={value}: must be a positive integer")
    for name in NON_NEGATIVE_NUMBERS:
        value = getattr(cfg, name)
        _need(math.isfinite(value), f"{name}={value}: must be a finite number")
        _need(value >= 0, f"{name}={value}: must be >= 0")
    _validate_rules(cfg)
    _validate_training(cfg)
    _validate_anneal(cfg)


def _validate_anneal(cfg: Config) -> None:
    """The energy schedule (`energy_anneal_from`, `energy_anneal_fraction`)."""
    start, frac = cfg.energy_anneal_from, cfg.energy_anneal_fraction
    _need(
        math.isfinite(start) and start >= 0,
        f"energy_anneal_from={start}: must be a finite number >= 0 (0: a constant lambda)",
    )
    _need(
        math.isfinite(frac) and 0 < frac <= 1,
        f"energy_anneal_fraction={frac}: must be in (0, 1] (0.5: the first half of training)",
    )
    _need(
        start == 0 or cfg.energy_weight > 0,
        f"energy_anneal_from={start} with energy_weight=0: a geometric schedule needs a "
        "positive end; set energy_weight > 0 or energy_anneal_from=0",
    )


def _validate_rules(cfg: Config) -> None:
    """The combinations of rule keys (the energy, its unit, the start pose)."""
    _need(
        cfg.negative_torque_cost > 0,
        f"negative_torque_cost={cfg.negative_torque_cost}: must be > 0 (1: the even energy)",
    )
    _need(
        cfg.negative_torque_cost == 1.0 or cfg.energy_kind == "torque_sq",
        f"negative_torque_cost={cfg.negative_torque_cost} with energy_kind={cfg.energy_kind!r}: "
        "it weighs the torques of 'torque_sq' only; set energy_kind='torque_sq' or 1",
    )
    _need(
        cfg.start_pose == "rest" or cfg.other_play == "none",
        f"start_pose={cfg.start_pose!r} with other_play={cfg.other_play!r}: a held pose has no "
        "mirror image for other-play to draw; set other_play='none' or start_pose='rest'",
    )
    if cfg.energy_unit != "visible":
        return
    _need(
        cfg.energy_kind in ("torque_sq", "kinematic"),
        f"energy_unit='visible' with energy_kind={cfg.energy_kind!r}: the price of a visible "
        "message is defined for 'torque_sq' and 'kinematic'; set one of them or "
        "energy_unit='full_torque'",
    )
    for name in ("sigma_pos",) + (("sigma_rot",) if cfg.view != "positions" else ()):
        _need(
            getattr(cfg, name) > 0,
            f"energy_unit='visible' with {name}=0: a noise-free view makes every gesture "
            f"visible at no cost; give {name} a positive value or use "
            "energy_unit='full_torque'",
        )


def _validate_training(cfg: Config) -> None:
    """The combinations of training, evaluation and compute keys."""
    _need(
        cfg.remat or cfg.linalg != "fused_batch_last",
        "remat=false with linalg='fused_batch_last': that linalg always recomputes the step in "
        "reverse mode; set remat=true or another linalg",
    )
    _need(
        cfg.curriculum_credit == "all" or cfg.intent_curriculum != "none",
        f"curriculum_credit={cfg.curriculum_credit!r} with intent_curriculum='none': a newest "
        "intent exists only in a curriculum; set intent_curriculum='frequency' or "
        "curriculum_credit='all'",
    )
    _need(
        cfg.intent_assignment == "learned"
        or (cfg.assignment_every > 0 and cfg.assignment_every % cfg.log_every == 0),
        f"assignment_every={cfg.assignment_every} is not a positive multiple of "
        f"log_every={cfg.log_every}: change one so that log_every divides it",
    )
    _need(
        math.isfinite(cfg.assignment_min_z) and cfg.assignment_min_z >= 0,
        f"assignment_min_z={cfg.assignment_min_z}: must be a finite number >= 0 (0: every "
        "assignment step applies its sort; 2: only a gain of two standard errors)",
    )
    _need(
        cfg.observer_iterations >= 0,
        f"observer_iterations={cfg.observer_iterations}: must be >= 0 (0: the paper's default)",
    )
    _need(
        cfg.observer_folds >= 2,
        f"observer_folds={cfg.observer_folds}: need at least 2 folds (5 is the paper's 80/20)",
    )
    _need(math.isfinite(cfg.learning_rate), f"learning_rate={cfg.learning_rate}: must be finite")
    _need(cfg.learning_rate > 0, f"learning_rate={cfg.learning_rate}: must be > 0")
    _need(
        cfg.curriculum_iterations >= 0,
        f"curriculum_iterations={cfg.curriculum_iterations}: must be >= 0 (0 turns it off)",
    )
    _need(cfg.devices >= 0, f"devices={cfg.devices}: use 0 (all devices) or a positive count")
    _need(
        cfg.population_size % cfg.devices == 0 if cfg.devices else True,
        f"devices={cfg.devices} does not divide population_size={cfg.population_size}: "
        "choose a count that divides it (or devices=0)",
    )
    _need(
        cfg.checkpoint_every >= 0 and cfg.checkpoint_every % cfg.log_every == 0,
        f"checkpoint_every={cfg.checkpoint_every}: must be 0 or a positive multiple of "
        f"log_every={cfg.log_every}",
    )
    for name in ("iterations", "curriculum_iterations"):
        value = getattr(cfg, name)
        _need(
            value % cfg.log_every == 0,
            f"{name}={value} is not a multiple of log_every={cfg.log_every}: "
            "change one so that log_every divides it",
        )


if __name__ == "__main__":
    print(config_markdown(), end="")
