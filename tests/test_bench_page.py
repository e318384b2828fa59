"""docs/benchmarks.md is written by make bench (bench/run.py) from the benchmarks' own lines."""
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run_module():
    spec = importlib.util.spec_from_file_location("bench_run", ROOT / "bench" / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_page_lists_every_figure_with_its_commit_and_machine():
    run = _run_module()
    page = run.page([("bench_ik", "bench: ik_frames_per_s = 1362.5 frames/s"),
                     ("bench_scale", "bench: make_all_captures_per_min = 31.5 captures/min")], "2026-12-23 22:00 UTC")
    assert "| bench_ik | `ik_frames_per_s` | 1362.5 | frames/s |" in page
    assert "| bench_scale | `make_all_captures_per_min` | 31.5 | captures/min |" in page
    assert f"commit: `{run.git('rev-parse', '--short', 'HEAD')}`" in page and "cores" in page


def test_every_benchmark_script_is_run():
    run = _run_module()
    scripts = {p.stem for p in (ROOT / "bench").glob("bench_*.py")}
    assert set(run.BENCHES) == scripts
