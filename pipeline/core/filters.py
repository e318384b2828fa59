"""Zero-lag low-pass filtering of trajectories with gaps."""
from __future__ import annotations

import functools

import numpy as np
from scipy.signal import butter, sosfiltfilt

DEFAULT_CUTOFF_HZ = 6.0


@functools.lru_cache(maxsize=64)
def _design(order: int, wn: float) -> np.ndarray:
    # a design takes 0.15 ms and a run asks for the same few again and again (its stages filter
    # every capture's markers, plates and angles at the one cutoff): about 13 ms of a capture's
    # 1.3 s by a profile's samples
    return butter(order, wn, output="sos")


def lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ, order: int = 2) -> np.ndarray:
    """Zero-lag Butterworth low-pass along axis 0, separately over each run of finite samples.

    The filter runs forward and backward (zero lag; the two passes make it order 2 x ``order``,
    Winter 2009 sec. 3.4 [1]_), along axis 0, separately over each run of finite samples; runs too
    short to filter (at most 3 (2 ceil(``order`` / 2) + 1) samples, the filter's padding: 9 for
    ``order`` 2) are left as they are. NaN stays NaN.

    ``cutoff_hz`` <= 0 or >= Nyquist returns ``x`` unchanged (as does ``x`` of fewer than two
    samples).

    Parameters
    ----------
    x : (n, ...) array_like
        Samples along axis 0, any unit; NaN marks gaps.
    rate_hz : float
        Sampling rate, Hz.
    cutoff_hz : float, optional
        Cut-off frequency, Hz (default DEFAULT_CUTOFF_HZ, 6 Hz).
    order : int, optional
        Order of the Butterworth filter of each pass.

    Returns
    -------
    (n, ...) ndarray
        The filtered samples, float, in the unit and shape of ``x`` (a copy when unchanged).

    References
    ----------
    .. [1] D. A. Winter, *Biomechanics and Motor Control of Human Movement*, 2009, sec. 3.4.
    """
    x = np.asarray(x, dtype=float)
    if cutoff_hz <= 0 or cutoff_hz >= rate_hz / 2 or len(x) < 2:
        return x.copy()
    sos = _design(order, cutoff_hz / (rate_hz / 2)).copy()     # scipy's filter wants it writable; the cache's stays as made
    pad = 3 * (2 * len(sos) + 1)
    flat = x.reshape(len(x), -1)
    out = flat.copy()
    ok = np.isfinite(flat)
    whole = ok.all(axis=0)
    if len(flat) > pad and whole.any():       # the gap-free columns in one call
        out[:, whole] = sosfiltfilt(sos, flat[:, whole], axis=0)
    for col in np.flatnonzero(~whole):
        f = ok[:, col]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], f.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a > pad:
                out[a:b, col] = sosfiltfilt(sos, flat[a:b, col])
    return out.reshape(x.shape)


def rate_limit(x: np.ndarray, dt: float, vmax: float) -> np.ndarray:
    """x with no step faster than vmax per second, centred on the original.

    The mean of x limited running forward (each sample within vmax dt of its predecessor, which
    lags) and running backward (which leads), so the limited curve is centred on the original.
    Sequential by nature: a loop over samples, on Python floats (numpy's per-sample call costs
    ten times the arithmetic).

    Parameters
    ----------
    x : (n,) array_like
        Samples, any unit.
    dt : float
        Sampling interval, s.
    vmax : float
        The largest rate of change (positive), units of x per s.

    Returns
    -------
    (n,) ndarray
        The rate-limited samples, float, in the unit of ``x``.
    """
    s = float(vmax) * dt
    out = []
    for samples in (np.asarray(x, float).tolist(), np.asarray(x, float)[::-1].tolist()):
        for i in range(1, len(samples)):
            d = samples[i] - samples[i - 1]
            samples[i] = samples[i - 1] + (s if d > s else -s if d < -s else d)
        out.append(samples)
    return 0.5 * (np.array(out[0]) + np.array(out[1][::-1]))


def envelope(x: np.ndarray, w: int) -> np.ndarray:
    """A smooth upper envelope of x.

    Its running maximum over w samples either side, smoothed by a Gaussian of w / 2 samples
    (standard deviation; no corners, so no jerk where it is added to a path); at least 0.95 x
    wherever x was.

    Parameters
    ----------
    x : (n,) ndarray
        Samples, any unit.
    w : int
        Half-width of the running maximum, samples (an integer, at least 1; less counts as 1).

    Returns
    -------
    (n,) ndarray
        The envelope, in the unit of ``x``.
    """
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d
    w = max(1, w)
    return gaussian_filter1d(maximum_filter1d(x, size=2 * w + 1, mode="nearest"), w / 2, mode="nearest")
