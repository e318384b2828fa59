"""Physics replay of a planned walk in MuJoCo: the joint trajectory tracked by position servos at
1 kHz with the floating base free, and what an independent engine says of it: did it fall, how far
it walked, how much the stance feet slipped, where its centre of pressure went against the plan's
ZMP, and the joint torques it took (pure: arrays in, arrays and numbers out).

The stabilized walk's ZMP is the planned one only if the body follows the plan; the engine is the
test of that (Kagami & Kuffner validated theirs on the real H7, section 4).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pipeline.body import sides
from pipeline.core import biped as bp
from pipeline.io import timing
from pipeline.sim import falls, mjcf

TILT_FALL_DEG = 30.0      # the base tilted further than this from its planned attitude: fallen
DROP_FALL = 0.5           # the base sank by half its starting height below the plan: fallen
HOLD_S = 0.5              # the final posture is held this long after a plan that ends at rest
REST_MPS = 0.3            # a plan whose base moves faster than this at its end ends walking (a stride: 1 m/s): no hold
END_S = 0.25              # ... over its last this long
MIN_LOAD = 0.1            # CoP only where the soles carry more than this fraction of body weight
PLATE_M = 0.0005          # a stance this much above the floor stands on a box of its own
STRIP = 6                 # states kept for pictures


@dataclass
class Simulation:
    summary: dict            # the ``simulation`` row's numbers
    cop: np.ndarray          # (n, 2) simulated CoP at the trajectory's samples (NaN: unloaded, fallen)
    base: np.ndarray         # (n, 3) simulated base position (NaN after a fall)
    tilt_deg: np.ndarray     # (n,) base tilt from its planned attitude
    load: np.ndarray         # (n,) normal force on the soles / body weight
    strip_qpos: np.ndarray   # (STRIP, nq) MuJoCo qpos at evenly spaced times, for pictures
    feet: dict               # (side, "heel" | "toe") -> (n, 3) simulated sole points
    planned_feet: dict       # side -> {"heel", "toe"}: (n, 3) the plan's sole points (biped.sole_points)
    xml: str                 # the MJCF simulated (the pictures render it again)
    steps: np.ndarray        # (n,) physics steps simulated in each sample (0 after a fall)
    saturated_steps: np.ndarray   # (n,) of those, steps with a joint at its effort limit
    torque_ratio: np.ndarray      # (n,) largest |torque| / effort limit over the joints and the sample's steps (NaN: none)


def terrain(b: bp.Biped, Q: np.ndarray, down: dict) -> tuple[float, list]:
    """(floor z, [(centre x, centre y, yaw rad, half length, half width, top z)] tread boxes):
    the ground the plan's stance feet stand on and nothing else. The lowest stance level is the
    floor; every stance above it stands on a box of its sole (at its flattest sample, the sole's
    size), cut back wherever the plan passes a sole below the box's top (a scaled stair's feet
    can be longer than its treads: the plan assumes ground only under its footprints)."""
    grid = mjcf.sole_grid(b, Q)
    half_w = float(np.abs(b.sole["l"][0, 1]))
    prints = []
    for s in sides.LETTERS:
        for a, e in bp.stances(down[s]):
            z = grid[s][a:e, :, 2]
            k = int(np.argmin(z.max(axis=1) - z.min(axis=1)))     # the stance's flattest sample
            g = grid[s][a + k]
            heel, toe = g[:3].mean(axis=0), g[-3:].mean(axis=0)    # the sole's rear and front edges
            prints.append((float(g[:, 2].min()), heel, toe, s, a, e))
    if not prints:
        raise ValueError("no foot is ever on the ground: nothing to stand on")
    floor = min(p[0] for p in prints)
    boxes = []
    for z, h, t, s, a, e in prints:
        if z - floor < PLATE_M:
            continue
        d = t[:2] - h[:2]
        c, yaw = (h[:2] + t[:2]) / 2, float(np.arctan2(d[1], d[0]))
        hl, hw = float(np.linalg.norm(d)) / 2, half_w
        own = np.zeros(len(Q), bool)
        own[a:e] = True
        others = np.concatenate([grid[o][~own if o == s else slice(None)].reshape(-1, 3) for o in sides.LETTERS])
        low = others[others[:, 2] < z - 0.002]
        R = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
        uv = (low[:, :2] - c) @ R.T
        lo, hi = np.array([-hl, -hw]), np.array([hl, hw])
        for _ in range(50):           # shave the side nearest each intruding point
            inside = np.all((uv > lo) & (uv < hi), axis=1)
            if not inside.any():
                break
            p = uv[np.flatnonzero(inside)[0]]
            gaps = np.r_[p - lo, hi - p] / np.r_[hi - lo, hi - lo]
            k = int(np.argmin(gaps))
            if k < 2:
                lo[k] = p[k] + 0.002
            else:
                hi[k - 2] = p[k - 2] - 0.002
        if np.all(hi - lo > 0.02):
            mid = c + R.T @ ((lo + hi) / 2)
            boxes.append((float(mid[0]), float(mid[1]), yaw, float(hi[0] - lo[0]) / 2, float(hi[1] - lo[1]) / 2, z))
    return floor, boxes


def feedforward(b: bp.Biped, t: np.ndarray, Q: np.ndarray, down: dict, pts: dict) -> np.ndarray:
    """(n, njoints - 2) joint torques N m the plan needs: RNEA along it with the ground reaction
    its motion requires (zmp.required_wrench) shared between the feet down by where the ZMP lies
    (inverse_dynamics.share_ground_reaction), applied to each ankle. The servos add them to their PD,
    so their error is the plan's deviation, not the body's weight. ``pts``: the plan's sole
    points (biped.sole_points of Q)."""
    from pipeline.core import inverse_dynamics
    from pipeline.core import zmp as zmpk
    m = b.model
    dt = float(np.median(np.diff(t)))
    V, A = zmpk.velocities(m, Q, dt)
    F, M, _ = zmpk.required_wrench(m, Q, V, A)
    mid = {s: (pts[s]["heel"] + pts[s]["toe"]) / 2 for s in sides.LETTERS}
    low = np.stack([np.where(down[s], np.minimum(pts[s]["heel"][:, 2], pts[s]["toe"][:, 2]), np.inf) for s in sides.LETTERS])
    floor_z = np.min(low, axis=0)
    floor_z = np.where(np.isfinite(floor_z), floor_z, np.nanmin(np.where(np.isfinite(low), low, np.nan)))
    Fs, Cs, Ts, carrier = inverse_dynamics.share_ground_reaction(F, M, floor_z, {s: mid[s][:, :2] for s in sides.LETTERS}, down)
    feet = {"left": int(b.legs.joints[0, bp.CHAIN - 1]), "right": int(b.legs.joints[1, bp.CHAIN - 1])}
    tau, _, _ = inverse_dynamics.inverse_dynamics(m, Q, V, A, Fs, Cs, Ts, carrier, joints=[], feet=feet)
    return tau[:, [m.joints[j].idx_v for j in range(2, m.njoints)]]


def mujoco_qpos(Q: np.ndarray) -> np.ndarray:
    """Pinocchio (x y z qx qy qz qw, joints) -> MuJoCo (x y z qw qx qy qz, joints)."""
    out = Q.copy()
    out[..., 3:7] = Q[..., [6, 3, 4, 5]]
    return out


def simulate(b: bp.Biped, body_mass_kg: float, t: np.ndarray, Q: np.ndarray, down: dict,  # noqa: PLR0915 - the MuJoCo replay loop and its metrics
             planned_zmp: np.ndarray) -> Simulation:
    """Replay configurations Q (n, nq) at times t (s) of biped ``b`` in MuJoCo (pipeline/sim/mjcf.py),
    starting at Q[0] with the plan's velocity, then, if the plan ends at rest, holding its last
    posture HOLD_S (a captured walk ends in mid stride: holding that posture at walking speed
    is a fall the plan never asked for); the soles' planned contact ``down`` (side -> (n,)
    bool) scores slip, ``planned_zmp`` (n, 2) m the CoP."""
    import mujoco
    import pinocchio as pin
    from mujoco import rollout
    from scipy.interpolate import CubicSpline, interp1d

    wall0 = time.perf_counter()
    ground_z, treads = terrain(b, Q, down)
    with timing.part("model"):
        xml = mjcf.mjcf(b, body_mass_kg, (ground_z, treads))     # on the ground its stances stand on
        model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    pm = b.model
    names = [pm.names[j] for j in range(2, pm.njoints)]
    adr = np.array([model.jnt_qposadr[model.joint(nm).id] for nm in names])
    vadr = np.array([model.jnt_dofadr[model.joint(nm).id] for nm in names])
    iq = np.array([pm.joints[j].idx_q for j in range(2, pm.njoints)])
    act = np.array([model.actuator(nm).id for nm in names])
    dt = model.opt.timestep
    spline = CubicSpline(t, Q[:, iq], axis=0)
    k = min(max(1, int(np.searchsorted(t, t[-1] - END_S))), len(t) - 2)     # the base's speed over the last END_S
    end_speed = float(np.linalg.norm(Q[-1, :2] - Q[k, :2]) / (t[-1] - t[k]))
    steps = int(round((t[-1] - t[0] + (HOLD_S if end_speed < REST_MPS else 0.0)) / dt))
    ts = t[0] + dt * np.arange(1, steps + 1)
    held = np.minimum(ts, t[-1])
    ref = spline(held) + mjcf.SERVO_TAU_S * np.where((ts <= t[-1])[:, None], spline(held, 1), 0.0)
    kp = mjcf.servo_gains(b, body_mass_kg)[0]
    plan_soles = bp.sole_points(b, Q)
    tau_ff = feedforward(b, t, Q, down, plan_soles)
    ref += interp1d(t, tau_ff, axis=0)(held) / kp
    ctrl = np.empty((steps, model.nu))
    ctrl[:, act] = ref

    data.qpos[:7] = mujoco_qpos(Q[0])[:7]
    data.qpos[adr] = Q[0, iq]
    v0 = pin.difference(pm, Q[0], Q[1]) / (t[1] - t[0])
    R0 = bp.base_rotations(Q[:1])[0]
    data.qvel[:3], data.qvel[3:6] = R0 @ v0[:3], v0[3:6]
    data.qvel[vadr] = spline(t[0], 1)
    mujoco.mj_forward(model, data)

    # the whole run in MuJoCo's C rollout: sensors (pipeline/sim/mjcf.py) record every step
    state0 = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    with timing.part("physics"):
        states, sens = rollout.rollout(model, data, state0, ctrl[None])
    sens = sens[0]
    strip_qpos = []
    for k in np.linspace(0, steps - 1, STRIP).astype(int):
        mujoco.mj_setState(model, data, states[0, k], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        strip_qpos.append(data.qpos.copy())
    col = {}
    for k in range(model.nsensor):
        col[model.sensor(k).name] = slice(model.sensor_adr[k], model.sensor_adr[k] + model.sensor_dim[k])
    ground = sens[:, col["ground"]]
    force = np.linalg.norm(ground[:, 1:4], axis=1) * (ground[:, 0] > 0)
    base_p = sens[:, col["base_pos"]]
    torque = np.abs(np.column_stack([sens[:, col[f"torque_{nm}"]][:, 0] for nm in names]))

    z_start = Q[0, 2] - min(g[0, :, 2].min() for g in mjcf.sole_grid(b, Q[:1]).values())   # over the lower sole
    plan_z = np.interp(ts, t, Q[:, 2])
    # tilt: the base's up axis against the plan's at that time (a digital human's pelvis frame is not upright)
    plan_up = bp.base_rotations(Q)[:, :, 2][np.clip(np.searchsorted(t, ts), 0, len(t) - 1)]
    up = np.einsum("ij,ij->i", sens[:, col["base_up"]], plan_up)
    fallen = (up < np.cos(np.radians(TILT_FALL_DEG))) | (base_p[:, 2] < plan_z - DROP_FALL * z_start)
    done = int(np.argmax(fallen)) + 1 if fallen.any() else steps
    fell_at = ts[done - 1] if fallen.any() else None
    n = len(t)
    frame_of = np.clip(np.searchsorted((t[:-1] + t[1:]) / 2, ts[:done]), 0, n - 1)
    weight = body_mass_kg * float(np.linalg.norm(b.model.gravity.linear))
    counts = np.bincount(frame_of, minlength=n)
    fz_sum = np.bincount(frame_of, force[:done], minlength=n)
    px_sum = np.bincount(frame_of, force[:done] * ground[:done, 4], minlength=n)
    py_sum = np.bincount(frame_of, force[:done] * ground[:done, 5], minlength=n)
    ends = np.flatnonzero(np.r_[frame_of[1:] != frame_of[:-1], True])     # each sample's last step
    base, tilt = np.full((n, 3), np.nan), np.full(n, np.nan)
    base[frame_of[ends]] = base_p[ends]
    tilt[frame_of[ends]] = np.degrees(np.arccos(np.clip(up[ends], -1, 1)))
    feet = {}
    for s in sides.LETTERS:
        for w in ("heel", "toe"):
            feet[(s, w)] = np.full((n, 3), np.nan)
            feet[(s, w)][frame_of[ends]] = sens[ends, col[f"{s}_{w}"]]
    limit = np.array([_effort_limit(model, nm) for nm in names])
    peak = torque[:done].max(axis=0)
    at_limit = np.any(torque[:done] >= 0.999 * limit, axis=1)
    saturated = int(at_limit.sum())
    # per sample, for simulation_frames (the summary's saturated_pct and peak_torque_ratio by SQL)
    ratio = np.full(n, -np.inf)
    np.maximum.at(ratio, frame_of, (torque[:done] / limit).max(axis=1))
    ratio[(counts == 0) | ~np.isfinite(limit).any()] = np.nan      # a digital human's joints have no limits
    saturated_steps = np.bincount(frame_of, at_limit, minlength=n).astype(int)
    wall = time.perf_counter() - wall0

    load = np.where(counts > 0, fz_sum / np.maximum(counts, 1) / weight, np.nan)
    ok = (load > MIN_LOAD) & ~np.isnan(base[:, 0])
    cop = np.full((n, 2), np.nan)
    cop[ok] = np.column_stack([px_sum, py_sum])[ok] / fz_sum[ok, None]
    err = 1e3 * np.linalg.norm(cop[ok] - planned_zmp[ok], axis=1)
    slip = _slip(plan_soles, down, feet)
    planned = Q[-1, :2] - Q[0, :2]
    alive = np.flatnonzero(~np.isnan(base[:, 0]))
    walked = base[alive[-1], :2] - Q[0, :2] if len(alive) else np.zeros(2)
    direction = planned / max(np.linalg.norm(planned), 1e-9)
    worst = int(np.argmax(np.where(np.isfinite(limit), peak / limit, 0.0)))
    need = np.abs(tau_ff).max(axis=0)
    hardest = int(np.argmax(np.where(np.isfinite(limit), need / limit, 0.0)))
    cause = cause_at = where = None
    if fell_at is not None:      # why it fell: only a fall has a cause
        qpos = states[0, :done, 1:1 + model.nq]          # mjSTATE_FULLPHYSICS: time, then qpos
        cause, cause_at, where = falls.first_cause(fell_at, _triggers(
            b, plan_soles, t, ts[:done], down, sens[:done], col, planned_zmp, feet, names, ground_z,
            torque[:done] >= 0.999 * limit, qpos[:, adr] - spline(held[:done]), dt))
    summary = {
        "fell": fell_at is not None, "time_to_fall_s": None if fell_at is None else float(fell_at - t[0]),
        "duration_s": float(t[-1] - t[0]), "simulated_s": float(done * dt),
        "distance_m": float(walked @ direction), "planned_distance_m": float(np.linalg.norm(planned)),
        "foot_slip_mm": slip, "cop_rms_mm": float(np.sqrt(np.mean(err ** 2))) if len(err) else None,
        "cop_max_mm": float(err.max()) if len(err) else None, "cop_frames": int(ok.sum()),
        "peak_torque_ratio": float(peak[worst] / limit[worst]) if np.isfinite(limit[worst]) else None,
        "peak_torque_joint": names[worst], "peak_torque_nm": float(peak.max()),
        "planned_torque_ratio": float(need[hardest] / limit[hardest]) if np.isfinite(limit[hardest]) else None,
        "planned_torque_joint": names[hardest],
        "fall_cause": cause, "fall_cause_s": None if cause_at is None else float(cause_at - t[0]),
        "fall_cause_where": where,
        "saturated_pct": 100.0 * saturated / done, "physics_hz": 1.0 / dt, "friction": mjcf.FRICTION,
        "wall_s": wall, "realtime_x": float(done * dt / wall)}
    return Simulation(summary, cop, base, tilt, load, np.array(strip_qpos), feet, plan_soles, xml, counts, saturated_steps,
                      ratio)


def _triggers(b: bp.Biped, plan: dict, t, ts, down, sens, col, planned_zmp, feet, names, floor_z, saturated,
              lag, dt) -> list:
    """[(cause, where, times, flags[, since])] for pipeline.sim.falls.first_cause: the feet's slip, tipping
    and sinking against the plan (through the floor at ``floor_z``, or down to it from a stance
    the plan holds in the air) at each physics step ``ts``, joints held at their limits or
    lagging, and the plan's ZMP against the simulated soles at each sample ``t``; ``plan``: the
    plan's sole points (biped.sole_points)."""
    frame = np.clip(np.searchsorted((t[:-1] + t[1:]) / 2, ts), 0, len(t) - 1)
    at_steps = lambda x: np.column_stack([np.interp(ts, t, x[:, k]) for k in range(x.shape[1])])  # noqa: E731
    out = []
    for s in sides.LETTERS:
        side, stance = sides.NAME[s], down[s][frame]
        heel, toe = sens[:, col[f"{s}_heel"]], sens[:, col[f"{s}_toe"]]
        p_heel, p_toe = at_steps(plan[s]["heel"]), at_steps(plan[s]["toe"])
        out.append(("foot_slip", side, ts, falls.slipped((heel + toe)[:, :2] / 2, (p_heel + p_toe)[:, :2] / 2, stance)))
        tipped, what = falls.tipping(falls.rise(heel[:, 2], p_heel[:, 2], floor_z),
                                     falls.rise(toe[:, 2], p_toe[:, 2], floor_z), stance)
        out.append(("sole_tipping", np.char.add(side + " ", what), ts, tipped))
        sunk, cause = falls.sinking(np.column_stack([heel[:, 2], toe[:, 2]]),
                                    np.column_stack([p_heel[:, 2], p_toe[:, 2]]), floor_z, stance)
        out.append((cause, side, ts, sunk))
    at_limit = falls.held(saturated, max(1, int(round(falls.SATURATED_S / dt))))
    lagging = np.abs(lag) > falls.TRACK_RAD
    for j, name in enumerate(names):
        if at_limit[:, j].any():
            out.append(("torque_limit", name, ts, at_limit[:, j], saturated[:, j]))
        if lagging[:, j].any():
            out.append(("tracking_error", name, ts, lagging[:, j]))
    half_width = float(np.abs(b.sole["l"][0, 1]))
    gap = falls.outside(planned_zmp, {s: feet[(s, "heel")] for s in sides.LETTERS}, {s: feet[(s, "toe")] for s in sides.LETTERS},
                        half_width, down)
    out.append(("zmp_outside_sole", None, t, np.nan_to_num(1e3 * gap) > falls.ZMP_OUT_MM))
    return out


def _effort_limit(model, actuator: str) -> float:
    """The effort limit N m of a MuJoCo model's actuator (inf: none)."""
    a = model.actuator(actuator)
    return float(a.forcerange[1]) if model.actuator_forcelimited[a.id] else np.inf


def _slip(plan: dict, down: dict, feet: dict) -> float | None:
    """Worst horizontal slip (mm) of a planted sole's midpoint against the plan's own motion of
    it (a toe-pivoting heel moves as planned), over each planned stance without its first and
    last sample (falls.since_start); ``plan``: the plan's sole points (biped.sole_points)."""
    worst = []
    for s in sides.LETTERS:
        inner = down[s] & np.r_[False, down[s][:-1]] & np.r_[down[s][1:], False]
        sim = (feet[(s, "heel")] + feet[(s, "toe")])[:, :2] / 2
        ref = (plan[s]["heel"] + plan[s]["toe"])[:, :2] / 2
        d = np.linalg.norm(falls.since_start(sim, inner) - falls.since_start(ref, inner), axis=1)
        worst += list(d[np.isfinite(d)])
    return 1e3 * float(max(worst)) if worst else None
