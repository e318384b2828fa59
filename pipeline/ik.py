"""Marker-driven inverse kinematics of the digital human: per frame, the configuration q that
minimises sum_m w_m |x_m(q) - y_m|^2 over the markers seen in that frame (the global
optimisation of OpenSim's InverseKinematicsTool; Lu & O'Connor 1999), solved by damped
Gauss-Newton (Levenberg-Marquardt) on Pinocchio's kinematics and joint Jacobians, warm-started
from the previous frame, joint limits enforced by projection after each step.

Pure: a Pinocchio model with ``marker_<label>`` frames (``human.build_model``) and arrays in,
arrays out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MarkerModel:
    labels: list
    joint: np.ndarray        # (M,) parent joint index of each marker frame
    offset: np.ndarray       # (M, 3) marker in its joint's frame
    support: np.ndarray      # (M, nv) bool: DOFs that move the marker
    segment: list            # segment (body frame) each marker rides on
    joints: tuple = ()       # the distinct joints markers ride on
    slot: np.ndarray = None  # (M,) index of each marker's joint in ``joints``


def marker_model(model, labels: list[str]) -> MarkerModel:
    """The model's markers among ``labels`` (labels without a ``marker_`` frame are left out)."""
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
    return MarkerModel(keep, np.array(joints, dtype=int), np.array(offsets).reshape(-1, 3), support, segs, uj, slot)


