"""Marker-driven inverse kinematics of the digital human: per frame, the configuration q that
minimises sum_m w_m |x_m(q) - y_m|^2 over the markers seen in that frame (the global
optimisation of OpenSim's InverseKinematicsTool; Lu & O'Connor 1999), solved by damped
Gauss-Newton (Levenberg-Marquardt) on Pinocchio's kinematics and joint Jacobians, warm-started
from the previous frame, a joint angle on its bound held there while the steps push past it.

Pure: a Pinocchio model with ``marker_<label>`` frames (``human.build_model``) and arrays in,
arrays out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# LAPACK's Cholesky directly, bound once: these 35 x 35 solves run several times a frame, and an
# import inside them cost 1.4 us a call (about 4 % of a frame)
from scipy.linalg.lapack import dpotrf, dpotrs

# the rows [I, -[p]x] of each marker's 3 x 6 map from a spatial velocity to its own, flattened:
# where the ones go, and which of p's coordinates fills each cross-product cell, with its sign
_ONES = np.array([0, 7, 14])
_CROSS = np.array([4, 5, 9, 11, 15, 16])
_CROSS_OF = np.array([2, 1, 2, 0, 1, 0])
_CROSS_SIGN = np.array([1.0, -1.0, -1.0, 1.0, 1.0, -1.0])


@dataclass(frozen=True)
class MarkerModel:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """Where each marker sits on the model.

    Its joint, its offset in that joint's frame and the DOFs that move it, for M markers.

    Parameters
    ----------
    labels : list of str
        The markers' labels.
    joint : (M,) ndarray of int
        Parent joint index of each marker frame.
    offset : (M, 3) ndarray
        Each marker in its joint's frame, m.
    support : (M, nv) bool ndarray
        The DOFs that move each marker.
    segment : list of str
        The segment (body frame) each marker rides on.
    joints : tuple of int, default ()
        The distinct joints markers ride on.
    slot : (M,) ndarray of int, optional
        Index of each marker's joint in ``joints``.
    plan : tuple, default ()
        Per anatomical joint, what ``initial_pose`` needs (see ``_plan``): first joint id, last
        joint id, parent id, placement, Euler sequence and its DOFs (idx_q, sign, lower, upper).
    mask : (3M, nv) ndarray, optional
        ``support`` per coordinate row, as floats.
    """
    labels: list
    joint: np.ndarray        # (M,) parent joint index of each marker frame
    offset: np.ndarray       # (M, 3) marker in its joint's frame
    support: np.ndarray      # (M, nv) bool: DOFs that move the marker
    segment: list            # segment (body frame) each marker rides on
    joints: tuple = ()       # the distinct joints markers ride on
    slot: np.ndarray = None  # (M,) index of each marker's joint in ``joints``
    plan: tuple = ()         # per anatomical joint, what initial_pose needs (see _plan)
    mask: np.ndarray = None  # (3M, nv) float: ``support`` per coordinate row


def marker_model(model, labels: list[str]) -> MarkerModel:
    """The model's markers among ``labels`` (labels without a ``marker_`` frame are left out).

    Parameters
    ----------
    model : pinocchio.Model
        The digital human's model, with ``marker_<label>`` frames (human.build_model).
    labels : list of str
        Marker labels, in the order kept.

    Returns
    -------
    MarkerModel
        Where each of the model's markers among ``labels`` sits.
    """
    import pinocchio as pin
    # a joint's segment is the first body frame it carries (its child link, before markers)
    body_of = {}
    for f in model.frames:
        if f.type == pin.FrameType.BODY and f.parentJoint not in body_of:
            body_of[f.parentJoint] = f.name
    keep, joints, offsets, segs = [], [], [], []
    for lab in labels:
        name = f"marker_{lab}"
        if not model.existFrame(name):
            continue
        fr = model.frames[model.getFrameId(name)]
        keep.append(lab)
        joints.append(fr.parentJoint)
        offsets.append(np.asarray(fr.placement.translation))
        segs.append(body_of.get(fr.parentJoint, ""))
    support = np.zeros((len(keep), model.nv), dtype=bool)
    for k, j in enumerate(joints):
        for a in model.supports[j]:
            if a > 0:
                jm = model.joints[a]
                support[k, jm.idx_v:jm.idx_v + jm.nv] = True
    uj = tuple(sorted(set(joints)))
    slot = np.array([uj.index(j) for j in joints], dtype=int)
    return MarkerModel(keep, np.array(joints, dtype=int), np.array(offsets).reshape(-1, 3), support, segs, uj, slot,
                       _plan(model), np.repeat(support, 3, axis=0).astype(float))


def _plan(model) -> tuple:
    """(first joint id, last joint id, parent id, placement, Euler sequence, [(idx_q, sign, lo, hi)])
    for each joint of the definition present in the model, parents first."""
    from pipeline.body.human import load_definition
    lo, hi = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
    out = []
    for j in load_definition().joints.values():
        names = [d.name for d in j.dofs]
        if not all(model.existJointName(n) for n in names):
            continue
        ids = [model.getJointId(n) for n in names]
        axes = ["XYZ"[int(np.argmax(np.abs(d.axis)))] for d in j.dofs]
        seq = "".join(axes + [a for a in "XYZ" if a not in axes])
        dofs = [(model.idx_qs[i], float(np.sign(d.axis[int(np.argmax(np.abs(d.axis)))])), lo[model.idx_qs[i]],
                 hi[model.idx_qs[i]]) for d, i in zip(j.dofs, ids)]
        out.append((ids[0], ids[-1], model.parents[ids[0]], model.jointPlacements[ids[0]], seq, dofs))
    return tuple(out)


def positions_and_jacobian(model, data, mm: MarkerModel, q: np.ndarray, jac: bool = True,
                           p: np.ndarray | None = None):
    """World marker positions and their Jacobians at a configuration.

    Parameters
    ----------
    model : pinocchio.Model
        The model.
    data : pinocchio.Data
        Its data, updated in place (kinematics, and joint Jacobians with ``jac``, at q).
    mm : MarkerModel
        The markers.
    q : (nq,) ndarray
        The configuration: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    jac : bool, default True
        Whether to compute the Jacobians.
    p : (M, 3) ndarray, optional
        The positions at q, already known (then not recomputed), m.

    Returns
    -------
    p : (M, 3) ndarray
        The markers' positions in the world (lab) frame, m.
    J : (M, 3, nv) ndarray or None
        Their Jacobians: world velocity of each marker per unit of each velocity DOF (m/m for the
        base's translation, m/rad for rotations); None without ``jac``.
    """
    import pinocchio as pin
    if jac:
        pin.computeJointJacobians(model, data, q)      # also places every joint
    else:
        pin.forwardKinematics(model, data, q)
    if p is None:
        oMi = data.oMi.tolist()        # one conversion: indexing data.oMi converts per call
        T = np.array([oMi[j].homogeneous for j in mm.joints])[mm.slot]     # the markers' joints only
        p = np.einsum("mij,mj->mi", T[:, :3, :3], mm.offset) + T[:, :3, 3]
    if not jac:
        return p, None
    # velocity of a point p fixed to the body: v0 + w x p = [I, -[p]x] (v0, w), from the
    # world-frame spatial Jacobian; one product for every marker
    S = _identity_rows(len(p)).copy()
    S[:, _CROSS] = p[:, _CROSS_OF] * _CROSS_SIGN
    J = S.reshape(-1, 6) @ data.J
    J *= mm.mask
    return p, J.reshape(len(p), 3, -1)


@lru_cache(maxsize=8)
def _identity_rows(n: int) -> np.ndarray:
    """(n, 18) of n markers: each row the 3 x 6 map [I, 0] from a spatial velocity (m/s, rad/s)
    to the marker's velocity (m/s), flattened; the cross-product cells are filled per call."""
    S = np.zeros((n, 18))
    S[:, _ONES] = 1.0
    S.flags.writeable = False          # shared: a caller copies it
    return S


def kabsch(local: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation that best carry points from a local frame to where they are seen.

    world ~ R local + t, least squares (Kabsch 1976), for one frame or for n frames at once.

    Parameters
    ----------
    local : (k, 3) ndarray
        The points in their local frame, m.
    world : (k, 3) or (n, k, 3) ndarray
        Where they are seen, in one frame or in n frames, m.

    Returns
    -------
    R : (3, 3) or (n, 3, 3) ndarray
        The rotation(s), local to world.
    t : (3,) or (n, 3) ndarray
        The translation(s), m.

    References
    ----------
    .. [1] Kabsch (1976).
    """
    cl, cw = local.mean(axis=0), world.mean(axis=-2)
    H = np.einsum("ki,...kj->...ij", local - cl, world - cw[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    D = np.ones(H.shape[:-1])
    D[..., 2] = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    R = np.swapaxes(Vt, -1, -2) @ (D[..., :, None] * np.swapaxes(U, -1, -2))
    return R, cw - R @ cl


def euler_intrinsic(R: np.ndarray, seq: str) -> np.ndarray:
    """Angles (a, b, c) with R = R_i(a) R_j(b) R_k(c) for a sequence of three distinct axes.

    Tait-Bryan angles, intrinsic.

    Parameters
    ----------
    R : (3, 3) ndarray
        The rotation.
    seq : str
        The axes i, j, k, three distinct of "X", "Y", "Z", e.g. ``"ZXY"``.

    Returns
    -------
    (3,) ndarray
        The angles (a, b, c), rad; b in [-pi/2, pi/2].
    """
    i, j, k = ("XYZ".index(c) for c in seq)
    e = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    b = np.arcsin(np.clip(e * R[i, k], -1.0, 1.0))
    a = np.arctan2(-e * R[j, k], R[k, k])
    c = np.arctan2(-e * R[i, j], R[i, i])
    return np.array([a, b, c])


def initial_pose(model, mm: MarkerModel, targets: np.ndarray) -> np.ndarray:
    """A starting configuration for a frame with no warm start, segment by segment from the pelvis down.

    The pelvis is placed on its markers (Kabsch), then each joint turned so its child's markers
    line up (orthogonal Procrustes about the joint centre, Euler angles in the joint's DOF
    order, clipped to its limits). Segments with fewer than two seen markers stay neutral; with
    fewer than three pelvis markers seen, the whole configuration is neutral.

    Parameters
    ----------
    model : pinocchio.Model
        The model.
    mm : MarkerModel
        The markers.
    targets : (M, 3) ndarray
        The markers' lab positions in the frame, m; NaN where unseen.

    Returns
    -------
    (nq,) ndarray
        The configuration: base position (m), base quaternion (x, y, z, w), joint angles (rad).

    References
    ----------
    .. [1] Kabsch (1976).
    """
    import pinocchio as pin
    q = pin.neutral(model)
    seen = np.isfinite(targets).all(axis=1)
    on_pelvis = np.array([s == "pelvis" for s in mm.segment]) & seen
    if on_pelvis.sum() < 3:
        return q
    R, t = kabsch(mm.offset[on_pelvis], targets[on_pelvis])
    q[:3], q[3:7] = t, pin.Quaternion(R).coeffs()
    data = model.createData()
    for first, last, parent, placement, seq, dofs in mm.plan:
        ks = np.flatnonzero((mm.joint == last) & seen)
        if len(ks) < 2:
            continue
        pin.forwardKinematics(model, data, q)
        oMj = data.oMi[parent] * placement
        Rc, _ = kabsch(np.vstack([mm.offset[ks], np.zeros(3)]), np.vstack([targets[ks], oMj.translation]))
        angles = euler_intrinsic(oMj.rotation.T @ Rc, seq)
        for (iq, sign, lo, hi), a in zip(dofs, angles):
            q[iq] = min(max(a * sign, lo), hi)
    return q


STEP_FLOOR = 3e-5   # added to every DOF's stiffness in a step (``_factor``): m^2/rad^2, m^2/m^2 for the base's position


def _factor(A: np.ndarray, lam: float) -> np.ndarray:
    """Cholesky factor of A + lam diag(A) + (lam + STEP_FLOOR) I: Marquardt's scaling, with a
    floor added for DOFs the markers hardly move (LAPACK directly: these 35 x 35 solves run per
    frame).

    The floor shortens the steps, not the minimum (a step there is 0 whatever the floor), but
    the stop tests read the shortened step: along a DOF whose stiffness is under the floor's
    order a frame's steps stay small and end soon, so the DOF stays near where the sweep had it.
    On OpenSim's gait2354 walk, whose one fitted head marker sits near the neck's axis (its
    rotation's stiffness 1.6e-5 against a median of 0.55; the base's position's is about 60),
    the neck's rotation swung from bound to bound (160 deg) in single steps without it."""
    D = A.copy()
    d = D.reshape(-1)[::len(D) + 1]        # a view of the diagonal
    d += lam * (d + 1.0) + STEP_FLOOR
    c, info = dpotrf(D, lower=1, clean=0, overwrite_a=1)
    if info != 0:
        raise np.linalg.LinAlgError("IK normal equations are not positive definite")
    return c


def _normal_factor(Jf: np.ndarray, root_w: np.ndarray, mu: np.ndarray, lam: float) -> np.ndarray:
    """``_factor`` of the normal equations J^T W J + diag(mu) of the (3M, nv) Jacobian ``Jf``,
    the weights' square roots ``root_w`` (3M, 1) and the priors ``mu`` (nv,)."""
    Jw = Jf * root_w
    A = Jw.T @ Jw                  # one operand twice: numpy's symmetric product (BLAS syrk)
    A.reshape(-1)[::len(mu) + 1] += mu
    return _factor(A, lam)


def _tried(model, data, mm: MarkerModel, q: np.ndarray, dq: np.ndarray, y: np.ndarray, w: np.ndarray,
           mu_q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple:
    """(q', p', r', cost'): the step ``dq`` from ``q``, its joint angles clipped to their
    bounds ``lo``, ``hi``, and its markers' positions (M, 3), residuals (3M,) and cost against ``y``."""
    import pinocchio as pin
    qn = pin.integrate(model, q, dq)
    np.minimum(np.maximum(qn[7:], lo, out=qn[7:]), hi, out=qn[7:])
    pn = positions_and_jacobian(model, data, mm, qn, jac=False)[0]
    rn = (y - pn).ravel()
    return qn, pn, rn, float(rn @ (w * rn) + (mu_q * qn[7:]) @ qn[7:])


def _turns_little(q_joints: np.ndarray, dq: np.ndarray, lo: np.ndarray, hi: np.ndarray, angle_tol: float) -> bool:
    """Whether the step ``dq`` from the joint angles ``q_joints``, clipped to their bounds ``lo``,
    ``hi``, turns every joint by less than ``angle_tol`` rad (0: no limit, the gain alone decides).
    The base's six DOFs are not counted: the markers see the pelvis well."""
    if not angle_tol:
        return True
    turn = np.minimum(np.maximum(q_joints + dq[6:], lo), hi) - q_joints
    return float(np.abs(turn).max(initial=0.0)) < angle_tol


def _step(factor: np.ndarray, g: np.ndarray, q_joints: np.ndarray, lo: np.ndarray, hi: np.ndarray, cache: dict,
          hold_bounds: bool) -> np.ndarray:
    """The step on ``factor`` for the right-hand side ``g``: with its angles at their bounds held
    there (``held_at_bounds``) or free."""
    free = _solve(factor, g)
    return held_at_bounds(factor, g, free, q_joints, lo, hi, cache) if hold_bounds else free


def _solve(c: np.ndarray, g: np.ndarray) -> np.ndarray:
    return dpotrs(c, g, lower=1)[0]


def held_at_bounds(factor: np.ndarray, g: np.ndarray, dq: np.ndarray, q_joints: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray, cache: dict | None = None) -> np.ndarray:
    """A Gauss-Newton step with every joint angle that sits at a bound and that the step would
    push past it held there, the other DOFs' step solved again without it (an active set).

    Clipping the step instead leaves the other DOFs moving as if that angle had moved too. On the
    shipped stair descent, whose left ankle sits at its dorsiflexion bound (35 deg) in 90 frames,
    a frame's solve then crept (200 iterations took its inversion from 9.5 to 7.6 deg), the sweep
    lagged the moving minimum into another basin, and OpenSim's IK, which holds bounds, differed
    by 4.5 deg RMS there. The held step is the free step less its projection (a Lagrange
    multiplier per held angle) on the system already factored: k solves and a k x k factor for k
    angles held, not a new factorisation. Holds are added while a step pushes past a bound and let
    go while a multiplier pulls inward (a primal active set on the step's quadratic model, the
    bounds as its constraints). A step no bound stops is returned as it is.

    Parameters
    ----------
    factor : (nv, nv) ndarray
        Cholesky factor (``_factor``) of the damped normal equations (m^2 per unit of each DOF
        squared).
    g : (nv,) ndarray
        The right-hand side, J^T W r less the prior's pull (m^2 per unit of each DOF).
    dq : (nv,) ndarray
        The step solved with no angle held: base (m, rad), then joint angles (rad).
    q_joints : (nv - 6,) ndarray
        The joint angles the step starts from, rad.
    lo, hi : (nv - 6,) ndarray
        Their bounds, rad.
    cache : dict, optional
        Filled here with what each set of held angles needs of ``factor``, for the next step
        on the same factor (a frame's held-Jacobian steps share it): empty it with a new one.

    Returns
    -------
    (nv,) ndarray
        The step, 0 for every angle held.
    """
    on = np.nonzero((q_joints <= lo) | (q_joints >= hi))[0]
    if not on.size:
        return dq
    # the few angles on a bound in Python: a frame's steps call this a few times (measured:
    # numpy's calls on arrays of one or two were most of its time)
    bounded = [(6 + j, bool(q_joints[j] <= lo[j])) for j in on.tolist()]      # (DOF, on its lower bound)
    free, held, mult = dq, [], []
    for _ in range(4 * len(bounded)):      # holds added and let go until no step pushes out and no hold pulls in
        out = [i for i, low in bounded if i not in held and (dq[i] < 0 if low else dq[i] > 0)]
        if out:
            held = sorted(held + out)
        elif not held:
            return dq
        else:
            # a held angle whose multiplier says the model would move it inward is let go, the
            # largest such pull first: the minimum of the step's quadratic model within the bounds
            low = dict(bounded)
            pull = [m if low[i] else -m for i, m in zip(held, mult.tolist())]    # > 0: holding it costs the model
            if max(pull) <= 0:
                return dq
            held.pop(int(np.argmax(pull)))
            if not held:
                dq = free
                continue
        step = _held_step(factor, free, held, cache)
        if step is None:          # E^T A^-1 E not positive definite (rounding): the step clipped
            return free
        dq, mult = step
    return dq


def _held_step(factor: np.ndarray, free: np.ndarray, held: list, cache: dict | None):
    """(step, multipliers of the held DOFs ``held``, sorted) of ``held_at_bounds``, or None."""
    key = tuple(held)
    if len(held) == 1:
        # one angle held (a wrist or an ankle on its bound, the common case): scalars, not
        # LAPACK calls on 1 x 1 arrays
        h = held[0]
        z = cache.get(key) if cache is not None else None
        if z is None:
            e = np.zeros(len(free))
            e[h] = 1.0
            z = _solve(factor, e)                   # A^-1 e_h; e_h^T A^-1 e_h > 0
            if not z[h] > 0:
                return None
            if cache is not None:
                cache[key] = z
        m = float(free[h]) / float(z[h])
        dq = free - z * m
        dq[h] = 0.0
        return dq, np.array([m])
    Z, S = cache.get(key, (None, None)) if cache is not None else (None, None)
    if Z is None:
        E = np.zeros((len(free), len(held)))
        E[held, range(len(held))] = 1.0
        Z = _solve(factor, E)                       # A^-1 E; E^T A^-1 E is positive definite
        S, info = dpotrf(Z[held], lower=1, clean=0)
        if info != 0:
            return None
        if cache is not None:
            cache[key] = (Z, S)
    mult = _solve(S, free[held])
    dq = free - Z @ mult
    dq[held] = 0.0
    return dq, mult


def solve_frame(model, data, mm: MarkerModel, target: np.ndarray, q: np.ndarray, weights: np.ndarray,
                max_iter: int = 10, tol: float = 1e-5, damping: float = 1e-6, at_q=None, rel_tol: float = 1e-3,
                prior: np.ndarray | None = None, hold_bounds: bool = True, angle_tol: float = 5e-3):
    """Solve one frame's inverse kinematics: the q minimising sum_m w_m |x_m(q) - y_m|^2.

    NaN targets are dropped. The first step is made with the Jacobian held from the frame
    before (``at_q``; the chord method: no Jacobian made at the start, a warm start is close
    enough). Every step lands with the Jacobian at its new q made (the next step's gradient, or
    the next frame's to hold). The factor held then serves only to test whether the step from
    that gradient is small enough to end the frame; where it is not, the steps are Gauss-Newton
    proper, and Levenberg-Marquardt once a step fails. Joint angles are clipped to the model's
    limits after each step. The frame ends only on a step made with the gradient at q: a held
    Jacobian's steps shrink toward where its own gradient vanishes, which lies off the minimum
    along a DOF the markers hardly see (a hip's rotation, a knee; up to 1.5 deg off on Plug-in
    Gait's walks when frames ended there).

    Parameters
    ----------
    model : pinocchio.Model
        The model.
    data : pinocchio.Data
        Its data (work space).
    mm : MarkerModel
        The markers.
    target : (M, 3) ndarray
        The markers' lab positions in the frame, m; NaN where unseen.
    q : (nq,) ndarray
        The starting configuration: base position (m), base quaternion (x, y, z, w), joint
        angles (rad).
    weights : (M,) ndarray
        Each marker's weight in the cost (dimensionless; 0: not fitted).
    max_iter : int, default 10
        Most iterations.
    tol : float, default 1e-5
        Norm of a step (m and rad) under which the frame is done.
    damping : float, default 1e-6
        Starting Levenberg-Marquardt term lambda (dimensionless; Marquardt's scaling,
        A + lambda (diag(A) + I) + STEP_FLOOR I).
    at_q : tuple of ndarray, optional
        Positions (M, 3) m at q and a Jacobian (M, 3, nv) to hold for the first step: the
        previous frame's, at its q. Default: both made at q.
    rel_tol : float, default 1e-3
        A step whose gain in cost (predicted, or actual), or whose loss when it fails, is under
        this fraction of the cost ends the frame (dimensionless), if it turns no joint by over
        ``angle_tol``.
    prior : (nv,) ndarray, optional
        m^2/rad^2: a pull of each joint angle toward zero added to the cost, so a DOF the markers
        hardly see (a foot's inversion about its heel-toe line) stays put instead of soaking up
        what the others cannot fit. Default: none.
    hold_bounds : bool, default True
        Whether a joint angle at a bound that a step would push past it is held there
        (``held_at_bounds``), or the step clipped: for a start far from the minimum (a
        segment-by-segment one), where holding would keep the angles at the bounds they start
        at.
    angle_tol : float, default 5e-3
        rad: a step turning any joint by more than this does not end the frame on its gain
        alone (the cost is mostly the rigid model's misfit, so its fraction alone lets a flat
        valley's angles stop up to a degree short); 0: the gain alone.

    Returns
    -------
    q : (nq,) ndarray
        The solved configuration.
    residual : (M,) ndarray
        Each marker's distance from its target at q, m; NaN where unseen.
    iterations : int
        Iterations taken, the last test of a step that ended the frame unevaluated included.
    at_q : tuple of ndarray
        (p (M, 3) m, J (M, 3, nv)): positions and Jacobian at q, for the next frame to hold.

    References
    ----------
    .. [1] Lu & O'Connor (1999): the global optimisation of the markers' fit.
    """
    seen = np.isfinite(target).all(axis=1)
    w = np.repeat(weights * seen, 3)
    root_w = np.sqrt(w)[:, None]
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    y = np.where(seen[:, None], target, 0.0)
    mu = np.zeros(model.nv) if prior is None else np.asarray(prior, float)
    mu_q = mu[6:]
    p, J = at_q if at_q is not None else positions_and_jacobian(model, data, mm, q)
    J_q = None if at_q is not None else J      # the Jacobian at q itself, once known
    r = (y - p).ravel()
    cost = float(r @ (w * r) + (mu_q * q[7:]) @ q[7:])
    Jf = J.reshape(-1, model.nv)
    lam = damping
    it, fresh = 0, False
    # exact: the gradient is the one at q. A held Jacobian's steps shrink toward where its own
    # gradient vanishes, not the cost's: off the minimum along a DOF the markers hardly see (a
    # hip's rotation). So each step lands with the Jacobian at its q made (the one the next step's
    # gradient needs, or the next frame holds), and the frame ends only on a step made with it
    exact = J_q is not None
    factor, held_cache = _normal_factor(Jf, root_w, mu, lam), {}
    for it in range(1, max_iter + 1):
        g = Jf.T @ (w * r)
        g[6:] -= mu_q * q[7:]
        dq = _step(factor, g, q[7:], lo, hi, held_cache, hold_bounds)
        if exact and it > 1:
            if 0.5 * float(g @ dq) <= 1e-14 + rel_tol * cost and _turns_little(q[7:], dq, lo, hi, angle_tol):
                break    # the step's predicted gain is below the tolerance: not worth evaluating
            if not fresh:
                # the held factor's step from the gradient at q is not small: Gauss-Newton proper
                fresh = True
                factor, held_cache = _normal_factor(Jf, root_w, mu, lam), {}
                dq = _step(factor, g, q[7:], lo, hi, held_cache, hold_bounds)
        qn, pn, rn, cn = _tried(model, data, mm, q, dq, y, w, mu_q, lo, hi)
        if cn <= cost:
            done = math.sqrt(dq @ dq) < tol or (cost - cn <= 1e-14 + rel_tol * cost and _turns_little(q[7:], dq, lo, hi, angle_tol))
            q, p, r, cost = qn, pn, rn, cn
            J_q = positions_and_jacobian(model, data, mm, q, p=p)[1]
            if done and exact:
                break    # a small step made with the gradient at its start: the frame ends where it lands
            if fresh:
                lam = max(lam / 10, 1e-9)
            exact = True
            if not fresh:
                Jf = J_q.reshape(-1, model.nv)      # the gradient at q; the held factor tests its step
                continue
        elif exact and cn - cost <= rel_tol * cost and _turns_little(q[7:], dq, lo, hi, angle_tol):
            break        # at the minimum to within rounding: the step neither helps nor hurts
        else:
            # a step made from q's own Jacobian failed: more damping (a held one's: that Jacobian first)
            lam = lam * 10 if exact else lam
            if lam > 1e6:
                break
            fresh = True     # the held Jacobian is too far off: fresh ones from here on
            if J_q is None:
                _, J_q = positions_and_jacobian(model, data, mm, q, p=p)
            exact = True
        J = J_q
        Jf = J.reshape(-1, model.nv)
        factor, held_cache = _normal_factor(Jf, root_w, mu, lam), {}
    if J_q is None:
        _, J_q = positions_and_jacobian(model, data, mm, q, p=p)
    J = J_q                                                     # for the next frame to hold
    d = target - p
    res = np.where(seen, np.sqrt(np.add.reduce(d * d, axis=1)), np.nan)     # np.linalg.norm's sum, without its checks
    return q, res, it, (p, J)


def solve(model, mm: MarkerModel, targets: np.ndarray, weights: np.ndarray | None = None,
          q0: np.ndarray | None = None, max_iter: int = 10, first_iter: int = 100,
          prior: np.ndarray | None = None, recover_m: float = 0.08):
    """Solve the inverse kinematics over frames, each warm-started from the previous one.

    A frame with no marker seen keeps the previous frame's q (its residuals are NaN; the caller
    marks it). When a frame's worst fitted marker is over ``recover_m`` from the model (a limb
    tracked into the wrong basin: an arm turned round at its limits), it is solved again from a
    fresh segment-by-segment start (at most every tenth frame) and the better of the two kept.
    Runs of atypical frames, and the first frames where the first is atypical, are then solved
    again backwards (``backfill``).

    Parameters
    ----------
    model : pinocchio.Model
        The model.
    mm : MarkerModel
        The markers.
    targets : (n, M, 3) ndarray
        The markers' lab positions, m; NaN where unseen.
    weights : (M,) ndarray, optional
        Each marker's weight in the cost (dimensionless; 0: not fitted). Default: all 1.
    q0 : (nq,) ndarray, optional
        Warm start of the first frame. Default: a segment-by-segment start (``initial_pose``).
    max_iter : int, default 10
        Most iterations per warm-started frame.
    first_iter : int, default 100
        Most iterations of the first frame when it has no warm start.
    prior : (nv,) ndarray, optional
        m^2/rad^2: each joint angle's pull toward zero (``solve_frame``).
    recover_m : float, default 0.08
        Distance of a frame's worst fitted marker from the model over which the frame is solved
        again from a fresh start, m.

    Returns
    -------
    Q : (n, nq) ndarray
        Configurations: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    residuals : (n, M) ndarray
        Each marker's distance from its target, m; NaN where unseen.
    iterations : (n,) ndarray of int
        Iterations per frame.

    References
    ----------
    .. [1] Lu & O'Connor (1999): the global optimisation of the markers' fit.
    """
    data = model.createData()
    n, M = targets.shape[:2]
    weights = np.ones(M) if weights is None else np.asarray(weights, float)
    Q = np.zeros((n, model.nq))
    res = np.full((n, M), np.nan)
    iters = np.zeros(n, dtype=int)
    import pinocchio as pin
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    q = None if q0 is None else np.asarray(q0, float)
    at_q, q_before = None, None
    any_seen = np.isfinite(targets).all(axis=2).any(axis=1)
    # a marker the fit ignores (weight 0: a setup's unweighted marker, an untracked wand, a pair
    # fitted as its centroid) places no segment at a start either: on OpenSim's gait2354 walk,
    # whose setup weighs no arm marker and one head marker, each restart turned the arms to
    # those markers (steps of 13 deg)
    fit = weights > 0
    fitted = np.where(fit[None, :, None], targets, np.nan)
    last_try = -10
    for i in range(n):
        if not any_seen[i]:
            Q[i] = q if q is not None else initial_pose(model, mm, fitted[i])
            q_before = None
            continue
        first = q is None
        start = initial_pose(model, mm, fitted[i]) if first else q
        if not first and q_before is not None and at_q is not None:
            # constant-velocity prediction; the Jacobian held from q serves it as well
            start = pin.integrate(model, q, pin.difference(model, q_before, q))
            start[7:] = np.clip(start[7:], lo, hi)
            at_q = (positions_and_jacobian(model, data, mm, start, jac=False)[0], at_q[1])
        q_new, res[i], iters[i], at_q = solve_frame(model, mm=mm, data=data, target=targets[i], q=start,
                                                    weights=weights, max_iter=first_iter if first else max_iter,
                                                    at_q=None if first else at_q, prior=prior, hold_bounds=not first)
        again, on = None, ((q_new[7:] <= lo) | (q_new[7:] >= hi)) if first else None
        if first and on.any():
            # the segment-by-segment start led angles onto their bounds (on Plug-in Gait's
            # full-body walk, a straight elbow's start took the right arm to its shoulder-rotation
            # and elbow bounds, at twice the cost of the arm's minimum): again from those angles
            # at the middle of their ranges
            again = start.copy()
            again[7:][on] = (lo[on] + hi[on]) / 2
            tries = first_iter
        # at most every tenth frame: some marker may always sit that far off (a wand, a toe)
        elif not first and i - last_try >= 10 and np.fmax.reduce(res[i][fit], initial=0.0) > recover_m:
            last_try, again, tries = i, initial_pose(model, mm, fitted[i]), 20
        if again is not None:        # solved again from there, the better fit kept
            alt = solve_frame(model, mm=mm, data=data, target=targets[i], q=again, weights=weights,
                              max_iter=tries, prior=prior, hold_bounds=False)
            if np.nansum(weights * alt[1] ** 2) < np.nansum(weights * res[i] ** 2):
                q_new, res[i], it_alt, at_q = alt
                iters[i] += it_alt
                q = None          # no velocity across a restart
        q_before, q = (None if first or q is None else q), q_new
        Q[i] = q
    backfill(model, data, mm, targets, weights, Q, res, iters, max_iter, prior)
    return Q, res, iters


ATYPICAL = 2.0   # a frame whose fitted cost is over this many times the capture's median
LEAD = 1.2       # a sweep whose first frame's cost is over this many times the median: its start is redone


def backfill(model, data, mm: MarkerModel, targets, weights, Q, res, iters, max_iter: int,
             prior: np.ndarray | None) -> None:
    """Solve each run of atypical frames again, backwards from the typical frame after it.

    Atypical: a fitted cost over ATYPICAL x the median; and where the first frame's is over
    LEAD x the median, every frame before the first at or under it. Each frame of a run followed
    by a typical one is warm-started from the one after; a frame keeps the better solution (Q,
    res, iters updated in place). A forward sweep that starts in a wrong basin (a hand turned
    round at the first frame) tracks every frame until it finds its way out; only those frames
    are solved twice.

    Parameters
    ----------
    model : pinocchio.Model
        The model.
    data : pinocchio.Data
        Its data (work space).
    mm : MarkerModel
        The markers.
    targets : (n, M, 3) ndarray
        The markers' lab positions, m; NaN where unseen.
    weights : (M,) ndarray
        Each marker's weight in the cost (dimensionless).
    Q : (n, nq) ndarray
        The forward sweep's configurations, updated in place.
    res : (n, M) ndarray
        Its residuals, m (NaN where unseen), updated in place.
    iters : (n,) ndarray of int
        Its iterations per frame, the backward sweep's added in place.
    max_iter : int
        Most iterations per frame.
    prior : (nv,) ndarray or None
        m^2/rad^2: each joint angle's pull toward zero (``solve_frame``), or None.
    """
    cost = np.nansum(weights * res ** 2, axis=1)
    seen = np.isfinite(res).any(axis=1)
    if not seen.any():
        return
    median = np.median(cost[seen])
    bad = seen & (cost > ATYPICAL * median)
    # and, where the sweep's first frame is over LEAD x the median, the frames before the first at
    # or under it: the sweep started from a guess (initial_pose) and may have tracked a wrong basin
    # out of it for a while (an arm turned round, at 1.46 times the median: measured on Plug-in
    # Gait's full-body walk)
    first = int(np.argmax(seen))
    if cost[first] > LEAD * median:
        bad[:int(np.argmax(seen & (cost <= median)))] = True
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if b >= len(Q):
            continue           # no typical frame after the run to start from
        q, at_q = Q[b].copy(), None
        for i in range(b - 1, a - 1, -1):
            if not seen[i]:
                continue
            q, r, it, at_q = solve_frame(model, mm=mm, data=data, target=targets[i], q=q, weights=weights,
                                         max_iter=max_iter, at_q=at_q, prior=prior)
            iters[i] += it
            if np.nansum(weights * r ** 2) < cost[i]:
                Q[i], res[i] = q, r
