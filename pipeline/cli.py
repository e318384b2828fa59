"""Command line: ``gaitware <stage>`` and ``gaitware sql``."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pipeline import LIMITED_THREADS, __version__


def _derived(args) -> Path:
    from pipeline.io import rawfs
    if rawfs.is_url(args.derived):
        raise ValueError(f"DERIVED {args.derived}: a URL; DERIVED must be a folder (local or a shared "
                         "filesystem): its writes are renames into place, under a lock, and gait.duckdb "
                         "is a database file")
    return Path(args.derived)


def _paths(args) -> tuple:
    """(RAW, DERIVED); RAW: --raw, else $RAW, else (for a command that does not ingest) the RAW
    the last ingest into DERIVED read, else ./raw."""
    from pipeline.io import rawfs
    from pipeline.stages import ingest
    derived = _derived(args)
    raw = getattr(args, "raw", None) or os.environ.get("RAW") or \
        (ingest.recorded_raw(derived) if args.command not in INGESTS else None) or "raw"
    return (raw if rawfs.is_url(raw) else Path(raw)), derived


def _outside_data(path: str, derived: Path, what: str) -> Path:
    """``path`` as a Path, if it lies outside DERIVED and every RAW in sight (the one the last
    ingest read, $RAW, ./raw)."""
    from pipeline.io import rawfs
    from pipeline.stages import ingest
    out = Path(path).resolve()
    raws = [ingest.recorded_raw(derived), os.environ.get("RAW"), "raw" if Path("raw").is_dir() else None]
    for name, folder in [("DERIVED", derived)] + [("RAW", r) for r in raws]:
        if folder and not rawfs.is_url(folder) and (Path(folder).resolve() == out or Path(folder).resolve() in out.parents):
            raise ValueError(f"{what} {path}: inside {name} ({folder}), which gaitware never writes into this way; "
                             "give a path elsewhere")
    return out


def _out_file(path: str, derived: Path) -> Path:
    """sql --out: a file (not a folder) in a folder that exists, outside DERIVED and RAW."""
    out = _outside_data(path, derived, "--out")
    if out.is_dir():
        raise ValueError(f"--out {path}: a folder; give the file to write, e.g. {Path(path) / 'result.csv'}")
    if not out.parent.is_dir():
        raise ValueError(f"--out {path}: the folder {out.parent} does not exist")
    return out


FAILURES_SQL = "gaitware sql \"SELECT * FROM stage_failures\""


def _ingest(args, raw, derived) -> list[str]:
    from pipeline.stages import ingest
    s = ingest.run(raw, derived, ingest.IngestOptions(fz_min_n=args.fz_min, zeroing=args.zeroing), force=args.force)
    return [f"ingest: {s['captures']} captures, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"failures: gaitware sql \"SELECT relpath, error FROM captures WHERE status = 'failed'\""]


def _fit_options(args):
    """FitOptions from the command line: each body option once globally (KG) and/or per subject
    (SUBJECT=KG)."""
    from pipeline.stages.fit import FitOptions
    glob, per = {}, []
    for field, flag in (("mass_kg", "--mass"), ("sex", "--sex"), ("height_m", "--height")):
        for who, value in getattr(args, field) or ():
            if who is not None:
                per.append((who, field, value))
            elif field in glob and glob[field] != value:
                raise ValueError(f"{flag} given twice for every subject ({glob[field]} and {value}); give it once, "
                                 f"or per subject as {flag} SUBJECT_ID=VALUE")
            else:
                glob[field] = value
    return FitOptions(**glob, subjects=tuple(per), override=args.override, marker_set=args.marker_set,
                      flat_foot=args.flat_foot, static_shoulders=args.static_shoulders,
                      table_trunk_com=args.table_trunk_com)


def _fit(args, raw, derived) -> list[str]:
    from pipeline.stages.fit import run
    s = run(derived, _fit_options(args), force=args.force, raw=raw)
    return [f"fit: {s['subjects']} subjects, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"models in {derived / 'models'}; failures: gaitware sql \"SELECT subject_id, error FROM subjects "
            f"WHERE status = 'failed'\""]


def _stage_line(name: str, s: dict) -> str:
    return (f"{name}: {s['captures']} captures, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"{s['skipped_no_subject']} dynamic captures have no fitted subject; failures: {FAILURES_SQL}")


def _kinematics(args, raw, derived) -> list[str]:
    from pipeline.core import joint_angles
    from pipeline.stages import kinematics
    return [_stage_line("kinematics", kinematics.run(derived, joint_angles.KinematicsOptions(cutoff_hz=args.cutoff),
                                                      force=args.force))]


def _gait(args, raw, derived) -> list[str]:
    from pipeline.core import gait_events
    from pipeline.stages import gait
    return [_stage_line("gait", gait.run(derived, gait_events.GaitOptions(fz_threshold_n=args.fz_events), force=args.force))]


def _dynamics(args, raw, derived) -> list[str]:
    from pipeline.core import inverse_dynamics
    from pipeline.stages import dynamics
    opts = inverse_dynamics.DynamicsOptions(cutoff_hz=args.cutoff, fz_threshold_n=args.fz_events,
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
    from pipeline.stages import synthesize as sy
    if args.command == "all":                       # the default walks
        return [_synthesize_line(sy.run(derived, sy.default_specs(derived), force=args.force))]
    from pipeline import store
    from pipeline.body import robots
    if args.subject and args.subject not in store.fitted_subjects(derived):
        raise ValueError(f"--subject {args.subject}: no fitted subject of that id (gaitware sql \"SELECT subject_id "
                         "FROM subjects WHERE status = 'ok'\")")
    if not args.subject and not (robots.ROBOTS / f"{args.robot}.toml").exists():
        raise ValueError(f"--robot {args.robot}: no such robot in {robots.ROBOTS}")
    who = {"body": "generic", "height_m": args.generic_height, "mass_kg": args.generic_mass, "sex": args.sex or "M"} \
        if args.generic_height or args.generic_mass else {"body": args.subject or args.robot}
    spec = sy.WalkSpec(**who, stairs=args.stairs, load=args.load, from_capture=getattr(args, "from_capture", None),
                       steps=args.steps, step_length_m=args.step_length, swing_s=args.swing,
                       double_support_s=args.double_support, dt_s=args.dt, method=args.method, gain_k=args.gain,
                       tolerance_mm=args.tolerance_mm, max_iterations=args.max_iterations, walk_id=args.walk_id)
    return [_synthesize_line(sy.run(derived, [spec], force=args.force))]


def _stabilize(args, raw, derived) -> list[str]:
    from pipeline.core import retime
    from pipeline.stages import stabilize
    opts = retime.StabilizeOptions(method=args.method, gain_k=args.gain, tolerance_mm=args.tolerance_mm,
                                   max_iterations=args.max_iterations,
                                   periods=tuple(getattr(args, "period", None) or ()),
                                   step_lengths=tuple(getattr(args, "step_length", None) or ()),
                                   steps=tuple(getattr(args, "repeat_steps", None) or ()),
                                   compensate=getattr(args, "compensate", None) or retime.StabilizeOptions.compensate,
                                   plant=not getattr(args, "no_plant", False))
    s = stabilize.run(derived, opts, force=args.force)
    return [_stage_line("stabilize", s) + "; results: gaitware sql \"SELECT * FROM walks WHERE body_kind = 'capture'\""]


def _retarget(args, raw, derived) -> list[str]:
    from pipeline.stages import retarget
    opts = retarget.RetargetOptions(robot=getattr(args, "robot", "h7"), mapping=getattr(args, "mapping", None),
                                    variants=tuple(getattr(args, "variant", None) or ("stabilized",)),
                                    method=args.method, gain_k=args.gain, tolerance_mm=args.tolerance_mm,
                                    max_iterations=args.max_iterations)
    s = retarget.run(derived, opts, force=args.force)
    return [f"retarget: {s['walks']} walks, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            f"trajectories in {derived / s['robot']}; results: gaitware sql \"SELECT * FROM retarget_quality\"; "
            f"failures: {FAILURES_SQL}"]


def _simulate(args, raw, derived) -> list[str]:
    from pipeline.stages import simulate
    opts = simulate.SimulateOptions(walks=tuple(getattr(args, "walk", None) or ()),
                                    strip=getattr(args, "strips", False), before=getattr(args, "before", False))
    s = simulate.run(derived, opts, force=args.force)
    return [f"simulate: {s['walks']} walks, {s['ok']} ok, {s['failed']} failed ({s['written']} (re)written); "
            "results: gaitware sql \"SELECT walk_id, variant, trajectory, fell, cop_rms_mm, foot_slip_mm FROM "
            f"simulation\"; failures: {FAILURES_SQL}"]


def _export(args, raw, derived) -> list[str]:
    from pipeline.stages import export
    if args.command == "all" and args.no_export:
        return []
    args_format = getattr(args, "format", "opensim")
    s = export.run(derived, args_format, force=args.force)
    return [f"export {args_format}: {s['subjects']} subjects, {s['subjects_failed']} failed; {s['captures']} captures, "
            f"{s['ok']} ok, {s['failed']} failed ({s['subjects_written']} + {s['written']} (re)written); in "
            f"{derived / 'opensim'}/<subject_id>/ (open the .osim in OpenSim's GUI, then its .trc and _ik.mot; "
            f"the _ik_setup.xml and _id_setup.xml run OpenSim's IK and ID tools); "
            f"failures: {FAILURES_SQL}"]


STEPS = {"ingest": [_ingest], "fit": [_fit], "kinematics": [_kinematics], "gait": [_gait],
         "dynamics": [_dynamics], "stabilize": [_stabilize], "synthesize": [_synthesize], "retarget": [_retarget],
         "simulate": [_simulate], "export": [_export],
         "all": [_ingest, _fit, _kinematics, _gait, _dynamics, _stabilize, _synthesize, _retarget, _simulate, _export]}


INGESTS = ("ingest", "all")       # the commands that read RAW's captures


def cmd_stages(args) -> int:
    """The command's stages in order (STEPS) under one lock, then the catalog. Every value was
    checked by the parser; here, before anything is written: the options no body can have, and
    a RAW or DERIVED that is not there (or holds nothing to work on)."""
    from pipeline.io import rawfs
    from pipeline.stages import ingest
    raw, derived = _paths(args)
    if _fit in STEPS[args.command]:
        from pipeline.stages.fit import check_options
        check_options(_fit_options(args), "the command line")
    if args.command in INGESTS:
        ingest.captures_in(raw)
    elif args.command == "fit" and not rawfs.is_dir(raw):
        raise FileNotFoundError(f"RAW folder {raw} does not exist (fit reads the lab's subject.toml, gaitware.toml "
                                f"and markers.toml there); {ingest.HOW_TO_GIVE_RAW}")
    if args.command not in INGESTS + ("synthesize",):
        _must_hold_a_run(derived)
    return _run(args, STEPS[args.command])


def _must_hold_a_run(derived: Path) -> None:
    from pipeline import store
    if not store.captures_path(derived).exists():
        raise FileNotFoundError(f"DERIVED folder {derived} holds no gaitware run (no tables/captures); give it with "
                                "--derived DIR (or DERIVED=DIR with make), or run gaitware ingest (or make all) first")


def _run(args, steps) -> int:
    """The steps in order under one lock on DERIVED, with the run's workers, then the catalog once."""
    import time

    from pipeline import store
    from pipeline.io import timing
    from pipeline.stages import parallel, profile
    from pipeline.store import quality
    raw, derived = _paths(args)
    jobs, scheduler, executor = (getattr(args, k, d) for k, d in (("jobs", None), ("scheduler", None),
                                                                    ("executor", "local")))
    timing.take()
    t0 = time.perf_counter()
    with store.run_lock(derived), parallel.settings(jobs, scheduler, executor):
        for step in steps:
            with timing.stage(step.__name__.lstrip("_")), timing.part("shell"):
                lines = list(step(args, raw, derived))
            for line in lines:
                print(line)
        with timing.stage("quality"), timing.part("shell"):
            quality.refresh(derived)
            print(quality_line(derived))
        if getattr(args, "profile", False):
            for line in profile.write(derived, timing.take(), time.perf_counter() - t0):
                print(line)
    return 0


