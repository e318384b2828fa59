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


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _xyz(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q) -> dict:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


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


def mcap_bytes(rb, row: dict, variant: str, frames: np.ndarray, r, urdf: str, uid: str, retarget_version: str) -> bytes:
    """The MCAP file of a retargeted walk r (pipeline/retarget.Retargeted) of the walks row ``row``
    (its metadata name the unit ``uid`` and the retarget's version)."""
    from mcap_ros2.writer import Writer

    from pipeline import __version__
    from pipeline.core import biped as bp
    model = rb.model
    buf = io.BytesIO()
    w = Writer(buf)
    schema = {name: w.register_msgdef(name, text) for name, text in SCHEMAS.items()}
    ns = np.round(r.t * 1e9).astype(np.int64)
    root = model.frames[model.getFrameId(next(el.find("parent").get("link") for el in ET.fromstring(urdf).iter("joint")))].name
    names = [model.names[j] for j in range(2, model.njoints)]
    iq = [model.joints[j].idx_q for j in range(2, model.njoints)]
    V = np.gradient(r.Q[:, iq], r.t, axis=0)
    links, trans, quats = link_transforms(model, urdf, r.Q)
    tree = bp.tree(model)
    _, com = bp.tree_coms(tree, r.Q)
    com = (tree.mass[None, :, None] * com).sum(1) / tree.mass.sum()
    first = _stamp(int(ns[0]))
    w.write_message("/robot_description", schema["std_msgs/msg/String"], {"data": urdf}, int(ns[0]))
    poses = [{"position": _xyz((x, y, z)), "orientation": _quat((0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)))}
             for _, x, y, z, yaw in r.feet.footprints]
    w.write_message("/footsteps", schema["geometry_msgs/msg/PoseArray"],
                    {"header": {"stamp": first, "frame_id": WORLD}, "poses": poses}, int(ns[0]))
    for i, t in enumerate(ns):
        t = int(t)
        stamp = _stamp(t)
        w.write_message("/joint_states", schema["sensor_msgs/msg/JointState"], {
            "header": {"stamp": stamp, "frame_id": ""}, "name": names, "position": r.Q[i, iq].tolist(),
            "velocity": V[i].tolist(), "effort": []}, t, sequence=i)
        tf = [{"header": {"stamp": stamp, "frame_id": WORLD}, "child_frame_id": root,
               "transform": {"translation": _xyz(r.Q[i, :3]), "rotation": _quat(r.Q[i, 3:7])}}]
        tf += [{"header": {"stamp": stamp, "frame_id": p}, "child_frame_id": c,
                "transform": {"translation": _xyz(trans[i, k]), "rotation": _quat(quats[i, k])}}
               for k, (p, c) in enumerate(links)]
        w.write_message("/tf", schema["tf2_msgs/msg/TFMessage"], {"transforms": tf}, t, sequence=i)
        for topic, (x, y), z in (("/zmp/target", r.target[i], r.floor[i]), ("/zmp/model", r.res.zmp[i], r.floor[i]),
                                 ("/com", com[i, :2], com[i, 2])):
            w.write_message(topic, schema["geometry_msgs/msg/PointStamped"],
                            {"header": {"stamp": stamp, "frame_id": WORLD}, "point": _xyz((x, y, z))}, t, sequence=i)
    w.add_attachment(0, int(ns[0]), f"{model.name}.urdf", "application/xml", urdf.encode())
    w.add_metadata("gaitware", {
        "walk_id": str(row["walk_id"]), "source_variant": str(row["variant"]), "variant": variant,
        "source_capture": str(row["walk_id"]) if row["body_kind"] == "capture" else "",
        "body": str(row.get("body", "")), "robot": model.name, "gaitware_version": __version__,
        "retarget_version": retarget_version, "unit": uid,
        "joint_states": "ROS 2 sensor_msgs/msg/JointState, CDR (mcap-ros2-support)"})
    w.finish()
    return buf.getvalue()
