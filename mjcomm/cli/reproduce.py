"""``mjcomm reproduce``: the paper's experiments, one command, mjcomm's figures beside the paper's.

Experiments (names for ``--only``):

- ``curves``: the four conditions' SP and CP learning curves at N = 10 (uniform, Zipf,
  uniform + energy, Zipf + energy), configs ``paper_n10_{uniform,zipf,uniform_energy}`` and
  ``paper_n10_traj_nocurr``.
- ``observer``: the 2 x 2 external-observer tables for N = 2, 5, 10, without and with the
  torque curriculum (``paper_n{2,5,10}_{traj,energy}_{nocurr,curr}``); ``n2``, ``n5``, ``n10``
  select one N.
- ``beyond``: beyond the paper, the six observer experiments without the torque curriculum
  trained with mjcomm's frequency-ordered method (``beyond_n{2,5,10}_{traj,energy}``: intents
  added in order of frequency, action noise as a joint disturbance), in a table beside the
  paper's method and the paper's figures.
- ``discrete``: the discrete domain's Task 1 and Task 2.
- any single config name, e.g. ``paper_n5_traj_curr``.

The selected runs train as one population (`mjcomm.training.grid`: one compile, one large batch) and
are evaluated together. Every run gets its ordinary run directory ``OUT/runs/NAME``; the
grid's checkpoint lives in ``OUT/grids/``. A finished step is skipped and an interrupted grid
resumes from its checkpoint, so ``--resume`` continues a reproduction that was cut off.
``--scale S`` shrinks batch sizes and iteration counts by S (for a CPU); the
population, horizon, noise and every other setting stay at the paper's values.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

from mjcomm.core import checkpoint as ckpt
from mjcomm.core import config as C
from mjcomm.training import run as R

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


class ReproduceError(ValueError):
    """A bad ``--only`` name, ``--scale`` or ``--set`` override."""


def select(only: list[str] | None) -> tuple[list[str], bool]:
    """(config names in run order, whether the discrete tasks run) for ``--only`` names."""
    names, discrete = [], False
    for item in only or ALL:
        if item == "discrete":
            discrete = True
        elif item in GROUPS:
            names += GROUPS[item]
        elif item in CURVES or item in OBSERVER or item in BEYOND:
            names.append(item)
        else:
            raise ReproduceError(
                f"--only {item!r}: use curves, observer, n2, n5, n10, beyond, discrete or a "
                "config name such as paper_n5_traj_curr"
            )
    return list(dict.fromkeys(names)), discrete


def scaled(config: C.Config, scale: float) -> C.Config:
    """``config`` with batch sizes and iteration counts multiplied by ``scale`` (0 < s <= 1)."""
    if not 0 < scale <= 1:
        raise ReproduceError(f"--scale {scale}: must be in (0, 1] (1: the paper's scale)")
    if scale == 1:
        return config
    log = max(1, round(config.log_every * scale))

    def its(n):
        return 0 if n == 0 else max(log, round(n * scale / log) * log)

    observer = config.observer_iterations or (500 if config.n_intents <= 5 else 1000)
    return config.replace(
        batch_size=max(16, round(config.batch_size * scale)),
        eval_batch_size=max(64, round(config.eval_batch_size * scale)),
        observer_batch_size=max(16, round(config.observer_batch_size * scale)),
        iterations=its(config.iterations),
        curriculum_iterations=its(config.curriculum_iterations),
        observer_iterations=max(1, round(observer * scale)),
        log_every=log,
        checkpoint_every=10 * log,
    )


def experiment_configs(names: list[str], scale: float, overrides: list[str]) -> dict:
    out = {}
    for name in names:
        cfg = C.load_config(C.bundled_config_path(name))
        cfg = scaled(cfg, scale)
        if overrides:
            cfg = C.from_dict(C.parse_overrides(overrides), base=cfg)
        out[name] = cfg
    check_table_cells(out, overrides)
    return out


def check_table_cells(configs: dict[str, C.Config], overrides: list[str]) -> None:
    """Raises ReproduceError, before anything runs, where ``--set`` overrides give two of the
    observer experiments the same cell of the observer tables (`mjcomm.evaluation.paper.cell`), e.g.
    ``curriculum_iterations=0`` turns every curriculum run into its no-curriculum twin."""
    from mjcomm.evaluation import paper

    given = f"--set {' '.join(overrides)} gives" if overrides else "the configs give"
    seen: dict = {}
    for name in (n for n in configs if n in OBSERVER):
        n, curriculum, reads = key = paper.cell(configs[name].to_dict())
        if key in seen:
            raise ReproduceError(
                f"{given} {seen[key]} and {name} the same cell of the "
                f"observer tables (N={n}, curriculum {'on' if curriculum else 'off'}, "
                f"receivers read {reads}): drop that override, or leave the tables out with "
                "--only curves beyond discrete"
            )
        seen[key] = name


def grid_groups(configs: dict[str, C.Config]) -> list[dict[str, C.Config]]:
    """The runs cut into grids: runs that differ only in `mjcomm.training.grid.CONDITION_FIELDS`
    share
    one (all the paper's experiments do, at any ``--scale``)."""
    from mjcomm.training import grid as Gr

    groups: dict[str, dict[str, C.Config]] = {}
    for name, cfg in configs.items():
        shared = {k: v for k, v in cfg.to_dict().items() if k not in Gr.CONDITION_FIELDS}
        groups.setdefault(json.dumps(shared, sort_keys=True), {})[name] = cfg
    return list(groups.values())


BOOKKEEPING_FIELDS = C.COMPUTATION_KEYS
"""Config keys that change no figure of a run (`mjcomm.core.config.COMPUTATION_KEYS`: how often it
saves, whether the backward pass rematerialises physics steps, how the physics step's small
linear algebra runs, how many devices share the population), left out when a run directory
found in ``OUT`` or imported with ``--runs-from`` is matched to its experiment."""

IMPORTED_NAME = "imported.json"


def config_differences(a: C.Config, b: C.Config) -> list[str]:
    """The config keys, other than `BOOKKEEPING_FIELDS`, in which ``a`` and ``b`` differ."""
    da, db = a.to_dict(), b.to_dict()
    return sorted(
        k for k in da.keys() | db.keys() if k not in BOOKKEEPING_FIELDS and da.get(k) != db.get(k)
    )


def check_sources(sources: list[Path]) -> None:
    """Raises `ReproduceError` for a ``--runs-from`` folder that no reproduction wrote."""
    for source in map(Path, sources):
        has_runs = (source / "runs").is_dir() or (source / IMPORTED_NAME).is_file()
        if not (source / "reproduce.json").is_file() or not has_runs:
            raise ReproduceError(
                f"--runs-from {str(source)!r}: not the output of mjcomm reproduce (it needs "
                f"reproduce.json and runs/ or {IMPORTED_NAME})"
            )


def plan_imports(
    out: Path, configs: dict[str, C.Config], sources: list[Path], fresh: bool = False
) -> list[tuple[str, Path]]:
    """The runs ``--runs-from`` takes, as (experiment name, source folder), checked before
    anything is written.

    For every selected experiment that ``out`` has not finished, the first source whose
    ``runs/NAME`` holds summary.json and eval.json is chosen. Raises `ReproduceError` when that
    run is another experiment (its config differs but for `BOOKKEEPING_FIELDS`), or when
    ``out`` holds an unfinished run of that name. ``fresh``: ``out`` is about to be emptied,
    so what it holds now does not count.
    """
    check_sources(sources)
    plan = []
    have = {} if fresh else run_dirs(out, list(configs))
    for name, cfg in configs.items():
        target = Path(out) / "runs" / name
        if not fresh and (have[name] / "eval.json").is_file():
            continue
        for source in map(Path, sources):
            src = run_dirs(source, [name])[name]
            if not ((src / "summary.json").is_file() and (src / "eval.json").is_file()):
                continue
            differ = config_differences(R.read_config(src), cfg)
            if differ:
                raise ReproduceError(
                    f"--runs-from {str(source)!r}: its run {name} is another experiment "
                    f"(differs in {', '.join(differ)}); leave that source out or use the same "
                    "--scale and --set"
                )
            if not fresh and target.exists():
                raise ReproduceError(
                    f"{str(target)!r} holds an unfinished run, so {name} cannot be taken from "
                    f"{str(source)!r}: remove that folder or leave --runs-from out"
                )
            plan.append((name, source))
            break
    return plan


def import_runs(out: Path, plan: list[tuple[str, Path]], log=print) -> dict:
    """Records the planned runs (`plan_imports`) in ``out/imported.json`` (``--runs-from``);
    nothing is copied: `run_dirs` finds each run in its source.

    ``imported.json``, which later invocations keep, holds per source its path as given and
    from ``out`` (``path_from_out``), its commit, devices, command and wall time, the runs
    taken and each one's directory relative to ``out`` (``run_dirs``: where the source itself
    took a run from elsewhere, that place).

    Args:
        out: the reproduction's output directory.
        plan: (experiment name, source folder) pairs.
        log: prints one line per run taken.

    Returns:
        the contents of ``out/imported.json``: {source path: record}.
    """
    import os

    out = Path(out)
    path = out / IMPORTED_NAME
    imported = json.loads(path.read_text()) if path.is_file() else {}
    for name, source in plan:
        where = run_dirs(source, [name])[name]
        log(f"{name}: taken from {source} (recorded in {IMPORTED_NAME}, not copied)")
        if str(source) not in imported:
            record = json.loads((source / "reproduce.json").read_text())
            imported[str(source)] = {
                "path_from_out": os.path.relpath(source.resolve(), out.resolve()),
                "runs": [],
                "run_dirs": {},
                "command": record.get("command"),
                "commit": describe_per_invocation(per_invocation(record, "commit")),
                "devices": describe_per_invocation(per_invocation(record, "devices")),
                "wall_s": record.get("total_wall_s", record.get("wall_s")),
                "wall_of_every_invocation": "total_wall_s" in record
                and not record.get("earlier_invocations_unrecorded", False),
            }
        imported[str(source)]["runs"].append(name)
        run_dir = os.path.relpath(where.resolve(), out.resolve())
        imported[str(source)].setdefault("run_dirs", {})[name] = run_dir
        ckpt.atomic_write_json(path, imported)
    return imported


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


def _run_grid(configs: dict[str, C.Config], out: Path, progress: bool, log, stop=None) -> dict:
    """Trains (or resumes) the unfinished runs of one grid together, then evaluates every run
    without an eval.json together; returns the timings."""
    import hashlib

    from mjcomm.training import grid as Gr

    dirs = run_dirs(out, list(configs))
    for name, cfg in configs.items():
        if R.is_run(dirs[name]) and config_differences(R.read_config(dirs[name]), cfg):
            raise R.RunDirError(
                f"{str(dirs[name])!r} holds a run of another config: use a new --out or --force"
            )
    timing: dict = {"runs": list(configs)}
    todo = {n: c for n, c in configs.items() if not (dirs[n] / "summary.json").is_file()}
    grid = evaluation = None
    if todo:
        gid = hashlib.sha256(",".join(todo).encode()).hexdigest()[:12]
        log(
            f"training {len(todo)} runs as one population of {len(todo)} x "
            f"{next(iter(todo.values())).population_size} pairs"
        )
        t0 = time.time()
        grid = Gr.Grid(todo)
        ahead: list = []

        def traced() -> None:
            # the evaluation of exactly these runs comes next: its programs trace and compile
            # beside the training, from the moment the training's first chunk is traced
            if len(todo) == len(configs):
                ahead.append(Gr.start_evaluation(grid))

        def started() -> None:
            log(f"  first chunk compiled and running, {time.time() - t0:.0f} s")

        grid = Gr.train_grid(
            todo,
            dirs,
            out / "grids" / gid,
            progress=progress,
            checkpoint_every=next(iter(todo.values())).checkpoint_every,
            log=lambda line: log(f"  {line}"),
            grid=grid,
            started=started,
            stop=stop,
            traced=traced,
        )
        timing["train_s"] = time.time() - t0
        timing["grid"] = grid.timing
        evaluation = ahead[0] if ahead else None
    pending = {n: c for n, c in configs.items() if not (dirs[n] / "eval.json").is_file()}
    if pending:
        t1 = time.time()
        reuse = grid if grid is not None and grid.names == list(pending) else None
        if evaluation is not None and reuse is not None:
            ready = evaluation.done() and evaluation.result().ready()
            ahead = "compiled beside training" if ready else "still compiling"
            log(f"evaluating {len(pending)} runs at once (programs {ahead})")
            evaluation = evaluation.result()
        else:
            log(f"evaluating {len(pending)} runs at once")
            evaluation = None
        Gr.evaluate_grid(pending, dirs, reuse, evaluation)
        timing["eval_s"] = time.time() - t1
        if evaluation is not None:
            timing["eval_ahead"] = evaluation.seconds
    return timing


def learning_curves_figure(out: Path, names: list[str]) -> str | None:
    from mjcomm.viz import plots

    curves = [n for n in names if n in CURVES]
    if not curves:
        return None
    theirs = imported_figure(out, curves, "learning_curves.png")
    if theirs is not None:
        return theirs  # the same runs' figure, where they were taken from
    dirs = run_dirs(out, curves)
    runs = {CURVES[name]: R.read_metrics(dirs[name]) for name in curves}
    # no one baseline line: the conditions' intent distributions differ
    plots.learning_curves(runs, None, out / "learning_curves.png")
    return "learning_curves.png"


def curves_table(out: Path, names: list[str]) -> list[dict]:
    rows = []
    dirs = run_dirs(out, [n for n in names if n in CURVES])
    for name in dirs:
        ev = json.loads((dirs[name] / "eval.json").read_text())
        rows.append(
            {
                "condition": CURVES[name],
                "config": name,
                "sp_mean": ev["sp_mean"],
                "cp_mean": ev["cp_mean"],
                "cp_std": ev["cp_std"],
                "majority_baseline": ev["majority_baseline"],
            }
        )
    return rows


def beyond_table(out: Path, names: list[str]) -> list[dict]:
    """One row per frequency-ordered run of ``names`` (`BEYOND`): its SP, CP, observers and
    frequency-energy Spearman, the same figures of the paper-method run it is compared with
    (None where that run is not part of the reproduction) and the paper's observer figures."""
    from mjcomm.evaluation import paper

    def figures(ev: dict) -> dict:
        return {
            "sp_mean": ev["sp_mean"],
            "cp_mean": ev["cp_mean"],
            "cp_sem": ev["cp_sem"],
            "observer": {o: ev["observer"][o]["final_mean"] for o in paper.INPUTS},
            "spearman_mean": ev["energy"]["spearman_mean"],
        }

    ours = [n for n in names if n in BEYOND]
    dirs = run_dirs(out, ours + [BEYOND[n] for n in ours if BEYOND[n] in names])
    rows = []
    for name in ours:
        ev = json.loads((dirs[name] / "eval.json").read_text())
        cfg = json.loads((dirs[name] / "config.json").read_text())["config"]
        base = dirs.get(BEYOND[name])
        theirs = paper.PAPER.get((cfg["n_intents"], False), {}).get(cfg["receiver_input"], {})
        rows.append(
            {
                "config": name,
                "compared_with": BEYOND[name],
                "n_intents": cfg["n_intents"],
                "receiver_input": cfg["receiver_input"],
                "majority_baseline": ev["majority_baseline"],
                "frequency_method": figures(ev),
                "paper_method": figures(json.loads((base / "eval.json").read_text()))
                if base
                else None,
                "paper_observer": {o: theirs.get(o) for o in paper.INPUTS},
            }
        )
    return rows


def _beyond_markdown(rows: list[dict]) -> list[str]:
    lines = [
        "## Beyond the paper: intents in order of frequency, noise as a disturbance",
        "",
        "The observer experiments without the torque curriculum, trained with mjcomm's "
        "frequency-ordered method (docs/grounding.md), beside the same experiment trained "
        "with the paper's method and the paper's figures. Observer cells: final accuracy on "
        "held-out senders (mean over folds); Spearman: frequency against energy, +1 when the "
        "most frequent intent is the cheapest.",
        "",
        "| N | receivers read | method | SP | CP (sem) | observer: trajectory | "
        "observer: energy | Spearman |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]

    def cells(f: dict) -> str:
        return (
            f"{f['sp_mean']:.3f} | {f['cp_mean']:.3f} ({f['cp_sem']:.3f}) | "
            f"{f['observer']['trajectory']:.3f} | {f['observer']['energy']:.3f} | "
            f"{f['spearman_mean']:+.2f}"
        )

    for r in rows:
        head = f"| {r['n_intents']} | {r['receiver_input']} |"
        lines.append(f"{head} frequency-ordered | {cells(r['frequency_method'])} |")
        if r["paper_method"]:
            lines.append(f"{head} paper's (mjcomm) | {cells(r['paper_method'])} |")
        p = r["paper_observer"]
        lines.append(
            f"{head} the paper's figures | - | - | {p['trajectory'] or '-'} | "
            f"{p['energy'] or '-'} | - |"
        )
    return lines + [""]


def format_markdown(result: dict) -> str:
    """The tables as Markdown, every mjcomm figure beside the paper's (quoted, labelled)."""
    from mjcomm.evaluation import paper

    lines = [
        "# mjcomm reproduction of Bullard et al.",
        "",
        f"Command: `{result['command']}`  ",
        f"Scale: {result['scale']} (1 = the paper's: 10 pairs, batch 1024, 2000 iterations)  ",
        f"Device: {describe_per_invocation(per_invocation(result, 'devices'))}"
        + (" (imported runs name theirs below)" if result.get("imported") else "")
        + "  ",
        f"Commit: {describe_per_invocation(per_invocation(result, 'commit'))}  ",
        _wall_line(result),
        "",
    ]
    for source, entry in result.get("imported", {}).items():
        wall = ""
        if entry["wall_s"] is not None:
            wall = f", {entry['wall_s']:.0f} s wall"
            if not entry["wall_of_every_invocation"]:
                wall += " (its last invocation only)"
        lines.append(
            f"- {', '.join(entry['runs'])}: taken from `{source}` (device "
            f"{_joined(entry['devices'])}, commit {entry['commit']}{wall}; "
            "not counted in the wall time above)"
        )
    if result.get("imported"):
        lines += [_all_parts_line(result), ""]
    timings = result.get("timings", {})
    if len(result.get("invocations", [])) > 1 and timings:
        lines += ["Timings of the last invocation:", ""]
    for name, t in timings.items():
        grid = t.get("grid", {})
        if "train_s" in t or "eval_s" in t:
            parts = [f"{len(t['runs'])} runs"]
            if "train_s" in t:
                parts.append(f"train {t['train_s']:.0f} s")
            if "iterations_per_s" in grid:
                parts.append(
                    f"{grid['iterations_per_s']:.2f} iterations/s after a first chunk of "
                    f"{grid['first_chunk_s']:.0f} s (compiles included)"
                )
            if "eval_s" in t:
                part = f"evaluation {t['eval_s']:.0f} s"
                if "eval_ahead" in t:
                    part += (
                        f" (programs compiled beside training; waited "
                        f"{t['eval_ahead']['compile_wait_s']:.0f} s for compiles, ran "
                        f"{t['eval_ahead']['run_s']:.0f} s)"
                    )
                parts.append(part)
            lines.append(f"- {name}: " + ", ".join(parts))
    if any("train_s" in t or "eval_s" in t for t in timings.values()):
        lines.append("")
    if result["curves"]:
        lines += [
            "## The four conditions, N = 10 (end of training, fresh episodes)",
            "",
            "The paper shows these as learning curves only (no numbers to quote); see "
            + (", ".join(f"[{Path(f).name}]({f})" for f in result.get("figures", [])) or "-")
            + ".",
            "",
            "| condition | SP | CP (mean ± std over sender-receiver pairs) | majority baseline |",
            "| --- | --- | --- | --- |",
        ]
        for r in result["curves"]:
            lines.append(
                f"| {r['condition']} | {r['sp_mean']:.3f} | {r['cp_mean']:.3f} ± "
                f"{r['cp_std']:.3f} | {r['majority_baseline']:.3f} |"
            )
        lines.append("")
    for t in result["observer_tables"]:
        curr = "torque curriculum" if t["curriculum"] else "no curriculum"
        lines += [
            f"## External observer, N = {t['n_intents']}, {curr} "
            f"(majority baseline {t['majority_baseline']:.3f})",
            "",
            "Rows: what receivers read in training; columns: what the observer reads. Each cell: "
            "mjcomm's final observer accuracy (mean ± std over folds), then the paper's figure.",
            "",
            "| train input | observer: trajectory | observer: energy |",
            "| --- | --- | --- |",
        ]
        for train in paper.INPUTS:
            cells = []
            for obs in paper.INPUTS:
                cell = t["cells"].get(train, {}).get(obs)
                ours = f"{cell[0]:.3f} ± {cell[1]:.3f}" if cell else "(not run)"
                theirs = (t["paper"] or {}).get(train, {}).get(obs)
                cells.append(f"{ours} (paper: {theirs if theirs is not None else '-'})")
            lines.append(f"| {train} | {cells[0]} | {cells[1]} |")
        lines.append("")
    if result.get("beyond"):
        lines += _beyond_markdown(result["beyond"])
    for task in result["discrete"]:
        lines += [
            f"## Discrete domain, Task {task['task']} (CP, mean ± std over seeds)",
            "",
            "| condition | mjcomm | paper |",
            "| --- | --- | --- |",
        ]
        for cond, row in task["conditions"].items():
            lines.append(f"| {cond} | {row['ours']} | {row['paper']} |")
        lines.append("")
    lines += [
        "Paper figures are quoted from Bullard et al.; they come from the paper's own simulator "
        "and arm, so they are a reference, not a target: no setting was tuned per cell.",
        "",
    ]
    return "\n".join(lines)


def _joined(devices: str | list[str] | None) -> str:
    """An imported entry's devices: a string, or a list in an imported.json written before
    devices were recorded per invocation."""
    if isinstance(devices, list):
        return ", ".join(devices)
    return devices or "?"


def _all_parts_line(result: dict) -> str:
    """The wall time of this invocation's reproduction and of every imported part, summed."""
    entries = list(result["imported"].values())
    total = result.get("total_wall_s", result["wall_s"]) + sum(e["wall_s"] or 0 for e in entries)
    partial = any(e["wall_s"] is None or not e["wall_of_every_invocation"] for e in entries)
    return (
        f"All parts together: {'at least ' if partial else ''}{total:.0f} s wall, compiles "
        "included"
        + (" (a part that records only its last invocation counts that one)" if partial else "")
    )


def _wall_line(result: dict) -> str:
    runs = result.get("invocations", [])
    if len(runs) <= 1:
        text = f"Wall time: {result['wall_s']:.0f} s, compiles included"
    else:

        def state(r: dict) -> str:
            if r["completed"]:
                return ""
            return " (stopped)" if r.get("stopped") else " (cut off)"

        states = [state(r) for r in runs]
        each = ", ".join(f"{r['wall_s']:.0f} s{st}" for r, st in zip(runs, states, strict=True))
        text = f"Wall time: {result['total_wall_s']:.0f} s over {len(runs)} invocations ({each}), "
        text += "compiles included"
        if " (cut off)" in states:
            text += (
                "; an invocation that was cut off counts up to its last logged line, and work "
                "after its last checkpoint was done again"
            )
        if " (stopped)" in states:
            text += (
                "; one that stopped on a signal checkpointed the end of its last chunk, so "
                "none of its training was done again"
            )
    if result.get("earlier_invocations_unrecorded"):
        text += "; earlier invocations, from before the log was kept, are not counted"
    return text


def is_reproduction(out: Path) -> bool:
    """Whether ``out`` is a folder `reproduce` wrote (its invocation log or its result), the only
    kind ``--force`` may delete."""
    return (out / LOG_NAME).is_file() or (out / "reproduce.json").is_file()


def reproduce(
    out: Path,
    *,
    only: list[str] | None = None,
    scale: float = 1.0,
    overrides: list[str] | None = None,
    resume: bool = False,
    force: bool = False,
    runs_from: list[Path] | None = None,
    progress: bool = True,
    command: str = "mjcomm reproduce",
    log=print,
    stop: Callable[[], bool] | None = None,
) -> dict:
    """Runs the selected experiments into ``out`` and writes tables, plots and a page.

    Every invocation's progress goes to ``OUT/reproduce.log.jsonl`` (`InvocationLog`), so the
    result of a reproduction that took several invocations (``--resume``) reports the wall
    time of all of them (``invocations``, ``total_wall_s``), not only the last one's.
    ``runs_from`` takes finished runs from earlier reproductions (`import_runs`), so a set
    reproduced in parts (``--only``) can be put together; the result lists them under
    ``imported`` with their own wall time. ``stop`` is asked after every training chunk (see
    `mjcomm.training.population.train`): True checkpoints the grid and raises
    `mjcomm.training.run.TrainingStoppedError`, and ``resume`` continues from there.
    """
    from mjcomm.core import sharding as S

    names, with_discrete = select(only)
    configs = experiment_configs(names, scale, overrides or [])
    out = Path(out)
    primary = S.is_primary()  # every process trains and evaluates; only process 0 writes
    used = out.is_dir() and any(out.iterdir())
    if used and not resume and not force:
        raise R.RunDirError(
            f"--out {str(out)!r} already holds files: pass --resume to continue that "
            "reproduction or --force to start over"
        )
    if used and force and not resume and not is_reproduction(out):
        raise R.RunDirError(
            f"--out {str(out)!r} holds files but no reproduction (no {LOG_NAME} or "
            "reproduce.json): --force deletes only a reproduction's folder; choose a new --out"
        )
    # every check before anything is written or removed
    plan = plan_imports(out, configs, list(runs_from or []), fresh=not resume)
    # a resumed OUT written before the invocation log was kept
    earlier_unrecorded = used and resume and not (out / LOG_NAME).is_file()
    imported: dict = {}
    if primary:
        if used and not resume:
            import shutil

            shutil.rmtree(out)
        (out / "runs").mkdir(parents=True, exist_ok=True)
        imported = import_runs(out, plan, log)
    S.barrier("mjcomm reproduce: runs taken in")  # all processes see the same finished runs
    prov = ckpt.provenance()
    record = InvocationLog(out, command, prov["devices"], prov["commit"]) if primary else _NoLog()

    def logged(line: str) -> None:
        record.write(line)
        log(line)

    try:
        result = _reproduce(
            out,
            names,
            with_discrete,
            configs,
            progress=progress,
            log=logged,
            start=record.start,
            stop=stop,
            primary=primary,
        )
        result.update(
            command=command,
            scale=scale,
            overrides=overrides or [],
            earlier_invocations_unrecorded=earlier_unrecorded,
            imported=imported,
        )
        record.write("done")
    except R.TrainingStoppedError as e:
        record.write(f"{STOPPED}{e}")
        raise
    finally:
        record.close()
    if not primary:
        return result
    result["invocations"] = read_invocations(record.path)
    result["total_wall_s"] = sum(r["wall_s"] for r in result["invocations"])
    ckpt.atomic_write_json(out / "reproduce.json", result)
    markdown = format_markdown(result)
    ckpt.atomic_write_bytes(out / "tables.md", markdown.encode())
    ckpt.atomic_write_bytes(out / "index.html", _page(markdown, result).encode())
    return result


def _reproduce(
    out: Path,
    names: list[str],
    with_discrete: bool,
    configs: dict,
    *,
    progress,
    log,
    start,
    stop=None,
    primary: bool = True,
) -> dict:
    """Trains and evaluates the grids and the discrete tasks; returns the result without the
    invocation fields (which `reproduce` adds). Outside the ``primary`` process only the grids
    run (they are computed by every process), and nothing is written."""
    from mjcomm.evaluation import paper
    from mjcomm.game import discrete as D
    from mjcomm.viz import plots

    timings = {}
    for k, group in enumerate(grid_groups(configs)):
        log(f"[grid {k + 1}] {', '.join(group)}  (+{time.time() - start:.0f} s)")
        timings[f"grid{k + 1}"] = _run_grid(group, out, progress, log, stop)
    discrete_rows = []
    if with_discrete and primary:
        for task in (1, 2):
            log(f"discrete task {task}  (+{time.time() - start:.0f} s)")
            path = out / f"discrete_task{task}.json"
            t0 = time.time()
            if path.is_file():
                res = json.loads(path.read_text())
                want = dataclasses.asdict(D.DiscreteConfig(task=task))
                if res.get("config") != want:
                    raise R.RunDirError(
                        f"{str(path)!r} holds discrete task {task} of another config: use a "
                        "new --out or --force"
                    )
            else:
                res = D.run_experiment(D.DiscreteConfig(task=task))
                ckpt.atomic_write_json(path, res)
                for cond in res["conditions"]:
                    plots.discrete_condition_figure(
                        res, cond, out / f"discrete_task{task}_{cond}.png"
                    )
            timings[f"discrete_task{task}"] = {"s": time.time() - t0}
            theirs = D.PAPER[task]
            rows = {}
            for cond, c in res["conditions"].items():
                p = theirs.get({"zipf": "cp_zipf", "zipf_energy": "cp_energy"}.get(cond, ""))
                rows[cond] = {
                    "ours": f"{c['cp_mean']:.3f} ± {c['cp_std_over_seeds']:.3f}",
                    "paper": f"{p[0]} ± {p[1]}" if p else "-",
                }
            discrete_rows.append({"task": task, "conditions": rows})
    observer_runs = list(run_dirs(out, [n for n in names if n in OBSERVER]).values())
    tables = paper.tables_json(paper.collect(observer_runs)) if observer_runs else []
    figure = learning_curves_figure(out, names) if primary else None
    return {
        "experiments": names + (["discrete"] if with_discrete else []),
        "configs": {n: c.to_dict() for n, c in configs.items()},
        "timings": timings,
        "wall_s": time.time() - start,
        "curves": curves_table(out, names),
        "observer_tables": tables,
        "beyond": beyond_table(out, names),
        "discrete": discrete_rows,
        "figures": [f for f in (figure,) if f],
        "provenance": ckpt.provenance(),
    }


def _page(markdown: str, result: dict) -> str:
    import html

    figs = "".join(
        f"<p><img src='{f}' style='max-width:100%' alt='{f}'></p>" for f in result["figures"]
    )
    runs = "".join(f"<li><a href='runs/{n}/eval.json'>{n}</a></li>" for n in result["configs"])
    return (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>mjcomm reproduce"
        "</title></head><body style='font-family:system-ui,sans-serif;max-width:1100px;"
        "margin:2em auto'><pre style='white-space:pre-wrap'>"
        + html.escape(markdown)
        + f"</pre>{figs}<h2>Runs</h2><ul>{runs}</ul></body></html>\n"
    )
