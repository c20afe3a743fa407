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
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjcomm.core import checkpoint as ckpt
from mjcomm.core import config as C
from mjcomm.core import seeds
from mjcomm.game import rules as G
from mjcomm.physics.arm import load_arm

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


class RunDirError(ValueError):
    """An output directory that cannot be used, or a directory that is not a run."""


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
        acc = mjcomm.game.loss.accuracy_matrix(game, params.sender, params.receiver,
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
