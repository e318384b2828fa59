from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


def shared_path(*parts) -> Path:
    """A file or folder under ../shared/data; the test skips with the reason when absent."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real data not available: {p} is absent (see ../shared/data/README.md)")
    return p


def read_sto(path: Path):
    import numpy as np
    import pandas as pd
    lines = path.read_text().splitlines()
    end = next(i for i, ln in enumerate(lines) if ln.strip() == "endheader")
    cols = lines[end + 1].split()
    data = np.array([[float(x) for x in ln.split()] for ln in lines[end + 2:] if ln.strip()])
    return pd.DataFrame(data, columns=cols)


@pytest.fixture(scope="session")
def sample_db(tmp_path_factory):
    """The shipped raw/ sample run once through every stage into a temporary DERIVED."""
    from pipeline import catalog, dynamics, fit, gait, ingest, kinematics
    derived = tmp_path_factory.mktemp("derived")
    summary = ingest.run(ROOT / "raw", derived)
    fit.run(derived, raw=ROOT / "raw")
    kinematics.run(derived)
    gait.run(derived)
    dynamics.run(derived)
    catalog.build(derived)
    return derived, summary
