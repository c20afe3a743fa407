"""eval/profile_suite.py: its capturing hook in a new process, and its sums on a hand-built log."""

import importlib.util
import json
import os
import subprocess
import sys

from .conftest import REPO

spec = importlib.util.spec_from_file_location("profile_suite", REPO / "eval" / "profile_suite.py")
profile_suite = importlib.util.module_from_spec(spec)
spec.loader.exec_module(profile_suite)


def test_the_hook_logs_a_new_processs_compiles_and_prints_nothing(tmp_path):
    site, log = tmp_path / "site", tmp_path / "log"
    site.mkdir()
    log.mkdir()
    (site / "sitecustomize.py").write_text(profile_suite.HOOK)
    env = dict(os.environ, MJCOMM_PROFILE_LOG=str(log), PYTHONPATH=str(site))
    env["PYTEST_CURRENT_TEST"] = "tests/test_x.py::test_y (call)"
    code = "import jax, jax.numpy as jnp; print(jax.jit(lambda x: x * 2)(jnp.ones(3)).sum())"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "6.0" and proc.stderr == ""
    events = profile_suite.read_events(log)
    lam = [e for e in events if e["kind"] == "compile" and e["program"] == "jit(<lambda>)"]
    assert len(lam) == 1 and lam[0]["test"] == "tests/test_x.py::test_y"
    assert any(e["kind"] == "trace" and e["program"] == "<lambda>" for e in events)


def test_the_sums_by_file_and_program_of_a_hand_built_log(tmp_path):
    rows = [
        ("tests/test_a.py::t1", "Finished XLA compilation of jit(step) in 10.5 sec"),
        ("tests/test_a.py::t2", "Finished XLA compilation of jit(step) in 4.5 sec"),
        ("tests/test_a.py::t2", "Finished tracing step for jit in 2.0 sec"),
        ("tests/test_b.py::t", "Finished XLA compilation of jit(_normal) in 0.25 sec"),
        ("tests/test_b.py::t", "Finished jaxpr to MLIR module conversion jit(f) in 1.0 sec"),
        ("tests/test_b.py::t", "Persistent compilation cache hit for 'jit_step' with key 'k'"),
    ]
    (tmp_path / "7.jsonl").write_text(
        "".join(json.dumps({"t": 0.0, "test": t, "msg": m}) + "\n" for t, m in rows)
    )
    events = profile_suite.read_events(tmp_path)
    kinds = ["compile", "compile", "trace", "compile", "trace", "hit"]
    assert [e["kind"] for e in events] == kinds
    lines = profile_suite.summarise(events)
    assert lines[0].startswith("XLA compiles: 3, 15 s summed over processes; tracing and")
    assert "tracing and lowering: 3 s;" in lines[0]
    assert "compiles under 1 s: 1, 0 s; compilation-cache hits: 1; processes: 1." in lines[0]
    assert "| tests/test_a.py | 15.0 | 2.0 |" in lines
    assert "| tests/test_b.py | 0.2 | 1.0 |" in lines  # 0.25 s rounds to 0.2
    assert "| jit(step) | 2 | 15.0 |" in lines


def test_the_recorded_command_names_no_folder_outside_the_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    elsewhere = tmp_path.parent / "elsewhere"
    shown = profile_suite._shown(["--cold", "--out", str(elsewhere)], elsewhere)
    assert shown == "--cold --out DIR"
    inside = tmp_path / "runs" / "p"
    assert profile_suite._shown(["--out", str(inside)], inside) == "--out runs/p"
