"""Inverse kinematics and gait events: a phantom with known joint angles and contacts, and
Vicon's own Plug-in Gait angles and events in the same files."""
import numpy as np
import pandas as pd
import pytest
from conftest import phantom_walk_lab

from pipeline.body import human
from pipeline.core import gait_events, joint_angles
from pipeline.io.c3dtables import event_table, plate_tables
from pipeline.stages import kinematics
from pipeline.store import catalog

RATE = 100.0


@pytest.fixture(scope="module")
def phantom_lab(tmp_path_factory):
    model, Q, truth, derived = phantom_walk_lab(tmp_path_factory.mktemp("ik"), RATE)
    catalog.build(derived)
    return model, Q, truth, catalog.connect(derived)


def test_ik_recovers_the_phantom_walk(phantom_lab):
    model, Q, truth, con = phantom_lab
    a = con.execute("SELECT frame, joint || '_' || dof AS name, angle_rad FROM joint_angles "
                    "WHERE walk_id = 'phantom.p1.walk' AND joint != 'pelvis' AND dof != 'progression'").df()
    wide = a.pivot(index="frame", columns="name", values="angle_rad").sort_index()
    err = [wide[n].to_numpy() - Q[:, model.joints[model.getJointId(n)].idx_q] for n in wide.columns]
    rms_deg = np.degrees(np.sqrt(np.mean(np.square(err))))
    assert len(wide.columns) == 29 and rms_deg < 0.1, rms_deg
    rms_m = con.execute("SELECT rms_m FROM kinematics_quality WHERE capture_id = 'phantom.p1.walk' "
                        "AND marker = 'all'").fetchone()[0]
    assert rms_m < 1e-4


def test_plate_events_match_the_phantom_contacts(phantom_lab):
    model, Q, truth, con = phantom_lab
    ev = con.execute("SELECT side, event, frame FROM gait_events WHERE capture_id = 'phantom.p1.walk' "
                     "AND source = 'force_plate'").df()
    assert len(ev) >= 4
    for k, side in enumerate(("left", "right")):
        fz = truth["plates"][k]["force"][:, 2]
        loaded = (fz > 20.0).astype(int)
        on = np.flatnonzero(np.diff(loaded) == 1) + 2      # 1-based C3D frame of the first loaded sample
        off = np.flatnonzero(np.diff(loaded) == -1) + 2
        for kind, want in (("foot_strike", on), ("foot_off", off)):
            got = ev[(ev.side == side) & (ev.event == kind)]["frame"].to_numpy()
            assert len(got) and all(np.min(np.abs(want - g)) <= 1 for g in got), (side, kind, got, want)


def test_cycles_of_the_phantom(phantom_lab):
    *_, con = phantom_lab
    c = con.execute("SELECT * FROM gait_cycles WHERE capture_id = 'phantom.p1.walk'").df()
    assert len(c) >= 2
    # the phantom's period is 1.1 s and it moves at 1.2 m/s
    assert np.allclose(c["stride_time_s"], 1.1, atol=0.03)
    assert np.allclose(c["speed_m_s"], 1.2, atol=0.1)
    n = con.execute("SELECT count(*) FROM cycle_curves WHERE capture_id = 'phantom.p1.walk' "
                    "AND joint = 'knee_l' AND dof = 'flexion'").fetchone()[0]
    assert n == 101 * len(c)


def test_plugingait_marker_residuals(pig_results):
    rms = {k: float(v[5]["kinematics_quality"].set_index("marker").loc["all", "rms_m"]) for k, v in pig_results.items()}
    # issue 4: under 10 mm on average. Measured over the tracked markers of the ten trials:
    # 8.5-10.7 mm, mean 9.7 mm (10.4 on five of them with the static's shoulder centres and no
    # backward re-solve of a wrong start)
    assert np.mean(list(rms.values())) < 0.010, rms
    assert max(rms.values()) < 0.011, rms


