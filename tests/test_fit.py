"""The digital human and its fit, against Vicon's own Plug-in Gait outputs and analytic cases."""
import shutil

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT, shared_path

from pipeline.body import anthropometry, human, landmarks, markersets
from pipeline.core import calibration
from pipeline.io.c3dfile import read_c3d
from pipeline.io.c3dtables import point_tables, subject_parameters
from pipeline.stages import fit


def _fit_file(path, **opts):
    f = read_c3d(path)
    markers, _ = point_tables(f, "x", [])
    row = subject_parameters(f)
    row["point_rate_hz"] = f.point_rate
    return f, fit.fit_subject("s", row, markers, None, fit.FitOptions(**opts))


@pytest.fixture(scope="module")
def pycgm_static():
    return _fit_file(ROOT / "raw" / "pycgm" / "subject01" / "Static_trial.c3d")


def _point(f, label):
    i = f.point_labels.index(label)
    return np.where(f.residuals[:, i, None] >= 0, f.points[:, i] / 1000.0, np.nan)


def test_de_leva_fractions_sum_to_one_per_sex():
    table = anthropometry.read_de_leva()
    d = human.load_definition()
    for sex in ("F", "M"):
        total = sum(table[(s["de_leva"], sex)].mass_fraction for s in d.segments.values())
        assert abs(total - 1.0) < 0.001, (sex, total)


def test_de_leva_inertia_of_a_thigh_by_hand():
    row = anthropometry.read_de_leva()[("Thigh", "M")]
    m, com, inertia = anthropometry.segment_inertia(80.0, 0.42, row)
    assert m == pytest.approx(0.1416 * 80)
    assert com == pytest.approx([0, -0.4095 * 0.42, 0])
    assert inertia[0] == pytest.approx(m * (0.329 * 0.42) ** 2)
    assert inertia[1] == pytest.approx(m * (0.149 * 0.42) ** 2)


def test_hip_regressions_by_hand():
    # Harrington 2007 eq. 1-3 with PW = 250 mm, PD = 150 mm
    left, right = landmarks.hip_harrington(0.25, 0.15)
    assert right * 1000 == pytest.approx([-0.24 * 150 - 9.9, -0.30 * 250 - 10.9, 0.33 * 250 + 7.3])
    assert left[2] == -right[2]
    # Davis 1991 with L = 900 mm, inter-ASIS 250 mm, marker radius 7 mm
    left, right = landmarks.hip_davis(0.25, 0.9, None, 0.007)
    C, atd = 0.115 * 900 - 15.3, 0.1288 * 900 - 48.56
    assert right[0] * 1000 == pytest.approx(C * np.cos(0.5) * np.sin(0.314) - (atd + 7) * np.cos(0.314))
    assert right[1] * 1000 == pytest.approx(-C * np.cos(0.5) * np.cos(0.314) - (atd + 7) * np.sin(0.314))
    assert right[2] * 1000 == pytest.approx(125 - C * np.sin(0.5))


def test_chord_finds_a_known_knee_centre():
    # hip straight above a knee centre at the origin, knee marker 50 mm lateral (+z, a right knee)
    hjc = np.array([[0.0, 0.4, 0.0]])
    kne = np.array([[0.0, 0.0, 0.05]])
    thi = np.array([[0.02, 0.2, 0.06]])     # anywhere in the plane of hip, knee axis
    got = landmarks.chord(hjc, kne, thi, 0.05, medial_hint=np.array([[0.0, 0.4, -0.2]]))
    # the plane through hjc, kne, thi is tilted; the answer is perpendicular and at 50 mm
    assert np.linalg.norm(got - kne) == pytest.approx(0.05)
    assert np.dot((got - hjc)[0], (got - kne)[0]) == pytest.approx(0.0, abs=1e-12)
    assert got[0, 2] < 0.05


