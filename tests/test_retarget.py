"""Stabilized human walks retargeted to H7 (issue 8): the mapping, the checks on every walk of
the sample, the MCAP file, a robot given as URDF + mapping, and the speed limits."""
import tomllib

import numpy as np
import pytest

from pipeline.body import human, robots, sides
from pipeline.core import biped as bp
from pipeline.core import retargeting
from pipeline.stages import retarget

CAPTURE = "pycgm.subject01.Movement_trial"
PLANNED = "pycgm.subject01-4steps-default-dt50ms-paper"


def _walk(derived, walk_id=CAPTURE, variant="stabilized"):
    from pipeline import store
    row = next(r for r in store.walks(derived) if r["walk_id"] == walk_id and r["variant"] == variant)
    return retarget.human_walk(derived, row)


def _child_rotation(model, q, joint):
    import pinocchio as pin
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    return data.oMi[model.getJointId(joint)].rotation.copy()


def test_every_mapped_pair_turns_its_segment_the_same_way(sample_db, h7):
    """Each mapping row moved alone from standing (both bodies facing +x, z up): the human's
    segment and the robot's turn about the same world axis, by the angle x gain."""
    from pipeline.core.biped import rotvec
    derived, _ = sample_db
    hm = human.load_urdf(derived / "models" / "pycgm.subject01.urdf")
    hb = bp.of_human(hm)
    rm = h7.model
    mapping = retargeting.load_mapping()
    for rj, (hj, gain, _) in mapping.joints.items():
        qh, qr = hb.stand.copy(), h7.stand.copy()
        Rh0, Rr0 = _child_rotation(hm, qh, hj), _child_rotation(rm, qr, rj)
        qh[hm.joints[hm.getJointId(hj)].idx_q] += 0.3
        qr[rm.joints[rm.getJointId(rj)].idx_q] += 0.3 * gain
        wh = rotvec(_child_rotation(hm, qh, hj) @ Rh0.T)
        wr = rotvec(_child_rotation(rm, qr, rj) @ Rr0.T)
        cos = wh @ wr / (np.linalg.norm(wh) * np.linalg.norm(wr))
        assert cos > 0.85, (rj, hj, gain, wh, wr)      # a fitted ankle's axes are oblique: 0.90 measured


def test_every_stabilized_walk_of_the_sample_retargets(sample_db):
    from pipeline.store import catalog
    derived, _ = sample_db
    con = catalog.connect(derived)
    walks = con.execute("SELECT walk_id FROM walks WHERE body_kind <> 'robot' AND variant = 'stabilized'").df()
    q = con.execute("SELECT * FROM retarget_quality").df().set_index("walk_id")
    assert len(walks) >= 2 and set(walks.walk_id) == set(q.index)
    assert con.execute("SELECT count(*) FROM stage_failures WHERE stage = 'retarget'").fetchone()[0] == 0
    for wid, r in q.iterrows():
        assert r.foot_slide_mm < 1.0 and r.penetration_mm < 1.0, r
        assert r.limit_violations == 0, r
        assert r.converged and r.final_mean_mm < 1.0 and r.initial_mean_mm > 20 * r.final_mean_mm, r
        assert r.min_margin_mm > 0, r
        # the robot's own walk sits beside the human's in the shared tables
        w = con.execute("SELECT * FROM walks WHERE walk_id = ? AND variant = 'h7'", [wid]).df().iloc[0]
        assert w.body_kind == "robot" and w.final_mean_mm == pytest.approx(r.final_mean_mm)
        n = con.execute("SELECT count(DISTINCT frame), count(DISTINCT joint) FROM robot_trajectories WHERE walk_id = ? "
                        "AND variant = 'h7'", [wid]).fetchone()
        assert n == (r.frames, 30)
    # the walk planned from footsteps is within every speed limit and keeps the human's sagittal
    # curves (measured 0.925 hip, 0.973 knee, 0.974 ankle)
    planned = q.drop(CAPTURE)
    assert (planned.velocity_violations == 0).all() and (planned.max_velocity_ratio <= 1.0).all(), planned
    assert (planned[["corr_hip", "corr_knee", "corr_ankle"]] > 0.9).all().all(), planned
    # the stair descent: H7's feet, longer than the scaled treads, lift their heels over the tread
    # they leave (planting.over_treads), which at the slowing's bound leaves a knee 1.05 x over
    # its speed limit (measured); capture_quality calls that implausible, with its reason. Its
    # curves keep their shape less (measured 0.83 hip, 0.89 knee, 0.92 ankle; 0.85, 0.99, 0.99
    # before the lift, when its H7 walk fell 0.84 s in)
    cap = q.loc[CAPTURE]
    assert cap.time_scale <= retargeting.SLOWING_MAX * np.sqrt(cap.scale) * (1 + 1e-9)
    assert 1.0 < cap.max_velocity_ratio < 1.1, cap
    status, reasons = con.execute("SELECT status, reasons FROM capture_quality WHERE capture_id = ? AND stage = "
                                  "'retarget'", [CAPTURE]).fetchone()
    assert status == "implausible" and "speed limit" in reasons, reasons
    assert cap.corr_hip > 0.8 and cap.corr_knee > 0.85 and cap.corr_ankle > 0.9, cap


