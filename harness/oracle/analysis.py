"""Design-time analysis of the sampled loop: which K_f keep the force loop stable (THEORY 9),
and the sampled motion-loop check of the LE laws.

Derivation. Rows dep of the motion equation (2.9) give, at any instant,
    lambda = w - tau1,    w = rows dep of (M ddq + C dq + G)   (true parameters)
and the laws put tau1 = omega1^T theta1^ + kappa, kappa = K_f (lambda_m - lambda_d) - lambda_m,
lambda_m the measured multiplier. kappa enters tau as A^T kappa and X^T A^T = 0, so it never
reaches the reduced motion (2.12): ddq, hence w, does not depend on kappa. Hence
    lambda = w - omega1^T theta1^ - (K_f - I) lambda_m + K_f lambda_d.
Ideal sensor (lambda_m = lambda, the algebraic loop solved exactly):
    K_f (lambda - lambda_d) = w - omega1^T theta1^         (Thm 3.1 (1b): error ~ K_f^{-1}).
Sampled sensor, zero-order hold: the force at the sample instant t_k is the one produced by the
torque held from tick k-1, so lambda_m,k = lambda_k (plus noise b_k) and, with
e = lambda - lambda_d and the slowly varying u = w - omega1^T theta1^,
    e_{k+1} = (I - K_f) e_k + u_k - (K_f - I) b_k.
With d extra samples of delay the controller uses lambda_{k-d}:
    e_{k+1} = (I - K_f) e_{k-d} + u_k - (K_f - I) b_{k-d},
characteristic polynomial det(z^{d+1} I - (I - K_f)) = 0: each eigenvalue a of I - K_f gives
d + 1 roots of modulus |a|^{1/(d+1)}. So the loop is stable iff every eigenvalue of I - K_f
lies inside the unit circle - for a diagonal K_f, 0 < K_f,i < 2 - whatever the delay; the
delay does not move the boundary but slows the decay (spectral radius |1 - K_f|^{1/(d+1)}) and
makes it oscillate at 1/(d+1) of the sample rate. K_f = 1 is deadbeat: kappa = -lambda_d then
does not use the measurement at all (the force is pure feedforward; bias and noise do not
enter). The fixed point is e = K_f^{-1} u - (I - K_f^{-1}) b: the ideal-mode error plus a bias
term that vanishes at K_f = 1. Noise of variance s^2 gives a stationary error variance
(1 - K_f)^2 s^2 / (1 - (1 - K_f)^2) (scalar, d = 0), which grows without bound as K_f -> 2.

With the integral term (gains.K_fi, beyond the paper) kappa gets + K_fi z, z_{k+1} = z_k +
dt e_k: e_{k+1} = (I - K_f) e_k - K_fi z_k + u_k, so a constant u is rejected (e -> 0) and, at
K_f = 1, the loop z_{k+2} - z_{k+1} + dt K_fi z_k = 0 is stable iff dt K_fi < 1 (and free of
oscillation for dt K_fi <= 1/4).

The analysis uses a rigid contact and torque held exactly over the period;
harness.studies.boundary checks it by closed-loop simulation (sampled sensor).

This module is pure analysis: it runs no simulation (harness.sim.simulate imports it, never
the other way round).
"""
from __future__ import annotations

import numpy as np

from codegen.spec import Spec
from harness.oracle.controllers import gains
from harness.oracle.reference import Reference

STABLE_RANGE = (0.0, 2.0)       # scalar K_f, any extra delay


def K_f_matrix(spec: Spec, r: int | None = None, key: str = "gains.K_f") -> np.ndarray:
    """(r, r) diagonal K_f (or K_fi) of the spec (r from the number of constraints by default)."""
    r = len(spec.surfaces) if r is None else r
    v = spec[key]
    return np.diag(np.full(r, v) if isinstance(v, float) else np.asarray(v, float))


