"""Stage ``simulate``: every walk of the ``walks`` table replayed in MuJoCo (pipeline/sim/physics.py),
as planned and, where its tables keep it, as it was before stabilization, so that the report can
show what the method buys: ``simulation`` (one row per walk and trajectory), ``simulation_frames``
(the simulated CoP and base per sample) and a PNG strip per walk where the machine can render.
"""
from __future__ import annotations

import ctypes.util
import os
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import store
from pipeline.body import human, robots, sides
from pipeline.core import biped as bp
from pipeline.core import gait_events
from pipeline.io import timing
from pipeline.sim import physics
from pipeline.stages import parallel, retarget
from pipeline.stages.runner import Stage

SIMULATE_VERSION = "10"
STAGE = Stage("simulate", SIMULATE_VERSION, reads=("walks", "pelvis_pose", "joint_angles", "robot_trajectories", "stability", "zmp"),
              writes=("simulation", "simulation_frames", "stage_failures"))
STRIP_FRAMES = 6               # pictures in a walk's PNG strip
STRIP_SIZE = (240, 200)        # width, height of each, px

# offscreen rendering without a display: OSMesa, else EGL (Mesa's renders in software without a
# GPU), on one thread (llvmpipe takes every core otherwise; the run's workers share them out
# already). With neither MuJoCo's default (GLFW) aborts the process, so the strip is skipped.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    _backend = next((b for b, lib in (("osmesa", "OSMesa"), ("egl", "EGL")) if ctypes.util.find_library(lib)), None)
    if _backend:
        os.environ["MUJOCO_GL"] = _backend
        os.environ.setdefault("LP_NUM_THREADS", "1")
GL_BACKEND = os.environ.get("MUJOCO_GL") or ("glfw" if os.environ.get("DISPLAY") else None)


@dataclass(frozen=True)
class SimulateOptions:
    walks: tuple = ()          # walk ids (default: every walk)
    strip: bool = False        # a PNG strip of each walk in the run (--strips); else the report renders the ones it shows
    before: bool = False       # each walk also replayed as before stabilization (--before); else the report replays the ones it shows


def _trajectory(derived: Path, row: dict, model, variant: str, frames: np.ndarray | None = None):
    """(frames, t, Q) of a walk's trajectory ``variant`` (None where its tables do not keep it)."""
    try:
        pose = retarget.walk_rows(derived, "pelvis_pose", row, variant)
        retargeted = row["body_kind"] == "robot" and row["variant"] != "stabilized"
        angles = retarget.walk_rows(derived, "robot_trajectories" if retargeted else "joint_angles", row, variant)
        f, Q = gait_events.configurations_from_tables(model, angles, pose)
    except ValueError:
        return None
    keep = np.isin(f, frames) if frames is not None else np.ones(len(f), bool)
    if frames is not None and keep.sum() != len(frames):
        return None
    t = pose.sort_values("frame")["time_s"].to_numpy()
    return f[keep], t[keep], Q[keep]


def before_variant(row: dict) -> str:
    """The walk's trajectory before stabilization: a capture's is the measured motion."""
    if row["body_kind"] == "capture":
        return "as_measured"
    return "initial" if row["variant"] == "stabilized" else f"{row['variant']}_initial"


def walk(derived: Path, row: dict, before: bool = True) -> tuple:
    """(biped, mass kg, frames, t, {"after": Q, "before": Q or None}, feet down, planned ZMP)
    of a ``walks`` row: the planned (stabilized) trajectory, the one before it (None where its
    tables do not keep it, or ``before`` is False), the soles' planned contact and the target ZMP."""
    if row["body_kind"] == "robot":
        name = row["body"]
        if not (robots.ROBOTS / f"{name}.toml").exists():
            raise ValueError(f"walk {row['walk_id']}: robot {name!r} is not in schema/robots/ (simulate loads robots by name)")
        model, params = robots.load(name)
        b = bp.of_robot(model, params)
        frames, t, Q = _trajectory(derived, row, model, row["variant"])
        down, target = retarget.walk_support(retarget.walk_rows(derived, "stability", row),
                                             retarget.walk_rows(derived, "zmp", row), frames)
    else:
        # the human's walk as the retarget reads it: its tables once, not again here
        model, frames, t, Q, down, target = retarget.human_walk(derived, row)
        b = bp.of_human(model)
    before = _trajectory(derived, row, model, before_variant(row), frames) if before else None
    mass = human.total_mass(model)
    return b, mass, frames, t, {"after": Q, "before": None if before is None else before[2]}, down, target


