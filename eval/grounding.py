"""Where the physics grounds the protocol: controlled studies of the embodied game, each one grid.

Every study trains its variants as one grid (`mjcomm.training.grid`: one compiled program, the runs
differing only in condition keys), evaluates them as `mjcomm eval` does and writes one table.
Everything not named by a study or a scale is the paper's setting (Zipf intents, lambda = 0.5,
T = 5, k = 6, sigma_a = 0.3, sigma_p = 2 ft, sigma_r = 0.4, 3-layer MLPs of 128).

Studies:

- ``noise``: why the energy carries no intent. N = 5, action noise in the command (the paper's
  method: the motors exert it, the energy charges it, tanh saturation removes it) or as a joint
  disturbance beside the motors (`Config.action_noise`), receivers reading the trajectory or
  the energy, with and without the frequency curriculum (`Config.intent_curriculum`).
- ``map``: the grounding map. lambda in {0.02, 0.1, 0.5, 2} x sigma_a in {0.1, 0.3, 1} at
  N = 2 and N = 5, trajectory-reading receivers, with the action noise given by ``--set
  action_noise=...`` (default: the paper's, in the command); writes ``map.png``.
- ``method``: the frequency-ordered method beside the paper's at N = 2, 5 and 10, receivers
  reading the trajectory or the energy; each variant with ``--seeds`` independent populations
  (mean and std over them).
- ``rules``: energy that matters when receivers watch. The energy in the unit of the price of a
  visible message (``energy_unit = "visible"``, `mjcomm.physics.price`: lambda = 1 makes the
  cheapest gesture a receiver tells from rest cost one nat), lambda in {0.01, 0.1, 1, 10}, at N = 2
  and 5, trajectory receivers, trained with the project's method (frequency curriculum +
  disturbance noise) and the paper's. The arm and the view are experiment keys (one grid
  each): pick them with ``--set arm=arm4_notwist`` and ``--set view=positions``.

Per run the table gives SP, CP (mean, jackknife s.e.m.), the external observers' accuracy on
held-out senders (trained on the other folds' senders, reading the energy or the trajectory),
the frequency-energy Spearman (mean over pairs; +1: the most frequent intent is the cheapest)
and the mean energy per intent.

Usage:
    python eval/grounding.py --study {noise,map,method,rules} --out DIR
        [--scale cpu|cpu_learn|gpu]
        [--seeds S] [--set key=value ...] [--resume]

``--scale cpu`` (the default; the noise study takes about 5 minutes on 2 CPU cores) shows only
that the recipe runs, nothing is learnt at that scale; ``--scale cpu_learn`` is the smallest at
which pairs learn (3 pairs, batch 64, 200 iterations: the quickstart's sizes; the rules study
takes about 25 minutes on 2 CPU cores); ``--scale gpu`` is the scale of the committed GPU
results (5 pairs, batch 512).
Training checkpoints every 250 iterations; ``--resume`` goes on from the last checkpoint (and
evaluates only runs without an eval.json). ``--runs-per-grid K`` trains the variants as grids
of at most K runs, one after the other (``DIR/grid0``, ``DIR/grid1``, ...): on 2 CPU cores
with jaxlib 0.10, the rules study at ``--scale cpu_learn`` stalled for good in XLA:CPU at its
first chunk (0% CPU, every thread waiting) as one grid of 16 runs and as one of 8, and ran
through as grids of 4 (``--runs-per-grid 4``, the documented command). It writes
``DIR/runs/NAME`` per run, ``DIR/grid`` (or ``DIR/grid0``, ...), ``DIR/grounding.json`` (rows,
settings, command, provenance) and ``DIR/table.md``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

PAPER = dict(
    distribution="zipf", energy_weight=0.5, receiver_input="trajectory", action_noise="command"
)

SCALES = {
    "cpu": dict(
        population_size=2,
        batch_size=32,
        hidden_size=64,
        iterations=50,
        learning_rate=0.003,
        log_every=25,
        eval_batch_size=256,
        observer_iterations=100,
        observer_batch_size=32,
    ),
    "cpu_learn": dict(
        population_size=3,
        batch_size=64,
        hidden_size=64,
        iterations=200,
        learning_rate=0.003,
        log_every=25,
        eval_batch_size=512,
        observer_iterations=150,
        observer_batch_size=128,
    ),
    "gpu": dict(
        population_size=5,
        batch_size=512,
        iterations=1500,
        log_every=50,
        eval_batch_size=2048,
        observer_batch_size=512,
        linalg="fused_batch_last",
    ),
}
"""Settings of each scale; everything else is the paper's (`mjcomm.core.config.Config` defaults)."""

