"""Command line: ``gaitware <stage>`` and ``gaitware sql``."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from . import __version__


def _paths(args) -> tuple:
    from . import rawfs
    if rawfs.is_url(args.derived):
        raise ValueError(f"DERIVED {args.derived}: a URL; DERIVED must be a folder (local or a shared "
                         "filesystem): its writes are renames into place, under a lock, and gait.duckdb "
                         "is a database file")
    return (args.raw if rawfs.is_url(args.raw) else Path(args.raw)), Path(args.derived)


FAILURES_SQL = "gaitware sql \"SELECT * FROM stage_failures\""


def _ingest(args, raw, derived) -> list[str]:
    from . import ingest
    s = ingest.run(raw, derived, ingest.IngestOptions(fz_min_n=args.fz_min, zeroing=args.zeroing), force=args.force)
    return [f"ingest: {s['captures']} captures, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"failures: gaitware sql \"SELECT relpath, error FROM captures WHERE status = 'failed'\""]


def _fit_options(args):
    from .fit import FitOptions
    return FitOptions(mass_kg=args.mass, sex=args.sex, height_m=args.height, marker_set=args.marker_set,
                      flat_foot=args.flat_foot, static_shoulders=args.static_shoulders,
                      table_trunk_com=args.table_trunk_com)


def _fit(args, raw, derived) -> list[str]:
    from .fit import run
    s = run(derived, _fit_options(args), force=args.force, raw=raw)
    return [f"fit: {s['subjects']} subjects, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"models in {derived / 'models'}; failures: gaitware sql \"SELECT subject_id, error FROM subjects "
            f"WHERE status = 'failed'\""]


def _stage_line(name: str, s: dict) -> str:
    return (f"{name}: {s['captures']} captures, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"{s['skipped_no_subject']} dynamic captures have no fitted subject; failures: {FAILURES_SQL}")


def _kinematics(args, raw, derived) -> list[str]:
    from . import kinematics
    return [_stage_line("kinematics", kinematics.run(derived, kinematics.KinematicsOptions(cutoff_hz=args.cutoff),
                                                      force=args.force))]


def _gait(args, raw, derived) -> list[str]:
    from . import gait
    return [_stage_line("gait", gait.run(derived, gait.GaitOptions(fz_threshold_n=args.fz_events), force=args.force))]


def _dynamics(args, raw, derived) -> list[str]:
    from . import dynamics
    opts = dynamics.DynamicsOptions(cutoff_hz=args.cutoff, fz_threshold_n=args.fz_events,
                                    loads=tuple(getattr(args, "load", None) or ()),
                                    refit_masses=bool(getattr(args, "refit_masses", False)))
    s = dynamics.run(derived, opts, force=args.force)
    lines = [_stage_line("dynamics", s)]
    for r in s.get("refits", []):
        worst = max(r["scale"].items(), key=lambda kv: abs(kv[1] - 1))
        lines.append(f"dynamics: {r['subject_id']}: masses refitted on {r['frames']} frames, residual force RMS "
                     f"{r['rms_before_n']:.1f} -> {r['rms_after_n']:.1f} N (largest change {worst[0]} x{worst[1]:.2f})")
    return lines


def _synthesize_line(s: dict) -> str:
    return (f"synthesize: {s['walks']} walks, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"results: gaitware sql \"SELECT * FROM walks\"; failures: {FAILURES_SQL}")


def _synthesize(args, raw, derived) -> list[str]:
    from . import synthesize as sy
    if args.command == "all":                       # the default walks
        return [_synthesize_line(sy.run(derived, sy.default_specs(derived), force=args.force))]
    who = {"body": "generic", "height_m": args.height, "mass_kg": args.mass, "sex": args.sex or "M"} \
        if args.height or args.mass else {"body": args.subject or args.robot}
    stairs = None
    if args.stairs:
        try:
            kv = dict(part.split("=") for part in args.stairs.split(","))
            stairs = (float(kv["rise"]), float(kv["run"]), int(kv["steps"]))
        except (KeyError, ValueError) as exc:
            raise ValueError(f"--stairs {args.stairs!r}: give rise=M,run=M,steps=N, e.g. rise=0.16,run=0.28,steps=6") from exc
    spec = sy.WalkSpec(**who, stairs=stairs, load=args.load, from_capture=getattr(args, "from_capture", None),
                       steps=args.steps, step_length_m=args.step_length, swing_s=args.swing,
                       double_support_s=args.double_support, dt_s=args.dt, method=args.method, gain_k=args.gain,
                       tolerance_mm=args.tolerance_mm, max_iterations=args.max_iterations, walk_id=args.walk_id)
    return [_synthesize_line(sy.run(derived, [spec], force=args.force))]


def _stabilize(args, raw, derived) -> list[str]:
    from . import retime
    opts = retime.StabilizeOptions(method=args.method, gain_k=args.gain, tolerance_mm=args.tolerance_mm,
                                   max_iterations=args.max_iterations,
                                   periods=tuple(getattr(args, "period", None) or ()),
                                   step_lengths=tuple(getattr(args, "step_length", None) or ()),
                                   steps=tuple(getattr(args, "repeat_steps", None) or ()),
                                   compensate=getattr(args, "compensate", "trunk"))
    s = retime.run(derived, opts, force=args.force)
    return [_stage_line("stabilize", s) + "; results: gaitware sql \"SELECT * FROM walks WHERE body_kind = 'capture'\""]


def _retarget(args, raw, derived) -> list[str]:
    from . import retarget
    opts = retarget.RetargetOptions(robot=getattr(args, "robot", "h7"), mapping=getattr(args, "mapping", None),
                                    variants=tuple(getattr(args, "variant", None) or ("stabilized",)),
                                    method=args.method, gain_k=args.gain, tolerance_mm=args.tolerance_mm,
                                    max_iterations=args.max_iterations)
    s = retarget.run(derived, opts, force=args.force)
    return [f"retarget: {s['walks']} walks, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"trajectories in {derived / s['robot']}; results: gaitware sql \"SELECT * FROM retarget_quality\"; "
            f"failures: {FAILURES_SQL}"]


def _simulate(args, raw, derived) -> list[str]:
    from . import simulate
    opts = simulate.SimulateOptions(walks=tuple(getattr(args, "walk", None) or ()),
                                    strip=not getattr(args, "no_strip", False))
    s = simulate.run(derived, opts, force=args.force)
    return [f"simulate: {s['walks']} walks, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            "results: gaitware sql \"SELECT walk_id, variant, trajectory, fell, cop_rms_mm, foot_slip_mm FROM "
            f"simulation\"; failures: {FAILURES_SQL}"]


STEPS = {"ingest": [_ingest], "fit": [_fit], "kinematics": [_kinematics], "gait": [_gait],
         "dynamics": [_dynamics], "stabilize": [_stabilize], "synthesize": [_synthesize], "retarget": [_retarget],
         "simulate": [_simulate],
         "all": [_ingest, _fit, _kinematics, _gait, _dynamics, _stabilize, _synthesize, _retarget, _simulate]}


def cmd_stages(args) -> int:
    """The command's stages in order (STEPS) under one lock, then the catalog. A body option no
    body can have is refused before any stage runs."""
    if _fit in STEPS[args.command]:
        from .fit import check_options
        check_options(_fit_options(args), "the command line")
    return _run(args, STEPS[args.command])


def _run(args, steps) -> int:
    """The steps in order under one lock on DERIVED, with the run's workers, then the catalog once."""
    from . import parallel, quality, store
    raw, derived = _paths(args)
    with store.run_lock(derived), parallel.settings(args.jobs, args.scheduler, args.executor):
        for step in steps:
            for line in step(args, raw, derived):
                print(line)
        quality.refresh(derived)
        print(quality_line(derived))
    return 0


