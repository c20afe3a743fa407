"""A grid of runs trained and evaluated as one population: one compile, one big GPU batch.

Runs that share the arm, the episode shape, the networks and the optimiser, and differ only in
their condition (N, intent distribution, lambda, what receivers read, curriculum and iteration
counts, seed), become consecutive blocks of ``population_size`` pairs of one population. Each
pair carries its `mjcomm.game.rules.Condition` as traced data; parameters are padded to the largest
N and receiver input with zeros that get zero gradients, and every random draw is independent of
the padding, so a run trained in a grid matches the same run trained alone to float rounding.

On disk the grid keeps its resumable checkpoint in ``GRID_DIR``; each run gets an ordinary run
directory (config.json, metrics.jsonl, population, summary.json, then eval.json) that `mjcomm
eval`, `render` and `report` read like any other.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjcomm.core import checkpoint as ckpt
from mjcomm.core import config as C
from mjcomm.core import seeds
from mjcomm.game import rules as G
from mjcomm.physics.arm import load_arm
from mjcomm.training import population as Pop
from mjcomm.training import run as R

CONDITION_FIELDS = C.keys_of("condition") | {"checkpoint_every", "observer_iterations"}
"""Config fields the runs of a grid may differ in; every other field must agree: the
conditions (per-pair data), how often each run would checkpoint alone (a grid checkpoints on
its own schedule) and the observer's iterations (evaluated run by run)."""


class GridError(ValueError):
    """Runs that cannot share a grid; the message names the field."""


def check_grid(configs: dict[str, C.Config]) -> None:
    """Raises GridError unless the runs differ only in `CONDITION_FIELDS`."""
    names = list(configs)
    first = configs[names[0]].to_dict()
    for name in names[1:]:
        other = configs[name].to_dict()
        for key, value in first.items():
            if key not in CONDITION_FIELDS and other[key] != value:
                raise GridError(
                    f"run {name!r} has {key}={other[key]!r} but {names[0]!r} has {value!r}: "
                    "runs of one grid differ only in " + ", ".join(sorted(CONDITION_FIELDS))
                )


class Grid:
    """The population of a grid of runs (see the module docstring).

    Attributes:
        names, configs: the runs, in order; run r holds pairs r*P ... (r+1)*P - 1.
        game: the shared game (shapes fit every run).
        conditions: (R * P,) `Condition` of every pair.
        keys: (R * P, 2) each pair's key, fold_in(PRNGKey(run seed), i).
        eval_keys: (R, 2) the runs' training-time evaluation keys (stream ``training_eval``).
        trainer: the jitted `mjcomm.training.population.Trainer`.
    """

    def __init__(self, configs: dict[str, C.Config]):
        check_grid(configs)
        self.names = list(configs)
        self.configs = [configs[n] for n in self.names]
        first = self.configs[0]
        self.p_run = first.population_size
        self.game = G.make_game(load_arm(first.arm), first, self.configs)
        self.conditions = G.stack_conditions(
            [self.game.condition(cfg) for cfg in self.configs for _ in range(self.p_run)]
        )
        self.keys = jnp.concatenate([Pop.pair_keys(cfg.seed, self.p_run) for cfg in self.configs])
        self.eval_keys = jnp.stack(
            [seeds.stream_key(c.seed, "training_eval") for c in self.configs]
        )
        # each run's pairs are drawn at the run's own shapes, then padded
        shapes = sorted({(cfg.n_intents, cfg.receiver_input) for cfg in self.configs})
        by_shape = {
            s: next(c for c in self.configs if (c.n_intents, c.receiver_input) == s) for s in shapes
        }
        branches = [(lambda key, cfg=by_shape[s]: G.init_pair(self.game, key, cfg)) for s in shapes]

        def init_params(key, cond):
            match = jnp.stack(
                [
                    (cond.n_intents == n) & (cond.energy_input == (kind == "energy"))
                    for n, kind in shapes
                ]
            )
            return jax.lax.switch(jnp.argmax(match), branches, key)

        self.trainer = Pop.make_trainer(self.game, init_params)
        self._state_like = None

    def run_params(self, params: G.PairParams, r: int) -> G.PairParams:
        """Run r's pairs (P,), at the run's own shapes."""
        rows = slice(r * self.p_run, (r + 1) * self.p_run)
        mine = jax.tree_util.tree_map(lambda x: np.asarray(x)[rows], params)
        return G.unpad_pair(self.game, mine, self.configs[r])

    def state_like(self):
        """The trainer's state as shapes and dtypes (traced once per grid)."""
        if self._state_like is None:
            self._state_like = R.state_like(self.trainer, self.keys, self.conditions)
        return self._state_like

    def evaluation_keys(self) -> jax.Array:
        """(R, 2) the runs' evaluation keys (stream ``evaluation`` of `mjcomm.core.seeds`, as
        `mjcomm eval` uses)."""
        return jnp.stack([seeds.stream_key(c.seed, "evaluation") for c in self.configs])


