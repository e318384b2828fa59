"""The digital human as an OpenSim 4 model (``.osim``), and its configurations as that model's
coordinates (issue 23: gaitware's results opened in OpenSim).

The model is built from the subject's Pinocchio model (its URDF, pipeline/body/human.py): one
OpenSim body per segment with the fitted mass, centre of mass and inertia; one ``CustomJoint``
per joint of the definition whose rotations are its DOFs, in order, about the same axes
(OpenSim composes a CustomJoint's rotations body-fixed, as the DOFs' chain of revolute joints
does), each coordinate named as the DOF and clamped to its range; the pelvis on a six-coordinate
``CustomJoint`` to ground; every marker at its fitted place (a virtual centroid ``A+B`` the inverse kinematics tracks as
``A_B``, ``marker_name``); the sole points as fixed markers. No muscles.

OpenSim's ground is y-up. The pelvis joint's frame on ground is gaitware's z-up lab
(``opensim_files.Y_UP_TO_Z_UP``, the rotation ingest applies to OpenSim files), and its frame on
the pelvis is the pelvis standing in the anatomical position facing +x (``human.R_STAND``), so
the six pelvis coordinates are the pelvis' position in gaitware's lab (``pelvis_tx``,
``pelvis_ty``, ``pelvis_tz``, m) and its turn from standing as body-fixed rotations about the
lab's z, x and y axes (``pelvis_rz``, ``pelvis_rx``, ``pelvis_ry``, rad), zero standing upright
facing +x.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from pipeline.body import human
from pipeline.io.opensim_files import Y_UP_TO_Z_UP
from pipeline.io.opensim_setup import VERSION, document_text

PELVIS = ("pelvis_tx", "pelvis_ty", "pelvis_tz", "pelvis_rz", "pelvis_rx", "pelvis_ry")


def _vec(v) -> str:
    return " ".join(f"{x:.12g}" for x in v)


def _xyz_body_fixed(R: np.ndarray) -> np.ndarray:
    """A PhysicalOffsetFrame's ``orientation``: body-fixed X-Y-Z angles of R, rad."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_euler("XYZ")


def _completed(axes: list) -> list:
    """The DOFs' axes, completed to three independent ones (unused rotations need an axis)."""
    out = [np.asarray(a, float) / np.linalg.norm(a) for a in axes]
    for e in np.eye(3):
        if len(out) == 3:
            break
        if np.linalg.matrix_rank(np.array(out + [e]), tol=1e-6) == len(out) + 1:
            out.append(e)
    return out


def _offset(parent: ET.Element, name: str, socket: str, translation, orientation) -> None:
    f = ET.SubElement(parent, "PhysicalOffsetFrame", name=name)
    ET.SubElement(f, "socket_parent").text = socket
    ET.SubElement(f, "translation").text = _vec(translation)
    ET.SubElement(f, "orientation").text = _vec(orientation)


def _custom_joint(objects, name, parent_body, child_body, dofs, translation, rotation, child_rotation=None,
                  translations=(), clamped=True) -> None:
    """A CustomJoint: ``dofs`` [(coordinate, axis, lower, upper)] its rotations in order (clamped
    to their ranges or not), ``translations`` [(coordinate, axis)] along its parent frame's axes."""
    j = ET.SubElement(objects, "CustomJoint", name=name)
    ET.SubElement(j, "socket_parent_frame").text = f"{parent_body}_offset"
    ET.SubElement(j, "socket_child_frame").text = f"{child_body}_offset"
    coords = ET.SubElement(j, "coordinates")
    for cname, lo, hi, held in [(c, lo, hi, clamped) for c, _, lo, hi in dofs] + [(c, -10.0, 10.0, False)
                                                                                  for c, _ in translations]:
        c = ET.SubElement(coords, "Coordinate", name=cname)
        ET.SubElement(c, "default_value").text = "0"
        ET.SubElement(c, "range").text = f"{lo:.12g} {hi:.12g}"
        ET.SubElement(c, "clamped").text = "true" if held else "false"
        ET.SubElement(c, "locked").text = "false"
    frames = ET.SubElement(j, "frames")
    _offset(frames, f"{parent_body}_offset", "/ground" if parent_body == "ground" else f"/bodyset/{parent_body}",
            translation, _xyz_body_fixed(rotation))
    _offset(frames, f"{child_body}_offset", f"/bodyset/{child_body}", np.zeros(3),
            _xyz_body_fixed(np.eye(3) if child_rotation is None else child_rotation))
    st = ET.SubElement(j, "SpatialTransform")
    axes = _completed([a for _, a, _, _ in dofs])
    for k in range(3):
        ta = ET.SubElement(st, "TransformAxis", name=f"rotation{k + 1}")
        _transform(ta, dofs[k][0] if k < len(dofs) else None, axes[k])
    moving = dict((tuple(np.round(a, 12)), c) for c, a in translations)
    for k, e in enumerate(np.eye(3)):
        ta = ET.SubElement(st, "TransformAxis", name=f"translation{k + 1}")
        _transform(ta, moving.get(tuple(e)), e)


