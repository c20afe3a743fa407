"""Builds the partner pool of a suite: diverse agents frozen as code-free artifacts.

    python train/build_pool.py --out mjcomm/zs/pools/zs-v1 [--suite zs-v1] [--scale 0.25] [--seed 7]

Per task, one population trained at once (`mjcomm.training.population.train`, each pair under its
own condition), its pairs differing in how they were trained (the suite's recipe in `RECIPES`), all
evaluated under the task's rules, plus one scripted, non-learned sender
(`mjcomm.methods.baselines.scripted_table`) with a receiver fitted to it.
- zs-v1: paper (torque curriculum) x 2 seeds, paper without it, the frequency-ordered method,
  and the method without curriculum under lambda = 0.1 and 1.0 (the task: 0.5) and under half
  the task's sigma_a.
- zs-v2: the frequency-ordered method x 3 seeds, paper and paper without curriculum, and the
  frequency-ordered method under half the task's lambda and half its sigma_a; every member at
  learning rate 3e-3 and hidden width 64 (the sizes at which pairs learn on a CPU budget), so
  no member is a built-in method as the benchmark runs it.
``--scale`` is the training budget's share of the paper's. After training, each member's
self-play accuracy is measured on 2048 fresh episodes; the manifest records it beside the
majority baseline, with the scale, the command, commit and machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

import mjcomm  # noqa: F401  (XLA flags)
from mjcomm import methods as M
from mjcomm.core.checkpoint import provenance
from mjcomm.game import rules as G
from mjcomm.game.agents import mlp_sender, receiver_logits
from mjcomm.methods.baselines import ScriptedSender
from mjcomm.methods.gradient import GradientMethod
from mjcomm.training import population
from mjcomm.zs import pool as PL
from mjcomm.zs.benchmark import self_play, suite_tasks

FAST = {"learning_rate": 3e-3, "hidden_size": 64}
"""zs-v2's members' own method settings."""

RECIPES = {
    "zs-v1": (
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
    ),
    "zs-v2": tuple(
        (name, GradientMethod(name, curr, order, overrides=FAST), changes, seed)
        for name, curr, order, changes, seed in (
            ("frequency", False, "frequency", {}, 0),
            ("frequency", False, "frequency", {}, 1),
            ("frequency", False, "frequency", {}, 2),
            ("paper", True, "none", {}, 0),
            ("paper_nocurr", False, "none", {}, 0),
            ("frequency", False, "frequency", {"energy_weight": "half"}, 0),
            ("frequency", False, "frequency", {"sigma_action": "half"}, 0),
        )
    ),
}
"""Per suite: (method name, method, rules it trained under instead of the task's ("half": half
the task's value), seed)."""
RECIPES["zs-smoke"] = RECIPES["zs-v1"]


def learned_group(
    task: M.Task, scale_key: jax.Array, recipe: tuple = RECIPES["zs-v1"]
) -> tuple[list[dict], M.Agents]:
    """Trains every member of ``recipe`` (see `RECIPES`) for ``task`` in one population."""
    configs, members = [], []
    for name, method, changes, seed in recipe:
        rules = {k: getattr(task.config, k) / 2 if v == "half" else v for k, v in changes.items()}
        trained_under = M.Task(task.name, task.config.replace(**rules), task.episodes, 1)
        configs.append(method.config(trained_under, 1))
        member = {"method": name, "trained_under": rules, "seed": seed, "episodes": task.episodes}
        if method.overrides:
            member["method_settings"] = dict(method.overrides)
        members.append(member)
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
    from mjcomm.core.programs import enable_compilation_cache

    enable_compilation_cache()  # as the mjcomm commands: a resumed call loads its compiles
    if (args.out / "manifest.json").exists():
        sys.exit(f"build_pool: {args.out} already holds a pool; give an empty --out")
    if args.suite not in RECIPES:
        sys.exit(f"build_pool: --suite {args.suite!r} has no recipe; use one of {sorted(RECIPES)}")
    if not 0 < args.scale <= 1:
        sys.exit(f"build_pool: --scale {args.scale!r}: must be in (0, 1]")
    tasks = suite_tasks(args.suite, args.scale)
    groups = {}
    t0 = time.perf_counter()
    machine = provenance()  # the commit and machine that train it, taken before training
    out = args.out.resolve()
    inside = out.is_relative_to(Path.cwd().resolve())
    shown = [str(out.relative_to(Path.cwd().resolve())) if inside else "DIR"]
    for i, task in enumerate(tasks):
        key = jax.random.fold_in(jax.random.PRNGKey(args.seed), i)
        members, learned = learned_group(task, key, RECIPES[args.suite])
        scripted = ScriptedSender().train(task, jax.random.fold_in(key, 999)[None])
        sp = self_play(task, learned, jax.random.fold_in(key, 5000))
        for member, value in zip(members, sp, strict=True):
            member["sp"] = round(float(value), 4)
        print(
            f"{task.name}: members' SP {', '.join(f'{v:.3f}' for v in sp)}"
            f" (majority {task.majority:.3f})",
            flush=True,
        )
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
