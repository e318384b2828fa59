"""``capture_quality``: one row per capture and stage (ingest, fit, kinematics, gait, dynamics;
stabilize for a captured walk's stabilized digital human and retarget for its robot retarget,
judged apart from the capture's own numbers):
``ok``, ``implausible`` (a check of ``schema/quality.toml`` crossed: the numbers are there, and
wrong-looking) or ``failed`` (the stage could not compute it), with the reasons.

Run after every command (pipeline.cli), over the database it just catalogued: the checks are
SQL over the derived tables, so they scale with DuckDB, not with Python loops. An implausible
capture keeps every table; pipeline.report opens its page with the reasons, and named queries
and comparison reports leave it out unless asked (``--include-implausible``).
"""
from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import store
from pipeline.body import human
from pipeline.io import resources, timing
from pipeline.store import schema

CHECKS_FILE = resources.schema_path("quality.toml")
STAGES = ("ingest", "fit", "kinematics", "gait", "dynamics")      # the capture's own numbers
ROBOT_STAGES = ("retarget",)        # what was made of them for a robot: judged apart (plausible_only)
WALK_STAGES = ("stabilize",)        # the digital human's stabilized walk: judged apart, nothing left out
LIMIT_MARGIN_RAD = np.radians(1.0)
TABLE_PATH = ("capture_quality", "capture_quality.parquet")
G = human.STANDARD_GRAVITY


@functools.cache
def checks() -> dict:
    """name -> the check's stage, limit (low), unit, what it reads and why (schema/quality.toml)."""
    return resources.read_toml(CHECKS_FILE)


def markdown() -> str:
    """The checks as a Markdown table (docs/quality.md)."""
    lines = ["| check | stage | implausible when | reads | why |", "|---|---|---|---|---|"]
    for name, c in checks().items():
        when = (f"outside {c['low']:g}-{c['limit']:g} {c['unit']}" if "low" in c else
                f"under {c['below']:g} {c['unit']}" if "below" in c else f"over {c['limit']:g} {c['unit']}")
        lines.append(f"| `{name}` | {c['stage']} | {when} | {c['reads']} | {c['why']} |")
    return "\n".join(lines)


def _df(con, sql: str, params=()) -> pd.DataFrame:
    return con.execute(sql, list(params)).df()


def _limits() -> pd.DataFrame:
    rows = [{"joint": j.name, "dof": d.dof, "lo": d.lower_rad, "hi": d.upper_rad}
            for j in human.load_definition().joints.values() for d in j.dofs]
    return pd.DataFrame(rows)


