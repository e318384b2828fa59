"""OpenSim's text formats as captures: ``.trc`` markers, ``.mot``/``.sto`` ground reactions and
the ExternalLoads ``.xml`` that names their columns.

OpenSim's lab frame is y-up (x forward, z to the right); gaitware's is z-up. Coordinates are
rotated by +90 deg about x: (x, y, z)_OpenSim -> (x, -z, y), a proper rotation, so handedness
and the walking direction are kept.
"""
from __future__ import annotations

import posixpath
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from pipeline.io.units import length_factor

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class OpenSimFileError(ValueError):
    pass


@dataclass
class Trc:
    rate: float
    units: str
    labels: list[str]
    frames: np.ndarray     # (n,) frame numbers as written
    times: np.ndarray      # (n,) s
    xyz: np.ndarray        # (n, markers, 3) in file units and frame


def read_trc(path: Path) -> Trc:
    """Read a TRC marker file (PathFileType 4). Empty cells are NaN."""
    name = Path(path).name
    lines = Path(path).read_text(errors="replace").splitlines()
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise OpenSimFileError(f"{name}: not a TRC file (no PathFileType header)")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    meta = {k.strip(): v.strip() for k, v in zip(keys, vals)}
    try:
        rate = float(meta.get("DataRate") or meta["CameraRate"])
        n_markers = int(meta["NumMarkers"])
    except (KeyError, ValueError):
        raise OpenSimFileError(f"{name}: TRC header lacks DataRate/NumMarkers") from None
    labels = [s.strip() for s in lines[3].split("\t")[2:] if s.strip()]
    if len(labels) < n_markers:
        raise OpenSimFileError(f"{name}: header names {len(labels)} markers, NumMarkers says {n_markers}")
    labels = labels[:n_markers]
    rows = [ln for ln in lines[5:] if ln.strip()]
    width = 2 + 3 * n_markers
    data = np.full((len(rows), width), np.nan)
    for i, ln in enumerate(rows):
        cells = ln.split("\t")[:width]
        for j, c in enumerate(cells):
            c = c.strip()
            if c:
                try:
                    data[i, j] = float(c)
                except ValueError:
                    raise OpenSimFileError(f"{name}: line {i + 6}: '{c[:20]}' is not a number") from None
    if not len(rows):
        raise OpenSimFileError(f"{name}: no data rows")
    return Trc(rate=rate, units=meta.get("Units", "mm"), labels=labels, frames=data[:, 0],
               times=data[:, 1], xyz=data[:, 2:].reshape(len(rows), n_markers, 3))


def read_mot(path: Path) -> pd.DataFrame:
    """Read an OpenSim storage (.mot/.sto) file (``parse_storage``)."""
    return parse_storage(Path(path).read_text(errors="replace"), Path(path).name)


def parse_storage(text: str, name: str) -> pd.DataFrame:
    """An OpenSim storage's text (.mot/.sto, file ``name``): header up to ``endheader``, then a
    table; the header's ``inDegrees`` in ``attrs["in_degrees"]`` (True, False, None where unsaid)."""
    lines = text.splitlines()
    try:
        end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    except StopIteration:
        raise OpenSimFileError(f"{name}: no 'endheader' line") from None
    cols = lines[end + 1].split()
    body = [ln.split() for ln in lines[end + 2:] if ln.strip()]
    try:
        arr = np.array([[float(x) for x in r[:len(cols)]] for r in body])
    except ValueError:
        raise OpenSimFileError(f"{name}: non-numeric data after the header") from None
    if arr.ndim != 2 or arr.shape[1] != len(cols):
        raise OpenSimFileError(f"{name}: rows do not have {len(cols)} columns")
    df = pd.DataFrame(arr, columns=cols)
    flag = next((ln.split("=", 1)[1].strip().lower() for ln in lines[:end] if ln.strip().lower().startswith("indegrees=")),
                None)
    df.attrs["in_degrees"] = None if flag is None else flag == "yes"
    return df


