"""Stage ``gait``: events, cycles, spatiotemporal parameters and time-normalised curves.

Reads ``events``, ``force_plates_point``, ``pelvis_pose`` and ``joint_angles`` (and the
subject's URDF for the heel and toe); writes ``gait_events``, ``gait_cycles`` and
``cycle_curves``. Events come, in this order of trust, from the file's EVENT group, from the
force plates (vertical force crossing a threshold; the foot is the one nearest the centre of
pressure; one foot per plate contact; a floor plate's onset is a strike only with the heel near
it, its offset a foot off only with the toe over it)
and from the kinematics (Zeni, Richards & Higginson 2008,
Gait Posture 27:710-714: foot strike at the heel's most anterior position relative to the
pelvis, foot off at the toe's most posterior); a lower-trust event within ``MERGE_S`` of a
higher-trust one of the same side and kind is the same event and is dropped.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.body import sides

MERGE_S = 0.15


HEEL_MARGIN_M = 0.05   # the heel marker at a strike lies up to this far behind the heel's first contact


FILE_LABELS = {"foot strike": "foot_strike", "foot off": "foot_off"}


@dataclass(frozen=True)
class GaitOptions:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """Gait stage options.

    Parameters
    ----------
    fz_threshold_n : float, default 20.0
        Vertical force a foot on a plate must exceed for a contact, N.
    min_contact_s : float, default 0.1
        Shortest contact, s: a run above the threshold that lasts less is no contact.
    """
    fz_threshold_n: float = 20.0
    min_contact_s: float = 0.1


def configurations_from_tables(model, angles: pd.DataFrame, pose: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Rebuild one capture's model configurations from its pelvis pose and joint angles.

    The rows are the ``pelvis_pose`` and ``joint_angles`` rows of one capture, or ``robot_trajectories``
    rows: their ``joint`` is the model's joint name, without a ``dof``. The base (free flyer) takes the
    pose's position and quaternion; each angle goes to the model's joint ``<joint>_<dof>`` (or ``<joint>``)
    where the model has one. ``pelvis`` rows of the angles are skipped; coordinates without rows keep the
    model's neutral value, and a joint's frames without an angle are NaN.

    Parameters
    ----------
    model : pinocchio.Model
        The subject's model (from its URDF), a free flyer first.
    angles : pandas.DataFrame
        ``joint_angles`` rows (``frame``, ``joint``, ``dof``, ``angle_rad``) or ``robot_trajectories`` rows
        (``frame``, ``joint``, ``angle_rad``); angles in rad.
    pose : pandas.DataFrame
        ``pelvis_pose`` rows: ``frame``, lab position ``x_m``, ``y_m``, ``z_m`` (m) and unit quaternion
        ``qx``, ``qy``, ``qz``, ``qw``.

    Returns
    -------
    frames : (n,) ndarray
        The pose's frame numbers, sorted.
    Q : (n, nq) ndarray
        The configuration at each frame: base position (m) and quaternion (x, y, z, w), then the joint
        angles (rad).
    """
    import pinocchio as pin
    order = np.argsort(pose["frame"].to_numpy(), kind="stable")
    frames = pose["frame"].to_numpy()[order]
    Q = np.tile(pin.neutral(model), (len(frames), 1))
    Q[:, :7] = np.column_stack([pose[c].to_numpy(float) for c in ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")])[order]
    # the rows scattered into a (frame, coordinate) array by their codes: a pandas pivot costs 3x more
    joint_code, joints = pd.factorize(angles["joint"])
    dof_code, dofs = pd.factorize(angles["dof"]) if "dof" in angles else (np.zeros(len(angles), np.intp), [None])
    # a row without a name is no coordinate's; the pelvis is the pose's
    named = (joint_code >= 0) & (dof_code >= 0) & (angles["joint"].to_numpy() != "pelvis")
    codes, column = np.unique((joint_code * len(dofs) + dof_code)[named], return_inverse=True)
    f = angles["frame"].to_numpy()[named]
    # each (frame, coordinate) pair as one integer: a row-wise np.unique costs 20x more
    pair = np.unique(f, return_inverse=True, equal_nan=False)[1].astype(np.int64) * len(codes) + column
    if len(np.unique(pair)) < len(f):
        raise ValueError("joint angles: a frame has two rows of one coordinate")
    # on the pose's distinct frames, then spread to each of its rows (a frame twice: both rows)
    distinct = np.unique(frames)
    pos = np.minimum(np.searchsorted(distinct, f), max(len(distinct) - 1, 0))
    found = distinct[pos] == f if len(distinct) else np.zeros(len(f), bool)
    wide = np.full((len(distinct), len(codes)), np.nan)
    wide[pos[found], column[found]] = angles["angle_rad"].to_numpy(float)[named][found]
    wide = wide[np.searchsorted(distinct, frames)]
    for k, c in enumerate(codes):
        joint, dof = joints[c // len(dofs)], dofs[c % len(dofs)]
        name = joint if dof is None else f"{joint}_{dof}"
        if model.existJointName(name):
            Q[:, model.joints[model.getJointId(name)].idx_q] = wide[:, k]
    return frames, Q


def foot_points(model, Q: np.ndarray) -> dict:
    """Lab positions of the model's sole points at each configuration.

    The points are the model's frames ``foot_<l|r>_heel`` and ``foot_<l|r>_toe``, by forward kinematics.

    Parameters
    ----------
    model : pinocchio.Model
        The subject's model, with frames ``foot_l_heel``, ``foot_l_toe``, ``foot_r_heel`` and ``foot_r_toe``.
    Q : (n, nq) ndarray
        Configurations, as ``configurations_from_tables`` returns them.

    Returns
    -------
    dict
        side (``"left"``, ``"right"``) -> {``"heel"``: (n, 3) ndarray, ``"toe"``: (n, 3) ndarray}: lab
        positions of the model's sole points, m.
    """
    import pinocchio as pin
    data = model.createData()
    ids = {(s, p): model.getFrameId(f"foot_{sides.LETTER[s]}_{p}") for s in sides.LETTER for p in ("heel", "toe")}
    out = {s: {p: np.zeros((len(Q), 3)) for p in ("heel", "toe")} for s in sides.LETTER}
    for i, q in enumerate(Q):
        # the four sole frames only: a digital human carries a frame per marker too
        pin.forwardKinematics(model, data, q)
        for (s, p), f in ids.items():
            out[s][p][i] = pin.updateFramePlacement(model, data, f).translation
    return out


def progression(pelvis_xy: np.ndarray) -> np.ndarray:
    """Unit horizontal direction of walking (lab), from the pelvis' net displacement.

    The direction from the first position to the last (NaN taken as 0); the lab's +x where the net
    displacement is under 1e-6 m.

    Parameters
    ----------
    pelvis_xy : (n, 2) ndarray
        Horizontal lab position (x, y) of the pelvis at each frame, m.

    Returns
    -------
    (3,) ndarray
        Unit vector (dimensionless) along the walk, its z component zero.
    """
    d = np.nan_to_num(pelvis_xy[-1] - pelvis_xy[0])
    n = np.linalg.norm(d)
    return np.array([1.0, 0.0, 0.0]) if n < 1e-6 else np.array([d[0] / n, d[1] / n, 0.0])


def over_plates(xy: np.ndarray, geometry: pd.DataFrame | None, margin_m: float = 0.05) -> dict:
    """Where a point lies over each plate's surface.

    The surface is the plate's corners' bounding box in the lab, grown by ``margin_m``. Plates with a
    non-finite corner are left out; without ``geometry`` there are none.

    Parameters
    ----------
    xy : (n, 2) ndarray
        The point's horizontal lab position (x, y) at each frame, m.
    geometry : pandas.DataFrame or None
        The capture's ``plates`` rows: ``plate`` and the corners' lab coordinates ``corner1_x_m``,
        ``corner1_y_m``, ..., ``corner4_y_m`` (m).
    margin_m : float, default 0.05
        How far beyond the corners' bounding box the point still counts as over the plate, m.

    Returns
    -------
    dict
        plate number (int) -> (n,) bool ndarray: the point lies over the plate's surface.
    """
    if geometry is None:
        return {}
    # (plates, x/y, corners): a row-by-row walk over the frame costs more than the test itself
    corners = np.stack([geometry[f"corner{k}_{a}_m"].to_numpy(float) for a in "xy" for k in range(1, 5)],
                       axis=1).reshape(-1, 2, 4)
    low, high = corners.min(axis=2) - margin_m, corners.max(axis=2) + margin_m
    return {int(p): ((xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1]))
            for p, lo, hi, ok in zip(geometry["plate"].to_numpy(), low, high, np.isfinite(corners).all(axis=(1, 2)))
            if ok}


def contacts(fz: np.ndarray, t: np.ndarray, threshold_n: float, min_s: float) -> list[tuple[float | None, float | None]]:
    """Onset and offset times of each run of the vertical force above the threshold lasting ``min_s``.

    The onset is the run's first sample, the offset the first sample after it; the run's length is from
    its first to its last sample. None where the run touches the start or the end of the record (no event
    seen there). NaN force counts as unloaded.

    Parameters
    ----------
    fz : (n,) ndarray
        Vertical force, N.
    t : (n,) ndarray
        Sample times, s.
    threshold_n : float
        Force the run must exceed, N.
    min_s : float
        Shortest run kept, s.

    Returns
    -------
    list of tuple
        (onset time, offset time) of each run, each a float (s) or None.
    """
    loaded = (np.nan_to_num(fz) > threshold_n).astype(np.int8)
    edges = np.diff(np.concatenate([[0], loaded, [0]]))
    out = []
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        if t[b - 1] - t[a] < min_s:
            continue
        out.append((t[a] if a > 0 else None, t[b] if b < len(t) else None))
    return out


def floor_plates(geometry: pd.DataFrame | None, tol_m: float = 0.02) -> set:
    """The plates in the floor, not a step's.

    Those whose surface is level with the lowest one's (their centres' heights within ``tol_m``). Empty
    without ``geometry`` or its ``centre_z_m``.

    Parameters
    ----------
    geometry : pandas.DataFrame or None
        The capture's ``plates`` rows: ``plate`` and ``centre_z_m``, the height of the surface's centre (m).
    tol_m : float, default 0.02
        Height above the lowest plate's within which a plate is level with it, m.

    Returns
    -------
    set of int
        The floor plates' numbers.
    """
    if geometry is None or geometry.empty or "centre_z_m" not in geometry:
        return set()
    z = geometry.set_index("plate")["centre_z_m"]
    return {int(p) for p, h in z.items() if np.isfinite(h) and h - z.min() < tol_m}


def plate_contacts(plates: pd.DataFrame, feet: dict, frames: np.ndarray, rate: float, opts: GaitOptions,
                   geometry: pd.DataFrame | None = None, analog: pd.DataFrame | None = None) -> list:
    """Each plate contact, with the foot that makes it.

    A contact is a run of the plate's vertical force above ``opts.fz_threshold_n`` lasting
    ``opts.min_contact_s`` (``contacts``). It is timed on the analog samples when given (else the frames),
    at the nearest frame (frame 1 at 0 s). The foot is the one over the plate during the contact (its
    heel-toe midpoint over the plate at more than 80 % of the contact's frames) if only one is; else the
    one whose heel-toe midpoint is nearest the centre of pressure (median distance). On a floor plate
    (``floor_plates``) the onset is seen only with the heel point within ``HEEL_MARGIN_M`` of the plate at
    the contact's first frame, the offset only with the toe point over it at its last; off a raised plate
    (a step) there is no floor. Contacts without a frame of finite centre of pressure are dropped. A plate
    whose ``plates`` row names the foot its file applies it to (``applied_to``: OpenSim's ExternalLoads) is
    that foot's in every contact.

    Parameters
    ----------
    plates : pandas.DataFrame
        The capture's ``force_plates_point`` rows: ``plate``, ``frame``, ``time_s`` (s), ``fz_n`` (N),
        ``cop_x_m``, ``cop_y_m`` (m).
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the sole points at ``frames``, m.
    frames : (n,) ndarray
        Frame numbers of the rows of ``feet``.
    rate : float
        Frame rate, Hz.
    opts : GaitOptions
        The force threshold and the shortest contact.
    geometry : pandas.DataFrame or None, optional
        The capture's ``plates`` rows (corners and ``centre_z_m``, m; ``applied_to``, the foot a
        plate's own file gives it); without them the foot is the one nearest the centre of pressure
        and no plate is a floor plate.
    analog : pandas.DataFrame or None, optional
        The capture's ``force_plates`` rows (``plate``, ``sample``, ``time_s`` (s), ``fz_n`` (N)), at the
        analog rate.

    Returns
    -------
    list of tuple
        (plate, side, first frame, end frame (exclusive), onset seen, offset seen) of each contact: int,
        str (``"left"`` or ``"right"``), int, int, bool, bool.
    """
    out = []
    if plates is None or plates.empty:
        return out
    over = {s: over_plates(0.5 * (feet[s]["heel"] + feet[s]["toe"])[:, :2], geometry) for s in sides.LETTER}
    # a floor plate times a foot's landing and leaving only where the foot lands and leaves on
    # it: the heel marker (behind and above the heel's first contact) within HEEL_MARGIN_M of it
    # at the onset, the toe marker (behind the toes' last contact) over it at the offset. A foot
    # that lands beside the plate and rolls on, or rolls off its edge, is on the floor meanwhile
    # (those events come from the kinematics); off a raised plate (a step) there is no floor.
    heel_over = {s: over_plates(feet[s]["heel"][:, :2], geometry, margin_m=HEEL_MARGIN_M) for s in sides.LETTER}
    toe_over = {s: over_plates(feet[s]["toe"][:, :2], geometry, margin_m=0.0) for s in sides.LETTER}
    level = floor_plates(geometry)
    # a force its own file applies to a foot (OpenSim's ExternalLoads) is that foot's throughout
    assigned = ({} if geometry is None or "applied_to" not in geometry.columns else
                {int(p): s for p, s in zip(geometry["plate"], geometry["applied_to"]) if s in sides.LETTER})
    index = {f: i for i, f in enumerate(frames)}
    # as arrays once: selecting each plate's rows in pandas costs more than finding its contacts
    at_plate, at_frame = plates["plate"].to_numpy(), plates["frame"].to_numpy()
    point = {c: plates[c].to_numpy(float) for c in ("fz_n", "time_s", "cop_x_m", "cop_y_m")}
    sampled = analog is not None and not analog.empty
    if sampled:
        an_plate, an_sample = analog["plate"].to_numpy(), analog["sample"].to_numpy()
        an = {c: analog[c].to_numpy(float) for c in ("fz_n", "time_s")}
    for plate in np.unique(at_plate):
        mine = np.flatnonzero(at_plate == plate)
        mine = mine[np.argsort(at_frame[mine], kind="stable")]
        src = {c: point[c][mine] for c in ("fz_n", "time_s")}
        if sampled and (an_rows := np.flatnonzero(an_plate == plate)).size:
            an_rows = an_rows[np.argsort(an_sample[an_rows], kind="stable")]
            src = {c: an[c][an_rows] for c in ("fz_n", "time_s")}
        fr = at_frame[mine]
        cop = np.column_stack([point["cop_x_m"][mine], point["cop_y_m"][mine]])
        for t_on, t_off in contacts(src["fz_n"], src["time_s"], opts.fz_threshold_n, opts.min_contact_s):
            f_on = int(np.round(t_on * rate)) + 1 if t_on is not None else int(fr[0])
            f_off = int(np.round(t_off * rate)) + 1 if t_off is not None else int(fr[-1]) + 1
            k = np.flatnonzero((fr >= f_on) & (fr < f_off))
            rows = [index.get(f) for f in fr[k]]
            ok = [i for i, r in enumerate(rows) if r is not None and np.isfinite(cop[k[i]]).all()]
            if not ok:
                continue
            at = [rows[i] for i in ok]
            on = [] if int(plate) in assigned else [s for s in sides.LETTER if int(plate) in over[s]
                                                    and over[s][int(plate)][at].mean() > 0.8]
            if int(plate) in assigned:
                side = assigned[int(plate)]
            elif len(on) == 1:
                side = on[0]
            else:
                dist = {s: float(np.nanmedian(np.linalg.norm(0.5 * (feet[s]["heel"] + feet[s]["toe"])[at, :2]
                                                             - cop[k[ok]], axis=1))) for s in sides.LETTER}
                side = min(dist, key=dist.get)
            heel, toe = (m[side].get(int(plate)) if int(plate) in level else None for m in (heel_over, toe_over))
            seen_on = t_on is not None and (heel is None or bool(heel[at[0]]))
            seen_off = t_off is not None and (toe is None or bool(toe[at[-1]]))
            out.append((int(plate), side, f_on, f_off, seen_on, seen_off))
    return out


def plate_events(plates: pd.DataFrame, feet: dict, frames: np.ndarray, rate: float, opts: GaitOptions,
                 geometry: pd.DataFrame | None = None, analog: pd.DataFrame | None = None) -> list:
    """Foot strike at each plate contact's onset, foot off at its end (where seen).

    The contacts and whether their onsets and offsets are seen are ``plate_contacts``'.

    Parameters
    ----------
    plates : pandas.DataFrame
        The capture's ``force_plates_point`` rows: ``plate``, ``frame``, ``time_s`` (s), ``fz_n`` (N),
        ``cop_x_m``, ``cop_y_m`` (m).
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the sole points at ``frames``, m.
    frames : (n,) ndarray
        Frame numbers of the rows of ``feet``.
    rate : float
        Frame rate, Hz.
    opts : GaitOptions
        The force threshold and the shortest contact.
    geometry : pandas.DataFrame or None, optional
        The capture's ``plates`` rows (corners and ``centre_z_m``, m).
    analog : pandas.DataFrame or None, optional
        The capture's ``force_plates`` rows (``plate``, ``sample``, ``time_s`` (s), ``fz_n`` (N)).

    Returns
    -------
    list of tuple
        (side, ``"foot_strike"`` or ``"foot_off"``, frame, ``"force_plate"``, plate) of each event; a foot
        off's frame is the contact's end frame (the first after it).
    """
    out = []
    for plate, side, f_on, f_off, seen_on, seen_off in plate_contacts(plates, feet, frames, rate, opts, geometry,
                                                                      analog):
        if seen_on:
            out.append((side, "foot_strike", f_on, "force_plate", plate))
        if seen_off:
            out.append((side, "foot_off", f_off, "force_plate", plate))
    return out


def kinematic_events(feet: dict, pelvis: np.ndarray, frames: np.ndarray, rate: float,
                     geometry: pd.DataFrame | None = None) -> list:
    """Foot strikes and foot offs from the kinematics (Zeni et al. 2008 [1]_).

    Foot strike at the maxima of heel minus pelvis, foot off at the minima of toe minus pelvis, along the
    direction of progression (``progression``): peaks at least 0.4 s apart with a prominence of 0.05 m,
    not at the record's first or last frame. Each is flagged where a plate times it instead (a strike with
    the heel near a plate, within ``HEEL_MARGIN_M``; a foot off with the toe over one: ``plate_contacts``'
    rule). Shifted to the plates' timing by ``calibrated`` (Zeni's foot strike runs early of the force
    onset, here by 2-8 frames at 100 Hz).

    Parameters
    ----------
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the heel and toe points, m.
    pelvis : (n, 3) ndarray
        Lab position of the pelvis, m.
    frames : (n,) ndarray
        Frame numbers of the rows of ``feet`` and ``pelvis``.
    rate : float
        Frame rate, Hz.
    geometry : pandas.DataFrame or None, optional
        The capture's ``plates`` rows (corners, m); without them no event is flagged.

    Returns
    -------
    list of tuple
        (side, ``"foot_strike"`` or ``"foot_off"``, frame, ``"kinematics"``, flagged) of each event;
        flagged (bool): a plate times the event instead.

    References
    ----------
    .. [1] Zeni, J. A., Richards, J. G. and Higginson, J. S. (2008), Gait & Posture 27:710-714.
    """
    from scipy.signal import find_peaks
    d = progression(pelvis[:, :2])
    out = []
    for s in sides.LETTER:
        heel = (feet[s]["heel"] - pelvis) @ d
        toe = (feet[s]["toe"] - pelvis) @ d
        for sig, kind in ((heel, "foot_strike"), (-toe, "foot_off")):
            if not np.isfinite(sig).any():
                continue
            peaks, _ = find_peaks(np.nan_to_num(sig, nan=-np.inf), distance=max(1, int(0.4 * rate)),
                                  prominence=0.05)
            strike = kind == "foot_strike"
            plated = over_plates(feet[s]["heel" if strike else "toe"][:, :2], geometry, HEEL_MARGIN_M if strike else 0.0)
            on_plate = np.any(list(plated.values()), axis=0) if plated else np.zeros(len(sig), bool)
            out += [(s, kind, int(frames[p]), "kinematics", bool(on_plate[p])) for p in peaks
                    if 0 < p < len(sig) - 1]
    return out


def calibrated(kin: list, plate: list, rate: float) -> list:
    """Kinematic events shifted to the plates' timing; those a plate times dropped.

    Each kinematic event is shifted by the median lag (rounded to whole frames) to the plate events of the
    same steps (same side and kind, within ``MERGE_S``), taken per side and kind where that side has any,
    else per kind; without any, no shift. The events ``kinematic_events`` flags (a plate times them) are
    then dropped.

    Parameters
    ----------
    kin : list of tuple
        ``kinematic_events``' events: (side, kind, frame, source, flagged).
    plate : list of tuple
        ``plate_events``' events: (side, kind, frame, source, plate).
    rate : float
        Frame rate, Hz.

    Returns
    -------
    list of tuple
        The kept kinematic events, shifted: (side, kind, frame, ``"kinematics"``, None).
    """
    def lags(kind, side=None):
        """Lags (frames) from the kinematic events of a kind (and side) to the plate events of the same steps.

        Parameters
        ----------
        kind : str
            ``"foot_strike"`` or ``"foot_off"``.
        side : str or None, optional
            ``"left"`` or ``"right"``; None for both.

        Returns
        -------
        list of int
            Plate frame minus kinematic frame for each pair of the same side and kind within ``MERGE_S``.
        """
        return [p[2] - k[2] for k in kin if k[1] == kind and (side is None or k[0] == side) for p in plate
                if p[1] == kind and p[0] == k[0] and abs(p[2] - k[2]) / rate < MERGE_S]
    out = []
    for kind in ("foot_strike", "foot_off"):
        for side in sides.LETTER:
            lag = lags(kind, side) or lags(kind)
            shift = int(np.round(np.median(lag))) if lag else 0
            out += [(k[0], k[1], k[2] + shift, k[3], None) for k in kin if k[1] == kind and k[0] == side and not k[4]]
    return out


def stance(events: pd.DataFrame | None, frames: np.ndarray) -> dict:
    """Where each foot is on the ground, from the gait events.

    The foot is on the ground from foot strike to the next foot off; before a side's first event, the
    opposite of what that event starts (a foot that comes off was down before). Sides without events are
    absent.

    Parameters
    ----------
    events : pandas.DataFrame or None
        ``gait_events`` rows: ``side``, ``event`` (``"foot_strike"`` or ``"foot_off"``), ``frame``.
    frames : (n,) ndarray
        The frame numbers to judge.

    Returns
    -------
    dict
        side -> (n,) bool ndarray: the foot is on the ground.
    """
    out = {}
    if events is None or events.empty:
        return out
    for side in sides.LETTER:
        ev = events[events.side == side].sort_values("frame")
        if ev.empty:
            continue
        down = np.zeros(len(frames), bool)
        state = ev.iloc[0]["event"] == "foot_off"          # a foot that comes off was down before
        last = frames[0]
        for e in ev.itertuples():
            down[(frames >= last) & (frames < e.frame)] = state
            state, last = e.event == "foot_strike", e.frame
        down[frames >= last] = state
        out[side] = down
    return out


def merge_events(sources: list[list], rate: float) -> pd.DataFrame:
    """Merge event lists, most trusted first.

    A later source's event within ``MERGE_S`` of an earlier one's (same side and kind) is the same event
    and is dropped.

    Parameters
    ----------
    sources : list of list of tuple
        The event lists, most trusted first; each event (side, event, frame, source, plate).
    rate : float
        Frame rate, Hz.

    Returns
    -------
    pandas.DataFrame
        The kept events, columns ``side``, ``event``, ``frame``, ``source``, ``plate``, sorted by frame and
        side.
    """
    kept: list = []
    for events in sources:
        for ev in events:
            if not any(k[0] == ev[0] and k[1] == ev[1] and abs(k[2] - ev[2]) / rate < MERGE_S for k in kept):
                kept.append(ev)
    df = pd.DataFrame(kept, columns=["side", "event", "frame", "source", "plate"])
    return df.sort_values(["frame", "side"]).reset_index(drop=True)


def cycles(events: pd.DataFrame, feet: dict, frames: np.ndarray, rate: float, pelvis: np.ndarray) -> pd.DataFrame:
    """Gait cycles and their spatiotemporal parameters: one row per ipsilateral foot strike to foot strike.

    Strikes at frames outside ``frames`` give no cycle. Lengths are between heel points along the direction
    of progression (``progression``), the step width across it; the double support is the initial one (to
    the other foot's foot off) plus the terminal one (from the other foot's strike to this foot's foot off).

    Parameters
    ----------
    events : pandas.DataFrame
        Merged events (``side``, ``event``, ``frame``), as ``merge_events`` returns them.
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the sole points, m.
    frames : (n,) ndarray
        Frame numbers of the rows of ``feet`` and ``pelvis``.
    rate : float
        Frame rate, Hz.
    pelvis : (n, 3) ndarray
        Lab position of the pelvis, m (for the direction of progression).

    Returns
    -------
    pandas.DataFrame
        One row per cycle: ``side``; ``cycle`` (numbered from 1 over the side's successive strikes);
        ``start_frame``, ``end_frame``; ``start_s``, ``end_s`` (s, frame 1 at 0 s); ``stride_time_s`` (s);
        ``stride_length_m`` (m, heel to heel); ``step_length_m`` (m, from the other foot's heel to this one's
        at the closing strike); ``step_width_m`` (m, the same across the progression);
        ``cadence_steps_min`` (steps/min); ``speed_m_s`` (m/s); ``stance_pct``, ``swing_pct`` and
        ``double_support_pct`` (% of the cycle; NaN without the events they need).
    """
    d = progression(pelvis[:, :2])
    lateral = np.array([-d[1], d[0], 0.0])
    index = {f: i for i, f in enumerate(frames)}
    rows = []
    for side in sides.LETTER:
        other = "right" if side == "left" else "left"
        fs = events[(events.side == side) & (events.event == "foot_strike")]["frame"].to_numpy()
        fo = events[(events.side == side) & (events.event == "foot_off")]["frame"].to_numpy()
        ofs = events[(events.side == other) & (events.event == "foot_strike")]["frame"].to_numpy()
        ofo = events[(events.side == other) & (events.event == "foot_off")]["frame"].to_numpy()
        for k, (a, b) in enumerate(zip(fs[:-1], fs[1:])):
            if a not in index or b not in index:
                continue
            T = (b - a) / rate
            heel_a, heel_b = feet[side]["heel"][index[a]], feet[side]["heel"][index[b]]
            off = fo[(fo > a) & (fo < b)]
            c_off = ofo[(ofo > a) & (ofo < b)]
            c_fs = ofs[(ofs > a) & (ofs < b)]
            stance = (off[0] - a) / rate / T * 100 if len(off) else np.nan
            ds = np.nan
            if len(off) and len(c_off) and len(c_fs):
                ds = ((c_off[0] - a) + (off[0] - c_fs[0])) / rate / T * 100
            other_heel = feet[other]["heel"][index[b]]
            rows.append({"side": side, "cycle": k + 1, "start_frame": int(a), "end_frame": int(b),
                         "start_s": (a - 1) / rate, "end_s": (b - 1) / rate, "stride_time_s": T,
                         "stride_length_m": float(abs((heel_b - heel_a) @ d)),
                         "step_length_m": float((heel_b - other_heel) @ d),
                         "step_width_m": float(abs((heel_b - other_heel) @ lateral)),
                         "cadence_steps_min": 120.0 / T, "speed_m_s": float(abs((heel_b - heel_a) @ d)) / T,
                         "stance_pct": stance, "swing_pct": 100 - stance if np.isfinite(stance) else np.nan,
                         "double_support_pct": ds})
    return pd.DataFrame(rows)


def curves(angles: pd.DataFrame, cyc: pd.DataFrame, rate: float) -> pd.DataFrame:
    """Every joint angle over each cycle at 0, 1, ..., 100 % (linear interpolation in time).

    A cycle with any invalid frame for a DOF (or fewer than 3 frames of it) leaves that DOF out.

    Parameters
    ----------
    angles : pandas.DataFrame
        ``joint_angles`` rows: ``joint``, ``dof``, ``frame``, ``angle_rad`` (rad), ``valid``.
    cyc : pandas.DataFrame
        ``cycles``' rows: ``side``, ``cycle``, ``start_frame``, ``end_frame``.
    rate : float
        Frame rate, Hz (not used: the interpolation runs on frame numbers).

    Returns
    -------
    pandas.DataFrame
        Columns ``side``, ``cycle``, ``joint``, ``dof``, ``pct`` (% of the cycle), ``angle_rad`` (rad); empty
        where no cycle has a DOF.
    """
    pct = np.arange(101)
    keys, values = [], []
    cycles_ = list(cyc.itertuples())
    for (joint, dof), g in angles.groupby(["joint", "dof"], sort=False):
        g = g.sort_values("frame")
        f, a, v = g["frame"].to_numpy(), g["angle_rad"].to_numpy(), g["valid"].to_numpy()
        for c in cycles_:
            m = (f >= c.start_frame) & (f <= c.end_frame)
            if m.sum() < 3 or not v[m].all():
                continue
            x = c.start_frame + pct / 100 * (c.end_frame - c.start_frame)
            keys.append((c.side, c.cycle, joint, dof))
            values.append(np.interp(x, f[m], a[m]))
    if not keys:
        return pd.DataFrame()
    # one frame for every curve: a frame per curve costs more than the interpolation
    column = lambda k: np.repeat(np.array([key[k] for key in keys], dtype=object), len(pct))  # noqa: E731
    return pd.DataFrame({"side": column(0), "cycle": np.repeat([key[1] for key in keys], len(pct)),
                         "joint": column(2), "dof": column(3), "pct": np.tile(pct.astype(np.int32), len(keys)),
                         "angle_rad": np.concatenate(values)})


def file_events(events: pd.DataFrame | None) -> list:
    """The foot strikes and foot offs an ``events`` table (the file's C3D events) holds.

    Event labels are matched case-insensitively (``FILE_LABELS``); other events, and sides other than left
    and right, are skipped.

    Parameters
    ----------
    events : pandas.DataFrame or None
        The capture's ``events`` rows: ``side``, ``event``, ``frame``.

    Returns
    -------
    list of tuple
        (side, event, frame, ``"c3d_event"``, None) of each foot strike and foot off.
    """
    if events is None or events.empty:
        return []
    out = []
    for r in events.itertuples():
        kind = FILE_LABELS.get(str(r.event).strip().lower())
        if kind and r.side in sides.LETTER:
            out.append((r.side, kind, int(r.frame), "c3d_event", None))
    return out


def marker_feet(markers: pd.DataFrame | None, ms, frames: np.ndarray, rate: float, feet: dict,
                aliases: dict | None = None) -> dict:
    """The heel and toe points for the kinematic events: the marker set's markers where the capture has them.

    Each point is the mean of the marker set's heel (or toe) markers on that side, low-pass filtered at
    6 Hz (``filters.lowpass``' default cutoff) and taken at ``frames``, where the capture has all of them;
    else the model's sole points (Zeni et al. [1]_ used the markers). Without markers or a marker set,
    ``feet`` as it is.

    Parameters
    ----------
    markers : pandas.DataFrame or None
        The capture's long ``markers`` table: ``frame``, ``marker``, ``x_m``, ``y_m``, ``z_m`` (m).
    ms : pipeline.body.markersets.MarkerSet or None
        The subject's marker set.
    frames : (n,) ndarray
        Frame numbers of the rows of ``feet``.
    rate : float
        Frame rate, Hz.
    feet : dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions of the model's sole points, m.
    aliases : dict or None, optional
        The lab's marker names: capture label -> a label the marker set knows.

    Returns
    -------
    dict
        side -> {``"heel"``, ``"toe"``}: (n, 3) ndarray lab positions, m.

    References
    ----------
    .. [1] Zeni, J. A., Richards, J. G. and Higginson, J. S. (2008), Gait & Posture 27:710-714.
    """
    from pipeline.body.markersets import marker_arrays
    from pipeline.core.filters import lowpass
    if markers is None or ms is None:
        return feet
    arrays, mframes = marker_arrays(markers, ms.match(markers["marker"].unique(), aliases))
    idx = np.searchsorted(mframes, frames)
    out = {}
    for side in sides.LETTER:
        out[side] = {}
        for part, role in (("heel", "heel"), ("toe", "toe")):
            labs = ms.labels(role, side)
            if labs and all(lab in arrays for lab in labs) and np.all(idx < len(mframes)):
                out[side][part] = lowpass(np.mean([arrays[lab] for lab in labs], axis=0), rate)[idx]
            else:
                out[side][part] = feet[side][part]
    return out


def analyse(model, cid: str, rate: float, angles, pose, plates, events, opts: GaitOptions = GaitOptions(),
            markers: pd.DataFrame | None = None, marker_set=None, geometry: pd.DataFrame | None = None,
            analog: pd.DataFrame | None = None, aliases: dict | None = None):
    """All three tables for one capture: ``gait_events``, ``gait_cycles`` and ``cycle_curves``.

    Events come, in this order of trust, from the file's C3D events, from the force plates and from the
    kinematics (Zeni et al. [1]_, shifted to the plates' timing), merged by ``merge_events``; the cycles
    and their curves follow from them. Times are (frame - 1) / rate.

    Parameters
    ----------
    model : pinocchio.Model
        The subject's model (from its URDF).
    cid : str
        The capture's id, the tables' ``capture_id``.
    rate : float
        Frame rate, Hz.
    angles : pandas.DataFrame
        The capture's ``joint_angles`` rows.
    pose : pandas.DataFrame
        The capture's ``pelvis_pose`` rows.
    plates : pandas.DataFrame
        The capture's ``force_plates_point`` rows.
    events : pandas.DataFrame or None
        The capture's ``events`` rows (the file's C3D events).
    opts : GaitOptions, optional
        The force threshold and the shortest contact.
    markers : pandas.DataFrame or None, optional
        The capture's ``markers`` rows (the heel and toe markers for the kinematic events).
    marker_set : pipeline.body.markersets.MarkerSet or None, optional
        The subject's marker set.
    geometry : pandas.DataFrame or None, optional
        The capture's ``plates`` rows.
    analog : pandas.DataFrame or None, optional
        The capture's ``force_plates`` rows.
    aliases : dict or None, optional
        The lab's marker names: capture label -> a label the marker set knows.

    Returns
    -------
    dict
        ``"gait_events"`` (``merge_events``' columns, with ``capture_id`` first and ``time_s`` (s)),
        ``"gait_cycles"`` (``cycles``' columns) and ``"cycle_curves"`` (``curves``' columns) -> pandas.DataFrame;
        the last two have ``capture_id`` first where not empty.

    References
    ----------
    .. [1] Zeni, J. A., Richards, J. G. and Higginson, J. S. (2008), Gait & Posture 27:710-714.
    """
    frames, Q = configurations_from_tables(model, angles, pose)
    feet = foot_points(model, Q)
    pelvis = Q[:, :3]
    on_plates = plate_events(plates, feet, frames, rate, opts, geometry, analog)
    kin = kinematic_events(marker_feet(markers, marker_set, frames, rate, feet, aliases), pelvis, frames, rate, geometry)
    ev = merge_events([file_events(events), on_plates, calibrated(kin, on_plates, rate)], rate)
    ev.insert(0, "capture_id", cid)
    ev["time_s"] = (ev["frame"] - 1) / rate
    cyc = cycles(ev, feet, frames, rate, pelvis)
    if len(cyc):
        cyc.insert(0, "capture_id", cid)
    cur = curves(angles, cyc, rate) if len(cyc) else pd.DataFrame()
    if len(cur):
        cur.insert(0, "capture_id", cid)
    return {"gait_events": ev, "gait_cycles": cyc, "cycle_curves": cur}