def test_pycgm_joint_centres_match_vicon_plugin_gait(pycgm_static):
    f, (cal, src, frames, ms) = pycgm_static
    assert ms.name == "plugingait_fullbody"
    # Vicon's own Plug-in Gait bones in the same file: femur proximal = HJC, femur origin = KJC,
    # tibia origin = AJC, radius origin = WJC, humerus origin = EJC
    tol_mm = {"hip": 2.0, "knee": 1.0, "ankle": 1.0, "wrist": 2.0, "elbow": 15.0}
    ref = {"hip": "FEP", "knee": "FEO", "ankle": "TIO", "wrist": "RAO", "elbow": "HUO"}
    for joint, tol in tol_mm.items():
        for s in "LR":
            err = np.nanmedian(np.linalg.norm(cal.centres[f"{joint}_{s.lower()}"] - _point(f, s + ref[joint]), axis=1))
            assert err * 1000 < tol, (joint, s, err)


def test_pycgm_leg_length_and_mass(pycgm_static):
    f, (cal, src, frames, ms) = pycgm_static
    assert cal.body.mass_kg == 85.0 and src["mass"] == "file"
    assert cal.leg_length_m["left"] == pytest.approx(0.877, abs=0.02)
    assert cal.leg_length_m["right"] == pytest.approx(0.866, abs=0.02)
    model = human.build_model(cal.body)
    assert human.total_mass(model) == pytest.approx(85.0, rel=1e-12)
    # Vicon's thigh (HJC-KJC) and shank (KJC-AJC) from its bones in the file, within 5 mm
    for s in "LR":
        thigh = np.nanmedian(np.linalg.norm(_point(f, s + "FEO") - _point(f, s + "FEP"), axis=1))
        shank = np.nanmedian(np.linalg.norm(_point(f, s + "TIO") - _point(f, s + "FEO"), axis=1))
        assert cal.body.segments[f"thigh_{s.lower()}"].length_m == pytest.approx(thigh, abs=0.005)
        assert cal.body.segments[f"shank_{s.lower()}"].length_m == pytest.approx(shank, abs=0.005)


def test_urdf_round_trip_is_the_same_model(pycgm_static, tmp_path):
    import pinocchio as pin
    body = pycgm_static[1][0].body
    model = human.build_model(body)
    path = tmp_path / "s.urdf"
    path.write_text(human.to_urdf(body))
    back = human.load_urdf(path)
    assert list(back.names) == list(model.names) and back.nq == model.nq == 36 and back.nv == 35
    for i in range(model.njoints):
        assert back.joints[i].shortname() == model.joints[i].shortname()
        assert np.allclose(back.inertias[i].toDynamicParameters(), model.inertias[i].toDynamicParameters(), atol=1e-8)
        assert np.allclose(back.jointPlacements[i].homogeneous, model.jointPlacements[i].homogeneous, atol=1e-9)
    assert np.allclose(back.lowerPositionLimit[7:], model.lowerPositionLimit[7:], atol=1e-8)
    rng = np.random.default_rng(3)
    q = pin.neutral(model)
    q[7:] = rng.uniform(model.lowerPositionLimit[7:], model.upperPositionLimit[7:])
    a, b = model.createData(), back.createData()
    pin.framesForwardKinematics(model, a, q)
    pin.framesForwardKinematics(back, b, q)
    for label in body.markers:
        fa, fb = model.getFrameId(f"marker_{label}"), back.getFrameId(f"marker_{label}")
        assert np.allclose(a.oMf[fa].translation, b.oMf[fb].translation, atol=1e-9), label
    assert np.allclose(pin.crba(model, a, q), pin.crba(back, b, q), atol=1e-8)


def test_paper_variant_locks_the_lumbar_joint(pycgm_static):
    body = pycgm_static[1][0].body
    full, paper = human.build_model(body), human.build_model(body, "paper")
    assert paper.nq == full.nq - 3 and not any(n.startswith("lumbar") for n in paper.names)
    assert human.total_mass(paper) == pytest.approx(85.0)
    # legs 6, arms 6, head 2: 6+6+6+6+2 = 26 joint DOF + 6 floating
    assert paper.nv == 32


