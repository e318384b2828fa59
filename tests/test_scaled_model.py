"""Issue 23: an OpenSim model file read as numbers (pipeline/io/osim_model.py) and the fitted
digital human set beside OpenSim's scaled model of the subject (pipeline/core/scaled_model.py).
OpenSim's own evaluation of the same files is in test_osim.py."""
import json
import shutil

import numpy as np
import pandas as pd
import pytest
from conftest import shared_path
from scipy.spatial.transform import Rotation

from pipeline.core import scaled_model
from pipeline.io import osim_model
from pipeline.io.opensim_files import OpenSimFileError
from pipeline.store import catalog


@pytest.mark.parametrize("n", [4, 5, 9, 12])
def test_the_simm_spline_is_exact_on_a_cubic_and_runs_on_along_its_end_slopes(n):
    """Its end conditions are the third derivative of the cubic through four end points, so a
    cubic's samples give the cubic back everywhere between the knots, and its end slopes beyond."""
    rng = np.random.default_rng(n)
    for _ in range(20):
        c = rng.normal(size=4)
        x = np.sort(rng.uniform(-3, 3, n))
        x[1:] += np.cumsum(np.full(n - 1, 0.05))                    # strictly increasing
        y = np.polyval(c, x)
        inside = rng.uniform(x[0], x[-1], 50)
        got = np.array([osim_model.fmm_spline(x, y, a) for a in inside])
        np.testing.assert_allclose(got, np.polyval(c, inside), atol=1e-9)
        slope = np.polyval(np.polyder(c), [x[0], x[-1]])
        for end, s, step in ((x[0], slope[0], -0.7), (x[-1], slope[1], 0.7)):
            assert osim_model.fmm_spline(x, y, end + step) == pytest.approx(np.polyval(c, end) + s * step, abs=1e-9)


def test_three_knots_are_a_parabola_and_two_a_line():
    x = np.array([-1.0, 0.5, 2.0])
    assert osim_model.fmm_spline(x, x ** 2, 1.2) == pytest.approx(1.44)
    assert osim_model.fmm_spline(x[:2], np.array([1.0, 4.0]), 0.0) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        osim_model.fmm_spline(np.array([0.0, 0.0, 1.0]), np.zeros(3), 0.5)


def test_the_generic_gait2354_model_reads_as_its_published_numbers():
    """gait2354's generic model (Delp et al. 1990 legs, 75.16 kg): its bodies' masses, the hip
    in the pelvis, and the knee's place in the femur at zero flexion from the translation
    splines (between the knots either side of zero: -0.3966 and -0.395264 m)."""
    m = osim_model.read_model(shared_path("opensim-gait2354", "gait2354_simbody.osim").read_text(), "gait2354")
    mass = {b: v["mass_kg"] for b, v in m["bodies"].items()}
    assert sum(mass.values()) == pytest.approx(75.1646, abs=1e-3)
    assert mass["femur_r"] == pytest.approx(9.3014) and mass["torso"] == pytest.approx(34.2366)
    assert m["joints"]["hip_r"]["parent"] == "pelvis" and m["joints"]["hip_r"]["child"] == "femur_r"
    np.testing.assert_allclose(m["joints"]["hip_r"]["in_parent_m"], [-0.0707, -0.0661, 0.0835])
    knee = np.array(m["joints"]["knee_r"]["in_parent_m"])
    assert -0.3966 < knee[1] < -0.395264 and -0.0052 < knee[0] < -0.0031 and knee[2] == 0
    assert m["joints"]["ankle_r"]["in_parent_m"] == pytest.approx([0.0, -0.43, 0.0])
    assert m["markers"] == {}            # its markers are the ScaleTool's (gait2354_Scale_MarkerSet.xml)


