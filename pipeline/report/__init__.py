"""Stage ``report``: self-contained HTML pages over the database (``gaitware report``).

Every number on a page is read with SQL from DERIVED/gait.duckdb (the same views a user
queries); figures are inline SVG (pipeline/report/figures.py), so a page needs no network and no other
file. Pages, under REPORTS (default ``reports/``):

An implausible or failed capture (pipeline.store.quality) keeps its page, which opens with a red banner
listing why; comparisons leave such captures out unless asked (``--include-implausible``).

- ``index.html``: captures (ok / failed with the reason, their quality), subjects, kinematic quality (marker
  RMS), residuals against OpenSim's thresholds, walks and H7 retargets, with links;
- ``captures/<capture>.html``: marker quality, sagittal angles and moments over the gait cycle
  (mean ± SD over cycles, left vs right), ground reaction and ZMP (plates vs model), support
  margin, and ours against the vendor's outputs (``validation``);
- ``walks/<walk>__<variant>.html``: the paper's Fig. 2/3 (target, initial, per-iteration and
  final model ZMP, x and y), the convergence table and, where the walk was retargeted, human vs H7 curves and
  the retarget's quality;
- ``compare/<A>_vs_<B>.html`` (``--compare A B``): two selections side by side.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import store
from pipeline.report import clinical, figures, groups, scores
from pipeline.report.markup import cell, esc, table  # noqa: F401 - cell is the pages' own formatting, public
from pipeline.stages import parallel, simulate
from pipeline.store import catalog, quality

SAGITTAL = (("hip", "flexion", "hip flexion"), ("knee", "flexion", "knee flexion"),
            ("ankle", "dorsiflexion", "ankle dorsiflexion"))
CSS = """body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:72em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.2em;font-size:.85em}td,th{border:1px solid #ccc;padding:.2em .5em}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}.fail{color:#b00}.ok{color:#070}
.figs{display:flex;flex-wrap:wrap;gap:1em}.figs svg{max-width:100%;height:auto}nav a{margin-right:1em}
.banner{background:#b00;color:#fff;padding:.6em 1em;border-radius:.3em;margin:.5em 0 1em}.banner li{margin:.2em 0}
.summary{display:grid;grid-template-columns:repeat(4,1fr);gap:.3em 1em;border:1px solid #ccc;padding:.6em 1em;
margin:.5em 0 1em;font-size:.9em}.summary div{overflow-wrap:anywhere}
.grid3,.grid2{display:grid;gap:.2em .6em;align-items:start}.grid3{grid-template-columns:repeat(3,1fr)}
.grid2{grid-template-columns:repeat(2,1fr);max-width:48em}.cell svg,.legend svg{width:100%;height:auto}
.colhead{font-weight:600;text-align:center;font-size:.9em}table{max-width:100%;overflow-x:auto;display:block}
@page{size:A4;margin:12mm}
@media print{body{max-width:none;margin:0;font-size:9pt}nav{display:none}h2{break-after:avoid}
.grid3,.grid2,.summary,.figs svg,table{break-inside:avoid}}"""


# the one script of the pages, inline: a click on a column's header sorts its table (again: the
# other way); a page opened as page.html#sort=COLUMN opens sorted by it. Numbers sort as numbers.
SORT_JS = """function gwSort(t,i,up){const rows=[...t.rows].slice(1);const key=r=>{const v=r.cells[i]?r.cells[i]
.textContent.trim():'';const n=Number(v);return v!==''&&!isNaN(n)?n:v};rows.sort((a,b)=>{const x=key(a),y=key(b);
const c=typeof x===typeof y?(x<y?-1:x>y?1:0):(typeof x==='number'?-1:1);return up?c:-c});const body=t.tBodies[0];
rows.forEach(r=>body.appendChild(r))}
document.querySelectorAll('table').forEach(t=>{if(!t.rows.length)return;[...t.rows[0].cells].forEach((th,i)=>{
th.style.cursor='pointer';th.title='sort by '+th.textContent;th.onclick=()=>{const up=th.dataset.up!=='1';
th.dataset.up=up?'1':'0';gwSort(t,i,up)}})});
const gwHash=decodeURIComponent(location.hash).match(/^#sort=(.+)$/);
if(gwHash)document.querySelectorAll('table').forEach(t=>{if(!t.rows.length)return;const i=[...t.rows[0].cells]
.findIndex(c=>c.textContent===gwHash[1]);if(i>=0)gwSort(t,i,true)});"""


def page(title: str, body: str, depth: int) -> str:
    home = "../" * depth + "index.html"
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{esc(title)}</title><style>{CSS}</style>"
            f"</head><body><nav><a href='{home}'>gaitware: index</a></nav><h1>{esc(title)}</h1>{body}"
            f"<script>{SORT_JS}</script></body></html>")


def _q(con, sql: str, params=()) -> pd.DataFrame:
    return con.execute(sql, list(params)).df()


def capture_name(cid: str) -> str:
    return f"captures/{store.safe_name(cid)}.html"


def walk_name(wid: str, variant: str) -> str:
    return f"walks/{store.safe_name(f'{wid}__{variant}')}.html"


def _in(ids) -> str:
    return "(" + ", ".join("'" + str(i).replace("'", "''") + "'" for i in ids) + ")"


def _verdict(stage: str, status: str, reasons) -> str:
    return f"<li><b>{esc(stage)}: {esc(status)}</b>: {esc(reasons)}</li>"


def quality_banner(con, cid: str) -> str:
    """A red banner listing each of the capture's own stages (quality.STAGES) at which it is
    implausible or failed, and why; '' when every one is ok. A robot retarget's verdict is the
    walk's, not the capture's."""
    bad = _q(con, "SELECT stage, status, reasons FROM capture_quality WHERE capture_id = ? AND status <> 'ok' "
                  f"AND stage IN ({quality.stage_list(quality.STAGES)}) ORDER BY status = 'failed' DESC, stage",
             (cid,))
    if bad.empty:
        return ""
    items = "".join(_verdict(r.stage, r.status, r.reasons) for r in bad.itertuples())
    worst = "failed" if (bad.status == "failed").any() else "implausible"
    return (f"<div class='banner' data-quality='{worst}'><b>This capture's results are {worst}.</b> They are kept, and "
            f"left out of named queries and comparisons unless asked (--include-implausible).<ul>{items}</ul></div>")


def capture_page(con, cid: str, ref: dict | None = None, verdicts: dict | None = None) -> str:
    """A capture's page; ``ref``: a reference's scores.compute result (its band, foot off and
    scores), or None; ``verdicts``: capture_id -> quality status (quality.summary), read here
    when not given."""
    cap = _q(con, "SELECT * FROM captures WHERE capture_id = ?", (cid,)).iloc[0]
    verdicts = verdicts if verdicts is not None else quality.summary(con).set_index("capture_id").status.to_dict()
    verdict = verdicts.get(cid, "ok")
    parts = [quality_banner(con, cid), clinical.summary_block(con, cid, ref, verdict),
             f"<p>{esc(cap.relpath)}: {esc(cap.kind)}, {cap.frame_count} frames at {cap.point_rate_hz:g} Hz, "
             f"{cap.marker_count} markers, {cap.plate_count} plates; subject {esc(cap.subject_id)}"
             f"{', condition ' + esc(cap.condition) if isinstance(cap.condition, str) else ''}.</p>"]
    kq = _q(con, """SELECT marker, round(1000 * rms_m, 2) AS rms_mm, round(1000 * max_m, 2) AS max_mm, frames_seen,
                    frames_total, frames_dropped FROM kinematics_quality WHERE capture_id = ?
                    ORDER BY marker = 'all' DESC, rms_m DESC LIMIT 13""", (cid,))
    parts += ["<h2>Markers' quality (inverse kinematics)</h2>", table(kq, key=["marker"])]
    cyc = _q(con, "SELECT side, count(*) AS cycles, round(avg(speed_m_s), 3) AS speed_m_s, round(avg(stride_length_m), 3) "
                  "AS stride_m, round(avg(cadence_steps_min), 1) AS cadence, round(avg(stance_pct), 1) AS stance_pct "
                  "FROM gait_cycles WHERE capture_id = ? GROUP BY side ORDER BY side", (cid,))
    parts += ["<h2>Gait cycles</h2>", table(cyc, key=["side"])]
    offs = clinical.foot_offs(con, [cid])
    parts += ["<h2>Kinematics over the gait cycle (mean ± SD over cycles)</h2>", clinical.legend(ref),
              clinical.kinematics_grid(con, [cid], offs, ref), clinical.profile(cid, ref),
              "<h2>Kinetics over the gait cycle (internal moments, clinical signs; mean ± SD)</h2>",
              clinical.kinetics_grid(con, [cid], offs)]
    # the vertical ground reaction in % body weight (the subject's mass; N where it has none)
    grf = _q(con, "SELECT f.plate, f.time_s, f.fz_n, 100.0 * f.fz_n / (s.mass_kg * 9.80665) AS fz_bw FROM "
                  "force_plates_point f JOIN captures c USING (capture_id) LEFT JOIN subjects s USING (subject_id) "
                  "WHERE f.capture_id = ? ORDER BY f.plate, f.time_s", (cid,))
    z = _q(con, "SELECT source, time_s, x_m, y_m FROM zmp WHERE walk_id = ? AND variant = 'as_measured' "
                "ORDER BY source, time_s", (cid,))
    figs = []
    if len(grf):
        col, unit = ("fz_bw", "% body weight") if grf.fz_bw.notna().any() else ("fz_n", "N")
        figs.append(figures.lines([(f"plate {p}", d.time_s.to_numpy(), d[col].to_numpy()) for p, d in grf.groupby("plate")],
                                  "vertical ground reaction", "s", unit))
    for axis in ("x_m", "y_m"):
        if len(z):
            figs.append(figures.lines([(s, d.time_s.to_numpy(), d[axis].to_numpy()) for s, d in z.groupby("source")],
                                      f"ZMP {axis[0]}: plates vs model", "s", "m"))
    st = _q(con, "SELECT time_s, margin_model_m, margin_plates_m FROM stability WHERE walk_id = ? AND "
                 "variant = 'as_measured' ORDER BY time_s", (cid,))
    if len(st):
        figs.append(figures.lines([("model ZMP", st.time_s.to_numpy(), st.margin_model_m.to_numpy()),
                                   ("plates CoP", st.time_s.to_numpy(), st.margin_plates_m.to_numpy())],
                                  "support margin (+ inside)", "s", "m"))
    agree = _q(con, "SELECT phase, frames, round(1000 * rms_m, 1) AS rms_mm, round(1000 * max_m, 1) AS max_mm, "
                    "trunk_tracked FROM zmp_agreement WHERE capture_id = ? AND variant = 'as_measured'", (cid,))
    parts += ["<h2>Ground reaction, ZMP and support margin</h2>", f"<div class='figs'>{''.join(figs)}</div>",
              "<p>ZMP of the model against the plates' centre of pressure:</p>", table(agree, key=["phase"])]
    res = _q(con, "SELECT variant, round(peak_force_n, 1) AS peak_force_n, force_pass, round(peak_moment_nm, 1) AS "
                  "peak_moment_nm, moment_pass FROM residual_summary WHERE capture_id = ?", (cid,))
    parts += ["<h2>Residuals (OpenSim's guidelines: force &lt; 25 N, moment &lt; 75 N m)</h2>", table(res, key=["variant"])]
    val = _q(con, "SELECT reference, quantity, joint, dof, plane, reference_output, round(ours_mean, 3) AS ours_mean, "
                  "round(reference_mean, 3) AS reference_mean, round(rms, 3) AS rms, round(max_abs, 3) AS max_abs, "
                  "round(corr, 3) AS corr, units, phase, n_frames FROM validation "
                  "WHERE capture_id = ? ORDER BY reference, quantity, plane, joint", (cid,))
    parts += ["<h2>Ours against the references' outputs (Plug-in Gait in the file, OpenSim's beside it)</h2>",
              table(val, key=["reference", "quantity", "joint", "dof"]),
              f"<div class='figs'>{''.join(_vendor_figs(con, cid))}</div>"]
    return page(f"Capture {cid}", "".join(parts), 1)


def _vendor_figs(con, cid: str) -> list:
    """Left sagittal angles over time, ours against the vendor's outputs stored in the file (the
    convention mapping of pipeline/kinematics.PIG_REFERENCE: same signs, degrees)."""
    from pipeline.core.joint_angles import PIG_REFERENCE
    figs = []
    for joint, dof, name in SAGITTAL:
        for ref_dof, label, comp, plane in PIG_REFERENCE.get(joint, []):
            if ref_dof != dof:
                continue
            ref = _q(con, f"SELECT time_s, {'xyz'[comp]} AS v, unit FROM model_outputs WHERE capture_id = ? AND output = ? "
                          "ORDER BY frame", (cid, "L" + label))
            ours = _q(con, "SELECT time_s, degrees(angle_rad) AS v FROM joint_angles WHERE walk_id = ? AND variant = "
                           "'as_measured' AND joint = ? AND dof = ? AND valid ORDER BY frame", (cid, f"{joint}_l", dof))
            if len(ref) and len(ours):
                scale = 1.0 if str(ref.unit.iloc[0]).lower().startswith("deg") else np.degrees(1.0)
                ref = ref[ref.v != 0]          # the vendor's zeros: not computed
                figs.append(figures.lines([("ours", ours.time_s.to_numpy(), ours.v.to_numpy()),
                                           (f"Vicon L{label}", ref.time_s.to_numpy(), scale * ref.v.to_numpy())],
                                          f"left {name}: ours vs the vendor's", "s", "deg"))
    return figs


def _before(con, wid: str, variant: str) -> str | None:
    """The variant a walk was stabilized from: <variant>_initial, or initial (of the stabilized
    variant, captured or synthesized from footsteps)."""
    have = set(_q(con, "SELECT DISTINCT variant FROM zmp WHERE walk_id = ?", (wid,)).variant)
    for name in (f"{variant}_initial", "initial"):
        if name in have and (name == f"{variant}_initial" or variant == "stabilized"):
            return name
    return None


def walk_banner(con, wid: str, variant: str, body_kind: str) -> str:
    """A red banner with the verdicts of a captured walk's stabilized digital human
    (quality.WALK_STAGES) or robot retarget (quality.ROBOT_STAGES) that are not ok, for this
    variant; '' else."""
    stages = quality.ROBOT_STAGES if body_kind == "robot" else quality.WALK_STAGES if body_kind == "capture" else ()
    if not stages:
        return ""
    bad = _q(con, "SELECT stage, status, reasons FROM capture_quality WHERE capture_id = ? AND status <> 'ok' "
                  f"AND stage IN ({quality.stage_list(stages)}) ORDER BY stage", (wid,))
    items, worst = "", "implausible"
    for r in bad.itertuples():
        # one row holds every variant's reasons, each "<variant>: ..."
        why = [w for w in str(r.reasons or "").split("; ") if w.startswith(f"{variant}: ")]
        if why or r.status == "failed":
            items += _verdict(r.stage, r.status, "; ".join(why) or r.reasons)
            worst = "failed" if r.status == "failed" else worst
    return f"<div class='banner' data-quality='{worst}'><b>This walk is {worst}.</b><ul>{items}</ul></div>" if items else ""


def walk_page(con, row: dict, derived: Path) -> str:
    """A walk's page from its ``walks`` row (store.walks)."""
    wid, variant = row["walk_id"], row["variant"]
    w = _q(con, "SELECT * FROM walks WHERE walk_id = ? AND variant = ?", (wid, variant)).iloc[0]
    parts = [walk_banner(con, wid, variant, w.body_kind),
             f"<p>{esc(w.body)} ({esc(w.body_kind)}), {w.steps} steps, {w.samples} control points at "
             f"{1e3 * w.dt_s:.3g} ms; method {esc(w.method)}.</p>"]
    before = _before(con, wid, variant)
    z = _q(con, f"SELECT variant, source, time_s, x_m, y_m FROM zmp WHERE walk_id = ? AND variant IN {_in([variant, before])} "
                "ORDER BY time_s", (wid,))
    figs = []
    for axis in ("x_m", "y_m"):
        series, styles = [], []
        steps = sorted({src for src in z.source if src.startswith("iteration_")}, key=lambda x: int(x.split("_")[1]))
        for label, v, src, style in (("target", variant, "target", "--"), ("initial", before, "model", ":"),
                                     *[(f"iteration {x.split('_')[1]}", variant, x, "-") for x in steps],
                                     ("final", variant, "model", "-")):
            d = z[(z.variant == v) & (z.source == src)]
            if len(d):
                series.append((label, d.time_s.to_numpy(), d[axis].to_numpy()))
                styles.append(style)
        figs.append(figures.lines(series, f"ZMP {axis[0]} (the paper's Fig. {2 if axis == 'x_m' else 3})", "s", "m",
                                  styles))
    log = _q(con, "SELECT iteration, round(mean_mm, 3) AS mean_mm, round(max_mm, 3) AS max_mm, round(mean_x_mm, 3) AS "
                  "mean_x_mm, round(mean_y_mm, 3) AS mean_y_mm, round(elapsed_ms, 1) AS elapsed_ms FROM stabilization "
                  "WHERE walk_id = ? AND variant = ? ORDER BY iteration", (wid, variant))
    parts += ["<h2>Target ZMP, and the model's initially, after each iteration and finally</h2>",
              f"<div class='figs'>{''.join(figs)}</div>",
              "<h2>Convergence</h2>", table(log, key=["iteration"])]
    rq = _q(con, "SELECT * FROM retarget_quality WHERE walk_id = ? AND source_variant = ?", (wid, variant))
    if len(rq):
        r = rq.iloc[0]
        parts += [f"<h2>Retargeted to {esc(r.robot)}</h2>",
                  f"<p><a href='{esc(Path(walk_name(wid, r.variant)).name)}'>the robot's walk</a></p>",
                  table(rq.drop(columns=["walk_id", "robot"]).round(4), key=["variant"]), _retarget_figs(con, wid, variant,
                                                                                                      r.variant)]
    parts += _simulation(con, row, derived)
    return page(f"Walk {wid} ({variant})", "".join(parts), 1)


# not realtime_x: how fast this machine ran a replay is the run's, not the walk's (a replay the
# page makes itself would show another figure each time the same data are drawn)
SIM_COLUMNS = ("trajectory", "trajectory_variant", "fell", "time_to_fall_s", "distance_m", "planned_distance_m",
               "foot_slip_mm", "cop_rms_mm", "cop_max_mm", "peak_torque_ratio", "peak_torque_joint", "saturated_pct")


def _simulation(con, row: dict, derived: Path) -> list:
    """The walk replayed in MuJoCo, as planned and before stabilization: the numbers, the
    simulated CoP against the planned ZMP, and the PNG strip (inline)."""
    import base64
    wid, variant = row["walk_id"], row["variant"]
    sim = _q(con, f"SELECT {', '.join(SIM_COLUMNS)}, strip_png, strip_note FROM simulation WHERE walk_id = ? AND variant = ? "
                  "ORDER BY trajectory", (wid, variant))
    if not len(sim):
        return []
    f = _q(con, "SELECT trajectory, time_s, cop_x_m, cop_y_m, planned_x_m, planned_y_m FROM simulation_frames "
                "WHERE walk_id = ? AND variant = ? ORDER BY time_s", (wid, variant))
    png, note = sim.strip_png.iloc[0], sim.strip_note.iloc[0]
    blob = (Path(derived) / png).read_bytes() if png and (Path(derived) / png).exists() else None
    render = blob is None and note == simulate.NOT_RENDERED and simulate.GL_BACKEND is not None
    stored_before = (sim.trajectory == "before").any()
    # what the run did not store is replayed here, from one read of the walk
    walked = simulate.walk(derived, row) if render or not stored_before else None
    replayed = None if stored_before else simulate.before_replay(derived, row, walked)
    if replayed:        # the run stores it only with --before: replayed for this page
        sim = pd.concat([sim, pd.DataFrame([replayed[0]])[sim.columns.intersection(list(replayed[0]))]],
                        ignore_index=True)
        f = pd.concat([f, replayed[1][f.columns]], ignore_index=True)
    figs = []
    for axis in ("x", "y"):
        planned = f[f.trajectory == "after"]
        series = [("planned ZMP", planned.time_s.to_numpy(), planned[f"planned_{axis}_m"].to_numpy())]
        for which in ("after", "before"):
            d = f[f.trajectory == which]
            if len(d):
                series.append((f"simulated CoP, {'as planned' if which == 'after' else 'before stabilization'}",
                               d.time_s.to_numpy(), d[f"cop_{axis}_m"].to_numpy()))
        figs.append(figures.lines(series, f"simulated CoP {axis} vs the planned ZMP", "s", "m", ["--", "-", ":"]))
    fell = sim[sim.fell]
    verdict = ("<p><b>Fell</b>: " + ", ".join(f"{esc(r.trajectory)} at {r.time_to_fall_s:.2f} s" for r in fell.itertuples())
               + ".</p>") if len(fell) else "<p>Walked the whole plan without falling.</p>"
    parts = ["<h2>Simulated in MuJoCo (1 kHz, position servos, the base free)</h2>", verdict,
             table(sim[list(SIM_COLUMNS)].round(3), key=["trajectory"]), f"<div class='figs'>{''.join(figs)}</div>"]
    if render:
        blob, note = simulate.strip_png(derived, row, walked), None
    elif blob is None and note == simulate.NOT_RENDERED:
        note = simulate.NO_GL
    if blob:
        data = base64.b64encode(blob).decode()
        parts.append(f"<p><img alt='the simulated walk' src='data:image/png;base64,{data}' style='max-width:100%'></p>")
    elif note:
        parts.append(f"<p>{esc(note)}</p>")
    return parts


def sagittal_curves(con, wid: str, variant: str, robot: bool) -> dict:
    """name -> (% of the walk, deg) a walk's left sagittal curve of the mapping's pairs: the
    human's joint angle frame by frame, or the robot's (``robot_trajectories``) times the
    mapping's gain at the human frame each robot sample plays (a slowed robot walk has more)."""
    from pipeline.core import retargeting
    out = {}
    for name, (rt, ht, gain) in retargeting.load_mapping().sagittal.items():
        if robot:
            d = _q(con, "SELECT human_frame AS at, degrees(angle_rad) AS deg FROM robot_trajectories WHERE walk_id = ? "
                        "AND variant = ? AND joint = ? ORDER BY frame", (wid, variant, rt.format(s="l")))
            d["deg"] *= gain
        else:
            d = _q(con, "SELECT frame AS at, degrees(angle_rad) AS deg FROM joint_angles WHERE walk_id = ? AND "
                        "variant = ? AND joint || '_' || dof = ? ORDER BY frame", (wid, variant, ht.format(s="l")))
        span = d["at"].max() - d["at"].min() if len(d) else 0
        out[name] = (100.0 * (d["at"].to_numpy() - d["at"].min()) / (span or 1.0), d.deg.to_numpy())
    return out


def _retarget_figs(con, wid: str, variant: str, rv: str) -> str:
    human, robot = sagittal_curves(con, wid, variant, False), sagittal_curves(con, wid, rv, True)
    figs = [figures.lines([("human", *human[n]), ("robot x gain", *robot[n])],
                          f"left {n}: human vs robot (at the human frame each robot sample plays)", "% of the walk", "deg")
            for n in human if len(human[n][0]) and len(robot[n][0])]
    return f"<div class='figs'>{''.join(figs)}</div>"


def index_page(con, pages: dict, compares: list = (), reference: str | None = None) -> str:
    """The index: captures, subjects and conditions with their quality and, against ``reference``
    (a name gait_scores has), their GPS; the walks, retargets and comparisons; every table
    sortable by a click on a header."""
    scores_sql = ("SELECT capture_id, score_deg AS gps_deg FROM gait_scores WHERE side = 'overall' AND variable = 'GPS' "
                  "AND reference = ?" if reference else "SELECT NULL AS capture_id, NULL::DOUBLE AS gps_deg WHERE false")
    params = [reference] if reference else []
    caps = _q(con, "SELECT c.capture_id, c.subject_id, c.condition, c.trial, c.kind, c.status, c.error, c.frame_count, "
                   "q.status AS quality, round(g.gps_deg, 2) AS gps_deg, q.reasons AS quality_reasons FROM captures c "
                   f"LEFT JOIN ({quality.SUMMARY_SQL}) q USING (capture_id) LEFT JOIN ({scores_sql}) g USING (capture_id) "
                   "ORDER BY c.capture_id", params)
    gps = f" (GPS against {esc(reference)})" if reference else " (gaitware report --reference NAME adds each GPS)"
    parts = [f"<h2>Captures{gps}</h2>",
             table(caps, key=["capture_id"], links={"capture_id": [pages.get(c) for c in caps.capture_id]})]
    subs = _q(con, "SELECT s.subject_id, s.status, s.error, s.sex, s.mass_kg, s.height_m, s.static_capture, "
                   "count(c.capture_id) AS walks, count(c.capture_id) FILTER (WHERE q.status <> 'ok') AS implausible, "
                   "round(avg(g.gps_deg), 2) AS mean_gps_deg FROM subjects s LEFT JOIN captures c ON c.subject_id = "
                   f"s.subject_id AND c.kind = 'dynamic' LEFT JOIN ({quality.SUMMARY_SQL}) q ON q.capture_id = c.capture_id "
                   f"LEFT JOIN ({scores_sql}) g ON g.capture_id = c.capture_id GROUP BY ALL ORDER BY s.subject_id", params)
    conds = _q(con, "SELECT coalesce(c.condition, '(none)') AS condition, count(DISTINCT c.subject_id) AS subjects, "
                    "count(*) AS walks, count(*) FILTER (WHERE q.status <> 'ok') AS implausible, "
                    "round(avg(g.gps_deg), 2) AS mean_gps_deg FROM captures c LEFT JOIN "
                    f"({quality.SUMMARY_SQL}) q USING (capture_id) LEFT JOIN ({scores_sql}) g USING (capture_id) "
                    "WHERE c.kind = 'dynamic' GROUP BY ALL ORDER BY 1", params)
    parts += ["<h2>Subjects</h2>", table(subs, key=["subject_id"]), "<h2>Conditions</h2>",
              table(conds, key=["condition"], name="condition")]
    kq = _q(con, "SELECT capture_id, round(1000 * rms_m, 2) AS marker_rms_mm, round(1000 * max_m, 1) AS marker_max_mm, "
                 "frames_dropped FROM kinematics_quality WHERE marker = 'all' ORDER BY capture_id")
    parts += ["<h2>Kinematic quality</h2>", table(kq, key=["capture_id"], name="quality")]
    res = _q(con, "SELECT capture_id, variant, round(peak_force_n, 1) AS peak_force_n, force_pass, "
                  "round(peak_moment_nm, 1) AS peak_moment_nm, moment_pass FROM residual_summary ORDER BY capture_id, variant")
    parts += ["<h2>Residuals against OpenSim's thresholds (25 N, 75 N m)</h2>", table(res, key=["capture_id", "variant"])]
    walks = _q(con, "SELECT walk_id, variant, body, body_kind, samples, iterations, converged, round(initial_mean_mm, 2) "
                    "AS before_mean_mm, round(final_mean_mm, 3) AS after_mean_mm, round(min_margin_mm, 1) AS min_margin_mm "
                    "FROM walks ORDER BY body_kind, walk_id, variant")
    parts += ["<h2>Stabilized walks</h2>",
              table(walks, key=["walk_id", "variant"], name="walks",
                    links={"walk_id": [walk_name(w, v) for w, v in zip(walks.walk_id, walks.variant)]})]
    rq = _q(con, "SELECT walk_id, variant, round(foot_slide_mm, 4) AS foot_slide_mm, limit_violations, round(min_margin_mm, 1) "
                 "AS min_margin_mm, round(final_mean_mm, 3) AS final_mean_mm, round(corr_hip, 3) AS corr_hip, "
                 "round(corr_knee, 3) AS corr_knee, round(corr_ankle, 3) AS corr_ankle FROM retarget_quality ORDER BY walk_id")
    parts += ["<h2>H7 retargets</h2>", table(rq, key=["walk_id", "variant"],
                                             links={"walk_id": [walk_name(w, v) for w, v in zip(rq.walk_id, rq.variant)]})]
    sim = _q(con, "SELECT walk_id, variant, trajectory, fell, round(time_to_fall_s, 2) AS time_to_fall_s, "
                  "round(cop_rms_mm, 1) AS cop_rms_mm, round(foot_slip_mm, 1) AS foot_slip_mm FROM simulation "
                  "ORDER BY walk_id, variant, trajectory")
    fell = sim[sim.fell & (sim.trajectory == "after")]
    parts += ["<h2>Walks that fell in simulation (as planned)</h2>",
              table(fell, key=["walk_id", "variant"], name="fell",
                    links={"walk_id": [walk_name(w, v) for w, v in zip(fell.walk_id, fell.variant)]})
              if len(fell) else "<p>None.</p>",
              "<h2>Every walk in simulation, as planned (and before stabilization where gaitware simulate --before "
              "stored it; each walk's page replays it)</h2>",
              table(sim, key=["walk_id", "variant", "trajectory"], name="simulation",
                    links={"walk_id": [walk_name(w, v) for w, v in zip(sim.walk_id, sim.variant)]})]
    if compares:
        parts += ["<h2>Comparisons</h2><ul>"] + [f"<li><a href='compare/{esc(c)}'>{esc(c[:-5])}</a></li>"
                                                  for c in compares] + ["</ul>"]
    return page("gaitware: the database at a glance", "".join(parts), 0)


def write_index(con, out: Path, reference: str | None = None) -> None:
    """``index.html``, linking every capture page, walk page and comparison there is."""
    ids = _q(con, "SELECT DISTINCT capture_id FROM kinematics_quality ORDER BY capture_id").capture_id.tolist()
    compares = sorted(p.name for p in (out / "compare").glob("*.html")) if (out / "compare").exists() else []
    store.write_text(out / "index.html", index_page(con, {cid: capture_name(cid) for cid in ids}, compares, reference))


STATE_FILE = ".report_state.json"
# what the pages read from DERIVED: the tables (not their compacted copies, which hold the same
# rows), the catalog's digest of its views, the models, the strips, a synthesized walk's spec;
# and the code and schema that draw them (a reference's condition is a schema file): any of
# these changed draws every page again
READS = ("tables", "state/catalog.json", "state/synthesize", "models", "simulation")
CODE = (Path(__file__).resolve().parents[1], Path(__file__).resolve().parents[2] / "schema")


def _files(root: Path) -> list:
    if root.is_file():
        return [root]
    # not the dot files: an atomic write's temporary file comes and goes mid-run
    return sorted(p for p in root.rglob("*") if p.is_file() and not p.name.startswith(".")
                  and "__pycache__" not in p.parts)


def _digests(roots) -> dict:
    out = {}
    for root in roots:
        for p in _files(root) if root.exists() else []:
            with contextlib.suppress(FileNotFoundError):    # removed while a run goes on: the next build sees it
                out[str(p)] = store.sha256_file(p)
    return out


def _key(digests: dict, reference: str | None) -> str:
    h = hashlib.sha256(json.dumps([reference, simulate.GL_BACKEND is not None]).encode())
    for p in sorted(digests):
        h.update(f"{p}\0{digests[p]}\0".encode())
    return h.hexdigest()


def inputs_key(derived: Path, reference: str | None) -> str:
    """The digest of everything the report reads and of how it is asked for.

    The files under ``READS`` and ``CODE``, by content, not by time: a stage that skips its
    work still rewrites its ``stage_failures`` file with the same bytes. With them, the
    reference asked for and whether strips can be rendered here (OpenGL).

    Parameters
    ----------
    derived : Path
        The DERIVED folder.
    reference : str or None
        The ``--reference`` given.

    Returns
    -------
    str
        A sha256 hex digest.
    """
    return _key(_digests([Path(derived) / r for r in READS] + list(CODE)), reference)


def _unchanged(out: Path, key: str) -> dict | None:
    try:
        state = json.loads((out / STATE_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(state, dict):
        return None
    pages = state.get("pages", []) + ["index.html"]
    if state.get("key") != key or not all((out / p).exists() for p in pages):
        return None
    return state


PAGES_PER_UNIT = 4     # pages drawn on one connection: its opening (50-100 ms) against 1-3 s a page


def _their_scores(ref: dict | None, pages: list) -> dict | None:
    """``ref`` with the scores of these pages' captures only: a unit is sent its own, not the
    whole archive's."""
    if not ref or ref.get("scores") is None or ref["scores"].empty:
        return ref
    ids = [what for kind, what, _, _ in pages if kind == "capture"]
    return ref | {"scores": ref["scores"][ref["scores"].capture_id.isin(ids)]}


def draw_pages(derived: Path, out: Path, pages: list, ref: dict | None, one_thread: bool = False) -> int:
    """Write pages on a connection of their own: a unit of ``build`` (parallel.run_units).

    Parameters
    ----------
    derived : Path
        The DERIVED folder.
    out : Path
        The report's folder.
    pages : list of tuple
        ("capture", capture_id, file name under ``out``, its quality status) or ("walk", its
        ``walks`` row, file name, None).
    ref : dict or None
        The reference (scores.compute), with these captures' scores at least, or None.
    one_thread : bool, default False
        Whether the connection's queries run on one thread (the unit is one of several
        workers'). DuckDB's thread count is its database's: other connections of this process
        to the same file get it too.

    Returns
    -------
    int
        How many pages were written.
    """
    con = catalog.connect(Path(derived))
    if one_thread:      # the workers fill the cores; DuckDB's default is a thread a core in each
        con.execute("SET threads = 1")
    try:
        for kind, what, name, verdict in pages:
            text = (capture_page(con, what, ref, {what: verdict}) if kind == "capture"
                    else walk_page(con, what, derived))
            store.write_text(out / name, text)
    finally:
        con.close()
    return len(pages)


def build(derived: Path, out: Path, reference: str | None = None) -> dict:
    """Every page of the database under ``out``, against ``reference`` (a named reference or an
    SQL condition: scores.resolve) where given, whose tables it writes first; returns the
    counts written and the reference's note (why it has no band, else None). Where nothing it
    reads changed since the last build into ``out`` (``inputs_key``) and its pages are all
    there, it writes nothing and says so (``skipped``); delete ``out/.report_state.json`` to
    draw every page again."""
    out = Path(out)
    digests = _digests([Path(derived) / r for r in READS] + list(CODE))
    key = _key(digests, reference)
    if (state := _unchanged(out, key)) is not None:
        return {"captures": state["captures"], "walks": state["walks"], "reference_note": state["reference_note"],
                "capture_pages": [out / p for p in state["capture_pages"]], "skipped": True}
    (out / STATE_FILE).unlink(missing_ok=True)       # a build that stops midway leaves no state
    ref = None
    if reference is not None:
        con = catalog.connect(Path(derived))
        try:
            ref = scores.compute(con, reference)
        finally:
            con.close()
        scores.write_tables(Path(derived), ref)
    con = catalog.connect(Path(derived))
    try:
        ids = _q(con, "SELECT DISTINCT capture_id FROM kinematics_quality ORDER BY capture_id").capture_id.tolist()
        verdicts = quality.summary(con).set_index("capture_id").status.to_dict()      # read once for every page
        walks = _q(con, "SELECT walk_id, variant FROM walks ORDER BY walk_id, variant")
    finally:
        con.close()
    pages = {cid: capture_name(cid) for cid in ids}
    rows = {(r["walk_id"], r["variant"]): r for r in store.walks(derived)}     # read once: a page may replay its walk
    todo = [("capture", cid, pages[cid], verdicts.get(cid, "ok")) for cid in ids] + [
        ("walk", rows[(w.walk_id, w.variant)], walk_name(w.walk_id, w.variant), None) for w in walks.itertuples()]
    # a few units a worker at least, so that none waits on another's last pages
    size = max(1, min(PAGES_PER_UNIT, len(todo) // (2 * parallel.SETTINGS.jobs)))
    units = [todo[i:i + size] for i in range(0, len(todo), size)]
    workers = parallel.SETTINGS.client is not None or parallel.SETTINGS.jobs > 1
    parallel.run_units("report", [(draw_pages, (Path(derived), out, u, _their_scores(ref, u), workers)) for u in units],
                       noun="pages" if size == 1 else f"groups of up to {size} pages")
    scores.remember(out, ref)
    con = catalog.connect(Path(derived))
    try:
        write_index(con, out, scores.remembered(out))
    finally:
        con.close()
    done = {"captures": len(ids), "walks": len(walks), "reference_note": ref and ref["note"],
            "capture_pages": [pages[cid] for cid in ids],
            "pages": [pages[cid] for cid in ids] + [walk_name(w.walk_id, w.variant) for w in walks.itertuples()]}
    # a reference writes its own tables, which the next build reads: its key is the one after
    # (under the run lock, cli.cmd_report); without one, the key before, which a run writing
    # tables meanwhile cannot make match pages drawn from the older ones
    after = key
    if reference is not None:     # only its own tables and the catalog changed: hashed again, not the rest
        again = [store.table_dir(Path(derived), t) for t in scores.TABLES] + [Path(derived) / "state" / "catalog.json"]
        kept = {p: d for p, d in digests.items() if not any(Path(p) == r or r in Path(p).parents for r in again)}
        after = _key(kept | _digests(again), reference)
    store.write_text(out / STATE_FILE, json.dumps({"key": after} | done))
    return done | {"capture_pages": [out / p for p in done["capture_pages"]], "skipped": False}


def print_pdf(page_path: Path) -> Path:
    """A page printed to PDF beside it (``<page>.pdf``, A4: the pages' print stylesheet) by headless
    Chromium, written beside and renamed into place."""
    import os
    import shutil
    import subprocess
    exe = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
    if exe is None:
        raise RuntimeError("--pdf prints with headless Chromium, which is not installed (Debian: apt-get install "
                           "chromium); the HTML pages are written")
    pdf = page_path.with_suffix(".pdf")
    tmp = pdf.with_name(f".{pdf.name}.{os.getpid()}.tmp")
    done = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-pdf-header-footer",
                           f"--print-to-pdf={tmp}", page_path.resolve().as_uri()], capture_output=True, text=True,
                          timeout=120)
    if not tmp.exists() or tmp.stat().st_size == 0:
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"Chromium did not print {page_path} to PDF: {done.stderr.strip()[-300:]}")
    os.replace(tmp, pdf)
    return pdf


def _selection(con, text: str, include_implausible: bool = False) -> tuple[str, list, str, list]:
    """(label, capture ids, variant, ids left out as implausible) of a filter 'subject=A',
    'capture=C', 'condition=NAME', 'group=REFERENCE' (a named group of schema/references/), with
    ',variant=V'."""
    terms = dict(part.split("=", 1) for part in text.split(",") if "=" in part)
    unknown = set(terms) - {"subject", "capture", "condition", "group", "variant"}
    if unknown or not terms:
        raise ValueError(f"--compare {text!r}: give subject=ID, capture=ID, condition=NAME, group=NAME and/or "
                         "variant=NAME (comma-separated), or walk=ID[,variant=V] for walks")
    sql, params = ("SELECT DISTINCT k.capture_id FROM kinematics_quality k JOIN captures c USING (capture_id) LEFT JOIN "
                   "subjects s USING (subject_id) WHERE true"), []
    if "condition" in terms:
        sql += " AND c.condition = ?"
        params.append(terms["condition"])
    if "group" in terms:
        named = scores.references()
        if terms["group"] not in named:
            raise ValueError(f"--compare {text!r}: no group {terms['group']!r} in schema/references/ ({', '.join(named)})")
        sql += f" AND ({named[terms['group']]['where']})"
    if "subject" in terms:
        # a subject_id, else a name that only one subject goes by
        sid = terms["subject"]
        if _q(con, "SELECT count(*) AS n FROM captures WHERE subject_id = ?", (sid,)).n.iloc[0] == 0:
            named = sorted(_q(con, "SELECT DISTINCT subject_id FROM captures WHERE subject_name = ?", (sid,)).subject_id)
            if len(named) > 1:
                raise ValueError(f"--compare {text!r}: {sid!r} names {len(named)} subjects "
                                 f"({', '.join(named[:6])}); give one subject_id")
            sid = named[0] if named else sid
        sql += " AND c.subject_id = ?"
        params.append(sid)
    if "capture" in terms:
        sql += " AND k.capture_id = ?"
        params.append(terms["capture"])
    ids = _q(con, sql, params).capture_id.tolist()
    if not ids:
        raise ValueError(f"--compare {text!r}: no capture with kinematics matches")
    # the capture's own verdict (its stages, not a robot's retarget of it)
    bad = set(quality.summary(con).query("status != 'ok'").capture_id)
    left_out = [] if include_implausible else [c for c in ids if c in bad]
    ids = [c for c in ids if c not in left_out]
    if not ids:
        raise ValueError(f"--compare {text!r}: every capture it selects is implausible or failed ("
                         f"{', '.join(left_out[:5])}); see capture_quality, or add --include-implausible")
    return text, ids, terms.get("variant", "as_measured"), left_out


def _walk_selection(con, text: str) -> dict:
    """A walk 'walk=ID' with ',variant=V' (default stabilized; a robot's: h7): its walks row and
    its left sagittal curves (deg) over the walk, a robot's through the mapping's gains."""
    terms = dict(part.split("=", 1) for part in text.split(",") if "=" in part)
    wid, variant = terms.get("walk"), terms.get("variant", "stabilized")
    w = _q(con, "SELECT * FROM walks WHERE walk_id = ? AND variant = ?", (wid, variant))
    if w.empty:
        raise ValueError(f"--compare {text!r}: no walk {wid!r} of variant {variant!r} (see SELECT walk_id, variant FROM walks)")
    curves = sagittal_curves(con, wid, variant, robot=w.body_kind.iloc[0] == "robot" and variant != "stabilized")
    return {"label": text, "row": w.iloc[0], "curves": curves}


def _compare_walks(con, a: str, b: str) -> str:
    sel = [_walk_selection(con, a), _walk_selection(con, b)]
    figs = []
    for name in sel[0]["curves"]:
        series = [(s["label"], *s["curves"][name]) for s in sel if name in s["curves"] and len(s["curves"][name][0])]
        figs.append(figures.lines(series, f"left {name}", "% of the walk", "deg"))
    cols = ["body", "body_kind", "steps", "samples", "dt_s", "iterations", "initial_mean_mm", "final_mean_mm",
            "final_max_mm", "min_margin_mm"]
    rows = pd.DataFrame([{"selection": s["label"], **{c: s["row"][c] for c in cols},
                          **{f"peak {n}, deg": float(np.max(v)) if len(v) else np.nan for n, (_, v) in s["curves"].items()}}
                         for s in sel])
    return (f"<p>A: {esc(a)}; B: {esc(b)}. The robot's curves are its joints times the mapping's gains "
            f"(schema/robots/h7_mapping.toml).</p><h2>The two walks</h2>{table(rows, key=['selection'])}"
            f"<h2>Sagittal curves over the walk</h2><div class='figs'>{''.join(figs)}</div>")


def _compare_captures(con, a: str, b: str, include_implausible: bool = False) -> str:
    picked = [_selection(con, a, include_implausible), _selection(con, b, include_implausible)]
    left_out = sorted({c for s in picked for c in s[3]})
    sel = [{"label": lab, "ids": ids, "variant": v, **groups.selection_data(con, ids, v)} for lab, ids, v, _ in picked]
    return groups.page_body(sel, left_out)


def compare(derived: Path, out: Path, a: str, b: str, include_implausible: bool = False) -> Path:
    """A page setting two selections side by side: curves and a table of differences. Walks
    ('walk=ID[,variant=V]', human or robot) compare with walks; captures ('subject=', 'capture=',
    with ',variant=' for the loads' variant) with captures. The index is rebuilt to list it."""
    path = out / "compare" / f"{store.safe_name(a)}_vs_{store.safe_name(b)}.html"
    walks = a.startswith("walk=") or b.startswith("walk=")
    if walks and not (a.startswith("walk=") and b.startswith("walk=")):
        raise ValueError("--compare: a walk compares with a walk (walk=ID[,variant=V] both)")
    con = catalog.connect(Path(derived))
    try:
        body = _compare_walks(con, a, b) if walks else _compare_captures(con, a, b, include_implausible)
        store.write_text(path, page(f"{a} vs {b}", body, 1))
        write_index(con, out, scores.remembered(out))
    finally:
        con.close()
    return path
