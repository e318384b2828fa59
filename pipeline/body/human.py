"""The digital human: its definition (``schema/digital_human.toml``), a subject's body, the
Pinocchio model and the URDF.

Kagami & Kuffner, *Digital Human Modeling on Bipedal Locomotion Function*: a rigid multi-link
human, legs 6 DOF (hip 3, knee 1, ankle 2), arms 6 DOF (shoulder 3, elbow 1, wrist 2), head
2 DOF, on a floating pelvis; here with a 3-DOF lumbar joint, locked in the ``paper`` variant.
A multi-DOF joint is a chain of revolute joints at one point (``hip_r_flexion``,
``hip_r_adduction``, ``hip_r_internal_rotation``), applied in the order the definition lists.
"""
from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.body import sides
from pipeline.io import resources, timing

DEFINITION = resources.schema_path("digital_human.toml")
STANDARD_GRAVITY = 9.80665    # m/s^2 (CGPM 1901); Pinocchio's default is 9.81
# the pelvis of a subject standing in the anatomical position, facing lab +x in a z-up lab:
# ISB x (anterior) -> +x, y (superior) -> +z, z (right) -> -y
R_STAND = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
MIRROR = np.array([-1.0, -1.0, 1.0])   # a rotation axis reflected through the sagittal plane
NO_EFFORT_LIMIT_NM = 1000.0   # URDF needs an effort limit; the digital human's joints have none (this marks it)


@dataclass(frozen=True)
class Dof:
    name: str          # joint_dof, e.g. hip_r_flexion
    joint: str         # hip_r
    dof: str           # flexion
    axis: np.ndarray   # unit vector in the parent segment's frame
    lower_rad: float
    upper_rad: float
    meaning: str


@dataclass(frozen=True)
class Joint:
    name: str
    parent: str
    child: str
    dofs: tuple


@dataclass(frozen=True)
class Definition:
    segments: dict        # segment name -> its toml entry (+ "base", "side")
    joints: dict          # joint name -> Joint, parents before children
    locked_in_paper: tuple


@functools.lru_cache(maxsize=4)
@timing.timed("schema")
def load_definition(path: Path = DEFINITION) -> Definition:
    d = resources.read_toml(path)
    segs, joints = {}, {}
    for base, s in d["segments"].items():
        for suffix in (("_l", "_r") if s.get("sided") else ("",)):
            segs[base + suffix] = dict(s, base=base, side=sides.NAME.get(suffix[1:]))
    for base, j in d["joints"].items():
        for suffix in (("_l", "_r") if j.get("sided") else ("",)):
            name = base + suffix
            mirror = MIRROR if suffix == "_l" else np.ones(3)
            dofs = tuple(Dof(f"{name}_{dn}", name, dn, np.asarray(ax, float) * mirror, np.radians(lo),
                             np.radians(hi), meaning) for dn, ax, lo, hi, meaning in j["dofs"])
            parent = j["parent"] + (suffix if d["segments"][j["parent"]].get("sided") else "")
            joints[name] = Joint(name, parent, j["child"] + suffix, dofs)
    return Definition(segs, _depth_first(joints, d["model"]["root"]), tuple(d["model"]["paper_locked"]))


def _depth_first(joints: dict, root: str) -> dict:
    # Pinocchio's URDF reader numbers joints depth-first, siblings in name order; building in
    # the same order makes a model and its URDF index-for-index identical.
    out = {}
    def visit(seg):
        for j in sorted((j for j in joints.values() if j.parent == seg), key=lambda j: j.dofs[0].name):
            out[j.name] = j
            visit(j.child)
    visit(root)
    return out


@dataclass
class Segment:
    name: str
    length_m: float
    mass_kg: float
    com_m: np.ndarray          # in the segment frame
    inertia_kgm2: np.ndarray   # principal moments about the CoM, segment axes (xx, yy, zz)
    length_source: str         # markers | stature


