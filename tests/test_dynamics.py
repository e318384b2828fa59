"""Dynamics: ZMP, inverse dynamics and residuals against hand-worked cases, the phantom (whose
plates carry exactly what its motion needs) and Vicon's own moments."""
import numpy as np
import pandas as pd
import pytest
from conftest import phantom_walk_lab, shared_path

from pipeline.body import human
from pipeline.core import inverse_dynamics, phantom, zmp
from pipeline.io.c3dtables import plate_tables
from pipeline.stages import dynamics
from pipeline.store import catalog

RATE = 100.0


def test_zmp_of_a_body_at_rest_is_its_centre_of_mass():
    import pinocchio as pin
    body = phantom.phantom_body(1.75, 75.0)
    model = human.build_model(body)
    Q = phantom.standing(model, body, 3)
    V = A = np.zeros((3, model.nv))
    force, moment, com = zmp.required_wrench(model, Q, V, A)
    assert force[:, 2] == pytest.approx(75.0 * 9.80665)
    xy = zmp.zmp_of_wrench(force, moment, floor_z=0.0)
    assert np.allclose(xy, com[:, :2], atol=1e-9)
    # on a floor 0.1 m lower the ZMP of a still body does not move
    assert np.allclose(zmp.zmp_of_wrench(force, moment, floor_z=-0.1), com[:, :2], atol=1e-9)
    del pin


def test_double_pendulum_torques_by_hand():
    """Point masses m1, m2 at the ends of links l1, l2 in the vertical x-y plane, angles from
    the horizontal; the textbook equations of motion against RNEA on velocities and
    accelerations from zmp.velocities."""
    import pinocchio as pin
    m1, m2, l1, l2, g = 2.0, 1.5, 0.6, 0.4, 9.81
    model = pin.Model()
    model.gravity = pin.Motion(np.array([0.0, -g, 0.0, 0.0, 0.0, 0.0]))
    j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "j1")
    model.appendBodyToJoint(j1, pin.Inertia(m1, np.array([l1, 0, 0]), np.zeros((3, 3))), pin.SE3.Identity())
    j2 = model.addJoint(j1, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([l1, 0, 0])), "j2")
    model.appendBodyToJoint(j2, pin.Inertia(m2, np.array([l2, 0, 0]), np.zeros((3, 3))), pin.SE3.Identity())
    t = np.arange(0, 1, 1e-3)
    q1, q2 = 0.3 * np.sin(2 * np.pi * t), 0.5 + 0.4 * np.cos(3 * t)
    Q = np.column_stack([q1, q2])
    V, A = zmp.velocities(model, Q, 1e-3)
    data = model.createData()
    tau = np.array([pin.rnea(model, data, Q[i], V[i], A[i]) for i in range(len(t))])
    d1, d2 = V[:, 0], V[:, 1]
    a1, a2 = A[:, 0], A[:, 1]
    c2, s2 = np.cos(q2), np.sin(q2)
    t1 = ((m1 + m2) * l1 ** 2 * a1 + m2 * l2 ** 2 * (a1 + a2) + m2 * l1 * l2 * (2 * a1 + a2) * c2
          - m2 * l1 * l2 * (2 * d1 * d2 + d2 ** 2) * s2 + (m1 + m2) * g * l1 * np.cos(q1) + m2 * g * l2 * np.cos(q1 + q2))
    t2 = m2 * l2 ** 2 * (a1 + a2) + m2 * l1 * l2 * a1 * c2 + m2 * l1 * l2 * d1 ** 2 * s2 + m2 * g * l2 * np.cos(q1 + q2)
    assert np.allclose(tau[:, 0], t1, atol=1e-9) and np.allclose(tau[:, 1], t2, atol=1e-9)
    # and the finite differences themselves: analytic rates within 0.1 %
    assert np.abs(V[5:-5, 0] - 0.6 * np.pi * np.cos(2 * np.pi * t[5:-5])).max() < 1e-3 * 0.6 * np.pi


@pytest.fixture(scope="module")
def phantom_dynamics(tmp_path_factory):
    model, Q, truth, derived = phantom_walk_lab(tmp_path_factory.mktemp("dyn"), RATE)
    catalog.build(derived)
    return model, Q, truth, derived, catalog.connect(derived)


