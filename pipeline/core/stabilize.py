"""ZMP stabilization by torso compensation (Kagami & Kuffner §3.3). Pure functions.

Only the horizontal position of the upper body changes (the floating base with everything above
it moves together); the legs re-solve so that the feet stay where they are. Per axis, the ZMP
error e = target - model ZMP (eq. 1 on the full multi-link model) is turned into an upper-body
shift x^e by the linearised, decoupled ZMP equation (5)

    -(sum m_i z_i / sum m_i (z''_i + g)) x^e'' + x^e = e,

discretised by the central difference (6) into a tridiagonal system with x^e(0) = x^e(t_m) = 0
and solved by a banded solver in O(n). The paper's scheme applies K x^e (K < 1) and repeats
until the mean error at the control points is under the tolerance.

``method="newton"`` is the faster option: eq. (5) predicts the ZMP of the centre of mass, but a
shift of the base moves the centre of mass less than itself (the stance leg stays behind). The
legs' IK Jacobians give that gain per frame (d CoM / d base, feet fixed, ``com_gain``), and each
step solves eq. (5) for the centre-of-mass shift and divides by the gain: a Newton step on the
ZMP map with its Jacobian approximated by eq. (5) times the gain, taken in full (no K).

Where a leg would overstretch, the base also drops (``reach_drop``), and each leg joint stays
within a window of the initial walk (``leg_limits``). ``stabilize_trunk`` is the same
compensation made by the trunk's joints alone, for measured walks whose stance knee is straight.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_banded

from pipeline.core import biped as bp
from pipeline.core import zmp as zmpk


def eq5_banded(a: np.ndarray, dt: float) -> np.ndarray:
    """Build the banded form of eq. (5)-(6) for the interior samples.

    Row i reads -a_i/dt^2 x_{i-1} + (1 + 2 a_i/dt^2) x_i - a_i/dt^2 x_{i+1} = e_i, with
    a_i = z/(z''+g) (s^2); the shift is zero at both ends, so only the n - 2 interior samples
    are unknowns.

    Parameters
    ----------
    a : (n,) array_like
        Eq. (5)'s coefficient a_i = z/(z''+g) per sample, s^2 (``lever``).
    dt : float
        Sample period, s.

    Returns
    -------
    (3, n - 2) ndarray
        The tridiagonal matrix in ``scipy.linalg.solve_banded``'s (1, 1) layout (dimensionless):
        row 0 the super-diagonal, row 1 the diagonal, row 2 the sub-diagonal.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (5) and its
       central-difference discretisation (6).
    """
    c = np.asarray(a, float)[1:-1] / (dt * dt)
    ab = np.zeros((3, len(c)))
    ab[0, 1:] = -c[:-1]      # super-diagonal: row i's coefficient of x_{i+1}
    ab[1] = 1.0 + 2.0 * c
    ab[2, :-1] = -c[1:]      # sub-diagonal: row i+1's coefficient of x_i
    return ab


def solve_eq5(a: np.ndarray, e: np.ndarray, dt: float) -> np.ndarray:
    """Solve eq. (5)-(6) for the upper-body shift x^e that corrects the ZMP error e.

    The shift is zero at both ends; the tridiagonal system is solved by a banded solver in O(n).

    Parameters
    ----------
    a : (n,) array_like
        Eq. (5)'s coefficient z/(z''+g) per sample, s^2 (``lever``).
    e : (n,) or (n, k) array_like
        ZMP error (target - model ZMP), m; k axes solved at once (x, y).
    dt : float
        Sample period, s.

    Returns
    -------
    (n,) or (n, k) ndarray
        The shift x^e, like ``e``, m; zero in the first and last rows.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (5)-(6).
    """
    e = np.asarray(e, float)
    x = np.zeros_like(e)
    x[1:-1] = solve_banded((1, 1), eq5_banded(a, dt), e[1:-1])
    return x


@dataclass
class Result:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """What stabilization made of a walk.

    The final configurations, its model ZMP before and after (m), one log row per iteration.

    Parameters
    ----------
    Q : (n, nq) ndarray
        Final configurations: base position (m) and unit quaternion (x, y, z, w), joints (rad).
    zmp : (n, 2) ndarray
        Final model ZMP (x, y), m.
    initial_zmp : (n, 2) ndarray
        The model ZMP of the initial trajectory, m.
    log : list of dict
        One dict per iteration (0: the initial trajectory): ``iteration``, the ZMP error at the
        control points in mm (``mean_mm``, ``max_mm``, and per axis ``mean_x_mm``, ``max_x_mm``,
        ``mean_y_mm``, ``max_y_mm``) and ``elapsed_ms``, ms since the start.
    converged : bool
        Whether the mean ZMP error at the control points ended under the tolerance.
    history : list of ndarray, optional
        The model ZMP (n, 2), m, after each iteration, the last = ``zmp``; empty by default.
    """
    Q: np.ndarray           # (n, nq) final configurations
    zmp: np.ndarray         # (n, 2) final model ZMP
    initial_zmp: np.ndarray
    log: list               # one dict per iteration (0: the initial trajectory)
    converged: bool
    history: list = field(default_factory=list)   # the model ZMP (n, 2) after each iteration, the last = zmp


def link_zmp(tree: bp.Tree, Q: np.ndarray, dt: float, floor_z, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compute the ZMP and the centre of mass of configurations Q: eq. (1) over every link.

    The wrench is summed link by link (``pipeline.core.zmp.link_wrench``).

    Parameters
    ----------
    tree : biped.Tree
        The model's joint tree as arrays (``biped.tree``).
    Q : (n, nq) ndarray
        Configurations: base position (m) and unit quaternion (x, y, z, w), joints (rad).
    dt : float
        Sample period of ``Q``, s.
    floor_z : float or (n,) ndarray
        Height of the floor the ZMP lies on, m (one, or one per frame).
    g : (3,) ndarray
        Gravity, m/s^2 (``zmp.gravity``).

    Returns
    -------
    zmp : (n, 2) ndarray
        ZMP (x, y) on the floor z = floor_z, m.
    com : (n, 3) ndarray
        Whole-body centre of mass, m.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (1).
    """
    R, com = bp.tree_coms(tree, Q)
    force, moment = zmpk.link_wrench(tree.mass, com, R, tree.inertia, dt, g)
    c = (tree.mass[None, :, None] * com).sum(axis=1) / tree.mass.sum()
    return zmpk.zmp_of_wrench(force, moment, floor_z), c


