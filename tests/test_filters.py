"""Signal kernels (pipeline/core/filters.py) on cases with a known answer."""
import numpy as np

from pipeline.core import filters


def test_a_rate_limited_step_is_a_ramp_at_the_limit_and_a_slow_signal_is_untouched():
    dt, vmax = 0.01, 5.0
    x = np.zeros((101, 2))
    x[50:, 0] = 1.0                                  # a step of 1 in one sample
    x[:, 1] = 0.2 * np.sin(np.linspace(0, np.pi, 101))   # at most 0.63 /s: under the limit
    y = np.column_stack([filters.rate_limit(x[:, k], dt, vmax) for k in range(2)])
    assert np.abs(np.diff(y, axis=0)).max() <= vmax * dt + 1e-12
    assert np.allclose(y[:, 1], x[:, 1])
    # the mean of a ramp lagging the step and one leading it (0.05 a sample each): from sample
    # 30 to 70, symmetric about the step
    ramp = np.flatnonzero((y[:, 0] > 1e-9) & (y[:, 0] < 1 - 1e-9))
    assert ramp[0] == 31 and ramp[-1] == 68
    assert np.allclose(y[:50, 0] + y[99:49:-1, 0], 1.0)        # y(49.5 - i) + y(49.5 + i) = 1
    assert y[0, 0] == 0.0 and y[-1, 0] == 1.0


def test_the_envelope_covers_what_it_wraps_and_has_no_corner():
    """A 10-sample plateau of height 1 wrapped with w = 6: at least 0.95 (a Gaussian of w / 2
    over a plateau widened by w keeps 95.4 %) wherever the plateau was, 0 far from it, and its
    steps no larger than the Gaussian's steepest (about 1 / (w / 2 * sqrt(2 pi e)) = 0.16)."""
    from pipeline.core.filters import envelope
    x = np.zeros(100)
    x[40:50] = 1.0
    e = envelope(x, 6)
    assert e[40:50].min() >= 0.95 and e[:20].max() < 1e-6 and e[70:].max() < 1e-6     # 4 sigma past the widening
    assert np.abs(np.diff(e)).max() < 0.17
