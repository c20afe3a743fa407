"""Evaluation metrics on hand-built populations and synthetic data with known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from mjcomm.evaluation import metrics as M


def test_cp_stats_known_matrix():
    m = np.array([[1.0, 0.0, 0.5], [0.2, 0.9, 0.1], [0.3, 0.3, 0.8]])
    s = M.cp_stats(m)
    off = np.array([0.0, 0.5, 0.2, 0.1, 0.3, 0.3])
    assert s["sp"] == [1.0, 0.9, 0.8]
    assert_allclose(s["cp_mean"], off.mean())
    assert_allclose(s["cp_std"], off.std())
    # jackknife by hand: leaving out pair 0, 1, 2 leaves CP 0.2, 0.4, 0.1 (mean 0.7 / 3)
    reps = np.array([0.2, 0.4, 0.1])
    assert_allclose(s["cp_sem"], np.sqrt(2 / 3 * np.sum((reps - reps.mean()) ** 2)))
    assert_allclose(s["cp_sem"], 0.176383, atol=1e-6)
    perm = M.cp_stats(np.eye(2))  # two pairs with permuted protocols
    assert perm["sp_mean"] == 1.0 and perm["cp_mean"] == 0.0


def test_cp_sem_counts_senders_not_entries():
    """Where only the sender matters (entry (i, j) = a_i), the P(P-1) entries carry P values:
    the standard error is that of the mean of P senders, std(a, ddof=1) / sqrt(P), not
    std / sqrt(P(P-1)) as if the entries were independent."""
    a = np.array([0.1, 0.5, 0.3, 0.9, 0.2, 0.6])
    m = np.repeat(a[:, None], 6, axis=1)
    s = M.cp_stats(m)
    assert_allclose(s["cp_mean"], a.mean())
    assert_allclose(s["cp_sem"], a.std(ddof=1) / np.sqrt(6), rtol=1e-12)
    assert np.isnan(M.cp_stats(np.eye(2))["cp_sem"])  # two pairs: no jackknife


def test_shared_codes_finds_two_mirror_blocks_and_a_silent_pair():
    """Five pairs, N = 2 (majority 2/3): pairs 0, 2, 3 share one code, 1 and 4 its mirror image
    (they read the others' intents swapped, accuracy 0.1), and a sixth pair stays at rest."""
    code = np.array([0, 1, 0, 0, 1, 2])  # 2: the silent pair
    a = np.where(code[:, None] == code[None, :], 0.99, 0.1)
    a[5, :] = a[:, 5] = 2 / 3  # at rest: every receiver reads the majority
    a[5, 5] = 0.68  # its SP beats the majority by less than min_gain
    s = M.shared_codes(a, majority=2 / 3)
    assert s["blocks"] == [[0, 2, 3], [1, 4]] and s["silent"] == [5]
    assert_allclose(s["block_cp"], [0.99, 0.99])
    assert_allclose(s["between_cp"], 0.1)
    # one pair that reads the others only halfway (0.8 < (2/3 + 0.99) / 2 = 0.828) stands alone
    a2 = a.copy()
    a2[3, :3] = a2[:3, 3] = 0.8
    a2[3, 3] = 0.99
    s2 = M.shared_codes(a2, majority=2 / 3)
    assert s2["blocks"] == [[0, 2], [1, 4], [3]]
    assert np.isnan(s2["block_cp"][2])
    # a chain: 0 reads 1 and 1 reads 2, 0 and 2 do not: one block, its CP the mean of all six
    chain = np.array([[1.0, 0.95, 0.2], [0.95, 1.0, 0.95], [0.2, 0.95, 1.0]])
    s3 = M.shared_codes(chain, majority=0.5)
    assert s3["blocks"] == [[0, 1, 2]] and np.isnan(s3["between_cp"])
    assert_allclose(s3["block_cp"][0], (4 * 0.95 + 2 * 0.2) / 6)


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


def test_observer_summary_selects_nothing_on_the_test_curve():
    """A test curve that peaks early by chance: the summary reports where it ends, and no
    figure taken at the curve's maximum (which would be chosen on the test set)."""
    curve = np.array([[0.5, 0.6], [0.9, 0.95], [0.7, 0.65]])  # (iterations, folds)
    s = M.ObserverResult(curve).summary()
    assert s["final_per_fold"] == [0.7, 0.65] and s["fold0_final"] == 0.7
    assert_allclose(s["final_mean"], 0.675)
    reported = [v for k, v in s.items() if k != "curve_mean"]
    assert not any(np.isclose(v, 0.95) or np.isclose(v, 0.925) for v in reported if np.isscalar(v))
    assert all(0.95 not in v for v in reported if isinstance(v, list))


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


def test_pack_runs_puts_each_runs_draws_at_its_rows_then_zeros():
    """Runs 0 and 2 drew M = 2 draws per pair, run 1 drew 3 (P = 2 pairs): one batch of
    (R * P, 3), each run's pairs at its rows, its own draws first, zeros after."""
    lengths = np.array([2, 5, 2])
    groups = M.length_groups(lengths)
    value = lambda run, m: np.arange(2 * m).reshape(2, m) + 100 * run + 1  # noqa: E731
    per_group = {
        2: {"i": jnp.asarray(np.stack([value(0, 2), value(2, 2)]))},
        5: {"i": jnp.asarray(value(1, 3)[None])},
    }
    per_group[2]["x"] = per_group[2]["i"][..., None] * jnp.ones(4)  # a trailing axis kept
    per_group[5]["x"] = per_group[5]["i"][..., None] * jnp.ones(4)
    packed, widths = M.pack_runs(per_group, groups)
    assert widths == [2, 3, 2]
    want = np.zeros((6, 3), int)
    want[0:2, :2], want[2:4, :3], want[4:6, :2] = value(0, 2), value(1, 3), value(2, 2)
    np.testing.assert_array_equal(np.asarray(packed["i"]), want)
    np.testing.assert_array_equal(np.asarray(packed["x"]), want[..., None] * np.ones(4))
