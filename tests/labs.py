"""Copies of ../shared/data laid out as labs lay out their databases, for the tests that check
who each capture is of, which marker set it fits and what the body weighs (tests/test_labs.py).

Files are copied or edited in place byte for byte (labels renamed within their width, a
marker's samples overwritten, the subject's name blanked), so each copy is the real capture
but for the one thing a lab does differently; ``int_copies`` writes a capture again with the
``c3d`` package's writer as signed and unsigned 16-bit integers.
"""
from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np

from pipeline.io.c3dfile import read_c3d

PIG = "plugingait"


def _params(blob: bytes, every: bool = False) -> dict:
    """(group, parameter) -> (byte offset of its data, dims) of an Intel C3D's parameter section
    (``every``: a list of every occurrence, for files that store a parameter twice)."""
    start = (blob[0] - 1) * 512
    i, groups, out = start + 4, {}, {}
    while i < len(blob):
        n, gid = struct.unpack_from("<bb", blob, i)
        if n == 0:
            break
        name = blob[i + 2:i + 2 + abs(n)].decode("ascii", "replace").upper()
        at = i + 2 + abs(n)
        nxt = struct.unpack_from("<H", blob, at)[0]
        if gid < 0:
            groups[-gid] = name
        else:
            ndims = blob[at + 3]
            dims = list(blob[at + 4:at + 4 + ndims])
            out.setdefault((gid, name), []).append((at + 4 + ndims, dims))
        if nxt == 0:
            break
        i = at + nxt
    return {(groups.get(g, str(g)), n): (v if every else v[0]) for (g, n), v in out.items()}


def relabel(src: Path, dst: Path, mapping: dict, blank_name: bool = False) -> None:
    """Copy ``src`` to ``dst`` with point labels renamed (label -> new label, or a function of
    the label), SUBJECTS:NAMES blanked if asked."""
    blob = bytearray(Path(src).read_bytes())
    params = _params(bytes(blob))
    at, (width, count) = params[("POINT", "LABELS")][0], params[("POINT", "LABELS")][1][:2]
    for k in range(count):
        old = blob[at + k * width:at + (k + 1) * width].decode("ascii").strip()
        new = mapping(old) if callable(mapping) else mapping.get(old, old)
        if callable(mapping) and len(new) > width:
            new = old                        # a long model output keeps its label
        assert len(new) <= width, (new, width)
        blob[at + k * width:at + (k + 1) * width] = new.ljust(width).encode("ascii")
    if blank_name and ("SUBJECTS", "NAMES") in params:
        at, dims = params[("SUBJECTS", "NAMES")]
        blob[at:at + int(np.prod(dims))] = b" " * int(np.prod(dims))
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    Path(dst).write_bytes(bytes(blob))


def set_marker(path: Path, label: str, xyz_mm: np.ndarray) -> None:
    """Overwrite a marker's samples (frames, 3) in a float-stored C3D, in place."""
    f = read_c3d(path)
    lay = f.layout
    k = f.point_labels.index(label)
    words = 4 * lay["n_points"] + lay["n_analog_words"]
    blob = bytearray(Path(path).read_bytes())
    data = np.frombuffer(blob, dtype="<f4", count=lay["n_frames"] * words, offset=lay["offset"]).reshape(lay["n_frames"], words).copy()
    ok = np.isfinite(xyz_mm).all(axis=1)
    data[ok, 4 * k:4 * k + 3] = xyz_mm[ok]
    data[~ok, 4 * k + 3] = -1.0
    blob[lay["offset"]:lay["offset"] + data.nbytes] = data.tobytes()
    Path(path).write_bytes(bytes(blob))


def write_trc(path: Path, c3d_path: Path, labels: list[str], repeat: int = 1) -> None:
    """A TRC export of some of a capture's markers (``repeat`` times over, longer than the file)."""
    f = read_c3d(c3d_path)
    idx = [f.point_labels.index(lab) for lab in labels]
    X = np.tile(f.points[:, idx, :], (repeat, 1, 1))
    n = len(X)
    head = ["PathFileType\t4\t(X/Y/Z)\t" + Path(path).name,
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
            f"{f.point_rate:g}\t{f.point_rate:g}\t{n}\t{len(labels)}\tmm\t{f.point_rate:g}\t1\t{n}",
            "Frame#\tTime\t" + "\t\t\t".join(labels) + "\t\t\t",
            "\t\t" + "\t".join(f"{a}{i + 1}" for i in range(len(labels)) for a in "XYZ"), ""]
    # a TRC is y-up: (x, y, z)_lab -> (x, z, -y)
    rows = [f"{i + 1}\t{i / f.point_rate:.6f}\t" + "\t".join(f"{v:.3f}" for p in X[i] for v in (p[0], p[2], -p[1]))
            for i in range(n)]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(head + rows) + "\n")


