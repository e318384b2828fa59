"""The paper's method: eq. (5)-(6), the stabilizer on the H7 scenario and on digital humans,
the H7 model, and the synthesize stage on the sample."""
import numpy as np
import pytest

from pipeline.body import human, robots
from pipeline.core import biped, footsteps, phantom, stabilize, walk_tables, zmp
from pipeline.stages import synthesize


def test_banded_solve_equals_a_dense_solve():
    rng = np.random.default_rng(1)
    n, dt = 60, 0.05
    a = rng.uniform(0.05, 0.09, n)
    e = rng.normal(0, 0.02, (n, 2))
    c = a[1:-1] / dt ** 2
    A = np.diag(1 + 2 * c) - np.diag(c[1:], -1) - np.diag(c[:-1], 1)    # row i: -c_i x_{i-1} + ... - c_i x_{i+1}
    dense = np.linalg.solve(A, e[1:-1])
    x = stabilize.solve_eq5(a, e, dt)
    assert np.all(x[[0, -1]] == 0)
    np.testing.assert_allclose(x[1:-1], dense, rtol=1e-12, atol=1e-15)


def test_eq5_on_a_cart_table():
    # a point mass at constant height z: ZMP = x - (z/g) x''. Shift it by x(t) = A sin(pi t / T):
    # the ZMP moves by e = A sin(pi t / T) (1 + (z/g)(pi/T)^2); eq. (5) must give x back.
    z, g, T, A = 0.8, 9.80665, 2.0, 0.05
    for dt, tol in ((0.05, 3e-4), (0.01, 1.5e-5)):
        t = np.arange(0, T + dt / 2, dt)
        x_true = A * np.sin(np.pi * t / T)
        e = x_true * (1 + z / g * (np.pi / T) ** 2)
        x = stabilize.solve_eq5(np.full(len(t), z / g), e, dt)
        assert np.abs(x - x_true).max() < tol * A / 0.05       # O(dt^2): the central difference (6)
    # and exactly (to rounding) when e is the discrete operator applied to x
    dt = 0.05
    t = np.arange(0, T + dt / 2, dt)
    x_true = A * np.sin(np.pi * t / T)
    e = x_true - z / g * zmp.second_difference(x_true, dt)
    np.testing.assert_allclose(stabilize.solve_eq5(np.full(len(t), z / g), e, dt), x_true, atol=1e-14)


@pytest.fixture(scope="module")
def h7():
    model, params = robots.load("h7")
    return model, params, biped.of_robot(model, params)


def test_h7_model(h7):
    import pinocchio as pin
    model, params, _ = h7
    assert model.nv - 6 == params["robot"]["published_dof"] == 30
    assert 55.0 <= human.total_mass(model) <= 57.0
    data = model.createData()
    q = pin.neutral(model)
    q[2] = params["robot"]["stand_height_m"]
    pin.framesForwardKinematics(model, data, q)
    head = next(l for l in params["links"] if l[0] == "head")
    top = data.oMi[model.getJointId("neck_pitch")].translation[2] + head[2][2] + head[3][2] / 2
    assert abs(top - params["robot"]["published_height_m"]) < 0.01
    for s in "lr":
        for w in ("heel", "toe"):
            assert abs(data.oMf[model.getFrameId(f"foot_{s}_{w}")].translation[2]) < 1e-12   # soles on the floor
    assert np.all(model.velocityLimit[6:] > 0) and np.all(model.effortLimit[6:] > 0)
    assert np.all(model.lowerPositionLimit[7:] < model.upperPositionLimit[7:])
    # the shipped URDF is the rendering of the parameters, and Pinocchio reads it the same
    assert (robots.ROBOTS / "h7.urdf").read_text() == robots.urdf(params)
    from_file = human.load_urdf(robots.ROBOTS / "h7.urdf")
    assert from_file.nq == model.nq and np.allclose(from_file.upperPositionLimit, model.upperPositionLimit)


def test_robot_readme_lists_every_assumption(h7):
    _, params, _ = h7
    assert robots.assumptions_markdown(params) in (robots.ROBOTS / "README.md").read_text()


