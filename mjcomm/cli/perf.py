"""``mjcomm bench``: throughput, compile time and the vmap speed-up of population training.

Figures printed:

- compile: seconds to compile one population training step (forward + backward).
- train steps/s: physics steps per second inside training, P * B * T * k per iteration divided
  by the wall time of an iteration (forward rollout, backward through mjx.step, Adam).
- forward steps/s: physics steps per second of the same P * B rollouts without gradients.
- stock forward steps/s: the same rollouts written as an MJX user would write them
  (`plain_rollout`: stock `mjx.step` on a whole `mjx.Data`, none of mjcomm's rewrites).
- reference iteration: a plain vmapped training iteration at the same arm and sizes, stock
  `mjx.step` + `jax.grad` of the same loss + Adam (`plain_train_step`).
- ratios, all from one run: train / forward (the share of forward-only speed that training
  keeps, same linalg), train / stock forward, forward / stock forward, and train / plain
  reference (the speed-up of mjcomm's training step over the plain one).
- memory: XLA's buffer assignment of the compiled training step and forward rollout
  (intermediates, arguments, outputs), so ``--no-remat`` can be sized before it runs out.
- vmap speed-up: P sequential single-pair iterations divided by one vmapped P-pair iteration.
- with ``--step KINDS``, instead: one physics step for P * B states, forward and forward +
  gradient, per linalg variant (milliseconds per call, compile seconds), and the speed-up of
  the first variant over each other one.
- with ``--profile DIR``: one training iteration and one forward rollout traced with the JAX
  profiler (Perfetto traces under DIR/train and DIR/forward, viewable at ui.perfetto.dev), and
  the operations that took the most time in each: device kernels on a GPU. On CPU the trace has
  no device process and the summary of host events says little (XLA's CPU executor waits
  dominate it); read the trace itself there.
"""

from __future__ import annotations

import collections
import gzip
import json
import shlex
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp

# the reference and the tables live in modules of their own; their names stay importable here
from mjcomm.cli.perf_reference import (  # noqa: F401
    plain_episodes,
    plain_pair_loss,
    plain_rollout,
    plain_train_step,
)
from mjcomm.cli.perf_report import (  # noqa: F401
    _bytes_text,
    format_scaling,
    format_step,
    format_table,
)


def _time_calls(fn, arg, n: int) -> float:
    """Mean seconds per call of ``fn(arg)`` (state-threading), after one warm-up call."""
    out = fn(arg)
    jax.block_until_ready(out)
    state = out[0] if isinstance(out, tuple) else arg
    start = time.perf_counter()
    for _ in range(n):
        out = fn(state)
        state = out[0] if isinstance(out, tuple) else state
    jax.block_until_ready(out)
    return (time.perf_counter() - start) / n


