"""Ingest throughput on the shared data, beside the c3d package's frame iterator and ezc3d.

Prints `bench: name = value unit` lines. Run with `make bench`.
"""
from __future__ import annotations

import sys
import tempfile
import time
import warnings
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
sys.path.insert(0, str(ROOT))

from pipeline.io.c3dfile import read_c3d, read_data_section  # noqa: E402
from pipeline.stages import ingest  # noqa: E402


def best_of(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def c3d_reader(path: Path):
    """The c3d package's own way to read a file: a Reader on it, then its frame iterator."""
    import c3d
    with open(path, "rb") as fh:
        r = c3d.Reader(fh)
        for _ in r.read_frames():
            pass


def c3d_data_section(path: Path) -> float:
    """Seconds the c3d package's frame iterator takes over the data section alone, doing what
    read_data_section does: decode points and residuals, analog values left unscaled."""
    import c3d
    with open(path, "rb") as fh:
        r = c3d.Reader(fh)
        t = time.perf_counter()
        for _ in r.read_frames(analog_transform=False):
            pass
        return time.perf_counter() - t


def main() -> int:
    if not SHARED.exists():
        print(f"bench: skipped, {SHARED} is absent")
        return 0
    import ezc3d
    warnings.simplefilter("ignore")
    # the comparison set: files that ours, the c3d package and ezc3d all read
    common = []
    for p in sorted(p for p in SHARED.rglob("*") if p.suffix.lower() == ".c3d"):
        try:
            f = read_c3d(p)
            c3d_reader(p)
            ezc3d.c3d(str(p))
        except Exception:  # noqa: BLE001 - a file one reader refuses is left out of the comparison
            continue
        common.append((p, f.layout))
    mb = sum(p.stat().st_size for p, _ in common) / 1e6
    frames = sum(layout["n_frames"] for _, layout in common)

    # whole files: header, parameters and data
    t_ours = best_of(lambda: [read_c3d(p) for p, _ in common])
    t_c3d = best_of(lambda: [c3d_reader(p) for p, _ in common], repeat=2)
    t_ez = best_of(lambda: [ezc3d.c3d(str(p)) for p, _ in common])
    # the data section alone, each timed directly (the c3d package parses the parameters for both)
    blobs = [(p.read_bytes(), layout) for p, layout in common]
    d_ours = best_of(lambda: [read_data_section(b, **layout) for b, layout in blobs])
    d_c3d = min(sum(c3d_data_section(p) for p, _ in common) for _ in range(3))

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        s = ingest.run(SHARED, Path(tmp) / "d")
        t_ing = time.perf_counter() - t0
        cap = pd.read_parquet(Path(tmp) / "d" / "tables" / "captures" / "captures.parquet")
    ing_mb = cap["size_bytes"].sum() / 1e6
    ing_frames = cap["frame_count"].sum()

    print(f"bench: files_compared = {len(common)} files ({mb:.1f} MB, {frames} frames)")
    print(f"bench: data_section_mb_per_s = {mb / d_ours:.1f} MB/s")
    print(f"bench: c3d_iterator_data_section_mb_per_s = {mb / d_c3d:.1f} MB/s")
    print(f"bench: ingest_vs_c3d_x = {d_c3d / d_ours:.1f} x")
    print(f"bench: read_mb_per_s = {mb / t_ours:.1f} MB/s")
    print(f"bench: read_frames_per_s = {frames / t_ours:.0f} frames/s")
    print(f"bench: c3d_iterator_mb_per_s = {mb / t_c3d:.1f} MB/s")
    print(f"bench: ezc3d_mb_per_s = {mb / t_ez:.1f} MB/s")
    print(f"bench: whole_file_read_vs_c3d_x = {t_c3d / t_ours:.1f} x")
    print(f"bench: read_vs_ezc3d_x = {t_ez / t_ours:.1f} x")
    print(f"bench: ingest_captures = {s['captures']} captures ({s['ok']} ok, {s['failed']} failed)")
    print(f"bench: ingest_mb_per_s = {ing_mb / t_ing:.1f} MB/s")
    print(f"bench: ingest_frames_per_s = {ing_frames / t_ing:.0f} frames/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