def loop_matrix(K_f: np.ndarray, delay: int = 0, K_fi: np.ndarray | None = None,
                dt: float = 1e-3) -> np.ndarray:
    """The companion matrix of e_{k+1} = (I - K_f) e_{k-d} - K_fi z_k acting on
    (e_k, ..., e_{k-d}[, z_k]), with the force integral z_{k+1} = z_k + dt e_{k-d} (the measured
    error). Without K_fi (or K_fi = 0) z does not feed back and is left out."""
    K_f = np.atleast_2d(np.asarray(K_f, float))
    r, d = K_f.shape[0], int(delay)
    integral = K_fi is not None and np.any(np.asarray(K_fi) != 0)
    size = (d + 1 + integral) * r
    T = np.zeros((size, size))
    T[:r, d * r:(d + 1) * r] = np.eye(r) - K_f
    T[r:(d + 1) * r, :d * r] = np.eye(d * r)
    if integral:
        T[:r, (d + 1) * r:] = -np.atleast_2d(np.asarray(K_fi, float))
        T[(d + 1) * r:, d * r:(d + 1) * r] = dt * np.eye(r)
        T[(d + 1) * r:, (d + 1) * r:] = np.eye(r)
    return T


def spectral_radius(K_f, delay: int = 0, K_fi=None, dt: float = 1e-3) -> float:
    """Largest |eigenvalue| of the sampled force loop; < 1 means stable."""
    return float(np.max(np.abs(np.linalg.eigvals(loop_matrix(K_f, delay, K_fi, dt)))))


def predicted_error_sequence(K_f: float, e0: float, steps: int, delay: int = 0) -> np.ndarray:
    """(steps,) e_k of the scalar loop with u = 0 from e_0 = ... = e_{-d} = e0."""
    hist = [float(e0)] * (delay + 1)
    out = []
    for _ in range(steps):
        e = (1.0 - K_f) * hist[-(delay + 1)]
        hist.append(e)
        out.append(e)
    return np.array(out)


def check_gains(spec: Spec) -> str | None:
    """A warning when the spec's K_f (and K_fi) make the sampled force loop unstable or nearly
    so."""
    K, Ki = K_f_matrix(spec), K_f_matrix(spec, key="gains.K_fi")
    d, dt = int(spec["sim.delay"]), 1.0 / spec["controller.rate"]
    rho = spectral_radius(K, d, Ki, dt)
    gains = f"gains.K_f = {spec['gains.K_f']}, gains.K_fi = {spec['gains.K_fi']}"
    if rho >= 1.0:
        return (f"{gains} make the sampled force loop unstable (spectral radius {rho:.3f} >= "
                f"1): without K_fi it needs 0 < K_f < 2 per constraint; with K_f = 1 it needs "
                f"K_fi dt < 1 (docs/paper-claims.md)")
    if rho > 0.95 and not np.any(Ki):
        return (f"{gains} leave the sampled force loop barely stable "
                f"(spectral radius {rho:.3f}; the force error decays by only "
                f"{100 * (1 - rho):.1f}% a sample and sensor noise is amplified "
                f"{np.sqrt(1 / (1 - rho ** 2)):.1f}x)")
    return None


def motion_loop_warning(spec: Spec) -> str | None:
    """A warning when the sampled LE motion loop is poorly damped: the sliding-variable loop
    s_{k+1} ~ (I - dt Mbar^{-1} K_v) s_k (tau held over the period) oscillates from
    dt * eig(Mbar^{-1} K_v) = 1 and diverges from 2; checked at nominal_q with the URDF
    parameters (a wrist joint's small inertia makes a scalar K_v too stiff)."""
    if spec["controller.scheme"] == "ne":
        return None
    ref = Reference.from_spec(spec)
    q0 = np.asarray(spec["robot.nominal_q"], float)
    X = ref.X(q0)
    Mbar = X.T @ ref.M(q0) @ X
    lam = np.linalg.eigvals(np.linalg.solve(Mbar, gains(spec, ref).K_v)).real
    worst = float(np.max(lam)) / float(spec["controller.rate"])
    if worst < 1.0:
        return None
    return (f"gains.K_v: dt * eig(Mbar^-1 K_v) reaches {worst:.2f} at nominal_q; the sampled "
            f"motion loop is poorly damped from 1 and diverges from 2; lower K_v for the "
            f"light joints or raise controller.rate")