def test_a_model_that_is_not_one_is_refused_with_its_name():
    with pytest.raises(OpenSimFileError, match="m.osim: not valid XML"):
        osim_model.read_model("<OpenSimDocument><Model", "m.osim")
    with pytest.raises(OpenSimFileError, match="OpenSim 3 model"):
        osim_model.read_model("<OpenSimDocument><Model name='a'><BodySet/></Model></OpenSimDocument>", "m.osim")
    with pytest.raises(OpenSimFileError, match="m.osim"):
        osim_model.read_model("<OpenSimDocument><Model name='a'><BodySet><objects><Body name='b'><mass>heavy</mass>"
                              "</Body></objects></BodySet><JointSet/></Model></OpenSimDocument>", "m.osim")


def _phantom():
    """Our fitted pelvis and legs (segments, fit_residuals) and the same body as an OpenSim model
    whose pelvis frame is turned and moved, with its hips 30 mm behind, 10 mm below and 5 mm
    further out than ours, its thighs 2 cm longer and its masses its own."""
    seg = pd.DataFrame([
        {"segment": "pelvis", "length_m": 0.15, "mass_kg": 8.0, "joint_x_m": 0, "joint_y_m": 0, "joint_z_m": 0},
        {"segment": "torso", "length_m": 0.45, "mass_kg": 25.0, "joint_x_m": 0, "joint_y_m": 0.1, "joint_z_m": 0},
        {"segment": "head", "length_m": 0.25, "mass_kg": 5.0, "joint_x_m": 0, "joint_y_m": 0.45, "joint_z_m": 0},
        *[{"segment": f"{s}_{k}", "length_m": length, "mass_kg": mass, "joint_x_m": 0.0, "joint_y_m": y,
           "joint_z_m": {"l": -z, "r": z}[k]}
          for k in "lr" for s, length, mass, y, z in (("thigh", 0.45, 10.0, 0.0, 0.09), ("shank", 0.42, 3.0, -0.45, 0.0),
                                                      ("foot", 0.25, 1.0, -0.42, 0.0))]])
    markers = {"LASI": [0.05, 0.09, -0.13], "RASI": [0.05, 0.09, 0.13], "SACR": [-0.14, 0.09, 0.0], "LPSI": [-0.13, 0.1, -0.05]}
    res = pd.DataFrame([{"marker": k, "segment": "pelvis", "offset_x_m": v[0], "offset_y_m": v[1], "offset_z_m": v[2]}
                        for k, v in markers.items()])
    thigh_markers = {"LKNE": [0.0, -0.44, -0.05], "LTHI": [0.05, -0.2, -0.06], "LTHB": [-0.04, -0.25, -0.05],
                     "RKNE": [0.0, -0.44, 0.05], "RTHI": [0.05, -0.2, 0.06], "RTHB": [-0.04, -0.25, 0.05]}
    res = pd.concat([res, pd.DataFrame([{"marker": k, "segment": f"thigh_{k[0].lower()}", "offset_x_m": v[0],
                                         "offset_y_m": v[1], "offset_z_m": v[2]} for k, v in thigh_markers.items()])])
    turn = Rotation.from_euler("xyz", [0.3, -0.2, 0.5]).as_matrix()
    move = np.array([0.02, -0.04, 0.01])
    theirs = lambda p: turn.T @ (np.asarray(p) - move)      # noqa: E731 - our pelvis frame -> theirs
    hips = {"l": np.array([-0.03, -0.01, -0.095]), "r": np.array([-0.03, -0.01, 0.095])}
    # the thighs: markers on both models, each OpenSim femur frame turned and moved its own way,
    # the left knee 10 mm behind and 20 mm below ours, the right 5 mm in front, 10 mm below and
    # 3 mm medial (our thigh's origin is the hip, its knee at -0.45 m)
    femur = {"l": Rotation.from_euler("xyz", [-0.2, 0.4, 0.1]).as_matrix(),
             "r": Rotation.from_euler("xyz", [0.3, -0.1, 0.25]).as_matrix()}
    shift = {"l": np.array([0.0, 0.01, 0.0]), "r": np.array([0.02, -0.01, 0.005])}
    knees = {"l": [-0.01, -0.47, 0.0], "r": [0.005, -0.46, -0.003]}
    in_femur = lambda k, p: femur[k].T @ (np.asarray(p) - shift[k])  # noqa: E731 - our thigh -> their femur
    model = {"model": "phantom",
             "bodies": {"pelvis": {"mass_kg": 11.0}, "torso": {"mass_kg": 30.0},
                        **{f"{b}_{k}": {"mass_kg": mass} for k in "lr"
                           for b, mass in (("femur", 9.0), ("tibia", 3.5), ("talus", 0.1), ("calcn", 1.2), ("toes", 0.2))}},
             "joints": {"back": {"parent": "pelvis", "child": "torso", "in_parent_m": [0, 0.1, 0], "in_child_m": [0, 0, 0]},
                        **{f"{j}_{k}": {"parent": p, "child": c, "in_parent_m": list(v), "in_child_m": [0, 0, 0]}
                           for k in "lr" for j, p, c, v in (("hip", "pelvis", f"femur_{k}", theirs(hips[k])),
                                                            ("knee", f"femur_{k}", f"tibia_{k}", in_femur(k, knees[k])),
                                                            ("ankle", f"tibia_{k}", f"talus_{k}", [0, -0.42, 0]),
                                                            ("subtalar", f"talus_{k}", f"calcn_{k}", [-0.05, -0.04, 0]))}},
             "markers": {**{k: {"body": "pelvis", "location_m": list(theirs(v))} for k, v in markers.items()},
                         **{k: {"body": f"femur_{k[0].lower()}", "location_m": list(in_femur(k[0].lower(), v))}
                            for k, v in thigh_markers.items()}}}
    for k in "lr":
        model["joints"][f"hip_{k}"]["in_child_m"] = list(in_femur(k, [0.0, 0.0, 0.0]))
    return seg, res, model