def _reasons(con, derived: Path | None = None) -> pd.DataFrame:
    """(capture_id, stage, reason) for every check a capture crosses."""
    c = checks()
    parts = []
    mass = ("JOIN captures cap USING (capture_id) JOIN subjects s ON s.subject_id = cap.subject_id "
            "AND s.status = 'ok' AND s.mass_kg > 0")
    b = _df(con, f"SELECT capture_id, arg_max(plate, baseline_fz_n) AS plate, max(baseline_fz_n) AS n, "
                 f"max(baseline_fz_n) / (any_value(s.mass_kg) * {G}) AS bw FROM plates {mass} "
                 f"GROUP BY capture_id HAVING max(baseline_fz_n) / (any_value(s.mass_kg) * {G}) > ?",
            [c["plate_baseline"]["limit"]])
    parts += [(r.capture_id, "ingest", f"plate {int(r.plate)}'s unloaded baseline is {r.n:.0f} N, {100 * r.bw:.1f} % "
               f"of body weight (limit {100 * c['plate_baseline']['limit']:.0f} %)") for r in b.itertuples()]
    k = _df(con, "SELECT capture_id, rms_m FROM kinematics_quality WHERE marker = 'all' AND rms_m > ?",
            [c["marker_rms"]["limit"]])
    parts += [(r.capture_id, "kinematics", f"marker RMS {1e3 * r.rms_m:.1f} mm (limit {1e3 * c['marker_rms']['limit']:.0f} mm)")
              for r in k.itertuples()]
    d = _df(con, "SELECT capture_id, string_agg(marker, ', ' ORDER BY marker) AS markers, max(rigidity_m) AS m "
                 "FROM kinematics_quality WHERE marker <> 'all' AND tracked AND rigidity_m > ? GROUP BY capture_id",
            [c["marker_rigidity"]["limit"]])
    parts += [(r.capture_id, "kinematics", f"markers not rigid against the static: {r.markers} (their distance on the "
               f"segment changed by up to {1e3 * r.m:.0f} mm; limit {1e3 * c['marker_rigidity']['limit']:.0f} mm)")
              for r in d.itertuples()]
    con.register("gaitware_limits", _limits())
    try:
        j = _df(con, "SELECT capture_id, arg_max(a.joint || ' ' || a.dof, share) AS dof, max(share) AS share FROM ("
                     "SELECT walk_id AS capture_id, joint, dof, avg(CASE WHEN angle_rad <= lo + ? OR angle_rad >= hi - ? "
                     "THEN 1.0 ELSE 0.0 END) AS share FROM joint_angles JOIN gaitware_limits USING (joint, dof) "
                     "WHERE variant = 'as_measured' AND valid GROUP BY ALL) a GROUP BY capture_id HAVING max(share) > ?",
                [LIMIT_MARGIN_RAD, LIMIT_MARGIN_RAD, c["joint_on_limit"]["limit"]])
    finally:
        con.unregister("gaitware_limits")
    parts += [(r.capture_id, "kinematics", f"{r.dof} on the end of its range in {100 * r.share:.0f} % of the walk "
               f"(limit {100 * c['joint_on_limit']['limit']:.0f} %)") for r in j.itertuples()]
    w = c["walking_speed"]
    v = _df(con, "WITH cyc AS (SELECT capture_id, avg(speed_m_s) AS v FROM gait_cycles GROUP BY ALL), "
                 "pel AS (SELECT walk_id AS capture_id, sqrt(power(arg_max(x_m, frame) - arg_min(x_m, frame), 2) + "
                 "power(arg_max(y_m, frame) - arg_min(y_m, frame), 2)) / nullif(max(time_s) - min(time_s), 0) AS v "
                 "FROM pelvis_pose WHERE variant = 'as_measured' GROUP BY ALL) "
                 "SELECT capture_id, coalesce(cyc.v, pel.v) AS v, cyc.v IS NOT NULL AS cycles "
                 "FROM pel LEFT JOIN cyc USING (capture_id) JOIN captures c USING (capture_id) "
                 "WHERE (coalesce(cyc.v, pel.v) < ? OR coalesce(cyc.v, pel.v) > ?) "
                 "AND NOT regexp_matches(lower(c.relpath), 'treadmill')",
            [w["low"], w["limit"]])
    parts += [(r.capture_id, "gait", f"walking speed {r.v:.2f} m/s ({'its gait cycles' if r.cycles else 'the pelvis'}; "
               f"limits {w['low']:g}-{w['limit']:g} m/s)") for r in v.itertuples()]
    rf = _df(con, f"SELECT capture_id, peak_force_n / (s.mass_kg * {G}) AS bw FROM residual_summary {mass} "
                  f"WHERE variant = 'as_measured' AND peak_force_n / (s.mass_kg * {G}) > ?", [c["residual_force"]["limit"]])
    parts += [(r.capture_id, "dynamics", f"residual force peaks at {r.bw:.2f} body weights (limit "
               f"{c['residual_force']['limit']:g})") for r in rf.itertuples()]
    t = _df(con, "SELECT walk_id AS capture_id, arg_max(joint || ' ' || dof, abs(torque_nm_per_kg)) AS dof, "
                 "max(abs(torque_nm_per_kg)) AS t FROM joint_loads WHERE variant = 'as_measured' AND known "
                 "GROUP BY walk_id HAVING max(abs(torque_nm_per_kg)) > ?", [c["joint_torque"]["limit"]])
    parts += [(r.capture_id, "dynamics", f"{r.dof} torque {r.t:.1f} N m/kg (limit {c['joint_torque']['limit']:g})")
              for r in t.itertuples()]
    parts += _walk_reasons(con, c, "retarget", "retarget_quality", "true", RETARGET_CHECKS)
    parts += _retarget_torque(con, c)
    parts += _unreplayed(con, derived) if derived is not None else []
    parts += _walk_reasons(con, c, "stabilize", "walks", "body_kind = 'capture'", STABILIZE_CHECKS)
    return pd.DataFrame(parts, columns=["capture_id", "stage", "reason"])