# --- the composite force-learning term ---------------------------------------------------------

COMPOSITE_WELL = 1.0        # dt gamma_f lambda_max below it: well behaved
COMPOSITE_STABLE = 2.0      # at or above it the sampled update diverges
COMPOSITE_SAMPLES = 40      # points along the desired trajectory


def composite_number(spec: Spec, ref: Reference | None = None, traj=None) -> float:
    """max over the desired trajectory of dt gamma_f lambda_max(W1 R W1^T): the sampled
    composite update theta~ <- (I - dt gamma_f R W1^T W1) theta~ diverges from 2 and is well
    behaved below 1 (THEORY 10). W1 ~ Y_R + d/dt Y_P at the desired motion (the filter H only
    lowers it), R = diag(rate) of theta1 (the physical update's projection only slows it)."""
    from harness.oracle.controllers import make_controller
    from harness.oracle.trajectory import Trajectory
    if spec["gains.gamma_f"] == 0:
        return 0.0
    ref = ref or Reference.from_spec(spec)
    traj = traj or Trajectory(spec, ref)
    ctrl = make_controller(spec, ref, traj)
    R = np.diag(ctrl.update.rate[:ref.p])
    dt, h = 1.0 / spec["controller.rate"], 1e-4
    worst = 0.0
    for t in np.linspace(0.0, traj.duration, COMPOSITE_SAMPLES):
        d0, d1 = traj.desired(t), traj.desired(t + h)
        Y_P0, Y_R = ref.energy_regressors(d0["q"], d0["dq"])
        Y_P1, _ = ref.energy_regressors(d1["q"], d1["dq"])
        W1 = Y_R + (Y_P1 - Y_P0) / h
        worst = max(worst, float(np.linalg.eigvalsh(W1 @ R @ W1.T).max()))
    return dt * spec["gains.gamma_f"] * worst


def composite_warning(spec: Spec) -> str | None:
    """A warning when gains.gamma_f makes the sampled composite update unstable or rough."""
    b = composite_number(spec)
    if b < COMPOSITE_WELL:
        return None
    what = "unstable" if b >= COMPOSITE_STABLE else "poorly damped"
    return (f"gains.gamma_f = {spec['gains.gamma_f']:g}: dt gamma_f |W1|^2_R reaches {b:.2f} "
            f"along the trajectory, the sampled composite update is {what} (diverges from "
            f"{COMPOSITE_STABLE:g}, well behaved below {COMPOSITE_WELL:g}); lower gamma_f to "
            f"{spec['gains.gamma_f'] * 0.5 / b:.3g} or less")


# --- what the final estimate has learned --------------------------------------------------------

MODEL_FORCE_RATE = 50.0     # Hz, samples of the desired trajectory for model_force_error_rms


def model_force_error_rms(ref: Reference, traj, ref_true: Reference, friction: np.ndarray,
                          theta1: np.ndarray) -> float:
    """RMS over the whole desired trajectory of the force (N) that the estimate theta1 (the one
    behind the dependent rows: theta1, or the shared theta) mispredicts in the ideal-mode force
    equation: Phi1^{-T} (rows dep of the true M ddq_d + C dq_d + G + D dq_d - Y(q_d, dq_d, dq_d,
    ddq_d) theta1). The force error of the ideal loop is K_f^{-1} times it."""
    errs = []
    for t in np.arange(0.0, traj.duration + 1e-9, 1.0 / MODEL_FORCE_RATE):
        d = traj.desired(t)
        q, dq, ddq = d["q"], d["dq"], d["ddq"]
        true = (ref_true.rnea(q, dq, ddq) + friction * dq)[ref.dep]
        model = (ref.regressor(q, dq, dq, ddq) @ theta1)[ref.dep]
        errs.append(np.linalg.solve(ref.Phi1(q).T, true - model))
    return float(np.sqrt(np.mean(np.sum(np.square(errs), axis=1))))
