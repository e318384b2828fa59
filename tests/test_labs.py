"""Issue 21: ../shared/data laid out as labs keep their databases (tests/labs.py): who each capture
is of, which marker set it fits, what the body weighs, stray files, unsigned analog data, and
no implausible result passed as ok."""
import json
import shutil

import labs
import numpy as np
import pandas as pd
import pytest
from conftest import measure, shared_path

from pipeline.io import c3dtables
from pipeline.io.c3dfile import read_c3d
from pipeline.stages import ingest
from pipeline.store import catalog, quality


def q(con, sql, params=()):
    return con.execute(sql, list(params)).df()


def test_every_subject_is_identified_as_the_files_say(lab):
    _, _, con = lab
    subs = q(con, "SELECT s.subject_id, s.subject_name, s.status, s.marker_set, c.relpath AS static FROM subjects s "
                  "LEFT JOIN captures c ON c.capture_id = s.static_capture").set_index("subject_id")
    # the TRC exports name nobody: apart from the person beside them, who keeps the folder's id
    assert set(subs.index) == set(labs.EXPECTED) | {"hh.H02", "study.P01.unnamed", "study.P02.unnamed"}
    for sid, (name, static, ms) in labs.EXPECTED.items():
        row = subs.loc[sid]
        assert (row.subject_name, row.static, row.marker_set, row.status) == (name, static, ms, "ok"), sid
    # the study's condition folders are conditions, not subjects; its three children stay apart
    cond = q(con, "SELECT subject_id, list(DISTINCT condition ORDER BY condition) AS c FROM captures "
                  "WHERE dataset = 'study' AND relpath LIKE '%.c3d' GROUP BY ALL ORDER BY ALL")
    assert cond.set_index("subject_id").c.map(list).to_dict() == {
        "study.P01": ["Static", "Straight", "Turn"], "study.P02": ["Static", "Straight"], "study.P03": ["Static", "Straight"]}
    # a vendor's folder of several people: one subject per name the files give
    src = q(con, "SELECT DISTINCT subject_id, identity_source FROM captures WHERE dataset = 'vendor'")
    assert len(src) == 3 and set(src.identity_source) == {"file"}
    assert q(con, "SELECT identity_source FROM captures WHERE dataset = 'mapped'").identity_source.unique().tolist() == ["mapping"]


def test_no_capture_is_assigned_to_another_person(lab):
    """Every C3D of a subject that names anybody (SUBJECTS:NAMES, else its labels' prefix, read
    back from the file, not from the tables) names that subject; the files that name nobody
    (their names blanked) are the lab's mapping's."""
    raw, _, con = lab
    caps = q(con, "SELECT relpath, subject_id, identity_source FROM captures WHERE relpath LIKE '%.c3d'")
    names, unnamed = {}, set()
    for r in caps.itertuples():
        f = read_c3d(raw / r.relpath)
        named = c3dtables.subject_parameters(f)["subject_name"]
        if named is None:
            unnamed.add((r.relpath, r.subject_id))
        elif r.identity_source != "mapping":
            names.setdefault(r.subject_id, set()).add(named)
    assert {s for _, s in unnamed} == {"mapped.P07"}, unnamed
    assert all(len(v) == 1 for v in names.values()), names
    for sid, (name, _, _) in labs.EXPECTED.items():
        if sid in names:
            assert names[sid] == {name}, sid


def test_label_prefixes_are_stripped_and_fit_as_the_unprefixed(lab):
    _, _, con = lab
    labels = q(con, "SELECT DISTINCT marker FROM markers WHERE capture_id LIKE 'prefixed.%'").marker
    assert len(labels) > 50 and not labels.str.contains(":").any()
    seg = q(con, "SELECT subject_id, segment, length_m, com_x_m FROM segments WHERE subject_id IN "
                 "('prefixed.BELT', 'study.P02')").pivot(index="segment", columns="subject_id", values="length_m")
    assert np.allclose(seg["prefixed.BELT"], seg["study.P02"], atol=1e-9)


def _placements(con, sid):
    return q(con, "SELECT joint, joint_x_m, joint_y_m, joint_z_m FROM segments WHERE subject_id = ? AND "
                  "masses = 'de_leva'", [sid]).set_index("joint")