def test_plugingait_sagittal_angles_against_vicon(pig_results):
    rows = pd.concat([v[5]["validation"].assign(trial=k) for k, v in pig_results.items()])
    sag = rows[rows.plane == "sagittal"]
    worst = sag.groupby(sag.joint.str[:-2])["rms"].max()
    mean = sag.groupby(sag.joint.str[:-2])["rms"].mean()
    # issue 4: under 5 deg. Measured means (deg): hip 2.0, knee 3.0, ankle 2.1; worst 4.5 (knee)
    assert mean["hip"] < 3.0 and mean["knee"] < 4.0 and mean["ankle"] < 3.0, mean
    assert worst.max() < 5.0, worst
    assert (sag["corr"] > 0.9).mean() > 0.9


def test_the_full_body_walk_s_right_arm_does_not_start_on_its_bounds(pig_results):
    """Plug-in Gait's FlatFoot-Full: its segment-by-segment start (a straight elbow) led the first
    frame's right arm onto its shoulder-rotation and elbow bounds (-90, -25 deg) at twice the
    arm's minimum's cost. ik.solve solves a first frame whose solution has angles on their bounds
    again from them mid-range: no frame's right shoulder rotation or elbow is on its bound
    (measured: 34 and 43 deg at the first frame; with the angles held on their bounds and no
    second start, every frame stayed there), and the walk fits its markers to under 9 mm RMS
    (measured: 8.76; 9.37 before)."""
    model, _, _, _, _, tabs = pig_results["PiG_Motion-FlatFoot-Full"]
    angles = tabs["joint_angles"]
    for joint, dof in (("shoulder_r", "internal_rotation"), ("elbow_r", "flexion")):
        i = model.joints[model.getJointId(f"{joint}_{dof}")].idx_q
        a = angles[(angles.joint == joint) & (angles.dof == dof)].angle_rad.to_numpy()
        assert len(a) > 300 and np.all(a > model.lowerPositionLimit[i] + 0.01), (joint, np.degrees(a[:3]))
    rms = float(tabs["kinematics_quality"].set_index("marker").loc["all", "rms_m"])
    assert rms < 0.009, rms


def test_dofs_no_fitted_marker_sees_stay_put(lab):
    """OpenSim's gait2354 walk as a lab keeps it: its IK setup weighs no arm marker and of the
    head only the marker on its top, near the neck's axis. Every arm DOF keeps one angle over the
    walk and the neck's rotation stays within 5 deg (measured: 0 and 0.65 deg). Before, each
    restart of the sweep turned the arms to their unweighted markers (ranges of 13-20 deg), and
    the neck's rotation, its stiffness 1.6e-5 m^2/rad^2 against a median of 0.55, swung from bound
    to bound in single steps (160 deg): a weight-0 marker now places no segment at a start, and a
    step's stiffness has a floor (ik.STEP_FLOOR)."""
    _, _, con = lab
    got = dict(con.execute(
        "SELECT joint || '_' || dof, degrees(max(angle_rad) - min(angle_rad)) FROM joint_angles WHERE walk_id LIKE "
        "'%gait2354%' AND variant = 'as_measured' AND regexp_matches(joint, '^(shoulder|elbow|wrist|neck)') "
        "GROUP BY ALL").fetchall())
    arms = {k: v for k, v in got.items() if not k.startswith("neck")}
    assert len(arms) == 12 and max(arms.values()) < 1e-6, arms
    assert got["neck_axial_rotation"] < 5.0, got


@pytest.mark.parametrize("motion, share, rms_deg", [("PiG_Motion-FlatFoot-Hole", 0.01, 0.15),
                                                    ("PiGKad_Motion_FootFlat", 0.01, 0.15),
                                                    ("PiG_Motion-FlatFoot-Full", 0.05, 0.3)])