# check -> what it reads of a captured walk's row, how the reason says it
STABILIZE_CHECKS = (  # of walks: the walk as captured, and each re-timed or loaded variant
    ("stabilize_foot_slide", "foot_slide_mm", "a planted foot slides {:.1f} mm"),
    ("stabilize_pelvis_shift", "pelvis_shift_mm", "the pelvis moved {:.0f} mm to balance it"))
RETARGET_CHECKS = (   # of retarget_quality: each robot retarget
    ("retarget_foot_slide", "foot_slide_mm", "a foot slides {:.1f} mm"),
    ("retarget_speed", "max_velocity_ratio", "a joint at {:.2f} x its speed limit"),
    ("retarget_slowing", "time_scale / sqrt(scale)", "slowed {:.2f} x sqrt(k)"),
    ("retarget_margin", "-min_margin_mm", "the ZMP {:.0f} mm outside the feet"))


def _walk_reasons(con, c: dict, stage: str, table: str, where: str, walk_checks: tuple) -> list:
    """(capture_id, stage, "<variant>: reason") for each captured walk's row of ``table``
    (those ``where`` selects) over a bound of ``walk_checks`` (a margin under its ``below`` is
    an outside distance over minus it)."""
    out = []
    for name, value, text in walk_checks:
        bound = c[name].get("limit", c[name].get("below"))
        rows = _df(con, f"SELECT walk_id AS capture_id, variant, {value} AS v FROM {table} WHERE {where} AND walk_id IN "
                        f"(SELECT capture_id FROM captures) AND {value} > ? ORDER BY variant",
                   [c[name]["limit"] if "limit" in c[name] else -c[name]["below"]])
        out += [(r.capture_id, stage, f"{r.variant}: {text.format(r.v)} (limit {bound:g})") for r in rows.itertuples()]
    return out


def _unreplayed(con, derived: Path) -> list:
    """(capture_id, "retarget", reason) for each captured walk's robot retarget whose plan the
    physics replay has not seen as it is now (retargeted again since, or never replayed): the
    torque it needs (``retarget_torque``) would be read from another plan."""
    from pipeline import store
    caps = set(_df(con, "SELECT capture_id FROM captures")["capture_id"])
    out = []
    for row in store.walks(derived):
        if row["body_kind"] != "robot" or row["walk_id"] not in caps:
            continue
        uid = f"{row['walk_id']}.{row['variant']}"
        plan = store.table_path(derived, "robot_trajectories", row["dataset"], uid)
        state = store.read_json(derived / "state" / "simulate" / f"{uid}.json") or {}
        if plan.exists() and store.sha256_file(plan) not in state.get("key", {}).get("inputs", []):
            out.append((row["walk_id"], "retarget", f"{row['variant']}: its plan is not replayed as it is now (run "
                                                    "gaitware simulate): the torque it needs is not known"))
    return out


def _retarget_torque(con, c: dict) -> list:
    """(capture_id, "retarget", reason) for each captured walk's robot retarget whose plan needs
    more torque than a joint has (the physics replay's inverse dynamics along it)."""
    limit = c["retarget_torque"]["limit"]
    rows = _df(con, "SELECT s.walk_id AS capture_id, s.variant, s.planned_torque_ratio AS v, s.planned_torque_joint AS j "
                    "FROM simulation s JOIN walks w USING (walk_id, variant) WHERE w.body_kind = 'robot' AND "
                    "s.trajectory = 'after' AND s.walk_id IN (SELECT capture_id FROM captures) AND s.planned_torque_ratio > ?",
               [limit])
    return [(r.capture_id, "retarget", f"{r.variant}: its plan needs {r.v:.2f} x {r.j}'s effort limit (limit {limit:g})")
            for r in rows.itertuples()]


def _stage_states(derived: Path, stage: str) -> dict:
    """capture_id -> the stage's last error (None: ran fine), from DERIVED/state/<stage>/."""
    folder = derived / "state" / stage
    return {p.stem: (store.read_json(p) or {}).get("error") for p in sorted(folder.glob("*.json"))} if folder.exists() else {}