def _truth_torques(model, Q, truth):
    """The phantom's joint torques by Pinocchio's own RNEA, frame by frame, with each loaded
    plate's wrench (its force at its centre of pressure plus its free moment, as written into the
    phantom's C3D; the free moment is about the vertical) applied to its foot as an external force, and velocities and accelerations by
    central differences on the configuration manifold: none of inverse_dynamics' code."""
    import pinocchio as pin
    data = model.createData()
    dt = 1.0 / RATE
    feet = [model.getJointId("ankle_l_inversion"), model.getJointId("ankle_r_inversion")]
    tau = np.full((len(Q), model.nv), np.nan)
    for i in range(1, len(Q) - 1):
        v = pin.difference(model, Q[i - 1], Q[i + 1]) / (2 * dt)
        a = (pin.difference(model, Q[i], Q[i + 1]) - pin.difference(model, Q[i - 1], Q[i])) / dt ** 2
        pin.forwardKinematics(model, data, Q[i])
        fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            fext.append(pin.Force.Zero())
        for k, joint in enumerate(feet):
            if truth["share"][i, k] > 0:
                plate = truth["plates"][k]
                f, cop, free = plate["force"][i], plate["cop"][i], plate["free_moment"][i]
                moment = np.cross(cop, f) + np.array([0.0, 0.0, free])      # about the lab origin, N m
                fext[joint] = fext[joint] + data.oMi[joint].actInv(pin.Force(f, moment))
        tau[i] = pin.rnea(model, data, Q[i], v, a, fext)
    return tau


def test_torques_by_jacobians_equal_rnea_with_external_forces(phantom_dynamics):
    """Without joint forces asked, inverse_dynamics applies the plates through each foot's world
    Jacobian (tau -= J^T w) instead of as RNEA's external forces: the same torques and base
    placement, to rounding, on the phantom's walk with its plates on both feet and a carried
    load's extra moment; and both equal Pinocchio's own RNEA with the plates as hand-built
    external forces (_truth_torques), where a carried load adds nothing."""
    model, Q, truth, derived, con = phantom_dynamics
    tau_true = _truth_torques(model, Q, truth)
    V, A = zmp.velocities(model, Q, 1.0 / RATE)
    F = np.stack([truth["plates"][k]["force"] for k in range(2)], axis=1)
    C = np.stack([truth["plates"][k]["cop"] for k in range(2)], axis=1)
    T = np.stack([truth["plates"][k]["free_moment"] for k in range(2)], axis=1)
    carrier = np.where(truth["share"] > 0, np.array(["left", "right"])[None, :], "").astype(object)
    extra = np.random.default_rng(1).normal(0.0, 5.0, F.shape)
    for M_extra in (None, extra):
        tau, fj, base = inverse_dynamics.inverse_dynamics(model, Q, V, A, F, C, T, carrier, None, M_extra)
        tau_j, fj_j, base_j = inverse_dynamics.inverse_dynamics(model, Q, V, A, F, C, T, carrier, [], M_extra)
        assert fj_j.shape == (len(Q), 0, 6) and (carrier != "").any(axis=1).mean() > 0.9
        assert np.abs(tau_j - tau).max() < 1e-8 * max(1.0, np.abs(tau).max())
        assert np.abs(base_j - base).max() < 1e-12
        if M_extra is None:
            inner = slice(1, len(Q) - 1)
            scale = np.nanmax(np.abs(tau_true[inner, 6:]))
            assert np.nanmax(np.abs(tau_j[inner, 6:] - tau_true[inner, 6:])) < 1e-6 * scale


def test_model_zmp_from_residuals_equals_the_centroidal_one(phantom_dynamics):
    """The model ZMP the stage computes from RNEA's base wrench plus the applied plates equals
    Kagami & Kuffner's eq. (1) evaluated directly on the centroidal momentum."""
    model, Q, truth, derived, con = phantom_dynamics
    V, A = zmp.velocities(model, Q, 1.0 / RATE)
    direct = zmp.model_zmp(model, Q, V, A)
    got = con.execute("SELECT x_m, y_m FROM zmp WHERE walk_id = 'phantom.p1.walk' AND source = 'model' "
                      "ORDER BY frame").fetchnumpy()
    xy = np.column_stack([got["x_m"], got["y_m"]])
    assert np.nanmax(np.abs(xy[3:-3] - direct[3:-3])) < 5e-4     # the IK's 1e-8 deg, differentiated twice