@pytest.mark.parametrize("who", ["h7", "human"])
def test_leg_ik_recovers_known_angles(h7, who):
    if who == "h7":
        b = h7[2]
    else:
        b = biped.of_human(human.build_model(phantom.phantom_body(1.75, 75.0, "M")))
    rng = np.random.default_rng(3)
    n = 50
    legs = b.legs
    q = np.zeros((2, n, legs.parent.size))
    q[..., :biped.CHAIN] = rng.uniform(-0.3, 0.3, (2, n, biped.CHAIN))
    q[..., 3] = np.abs(q[..., 3]) * np.sign(legs.upper[:, None, 3]) + 0.3 * np.sign(legs.upper[:, None, 3])   # knee bent
    base_R = np.repeat(b.base_R[None], n, 0)
    base_p = np.tile(b.stand[:3], (n, 1))
    R, p, _ = biped.legs_fk(legs, base_R, base_p, q)
    sol = biped.solve_legs(legs, base_R, base_p, R[:, :, biped.CHAIN - 1], p[:, :, biped.CHAIN - 1],
                           biped.bent_guess(b, n), np.zeros_like(q))
    assert sol.error.max() < 1e-6
    np.testing.assert_allclose(sol.q, q[..., :biped.CHAIN], atol=1e-5)


def _check_walk(b, fs, method="paper", K=0.6, tol_m=1e-3, max_iter=20):
    walk = footsteps.plan(b, fs)
    feet = footsteps.foot_frames(walk.feet)
    res = stabilize.stabilize(b, walk.Q, feet, walk.target, walk.floor_z, fs.dt_s, K=K, tol_m=tol_m,
                              max_iter=max_iter, method=method)
    polys = walk_tables.support(b, walk.planted, walk.down, walk.heel_off)
    from pipeline.core import inverse_dynamics
    margin = np.array([inverse_dynamics.margin(P, z) for P, z in zip(polys, res.zmp)])[1:-1]
    target_margin = np.array([inverse_dynamics.margin(P, z) for P, z in zip(polys, walk.target)])
    return walk, res, margin, target_margin


def test_the_papers_h7_scenario(h7):
    model, _, b = h7
    fs = footsteps.forward(b, steps=4, step_m=0.28, swing_s=0.8, double_s=0.2, dt_s=0.05)
    walk, res, margin, target_margin = _check_walk(b, fs)
    log = res.log
    # measured: 27.6 / 76.8 mm initially, 12.4 / 34.4 after one iteration, 0.53 / 1.40 after 5
    # (the paper: 28.0 / 83.3, 11.8 / 31.6, 0.46 / 2.1 after 5)
    assert 15 < log[0]["mean_mm"] < 45 and log[0]["max_mm"] > 40
    assert 0.3 < log[1]["mean_mm"] / log[0]["mean_mm"] < 0.6
    assert res.converged and log[-1]["mean_mm"] < 1.0 and len(log) - 1 <= 6
    assert synthesize.foot_slide_m(b, res.Q, walk) < 1e-4
    assert target_margin.min() > 0.0 and margin.min() > 0.0
    # the stabilizer's ZMP (eq. 1 link by link) agrees with Pinocchio's centroidal dynamics
    V, A = zmp.velocities(model, res.Q, fs.dt_s)
    assert np.abs(zmp.model_zmp(model, res.Q, V, A) - res.zmp)[1:-1].max() < 1e-3
    # the faster option: under 0.1 mm mean and 0.5 mm max within 5 iterations
    _, fast, _, _ = _check_walk(b, fs, method="newton", tol_m=1e-4, max_iter=5)
    assert fast.log[-1]["mean_mm"] < 0.1 and fast.log[-1]["max_mm"] < 0.5 and len(fast.log) - 1 <= 5


def test_eq1_link_by_link_matches_pinocchio_at_a_fine_step(h7):
    model, _, b = h7
    fs = footsteps.forward(b, dt_s=0.005)
    walk = footsteps.plan(b, fs)
    z, _ = stabilize.link_zmp(biped.tree(model), walk.Q, fs.dt_s, walk.floor_z, zmp.gravity(model))
    V, A = zmp.velocities(model, walk.Q, fs.dt_s)
    # measured 0.034 mm at 5 ms (0.47 mm at 50 ms): both differences of the same motion, O(dt^2)
    assert np.abs(zmp.model_zmp(model, walk.Q, V, A) - z)[1:-1].max() < 1e-4