def test_sacrum_in_place_of_the_psis_markers_fits_the_same_pelvis(lab):
    """SACR at the midpoint of LPSI/RPSI gives Plug-in Gait's pelvis frame, hence the same hip
    and knee centres (to 0.1 mm), lower and full body; Helen Hayes with the lab's spellings
    (one known only to its markers.toml) fits the same body; without that file it fails
    naming the closest set and what it lacks."""
    _, _, con = lab
    legs = ("hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r")
    # Helen Hayes has no knee alignment device: its ankle chords use the tibia wand (1.1 mm apart)
    for a, b, joints in (("sacr.K01", "study.P03", legs), ("sacr.A01", "study.P01", legs),
                         ("hh.H01", "sacr.K01", legs[:4])):
        pa, pb = _placements(con, a), _placements(con, b)
        for j in joints:
            assert np.abs(pa.loc[j].to_numpy() - pb.loc[j].to_numpy()).max() < 1e-4, (a, b, j)
    err = q(con, "SELECT error FROM subjects WHERE subject_id = 'hh.H02'").error.iloc[0]
    assert "closest is helen_hayes" in err and "LKNE, RKNE" in err
    aliases = q(con, "SELECT marker_aliases FROM subjects WHERE subject_id = 'hh.H01'").marker_aliases.iloc[0]
    assert json.loads(aliases) == {"L.Condyle": "LKNE", "R.Condyle": "RKNE"}
    # the walks are read through the same names: every stage ran
    ok = q(con, "SELECT stage, status FROM capture_quality WHERE capture_id = 'hh.H01.H01_walk'")
    assert set(ok.stage) == set(quality.STAGES) and (ok.status != "failed").all()


def test_cgm2_labels_fit_their_set(lab):
    _, _, con = lab
    cgm = q(con, "SELECT marker, segment FROM fit_residuals WHERE subject_id = 'vendor.samples.S02'")
    assert {"LTHAP", "LTHAD", "LTIAP", "LTIAD"} <= set(cgm.marker)       # the CGM 2.3 clusters ride on the body
    assert (cgm.set_index("marker").loc[["LTHAP", "LTHAD"], "segment"] == "thigh_l").all()


def test_a_walk_without_heel_markers_keeps_its_foot(lab):
    """The walk's heel markers are gone (the static has them): the foot rides on the toe marker
    with its inversion held as in the static, and its ankle angles agree with Vicon's as the
    walk with heels does (Plug-in Gait's LAnkleAngles in the file)."""
    _, derived, con = lab
    v = q(con, "SELECT joint, dof, rms, n_frames FROM validation WHERE capture_id = 'noheel.F01.F01_walk' AND "
               "quantity = 'angle' AND joint LIKE 'ankle%' AND dof = 'dorsiflexion'")
    assert len(v) == 2 and (v.n_frames > 100).all()
    # measured 2.9 / 3.8 deg left / right (with the heels, the same walk as study.P03: 2.8 / 2.3)
    assert v.rms.max() < 5.0, v
    inv = q(con, "SELECT max(abs(angle_rad)) AS m FROM joint_angles WHERE walk_id = 'noheel.F01.F01_walk' AND "
                 "dof = 'inversion' AND valid").m.iloc[0]
    assert np.degrees(inv) < 0.5                     # measured 0.01 deg (with the heels: 0.97)


def test_body_mass_from_where_the_lab_keeps_it(lab):
    _, _, con = lab
    s = q(con, "SELECT subject_id, mass_kg, mass_source, height_m, height_source FROM subjects").set_index("subject_id")
    assert s.loc["opensim.gait2354", ["mass_kg", "mass_source"]].tolist() == [pytest.approx(72.6), "opensim_scale"]
    assert s.loc["opensim.gait2354", "height_m"] == pytest.approx(1.8034)
    assert s.loc["mass.M01", ["mass_kg", "mass_source"]].tolist() == [74.0, "gaitware.toml"]
    assert s.loc["study.P01", "mass_source"] == "file"
    # a PROCESSING:Bodymass of 0 is no mass: NULL in captures, never 0 kg
    m = q(con, "SELECT body_mass_kg FROM captures WHERE subject_id = 'mass.M01'").body_mass_kg
    assert m.isna().all()