def quality_line(derived: Path) -> str:
    """How many captures are ok, implausible and failed, and where to read why."""
    from pipeline.store import catalog, quality
    con = catalog.connect(derived)
    try:
        n = quality.summary(con)["status"].value_counts()
        judged = {what: con.execute("SELECT count(DISTINCT capture_id) FILTER (WHERE status <> 'ok'), count(DISTINCT "
                                    f"capture_id) FROM capture_quality WHERE stage IN ({quality.stage_list(stages)})").fetchone()
                  for what, stages in (("stabilized walks", quality.WALK_STAGES), ("robot retargets", quality.ROBOT_STAGES))}
    finally:
        con.close()
    retargets = "".join(f"; {bad} of {n} captured walks' {what} implausible" for what, (bad, n) in judged.items() if n)
    return (f"quality: {n.get('ok', 0)} captures ok, {n.get('implausible', 0)} implausible, {n.get('failed', 0)} "
            f"failed{retargets}; why: gaitware sql \"SELECT capture_id, stage, status, reasons FROM capture_quality "
            "WHERE status <> 'ok'\"")


def cmd_catalog(args) -> int:
    from pipeline import store
    from pipeline.store import catalog
    derived = _derived(args)
    _must_hold_a_run(derived)
    with store.run_lock(derived):
        wrote = catalog.build(derived)
    print(f"catalog: {derived / catalog.DB_NAME} {'rewritten' if wrote else 'unchanged'}")
    return 0


