"""The ``mjcomm`` command line: the only module that knows argv, prints for humans and exits.

Subcommands: ``train``, ``quickstart``, ``bench``. Bad input ends with a one-line
``mjcomm: error: ...`` on stderr and exit status 2, with nothing written.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import mjcomm  # noqa: F401  (sets XLA flags before JAX starts)

EXIT_USAGE = 2


def _enable_compilation_cache() -> None:
    import jax

    cache = os.environ.get("MJCOMM_JAX_CACHE") or str(Path.home() / ".cache" / "mjcomm" / "jax")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def _fail(message: str) -> None:
    print(f"mjcomm: error: {message}", file=sys.stderr)
    sys.exit(EXIT_USAGE)


def _config_help() -> str:
    from mjcomm.config import config_reference

    return "config keys (TOML file or --set key=value):\n  " + config_reference().replace(
        "\n", "\n  "
    )


def train_run(config, out: Path, force: bool, quiet: bool = False) -> dict:
    """Trains a population into ``out`` and returns its summary (see `mjcomm.run`)."""
    import jax
    import numpy as np
    from tqdm import tqdm

    from mjcomm import arm as A
    from mjcomm import checkpoint as ckpt
    from mjcomm import game as G
    from mjcomm import intents as I
    from mjcomm import population as Pop
    from mjcomm import run as R

    arm_path = A.resolve_arm_path(config.arm)
    if "/" in config.arm or config.arm.endswith(".xml"):
        config = config.replace(arm=str(arm_path.resolve()))
    arm = A.load_arm(config.arm)  # validates before anything is written
    game = G.make_game(arm, config)
    out = R.prepare_out_dir(out, force)
    R.write_record(out, config)
    log = R.MetricsLog(out)
    total = config.curriculum_iterations + config.iterations
    bar = tqdm(total=total, desc="training", unit="it", disable=quiet, dynamic_ncols=True)
    start = time.time()
    last: dict = {}

    def callback(phase, iteration, metrics):
        last.update(R.metrics_record(phase, iteration, metrics))
        log.write(last)
        sp, phi = np.nanmean(metrics["accuracy"]), np.mean(metrics["energy"])
        bar.set_postfix(phase=phase, sp=f"{sp:.3f}", energy=f"{phi:.3g}", refresh=False)
        bar.update(config.log_every)

    try:
        trainer = Pop.make_trainer(game)
        keys = Pop.pair_keys(config.seed, config.population_size)
        state = Pop.train(game, keys, callback, trainer)
    finally:
        bar.close()
        log.close()
    train_seconds = time.time() - start
    R.save_population(out, config, state.params)
    matrix = np.asarray(trainer.evaluate(state, jax.random.PRNGKey(config.seed + 1)))
    summary = {
        "sp_accuracy": np.diag(matrix).tolist(),
        "accuracy_matrix": matrix.tolist(),
        "majority_baseline": I.majority_baseline(game.probs),
        "intent_probs": game.probs.tolist(),
        "energy_per_intent": last.get("energy_per_intent"),
        "energy_unit": game.energy_unit,
        "eval_batch_size": config.eval_batch_size,
        "train_seconds": train_seconds,
        "notes": "sp_accuracy and accuracy_matrix come from fresh episodes (eval_batch_size per "
        "sender, eval key PRNGKey(seed + 1)); energy_per_intent is from the last logged batch.",
    }
    ckpt.atomic_write_json(out / "summary.json", summary)
    return summary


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
            f"best {f3(o['best_mean'])} ± {f3(o['best_std'])}, fold 0 (80/20) "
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


EVAL_KEYS = ("eval_batch_size", "observer_iterations", "observer_batch_size", "observer_folds")


def eval_run(run_dir: Path, force: bool, overrides: list[str] | None = None) -> dict:
    import json

    import jax

    from mjcomm import checkpoint as ckpt
    from mjcomm import config as C
    from mjcomm import game as G
    from mjcomm import metrics as M
    from mjcomm import run as R

    run_dir = Path(run_dir)
    target = run_dir / "eval.json"
    game, params = R.load_population(run_dir)
    changes = C.parse_overrides(overrides or [])
    for key in changes:
        if key not in EVAL_KEYS:
            raise C.ConfigError(
                f"eval --set {key}: only the evaluation keys {', '.join(EVAL_KEYS)} can be "
                "changed after training"
            )
    if changes:
        game = G.make_game(game.arm, C.from_dict(changes, base=game.config))
    if target.exists() and not force:
        raise R.RunDirError(f"{str(target)!r} exists: pass --force to evaluate again")
    lines = []
    if (run_dir / "metrics.jsonl").is_file():
        lines = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x]
    ev = M.evaluate_population(game, params, jax.random.PRNGKey(game.config.seed + 2), lines)
    ev["eval_config"] = {k: getattr(game.config, k) for k in EVAL_KEYS}
    ev["provenance"] = ckpt.provenance()
    ckpt.atomic_write_json(target, ev)
    return ev


def cmd_eval(args) -> None:
    ev = eval_run(Path(args.run_dir), args.force, args.set)
    print(format_eval(ev, f"evaluation of {args.run_dir}"))
    print(f"written to {Path(args.run_dir) / 'eval.json'}")


def cmd_train(args) -> None:
    from mjcomm import config as C

    config = C.load_config(args.config, args.set)
    summary = train_run(config, Path(args.out), args.force, args.quiet)
    print_summary(summary, Path(args.out))


def cmd_quickstart(args) -> None:
    from mjcomm import config as C

    config = C.load_config(C.bundled_config_path("quick"), args.set)
    out = Path(args.out)
    print(f"mjcomm quickstart: training the bundled quick config into {out}")
    summary = train_run(config, out, args.force, args.quiet)
    print_summary(summary, out)
    print("\nevaluating (SP, CP, external observer, energy diagnostics, causal check) ...")
    ev = eval_run(out, force=True)
    print(format_eval(ev, f"evaluation of {out}"))
    print(f"written to {out / 'eval.json'}")


def cmd_discrete(args) -> None:
    from mjcomm import checkpoint as ckpt
    from mjcomm import discrete as D
    from mjcomm import plots
    from mjcomm.run import prepare_out_dir

    cfg = D.DiscreteConfig(
        task=args.task,
        pairs=args.pairs,
        seeds=args.seeds,
        seed=args.seed,
        energy_weight=args.energy_weight,
        iterations=args.iterations,
        learning_rate=args.learning_rate,
        init_scale=args.init_scale,
        anneal_from=args.anneal_from,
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

    from mjcomm import bench

    # Compile times are measured cold: the persistent compilation cache is off for the benchmark.
    jax.config.update("jax_enable_compilation_cache", False)

    bench.main(args)


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """--set, --force and --quiet, shared by the commands that train a population."""
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key (repeatable), e.g. --set n_intents=10",
    )
    p.add_argument("--force", action="store_true", help="overwrite a non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mjcomm",
        description="Zero-shot emergent communication grounded in physics (MuJoCo MJX).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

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
    p.add_argument("--out", required=True, help="run directory to create (must be new or empty)")
    _add_run_options(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "quickstart",
        help="train the bundled quick config and print a summary",
        description="Train the bundled quick config (N=5 intents, Zipf + energy, a few pairs; a "
        "few minutes on 2 CPU cores) and print self-play accuracy per pair beside the majority "
        "baseline, and the energy per intent.",
    )
    p.add_argument("--out", default="runs/quickstart", help="run directory (default: %(default)s)")
    _add_run_options(p)
    p.set_defaults(func=cmd_quickstart)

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
        help="override an evaluation key: " + ", ".join(EVAL_KEYS),
    )
    p.set_defaults(func=cmd_eval)

    from mjcomm.discrete import DiscreteConfig

    d = DiscreteConfig()
    p = sub.add_parser(
        "discrete",
        help="the discrete-channel domain (the paper's Task 1 and Task 2)",
        description="Train pairs x seeds sender-receiver pairs of the discrete-channel game with "
        "the exact expected loss, in two conditions (Zipf only; Zipf + energy), and write "
        "discrete.json and the policy / confusion figures to --out. Seconds on a CPU.",
    )
    p.add_argument(
        "--task",
        type=int,
        default=d.task,
        help="1 (10 actions, Phi(a) = a + 1 for "
        "a = 0..9) or 2 (17 actions with degenerate energies); default %(default)s",
    )
    p.add_argument("--out", required=True, help="output directory (must be new or empty)")
    p.add_argument(
        "--pairs", type=int, default=d.pairs, help="pairs per seed (default %(default)s)"
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=d.seeds,
        help="independent populations; mean ± std over them (default %(default)s)",
    )
    p.add_argument("--seed", type=int, default=d.seed, help="root seed (default %(default)s)")
    p.add_argument(
        "--energy-weight",
        type=float,
        default=d.energy_weight,
        help="lambda of the Zipf + energy condition (default %(default)s)",
    )
    p.add_argument("--iterations", type=int, default=d.iterations, help="Adam steps")
    p.add_argument("--learning-rate", type=float, default=d.learning_rate, help="Adam step size")
    p.add_argument(
        "--init-scale",
        type=float,
        default=d.init_scale,
        help="std of the initial logits (default %(default)s; 1.0 = plain random start)",
    )
    p.add_argument(
        "--anneal-from",
        type=float,
        default=d.anneal_from,
        help="energy curriculum: start lambda here and decay it geometrically over "
        "the first half of training (default %(default)s: off)",
    )
    p.add_argument("--force", action="store_true", help="overwrite a non-empty --out")
    p.set_defaults(func=cmd_discrete)

    p = sub.add_parser(
        "bench",
        help="measure training throughput, compile time and vmap speed-up",
        description="Training throughput in physics steps per second (forward + backward through "
        "mjx.step) for a population x batch x horizon, the compile time, MJX forward-only "
        "throughput of the same rollouts, and the ratio of one vmapped population step to P "
        "sequential single-pair steps. Prints a table; --out also writes JSON.",
    )
    p.add_argument("--pairs", type=int, default=4, help="population size P (default: %(default)s)")
    p.add_argument(
        "--batch", type=int, default=128, help="episodes per pair (default: %(default)s)"
    )
    p.add_argument("--horizon", type=int, default=5, help="policy steps T (default: %(default)s)")
    p.add_argument("--substeps", type=int, default=6, help="physics steps per policy step")
    p.add_argument(
        "--iterations",
        type=int,
        default=5,
        help="timed iterations per measurement (default: %(default)s)",
    )
    p.add_argument("--arm", default="arm4", help="bundled arm name or MJCF path")
    p.add_argument(
        "--skip-sequential",
        action="store_true",
        help="skip the P sequential single-pair measurement",
    )
    p.add_argument("--out", help="also write the figures as JSON to this file")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    from mjcomm.arm import ArmError
    from mjcomm.checkpoint import CheckpointError
    from mjcomm.config import ConfigError
    from mjcomm.run import RunDirError

    _enable_compilation_cache()
    try:
        args.func(args)
    except (ConfigError, ArmError, RunDirError, CheckpointError) as e:
        _fail(str(e))
    except KeyboardInterrupt:
        print("mjcomm: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
