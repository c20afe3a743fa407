"""The subcommands of one run: ``train``, ``quickstart``, ``eval``, ``render`` and ``report``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from mjcomm.cli.common import (
    _add_run_options,
    _config_help,
    _fail,
    _index_list,
    _size,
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