def _strip(sim: physics.Simulation, Q: np.ndarray) -> bytes:
    """A PNG strip of STRIP_FRAMES pictures of the simulated walk (MuJoCo's offscreen renderer;
    no multisampling, shadows or reflections: in software rendering they cost 5x the picture)."""
    import io

    import mujoco
    from matplotlib import image
    model = mujoco.MjModel.from_xml_string(sim.xml)
    model.vis.quality.offsamples = 0
    data = mujoco.MjData(model)
    parallel.opengl_made()
    renderer = mujoco.Renderer(model, STRIP_SIZE[1], STRIP_SIZE[0])
    cam = mujoco.MjvCamera()
    cam.azimuth, cam.elevation, cam.distance = 90.0, -5.0, 4.0 * max(float(Q[0, 2]), 0.4)
    pics = []
    for q in sim.strip_qpos:
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        cam.lookat[:] = [q[0], q[1], 1.1 * float(Q[0, 2])]
        renderer.update_scene(data, cam)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            renderer.scene.flags[flag] = False
        pics.append(renderer.render())
    renderer.close()
    buf = io.BytesIO()
    image.imsave(buf, np.concatenate(pics, axis=1), format="png")
    return buf.getvalue()


def sole_columns(feet: dict, planned: dict, down: dict) -> dict:
    """simulation_frames' sole columns: each side's planned contact, and the midpoint of its
    heel and toe points as simulated (MuJoCo's sites; NaN after a fall) and as planned
    (Pinocchio's frames), m."""
    out = {}
    for s, side in zip(sides.LETTERS, sides.NAMES):
        sim = (feet[(s, "heel")] + feet[(s, "toe")]) / 2
        plan = (planned[s]["heel"] + planned[s]["toe"]) / 2
        out[f"{side}_down"] = down[s]
        out.update({f"{side}_sole_{a}_m": sim[:, k] for k, a in enumerate("xyz")})
        out.update({f"{side}_planned_sole_{a}_m": plan[:, k] for k, a in enumerate("xyz")})
    return out


NO_GL = ("no PNG strip: MuJoCo cannot render offscreen on this machine (no display, OSMesa or EGL); install "
         "OSMesa (Debian: libosmesa6) or EGL (libegl1), or set MUJOCO_GL")
NOT_RENDERED = "not rendered in the run (gaitware simulate --strips renders it; the report renders the strips it shows)"


def strip_png(derived: Path, row: dict, walked: tuple | None = None) -> bytes | None:
    """The PNG strip of a ``walks`` row's planned walk, rendered now: the walk replayed again
    (the replay is deterministic: the same states as the run's) and drawn. None where MuJoCo
    cannot render offscreen; a renderer that fails raises. ``walked``: its ``walk``, if read."""
    if GL_BACKEND is None:
        return None
    b, mass, _, t, trajs, down, target = walked or walk(derived, row, before=False)
    sim = physics.simulate(b, mass, t, trajs["after"], down, target)
    with timing.part("render"):
        return _strip(sim, trajs["after"])


def _replay(row: dict, which: str, walked: tuple) -> tuple:
    """(``simulation`` row, ``simulation_frames`` rows, the Simulation) of one of a walk's
    trajectories, ``which`` "after" or "before", replayed in MuJoCo."""
    b, mass, frames, t, trajs, down, target = walked
    sim = physics.simulate(b, mass, t, trajs[which], down, target)
    summary = {"walk_id": row["walk_id"], "variant": row["variant"], "trajectory": which,
               "trajectory_variant": row["variant"] if which == "after" else before_variant(row),
               "body": row["body"], "body_kind": row["body_kind"], "body_mass_kg": mass, **sim.summary}
    per_frame = pd.DataFrame({
        "walk_id": row["walk_id"], "variant": row["variant"], "trajectory": which,
        "frame": frames.astype(np.int32), "time_s": t, "cop_x_m": sim.cop[:, 0], "cop_y_m": sim.cop[:, 1],
        "planned_x_m": target[:, 0], "planned_y_m": target[:, 1], "base_x_m": sim.base[:, 0],
        "base_y_m": sim.base[:, 1], "base_z_m": sim.base[:, 2], "tilt_deg": sim.tilt_deg, "load_bw": sim.load,
        "physics_steps": sim.steps.astype(np.int32), "saturated_steps": sim.saturated_steps.astype(np.int32),
        "torque_ratio_max": sim.torque_ratio, **sole_columns(sim.feet, sim.planned_feet, down)})
    return summary, per_frame, sim


