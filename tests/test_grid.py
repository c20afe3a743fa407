"""A grid of runs trained as one population equals its runs trained alone (float rounding)."""

import json

import jax
import numpy as np
import pytest

from mjcomm.core import config as C
from mjcomm.game import rules as G
from mjcomm.training import grid as Gr
from mjcomm.training import population as Pop

from .conftest import TINY


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    """The tiny run (N = 3, trajectory) beside a run with N = 4, energy receivers, a torque
    curriculum and another seed: the tiny run is padded to N = 4 in the grid."""
    out = tmp_path_factory.mktemp("grid")
    tiny = C.load_config(TINY)
    other = tiny.replace(
        n_intents=4, receiver_input="energy", curriculum_iterations=25, iterations=100, seed=5
    )
    configs = {"tiny": tiny, "other": other}
    dirs = {n: out / n for n in configs}
    grid = Gr.train_grid(configs, dirs, out / "_grid", progress=False)
    return grid, dirs


def _lines(run_dir):
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_grid_run_equals_the_run_alone(grid_run, tiny_run):
    _, dirs = grid_run
    alone, in_grid = _lines(tiny_run), _lines(dirs["tiny"])
    assert [r["iteration"] for r in in_grid] == [r["iteration"] for r in alone]
    for key in ("loss", "cross_entropy", "energy", "sp_eval"):
        a = np.array([r[key] for r in alone], dtype=float)
        b = np.array([r[key] for r in in_grid], dtype=float)
        np.testing.assert_allclose(b, a, rtol=2e-4, atol=1e-6, err_msg=key)
    with np.load(tiny_run / "population.npz") as a, np.load(dirs["tiny"] / "population.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            assert a[k].shape == b[k].shape, k  # unpadded to the run's own shapes
            np.testing.assert_allclose(b[k], a[k], rtol=2e-3, atol=2e-5, err_msg=k)


def test_each_run_keeps_its_own_schedule_and_shapes(grid_run):
    grid, dirs = grid_run
    lines = _lines(dirs["other"])
    assert [r["iteration"] for r in lines] == [25, 50, 75, 100, 125]
    assert [r["phase"] for r in lines] == ["curriculum"] + ["protocol"] * 4
    assert lines[0]["sp_accuracy"] == [None] * 3 and "accuracy_matrix" not in lines[0]
    assert len(lines[1]["energy_per_intent"][0]) == 4
    assert len(_lines(dirs["tiny"])[0]["energy_per_intent"][0]) == 3
    with np.load(dirs["other"] / "population.npz") as p:
        assert p["receiver/layers/0/w"].shape[1:] == (1, 32)  # an energy receiver reads Phi
        assert p["receiver/layers/2/w"].shape[1:] == (32, 4)


def test_padded_weights_stay_zero(grid_run):
    """The padding meets only zero inputs or masked logits: its weights never move."""
    grid, _ = grid_run
    params = grid.final_params
    rows = slice(0, 3)  # the tiny run (N = 3) in a grid of N_max = 4
    one_hot_pad = np.asarray(params.sender["layers"][0]["w"])[rows, -1]
    logit_pad = np.asarray(params.receiver["layers"][-1]["w"])[rows, :, 3]
    np.testing.assert_array_equal(one_hot_pad, 0)
    np.testing.assert_array_equal(logit_pad, 0)
    energy_rows = slice(3, 6)  # the energy run reads Phi in input 0 of D = T*J*6
    np.testing.assert_array_equal(np.asarray(params.receiver["layers"][0]["w"])[energy_rows, 1:], 0)


def test_a_grid_in_a_process_other_than_the_primary_writes_nothing(grid_run, tmp_path, monkeypatch):
    """Every process of a multi-process grid trains; only process 0 writes (here this process
    is told it is not): no grid.json, checkpoint, run directory or summary."""
    from mjcomm.core import sharding as S

    trained, _ = grid_run
    names, cfgs = trained.names, trained.configs
    configs = {n: c.replace(iterations=50) for n, c in zip(names, cfgs, strict=True)}
    short = Gr.Grid(configs)
    short.trainer = trained.trainer  # the same shapes: its compiled step
    monkeypatch.setattr(S, "is_primary", lambda: False)
    dirs = {n: tmp_path / n for n in configs}
    done = Gr.train_grid(
        configs, dirs, tmp_path / "_grid", progress=False, grid=short, checkpoint_every=25
    )
    assert list(tmp_path.iterdir()) == []
    assert done.timing["iterations"] == 75 and done.final_params is not None


def test_runs_that_differ_in_a_shared_field_cannot_share_a_grid():
    tiny = C.load_config(TINY)
    with pytest.raises(Gr.GridError, match="batch_size=32"):
        Gr.check_grid({"a": tiny, "b": tiny.replace(batch_size=32)})


def test_condition_padding_is_exact_for_one_pair():
    """pad_pair then unpad_pair returns the pair; a padded condition keeps the probabilities."""
    tiny = C.load_config(TINY)
    other = tiny.replace(n_intents=5, receiver_input="energy")
    game = G.make_game(Gr.load_arm(tiny.arm), tiny, [tiny, other])
    assert game.n_intents == 5 and game.receiver_size == tiny.horizon * game.arm.n_joints * 6
    params = G.init_pair(game, jax.random.PRNGKey(0), other)
    back = G.unpad_pair(game, params, other)
    again = G.pad_pair(game, back, other)
    for a, b in zip(
        jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(again), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    cond = game.condition(tiny)
    np.testing.assert_allclose(np.asarray(cond.probs)[3:], 0)
    np.testing.assert_allclose(np.asarray(cond.probs)[:3].sum(), 1, rtol=1e-6)
    assert int(Pop.run_lengths(G.stack_conditions([cond]))[0]) == tiny.iterations


def test_evaluation_keys_repeat_no_training_key_of_any_run():
    """The keys a grid evaluates with (and their per-iteration fold-ins) are none of the pair
    keys of its own or another run's seed (PRNGKey(seed + 1) was the root of seed + 1)."""
    tiny = C.load_config(TINY)
    grid = Gr.Grid({f"seed{s}": tiny.replace(seed=s) for s in range(3)})
    trained = {tuple(np.asarray(k).tolist()) for s in range(4) for k in Pop.pair_keys(s, 64)}
    streams = np.concatenate([np.asarray(grid.eval_keys), np.asarray(grid.evaluation_keys())])
    drawn = {
        tuple(np.asarray(jax.random.fold_in(k, i)).tolist()) for k in streams for i in range(64)
    }
    assert len(drawn) == 6 * 64 and not trained & drawn
