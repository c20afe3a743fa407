"""A run directory: its record, metrics log and trained population.

Layout of ``DIR``:

- ``config.json``: ``{"config": resolved Config, "config_hash", "pair_seeds", "provenance"}``.
- ``metrics.jsonl``: one JSON object per logged iteration (see `metrics_record`).
- ``population.npz`` + ``population.json``: the trained pairs' parameters, every array with a
  leading (P,) axis, keyed ``sender/layers/L/{w,b}`` and ``receiver/layers/L/{w,b}``.
- ``checkpoint.json`` + ``checkpoint-ITERATION.npz``: the latest training checkpoint (every
  leaf of `PopulationState`: parameters, both Adam states, PRNG keys), for ``--resume``.
- ``summary.json``: the end-of-run evaluation (self-play per pair, majority baseline, energy).
  Its presence marks a run as complete.
"""

from __future__ import annotations

import json
import math
import shutil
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


class RunDirError(ValueError):
    """An output directory that cannot be used, or a directory that is not a run."""


RUN_FILES = (
    "config.json",
    "metrics.jsonl",
    "population.npz",
    "population.json",
    "summary.json",
    "eval.json",
    ckpt.CHECKPOINT,
    "checkpoint-*.npz",
    ".*.tmp",
    ".*.npz",
)
"""Files of a run that ``--force`` removes before a fresh start (other files are left alone)."""

RUN_DIRS = ("report",)