def test_the_phantom_s_hips_lengths_and_masses_come_out_as_they_were_made():
    seg, res, model = _phantom()
    rows, notes = scaled_model.segment_validation("s.static", seg, res, model, "s/phantom.osim")
    assert notes == [f"s/phantom.osim: no ankle_{k} centre (0 markers on its tibia_{k} and our shank_{k} in both models, "
                     "3 needed)" for k in "lr"]
    v = rows.set_index(["quantity", "joint", "dof"])
    assert (v.phase == "model").all() and (v.reference == "opensim").all() and (v.n_frames == 1).all()
    for k, out in (("l", -1), ("r", 1)):
        np.testing.assert_allclose([v.loc[("joint_centre", f"hip_{k}", a), "mean_diff"] for a in "xyz"],
                                   [0.03, 0.01, -0.005 * out], atol=1e-12)
        knee = {"l": [-0.01, -0.47, 0.0], "r": [0.005, -0.46, -0.003]}[k]
        np.testing.assert_allclose([v.loc[("joint_centre", f"knee_{k}", a), "mean_diff"] for a in "xyz"],
                                   np.subtract([0.0, -0.45, 0.0], knee), atol=1e-12)
        assert v.loc[("segment_length", f"thigh_{k}", "length"), "mean_diff"] == pytest.approx(0.45 - np.linalg.norm(knee))
        assert v.loc[("segment_length", f"shank_{k}", "length"), "mean_diff"] == pytest.approx(0.0, abs=1e-12)
        assert v.loc[("segment_mass", f"foot_{k}", "mass"), ["ours_mean", "reference_mean"]].tolist() == pytest.approx([1.0, 1.5])
    assert v.loc[("segment_mass", "upper_body", "mass"), "mean_diff"] == pytest.approx(0.0)       # torso + head
    assert v.loc[("segment_length", "pelvis", "hip_width"), "mean_diff"] == pytest.approx(-0.01)
    assert v.loc[("segment_mass", "body", "mass"), "reference_mean"] == pytest.approx(11 + 30 + 2 * 14)
    assert v.loc[("joint_centre", "hip_r", "x"), "reference_output"].endswith("by LASI, LPSI, RASI, SACR (0.0 mm RMS)")
    assert v.loc[("joint_centre", "knee_l", "y"), "reference_output"] == (
        "s/phantom.osim: knee_l, its femur_l laid onto our thigh_l by LKNE, LTHB, LTHI (0.0 mm RMS)")
    assert len(v) == 9 + 5 + 6 + 6