def storage_outputs(mot: pd.DataFrame, cid: str, rate: float, n_frames: int, t0: float = 0.0) -> pd.DataFrame:
    """OpenSim's results (an inverse kinematics ``.mot``, an inverse dynamics ``.sto``) as
    ``model_outputs`` rows: one output ``opensim:<column>`` per column, its value in ``x``, at the
    capture's marker frames (frame 1 at ``t0``, s).

    A storage sampled at the capture's rate (OpenSim's IK) gives its rows at the frames of their
    times: a row more than a quarter of a frame from one, or past the capture's ``n_frames``, is
    left out, and a frame is taken once (files round their times). One resampled (its mean time
    step 1 % or more off the capture's: OpenSim's ID writes its own) is interpolated linearly at
    the frames inside its time span. Units by the column's name: ``*_moment`` N m (kind
    ``moment``), ``*_force`` N (``force``), a translation (``*_tx`` ...) m, else a rotation in deg
    (converted where the file says ``inDegrees=no``). OpenSimFileError without a ``time``
    column or with times not finite and increasing."""
    if "time" not in mot.columns:
        raise OpenSimFileError("no 'time' column")
    t = mot["time"].to_numpy(float)
    if not np.isfinite(t).all() or (np.diff(t) <= 0).any():
        raise OpenSimFileError("its times are not finite and increasing")
    at = (t - t0) * rate
    # the mean step: files round their times (gait2354's 60 Hz rows step 0.016 and 0.017 s)
    if len(t) > 1 and abs((t[-1] - t[0]) / (len(t) - 1) * rate - 1.0) > 0.01:
        frames = np.arange(max(1, int(np.ceil(at.min() - 1e-9)) + 1), min(n_frames, int(np.floor(at.max() + 1e-9)) + 1) + 1)
        value = lambda c: np.interp(frames - 1, at, mot[c].to_numpy(float))  # noqa: E731
    else:
        nearest = np.round(at).astype(np.int64) + 1
        keep = (np.abs(at - (nearest - 1)) < 0.25) & (nearest >= 1) & (nearest <= n_frames)
        keep &= ~pd.Series(np.where(keep, nearest, -1)).duplicated().to_numpy()
        frames = nearest[keep]
        value = lambda c: mot[c].to_numpy(float)[keep]  # noqa: E731
    frames = frames.astype(np.int32)
    radians = mot.attrs.get("in_degrees") is False
    rows = []
    for c in mot.columns[1:]:
        unit = ("N m" if c.endswith("_moment") else "N" if c.endswith("_force")
                else "m" if c.endswith(("_tx", "_ty", "_tz")) else "deg")
        v = value(c)
        rows.append(pd.DataFrame({"capture_id": cid, "frame": frames, "time_s": (frames - 1) / rate,
                                  "output": f"opensim:{c}",
                                  "kind": {"deg": "angle", "N m": "moment", "N": "force"}.get(unit, "scalar"),
                                  "x": np.degrees(v) if unit == "deg" and radians else v, "y": np.nan, "z": np.nan,
                                  "unit": unit}))
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()


def read_external_loads(path: Path) -> list[dict]:
    """ExternalForce entries: name, body, force/point/torque column prefixes."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise OpenSimFileError(f"{Path(path).name}: not valid XML ({exc})") from None
    out = []
    for ef in root.iter("ExternalForce"):
        get = lambda tag: (ef.findtext(tag) or "").strip()  # noqa: E731
        out.append({"name": ef.get("name", ""), "body": get("applied_to_body"),
                    "force": get("force_identifier"), "point": get("point_identifier"),
                    "torque": get("torque_identifier")})
    return out


def default_external_loads(columns: list[str]) -> list[dict]:
    """Guess ExternalForce entries from column names (``*ground_force_vx`` ...) without an xml."""
    out = []
    for c in columns:
        if c.endswith("ground_force_vx"):
            pre = c[: -len("ground_force_vx")]
            out.append({"name": pre or "plate", "body": "", "force": pre + "ground_force_v",
                        "point": pre + "ground_force_p", "torque": pre + "ground_torque_"})
    return out


def external_wrenches(mot: pd.DataFrame, loads: list[dict], name: str) -> list[dict]:
    """Per external force: time (s), force (N), cop (m), moment about the lab origin (N m),
    free moment (N m, vertical), all in gaitware's z-up frame."""
    R = Y_UP_TO_Z_UP
    if "time" not in mot.columns:
        raise OpenSimFileError(f"{name}: no 'time' column")
    out = []
    for ld in loads:
        cols = lambda pre: [pre + a for a in "xyz"]  # noqa: E731
        missing = [c for c in cols(ld["force"]) + cols(ld["point"]) if c not in mot.columns]
        if missing:
            raise OpenSimFileError(f"{name}: columns {missing[:3]} named by the ExternalLoads file are missing")
        f = mot[cols(ld["force"])].to_numpy() @ R.T
        p = mot[cols(ld["point"])].to_numpy() @ R.T
        tcols = cols(ld["torque"])
        t = mot[tcols].to_numpy() @ R.T if all(c in mot.columns for c in tcols) else np.zeros_like(f)
        out.append({"name": ld["name"], "body": ld["body"], "time": mot["time"].to_numpy(),
                    "force": f, "cop": p, "moment": np.cross(p, f) + t, "free_moment": t[:, 2]})
    return out


