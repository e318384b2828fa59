"""The phantom: a known digital human written as C3D, read back by ezc3d and by our ingest,
and fitted back to its own numbers."""
import numpy as np
import pytest

from pipeline.body import human
from pipeline.core import phantom
from pipeline.stages import fit, ingest
from pipeline.store import catalog

TRUTH = dict(height_m=1.62, mass_kg=58.0, sex="F")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    root = tmp_path_factory.mktemp("phantom")
    body = phantom.phantom_body(**TRUTH)
    model = human.build_model(body)
    subj = root / "raw" / "phantom" / "p1"
    subj.mkdir(parents=True)
    (subj / "subject.toml").write_text('sex = "F"\n')       # C3D has no field for it
    truths = {
        "static": phantom.write_c3d(subj / "static.c3d", body, phantom.standing(model, body, 150),
                                    params={"Height": 1620.0}),
        "walk": phantom.write_c3d(subj / "walk.c3d", body, phantom.walking(model, body, 300, 100.0),
                                  gap_fraction=0.02, seed=4),
    }
    noisy = root / "raw" / "phantom" / "p2"
    noisy.mkdir(parents=True)
    (noisy / "subject.toml").write_text('sex = "F"\n')
    phantom.write_c3d(noisy / "static.c3d", body, phantom.standing(model, body, 150), noise_m=0.002, seed=7,
                      params={"Height": 1620.0})
    derived = root / "derived"
    ingest.run(root / "raw", derived)
    fit.run(derived, raw=root / "raw")
    catalog.build(derived)
    return root, body, truths, catalog.connect(derived)


def test_ezc3d_reads_the_phantom_as_written(lab):
    ezc3d = pytest.importorskip("ezc3d")
    root, body, truths, _ = lab
    e = ezc3d.c3d(str(root / "raw" / "phantom" / "p1" / "walk.c3d"))
    t = truths["walk"]
    assert list(e["parameters"]["POINT"]["LABELS"]["value"]) == t["labels"]
    pts = np.transpose(e["data"]["points"][:3], (2, 1, 0)) / 1000.0
    ok = t["valid"]
    assert np.abs(pts[ok] - t["markers_m"][ok]).max() < 1e-6
    assert np.isnan(pts[~ok]).all() and (~ok).sum() > 0
    assert e["data"]["analogs"].shape == (1, 12, 3000)
    assert e["parameters"]["FORCE_PLATFORM"]["CORNERS"]["value"].shape == (3, 4, 2)


def test_ingest_reads_the_wrench_the_motion_needs(lab):
    root, body, truths, con = lab
    fz = con.execute("SELECT frame, sum(fz_n), sum(fx_n) FROM force_plates_point "
                     "WHERE capture_id = 'phantom.p1.walk' GROUP BY frame ORDER BY frame").fetchnumpy()
    w = truths["walk"]["wrench"]["force"]
    weight = TRUTH["mass_kg"] * 9.80665
    # the ingest resamples analog to frames by a centred average: 1 % of body weight
    assert np.abs(fz["sum(fz_n)"] - w[:, 2]).max() < 0.01 * weight
    assert np.abs(fz["sum(fx_n)"] - w[:, 0]).max() < 0.01 * weight
    cop = con.execute("SELECT plate, cop_x_m, cop_y_m FROM force_plates_point WHERE capture_id = 'phantom.p1.walk' "
                      "ORDER BY plate, frame").fetchnumpy()
    for k in (0, 1):
        mine = np.column_stack([cop["cop_x_m"], cop["cop_y_m"]])[cop["plate"] == k + 1]
        loaded = truths["walk"]["share"][:, k] > 0.5
        assert np.abs(mine[loaded] - truths["walk"]["plates"][k]["cop"][loaded, :2]).max() < 0.005


