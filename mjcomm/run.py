"""A run directory: its record, metrics log and trained population.

Layout of ``DIR``:

- ``config.json``: ``{"config": resolved Config, "config_hash", "pair_seeds", "provenance"}``.
- ``metrics.jsonl``: one JSON object per logged iteration (see `metrics_record`).
- ``population.npz`` + ``population.json``: the trained pairs' parameters, every array with a
  leading (P,) axis, keyed ``sender/layers/L/{w,b}`` and ``receiver/layers/L/{w,b}``.
- ``summary.json``: the end-of-run evaluation (self-play per pair, majority baseline, energy).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjcomm import checkpoint as ckpt
from mjcomm import config as C
from mjcomm import game as G
from mjcomm.arm import load_arm


class RunDirError(ValueError):
    """An output directory that cannot be used, or a directory that is not a run."""


def prepare_out_dir(out: Path, force: bool = False) -> Path:
    """Creates ``out``; refuses an existing non-empty directory unless ``force``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {str(out)!r} is a file: choose a directory path")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise RunDirError(
            f"--out {str(out)!r} already holds files: choose a new directory or pass --force "
            "to overwrite"
        )
    out.mkdir(parents=True, exist_ok=True)
    return out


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
    ``energy_per_intent`` (P, N) mean Phi per intent, ``finite`` (P,).
    """
    return {
        "iteration": int(iteration),
        "phase": phase,
        "sp_accuracy": _json_value(metrics["accuracy"]),
        "cross_entropy": _json_value(metrics["cross_entropy"]),
        "loss": _json_value(metrics["loss"]),
        "energy": _json_value(metrics["energy"]),
        "energy_per_intent": _json_value(metrics["energy_per_intent"]),
        "finite": _json_value(metrics["finite"]),
    }


class MetricsLog:
    """Appends JSON lines to ``DIR/metrics.jsonl``, flushing each line."""

    def __init__(self, out: Path):
        self.path = Path(out) / "metrics.jsonl"
        self._fh = self.path.open("w")

    def write(self, record: dict) -> None:
        self._fh.write(json.dumps(record) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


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
        return C.from_dict(record["config"])
    except (ValueError, KeyError) as e:
        raise RunDirError(f"{str(path)!r} is unreadable ({e}): is this an mjcomm run?") from None


def load_population(run_dir: Path) -> tuple[G.Game, G.PairParams]:
    """Loads a trained population: its game (arm and config) and parameters with (P,) axes.

    Example::

        game, params = load_population("runs/quick")
        acc = mjcomm.game.accuracy_matrix(game, params.sender, params.receiver,
                                          jax.random.PRNGKey(0), 1024)  # (P, P)
    """
    config = read_config(run_dir)
    game = G.make_game(load_arm(config.arm), config)
    keys = jax.random.split(jax.random.PRNGKey(0), config.population_size)
    like = jax.eval_shape(jax.vmap(lambda k: G.init_pair(game, k)), keys)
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