def program_bytes(compiled) -> dict[str, int] | None:
    """XLA's buffer assignment of a compiled program, in bytes: ``temp`` (intermediates, e.g.
    the residuals kept for the backward pass), ``argument`` and ``output``; None where the
    backend does not report it. Peak device memory is about their sum less ``alias``."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - backends without the analysis raise various errors
        return None
    if m is None:
        return None
    return {
        "temp": int(m.temp_size_in_bytes),
        "argument": int(m.argument_size_in_bytes),
        "output": int(m.output_size_in_bytes),
        "alias": int(m.alias_size_in_bytes),
    }


def top_ops(trace: dict, n: int = 15) -> list[dict]:
    """The ``n`` operations of a Chrome/Perfetto trace that took the most time in total.

    Counts leaf events (complete events, ``ph == "X"``, with no other event of their thread
    inside them, so wrappers such as a loop or an executor are not counted twice) of the
    device processes (named ``/device:...``) when the trace has any, else of every process,
    leaving out Python frames (names starting with ``$``).

    Args:
        trace: the parsed JSON of a trace (``{"traceEvents": [...]}`` or the list itself).
        n: how many to return.

    Returns:
        [{"name", "ms" (total milliseconds), "count", "share" (of the counted time)}], longest
        first.
    """
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    names = {
        e["pid"]: e.get("args", {}).get("name", "")
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    device_pids = {pid for pid, name in names.items() if name.startswith("/device:")}
    threads: dict = collections.defaultdict(list)
    for e in events:
        if e.get("ph") != "X" or str(e.get("name", "")).startswith("$"):
            continue
        if device_pids and e.get("pid") not in device_pids:
            continue
        threads[(e.get("pid"), e.get("tid"))].append(e)
    total_us: collections.Counter = collections.Counter()
    count: collections.Counter = collections.Counter()
    for thread in threads.values():
        thread.sort(key=lambda e: (float(e.get("ts", 0.0)), -float(e.get("dur", 0.0))))
        for i, e in enumerate(thread):
            end = float(e.get("ts", 0.0)) + float(e.get("dur", 0.0))
            if i + 1 < len(thread) and float(thread[i + 1].get("ts", 0.0)) < end:
                continue  # another event starts inside this one: not a leaf
            total_us[e["name"]] += float(e.get("dur", 0.0))
            count[e["name"]] += 1
    whole = sum(total_us.values()) or 1.0
    return [
        {"name": name, "ms": us / 1e3, "count": count[name], "share": us / whole}
        for name, us in total_us.most_common(n)
    ]


def _profile(fn, arg, out: Path) -> list[dict]:
    """Traces one call of ``fn(arg)`` into ``out`` and returns its `top_ops`."""
    out.mkdir(parents=True, exist_ok=True)
    with jax.profiler.trace(str(out), create_perfetto_trace=True):
        jax.block_until_ready(fn(arg))
    traces = out.glob("plugins/profile/*/perfetto_trace.json.gz")
    path = max(traces, key=lambda p: p.stat().st_mtime)
    with gzip.open(path, "rt") as fh:
        return top_ops(json.load(fh))


def bench_config(
    arm_name: str,
    pairs: int,
    batch: int,
    horizon: int,
    substeps: int,
    remat: bool = True,
    linalg: str = "xla",
):
    """The config every benchmark times: N = 5 intents, lambda = 0.1, one-iteration chunks."""
    from mjcomm.core import config as C

    return C.from_dict(
        dict(
            arm=arm_name,
            population_size=pairs,
            batch_size=batch,
            horizon=horizon,
            substeps=substeps,
            log_every=1,
            iterations=1,
            n_intents=5,
            energy_weight=0.1,
            remat=remat,
            linalg=linalg,
        )
    )


def measure(
    pairs: int,
    batch: int,
    horizon: int,
    substeps: int,
    iterations: int = 5,
    arm_name: str = "arm4",
    sequential: bool = True,
    remat: bool = True,
    profile_dir: Path | None = None,
    linalg: str = "xla",
    train: bool = True,
    reference: bool = True,
) -> dict:
    """Runs the measurements and returns the figures as a dict (with ``profile_dir``, also
    the top operations of one traced training iteration and forward rollout; without
    ``train``, the forward rollouts alone; without ``reference``, no plain reference training
    step, `plain_train_step`)."""
    # long: its phases (compile, time, the stock and plain references) share the programs
    # and timers of one measurement
    import mujoco

    from mjcomm.game import rules as G
    from mjcomm.physics.arm import load_arm
    from mjcomm.training import population as Pop

    arm = load_arm(arm_name)
    cfg = bench_config(arm_name, pairs, batch, horizon, substeps, remat, linalg)
    game = G.make_game(arm, cfg)
    trainer = Pop.make_trainer(game)
    state = trainer.init(Pop.pair_keys(0, pairs), game.conditions())
    step = trainer.step

    if train:
        t0 = time.perf_counter()
        compiled = step.lower(state).compile()
        compile_s = time.perf_counter() - t0
        train_s = _time_calls(compiled, state, iterations)
    steps_per_iter = pairs * batch * horizon * substeps

    intents = jnp.zeros((pairs, batch), jnp.int32)
    keys = jax.random.split(jax.random.PRNGKey(1), pairs)

    def compile_forward(episodes_of):
        """The episodes alone (sender and physics, no gradient), compiled, and its compile s."""

        @jax.jit
        def forward(key_batch):
            eps = jax.vmap(episodes_of)(state.params.sender, intents, key_batch)
            return jnp.sum(eps.energy)

        t0 = time.perf_counter()
        compiled = forward.lower(keys).compile()
        return compiled, time.perf_counter() - t0

    forward_c, forward_compile_s = compile_forward(lambda s, i, k: G.generate(game, s, i, k))
    forward_s = _time_calls(forward_c, keys, iterations)
    # stock mjx.step as an MJX user runs it, on the same episodes (plain_rollout)
    stock_c, _ = compile_forward(lambda s, i, k: plain_episodes(game, s, i, k))
    stock_s = _time_calls(stock_c, keys, iterations)

    result = {
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "pairs": pairs,
        "batch": batch,
        "horizon": horizon,
        "substeps": substeps,
        "remat": remat,
        "linalg": linalg,
        "arm": Path(arm_name).name,
        # enum names without their prefix: mjINT_IMPLICITFAST -> implicitfast
        "integrator": mujoco.mjtIntegrator(arm.mj_model.opt.integrator)
        .name.split("_", 1)[1]
        .lower(),
        "jacobian": mujoco.mjtJacobian(arm.mj_model.opt.jacobian).name.split("_", 1)[1].lower(),
        "physics_steps_per_iteration": steps_per_iter,
        "forward_compile_s": forward_compile_s,
        "forward_bytes": program_bytes(forward_c),
        "forward_steps_per_s": steps_per_iter / forward_s,
        "stock_forward_steps_per_s": steps_per_iter / stock_s,
        "forward_over_stock_forward": stock_s / forward_s,
    }
    if train:
        result.update(
            compile_s=compile_s,
            train_bytes=program_bytes(compiled),
            train_iteration_s=train_s,
            train_steps_per_s=steps_per_iter / train_s,
            train_over_forward=forward_s / train_s,
            train_over_stock_forward=stock_s / train_s,
        )
    if train and reference:
        # the plain reference: stock mjx.step + jax.grad of the same loss, vmapped over pairs
        ref_step, optimizer = plain_train_step(game)
        ref_state = (state.params, jax.vmap(optimizer.init)(state.params), state.key)
        t0 = time.perf_counter()
        ref_c = ref_step.lower(ref_state).compile()
        result["reference_compile_s"] = time.perf_counter() - t0
        result["reference_bytes"] = program_bytes(ref_c)
        ref_s = _time_calls(ref_c, ref_state, iterations)
        result["reference_iteration_s"] = ref_s
        result["reference_steps_per_s"] = steps_per_iter / ref_s
        result["train_over_reference"] = ref_s / train_s
    if profile_dir is not None:
        result["profile"] = {"forward": _profile(forward_c, keys, Path(profile_dir) / "forward")}
        if train:
            result["profile"]["train"] = _profile(compiled, state, Path(profile_dir) / "train")
    if train and sequential and pairs > 1:
        single_game = G.make_game(arm, cfg.replace(population_size=1))
        single = Pop.make_trainer(single_game)
        s_state = single.init(Pop.pair_keys(0, 1), single_game.conditions())
        s_step = single.step.lower(s_state).compile()
        single_s = _time_calls(s_step, s_state, iterations)
        result["single_pair_iteration_s"] = single_s
        result["vmap_speedup"] = pairs * single_s / train_s
    return result


def _sharded_iteration_s(arm, cfg, n_devices: int, iterations: int) -> float:
    from mjcomm.core import sharding as S
    from mjcomm.game import rules as G
    from mjcomm.training import population as Pop

    game = G.make_game(arm, cfg)
    trainer = Pop.make_trainer(game)
    mesh = S.training_mesh(n_devices)  # what a run on n_devices trains on
    state = Pop.init_state(trainer, Pop.pair_keys(0, cfg.population_size), game.conditions(), mesh)
    compiled = trainer.step.lower(state).compile()
    return _time_calls(compiled, state, iterations)


def scaling(
    pairs_per_device: int,
    batch: int,
    horizon: int,
    substeps: int,
    iterations: int = 5,
    arm_name: str = "arm4",
) -> dict:
    """Weak and strong scaling of one training iteration over 1, 2, 4, ... visible devices.

    Weak: ``pairs_per_device * d`` pairs on d devices (efficiency t_1 / t_d, ideal 1). Strong:
    ``pairs_per_device * D`` pairs (D = all devices) on d devices (efficiency
    t_1 / (d * t_d), ideal 1).
    """
    from mjcomm.physics.arm import load_arm

    arm = load_arm(arm_name)
    total = jax.device_count()
    counts = [d for d in (1, 2, 4, 8, 16, 32, 64) if d <= total]
    if counts[-1] != total:
        counts.append(total)

    def cfg(pairs):
        return bench_config(arm_name, pairs, batch, horizon, substeps)

    weak, strong = [], []
    for d in counts:
        t = _sharded_iteration_s(arm, cfg(pairs_per_device * d), d, iterations)
        weak.append({"devices": d, "pairs": pairs_per_device * d, "iteration_s": t})
        t = _sharded_iteration_s(arm, cfg(pairs_per_device * total), d, iterations)
        strong.append({"devices": d, "pairs": pairs_per_device * total, "iteration_s": t})
    for row in weak:
        row["efficiency"] = weak[0]["iteration_s"] / row["iteration_s"]
    for row in strong:
        row["efficiency"] = strong[0]["iteration_s"] / (row["devices"] * row["iteration_s"])
    return {
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "device_count": total,
        "pairs_per_device": pairs_per_device,
        "batch": batch,
        "horizon": horizon,
        "substeps": substeps,
        "weak": weak,
        "strong": strong,
    }


def step_timing(arm_name: str, examples: int, kinds: list[str], iterations: int) -> dict:
    """One physics step of the arm for ``examples`` states at once, per linalg variant.

    Each variant is the step as training runs it (`mjcomm.physics.arm.rollout_step_fn` with remat
    on), vmapped over random states near the rest pose, random velocities (rad/s) and torques (N m).
    The gradient is that of a sum of sines of the step's outputs, with respect to its inputs.
    Both programs are compiled ahead of time; each time is the median of ``iterations`` calls
    after one warm-up call.

    Args:
        arm_name: bundled arm name or MJCF path.
        examples: states per call (e.g. pairs * batch).
        kinds: `mjcomm.physics.linalg.LINALG_KINDS` to time, in this order.
        iterations: timed calls per program.

    Returns:
        ``{"device", "backend", "arm", "examples", "iterations", "results": {kind: {"forward_ms",
        "forward_and_grad_ms", "forward_compile_s", "grad_compile_s", "forward_steps_per_s",
        "grad_steps_per_s"}}}``.
    """
    from mjcomm.physics.arm import load_arm, rollout_step_fn

    arm = load_arm(arm_name)
    d0 = arm.init_data()
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    qpos = jnp.broadcast_to(d0.qpos, (examples, arm.nq))
    qpos = qpos + 0.1 * jax.random.normal(k[0], (examples, arm.nq))
    qvel = jax.random.normal(k[1], (examples, arm.nv))
    ctrl = jax.random.normal(k[2], (examples, arm.nu))
    qfrc = jnp.zeros((examples, arm.nv))
    args = (qpos, qvel, ctrl, qfrc)

    def median_s(fn) -> float:
        jax.block_until_ready(fn(*args))
        times = []
        for _ in range(iterations):
            start = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - start)
        return sorted(times)[len(times) // 2]

    results = {}
    for kind in kinds:
        step = rollout_step_fn(arm, d0, remat=True, linalg=kind)

        def loss(*a, step=step):
            return sum(jnp.sum(jnp.sin(o * (i + 1))) for i, o in enumerate(jax.vmap(step)(*a)))

        start = time.perf_counter()
        forward = jax.jit(jax.vmap(step)).lower(*args).compile()
        forward_compile = time.perf_counter() - start
        start = time.perf_counter()
        grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2))).lower(*args).compile()
        grad_compile = time.perf_counter() - start
        tf, tg = median_s(forward), median_s(grad)
        results[kind] = {
            "forward_ms": tf * 1e3,
            "forward_and_grad_ms": tg * 1e3,
            "forward_compile_s": forward_compile,
            "grad_compile_s": grad_compile,
            "forward_steps_per_s": examples / tf,
            "grad_steps_per_s": examples / tg,
        }
    return {
        "device": str(jax.devices()[0].device_kind),
        "backend": jax.default_backend(),
        "arm": arm_name,
        "examples": examples,
        "iterations": iterations,
        "results": results,
    }


def _write_out(args, result: dict) -> None:
    """Writes ``result`` to ``--out`` (atomically), when given."""
    if args.out:
        from mjcomm.core.checkpoint import atomic_write_json

        atomic_write_json(Path(args.out), result)
        print(f"figures written to {args.out}")


def _record_print_write(args, result: dict, table: Callable[[dict], str]) -> None:
    """Adds the command and the provenance to ``result``, prints ``table(result)`` and writes
    ``result`` to ``--out``."""
    from mjcomm.core.checkpoint import provenance

    result["command"] = "mjcomm " + shlex.join(getattr(args, "argv", ["bench"]))
    result["provenance"] = provenance()
    print(table(result))
    _write_out(args, result)


def main(args) -> None:
    from mjcomm.core.config import ConfigError

    for name in ("pairs", "batch", "horizon", "substeps", "iterations"):
        if getattr(args, name) <= 0:
            raise ConfigError(f"--{name}={getattr(args, name)}: must be a positive integer")
    if args.out and Path(args.out).exists():
        raise ConfigError(f"--out {args.out!r} already exists: name a new file")
    if args.step:
        from mjcomm.physics.linalg import LINALG_KINDS

        for flag in ("scaling", "profile", "forward_only", "no_remat"):
            if getattr(args, flag):
                opt = "--" + flag.replace("_", "-")
                raise ConfigError(f"--step with {opt}: --step times one physics step; drop {opt}")
        kinds = args.step.split(",")
        for kind in kinds:
            if kind not in LINALG_KINDS:
                raise ConfigError(f"--step {args.step!r}: {kind!r} is not one of {LINALG_KINDS}")
        result = step_timing(args.arm, args.pairs * args.batch, kinds, args.iterations)
        _record_print_write(args, result, format_step)
        return
    if args.scaling:
        result = scaling(
            args.pairs, args.batch, args.horizon, args.substeps, args.iterations, args.arm
        )
        _record_print_write(args, result, format_scaling)
        return
    profile = args.profile
    if profile and Path(profile).exists() and any(Path(profile).iterdir()):
        raise ConfigError(f"--profile {profile!r} already holds files: name a new or empty folder")
    result = measure(
        args.pairs,
        args.batch,
        args.horizon,
        args.substeps,
        args.iterations,
        args.arm,
        sequential=not args.skip_sequential,
        reference=not args.skip_reference,
        remat=not args.no_remat,
        linalg=args.linalg,
        profile_dir=Path(profile) if profile else None,
        train=not args.forward_only,
    )
    _record_print_write(args, result, format_table)
