"""OpenSim both ways (issue 23): the shared Plug-in Gait captures measured (ingest to dynamics),
exported (`gaitware export opensim`), then OpenSim's InverseKinematicsTool and
InverseDynamicsTool run on the exported setups and set beside ours (tests/opensim_tools.py); then
our IK's cost minimised with OpenSim's optimiser as Simbody runs it (L-BFGS-B, factr 1e7;
opensim_tools.lbfgsb_sweep) and run on to convergence, beside OpenSim's angles and ours.
Prints `bench: name = value unit`; the worst coordinate over the captures."""
import shutil
import sys
import tempfile
import time
from pathlib import Path

from common import ROOT, SHARED, derived_of

from pipeline import store
from pipeline.stages import dynamics, export, gait, kinematics
from pipeline.store import catalog

sys.path.insert(0, str(ROOT / "tests"))


def main():
    if not (SHARED / "plugingait").exists():
        print(f"bench: {SHARED / 'plugingait'} is absent: the OpenSim benchmark is skipped")
        return
    try:
        import opensim_tools
    except ImportError:
        print("bench: opensim is not installed: the OpenSim benchmark is skipped")
        return
    with tempfile.TemporaryDirectory() as tmp:
        raw, derived = Path(tmp) / "raw", Path(tmp) / "derived"
        shutil.copytree(SHARED / "plugingait", raw / "plugingait")
        derived_of(raw, derived, (kinematics.run, gait.run, dynamics.run))
        t0 = time.perf_counter()
        s = export.run(derived)
        export_s = (time.perf_counter() - t0) / max(s["ok"], 1)
        con = catalog.connect(derived)
        rows = con.execute("SELECT c.capture_id, c.subject_id, s.mass_kg FROM captures c JOIN subjects s USING "
                           "(subject_id) WHERE c.capture_id IN (SELECT walk_id FROM joint_loads) ORDER BY 1").fetchall()
        caps = store.read_file(store.captures_path(derived)).set_index("capture_id")
        ik, ids, stop, converged = [], [], [], []
        for cid, sid, mass in rows:
            folder, name = derived / export.folder(sid), store.safe_name(cid)
            ours, theirs = opensim_tools.run_ik(folder, name)
            rms = opensim_tools.angle_rms_deg(ours, theirs)
            model, problem = opensim_tools.ik_problem(derived, {"capture_id": cid, **caps.loc[cid].to_dict()})
            accuracy = opensim_tools.ik_accuracy(folder, name)
            stopped = opensim_tools.lbfgsb_sweep(model, problem, ours, accuracy)
            r, r_ours = opensim_tools.angle_rms_deg(theirs, stopped), opensim_tools.angle_rms_deg(ours, stopped)
            c = max(rms, key=rms.get)
            stop.append((max(r.values()), max(r, key=r.get), cid, rms[c], c, r[c], r_ours[c]))
            r_conv = opensim_tools.angle_rms_deg(ours, opensim_tools.lbfgsb_sweep(model, problem, ours, accuracy, ftol=1e-12))
            converged.append((max(r_conv.values()), max(r_conv, key=r_conv.get), cid))
            ik.append((max(rms.values()), max(rms, key=rms.get), cid))
            legs = {c: v for c, v in rms.items() if c.split("_")[0] in opensim_tools.LEGS}
            ik_legs = max(legs.values())
            stab = con.execute("SELECT * FROM stability WHERE walk_id = ?", [cid]).df()
            t = opensim_tools.stance_rms_nm_per_kg(*opensim_tools.run_id(folder, name), stab, mass)
            ids.append((max(t.values()), max(t, key=t.get), cid, ik_legs))
        con.close()
    print(f"bench: opensim_export_s_per_capture = {export_s:.3f} s  ({s['ok']} Plug-in Gait captures, "
          f"{s['subjects']} models)")
    w = max(ik)
    print(f"bench: opensim_ik_roundtrip_rms_deg = {w[0]:.2f} deg  (worst coordinate: {w[1]}, {w[2]})")
    print(f"bench: opensim_ik_roundtrip_legs_rms_deg = {max(x[3] for x in ids):.2f} deg  (the legs' worst)")
    w = max(stop)
    print(f"bench: opensim_ik_simbody_stop_vs_opensim_rms_deg = {w[0]:.2f} deg  (our cost, L-BFGS-B stopped as Simbody "
          f"stops it, against OpenSim's angles; worst coordinate: {w[1]}, {w[2]})")
    w = max(stop, key=lambda x: x[3])
    print(f"bench: opensim_ik_simbody_stop_at_worst_deg = {w[5]:.2f} deg  (from OpenSim's, {w[6]:.2f} from ours, where "
          f"ours and OpenSim's are {w[3]:.2f} apart: {w[4]}, {w[2]})")
    w = max(converged)
    print(f"bench: opensim_ik_converged_vs_ours_rms_deg = {w[0]:.2f} deg  (the same run on to convergence, against ours; "
          f"worst coordinate: {w[1]}, {w[2]})")
    w = max(ids)
    print(f"bench: opensim_id_roundtrip_rms_nm_per_kg = {w[0]:.4f} N m/kg  (worst leg coordinate in stance: {w[1]}, "
          f"{w[2]})")


if __name__ == "__main__":
    main()
