"""Read a C3D file: header and parameters through the ``c3d`` package, the data section
in one vectorised ``numpy`` read.

Reference: C3D.ORG, *The C3D File Format User Guide* (2008), chapters 2-4 (header,
parameter section, 3D point and analog data storage).

The ``c3d`` package is strict where real files are not. Two deviations are tolerated here
and recorded as warnings instead of losing the capture:

- a parameter stored twice in a group (Plug-in Gait's duplicated ``BODYMASS``): the first
  occurrence is kept;
- a header that disagrees with its parameters (rates, counts, scale): the header governs
  the data layout, the parameters the interpretation, as the C3D guide prescribes.
"""
from __future__ import annotations

import contextlib
import io
import os
import struct
import threading
import warnings
from dataclasses import dataclass, field

import c3d
import c3d.c3d as _c3d_impl
import numpy as np

from pipeline.io import timing

PROCESSOR_INTEL, PROCESSOR_DEC, PROCESSOR_MIPS = 84, 85, 86
MAX_POINTS = 65535


class C3DError(ValueError):
    """A C3D file that cannot be read; the message names the problem."""


@dataclass
class C3DFile:
    """The content of one C3D file, data scaled but in the file's own units."""

    path: str
    processor: str                 # INTEL | DEC | MIPS
    storage: str                   # int | float
    point_rate: float              # Hz
    analog_rate: float             # Hz (0 when no analog channels)
    first_frame: int               # C3D frame number of the first stored frame
    point_labels: list[str]
    point_units: str
    points: np.ndarray             # (frames, points, 3) float64, NaN where invalid
    residuals: np.ndarray          # (frames, points) float64, NaN where invalid
    analog_labels: list[str]
    analog_units: list[str]
    analog: np.ndarray             # (samples, channels) float64, scaled (offset, scale, gen_scale)
    analog_raw: np.ndarray         # (samples, channels) float64, unscaled as stored
    params: dict = field(repr=False, default_factory=dict)   # {(GROUP, NAME): c3d.Param}
    layout: dict = field(repr=False, default_factory=dict)   # read_data_section's arguments after the blob
    warnings: list[str] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return self.points.shape[0]

    @property
    def analog_per_frame(self) -> int:
        return self.analog.shape[0] // self.n_frames if self.n_frames else 0

    def param(self, group: str, name: str):
        return self.params.get((group.upper(), name.upper()))

    def strings(self, group: str, name: str) -> list[str]:
        """A string (array) parameter as a list of stripped strings; [] when absent."""
        p = self.param(group, name)
        if p is None or p.bytes_per_element != -1:
            return []
        dims = [int(d) for d in p.dimensions]
        raw = p.bytes or b""
        if not dims:
            return [_decode(raw)] if raw else []
        width, count = dims[0], int(np.prod(dims[1:])) if len(dims) > 1 else 1
        if width == 0 or count == 0:
            return []
        # slices of the raw bytes: the c3d package's per-element string_array is slow on label lists
        return [_decode(raw[i * width:(i + 1) * width]) for i in range(count)]

    def numbers(self, group: str, name: str) -> np.ndarray | None:
        """A numeric parameter as a float array in the c3d package's shape
        (dimensions reversed: C order); None when absent or not numeric."""
        p = self.param(group, name)
        if p is None or p.bytes_per_element == -1:
            return None
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # DEC floats convert through uint32 math
                if p.bytes_per_element == 4:
                    v = p.float_array if p.dimensions else np.array([p.float_value])
                elif p.bytes_per_element in (1, 2):
                    v = p.int_array if p.dimensions else np.array([p.int16_value if p.bytes_per_element == 2
                                                                    else p.int8_value])
                else:
                    return None
        except Exception:  # noqa: BLE001
            return None
        return np.asarray(v, dtype=np.float64)

    def number(self, group: str, name: str, default=None):
        v = self.numbers(group, name)
        if v is None or v.size == 0:
            return default
        return float(v.ravel()[0])


def _decode(b: bytes) -> str:
    try:
        return b.decode("utf-8").strip()
    except UnicodeDecodeError:
        return b.decode("latin-1").strip()


class _LenientGroup(_c3d_impl.Group):
    """A c3d Group that keeps the first of duplicated parameters instead of raising."""

    duplicates: list[str] = []

    def add_param(self, name, **kwargs):
        if name.upper() in self._params:
            _LenientGroup.duplicates.append(f"{self.name}:{name.upper()}")
            return
        super().add_param(name, **kwargs)