def test_hips_are_not_compared_without_three_pelvis_markers_in_both_or_on_markers_in_a_line():
    """Two pelvis markers in common: no hip rows (the knees, laid by the thighs', are compared);
    the pelvis markers in a line: none either; each said in one note for both hips."""
    seg, res, model = _phantom()
    two = res[~res.marker.isin(["SACR", "LPSI"])]
    rows, notes = scaled_model.segment_validation("s.static", seg, two, model, "s/phantom.osim")
    assert set(rows.loc[rows.quantity == "joint_centre", "joint"]) == {"knee_l", "knee_r"}
    assert "s/phantom.osim: no hip_l, hip_r centres (2 markers on its pelvis and our pelvis in both models, 3 needed)" in notes
    pelvis = res[res.segment == "pelvis"]
    line = pelvis.assign(offset_y_m=0.09, offset_x_m=0.0)
    for k in pelvis.marker:
        model["markers"][k]["location_m"] = [0.0, 0.09, pelvis.set_index("marker").loc[k, "offset_z_m"]]
    rows, notes = scaled_model.segment_validation("s.static", seg, pd.concat([line, res[res.segment != "pelvis"]]),
                                                  model, "s/phantom.osim")
    assert "hip_r" not in set(rows.joint) and "knee_r" in set(rows.joint)
    assert any(n.startswith("s/phantom.osim: no hip_l, hip_r centres (the markers ") and "are in a line" in n for n in notes)


def test_a_scale_setup_s_model_beside_it_is_compared_with_the_fit_and_a_broken_one_is_a_note(tmp_path):
    """OpenSim's gait2354 folder in a lab's subject folder, its ScaleTool's output model there as
    if OpenSim had run (here the generic, unscaled model: 75.16 kg against the subject's 72.6, and
    no markers): the fit sets our segments beside it in `validation` (phase 'model', on the static
    capture), and says in the subject's warnings that the hips are not compared without markers;
    a re-run rewrites nothing; a model that is not XML is a note of the run naming it, the fit of
    the subject goes on without the comparison."""
    from pipeline.stages import fit, ingest
    raw, derived = tmp_path / "raw", tmp_path / "derived"
    folder = raw / "lab" / "subject01"
    shutil.copytree(shared_path("opensim-gait2354"), folder)
    assert ingest.run(raw, derived)["notes"] == [] and fit.run(derived, raw=raw)["ok"] == 1
    shutil.copy(folder / "gait2354_simbody.osim", folder / "subject01_simbody.osim")
    ingest.run(raw, derived)
    assert fit.run(derived, raw=raw)["written"] == 1
    catalog.build(derived)
    with catalog.connect(derived) as con:
        source = json.loads(con.execute("SELECT opensim_model FROM captures WHERE kind = 'static'").fetchone()[0])["source"]
        v = con.execute("SELECT * FROM validation WHERE phase = 'model'").df().set_index(["quantity", "joint", "dof"])
        warnings = con.execute("SELECT warnings FROM subjects").fetchone()[0]
    assert source == "lab/subject01/subject01_simbody.osim"
    assert set(v.capture_id) == {"lab.subject01.subject01_static"} and len(v) == 9 + 5
    assert "lab/subject01/subject01_simbody.osim: no hip_l, hip_r centres (0 markers on its pelvis and our pelvis in both models" \
        in warnings
    assert v.loc[("segment_mass", "body", "mass"), ["ours_mean", "reference_mean"]].tolist() == pytest.approx([72.6, 75.1646], abs=1e-3)
    # the generic femur: 0.396 m; ours fitted on the markers
    assert v.loc[("segment_length", "thigh_r", "length"), "reference_mean"] == pytest.approx(0.396, abs=5e-4)
    assert v.loc[("segment_length", "thigh_r", "length"), "reference_output"] == "lab/subject01/subject01_simbody.osim: hip_r to knee_r"
    assert fit.run(derived, raw=raw)["written"] == 0
    # OpenSim run again, the model changed: the subject is fitted again and compared with it
    model = folder / "subject01_simbody.osim"
    model.write_text(model.read_text().replace("<mass>9.3013999999999992</mass>", "<mass>10.3014</mass>", 1))
    ingest.run(raw, derived)
    assert fit.run(derived, raw=raw)["written"] == 1
    catalog.build(derived)
    with catalog.connect(derived) as con:
        femur = con.execute("SELECT reference_mean FROM validation WHERE quantity = 'segment_mass' AND joint = 'thigh_r'").fetchone()[0]
    assert femur == pytest.approx(10.3014)
    (folder / "subject01_simbody.osim").write_text("<OpenSimDocument><Model")
    notes = ingest.run(raw, derived)["notes"]
    assert len(notes) == 1 and notes[0].startswith("lab/subject01/subject01_Setup_Scale.xml: the model it writes cannot be "
                                                   "read (lab/subject01/subject01_simbody.osim: not valid XML")
    assert fit.run(derived, raw=raw)["ok"] == 1
    # a model written out of the setup's folder is not looked for there: a note says so
    setup = folder / "subject01_Setup_Scale.xml"
    setup.write_text(setup.read_text().replace("subject01_simbody.osim", "../subject01_simbody.osim"))
    notes = ingest.run(raw, derived)["notes"]
    assert notes == ["lab/subject01/subject01_Setup_Scale.xml: the model it writes, ../subject01_simbody.osim, lies "
                     "outside its folder; the fitted segments are not compared with it (a setup's outputs are "
                     "looked for only inside its folder)"], notes
    catalog.build(derived)
    with catalog.connect(derived) as con:
        assert con.execute("SELECT count(*) FROM validation WHERE phase = 'model'").fetchone()[0] == 0


