"""Stage ``stabilize``: every captured walk made dynamically stable, as captured or re-timed.

Measured motion is not dynamically consistent (Kagami & Kuffner's point): the model's ZMP of a
walk after inverse kinematics wanders off the feet. Per dynamic capture with kinematics and gait
events, this stage takes the walk over the frames where the contacts are known (from the first
gait event to the last), builds the target ZMP from its own footsteps and stabilizes it by torso
compensation (pipeline/stabilize.py), the legs re-solved so that each foot follows exactly the
path it was measured on. Target ZMP: over each stance a foot's own centre of pressure rolls
along the sole's midline from 20 % to 90 % of the way from heel to toe (heel strike to toe
off); in single support the target is the stance foot's, in double support it moves linearly
from the trailing foot's to the leading foot's. On stairs each foot's ground is its lowest sole
height in that stance, and the ZMP of a double support across treads is taken on the level plane
half-way between the two (an approximation: the plane through both soles is not level).

Writes, beside the other stages' rows for the capture (files ``<capture>.stabilize``):
``joint_angles`` and ``pelvis_pose`` (variant ``stabilized``), ``zmp`` and ``stability``
(variants ``captured`` and ``stabilized``; ``zmp`` with the ``target``), ``stabilization`` and
``walks`` (walk_id = capture_id).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from . import biped as bp
from . import dynamics, filters, gait, human, stabilize, synthesize

STABILIZE_VERSION = "1"
TABLES = ("joint_angles", "pelvis_pose", "zmp", "stability", "stabilization", "walks")
COP_ROLL = (0.2, 0.9)     # a stance's centre of pressure from heel (0) to toe (1), strike to off


@dataclass(frozen=True)
class StabilizeOptions:
    method: str = "paper"
    gain_k: float = 0.6
    tolerance_mm: float = 1.0
    max_iterations: int = 20
    cutoff_hz: float = filters.DEFAULT_CUTOFF_HZ   # the walk low-passed like the markers: IK jitter is no motion
    compensate: str = "trunk"     # trunk: lumbar angles, legs as measured; base: the paper's upper-body shift


def contacts(events: pd.DataFrame, frames: np.ndarray) -> tuple[dict, np.ndarray]:
    """side -> (n,) bool foot down from the gait events, and (n,) bool where both feet's states
    are known (after each side's first event and up to the last event of the capture)."""
    down, known = {}, np.ones(len(frames), bool)
    last = events["frame"].max()
    for s, side in (("l", "left"), ("r", "right")):
        ev = events[events.side == side].sort_values("frame")
        d = np.zeros(len(frames), bool)
        if ev.empty:
            known[:] = False
            down[s] = d
            continue
        state = ev.iloc[0].event == "foot_off"        # before a first foot off the foot was down
        prev = frames[0]
        for fr, kind in zip(ev.frame, ev.event):
            d[(frames >= prev) & (frames < fr)] = state
            state, prev = kind == "foot_strike", fr
        d[frames >= prev] = state
        known &= (frames >= ev.frame.iloc[0]) | (ev.iloc[0].event == "foot_off")
        down[s] = d
    known &= frames <= last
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


def _stances(d: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], d.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def target_zmp(sole: dict, down: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """Target ZMP (n, 2), support height (n,) and each foot's own centre of pressure (n, 2),
    from sole points side -> {"heel", "toe"} (n, 3) and the feet down."""
    n = len(next(iter(down.values())))
    cop, ground = {}, {}
    for s in bp.SIDES:
        c = np.full((n, 2), np.nan)
        gz = np.full(n, np.nan)
        for a, b in _stances(down[s]):
            u = np.linspace(COP_ROLL[0], COP_ROLL[1], b - a)[:, None] if b - a > 1 else np.full((1, 1), COP_ROLL[0])
            heel, toe = sole[s]["heel"][a:b, :2], sole[s]["toe"][a:b, :2]
            c[a:b] = heel + u * (toe - heel)
            gz[a:b] = min(sole[s]["heel"][a:b, 2].min(), sole[s]["toe"][a:b, 2].min())
        cop[s], ground[s] = c, gz
    both = down["l"] & down["r"]
    target = np.where(down["l"][:, None], cop["l"], cop["r"])
    floor = np.where(down["l"], ground["l"], ground["r"])
    for a, b in _stances(both):
        # the trailing foot is the one whose stance ends with this double support
        trail = "l" if (b >= n or not down["l"][b]) else "r"
        lead = "r" if trail == "l" else "l"
        w = np.linspace(0.0, 1.0, b - a)[:, None] if b - a > 1 else np.full((1, 1), 0.5)
        target[a:b] = (1 - w) * cop[trail][a:b] + w * cop[lead][a:b]
        floor[a:b] = 0.5 * (ground["l"][a:b] + ground["r"][a:b])
    return target, floor, cop


def sole_polygons(sole: dict, down: dict) -> list:
    """Per frame, the convex hull (k, 2) of the down soles' heel-to-toe rectangles."""
    return [dynamics.support_polygon(sole, down, i) for i in range(len(down["l"]))]


def analyse(model, cid: str, rate: float, angles: pd.DataFrame, pose: pd.DataFrame, events: pd.DataFrame,
            opts: StabilizeOptions, subject: str) -> dict:
    """Every table of one captured walk's stabilization (pure)."""
    if events is None or events.empty:
        raise ValueError("no gait events: the target ZMP needs the foot contacts (run gaitware gait)")
    frames, Q = gait.configurations(model, angles[angles.variant.fillna("as_measured") == "as_measured"]
                                    if "variant" in angles else angles, pose)
    down, known = contacts(events, frames)
    finite = np.isfinite(Q).all(axis=1)
    keep = _block(known & finite & (down["l"] | down["r"]))
    if keep.stop - keep.start < 10:
        raise ValueError(f"only {keep.stop - keep.start} frames with known foot contacts and kinematics; "
                         "a walk needs gait events on both feet")
    frames, Q = frames[keep], filters.lowpass(Q[keep], rate, opts.cutoff_hz)
    Q[:, 3:7] /= np.linalg.norm(Q[:, 3:7], axis=1, keepdims=True)
    down = {s: d[keep] for s, d in down.items()}
    dt = 1.0 / rate
    b = bp.of_human(model)
    pts = gait.foot_points(model, Q)
    sole = {"l": pts["left"], "r": pts["right"]}
    target, floor, _ = target_zmp(sole, down)
    from scipy.spatial.transform import Rotation
    base_R = Rotation.from_quat(Q[:, 3:7]).as_matrix()
    R, p, _ = bp.legs_fk(b.legs, base_R, Q[:, :3], np.stack([Q[:, b.legs.idx_q[k]] for k in range(2)]))
    feet = {}
    for k, s in enumerate(bp.SIDES):
        A = np.zeros((len(Q), 4, 4))
        A[:, :3, :3], A[:, :3, 3], A[:, 3, 3] = R[k, :, bp.CHAIN - 1], p[k, :, bp.CHAIN - 1], 1.0
        feet[s] = A @ np.linalg.inv(b.ankle_in_step[s])        # the footstep frame that puts the ankle there
    if opts.compensate == "trunk":
        res = stabilize.stabilize_trunk(b, Q, target, floor, dt, K=opts.gain_k, tol_m=opts.tolerance_mm * 1e-3,
                                        max_iter=opts.max_iterations, method=opts.method)
    else:
        res = stabilize.stabilize(b, Q, feet, target, floor, dt, K=opts.gain_k, tol_m=opts.tolerance_mm * 1e-3,
                                  max_iter=opts.max_iterations, method=opts.method)
    t = (frames - 1) / rate
    polys = sole_polygons(sole, down)
    phase = np.where(down["l"] & down["r"], "double", "single")
    fr = frames.astype(np.int32)
    zmp_rows, stab_rows, margins = [], [], {}
    for variant, z in (("captured", res.initial_zmp), ("stabilized", res.zmp)):
        for source, pz in (("target", target), ("model", z)):
            zmp_rows.append(pd.DataFrame({"capture_id": cid, "variant": variant, "frame": fr, "time_s": t,
                                          "source": source, "x_m": pz[:, 0], "y_m": pz[:, 1]}))
        margins[variant] = np.array([dynamics.margin(P, zz) for P, zz in zip(polys, z)])
        stab_rows.append(pd.DataFrame({"capture_id": cid, "variant": variant, "frame": fr, "time_s": t,
                                       "phase": phase, "left_down": down["l"], "right_down": down["r"],
                                       "margin_model_m": margins[variant], "margin_plates_m": np.nan}))
    angles_out = synthesize.angle_rows(model, cid, "stabilized", t, res.Q)
    angles_out["frame"] = np.tile(fr, len(angles_out) // len(fr))
    Qs = res.Q
    pose_out = pd.DataFrame({"capture_id": cid, "variant": "stabilized", "frame": fr, "time_s": t,
                             "x_m": Qs[:, 0], "y_m": Qs[:, 1], "z_m": Qs[:, 2], "qx": Qs[:, 3], "qy": Qs[:, 4],
                             "qz": Qs[:, 5], "qw": Qs[:, 6]})
    first, last = res.log[0], res.log[-1]
    slide = 0.0
    pts_after = gait.foot_points(model, Qs)
    for s, gs in (("l", "left"), ("r", "right")):
        for w in ("heel", "toe"):
            d = np.linalg.norm(pts_after[gs][w] - sole[s][w], axis=1)[down[s]]
            slide = max(slide, float(d.max()) if d.size else 0.0)
    walks = pd.DataFrame([{
        "walk_id": cid, "variant": "stabilized", "body": subject, "body_kind": "capture",
        "body_mass_kg": human.total_mass(model), "steps": sum(len(_stances(d)) for d in down.values()),
        "step_length_m": None, "swing_s": None, "double_support_s": None, "dt_s": dt, "samples": len(t),
        "method": opts.method, "gain_k": opts.gain_k if opts.method == "paper" else None,
        "tolerance_mm": opts.tolerance_mm, "iterations": last["iteration"], "converged": res.converged,
        "initial_mean_mm": first["mean_mm"], "initial_max_mm": first["max_mm"], "final_mean_mm": last["mean_mm"],
        "final_max_mm": last["max_mm"], "stabilize_ms": last["elapsed_ms"], "foot_slide_mm": 1e3 * slide,
        "min_margin_mm": 1e3 * float(np.nanmin(margins["stabilized"][1:-1]))}])
    log = pd.DataFrame([{"walk_id": cid, "variant": "stabilized", **row} for row in res.log])
    return {"joint_angles": angles_out, "pelvis_pose": pose_out, "zmp": pd.concat(zmp_rows, ignore_index=True),
            "stability": pd.concat(stab_rows, ignore_index=True), "stabilization": log, "walks": walks}


def run(derived: Path, opts: StabilizeOptions = StabilizeOptions(), force: bool = False) -> dict:
    from . import stage

    def work(row, sub, t):
        model = human.load_urdf(Path(derived).resolve() / sub["model_path"])
        out = analyse(model, row["capture_id"], row["point_rate_hz"], t["joint_angles"], t["pelvis_pose"],
                      t["gait_events"], opts, sub["subject_id"])
        return [(name, f"{row['capture_id']}.stabilize", out[name]) for name in TABLES]

    return stage.run(derived, "stabilize", STABILIZE_VERSION, asdict(opts), ("joint_angles", "pelvis_pose", "gait_events"),
                     ("joint_angles", "pelvis_pose", "gait_events"), work, force)
