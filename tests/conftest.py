import os
from collections import Counter
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


def shared_path(*parts) -> Path:
    """A file or folder under ../shared/data; the test skips with the reason when absent, and
    fails where ``CI`` is set (CI always has the data beside its clone: its tests are evidence)."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        reason = f"real data not available: {p} is absent (see ../shared/data/README.md)"
        if os.environ.get("CI"):
            pytest.fail(f"{reason}; CI must have it beside the clone")
        pytest.skip(reason)
    return p


def read_sto(path: Path):
    import numpy as np
    import pandas as pd
    lines = path.read_text().splitlines()
    end = next(i for i, ln in enumerate(lines) if ln.strip() == "endheader")
    cols = lines[end + 1].split()
    data = np.array([[float(x) for x in ln.split()] for ln in lines[end + 2:] if ln.strip()])
    return pd.DataFrame(data, columns=cols)


def two_walks_raw(root: Path) -> Path:
    """A RAW folder under root: the sample's Plug-in Gait subject with its walk twice
    (Movement_trial and Movement_copy), for what needs two captures to tell apart or share out."""
    import shutil
    shutil.copytree(ROOT / "raw" / "pycgm", root / "raw" / "pycgm")
    sub = root / "raw" / "pycgm" / "subject01"
    shutil.copy(sub / "Movement_trial.c3d", sub / "Movement_copy.c3d")
    return root / "raw"


@pytest.fixture(scope="session")
def h7():
    """H7's biped (schema/robots/h7.toml)."""
    from pipeline.body import robots
    from pipeline.core import biped
    model, params = robots.load("h7")
    return biped.of_robot(model, params)


SAMPLE_LOADS = ("back=10kg",)    # the sample also carries a 10 kg bag: schema/queries/bag_loads.sql


@pytest.fixture(scope="session")
def sample_db(tmp_path_factory):
    """The shipped raw/ sample run once through every stage into a temporary DERIVED."""
    from pipeline.core import inverse_dynamics
    from pipeline.stages import dynamics, fit, gait, ingest, kinematics, retarget, simulate, stabilize, synthesize
    from pipeline.store import quality
    derived = tmp_path_factory.mktemp("derived")
    summary = ingest.run(ROOT / "raw", derived)
    fit.run(derived, raw=ROOT / "raw")
    kinematics.run(derived)
    gait.run(derived)
    dynamics.run(derived, inverse_dynamics.DynamicsOptions(loads=SAMPLE_LOADS))
    stabilize.run(derived)
    synthesize.run(derived, synthesize.default_specs(derived))
    retarget.run(derived)
    simulate.run(derived, simulate.SimulateOptions(strip=True, before=True))
    quality.refresh(derived)
    return derived, summary


def measure(raw: Path, derived: Path) -> None:
    """RAW through every stage that measures (ingest to dynamics), then capture_quality."""
    from pipeline.stages import dynamics, fit, gait, ingest, kinematics
    from pipeline.store import quality
    ingest.run(raw, derived)
    fit.run(derived, raw=raw)
    kinematics.run(derived)
    gait.run(derived)
    dynamics.run(derived)
    quality.refresh(derived)


@pytest.fixture(scope="session")
def lab(tmp_path_factory):
    """../shared/data laid out as labs keep their databases (tests/labs.py), measured once:
    (RAW, DERIVED, a connection to it)."""
    import labs

    from pipeline.store import catalog
    shared_path("plugingait")
    shared_path("opensim-gait2354")
    root = tmp_path_factory.mktemp("labs")
    raw = labs.lay_out(root, SHARED)
    derived = root / "derived"
    measure(raw, derived)
    con = catalog.connect(derived)
    yield raw, derived, con
    con.close()


