"""Stage ``dynamics``: ZMP, joint loads by inverse dynamics, residuals and the stability margin.

Reads ``joint_angles``, ``pelvis_pose``, ``force_plates_point``, ``force_plates``, ``plates``,
``model_outputs`` and the subject's URDF; writes ``zmp``, ``zmp_agreement``, ``joint_loads``,
``residuals``, ``residual_summary``, ``stability`` and extends ``validation`` with moments.

Inverse dynamics is Pinocchio's RNEA along the measured kinematics (generalised velocities
and accelerations by central differences on the configuration manifold) with each plate's
wrench applied to the foot on it (the foot over the plate, as the gait stage assigns it). The
plates are low-pass filtered with the markers' cutoff so kinetics and kinematics stay
consistent. Where a foot is down (nearly still, its sole within ``CONTACT_HEIGHT_M`` of the
ground under it) but on no loaded plate, its ground reaction is unknown: that leg's loads and the
frame's residuals are NaN with ``known = false``, never silently wrong. So are a foot's partly on
its floor plate (its heel or toe point bearing on the floor beyond the plate's edge: a heel landing
behind it), where the plate measures only part of that foot's reaction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.body import human, sides
from pipeline.core import filters, gait_events, zmp

CONTACT_HEIGHT_M = 0.03


CONTACT_SPEED_M_S = 0.3


FOOT_HALF_WIDTH_M = 0.045


BEARING_HEIGHT_M = 0.01     # a sole point within this of the ground under it bears load


# the sole points (markers' projections) against the plates' corners are good to about this: the
# sample's toe marker lands 2-2.5 cm past plate 1's edge while the plates carry 95-97 % of what
# the motion needs
EDGE_MARGIN_M = 0.03


RESIDUAL_FORCE_N, RESIDUAL_MOMENT_NM = 25.0, 75.0     # OpenSim's guideline peaks (Hicks et al. 2015)


LEG = ("hip", "knee", "ankle")


@dataclass(frozen=True)
class DynamicsOptions:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """Dynamics stage options: the low-pass cutoff, the plates' force threshold, carried loads and mass refits.

    Parameters
    ----------
    cutoff_hz : float, default filters.DEFAULT_CUTOFF_HZ
        Low-pass cutoff of the plates' wrenches and of the generalised velocities (the markers' cutoff),
        Hz; 0 or less filters nothing.
    fz_threshold_n : float, default 20.0
        Vertical force a plate must exceed to count as loaded, N.
    loads : tuple of str, default ()
        Carried loads, ``"hand_right=10kg"``, ...: one more variant each (pipeline.body.loads).
    refit_masses : bool, default False
        Refit segment masses per subject against its plates (pipeline.body.massfit).
    """
    cutoff_hz: float = filters.DEFAULT_CUTOFF_HZ
    fz_threshold_n: float = 20.0
    loads: tuple = ()          # "hand_right=10kg", ...: one more variant each (pipeline.body.loads)
    refit_masses: bool = False  # refit segment masses per subject against its plates (pipeline.body.massfit)


def plate_arrays(plates: pd.DataFrame, frames: np.ndarray, rate: float, cutoff_hz: float):
    """Per plate (sorted): force, centre of pressure and free moment at the given frames, low-pass filtered.

    The force and its moment about the lab origin are low-pass filtered at ``cutoff_hz`` and the CoP
    recomputed from them, on the plane of the plate's median CoP height; the free moment is the rest of
    the moment about the vertical. Frames where the plate has no CoP (unloaded) or no finite force are NaN.

    Parameters
    ----------
    plates : pandas.DataFrame or None
        ``force_plates_point`` rows: ``plate``, ``frame``, lab force ``fx_n``, ``fy_n``, ``fz_n`` (N), CoP
        ``cop_x_m``, ``cop_y_m``, ``cop_z_m`` (m) and ``free_moment_nm`` (N m).
    frames : (n,) ndarray
        The frame numbers to take.
    rate : float
        Frame rate, Hz.
    cutoff_hz : float
        Low-pass cutoff, Hz.

    Returns
    -------
    ids : list
        The P plates' numbers, sorted: the order of the arrays' second axis.
    F : (n, P, 3) ndarray
        Force, lab axes, N.
    C : (n, P, 3) ndarray
        Centre of pressure, lab, m.
    T : (n, P) ndarray
        Free moment about the vertical, N m.
    """
    ids = sorted(plates["plate"].unique()) if plates is not None and len(plates) else []
    n, P = len(frames), len(ids)
    F, C, T = np.full((n, P, 3), np.nan), np.full((n, P, 3), np.nan), np.full((n, P), np.nan)
    if P:
        # as arrays once: selecting each plate's rows in pandas costs more than filtering them
        plate, at = plates["plate"].to_numpy(), plates["frame"].to_numpy()
        values = np.column_stack([plates[c].to_numpy(float) for c in
                                  ("fx_n", "fy_n", "fz_n", "cop_x_m", "cop_y_m", "cop_z_m", "free_moment_nm")])
    for k, pid in enumerate(ids):
        rows = np.flatnonzero(plate == pid)
        if not len(rows):            # a null plate number matches no row: the plate stays NaN
            continue
        if len(np.unique(at[rows])) < len(rows):
            raise ValueError(f"force_plates_point: plate {pid} has two rows of one frame")
        hit = pd.Index(at[rows]).get_indexer(frames)
        g = np.where((hit >= 0)[:, None], values[rows[hit]], np.nan)     # hit -1: the frame has no row
        force, cop, tz = g[:, :3], g[:, 3:6], g[:, 6]
        f = filters.lowpass(force, rate, cutoff_hz)
        # filter the moment about the lab origin, then place the force back where it acts
        m = np.cross(np.nan_to_num(cop), np.nan_to_num(force))
        m[:, 2] += np.nan_to_num(tz)
        m = filters.lowpass(m, rate, cutoff_hz)
        z = np.nanmedian(cop[:, 2]) if np.isfinite(cop[:, 2]).any() else 0.0
        with np.errstate(invalid="ignore", divide="ignore"):
            cx = (z * f[:, 0] - m[:, 1]) / f[:, 2]
            cy = (m[:, 0] + z * f[:, 1]) / f[:, 2]
        loaded = np.isfinite(cop[:, 0]) & np.isfinite(f[:, 2])
        F[loaded, k] = f[loaded]
        C[loaded, k] = np.column_stack([cx, cy, np.full(n, z)])[loaded]
        T[loaded, k] = (m[:, 2] - (cx * f[:, 1] - cy * f[:, 0]))[loaded]
    return ids, F, C, T


def plate_carriers(plates_point: pd.DataFrame, feet: dict, frames: np.ndarray, rate: float, ids: list,
                   fz_threshold_n: float, geometry: pd.DataFrame | None = None,
                   analog: pd.DataFrame | None = None) -> np.ndarray:
    """The foot each plate carries, frame by frame: its contacts (``gait_events.plate_contacts``),
    each with the foot that makes it, from the contact's first frame to the frame before its last.

    Parameters
    ----------
    plates_point : pandas.DataFrame
        The capture's ``force_plates_point`` rows.
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray, the sole points at ``frames``, m.
    frames : (n,) ndarray
        Frame numbers.
    rate : float
        Frame rate, Hz.
    ids : list
        The P plates' numbers, in the order of the result's columns (``plate_arrays``' ids).
    fz_threshold_n : float
        Vertical force over which a plate is loaded, N.
    geometry : pandas.DataFrame or None, optional
        The capture's ``plates`` rows.
    analog : pandas.DataFrame or None, optional
        The capture's ``force_plates`` rows (to time the contacts on the analog samples).

    Returns
    -------
    (n, P) ndarray
        ``"left"``, ``"right"``, or ``""`` where the plate carries no foot (object array of str).
    """
    carrier = np.full((len(frames), len(ids)), "", dtype=object)
    contacts = gait_events.plate_contacts(plates_point, feet, frames, rate, gait_events.GaitOptions(fz_threshold_n),
                                          geometry, analog)
    col = {pid: k for k, pid in enumerate(ids)}
    for plate, side, f_on, f_off, *_ in contacts:
        carrier[(frames >= f_on) & (frames < f_off), col[plate]] = side
    return carrier


def ankle_joint_ids(model) -> dict:
    """The model's joint id of each ankle's last DOF (inversion), where a foot's ground reaction is applied.

    Parameters
    ----------
    model : pinocchio.Model
        The digital human, with joints ``ankle_l_inversion`` and ``ankle_r_inversion``.

    Returns
    -------
    dict
        side (``"left"``, ``"right"``) -> joint id (int).
    """
    return {s: model.getJointId(f"ankle_{s[0]}_inversion") for s in sides.LETTER}


def share_ground_reaction(F: np.ndarray, M: np.ndarray, floor_z, pts: dict, down: dict) -> tuple:
    """Share the ground reaction a motion needs between the feet down.

    In double support the share is by where the reaction's ZMP lies between the two feet's points ``pts``
    (their own centres of pressure), both points shifted alike so that the shares' centre of pressure is
    the ZMP (the total wrench is kept exactly). In single support the foot down takes it all (with neither
    down, the right foot does). The result is ``inverse_dynamics``' (F, C, T, carrier) with 'left' /
    'right' carriers.

    Parameters
    ----------
    F : (n, 3) ndarray
        Force of the ground reaction the motion needs, lab axes, N.
    M : (n, 3) ndarray
        Its moment about the lab origin, N m.
    floor_z : float or (n,) ndarray
        Height of the ground: the plane of the ZMP and of the shares' centres of pressure, m.
    pts : dict
        ``"l"``, ``"r"`` -> (n, 2) ndarray: each foot's own centre of pressure (lab x, y), m.
    down : dict
        ``"l"``, ``"r"`` -> (n,) bool ndarray: the foot is down.

    Returns
    -------
    F : (n, 2, 3) ndarray
        Each foot's share of the force (left, right), lab axes, N.
    C : (n, 2, 3) ndarray
        Each share's centre of pressure, lab, m (at ``floor_z``).
    T : (n, 2) ndarray
        Each share's free moment about the vertical, N m.
    carrier : (n, 2) ndarray
        ``"left"``, ``"right"``, or ``""`` where that foot takes no share (object array of str).
    """
    from pipeline.core import zmp as zmpk
    p = zmpk.zmp_of_wrench(F, M, floor_z)
    pts = {s: np.nan_to_num(pts[s]) for s in ("l", "r")}
    both = down["l"] & down["r"]
    seg = pts["r"] - pts["l"]
    u = np.clip(((p - pts["l"]) * seg).sum(1) / np.maximum((seg * seg).sum(1), 1e-12), 0.0, 1.0)
    wl = np.where(both, 1.0 - u, np.where(down["l"], 1.0, 0.0))
    w = {"l": wl, "r": 1.0 - wl}
    shift = p - (w["l"][:, None] * pts["l"] + w["r"][:, None] * pts["r"])
    n = len(F)
    Fs, Cs, Ts = np.zeros((n, 2, 3)), np.zeros((n, 2, 3)), np.zeros((n, 2))
    free = M[:, 2] - (p[:, 0] * F[:, 1] - p[:, 1] * F[:, 0])
    carrier = np.full((n, 2), "", dtype=object)
    for k, (s, side) in enumerate((("l", "left"), ("r", "right"))):
        Fs[:, k] = w[s][:, None] * F
        Cs[:, k, :2], Cs[:, k, 2] = pts[s] + shift, floor_z
        Ts[:, k] = w[s] * free
        carrier[w[s] > 0, k] = side
    return Fs, Cs, Ts, carrier


def inverse_dynamics(model, Q, V, A, F, C, T, carrier: np.ndarray, joints: list | None = None,
                     M_extra: np.ndarray | None = None, feet: dict | None = None):
    """RNEA per frame with plate k's wrench on the foot ``carrier[i, k]`` ('' for none).

    Only plates with a finite force and a carrier are applied. ``M_extra`` is more moment about the lab
    origin on plate k's foot (a carried load's share).

    Without joint forces asked (``joints`` empty) and with a free-flying base, the plates' wrenches enter
    through each foot's world Jacobian, tau -= J^T w, after RNEA without external forces: the same torques
    (a test checks) with two Pinocchio calls per frame instead of a forward kinematics pass and a Force per
    plate; each call from Python costs more than RNEA's own arithmetic.

    Parameters
    ----------
    model : pinocchio.Model
        The body's model (a free flyer first for the base residual).
    Q : (n, nq) ndarray
        Configurations: base position (m) and quaternion (x, y, z, w), then joint angles (rad).
    V : (n, nv) ndarray
        Generalised velocities, m/s and rad/s.
    A : (n, nv) ndarray
        Generalised accelerations, m/s^2 and rad/s^2.
    F : (n, P, 3) ndarray
        Each plate's force, lab axes, N (NaN where unloaded).
    C : (n, P, 3) ndarray
        Each plate's centre of pressure, lab, m.
    T : (n, P) ndarray
        Each plate's free moment about the vertical, N m.
    carrier : (n, P) ndarray
        The foot (a key of ``feet``, e.g. ``"left"``) plate k's wrench acts on at frame i, ``""`` for none.
    joints : list of int or None, optional
        The joints (ids) whose transmitted spatial forces are returned; default all.
    M_extra : (n, P, 3) ndarray or None, optional
        More moment about the lab origin on plate k's foot (a carried load's share), N m.
    feet : dict or None, optional
        carrier -> joint id the wrench is applied to; default the digital human's ankles
        (``ankle_joint_ids``).

    Returns
    -------
    tau : (n, nv) ndarray
        Generalised forces: tau[:, :6] is the base residual in the pelvis frame (force N, moment N m), the
        rest the joint torques, N m.
    fj : (n, len(joints), 6) ndarray
        Spatial forces (force N, moment N m) transmitted by ``joints``, in their frames; (n, 0, 6) on the
        Jacobian path.
    base : (n, 4, 4) ndarray
        The base placement (homogeneous; translation in m).
    """
    import pinocchio as pin
    data = model.createData()
    feet = feet or ankle_joint_ids(model)
    joints = list(range(model.njoints)) if joints is None else list(joints)
    n = len(Q)
    applied = np.isfinite(F).all(axis=2) & (carrier != "")
    # each plate's moment about the lab origin, every frame at once (np.cross per vector is slow)
    M = zmp.cross(C, F)
    M[..., 2] += T
    if M_extra is not None:
        M += M_extra
    free = model.joints[1].shortname() == "JointModelFreeFlyer"
    base = free_flyer_placements(model, Q) if free else np.zeros((n, 4, 4))
    if not joints and free:
        return _minus_jacobian_wrenches(model, data, Q, V, A, F, M, applied, carrier, feet), np.zeros((n, 0, 6)), base
    tau = np.zeros((n, model.nv))
    fj = np.zeros((n, len(joints), 6))
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    on = [[] for _ in range(n)]        # the plates applied in each frame
    for i, k in zip(*np.nonzero(applied)):
        on[i].append(k)
    for i in range(n):
        used = []
        if on[i]:
            pin.forwardKinematics(model, data, Q[i])
            for k in on[i]:
                j = feet[carrier[i, k]]
                fext[j] = fext[j] + data.oMi[j].actInv(pin.Force(F[i, k], M[i, k]))
                used.append(j)
        tau[i] = pin.rnea(model, data, Q[i], V[i], A[i], fext)
        if joints:
            f = data.f.tolist()        # one conversion: indexing data.f converts per call
            fj[i] = [f[j].vector for j in joints]
        if not free:
            base[i] = data.oMi[1].homogeneous
        for j in used:
            fext[j] = pin.Force.Zero()
    return tau, fj, base


def _minus_jacobian_wrenches(model, data, Q, V, A, F, M, applied, carrier, feet) -> np.ndarray:
    """tau (n, nv): RNEA without external forces, less J^T w for each foot's plate wrench w (lab
    axes, force F and moment M about the origin, summed over the plates ``applied`` to it)."""
    import pinocchio as pin
    n = len(Q)
    tau = np.zeros((n, model.nv))
    Js = np.zeros((n, 6, model.nv))
    loaded = applied.any(axis=1)
    for i in range(n):
        tau[i] = pin.rnea(model, data, Q[i], V[i], A[i])
        if loaded[i]:
            Js[i] = pin.computeJointJacobians(model, data, Q[i])
    F0, M0 = np.nan_to_num(F), np.nan_to_num(M)
    idx_v, nvs = list(model.idx_vs), list(model.nvs)       # model.joints[s] copies a joint per call
    for name, j in feet.items():
        on = (applied & (carrier == name))[..., None]
        if not on.any():
            continue
        w = np.concatenate([np.where(on, F0, 0.0).sum(axis=1), np.where(on, M0, 0.0).sum(axis=1)], axis=1)
        # joint j's world Jacobian: the columns of the joints supporting it
        cols = np.concatenate([np.arange(idx_v[s], idx_v[s] + nvs[s]) for s in model.supports[j] if s > 0])
        tau[:, cols] -= np.einsum("nkc,nk->nc", Js[:, :, cols], w)
    return tau


def free_flyer_placements(model, Q: np.ndarray) -> np.ndarray:
    """Placement of joint 1, a free flyer, at each configuration: what RNEA's data.oMi[1] holds.

    From the configurations' position and unit quaternion (x, y, z, w, Pinocchio's and scipy's order),
    after the joint's fixed placement.

    Parameters
    ----------
    model : pinocchio.Model
        A model whose joint 1 is a free flyer.
    Q : (n, nq) ndarray
        Configurations: base position (m) and quaternion (x, y, z, w) first.

    Returns
    -------
    (n, 4, 4) ndarray
        Homogeneous placements in the lab (translation in m).
    """
    from scipy.spatial.transform import Rotation
    J = model.jointPlacements[1]
    out = np.zeros((len(Q), 4, 4))
    out[:, :3, :3] = J.rotation @ Rotation.from_quat(Q[:, 3:7]).as_matrix()
    out[:, :3, 3] = Q[:, :3] @ J.rotation.T + J.translation
    out[:, 3, 3] = 1.0
    return out


def required_from_residual(tau: np.ndarray, base: np.ndarray, plate_force: np.ndarray,
                           plate_moment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ground reaction the motion needs (lab force, moment about the origin).

    What the plates gave plus what the base still lacked (RNEA's base rows, a spatial force in the pelvis
    frame).

    Parameters
    ----------
    tau : (n, nv) ndarray
        RNEA's generalised forces; tau[:, :6] the base residual in the pelvis frame (force N, moment N m).
    base : (n, 4, 4) ndarray
        The base placement (homogeneous; translation in m).
    plate_force : (n, 3) ndarray
        The plates' total force, lab axes, N.
    plate_moment : (n, 3) ndarray
        The plates' total moment about the lab origin, N m.

    Returns
    -------
    force : (n, 3) ndarray
        The force the motion needs, lab axes, N.
    moment : (n, 3) ndarray
        Its moment about the lab origin, N m.
    """
    R, p = base[:, :3, :3], base[:, :3, 3]
    f = np.einsum("nij,nj->ni", R, tau[:, :3])
    m = np.einsum("nij,nj->ni", R, tau[:, 3:6]) + np.cross(p, f)
    return plate_force + f, plate_moment + m