def test_retarget_quality_is_what_the_stored_trajectories_and_the_urdf_say(sample_db):
    """retarget_quality's position and speed figures recomputed from the stored
    robot_trajectories and the URDF's own <limit> elements, by central differences of the
    stored angles over the stored times: not from the retarget's code."""
    import xml.etree.ElementTree as ET

    from pipeline.store import catalog
    derived, _ = sample_db
    con = catalog.connect(derived)
    urdf = ET.parse(robots.ROBOTS / "h7.urdf")
    limits = {j.get("name"): [float(j.find("limit").get(k)) for k in ("lower", "upper", "velocity")]
              for j in urdf.iter("joint") if j.get("type") in ("revolute", "prismatic")}
    quality = con.execute("SELECT * FROM retarget_quality").df()
    traj = con.execute("SELECT walk_id, variant, frame, time_s, joint, angle_rad, velocity_rad_s FROM robot_trajectories").df()
    assert len(quality) >= 2
    for r in quality.itertuples():
        t = traj[(traj.walk_id == r.walk_id) & (traj.variant == r.variant)]
        angles = t.pivot(index="frame", columns="joint", values="angle_rad").sort_index()
        time = t.groupby("frame").time_s.first().sort_index().to_numpy()
        assert set(angles.columns) == set(limits) and len(angles) == r.frames
        lo, hi, vmax = (np.array([limits[j][k] for j in angles.columns]) for k in range(3))
        q = angles.to_numpy()
        over = np.maximum(q - hi, lo - q)
        assert int((over > 1e-9).sum()) == r.limit_violations
        speed = np.abs(np.gradient(q, time, axis=0))
        stored = t.pivot(index="frame", columns="joint", values="velocity_rad_s").sort_index()[angles.columns].to_numpy()
        assert np.abs(speed - np.abs(stored)).max() < 1e-6
        ratio = speed / vmax
        assert ratio.max() == pytest.approx(r.max_velocity_ratio, rel=1e-6)
        assert int((ratio > 1.0 + 1e-9).sum()) == r.velocity_violations


