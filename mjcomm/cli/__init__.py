"""The ``mjcomm`` command line: the only module that knows argv, prints for humans and exits.

Subcommands: ``train``, ``quickstart``, ``eval``, ``render``, ``report``, ``discrete``,
``bench``. Bad input ends with a one-line
``mjcomm: error: ...`` on stderr and exit status 2, with nothing written.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import mjcomm  # noqa: F401  (sets XLA flags before JAX starts)

EXIT_USAGE = 2
EXIT_DIVERGED = 3


def _enable_compilation_cache() -> None:
    import jax

    cache = os.environ.get("MJCOMM_JAX_CACHE") or str(Path.home() / ".cache" / "mjcomm" / "jax")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def _announce(line: str) -> None:
    """One line on stderr, on a line of its own below any progress bar."""
    from tqdm import tqdm

    tqdm.write(f"mjcomm: {line}", file=sys.stderr)


def _fail(message: str) -> None:
    print(f"mjcomm: error: {message}", file=sys.stderr)
    sys.exit(EXIT_USAGE)


def _config_help() -> str:
    from mjcomm.core.config import config_reference

    return "config keys (TOML file or --set key=value):\n  " + config_reference().replace(
        "\n", "\n  "
    )


def print_summary(summary: dict, out: Path) -> None:
    base = summary["majority_baseline"]
    print(f"\nrun written to {out}")
    print(f"self-play accuracy per pair (majority baseline {base:.3f}):")
    for i, acc in enumerate(summary["sp_accuracy"]):
        print(f"  pair {i}: {acc:.3f}  ({acc - base:+.3f} over baseline)")
    epi = summary["energy_per_intent"]
    if epi:
        n = len(epi[0])
        print("mean energy per intent (intent 0 most frequent), per pair:")
        print("          " + "".join(f"{f'intent {k}':>11}" for k in range(n)))
        for i, row in enumerate(epi):
            cells = "".join(f"{'-' if v is None else f'{v:.3g}':>11}" for v in row)
            print(f"  pair {i}:{cells}")


def format_eval(ev: dict, title: str) -> str:
    """A readable table of an evaluation, every accuracy beside the majority baseline."""
    base = ev["majority_baseline"]
    f3 = "{:.3f}".format
    lines = [title, f"majority baseline {f3(base)} (always guess the most frequent intent)"]
    lines.append(
        "self-play per pair: " + " ".join(f3(x) for x in ev["sp"]) + f"   mean {f3(ev['sp_mean'])}"
    )
    lines.append(
        f"cross-play (off-diagonal): mean {f3(ev['cp_mean'])} ± {f3(ev['cp_std'])} "
        f"(sem {f3(ev['cp_sem'])})   vs baseline {f3(base)}"
    )
    lines.append("accuracy matrix (row: sender i, column: receiver j):")
    for row in ev["accuracy_matrix"]:
        lines.append("  " + " ".join(f3(x) for x in row))
    obs = ev["observer"]
    lines.append(
        f"external observer ({len(obs['folds'])} folds, each actor tested once; "
        f"{obs['iterations']} iterations, {obs['batch_per_actor']} episodes per actor):"
    )
    for kind in ("trajectory", "energy"):
        o = obs[kind]
        lines.append(
            f"  input {kind:<10}: final {f3(o['final_mean'])} ± {f3(o['final_std'])}, "
            f"fold 0 (80/20) "
            f"{f3(o['fold0_final'])}   vs baseline {f3(base)}"
        )
    cz = ev["causal"]
    lines.append(
        f"causal check, messages shuffled across episodes (must fall to <= baseline {f3(base)}):"
    )
    lines.append("  receivers: " + " ".join(f3(x) for x in cz["receivers_shuffled"]))
    shuffled = cz["observer_shuffled"].items()
    lines.append("  observer: " + ", ".join(f"{k} {f3(v)}" for k, v in shuffled))
    en = ev["energy"]
    lines.append("energy per intent, mean (std), intent 0 most frequent:")
    for p, (m, sd) in enumerate(zip(en["mean"], en["std"], strict=True)):
        cells = "  ".join(f"{a:.3g} ({b:.2g})" for a, b in zip(m, sd, strict=True))
        lines.append(f"  pair {p}: {cells}")
    lines.append(
        "Spearman(frequency rank, energy rank) per pair: "
        + " ".join(f"{x:+.2f}" for x in en["spearman"])
        + f"   share with exactly inverse order {en['inverse_order_share']:.2f}"
        f"   Kendall tau across pairs {en['kendall_tau_mean']:+.2f}"
    )
    return "\n".join(lines)


def eval_run(
    run_dir: Path, force: bool, overrides: list[str] | None = None, evaluation: Any = None
) -> dict:
    """Evaluates the run in ``run_dir`` and writes its eval.json (``evaluation``: one built
    ahead for it, `mjcomm.training.run.start_evaluation`; None builds one)."""
    from mjcomm.core import config as C
    from mjcomm.core import seeds
    from mjcomm.evaluation import metrics as M
    from mjcomm.game import rules as G
    from mjcomm.training import run as R

    run_dir = Path(run_dir)
    target = run_dir / "eval.json"
    game, params = R.load_population(run_dir)
    changes = C.parse_overrides(overrides or [])
    for key in changes:
        if key not in C.EVAL_KEYS:
            raise C.ConfigError(
                f"eval --set {key}: only the evaluation keys {', '.join(C.EVAL_KEYS)} can be "
                "changed after training"
            )
    if changes:
        game = G.make_game(game.arm, C.from_dict(changes, base=game.config))
    if target.exists() and not force:
        raise R.RunDirError(f"{str(target)!r} exists: pass --force to evaluate again")
    lines = R.read_metrics(run_dir)
    if changes and evaluation is not None:
        raise ValueError("an evaluation built ahead cannot take --set overrides")
    ev = M.evaluate_population(
        game, params, seeds.stream_key(game.config.seed, "evaluation"), lines, evaluation
    )
    R.write_eval(run_dir, ev, game.config)
    return ev


def cmd_eval(args) -> None:
    ev = eval_run(Path(args.run_dir), args.force, args.set)
    print(format_eval(ev, f"evaluation of {args.run_dir}"))
    print(f"written to {Path(args.run_dir) / 'eval.json'}")


def cmd_train(args) -> None:
    from mjcomm.core import config as C
    from mjcomm.training import run as R

    if args.resume:
        if args.out and Path(args.out) != Path(args.resume):
            _fail(f"--resume {args.resume!r} and --out {args.out!r} differ: give only --resume DIR")
        if args.force:
            _fail("--resume and --force contradict: --resume continues DIR, --force restarts it")
        if args.config or args.set:
            _fail("--resume takes the config from DIR/config.json: drop --config/--set")
        out = Path(args.resume)
        summary = R.train_run(None, out, resume=True, progress=not args.quiet, stop=args.stop)
    else:
        if not args.out:
            _fail("train needs --out DIR (a new run) or --resume DIR (continue one)")
        out = Path(args.out)
        config = C.load_config(args.config, args.set)
        summary = R.train_run(
            config, out, force=args.force, progress=not args.quiet, stop=args.stop
        )
    print_summary(summary, out)


def cmd_quickstart(args) -> None:
    from mjcomm.core import config as C
    from mjcomm.training import run as R

    config = C.load_config(C.bundled_config_path("quick"), args.set)
    out = Path(args.out)
    print(f"mjcomm quickstart: training the bundled quick config into {out}")
    if args.resume and args.force:
        _fail("--resume and --force contradict: --resume continues DIR, --force restarts it")
    if args.resume and args.set:
        _fail("--resume takes the config from DIR/config.json: drop --set")
    from mjcomm.viz import report

    # the evaluation's programs and the report's gesture rollouts trace and compile beside
    # the training
    ahead: dict = {}

    def beside_training(game) -> None:
        ahead["evaluation"] = R.start_evaluation(game)
        ahead["gestures"] = report.start_clips(game)

    summary = R.train_run(
        None if args.resume else config,
        out,
        force=args.force,
        resume=args.resume,
        progress=not args.quiet,
        stop=args.stop,
        beside_training=beside_training,
    )
    print_summary(summary, out)
    print("\nevaluating (SP, CP, external observer, energy diagnostics, causal check) ...")
    evaluation = ahead["evaluation"].result() if "evaluation" in ahead else None
    ev = eval_run(out, force=True, evaluation=evaluation)
    print(format_eval(ev, f"evaluation of {out}"))
    print(f"written to {out / 'eval.json'}")
    print("\nwriting the report (plots and gesture clips) ...")
    path = report.write_report(out, force=True, gestures=ahead.get("gestures"))
    print(f"report written to {path.resolve()} (open it in a browser)")


def _index_list(text: str | None, limit: int, what: str) -> list[int] | None:
    """'0,2,5' -> [0, 2, 5], each checked against ``limit``; None stays None."""
    if text is None:
        return None
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        _fail(f"--{what} {text!r}: give comma-separated indices, e.g. --{what} 0,1")
    bad = [v for v in values if not 0 <= v < limit]
    if bad or not values:
        _fail(f"--{what} {text!r}: indices must be in 0..{limit - 1}")
    return values


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        _fail(f"--size {text!r}: write WIDTHxHEIGHT, e.g. --size 320x240")
    if w < 16 or h < 16 or w % 2 or h % 2:
        _fail(f"--size {text!r}: width and height must be even and at least 16")
    return w, h


def cmd_render(args) -> None:
    import jax

    from mjcomm.core import seeds
    from mjcomm.training import run as R
    from mjcomm.viz import render

    run_dir = Path(args.run_dir)
    game, params = R.load_population(run_dir)
    c = game.config
    pairs = _index_list(args.pairs, c.population_size, "pairs")
    intents = _index_list(args.intents, c.n_intents, "intents")
    width, height = _size(args.size)
    out = Path(args.out) if args.out else run_dir / "render"
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.force:
        _fail(f"--out {str(out)!r} already holds files: choose a new directory or pass --force")
    out.mkdir(parents=True, exist_ok=True)
    manifest = render.render_population(
        game,
        params.sender,
        pairs if pairs is not None else list(range(c.population_size)),
        intents if intents is not None else list(range(c.n_intents)),
        out,
        key=(
            jax.random.PRNGKey(args.seed)
            if args.seed is not None
            else seeds.stream_key(c.seed, "render")
        ),
        width=width,
        height=height,
        camera=args.camera,
        fps=args.fps,
    )
    print(
        f"rendered {len(manifest['pairs'])} pairs x {len(manifest['intents'])} intents "
        f"({manifest['frames']} frames each, {manifest['fps']:.0f} fps) into {out}: "
        "pairP_intentI.mp4/.gif, grid.mp4/.gif, strip_pairP.png, render.json"
    )


def cmd_report(args) -> None:
    from mjcomm.viz import report

    pairs = intents = None
    if args.pairs or args.intents:
        from mjcomm.training import run as R

        c = R.read_config(Path(args.run_dir))
        pairs = _index_list(args.pairs, c.population_size, "pairs")
        intents = _index_list(args.intents, c.n_intents, "intents")
    path = report.write_report(
        Path(args.run_dir),
        force=args.force,
        clips=not args.no_clips,
        pairs=pairs,
        intents=intents,
    )
    print(f"report written to {path} (open it in a browser)")


def cmd_reproduce(args) -> None:
    import shlex

    from mjcomm.cli import reproduce as Rp

    if args.resume and args.force:
        _fail("--resume and --force contradict: --resume continues OUT, --force restarts it")
    try:
        result = Rp.reproduce(
            Path(args.out),
            only=args.only,
            scale=args.scale,
            overrides=args.set,
            resume=args.resume,
            force=args.force,
            runs_from=[Path(d) for d in args.runs_from],
            progress=not args.quiet,
            command="mjcomm " + shlex.join(args.argv),
            stop=args.stop,
        )
    except Rp.ReproduceError as e:
        _fail(str(e))
    from mjcomm.core import sharding as S

    if not S.is_primary():  # process 0 reports
        return
    print(Rp.format_markdown(result))
    print(f"written to {args.out}: tables.md, reproduce.json, index.html, runs/")


def cmd_discrete(args) -> None:
    import dataclasses

    from mjcomm.core import checkpoint as ckpt
    from mjcomm.game import discrete as D
    from mjcomm.training.run import prepare_out_dir
    from mjcomm.viz import plots

    cfg = D.DiscreteConfig(
        **{f.name: getattr(args, f.name) for f in dataclasses.fields(D.DiscreteConfig)}
    )
    try:
        D.validate(cfg)
    except ValueError as e:
        _fail(str(e))
    out = prepare_out_dir(Path(args.out), args.force)
    start = time.time()
    result = D.run_experiment(cfg)
    result["seconds"] = time.time() - start
    result["provenance"] = ckpt.provenance()
    ckpt.atomic_write_json(out / "discrete.json", result)
    for condition in result["conditions"]:
        plots.discrete_condition_figure(result, condition, out / f"discrete_{condition}.png")
    print(D.format_result(result))
    print(
        f"written to {out}: discrete.json, discrete_zipf.png, discrete_zipf_energy.png "
        f"({result['seconds']:.1f} s)"
    )


def cmd_bench(args) -> None:
    import jax

    from mjcomm.cli import perf as bench

    # Compile times are measured cold: the persistent compilation cache is off for the benchmark.
    jax.config.update("jax_enable_compilation_cache", False)

    bench.main(args)


def cmd_benchmark(args) -> None:
    from mjcomm.zs import benchmark as B

    out = Path(args.out)
    if args.resume and args.force:
        _fail("--resume and --force: give one (--resume goes on, --force starts over)")
    if out.exists() and any(out.iterdir()) and not (args.force or args.resume):
        _fail(
            f"--out {out} is not empty: give a new folder, --resume to go on from its "
            "results, or --force to overwrite them"
        )
    started = time.perf_counter()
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
    )
    print(
        f"benchmark: {results['method']['name']} on {results['suite']}, pool"
        f" {results['pool']['hash'][:16]}, {time.perf_counter() - started:.0f} s"
    )
    for name, task in results["tasks"].items():
        m = task["metrics"]
        print(
            f"  {name}: SP {m['sp']['iqm']:.3f}  CP {m['cp']['iqm']:.3f}  to pool"
            f" {m['cp_to_pool']['iqm']:.3f}  from pool {m['cp_from_pool']['iqm']:.3f}"
            f"  (majority {task['majority']:.3f})"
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


def _add_benchmark(sub) -> None:
    """The ``mjcomm benchmark`` subcommand."""
    p = sub.add_parser(
        "benchmark",
        help="score a method on the zero-shot suite against a held-out partner pool",
        description="Trains --seeds populations of a method on every task of the suite and "
        "scores SP, CP within the method, CP against the partner pool in both directions, the "
        "external observer both ways, the energy order and the causal check, each also "
        "normalised by best-response receivers; writes results.json, results.md, index.html. "
        "`mjcomm benchmark compare A B` compares two results. See docs/benchmark.md.",
    )
    p.add_argument(
        "--method",
        required=True,
        help="a registered method (paper, paper_nocurr, frequency, reinforce, random, "
        "scripted), package.module:Attr or path/to/file.py:Attr",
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


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """--set, --force and --quiet, shared by the commands that train a population."""
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key (repeatable), e.g. --set n_intents=10",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="start over in a non-empty --out (removes the earlier run's files)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_train(sub) -> None:
    """The ``mjcomm train`` subcommand."""
    p = sub.add_parser(
        "train",
        help="train a population of sender-receiver pairs",
        description="Train P independent sender-receiver pairs of the embodied referential game "
        "and write the run (config.json, metrics.jsonl, population.npz/json, summary.json) to "
        "--out.",
        epilog=_config_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", help="TOML config file (e.g. train/configs/quick.toml)")
    p.add_argument("--out", help="run directory to create (must be new or empty)")
    p.add_argument(
        "--resume",
        metavar="DIR",
        help="continue the unfinished run in DIR from its latest checkpoint (same result as an "
        "uninterrupted run on the same machine)",
    )
    _add_run_options(p)
    p.set_defaults(func=cmd_train)


def _add_quickstart(sub) -> None:
    """The ``mjcomm quickstart`` subcommand."""
    p = sub.add_parser(
        "quickstart",
        help="train the bundled quick config and print a summary",
        description="Train the bundled quick config (N=5 intents, Zipf + energy, a few pairs; a "
        "few minutes on 2 CPU cores) and print self-play accuracy per pair beside the majority "
        "baseline, and the energy per intent.",
    )
    p.add_argument("--out", default="runs/quickstart", help="run directory (default: %(default)s)")
    p.add_argument(
        "--resume", action="store_true", help="continue an interrupted quickstart in --out"
    )
    _add_run_options(p)
    p.set_defaults(func=cmd_quickstart)


def _add_eval(sub) -> None:
    """The ``mjcomm eval`` subcommand."""
    from mjcomm.core import config as C

    p = sub.add_parser(
        "eval",
        help="evaluate a trained population (SP, CP, external observer, diagnostics)",
        description="Evaluate a run directory under the standard protocol: self-play and the "
        "cross-play matrix, the external observer (trajectory and energy input, folds of the "
        "population), energy diagnostics and the causal check, each beside the majority "
        "baseline. Writes DIR/eval.json.",
    )
    p.add_argument("run_dir", help="a directory written by mjcomm train")
    p.add_argument("--force", action="store_true", help="overwrite an existing eval.json")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an evaluation key: " + ", ".join(C.EVAL_KEYS),
    )
    p.set_defaults(func=cmd_eval)


def _add_render(sub) -> None:
    """The ``mjcomm render`` subcommand."""
    p = sub.add_parser(
        "render",
        help="render gesture clips of a trained population (MP4, GIF, grid, snapshot strips)",
        description="Roll out each chosen sender once per chosen intent on MJX and draw the "
        "states the simulator produced with MuJoCo's offscreen renderer (headless: "
        "MUJOCO_GL=egl or osmesa). Writes pairP_intentI.mp4/.gif, grid.mp4/.gif (pairs x "
        "intents), strip_pairP.png (frames 1, 6, 12, 18, 24, 30 of 30) and render.json.",
    )
    p.add_argument("run_dir", help="a directory written by mjcomm train")
    p.add_argument("--out", help="output directory (default: RUN_DIR/render; new or empty)")
    p.add_argument("--pairs", help="comma-separated pair indices (default: all)")
    p.add_argument("--intents", help="comma-separated intents (default: all)")
    p.add_argument("--size", default="320x240", help="clip size WxH (default: %(default)s)")
    p.add_argument("--camera", default="front", help="MJCF camera (default: %(default)s)")
    p.add_argument("--fps", type=float, help="frame rate (default: real time, 1/timestep)")
    p.add_argument(
        "--seed",
        type=int,
        help="action-noise seed (default: the run's render key stream, see mjcomm.core.seeds)",
    )
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.set_defaults(func=cmd_render)


def _add_report(sub) -> None:
    """The ``mjcomm report`` subcommand."""
    p = sub.add_parser(
        "report",
        help="write a static HTML report of a run (results, plots, gesture clips)",
        description="Write RUN_DIR/report/index.html: the config, the results beside the "
        "majority baseline (and the paper's figure where the run matches a paper experiment), "
        "learning curves, the cross-play heatmap, energy plots and gesture clips. Run mjcomm "
        "eval first for CP, the observer and the energy distributions.",
    )
    p.add_argument("run_dir", help="a directory written by mjcomm train")
    p.add_argument("--pairs", help="pairs to render (default: up to 10)")
    p.add_argument("--intents", help="intents to render (default: up to 10)")
    p.add_argument("--no-clips", action="store_true", help="leave out the gesture clips")
    p.add_argument("--force", action="store_true", help="replace an existing report")
    p.set_defaults(func=cmd_report)


def _add_reproduce(sub) -> None:
    """The ``mjcomm reproduce`` subcommand."""
    p = sub.add_parser(
        "reproduce",
        help="re-run the paper's experiments and put mjcomm's figures beside the paper's",
        description="The paper's experiment set at paper scale: the four conditions' learning "
        "curves (N = 10), the external-observer tables (N = 2, 5, 10, without and with the "
        "torque curriculum) and the discrete tasks. Writes OUT/tables.md, reproduce.json, "
        "index.html, learning_curves.png and one run directory per experiment.",
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--only",
        nargs="+",
        metavar="NAME",
        help="curves, observer, n2, n5, n10, beyond, discrete or config names (default: all)",
    )
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="multiply batch sizes and iteration counts by this (default 1: paper scale)",
    )
    p.add_argument("--resume", action="store_true", help="continue a reproduction in --out")
    p.add_argument(
        "--runs-from",
        nargs="+",
        metavar="DIR",
        default=[],
        help="take finished runs of the selected experiments from these earlier reproduce "
        "outputs instead of training them again (a set reproduced in parts, put together)",
    )
    _add_run_options(p)
    p.set_defaults(func=cmd_reproduce)


def _attribute_docs(cls: type) -> dict[str, str]:
    """{field: the docstring written under it} of a dataclass, whitespace collapsed."""
    import ast
    import inspect
    import textwrap

    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for field, doc in zip(body, body[1:], strict=False):
        if isinstance(field, ast.AnnAssign) and isinstance(doc, ast.Expr):
            if isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str):
                docs[field.target.id] = " ".join(doc.value.value.split())
    return docs


def _add_dataclass_flags(p: argparse.ArgumentParser, cls: type) -> None:
    """One ``--field-name`` flag per field of the dataclass ``cls``: its type, its default
    and its docstring as the help, so the flags cannot drift from the dataclass."""
    import dataclasses

    docs = _attribute_docs(cls)
    types = {"int": int, "float": float, "str": str}
    for f in dataclasses.fields(cls):
        kind = types[f.type if isinstance(f.type, str) else f.type.__name__]
        p.add_argument(
            "--" + f.name.replace("_", "-"),
            type=kind,
            default=f.default,
            help=docs[f.name].replace("%", "%%") + " (default %(default)s)",
        )


def _config_flag(p: argparse.ArgumentParser, name: str, **kwargs) -> None:
    """``--name`` for the config key ``name``: its type, default and help from `Config`."""
    from mjcomm.core import config as C

    f = C.FIELDS[name]
    kind = {"int": int, "float": float, "str": str}[f.type]
    p.add_argument(
        "--" + name.replace("_", "-"),
        type=kind,
        default=f.default,
        help=f"config key {name}: " + f.metadata["help"].replace("%", "%%") + " (default "
        "%(default)s)",
        **kwargs,
    )


def _add_discrete(sub) -> None:
    """The ``mjcomm discrete`` subcommand: one flag per `mjcomm.game.discrete.DiscreteConfig`
    field."""
    from mjcomm.game.discrete import DiscreteConfig

    p = sub.add_parser(
        "discrete",
        help="the discrete-channel domain (the paper's Task 1 and Task 2)",
        description="Train pairs x seeds sender-receiver pairs of the discrete-channel game with "
        "the exact expected loss, in two conditions (Zipf only; Zipf + energy), and write "
        "discrete.json and the policy / confusion figures to --out. Seconds on a CPU.",
    )
    p.add_argument("--out", required=True, help="output directory (must be new or empty)")
    _add_dataclass_flags(p, DiscreteConfig)
    p.add_argument("--force", action="store_true", help="overwrite a non-empty --out")
    p.set_defaults(func=cmd_discrete)


def _add_bench(sub) -> None:
    """The ``mjcomm bench`` subcommand."""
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


def build_parser() -> argparse.ArgumentParser:
    """The ``mjcomm`` command line: one subcommand per `_add_*` function."""
    parser = argparse.ArgumentParser(
        prog="mjcomm",
        description="Zero-shot emergent communication grounded in physics (MuJoCo MJX).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (
        _add_train,
        _add_quickstart,
        _add_eval,
        _add_render,
        _add_report,
        _add_reproduce,
        _add_discrete,
        _add_bench,
        _add_benchmark,
    ):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["benchmark", "compare"]:
        from mjcomm.zs.benchmark import BenchmarkError

        try:
            cmd_benchmark_compare(argv[2:])
        except BenchmarkError as e:
            _fail(str(e))
        return
    args = parser.parse_args(argv)
    args.argv = argv
    from mjcomm.core.checkpoint import CheckpointError
    from mjcomm.core.config import ConfigError
    from mjcomm.core.programs import compile_threads
    from mjcomm.core.sharding import ShardingError, initialize
    from mjcomm.methods import MethodError
    from mjcomm.physics.arm import ArmError
    from mjcomm.training.population import SignalStop
    from mjcomm.training.run import RunDirError, TrainingDivergedError, TrainingStoppedError
    from mjcomm.viz.render import RenderError
    from mjcomm.zs.benchmark import BenchmarkError
    from mjcomm.zs.pool import PoolError

    _enable_compilation_cache()
    # Ctrl-C or SIGTERM while training: checkpoint at the end of the chunk, then stop
    args.stop = SignalStop(announce=_announce)
    try:
        compile_threads()  # a bad MJCOMM_COMPILE_THREADS fails here, before any work
        initialize()
        args.func(args)
    except (
        ConfigError,
        ArmError,
        RunDirError,
        CheckpointError,
        RenderError,
        ShardingError,
        BenchmarkError,
        MethodError,
        PoolError,
    ) as e:
        _fail(str(e))
    except TrainingDivergedError as e:
        print(f"mjcomm: error: {e}", file=sys.stderr)
        sys.exit(EXIT_DIVERGED)
    except TrainingStoppedError as e:
        print(f"mjcomm: {e}", file=sys.stderr)
        sys.exit(128 + (args.stop.signum or 2))  # 130 for SIGINT, 143 for SIGTERM
    except KeyboardInterrupt:
        print("mjcomm: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
