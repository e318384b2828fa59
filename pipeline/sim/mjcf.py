"""A MuJoCo model (MJCF text) of a biped's Pinocchio model, for physics replay (pipeline/stages/simulate.py).

Generated from the Pinocchio model rather than MuJoCo's URDF import so that one path serves
H7 and every digital human alike, with what the URDF does not carry: a free floating base,
collision soles as boxes matching the feet (heel to toe, the biped's sole width; a robot's toe
link gets its own box), position servos with velocity feedback on every joint, and a floor.
Every number the physics needs and the model does not give is a module constant, stated here.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from pipeline.body import human, sides
from pipeline.core import biped as bp

TIMESTEP_S = 0.001            # 1 kHz physics
FRICTION = 1.0                # sliding friction of soles on the floor (rubber on a lab floor: 0.8-1.2)
CONTACT_TIMECONST_S = 0.005   # sole-floor contact stiffness (MuJoCo solref, critically damped): hard soles;
                              # the default 0.02 s lets a stiff-servoed body rock on its soles
SOLE_THICKNESS_M = 0.01       # the collision box's depth above the sole plane
ARMATURE = 0.01               # kg m^2 reflected rotor inertia per joint (a harmonic-drive humanoid's order)
JOINT_DAMPING = 0.1           # N m s/rad viscous friction per joint
SERVO_SATURATION_RAD = 0.04   # kp = effort limit / this: a servo saturates at 2.3 deg of error.
# At effort / 0.01 rad (until issue 28; a digital human's foot servos then at 174-206 Hz natural
# frequency, overdamped) the stance feet of planted captured walks chattered on the floor from
# heel-off (measured on one: the load alternating 0 / 1.5 body weights every 20 ms) and slid;
# 12 of 14 fell. At 0.04 (87-103 Hz) 7 of 14 fall (issue 28's census, make bench); why the
# stiffer servos chattered is not separated (servo against contact, or the 1 ms step)
NOMINAL_LEVER_M = 0.3         # m: a joint without an effort limit is servoed as if it held its load there
SERVO_TAU_S = 0.02            # kv = kp * this


def _v(v) -> str:
    return " ".join(f"{float(x) + 0.0:.9g}" for x in v)


def _wxyz(R: np.ndarray) -> str:
    from scipy.spatial.transform import Rotation
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return _v([w, x, y, z])


def _fullinertia(I: np.ndarray) -> str:
    return _v([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def servo_gains(b: bp.Biped, body_mass_kg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kp N m/rad, kv N m s/rad, effort limit N m, inf where none) per actuated joint
    (Pinocchio joints 2..njoints): kp = effort / SERVO_SATURATION_RAD. Where the model gives no
    effort limit (a digital human's URDF), a nominal effort: the weight it holds up at
    NOMINAL_LEVER_M, the body's for a leg joint, its subtree's for the others (trunk, arms, head)."""
    m = b.model
    idx = [m.joints[j].idx_v for j in range(2, m.njoints)]
    effort = np.asarray(m.effortLimit, float)[idx]
    limited = np.isfinite(effort) & (effort > 0) & (effort != human.NO_EFFORT_LIMIT_NM)
    subtree = np.array([inertia.mass for inertia in m.inertias], float)
    for j in range(m.njoints - 1, 1, -1):
        subtree[m.parents[j]] += subtree[j]
    legs = set(int(j) for j in b.legs.joints.ravel())
    held = np.array([body_mass_kg if j in legs else subtree[j] for j in range(2, m.njoints)])
    nominal = float(np.linalg.norm(m.gravity.linear)) * NOMINAL_LEVER_M * held
    kp = np.where(limited, effort, nominal) / SERVO_SATURATION_RAD
    return kp, kp * SERVO_TAU_S, np.where(limited, effort, np.inf)


