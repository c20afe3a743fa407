"""The tables `mjcomm bench` prints (`mjcomm.cli.perf`)."""

from __future__ import annotations


def format_scaling(r: dict) -> str:
    lines = [
        f"scaling on {r['device_count']} x {r['device']} ({r['backend']}), batch {r['batch']}, "
        f"T {r['horizon']}, k {r['substeps']}",
        f"{'devices':>8} {'weak: pairs':>12} {'iteration':>11} {'efficiency':>11}   "
        f"{'strong: pairs':>14} {'iteration':>11} {'efficiency':>11}",
    ]
    for w, s in zip(r["weak"], r["strong"], strict=True):
        lines.append(
            f"{w['devices']:>8} {w['pairs']:>12} {w['iteration_s'] * 1e3:>9.1f}ms "
            f"{w['efficiency']:>11.2f}   {s['pairs']:>14} {s['iteration_s'] * 1e3:>9.1f}ms "
            f"{s['efficiency']:>11.2f}"
        )
    return "\n".join(lines)


def format_step(r: dict) -> str:
    lines = [
        f"one physics step of {r['arm']}, {r['examples']} examples, on {r['device']} "
        f"({r['backend']}); median of {r['iterations']} calls",
        f"{'linalg':<18} {'forward':>10} {'fwd + grad':>11} {'compile fwd / grad':>20}",
    ]
    for kind, x in r["results"].items():
        lines.append(
            f"{kind:<18} {x['forward_ms']:>7.2f} ms {x['forward_and_grad_ms']:>8.2f} ms "
            f"{x['forward_compile_s']:>9.1f} s / {x['grad_compile_s']:.1f} s"
        )
    (name, first), *others = r["results"].items()
    for kind, x in others:
        lines.append(
            f"speed-up of {name} over {kind}: forward "
            f"{x['forward_ms'] / first['forward_ms']:.2f}x, forward + gradient "
            f"{x['forward_and_grad_ms'] / first['forward_and_grad_ms']:.2f}x"
        )
    return "\n".join(lines)


def _bytes_text(b: dict | None) -> str:
    if not b:
        return "not reported by this backend"
    gib = 2.0**30
    return (
        f"{b['temp'] / gib:.2f} GiB intermediates + {b['argument'] / gib:.2f} GiB arguments "
        f"+ {b['output'] / gib:.2f} GiB outputs (XLA buffer assignment)"
    )


def format_table(r: dict) -> str:
    # long: one table, a row per figure, read top to bottom
    rows = [
        ("device", f"{r['device']} ({r['backend']})"),
        (
            "population x batch x T x k",
            f"{r['pairs']} x {r['batch']} x {r['horizon']} x {r['substeps']}"
            f" = {r['physics_steps_per_iteration']} physics steps / iteration",
        ),
        ("remat (each physics step)", "on" if r.get("remat", True) else "off"),
        ("linalg (mjx.step)", r.get("linalg", "xla")),
        ("arm", f"{r.get('arm', 'arm4')} ({r.get('integrator', '?')}, {r.get('jacobian', '?')})"),
    ]
    trained = "train_iteration_s" in r
    if trained:
        rows.append(("compile (train step)", f"{r['compile_s']:.1f} s"))
        rows.append(("train step memory", _bytes_text(r.get("train_bytes"))))
    rows.append(("compile (forward)", f"{r['forward_compile_s']:.1f} s"))
    rows.append(("forward memory", _bytes_text(r.get("forward_bytes"))))
    if trained:
        rows.append(("train iteration", f"{r['train_iteration_s'] * 1e3:.1f} ms"))
        rows.append(
            ("train throughput", f"{r['train_steps_per_s']:,.0f} physics steps/s (fwd + bwd)")
        )
    rows.append(("forward-only throughput", f"{r['forward_steps_per_s']:,.0f} physics steps/s"))
    if "stock_forward_steps_per_s" in r:
        rows.append(
            (
                "stock mjx.step forward",
                f"{r['stock_forward_steps_per_s']:,.0f} physics steps/s (plain_rollout: "
                "mjx.Data carried whole, no rewrites)",
            )
        )
    if "reference_iteration_s" in r:
        rows.append(("reference compile", f"{r['reference_compile_s']:.1f} s"))
        rows.append(("reference memory", _bytes_text(r.get("reference_bytes"))))
        rows.append(
            (
                "reference iteration",
                f"{r['reference_iteration_s'] * 1e3:.1f} ms (stock mjx.step + jax.grad of the "
                "same loss, vmapped; plain_train_step)",
            )
        )
    rows.append(("ratios", "(higher is better for mjcomm)"))
    if trained:
        rows.append(("  train / forward", f"{r['train_over_forward']:.3f}  (same linalg)"))
    if "train_over_stock_forward" in r:
        rows.append(("  train / stock forward", f"{r['train_over_stock_forward']:.3f}"))
    if "forward_over_stock_forward" in r:
        rows.append(("  forward / stock forward", f"{r['forward_over_stock_forward']:.2f}x"))
    if "train_over_reference" in r:
        rows.append(
            (
                "  train / plain reference",
                f"{r['train_over_reference']:.2f}x  (speed-up of mjcomm's training step)",
            )
        )
    if "vmap_speedup" in r:
        rows.append(("single-pair iteration", f"{r['single_pair_iteration_s'] * 1e3:.1f} ms"))
        rows.append(
            (
                "vmap speed-up",
                f"{r['vmap_speedup']:.2f}x  (P sequential single-pair steps / "
                "one vmapped population step)",
            )
        )
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    for part, ops in r.get("profile", {}).items():
        lines += ["", f"top operations, one {part} call (traced):"]
        lines += [
            f"  {op['ms']:9.2f} ms {op['share']:6.1%} x{op['count']:<6d} {op['name'][:90]}"
            for op in ops
        ]
    return "\n".join(lines)
