"""The le-desired table study of `ahc bench` (Panda): each storage option's memory over the
spec's 10 s at 1 kHz (built by codegen.emit.table, no C), the step time of the compiled
controller on a short table (in cache), the bandwidth bound of streaming the long one from
memory (its bytes a step over the measured memcpy bandwidth), the torque's deviation from the
dense table's along the same states, and tracking in a short sampled simulation with the
compiled controller."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from codegen.model import build as build_model

from . import cases, driver

STORAGE_OPTIONS = (("dense", 1), ("sparse", 1), ("float32", 1), ("sparse", 10), ("float32", 10))
# short tags: the controller name (robot, scheme, profile and tag) stays within 40 characters
_TAG = {"dense": "d", "sparse": "s", "float32": "f"}
# The sampled le-desired Panda run diverged within 30 ms at the earlier spec gains K_p = 100,
# K_v = 20 (Python and C controller alike: dt eig(Mbar^-1 K_v) > 2, not the table); the
# tracking comparison of the storage options pins these gains so it does not depend on the spec.
SIM_GAINS = ("gains.K_p=20.0", "gains.K_v=5.0")


def walk_torques(ctrl: cases.Controller, states: dict) -> np.ndarray:
    """(N, n) torques of NAME_step along the embedded table (ref = NULL) from theta0, fed with
    the given states in order (re-initialised where the table ends): the open-loop effect of a
    table option on the control signal."""
    from harness.compiled.cload import CLibrary
    cc = CLibrary(ctrl.directory).controller()
    steps = ctrl.manifest["table"]["steps"]
    out = []
    for i, (q, dq, f) in enumerate(zip(states["q"], states["dq"], states["force"])):
        if i % steps == 0:
            cc.init()
        status, tau = cc.step_raw(q, dq, f, None)
        if status != 0:
            raise RuntimeError(f"{ctrl.name}: status {status} on a valid state")
        out.append(tau)
    return np.array(out)


def storage_study(case: cases.Case, work: Path, st, bw: dict | None,
                  profile: str = "native") -> list[dict]:
    from codegen.emit.table import build_table
    from codegen.laws import build_law
    from harness.compiled.generate import sample_desired
    from harness.sim.simulate import run as simulate_run
    base = case.spec.with_overrides(['controller.scheme="le-desired"'])
    full = sample_desired(build_model(base))             # trajectory.duration at the rate
    states = cases.make_states(case, st.states, seed=5, times=cases.walk_times(
        case, st.states, float(base["trajectory.duration"])))
    records, taus = [], {}
    for storage, k in STORAGE_OPTIONS:
        sets = [f'table.storage="{storage}"', f"table.decimation={k}"]
        sp = base.with_overrides(sets)
        mdl = build_model(sp)
        tab = build_table(build_law(mdl), full)
        rec = {"kind": "storage", "robot": case.robot, "n": mdl.n, "storage": storage,
               "decimation": k, "profile": profile,
               "duration_s": float(sp["trajectory.duration"]),
               "rate": float(sp["controller.rate"]), "samples": tab.samples,
               "table_bytes": tab.table_bytes,
               "bytes_per_control_step": tab.table_bytes / tab.steps,
               "bytes_per_stored_sample": tab.table_bytes / tab.samples,
               "lossless": storage != "float32" and k == 1}
        if bw is not None:
            # decimated: consecutive steps share their two stored samples, so a step streams
            # bytes_per_control_step on average
            rec["bandwidth_bound_ns"] = rec["bytes_per_control_step"] / bw["copy_gb_per_s_median"]
        cases._log(f"storage {storage} k={k}: generate + build + time")
        got = cases.generate_and_build(case, "le-desired", work, st, profile=profile,
                                       sets=tuple(sets), tag=f"{_TAG[storage]}{k}")
        if isinstance(got, cases.Controller):
            sfile = work / "states" / f"{case.robot}-walk.bin"
            chk = driver.check_states(got, sfile)
            out = driver.run_driver(got.driver, ["time", str(sfile), str(st.repeats * st.rounds),
                                                 repr(st.target_ms)])
            rec.update(ns_per_call_median=out["ns_per_call_median"],
                       ns_per_call_min=out["ns_per_call_min"],
                       ns_per_call_max=out["ns_per_call_max"], repeats=out["repeats"],
                       nonzero_status=out["nonzero"] + chk["nonzero"])
            taus[(storage, k)] = walk_torques(got, states)
            ref_tau = taus.get(("dense", 1))
            if ref_tau is not None:
                rec["torque_deviation_vs_dense"] = float(
                    np.max(np.linalg.norm(taus[(storage, k)] - ref_tau, axis=1))
                    / np.max(np.linalg.norm(ref_tau, axis=1)))
        else:
            rec["skipped"] = got["skipped"]
        cases._log(f"storage {storage} k={k}: sampled simulation, {st.sim_duration} s, "
                   f"C controller")
        try:
            res = simulate_run(sp.with_overrides(['sim.sensor="sampled"', *SIM_GAINS]),
                               duration=st.sim_duration, controller="c", progress=False,
                               diagnostics=False)
            s = res.summary
            rec["tracking"] = {k2: s[k2] for k2 in ("position_error_rms_last_s",
                                                    "force_error_rms", "diverged",
                                                    "diverged_at", "simulated_s")}
            rec["tracking"].update(controller="c", gains=list(SIM_GAINS))
        except Exception as e:  # noqa: BLE001 -- reported, not fatal to the benchmark
            rec["tracking"] = {"error": str(e).splitlines()[0][:200]}
        records.append(rec)
    return records
