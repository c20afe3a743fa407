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
import shutil
import time
from collections.abc import Callable
from pathlib import Path

# the parts and the report live in modules of their own; their names stay importable here
from mjcomm.cli.reproduce_parts import (  # noqa: F401
    ALL,
    BEYOND,
    CURVES,
    GROUPS,
    IMPORTED_NAME,
    LOG_NAME,
    OBSERVER,
    STOPPED,
    InvocationLog,
    _NoLog,
    describe_per_invocation,
    imported_figure,
    per_invocation,
    read_invocations,
    run_dirs,
)
from mjcomm.cli.reproduce_report import (  # noqa: F401
    _all_parts_line,
    _beyond_markdown,
    _joined,
    _page,
    _wall_line,
    beyond_table,
    curves_table,
    format_markdown,
    learning_curves_figure,
)
from mjcomm.core import checkpoint as ckpt
from mjcomm.core import config as C
from mjcomm.training import run as R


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


def _run_grid(configs: dict[str, C.Config], out: Path, progress: bool, log, stop=None) -> dict:
    """Trains (or resumes) the unfinished runs of one grid together, then evaluates every run
    without an eval.json together; returns the timings."""
    # long: one grid's train-then-evaluate with its resume points, in the order they run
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
    used = _check_out(out, resume, force)
    # every check before anything is written or removed
    plan = plan_imports(out, configs, list(runs_from or []), fresh=not resume)
    # a resumed OUT written before the invocation log was kept
    earlier_unrecorded = used and resume and not (out / LOG_NAME).is_file()
    imported: dict = {}
    if primary:
        if used and not resume:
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


def _check_out(out: Path, resume: bool, force: bool) -> bool:
    """Whether ``out`` already holds files; refuses it unless --resume goes on from it or it
    is a reproduction that --force may delete (nothing else is ever deleted)."""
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
    return used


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