def cmd_sql(args) -> int:
    """Run statements that only read (queries.check_reads) on a connection that reads DERIVED
    alone (catalog.connect); print or write the last one's result."""
    import pyarrow as pa

    from pipeline.store import catalog, queries, readonly
    derived = _derived(args)
    if args.queries:
        for name in queries.names():
            print(f"{name}: {queries.description(name)}")
        return 0
    if bool(args.query) == bool(args.named):
        print("sql: give a query, e.g. gaitware sql \"SELECT * FROM captures\", or a named one: "
              "gaitware sql --query NAME (gaitware sql --queries lists them)", file=sys.stderr)
        return 2
    sql = args.query or queries.text(args.named)
    readonly.check_reads(sql)
    out = _out_file(args.out, derived) if args.out else None
    if args.format == "parquet" and out is None:
        print("sql: --format parquet needs --out FILE", file=sys.stderr)
        return 2
    _relocatable(derived)
    with catalog.sandbox(derived) as con:
        if args.named and not args.include_implausible:
            queries.plausible_only(con)
        rel = con.sql(sql)
        result = _arrow(rel, args.format) if rel is not None else pa.table({})
    from pipeline.report import tableprint
    if args.format == "table":
        text = tableprint.table(result, args.limit)
    elif args.format == "parquet":
        from pipeline import store
        store.write_parquet(out, result)
        return 0
    else:
        text = tableprint.csv(result) if args.format == "csv" else tableprint.json_records(result)
    if out is None:
        sys.stdout.write(text)
    else:
        from pipeline import store
        store.write_text(out, text)
    return 0


# what text cannot hold from Python's values (infinite dates, years before 1) or Parquet from
# Arrow's (intervals, unions): DuckDB renders these columns as text first
AS_TEXT = ("DATE", "TIME", "INTERVAL", "UNION")
AS_TEXT_IN_PARQUET = ("INTERVAL", "UNION")


