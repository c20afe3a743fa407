"""The zero-shot benchmark: a suite of tasks, a method's populations scored against each other
and against a held-out partner pool, written as results.json / results.md / index.html.

Per task and seed (one population of P pairs), on fresh episodes of every sender:
- ``sp``: self-play accuracy; ``cp``: cross-play within the population (P x P off-diagonal,
  with the delete-one-pair jackknife s.e.m., `mjcomm.evaluation.metrics.cp_jackknife_sem`);
- ``cp_to_pool``: the method's senders decoded by the pool's receivers; ``cp_from_pool``: the
  pool's senders decoded by the method's receivers;
- ``observer_{trajectory,energy}_on_method``: an external observer trained on the pool's
  senders' episodes and tested on the method's; ``..._on_pool``: trained on the population's
  senders and tested on the pool's;
- ``energy_spearman``: Spearman of intent frequency rank and mean energy per intent (+1: rarer
  intents cost more), mean over the population's senders;
- ``causal_shuffled_sp``: self-play with messages shuffled across episodes (must fall to the
  majority baseline: the receivers read the message, not a side channel).
Each accuracy is also normalised, (acc - majority) / (best_response - majority), where the
best response is a receiver trained on that one sender, reading what the figure's receiver
reads (the trajectory, or for the energy observers the energy alone): 0 is the majority
baseline, 1 as well as a dedicated receiver; senders whose best response beats the majority
by less than `mjcomm.zs.scoring.MIN_HEADROOM` are left out of it (null when none is left).
Seeds are aggregated by the interquartile mean (IQM; it trims only from 4 seeds on) with a
BCa-bootstrap 95% interval (`mjcomm.evaluation.stats`). `mjcomm.zs.scoring` computes them.

Sizes: at ``scale`` F the training budget is F x the paper's, P = max(3, round(10 F)) pairs, and
the evaluation's receivers and observers train max(100, 1000 F) iterations of max(64, 512 F)
episodes per sender; accuracies use max(512, 4096 F) fresh episodes per sender.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from mjcomm import methods as M
from mjcomm.core import config as C
from mjcomm.methods.gradient import PAPER_EPISODES
from mjcomm.zs import pool as PL
from mjcomm.zs.results import (
    SCHEMA_VERSION,
    BenchmarkError,
    json_ready,
    read_results,
    write_results,
)
from mjcomm.zs.scoring import Sizes, score_task, self_play  # noqa: F401  (self_play: a public name here)

SUITES: dict[str, dict] = {
    "zs-v1": {
        "n_intents": (2, 5, 10),
        "rules": {"distribution": "zipf", "receiver_input": "trajectory", "energy_weight": 0.5},
        "population_size": 10,
        "episodes": PAPER_EPISODES,
    },
    # the energy issue's rules (docs/grounding.md, "Rules"): lambda = 0.1 in units of the price of
    # a visible message, the action noise a disturbance the motors fight (it costs no energy)
    "zs-v2": {
        "n_intents": (2, 5, 10),
        "rules": {
            "distribution": "zipf",
            "receiver_input": "trajectory",
            "energy_unit": "visible",
            "energy_weight": 0.1,
            "action_noise": "disturbance",
        },
        "population_size": 10,
        "episodes": PAPER_EPISODES,
    },
    # zs-v1's N = 2 task alone, to check a method end to end in minutes
    "zs-smoke": {
        "n_intents": (2,),
        "rules": {"distribution": "zipf", "receiver_input": "trajectory", "energy_weight": 0.5},
        "population_size": 10,
        "episodes": PAPER_EPISODES,
    },
}
"""Suites: N per task, the rules every task shares (over `Config` defaults), P and the
budget (sender episodes per pair) at scale 1."""

DEFAULT_POOL = Path(__file__).parent / "pools"
POOL_OF = {"zs-smoke": "zs-v1"}
"""The bundled pool a suite uses when it has none of its own."""


def suite_tasks(
    suite: str = "zs-v1", scale: float = 1.0, population_size: int | None = None
) -> list[M.Task]:
    """The tasks of ``suite`` at ``scale`` (budget and P scaled, or P = ``population_size``;
    the rules never are)."""
    if suite not in SUITES:
        raise BenchmarkError(f"unknown suite {suite!r}: use one of {sorted(SUITES)}")
    if not (isinstance(scale, int | float) and 0 < scale <= 1):
        raise BenchmarkError(f"--scale {scale!r}: must be in (0, 1]")
    spec = SUITES[suite]
    sizes = Sizes.at(scale, spec)
    tasks = []
    for n in spec["n_intents"]:
        config = C.from_dict({**spec["rules"], "n_intents": n})
        episodes = max(1, round(spec["episodes"] * scale))
        tasks.append(M.Task(f"n{n}", config, episodes, population_size or sizes.population_size))
    return tasks


def suite_hash(suite: str) -> str:
    """A short hash of a suite's definition and its tasks' rules."""
    tasks = suite_tasks(suite)
    text = json.dumps(
        {"suite": SUITES[suite], "rules": [M.rules_of(t.config) for t in tasks]},
        sort_keys=True,
        default=list,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class BenchmarkStopped(RuntimeError):
    """A benchmark stopped on request between two tasks; its results.json holds every finished
    task, and ``resume`` goes on from it."""


def method_keys(seed: int, n_seeds: int, n_pairs: int, task_index: int) -> jax.Array:
    """(S * P, 2) keys of the method's pairs for one task: population s, pair i gets
    fold_in(fold_in(fold_in(PRNGKey(seed), task), s), i)."""
    root = jax.random.fold_in(jax.random.PRNGKey(seed), task_index)
    return jnp.stack(
        [
            jax.random.fold_in(jax.random.fold_in(root, s), i)
            for s in range(n_seeds)
            for i in range(n_pairs)
        ]
    )


def run_benchmark(
    method_spec: str,
    out: Path,
    suite: str = "zs-v1",
    seeds: int = 5,
    scale: float = 1.0,
    pool_dir: Path | None = None,
    seed: int = 0,
    progress: Callable[[str], Any] | None = None,
    sizes: Sizes | None = None,
    resume: bool = False,
    stop: Callable[[], bool] | None = None,
) -> dict:
    """Trains ``seeds`` populations of the method on every task of ``suite`` and scores them
    (`score_task`); writes ``out``/results.json, results.md and index.html after every task
    (``complete`` is false until the last), so an interrupted run keeps its finished tasks.

    Args:
        resume: go on from ``out``/results.json, scoring only the tasks it lacks; it must be
            of the same method, suite, seeds, scale, sizes and pool.
        stop: asked after every task, once its results are written; True with tasks left
            stops the run there (`BenchmarkStopped`), and ``resume`` goes on from it.

    Raises:
        BenchmarkError, mjcomm.methods.MethodError, mjcomm.zs.pool.PoolError: bad input, before
            any training.
        BenchmarkStopped: ``stop`` answered True after a task, with tasks left.
    """
    if not isinstance(seeds, int) or seeds < 1:
        raise BenchmarkError(f"--seeds {seeds!r}: must be a positive integer")
    tasks = suite_tasks(suite, scale, sizes.population_size if sizes else None)
    pool_dir = Path(pool_dir) if pool_dir else DEFAULT_POOL / POOL_OF.get(suite, suite)
    method = M.load(method_spec)
    pool = PL.load_pool(pool_dir, tasks)
    sizes = sizes or Sizes.at(scale, SUITES[suite])
    say = progress or (lambda line: None)
    results = _header(suite, scale, seeds, seed, method_spec, method, pool_dir, pool, sizes)
    if resume:
        results = _resumed(Path(out), results)
    for i, task in enumerate(tasks):
        if task.name in results["tasks"]:
            say(f"{task.name}: scored already (--resume)")
            continue
        members = results["pool"]["members"][task.name]
        figures, seconds, episodes = _run_task(
            task, i, method, method_spec, seeds, seed, pool, members, sizes, say
        )
        results["tasks"][task.name], results["seconds"][task.name] = figures, seconds
        results.setdefault("episodes", {})[task.name] = episodes
        headline = results["tasks"][task.name]["metrics"]
        say(
            f"{task.name}: SP {headline['sp']['iqm']:.3f}, CP {headline['cp']['iqm']:.3f},"
            f" CP to pool {headline['cp_to_pool']['iqm']:.3f}"
        )
        results["complete"] = len(results["tasks"]) == len(tasks)
        write_results(Path(out), results)
        if stop is not None and stop() and not results["complete"]:
            raise BenchmarkStopped(
                f"stopped on request after task {task.name}: {len(results['tasks'])} of"
                f" {len(tasks)} tasks scored in {out}; the same command with --resume goes on"
            )
    results["complete"] = True
    write_results(Path(out), results)  # also when a resumed run found every task scored
    return results


def _header(
    suite: str,
    scale: float,
    seeds: int,
    seed: int,
    method_spec: str,
    method: Any,
    pool_dir: Path,
    pool: PL.Pool,
    sizes: Sizes,
) -> dict:
    """results.json before any task is scored: what was run against what, and where."""
    from mjcomm.core.checkpoint import provenance

    results = {
        "schema_version": SCHEMA_VERSION,
        "suite": suite,
        "suite_hash": suite_hash(suite),
        "scale": scale,
        "seeds": seeds,
        "seed": seed,
        "method": {"spec": method_spec, "name": method.name},
        "pool": {
            "path": pool_dir.name,
            "hash": pool.hash,
            "members": {t: sum(g.agents.size for g in groups) for t, groups in pool.tasks.items()},
            "of_this_method": pool_members_of(pool, method.name),
        },
        "sizes": dataclasses.asdict(sizes),
        "complete": False,
        "tasks": {},
        "seconds": {},
        "episodes": {},
        "provenance": provenance(),
    }
    return results


def pool_members_of(pool: PL.Pool, name: str) -> dict[str, dict[str, int]]:
    """Per task, how many of the pool's members were made by the method called ``name``:
    'as_run' with no settings or training rules of their own (the method as the benchmark runs
    it), 'variant' with some. Their figures are part of every figure against the pool."""
    counts = {}
    for task, groups in pool.tasks.items():
        kin = [m for g in groups for m in g.members if m.get("method") == name]
        as_run = sum(1 for m in kin if not m.get("method_settings") and not m.get("trained_under"))
        counts[task] = {"as_run": as_run, "variant": len(kin) - as_run}
    return counts


def _run_task(
    task: M.Task,
    i: int,
    method: Any,
    method_spec: str,
    seeds: int,
    seed: int,
    pool: PL.Pool,
    members: int,
    sizes: Sizes,
    say: Callable[[str], None],
) -> tuple[dict, dict, dict]:
    """(figures, seconds, episodes) of task ``i``: the method's ``seeds`` populations trained
    from their own keys within the budget (`mjcomm.methods.train_within_budget`), checked, and
    scored against the pool (``members`` agents on this task, as results.json's header counts
    them). ``episodes``: the budget per pair, the sender episodes used by all pairs, the pairs."""
    n_pairs = seeds * task.population_size
    say(f"{task.name}: training {method.name}, {seeds} x {task.population_size} pairs")
    t0 = time.perf_counter()
    keys = method_keys(seed, seeds, task.population_size, i)
    agents, used = M.train_within_budget(method, task, keys, method_spec)
    say(f"{task.name}: {used / n_pairs:.0f} of {task.episodes} sender episodes per pair used")
    t1 = time.perf_counter()
    say(f"{task.name}: scoring against the pool ({members} agents)")
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), 1000 + i), 0)
    figures = score_task(task, agents, pool.tasks[task.name], seeds, sizes, key)
    seconds = {"train": round(t1 - t0, 1), "score": round(time.perf_counter() - t1, 1)}
    return figures, seconds, {"budget": task.episodes, "used": used, "pairs": n_pairs}


SAME_RUN = ("suite", "suite_hash", "scale", "seeds", "seed", "method", "sizes")
"""The results.json keys a resumed benchmark must share with the run it continues."""


def _resumed(out: Path, fresh: dict) -> dict:
    """The results of ``out`` that a resumed run goes on from (``fresh``'s record otherwise)."""
    if not (out / "results.json").is_file():
        raise BenchmarkError(f"--resume: {str(out)!r} holds no results.json to go on from")
    earlier = read_results(out)
    for key in SAME_RUN:
        if json_ready(earlier.get(key)) != json_ready(fresh[key]):
            raise BenchmarkError(
                f"--resume: {str(out)!r} holds results with another {key} "
                f"({earlier.get(key)!r}, this run {fresh[key]!r}): use a new --out"
            )
    if earlier["pool"]["hash"] != fresh["pool"]["hash"]:
        raise BenchmarkError(f"--resume: {str(out)!r} was scored against another pool")
    resumed = dict(
        fresh,
        tasks=earlier["tasks"],
        seconds=earlier.get("seconds", {}),
        episodes=earlier.get("episodes", {}),
    )
    resumed["provenance"] = earlier["provenance"]
    resumed["resumed"] = earlier.get("resumed", []) + [fresh["provenance"]]
    return resumed
