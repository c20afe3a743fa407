"""Which intent leaves the energy floor first when receivers read only the energy (N = 2).

In the paper-scale runs whose receivers read the energy, every sender gives the most frequent
intent the high energy and the rare one the floor: the reverse of the cheap-for-frequent code
the energy cost asks for. This recipe asks where that order comes from. It trains four
variants of ``paper_n2_energy_nocurr`` as one grid (`mjcomm.training.grid`), small enough for a CPU:

- ``zipf_cost``: the paper's (Zipf intents, lambda = 0.5);
- ``zipf_free``: Zipf intents, no energy cost (lambda = 0);
- ``uniform_cost``: uniform intents, lambda = 0.5;
- ``uniform_free``: uniform intents, lambda = 0.

and prints, per variant and logged iteration, each intent's energy (mean over pairs of the
training batch's mean Phi per intent, ``energy_per_intent`` in metrics.jsonl), the number of
pairs whose intent 0 (the frequent one under Zipf) costs more, and the mean SP accuracy of
the training batch. Everything else (arm, T, noise, networks, learning rate, seeds) is the
paper config's.

Usage:
    python eval/energy_order.py --out DIR [--pairs 10] [--batch 128] [--iterations 100]

It writes each variant's run directory under ``DIR/runs`` and ``DIR/energy_order.json`` (the
table's rows, the settings, the command and the provenance); an existing ``DIR`` is refused.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

VARIANTS = {
    "zipf_cost": dict(distribution="zipf", energy_weight=0.5),
    "zipf_free": dict(distribution="zipf", energy_weight=0.0),
    "uniform_cost": dict(distribution="uniform", energy_weight=0.5),
    "uniform_free": dict(distribution="uniform", energy_weight=0.0),
}
BASE = "paper_n2_energy_nocurr"


def _row(iteration: int, energy: np.ndarray, sp: float | None) -> dict:
    """One table row from every pair's mean Phi per intent, ``energy`` (P, 2)."""
    return {
        "iteration": iteration,
        "energy_per_intent": np.round(energy.mean(axis=0), 2).tolist(),
        "pairs_intent0_dearer": int(np.sum(energy[:, 0] > energy[:, 1])),
        "pairs": int(energy.shape[0]),
        "sp_accuracy": sp,
    }


def rows(run_dir: Path) -> list[dict]:
    """One row per logged iteration of a run: energy per intent, pairs with intent 0 dearer, SP."""
    from mjcomm.training import run as R

    return [
        _row(
            line["iteration"],
            np.asarray(line["energy_per_intent"], dtype=float),
            round(float(np.mean(line["sp_accuracy"])), 3),
        )
        for line in R.read_metrics(run_dir)
    ]


def initial_rows(grid, batch: int) -> list[dict]:
    """Iteration-0 rows of every run of ``grid``: its senders as `mjcomm.training.grid` draws them,
    ``batch`` episodes per intent each (SP: None, the receivers are untrained)."""
    import jax

    from mjcomm.evaluation import metrics as M
    from mjcomm.training import population as Pop

    senders = Pop.init_state(grid.trainer, grid.keys, grid.conditions).params.sender
    energies = jax.jit(lambda s, k: M.intent_energies(grid.game, s, k, 2, batch))
    energy = np.asarray(energies(senders, jax.random.PRNGKey(0)))
    energy = energy.mean(axis=-1).reshape(len(grid.names), grid.p_run, 2)
    return [_row(0, e, None) for e in energy]


def table(result: dict) -> str:
    lines = [
        "| variant | iteration | Phi of intent 0, 1 | pairs with intent 0 dearer | SP |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, variant_rows in result["variants"].items():
        for r in variant_rows:
            e0, e1 = r["energy_per_intent"]
            lines.append(
                f"| {name} | {r['iteration']} | {e0:.1f}, {e1:.1f} | "
                f"{r['pairs_intent0_dearer']}/{r['pairs']} | "
                + ("-" if r["sp_accuracy"] is None else f"{r['sp_accuracy']:.3f}")
                + " |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="a new directory")
    parser.add_argument("--pairs", type=int, default=10, help="pairs per variant (paper: 10)")
    parser.add_argument("--batch", type=int, default=128, help="episodes per iteration")
    parser.add_argument("--iterations", type=int, default=100, help="a positive multiple of 10")
    args = parser.parse_args(argv)
    from mjcomm.core.programs import enable_compilation_cache

    enable_compilation_cache()  # as the mjcomm commands: a resumed call loads its compiles
    if args.out.exists():
        sys.exit(f"energy_order: --out {str(args.out)!r} exists: choose a new directory")
    if args.pairs < 1 or args.batch < 1 or args.iterations < 10 or args.iterations % 10:
        sys.exit(
            f"energy_order: --pairs {args.pairs} --batch {args.batch} --iterations "
            f"{args.iterations}: use pairs >= 1, batch >= 1 and iterations a positive "
            "multiple of 10"
        )

    from mjcomm.core import checkpoint as ckpt
    from mjcomm.core import config as C
    from mjcomm.training import grid as Gr

    base = C.load_config(C.bundled_config_path(BASE))
    common = dict(
        population_size=args.pairs,
        batch_size=args.batch,
        iterations=args.iterations,
        log_every=10,
        checkpoint_every=0,
    )
    configs = {name: base.replace(**common, **v) for name, v in VARIANTS.items()}
    for cfg in configs.values():
        C.validate(cfg)
    dirs = {name: args.out / "runs" / name for name in configs}
    grid = Gr.Grid(configs)
    initial = initial_rows(grid, args.batch)
    Gr.train_grid(configs, dirs, args.out / "grid", progress=False, grid=grid)
    result = {
        "base_config": BASE,
        "variants": {name: [initial[r]] + rows(dirs[name]) for r, name in enumerate(configs)},
        "settings": {name: VARIANTS[name] | common for name in configs},
        "command": " ".join(["python eval/energy_order.py", *(argv or sys.argv[1:])]),
        "provenance": ckpt.provenance(),
    }
    ckpt.atomic_write_json(args.out / "energy_order.json", result)
    print(table(result))


if __name__ == "__main__":
    main()
