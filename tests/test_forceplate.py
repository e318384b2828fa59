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


WALK = "raw/pycgm/subject01/Movement_trial.c3d"   # the sample's walk: four type 2 plates, float storage


def _plate1(tmp_path, offset_n=0.0, factor=1.0, zero=None):
    """A copy of the sample's walk with plate 1's channels edited: ``offset_n`` added to its
    vertical force channel, every one of its six channels multiplied by ``factor``, and
    FORCE_PLATFORM:ZERO set to the frames ``zero``. Returns (copy, the original's plate 1 rows
    at the analog rate)."""
    import labs
    from conftest import ROOT
    src = ROOT / WALK
    f = read_c3d(src)
    chans = np.asarray(f.numbers("FORCE_PLATFORM", "CHANNEL")).reshape(-1, 6)[0].astype(int)
    scale = np.asarray(f.numbers("ANALOG", "SCALE")).ravel() * float(f.number("ANALOG", "GEN_SCALE", 1.0))
    path = labs.copy(src, tmp_path / "raw" / "lab" / "s1" / "walk.c3d")
    for c in chans:
        labs.add_to_channel(path, c, offset_n / scale[c - 1] if c == chans[2] else 0.0, factor)
    if zero is not None:
        labs.set_ints(path, "FORCE_PLATFORM", "ZERO", zero)
    orig = c3dtables.plate_tables(f, "x", [], zeroing="none", moving=True)[1]
    return path, orig[orig.plate == 1].reset_index(drop=True)


def _plate1_read(path, zeroing):
    notes = []
    plates, fp, _ = c3dtables.plate_tables(read_c3d(path), "x", notes, zeroing=zeroing, moving=True)
    return plates.set_index("plate").loc[1], fp[fp.plate == 1].reset_index(drop=True), notes


FRAME_SAMPLES = 9   # the walk's analog samples per frame (1080 Hz over 120 Hz)


@pytest.mark.parametrize("zeroing, zero, window", [
    ("file", (1, 10), slice(0, 10 * FRAME_SAMPLES)),      # FORCE_PLATFORM:ZERO's frames 1-10
    ("start", None, slice(0, 108)),                       # the first 0.1 s at 1080 Hz
])
def test_a_plate_is_zeroed_on_the_window_its_mode_names(tmp_path, zeroing, zero, window):
    """150 N added to plate 1's vertical channel: ``file`` (FORCE_PLATFORM:ZERO) and ``start``
    (the first 0.1 s) subtract every channel's mean over their window, so each force reads as the
    unedited file's less its own mean over that window, to the float32 storage's precision."""
    path, orig = _plate1(tmp_path, offset_n=150.0, zero=zero)
    plate, new, _ = _plate1_read(path, zeroing)
    assert plate.zeroing == zeroing
    for col in ("fx_n", "fy_n", "fz_n"):
        want = orig[col] - orig[col].iloc[window].mean()
        assert np.abs(new[col] - want).max() < 0.05, col
    assert new.fz_n.iloc[window].mean() == pytest.approx(0.0, abs=1e-3)


def test_zeroing_none_keeps_the_offset_and_file_without_a_zero_window_finds_its_quietest(tmp_path):
    """The same 150 N: ``none`` keeps it (the lab frame's fz reads 150 N less, sample for sample);
    ``file`` on a file whose FORCE_PLATFORM:ZERO asks nothing (1, 0) zeroes on the quietest
    unloaded window instead, and the heel strikes keep their size."""
    path, orig = _plate1(tmp_path, offset_n=150.0)
    plate, new, notes = _plate1_read(path, "none")
    assert plate.zeroing == "none" and plate.offset_removed_n == 0.0 and not notes
    assert np.abs(new.fz_n - (orig.fz_n - 150.0)).max() < 0.05
    plate, new, notes = _plate1_read(path, "file")
    assert plate.zeroing == "quietest" and any("zeroed on its quietest unloaded window" in n for n in notes)
    assert new.fz_n.max() == pytest.approx(orig.fz_n.max(), abs=10.0)


def test_a_zero_window_under_load_is_not_used(tmp_path):
    """FORCE_PLATFORM:ZERO naming the frames where a foot lands on plate 1: zeroing there would
    take part of the foot's weight off the whole trial. The window is refused with a note, the
    quietest unloaded window is used instead, and the stance keeps its load. (A window under a
    load that holds still is not seen from the window alone; see docs/methods/ingest.md.)"""
    _, orig = _plate1(tmp_path)
    stored = orig["sample"].to_numpy() // FRAME_SAMPLES + 1   # ZERO counts the stored frames from 1
    a = int(stored[np.flatnonzero(orig.fz_n.to_numpy() > 50.0)[0]]) - 2
    path, _ = _plate1(tmp_path, offset_n=150.0, zero=(a, a + 8))
    plate, new, notes = _plate1_read(path, "file")
    assert "plate 1: the baseline window is loaded; not zeroed" in notes
    assert plate.zeroing == "quietest"
    loaded = orig.fz_n > 500.0
    assert np.abs(new.fz_n[loaded] - orig.fz_n[loaded]).max() < 10.0   # the file's own 5.6 N level aside


def test_a_plate_wired_the_other_way_is_inverted_back(tmp_path):
    """Plate 1's six channels negated (the force on the plate, not the reaction on the foot):
    ingest inverts it with a note, and its force, CoP and free moment equal the unedited file's."""
    path, orig = _plate1(tmp_path, factor=-1.0)
    plate, new, notes = _plate1_read(path, "file")
    assert any(n.startswith("plate 1: the normal force points into the plate") for n in notes)
    assert (new.fz_n > 500).any() and np.abs(new.fz_n - orig.fz_n).max() < 0.05
    for col in ("fx_n", "fy_n", "free_moment_nm"):
        assert np.abs(new[col] - orig[col]).max() < 0.05, col
    both = orig.cop_x_m.notna()
    assert (new.cop_x_m.notna() == both).all()
    assert np.abs(new.cop_x_m[both] - orig.cop_x_m[both]).max() < 1e-3


def test_the_zeroing_option_reaches_the_tables_from_the_command_line(tmp_path):
    """``gaitware ingest --zeroing none`` on the walk with 150 N added: plates.zeroing says none
    and force_plates keeps the offset; the default run names the quietest window."""
    import subprocess
    import sys

    import pandas as pd
    path, orig = _plate1(tmp_path, offset_n=150.0)
    for mode, shift in (("none", 150.0), ("file", None)):
        derived = tmp_path / f"derived_{mode}"
        subprocess.run([sys.executable, "-m", "pipeline", "ingest", "--raw", str(tmp_path / "raw"),
                        "--derived", str(derived), "--zeroing", mode], check=True, capture_output=True)
        plates = pd.read_parquet(next((derived / "tables" / "plates").rglob("*.parquet"))).set_index("plate")
        fp = pd.read_parquet(next((derived / "tables" / "force_plates").rglob("*.parquet")))
        fz = fp[fp.plate == 1].fz_n.to_numpy()
        if shift is None:
            assert plates.loc[1, "zeroing"] == "quietest" and abs(np.median(fz - orig.fz_n)) < 10.0
        else:
            assert plates.loc[1, "zeroing"] == "none" and np.abs(fz - (orig.fz_n - shift)).max() < 0.05