def sole_grid(b: bp.Biped, Q: np.ndarray) -> dict:
    """side -> (n, m, 3) points over the bottom of that foot's sole boxes (5 along each box by 3
    across) in configurations Q (n, nq), by the legs' forward kinematics: the surface that
    touches the ground in the physics replay."""
    R, p, _ = bp.legs_at(b, Q)
    u, v = np.meshgrid(np.linspace(-1, 1, 5), (-1.0, 0.0, 1.0), indexing="ij")
    out = {}
    for k, s in enumerate(sides.LETTERS):
        pts = []
        for j, boxes in _soles(b).items():
            hits = np.flatnonzero(b.legs.joints[k] == j)
            for centre, Rb, half, _ in boxes if hits.size else []:
                local = centre + (np.column_stack([u.ravel() * half[0], v.ravel() * half[1], -np.full(u.size, half[2])])
                                  @ Rb.T)
                i = int(hits[0])
                pts.append(p[k, :, i, None, :] + np.einsum("nij,mj->nmi", R[k, :, i], local))
        out[s] = np.concatenate(pts, axis=1)
    return out


def _soles(b: bp.Biped) -> dict:
    """joint id -> [(centre (3,), rotation (3, 3), half sizes (3,), name)] of the sole boxes in
    that joint's frame: the biped's sole rectangle (``b.sole``, in the footstep frame, the plane
    z = 0), split at the toe joint where the foot has one. The stabilizer's support polygon and
    the replay's soles are then one shape."""
    import pinocchio as pin
    m = b.model
    data = m.createData()
    pin.forwardKinematics(m, data, b.stand)
    half_w = float(np.abs(b.sole["l"][0, 1]))
    out: dict = {}
    for k, s in enumerate(sides.LETTERS):
        ankle = int(b.legs.joints[k, bp.CHAIN - 1])
        F = data.oMi[ankle].homogeneous @ np.linalg.inv(b.ankle_in_step[s])     # the footstep frame standing
        hx, tx = float(b.sole[s][0, 0]), float(b.sole[s][1, 0])
        toe = m.frames[m.getFrameId(f"foot_{s}_toe")].parentJoint
        pieces = [(ankle, hx, tx)]
        if toe != ankle:      # an active toe: the foot ends at the toe joint
            jx = float(np.linalg.solve(F, np.r_[data.oMi[toe].translation, 1.0])[0])
            pieces = [(ankle, hx, jx), (toe, jx, tx)]
        for i, (j, a, c) in enumerate(pieces):
            centre_world = F[:3, :3] @ [(a + c) / 2, 0.0, SOLE_THICKNESS_M / 2] + F[:3, 3]
            Mi = data.oMi[j]
            out.setdefault(j, []).append((Mi.rotation.T @ (centre_world - Mi.translation), Mi.rotation.T @ F[:3, :3],
                                          np.array([(c - a) / 2, half_w, SOLE_THICKNESS_M / 2]),
                                          f"sole_{s}" if i == 0 else f"toe_sole_{s}"))
    return out


