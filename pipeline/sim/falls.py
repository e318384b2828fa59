"""Why a simulated walk fell: of the known causes present in the half second before the fall,
the one that began first, per physics step (pure: arrays in, a cause out).

The causes, each judged on the feet the plan has down (``stance``) or on every joint:

- ``foot_slip``: a planted sole's midpoint drifted horizontally more than SLIP_MM from where the
  plan moves it, since its stance began;
- ``sole_tipping``: a planted sole's heel or toe rose more than LIFT_MM over the plan (or the
  floor, where the plan puts it below) while the other end stayed down (the foot rolled about its
  toe or heel edge), or both rose (the sole off the floor);
- ``foot_through_floor``: a planted sole point sank more than SINK_MM below the plan and the floor;
- ``stance_above_floor``: a planted sole point sank more than SINK_MM below the plan, down to the
  floor: the plan holds a stance foot in the air, and the body drops onto it;
- ``torque_limit``: a joint held its effort limit for SATURATED_S;
- ``tracking_error``: a joint lagged its plan by more than TRACK_RAD;
- ``zmp_outside_sole``: the plan's ZMP lay more than ZMP_OUT_MM outside the simulated soles of
  the feet down (what the plan asks of the ground, the ground could not give).

A fall with none of these in its last half second is ``unknown``: the body tipped as a whole.
"""
from __future__ import annotations

import numpy as np

SLIP_MM = 20.0
LIFT_MM = 15.0
SINK_MM = 10.0
SATURATED_S = 0.02
TRACK_RAD = 0.2
ZMP_OUT_MM = 10.0
WINDOW_S = 0.5


def since_start(x: np.ndarray, stance: np.ndarray) -> np.ndarray:
    """x (n, k) minus its value at the start of each run of ``stance`` (n,) (NaN outside)."""
    start = np.flatnonzero(stance & ~np.r_[False, stance[:-1]])
    idx = np.maximum.accumulate(np.where(np.isin(np.arange(len(stance)), start), np.arange(len(stance)), 0))
    out = x - x[idx]
    out[~stance] = np.nan
    return out


def slipped(sim_mid: np.ndarray, plan_mid: np.ndarray, stance: np.ndarray) -> np.ndarray:
    """(n,) bool: the sole's midpoint (n, 2) drifted from the plan's motion of it over SLIP_MM."""
    d = since_start(sim_mid, stance) - since_start(plan_mid, stance)
    return np.nan_to_num(1e3 * np.linalg.norm(d, axis=1)) > SLIP_MM


def tipping(heel_rise: np.ndarray, toe_rise: np.ndarray, stance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((n,) bool, (n,) what: "toe edge", "heel edge" or "off the floor"): a planted sole
    rolling about its toe (the heel up) or its heel (the toe up), or up whole (the heel and toe
    sites lie on the sole's centre line: a roll about a side edge shows as neither, or as
    both), from each end's rise (m) over where it should be (pipeline.sim.falls.rise)."""
    up_h, up_t = stance & (1e3 * heel_rise > LIFT_MM), stance & (1e3 * toe_rise > LIFT_MM)
    what = np.where(up_h & up_t, "off the floor", np.where(up_h, "toe edge", "heel edge"))
    return up_h | up_t, what


def rise(sim_z: np.ndarray, plan_z: np.ndarray, floor_z: float) -> np.ndarray:
    """(n,) m a sole point stands above where it should: the plan, or the floor where the plan
    puts it below the floor (the ground holds it up: no tipping)."""
    return sim_z - np.maximum(plan_z, floor_z)


def sinking(sim_z: np.ndarray, plan_z: np.ndarray, floor_z: float, stance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((n,) bool, (n,) cause): a planted sole's lowest point (sim_z, plan_z: its heel and toe,
    (n, 2)) more than SINK_MM below the plan: ``foot_through_floor`` where it is below the floor
    too, else ``stance_above_floor`` (the plan holds the foot in the air)."""
    sink = 1e3 * (plan_z - sim_z).max(axis=1) > SINK_MM
    through = 1e3 * (floor_z - sim_z.min(axis=1)) > SINK_MM
    return stance & sink, np.where(through, "foot_through_floor", "stance_above_floor")


def outside(point: np.ndarray, heel: dict, toe: dict, half_width: float, down: dict) -> np.ndarray:
    """(n,) distance m of ``point`` (n, 2) outside the soles of the feet down (the convex hull
    of their rectangles, heel to toe, ``half_width`` either side); NaN with no foot down."""
    from scipy.spatial import ConvexHull, QhullError
    n = len(point)
    out = np.full(n, np.nan)
    for k in range(n):
        corners = []
        for s, is_down in down.items():
            if not is_down[k] or np.isnan(heel[s][k, 0]):
                continue
            h, t = heel[s][k, :2], toe[s][k, :2]
            d = t - h
            side = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9) * half_width
            corners += [h + side, h - side, t + side, t - side]
        if corners and not np.isnan(point[k]).any():
            out[k] = _outside_polygon(point[k], np.array(corners), ConvexHull, QhullError)
    return out


def _outside_polygon(p: np.ndarray, corners: np.ndarray, hull_of, degenerate) -> float:
    """Distance of p outside the convex hull of ``corners`` (0 inside): to its nearest edge."""
    try:
        hull = hull_of(corners)
    except degenerate:                  # the corners on a line or a point (a foot seen end on)
        return float(np.min(np.linalg.norm(corners - p, axis=1)))
    if np.all(hull.equations[:, :2] @ p + hull.equations[:, 2] <= 0):
        return 0.0
    a = corners[hull.vertices]
    b = np.roll(a, -1, axis=0)
    ab = b - a
    u = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0, 1)
    return float(np.min(np.linalg.norm(a + u[:, None] * ab - p, axis=1)))


def held(flag: np.ndarray, steps: int) -> np.ndarray:
    """(n, ...) bool: ``flag`` (n, ...) has been true for the last ``steps`` samples (along axis 0)."""
    c = np.cumsum(flag, axis=0)
    run = c - np.maximum.accumulate(np.where(flag, 0, c), axis=0)
    return run >= steps


def first_cause(fell_at: float | None, triggers: dict) -> tuple:
    """(cause, onset s, where) of the trigger present in the WINDOW_S before ``fell_at`` that
    began first (its onset: the start of its run of True, which may precede the window).
    ``triggers``: [(cause, where, times (n,) s, flag (n,) bool[, since (n,) bool])]; a cause
    or where may be an (n,) array, read when it first hits in the window; ``since``: the
    condition whose run start is the onset (a joint at its limit from when it reached it, not
    from when that had lasted). (None, None, None) with no fall."""
    if fell_at is None:
        return None, None, None
    best = ("unknown", None, None)
    for cause, where, ts, flag, *since in triggers:
        hit = np.flatnonzero(flag & (ts >= fell_at - WINDOW_S) & (ts <= fell_at))
        if not len(hit):
            continue
        run = since[0] if since else flag
        before = np.flatnonzero(~run[:hit[0]])
        k = before[-1] + 1 if len(before) else 0
        pick = lambda v: v[hit[0]] if isinstance(v, np.ndarray) else v  # noqa: E731
        if best[1] is None or ts[k] < best[1]:
            best = (str(pick(cause)), float(ts[k]), None if pick(where) is None else str(pick(where)))
    return best
