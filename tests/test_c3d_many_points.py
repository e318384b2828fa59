"""More than 255 points: labels continue in POINT:LABELS2 (C3D guide 3.2). No shared file has
one, so one is written with the c3d package and read back by ours and by ezc3d."""
import numpy as np
import pytest

from pipeline.io.c3dfile import read_c3d

c3d = pytest.importorskip("c3d")


def _write(path, n_points=300, n_frames=20):
    w = c3d.Writer(point_rate=100.0, analog_rate=0.0, point_scale=-1.0)
    rng = np.random.default_rng(1)
    frames = []
    truth = rng.uniform(-1000, 1000, size=(n_frames, n_points, 3)).astype(np.float32)
    for i in range(n_frames):
        pts = np.zeros((n_points, 5), dtype=np.float32)
        pts[:, :3] = truth[i]
        frames.append((pts, np.zeros((0, 0), dtype=np.float32)))
    w.add_frames(frames)
    labels = [f"M{i:03d}" for i in range(n_points)]
    w.set_point_labels(labels[:255])
    extra = "".join(f"{lab:<4}" for lab in labels[255:])
    w.point_group.add_str("LABELS2", "more labels", extra, 4, n_points - 255)
    # the writer would make POINT:DESCRIPTIONS one entry per point, past a dimension's 255 limit
    w.point_group.add_str("DESCRIPTIONS", "", " " * 255, 1, 255)
    with open(path, "wb") as fh:
        w.write(fh)
    return labels, truth


def test_labels2_and_data(tmp_path):
    path = tmp_path / "many.c3d"
    labels, truth = _write(path)
    f = read_c3d(path)
    assert f.point_labels == labels
    np.testing.assert_allclose(f.points, truth, atol=1e-3)
    ezc3d = pytest.importorskip("ezc3d")
    e = ezc3d.c3d(str(path))
    assert list(e["parameters"]["POINT"]["LABELS"]["value"]) + list(e["parameters"]["POINT"]["LABELS2"]["value"]) == labels
    np.testing.assert_allclose(np.transpose(e["data"]["points"][:3], (2, 1, 0)), truth, atol=1e-3)