def test_each_frame_stops_at_its_minimum(pig_results, motion, share, rms_deg):
    """ik.solve as the kinematics stage runs it (5 iterations a frame) stops near each frame's
    minimum: the same cost solved again from there to a gain of 1e-14, a joint moves by over 0.5
    deg in at most ``share`` of the frames, and no DOF by over ``rms_deg`` RMS (measured: 0.3 %
    and 0.11 deg on FlatFoot-Hole, 0 % and 0.11 on Kad's walk, 2.9 % and 0.26 on the full-body
    walk, its left wrist on its bound; the legs 0.11 at most). While a frame could end on a step
    of the Jacobian held from the frame before, whose iterations converge where its own gradient
    vanishes, 19.7 %, 13.5 % and 17.1 % of the frames stopped over 0.5 deg short, the hips'
    rotations 0.39, 0.23 and 0.18 deg RMS."""
    import pinocchio as pin

    from pipeline.core import ik
    model, ms, g, markers, _, _ = pig_results[motion]
    opts = joint_angles.KinematicsOptions()
    p = joint_angles.ik_problem(model, markers, g.point_rate, opts, untracked=joint_angles.untracked_labels(ms))
    Q, _, _ = ik.solve(model, p.markers, p.targets, weights=p.weights, max_iter=opts.max_iter, prior=p.prior)
    data = model.createData()
    off = []
    for i in np.flatnonzero(np.isfinite(p.targets).all(axis=2).any(axis=1)):
        q = ik.solve_frame(model, data, p.markers, p.targets[i], Q[i].copy(), p.weights, max_iter=200, rel_tol=1e-14,
                           tol=1e-12, angle_tol=1e-9, prior=p.prior)[0]
        off.append(np.degrees(np.abs(pin.difference(model, Q[i], q)[6:])))
    off = np.array(off)
    assert len(off) > 200
    assert (off.max(axis=1) > 0.5).mean() < share, (off.max(axis=1) > 0.5).mean()
    assert np.sqrt(np.mean(off ** 2, axis=0)).max() < rms_deg, np.sqrt(np.mean(off ** 2, axis=0)).max()


def test_foot_progression_against_plugingait(pig_results):
    """Issue 24: each foot's progression angle (the heel-toe line on the floor against the
    walking direction, internal +) against Plug-in Gait's FootProgressAngles on every fixture.
    Measured: mean RMS 9.1 deg left, 10.1 right, mostly an offset (ours 5-6 deg more external:
    the sole's axis of the static, not the ankle centre to the toe marker); correlation 0.77 and
    0.72. The sign is Plug-in Gait's: flipped, every correlation turns negative."""
    rows = pd.concat([v[5]["validation"].assign(trial=k) for k, v in pig_results.items()])
    fp = rows[rows.dof == "progression"]
    having = [k for k, v in pig_results.items() if v[4] is not None and (v[4].output == "LFootProgressAngles").any()]
    assert set(fp.joint) == {"foot_l", "foot_r"} and len(having) >= 5 and len(fp) == 2 * len(having)
    assert fp.groupby("joint")["rms"].mean().max() < 12.0 and fp["rms"].max() < 16.0
    assert fp.groupby("joint")["corr"].mean().min() > 0.6 and (fp["corr"] > 0).all()
    assert fp["mean_diff"].mean() < 0          # ours more external, as measured


@pytest.fixture(scope="module")
def pig_events(pig_results):
    """Per motion trial with events: (the file's events, ours from the gait stage)."""
    out = {}
    for name, (model, ms, g, markers, outputs, tabs) in pig_results.items():
        file_ev = gait_events.file_events(event_table(g, "c"))
        if file_ev:
            geometry, analog, plates = plate_tables(g, "c", [])
            out[name] = (file_ev, gait_events.analyse(model, "c", g.point_rate, tabs["joint_angles"], tabs["pelvis_pose"],
                                               plates, None, markers=markers, marker_set=ms, geometry=geometry,
                                               analog=analog)["gait_events"])
    return out


def _event_errors(pig_events, source: str, same_step: int) -> list[int]:
    """|ours - Vicon's| in frames for each file event that our ``source`` also found (within
    ``same_step`` frames: the same step, seen by both)."""
    diffs = []
    for file_ev, t in pig_events.values():
        ours = t[t.source == source]
        for side, kind, frame, *_ in file_ev:
            o = ours[(ours.side == side) & (ours.event == kind)]
            if len(o) and (o.frame - frame).abs().min() < same_step:
                diffs.append(int((o.frame - frame).abs().min()))
    return diffs


def test_events_from_plates_agree_with_vicon(pig_events):
    diffs = _event_errors(pig_events, "force_plate", 10)
    # issue 4 asks within 2 frames. Measured over the ten trials: 35 events, mean 0.5, all but one
    # within 2; PiGKadMed_Motion2's left strike is 3 frames after Vicon's, whose event precedes any
    # force on that plate (exactly 0 N until then). Without the floor plates' heel and toe rules a
    # foot landing beside a plate (FlatFoot-Hole, 9 frames) or rolling off it (FlatFoot-One, 3)
    # is timed by the plate
    assert len(diffs) >= 33 and np.mean(diffs) <= 0.6 and sum(d > 2 for d in diffs) <= 1 and max(diffs) <= 3, diffs


