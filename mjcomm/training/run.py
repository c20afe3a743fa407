"""Training a run: `train_run` (one population into its run directory, with checkpoints and
resume) and `drive`, the one training loop of a run and of a grid. The run directory's layout
and files are `mjcomm.training.rundir`'s; its names stay importable from here."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from mjcomm.core import checkpoint as ckpt
from mjcomm.core import config as C
from mjcomm.core import seeds
from mjcomm.game import rules as G
from mjcomm.physics.arm import load_arm
from mjcomm.training.rundir import (  # noqa: F401
    RUN_DIRS,
    RUN_FILES,
    MetricsLog,
    RunDirError,
    _json_value,
    is_run,
    load_matching_checkpoint,
    load_population,
    metrics_record,
    population_like,
    prepare_out_dir,
    read_config,
    read_metrics,
    run_metrics,
    save_population,
    start_evaluation,
    summary_record,
    write_eval,
    write_record,
)


class TrainingDivergedError(RuntimeError):
    """Training hit a non-finite loss or gradient; the run directory keeps its last checkpoint."""


class TrainingStoppedError(RuntimeError):
    """Training stopped on request (``stop``) at a chunk boundary; its checkpoint holds the
    state after ``iteration`` iterations, so ``--resume`` continues with nothing lost."""

    def __init__(self, message: str, iteration: int):
        self.iteration = iteration
        super().__init__(message)

    @classmethod
    def at(cls, what: str, iteration: int, total: int, where: Path) -> TrainingStoppedError:
        """The error for ``what`` ("training", "grid training") stopped after ``iteration`` of
        ``total``, its checkpoint in ``where``."""
        return cls(
            f"{what} stopped after iteration {iteration}/{total} on request; its checkpoint "
            f"is in {str(where)!r}: continue it with --resume",
            iteration,
        )


def state_like(trainer: Any, keys: jax.Array, conditions: G.Condition) -> Any:
    """Shapes and dtypes of ``trainer``'s state (a template for `checkpoint.load_checkpoint`),
    with ``conditions`` themselves as its condition: they follow from the hash-checked config,
    so a checkpoint written before a condition field existed restores with the field's value
    (`checkpoint.load_checkpoint` takes a concrete leaf of the template for an array the
    checkpoint lacks)."""
    return jax.eval_shape(trainer.init, keys, conditions)._replace(condition=conditions)


def train_run(
    config: C.Config | None,
    out: Path,
    *,
    force: bool = False,
    resume: bool = False,
    progress: bool = True,
    trainer: Any = None,
    stop: Callable[[], bool] | None = None,
    beside_training: Callable[[G.Game], Any] | None = None,
) -> dict:
    """Trains a population into the run directory ``out``; returns its summary.

    Writes config.json first, then metrics.jsonl as it goes, a checkpoint every
    ``checkpoint_every`` iterations and at the end, population.npz/json, and summary.json last.

    Args:
        config: the run's config; None with ``resume`` (it is read from ``out/config.json``).
        out: the run directory: new or empty, or any with ``force`` (earlier run files are
            removed), or an unfinished run with ``resume``.
        resume: continue the run in ``out`` from its latest checkpoint (or from the start if it
            has none); the result is bit-for-bit that of an uninterrupted run on the same
            machine.
        progress: show a tqdm progress bar.
        trainer: compiled pieces from `mjcomm.training.population.make_trainer` (built when None).
        stop: asked after every chunk; True checkpoints and stops (see
            `mjcomm.training.population.train`).
        beside_training: called with the run's game once the first chunk is traced (while it
            compiles), to start other work beside the training, e.g. `start_evaluation`.

    Raises:
        RunDirError, ConfigError, ArmError, CheckpointError: bad input; nothing is written.
        TrainingDivergedError: non-finite loss or gradient; the last good checkpoint is kept.
        TrainingStoppedError: ``stop`` answered True; the checkpoint of that iteration is kept.
    """
    from mjcomm.core import sharding as S
    from mjcomm.physics import arm as A
    from mjcomm.training import population as Pop

    out = Path(out)
    start, state = 0, None
    if resume:
        config, stored = _resumable(out, config)
    else:
        arm_path = A.resolve_arm_path(config.arm)
        if "/" in config.arm or config.arm.endswith(".xml"):
            config = config.replace(arm=str(arm_path.resolve()))
    game = G.make_game(load_arm(config.arm), config)  # validates before anything is written
    n_devices = S.device_count(config.devices, config.population_size)
    primary = S.is_primary()
    trainer = trainer or Pop.make_trainer(game)
    keys = Pop.pair_keys(config.seed, config.population_size)
    chash = ckpt.config_hash(config.to_dict())
    if resume:
        chash, start, state = _resume_from(
            out, config, stored, state_like(trainer, keys, game.conditions())
        )
    elif primary:
        out = prepare_out_dir(out, force, resume_hint=True)
        write_record(out, config)

    done = drive(
        Training(game, keys, trainer, None, seeds.stream_key(config.seed, "training_eval")[None]),
        [RunSlot(config, out, lambda params: params)],
        out,
        chash,
        start,
        state,
        what="training",
        n_devices=n_devices,
        checkpoint_every=config.checkpoint_every,
        resumed=resume,
        progress=progress,
        desc="training",
        stop=stop,
        traced=None if beside_training is None else lambda: beside_training(game),
    )
    return done["summaries"][0]


def _resumable(out: Path, config: C.Config | None) -> tuple[C.Config, dict]:
    """The config of the unfinished run ``out`` and its config.json record, after removing a
    killed process's temporary files; refuses a config passed beside --resume, a folder that
    is not a run, and a complete run."""
    from mjcomm.core import sharding as S

    if config is not None:
        raise RunDirError("--resume takes the config from DIR/config.json: drop --config/--set")
    if not is_run(out):
        raise RunDirError(f"--resume {str(out)!r}: not an mjcomm run (no config.json)")
    if (out / "summary.json").is_file():
        raise RunDirError(
            f"--resume {str(out)!r}: the run is complete (summary.json exists); "
            "pass --force to train it again"
        )
    config = read_config(out)
    stored = json.loads((out / "config.json").read_text())
    for pattern in (".*.tmp", ".*.npz") if S.is_primary() else ():
        for f in out.glob(pattern):  # temporary files of a killed process
            f.unlink(missing_ok=True)
    return config, stored


def _resume_from(out: Path, config: C.Config, stored: dict, like: Any) -> tuple[str, int, Any]:
    """(config hash, iteration, state) to resume the run ``out`` from, its checkpoint checked
    against config.json's hash (``like``: the state's shapes); the resumption is recorded in
    config.json."""
    from mjcomm.core import sharding as S

    # hashed as the record holds it, which may predate fields added since
    chash = ckpt.config_hash(C.as_recorded(config.to_dict(), stored["config"]))
    if stored.get("config_hash") != chash:
        raise ckpt.CheckpointError(
            f"{str(out / 'config.json')!r}: config_hash does not match its config; "
            "the record was edited: restore it or retrain with --force"
        )
    start, state = load_matching_checkpoint(
        out,
        like,
        chash,
        f"{str(out / ckpt.CHECKPOINT)!r} was written by another config than config.json: "
        "retrain with --force",
    )
    record = dict(stored)
    record.setdefault("resumed", []).append(
        {"from_iteration": start, "time": time.time(), "provenance": ckpt.provenance()}
    )
    if S.is_primary():
        ckpt.atomic_write_json(out / "config.json", record)
    return chash, start, state


def _finish_run(
    run: RunSlot,
    matrix: np.ndarray,
    params: G.PairParams,
    last: dict,
    energy_unit: float,
    train_seconds: float,
    n_devices: int,
    resumed_from: int | None,
    extra: dict,
    primary: bool,
) -> dict:
    """One trained run's summary.json record (``matrix`` (P, P) on fresh episodes, ``last`` its
    last metrics line, or the log's when empty); the primary process also writes it and the
    run's own pairs of ``params``."""
    from mjcomm.core import intents as I

    if not last:  # resumed at the end: the log's last line
        lines = read_metrics(run.out)
        last = lines[-1] if lines else {}
    cfg = run.config
    probs = I.intent_probs(cfg.n_intents, cfg.distribution, cfg.zipf_exponent)
    summary = summary_record(
        cfg, matrix, probs, last, energy_unit, train_seconds, n_devices, resumed_from
    )
    summary.update(extra)
    if primary:
        save_population(run.out, cfg, run.own_params(params))
        ckpt.atomic_write_json(run.out / "summary.json", summary)
    return summary