def start_evaluation(grid: Grid) -> Future:
    """Builds the grid's `mjcomm.evaluation.metrics.Evaluation` on a thread of its own
    (`mjcomm.evaluation.metrics.start_evaluation`), so that its programs trace and compile beside
    the training of the grid (start it once the training's own tracing is done: both hold Python's
    GIL while tracing); pass the result to `evaluate_grid`. Values are those of an evaluation
    built after training."""
    from mjcomm.evaluation import metrics as M

    params_like = grid.state_like().params  # on the caller's thread, not beside its tracing
    return M.start_evaluation(
        grid.game, params_like, grid.conditions, grid.configs, grid.evaluation_keys()
    )


def grid_differences(recorded: dict, configs: dict, most: int = 3) -> str:
    """Where a grid.json's ``recorded`` configs differ from ``configs`` ({run: config dict}),
    e.g. "run 'a': linalg='xla' there, 'fused_batch_last' here"; at most ``most`` items, ""
    when they agree (or nothing is recorded)."""
    if not recorded:
        return ""
    items = [f"run {n!r} only there" for n in recorded if n not in configs]
    items += [f"run {n!r} only here" for n in configs if n not in recorded]
    for name, config in configs.items():
        there = recorded.get(name, {})
        for key, value in config.items():
            if key in there and there[key] != value:
                items.append(f"run {name!r}: {key}={there[key]!r} there, {value!r} here")
    more = f"; and {len(items) - most} more" if len(items) > most else ""
    return "; ".join(items[:most]) + more


def _record(grid: Grid) -> dict:
    return {
        "runs": grid.names,
        "configs": {n: c.to_dict() for n, c in zip(grid.names, grid.configs, strict=True)},
        "provenance": ckpt.provenance(),
    }


def train_grid(
    configs: dict[str, C.Config],
    run_dirs: dict[str, Path],
    grid_dir: Path,
    *,
    progress: bool = True,
    checkpoint_every: int = 500,
    log: Callable[[str], None] | None = None,
    grid: Grid | None = None,
    started: Callable[[], Any] | None = None,
    stop: Callable[[], bool] | None = None,
    traced: Callable[[], Any] | None = None,
) -> Grid:
    """Trains a grid of runs (or resumes it from ``grid_dir``'s checkpoint).

    Writes each run's config.json and metrics.jsonl as training goes, and its population and
    summary.json at the end; the grid's checkpoint lives in ``grid_dir``. Run directories must
    be new or hold an unfinished run of the same config.

    ``log``, if given, gets one line per checkpoint (iterations done, seconds so far);
    ``grid``, if given, is the `Grid` of ``configs`` to train (built here when None);
    ``traced`` is called once the first chunk is traced (it compiles meanwhile), ``started``
    once it is compiled and dispatched, and ``stop`` after every chunk: True checkpoints and
    raises `mjcomm.training.run.TrainingStoppedError` (see `mjcomm.training.population.train`).

    Returns:
        The `Grid`. Its ``final_params`` attribute holds the trained, padded parameters and
        ``timing`` the wall-clock figures: ``first_chunk_s`` (compiles included),
        ``iterations_per_s`` after the first chunk, ``iterations`` trained in this call.
    """
    from mjcomm.core import sharding as S

    grid = grid or Grid(configs)
    grid_dir = Path(grid_dir)
    primary = S.is_primary()
    chash, start, state = _grid_checkpoint(grid, grid_dir)
    for name, cfg in zip(grid.names, grid.configs, strict=True):
        out = Path(run_dirs[name])
        if primary and start == 0:
            out = R.prepare_out_dir(out, force=R.is_run(out) and R.read_config(out) == cfg)
            R.write_record(out, cfg)

    timing = R.drive(
        R.Training(grid.game, grid.keys, grid.trainer, grid.conditions, grid.eval_keys),
        [
            R.RunSlot(cfg, Path(run_dirs[name]), lambda params, r=r: grid.run_params(params, r))
            for r, (name, cfg) in enumerate(zip(grid.names, grid.configs, strict=True))
        ],
        grid_dir,
        chash,
        start,
        state,
        what="grid training",
        n_devices=S.device_count(grid.configs[0].devices, len(grid.names) * grid.p_run),
        checkpoint_every=checkpoint_every,
        resumed=bool(start),
        progress=progress,
        desc="training grid",
        summary_extra=lambda r: {
            "grid": {"runs": grid.names, "index": r},
            "notes": "trained in a grid of runs (one population, see mjcomm.training.grid); "
            "train_seconds is the whole grid's; sp_accuracy and accuracy_matrix come from "
            "fresh episodes (eval_batch_size per sender, key stream training_eval, see "
            "mjcomm.core.seeds).",
        },
        on_checkpoint=log,
        started=started,
        stop=stop,
        traced=traced,
    )
    grid.final_params = timing.pop("final_params")
    timing.pop("summaries")
    grid.timing = timing
    return grid