MAP_LAMBDAS = (0.02, 0.1, 0.5, 2.0)
RULES_LAMBDAS = (0.01, 0.1, 1.0, 10.0)
"""lambda of the rules study, in the unit of the price of a visible message."""
MAP_SIGMAS = (0.1, 0.3, 1.0)


def _method(noise: str, curriculum: str, **keys: str) -> dict:
    """A method's config keys: its noise, curriculum, weighting and other-play always (the
    last two at `mjcomm.core.config.Config`'s defaults unless ``keys`` names them), and any
    other key of ``keys`` only where it differs from its default, so that the experiment keys
    (the assignment: one grid's runs share it) stay out of the methods that leave them alone."""
    from mjcomm.core.config import Config

    default = Config()
    out = dict(
        action_noise=noise,
        intent_curriculum=curriculum,
        intent_weighting=keys.pop("intent_weighting", default.intent_weighting),
        other_play=keys.pop("other_play", default.other_play),
    )
    return dict(out, **{k: v for k, v in keys.items() if v != getattr(default, k)})


ANNEAL_FROM = 0.01
"""The energy schedule's start (`energy_anneal_from`, in the visible unit): the smallest lambda
of `RULES_LAMBDAS`, at which pairs of the project's method speak at every N on the GPU."""

METHODS = {
    "paper": _method("command", "none"),
    "disturbance": _method("disturbance", "none"),
    "frequency": _method("command", "frequency"),
    "frequency_disturbance": _method("disturbance", "frequency"),
    "balanced_disturbance": _method("disturbance", "none", intent_weighting="balanced"),
    "balanced_frequency_disturbance": _method(
        "disturbance", "frequency", intent_weighting="balanced"
    ),
    "mirror_frequency_disturbance": _method("disturbance", "frequency", other_play="mirror"),
    "rarest_first_disturbance": _method("disturbance", "rarest_first"),
    "sorted_frequency_disturbance": _method("disturbance", "frequency", intent_assignment="sorted"),
    "sorted_disturbance": _method("disturbance", "none", intent_assignment="sorted"),
    "energy_sorted_frequency_disturbance": _method(
        "disturbance", "frequency", intent_assignment="energy_sorted"
    ),
    "newest_frequency_disturbance": _method("disturbance", "frequency", curriculum_credit="newest"),
    "annealed_mirror_frequency_disturbance": _method(
        "disturbance", "frequency", other_play="mirror", energy_anneal_from=ANNEAL_FROM
    ),
}
"""The training methods compared: the paper's, each of the two changes alone, both, each
with the intents balanced in the cross-entropy (``intent_weighting = 'balanced'``), and the
project's method with other-play over the arm's mirror images (``other_play = 'mirror'``), and
with the curriculum reversed, the most frequent intent entering last (``intent_curriculum =
'rarest_first'``), and with each pair's messages sorted onto the intents every 50 iterations by
their cost in the loss (``intent_assignment = 'sorted'``, with and without the curriculum) or
by their energy alone (``'energy_sorted'``), and with each stage's newcomer alone moving the
sender for the first half of its stage (``curriculum_credit = 'newest'``), and with other-play and
lambda rising from `ANNEAL_FROM` to the run's own over the first half of protocol training
(``energy_anneal_from``, an energy schedule); the assignment is an
experiment key, so a study runs each of these on its own. The
noise and method studies default to the first four."""
FIRST_METHODS = tuple(METHODS)[:4]


DEFAULT_N = {"noise": (5,), "map": (2, 5), "method": (2, 5, 10), "rules": (2, 5)}
"""The N values of each study unless ``--n-intents`` says otherwise (noise and method)."""