@dataclass
class Upper:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """What the links off the legs contribute to eq. (1), for the base path base0.

    They only translate with the base while the stabilizer works, so a shift d(t) of it changes
    their force by m d'' and their moment by S x d'' + d x F + m d x d'' (S: first mass moment).

    Parameters
    ----------
    base0 : (n, 3) ndarray
        The base path the wrench was computed for, m.
    mass : float
        Total mass of the links off the legs, kg.
    force : (n, 3) ndarray
        Their share of the ground reaction force, N.
    moment : (n, 3) ndarray
        Their share of its moment about the lab origin, N m.
    first : (n, 3) ndarray
        Their first mass moment S = sum of m_i c_i, kg m.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (1).
    """
    base0: np.ndarray
    mass: float
    force: np.ndarray     # (n, 3) N
    moment: np.ndarray    # (n, 3) N m about the lab origin
    first: np.ndarray     # (n, 3) kg m, sum of m_i c_i


def upper_part(b: bp.Biped, tree: bp.Tree, Q: np.ndarray, dt: float, g: np.ndarray) -> Upper:
    """Compute the upper body's share of the ZMP equation's wrench over the walk Q.

    The upper body is everything but the legs; the wrench is eq. (1), link by link.

    Parameters
    ----------
    b : biped.Biped
        The model's legs (``b.legs.joints``: the joints left out).
    tree : biped.Tree
        The model's joint tree as arrays (``biped.tree``).
    Q : (n, nq) ndarray
        Configurations: base position (m) and unit quaternion (x, y, z, w), joints (rad).
    dt : float
        Sample period of ``Q``, s.
    g : (3,) ndarray
        Gravity, m/s^2.

    Returns
    -------
    Upper
        The links' mass, force, moment and first mass moment for the base path ``Q[:, :3]``.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (1).
    """
    R, p = bp.tree_fk(tree, bp.base_rotations(Q), Q[:, :3], Q, skip=b.legs.joints)
    keep = np.flatnonzero(~np.isin(np.append(tree.joints, 1), b.legs.joints))
    R, com = R[:, keep], p[:, keep]
    for j in range(3):          # + R c, column by column, skipping the zero components of c
        if np.any(tree.com[keep, j]):
            com += R[..., :, j] * tree.com[keep, None, j]
    force, moment = zmpk.link_wrench(tree.mass[keep], com, R, tree.inertia[keep], dt, g)
    m = tree.mass[keep]
    return Upper(Q[:, :3].copy(), float(m.sum()), force, moment, (m[None, :, None] * com).sum(axis=1))


