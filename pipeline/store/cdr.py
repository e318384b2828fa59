"""ROS 2 messages of a fixed layout encoded as CDR (little-endian XCDR1, OMG DDS-XTypes 7.4.3; the
encoding of ROS 2's rmw and of mcap-ros2-support), every frame of a walk at once.

A robot walk's per-frame messages (joint states, transforms, points) differ only in their
numbers: their strings, sequence lengths and so their padding are the same in every frame. A
``Layout`` lays one message out once (constants written into a template, numbers as columns)
and fills the columns for all frames with numpy, where an encoder that walks each message's
fields in Python costs about 1 s a walk (the /tf of 30 links, 300 frames). Alignment counts from
the end of the 4-byte encapsulation header, as CDR does.
"""
from __future__ import annotations

import struct

import numpy as np

HEADER = b"\x00\x01\x00\x00"          # encapsulation: CDR, little-endian, no options


class Layout:
    """One message's bytes for ``n`` frames: constants (strings, sequence lengths) and columns
    of numbers, in field order."""

    def __init__(self, n: int):
        self.n = n
        self.template = bytearray(HEADER)
        self.columns = []                 # (byte offset, (n, k) array of a fixed dtype)

    def _align(self, size: int) -> None:
        self.template += b"\0" * ((-(len(self.template) - len(HEADER))) % size)

    def uint32(self, value: int) -> Layout:
        """A constant uint32 (a sequence's length)."""
        self._align(4)
        self.template += struct.pack("<I", value)
        return self

    def string(self, text: str) -> Layout:
        """A constant string: its length with the terminating NUL, its UTF-8 bytes, the NUL."""
        data = text.encode()
        self.uint32(len(data) + 1)
        self.template += data + b"\0"
        return self

    def column(self, values, dtype: str) -> Layout:
        """Numbers that change with the frame: ``values`` (n,) or (n, k) of ``dtype`` (``<i4``,
        ``<u4``, ``<f8``), each element aligned to its size as CDR aligns a primitive."""
        v = np.ascontiguousarray(np.asarray(values, dtype=dtype).reshape(self.n, -1))
        self._align(v.itemsize)
        self.columns.append((len(self.template), v))
        self.template += b"\0" * (v.itemsize * v.shape[1])
        return self

    def stamp(self, ns: np.ndarray) -> Layout:
        """builtin_interfaces/Time of integer nanoseconds ``ns`` (n,): sec int32, nanosec uint32."""
        ns = np.asarray(ns, dtype=np.int64)
        return self.column(ns // 1_000_000_000, "<i4").column(ns % 1_000_000_000, "<u4")

    def messages(self) -> list[bytes]:
        """Each frame's encoded message."""
        size = len(self.template)
        buf = np.tile(np.frombuffer(bytes(self.template), dtype=np.uint8), (self.n, 1))
        for offset, v in self.columns:
            buf[:, offset:offset + v.itemsize * v.shape[1]] = v.view(np.uint8).reshape(self.n, -1)
        raw = buf.tobytes()
        return [raw[i * size:(i + 1) * size] for i in range(self.n)]
