"""The paper's 2 x 2 external-observer tables, assembled from evaluated runs.

Rows: the input the receivers had during protocol training (trajectory tau or energy Phi);
columns: the input the external observer gets. One table per (N, curriculum) found among the
runs; each cell is the observer's final test accuracy, mean over folds (``eval.json``
``observer.<input>.final_mean``), printed beside the paper's figure (Bullard et al., tables
tab:zs_coord_2 and tab:zs_coord_5_10), labelled as the paper's.

Usage:
    python eval/paper_tables.py RUN_DIR [RUN_DIR ...] [--json OUT.json]

Each RUN_DIR is a directory written by ``mjcomm train`` and evaluated by ``mjcomm eval``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

INPUTS = ("trajectory", "energy")

# The paper's figures: PAPER[(N, curriculum)][train_input][observer_input]
PAPER = {
    (2, False): {
        "trajectory": {"trajectory": 0.75, "energy": 0.97},
        "energy": {"trajectory": 0.67, "energy": 0.997},
    },
    (2, True): {
        "trajectory": {"trajectory": 0.66, "energy": 0.995},
        "energy": {"trajectory": 0.67, "energy": 0.999},
    },
    (5, False): {
        "trajectory": {"trajectory": 0.37, "energy": 0.76},
        "energy": {"trajectory": 0.44, "energy": 0.60},
    },
    (5, True): {
        "trajectory": {"trajectory": 0.44, "energy": 0.70},
        "energy": {"trajectory": 0.44, "energy": 0.70},
    },
    (10, False): {
        "trajectory": {"trajectory": 0.30, "energy": 0.61},
        "energy": {"trajectory": 0.34, "energy": 0.55},
    },
    (10, True): {
        "trajectory": {"trajectory": 0.56, "energy": 0.56},
        "energy": {"trajectory": 0.35, "energy": 0.56},
    },
}


def collect(run_dirs: list[Path]) -> dict:
    """{(N, curriculum): {"baseline": b, "cells": {train_input: {observer_input: (mean, std,
    run_dir)}}}} from the runs' config.json and eval.json."""
    tables: dict = {}
    for run in run_dirs:
        cfg_path, ev_path = run / "config.json", run / "eval.json"
        if not cfg_path.is_file() or not ev_path.is_file():
            raise SystemExit(
                f"paper_tables: error: {run} lacks config.json or eval.json "
                "(run mjcomm train, then mjcomm eval)"
            )
        cfg = json.loads(cfg_path.read_text())["config"]
        ev = json.loads(ev_path.read_text())
        key = (cfg["n_intents"], cfg["curriculum_iterations"] > 0)
        table = tables.setdefault(key, {"baseline": ev["majority_baseline"], "cells": {}})
        row = table["cells"].setdefault(cfg["receiver_input"], {})
        for obs in INPUTS:
            if obs in row:
                raise SystemExit(
                    f"paper_tables: error: two runs fill N={key[0]}, "
                    f"curriculum={key[1]}, train input {cfg['receiver_input']}"
                )
            o = ev["observer"][obs]
            row[obs] = (o["final_mean"], o["final_std"], str(run))
    return tables


def format_tables(tables: dict) -> str:
    out = []
    for (n, curr), table in sorted(tables.items()):
        paper = PAPER.get((n, curr))
        out.append(
            f"N = {n}, {'torque curriculum' if curr else 'no curriculum'} "
            f"(majority baseline {table['baseline']:.3f})"
        )
        out.append(f"{'train input':<13}| {'observer: tau':<30}| {'observer: Phi':<30}")
        for train in INPUTS:
            cells = []
            for obs in INPUTS:
                cell = table["cells"].get(train, {}).get(obs)
                ours = f"{cell[0]:.3f} ± {cell[1]:.3f}" if cell else "(no run)"
                theirs = f"paper {paper[train][obs]}" if paper else "paper -"
                cells.append(f"{ours} [{theirs}]")
            out.append(f"{train:<13}| {cells[0]:<30}| {cells[1]:<30}")
        out.append("")
    out.append(
        "mjcomm: observer final test accuracy, mean ± std over folds; [paper]: Bullard et "
        "al., quoted."
    )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--json", type=Path, help="also write the tables as JSON")
    args = parser.parse_args(argv)
    tables = collect(args.runs)
    print(format_tables(tables))
    if args.json:
        data = [
            {
                "n_intents": n,
                "curriculum": c,
                "majority_baseline": t["baseline"],
                "cells": t["cells"],
                "paper": PAPER.get((n, c)),
            }
            for (n, c), t in tables.items()
        ]
        args.json.write_text(json.dumps(data, indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
