"""The run profile (``gaitware all --profile``): the parts pipeline.io.timing measured, per stage,
as the ``run_profile`` table and as lines a reader can scan.
"""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from pipeline import store
from pipeline.store import catalog, schema

ORDER = ("ingest", "fit", "kinematics", "gait", "dynamics", "stabilize", "synthesize", "retarget", "simulate",
         "export_model", "export", "quality")


def table(parts: dict, wall_s: float, captures: int) -> pd.DataFrame:
    """``run_profile`` rows from a take of pipeline.io.timing ({(stage, part): (seconds, calls)})
    and the run's wall time (s), per capture of ``captures``."""
    rows = [{"stage": st, "part": p, "seconds": s, "calls": c} for (st, p), (s, c) in parts.items()]
    rows.append({"stage": "run", "part": "wall", "seconds": wall_s, "calls": 1})
    df = pd.DataFrame(rows, columns=["stage", "part", "seconds", "calls"])
    df["captures"] = captures
    df["per_capture_ms"] = 1e3 * df["seconds"] / max(captures, 1)
    rank = {name: k for k, name in enumerate(ORDER)}
    return df.sort_values(["stage", "seconds"], key=lambda c: c.map(rank).fillna(len(rank)) if c.name == "stage"
                          else -c).reset_index(drop=True)


def breakdown(df: pd.DataFrame) -> list[str]:
    """One line per stage: its milliseconds per capture and its parts, largest first."""
    out = []
    n = int(df["captures"].iloc[0]) if len(df) else 0
    wall = df.loc[df.stage == "run", "seconds"].sum()
    out.append(f"profile: {n} captures in {wall:.1f} s wall; per capture, summed over the processes:")
    for st, g in df[df.stage != "run"].groupby("stage", sort=False):
        parts = ", ".join(f"{r.part} {r.per_capture_ms:.0f}" for r in g.itertuples() if r.per_capture_ms >= 0.5)
        out.append(f"  {st}: {g.per_capture_ms.sum():.0f} ms ({parts})")
    out.append("profile: gaitware sql \"SELECT * FROM run_profile\"")
    return out


def write(derived: Path, parts: dict, wall_s: float) -> list[str]:
    """Write ``run_profile`` for this run (atomically; the catalog then has its view) and return
    the lines to print."""
    caps = store.read_file(store.captures_path(derived), columns=["status", "kind"])
    n = int(((caps["status"] == "ok") & (caps["kind"] == "dynamic")).sum())
    df = table(parts, wall_s, n)
    store.write_parquet(store.table_dir(derived, "run_profile") / "run_profile.parquet", schema.to_arrow("run_profile", df))
    catalog.build(derived)
    return breakdown(df)
