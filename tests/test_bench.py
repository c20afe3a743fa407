"""The benchmark's trace summary on a hand-built trace, and its refusal of a used folder."""

import re

import pytest

from mjcomm.cli import perf as bench

from .conftest import TINY, check_jit, mjcomm_cli


def _trace(with_device: bool) -> dict:
    meta = [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
    ]
    if with_device:
        gpu = {"name": "/device:GPU:0"}
        meta.append({"ph": "M", "name": "process_name", "pid": 2, "args": gpu})
    host = [
        {"ph": "X", "pid": 1, "tid": 1, "ts": 0.0, "name": "$api.py:1 block", "dur": 9000.0},
        {"ph": "X", "pid": 1, "tid": 1, "ts": 10.0, "name": "Executor::Execute", "dur": 400.0},
        {"ph": "X", "pid": 1, "tid": 1, "ts": 20.0, "name": "fusion.1", "dur": 300.0},
        {"ph": "X", "pid": 1, "tid": 1, "ts": 500.0, "name": "fusion.1", "dur": 100.0},
        {"ph": "X", "pid": 1, "tid": 2, "ts": 0.0, "name": "copy.2", "dur": 50.0},
    ]
    device = [
        {"ph": "X", "pid": 2, "tid": 7, "ts": 0.0, "name": "potrf_kernel", "dur": 500.0},
        {"ph": "X", "pid": 2, "tid": 7, "ts": 600.0, "name": "loop_fusion", "dur": 250.0},
        {"ph": "X", "pid": 2, "tid": 8, "ts": 100.0, "name": "potrf_kernel", "dur": 250.0},
        {"ph": "i", "pid": 2, "tid": 7, "ts": 0.0, "name": "marker"},
    ]
    return {"traceEvents": meta + host + (device if with_device else [])}


def test_top_ops_sums_device_kernels_by_name():
    ops = bench.top_ops(_trace(with_device=True))
    assert [(o["name"], o["count"]) for o in ops] == [("potrf_kernel", 2), ("loop_fusion", 1)]
    assert ops[0]["ms"] == 0.75 and ops[0]["share"] == 0.75 and ops[1]["share"] == 0.25


def test_top_ops_without_a_device_counts_leaf_host_ops_but_not_wrappers_or_python():
    ops = bench.top_ops(_trace(with_device=False), n=5)
    assert [(o["name"], o["count"]) for o in ops] == [("fusion.1", 2), ("copy.2", 1)]
    assert ops[0]["ms"] == pytest.approx(0.4) and ops[0]["share"] == pytest.approx(400 / 450)


def test_profile_into_a_used_folder_is_refused(tmp_path):
    (tmp_path / "old.txt").write_text("keep")
    proc = mjcomm_cli("bench", "--profile", tmp_path, check=False)
    assert proc.returncode != 0
    assert "already holds files" in proc.stderr and "Traceback" not in proc.stderr
    assert (tmp_path / "old.txt").read_text() == "keep"


def test_program_bytes_counts_arguments_and_outputs():
    import jax
    import jax.numpy as jnp

    from mjcomm.cli.perf import _bytes_text, program_bytes

    compiled = jax.jit(lambda x: (x * 2.0).sum(0)).lower(jnp.ones((1000, 3))).compile()
    b = program_bytes(compiled)
    assert b["argument"] == 1000 * 3 * 4 and b["output"] == 3 * 4  # float32
    assert b["temp"] >= 0 and b["alias"] == 0
    assert "GiB intermediates" in _bytes_text(b)
    assert _bytes_text(None) == "not reported by this backend"


def test_out_file_that_exists_is_refused(tmp_path):
    out = tmp_path / "bench.json"
    out.write_text('{"earlier": 1}')
    proc = mjcomm_cli("bench", "--out", out, check=False)
    assert proc.returncode != 0
    assert "already exists" in proc.stderr and "Traceback" not in proc.stderr
    assert out.read_text() == '{"earlier": 1}'


def test_training_is_timed_against_both_references():
    """One bench measurement end to end (on the test arm): mjcomm's training step, the forward
    rollouts, stock mjx.step's and the plain reference training step, and their ratios."""
    from mjcomm.core import config as C

    arm = C.load_config(TINY).arm
    r = bench.measure(1, 2, 1, 1, iterations=1, sequential=False, arm_name=arm)
    for key in ("train_iteration_s", "forward_steps_per_s", "stock_forward_steps_per_s"):
        assert r[key] > 0, key
    assert r["reference_iteration_s"] > 0
    assert r["train_over_reference"] == pytest.approx(
        r["reference_iteration_s"] / r["train_iteration_s"]
    )
    assert re.search(r"train / plain reference +[0-9.]+x", bench.format_table(r))


