"""How many codes a population holds: the blocks of pairs that read each other.

    python eval/shared_codes.py RUN_DIR [RUN_DIR ...] [--out FILE.json]

Reads each evaluated run's `eval.json` (its cross-play accuracy matrix and majority baseline;
no population or device needed) and splits the pairs into blocks with
`mjcomm.evaluation.metrics.shared_codes`: pairs that each read the other's sender well above
the majority share a code. One line per run: SP and CP as evaluated, the blocks' sizes, CP
within the largest block and between the two largest. CP below the majority with large blocks
that read each other well means the population holds a few codes, not none; a block pair that
reads each other below the majority reads the other's intents swapped (on arm4 typically a
mirror image: `eval/mirror_cp.py` checks that from the populations).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mjcomm.cli.common import write_recipe_json
from mjcomm.evaluation.metrics import shared_codes


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="evaluated run directories")
    parser.add_argument("--out", type=Path, help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    for d in args.runs:
        if not (d / "eval.json").is_file():
            sys.exit(f"shared_codes: {d} holds no eval.json: pass an evaluated run directory")
    out: dict = {"runs": {}}
    for d in args.runs:
        ev = json.loads((d / "eval.json").read_text())
        s = shared_codes(ev["accuracy_matrix"], ev["majority_baseline"])
        row = {"sp": ev["sp_mean"], "cp": ev["cp_mean"], "majority": ev["majority_baseline"], **s}
        out["runs"][d.name] = row
        sizes = "+".join(str(len(b)) for b in s["blocks"]) or "none"
        largest = s["block_cp"][0] if s["blocks"] else float("nan")
        print(
            f"{d.name}: SP {row['sp']:.3f}, CP {row['cp']:.3f} (majority {row['majority']:.3f}); "
            f"blocks {sizes}, {len(s['silent'])} silent; CP within the largest {largest:.3f}, "
            f"between the two largest {s['between_cp']:.3f}"
        )
    if args.out:
        write_recipe_json(args.out, "eval/shared_codes.py", argv, out)


if __name__ == "__main__":
    main()
