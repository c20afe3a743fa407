"""Where the test suite's minutes go: every XLA compile and tracing, by test file and by program.

Runs ``python -m pytest`` (the project's own options: two workers, file by file) with JAX's
compile log captured in every process, the workers and the ``mjcomm`` subprocesses the tests
start, and writes ``DIR/profile.md``: the suite's wall time, the compile and tracing seconds
summed over processes, by test file, the largest single compiles and tracings, the programs
compiled again and again, and the tail of small compiles (the eager operations), with the
commit and machine. ``--cold`` runs it as CI does, with a new, empty compilation cache.

    python eval/profile_suite.py --cold --out runs/suite-profile [-- PYTEST ARGS]

The log is captured by a ``sitecustomize`` module put first on ``PYTHONPATH`` for the run
(it shadows one of the environment's own, if any); it writes at the compile log's DEBUG level
to its own files, so nothing reaches a test's captured output.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HOOK = '''\
import json, logging, os, time
_dir = os.environ.get("MJCOMM_PROFILE_LOG")
if _dir:
    class _Log(logging.Handler):
        def emit(self, record):
            msg = record.getMessage()
            if msg.startswith("Finished ") or "cache hit" in msg:
                with open(os.path.join(_dir, f"{os.getpid()}.jsonl"), "a") as f:
                    test = os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]
                    f.write(json.dumps({"t": time.time(), "test": test, "msg": msg[:300]}) + "\\n")
    for name in ("jax._src.dispatch", "jax._src.compiler"):
        logger = logging.getLogger(name)
        logger.setLevel(logging.DEBUG)
        logger.propagate = False
        logger.addHandler(_Log())
'''
"""The capturing module: JAX's dispatch and compiler loggers, at DEBUG, into one file per
process (the test running is the one pytest names in ``PYTEST_CURRENT_TEST``)."""

COMPILE = re.compile(r"Finished XLA compilation of (.*) in ([0-9.e-]+) sec")
TRACE = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion) (.*?) in ([0-9.e-]+) sec")


def read_events(log_dir: Path) -> list[dict]:
    """Every logged event: {'pid', 't', 'test', 'kind' (compile|trace|hit), 'program', 's'}."""
    events = []
    for path in sorted(log_dir.glob("*.jsonl")):
        for line in path.read_text().splitlines():
            row = json.loads(line)
            msg = row["msg"]
            base = {"pid": path.stem, "t": row["t"], "test": row["test"]}
            if m := COMPILE.match(msg):
                events.append(dict(base, kind="compile", program=m[1], s=float(m[2])))
            elif m := TRACE.match(msg):
                name = m[2].removesuffix(" for jit")
                events.append(dict(base, kind="trace", program=name, s=float(m[3])))
            elif "cache hit" in msg:
                events.append(dict(base, kind="hit", program=msg.split("'")[1], s=0.0))
    return events


def summarise(events: list[dict], top: int = 25) -> list[str]:
    """The markdown tables of `main`'s profile.md (without its header)."""
    compile_s = [e for e in events if e["kind"] == "compile"]
    trace_s = [e for e in events if e["kind"] == "trace"]
    by_file: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0])
    for e in compile_s + trace_s:
        by_file[e["test"].split("::")[0] or "(outside a test)"][e["kind"] == "trace"] += e["s"]
    small = [e["s"] for e in compile_s if e["s"] < 1.0]
    lines = [
        f"XLA compiles: {len(compile_s)}, {sum(e['s'] for e in compile_s):.0f} s summed over "
        f"processes; tracing and lowering: {sum(e['s'] for e in trace_s):.0f} s; compiles under "
        f"1 s: {len(small)}, {sum(small):.0f} s; compilation-cache hits: "
        f"{sum(e['kind'] == 'hit' for e in events)}; processes: {len({e['pid'] for e in events})}.",
        "",
        "| test file | compile (s) | tracing and lowering (s) |",
        "| --- | --- | --- |",
    ]
    for name, (c, t) in sorted(by_file.items(), key=lambda x: -sum(x[1])):
        lines.append(f"| {name} | {c:.1f} | {t:.1f} |")
    lines += ["", f"The {top} largest compiles and tracings:", ""]
    lines += ["| s | what | program | test |", "| --- | --- | --- | --- |"]
    for e in sorted(compile_s + trace_s, key=lambda e: -e["s"])[:top]:
        lines.append(f"| {e['s']:.1f} | {e['kind']} | {e['program']} | {e['test']} |")
    again: dict[str, list[float]] = collections.defaultdict(list)
    for e in compile_s:
        again[e["program"]].append(e["s"])
    lines += ["", "Programs compiled more than once (summed, largest first):", ""]
    lines += ["| program | compiles | s |", "| --- | --- | --- |"]
    repeated = [(k, v) for k, v in again.items() if len(v) > 1]
    for name, times in sorted(repeated, key=lambda x: -sum(x[1]))[:top]:
        lines.append(f"| {name} | {len(times)} | {sum(times):.1f} |")
    return lines


def _cpu_model() -> str:
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    field = {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in info.splitlines())}
    family, model = field.get("cpu family"), field.get("model")
    return f"{field.get('model name', '?')} (family {family}, model {model})"


def _shown(argv: list[str], out: Path) -> str:
    """The command line as recorded: ``--out`` relative to the working directory, or ``DIR``
    when it lies elsewhere, so the record names no folder of this machine."""
    try:
        where = str(out.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        where = "DIR"
    return " ".join(where if a == str(out) else a for a in argv)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder for profile.md and the raw log")
    parser.add_argument("--cold", action="store_true", help="a new, empty compilation cache")
    parser.add_argument("pytest_args", nargs="*", help="after --: passed on to pytest")
    args = parser.parse_args()
    out = Path(args.out)
    log_dir, site = out / "log", out / "site"
    for folder in (log_dir, site):
        folder.mkdir(parents=True, exist_ok=True)
    if any(log_dir.iterdir()):
        sys.exit(f"error: {log_dir} is not empty: give a new --out")
    (site / "sitecustomize.py").write_text(HOOK)
    env = dict(os.environ, MJCOMM_PROFILE_LOG=str(log_dir.resolve()))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site.resolve()), env.get("PYTHONPATH")]))
    if args.cold:
        env["MJCOMM_JAX_CACHE"] = tempfile.mkdtemp(prefix="mjcomm-cold-cache-")
    from mjcomm.core import checkpoint as ckpt

    prov = ckpt.provenance()  # before the run: the commit and tree the suite ran from
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", *args.pytest_args], env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    (out / "pytest.txt").write_text(proc.stdout + proc.stderr)
    summary = next(
        (ln.strip("= ") for ln in reversed(proc.stdout.splitlines()) if " in " in ln), "?"
    )
    lines = [
        "# Profile of the test suite",
        "",
        f"Command: `python eval/profile_suite.py {_shown(sys.argv[1:], out)}`; pytest: {summary} "
        f"(exit {proc.returncode}), {wall:.0f} s with start-up. Commit {prov['commit']}; "
        f"{os.cpu_count()} CPU cores, {_cpu_model()}; jax {prov['versions'].get('jax')}; "
        f"compilation cache {'empty at start' if args.cold else 'as found'}.",
        "",
        *summarise(read_events(log_dir)),
    ]
    (out / "profile.md").write_text("\n".join(lines) + "\n")
    print(f"profile written to {out / 'profile.md'} (pytest exit {proc.returncode})")
    sys.exit(proc.returncode)


if __name__ == "__main__":
    main()
