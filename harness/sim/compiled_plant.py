"""A compiled twin of the reference plant, for long sampled runs (the soak, stability boundaries,
studies): the KKT formulation of harness.oracle.plant (Baumgarte alpha = beta = 20 1/s, RK4 with
the torque held) written as one CasADi graph, emitted as C, compiled and loaded.

It is not an oracle: its dynamics come from codegen's CasADi graphs (rnea and M of
codegen.dynamics, phi of codegen.constraint), the code the controllers are generated from. So
it serves only where the question is what a long closed loop does, never to check a
controller, and tests/test_compiled_plant.py holds it to the Pinocchio plant (harness.oracle)
over a closed-loop run. Its true parameters (theta, friction) are inputs: one build serves
every [plant] of a robot and surfaces; builds are cached by the hash of what they depend on.

State x = [q; dq] (2n). `step(x, tau)` -> x after one control period, `force(x, tau)` -> the
normal force (r,) under tau at x; the same API as the reference plant for sampled_ticks.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from codegen import constraint, dynamics
from codegen.model import Model
from harness.oracle.plant import BAUMGARTE_ALPHA, BAUMGARTE_BETA, Plant, true_theta
from harness.oracle.reference import Reference

SX, MX = ca.SX, ca.MX
CACHE = Path(os.environ.get("AHC_CACHE", Path.home() / ".cache" / "ahc")) / "plants"


def _dynamics(model: Model) -> ca.Function:
    """(x, tau, theta, D) -> (xdot, f): the KKT system
    [M -Phi^T; Phi 0] [ddq; f] = [tau - C dq - G - D dq; -dPhi dq - 2 a Phi dq - b^2 phi]."""
    rob, n, r = model.robot, model.n, model.r
    x, tau = SX.sym("x", 2 * n), SX.sym("tau", n)
    theta, D = SX.sym("theta", 10 * n), SX.sym("D", n)
    q, dq = x[:n], x[n:]
    M = dynamics.mass_matrix(rob, q, theta)
    b = dynamics.rnea(rob, q, dq, SX.zeros(n), theta) + D * dq
    ph = constraint.phi(rob, model.surfaces, q)
    Phi = ca.jacobian(ph, q)
    dPhi_dq = ca.jtimes(Phi @ dq, q, dq)
    K = ca.vertcat(ca.horzcat(M, -Phi.T), ca.horzcat(Phi, SX.zeros(r, r)))
    rhs = ca.vertcat(tau - b, -dPhi_dq - 2 * BAUMGARTE_ALPHA * (Phi @ dq)
                     - BAUMGARTE_BETA ** 2 * ph)
    sol = ca.solve(K, rhs)
    return ca.Function("plant_dynamics", [x, tau, theta, D], [ca.vertcat(dq, sol[:n]), sol[n:]])


def _step_function(model: Model, dt: float, substeps: int) -> ca.Function:
    dyn = _dynamics(model)
    n = model.n
    x, tau = MX.sym("x", 2 * n), MX.sym("tau", n)
    theta, D = MX.sym("theta", 10 * n), MX.sym("D", n)
    h = dt / substeps
    xk = x
    for _ in range(substeps):
        k1 = dyn(xk, tau, theta, D)[0]
        k2 = dyn(xk + 0.5 * h * k1, tau, theta, D)[0]
        k3 = dyn(xk + 0.5 * h * k2, tau, theta, D)[0]
        k4 = dyn(xk + h * k3, tau, theta, D)[0]
        xk = xk + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("plant_step", [x, tau, theta, D], [xk])
    force = ca.Function("plant_force", [x, tau, theta, D], [dyn(x, tau, theta, D)[1]])
    return step, force


def _key(model: Model, dt: float, substeps: int) -> str:
    sp = model.spec
    parts = [Path(model.robot.urdf).read_bytes(), repr(sorted(sp["robot.locked_joints"].items())),
             sp["robot.frame"], repr(sp["robot.offset"]), repr(model.surfaces), repr(dt),
             repr(substeps), ca.__version__]
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else p.encode())
    return h.hexdigest()[:16]


def build(model: Model, dt: float, substeps: int) -> tuple[ca.Function, ca.Function]:
    """(step, force) compiled, from the cache when built before."""
    key = _key(model, dt, substeps)
    so = CACHE / f"plant_{key}.so"
    if not so.is_file():
        step, force = _step_function(model, dt, substeps)
        CACHE.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
            cg = ca.CodeGenerator("plant.c", {"with_header": False})
            cg.add(step)
            cg.add(force)
            cg.generate(tmp + "/")
            out = Path(tmp) / "plant.so"
            subprocess.run(["gcc", "-O2", "-fPIC", "-shared", str(Path(tmp) / "plant.c"), "-o",
                            str(out), "-lm"], check=True, capture_output=True)
            os.replace(out, so)      # atomic: parallel builders race harmlessly
    return ca.external("plant_step", str(so)), ca.external("plant_force", str(so))


class CompiledPlant:
    """The reference plant's KKT form, compiled (module docstring): the plant API that
    harness.oracle.loop.sampled_ticks drives, with one control period a step."""

    formulation = "kkt"

    def __init__(self, spec, model: Model, substeps: int | None = None):
        self.n, self.r = model.n, model.r
        self.dt = 1.0 / spec["controller.rate"]
        self.substeps = int(spec["sim.substeps"] if substeps is None else substeps)
        self._step, self._force = build(model, self.dt, self.substeps)
        self.theta = true_theta(spec, model.robot)
        self.D = spec.vector("plant.friction", self.n)
        self.ref_true = Reference(model.robot, model.surfaces, model.part.dep, model.part.ind,
                                  self.theta)
        self._spec = spec

    def response(self, q, dq):
        """The reference plant's affine map tau -> (ddq, f) (Pinocchio, KKT): for the ideal-loop
        torque held before the first tick, not stepped."""
        ref = self.ref_true
        return Plant(self._spec, ref.robot, ref.surfaces, ref.dep, ref.ind, "kkt").response(q, dq)

    def initial_state(self, q, dq) -> np.ndarray:
        return np.concatenate([np.asarray(q, float), np.asarray(dq, float)])

    def full(self, x, accept: bool = False) -> tuple[np.ndarray, np.ndarray]:
        return x[:self.n].copy(), x[self.n:].copy()

    def accel_and_force(self, q, dq, tau) -> tuple[None, np.ndarray]:
        x = np.concatenate([q, dq])
        return None, np.array(self._force(x, tau, self.theta, self.D)).reshape(-1)

    def step_rk4(self, x, tau, dt: float, substeps: int) -> np.ndarray:
        if abs(dt - self.dt) > 1e-15 or substeps != self.substeps:
            raise ValueError("the compiled plant steps one control period of its build")
        return np.array(self._step(x, tau, self.theta, self.D)).reshape(-1)