def quality_line(derived: Path) -> str:
    """How many captures are ok, implausible and failed, and where to read why."""
    from . import catalog, quality
    con = catalog.connect(derived)
    try:
        n = quality.summary(con)["status"].value_counts()
    finally:
        con.close()
    return (f"quality: {n.get('ok', 0)} captures ok, {n.get('implausible', 0)} implausible, {n.get('failed', 0)} "
            "failed; why: gaitware sql \"SELECT capture_id, stage, status, reasons FROM capture_quality "
            "WHERE status <> 'ok'\"")


def cmd_catalog(args) -> int:
    from . import catalog, store
    _, derived = _paths(args)
    with store.run_lock(derived):
        wrote = catalog.build(derived)
    print(f"catalog: {derived / catalog.DB_NAME} {'rewritten' if wrote else 'unchanged'}")
    return 0


def cmd_sql(args) -> int:
    from . import catalog
    import pandas as pd
    from . import queries
    _, derived = _paths(args)
    if args.queries:
        for name in queries.names():
            print(f"{name}: {queries.description(name)}")
        return 0
    if bool(args.query) == bool(args.named):
        print("sql: give a query, e.g. gaitware sql \"SELECT * FROM captures\", or a named one: "
              "gaitware sql --query NAME (gaitware sql --queries lists them)", file=sys.stderr)
        return 2
    sql = args.query or queries.text(args.named)
    con = catalog.connect(derived)
    try:
        if args.named and not args.include_implausible:
            queries.plausible_only(con)
        df = con.execute(sql).df()
    finally:
        con.close()
    if args.format == "table":
        with pd.option_context("display.max_rows", args.max_rows, "display.max_columns", None,
                               "display.width", 200, "display.max_colwidth", 60):
            print(df.to_string(index=False, max_rows=args.max_rows))
    else:
        out = args.out or "-"
        if args.format == "parquet" and out == "-":
            print("sql: --format parquet needs --out FILE", file=sys.stderr)
            return 2
        if args.format == "csv":
            df.to_csv(sys.stdout if out == "-" else out, index=False)
        elif args.format == "json":
            text = df.to_json(orient="records", indent=1)
            sys.stdout.write(text + "\n") if out == "-" else Path(out).write_text(text)
        else:
            df.to_parquet(out, index=False)
    return 0