def test_stray_exports_beside_the_captures_do_not_fail_their_subject(lab):
    _, _, con = lab
    choice = q(con, "SELECT capture_id, chosen, reason FROM static_choice WHERE subject_id = 'study.P01'").set_index("capture_id")
    assert choice.loc["study.P01.Static.P01_01", "chosen"]
    assert not choice.loc["study.P01.Static.P01_01_processed", "chosen"]
    assert "fit no known marker set" in choice.loc["study.P01.Static.P01_01_processed", "reason"]
    cq = q(con, "SELECT capture_id, stage, status, reasons FROM capture_quality WHERE status = 'failed'").set_index("capture_id")
    assert cq.loc["study.P01.Static.P01_01_processed", "stage"] == "fit"
    processed = cq.loc["study.P02.Straight.P02_06_processed"]
    assert processed.stage == "kinematics" and "lacks LTHI" in processed.reasons
    assert "fit no known marker set" in cq.loc["study.P02.Straight.P02_06_export", "reasons"]
    assert set(cq.index) == {"study.P01.Static.P01_01_processed", "study.P02.Straight.P02_06_processed",
                             "study.P01.Static.P01_01_export", "study.P02.Straight.P02_06_export",
                             "hh.H02.H02_static", "hh.H02.H02_walk"}
    # the people beside them are whole
    ok = q(con, "SELECT subject_id, status FROM subjects WHERE subject_id IN ('study.P01', 'study.P02')")
    assert (ok.status == "ok").all() and len(ok) == 2


def test_unsigned_analog_reads_as_its_signed_twin(lab):
    """The c3d package's writer wrote the same walk as signed and as unsigned 16-bit analog (offset
    32768): their plates agree within 0.1 N (measured: exactly), and with the float original
    the copies were made from within 0.1 N (the 16-bit quantisation: measured 0.014 N)."""
    raw, derived, con = lab
    fp = q(con, "SELECT capture_id, plate, sample, fx_n, fy_n, fz_n FROM force_plates WHERE capture_id LIKE "
                "'unsigned.U01.U01_walk_%' ORDER BY capture_id, plate, sample")
    s = fp[fp.capture_id.str.endswith("signed") & ~fp.capture_id.str.endswith("unsigned")]
    u = fp[fp.capture_id.str.endswith("unsigned")]
    assert len(s) == len(u) > 1000
    cols = ["fx_n", "fy_n", "fz_n"]
    assert np.abs(s[cols].to_numpy() - u[cols].to_numpy()).max() < 0.1
    assert u.fz_n.max() > 700                                        # a walk's load, not an offset
    orig = c3dtables.plate_tables(read_c3d(shared_path("plugingait", "PiG_Motion3_noFF.c3d")), "x", [], moving=True)[1]
    assert np.abs(orig[cols].to_numpy() - u[cols].to_numpy()).max() < 0.1


def test_unsigned_corpus_files_against_ezc3d():
    """The format corpus's three ANALOG:FORMAT UNSIGNED files store floats; their OFFSETs are int16
    words that C3D.org's guide says to read as unsigned. Where ezc3d and the guide read an
    offset alike (0..32767, or -32768 = 32768) our analog values equal ezc3d's. On the other 21
    channels ezc3d takes |offset| (-32750 as 32750, the guide 32786); over the 18 of them in
    128analogchannels.c3d, whose 14 plates stand mostly empty, the guide's reading leaves the
    samples nearer their offset (median 43.5 against 58.5 counts)."""
    ezc3d = pytest.importorskip("ezc3d")
    for rel in ("formats/c3d-org/sample_17/128analogchannels.c3d", "formats/openma-other/parameterOverflow.c3d",
                "formats/openma-other/shd01.c3d"):
        path = shared_path(*rel.split("/"))
        f = read_c3d(path)
        ez = ezc3d.c3d(str(path))["data"]["analogs"][0].T
        off = f.numbers("ANALOG", "OFFSET").ravel()[:f.analog.shape[1]]
        alike = (off >= 0) | (off == -32768)
        n = min(len(ez), len(f.analog))
        assert np.allclose(f.analog[:n, alike], ez[:n, alike], rtol=1e-6, atol=1e-6), rel
        if "128analog" in rel:
            bad = np.flatnonzero(~alike)
            guide = np.median([np.median(np.abs(f.analog_raw[:, c] - (off[c] + 65536))) for c in bad])
            absolute = np.median([np.median(np.abs(f.analog_raw[:, c] - abs(off[c]))) for c in bad])
            assert len(bad) == 18 and guide < absolute - 10, (guide, absolute)
    # the plates read a walk and empty plates, not the constant 2.6-3.1 kN that signed offsets made
    # of them (parameterOverflow's plates 1-2, 128analogchannels' plates 2 and 4)
    fp = c3dtables.plate_tables(read_c3d(shared_path("formats", "openma-other", "parameterOverflow.c3d")), "x", [])[2]
    fz = fp.groupby("plate").fz_n
    assert fz.max().loc[[1, 2]].between(300, 450).all() and fz.min().loc[[1, 2]].abs().max() < 5
    fp = c3dtables.plate_tables(read_c3d(shared_path("formats", "c3d-org", "sample_17", "128analogchannels.c3d")), "x", [])[2]
    assert fp.groupby("plate").fz_n.median().abs().max() < 5