def _arrow(rel, fmt: str):
    """The relation's rows as Arrow, the columns the format cannot hold as they are cast to
    text by DuckDB."""
    types = [str(t).upper() for t in rel.types]
    cast = [any(k in t for k in (AS_TEXT_IN_PARQUET if fmt == "parquet" else AS_TEXT)) for t in types]
    if any(cast) and len(set(rel.columns)) == len(rel.columns):
        from pipeline.store.catalog import quote_ident as q
        rel = rel.project(", ".join(f"CAST({q(c)} AS VARCHAR) AS {q(c)}" if k else q(c)
                                    for c, k in zip(rel.columns, cast)))
    return rel.to_arrow_table()


def _relocatable(derived: Path) -> None:
    """Remake a gait.duckdb made by an older gaitware, whose views read the folder they were
    made in, with one line saying so."""
    from pipeline import store
    from pipeline.store import catalog
    if (derived / catalog.DB_NAME).exists() and not catalog.relocatable(derived):
        try:
            with store.run_lock(derived):
                catalog.build(derived, force=True)
        except OSError as exc:
            raise ValueError(f"{derived / catalog.DB_NAME} was made by an older gaitware and names its files where it "
                             f"was made; it cannot be remade here ({exc.strerror}): run gaitware catalog --derived DIR "
                             "where DERIVED can be written") from None
        print(f"catalog: {derived / catalog.DB_NAME} named its files where it was made; remade to read "
              f"{derived.resolve()}", file=sys.stderr)


def cmd_report(args) -> int:
    from pipeline import report, store
    from pipeline.stages import parallel
    derived = _derived(args)
    out = _outside_data(args.out, derived, "--out")
    _relocatable(derived)
    if args.compare and args.reference is not None:
        raise ValueError("--reference draws the capture pages (gaitware report --reference NAME); a comparison "
                         "(--compare) has no reference band: give one or the other")
    if args.compare:
        path = report.compare(derived, out, *args.compare, include_implausible=args.include_implausible)
        print(f"report: {path}")
        if args.pdf:
            print(f"report: {report.print_pdf(path)}")
        return 0
    with parallel.settings(args.jobs, args.scheduler, args.executor):
        if args.reference is not None:
            with store.run_lock(derived):        # it writes reference_curves and gait_scores
                s = report.build(derived, out, args.reference)
        else:
            s = report.build(derived, out)
    if s["skipped"]:
        print(f"report: {out / 'index.html'}: nothing it reads changed since it was drawn: {s['captures']} capture "
              f"pages, {s['walks']} walk pages kept (delete {out / report.STATE_FILE} to draw them again)")
    else:
        print(f"report: {out / 'index.html'}: {s['captures']} capture pages, {s['walks']} walk pages")
    if s["reference_note"]:
        print(f"report: {s['reference_note']}")
    elif args.reference is not None:
        print(f"report: scores against {args.reference}: gaitware sql \"SELECT * FROM gait_scores WHERE variable = 'GPS'\"")
    if args.pdf:
        for i, page in enumerate(s["capture_pages"], 1):
            pdf = report.print_pdf(page)
            print(f"[pdf] {i}/{len(s['capture_pages'])} {pdf.name}", flush=True)
        print(f"report: {len(s['capture_pages'])} capture pages printed to PDF beside their HTML (A4)")
    return 0


def cmd_schema(args) -> int:
    from pipeline.store import schema
    print(schema.markdown())
    return 0


HELP_WIDTH = 100    # columns of the help texts in docs/cli.md, whatever the terminal