@pytest.mark.parametrize("height,mass,sex", [(1.75, 75.0, "M"), (1.20, 25.0, "F")])
def test_a_digital_human_walk(height, mass, sex):
    b = biped.of_human(human.build_model(phantom.phantom_body(height, mass, sex)))
    fs = footsteps.forward(b, step_m=synthesize.HUMAN_STEP_PER_LEG * (b.thigh_m + b.shank_m))
    walk, res, margin, target_margin = _check_walk(b, fs)
    assert res.converged and res.log[-1]["mean_mm"] < 1.0
    assert res.log[0]["mean_mm"] > 10 * res.log[-1]["mean_mm"]
    assert synthesize.foot_slide_m(b, res.Q, walk) < 1e-4
    assert target_margin.min() > 0.0 and margin.min() > 0.0


def test_a_step_out_of_reach_is_a_clear_error(h7):
    b = h7[2]
    with pytest.raises(ValueError, match="out of the leg's reach.*shorten the steps"):
        footsteps.plan(b, footsteps.forward(b, step_m=0.9))


def test_synthesize_on_the_sample(sample_db):
    from pipeline.store import catalog
    derived, _ = sample_db
    con = catalog.connect(derived)
    walks = con.execute("SELECT * FROM walks WHERE body_kind <> 'capture' ORDER BY walk_id").df()
    assert len(walks) >= 2 and set(walks.body_kind) == {"robot", "subject"}
    assert walks.converged.all() and (walks.final_mean_mm < 1.0).all() and (walks.min_margin_mm > 0).all()
    # planned walks keep their footprints to the micrometre; the robot walk of the capture,
    # slowed where its legs were too fast (its samples interpolated), to a millimetre
    planned = ~walks.walk_id.isin(["pycgm.subject01.Movement_trial"])
    assert (walks.foot_slide_mm[planned] < 0.1).all() and (walks.foot_slide_mm < 1.0).all()
    h7_walk = walks[walks.body == "h7"].iloc[0]
    log = con.execute("SELECT iteration, mean_mm FROM stabilization WHERE walk_id = ? AND variant = 'stabilized' ORDER BY iteration",
                      [h7_walk.walk_id]).df()
    assert log.iteration.tolist() == list(range(int(h7_walk.iterations) + 1))
    assert np.isclose(log.mean_mm.iloc[-1], h7_walk.final_mean_mm)
    n = con.execute("SELECT count(DISTINCT joint || dof) FROM joint_angles WHERE walk_id = ? AND variant = 'stabilized'",
                    [h7_walk.walk_id]).fetchone()[0]
    assert n == 30
    # the model ZMP of the stabilized variant follows the target; the initial one does not
    err = con.execute("""SELECT m.variant, avg(sqrt((m.x_m - t.x_m)^2 + (m.y_m - t.y_m)^2)) AS e
                         FROM zmp m JOIN zmp t USING (walk_id, variant, frame)
                         WHERE m.source = 'model' AND t.source = 'target' AND walk_id = ?
                         GROUP BY m.variant""", [h7_walk.walk_id]).df().set_index("variant").e
    assert err["stabilized"] < 0.002 < err["initial"]


