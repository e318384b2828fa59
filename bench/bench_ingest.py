"""Ingest throughput on the shared data, beside the c3d package's frame iterator and ezc3d.

Prints `bench: name = value unit` lines. Run with `make bench`.
"""
from __future__ import annotations

import io
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
sys.path.insert(0, str(ROOT))

from pipeline import ingest  # noqa: E402
from pipeline.c3dfile import C3DError, read_c3d  # noqa: E402


def best_of(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def c3d_iterator(path: Path):
    """The c3d package's own way to read a file: Reader on the file, then its frame iterator."""
    import c3d
    with open(path, "rb") as fh:
        r = c3d.Reader(fh)
        for _ in r.read_frames():
            pass


def main() -> int:
    if not SHARED.exists():
        print(f"bench: skipped, {SHARED} is absent")
        return 0
    warnings.simplefilter("ignore")
    paths = sorted(p for p in SHARED.rglob("*") if p.suffix.lower() == ".c3d")
    readable = []
    for p in paths:
        try:
            f = read_c3d(p)
            readable.append((p, p.read_bytes(), f.n_frames))
        except C3DError:
            pass
    # the comparison set: files every reader reads
    common = []
    for p, blob, n in readable:
        try:
            c3d_iterator(p)
            import ezc3d
            ezc3d.c3d(str(p))
            common.append((p, blob, n))
        except Exception:  # noqa: BLE001
            continue
    mb = sum(len(b) for _, b, _ in common) / 1e6
    frames = sum(n for _, _, n in common)
    t_ours = best_of(lambda: [read_c3d(p) for p, _, _ in common])
    t_c3d = best_of(lambda: [c3d_iterator(p) for p, _, _ in common], repeat=2)
    import ezc3d
    t_ez = best_of(lambda: [ezc3d.c3d(str(p)) for p, _, _ in common])
    # header + parameter parsing is the c3d package's in both paths; the data section is the rest
    from pipeline.c3dfile import _Reader
    t_params = best_of(lambda: [_Reader(io.BytesIO(b)) for _, b, _ in common])
    data_ours = max(t_ours - t_params, 1e-9)
    data_c3d = max(t_c3d - t_params, 1e-9)

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        s = ingest.run(SHARED, Path(tmp) / "d")
        t_ing = time.perf_counter() - t0
    all_mb = sum(p.stat().st_size for p in SHARED.rglob("*") if p.suffix.lower() in (".c3d", ".trc")) / 1e6
    all_frames = sum(n for _, _, n in readable)

    print(f"bench: files_compared = {len(common)} files ({mb:.1f} MB, {frames} frames)")
    print(f"bench: read_mb_per_s = {mb / t_ours:.1f} MB/s")
    print(f"bench: read_frames_per_s = {frames / t_ours:.0f} frames/s")
    print(f"bench: c3d_iterator_mb_per_s = {mb / t_c3d:.1f} MB/s")
    print(f"bench: ezc3d_mb_per_s = {mb / t_ez:.1f} MB/s")
    print(f"bench: data_section_mb_per_s = {mb / data_ours:.1f} MB/s")
    print(f"bench: c3d_iterator_data_section_mb_per_s = {mb / data_c3d:.1f} MB/s")
    print(f"bench: ingest_vs_c3d_x = {data_c3d / data_ours:.1f} x")
    print(f"bench: whole_file_read_vs_c3d_x = {t_c3d / t_ours:.1f} x")
    print(f"bench: read_vs_ezc3d_x = {t_ez / t_ours:.1f} x")
    print(f"bench: ingest_captures = {s['captures']} captures ({s['ok']} ok, {s['failed']} failed)")
    print(f"bench: ingest_mb_per_s = {all_mb / t_ing:.1f} MB/s")
    print(f"bench: ingest_frames_per_s = {all_frames / t_ing:.0f} frames/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