def test_marker_sets_are_told_apart():
    lyon = set(read_c3d(shared_path("lyon", "GaitCalib.c3d")).point_labels)
    assert markersets.identify(lyon)[0].name == "lyon_isb"
    walk = set(read_c3d(ROOT / "raw" / "opensim" / "subject01" / "walking2.c3d").point_labels)
    assert markersets.identify(walk) == (markersets.load()["opensim_walk"], {})
    with pytest.raises(markersets.MarkerSetError, match=r"closest is opensim_walk .* lacks RLFC, RMFC"):
        markersets.identify(walk - {"RLFC", "RMFC"})


def test_every_plugingait_calibration_fits_or_says_why():
    folder = shared_path("plugingait")
    fitted, failed = [], []
    for path in sorted(folder.glob("*Calibration*.c3d")):
        try:
            _, (cal, src, frames, ms) = _fit_file(path, mass_kg=None)
        except (calibration.CalibrationError, markersets.MarkerSetError) as exc:
            msg = str(exc)
            assert len(msg) > 30 and ("marker" in msg or "mass" in msg or "width" in msg or "leg" in msg), msg
            failed.append(path.name)
            continue
        b = cal.body
        assert all(0.02 < s.length_m < 0.8 for s in b.segments.values()), path.name
        assert human.total_mass(human.build_model(b)) == pytest.approx(b.mass_kg)
        fitted.append(path.name)
    assert len(fitted) >= 8, (fitted, failed)


def test_lyon_isb_labels_fit_with_harrington():
    _, (cal, src, frames, ms) = _fit_file(shared_path("lyon", "GaitCalib.c3d"), mass_kg=70.0, sex="F")
    b = cal.body
    assert ms.hip == "harrington" and b.sex == "F"
    assert 0.35 < b.segments["thigh_l"].length_m < 0.5 and 0.33 < b.segments["shank_r"].length_m < 0.48
    assert b.segments["upper_arm_l"].length_source == "markers"


def test_fit_stage_on_the_sample(sample_db, tmp_path):
    import shutil

    from pipeline.store import catalog
    derived, _ = sample_db
    work = tmp_path / "derived"
    shutil.copytree(derived, work)
    s = fit.run(work, raw=ROOT / "raw")
    catalog.build(work)
    con = catalog.connect(work)
    rows = {r[0]: r[1:] for r in con.execute(
        "SELECT subject_id, status, error, mass_kg, mass_source, marker_set, model_path FROM subjects").fetchall()}
    assert rows["pycgm.subject01"][0] == "ok" and rows["pycgm.subject01"][2] == 85.0
    assert rows["pycgm.subject01"][4] == "plugingait_fullbody"
    assert rows["opensim.subject01"][0] == "failed" and "--mass" in rows["opensim.subject01"][1]
    n_seg = con.execute("SELECT count(*), sum(mass_kg) FROM segments WHERE subject_id = 'pycgm.subject01'").fetchone()
    assert n_seg[0] == 15 and n_seg[1] == pytest.approx(85.0)
    assert con.execute("SELECT max(rms_m) FROM fit_residuals").fetchone()[0] < 0.01
    con.close()
    model = human.load_urdf(work / rows["pycgm.subject01"][5])
    assert human.total_mass(model) == pytest.approx(85.0)
    assert fit.run(work, raw=ROOT / "raw")["written"] == 0          # unchanged: nothing redone
    # the lab's record for the OpenSim subject makes it fit, on the stillest second of a walk
    raw = tmp_path / "raw"
    shutil.copytree(ROOT / "raw", raw)
    (raw / "opensim" / "subject01" / "subject.toml").write_text("mass_kg = 72.0\nsex = \"M\"\n")
    s = fit.run(work, raw=raw)
    assert s == {"subjects": 2, "ok": 2, "failed": 0, "written": 1}


