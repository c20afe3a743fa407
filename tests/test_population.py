"""Population training on a tiny config: learning, finiteness, independence of pairs."""

import jax
import numpy as np
import pytest

from mjcomm.core.intents import majority_baseline
from mjcomm.training import population as Pop


@pytest.fixture(scope="module")
def setup(tiny_setup):
    return tiny_setup


@pytest.fixture(scope="module")
def trained(setup):
    cfg, game, trainer = setup
    log = []
    state = Pop.train(
        game,
        Pop.pair_keys(cfg.seed, cfg.population_size),
        lambda it, m: log.append((it, m)),
        trainer,
        eval_keys=jax.random.PRNGKey(7)[None],
    )
    return state, log


def test_training_lifts_self_play_above_majority(setup, trained):
    cfg, game, trainer = setup
    state, log = trained
    matrix = np.asarray(
        trainer.evaluate(state.params, state.condition, jax.random.PRNGKey(123)[None])
    )[0]
    assert matrix.shape == (cfg.population_size, cfg.population_size)
    base = majority_baseline(game.probs)
    sp = np.diag(matrix)
    assert np.all(sp > base + 0.25), (sp, base)
    # the logged training-batch accuracy climbed too
    first, last = log[0][1]["accuracy"], log[-1][1]["accuracy"]
    assert np.mean(last) > np.mean(first)
    assert [it for it, _ in log] == list(range(25, 151, 25))
    assert log[-1][1]["accuracy_matrix"].shape == (1, cfg.population_size, cfg.population_size)


def test_evaluation_compiled_ahead_equals_jit(setup, trained):
    """`train` compiles the evaluation beside the first chunk; later calls run that program,
    which gives what the plain jit function gives."""
    _, _, trainer = setup
    state, _ = trained
    assert trainer.evaluate.started
    keys = jax.random.PRNGKey(123)[None]
    args = (state.params, state.condition, keys)
    np.testing.assert_array_equal(
        np.asarray(trainer.evaluate(*args)), np.asarray(trainer.evaluate.jitted(*args))
    )
    assert trainer.evaluate.started  # the trained state fits the program compiled ahead


def test_no_nan_in_parameters_or_gradients(trained):
    state, log = trained
    for leaf in jax.tree_util.tree_leaves(state.params):
        assert np.all(np.isfinite(leaf))
    assert all(np.all(m["finite"]) for _, m in log)


def test_pairs_are_independent(setup, trained):
    """Changing pair 1's key leaves pairs 0 and 2 bit-for-bit unchanged (and pair 1 changes)."""
    cfg, game, trainer = setup
    state, _ = trained
    keys = np.array(Pop.pair_keys(cfg.seed, cfg.population_size))
    keys[1] = np.asarray(jax.random.PRNGKey(999))
    other = Pop.train(game, jax.numpy.asarray(keys), None, trainer)
    for a, b in zip(
        jax.tree_util.tree_leaves(state.params),
        jax.tree_util.tree_leaves(other.params),
        strict=True,
    ):
        a, b = np.asarray(a), np.asarray(b)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[2], b[2])
    w_a = np.asarray(state.params.sender["layers"][0]["w"][1])
    w_b = np.asarray(other.params.sender["layers"][0]["w"][1])
    assert not np.allclose(w_a, w_b)


def test_pair_keys_derive_from_seed():
    k = np.asarray(Pop.pair_keys(7, 3))
    root = jax.random.PRNGKey(7)
    for i in range(3):
        np.testing.assert_array_equal(k[i], np.asarray(jax.random.fold_in(root, i)))


def test_identical_pairs_give_cross_play_equal_to_self_play(setup, trained):
    """Every pair a copy of pair 0: each sender's episodes go to every receiver, so each row of
    the accuracy matrix is constant and CP equals SP exactly."""
    cfg, game, trainer = setup
    state, _ = trained
    clone = jax.tree_util.tree_map(lambda x: jax.numpy.broadcast_to(x[:1], x.shape), state.params)
    matrix = np.asarray(trainer.evaluate(clone, state.condition, jax.random.PRNGKey(5)[None]))[0]
    for row in matrix:
        np.testing.assert_array_equal(row, row[0])
    off = matrix[~np.eye(len(matrix), dtype=bool)]
    np.testing.assert_allclose(off.mean(), np.mean([matrix[i, i] for i in range(len(matrix))]))
