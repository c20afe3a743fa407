"""The baselines table: built-in methods through `mjcomm benchmark`, one after the other.

    python eval/benchmark_baselines.py --out eval/results/benchmark/cpu --scale 0.002 [--seeds 5]
        [--methods scripted scripted_permuted random frequency mirror paper paper_nocurr
        reinforce] [--suite zs-v1] (also `ppo`, with Brax installed: it compiles per pair and
        round)
        [--pool DIR] [--resume]

Each method's results go to OUT/<method>/ (results.json, results.md, index.html); OUT/table.md
and OUT/table.html are their leaderboard (`mjcomm benchmark table`, in the methods' order), with
the command. With --resume a
method whose results.json exists is read, not run again.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import mjcomm  # noqa: F401  (XLA flags)
from mjcomm.core.checkpoint import provenance
from mjcomm.zs import benchmark as B
from mjcomm.zs import leaderboard as L

METHODS = (
    "scripted",  # the sanity rows: one code shared by construction (CP ~ SP) ...
    "scripted_permuted",  # ... and the same gestures in an intent order per pair (CP toward chance)
    "random",
    "frequency",
    "mirror",
    "mirror_sorted",
    "paper",
    "paper_nocurr",
    "reinforce",
)


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--methods", nargs="+", default=list(METHODS))
    p.add_argument("--suite", default="zs-v1")
    p.add_argument("--scale", type=float, default=0.002)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--pool", type=Path, default=None)
    p.add_argument("--resume", action="store_true")
    args = p.parse_args(argv)
    from mjcomm.core.programs import enable_compilation_cache

    enable_compilation_cache()  # as the mjcomm commands: a resumed call loads its compiles
    command = "python eval/benchmark_baselines.py " + shlex.join(argv)
    results = []
    for method in args.methods:
        out = args.out / method
        found = args.resume and (out / "results.json").exists()
        if found and json.loads((out / "results.json").read_text()).get("complete", True):
            results.append(json.loads((out / "results.json").read_text()))
            continue
        t0 = time.perf_counter()
        r = B.run_benchmark(
            method, out, suite=args.suite, seeds=args.seeds, scale=args.scale,
            pool_dir=args.pool, progress=lambda line: print(line, flush=True), resume=found,
        )  # fmt: skip
        print(f"{method}: {time.perf_counter() - t0:.0f} s", flush=True)
        results.append(r)
        L.write_leaderboard(args.out, results, command)
    L.write_leaderboard(args.out, results, command)
    (args.out / "run.json").write_text(
        json.dumps({"command": command, "provenance": provenance()}, indent=1) + "\n"
    )
    print(f"wrote {args.out / 'table.md'}")


if __name__ == "__main__":
    main()
