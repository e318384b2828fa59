"""The baseline: Kajita et al. 2003, *Biped walking pattern generation by using preview control
of zero-moment point* (ICRA 2003), written from the paper's equations for the benchmark.

The cart-table model (eq. 7-8 there): a point mass at constant height z_c with jerk u as input,
    x_{k+1} = A x_k + B u_k,  p_k = C x_k,  x = (c, c', c''),  C = (1, 0, -z_c/g),
and the preview servo (eq. 12-15, after Katayama et al. 1985): with the integral of the ZMP
error in the state, the gains of the discrete Riccati equation and the preview gains G_p(j)
over N future samples of the reference,
    u_k = -G_i sum_{i<=k} (p_i - p_ref_i) - G_x x_k - sum_{j=1..N} G_p(j) p_ref_{k+j}.
Per axis, decoupled. Q_e = 1, R = 1e-6 as in the paper; preview 1.6 s.
"""
import numpy as np
from scipy.linalg import solve_discrete_are


def gains(dt: float, zc: float, g: float = 9.80665, preview_s: float = 1.6, qe: float = 1.0, r: float = 1e-6):
    A = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([[dt ** 3 / 6], [dt * dt / 2], [dt]])
    C = np.array([[1.0, 0.0, -zc / g]])
    At = np.block([[np.eye(1), C @ A], [np.zeros((3, 1)), A]])
    Bt = np.vstack([C @ B, B])
    Q = np.zeros((4, 4))
    Q[0, 0] = qe
    P = solve_discrete_are(At, Bt, Q, np.array([[r]]))
    S = np.linalg.inv(r + Bt.T @ P @ Bt)
    K = S @ Bt.T @ P @ At
    Gi, Gx = K[0, 0], K[0, 1:]
    Ac = At - Bt @ K
    X = -Ac.T @ P @ np.array([[1.0], [0.0], [0.0], [0.0]])
    N = int(round(preview_s / dt))
    Gp = np.empty(N)
    Gp[0] = -Gi
    for j in range(1, N):
        Gp[j] = (S @ Bt.T @ X)[0, 0]
        X = Ac.T @ X
    return A, B, C, Gi, Gx, Gp


def com_path(p_ref: np.ndarray, dt: float, zc: float, x0: np.ndarray | None = None) -> np.ndarray:
    """(n, k) centre-of-mass path whose cart-table ZMP follows p_ref (n, k), one axis per column;
    the reference is held at its last value beyond the end."""
    A, B, C, Gi, Gx, Gp = gains(dt, zc)
    n, k = p_ref.shape
    N = len(Gp)
    ref = np.vstack([p_ref, np.repeat(p_ref[-1:], N, 0)])
    out = np.empty((n, k))
    for axis in range(k):
        x = np.array([ref[0, axis] if x0 is None else x0[axis], 0.0, 0.0])
        e = 0.0
        for i in range(n):
            out[i, axis] = x[0]
            e += (C @ x)[0] - ref[i, axis]
            u = -Gi * e - Gx @ x - Gp @ ref[i + 1:i + 1 + N, axis]
            x = A @ x + B[:, 0] * u
    return out