def prepare_out_dir(out: Path, force: bool = False, resume_hint: bool = False) -> Path:
    """Creates ``out``; refuses an existing non-empty directory unless ``force``.

    With ``force`` the files of an earlier run (`RUN_FILES`, `RUN_DIRS`) are removed first, so
    nothing stale (an old eval.json or checkpoint) is mixed with the new run.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {str(out)!r} is a file: choose a directory path")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            hint = ", --resume to continue it," if resume_hint and is_run(out) else ""
            raise RunDirError(
                f"--out {str(out)!r} already holds files: choose a new directory{hint} or pass "
                "--force to overwrite"
            )
        for pattern in RUN_FILES:
            for f in out.glob(pattern):
                if f.is_file():
                    f.unlink()
        for name in RUN_DIRS:
            if (out / name).is_dir():
                shutil.rmtree(out / name)
    out.mkdir(parents=True, exist_ok=True)
    return out


def is_run(path: Path) -> bool:
    return (Path(path) / "config.json").is_file()


def write_record(out: Path, config: C.Config) -> dict:
    record = {
        "config": config.to_dict(),
        "config_hash": ckpt.config_hash(config.to_dict()),
        "pair_seeds": f"fold_in(PRNGKey({config.seed}), i), i = 0..{config.population_size - 1}",
        "provenance": ckpt.provenance(),
    }
    ckpt.atomic_write_json(Path(out) / "config.json", record)
    return record


def _json_value(x: Any) -> Any:
    x = np.asarray(x)
    if x.dtype == bool:
        return x.tolist()
    as_list = x.astype(float).tolist()

    def clean(v):
        if isinstance(v, list):
            return [clean(u) for u in v]
        return None if math.isnan(v) or math.isinf(v) else v

    return clean(as_list)


def metrics_record(phase: str, iteration: int, metrics: dict) -> dict:
    """A metrics.jsonl line: iteration, phase and per-pair lists (NaN written as null).

    Keys: ``iteration`` (iterations done, curriculum included), ``phase``, ``sp_accuracy`` (P,)
    (self-play accuracy on that iteration's training batch; null during the curriculum),
    ``cross_entropy`` (P,) nats, ``loss`` (P,), ``energy`` (P,) mean Phi per episode,
    ``energy_per_intent`` (P, N) mean Phi per intent, ``finite`` (P,); when the metrics hold
    the fresh-episode ``accuracy_matrix`` (P, P) (protocol phase): ``sp_eval`` (P,) its
    diagonal, ``cp_eval`` (P,) each sender's mean over the other receivers, and the matrix.
    """
    extra = {}
    if "accuracy_matrix" in metrics:
        m = np.asarray(metrics["accuracy_matrix"], dtype=np.float64)
        p = m.shape[0]
        off = (m.sum(axis=1) - np.diag(m)) / max(p - 1, 1)
        extra = {
            "sp_eval": _json_value(np.diag(m)),
            "cp_eval": _json_value(off),
            "accuracy_matrix": _json_value(m),
        }
    return {
        "iteration": int(iteration),
        "phase": phase,
        "sp_accuracy": _json_value(metrics["accuracy"]),
        "cross_entropy": _json_value(metrics["cross_entropy"]),
        "loss": _json_value(metrics["loss"]),
        "energy": _json_value(metrics["energy"]),
        "energy_per_intent": _json_value(metrics["energy_per_intent"]),
        "finite": _json_value(metrics["finite"]),
        **extra,
    }


def run_metrics(metrics: dict, run: int, p_run: int, n_intents: int) -> tuple[str, dict] | None:
    """One run's share of a chunk's population metrics: (phase, metrics with (P_run,) axes and
    energy_per_intent cut to the run's N), or None if the run had finished before the chunk.

    Runs are consecutive blocks of ``p_run`` pairs; ``accuracy_matrix`` (R, P_run, P_run) is
    kept (as the run's own (P_run, P_run)) only for a protocol chunk.
    """
    rows = slice(run * p_run, (run + 1) * p_run)
    if not np.any(np.asarray(metrics["active"])[rows]):
        return None
    phase = "curriculum" if np.asarray(metrics["curriculum"])[rows][0] else "protocol"
    out = {k: np.asarray(v)[rows] for k, v in metrics.items() if k != "accuracy_matrix"}
    out["energy_per_intent"] = out["energy_per_intent"][:, :n_intents]
    if phase == "protocol" and "accuracy_matrix" in metrics:
        out["accuracy_matrix"] = np.asarray(metrics["accuracy_matrix"])[run]
    return phase, out


class MetricsLog:
    """Writes JSON lines to ``DIR/metrics.jsonl``, flushing each line.

    ``keep_through``: continue an existing log, keeping its records up to that iteration (the
    checkpoint a run resumes from) and dropping any later or half-written lines.
    """

    def __init__(self, out: Path, keep_through: int | None = None):
        self.path = Path(out) / "metrics.jsonl"
        self.kept: list[dict] = []
        if keep_through is not None and self.path.is_file():
            for line in self.path.read_text().splitlines():
                try:
                    record = json.loads(line)
                except ValueError:
                    break  # a line cut short by a kill: it and everything after are redone
                if record.get("iteration", 0) > keep_through:
                    break
                self.kept.append(record)
            body = "".join(json.dumps(r) + "\n" for r in self.kept)
            ckpt.atomic_write_bytes(self.path, body.encode())
        self._fh = self.path.open("a" if keep_through is not None else "w")

    def write(self, record: dict) -> None:
        self._fh.write(json.dumps(record) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def read_metrics(run_dir: Path) -> list[dict]:
    """The records of ``run_dir/metrics.jsonl`` (empty if there is none)."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x]


def write_eval(run_dir: Path, ev: dict, config: C.Config) -> None:
    """Writes ``run_dir/eval.json``: the evaluation ``ev`` with its evaluation keys and
    provenance."""
    ev["eval_config"] = {k: getattr(config, k) for k in C.EVAL_KEYS}
    ev["provenance"] = ckpt.provenance()
    ckpt.atomic_write_json(Path(run_dir) / "eval.json", ev)


def load_matching_checkpoint(path: Path, like: Any, chash: str, mismatch: str) -> tuple[int, Any]:
    """(iteration, state) of the checkpoint in ``path`` ((0, None) if there is none).

    Raises:
        CheckpointError: ``mismatch``, when the checkpoint's config hash is not ``chash``.
    """
    loaded = ckpt.load_checkpoint(path, like)
    if loaded is None:
        return 0, None
    state, manifest = loaded
    if manifest.get("config_hash") != chash:
        raise ckpt.CheckpointError(mismatch)
    return int(manifest["iteration"]), jax.tree_util.tree_map(jax.numpy.asarray, state)


def summary_record(
    config: C.Config,
    matrix: np.ndarray,
    probs: np.ndarray,
    last: dict,
    energy_unit: float,
    train_seconds: float,
    devices: int,
    resumed_from: int | None,
) -> dict:
    """summary.json of a trained run: fresh-episode SP and the (P, P) matrix, the baseline, the
    last logged energy per intent and the training's cost."""
    from mjcomm.core import intents as I

    return {
        "sp_accuracy": np.diag(matrix).tolist(),
        "accuracy_matrix": np.asarray(matrix).tolist(),
        "majority_baseline": I.majority_baseline(probs),
        "intent_probs": np.asarray(probs).tolist(),
        "energy_per_intent": last.get("energy_per_intent"),
        "energy_unit": energy_unit,
        "eval_batch_size": config.eval_batch_size,
        "train_seconds": train_seconds,
        "devices": devices,
        "processes": jax.process_count(),
        "resumed_from_iteration": resumed_from,
        "notes": "sp_accuracy and accuracy_matrix come from fresh episodes (eval_batch_size per "
        "sender, key stream training_eval, see mjcomm.core.seeds); energy_per_intent is from the "
        "last logged batch; train_seconds counts this process only.",
    }


def save_population(out: Path, config: C.Config, params: G.PairParams) -> None:
    manifest = {
        "config_hash": ckpt.config_hash(config.to_dict()),
        "population_size": config.population_size,
    }
    tree = {"sender": params.sender, "receiver": params.receiver}
    ckpt.save_pytree(Path(out), "population", tree, manifest)


def read_config(run_dir: Path) -> C.Config:
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise RunDirError(f"{str(run_dir)!r} is not an mjcomm run: it has no config.json")
    try:
        record = json.loads(path.read_text())
        return C.from_record(record["config"])
    except (ValueError, KeyError) as e:
        raise RunDirError(f"{str(path)!r} is unreadable ({e}): is this an mjcomm run?") from None


def population_like(game: G.Game) -> G.PairParams:
    """Shapes and dtypes (`jax.ShapeDtypeStruct`) of the parameters of ``game``'s population,
    with leading (P,) axes, as `load_population` returns them."""
    keys = jax.random.split(jax.random.PRNGKey(0), game.config.population_size)
    return jax.eval_shape(jax.vmap(lambda k: G.init_pair(game, k)), keys)


def start_evaluation(game: G.Game) -> Any:
    """The full evaluation of a run of ``game`` (what `mjcomm eval` computes, key stream
    ``evaluation``) built on a thread of its own (`mjcomm.evaluation.metrics.start_evaluation`): a
    future of the `mjcomm.evaluation.metrics.Evaluation` to pass to `evaluate_population` once
    trained."""
    from mjcomm.evaluation import metrics as M

    c = game.config
    return M.start_evaluation(
        game,
        population_like(game),
        game.conditions(),
        [c],
        seeds.stream_key(c.seed, "evaluation")[None],
    )


def load_population(run_dir: Path) -> tuple[G.Game, G.PairParams]:
    """Loads a trained population: its game (arm and config) and parameters with (P,) axes.

    Example::

        game, params = load_population("runs/quick")
        acc = mjcomm.game.rules.accuracy_matrix(game, params.sender, params.receiver,
                                          jax.random.PRNGKey(0), 1024)  # (P, P)
    """
    config = read_config(run_dir)
    game = G.make_game(load_arm(config.arm), config)
    like = population_like(game)
    like_tree = {
        "sender": jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), like.sender),
        "receiver": jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), like.receiver),
    }
    tree, manifest = ckpt.load_pytree(Path(run_dir), "population", like_tree)
    stored = json.loads((Path(run_dir) / "config.json").read_text())["config"]
    if manifest.get("config_hash") != ckpt.config_hash(stored):
        raise ckpt.CheckpointError(
            f"{str(run_dir)!r}: population.npz was written by another config than config.json"
        )
    return game, G.PairParams(tree["sender"], tree["receiver"])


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
    if resume:  # hashed as the record holds it, which may predate fields added since
        chash = ckpt.config_hash(C.as_recorded(config.to_dict(), stored["config"]))
        if stored.get("config_hash") != chash:
            raise ckpt.CheckpointError(
                f"{str(out / 'config.json')!r}: config_hash does not match its config; "
                "the record was edited: restore it or retrain with --force"
            )
        start, state = load_matching_checkpoint(
            out,
            state_like(trainer, keys, game.conditions()),
            chash,
            f"{str(out / ckpt.CHECKPOINT)!r} was written by another config than config.json: "
            "retrain with --force",
        )
        record = dict(stored)
        record.setdefault("resumed", []).append(
            {"from_iteration": start, "time": time.time(), "provenance": ckpt.provenance()}
        )
        if primary:
            ckpt.atomic_write_json(out / "config.json", record)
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
    from tqdm import tqdm

    from mjcomm.core import sharding as S
    from mjcomm.training import population as Pop

    primary = S.is_primary()
    p_run = runs[0].config.population_size
    logs = (
        [MetricsLog(r.out, keep_through=start if start or resumed else None) for r in runs]
        if primary
        else []
    )
    last: list[dict] = [{} for _ in runs]
    conditions = training.conditions
    if conditions is None:
        conditions = training.game.conditions(training.keys.shape[0])
    total = int(np.max(Pop.run_lengths(conditions)))  # as `population.train` counts its chunks
    bar = tqdm(
        total=total, initial=start, desc=desc, unit="it", disable=not progress, dynamic_ncols=True
    )
    t0 = time.time()
    clock: list[tuple[int, float]] = []

    def callback(iteration, population_metrics):
        for r, run in enumerate(runs):
            split = run_metrics(population_metrics, r, p_run, run.config.n_intents)
            if split is not None:
                last[r] = metrics_record(split[0], iteration, split[1])
                if primary:
                    logs[r].write(last[r])
        _show_progress(bar, population_metrics, runs[0].config.log_every)
        clock.append((iteration, time.time()))

    def checkpoint_fn(iteration, st):
        host = S.to_host(st)  # every process takes part in gathering a multi-host state
        if primary:
            ckpt.save_checkpoint(
                checkpoint_dir, iteration, host, {"config_hash": chash, "total": total}
            )
            if on_checkpoint is not None:
                on_checkpoint(f"iteration {iteration}/{total}, {time.time() - t0:.0f} s")

    try:
        state = Pop.train(
            training.game,
            training.keys,
            callback,
            training.trainer,
            conditions=training.conditions,
            state=state,
            start_iteration=start,
            checkpoint_fn=checkpoint_fn,
            checkpoint_every=checkpoint_every,
            eval_keys=training.eval_keys,
            mesh=S.population_mesh(n_devices),
            started=started,
            traced=traced,
            stop=stop,
        )
    except Pop.Stopped as e:
        raise TrainingStoppedError.at(what, e.iteration, total, checkpoint_dir) from None
    except Pop.NonFiniteError as e:
        raise _diverged(what, e, checkpoint_dir, primary) from None
    finally:
        bar.close()
        for log in logs:
            log.close()
    train_seconds = time.time() - t0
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
            last[r],
            G.penalty_unit(training.game.arm, run.config),
            train_seconds,
            n_devices,
            resumed_from,
            summary_extra(r) if summary_extra else {},
            primary,
        )
        for r, run in enumerate(runs)
    ]
    timing = _timing(total - start, train_seconds, t0, clock)
    timing["final_params"], timing["summaries"] = params, summaries
    return timing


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
