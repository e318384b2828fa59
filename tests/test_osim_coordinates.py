"""pipeline/body/osim.py's coordinates without OpenSim: the pelvis residuals as the six pelvis
coordinates' generalised forces (tests/test_osim.py checks them against OpenSim's own tool)."""
import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from pipeline.body import osim
from pipeline.stages import export


def test_pelvis_moments_are_the_wrench_s_power_per_unit_speed_of_each_turn():
    """Each pelvis_r*_moment is d(work)/d(turn): the moment dotted with the angular velocity the
    turn alone gives the pelvis (central differences of scipy's intrinsic ZXY rotation, 1e-6 rad),
    at random turns and wrenches; each force column is the force's lab component."""
    rng = np.random.default_rng(3)
    n = 50
    turns = rng.uniform([-np.pi, -0.6, -0.6], [np.pi, 0.6, 0.6], (n, 3))
    coords = dict(zip(osim.PELVIS[3:], turns.T))
    F, M = rng.normal(0, 100, (n, 3)), rng.normal(0, 30, (n, 3))
    out = osim.pelvis_forces(coords, F, M)
    h = 1e-6
    for k, c in enumerate(osim.PELVIS[3:]):
        e = np.zeros(3)
        e[k] = h
        dR = (Rotation.from_euler("ZXY", turns + e).as_matrix() - Rotation.from_euler("ZXY", turns - e).as_matrix()) / (2 * h)
        W = dR @ np.swapaxes(Rotation.from_euler("ZXY", turns).as_matrix(), 1, 2)    # [w]x per unit turn
        w = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
        assert np.allclose(out[f"{c}_moment"], np.einsum("ni,ni->n", M, w), atol=1e-6)
    for k, c in enumerate(osim.PELVIS[:3]):
        assert np.array_equal(out[f"{c}_force"], F[:, k])
    assert len(out) == 6


def test_the_id_sto_s_pelvis_columns_take_the_measured_rows_at_the_pose_s_frames():
    """export.pelvis_columns: the as_measured rows only, at the pose's frames (a frame without a
    row is NaN, a load variant's row at the same frame is ignored); no columns without the table."""
    frames = np.array([1, 2, 3])
    coords = {"pelvis_rz": np.zeros(3), "pelvis_rx": np.zeros(3)}
    res = pd.DataFrame({"variant": ["as_measured", "as_measured", "load_back_10kg"], "frame": [1, 3, 2],
                        "fx_n": [1.0, 3.0, 99.0], "fy_n": 0.0, "fz_n": [10.0, 30.0, 99.0],
                        "mx_nm": [0.5, 0.7, 99.0], "my_nm": 0.0, "mz_nm": [2.0, 4.0, 99.0]})
    out = export.pelvis_columns(res, frames, coords)
    assert np.array_equal(out["pelvis_tx_force"], [1.0, np.nan, 3.0], equal_nan=True)
    assert np.array_equal(out["pelvis_tz_force"], [10.0, np.nan, 30.0], equal_nan=True)
    assert np.array_equal(out["pelvis_rz_moment"], [2.0, np.nan, 4.0], equal_nan=True)
    assert np.array_equal(out["pelvis_rx_moment"], [0.5, np.nan, 0.7], equal_nan=True)      # facing +x: lab x
    assert export.pelvis_columns(None, frames, coords) == {}