def test_kinematic_events_agree_with_vicon(pig_events):
    diffs = _event_errors(pig_events, "kinematics", 15)
    # issue 4 asks within 2 frames. Measured over the ten trials: 30 events, mean 1.2, all but two
    # within 2; FlatFoot-Hole's right strikes are 3 and 4 frames late: no right strike on a plate
    # there to calibrate Zeni's lag on, and the left's (7 frames) is not the right's (3-4)
    assert len(diffs) >= 28, diffs
    assert np.mean(diffs) <= 1.4 and sum(d > 2 for d in diffs) <= 2 and max(diffs) <= 4, diffs


def test_a_capture_that_fails_is_recorded_and_the_others_go_on(sample_db, tmp_path):
    """The pycgm walk's markers replaced by four unknown labels: kinematics fails on it with the
    reason in stage_failures, the run finishes, and the capture's old outputs are gone."""
    import shutil

    from pipeline import store
    from pipeline.store import schema
    derived, _ = sample_db
    work = tmp_path / "derived"
    shutil.copytree(derived, work)
    cid = "pycgm.subject01.Movement_trial"
    bogus = pd.DataFrame({"capture_id": cid, "frame": np.arange(1, 5, dtype=np.int32), "time_s": 0.0,
                          "marker": ["X1", "X2", "X3", "X4"], "x_m": 0.0, "y_m": 0.0, "z_m": 0.0, "residual_m": 0.0})
    store.write_parquet(store.table_path(work, "markers", "pycgm", cid), schema.to_arrow("markers", bogus))
    s = kinematics.run(work)
    assert s["failed"] == 1 and s["ok"] == s["captures"] - 1
    catalog.build(work)
    con = catalog.connect(work)
    (stage, got, error), = con.execute("SELECT * FROM stage_failures").fetchall()
    assert stage == "kinematics" and got == cid and "Movement_trial.c3d" in error and "markers" in error
    assert con.execute(f"SELECT count(*) FROM joint_angles WHERE walk_id = '{cid}' AND variant = 'as_measured'").fetchone()[0] == 0
    con.close()
    # the stages after it drop their outputs of the capture when they run
    from pipeline.stages import stabilize
    stabilize.run(work)
    catalog.build(work)
    con = catalog.connect(work)
    assert con.execute(f"SELECT count(*) FROM joint_angles WHERE walk_id = '{cid}'").fetchone()[0] == 0
    con.close()


def test_marker_jacobians_are_the_positions_central_differences():
    """ik.positions_and_jacobian: every marker's Jacobian column is the central difference of its
    position along that velocity DOF (pin.integrate, 1e-6), on the full-body phantom at a walking
    pose, base and joints; positions given back unchanged when passed in."""
    import pinocchio as pin

    from pipeline.core import ik, phantom
    body = phantom.phantom_body(1.70, 68.0, "M", marker_set="plugingait_fullbody")
    model = human.build_model(body)
    q = phantom.walking(model, body, 30, 100.0)[17]
    mm = ik.marker_model(model, sorted(body.markers))
    data = model.createData()
    p, J = ik.positions_and_jacobian(model, data, mm, q)
    h, fd = 1e-6, np.zeros_like(J)
    for k in range(model.nv):
        e = np.zeros(model.nv)
        e[k] = h
        up = ik.positions_and_jacobian(model, data, mm, pin.integrate(model, q, e), jac=False)[0]
        down = ik.positions_and_jacobian(model, data, mm, pin.integrate(model, q, -e), jac=False)[0]
        fd[:, :, k] = (up - down) / (2 * h)
    assert np.abs(J - fd).max() < 1e-8
    assert (np.abs(J).max(axis=(0, 1)) > 0.01).sum() > 30          # the markers see the DOFs
    assert ik.positions_and_jacobian(model, data, mm, q, p=p)[0] is p


