"""Force-plate types 1-4: analytic loads, C3D.ORG's sample_10 worked example, real files."""
import numpy as np
import pytest
from conftest import shared_path

from pipeline.io import c3dtables, forceplate
from pipeline.io.c3dfile import read_c3d


def _point_load(p_xy, f):
    """Channels of an ideal plate (surface centre at the origin) loaded by force f at p."""
    p = np.array([p_xy[0], p_xy[1], 0.0])
    return np.asarray(f, float), np.cross(p, f)


@pytest.mark.parametrize("ptype", [2, 4])
def test_type2_and_4_point_load_gives_its_cop(ptype):
    f = np.array([[12.0, -30.0, -700.0]])
    origin = np.array([0.001, -0.002, 0.04])  # transducer 40 mm below the surface
    _, m_c = _point_load((0.1, -0.05), f[0])
    m_o = m_c - np.cross(origin, f[0])  # what the transducer measures about its own origin
    wrench = np.hstack([f, m_o[None, :] * 1000.0])  # moments in N mm
    cal = None
    if ptype == 4:
        # a full, asymmetric matrix as FORCE_PLATFORM:CAL_MATRIX stores it: the channels hold its
        # inverse applied to the wrench, so only the right orientation gives the load back
        rng = np.random.default_rng(4)
        m = np.eye(6) + 0.05 * rng.standard_normal((6, 6))
        cal = forceplate.calibration_matrix(m[None], 0)
        wrench = wrench @ np.linalg.inv(cal).T
        assert not np.allclose(cal, cal.T)
    force, moment = forceplate.plate_wrench(ptype, wrench, origin, cal, length_scale=1e-3)
    cop, tz = forceplate.centre_of_pressure(force, moment)
    np.testing.assert_allclose(force, f, atol=1e-9)
    np.testing.assert_allclose(cop[0, :2], [0.1, -0.05], atol=1e-12)
    assert tz[0] == pytest.approx(0.0, abs=1e-9)


def test_type3_kistler_point_load():
    a, b, h = 0.12, 0.20, 0.05
    p = np.array([0.07, -0.03])
    fz = -800.0
    # distribute Fz on the four sensors at (+-a, +-b) so that its moment places it at p
    sensors = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])  # Kistler fz1..fz4 positions
    A = np.vstack([np.ones(4), sensors[:, 0], sensors[:, 1]])
    w = np.linalg.lstsq(A, np.array([1.0, p[0], p[1]]), rcond=None)[0]
    ch = np.array([[0.0, 0.0, 0.0, 0.0, *(fz * w)]])
    force, moment = forceplate.plate_wrench(3, ch, np.array([a, b, -h]))
    cop, _ = forceplate.centre_of_pressure(force, moment)
    assert force[0, 2] == pytest.approx(fz)
    np.testing.assert_allclose(cop[0, :2], p, atol=1e-12)


def test_type1_cop_channels():
    ch = np.array([[5.0, -3.0, -600.0, 100.0, -40.0, 2.0]])  # N, CoP in mm, Tz in N m
    force, moment = forceplate.plate_wrench(1, ch, np.zeros(3), length_scale=1.0, cop_scale=1e-3)
    cop, tz = forceplate.centre_of_pressure(force, moment)
    np.testing.assert_allclose(cop[0, :2], [0.1, -0.04], atol=1e-12)
    assert tz[0] == pytest.approx(2.0)


def test_unloaded_plate_has_no_cop():
    force = np.array([[0.0, 0.0, -5.0], [0.0, 0.0, -25.0]])
    cop, _ = forceplate.centre_of_pressure(force, np.zeros((2, 3)), fz_min=20.0)
    assert np.isnan(cop[0]).all() and np.isfinite(cop[1]).all()


def test_resampling_to_point_rate_is_centred():
    x = np.arange(40, dtype=float)[:, None]  # a ramp: a centred mean returns the sample itself
    np.testing.assert_allclose(forceplate.to_point_rate(x, 5)[1:-1, 0], x[5:-5:5, 0])


