"""A biped's legs, feet and stance, the same for the digital human and for robots, and inverse
kinematics of the legs for a whole trajectory at once (pure numpy over frames).

A leg is the chain of revolute joints from the floating base to the ankle (digital human:
hip 3, knee 1, ankle 2; H7: hip yaw-roll-pitch, knee, ankle pitch-roll): six DOF, so the ankle
reaches any pose in its workspace. A footstep is a frame on the floor (x, y, z, yaw); each
foot's ankle sits in it as it does standing straight with zero joint angles.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.body import human, sides
from pipeline.core import inverse_dynamics, zmp
from pipeline.io import timing

HUMAN_LEGS = ("hip_{s}_flexion", "hip_{s}_adduction", "hip_{s}_internal_rotation", "knee_{s}_flexion",
              "ankle_{s}_dorsiflexion", "ankle_{s}_inversion")
HUMAN_KNEE_DEG = 40.0          # a careful walk's knee bend with the ankle under the hip
HUMAN_SWING_PITCH_DEG = 25.0   # the swinging foot's toes point down (the ankle's range is small)
HUMAN_HEEL_OFF_DEG = 30.0      # on stairs the trailing heel rises before the foot leaves the tread


CHAIN = 6   # joints from the base to the ankle
DAMPING = 1e-6   # Levenberg-Marquardt term of the leg IK (m^2): a straight knee is singular


@dataclass
class Legs:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """Both legs, stacked (left 0, right 1) joint for joint.

    Each leg is the chain from the base to the ankle (CHAIN joints), then the joints below the
    ankle (a toe), which the IK leaves alone; k is the number of joints of a leg, both legs alike.

    Parameters
    ----------
    joints : (2, k) ndarray of int
        Pinocchio joint ids.
    parent : (k,) ndarray of int
        Position of each joint's parent in a leg's row (-1: the base).
    idx_q : (2, k) ndarray of int
        Index of each joint's angle in the configuration vector (Pinocchio's ``idx_q``).
    M : (2, k, 4, 4) ndarray
        Placement in the parent joint's frame (homogeneous transform, translation in m).
    axis : (2, k, 3) ndarray
        Unit rotation axis in the joint frame.
    K : (2, k, 3, 3) ndarray
        Its skew matrix.
    K2 : (2, k, 3, 3) ndarray
        The square of the skew matrix, ``K @ K`` (Rodrigues' formula).
    lower : (2, CHAIN) ndarray
        Lower limits of the chain, rad.
    upper : (2, CHAIN) ndarray
        Upper limits of the chain, rad.
    mass : (2, k) ndarray
        Body masses, kg.
    com : (2, k, 3) ndarray
        Centre of mass in the joint frame, m.
    inertia : (2, k, 3, 3) ndarray
        Inertia tensor about the centre of mass, kg m^2.
    plain : (k,) ndarray of bool
        The placement does not rotate, on both sides (a shortcut).
    coord : (k,) ndarray of int
        0, 1, 2: the axis is +-x, y, z on both sides; -1: another axis.
    sign : (2, k) ndarray
        Its sign per side (+1 or -1; 1 where ``coord`` is -1).
    offset_axes : tuple of tuple of int
        Per joint, the components (0, 1, 2: x, y, z) its placement translates along.
    """
    joints: np.ndarray    # (2, k) Pinocchio joint ids
    parent: np.ndarray    # (k,) position of each joint's parent (-1: the base)
    idx_q: np.ndarray     # (2, k)
    M: np.ndarray         # (2, k, 4, 4) placement in the parent joint's frame
    axis: np.ndarray      # (2, k, 3) rotation axis in the joint frame
    K: np.ndarray         # (2, k, 3, 3) its skew matrix
    K2: np.ndarray
    lower: np.ndarray     # (2, CHAIN) limits of the chain
    upper: np.ndarray
    mass: np.ndarray      # (2, k) body masses, kg
    com: np.ndarray       # (2, k, 3) centre of mass in the joint frame
    inertia: np.ndarray   # (2, k, 3, 3) about the centre of mass
    plain: np.ndarray     # (k,) the placement does not rotate (a shortcut)
    coord: np.ndarray     # (k,) 0, 1, 2: the axis is +-x, y, z on both sides; -1: another axis
    sign: np.ndarray      # (2, k) its sign per side
    offset_axes: tuple    # per joint, the components its placement translates along


@dataclass
class Biped:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """A model's two legs as the stabilizer and the footstep planner see them.

    The leg chains, the standing pose and the soles (SI units but for the angles in degrees that
    say so in their name; lab frame, z up). Per-side dicts are keyed by ``sides.LETTERS`` ("l", "r").

    Parameters
    ----------
    model : pinocchio.Model
        The model, with a floating base.
    legs : Legs
        The leg chains.
    base_R : (3, 3) ndarray
        Base orientation standing, facing +x (rotation matrix).
    stand : (nq,) ndarray
        Configuration standing straight, zero angles, soles on z = 0 (m, unit quaternion, rad).
    ankle_in_step : dict of str to (4, 4) ndarray
        Side -> the ankle's pose in its footstep frame (homogeneous transform, translation in m).
    step_at_stand : dict of str to (2,) ndarray
        Side -> (x, y) of each footstep standing, m: under the hip.
    sole : dict of str to (4, 2) ndarray
        Side -> sole corners (x, y) in the footstep frame, m.
    arm_swing : dict of str to tuple of (int, float)
        Side -> (idx_q, sign of forward swing) of the arm swing joint.
    elbow : dict of str to tuple of (int, float)
        Side -> (idx_q, sign of bending) of the elbow joint.
    thigh_m : float
        Thigh length (hip to knee), m.
    shank_m : float
        Shank length (knee to ankle), m.
    knee_deg : float
        Knee bend with the ankle under the hip, for planned walks, degrees.
    leg_m : (2,) ndarray
        Hip to ankle with the knee straight, per side, m.
    swing_pitch_deg : float
        Toes-down pitch of a swinging foot at mid-swing, for planned walks, degrees.
    step_m : float or None, optional
        The default step of planned walks, m (robots; None: from the legs).
    trunk : tuple of (int, float) or None, optional
        (idx_q, sign) of the joint that leans the trunk forward, if any.
    trunk_lateral : tuple of (int, float) or None, optional
        (idx_q, sign) of the one that bends it to the right.
    heel_off_deg : float, optional
        On stairs, how far the trailing heel rises before the foot swings, degrees (default 0).
    """
    model: object
    legs: Legs
    base_R: np.ndarray    # base orientation standing, facing +x
    stand: np.ndarray     # (nq,) standing straight, zero angles, soles on z = 0
    ankle_in_step: dict   # side -> (4, 4) the ankle's pose in its footstep frame
    step_at_stand: dict   # side -> (x, y) of each footstep standing: under the hip
    sole: dict            # side -> (4, 2) sole corners in the footstep frame
    arm_swing: dict       # side -> (idx_q, sign of forward swing)
    elbow: dict           # side -> (idx_q, sign of bending)
    thigh_m: float
    shank_m: float
    knee_deg: float       # knee bend with the ankle under the hip, for planned walks
    leg_m: np.ndarray     # (2,) hip to ankle with the knee straight
    swing_pitch_deg: float   # toes-down pitch of a swinging foot at mid-swing, for planned walks
    step_m: float | None = None   # the default step of planned walks (robots; None: from the legs)
    trunk: tuple | None = None    # (idx_q, sign) of the joint that leans the trunk forward, if any
    trunk_lateral: tuple | None = None   # (idx_q, sign) of the one that bends it to the right
    heel_off_deg: float = 0.0     # on stairs, how far the trailing heel rises before the foot swings


def _subtree(model, j: int) -> list[int]:
    out = []
    for c in range(j + 1, model.njoints):
        if model.parents[c] == j:
            out += [c] + _subtree(model, c)
    return out


def _legs(model, templates: tuple) -> Legs:
    ids = []
    for side in sides.LETTERS:
        names = [t.format(s=side) for t in templates]
        chain = [model.getJointId(n) for n in names]
        missing = [n for n, j in zip(names, chain) if j >= model.njoints]
        if missing:
            raise ValueError(f"model {model.name} has no leg joint(s) {missing}")
        if len(chain) != CHAIN or model.parents[chain[0]] != 1 or any(model.parents[b] != a for a, b in zip(chain, chain[1:])):
            raise ValueError(f"leg {names} of {model.name} is not a chain of {CHAIN} joints from the floating base")
        ids.append(chain + _subtree(model, chain[-1]))
    if len(ids[0]) != len(ids[1]):
        raise ValueError(f"the legs of {model.name} differ below the ankle")
    ids = np.array(ids)
    pos = {int(j): i for i, j in enumerate(ids[0])}
    parent = np.array([pos.get(int(model.parents[int(j)]), -1) for j in ids[0]])
    axis = np.array([[human.joint_axis(model.joints[int(j)]) for j in row] for row in ids])
    K = np.zeros(axis.shape + (3,))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = axis[..., 2], -axis[..., 1], axis[..., 0]
    iq = np.array([[model.joints[int(j)].idx_q for j in row] for row in ids])
    M = np.array([[model.jointPlacements[int(j)].homogeneous for j in row] for row in ids])
    return Legs(ids, parent, iq, M,
                axis, K, K @ K, model.lowerPositionLimit[iq[:, :CHAIN]], model.upperPositionLimit[iq[:, :CHAIN]],
                np.array([[model.inertias[int(j)].mass for j in row] for row in ids]),
                np.array([[model.inertias[int(j)].lever for j in row] for row in ids]),
                np.array([[model.inertias[int(j)].inertia for j in row] for row in ids]),
                np.all(np.abs(M[:, :, :3, :3] - np.eye(3)) < 1e-15, axis=(0, 2, 3)), *_coordinate_axes(axis),
                tuple(tuple(np.flatnonzero(np.any(M[:, i, :3, 3] != 0, axis=0))) for i in range(len(parent))))


def _coordinate_axes(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = np.abs(axis).argmax(axis=-1)                     # (2, k)
    unit = np.isclose(np.abs(axis).max(axis=-1), 1.0)
    same = (k[0] == k[1]) & unit.all(axis=0)
    sign = np.sign(np.take_along_axis(axis, k[..., None], -1)[..., 0])
    return np.where(same, k[0], -1), np.where(same[None], sign, 1.0)


def _qi(model, name: str) -> int:
    j = model.getJointId(name)
    if j >= model.njoints:
        raise ValueError(f"model {model.name} has no joint {name}")
    return model.joints[j].idx_q


def make(model, legs: tuple, base_R: np.ndarray, half_width_m: float, arm_swing: tuple, elbow: tuple,
         knee_deg: float, swing_pitch_deg: float) -> Biped:
    """The biped of a model.

    The model stands with zero joint angles, its base turned ``base_R`` and raised so that the
    lowest of its sole points (frames ``foot_<s>_heel``, ``foot_<s>_toe``) is on z = 0; each
    footstep frame lies under its ankle, facing +x.

    Parameters
    ----------
    model : pinocchio.Model
        The model, with a floating base and the sole point frames.
    legs : tuple of str
        Leg joint name templates ({s} = l, r), the CHAIN joints from the base to the ankle.
    base_R : (3, 3) ndarray
        The base orientation standing (rotation matrix).
    half_width_m : float
        The sole's half width, m.
    arm_swing : tuple of (str, float)
        (Arm swing joint name template, sign of forward swing).
    elbow : tuple of (str, float)
        (Elbow joint name template, sign of bending).
    knee_deg : float
        The knee bend of planned walks, degrees.
    swing_pitch_deg : float
        The swinging foot's toes-down pitch of planned walks, degrees.

    Returns
    -------
    Biped
        The model's biped.

    Raises
    ------
    ValueError
        If the model lacks a leg, arm swing or elbow joint, a leg is not a chain of CHAIN
        revolute joints from the floating base, or the legs differ below the ankle.
    """
    import pinocchio as pin
    q = pin.neutral(model)
    q[3:7] = _quat(base_R[None])[0]
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    pts = {s: [data.oMf[model.getFrameId(f"foot_{s}_{w}")].translation.copy() for w in ("heel", "toe")]
           for s in sides.LETTERS}
    q[2] = -min(p[2] for s in sides.LETTERS for p in pts[s])
    pin.framesForwardKinematics(model, data, q)
    built = _legs(model, legs)
    ankle_in_step, at_stand, sole = {}, {}, {}
    for k, s in enumerate(sides.LETTERS):
        heel, toe = (data.oMf[model.getFrameId(f"foot_{s}_{w}")].translation.copy() for w in ("heel", "toe"))
        A = data.oMi[int(built.joints[k, CHAIN - 1])].homogeneous
        F = np.eye(4)
        F[:2, 3] = A[:2, 3]       # the footstep frame: under the ankle, facing +x
        ankle_in_step[s] = np.linalg.solve(F, A)
        at_stand[s] = data.oMi[int(built.joints[k, 0])].translation[:2].copy()   # feet under the hips
        hx, tx = heel[0] - A[0, 3], toe[0] - A[0, 3]
        sole[s] = np.array([[hx, -half_width_m], [tx, -half_width_m], [tx, half_width_m], [hx, half_width_m]])
    thigh = float(np.linalg.norm(built.M[0, 3, :3, 3]))
    shank = float(np.linalg.norm(built.M[0, 4, :3, 3]))
    legs_len = np.array([np.linalg.norm(data.oMi[int(built.joints[k, CHAIN - 1])].translation
                                         - data.oMi[int(built.joints[k, 0])].translation) for k in range(2)])
    return Biped(model, built, base_R, q, ankle_in_step, at_stand, sole,
                 {s: (_qi(model, arm_swing[0].format(s=s)), float(arm_swing[1])) for s in sides.LETTERS},
                 {s: (_qi(model, elbow[0].format(s=s)), float(elbow[1])) for s in sides.LETTERS}, thigh, shank, knee_deg, legs_len,
                 swing_pitch_deg)


@timing.timed("model")
def of_human(model) -> Biped:
    """The digital human's biped (schema/digital_human.toml).

    Its legs are HUMAN_LEGS, its knee bend, swing pitch and heel rise on stairs HUMAN_KNEE_DEG,
    HUMAN_SWING_PITCH_DEG and HUMAN_HEEL_OFF_DEG; where the model has a lumbar joint, its flexion
    and lateral bending lean and bend the trunk.

    Parameters
    ----------
    model : pinocchio.Model
        The digital human's model.

    Returns
    -------
    Biped
        The digital human's biped.
    """
    out = make(model, HUMAN_LEGS, human.R_STAND, inverse_dynamics.FOOT_HALF_WIDTH_M,
               ("shoulder_{s}_flexion", 1.0), ("elbow_{s}_flexion", 1.0), HUMAN_KNEE_DEG,
               HUMAN_SWING_PITCH_DEG)
    out.heel_off_deg = HUMAN_HEEL_OFF_DEG
    if model.existJointName("lumbar_flexion"):
        out.trunk = (_qi(model, "lumbar_flexion"), 1.0)
        out.trunk_lateral = (_qi(model, "lumbar_lateral_bending"), 1.0)
    return out


@timing.timed("model")
def of_robot(model, params: dict) -> Biped:
    """A robot's biped from its parameters' [biped] section (schema/robots/<name>.toml).

    Parameters
    ----------
    model : pinocchio.Model
        The robot's model.
    params : dict
        The robot's parameters: ``[robot]`` ``foot_half_width_m`` (m) and ``[biped]`` ``legs``,
        ``arm_swing``, ``elbow``, ``knee_deg`` (degrees) and optionally ``swing_pitch_deg``
        (degrees, default 0) and ``step_m`` (m), as in :func:`make` and :class:`Biped`.

    Returns
    -------
    Biped
        The robot's biped.
    """
    b = params["biped"]
    out = make(model, tuple(b["legs"]), np.eye(3), params["robot"]["foot_half_width_m"],
                tuple(b["arm_swing"]), tuple(b["elbow"]), float(b["knee_deg"]),
                float(b.get("swing_pitch_deg", 0.0)))
    out.step_m = b.get("step_m")
    return out


def _quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_quat()      # x, y, z, w: Pinocchio's order


def base_rotations(Q: np.ndarray) -> np.ndarray:
    """The floating base's rotation in configurations Q.

    Parameters
    ----------
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).

    Returns
    -------
    (n, 3, 3) ndarray
        The floating base's rotation matrices.
    """
    from scipy.spatial.transform import Rotation
    return Rotation.from_quat(Q[:, 3:7]).as_matrix()


_PLANE = ((1, 2), (2, 0), (0, 1))   # the columns a rotation about x, y, z mixes


def legs_fk(legs: Legs, base_R: np.ndarray, base_p: np.ndarray, q: np.ndarray, upto: int | None = None):
    """Forward kinematics of the legs' joint frames for many base poses and angles at once.

    Rotation, origin and world axis of the legs' joint frames (the first ``upto``) for base poses
    (n, 3, 3), (n, 3) and angles q (2, n, k).

    Parameters
    ----------
    legs : Legs
        The legs.
    base_R : (n, 3, 3) ndarray
        Base rotations (n may be 1 for one pose).
    base_p : (n, 3) ndarray
        Base positions, m.
    q : (2, n, k) ndarray
        The legs' joint angles, rad (at least the first ``upto``).
    upto : int or None, optional
        How many of each leg's first joint frames to compute (None: all k).

    Returns
    -------
    R : (2, n, k, 3, 3) ndarray
        World rotation of each joint frame (k: ``upto`` if given).
    p : (2, n, k, 3) ndarray
        World origin of each joint frame, m.
    w : (2, n, k, 3) ndarray
        World unit axis of each joint.
    """
    k = legs.parent.size if upto is None else upto
    two, n = q.shape[:2]
    R = np.empty((two, n, k, 3, 3))
    p = np.empty((two, n, k, 3))
    ss_all, c = legs.sign[:, None, :k] * np.sin(q[..., :k]), np.cos(q[..., :k])
    # small stacked matrix products are slow in numpy; columns times scalars are not
    for i in range(k):
        a = legs.parent[i]
        Ra, pa = (base_R[None], base_p[None]) if a < 0 else (R[:, :, a], p[:, :, a])
        pi = p[:, :, i]
        pi[...] = pa
        for j in legs.offset_axes[i]:
            pi += legs.M[:, i, j, 3][:, None, None] * Ra[..., :, j]
        if legs.plain[i]:
            Rb = Ra
        else:
            M = legs.M[:, i, :3, :3]
            Rb = np.stack([sum(M[:, m, col][:, None, None] * Ra[..., :, m] for m in range(3)) for col in range(3)], -1)
        ax = legs.coord[i]
        Ri = R[:, :, i]
        if ax >= 0:     # about a coordinate axis (+-): that column kept, the other two mixed
            j1, j2 = _PLANE[ax]
            ss, cc = ss_all[:, :, i, None], c[:, :, i, None]
            Ri[..., :, ax] = Rb[..., :, ax]
            Ri[..., :, j1] = cc * Rb[..., :, j1] + ss * Rb[..., :, j2]
            Ri[..., :, j2] = cc * Rb[..., :, j2] - ss * Rb[..., :, j1]
        else:
            Ri[...] = Rb + Rb @ (np.sin(q[:, :, i, None, None]) * legs.K[:, None, i]
                                 + (1.0 - c[:, :, i, None, None]) * legs.K2[:, None, i])
    # each joint's axis, fixed in its own frame
    coord = legs.coord[:k]
    if np.all(coord >= 0):
        w = np.moveaxis(R[:, :, np.arange(k), :, coord], 0, 2) * legs.sign[:, None, :k, None]
    else:
        w = np.einsum("snkij,skj->snki", R, legs.axis[:, :k])
    return R, p, w


def rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices (angles below pi).

    Parameters
    ----------
    R : (..., 3, 3) ndarray
        Rotation matrices, of angles below pi.

    Returns
    -------
    (..., 3) ndarray
        Rotation vectors (axis times angle), rad.
    """
    c = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    th = np.arccos(c)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    small = th < 1e-6
    f = np.where(small, 0.5 + th * th / 12.0, th / (2.0 * np.sin(np.where(small, 1.0, th))))
    return v * f[..., None]


