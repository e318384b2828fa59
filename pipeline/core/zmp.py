"""Zero-moment point of a multi-link motion and of measured ground reactions. Pure functions.

Kagami & Kuffner, eq. (1): the ZMP of a body of links i with masses m_i at positions r_i and
inertia tensors I_i, on a floor at height h, is where the moment of the gravito-inertial wrench
has no horizontal component. Summed over the links, that wrench is the rate of change of the
centroidal momentum (linear ḣ_l = m c̈, angular ḣ_k about the centre of mass c) against gravity;
Pinocchio computes both for the whole tree at once, so eq. (1) becomes

    F = m (c̈ - g),   M_O = ḣ_k + c x F,
    x_zmp = (h F_x - M_O,y) / F_z,   y_zmp = (M_O,x + h F_y) / F_z,

with F the ground reaction the motion needs and M_O its moment about the lab origin. The same
two lines give the ZMP of measured plate wrenches (the combined centre of pressure).
"""
from __future__ import annotations

import numpy as np


def gravity(model) -> np.ndarray:
    """The model's gravity (Pinocchio's default: 9.81 m/s^2 down): the same one RNEA uses."""
    return np.asarray(model.gravity.linear, float)


def zmp_of_wrench(force: np.ndarray, moment_origin: np.ndarray, floor_z: float | np.ndarray = 0.0,
                  fz_min: float = 1e-6) -> np.ndarray:
    """(n, 2) ZMP on the plane z = floor_z (a height, or one per frame) of ground reactions
    ``force`` (n, 3) N whose moment about the lab origin is ``moment_origin`` (n, 3) N m; NaN
    where |F_z| <= fz_min."""
    F, M = np.asarray(force, float), np.asarray(moment_origin, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = (floor_z * F[:, 0] - M[:, 1]) / F[:, 2]
        y = (M[:, 0] + floor_z * F[:, 1]) / F[:, 2]
    bad = np.abs(F[:, 2]) <= fz_min
    x[bad] = np.nan
    y[bad] = np.nan
    return np.column_stack([x, y])


def required_wrench(model, Q: np.ndarray, V: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ground reaction the motion needs, from the rate of change of the centroidal momentum:
    (force (n, 3) N, moment about the lab origin (n, 3) N m, centre of mass (n, 3) m)."""
    import pinocchio as pin
    data = model.createData()
    n = len(Q)
    dh, com = np.zeros((n, 6)), np.zeros((n, 3))
    for i in range(n):
        pin.computeCentroidalMomentumTimeVariation(model, data, Q[i], V[i], A[i])
        dh[i], com[i] = data.dhg.vector, data.com[0]
    mass = float(sum(inert.mass for inert in model.inertias))
    force = dh[:, :3] - mass * gravity(model)
    moment = dh[:, 3:] + np.cross(com, force)
    return force, moment, com


def model_zmp(model, Q, V, A, floor_z: float = 0.0) -> np.ndarray:
    """(n, 2) ZMP of the model's motion (Kagami & Kuffner eq. 1) on the floor z = floor_z."""
    force, moment, _ = required_wrench(model, Q, V, A)
    return zmp_of_wrench(force, moment, floor_z)


def plates_wrench(forces: np.ndarray, cops: np.ndarray, free_moments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total ground reaction and its moment about the lab origin from P plates: forces (n, P, 3)
    N at centres of pressure cops (n, P, 3) m with free moments (n, P) N m about the vertical;
    unloaded plates (NaN) count as zero."""
    F = np.nan_to_num(forces)
    r = np.nan_to_num(cops)
    tz = np.nan_to_num(free_moments)
    M = np.cross(r, F) + np.stack([np.zeros_like(tz), np.zeros_like(tz), tz], axis=-1)
    return F.sum(axis=1), M.sum(axis=1)


def velocities(model, Q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalised velocities and accelerations (n, nv) by central differences on the
    configuration manifold (pin.difference handles the free flyer's quaternion)."""
    import pinocchio as pin
    n = len(Q)
    D = np.array([pin.difference(model, Q[i], Q[i + 1]) for i in range(n - 1)]) / dt   # forward, (n-1, nv)
    V = np.zeros((n, model.nv))
    V[1:-1] = 0.5 * (D[:-1] + D[1:])
    V[0], V[-1] = D[0], D[-1]
    A = np.zeros_like(V)
    A[1:-1] = (D[1:] - D[:-1]) / dt
    A[0], A[-1] = A[1], A[-2]
    return V, A


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (numpy's cross spends its time moving axes)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def second_difference(x: np.ndarray, dt: float) -> np.ndarray:
    """Central second difference along axis 0, the end rows copied from their neighbours (as
    ``velocities`` does)."""
    a = np.empty_like(x)
    a[1:-1] = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / (dt * dt)
    a[0], a[-1] = a[1], a[-2]
    return a


def link_wrench(mass: np.ndarray, com: np.ndarray, R: np.ndarray, inertia: np.ndarray, dt: float,
                g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kagami & Kuffner eq. (1) link by link: the ground reaction (force (n, 3) N, moment about
    the lab origin (n, 3) N m) that links of masses (k,) kg with centres of mass com (n, k, 3) m,
    orientations R (n, k, 3, 3) and inertias (k, 3, 3) kg m^2 (about the centre of mass, link
    frame) need, by central differences at step dt s."""
    acc = second_difference(com, dt) - g
    f = mass[None, :, None] * acc
    # angular momentum about each centre of mass, R I W, W the body angular velocity from the
    # central difference of R
    Rd = np.empty_like(R)
    Rd[1:-1] = (R[2:] - R[:-2]) / (2.0 * dt)
    Rd[0], Rd[-1] = (R[1] - R[0]) / dt, (R[-1] - R[-2]) / dt
    # body angular velocity vee(R^T Rd) (= R^T vee(Rd R^T)), only the three entries it needs of
    # the product (small stacked matrix products are slow in numpy)
    dot = lambda a, b: R[..., 0, a] * Rd[..., 0, b] + R[..., 1, a] * Rd[..., 1, b] + R[..., 2, a] * Rd[..., 2, b]  # noqa: E731
    body_w = 0.5 * np.stack([dot(2, 1) - dot(1, 2), dot(0, 2) - dot(2, 0), dot(1, 0) - dot(0, 1)], -1)
    diagonal = np.einsum("kii->ki", inertia)
    if not np.any(inertia - diagonal[:, :, None] * np.eye(3)):     # principal axes along the link frame
        Iw = body_w * diagonal
    else:
        Iw = np.einsum("kij,nkj->nki", inertia, body_w)
    L = np.einsum("nkij,nkj->nki", R, Iw).sum(axis=1)    # summed over the links first: the difference is linear
    dL = np.empty_like(L)       # central differences, one-sided at the ends (np.gradient's, cheaper)
    dL[1:-1] = (L[2:] - L[:-2]) / (2.0 * dt)
    dL[0], dL[-1] = (L[1] - L[0]) / dt, (L[-1] - L[-2]) / dt
    force = f.sum(axis=1)
    moment = cross(com, f).sum(axis=1) + dL
    return force, moment
