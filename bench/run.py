"""make bench: run every benchmark in order, print what each prints, and write docs/benchmarks.md
from their ``bench: name = value unit`` lines, with the commit and the machine they ran on."""
import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCHES = ("bench_ingest", "bench_fit", "bench_kinematics", "bench_dynamics", "bench_stabilize", "bench_walks",
           "bench_retarget", "bench_simulate", "bench_captured_walks", "bench_sql", "bench_database", "bench_report", "bench_opensim",
           "bench_scale")


def git(*args: str) -> str:
    done = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else "unknown"


def machine() -> str:
    mem = ""
    if Path("/proc/meminfo").exists():
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    system = f"{platform.system()} {platform.release()}"
    return f"{platform.machine()}, {os.cpu_count()} cores{mem}, {system}, Python {platform.python_version()}"


def page(figures: list, started: str) -> str:
    dirty = " (with uncommitted changes)" if git("status", "--porcelain", "--untracked-files=no") else ""
    lines = ["# Benchmarks", "",
             "Written by `make bench` (`bench/run.py`) from the `bench: name = value unit` lines the benchmarks",
             "print; not edited by hand. What each measures: [tests.md](tests.md).", "",
             f"- commit: `{git('rev-parse', '--short', 'HEAD')}`{dirty}",
             f"- machine: {machine()}", f"- run: {started}", "",
             "| benchmark | figure | value | unit |", "|---|---|---|---|"]
    for bench, line in figures:
        name, _, rest = line.removeprefix("bench:").strip().partition("=")
        value, _, unit = rest.strip().partition(" ")
        lines.append(f"| {bench} | `{name.strip()}` | {value} | {unit} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    started = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    figures = []
    for bench in BENCHES:
        proc = subprocess.Popen([sys.executable, str(ROOT / "bench" / f"{bench}.py")], cwd=ROOT,
                                stdout=subprocess.PIPE, text=True, bufsize=1)
        for line in proc.stdout:
            print(line, end="", flush=True)
            if line.startswith("bench:"):
                figures.append((bench, line.strip()))
        if proc.wait():
            print(f"make bench: {bench} failed (exit {proc.returncode}); docs/benchmarks.md is left as it was",
                  file=sys.stderr)
            return proc.returncode
    out = ROOT / "docs" / "benchmarks.md"
    tmp = out.with_suffix(".md.tmp")
    tmp.write_text(page(figures, started))
    tmp.replace(out)
    print(f"make bench: {len(figures)} figures in {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