def test_sample10_type4_worked_example():
    """TYPE-4.xls: unscaled counts -> CAL_MATRIX -> forces/moments, both TYPE-2 and TYPE-4."""
    xlrd = pytest.importorskip("xlrd")
    book = xlrd.open_workbook(str(shared_path("formats", "c3d-org", "sample_10", "TYPE-4.xls")))
    calc, cal_sheet = book.sheet_by_index(0), book.sheet_by_index(1)
    scale2 = np.array([calc.cell_value(r, 13) for r in range(5, 11)])
    scale4 = np.array([calc.cell_value(r, 14) for r in range(5, 11)])
    offset = calc.cell_value(10, 4)
    cal = np.array([[cal_sheet.cell_value(r, c) for c in range(2, 8)] for r in range(24, 30)])
    rows = [r for r in range(23, calc.nrows) if isinstance(calc.cell_value(r, 0), float)]
    assert len(rows) >= 17
    raw = np.array([[calc.cell_value(r, c) for c in range(1, 7)] for r in rows])
    want4 = np.array([[calc.cell_value(r, c) for c in range(9, 15)] for r in rows])
    want2 = np.array([[calc.cell_value(r, c) for c in range(16, 22)] for r in rows])
    # the file stores the sheet's matrix as it is (but for one entry, Fz' -> Mz, whose sign
    # differs between the two), so calibration_matrix orients the file's matrix as the sheet does
    in_file = read_c3d(shared_path("formats", "c3d-org", "sample_10", "TYPE-4.C3D")).numbers("FORCE_PLATFORM",
                                                                                            "CAL_MATRIX")
    diff = np.abs(in_file.reshape(6, 6) - cal)
    diff[2, 5] = 0.0
    assert diff.max() < 1e-3
    f4, m4 = forceplate.plate_wrench(4, (raw - offset) * scale4, np.zeros(3),
                                     forceplate.calibration_matrix(cal[None], 0), length_scale=1.0)
    np.testing.assert_allclose(np.hstack([f4, m4]), want4, rtol=1e-9, atol=1e-9)
    f2, m2 = forceplate.plate_wrench(2, (raw - offset) * scale2, np.zeros(3), length_scale=1.0)
    np.testing.assert_allclose(np.hstack([f2, m2]), want2, rtol=1e-9, atol=1e-9)


def _type2_scale_over_type4_diagonal(pair):
    """Per plate, TYPE-2's ANALOG:SCALE over TYPE-4's scale x CAL_MATRIX diagonal (1 = same calibration)."""
    f2, f4 = (read_c3d(shared_path("formats", "c3d-org", "sample_10", n)) for n in pair)
    ch2 = f2.numbers("FORCE_PLATFORM", "CHANNEL").reshape(-1, 6).astype(int) - 1
    ch4 = f4.numbers("FORCE_PLATFORM", "CHANNEL").reshape(-1, 6).astype(int) - 1
    s2, s4 = f2.numbers("ANALOG", "SCALE"), f4.numbers("ANALOG", "SCALE")
    cal = f4.numbers("FORCE_PLATFORM", "CAL_MATRIX")
    return [s2[ch2[p]] / (s4[ch4[p]] * np.diag(forceplate.calibration_matrix(cal, p))) for p in range(len(ch2))]


def test_sample10_pairs_share_their_calibration():
    for ratio in _type2_scale_over_type4_diagonal(("TYPE-2a.c3d", "TYPE-4a.c3d")):
        np.testing.assert_allclose(ratio, 1.0, atol=0.002)
    # the Vicon pair does not: its TYPE-2 scales are 5 % (forces) to 25 % (moments) off the
    # TYPE-4 matrix diagonal, which is why its moments and CoP differ more below
    (ratio,) = _type2_scale_over_type4_diagonal(("TYPE-2.C3D", "TYPE-4.C3D"))
    assert np.abs(ratio[:3] - 1).max() < 0.06 and np.abs(ratio[3:] - 1).min() > 0.15