def test_the_scale_setup_names_the_model_its_marker_placer_writes_else_its_scaler_s():
    """read_setup's ``scaled_model``: the MarkerPlacer's output where it is applied and names one,
    else the ModelScaler's; a subfolder is kept, a GUI's absolute folder is the one of that name
    beside the setup, a path out of the setup's folder is none."""
    from pipeline.io.opensim_files import read_setup
    text = shared_path("opensim-gait2354", "subject01_Setup_Scale.xml").read_text()
    model = lambda t: read_setup(t, "s.xml")["scaled_model"]  # noqa: E731
    assert model(text) == "subject01_simbody.osim"
    assert model(text.replace("subject01_simbody.osim", "models/sub.osim")) == "models/sub.osim"
    assert model(text.replace("subject01_simbody.osim", "C:\\lab\\Results\\sub.osim")) == "Results/sub.osim"
    assert model(text.replace("subject01_simbody.osim", "../sub.osim")) is None
    assert read_setup(text.replace("subject01_simbody.osim", "../sub.osim"), "s.xml")["scaled_model_outside"] == "../sub.osim"
    assert read_setup(text, "s.xml")["scaled_model_outside"] is None
    assert model(text.replace("subject01_simbody.osim", "Unassigned")) == "subject01_scaledOnly.osim"
    import xml.etree.ElementTree as ET
    doc = ET.fromstring(text)
    doc.find(".//MarkerPlacer/apply").text = "false"
    assert model(ET.tostring(doc, encoding="unicode")) == "subject01_scaledOnly.osim"


