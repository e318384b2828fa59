"""Differences between two groups of observations with their confidence intervals (pure).

References
----------
.. [1] Welch BL (1947). The generalization of "Student's" problem when several different
   population variances are involved. Biometrika 34:28-35.
"""
from __future__ import annotations

import numpy as np


def difference(a, b, paired: bool = False, level: float = 0.95) -> dict:
    """B - A: the two means, their SDs, the difference and its confidence interval.

    Unpaired, Welch's t interval (unequal variances; Welch-Satterthwaite degrees of freedom);
    paired, the one-sample t interval of the pairs' differences (``a[i]`` with ``b[i]``).

    Parameters
    ----------
    a, b : array_like
        The observations of A and B (NaN left out; paired, a pair with a NaN left out), in any
        one unit.
    paired : bool, default False
        Whether a[i] and b[i] are one pair (the same subject before and after).
    level : float, default 0.95
        The interval's confidence level (dimensionless).

    Returns
    -------
    dict
        ``n_a``, ``n_b``, ``mean_a``, ``sd_a``, ``mean_b``, ``sd_b`` (sample SDs), ``diff``
        (mean B - mean A; paired, the mean of the differences), ``ci_low``, ``ci_high``, ``df``;
        NaN where a side has fewer than 2 observations (the interval needs a variance); an
        interval of width 0 where the observations have no spread.
    """
    from scipy.stats import t as student
    a, b = np.asarray(a, float), np.asarray(b, float)
    if paired:
        keep = np.isfinite(a) & np.isfinite(b)
        a, b = a[keep], b[keep]
    else:
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    sd = lambda x: float(np.std(x, ddof=1)) if len(x) > 1 else np.nan  # noqa: E731
    out = {"n_a": len(a), "n_b": len(b), "mean_a": float(np.mean(a)) if len(a) else np.nan, "sd_a": sd(a),
           "mean_b": float(np.mean(b)) if len(b) else np.nan, "sd_b": sd(b)}
    out["diff"] = out["mean_b"] - out["mean_a"]
    if paired:
        d = b - a
        se, df = (sd(d) / np.sqrt(len(d)), len(d) - 1) if len(d) > 1 else (np.nan, np.nan)
    else:
        va, vb = (out["sd_a"] ** 2 / len(a), out["sd_b"] ** 2 / len(b)) if len(a) > 1 and len(b) > 1 else (np.nan, np.nan)
        se = np.sqrt(va + vb)
        df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1)) if se > 0 else np.nan
    if se == 0:            # no spread at all (the same values in A and B): the difference is exact
        half = 0.0
    else:
        half = float(student.ppf(0.5 + level / 2, df) * se) if np.isfinite(se) and np.isfinite(df) else np.nan
    out.update(ci_low=out["diff"] - half, ci_high=out["diff"] + half, df=float(df))
    return out
