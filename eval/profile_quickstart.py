"""Where a `mjcomm quickstart`'s minutes go: every phase and every program's tracing and compile.

Runs ``mjcomm quickstart`` in this process with JAX's compile log on and writes, beside the
quickstart's own run, ``profile.md``: wall time at which each phase started (training, evaluation,
report) and every tracing, lowering and XLA compilation that took over half a second, with the
commit and machine. ``--cold`` profiles a first run (a new, empty compilation cache).

    python eval/profile_quickstart.py --cold --out runs/qs-profile
"""

from __future__ import annotations

import argparse
import builtins
import logging
import os
import re
import sys
import time
from pathlib import Path

T0 = time.perf_counter()
EVENTS: list[tuple[float, str]] = []


def _now() -> float:
    return time.perf_counter() - T0


class _Log(logging.Handler):
    PATTERN = re.compile(
        r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation) (?:of )?(.*?) "
        r"(?:for jit )?in ([0-9.]+) sec"
    )

    def emit(self, record: logging.LogRecord) -> None:
        m = self.PATTERN.search(record.getMessage())
        if m and float(m.group(3)) > 0.5:
            EVENTS.append((_now(), f"{m.group(1)} {m.group(2)}: {float(m.group(3)):.1f} s"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/qs-profile", help="the quickstart's run directory")
    parser.add_argument(
        "--cold",
        action="store_true",
        help="use a new, empty compilation cache (a new user's first run) instead of yours",
    )
    args = parser.parse_args()
    if args.cold:
        import tempfile

        os.environ["MJCOMM_JAX_CACHE"] = tempfile.mkdtemp(prefix="mjcomm-cold-cache-")
    logging.getLogger("jax").addHandler(_Log())
    logging.getLogger("jax").setLevel(logging.WARNING)
    logging.getLogger("jax").propagate = False
    plain_print = builtins.print

    here = str(Path.cwd()) + os.sep

    def print_and_note(*a, **k):  # the quickstart's phase lines, time-stamped
        # paths relative to where it ran: the record names no folder of this machine
        text = " ".join(str(x) for x in a).replace(here, "")
        if k.get("file") in (None, sys.stdout) and text.strip() and not text.startswith(" "):
            EVENTS.append((_now(), text.strip().splitlines()[0][:100]))
        plain_print(*a, **k)

    import jax

    import mjcomm  # noqa: F401  (XLA flags first)

    jax.config.update("jax_log_compiles", True)
    from mjcomm import cli

    builtins.print = print_and_note
    try:
        cli.main(["quickstart", "--out", args.out, "--quiet", "--force"])
    finally:
        builtins.print = plain_print
    total = _now()
    import platform

    from mjcomm.core import checkpoint as ckpt

    prov = ckpt.provenance()
    cache = "empty at start" if args.cold else "as found"
    lines = [
        "# Profile of `mjcomm quickstart`",
        "",
        f"Command: `{' '.join(['python', *sys.argv])}`; wall time {total:.0f} s "
        f"(mjcomm imported at {0:.0f} s). Commit {prov['commit']}; {os.cpu_count()} CPU cores "
        f"({platform.processor() or platform.machine()}), jax {prov['versions'].get('jax')}; "
        f"compilation cache {cache}. Every tracing, lowering and compile over 0.5 s, and the "
        "quickstart's own lines, at the second they ended:",
        "",
        "| t (s) | event |",
        "| --- | --- |",
    ]
    lines += [f"| {t:.1f} | {text.replace('|', '/')} |" for t, text in EVENTS]
    out = Path(args.out) / "profile.md"
    out.write_text("\n".join(lines) + "\n")
    plain_print(f"profile written to {out} ({total:.0f} s in all)")


if __name__ == "__main__":
    main()
