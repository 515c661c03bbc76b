"""The oracle (harness.oracle.*) is independent of CasADi (issue 13 item 6), checked in a fresh
interpreter (this test process has CasADi loaded already, so sys.modules here proves nothing):

1. importing every harness.oracle module loads no casadi and, of codegen, only errors, spec and
   robot (the modules without CasADi graphs);
2. with casadi then made unimportable, the oracle does its job: the reference model, the
   trajectory, the three reference controllers and the plant run a few sampled ticks on
   planar3-line, so no import inside a function reaches CasADi either.

The import rules themselves are checked statically in tests/test_architecture.py.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import importlib, json, pkgutil, sys
import harness.oracle
mods = sorted(m.name for m in pkgutil.iter_modules(harness.oracle.__path__))
for m in mods:
    importlib.import_module("harness.oracle." + m)
report = {"oracle": mods, "casadi": sorted(k for k in sys.modules if k.split(".")[0] == "casadi"),
          "codegen": sorted(k for k in sys.modules if k.split(".")[0] == "codegen")}

sys.modules["casadi"] = None          # from here on `import casadi` raises ImportError
import numpy as np
from codegen import spec
from harness.oracle.controllers import make_controller
from harness.oracle.loop import ideal_loop, sampled_ticks
from harness.oracle.plant import Plant, Sensor
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory

ticks = {}
for scheme in ("le-online", "le-desired", "ne"):
    s = spec.load("planar3-line").with_overrides([f'controller.scheme="{scheme}"'])
    ref = Reference.from_spec(s)
    traj = Trajectory(s, ref)
    ctrl = make_controller(s, ref, traj)
    plant = Plant(s, ref.robot, ref.surfaces, ref.dep, ref.ind)
    d0 = traj.desired(0.0)
    q0, dq0, _ = ref.complete(d0["q2"], np.zeros(ref.m), None, d0["q"][ref.dep])
    tau0 = ideal_loop(ctrl, plant.response(q0, dq0), 0.0, q0, dq0, ctrl.state(0.0, q0, dq0))[0]
    run = list(sampled_ticks(plant, Sensor(s, "sampled"), ctrl, plant.initial_state(q0, dq0),
                             tau0, 1e-3, 2, 5))
    assert all(np.all(np.isfinite(t.tau)) for t in run)
    ticks[scheme] = len(run)
report["ticks"] = ticks
report["casadi_after"] = sys.modules["casadi"] is None
print(json.dumps(report))
"""


def test_the_oracle_runs_without_casadi():
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    report = json.loads(res.stdout.splitlines()[-1])
    assert {"reference", "trajectory", "plant", "controllers", "loop"} <= set(report["oracle"])
    assert report["casadi"] == []
    assert set(report["codegen"]) <= {"codegen", "codegen.errors", "codegen.spec",
                                      "codegen.robot", "codegen.estimates", "codegen.limits",
                                      "codegen.status"}, report["codegen"]
    assert report["ticks"] == {"le-online": 6, "le-desired": 6, "ne": 6}
    assert report["casadi_after"]