def test_phantom_joint_torques_residuals_and_zmp(phantom_dynamics):
    model, Q, truth, derived, con = phantom_dynamics
    tau_true = _truth_torques(model, Q, truth)
    loads = con.execute("SELECT frame, joint || '_' || dof AS name, torque_nm FROM joint_loads "
                        "WHERE walk_id = 'phantom.p1.walk'").df()
    wide = loads.pivot(index="frame", columns="name", values="torque_nm").sort_index()
    worst = 0.0
    for name in wide.columns:
        iv = model.idx_vs[model.getJointId(name)]
        truth_tau = tau_true[:, iv]
        peak = np.abs(truth_tau).max()
        if peak < 1.0:
            continue
        err = wide[name].to_numpy()[2:-2] - truth_tau[2:-2]
        worst = max(worst, np.sqrt(np.nanmean(err ** 2)) / peak)
    assert worst < 0.01, worst
    peak_f, peak_m = con.execute("SELECT peak_force_n, peak_moment_nm FROM residual_summary "
                                 "WHERE capture_id = 'phantom.p1.walk'").fetchone()
    assert peak_f < 1.0 and peak_m < 0.1, (peak_f, peak_m)        # ~0 against a body weight of 667 N
    z = con.execute("SELECT m.x_m - p.x_m AS dx, m.y_m - p.y_m AS dy FROM zmp m JOIN zmp p USING (walk_id, frame) "
                    "WHERE m.source = 'model' AND p.source = 'plates' AND walk_id = 'phantom.p1.walk' "
                    "AND m.frame > 3 AND m.frame < 327").df().dropna()
    assert len(z) > 300 and np.hypot(z.dx, z.dy).max() < 0.001


def test_a_foot_down_off_the_plates_is_unknown_not_wrong(phantom_dynamics):
    model, Q, truth, derived, con = phantom_dynamics
    rd = lambda t: pd.read_parquet(derived / "tables" / t / "dataset=phantom" / "phantom.p1.walk.parquet")  # noqa: E731
    point, analog, geometry = rd("force_plates_point"), rd("force_plates"), rd("plates")
    # the right foot's plate is gone: its steps still happen, but nothing measures them
    point, analog, geometry = (d[d.plate == 1] for d in (point, analog, geometry))
    out = inverse_dynamics.analyse(model, "c", RATE, rd("joint_angles"), rd("pelvis_pose"), point, analog, geometry,
                           inverse_dynamics.DynamicsOptions(cutoff_hz=0.0))
    loads, stab = out["joint_loads"], out["stability"]
    right_down = stab["right_down"].to_numpy()
    assert right_down.sum() > 10
    knee_r = loads[(loads.joint == "knee_r")].set_index("frame")
    assert knee_r.loc[stab.frame[right_down], "known"].eq(False).all()
    assert knee_r.loc[stab.frame[right_down], "torque_nm"].isna().all()
    assert out["residuals"].set_index("frame").loc[stab.frame[right_down], "known"].eq(False).all()
    # the left leg, fully measured, is still known
    assert loads[(loads.joint == "knee_l")]["known"].mean() > 0.5


MOMENT_TRIALS = ("PiG_Motion-FlatFoot-Full", "PiG_Motion-FlatFoot-One", "PiGKad_Motion")


