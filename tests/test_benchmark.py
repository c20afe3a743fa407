"""The benchmark: methods plug in from outside, pools reload bit-identically in a new process
and refuse corruption, a sender that ignores its intent scores at the majority baseline, the
causal check holds, and results.json validates against its schema."""

import hashlib
import json
import os
import re
import signal
import subprocess
import sys

import jax
import jax.numpy as jnp
import jsonschema
import numpy as np
import pytest

from mjcomm import methods as M
from mjcomm.evaluation import stats as S
from mjcomm.game import agents
from mjcomm.methods import baselines as BL
from mjcomm.methods.baselines import RandomSender, ScriptedSender
from mjcomm.zs import benchmark as B
from mjcomm.zs import pool as PL
from mjcomm.zs import results as R
from mjcomm.zs import scoring as SC

from . import small_suite
from .conftest import REPO, mjcomm_cli


@pytest.fixture(scope="module")
def task():
    """The one task of `small_suite` (``zs-test``, on the one-link test arm), registered while
    this module's tests run."""
    with small_suite.registered() as suite:
        yield B.suite_tasks(suite, 0.001, population_size=3)[0]


def cli_on_test_suite(*args, check=True):
    """``mjcomm ARGS`` in a new process with ``zs-test`` registered."""
    return mjcomm_cli(*args, check=check, python=small_suite.PYTHON, cwd=REPO)


@pytest.fixture(scope="module")
def pool_dir(tmp_path_factory, task):
    """A pool of the test task: a scripted sender (2 copies) and 2 intent-blind senders."""
    out = tmp_path_factory.mktemp("pool")
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    groups = {
        task.name: [
            ("scripted", [{"method": "scripted"}] * 2, ScriptedSender().train(task, keys)),
            ("blind", [{"method": "random"}] * 2, RandomSender().train(task, keys)),
        ]
    }
    PL.save_pool(out, "zs-test", [task], groups, built={"command": "test"})
    return out


PROBE = """
import sys, numpy as np, jax, jax.numpy as jnp
import mjcomm
from mjcomm.zs import benchmark as B
from mjcomm.zs import pool as PL
from tests import small_suite
small_suite.register()
task = B.suite_tasks("zs-test", 0.001, population_size=3)[0]
pool = PL.load_pool(sys.argv[1], [task])
obs = jax.random.normal(jax.random.PRNGKey(1), (7, task.sender_observation_size))
view = jax.random.normal(jax.random.PRNGKey(2), (7, task.view_size))
out = {}
for g in pool.tasks[task.name]:
    a = g.agents
    each = lambda f, p, x: jax.vmap(jax.vmap(f, (None, 0)), (0, None))(p, x)
    out[g.name + "_s"] = np.asarray(each(a.sender, a.sender_params, obs))
    out[g.name + "_r"] = np.asarray(each(a.receiver, a.receiver_params, view))
np.savez(sys.argv[2], **out)
"""


def test_pool_reloads_bit_identically_in_a_new_process(pool_dir, task, tmp_path):
    out = tmp_path / "probe.npz"
    subprocess.run([sys.executable, "-c", PROBE, str(pool_dir), str(out)], check=True, cwd=REPO)
    pool = PL.load_pool(pool_dir, [task])
    obs = jax.random.normal(jax.random.PRNGKey(1), (7, task.sender_observation_size))
    view = jax.random.normal(jax.random.PRNGKey(2), (7, task.view_size))
    fresh = {
        "scripted": ScriptedSender().train(task, jax.random.split(jax.random.PRNGKey(0), 2)),
    }
    with np.load(out) as z:
        for g in pool.tasks[task.name]:
            a = g.agents
            s = jax.vmap(jax.vmap(a.sender, (None, 0)), (0, None))(a.sender_params, obs)
            r = jax.vmap(jax.vmap(a.receiver, (None, 0)), (0, None))(a.receiver_params, view)
            np.testing.assert_array_equal(z[g.name + "_s"], s)  # bit-identical across processes
            np.testing.assert_array_equal(z[g.name + "_r"], r)
            if g.name in fresh:  # and the exported functions compute what the originals do
                f = fresh[g.name]
                ref = jax.vmap(jax.vmap(f.sender, (None, 0)), (0, None))(f.sender_params, obs)
                np.testing.assert_allclose(s, ref, rtol=1e-6, atol=1e-6)
    manifest = json.loads((pool_dir / "manifest.json").read_text())
    assert pool.hash == PL.pool_hash(manifest)
    for path in (pool_dir / task.name).glob("*.jaxexp"):  # no paths of the building machine
        assert str(REPO).encode() not in path.read_bytes() and b".py" not in path.read_bytes()
    manifest["built"] = {"command": "elsewhere"}  # how it was built is not its identity
    assert PL.pool_hash(manifest) == pool.hash
    manifest["tasks"][task.name]["groups"][0]["files"]["scripted.params.npz"] = "0" * 64
    assert PL.pool_hash(manifest) != pool.hash