FOOT_BODIES = ("calcn", "talus", "toes", "foot", "hallux")    # OpenSim's gait models' foot bodies


def body_side(body: str) -> str | None:
    """The foot an OpenSim foot body is, by its name's side suffix or prefix (``calcn_r``,
    ``toes_l``, ``r_foot``): ``"left"``, ``"right"``, or None where the name does not say or
    the body is not a foot's (``hand_r``, ``femur_l``)."""
    name = (body or "").strip().lower()
    m = re.search(r"(?:^|[_.])([lr])(?:$|[_.])", name)
    if m is None or not any(f in name for f in FOOT_BODIES):
        return None
    return {"l": "left", "r": "right"}[m.group(1)]


def trc_markers_m(trc: Trc) -> np.ndarray:
    """Marker positions in metres, z-up."""
    return (trc.xyz * length_factor(trc.units)) @ Y_UP_TO_Z_UP.T


SETUP_TOOLS = ("ScaleTool", "InverseKinematicsTool", "InverseDynamicsTool")


def read_setup(text: str, name: str) -> dict | None:
    """What an OpenSim Scale, IK or ID setup says of its subject: ``tool`` (its element's tag),
    ``subject`` (a Scale or IK tool's name), ``marker_files`` (the TRC names it reads; for an ID setup, the walk it is of: its
    coordinates file's without ``_ik``, else the tool's name, as ``.trc``), for a ScaleTool
    ``mass_kg`` and ``height_m`` (OpenSim writes the height in mm; -1 or 0 is unset), for an
    InverseKinematicsTool ``marker_weights``: marker name -> its task's weight (0 where the task
    is not applied; a marker without a task is not fitted), None where it has no marker task in
    the file (a task set in a file of its own is not read), and for an InverseDynamicsTool
    ``id_results``: where it writes its generalised forces, and for a ScaleTool ``scaled_model``:
    the model it writes (its MarkerPlacer's, else its ModelScaler's ``output_model_file``, of
    the one that is applied), both relative to the setup's folder (``results_path``; None where
    that leaves the folder or nothing is written), and ``scaled_model_outside``: the model's path
    as the setup gives it where it leaves the folder, else None. None for other XML."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise OpenSimFileError(f"{name}: not valid XML ({exc})") from None
    tool = next((el for el in root.iter() if el.tag in SETUP_TOOLS), None)
    if tool is None:
        return None
    files = sorted({Path((el.text or "").strip()).name for el in tool.iter("marker_file")
                    if (el.text or "").strip() and (el.text or "").strip().lower() != "unassigned"})
    results = None
    if tool.tag == "InverseDynamicsTool":
        setting = lambda tag, default: (tool.findtext(tag) or "").strip() or default  # noqa: E731
        coords = PureWindowsPath(setting("coordinates_file", "unassigned")).name     # either separator
        walk = coords[:-len("_ik.mot")] if coords.endswith("_ik.mot") else PurePosixPath(coords).stem
        # the coordinates file says whose walk it is; the tool's name only where it does not
        if not walk or walk.lower() == "unassigned":
            walk = (tool.get("name") or "").strip()
        files = [walk + ".trc"] if walk else []
        results = results_path(setting("results_directory", "."), setting("output_gen_force_file", "inverse_dynamics.sto"))
    model = outside = None
    if tool.tag == "ScaleTool":
        for step in ("MarkerPlacer", "ModelScaler"):
            el = tool.find(step)
            out = (el.findtext("output_model_file") or "").strip() if el is not None else ""
            if el is not None and (el.findtext("apply") or "true").strip().lower() != "false" \
                    and out and out.lower() != "unassigned":
                where = PureWindowsPath(out.replace("/", "\\"))     # either separator; its folder kept
                model = results_path(str(where.parent), where.name)
                outside = None if model else out
                break
    num = lambda tag: _positive_number(tool.findtext(tag))  # noqa: E731
    height_mm = num("height")
    weights = None
    if tool.tag == "InverseKinematicsTool" and any(True for _ in tool.iter("IKMarkerTask")):
        weights = {}
        for task in tool.iter("IKMarkerTask"):
            w = _positive_number(task.findtext("weight"))
            applied = (task.findtext("apply") or "true").strip().lower() != "false"
            weights[(task.get("name") or "").strip()] = w if applied and w else 0.0
    # an ID tool is named for its walk (gait2354's "subject01_walk1"), not its subject
    subject = None if tool.tag == "InverseDynamicsTool" else (tool.get("name") or "").strip() or None
    return {"tool": tool.tag, "subject": subject, "marker_files": files,
            "mass_kg": num("mass") if tool.tag == "ScaleTool" else None,
            "height_m": height_mm / 1000.0 if tool.tag == "ScaleTool" and height_mm else None,
            "marker_weights": weights, "id_results": results, "scaled_model": model,
            "scaled_model_outside": outside}


def results_path(folder: str, name: str) -> str | None:
    """Where an OpenSim tool's results file lies relative to its setup's folder (POSIX). An
    absolute ``folder`` (a setup saved by the GUI: ``C:\\...\\Results``) is taken as the folder
    of that name beside the setup; None where the path leaves the setup's folder (``..``)."""
    parts = PureWindowsPath(folder.strip().replace("/", "\\"))
    if parts.anchor:
        parts = PureWindowsPath(parts.name)
    out = posixpath.normpath(posixpath.join(parts.as_posix(), PureWindowsPath(name.strip()).name))
    return None if out == ".." or out.startswith("../") else out


