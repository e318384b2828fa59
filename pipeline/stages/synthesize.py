"""Stage ``synthesize``: walks from footsteps, made dynamically stable (Kagami & Kuffner §3.4.1).

For a body (the H7 robot, a fitted subject, or a generic digital human of a given height, mass
and sex) and a footstep plan, build the initial whole-body trajectory and target ZMP
(pipeline/core/footsteps.py), stabilize it by torso compensation (pipeline/core/stabilize.py), and write,
under dataset ``synthetic`` with the walk id as capture id: ``joint_angles`` and ``pelvis_pose``
(variants ``initial`` and ``stabilized``), ``zmp`` (source ``target`` and ``model``),
``stability`` (support polygon margins), ``stabilization`` (the per-iteration log), ``walks``
and, for a digital human, ``joint_loads`` (RNEA with the ground reaction shared between the feet).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import store
from pipeline.body import human, loads, robots, sides
from pipeline.core import biped as bp
from pipeline.core import footsteps, phantom, stabilize, walk_tables
from pipeline.stages.runner import Stage

SYNTHESIZE_VERSION = "9"
STAGE = Stage("synthesize", SYNTHESIZE_VERSION, reads=("subjects", "segments", "captures", "joint_angles", "pelvis_pose", "gait_events"),
              writes=("joint_angles", "pelvis_pose", "zmp", "joint_loads", "stability", "walks", "stabilization",
                      "stage_failures"))
DATASET = "synthetic"
HUMAN_STEP_PER_LEG = 0.36   # a careful digital-human step: 0.30 m for legs of 0.82 m
PAPER_TIMING_S = (0.8, 0.2)  # swing, double support: the paper's
REFERENCE_LEG_M = 0.82       # the leg the paper's timing is taken for, for a digital human


def timing(b: bp.Biped, spec: WalkSpec, kind: str) -> tuple[float, float]:
    """(swing, double support) s. Robots take the paper's; a digital human the paper's scaled
    by dynamic similarity to its leg length L: equal Froude number v^2 / (g L) with step length
    proportional to L (HUMAN_STEP_PER_LEG) makes every duration scale as sqrt(L / L_ref)
    (Alexander 1984, *The gaits of bipedal and quadrupedal animals*), so that joint moments
    scale as m g L and powers as m g^1.5 L^0.5."""
    scale = 1.0 if kind == "robot" else float(np.sqrt((b.thigh_m + b.shank_m) / REFERENCE_LEG_M))
    return (spec.swing_s or PAPER_TIMING_S[0] * scale, spec.double_support_s or PAPER_TIMING_S[1] * scale)


@dataclass(frozen=True)
class WalkSpec:
    body: str = "h7"                  # a robot in schema/robots/, a fitted subject_id, or "generic"
    height_m: float | None = None     # generic digital human
    mass_kg: float | None = None
    sex: str = "M"
    steps: int = 4
    step_length_m: float | None = None
    swing_s: float | None = None      # None: 0.8 s (the paper's), Froude-scaled for a digital human
    double_support_s: float | None = None   # None: 0.2 s, likewise
    stairs: tuple | None = None       # (rise m, run m, treads): up (or down: rise < 0) a straight stair
    load: str | None = None           # a carried load, SITE=MASSkg (pipeline/body/loads.py): hand_right=3kg, back=3kg
    from_capture: str | None = None   # a captured walk (capture_id) carried over to this body
    dt_s: float = 0.05
    method: str = "paper"
    gain_k: float = 0.6
    tolerance_mm: float = 1.0
    max_iterations: int = 20
    walk_id: str | None = None

    def label(self) -> str:
        if self.body == "generic":
            return f"generic_{self.height_m:g}m_{self.mass_kg:g}kg_{self.sex}"
        return self.body

    def id(self) -> str:
        if self.walk_id:
            return store.safe_name(self.walk_id)
        step = f"{self.step_length_m * 1e3:g}mm" if self.step_length_m else "default"
        load = f"-{loads.parse(self.load).name}" if self.load else ""
        if self.from_capture:
            return store.safe_name(f"{self.label()}-from-{self.from_capture}{load}-{self.method}")
        if self.stairs:
            rise, run, treads = self.stairs
            return store.safe_name(f"{self.label()}-stairs{treads}x{rise * 1e3:g}x{run * 1e3:g}mm{load}"
                                   f"-dt{self.dt_s * 1e3:g}ms-{self.method}")
        return store.safe_name(f"{self.label()}-{self.steps}steps-{step}{load}-dt{self.dt_s * 1e3:g}ms-{self.method}")


def body(derived: Path, spec: WalkSpec):
    """(Pinocchio model, biped, kind, model file or None) for a walk's body, carrying the walk's
    load if it has one (the biped's model then includes it; its mass is model mass - load). A
    generic body for a captured walk (``from_capture``) is the capture's subject scaled to the
    height and mass asked (human.scaled), so that the walk carries over exactly."""
    model, biped_, kind, path, lengths = _body(derived, spec)
    if spec.from_capture and kind == "generic":
        src, _, sub = capture_source(derived, spec.from_capture)
        k = spec.height_m / float(sub["height_m"])
        model = human.scaled(src, k, spec.mass_kg / float(sub["mass_kg"]))
        model.name = f"digital_human_{spec.label()}"
        biped_ = bp.of_human(model)
        lengths = {a: v * k for a, v in _lengths(derived, sub["subject_id"]).items()}
    if spec.load:
        if kind == "robot":
            raise ValueError("carried loads are for the digital human (its hands and back)")
        load = loads.parse(spec.load)
        model = loads.with_load(model, loads.points(model, lengths, load))
        biped_ = bp.of_human(model)
    return model, biped_, kind, path


def _body(derived: Path, spec: WalkSpec):
    if (robots.ROBOTS / f"{spec.body}.toml").exists():
        model, params = robots.load(spec.body)
        return model, bp.of_robot(model, params), "robot", robots.ROBOTS / f"{spec.body}.toml", {}
    if spec.body == "generic":
        if not (spec.height_m and spec.mass_kg):
            raise ValueError("a generic body needs --height and --mass (and --sex)")
        if not (0.5 <= spec.height_m <= 2.5 and 5.0 <= spec.mass_kg <= 300.0):
            raise ValueError(f"body of {spec.height_m} m, {spec.mass_kg} kg is out of range (0.5-2.5 m, 5-300 kg)")
        b = phantom.phantom_body(spec.height_m, spec.mass_kg, spec.sex, subject_id=spec.label())
        model = human.build_model(b)
        return model, bp.of_human(model), "generic", None, {k: v.length_m for k, v in b.segments.items()}
    path = derived / "models" / f"{store.safe_name(spec.body)}.urdf"
    if not path.exists():
        raise ValueError(f"no body {spec.body!r}: not a robot in schema/robots/ nor a fitted subject "
                         f"(no {path}); run `gaitware fit`, or use --robot h7 or --height/--mass/--sex")
    model = human.load_urdf(path)
    return model, bp.of_human(model), "subject", path, _lengths(derived, spec.body)


def _lengths(derived: Path, subject_id: str) -> dict:
    """segment -> length (m) of a fitted subject (its ``segments`` rows)."""
    files = list(store.table_dir(derived, "segments").glob(f"*/{store.safe_name(subject_id)}.parquet"))
    seg = store.read_file(files[0]) if files else None
    return dict(zip(seg["segment"], seg["length_m"])) if seg is not None else {}


def foot_slide_m(b: bp.Biped, Q: np.ndarray, walk: footsteps.Walk) -> float:
    """Largest distance of an ankle from its footstep while the foot is down, by Pinocchio's
    forward kinematics of the result (independent of the stabilizer's own kinematics)."""
    import pinocchio as pin
    model, data = b.model, b.model.createData()
    frames = footsteps.foot_frames(walk.feet)
    worst = 0.0
    for i in range(len(Q)):
        pin.forwardKinematics(model, data, Q[i])
        for k, s in enumerate(sides.LETTERS):
            if walk.down[s][i]:
                target = (frames[s][i] @ b.ankle_in_step[s])[:3, 3]
                worst = max(worst, float(np.linalg.norm(data.oMi[int(b.legs.joints[k, bp.CHAIN - 1])].translation - target)))
    return worst


def synthesize(model, b: bp.Biped, spec: WalkSpec, kind: str) -> dict:
    """Every table of one walk (pure: no I/O)."""
    wid = spec.id()
    body_kg = human.total_mass(model) - (loads.parse(spec.load).mass_kg if spec.load else 0.0)
    step = spec.step_length_m or b.step_m or HUMAN_STEP_PER_LEG * (b.thigh_m + b.shank_m)
    swing, double = timing(b, spec, kind)
    # a digital human's foot clearance scales with its legs too (geometric similarity)
    clear = {} if kind == "robot" else {"clearance_m": 0.05 * (b.thigh_m + b.shank_m) / REFERENCE_LEG_M}
    if spec.stairs:
        rise, run, treads = spec.stairs
        fs = footsteps.stairs(b, treads=int(treads), rise_m=rise, run_m=run, swing_s=swing, double_s=double,
                              dt_s=spec.dt_s, **clear)
        step = run
    else:
        fs = footsteps.forward(b, steps=spec.steps, step_m=step, swing_s=swing, double_s=double, dt_s=spec.dt_s,
                               **clear)
    walk = footsteps.plan(b, fs)
    res = stabilize.stabilize(b, walk.Q, footsteps.foot_frames(walk.feet), walk.target, walk.floor_z, spec.dt_s,
                              K=spec.gain_k, tol_m=spec.tolerance_mm * 1e-3, max_iter=spec.max_iterations,
                              method=spec.method)
    tables = walk_tables.tables(model, wid, np.arange(1, len(walk.t) + 1), walk.t, res, walk.target,
                         walk_tables.support(b, walk.planted, walk.down, walk.heel_off),
                         walk.down, "initial", "stabilized", {
                             "body": spec.label(), "body_kind": kind, "body_mass_kg": body_kg, "steps": len(fs.steps),
                             "step_length_m": step, "swing_s": swing, "double_support_s": double, "dt_s": spec.dt_s,
                             "method": spec.method, "gain_k": spec.gain_k if spec.method == "paper" else None,
                             "tolerance_mm": spec.tolerance_mm, "foot_slide_mm": 1e3 * foot_slide_m(b, res.Q, walk)},
                         Q_before=walk.Q)
    if kind != "robot":
        pts = {s: np.array([footsteps.sole_point(b, s, f, 0.95 if h else fs.zmp_along_sole)
                            for f, h in zip(walk.planted[s], walk.heel_off[s])]) for s in sides.LETTERS}
        tables["joint_loads"] = walk_tables.walk_loads(model, wid, walk.t, res.Q, spec.dt_s, walk.down, walk.floor_z, pts, body_kg)
    return tables


def from_capture(model, b: bp.Biped, spec: WalkSpec, kind: str, src_model, rate: float, angles: pd.DataFrame,
                 pose: pd.DataFrame, events: pd.DataFrame) -> dict:
    """Every table of a captured walk carried over to this body by dynamic similarity
    (pipeline/retime.to_body), its feet planted and stabilized as a captured walk is
    (retime.StabilizeOptions' defaults; pure)."""
    from pipeline.core import retime
    frames, t, Q, down = retime.captured_walk(src_model, rate, angles, pose, events, retime.StabilizeOptions().cutoff_hz)
    t2, Q2, d2 = retime.to_body(src_model, model, t, Q, down, rate)
    opts = retime.StabilizeOptions(method=spec.method, gain_k=spec.gain_k, tolerance_mm=spec.tolerance_mm,
                                   max_iterations=spec.max_iterations)
    body_kg = human.total_mass(model) - (loads.parse(spec.load).mass_kg if spec.load else 0.0)
    return retime.stabilized(model, b, spec.id(), "stabilized", "initial", np.arange(1, len(t2) + 1), t2, Q2, d2,
                              opts, spec.label(), body_kind=kind, body_kg=body_kg)


def capture_source(derived: Path, cid: str) -> tuple:
    """(the capture's subject's model, its captures row, its subjects row)."""
    from pipeline import store
    caps = store.read_shared(store.captures_path(derived))
    row = caps[caps.capture_id == cid]
    if row.empty:
        raise ValueError(f"--from {cid}: no such capture (see SELECT capture_id FROM captures)")
    r = row.iloc[0]
    sub = store.fitted_subjects(derived).get(r["subject_id"])
    if sub is None:
        raise ValueError(f"--from {cid}: its subject is not fitted (run gaitware fit)")
    return human.load_urdf(derived / sub["model_path"]), r, sub


SOURCE_TABLES = ("joint_angles", "pelvis_pose", "gait_events")


def _capture_inputs(derived: Path, cid: str) -> tuple:
    """(source model, point rate, joint_angles, pelvis_pose, gait_events, their files) of a capture."""
    from pipeline import store
    src, r, _ = capture_source(derived, cid)
    t = {n: store.read(derived, n, r["dataset"], cid) for n in SOURCE_TABLES}
    if any(v is None for v in t.values()):
        raise ValueError(f"--from {cid}: the capture has no kinematics or gait events yet (run gaitware all)")
    return (src, float(r["point_rate_hz"]), t["joint_angles"], t["pelvis_pose"], t["gait_events"],
            [store.table_path(derived, n, r["dataset"], cid) for n in SOURCE_TABLES])


def default_specs(derived: Path) -> list[WalkSpec]:
    """What ``gaitware all`` synthesizes: the paper's H7 scenario and a walk per fitted subject."""
    from pipeline import store
    return [WalkSpec("h7")] + [WalkSpec(sid) for sid in sorted(store.fitted_subjects(derived))]


def _prepare(derived: Path, spec: WalkSpec):
    """(the walk's key, a function making its tables) once its body and source are found."""
    model, b, kind, path = body(derived, spec)
    if kind == "robot" and spec.from_capture:
        raise ValueError("--from carries a captured walk to a digital human (H7's is the retarget issue)")
    src = _capture_inputs(derived, spec.from_capture) if spec.from_capture else None
    key = {"spec": asdict(spec), "version": SYNTHESIZE_VERSION, "model": store.sha256_file(path) if path else None,
           "source": [store.sha256_file(p) for p in src[-1]] if src else None}
    return key, lambda: from_capture(model, b, spec, kind, *src[:-1]) if src else synthesize(model, b, spec, kind)


def _tables(wid: str, make) -> list:
    return [(name, wid, t) for name, t in make().items()]


def run(derived: Path, specs: list[WalkSpec], force: bool = False) -> dict:
    """Synthesize each walk, skipping those whose spec, model (and source capture) and stage
    version are unchanged; a walk that fails is recorded in ``stage_failures`` and the others go on."""
    from pipeline.stages import runner
    derived = Path(derived).resolve()
    units = []
    for spec in specs:
        wid = spec.id()
        try:
            key, make = _prepare(derived, spec)
        except ValueError as exc:      # no such body or capture: recorded as the walk's failure
            key, make = {"spec": asdict(spec), "version": SYNTHESIZE_VERSION}, runner.failing(exc)
        units.append(runner.Unit(wid, DATASET, key, partial(_tables, wid, make), f"walk {wid}"))
    # specs are what this run asks for: a walk asked for before and not now is kept
    written, failed = runner.refresh_all(derived, "synthesize", units, force, noun="walks")
    return {"walks": len(specs), "written": written, "failed": failed, "ok": len(specs) - failed}