class _Reader(c3d.Reader):
    """c3d.Reader whose header/parameter consistency check reports instead of asserting."""

    def _check_metadata(self):
        h = self._header
        checks = [
            ("point count", h.point_count, self.point_used),
            ("frame rate", h.frame_rate, self.point_rate),
        ]
        for what, head, par in checks:
            if head != par:
                warnings.warn(f"header {what} {head} differs from its parameter {par}")


_PATCH_LOCK = threading.Lock()


@contextlib.contextmanager
def _lenient_groups():
    # The c3d reader creates groups through the module-level name; swapping it is the only
    # hook, so it is done under a lock and undone at once.
    with _PATCH_LOCK:
        original = _c3d_impl.Group
        _c3d_impl.Group = _LenientGroup
        _LenientGroup.duplicates = []
        try:
            yield _LenientGroup.duplicates
        finally:
            _c3d_impl.Group = original


def _dec_to_float(words: np.ndarray) -> np.ndarray:
    """DEC F-floating (as pairs of little-endian uint16) to float64, vectorised.

    A DEC single is 0.1f x 2^(e-128) with its 16-bit halves swapped relative to IEEE;
    after swapping, the IEEE reading of the same bits is exactly 4x the DEC value.
    """
    w = words.reshape(-1, 2).astype(np.uint32)
    bits = (w[:, 0] << 16) | w[:, 1]
    exp = (bits >> 23) & 0xFF
    top = exp == 255
    bits = np.where(top, bits & ~np.uint32(0x00800000), bits)  # e 255 -> 254, compensated below
    vals = bits.astype(np.uint32).view(np.float32).astype(np.float64) / 4.0
    vals[top] *= 2.0
    vals[exp == 0] = 0.0
    return vals


def _labels(r: C3DFile, group: str, base: str, count: int) -> list[str]:
    labels: list[str] = []
    names = [base] + [f"{base}{k}" for k in range(2, 100)]
    for name in names:
        if len(labels) >= count:
            break
        if r.param(group, name) is None:
            if name != base:
                break
            continue
        labels.extend(r.strings(group, name))
    labels = labels[:count]
    labels += [f"{group.lower()}_{i + 1}" for i in range(len(labels), count)]
    return labels


def _params_of(reader) -> dict:
    params = {}
    for gname, group in reader.group_items():
        if not isinstance(gname, str):
            continue
        for pname, p in group.param_items():
            params[(gname.upper(), pname.upper())] = p
    return params