def test_moments_against_vicon_plugin_gait(pig_results):
    rows = []
    for mot in MOMENT_TRIALS:
        model, ms, g, markers, outputs, tabs = pig_results[mot]
        geometry, analog, plates = plate_tables(g, "c", [])
        mass = g.params[("PROCESSING", "BODYMASS")].float_value
        out = inverse_dynamics.analyse(model, "c", g.point_rate, tabs["joint_angles"], tabs["pelvis_pose"], plates, analog,
                               geometry, inverse_dynamics.DynamicsOptions(), mass)
        rows.append(inverse_dynamics.moment_validation("c", out["joint_loads"], outputs, mass, out["stability"])
                    .assign(trial=mot))
    v = pd.concat(rows, ignore_index=True)
    # during each leg's stance as Vicon's own ground reaction on that side has it
    assert (v.phase == "stance").all() and v.n_frames.between(40, 100).all(), v.n_frames
    v = v[v.plane == "sagittal"]
    sag = v.groupby(v.joint.str[:-2])
    # measured (N m/kg): ankle 0.03-0.08 (r >= 0.99), knee 0.08-0.20 (r 0.92-0.96), hip 0.11-0.29
    # (r 0.77-0.96)
    assert sag["rms"].max()["ankle"] < 0.1 and sag["corr"].min()["ankle"] > 0.98
    assert sag["rms"].max()["knee"] < 0.22 and sag["corr"].mean()["knee"] > 0.9
    assert sag["rms"].max()["hip"] < 0.32 and sag["corr"].mean()["hip"] > 0.8


def test_model_zmp_against_the_plates_on_every_plugin_gait_trial(pig_results):
    """Single support, model ZMP (de Leva masses, the trunk's centre of mass placed over the
    static's plates) against the plates' CoP on every Plug-in Gait motion trial with plates, on the
    frames whose ground reaction the plates measure whole. Issue 5's target is under 30 mm: not
    met. The three full-body trials (FlatFoot-*) measure 46.6, 60.0 and 45.0 mm (51.4, 62.4 and
    49.4 with de Leva's trunk; 43.8, 59.8, 46.1 with the lumbar joint on de Leva's landmark line,
    fit version 12), most of it in the last frames before the other foot lands; the
    seven lower-body ones carry no torso markers, so their torso is held upright against the
    pelvis's sway (kinematics.held_torso): 60-127 mm off, against 135-257 mm with the torso
    riding rigidly on the pelvis (the same walks, lumbar angles zeroed), and flagged as no
    measurement."""
    from pipeline.core import gait_events
    from pipeline.io.c3dfile import read_c3d
    from pipeline.io.c3dtables import point_tables, subject_parameters
    from pipeline.stages import fit
    got, table, rigid = {}, {}, {}
    for mot, (model, ms, g, markers, outputs, tabs) in pig_results.items():
        geometry, analog, plates = plate_tables(g, "c", [])
        ev = gait_events.analyse(model, "c", g.point_rate, tabs["joint_angles"], tabs["pelvis_pose"], plates, None,
                          markers=markers, marker_set=ms, geometry=geometry, analog=analog)["gait_events"]
        tracked = dynamics.trunk_tracked(tabs["kinematics_quality"])

        def single(m, angles=tabs["joint_angles"]):
            out = inverse_dynamics.analyse(m, "c", g.point_rate, angles, tabs["pelvis_pose"], plates, analog,
                                   geometry, events=ev, trunk_tracked=tracked)
            a = out["zmp_agreement"].set_index("phase").loc["single"]
            return bool(a.trunk_tracked), float(a.rms_m), int(a.frames)
        got[mot] = single(model)
        if not tracked:
            riding = tabs["joint_angles"].copy()
            riding.loc[riding.joint == "lumbar", "angle_rad"] = 0.0
            rigid[mot] = single(model, riding)[1]
        if tracked:       # the same walk with de Leva's trunk (the inertias do not change the IK)
            f = read_c3d(shared_path("plugingait") / f"{mot.replace('Motion', 'Calibration')}.c3d")
            cal, *_ = fit.fit_subject("s", subject_parameters(f) | {"point_rate_hz": f.point_rate}, point_tables(f, "x", [])[0],
                                      plate_tables(f, "x", [])[2], fit.FitOptions(flat_foot=True, table_trunk_com=True),
                                      walks=[markers])
            table[mot] = single(human.build_model(cal.body))[1]
    full = {k: v for k, v in got.items() if v[0]}
    assert sorted(full) == ["PiG_Motion-FlatFoot-Full", "PiG_Motion-FlatFoot-Hole", "PiG_Motion-FlatFoot-One"], got
    assert all(v[2] >= 60 for v in got.values()), got
    measured = {"PiG_Motion-FlatFoot-Full": 0.0466, "PiG_Motion-FlatFoot-Hole": 0.0600, "PiG_Motion-FlatFoot-One": 0.0450}
    assert all(abs(full[k][1] - v) < 0.0015 for k, v in measured.items()), got
    assert all(full[k][1] < table[k] - 0.0015 for k in full), (got, table)
    lower = {k: v[1] for k, v in got.items() if k not in full}
    assert sorted(lower) == sorted(rigid) and len(lower) == 7, (got, rigid)
    assert all(0.05 < v < 0.13 for v in lower.values()), lower
    assert all(0.13 < v < 0.26 for v in rigid.values()), rigid
    assert all(lower[k] < 0.7 * rigid[k] for k in lower), (lower, rigid)