def test_gait2354_static_trc_fits():
    from pipeline.io import opensim_files
    trc = opensim_files.read_trc(shared_path("opensim-gait2354", "subject01_static.trc"))
    X = opensim_files.trc_markers_m(trc)
    markers = {lab: X[:, i] for i, lab in enumerate(trc.labels)}
    ms, rename = markersets.identify(set(markers))
    assert rename == {}
    cal = calibration.calibrate(markers, ms, calibration.SubjectInfo(72.6), "g")
    assert ms.name == "gait2354"
    # OpenSim's subject01: thighs and shanks of an adult, arms from markers (elbow width assumed, said so)
    for seg in ("thigh_l", "thigh_r", "shank_l", "shank_r"):
        assert 0.38 < cal.body.segments[seg].length_m < 0.48, seg
    assert cal.body.segments["upper_arm_l"].length_source == "markers"
    assert any("elbow width assumed" in w for w in cal.warnings)


def test_plugingait_joint_centres_match_vicon_on_every_calibration():
    """Vicon's own bones (FEP = hip, FEO = knee, TIO = ankle) are stored in most calibration
    files: ours within 3 mm on each (the knee alignment device used where there is one), but
    PiGKadMed_Calibration2, within 6 mm (measured 5.8; Vicon processed it with settings the file
    does not record)."""
    folder = shared_path("plugingait")
    compared, errors = 0, []
    for path in sorted(folder.glob("*Calibration*.c3d")):
        try:
            f, (cal, *_rest) = _fit_file(path, mass_kg=70.0)
        except (calibration.CalibrationError, markersets.MarkerSetError):
            continue
        for joint, bone in (("hip", "FEP"), ("knee", "FEO"), ("ankle", "TIO")):
            for s in "LR":
                if s + bone not in f.point_labels:
                    continue
                err = np.nanmedian(np.linalg.norm(cal.centres[f"{joint}_{s.lower()}"] - _point(f, s + bone), axis=1))
                assert err < (0.006 if "Calibration2" in path.name and "Kad" in path.name else 0.003), \
                    (path.name, joint, s, err)
                errors.append(err)
                compared += 1
    assert compared >= 60 and np.median(errors) < 0.001, (compared, np.median(errors))


def test_shoulders_are_placed_where_the_acromion_sits_while_walking():
    """calibration.walking_shoulders on the phantom: its walk's acromion markers moved 22 mm down
    and 9 mm forward in the trunk frame (an arm held out in the static lifts them); the shoulder
    centres and the acromion markers move by exactly that, nothing else does."""
    import pinocchio as pin

    from pipeline.body import markersets
    from pipeline.core import calibration, ik, phantom
    body = phantom.phantom_body(1.70, 68.0, "M", marker_set="plugingait_fullbody")
    model = human.build_model(body)
    Q = phantom.walking(model, body, 80, 100.0)
    mm = ik.marker_model(model, sorted(body.markers))
    data = model.createData()
    P = np.stack([ik.positions_and_jacobian(model, data, mm, q, jac=False)[0] for q in Q])
    arrays = {lab: P[:, k].copy() for k, lab in enumerate(mm.labels)}
    torso = model.getJointId("lumbar_axial_rotation")
    shift = np.array([0.009, -0.022, 0.0])
    for k, q in enumerate(Q):
        pin.forwardKinematics(model, data, q)
        for lab in ("LSHO", "RSHO"):
            arrays[lab][k] += data.oMi[torso].rotation @ shift
    ms = markersets.load("plugingait_fullbody")["plugingait_fullbody"]
    moved, shifts = calibration.walking_shoulders(body, ms, [arrays])
    for side, s, lab in (("left", "l", "LSHO"), ("right", "r", "RSHO")):
        assert np.allclose(shifts[side], shift, atol=1e-6), shifts
        assert np.allclose(moved.placements[f"shoulder_{s}"], body.placements[f"shoulder_{s}"] + shift, atol=1e-6)
        assert np.allclose(moved.markers[lab][1], body.markers[lab][1] + shift, atol=1e-6)
    same = [k for k in body.placements if not k.startswith("shoulder")]
    assert all(np.array_equal(moved.placements[k], body.placements[k]) for k in same)
    # a static kept as it is when the walks do not show the trunk
    assert calibration.walking_shoulders(body, ms, [{"LSHO": arrays["LSHO"]}])[1] == {}


