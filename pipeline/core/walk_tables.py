"""The tables of a stabilized walk (pure: arrays in, DataFrames out): its angles, base pose,
ZMP (target, model, each iteration's), stability margins, iteration log, ``walks`` row and
joint loads, for walks planned from footsteps (pipeline/stages/synthesize.py), captured walks
(pipeline/core/retime.py) and robot walks (pipeline/core/retargeting.py) alike; and the support polygon
their margins are measured on."""
from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.body import human, sides
from pipeline.core import biped as bp
from pipeline.core import inverse_dynamics, stabilize


def joint_dof(name: str) -> tuple[str, str]:
    """The joint and the degree of freedom of a model joint's name.

    ``hip_l_flexion`` -> (``hip_l``, ``flexion``): the joint is the name's first two words where
    the second is a side ("l" or "r") and more follow, else its first word; the dof is the rest.

    Parameters
    ----------
    name : str
        The model joint's name.

    Returns
    -------
    joint : str
        The joint, e.g. ``hip_l``.
    dof : str
        Its degree of freedom, e.g. ``flexion``.
    """
    parts = name.split("_")
    k = 2 if len(parts) > 2 and parts[1] in ("l", "r") else 1
    return "_".join(parts[:k]), "_".join(parts[k:])


def angle_rows(model, wid: str, variant: str, t: np.ndarray, Q: np.ndarray) -> pd.DataFrame:
    """``joint_angles`` rows of configurations at times ``t``, frames 1 ... n.

    Parameters
    ----------
    model : pinocchio.Model
        The model of ``Q``; each joint after its floating base (one angle each) gives rows.
    wid : str
        The walk_id.
    variant : str
        The variant.
    t : (n,) ndarray
        The sample times, s.
    Q : (n, nq) ndarray
        The configurations (base position m, base orientation as a unit quaternion, joint angles
        rad).

    Returns
    -------
    pandas.DataFrame
        One row per joint and frame: walk_id, variant, frame, time_s (s), joint, dof, angle_rad
        (rad), valid (true).
    """
    names = [joint_dof(model.names[j]) for j in range(2, model.njoints)]
    idx = [model.joints[j].idx_q for j in range(2, model.njoints)]
    n, k = len(t), len(idx)
    return pd.DataFrame({"walk_id": wid, "variant": variant, "frame": np.tile(np.arange(1, n + 1, dtype=np.int32), k),
                         "time_s": np.tile(t, k), "joint": np.repeat([a for a, _ in names], n),
                         "dof": np.repeat([b for _, b in names], n), "angle_rad": Q[:, idx].T.ravel(), "valid": True})


def support(b: bp.Biped, planted: dict, down: dict, heel_off: dict, toe_x: dict | None = None,
            heel_on: dict | None = None) -> list:
    """The support polygon of each sample: the convex hull of the soles down at their footprints.

    Of a foot on its toe (``heel_off``), only the toe edge counts, or with ``toe_x`` the sole
    ahead of where the toe link starts; of a foot on its heel (``heel_on``), the heel edge.

    Parameters
    ----------
    b : Biped
        The biped whose soles they are.
    planted : dict
        Side -> (n, 4) ndarray, x, y, z (m), yaw (rad) of the foot's footprint.
    down : dict
        Side -> (n,) bool ndarray, the foot down.
    heel_off : dict
        Side -> (n,) bool ndarray, the foot on its toe.
    toe_x : dict or None, default None
        Side -> float, the x in the footstep frame where a toe link starts, m (None: a foot on its
        toe stands on its toe edge).
    heel_on : dict or None, default None
        Side -> (n,) bool ndarray, the foot on its heel (None: never).

    Returns
    -------
    list of ndarray
        One (k, 2) ndarray per sample: the polygon's corners, lab x, y, m (the convex hull's
        vertices; one foot on one edge: a segment, its two ends).
    """
    from scipy.spatial import ConvexHull, QhullError
    polys, hulls = [], {}
    for i in range(len(down["l"])):
        pts = []
        for s in sides.LETTERS:
            if down[s][i]:
                x, y, _, yaw = planted[s][i]
                c, si = np.cos(yaw), np.sin(yaw)
                corners = b.sole[s]
                if heel_off[s][i]:          # on its toe: the toe edge, or the toe link's sole
                    corners = corners[1:3] if toe_x is None else np.array(
                        [[toe_x[s], corners[0, 1]], *corners[1:3], [toe_x[s], corners[3, 1]]])
                elif heel_on is not None and heel_on[s][i]:
                    corners = corners[[0, 3]]
                pts.append(corners @ np.array([[c, si], [-si, c]]) + [x, y])
        P = np.concatenate(pts)
        key = P.tobytes()
        if key not in hulls:        # a stance's samples share their soles: one hull for them all
            try:
                hulls[key] = P[ConvexHull(P).vertices]
            except QhullError:          # one foot on one edge: a segment, its two ends
                d = P - P.mean(axis=0)
                u = np.linalg.svd(d, full_matrices=False)[2][0]
                hulls[key] = P[[np.argmin(d @ u), np.argmax(d @ u)]]
        polys.append(hulls[key])
    return polys


