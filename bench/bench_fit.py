"""Fit benchmarks: `bench: name = value unit` lines for the closing notes."""
import tempfile
from pathlib import Path

import numpy as np
from common import best_of

from pipeline.body import human, markersets
from pipeline.core import calibration, phantom
from pipeline.io.c3dfile import read_c3d
from pipeline.io.c3dtables import point_tables, subject_parameters
from pipeline.stages import fit

ROOT = Path(__file__).resolve().parents[1]


def main():
    f = read_c3d(ROOT / "raw" / "pycgm" / "subject01" / "Static_trial.c3d")
    markers, _ = point_tables(f, "x", [])
    row = subject_parameters(f)
    row["point_rate_hz"] = f.point_rate
    t, (cal, *_rest) = best_of(lambda: fit.fit_subject("s", row, markers, None, fit.FitOptions()))
    print(f"bench: fit_static_pycgm_ms = {t * 1000:.1f} ms  ({f.n_frames} frames, {len(f.point_labels)} points)")
    print(f"bench: fit_static_frames_per_s = {f.n_frames / t:.0f} frames/s")
    t, model = best_of(lambda: human.build_model(cal.body))
    print(f"bench: build_model_ms = {t * 1000:.2f} ms")
    t, _ = best_of(lambda: human.load_urdf(human.to_urdf(cal.body)))
    print(f"bench: urdf_write_and_load_ms = {t * 1000:.2f} ms")
    for s in "LR":
        ref = {"hip": "FEP", "knee": "FEO", "ankle": "TIO", "wrist": "RAO", "elbow": "HUO"}
        for j, lab in ref.items():
            i = f.point_labels.index(s + lab)
            v = np.where(f.residuals[:, i, None] >= 0, f.points[:, i] / 1000.0, np.nan)
            err = np.nanmedian(np.linalg.norm(cal.centres[f"{j}_{s.lower()}"] - v, axis=1))
            print(f"bench: jc_vs_vicon_{j}_{s.lower()}_mm = {err * 1000:.2f} mm")
    for side, key in (("left", "LLEGLENGTH"), ("right", "RLEGLENGTH")):
        print(f"bench: leg_length_vs_file_{side}_mm = "
              f"{(cal.leg_length_m[side] - f.params[('PROCESSING', key)].float_value / 1000) * 1000:.1f} mm")
    body = phantom.phantom_body(1.62, 58.0, "F")
    m = human.build_model(body)
    with tempfile.TemporaryDirectory() as tmp:
        Q = phantom.walking(m, body, 1000, 100.0)
        t, _ = best_of(lambda: phantom.write_c3d(Path(tmp) / "w.c3d", body, Q), n=2)
        print(f"bench: phantom_write_frames_per_s = {len(Q) / t:.0f} frames/s")
        ms = markersets.load("lyon_isb")["lyon_isb"]
        for noise in (0.0, 0.002):
            errs = []
            for seed in range(5):
                truth = phantom.write_c3d(Path(tmp) / "s.c3d", body, phantom.standing(m, body, 150), noise_m=noise,
                                          seed=seed)
                pts = truth["markers_m"] + np.random.default_rng(seed).normal(0, noise, truth["markers_m"].shape) \
                    if noise else truth["markers_m"]
                arrays = {lab: pts[:, k] for k, lab in enumerate(truth["labels"])}
                c = calibration.calibrate(arrays, ms, calibration.SubjectInfo(58.0, "F", 1.62), "p")
                errs.append(max(abs(s.length_m - body.segments[n].length_m) for n, s in c.body.segments.items()
                                if s.length_source == "markers"))
            print(f"bench: phantom_length_error_noise_{noise * 1000:.0f}mm = {max(errs) * 1000:.3f} mm "
                  "(worst segment measured from markers, 5 seeds)")


if __name__ == "__main__":
    main()