def contact_state(feet: dict, rate: float, ground: dict) -> dict:
    """Where each foot is down: nearly still, and its sole within CONTACT_HEIGHT_M of the ground under it.

    The ground under it is ``ground_level``'s: whatever its height, a level floor, a stair tread, a landing
    without a plate. Nearly still: the horizontal speed of the heel-toe midpoint under CONTACT_SPEED_M_S.

    Parameters
    ----------
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the sole points, m.
    rate : float
        Frame rate, Hz.
    ground : dict
        side -> (n,) ndarray: height of the ground under the foot, m (``ground_level``).

    Returns
    -------
    dict
        side -> (n,) bool ndarray: the foot is down.
    """
    out = {}
    for s, pts in feet.items():
        sole = np.minimum(pts["heel"][:, 2], pts["toe"][:, 2])
        low = sole - ground[s] < CONTACT_HEIGHT_M
        mid = 0.5 * (pts["heel"] + pts["toe"])
        speed = np.linalg.norm(np.gradient(mid[:, :2], 1.0 / rate, axis=0), axis=1)
        out[s] = low & (speed < CONTACT_SPEED_M_S)
    return out


def ground_level(feet: dict, rate: float, window_s: float = 0.3) -> dict:
    """Height of the ground under each foot: the lowest its sole gets within +-window_s/2.

    Whatever the ground is: a level floor, a stair tread, a landing without a plate. The window is an odd
    number of frames, at least 3.

    Parameters
    ----------
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the sole points, m.
    rate : float
        Frame rate, Hz.
    window_s : float, default 0.3
        Length of the window, s.

    Returns
    -------
    dict
        side -> (n,) ndarray: height of the ground under the foot, m.
    """
    from scipy.ndimage import minimum_filter1d
    size = max(3, int(round(window_s * rate)) | 1)
    return {s: minimum_filter1d(np.nan_to_num(np.minimum(p["heel"][:, 2], p["toe"][:, 2]), nan=np.inf),
                                size=size, mode="nearest") for s, p in feet.items()}


