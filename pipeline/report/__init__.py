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

import html
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import store
from pipeline.report import figures
from pipeline.stages import simulate
from pipeline.store import catalog, quality

SAGITTAL = (("hip", "flexion", "hip flexion"), ("knee", "flexion", "knee flexion"),
            ("ankle", "dorsiflexion", "ankle dorsiflexion"))
CSS = """body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:72em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.2em;font-size:.85em}td,th{border:1px solid #ccc;padding:.2em .5em}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}.fail{color:#b00}.ok{color:#070}
.figs{display:flex;flex-wrap:wrap;gap:1em}.figs svg{max-width:100%;height:auto}nav a{margin-right:1em}
.banner{background:#b00;color:#fff;padding:.6em 1em;border-radius:.3em;margin:.5em 0 1em}.banner li{margin:.2em 0}"""


def _esc(x) -> str:
    return html.escape(str(x))


def cell(v) -> str:
    """A value as a table cell shows it: yes/no, 2 decimals (3 significant digits under 0.01),
    blank for NaN or None, HTML-escaped text."""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return "" if np.isnan(v) else f"{v:.3g}" if abs(v) < 0.01 and v != 0 else f"{v:.2f}"
    return _esc("" if v is None else v)


def table(df: pd.DataFrame, key: list | None = None, links: dict | None = None, name: str = "") -> str:
    """An HTML table; ``key`` columns name each row (data-row="name:a|b", a test finds a row by it),
    ``links`` column -> href per row."""
    if df.empty:
        return "<p><em>none</em></p>"
    head = "".join(f"<th>{_esc(c)}</th>" for c in df.columns)
    rows = []
    for i, r in enumerate(df.itertuples(index=False)):
        attr = f' data-row="{_esc(name + ":" + "|".join(str(getattr(r, k)) for k in key))}"' if key else ""
        cells = []
        for c, v in zip(df.columns, r):
            text = cell(v)
            if links and c in links and links[c][i]:
                text = f'<a href="{_esc(links[c][i])}">{text}</a>'
            cls = ' class="num"' if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else ""
            cells.append(f"<td{cls}>{text}</td>")
        rows.append(f"<tr{attr}>{''.join(cells)}</tr>")
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def page(title: str, body: str, depth: int) -> str:
    home = "../" * depth + "index.html"
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{_esc(title)}</title><style>{CSS}</style>"
            f"</head><body><nav><a href='{home}'>gaitware: index</a></nav><h1>{_esc(title)}</h1>{body}</body></html>")


def _q(con, sql: str, params=()) -> pd.DataFrame:
    return con.execute(sql, list(params)).df()


def capture_name(cid: str) -> str:
    return f"captures/{store.safe_name(cid)}.html"


def walk_name(wid: str, variant: str) -> str:
    return f"walks/{store.safe_name(f'{wid}__{variant}')}.html"


def _in(ids) -> str:
    return "(" + ", ".join("'" + str(i).replace("'", "''") + "'" for i in ids) + ")"


def cycle_angles(con, ids, joint: str, dof: str) -> pd.DataFrame:
    """side, pct, mean and SD (deg) over the captures' cycles of a sided joint's DOF."""
    return _q(con, f"""SELECT side, pct, degrees(avg(angle_rad)) AS mean, degrees(stddev_samp(angle_rad)) AS sd,
                      count(*) AS n FROM cycle_curves WHERE capture_id IN {_in(ids)} AND dof = ?
                      AND joint = CASE side WHEN 'left' THEN ? ELSE ? END GROUP BY ALL ORDER BY side, pct""",
              (dof, f"{joint}_l", f"{joint}_r"))


def cycle_moments(con, ids, joint: str, dof: str, variant: str = "as_measured") -> pd.DataFrame:
    """side, pct, mean and SD (N m/kg) over the captures' cycles (joint_loads on gait_cycles)."""
    return _q(con, f"""SELECT g.side, CAST(round(100.0 * (l.frame - g.start_frame) / (g.end_frame - g.start_frame))
                      AS INTEGER) AS pct, avg(l.torque_nm_per_kg) AS mean, stddev_samp(l.torque_nm_per_kg) AS sd,
                      count(*) AS n
                      FROM joint_loads l JOIN gait_cycles g ON l.walk_id = g.capture_id
                        AND l.frame BETWEEN g.start_frame AND g.end_frame
                      WHERE l.walk_id IN {_in(ids)} AND l.variant = ? AND l.known AND l.dof = ?
                        AND l.joint = CASE g.side WHEN 'left' THEN ? ELSE ? END
                      GROUP BY ALL ORDER BY g.side, pct""", (variant, dof, f"{joint}_l", f"{joint}_r"))