def test_an_unreachable_target_stops_at_the_best_iterate(h7):
    """A target ZMP 1 m to the side for the middle third of the paper's walk: the paper's
    iteration cannot follow it and diverges; the result is its best iterate, its legs solved in
    full (measured 351 -> 148 mm mean at the 3rd; its legs cannot reach the feet there either),
    the log ending there, and the ZMP it reports is the one its configurations have (eq. 1,
    recomputed: before the leg IK returned the kinematics of its angles, 0.59 m off)."""
    b = h7[2]
    walk = footsteps.plan(b, footsteps.forward(b, dt_s=0.05))
    target = walk.target.copy()
    n = len(target)
    target[n // 3: 2 * n // 3, 1] += 1.0
    res = stabilize.stabilize(b, walk.Q, footsteps.foot_frames(walk.feet), target, walk.floor_z, 0.05, max_iter=20)
    means = [row["mean_mm"] for row in res.log]
    # the best is chosen on the iterations' one-pass legs; solved in full it may read a little
    # worse than an earlier one-pass figure, never worse than half the start
    assert not res.converged and len(means) < 21 and means[-1] < 0.5 * means[0]
    assert len(res.history) == res.log[-1]["iteration"]
    # the iterations before the best are those of a run stopped short of it (whose own last
    # iteration solves its legs in full, so it is left out)
    short = stabilize.stabilize(b, walk.Q, footsteps.foot_frames(walk.feet), target, walk.floor_z, 0.05,
                                max_iter=res.log[-1]["iteration"] - 1)
    assert [row["mean_mm"] for row in short.log[:-1]] == pytest.approx(means[:-2])
    z, _ = stabilize.link_zmp(biped.tree(b.model), res.Q, 0.05, walk.floor_z, zmp.gravity(b.model))
    assert np.abs(z - res.zmp)[1:-1].max() < 1e-6


def test_the_pelvis_takes_over_where_the_trunks_range_falls_short():
    """A digital human's planned walk asked for a ZMP 0.2 m to the side over its middle third:
    the trunk's lateral bending alone, held within TRUNK_RANGE (15 deg) of the walk's, leaves
    68.7 mm (measured; 55.6 mm with the joint's whole range), the pelvis shift goes on from there
    and converges (1.0 mm), one log numbered on, the feet on their footprints."""
    b = biped.of_human(human.build_model(phantom.phantom_body(1.75, 70.0, "M")))
    walk = footsteps.plan(b, footsteps.forward(b, steps=4, step_m=0.3, dt_s=0.02))
    target = walk.target.copy()
    n = len(target)
    target[n // 3: 2 * n // 3, 1] += 0.2
    trunk = stabilize.stabilize_trunk(b, walk.Q, target, walk.floor_z, 0.02)
    res, how = stabilize.compensate(b, walk.Q, footsteps.foot_frames(walk.feet), target, walk.floor_z, 0.02)
    assert not trunk.converged and trunk.log[-1]["mean_mm"] > 20
    assert how == "trunk+base" and res.converged and res.log[-1]["mean_mm"] < 1.0
    assert [row["iteration"] for row in res.log] == list(range(len(res.log)))
    assert len(res.history) == res.log[-1]["iteration"] and res.log[0]["mean_mm"] == trunk.log[0]["mean_mm"]
    assert synthesize.foot_slide_m(b, res.Q, walk) < 1e-4
    idx = [b.trunk[0], b.trunk_lateral[0]]
    for Q in (trunk.Q, res.Q):
        turn = np.abs(Q[:, idx] - walk.Q[:, idx]).max(axis=0)
        assert turn.max() <= stabilize.TRUNK_RANGE + 1e-12 and turn[1] > stabilize.TRUNK_RANGE - 1e-6
    # a walk whose trunk is already past its limit keeps that angle, never snapped to the limit
    Q0 = walk.Q.copy()
    Q0[:, idx[1]] = b.model.upperPositionLimit[idx[1]] + 0.4     # past the limit by more than the range
    past = stabilize.stabilize_trunk(b, Q0, walk.target, walk.floor_z, 0.02)
    assert past.Q[:, idx[1]].min() >= Q0[0, idx[1]] - stabilize.TRUNK_RANGE - 1e-12
    assert np.abs(past.Q[:, idx[1]] - Q0[:, idx[1]]).max() <= stabilize.TRUNK_RANGE + 1e-12


def test_a_base_shifted_past_the_legs_reach_drops_and_stays_down():
    """A digital human's planned walk asked for a ZMP 0.1 m ahead over its middle third: the
    base shift would overstretch the stance legs, so the base drops (reach_drop) and keeps that
    drop from one iteration to the next (measured from the initial height; measured from the
    last iteration's, it gave the drop back every other one: hips at 1.002 of the leg's
    length, the ankles 1.9 mm off their footprints). Every hip within REACH, the feet exact."""
    b = biped.of_human(human.build_model(phantom.phantom_body(1.75, 70.0, "M")))
    walk = footsteps.plan(b, footsteps.forward(b, steps=4, step_m=0.3, dt_s=0.02))
    target = walk.target.copy()
    n = len(target)
    target[n // 3: 2 * n // 3, 0] += 0.1
    feet = footsteps.foot_frames(walk.feet)
    res = stabilize.stabilize(b, walk.Q, feet, target, walk.floor_z, 0.02)
    _, Tp, _ = biped.leg_targets(b, feet, res.Q)
    _, p, _ = biped.legs_at(b, res.Q)
    assert res.converged and res.Q[:, 2].min() < walk.Q[:, 2].min() - 0.005      # it dropped (measured 13 mm)
    assert (np.linalg.norm(p[:, :, 0] - Tp, axis=-1) / b.leg_m[:, None]).max() <= stabilize.REACH + 1e-9
    assert np.linalg.norm(p[:, :, biped.CHAIN - 1] - Tp, axis=-1).max() < 1e-5