def variants(
    study: str,
    methods: tuple[str, ...] = FIRST_METHODS,
    n_values: tuple[int, ...] | None = None,
    lambdas: tuple[float, ...] | None = None,
) -> dict[str, dict]:
    """{variant name: config overrides} of a study (before the scale and ``--set``); the
    ``noise`` and ``method`` studies train ``methods`` at each N of ``n_values`` (default
    `DEFAULT_N`; names carry the N only when there are several), the ``rules`` study at each
    lambda of ``lambdas`` too (default `RULES_LAMBDAS`)."""
    n_values = n_values or DEFAULT_N[study]
    if study == "noise":
        out = {}
        for m, n, kind in itertools.product(methods, n_values, ("trajectory", "energy")):
            tag = f"_n{n}" if len(n_values) > 1 else ""
            out[f"{m}{tag}_{kind}"] = dict(PAPER, n_intents=n, receiver_input=kind, **METHODS[m])
        return out
    if study == "map":
        return {
            f"n{n}_lam{lam:g}_sa{sa:g}": dict(
                PAPER, n_intents=n, energy_weight=lam, sigma_action=sa
            )
            for n, lam, sa in itertools.product((2, 5), MAP_LAMBDAS, MAP_SIGMAS)
        }
    if study == "rules":
        return {
            f"{m}_n{n}_lam{lam:g}": dict(
                PAPER, n_intents=n, energy_weight=lam, energy_unit="visible", **METHODS[m]
            )
            for m, n, lam in itertools.product(methods, n_values, lambdas or RULES_LAMBDAS)
        }
    if study == "method":
        out = {}
        for m, n, kind in itertools.product(methods, n_values, ("trajectory", "energy")):
            out[f"{m}_n{n}_{kind}"] = dict(PAPER, n_intents=n, receiver_input=kind, **METHODS[m])
        return out
    raise ValueError(study)


STUDIES = ("noise", "map", "method", "rules")
RULES_METHODS = ("frequency_disturbance", "paper")
"""The rules study's default methods: the project's best and the paper's."""


def row(name: str, variant: str, cfg, ev: dict, summary: dict | None = None) -> dict:
    """One table row from a run's config, eval.json and summary.json."""
    summary = summary or {}
    energy = np.asarray(ev["energy"]["mean"], dtype=float)  # (P, N)
    return {
        "run": name,
        "variant": variant,
        "seed": cfg.seed,
        "n_intents": cfg.n_intents,
        "receiver_input": cfg.receiver_input,
        "action_noise": cfg.action_noise,
        "intent_curriculum": cfg.intent_curriculum,
        "intent_weighting": cfg.intent_weighting,
        "other_play": cfg.other_play,
        "intent_assignment": cfg.intent_assignment,
        "assignment_min_z": cfg.assignment_min_z,
        "curriculum_credit": cfg.curriculum_credit,
        "energy_weight": cfg.energy_weight,
        "energy_anneal_from": cfg.energy_anneal_from,
        "energy_anneal_fraction": cfg.energy_anneal_fraction,
        "energy_unit": cfg.energy_unit,
        "negative_torque_cost": cfg.negative_torque_cost,
        "start_pose": cfg.start_pose,
        "penalty_unit": summary.get("energy_unit"),
        "arm": cfg.arm,
        "view": cfg.view,
        "sigma_action": cfg.sigma_action,
        "majority": round(float(ev["majority_baseline"]), 3),
        "sp": round(float(ev["sp_mean"]), 3),
        "cp": round(float(ev["cp_mean"]), 3),
        "cp_sem": round(float(ev["cp_sem"]), 3),
        "observer_energy": round(float(ev["observer"]["energy"]["final_mean"]), 3),
        "observer_trajectory": round(float(ev["observer"]["trajectory"]["final_mean"]), 3),
        "spearman": round(float(ev["energy"]["spearman_mean"]), 3),
        "pairs_spearman_ge_0.9": int(np.sum(np.asarray(ev["energy"]["spearman"]) >= 0.9)),
        "energy_per_intent": np.round(energy.mean(axis=0), 2).tolist(),
        # per pair: who reads whom (sender i, receiver j) and each pair's own energies
        "accuracy_matrix": np.round(np.asarray(ev["accuracy_matrix"], float), 3).tolist(),
        "energy_per_pair": np.round(energy, 2).tolist(),
    }


COLUMNS = ("sp", "cp", "observer_energy", "observer_trajectory", "spearman")