def int_copies(src: Path, signed: Path, unsigned: Path) -> None:
    """``src`` written again by the ``c3d`` package's writer with 16-bit integer storage, its
    markers, force-plate channels and plate parameters: ``signed`` with ANALOG:FORMAT SIGNED
    and zero offsets; ``unsigned`` the same samples as ANALOG:FORMAT UNSIGNED words with an
    offset of 32768 (stored, as the C3D guide says, in the int16 OFFSET parameter, where it
    reads -32768)."""
    import c3d
    f = read_c3d(src)
    n, apf = f.n_frames, f.analog_per_frame
    channels = sorted({int(c) for c in np.asarray(f.numbers("FORCE_PLATFORM", "CHANNEL")).ravel() if c > 0})
    analog = f.analog[:, [c - 1 for c in channels]]
    scales = np.maximum(np.nanmax(np.abs(analog), axis=0), 1e-6) / 30000.0
    counts = np.rint(analog / scales).astype(np.int16)
    pts = np.nan_to_num(f.points, nan=0.0)
    point_scale = max(float(np.nanmax(np.abs(pts))) / 30000.0, 0.01)
    for path, fmt in ((signed, "SIGNED  "), (unsigned, "UNSIGNED")):
        w = c3d.Writer(point_rate=float(f.point_rate), analog_rate=float(f.analog_rate), point_scale=point_scale)
        frames = np.empty((n, 2), dtype=object)
        for i in range(n):
            p = np.zeros((pts.shape[1], 5), dtype=np.float32)
            p[:, :3] = pts[i]
            p[~np.isfinite(f.points[i]).all(axis=1), 3] = -1.0
            frames[i, 0] = p
            frames[i, 1] = counts[i * apf:(i + 1) * apf].T.astype(np.float32)   # counts: scale 1 at write
        w.add_frames(frames)
        w.set_point_labels([lab[:30] for lab in f.point_labels])
        w.set_analog_labels([f"ch{c}" for c in channels])
        w.set_analog_scales(np.ones(len(channels)))
        w.set_analog_offsets(np.zeros(len(channels), dtype=np.int16))
        w.set_analog_general_scale(1.0)
        w.analog_group.add_str("FORMAT", "", fmt, len(fmt))
        units = [f.analog_units[c - 1] or "N" for c in channels]
        w.analog_group.add_str("UNITS", "", "".join(f"{u[:4]:<4}" for u in units), 4, len(channels))
        fp = w.add_group(3, "FORCE_PLATFORM", "force plates")
        used = int(f.number("FORCE_PLATFORM", "USED"))
        remap = {c: i + 1 for i, c in enumerate(channels)}
        chan = np.asarray(f.numbers("FORCE_PLATFORM", "CHANNEL")).reshape(used, -1)
        fp.add("USED", "", 2, "<h", used)
        fp.add("TYPE", "", 2, "", np.asarray(f.numbers("FORCE_PLATFORM", "TYPE")).astype(np.int16).tobytes(), used)
        corners = np.asarray(f.numbers("FORCE_PLATFORM", "CORNERS")).reshape(used, 4, 3)
        fp.add("CORNERS", "", 4, "", corners.astype(np.float32).tobytes(), 3, 4, used)
        origin = np.asarray(f.numbers("FORCE_PLATFORM", "ORIGIN")).reshape(used, 3)
        fp.add("ORIGIN", "", 4, "", origin.astype(np.float32).tobytes(), 3, used)
        mapped = np.vectorize(lambda c: remap.get(int(c), 0))(chan).astype(np.int16)
        fp.add("CHANNEL", "", 2, "", mapped.tobytes(), mapped.shape[1], used)
        name = (f.strings("SUBJECTS", "NAMES") or [""])[0]
        if name:                                  # who it is of, as the export keeps it
            w.add_group(4, "SUBJECTS", "subjects").add_str("NAMES", "", name.ljust(32), 32, 1)
            w.add_group(5, "PROCESSING", "subject").add("Bodymass", "", 4, "<f", float(f.number("PROCESSING", "Bodymass")))
        with open(path, "wb") as fh:
            w.write(fh)
        # the analog scales the counts stand for, and for the unsigned copy its words and offsets
        blob = bytearray(Path(path).read_bytes())
        params = _params(bytes(blob))
        at, _ = params[("ANALOG", "SCALE")]
        blob[at:at + 4 * len(channels)] = scales.astype("<f4").tobytes()
        if fmt == "UNSIGNED":
            at, _ = params[("ANALOG", "OFFSET")]
            blob[at:at + 2 * len(channels)] = np.full(len(channels), 32768, "<u2").tobytes()
            g = read_c3d_layout(bytes(blob))
            words = 4 * g["n_points"] + g["n_analog_words"]
            data = np.frombuffer(blob, dtype="<u2", count=g["n_frames"] * words, offset=g["offset"]).reshape(g["n_frames"], words).copy()
            data[:, 4 * g["n_points"]:] += np.uint16(32768)
            blob[g["offset"]:g["offset"] + data.nbytes] = data.tobytes()
        Path(path).write_bytes(bytes(blob))


