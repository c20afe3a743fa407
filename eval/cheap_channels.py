"""The price of a visible message under each set of rules, against the energy penalty's scale.

For each rules variant (arm x energy kind x view) this recipe computes, with `mjcomm.physics.price`
(C MuJoCo, float64, linearised at rest), the energy of the cheapest gestures a receiver tells from
rest at d' = 3, counting the observation noise alone and then the action noise's spread as well
(sigma_a of the shipped rules, as the motion it causes). It prints each price as the energy term
lambda * Phi / Phi_unit in nats under the shipped unit (full torque for the episode, lambda =
0.5), which is what the penalty makes a sender pay for the smallest visible message; with
``energy_unit = "visible"`` that term is lambda by definition. Also:

- which single actuator, held for the whole episode, is cheapest to see (the twist hinges on
  arm4), and a check of the linearisation in the full nonlinear model: the cheapest direction
  at its price reaches d' = 3 from rest, and so does its negative, at the same energy;
- the pairing bound (`mjcomm.physics.price.pairing_bound`): +u and -u cost the same energy, so an
  energy-minimising sender can put two intents on each energy level, and an observer of the
  energy alone then does no better than this, for Zipf intents at N = 2, 5, 10;
- the energy floor of the paper's command noise (zero command, sigma_a in the command): the
  energy's own spread, which an energy observer must read the intent through.

Usage:
    python eval/cheap_channels.py --out DIR [--arms arm4 arm4_notwist] [--episodes 400]

Writes ``DIR/cheap_channels.json`` (the figures, settings, command, provenance) and
``DIR/table.md``; an existing ``DIR`` is refused. Seconds on one CPU core.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

KINDS = ("torque_sq", "kinematic")
"""The energy kinds that have a price (quadratic in the torques;
`mjcomm.physics.price.energy_metric`): sum tau^2 dt (N^2 m^2 s) and the paper's sum (I d omega)^2
((N m s)^2)."""


def _finite(x: float) -> float | None:
    """``x``, or None where no gesture is visible (an infinite price; JSON has no infinity)."""
    return float(x) if np.isfinite(x) else None


def _fmt(x: float | None, spec: str) -> str:
    return "none visible" if x is None else format(x, spec)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="a new directory")
    parser.add_argument(
        "--arms",
        nargs="+",
        default=["arm4", "arm4_notwist"],
        help="bundled arm names or MJCF paths",
    )
    parser.add_argument("--episodes", type=int, default=400, help="Monte Carlo noise episodes")
    args = parser.parse_args(argv)
    from mjcomm.core.programs import enable_compilation_cache

    enable_compilation_cache()  # as the mjcomm commands: a resumed call loads its compiles
    if args.out.exists():
        sys.exit(f"cheap_channels: --out {str(args.out)!r} exists: choose a new directory")
    if args.episodes < 2:
        sys.exit(f"cheap_channels: --episodes {args.episodes}: use 2 or more")

    import mujoco

    from mjcomm.core import checkpoint as ckpt
    from mjcomm.core import config as C
    from mjcomm.core.intents import intent_probs
    from mjcomm.physics import arm as A
    from mjcomm.physics import energy as E
    from mjcomm.physics import price as P

    cfg = C.Config()
    T, k = cfg.horizon, cfg.substeps
    lam = 0.5  # the paper's lambda
    arms = {}
    for name in args.arms:
        try:
            arms[name] = A.load_arm(name)
        except A.ArmError as e:
            sys.exit(f"cheap_channels: {e}")

    variants, per_actuator, checks = [], {}, {}
    for name, arm in arms.items():
        # (the mirror-invariant view is priced as the paper's: price.PRICE_VIEW)
        for kind, view in itertools.product(KINDS, P.LINEAR_VIEWS):
            unit = E.energy_scale(arm, T, k, kind)
            price = P.message_price(
                arm, T, k, cfg.sigma_pos, cfg.sigma_rot, cfg.sigma_action, view, energy_kind=kind
            )
            variants.append(
                {
                    "arm": name,
                    "energy_kind": kind,
                    "view": view,
                    "actuators": arm.nu,
                    "energy_unit_full_torque": unit,
                    "price_observation_noise": _finite(price.observation_only[0]),
                    "price": _finite(price.energy),
                    "cheapest_directions": [_finite(x) for x in price.directions[:6]],
                    "nats_at_paper_lambda": _finite(lam * price.energy / unit),
                    "nats_at_paper_lambda_observation_noise": _finite(
                        lam * price.observation_only[0] / unit
                    ),
                }
            )
        # which actuator is cheapest to see, held alone, and the full-model check (paper's view)
        m, d = arm.mj_model, mujoco.MjData(arm.mj_model)
        gain = P.view_gain(arm, T, k, cfg.sigma_pos, cfg.sigma_rot)
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(arm.nu)]
        rows = []
        for a in range(arm.nu):
            u = np.zeros((T, arm.nu))
            u[:, a] = 1.0
            response = gain @ u.ravel()  # noise units per N m held
            rows.append(
                {
                    "actuator": names[a],
                    "energy_at_dprime_3": float(
                        P.DPRIME**2 / np.sum(response**2) * T * k * arm.timestep
                    ),
                    "torque_at_dprime_3": float(P.DPRIME / np.linalg.norm(response)),
                    "half_range": float(0.5 * (arm.ctrl_high[a] - arm.ctrl_low[a])),
                }
            )
        per_actuator[name] = sorted(rows, key=lambda r: r["energy_at_dprime_3"])
        _, _, vt = np.linalg.svd(gain, full_matrices=False)
        price0 = P.message_price(arm, T, k, cfg.sigma_pos, cfg.sigma_rot, 0.0)
        u = vt[0] * np.sqrt(price0.energy / (k * arm.timestep))
        scale = np.asarray([cfg.sigma_pos] * 3 + [cfg.sigma_rot] * 3)

        def sep(torques, m=m, d=d, arm=arm, scale=scale):
            view = P.noise_free_view(m, d, torques.reshape(T, -1), k, arm.joint_body_ids, scale)
            zero = 0 * torques.reshape(T, -1)
            rest = P.noise_free_view(m, d, zero, k, arm.joint_body_ids, scale)
            return view, float(np.linalg.norm(view - rest))

        (plus, reached), (minus, reached_neg) = sep(u), sep(-u)
        checks[name] = {
            "price_observation_noise": price0.energy,
            "energy": float(np.sum(u**2) * k * arm.timestep),
            "dprime_reached": reached,
            "dprime_reached_by_negative": reached_neg,
            "dprime_between_the_two": float(np.linalg.norm(plus - minus)),
        }

    bounds = {
        str(n): {
            "pairing_bound": P.pairing_bound(intent_probs(n, "zipf", 1.0)),
            "majority": float(intent_probs(n, "zipf", 1.0)[0]),
        }
        for n in (2, 5, 10)
    }

    # the energy floor of the paper's command noise on the first arm
    first = next(iter(arms.values()))
    m, d = first.mj_model, mujoco.MjData(first.mj_model)
    half = 0.5 * (first.ctrl_high - first.ctrl_low)
    rng = np.random.default_rng(0)
    floor = []
    for _ in range(args.episodes):
        eps = cfg.sigma_action * rng.normal(size=(T, first.nu))
        mujoco.mj_resetData(m, d)
        mujoco.mj_forward(m, d)
        phi = 0.0
        for tau in half * np.tanh(eps):
            d.ctrl[:] = tau
            for _ in range(k):
                mujoco.mj_step(m, d)
                phi += float(np.sum(d.actuator_force**2)) * m.opt.timestep
        floor.append(phi)
    floor = np.asarray(floor)

    result = {
        "settings": {
            "horizon": T,
            "substeps": k,
            "sigma_pos": cfg.sigma_pos,
            "sigma_rot": cfg.sigma_rot,
            "sigma_action": cfg.sigma_action,
            "dprime": P.DPRIME,
            "lambda": lam,
            "episodes": args.episodes,
        },
        "variants": variants,
        "per_actuator": per_actuator,
        "cheapest_direction_check": checks,
        "pairing_bound": bounds,
        "command_noise_floor": {
            "arm": next(iter(arms)),
            "mean": float(floor.mean()),
            "std": float(floor.std(ddof=1)),
        },
        "command": " ".join(["python eval/cheap_channels.py", *(argv or sys.argv[1:])]),
        "provenance": ckpt.provenance(),
    }
    args.out.mkdir(parents=True)
    ckpt.atomic_write_json(args.out / "cheap_channels.json", result)
    text = format_table(result)
    (args.out / "table.md").write_text(text + "\n")
    print(text)


def format_table(result: dict) -> str:
    """table.md of a cheap_channels.json."""
    s = result["settings"]
    lines = [
        f"The price of a visible message: the energy (torque_sq: sum tau^2 dt, N^2 m^2 s; "
        f"kinematic: the paper's sum (I d omega)^2, (N m s)^2) of the cheapest "
        f"gesture a receiver tells from rest at d' = {s['dprime']:g} (T = {s['horizon']}, "
        f"k = {s['substeps']}, sigma_p = {s['sigma_pos']}, sigma_r = {s['sigma_rot']}, "
        f"sigma_a = {s['sigma_action']}), and the energy term it costs under the shipped unit "
        f"(full torque for the episode) at lambda = {s['lambda']:g}.",
        "",
        "| arm | energy | view | Phi_unit (full torque) | price, observation noise | price, with "
        "the action noise | nats at lambda = 0.5 | next cheapest directions |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for v in result["variants"]:
        nxt = ", ".join(_fmt(x, ".3g") for x in v["cheapest_directions"][1:4])
        lines.append(
            f"| {v['arm']} | {v['energy_kind']} | {v['view']} | "
            f"{v['energy_unit_full_torque']:.3g} | "
            f"{_fmt(v['price_observation_noise'], '.3g')} | {_fmt(v['price'], '.3g')} | "
            f"{_fmt(v['nats_at_paper_lambda'], '.2g')} | {nxt} |"
        )
    lines += [
        "",
        "With energy_unit = 'visible' the price (with the action noise) is Phi_unit, so the "
        "smallest visible message costs lambda nats.",
        "",
        "Pairing bound (+u and -u cost the same): the best accuracy of an observer of the energy "
        "alone when intents share energy levels two by two (Zipf intents):",
        "",
        "| N | majority | pairing bound |",
        "| --- | --- | --- |",
    ]
    for n, b in result["pairing_bound"].items():
        lines.append(f"| {n} | {b['majority']:.3f} | {b['pairing_bound']:.3f} |")
    f = result["command_noise_floor"]
    lines += [
        "",
        f"Energy floor of the paper's command noise ({f['arm']}, zero command, sigma_a = "
        f"{s['sigma_action']} in the command, {s['episodes']} C MuJoCo episodes): Phi = "
        f"{f['mean']:.2f} ± {f['std']:.2f}.",
    ]
    for name, chk in result["cheapest_direction_check"].items():
        lines += [
            "",
            f"{name}, check in the full model (positions and rotations, observation noise): the "
            f"cheapest direction at its price {chk['price_observation_noise']:.3g} reaches "
            f"d' = {chk['dprime_reached']:.2f}; its negative reaches "
            f"{chk['dprime_reached_by_negative']:.2f} at the same energy, and the two are "
            f"d' = {chk['dprime_between_the_two']:.2f} apart.",
            "",
            "| actuator held alone | Phi at d' = 3 | torque (N m) | half range (N m) |",
            "| --- | --- | --- | --- |",
        ]
        for r in result["per_actuator"][name]:
            lines.append(
                f"| {r['actuator']} | {r['energy_at_dprime_3']:.3g} | "
                f"{r['torque_at_dprime_3']:.3g} | {r['half_range']:g} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
