"""An OpenSim 4 model file (``.osim``) as numbers: each body's mass and centre of mass, each
joint's centre in its parent and child bodies with every coordinate at zero, each marker's
place on its body.

A CustomJoint's translations are functions of its coordinates (gait2354's knee: a SimmSpline of
the knee angle, times the scale factor OpenSim's ScaleTool applied), so they are evaluated at
zero: the straight-legged model. Frames are OpenSim's own (y-up bodies); nothing is rotated.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
from scipy.linalg import solve_banded
from scipy.spatial.transform import Rotation

from pipeline.io.opensim_files import OpenSimFileError


def _numbers(text: str | None) -> np.ndarray:
    return np.array((text or "").split(), float)


def _vector(el: ET.Element | None, tag: str) -> np.ndarray:
    v = _numbers(el.findtext(tag)) if el is not None else np.zeros(0)
    return v if v.shape == (3,) else np.zeros(3)


def fmm_spline(x: np.ndarray, y: np.ndarray, at: float) -> float:
    """A SimmSpline's value: the cubic spline through ``(x, y)`` whose third derivative at each
    end is that of the cubic through the four points there (Forsythe, Malcolm & Moler 1977,
    *Computer Methods for Mathematical Computations*, ``spline``); three points give the
    parabola, two the line. Outside the knots it continues along its end slope.

    Parameters
    ----------
    x : numpy.ndarray
        Knots, strictly increasing, shape (n,), n >= 2.
    y : numpy.ndarray
        Values at the knots, shape (n,).
    at : float
        Where the spline is evaluated.

    Returns
    -------
    float
        The spline's value at ``at``.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = len(x)
    if n < 2 or len(y) != n or not np.all(np.diff(x) > 0):
        raise ValueError("a spline needs two or more strictly increasing knots, one value each")
    h = np.diff(x)
    slope = np.diff(y) / h
    if n == 2:
        m = np.zeros(2)
    else:
        # second derivatives m: the interior rows are the usual continuity of the first derivative
        ab = np.zeros((3, n))
        rhs = np.zeros(n)
        ab[0, 2:] = h[1:]
        ab[1, 1:-1] = 2.0 * (h[:-1] + h[1:])
        ab[2, :-2] = h[:-1]
        rhs[1:-1] = 6.0 * np.diff(slope)
        # the ends: (m1 - m0) / h0 = s''' of the cubic through the end points (0 for a parabola)
        third = lambda i: 6.0 * _divided_difference(x[i:i + 4], y[i:i + 4]) if n >= 4 else 0.0  # noqa: E731
        ab[1, 0], ab[0, 1], rhs[0] = -1.0, 1.0, h[0] * third(0)
        ab[1, -1], ab[2, -2], rhs[-1] = 1.0, -1.0, h[-1] * third(n - 4)
        m = solve_banded((1, 1), ab, rhs)
    if at <= x[0] or at >= x[-1]:
        i, sign = (0, 1.0) if at <= x[0] else (n - 2, -1.0)
        end = x[0] if at <= x[0] else x[-1]
        # the end slope: the first interval's derivative at its left end, the last's at its right
        d = slope[i] - sign * h[i] * (m[i + (sign < 0)] / 3.0 + m[i + (sign > 0)] / 6.0)
        return float((y[0] if at <= x[0] else y[-1]) + d * (at - end))
    i = int(np.searchsorted(x, at, side="right") - 1)
    t, u = at - x[i], x[i + 1] - at
    return float((m[i] * u ** 3 + m[i + 1] * t ** 3) / (6.0 * h[i])
                 + (y[i] / h[i] - m[i] * h[i] / 6.0) * u + (y[i + 1] / h[i] - m[i + 1] * h[i] / 6.0) * t)


def _divided_difference(x: np.ndarray, y: np.ndarray) -> float:
    d = y.astype(float).copy()
    for k in range(1, len(x)):
        d[k:] = (d[k:] - d[k - 1:-1]) / (x[k:] - x[:-k])
    return float(d[-1])


def _at_zero(fn: ET.Element) -> float | None:
    """An OpenSim Function's value where its coordinate is zero; None for a kind not read
    (GCVSpline, a user's own), knots that do not increase, or a natural spline's beyond its
    knots."""
    kind = fn.tag
    if kind == "Constant":
        return float(_numbers(fn.findtext("value"))[0])
    if kind == "LinearFunction":
        return float(_numbers(fn.findtext("coefficients"))[1])
    if kind == "PolynomialFunction":
        return float(_numbers(fn.findtext("coefficients"))[-1])
    if kind in ("SimmSpline", "NaturalCubicSpline", "PiecewiseLinearFunction"):
        x, y = _numbers(fn.findtext("x")), _numbers(fn.findtext("y"))
        if len(x) < 2 or len(y) != len(x) or not np.all(np.diff(x) > 0):
            return None               # knots OpenSim would refuse too: that joint's centre is unknown
        if kind == "PiecewiseLinearFunction":
            # beyond the knots along the end segment, as OpenSim's does
            i = int(np.clip(np.searchsorted(x, 0.0) - 1, 0, len(x) - 2))
            return float(y[i] + (y[i + 1] - y[i]) * (0.0 - x[i]) / (x[i + 1] - x[i]))
        if kind == "NaturalCubicSpline":
            return float(_natural_spline(x, y, 0.0)) if x[0] <= 0.0 <= x[-1] else None
        return fmm_spline(x, y, 0.0)
    if kind == "MultiplierFunction":
        inner = next((c for c in fn.find("function") if isinstance(c.tag, str)), None) if fn.find("function") is not None else None
        value = _at_zero(inner) if inner is not None else None
        scale = _numbers(fn.findtext("scale"))
        return None if value is None else value * (float(scale[0]) if scale.size else 1.0)   # OpenSim's default
    return None