def read_c3d_layout(blob: bytes) -> dict:
    import tempfile
    with tempfile.NamedTemporaryFile(suffix=".c3d") as tmp:
        tmp.write(blob)
        tmp.flush()
        return read_c3d(tmp.name).layout


def copy(src: Path, dst: Path) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    return dst


def set_float(path: Path, group: str, name: str, value: float) -> None:
    """Overwrite a scalar float parameter (e.g. PROCESSING:Bodymass) in place."""
    blob = bytearray(Path(path).read_bytes())
    for at, _ in _params(bytes(blob), every=True)[(group, name.upper())]:
        blob[at:at + 4] = struct.pack("<f", value)
    Path(path).write_bytes(bytes(blob))


def sacrum_for_psis(src: Path, dst: Path) -> None:
    """``src`` with its two PSIS markers replaced by one SACR marker at their midpoint (Plug-in
    Gait's documented option): LPSI's samples become the midpoint and its label SACR; RPSI's
    label becomes one no marker set knows."""
    f = read_c3d(src)
    mid = 0.5 * (f.points[:, f.point_labels.index("LPSI")] + f.points[:, f.point_labels.index("RPSI")])
    relabel(src, dst, {"LPSI": "SACR", "RPSI": "XPS9"})
    set_marker(dst, "SACR", mid)


# who each layout's captures are of, as the files say (tests/test_labs.py checks the pipeline
# finds exactly this): subject_id -> (subject_name, the static's file, the marker set)
EXPECTED = {
    "study.P01": ("ANTO_M", "study/P01/Static/P01_01.c3d", "plugingait_fullbody"),
    "study.P02": ("BELT_C", "study/P02/Static/P02_01.c3d", "plugingait_fullbody"),
    "study.P03": ("PIG-KAD", "study/P03/Static/P03_01.c3d", "plugingait_lowerbody"),
    "vendor.samples.S02": ("S02", "vendor/samples/PiGKadMed_Calibration2.c3d", "cgm2"),
    "vendor.samples.noFlatFoot": ("noFlatFoot", "vendor/samples/PiG_Calibration3_noFF.c3d", "plugingait_lowerbody"),
    "vendor.samples.BTK-002": ("BTK-002", "vendor/samples/PiG_Calibration2-NoOption.c3d", "plugingait_fullbody"),
    "prefixed.BELT": ("BELT_C", "prefixed/BELT/BELT_static.c3d", "plugingait_fullbody"),
    "sacr.K01": ("PIG-KAD", "sacr/K01/K01_static.c3d", "plugingait_lowerbody"),
    "sacr.A01": ("ANTO_M", "sacr/A01/A01_static.c3d", "plugingait_fullbody"),
    "noheel.F01": ("PIG-KAD", "noheel/F01/F01_static.c3d", "plugingait_lowerbody"),
    "hh.H01": ("PIG-KAD", "hh/H01/H01_static.c3d", "helen_hayes"),
    "opensim.gait2354": ("subject01", "opensim/gait2354/subject01_static.trc", "gait2354"),
    "unsigned.U01": ("noFlatFoot", "unsigned/U01/U01_static.c3d", "plugingait_lowerbody"),
    "mass.M01": ("noFlatFoot", "mass/M01/M01_static.c3d", "plugingait_lowerbody"),
    "mapped.P07": ("P07", "mapped/2019_P07_static.c3d", "plugingait_lowerbody"),
}


