"""Dynamically consistent segment masses: refit de Leva's masses and centres of mass against the
plates, by bounded, regularised linear least squares on the floating base's equations.

The base rows of the equations of motion are linear in the links' inertial parameters
(Pinocchio's joint-torque regressor Y): r(pi) = Y_b(q, v, a) pi - e, where e is what the plates
contribute and r the residual wrench. With each segment's rotational inertia scaled with its
mass (de Leva's radii of gyration kept), the unknowns per segment are its mass m and first
moment m c, and the problem is linear. Bounds keep every mass within +-30 % of de Leva and every
centre of mass within 30 % of the segment's length of de Leva's (an unbounded refit has produced
-99.95 % toes and +167 % tali: AddBiomechanics); one heavily weighted row holds the total to the
body mass; a small ridge pulls toward de Leva where the motion does not tell.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Refit:
    masses: dict          # segment -> kg
    coms: dict            # segment -> (3,) m, segment joint frame
    scale: dict           # segment -> m / m_de_leva
    rms_before: float     # N (force) over the frames used
    rms_after: float
    frames: int


def segment_joints(model, segments: list[str]) -> dict:
    """segment -> the joint carrying its inertia (the one its body frame sits on)."""
    return {s: model.frames[model.getFrameId(s)].parentJoint for s in segments}


def base_regressor(model, Q, V, A) -> np.ndarray:
    """(n, 6, 10 (njoints - 1)) base rows of the joint-torque regressor."""
    import pinocchio as pin
    data = model.createData()
    return np.array([pin.computeJointTorqueRegressor(model, data, Q[i], V[i], A[i])[:6] for i in range(len(Q))])


def refit(model, samples: list, segments: dict, lengths: dict, total_mass_kg: float,
          bound: float = 0.3, ridge: float = 1e-9, com: bool = False) -> Refit:
    """``samples``: (Q, V, A, residual (n, 6) in the base frame) of the frames whose ground
    reactions are all known; ``segments``: segment -> joint id; returns the refitted masses.

    ``com=False`` (default) refits the masses with each centre of mass at de Leva's place along
    its segment: on the phantom that recovers every mass within 1 %. With ``com=True`` the first
    moments are free too (within the bounds); a walk seldom tells a segment's mass from where its
    centre of mass sits (on the phantom the masses then come back only within 7 %)."""
    from scipy.optimize import lsq_linear
    names = list(segments)
    p0 = np.array([model.inertias[segments[s]].toDynamicParameters() for s in names])   # (S, 10)
    k = 4 if com else 1                                          # unknowns per segment
    rows, rhs = [], []
    for Q, V, A, r0 in samples:
        Y = base_regressor(model, Q, V, A)                       # (n, 6, 10 J)
        cols, known = [], -r0
        for s, p in zip(names, p0):
            Ys = Y[:, :, 10 * (segments[s] - 1):10 * segments[s]]
            known = known + Ys @ p                                # the base wrench these masses need
            rot = Ys[:, :, 4:10] @ (p[4:10] / p[0])              # rotational part scales with m
            if com:
                cols += [Ys[:, :, 0] + rot, Ys[:, :, 1], Ys[:, :, 2], Ys[:, :, 3]]
            else:
                cols.append(Ys[:, :, 0] + rot + Ys[:, :, 1:4] @ (p[1:4] / p[0]))
        rows.append(np.stack(cols, axis=-1).reshape(-1, k * len(names)))
        rhs.append(known.reshape(-1))                            # the plates' part: Y pi0 - r0
    X, b = np.vstack(rows), np.concatenate(rhs)
    x0 = np.concatenate([p[:k] for p in p0])
    lo, hi = np.empty_like(x0), np.empty_like(x0)
    for i, (s, p) in enumerate(zip(names, p0)):
        m0 = p[0]
        lo[k * i], hi[k * i] = (1 - bound) * m0, (1 + bound) * m0
        if com:
            reach = bound * lengths.get(s, 0.3) * m0
            lo[k * i + 1:k * i + 4] = p[1:4] - (1 + bound) * reach
            hi[k * i + 1:k * i + 4] = p[1:4] + (1 + bound) * reach
    scale = np.sqrt(np.mean(b ** 2)) or 1.0
    total = np.zeros((1, len(x0)))
    total[0, 0::k] = 1.0
    w_total = 1e3 * np.sqrt(len(b)) * scale / total_mass_kg     # the body mass holds
    reg = np.diag(np.sqrt(ridge * len(b)) * scale / np.maximum(np.abs(x0), 1e-3))
    x = lsq_linear(np.vstack([X, w_total * total, reg]), np.concatenate([b, [w_total * total_mass_kg], reg @ x0]),
                   bounds=(lo, hi), method="bvls").x
    force_rows = np.tile(np.r_[np.ones(3), np.zeros(3)].astype(bool), len(b) // 6)
    rms = lambda v: float(np.sqrt(np.mean((X @ v - b)[force_rows] ** 2)))  # noqa: E731
    masses = {s: float(x[k * i]) for i, s in enumerate(names)}
    coms = {s: (x[k * i + 1:k * i + 4] / x[k * i]) if com else p0[i][1:4] / p0[i][0] for i, s in enumerate(names)}
    return Refit(masses, coms, {s: masses[s] / p0[i][0] for i, s in enumerate(names)}, rms(x0), rms(x),
                 int(len(b) // 6))


def apply(model, fit: Refit, segments: dict):
    """A copy of ``model`` with the refitted masses and centres of mass (rotational inertia about
    the centre of mass scaled with the mass)."""
    import pinocchio as pin
    m = model.copy()
    for s, j in segments.items():
        old = model.inertias[j]
        m.inertias[j] = pin.Inertia(fit.masses[s], fit.coms[s], old.inertia * (fit.masses[s] / old.mass))
    return m
