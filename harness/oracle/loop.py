"""The closed loop of a controller and the plant, as both `ahc simulate` and `ahc verify` run it:
one implementation of the ideal algebraic force loop and of the sampled tick.

- `ideal_loop`: continuous time, the measured force in kappa solved exactly against the force the
  torque produces: tau = tau0 + B f (controller), f = f0 + B_f tau (plant), so
  (I - B_f B) f = f0 + B_f tau0.
- `sampled_ticks`: zero-order hold at the control rate. At tick k the sensor sees (q_k, dq_k) and
  the force f_k produced by the torque still held from tick k-1; the controller computes tau_k;
  the plant integrates tau_k over the period with RK4 substeps.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np


def ideal_loop(ctrl, resp, t: float, q: np.ndarray, dq: np.ndarray, x: np.ndarray):
    """(tau, f, ddq) at one instant: the controller's affine law (ctrl.affine at its state x)
    closed exactly with the plant's Response at (q, dq)."""
    tau0, B = ctrl.affine(t, q, dq, x)
    r = B.shape[1]
    f = np.linalg.solve(np.eye(r) - resp.B_f @ B, resp.f0 + resp.B_f @ tau0)
    tau = tau0 + B @ f
    return tau, f, resp.ddq0 + resp.B_ddq @ tau


@dataclass
class Tick:
    """One control tick of a sampled run: true state and force at t, the torque held up to t,
    the torque the controller returned at t (applied over [t, t + dt])."""
    k: int
    t: float
    q: np.ndarray
    dq: np.ndarray
    f: np.ndarray
    tau_held: np.ndarray
    tau: np.ndarray


def sampled_ticks(plant, sensor, controller, x0: np.ndarray, tau0: np.ndarray, dt: float,
                  substeps: int, steps: int, check=None) -> Iterator[Tick]:
    """Ticks k = 0..steps of the sampled loop from plant state x0, tau0 held before the first
    tick. `check(t, q, dq, f)`, if given, runs on the true state before the controller sees it
    (e.g. divergence bounds). The plant is not stepped past the last tick."""
    x, tau_held = x0, np.asarray(tau0, float)
    for k in range(steps + 1):
        t = k * dt
        q, dq = plant.full(x, accept=True)
        _, f = plant.accel_and_force(q, dq, tau_held)      # the force under the held torque
        if check is not None:
            check(t, q, dq, f)
        qm, dqm, fm = sensor.measure(q, dq, f)
        tau = np.asarray(controller.step(t, qm, dqm, fm), float)
        yield Tick(k, t, q, dq, f, tau_held, tau)
        if k == steps:
            return
        x = plant.step_rk4(x, tau, dt, substeps)
        tau_held = tau
