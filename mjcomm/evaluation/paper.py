"""The paper's figures (Bullard et al., quoted) and mjcomm's tables beside them.

`PAPER` holds the external-observer tables (tab:zs_coord_2 and tab:zs_coord_5_10): the
observer's CP accuracy for N = 2, 5, 10 intents, without and with the torque curriculum, by the
input receivers had in training (rows) and the input the observer gets (columns). `collect`
places evaluated runs into those cells; `format_tables` prints each beside the paper's figure.
"""

from __future__ import annotations

import json
from pathlib import Path


class PaperTableError(ValueError):
    """Runs that cannot be placed in the tables (not evaluated, or two in one cell)."""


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


def table_key(config: dict) -> tuple[int, bool]:
    """(N, curriculum on) of a run's config dict: the observer table a run fills."""
    return config["n_intents"], config["curriculum_iterations"] > 0


def cell(config: dict) -> tuple[int, bool, str]:
    """(N, curriculum on, what receivers read in training): the row of the observer tables a
    run's config dict fills; two runs of one table set must differ in it."""
    return (*table_key(config), config["receiver_input"])


def collect(run_dirs: list[Path]) -> dict:
    """{(N, curriculum): {"baseline": b, "cells": {train_input: {observer_input: (mean, std,
    run_dir)}}}} from the runs' config.json and eval.json."""
    tables: dict = {}
    for run in run_dirs:
        cfg_path, ev_path = run / "config.json", run / "eval.json"
        if not cfg_path.is_file() or not ev_path.is_file():
            raise PaperTableError(
                f"{run} lacks config.json or eval.json (run mjcomm train, then mjcomm eval)"
            )
        cfg = json.loads(cfg_path.read_text())["config"]
        ev = json.loads(ev_path.read_text())
        key = table_key(cfg)
        table = tables.setdefault(key, {"baseline": ev["majority_baseline"], "cells": {}})
        row = table["cells"].setdefault(cfg["receiver_input"], {})
        for obs in INPUTS:
            if obs in row:
                raise PaperTableError(
                    f"two runs fill N={key[0]}, "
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


def tables_json(tables: dict) -> list[dict]:
    """The tables as JSON-ready records, each with the paper's figures beside mjcomm's."""
    return [
        {
            "n_intents": n,
            "curriculum": c,
            "majority_baseline": t["baseline"],
            "cells": t["cells"],
            "paper": PAPER.get((n, c)),
        }
        for (n, c), t in sorted(tables.items())
    ]


def paper_experiment(config: dict) -> str | None:
    """The name of the bundled paper config that ``config`` runs (keys outside
    `mjcomm.core.config.NOT_EXPERIMENT_KEYS` equal; a key the record lacks, being older than the
    key, counts as the value its absence means, `mjcomm.core.config.absent_value`), or None."""
    from mjcomm.core import config as C

    folder = C.bundled_config_path("quick").parent
    for path in sorted(folder.glob("paper_*.toml")):
        theirs = C.load_config(path).to_dict()
        if all(
            config.get(k, C.absent_value(k)) == v
            for k, v in theirs.items()
            if k not in C.NOT_EXPERIMENT_KEYS
        ):
            return path.stem
    return None


def paper_cell(config: dict, observer_input: str) -> float | None:
    """The paper's observer figure for a run of this config, if the run is one of the paper's
    observer experiments (see `paper_experiment`) and the paper has that cell."""
    name = paper_experiment(config)
    if name is None or name in ("paper_n10_uniform", "paper_n10_zipf", "paper_n10_uniform_energy"):
        return None
    table = PAPER.get(table_key(config))
    if table is None:
        return None
    return table.get(config["receiver_input"], {}).get(observer_input)
