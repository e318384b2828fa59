"""gaitware from a built wheel (issue 22): schema/ ships inside it, and ``gaitware schema`` run from
the installed wheel, away from the checkout, prints what the checkout prints."""
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_a_built_wheel_finds_its_schema(tmp_path):
    # built from a copy of what the wheel is made of: setuptools leaves build/ beside its source
    src = tmp_path / "src"
    for part in ("pipeline", "schema"):
        shutil.copytree(ROOT / part, src / part, ignore=shutil.ignore_patterns("__pycache__"))
    for part in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / part, src / part)
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", str(src), "-w", str(tmp_path)],
                           capture_output=True, text=True, cwd=tmp_path)
    if build.returncode and "Could not find a version" in build.stderr + build.stdout:
        pytest.skip("pip could not fetch setuptools from the package index to build the wheel")
    assert build.returncode == 0, build.stderr[-2000:]
    wheel, = tmp_path.glob("gaitware-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = Path(sysconfig.get_path("purelib", vars={"base": str(venv), "platbase": str(venv)}))
    # the dependencies come from this environment's site-packages, listed after the wheel's own
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site), str(wheel)],
                   check=True)
    python = venv / "bin" / "python"
    where = subprocess.run([str(python), "-c", "import pipeline; from pipeline.io import resources; "
                            "print(pipeline.__file__); print(resources.schema_dir())"],
                           capture_output=True, text=True, cwd=tmp_path, check=True).stdout.split()
    assert all(Path(w).is_relative_to(site) for w in where), where
    ours = subprocess.run([str(python), "-m", "pipeline", "schema"], capture_output=True, text=True, cwd=tmp_path)
    assert ours.returncode == 0, ours.stderr[-2000:]
    checkout = subprocess.run([sys.executable, "-m", "pipeline", "schema"], capture_output=True, text=True, cwd=ROOT)
    assert ours.stdout == checkout.stdout and "`captures` (ingest)" in ours.stdout