@timing.timed("read")
def read_c3d(path: str | os.PathLike, max_bytes: int = 2 << 30) -> C3DFile:  # noqa: PLR0915 - the C3D header and parameter section, field by field
    """Read a C3D file completely.

    Parameters
    ----------
    path : file path.
    max_bytes : refuse files larger than this (memory bound), bytes.

    Returns
    -------
    C3DFile with points (file units), residuals, analog channels scaled by
    ``(raw - ANALOG:OFFSET) * ANALOG:SCALE * ANALOG:GEN_SCALE`` (C3D guide, ch. 4).

    Raises
    ------
    C3DError naming the file and what is wrong.
    """
    path = os.fspath(path)
    name = os.path.basename(path)
    size = os.path.getsize(path)
    if size > max_bytes:
        raise C3DError(f"{name}: file is {size} bytes, over the {max_bytes}-byte limit")
    if size < 1024:
        raise C3DError(f"{name}: file is {size} bytes, too short for a C3D header and parameter section")
    with open(path, "rb") as fh:
        blob = fh.read()
    if blob[1] != 0x50:
        raise C3DError(f"{name}: not a C3D file (byte 2 is {blob[1]}, the C3D key is 80)")
    param_block = blob[0]
    if param_block < 2 or (param_block - 1) * 512 + 4 > size:
        raise C3DError(f"{name}: header points to a parameter section at block {param_block}, outside the file")
    processor = blob[(param_block - 1) * 512 + 3]
    if processor not in (PROCESSOR_INTEL, PROCESSOR_DEC, PROCESSOR_MIPS):
        raise C3DError(f"{name}: unknown processor type {processor} in the parameter section (expected 84, 85 or 86)")

    caught: list[str] = []
    with warnings.catch_warnings(record=True) as wlist, _lenient_groups() as dups:
        warnings.simplefilter("always")
        try:
            reader = _Reader(io.BytesIO(blob))
        except C3DError:
            raise
        except struct.error:
            raise C3DError(f"{name}: the parameter section cannot be parsed: a parameter record is cut "
                           f"short (bad offsets or a missing length byte)") from None
        except Exception as exc:  # noqa: BLE001 - any parser failure is a bad file
            raise C3DError(f"{name}: the parameter section cannot be parsed ({type(exc).__name__}: {exc})") from None
        dup_list = list(dups)
    caught += [str(w.message) for w in wlist]
    if dup_list:
        caught.append("duplicated parameters kept at their first occurrence: " + ", ".join(sorted(set(dup_list))))

    h = reader.header
    proc = {PROCESSOR_INTEL: "INTEL", PROCESSOR_DEC: "DEC", PROCESSOR_MIPS: "MIPS"}[processor]
    out = C3DFile(path=path, processor=proc, storage="float", point_rate=0.0, analog_rate=0.0,
                  first_frame=1, point_labels=[], point_units="mm", points=np.zeros((0, 0, 3)),
                  residuals=np.zeros((0, 0)), analog_labels=[], analog_units=[],
                  analog=np.zeros((0, 0)), analog_raw=np.zeros((0, 0)), params=_params_of(reader),
                  warnings=caught)

    # Layout from the header, interpretation from the parameters (C3D guide, 2.2).
    n_points = int(h.point_count)
    n_analog_words = int(h.analog_count)
    scale = out.number("POINT", "SCALE", default=float(h.scale_factor))
    if not np.isfinite(scale) or scale == 0:
        scale = float(h.scale_factor)
    if not np.isfinite(scale):
        raise C3DError(f"{name}: POINT:SCALE is not a number")
    out.storage = "float" if scale < 0 else "int"
    out.point_rate = float(out.number("POINT", "RATE", default=float(h.frame_rate)) or h.frame_rate)
    if not np.isfinite(out.point_rate) or out.point_rate <= 0:
        out.point_rate = float(h.frame_rate)
    if not np.isfinite(out.point_rate) or out.point_rate <= 0 or out.point_rate > 1e6:
        raise C3DError(f"{name}: point rate {out.point_rate} Hz is not a usable rate")
    try:
        first = int(reader.first_frame)
        last = int(reader.last_frame)
    except Exception:  # noqa: BLE001
        first, last = int(h.first_frame), int(h.last_frame)
    if last < first:
        first, last = int(h.first_frame), int(h.last_frame)
    n_frames = last - first + 1
    out.first_frame = first

    apf = int(h.analog_per_frame)
    n_channels = 0
    used = out.number("ANALOG", "USED")
    if n_analog_words > 0 and apf > 0 and n_analog_words % apf and used and int(used) == n_analog_words:
        # some writers (The MotionMonitor) store the channel count where the guide wants words
        caught.append(f"header analog count {n_analog_words} is the channel count; "
                      f"{n_analog_words * apf} analog values per frame read")
        n_analog_words *= apf
    if n_analog_words > 0 and apf > 0:
        if n_analog_words % apf:
            raise C3DError(f"{name}: {n_analog_words} analog values per frame is not a multiple of "
                           f"{apf} samples per frame")
        n_channels = n_analog_words // apf
        if used is not None and int(used) != n_channels:
            caught.append(f"ANALOG:USED is {int(used)} but the header lays out {n_channels} channels; "
                          f"the header is followed")
    elif n_analog_words > 0:
        caught.append("the header declares analog values but 0 samples per frame; analog data ignored")
        n_analog_words = 0
    out.analog_rate = float(out.point_rate * apf) if n_channels else 0.0

    word = 2 if out.storage == "int" else 4
    frame_words = 4 * n_points + n_analog_words
    data_block = int(h.data_block)
    start = out.number("POINT", "DATA_START")
    if data_block < 2 and start:
        data_block = int(start)
    offset = (data_block - 1) * 512
    if data_block < 2 or offset > size:
        raise C3DError(f"{name}: header points to a data section at block {data_block}, outside the file")
    if frame_words == 0:
        raise C3DError(f"{name}: the file declares no points and no analog channels")
    if n_frames <= 0:
        raise C3DError(f"{name}: the file declares {n_frames} frames")
    fit = (size - offset) // (frame_words * word)
    if fit == n_frames - 1 and fit > 0:
        # unpadded files that count one frame too many: keep the complete frames
        caught.append(f"the data section ends inside frame {n_frames}; {fit} complete frames read")
        n_frames = fit
    if fit < n_frames:
        raise C3DError(f"{name}: truncated or corrupt: the header declares {n_frames} frames "
                       f"({n_frames * frame_words * word} bytes of data) but the data section holds "
                       f"{size - offset} bytes ({fit} frames)")
    # ANALOG:FORMAT UNSIGNED: integer samples are unsigned words, and the OFFSETs (an int16
    # parameter whatever the storage) "must be interpreted as an unsigned integer" (C3D.org, Notes
    # for programmers: integer analog data, 2): the float-stored files of the corpus carry such
    # offsets, which read -32750 for 32786 (ezc3d takes |offset|, 32750)
    unsigned = (out.strings("ANALOG", "FORMAT") or ["SIGNED"])[0].strip().upper() == "UNSIGNED"
    out.layout = {"offset": offset, "n_frames": n_frames, "n_points": n_points, "n_analog_words": n_analog_words,
                  "processor": processor, "scale": scale, "unsigned": unsigned and out.storage == "int"}
    out.points, out.residuals, analog_raw = read_data_section(blob, **out.layout)
    out.point_labels = _labels(out, "POINT", "LABELS", n_points)
    units = out.strings("POINT", "UNITS")
    out.point_units = (units[0] if units else "mm").lower() or "mm"

    if n_channels:
        a = analog_raw.reshape(n_frames * apf, n_channels)
        out.analog_raw = a
        gen = out.number("ANALOG", "GEN_SCALE", default=1.0)
        scales = _per_channel(out.numbers("ANALOG", "SCALE"), n_channels, 1.0, "ANALOG:SCALE", caught)
        offsets = _per_channel(out.numbers("ANALOG", "OFFSET"), n_channels, 0.0, "ANALOG:OFFSET", caught)
        offset_param = out.param("ANALOG", "OFFSET")
        if unsigned and offset_param is not None and offset_param.bytes_per_element == 2:
            offsets = np.where(offsets < 0, offsets + 65536.0, offsets)
        out.analog = (a - offsets) * scales * gen
        out.analog_labels = _labels(out, "ANALOG", "LABELS", n_channels)
        au = out.strings("ANALOG", "UNITS")
        out.analog_units = (au + [""] * n_channels)[:n_channels]
    else:
        out.analog = np.zeros((n_frames, 0))
        out.analog_raw = np.zeros((n_frames, 0))
    return out