def partly_off(feet: dict, ground: dict, carrier: np.ndarray, ids: list, geometry: pd.DataFrame | None) -> dict:
    """Where the foot a floor plate carries also bears on the floor beyond the plate.

    Its heel or toe point is within BEARING_HEIGHT_M of the ground and more than EDGE_MARGIN_M outside every
    plate that carries the foot. Raised plates (steps) are not judged: beyond a step's edge there is no
    floor to bear on. The toes beyond the toe marker are not judged either (where the marker sits differs
    between marker sets by more than the toes' length).

    Parameters
    ----------
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the sole points, m.
    ground : dict
        side -> (n,) ndarray: height of the ground under the foot, m (``ground_level``).
    carrier : (n, P) ndarray
        The side (a key of ``feet``) each plate carries at each frame, ``""`` for none.
    ids : list
        The P plates' numbers, in ``carrier``'s column order.
    geometry : pandas.DataFrame or None
        The capture's ``plates`` rows (corners and ``centre_z_m``, m).

    Returns
    -------
    dict
        side -> (n,) bool ndarray: the foot bears partly on the floor beyond its floor plate.
    """
    n = len(carrier)
    out = {s: np.zeros(n, bool) for s in feet}
    level = gait_events.floor_plates(geometry)
    floor_cols = [k for k, pid in enumerate(ids) if int(pid) in level]
    if not floor_cols:
        return out
    for s, p in feet.items():
        carried = carrier == s
        on_floor_plate = carried[:, floor_cols].any(axis=1)
        if not on_floor_plate.any():
            continue
        for xyz in (p["heel"], p["toe"]):
            over = gait_events.over_plates(xyz[:, :2], geometry, margin_m=EDGE_MARGIN_M)
            inside = np.zeros(n, bool)
            for k, pid in enumerate(ids):
                inside |= carried[:, k] & over.get(int(pid), np.zeros(n, bool))
            out[s] |= on_floor_plate & (xyz[:, 2] - ground[s] < BEARING_HEIGHT_M) & ~inside
    return out