def _sides(df: pd.DataFrame, label: str = "") -> list:
    out = []
    for side in ("left", "right"):
        d = df[df.side == side]
        if len(d):
            out.append((f"{label}{side}".strip(), d.pct.to_numpy(), d["mean"].to_numpy(),
                        np.nan_to_num(d["sd"].to_numpy())))
    return out


def _band_fig(series: list, title: str, ylabel: str) -> str:
    if not series:
        return ""
    x = series[0][1]
    return figures.bands(x, [(lab, np.interp(x, px, m), np.interp(x, px, s)) for lab, px, m, s in series],
                         title, "% of the gait cycle", ylabel)


def _verdict(stage: str, status: str, reasons) -> str:
    return f"<li><b>{_esc(stage)}: {_esc(status)}</b>: {_esc(reasons)}</li>"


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


def capture_page(con, cid: str) -> str:
    cap = _q(con, "SELECT * FROM captures WHERE capture_id = ?", (cid,)).iloc[0]
    parts = [quality_banner(con, cid),
             f"<p>{_esc(cap.relpath)}: {_esc(cap.kind)}, {cap.frame_count} frames at {cap.point_rate_hz:g} Hz, "
             f"{cap.marker_count} markers, {cap.plate_count} plates; subject {_esc(cap.subject_id)}"
             f"{', condition ' + _esc(cap.condition) if isinstance(cap.condition, str) else ''}.</p>"]
    kq = _q(con, """SELECT marker, round(1000 * rms_m, 2) AS rms_mm, round(1000 * max_m, 2) AS max_mm, frames_seen,
                    frames_total, frames_dropped FROM kinematics_quality WHERE capture_id = ?
                    ORDER BY marker = 'all' DESC, rms_m DESC LIMIT 13""", (cid,))
    parts += ["<h2>Markers' quality (inverse kinematics)</h2>", table(kq, key=["marker"])]
    cyc = _q(con, "SELECT side, count(*) AS cycles, round(avg(speed_m_s), 3) AS speed_m_s, round(avg(stride_length_m), 3) "
                  "AS stride_m, round(avg(cadence_steps_min), 1) AS cadence, round(avg(stance_pct), 1) AS stance_pct "
                  "FROM gait_cycles WHERE capture_id = ? GROUP BY side ORDER BY side", (cid,))
    parts += ["<h2>Gait cycles</h2>", table(cyc, key=["side"])]
    angle_figs = [_band_fig(_sides(cycle_angles(con, [cid], j, d)), name, "deg") for j, d, name in SAGITTAL]
    moment_figs = [_band_fig(_sides(cycle_moments(con, [cid], j, d)), f"{name} moment", "N m/kg")
                   for j, d, name in SAGITTAL]
    parts += ["<h2>Joint angles over the gait cycle (mean ± SD over cycles)</h2>",
              f"<div class='figs'>{''.join(angle_figs)}</div>",
              "<h2>Joint moments over the gait cycle (internal, mean ± SD)</h2>",
              f"<div class='figs'>{''.join(moment_figs)}</div>"]
    grf = _q(con, "SELECT plate, time_s, fz_n FROM force_plates_point WHERE capture_id = ? ORDER BY plate, time_s", (cid,))
    z = _q(con, "SELECT source, time_s, x_m, y_m FROM zmp WHERE walk_id = ? AND variant = 'as_measured' "
                "ORDER BY source, time_s", (cid,))
    figs = []
    if len(grf):
        figs.append(figures.lines([(f"plate {p}", d.time_s.to_numpy(), d.fz_n.to_numpy()) for p, d in grf.groupby("plate")],
                                  "vertical ground reaction", "s", "N"))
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
    val = _q(con, "SELECT quantity, joint, dof, plane, reference_output, round(rms, 2) AS rms, round(max_abs, 2) AS "
                  "max_abs, round(corr, 3) AS corr, units, phase, n_frames FROM validation WHERE capture_id = ? "
                  "ORDER BY quantity, plane, joint", (cid,))
    parts += ["<h2>Ours against the vendor's outputs (Plug-in Gait)</h2>", table(val, key=["quantity", "joint", "dof"]),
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
             f"<p>{_esc(w.body)} ({_esc(w.body_kind)}), {w.steps} steps, {w.samples} control points at "
             f"{1e3 * w.dt_s:.3g} ms; method {_esc(w.method)}.</p>"]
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
        parts += [f"<h2>Retargeted to {_esc(r.robot)}</h2>",
                  f"<p><a href='{_esc(Path(walk_name(wid, r.variant)).name)}'>the robot's walk</a></p>",
                  table(rq.drop(columns=["walk_id", "robot"]).round(4), key=["variant"]), _retarget_figs(con, wid, variant,
                                                                                                      r.variant)]
    parts += _simulation(con, row, derived)
    return page(f"Walk {wid} ({variant})", "".join(parts), 1)