def read_data_section(blob: bytes, offset: int, n_frames: int, n_points: int, n_analog_words: int,
                      processor: int, scale: float, unsigned: bool = False):
    """The 3D point and analog data of a C3D file, in one vectorised read (C3D guide ch. 4).

    Parameters: the file's bytes, the byte offset of the data section, frames, points and
    analog values per frame, the processor type (84 Intel, 85 DEC, 86 MIPS), POINT:SCALE
    (negative: float storage) and whether integer analog values are unsigned.

    Returns
    -------
    points (frames, points, 3) float64 in POINT:UNITS, NaN where invalid; residuals (frames,
    points) in the same unit, NaN where invalid; analog (frames, n_analog_words) float64 as
    stored (unscaled).
    """
    integer = scale >= 0
    word = 2 if integer else 4
    frame_words = 4 * n_points + n_analog_words
    buf = np.frombuffer(blob, dtype=np.uint8, count=n_frames * frame_words * word, offset=offset)
    # stay in the stored type (int16/float32) until the last step: half the memory traffic
    if integer:
        raw = buf.view(">i2" if processor == PROCESSOR_MIPS else "<i2").reshape(n_frames, frame_words)
    elif processor == PROCESSOR_DEC:
        raw = _dec_to_float(buf.view("<u2")).reshape(n_frames, frame_words)
    else:
        raw = buf.view(">f4" if processor == PROCESSOR_MIPS else "<f4").reshape(n_frames, frame_words)

    pts = raw[:, : 4 * n_points].reshape(n_frames, n_points, 4)
    xyz = pts[:, :, :3].astype(np.float64)
    fourth = pts[:, :, 3]
    with np.errstate(invalid="ignore"):
        if integer:
            xyz *= abs(scale)
            word4 = fourth.astype(np.int32)
        else:
            word4 = np.where(np.isfinite(fourth) & (np.abs(fourth) < 2**31), fourth, -1).astype(np.int32)
        # Residual word: high byte camera mask, low byte residual x |POINT:SCALE|; negative = invalid.
        invalid = word4 < 0
        resid = (word4 & 0xFF) * abs(scale)
    if not integer:
        invalid |= ~np.isfinite(xyz).all(axis=2)
    resid[invalid] = np.nan
    xyz[invalid] = np.nan
    analog = raw[:, 4 * n_points:]
    if unsigned:
        analog = analog.astype(np.uint16)  # int16 bits read as unsigned: -1 -> 65535
    return xyz, resid, analog.astype(np.float64)


def _per_channel(values, n, default, what, notes):
    if values is None or values.size == 0:
        if n:
            notes.append(f"{what} missing; {default} assumed for every channel")
        return np.full(n, default)
    v = values.ravel()
    if v.size < n:
        notes.append(f"{what} has {v.size} values for {n} channels; {default} assumed for the rest")
        v = np.concatenate([v, np.full(n - v.size, default)])
    v = v[:n].astype(np.float64)
    v[~np.isfinite(v)] = default
    return v
