"""OpenSim's setup documents: ``ExternalLoads`` (which body each ground reaction acts on) and the
setups of its ``InverseKinematicsTool`` and ``InverseDynamicsTool`` (OpenSim 4 format), written
so that OpenSim's tools run what gaitware ran (issue 23).

File names inside a setup are as given: relative names are relative to the setup's folder,
where OpenSim's tools resolve them.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

VERSION = "40000"       # OpenSim 4.0's document format, which every 4.x reads


def _document(tool: str, name: str) -> tuple[ET.Element, ET.Element]:
    doc = ET.Element("OpenSimDocument", Version=VERSION)
    return doc, ET.SubElement(doc, tool, name=name)


def document_text(doc: ET.Element) -> str:
    """An OpenSim document's text: indented, with its XML declaration."""
    ET.indent(doc)
    return '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(doc, encoding="unicode") + "\n"


def _fields(parent: ET.Element, fields: dict) -> None:
    for tag, value in fields.items():
        ET.SubElement(parent, tag).text = value


def _range(t0: float, t1: float) -> str:
    return f"{t0!r} {t1!r}"


def external_loads_xml(forces: list[dict], datafile: str) -> str:
    """An ``ExternalLoads`` document: one ``ExternalForce`` per entry of ``forces``.

    Parameters
    ----------
    forces : list of dict
        ``name``, ``body`` (the model's body it is applied to) and ``prefix``: its columns in
        ``datafile`` are ``<prefix>ground_force_v{x,y,z}`` (N), ``<prefix>ground_force_p{x,y,z}``
        (m) and ``<prefix>ground_torque_{x,y,z}`` (N m), all in ground.
    datafile : str
        The ``.mot`` holding those columns.

    Returns
    -------
    str
        The document's text.
    """
    doc, loads = _document("ExternalLoads", "externalloads")
    objects = ET.SubElement(loads, "objects")
    for f in forces:
        ef = ET.SubElement(objects, "ExternalForce", name=f["name"])
        _fields(ef, {"applied_to_body": f["body"], "force_expressed_in_body": "ground",
                     "point_expressed_in_body": "ground", "force_identifier": f"{f['prefix']}ground_force_v",
                     "point_identifier": f"{f['prefix']}ground_force_p",
                     "torque_identifier": f"{f['prefix']}ground_torque_", "data_source_name": "Unassigned"})
    ET.SubElement(loads, "groups")
    _fields(loads, {"datafile": datafile})
    return document_text(doc)


def ik_setup_xml(name: str, model_file: str, marker_file: str, output_file: str, time_range: tuple,
                 markers: dict, coordinates: dict, coordinate_file: str | None = None,
                 accuracy: float = 1e-8) -> str:
    """An ``InverseKinematicsTool`` setup.

    Its cost per frame is 1/2 sum_m w_m |x_m - y_m|^2 / sum_m w_m + 1/2 sum_c w_c (q_c - v_c)^2,
    the first two sums over the markers seen in the frame (Simbody's ``Markers`` and ``QValue``
    assembly goals, which OpenSim's InverseKinematicsSolver weighs 1 and w_c [1]_).

    Parameters
    ----------
    name : str
        The tool's name.
    model_file, marker_file, output_file : str
        The ``.osim``, the ``.trc`` it fits and the ``.mot`` it writes.
    time_range : tuple of float
        First and last time, s.
    markers : dict
        Marker name -> weight (dimensionless); 0 keeps a task that is not applied.
    coordinates : dict
        Coordinate name -> (weight, value): weight in m^2/rad^2 against the markers' weighted
        mean squared error (m^2), value in rad, or None for the coordinate's value in
        ``coordinate_file``.
    coordinate_file : str or None, optional
        The ``.mot`` the ``None`` values come from.
    accuracy : float, default 1e-8
        The optimiser's convergence criterion (OpenSim's default is 1e-5).

    Returns
    -------
    str
        The document's text.

    References
    ----------
    .. [1] Simbody, AssemblyCondition_Markers.cpp (``Markers::calcGoal``) and
       AssemblyCondition_QValue.h; OpenSim, AssemblySolver.cpp and InverseKinematicsSolver.cpp.
    """
    doc, tool = _document("InverseKinematicsTool", name)
    _fields(tool, {"results_directory": "./", "model_file": model_file, "constraint_weight": "Inf",
                   "accuracy": f"{accuracy:g}"})
    tasks = ET.SubElement(ET.SubElement(tool, "IKTaskSet", name="ik_tasks"), "objects")
    for marker, w in markers.items():
        _fields(ET.SubElement(tasks, "IKMarkerTask", name=marker),
                {"apply": "true" if w > 0 else "false", "weight": repr(float(w))})
    for coordinate, (w, value) in coordinates.items():
        _fields(ET.SubElement(tasks, "IKCoordinateTask", name=coordinate),
                {"apply": "true", "weight": repr(float(w)),
                 "value_type": "from_file" if value is None else "manual_value",
                 "value": "0" if value is None else repr(float(value))})
    _fields(tool, {"marker_file": marker_file, "coordinate_file": coordinate_file or "Unassigned",
                   "time_range": _range(*time_range), "report_errors": "true", "output_motion_file": output_file,
                   "report_marker_locations": "false"})
    return document_text(doc)


def id_setup_xml(name: str, model_file: str, coordinates_file: str, external_loads_file: str, output_file: str,
                 time_range: tuple, cutoff_hz: float) -> str:
    """An ``InverseDynamicsTool`` setup: no muscles, the coordinates low-passed at ``cutoff_hz``
    (-1: not filtered).

    Parameters
    ----------
    name : str
        The tool's name.
    model_file, coordinates_file, external_loads_file, output_file : str
        The ``.osim``, the coordinates' ``.mot``, the ``ExternalLoads`` ``.xml`` and the ``.sto``
        of generalised forces it writes.
    time_range : tuple of float
        First and last time, s.
    cutoff_hz : float
        OpenSim's low-pass cutoff for the coordinates, Hz; -1 for none.

    Returns
    -------
    str
        The document's text.
    """
    doc, tool = _document("InverseDynamicsTool", name)
    _fields(tool, {"results_directory": "./", "model_file": model_file, "time_range": _range(*time_range),
                   "forces_to_exclude": "Muscles", "external_loads_file": external_loads_file,
                   "coordinates_file": coordinates_file,
                   "lowpass_cutoff_frequency_for_coordinates": f"{cutoff_hz:g}",
                   "output_gen_force_file": output_file, "joints_to_report_body_forces": "",
                   "output_body_forces_file": "Unassigned"})
    return document_text(doc)