class Training(NamedTuple):
    """What `drive` trains: a population and how it is evaluated during training.

    Attributes:
        game: the (shared) game.
        keys: (P_total, 2) every pair's key.
        trainer: the jitted `mjcomm.training.population.Trainer`.
        conditions: (P_total,) `Condition` of every pair (None: the game's own).
        eval_keys: (R, 2) the runs' training-time evaluation keys.
    """

    game: G.Game
    keys: jax.Array
    trainer: Any
    conditions: G.Condition | None
    eval_keys: jax.Array


class RunSlot(NamedTuple):
    """One run of a trained population: its config, its run directory, and how its own pairs'
    parameters are cut from the population's (host arrays, leading (P_total,) axis) ."""

    config: C.Config
    out: Path
    own_params: Callable[[G.PairParams], G.PairParams]


def drive(
    training: Training,
    runs: list[RunSlot],
    checkpoint_dir: Path,
    chash: str,
    start: int,
    state: Any,
    *,
    what: str,
    n_devices: int,
    checkpoint_every: int,
    resumed: bool,
    progress: bool = True,
    desc: str = "training",
    summary_extra: Callable[[int], dict] | None = None,
    on_checkpoint: Callable[[str], None] | None = None,
    started: Callable[[], Any] | None = None,
    stop: Callable[[], bool] | None = None,
    traced: Callable[[], Any] | None = None,
) -> dict:
    """The one training loop of a run and of a grid: trains ``training``'s population (runs of
    consecutive blocks of pairs) and writes every run's metrics.jsonl as it goes, the
    checkpoint into ``checkpoint_dir``, then each run's population and summary.json.

    Only the primary process writes (`mjcomm.core.sharding.is_primary`); every process computes.

    Args:
        training: the population (see `Training`).
        runs: the runs, in the population's order (see `RunSlot`).
        checkpoint_dir: where the resumable checkpoint lives.
        chash: the config hash the checkpoint is written with.
        start, state: the iteration and state to continue from (0, None: a fresh start).
        what: "training" or "grid training" (in the stop and divergence messages).
        n_devices: devices the population is sharded over.
        checkpoint_every: iterations between checkpoints (0: only at the end).
        resumed: a continued run (recorded in each summary.json).
        progress: show a tqdm progress bar with the title ``desc``.
        summary_extra: run index -> entries added to that run's summary.json.
        on_checkpoint: gets one line per checkpoint (iterations done, seconds so far).
        started, stop, traced: see `mjcomm.training.population.train`.

    Returns:
        Timings: ``iterations`` trained here, ``train_s``, ``first_chunk_s`` (compiles
        included) and ``iterations_per_s`` after the first chunk (when measured); and
        ``final_params``, the trained population's parameters on the host, and ``summaries``,
        every run's summary.json record (also in processes that write nothing).

    Raises:
        TrainingStoppedError: ``stop`` answered True; the checkpoint of that iteration is kept.
        TrainingDivergedError: non-finite loss or gradient; the last good checkpoint is kept.
    """
    from mjcomm.core import sharding as S
    from mjcomm.training import population as Pop

    conditions = training.conditions
    if conditions is None:
        conditions = training.game.conditions(training.keys.shape[0])
    total = int(np.max(Pop.run_lengths(conditions)))  # as `population.train` counts its chunks
    rec = _Recorder(
        runs, start, resumed, total, progress, desc, checkpoint_dir, chash, on_checkpoint
    )
    try:
        state = Pop.train(
            training.game,
            training.keys,
            rec.callback,
            training.trainer,
            conditions=training.conditions,
            state=state,
            start_iteration=start,
            checkpoint_fn=rec.checkpoint,
            checkpoint_every=checkpoint_every,
            eval_keys=training.eval_keys,
            mesh=S.training_mesh(n_devices),
            started=started,
            traced=traced,
            stop=stop,
        )
    except Pop.Stopped as e:
        raise TrainingStoppedError.at(what, e.iteration, total, checkpoint_dir) from None
    except Pop.NonFiniteError as e:
        raise _diverged(what, e, checkpoint_dir, rec.primary) from None
    finally:
        rec.close()
    return _finish(training, runs, state, rec, start, resumed, n_devices, summary_extra)