def _positive_number(text: str | None) -> float | None:
    try:
        v = float((text or "").strip())
    except ValueError:
        return None
    return v if np.isfinite(v) and v > 0 else None


def _rows(data: np.ndarray, na: str) -> list[str]:
    """Each row of ``data`` as tab-separated cells: each number in its shortest digits that read
    back as the same float (Arrow's cast, in C: five times Python's repr; ``0.00001`` where repr
    writes ``1e-05``), ``na`` where it is not finite."""
    data = np.asarray(data, float)
    n, m = data.shape
    flat = pa.array(data.ravel())
    cells = pc.if_else(pc.is_finite(flat), pc.cast(flat, pa.string()), na)
    rows = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * m), cells)
    return pc.binary_join(rows, "\t").to_pylist()


def trc_text(labels: list[str], times: np.ndarray, xyz_m: np.ndarray, rate_hz: float) -> str:
    """A TRC marker file (PathFileType 4, in m, OpenSim's y-up lab) of z-up positions in metres.

    ``xyz_m`` is (n, markers, 3), NaN where a marker is unseen (an empty cell). The inverse of
    ``trc_markers_m``: written and read back, the positions are the same floats."""
    n, m = xyz_m.shape[:2]
    # z-up -> y-up, v_y = R^T v_z: a permutation with one sign, so exact (metres, not mm: no rounding)
    y_up = np.asarray(xyz_m, float) @ Y_UP_TO_Z_UP
    head = ["PathFileType\t4\t(X/Y/Z)\tgaitware.trc",
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
            f"{rate_hz:g}\t{rate_hz:g}\t{n}\t{m}\tm\t{rate_hz:g}\t1\t{n}",
            "Frame#\tTime\t" + "\t\t\t".join(labels) + "\t\t",
            "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(m))]
    # empty cells where a marker is unseen, as OpenSim's TRC
    rows = [f"{i + 1}\t{r}" for i, r in enumerate(_rows(np.column_stack([times, y_up.reshape(n, -1)]), ""))]
    return "\n".join(head + [""] + rows) + "\n"


def mot_text(name: str, times: np.ndarray, columns: dict, in_degrees: bool) -> str:
    """An OpenSim storage file (.mot / .sto, version 1): ``columns`` name -> (n,) values (NaN
    written ``NaN``)."""
    names = ["time", *columns]
    head = [name, "version=1", f"nRows={len(times)}", f"nColumns={len(names)}",
            f"inDegrees={'yes' if in_degrees else 'no'}", "endheader", "\t".join(names)]
    data = np.column_stack([np.asarray(times, float)] + [np.asarray(v, float) for v in columns.values()])
    # NaN written as OpenSim writes it: a storage has no empty cells
    return "\n".join(head + _rows(data, "NaN")) + "\n"
