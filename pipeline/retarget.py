"""A stabilized human walk as a dynamically stable walk of a humanoid robot (H7 by default).

The mapping is data (schema/robots/<robot>_mapping.toml): which human joint drives which robot
joint, with a gain and an offset, the toe joint's rule and the sagittal curves to keep. The
steps, for every frame at once:

1. Scale: lengths along the walk's direction and heights by the legs' ratio k (hip height over
   the sole, standing straight), lengths across it by the hips' ratio (so the robot's feet keep
   the human's step width relative to its own hips, and do not collide), time by sqrt(k): equal
   Froude number (Alexander 1984), as pipeline/retime.to_body does for digital humans.
2. Footsteps: each human stance becomes a footprint, the robot's sole flat on the scaled ground
   (within ``LEVEL_M`` the grounds of a level walk are one floor) where the human sole was at
   its flattest, turned as it was. The toe joint follows the human foot's pitch over that flat:
   from heel-off to toe-off the robot's foot pivots about its toe joint by the human foot's
   rise, the toe link flat on the footprint; where the human landed on the forefoot (stair
   descent) the robot does too, on its toe link at the footprint, and lowers its heel as the
   human did. In swing, the scaled human foot path, blended from where the robot's foot left to
   where it lands, kept above the floor.
3. Pose: the waist follows the human hip centres' midpoint (scaled) and the pelvis's heading,
   upright (H7 has no waist joint); arms and neck take the mapped angles, clamped to the robot's
   limits (every clamp counted); the legs are solved (biped.solve_legs, within the robot's
   limits) so that the ankles sit on the foot frames, lowered where a leg would overstretch.
   Joint speeds over the robot's limits slow the whole walk down, never clip it.
4. Re-stabilize on the robot's own masses (pipeline/stabilize.py, the paper's torso
   compensation, hard joint limits) to a target ZMP on the robot's footprints: the human
   target's distance ahead of the ankle along the stance sole, scaled by k (dynamic
   similarity), kept on the toe link while the foot pivots; in double support moving from the
   trailing foot's to the leading foot's (retime.target_zmp).

Quality, by Pinocchio's kinematics of the result (independent of the solver's): foot slide in
stance, floor penetration, joint position and speed limits, the ZMP's margin, the sagittal
curves' correlation with the human's. Pure functions; the stage is ``run``.
"""
from __future__ import annotations

import time
import tomllib
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from . import biped as bp
from . import dynamics, gait, retime, robots, stabilize, store, synthesize

RETARGET_VERSION = "6"
LEVEL_M = 0.01         # grounds within this (robot scale) are one level floor
TOE_INSIDE = 0.25      # a pivoting foot's centre of pressure at least this far along its toe link
ALONG = (0.05, 0.95)   # the target's place along a sole (0 heel ... 1 toe) stays within these
SPEED_MARGIN = 1.05    # a walk slowed for the speed limits leaves this much in hand
SWING_CLEARANCE_M = 0.01   # a swinging sole's least height over the floor mid-swing (less near its ends)
TABLES = ("h7_trajectories", "retarget_quality", "pelvis_pose", "zmp", "stability", "stabilization", "walks")


@dataclass(frozen=True)
class Mapping:
    robot: str
    joints: dict          # robot joint -> (human joint, gain, offset rad)
    toe: str | None       # toe joint template ({s})
    toe_sign: float
    toe_max_rad: float
    heel_off_rad: float
    sagittal: dict        # curve -> (robot template, human template, gain)
    unmapped: dict = field(default_factory=dict)


def load_mapping(path: str | Path | None = None, robot: str = "h7") -> Mapping:
    """A mapping file (default schema/robots/<robot>_mapping.toml)."""
    p = Path(path) if path else robots.ROBOTS / f"{robot}_mapping.toml"
    if not p.exists():
        raise ValueError(f"no mapping file {p}: write one like schema/robots/h7_mapping.toml")
    d = tomllib.loads(p.read_text())
    toe = d.get("toe", {})
    return Mapping(d.get("robot", robot),
                   {k: (v[0], float(v[1]), np.radians(float(v[2]))) for k, v in d.get("joints", {}).items()},
                   toe.get("joint"), float(toe.get("sign", -1.0)), np.radians(float(toe.get("max_deg", 45.0))),
                   np.radians(float(toe.get("heel_off_deg", 2.0))),
                   {k: (v[0], v[1], float(v[2])) for k, v in d.get("sagittal", {}).items()}, d.get("unmapped", {}))