def test_the_robots_soles_keep_their_footprints_by_the_urdf(sample_db):
    """retarget_quality.foot_slide_mm against the stored walk moved by Pinocchio over the URDF
    alone (pin.buildModelFromUrdf with a free flyer): the base from pelvis_pose (variant h7), the
    joints from robot_trajectories, the URDF's toe frames. During each stance of stability (h7)
    the toe point stays where the stance put it, within the reported slide (which also counts the
    heel while the foot is flat), and that slide is under the 5 mm of schema/quality.toml."""
    import pinocchio as pin

    from pipeline.store import catalog
    derived, _ = sample_db
    model = pin.buildModelFromUrdf(str(robots.ROBOTS / "h7.urdf"), pin.JointModelFreeFlyer())
    data = model.createData()
    con = catalog.connect(derived)
    quality = con.execute("SELECT walk_id, variant, foot_slide_mm FROM retarget_quality").df()
    assert len(quality) >= 2
    for r in quality.itertuples():
        args = [r.walk_id, r.variant]
        traj = con.execute("SELECT frame, joint, angle_rad FROM robot_trajectories WHERE walk_id = ? AND variant = ?",
                           args).df().pivot(index="frame", columns="joint", values="angle_rad").sort_index()
        base = con.execute("SELECT frame, x_m, y_m, z_m, qx, qy, qz, qw FROM pelvis_pose WHERE walk_id = ? AND "
                           "variant = ? ORDER BY frame", args).df().set_index("frame")
        down = con.execute("SELECT frame, left_down, right_down FROM stability WHERE walk_id = ? AND variant = ? "
                           "ORDER BY frame", args).df().set_index("frame")
        assert list(traj.index) == list(base.index) == list(down.index)
        Q = np.zeros((len(traj), model.nq))
        Q[:, :7] = base.to_numpy()
        for name in traj.columns:
            Q[:, model.joints[model.getJointId(name)].idx_q] = traj[name].to_numpy()
        toes = {s: model.getFrameId(f"foot_{s}_toe") for s in sides.LETTERS}
        toe = {s: np.empty((len(Q), 3)) for s in sides.LETTERS}
        for k, q in enumerate(Q):
            pin.framesForwardKinematics(model, data, q)
            for s, fid in toes.items():
                toe[s][k] = data.oMf[fid].translation
        slide = 0.0
        for s, side in zip(sides.LETTERS, sides.NAMES):
            for a, b in bp.stances(down[f"{side}_down"].to_numpy(bool)):
                slide = max(slide, float(np.linalg.norm(toe[s][a:b] - toe[s][a], axis=1).max()))
        assert 1e3 * slide <= r.foot_slide_mm + 1e-6 and r.foot_slide_mm < 5.0, (r.walk_id, 1e3 * slide, r.foot_slide_mm)
    con.close()


def test_the_mcap_messages_are_mcap_ros2_supports_own_encoding(sample_db):
    """Our CDR (pipeline/store/cdr.py, every frame laid out at once) against the reference
    encoder: each message of every MCAP of the sample, decoded by mcap-ros2-support and encoded
    again by its own Writer, gives our bytes back, message for message."""
    import io

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer
    derived, _ = sample_db
    files = sorted((derived / "h7").glob("*.mcap"))
    assert len(files) >= 2
    for path in files:
        buf = io.BytesIO()
        w, schemas, ours, topics = Writer(buf), {}, [], set()
        with open(path, "rb") as f:
            for schema, channel, m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_msgdef(schema.name, schema.data.decode())
                w.write_message(channel.topic, schemas[schema.id], msg, m.log_time, m.publish_time, m.sequence)
                ours.append(m.data)
                topics.add(channel.topic)
        w.finish()
        theirs = [m.data for _, _, m in make_reader(io.BytesIO(buf.getvalue())).iter_messages()]
        assert topics == {"/robot_description", "/footsteps", "/joint_states", "/tf", "/zmp/target", "/zmp/model", "/com"}
        assert len(ours) == len(theirs) > 100 and ours == theirs, path.name


