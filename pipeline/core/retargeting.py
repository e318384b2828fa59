"""A stabilized human walk as a dynamically stable walk of a humanoid robot (H7 by default).

The mapping is data (schema/robots/<robot>_mapping.toml): which human joint drives which robot
joint, with a gain and an offset, the toe joint's rule and the sagittal curves to keep. The
steps, for every frame at once:

1. Scale: lengths along the walk's direction and heights by the legs' ratio k (hip height over
   the sole, standing straight), lengths across it by the hips' ratio (so the robot's feet keep
   the human's step width relative to its own hips, and do not collide), time by sqrt(k): equal
   Froude number (Alexander 1984), as pipeline/retime.to_body does for digital humans.
2. Footsteps: each human stance becomes a footprint, the robot's sole flat on the scaled ground
   (within ``planting.LEVEL_M`` the grounds of a level walk are one floor) where the human sole was at
   its flattest, turned as it was. The toe joint follows the human foot's pitch over that flat:
   from heel-off to toe-off the robot's foot pivots about its toe joint by the human foot's
   rise, the toe link flat on the footprint; where the human landed on the forefoot (stair
   descent) the robot does too, on its toe link at the footprint, and lowers its heel as the
   human did. In swing, the scaled human foot path, blended from where the robot's foot left to
   where it lands, kept above the floor and, mid-swing, above the raised footprint it leaves or
   lands on (a robot's foot longer than a scaled stair's tread must lift its heel over the tread
   it leaves, ``planting.over_treads``). Footprints at different levels are kept apart across their soles
   (``planting.apart``): no tread lies over another.
3. Pose: the waist follows the human hip centres' midpoint (scaled) and the pelvis's heading,
   upright (H7 has no waist joint); arms and neck take the mapped angles, clamped to the robot's
   limits (every clamp counted) and, rate-limited, to their speed limits; the legs are solved
   (biped.solve_legs, within the robot's limits) so that the ankles sit on the foot frames,
   lowered where a leg would overstretch. Leg speeds over the robot's limits slow the walk
   where they are (a time warp), never clip it.
4. Re-stabilize on the robot's own masses (pipeline/core/stabilize.py, the paper's torso
   compensation, hard joint limits) to a target ZMP on the robot's footprints: the human
   target's distance ahead of the ankle along the stance sole, scaled by k (dynamic
   similarity), kept on the toe link while the foot pivots; in double support moving from the
   trailing foot's to the leading foot's (retime.target_zmp). Where an ankle of the stabilized
   walk is left off its footstep frame (a leg held at a joint limit: H7's trailing hip at its
   30 deg extension at toe-off, once the base has moved forward for the ZMP), the base comes
   down there, smoothly, and the walk is stabilized again (``out_of_reach``, REACH_PASSES).

Quality, by Pinocchio's kinematics of the result (independent of the solver's): foot slide in
stance, floor penetration, joint position and speed limits, the ZMP's margin, the sagittal
curves' correlation with the human's. Pure functions; the stage is ``run``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from pipeline.body import robots, sides
from pipeline.core import biped as bp
from pipeline.core import filters, inverse_dynamics, planting, retime, stabilize, walk_tables
from pipeline.io import resources

ALONG = (0.05, 0.95)   # the target's place along a sole (0 heel ... 1 toe) stays within these


SPEED_MARGIN = 1.05    # a walk slowed for the speed limits leaves this much in hand


SLOWING_PASSES = 8     # slow where the legs are too fast: up to half for the IK's walk, the rest re-stabilized


SLOWING_SPREAD_S = 0.08   # a moment's slowing spreads this far either side, eased


REACH_PASSES = 3         # lowerings of the base where the stabilized walk's legs cannot reach their feet


REACH_TOL_M = 0.002      # an ankle this far from its footstep frame is out of reach


REACH_GAIN = 0.9         # a lowering is kept if it leaves at most this of the gap before it


REACH_SPREAD_S = 0.2     # a lowering spreads this far either side, smoothed (no jerk: the ZMP feels z'')


# the whole walk slowed at most this much beyond sqrt(k): the bound capture_quality judges it by
SLOWING_MAX = float(resources.schema_toml("quality.toml")["retarget_slowing"]["limit"])


ROBOT_WINDOW = np.radians(90.0)   # how far the stabilizer may turn a robot leg joint from the IK's walk


@dataclass(frozen=True)
class Mapping:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """How a human walk maps onto a robot.

    Joint by joint (a gain and an offset), its toe joint and the sagittal curves compared
    (schema/robots/<robot>_mapping.toml).

    Parameters
    ----------
    robot : str
        The robot's name.
    joints : dict of str to tuple
        Robot joint -> (human joint, gain, offset rad): the robot joint's angle is gain x the
        human joint's angle + offset.
    toe : str or None
        Template of the robot's toe joint names (``{s}``: the side letter), or None without one.
    toe_sign : float
        Sign of the toe joint's angle for the human foot's rise.
    toe_max_rad : float
        Largest toe joint angle, rad.
    heel_off_rad : float
        How far the human foot pitches past its flat stance before its heel has left the floor, rad.
    sagittal : dict of str to tuple
        Curve -> (robot joint template, human joint template, gain) of the sagittal curves whose
        shape the robot must keep (their correlation is reported by ``quality``).
    unmapped : dict of str to str, optional
        Human or robot joint -> why it is not mapped (documentation only).
    """
    robot: str
    joints: dict          # robot joint -> (human joint, gain, offset rad)
    toe: str | None       # toe joint template ({s})
    toe_sign: float
    toe_max_rad: float
    heel_off_rad: float
    sagittal: dict        # curve -> (robot template, human template, gain)
    unmapped: dict = field(default_factory=dict)


def load_mapping(path: str | Path | None = None, robot: str = "h7") -> Mapping:
    """Read a mapping file (default schema/robots/<robot>_mapping.toml).

    The file's angles are in degrees; the mapping's in radians.

    Parameters
    ----------
    path : str or pathlib.Path, optional
        The mapping file. Default: schema/robots/<robot>_mapping.toml.
    robot : str, default "h7"
        The robot whose default mapping file is read, and the mapping's robot name when the file
        does not give one.

    Returns
    -------
    Mapping
        The mapping.

    Raises
    ------
    ValueError
        When the file does not exist.
    """
    p = Path(path) if path else robots.ROBOTS / f"{robot}_mapping.toml"
    if not p.exists():
        raise ValueError(f"no mapping file {p}: write one like schema/robots/h7_mapping.toml")
    d = resources.read_toml(p)
    toe = d.get("toe", {})
    return Mapping(d.get("robot", robot),
                   {k: (v[0], float(v[1]), np.radians(float(v[2]))) for k, v in d.get("joints", {}).items()},
                   toe.get("joint"), float(toe.get("sign", -1.0)), np.radians(float(toe.get("max_deg", 45.0))),
                   np.radians(float(toe.get("heel_off_deg", 2.0))),
                   {k: (v[0], v[1], float(v[2])) for k, v in d.get("sagittal", {}).items()}, d.get("unmapped", {}))


def check_mapping(mapping: Mapping, human_model, robot_model) -> None:
    """Raise ValueError naming every joint of ``mapping`` that the human or robot model does not have.

    Parameters
    ----------
    mapping : Mapping
        The mapping checked (its joints and its toe joint).
    human_model : pinocchio.Model
        The digital human's model.
    robot_model : pinocchio.Model
        The robot's model.

    Raises
    ------
    ValueError
        When a joint the mapping names is missing from its model.
    """
    bad = [f"{r} (robot)" for r in mapping.joints if not robot_model.existJointName(r)]
    bad += [f"{h} (human)" for h, _, _ in mapping.joints.values() if not human_model.existJointName(h)]
    if mapping.toe:
        bad += [f"{mapping.toe.format(s=s)} (robot)" for s in sides.LETTERS if not robot_model.existJointName(mapping.toe.format(s=s))]
    if bad:
        raise ValueError(f"mapping names joints the models do not have: {', '.join(bad)}")


def _qi(model, name: str) -> int:
    return model.joints[model.getJointId(name)].idx_q


def standing_hip_height(b: bp.Biped) -> float:
    """Hip joint centres' mean height over the soles, standing straight (m).

    Parameters
    ----------
    b : biped.Biped
        The model's legs, in its standing pose (soles on z = 0).

    Returns
    -------
    float
        The mean height of the two hip joint centres, m.
    """
    R, p, _ = bp.legs_fk(b.legs, b.base_R[None], b.stand[None, :3], np.zeros((2, 1, b.legs.parent.size)), upto=1)
    return float(p[:, 0, 0, 2].mean())


def _hips(b: bp.Biped, Q: np.ndarray) -> np.ndarray:
    """(n, 3) midpoint of the hip joint centres."""
    _, p, _ = bp.legs_at(b, Q, upto=1)
    return p[:, :, 0].mean(axis=0)


def support(rb: bp.Biped, feet: planting.Feet) -> list:
    """Per frame, the support polygon of the robot's feet.

    The convex hull of the flat soles down and, for a foot on its toe, the toe link's part of
    the sole (walk_tables.support).

    Parameters
    ----------
    rb : biped.Biped
        The robot's legs and soles.
    feet : planting.Feet
        The robot's feet over the walk (footprints, contacts, heel off).

    Returns
    -------
    list of (k, 2) ndarray
        One entry per frame: the support polygon's corners (x, y), lab frame, m (two points where
        it is a segment).
    """
    toe_x = {s: planting.toe_pivot(rb, k, s)[0] for k, s in enumerate(sides.LETTERS)}
    return walk_tables.support(rb, feet.planted, feet.down, feet.heel_off, toe_x)


def along_soles(sole: dict, down: dict, target: np.ndarray | None) -> dict:
    """Where the human's target ZMP lies along each sole down, 0 heel ... 1 toe.

    Its projection on the heel-to-toe line while that foot alone is down, held over the
    stance's double supports (where the target is between the feet); without a target,
    planting.ROLL's roll over each stance. Clipped to ALONG (0.5 outside the stances).

    Parameters
    ----------
    sole : dict of {"l", "r"} to dict
        Sole points, side letter -> {"heel": (n, 3) ndarray, "toe": (n, 3) ndarray}, lab frame, m.
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that foot is down.
    target : (n, 2) ndarray or None
        The human's target ZMP (x, y), m, or None.

    Returns
    -------
    dict of {"l", "r"} to (n,) ndarray
        Side letter -> the target's place along the sole, 0 heel ... 1 toe (dimensionless).
    """
    out = {}
    for s in sides.LETTERS:
        n = len(down[s])
        u = np.full(n, np.nan)
        other = down[bp.other_side(s)]
        heel, toe = sole[s]["heel"][:, :2], sole[s]["toe"][:, :2]
        for a, b in bp.stances(down[s]):
            if target is None:
                u[a:b] = np.linspace(*planting.ROLL, b - a)
                continue
            v = toe[a:b] - heel[a:b]
            proj = ((target[a:b] - heel[a:b]) * v).sum(1) / np.maximum((v * v).sum(1), 1e-12)
            alone = ~other[a:b]
            if alone.any():
                idx = np.flatnonzero(alone)
                proj = proj[idx[np.clip(np.searchsorted(idx, np.arange(b - a)), 0, idx.size - 1)]]
            u[a:b] = proj
        out[s] = np.clip(np.nan_to_num(u, nan=0.5), *ALONG)
    return out


@dataclass
class Retargeted:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """A human walk retargeted to a robot and re-stabilized.

    Times, configurations before and after stabilization, the stabilizer's result and the feet,
    all at the robot's own samples (m of them; more than the human's where the walk was slowed).

    Parameters
    ----------
    t : (m,) ndarray
        Times of the robot's samples, s.
    Q : (m, nq) ndarray
        The robot's stabilized walk: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    Q_initial : (m, nq) ndarray
        The robot's walk before stabilization (as the legs' inverse kinematics solved it).
    res : stabilize.Result
        The stabilizer's result (final configurations, model ZMP before and after, log).
    target : (m, 2) ndarray
        Target ZMP (x, y) on the robot's footprints, m.
    floor : (m,) ndarray
        Height of the support plane of the target, m.
    feet : planting.Feet
        The robot's feet at its samples.
    polys : list of (k, 2) ndarray
        Per sample, the support polygon's corners (x, y), m.
    quality : dict
        The retarget_quality figures (``quality``).
    scale : float
        The legs' ratio k, robot over human (dimensionless).
    time_scale : float
        Robot time over human time, overall (dimensionless).
    frames : (m,) ndarray, optional
        Where each robot sample falls on the human walk (fractional frame index).
    """
    t: np.ndarray
    Q: np.ndarray              # (n, nq) the robot's stabilized walk
    Q_initial: np.ndarray      # before stabilization
    res: stabilize.Result
    target: np.ndarray
    floor: np.ndarray
    feet: planting.Feet
    polys: list
    quality: dict
    scale: float               # the legs' ratio k
    time_scale: float          # robot time / human time, overall
    frames: np.ndarray | None = None   # where each robot sample falls on the human walk (fractional frame index)


def retarget(hb: bp.Biped, rb: bp.Biped, mapping: Mapping, t: np.ndarray, Qh: np.ndarray, down: dict,  # noqa: PLR0915 - the retarget's steps 1-4 in order
             target_h: np.ndarray | None = None, method: str = "paper", gain_k: float = 0.6,
             tolerance_mm: float = 1.0, max_iterations: int = 20) -> Retargeted:
    """A stabilized human walk as a stabilized walk of the robot ``rb`` (the module's steps 1-4).

    1. Scale: lengths along the walk's direction and heights by the legs' ratio k, lengths across
       it by the hips' ratio, time by sqrt(k) (equal Froude number, Alexander 1984).
    2. Footsteps: each human stance a footprint of the robot's sole (planting.robot_feet).
    3. Pose: the waist on the scaled hips and the pelvis's heading, upright; the mapped joints
       clamped to the robot's limits (and, for those that do not carry the walk, rate-limited to
       their speed limits); the legs solved to the foot frames. Leg speeds over the robot's
       limits slow the walk where they are (a time warp).
    4. Re-stabilize on the robot's own masses (the paper's torso compensation) to a target ZMP
       on the robot's footprints, the base lowered where a leg cannot reach (``within_reach``).

    Parameters
    ----------
    hb : biped.Biped
        The digital human's legs and soles.
    rb : biped.Biped
        The robot's legs and soles.
    mapping : Mapping
        How the human's joints map onto the robot's.
    t : (n,) ndarray
        Times of the human walk's samples, s, evenly spaced.
    Qh : (n, nq_human) ndarray
        The human walk: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    down : dict of {"l", "r"} to (n,) bool ndarray
        Side letter -> whether that human foot is down.
    target_h : (n, 2) ndarray, optional
        The target ZMP (x, y) the human walk was stabilized to, m. Default: planting.ROLL's roll
        along each stance.
    method : str, default "paper"
        Stabilization method: ``"paper"`` (gain K) or ``"newton"``.
    gain_k : float, default 0.6
        Gain K of the paper's iteration, in (0, 1] (dimensionless).
    tolerance_mm : float, default 1.0
        Tolerance on the mean ZMP error, mm.
    max_iterations : int, default 20
        Most iterations of the stabilizer.

    Returns
    -------
    Retargeted
        The robot's walk, its stabilization, feet, support polygons and quality figures.

    Raises
    ------
    ValueError
        When the mapping names joints the models lack, or a foot is never down.

    References
    ----------
    .. [1] Alexander (1984): dynamic similarity, equal Froude number.
    .. [2] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function".
    """
    t0 = time.perf_counter()
    rm = rb.model
    check_mapping(mapping, hb.model, rm)
    for s, side in (("l", "left"), ("r", "right")):
        if not down[s].any():
            raise ValueError(f"the {side} foot is never down: no footprint to put the robot's foot on")
    n = len(t)
    k = standing_hip_height(rb) / standing_hip_height(hb)
    hip_w = lambda b: float(np.linalg.norm(b.legs.M[0, 0, :3, 3] - b.legs.M[1, 0, :3, 3]))     # noqa: E731
    kw = hip_w(rb) / hip_w(hb)
    hips = _hips(hb, Qh)
    d = hips[-1, :2] - hips[0, :2]
    R_rel = bp.base_rotations(Qh) @ hb.base_R.T
    heading = np.unwrap(np.arctan2(R_rel[:, 1, 0], R_rel[:, 0, 0]))
    if np.linalg.norm(d) < 1e-3:
        d = np.array([np.cos(heading[0]), np.sin(heading[0])])
    d = d / np.linalg.norm(d)
    across = np.array([-d[1], d[0]])
    p0 = hips[0, :2].copy()
    sole = bp.sole_points(hb, Qh)
    z0 = min(float(np.minimum(sole[s]["heel"][:, 2], sole[s]["toe"][:, 2])[down[s]].min()) for s in sides.LETTERS)

    def scale(p: np.ndarray) -> np.ndarray:
        """Human lab points scaled to the robot (step 1).

        About the first hip midpoint: along the walk's direction by k, across it by the hips'
        ratio, heights over the lowest sole point down by k.

        Parameters
        ----------
        p : (n, 3) ndarray
            Points of the human walk, lab frame, m.

        Returns
        -------
        (n, 3) ndarray
            The points at the robot's scale, m.
        """
        rel = p[:, :2] - p0
        xy = p0 + k * (rel @ d)[:, None] * d + kw * (rel @ across)[:, None] * across
        return np.column_stack([xy, k * (p[:, 2] - z0)])

    centre, top, yaw, pitch = {}, {}, {}, {}
    for s in sides.LETTERS:
        heel, toe = sole[s]["heel"], sole[s]["toe"]
        v = toe - heel
        centre[s] = scale(0.5 * (heel + toe))
        top[s] = np.maximum(heel[:, 2], toe[:, 2])
        yaw[s] = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
        pitch[s] = np.arctan2(-v[:, 2], np.linalg.norm(v[:, :2], axis=1))
    # the human target's distance ahead of the ankle, scaled by k, is the robot's (dynamic similarity)
    along = along_soles(sole, down, target_h)
    for s in sides.LETTERS:
        (hx, tx), (rx, rtx) = hb.sole[s][:2, 0], rb.sole[s][:2, 0]
        along[s] = np.clip((k * (hx + along[s] * (tx - hx)) - rx) / (rtx - rx), *ALONG)
    feet = planting.robot_feet(rb, mapping, centre, top, yaw, pitch, down, along)

    # the robot's pose: waist upright on the pelvis's heading, at the scaled hips
    Q = np.tile(rb.stand, (n, 1))
    hip_off = rb.legs.M[:, 0, :3, 3].mean(axis=0)
    base = scale(hips) - bp.base_rotation(rb, heading) @ hip_off
    clamps, worst = 0, 0.0
    lo, hi = rm.lowerPositionLimit, rm.upperPositionLimit
    dt_h = float(np.median(np.diff(t)))
    vlim = rm.velocityLimit[6:]
    carrying = np.isin(np.arange(7, rm.nq), rb.legs.idx_q)
    for rj, (hj, gain, offset) in mapping.joints.items():
        i = _qi(rm, rj)
        v = gain * Qh[:, _qi(hb.model, hj)] + offset
        c = np.clip(v, lo[i], hi[i])
        if not carrying[i - 7]:   # a leg's is only the IK's first guess
            # a joint that does not carry the walk is clamped to its speed limit at the walk's
            # own pace, not a reason to slow the walk
            c = filters.rate_limit(c, np.sqrt(k) * dt_h, vlim[i - 7] / SPEED_MARGIN)
            changed = ~np.isclose(c, v, rtol=0.0, atol=1e-9)
            clamps += int(changed.sum())
            worst = max(worst, float(np.abs(c - v).max()))
        Q[:, i] = c
    if mapping.toe:
        for s in sides.LETTERS:
            i = _qi(rm, mapping.toe.format(s=s))
            Q[:, i] = np.clip(feet.toe[s], lo[i], hi[i])

    # leg joints over their speed limits slow the walk where they are, the path kept: first
    # for the speeds the legs' inverse kinematics asks, then for the stabilized walk's
    slow, best = np.ones(n), None
    pivots = {s: planting.toe_pivot(rb, i, s) for i, s in enumerate(sides.LETTERS)}
    too_fast = lambda Qx, dt: (np.abs(np.gradient(Qx[:, 7:], dt, axis=0)) / vlim)[:, carrying].max(axis=1)  # noqa: E731
    for attempt in range(SLOWING_PASSES):
        w = _warp(slow, t)
        dt = np.sqrt(k) * w.step
        Qw, feet_w = _at(w, Q), _feet_at(w, feet, pivots)
        down_w = feet_w.down
        frames_ = {s: bp.step_frames(feet_w.rows[s]) for s in sides.LETTERS}
        base_w, base_R = _at(w, base), bp.base_rotation(rb, _at(w, heading))
        TR, Tp, below = bp.leg_targets(rb, frames_, Qw)
        base_w[:, 2] -= stabilize.reach_drop(rb, base_w, base_R, Tp, dt)
        sol = bp.solve_legs(rb.legs, base_R, base_w, TR, Tp, planting.bent_start(rb, below[..., :bp.CHAIN]), below)
        Qw = bp.assemble(rb, base_w, base_R, Qw, sol)
        fast = too_fast(Qw, dt)
        if fast.max() > 1.0 and attempt < SLOWING_PASSES // 2:
            slower = _slower(w, slow, fast, t)
            if not np.array_equal(slower, slow):      # else at SLOWING_MAX: stabilized as it is
                slow = slower
                continue
        target, floor, _ = retime.target_zmp(planting.footprint_soles(rb, feet_w), down_w, feet_w.roll)
        # Qw, the walk before re-stabilization, is kept as the IK solved it
        res = within_reach(rb, Qw, frames_, dt, partial(
            stabilize.stabilize, rb, feet=frames_, target=target, floor_z=floor, dt=dt, K=gain_k,
            tol_m=tolerance_mm * 1e-3, max_iter=max_iterations, method=method, slack=0.0, window=ROBOT_WINDOW))
        fast = too_fast(res.Q, dt)
        score = (not res.converged, fast.max() > 1.0, res.log[-1]["mean_mm"])
        if best is None or score < best[0]:
            best = (score, w, Qw, feet_w, target, floor, res)
        if fast.max() <= 1.0 or not res.converged:
            break
        slower = _slower(w, slow, fast, t)
        if np.array_equal(slower, slow):       # at SLOWING_MAX
            break
        slow = slower
    _, w, Qw, feet_w, target, floor, res = best
    dt = np.sqrt(k) * w.step
    tr = t[0] + dt * np.arange(len(w.x))
    polys = support(rb, feet_w)
    out = Retargeted(tr, res.Q, Qw, res, target, floor, feet_w, polys, {}, k, float((tr[-1] - t[0]) / (t[-1] - t[0])))
    out.quality = quality(rb, mapping, hb, _at(w, Qh, quaternion=True), out, clamps, worst)
    out.quality["slowed_max"] = float(w.slow.max())
    out.quality["slowed_pct"] = 100.0 * float(np.mean(w.slow > 1.0 + 1e-6))
    out.quality["retarget_ms"] = 1e3 * (time.perf_counter() - t0)
    out.frames = w.x
    return out


def within_reach(rb: bp.Biped, Q0: np.ndarray, frames: dict, dt: float, stabilized) -> stabilize.Result:
    """A walk stabilized, its base lowered where a leg cannot reach its foot and stabilized again.

    Where a leg held at a joint limit leaves its ankle more than REACH_TOL_M from its footstep
    frame (``out_of_reach``), the base is lowered by that gap, spread REACH_SPREAD_S either
    side, and the walk stabilized again, up to REACH_PASSES times; a pass is kept while it
    closes at least 1 - REACH_GAIN of the largest gap and keeps the stabilization converged.

    Parameters
    ----------
    rb : biped.Biped
        The robot's legs.
    Q0 : (n, nq) ndarray
        The walk: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    frames : dict of {"l", "r"} to (n, 4, 4) ndarray
        Side letter -> the footstep frames the ankles must keep (lab frame, m).
    dt : float
        Sampling interval of the walk, s.
    stabilized : callable
        Q (n, nq) -> stabilize.Result: the stabilizer.

    Returns
    -------
    stabilize.Result
        The last kept pass's stabilization.
    """
    res, gap, lowered = None, None, Q0
    for _ in range(REACH_PASSES + 1):
        tried = stabilized(lowered)
        left = out_of_reach(rb, tried.Q, frames)
        if res is not None and (left.max() > REACH_GAIN * gap.max() or (res.converged and not tried.converged)):
            break
        res, gap = tried, left
        if gap.max() <= REACH_TOL_M:
            break
        lowered = lowered.copy()
        lowered[:, 2] -= filters.envelope(gap, round(REACH_SPREAD_S / dt))
    return res


def out_of_reach(rb: bp.Biped, Q: np.ndarray, frames: dict) -> np.ndarray:
    """The larger of the two ankles' distances from their footstep frames, per frame.

    A leg held at a joint limit leaves its foot behind.

    Parameters
    ----------
    rb : biped.Biped
        The robot's legs.
    Q : (n, nq) ndarray
        Configurations: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    frames : dict of {"l", "r"} to (n, 4, 4) ndarray
        Side letter -> the footstep frames the ankles should be on (lab frame, m).

    Returns
    -------
    (n,) ndarray
        The larger distance of the two, m.
    """
    _, at = bp.footstep_frames(rb, Q)
    return np.max([np.linalg.norm(at[s][:, :3, 3] - frames[s][:, :3, 3], axis=1) for s in sides.LETTERS], axis=0)


@dataclass
class Warp:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """A robot walk's clock against the human walk it follows.

    Where the walk was slowed for the robot's speed limits.

    Parameters
    ----------
    x : (m,) ndarray
        Where each robot sample falls on the human walk (fractional frame index).
    slow : (n,) ndarray
        Each human frame's slowing beyond sqrt(k) (>= 1, dimensionless).
    step : float
        Human seconds per robot sample, before sqrt(k), s.
    """
    x: np.ndarray          # (m,) where each robot sample falls on the human walk (fractional frame index)
    slow: np.ndarray       # (n,) each human frame's slowing beyond sqrt(k) (>= 1)
    step: float            # human seconds per robot sample, before sqrt(k)


def _warp(slow: np.ndarray, t: np.ndarray) -> Warp:
    """The robot's clock for a human walk at times t (s, evenly sampled) slowed by ``slow``
    (n,) per frame beyond the dynamic similarity's sqrt(k): the slowing spread over
    SLOWING_SPREAD_S and eased in and out (no jerk), robot samples evenly spaced from the walk's
    first frame to its last, about one human step apart in slowed time."""
    from scipy.ndimage import maximum_filter1d
    dt = float(np.median(np.diff(t)))
    f = np.maximum(np.asarray(slow, float), 1.0)
    if f.max() > 1.0:
        w = max(3, int(round(SLOWING_SPREAD_S / dt)) | 1)
        wide = maximum_filter1d(f, size=2 * w + 1, mode="nearest")
        hann = np.hanning(w + 2)[1:-1]
        f = np.maximum(np.convolve(np.pad(wide, w, mode="edge"), hann / hann.sum(), mode="same")[w:-w], f)
    tau = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))])     # human seconds, slowed
    m = max(2, int(round(tau[-1] / dt)) + 1)
    return Warp(np.interp(np.linspace(0.0, tau[-1], m), tau, np.arange(len(t), dtype=float)), f, tau[-1] / (m - 1))


def _slower(w: Warp, slow: np.ndarray, ratio: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``slow`` (n,) raised where the walk sampled by ``w`` still exceeds the speed limits
    (``ratio`` per robot sample): the slowing applied there (spread included) times how much
    too fast it is, with SPEED_MARGIN in hand; the rise scaled back so that the whole walk (at
    times t, s) is slowed at most SLOWING_MAX (what is still too fast then is reported, not
    slowed further)."""
    over = np.ones(len(slow))
    for i in (np.floor(w.x), np.ceil(w.x)):
        np.maximum.at(over, np.clip(i.astype(int), 0, len(slow) - 1), np.where(ratio > 1.0, ratio * SPEED_MARGIN, 1.0))
    raised = np.where(over > 1.0, np.maximum(slow, w.slow * over), slow)

    def overall(f):       # robot time over the walk's, beyond sqrt(k)
        ww = _warp(f, t)
        return ww.step * (len(ww.x) - 1) / (t[-1] - t[0])

    if overall(raised) <= SLOWING_MAX:
        return raised
    lo, hi = 0.0, 1.0              # the share of the rise kept, by bisection (overall grows with it)
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if overall(slow + mid * (raised - slow)) <= SLOWING_MAX else (lo, mid)
    return slow + lo * (raised - slow)