def support_polygons(feet: dict, down: dict) -> list:
    """Corners of the support polygon at every frame.

    The convex hull of each down foot's sole rectangle (heel to toe, +-FOOT_HALF_WIDTH_M across),
    wrapped (Jarvis's march) over all frames at once: at most eight corners, so eight steps of
    eight candidates, where a hull per frame (Qhull) cost more in its call than in its arithmetic.

    Parameters
    ----------
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the sole points, m.
    down : dict
        side -> (n,) bool ndarray: the foot is down.

    Returns
    -------
    list of (k, 2) ndarray or None
        Per frame, the hull's corners (lab x, y), m, counter-clockwise from the one of least x
        (then y); None with no foot down, a down corner unseen (not finite), or a degenerate
        (collinear) set.

    References
    ----------
    .. [1] Jarvis (1973), On the identification of the convex hull of a finite set of points in
       the plane.
    """
    corners, valid = [], []
    for s, d in down.items():
        h, t = feet[s]["heel"][:, :2], feet[s]["toe"][:, :2]
        ax = t - h
        length = np.linalg.norm(ax, axis=1, keepdims=True)
        nrm = np.column_stack([-ax[:, 1], ax[:, 0]]) / np.where(length > 0, length, 1.0) * FOOT_HALF_WIDTH_M
        corners += [h + nrm, h - nrm, t + nrm, t - nrm]
        valid += [np.asarray(d, bool)] * 4
    P, ok = np.stack(corners, axis=1), np.stack(valid, axis=1)          # (n, K, 2), (n, K)
    n, K = ok.shape
    rows = np.arange(n)
    x = np.where(ok, P[..., 0], np.inf)
    first = np.where(ok & (x == x.min(axis=1, keepdims=True)), P[..., 1], np.inf).argmin(axis=1)
    hull = np.full((n, K + 1), -1)
    hull[:, 0] = first
    cur, open_ = first.copy(), ok.sum(axis=1) >= 3
    for step in range(1, K + 1):
        c = P[rows, cur]
        cand = np.full(n, -1)
        for k in range(K):
            better = ok[:, k] & (k != cur)
            have = cand >= 0
            e = P[rows, np.maximum(cand, 0)] - c
            f = P[:, k] - c
            cross = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
            # k right of c -> cand, or on that line and farther: the next corner is k
            farther = (cross == 0) & ((f * f).sum(axis=1) > (e * e).sum(axis=1))
            cand = np.where(better & (~have | (cross < 0) | farther), k, cand)
        done = ~open_ | (cand == first) | (cand < 0)
        hull[:, step] = np.where(done, -1, cand)
        open_ &= ~done
        cur = np.where(done, cur, cand)
        if not open_.any():
            break
    # twice the hull's area (shoelace), each corner to the next, the last to the first
    size = (hull >= 0).sum(axis=1)
    nxt = np.where(np.arange(K + 1) + 1 < size[:, None], np.roll(hull, -1, axis=1), hull[:, :1])
    a, b = P[rows[:, None], np.maximum(hull, 0)], P[rows[:, None], np.maximum(nxt, 0)]
    area2 = np.where(hull >= 0, a[..., 0] * b[..., 1] - b[..., 0] * a[..., 1], 0.0).sum(axis=1)
    # a frame with an unseen down corner, or fewer than 3 corners, or no area (collinear) has none
    has = (size >= 3) & (area2 > 2e-12) & (np.isfinite(P).all(axis=2) | ~ok).all(axis=1) & ~open_
    return [P[i, hull[i, :size[i]]] if has[i] else None for i in range(n)]


