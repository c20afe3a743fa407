"""Builds the partner pool of a suite: diverse agents frozen as code-free artifacts.

    python train/build_pool.py --out mjcomm/pools/zs-v1 [--suite zs-v1] [--scale 0.25] [--seed 7]

Per task, one population trained at once (`mjcomm.population.train`, each pair under its own
condition), its pairs differing in how they were trained, all evaluated under the task's rules:
  paper (torque curriculum) x 2 seeds, paper without it, the frequency-ordered method, and the
  method without curriculum under lambda = 0.1 and 1.0 (the task: 0.5) and under half the
  task's sigma_a;
plus one scripted, non-learned sender (`mjcomm.methods.baselines.scripted_table`) with a
receiver fitted to it. ``--scale`` is the training budget's share of the paper's; the pool's
manifest records it, the command, commit and machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

import mjcomm  # noqa: F401  (XLA flags)
from mjcomm import game as G
from mjcomm import methods as M
from mjcomm import pool as PL
from mjcomm import population
from mjcomm.agents import mlp_sender, receiver_logits
from mjcomm.benchmark import suite_tasks
from mjcomm.checkpoint import provenance
from mjcomm.methods.baselines import ScriptedSender
from mjcomm.methods.gradient import GradientMethod

VARIANTS = (
    ("paper", GradientMethod("paper"), {}, 0),
    ("paper", GradientMethod("paper"), {}, 1),
    ("paper_nocurr", GradientMethod("paper_nocurr", torque_curriculum=False), {}, 0),
    (
        "frequency",
        GradientMethod("frequency", torque_curriculum=False, intent_curriculum="frequency"),
        {},
        0,
    ),
    (
        "paper_nocurr",
        GradientMethod("paper_nocurr", torque_curriculum=False),
        {"energy_weight": 0.1},
        0,
    ),
    (
        "paper_nocurr",
        GradientMethod("paper_nocurr", torque_curriculum=False),
        {"energy_weight": 1.0},
        0,
    ),
    (
        "paper_nocurr",
        GradientMethod("paper_nocurr", torque_curriculum=False),
        {"sigma_action": "half"},
        0,
    ),
)
"""(method name, method, rules it trained under instead of the task's, seed)."""


def learned_group(task: M.Task, scale_key: jax.Array) -> tuple[list[dict], M.Agents]:
    """Trains every variant of `VARIANTS` for ``task`` in one population."""
    configs, members = [], []
    for name, method, changes, seed in VARIANTS:
        rules = dict(changes)
        if rules.get("sigma_action") == "half":
            rules["sigma_action"] = task.config.sigma_action / 2
        trained_under = M.Task(task.name, task.config.replace(**rules), task.episodes, 1)
        configs.append(method.config(trained_under, 1))
        members.append(
            {"method": name, "trained_under": rules, "seed": seed, "episodes": task.episodes}
        )
    config = configs[0].replace(population_size=len(configs))
    game = G.make_game(task.game.arm, config, configs)
    conditions = G.stack_conditions([game.condition(c) for c in configs])
    keys = jax.vmap(lambda i: jax.random.fold_in(scale_key, i))(
        jax.numpy.array([100 * m["seed"] + j for j, m in enumerate(members)])
    )
    state = population.train(game, keys, conditions=conditions)
    params = state.params
    return members, M.Agents(params.sender, params.receiver, mlp_sender, receiver_logits)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--suite", default="zs-v1")
    p.add_argument("--scale", type=float, default=0.25)
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args(argv)
    if (args.out / "manifest.json").exists():
        sys.exit(f"build_pool: {args.out} already holds a pool; give an empty --out")
    tasks = suite_tasks(args.suite, args.scale)
    groups = {}
    t0 = time.perf_counter()
    machine = provenance()  # the commit and machine that train it, taken before training
    out = args.out.resolve()
    inside = out.is_relative_to(Path.cwd().resolve())
    shown = [str(out.relative_to(Path.cwd().resolve())) if inside else "DIR"]
    for i, task in enumerate(tasks):
        key = jax.random.fold_in(jax.random.PRNGKey(args.seed), i)
        members, learned = learned_group(task, key)
        scripted = ScriptedSender().train(task, jax.random.fold_in(key, 999)[None])
        groups[task.name] = [
            ("mlp", members, learned),
            ("scripted", [{"method": "scripted", "trained_under": {}, "seed": 0}], scripted),
        ]
        print(f"{task.name}: pool trained ({time.perf_counter() - t0:.0f} s)", flush=True)
    words = list(argv or sys.argv[1:])
    for i, w in enumerate(words[:-1]):
        if w == "--out":
            words[i + 1] = shown[0]  # a folder outside the repository is written DIR
    record = {
        "command": "python train/build_pool.py " + " ".join(words),
        "scale": args.scale,
        "seconds": round(time.perf_counter() - t0, 1),
        "provenance": machine,
    }
    digest = PL.save_pool(args.out, args.suite, tasks, groups, built=record)
    print(f"pool {args.out}: SHA-256 {digest}")


if __name__ == "__main__":
    main()