def test_fit_recovers_the_phantom(lab):
    """The plumbing, not the fit's accuracy: the phantom's markers sit where the fit's own rules
    look for them (pipeline/core/phantom.py), so this shows the stages lose nothing between the
    file and the model; tests/test_fit.py checks the fit against Vicon's own joint centres."""
    root, body, truths, con = lab
    row = con.execute("SELECT status, mass_kg, mass_source, marker_set, static_source, sex, sex_source FROM subjects "
                      "WHERE subject_id = 'phantom.p1'").fetchone()
    assert row[0] == "ok" and row[2] == "force_plates" and row[3] == "lyon_isb" and row[4] == "static"
    assert row[5:] == ("F", "subject.toml")
    assert row[1] == pytest.approx(TRUTH["mass_kg"], rel=0.005)
    got = dict(con.execute("SELECT segment, length_m FROM segments WHERE subject_id = 'phantom.p1'").fetchall())
    for name, seg in body.segments.items():
        assert got[name] == pytest.approx(seg.length_m, abs=0.002), name
    masses = dict(con.execute("SELECT segment, mass_kg FROM segments WHERE subject_id = 'phantom.p1'").fetchall())
    for name, seg in body.segments.items():
        assert masses[name] == pytest.approx(seg.mass_kg, rel=0.005), name


def test_fit_error_with_2mm_marker_noise(lab):
    root, body, truths, con = lab
    got = dict(con.execute("SELECT segment, length_m FROM segments WHERE subject_id = 'phantom.p2'").fetchall())
    err = max(abs(got[n] - s.length_m) for n, s in body.segments.items() if s.length_source == "markers")
    # medians over 150 frames of 2 mm noise: well under the noise itself
    assert err < 0.002, err


@pytest.mark.parametrize("marker_set", ["plugingait_fullbody", "plugingait_lowerbody", "opensim_walk", "gait2354",
                                        "lyon_isb"])
def test_every_marker_set_phantom_fits_back(tmp_path, marker_set):
    """Each marker set's rules read back the phantom placed by them: a round trip of the rules
    (circular by design), not a check of their accuracy on people."""
    from pipeline.io.c3dfile import read_c3d
    from pipeline.io.c3dtables import point_tables, subject_parameters
    body = phantom.phantom_body(1.80, 82.0, "M", marker_set=marker_set)
    model = human.build_model(body)
    path = tmp_path / "static.c3d"
    phantom.write_c3d(path, body, phantom.standing(model, body, 60), params=phantom.file_params(body, marker_set))
    f = read_c3d(path)
    markers, _ = point_tables(f, "x", [])
    row = subject_parameters(f)
    cal, src, frames, ms = fit.fit_subject("p", row, markers, None, fit.FitOptions(mass_kg=82.0))
    assert ms.name == marker_set
    d = human.load_definition()
    from_markers = [n for n, s in cal.body.segments.items() if s.length_source == "markers"]
    assert {"thigh_l", "shank_r", "foot_l", "pelvis"} <= set(from_markers) or marker_set == "plugingait_lowerbody"
    for name, seg in cal.body.segments.items():
        want = body.segments[name].length_m if seg.length_source == "markers" else d.segments[name]["stature_fraction"] * 1.80
        assert seg.length_m == pytest.approx(want, abs=0.002), name
    # the trunk's pivot where calibration puts it (from the ASIS where the set marks the trunk),
    # its neck, shoulders and centre of mass from de Leva's omphalion level
    if marker_set != "plugingait_lowerbody":
        from pipeline.body import markersets
        marked = "shoulder" in markersets.load(marker_set)[marker_set].roles
        for joint in ("lumbar", "neck") + (("shoulder_l", "shoulder_r") if marked else ()):
            assert np.allclose(cal.body.placements[joint], body.placements[joint], atol=0.002), joint
        assert np.allclose(cal.body.segments["torso"].com_m, body.segments["torso"].com_m, atol=0.002)
        # 0.48 inter-ASIS widths behind the mid-ASIS: far behind de Leva's line over the hips
        assert cal.body.placements["lumbar"][0] < -0.05, cal.body.placements["lumbar"]
    else:   # no trunk markers: on de Leva's line, straight above the hip centres
        assert np.allclose(cal.body.placements["lumbar"], body.placements["lumbar"], atol=0.002)
        assert abs(cal.body.placements["lumbar"][0]) < 1e-9