def margin(poly: np.ndarray | None, p: np.ndarray) -> float:
    """Signed distance from p to the polygon's boundary: positive inside (``margins`` of one).

    Parameters
    ----------
    poly : (k, 2) ndarray or None
        The polygon's corners (lab x, y), counter-clockwise as ``support_polygons``' hulls run, m.
    p : (2,) ndarray
        The point (lab x, y), m.

    Returns
    -------
    float
        The signed distance, m; NaN without a polygon or a finite point.
    """
    return float(margins([poly], np.asarray(p, dtype=float)[None])[0])


def margins(polys: list, points: np.ndarray) -> np.ndarray:
    """Signed distance from each point to its polygon's boundary: positive inside.

    Frames whose polygons have the same number of corners are computed together.

    Parameters
    ----------
    polys : list of (k, 2) ndarray or None
        Per frame, the polygon's corners (lab x, y), counter-clockwise as ``support_polygons``'
        hull runs, m; None where there is none.
    points : (n, 2) ndarray
        Per frame, the point (lab x, y), m.

    Returns
    -------
    (n,) ndarray
        The signed distances, m; NaN without a polygon or a finite point.
    """
    points = np.asarray(points, dtype=float)
    out = np.full(len(points), np.nan)
    sizes = np.array([-1 if q is None else len(q) for q in polys])
    ok = np.isfinite(points).all(axis=1) & (sizes > 0)
    for k in np.unique(sizes[ok]):
        rows = np.flatnonzero(ok & (sizes == k))
        a = np.stack([polys[i] for i in rows])                      # (m, k, 2)
        e = np.roll(a, -1, axis=1) - a
        ap = points[rows, None, :] - a
        t = np.clip((ap * e).sum(2) / (e * e).sum(2), 0.0, 1.0)
        d = np.sqrt(((ap - t[:, :, None] * e) ** 2).sum(2)).min(axis=1)
        inside = np.all(e[:, :, 0] * ap[:, :, 1] - e[:, :, 1] * ap[:, :, 0] >= 0, axis=1)   # hull vertices run counter-clockwise
        out[rows] = np.where(inside, d, -d)
    return out


def joint_load_rows(model, cid: str, frames: np.ndarray, t: np.ndarray, tau: np.ndarray, fj: np.ndarray,
                    firsts: list, V: np.ndarray, mass: float, unknown: dict) -> pd.DataFrame:
    """``joint_loads`` rows from RNEA's torques tau and the spatial forces fj of the joints ``firsts``.

    ``firsts`` are each joint's first DOF; a leg's (hip, knee, ankle) loads are NaN where
    ``unknown[side]``. The reaction force transmitted at the joint is given in the proximal segment's frame.

    Parameters
    ----------
    model : pinocchio.Model
        The body's model.
    cid : str
        The walk's id, the rows' ``walk_id``.
    frames : (n,) ndarray
        Frame numbers.
    t : (n,) ndarray
        Times of the frames, s.
    tau : (n, nv) ndarray
        RNEA's generalised forces; the joints' torques in N m.
    fj : (n, J, 6) ndarray
        Spatial forces (force N, moment N m) transmitted by the joints ``firsts``, in their frames.
    firsts : list of int
        The J joint ids of ``fj``'s second axis: each joint of the load definition's first DOF.
    V : (n, nv) ndarray
        Generalised velocities, rad/s at the joints (for the power).
    mass : float
        Body mass the per-kg torques are per, kg.
    unknown : dict
        side (``"left"``, ``"right"``) -> (n,) bool ndarray: that leg's ground reaction is unknown.

    Returns
    -------
    pandas.DataFrame
        One row per frame and DOF: ``walk_id``, ``frame``, ``time_s`` (s), ``joint``, ``dof``, ``torque_nm``
        (N m), ``torque_nm_per_kg`` (N m/kg), ``power_w`` (W), ``reaction_x_n``, ``reaction_y_n``,
        ``reaction_z_n`` (N, proximal segment's frame) and ``known``.
    """
    slot = {j: c for c, j in enumerate(firsts)}
    names, cols = [], []
    for j in human.load_definition().joints.values():
        side = {"_l": "left", "_r": "right"}.get(j.name[-2:])
        bad = unknown[side] if (side and j.name.split("_")[0] in LEG) else np.zeros(len(frames), bool)
        first = model.getJointId(j.dofs[0].name)
        # reaction force transmitted at the joint, in the proximal segment's frame
        lin = fj[:, slot[first], :3]
        Rp = np.array(model.jointPlacements[first].rotation)
        react = np.where(bad[:, None], np.nan, lin @ Rp.T)
        for d in j.dofs:
            if not model.existJointName(d.name):
                continue
            iv = model.idx_vs[model.getJointId(d.name)]
            torque = np.where(bad, np.nan, tau[:, iv])
            names.append((j.name, d.dof))
            cols.append((torque, torque * V[:, iv], react, ~bad))
    # the DOFs' blocks stacked once: a frame a DOF and one concat cost 1 ms a DOF
    n = len(frames)
    torques, powers, reactions, known = (np.concatenate(c) for c in zip(*cols))
    return pd.DataFrame({
        "walk_id": cid, "frame": np.tile(frames.astype(np.int32), len(names)), "time_s": np.tile(t, len(names)),
        "joint": np.repeat([a for a, _ in names], n), "dof": np.repeat([b for _, b in names], n),
        "torque_nm": torques, "torque_nm_per_kg": torques / mass, "power_w": powers,
        "reaction_x_n": reactions[:, 0], "reaction_y_n": reactions[:, 1], "reaction_z_n": reactions[:, 2],
        "known": known})


