"""Intent distributions against closed forms."""

import jax
import numpy as np
import pytest
from numpy.testing import assert_allclose

from mjcomm.core.intents import intent_probs, majority_baseline, sample_intents


def test_zipf_closed_form():
    assert_allclose(intent_probs(2, "zipf"), [2 / 3, 1 / 3])
    p5 = intent_probs(5, "zipf")
    h5 = 1 + 1 / 2 + 1 / 3 + 1 / 4 + 1 / 5
    assert_allclose(p5, [1 / (k * h5) for k in range(1, 6)])
    assert round(p5[0], 2) == 0.44 and round(p5[1], 2) == 0.22
    assert round(intent_probs(10, "zipf")[0], 2) == 0.34
    assert_allclose(intent_probs(3, "zipf", 2.0), np.array([1, 1 / 4, 1 / 9]) / (1 + 1 / 4 + 1 / 9))
    assert_allclose(intent_probs(4, "uniform"), [0.25] * 4)
    assert majority_baseline(intent_probs(5)) == pytest.approx(60 / 137)


def test_sampling_frequencies():
    p = intent_probs(5, "zipf")
    x = np.asarray(sample_intents(jax.random.PRNGKey(0), p, 200_000))
    freq = np.bincount(x, minlength=5) / x.size
    # 5 standard errors of a binomial proportion
    assert np.all(np.abs(freq - p) < 5 * np.sqrt(p * (1 - p) / x.size))


def test_sampling_ignores_trailing_zero_padding():
    """A run padded to a grid's N_max draws the same intents as the run alone."""
    key = jax.random.PRNGKey(3)
    p = intent_probs(3, "zipf")
    alone = np.asarray(sample_intents(key, p, 4096))
    padded = np.asarray(sample_intents(key, np.concatenate([p, np.zeros(7)]), 4096))
    np.testing.assert_array_equal(alone, padded)
    assert alone.max() == 2 and alone.min() == 0


def test_bad_distribution():
    with pytest.raises(ValueError, match="at least 2"):
        intent_probs(1)
    with pytest.raises(ValueError, match="use one of"):
        intent_probs(3, "gauss")