def _finish(
    training: Training,
    runs: list[RunSlot],
    state: Any,
    rec: _Recorder,
    start: int,
    resumed: bool,
    n_devices: int,
    summary_extra: Callable[[int], dict] | None,
) -> dict:
    """After `drive`'s training: the accuracy matrices, each run's population and summary.json,
    and the timings `drive` returns."""
    from mjcomm.core import sharding as S

    train_seconds = time.time() - rec.t0
    matrices = np.asarray(
        S.to_host(training.trainer.evaluate(state.params, state.condition, training.eval_keys))
    )
    params = S.to_host(state.params)
    resumed_from = start if resumed or start else None
    summaries = [
        _finish_run(
            run,
            matrices[r],
            params,
            rec.last[r],
            G.penalty_unit(training.game.arm, run.config),
            train_seconds,
            n_devices,
            resumed_from,
            summary_extra(r) if summary_extra else {},
            rec.primary,
        )
        for r, run in enumerate(runs)
    ]
    timing = _timing(rec.total - start, train_seconds, rec.t0, rec.clock)
    timing["final_params"], timing["summaries"] = params, summaries
    return timing


class _Recorder:
    """What `drive` keeps while the population trains: each run's metrics.jsonl (primary
    process only) and last record, the progress bar, the chunks' clock, the checkpoints."""

    def __init__(
        self,
        runs: list[RunSlot],
        start: int,
        resumed: bool,
        total: int,
        progress: bool,
        desc: str,
        checkpoint_dir: Path,
        chash: str,
        on_checkpoint: Callable[[str], None] | None,
    ):
        from tqdm import tqdm

        from mjcomm.core import sharding as S

        self.runs, self.total = runs, total
        self.primary = S.is_primary()
        keep = start if start or resumed else None
        self.logs = [MetricsLog(r.out, keep_through=keep) for r in runs] if self.primary else []
        self.last: list[dict] = [{} for _ in runs]
        self.bar = tqdm(
            total=total, initial=start, desc=desc, unit="it", disable=not progress,
            dynamic_ncols=True,
        )  # fmt: skip
        self.t0 = time.time()
        self.clock: list[tuple[int, float]] = []  # (iteration, time) after each chunk
        self.where, self.chash, self.announce = checkpoint_dir, chash, on_checkpoint

    def callback(self, iteration: int, population_metrics: dict) -> None:
        p_run = self.runs[0].config.population_size
        for r, run in enumerate(self.runs):
            split = run_metrics(population_metrics, r, p_run, run.config.n_intents)
            if split is not None:
                self.last[r] = metrics_record(split[0], iteration, split[1])
                if self.primary:
                    self.logs[r].write(self.last[r])
        _show_progress(self.bar, population_metrics, self.runs[0].config.log_every)
        self.clock.append((iteration, time.time()))

    def checkpoint(self, iteration: int, state: Any) -> None:
        from mjcomm.core import sharding as S

        host = S.to_host(state)  # every process takes part in gathering a multi-host state
        if self.primary:
            meta = {"config_hash": self.chash, "total": self.total}
            ckpt.save_checkpoint(self.where, iteration, host, meta)
            if self.announce is not None:
                self.announce(f"iteration {iteration}/{self.total}, {time.time() - self.t0:.0f} s")

    def close(self) -> None:
        self.bar.close()
        for log in self.logs:
            log.close()