def test_forward_only_times_the_rollouts_against_stock_mjx():
    """The forward-only measurement's figures and table (on the test arm: the plumbing is
    under test here, not the physics)."""
    from mjcomm.core import config as C

    arm = C.load_config(TINY).arm
    r = bench.measure(
        1, 2, 1, 1, iterations=1, sequential=False, linalg="unrolled", train=False, arm_name=arm
    )
    assert "train_iteration_s" not in r and "compile_s" not in r
    assert r["forward_steps_per_s"] > 0 and r["stock_forward_steps_per_s"] > 0
    ratio = r["stock_forward_steps_per_s"] / r["forward_steps_per_s"]
    assert r["forward_over_stock_forward"] == pytest.approx(1 / ratio)
    table = bench.format_table(r)
    assert "forward / stock forward" in table and "train iteration" not in table
    assert "reference iteration" not in table


def test_plain_reference_loss_is_mjcomms_loss():
    """The plain reference (stock mjx.step on a whole mjx.Data) computes pair_loss's value and
    gradient: the same game at the same key, through an independent rollout (on the test arm:
    the loss does not depend on the body, and arm4's plain gradient compiles for minutes)."""
    import jax
    import numpy as np

    from mjcomm.core import config as C
    from mjcomm.game import loss as GL
    from mjcomm.game import rules as G
    from mjcomm.physics.arm import load_arm

    arm = load_arm(C.load_config(TINY).arm)
    cfg = C.from_dict(dict(n_intents=3, batch_size=4, horizon=2, substeps=2, hidden_size=8))
    game = G.make_game(arm, cfg)
    params = G.init_pair(game, jax.random.PRNGKey(3))
    key = jax.random.PRNGKey(7)

    def theirs(p):
        return GL.pair_loss(game, p, game.condition(), key)[0]

    ours, g_ours = check_jit(jax.value_and_grad(lambda p: bench.plain_pair_loss(game, p, key)))(
        params
    )
    value, g_value = check_jit(jax.value_and_grad(theirs))(params)
    assert np.isfinite(float(ours)) and float(ours) == pytest.approx(float(value), rel=1e-5)
    leaves = zip(jax.tree_util.tree_leaves(g_ours), jax.tree_util.tree_leaves(g_value), strict=True)
    for a, b in leaves:
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-3, atol=1e-5)


def test_table_prints_every_ratio_from_one_run():
    r = {
        "device": "cpu",
        "backend": "cpu",
        "pairs": 2,
        "batch": 4,
        "horizon": 5,
        "substeps": 6,
        "physics_steps_per_iteration": 240,
        "compile_s": 10.0,
        "forward_compile_s": 2.0,
        "train_iteration_s": 0.5,
        "train_steps_per_s": 480.0,
        "forward_steps_per_s": 2400.0,
        "stock_forward_steps_per_s": 1200.0,
        "train_over_forward": 0.2,
        "train_over_stock_forward": 0.4,
        "forward_over_stock_forward": 2.0,
        "reference_compile_s": 12.0,
        "reference_iteration_s": 1.5,
        "train_over_reference": 3.0,
    }
    table = bench.format_table(r)
    for pattern in (
        r"train / forward +0\.200",
        r"train / stock forward +0\.400",
        r"forward / stock forward +2\.00x",
        r"train / plain reference +3\.00x",
        r"reference iteration +1500\.0 ms",
    ):
        assert re.search(pattern, table), (pattern, table)


def test_step_table_gives_the_first_variants_speed_up_over_each_other():
    r = {
        "arm": "arm4",
        "examples": 8,
        "device": "cpu",
        "backend": "cpu",
        "iterations": 3,
        "results": {
            "fused_batch_last": {
                "forward_ms": 2.0,
                "forward_and_grad_ms": 4.0,
                "forward_compile_s": 1.0,
                "grad_compile_s": 2.0,
            },
            "xla": {
                "forward_ms": 3.0,
                "forward_and_grad_ms": 10.0,
                "forward_compile_s": 1.0,
                "grad_compile_s": 2.0,
            },
        },
    }
    text = bench.format_step(r)
    assert "speed-up of fused_batch_last over xla: forward 1.50x, forward + gradient 2.50x" in text


def test_step_with_an_unknown_linalg_is_refused(tmp_path):
    out = tmp_path / "step.json"
    proc = mjcomm_cli("bench", "--step", "fused,lapack", "--out", out, check=False)
    assert proc.returncode != 0 and not out.exists()
    assert "'lapack' is not one of" in proc.stderr and "Traceback" not in proc.stderr


def test_scaling_out_file_records_the_command_and_provenance(tmp_path, monkeypatch):
    """``bench --scaling --out F`` writes what every other bench JSON holds: the command and the
    provenance (the scaling figures themselves are stubbed: this checks the record only)."""
    import json

    from mjcomm import cli

    figures = {"device": "cpu", "backend": "cpu", "device_count": 1, "batch": 8, "rows": []}
    monkeypatch.setattr(bench, "scaling", lambda *a, **k: dict(figures))
    monkeypatch.setattr(bench, "format_scaling", lambda r: "table")
    out = tmp_path / "scaling.json"
    argv = ["bench", "--scaling", "--pairs", "1", "--batch", "8", "--out", str(out)]
    args = cli.build_parser().parse_args(argv)
    args.argv = argv
    bench.main(args)
    written = json.loads(out.read_text())
    assert written["command"] == "mjcomm " + " ".join(argv)
    assert {"commit", "versions"} <= set(written["provenance"]), written["provenance"]
    assert written["rows"] == []
