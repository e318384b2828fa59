"""Stage ``kinematics``: joint angles of the fitted digital human along every dynamic capture.

Reads ``captures``, ``subjects``, ``markers``, ``model_outputs`` and the subject's URDF; writes
``joint_angles``, ``pelvis_pose``, ``marker_residuals``, ``kinematics_quality`` and
``validation``. Markers are low-pass filtered (zero-lag Butterworth, default 6 Hz, the cutoff
the dynamics stage applies to the force plates too), then solved frame by frame
(:mod:`pipeline.core.ik`). A frame where a segment has fewer markers than it needs is kept, its
angles marked ``valid = false``; segments with no markers at all (arms of a lower-body set)
stay neutral and are listed in ``kinematics_quality.neutral_segments``, except a torso without
markers, which is held upright on average and keeps the pelvis's slow turns (``held_torso``)
instead of riding on its forward tilt and its stride-frequency obliquity and rotation.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.body import human, markersets, sides
from pipeline.core import filters, gait_events, ik

# markers a segment needs in a frame for its pose to be known: the pelvis carries the chain
# (6 DOF: three markers); others two, but one where its joint turns in one DOF (knee, elbow)
# or where the capture holds the DOFs a single marker cannot tell apart as in the static
# (single_marker_dofs: a walk without the heel marker keeps its foot from the toe marker, as
# Plug-in Gait does). A hand on its finger marker alone is not known: the wrist's two turns
# would place that one point anyhow.
MIN_MARKERS = {"pelvis": 3}


DEFAULT_MIN = 2


LOCK_PRIOR = 1.0      # m^2/rad^2: held at zero, the static's angle (the static poses the model at zero)


SINGLE_MARKER_LOCKED = ("inversion",)


# A torso without markers (a lower-body marker set) would ride rigidly on the pelvis, whose
# obliquity and rotation swing a few degrees at the stride frequency (about 1 Hz) while the
# thorax counter-rotates (Perry & Burnfield 2010, ch. 9); carried onto the heaviest segment that
# swing, with the pelvis's forward tilt, put the model's ZMP 135-257 mm RMS off the plates on
# Plug-in Gait's lower-body fixtures (60-127 mm held). Below the stride frequency the trunk
# follows the pelvis (a curved path, a lean held throughout).
TORSO_HOLD_HZ = 0.3


def min_markers(segment: str, locked: set | frozenset = frozenset()) -> int:
    """Count the markers a segment needs in a frame for its pose to be known.

    The pelvis carries the chain and needs three (``MIN_MARKERS``); any other segment needs
    ``DEFAULT_MIN`` (two), but one where its joint turns in a single DOF (knee, elbow) or where
    the capture holds the DOF a single marker cannot tell apart (``locked``). A segment that is
    no joint's child takes ``MIN_MARKERS``, else ``DEFAULT_MIN``.

    Parameters
    ----------
    segment : str
        Segment name (schema/digital_human.toml's, e.g. ``"pelvis"``, ``"shank_l"``).
    locked : set or frozenset of str, optional
        The segments whose second DOF the capture holds (``single_marker_dofs``); empty by
        default.

    Returns
    -------
    int
        Number of markers ``segment`` needs in a frame: 3, 2 or 1.
    """
    j = next((j for j in human.load_definition().joints.values() if j.child == segment), None)
    if segment in MIN_MARKERS or j is None:
        return MIN_MARKERS.get(segment, DEFAULT_MIN)
    return 1 if len(j.dofs) == 1 or segment in locked else DEFAULT_MIN


# IK weights by segment: the legs and pelvis carry gait; an arm without a pronation DOF (the
# paper's 6-DOF arm) cannot follow its wrist markers exactly and must not pull the trunk
SEGMENT_WEIGHTS = {"pelvis": 1.0, "thigh": 1.0, "shank": 1.0, "foot": 1.0, "torso": 0.5, "head": 0.5,
                   "upper_arm": 0.2, "forearm": 0.2, "hand": 0.2}


PIG_REFERENCE = {   # ours (joint, dof) -> Vicon Plug-in Gait output, component, plane
    "hip": [("flexion", "HipAngles", 0, "sagittal"), ("adduction", "HipAngles", 1, "frontal"),
            ("internal_rotation", "HipAngles", 2, "transverse")],
    "knee": [("flexion", "KneeAngles", 0, "sagittal")],
    "ankle": [("dorsiflexion", "AnkleAngles", 0, "sagittal"), ("inversion", "AnkleAngles", 1, "frontal")],
    "foot": [("progression", "FootProgressAngles", 2, "transverse")],
}


# ours (joint, dof) -> OpenSim's coordinate (gait2354, gait2392: ``<name>_l``/``_r``), the sign
# that turns it into ours, plane: OpenSim's knee_angle is negative in flexion
OPENSIM_REFERENCE = {("hip", "flexion"): ("hip_flexion", 1.0, "sagittal"),
                     ("hip", "adduction"): ("hip_adduction", 1.0, "frontal"),
                     ("hip", "internal_rotation"): ("hip_rotation", 1.0, "transverse"),
                     ("knee", "flexion"): ("knee_angle", -1.0, "sagittal"),
                     ("ankle", "dorsiflexion"): ("ankle_angle", 1.0, "sagittal"),
                     ("ankle", "inversion"): ("subtalar_angle", 1.0, "frontal")}


@dataclass(frozen=True)
class KinematicsOptions:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """Kinematics stage options.

    The markers' low-pass cutoff, the inverse kinematics' iterations and its priors.

    Parameters
    ----------
    cutoff_hz : float, optional
        Cutoff of the markers' zero-lag Butterworth low-pass filter, Hz (default
        ``filters.DEFAULT_CUTOFF_HZ``, 6 Hz: the cutoff the dynamics stage applies to the force
        plates too).
    max_iter : int, optional
        Iterations of the inverse kinematics per frame (``ik.solve``'s ``max_iter``), default 5.
    prior : tuple of (str, float), optional
        Pull toward zero (``ik.solve_frame``), m^2/rad^2, by DOF name: pairs (DOF name, weight).
        The default ``(("inversion", 1e-2),)``: a foot carrying only heel and toe markers hardly
        sees its inversion, which otherwise swings to its limits absorbing what the 2-DOF ankle
        cannot follow (see the comment beside the field for what it was measured to gain).
    """
    cutoff_hz: float = filters.DEFAULT_CUTOFF_HZ
    max_iter: int = 5
    # m^2/rad^2 pull toward zero (ik.solve_frame) by DOF name: a foot carrying only heel and toe
    # markers hardly sees its inversion, which otherwise swings to its limits absorbing what the
    # 2-DOF ankle cannot follow (measured on Plug-in Gait: 6-7 deg less sagittal ankle error at
    # 1e-3 than none; 1e-2 then takes the frontal ankle error against Vicon from 6.2 to 1.9 deg
    # over the ten trials and the sample's sagittal from 11.1/6.5 to 4.7/4.9 deg, for 0.2 mm
    # more marker RMS, and keeps the sample's inversion off its 35 deg limit)
    prior: tuple = (("inversion", 1e-2),)


class KinematicsError(ValueError):
    """A capture the inverse kinematics cannot solve.

    Raised for too few markers on a segment (``solve_capture``: fewer than four of the model's
    markers in the capture), or for a walk that lacks labels its marker set requires
    (``walk_labels``); the message says which.
    """
    pass


def cardan_zxy(R: np.ndarray) -> np.ndarray:
    """Cardan angles (a, b, c) with R = Rz(a) Rx(b) Ry(c).

    Parameters
    ----------
    R : (n, 3, 3) ndarray
        Rotation matrices.

    Returns
    -------
    (n, 3) ndarray
        The angles (a, b, c) per rotation, rad; b in [-pi/2, pi/2] (arcsin), a and c in
        [-pi, pi] (arctan2).
    """
    b = np.arcsin(np.clip(R[:, 2, 1], -1, 1))
    a = np.arctan2(-R[:, 0, 1], R[:, 1, 1])
    c = np.arctan2(-R[:, 2, 0], R[:, 2, 2])
    return np.column_stack([a, b, c])


def pelvis_angles(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compute the pelvis tilt, obliquity and rotation relative to the direction of progression.

    The direction of progression is the sign of the mean horizontal pelvis velocity along the
    lab axis it mostly moves on (+x for a single frame). The angles are those of the pelvis
    against its standing orientation (``human.R_STAND``) facing that direction, as a Cardan
    z-x-y sequence (``cardan_zxy``).

    Parameters
    ----------
    Q : (n, nq) ndarray
        Configurations of the model: base position (m) in columns 0-2 and its unit quaternion
        (x, y, z, w) in columns 3-6; only these are read.

    Returns
    -------
    angles : (n, 3) ndarray
        Tilt (anterior +), obliquity (left side up +) and rotation (turned to the left +), rad.
    heading : (3,) ndarray
        The direction of progression: a unit vector along the lab's x or y axis.
    """
    from scipy.spatial.transform import Rotation

    from pipeline.body.human import R_STAND
    R = Rotation.from_quat(Q[:, 3:7]).as_matrix()
    d = np.nanmean(np.diff(Q[:, :2], axis=0), axis=0) if len(Q) > 1 else np.array([1.0, 0.0])
    axis = int(np.argmax(np.abs(d)))
    heading = np.zeros(3)
    heading[axis] = np.sign(d[axis]) or 1.0
    yaw = np.arctan2(heading[1], heading[0])
    P = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    rel = np.einsum("ij,njk->nik", (P @ R_STAND).T, R)
    a = cardan_zxy(rel)
    return np.column_stack([-a[:, 0], a[:, 1], a[:, 2]]), heading


def foot_progression(model, Q: np.ndarray, heading: np.ndarray) -> dict:
    """Each foot's progression angle: its long axis on the floor against the direction of walking.

    The long axis is the model's heel-to-toe sole line (frames ``foot_<l|r>_heel`` and
    ``_toe``) projected on the floor; the angle is Plug-in Gait's FootProgressAngles' sign:
    internal rotation (toe in) positive, on each side.

    Parameters
    ----------
    model : pinocchio.Model
        The digital human, with the sole frames.
    Q : (n, nq) ndarray
        Configurations: base position (m) and unit quaternion (x, y, z, w), joints (rad).
    heading : (3,) ndarray
        The direction of progression, a horizontal unit vector (``pelvis_angles``).

    Returns
    -------
    dict
        ``"l"``, ``"r"`` -> (n,) ndarray: the angle, rad; NaN where the model has no sole frames.

    References
    ----------
    .. [1] Baker et al. (2009), the Gait Profile Score: foot progression is its ninth variable.
    """
    if not all(model.existFrame(f"foot_{s}_{p}") for s in sides.LETTERS for p in ("heel", "toe")):
        return {s: np.full(len(Q), np.nan) for s in sides.LETTERS}
    pts = gait_events.foot_points(model, Q)
    out = {}
    for s in sides.LETTERS:
        sole = pts[sides.NAME[s]]
        axis = sole["toe"][:, :2] - sole["heel"][:, :2]
        turned_left = np.arctan2(heading[0] * axis[:, 1] - heading[1] * axis[:, 0], axis @ heading[:2])
        out[s] = -turned_left if s == "l" else turned_left       # a left toe turned right is in
    return out


@dataclass(frozen=True)
class IkProblem:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """What one capture's inverse kinematics fits (``ik_problem``), for M of the model's markers.

    Parameters
    ----------
    frames : (n,) ndarray
        Frame numbers.
    markers : ik.MarkerModel
        The model's markers among the capture's (and the virtual centroids it can form).
    targets : (n, M, 3) ndarray
        The markers' lab positions as fitted (low-pass filtered), m; NaN where unseen.
    weights : (M,) ndarray
        Each marker's weight in the cost (dimensionless; 0: reported, not fitted).
    prior : (nv,) ndarray
        Each velocity DOF's pull toward zero, m^2/rad^2 (``ik.solve_frame``).
    held : list of str
        The DOFs held at the static's angle (``single_marker_dofs``).
    """
    frames: np.ndarray
    markers: ik.MarkerModel
    targets: np.ndarray
    weights: np.ndarray
    prior: np.ndarray
    held: list


def ik_problem(model, markers: pd.DataFrame, rate_hz: float, opts: KinematicsOptions = KinematicsOptions(),
               weights: dict | None = None, untracked: set | frozenset = frozenset(),
               rename: dict | None = None) -> IkProblem:
    """The markers, targets, weights and priors of one capture's inverse kinematics.

    The markers are low-pass filtered at ``opts.cutoff_hz``. Virtual centroid markers ``A+B``
    of the model (``calibration.CENTROID_ROLES``) are tracked in place of A and B. DOFs a single
    tracked marker cannot place are held at the static's angle (``single_marker_dofs``,
    ``LOCK_PRIOR``).

    Parameters
    ----------
    model : pinocchio.Model
        The subject's digital human, with a ``marker_<label>`` frame per fitted marker.
    markers : pandas.DataFrame
        The capture's rows of the long ``markers`` table (``frame``, ``marker`` and lab
        positions ``x_m``, ``y_m``, ``z_m`` in m).
    rate_hz : float
        The capture's marker sample rate, Hz.
    opts : KinematicsOptions, optional
        Filter cutoff and priors.
    weights : dict or None, optional
        Label -> IK weight (dimensionless); a virtual centroid ``A+B`` whose pair has weights
        weighs their sum (the pull of the pair's two tasks on its midpoint); default by segment
        (``SEGMENT_WEIGHTS``).
    untracked : set or frozenset of str, optional
        Labels reported but not fitted (weight 0), e.g. acromion markers, which ride on a
        scapula the model does not have.
    rename : dict or None, optional
        The capture's labels in the subject's marker set: capture label -> the set's label
        (``walk_labels``).

    Returns
    -------
    IkProblem

    Raises
    ------
    KinematicsError
        When fewer than four of the model's markers are in the capture.
    """
    arrays, frames = markersets.marker_arrays(markers, rename)
    virtual = [f.name[7:] for f in model.frames if f.name.startswith("marker_") and "+" in f.name]
    replaced = set()
    for v in virtual:
        parts = v.split("+")
        if all(p in arrays for p in parts):
            arrays[v] = np.mean([arrays[p] for p in parts], axis=0)
            replaced.update(parts)
    labels = [lab for lab in sorted(arrays) if model.existFrame(f"marker_{lab}")]
    mm = ik.marker_model(model, labels)
    if len(mm.labels) < 4:
        raise KinematicsError(f"only {len(mm.labels)} of the model's markers are in the capture")
    Y = np.stack([arrays[lab] for lab in mm.labels], axis=1)
    Y = filters.lowpass(Y, rate_hz, opts.cutoff_hz)
    w = np.array([0.0 if lab in replaced or lab in untracked else _weight(lab, seg, weights or {})
                  for lab, seg in zip(mm.labels, mm.segment)])
    prior = np.zeros(model.nv)
    by_dof = dict(opts.prior)
    for j in range(2, model.njoints):
        for name, mu in by_dof.items():
            if model.names[j].endswith("_" + name):
                prior[model.idx_vs[j]] = mu
    held = single_marker_dofs(mm, w)
    for name in held:
        if model.existJointName(name):
            prior[model.idx_vs[model.getJointId(name)]] = LOCK_PRIOR
    return IkProblem(frames, mm, Y, w, prior, held)


def _weight(lab: str, seg: str, given: dict) -> float:
    if lab in given:
        return given[lab]
    parts = lab.split("+")
    if len(parts) > 1 and all(p in given for p in parts):
        # the pair's two tasks pull on their midpoint with the sum of their weights
        return float(np.sum([given[p] for p in parts]))
    return SEGMENT_WEIGHTS.get(seg[:-2] if seg[-2:] in ("_l", "_r") else seg, 1.0)


def solve_capture(model, markers: pd.DataFrame, rate_hz: float, opts: KinematicsOptions = KinematicsOptions(),
                  weights: dict | None = None, untracked: set | frozenset = frozenset(), rename: dict | None = None):
    """Solve the inverse kinematics of one capture's ``markers`` rows.

    The problem is ``ik_problem``'s, solved frame by frame (``ik.solve``); a torso without
    markers is then held upright (``held_torso``).

    Parameters
    ----------
    model : pinocchio.Model
        The subject's digital human, with a ``marker_<label>`` frame per fitted marker.
    markers : pandas.DataFrame
        The capture's rows of the long ``markers`` table.
    rate_hz : float
        The capture's marker sample rate, Hz.
    opts : KinematicsOptions, optional
        Filter cutoff, IK iterations and priors.
    weights : dict or None, optional
        Label -> IK weight (dimensionless), as for ``ik_problem``.
    untracked : set or frozenset of str, optional
        Labels reported but not fitted, as for ``ik_problem``.
    rename : dict or None, optional
        The capture's labels in the subject's marker set, as for ``ik_problem``.

    Returns
    -------
    dict
        The arrays and the tables' inputs (n frames, M markers the model has):
        ``"frames"`` (n,) frame numbers; ``"Q"`` (n, nq) configurations (base m and unit
        quaternion x, y, z, w, joints rad); ``"residuals"`` (n, M) marker residuals, m;
        ``"iterations"`` (n,) IK iterations; ``"labels"`` the M marker labels; ``"seen"``
        (n, M) bool, marker seen in the frame; ``"known"`` segment -> (n,) bool, whether the
        segment has the markers it needs in the frame (``min_markers``); ``"markered"`` the
        set of segments with markers; ``"tracked"`` (M,) bool, the marker is fitted;
        ``"rigidity"`` (M,) ``marker_rigidity``, m.

    Raises
    ------
    KinematicsError
        When fewer than four of the model's markers are in the capture.
    """
    p = ik_problem(model, markers, rate_hz, opts, weights, untracked, rename)
    mm, Y = p.markers, p.targets
    locked = {j.child for j in human.load_definition().joints.values() for d in j.dofs if d.name in p.held}
    Q, res, iters = ik.solve(model, mm, Y, weights=p.weights, max_iter=opts.max_iter, prior=p.prior)
    seen = np.isfinite(Y).all(axis=2)
    # markers per segment per frame, and which segments have none at all
    segs = sorted(set(mm.segment))
    counts = {s: seen[:, [k for k, g in enumerate(mm.segment) if g == s]].sum(axis=1) for s in segs}
    known = {s: counts[s] >= min_markers(s, locked) for s in segs}
    if not carried_by_lumbar(segs) and model.existJointName("lumbar_flexion"):
        Q = held_torso(model, Q, rate_hz)
    return {"frames": p.frames, "Q": Q, "residuals": res, "iterations": iters, "labels": mm.labels,
            "seen": seen, "known": known, "markered": set(segs),
            "tracked": p.weights > 0, "rigidity": marker_rigidity(mm, Y, p.weights > 0)}


def marker_rigidity(mm: ik.MarkerModel, targets: np.ndarray, tracked: np.ndarray | None = None) -> np.ndarray:
    """How far each marker's distances to the others on its segment drifted from the static.

    A rigid segment keeps its markers' distances; the fitted model keeps those of the static it
    was fitted on. A marker that moved on the skin, or was put back elsewhere, between the
    static and the walk changes them, and no pose of the rigid model fits it.

    Parameters
    ----------
    mm : pipeline.core.ik.MarkerModel
        The model's markers (their offsets on their joints, as fitted on the static).
    targets : (n, M, 3) ndarray
        The capture's markers in those M slots, m (NaN where unseen).
    tracked : (M,) bool ndarray, optional
        The markers the inverse kinematics fits; pairs are formed among these only (an untracked
        marker that drifts is no rigid segment's concern). Default: all.

    Returns
    -------
    (M,) ndarray
        Per marker, the largest change over the other markers on its segment (its joint) of
        their distance: its median over the frames that see both against the model's, m; NaN
        for a marker alone on its segment (among the tracked) or never seen with another. A
        pair's change is each of the two markers', so one moved marker raises its partners too.
    """
    fit = np.ones(len(mm.joint), bool) if tracked is None else np.asarray(tracked, bool)
    a, b = np.nonzero((mm.joint[:, None] == mm.joint[None, :]) & np.triu(np.ones((len(mm.joint),) * 2, bool), 1)
                      & fit[:, None] & fit[None, :])
    out = np.full(len(mm.joint), np.nan)
    if len(a) == 0:
        return out
    model_d = np.linalg.norm(mm.offset[a] - mm.offset[b], axis=1)
    seen = np.linalg.norm(targets[:, a] - targets[:, b], axis=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)       # a pair never seen together: NaN
        change = np.abs(np.nanmedian(seen, axis=0) - model_d)
    for idx in (a, b):
        ok = np.isfinite(change)
        np.fmax.at(out, idx[ok], change[ok])
    return out


def held_torso(model, Q: np.ndarray, rate_hz: float, cutoff_hz: float = TORSO_HOLD_HZ) -> np.ndarray:
    """Give a torso the capture has no markers on its posture.

    The lumbar angles are set so that the torso keeps the pelvis's attitude low-passed at
    ``cutoff_hz`` (``filters.lowpass``; the heading, unwrapped through turns, apart from the tilt
    and obliquity, which are rotation vectors about their mean), turned so that its long axis is
    vertical on average, within the lumbar joint's limits. Frames whose pelvis is not finite
    keep their angles.

    Parameters
    ----------
    model : pinocchio.Model
        The digital human, with the joints ``lumbar_flexion``, ``lumbar_lateral_bending`` and
        ``lumbar_axial_rotation``.
    Q : (n, nq) ndarray
        Configurations: base position (m) and unit quaternion (x, y, z, w), joints (rad).
    rate_hz : float
        Sample rate of ``Q``, Hz.
    cutoff_hz : float, optional
        Low-pass cutoff of the pelvis's attitude the torso keeps, Hz (default
        ``TORSO_HOLD_HZ``, 0.3 Hz: below the stride frequency the trunk follows the pelvis).

    Returns
    -------
    (n, nq) ndarray
        A copy of ``Q`` with the lumbar angles (rad) set; unchanged when fewer than two frames
        have a finite pelvis.
    """
    from scipy.spatial.transform import Rotation

    first = model.getJointId("lumbar_flexion")
    names = ("lumbar_flexion", "lumbar_lateral_bending", "lumbar_axial_rotation")
    iq = [model.joints[model.getJointId(nm)].idx_q for nm in names]
    ok = np.isfinite(Q[:, 3:7]).all(axis=1)
    out = Q.copy()
    if ok.sum() < 2:
        return out
    pelvis = Rotation.from_quat(Q[ok, 3:7])
    forward = pelvis.as_matrix()[:, :, 0]
    heading = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    rest = Rotation.from_euler("z", heading[:, None]).inv() * pelvis
    mean = rest.mean()
    # a steady turn is a ramp, which the filter's ends would bend: filtered about its chord
    chord = np.linspace(heading[0], heading[-1], len(heading))
    slow_heading = chord + filters.lowpass(heading - chord, rate_hz, cutoff_hz)
    slow = (Rotation.from_euler("z", slow_heading[:, None]) * mean
            * Rotation.from_rotvec(filters.lowpass((mean.inv() * rest).as_rotvec(), rate_hz, cutoff_hz)))
    place = model.jointPlacements[first].rotation
    # upright on average: its long axis (y) turned onto the vertical as the slow pelvis sees it,
    # which a turn leaves in place (the pelvis tilts 5-20 deg forward in these captures; the
    # tracked torsos lean 0-2 deg)
    up = (slow.as_matrix().transpose(0, 2, 1) @ np.array([0.0, 0.0, 1.0])).mean(axis=0)
    axis = np.cross(place[:, 1], up)
    angle = np.arctan2(np.linalg.norm(axis), place[:, 1] @ up)
    slow = slow * Rotation.from_rotvec(axis / max(np.linalg.norm(axis), 1e-12) * angle)
    # the lumbar joint's rotation D = Rz(-flexion) Rx(lateral bending) Ry(axial rotation)
    # (schema/digital_human.toml's axes, in order) that turns the pelvis's child frame into the slow one's
    D = np.einsum("ji,njk,nkl,lm->nim", place, pelvis.as_matrix().transpose(0, 2, 1), slow.as_matrix(), place)
    a = cardan_zxy(D)
    angles = np.column_stack([-a[:, 0], a[:, 1], a[:, 2]])
    out[np.ix_(ok, iq)] = np.clip(angles, model.lowerPositionLimit[iq], model.upperPositionLimit[iq])
    return out


def carried_by_lumbar(segments) -> bool:
    """Tell whether any of ``segments`` rides on the lumbar joint.

    The segments above the lumbar joint are the torso, the head and the arms
    (schema/digital_human.toml's tree).

    Parameters
    ----------
    segments : iterable of str
        Markered segment names.

    Returns
    -------
    bool
        True if any of ``segments`` is the torso or a segment below it in the tree.
    """
    joints = human.load_definition().joints.values()
    above, grown = {"torso"}, True
    while grown:
        new = {j.child for j in joints if j.parent in above} - above
        above, grown = above | new, bool(new)
    return bool(above & set(segments))


UNTRACKED_ROLES = ("shoulder",)   # the acromion moves with the scapula, which the model lacks


def single_marker_dofs(mm, weights: np.ndarray) -> list[str]:
    """Name the DOFs a single tracked marker cannot place: the inversion of such a foot.

    A foot that carries a single tracked marker in this capture (its toe marker, no heel marker
    in the walk) is placed exactly by one point with two turns, so the second (inversion) would
    take up every error the 2-DOF ankle cannot follow (the foot's toe-out) and swing to its
    limits. It stays as in the static instead, as Plug-in Gait keeps such a foot from its static
    calibration. The DOFs held are those named in ``SINGLE_MARKER_LOCKED`` of the joint into
    each segment with a single tracked marker.

    Parameters
    ----------
    mm : ik.MarkerModel
        The capture's markers on the model (their labels and the segments they ride on).
    weights : (M,) ndarray
        IK weight of each of ``mm``'s markers; a marker is tracked where its weight is > 0.

    Returns
    -------
    list of str
        The held DOFs' names (e.g. ``"ankle_l_inversion"``).
    """
    tracked = {}
    for lab, seg, wt in zip(mm.labels, mm.segment, weights):
        if wt > 0:
            tracked.setdefault(seg, []).append(lab)
    return [d.name for j in human.load_definition().joints.values() if len(tracked.get(j.child, [])) == 1
            for d in j.dofs if d.dof in SINGLE_MARKER_LOCKED]


def walk_labels(markers: pd.DataFrame, ms, aliases: dict | None = None) -> dict:
    """Map a walk's labels to the subject's marker set's.

    A walk that lacks some of the set's required labels (a stray export beside the captures, a
    trial with another marker set) raises a KinematicsError naming them, so that it is left out
    with its reason. Gaps are the frames' business (``kinematics_quality``): here a label counts
    if it is seen at all.

    Parameters
    ----------
    markers : pandas.DataFrame
        The walk's rows of the long ``markers`` table (column ``marker``: the capture's labels).
    ms : markersets.MarkerSet
        The subject's marker set.
    aliases : dict or None, optional
        The lab's own marker names: capture label -> a label the set knows (``aliases_of``).

    Returns
    -------
    dict
        Capture label -> the marker set's label (``MarkerSet.match``).

    Raises
    ------
    KinematicsError
        When the walk lacks labels the marker set requires of a dynamic trial.
    """
    rename = ms.match(markers["marker"].unique(), aliases)
    # a walk's gaps are the frames' business (kinematics_quality): here, labels seen at all
    seen = {rename.get(lab, lab) for lab in markersets.present_labels(markers, 0.0)}
    lacks = ms.missing(seen, dynamic=True)
    if lacks:
        raise KinematicsError(f"the markers fit the subject's marker set ({ms.name}) only in part: it lacks "
                              f"{', '.join(lacks[:12])}{' ...' if len(lacks) > 12 else ''}")
    return rename


def aliases_of(sub: dict) -> dict:
    """Read the lab's marker names a subject was fitted with (``subjects.marker_aliases``).

    Parameters
    ----------
    sub : dict
        The subject's row of the ``subjects`` table; its ``marker_aliases`` a JSON object, if
        any.

    Returns
    -------
    dict
        Capture label -> marker set label; empty when the subject has no aliases.
    """
    import json
    return json.loads(sub["marker_aliases"]) if isinstance(sub.get("marker_aliases"), str) else {}


def untracked_labels(ms) -> set:
    """List the marker set's labels that do not follow the rigid segment they sit on.

    These are the labels of ``UNTRACKED_ROLES`` (the acromion, which moves with the scapula the
    model lacks), left out of the fit.

    Parameters
    ----------
    ms : markersets.MarkerSet
        The marker set.

    Returns
    -------
    set of str
        The untracked labels.
    """
    return {lab for role in UNTRACKED_ROLES if role in ms.roles for _, side in ms.role_keys(role)
            for lab in ms.labels(role, side)}


def angle_rows(model, capture_id: str, frames: np.ndarray, rate_hz: float, Q: np.ndarray, known: dict) -> pd.DataFrame:
    """Build the ``joint_angles`` rows: every DOF, plus the pelvis angles.

    ``valid`` is false where the child segment lacks markers in that frame (or the pelvis
    does). The pelvis angles are tilt, obliquity and rotation (``pelvis_angles``).

    Parameters
    ----------
    model : pinocchio.Model
        The digital human the angles are of.
    capture_id : str
        The capture, written as ``walk_id``.
    frames : (n,) ndarray of int
        Frame numbers, the first frame 1 (time ``(frames - 1) / rate_hz``).
    rate_hz : float
        Sample rate, Hz.
    Q : (n, nq) ndarray
        Configurations: base position (m) and unit quaternion (x, y, z, w), joints (rad).
    known : dict
        Segment -> (n,) bool ndarray: the segment has the markers it needs in the frame
        (``solve_capture``'s ``"known"``).

    Returns
    -------
    pandas.DataFrame
        One row per frame and DOF: ``walk_id``, ``variant`` (``"as_measured"``), ``frame``,
        ``time_s`` (s), ``joint``, ``dof``, ``angle_rad`` (rad) and ``valid``.
    """
    defs = human.load_definition()
    t = (frames - 1) / rate_hz
    n = len(frames)
    pelvis_ok = known.get("pelvis", np.zeros(n, bool))
    blocks = []                      # (joint, dof, angle (n,), valid (n,)), in the table's order
    for j in defs.joints.values():
        seg_known = known.get(j.child)
        for d in j.dofs:
            if not model.existJointName(d.name):
                continue
            idx = model.joints[model.getJointId(d.name)].idx_q
            valid = pelvis_ok & (seg_known if seg_known is not None else np.zeros(n, bool))
            blocks.append((j.name, d.dof, Q[:, idx], valid))
    pel, heading = pelvis_angles(Q)
    for k, dof in enumerate(("tilt", "obliquity", "rotation")):
        blocks.append(("pelvis", dof, pel[:, k], pelvis_ok))
    for s, angle in foot_progression(model, Q, heading).items():
        foot = known.get(f"foot_{s}", np.zeros(n, bool))
        blocks.append((f"foot_{s}", "progression", angle, pelvis_ok & foot & np.isfinite(angle)))
    # one frame of columns: a frame per DOF, then concatenated, cost ten times this
    k = len(blocks)
    return pd.DataFrame({"walk_id": np.full(n * k, capture_id, dtype=object),
                         "variant": np.full(n * k, "as_measured", dtype=object),
                         "frame": np.tile(frames.astype(np.int32), k), "time_s": np.tile(t, k),
                         "joint": np.repeat(np.array([b[0] for b in blocks], dtype=object), n),
                         "dof": np.repeat(np.array([b[1] for b in blocks], dtype=object), n),
                         "angle_rad": np.concatenate([np.asarray(b[2], float) for b in blocks]),
                         "valid": np.concatenate([np.asarray(b[3], bool) for b in blocks])})


def comparison(cid: str, quantity: str, joint: str, dof: str, plane: str, reference_output: str,
               ours: pd.Series, ref: pd.Series, units: str, min_frames: int = 3, phase: str = "all",
               reference: str = "vicon_pig") -> dict | None:
    """Build one ``validation`` row: ours against the vendor's series.

    The two series are compared over the frames both have, Plug-in Gait's zeros (its "not
    computed") left out.

    Parameters
    ----------
    cid : str
        The capture.
    quantity : str
        What is compared (e.g. ``"angle"``, ``"moment"``).
    joint : str
        Joint name (e.g. ``"hip_l"``).
    dof : str
        The joint's DOF (e.g. ``"flexion"``).
    plane : str
        Its anatomical plane (``"sagittal"``, ``"frontal"``, ``"transverse"``).
    reference_output : str
        The vendor's output name (e.g. ``"LHipAngles"``).
    ours : pandas.Series
        Our values indexed by frame, in ``units``.
    ref : pandas.Series
        The vendor's values indexed by frame, in ``units``.
    units : str
        Unit of both series, written to the row (e.g. ``"deg"``, ``"N m/kg"``).
    min_frames : int, optional
        Fewest frames in common for a row (default 3).
    phase : str, optional
        Names the frames the caller kept (default ``"all"``).
    reference : str, optional
        Whose outputs ``ref`` are (default ``"vicon_pig"``; ``"opensim"``).

    Returns
    -------
    dict or None
        The row: ``capture_id``, ``quantity``, ``joint``, ``dof``, ``plane``, ``reference``,
        ``reference_output``, ``rms``, ``max_abs`` and ``mean_diff`` of ours
        minus the vendor's (in ``units``), ``ours_mean`` and ``reference_mean``, ``corr`` (Pearson correlation), ``n_frames``,
        ``units`` and ``phase``; None where fewer than ``min_frames`` frames are in common.
    """
    if not (ours.index.is_unique and ref.index.is_unique):
        raise ValueError(f"{cid}: {joint} {dof}: a frame appears twice in ours or the vendor's {reference_output}")
    # as arrays: pandas' per-call cost is most of a comparison's
    a, b = ours.to_numpy(float), ref.to_numpy(float)
    keep_a, keep_b = ~np.isnan(a), ~np.isnan(b)
    if reference == "vicon_pig":
        keep_b &= b != 0              # Plug-in Gait's "not computed"; OpenSim's zeros are values
    # the frames both have, in frame order (each series has a frame once)
    _, io, ir = np.intersect1d(ours.index.to_numpy()[keep_a], ref.index.to_numpy()[keep_b], assume_unique=True,
                               return_indices=True)
    if len(io) < min_frames:
        return None
    a, b = a[keep_a][io], b[keep_b][ir]
    diff = a - b
    return {"capture_id": cid, "quantity": quantity, "joint": joint, "dof": dof, "plane": plane,
            "reference": reference, "reference_output": reference_output,
            "rms": float(np.sqrt(np.mean(diff ** 2))), "max_abs": float(np.abs(diff).max()),
            "mean_diff": float(diff.mean()), "ours_mean": float(a.mean()), "reference_mean": float(b.mean()),
            "corr": float(np.corrcoef(a, b)[0, 1]) if len(io) > 1 else float("nan"),     # a model's one number
            "n_frames": int(len(io)), "units": units, "phase": phase}


def validation_rows(capture_id: str, angles: pd.DataFrame, outputs: pd.DataFrame | None) -> pd.DataFrame:
    """Compare our joint angles with Vicon Plug-in Gait's stored in the same file, and with
    OpenSim's inverse kinematics read beside it (``OPENSIM_REFERENCE``, reference ``"opensim"``).

    The comparison is in degrees. Plug-in Gait's signs are flexion, adduction, internal
    rotation, dorsiflexion, inversion positive, as ours; both are Cardan
    flexion-adduction-rotation sequences, so no re-ordering is needed. The vendor's outputs
    whose unit is not degrees are taken as rad and converted. The DOFs compared are those of
    ``PIG_REFERENCE`` and ``OPENSIM_REFERENCE``, on both sides, over our valid frames.

    Parameters
    ----------
    capture_id : str
        The capture.
    angles : pandas.DataFrame
        Its ``joint_angles`` rows (``angle_rows``; ``angle_rad`` in rad).
    outputs : pandas.DataFrame or None
        The vendor's model outputs of the capture (``model_outputs`` rows: ``output``,
        ``frame``, components ``x``, ``y``, ``z`` and ``unit``); None or empty where it has none.

    Returns
    -------
    pandas.DataFrame
        One ``validation`` row (``comparison``) per joint, side and DOF both have, in deg;
        empty without outputs.
    """
    rows = []
    if outputs is None or outputs.empty:
        return pd.DataFrame(rows)
    # grouped once: filtering the tables' string columns for each of the 60 comparisons costs more
    # than the comparisons
    wanted = {S + label for maps in PIG_REFERENCE.values() for _, label, _, _ in maps for S in "LR"}
    wanted |= {f"opensim:{c}_{s}" for c, _, _ in OPENSIM_REFERENCE.values() for s in sides.LETTERS}
    by_output = dict(tuple(outputs[outputs["output"].isin(wanted)].groupby("output", sort=False)))
    by_dof = dict(tuple(angles[angles["valid"]].groupby(["joint", "dof"], sort=False)))
    for joint, maps in PIG_REFERENCE.items():
        for side, S in (("l", "L"), ("r", "R")):
            for dof, label, comp, plane in maps:
                ref = by_output.get(S + label)
                ours = by_dof.get((f"{joint}_{side}", dof))
                if ref is None or ours is None or ref.empty or ours.empty:
                    continue
                unit = str(ref["unit"].iloc[0]).lower()
                scale = 1.0 if unit.startswith("deg") or unit == "" else np.degrees(1.0)
                r = pd.Series(ref["xyz"[comp]].to_numpy() * scale, index=ref["frame"].to_numpy())
                o = pd.Series(np.degrees(ours["angle_rad"].to_numpy()), index=ours["frame"].to_numpy())
                row = comparison(capture_id, "angle", f"{joint}_{side}", dof, plane, S + label, o, r, "deg")
                if row:
                    rows.append(row)
    # OpenSim's own inverse kinematics beside the capture (ingest: "opensim:<coordinate>", deg)
    for (joint, dof), (coordinate, sign, plane) in OPENSIM_REFERENCE.items():
        for side in sides.LETTERS:
            ref, ours = by_output.get(f"opensim:{coordinate}_{side}"), by_dof.get((f"{joint}_{side}", dof))
            if ref is None or ours is None:
                continue
            r = pd.Series(sign * ref["x"].to_numpy(), index=ref["frame"].to_numpy())
            o = pd.Series(np.degrees(ours["angle_rad"].to_numpy()), index=ours["frame"].to_numpy())
            row = comparison(capture_id, "angle", f"{joint}_{side}", dof, plane, f"{coordinate}_{side}", o, r, "deg",
                             reference="opensim")
            if row:
                rows.append(row)
    return pd.DataFrame(rows)


def capture_tables(model, cid: str, rate: float, sol: dict, outputs: pd.DataFrame | None, opts: KinematicsOptions):
    """Build the kinematics stage's tables of one capture (pure).

    Its joint angles, pelvis pose and residuals come from the inverse kinematics' solution
    ``sol``, compared with the vendor's model ``outputs`` where the capture has them.

    Parameters
    ----------
    model : pinocchio.Model
        The digital human the capture was solved with.
    cid : str
        The capture.
    rate : float
        Sample rate of the capture, Hz.
    sol : dict
        The inverse kinematics' solution (``solve_capture``).
    outputs : pandas.DataFrame or None
        The vendor's model outputs of the capture (``model_outputs`` rows), None where it has
        none.
    opts : KinematicsOptions
        The options the capture was solved with (its ``cutoff_hz`` is reported).

    Returns
    -------
    dict
        Table name -> pandas.DataFrame: ``"joint_angles"`` (``angle_rows``), ``"pelvis_pose"``
        (base position m, quaternion), ``"marker_residuals"`` (m, seen markers only),
        ``"kinematics_quality"`` (per marker and ``"all"`` tracked markers: RMS and maximum
        residual m, frames seen, total and dropped, neutral segments, cutoff Hz, mean
        iterations, ``rigidity_m`` (``marker_rigidity``, m: the largest of any tracked marker
        for ``"all"``)) and ``"validation"`` (``validation_rows``).
    """
    frames, Q, res = sol["frames"], sol["Q"], sol["residuals"]
    t = (frames - 1) / rate
    angles = angle_rows(model, cid, frames, rate, Q, sol["known"])
    pose = pd.DataFrame({"walk_id": cid, "variant": "as_measured", "frame": frames.astype(np.int32), "time_s": t,
                         "x_m": Q[:, 0], "y_m": Q[:, 1], "z_m": Q[:, 2],
                         "qx": Q[:, 3], "qy": Q[:, 4], "qz": Q[:, 5], "qw": Q[:, 6]})
    M = len(sol["labels"])
    resid = pd.DataFrame({"capture_id": cid, "frame": np.repeat(frames, M).astype(np.int32),
                          "marker": np.tile(sol["labels"], len(frames)), "residual_m": res.ravel()})
    resid = resid.dropna(subset=["residual_m"])
    all_segments = set(human.load_definition().segments)
    neutral = ", ".join(sorted(all_segments - sol["markered"])) or None
    dropped = int((~sol["known"].get("pelvis", np.zeros(len(frames), bool))).sum())
    q_rows = []
    tracked = sol.get("tracked", np.ones(len(sol["labels"]), bool))
    rigid = sol.get("rigidity", np.full(len(sol["labels"]), np.nan))
    for k, lab in enumerate(sol["labels"] + ["all"]):
        r = res[:, k] if lab != "all" else res[:, tracked].ravel()
        r = r[np.isfinite(r)]
        drift = rigid[k] if lab != "all" else (np.nanmax(rigid[tracked]) if np.isfinite(rigid[tracked]).any() else np.nan)
        q_rows.append({"capture_id": cid, "marker": lab, "rms_m": float(np.sqrt(np.mean(r ** 2))) if len(r) else None,
                       "max_m": float(r.max()) if len(r) else None, "frames_seen": int(len(r)) if lab != "all"
                       else int(sol["seen"].any(axis=1).sum()),
                       "frames_total": len(frames), "frames_dropped": dropped,
                       "tracked": bool(tracked[k]) if lab != "all" else True,
                       "neutral_segments": neutral, "cutoff_hz": opts.cutoff_hz,
                       "mean_iterations": float(sol["iterations"].mean()),
                       "rigidity_m": None if not np.isfinite(drift) else float(drift)})
    return {"joint_angles": angles, "pelvis_pose": pose, "marker_residuals": resid,
            "kinematics_quality": pd.DataFrame(q_rows), "validation": validation_rows(cid, angles, outputs)}
