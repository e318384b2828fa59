"""Issue 23: the digital human as an OpenSim model (pipeline/body/osim.py), checked by OpenSim
itself (``pip install opensim``; the tests skip where it is not installed)."""
import json

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from pipeline.body import human, osim
from pipeline.io.opensim_files import Y_UP_TO_Z_UP
from pipeline.store import catalog

opensim = pytest.importorskip("opensim", reason="OpenSim is not installed (pip install opensim: a test dependency)")


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """OpenSim writes its log (opensim.log) to the working directory: the test's own folder."""
    monkeypatch.chdir(tmp_path)


def _load(path):
    """OpenSim's model of ``path`` and its initial state."""
    m = opensim.Model(str(path))
    return m, m.initSystem()


def _random_configurations(model, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    Q = np.tile(pin.neutral(model), (n, 1))
    Q[:, 7:] = lo + (hi - lo) * rng.uniform(0.05, 0.95, (n, len(lo)))
    Q[:, :3] = rng.uniform([-2, -1, 0.7], [2, 1, 1.1], (n, 3))
    turn = Rotation.from_euler("zxy", rng.uniform([-np.pi, -0.4, -0.4], [np.pi, 0.4, 0.4], (n, 3)))
    Q[:, 3:7] = (turn * Rotation.from_matrix(human.R_STAND)).as_quat()
    return Q


def test_opensim_loads_the_exported_human_and_puts_every_marker_where_pinocchio_does(sample_db, tmp_path):
    """The sample's fitted subject as .osim: OpenSim loads it without a warning; at 20 random
    configurations (every DOF within its range, the pelvis anywhere) set as the model's
    coordinates, OpenSim's markers and sole points are Pinocchio's to 1e-9 m (measured 5e-12), its
    mass and whole-body centre of mass too, with our z-up lab rotated to OpenSim's y-up."""
    derived, _ = sample_db
    con = catalog.connect(derived)
    sub = con.execute("SELECT subject_id, model_path FROM subjects WHERE status = 'ok' ORDER BY 1 LIMIT 1").df().iloc[0]
    con.close()
    model = human.load_urdf(derived / sub["model_path"])
    path = tmp_path / "subject.osim"
    path.write_text(osim.model_xml(model, sub["subject_id"]))
    om, state = _load(path)
    log = (tmp_path / "opensim.log").read_text() if (tmp_path / "opensim.log").exists() else ""
    assert "[warning]" not in log.lower() and "[error]" not in log.lower(), log
    assert om.getNumBodies() == len(human.load_definition().segments)
    assert om.getTotalMass(state) == pytest.approx(human.total_mass(model), abs=1e-9)
    coords = om.getCoordinateSet()
    names = {coords.get(i).getName() for i in range(coords.getSize())}
    assert set(osim.PELVIS) <= names and len(names) == 6 + model.nq - 7
    markers = om.getMarkerSet()
    frame_of = osim.marker_frames(model)
    # every marker frame under its label, a wrist centroid A+B as A_B, and the four sole points
    labels = {f.name[7:].replace("+", "_") for f in model.frames if f.name.startswith("marker_")
              and not f.name.endswith("_fixed")} | {f"foot_{s}_{p}" for s in "lr" for p in ("heel", "toe")}
    assert {markers.get(i).getName() for i in range(markers.getSize())} == set(frame_of) == labels
    assert any("+" in f for f in frame_of.values())
    assert sum(k.startswith("foot_") for k in frame_of) == 4 and len(frame_of) > 30
    data = model.createData()
    Q = _random_configurations(model, 20)
    values = osim.coordinates(model, Q)
    worst = com_worst = 0.0
    for i, q in enumerate(Q):
        for name, v in values.items():
            coords.get(name).setValue(state, float(v[i]), False)
        om.realizePosition(state)
        pin.framesForwardKinematics(model, data, q)
        for k in range(markers.getSize()):
            p = markers.get(k).getLocationInGround(state)
            ours = data.oMf[model.getFrameId(frame_of[markers.get(k).getName()])].translation
            worst = max(worst, np.linalg.norm(Y_UP_TO_Z_UP @ np.array([p.get(0), p.get(1), p.get(2)]) - ours))
        c = om.calcMassCenterPosition(state)
        com = Y_UP_TO_Z_UP @ np.array([c.get(0), c.get(1), c.get(2)])
        com_worst = max(com_worst, np.linalg.norm(com - pin.centerOfMass(model, model.createData(), q)))
    assert worst < 1e-9 and com_worst < 1e-9, (worst, com_worst)


def test_the_pelvis_coordinates_are_zero_standing_facing_x_and_turn_with_it():
    """Standing upright facing +x the six pelvis coordinates are 0; turned 90 deg to the left
    (facing +y) pelvis_rz is +pi/2 and the others stay 0; a position is the base's, in m."""
    Q = np.zeros((2, 7))
    Q[:, :3] = [[0.1, 0.2, 0.9], [0.0, 0.0, 1.0]]
    Q[0, 3:7] = Rotation.from_matrix(human.R_STAND).as_quat()
    Q[1, 3:7] = (Rotation.from_euler("z", 90, degrees=True) * Rotation.from_matrix(human.R_STAND)).as_quat()

    class NoJoints:                       # a model without DOFs: only the pelvis' coordinates
        def existJointName(self, name):
            return False
    c = osim.coordinates(NoJoints(), Q)
    assert set(c) == set(osim.PELVIS)
    # a walk turning through 180 deg: the heading stays continuous (170 -> 190 deg, not -170)
    turning = np.zeros((21, 7))
    turning[:, 3:7] = (Rotation.from_euler("z", np.linspace(170, 190, 21)[:, None], degrees=True)
                       * Rotation.from_matrix(human.R_STAND)).as_quat()
    rz = osim.coordinates(NoJoints(), turning)["pelvis_rz"]
    assert np.degrees(rz) == pytest.approx(np.linspace(170, 190, 21), abs=1e-9)
    assert [c[k][0] for k in osim.PELVIS] == pytest.approx([0.1, 0.2, 0.9, 0, 0, 0], abs=1e-12)
    assert [c[k][1] for k in ("pelvis_rz", "pelvis_rx", "pelvis_ry")] == pytest.approx([np.pi / 2, 0, 0], abs=1e-12)


def test_a_trc_round_trips_through_y_up_exactly_and_opensim_reads_our_files(tmp_path):
    """z-up positions written as OpenSim's y-up TRC (in m) and read back by ingest's reader are
    the same floats, NaN where unseen; OpenSim reads the TRC's markers and a .mot of
    coordinates (in degrees) as written."""
    from pipeline.io import opensim_files
    rng = np.random.default_rng(5)
    xyz = rng.normal(0, 1, (7, 4, 3))
    xyz[3, 2] = np.nan
    t = np.arange(7) / 100.0
    trc = tmp_path / "walk.trc"
    trc.write_text(opensim_files.trc_text(["LASI", "RASI", "LHEE", "RHEE"], t, xyz, 100.0))
    back = opensim_files.trc_markers_m(opensim_files.read_trc(trc))
    assert np.array_equal(np.isnan(back), np.isnan(xyz)) and np.array_equal(back[~np.isnan(back)], xyz[~np.isnan(xyz)])
    table = opensim.TimeSeriesTableVec3(str(trc))
    assert list(table.getColumnLabels()) == ["LASI", "RASI", "LHEE", "RHEE"] and table.getNumRows() == 7
    v = table.getRowAtIndex(0)[1]
    assert Y_UP_TO_Z_UP @ np.array([v.get(0), v.get(1), v.get(2)]) == pytest.approx(xyz[0, 1], abs=1e-12)
    mot = tmp_path / "walk_ik.mot"
    mot.write_text(opensim_files.mot_text("walk_ik", t, {"hip_l_flexion": np.degrees(xyz[:, 0, 0])}, in_degrees=True))
    s = opensim.Storage(str(mot))
    labels = s.getColumnLabels()
    assert s.getSize() == 7 and s.isInDegrees() and [labels.get(i) for i in range(labels.getSize())] == [
        "time", "hip_l_flexion"]


def test_gaitware_export_opensim_writes_what_opensim_replays_as_ours(sample_db, tmp_path):
    """`export opensim` on a copy of the sample's run: per subject its .osim, per capture its .trc
    (the markers table's positions, bit for bit once read back and turned z-up) and _ik.mot;
    OpenSim's model set to the .mot's coordinates (degrees) at 5 frames puts every marker where
    Pinocchio's does at our configuration of that frame (1e-9 m); a re-run rewrites nothing."""
    import shutil

    from pipeline.core import gait_events
    from pipeline.io import opensim_files
    from pipeline.stages import export
    derived = tmp_path / "derived"
    shutil.copytree(sample_db[0], derived)
    s = export.run(derived)
    assert s["failed"] == 0 and s["subjects_failed"] == 0 and s["ok"] >= 1
    con = catalog.connect(derived)
    cid, sid, mp = con.execute("SELECT c.capture_id, c.subject_id, s.model_path FROM captures c JOIN subjects s USING "
                               "(subject_id) WHERE c.capture_id IN (SELECT walk_id FROM pelvis_pose) ORDER BY 1 LIMIT 1"
                               ).fetchone()
    mk = con.execute("SELECT frame, marker, x_m, y_m, z_m FROM markers WHERE capture_id = ? ORDER BY frame, marker",
                     [cid]).df()
    angles = con.execute("SELECT * FROM joint_angles WHERE walk_id = ? AND variant = 'as_measured'", [cid]).df()
    pose = con.execute("SELECT * FROM pelvis_pose WHERE walk_id = ? AND variant = 'as_measured'", [cid]).df()
    con.close()
    where = derived / export.folder(sid)
    trc = opensim_files.read_trc(where / f"{cid}.trc")
    back = opensim_files.trc_markers_m(trc)
    col = {m: k for k, m in enumerate(trc.labels)}
    rows = np.searchsorted(np.unique(mk.frame), mk.frame.to_numpy())      # the TRC's rows: the frames in order
    got = back[rows, [col[m] for m in mk.marker]]
    want = mk[["x_m", "y_m", "z_m"]].to_numpy()
    assert np.array_equal(np.isnan(got), np.isnan(want)) and np.array_equal(got[~np.isnan(got)], want[~np.isnan(want)])
    model = human.load_urdf(derived / mp)
    om, state = _load(where / f"{sid}.osim")
    table = opensim.TimeSeriesTable(str(where / f"{cid}_ik.mot"))
    labels = list(table.getColumnLabels())
    frames, Q = gait_events.configurations_from_tables(model, angles, pose)
    coords, markers, data = om.getCoordinateSet(), om.getMarkerSet(), model.createData()
    worst = 0.0
    for i in np.linspace(0, len(frames) - 1, 5).astype(int):
        row = table.getRowAtIndex(int(i))
        for k, name in enumerate(labels):
            v = row[k]
            coords.get(name).setValue(state, v if name in osim.PELVIS[:3] else np.radians(v), False)
        om.realizePosition(state)
        pin.framesForwardKinematics(model, data, Q[i])
        for k in range(markers.getSize()):
            name = markers.get(k).getName()
            p = markers.get(k).getLocationInGround(state)
            ours = data.oMf[model.getFrameId(osim.marker_frames(model)[name])].translation
            worst = max(worst, np.linalg.norm(Y_UP_TO_Z_UP @ np.array([p.get(0), p.get(1), p.get(2)]) - ours))
    assert worst < 1e-9, worst
    again = export.run(derived)
    assert again["written"] == 0 and again["subjects_written"] == 0


@pytest.fixture(scope="module")
def exported(lab, tmp_path_factory):
    """The labs' layout of the shared data (Plug-in Gait, OpenSim's gait2354 walk), measured, then
    `export opensim` on a copy: (DERIVED, a connection, [(folder, capture file name, capture id)])."""
    import shutil

    from pipeline import store
    from pipeline.stages import export
    derived = tmp_path_factory.mktemp("osim") / "derived"
    shutil.copytree(lab[1], derived)
    s = export.run(derived)
    assert s["failed"] == 0 and s["subjects_failed"] == 0 and s["ok"] >= 10
    con = catalog.connect(derived)
    rows = con.execute("SELECT capture_id, subject_id FROM captures WHERE capture_id IN (SELECT walk_id FROM "
                       "joint_loads) ORDER BY 1").fetchall()
    caps = [(derived / export.folder(sid), store.safe_name(cid), cid) for cid, sid in rows]
    yield derived, con, caps
    con.close()


@pytest.fixture(scope="module")
def id_runs(exported):
    """OpenSim's InverseDynamicsTool on every exported capture: capture id -> (our _id.sto,
    OpenSim's)."""
    import opensim_tools
    return {cid: opensim_tools.run_id(folder, name) for folder, name, cid in exported[2]}


@pytest.fixture(scope="module")
def stair_ik(sample_db, tmp_path_factory):
    """The sample's stair descent exported and OpenSim's InverseKinematicsTool run on it:
    (DERIVED, its ``captures`` row, our ``_ik.mot``, OpenSim's)."""
    import shutil

    import opensim_tools

    from pipeline import store
    from pipeline.stages import export
    derived = tmp_path_factory.mktemp("stair") / "derived"
    shutil.copytree(sample_db[0], derived)
    assert export.run(derived)["failed"] == 0
    con = catalog.connect(derived)
    row = con.execute("SELECT * FROM captures WHERE capture_id IN (SELECT walk_id FROM pelvis_pose WHERE variant = "
                      "'as_measured') ORDER BY capture_id LIMIT 1").df().iloc[0].to_dict()
    con.close()
    ours, theirs = opensim_tools.run_ik(derived / export.folder(row["subject_id"]), store.safe_name(row["capture_id"]))
    return derived, row, ours, theirs


def test_opensim_inverse_kinematics_reproduces_the_stair_descent_s_legs(stair_ik):
    """OpenSim's InverseKinematicsTool on the sample's exported stair descent, whose left ankle
    sits at its dorsiflexion bound (35 deg) in 90 of its frames: every leg coordinate within 0.5
    deg RMS of ours (measured: up to 0.28, the left inversion). With the steps
    clipped at the bounds instead of the angle held there (ik.held_at_bounds) the left inversion
    was 4.49 deg off, the right 1.10: the solve crept along the bound and the sweep lagged into
    another basin; while a frame could end on a step of the Jacobian held from the frame before
    (ik.solve_frame), the right hip's rotation was 0.86 off and the right knee 0.80."""
    import opensim_tools
    _, _, ours, theirs = stair_ik
    rms = {c: v for c, v in opensim_tools.angle_rms_deg(ours, theirs).items()
           if c.startswith(("pelvis_r", "hip_", "knee_", "ankle_"))}
    assert len(rms) == 15 and max(rms.values()) < 0.5, rms


def test_opensim_s_arms_are_where_its_optimiser_stops_and_converged_it_finds_ours(stair_ik):
    """Where OpenSim's arms differ from ours (the stair descent's wrists and shoulders' rotations,
    1.1-2.1 deg RMS), the cause is where its optimiser stops. Our own cost, scaled as OpenSim's,
    minimised frame by frame with L-BFGS-B as Simbody's Assembler runs it (its fixed factr 1e7,
    which OpenSim's IK setup cannot reach; opensim_tools.lbfgsb_sweep) lands within 1 deg RMS
    of OpenSim's angles on every coordinate (measured 0.67), and wherever ours is over 1 deg from
    OpenSim's, nearer OpenSim's than ours and within 0.6 of that distance from OpenSim's (measured
    0.46 at most). Run on to convergence (ftol 1e-12), the same
    optimiser finds ours: every coordinate within 0.3 deg (measured 0.20, the left inversion;
    the arms 0.15)."""
    import opensim_tools

    from pipeline import store
    from pipeline.stages import export
    derived, row, ours, theirs = stair_ik
    model, problem = opensim_tools.ik_problem(derived, row)
    accuracy = opensim_tools.ik_accuracy(derived / export.folder(row["subject_id"]), store.safe_name(row["capture_id"]))
    apart = opensim_tools.angle_rms_deg(ours, theirs)
    stopped = opensim_tools.lbfgsb_sweep(model, problem, ours, accuracy)
    to_opensim, to_ours = opensim_tools.angle_rms_deg(theirs, stopped), opensim_tools.angle_rms_deg(ours, stopped)
    far = [c for c, v in apart.items() if v > 1.0]
    assert len(far) >= 3 and max(to_opensim.values()) < 1.0, to_opensim
    assert all(to_opensim[c] < min(to_ours[c], 0.6 * apart[c]) for c in far), {
        c: (apart[c], to_opensim[c], to_ours[c]) for c in far}
    converged = opensim_tools.lbfgsb_sweep(model, problem, ours, accuracy, ftol=1e-12)
    assert max(opensim_tools.angle_rms_deg(ours, converged).values()) < 0.3
    converged_to_opensim = opensim_tools.angle_rms_deg(theirs, converged)
    assert all(converged_to_opensim[c] > to_opensim[c] for c in far)


def test_opensim_inverse_dynamics_reproduces_our_leg_torques_in_stance(exported, id_runs):
    """OpenSim's InverseDynamicsTool with the exported model, our _ik.mot, the _grf.mot with its
    ExternalLoads (each plate's wrench on the foot our dynamics gave it) and the exported setup (our
    6 Hz cutoff on the coordinates) reproduces our hip, knee and ankle torques during each side's
    stance to under 0.02 N m/kg RMS per coordinate on every Plug-in Gait capture and on OpenSim's
    gait2354 walk, away from the first and last 50 ms where OpenSim's coordinate filter starts up
    (opensim_tools.START_UP_S). Measured worst per capture 0.006-0.016 over the labs' layouts, and
    0.018 at gait2354's right hip (0.027 with its first frames, 0.051 while its ExternalForces
    sat on a plate at the lab's origin).
    At least one walk faces -x, its heading past 180 deg in the .mot (unwrapped: wrapped,
    OpenSim's splines made the jump an acceleration of 800 N m/kg)."""
    import opensim_tools

    from pipeline.io import opensim_files
    _, con, caps = exported
    worst, turned = {}, 0
    for folder, name, cid in caps:
        ours, theirs = id_runs[cid]
        heading = opensim_files.read_mot(folder / f"{name}_ik.mot")["pelvis_rz"]
        turned += bool(heading.abs().max() > 180.0)
        stab = con.execute("SELECT * FROM stability WHERE walk_id = ?", [cid]).df()
        mass = con.execute("SELECT s.mass_kg FROM captures c JOIN subjects s USING (subject_id) WHERE c.capture_id = ?",
                           [cid]).fetchone()[0]
        rms = opensim_tools.stance_rms_nm_per_kg(ours, theirs, stab, mass)
        assert len(rms) >= 8, (cid, rms)
        worst[cid] = max(rms.items(), key=lambda kv: kv[1])
    assert len(worst) >= 10 and turned >= 1          # a walk facing -x: its heading passes 180 deg
    over = {cid: w for cid, w in worst.items() if w[1] >= 0.02}
    assert not over, over


def test_opensim_inverse_dynamics_reproduces_our_pelvis_residuals(exported, id_runs):
    """The _id.sto's six pelvis columns, our residual wrench as the pelvis coordinates'
    generalised forces (osim.pelvis_forces), are what OpenSim's InverseDynamicsTool finds on the
    same files: per coordinate, over the frames where ours is known and away from the first and
    last 50 ms (opensim_tools.START_UP_S), RMS under 0.12 N/kg for the forces and 0.05 N m/kg for
    the moments on every capture (measured over the labs' layouts: 0.02-0.109 N/kg and
    0.003-0.043 N m/kg), while the residuals themselves are over 3
    times larger (measured 3.9-22; a wrong axis or sign fails by that much).
    What is left is where each side smooths: ours low-passes the velocities after differencing the
    coordinates, OpenSim low-passes the coordinates before its splines. Measured on the sample's
    walk: OpenSim's filter at 6 Hz (the setup's, ours) 0.067 N/kg, at 12 Hz 0.195, off 4.7 (its
    splines then differentiate the IK's frame-to-frame jitter). The legs' torques in stance
    (< 0.02 N m/kg) carry the legs' inertia only; the residual carries the whole body's."""
    import opensim_tools
    _, con, caps = exported
    over, size = {}, {}
    for _, _, cid in caps:
        ours, theirs = id_runs[cid]
        mass = con.execute("SELECT s.mass_kg FROM captures c JOIN subjects s USING (subject_id) WHERE c.capture_id = ?",
                           [cid]).fetchone()[0]
        rms = opensim_tools.pelvis_rms_per_kg(ours, theirs, mass)
        assert len(rms) == 6, (cid, rms)
        over.update({(cid, c): v for c, v in rms.items() if v >= (0.12 if c.endswith("_force") else 0.05)})
        size[cid] = min(float(np.sqrt(np.nanmean(ours[c].to_numpy() ** 2))) / mass / v
                        for c, v in rms.items() if c in ("pelvis_tz_force", "pelvis_ry_moment"))
    assert len(size) >= 10 and not over, over
    # the comparison has something to compare: vertical force and pitch moment over 3 x the difference
    assert min(size.values()) > 3, size


def test_opensim_inverse_kinematics_reproduces_our_legs_to_half_a_degree_but_in_flat_valleys(exported):
    """OpenSim's InverseKinematicsTool with the exported model, the markers as our IK fitted them
    (_ik_markers.trc) and the exported setup (our weights; our priors as coordinate tasks, over the
    summed marker weight: OpenSim's marker cost is a weighted mean) reproduces every leg
    coordinate (the pelvis' turns, hips, knees, ankles) to under 0.5 deg RMS on every capture but
    two (measured: up to 0.31 on 14 of the 16 lab captures; 0.45 while a frame could end on a
    step of a held Jacobian, ik.solve_frame). On those two (measured: a Plug-in Gait walk's right
    ankle dorsiflexion 0.65, gait2354's left inversion 0.62) the two solutions cost the same to
    within 0.5 % by OpenSim's own measure (measured: ours 0.10 % lower on both): a flat
    valley where both optimisers stop short. With the priors' weights as they were (not divided)
    this fails on the first capture checked: its inversions 1.39 and 1.18 deg off, the costs 8.6 %
    apart. Where the arms carry markers every coordinate agrees to under 5 deg (measured: up to
    4.4, shoulder rotation), and where an arm's coordinate is over 1 deg off ours, OpenSim's
    solution of the frame is not the minimum: ours costs no more by OpenSim's own measure (the
    whole frame's cost) in at least 95 % of those frames (measured: 1409 of 1413 frames over the five walks, ours a median 0.3 % lower).
    The full-body walk's right arm started the sweep turned round (23 deg RMS) until ik.backfill
    solved the walk's first frames again. On gait2354's walk, whose setup weighs no arm marker and
    one head marker, every coordinate agrees within 1.5 deg (measured: 1.11, the neck's rotation;
    the arms stay neutral as OpenSim's): they were 42 deg off while each restart of the sweep
    turned the arms to their unweighted markers and the neck's rotation swung between its
    bounds."""
    import xml.etree.ElementTree as ET

    import opensim_tools
    _, _, caps = exported
    legs = ("pelvis_r", "hip_", "knee_", "ankle_")
    checked, short, arms, lower, g2354_worst = 0, {}, {}, {}, None
    for folder, name, cid in caps:
        ours, theirs = opensim_tools.run_ik(folder, name)
        every = opensim_tools.angle_rms_deg(ours, theirs)
        rms = {c: v for c, v in every.items() if c.startswith(legs)}
        assert len(rms) == 15, (cid, sorted(rms))
        checked += 1
        if "gait2354" in cid:
            g2354_worst = max(every.items(), key=lambda kv: kv[1])
        if (off := {c: round(v, 2) for c, v in rms.items() if v >= 0.5}):
            cost = opensim_tools.ik_costs(folder, name, ours, theirs, range(0, len(ours), 3)).sum(axis=0)
            assert max(off.values()) < 1.0 and abs(cost[0] / cost[1] - 1) < 0.005, (cid, off, cost)
            short[cid] = off
        # the arms where both fit markers on them (gait2354's setup has none: OpenSim leaves them free)
        setup = ET.parse(folder / f"{name}_ik_setup.xml").getroot()
        bodies = {m.get("name"): m.findtext("socket_parent_frame").split("/")[-1]
                  for m in ET.parse(folder / setup.findtext(".//model_file")).iter("Marker")}
        if any(bodies[e.get("name")].startswith(("upper_arm", "forearm", "hand")) for e in setup.iter("IKMarkerTask")
               if e.findtext("apply") == "true"):
            arms[cid] = max(every.values())
            arm = [c for c in ours.columns[1:] if c.startswith(("shoulder_", "elbow_", "wrist_"))]
            off_arm = np.flatnonzero(np.abs(ours[arm].to_numpy() - theirs[arm].to_numpy()).max(axis=1) > 1.0)
            if len(off_arm):
                cost = opensim_tools.ik_costs(folder, name, ours, theirs, off_arm)
                lower[cid] = (int((cost[:, 0] <= cost[:, 1]).sum()), len(off_arm))
    assert checked >= 10 and len(short) <= 2, short
    assert g2354_worst is not None and g2354_worst[1] < 1.5, g2354_worst
    assert len(arms) >= 4 and max(arms.values()) < 5.0, arms
    assert sum(n for _, n in lower.values()) > 500, lower
    assert sum(k for k, _ in lower.values()) >= 0.95 * sum(n for _, n in lower.values()), lower


def test_opensim_body_kinematics_puts_the_centre_of_mass_where_ours_is(exported, tmp_path):
    """OpenSim's AnalyzeTool (BodyKinematics) on our _ik.mot: the whole-body centre of mass at
    every frame within 1e-6 m of Pinocchio's at our configuration (measured 5e-9; the issue asks
    1 mm), on two captures."""
    import opensim_tools

    from pipeline.core import gait_events
    derived, con, caps = exported
    for folder, name, cid in caps[:2]:
        mp = con.execute("SELECT s.model_path FROM captures c JOIN subjects s USING (subject_id) WHERE c.capture_id = ?",
                         [cid]).fetchone()[0]
        model = human.load_urdf(derived / mp)
        angles = con.execute("SELECT * FROM joint_angles WHERE walk_id = ? AND variant = 'as_measured'", [cid]).df()
        pose = con.execute("SELECT * FROM pelvis_pose WHERE walk_id = ? AND variant = 'as_measured'", [cid]).df()
        _, Q = gait_events.configurations_from_tables(model, angles, pose)
        data = model.createData()
        ours = np.array([pin.centerOfMass(model, data, q) for q in Q])
        osim_file = next(folder.glob("*.osim")).name
        _, com = opensim_tools.body_kinematics_com(folder, name, osim_file, tmp_path / name)
        assert len(com) == len(ours) and np.abs(com - ours).max() < 1e-6, (cid, np.abs(com - ours).max())


def test_an_opensim_ik_setup_weighs_the_walk_as_opensim_does(exported):
    """OpenSim's gait2354 folder holds its IK setup (ASIS, sacrum, heels and toe tips at 10,
    acromia 0.5, the head 0.1, no task for the arms): ingest gives the walk those weights, and our
    inverse kinematics fits exactly those markers with them: the exported IK setup (written from
    our problem, not from OpenSim's file) and the kinematics stage's tracked markers show it."""
    import json
    import xml.etree.ElementTree as ET
    _, con, caps = exported
    given, source = con.execute("SELECT ik_marker_weights, ik_weights_source FROM captures WHERE kind = 'dynamic' "
                                "AND capture_id LIKE '%gait2354%'").fetchone()
    given = json.loads(given)
    assert source.endswith("subject01_Setup_IK.xml")
    assert given["R.ASIS"] == 10 and given["R.Acromium"] == 0.5 and given["Top.Head"] == 0.1 and "R.Elbow" not in given
    folder, name, _ = next(c for c in caps if "gait2354" in c[2])
    tasks = {e.get("name"): (e.findtext("apply"), float(e.findtext("weight")))
             for e in ET.parse(folder / f"{name}_ik_setup.xml").iter("IKMarkerTask")}
    assert {k: w for k, (apply, w) in tasks.items() if apply == "true"} == {k: w for k, w in given.items() if w > 0}
    assert tasks["R.Elbow"] == ("false", 0.0)
    # and the kinematics stage fitted exactly those markers
    tracked = con.execute("SELECT marker FROM kinematics_quality WHERE tracked AND marker <> 'all' AND capture_id "
                          "LIKE '%gait2354%' AND capture_id NOT LIKE '%static%'").df().marker
    assert set(tracked) == {k for k, w in given.items() if w > 0}


def test_opensim_s_own_inverse_kinematics_and_dynamics_beside_a_walk_are_its_validation_reference(tmp_path):
    """OpenSim's gait2354 folder, ingested as it ships, then again once OpenSim's own Scale, IK and
    ID tools have written subject01_walk1_ik.mot beside the walk and, where its ID setup says,
    ResultsInverseDynamics/inverse_dynamics.sto: the second ingest reads the walk again (the
    files changed) and keeps OpenSim's results as model outputs; the kinematics and dynamics
    stages set ours beside them in `validation` (reference 'opensim', OpenSim's knee_angle turned
    to our knee flexion). Angles: every curve correlates (measured 0.70-1.00), and the sagittal
    hip and knee, which the markers decide, agree within 5 deg RMS (measured 1.1-4.0: two
    different models on the same markers). Moments, in our stance: each ExternalForce is the foot
    its ExternalLoads names (a stance without it had 5 and 11 known frames), the sagittal ones
    correlate over 0.95 (measured 0.955-0.999) within 0.3 N m/kg RMS (measured 0.04-0.23).
    The fit set beside OpenSim's scaled model (subject01_simbody.osim, which its Scale wrote):
    the thighs within 5 mm (measured 1.4, 2.9), the hip centres 30-45 mm anterior of OpenSim's
    (measured 35.7, 38.9), the knees and ankles within 25 mm on each axis (measured 0.0-19.9).
    The markers, each where its model puts it over OpenSim's IK frames (0.4-1.6 s): the 27 on
    the pelvis and legs fit ours closer (measured 9.0 mm RMS against OpenSim's 11.4); the
    acromia fit neither model (62, 80 mm ours; 62, 78 OpenSim's): they are 78 mm further apart
    in the walk than in the static, which capture_quality says. All 31, ours no worse than
    OpenSim's (bench_kinematics over the same frames: 20.8 mm RMS against 21.5; 23.3 with the
    lumbar joint on de Leva's line, fit version 12)."""
    raw, derived = _opensim_run_on_gait2354(tmp_path)
    v = _measured(raw, derived)
    with catalog.connect(derived) as con:
        applied = con.execute("SELECT applied_to FROM plates WHERE capture_id LIKE '%walk1' ORDER BY plate").df()
    assert applied.applied_to.tolist() == ["right", "left"]            # calcn_r, calcn_l
    a = v.loc["angle"]
    assert len(a) == 12 and (a.n_frames == 73).all()             # 0.4-1.6 s at 60 Hz, both sides
    assert a.loc[("knee_r", "flexion"), "reference_output"] == "knee_angle_r"
    assert (a["corr"] > 0.6).all(), a
    sagittal = a.loc[[(f"{j}_{s}", "flexion") for j in ("hip", "knee") for s in "lr"]]
    assert (sagittal["corr"] > 0.99).all() and (sagittal["rms"] < 5.0).all(), sagittal
    m = v.loc["moment"]
    assert len(m) == 12 and (m.n_frames >= 40).all(), m
    assert m.loc[("knee_l", "flexion"), "reference_output"] == "knee_angle_l_moment"
    sagittal = m.loc[[(f"{j}_{s}", d) for j, d in (("hip", "flexion"), ("knee", "flexion"), ("ankle", "dorsiflexion"))
                      for s in "lr"]]
    assert (sagittal["corr"] > 0.95).all() and (sagittal["rms"] < 0.3).all(), sagittal
    assert len(v.loc["segment_mass"]) == 9 and len(v.loc["joint_centre"]) == 18       # hips, knees, ankles
    # knees and ankles within 25 mm each way (measured 0.0-19.9 mm), laid on by five markers each
    lower = v.loc["joint_centre"].loc[[(f"{j}_{k}", d) for j in ("knee", "ankle") for k in "lr" for d in "xyz"]]
    assert (lower["rms"] < 0.025).all() and lower["reference_output"].str.contains(r"Lat, .*Med, .*Front, .*Rear, .*Upper").all()
    assert all(v.loc[("segment_length", f"thigh_{k}", "length"), "rms"] < 0.005 for k in "lr")
    hip_x = [v.loc[("joint_centre", f"hip_{k}", "x"), "mean_diff"] for k in "lr"]
    assert all(0.03 < x < 0.045 for x in hip_x), hip_x
    assert v.loc[("joint_centre", "hip_r", "x"), "reference_output"].startswith(
        "g2354/subject01_simbody.osim: hip_r, its pelvis laid onto our pelvis by L.ASIS, R.ASIS, V.Sacral")
    # the markers: ours closer on the pelvis and legs; the acromia fit neither (not rigid against the static)
    import opensim_tools
    folder = raw / "g2354"
    theirs = opensim_tools.marker_rms_m(folder / "subject01_simbody.osim", folder / "subject01_walk1_ik.mot",
                                        folder / "subject01_walk1.trc")
    with catalog.connect(derived) as con:
        ours = con.execute("SELECT marker, sqrt(avg(residual_m * residual_m)) AS rms FROM marker_residuals "
                           "WHERE capture_id LIKE '%walk1' AND frame BETWEEN 25 AND 97 GROUP BY marker").df().set_index("marker").rms
        why = con.execute("SELECT reasons FROM capture_quality WHERE capture_id LIKE '%walk1' AND stage = 'kinematics'").fetchone()[0]
    torso = ["Top.Head", "Sternum", "L.Acromium", "R.Acromium"]
    both = sorted(set(theirs) & set(ours.index))
    assert len(both) == 31, both
    group = lambda d, names: float(np.sqrt(np.mean([d[n] ** 2 for n in names])))  # noqa: E731
    legs = [n for n in both if n not in torso]
    assert group(ours, legs) < group(theirs, legs) - 0.001, (group(ours, legs), group(theirs, legs))
    # all 31: ours no worse than OpenSim's (bench_kinematics, 0.4-1.6 s: 20.8 against 21.5 mm; 23.3 with our lumbar
    # joint on de Leva's line from the hips to the neck, which pivots the rigid trunk 46 mm too far forward)
    assert group(ours, both) < group(theirs, both), (group(ours, both), group(theirs, both))
    assert min(ours[n] for n in ("L.Acromium", "R.Acromium")) > 0.05 and min(theirs[n] for n in ("L.Acromium", "R.Acromium")) > 0.05
    assert why.startswith("markers not rigid against the static: L.Acromium, R.Acromium (their distance on the segment "
                          "changed by up to 78 mm"), why


def test_opensim_s_hips_moved_onto_ours_take_away_the_hip_flexion_moment_s_offset(tmp_path):
    """Why ours has 0.2 N m/kg more hip flexion moment in stance than OpenSim's ID of its own model:
    the hip centres (ours Harrington's regression, 36-39 mm anterior of the scaled generic
    pelvis's). With OpenSim's hips put where ours are (laid onto its pelvis by the pelvis markers)
    and its IK and ID run again, the hip flexion moment's RMS falls from over 0.15 N m/kg
    (measured 0.23, 0.23) to under 0.1 (measured 0.074, 0.092) and its mean difference from +0.21
    to under 0.05 (measured -0.006, +0.022); the fit's hip rows read the moved model as ours."""
    raw, derived = _opensim_run_on_gait2354(tmp_path)
    before = _measured(raw, derived).loc["moment"].loc[[(f"hip_{k}", "flexion") for k in "lr"]]
    assert (before["rms"] > 0.15).all() and (before["mean_diff"] > 0.15).all(), before
    model = raw / "g2354" / "subject01_simbody.osim"
    text = model.read_text()
    for k in "lr":
        start = text.index('<PhysicalOffsetFrame name="pelvis_offset">', text.index(f'<CustomJoint name="hip_{k}">'))
        a, b = text.index("<translation>", start) + len("<translation>"), text.index("</translation>", start)
        text = text[:a] + " ".join(repr(float(x)) for x in ours_hips_in_opensim(derived, k)) + text[b:]
    model.write_text(text)
    _opensim_run_on_gait2354(tmp_path, tools=("InverseKinematicsTool", "InverseDynamicsTool"))
    after = _measured(raw, derived)
    assert all(after.loc[("joint_centre", f"hip_{k}", d), "rms"] < 1e-6 for k in "lr" for d in "xyz")
    moved = after.loc["moment"].loc[[(f"hip_{k}", "flexion") for k in "lr"]]
    assert (moved["rms"] < 0.1).all() and (moved["mean_diff"].abs() < 0.05).all(), moved


SETUPS = {"ScaleTool": "Scale", "InverseKinematicsTool": "IK", "InverseDynamicsTool": "InverseDynamics"}


def _opensim_run_on_gait2354(tmp_path, tools=tuple(SETUPS)):
    """OpenSim's gait2354 folder in RAW (ingested once as it ships), then OpenSim's own ``tools``
    run on its setups there. Returns (RAW, DERIVED)."""
    import contextlib
    import shutil

    from conftest import shared_path

    from pipeline.stages import ingest
    raw, derived = tmp_path / "raw", tmp_path / "derived"
    folder = raw / "g2354"
    if not folder.exists():
        shutil.copytree(shared_path("opensim-gait2354"), folder)
        assert ingest.run(raw, derived)["written"] == 2
    with contextlib.chdir(folder):
        for tool in tools:
            getattr(opensim, tool)(f"subject01_Setup_{SETUPS[tool]}.xml").run()
    assert (folder / "subject01_walk1_ik.mot").exists()
    assert (folder / "ResultsInverseDynamics" / "inverse_dynamics.sto").exists()
    assert ingest.run(raw, derived)["written"] == 1           # the walk: OpenSim's results beside it are new
    return raw, derived


def _measured(raw, derived):
    """Fit to dynamics on what ingest read, and capture_quality; the ``validation`` rows against
    OpenSim, indexed by quantity, joint and DOF."""
    from pipeline.stages import dynamics, fit, gait, kinematics
    from pipeline.store import quality
    fit.run(derived, raw=raw)
    kinematics.run(derived)
    gait.run(derived)
    dynamics.run(derived)
    quality.refresh(derived)
    with catalog.connect(derived) as con:
        return con.execute("SELECT quantity, joint, dof, reference_output, rms, mean_diff, corr, n_frames FROM validation "
                           "WHERE reference = 'opensim'").df().set_index(["quantity", "joint", "dof"])


def ours_hips_in_opensim(derived, side: str) -> np.ndarray:
    """Our hip centre on ``side`` in OpenSim's scaled pelvis: the inverse of the laying-on that
    validation's joint_centre rows report (pelvis markers of both models), m."""
    from pipeline.core.ik import kabsch
    with catalog.connect(derived) as con:
        seg = con.execute("SELECT * FROM segments").df().set_index("segment")
        res = con.execute("SELECT * FROM fit_residuals WHERE segment = 'pelvis'").df().set_index("marker")
        model = json.loads(con.execute("SELECT opensim_model FROM captures WHERE opensim_model IS NOT NULL").fetchone()[0])
    common = sorted(m for m, x in model["markers"].items() if x["body"] == "pelvis" and m in res.index)
    r, t = kabsch(np.array([model["markers"][m]["location_m"] for m in common]),
                                    res.loc[common, ["offset_x_m", "offset_y_m", "offset_z_m"]].to_numpy(float))
    return r.T @ (seg.loc[f"thigh_{side}", ["joint_x_m", "joint_y_m", "joint_z_m"]].to_numpy(float) - t)


def _centres_at_zero(path) -> dict:
    """OpenSim's own joint centres with every coordinate at zero: joint -> (its child frame's
    origin in the parent body, in the child body), m."""
    om, state = _load(path)
    coords = om.getCoordinateSet()
    for i in range(coords.getSize()):
        coords.get(i).setValue(state, 0.0, False)
    om.realizePosition(state)
    out = {}
    for j in (om.getJointSet().get(i) for i in range(om.getJointSet().getSize())):
        child = j.getChildFrame()
        at = lambda f: np.array([child.findStationLocationInAnotherFrame(state, opensim.Vec3(0), f).get(k)  # noqa: E731
                                 for k in range(3)])
        out[j.getName()] = (at(j.getParentFrame().findBaseFrame()), at(child.findBaseFrame()))
    return out


def test_an_osim_read_as_numbers_has_opensim_s_own_joint_centres_and_splines(sample_db, tmp_path):
    """pipeline.io.osim_model against OpenSim evaluating the same files: every joint's centre in
    its parent and child bodies with the coordinates at zero, on gait2354's generic model (its
    knee a SimmSpline of the knee angle) and on our exported human (offset frames turned), to
    1e-12 m, and on gait2354 with its knee's femur frame turned and moved (so the spline's
    translation is turned into the femur); SimmSplines through random knots, inside and beyond
    them, to 1e-9, and piecewise-linear functions at zero."""
    from conftest import shared_path

    from pipeline.io import osim_model
    derived, _ = sample_db
    con = catalog.connect(derived)
    sub = con.execute("SELECT subject_id, model_path FROM subjects WHERE status = 'ok' ORDER BY 1 LIMIT 1").df().iloc[0]
    con.close()
    ours = tmp_path / "subject.osim"
    ours.write_text(osim.model_xml(human.load_urdf(derived / sub["model_path"]), sub["subject_id"]))
    generic = shared_path("opensim-gait2354", "gait2354_simbody.osim")
    text = generic.read_text()
    knee = text.index('<PhysicalOffsetFrame name="femur_r_offset">', text.index('<CustomJoint name="knee_r">'))
    end = text.index("</PhysicalOffsetFrame>", knee)
    frame = text[knee:end].replace("<translation>0 0 0</translation>", "<translation>0.01 -0.02 0.03</translation>")
    turned = tmp_path / "turned.osim"
    turned.write_text(text[:knee] + frame.replace("<orientation>0 0 0</orientation>", "<orientation>0.3 -0.2 0.5</orientation>")
                      + text[end:])
    assert turned.read_text() != text
    for path in (generic, ours, turned):
        read = osim_model.read_model(path.read_text(), path.name)["joints"]
        theirs = _centres_at_zero(path)
        assert set(read) == set(theirs)
        for name, (in_parent, in_child) in theirs.items():
            np.testing.assert_allclose(read[name]["in_parent_m"], in_parent, atol=1e-12, err_msg=f"{path.name} {name}")
            np.testing.assert_allclose(read[name]["in_child_m"], in_child, atol=1e-12, err_msg=f"{path.name} {name}")
    rng = np.random.default_rng(3)
    for n in (2, 3, 4, 6, 12):
        x, y = np.sort(rng.uniform(-3, 3, n)), rng.normal(size=n)
        spline = opensim.SimmSpline()
        for a, b in zip(x, y):
            spline.addPoint(float(a), float(b))
        for at in np.r_[rng.uniform(-4, 4, 40), x]:
            assert osim_model.fmm_spline(x, y, at) == pytest.approx(spline.calcValue(opensim.Vector(1, float(at))), abs=1e-9)
        # a piecewise-linear translation at zero, inside or beyond its knots
        line = opensim.PiecewiseLinearFunction()
        for a, b in zip(x, y):
            line.addPoint(float(a), float(b))
        text = (f"<PiecewiseLinearFunction><x>{' '.join(map(repr, x.tolist()))}</x>"
                f"<y>{' '.join(map(repr, y.tolist()))}</y></PiecewiseLinearFunction>")
        from test_scaled_model import _knee
        read = osim_model.read_model(_knee(text), "k.osim")["joints"]["knee_r"]["in_parent_m"][1]
        assert read == pytest.approx(line.calcValue(opensim.Vector(1, 0.0)), abs=1e-12)
