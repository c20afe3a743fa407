"""The benchmark's statistics on hand-built per-seed figures with known answers."""

import numpy as np
import pytest

from mjcomm.evaluation import stats as S


def test_iqm_trims_only_from_four_seeds():
    assert S.iqm([2.0, 4.0, 9.0]) == pytest.approx(5.0)  # 3 seeds: the mean
    assert S.iqm([1.0, 2.0, 3.0, 100.0]) == pytest.approx(2.5)  # 4: the middle two
    assert S.iqm([1.0, 2.0, 3.0, 4.0, 100.0]) == pytest.approx(3.0)  # 5: the middle three
    assert S.iqm([1.0, np.nan, 3.0]) == pytest.approx(2.0)  # NaN seeds dropped
    assert np.isnan(S.iqm([np.nan]))
    # vectorised along the last axis, as the bootstrap calls it
    np.testing.assert_allclose(S.iqm(np.array([[1.0, 2, 3, 100], [4, 4, 4, 4]])), [2.5, 4.0])


def test_aggregate_names_its_estimate_interval_and_n():
    fig = S.aggregate([0.5, 0.6, 0.7, 0.8, 0.9])
    assert fig["iqm"] == pytest.approx(0.7) and fig["n"] == 5
    assert fig["interval"] == "BCa bootstrap over seeds"
    lo, hi = fig["ci95"]
    assert 0.5 <= lo < 0.7 < hi <= 0.9
    assert S.aggregate([0.5] * 5)["ci95"] == [0.5, 0.5]  # no spread: a point
    one = S.aggregate([0.4, np.nan])
    assert one["n"] == 1 and all(np.isnan(one["ci95"]))  # one seed: no interval
    assert S.aggregate([0.5, 0.6, 0.7, 0.8, 0.9])["ci95"] == fig["ci95"]  # deterministic


def test_bca_interval_of_the_mean_covers_at_its_level():
    """Over 200 draws of 20 normal values the 95% interval of the IQM (here the mean of the
    middle 10) covers the true centre about 95% of the time (binomial s.d. 1.5%)."""
    rng = np.random.default_rng(1)
    covered = 0
    for _ in range(200):
        lo, hi = S.bootstrap_ci(rng.normal(3.0, 1.0, 20))
        covered += lo <= 3.0 <= hi
    assert 0.88 <= covered / 200 <= 0.99


def test_paired_comparison_and_probability_of_improvement_closed_forms():
    a = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    b = a + 0.5  # every seed of B 0.5 above its twin
    out = S.compare(a, b, paired=True)
    assert out["difference"] == pytest.approx(0.5) and out["ci95"] == [0.5, 0.5]
    assert out["n"] == 5 and out["paired"]
    # B_i > A_j exactly when j <= i: 15 of the 25 pairs
    assert out["probability_of_improvement"] == pytest.approx(15 / 25)
    assert S.probability_of_improvement([1.0, 2.0], [1.0, 2.0]) == pytest.approx(0.5)  # ties
    assert S.probability_of_improvement([0.0], [1.0, 2.0]) == 1.0
    # unpaired: the difference of the IQMs, and its interval contains it
    un = S.compare(a, b + 1.0, paired=False)
    assert un["difference"] == pytest.approx(1.5)
    assert un["ci95"][0] < 1.5 < un["ci95"][1]
    # a paired difference that varies in sign has an interval around zero
    noisy = S.compare(a, a + np.array([0.3, -0.2, 0.1, -0.1, 0.0]), paired=True)
    assert noisy["ci95"][0] < 0.0 < noisy["ci95"][1]
    with pytest.raises(ValueError, match="as many seeds"):
        S.compare(a, b[:3], paired=True)