def _at(w: Warp, a: np.ndarray, quaternion: bool = False) -> np.ndarray:
    """a (n, ...) linearly interpolated at the warp's robot samples (a base quaternion renormalised)."""
    i0 = np.clip(np.floor(w.x).astype(int), 0, len(a) - 1)
    i1 = np.minimum(i0 + 1, len(a) - 1)
    u = (w.x - i0).reshape((-1,) + (1,) * (np.ndim(a) - 1))
    out = (1 - u) * a[i0] + u * a[i1]
    if quaternion:
        out[:, 3:7] /= np.linalg.norm(out[:, 3:7], axis=1, keepdims=True)
    return out


def _nearest(w: Warp, a: np.ndarray) -> np.ndarray:
    return a[np.clip(np.rint(w.x).astype(int), 0, len(a) - 1)]


def _around(w: Warp, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A flag on the two human frames around each of the warp's robot samples."""
    i0 = np.clip(np.floor(w.x).astype(int), 0, len(a) - 1)
    return a[i0], a[np.minimum(i0 + 1 - (w.x == i0), len(a) - 1)]


def _feet_at(w: Warp, f: planting.Feet, pivot: dict) -> planting.Feet:
    """The feet at the warp's robot samples: paths interpolated, contacts and footprints nearest,
    and a foot on its toe pitched about its toe joint ``pivot`` (side -> (3,)) by the
    interpolated pitch (interpolating its frame would move the toe along a chord)."""
    lin = lambda d: {s: _at(w, v) for s, v in d.items()}       # noqa: E731
    near = lambda d: {s: _nearest(w, v) for s, v in d.items()}  # noqa: E731
    rows, planted = lin(f.rows), near(f.planted)
    # a foot is down between two frames it is down on (an interpolated foot never slides), and on
    # its toe next to a frame it is on its toe (its pitch interpolated is no flat)
    down = {s: np.logical_and(*_around(w, v)) for s, v in f.down.items()}
    flight = ~(down["l"] | down["r"])      # between two frames of a walk with no double support
    for s in down:
        down[s][flight] = _nearest(w, f.down[s])[flight]
    heel_off = {s: np.logical_or(*_around(w, v)) for s, v in f.heel_off.items()}
    roll = lin(f.roll)
    for s in rows:
        on = down[s] & heel_off[s]
        flat = np.column_stack([planted[s][on], np.zeros(on.sum())])
        rows[s][on] = planting.pivot_rows(flat, pivot[s], rows[s][on, 4])
        roll[s][on] = np.maximum(*_around(w, f.roll[s]))[on]     # the centre of pressure on the toe's part
    return planting.Feet(rows, down, heel_off, lin(f.toe), planted, near(f.ground), roll, f.footprints,
                         f.toe_clamps, near(f.heel_on))


def _corners(rb: bp.Biped, Q: np.ndarray) -> dict:
    """side -> (heel (n, 3), toe (n, 3), lowest sole corner height (n,)) by Pinocchio."""
    import pinocchio as pin
    m, data = rb.model, rb.model.createData()
    ids = {s: (m.getFrameId(f"foot_{s}_heel"), m.getFrameId(f"foot_{s}_toe")) for s in sides.LETTERS}
    out = {s: (np.zeros((len(Q), 3)), np.zeros((len(Q), 3)), np.zeros(len(Q))) for s in sides.LETTERS}
    hw = float(np.abs(rb.sole["l"][0, 1]))
    for i, q in enumerate(Q):
        pin.framesForwardKinematics(m, data, q)
        for s, (fh, ft) in ids.items():
            low = np.inf
            for j, f in enumerate((fh, ft)):
                M = data.oMf[f]
                out[s][j][i] = M.translation
                low = min(low, M.translation[2] - hw * abs(M.rotation[2, 1]))
            out[s][2][i] = low
    return out


def quality(rb: bp.Biped, mapping: Mapping, hb: bp.Biped, Qh: np.ndarray, r: Retargeted, clamps: int, worst: float) -> dict:
    """The retarget_quality figures of a result (by Pinocchio's kinematics of r.Q).

    Parameters
    ----------
    rb : biped.Biped
        The robot's legs and model.
    mapping : Mapping
        The mapping (its sagittal curves are compared).
    hb : biped.Biped
        The digital human's legs and model.
    Qh : (m, nq_human) ndarray
        The human walk at the robot's samples: base position (m), base quaternion (x, y, z, w),
        joint angles (rad).
    r : Retargeted
        The retargeted walk.
    clamps : int
        Samples of the mapped joints that do not carry the walk (not the legs) changed by clamping
        to the robot's position and speed limits.
    worst : float
        The largest of those changes, rad.

    Returns
    -------
    dict
        The figures: ``frames``, ``scale``, ``time_scale``, ``clamps`` (toe clamps included),
        ``clamp_worst_deg``, ``leg_limit_frames``, ``limit_violations``, ``limit_worst_deg``,
        ``max_velocity_ratio``, ``velocity_violations``, ``foot_slide_mm``, ``penetration_mm``,
        ``min_margin_mm``, ``iterations``, ``converged``, ``initial_mean_mm``,
        ``final_mean_mm``, ``final_max_mm`` and ``corr_<curve>`` per sagittal curve (the lower
        of the two sides' correlations).
    """
    rm, Q, feet = rb.model, r.Q, r.feet
    pts = _corners(rb, Q)
    slide, pen = 0.0, 0.0
    for s in sides.LETTERS:
        heel, toe, low = pts[s]
        for a, b in bp.stances(feet.down[s]):
            flat = ~feet.heel_off[s][a:b]
            slide = max(slide, float(np.linalg.norm(toe[a:b] - toe[a], axis=1).max()))
            if flat.any():
                hh = heel[a:b][flat]
                slide = max(slide, float(np.linalg.norm(hh - hh[0], axis=1).max()))
        pen = max(pen, float(np.clip(feet.ground[s] - low, 0.0, None).max()))
    lo, hi = rm.lowerPositionLimit[7:], rm.upperPositionLimit[7:]
    over = np.maximum(Q[:, 7:] - hi, lo - Q[:, 7:])
    V = np.gradient(Q[:, 7:], r.t, axis=0)
    vratio = np.abs(V) / rm.velocityLimit[6:]
    margins = inverse_dynamics.margins(r.polys, r.res.zmp)[1:-1]
    legs_q = rb.legs.idx_q[:, :bp.CHAIN].ravel()
    at_limit = int((np.isclose(Q[:, legs_q], rm.lowerPositionLimit[legs_q]) |
                    np.isclose(Q[:, legs_q], rm.upperPositionLimit[legs_q])).sum())
    corr = {}
    for name, (rt, ht, gain) in mapping.sagittal.items():
        cs = [np.corrcoef(Q[:, _qi(rm, rt.format(s=s))], gain * Qh[:, _qi(hb.model, ht.format(s=s))])[0, 1]
              for s in sides.LETTERS]
        corr[f"corr_{name}"] = float(np.min(cs))
    last = r.res.log[-1]
    return {"frames": len(Q), "scale": r.scale, "time_scale": r.time_scale,
            "clamps": clamps + feet.toe_clamps, "clamp_worst_deg": float(np.degrees(worst)),
            "leg_limit_frames": at_limit, "limit_violations": int((over > 1e-9).sum()),
            "limit_worst_deg": float(np.degrees(max(over.max(), 0.0))),
            "max_velocity_ratio": float(vratio.max()), "velocity_violations": int((vratio > 1.0 + 1e-9).sum()),
            "foot_slide_mm": 1e3 * slide, "penetration_mm": 1e3 * pen,
            "min_margin_mm": 1e3 * float(np.nanmin(margins)), "iterations": int(last["iteration"]),
            "converged": r.res.converged, "initial_mean_mm": r.res.log[0]["mean_mm"],
            "final_mean_mm": last["mean_mm"], "final_max_mm": last["max_mm"], **corr}
