"""What a distinguishable gesture costs on the bundled arm, against the noise floor of the energy.

A trajectory-reading receiver tells two gestures apart when their views differ by a few noise
standard deviations. This recipe linearises the arm at rest in plain C MuJoCo (float64): the
view v (joint positions over sigma_p and rotation vectors over sigma_r, T policy steps) as a
linear map G of the torque sequence u (T x nu, each held for k physics steps). In that regime a
gesture u reaches a separation d' = |G u| (in noise units) at the energy Phi = |u|^2 k dt
(``torque_sq``), so the cheapest gestures are the generalised eigenvectors of (G^T G, k dt I):
the m-th cheapest direction needs Phi_m = d'^2 k dt / s_m^2 (s_m: the m-th singular value of G).
Two facts follow and are printed:

- the energy of the cheapest gestures at d' = 3 (two gestures told apart 93% of the time)
  against the mean and the spread (std) of the energy that the paper's action noise alone
  costs (sigma_a = 0.3 in the command, Monte Carlo over C MuJoCo episodes of a zero command);
- +u and -u cost the same energy and are 2 d' apart, so in this regime the energy cannot
  separate the two intents of any such pair, whatever the training.

Usage:
    python eval/cheap_channels.py --out DIR [--arm arm4] [--episodes 400]

Writes ``DIR/cheap_channels.json`` (the figures, settings, command, provenance) and
``DIR/table.md``; an existing ``DIR`` is refused. Seconds on one CPU core.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def view_of(m, d, torques: np.ndarray, substeps: int, body_ids, sigma_pos, sigma_rot, push=None):
    """The noise-free view (T, J, 6) in noise units of a held torque sequence (T, nu)."""
    import mujoco

    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    out, energy = [], 0.0
    for t, tau in enumerate(torques):
        d.ctrl[:] = tau
        if push is not None:
            d.qfrc_applied[:] = push[t]
        for _ in range(substeps):
            mujoco.mj_step(m, d)
            energy += float(np.sum(d.actuator_force**2)) * m.opt.timestep
        mujoco.mj_kinematics(m, d)
        rot = np.zeros((len(body_ids), 3))
        for i, b in enumerate(body_ids):
            mujoco.mju_quat2Vel(rot[i], d.xquat[b], 1.0)
        out.append(np.concatenate([d.xpos[body_ids] / sigma_pos, rot / sigma_rot], axis=1))
    return np.asarray(out), energy


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="a new directory")
    parser.add_argument("--arm", default="arm4", help="bundled arm name or MJCF path")
    parser.add_argument("--episodes", type=int, default=400, help="Monte Carlo noise episodes")
    args = parser.parse_args(argv)
    if args.out.exists():
        sys.exit(f"cheap_channels: --out {str(args.out)!r} exists: choose a new directory")
    if args.episodes < 2:
        sys.exit(f"cheap_channels: --episodes {args.episodes}: use 2 or more")

    import mujoco

    from mjcomm import arm as A
    from mjcomm import checkpoint as ckpt
    from mjcomm import config as C

    cfg = C.Config()
    try:
        arm = A.load_arm(args.arm)
    except A.ArmError as e:
        sys.exit(f"cheap_channels: {e}")
    m = arm.mj_model
    d = mujoco.MjData(m)
    T, k, nu = cfg.horizon, cfg.substeps, arm.nu
    dt = m.opt.timestep
    body_ids = arm.joint_body_ids
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(nu)]
    half = 0.5 * (arm.ctrl_high - arm.ctrl_low)

    def view(u):
        return view_of(m, d, u, k, body_ids, cfg.sigma_pos, cfg.sigma_rot)[0].ravel()

    rest = view(np.zeros((T, nu)))
    h = 1e-4  # N m: deep in the linear regime (central differences)
    columns = []
    for i in range(T * nu):
        e = np.zeros(T * nu)
        e[i] = h
        columns.append((view(e.reshape(T, nu)) - view(-e.reshape(T, nu))) / (2 * h))
    gain = np.stack(columns, axis=1)  # (view, T * nu): noise units per N m
    s = np.linalg.svd(gain, compute_uv=False)
    dprime = 3.0
    cheapest = dprime**2 * k * dt / s**2  # Phi of the m-th cheapest direction at d' = 3

    # the cheapest single-actuator gesture: one actuator's torque held for the whole episode
    per_actuator = []
    for a in range(nu):
        u = np.zeros((T, nu))
        u[:, a] = 1.0
        response = gain @ u.ravel()  # per N m of held torque
        phi_unit = T * k * dt  # Phi of 1 N m held
        per_actuator.append(
            {
                "actuator": names[a],
                "energy_at_dprime_3": float(dprime**2 / np.sum(response**2) * phi_unit),
                "torque_at_dprime_3": float(dprime / np.linalg.norm(response)),
                "half_range": float(half[a]),
            }
        )
    per_actuator.sort(key=lambda r: r["energy_at_dprime_3"])

    # the energy floor of the paper's noise: a zero command with sigma_a in the command
    rng = np.random.default_rng(0)
    floor = []
    for _ in range(args.episodes):
        eps = cfg.sigma_action * rng.normal(size=(T, nu))
        floor.append(view_of(m, d, half * np.tanh(eps), k, body_ids, 1.0, 1.0)[1])
    floor = np.asarray(floor)
    # linearity check: a gesture along the cheapest direction at d' = 3 in the full model
    _, _, vt = np.linalg.svd(gain, full_matrices=False)
    u = vt[0] * np.sqrt(cheapest[0] / (k * dt))
    full_view, full_energy = view_of(m, d, u.reshape(T, nu), k, body_ids, 1.0, 1.0)
    reached = float(np.linalg.norm(view(u.reshape(T, nu)) - rest))
    reached_neg = float(np.linalg.norm(view(-u.reshape(T, nu)) - rest))
    neg_energy = view_of(m, d, -u.reshape(T, nu), k, body_ids, 1.0, 1.0)[1]

    result = {
        "arm": args.arm,
        "settings": {
            "horizon": T,
            "substeps": k,
            "sigma_pos": cfg.sigma_pos,
            "sigma_rot": cfg.sigma_rot,
            "sigma_action": cfg.sigma_action,
            "dprime": dprime,
            "episodes": args.episodes,
        },
        "energy_unit": A.energy_scale(arm, T, k),
        "noise_floor": {"mean": float(floor.mean()), "std": float(floor.std(ddof=1))},
        "cheapest_directions_energy_at_dprime_3": [float(x) for x in cheapest[:12]],
        "cheapest_direction_check": {
            "energy": full_energy,
            "energy_of_its_negative": neg_energy,
            "dprime_reached": reached,
            "dprime_reached_by_negative": reached_neg,
            "dprime_between_the_two": float(
                np.linalg.norm(view(u.reshape(T, nu)) - view(-u.reshape(T, nu)))
            ),
        },
        "per_actuator": per_actuator,
        "command": " ".join(["python eval/cheap_channels.py", *(argv or sys.argv[1:])]),
        "provenance": ckpt.provenance(),
    }
    del full_view
    args.out.mkdir(parents=True)
    ckpt.atomic_write_json(args.out / "cheap_channels.json", result)
    f = result["noise_floor"]
    chk = result["cheapest_direction_check"]
    lines = [
        f"Noise floor (sigma_a = {cfg.sigma_action} in the command, zero command, "
        f"{args.episodes} C MuJoCo episodes): Phi = {f['mean']:.2f} ± {f['std']:.2f} "
        f"(Phi_unit = {result['energy_unit']:.1f})",
        "",
        "Energy of the m-th cheapest gesture direction at d' = 3 (linearised at rest): "
        + ", ".join(f"{x:.3g}" for x in cheapest[:8]),
        "",
        f"Check in the full model: the cheapest direction at d' = 3 costs {chk['energy']:.3g} "
        f"and reaches d' = {chk['dprime_reached']:.2f}; its negative costs "
        f"{chk['energy_of_its_negative']:.3g}, reaches {chk['dprime_reached_by_negative']:.2f}, "
        f"and the two are d' = {chk['dprime_between_the_two']:.2f} apart.",
        "",
        "| actuator | Phi at d' = 3, held alone | torque (N m) | half range (N m) |",
        "| --- | --- | --- | --- |",
    ]
    for r in per_actuator:
        lines.append(
            f"| {r['actuator']} | {r['energy_at_dprime_3']:.3g} | {r['torque_at_dprime_3']:.3g} "
            f"| {r['half_range']:g} |"
        )
    text = "\n".join(lines)
    (args.out / "table.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