def test_a_foot_partly_off_its_plate_is_unknown(pig_results):
    """A heel bearing on the floor behind a plate's edge: the plate measures part of that foot's
    reaction, so the frame is unknown. Independent check, the vertical force: on the 87 frames
    flagged (FlatFoot-Full, FlatFoot-Hole, PiGKadMed, PiGKad_FootFlat) the plates carry a third
    of what the measured motion needs (m (g + z'')); on the frames kept, nearly all of it."""
    flagged, kept = [], []
    for mot, (model, ms, g, markers, outputs, tabs) in pig_results.items():
        geometry, analog, plates = plate_tables(g, "c", [])
        out = inverse_dynamics.analyse(model, "c", g.point_rate, tabs["joint_angles"], tabs["pelvis_pose"], plates, analog,
                               geometry)
        a = out["_arrays"]
        part = a["partial"]
        need = zmp.required_wrench(model, a["Q"], a["V"], a["A"])[0][:, 2]
        measured = zmp.plates_wrench(a["F"], a["C"], a["T"])[0][:, 2]
        off = part["left"] | part["right"]
        known = out["residuals"]["known"].to_numpy() & (measured > 20)
        assert not (off & known).any(), mot
        flagged.append(measured[off] / need[off])
        kept.append(measured[known] / need[known])
    flagged, kept = np.concatenate(flagged), np.concatenate(kept)
    assert len(flagged) > 80 and len(kept) > 1000, (len(flagged), len(kept))
    assert np.median(flagged) < 0.5 < 0.9 < np.median(kept) < 1.05, (np.median(flagged), np.median(kept))


def test_a_carried_load_is_the_weight_it_should_be(phantom_dynamics):
    """10 kg in the right hand: the model is 10 kg heavier; the feet take exactly the load's
    wrench, so the residuals stay ~0; the shoulder holds about m g times its lever arm more."""
    from pipeline.body import loads
    model, Q, truth, derived, con = phantom_dynamics
    rd = lambda t: pd.read_parquet(derived / "tables" / t / "dataset=phantom" / "phantom.p1.walk.parquet")  # noqa: E731
    seg = pd.read_parquet(next((derived / "tables" / "segments").rglob("*.parquet")))
    lengths = dict(zip(seg["segment"], seg["length_m"]))
    args = (model, "c", RATE, rd("joint_angles"), rd("pelvis_pose"), rd("force_plates_point"), rd("force_plates"),
            rd("plates"), inverse_dynamics.DynamicsOptions(cutoff_hz=0.0))
    base = inverse_dynamics.analyse(*args)
    load = loads.parse("hand_right=10kg")
    carried = inverse_dynamics.analyse(*args, load=load, lengths=lengths)
    assert (carried["joint_loads"]["variant"] == "load_hand_right_10kg").all()
    parts = loads.points(model, lengths, load)
    assert human.total_mass(loads.with_load(model, parts)) == pytest.approx(human.total_mass(model) + 10.0)
    assert carried["residual_summary"]["peak_force_n"].iloc[0] < 1.0
    assert carried["residual_summary"]["peak_moment_nm"].iloc[0] < 0.2
    sh = lambda out: out["joint_loads"].query("joint == 'shoulder_r' and dof == 'flexion'")["torque_nm"].to_numpy()  # noqa: E731
    # the phantom's arm swings (shoulder 0.3 rad, elbow 0.2-0.4 rad): the extra torque is a real
    # fraction of m g times the arm's length, never more than all of it
    lever = lengths["upper_arm_r"] + lengths["forearm_r"] + 0.5 * lengths["hand_r"]
    extra = np.abs(sh(carried) - sh(base)).max()
    assert 0.2 * 10 * 9.81 * lever < extra < 10 * 9.81 * lever, (extra, lever)
    with pytest.raises(loads.LoadError, match="SITE=MASSkg"):
        loads.parse("pocket=2kg")