def before_replay(derived: Path, row: dict, walked: tuple | None = None) -> tuple | None:
    """A ``walks`` row replayed now as it was before stabilization: (its ``simulation`` row, its
    ``simulation_frames`` rows), the same as ``gaitware simulate --before`` stores (the replay
    is deterministic); None where its tables do not keep that trajectory. ``walked``: its
    ``walk``, if read."""
    walked = walked or walk(derived, row)
    return None if walked[4]["before"] is None else _replay(row, "before", walked)[:2]


def _outputs(derived: Path, row: dict, opts: SimulateOptions, uid: str) -> list:
    """One walk's tables (and its strip): a worker's unit."""
    walked = walk(derived, row, before=opts.before)
    summaries, per_frame, strip, note = [], [], None, None
    for which, Q in walked[4].items():
        if Q is None:
            continue
        summary, frames, sim = _replay(row, which, walked)
        summaries.append(summary)
        per_frame.append(frames)
        if which == "after" and opts.strip:
            if GL_BACKEND is None:      # the strip is optional where nothing can render; a failing renderer is a failure
                note = NO_GL
            else:
                with timing.part("render"):
                    strip = _strip(sim, Q)
    png = f"simulation/{store.safe_name(uid)}.png" if strip else None
    for s in summaries:
        s["strip_png"], s["strip_note"] = png, note if opts.strip else NOT_RENDERED
    out = [("simulation", uid, pd.DataFrame(summaries)), ("simulation_frames", uid, pd.concat(per_frame, ignore_index=True))]
    return out + ([(None, png, strip)] if strip else [])


def run(derived: Path, opts: SimulateOptions = SimulateOptions(), force: bool = False) -> dict:
    """Simulate every walk (or ``opts.walks``) as planned and, with ``opts.before``, before its
    stabilization where kept; a walk whose simulation fails is recorded in ``stage_failures``
    (a fall is a result, not a failure)."""
    from pipeline import store
    from pipeline.stages import runner
    derived = Path(derived).resolve()
    every = store.walks(derived)
    if missing := sorted(set(opts.walks) - {r["walk_id"] for r in every}):
        raise ValueError(f"--walk {missing[0]}: no such walk (gaitware sql \"SELECT DISTINCT walk_id FROM walks\")")
    rows = [r for r in every if not opts.walks or r["walk_id"] in opts.walks]
    units = []
    for row in rows:
        uid = f"{row['walk_id']}.{row['variant']}"
        tables = ("pelvis_pose", "joint_angles", "robot_trajectories", "stability", "zmp")
        files = sorted({f for t in tables for f in retarget.walk_files(derived, t, row)})
        robot = robots.ROBOTS / f"{row['body']}.toml"
        key = {"inputs": [store.sha256_file(f) for f in files], "options": asdict(opts), "version": SIMULATE_VERSION,
               "robot": store.sha256_file(robot) if row["body_kind"] == "robot" and robot.exists() else None}
        units.append(runner.Unit(uid, row["dataset"], key, partial(_outputs, derived, row, opts, uid),
                                 f"walk {row['walk_id']} ({row['variant']})"))
    # a run over some walks (--walk) forgets none of the others
    keep = None if opts.walks else {u.uid for u in units}
    written, failed = runner.refresh_all(derived, "simulate", units, force, noun="walks", keep=keep)
    return {"walks": len(rows), "written": written, "failed": failed, "ok": len(rows) - failed}
