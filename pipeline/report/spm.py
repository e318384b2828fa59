"""Statistical parametric mapping over the gait cycle, with spm1d (Pataky 2012), an optional
extra: ``pip install 'gaitware[spm]'``. spm1d is GPL-3.0 and gaitware MIT, so gaitware does not
depend on it: a comparison page without it says how to add it.

References
----------
.. [1] Pataky TC (2012). One-dimensional statistical parametric mapping in Python. Computer
   Methods in Biomechanics and Biomedical Engineering 15(3):295-301.
"""
from __future__ import annotations

import numpy as np

MISSING = "no SPM test: spm1d is not installed (pip install 'gaitware[spm]'; spm1d is GPL-3.0, an optional extra)"
ALPHA = 0.05


def available() -> bool:
    try:
        import spm1d  # noqa: F401
    except ImportError:
        return False
    return True


def ttest(a: np.ndarray, b: np.ndarray, paired: bool = False, alpha: float = ALPHA) -> dict:
    """SPM{t} of B - A over the cycle, two-tailed, at ``alpha``.

    Parameters
    ----------
    a, b : (J, Q) ndarray
        The curves of A and B, one row per observation (a cycle, or paired, a subject's mean
        with ``b``'s row of the same subject), Q points over the cycle.
    paired : bool, default False
        A paired t test (spm1d's ttest_paired), else two-sample (ttest2 with unequal variances,
        as Welch's interval of the page's table).
    alpha : float, default 0.05
        The test's type I error rate over the whole curve (random field theory).

    Returns
    -------
    dict
        ``t`` (Q,) the SPM{t} of B - A, ``threshold`` (the critical t), ``clusters``: [(start,
        end, p)] in node units (0 .. Q-1), ``df``, ``fwhm`` (nodes), ``test`` ("paired" or
        "two-sample").
    """
    import spm1d
    a, b = np.asarray(a, float), np.asarray(b, float)
    t = spm1d.stats.ttest_paired(b, a) if paired else spm1d.stats.ttest2(b, a, equal_var=False)
    ti = t.inference(alpha, two_tailed=True)
    clusters = [(float(c.endpoints[0]), float(c.endpoints[1]), float(c.P)) for c in ti.clusters]
    df = ti.df[1] if np.ndim(ti.df) else ti.df
    return {"t": np.asarray(ti.z, float), "threshold": float(ti.zstar), "clusters": clusters, "df": float(df),
            "fwhm": float(ti.fwhm), "test": "paired" if paired else "two-sample"}
