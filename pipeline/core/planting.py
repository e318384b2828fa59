"""Planted feet: each stance foot fixed on one floor plane, each swing foot clearing it. Pure.

A measured stance foot is not still: skin markers move, the fit is rigid, and the inverse
kinematics spreads the residual over the chain, so a captured stance foot slides, sinks and
floats by centimetres. A physics replay reads that as slipping, tipping or a stance held in
the air (pipeline/sim/falls.py: the fall census of issue 28). Here every stance becomes a
footprint: the sole flat (no roll), where the foot was at its flattest sample of that stance,
turned as it was, at the stance's floor height (the grounds of a level walk are one floor,
``floor_levels``). Within the stance the foot only rolls about an edge of that footprint:

- the digital human (``human_feet``): from heel strike, toes up, on its heel edge to foot flat,
  and from heel-off on its toe edge to toe off, by the measured pitch less HEEL_OFF_RAD (on a
  level walk, less TOE_OFF_RAD from heel-off: held flat on its forefoot; the clip to flat
  rounded, ``EASE_RAD``, so that no joint acceleration jumps); its centre of
  pressure, rolling from heel to toe over the stance (``ROLL``), reaches the edge before the
  foot leaves its flat and leaves it after the foot is flat again (over EDGE_EASE of the
  stance), so that the target ZMP is on the support whenever a foot is on an edge;
- a robot (``robot_feet``, the retarget's rules, pipeline/core/retargeting.py): flat from landing, and
  from heel-off it pivots about its toe joint by the human foot's rise. On a stair, its
  footprints at different levels are moved apart across their soles (``apart``: a robot's
  foot larger than the scaled person's would put one tread over another), and mid-swing its
  sole clears the tread it leaves or lands on (``over_treads``).

Swings keep the measured (or scaled) path, blended from where the foot left to where it lands,
positions and velocities matched at both ends (``swing``), and lifted to clear the floor.
The soles are the biped's sole rectangles (``Biped.sole``), which are also the physics
replay's sole boxes (pipeline/sim/mjcf.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.body import sides
from pipeline.core import biped as bp
from pipeline.core import filters, stabilize

LEVEL_M = 0.01            # consecutive grounds within this (robot scale) are one floor
HUMAN_LEVEL_M = 0.03      # a person's: a stair's rise is 0.1 m or more, a lab floor's unevenness a few mm
ONE_FLOOR_M = 0.08        # grounds of a whole walk within this of each other are one floor (a tilted lab)
TOE_INSIDE = 0.25         # a pivoting robot foot's centre of pressure at least this far along its toe link
SWING_CLEARANCE_M = 0.01  # a swinging sole's least height over the floor mid-swing (less near its ends)
BLEND = 0.3               # of a swing: how long its velocity is matched to the planted foot's at each end
HEEL_OFF_RAD = np.radians(2.0)   # a human foot's pitch past its flat before it rolls (a rigid sole's noise)
# On a level walk the foot stays flat until its measured pitch has risen this far past its flat:
# the rigid sole ends at the toe marker (the second metatarsal head), so it has no toes to
# stand on while the heel rises; held flat, its front keeps the support a foot has on its
# forefoot and toes (issue 28's 15 captured walks as make bench builds them: 10 stand at 2 deg,
# 13 at 6, 14 at 10, 12 and 20; the pelvis comes down 5-10 mm more for the leg's reach). A
# stair keeps HEEL_OFF_RAD: stepping down, the trailing heel's rise is how the leg reaches.
TOE_OFF_RAD = np.radians(10.0)
EASE_RAD = np.radians(1.5)       # the softness of the human foot's clip to flat
ROLL = (0.2, 0.9)         # a flat human stance's centre of pressure from heel (0) to toe (1), strike to off
EDGE_EASE = 0.2           # of a stance: how long its centre of pressure takes to reach or leave an edge
LIFT_M = 0.02             # a measured human sole whose lowest point is this far over its floor is off it
OVERLAP = 2               # frames: the least double support a stance ended by LIFT_M keeps
# (fractions of a swing or a stance, not seconds: a walk carried to another body by dynamic
# similarity, pipeline/retime.to_body, keeps its shape)


@dataclass
class Feet:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """Each foot over a walk, planted on its footprints or swinging.

    For each foot: its frame, whether it is down, on its toe or planted, the floor under it and
    where its centre of pressure is (lengths in m, angles in rad).

    Parameters
    ----------
    rows : dict
        Side -> (n, 5) ndarray, the foot frames x, y, z (m), yaw and pitch (rad, toes down +).
    down : dict
        Side -> (n,) bool ndarray, the foot down.
    heel_off : dict
        Side -> (n,) bool ndarray, the foot on its toe edge (or toe link).
    toe : dict
        Side -> (n,) ndarray, the toe joint angle, rad (zero without a toe joint).
    planted : dict
        Side -> (n, 4) ndarray, x, y, z (m) and yaw (rad) of the current (or last) footprint.
    ground : dict
        Side -> (n,) ndarray, the floor height under the foot, m: its footprint's; in swing, the
        lower of the footprint it left and the one it lands on.
    roll : dict
        Side -> (n,) ndarray, the centre of pressure along the sole, 0 heel ... 1 toe
        (dimensionless).
    footprints : list
        (side, x, y, z, yaw) of each footprint (m, rad), in order of landing.
    toe_clamps : int, default 0
        How many samples of a robot foot's pivot about its toe joint were clipped to the mapping's
        ``toe_max_rad`` (``robot_feet``; 0 for the digital human).
    heel_on : dict, optional
        Side -> (n,) bool ndarray, the foot on its heel edge (a human's strike); empty from ``robot_feet``.
    """
    rows: dict            # side -> (n, 5) the foot frames x, y, z, yaw, pitch (toes down +)
    down: dict            # side -> (n,) bool
    heel_off: dict        # side -> (n,) bool: on its toe edge (or toe link)
    toe: dict             # side -> (n,) toe joint angle, rad (zero without a toe joint)
    planted: dict         # side -> (n, 4) x, y, z, yaw of the current (or last) footprint
    ground: dict          # side -> (n,) floor height under the foot (its footprint's; in swing the lower)
    roll: dict            # side -> (n,) centre of pressure along the sole, 0 heel ... 1 toe
    footprints: list      # (side, x, y, z, yaw) in order of landing
    toe_clamps: int = 0
    heel_on: dict = field(default_factory=dict)   # side -> (n,) bool: on its heel edge (a human's strike)


def floor_levels(z: list[float], level_m: float = LEVEL_M, one_floor_m: float | None = None) -> list[float]:
    """Floor heights of stances from their lowest sole points.

    Grounds all within ``one_floor_m`` of each other are one floor, at their median (a level
    walk, or a lab whose floor is a little tilted); else a ground within ``level_m`` of the
    current level is that level (one floor, not steps of mm), and one farther from it is a new
    level.

    Parameters
    ----------
    z : list of float
        The lowest sole point of each stance, m, in the order the stances begin.
    level_m : float, default LEVEL_M
        How near the current level a ground is on it, m.
    one_floor_m : float or None, default None
        How near each other all the grounds of a walk are one floor, m (None: no such test).

    Returns
    -------
    list of float
        The floor height of each stance, m, in the order of ``z``.
    """
    if one_floor_m is not None and z and max(z) - min(z) <= one_floor_m:
        return [float(np.median(z))] * len(z)
    out, level = [], None
    for v in z:
        level = v if level is None or abs(v - level) > level_m else level
        out.append(level)
    return out


def pivot_rows(row: np.ndarray, P: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Foot frame rows of flat rows pitched about a point of the footstep frame.

    The rows are pitched by ``theta`` (toes down +) about the point ``P`` of the footstep frame
    (a heel edge, a toe edge or a toe joint) instead of about the frame's origin, so that ``P``
    stays where it was.

    Parameters
    ----------
    row : (k, 5) ndarray
        Flat foot frame rows x, y, z (m), yaw, pitch (rad); their pitch is replaced by ``theta``.
    P : (3,) ndarray
        The point to pitch about, in the footstep frame, m.
    theta : (k,) ndarray
        Each row's pitch, rad, toes down +.

    Returns
    -------
    (k, 5) ndarray
        The pitched foot frame rows x, y, z (m), yaw, pitch (rad).
    """
    c, s = np.cos(theta), np.sin(theta)
    dx, dz = P[0] - (c * P[0] + s * P[2]), P[2] - (-s * P[0] + c * P[2])
    out = row.copy()
    out[:, 0] += np.cos(row[:, 3]) * dx
    out[:, 1] += np.sin(row[:, 3]) * dx
    out[:, 2] += dz
    out[:, 4] = theta
    return out


def toe_pivot(rb: bp.Biped, k: int, s: str) -> np.ndarray:
    """The toe joint of a leg in its footstep frame.

    A foot without a toe joint gives its tip instead: the sole's toe x, on the sole (y = z = 0).

    Parameters
    ----------
    rb : Biped
        The biped (a robot, or the digital human).
    k : int
        The leg: its index in sides.LETTERS (0 left, 1 right).
    s : str
        The leg's side, "l" or "r".

    Returns
    -------
    (3,) ndarray
        The toe joint (or the tip) in the footstep frame, m.
    """
    if rb.legs.parent.size > bp.CHAIN:
        return (rb.ankle_in_step[s] @ np.r_[rb.legs.M[k, bp.CHAIN, :3, 3], 1.0])[:3]
    return np.array([rb.sole[s][1, 0], 0.0, 0.0])


def swings(stances: list, n: int) -> list:
    """The swings around and between the stances of one foot.

    Parameters
    ----------
    stances : list of tuple of int
        The foot's stances, [(first, end)) sample ranges in order (``biped.stances``); at least
        one.
    n : int
        The walk's number of samples.

    Returns
    -------
    list of tuple of int
        [(first, end)) sample ranges of the swings (before the first stance, between stances and
        after the last), empty ones left out.
    """
    bounds = [(0, stances[0][0])] + [(stances[j][1], stances[j + 1][0]) for j in range(len(stances) - 1)] \
        + [(stances[-1][1], n)]
    return [(a, e) for a, e in bounds if e > a]


def swing_phase(a: int, e: int, n: int) -> np.ndarray:
    """Where each sample of a swing is between the frames down around it, 0 ... 1.

    Parameters
    ----------
    a : int
        The swing's first sample.
    e : int
        Its end: the first sample after it.
    n : int
        The walk's number of samples.

    Returns
    -------
    (e - a,) ndarray
        Where each sample of the swing [a, e) is between the last frame down before it and the
        first after it, 0 ... 1 (dimensionless; a swing at an end of the walk: over its own
        samples).
    """
    last, nxt = a - 1, e
    span = (nxt - last) if last >= 0 and nxt < n else max(e - a, 1)
    return (np.arange(a, e) - (last if last >= 0 else a - 1)) / span


def smoothstep(x: np.ndarray) -> np.ndarray:
    """The smoothstep 3 x^2 - 2 x^3: 0 to 1 over x in [0, 1], with zero slope at both ends.

    Parameters
    ----------
    x : ndarray
        Values in [0, 1], any shape (dimensionless).

    Returns
    -------
    ndarray
        3 x^2 - 2 x^3, in the shape of ``x``.
    """
    return 3 * x ** 2 - 2 * x ** 3


def swing(rows: np.ndarray, mapped: np.ndarray, a: int, e: int) -> np.ndarray:
    """The foot rows of a swing: the mapped path, blended from where the foot left to where it lands.

    The mapped path plus a correction that takes the planted rows' offset from it at the frame
    before ``a`` to the one at ``e`` (smoothstep; at an end of the walk, the other end's offset),
    and matches their velocities within BLEND of the swing at each end (cubic Hermite), so that
    the foot leaves and lands moving as planted.

    Parameters
    ----------
    rows : (n, k) ndarray
        The foot's rows over the whole walk, planted at its stances (k = 5: x, y, z in m, yaw and
        pitch in rad).
    mapped : (n, k) ndarray
        The foot's mapped path over the whole walk (the measured or scaled foot), in the columns
        of ``rows``.
    a : int
        The swing's first sample.
    e : int
        Its end: the first sample after it.

    Returns
    -------
    (e - a, k) ndarray
        The foot rows of the swing [a, e), in the columns of ``rows``.
    """
    n = len(rows)
    last, nxt = a - 1, e
    # a swing the walk begins or ends in keeps the offset of its planted end: taken back to the
    # mapped path, a foot lifting in the walk's last frames would jump there
    d0 = rows[last] - mapped[last] if last >= 0 else rows[nxt] - mapped[nxt]
    d1 = rows[nxt] - mapped[nxt] if nxt < n else d0
    span = (nxt - last) if last >= 0 and nxt < n else max(e - a, 1)
    i = np.arange(a, e)
    u = swing_phase(a, e, n)[:, None]
    w = smoothstep(u)
    v0 = (rows[last] - rows[last - 1]) - (mapped[last + 1] - mapped[last]) if 1 <= last < n - 1 else 0 * d0
    v1 = (rows[nxt + 1] - rows[nxt]) - (mapped[nxt] - mapped[nxt - 1]) if 1 <= nxt < n - 1 else 0 * d1
    W = max(2.0, BLEND * span)
    u0 = np.clip((i - last) / W, 0, 1)[:, None]
    u1 = np.clip((nxt - i) / W, 0, 1)[:, None]
    h = lambda x: x ** 3 - 2 * x ** 2 + x        # noqa: E731 - Hermite's h10: 0 at both ends, slope 1 then 0
    return mapped[a:e] + (1 - w) * d0 + w * d1 + W * (h(u0) * v0 - h(u1) * v1)


def clear(rows: np.ndarray, low: np.ndarray, ground: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Rows of a swing lifted so that its lowest sole point clears the floor mid-swing.

    The lowest sole point ``low`` clears ``ground`` by SWING_CLEARANCE_M mid-swing (between the
    swing's first and last sixth; the clearance asked for falls as sin(pi u) toward its ends), by
    a smooth bump sin(pi u)^2 (zero slope at both ends).

    Parameters
    ----------
    rows : (k, 5) ndarray
        The swing's foot rows x, y, z (m), yaw, pitch (rad).
    low : (k,) ndarray
        The swinging sole's lowest point, m.
    ground : (k,) ndarray
        The floor height under the swing, m.
    u : (k,) ndarray
        Where each sample is in the swing, 0 ... 1 (``swing_phase``).

    Returns
    -------
    (k, 5) ndarray
        The rows raised in z by the bump, scaled to the largest need mid-swing (a copy); ``rows``
        itself where they need no lift.
    """
    need = np.clip(ground + SWING_CLEARANCE_M * np.sin(np.pi * u) - low, 0.0, None)
    bump = np.sin(np.pi * u) ** 2
    mid = bump >= 0.25        # near its ends a swing is near the floor by nature: lifted less
    if not need[mid].any():
        return rows
    out = rows.copy()
    out[:, 2] += (need[mid] / bump[mid]).max() * bump
    return out


APPROACH_SLOPE = 0.15    # a robot's swinging sole: at least this x its horizontal distance from the nearer footprint


def approach(rows: np.ndarray, low: np.ndarray, ground: np.ndarray, far: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Rows of a robot's swing lifted so that it comes down onto its footprint from above.

    Its lowest sole point ``low`` is at least APPROACH_SLOPE x ``far`` over ``ground``: it comes
    down onto its footprint from above instead of skimming the floor toward it (an open-loop
    replay's swing lags by centimetres and catches the floor short). The lift is the need's
    smoothed envelope (over a tenth of the swing's samples), eased to zero at both ends
    (``lift_by``).

    Parameters
    ----------
    rows : (k, 5) ndarray
        The swing's foot rows x, y, z (m), yaw, pitch (rad).
    low : (k,) ndarray
        The swinging sole's lowest point, m.
    ground : (k,) ndarray
        The floor height under the swing, m.
    far : (k,) ndarray
        The swinging foot's horizontal distance from the footprint it left or lands on (the
        nearer), m.
    u : (k,) ndarray
        Where each sample is in the swing, 0 ... 1 (``swing_phase``).

    Returns
    -------
    (k, 5) ndarray
        The lifted rows (``rows`` itself where they need no lift).
    """
    return lift_by(rows, np.clip(ground + APPROACH_SLOPE * far - low, 0.0, None), len(rows) // 10, u)


def lift_by(rows: np.ndarray, need: np.ndarray, w: int, u: np.ndarray) -> np.ndarray:
    """Rows of a swing raised by a need: its smoothed envelope, eased to zero at both ends.

    The rows rise by the need's smoothed envelope (``filters.envelope`` over ``w`` samples, with
    10 % in hand for the smoothing), eased to zero at both ends (``eased_ends``). A need that is
    zero everywhere leaves the rows as they are.

    Parameters
    ----------
    rows : (k, 5) ndarray
        The swing's foot rows x, y, z (m), yaw, pitch (rad).
    need : (k,) ndarray
        How far each sample must rise, m.
    w : int
        The envelope's width, samples (``filters.envelope``).
    u : (k,) ndarray
        Where each sample is in the swing, 0 ... 1 (``swing_phase``).

    Returns
    -------
    (k, 5) ndarray
        The raised rows (a copy); ``rows`` itself where the need is zero everywhere.
    """
    if not need.any():
        return rows
    out = rows.copy()
    out[:, 2] += 1.1 * filters.envelope(need, w) * eased_ends(u)
    return out


def eased_ends(u: np.ndarray) -> np.ndarray:
    """A lift's weight over a swing: 0 at both ends, 1 in its middle.

    The weight is 1 from 15 % into the swing to 15 % before its end, smoothstep between (the
    foot leaves and lands as planted).

    Parameters
    ----------
    u : (k,) ndarray
        Where each sample is in the swing, 0 ... 1 (``swing_phase``).

    Returns
    -------
    (k,) ndarray
        The weight of each sample, 0 ... 1 (dimensionless).
    """
    return smoothstep(np.clip(np.minimum(u, 1 - u) / 0.15, 0.0, 1.0))


# of a swing, how far the lift over a tread spreads either side of where it is needed: a
# robot's heel must rise 0.1-0.15 m over a scaled stair's tread, and lifted as sharply as the
# approach (a tenth) its knee turns at 1.7x its speed limit (a fifth: 1.05x; the shipped stair
# descent, slowed at most 1.5 sqrt(k))
TREAD_LIFT_SPREAD = 0.2


def over_treads(rows: np.ndarray, points: np.ndarray, treads: list, half_width: float, u: np.ndarray) -> np.ndarray:
    """Rows of a robot's swing lifted so that, mid-swing, its sole clears the raised treads it is over.

    Its sole points ``points`` clear by SWING_CLEARANCE_M each raised tread they are over (the
    footprint it leaves or lands on, where higher than the swing's floor). A tread is a
    footprint's sole: from its heel to its toe x in its frame, ``half_width`` either side; the
    points lie on the swinging sole's centre line, and that sole is as wide (so a point within
    twice ``half_width`` across the tread's centre line is over it). A robot's foot longer than a
    scaled stair's tread leaves it toe first, and its heel, coming down flat, would sweep through
    the tread behind it. The lift is the need's smoothed envelope (over TREAD_LIFT_SPREAD of the
    swing's samples), eased to zero at both ends (``eased_ends``: at its very ends a swing is on
    its treads).

    Parameters
    ----------
    rows : (k, 5) ndarray
        The swing's foot rows x, y, z (m), yaw, pitch (rad).
    points : (k, m, 3) ndarray
        m points on the swinging sole's centre line at each sample (``sole_line``: heel, toe joint,
        toe tip), lab x, y, z, m.
    treads : list of tuple of float
        The raised treads, each (x, y, yaw, heel x, toe x, top z): its footprint's position (m) and
        yaw (rad), its sole's heel and toe x in the footprint's frame (m) and its height (m).
    half_width : float
        The soles' half width, m.
    u : (k,) ndarray
        Where each sample is in the swing, 0 ... 1 (``swing_phase``).

    Returns
    -------
    (k, 5) ndarray
        The lifted rows (``rows`` itself where they need no lift).
    """
    need = np.zeros(len(rows))
    for x, y, yaw, hx, tx, top in treads:
        d = points[..., :2] - (x, y)
        along = d[..., 0] * np.cos(yaw) + d[..., 1] * np.sin(yaw)
        across = -d[..., 0] * np.sin(yaw) + d[..., 1] * np.cos(yaw)
        over = (along > hx) & (along < tx) & (np.abs(across) < 2 * half_width)
        need = np.maximum(need, np.where(over, top + SWING_CLEARANCE_M - points[..., 2], 0.0).max(axis=1))
    return lift_by(rows, need, int(TREAD_LIFT_SPREAD * len(rows)), u)


def _grounds(low: dict, down: dict, level_m: float, one_floor_m: float | None) -> dict:
    """side -> [floor height of each stance]: its lowest sole point, grounds made levels."""
    stance_of = {s: bp.stances(down[s]) for s in sides.LETTERS}
    order = sorted((a, s, j) for s in sides.LETTERS for j, (a, _) in enumerate(stance_of[s]))
    levels = floor_levels([float(low[s][stance_of[s][j][0]:stance_of[s][j][1]].min()) for _, s, j in order],
                          level_m, one_floor_m)
    out = {s: [0.0] * len(stance_of[s]) for s in sides.LETTERS}
    for (_, s, j), level in zip(order, levels):
        out[s][j] = level
    return out


def _flats(top: np.ndarray, pitch: np.ndarray, stances: list) -> tuple[list, list]:
    """Each stance's flattest sample (its heel and toe both lowest) and its pitch reference:
    that sample's pitch, or, where the flattest is at an end of the stance (a stance the walk
    starts or ends in, without a flat), the median of the other stances'."""
    flats = [a + int(np.argmin(top[a:b])) for a, b in stances]
    whole = [pitch[f] for (a, b), f in zip(stances, flats) if a < f < b - 1]
    refs = [pitch[f] if (a < f < b - 1 or not whole) else float(np.median(whole)) for (a, b), f in zip(stances, flats)]
    return flats, refs


def _ease(x: np.ndarray) -> np.ndarray:
    """max(x, 0) with its corner rounded over EASE_RAD: exactly 0 below 0 (the foot is flat, its
    whole sole down), quadratic up to EASE_RAD, then x - EASE_RAD / 2 (continuous slope)."""
    x = np.asarray(x, float)
    return np.where(x <= 0, 0.0, np.where(x < EASE_RAD, x ** 2 / (2 * EASE_RAD), x - EASE_RAD / 2))


def _to_edge(n: int, start: int, m: int, lin: np.ndarray, edge: float) -> np.ndarray:
    """(n,) a stance's centre of pressure: ``lin`` (0 heel ... 1 toe) up to m samples before
    ``start``, then eased (smoothstep) to ``edge`` at ``start`` and held there."""
    w = smoothstep(np.clip((np.arange(n) - (start - m)) / max(m, 1), 0.0, 1.0))
    out = (1 - w) * lin + w * edge
    out[start:] = edge
    return out


def lifted(low: dict, down: dict, grounds: dict) -> dict:
    """The feet down, each stance ended once its sole has lifted off its floor.

    Each stance ends no later than when its sole's lowest point ``low`` is last within LIFT_M of
    its floor (a late toe-off event, or markers that lift before the toes do, would keep a lifted
    foot planted and pull the leg past its reach); only the stance's last double support is
    shortened (no flight, no stance split in two), keeping its first OVERLAP frames (a resampled
    walk keeps a double support). Strikes are kept: a foot landing on a stair's edge or its
    forefoot is down before its sole is level.

    Parameters
    ----------
    low : dict
        Side -> (n,) ndarray, the sole's lowest point, m.
    down : dict
        Side -> (n,) bool ndarray, the feet down.
    grounds : dict
        Side -> list of float, the floor height of each of the foot's stances, m.

    Returns
    -------
    dict
        Side -> (n,) bool ndarray, the feet down (a copy), stances ended sooner where lifted.
    """
    out = {s: d.copy() for s, d in down.items()}
    for s in sides.LETTERS:
        other = down[bp.other_side(s)]
        for (a, e), gz in zip(bp.stances(down[s]), grounds[s]):
            # only within the stance's last double support (no flight, no split)
            near = np.flatnonzero(low[s][a:e] - gz <= LIFT_M)
            alone = np.flatnonzero(~other[a:e])
            start = max(a + near[-1] + 1 if near.size else e, a + (alone[-1] + 1 if alone.size else 0))
            out[s][start + OVERLAP:e] = False
    return out


def human_feet(b: bp.Biped, F: dict, down: dict) -> Feet:
    """The digital human's planted feet, by the module's rules, from its measured footstep frames.

    Each stance becomes a footprint on its floor, about whose heel and toe edges the foot rolls;
    each swing keeps the measured path, blended between the footprints and lifted to clear the
    floor (the module docstring has the rules). The returned ``down`` may end a stance sooner
    (``lifted``).

    Parameters
    ----------
    b : Biped
        The digital human.
    F : dict
        Side -> (n, 4, 4) ndarray, the measured footstep frames (``biped.footstep_frames``; m).
    down : dict
        Side -> (n,) bool ndarray, the feet down.

    Returns
    -------
    Feet
        The planted feet, with ``heel_on``; their ``down`` as ``lifted`` ends the stances.
    """
    n = len(down["l"])
    mapped, low, top = {}, {}, {}
    for s in sides.LETTERS:
        x = F[s][:, :3, 0]
        heel = F[s][:, :3, 3] + b.sole[s][0, 0] * x
        toe = F[s][:, :3, 3] + b.sole[s][1, 0] * x
        mapped[s] = np.column_stack([F[s][:, :3, 3], np.unwrap(np.arctan2(x[:, 1], x[:, 0])),
                                     np.arctan2(-x[:, 2], np.linalg.norm(x[:, :2], axis=1))])
        low[s], top[s] = np.minimum(heel[:, 2], toe[:, 2]), np.maximum(heel[:, 2], toe[:, 2])
    down = lifted(low, down, _grounds(low, down, HUMAN_LEVEL_M, ONE_FLOOR_M))
    grounds = _grounds(low, down, HUMAN_LEVEL_M, ONE_FLOOR_M)
    out = Feet({}, down, {}, {}, {}, {}, {}, [], heel_on={})
    level = len({g for s in sides.LETTERS for g in grounds[s]}) <= 1      # one floor: no stair
    toe_off = TOE_OFF_RAD if level else HEEL_OFF_RAD
    for s in sides.LETTERS:
        hx, tx = b.sole[s][0, 0], b.sole[s][1, 0]
        H, P = np.array([hx, 0.0, 0.0]), np.array([tx, 0.0, 0.0])
        rows = mapped[s].copy()
        pitch = mapped[s][:, 4]
        on_toe, on_heel = np.zeros(n, bool), np.zeros(n, bool)
        planted, ground, roll = np.zeros((n, 4)), np.zeros(n), np.full(n, 0.5)
        stances = bp.stances(down[s])
        flats, refs = _flats(top[s], pitch, stances)
        for (a, e), gz, flat, ref in zip(stances, grounds[s], flats, refs):
            rise = pitch[a:e] - ref
            r0 = rise[flat - a]
            fp = pivot_rows(mapped[s][flat:flat + 1], P if r0 > 0 else H, -np.atleast_1d(r0))[0]
            fp[2], fp[4] = gz, 0.0
            k = e - a
            m = max(1, int(round(EDGE_EASE * k)))
            before = np.arange(k) < flat - a
            heel = before & (rise < -HEEL_OFF_RAD)
            theta = np.where(heel, -_ease(-(rise + HEEL_OFF_RAD)), _ease(rise - np.where(before, HEEL_OFF_RAD, toe_off)))
            theta[before & ~heel & (rise < 0)] = 0.0
            tile = np.tile(fp, (k, 1))
            rows[a:e] = np.where(heel[:, None], pivot_rows(tile, H, theta), pivot_rows(tile, P, theta))
            toe_up, heel_down = ~heel & (theta > 0), heel & (theta < 0)
            on_toe[a:e], on_heel[a:e] = toe_up, heel_down
            planted[a:e], ground[a:e] = fp[:4], gz
            # the centre of pressure: on the edge the foot rolls about, reaching it before the
            # foot leaves its flat and leaving it after the foot is flat again
            lin = np.linspace(*ROLL, k) if k > 1 else np.full(1, ROLL[0])
            u = lin.copy()
            off = np.flatnonzero(toe_up & ~before)
            if off.size:
                u = _to_edge(k, int(off[0]), m, u, 1.0)
            for edge, mask in ((0.0, heel_down), (1.0, toe_up & before)):
                if mask.any():            # landed on this edge: on it, then eased back to lin
                    last = int(np.flatnonzero(mask)[-1]) + 1
                    back = _to_edge(k, k - last, m, lin[::-1], edge)[::-1]
                    u = np.where(np.arange(k) < last + m, back, u)
            roll[a:e] = u
            out.footprints.append((a, s, *fp[:4]))
        for a, e in swings(stances, n):
            rows[a:e] = swing(rows, mapped[s], a, e)
            g0 = ground[a - 1] if a > 0 else ground[e]
            ground[a:e] = min(g0, ground[e] if e < n else g0)
            planted[a:e] = planted[a - 1] if a > 0 else planted[e]
            if 0 < a and e < n:       # a swing the walk begins or ends in heads to a ground it does not show
                sp = np.sin(rows[a:e, 4])
                rows[a:e] = clear(rows[a:e], np.minimum(rows[a:e, 2] - sp * hx, rows[a:e, 2] - sp * tx), ground[a:e],
                                  swing_phase(a, e, n))
        out.rows[s], out.heel_off[s], out.heel_on[s], out.toe[s] = rows, on_toe, on_heel, np.zeros(n)
        out.planted[s], out.ground[s], out.roll[s] = planted, ground, roll
    out.footprints = [fp[1:] for fp in sorted(out.footprints)]
    return out


def sole_line(rows: np.ndarray, toe: np.ndarray, P: np.ndarray, hx: float, tx: float) -> np.ndarray:
    """A robot foot's heel, toe joint and toe tip, its toe link bent.

    The three points are on the sole's centre line; the tip is ``P[2]`` under the joint, on the
    toe link's sole.

    Parameters
    ----------
    rows : (k, 5) ndarray
        The foot frame rows x, y, z (m), yaw, pitch (rad, toes down +).
    toe : (k,) ndarray
        The toe link's bend, rad.
    P : (3,) ndarray
        The toe joint in the footstep frame, m.
    hx : float
        The heel's x in the footstep frame, m.
    tx : float
        The toe tip's x in the footstep frame, m.

    Returns
    -------
    (k, 3, 3) ndarray
        The heel, the toe joint and the toe tip at each sample, lab x, y, z, m.
    """
    c, s = np.cos(rows[:, 4]), np.sin(rows[:, 4])
    ct, st = np.cos(rows[:, 4] + toe), np.sin(rows[:, 4] + toe)
    joint_along, joint_z = P[0] * c + P[2] * s, -P[0] * s + P[2] * c
    along = np.stack([hx * c, joint_along, joint_along + (tx - P[0]) * ct - P[2] * st], axis=1)
    z = np.stack([-hx * s, joint_z, joint_z - (tx - P[0]) * st - P[2] * ct], axis=1)
    heading = np.column_stack([np.cos(rows[:, 3]), np.sin(rows[:, 3])])
    return np.concatenate([rows[:, None, :2] + along[..., None] * heading[:, None], (rows[:, 2, None] + z)[..., None]], axis=2)


STAIR_GAP_M = 0.01    # robot footprints at different levels at least this apart: no tread over another


def sole_overlap(sole_a: np.ndarray, fa: np.ndarray, sole_b: np.ndarray, fb: np.ndarray) -> np.ndarray:
    """How far two footprints' soles overlap along each of their axes.

    The soles overlap where all four are positive (separating axes).

    Parameters
    ----------
    sole_a : (4, 2) ndarray
        The first sole's corners in the footstep frame, m.
    fa : ndarray
        The first footprint, (x, y, z, yaw, ...): m, rad.
    sole_b : (4, 2) ndarray
        The second sole's corners in the footstep frame, m.
    fb : ndarray
        The second footprint, (x, y, z, yaw, ...): m, rad.

    Returns
    -------
    (4,) ndarray
        The overlap along ``fa``'s axes (along, across), then ``fb``'s, m (negative: that far
        apart).
    """
    Ra, Rb = (np.array([[np.cos(f[3]), np.sin(f[3])], [-np.sin(f[3]), np.cos(f[3])]]) for f in (fa, fb))
    A, B = fa[:2] + sole_a @ Ra, fb[:2] + sole_b @ Rb       # corners (4, 2); Ra's rows: along, across
    pa, pb = A @ np.vstack([Ra, Rb]).T, B @ np.vstack([Ra, Rb]).T
    return np.minimum(pa.max(axis=0) - pb.min(axis=0), pb.max(axis=0) - pa.min(axis=0))


def apart(sole: dict, prints: dict, starts: dict, grounds: dict) -> dict:
    """Robot footprints at different levels moved apart across their soles.

    Each footprint whose sole overlaps the other foot's footprint before it at another level
    (more than LEVEL_M higher or lower: a stair scaled to a robot whose feet are larger than the
    scaled person's, where one tread would lie over another) is moved across its own sole (the
    step's length kept), away from the other, until the two are STAIR_GAP_M apart.

    Parameters
    ----------
    sole : dict
        Side -> (4, 2) ndarray, the sole's corners in the footstep frame, m.
    prints : dict
        Side -> list of (5,) ndarray, the footprints x, y, z (m), yaw, pitch (rad), in the order of
        the foot's stances.
    starts : dict
        Side -> list of int, the first frame of each of the foot's stances.
    grounds : dict
        Side -> list of float, the floor height of each of the foot's stances, m.

    Returns
    -------
    dict
        Side -> list of (5,) ndarray, the footprints (copies), moved apart where they overlapped.
    """
    out = {s: [fp.copy() for fp in prints[s]] for s in sides.LETTERS}
    order = sorted((starts[s][j], s, j) for s in sides.LETTERS for j in range(len(out[s])))
    last = {}
    for _, s, j in order:
        o = bp.other_side(s)
        i = last.get(o)
        last[s] = j
        if i is None or abs(grounds[s][j] - grounds[o][i]) <= LEVEL_M:
            continue
        fp, other = out[s][j], out[o][i]
        over = sole_overlap(sole[s], fp, sole[o], other)
        if not (over > 0).all():
            continue
        across = np.array([-np.sin(fp[3]), np.cos(fp[3])])
        away = np.sign((sole_centre(sole[s], fp) - sole_centre(sole[o], other)) @ across) or 1.0
        fp[:2] += away * (over[1] + STAIR_GAP_M) * across
    return out


def sole_centre(sole: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """The middle of a footprint's sole.

    Parameters
    ----------
    sole : (4, 2) ndarray
        The sole's corners in the footstep frame, m.
    fp : ndarray
        The footprint, (x, y, z, yaw, ...): m, rad.

    Returns
    -------
    (2,) ndarray
        The sole's middle, lab x, y, m.
    """
    c, s = np.cos(fp[3]), np.sin(fp[3])
    return fp[:2] + sole.mean(axis=0) @ np.array([[c, s], [-s, c]])


def robot_feet(rb: bp.Biped, rule, centre: dict, top: dict, yaw: dict, pitch: dict, down: dict,
               along: dict) -> Feet:
    """The robot's feet, its soles where the scaled human soles were.

    The robot's sole goes where the scaled human sole was (pipeline/core/retargeting.py, steps 2
    and 4): each stance a footprint, flat from landing, from heel-off pivoting about its toe joint
    by the human foot's rise; footprints at different levels kept apart (``apart``); each swing
    the scaled human path, blended between the footprints and lifted over the floor, toward its
    footprint from above and over the treads it leaves or lands on (the module docstring).

    Parameters
    ----------
    rb : Biped
        The robot.
    rule : Mapping
        The mapping's toe rule (``retargeting.Mapping``): ``heel_off_rad`` (rad), ``toe_max_rad``
        (rad, the pivot's largest; larger is clipped and counted in ``Feet.toe_clamps``) and
        ``toe_sign`` (the toe joint's sign for the pivot).
    centre : dict
        Side -> (n, 3) ndarray, the scaled human sole centre, m.
    top : dict
        Side -> (n,) ndarray, the height of the higher of the human foot's heel and toe, m (where
        it is lowest, a stance is at its flattest).
    yaw : dict
        Side -> (n,) ndarray, the human foot's yaw, rad.
    pitch : dict
        Side -> (n,) ndarray, the human foot's pitch, rad, toes down +.
    down : dict
        Side -> (n,) bool ndarray, the contacts.
    along : dict
        Side -> (n,) ndarray, where the human's target ZMP was along each sole, 0 heel ... 1 toe
        (dimensionless).

    Returns
    -------
    Feet
        The robot's feet (without ``heel_on``).
    """
    n = len(down["l"])
    out = Feet({}, down, {}, {}, {}, {}, {}, [])
    grounds = _grounds({s: centre[s][:, 2] for s in sides.LETTERS}, down, LEVEL_M, None)
    maps, prints, stance_of, flat_of = {}, {}, {}, {}
    for k, s in enumerate(sides.LETTERS):
        cx = 0.5 * (rb.sole[s][0, 0] + rb.sole[s][1, 0])
        mapped = np.column_stack([centre[s], yaw[s], pitch[s]])
        cp, sp = np.cos(mapped[:, 4]), np.sin(mapped[:, 4])
        mapped[:, 0] -= cx * np.cos(mapped[:, 3]) * cp
        mapped[:, 1] -= cx * np.sin(mapped[:, 3]) * cp
        mapped[:, 2] += cx * sp
        stance_of[s] = bp.stances(down[s])
        flat_of[s] = _flats(top[s], pitch[s], stance_of[s])
        # the footprint: the foot at its flattest, its pitch about the toe undone
        prints[s] = [pivot_rows(mapped[flat:flat + 1], toe_pivot(rb, k, s), -np.atleast_1d(max(pitch[s][flat] - ref, 0.0)))[0]
                     for flat, ref in zip(*flat_of[s])]
        for fp, gz in zip(prints[s], grounds[s]):
            fp[2], fp[4] = gz, 0.0
        maps[s] = mapped
    prints = apart(rb.sole, prints, {s: [a for a, _ in stance_of[s]] for s in sides.LETTERS}, grounds)
    for k, s in enumerate(sides.LETTERS):
        hx, tx = rb.sole[s][0, 0], rb.sole[s][1, 0]
        P = toe_pivot(rb, k, s)
        f = (P[0] - hx) / (tx - hx)                      # where the toe link starts along the sole
        mapped = maps[s]
        rows, off, toe = mapped.copy(), np.zeros(n, bool), np.zeros(n)
        planted, ground, roll = np.zeros((n, 4)), np.zeros(n), np.full(n, 0.5)
        stances = stance_of[s]
        for (a, b), gz, flat, ref, fp in zip(stances, grounds[s], *flat_of[s], prints[s]):
            rise = pitch[s][a:b] - ref
            after = np.arange(a, b) >= flat
            below = np.flatnonzero(after & (rise <= rule.heel_off_rad))
            h = a + int(below[-1]) + 1 if below.size else b
            piv = np.arange(a, b) >= h
            # landed on the forefoot (stair descent), the heel still coming down: it pivots until flat
            flat_at = np.flatnonzero(rise <= rule.heel_off_rad)
            piv[:flat_at[0] if flat_at.size else b - a] = True
            theta = np.where(piv, np.clip(rise - rule.heel_off_rad, 0.0, None), 0.0)
            out.toe_clamps += int((theta > rule.toe_max_rad).sum())
            theta = np.minimum(theta, rule.toe_max_rad)
            rows[a:b] = np.where(piv[:, None], pivot_rows(np.tile(fp, (b - a, 1)), P, theta), fp)
            off[a:b] = piv
            toe[a:b] = rule.toe_sign * theta
            planted[a:b], ground[a:b] = fp[:4], gz
            # the centre of pressure where the human's target was along the sole, on the toe link
            # while the foot pivots
            roll[a:b] = np.where(piv, np.maximum(along[s][a:b], f + TOE_INSIDE * (1 - f)), along[s][a:b])
            out.footprints.append((a, s, *fp[:4]))
        for a, b in swings(stances, n):
            last, nxt = a - 1, b
            rows[a:b] = swing(rows, mapped, a, b)
            u = swing_phase(a, b, n)
            w = smoothstep(u)
            # a swing the walk begins or ends in keeps the toe as it is at its other end
            t0 = toe[last] if last >= 0 else toe[nxt]
            toe[a:b] = t0 * (1 - w) + (toe[nxt] if nxt < n else t0) * w
            g0 = ground[last] if last >= 0 else ground[nxt]
            ground[a:b] = min(g0, ground[nxt] if nxt < n else g0)
            planted[a:b] = planted[last] if last >= 0 else planted[nxt]
            # the lowest sole point (heel, toe joint or toe tip, the toe link bent as blended) clears
            # the floor: the scaled human toe skims it, and a robot's toe that skims it trips
            if 0 < a and b < n:       # a swing the walk begins or ends in heads to a ground it does not show
                # the sole's heel, toe joint and toe tip (sole_line), the toe link bent as blended
                rows[a:b] = clear(rows[a:b], sole_line(rows[a:b], toe[a:b], P, hx, tx)[..., 2].min(axis=1), ground[a:b], u)
                far = np.minimum(np.linalg.norm(rows[a:b, :2] - planted[last, :2], axis=1),
                                 np.linalg.norm(rows[a:b, :2] - planted[nxt, :2], axis=1))
                rows[a:b] = approach(rows[a:b], sole_line(rows[a:b], toe[a:b], P, hx, tx)[..., 2].min(axis=1),
                                     ground[a:b], far, u)
                raised = [(*planted[j, :2], planted[j, 3], hx, tx, ground[j]) for j in (last, nxt)
                          if ground[j] > ground[a] + LEVEL_M]
                if raised:
                    rows[a:b] = over_treads(rows[a:b], sole_line(rows[a:b], toe[a:b], P, hx, tx), raised,
                                            float(abs(rb.sole[s][0, 1])), u)
        out.rows[s], out.heel_off[s], out.toe[s] = rows, off, toe
        out.planted[s], out.ground[s], out.roll[s] = planted, ground, roll
    out.footprints = [fp[1:] for fp in sorted(out.footprints)]
    return out


def footprint_soles(b: bp.Biped, feet: Feet) -> dict:
    """The heel and toe edge midpoints of each sample's footprint, for the target ZMP.

    The points are what ``target_zmp`` (pipeline/core/retime.py) takes.

    Parameters
    ----------
    b : Biped
        The biped whose soles the feet are.
    feet : Feet
        The planted feet.

    Returns
    -------
    dict
        Side -> {"heel": (n, 3) ndarray, "toe": (n, 3) ndarray}, the heel and toe edge midpoints of
        each sample's footprint, on its ground, lab x, y, z, m.
    """
    out = {}
    for s in sides.LETTERS:
        p = feet.planted[s]
        along = np.column_stack([np.cos(p[:, 3]), np.sin(p[:, 3])])
        out[s] = {w: np.column_stack([p[:, :2] + b.sole[s][i, 0] * along, feet.ground[s]])
                  for i, w in ((0, "heel"), (1, "toe"))}
    return out


PLANT_WINDOW = np.radians(90.0)   # how far a planted leg's joint may turn from the measured one
KNEE_START = np.radians(10.0)     # the leg IK starts bent at least this much (a straight knee is singular)


@dataclass
class Planted:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """A walk with its stance feet planted on their footprints and its legs re-solved to them.

    Parameters
    ----------
    Q : (n, nq) ndarray
        The walk with its legs re-solved to the planted feet: configurations (base position m,
        base orientation as a unit quaternion, joint angles rad).
    feet : Feet
        The planted feet.
    frames : dict
        Side -> (n, 4, 4) ndarray, the planted footstep frames (m).
    base_drop_m : float
        How far the base came down where a leg could not reach, m (the most over the walk).
    ik_error_m : float
        The worst ankle error left by the legs' inverse kinematics (the larger of m and rad).
    """
    Q: np.ndarray           # (n, nq) the walk with its legs re-solved to the planted feet
    feet: Feet
    frames: dict            # side -> (n, 4, 4) the planted footstep frames
    base_drop_m: float      # how far the base came down where a leg could not reach
    ik_error_m: float       # the worst ankle error left by the legs' inverse kinematics


def bent_start(b: bp.Biped, q: np.ndarray) -> np.ndarray:
    """Leg angles with each knee bent at least KNEE_START its own way: the leg IK's starting point.

    From a straight knee the IK's Newton step cannot bend it. A knee's own way is the sign of its
    upper limit.

    Parameters
    ----------
    b : Biped
        The biped.
    q : (2, n, CHAIN) ndarray
        The legs' chain angles (left, right), rad.

    Returns
    -------
    (2, n, CHAIN) ndarray
        The angles ``q`` with each knee bent at least KNEE_START, rad.
    """
    out = q.copy()
    bend = np.sign(b.legs.upper[:, 3])[:, None]
    out[..., 3] = np.where(bend > 0, np.maximum(out[..., 3], KNEE_START), np.minimum(out[..., 3], -KNEE_START))
    return out


def planted_walk(b: bp.Biped, Q: np.ndarray, down: dict, dt: float) -> Planted:
    """A captured walk with its feet planted and its legs re-solved to them.

    The feet are planted by ``human_feet``, and the legs re-solved to them (each joint within
    PLANT_WINDOW of its measured angle) from the measured pelvis, which comes down where a leg
    would overstretch (``reach_drop``, pipeline/core/stabilize.py); the rest of the body is as
    measured.

    Parameters
    ----------
    b : Biped
        The digital human.
    Q : (n, nq) ndarray
        The captured walk's configurations (base position m, base orientation as a unit
        quaternion, joint angles rad).
    down : dict
        Side -> (n,) bool ndarray, the walk's known contacts.
    dt : float
        The sampling interval, s.

    Returns
    -------
    Planted
        The walk with its feet planted.

    Raises
    ------
    ValueError
        If a foot is never down in the known contacts (no footprint to plant).
    """
    for s, side in (("l", "left"), ("r", "right")):
        if not down[s].any():
            raise ValueError(f"the {side} foot is never down in the walk's known contacts: no footprint to plant")
    base_R, measured = bp.footstep_frames(b, Q)
    feet = human_feet(b, measured, down)
    frames = {s: bp.step_frames(feet.rows[s]) for s in sides.LETTERS}
    TR, Tp, rest = bp.leg_targets(b, frames, Q)
    base = Q[:, :3].copy()
    drop = stabilize.reach_drop(b, base, base_R, Tp, dt)
    base[:, 2] -= drop
    q0 = rest[..., :bp.CHAIN]
    sol = bp.solve_legs(b.legs, base_R, base, TR, Tp, bent_start(b, q0), rest,
                        limits=stabilize.leg_limits(b, q0, window=PLANT_WINDOW))
    return Planted(bp.assemble(b, base, None, Q, sol), feet, frames, float(drop.max(initial=0.0)),
                   float(sol.error.max(initial=0.0)))