def _show_progress(bar: Any, population_metrics: dict, iterations: int) -> None:
    """Advances the progress bar by ``iterations``, showing the chunk's mean SP and energy."""
    acc = np.asarray(population_metrics["accuracy"], dtype=np.float64)  # NaN: curriculum
    sp = f"{np.nanmean(acc):.3f}" if np.any(np.isfinite(acc)) else "-"
    phi = np.mean(population_metrics["energy"])
    bar.set_postfix(sp=sp, energy=f"{phi:.3g}", refresh=False)
    bar.update(iterations)


def _diverged(what: str, error: Exception, checkpoint_dir: Path, primary: bool) -> Exception:
    """The one-line `TrainingDivergedError` of a non-finite loss or gradient: where the last
    good checkpoint is, and what to change."""
    kept = ckpt.read_manifest(checkpoint_dir) if primary else None
    where = (
        f"the last good checkpoint (iteration {kept['iteration']}) is kept in "
        f"{str(checkpoint_dir)!r}"
        if kept
        else "no checkpoint was reached"
    )
    return TrainingDivergedError(
        f"{what} stopped: {error}; {where}; lower learning_rate or the noise and retrain "
        "with --force"
    )


def _timing(iterations: int, train_s: float, t0: float, clock: list[tuple[int, float]]) -> dict:
    """Timings of `drive`: iterations trained, seconds, the first chunk's seconds (compiles
    included) and iterations per second after it, from ``clock`` ((iteration, time) per chunk)."""
    timing: dict = {"iterations": iterations, "train_s": train_s}
    if clock:
        timing["first_chunk_s"] = clock[0][1] - t0
    if len(clock) > 1:
        (i0, c0), (i1, c1) = clock[0], clock[-1]
        timing["iterations_per_s"] = (i1 - i0) / (c1 - c0)
    return timing