@dataclass
class LegSolution:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """Both legs solved to their footstep frames over n samples (rad, m).

    The angles, the error left and the kinematics at the solution; k is the number of joints of a
    leg (:class:`Legs`).

    Parameters
    ----------
    q : (2, n, CHAIN) ndarray
        Chain angles, rad.
    error : (2, n) ndarray
        Ankle error left, the larger of m and rad.
    R : (2, n, k, 3, 3) ndarray
        The legs' joint frames' rotations at q (:func:`legs_fk`).
    p : (2, n, k, 3) ndarray
        The legs' joint frames' origins at q (:func:`legs_fk`), m.
    J : (2, n, CHAIN, 6) ndarray
        The ankle's Jacobian at q, a row per joint (linear part m/rad, angular part rad/rad).
    base_p : (n, 3) ndarray
        The base positions solved for, m.
    e : (2, n, 6) ndarray
        The ankle's pose error at q (position m, rotation vector rad).
    """
    q: np.ndarray         # (2, n, CHAIN) chain angles
    error: np.ndarray     # (2, n) ankle error left, the larger of m and rad
    R: np.ndarray         # (2, n, k, 3, 3) the legs' joint frames at q (legs_fk)
    p: np.ndarray
    J: np.ndarray         # (2, n, CHAIN, 6) the ankle's Jacobian at q, a row per joint
    base_p: np.ndarray    # (n, 3) the base positions solved for
    e: np.ndarray         # (2, n, 6) the ankle's pose error at q (position, rotation vector)