def _knee(function: str) -> str:
    """A one-joint model whose knee translates along y by ``function`` of its angle."""
    return ("<OpenSimDocument><Model name='k'><BodySet><objects><Body name='femur_r'><mass>9</mass></Body>"
            "<Body name='tibia_r'><mass>3</mass></Body></objects></BodySet><JointSet><objects>"
            "<CustomJoint name='knee_r'><socket_parent_frame>/bodyset/femur_r</socket_parent_frame>"
            "<socket_child_frame>/bodyset/tibia_r</socket_child_frame><SpatialTransform>"
            "<TransformAxis name='rotation1'><coordinates>knee_angle_r</coordinates><axis>0 0 1</axis>"
            "<LinearFunction name='function'><coefficients>1 0</coefficients></LinearFunction></TransformAxis>"
            "<TransformAxis name='translation2'><coordinates>knee_angle_r</coordinates><axis>0 1 0</axis>"
            f"{function}</TransformAxis></SpatialTransform></CustomJoint></objects></JointSet></Model></OpenSimDocument>")


@pytest.mark.parametrize("function, at_zero", [
    ("<Constant><value>-0.4</value></Constant>", -0.4),
    ("<LinearFunction><coefficients>2 -0.4</coefficients></LinearFunction>", -0.4),
    ("<PolynomialFunction><coefficients>3 2 -0.4</coefficients></PolynomialFunction>", -0.4),
    ("<PiecewiseLinearFunction><x>0.5 1.5</x><y>-0.3 -0.1</y></PiecewiseLinearFunction>", -0.4),   # on along its slope
    ("<NaturalCubicSpline><x>-1 0 1</x><y>-0.5 -0.4 -0.5</y></NaturalCubicSpline>", -0.4),
    ("<MultiplierFunction><function><Constant><value>-0.2</value></Constant></function><scale>2</scale></MultiplierFunction>", -0.4),
    ("<MultiplierFunction><function><Constant><value>-0.4</value></Constant></function></MultiplierFunction>", -0.4),  # scale 1
    ("<GCVSpline><x>-1 0 1</x><y>0 0 0</y></GCVSpline>", None),
    ("<SimmSpline><x>0 0 1</x><y>0 0 0</y></SimmSpline>", None),
    ("<MultiplierFunction><scale>2</scale></MultiplierFunction>", None),
])
def test_each_kind_of_function_is_read_at_zero_or_is_none(function, at_zero):
    knee = osim_model.read_model(_knee(function), "k.osim")["joints"]["knee_r"]
    if at_zero is None:
        assert knee["in_parent_m"] is None
    else:
        assert knee["in_parent_m"] == pytest.approx([0.0, at_zero, 0.0])
    assert knee["parent"] == "femur_r" and knee["child"] == "tibia_r"


def test_a_body_without_a_name_or_a_number_that_is_none_is_refused_naming_the_file():
    with pytest.raises(OpenSimFileError, match="k.osim: a <Body> of its BodySet has no name"):
        osim_model.read_model(_knee("<Constant><value>0</value></Constant>").replace("<Body name='tibia_r'>", "<Body>"), "k.osim")
    with pytest.raises(OpenSimFileError, match="k.osim: joint knee_r's centre is not a finite number"):
        osim_model.read_model(_knee("<Constant><value>nan</value></Constant>"), "k.osim")


def test_a_subject_s_lengths_are_compared_where_the_joints_are_and_each_missing_one_is_said():
    """The phantom without its left knee's translation (a function not read) and without our right
    shank: the rest is compared, and the notes say which and why."""
    seg, res, model = _phantom()
    model["joints"]["knee_l"]["in_parent_m"] = None
    rows, notes = scaled_model.segment_validation("s.static", seg[seg.segment != "shank_r"], res, model, "p.osim")
    lengths = set(rows.loc[rows.quantity == "segment_length", "joint"])
    assert lengths == {"thigh_r", "shank_l", "pelvis"}
    assert notes[:2] == ["p.osim: no thigh_l length (knee_l's translation is a function not read)",
                         "p.osim: no shank_r length (our body has no shank_r)"]
    assert "p.osim: no knee_l centre (knee_l's translation is a function not read)" in notes
    assert "p.osim: no knee_r centre (our body has no shank_r)" in notes
    assert set(rows.loc[rows.quantity == "joint_centre", "joint"]) == {"hip_l", "hip_r"}     # knee_l unknown, no shank_r