@dataclass
class Body:
    """One subject's digital human: everything the model needs, in SI units."""
    subject_id: str
    sex: str
    mass_kg: float
    height_m: float
    segments: dict                 # name -> Segment
    placements: dict               # joint name -> (3,) joint centre in the parent segment frame
    markers: dict = field(default_factory=dict)   # label -> (segment, (3,) offset in its frame)
    sole: dict = field(default_factory=dict)      # foot segment -> {"heel": (3,), "toe": (3,)}
    # segment -> E (3, 3): its anatomical frame in its joint frame (anatomical = joint . E).
    # Identity unless the joint into it has fewer than 3 DOF and the static needs more (tibial
    # torsion, forearm pronation, the foot's toe-out): the offsets Plug-in Gait calls static.
    # Everything above (offsets, placements, inertia) is in the anatomical frame.
    frame_rotations: dict = field(default_factory=dict)

    def in_joint_frame(self, segment: str, v) -> np.ndarray:
        return self.frame_rotations.get(segment, np.eye(3)) @ np.asarray(v, float)

    def inertia_in_joint_frame(self, segment: str) -> tuple[np.ndarray, np.ndarray]:
        """(com, 3x3 inertia about the com) in the segment's joint frame."""
        s, E = self.segments[segment], self.frame_rotations.get(segment, np.eye(3))
        return E @ s.com_m, E @ np.diag(s.inertia_kgm2) @ E.T


def segment_inertias(body_mass_kg: float, lengths: dict, sex: str, definition: Definition,
                     table: dict, foot_line: dict | None = None) -> dict:
    """name -> (mass, com, inertia) by de Leva (1996), mass fractions normalised to sum to 1
    so that the model weighs what the subject weighs (the table's sums differ from 100 % by at
    most 0.01 %)."""
    from pipeline.body.anthropometry import segment_inertia
    rows = {n: table[(s["de_leva"], sex)] for n, s in definition.segments.items()}
    total = sum(r.mass_fraction for r in rows.values())
    out = {}
    for name, s in definition.segments.items():
        m, com, inertia = segment_inertia(body_mass_kg / total, lengths[name], rows[name],
                                          s["de_leva_from_proximal"], s.get("long_axis", "y"))
        if s.get("long_axis") == "x" and foot_line and name in foot_line:
            heel, toe = foot_line[name]
            com = heel + (toe - heel) * (com[0] / lengths[name])
        out[name] = (m, com, inertia)
    return out


def _joint_model(pin, axis: np.ndarray):
    # Pinocchio's URDF reader makes RX/RY/RZ of the positive unit axes, RevoluteUnaligned of any
    # other; building the same types keeps a model and its URDF identical.
    for k, jm in enumerate((pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)):
        if np.allclose(axis, np.eye(3)[k]):
            return jm()
    return pin.JointModelRevoluteUnaligned(*axis)


@timing.timed("model")
def build_model(body: Body, variant: str = "full", definition: Definition | None = None):
    """The Pinocchio model of a body: a free flyer on the pelvis (``root_joint``), one revolute
    joint per DOF; each segment's inertia on its last DOF; markers and sole points as
    operational frames (``marker_<label>``, ``<foot>_heel``, ``<foot>_toe``).

    ``variant="paper"`` locks the lumbar joint at zero (Kagami & Kuffner's model).
    """
    import pinocchio as pin
    definition = definition or load_definition()
    model = pin.Model()
    model.name = f"digital_human_{body.subject_id}"
    model.gravity = pin.Motion(np.array([0.0, 0.0, -STANDARD_GRAVITY, 0.0, 0.0, 0.0]))
    big = np.array([1e3])
    root = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root_joint")
    attach = {"pelvis": (root, model.addJointFrame(root, 0))}

    def add_body(name, jid, jframe, seg: Segment | None):
        inertia = pin.Inertia(seg.mass_kg, *body.inertia_in_joint_frame(name)) if seg else pin.Inertia.Zero()
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        return model.addBodyFrame(name, jid, pin.SE3.Identity(), jframe)

    add_body("pelvis", root, attach["pelvis"][1], body.segments["pelvis"])
    for j in definition.joints.values():
        jid, frame = attach[j.parent][0], model.getFrameId(j.parent)
        E = body.frame_rotations.get(j.parent, np.eye(3))
        placement = pin.SE3(E, body.in_joint_frame(j.parent, body.placements[j.name]))
        for k, dof in enumerate(j.dofs):
            jid = model.addJoint(jid, _joint_model(pin, dof.axis), placement if k == 0 else pin.SE3.Identity(),
                                 dof.name, big, np.array([20.0]), np.array([dof.lower_rad]),
                                 np.array([dof.upper_rad]))
            jframe = model.addJointFrame(jid, frame)
            last = k == len(j.dofs) - 1
            frame = add_body(j.child if last else f"{dof.name}_link", jid, jframe,
                             body.segments[j.child] if last else None)
        attach[j.child] = (jid, frame)
    for label, (seg, offset) in sorted(body.markers.items()):
        model.addFrame(pin.Frame(f"marker_{label}", attach[seg][0], attach[seg][1],
                                 pin.SE3(np.eye(3), body.in_joint_frame(seg, offset)), pin.FrameType.OP_FRAME))
    for foot, pts in sorted(body.sole.items()):
        for where, p in sorted(pts.items()):
            model.addFrame(pin.Frame(f"{foot}_{where}", attach[foot][0], attach[foot][1],
                                     pin.SE3(np.eye(3), body.in_joint_frame(foot, p)), pin.FrameType.OP_FRAME))
    if variant == "paper":
        locked = [model.getJointId(d.name) for jn in definition.locked_in_paper for d in definition.joints[jn].dofs]
        model = pin.buildReducedModel(model, locked, pin.neutral(model))
    elif variant != "full":
        raise ValueError(f"unknown model variant {variant!r}; use full or paper")
    return model


