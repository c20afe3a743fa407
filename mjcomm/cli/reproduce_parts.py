"""What a reproduction is made of: its experiments, the folder it writes (its runs, those
imported with ``--runs-from``) and the log of its invocations (`mjcomm.cli.reproduce`)."""

from __future__ import annotations

import json
import time
from pathlib import Path

CURVES = {
    "paper_n10_uniform": "uniform",
    "paper_n10_zipf": "Zipf",
    "paper_n10_uniform_energy": "uniform + energy",
    "paper_n10_traj_nocurr": "Zipf + energy",
}
OBSERVER = [
    f"paper_n{n}_{inp}_{curr}"
    for n in (2, 5, 10)
    for inp in ("traj", "energy")
    for curr in ("nocurr", "curr")
]
BEYOND = {
    f"beyond_n{n}_{inp}": f"paper_n{n}_{inp}_nocurr"
    for n in (2, 5, 10)
    for inp in ("traj", "energy")
}
"""Beyond the paper: each frequency-ordered run and the paper-method run it is compared with."""
GROUPS = {
    "curves": list(CURVES),
    "observer": OBSERVER,
    "beyond": list(BEYOND),
    "n2": [x for x in OBSERVER if x.startswith("paper_n2_")],
    "n5": [x for x in OBSERVER if x.startswith("paper_n5_")],
    "n10": [x for x in OBSERVER if x.startswith("paper_n10_")],
}
ALL = ["curves", "observer", "beyond", "discrete"]


LOG_NAME = "reproduce.log.jsonl"
STOPPED = "stopped: "
"""How the log line of an invocation stopped on request (a signal) begins."""


class InvocationLog:
    """Appends every progress line of one ``mjcomm reproduce`` invocation to
    ``OUT/reproduce.log.jsonl`` as it happens, one JSON object per line::

        {"invocation": k, "utc": "...", "t_s": seconds since this invocation began,
         "event": "start" | "done" | a progress line,
         "command": "...", "devices": [...], "commit": "..." (start only)}

    A line is flushed as soon as it is written, so an invocation that is killed (a timeout, a
    lost machine) still leaves its progress, and `read_invocations` can count its wall time up
    to its last line. ``--resume`` appends to the same file.
    """

    def __init__(self, out: Path, command: str, devices: list[str], commit: str):
        self.path = Path(out) / LOG_NAME
        self.invocation = len(read_invocations(self.path))
        self.start = time.time()
        size = self.path.stat().st_size if self.path.is_file() else 0
        torn = size > 0 and not self.path.read_bytes().endswith(b"\n")
        self._file = self.path.open("a", encoding="utf-8")
        if torn:  # a killed invocation's last write: end it so the next line parses
            self._file.write("\n")
        self.write("start", command=command, devices=devices, commit=commit)

    def write(self, event: str, **extra) -> None:
        """Appends one event, stamped with the UTC time and the seconds since the start."""
        record = {
            "invocation": self.invocation,
            "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "t_s": round(time.time() - self.start, 3),
            "event": event,
            **extra,
        }
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class _NoLog:
    """`InvocationLog`'s stand-in in a process that writes nothing."""

    def __init__(self):
        self.start = time.time()

    def write(self, event: str, **extra) -> None:
        pass

    def close(self) -> None:
        pass


def read_invocations(path: Path) -> list[dict]:
    """The invocations recorded in a ``reproduce.log.jsonl``, oldest first.

    Returns:
        one dict per invocation: ``command``, ``started_utc``, ``wall_s`` (seconds to its last
        recorded line, so a lower bound for an invocation that was cut off), ``completed``
        (whether it logged "done"), ``stopped`` (whether it stopped on request, e.g. SIGTERM,
        with a checkpoint at the end of its chunk), ``devices`` and ``commit`` (None in a log
        written before they were recorded). A torn last line (a killed write) is skipped.
    """
    path = Path(path)
    if not path.is_file():
        return []
    runs: dict[int, dict] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
            k = int(rec["invocation"])
        except (ValueError, KeyError, TypeError):
            continue
        run = runs.setdefault(
            k,
            {
                "command": None,
                "started_utc": rec.get("utc"),
                "wall_s": 0.0,
                "completed": False,
                "stopped": False,
                "devices": None,
                "commit": None,
            },
        )
        if rec.get("event") == "start":
            for key in ("command", "devices", "commit"):
                run[key] = rec.get(key)
            run["started_utc"] = rec.get("utc")
        run["wall_s"] = max(run["wall_s"], float(rec.get("t_s", 0.0)))
        run["completed"] = run["completed"] or rec.get("event") == "done"
        run["stopped"] = run["stopped"] or str(rec.get("event", "")).startswith(STOPPED)
    return [runs[k] for k in sorted(runs)]


def per_invocation(record: dict, key: str) -> list[str | None]:
    """The ``devices`` (joined) or ``commit`` of each invocation of a reproduce.json, oldest
    first; None for one logged before they were recorded. The last invocation falls back to
    the record's own provenance."""
    provenance = record.get("provenance", {})
    invocations = record.get("invocations") or [{}]
    values = [inv.get(key) for inv in invocations]
    if values[-1] is None:
        values[-1] = provenance.get(key)
    return [", ".join(v) if isinstance(v, list) else v for v in values]


def describe_per_invocation(values: list[str | None]) -> str:
    """``["A", "A", "B"]`` -> ``"A (invocations 1-2), B (invocation 3)"``; one value alone is
    given bare; None reads "not recorded"."""
    groups: dict[str, list[int]] = {}
    for k, value in enumerate(values, 1):
        groups.setdefault(value or "not recorded", []).append(k)
    if len(groups) == 1:
        return next(iter(groups))

    def span(ks: list[int]) -> str:
        if ks == list(range(ks[0], ks[-1] + 1)) and len(ks) > 1:
            return f"invocations {ks[0]}-{ks[-1]}"
        return ("invocation " if len(ks) == 1 else "invocations ") + ", ".join(map(str, ks))

    return ", ".join(f"{value} ({span(ks)})" for value, ks in groups.items())


IMPORTED_NAME = "imported.json"


def run_dirs(out: Path, names: list[str]) -> dict[str, Path]:
    """Where each run of the reproduction in ``out`` is: ``out/runs/NAME`` if it is there, else
    the directory ``out/imported.json`` records for it (``--runs-from``), else
    ``out/runs/NAME`` (a run still to train)."""
    out = Path(out)
    path = out / IMPORTED_NAME
    recorded: dict[str, str] = {}
    if path.is_file():
        for entry in json.loads(path.read_text()).values():
            recorded.update(entry.get("run_dirs", {}))
    found = {}
    for name in names:
        own = out / "runs" / name
        found[name] = own if own.exists() or name not in recorded else out / recorded[name]
    return found


def imported_figure(out: Path, names: list[str], figure: str) -> str | None:
    """``figure``'s path from ``out`` when a source of ``--runs-from`` holds that figure and
    its runs ``names`` are the very run directories of this reproduction's (so the figure,
    drawn from them, is the same), else None."""
    import os

    path = Path(out) / IMPORTED_NAME
    if not names or not path.is_file():
        return None
    ours = {n: d.resolve() for n, d in run_dirs(out, names).items()}
    for entry in json.loads(path.read_text()).values():
        if "path_from_out" not in entry:
            continue
        source = Path(out) / entry["path_from_out"]
        theirs = {n: d.resolve() for n, d in run_dirs(source, names).items()}
        if theirs == ours and (source / figure).is_file():
            return os.path.relpath((source / figure).resolve(), Path(out).resolve())
    return None