def solve_legs(legs: Legs, base_R, base_p, target_R, target_p, q0: np.ndarray, rest: np.ndarray,
               tol: float = 1e-6, max_iter: int = 30, start: LegSolution | None = None,
               limits: tuple | None = None, one_pass: bool = False) -> LegSolution:
    """Chain angles placing each ankle at its target pose, every frame of both legs at once.

    Newton on the geometric Jacobian (damped near a straight knee, DAMPING) projected on the joint
    limits, so that the knee never flips to bend backwards; each step is clipped to 0.5 rad per
    joint, and the iteration stops once the largest ankle error is below ``tol`` or after
    ``max_iter`` steps. The kinematics, error and Jacobian returned are those of the angles
    returned, converged or not.

    Parameters
    ----------
    legs : Legs
        The legs.
    base_R : (n, 3, 3) ndarray
        Base rotations.
    base_p : (n, 3) ndarray
        Base positions, m.
    target_R : (2, n, 3, 3) ndarray
        The ankles' target rotations.
    target_p : (2, n, 3) ndarray
        The ankles' target positions, m.
    q0 : (2, n, CHAIN) ndarray
        Chain angles to start from, rad (unused with ``start``).
    rest : (2, n, k) ndarray
        The legs' angles, rad, of which those below the ankle are kept (the chain's are solved for).
    tol : float, optional
        Convergence threshold on the largest ankle error, the larger of m and rad.
    max_iter : int, optional
        The most Newton steps taken.
    start : LegSolution or None, optional
        The solution for the same targets and base rotations with the base elsewhere; a translated
        base leaves the Jacobian as it was, so its first Newton step (for the base's move and the
        error left there) needs no new kinematics.
    limits : tuple of two (2, n, CHAIN) ndarray or None, optional
        (lower, upper) joint limits of the chain, rad, instead of the model's.
    one_pass : bool, optional
        That first step and one kinematics pass, no more (the stabilizer's inner iterations,
        whose last is redone in full).

    Returns
    -------
    LegSolution
        The chain angles, the ankle error left and the kinematics at those angles.
    """
    q = q0.astype(float).copy()
    lo, hi = limits if limits is not None else (legs.lower[:, None], legs.upper[:, None])
    full = rest.copy()

    def step(J, e):
        """Damped least-squares (Levenberg-Marquardt) step of the chain angles.

        Parameters
        ----------
        J : (2, n, CHAIN, 6) ndarray
            The ankle's Jacobian, a row per joint (linear part m/rad, angular part rad/rad).
        e : (2, n, 6) ndarray
            The ankle's pose error (position m, rotation vector rad).

        Returns
        -------
        (2, n, CHAIN) ndarray
            The change of the chain angles, rad, each clipped to [-0.5, 0.5].
        """
        A = J @ np.swapaxes(J, -1, -2) + DAMPING * np.eye(CHAIN)
        return np.clip(np.linalg.solve(A, J @ e[..., None])[..., 0], -0.5, 0.5)

    if start is not None:
        move = np.concatenate([start.base_p - base_p, np.zeros_like(base_p)], -1)[None]
        q = np.clip(start.q + step(start.J, start.e + move), lo, hi)
    for it in range(max_iter + 1):
        full[..., :CHAIN] = q
        R, p, w = legs_fk(legs, base_R, base_p, full)
        end_R, end_p = R[:, :, CHAIN - 1], p[:, :, CHAIN - 1]
        e = np.concatenate([target_p - end_p, rotvec(target_R @ np.swapaxes(end_R, -1, -2))], axis=-1)
        err = np.abs(e).max(axis=-1)
        J = np.concatenate([zmp.cross(w[:, :, :CHAIN], end_p[:, :, None] - p[:, :, :CHAIN]), w[:, :, :CHAIN]], axis=-1)
        if err.max() < tol or one_pass or it == max_iter:
            break       # the kinematics, error and Jacobian returned are those of q, converged or not
        q = np.clip(q + step(J, e), lo, hi)
    return LegSolution(q, err, R, p, J, base_p.copy(), e)