def test_a_step_past_a_bound_holds_that_angle_and_solves_the_others_without_it():
    """ik.held_at_bounds: an angle on its lower bound that the free step would push below is held
    (its step 0) and the other DOFs' step is the damped system solved without it, to rounding;
    an angle on a bound that the step moves inward, and a step no bound stops, are left as they
    are. The system is a random positive definite one (6 base DOFs and 4 joints)."""
    from scipy.linalg import cholesky

    from pipeline.core import ik
    rng = np.random.default_rng(7)
    M = rng.normal(size=(10, 10))
    A = M @ M.T + 0.5 * np.eye(10)
    g = rng.normal(size=10)
    factor = cholesky(A, lower=True)
    free = np.linalg.solve(A, g)
    lo, hi = np.full(4, -1.0), np.full(4, 1.0)
    inside = np.zeros(4)
    assert ik.held_at_bounds(factor, g, free, inside, lo, hi) is free
    j = int(np.argmax(np.abs(free[6:])))                 # the joint the step moves most
    q = inside.copy()
    q[j] = lo[j] if free[6 + j] < 0 else hi[j]           # on the bound the step pushes past
    step = ik.held_at_bounds(factor, g, free, q, lo, hi)
    keep = np.r_[np.arange(6), 6 + np.delete(np.arange(4), j)]
    assert step[6 + j] == 0.0
    assert np.allclose(step[keep], np.linalg.solve(A[np.ix_(keep, keep)], g[keep]), atol=1e-12, rtol=0)
    q[j] = hi[j] if free[6 + j] < 0 else lo[j]           # on the other bound: the step moves it inward
    assert np.array_equal(ik.held_at_bounds(factor, g, free, q, lo, hi), free)


def test_the_held_step_is_the_step_s_minimum_within_the_bounds():
    """ik.held_at_bounds with several angles on their bounds is the minimum of the step's
    quadratic model 1/2 d^T A d - g^T d with each of them kept from moving past its bound (a
    bounded quadratic program, solved here by trying every set of held angles against its
    optimality conditions), on 300 random systems with 4 joints each on its lower bound, its
    upper one or neither; the same with a cache shared by every step on one factor. Holding
    every angle the step pushes out, and never letting one go, failed on about a third of the
    systems with two or more held (a helper's measurement)."""
    import itertools

    from scipy.linalg import cholesky

    from pipeline.core import ik

    def bounded_minimum(A, g, at_lo, at_hi):
        bounded = [j for j in range(len(g) - 6) if at_lo[j] or at_hi[j]]
        for r in range(len(bounded) + 1):
            for held in itertools.combinations(bounded, r):
                keep = [i for i in range(len(g)) if i - 6 not in held]
                d = np.zeros(len(g))
                d[keep] = np.linalg.solve(A[np.ix_(keep, keep)], g[keep])
                grad = A @ d - g
                inside = all(d[6 + j] >= -1e-12 if at_lo[j] else d[6 + j] <= 1e-12 for j in bounded if j not in held)
                pushed = all(grad[6 + j] >= -1e-12 if at_lo[j] else grad[6 + j] <= 1e-12 for j in held)
                if inside and pushed:
                    return d
        raise AssertionError("no minimum")

    rng = np.random.default_rng(3)
    lo, hi = -np.ones(4), np.ones(4)
    for _ in range(300):
        M = rng.normal(size=(10, 10))
        A, g = M @ M.T + 0.3 * np.eye(10), rng.normal(size=10)
        q = rng.choice([-1.0, 1.0, 0.0], size=4)
        factor, free, cache = cholesky(A, lower=True), np.linalg.solve(A, g), {}
        want = bounded_minimum(A, g, q <= lo, q >= hi)
        assert np.allclose(ik.held_at_bounds(factor, g, free, q, lo, hi), want, atol=1e-9, rtol=0)
        assert np.allclose(ik.held_at_bounds(factor, g, free, q, lo, hi, cache), want, atol=1e-9, rtol=0)
        assert np.allclose(ik.held_at_bounds(factor, g, free, q, lo, hi, cache), want, atol=1e-9, rtol=0)