def pose_rows(wid: str, variant: str, frames: np.ndarray, t: np.ndarray, Q: np.ndarray) -> pd.DataFrame:
    """``pelvis_pose`` rows of the bases of configurations.

    Parameters
    ----------
    wid : str
        The walk_id.
    variant : str
        The variant.
    frames : (n,) ndarray
        The frame numbers (int).
    t : (n,) ndarray
        The sample times, s.
    Q : (n, nq) ndarray
        The configurations (base position m, base orientation as a unit quaternion, joint angles
        rad).

    Returns
    -------
    pandas.DataFrame
        One row per frame: walk_id, variant, frame, time_s (s), the base's position x_m, y_m, z_m
        (m) and orientation qx, qy, qz, qw (a unit quaternion).
    """
    return pd.DataFrame({"walk_id": wid, "variant": variant, "frame": frames, "time_s": t,
                         "x_m": Q[:, 0], "y_m": Q[:, 1], "z_m": Q[:, 2], "qx": Q[:, 3], "qy": Q[:, 4],
                         "qz": Q[:, 5], "qw": Q[:, 6]})


def tables(model, wid: str, frames: np.ndarray, t: np.ndarray, res: stabilize.Result, target: np.ndarray,
           polys: list, down: dict, before: str, after: str, walk: dict, Q_before: np.ndarray | None = None,
           angles: bool = True) -> dict:
    """The tables of one stabilized walk.

    Its angles (unless ``angles`` is false: a robot's go to its own table) and base pose (of the
    walk before, too, when ``Q_before`` is given), ``zmp`` (target, model, each iteration's) and
    ``stability`` before and after, the iteration log and its ``walks`` row.

    Parameters
    ----------
    model : pinocchio.Model
        The model of the configurations.
    wid : str
        The walk_id.
    frames : (n,) ndarray
        The frame numbers (int).
    t : (n,) ndarray
        The sample times, s.
    res : stabilize.Result
        The stabilization's result.
    target : (n, 2) ndarray
        The target ZMP, m.
    polys : list of ndarray
        Each sample's support polygon, (k, 2) lab x, y, m (``support``).
    down : dict
        Side -> (n,) bool ndarray, the foot down.
    before : str
        The variant of the walk before stabilization.
    after : str
        The variant of the stabilized walk.
    walk : dict
        The ``walks`` row's fields that say what walk it is.
    Q_before : (n, nq) ndarray or None, default None
        The walk before stabilization (None: no angles or base pose of it).
    angles : bool, default True
        Whether to make ``joint_angles`` rows.

    Returns
    -------
    dict
        Table name -> pandas.DataFrame: ``joint_angles`` (with ``angles``), ``pelvis_pose``,
        ``zmp`` (m), ``stability`` (the model ZMP's margin in its support polygon, m, positive
        inside), ``stabilization`` (a row per iteration) and ``walks`` (one row; its
        ``min_margin_mm``, mm, the least margin after stabilization, the first and last samples
        left out).
    """
    frames = frames.astype(np.int32)
    phase = np.where(down["l"] & down["r"], "double", "single")
    out = {"joint_angles": [], "pelvis_pose": [], "zmp": [], "stability": []}
    margins = {}
    for variant, Q, z in ((before, Q_before, res.initial_zmp), (after, res.Q, res.zmp)):
        if Q is not None:
            if angles:
                rows = angle_rows(model, wid, variant, t, Q)
                rows["frame"] = np.tile(frames, len(rows) // len(frames))
                out["joint_angles"].append(rows)
            out["pelvis_pose"].append(pose_rows(wid, variant, frames, t, Q))
        # after: the model ZMP of every iteration before the last too (the paper's Fig. 2/3)
        steps = [(f"iteration_{k}", h) for k, h in enumerate(res.history[:-1], start=1)] if variant == after else []
        for source, p in (("target", target), ("model", z), *steps):
            out["zmp"].append(pd.DataFrame({"walk_id": wid, "variant": variant, "frame": frames, "time_s": t,
                                            "source": source, "x_m": p[:, 0], "y_m": p[:, 1]}))
        margins[variant] = inverse_dynamics.margins(polys, z)
        out["stability"].append(pd.DataFrame({"walk_id": wid, "variant": variant, "frame": frames, "time_s": t,
                                              "phase": phase, "left_down": down["l"], "right_down": down["r"],
                                              "margin_model_m": margins[variant], "margin_plates_m": np.nan}))
    tables = {k: pd.concat(v, ignore_index=True) for k, v in out.items() if v}
    tables["stabilization"] = pd.DataFrame([{"walk_id": wid, "variant": after, **row} for row in res.log])
    first, last = res.log[0], res.log[-1]
    tables["walks"] = pd.DataFrame([{
        "walk_id": wid, "variant": after, **walk, "samples": len(t),
        "iterations": last["iteration"], "converged": res.converged,
        "initial_mean_mm": first["mean_mm"], "initial_max_mm": first["max_mm"],
        "final_mean_mm": last["mean_mm"], "final_max_mm": last["max_mm"], "stabilize_ms": last["elapsed_ms"],
        "min_margin_mm": 1e3 * float(np.nanmin(margins[after][1:-1]))}])
    return tables


def walk_loads(model, wid: str, t: np.ndarray, Q: np.ndarray, dt: float, down: dict, floor_z: np.ndarray,
               pts: dict, body_kg: float, frames: np.ndarray | None = None) -> pd.DataFrame:
    """``joint_loads`` of a digital human's walk: RNEA with the ground reaction the motion needs.

    The ground reaction (Kagami & Kuffner eq. 1's wrench) is on the feet down. In double support
    it is shared by where the ZMP lies between the two feet's points ``pts`` (their own centres
    of pressure), both points shifted alike so that the shares' centre of pressure is the ZMP
    (the total wrench is kept exactly). Per kg is per ``body_kg``, the body without what it
    carries.

    Parameters
    ----------
    model : pinocchio.Model
        The digital human's model.
    wid : str
        The walk_id.
    t : (n,) ndarray
        The sample times, s.
    Q : (n, nq) ndarray
        The configurations (base position m, base orientation as a unit quaternion, joint angles
        rad).
    dt : float
        The sampling interval, s.
    down : dict
        Side -> (n,) bool ndarray, the foot down.
    floor_z : (n,) ndarray
        The height of the support plane, m.
    pts : dict
        Side -> (n, 2) ndarray, each foot's own centre of pressure, lab x, y, m.
    body_kg : float
        The body's mass without what it carries, kg.
    frames : (n,) ndarray or None, default None
        The frame numbers (None: 1 ... n).

    Returns
    -------
    pandas.DataFrame
        The ``joint_loads`` rows, variant "stabilized".

    References
    ----------
    Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (1).
    """
    from pipeline.core import zmp as zmpk
    V, A = zmpk.velocities(model, Q, dt)
    F, M, _ = zmpk.required_wrench(model, Q, V, A)
    Fs, Cs, Ts, carrier = inverse_dynamics.share_ground_reaction(F, M, floor_z, pts, down)
    n = len(Q)
    firsts = [model.getJointId(j.dofs[0].name) for j in human.load_definition().joints.values()]
    tau, fj, _ = inverse_dynamics.inverse_dynamics(model, Q, V, A, Fs, Cs, Ts, carrier, firsts)
    frames = np.arange(1, n + 1) if frames is None else frames
    rows = inverse_dynamics.joint_load_rows(model, wid, frames, t, tau, fj, firsts, V, body_kg,
                                    {"left": np.zeros(n, bool), "right": np.zeros(n, bool)})
    rows.insert(1, "variant", "stabilized")
    return rows