def phantom_walk_lab(root: Path, rate: float = 100.0):
    """A fitted phantom (Plug-in Gait full body, 1.70 m, 68 kg) with a 330-frame walk, run
    through every stage with no filtering. Returns (model, true Q, write_c3d truth, DERIVED)."""
    from pipeline.body import human
    from pipeline.core import inverse_dynamics, joint_angles, phantom
    from pipeline.stages import dynamics, fit, gait, ingest, kinematics
    body = phantom.phantom_body(1.70, 68.0, "M", marker_set="plugingait_fullbody")
    model = human.build_model(body)
    subj = root / "raw" / "phantom" / "p1"
    subj.mkdir(parents=True)
    params = phantom.file_params(body, "plugingait_fullbody")
    phantom.write_c3d(subj / "static.c3d", body, phantom.standing(model, body, 60), rate, params=params)
    Q = phantom.walking(model, body, 330, rate)
    truth = phantom.write_c3d(subj / "walk.c3d", body, Q, rate, params=params)
    derived = root / "derived"
    ingest.run(root / "raw", derived)
    fit.run(derived, raw=root / "raw")
    kinematics.run(derived, joint_angles.KinematicsOptions(cutoff_hz=0.0))
    gait.run(derived)
    dynamics.run(derived, inverse_dynamics.DynamicsOptions(cutoff_hz=0.0))
    return model, Q, truth, derived


def plugingait_pairs() -> list[tuple[str, str]]:
    """Every Plug-in Gait motion trial of ../shared/data/plugingait/ with its calibration (the
    same name, Motion -> Calibration)."""
    folder = shared_path("plugingait")
    return [(m.replace("Motion", "Calibration"), m) for m in sorted(p.stem for p in folder.glob("*Motion*.c3d"))]


@pytest.fixture(scope="session")
def pig_results():
    """motion trial -> (model, marker set, its C3D, markers, model outputs, the kinematics
    stage's tables) for every Plug-in Gait motion trial, each fitted on its calibration as the fit
    stage does it (the foot-flat option where the calibration's name says so, the shoulders
    placed on the walk) and solved once for every test that needs it."""
    from pipeline.body import human
    from pipeline.core import joint_angles
    from pipeline.io.c3dfile import read_c3d
    from pipeline.io.c3dtables import plate_tables, point_tables, subject_parameters
    from pipeline.stages import fit
    folder = shared_path("plugingait")
    out = {}
    for cal_name, motion_name in plugingait_pairs():
        f = read_c3d(folder / f"{cal_name}.c3d")
        mk, _ = point_tables(f, "x", [])
        standing = plate_tables(f, "x", [])[2]
        row = subject_parameters(f) | {"point_rate_hz": f.point_rate}
        g = read_c3d(folder / f"{motion_name}.c3d")
        markers, outputs = point_tables(g, "x", [])
        flat = any(k in cal_name for k in ("FlatFoot", "FootFlat", "_FF"))
        cal, _src, _fr, ms = fit.fit_subject("s", row, mk, standing, fit.FitOptions(
            mass_kg=row.get("body_mass_kg") or 70.0, flat_foot=flat), walks=[markers])
        model = human.build_model(cal.body)
        sol = joint_angles.solve_capture(model, markers, g.point_rate, untracked=joint_angles.untracked_labels(ms))
        tabs = joint_angles.capture_tables(model, "c", g.point_rate, sol, outputs, joint_angles.KinematicsOptions())
        out[motion_name] = (model, ms, g, markers, outputs, tabs)
    return out


# what was not checked: every skip, counted by its reason, at the end of the run
_SKIPPED = Counter()


def pytest_runtest_logreport(report):
    if report.skipped:
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        # grouped by what is missing, not by which file of it: "Skipped: real data not available"
        _SKIPPED[": ".join(reason.split(": ")[:2])] += 1


def pytest_terminal_summary(terminalreporter):
    if _SKIPPED:
        terminalreporter.write_sep("-", f"{sum(_SKIPPED.values())} tests skipped: not checked on this machine")
        for reason, n in _SKIPPED.most_common():
            terminalreporter.write_line(f"{n:4d} x {reason}")