def test_frames_tracked_in_a_wrong_basin_are_solved_again_backwards():
    """ik.backfill: the phantom's walk with its first 12 frames' right arm turned round (as a
    forward sweep that starts in a wrong basin leaves it) comes back to the truth, solved
    backwards from the first typical frame; the other frames are left as they were."""
    from pipeline.core import ik, phantom
    body = phantom.phantom_body(1.70, 68.0, "M", marker_set="plugingait_fullbody")
    model = human.build_model(body)
    Q = phantom.walking(model, body, 60, 100.0)
    labels = sorted(body.markers)
    mm = ik.marker_model(model, labels)
    data = model.createData()
    targets = np.stack([ik.positions_and_jacobian(model, data, mm, q, jac=False)[0] for q in Q])
    w = np.ones(len(mm.labels))
    bad = Q.copy()
    for name, turn in (("shoulder_r_internal_rotation", 1.2), ("elbow_r_flexion", 0.9)):
        i = model.joints[model.getJointId(name)].idx_q
        bad[:12, i] = np.clip(bad[:12, i] + turn, model.lowerPositionLimit[i], model.upperPositionLimit[i])
    res = np.stack([np.linalg.norm(targets[i] - ik.positions_and_jacobian(model, data, mm, q, jac=False)[0], axis=1)
                    for i, q in enumerate(bad)])
    assert res[:12].max() > 0.05 and res[12:].max() < 1e-9
    iters = np.zeros(len(Q), dtype=int)
    ik.backfill(model, data, mm, targets, w, bad, res, iters, 10, None)
    assert res.max() < 1e-4, res.max(axis=1)
    assert np.abs(bad[12:] - Q[12:]).max() == 0.0 and (iters[:12] > 0).all() and (iters[12:] == 0).all()


@pytest.mark.parametrize("turn_deg, duration_s", [(20.0, 4.0), (360.0, 6.0)])
def test_a_torso_without_markers_is_held_upright_against_the_pelvis_sway(turn_deg, duration_s):
    """A lower-body marker set leaves the torso without markers. Analytic case: a pelvis tilted
    12 deg forward, its obliquity swinging +-6 deg and its rotation +-8 deg at 1 Hz, heading
    turning steadily (a curved path, 20 deg over 4 s, or a full circle over 6 s). By
    Pinocchio's forward kinematics of the held walk, the torso's long axis stays within 1 deg
    of vertical (riding on the pelvis it leaned 12-16 deg), its heading follows the slow turn
    within 2 deg (the 1 Hz sway was 8), and the lumbar axial rotation stays within 12 deg (the
    sway's counter-rotation; a heading filtered across the turn's wrap would spin the torso)."""
    import pinocchio as pin
    from scipy.spatial.transform import Rotation

    from pipeline.core import phantom
    model = human.build_model(phantom.phantom_body())
    t = np.arange(0.0, duration_s, 1 / RATE)
    yaw = np.radians(turn_deg) * t / t[-1]
    pelvis = Rotation.from_euler("ZXY", np.column_stack([
        yaw + np.radians(8.0) * np.sin(2 * np.pi * t),        # rotation, turned about the vertical
        np.radians(6.0) * np.sin(2 * np.pi * t),              # obliquity
        np.zeros_like(t)]))
    tilt = Rotation.from_rotvec([0.0, 0.0, -np.radians(12.0)])    # the pelvis frame's z is lateral
    Q = np.tile(pin.neutral(model), (len(t), 1))
    # the digital human's pelvis frame: x forward, y up, z right, in the z-up lab
    lab = Rotation.from_matrix(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]))
    Q[:, 3:7] = (pelvis * lab * tilt).as_quat()
    held = joint_angles.held_torso(model, Q, RATE)
    data = model.createData()
    torso = model.getJointId("lumbar_axial_rotation")
    lean, lean_before, heading = [], [], []
    inner = slice(50, -50)         # the filter's ends
    for k in range(len(t))[inner]:
        pin.forwardKinematics(model, data, Q[k])
        lean_before.append(np.degrees(np.arccos(np.clip(data.oMi[torso].rotation[2, 1], -1, 1))))
        pin.forwardKinematics(model, data, held[k])
        R = data.oMi[torso].rotation
        lean.append(np.degrees(np.arccos(np.clip(R[2, 1], -1, 1))))
        heading.append(np.arctan2(R[1, 0], R[0, 0]))
    assert min(lean_before) > 11.0
    assert max(lean) < 1.0, max(lean)
    assert np.degrees(np.max(np.abs(np.unwrap(heading) - yaw[inner]))) < 2.0
    axial = held[:, model.joints[torso].idx_q]
    assert np.degrees(np.abs(axial[inner]).max()) < 12.0