def check_mapping(mapping: Mapping, human_model, robot_model) -> None:
    bad = [f"{r} (robot)" for r in mapping.joints if not robot_model.existJointName(r)]
    bad += [f"{h} (human)" for h, _, _ in mapping.joints.values() if not human_model.existJointName(h)]
    if mapping.toe:
        bad += [f"{mapping.toe.format(s=s)} (robot)" for s in bp.SIDES if not robot_model.existJointName(mapping.toe.format(s=s))]
    if bad:
        raise ValueError(f"mapping names joints the models do not have: {', '.join(bad)}")


def _qi(model, name: str) -> int:
    return model.joints[model.getJointId(name)].idx_q


def standing_hip_height(b: bp.Biped) -> float:
    """Hip joint centres' mean height over the soles, standing straight (m)."""
    R, p, _ = bp.legs_fk(b.legs, b.base_R[None], b.stand[None, :3], np.zeros((2, 1, b.legs.parent.size)), upto=1)
    return float(p[:, 0, 0, 2].mean())


def _hips(b: bp.Biped, Q: np.ndarray) -> np.ndarray:
    """(n, 3) midpoint of the hip joint centres."""
    _, p, _ = bp.legs_fk(b.legs, bp.base_rotations(Q), Q[:, :3], np.stack([Q[:, b.legs.idx_q[k]] for k in range(2)]), upto=1)
    return p[:, :, 0].mean(axis=0)


def _levels(z: list[float]) -> list[float]:
    """Grounds within LEVEL_M of the previous one's level are that level (one floor, not steps of mm)."""
    out, level = [], None
    for v in z:
        level = v if level is None or abs(v - level) > LEVEL_M else level
        out.append(level)
    return out