def walk_zmp(b: bp.Biped, up: Upper, base_p: np.ndarray, sol: bp.LegSolution, dt: float, floor_z,
             g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compute the ZMP and the centre of mass of the walk with the base at base_p.

    The legs are as solved (``biped.solve_legs``). This is eq. (1) as ``zmp.model_zmp``, the
    upper body's part (``up``) reused, shifted with the base.

    Parameters
    ----------
    b : biped.Biped
        The model's legs.
    up : Upper
        The upper body's share of the wrench (``upper_part``).
    base_p : (n, 3) ndarray
        Base positions, m.
    sol : biped.LegSolution
        The legs solved for ``base_p`` (their joint frames at the solution).
    dt : float
        Sample period, s.
    floor_z : float or (n,) ndarray
        Height of the floor the ZMP lies on, m.
    g : (3,) ndarray
        Gravity, m/s^2.

    Returns
    -------
    zmp : (n, 2) ndarray
        ZMP (x, y) on the floor z = floor_z, m.
    com : (n, 3) ndarray
        Whole-body centre of mass, m.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (1).
    """
    legs = b.legs
    R, p = sol.R, sol.p
    n = len(base_p)
    com = p.copy()
    for j in range(3):          # R c column by column, skipping the zero components of c
        if np.any(legs.com[..., j]):
            com += R[..., :, j] * legs.com[:, None, :, j, None]
    com = com.transpose(1, 0, 2, 3).reshape(n, -1, 3)
    Rl = R.transpose(1, 0, 2, 3, 4).reshape(n, -1, 3, 3)
    f, m = zmpk.link_wrench(legs.mass.reshape(-1), com, Rl, legs.inertia.reshape(-1, 3, 3), dt, g)
    d = base_p - up.base0
    dd = zmpk.second_difference(d, dt)
    force = f + up.force + up.mass * dd
    first_up = up.first + up.mass * d
    moment = m + up.moment + zmpk.cross(first_up, dd) + zmpk.cross(d, up.force)
    first = first_up + (legs.mass.reshape(-1)[None, :, None] * com).sum(axis=1)
    return zmpk.zmp_of_wrench(force, moment, floor_z), first / (up.mass + legs.mass.sum())


def com_gain(b: bp.Biped, up: Upper, sol: bp.LegSolution) -> np.ndarray:
    """Compute the gain d CoM / d base along x and y with the ankles fixed.

    The upper body moves with the base, the legs' links by their IK's response
    dq = -J^-1 (d, 0) (the ankle's Jacobian); the feet do not move. ``method="newton"`` divides
    eq. (5)'s centre-of-mass shift by this gain.

    Parameters
    ----------
    b : biped.Biped
        The model's legs.
    up : Upper
        The upper body's share (its mass).
    sol : biped.LegSolution
        The legs' solution: joint frames and ankle Jacobians per frame.

    Returns
    -------
    (n, 2) ndarray
        The gains d CoM_x / d base_x and d CoM_y / d base_y per frame (dimensionless, m/m),
        clipped to [0.2, 1].
    """
    legs, C = b.legs, bp.CHAIN
    R, p = sol.R[:, :, :C], sol.p[:, :, :C]
    w = np.einsum("snkij,skj->snki", R, legs.axis[:, :C])
    c = p + np.einsum("snkij,skj->snki", R, legs.com[:, :C])
    two, n = R.shape[:2]
    rhs = np.zeros((two, n, 6, 2))
    rhs[..., 0, 0] = rhs[..., 1, 1] = -1.0
    dq = np.linalg.solve(np.swapaxes(sol.J, -1, -2), rhs)           # (2, n, C, 2)
    # link i moves by d + sum_{j <= i} dq_j w_j x (c_i - o_j); the last (the foot) not at all
    lever = np.cross(w[:, :, None, :, :], c[:, :, :, None, :] - p[:, :, None, :, :])   # (2, n, i, j, 3)
    lever = lever * np.tril(np.ones((C, C)))[None, None, :, :, None]
    move = np.einsum("snijx,snjd->snixd", lever, dq) + np.eye(3)[:, :2]
    move[:, :, C - 1] = 0.0
    m = legs.mass[:, :C]
    legs_share = np.einsum("si,snixd->nxd", m, move)
    total = up.mass + legs.mass.sum()
    G = (up.mass * np.eye(3)[None, :, :2] + legs_share) / total
    return np.clip(np.stack([G[:, 0, 0], G[:, 1, 1]], axis=1), 0.2, 1.0)


LIMIT_WINDOW = np.radians(30.0)   # how far the stabilizer may turn a leg joint from the initial walk
LIMIT_SLACK = np.radians(15.0)    # how far past the model's limits
REACH = 0.995          # of a leg's straight length: a knee kept at least ~11 deg from straight
REACH_SMOOTH_S = 0.2   # the base's drop is smoothed over this, so that it adds no jerk


def reach_drop(b: bp.Biped, base: np.ndarray, base_R: np.ndarray, ankle_p: np.ndarray, dt: float) -> np.ndarray:
    """Compute how far to lower the base so that no hip is out of reach of its ankle target.

    No hip may be farther than ``REACH`` of the leg's straight length from its ankle target:
    captured walks keep the stance knee nearly straight, so a horizontal shift of the upper body
    alone could pull a foot off its footprint. The drop is widened and smoothed over
    ``REACH_SMOOTH_S`` so that it adds no jerk, never less than what is needed.

    Parameters
    ----------
    b : biped.Biped
        The model's legs (hip placements, straight leg lengths ``b.leg_m``).
    base : (n, 3) ndarray
        Base positions, m.
    base_R : (n, 3, 3) ndarray
        Base rotations.
    ankle_p : (2, n, 3) ndarray
        The ankles' target positions (left, right), m.
    dt : float
        Sample period, s.

    Returns
    -------
    (n,) ndarray
        How far to lower the base, m (>= 0).
    """
    from scipy.ndimage import maximum_filter1d
    hip = base[None] + np.einsum("nij,sj->sni", base_R, b.legs.M[:, 0, :3, 3])
    allowed = REACH * b.leg_m[:, None]
    dxy2 = ((hip[..., :2] - ankle_p[..., :2]) ** 2).sum(-1)
    dz = hip[..., 2] - ankle_p[..., 2]
    need = np.clip(dz - np.sqrt(np.clip(allowed ** 2 - dxy2, 0.0, None)), 0.0, None).max(axis=0)
    if not need.any():
        return need
    w = max(3, int(round(REACH_SMOOTH_S / dt)) | 1)
    wide = maximum_filter1d(need, size=2 * w + 1, mode="nearest")
    k = np.hanning(w + 2)[1:-1]
    return np.maximum(np.convolve(np.pad(wide, w, mode="edge"), k / k.sum(), mode="same")[w:-w], need)


def within(lower, upper, q0: np.ndarray, window: float) -> tuple[np.ndarray, np.ndarray]:
    """Compute bounds within ``window`` of q0 and within the limits lower, upper.

    The bounds never exclude q0 itself: an angle already past a limit keeps it, and the bounds
    never invert.

    Parameters
    ----------
    lower : float or ndarray
        Lower limits, broadcastable to ``q0``, rad.
    upper : float or ndarray
        Upper limits, broadcastable to ``q0``, rad.
    q0 : ndarray
        The angles the bounds are around, rad.
    window : float
        How far from ``q0`` the bounds may reach, rad.

    Returns
    -------
    lo : ndarray
        Lower bounds, like ``q0``, rad.
    hi : ndarray
        Upper bounds, like ``q0``, rad.
    """
    return np.minimum(np.maximum(lower, q0 - window), q0), np.maximum(np.minimum(upper, q0 + window), q0)


def leg_limits(b: bp.Biped, q0: np.ndarray, one_sided_knee: bool = True,
               slack: float = LIMIT_SLACK, window: float = LIMIT_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """Compute the joint bounds for re-solving the legs of a walk whose leg angles are q0.

    Each joint stays within ``window`` of q0 (so the knee keeps its side of straight) and within
    the model's limits widened by ``slack`` (a measured walk may sit at a limit, where a foot
    would otherwise have no way to stay; a robot's limits are hard: 0). With ``one_sided_knee``
    the knee may not pass straight (a hyperextended one would flip sides as the base drops for
    reach).

    Parameters
    ----------
    b : biped.Biped
        The model's legs (their limits, rad).
    q0 : (2, n, CHAIN) ndarray
        The walk's leg chain angles (left, right), rad.
    one_sided_knee : bool, optional
        Keep the knee on its bending side of straight (default True).
    slack : float, optional
        How far past the model's limits a joint may go, rad (default ``LIMIT_SLACK``, 15 deg).
    window : float, optional
        How far from ``q0`` a joint may turn, rad (default ``LIMIT_WINDOW``, 30 deg).

    Returns
    -------
    lower : (2, n, CHAIN) ndarray
        Lower bounds, rad.
    upper : (2, n, CHAIN) ndarray
        Upper bounds, rad.
    """
    lo, hi = within(b.legs.lower[:, None] - slack, b.legs.upper[:, None] + slack, q0, window)
    if one_sided_knee:
        knee = 3
        bend = np.sign(b.legs.upper[:, knee])[:, None]
        lo[..., knee] = np.where(bend > 0, np.maximum(lo[..., knee], 0.0), lo[..., knee])
        hi[..., knee] = np.where(bend < 0, np.minimum(hi[..., knee], 0.0), hi[..., knee])
    return lo, hi


def lever(com: np.ndarray, floor_z, dt: float, g: np.ndarray) -> np.ndarray:
    """Compute eq. (5)'s coefficient sum m_i z_i / sum m_i (z''_i + g) = z_c / (z_c'' + g).

    z_c is the centre of mass's height over the floor; the denominator is kept at least
    1e-3 m/s^2.

    Parameters
    ----------
    com : (n, 3) ndarray
        Centre of mass, m.
    floor_z : float or (n,) ndarray
        Height of the floor, m.
    dt : float
        Sample period, s.
    g : (3,) ndarray
        Gravity, m/s^2 (its z component negative).

    Returns
    -------
    (n,) ndarray
        The coefficient per sample, s^2.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (5).
    """
    return (com[:, 2] - floor_z) / np.maximum(zmpk.second_difference(com[:, 2], dt) - g[2], 1e-3)


FOOT_TOL = 1e-5   # m and rad: how far the last iteration's ankles may be from their footprints


def _stats(e: np.ndarray) -> dict:
    e = e[1:-1]          # the control points: eq. (5) pins the shift at the two ends
    d = np.linalg.norm(e, axis=1)
    return {"mean_mm": 1e3 * d.mean(), "max_mm": 1e3 * d.max(),
            "mean_x_mm": 1e3 * np.abs(e[:, 0]).mean(), "max_x_mm": 1e3 * np.abs(e[:, 0]).max(),
            "mean_y_mm": 1e3 * np.abs(e[:, 1]).mean(), "max_y_mm": 1e3 * np.abs(e[:, 1]).max()}


def stabilize(b: bp.Biped, Q0: np.ndarray, feet: dict, target: np.ndarray, floor_z: np.ndarray, dt: float,
              K: float = 0.6, tol_m: float = 1e-3, max_iter: int = 20, method: str = "paper",
              tree: bp.Tree | None = None, slack: float = LIMIT_SLACK, window: float = LIMIT_WINDOW) -> Result:
    """Shift the upper body of the walk Q0 until the model's ZMP follows ``target``.

    The ankles keep their footstep frames ``feet``; where a leg would overstretch the base also
    drops (``reach_drop``). Each iteration solves eq. (5)-(6) for the ZMP error and applies
    ``K`` of the shift (``method="paper"``) or all of it divided by the centre of mass's gain
    (``method="newton"``, ``com_gain``), until the mean error at the control points is under
    ``tol_m``. Where the iterations diverge (the best iterate's error under 0.9 of the last's),
    the result is that iterate, its legs solved in full, if it is then still the better (the log
    and history end there).

    Parameters
    ----------
    b : biped.Biped
        The model's legs, feet and standing pose.
    Q0 : (n, nq) ndarray
        The walk's configurations: base position (m) and unit quaternion (x, y, z, w), joints
        (rad).
    feet : dict
        Side (``"l"``, ``"r"``) -> (n, 4, 4) ndarray: the footstep frames the ankles keep
        (homogeneous transforms, translation in m).
    target : (n, 2) ndarray
        Target ZMP (x, y), m.
    floor_z : (n,) ndarray
        Height of the support planes z = floor_z, m.
    dt : float
        Sample period, s.
    K : float, optional
        Gain of each step with ``method="paper"``, in (0, 1] (default 0.6).
    tol_m : float, optional
        Tolerance on the mean ZMP error at the control points, m (default 1e-3).
    max_iter : int, optional
        Most iterations (default 20).
    method : {"paper", "newton"}, optional
        ``"paper"``: K x^e; ``"newton"``: the full step divided by ``com_gain``.
    tree : biped.Tree or None, optional
        The model's joint tree as arrays; built from ``b.model`` when None.
    slack : float, optional
        How far past the model's limits a leg joint may go, rad (``leg_limits``; default
        ``LIMIT_SLACK``).
    window : float, optional
        How far from Q0's angle a leg joint may go, rad (``leg_limits``; default
        ``LIMIT_WINDOW``).

    Returns
    -------
    Result
        The stabilized configurations, the model ZMP before and after, the log and history.

    Raises
    ------
    ValueError
        For an unknown ``method`` or a ``K`` outside (0, 1].

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", §3.3, eq. (5)-(6).
    """
    if method not in ("paper", "newton"):
        raise ValueError(f"unknown stabilization method {method!r}; use paper or newton")
    if not 0.0 < K <= 1.0:
        raise ValueError(f"gain K = {K} must be in (0, 1]")
    t0 = time.perf_counter()
    tree = tree or bp.tree(b.model)
    g = zmpk.gravity(b.model)
    base = np.array(Q0[:, :3], float)
    base_R = bp.base_rotations(Q0)
    TR, Tp, below = bp.leg_targets(b, feet, Q0)
    q0 = below[..., :bp.CHAIN]
    limits = leg_limits(b, q0, slack=slack, window=window)
    legs = bp.solve_legs(b.legs, base_R, base, TR, Tp, q0, below, limits=limits)
    Q = bp.assemble(b, base, None, Q0, legs)
    up = upper_part(b, tree, Q, dt, g)
    z, com = walk_zmp(b, up, base, legs, dt, floor_z, g)
    initial = z
    stats = _stats(target - z)
    log = [dict(iteration=0, **stats, elapsed_ms=1e3 * (time.perf_counter() - t0))]
    history = []
    gain = com_gain(b, up, legs) if method == "newton" else 1.0
    best = (stats["mean_mm"], 0, base.copy(), legs.q.copy())
    for it in range(1, max_iter + 1):
        if stats["mean_mm"] < 1e3 * tol_m:
            break
        x = solve_eq5(lever(com, floor_z, dt, g), target - z, dt)
        base[:, :2] += (x / gain) if method == "newton" else K * x
        # the drop is measured from the initial height, not from the last iteration's dropped base
        # (which would give the drop back as soon as it had made the leg reachable)
        base[:, 2] = Q0[:, 2]
        base[:, 2] -= reach_drop(b, base, base_R, Tp, dt)
        # one kinematics pass per iteration (the legs then within ~0.1 mm, ~1 um of ZMP), then
        # the feet within FOOT_TOL before the iteration that stops is judged
        legs = bp.solve_legs(b.legs, base_R, base, TR, Tp, legs.q, below, start=legs, limits=limits, one_pass=True)
        z, com = walk_zmp(b, up, base, legs, dt, floor_z, g)
        stats = _stats(target - z)
        if (stats["mean_mm"] < 1e3 * tol_m or it == max_iter) and legs.error.max() > FOOT_TOL:
            legs = bp.solve_legs(b.legs, base_R, base, TR, Tp, legs.q, below, start=legs, limits=limits)
            z, com = walk_zmp(b, up, base, legs, dt, floor_z, g)
            stats = _stats(target - z)
        log.append(dict(iteration=it, **stats, elapsed_ms=1e3 * (time.perf_counter() - t0)))
        history.append(z)
        if stats["mean_mm"] < best[0]:
            best = (stats["mean_mm"], it, base.copy(), legs.q.copy())
    if best[1] < log[-1]["iteration"] and best[0] < 0.9 * stats["mean_mm"]:
        # the iteration diverged (a captured walk's robot, whose base alone compensates): it
        # stops at its best iterate, the legs solved in full there, if that is still the better
        it, b_base = best[1], best[2]
        b_legs = bp.solve_legs(b.legs, base_R, b_base, TR, Tp, best[3], below, limits=limits)
        b_z, _ = walk_zmp(b, up, b_base, b_legs, dt, floor_z, g)
        b_stats = _stats(target - b_z)
        if b_stats["mean_mm"] < stats["mean_mm"]:
            base, legs, z, stats = b_base, b_legs, b_z, b_stats
            log = log[:it] + [dict(iteration=it, **stats, elapsed_ms=1e3 * (time.perf_counter() - t0))]
            history = history[:it - 1] + [z] if it > 0 else []
    converged = stats["mean_mm"] < 1e3 * tol_m
    return Result(bp.assemble(b, base, None, Q0, legs), z, initial, log, converged, history)


TRUNK_EPS = 0.01   # rad, the finite step of the trunk's gain
TRUNK_RANGE = np.radians(15.0)   # how far the trunk's compensation may turn a trunk joint from the walk


def trunk_gain(b: bp.Biped, tree: bp.Tree, Q: np.ndarray) -> np.ndarray:
    """Compute the trunk's gain d CoM (x, y) / d (trunk flexion, lateral bending).

    By central differences, a step of ``TRUNK_EPS`` rad either way.

    Parameters
    ----------
    b : biped.Biped
        The model, with its trunk joints (``b.trunk``, ``b.trunk_lateral``).
    tree : biped.Tree
        The model's joint tree as arrays.
    Q : (n, nq) ndarray
        Configurations: base position (m) and unit quaternion (x, y, z, w), joints (rad).

    Returns
    -------
    (n, 2, 2) ndarray
        Per frame, rows CoM x, y and columns trunk flexion, lateral bending, m/rad.
    """
    cols = []
    for qi in (b.trunk[0], b.trunk_lateral[0]):
        c = []
        for h in (TRUNK_EPS, -TRUNK_EPS):
            Qh = Q.copy()
            Qh[:, qi] += h
            _, com = bp.tree_coms(tree, Qh)
            c.append((tree.mass[None, :, None] * com).sum(axis=1)[:, :2] / tree.mass.sum())
        cols.append((c[0] - c[1]) / (2 * TRUNK_EPS))
    return np.stack(cols, axis=-1)


def stabilize_trunk(b: bp.Biped, Q0: np.ndarray, target: np.ndarray, floor_z: np.ndarray, dt: float,
                    K: float = 0.6, tol_m: float = 1e-3, max_iter: int = 20, method: str = "paper",
                    tree: bp.Tree | None = None) -> Result:
    """Make the same compensation by the trunk alone.

    Eq. (5) gives the centre-of-mass shift per axis, the trunk's gain (d CoM / d lumbar flexion
    and lateral bending, ``trunk_gain``) turns it into trunk angles, and the pelvis and legs stay
    exactly as they were (so the feet cannot slide). For walks whose stance knee is nearly
    straight, as measured walking is, where moving the pelvis would pull a foot off its
    footprint or fold a knee backwards. ``method="paper"`` applies K of the step, ``"newton"``
    all of it with the gain re-evaluated each iteration. Each trunk joint stays within
    ``TRUNK_RANGE`` of its angle in Q0.

    Parameters
    ----------
    b : biped.Biped
        The model, with its trunk joints (``b.trunk``, ``b.trunk_lateral``).
    Q0 : (n, nq) ndarray
        The walk's configurations: base position (m) and unit quaternion (x, y, z, w), joints
        (rad).
    target : (n, 2) ndarray
        Target ZMP (x, y), m.
    floor_z : (n,) ndarray
        Height of the support planes, m.
    dt : float
        Sample period, s.
    K : float, optional
        Gain of each step with ``method="paper"`` (default 0.6).
    tol_m : float, optional
        Tolerance on the mean ZMP error at the control points, m (default 1e-3).
    max_iter : int, optional
        Most iterations (default 20).
    method : {"paper", "newton"}, optional
        ``"paper"``: K of the step; ``"newton"``: all of it, the gain re-evaluated.
    tree : biped.Tree or None, optional
        The model's joint tree as arrays; built from ``b.model`` when None.

    Returns
    -------
    Result
        The compensated configurations, the model ZMP before and after, the log and history.

    Raises
    ------
    ValueError
        When the model has no trunk joint, or for an unknown ``method``.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", eq. (5).
    """
    if b.trunk is None or b.trunk_lateral is None:
        raise ValueError(f"{b.model.name} has no trunk joint to compensate with; stabilize its base instead")
    if method not in ("paper", "newton"):
        raise ValueError(f"unknown stabilization method {method!r}; use paper or newton")
    t0 = time.perf_counter()
    tree = tree or bp.tree(b.model)
    g = zmpk.gravity(b.model)
    Q = np.array(Q0, float)
    idx = [b.trunk[0], b.trunk_lateral[0]]
    # within TRUNK_RANGE of the walk's own trunk: a model whose ZMP is off its target by
    # centimetres throughout (an unmeasured trunk, a mass distribution) would otherwise be
    # balanced by a trunk bent 45-60 deg back or 80-90 deg forward; the base takes the rest
    lo, hi = within(b.model.lowerPositionLimit[idx], b.model.upperPositionLimit[idx], Q0[:, idx], TRUNK_RANGE)
    z, com = link_zmp(tree, Q, dt, floor_z, g)
    initial = z
    log = [dict(iteration=0, **_stats(target - z), elapsed_ms=1e3 * (time.perf_counter() - t0))]
    history = []
    G = trunk_gain(b, tree, Q)
    converged = log[0]["mean_mm"] < 1e3 * tol_m
    for it in range(1, max_iter + 1):
        if converged:
            break
        x = solve_eq5(lever(com, floor_z, dt, g), target - z, dt)
        step = np.linalg.solve(G, x[..., None])[..., 0]
        Q[:, idx] = np.clip(Q[:, idx] + (step if method == "newton" else K * step), lo, hi)
        z, com = link_zmp(tree, Q, dt, floor_z, g)
        if method == "newton":
            G = trunk_gain(b, tree, Q)
        log.append(dict(iteration=it, **_stats(target - z), elapsed_ms=1e3 * (time.perf_counter() - t0)))
        history.append(z)
        converged = log[-1]["mean_mm"] < 1e3 * tol_m
    return Result(Q, z, initial, log, converged, history)


COMPENSATIONS = ("trunk", "base", "trunk+base")


def compensate(b: bp.Biped, Q0: np.ndarray, feet: dict, target: np.ndarray, floor_z: np.ndarray, dt: float,
               how: str = "trunk+base", K: float = 0.6, tol_m: float = 1e-3, max_iter: int = 20,
               method: str = "paper", tree: bp.Tree | None = None) -> tuple[Result, str]:
    """Stabilize the walk Q0 by ``how``, and say what compensated.

    ``how`` is ``"trunk"`` (``stabilize_trunk``), ``"base"`` (the paper's shift of the upper
    body, ``stabilize``, the ankles kept on their footstep frames ``feet``), or
    ``"trunk+base"``: the trunk first, and where its limits leave the error over the tolerance,
    the base from there (the log goes on, the result is the closer of the two).

    Parameters
    ----------
    b : biped.Biped
        The model's legs, feet and trunk.
    Q0 : (n, nq) ndarray
        The walk's configurations: base position (m) and unit quaternion (x, y, z, w), joints
        (rad).
    feet : dict
        Side (``"l"``, ``"r"``) -> (n, 4, 4) ndarray: the footstep frames the ankles keep when
        the base moves (homogeneous transforms, translation in m); unused by ``"trunk"``.
    target : (n, 2) ndarray
        Target ZMP (x, y), m.
    floor_z : (n,) ndarray
        Height of the support planes, m.
    dt : float
        Sample period, s.
    how : {"trunk", "base", "trunk+base"}, optional
        What compensates (``COMPENSATIONS``; default ``"trunk+base"``).
    K : float, optional
        Gain of each step with ``method="paper"`` (default 0.6).
    tol_m : float, optional
        Tolerance on the mean ZMP error at the control points, m (default 1e-3).
    max_iter : int, optional
        Most iterations of each compensation (default 20).
    method : {"paper", "newton"}, optional
        The step (see ``stabilize`` and ``stabilize_trunk``).
    tree : biped.Tree or None, optional
        The model's joint tree as arrays; built from ``b.model`` when None.

    Returns
    -------
    result : Result
        The stabilized walk; for ``"trunk+base"`` the log and history of both, numbered on.
    compensated : str
        What compensated: ``"trunk"``, ``"base"`` or ``"trunk+base"``.

    Raises
    ------
    ValueError
        For an unknown ``how``.

    References
    ----------
    .. [1] Kagami & Kuffner, "Digital Human Modeling on Bipedal Locomotion Function", §3.3.
    """
    if how not in COMPENSATIONS:
        raise ValueError(f"unknown compensation {how!r}; use one of {', '.join(COMPENSATIONS)}")
    tree = tree or bp.tree(b.model)
    args = dict(K=K, tol_m=tol_m, max_iter=max_iter, method=method, tree=tree)
    if how == "base":
        return stabilize(b, Q0, feet, target, floor_z, dt, **args), "base"
    res = stabilize_trunk(b, Q0, target, floor_z, dt, **args)
    if how == "trunk" or res.converged:
        return res, "trunk"
    more = stabilize(b, res.Q, feet, target, floor_z, dt, **args)
    if more.log[-1]["mean_mm"] >= res.log[-1]["mean_mm"]:
        return res, "trunk"
    done = res.log[-1]["iteration"]
    t_done = res.log[-1]["elapsed_ms"]
    log = res.log + [dict(row, iteration=done + row["iteration"], elapsed_ms=t_done + row["elapsed_ms"])
                     for row in more.log[1:]]
    return Result(more.Q, more.zmp, res.initial_zmp, log, more.converged, res.history + more.history), "trunk+base"