def test_a_plate_offset_is_zeroed_on_its_quietest_unloaded_window(tmp_path):
    """The sample's walk with 150 N added to plate 1's vertical channel (no FORCE_PLATFORM:ZERO to
    remove it): ingest finds the plate's quietest unloaded window, removes the offset with a
    warning naming the plate, and the plate reads as the original within 1 N."""
    from conftest import ROOT
    src = ROOT / "raw" / "pycgm" / "subject01" / "Movement_trial.c3d"
    f = read_c3d(src)
    fz_channel = int(np.asarray(f.numbers("FORCE_PLATFORM", "CHANNEL")).reshape(-1, 6)[0][2])
    scale = float(f.numbers("ANALOG", "SCALE").ravel()[fz_channel - 1]) * float(f.number("ANALOG", "GEN_SCALE", 1.0))
    path = labs.copy(src, tmp_path / "raw" / "lab" / "s1" / "walk.c3d")
    labs.add_to_channel(path, fz_channel, 150.0 / scale)
    derived = tmp_path / "derived"
    ingest.run(tmp_path / "raw", derived)
    plates = pd.read_parquet(next((derived / "tables" / "plates").rglob("*.parquet"))).set_index("plate")
    # the plate's own unloaded level in the file (5.6 N, under the 20 N that zeroing waits for)
    # goes with the 150 N
    orig_plates, orig, _ = c3dtables.plate_tables(f, "x", [], moving=True)
    own = orig_plates.set_index("plate").loc[1, "baseline_fz_n"]
    assert plates.loc[1, "zeroing"] == "quietest" and plates.loc[1, "offset_removed_n"] == pytest.approx(150.0 - own, abs=1.0)
    assert (plates.loc[[2, 3, 4], "zeroing"] == "none").all() and plates.loc[1, "baseline_fz_n"] < 0.5
    cap = pd.read_parquet(derived / "tables" / "captures" / "captures.parquet").iloc[0]
    assert "plate 1: its unloaded baseline read 144 N" in cap.warnings
    ours = pd.read_parquet(next((derived / "tables" / "force_plates").rglob("*.parquet")))
    a, b = ours[ours.plate == 1].fz_n.to_numpy(), orig[orig.plate == 1].fz_n.to_numpy()
    assert np.ptp(a - b) < 1.0 and abs(np.mean(a - b)) == pytest.approx(own, abs=1.0)