def other_side(s: str) -> str:
    """The other of sides.LETTERS ("l" <-> "r").

    Parameters
    ----------
    s : str
        A side, "l" or "r".

    Returns
    -------
    str
        The other side.
    """
    return sides.LETTERS[1 - sides.LETTERS.index(s)]


def stances(down: np.ndarray) -> list[tuple[int, int]]:
    """Frame ranges of each run of True in ``down``: a foot's stances.

    Parameters
    ----------
    down : (n,) ndarray of bool
        Whether the foot is down, per frame.

    Returns
    -------
    list of tuple of (int, int)
        [(first, end)) frame ranges (end excluded) of each run of True.
    """
    edges = np.flatnonzero(np.diff(np.concatenate([[0], down.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def step_frames(steps: np.ndarray) -> np.ndarray:
    """Footstep frames of rows x, y, z, yaw (and pitch).

    Parameters
    ----------
    steps : (n, 4) or (n, 5) ndarray
        Rows x, y, z (m), yaw (rad) about the vertical, or (n, 5) with a pitch (rad, toes down +)
        about the frame's own lateral axis (a swinging foot).

    Returns
    -------
    (n, 4, 4) ndarray
        The footstep frames (homogeneous transforms, translation in m).
    """
    c, s = np.cos(steps[:, 3]), np.sin(steps[:, 3])
    F = np.zeros((len(steps), 4, 4))
    F[:, 0, 0], F[:, 0, 1], F[:, 1, 0], F[:, 1, 1] = c, -s, s, c
    F[:, 2, 2] = F[:, 3, 3] = 1.0
    F[:, :3, 3] = steps[:, :3]
    if steps.shape[1] > 4:
        cp, sp = np.cos(steps[:, 4]), np.sin(steps[:, 4])
        P = np.zeros((len(steps), 3, 3))
        P[:, 0, 0], P[:, 0, 2], P[:, 1, 1], P[:, 2, 0], P[:, 2, 2] = cp, sp, 1.0, -sp, cp
        F[:, :3, :3] = F[:, :3, :3] @ P
    return F


def base_rotation(biped: Biped, yaw: np.ndarray) -> np.ndarray:
    """Base orientations: the standing one turned by ``yaw`` about the vertical.

    Parameters
    ----------
    biped : Biped
        The biped, whose ``base_R`` is the standing orientation.
    yaw : (n,) ndarray
        The turn about the vertical, rad.

    Returns
    -------
    (n, 3, 3) ndarray
        The base orientations (rotation matrices).
    """
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.zeros((len(yaw), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    return Rz @ biped.base_R


def bent_guess(biped: Biped, n: int) -> np.ndarray:
    """Chain angles to start Newton from: the knee at mid-range, the rest zero.

    The knee at mid-range of its limits keeps Newton away from the straight-knee singularity.

    Parameters
    ----------
    biped : Biped
        The biped, whose knee limits are used.
    n : int
        The number of samples.

    Returns
    -------
    (2, n, CHAIN) ndarray
        The chain angles, rad.
    """
    q = np.zeros((2, n, CHAIN))
    q[..., 3] = 0.5 * (biped.legs.lower[:, 3] + biped.legs.upper[:, 3])[:, None]
    return q


def leg_angles(biped: Biped, Q: np.ndarray) -> np.ndarray:
    """Each leg's joint angles in configurations Q.

    Parameters
    ----------
    biped : Biped
        The biped.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).

    Returns
    -------
    (2, n, k) ndarray
        Each leg's joint angles (k joints per leg, :class:`Legs`), rad.
    """
    return np.moveaxis(Q[:, biped.legs.idx_q], 1, 0)


def legs_at(biped: Biped, Q: np.ndarray, upto: int | None = None):
    """The legs' forward kinematics (legs_fk) in configurations Q.

    Parameters
    ----------
    biped : Biped
        The biped.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).
    upto : int or None, optional
        How many of each leg's first joint frames to compute (None: all).

    Returns
    -------
    R : (2, n, k, 3, 3) ndarray
        World rotation of each joint frame.
    p : (2, n, k, 3) ndarray
        World origin of each joint frame, m.
    w : (2, n, k, 3) ndarray
        World unit axis of each joint.
    """
    return legs_fk(biped.legs, base_rotations(Q), Q[:, :3], leg_angles(biped, Q), upto=upto)


def footstep_frames(biped: Biped, Q: np.ndarray) -> tuple[np.ndarray, dict]:
    """Base rotations and each foot's footstep frame in configurations Q.

    A foot's footstep frame is the frame ``ankle_in_step`` puts under the ankle where Q has it.

    Parameters
    ----------
    biped : Biped
        The biped.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).

    Returns
    -------
    base_R : (n, 3, 3) ndarray
        The base rotations.
    feet : dict of str to (n, 4, 4) ndarray
        Side -> each foot's footstep frame (homogeneous transforms, translation in m).
    """
    base_R = base_rotations(Q)
    R, p, _ = legs_fk(biped.legs, base_R, Q[:, :3], leg_angles(biped, Q))
    feet = {}
    for k, s in enumerate(sides.LETTERS):
        A = np.zeros((len(Q), 4, 4))
        A[:, :3, :3], A[:, :3, 3], A[:, 3, 3] = R[k, :, CHAIN - 1], p[k, :, CHAIN - 1], 1.0
        feet[s] = A @ np.linalg.inv(biped.ankle_in_step[s])
    return base_R, feet


def leg_targets(biped: Biped, feet: dict, rest: np.ndarray):
    """The ankles' target poses for footstep frames, and the legs' angles in ``rest``.

    Parameters
    ----------
    biped : Biped
        The biped.
    feet : dict of str to (n, 4, 4) ndarray
        Side -> footstep frames (homogeneous transforms, translation in m).
    rest : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).

    Returns
    -------
    target_R : (2, n, 3, 3) ndarray
        The ankles' target rotations.
    target_p : (2, n, 3) ndarray
        The ankles' target positions, m.
    below : (2, n, k) ndarray
        The legs' angles in ``rest``, rad.
    """
    T = np.stack([feet[s] @ biped.ankle_in_step[s] for s in sides.LETTERS])
    below = leg_angles(biped, rest)
    return T[..., :3, :3], T[..., :3, 3], below


def assemble(biped: Biped, base_p: np.ndarray, base_R: np.ndarray | None, rest: np.ndarray, sol: LegSolution) -> np.ndarray:
    """Configurations: ``rest`` with the base pose and the legs' solution.

    Parameters
    ----------
    biped : Biped
        The biped.
    base_p : (n, 3) ndarray
        Base positions, m.
    base_R : (n, 3, 3) ndarray or None
        Base rotations (None: rest's orientation).
    rest : (n, nq) ndarray
        Configurations the other joints are taken from (base position m, base quaternion
        x, y, z, w, joint angles rad).
    sol : LegSolution
        The legs' solution, whose chain angles are set.

    Returns
    -------
    (n, nq) ndarray
        The configurations.
    """
    Q = rest.copy()
    Q[:, :3] = base_p
    if base_R is not None:
        Q[:, 3:7] = _quat(base_R)
    for k in range(2):
        Q[:, biped.legs.idx_q[k, :CHAIN]] = sol.q[k]
    return Q


def configurations_on_feet(biped: Biped, base_p: np.ndarray, base_R: np.ndarray, feet: dict, rest: np.ndarray,
                   start: LegSolution | None = None) -> tuple[np.ndarray, LegSolution]:
    """Configurations with the base at a pose and each ankle on its footstep frame.

    The other joints are taken from ``rest``, whose leg angles are the first guess (all zero: a
    bent knee instead, :func:`bent_guess`).

    Parameters
    ----------
    biped : Biped
        The biped.
    base_p : (n, 3) ndarray
        Base positions, m.
    base_R : (n, 3, 3) ndarray
        Base rotations.
    feet : dict of str to (n, 4, 4) ndarray
        Side -> the footstep frame each ankle is put on, ``feet[side]`` (homogeneous transforms,
        translation in m).
    rest : (n, nq) ndarray
        Configurations the other joints and the first guess of the legs come from (base
        position m, base quaternion x, y, z, w, joint angles rad).
    start : LegSolution or None, optional
        A previous solution with the same rotations, feet and rest (see solve_legs).

    Returns
    -------
    Q : (n, nq) ndarray
        The configurations.
    sol : LegSolution
        The legs' solution (its ``error`` the ankle error left, its frames the legs' kinematics).
    """
    TR, Tp, below = leg_targets(biped, feet, rest)
    guess = below[..., :CHAIN]
    if not np.any(guess):
        guess = bent_guess(biped, len(base_p))
    sol = solve_legs(biped.legs, base_R, base_p, TR, Tp, guess, below, start=start)
    return assemble(biped, base_p, base_R, rest, sol), sol


@dataclass
class Tree:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """The model's revolute joints as arrays, for forward kinematics of many frames at once.

    k is the number of joints below the floating base; the body arrays have one more row, the
    base's, last.

    Parameters
    ----------
    joints : (k,) ndarray of int
        Pinocchio joint ids (2 ... njoints-1), parents before children.
    parent : (k,) ndarray of int
        Position of each joint's parent in ``joints`` (-1: the base).
    idx_q : (k,) ndarray of int
        Index of each joint's angle in the configuration vector (Pinocchio's ``idx_q``).
    M : (k, 4, 4) ndarray
        Placements in the parent joint's frame (homogeneous transforms, translation in m).
    K : (k, 3, 3) ndarray
        Skew matrix of the axis.
    K2 : (k, 3, 3) ndarray
        The square of the skew matrix, ``K @ K`` (Rodrigues' formula).
    mass : (k + 1,) ndarray
        Body masses, the base's last, kg.
    com : (k + 1, 3) ndarray
        Centre of mass in the joint frame, m.
    inertia : (k + 1, 3, 3) ndarray
        Inertia tensor about the centre of mass, joint frame, kg m^2.
    coord : (k,) ndarray of int
        0, 1, 2: an identity placement rotation and an axis +-x, y, z; -1: other.
    sign : (k,) ndarray
        That axis's sign (+1 or -1).
    """
    joints: np.ndarray    # Pinocchio joint ids (2 ... njoints-1), parents before children
    parent: np.ndarray    # position of each joint's parent in ``joints`` (-1: the base)
    idx_q: np.ndarray
    M: np.ndarray         # (k, 4, 4) placements
    K: np.ndarray         # (k, 3, 3) skew matrix of the axis
    K2: np.ndarray
    mass: np.ndarray      # (k + 1,) body masses, the base's last
    com: np.ndarray       # (k + 1, 3) centre of mass in the joint frame
    inertia: np.ndarray   # (k + 1, 3, 3) about the centre of mass, joint frame
    coord: np.ndarray     # (k,) 0, 1, 2: an identity placement rotation and an axis +-x, y, z; -1: other
    sign: np.ndarray      # (k,) that axis's sign


def tree(model) -> Tree:
    """The model's joint tree below the floating base as arrays, for batched kinematics over frames.

    The arrays hold the axes, placements, masses and inertias; every joint below the floating
    base must be revolute.

    Parameters
    ----------
    model : pinocchio.Model
        The model, with a floating base (joint 1).

    Returns
    -------
    Tree
        The joint tree as arrays.

    Raises
    ------
    ValueError
        If a joint below the floating base is not revolute.
    """
    ids = np.arange(2, model.njoints)
    pos = {int(j): i for i, j in enumerate(ids)}
    axes = np.array([human.joint_axis(model.joints[int(j)]) for j in ids])
    K = np.array([[[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]] for u in axes])
    bodies = list(ids) + [1]
    M = np.array([model.jointPlacements[int(j)].homogeneous for j in ids])
    k_ax = np.abs(axes).argmax(axis=1)
    plain = np.all(np.abs(M[:, :3, :3] - np.eye(3)) < 1e-15, axis=(1, 2)) & np.isclose(np.abs(axes).max(axis=1), 1.0)
    return Tree(ids, np.array([pos.get(int(model.parents[int(j)]), -1) for j in ids]),
                np.array([model.joints[int(j)].idx_q for j in ids]), M, K, K @ K,
                np.array([model.inertias[int(j)].mass for j in bodies]),
                np.array([model.inertias[int(j)].lever for j in bodies]),
                np.array([model.inertias[int(j)].inertia for j in bodies]),
                np.where(plain, k_ax, -1), np.sign(axes[np.arange(len(ids)), k_ax]))


def tree_fk(t: Tree, base_R: np.ndarray, base_p: np.ndarray, Q: np.ndarray,
            skip: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World rotation and origin of every joint frame, for base poses and configurations Q.

    Joints in ``skip`` (whole subtrees, by Pinocchio id) are left uncomputed: their rows hold
    arbitrary values.

    Parameters
    ----------
    t : Tree
        The model's joint tree.
    base_R : (n, 3, 3) ndarray
        Base rotations.
    base_p : (n, 3) ndarray
        Base positions, m.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad), of which
        the joint angles are used.
    skip : ndarray of int or None, optional
        Pinocchio ids of the joints to leave uncomputed, whole subtrees (None: none).

    Returns
    -------
    R : (n, k + 1, 3, 3) ndarray
        World rotation of every joint frame, the base last.
    p : (n, k + 1, 3) ndarray
        World origin of every joint frame, the base last, m.
    """
    n, k = len(Q), len(t.joints)
    R = np.empty((n, k + 1, 3, 3))
    p = np.empty((n, k + 1, 3))
    R[:, k], p[:, k] = base_R, base_p
    s, c = np.sin(Q[:, t.idx_q]), np.cos(Q[:, t.idx_q])
    ss_all = t.sign * s
    todo = np.ones(k, bool) if skip is None else ~np.isin(t.joints, skip)
    for i in np.flatnonzero(todo):
        a = t.parent[i]
        Ra = R[:, a]
        p[:, i] = p[:, a] + Ra @ t.M[i, :3, 3]
        ax = t.coord[i]
        if ax >= 0:     # a plain placement about a coordinate axis: mix two columns (as legs_fk)
            j1, j2 = _PLANE[ax]
            ss, cc = ss_all[:, i, None], c[:, i, None]
            R[:, i, :, ax] = Ra[..., :, ax]
            R[:, i, :, j1] = cc * Ra[..., :, j1] + ss * Ra[..., :, j2]
            R[:, i, :, j2] = cc * Ra[..., :, j2] - ss * Ra[..., :, j1]
        else:
            rot = np.eye(3) + s[:, i, None, None] * t.K[i] + (1.0 - c[:, i, None, None]) * t.K2[i]
            R[:, i] = Ra @ (t.M[i, :3, :3] @ rot)
    return R, p


def tree_coms(t: Tree, Q: np.ndarray, skip: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World rotation and centre of mass of every body (tree_fk) in configurations Q.

    Parameters
    ----------
    t : Tree
        The model's joint tree.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).
    skip : ndarray of int or None, optional
        Pinocchio ids of joints (whole subtrees) left uncomputed, as in :func:`tree_fk`.

    Returns
    -------
    R : (n, k + 1, 3, 3) ndarray
        World rotation of every body, the base last.
    com : (n, k + 1, 3) ndarray
        World centre of mass of every body, the base last, m.
    """
    R, p = tree_fk(t, base_rotations(Q), Q[:, :3], Q, skip)
    return R, p + np.einsum("nkij,kj->nki", R, t.com)


def sole_points(b: Biped, Q: np.ndarray) -> dict:
    """The model's sole points in configurations Q, by legs_fk (all frames at once).

    The sole points are the frames ``foot_<side>_heel`` and ``foot_<side>_toe`` on the legs' links.

    Parameters
    ----------
    b : Biped
        The biped.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).

    Returns
    -------
    dict of str to dict of str to (n, 3) ndarray
        Side -> {"heel": (n, 3), "toe": (n, 3)}: world positions of the sole points, m.
    """
    R, p, _ = legs_at(b, Q)
    out = {}
    for k, s in enumerate(sides.LETTERS):
        out[s] = {}
        for w in ("heel", "toe"):
            f = b.model.frames[b.model.getFrameId(f"foot_{s}_{w}")]
            i = int(np.flatnonzero(b.legs.joints[k] == f.parentJoint)[0])
            M = f.placement.homogeneous
            out[s][w] = p[k, :, i] + R[k, :, i] @ M[:3, 3]
    return out