def test_trunk_centre_of_mass_stands_over_the_static_plates():
    """Three Plug-in Gait statics stand on two plates. Standing still, the whole body's centre of
    mass lies over the plates' mean centre of pressure; with de Leva's trunk it lies 14-25 mm in
    front of it. calibration.standing_trunk_com moves the trunk's centre so that it does (to
    0.1 mm), and nothing else; --table-trunk-com keeps de Leva's."""
    import pinocchio as pin

    from pipeline.core import joint_angles
    from pipeline.io.c3dtables import plate_tables
    folder = shared_path("plugingait")
    for name, expect_mm in (("PiG_Calibration-FlatFoot-Full", 25.5), ("PiG_Calibration-FlatFoot-One", 14.8),
                            ("PiG_Calibration-FlatFoot-Hole", 14.2)):
        f = read_c3d(folder / f"{name}.c3d")
        markers, _ = point_tables(f, "x", [])
        plates = plate_tables(f, "x", [])[2]
        row = subject_parameters(f) | {"point_rate_hz": f.point_rate}
        kept, *_ = fit.fit_subject("s", row, markers, plates, fit.FitOptions(flat_foot=True, table_trunk_com=True))
        cal, _src, frames, ms = fit.fit_subject("s", row, markers, plates, fit.FitOptions(flat_foot=True))
        assert kept.standing_com_shift_m is None
        assert 1e3 * np.linalg.norm(cal.standing_com_shift_m) == pytest.approx(expect_mm, abs=1.5)
        moved = [s for s in cal.body.segments if not np.array_equal(cal.body.segments[s].com_m, kept.body.segments[s].com_m)]
        assert moved == ["torso"]
        cop = fit.standing_cop(plates, frames, cal.body.mass_kg)
        for c, off_mm in ((kept, (10, 30)), (cal, (0, 0.1))):
            model = human.build_model(c.body)
            sol = joint_angles.solve_capture(model, markers, f.point_rate, untracked=joint_angles.untracked_labels(ms))
            data = model.createData()
            com = np.mean([pin.centerOfMass(model, data, q)[:2] for q in sol["Q"]], axis=0)
            assert off_mm[0] <= 1e3 * np.linalg.norm(com - np.nanmean(cop, axis=0)) <= off_mm[1], (name, com)
    # the sample's static stands beside its plates (they read 1-4 N): nothing moves
    f = read_c3d(ROOT / "raw" / "pycgm" / "subject01" / "Static_trial.c3d")
    markers, _ = point_tables(f, "x", [])
    row = subject_parameters(f)
    row["point_rate_hz"] = f.point_rate
    plates = plate_tables(f, "x", [])[2]
    assert len(plates) > 100
    cal, *_ = fit.fit_subject("s", row, markers, plates, fit.FitOptions())
    assert cal.standing_com_shift_m is None