def test_implausible_results_are_flagged_kept_and_left_out(lab, tmp_path):
    """A subject given a third of its mass (a typo in its subject.toml): its walk's joint torques
    and residual force cross schema/quality.toml's limits; the capture keeps every table, is
    implausible in capture_quality with the measured values, opens its report page with a red
    banner, and named queries and comparisons leave it out unless asked."""
    import subprocess
    import sys

    from pipeline import report
    raw, derived, _ = lab
    work_raw, work = tmp_path / "raw", tmp_path / "derived"
    shutil.copytree(raw / "mass", work_raw / "mass")
    shutil.copytree(raw / "study" / "P02", work_raw / "study" / "P02")
    (work_raw / "mass" / "M01" / "subject.toml").write_text("mass_kg = 24.0\n")
    measure(work_raw, work)
    con = catalog.connect(work)
    try:
        cq = q(con, "SELECT stage, status, reasons FROM capture_quality WHERE capture_id = 'mass.M01.M01_walk'")
        dyn = cq.set_index("stage").loc["dynamics"]
        assert dyn.status == "implausible" and "residual force peaks at" in dyn.reasons and "N m/kg" in dyn.reasons
        assert q(con, "SELECT count(*) AS n FROM joint_loads WHERE walk_id = 'mass.M01.M01_walk'").n.iloc[0] > 1000
        page = report.capture_page(con, "mass.M01.M01_walk")
        assert page.index("class='banner' data-quality='implausible'") < page.index("<h2>")
    finally:
        con.close()
    run = lambda *a: subprocess.run([sys.executable, "-m", "pipeline", *a, "--derived", str(work)],  # noqa: E731
                                    capture_output=True, text=True)
    plain = run("sql", "--query", "peak_knee_moment", "--format", "csv")
    every = run("sql", "--query", "peak_knee_moment", "--format", "csv", "--include-implausible")
    assert plain.returncode == every.returncode == 0, plain.stderr
    assert "mass.M01" not in plain.stdout and "mass.M01" in every.stdout and "study.P02" in plain.stdout
    out = run("report", "--out", str(tmp_path / "r"), "--compare", "subject=mass.M01", "subject=study.P02")
    assert out.returncode == 2 and "--include-implausible" in out.stderr
    out = run("report", "--out", str(tmp_path / "r"), "--compare", "subject=mass.M01", "subject=study.P02",
              "--include-implausible")
    assert out.returncode == 0, out.stderr
    # a name several subjects go by selects none of them
    (work_raw / "mass" / "M02").mkdir()
    for p in (work_raw / "mass" / "M01").glob("*.c3d"):
        shutil.copy(p, work_raw / "mass" / "M02" / p.name.replace("M01", "M02"))
    measure(work_raw, work)
    out = run("report", "--out", str(tmp_path / "r"), "--compare", "subject=noFlatFoot", "subject=study.P02",
              "--include-implausible")
    assert out.returncode == 2 and "'noFlatFoot' names 2 subjects (mass.M01, mass.M02)" in out.stderr


def test_identity_rules_by_hand():
    """The folder rule on layouts labs use, without files: condition folders (a known word, or a
    name repeated under sibling folders) move the subject up; names the files give split a
    shared folder; a subject never spans two folders; gaitware.toml's layout decides when given."""
    from pipeline.io import identity
    rows = [{"relpath": p, "subject_name": n, "body_mass_kg": m} for p, n, m in [
        ("s/P01/Static/a.c3d", "P01", 30), ("s/P01/Session 2/Walk/b.c3d", "P01", 30), ("s/Anna/Pre/c.c3d", None, None),
        ("s/Ben/Pre/d.c3d", None, None), ("v/x/e.c3d", "Ann", 50), ("v/x/f.c3d", "Bob", 80), ("v/x/g.c3d", None, None),
        ("u/y/h.c3d", None, 50.0), ("u/y/i.c3d", None, 81.0), ("w/Pre/Zoe/j.c3d", None, None),
        ("w/Post/Zoe/k.c3d", None, None), ("w/Pre/Max/l.c3d", None, None), ("w/Post/Max/m.c3d", None, None),
        ("lab/Anna/C3D/n.c3d", None, None), ("s/P07/Barfuss/o.c3d", None, None), ("s/P08/Barfuss/p.c3d", None, None)]]
    who = identity.assign(rows, {})
    sid = {k: v["subject_id"] for k, v in who.items()}
    assert sid["s/P01/Static/a.c3d"] == sid["s/P01/Session 2/Walk/b.c3d"] == "s.P01"
    assert who["s/P01/Session 2/Walk/b.c3d"]["condition"] == "Session 2/Walk"
    assert (sid["s/Anna/Pre/c.c3d"], sid["s/Ben/Pre/d.c3d"]) == ("s.Anna", "s.Ben")
    assert len({sid["v/x/e.c3d"], sid["v/x/f.c3d"], sid["v/x/g.c3d"]}) == 3
    assert sid["u/y/h.c3d"] != sid["u/y/i.c3d"]                   # unnamed, 31 kg apart: two people
    # a name repeated under conditions is a person seen twice, not a condition of everybody's:
    # Zoe and Max stay apart, each twice, until the lab's layout says who is who
    assert len({sid[p] for p in ("w/Pre/Zoe/j.c3d", "w/Post/Zoe/k.c3d", "w/Pre/Max/l.c3d", "w/Post/Max/m.c3d")}) == 4
    assert sid["lab/Anna/C3D/n.c3d"] == "lab.Anna"                 # a folder of C3D files is no subject
    assert (sid["s/P07/Barfuss/o.c3d"], who["s/P07/Barfuss/o.c3d"]["condition"]) == ("s.P07", "Barfuss")
    cfg = identity.read_config('layout = "{condition}/{subject}/{trial}"\n', "w")
    mapped = identity.assign(rows, {"w": cfg})
    assert mapped["w/Pre/Zoe/j.c3d"]["subject_id"] == mapped["w/Post/Zoe/k.c3d"]["subject_id"] == "w.Zoe"
    assert (mapped["w/Pre/Zoe/j.c3d"]["condition"], mapped["w/Pre/Zoe/j.c3d"]["identity_source"]) == ("Pre", "mapping")
    assert mapped["w/Pre/Zoe/j.c3d"]["subject_folder"] == "w/Pre/Zoe"
    for bad, why in (('layout = "{trial}"', r"layout must be a pattern naming \{subject\}"),
                     ('layout = "{subject}/{cond}/{trial}"', r"unknown field \{cond\}"),
                     ('layout = "{subject}/{subject}_{trial}"', r"\{subject\} named twice"),
                     ('layout = [1', "not valid TOML")):
        with pytest.raises(identity.IdentityError, match=r"w/gaitware.toml: .*" + why):
            identity.read_config(bad + "\n", "w")