def mjcf(b: bp.Biped, body_mass_kg: float, terrain: tuple = (0.0, [])) -> str:
    """MJCF text of biped ``b``'s model: body ``base`` with a free joint, then one body per
    Pinocchio joint (named as the joint) with its inertia, hinge, limits and a position servo
    (``servo_gains``), sole boxes and sites ``<side>_heel`` / ``<side>_toe`` at the sole points.
    ``terrain``: (floor z, [(centre x, centre y, yaw, half length, half width, top z)]): the
    floor's height and the boxes raised footprints stand on (physics.terrain)."""
    m = b.model
    root = ET.Element("mujoco", model=m.name or "biped")
    ET.SubElement(root, "compiler", angle="radian", boundmass="1e-4", boundinertia="1e-8")
    # the plan's gravity (a digital human's is the standard 9.80665, Pinocchio's default 9.81)
    ET.SubElement(root, "option", timestep=f"{TIMESTEP_S}", integrator="implicitfast", gravity=_v(m.gravity.linear))
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "joint", armature=f"{ARMATURE}", damping=f"{JOINT_DAMPING}")
    ET.SubElement(default, "geom", contype="0", conaffinity="0", rgba="0.7 0.7 0.75 1")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", pos="0 0 4", dir="0 0 -1", directional="true")
    # soles collide with the floor and treads only (contype 1 meets conaffinity 1), never each other
    floor = dict(contype="0", conaffinity="1", friction=f"{FRICTION} 0.005 0.0001",
                 solref=f"{CONTACT_TIMECONST_S} 1", rgba="0.85 0.85 0.8 1")
    z0, treads = terrain
    ET.SubElement(world, "geom", name="floor", type="plane", pos=_v([0, 0, z0]), size="0 0 1", **floor)
    for k, (cx, cy, yaw, hl, hw, top) in enumerate(treads):
        ET.SubElement(world, "geom", name=f"tread_{k}", type="box", pos=_v([cx, cy, (top + z0) / 2]),
                      euler=_v([0, 0, yaw]), size=_v([hl, hw, (top - z0) / 2]), **floor)
    soles = _soles(b)
    frames = {}
    for f in m.frames:
        if f.name.startswith("foot_") and f.name.rsplit("_", 1)[-1] in ("heel", "toe") and "fixed" not in f.name:
            frames.setdefault(f.parentJoint, []).append((f"{f.name.split('_')[1]}_{f.name.rsplit('_', 1)[-1]}",
                                                         f.placement.translation))
    bodies = {1: ET.SubElement(world, "body", name="base")}
    ET.SubElement(bodies[1], "freejoint", name="base")
    kp, kv, effort = servo_gains(b, body_mass_kg)
    actuators = ET.SubElement(root, "actuator")
    for j in range(1, m.njoints):
        if j > 1:
            M = m.jointPlacements[j]
            bodies[j] = ET.SubElement(bodies[m.parents[j]], "body", name=m.names[j], pos=_v(M.translation),
                                           quat=_wxyz(M.rotation))
            iq = m.joints[j].idx_q
            ET.SubElement(bodies[j], "joint", name=m.names[j], type="hinge", axis=_v(human.joint_axis(m.joints[j])), limited="true",
                          range=_v([m.lowerPositionLimit[iq], m.upperPositionLimit[iq]]))
            a = dict(name=m.names[j], joint=m.names[j], kp=f"{kp[j - 2]:.6g}", kv=f"{kv[j - 2]:.6g}")
            if np.isfinite(effort[j - 2]):
                a.update(forcelimited="true", forcerange=_v([-effort[j - 2], effort[j - 2]]))
            ET.SubElement(actuators, "position", **a)
        el, inertia = bodies[j], m.inertias[j]
        ET.SubElement(el, "inertial", pos=_v(inertia.lever), mass=f"{max(inertia.mass, 1e-4):.9g}",
                      fullinertia=_fullinertia(inertia.inertia + 1e-8 * np.eye(3)))
        for child in (c for c in range(j + 1, m.njoints) if m.parents[c] == j):
            p = m.jointPlacements[child].translation
            if np.linalg.norm(p) > 0.02:   # a limb drawn from joint to joint (no collision, no mass)
                ET.SubElement(el, "geom", type="capsule", fromto=_v([0, 0, 0, *p]), size="0.02", mass="0")
        for centre, R, half, name in soles.get(j, []):
            ET.SubElement(el, "geom", name=name, type="box", pos=_v(centre), quat=_wxyz(R), size=_v(half),
                          contype="1", conaffinity="0", friction=f"{FRICTION} 0.005 0.0001",
                          solref=f"{CONTACT_TIMECONST_S} 1", mass="0",
                          rgba="0.3 0.3 0.35 1")
        for name, p in frames.get(j, []):
            ET.SubElement(el, "site", name=name, pos=_v(p), size="0.01")
    sensors = ET.SubElement(root, "sensor")
    # the net contact force on the whole body and the point it acts at: the centre of pressure
    ET.SubElement(sensors, "contact", name="ground", subtree1="base", data="found force pos", reduce="netforce", num="1")
    ET.SubElement(sensors, "framepos", name="base_pos", objtype="xbody", objname="base")
    ET.SubElement(sensors, "framezaxis", name="base_up", objtype="xbody", objname="base")
    for name in sorted(n for fr in frames.values() for n, _ in fr):
        ET.SubElement(sensors, "framepos", name=name, objtype="site", objname=name)
    for j in range(2, m.njoints):
        ET.SubElement(sensors, "actuatorfrc", name=f"torque_{m.names[j]}", actuator=m.names[j])
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
