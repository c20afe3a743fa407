"""The paper's subcommands: ``reproduce`` (every table, `mjcomm.cli.reproduce`) and ``discrete``
(the discrete-channel domain, `mjcomm.game.discrete`)."""

from __future__ import annotations

import time
from pathlib import Path

from mjcomm.cli.common import (
    _add_dataclass_flags,
    _add_run_options,
    _fail,
)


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
