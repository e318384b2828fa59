"""The same gait trial stored by every processor type and storage (C3D.ORG samples 01, 02)."""
import numpy as np
import pytest
from conftest import shared_path

from pipeline.io.c3dfile import read_c3d

GROUPS = {
    "sample_01": ["Eb015pi.c3d", "Eb015pr.c3d", "Eb015si.c3d", "Eb015sr.c3d", "Eb015vi.c3d", "Eb015vr.c3d"],
    "sample_02": ["pc_int.c3d", "pc_real.c3d", "dec_int.c3d", "dec_real.c3d", "sgi_int.c3d", "sgi_real.c3d"],
}


@pytest.mark.parametrize("sample", GROUPS)
def test_every_variant_reads_the_same_data(sample):
    files = [read_c3d(shared_path("formats", "c3d-org", sample, n)) for n in GROUPS[sample]]
    assert {f.processor for f in files} == {"INTEL", "DEC", "MIPS"}
    assert {f.storage for f in files} == {"int", "float"}
    ref = next(f for f in files if f.processor == "INTEL" and f.storage == "float")
    int_scale = max(abs(f.number("POINT", "SCALE")) for f in files if f.storage == "int")
    for f in files:
        assert f.point_labels == ref.point_labels and f.n_frames == ref.n_frames
        assert np.array_equal(np.isnan(f.points), np.isnan(ref.points))
        # integer files are quantised to POINT:SCALE (one step); float files agree to float32 precision
        tol = int_scale + 1e-3 if f.storage == "int" else 1e-3
        assert np.nanmax(np.abs(f.points - ref.points)) <= tol, (f.path, np.nanmax(np.abs(f.points - ref.points)))
        assert np.allclose(f.analog, ref.analog, atol=1e-6), f.path
    valid = ~np.isnan(ref.points)
    assert valid.mean() > 0.5 and np.nanmax(np.abs(ref.points)) > 100  # real data, in mm


def test_nonzero_first_frame_keeps_its_clock():
    f = read_c3d(shared_path("formats", "c3d-org", "sample_03", "gait-pig-nz.c3d"))
    assert f.first_frame > 1
    from pipeline.io import c3dtables
    markers, _ = c3dtables.point_tables(f, "nz", [])
    assert markers["frame"].min() == f.first_frame
    assert markers["time_s"].min() == pytest.approx((f.first_frame - 1) / f.point_rate)