def test_refit_recovers_deliberately_wrong_masses():
    """The phantom's plates carry its true masses; a model with each segment's mass off by up to
    20 % (total kept) is refitted to within 2 % of the truth and its residuals fall."""
    import pinocchio as pin

    from pipeline.body import massfit
    body = phantom.phantom_body(1.70, 68.0, "M", marker_set="plugingait_fullbody")
    true = human.build_model(body)
    Q = phantom.walking(true, body, 330, RATE)
    V, A = zmp.velocities(true, Q, 1.0 / RATE)
    w = phantom.ground_wrench(true, Q, RATE)
    share, centre = phantom.foot_split(true, Q)
    F = share[:, :, None] * w["force"][:, None, :]
    C = np.repeat(w["cop"][:, None, :], 2, axis=1)           # both shares at the ZMP: the same wrench
    T = share * w["free_moment"][:, None]
    carrier = np.where(share > 0, np.array(["left", "right"])[None, :], "").astype(object)
    segs = list(human.load_definition().segments)
    joints = massfit.segment_joints(true, segs)
    rng = np.random.default_rng(1)
    wrong = true.copy()
    factors = {s: rng.uniform(0.8, 1.2) for s in segs}
    k = 68.0 / sum(true.inertias[j].mass * factors[s] for s, j in joints.items())
    for s, j in joints.items():
        inert = true.inertias[j]
        wrong.inertias[j] = pin.Inertia(inert.mass * factors[s] * k, inert.lever, inert.inertia * factors[s] * k)
    tau, _, _ = inverse_dynamics.inverse_dynamics(wrong, Q, V, A, F, C, T, carrier, [])
    keep = slice(3, -3)
    lengths = {s: body.segments[s].length_m for s in segs}
    fit = massfit.refit(wrong, [(Q[keep], V[keep], A[keep], tau[keep, :6])], joints, lengths, 68.0)
    errors = {s: fit.masses[s] / true.inertias[j].mass - 1 for s, j in joints.items()}
    assert max(abs(e) for e in errors.values()) < 0.02, errors
    assert sum(fit.masses.values()) == pytest.approx(68.0, rel=1e-6)
    refitted = massfit.apply(wrong, fit, joints)
    tau2, _, _ = inverse_dynamics.inverse_dynamics(refitted, Q, V, A, F, C, T, carrier, [])
    before = np.abs(tau[keep, 3:6]).max()
    after = np.abs(tau2[keep, 3:6]).max()
    assert after < 0.1 * before, (before, after)


def test_refit_on_the_sample_stays_in_bounds(sample_db, tmp_path):
    import shutil
    derived, _ = sample_db
    work = tmp_path / "derived"
    shutil.copytree(derived, work)
    s = dynamics.run(work, inverse_dynamics.DynamicsOptions(refit_masses=True))
    assert s["refits"] and s["refits"][0]["rms_after_n"] <= s["refits"][0]["rms_before_n"]
    catalog.build(work)
    con = catalog.connect(work)
    seg = con.execute("SELECT d.segment, d.mass_kg, r.mass_kg FROM segments d JOIN segments r USING (subject_id, segment) "
                      "WHERE d.masses = 'de_leva' AND r.masses = 'refit'").fetchall()
    assert len(seg) == 15
    assert all(0.7 - 1e-9 <= r / d <= 1.3 + 1e-9 for _, d, r in seg)
    assert sum(r for *_, r in seg) == pytest.approx(sum(d for _, d, _ in seg), rel=1e-4)
    variants = {v for (v,) in con.execute("SELECT DISTINCT variant FROM residual_summary").fetchall()}
    assert variants == {"as_measured", "refit_masses"}
    con.close()


