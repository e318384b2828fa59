"""Stage ``stabilize``: every captured walk made dynamically stable, as captured or re-timed.

Measured motion is not dynamically consistent (Kagami & Kuffner's point): the model's ZMP of a
walk after inverse kinematics wanders off the feet. Per dynamic capture with kinematics and gait
events, this stage takes the walk over the frames where the contacts are known (from the first
gait event to the last), low-passes it at the markers' cutoff, builds the target ZMP from its
own footsteps and stabilizes it by torso compensation (pipeline/core/stabilize.py): by default with
the trunk's joints, the pelvis and legs as measured (a measured stance knee is nearly straight,
so the pelvis cannot move without pulling a foot off its footprint); with ``compensate="base"``
by the paper's shift of the pelvis, the legs re-solved to the measured foot paths.
Target ZMP: over each stance a foot's own centre of pressure rolls
along the sole's midline from 20 % to 90 % of the way from heel to toe (heel strike to toe
off); in single support the target is the stance foot's, in double support it moves linearly
from the trailing foot's to the leading foot's. On stairs each foot's ground is its lowest sole
height in that stance, and the ZMP of a double support across treads is taken on the level plane
half-way between the two (an approximation: the plane through both soles is not level).

Re-timed variants: every cycle warped to a period, the foot placements stretched to a step
length, or the first cycle repeated to N steps (``StabilizeOptions``); ``to_body`` carries a
walk to a scaled body by dynamic similarity (``gaitware synthesize --from``).

Writes, beside the other stages' rows for the capture (files ``<capture>.stabilize``):
``joint_angles`` and ``pelvis_pose`` (variant ``stabilized``, and one per re-timed variant),
``zmp`` and ``stability`` (variants ``captured`` and ``stabilized``, ``<variant>_initial`` and
``<variant>``; ``zmp`` with the ``target``), ``stabilization`` and ``walks`` (walk_id = capture_id).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.body import human, sides
from pipeline.core import biped as bp
from pipeline.core import filters, gait_events, inverse_dynamics, planting, stabilize, walk_tables

TABLES = ("joint_angles", "pelvis_pose", "zmp", "stability", "stabilization", "walks")


@dataclass(frozen=True)
class StabilizeOptions:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """Options of the stabilize stage.

    The method, gain K and tolerance of Kagami & Kuffner's iteration (docs/methods/synthesize.md),
    what compensates, and the re-timed variants.

    Parameters
    ----------
    method : str, default "paper"
        Stabilization method: ``"paper"`` (Kagami & Kuffner's iteration with gain K) or
        ``"newton"`` (the faster option of pipeline/core/stabilize.py; ``gain_k`` unused).
    gain_k : float, default 0.6
        Gain K of the paper's iteration, in (0, 1] (dimensionless).
    tolerance_mm : float, default 1.0
        Tolerance on the mean ZMP error at which the iteration stops, mm.
    max_iterations : int, default 20
        Most iterations of the stabilizer.
    cutoff_hz : float, default filters.DEFAULT_CUTOFF_HZ
        Low-pass cutoff of the walk, Hz: the walk is low-passed like the markers (the inverse
        kinematics' jitter is no motion).
    compensate : str, default "trunk+base"
        What compensates: ``"trunk"``, the lumbar angles; ``"base"``, the paper's upper-body shift;
        ``"trunk+base"``, the base where the trunk falls short.
    plant : bool, default True
        Stance feet planted on the floor and the legs re-solved to them
        (pipeline/core/planting.py).
    periods : tuple of float, default ()
        Re-timed variants: each gait cycle warped to this many seconds, s.
        One variant per value.
    step_lengths : tuple of float, default ()
        Variants with the foot placements stretched to this step length, m.
    steps : tuple of int, default ()
        Variants of this many steps: the first whole gait cycle repeated.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function".
    """
    method: str = "paper"
    gain_k: float = 0.6
    tolerance_mm: float = 1.0
    max_iterations: int = 20
    cutoff_hz: float = filters.DEFAULT_CUTOFF_HZ   # the walk low-passed like the markers: IK jitter is no motion
    # trunk: lumbar angles; base: the paper's upper-body shift; trunk+base: base where the trunk falls short
    compensate: str = "trunk+base"
    plant: bool = True            # stance feet planted on the floor, legs re-solved (pipeline/core/planting.py)
    periods: tuple = ()           # re-timed variants: each cycle warped to this many seconds
    step_lengths: tuple = ()      # variants with the foot placements stretched to this step, m
    steps: tuple = ()             # variants of this many steps: the first whole cycle repeated


def feet_down(events: pd.DataFrame, frames: np.ndarray) -> tuple[dict, np.ndarray]:
    """Feet down from the gait events, and the frames where both feet's states are known.

    A foot is down from its foot strike to its next foot off (gait_events.stance). Both feet's
    states are known after each side's first event (before it too, if that event is a foot off)
    and up to the capture's last event; a side without events is never known.

    Parameters
    ----------
    events : pandas.DataFrame
        The capture's gait events: ``side`` ("left", "right"), ``frame`` and ``event``
        ("foot_strike", "foot_off").
    frames : (n,) ndarray of int
        Frame numbers of the samples.

    Returns
    -------
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down in each frame (all False for a side without events).
    known : (n,) bool ndarray
        Whether both feet's states are known in each frame.
    """
    stance = gait_events.stance(events, frames)
    down = {s: stance.get(side, np.zeros(len(frames), bool)) for side, s in sides.LETTER.items()}
    known = frames <= events["frame"].max()
    for side in sides.LETTER:
        ev = events[events.side == side].sort_values("frame")
        known &= (frames >= ev.frame.iloc[0]) | (ev.iloc[0].event == "foot_off") if len(ev) else False
    return down, known


def _block(mask: np.ndarray) -> slice:
    """The longest run of True."""
    best, start, out = 0, None, slice(0, 0)
    for i, m in enumerate(np.append(mask, False)):
        if m and start is None:
            start = i
        elif not m and start is not None:
            if i - start > best:
                best, out = i - start, slice(start, i)
            start = None
    return out


def target_zmp(sole: dict, down: dict, roll: dict | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Target ZMP, support height and each foot's own centre of pressure, from the soles and feet down.

    Over each stance a foot's own centre of pressure lies on the line from its heel to its toe
    at ``roll`` (by default rolling linearly over planting.ROLL, heel strike to toe off); its
    ground is its lowest sole height in that stance. In single support the target is the stance
    foot's centre of pressure on that foot's ground; in double support it moves linearly from the
    trailing foot's (the one whose stance ends with this double support) to the leading foot's,
    on the level plane half-way between the two feet's grounds (an approximation on stairs: the
    plane through both soles is not level). NaN where no foot is down.

    Parameters
    ----------
    sole : dict of {"l", "r"} to dict
        Sole points, side letter -> {"heel": (n, 3) ndarray, "toe": (n, 3) ndarray}, lab frame, m.
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down in each sample.
    roll : dict of {"l", "r"} to (n,) ndarray, optional
        Side letter -> where the foot's centre of pressure is along its sole, 0 heel ... 1 toe
        (dimensionless). Default: planting.ROLL, linearly over each stance.

    Returns
    -------
    target : (n, 2) ndarray
        Target ZMP (x, y) in the lab frame, m.
    floor : (n,) ndarray
        Height of the support plane the target lies on, m.
    cop : dict of {"l", "r"} to (n, 2) ndarray
        Side letter -> that foot's own centre of pressure (x, y), m; NaN outside its stances.
    """
    n = len(next(iter(down.values())))
    cop, ground = {}, {}
    for s in sides.LETTERS:
        c = np.full((n, 2), np.nan)
        gz = np.full(n, np.nan)
        for a, b in bp.stances(down[s]):
            if roll is not None:
                u = roll[s][a:b, None]
            else:
                u = np.linspace(*planting.ROLL, b - a)[:, None] if b - a > 1 else np.full((1, 1), planting.ROLL[0])
            heel, toe = sole[s]["heel"][a:b, :2], sole[s]["toe"][a:b, :2]
            c[a:b] = heel + u * (toe - heel)
            gz[a:b] = min(sole[s]["heel"][a:b, 2].min(), sole[s]["toe"][a:b, 2].min())
        cop[s], ground[s] = c, gz
    both = down["l"] & down["r"]
    target = np.where(down["l"][:, None], cop["l"], cop["r"])
    floor = np.where(down["l"], ground["l"], ground["r"])
    for a, b in bp.stances(both):
        # the trailing foot is the one whose stance ends with this double support
        trail = "l" if (b >= n or not down["l"][b]) else "r"
        lead = bp.other_side(trail)
        w = np.linspace(0.0, 1.0, b - a)[:, None] if b - a > 1 else np.full((1, 1), 0.5)
        target[a:b] = (1 - w) * cop[trail][a:b] + w * cop[lead][a:b]
        floor[a:b] = 0.5 * (ground["l"][a:b] + ground["r"][a:b])
    return target, floor, cop


def cycle_warp(t: np.ndarray, strikes: np.ndarray, period_s: float) -> np.ndarray:
    """New times of the samples under the phase-based time warp that gives every cycle one period.

    Every gait cycle (one foot's strike to its next) gets the duration ``period_s``, the warp
    linear in between the strikes; before the first and after the last strike it keeps the
    nearest cycle's scale.

    Parameters
    ----------
    t : (n,) ndarray
        Times of the samples, s.
    strikes : (k,) array_like
        Strike times of one foot, s, k >= 2, increasing.
    period_s : float
        Duration of every cycle after the warp, s.

    Returns
    -------
    (n,) ndarray
        The samples' new times, s.

    Raises
    ------
    ValueError
        With fewer than two strikes (no whole gait cycle).
    """
    knots = np.asarray(strikes, float)
    if len(knots) < 2:
        raise ValueError("re-timing needs a whole gait cycle (two strikes of one foot)")
    new = knots[0] + period_s * np.arange(len(knots))
    first, last = period_s / (knots[1] - knots[0]), period_s / (knots[-1] - knots[-2])
    return np.where(t < knots[0], new[0] + (t - knots[0]) * first,
                    np.where(t > knots[-1], new[-1] + (t - knots[-1]) * last, np.interp(t, knots, new)))


def resample(Q: np.ndarray, t_old: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Configurations at new times, linear between samples (quaternions renormalised).

    Parameters
    ----------
    Q : (n, nq) ndarray
        Configurations: base position (m), base quaternion (x, y, z, w) in columns 3:7, joint
        angles (rad).
    t_old : (n,) ndarray
        Times of the rows of ``Q``, s, increasing.
    t_new : (m,) ndarray
        Times to sample at, s (outside ``t_old`` the end configurations are held).

    Returns
    -------
    (m, nq) ndarray
        The configurations at ``t_new``, base quaternions of unit norm.
    """
    out = np.stack([np.interp(t_new, t_old, Q[:, j]) for j in range(Q.shape[1])], axis=1)
    out[:, 3:7] /= np.linalg.norm(out[:, 3:7], axis=1, keepdims=True)
    return out


def stabilized(model, b: bp.Biped, cid: str, variant: str, before: str, frames: np.ndarray, t: np.ndarray,
                Q: np.ndarray, down: dict, opts: StabilizeOptions, subject: str, feet: dict | None = None,
                step_length_m: float | None = None, body_kind: str = "capture", body_kg: float | None = None) -> dict:
    """One variant's tables: the walk stabilized, its initial state named ``before``.

    With ``opts.plant`` the stance feet are first planted on their footprints and the legs
    re-solved (planting.planted_walk), and the target ZMP is built on the footprints; otherwise
    on the walk's own soles. The walk is then stabilized by torso compensation
    (stabilize.compensate, ``opts.compensate``). With ``body_kg`` (the body without what it
    carries) the tables also hold its ``joint_loads``.

    Parameters
    ----------
    model : pinocchio.Model
        The digital human's model.
    b : biped.Biped
        The model's legs and soles as the stabilizer sees them.
    cid : str
        The walk's id (``walk_id`` of the tables' rows).
    variant : str
        Name of the stabilized variant (e.g. ``"stabilized"``, ``"period_1.1s"``).
    before : str
        Name of the variant of its initial state (e.g. ``"initial"``).
    frames : (n,) ndarray of int
        Frame numbers of the samples.
    t : (n,) ndarray
        Times of the samples, s, evenly spaced.
    Q : (n, nq) ndarray
        The walk's configurations: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down.
    opts : StabilizeOptions
        Method, gain, tolerance, what compensates, whether the feet are planted.
    subject : str
        The body's name (the ``walks`` row's ``body``).
    feet : dict of {"l", "r"} to (n, 4, 4) ndarray, optional
        Side letter -> footstep frames the ankles keep while the base compensates (lab frame, m).
        Default: the walk's own (bp.footstep_frames); with ``opts.plant``, the planted frames
        replace it.
    step_length_m : float, optional
        Step length the walk was stretched to, m, for its ``walks`` row.
    body_kind : str, default "capture"
        What the body is, for the ``walks`` row's ``body_kind``.
    body_kg : float, optional
        Mass of the body without what it carries, kg: the ``walks`` row's ``body_mass_kg`` and
        the per-kg figures of ``joint_loads``, which are computed only when it is given.
        Default: the model's total mass, no ``joint_loads``.

    Returns
    -------
    dict of str to pandas.DataFrame
        Table name -> rows: ``joint_angles``, ``pelvis_pose``, ``zmp``, ``stability``,
        ``stabilization``, ``walks`` (walk_tables.tables) and, with ``body_kg``, ``joint_loads``.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function".
    """
    dt = float(np.median(np.diff(t)))
    if opts.plant:
        p = planting.planted_walk(b, Q, down, dt)
        Q, feet, down = p.Q, p.frames, p.feet.down
    sole = bp.sole_points(b, Q)           # the walk the stabilizer starts from: its feet must stay
    if opts.plant:
        target, floor, cops = target_zmp(planting.footprint_soles(b, p.feet), down, p.feet.roll)
        polys = walk_tables.support(b, p.feet.planted, down, p.feet.heel_off, heel_on=p.feet.heel_on)
        planted = {"feet_planted": True, "plant_drop_mm": 1e3 * p.base_drop_m, "plant_error_mm": 1e3 * p.ik_error_m}
    else:
        target, floor, cops = target_zmp(sole, down)
        polys = inverse_dynamics.support_polygons(sole, down)
        planted = {"feet_planted": False}
    if feet is None and opts.compensate != "trunk":
        feet = bp.footstep_frames(b, Q)[1]
    res, how = stabilize.compensate(b, Q, feet, target, floor, dt, how=opts.compensate, K=opts.gain_k,
                                    tol_m=opts.tolerance_mm * 1e-3, max_iter=opts.max_iterations, method=opts.method)
    slide = 0.0
    after = bp.sole_points(b, res.Q)
    for s in sides.LETTERS:
        for w in ("heel", "toe"):
            d = np.linalg.norm(after[s][w] - sole[s][w], axis=1)[down[s]]
            slide = max(slide, float(d.max()) if d.size else 0.0)
    # how far the compensation took the walk from the one it started from (planted, or as given)
    moved = {"pelvis_shift_mm": 1e3 * float(np.linalg.norm(res.Q[:, :2] - Q[:, :2], axis=1).max())}
    if b.trunk is not None and b.trunk_lateral is not None:
        idx = [b.trunk[0], b.trunk_lateral[0]]
        moved["trunk_turn_deg"] = float(np.degrees(np.abs(res.Q[:, idx] - Q[:, idx]).max()))
    cycles = _cycles(t, down)
    tables = walk_tables.tables(model, cid, frames, t, res, target, polys, down, before,
                                    variant, {
                                        "body": subject, "body_kind": body_kind,
                                        "body_mass_kg": human.total_mass(model) if body_kg is None else body_kg,
                                        "steps": sum(len(bp.stances(d)) for d in down.values()),
                                        "step_length_m": step_length_m, "dt_s": dt, "method": opts.method,
                                        "gain_k": opts.gain_k if opts.method == "paper" else None,
                                        "tolerance_mm": opts.tolerance_mm, "foot_slide_mm": 1e3 * slide,
                                        "cycle_s": float(np.mean(cycles)) if cycles else None,
                                        "compensation": how, **planted, **moved})
    if body_kg is not None:
        tables["joint_loads"] = walk_tables.walk_loads(model, cid, t, res.Q, dt, down, floor, cops, body_kg, frames)
    return tables


def _cycles(t: np.ndarray, down: dict) -> list:
    """Durations (s) of the whole cycles in the samples: strike to next strike of one foot."""
    out = []
    for s in sides.LETTERS:
        strikes = [t[a] for a, _ in bp.stances(down[s]) if a > 0]
        out += list(np.diff(strikes))
    return out


def _strikes(t: np.ndarray, down: dict) -> np.ndarray:
    """Strike times of the foot with more whole cycles."""
    best = max(sides.LETTERS, key=lambda s: len([a for a, _ in bp.stances(down[s]) if a > 0]))
    return np.array([t[a] for a, _ in bp.stances(down[best]) if a > 0])


def step_length(b: bp.Biped, Q: np.ndarray, down: dict) -> tuple[float, np.ndarray, np.ndarray]:
    """Mean step length along the walk's direction, that direction and the first base position.

    A step is the distance, along the walk's direction (from its first base position to its
    last), between the ankles' footstep frames of consecutive strikes of opposite feet.

    Parameters
    ----------
    b : biped.Biped
        The model's legs.
    Q : (n, nq) ndarray
        The walk's configurations: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down.

    Returns
    -------
    length : float
        Mean step length along the walk's direction, m.
    direction : (2,) ndarray
        Unit horizontal direction of the walk.
    origin : (2,) ndarray
        The first base position (x, y), m.

    Raises
    ------
    ValueError
        Without two strikes of opposite feet.
    """
    _, feet = bp.footstep_frames(b, Q)
    d = Q[-1, :2] - Q[0, :2]
    d = d / (np.linalg.norm(d) or 1.0)
    strikes = sorted((a, s) for s in sides.LETTERS for a, _ in bp.stances(down[s]) if a > 0)
    steps = [abs(float((feet[s2][a2, :2, 3] - feet[s1][a1, :2, 3]) @ d))
             for (a1, s1), (a2, s2) in zip(strikes, strikes[1:]) if s1 != s2]
    if not steps:
        raise ValueError("scaling the step length needs two strikes of opposite feet")
    return float(np.mean(steps)), d, Q[0, :2].copy()


def scaled_steps(b: bp.Biped, Q: np.ndarray, down: dict, length_m: float, dt: float) -> tuple[np.ndarray, dict]:
    """The walk with every foot placement and the base's path stretched to a mean step length.

    Both are stretched along the walk's direction (about its first base position) so that the
    mean step is ``length_m``; the base comes down where a leg would overstretch (longer steps:
    a lower pelvis) and the legs are re-solved to the new footprints.

    Parameters
    ----------
    b : biped.Biped
        The model's legs.
    Q : (n, nq) ndarray
        The walk's configurations: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down.
    length_m : float
        The mean step length wanted, m.
    dt : float
        Sampling interval of the walk, s.

    Returns
    -------
    Q : (n, nq) ndarray
        The stretched walk's configurations.
    feet : dict of {"l", "r"} to (n, 4, 4) ndarray
        Side letter -> the stretched footstep frames (lab frame, m).

    Raises
    ------
    ValueError
        Without two strikes of opposite feet, or when the steps are out of the legs' reach.
    """
    L, d, p0 = step_length(b, Q, down)
    k = length_m / L
    base_R, feet = bp.footstep_frames(b, Q)
    stretch = lambda xy: xy + (k - 1.0) * ((xy - p0) @ d)[:, None] * d     # noqa: E731
    out = Q.copy()
    out[:, :2] = stretch(Q[:, :2])
    for s in sides.LETTERS:
        feet[s] = feet[s].copy()
        feet[s][:, :2, 3] = stretch(feet[s][:, :2, 3])
    TR, Tp, below = bp.leg_targets(b, feet, Q)
    out[:, 2] -= stabilize.reach_drop(b, out[:, :3], base_R, Tp, dt)      # longer steps: a lower pelvis
    q0 = below[..., :bp.CHAIN]
    sol = bp.solve_legs(b.legs, base_R, out[:, :3], TR, Tp, q0, below, limits=stabilize.leg_limits(b, q0))
    if sol.error.max() > 1e-5:
        raise ValueError(f"steps of {length_m:g} m (measured {L:.3f} m) are out of the legs' reach")
    return bp.assemble(b, out[:, :3], base_R, Q, sol), feet


def captured_walk(model, rate: float, angles: pd.DataFrame, pose: pd.DataFrame, events: pd.DataFrame | None,
                  cutoff_hz: float) -> tuple:
    """A capture's walk over the frames where both feet's contacts are known, low-passed.

    The walk is the longest run of frames with both feet's contacts known, finite kinematics and
    at least one foot down, low-passed at ``cutoff_hz`` (the inverse kinematics' frame-to-frame
    jitter would otherwise read as accelerations of several g).

    Parameters
    ----------
    model : pinocchio.Model
        The digital human's model.
    rate : float
        The capture's point rate, Hz.
    angles : pandas.DataFrame
        The capture's ``joint_angles`` rows (only variant ``as_measured`` is used where the table
        has variants).
    pose : pandas.DataFrame
        The capture's ``pelvis_pose`` rows.
    events : pandas.DataFrame or None
        The capture's gait events (``side``, ``frame``, ``event``).
    cutoff_hz : float
        Low-pass cutoff, Hz.

    Returns
    -------
    frames : (n,) ndarray of int
        Frame numbers kept.
    t : (n,) ndarray
        Their times, s (frame 1 at 0 s).
    Q : (n, nq) ndarray
        Configurations, low-passed: base position (m), base quaternion (x, y, z, w, renormalised),
        joint angles (rad).
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down.

    Raises
    ------
    ValueError
        Without gait events, or with fewer than 10 frames of known contacts and kinematics.
    """
    if events is None or events.empty:
        raise ValueError("no gait events: the target ZMP needs the foot contacts (run gaitware gait)")
    frames, Q = gait_events.configurations_from_tables(model, angles[angles.variant.fillna("as_measured") == "as_measured"]
                                    if "variant" in angles else angles, pose)
    down, known = feet_down(events, frames)
    finite = np.isfinite(Q).all(axis=1)
    keep = _block(known & finite & (down["l"] | down["r"]))
    if keep.stop - keep.start < 10:
        raise ValueError(f"only {keep.stop - keep.start} frames with known foot contacts and kinematics; "
                         "a walk needs gait events on both feet")
    frames, Q = frames[keep], filters.lowpass(Q[keep], rate, cutoff_hz)
    Q[:, 3:7] /= np.linalg.norm(Q[:, 3:7], axis=1, keepdims=True)
    down = {s: d[keep] for s, d in down.items()}
    return frames, (frames - 1) / rate, Q, down


def to_body(src, dst, t: np.ndarray, Q: np.ndarray, down: dict, rate: float) -> tuple:
    """A walk of one model carried over to the same body scaled, by dynamic similarity.

    ``dst`` is ``src`` scaled (human.scaled). The walk keeps the same joint angles; the base's
    path and every height are scaled by the legs' ratio k = L_dst / L_src, time by sqrt(k)
    (equal Froude number; Alexander 1984), and the walk is resampled at ``rate``. The feet then
    keep their footprints exactly as the capture did. Joints of ``dst`` that ``src`` lacks stay
    at zero.

    Parameters
    ----------
    src : pinocchio.Model
        The model the walk was captured on.
    dst : pinocchio.Model
        The scaled model it is carried to.
    t : (n,) ndarray
        Times of the walk's samples, s.
    Q : (n, nq_src) ndarray
        The walk's configurations on ``src``: base position (m), base quaternion (x, y, z, w),
        joint angles (rad).
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down.
    rate : float
        Sampling rate of the carried walk, Hz.

    Returns
    -------
    t : (m,) ndarray
        Times of the carried walk, s, from ``t[0]`` every 1 / ``rate``.
    Q : (m, nq_dst) ndarray
        Its configurations on ``dst``.
    down : dict of {"l", "r"} to (m,) bool ndarray
        Side letter -> whether that foot is down.

    References
    ----------
    .. [1] Alexander (1984): dynamic similarity of walking, equal Froude number.
    """
    import pinocchio as pin
    k = float(bp.of_human(dst).leg_m.mean() / bp.of_human(src).leg_m.mean())
    Qd = np.tile(pin.neutral(dst), (len(Q), 1))
    for j in range(2, src.njoints):
        name = src.names[j]
        if dst.existJointName(name):
            Qd[:, dst.joints[dst.getJointId(name)].idx_q] = Q[:, src.joints[j].idx_q]
    Qd[:, 3:7] = Q[:, 3:7]
    Qd[:, :3] = k * Q[:, :3]
    s = np.sqrt(k)
    t_new = np.arange(t[0], t[0] + s * (t[-1] - t[0]) + 1e-9, 1.0 / rate)     # not past the end
    old = t[0] + (t_new - t[0]) / s
    dn = {side: np.interp(old, t, d.astype(float)) > 0.5 for side, d in down.items()}
    return t_new, resample(Qd, t, old), dn


BLEND = 0.3   # of a cycle: how long a repeated cycle blends into the next copy


def repeated_cycles(t: np.ndarray, Q: np.ndarray, down: dict, steps: int) -> tuple:
    """A walk of a number of steps made of copies of the capture's first whole gait cycle.

    The cycle (two steps) is copied, each copy moved on by the cycle's displacement (a stair's
    drop included). Measured cycles are not quite periodic: over the last BLEND of each copy a
    cubic blend takes on the difference, in position and velocity, between where the capture
    went next and where the next copy starts.

    Parameters
    ----------
    t : (n,) ndarray
        Times of the capture's samples, s, evenly spaced.
    Q : (n, nq) ndarray
        The capture's configurations: base position (m), base quaternion (x, y, z, w), joint
        angles (rad).
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down.
    steps : int
        Number of steps of the walk made.

    Returns
    -------
    t : (m,) ndarray
        Times of the walk made, s, from the first cycle's start, at the capture's sampling interval.
    Q : (m, nq) ndarray
        Its configurations (base quaternions renormalised).
    down : dict of {"l", "r"} to (m,) bool ndarray
        Side letter -> whether that foot is down.

    Raises
    ------
    ValueError
        Without a whole gait cycle (two strikes of one foot), or without a frame after it.
    """
    strikes = _strikes(t, down)
    if len(strikes) < 2:
        raise ValueError("repeating cycles needs a whole gait cycle (two strikes of one foot)")
    a, e = (int(np.searchsorted(t, x)) for x in strikes[:2])
    if e >= len(t):
        raise ValueError("repeating cycles needs a frame after the first whole cycle")
    n = e - a
    cyc = Q[a:e]
    shift = np.r_[Q[e, :3] - Q[a, :3], np.zeros(Q.shape[1] - 3)]
    total = int(round(steps / 2 * n))
    reps = int(np.ceil(total / n)) + 1
    out = np.concatenate([cyc + k * shift for k in range(reps)])
    # a cubic Hermite correction over the last w frames: zero and still where it starts, at the
    # next copy's first frame (u = 1) the difference in position and in velocity (per frame)
    dpos = cyc[0] + shift - Q[e]
    dvel = (cyc[1] - cyc[0]) - (Q[e] - Q[e - 1])
    w = max(3, int(BLEND * n))
    u = (np.arange(1, w + 1) / (w + 1))[:, None]
    corr = dpos * (3 * u ** 2 - 2 * u ** 3) + dvel * (w + 1) * (u ** 3 - u ** 2)
    for k in range(reps - 1):
        out[(k + 1) * n - w:(k + 1) * n] += corr
    out = out[:total]
    out[:, 3:7] /= np.linalg.norm(out[:, 3:7], axis=1, keepdims=True)
    dn = {s: np.tile(d[a:e], reps)[:total] for s, d in down.items()}
    return t[a] + np.arange(total) * float(np.median(np.diff(t))), out, dn


def analyse(model, cid: str, rate: float, angles: pd.DataFrame, pose: pd.DataFrame, events: pd.DataFrame,
            opts: StabilizeOptions, subject: str) -> dict:
    """Every table of one captured walk's stabilization, as captured and re-timed (pure).

    Variants: ``stabilized`` (initial state ``initial``) and, per ``opts``, ``period_<p>s``,
    ``steps_<n>`` and ``step_<L>m``, each with its ``<variant>_initial``.

    Parameters
    ----------
    model : pinocchio.Model
        The digital human's model.
    cid : str
        The capture's id (the walk's ``walk_id``).
    rate : float
        The capture's point rate, Hz.
    angles : pandas.DataFrame
        The capture's ``joint_angles`` rows.
    pose : pandas.DataFrame
        The capture's ``pelvis_pose`` rows.
    events : pandas.DataFrame
        The capture's gait events.
    opts : StabilizeOptions
        The stage's options (method, compensation, re-timed variants).
    subject : str
        The subject's id (the ``walks`` rows' ``body``).

    Returns
    -------
    dict of str to pandas.DataFrame
        Table name (TABLES) -> the rows of every variant.
    """
    frames, t, Q, down = captured_walk(model, rate, angles, pose, events, opts.cutoff_hz)
    b = bp.of_human(model)
    parts = [stabilized(model, b, cid, "stabilized", "initial", frames, t, Q, down, opts, subject)]
    for period in opts.periods:
        warped = cycle_warp(t, _strikes(t, down), period)
        # end to end (a strike on the walk's last frame stays a strike), at the rate to within 1/2 sample
        t_new = np.linspace(warped[0], warped[-1], int(round((warped[-1] - warped[0]) * rate)) + 1)
        old = np.interp(t_new, warped, t)                       # the captured time of each new sample
        Qn = resample(Q, t, old)
        dn = {s: np.interp(old, t, d.astype(float)) > 0.5 for s, d in down.items()}
        name = f"period_{period:g}s"
        parts.append(stabilized(model, b, cid, name, f"{name}_initial", np.arange(1, len(t_new) + 1), t_new,
                                 Qn, dn, opts, subject))
    for n_steps in opts.steps:
        tn, Qn, dn = repeated_cycles(t, Q, down, n_steps)
        name = f"steps_{n_steps}"
        parts.append(stabilized(model, b, cid, name, f"{name}_initial", np.arange(1, len(tn) + 1), tn, Qn, dn,
                                 opts, subject))
    for length in opts.step_lengths:
        Qn, feet = scaled_steps(b, Q, down, length, 1.0 / rate)
        name = f"step_{length:g}m"
        parts.append(stabilized(model, b, cid, name, f"{name}_initial", frames, t, Qn, down, opts, subject,
                                 feet=feet, step_length_m=length))
    return {k: pd.concat([p[k] for p in parts], ignore_index=True) for k in TABLES}
