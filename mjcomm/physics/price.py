"""The price of a visible message: what the cheapest gesture a receiver can tell from rest costs.

A receiver that reads the noisy view tells a gesture from rest when the two views differ by a few
standard deviations of everything that blurs them: the observation noise and the motion the
action noise causes. This module linearises the arm at rest in plain C MuJoCo (float64, central
differences): the view v (the rules' channels, each divided by its noise std, T policy steps) is
a linear map G of the torque sequence u (T x nu, each command held for k physics steps). In that
regime

- the action noise moves the view by G s (s: the torque noise, std ``half * sigma_a`` per
  actuator, in both of `mjcomm.core.config.ACTION_NOISES` near zero torque), so the view's noise
  covariance in noise units is C = I + G S G^T (S = diag(s^2));
- a gesture u reaches a separation d'(u)^2 = (G u)^T C^-1 (G u) from rest (equal-covariance
  Mahalanobis distance; two gestures d' = 3 apart are told apart 93% of the time);
- its energy is a quadratic form Phi(u) = u^T E u (`energy_metric`): E = k dt I for
  ``torque_sq`` (the motors' force is their command), E = K^T diag(I^2) K for ``kinematic``
  (K: the change of joint velocity in each policy step per unit of u, linearised the same way).

So the cheapest gestures are the generalised eigenvectors of (G^T C^-1 G, E), and the m-th
cheapest direction costs ``Phi_m = d'^2 / mu_m`` (mu_m: the m-th largest generalised eigenvalue;
``d'^2 k dt / mu_m`` of G^T C^-1 G for ``torque_sq``). `Price.energy` is Phi_1: the price of
the smallest visible message under the rules. With ``energy_unit = "visible"``
(`mjcomm.core.config.Config`) the game divides Phi by it, so lambda = 1 means "the cheapest
distinguishable gesture costs one nat".

Nothing here is traced: the price is a number of the rules, computed once per arm and setting.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import mujoco
import numpy as np

from mjcomm.physics.arm import Arm

VIEW_CHANNELS = {"positions_rotations": 6, "positions": 3, "mirror_invariant": 4}
"""The trajectory views and the channels each shows of a body per policy step (the one list of
views: `mjcomm.game.rules.observe` makes them)."""

VIEWS = tuple(VIEW_CHANNELS)
"""What a trajectory view shows of each articulated body: its position and rotation vector (the
paper's view), its position alone (what a camera sees of a symmetric link), or only what the arm's
mirror images and turns about the vertical share (`mjcomm.game.rules.mirror_invariant_view`:
reach, height and the unsigned horizontal and vertical parts of the rotation vector)."""

LINEAR_VIEWS = ("positions_rotations", "positions")
"""The views that are linear in the gesture near rest, so that `view_gain` applies."""

PRICE_VIEW = {
    "positions_rotations": "positions_rotations",
    "positions": "positions",
    "mirror_invariant": "positions_rotations",
}
"""The linear view whose price stands for each view's. ``mirror_invariant`` is even in the
gesture near rest (its linear gain is zero), and it is a function of the paper's view, so it tells
no gesture from rest better than that view does: the paper's view's price is a lower bound on its
own, and is the unit it is priced in."""

DPRIME = 3.0
"""The separation (in noise standard deviations) at which a gesture counts as visible."""


class Price(NamedTuple):
    """The price of visible messages under one set of rules.

    Attributes:
        energy: Phi_1, the energy (in the units of the energy kind) of the cheapest gesture
            that reaches d' = `DPRIME` from rest.
        directions: (M,) Phi_m of the M cheapest gesture directions, ascending (M = T * nu).
        observation_only: (M,) the same when only the observation noise counts (sigma_a = 0).
    """

    energy: float
    directions: np.ndarray
    observation_only: np.ndarray


def _held(
    m: mujoco.MjModel, d: mujoco.MjData, torques: np.ndarray, substeps: int, read: Callable
) -> np.ndarray:
    """``read(d)`` after each policy step of a held torque sequence (T, nu) from rest."""
    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    out = []
    for tau in torques:
        d.ctrl[:] = tau
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)
        out.append(read(d))
    return np.asarray(out)


def noise_free_view(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    torques: np.ndarray,
    substeps: int,
    body_ids: np.ndarray,
    scale: np.ndarray,
) -> np.ndarray:
    """The noise-free view (T, J, 6) of a held torque sequence (T, nu) from rest, each channel
    divided by ``scale`` (6,) (positions in metres, then rotation vectors in radians)."""

    def read(d):
        rot = np.zeros((len(body_ids), 3))
        for i, b in enumerate(body_ids):
            mujoco.mju_quat2Vel(rot[i], d.xquat[b], 1.0)
        return np.concatenate([d.xpos[body_ids], rot], axis=1) / scale

    return _held(m, d, torques, substeps, read)


def _central_jacobian(fn: Callable, n: int, horizon: int, step: float) -> np.ndarray:
    """(D, n) central-difference Jacobian of ``fn(torques (T, nu)) -> array`` at zero torque,
    columns as u.reshape(T * nu)."""
    columns = []
    for i in range(n):
        e = np.zeros(n)
        e[i] = step
        plus, minus = fn(e.reshape(horizon, -1)), fn(-e.reshape(horizon, -1))
        columns.append(((plus - minus) / (2 * step)).ravel())
    return np.stack(columns, axis=1)


def view_gain(
    arm: Arm,
    horizon: int,
    substeps: int,
    sigma_pos: float,
    sigma_rot: float,
    view: str = "positions_rotations",
    step: float = 1e-4,
) -> np.ndarray:
    """G: the view (in noise units) per N m of held torque, linearised at rest.

    Args:
        arm: the arm (its C model is simulated).
        horizon, substeps: T policy steps of k physics steps.
        sigma_pos, sigma_rot: the observation noise stds (metres, radians), both > 0.
        view: one of `LINEAR_VIEWS`.
        step: central-difference step, N m (deep in the linear regime).

    Returns:
        (D, T * nu) with D = T * J * 6 (or T * J * 3 for ``positions``), rows ordered as the
        game's flattened view, columns as u.reshape(T * nu).
    """
    if view not in LINEAR_VIEWS:
        raise ValueError(f"view {view!r} has no linear gain at rest: use one of {LINEAR_VIEWS}")
    m = arm.mj_model
    d = mujoco.MjData(m)
    scale = np.asarray([sigma_pos] * 3 + [sigma_rot] * 3, dtype=float)
    channels = slice(0, 6) if view == "positions_rotations" else slice(0, 3)

    def fn(torques):
        return noise_free_view(m, d, torques, substeps, arm.joint_body_ids, scale)[..., channels]

    return _central_jacobian(fn, horizon * arm.nu, horizon, step)


def energy_metric(
    arm: Arm, horizon: int, substeps: int, kind: str = "torque_sq", step: float = 1e-4
) -> np.ndarray:
    """E, (T * nu, T * nu): the energy Phi(u) = u^T E u of a held torque sequence u from rest,
    linearised at rest (exact for ``torque_sq``: E = k dt I).

    For ``kinematic``, E = K^T diag(I^2) K with K (T * nv, T * nu) the central-difference
    Jacobian of the change of joint velocity in each policy step (C MuJoCo, float64) and I
    `mjcomm.physics.arm.Arm.dof_inertia` repeated over the steps.

    Raises:
        ValueError: ``work`` (not quadratic in u: it has no price) or an unknown kind.
    """
    n = horizon * arm.nu
    if kind == "torque_sq":
        return substeps * arm.timestep * np.eye(n)
    if kind != "kinematic":
        raise ValueError(
            f"energy kind {kind!r} is not a quadratic form of the torques; the price of a "
            "visible message is defined for 'torque_sq' and 'kinematic'"
        )
    m = arm.mj_model
    d = mujoco.MjData(m)

    def change_of_velocity(torques):
        qvel = _held(m, d, torques, substeps, lambda d: d.qvel.copy())
        return np.diff(np.concatenate([np.zeros((1, m.nv)), qvel]), axis=0)

    k = _central_jacobian(change_of_velocity, n, horizon, step)
    weight = np.tile(arm.dof_inertia, horizon) ** 2
    return k.T @ (weight[:, None] * k)


def cheapest_gestures(
    gain: np.ndarray, torque_noise_std: np.ndarray, energy: float | np.ndarray, dprime: float
) -> np.ndarray:
    """Phi_m of the cheapest gesture directions at separation ``dprime``, ascending.

    Args:
        gain: (D, M) G, the view in noise units per unit of u.
        torque_noise_std: (M,) std of the action noise on each component of u (same units).
        energy: E, the energy's quadratic form: (M, M) positive definite, or a number c for
            E = c I (k dt for ``torque_sq``).
        dprime: the separation from rest, in noise standard deviations.

    Returns:
        (M,) ``dprime^2 / mu_m`` for the generalised eigenvalues mu_m of
        (G^T (I + G S G^T)^-1 G, E) in descending order (inf where mu_m = 0).
    """
    g = np.asarray(gain, dtype=float)
    s2 = np.asarray(torque_noise_std, dtype=float) ** 2
    cov = np.eye(g.shape[0]) + (g * s2) @ g.T
    info = g.T @ np.linalg.solve(cov, g)
    e = np.asarray(energy, dtype=float)
    e = e * np.eye(g.shape[1]) if e.ndim == 0 else 0.5 * (e + e.T)
    whiten = np.linalg.inv(np.linalg.cholesky(e))  # E = L L^T; mu: eigenvalues of L^-1 A L^-T
    info = whiten @ info @ whiten.T
    mu = np.sort(np.linalg.eigvalsh(0.5 * (info + info.T)))[::-1]
    with np.errstate(divide="ignore"):
        return np.where(mu > 0, dprime**2 / np.maximum(mu, 1e-300), np.inf)


def torque_noise_std(arm: Arm, sigma_action: float, horizon: int) -> np.ndarray:
    """(T * nu,) the action noise's std on each held torque, N m: sigma_a times each actuator's
    half range (the disturbance's scale, and the command noise's slope through the squash at
    zero torque), repeated over the T policy steps."""
    half = 0.5 * (np.asarray(arm.ctrl_high) - np.asarray(arm.ctrl_low))
    return np.tile(sigma_action * half, horizon)


@functools.lru_cache(maxsize=64)
def _price(
    arm: Arm,
    horizon: int,
    substeps: int,
    sigma_pos: float,
    sigma_rot: float,
    sigma_action: float,
    view: str,
    dprime: float,
    energy_kind: str,
) -> Price:
    gain = view_gain(arm, horizon, substeps, sigma_pos, sigma_rot, view)
    metric = energy_metric(arm, horizon, substeps, energy_kind)
    noise = torque_noise_std(arm, sigma_action, horizon)
    directions = cheapest_gestures(gain, noise, metric, dprime)
    observation_only = cheapest_gestures(gain, 0 * noise, metric, dprime)
    return Price(float(directions[0]), directions, observation_only)


def message_price(
    arm: Arm,
    horizon: int,
    substeps: int,
    sigma_pos: float,
    sigma_rot: float,
    sigma_action: float,
    view: str = "positions_rotations",
    dprime: float = DPRIME,
    energy_kind: str = "torque_sq",
) -> Price:
    """The price of a visible message on ``arm`` under these rules (cached per setting).

    Args:
        arm: the arm.
        horizon, substeps: T and k.
        sigma_pos, sigma_rot: observation noise stds (> 0; ``sigma_rot`` unused for
            ``view = "positions"``).
        sigma_action: the action noise's sigma_a (0: observation noise alone).
        view: one of `VIEWS`; priced as `PRICE_VIEW` says.
        dprime: the separation that counts as visible.
        energy_kind: ``torque_sq`` or ``kinematic`` (`energy_metric`).

    Returns:
        a `Price`; ``Price.energy`` in the units of the energy kind.
    """
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}: use one of {VIEWS}")
    view = PRICE_VIEW[view]
    rot = sigma_rot if view == "positions_rotations" else 1.0
    return _price(
        arm,
        horizon,
        substeps,
        float(sigma_pos),
        float(rot),
        float(sigma_action),
        view,
        dprime,
        energy_kind,
    )


def pairing_bound(probs: np.ndarray) -> float:
    """The best accuracy an observer of the energy alone reaches when a sender puts its intents
    on energy levels of two each, as a cost-minimising sender under an energy even in u does
    (+u and -u cost the same and are equally far from rest): the most frequent intent at rest
    (a level of its own), then the others in order of frequency, two to a level; the observer
    guesses the more frequent intent of each level.

    Args:
        probs: (N,) intent probabilities in descending order.

    Returns:
        sum of the probability of intent 0 and of intents 1, 3, 5, ... (the first of each pair).
    """
    p = np.asarray(probs, dtype=float)
    if np.any(np.diff(p) > 0):
        raise ValueError("probs must be in descending order (the most frequent intent first)")
    return float(p[0] + p[1::2].sum())