def test_the_mcap_file_round_trips(sample_db):
    import xml.etree.ElementTree as ET

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from pipeline.store import catalog
    derived, _ = sample_db
    path = derived / "h7" / f"{CAPTURE}.mcap"
    urdf = (robots.ROBOTS / "h7.urdf").read_text()
    joints = [j.get("name") for j in ET.fromstring(urdf).iter("joint") if j.get("type") == "revolute"]
    states, tf, last = [], 0, -1
    with open(path, "rb") as f:
        for _, channel, message, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic == "/joint_states":
                assert message.log_time > last
                last = message.log_time
                states.append(msg)
            tf += channel.topic == "/tf"
    con = catalog.connect(derived)
    traj = con.execute("SELECT frame, joint, angle_rad FROM robot_trajectories WHERE walk_id = ? AND variant = 'h7' "
                       "ORDER BY frame",
                       [CAPTURE]).df()
    frames = traj.frame.nunique()
    assert len(states) == frames == tf
    assert sorted(states[0].name) == sorted(joints)
    first = traj[traj.frame == traj.frame.min()].set_index("joint").angle_rad
    assert dict(zip(states[0].name, states[0].position)) == pytest.approx(first.to_dict())
    with open(path, "rb") as f:
        reader = make_reader(f)
        att = {a.name: a.data.decode() for a in reader.iter_attachments()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert att["h7.urdf"] == urdf
    assert meta["gaitware"]["source_capture"] == CAPTURE and meta["gaitware"]["robot"] == "h7"


def test_the_mcap_tf_is_the_base_pose_and_the_urdf_at_the_robots_times(sample_db):
    """/tf of the MCAP, message by message: stamped at the robot walk's times (robot_trajectories'
    time_s), world -> the root link at pelvis_pose (variant h7), and each moving joint's parent ->
    child link at its URDF origin."""
    import xml.etree.ElementTree as ET

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from pipeline.store import catalog
    derived, _ = sample_db
    con = catalog.connect(derived)
    times = con.execute("SELECT DISTINCT frame, time_s FROM robot_trajectories WHERE walk_id = ? AND variant = 'h7' "
                        "ORDER BY frame", [CAPTURE]).df()
    base = con.execute("SELECT frame, x_m, y_m, z_m, qx, qy, qz, qw FROM pelvis_pose WHERE walk_id = ? AND variant = 'h7' "
                       "ORDER BY frame", [CAPTURE]).df()
    joints = [j for j in ET.parse(robots.ROBOTS / "h7.urdf").iter("joint") if j.find("origin") is not None]
    origin = {j.find("child").get("link"): [float(x) for x in j.find("origin").get("xyz").split()] for j in joints}
    moving = {j.find("child").get("link") for j in joints if j.get("type") != "fixed"}
    stamps, roots, links = [], [], set()
    with open(derived / "h7" / f"{CAPTURE}.mcap", "rb") as f:
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/tf"]):
            stamp = {t.header.stamp.sec + 1e-9 * t.header.stamp.nanosec for t in msg.transforms}
            assert len(stamp) == 1                     # one instant per message
            stamps.append(stamp.pop())
            for t in msg.transforms:
                xyz = [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z]
                if t.header.frame_id == "world":
                    roots.append(xyz + [t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
                                        t.transform.rotation.w])
                else:
                    links.add(t.child_frame_id)
                    assert xyz == pytest.approx(origin[t.child_frame_id], abs=1e-9), t.child_frame_id
    assert len(stamps) == len(times) == len(base) == len(roots)
    assert np.allclose(np.array(stamps) - stamps[0], times.time_s - times.time_s.iloc[0], atol=1e-6)
    assert np.allclose(np.array(roots), base[["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]].to_numpy(), atol=1e-9)
    assert links == moving                             # every joint that moves; fixed frames are the URDF's


def test_a_robot_given_as_urdf_and_mapping_retargets_the_same(sample_db, h7, tmp_path):
    derived, _ = sample_db
    params = robots.load_params("h7")
    text = (robots.ROBOTS / "h7_mapping.toml").read_text()
    biped_lines = "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in params["biped"].items())
    mapping = tmp_path / "mapping.toml"
    mapping.write_text(text.replace('robot = "h7"', 'robot = "h7copy"') + "\n[model]\nname = \"h7copy\"\n"
                       f"foot_half_width_m = {params['robot']['foot_half_width_m']}\n\n[biped]\n{biped_lines}\n")
    assert tomllib.loads(mapping.read_text())["biped"]["legs"] == params["biped"]["legs"]
    opts = retarget.RetargetOptions(robot=str(robots.ROBOTS / "h7.urdf"), mapping=str(mapping))
    model, p, _, _ = retarget.robot(opts)
    other = bp.of_robot(model, p)
    hm, _, t, Qh, down, target = _walk(derived)
    hb = bp.of_human(hm)
    a = retargeting.retarget(hb, h7, retargeting.load_mapping(), t, Qh, down, target)
    b = retargeting.retarget(hb, other, retargeting.load_mapping(mapping), t, Qh, down, target)
    assert np.abs(a.Q - b.Q).max() < 1e-9 and a.quality["final_mean_mm"] == pytest.approx(b.quality["final_mean_mm"])
    with pytest.raises(ValueError, match="needs --mapping"):
        retarget.robot(retarget.RetargetOptions(robot=str(robots.ROBOTS / "h7.urdf")))


def test_a_walk_too_fast_for_the_motors_is_slowed_at_most_slowing_max(sample_db, h7):
    """The planned walk (at 0.52 x its fastest joint's speed limit, measured) played 3 x faster
    is slowed where it is too fast until every joint is within its speed limit; played 6 x
    faster, it is slowed SLOWING_MAX beyond sqrt(k) and no more (issue 28), and what is still
    too fast is reported (the stage's quality then calls it implausible)."""
    derived, _ = sample_db
    hm, _, t, Qh, down, target = _walk(derived, PLANNED)
    hb, mapping = bp.of_human(hm), retargeting.load_mapping()
    q = retargeting.retarget(hb, h7, mapping, t[0] + (t - t[0]) / 3.0, Qh, down, target).quality
    # slowed 1.72 x at its swings, 1.32 x overall (measured); its still double supports are not
    assert q["slowed_max"] > 1.5 and q["time_scale"] > np.sqrt(q["scale"]) * 1.2, q
    assert q["max_velocity_ratio"] <= 1.0 and q["velocity_violations"] == 0, q
    assert q["foot_slide_mm"] < 1.0 and q["converged"], q
    q = retargeting.retarget(hb, h7, mapping, t[0] + (t - t[0]) / 6.0, Qh, down, target).quality
    assert q["time_scale"] <= retargeting.SLOWING_MAX * np.sqrt(q["scale"]) * (1 + 1e-9)
    assert q["time_scale"] > 0.99 * retargeting.SLOWING_MAX * np.sqrt(q["scale"])
    assert q["max_velocity_ratio"] > 1.2 and q["velocity_violations"] > 0


def test_a_walk_too_fast_in_its_second_half_is_slowed_there_only(sample_db, h7):
    """The planned walk with its second half played 3.3 x faster: the robot slows where its
    legs are too fast; its first half keeps (nearly) the dynamic similarity's pace, sqrt(k)."""
    derived, _ = sample_db
    hm, _, t, Qh, down, target = _walk(derived, PLANNED)
    mid = t[len(t) // 2]
    warped = np.where(t < mid, t, mid + (t - mid) / 3.3)
    r = retargeting.retarget(bp.of_human(hm), h7, retargeting.load_mapping(), warped, Qh, down, target)
    q = r.quality
    assert q["max_velocity_ratio"] <= 1.0 and q["final_mean_mm"] < 1.0 and q["foot_slide_mm"] < 1.0, q
    # how much each part is slowed beyond sqrt(k): robot seconds per human second, over sqrt(k)
    # (r.frames: where each robot sample falls on the human walk)
    human_s = np.interp(r.frames, np.arange(len(t)), warped)
    slowing = np.gradient(r.t) / np.gradient(human_s) / np.sqrt(q["scale"])
    # measured: 1.001 over the first half, 1.34 over the second (1.83 at its swings)
    first, last = slowing[r.frames < len(t) / 2].mean(), slowing[r.frames >= len(t) / 2].mean()
    assert first < 1.1 and last > 1.25 * first and q["slowed_max"] > 1.5, (first, last)
    assert q["slowed_max"] >= last and q["time_scale"] < last * np.sqrt(q["scale"])


def test_an_arm_too_fast_for_its_motor_is_clamped_not_a_reason_to_slow(sample_db, h7):
    """A 6 Hz, 0.4 rad flutter of the human's shoulders: H7's arms follow it only as fast as
    their motors go (counted in clamps), and the walk's pace is the legs' alone."""
    derived, _ = sample_db
    hm, _, t, Qh, down, target = _walk(derived)
    hb, mapping = bp.of_human(hm), retargeting.load_mapping()
    calm = retargeting.retarget(hb, h7, mapping, t, Qh, down, target).quality
    Qf = Qh.copy()
    for s in ("l", "r"):
        Qf[:, hm.joints[hm.getJointId(f"shoulder_{s}_flexion")].idx_q] += 0.4 * np.sin(2 * np.pi * 6.0 * t)
    r = retargeting.retarget(hb, h7, mapping, t, Qf, down, target)
    q = r.quality
    # not slower (the arms' masses move the stabilized legs a little: 1.145 against 1.172 measured)
    assert q["time_scale"] < 1.02 * calm["time_scale"] and q["clamps"] > calm["clamps"] + 50
    rm = h7.model
    arm = [rm.joints[rm.getJointId(f"shoulder_{s}_pitch")].idx_v for s in ("l", "r")]
    speed = np.abs(np.gradient(r.Q[:, [i + 1 for i in arm]], r.t, axis=0))
    assert speed.max() <= rm.velocityLimit[arm].min() + 1e-9


def test_a_mapping_with_a_joint_the_models_lack_is_a_clear_error(sample_db, h7, tmp_path):
    derived, _ = sample_db
    bad = tmp_path / "bad.toml"
    bad.write_text((robots.ROBOTS / "h7_mapping.toml").read_text().replace('"neck_yaw"', '"neck_twist"'))
    hm, _, t, Qh, down, target = _walk(derived)
    with pytest.raises(ValueError, match="neck_twist"):
        retargeting.retarget(bp.of_human(hm), h7, retargeting.load_mapping(bad), t, Qh, down, target)
    with pytest.raises(ValueError, match="never down"):
        retargeting.retarget(bp.of_human(hm), h7, retargeting.load_mapping(), t, Qh,
                          {"l": down["l"], "r": np.zeros_like(down["r"])}, target)


def test_a_robot_whose_hips_cannot_extend_comes_down_to_keep_its_feet(sample_db, monkeypatch):
    """H7 with its hip pitch's extension limit at 15 deg of flexion (as if the trailing leg could
    not reach back; captured walks meet H7's own 30 deg limit at toe-off) retargets the planned
    walk with its feet on their footprints: the base comes down where a leg is held at the limit
    (measured 90 mm), its ankles within REACH_TOL_M of their frames. Without the lowering the
    feet are left 91 mm behind and slide 69 mm (measured)."""
    derived, _ = sample_db
    model, params = robots.load("h7")
    for s in sides.LETTERS:
        model.upperPositionLimit[model.joints[model.getJointId(f"hip_{s}_pitch")].idx_q] = np.radians(-15.0)
    stiff = bp.of_robot(model, params)
    hm, _, t, Qh, down, target = _walk(derived, PLANNED)
    hb, mapping = bp.of_human(hm), retargeting.load_mapping()

    def run():
        r = retargeting.retarget(hb, stiff, mapping, t, Qh, down, target)
        frames = {s: bp.step_frames(r.feet.rows[s]) for s in sides.LETTERS}
        return r, retargeting.out_of_reach(stiff, r.Q, frames)
    r, gap = run()
    assert gap.max() <= retargeting.REACH_TOL_M and r.quality["foot_slide_mm"] < 1.0 and r.quality["converged"], r.quality
    monkeypatch.setattr(retargeting, "REACH_PASSES", 0)
    r0, gap0 = run()
    assert gap0.max() > 0.05 and r0.quality["foot_slide_mm"] > 20.0, r0.quality
    assert r.Q[:, 2].min() < r0.Q[:, 2].min() - 0.05