def _pivot(row: np.ndarray, P: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Foot frame rows (x, y, z, yaw, pitch) of flat rows pitched by theta (toes down +) about
    the point P (3,) of the footstep frame (the toe joint) instead of the frame's origin."""
    c, s = np.cos(theta), np.sin(theta)
    dx, dz = P[0] - (c * P[0] + s * P[2]), P[2] - (-s * P[0] + c * P[2])
    out = row.copy()
    out[:, 0] += np.cos(row[:, 3]) * dx
    out[:, 1] += np.sin(row[:, 3]) * dx
    out[:, 2] += dz
    out[:, 4] = theta
    return out


@dataclass
class Feet:
    rows: dict            # side -> (n, 5) the robot foot frames x, y, z, yaw, pitch
    down: dict            # side -> (n,) bool
    heel_off: dict        # side -> (n,) bool: pivoting on the toe
    toe: dict             # side -> (n,) toe joint angle, rad
    planted: dict         # side -> (n, 4) x, y, z, yaw of the current (or last) footprint
    ground: dict          # side -> (n,) floor height under the foot (its footprint's; in swing the lower)
    roll: dict            # side -> (n,) centre of pressure along the sole, 0 heel ... 1 toe
    footprints: list      # (side, x, y, z, yaw) in order of landing
    toe_clamps: int = 0


def toe_pivot(rb: bp.Biped, k: int, s: str) -> np.ndarray:
    """(3,) the toe joint of leg k (side s) in its footstep frame; a foot without one: its tip."""
    if rb.legs.parent.size > bp.CHAIN:
        return (rb.ankle_in_step[s] @ np.r_[rb.legs.M[k, bp.CHAIN, :3, 3], 1.0])[:3]
    return np.array([rb.sole[s][1, 0], 0.0, 0.0])


def robot_feet(rb: bp.Biped, mapping: Mapping, centre: dict, top: dict, yaw: dict, pitch: dict, down: dict,
               along: dict) -> Feet:
    """The robot's foot frames from the scaled human sole centres side -> (n, 3), the higher of
    the heel and toe (n,), the human feet's yaw and pitch (toes down +), contacts and where the
    human's target ZMP was along each sole (n,) (see the module's steps 2 and 4): the robot's
    sole goes where the scaled human sole was."""
    n = len(down["l"])
    out = Feet({}, down, {}, {}, {}, {}, {}, [])
    # one floor for both feet: the grounds of all stances in the order they begin
    stance_of = {s: bp.stances(down[s]) for s in bp.SIDES}
    order = sorted((a, s, j) for s in bp.SIDES for j, (a, _) in enumerate(stance_of[s]))
    levels = _levels([float(centre[s][stance_of[s][j][0]:stance_of[s][j][1], 2].min()) for _, s, j in order])
    ground_of = {s: [0.0] * len(stance_of[s]) for s in bp.SIDES}
    for (_, s, j), level in zip(order, levels):
        ground_of[s][j] = level
    for k, s in enumerate(bp.SIDES):
        hx, tx = rb.sole[s][0, 0], rb.sole[s][1, 0]
        cx = 0.5 * (hx + tx)
        P = toe_pivot(rb, k, s)
        f = (P[0] - hx) / (tx - hx)                      # where the toe link starts along the sole
        mapped = np.column_stack([centre[s], yaw[s], pitch[s]])
        cp, sp = np.cos(mapped[:, 4]), np.sin(mapped[:, 4])
        mapped[:, 0] -= cx * np.cos(mapped[:, 3]) * cp
        mapped[:, 1] -= cx * np.sin(mapped[:, 3]) * cp
        mapped[:, 2] += cx * sp
        rows, off, toe = mapped.copy(), np.zeros(n, bool), np.zeros(n)
        planted, ground, roll = np.zeros((n, 4)), np.zeros(n), np.full(n, 0.5)
        stances, grounds = stance_of[s], ground_of[s]
        # the flattest frame of a stance: its heel and toe both lowest; its pitch is the foot's flat
        # (a stance the walk starts in may have no flat frame: it takes the other stances')
        flats = [a + int(np.argmin(top[s][a:b])) for a, b in stances]
        whole = [pitch[s][f] for (a, b), f in zip(stances, flats) if a > 0 and b < n]
        for (a, b), gz, flat in zip(stances, grounds, flats):
            ref = float(np.median(whole)) if a == 0 and whole else pitch[s][flat]
            rise = pitch[s][a:b] - ref
            # the footprint: the foot at its flattest, its pitch about the toe undone
            fp = _pivot(mapped[flat:flat + 1], P, -np.atleast_1d(max(rise[flat - a], 0.0)))[0]
            fp[2], fp[4] = gz, 0.0
            after = np.arange(a, b) >= flat
            below = np.flatnonzero(after & (rise <= mapping.heel_off_rad))
            h = a + int(below[-1]) + 1 if below.size else b
            piv = np.arange(a, b) >= h
            # landed on the forefoot (stair descent), the heel still coming down: it pivots until flat
            flat_at = np.flatnonzero(rise <= mapping.heel_off_rad)
            piv[:flat_at[0] if flat_at.size else b - a] = True
            theta = np.where(piv, np.clip(rise - mapping.heel_off_rad, 0.0, None), 0.0)
            out.toe_clamps += int((theta > mapping.toe_max_rad).sum())
            theta = np.minimum(theta, mapping.toe_max_rad)
            rows[a:b] = np.where(piv[:, None], _pivot(np.tile(fp, (b - a, 1)), P, theta), fp)
            off[a:b] = piv
            toe[a:b] = mapping.toe_sign * theta
            planted[a:b] = fp[:4]
            ground[a:b] = gz
            # the centre of pressure where the human's target was along the sole, on the toe link
            # while the foot pivots
            u_toe = f + TOE_INSIDE * (1 - f)
            roll[a:b] = np.where(piv, np.maximum(along[s][a:b], u_toe), along[s][a:b])
            out.footprints.append((a, s, *fp[:4]))
        # swings: the human path, blended from where the robot's foot left to where it lands
        for a, b in [(0, stances[0][0])] + [(stances[j][1], stances[j + 1][0]) for j in range(len(stances) - 1)] \
                + [(stances[-1][1], n)]:
            if b <= a:
                continue
            last, nxt = a - 1, b
            d0 = rows[last] - mapped[last] if last >= 0 else None
            d1 = rows[nxt] - mapped[nxt] if nxt < n else None
            d0 = d1 if d0 is None else d0
            d1 = d0 if d1 is None else d1
            span = (nxt - last) if last >= 0 and nxt < n else max(b - a, 1)
            u = (np.arange(a, b) - (last if last >= 0 else a - 1)) / span
            w = (3 * u ** 2 - 2 * u ** 3)[:, None]
            rows[a:b] = mapped[a:b] + (1 - w) * d0 + w * d1
            toe[a:b] = (toe[last] if last >= 0 else 0.0) * (1 - w[:, 0]) + (toe[nxt] if nxt < n else 0.0) * w[:, 0]
            g0 = ground[last] if last >= 0 else ground[nxt]
            g1 = ground[nxt] if nxt < n else g0
            ground[a:b] = min(g0, g1)
            planted[a:b] = planted[last] if last >= 0 else planted[nxt]
            # the lowest sole point (heel, toe joint or toe tip, the toe link bent as blended) clears
            # the floor by SWING_CLEARANCE_M mid-swing: the scaled human toe skims it, and a
            # robot's toe that skims it trips (the physics replay showed it, pipeline/simulate.py)
            z, sp = rows[a:b, 2], np.sin(rows[a:b, 4])
            joint = z - sp * P[0] + np.cos(rows[a:b, 4]) * P[2]
            tip = joint - np.sin(rows[a:b, 4] + toe[a:b]) * (tx - P[0])
            low = np.minimum(np.minimum(z - sp * hx, joint), tip)
            rows[a:b, 2] += np.clip(ground[a:b] + SWING_CLEARANCE_M * np.sin(np.pi * u) - low, 0.0, None)
        out.rows[s], out.heel_off[s], out.toe[s] = rows, off, toe
        out.planted[s], out.ground[s], out.roll[s] = planted, ground, roll
    out.footprints = [fp[1:] for fp in sorted(out.footprints)]
    return out


def support(rb: bp.Biped, feet: Feet) -> list:
    """Per frame, the support polygon: the convex hull of the flat soles down and, for a foot
    on its toe, the toe link's part of the sole."""
    toe_x = {s: toe_pivot(rb, k, s)[0] for k, s in enumerate(bp.SIDES)}
    return synthesize.support(rb, feet.planted, feet.down, feet.heel_off, toe_x)


def along_soles(sole: dict, down: dict, target: np.ndarray | None) -> dict:
    """side -> (n,) where the human's target ZMP lies along each sole down (0 heel ... 1 toe):
    its projection on the heel-to-toe line while that foot alone is down, held over the stance's
    double supports (where the target is between the feet); without a target, retime.COP_ROLL's
    roll over each stance."""
    out = {}
    for s in bp.SIDES:
        n = len(down[s])
        u = np.full(n, np.nan)
        other = down[bp.SIDES[1 - bp.SIDES.index(s)]]
        heel, toe = sole[s]["heel"][:, :2], sole[s]["toe"][:, :2]
        for a, b in bp.stances(down[s]):
            if target is None:
                u[a:b] = np.linspace(*retime.COP_ROLL, b - a)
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
class Retargeted:
    t: np.ndarray
    Q: np.ndarray              # (n, nq) the robot's stabilized walk
    Q_initial: np.ndarray      # before stabilization
    res: stabilize.Result
    target: np.ndarray
    floor: np.ndarray
    feet: Feet
    polys: list
    quality: dict
    scale: float               # the legs' ratio k
    time_scale: float          # robot time / human time


def retarget(hb: bp.Biped, rb: bp.Biped, mapping: Mapping, t: np.ndarray, Qh: np.ndarray, down: dict,
             target_h: np.ndarray | None = None, method: str = "paper", gain_k: float = 0.6,
             tolerance_mm: float = 1.0, max_iterations: int = 20) -> Retargeted:
    """The human walk Qh (n, nq_human) at times t (s) with feet down side -> (n,) bool and the
    target ZMP it was stabilized to (n, 2), as a stabilized walk of the robot ``rb`` (the
    module's steps 1-4)."""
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
    z0 = min(float(np.minimum(sole[s]["heel"][:, 2], sole[s]["toe"][:, 2])[down[s]].min()) for s in bp.SIDES)

    def scale(p: np.ndarray) -> np.ndarray:
        rel = p[:, :2] - p0
        xy = p0 + k * (rel @ d)[:, None] * d + kw * (rel @ across)[:, None] * across
        return np.column_stack([xy, k * (p[:, 2] - z0)])

    centre, top, yaw, pitch = {}, {}, {}, {}
    for s in bp.SIDES:
        heel, toe = sole[s]["heel"], sole[s]["toe"]
        v = toe - heel
        centre[s] = scale(0.5 * (heel + toe))
        top[s] = np.maximum(heel[:, 2], toe[:, 2])
        yaw[s] = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
        pitch[s] = np.arctan2(-v[:, 2], np.linalg.norm(v[:, :2], axis=1))
    # the human target's distance ahead of the ankle, scaled by k, is the robot's (dynamic similarity)
    along = along_soles(sole, down, target_h)
    for s in bp.SIDES:
        (hx, tx), (rx, rtx) = hb.sole[s][:2, 0], rb.sole[s][:2, 0]
        along[s] = np.clip((k * (hx + along[s] * (tx - hx)) - rx) / (rtx - rx), *ALONG)
    feet = robot_feet(rb, mapping, centre, top, yaw, pitch, down, along)

    # the robot's pose: waist upright on the pelvis's heading, at the scaled hips
    Q = np.tile(rb.stand, (n, 1))
    base_R = bp.base_rotation(rb, heading)
    hip_off = rb.legs.M[:, 0, :3, 3].mean(axis=0)
    base = scale(hips) - base_R @ hip_off
    clamps, worst = 0, 0.0
    lo, hi = rm.lowerPositionLimit, rm.upperPositionLimit
    for rj, (hj, gain, offset) in mapping.joints.items():
        i = _qi(rm, rj)
        v = gain * Qh[:, _qi(hb.model, hj)] + offset
        c = np.clip(v, lo[i], hi[i])
        legs_joint = i in rb.legs.idx_q
        if not legs_joint:        # a leg's is only the IK's first guess
            clamps += int((c != v).sum())
            worst = max(worst, float(np.abs(c - v).max()))
        Q[:, i] = c
    if mapping.toe:
        for s in bp.SIDES:
            i = _qi(rm, mapping.toe.format(s=s))
            Q[:, i] = np.clip(feet.toe[s], lo[i], hi[i])
    frames_ = {s: bp.step_frames(feet.rows[s]) for s in bp.SIDES}
    TR, Tp, below = bp.leg_targets(rb, frames_, Q)
    dt_h = float(np.median(np.diff(t)))
    base[:, 2] -= stabilize.reach_drop(rb, base, base_R, Tp, dt_h)
    sol = bp.solve_legs(rb.legs, base_R, base, TR, Tp, below[..., :bp.CHAIN], below)
    Q = bp.assemble(rb, base, base_R, Q, sol)

    # joint speeds over the limits slow the walk down (the path is kept)
    ts = float(np.sqrt(k))
    vlim = rm.velocityLimit[6:]
    ratio = float((np.abs(np.gradient(Q[:, 7:], ts * dt_h, axis=0)) / vlim).max())
    if ratio > 1.0:
        ts *= ratio * SPEED_MARGIN
    tr = t[0] + (t - t[0]) * ts
    dt = ts * dt_h

    sole_r = {s: {"heel": np.column_stack([feet.planted[s][:, :2] + rb.sole[s][0, 0] * np.column_stack(
        [np.cos(feet.planted[s][:, 3]), np.sin(feet.planted[s][:, 3])]), feet.ground[s]]),
        "toe": np.column_stack([feet.planted[s][:, :2] + rb.sole[s][1, 0] * np.column_stack(
            [np.cos(feet.planted[s][:, 3]), np.sin(feet.planted[s][:, 3])]), feet.ground[s]])} for s in bp.SIDES}
    target, floor, _ = retime.target_zmp(sole_r, down, feet.roll)
    res = stabilize.stabilize(rb, Q, frames_, target, floor, dt, K=gain_k, tol_m=tolerance_mm * 1e-3,
                              max_iter=max_iterations, method=method, slack=0.0)
    polys = support(rb, feet)
    out = Retargeted(tr, res.Q, Q, res, target, floor, feet, polys, {}, k, ts)
    out.quality = quality(rb, mapping, hb, Qh, out, clamps, worst)
    out.quality["retarget_ms"] = 1e3 * (time.perf_counter() - t0)
    return out


def _corners(rb: bp.Biped, Q: np.ndarray) -> dict:
    """side -> (heel (n, 3), toe (n, 3), lowest sole corner height (n,)) by Pinocchio."""
    import pinocchio as pin
    m, data = rb.model, rb.model.createData()
    ids = {s: (m.getFrameId(f"foot_{s}_heel"), m.getFrameId(f"foot_{s}_toe")) for s in bp.SIDES}
    out = {s: (np.zeros((len(Q), 3)), np.zeros((len(Q), 3)), np.zeros(len(Q))) for s in bp.SIDES}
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
    """The retarget_quality figures of a result (by Pinocchio's kinematics of r.Q)."""
    rm, Q, feet = rb.model, r.Q, r.feet
    pts = _corners(rb, Q)
    slide, pen = 0.0, 0.0
    for s in bp.SIDES:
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
    margins = np.array([dynamics.margin(p, z) for p, z in zip(r.polys, r.res.zmp)])[1:-1]
    legs_q = rb.legs.idx_q[:, :bp.CHAIN].ravel()
    at_limit = int((np.isclose(Q[:, legs_q], rm.lowerPositionLimit[legs_q]) |
                    np.isclose(Q[:, legs_q], rm.upperPositionLimit[legs_q])).sum())
    corr = {}
    for name, (rt, ht, gain) in mapping.sagittal.items():
        cs = [np.corrcoef(Q[:, _qi(rm, rt.format(s=s))], gain * Qh[:, _qi(hb.model, ht.format(s=s))])[0, 1]
              for s in bp.SIDES]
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


# ---- the stage ----------------------------------------------------------------------------

@dataclass(frozen=True)
class RetargetOptions:
    robot: str = "h7"                 # a robot in schema/robots/, or a .toml of one
    mapping: str | None = None        # default schema/robots/<robot>_mapping.toml
    variants: tuple = ("stabilized",)  # the human walks' variants to retarget
    method: str = "paper"
    gain_k: float = 0.6
    tolerance_mm: float = 1.0
    max_iterations: int = 20


def robot_variant(robot: str, variant: str) -> str:
    """The robot walk's variant name: the robot's, or <robot>_<human variant>."""
    return robot if variant == "stabilized" else f"{robot}_{variant}"


WALK_TABLES = ("joint_angles", "pelvis_pose", "stability", "zmp")


def walk_files(derived: Path, table: str, row: dict) -> list[Path]:
    """A walk's files of a table: synthesize's, the stabilize stage's (a capture's walks) and,
    for a robot's walk, the retarget's."""
    return [p for name in (row["walk_id"], f"{row['walk_id']}.stabilize", f"{row['walk_id']}.{row['variant']}")
            if (p := store.table_path(derived, table, row["dataset"], name)).exists()]


def walk_sources(derived: Path, row: dict) -> list[Path]:
    """The files a walk's retarget reads (its tables' files), to key the stage's skip."""
    files = [f for t in WALK_TABLES for f in walk_files(derived, t, row)]
    if not files:
        raise ValueError(f"walk {row['walk_id']}: no tables (run gaitware all)")
    return files


def walk_rows(derived: Path, table: str, row: dict, variant: str | None = None) -> pd.DataFrame:
    """A walk's rows of a table, of its own variant or ``variant`` (one of its files' others)."""
    variant = variant or row["variant"]
    for p in walk_files(derived, table, row):
        d = pd.read_parquet(p)
        d = d[(d["capture_id" if "capture_id" in d else "walk_id"] == row["walk_id"]) & (d.variant == variant)]
        if len(d):
            return d
    raise ValueError(f"walk {row['walk_id']}: no {table} rows of variant {variant!r} (run gaitware all)")


def human_walk(derived: Path, row: dict) -> tuple:
    """(human model, frames, t s, Q, feet down, target ZMP (n, 2)) of a stabilized walk's
    ``walks`` row."""
    wid = row["walk_id"]
    if row["body_kind"] == "capture":
        model = synthesize._capture_source(derived, wid)[0]
    else:
        state = store.read_json(derived / "state" / "synthesize" / f"{wid}.json")
        if not state:
            raise ValueError(f"walk {wid}: no record of how it was synthesized (run gaitware synthesize)")
        model = synthesize.body(derived, synthesize.WalkSpec(**state["key"]["spec"]))[0]
    angles, pose, stab, zmp = (walk_rows(derived, t, row) for t in WALK_TABLES)
    frames, Q = gait.configurations(model, angles, pose)
    stab = stab.set_index("frame").reindex(frames)
    down = {"l": stab["left_down"].fillna(False).to_numpy(bool), "r": stab["right_down"].fillna(False).to_numpy(bool)}
    t = pose.sort_values("frame")["time_s"].to_numpy()
    target = zmp[zmp.source == "target"].set_index("frame").reindex(frames)[["x_m", "y_m"]].to_numpy()
    return model, frames, t, Q, down, target


def walk_tables(rb: bp.Biped, mapping: Mapping, row: dict, frames: np.ndarray, r: Retargeted, opts: RetargetOptions) -> dict:
    """The robot walk's tables: h7_trajectories, retarget_quality and, as for every stabilized
    walk, pelvis_pose (the base), zmp, stability, stabilization and walks (variant: robot_variant)."""
    rm, wid = rb.model, row["walk_id"]
    rv = robot_variant(rm.name, row["variant"])
    tables = synthesize.walk_tables(rm, wid, frames, r.t, r.res, r.target, r.polys, r.feet.down, f"{rv}_initial", rv, {
        "body": rm.name, "body_kind": "robot", "body_mass_kg": float(sum(i.mass for i in rm.inertias)),
        "steps": len(r.feet.footprints), "dt_s": float(np.median(np.diff(r.t))), "method": opts.method,
        "gain_k": opts.gain_k if opts.method == "paper" else None, "tolerance_mm": opts.tolerance_mm,
        "foot_slide_mm": r.quality["foot_slide_mm"]}, Q_before=r.Q_initial, angles=False)
    names = [rm.names[j] for j in range(2, rm.njoints)]
    iq = np.array([rm.joints[j].idx_q for j in range(2, rm.njoints)])
    n = len(r.t)
    # the walk before re-stabilization too: the physics replay (pipeline/simulate.py) runs both
    tables["h7_trajectories"] = pd.concat([pd.DataFrame({
        "walk_id": wid, "variant": variant, "robot": rm.name, "frame": np.tile(frames.astype(np.int32), len(names)),
        "time_s": np.tile(r.t, len(names)), "joint": np.repeat(names, n), "angle_rad": Q[:, iq].T.ravel(),
        "velocity_rad_s": np.gradient(Q[:, iq], r.t, axis=0).T.ravel()})
        for variant, Q in ((rv, r.Q), (f"{rv}_initial", r.Q_initial))], ignore_index=True)
    tables["retarget_quality"] = pd.DataFrame([{"walk_id": wid, "variant": rv, "robot": rm.name,
                                                "source_variant": row["variant"], **r.quality}])
    return tables


def robot(opts: RetargetOptions) -> tuple:
    """(Pinocchio model, parameters with [robot] and [biped], URDF text, the file that defines it)
    of the options' robot: one of schema/robots/ (or its .toml), or a URDF whose mapping file
    gives the [robot] name and sole half width and the [biped] legs (schema/robots/README.md)."""
    from .human import load_urdf
    if Path(opts.robot).suffix == ".urdf":
        path = Path(opts.robot)
        if not path.exists():
            raise ValueError(f"--robot {path}: no such file")
        if not opts.mapping:
            raise ValueError(f"--robot {path}: a URDF robot needs --mapping with its [robot] and [biped] sections")
        d = tomllib.loads(Path(opts.mapping).read_text())
        if "biped" not in d or not isinstance(d.get("model"), dict):
            raise ValueError(f"--mapping {opts.mapping}: a URDF robot's mapping needs [model] (name, "
                             "foot_half_width_m) and [biped] (legs, toe, arm_swing, elbow, knee_deg)")
        urdf = path.read_text()
        model = load_urdf(urdf)
        model.name = d["model"]["name"]
        return model, {"robot": d["model"], "biped": d["biped"]}, urdf, path
    model, params = robots.load(opts.robot)
    path = Path(opts.robot) if Path(opts.robot).suffix == ".toml" else robots.ROBOTS / f"{opts.robot}.toml"
    return model, params, robots.urdf(params), path


def _walk_outputs(derived: Path, opts: RetargetOptions, row: dict, rv: str, uid: str) -> list:
    """One walk's outputs: [(table, file name, rows)] and its MCAP file (a worker's unit: it loads
    the robot and the human walk itself)."""
    from . import trajectory
    model, params, urdf, _ = robot(opts)
    rb = bp.of_robot(model, params)
    mapping = load_mapping(opts.mapping, params["robot"]["name"])
    hm, frames, t, Qh, down, target = human_walk(derived, row)
    r = retarget(bp.of_human(hm), rb, mapping, t, Qh, down, target, opts.method, opts.gain_k, opts.tolerance_mm,
                 opts.max_iterations)
    tables = walk_tables(rb, mapping, row, frames, r, opts)
    mcap = trajectory.mcap_bytes(rb, row, rv, frames, r, urdf, uid)
    name = row["walk_id"] if row["variant"] == "stabilized" else uid
    return [(tname, uid, df) for tname, df in tables.items()] + [(None, f"{model.name}/{name}.mcap", mcap)]


def run(derived: Path, opts: RetargetOptions = RetargetOptions(), force: bool = False) -> dict:
    """Retarget every stabilized human walk (``walks`` rows of the options' variants) onto the
    robot, walks shared out over the run's workers (pipeline/parallel.py); a walk that fails is
    recorded in ``stage_failures`` and the others go on."""
    from . import parallel, stage
    derived = Path(derived).resolve()
    model, params, urdf, robot_file = robot(opts)
    mapping = load_mapping(opts.mapping, params["robot"]["name"])
    map_file = Path(opts.mapping) if opts.mapping else robots.ROBOTS / f"{mapping.robot}_mapping.toml"
    human = [r for r in stage.walks(derived) if r["body_kind"] != "robot"]
    known = sorted({r["variant"] for r in human})
    if human and (missing := [v for v in opts.variants if v not in known]):
        # a variant no walk has would retarget nothing, and drop every trajectory made before
        raise ValueError(f"--variant {missing[0]}: no human walk has it; the variants are {', '.join(known)}")
    rows = [r for r in human if r["variant"] in opts.variants]
    units = []
    for row in rows:
        rv = robot_variant(model.name, row["variant"])
        uid = f"{row['walk_id']}.{rv}"
        ident = {k: row[k] for k in ("walk_id", "variant", "dataset", "body_kind")}
        try:
            key = {"inputs": [store.sha256_file(f) for f in walk_sources(derived, row)], "walk": ident, "options": asdict(opts),
                   "robot": store.sha256_file(robot_file), "mapping": store.sha256_file(map_file),
                   "version": RETARGET_VERSION}
            produce = partial(_walk_outputs, derived, opts, row, rv, uid)
        except ValueError as exc:
            key, produce = {"walk": ident, "options": asdict(opts), "version": RETARGET_VERSION}, synthesize._failing(exc)
        units.append((stage.refresh, (derived, "retarget", uid, row["dataset"], key, produce,
                                      f"walk {row['walk_id']} ({row['variant']})", force)))
    results = parallel.run_units("retarget", units, failed=lambda res: res[1] is not None, noun="walks")
    written = sum(rewritten for rewritten, _ in results)
    failed = sum(error is not None for _, error in results)
    ids = {f"{r['walk_id']}.{robot_variant(model.name, r['variant'])}" for r in rows}
    store.forget(derived, "retarget", ids, mine=lambda st: st.get("key", {}).get("options", {}).get("robot") == opts.robot)
    stage.write_failures(derived, "retarget")
    return {"walks": len(rows), "written": written, "failed": failed, "ok": len(rows) - failed, "robot": model.name}
