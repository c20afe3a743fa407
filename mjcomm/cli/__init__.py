"""The ``mjcomm`` command line: the only package that knows argv, prints for humans and exits.

Subcommands: ``train``, ``quickstart``, ``eval``, ``render``, ``report`` (`mjcomm.cli.runs`),
``reproduce``, ``discrete`` (`mjcomm.cli.paper`), ``benchmark`` and ``bench``
(`mjcomm.cli.zs`). Bad input ends with a one-line ``mjcomm: error: ...`` on stderr and exit
status 2, with nothing written.
"""

from __future__ import annotations

import argparse
import sys

import mjcomm  # noqa: F401  (sets XLA flags before JAX starts)
from mjcomm.cli.common import (  # noqa: F401  (the names tests and scripts use)
    EXIT_DIVERGED,
    EXIT_USAGE,
    _announce,
    _fail,
)
from mjcomm.cli.paper import _add_discrete, _add_reproduce
from mjcomm.cli.runs import _add_eval, _add_quickstart, _add_render, _add_report, _add_train
from mjcomm.cli.zs import _add_bench, _add_benchmark, cmd_benchmark_compare, cmd_benchmark_table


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
    if argv[:2] in (["benchmark", "compare"], ["benchmark", "table"]):
        from mjcomm.zs.benchmark import BenchmarkError

        command = cmd_benchmark_compare if argv[1] == "compare" else cmd_benchmark_table
        try:
            command(argv[2:])
        except BenchmarkError as e:
            _fail(str(e))
        return
    args = parser.parse_args(argv)
    args.argv = argv
    from mjcomm.core.checkpoint import CheckpointError
    from mjcomm.core.config import ConfigError
    from mjcomm.core.programs import compile_threads, enable_compilation_cache
    from mjcomm.core.sharding import ShardingError, initialize
    from mjcomm.methods import MethodError
    from mjcomm.physics.arm import ArmError
    from mjcomm.training.population import SignalStop
    from mjcomm.training.run import RunDirError, TrainingDivergedError, TrainingStoppedError
    from mjcomm.viz.render import RenderError
    from mjcomm.zs.benchmark import BenchmarkError, BenchmarkStopped
    from mjcomm.zs.pool import PoolError

    enable_compilation_cache()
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
    except (TrainingStoppedError, BenchmarkStopped) as e:
        print(f"mjcomm: {e}", file=sys.stderr)
        sys.exit(128 + (args.stop.signum or 2))  # 130 for SIGINT, 143 for SIGTERM
    except KeyboardInterrupt:
        print("mjcomm: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
