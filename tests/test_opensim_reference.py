"""Ingest against OpenSim's own expected output of its C3D reader (samples/opensim/std_*).

Conventions found in those files: the .trc holds every 10th frame (Time = frame index / 250
Hz), markers in mm at 5 significant digits; the grfs .sto holds every 100th analog sample at
2 kHz, the ground reaction in the lab frame (N), the point is the centre of the plate's
working surface (mm) and the moment is about it (N mm); the cop .sto holds the force at the
centre of pressure (mm) and the free moment as its z component (N mm).
"""
import numpy as np
import pytest
from conftest import read_sto, shared_path

from pipeline.io import c3dtables
from pipeline.io.c3dfile import read_c3d

WALKS = ["walking2", "walking5"]


def _trc_table(path):
    lines = path.read_text().splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n.strip()]
    rows = [ln.split("\t") for ln in lines[6:] if ln.strip()]
    return names, rows


@pytest.mark.parametrize("walk", WALKS)
def test_markers_equal_opensim_trc(walk):
    c3d_path = shared_path("samples", "opensim", f"{walk}.c3d")
    names, rows = _trc_table(shared_path("samples", "opensim", f"std_{walk}_markers.trc"))
    f = read_c3d(c3d_path)
    markers, _ = c3dtables.point_tables(f, walk, [])
    pos = markers.set_index(["frame", "marker"])[["x_m", "y_m", "z_m"]]
    checked = 0
    for row in rows:
        frame = int(round(float(row[1]) * f.point_rate)) + 1
        for i, name in enumerate(names):
            ours = pos.loc[(frame, name)].to_numpy() * 1000.0
            for k in range(3):
                text = row[2 + 3 * i + k].strip()
                if text.lower() == "nan" or not text:
                    assert np.isnan(ours[k]), f"{walk} {name} frame {frame}: ours {ours[k]}, OpenSim NaN"
                    continue
                ref = float(text)
                # the .trc prints ~5 significant digits (0.001-0.01 mm): ours must agree to within
                # one unit of the last printed digit, which is all the file can say
                dec = len(text.split(".")[1]) if "." in text else 0
                assert abs(ours[k] - ref) <= 10.0 ** -dec + 1e-9, (walk, name, frame, ours[k], ref)
                checked += 1
    assert checked > 3000


@pytest.mark.parametrize("walk", WALKS)
def test_plate_wrench_equals_opensim_grfs(walk):
    f = read_c3d(shared_path("samples", "opensim", f"{walk}.c3d"))
    ref = read_sto(shared_path("samples", "opensim", f"std_{walk}_grfs.sto"))
    notes = []
    plates, fa, _ = c3dtables.plate_tables(f, walk, notes)
    assert not notes and plates["error"].isna().all()
    idx = np.round(ref["time"].to_numpy() * f.analog_rate).astype(int)
    for p in (1, 2):
        a = fa[fa.plate == p].set_index("sample").loc[idx]
        force = a[["fx_n", "fy_n", "fz_n"]].to_numpy()
        moment_nmm = a[["mx_nm", "my_nm", "mz_nm"]].to_numpy() * 1000.0
        np.testing.assert_allclose(force, ref[[f"f{p}_{k}" for k in (1, 2, 3)]].to_numpy(), atol=1e-6)
        np.testing.assert_allclose(moment_nmm, ref[[f"m{p}_{k}" for k in (1, 2, 3)]].to_numpy(), atol=1e-5)
        centre_mm = plates.loc[plates.plate == p, ["centre_x_m", "centre_y_m", "centre_z_m"]].to_numpy()[0] * 1000
        np.testing.assert_allclose(ref[[f"p{p}_{k}" for k in (1, 2, 3)]].to_numpy()[0], centre_mm, atol=1e-4)


@pytest.mark.parametrize("walk", WALKS)
def test_cop_and_free_moment_equal_opensim_where_loaded(walk):
    f = read_c3d(shared_path("samples", "opensim", f"{walk}.c3d"))
    ref = read_sto(shared_path("samples", "opensim", f"std_cop_{walk}_grfs.sto"))
    _, fa, _ = c3dtables.plate_tables(f, walk, [])
    idx = np.round(ref["time"].to_numpy() * f.analog_rate).astype(int)
    loaded_total = 0
    for p in (1, 2):
        a = fa[fa.plate == p].set_index("sample").loc[idx]
        loaded = np.abs(ref[f"f{p}_3"].to_numpy()) >= 20.0
        loaded_total += loaded.sum()
        assert np.array_equal(loaded, a["cop_x_m"].notna().to_numpy())
        cop_mm = a[["cop_x_m", "cop_y_m"]].to_numpy()[loaded] * 1000
        ref_cop = ref[[f"p{p}_1", f"p{p}_2"]].to_numpy()[loaded]
        assert np.max(np.abs(cop_mm - ref_cop)) < 1.0  # the bound; we see ~1e-7 mm
        np.testing.assert_allclose(cop_mm, ref_cop, atol=1e-5)
        np.testing.assert_allclose(a["free_moment_nm"].to_numpy()[loaded] * 1000, ref[f"m{p}_3"].to_numpy()[loaded],
                                   atol=1e-4)
    assert loaded_total > 20