def _skew_cross(w: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(M, 3, nv): w (3, nv) x p (M, 3) column by column."""
    return np.stack([w[1][None] * p[:, 2, None] - w[2][None] * p[:, 1, None],
                     w[2][None] * p[:, 0, None] - w[0][None] * p[:, 2, None],
                     w[0][None] * p[:, 1, None] - w[1][None] * p[:, 0, None]], axis=1)


def positions_and_jacobian(model, data, mm: MarkerModel, q: np.ndarray, jac: bool = True):
    """World marker positions (M, 3) and their Jacobians (M, 3, nv) at q."""
    import pinocchio as pin
    if jac:
        pin.computeJointJacobians(model, data, q)      # also places every joint
    else:
        pin.forwardKinematics(model, data, q)
    T = np.array([data.oMi[j].homogeneous for j in mm.joints])     # the markers' joints only
    p = np.einsum("mij,mj->mi", T[mm.slot, :3, :3], mm.offset) + T[mm.slot, :3, 3]
    if not jac:
        return p, None
    J6 = data.J
    # velocity of a point p fixed to the body: v0 + w x p (world-frame spatial Jacobian)
    J = J6[None, :3, :] + _skew_cross(J6[3:], p)
    return p, J * mm.support[:, None, :]


def kabsch(local: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t with world ~ R local + t (least squares; Kabsch 1976)."""
    cl, cw = local.mean(axis=0), world.mean(axis=0)
    H = (local - cl).T @ (world - cw)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cw - R @ cl


def initial_pose(model, mm: MarkerModel, targets: np.ndarray) -> np.ndarray:
    """A starting configuration for a frame with no warm start, segment by segment from the
    pelvis down: the pelvis placed on its markers (Kabsch), then each joint turned so its child's
    markers line up (orthogonal Procrustes about the joint centre, Euler angles in the joint's
    DOF order, clipped to its limits). Segments with fewer than two seen markers stay neutral."""
    import pinocchio as pin
    from scipy.spatial.transform import Rotation
    from .human import load_definition
    q = pin.neutral(model)
    seen = np.isfinite(targets).all(axis=1)
    on_pelvis = np.array([s == "pelvis" for s in mm.segment]) & seen
    if on_pelvis.sum() < 3:
        return q
    R, t = kabsch(mm.offset[on_pelvis], targets[on_pelvis])
    q[:3], q[3:7] = t, pin.Quaternion(R).coeffs()
    data = model.createData()
    for j in load_definition().joints.values():
        names = [d.name for d in j.dofs]
        if not all(model.existJointName(n) for n in names):
            continue
        first, last = model.getJointId(names[0]), model.getJointId(names[-1])
        ks = np.flatnonzero((mm.joint == last) & seen)
        if len(ks) < 2:
            continue
        pin.forwardKinematics(model, data, q)
        oMj = data.oMi[model.parents[first]] * model.jointPlacements[first]
        Rc, _ = kabsch(np.vstack([mm.offset[ks], np.zeros(3)]),
                       np.vstack([targets[ks], oMj.translation]))
        rel = oMj.rotation.T @ Rc
        axes = ["XYZ"[int(np.argmax(np.abs(d.axis)))] for d in j.dofs]
        seq = "".join(axes + [a for a in "YXZ" if a not in axes])
        angles = Rotation.from_matrix(rel).as_euler(seq)[:len(axes)]
        for d, a in zip(j.dofs, angles):
            jm = model.joints[model.getJointId(d.name)]
            lo, hi = model.lowerPositionLimit[jm.idx_q], model.upperPositionLimit[jm.idx_q]
            q[jm.idx_q] = np.clip(a * np.sign(d.axis[int(np.argmax(np.abs(d.axis)))]), lo, hi)
    return q


def solve_frame(model, data, mm: MarkerModel, target: np.ndarray, q: np.ndarray, weights: np.ndarray,
                max_iter: int = 10, tol: float = 1e-5, damping: float = 1e-6, at_q=None, rel_tol: float = 1e-3):
    """One frame: (q, residual per marker (M,) m, iterations, (p, J) at q). NaN targets are
    dropped. ``at_q``: positions and Jacobian already evaluated at q (the previous frame's)."""
    import pinocchio as pin
    seen = np.isfinite(target).all(axis=1)
    w = np.repeat(weights * seen, 3)
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    y = np.where(seen[:, None], target, 0.0)
    lam = damping
    p, J = at_q if at_q is not None else positions_and_jacobian(model, data, mm, q)
    cost = float(np.sum(w * (y - p).ravel() ** 2))
    it = 0
    for it in range(1, max_iter + 1):
        Jf = J.reshape(-1, model.nv)
        r = (y - p).ravel()
        A = Jf.T @ (w[:, None] * Jf)
        g = Jf.T @ (w * r)
        dq = np.linalg.solve(A + lam * (np.diag(np.diag(A)) + np.eye(model.nv)), g)
        qn = pin.integrate(model, q, dq)
        qn[7:] = np.clip(qn[7:], lo, hi)
        pn, Jn = positions_and_jacobian(model, data, mm, qn)
        cn = float(np.sum(w * (y - pn).ravel() ** 2))
        if cn <= cost:
            # converged: the step is tiny, or it bought less than rel_tol of the cost
            done = np.linalg.norm(dq) < tol or cost - cn <= 1e-14 + rel_tol * cost
            q, p, J, cost, lam = qn, pn, Jn, cn, max(lam / 10, 1e-9)
            if done:
                break
        else:
            lam *= 10
            if lam > 1e6:
                break
    res = np.where(seen, np.linalg.norm(target - p, axis=1), np.nan)
    return q, res, it, (p, J)


def solve(model, mm: MarkerModel, targets: np.ndarray, weights: np.ndarray | None = None,
          q0: np.ndarray | None = None, max_iter: int = 10, first_iter: int = 100):
    """IK over frames. ``targets`` (n, M, 3) lab metres, NaN where unseen.

    Returns Q (n, nq), residuals (n, M) m, iterations (n,). A frame with no marker seen
    keeps the previous frame's q (its residuals are NaN; the caller marks it).
    """
    data = model.createData()
    n, M = targets.shape[:2]
    weights = np.ones(M) if weights is None else np.asarray(weights, float)
    Q = np.zeros((n, model.nq))
    res = np.full((n, M), np.nan)
    iters = np.zeros(n, dtype=int)
    q = None if q0 is None else np.asarray(q0, float)
    at_q = None
    for i in range(n):
        if not np.isfinite(targets[i]).all(axis=1).any():
            Q[i] = q if q is not None else initial_pose(model, mm, targets[i])
            continue
        first = q is None
        if first:
            q = initial_pose(model, mm, targets[i])
        q, res[i], iters[i], at_q = solve_frame(model, mm=mm, data=data, target=targets[i], q=q, weights=weights,
                                                max_iter=first_iter if first else max_iter, at_q=at_q)
        Q[i] = q
    return Q, res, iters