def _vec(v) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def to_urdf(body: Body, definition: Definition | None = None) -> str:
    """URDF of the full model. The floating base is implicit (load with a free-flyer root);
    markers and sole points are zero-mass links on fixed joints, which Pinocchio reads as frames."""
    import pinocchio as pin
    definition = definition or load_definition()
    robot = ET.Element("robot", name=f"digital_human_{body.subject_id}")

    def link(name, seg: Segment | None = None):
        el = ET.SubElement(robot, "link", name=name)
        if seg is not None:
            com, I = body.inertia_in_joint_frame(name)
            inert = ET.SubElement(el, "inertial")
            ET.SubElement(inert, "origin", xyz=_vec(com), rpy="0 0 0")
            ET.SubElement(inert, "mass", value=f"{seg.mass_kg:.9g}")
            ET.SubElement(inert, "inertia", ixx=f"{I[0, 0]:.12g}", ixy=f"{I[0, 1]:.12g}", ixz=f"{I[0, 2]:.12g}",
                          iyy=f"{I[1, 1]:.12g}", iyz=f"{I[1, 2]:.12g}", izz=f"{I[2, 2]:.12g}")

    def joint(name, kind, parent, child, xyz, axis=None, lo=None, hi=None, rot=None):
        el = ET.SubElement(robot, "joint", name=name, type=kind)
        ET.SubElement(el, "parent", link=parent)
        ET.SubElement(el, "child", link=child)
        rpy = pin.rpy.matrixToRpy(rot) if rot is not None else np.zeros(3)
        ET.SubElement(el, "origin", xyz=_vec(xyz), rpy=" ".join(f"{x:.12g}" for x in rpy))
        if axis is not None:
            ET.SubElement(el, "axis", xyz=_vec(axis))
            ET.SubElement(el, "limit", lower=f"{lo:.9g}", upper=f"{hi:.9g}", effort=f"{NO_EFFORT_LIMIT_NM:g}",
                          velocity="20")

    link("pelvis", body.segments["pelvis"])
    for j in definition.joints.values():
        parent = j.parent
        for k, dof in enumerate(j.dofs):
            child = j.child if k == len(j.dofs) - 1 else f"{dof.name}_link"
            link(child, body.segments[child] if child == j.child else None)
            joint(dof.name, "revolute", parent, child,
                  body.in_joint_frame(j.parent, body.placements[j.name]) if k == 0 else np.zeros(3),
                  dof.axis, dof.lower_rad, dof.upper_rad, body.frame_rotations.get(j.parent) if k == 0 else None)
            parent = child
    for label, (seg, offset) in sorted(body.markers.items()):
        link(f"marker_{label}")
        joint(f"marker_{label}_fixed", "fixed", seg, f"marker_{label}", body.in_joint_frame(seg, offset))
    for foot, pts in sorted(body.sole.items()):
        for where, p in sorted(pts.items()):
            link(f"{foot}_{where}")
            joint(f"{foot}_{where}_fixed", "fixed", foot, f"{foot}_{where}", body.in_joint_frame(foot, p))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


@timing.timed("model")
def load_urdf(path_or_xml: str | Path):
    """A URDF (a path, or the XML text) as a Pinocchio model with a free-flyer root (a copy of
    its own: the caller may change it)."""
    text = Path(path_or_xml).read_text() if not str(path_or_xml).lstrip().startswith("<") else str(path_or_xml)
    return _parsed(text).copy()