SIM_COLUMNS = ("trajectory", "trajectory_variant", "fell", "time_to_fall_s", "distance_m", "planned_distance_m",
               "foot_slip_mm", "cop_rms_mm", "cop_max_mm", "peak_torque_ratio", "peak_torque_joint", "saturated_pct",
               "realtime_x")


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
    replayed = None if (sim.trajectory == "before").any() else simulate.before_replay(derived, row)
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
    verdict = ("<p><b>Fell</b>: " + ", ".join(f"{_esc(r.trajectory)} at {r.time_to_fall_s:.2f} s" for r in fell.itertuples())
               + ".</p>") if len(fell) else "<p>Walked the whole plan without falling.</p>"
    parts = ["<h2>Simulated in MuJoCo (1 kHz, position servos, the base free)</h2>", verdict,
             table(sim[list(SIM_COLUMNS)].round(3), key=["trajectory"]), f"<div class='figs'>{''.join(figs)}</div>"]
    png, note = sim.strip_png.iloc[0], sim.strip_note.iloc[0]
    blob = (Path(derived) / png).read_bytes() if png and (Path(derived) / png).exists() else None
    if blob is None and note == simulate.NOT_RENDERED:
        blob = simulate.strip_png(derived, row)
        note = None if blob else simulate.NO_GL
    if blob:
        data = base64.b64encode(blob).decode()
        parts.append(f"<p><img alt='the simulated walk' src='data:image/png;base64,{data}' style='max-width:100%'></p>")
    elif note:
        parts.append(f"<p>{_esc(note)}</p>")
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


def index_page(con, pages: dict, compares: list = ()) -> str:
    caps = _q(con, "SELECT c.capture_id, c.subject_id, c.condition, c.trial, c.kind, c.status, c.error, c.frame_count, "
                   "q.status AS quality, q.reasons AS quality_reasons FROM captures c LEFT JOIN (" + quality.SUMMARY_SQL + ") q "
                   "USING (capture_id) ORDER BY c.capture_id")
    parts = ["<h2>Captures</h2>",
             table(caps, key=["capture_id"], links={"capture_id": [pages.get(c) for c in caps.capture_id]})]
    subs = _q(con, "SELECT subject_id, status, error, sex, mass_kg, height_m, static_capture FROM subjects ORDER BY subject_id")
    parts += ["<h2>Subjects</h2>", table(subs, key=["subject_id"])]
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
              "<h2>Every walk in simulation, as planned and before stabilization</h2>",
              table(sim, key=["walk_id", "variant", "trajectory"], name="simulation",
                    links={"walk_id": [walk_name(w, v) for w, v in zip(sim.walk_id, sim.variant)]})]
    if compares:
        parts += ["<h2>Comparisons</h2><ul>"] + [f"<li><a href='compare/{_esc(c)}'>{_esc(c[:-5])}</a></li>"
                                                  for c in compares] + ["</ul>"]
    return page("gaitware: the database at a glance", "".join(parts), 0)


def write_index(con, out: Path) -> None:
    """``index.html``, linking every capture page, walk page and comparison there is."""
    ids = _q(con, "SELECT DISTINCT capture_id FROM kinematics_quality ORDER BY capture_id").capture_id.tolist()
    compares = sorted(p.name for p in (out / "compare").glob("*.html")) if (out / "compare").exists() else []
    store.write_text(out / "index.html", index_page(con, {cid: capture_name(cid) for cid in ids}, compares))