def cli_markdown() -> str:
    """docs/cli.md: every command's help, as the parser prints it."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(HELP_WIDTH)
    try:
        parser = build_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # noqa: SLF001 - argparse has no public accessor
        parts = ["# Command line", "",
                 "Rendered from gaitware's argument parser (`pipeline/cli.py`) by `gaitware docs`; a test checks",
                 "that this page is what the code renders.", "",
                 "## `gaitware`", "", "```text", parser.format_help().rstrip(), "```", ""]
        for name, command in sub.choices.items():
            parts += [f"## `gaitware {name}`", "", "```text", command.format_help().rstrip(), "```", ""]
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(parts)


def generated_docs() -> dict:
    """docs/ page name -> its text, for every page rendered from the code."""
    from pipeline.body import human
    from pipeline.store import schema
    tables = "\n".join(["# Tables", "",
                        "The contracts of every derived table, rendered from `schema/tables.toml` (the only place they are",
                        "defined) by `gaitware docs` (`gaitware schema` prints the same); a test checks that this page is",
                        "what the code renders.", "", schema.markdown()])
    return {"tables.md": tables.rstrip("\n") + "\n", "cli.md": cli_markdown(), "body.md": human.body_markdown()}


def cmd_docs(args) -> int:
    out = Path(args.out)
    stale = [name for name, text in generated_docs().items()
             if not (out / name).is_file() or (out / name).read_text() != text]
    if args.check:
        for name in stale:
            print(f"gaitware docs: {out / name} differs from what the code renders; run `gaitware docs --out {out}`",
                  file=sys.stderr)
        return 1 if stale else 0
    out.mkdir(parents=True, exist_ok=True)
    for name, text in generated_docs().items():
        if name in stale:
            (out / name).write_text(text)
    print(f"docs: {len(stale)} of {len(generated_docs())} pages under {out} rewritten")
    if args.validation:
        from pipeline.report import validation
        from pipeline.store import catalog
        derived = Path(args.validation).resolve()
        con = catalog.connect(derived)
        try:
            sets = con.execute("SELECT dataset, count(*) FROM captures GROUP BY ALL ORDER BY ALL").fetchall()
            files = sum(n for _, n in sets)
            page = validation.markdown(con, f"{files} files under RAW (datasets: {', '.join(f'{d} {n}' for d, n in sets)})")
        finally:
            con.close()
        (out / "validation.md").write_text(page)
        print(f"docs: {out / 'validation.md'} written from {derived}")
    return 0


def checked(name: str, integer: bool = False):
    """An argparse type: a number in ranges.RANGES[name], else a usage error naming the range."""
    from pipeline.body import ranges

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if integer else 'a number'}") from None
        why = ranges.problem(name, value)
        if why:
            raise argparse.ArgumentTypeError(why)
        return value
    parse.__name__ = name
    return parse


def per_subject(name: str, choices: tuple = ()):
    """An argparse type for a body value given to every subject (``70``) or to one
    (``SUBJECT_ID=70``): (subject or None, value)."""
    plain = checked(name) if not choices else None

    def parse(text: str):
        who, _, value = text.rpartition("=")
        if choices:
            if value not in choices:
                raise argparse.ArgumentTypeError(f"{value!r} is not one of {', '.join(choices)}")
            return who or None, value
        return who or None, plain(value)
    parse.__name__ = name
    return parse


def load_text(text: str) -> str:
    from pipeline.body import loads
    try:
        loads.parse(text)
    except loads.LoadError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def stairs_text(text: str) -> tuple:
    """rise=M,run=M,steps=N -> (rise, run, steps), each in its range."""
    try:
        kv = dict(part.split("=") for part in text.split(","))
        stairs = (float(kv["rise"]), float(kv["run"]), int(kv["steps"]))
    except (KeyError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r}: give rise=M,run=M,steps=N, e.g. rise=0.16,run=0.28,steps=6") \
            from None
    from pipeline.body import ranges
    for name, value in zip(("stair_rise_m", "stair_run_m", "stair_steps"), stairs):
        if why := ranges.problem(name, value):
            raise argparse.ArgumentTypeError(why)
    return stairs


def marker_set_name(text: str) -> str:
    from pipeline.body import markersets
    known = markersets.names()
    if text not in known:
        raise argparse.ArgumentTypeError(f"no marker set {text!r}; known: {', '.join(known)}")
    return text


def build_parser() -> argparse.ArgumentParser:  # noqa: PLR0915 - the parser: one add_argument after another
    """Each command lists the options it uses, and every value is checked here, before any
    stage runs: a value out of its range is a usage error (exit 2) that changes nothing."""
    p = argparse.ArgumentParser(prog="gaitware", description="A digital-human gait database: C3D captures in, "
                                "queryable tables out.")
    p.add_argument("--version", action="version", version=f"gaitware {__version__}")
    derived_opt = argparse.ArgumentParser(add_help=False)
    derived_opt.add_argument("--derived", default=os.environ.get("DERIVED", "derived"),
                             help="output folder (default: derived, or $DERIVED)")
    raw_opt = argparse.ArgumentParser(add_help=False)
    raw_opt.add_argument("--raw", help="capture folder or fsspec URL such as s3://bucket/lab (default: $RAW, else "
                         "the one the last ingest read, else raw)")
    workers = argparse.ArgumentParser(add_help=False)
    workers.add_argument("-j", "--jobs", type=checked("jobs", integer=True), default=None,
                         help="worker processes for the per-capture units: captures, walks, or a report's pages (default: every core)")
    workers.add_argument("--executor", choices=["local", "dask"], default="local",
                         help="local processes, or a dask.distributed cluster (pip install 'gaitware[dask]')")
    workers.add_argument("--scheduler", help="with --executor dask: the scheduler's address, e.g. tcp://host:8786 "
                         "(default: a LocalCluster of --jobs workers); DERIVED must be on a filesystem they share")
    force = argparse.ArgumentParser(add_help=False)
    force.add_argument("--force", action="store_true", help="redo every unit even if unchanged")
    stage = [derived_opt, workers, force]
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    ingest_opts = argparse.ArgumentParser(add_help=False)
    ingest_opts.add_argument("--fz-min", type=checked("force_threshold_n"), default=20.0,
                             help="CoP threshold on the normal force, N (default 20)")
    ingest_opts.add_argument("--zeroing", choices=["file", "start", "none"], default="file",
                             help="force-plate baseline: FORCE_PLATFORM:ZERO (file), first 0.1 s (start), none")
    ing = sub.add_parser("ingest", parents=[raw_opt, *stage, ingest_opts],
                         help="stage 1: read every C3D/TRC under RAW into tables")
    ing.set_defaults(func=cmd_stages)

    fit_opts = argparse.ArgumentParser(add_help=False)
    fit_opts.add_argument("--mass", dest="mass_kg", action="append", type=per_subject("mass_kg"),
                          metavar="[SUBJECT_ID=]KG",
                          help="body mass: KG for the subjects without one of their own (subject.toml, "
                               "gaitware.toml, the files), SUBJECT_ID=KG for one subject (repeatable)")
    fit_opts.add_argument("--sex", dest="sex", action="append", type=per_subject("sex", ("F", "M")),
                          metavar="[SUBJECT_ID=]F|M", help="de Leva table, as --mass (default: the file's, else M)")
    fit_opts.add_argument("--height", dest="height_m", action="append", type=per_subject("height_m"),
                          metavar="[SUBJECT_ID=]M", help="stature in metres, as --mass (default: the file's, "
                          "else from the markers)")
    fit_opts.add_argument("--override", action="store_true",
                          help="the global --mass, --sex and --height win over the subjects' own values")
    fit_opts.add_argument("--marker-set", type=marker_set_name,
                          help="force one of schema/markersets/ (default: the one that fits)")
    fit_opts.add_argument("--flat-foot", action="store_true", default=None,
                          help="the feet were flat in the static trial (Plug-in Gait's option): level foot axes")
    fit_opts.add_argument("--static-shoulders", action="store_true", default=None,
                          help="keep the static's shoulder centres (default: moved to where the acromion sits "
                               "while walking, in the subject's first dynamic capture)")
    fit_opts.add_argument("--table-trunk-com", action="store_true", default=None,
                          help="keep de Leva's trunk centre of mass (default: moved over the plates' centre of "
                               "pressure where the subject stands on plates in the static)")

    ft = sub.add_parser("fit", parents=[raw_opt, derived_opt, force, fit_opts],
                        help="stage 2: fit a digital human per subject (subjects, segments, fit_residuals, "
                        "models/<subject>.urdf)")
    ft.set_defaults(func=cmd_stages)

    kin_opts = argparse.ArgumentParser(add_help=False)
    kin_opts.add_argument("--cutoff", type=checked("cutoff_hz"), default=6.0,
                          help="low-pass cutoff for markers (and, in dynamics, plates), Hz; 0 = none (default 6)")
    kn = sub.add_parser("kinematics", parents=[*stage, kin_opts], help="stage 3: inverse kinematics of every "
                        "dynamic capture (joint_angles, pelvis_pose, marker_residuals, kinematics_quality, validation)")
    kn.set_defaults(func=cmd_stages)

    gait_opts = argparse.ArgumentParser(add_help=False)
    gait_opts.add_argument("--fz-events", type=checked("force_threshold_n"), default=20.0,
                           help="plate contact threshold, N (default 20)")
    gt = sub.add_parser("gait", parents=[*stage, gait_opts], help="stage 4: gait events, cycles and "
                        "time-normalised curves (gait_events, gait_cycles, cycle_curves)")
    gt.set_defaults(func=cmd_stages)

    dyn_opts = argparse.ArgumentParser(add_help=False)
    dyn_opts.add_argument("--load", action="append", metavar="SITE=MASSkg", type=load_text,
                          help="also compute the walk carrying a rigid mass: hand_left, hand_right, hands or back "
                               "(e.g. hand_right=10kg; repeat for more variants)")
    dyn_opts.add_argument("--refit-masses", action="store_true",
                          help="refit segment masses (within +-30%% of de Leva, total fixed) against the plates and "
                               "write the refit_masses variant")
    dy = sub.add_parser("dynamics", parents=[*stage, kin_opts, gait_opts, dyn_opts], help="stage 5: ZMP, joint "
                        "loads, residuals, stability (zmp, zmp_agreement, joint_loads, residuals, residual_summary, "
                        "stability)")
    dy.set_defaults(func=cmd_stages)

    stab_opts = argparse.ArgumentParser(add_help=False)     # the stabilizer's, for every stage that runs it
    stab_opts.add_argument("--method", choices=["paper", "newton"], default="paper",
                           help="paper: Kagami-Kuffner with gain K; newton: the faster option (default paper)")
    stab_opts.add_argument("--gain", type=checked("gain_k"), default=0.6, help="K of the paper's scheme, in (0, 1] "
                           "(default 0.6)")
    stab_opts.add_argument("--tolerance-mm", type=checked("tolerance_mm"), default=1.0,
                           help="stop when the mean ZMP error is under this, mm (default 1)")
    stab_opts.add_argument("--max-iterations", type=checked("iterations", integer=True), default=20)
    st = sub.add_parser("stabilize", parents=[*stage, stab_opts],
                        help="stage 6: every captured walk ZMP-stabilized by torso "
                        "compensation (joint_angles, pelvis_pose, zmp, stability, stabilization, walks)")
    st.add_argument("--period", type=checked("period_s"), action="append", metavar="T",
                    help="also a variant re-timed so that every gait cycle lasts T s (repeatable)")
    st.add_argument("--step-length", type=checked("step_length_m"), action="append", metavar="L",
                    help="also a variant with the foot placements stretched to steps of L m (repeatable)")
    st.add_argument("--steps", type=checked("repeat_steps", integer=True), action="append", metavar="N",
                    dest="repeat_steps", help="also a variant of N steps, the first whole gait cycle repeated "
                    "(repeatable)")
    st.add_argument("--compensate", choices=["trunk+base", "trunk", "base"], default="trunk+base",
                    help="trunk+base (default): the trunk's lumbar flexion and lateral bending, then the "
                         "paper's horizontal upper-body shift where the trunk's range falls short; trunk or "
                         "base: one alone")
    st.add_argument("--no-plant", action="store_true",
                    help="stabilize the feet as captured instead of planting each stance foot on the floor "
                         "(docs/methods/stabilize.md)")
    st.set_defaults(func=cmd_stages)

    sy = sub.add_parser("synthesize", parents=[derived_opt, force, stab_opts],
                        help="stage 7: a walk from footsteps, ZMP-stabilized by "
                        "torso compensation (joint_angles, pelvis_pose, zmp, stability, stabilization, walks)")
    who = sy.add_mutually_exclusive_group()
    who.add_argument("--robot", default="h7", help="a robot of schema/robots/ (default h7)")
    who.add_argument("--subject", help="a fitted subject_id (see SELECT subject_id FROM subjects)")
    sy.add_argument("--height", dest="generic_height", type=checked("height_m"),
                    help="a generic digital human: stature, m (with --mass, --sex)")
    sy.add_argument("--mass", dest="generic_mass", type=checked("mass_kg"), help="a generic digital human: mass, kg")
    sy.add_argument("--sex", choices=["F", "M"], help="a generic digital human: de Leva table (default M)")
    sy.add_argument("--steps", type=checked("footsteps", integer=True), default=4,
                    help="footsteps (default 4; the last closes the feet)")
    sy.add_argument("--step-length", type=checked("step_length_m"),
                    help="forward advance per step, m (default: robots 0.28, humans 0.30)")
    sy.add_argument("--swing", type=checked("swing_s"), help="single support per step, s (default 0.8; a digital "
                    "human: Froude-scaled to its legs)")
    sy.add_argument("--double-support", type=checked("double_support_s"),
                    help="double support, s (default 0.2; Froude-scaled likewise)")
    sy.add_argument("--stairs", type=stairs_text, help="up a stair instead: rise=0.16,run=0.28,steps=6 (rise < 0: down)")
    sy.add_argument("--from", dest="from_capture", metavar="CAPTURE",
                    help="instead of footsteps, a captured walk (capture_id) carried over to the body by dynamic "
                         "similarity, then stabilized")
    sy.add_argument("--load", metavar="SITE=MASSkg", type=load_text, help="a digital human carrying a rigid mass: "
                    "hand_left, hand_right, hands or back (e.g. back=3kg)")
    sy.add_argument("--dt", type=checked("dt_s"), default=0.05, help="sample step, s (default 0.05, the paper's)")
    sy.add_argument("--walk-id", help="name of the walk (default: from the body and the settings)")
    sy.set_defaults(func=cmd_stages)

    rt = sub.add_parser("retarget", parents=[*stage, stab_opts], help="stage 8: every stabilized human walk as a "
                        "re-stabilized robot walk (robot_trajectories, retarget_quality, DERIVED/<robot>/<walk>.mcap)")
    rt.add_argument("--robot", default="h7", help="a robot of schema/robots/ (default h7), or a URDF file "
                    "(then --mapping must describe its legs: see schema/robots/README.md)")
    rt.add_argument("--mapping", help="the human-to-robot mapping, TOML (default schema/robots/<robot>_mapping.toml)")
    rt.add_argument("--variant", action="append", help="the walks' variant(s) to retarget (default stabilized; "
                    "repeatable, e.g. --variant period_1.2s)")
    rt.set_defaults(func=cmd_stages)

    sm = sub.add_parser("simulate", parents=stage, help="stage 9: every walk replayed in MuJoCo as planned, and with "
                        "--before as it was before stabilization (simulation, simulation_frames, "
                        "DERIVED/simulation/<walk>.png)")
    sm.add_argument("--walk", action="append", help="only this walk_id (repeatable; default every walk)")
    sm.add_argument("--strips", action="store_true", help="render each walk's PNG strip in the run (OSMesa or EGL, "
                    "about 0.2 s a walk); without it the report renders the strips it shows")
    sm.add_argument("--before", action="store_true", help="also replay each walk as it was before stabilization and "
                    "store it (trajectory = 'before'; about a third of the stage's time); without it the report "
                    "replays the walks it shows")
    sm.set_defaults(func=cmd_stages)

    ex = sub.add_parser("export", parents=stage, help="gaitware's results as another tool opens them: opensim, "
                        "each subject's .osim model with each capture's .trc, _ik.mot, _grf.mot + ExternalLoads, _id.sto and "
                        "setups for OpenSim's IK and ID tools (DERIVED/opensim/<subject>/)")
    ex.add_argument("format", choices=["opensim"], help="the tool (opensim: OpenSim 4)")
    ex.set_defaults(func=cmd_stages)

    al = sub.add_parser("all", parents=[raw_opt, *stage, ingest_opts, fit_opts, kin_opts, gait_opts, stab_opts],
                        help="run every stage in order (what `make all` calls)")
    al.add_argument("--strips", action="store_true", help="as gaitware simulate --strips")
    al.add_argument("--before", action="store_true", help="as gaitware simulate --before")
    al.add_argument("--no-export", action="store_true",
                    help="skip the last stage, gaitware export opensim (DERIVED/opensim/)")
    al.add_argument("--profile", action="store_true",
                    help="print where the run's time went, per stage and part, and write the run_profile table")
    al.set_defaults(func=cmd_stages)

    cat = sub.add_parser("catalog", parents=[derived_opt], help="rewrite DERIVED/gait.duckdb's views")
    cat.set_defaults(func=cmd_catalog)

    sq = sub.add_parser("sql", parents=[derived_opt], help="run SQL that reads DERIVED/gait.duckdb (statements "
                        "that would write are refused)")
    sq.add_argument("query", nargs="?", help="the SQL: SELECT, WITH, DESCRIBE, SHOW, SUMMARIZE, EXPLAIN, "
                    "read-only PRAGMAs")
    sq.add_argument("--query", dest="named", metavar="NAME", help="a named query of schema/queries/ instead")
    sq.add_argument("--queries", action="store_true", help="list the named queries and what each answers")
    sq.add_argument("--format", choices=["table", "csv", "json", "parquet"], default="table",
                    help="table (NULL shown as NULL), csv (an empty field), json (null), parquet (needs --out)")
    sq.add_argument("--out", help="write to FILE instead of standard output (never inside DERIVED or RAW)")
    sq.add_argument("--limit", "--max-rows", dest="limit", type=checked("rows", integer=True), default=200,
                    help="rows shown in table format; 0 = all (default 200)")
    sq.add_argument("--include-implausible", action="store_true",
                    help="with --query: keep the captures capture_quality calls implausible (left out by default)")
    sq.set_defaults(func=cmd_sql)

    rp = sub.add_parser("report", parents=[derived_opt, workers], help="self-contained HTML reports under --out "
                        "(default reports/)")
    rp.add_argument("--out", default=os.environ.get("REPORTS", "reports"), help="folder (default reports, or "
                    "$REPORTS; never inside DERIVED or RAW)")
    rp.add_argument("--compare", nargs=2, metavar=("A", "B"),
                    help="a page setting two selections side by side, each subject=ID, capture=ID, condition=NAME, "
                         "group=NAME (of schema/references/) and/or variant=NAME, comma-separated (e.g. --compare "
                         "variant=as_measured variant=load_back_10kg), with B - A, its 95%% CI and an SPM{t} test")
    rp.add_argument("--reference", metavar="NAME", help="a reference group drawn as a grey band behind every curve, "
                    "and each capture's Gait Profile Score against it (gait_scores): a name of schema/references/ "
                    "(everyone, adults) or an SQL condition over captures c and subjects s, e.g. \"s.height_m > 1.6\"; "
                    "at least 3 subjects")
    rp.add_argument("--pdf", action="store_true", help="also print each capture page (or the comparison) to PDF "
                    "beside its HTML, A4, with headless Chromium")
    rp.add_argument("--include-implausible", action="store_true",
                    help="with --compare: keep the captures capture_quality calls implausible or failed (left out by default)")
    rp.set_defaults(func=cmd_report)

    sc = sub.add_parser("schema", help="print the table contracts (schema/tables.toml) as Markdown")
    sc.set_defaults(func=cmd_schema)

    dc = sub.add_parser("docs", help="write the docs/ pages rendered from the code (tables.md, cli.md, body.md)")
    dc.add_argument("--out", default="docs", help="folder (default docs)")
    dc.add_argument("--check", action="store_true", help="write nothing; fail if a page differs from what the code renders")
    dc.add_argument("--validation", metavar="DERIVED",
                    help="also write validation.md from that database's validation table (what make all made)")
    dc.set_defaults(func=cmd_docs)
    return p


OUTPUT_COMMANDS = ("sql", "schema")    # what a reader pipes into head
# BLAS's own threads, one a process unless a run has one worker (-j 1) or the user sets any of
# them: the workers fill the cores, and BLAS's threads then only contend for them (measured: 60
# captures on 2 workers, 56-60 -> 55 s on local processes, 67 -> 61 s on dask; one worker is 2 %
# faster with them; the tables are the same). Set before anything loads numpy (reading some
# options does), so that the workers forked or spawned inherit it.
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads(argv: list[str] | None) -> None:
    """BLAS_THREADS set to one for a command line (``argv``, default the process's) with workers
    of its own: not with ``-j 1``, and not where the user has set any of them. The words are
    only looked at: a bad ``-j`` is the parser's to report."""
    words = sys.argv[1:] if argv is None else argv
    jobs = None
    for k, word in enumerate(words):
        if word in ("-j", "--jobs"):
            jobs = words[k + 1] if k + 1 < len(words) else None
        elif word.startswith(("--jobs=", "-j")):
            jobs = word.split("=", 1)[1] if word.startswith("--jobs=") else word[2:]
    if jobs != "1" and not any(var in os.environ for var in BLAS_THREADS):
        os.environ.update(dict.fromkeys((*BLAS_THREADS, LIMITED_THREADS), "1"))


def main(argv: list[str] | None = None) -> int:
    limit_blas_threads(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from pipeline.store import LockedError
    try:
        return args.func(args)
    except BrokenPipeError:
        # the reader closed the pipe (| head): stop quietly; Python would complain again on exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        if args.command in OUTPUT_COMMANDS:
            return 0
        print(f"gaitware {args.command}: its output was closed, so it stopped; run it again to finish "
              "(what was written stays)", file=sys.stderr)
        return 1
    except (FileNotFoundError, LockedError, ValueError) as exc:
        print(f"gaitware: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - SQL errors and the like: one line, no traceback
        import duckdb
        if isinstance(exc, duckdb.Error):
            gone = any(f'pattern "{f}/' in str(exc) for f in ("tables", "compacted"))
            hint = "; the catalog names files that are gone: run gaitware catalog --derived DIR" if gone else ""
            print(f"gaitware sql: {' '.join(str(exc).split())}{hint}", file=sys.stderr)
            return 2
        raise