def test_corrupted_or_foreign_pool_is_refused(pool_dir, task, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(pool_dir, bad)
    npz = bad / task.name / "scripted.params.npz"
    data = bytearray(npz.read_bytes())
    data[-20] ^= 0xFF
    npz.write_bytes(bytes(data))
    with pytest.raises(PL.PoolError, match="SHA-256"):
        PL.load_pool(bad, [task])
    proc = cli_on_test_suite(
        "benchmark", "--method", "random", "--suite", "zs-test", "--pool", bad,
        "--out", tmp_path / "o", check=False,
    )  # fmt: skip
    assert proc.returncode == 2 and "SHA-256" in proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    other = B.suite_tasks("zs-v1", 0.001)[1]  # n5: not in the smoke pool
    with pytest.raises(PL.PoolError, match="no task 'n5'"):
        PL.load_pool(pool_dir, [other])
    with pytest.raises(PL.PoolError, match="no manifest.json"):
        PL.load_pool(tmp_path, [task])


BAD_METHOD = """
import jax, jax.numpy as jnp
from mjcomm.methods import Agents

class WrongShapes:
    name = "wrong"
    def train(self, task, keys):
        p = {"w": jnp.zeros((keys.shape[0], 3))}
        return Agents(p, p, lambda p, obs: jnp.zeros(7), lambda p, v: jnp.zeros(task.n_intents))
"""


def test_methods_are_found_by_name_module_or_file_and_bad_ones_refused(tmp_path, pool_dir):
    assert M.load("paper").name == "paper"
    assert isinstance(M.load("mjcomm.methods.baselines:ScriptedSender"), ScriptedSender)
    assert M.load(f"{REPO}/docs/examples/my_method.py:Codebook").name == "codebook"
    builtin = {"paper", "paper_nocurr", "frequency", "mirror", "mirror_sorted", "reinforce"}
    builtin |= {"random", "scripted"}
    assert builtin <= set(M.registered())  # without a load first
    task = B.suite_tasks("zs-v2", 0.001, population_size=2)[0]
    mirror = M.load("mirror").config(task, 2)  # frequency + other-play, the task's rules kept
    assert (mirror.other_play, mirror.intent_curriculum) == ("mirror", "frequency")
    assert mirror.energy_weight == task.config.energy_weight
    # mirror + energy-sorted messages; at this budget log_every is 4, so the sort every 48
    # iterations (the multiple of 4 nearest the default 50) where 50 itself would be refused
    ranked = M.load("mirror_sorted").config(task, 2)
    assert (ranked.other_play, ranked.intent_assignment) == ("mirror", "energy_sorted")
    assert (ranked.log_every, ranked.assignment_every) == (4, 48)
    # the sort's own rollouts (32 episodes per intent per step) come out of the budget: zs-v2's
    # n10 at scale 0.002 (batch 46, 5120 episodes) trained 100 iterations with 2 sorts, which
    # the budget counted as 4600 + 2 x 320 = 5240 and refused; 95 with 1 sort spend 4690
    n2, _, n10 = B.suite_tasks("zs-v2", 0.002, population_size=3)
    assert (M.load("mirror_sorted").config(n2, 3).iterations, n10.episodes) == (100, 5120)
    ranked = M.load("mirror_sorted").config(n10, 3)
    assert (ranked.batch_size, ranked.iterations, ranked.assignment_every) == (46, 95, 50)
    assert M.load("mirror").config(n10, 3).iterations == 100  # no sort, the budget unchanged
    with pytest.raises(M.MethodError, match="unknown method 'nope'"):
        M.load("nope")
    with pytest.raises(M.MethodError, match="has no attribute 'Missing'"):
        M.load(f"{REPO}/docs/examples/my_method.py:Missing")
    with pytest.raises(M.MethodError, match="no file"):
        M.load("no/such/file.py:X")
    bad = tmp_path / "bad_method.py"
    bad.write_text(BAD_METHOD)
    for spec, needle in (
        ("nope", "unknown method 'nope'"),
        (f"{REPO}/docs/examples/my_method.py:Missing", "has no attribute 'Missing'"),
        (f"{bad}:WrongShapes", "to (7,), expected"),
    ):
        proc = cli_on_test_suite(
            "benchmark", "--method", spec, "--suite", "zs-test", "--pool", pool_dir,
            "--out", tmp_path / "o", check=False,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        errors = [line for line in proc.stderr.splitlines() if line.startswith("mjcomm: error")]
        assert len(errors) == 1 and needle in errors[0], proc.stderr
        assert "Traceback" not in proc.stderr


def test_baseline_pairs_are_independent_and_each_comes_from_its_own_key():
    """Pair i's parameters and training data derive from keys[i] alone: two keys give two
    different pairs, and pair 1 trained beside pair 0 equals pair 1 trained alone (on the
    one-link test arm: the keys' plumbing does not depend on the arm)."""
    from mjcomm.core import config as C

    from .conftest import ARM1

    rules = {"arm": str(ARM1), "horizon": 3, "substeps": 4, "n_intents": 3}
    task = M.Task("n3", C.from_dict({**rules, "distribution": "zipf"}), 2560, 2)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    for method in (ScriptedSender(),):  # `random` fits its receivers the same way
        both = method.train(task, keys)
        alone = method.train(task, keys[1:])
        r_both = jax.tree_util.tree_leaves(both.receiver_params)
        r_alone = jax.tree_util.tree_leaves(alone.receiver_params)
        for a, b in zip(r_both, r_alone, strict=True):
            # equal up to float32 rounding, which the batch shape changes and Adam carries
            # (~1e-5); other data or another init differ by ~0.1
            np.testing.assert_allclose(np.asarray(a[1]), np.asarray(b[0]), rtol=1e-3, atol=1e-4)
        assert not np.allclose(np.asarray(r_both[0][0]), np.asarray(r_both[0][1]))
        s_both = jax.tree_util.tree_leaves(both.sender_params)
        s_alone = jax.tree_util.tree_leaves(alone.sender_params)
        for a, b in zip(s_both, s_alone, strict=True):
            np.testing.assert_allclose(np.asarray(a[1]), np.asarray(b[0]), rtol=1e-6)


def test_the_permuted_control_holds_the_scripted_gestures_in_each_pairs_own_order():
    """`scripted_permuted`'s pair i holds `scripted`'s rows (gestures) in a permutation of its
    own, from keys[i] alone: every row appears once, two keys give two orders, and a pair's
    table is the same alone or in a population; `scripted` gives every pair one table."""
    from mjcomm.methods.baselines import PermutedScriptedSender

    task5 = B.suite_tasks("zs-v2", 0.001, population_size=3)[1]  # N = 5
    keys = jax.random.split(jax.random.PRNGKey(5), 8)
    shared = np.asarray(ScriptedSender().tables(task5, keys))
    permuted = np.asarray(PermutedScriptedSender().tables(task5, keys))
    assert permuted.shape == shared.shape == (8, 5, task5.config.horizon, task5.action_size)
    assert all(np.array_equal(shared[0], s) for s in shared)
    rows = shared[0].reshape(5, -1)
    orders = []
    for table in permuted:
        match = (table.reshape(5, 1, -1) == rows[None]).all(-1)  # (intent, scripted row)
        assert (match.sum(0) == 1).all() and (match.sum(1) == 1).all()  # a permutation
        orders.append(tuple(match.argmax(1)))
    assert len(set(orders)) > 1 and any(o != tuple(range(5)) for o in orders)
    alone = np.asarray(PermutedScriptedSender().tables(task5, keys[3:4]))
    np.testing.assert_array_equal(alone[0], permuted[3])
    assert "scripted_permuted" in M.registered()


def test_results_flag_the_pool_members_made_by_the_benchmarked_method():
    """results.json counts, per task, the pool's members whose recorded method is the method's
    own: as the benchmark runs it, or with settings or training rules of their own."""
    members = [
        {"method": "frequency", "seed": 0, "trained_under": {}},
        {"method": "frequency", "method_settings": {"hidden_size": 64}, "trained_under": {}},
        {"method": "frequency", "trained_under": {"energy_weight": 0.05}},
        {"method": "paper", "trained_under": {}},
    ]
    pool = PL.Pool(None, "0" * 64, "zs-v2", {"n2": [PL.PoolGroup("mlp", members, None)], "n5": []})
    kin = B.pool_members_of(pool, "frequency")
    assert kin == {"n2": {"as_run": 1, "variant": 2}, "n5": {"as_run": 0, "variant": 0}}
    assert B.pool_members_of(pool, "Codebook")["n2"] == {"as_run": 0, "variant": 0}
    header = {"pool": {"of_this_method": kin}}
    assert R.pool_kin(header) == "n2 1/2, n5 0/0"
    assert R.pool_kin({"pool": {"of_this_method": {"n2": {"as_run": 0, "variant": 0}}}}) == ""


def test_normalised_scores_leave_out_senders_without_headroom():
    best = np.array([0.9, 0.68, 0.5])  # majority 0.667: only the first sender has headroom
    score = SC.normalised(np.array([0.8, 0.7, 0.6]), best, 0.667)
    assert score[0] == pytest.approx((0.8 - 0.667) / (0.9 - 0.667))
    assert np.isnan(score[1]) and np.isnan(score[2])
    assert SC._nanmean(score) == pytest.approx(score[0])
    assert np.isnan(SC._nanmean(score[1:]))


def test_iqm_and_bootstrap_closed_forms():
    assert S.iqm([1, 2, 3, 4, 100, -50, 5, 6]) == pytest.approx(3.5)  # middle four of eight
    assert S.iqm([2.0, 4.0, 9.0]) == pytest.approx(5.0)  # n < 4: nothing cut
    lo, hi = S.bootstrap_ci([0.5] * 5)
    assert lo == hi == 0.5
    lo, hi = S.bootstrap_ci(np.arange(20.0))
    assert lo < 9.5 < hi


def test_external_method_through_the_cli_scores_honestly_and_validates(tmp_path, pool_dir):
    """The docs' example method, from its file, through `mjcomm benchmark`: the three outputs,
    a valid results.json, the causal check, and the pool's intent-blind senders at the
    majority baseline (their receivers can learn only the prior)."""
    out = tmp_path / "bench"
    proc = cli_on_test_suite(
        "benchmark", "--method", REPO / "docs/examples/my_method.py:Codebook",
        "--suite", "zs-test", "--scale", "0.001", "--seeds", "2", "--pool", pool_dir,
        "--out", out,
    )  # fmt: skip
    assert (
        "n2: SP" in proc.stdout
        and "IQM over 2 seeds [BCa bootstrap over seeds, 95%]" in proc.stdout
    )
    results = json.loads((out / "results.json").read_text())
    jsonschema.validate(results, R.schema())
    assert results["pool"]["hash"] == PL.load_pool(pool_dir).hash
    t = results["tasks"]["n2"]
    m, maj = t["metrics"], t["majority"]
    assert len(m["sp"]["per_seed"]) == 2 and len(m["cp"]["sem_per_seed"]) == 2
    assert m["sp"]["iqm"] > maj + 0.2  # each pair reads its own codebook
    assert m["causal_shuffled_sp"]["iqm"] < maj + 0.05  # shuffled messages: the prior alone
    assert abs(t["pool_sp"]["blind"] - maj) < 0.03  # a sender blind to its intent: majority
    # the scripted member is read: its gestures of 3 policy steps on the test arm, by the
    # scoring's receivers at this scale (about 0.82 here, against the blind members' 0.667)
    assert t["pool_sp"]["scripted"] > maj + 0.1
    # the rules counted the Codebook's receiver episodes: within the budget, and all of it
    spent = results["episodes"]["n2"]
    assert spent["pairs"] == 2 * 3 and 0 < spent["used"] <= spent["pairs"] * spent["budget"]
    assert "sender episodes per pair used" in proc.stderr + proc.stdout
    assert "Sender episodes per pair:" in (out / "results.md").read_text()
    assert "| SP |" in (out / "results.md").read_text()
    assert "<table>" in (out / "index.html").read_text()
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(dict(results, schema_version=2), R.schema())
    again = mjcomm_cli("benchmark", "--method", "random", "--out", out, check=False)
    assert again.returncode == 2 and "not empty" in again.stderr and "--resume" in again.stderr
    assert results["complete"] and results["tasks"]["n2"]["metrics"]["sp"]["n"] == 2
    # --resume goes on from the results: every task is scored already, nothing is retrained
    method = REPO / "docs/examples/my_method.py:Codebook"
    common = ("benchmark", "--method", method, "--suite", "zs-test", "--scale", "0.001",
              "--pool", pool_dir, "--out", out)  # fmt: skip
    resumed = cli_on_test_suite(*common, "--seeds", "2", "--resume")
    assert "n2: scored already (--resume)" in resumed.stderr + resumed.stdout
    after = json.loads((out / "results.json").read_text())
    assert after["tasks"] == results["tasks"] and len(after["resumed"]) == 1
    other = cli_on_test_suite(*common, "--seeds", "3", "--resume", check=False)
    assert other.returncode == 2 and "another seeds" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1
    assert json.loads((out / "results.json").read_text()) == after  # nothing lost


def test_gradient_methods_spend_the_budget_the_papers_way(task):
    from mjcomm.methods.gradient import PAPER_EPISODES, GradientMethod, budget_shape

    assert budget_shape(PAPER_EPISODES) == (1024, 2500)
    assert budget_shape(PAPER_EPISODES // 100) == (102, 250)  # both by sqrt(1/100)
    for scale in (1.0, 0.1, 0.001):
        t = B.suite_tasks("zs-v1", scale)[1]
        c = GradientMethod("paper").config(t, 3)
        assert (c.iterations + c.curriculum_iterations) * c.batch_size <= t.episodes
        assert c.curriculum_iterations * 4 == c.iterations  # the paper's 500 of 2500
        assert M.rules_of(c) == M.rules_of(t.config)  # the rules pass through untouched
    with pytest.raises(M.MethodError, match="rules"):
        GradientMethod("x", overrides={"energy_weight": 0.0}).config(task, 3)
    with pytest.raises(B.BenchmarkError, match="--scale 2"):
        B.suite_tasks("zs-v1", 2)
    with pytest.raises(B.BenchmarkError, match="unknown suite"):
        B.suite_tasks("zs-v9")


def test_exporting_drops_source_locations_for_its_own_thread_alone(monkeypatch):
    """A pool artifact is exported with no Python source locations, and the setting that drops
    them holds on the exporting thread only: a compile running meanwhile on another thread
    sees JAX's own value (a global flip would change its locations and cache key)."""
    import threading

    seen = {}
    real = PL.export.export

    def watched(*args, **kwargs):
        def probe():
            seen["other"] = jax.config.jax_traceback_in_locations_limit

        t = threading.Thread(target=probe)
        t.start()
        t.join()
        seen["own"] = jax.config.jax_traceback_in_locations_limit
        return real(*args, **kwargs)

    monkeypatch.setattr(PL.export, "export", watched)
    default = jax.config.jax_traceback_in_locations_limit
    blob = PL._export(lambda p, x: jnp.tanh(x @ p["w"]), {"w": jnp.ones((3, 2))}, 3)
    assert seen == {"own": 0, "other": default} and default != 0
    assert b"test_benchmark" not in blob


def test_the_bundled_zs_v2_pool_has_learnt_under_the_suites_rules():
    """zs-v2's tasks price the energy in the unit of a visible message; its bundled pool loads
    for them (rules checked member by member), and every learned member's recorded self-play
    beats the majority by at least 0.2 at every N (a pool that has learnt), none of them a
    built-in method as the benchmark runs it (each has its own settings)."""
    tasks = B.suite_tasks("zs-v2", 0.001)
    assert [t.name for t in tasks] == ["n2", "n5", "n10"]
    for t in tasks:
        assert t.config.energy_unit == "visible" and t.config.energy_weight == 0.1
        assert t.config.receiver_input == "trajectory"
    pool = PL.load_pool(B.DEFAULT_POOL / "zs-v2", tasks)
    manifest = json.loads((B.DEFAULT_POOL / "zs-v2" / "manifest.json").read_text())
    for t in tasks:
        groups = {g["name"]: g for g in manifest["tasks"][t.name]["groups"]}
        learned = groups["mlp"]["members"]
        assert len(learned) == 7
        for member in learned:
            assert member["sp"] >= t.majority + 0.2, (t.name, member)
            assert member["method_settings"] == {"hidden_size": 64, "learning_rate": 0.003}
        assert sum(g.agents.size for g in pool.tasks[t.name]) == 8
    assert B.suite_hash("zs-v2") != B.suite_hash("zs-v1")


def _fake_results(name: str, sp: list, seed: int = 0, suite_hash: str = "0" * 16) -> dict:
    """A minimal results.json whose every figure is ``sp`` per seed."""
    fig = {"per_seed": sp, "iqm": S.iqm(sp), "ci95": [0.0, 1.0]}
    metrics = {k: dict(fig) for k in R.METRICS}
    for k in R.NORMALISED:
        metrics[k]["normalised"] = dict(fig)
    task = {"population_size": 3, "majority": 0.667, "metrics": metrics}
    return {
        "schema_version": R.SCHEMA_VERSION,
        "suite": "zs-v2",
        "suite_hash": suite_hash,
        "seed": seed,
        "seeds": len(sp),
        "method": {"name": name, "spec": name},
        "pool": {"hash": "f" * 64},
        "tasks": {"n2": task},
    }


def test_benchmark_compare_gives_paired_differences_and_refuses_other_suites(tmp_path, capsys):
    """`mjcomm benchmark compare A B`: per task and figure the paired difference of the IQMs
    with its interval and P(B > A), from hand-built per-seed figures; results of another
    suite, or a missing file, are refused with one line."""
    a = _fake_results("a", [0.0, 0.1, 0.2, 0.3, 0.4])
    b = _fake_results("b", [0.05, 0.15, 0.25, 0.35, 0.45])
    for name, r in (("a", a), ("b", b)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(r))
    comparison = R.compare_results(a, b)
    sp = comparison["tasks"]["n2"]["figures"]["sp"]
    assert comparison["tasks"]["n2"]["paired"]
    assert sp["difference"] == pytest.approx(0.05)
    assert sp["ci95"] == pytest.approx([0.05, 0.05])
    assert sp["probability_of_improvement"] == pytest.approx(15 / 25)  # B_i > A_j iff j <= i
    assert not R.compare_results(
        a, _fake_results("b", b["tasks"]["n2"]["metrics"]["sp"]["per_seed"], seed=1)
    )["tasks"]["n2"]["paired"]
    proc = mjcomm_cli(
        "benchmark",
        "compare",
        tmp_path / "a",
        tmp_path / "b" / "results.json",
        "--out",
        tmp_path / "cmp.json",
    )
    assert "b (B) against a (A) on zs-v2" in proc.stdout and "paired by seed" in proc.stdout
    assert "| SP | 0.200 | 0.250 | 0.050 [0.050, 0.050] | 0.600 | 5 |" in proc.stdout
    saved = json.loads((tmp_path / "cmp.json").read_text())
    assert saved["tasks"]["n2"]["figures"]["cp"]["difference"] == pytest.approx(0.05)
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "results.json").write_text(
        json.dumps(_fake_results("c", [0.1] * 5, suite_hash="1" * 16))
    )
    from mjcomm import cli

    capsys.readouterr()
    for args, needle in (
        ((tmp_path / "a", tmp_path / "c"), "different suites"),
        ((tmp_path / "a", tmp_path / "missing"), "does not exist"),
    ):  # in this process: an exception other than the one-line exit would fail the test
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["benchmark", "compare", *map(str, args)])
        err = capsys.readouterr().err.strip().splitlines()
        assert exit_info.value.code == 2 and len(err) == 1 and needle in err[0], err


def test_a_later_rule_key_enters_the_rules_only_away_from_its_default():
    """negative_torque_cost and start_pose came after the suites: at their defaults the rules
    (and so every suite's hash and pool) are as before; set, each is a rule no method may
    override."""
    from mjcomm.core.config import Config
    from mjcomm.methods.gradient import GradientMethod

    assert "negative_torque_cost" not in M.rules_of(Config())
    assert "start_pose" not in M.rules_of(Config())
    assert M.rules_of(Config(negative_torque_cost=4.0))["negative_torque_cost"] == 4.0
    assert M.rules_of(Config(start_pose="raised"))["start_pose"] == "raised"
    assert B.suite_hash("zs-v1") == "9c03ce81ec0596fe"  # as before the keys existed
    assert B.suite_hash("zs-v2") == "1a96401cadd44755"
    task = B.suite_tasks("zs-smoke", 0.01)[0]
    with pytest.raises(M.MethodError, match="negative_torque_cost"):
        GradientMethod(overrides={"negative_torque_cost": 2.0}).config(task, 3)
    with pytest.raises(M.MethodError, match="start_pose"):
        GradientMethod(overrides={"start_pose": "raised"}).config(task, 3)


def test_benchmark_table_gathers_results_into_one_leaderboard_a_browser_reads(tmp_path, capsys):
    """`mjcomm benchmark table`: hand-built results of two methods side by side (IQM of five
    seeds with the interval they record, raw and normalised, in the order given), the
    committed baselines folder alike, a page headless Chromium parses into those tables, and
    results of another suite or a folder without results refused with one line; `compare` of
    two committed results."""
    from mjcomm import cli

    from .conftest import headless

    runs = tmp_path / "runs"
    for name, sp in (("zeta", [0.0, 0.1, 0.2, 0.3, 0.4]), ("scripted", [0.5, 0.6, 0.7, 0.8, 0.9])):
        (runs / name).mkdir(parents=True)
        (runs / name / "results.json").write_text(json.dumps(_fake_results(name, sp)))
    out = tmp_path / "board"
    cli.main(["benchmark", "table", str(runs / "zeta"), str(runs / "scripted"), "--out", str(out)])
    text = capsys.readouterr().out
    assert text == (out / "table.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith(("| zeta", "| scripted"))]
    assert len(rows) == 2 * 3  # the overview, the task raw and normalised
    assert rows[0].startswith("| zeta | ? | 5 |") and rows[1].startswith("| scripted")  # as given
    iqm_zeta = "0.200 [0.000, 1.000]"  # the middle three of five; the recorded interval
    assert rows[2] == "| zeta | " + " | ".join([iqm_zeta] * 8) + " |"
    assert rows[4] == "| zeta | " + " | ".join([iqm_zeta] * 6) + " |"  # normalised: 6 figures
    assert "## n2: N = ?, majority 0.667, normalised" in text
    assert "Controls: `scripted`: one code shared by construction" in text  # a built-in control
    cli.main(["benchmark", "table", str(runs)])  # a folder of folders: sorted by name
    by_folder = capsys.readouterr().out
    assert by_folder.index("| scripted |") < by_folder.index("| zeta |")
    cli.main(["benchmark", "table", str(REPO / "eval/results/benchmark/cpu")])
    committed = capsys.readouterr().out
    assert committed.startswith("# Leaderboard: zs-v1") and committed.count("| paper |") == 7
    cpu = REPO / "eval/results/benchmark/cpu"
    cli.main(["benchmark", "compare", str(cpu / "paper"), str(cpu / "frequency")])
    assert "frequency (B) against paper (A) on zs-v1" in capsys.readouterr().out
    # the page, as the browser parses it: the overview, then each task raw and normalised
    page = (out / "table.html").resolve().as_uri()
    dom = headless(tmp_path / "profile", "--dump-dom", page).stdout
    tables = re.findall(r"<table>(.*?)</table>", dom, re.S)
    assert [t.count("<tr>") for t in tables] == [3, 3, 3], dom[-2000:]
    assert tables[1].count("<th>") == 9 and tables[2].count("<th>") == 7
    assert "<td>0.200 [0.000, 1.000]</td>" in tables[1]
    other = runs / "other"
    other.mkdir()
    (other / "results.json").write_text(
        json.dumps(_fake_results("other", [0.1] * 5, suite_hash="1" * 16))
    )
    (tmp_path / "empty").mkdir()
    for paths, needle in (
        ([runs / "zeta", other], "a leaderboard holds results of one suite"),
        ([tmp_path / "empty"], "holds no results.json"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["benchmark", "table", *map(str, paths)])
        err = capsys.readouterr().err.strip().splitlines()
        assert exit_info.value.code == 2 and len(err) == 1 and needle in err[0], err


SIGNAL_DURING_TRAINING = []
"""Signals `SignalsDuringTraining` sends itself, one per `train` call (empty: none)."""


def untrained_agents(task, keys):
    """Intent-blind MLP senders and fresh receivers, each pair from its own key: agents that
    cost no compile to make."""
    arm = task.game.arm
    sizes = [arm.nq + arm.nv + 1, 8, task.action_size]  # as `random`'s senders
    senders = jax.vmap(lambda k: agents.mlp_init(k, sizes))(keys)
    receivers = BL.fresh_receivers(task, keys)
    return M.Agents(senders, receivers, BL.intentless_sender, agents.receiver_logits)


class SignalsDuringTraining:
    """Untrained agents from the pairs' keys, made after sending this process the next signal
    of `SIGNAL_DURING_TRAINING`: a user's Ctrl-C or ``timeout``'s SIGTERM in the middle of a
    task."""

    name = "untrained"

    def train(self, task, keys):
        if SIGNAL_DURING_TRAINING:
            os.kill(os.getpid(), SIGNAL_DURING_TRAINING.pop(0))
        return untrained_agents(task, keys)


def test_a_benchmark_stopped_by_sigterm_mid_task_resumes_to_the_uninterrupted_results(
    tmp_path, monkeypatch, capsys
):
    """SIGTERM in the middle of a task: the task finishes, its results are written, the run
    stops there (exit 143, one line that names --resume) with the next task not begun, and
    `--resume` ends with the results.json of a run never interrupted. Quick: a suite of two
    tasks on the one-link test arm, agents made from their keys without training, and the
    scoring's receivers and draws (tested above through the CLI) replaced by figures drawn from
    a hash of the method's receivers, so that the comparison sees every bit of them."""
    from mjcomm import cli

    def measure(task, groups, n_seeds, sizes, key):
        """`measure`'s arrays, uniform from a seed that hashes the method's receivers."""
        leaves = jax.tree_util.tree_leaves(groups.agents[0].receiver_params)
        digest = hashlib.sha256(b"".join(np.asarray(x).tobytes() for x in leaves)).digest()
        rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
        a, n = groups.total, task.n_intents
        return {
            "receivers": {
                g: rng.uniform(0.3, 1, (k, a))
                for g, k in zip(groups.names, groups.sizes, strict=True)
            },
            "best_response": rng.uniform(0.8, 1, a),
            "best_response_energy": rng.uniform(0.8, 1, a),
            "observer": {
                k: rng.uniform(0.3, 1, (1 + n_seeds, a)) for k in ("trajectory", "energy")
            },
            "shuffled": rng.uniform(0.3, 0.5, groups.sizes[0]),
            "energy": rng.uniform(0, 1, (a, n)),
        }

    monkeypatch.setattr(SC, "fit_receivers", lambda task, groups, n_seeds, sizes, key: n_seeds)
    monkeypatch.setattr(SC, "measure", measure)

    monkeypatch.setitem(B.SUITES, "zs-test", {**small_suite.SPEC, "n_intents": (2, 3)})
    tasks = B.suite_tasks("zs-test", 0.001)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    groups = {t.name: [("untrained", [{"method": "x"}] * 2, untrained_agents(t, keys))]
              for t in tasks}  # fmt: skip
    pool = tmp_path / "pool"
    PL.save_pool(pool, "zs-test", tasks, groups)
    method = "tests.test_benchmark:SignalsDuringTraining"
    common = ["benchmark", "--method", method, "--suite", "zs-test", "--scale", "0.001",
              "--seeds", "2", "--pool", str(pool), "--quiet"]  # fmt: skip
    cli.main([*common, "--out", str(tmp_path / "whole")])
    whole = json.loads((tmp_path / "whole" / "results.json").read_text())
    capsys.readouterr()
    out = tmp_path / "stopped"
    SIGNAL_DURING_TRAINING[:] = [signal.SIGTERM]
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*common, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 128 + signal.SIGTERM, err
    assert "SIGTERM: stopping after this task" in err[0]
    assert len(err) == 2 and "stopped on request after task n2" in err[1] and "--resume" in err[1]
    stopped = json.loads((out / "results.json").read_text())
    assert not stopped["complete"] and list(stopped["tasks"]) == ["n2"]
    assert stopped["tasks"]["n2"] == whole["tasks"]["n2"]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handlers are gone again
    cli.main([*common, "--out", str(out), "--resume"])
    resumed = json.loads((out / "results.json").read_text())
    assert resumed["complete"] and resumed["tasks"] == whole["tasks"]
    assert resumed["episodes"] == whole["episodes"] and len(resumed["resumed"]) == 1
