"""Force-plate wrenches from analog channels: plate types 1-4 of the C3D guide.

Pure functions of arrays. Conventions (C3D guide ch. 6 "Force platforms"; the same as
ezc3d and OpenSim's C3DFileAdapter, against whose output this is tested):

- plate frame from FORCE_PLATFORM:CORNERS (lab frame): x = c1 - c2, y = c1 - c4,
  z = x X y (pointing down, into the plate);
- FORCE_PLATFORM:ORIGIN is the vector from the centre of the working surface to the
  transducer origin, in the plate frame, so its z is positive (the origin lies below the
  surface); files that store it with the opposite sign are read as if positive;
- channels give the **ground reaction on the subject** in the plate frame: with z pointing
  down, a subject's weight reads as a negative Fz (as Vicon, AMTI and Kistler record it, and
  as ezc3d and OpenSim read it). A plate whose normal force reads positive under load has
  the opposite polarity and is inverted (see :func:`polarity_inverted`).

All lengths in metres, forces N, moments N m.
"""
from __future__ import annotations

import numpy as np

SUPPORTED_TYPES = (1, 2, 3, 4)
CHANNELS_PER_TYPE = {1: 6, 2: 6, 3: 8, 4: 6}


def plate_frame(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation plate->lab (3x3, columns are the plate axes in the lab) and the lab position
    of the centre of the working surface, from the four corners (4x3, m)."""
    c = np.asarray(corners, dtype=float)
    x = c[0] - c[1]
    y = c[0] - c[3]
    z = np.cross(x, y)
    y = np.cross(z, x)
    axes = np.column_stack([x, y, z])
    norms = np.linalg.norm(axes, axis=0)
    if not np.all(np.isfinite(norms) & (norms > 1e-9)):
        raise ValueError("CORNERS do not span a plane")
    return axes / norms, c.mean(axis=0)


def calibration_matrix(cal_param: np.ndarray, plate: int) -> np.ndarray:
    """Plate ``plate``'s (0-based) 6x6 matrix, output = matrix @ channels, from
    FORCE_PLATFORM:CAL_MATRIX as the c3d package returns it (dimensions reversed).

    The parameter stores each plate's matrix column by column (C3D guide, type 4), so the
    reversed array holds it indexed (channel, output): the transpose is the map.
    """
    return np.asarray(cal_param, dtype=float).reshape(-1, 6, 6)[plate].T


def plate_wrench(plate_type: int, channels: np.ndarray, origin: np.ndarray,
                 cal_matrix: np.ndarray | None = None, length_scale: float = 1.0,
                 cop_scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Force and moment about the centre of the working surface, in the plate frame.

    Parameters
    ----------
    plate_type : 1, 2, 3 or 4.
    channels : (n, k) analog samples of the plate's channels in FORCE_PLATFORM:CHANNEL order,
        forces in N, moments in N·(length unit of ``origin``/``length_scale``).
    origin : FORCE_PLATFORM:ORIGIN, m (type 3: a, b, az0 of the Kistler sensor layout).
    cal_matrix : 6x6 calibration matrix for type 4, output = cal_matrix @ channels
        (see :func:`calibration_matrix`).
    length_scale : metres per unit of the moment channels' length (0.001 for N·mm).
    cop_scale : type 1 only: metres per unit of the CoP channels (default ``length_scale``).

    Returns
    -------
    force (n, 3) N and moment (n, 3) N m, in the plate frame, about the surface centre.
    Type 1 returns the moment of the force at the given centre of pressure plus Tz.
    """
    ch = np.asarray(channels, dtype=float)
    o = np.asarray(origin, dtype=float)
    if plate_type == 1:
        f = ch[:, 0:3]
        cs = length_scale if cop_scale is None else cop_scale
        cop = np.column_stack([ch[:, 3] * cs, ch[:, 4] * cs, np.zeros(len(ch))])
        tz = np.column_stack([np.zeros(len(ch)), np.zeros(len(ch)), ch[:, 5] * length_scale])
        return f, np.cross(cop, f) + tz
    if plate_type in (2, 4):
        d = ch[:, 0:6]
        if plate_type == 4:
            if cal_matrix is None:
                raise ValueError("type-4 plate without FORCE_PLATFORM:CAL_MATRIX")
            d = d @ np.asarray(cal_matrix, dtype=float).T
        f = d[:, 0:3]
        m = d[:, 3:6] * length_scale
        r = np.array([o[0], o[1], abs(o[2])])
        # moment about the surface centre C: M_C = M_O + (O - C) x F, O - C = ORIGIN
        return f, m + np.cross(r, f)
    if plate_type == 3:
        a, b, h = abs(o[0]), abs(o[1]), abs(o[2])
        fx12, fx34, fy14, fy23, fz1, fz2, fz3, fz4 = ch[:, :8].T
        f = np.column_stack([fx12 + fx34, fy14 + fy23, fz1 + fz2 + fz3 + fz4])
        # Kistler sensor layout: moments about the plate centre in the sensor plane
        m = np.column_stack([b * (fz1 + fz2 - fz3 - fz4),
                             a * (-fz1 + fz2 + fz3 - fz4),
                             b * (fx34 - fx12) + a * (fy14 - fy23)])
        # the sensor plane lies h below the surface
        return f, m + np.cross(np.array([0.0, 0.0, h]), f)
    raise ValueError(f"force plate type {plate_type} is not supported (types 1-4 are)")


def centre_of_pressure(force: np.ndarray, moment: np.ndarray, fz_min: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """Centre of pressure on the surface (plate frame, relative to the surface centre, m)
    and free moment about the plate normal (N m), from the wrench about the surface centre.

    NaN where |Fz| < fz_min (N): an unloaded plate's CoP is noise.
    """
    f = np.asarray(force, dtype=float)
    m = np.asarray(moment, dtype=float)
    fz = f[:, 2]
    loaded = np.abs(fz) >= fz_min
    with np.errstate(divide="ignore", invalid="ignore"):
        px = np.where(loaded, -m[:, 1] / fz, np.nan)
        py = np.where(loaded, m[:, 0] / fz, np.nan)
    cop = np.column_stack([px, py, np.zeros(len(f))])
    cop[~loaded, 2] = np.nan
    tz = m[:, 2] - (cop[:, 0] * f[:, 1] - cop[:, 1] * f[:, 0])
    return cop, tz


def zero_offsets(channels: np.ndarray, samples: slice | None) -> np.ndarray:
    """Subtract each channel's mean over ``samples`` (the unloaded baseline)."""
    if samples is None:
        return channels
    base = channels[samples]
    if len(base) == 0:
        return channels
    return channels - np.nanmean(base, axis=0)


LOAD_SPREAD_N = 100.0     # a foot on the plate changes its normal force by more than this
EXTREME_SHARE = 0.02      # an unloaded level has (almost) no window beyond it on the unloaded side
QUIET_SD_N = 5.0          # an empty plate's noise; a walking foot moves the force far more in 50 ms


def unloaded_window(fz: np.ndarray, width: int) -> tuple[slice | None, float, float]:
    """The quietest window of a plate's normal force ``fz`` (samples,) N in which nothing stands
    on it, its mean level (N) and how far the signal strays from that level (N).

    Windows of ``width`` samples (half overlapping) are ranked by their standard deviation; the
    first whose mean lies at one extreme of all the windows' means (fewer than EXTREME_SHARE of
    them beyond it by more than the noise) is taken: a foot only ever pushes the force one way
    from its unloaded level, so a quiet window with loaded windows on both sides is a subject
    standing still, not an empty plate; and it must be as quiet as an empty plate (QUIET_SD_N, or
    2 % of the spread). Returns (None, nan, nan) when there is no such window.
    The caller decides whether the level is an offset (it is when the plate is loaded elsewhere:
    spread > LOAD_SPREAD_N)."""
    fz = np.asarray(fz, dtype=float)
    width = max(2, int(width))
    if len(fz) < 2 * width or not np.isfinite(fz).any():
        return None, float("nan"), float("nan")
    step = max(1, width // 2)
    starts = np.arange(0, len(fz) - width + 1, step)
    W = np.lib.stride_tricks.sliding_window_view(fz, width)[starts]
    mean, sd = np.nanmean(W, axis=1), np.nanstd(W, axis=1)
    ok = np.isfinite(mean) & np.isfinite(sd)
    if not ok.any():
        return None, float("nan"), float("nan")
    for k in np.argsort(np.where(ok, sd, np.inf))[: max(5, len(starts) // 10)]:
        tol = max(5.0 * sd[k], 1.0)
        above, below = np.mean(mean[ok] > mean[k] + tol), np.mean(mean[ok] < mean[k] - tol)
        spread = float(np.nanmax(np.abs(mean[ok] - mean[k])))
        # quiet as an empty plate is, not the trough of a foot's push (a single-belt treadmill)
        if min(above, below) < EXTREME_SHARE and sd[k] <= max(QUIET_SD_N, 0.02 * spread):
            return slice(int(starts[k]), int(starts[k]) + width), float(mean[k]), spread
    return None, float("nan"), float("nan")


def to_point_rate(x: np.ndarray, per_frame: int) -> np.ndarray:
    """Resample analog-rate samples (n_frames * per_frame, k) to the point rate.

    A centred moving average of ``per_frame`` samples (anti-aliasing without lag), read at
    each frame's first analog sample, which is the sample taken at the frame's time.
    """
    x = np.asarray(x, dtype=float)
    if per_frame <= 1:
        return x.copy()
    k = per_frame
    pad_lo, pad_hi = k // 2, k - 1 - k // 2
    xp = np.concatenate([np.repeat(x[:1], pad_lo, axis=0), x, np.repeat(x[-1:], pad_hi, axis=0)])
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), xp]), axis=0)
    mean = (c[k:] - c[:-k]) / k
    return mean[::k]


def polarity_inverted(force_plate: np.ndarray, fz_min: float = 20.0) -> bool:
    """True when the plate-frame normal force is positive (pointing into the plate) under
    load, i.e. the channels hold the force on the plate instead of the reaction.

    Judged on the samples above half the peak load, and only when the peak is a real load
    (at least 5x the CoP threshold and 100 N), so noise and offsets cannot decide it.
    """
    fz = np.asarray(force_plate, dtype=float)[:, 2]
    if not np.isfinite(fz).any():
        return False
    peak = np.nanmax(np.abs(fz))
    if peak < max(5 * fz_min, 100.0):
        return False
    loaded = np.abs(fz) >= 0.5 * peak
    return bool(loaded.any() and np.median(fz[loaded]) > 0)


def lab_wrench(force_plate: np.ndarray, moment_plate: np.ndarray, R: np.ndarray, centre: np.ndarray,
               fz_min: float = 20.0) -> dict[str, np.ndarray]:
    """Ground reaction on the subject in the lab frame.

    Returns a dict of (n, 3) arrays: ``force`` N, ``moment`` N m about the surface centre,
    ``cop`` m (lab), and ``free_moment`` (n,) N m about the plate normal (positive about
    the lab's upward normal).
    """
    cop_p, tz = centre_of_pressure(force_plate, moment_plate, fz_min)
    f_lab = force_plate @ R.T
    m_lab = moment_plate @ R.T
    cop_lab = cop_p @ R.T + centre
    # Tz acts along the plate normal; report its component on the lab's vertical axis
    return {"force": f_lab, "moment": m_lab, "cop": cop_lab, "free_moment": tz * R[2, 2]}
