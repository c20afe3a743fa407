"""The frequency-ordered intent curriculum in the discrete-channel domain, against plain training.

`mjcomm discrete --intent-curriculum frequency` trains in N equal stages; stage k draws only the
k most frequent intents (Zipf renormalised over them, receivers' logits masked to them), so each
new intent must find an action the earlier ones left free, and the energy cost makes that the
cheapest one. This recipe trains both tasks with and without the curriculum, at three initial
logit scales (std 0.01, the default; 0.3; 1.0), with every other setting at
`mjcomm.game.discrete.DiscreteConfig`'s defaults (10 seeds x 5 pairs, 5000 Adam steps, lambda 0.1 on
Phi(a) = a + 1), nothing tuned per cell. It prints, per cell and condition (Zipf only; Zipf +
energy), SP and CP (mean +- std over seeds), how many senders found the energy-optimal protocol,
and how many seeds' senders all share one protocol (argmax per intent).

Usage:
    python eval/discrete_curriculum.py --out DIR

It writes ``DIR/discrete_curriculum.json`` (the rows, the command and the provenance) and
``DIR/table.md``; an existing ``DIR`` is refused. About a minute and a half on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

CURRICULA = ("none", "frequency")
INIT_SCALES = (0.01, 0.3, 1.0)


def cell(task: int, curriculum: str, init_scale: float) -> list[dict]:
    """Both conditions of one (task, curriculum, init scale) cell, one row each."""
    from mjcomm.game import discrete as D

    cfg = D.DiscreteConfig(task=task, intent_curriculum=curriculum, init_scale=init_scale)
    D.validate(cfg)
    result = D.run_experiment(cfg)
    rows = []
    for name in ("zipf", "zipf_energy"):
        c = result["conditions"][name]
        rows.append(
            {
                "task": task,
                "curriculum": curriculum,
                "init_scale": init_scale,
                "condition": name,
                "sp_mean": c["sp_mean"],
                "sp_std_over_seeds": c["sp_std_over_seeds"],
                "cp_mean": c["cp_mean"],
                "cp_std_over_seeds": c["cp_std_over_seeds"],
                "optimal_protocol_found": c["optimal_protocol_found"],
                "senders": c["senders"],
                "seeds_with_one_protocol": c["seeds_with_one_protocol"],
                "seeds": cfg.seeds,
                "majority_baseline": result["majority_baseline"],
            }
        )
    return rows


def table(rows: list[dict]) -> str:
    """The rows as a Markdown table."""
    lines = [
        "| task | init std | curriculum | condition | SP | CP | optimal protocol found "
        "| seeds on one protocol |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['init_scale']} | {r['curriculum']} | {r['condition']} "
            f"| {r['sp_mean']:.3f} ± {r['sp_std_over_seeds']:.3f} "
            f"| {r['cp_mean']:.3f} ± {r['cp_std_over_seeds']:.3f} "
            f"| {r['optimal_protocol_found']} / {r['senders']} "
            f"| {r['seeds_with_one_protocol']} / {r['seeds']} |"
        )
    lines.append("")
    lines.append(
        f"Majority baseline {rows[0]['majority_baseline']:.3f}. ± is the std over seeds of each "
        "seed's mean."
    )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="a new directory")
    args = parser.parse_args(argv)
    from mjcomm.core.programs import enable_compilation_cache

    enable_compilation_cache()  # as the mjcomm commands: a resumed call loads its compiles
    if args.out.exists():
        sys.exit(f"discrete_curriculum: --out {str(args.out)!r} exists: choose a new directory")

    import mjcomm  # noqa: F401  (XLA flags before JAX starts)
    from mjcomm.core import checkpoint as ckpt

    rows = [
        row
        for task in (1, 2)
        for init_scale in INIT_SCALES
        for curriculum in CURRICULA
        for row in cell(task, curriculum, init_scale)
    ]
    args.out.mkdir(parents=True)
    result = {
        "rows": rows,
        "command": " ".join(["python eval/discrete_curriculum.py", *(argv or sys.argv[1:])]),
        "provenance": ckpt.provenance(),
    }
    ckpt.atomic_write_json(args.out / "discrete_curriculum.json", result)
    text = table(rows)
    (args.out / "table.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
