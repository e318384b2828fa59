"""OpenSim's text files as gaitware writes them (pipeline/io/opensim_files.py): every number
reads back as the same float, without OpenSim."""
import numpy as np

from pipeline.io import opensim_files

AWKWARD = [0.0, -0.0, 1.0, -1.0, 0.1, 1e-5, 1e-300, 5e-324, 1e22, 2.0 ** 53 + 2, np.nextafter(1.0, 2.0),
           np.finfo(float).max, -np.finfo(float).tiny, 123456.789e-3]


def test_every_float_reads_back_as_itself_and_the_non_finite_as_written(tmp_path):
    """A storage (.mot) of awkward and random floats, NaN and infinities, read back: the same
    floats bit for bit (the sign of zero too), NaN where not finite; a TRC's unseen cells empty."""
    rng = np.random.default_rng(11)
    values = np.concatenate([AWKWARD, rng.normal(0, 1, 200) * 10.0 ** rng.integers(-12, 12, 200)])
    data = np.stack([values, -values[::-1]], axis=1)
    data[3, 0], data[4, 1], data[5, 0] = np.nan, np.inf, -np.inf
    t = np.arange(len(data)) / 100.0
    text = opensim_files.mot_text("x", t, {"a": data[:, 0], "b": data[:, 1]}, in_degrees=False)
    back = opensim_files.parse_storage(text, "x.mot")
    want = np.where(np.isfinite(data), data, np.nan)
    assert np.array_equal(back["time"].to_numpy(), t)
    got = back[["a", "b"]].to_numpy()
    assert np.array_equal(got, want, equal_nan=True)
    assert np.array_equal(np.signbit(got[np.isfinite(want)]), np.signbit(want[np.isfinite(want)]))
    assert "\tNaN\t" in text or "\tNaN\n" in text
    xyz = rng.normal(0, 1, (3, 2, 3))
    xyz[1, 0] = np.nan
    trc = tmp_path / "w.trc"
    trc.write_text(opensim_files.trc_text(["A", "B"], np.arange(3) / 100.0, xyz, 100.0))
    row = trc.read_text().splitlines()[7]
    assert row.split("\t")[2:5] == ["", "", ""]
    assert np.array_equal(opensim_files.trc_markers_m(opensim_files.read_trc(trc)), xyz, equal_nan=True)
