"""Aggregates over seeds and comparisons of two methods, as the benchmark reports them.

Each figure of a task is measured once per population (seed). Over the S seeds:

- the estimate is the interquartile mean (`iqm`): the mean after cutting floor(S / 4) values
  from each end, so it trims only from 4 seeds on and is the plain mean below;
- its 95% interval is a bias-corrected and accelerated (BCa) bootstrap over the seeds
  (`scipy.stats.bootstrap`: well kept, and BCa corrects the percentile interval's bias and
  skew, which matter at a handful of seeds), null below 2 seeds;
- two methods compare by the difference of their estimates with a BCa interval, paired by
  seed when both ran the same seeds (population s of each trained from the same keys and
  scored on the same draws), and by the probability of improvement P(B > A): the chance that
  a seed of B beats a seed of A, ties counting half (Agarwal et al., 2021).

The intervals are over populations for a fixed pool and fixed pool-trained observers: they say
how much a figure moves from one population of the method to the next, not how much it would
move with another pool.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
from scipy import stats as _scipy

RESAMPLES = 9999
"""Bootstrap resamples behind every interval."""
CONFIDENCE = 0.95
INTERVAL = "BCa bootstrap over seeds"
"""The interval's method, as results name it."""


def iqm(x, axis: int = -1) -> np.ndarray | float:
    """Interquartile mean along ``axis``: the mean of the values left after cutting floor(n/4)
    from each end (the mean itself below 4 values); NaNs dropped (1-D input only)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[np.isfinite(x)]
        if x.size == 0:
            return float("nan")
    x = np.sort(x, axis=axis)
    n = x.shape[axis]
    cut = n // 4
    kept = np.take(x, np.arange(cut, n - cut), axis=axis)
    out = kept.mean(axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def _interval(samples: tuple, statistic: Callable, paired: bool, seed: int) -> list:
    """BCa interval of ``statistic`` over ``samples`` (the percentile interval where BCa is
    undefined, e.g. two distinct values); [v, v] when every resample gives v."""
    value = statistic(*samples, axis=-1)
    if all(np.ptp(s) == 0 for s in samples):
        return [float(value), float(value)]
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a degenerate jackknife: BCa gives NaN, handled
            res = _scipy.bootstrap(
                samples,
                statistic,
                n_resamples=RESAMPLES,
                confidence_level=CONFIDENCE,
                method=method,
                paired=paired,
                vectorized=True,
                rng=np.random.default_rng(seed),
            )
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if np.isfinite(lo) and np.isfinite(hi):
            break
    return [lo, hi]


def bootstrap_ci(x, seed: int = 0) -> list:
    """The 95% BCa bootstrap interval of the IQM of the finite values of ``x`` ([nan, nan]
    below 2 of them; [v, v] when all equal v)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return [float("nan"), float("nan")]
    return _interval((x,), iqm, paired=False, seed=seed)


def aggregate(per_seed: list[float]) -> dict:
    """One figure over seeds: {'per_seed', 'iqm', 'ci95', 'n', 'interval'} (``n``: the finite
    seeds behind the estimate and interval)."""
    x = np.asarray(per_seed, dtype=np.float64)
    return {
        "per_seed": list(map(float, per_seed)),
        "iqm": iqm(x),
        "ci95": bootstrap_ci(x),
        "n": int(np.isfinite(x).sum()),
        "interval": INTERVAL,
    }


def probability_of_improvement(a, b) -> float:
    """P(B > A): the share of (seed of B, seed of A) pairs in which B's figure is the larger,
    ties counting half (NaNs dropped; nan when either side has none)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return float("nan")
    greater = (b[:, None] > a[None, :]).mean()
    ties = (b[:, None] == a[None, :]).mean()
    return float(greater + 0.5 * ties)


def compare(a, b, paired: bool, seed: int = 0) -> dict:
    """B against A for one figure over seeds.

    Args:
        a, b: per-seed figures of method A and method B.
        paired: seed s of A and seed s of B share their keys (then the difference is the IQM
            of the per-seed differences, seeds where either is NaN dropped); else the
            difference of the two IQMs.
        seed: the bootstrap's seed.

    Returns:
        {'a', 'b' (the IQMs), 'difference', 'ci95' (BCa 95% of the difference; nan below 2
        seeds), 'paired', 'n', 'probability_of_improvement'}.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if paired:
        if a.shape != b.shape:
            raise ValueError(f"paired figures need as many seeds: {a.size} and {b.size}")
        d = b - a
        d = d[np.isfinite(d)]
        n = int(d.size)
        diff = iqm(d) if n else float("nan")
        ci = _interval((d,), iqm, paired=False, seed=seed) if n >= 2 else [float("nan")] * 2
    else:
        fa, fb = a[np.isfinite(a)], b[np.isfinite(b)]
        n = int(min(fa.size, fb.size))
        diff = iqm(fb) - iqm(fa) if n else float("nan")

        def gap(x, y, axis=-1):
            return iqm(y, axis=axis) - iqm(x, axis=axis)

        ci = _interval((fa, fb), gap, paired=False, seed=seed) if n >= 2 else [float("nan")] * 2
    return {
        "a": iqm(a),
        "b": iqm(b),
        "difference": float(diff),
        "ci95": ci,
        "paired": paired,
        "n": n,
        "probability_of_improvement": probability_of_improvement(a, b),
    }