@functools.lru_cache(maxsize=16)
def _parsed(text: str):
    # a worker's stages parse the same few URDFs for every capture: 2.6 ms a parse, 0.04 ms a copy
    import pinocchio as pin
    model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    model.gravity = pin.Motion(np.array([0.0, 0.0, -STANDARD_GRAVITY, 0.0, 0.0, 0.0]))
    return model


def scaled(model, length: float, mass: float):
    """A copy of ``model`` scaled as a whole (geometric similarity): every length by ``length``,
    every mass by ``mass`` (so inertias by mass x length^2): de Leva's fractions on scaled
    lengths, the same body grown or shrunk."""
    import pinocchio as pin
    m = model.copy()
    for j in range(1, m.njoints):
        P = m.jointPlacements[j]
        m.jointPlacements[j] = pin.SE3(P.rotation, P.translation * length)
        I = m.inertias[j]
        m.inertias[j] = pin.Inertia(I.mass * mass, I.lever * length, I.inertia * mass * length ** 2)
    for f in m.frames:
        f.placement = pin.SE3(f.placement.rotation, f.placement.translation * length)
    return m


def joint_axis(joint) -> np.ndarray:
    """A revolute joint's unit axis in its own frame.

    Parameters
    ----------
    joint : pinocchio.JointModel
        The joint (an entry of ``model.joints``): RX, RY, RZ or revolute unaligned.

    Returns
    -------
    (3,) ndarray
        The joint's unit rotation axis in its own frame.

    Raises
    ------
    ValueError
        If the joint is not revolute.
    """
    name = joint.shortname()
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return np.eye(3)["XYZ".index(name[-1])]
    if name == "JointModelRevoluteUnaligned":
        return np.asarray(joint.extract().axis, float)
    raise ValueError(f"joint of type {name}: only revolute joints are supported")


def total_mass(model) -> float:
    return float(sum(i.mass for i in model.inertias))


def dof_markdown(definition: Definition | None = None) -> str:
    """The table of DOFs in docs/methods/fit.md: axis, range and what a positive angle means."""
    definition = definition or load_definition()
    lines = ["| joint | DOF (URDF joint `<joint>_<dof>`) | axis (parent frame) | range, deg | positive means |",
             "|---|---|---|---|---|"]
    for j in definition.joints.values():
        for d in j.dofs:
            axis = " ".join(f"{x:g}" for x in d.axis + 0.0)     # + 0.0: no "-0"
            lines.append(f"| `{j.name}` | `{d.dof}` | {axis} | {np.degrees(d.lower_rad):g} to "
                         f"{np.degrees(d.upper_rad):g} | {d.meaning} |")
    return "\n".join(lines)


def body_markdown(definition: Definition | None = None) -> str:
    """docs/body.md: the digital human's segments (parent joint, de Leva row) and its DOFs, as
    schema/digital_human.toml defines them."""
    definition = definition or load_definition()
    by_child = {j.child: j for j in definition.joints.values()}
    seg = ["| segment | parent joint | parent segment | de Leva (1996) row | length from stature (fraction) |",
           "|---|---|---|---|---|"]
    for name, entry in definition.segments.items():
        j = by_child.get(name)
        seg.append(f"| `{name}` | {f'`{j.name}`' if j else 'floating base (6 DOF)'} | "
                   f"{f'`{j.parent}`' if j else '-'} | {entry.get('de_leva', '-')} | {entry.get('stature_fraction', '-')} |")
    locked = ", ".join(f"`{x}`" for x in definition.locked_in_paper) or "none"
    return "\n".join([
        "# The digital human's definition",
        "",
        "Rendered from `schema/digital_human.toml` (the only place the body is defined) by `gaitware docs`;",
        "a test checks that this page is what the code renders. The method, frames and fitting are in",
        "[methods/fit.md](methods/fit.md).",
        "",
        f"{len(definition.segments)} segments; the `paper` variant locks {locked} (Kagami & Kuffner's model).",
        "",
        "## Segments",
        "",
        *seg,
        "",
        "## Degrees of freedom",
        "",
        "Axes are unit vectors in the parent segment's ISB frame; a left joint's axes mirror the right's, so",
        "every angle keeps its clinical sign on both sides.",
        "",
        dof_markdown(definition),
        "",
    ])