def test_a_force_its_file_gives_a_foot_is_that_foot_s_and_the_others_the_nearest():
    """plate_contacts: two forces on no plate surface (OpenSim ExternalForces), both with their
    centre of pressure under the left foot; the first's file applies it to the right foot
    (plates.applied_to), so its contact is the right foot's; the second, unassigned, is the
    left's, the foot nearest its centre of pressure."""
    frames = np.arange(1, 51)
    n = len(frames)
    feet = {"left": {"heel": np.tile([0.0, 0.1, 0.0], (n, 1)), "toe": np.tile([0.2, 0.1, 0.0], (n, 1))},
            "right": {"heel": np.tile([0.6, -0.1, 0.0], (n, 1)), "toe": np.tile([0.8, -0.1, 0.0], (n, 1))}}
    loaded = (frames >= 10) & (frames < 30)
    rows = [pd.DataFrame({"plate": plate, "frame": frames, "time_s": (frames - 1) / RATE,
                          "fz_n": np.where(loaded, 600.0, 0.0), "cop_x_m": np.where(loaded, 0.1, np.nan),
                          "cop_y_m": np.where(loaded, 0.1, np.nan)}) for plate in (1, 2)]
    geometry = pd.DataFrame({"plate": [1, 2], "centre_z_m": np.nan, "applied_to": ["right", None],
                             **{f"corner{k}_{a}_m": np.nan for k in range(1, 5) for a in "xy"}})
    contacts = gait_events.plate_contacts(pd.concat(rows), feet, frames, RATE, gait_events.GaitOptions(20.0), geometry)
    assert [(c[0], c[1], c[2], c[3]) for c in contacts] == [(1, "right", 10, 30), (2, "left", 10, 30)]


def test_a_marker_put_back_elsewhere_on_its_segment_drifts_by_what_it_moved():
    """marker_rigidity: three markers on one joint and two on another, seen rigidly moved about
    (the walk) except one, 50 mm further from its partners along their line in every frame: that
    marker and its partner on the line drift by 50 mm, the third by what its own distances moved;
    the other segment's markers by nothing; a marker alone on its joint is NaN. With the moved
    marker not fitted, it pairs with none and its partners are rigid."""
    from scipy.spatial.transform import Rotation

    from pipeline.core import ik
    from pipeline.core.joint_angles import marker_rigidity
    offset = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.2, 0], [0, 0, 0], [0, 0.3, 0], [0.05, 0.05, 0.05]])
    mm = ik.MarkerModel(labels=list("ABCDEF"), joint=np.array([1, 1, 1, 2, 2, 3]), offset=offset,
                        support=np.zeros((6, 1), bool), segment=["s1"] * 3 + ["s2"] * 2 + ["s3"])
    n = 40
    turns = Rotation.random(n, random_state=1).as_matrix()
    seen = np.einsum("nij,mj->nmi", turns, offset) + np.random.default_rng(2).normal(size=(n, 1, 3))
    moved = offset.copy()
    moved[1, 0] += 0.05                                 # B: 50 mm further from A along A-B
    seen[:, 1] = np.einsum("nij,j->ni", turns, moved[1]) + (seen[:, 0] - np.einsum("nij,j->ni", turns, offset[0]))
    seen[:5, 3] = np.nan                                # D unseen a while: its median over the rest
    got = marker_rigidity(mm, seen)
    bc = np.linalg.norm(moved[1] - offset[2]) - np.linalg.norm(offset[1] - offset[2])
    np.testing.assert_allclose(got[:5], [0.05, 0.05, bc, 0.0, 0.0], atol=1e-12)
    assert np.isnan(got[5])
    # B not fitted (untracked): no pair with it, A and C rigid, B itself NaN
    untracked_b = marker_rigidity(mm, seen, np.array([True, False, True, True, True, True]))
    np.testing.assert_allclose(untracked_b[[0, 2, 3, 4]], 0.0, atol=1e-12)
    assert np.isnan(untracked_b[1]) and np.isnan(untracked_b[5])
