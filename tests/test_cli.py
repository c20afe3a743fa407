"""The mjcomm command line, as a user runs it (subprocesses)."""

import json

import numpy as np
import pytest

from mjcomm.core import config as C
from mjcomm.training.run import load_population

from .conftest import REPO, TINY
from .conftest import mjcomm_cli as mjcomm


@pytest.fixture(scope="module")
def run_dir(tiny_run):
    return tiny_run


def test_train_writes_a_complete_run(run_dir):
    record = json.loads((run_dir / "config.json").read_text())
    assert record["config"]["iterations"] == 150 and record["config"]["n_intents"] == 3
    assert record["provenance"]["versions"]["mujoco"]
    assert record["provenance"]["commit"]
    lines = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [x["iteration"] for x in lines] == [25, 50, 75, 100, 125, 150]
    assert len(lines[-1]["sp_accuracy"]) == 3 and len(lines[-1]["energy_per_intent"][0]) == 3
    summary = json.loads((run_dir / "summary.json").read_text())
    assert len(summary["sp_accuracy"]) == 3
    assert summary["majority_baseline"] == pytest.approx(6 / 11)
    manifest = json.loads((run_dir / "population.json").read_text())
    assert manifest["arrays"]["sender/layers/0/w"]["shape"][0] == 3


def test_load_population_roundtrip(run_dir):
    game, params = load_population(run_dir)
    assert game.config.population_size == 3
    with np.load(run_dir / "population.npz", allow_pickle=False) as data:
        np.testing.assert_array_equal(
            params.receiver["layers"][2]["b"], data["receiver/layers/2/b"]
        )


def test_refuses_to_overwrite(run_dir):
    before = (run_dir / "metrics.jsonl").read_text()
    proc = mjcomm("train", "--config", TINY, "--out", run_dir, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("mjcomm: error:") and "--force" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert (run_dir / "metrics.jsonl").read_text() == before


def test_help_lists_every_config_key():
    text = mjcomm("train", "--help").stdout
    for name in C.FIELDS:
        assert name in text


def test_bundled_and_paper_configs_validate():
    configs = sorted((REPO / "train" / "configs").glob("*.toml"))
    assert len(configs) >= 13
    for path in configs:
        C.load_config(path)
    quick = C.load_config(C.bundled_config_path("quick"))
    assert quick.n_intents == 5 and quick.distribution == "zipf" and quick.energy_weight > 0


def test_eval_writes_every_documented_key(tiny_evaluated):
    run_dir, printed = tiny_evaluated
    assert "majority baseline" in printed and "external observer" in printed
    ev = json.loads((run_dir / "eval.json").read_text())
    for key in (
        "majority_baseline",
        "sp",
        "sp_mean",
        "cp_mean",
        "cp_std",
        "cp_sem",
        "accuracy_matrix",
        "observer",
        "causal",
        "energy",
        "energy_over_training",
    ):
        assert key in ev
    assert np.asarray(ev["accuracy_matrix"]).shape == (3, 3)
    for kind in ("trajectory", "energy"):
        assert len(ev["observer"][kind]["curve_mean"]) == 20
        assert len(ev["observer"][kind]["final_per_fold"]) == 3  # 3 actors: 3 folds
    assert len(ev["causal"]["receivers_shuffled"]) == 3
    assert np.asarray(ev["energy"]["mean"]).shape == (3, 3)
    again = mjcomm("eval", run_dir, check=False)
    assert again.returncode == 2 and "--force" in again.stderr
    bad = mjcomm("eval", run_dir, "--set", "n_intents=4", "--force", check=False)
    assert bad.returncode == 2 and "only the evaluation keys" in bad.stderr


def test_eval_on_a_directory_that_is_not_a_run(tmp_path):
    proc = mjcomm("eval", tmp_path, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("mjcomm: error:") and "not an mjcomm run" in proc.stderr


def test_evaluation_built_ahead_on_a_thread_equals_mjcomm_eval(tiny_evaluated):
    """`start_evaluation` traces its programs for placeholders on a thread of its own; run on
    the trained parameters afterwards, it gives what ``mjcomm eval`` wrote (another process)."""
    from mjcomm.training import grid as Gr
    from mjcomm.training import run as R

    run_dir, _ = tiny_evaluated
    written = json.loads((run_dir / "eval.json").read_text())
    cfg = R.read_config(run_dir).replace(**written["eval_config"])
    grid = Gr.Grid({"tiny": cfg})
    ahead = Gr.start_evaluation(grid)
    _, params = R.load_population(run_dir)
    evaluation = ahead.result()
    got = evaluation.run(params)[0]
    assert set(evaluation.seconds) == {"compile_wait_s", "run_s"}
    assert got["observer"]["iterations"] == 20 and got["eval_batch_size"] == 128
    np.testing.assert_equal(json.loads(json.dumps(got)), {k: written[k] for k in got})
    with pytest.raises(ValueError, match="already run"):
        evaluation.run(params)


def test_flags_of_discrete_and_bench_come_from_their_dataclasses():
    """`mjcomm discrete` has one flag per DiscreteConfig field, with its default; `mjcomm bench`
    takes its physics flags' defaults and help from Config: neither can drift by hand."""
    import dataclasses

    from mjcomm import cli
    from mjcomm.core import config as C
    from mjcomm.game.discrete import DiscreteConfig

    parser = cli.build_parser()
    args = parser.parse_args(["discrete", "--out", "x", "--anneal-fraction", "0.25"])
    for f in dataclasses.fields(DiscreteConfig):
        expected = 0.25 if f.name == "anneal_fraction" else f.default
        assert getattr(args, f.name) == expected, f.name
    bench = parser.parse_args(["bench"])
    for name in ("horizon", "substeps", "arm", "linalg"):
        assert getattr(bench, name) == C.FIELDS[name].default, name