def _transform(ta: ET.Element, coordinate: str | None, axis) -> None:
    if coordinate is not None:
        ET.SubElement(ta, "coordinates").text = coordinate
    ET.SubElement(ta, "axis").text = _vec(axis)
    if coordinate is None:
        ET.SubElement(ET.SubElement(ta, "Constant"), "value").text = "0"
    else:
        ET.SubElement(ET.SubElement(ta, "LinearFunction"), "coefficients").text = "1 0"


def model_xml(model, name: str, definition: human.Definition | None = None) -> str:
    """The ``.osim`` text of a digital human.

    Parameters
    ----------
    model : pinocchio.Model
        The subject's model (``human.load_urdf`` of its URDF): a free flyer on the pelvis, one
        revolute joint per DOF, frames ``marker_<label>`` and ``<foot>_heel``/``_toe``.
    name : str
        The model's name (the subject's id).
    definition : human.Definition, optional
        The joints and their DOFs (default ``human.load_definition()``).

    Returns
    -------
    str
        An OpenSim 4 model document: bodies, CustomJoints, markers; no muscles, no geometry.
    """
    definition = definition or human.load_definition()
    joint_of = _segment_joints(model, definition)
    doc = ET.Element("OpenSimDocument", Version=VERSION)
    m = ET.SubElement(doc, "Model", name=name)
    ET.SubElement(m, "credits").text = "gaitware: the subject's digital human (segments, masses and markers as fitted)"
    ET.SubElement(m, "length_units").text = "meters"
    ET.SubElement(m, "force_units").text = "N"
    ET.SubElement(m, "gravity").text = _vec(Y_UP_TO_Z_UP.T @ np.asarray(model.gravity.linear))
    bodies = ET.SubElement(ET.SubElement(m, "BodySet", name="bodyset"), "objects")
    joints = ET.SubElement(ET.SubElement(m, "JointSet", name="jointset"), "objects")
    # the pelvis' turns are not clamped: unwrapped over a walk (``coordinates``) they may pass +-2 pi
    pelvis_dofs = [(c, a, -2 * np.pi, 2 * np.pi) for c, a in zip(PELVIS[3:], np.eye(3)[[2, 0, 1]])]
    _custom_joint(joints, "ground_pelvis", "ground", "pelvis", pelvis_dofs, np.zeros(3), Y_UP_TO_Z_UP.T,
                  human.R_STAND.T, translations=list(zip(PELVIS[:3], np.eye(3))), clamped=False)
    for j in definition.joints.values():
        if j.child not in joint_of or j.child == "pelvis":
            continue
        ids = [model.getJointId(d.name) for d in j.dofs]
        first = model.jointPlacements[ids[0]]
        dofs = [(d.name, human.joint_axis(model.joints[i]), model.lowerPositionLimit[model.idx_qs[i]],
                 model.upperPositionLimit[model.idx_qs[i]]) for d, i in zip(j.dofs, ids)]
        _custom_joint(joints, j.name, j.parent, j.child, dofs, first.translation, first.rotation)
    for seg, jid in joint_of.items():
        inertia = model.inertias[jid]
        b = ET.SubElement(bodies, "Body", name=seg)
        ET.SubElement(b, "mass").text = f"{inertia.mass:.12g}"
        ET.SubElement(b, "mass_center").text = _vec(inertia.lever)
        I = inertia.inertia
        ET.SubElement(b, "inertia").text = _vec([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])
    segment_of = {jid: seg for seg, jid in joint_of.items()}
    markers = ET.SubElement(ET.SubElement(m, "MarkerSet", name="markerset"), "objects")
    for name, frame in marker_frames(model, definition, joint_of).items():
        f = model.frames[model.getFrameId(frame)]
        mk = ET.SubElement(markers, "Marker", name=name)
        ET.SubElement(mk, "socket_parent_frame").text = f"/bodyset/{segment_of[f.parentJoint]}"
        ET.SubElement(mk, "location").text = _vec(f.placement.translation)
        ET.SubElement(mk, "fixed").text = "true" if name.startswith("foot_") else "false"
    return document_text(doc)


def _segment_joints(model, definition: human.Definition) -> dict:
    """segment -> the Pinocchio joint its body rides on (a joint's last DOF), for the pelvis and
    every segment reached from it through joints whose DOFs the model has all."""
    joint_of = {"pelvis": 1}
    for j in definition.joints.values():
        if j.parent in joint_of and all(model.existJointName(d.name) for d in j.dofs):
            joint_of[j.child] = model.getJointId(j.dofs[-1].name)
    return joint_of


def marker_name(label: str) -> str:
    """A marker label as an OpenSim name: a virtual centroid ``A+B`` is ``A_B`` (OpenSim forbids
    ``+`` in a name)."""
    return label.replace("+", "_")


