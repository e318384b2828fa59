"""A robot walk as an MCAP file (ROS 2 profile, CDR-encoded messages; mcap-ros2-support), for
Foxglove or any ROS 2 tool:

- ``/joint_states`` sensor_msgs/msg/JointState, one per frame (position rad, velocity rad/s);
- ``/tf`` tf2_msgs/msg/TFMessage, one per frame: world -> the root link (the floating base) and
  every joint's parent link -> child link, so that the URDF's links can be drawn;
- ``/zmp/target``, ``/zmp/model`` and ``/com`` geometry_msgs/msg/PointStamped per frame (world);
- ``/footsteps`` geometry_msgs/msg/PoseArray and ``/robot_description`` std_msgs/msg/String
  (the URDF) once, at the first frame;
- the URDF again as an attachment, and a ``gaitware`` metadata record (the source walk, its
  variant and capture, the robot, the pipeline's and the stage's versions).
"""
from __future__ import annotations

import io
import xml.etree.ElementTree as ET

import numpy as np

from pipeline.store.cdr import Layout

HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""
POINT = """================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z"""
QUATERNION = """================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w"""
SCHEMAS = {
    "sensor_msgs/msg/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
                                  "float64[] effort\n" + HEADER,
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n"
                              "================================================================================\n"
                              "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
                              "Transform transform\n"
                              "================================================================================\n"
                              "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
                              "================================================================================\n"
                              "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n" + QUATERNION + "\n" + HEADER,
    "geometry_msgs/msg/PointStamped": "std_msgs/Header header\nPoint point\n" + POINT + "\n" + HEADER,
    "geometry_msgs/msg/PoseArray": "std_msgs/Header header\nPose[] poses\n"
                                   "================================================================================\n"
                                   "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
                                   + POINT + "\n" + QUATERNION + "\n" + HEADER,
    "std_msgs/msg/String": "string data",
}
WORLD = "world"


def link_transforms(model, urdf: str, Q: np.ndarray) -> tuple[list, np.ndarray, np.ndarray]:
    """([(parent link, child link)], translations (n, k, 3), quaternions x y z w (n, k, 4)) of
    every revolute joint of the URDF at configurations Q (n, nq)."""
    from scipy.spatial.transform import Rotation
    links = []
    trans, quats = [], []
    for el in ET.fromstring(urdf).iter("joint"):
        if el.get("type") == "fixed":
            continue
        j = model.getJointId(el.get("name"))
        M = model.jointPlacements[j]
        axis = np.array([float(a) for a in el.find("axis").get("xyz").split()])
        q = Q[:, model.joints[j].idx_q]
        R = Rotation.from_matrix(M.rotation) * Rotation.from_rotvec(axis[None] * q[:, None])
        links.append((el.find("parent").get("link"), el.find("child").get("link")))
        trans.append(np.broadcast_to(M.translation, (len(Q), 3)))
        quats.append(R.as_quat())
    return links, np.stack(trans, 1), np.stack(quats, 1)


def _header(lay: Layout, ns: np.ndarray, frame_id: str) -> Layout:
    return lay.stamp(ns).string(frame_id)


def mcap_bytes(rb, row: dict, variant: str, frames: np.ndarray, r, urdf: str, uid: str, retarget_version: str) -> bytes:
    """The MCAP file of a retargeted walk r (pipeline/retarget.Retargeted) of the walks row ``row``
    (its metadata name the unit ``uid`` and the retarget's version). Messages are CDR, laid out
    once per topic and filled for every frame (pipeline/store/cdr.py); the tests decode them with
    mcap-ros2-support and require its own encoding of each, byte for byte."""
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

    from pipeline import __version__
    from pipeline.core import biped as bp
    model = rb.model
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=1024 * 1024, compression=CompressionType.ZSTD, enable_crcs=True)
    w.start(profile="ros2", library=f"{LIBRARY_IDENTIFIER} gaitware/{__version__}")
    schema = {name: w.register_schema(name, SchemaEncoding.ROS2, text.encode()) for name, text in SCHEMAS.items()}
    channel = {}

    def write(topic: str, datatype: str, msg: bytes, t: int, sequence: int = 0) -> None:
        if topic not in channel:
            channel[topic] = w.register_channel(topic, MessageEncoding.CDR, schema[datatype])
        w.add_message(channel[topic], log_time=int(t), data=msg, publish_time=int(t), sequence=sequence)

    ns = np.round(r.t * 1e9).astype(np.int64)
    n = len(ns)
    root = model.frames[model.getFrameId(next(el.find("parent").get("link") for el in ET.fromstring(urdf).iter("joint")))].name
    names = [model.names[j] for j in range(2, model.njoints)]
    iq = [model.joints[j].idx_q for j in range(2, model.njoints)]
    V = np.gradient(r.Q[:, iq], r.t, axis=0)
    links, trans, quats = link_transforms(model, urdf, r.Q)
    tree = bp.tree(model)
    _, com = bp.tree_coms(tree, r.Q)
    com = (tree.mass[None, :, None] * com).sum(1) / tree.mass.sum()
    write("/robot_description", "std_msgs/msg/String", Layout(1).string(urdf).messages()[0], ns[0])
    feet = np.asarray([(x, y, z, 0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)) for _, x, y, z, yaw in r.feet.footprints],
                      dtype=float).reshape(-1, 7)
    lay = _header(Layout(1), ns[:1], WORLD).uint32(len(feet))
    for pose in feet:
        lay.column(pose[None], "<f8")
    write("/footsteps", "geometry_msgs/msg/PoseArray", lay.messages()[0], ns[0])
    lay = _header(Layout(n), ns, "").uint32(len(names))
    for name in names:
        lay.string(name)
    lay.uint32(len(iq)).column(r.Q[:, iq], "<f8").uint32(len(iq)).column(V, "<f8").uint32(0)
    joint_states = lay.messages()
    lay = Layout(n).uint32(1 + len(links))
    _header(lay, ns, WORLD).string(root).column(np.hstack([r.Q[:, :3], r.Q[:, 3:7]]), "<f8")
    for k, (parent, child) in enumerate(links):
        _header(lay, ns, parent).string(child).column(np.hstack([trans[:, k], quats[:, k]]), "<f8")
    tf = lay.messages()
    points = {topic: _header(Layout(n), ns, WORLD).column(xyz, "<f8").messages() for topic, xyz in (
        ("/zmp/target", np.column_stack([r.target, r.floor])), ("/zmp/model", np.column_stack([r.res.zmp, r.floor])),
        ("/com", com))}
    # frame by frame, topic by topic: the order a player reads them in
    for i in range(n):
        write("/joint_states", "sensor_msgs/msg/JointState", joint_states[i], ns[i], i)
        write("/tf", "tf2_msgs/msg/TFMessage", tf[i], ns[i], i)
        for topic, msgs in points.items():
            write(topic, "geometry_msgs/msg/PointStamped", msgs[i], ns[i], i)
    w.add_attachment(0, int(ns[0]), f"{model.name}.urdf", "application/xml", urdf.encode())
    w.add_metadata("gaitware", {
        "walk_id": str(row["walk_id"]), "source_variant": str(row["variant"]), "variant": variant,
        "source_capture": str(row["walk_id"]) if row["body_kind"] == "capture" else "",
        "body": str(row.get("body", "")), "robot": model.name, "gaitware_version": __version__,
        "retarget_version": retarget_version, "unit": uid,
        "joint_states": "ROS 2 sensor_msgs/msg/JointState, CDR"})
    w.finish()
    return buf.getvalue()
