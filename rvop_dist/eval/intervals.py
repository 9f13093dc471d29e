"""Confidence intervals for evaluation rates.

* ``wilson_interval``: binomial Wilson score interval, for *episode*-level rates (each episode
  is one independent trial: episode success, episode collision).
* ``bootstrap_interval``: episode-level percentile bootstrap for *robot*-level rates and means
  (robot success, arrival, mean speed of successful robots). Robots of one episode share a
  scene and interact, so they are not independent trials; a binomial interval over
  N x episodes would be too narrow. We resample whole episodes with replacement and recompute
  the pooled (weighted) ratio.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``successes / n``.

    centre = (p + z^2 / 2n) / (1 + z^2 / n), half-width = z / (1 + z^2 / n) * sqrt(p(1-p)/n + z^2 / 4n^2).
    z = 1.96 gives the 95 % interval. n = 0 returns the uninformative (0, 1).
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n))
    # Clamp only float round-off: the exact interval lies in [0, 1] and touches 0 (1) at p = 0 (1).
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def bootstrap_interval(
    per_episode_values: npt.ArrayLike,
    per_episode_weights: npt.ArrayLike,
    *,
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float]:
    """Percentile bootstrap interval of the pooled ratio sum(w * v) / sum(w) over episodes.

    per_episode_values: (E,) the per-episode rate or mean (e.g. share of its robots that
    succeeded; mean speed of its successful robots). per_episode_weights: (E,) its number of
    robots (or of successful robots); episodes with weight 0 contribute nothing and their value
    may be NaN. Resamples the E episodes with replacement ``n_boot`` times
    (``np.random.default_rng(seed)``, so the result is a pure function of the inputs).
    Returns (nan, nan) when there is no weight at all.
    """
    weights = np.asarray(per_episode_weights, dtype=float)
    values = np.where(weights > 0, np.asarray(per_episode_values, dtype=float), 0.0)
    if values.shape != weights.shape or values.ndim != 1:
        raise ValueError("values and weights must be 1-D arrays of the same length")
    if not 0.0 < level < 1.0:
        raise ValueError("level must be in (0, 1)")
    if weights.sum() <= 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), size=(n_boot, len(values)))
    w = weights[idx]
    total = w.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = (w * values[idx]).sum(axis=1) / total
    ratios = ratios[total > 0]  # a resample of only zero-weight episodes has no ratio
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(ratios, [alpha, 1.0 - alpha])
    return float(lo), float(hi)
