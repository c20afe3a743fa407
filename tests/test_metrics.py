"""Evaluation metrics on hand-built populations and synthetic data with known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from mjcomm import metrics as M


def test_cp_stats_known_matrix():
    m = np.array([[1.0, 0.0, 0.5], [0.2, 0.9, 0.1], [0.3, 0.3, 0.8]])
    s = M.cp_stats(m)
    off = np.array([0.0, 0.5, 0.2, 0.1, 0.3, 0.3])
    assert s["sp"] == [1.0, 0.9, 0.8]
    assert_allclose(s["cp_mean"], off.mean())
    assert_allclose(s["cp_std"], off.std())
    assert_allclose(s["cp_sem"], off.std() / np.sqrt(6))
    perm = M.cp_stats(np.eye(2))  # two pairs with permuted protocols
    assert perm["sp_mean"] == 1.0 and perm["cp_mean"] == 0.0


@pytest.mark.parametrize("n_actors, n_folds", [(10, 5), (4, 5), (7, 3)])
def test_folds_are_disjoint_and_cover_every_actor_once(n_actors, n_folds):
    folds = M.observer_folds(n_actors, n_folds, seed=3)
    tested = []
    for train, test in folds:
        assert set(train).isdisjoint(test) and set(train) | set(test) == set(range(n_actors))
        assert len(test) >= 1
        tested += test
    assert sorted(tested) == list(range(n_actors))
    if (n_actors, n_folds) == (10, 5):
        assert all(len(test) == 2 for _, test in folds)  # the paper's 80/20


def test_observer_reaches_bayes_accuracy_on_synthetic_energies():
    """Two intents (p = 2/3, 1/3) whose energies are N(0, 1) and N(2, 1): the observer, trained
    on some actors and tested on others of the same law, reaches the Bayes accuracy; with the
    messages shuffled it falls to at most the majority baseline. Its logits are padded to 4
    intents (as in a grid), which must change nothing."""
    probs = jnp.asarray([2 / 3, 1 / 3])
    means = jnp.asarray([0.0, 2.0])
    n_actors, batch = 5, 512

    def sample(key):
        ki, kx = jax.random.split(key)
        intents = jax.random.categorical(ki, jnp.log(probs), shape=(n_actors, batch))
        x = means[intents] + jax.random.normal(kx, intents.shape)
        return {"energy": x[..., None]}, intents

    mask = np.ones((2, n_actors), dtype=bool)
    mask[0, 0] = mask[1, 4] = False
    params = {"energy": M.observer_params(jax.random.PRNGKey(1), 2, 1, 2, 16, n_max=4)}
    curves, shuffled = jax.jit(lambda p, k: M.train_observers(sample, mask, p, 2, 400, 1e-2, k))(
        params, jax.random.PRNGKey(0)
    )
    result = M.ObserverResult(np.asarray(curves["energy"]))
    shuffled = np.asarray(shuffled["energy"])
    grid = np.linspace(-8, 10, 200001)
    pdf = lambda mu: np.exp(-0.5 * (grid - mu) ** 2) / np.sqrt(2 * np.pi)  # noqa: E731
    bayes = np.trapezoid(np.maximum(2 / 3 * pdf(0.0), 1 / 3 * pdf(2.0)), grid)
    final = result.curve[-10:].mean(axis=0)
    assert_allclose(final, bayes, atol=0.03)
    assert np.all(shuffled <= 2 / 3 + 0.04)


def test_energy_diagnostics_on_known_orderings():
    rng = np.random.default_rng(0)
    m = 4000
    rising = np.array([1.0, 2.0, 3.0])[:, None] + 0.1 * rng.normal(size=(3, m))
    falling = rising[::-1]
    phi = np.stack([rising, falling])
    d = M.energy_diagnostics(phi)
    assert_allclose(d["spearman"], [1.0, -1.0])
    assert d["inverse_order_share"] == 0.5
    assert_allclose(d["kendall_tau_mean"], -1.0)
    assert_allclose(np.asarray(d["mean"])[0], [1, 2, 3], atol=0.01)
    # Bhattacharyya coefficient: identical Gaussians 1; closed form for equal variances
    assert_allclose(M.bhattacharyya(0.0, 1.0, 0.0, 1.0), 1.0)
    assert_allclose(M.bhattacharyya(0.0, 1.0, 2.0, 1.0), np.exp(-0.25 * 4 / 2))
    assert_allclose(np.asarray(d["neighbour_overlap"]), np.exp(-0.125 * 1 / 0.01), atol=1e-3)


def test_spearman_and_kendall_match_closed_forms():
    x = np.array([0, 1, 2, 3, 4])
    y = np.array([10, 30, 20, 50, 40])
    d2 = np.sum((np.argsort(np.argsort(x)) - np.argsort(np.argsort(y))) ** 2)
    assert_allclose(M.spearman(x, y), 1 - 6 * d2 / (5 * 24))
    # concordant pairs 8, discordant 2 -> (8 - 2) / 10
    assert_allclose(M.kendall_tau(x, y), 0.6)


def test_by_length_gives_every_item_its_own_lengths_result():
    """Items of three lengths, in mixed order: each gets the result computed for its length,
    from one call per distinct length."""
    calls = []

    def fn(n, idx):
        calls.append(n)
        return {"curve": np.tile(np.arange(n), (len(idx), 1)) + 100 * idx[:, None]}

    out = M.by_length(np.array([4, 2, 4, 7]), fn)
    assert sorted(calls) == [2, 4, 7]
    for r, n in enumerate([4, 2, 4, 7]):
        np.testing.assert_array_equal(out[r]["curve"], np.arange(n) + 100 * r)