def load_share(model, Q, V, A, parts, F, carrier):
    """A carried load's gravito-inertial wrench, shared among the feet on loaded plates.

    The wrench is m (a - g) at each of the load's points (``model`` has its ``load_<k>`` frames;
    accelerations from the same V, A as the inverse dynamics), shared among the feet on loaded plates in
    proportion to their vertical force. The shares sum to the load's wrench exactly (in frames where a
    carried plate has vertical force; elsewhere they are zero).

    Parameters
    ----------
    model : pinocchio.Model
        The model with the load (``loads.with_load``): its ``load_<k>`` frames.
    Q : (n, nq) ndarray
        Configurations: base position (m) and quaternion (x, y, z, w), then joint angles (rad).
    V : (n, nv) ndarray
        Generalised velocities, m/s and rad/s.
    A : (n, nv) ndarray
        Generalised accelerations, m/s^2 and rad/s^2.
    parts : list of tuple
        The load's parts (``loads.points``): (joint id, point in that joint's frame (3,) m, mass kg).
    F : (n, P, 3) ndarray
        Each plate's force, lab axes, N.
    carrier : (n, P) ndarray
        The side each plate carries at each frame, ``""`` for none.

    Returns
    -------
    dF : (n, P, 3) ndarray
        Extra force on each plate's foot, lab axes, N.
    dM : (n, P, 3) ndarray
        Extra moment about the lab origin on each plate's foot, N m.
    """
    import pinocchio as pin
    data = model.createData()
    n = len(Q)
    dF, dM = np.zeros((n, 3)), np.zeros((n, 3))
    frames = [(model.getFrameId(f"load_{k}"), mass) for k, (_, _, mass) in enumerate(parts)]
    for i in range(n):
        pin.forwardKinematics(model, data, Q[i], V[i], A[i])
        for fid, mass in frames:
            p = pin.updateFramePlacement(model, data, fid).translation
            acc = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear
            f = mass * (acc - zmp.gravity(model))
            dF[i] += f
            dM[i] += np.cross(p, f)
    fz = np.where((carrier != "") & np.isfinite(F[:, :, 2]), np.nan_to_num(F[:, :, 2]), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = fz / fz.sum(axis=1, keepdims=True)
    share = np.nan_to_num(share)
    return share[:, :, None] * dF[:, None, :], share[:, :, None] * dM[:, None, :]


def analyse(model, cid: str, rate: float, angles, pose, plates_point, analog, geometry,  # noqa: PLR0915 - one capture's dynamics in the order of the method note
            opts: DynamicsOptions = DynamicsOptions(), subject_mass_kg: float | None = None,
            load=None, lengths: dict | None = None, events: pd.DataFrame | None = None,
            trunk_tracked: bool | None = None) -> dict:
    """Every dynamics table for one capture.

    With ``load`` (pipeline.body.loads.Load) the model carries it and each foot on a plate takes its share
    of the load's wrench (``lengths``: segment -> length, to place it); the tables' ``variant`` says which.
    ``trunk_tracked``: the torso had markers (``zmp_agreement`` says so: without them the model's ZMP is no
    measurement).

    The model's ZMP is that of the wrench the motion needs (Kagami-Kuffner eq. 1: the carried plates' plus
    what the base still lacked), the plates' that of their measured wrench; both on the plane where the
    feet stand on plates (their treads on stairs), else the floor. A foot is down when low and still, in
    stance by the gait stage's events, or carried by a loaded plate. The residual limits are
    RESIDUAL_FORCE_N and RESIDUAL_MOMENT_NM (OpenSim's guideline peaks, Hicks et al. 2015).

    Parameters
    ----------
    model : pinocchio.Model
        The subject's model (from its URDF).
    cid : str
        The capture's id: ``capture_id`` of ``residuals``, ``residual_summary`` and ``zmp_agreement``,
        ``walk_id`` of the other tables.
    rate : float
        Frame rate, Hz.
    angles : pandas.DataFrame
        The capture's ``joint_angles`` rows.
    pose : pandas.DataFrame
        The capture's ``pelvis_pose`` rows.
    plates_point : pandas.DataFrame
        The capture's ``force_plates_point`` rows.
    analog : pandas.DataFrame or None
        The capture's ``force_plates`` rows (the plates' analog samples, to time the contacts).
    geometry : pandas.DataFrame or None
        The capture's ``plates`` rows.
    opts : DynamicsOptions, optional
        The low-pass cutoff and the plates' force threshold.
    subject_mass_kg : float or None, optional
        Body mass for the per-kg torques, kg; default the model's total mass.
    load : pipeline.body.loads.Load or None, optional
        A carried load.
    lengths : dict or None, optional
        segment -> length, m: to place the load.
    events : pandas.DataFrame or None, optional
        The capture's ``gait_events`` rows: a foot in stance by them is down.
    trunk_tracked : bool or None, optional
        The torso had markers.

    Returns
    -------
    dict
        ``"zmp"``, ``"zmp_agreement"``, ``"joint_loads"``, ``"residuals"``, ``"residual_summary"`` and
        ``"stability"`` -> pandas.DataFrame, each with ``variant`` (``"as_measured"`` or the load's name) as
        its second column: the ZMP (``x_m``, ``y_m``, m) of the model and of the plates; their distance
        (``rms_m``, ``max_m``, m) in single and double support; ``joint_load_rows``' rows; the base
        residual in lab axes at the pelvis origin (``fx_n`` ... ``fz_n``, N; ``mx_nm`` ... ``mz_nm``, N m);
        its peaks and RMS with ``force_pass`` and ``moment_pass``; and each frame's phase, feet down and
        stability margins (``margin_model_m``, ``margin_plates_m``, m). ``"_arrays"`` -> dict of the arrays
        behind them (``frames``, ``Q``, ``V``, ``A``, ``tau``, ``F``, ``C``, ``T``, ``carrier``, ``partial``,
        ``z_model``, ``z_plates``).
    """
    frames, Q = gait_events.configurations_from_tables(model, angles, pose)
    dt = 1.0 / rate
    V, A = zmp.velocities(model, Q, dt)
    if opts.cutoff_hz > 0:
        # velocities low-passed at the markers' cutoff, accelerations from them: the IK's frame-to-
        # frame jitter would otherwise be amplified twice
        V = filters.lowpass(V, rate, opts.cutoff_hz)
        A = np.gradient(V, dt, axis=0)
    feet = gait_events.foot_points(model, Q)
    ids, F, C, T = plate_arrays(plates_point, frames, rate, opts.cutoff_hz)
    floor_z = float(np.nanmedian(C[:, :, 2])) if np.isfinite(C[:, :, 2]).any() else 0.0
    carrier = plate_carriers(plates_point, feet, frames, rate, ids, opts.fz_threshold_n, geometry, analog)
    M_extra = None
    variant = "as_measured"
    if load is not None:
        from pipeline.body import loads
        parts = loads.points(model, lengths, load)
        model = loads.with_load(model, parts)
        dF, dM = load_share(model, Q, V, A, parts, F, carrier)
        F = np.where(np.isfinite(F), F + dF, F)
        # the plates' wrench is C x F + T: the share's force now acts at C, so keep only the rest
        M_extra = dM - np.cross(np.nan_to_num(C), dF)
        variant = load.name
    loaded = np.isfinite(F[:, :, 2]) & (F[:, :, 2] > opts.fz_threshold_n)
    on_plate = {s: (carrier == s).any(axis=1) for s in sides.LETTER}
    # feet down: low and still, or in stance by the gait stage's events (strike to off); either
    # is enough, so that a foot on the ground off the plates is never taken for one in the air
    ground = ground_level(feet, rate)
    kin_down = contact_state(feet, rate, ground)
    for side, st in gait_events.stance(events, frames).items():
        kin_down[side] = kin_down[side] | st
    down = {s: kin_down[s] | on_plate[s] for s in sides.LETTER}     # a foot a loaded plate carries is down
    orphan = (loaded & (carrier == "")).any(axis=1)           # load no foot accounts for
    partial = partly_off(feet, ground, carrier, ids, geometry)
    unknown = {s: (kin_down[s] & ~on_plate[s]) | partial[s] | orphan for s in sides.LETTER}
    firsts = [model.getJointId(j.dofs[0].name) for j in human.load_definition().joints.values()]
    tau, fj, base = inverse_dynamics(model, Q, V, A, F, C, T, carrier, firsts, M_extra)
    t = (frames - 1) / rate
    mass = subject_mass_kg or human.total_mass(model)
    loads_df = joint_load_rows(model, cid, frames, t, tau, fj, firsts, V, mass, unknown)
    # residuals: the base wrench, in the lab frame at the pelvis origin
    R = base[:, :3, :3]
    f_res = np.einsum("nij,nj->ni", R, tau[:, :3])
    m_res = np.einsum("nij,nj->ni", R, tau[:, 3:6])
    any_bad = unknown["left"] | unknown["right"]
    f_res[any_bad], m_res[any_bad] = np.nan, np.nan
    res = pd.DataFrame({"capture_id": cid, "frame": frames.astype(np.int32), "time_s": t,
                        "fx_n": f_res[:, 0], "fy_n": f_res[:, 1], "fz_n": f_res[:, 2],
                        "mx_nm": m_res[:, 0], "my_nm": m_res[:, 1], "mz_nm": m_res[:, 2], "known": ~any_bad})
    fmag, mmag = np.linalg.norm(f_res, axis=1), np.linalg.norm(m_res, axis=1)
    ok = np.isfinite(fmag)
    summary = pd.DataFrame([{
        "capture_id": cid, "frames": int(len(frames)), "frames_known": int(ok.sum()),
        "peak_force_n": float(np.nanmax(fmag)) if ok.any() else None,
        "rms_force_n": float(np.sqrt(np.nanmean(fmag ** 2))) if ok.any() else None,
        "peak_moment_nm": float(np.nanmax(mmag)) if ok.any() else None,
        "rms_moment_nm": float(np.sqrt(np.nanmean(mmag ** 2))) if ok.any() else None,
        "force_pass": bool(ok.any() and np.nanmax(fmag) < RESIDUAL_FORCE_N),
        "moment_pass": bool(ok.any() and np.nanmax(mmag) < RESIDUAL_MOMENT_NM)}])
    # ZMP: model (the wrench the motion needs, Kagami-Kuffner eq. 1) and plates
    # the ZMP's plane: where the feet stand on plates (their treads on stairs), else the floor
    w_fz = np.where((carrier != "") & np.isfinite(F[:, :, 2]), np.nan_to_num(F[:, :, 2]), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        plane = (w_fz * np.nan_to_num(C[:, :, 2])).sum(axis=1) / w_fz.sum(axis=1)
    plane = np.where(np.isfinite(plane), plane, floor_z)
    extra = np.nan_to_num(M_extra).sum(axis=1) if M_extra is not None else 0.0
    Ft, Mt = zmp.plates_wrench(np.where(carrier[..., None] != "", F, np.nan), C, T)
    fz, mz = required_from_residual(tau, base, Ft, Mt + extra)
    z_model = zmp.zmp_of_wrench(fz, mz, plane)
    Ft, Mt = zmp.plates_wrench(F, C, T)
    Mt = Mt + extra
    z_plates = zmp.zmp_of_wrench(Ft, Mt, plane, fz_min=opts.fz_threshold_n)
    z_plates[~loaded.any(axis=1)] = np.nan
    z = pd.concat([pd.DataFrame({"walk_id": cid, "frame": frames.astype(np.int32), "time_s": t, "source": src,
                                 "x_m": xy[:, 0], "y_m": xy[:, 1]}) for src, xy in (("model", z_model),
                                                                                    ("plates", z_plates))],
                  ignore_index=True)
    n_down = down["left"].astype(int) + down["right"].astype(int)
    phase = np.where(n_down == 2, "double", np.where(n_down == 1, "single", "flight"))
    all_on = ~(unknown["left"] | unknown["right"])
    agree = []
    for ph in ("single", "double"):
        m = (phase == ph) & all_on & np.isfinite(z_plates).all(axis=1)
        d = np.linalg.norm(z_model[m] - z_plates[m], axis=1)
        agree.append({"capture_id": cid, "phase": ph, "frames": int(m.sum()), "trunk_tracked": trunk_tracked,
                      "rms_m": float(np.sqrt(np.mean(d ** 2))) if m.any() else None,
                      "max_m": float(d.max()) if m.any() else None})
    # stability margin
    polys = support_polygons(feet, down)
    marg_model, marg_plates = margins(polys, z_model), margins(polys, z_plates)
    stab = pd.DataFrame({"walk_id": cid, "frame": frames.astype(np.int32), "time_s": t, "phase": phase,
                         "left_down": down["left"], "right_down": down["right"],
                         "margin_model_m": marg_model, "margin_plates_m": marg_plates})
    tables = {"zmp": z, "zmp_agreement": pd.DataFrame(agree), "joint_loads": loads_df, "residuals": res,
              "residual_summary": summary, "stability": stab}
    for df in tables.values():
        df.insert(1, "variant", variant)
    return {**tables,
            "_arrays": {"frames": frames, "Q": Q, "V": V, "A": A, "tau": tau, "F": F, "C": C, "T": T,
                        "carrier": carrier, "partial": partial, "z_model": z_model, "z_plates": z_plates}}


PIG_MOMENTS = {   # ours (joint, dof) -> Plug-in Gait output, component, plane
    "hip": [("flexion", "HipMoment", 0, "sagittal"), ("adduction", "HipMoment", 1, "frontal"),
            ("internal_rotation", "HipMoment", 2, "transverse")],
    "knee": [("flexion", "KneeMoment", 0, "sagittal")],
    "ankle": [("dorsiflexion", "AnkleMoment", 0, "sagittal"), ("inversion", "AnkleMoment", 1, "frontal")],
}


def vendor_stance(outputs: pd.DataFrame | None, side: str, fraction: float = 0.02) -> np.ndarray | None:
    """Frames where the vendor's own kinetics had that foot on a plate.

    Its ground reaction on the side (Plug-in Gait's LGroundReactionForce / R..., per kg whatever its unit
    says), vertical and absolute, over ``fraction`` of its peak; None where the file has none.

    Parameters
    ----------
    outputs : pandas.DataFrame or None
        The capture's ``model_outputs`` rows: ``output``, ``frame``, ``z``.
    side : str
        Plug-in Gait's side prefix, ``"L"`` or ``"R"``.
    fraction : float, default 0.02
        Fraction of the peak (dimensionless) the ground reaction must exceed.

    Returns
    -------
    (m,) ndarray or None
        The frame numbers; None where the file has no (nonzero) ground reaction for the side.
    """
    if outputs is None or outputs.empty:
        return None
    g = outputs[outputs["output"] == f"{side}GroundReactionForce"]
    fz = g["z"].abs()
    if g.empty or not (fz > 0).any():
        return None
    return g.loc[fz > fraction * fz.max(), "frame"].to_numpy()


def moment_validation(cid: str, loads: pd.DataFrame, outputs: pd.DataFrame | None, body_mass_kg: float,
                      stability: pd.DataFrame | None = None, signs: dict | None = None) -> pd.DataFrame:
    """Our joint torques against Plug-in Gait's joint moments stored in the file, and against
    OpenSim's inverse dynamics read beside it, per joint and plane.

    Ours in N m/kg, Plug-in Gait's in N mm/kg (converted; the sign per ``MOMENT_SIGNS``), during that leg's
    stance: the frames where the vendor's kinetics had the foot on a plate (``vendor_stance``; a plate it
    left unassigned gives it swing-phase moments), else those where ours had the foot down
    (``stability``); all frames with neither. Only frames our loads know are compared. OpenSim's
    generalised forces (``opensim:<coordinate>_moment``, N m, divided by ``body_mass_kg``) are
    compared with ours times the coordinate's sign (``joint_angles.OPENSIM_REFERENCE``), during our
    stance (reference ``"opensim"``).

    Parameters
    ----------
    cid : str
        The capture's id.
    loads : pandas.DataFrame
        ``joint_loads`` rows: ``joint``, ``dof``, ``frame``, ``torque_nm_per_kg`` (N m/kg), ``known``.
    outputs : pandas.DataFrame or None
        The capture's ``model_outputs`` rows: ``output``, ``frame``, ``x``, ``y``, ``z``, ``unit``.
    body_mass_kg : float
        The subject's body mass, kg (OpenSim's moments are per subject, ours and Plug-in Gait's per kg).
    stability : pandas.DataFrame or None, optional
        ``analyse``'s ``stability`` rows: ``frame``, ``left_down``, ``right_down``.
    signs : dict or None, optional
        (joint, dof) -> sign (1.0 or -1.0) applied to our torques; default ``MOMENT_SIGNS``.

    Returns
    -------
    pandas.DataFrame
        ``validation`` rows (``joint_angles.comparison``'s, quantity ``"moment"``, units ``"N m/kg"``,
        phase ``"stance"`` or ``"all"``), one per joint, side and plane with at least 5 frames; empty
        without outputs.
    """
    from pipeline.core.joint_angles import OPENSIM_REFERENCE, comparison
    rows = []
    if outputs is None or outputs.empty:
        return pd.DataFrame(rows)
    signs = signs or MOMENT_SIGNS
    # grouped once: filtering the tables' string columns for each comparison costs more than it
    wanted = {S + name for S in "LR" for name in ["GroundReactionForce"] + [m[1] for ms in PIG_MOMENTS.values() for m in ms]}
    wanted |= {f"opensim:{c}_{s}_moment" for c, _, _ in OPENSIM_REFERENCE.values() for s in sides.LETTERS}
    by_output = dict(tuple(outputs[outputs["output"].isin(wanted)].groupby("output", sort=False)))
    by_dof = dict(tuple(loads[loads.known].groupby(["joint", "dof"], sort=False)))
    stances = {}
    ours_down = {s: _down_frames(stability, sides.NAME[s]) for s in sides.LETTERS}
    for s in sides.LETTERS:
        S = s.upper()
        stances[S] = vendor_stance(by_output.get(f"{S}GroundReactionForce"), S)
        if stances[S] is None:
            stances[S] = ours_down[s]
    for joint, maps in PIG_MOMENTS.items():
        for side, S in (("l", "L"), ("r", "R")):
            stance = stances[S]
            for dof, label, comp, plane in maps:
                ref = by_output.get(S + label)
                ours = by_dof.get((f"{joint}_{side}", dof))
                if ref is None or ours is None:
                    continue
                if stance is not None:
                    ours = ours[ours.frame.isin(stance)]
                if ref.empty or ours.empty:
                    continue
                # Plug-in Gait writes its moments normalised to body mass whatever POINT:MOMENT_UNITS
                # says ('Nmm' in these files): peaks of ~1300 N mm for a 47.5 kg ankle are N mm/kg
                unit = str(ref["unit"].iloc[0]).lower()
                scale = 1e-3 if "mm" in unit else 1.0
                r = pd.Series(ref["xyz"[comp]].to_numpy() * scale, index=ref["frame"].to_numpy())
                o = pd.Series(ours["torque_nm_per_kg"].to_numpy() * signs.get((joint, dof), 1.0),
                              index=ours["frame"].to_numpy())
                row = comparison(cid, "moment", f"{joint}_{side}", dof, plane, S + label, o, r, "N m/kg", 5,
                                 "all" if stance is None else "stance")
                if row:
                    rows.append(row)
    # OpenSim's inverse dynamics beside the capture (ingest: "opensim:<coordinate>_moment", N m):
    # the generalised force on its coordinate, ours on our DOF times the coordinate's sign
    for (joint, dof), (coordinate, sign, plane) in OPENSIM_REFERENCE.items():
        for side in sides.LETTERS:
            name = f"{coordinate}_{side}_moment"
            ref, mine = by_output.get(f"opensim:{name}"), by_dof.get((f"{joint}_{side}", dof))
            if ref is None or mine is None:
                continue
            stance = ours_down[side]
            if stance is not None:
                mine = mine[mine.frame.isin(stance)]
            r = pd.Series(ref["x"].to_numpy() / body_mass_kg, index=ref["frame"].to_numpy())
            o = pd.Series(mine["torque_nm_per_kg"].to_numpy() * sign, index=mine["frame"].to_numpy())
            row = comparison(cid, "moment", f"{joint}_{side}", dof, plane, name, o, r, "N m/kg", 5,
                             "all" if stance is None else "stance", reference="opensim")
            if row:
                rows.append(row)
    return pd.DataFrame(rows)


def _down_frames(stability: pd.DataFrame | None, side: str) -> np.ndarray | None:
    """The frames ``analyse``'s ``stability`` rows have the ``side`` foot down; None without rows."""
    if stability is None or stability.empty:
        return None
    return stability.loc[stability[f"{side}_down"].astype(bool), "frame"].to_numpy()


# Plug-in Gait's joint moments are the negative of our joint torques about the same axes (the
# moment the distal segment exerts on the proximal one): measured on every Plug-in Gait fixture,
# correlation -0.75 to -1.0 for all twelve DOFs with the sign left as it is.
MOMENT_SIGNS = {("hip", "flexion"): -1.0, ("hip", "adduction"): -1.0, ("hip", "internal_rotation"): -1.0,
                ("knee", "flexion"): -1.0, ("ankle", "dorsiflexion"): -1.0, ("ankle", "inversion"): -1.0}