def _grid_checkpoint(grid: Grid, grid_dir: Path) -> tuple[str, int, Any]:
    """(config hash, iteration, state) the grid goes on from: ``grid_dir``'s checkpoint if it
    is this grid's (0, None when there is none; then grid.json is written), refused with the
    configs' differences if it is another grid's."""
    from mjcomm.core import sharding as S

    record = _record(grid)
    hashed = record["configs"]
    earlier: dict = {}
    if (grid_dir / "grid.json").is_file():  # recorded before a field existed: hashed as it was
        earlier = json.loads((grid_dir / "grid.json").read_text()).get("configs", {})
        hashed = {n: C.as_recorded(c, earlier.get(n, c)) for n, c in hashed.items()}
    chash = ckpt.config_hash(hashed)
    differences = grid_differences(earlier, hashed)
    start, state = R.load_matching_checkpoint(
        grid_dir,
        grid.state_like(),
        chash,
        f"{str(grid_dir)!r} holds the checkpoint of another grid"
        + (f" ({differences})" if differences else "")
        + ": use a new --out or --force",
    )
    if S.is_primary() and state is None:
        grid_dir.mkdir(parents=True, exist_ok=True)
        ckpt.atomic_write_json(grid_dir / "grid.json", record)
    return chash, start, state


def evaluate_grid(
    configs: dict[str, C.Config],
    run_dirs: dict[str, Path],
    grid: Grid | None = None,
    evaluation: Any = None,
) -> list[dict]:
    """Evaluates every run of a trained grid at once and writes each run's eval.json.

    The same evaluation as `mjcomm eval` (`mjcomm.evaluation.metrics.evaluate_runs`), with run r's
    key stream ``evaluation`` (`mjcomm.core.seeds`).

    Args:
        configs, run_dirs: the runs and their directories.
        grid: the trained `Grid` (its ``final_params`` are evaluated); None: built from
            ``configs``, parameters read from the run directories.
        evaluation: the grid's `mjcomm.evaluation.metrics.Evaluation` built ahead (see
            `start_evaluation`); None builds one here. Its ``seconds`` tell the time spent
            waiting for compiles and running.
    """
    from mjcomm.core import sharding as S
    from mjcomm.evaluation import metrics as M

    grid = grid or Grid(configs)
    params = getattr(grid, "final_params", None)
    if params is None:
        padded = []
        for name, cfg in zip(grid.names, grid.configs, strict=True):
            _, p = R.load_population(run_dirs[name])
            padded.append(G.pad_pair(grid.game, p, cfg))
        params = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *padded)
    if evaluation is None:
        keys = grid.evaluation_keys()
        evaluation = M.Evaluation(grid.game, params, grid.conditions, grid.configs, keys)
    results = evaluation.run(params)
    for name, cfg, ev in zip(grid.names, grid.configs, results, strict=True):
        out = Path(run_dirs[name])
        ev["energy_over_training"] = M.energy_over_training(R.read_metrics(out))
        ev["grid"] = {"runs": grid.names}
        if S.is_primary():
            R.write_eval(out, ev, cfg)
    return results