def _natural_spline(x: np.ndarray, y: np.ndarray, at: float) -> float:
    from scipy.interpolate import CubicSpline
    return float(CubicSpline(x, y, bc_type="natural", extrapolate=True)(at))


def _rotation(xyz: np.ndarray) -> np.ndarray:
    """An OpenSim frame's ``orientation`` (body-fixed x-y-z angles, rad) as a rotation matrix."""
    return Rotation.from_euler("XYZ", xyz).as_matrix()


def _translation_at_zero(joint: ET.Element) -> np.ndarray | None:
    st = joint.find("SpatialTransform")
    if st is None:
        return np.zeros(3)        # Pin, Ball, Universal, Weld...: no translation of their own
    t = np.zeros(3)
    for axis in st.findall("TransformAxis"):
        if not (axis.get("name") or "").startswith("translation"):
            continue
        fn = next((c for c in axis if c.tag not in ("coordinates", "axis") and isinstance(c.tag, str)), None)
        value = _at_zero(fn) if fn is not None else 0.0
        if value is None:
            return None
        t = t + value * _vector(axis, "axis")
    return t


def _body_of(path: str) -> str:
    return (path or "").strip().rstrip("/").rsplit("/", 1)[-1]


def _frame(joint: ET.Element, socket: str) -> tuple[str, np.ndarray, np.ndarray]:
    """The body a joint's parent or child frame is on, and the frame's translation and rotation
    in that body."""
    name = (joint.findtext(socket) or "").strip()
    frames = joint.find("frames")
    for f in frames if frames is not None else []:
        if f.get("name") == _body_of(name) and f.findtext("socket_parent") is not None:
            return (_body_of(f.findtext("socket_parent")), _vector(f, "translation"),
                    _rotation(_vector(f, "orientation")))
    return _body_of(name), np.zeros(3), np.eye(3)


def read_model(text: str, name: str) -> dict:
    """An ``.osim``'s bodies, joints and markers.

    Parameters
    ----------
    text : str
        The model file's text (OpenSim 4: a ``JointSet`` beside the ``BodySet``).
    name : str
        The file, for errors.

    Returns
    -------
    dict
        ``model`` (its name); ``bodies``: body -> ``{"mass_kg", "com_m"}`` (centre of mass in
        the body, m); ``joints``: joint -> ``{"parent", "child"`` (bodies), ``"in_parent_m"``
        (its centre in the parent body with every coordinate at zero; None where a translation
        is a function not read), ``"in_child_m"}``; ``markers``: marker -> ``{"body",
        "location_m"}``. Vectors are lists.

    Raises
    ------
    OpenSimFileError
        Not XML, no model, or an OpenSim 3 model (joints inside the bodies).
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise OpenSimFileError(f"{name}: not valid XML ({exc})") from None
    model = root if root.tag == "Model" else root.find("Model")
    if model is None:
        raise OpenSimFileError(f"{name}: no <Model> in it; not an OpenSim model")
    if model.find("JointSet") is None:
        raise OpenSimFileError(f"{name}: no <JointSet> beside its bodies (an OpenSim 3 model?); "
                               "open and save it in OpenSim 4 to have it read")
    try:
        return _numbers_of(model)
    except (ValueError, IndexError) as exc:        # a number that is not one, a function without its values
        raise OpenSimFileError(f"{name}: {exc}") from None


def _named(el: ET.Element, what: str) -> str:
    name = (el.get("name") or "").strip()
    if not name:
        raise ValueError(f"a <{el.tag}> of its {what} has no name")
    return name


def _finite(v: np.ndarray, what: str) -> list:
    if not np.isfinite(v).all():
        raise ValueError(f"{what} is not a finite number ({v.tolist()})")
    return v.tolist()


def _numbers_of(model: ET.Element) -> dict:
    bodies = {}
    for b in model.iterfind("BodySet/objects/Body"):
        name = _named(b, "BodySet")
        mass = _numbers(b.findtext("mass"))
        bodies[name] = {"mass_kg": _finite(mass[:1], f"body {name}'s mass")[0] if mass.size else 0.0,
                        "com_m": _finite(_vector(b, "mass_center"), f"body {name}'s mass_center")}
    joints = {}
    for j in model.find("JointSet").iterfind("objects/*"):
        name = _named(j, "JointSet")
        parent, p_t, p_r = _frame(j, "socket_parent_frame")
        child, c_t, _ = _frame(j, "socket_child_frame")
        t = _translation_at_zero(j)
        joints[name] = {"parent": parent, "child": child,
                        "in_parent_m": None if t is None else _finite(p_t + p_r @ t, f"joint {name}'s centre"),
                        "in_child_m": _finite(c_t, f"joint {name}'s child frame")}
    markers = {}
    for m in model.iterfind("MarkerSet/objects/Marker"):
        name = _named(m, "MarkerSet")
        markers[name] = {"body": _body_of(m.findtext("socket_parent_frame")),
                         "location_m": _finite(_vector(m, "location"), f"marker {name}'s location")}
    return {"model": model.get("name"), "bodies": bodies, "joints": joints, "markers": markers}