def test_the_lumbar_joint_sits_behind_the_asis_along_the_pelvis_frame(tmp_path):
    """A static with the pelvis tilted 15 deg against an upright trunk: the lumbar joint is
    LUMBAR_DEPTH inter-ASIS widths behind the mid-ASIS along the pelvis frame's x, at the
    omphalion's height in that frame (not along the lab's or the trunk's axes, which the
    tilt sets apart)."""
    from scipy.spatial.transform import Rotation

    from pipeline.body import landmarks as lm
    from pipeline.core.calibration import LUMBAR_DEPTH
    from pipeline.io.c3dfile import read_c3d
    from pipeline.io.c3dtables import point_tables, subject_parameters
    body = phantom.phantom_body(1.80, 82.0, "M", marker_set="gait2354")
    model = human.build_model(body)
    Q = phantom.standing(model, body, 60)
    tilt = np.radians(15.0)
    pelvis = Rotation.from_quat(Q[0, 3:7]) * Rotation.from_rotvec([0.0, 0.0, tilt])
    Q[:, 3:7] = pelvis.as_quat()
    for name, angle in (("lumbar_flexion", tilt), ("hip_l_flexion", -tilt), ("hip_r_flexion", -tilt)):
        Q[:, model.idx_qs[model.getJointId(name)]] = angle
    path = tmp_path / "static.c3d"
    phantom.write_c3d(path, body, Q, params=phantom.file_params(body, "gait2354"))
    f = read_c3d(path)
    markers, _ = point_tables(f, "x", [])
    cal, *_ = fit.fit_subject("p", subject_parameters(f), markers, None, fit.FitOptions(mass_kg=82.0))
    arrays = {lab: g[["x_m", "y_m", "z_m"]].to_numpy() for lab, g in markers.groupby("marker")}
    o, R = lm.pelvis_frame(arrays["L.ASIS"], arrays["R.ASIS"], arrays["V.Sacral"])
    width = float(np.median(lm.distance(arrays["L.ASIS"], arrays["R.ASIS"])))
    pivot = lm.to_local(o, R, cal.centres["lumbar"])
    level = lm.to_local(o, R, cal.centres["omphalion"])
    assert np.allclose(pivot[:, 0], -LUMBAR_DEPTH * width, atol=1e-6), pivot[0]
    assert np.allclose(pivot[:, 1:], level[:, 1:], atol=1e-6), (pivot[0], level[0])
    # and the tilt did set the frames apart: the trunk's line leans 11 deg off the pelvis's y
    # (measured; the omphalion is on the line from the tilted hips to the neck)
    up = lm.unit(cal.centres["neck"] - cal.centres["omphalion"])
    assert np.degrees(np.arccos(np.median(up @ R[0, :, 1]))) > 8.0


@pytest.mark.parametrize("marker_set", ["lyon_isb", "plugingait_lowerbody"])
def test_a_back_load_sits_behind_de_leva_s_line_wherever_the_lumbar_joint_is(marker_set):
    """``--load back=...``: 15 cm behind the torso's long axis, half its length up from de Leva's
    omphalion, whether the lumbar joint sits on that line (no trunk markers) or behind it: the
    phantom standing neutral, its omphalion at the pelvis length above the hip centres."""
    import pinocchio as pin

    from pipeline.body import loads
    body = phantom.phantom_body(1.75, 75.0, "M", marker_set=marker_set)
    lengths = {k: s.length_m for k, s in body.segments.items()}
    model = loads.with_load(human.build_model(body), loads.points(human.build_model(body), lengths,
                                                                  loads.parse("back=10kg")))
    data = model.createData()
    q = phantom.standing(model, body, 1)[0]
    pin.framesForwardKinematics(model, data, q)
    pelvis = data.oMf[model.getFrameId("pelvis")]
    want = pelvis.act(np.array([-0.15, lengths["pelvis"] + 0.5 * lengths["torso"], 0.0]))
    got = data.oMf[model.getFrameId("load_0")].translation
    assert np.allclose(got, want, atol=1e-9), (got, want)