def test_refit_brings_the_model_zmp_closer_to_the_plates_on_plugin_gait_walks(pig_results):
    """Issue 5: after the refit the single-support ZMP agreement improves on real data. On
    FlatFoot-Full and -One (46.6 -> 39.1 and 45.0 -> 38.5 mm measured; 43.8 -> 36.4 and 46.1 -> 39.5, with
    the lumbar joint at de Leva's level on his landmark line, fit version 12) every mass stays within
    +-30 % of de Leva and the total is kept. FlatFoot-Hole is left out: its plates carry a median
    78 % of the vertical force the motion needs on the frames they are trusted (the left heel lands
    on the seam between its two plates), and a refit against a reaction they only partly measure
    makes its agreement worse (59.8 -> 63.1 mm at fit version 12). Most masses end on a bound, and not the same one
    in the two walks (thigh_l +30 % in -Full, -30 % in -One): the refit absorbs kinematic error,
    so the better agreement is no proof of better masses."""
    import pinocchio as pin

    from pipeline.body import massfit
    from pipeline.core import gait_events
    for mot, before_mm, after_mm in (("PiG_Motion-FlatFoot-Full", 46.6, 39.1), ("PiG_Motion-FlatFoot-One", 45.0, 38.5)):
        model, ms, g, markers, outputs, tabs = pig_results[mot]
        geometry, analog, plates = plate_tables(g, "c", [])
        ev = gait_events.analyse(model, "c", g.point_rate, tabs["joint_angles"], tabs["pelvis_pose"], plates, None,
                          markers=markers, marker_set=ms, geometry=geometry, analog=analog)["gait_events"]
        run = lambda m: inverse_dynamics.analyse(m, "c", g.point_rate, tabs["joint_angles"], tabs["pelvis_pose"], plates,  # noqa: E731
                                         analog, geometry, events=ev, trunk_tracked=True)
        out = run(model)
        a = out["_arrays"]
        use = out["residuals"]["known"].to_numpy() & np.isfinite(a["tau"]).all(axis=1)
        use[:3] = use[-3:] = False
        segments = massfit.segment_joints(model, [f.name for f in model.frames if f.type == pin.FrameType.BODY
                                                  and not f.name.endswith("_link")])
        assert len(segments) == 15
        lengths = {s: 0.0 for s in segments}      # the masses alone (the centres stay at de Leva's)
        fit = massfit.refit(model, [(a["Q"][use], a["V"][use], a["A"][use], a["tau"][use, :6])], segments, lengths,
                            human.total_mass(model))
        refitted = massfit.apply(model, fit, segments)
        assert fit.rms_after < fit.rms_before
        assert all(0.7 - 1e-9 <= r <= 1.3 + 1e-9 for r in fit.scale.values()), fit.scale
        assert human.total_mass(refitted) == pytest.approx(human.total_mass(model), rel=1e-4)
        rms = [1e3 * float(o["zmp_agreement"].set_index("phase").loc["single", "rms_m"]) for o in (out, run(refitted))]
        assert rms[0] == pytest.approx(before_mm, abs=1.0) and rms[1] == pytest.approx(after_mm, abs=1.0), (mot, rms)
        assert rms[1] < rms[0] - 4.0, (mot, rms)


def test_the_sample_stair_descents_moments_against_nexus(sample_db):
    """Issue 5's real-data check on samples/pycgm: sagittal moments against Vicon's own in the same
    file (Nexus' Movement_trial.csv holds the same numbers) during each leg's stance as Vicon's
    kinetics had it. The ankle meets the issue's 0.2 N m/kg and r > 0.9; the knee and hip do not:
    this trial's markers are not rigid against its static (Vicon's own shank, LFEO-LTIO, is
    401 mm in the static and 314-389 mm in the motion), which Plug-in Gait's frame-by-frame
    segments absorb and a rigid multi-link model cannot."""
    derived, _ = sample_db
    con = catalog.connect(derived)
    v = con.execute("SELECT joint, rms, corr, n_frames, phase FROM validation WHERE quantity = 'moment' "
                    "AND plane = 'sagittal' AND capture_id = 'pycgm.subject01.Movement_trial'").df().set_index("joint")
    con.close()
    assert (v.phase == "stance").all() and v.n_frames.between(70, 100).all(), v
    # measured: ankle 0.11 / 0.10 N m/kg, r 0.95 / 0.94; knee 0.57 / 0.38 (r 0.85 / 0.96); hip 0.62 / 0.70
    assert v.loc[["ankle_l", "ankle_r"], "rms"].max() < 0.2 and v.loc[["ankle_l", "ankle_r"], "corr"].min() > 0.9
    assert v.loc[["knee_l", "knee_r"], "corr"].min() > 0.8