def aggregate(rows: list[dict]) -> list[dict]:
    """Rows of one variant over its seeds: mean and std (ddof 0 for one seed) of each column."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["variant"], []).append(r)
    out = []
    for _variant, rs in by.items():
        agg = {k: rs[0][k] for k in ("variant", "n_intents", "receiver_input", "majority")}
        agg["seeds"] = len(rs)
        for col in COLUMNS:
            values = np.asarray([r[col] for r in rs], dtype=float)
            agg[col] = round(float(values.mean()), 3)
            agg[col + "_std"] = round(float(values.std(ddof=1) if len(rs) > 1 else 0.0), 3)
        out.append(agg)
    return out


def table(rows: list[dict], seeds: int) -> str:
    """Markdown: one row per run (one seed) or per variant (mean +- std over the seeds)."""
    if seeds == 1:
        head = (
            "| run | N | majority | SP | CP (sem) | observer: energy | observer: trajectory "
            "| Spearman | pairs >= 0.9 | energy per intent |"
        )
        lines = [head, "|" + " --- |" * 10]
        for r in rows:
            energy = ", ".join(f"{e:.1f}" for e in r["energy_per_intent"])
            lines.append(
                f"| {r['run']} | {r['n_intents']} | {r['majority']:.3f} | {r['sp']:.3f} | "
                f"{r['cp']:.3f} ({r['cp_sem']:.3f}) | {r['observer_energy']:.3f} | "
                f"{r['observer_trajectory']:.3f} | {r['spearman']:+.2f} | "
                f"{r['pairs_spearman_ge_0.9']} | {energy} |"
            )
        return "\n".join(lines)
    lines = [
        f"| variant | N | majority | SP | CP | observer: energy | observer: trajectory | "
        f"Spearman |  (mean ± std over {seeds} populations) |",
        "|" + " --- |" * 9,
    ]
    for a in aggregate(rows):
        cells = " | ".join(f"{a[c]:.3f} ± {a[c + '_std']:.3f}" for c in COLUMNS)
        lines.append(f"| {a['variant']} | {a['n_intents']} | {a['majority']:.3f} | {cells} | |")
    return "\n".join(lines)


def rules_table(rows: list[dict]) -> str:
    """Markdown of the rules study: per method, N and lambda (in the price unit), the figures and
    the energy per intent in units of the price of a visible message, with the pairing bound
    (`mjcomm.physics.price.pairing_bound`) beside the energy observer."""
    from mjcomm.core.intents import intent_probs
    from mjcomm.physics.price import pairing_bound

    arm, view = rows[0]["arm"], rows[0]["view"]
    lines = [
        f"arm {arm}, view {view}; Phi_unit = the price of a visible message "
        f"({rows[0]['penalty_unit']:.3g} at sigma_a = {rows[0]['sigma_action']:g}); "
        "energy per intent in that unit (1 = the cheapest gesture seen from rest at d' = 3).",
        "",
        "| method | N | lambda | majority | SP | CP (sem) | observer: energy (bound) | "
        "observer: trajectory | Spearman | energy per intent / Phi_unit |",
        "|" + " --- |" * 10,
    ]
    for r in rows:
        bound = pairing_bound(intent_probs(r["n_intents"], "zipf", 1.0))
        energy = ", ".join(f"{e / r['penalty_unit']:.2g}" for e in r["energy_per_intent"])
        lines.append(
            f"| {method_of(r)} | {r['n_intents']} | {r['energy_weight']:g} | "
            f"{r['majority']:.3f} | {r['sp']:.3f} | {r['cp']:.3f} ({r['cp_sem']:.3f}) | "
            f"{r['observer_energy']:.3f} ({bound:.3f}) | {r['observer_trajectory']:.3f} | "
            f"{r['spearman']:+.2f} | {energy} |"
        )
    return "\n".join(lines)


METHOD_KEY_DEFAULTS = {
    "intent_weighting": "prior",
    "other_play": "none",
    "intent_assignment": "learned",
    "curriculum_credit": "all",
    "energy_anneal_from": 0.0,
    "assignment_min_z": 0.0,
}
"""The method keys a row written before they existed trained with (and `_method` leaves out
where they take these values)."""


def method_of(row: dict) -> str:
    """The `METHODS` name of a row's training (action noise, intent curriculum, weighting,
    other-play, assignment, credit and energy schedule; `METHOD_KEY_DEFAULTS` where the row
    lacks a key). A row whose method a study's ``--set`` changed (e.g. other_play=mirror on the
    rules methods) is named after the closest method with what differs from it: 'paper +
    other_play=mirror'."""
    ours = {
        "action_noise": row["action_noise"],
        "intent_curriculum": row["intent_curriculum"],
        **{k: row.get(k, v) for k, v in METHOD_KEY_DEFAULTS.items()},
    }

    def differing(over: dict) -> list[str]:
        theirs = {**METHOD_KEY_DEFAULTS, **over}
        return [f"{k}={v}" for k, v in sorted(ours.items()) if theirs.get(k) != v]

    name, over = min(METHODS.items(), key=lambda item: len(differing(item[1])))
    return " + ".join([name, *differing(over)])