def test_a_bad_gaitware_toml_fails_the_captures_it_speaks_for_and_nothing_else(tmp_path):
    from conftest import ROOT
    raw = tmp_path / "raw"
    shutil.copytree(ROOT / "raw", raw)
    (raw / "pycgm" / "gaitware.toml").write_text('layout = "{subject}/{cond}/{trial}"\n')
    s = ingest.run(raw, tmp_path / "d")
    cap = pd.read_parquet(tmp_path / "d" / "tables" / "captures" / "captures.parquet").set_index("relpath")
    bad = cap[cap.dataset == "pycgm"]
    assert s["failed"] == 2 and (bad.status == "failed").all()
    assert bad.error.str.contains(r"pycgm/gaitware.toml: layout .* unknown field \{cond\}").all()
    assert (cap[cap.dataset == "opensim"].status == "ok").all()
    assert not list((tmp_path / "d" / "tables" / "markers").glob("dataset=pycgm/*.parquet"))


def test_two_subjects_prefixes_keep_each_to_its_own():
    """Two people's markers in one capture (Bob: 2 labels, Ann: 3): the capture is Ann's, her
    prefix alone is stripped, and Bob's markers keep theirs, so no label of Ann's is his."""
    notes = []
    out, main = c3dtables.strip_prefixes(["Bob:LASI", "Bob:RASI", "Ann:LASI", "Ann:RASI", "Ann:LKNE"], notes)
    assert (out, main) == (["Bob:LASI", "Bob:RASI", "LASI", "RASI", "LKNE"], "Ann")
    assert "the labels of 'Bob:' (2) keep their prefix" in notes[0]


def test_spellings_of_one_landmark_are_recognised():
    from pipeline.body import markersets
    ms = markersets.load()["plugingait_lowerbody"]
    labels = ["L_ASIS", "R.ASIS", "LeftPSIS", "RightPSIS", "l thigh", "R_THI", "LKnee", "RKNE", "L.Tib", "RTIB",
              "L_ANK", "RightAnkle", "LHeel", "R.HEE", "LTOE", "R_TOE"]
    rename = ms.match(labels)
    assert rename == {"L_ASIS": "LASI", "R.ASIS": "RASI", "LeftPSIS": "LPSI", "RightPSIS": "RPSI", "l thigh": "LTHI",
                      "R_THI": "RTHI", "LKnee": "LKNE", "L.Tib": "LTIB", "L_ANK": "LANK", "RightAnkle": "RANK",
                      "LHeel": "LHEE", "R.HEE": "RHEE", "R_TOE": "RTOE"}
    assert not ms.missing({rename.get(lab, lab) for lab in labels})
    # a label the set spells literally is never taken by another spelling of it
    assert ms.match(["LASI", "L.ASIS"]) == {}
    # a lab's own name only its markers.toml knows
    assert ms.match(["L.Hip.Front"], {"L.Hip.Front": "LASI"}) == {"L.Hip.Front": "LASI"}