def table(con, derived: Path) -> pd.DataFrame:
    """The capture_quality rows of the database behind ``con`` (DERIVED: its stage states)."""
    caps = _df(con, "SELECT capture_id, subject_id, status, error, kind FROM captures")
    subs = _df(con, "SELECT subject_id, status, error FROM subjects").set_index("subject_id")
    passed = _df(con, "SELECT capture_id, reason FROM static_choice WHERE NOT chosen AND reason LIKE 'not used%'")
    passed = dict(zip(passed["capture_id"], passed["reason"]))
    states = {s: _stage_states(derived, s) for s in ("kinematics", "gait", "dynamics", *WALK_STAGES)}
    retargeted = set(_df(con, "SELECT DISTINCT walk_id FROM retarget_quality")["walk_id"])
    rows = []
    for r in caps.itertuples():
        rows.append((r.capture_id, r.subject_id, "ingest", "failed" if r.status != "ok" else "ok",
                     r.error if r.status != "ok" else None))
        if r.status != "ok":
            continue
        sub = subs.loc[r.subject_id] if r.subject_id in subs.index else None
        if sub is None or sub["status"] != "ok":
            why = f"its subject {r.subject_id} is not fitted: {sub['error'] if sub is not None else 'no fit has run'}"
            rows.append((r.capture_id, r.subject_id, "fit", "failed", why))
            continue
        rows.append((r.capture_id, r.subject_id, "fit", "failed" if r.capture_id in passed else "ok",
                     passed.get(r.capture_id)))
        for stage, st in states.items():
            if r.capture_id in st:
                err = st[r.capture_id]
                rows.append((r.capture_id, r.subject_id, stage, "failed" if err else "ok", err))
        if r.capture_id in retargeted:
            rows.append((r.capture_id, r.subject_id, "retarget", "ok", None))
    out = pd.DataFrame(rows, columns=["capture_id", "subject_id", "stage", "status", "reasons"])
    why = _reasons(con, derived).groupby(["capture_id", "stage"])["reason"].agg("; ".join)
    keyed = out.set_index(["capture_id", "stage"])
    hit = keyed.index.isin(why.index) & (keyed["status"] == "ok").to_numpy()
    keyed.loc[hit, "status"] = "implausible"
    keyed.loc[hit, "reasons"] = why.reindex(keyed.index[hit]).to_numpy()
    return keyed.reset_index()[["capture_id", "subject_id", "stage", "status", "reasons"]]


@timing.timed("catalog")
def refresh(derived: Path) -> None:
    """The catalog, then capture_quality over it, then the catalog again if that table changed:
    what every command ends with."""
    from pipeline.store import catalog
    catalog.build(derived)
    if build(derived):
        catalog.build(derived)


def build(derived: Path) -> bool:
    """Rewrite DERIVED's capture_quality from its catalogued tables when it changed. Returns
    True if written."""
    from pipeline.store import catalog
    derived = Path(derived).resolve()
    con = catalog.connect(derived)
    try:
        df = table(con, derived)
    finally:
        con.close()
    path = store.table_dir(derived, TABLE_PATH[0]) / TABLE_PATH[1]
    digest = hashlib.sha256(json.dumps(df.to_dict("records"), sort_keys=True, default=str).encode()).hexdigest()
    state = derived / "state" / "capture_quality.json"
    if path.exists() and (store.read_json(state) or {}).get("digest") == digest:
        return False
    store.write_parquet(path, schema.to_arrow("capture_quality", df))
    store.write_json(state, {"digest": digest})
    return True


def stage_list(names) -> str:
    """SQL's list of the stage names: 'a', 'b'."""
    return ", ".join(f"'{s}'" for s in names)


SUMMARY_SQL = ("SELECT capture_id, CASE WHEN bool_or(status = 'failed') THEN 'failed' WHEN bool_or(status = "
               "'implausible') THEN 'implausible' ELSE 'ok' END AS status, string_agg(CASE WHEN status <> 'ok' THEN "
               "stage || ': ' || reasons END, '; ') AS reasons FROM capture_quality WHERE stage IN "
               f"({stage_list(STAGES)}) GROUP BY capture_id")


def summary(con) -> pd.DataFrame:
    """capture_id -> its worst status over its own stages (STAGES, not a robot's retarget) and
    every reason (for pages and filters)."""
    return _df(con, SUMMARY_SQL)