def beside_paper(rows: list[dict]) -> str:
    """Markdown: the external observer on held-out senders, per N and training input, beside
    the paper's figure (no torque curriculum) and per method (mean ± std over populations)."""
    from mjcomm.evaluation.paper import PAPER as FIGURES

    cells: dict = {}
    for r in rows:
        method = method_of(r)
        key = (r["n_intents"], r["receiver_input"])
        for obs in ("energy", "trajectory"):
            cells.setdefault(key + (obs,), {}).setdefault(method, []).append(r[f"observer_{obs}"])
    methods = list(dict.fromkeys(method_of(r) for r in rows))
    lines = [
        "| N | receivers trained on | observer reads | majority | paper | "
        + " | ".join(f"mjcomm: {m}" for m in methods)
        + " |",
        "|" + " --- |" * (5 + len(methods)),
    ]
    majority = {r["n_intents"]: r["majority"] for r in rows}
    for (n, kind, obs), by in sorted(cells.items()):
        paper = FIGURES.get((n, False), {}).get(kind, {}).get(obs)
        vals = []
        for m in methods:
            v = np.asarray(by.get(m, []), dtype=float)
            vals.append(
                f"{v.mean():.3f} ± {v.std(ddof=1) if v.size > 1 else 0:.3f}" if v.size else "-"
            )
        lines.append(
            f"| {n} | {kind} | {obs} | {majority[n]:.3f} | "
            + ("-" if paper is None else f"{paper:.3f}")
            + " | "
            + " | ".join(vals)
            + " |"
        )
    return "\n".join(lines)


