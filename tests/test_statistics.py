"""pipeline/core/statistics.py against scipy's t tests, and the comparison page's SPM against
spm1d run directly on the same curves."""
import numpy as np
import pytest
from scipy import stats

from pipeline.core import statistics


def test_welch_and_paired_intervals_are_scipys():
    rng = np.random.default_rng(7)
    a, b = rng.normal(1.0, 0.3, 9), rng.normal(1.4, 0.6, 13)
    d = statistics.difference(a, b)
    ref = stats.ttest_ind(b, a, equal_var=False).confidence_interval(0.95)
    assert d["diff"] == pytest.approx(b.mean() - a.mean(), abs=1e-12)
    assert (d["ci_low"], d["ci_high"]) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert d["sd_a"] == pytest.approx(np.std(a, ddof=1), abs=1e-12) and d["n_b"] == 13
    b = a + rng.normal(0.2, 0.1, 9)
    d = statistics.difference(a, b, paired=True)
    ref = stats.ttest_rel(b, a).confidence_interval(0.95)
    assert (d["ci_low"], d["ci_high"]) == pytest.approx((ref.low, ref.high), abs=1e-12) and d["df"] == 8


def test_too_few_observations_give_no_interval_and_nans_are_left_out():
    d = statistics.difference([1.0, np.nan], [2.0, 3.0, np.nan])
    assert d["n_a"] == 1 and d["n_b"] == 2 and np.isnan(d["ci_low"]) and d["diff"] == pytest.approx(1.5)
    d = statistics.difference([1.0, 2.0, np.nan], [1.5, np.nan, 4.0], paired=True)
    assert d["n_a"] == d["n_b"] == 1 and np.isnan(d["ci_high"])


def test_the_pages_spm_is_spm1ds_on_the_same_curves():
    """Two groups of smooth curves, B shifted in mid-cycle: report.spm's SPM{t}, threshold and
    clusters are spm1d's own (ttest2 with unequal variances, as the page's Welch interval, and
    ttest_paired; two-tailed at 0.05; B - A, not A - B)."""
    spm1d = pytest.importorskip("spm1d", reason="spm1d is an optional extra (pip install 'gaitware[spm]')")
    from pipeline.report import spm
    rng = np.random.default_rng(3)
    x = np.linspace(0, 1, 101)
    smooth = lambda n: np.array([np.convolve(rng.normal(size=131), np.hanning(31), "valid")[:101]  # noqa: E731
                                 for _ in range(n)])
    a = 10 * np.sin(2 * np.pi * x) + smooth(10)
    b = 10 * np.sin(2 * np.pi * x) + 12 * np.exp(-((x - 0.5) / 0.1) ** 2) + smooth(12)
    ours = spm.ttest(a, b)
    ref = spm1d.stats.ttest2(b, a, equal_var=False).inference(0.05, two_tailed=True)
    assert np.allclose(ours["t"], ref.z) and ours["threshold"] == pytest.approx(ref.zstar)
    assert len(ours["clusters"]) == len(ref.clusters) >= 1
    for (s, e, p), c in zip(ours["clusters"], ref.clusters):
        assert (s, e) == pytest.approx(c.endpoints) and p == pytest.approx(c.P)
    # the shift is where the test finds it: mid-cycle
    assert any(s <= 50 <= e for s, e, _ in ours["clusters"])
    paired = spm.ttest(a[:10], b[:10], paired=True)
    ref = spm1d.stats.ttest_paired(b[:10], a[:10]).inference(0.05, two_tailed=True)
    assert np.allclose(paired["t"], ref.z) and paired["threshold"] == pytest.approx(ref.zstar)