def marker_frames(model, definition: human.Definition | None = None, segments: dict | None = None) -> dict:
    """The ``.osim``'s markers: OpenSim name -> the Pinocchio frame it is.

    Every ``marker_<label>`` frame (its name ``marker_name(label)``) and the sole points
    ``foot_<side>_heel`` / ``_toe`` (fixed markers under their own names) on a segment the model
    has; labels OpenSim cannot name (a space, ``/``, ``*``, ``\\``) are left out.

    Parameters
    ----------
    model : pinocchio.Model
        The subject's model.
    definition : human.Definition, optional
        The joints and their DOFs (default ``human.load_definition()``).
    segments : dict, optional
        segment -> the joint its body rides on, when already known (``model_xml``).

    Returns
    -------
    dict
        OpenSim marker name -> frame name, in the model's frame order.
    """
    on_segment = set((segments or _segment_joints(model, definition or human.load_definition())).values())
    out = {}
    for f in model.frames:
        if f.parentJoint not in on_segment:
            continue
        if f.name.startswith("foot_") and f.name.endswith(("_heel", "_toe")):
            out[f.name] = f.name
        elif f.name.startswith("marker_") and not f.name.endswith("_fixed"):
            name = marker_name(f.name.removeprefix("marker_"))
            if not any(ch in name for ch in "\\* \t\n/"):
                out[name] = f.name
    return out


def coordinates(model, Q: np.ndarray, definition: human.Definition | None = None) -> dict:
    """Configurations as the ``.osim``'s coordinates.

    Parameters
    ----------
    model : pinocchio.Model
        The subject's model (as for ``model_xml``).
    Q : (n, nq) ndarray
        Configurations: base position (m) and unit quaternion (x, y, z, w), joint angles (rad).
    definition : human.Definition, optional
        The joints and their DOFs (default ``human.load_definition()``).

    Returns
    -------
    dict
        Coordinate name -> (n,) ndarray: the six pelvis coordinates (m, rad; the rotations
        continuous over the frames, not wrapped to +-pi) and every DOF's angle (rad), as
        ``model_xml`` names them.
    """
    from scipy.spatial.transform import Rotation
    definition = definition or human.load_definition()
    known = np.isfinite(Q[:, 3:7]).all(axis=1)
    turn = np.full((len(Q), 3), np.nan)
    # body-fixed z, x, y; unwrapped, so that a walk facing -x does not jump by 2 pi (OpenSim's
    # splines would make it an acceleration); NaN where the pelvis is unknown
    if known.any():
        R = Rotation.from_quat(Q[known, 3:7]).as_matrix()
        turn[known] = np.unwrap(Rotation.from_matrix(R @ human.R_STAND.T).as_euler("ZXY"), axis=0)
    out = dict(zip(PELVIS[:3], Q[:, :3].T.copy()))
    out.update(zip(PELVIS[3:], turn.T.copy()))
    for j in definition.joints.values():
        for d in j.dofs:
            if model.existJointName(d.name):
                out[d.name] = Q[:, model.idx_qs[model.getJointId(d.name)]].copy()
    return out


def pelvis_forces(coords: dict, force: np.ndarray, moment: np.ndarray) -> dict:
    """The floating base's residual wrench as the generalised forces of the six pelvis coordinates.

    What OpenSim's InverseDynamicsTool reports for them. The translations move the pelvis along
    the lab's axes, so each takes the force's component along its axis. The turns are body-fixed
    about z, x and y through the pelvis origin, each about its axis as the turns before it carry
    it, so each takes the moment's component along that axis.

    Parameters
    ----------
    coords : dict
        ``coordinates``' output: ``pelvis_rz`` and ``pelvis_rx`` (n,) rad are used.
    force : (n, 3) ndarray
        The residual force on the pelvis, lab axes, N.
    moment : (n, 3) ndarray
        The residual moment about the pelvis origin, lab axes, N m.

    Returns
    -------
    dict
        Column name (``pelvis_tx_force`` ... ``pelvis_tz_force``, N; ``pelvis_rz_moment``,
        ``pelvis_rx_moment``, ``pelvis_ry_moment``, N m) -> (n,) ndarray, NaN where the
        wrench is (the moments also where the turns are).
    """
    cz, sz = np.cos(coords["pelvis_rz"]), np.sin(coords["pelvis_rz"])
    cx, sx = np.cos(coords["pelvis_rx"]), np.sin(coords["pelvis_rx"])
    # the turns' axes in the lab: z; R_z x; R_z R_x y
    axes = {"pelvis_rz": np.column_stack([np.zeros_like(cz), np.zeros_like(cz), np.ones_like(cz)]),
            "pelvis_rx": np.column_stack([cz, sz, np.zeros_like(cz)]),
            "pelvis_ry": np.column_stack([-sz * cx, cz * cx, sx])}
    out = {f"{c}_force": force[:, k] for k, c in enumerate(PELVIS[:3])}
    out.update({f"{c}_moment": np.einsum("ni,ni->n", a, moment) for c, a in axes.items()})
    return out
