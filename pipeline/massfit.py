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
    its segment: on the phantom that recovers every mass within 1.5 %. With ``com=True`` the first
    moments are free too (within the bounds); a walk seldom tells a segment's mass from where its
    centre of mass sits (on the phantom the masses then come back only within ~8 %)."""
    from scipy.optimize import lsq_linear
    rows, rhs = [], []
    names = list(segments)
    p0 = np.array([model.inertias[segments[s]].toDynamicParameters() for s in names])   # (S, 10)
    for Q, V, A, r0 in samples:
        Y = base_regressor(model, Q, V, A)                      # (n, 6, 10 J)
        e = np.einsum("nij,j->ni", Y, np.concatenate([model.inertias[j].toDynamicParameters()
                                                       for j in range(1, model.njoints)])) - r0
        # unknowns per segment: m (with the rotational part scaled), and m c (3)
        cols = []
        for s, p in zip(names, p0):
            base = 10 * (segments[s] - 1)
            Ys = Y[:, :, base:base + 10]
            if com:
                cols.append(Ys[:, :, 0] + Ys[:, :, 4:10] @ (p[4:10] / p[0]))
                cols += [Ys[:, :, 1], Ys[:, :, 2], Ys[:, :, 3]]
            else:     # the centre of mass stays where de Leva puts it: m is the only unknown
                cols.append(Ys[:, :, 0] + Ys[:, :, 1:4] @ (p[1:4] / p[0]) + Ys[:, :, 4:10] @ (p[4:10] / p[0]))
                cols += [np.zeros_like(Ys[:, :, 1])] * 3
        X = np.stack(cols, axis=-1)                             # (n, 6, 4 S)
        # what the other (massless) links and nothing else contribute stays on the right side
        known = np.einsum("nij,j->ni", Y, _rest_params(model, segments))
        rows.append(X.reshape(-1, X.shape[-1]))
        rhs.append((e - known).reshape(-1))
    X, b = np.vstack(rows), np.concatenate(rhs)
    x0 = np.concatenate([[p[0], *p[1:4]] for p in p0])
    scale = np.sqrt(np.mean(b ** 2)) or 1.0
    S = len(names)
    total = np.zeros((1, 4 * S))
    total[0, 0::4] = 1.0
    w_total = 1e3 * np.sqrt(len(b))
    reg = np.sqrt(ridge) * np.sqrt(len(b)) * np.eye(4 * S) * scale / np.maximum(np.abs(x0), 1e-3)
    A_ = np.vstack([X, w_total * total * scale / total_mass_kg, reg])
    b_ = np.concatenate([b, [w_total * scale], reg @ x0])
    lo, hi = np.empty(4 * S), np.empty(4 * S)
    for k, (s, p) in enumerate(zip(names, p0)):
        m0, c0 = p[0], p[1:4] / p[0]
        lo[4 * k], hi[4 * k] = (1 - bound) * m0, (1 + bound) * m0
        reach = bound * lengths.get(s, 0.3)
        lo[4 * k + 1:4 * k + 4] = np.minimum((1 - bound) * m0 * (c0 - reach), (1 + bound) * m0 * (c0 - reach))
        hi[4 * k + 1:4 * k + 4] = np.maximum((1 - bound) * m0 * (c0 + reach), (1 + bound) * m0 * (c0 + reach))
    sol = lsq_linear(A_, b_, bounds=(lo, hi), method="bvls")
    x = sol.x
    before = X @ x0 - b
    after = X @ x - b
    force_rows = np.tile(np.r_[np.ones(3), np.zeros(3)].astype(bool), len(b) // 6)
    masses = {s: float(x[4 * k]) for k, s in enumerate(names)}
    coms = {s: (x[4 * k + 1:4 * k + 4] / x[4 * k]) if com else p0[k][1:4] / p0[k][0] for k, s in enumerate(names)}
    return Refit(masses, coms, {s: masses[s] / p0[k][0] for k, s in enumerate(names)},
                 float(np.sqrt(np.mean(before[force_rows] ** 2))), float(np.sqrt(np.mean(after[force_rows] ** 2))),
                 int(len(b) // 6))


def _rest_params(model, segments: dict) -> np.ndarray:
    """All links' parameters with the refitted segments' zeroed: the part that stays known."""
    p = np.concatenate([model.inertias[j].toDynamicParameters() for j in range(1, model.njoints)])
    for j in segments.values():
        p[10 * (j - 1):10 * j] = 0.0
    return p


def apply(model, fit: Refit, segments: dict):
    """A copy of ``model`` with the refitted masses and centres of mass (rotational inertia about
    the centre of mass scaled with the mass)."""
    import pinocchio as pin
    m = model.copy()
    for s, j in segments.items():
        old = model.inertias[j]
        m.inertias[j] = pin.Inertia(fit.masses[s], fit.coms[s], old.inertia * (fit.masses[s] / old.mass))
    return m