def lay_out(root: Path, shared: Path) -> Path:
    """RAW under ``root``: copies of ``shared`` (../shared/data) laid out as labs keep them."""
    raw = root / "raw"
    pig = lambda name: shared / PIG / f"{name}.c3d"  # noqa: E731
    # subject / condition folders, with a stray TRC export of a static and of a walk
    for sub, static, walks in (("P01", "PiG_Calibration-FlatFoot-One", {"Straight/P01_06": "PiG_Motion-FlatFoot-One",
                                                                         "Turn/P01_09": "PiG_Motion-FlatFoot-Hole"}),
                               ("P02", "PiG_Calibration-FlatFoot-Full", {"Straight/P02_06": "PiG_Motion-FlatFoot-Full"}),
                               ("P03", "PiGKad_Calibration", {"Straight/P03_06": "PiGKad_Motion"})):
        copy(pig(static), raw / "study" / sub / "Static" / f"{sub}_01.c3d")
        for rel, name in walks.items():
            copy(pig(name), raw / "study" / sub / f"{rel}.c3d")
    # exports beside the captures: TRC files naming nobody, and another program's C3D outputs
    # that name the subject but keep a few markers (one in the Static folder, longer than the
    # static: the longest standing trial, were marker sets not asked)
    write_trc(raw / "study/P01/Static/P01_01_export.trc", pig("PiG_Calibration-FlatFoot-One"),
              ["LASI", "RASI", "LKNE", "RKNE", "LANK", "RANK"], repeat=3)
    write_trc(raw / "study/P02/Straight/P02_06_export.trc", pig("PiG_Motion-FlatFoot-Full"),
              ["LASI", "RASI", "LPSI", "RPSI", "LKNE", "RKNE", "LANK", "RANK"])
    keep = {"LASI", "RASI", "LPSI", "RPSI", "LKNE", "RKNE", "LANK", "RANK"}
    few = lambda lab: lab if lab in keep else "Z" + lab  # noqa: E731
    relabel(pig("PiG_Motion-FlatFoot-One"), raw / "study/P01/Static/P01_01_processed.c3d", few)
    relabel(pig("PiG_Motion-FlatFoot-Full"), raw / "study/P02/Straight/P02_06_processed.c3d", few)
    # a vendor's sample folder: several people in one folder
    for name in ("PiGKadMed_Calibration2", "PiGKadMed_Motion2", "PiG_Calibration3_noFF", "PiG_Motion3_noFF",
                 "PiG_Calibration2-NoOption"):
        copy(pig(name), raw / "vendor" / "samples" / f"{name}.c3d")
    # Vicon's subject prefix on every label, and no SUBJECTS:NAMES: the prefix names the subject
    for name, out in (("PiG_Calibration-FlatFoot-Full", "BELT_static"), ("PiG_Motion-FlatFoot-Full", "BELT_walk")):
        relabel(pig(name), raw / "prefixed" / "BELT" / f"{out}.c3d", lambda lab: "BELT_C:" + lab, blank_name=True)
    # SACR in place of LPSI/RPSI, lower and full body
    for sub, (static, walk) in (("K01", ("PiGKad_Calibration", "PiGKad_Motion")),
                                ("A01", ("PiG_Calibration-FlatFoot-One", "PiG_Motion-FlatFoot-One"))):
        sacrum_for_psis(pig(static), raw / "sacr" / sub / f"{sub}_static.c3d")
        sacrum_for_psis(pig(walk), raw / "sacr" / sub / f"{sub}_walk.c3d")
    # a lower-body walk without its heel markers (the static has them)
    copy(pig("PiGKad_Calibration"), raw / "noheel" / "F01" / "F01_static.c3d")
    relabel(pig("PiGKad_Motion"), raw / "noheel" / "F01" / "F01_walk.c3d", {"LHEE": "XHE1", "RHEE": "XHE2"})
    # Helen Hayes with a lab's own spellings, one of them only its markers.toml knows
    hh = {"LASI": "L.ASIS", "RASI": "R.ASIS", "SACR": "SACRUM", "LTHI": "L.Thigh.Wand", "RTHI": "R.Thigh.Wand",
          "LKNE": "L.Condyle", "RKNE": "R.Condyle", "LTIB": "L.Shank", "RTIB": "R.Shank", "LANK": "L.Malleolus",
          "RANK": "R.Malleolus", "LHEE": "L.Heel", "RHEE": "R.Heel", "LTOE": "L.Met", "RTOE": "R.Met"}
    for sub in ("H01", "H02"):
        for part in ("static", "walk"):
            src = raw / "sacr" / "K01" / f"K01_{part}.c3d"
            relabel(src, raw / "hh" / sub / f"{sub}_{part}.c3d", hh)
    (raw / "hh" / "H01" / "markers.toml").write_text('# this lab calls the lateral femoral condyle marker so\n'
                                                     '"L.Condyle" = "LKNE"\n"R.Condyle" = "RKNE"\n')
    # an OpenSim pipeline folder: TRC, GRF, ExternalLoads, setups (the Scale setup gives the mass)
    for p in (shared / "opensim-gait2354").iterdir():
        copy(p, raw / "opensim" / "gait2354" / p.name)
    # unsigned analog, written by the c3d package's writer from a real walk, beside its signed twin
    copy(pig("PiG_Calibration3_noFF"), raw / "unsigned" / "U01" / "U01_static.c3d")
    int_copies(pig("PiG_Motion3_noFF"), raw / "unsigned" / "U01" / "U01_walk_signed.c3d",
               raw / "unsigned" / "U01" / "U01_walk_unsigned.c3d")
    # PROCESSING:Bodymass 0 (a field left empty): the lab's gaitware.toml gives the mass
    for part, name in (("static", "PiG_Calibration3_noFF"), ("walk", "PiG_Motion3_noFF")):
        set_float(copy(pig(name), raw / "mass" / "M01" / f"M01_{part}.c3d"), "PROCESSING", "Bodymass", 0.0)
    (raw / "mass" / "gaitware.toml").write_text('[subjects.noFlatFoot]\nmass_kg = 74.0\n')
    # one folder of a study's files, their subject only in the file names: the lab's mapping says
    for part, name in (("static", "PiG_Calibration3_FF"), ("walk", "PiG_Motion3_FF")):
        relabel(pig(name), raw / "mapped" / f"2019_P07_{part}.c3d", {}, blank_name=True)
    (raw / "mapped" / "gaitware.toml").write_text('[files]\n"*_P07_*" = "P07"\n')
    return raw


