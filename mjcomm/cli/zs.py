"""The benchmark's and the performance subcommands: ``benchmark`` (with ``benchmark compare`` and
``benchmark table``) and ``bench`` (`mjcomm.cli.perf`)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from mjcomm.cli.common import (
    _announce,
    _config_flag,
    _fail,
)


def cmd_bench(args) -> None:
    import jax

    from mjcomm.cli import perf as bench

    # Compile times are measured cold: the persistent compilation cache is off for the benchmark.
    jax.config.update("jax_enable_compilation_cache", False)

    bench.main(args)


def cmd_benchmark(args) -> None:
    from mjcomm.evaluation.stats import INTERVAL
    from mjcomm.zs import benchmark as B
    from mjcomm.zs.results import cell

    out = Path(args.out)
    if args.resume and args.force:
        _fail("--resume and --force: give one (--resume goes on, --force starts over)")
    if out.exists() and any(out.iterdir()) and not (args.force or args.resume):
        _fail(
            f"--out {out} is not empty: give a new folder, --resume to go on from its "
            "results, or --force to overwrite them"
        )
    started = time.perf_counter()
    # Ctrl-C or SIGTERM: stop after the running task, its results written (again: at once)
    args.stop.boundary = "this task, with its results written"
    with args.stop.armed():
        results = B.run_benchmark(
            args.method,
            out,
            suite=args.suite,
            seeds=args.seeds,
            scale=args.scale,
            pool_dir=args.pool,
            seed=args.seed,
            progress=None if args.quiet else _announce,
            resume=args.resume,
            stop=args.stop,
        )
    print(
        f"benchmark: {results['method']['name']} on {results['suite']}, pool"
        f" {results['pool']['hash'][:16]}, {time.perf_counter() - started:.0f} s; IQM over"
        f" {results['seeds']} seeds [{INTERVAL}, 95%]"
    )
    for name, task in results["tasks"].items():
        m = task["metrics"]
        print(
            f"  {name}: SP {cell(m['sp'])}  CP {cell(m['cp'])}  to pool {cell(m['cp_to_pool'])}"
            f"  from pool {cell(m['cp_from_pool'])}  (majority {task['majority']:.3f})"
        )
    print(f"wrote {out / 'results.json'}, results.md, index.html")


def cmd_benchmark_compare(argv: list[str]) -> None:
    """``mjcomm benchmark compare A B [--out FILE]``: method B's results against method A's."""
    from mjcomm.zs import results as R

    p = argparse.ArgumentParser(
        prog="mjcomm benchmark compare",
        description="Compare two benchmark results of one suite and pool, task by task: the "
        "difference of each figure's IQM with a BCa 95% interval (paired by seed when both ran "
        "the same seeds) and the probability of improvement. See docs/benchmark.md.",
    )
    p.add_argument("a", help="results.json (or its folder) of method A, the reference")
    p.add_argument("b", help="results.json (or its folder) of method B")
    p.add_argument("--out", help="also write the comparison as JSON to this file")
    args = p.parse_args(argv)
    comparison = R.compare_results(R.read_results(args.a), R.read_results(args.b))
    print(R.compare_markdown(comparison), end="")
    if args.out:
        from mjcomm.core.checkpoint import atomic_write_json

        atomic_write_json(Path(args.out), R.json_ready(comparison))


def cmd_benchmark_table(argv: list[str]) -> None:
    """``mjcomm benchmark table PATH... [--out DIR]``: the leaderboard of many results."""
    from mjcomm.zs import leaderboard as L

    p = argparse.ArgumentParser(
        prog="mjcomm benchmark table",
        description="Gather benchmark results of one suite and pool into one leaderboard: per "
        "task, one row per result, the IQM over seeds with its 95%% interval, raw and "
        "normalised. Prints Markdown; --out also writes table.md and table.html. See "
        "docs/benchmark.md.",
    )
    p.add_argument(
        "paths",
        nargs="+",
        help="results.json files, folders holding one, or folders of such folders (rows in "
        "the order given)",
    )
    p.add_argument("--out", help="write table.md and table.html into this folder")
    args = p.parse_args(argv)
    results = L.gather(args.paths)
    if args.out:
        text = L.write_leaderboard(
            Path(args.out), results, "mjcomm benchmark table " + " ".join(args.paths)
        )
    else:
        text = L.leaderboard_markdown(results)
    print(text, end="")


def _add_benchmark(sub) -> None:
    """The ``mjcomm benchmark`` subcommand."""
    p = sub.add_parser(
        "benchmark",
        help="score a method on the zero-shot suite against a held-out partner pool",
        description="Trains --seeds populations of a method on every task of the suite and "
        "scores SP, CP within the method, CP against the partner pool in both directions, the "
        "external observer both ways, the energy order and the causal check, each also "
        "normalised by best-response receivers; writes results.json, results.md, index.html. "
        "`mjcomm benchmark compare A B` compares two results, `mjcomm benchmark table PATH...` "
        "puts many side by side. See docs/benchmark.md.",
    )
    p.add_argument(
        "--method",
        required=True,
        help="a registered method (paper, paper_nocurr, frequency, mirror, reinforce, ppo, "
        "random, scripted, scripted_permuted), package.module:Attr or path/to/file.py:Attr",
    )
    p.add_argument("--out", required=True, help="folder for the results")
    p.add_argument("--suite", default="zs-v1", help="the suite (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=5, help="independent populations (default: 5)")
    p.add_argument(
        "--scale", type=float, default=1.0, help="share of the paper's budget, in (0, 1]"
    )
    p.add_argument("--pool", default=None, help="a partner pool folder (default: the bundled one)")
    p.add_argument("--seed", type=int, default=0, help="root seed (default: 0)")
    p.add_argument("--force", action="store_true", help="overwrite results in --out")
    p.add_argument(
        "--resume",
        action="store_true",
        help="go on from --out's results.json: score only the tasks it lacks (same method, "
        "suite, seeds, scale and pool)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_benchmark)


def _add_bench(sub) -> None:
    """The ``mjcomm bench`` subcommand."""
    # long: the argparse declarations of one subcommand, one per option
    from mjcomm.physics.linalg import LINALG_KINDS

    p = sub.add_parser(
        "bench",
        help="measure training throughput, compile time and vmap speed-up",
        description="Training throughput in physics steps per second (forward + backward through "
        "mjx.step) for a population x batch x horizon, the compile time, forward-only "
        "throughput of the same rollouts (mjcomm's and stock mjx.step's), a plain vmapped "
        "reference training step (stock mjx.step + jax.grad of the same loss), their ratios, "
        "and the ratio of one vmapped population step to P sequential single-pair steps. "
        "Prints a table; --out also writes JSON.",
    )
    p.add_argument("--pairs", type=int, default=4, help="population size P (default: %(default)s)")
    p.add_argument(
        "--batch", type=int, default=128, help="episodes per pair (default: %(default)s)"
    )
    _config_flag(p, "horizon")
    _config_flag(p, "substeps")
    p.add_argument(
        "--iterations",
        type=int,
        default=5,
        help="timed iterations per measurement (default: %(default)s)",
    )
    _config_flag(p, "arm")
    p.add_argument(
        "--skip-sequential",
        action="store_true",
        help="skip the P sequential single-pair measurement",
    )
    p.add_argument(
        "--skip-reference",
        action="store_true",
        help="skip the plain reference training step (stock mjx.step + jax.grad of the same "
        "loss, vmapped), which compiles about as long as mjcomm's",
    )
    p.add_argument(
        "--forward-only",
        action="store_true",
        help="time the forward rollouts alone (no training step; compiles in a fraction of "
        "the time)",
    )
    p.add_argument(
        "--no-remat",
        action="store_true",
        help="keep every intermediate of mjx.step for the backward pass instead of "
        "rematerialising each physics step (config key remat)",
    )
    _config_flag(p, "linalg", choices=LINALG_KINDS)
    p.add_argument(
        "--step",
        metavar="KINDS",
        help="time one physics step instead (forward, and forward + gradient) for --pairs x "
        "--batch states, for each linalg in KINDS (comma-separated, e.g. "
        "fused_batch_last,fused,xla), against the first",
    )
    p.add_argument(
        "--scaling",
        action="store_true",
        help="weak and strong scaling over 1, 2, 4, ... visible devices instead (--pairs is "
        "then the pairs per device)",
    )
    p.add_argument(
        "--profile",
        metavar="DIR",
        help="also trace one training iteration and one forward rollout with the JAX profiler "
        "into DIR (new or empty) and print the operations that took the most time",
    )
    p.add_argument("--out", help="also write the figures as JSON to this file")
    p.set_defaults(func=cmd_bench)
