"""Robots as data: ``schema/robots/<name>.toml`` (links, joints, limits, every assumed number)
rendered as a URDF, loaded with Pinocchio. H7 is the default robot (see schema/robots/README.md).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from pipeline.body.human import load_urdf
from pipeline.io import resources, timing

ROBOTS = resources.schema_path("robots")
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def load_params(name_or_path: str | Path = "h7") -> dict:
    p = Path(name_or_path)
    p = p if p.suffix == ".toml" else ROBOTS / f"{name_or_path}.toml"
    return resources.read_toml(p)


def _sides(text: str) -> list[tuple[str, float]]:
    """(name, y sign) per side: a {s} template gives l (+y) and r (-y)."""
    return [(text.replace("{s}", s), sign) for s, sign in (("l", 1.0), ("r", -1.0))] if "{s}" in text else [(text, 1.0)]


def _box_inertia(mass: float, size) -> tuple:
    x, y, z = size
    return mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12


def _v(v) -> str:
    return " ".join(f"{x + 0.0:.9g}" for x in v)


def urdf(params: dict) -> str:
    """The URDF of a robot's parameters (the floating base implicit: load with a free flyer)."""
    robot = ET.Element("robot", name=params["robot"]["name"])
    for name, mass, com, size in params["links"]:
        for lname, sign in _sides(name):
            el = ET.SubElement(robot, "link", name=lname)
            inert = ET.SubElement(el, "inertial")
            ET.SubElement(inert, "origin", xyz=_v([com[0], sign * com[1], com[2]]), rpy="0 0 0")
            ET.SubElement(inert, "mass", value=f"{mass:.9g}")
            ixx, iyy, izz = _box_inertia(mass, size)
            ET.SubElement(inert, "inertia", ixx=f"{ixx:.9g}", ixy="0", ixz="0", iyy=f"{iyy:.9g}", iyz="0",
                          izz=f"{izz:.9g}")
    children = params.get("children", {})
    for name, parent, xyz, axis, lo, hi, vel, effort in params["joints"]:
        child = children.get(name, f"{name}_link")
        for (jname, sign), (pname, _), (cname, _) in zip(_sides(name), _sides(parent) * 2, _sides(child) * 2):
            # mirroring y keeps the axes and flips the sense of rotations about x and z
            lower, upper = (lo, hi) if sign > 0 or axis == "y" else (-hi, -lo)
            el = ET.SubElement(robot, "joint", name=jname, type="revolute")
            ET.SubElement(el, "parent", link=pname)
            ET.SubElement(el, "child", link=cname)
            ET.SubElement(el, "origin", xyz=_v([xyz[0], sign * xyz[1], xyz[2]]), rpy="0 0 0")
            ET.SubElement(el, "axis", xyz=_v(AXES[axis]))
            ET.SubElement(el, "limit", lower=f"{np.radians(lower):.9g}", upper=f"{np.radians(upper):.9g}",
                          velocity=f"{vel:.9g}", effort=f"{effort:.9g}")
    for name, link, xyz in params.get("frames", []):
        for (fname, sign), (lname, _) in zip(_sides(name), _sides(link) * 2):
            ET.SubElement(robot, "link", name=fname)
            el = ET.SubElement(robot, "joint", name=f"{fname}_fixed", type="fixed")
            ET.SubElement(el, "parent", link=lname)
            ET.SubElement(el, "child", link=fname)
            ET.SubElement(el, "origin", xyz=_v([xyz[0], sign * xyz[1], xyz[2]]), rpy="0 0 0")
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


@timing.timed("model")
def load(name_or_path: str | Path = "h7"):
    """(Pinocchio model with a free-flyer root, parameters) of a robot by name or .toml path."""
    params = load_params(name_or_path)
    model = load_urdf(urdf(params))
    model.name = params["robot"]["name"]
    return model, params


def assumptions_markdown(params: dict) -> str:
    """The README's table of a robot's joints: parent, origin, axis, range, velocity and effort."""
    lines = ["| joint | parent link | origin xyz, m (left) | axis | range, deg (left) | velocity, rad/s | effort, N m |",
             "|---|---|---|---|---|---|---|"]
    for name, parent, xyz, axis, lo, hi, vel, effort in params["joints"]:
        lines.append(f"| `{name}` | `{parent}` | {_v(xyz)} | {axis} | {lo:g} to {hi:g} | {vel:g} | {effort:g} |")
    lines += ["", "| link | mass, kg | CoM xyz, m (left) | inertia box xyz, m |", "|---|---|---|---|"]
    for name, mass, com, size in params["links"]:
        lines.append(f"| `{name}` | {mass:g} | {_v(com)} | {_v(size)} |")
    return "\n".join(lines)