def build(derived: Path, out: Path) -> dict:
    """Every page of the database under ``out``; returns the counts written."""
    con = catalog.connect(Path(derived))
    try:
        ids = _q(con, "SELECT DISTINCT capture_id FROM kinematics_quality ORDER BY capture_id").capture_id.tolist()
        pages = {cid: capture_name(cid) for cid in ids}
        for cid in ids:
            store.write_text(out / pages[cid], capture_page(con, cid))
        walks = _q(con, "SELECT walk_id, variant FROM walks ORDER BY walk_id, variant")
        rows = {(r["walk_id"], r["variant"]): r for r in store.walks(derived)}     # read once: a page may replay its walk
        for w in walks.itertuples():
            store.write_text(out / walk_name(w.walk_id, w.variant),
                             walk_page(con, rows[(w.walk_id, w.variant)], derived))
        write_index(con, out)
    finally:
        con.close()
    return {"captures": len(ids), "walks": len(walks)}


def _selection(con, text: str, include_implausible: bool = False) -> tuple[str, list, str, list]:
    """(label, capture ids, variant, ids left out as implausible) of a filter 'subject=A',
    'capture=C', with ',variant=V'."""
    terms = dict(part.split("=", 1) for part in text.split(",") if "=" in part)
    unknown = set(terms) - {"subject", "capture", "variant"}
    if unknown or not terms:
        raise ValueError(f"--compare {text!r}: give subject=ID, capture=ID and/or variant=NAME (comma-separated), "
                         "or walk=ID[,variant=V] for walks")
    sql, params = "SELECT DISTINCT k.capture_id FROM kinematics_quality k JOIN captures c USING (capture_id) WHERE true", []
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
    return (f"<p>A: {_esc(a)}; B: {_esc(b)}. The robot's curves are its joints times the mapping's gains "
            f"(schema/robots/h7_mapping.toml).</p><h2>The two walks</h2>{table(rows, key=['selection'])}"
            f"<h2>Sagittal curves over the walk</h2><div class='figs'>{''.join(figs)}</div>")


def _compare_captures(con, a: str, b: str, include_implausible: bool = False) -> str:
    picked = [_selection(con, a, include_implausible), _selection(con, b, include_implausible)]
    sel = [s[:3] for s in picked]
    left_out = sorted({c for s in picked for c in s[3]})
    # each selection's cycle curves, once: (label, joint) -> (angles, moments)
    curves = {(lab, j): (cycle_angles(con, ids, j, d), cycle_moments(con, ids, j, d, v))
              for lab, ids, v in sel for j, d, _ in SAGITTAL}
    figs = []
    for j, d, name in SAGITTAL:
        figs.append(_band_fig([s for lab, _, _ in sel for s in _sides(curves[lab, j][0], f"{lab} ")], name, "deg"))
        figs.append(_band_fig([s for lab, _, _ in sel for s in _sides(curves[lab, j][1], f"{lab} ")],
                              f"{name} moment", "N m/kg"))
    rows = []
    for lab, ids, v in sel:
        g = _q(con, f"SELECT avg(speed_m_s) s, avg(stride_length_m) l, avg(cadence_steps_min) c FROM gait_cycles "
                    f"WHERE capture_id IN {_in(ids)}").iloc[0]
        row = {"selection": lab, "captures": len(ids), "speed_m_s": g.s, "stride_m": g.l, "cadence": g.c}
        for j, d, name in SAGITTAL:
            ang, mom = curves[lab, j]
            row[f"peak {name}, deg"] = ang["mean"].max() if len(ang) else np.nan
            row[f"peak {name} moment, N m/kg"] = mom["mean"].abs().max() if len(mom) else np.nan
        m = _q(con, f"SELECT min(margin_model_m) m FROM stability WHERE walk_id IN {_in(ids)} AND variant = ?", (v,)).iloc[0]
        row["min ZMP margin, mm"] = 1e3 * m.m if m.m is not None else np.nan
        rows.append(row)
    diff = pd.DataFrame(rows)
    numeric = diff.columns[1:]
    delta = {"selection": "B - A", **{c: diff[c].iloc[1] - diff[c].iloc[0] for c in numeric}}
    note = (f"<p>Left out as implausible or failed (capture_quality; --include-implausible keeps them): "
            f"{_esc(', '.join(left_out))}.</p>" if left_out else "")
    return (f"<p>A: {_esc(a)}; B: {_esc(b)}.</p>{note}<h2>Differences</h2>"
            f"{table(pd.concat([diff, pd.DataFrame([delta])], ignore_index=True), key=['selection'])}"
            f"<h2>Over the gait cycle</h2><div class='figs'>{''.join(figs)}</div>")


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
        write_index(con, out)
    finally:
        con.close()
    return path
