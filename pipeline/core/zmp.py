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
    """The model's gravity (Pinocchio's default: 9.81 m/s^2 down): the same one RNEA uses.

    Parameters
    ----------
    model : pinocchio.Model
        The model.

    Returns
    -------
    (3,) ndarray
        The gravitational acceleration vector, m/s^2.
    """
    return np.asarray(model.gravity.linear, float)


def zmp_of_wrench(force: np.ndarray, moment_origin: np.ndarray, floor_z: float | np.ndarray = 0.0,
                  fz_min: float = 1e-6) -> np.ndarray:
    """ZMP on the plane z = floor_z of ground reactions with a given moment about the lab origin.

    The two lines of eq. (1) [1]_ in the module docstring, x_zmp = (h F_x - M_O,y) / F_z and
    y_zmp = (M_O,x + h F_y) / F_z with h = floor_z; NaN where |F_z| <= fz_min.

    Parameters
    ----------
    force : (n, 3) ndarray
        Ground reaction forces, N.
    moment_origin : (n, 3) ndarray
        Their moment about the lab origin, N m.
    floor_z : float or (n,) ndarray, optional
        Height of the floor, m (a height, or one per frame).
    fz_min : float, optional
        The smallest |F_z| with a ZMP, N.

    Returns
    -------
    (n, 2) ndarray
        The ZMP's x, y, m (NaN where |F_z| <= fz_min).

    References
    ----------
    .. [1] Kagami & Kuffner, *Digital Human Modeling on Bipedal Locomotion Function*, eq. (1).
    """
    F, M = np.asarray(force, float), np.asarray(moment_origin, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = (floor_z * F[:, 0] - M[:, 1]) / F[:, 2]
        y = (M[:, 0] + floor_z * F[:, 1]) / F[:, 2]
    bad = np.abs(F[:, 2]) <= fz_min
    x[bad] = np.nan
    y[bad] = np.nan
    return np.column_stack([x, y])


def required_wrench(model, Q: np.ndarray, V: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ground reaction the motion needs, from the rate of change of the centroidal momentum.

    F = m (c̈ - g) and M_O = ḣ_k + c x F, eq. (1) [1]_ as the module docstring writes it.

    Parameters
    ----------
    model : pinocchio.Model
        The model.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).
    V : (n, nv) ndarray
        Generalised velocities (m/s, rad/s).
    A : (n, nv) ndarray
        Generalised accelerations (m/s^2, rad/s^2).

    Returns
    -------
    force : (n, 3) ndarray
        The ground reaction force, N.
    moment : (n, 3) ndarray
        Its moment about the lab origin, N m.
    com : (n, 3) ndarray
        The centre of mass, m.

    References
    ----------
    .. [1] Kagami & Kuffner, *Digital Human Modeling on Bipedal Locomotion Function*, eq. (1).
    """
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
    """ZMP of the model's motion (Kagami & Kuffner eq. 1) on the floor z = floor_z.

    Parameters
    ----------
    model : pinocchio.Model
        The model.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad).
    V : (n, nv) ndarray
        Generalised velocities (m/s, rad/s).
    A : (n, nv) ndarray
        Generalised accelerations (m/s^2, rad/s^2).
    floor_z : float, optional
        Height of the floor, m.

    Returns
    -------
    (n, 2) ndarray
        The ZMP's x, y, m (NaN where the vertical ground reaction vanishes).

    References
    ----------
    .. [1] Kagami & Kuffner, *Digital Human Modeling on Bipedal Locomotion Function*, eq. (1).
    """
    force, moment, _ = required_wrench(model, Q, V, A)
    return zmp_of_wrench(force, moment, floor_z)


def plates_wrench(forces: np.ndarray, cops: np.ndarray, free_moments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total ground reaction and its moment about the lab origin from P plates.

    Unloaded plates (NaN) count as zero.

    Parameters
    ----------
    forces : (n, P, 3) ndarray
        Each plate's ground reaction force, N.
    cops : (n, P, 3) ndarray
        The centres of pressure they act at, m.
    free_moments : (n, P) ndarray
        Free moments about the vertical, N m.

    Returns
    -------
    force : (n, 3) ndarray
        Total ground reaction force, N.
    moment : (n, 3) ndarray
        Its moment about the lab origin, N m.
    """
    F = np.nan_to_num(forces)
    r = np.nan_to_num(cops)
    tz = np.nan_to_num(free_moments)
    M = np.cross(r, F) + np.stack([np.zeros_like(tz), np.zeros_like(tz), tz], axis=-1)
    return F.sum(axis=1), M.sum(axis=1)


def velocities(model, Q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalised velocities and accelerations by central differences on the configuration manifold.

    pin.difference handles the free flyer's quaternion. The end samples take one-sided
    differences (velocities) or their neighbours' values (accelerations).

    Parameters
    ----------
    model : pinocchio.Model
        The model.
    Q : (n, nq) ndarray
        Configurations (base position m, base quaternion x, y, z, w, joint angles rad), sampled every ``dt``.
    dt : float
        Sampling interval, s.

    Returns
    -------
    V : (n, nv) ndarray
        Generalised velocities (m/s, rad/s).
    A : (n, nv) ndarray
        Generalised accelerations (m/s^2, rad/s^2).
    """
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
    """a x b over the last axis (numpy's cross spends its time moving axes).

    Parameters
    ----------
    a : (..., 3) ndarray
        First vectors.
    b : (..., 3) ndarray
        Second vectors, broadcast against ``a``.

    Returns
    -------
    (..., 3) ndarray
        The cross products, of the broadcast shape.
    """
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def second_difference(x: np.ndarray, dt: float) -> np.ndarray:
    """Central second difference along axis 0, the end rows copied from their neighbours.

    The end rows are copied as ``velocities`` does.

    Parameters
    ----------
    x : (n, ...) ndarray
        Samples along axis 0, any unit.
    dt : float
        Sampling interval, s.

    Returns
    -------
    (n, ...) ndarray
        Second derivative of ``x``, units of x per s^2.
    """
    a = np.empty_like(x)
    a[1:-1] = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / (dt * dt)
    a[0], a[-1] = a[1], a[-2]
    return a


def link_wrench(mass: np.ndarray, com: np.ndarray, R: np.ndarray, inertia: np.ndarray, dt: float,
                g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kagami & Kuffner eq. (1) link by link: the ground reaction that the links need.

    The ground reaction of links of given masses, centres of mass, orientations and inertias, by
    central differences at step dt.

    Parameters
    ----------
    mass : (k,) ndarray
        Link masses, kg.
    com : (n, k, 3) ndarray
        Centres of mass, m.
    R : (n, k, 3, 3) ndarray
        Link orientations (rotation matrices).
    inertia : (k, 3, 3) ndarray
        Inertia tensors about the centre of mass, link frame, kg m^2.
    dt : float
        Sampling interval, s.
    g : (3,) ndarray
        Gravitational acceleration, m/s^2 (:func:`gravity`).

    Returns
    -------
    force : (n, 3) ndarray
        The ground reaction force, N.
    moment : (n, 3) ndarray
        Its moment about the lab origin, N m.

    References
    ----------
    .. [1] Kagami & Kuffner, *Digital Human Modeling on Bipedal Locomotion Function*, eq. (1).
    """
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
