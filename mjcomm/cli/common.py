"""Helpers every `mjcomm` subcommand shares: exit codes, one-line errors, and the flags built
from config keys and dataclasses (the compilation cache: `mjcomm.core.programs`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXIT_USAGE = 2


EXIT_DIVERGED = 3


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


def write_recipe_json(path: Path, script: str, argv: list[str] | None, figures: dict) -> None:
    """Writes a recipe's figures to ``path`` as JSON, with the command that made them
    (``python SCRIPT`` and ``argv``, or the process's own arguments when None) and the
    provenance (`mjcomm.core.checkpoint.provenance`: commit, machine, versions)."""
    import json

    from mjcomm.core import checkpoint as ckpt

    command = " ".join([f"python {script}", *(sys.argv[1:] if argv is None else argv)])
    record = {**figures, "command": command, "provenance": ckpt.provenance()}
    path.write_text(json.dumps(record, indent=1) + "\n")


def trained_runs_args(
    tool: str, description: str, episodes: int, episodes_help: str, argv: list[str] | None
) -> argparse.Namespace:
    """The arguments of a recipe that reads trained run directories (``eval/message_costs.py``,
    ``eval/mirror_cp.py``): ``runs`` (paths), ``--episodes`` (default ``episodes``) and
    ``--out`` (a JSON file). Exits with one line naming the bad value when ``--episodes`` < 1
    or a path holds no trained population."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("runs", nargs="+", type=Path, help="trained run directories")
    parser.add_argument("--episodes", type=int, default=episodes, help=episodes_help)
    parser.add_argument("--out", type=Path, help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        sys.exit(f"{tool}: --episodes {args.episodes}: use 1 or more")
    for d in args.runs:
        if not (d / "population.npz").is_file():
            sys.exit(f"{tool}: {d} holds no trained population: pass a run directory")
    from mjcomm.core.programs import enable_compilation_cache

    enable_compilation_cache()  # as the mjcomm commands have it
    return args