def set_ints(path: Path, group: str, name: str, values) -> None:
    """Overwrite an int16 array parameter (e.g. FORCE_PLATFORM:ZERO) in place, element by element."""
    blob = bytearray(Path(path).read_bytes())
    for at, _ in _params(bytes(blob), every=True)[(group, name.upper())]:
        for k, v in enumerate(values):
            blob[at + 2 * k:at + 2 * k + 2] = struct.pack("<h", int(v))
    Path(path).write_bytes(bytes(blob))


def add_to_channel(path: Path, channel: int, value: float, factor: float = 1.0) -> None:
    """Multiply every sample of analog channel ``channel`` (1-based) of a float-stored C3D by
    ``factor`` and add ``value`` (stored units), in place: an offset the file does not zero, or
    (``factor=-1``) a plate wired with the opposite polarity."""
    f = read_c3d(path)
    lay = f.layout
    words = 4 * lay["n_points"] + lay["n_analog_words"]
    blob = bytearray(Path(path).read_bytes())
    data = np.frombuffer(blob, dtype="<f4", count=lay["n_frames"] * words, offset=lay["offset"]).reshape(lay["n_frames"], words).copy()
    n_ch = f.analog.shape[1]
    block = data[:, 4 * lay["n_points"]:].reshape(lay["n_frames"], -1, n_ch)
    block[:, :, channel - 1] = block[:, :, channel - 1] * factor + value
    data[:, 4 * lay["n_points"]:] = block.reshape(lay["n_frames"], -1)
    blob[lay["offset"]:lay["offset"] + data.nbytes] = data.tobytes()
    Path(path).write_bytes(bytes(blob))