def map_figure(rows: list[dict], path: Path) -> None:
    """Heatmaps over (sigma_a, lambda) of each column, one row of panels per N."""
    from mjcomm.viz.plots import _pyplot, _save

    plt = _pyplot()
    ns = sorted({r["n_intents"] for r in rows})
    cols = ("sp", "cp", "observer_energy", "spearman")
    fig, axes = plt.subplots(len(ns), len(cols), figsize=(3.6 * len(cols), 3.0 * len(ns)))
    axes = np.atleast_2d(axes)
    lams = sorted({r["energy_weight"] for r in rows})
    sigmas = sorted({r["sigma_action"] for r in rows})
    for i, n in enumerate(ns):
        for j, col in enumerate(cols):
            grid = np.full((len(sigmas), len(lams)), np.nan)
            for r in rows:
                if r["n_intents"] == n:
                    grid[sigmas.index(r["sigma_action"]), lams.index(r["energy_weight"])] = r[col]
            ax = axes[i, j]
            lo, hi = (-1, 1) if col == "spearman" else (0, 1)
            im = ax.imshow(grid, origin="lower", vmin=lo, vmax=hi, cmap="viridis", aspect="auto")
            for (a, b), v in np.ndenumerate(grid):
                ax.text(b, a, f"{v:.2f}", ha="center", va="center", color="w", fontsize=8)
            ax.set_xticks(range(len(lams)), [f"{x:g}" for x in lams])
            ax.set_yticks(range(len(sigmas)), [f"{x:g}" for x in sigmas])
            ax.set_xlabel("lambda")
            ax.set_ylabel("sigma_a")
            majority = next(r["majority"] for r in rows if r["n_intents"] == n)
            ax.set_title(f"N={n}: {col}" + ("" if col == "spearman" else f" (maj {majority:.2f})"))
            fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    _save(fig, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--study", choices=STUDIES, required=True)
    parser.add_argument("--out", type=Path, required=True, help="a new directory")
    parser.add_argument("--scale", choices=tuple(SCALES), default="cpu")
    parser.add_argument("--seeds", type=int, default=1, help="populations per variant")
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=tuple(METHODS),
        default=None,
        help="training methods (noise, method: all four; rules: frequency_disturbance paper)",
    )
    parser.add_argument(
        "--n-intents",
        nargs="+",
        type=int,
        default=None,
        help="N values (noise: 5, method: 2 5 10)",
    )
    parser.add_argument(
        "--lambdas",
        nargs="+",
        type=float,
        default=None,
        help="the rules study's lambdas, in the unit of a visible message (0.01 0.1 1 10)",
    )
    parser.add_argument(
        "--runs-per-grid",
        type=int,
        default=0,
        metavar="K",
        help="train the variants as grids of at most K runs each, one after the other "
        "(0: one grid of all; the rules study at --scale cpu_learn uses 4: see the docstring)",
    )
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--resume", action="store_true", help="go on in an existing --out")
    args = parser.parse_args(argv)
    from mjcomm.core.programs import enable_compilation_cache

    enable_compilation_cache()  # as the mjcomm commands: a resumed call loads its compiles
    if args.out.exists() and not args.resume:
        sys.exit(f"grounding: --out {str(args.out)!r} exists: choose a new directory or --resume")
    if args.resume and not any(args.out.glob("grid*")):
        sys.exit(f"grounding: --resume: {str(args.out)!r} holds no grid: drop --resume")
    if args.seeds < 1:
        sys.exit(f"grounding: --seeds {args.seeds}: use 1 or more")
    if args.lambdas is not None and args.study != "rules":
        sys.exit(f"grounding: --lambdas with --study {args.study}: only the rules study takes it")
    if args.lambdas is not None and any(not lam >= 0 for lam in args.lambdas):
        sys.exit(f"grounding: --lambdas {args.lambdas}: use numbers >= 0")
    if args.runs_per_grid < 0:
        sys.exit(f"grounding: --runs-per-grid {args.runs_per_grid}: use 0 (one grid) or more")

    from mjcomm.core import checkpoint as ckpt
    from mjcomm.core import config as C
    from mjcomm.training import grid as Gr

    try:
        overrides = C.parse_overrides(args.set)
        configs, variant_of = {}, {}
        methods = args.methods or (RULES_METHODS if args.study == "rules" else FIRST_METHODS)
        studied = variants(
            args.study,
            tuple(methods),
            tuple(args.n_intents or ()),
            tuple(args.lambdas) if args.lambdas else None,
        )
        for variant, over in studied.items():
            for seed in range(args.seeds):
                name = variant if args.seeds == 1 else f"{variant}_s{seed}"
                values = {**SCALES[args.scale], **over, **overrides, "seed": seed}
                configs[name] = C.from_dict(values)
                variant_of[name] = variant
        Gr.check_grid(configs)
    except (C.ConfigError, Gr.GridError) as e:
        sys.exit(f"grounding: {e}")
    dirs = {name: args.out / "runs" / name for name in configs}
    names = list(configs)
    k = args.runs_per_grid or len(names)
    parts = [names[i : i + k] for i in range(0, len(names), k)]
    for i, part in enumerate(parts):
        sub = {n: configs[n] for n in part}
        grid_dir = args.out / ("grid" if len(parts) == 1 else f"grid{i}")
        grid = Gr.Grid(sub)
        done = all((dirs[n] / "summary.json").is_file() for n in part)
        if not done:
            Gr.train_grid(sub, dirs, grid_dir, checkpoint_every=250, grid=grid)
        if any(not (dirs[n] / "eval.json").is_file() for n in part):
            Gr.evaluate_grid(sub, dirs, grid if not done else None)
    rows = [
        row(
            name,
            variant_of[name],
            cfg,
            json.loads((dirs[name] / "eval.json").read_text()),
            json.loads((dirs[name] / "summary.json").read_text()),
        )
        for name, cfg in configs.items()
    ]
    rules = args.study == "rules" and args.seeds == 1
    text = rules_table(rows) if rules else table(rows, args.seeds)
    if args.study == "method":
        text += "\n\nExternal observer on held-out senders, beside the paper:\n\n" + beside_paper(
            rows
        )
    result = {
        "study": args.study,
        "scale": args.scale,
        "runs_per_grid": k,
        "settings": SCALES[args.scale] | overrides,
        "rows": rows,
        "aggregate": aggregate(rows),
        "command": " ".join(["python eval/grounding.py", *(argv or sys.argv[1:])]),
        "provenance": ckpt.provenance(),
    }
    ckpt.atomic_write_json(args.out / "grounding.json", result)
    (args.out / "table.md").write_text(text + "\n")
    if args.study == "map":
        map_figure(rows, args.out / "map.png")
    print(text)


if __name__ == "__main__":
    main()