@pytest.mark.parametrize("text, says", [
    ("mass_kg = [", "not valid TOML"),
    ("weight_kg = 80.0\n", "unknown key 'weight_kg'"),
    ("mass_kg = 4000.0\n", "4000"),
    ('sex = "X"\n', "sex"),
])
def test_a_bad_subject_toml_fails_its_subject_with_the_file_and_the_problem(tmp_path, text, says):
    """A subject.toml that cannot be read, names an unknown key or gives a value out of range fails
    that subject only, with an error naming the file and what is wrong; the other subject fits, and
    the fixed file fits on the next run."""
    from pipeline.stages import fit as fit_stage
    from pipeline.stages import ingest
    raw = tmp_path / "raw"
    shutil.copytree(ROOT / "raw", raw)
    (raw / "opensim" / "subject01" / "subject.toml").write_text("mass_kg = 72.0\n")
    bad = raw / "pycgm" / "subject01" / "subject.toml"
    bad.write_text(text)
    derived = tmp_path / "derived"
    ingest.run(raw, derived)
    assert fit_stage.run(derived, raw=raw)["failed"] == 1
    subjects = pd.concat([pd.read_parquet(f) for f in (derived / "tables" / "subjects").rglob("*.parquet")]).set_index("subject_id")
    error = subjects.loc["pycgm.subject01", "error"]
    assert subjects.loc["pycgm.subject01", "status"] == "failed" and "subject.toml" in error and says in error, error
    assert subjects.loc["opensim.subject01", "status"] == "ok"
    bad.write_text("mass_kg = 80.0\n")
    assert fit_stage.run(derived, raw=raw)["failed"] == 0


def test_a_forced_marker_set_fits_by_its_rules_or_fails_its_subject(sample_db, tmp_path):
    """The sample's full-body Plug-in Gait static fitted with the lower-body set forced
    (``--marker-set``): the subject records that set, its legs' joint centres are Vicon's own
    Plug-in Gait centres in the file (the tolerances of the automatic fit), and its upper body
    comes from the stature, not from markers the forced set does not read. A set the markers do
    not fit (ISB labels, forced in the lab's subject.toml) fails that subject alone, naming the
    set and the labels it lacks."""
    from pipeline.store import catalog
    f, (cal, _, _, ms) = _fit_file(ROOT / "raw" / "pycgm" / "subject01" / "Static_trial.c3d",
                                   marker_set="plugingait_lowerbody")
    assert ms.name == "plugingait_lowerbody"
    ref = {"hip": ("FEP", 2.0), "knee": ("FEO", 1.0), "ankle": ("TIO", 1.0)}
    for joint, (bone, tol_mm) in ref.items():
        for s in "LR":
            err = np.nanmedian(np.linalg.norm(cal.centres[f"{joint}_{s.lower()}"] - _point(f, s + bone), axis=1))
            assert err * 1000 < tol_mm, (joint, s, err)
    assert "shoulder_l" not in cal.centres and "elbow_r" not in cal.centres
    derived, _ = sample_db
    work = tmp_path / "derived"
    shutil.copytree(derived, work)
    fit.run(work, fit.FitOptions(marker_set="plugingait_lowerbody"), raw=ROOT / "raw")
    catalog.build(work)
    con = catalog.connect(work)
    row = con.execute("SELECT status, marker_set FROM subjects WHERE subject_id = 'pycgm.subject01'").fetchone()
    assert row == ("ok", "plugingait_lowerbody")
    src = dict(con.execute("SELECT segment, length_source FROM segments WHERE subject_id = 'pycgm.subject01'").fetchall())
    assert {src[s] for s in ("torso", "upper_arm_l", "forearm_r", "hand_l")} == {"stature"}
    assert {src[s] for s in ("thigh_l", "shank_r", "foot_l")} == {"markers"}
    con.close()
    raw = tmp_path / "raw"
    shutil.copytree(ROOT / "raw", raw)
    (raw / "pycgm" / "subject01" / "subject.toml").write_text('marker_set = "lyon_isb"\n')
    (raw / "opensim" / "subject01" / "subject.toml").write_text("mass_kg = 72.0\n")
    s = fit.run(work, raw=raw)
    assert s["ok"] == 1 and s["failed"] == 1
    catalog.build(work)
    con = catalog.connect(work)
    rows = dict(con.execute("SELECT subject_id, error FROM subjects WHERE status = 'failed'").fetchall())
    con.close()
    assert list(rows) == ["pycgm.subject01"]
    assert "do not fit lyon_isb" in rows["pycgm.subject01"] and "L_FME" in rows["pycgm.subject01"]