def test_margins_of_an_analytic_square_and_triangle():
    """Signed distances to hand-placed polygons, several frames at once with polygons of
    different corner counts: the unit square (counter-clockwise) and a right triangle; inside is
    positive, outside negative, none (no polygon, a NaN point) is NaN."""
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    triangle = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    polys = [square, triangle, square, None, square, triangle]
    points = np.array([[0.5, 0.25], [0.5, 0.5], [2.0, 0.5], [0.5, 0.5], [np.nan, 0.0], [2.0, 2.0]])
    got = inverse_dynamics.margins(polys, points)
    want = [0.25, 0.5, -1.0, np.nan, np.nan, -np.sqrt(2.0)]
    assert np.allclose(got, want, equal_nan=True, atol=1e-12)
    assert inverse_dynamics.margin(triangle, np.array([0.5, 0.5])) == pytest.approx(0.5)


def test_support_polygons_are_qhull_s_hulls_of_the_down_soles():
    """support_polygons wraps every frame's down soles at once: on 2000 random pairs of sole
    rectangles (either foot down or both), and on feet side by side or one ahead of the other
    (corners collinear along the hull's edges, which Qhull leaves out), each hull has Qhull's
    corners in Qhull's counter-clockwise cycle; no foot down, an unseen toe or a foot of no
    length gives none."""
    from scipy.spatial import ConvexHull
    rng = np.random.default_rng(7)
    n = 2000
    feet = {}
    for s in ("left", "right"):
        heel = np.column_stack([rng.normal(0, 0.3, n), rng.normal(0, 0.2, n), np.zeros(n)])
        a = rng.uniform(0, 2 * np.pi, n)
        feet[s] = {"heel": heel, "toe": heel + np.column_stack([0.25 * np.cos(a), 0.25 * np.sin(a), np.zeros(n)])}
    down = {"left": rng.random(n) > 0.3, "right": rng.random(n) > 0.3}
    down["left"][:3], down["right"][:3] = [False, False, True], [False, True, True]
    feet["left"]["toe"][2] = np.nan                       # both down, the left toe unseen
    feet["right"]["toe"][1] = feet["right"]["heel"][1]    # the right foot alone, of no length
    # side by side and one ahead of the other on a line: corners collinear along the hull's edges
    for i, (left, right) in ((3, ([0, 0.1], [0, -0.1])), (4, ([0, 0.1], [0.3, 0.1]))):
        down["left"][i] = down["right"][i] = True
        for s, h in (("left", left), ("right", right)):
            feet[s]["heel"][i] = [*h, 0.0]
            feet[s]["toe"][i] = [h[0] + 0.25, h[1], 0.0]
    polys = inverse_dynamics.support_polygons(feet, down)
    assert polys[0] is None and polys[1] is None and polys[2] is None
    w = inverse_dynamics.FOOT_HALF_WIDTH_M
    compared = 0
    for i in range(3, n):
        pts = []
        for s in ("left", "right"):
            if down[s][i]:
                h, t = feet[s]["heel"][i, :2], feet[s]["toe"][i, :2]
                u = (t - h) / np.linalg.norm(t - h)
                nrm = np.array([-u[1], u[0]]) * w
                pts += [h + nrm, h - nrm, t + nrm, t - nrm]
        if not pts:
            assert polys[i] is None
            continue
        P = np.array(pts)
        ref = P[ConvexHull(P).vertices]
        got = polys[i]
        assert got.shape == ref.shape, i
        if i in (3, 4):
            assert len(got) == 4, got
        start = int(np.flatnonzero(np.all(np.isclose(ref, got[0], atol=0, rtol=0), axis=1))[0])
        np.testing.assert_allclose(np.roll(ref, -start, axis=0), got, rtol=0, atol=1e-15)
        compared += 1
    assert compared > 1500