def cmd_report(args) -> int:
    from . import report
    _, derived = _paths(args)
    out = Path(args.out)
    if args.compare:
        path = report.compare(derived, out, *args.compare, include_implausible=args.include_implausible)
        print(f"report: {path}")
        return 0
    s = report.build(derived, out)
    print(f"report: {out / 'index.html'}: {s['captures']} capture pages, {s['walks']} walk pages")
    return 0


def cmd_schema(args) -> int:
    from . import schema
    print(schema.markdown())
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitware", description="A digital-human gait database: C3D captures in, "
                                "queryable tables out.")
    p.add_argument("--version", action="version", version=f"gaitware {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--raw", default=os.environ.get("RAW", "raw"), help="capture folder or fsspec URL such as s3://bucket/lab (default: raw, or $RAW)")
    common.add_argument("--derived", default=os.environ.get("DERIVED", "derived"),
                        help="output folder (default: derived, or $DERIVED)")
    common.add_argument("-j", "--jobs", type=int, default=None,
                        help="worker processes for the per-capture stages (default: every core)")
    common.add_argument("--executor", choices=["local", "dask"], default="local",
                        help="local processes, or a dask.distributed cluster (pip install 'gaitware[dask]')")
    common.add_argument("--scheduler", help="with --executor dask: the scheduler's address, e.g. tcp://host:8786 "
                        "(default: a LocalCluster of --jobs workers); DERIVED must be on a filesystem they share")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    ing = sub.add_parser("ingest", parents=[common], help="stage 1: read every C3D/TRC under RAW into tables")
    ing.add_argument("--fz-min", type=float, default=20.0, help="CoP threshold on the normal force, N (default 20)")
    ing.add_argument("--zeroing", choices=["file", "start", "none"], default="file",
                     help="force-plate baseline: FORCE_PLATFORM:ZERO (file), first 0.1 s (start), none")
    ing.add_argument("--force", action="store_true", help="re-read every capture even if unchanged")
    ing.set_defaults(func=cmd_stages)

    fit_opts = argparse.ArgumentParser(add_help=False)
    fit_opts.add_argument("--mass", type=float, help="body mass, kg (overrides the file and the force plates)")
    fit_opts.add_argument("--sex", choices=["F", "M"], help="de Leva table to use (default: the file's, else M)")
    fit_opts.add_argument("--height", type=float, help="stature, m (default: the file's, else from the markers)")
    fit_opts.add_argument("--marker-set", help="force one of schema/markersets/ (default: the one that fits)")
    fit_opts.add_argument("--flat-foot", action="store_true", default=None,
                          help="the feet were flat in the static trial (Plug-in Gait's option): level foot axes")
    fit_opts.add_argument("--static-shoulders", action="store_true", default=None,
                          help="keep the static's shoulder centres (default: moved to where the acromion sits "
                               "while walking, in the subject's first dynamic capture)")
    fit_opts.add_argument("--table-trunk-com", action="store_true", default=None,
                          help="keep de Leva's trunk centre of mass (default: moved over the plates' centre of "
                               "pressure where the subject stands on plates in the static)")

    ft = sub.add_parser("fit", parents=[common, fit_opts], help="stage 2: fit a digital human per subject "
                        "(subjects, segments, fit_residuals, models/<subject>.urdf)")
    ft.add_argument("--force", action="store_true", help="refit every subject even if unchanged")
    ft.set_defaults(func=cmd_stages)

    kin_opts = argparse.ArgumentParser(add_help=False)
    kin_opts.add_argument("--cutoff", type=float, default=6.0,
                          help="low-pass cutoff for markers (and, in dynamics, plates), Hz; 0 = none (default 6)")
    kn = sub.add_parser("kinematics", parents=[common, kin_opts], help="stage 3: inverse kinematics of every "
                        "dynamic capture (joint_angles, pelvis_pose, marker_residuals, kinematics_quality, validation)")
    kn.add_argument("--force", action="store_true")
    kn.set_defaults(func=cmd_stages)

    gait_opts = argparse.ArgumentParser(add_help=False)
    gait_opts.add_argument("--fz-events", type=float, default=20.0, help="plate contact threshold, N (default 20)")
    gt = sub.add_parser("gait", parents=[common, gait_opts], help="stage 4: gait events, cycles and "
                        "time-normalised curves (gait_events, gait_cycles, cycle_curves)")
    gt.add_argument("--force", action="store_true")
    gt.set_defaults(func=cmd_stages)

    dy = sub.add_parser("dynamics", parents=[common, kin_opts, gait_opts], help="stage 5: ZMP, joint loads, "
                        "residuals, stability (zmp, zmp_agreement, joint_loads, residuals, residual_summary, stability)")
    dy.add_argument("--load", action="append", metavar="SITE=MASSkg",
                    help="also compute the walk carrying a rigid mass: hand_left, hand_right, hands or back "
                         "(e.g. hand_right=10kg; repeat for more variants)")
    dy.add_argument("--refit-masses", action="store_true",
                    help="refit segment masses (within +-30%% of de Leva, total fixed) against the plates and "
                         "write the refit_masses variant")
    dy.add_argument("--force", action="store_true")
    dy.set_defaults(func=cmd_stages)

    stab_opts = argparse.ArgumentParser(add_help=False)     # the stabilizer's, for every stage that runs it
    stab_opts.add_argument("--method", choices=["paper", "newton"], default="paper",
                           help="paper: Kagami-Kuffner with gain K; newton: the faster option (default paper)")
    stab_opts.add_argument("--gain", type=float, default=0.6, help="K of the paper's scheme (default 0.6)")
    stab_opts.add_argument("--tolerance-mm", type=float, default=1.0, help="stop when the mean ZMP error is under this")
    stab_opts.add_argument("--max-iterations", type=int, default=20)
    st = sub.add_parser("stabilize", parents=[common, stab_opts],
                        help="stage 6: every captured walk ZMP-stabilized by torso "
                        "compensation (joint_angles, pelvis_pose, zmp, stability, stabilization, walks)")
    st.add_argument("--period", type=float, action="append", metavar="T",
                    help="also a variant re-timed so that every gait cycle lasts T s (repeatable)")
    st.add_argument("--step-length", type=float, action="append", metavar="L",
                    help="also a variant with the foot placements stretched to steps of L m (repeatable)")
    st.add_argument("--steps", type=int, action="append", metavar="N", dest="repeat_steps",
                    help="also a variant of N steps, the first whole gait cycle repeated (repeatable)")
    st.add_argument("--compensate", choices=["trunk", "base"], default="trunk",
                    help="trunk: lumbar flexion and lateral bending, legs as measured (default); base: the "
                         "paper's horizontal upper-body shift with the legs re-solved")
    st.add_argument("--force", action="store_true")
    st.set_defaults(func=cmd_stages)

    sy = sub.add_parser("synthesize", parents=[common, stab_opts],
                        help="stage 7: a walk from footsteps, ZMP-stabilized by "
                        "torso compensation (joint_angles, pelvis_pose, zmp, stability, stabilization, walks)")
    who = sy.add_mutually_exclusive_group()
    who.add_argument("--robot", default="h7", help="a robot of schema/robots/ (default h7)")
    who.add_argument("--subject", help="a fitted subject_id (see SELECT subject_id FROM subjects)")
    sy.add_argument("--height", type=float, help="a generic digital human: stature, m (with --mass, --sex)")
    sy.add_argument("--mass", type=float, help="a generic digital human: mass, kg")
    sy.add_argument("--sex", choices=["F", "M"], help="a generic digital human: de Leva table (default M)")
    sy.add_argument("--steps", type=int, default=4, help="footsteps (default 4; the last closes the feet)")
    sy.add_argument("--step-length", type=float, help="forward advance per step, m (default: robots 0.28, humans 0.30)")
    sy.add_argument("--swing", type=float, help="single support per step, s (default 0.8; a digital human: "
                    "Froude-scaled to its legs)")
    sy.add_argument("--double-support", type=float, help="double support, s (default 0.2; Froude-scaled likewise)")
    sy.add_argument("--stairs", help="up a stair instead: rise=0.16,run=0.28,steps=6 (rise < 0: down)")
    sy.add_argument("--from", dest="from_capture", metavar="CAPTURE",
                    help="instead of footsteps, a captured walk (capture_id) carried over to the body by dynamic "
                         "similarity, then stabilized")
    sy.add_argument("--load", metavar="SITE=MASSkg", help="a digital human carrying a rigid mass: hand_left, "
                    "hand_right, hands or back (e.g. back=3kg)")
    sy.add_argument("--dt", type=float, default=0.05, help="sample step, s (default 0.05, the paper's)")
    sy.add_argument("--walk-id", help="name of the walk (default: from the body and the settings)")
    sy.add_argument("--force", action="store_true")
    sy.set_defaults(func=cmd_stages)

    rt = sub.add_parser("retarget", parents=[common, stab_opts], help="stage 8: every stabilized human walk as a "
                        "re-stabilized robot walk (h7_trajectories, retarget_quality, DERIVED/<robot>/<walk>.mcap)")
    rt.add_argument("--robot", default="h7", help="a robot of schema/robots/ (default h7), or a URDF file "
                    "(then --mapping must describe its legs: see schema/robots/README.md)")
    rt.add_argument("--mapping", help="the human-to-robot mapping, TOML (default schema/robots/<robot>_mapping.toml)")
    rt.add_argument("--variant", action="append", help="the walks' variant(s) to retarget (default stabilized; "
                    "repeatable, e.g. --variant period_1.2s)")
    rt.add_argument("--force", action="store_true")
    rt.set_defaults(func=cmd_stages)

    sm = sub.add_parser("simulate", parents=[common], help="stage 9: every walk replayed in MuJoCo, as planned and "
                        "before stabilization (simulation, simulation_frames, DERIVED/simulation/<walk>.png)")
    sm.add_argument("--walk", action="append", help="only this walk_id (repeatable; default every walk)")
    sm.add_argument("--no-strip", action="store_true", help="no PNG strips (they need OSMesa or EGL)")
    sm.add_argument("--force", action="store_true")
    sm.set_defaults(func=cmd_stages)

    al = sub.add_parser("all", parents=[common, fit_opts, kin_opts, gait_opts, stab_opts],
                        help="run every stage in order (what `make all` calls)")
    al.add_argument("--fz-min", type=float, default=20.0)
    al.add_argument("--zeroing", choices=["file", "start", "none"], default="file")
    al.add_argument("--force", action="store_true")
    al.set_defaults(func=cmd_stages)

    cat = sub.add_parser("catalog", parents=[common], help="rewrite DERIVED/gait.duckdb views (after moving DERIVED)")
    cat.set_defaults(func=cmd_catalog)

    sq = sub.add_parser("sql", parents=[common], help="run SQL against DERIVED/gait.duckdb (read-only)")
    sq.add_argument("query", nargs="?", help="the SQL query")
    sq.add_argument("--query", dest="named", metavar="NAME", help="a named query of schema/queries/ instead")
    sq.add_argument("--queries", action="store_true", help="list the named queries and what each answers")
    sq.add_argument("--format", choices=["table", "csv", "json", "parquet"], default="table")
    sq.add_argument("--out", help="write to FILE instead of standard output")
    sq.add_argument("--max-rows", type=int, default=200, help="rows shown in table format (default 200)")
    sq.add_argument("--include-implausible", action="store_true",
                    help="with --query: keep the captures capture_quality calls implausible (left out by default)")
    sq.set_defaults(func=cmd_sql)

    rp = sub.add_parser("report", parents=[common], help="self-contained HTML reports under --out (default reports/)")
    rp.add_argument("--out", default=os.environ.get("REPORTS", "reports"), help="folder (default reports, or $REPORTS)")
    rp.add_argument("--compare", nargs=2, metavar=("A", "B"),
                    help="a page setting two selections side by side, each subject=ID, capture=ID and/or "
                         "variant=NAME, comma-separated (e.g. --compare variant=as_measured variant=load_back_10kg)")
    rp.add_argument("--include-implausible", action="store_true",
                    help="with --compare: keep the captures capture_quality calls implausible or failed (left out by default)")
    rp.set_defaults(func=cmd_report)

    sc = sub.add_parser("schema", help="print the table contracts (schema/tables.toml) as Markdown")
    sc.set_defaults(func=cmd_schema)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from .store import LockedError
    try:
        return args.func(args)
    except (FileNotFoundError, LockedError, ValueError) as exc:
        print(f"gaitware: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - SQL errors and the like: one line, no traceback
        import duckdb
        if isinstance(exc, duckdb.Error):
            print(f"gaitware sql: {exc}", file=sys.stderr)
            return 2
        raise
