"""Walks from footsteps (Kagami & Kuffner §3.4.1): from each foot's landing pose and the swing
and double-support durations, the initial whole-body trajectory (pelvis path, swing-foot paths,
leg IK, arm swing) and a target ZMP inside the support polygon. Pure functions.

Timeline: stand still (``hold_s``), move the ZMP onto the first stance foot (``shift_s``), then
per step a single support of ``swing_s`` (the ZMP on the stance sole) and a double
support of ``double_s`` (the ZMP moving linearly to the foot that landed); the ZMP sits on the
sole's midline ``zmp_along_sole`` of the way from heel to toe (0.3: under the ankle of H7,
3 cm ahead of the digital human's); after the last step
the ZMP returns to between the feet (``shift_s``) and the body stands still (``hold_s``).
The swing foot follows a cycloid forward and a raised cosine up (``clearance_m``), both with
zero velocity at lift-off and touch-down; it stays flat (robots) or points its toes down by the
biped's ``swing_pitch_deg`` at mid-swing (the digital human, whose ankle cannot dorsiflex a flat
foot under a swinging shank). The initial pelvis
follows the target ZMP smoothed over one step (so the initial trajectory is statically
plausible but not dynamically stable: the stabilizer's job); its height bends the knees to
``knee_deg`` with the ankle under the hip.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.body import sides
from pipeline.core import biped as bp

OTHER = {"l": "r", "r": "l"}
REACH_TOL_M = 1e-5   # an ankle the leg IK leaves farther than this from its footstep is out of reach
PLANNED_REACH = 0.97   # of a leg's straight length: the most a planned walk stretches it
LIFT_S = 0.1        # after lift-off a swinging leg still limits how high the base may go


@dataclass(frozen=True)
class Footsteps:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """A walk planned as footsteps: landing frames in order, and the paper's timing.

    Parameters
    ----------
    steps : tuple
        ((side, x, y, z, yaw), ...): the landing footstep frames in order; side "l" or "r", x, y,
        z in m, yaw in rad.
    start : dict, optional
        Side -> (x, y, z, yaw), the footstep standing at the start (m, rad); a side not given
        stands at the biped's ``step_at_stand``, z = 0, yaw 0.
    swing_s : float, default 0.8
        Each step's single support (the other foot's swing), s.
    double_s : float, default 0.2
        Each double support between steps, s.
    dt_s : float, default 0.05
        The sampling interval, s.
    hold_s : float, default 0.5
        Standing still at the start and at the end, s.
    shift_s : float, default 0.5
        Moving the ZMP onto the first stance foot, and after the last step back to between the
        feet, s.
    clearance_m : float, default 0.05
        The swinging foot's rise (a raised cosine, highest at mid-swing), m.
    knee_deg : float or None, default None
        The knee bend with the ankle under the hip, degrees (None: the biped's own, H7 60, the
        digital human 40).
    arm_swing_rad : float, default 0.2
        The arm swing's amplitude, rad.
    elbow_rad : float, default 0.3
        The elbows' bend, rad.
    zmp_along_sole : float, default 0.3
        In single support the target ZMP is on the stance sole's midline this far from heel (0)
        to toe (1) (dimensionless; 0.3: under the ankle of H7, 3 cm ahead of the digital
        human's).
    stair_lean_deg : float, default 20.0
        On stairs, the trunk's forward lean, degrees (a biped with a trunk joint).
    heel_off_deg : float or None, default None
        The trailing heel's rise in double support, degrees (None: on stairs, the biped's
        ``heel_off_deg``; on level ground none).

    References
    ----------
    Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", §3.4.1.
    """
    steps: tuple                 # ((side, x, y, z, yaw), ...): landing footstep frames in order
    start: dict = field(default_factory=dict)   # side -> (x, y, z, yaw) standing at the start
    swing_s: float = 0.8
    double_s: float = 0.2
    dt_s: float = 0.05
    hold_s: float = 0.5
    shift_s: float = 0.5
    clearance_m: float = 0.05
    knee_deg: float | None = None    # None: the biped's own (H7 60, the digital human 40)
    arm_swing_rad: float = 0.2
    elbow_rad: float = 0.3
    zmp_along_sole: float = 0.3      # single support: the target ZMP this far from heel (0) to toe (1)
    stair_lean_deg: float = 20.0     # on stairs the trunk leans forward (a biped with a trunk joint)
    heel_off_deg: float | None = None   # the trailing heel's rise in double support (None: on stairs, the biped's)


STEP_TO_STRIDE = 0.75   # a stride over two treads longer than this x leg length: step-to instead


def stairs(b: bp.Biped, treads: int = 6, rise_m: float = 0.16, run_m: float = 0.28, first: str = "r",
           pattern: str | None = None, **timing) -> Footsteps:
    """Footsteps up a straight stair (or down it).

    The sole is centred on each tread, and the first riser is 2 cm ahead of the toes standing.

    Parameters
    ----------
    b : Biped
        The biped.
    treads : int, default 6
        The stair's number of treads.
    rise_m : float, default 0.16
        Each tread's rise, m (down the stair when negative).
    run_m : float, default 0.28
        Each tread's depth, m.
    first : str, default "r"
        The side that steps first, "l" or "r" (step-to: the lead foot).
    pattern : str or None, default None
        "over" (step over step, one foot per tread, the other closing on the top one) or "to"
        (step-to: the lead foot up a tread, the other beside it, as young children climb); None:
        "over" unless a stride over two treads exceeds STEP_TO_STRIDE leg lengths.
    **timing
        Further fields of ``Footsteps`` (``swing_s``, ``double_s``, ...).

    Returns
    -------
    Footsteps
        The stair's footsteps, from the biped's standing footsteps.

    Raises
    ------
    ValueError
        If ``pattern`` is neither "over" nor "to".
    """
    start = {s: (*b.step_at_stand[s], 0.0, 0.0) for s in sides.LETTERS}
    centre = 0.5 * (b.sole["l"][0, 0] + b.sole["l"][1, 0])        # the sole's centre, ahead of the ankle
    first_riser = b.sole["l"][1, 0] + 0.02
    if pattern is None:
        pattern = "to" if 2 * run_m > STEP_TO_STRIDE * float(b.leg_m.mean()) else "over"
    if pattern not in ("over", "to"):
        raise ValueError(f"stair pattern {pattern!r}: use over or to")
    x = lambda k: first_riser + (k - 0.5) * run_m - centre     # noqa: E731 - tread k's foot
    out, side = [], first
    for k in range(1, treads + 1):
        out.append((side, x(k), start[side][1], k * rise_m, 0.0))
        if pattern == "to":
            out.append((OTHER[side], x(k), start[OTHER[side]][1], k * rise_m, 0.0))
        else:
            side = OTHER[side]
    if pattern == "over":
        out.append((side, out[-1][1], start[side][1], treads * rise_m, 0.0))
    return Footsteps(tuple(out), start, **timing)


def forward(b: bp.Biped, steps: int = 4, step_m: float = 0.28, first: str = "r", **timing) -> Footsteps:
    """A straight walk of ``steps`` steps of ``step_m`` from standing, the last closing the feet together.

    The defaults are the paper's H7 scenario: 4 steps of 280 mm.

    Parameters
    ----------
    b : Biped
        The biped.
    steps : int, default 4
        The number of steps, the last one closing the feet together.
    step_m : float, default 0.28
        The step length, m: how far each landing foot goes ahead of the other (the last lands
        beside it).
    first : str, default "r"
        The side that steps first, "l" or "r".
    **timing
        Further fields of ``Footsteps`` (``swing_s``, ``double_s``, ...).

    Returns
    -------
    Footsteps
        The walk's footsteps, from the biped's standing footsteps.

    References
    ----------
    Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function" (the H7 scenario).
    """
    start = {s: (*b.step_at_stand[s], 0.0, 0.0) for s in sides.LETTERS}
    out, side = [], first
    for k in range(steps):
        x = step_m * (k + 1) if k < steps - 1 else step_m * (steps - 1)
        out.append((side, x, start[side][1], 0.0, 0.0))
        side = OTHER[side]
    return Footsteps(tuple(out), start, **timing)


@dataclass
class Walk:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """A walk made from Footsteps, before stabilization.

    Its feet, support, target ZMP and initial whole-body trajectory at times ``t``.

    Parameters
    ----------
    t : (n,) ndarray
        The sample times, s.
    feet : dict
        Side -> (n, 5) ndarray, the foot's frame x, y, z (m), yaw, pitch (rad, toes down +) (in
        the air: swinging).
    down : dict
        Side -> (n,) bool ndarray, the foot down.
    target : (n, 2) ndarray
        The target ZMP, m.
    floor_z : (n,) ndarray
        The height of the support plane, m.
    Q : (n, nq) ndarray
        The initial whole-body trajectory: configurations (base position m, base orientation as
        a unit quaternion, joint angles rad).
    heel_off : dict
        Side -> (n,) bool ndarray, the foot down on its toe only.
    planted : dict
        Side -> (n, 4) ndarray, x, y, z (m), yaw (rad) of the foot's footprint (in the air: the
        last one).
    """
    t: np.ndarray            # (n,) s
    feet: dict               # side -> (n, 5) the foot's frame x, y, z, yaw, pitch (in the air: swinging)
    down: dict               # side -> (n,) bool
    target: np.ndarray       # (n, 2) target ZMP, m
    floor_z: np.ndarray      # (n,) height of the support plane, m
    Q: np.ndarray            # (n, nq) the initial whole-body trajectory
    heel_off: dict           # side -> (n,) bool: the foot down on its toe only
    planted: dict            # side -> (n, 4) x, y, z, yaw of the foot's footprint (the last one in the air)


def sole_point(b: bp.Biped, side: str, pose, along: float) -> np.ndarray:
    """The point ``along`` the sole's midline of a foot at a footstep, lab x, y.

    Parameters
    ----------
    b : Biped
        The biped.
    side : str
        The foot, "l" or "r".
    pose : array_like
        The footstep, (x, y, z, yaw, ...): m, rad.
    along : float
        Where on the midline, 0 heel ... 1 toe (dimensionless).

    Returns
    -------
    (2,) ndarray
        The point, lab x, y, m.
    """
    heel, toe = b.sole[side][0, 0], b.sole[side][1, 0]
    c = np.array([heel + along * (toe - heel), 0.5 * (b.sole[side][0, 1] + b.sole[side][2, 1])])
    cy, sy = np.cos(pose[3]), np.sin(pose[3])
    return np.array([pose[0] + cy * c[0] - sy * c[1], pose[1] + sy * c[0] + cy * c[1]])


def _cycloid(u: np.ndarray) -> np.ndarray:
    """0 -> 1 over u in [0, 1] with zero slope at both ends."""
    return u - np.sin(2 * np.pi * u) / (2 * np.pi)


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    if width < 3:
        return x.copy()
    w = np.hanning(width + 2)[1:-1]
    w /= w.sum()
    pad = width // 2
    xp = np.concatenate([np.repeat(x[:1], pad, 0), x, np.repeat(x[-1:], width - 1 - pad, 0)])
    return np.stack([np.convolve(xp[:, j], w, mode="valid") for j in range(x.shape[1])], 1)


def plan(b: bp.Biped, fs: Footsteps) -> Walk:  # noqa: PLR0915 - the footstep plan, step by step
    """The initial trajectory and target ZMP of footsteps on biped ``b``.

    The timeline, the target ZMP, the swing feet and the initial pelvis are as the module
    docstring describes them (Kagami & Kuffner §3.4.1).

    Parameters
    ----------
    b : Biped
        The biped.
    fs : Footsteps
        The footsteps and their timing.

    Returns
    -------
    Walk
        The walk, sampled every ``fs.dt_s``, before stabilization.

    Raises
    ------
    ValueError
        If there are no footsteps, or a foot is out of its leg's reach.

    References
    ----------
    Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", §3.4.1.
    """
    if not fs.steps:
        raise ValueError("a walk needs at least one footstep")
    pose = {s: np.asarray(fs.start.get(s, (*b.step_at_stand[s], 0.0, 0.0)), float) for s in sides.LETTERS}
    # phases: (kind, duration, swinging side, ZMP from, ZMP to, (from, to) of the swing, the
    # trailing foot rolling onto its toe in a double support)
    mid = lambda: 0.5 * (sole_point(b, "l", pose["l"], fs.zmp_along_sole) + sole_point(b, "r", pose["r"], fs.zmp_along_sole))  # noqa: E731
    stairs = any(st[3] != 0 for st in fs.steps)
    heel_deg = b.heel_off_deg if (stairs and fs.heel_off_deg is None) else (fs.heel_off_deg or 0.0)
    segs = [("double", fs.hold_s, None, mid(), mid(), None, None)]
    first = OTHER[fs.steps[0][0]]
    segs.append(("double", fs.shift_s, None, mid(), sole_point(b, first, pose[first], fs.zmp_along_sole), None, None))
    for k, (side, *land) in enumerate(fs.steps):
        stance = OTHER[side]
        z = sole_point(b, stance, pose[stance], fs.zmp_along_sole)
        frm, to = pose[side].copy(), np.asarray(land, float)
        segs.append(("single", fs.swing_s, side, z, z, (frm, to), None))
        pose[side] = to
        if k < len(fs.steps) - 1:
            trail = fs.steps[k + 1][0]         # the foot that swings next rolls onto its toe
            segs.append(("double", fs.double_s, None, z, sole_point(b, side, to, fs.zmp_along_sole), None,
                         trail if heel_deg else None))
    end = mid()
    segs.append(("double", fs.shift_s, None, segs[-1][4], end, None, None))
    segs.append(("double", fs.hold_s, None, end, end, None, None))

    bounds = np.cumsum([0.0] + [s[1] for s in segs])
    n = int(round(bounds[-1] / fs.dt_s)) + 1
    t = np.arange(n) * fs.dt_s
    seg = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, len(segs) - 1)
    tau = np.clip((t - bounds[seg]) / np.array([s[1] for s in segs])[seg], 0.0, 1.0)
    target = np.zeros((n, 2))
    feet = {s: np.zeros((n, 5)) for s in sides.LETTERS}
    down = {s: np.ones(n, bool) for s in sides.LETTERS}
    pose = {s: np.asarray(fs.start.get(s, (*b.step_at_stand[s], 0.0, 0.0)), float) for s in sides.LETTERS}
    heel = {s: np.zeros(n, bool) for s in sides.LETTERS}
    planted = {s: np.zeros((n, 4)) for s in sides.LETTERS}
    theta = np.radians(heel_deg)
    rolled = {}          # side -> its pose on its toe at the end of the double support
    for i, (_kind, _dur, side, z0, z1, move, trail) in enumerate(segs):
        m = seg == i
        u = tau[m][:, None]
        target[m] = z0 + (z1 - z0) * u
        for s in sides.LETTERS:
            feet[s][m, :4] = pose[s]
            planted[s][m] = pose[s]
        if trail is not None:
            # heel off: late in the double support the trailing foot turns about its toe line
            # (the ZMP goes by its toe on the way to the other foot, and is past it by then)
            toe = sole_point(b, trail, pose[trail], 0.95)
            target[m] = np.where(u < 0.4, z0 + (toe - z0) * u / 0.4, toe + (z1 - toe) * (u - 0.4) / 0.6)
            v = np.clip(2 * u[:, 0] - 1, 0, 1)     # the ZMP past the toe by then: inside the polygon
            th = theta * _cycloid(v)
            xt = b.sole[trail][1, 0]
            cy, sy = np.cos(pose[trail][3]), np.sin(pose[trail][3])
            f = np.tile(pose[trail], (m.sum(), 1))
            f[:, 0] += xt * (1 - np.cos(th)) * cy
            f[:, 1] += xt * (1 - np.cos(th)) * sy
            f[:, 2] += xt * np.sin(th)
            feet[trail][m, :4] = f
            feet[trail][m, 4] = th
            heel[trail][m] = th > 0
            rolled[trail] = (f[-1].copy(), theta)
        if move is not None:
            frm, to = move
            frm, th0 = rolled.pop(side, (frm, 0.0))       # from its toe, if it rolled onto it
            s_h = _cycloid(u)                                 # zero speed at both ends
            f = frm + (to - frm) * s_h
            # height: from tread to tread by mid-swing going up (the leg behind folds up first),
            # by the same cycloid going down (the stair's edges are not modelled); the
            # clearance on top
            if to[2] > frm[2]:
                v = np.clip(u[:, 0] / 0.5, 0.0, 1.0)
                f[:, 2] = frm[2] + (to[2] - frm[2]) * _cycloid(v)
            f[:, 2] += fs.clearance_m * 0.5 * (1 - np.cos(2 * np.pi * u[:, 0]))
            pitch = np.radians(b.swing_pitch_deg) * np.sin(np.pi * u[:, 0]) ** 2
            # the clearance is the sole's: toes pointed down drop its front edge by toe x sin(pitch)
            f[:, 2] += max(b.sole[side][1, 0], 0.0) * np.sin(pitch)
            feet[side][m, :4] = f
            feet[side][m, 4] = pitch + th0 * (1 - s_h[:, 0])
            down[side][m] = (u[:, 0] <= 0.0) | (u[:, 0] >= 1.0)
            pose[side] = to
    # the ZMP's plane: the stance tread; across two treads the level plane half-way between them
    floor_z = np.where(down["l"] & down["r"], 0.5 * (feet["l"][:, 2] + feet["r"][:, 2]),
                       np.where(down["l"], feet["l"][:, 2], feet["r"][:, 2]))

    stand = b.stand
    width = int(round((fs.swing_s + fs.double_s) / fs.dt_s))
    yaw = np.unwrap(np.arctan2(np.sin(feet["l"][:, 3]) + np.sin(feet["r"][:, 3]),
                               np.cos(feet["l"][:, 3]) + np.cos(feet["r"][:, 3])))
    l1, l2 = b.thigh_m, b.shank_m
    knee = np.radians(b.knee_deg if fs.knee_deg is None else fs.knee_deg)
    drop = (l1 + l2) - np.sqrt(l1 ** 2 + l2 ** 2 + 2 * l1 * l2 * np.cos(knee))
    z = stand[2] - drop
    rest = np.tile(stand, (n, 1))
    if b.trunk is not None and stairs:
        # climbing, people lean forward: the centre of mass goes ahead of the hips, so the hips can
        # stay behind the foot on the higher tread and its ankle need not dorsiflex past its range
        rest[:, b.trunk[0]] = b.trunk[1] * np.radians(fs.stair_lean_deg)
    for s in sides.LETTERS:
        ahead = feet[OTHER[s]][:, 0] - feet[s][:, 0]
        span = max(np.abs(ahead).max(), 1e-9)
        qi, sign = b.arm_swing[s]
        rest[:, qi] = sign * fs.arm_swing_rad * _smooth((ahead / span)[:, None], width // 2)[:, 0]
        qe, esign = b.elbow[s]
        rest[:, qe] = esign * fs.elbow_rad
    offset = _com_offset(b, z, target[0], rest[0])
    # the base's height: the knees bent by knee_deg under the higher foot, but no higher than the
    # other foot's leg reaches (PLANNED_REACH of its length, hip to ankle): on level ground the first,
    # on stairs the lower leg nearly straight and the upper one bent more; the lowest within a
    # step, smoothed, so that it never rises before a foot leaves its tread
    from scipy.ndimage import minimum_filter1d
    xy = _smooth(target, width) - offset[:2]
    R = bp.base_rotation(b, yaw)
    frames = foot_frames(feet)
    hip = np.einsum("nij,sj->sni", R, b.legs.M[:, 0, :3, 3])           # hips from the base (2, n, 3)
    ankle = np.stack([(frames[s] @ b.ankle_in_step[s])[:, :3, 3] for s in sides.LETTERS])
    dxy2 = ((xy[None] + hip[..., :2] - ankle[..., :2]) ** 2).sum(-1)
    reach = ankle[..., 2] - hip[..., 2] + np.sqrt(np.clip((PLANNED_REACH * b.leg_m[:, None]) ** 2 - dxy2, 0.0, None))
    # the feet down hold the base down, and a foot just lifted (its leg still long); later in
    # its swing the leg folds
    lift = max(1, int(round(LIFT_S / fs.dt_s)))
    held = np.stack([down[s] | np.r_[np.zeros(lift, bool), down[s][:-lift]] for s in sides.LETTERS])
    reach = np.where(held, reach, np.inf)
    upper = np.maximum(feet["l"][:, 2], feet["r"][:, 2])
    height = minimum_filter1d(np.minimum(z + upper, reach.min(axis=0)), size=width // 2 + 1, mode="nearest")
    base_p = np.column_stack([xy, _smooth(height[:, None], width)[:, 0]])

    Q, legs = bp.configurations_on_feet(b, base_p, R, frames, rest)
    bad = np.flatnonzero(legs.error.max(axis=0) > REACH_TOL_M)
    if bad.size:
        raise ValueError(f"{b.model.name}: a foot is out of the leg's reach from t = {t[bad[0]]:.2f} s "
                         f"({bad.size} of {n} samples); shorten the steps or bend the knees more (knee_deg)")
    return Walk(t, feet, down, target, floor_z, Q, heel, planted)


def _com_offset(b: bp.Biped, base_z: float, over: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Centre of mass minus base position standing on both feet in the posture ``rest`` (nq,),
    the base at base_z and the centre of mass over the point ``over`` (a fixed point: the legs'
    share moves with the base)."""
    import pinocchio as pin
    feet = {s: bp.step_frames(np.array([[*b.step_at_stand[s], 0.0, 0.0]])) for s in sides.LETTERS}
    data = b.model.createData()
    offset = np.zeros(3)
    for _ in range(4):
        base = np.array([[*(over - offset[:2]), base_z]])
        Q, _ = bp.configurations_on_feet(b, base, b.base_R[None], feet, rest[None])
        offset = pin.centerOfMass(b.model, data, Q[0]) - Q[0, :3]
    return offset


def foot_frames(feet: dict) -> dict:
    """Footstep frames of foot rows.

    Parameters
    ----------
    feet : dict
        Side -> (n, 4) or (n, 5) ndarray, x, y, z (m), yaw[, pitch] (rad, toes down +).

    Returns
    -------
    dict
        Side -> (n, 4, 4) ndarray, the footstep frames (homogeneous transforms, m).
    """
    return {s: bp.step_frames(f) for s, f in feet.items()}