@pytest.mark.parametrize("pair,fz_rel,cop_m", [
    # same calibration in both files: only the matrix's cross-talk terms differ
    (("TYPE-2a.c3d", "TYPE-4a.c3d"), 0.005, 0.002),
    # different calibrations (see the test above): forces within 3 %, the CoP within 2.5 cm
    (("TYPE-2.C3D", "TYPE-4.C3D"), 0.03, 0.025),
])
def test_sample10_type2_and_type4_files_agree(pair, fz_rel, cop_m):
    """Each TYPE-2/TYPE-4 pair holds the same trial, described with the diagonal or the full matrix."""
    t2, t4 = (read_c3d(shared_path("formats", "c3d-org", "sample_10", n)) for n in pair)
    _, a2, _ = c3dtables.plate_tables(t2, "t2", [])
    _, a4, _ = c3dtables.plate_tables(t4, "t4", [])
    for p in sorted(set(a2.plate)):
        x2, x4 = a2[a2.plate == p].reset_index(), a4[a4.plate == p].reset_index()
        peak = x2["fz_n"].abs().max()
        assert 300 < peak < 1500  # one person's step
        assert np.nanmax(np.abs(x2["fz_n"] - x4["fz_n"])) < fz_rel * peak
        loaded = x2["cop_x_m"].notna() & x4["cop_x_m"].notna() & (x2["fz_n"].abs() > 0.3 * peak)
        assert loaded.sum() > 50
        assert np.max(np.hypot(x2.cop_x_m - x4.cop_x_m, x2.cop_y_m - x4.cop_y_m)[loaded]) < cop_m


@pytest.mark.parametrize("name,types", [("TYPE-2.C3D", [2]), ("TYPE-4.C3D", [4]), ("TYPE-3.c3d", [3, 3, 2, 2]),
                                        ("TYPE-2a.c3d", [2, 2]), ("TYPE-4a.c3d", [4, 4])])
def test_sample10_files_give_a_walking_load_on_the_plates(name, types):
    f = read_c3d(shared_path("formats", "c3d-org", "sample_10", name))
    plates, _, fp = c3dtables.plate_tables(f, name, [])
    assert plates["type"].tolist() == types and plates["error"].isna().all()
    for p, g in fp.groupby("plate"):
        row = plates[plates.plate == p].iloc[0]
        xs = [row[f"corner{i}_x_m"] for i in range(1, 5)]
        ys = [row[f"corner{i}_y_m"] for i in range(1, 5)]
        assert g["fz_n"].max() > 300, (name, p)  # a step of body weight scale, upward reaction
        loaded = g[g.fz_n > 100]
        # the CoP of a real step lies on the plate (5 mm slack for the plate's edge)
        assert loaded.cop_x_m.between(min(xs) - 0.005, max(xs) + 0.005).all(), (name, p)
        assert loaded.cop_y_m.between(min(ys) - 0.005, max(ys) + 0.005).all(), (name, p)


def test_type1_file():
    f = read_c3d(shared_path("formats", "c3d-org", "sample_28", "type1.C3D"))
    notes = []
    plates, _, fp = c3dtables.plate_tables(f, "t1", notes)
    assert plates["type"].tolist() == [1]
    # this lab is y-up (the corners span x-z); the reaction points up the y axis
    assert fp["fy_n"].max() > 300


def test_unsupported_plate_type_is_a_per_plate_error():
    f = read_c3d(shared_path("formats", "openma-other", "Gait 1.c3d"))
    notes = []
    plates, _, _ = c3dtables.plate_tables(f, "g", notes)
    assert plates["type"].tolist() == [5, 5]
    assert plates["error"].str.contains("type 5 is not supported").all()


def test_channel_past_the_last_is_a_per_plate_error():
    f = read_c3d(shared_path("formats", "openma-other", "shd01.c3d"))
    plates, _, fp = c3dtables.plate_tables(f, "s", [])
    bad = plates[plates.error.notna()]
    assert len(bad) >= 1 and bad.error.str.contains("past the").all()
    assert set(fp["plate"]) == set(plates[plates.error.isna()]["plate"])
