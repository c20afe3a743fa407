"""The paper's 2 x 2 external-observer tables, assembled from evaluated runs.

Rows: the input the receivers had during protocol training (trajectory tau or energy Phi);
columns: the input the external observer gets. One table per (N, curriculum) found among the
runs; each cell is the observer's final test accuracy, mean over folds (``eval.json``
``observer.<input>.final_mean``), printed beside the paper's figure (Bullard et al., tables
tab:zs_coord_2 and tab:zs_coord_5_10), labelled as the paper's. The tables live in
`mjcomm.evaluation.paper`; ``mjcomm reproduce`` builds them too.

Usage:
    python eval/paper_tables.py RUN_DIR [RUN_DIR ...] [--json OUT.json]

Each RUN_DIR is a directory written by ``mjcomm train`` and evaluated by ``mjcomm eval``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mjcomm.evaluation.paper import PaperTableError, collect, format_tables, tables_json


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--json", type=Path, help="also write the tables as JSON")
    args = parser.parse_args(argv)
    try:
        tables = collect(args.runs)
    except PaperTableError as e:
        raise SystemExit(f"paper_tables: error: {e}") from None
    print(format_tables(tables))
    if args.json:
        args.json.write_text(json.dumps(tables_json(tables), indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
