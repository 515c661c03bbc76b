"""Reference controllers of the three schemes (THEORY 4-7), in numpy with Pinocchio through
harness.reference only: never codegen's CasADi graphs, so the generated C can be tested
against them.

- `le-online`  (3.6)-(3.8): tau = Y(q, dq, dqr, ddqr) theta^ + A^T kappa + [0; -K_v s - K_p q2~]
- `le-desired` (3.9)-(3.11): the same with Y(q_d, dq_d, dq_d, ddq_d) (a function of time only)
  and the extra -sigma |q2~|^2 s in tau2; the adaptation uses E at q_d too. The oracle
  evaluates it at the asked time, or, with table.decimation > 1, interpolates stored samples
  as the generated table does (StoredSamples).
- `ne` (C1)-(C3): tau = tau_r + A^T kappa with tau_r = M^ (ddqr - mu X s) + C^(q, dq) dqr + G^
  computed from Pinocchio at the estimated parameters (Lemma 4.1); the per-link adaptation
  -(1/sigma_j) W_j^T v~_j summed over links is the LE gradient with Gamma = diag(sigma_j I_10),
  with the regressor taken at the same (q, dq, dqr, ddqr - mu X s).

A^T kappa (rows dep: kappa, rows ind: -E^T kappa) is [kappa; -E^T kappa] of the paper.
kappa = K_f (lambda - lambda_d) - lambda with lambda = Phi1^T f (f in newtons along the normals),
plus K_fi z with z the integral of lambda - lambda_d (beyond the paper; K_fi = 0 by default).

Estimates: `split` (the paper's theta1, theta2; 2p numbers: tau rows dep from theta1, rows ind
from theta2) or `shared` (p numbers, omega^T = X^T Y). `theta` is stored as [theta1; theta2]
(split) or theta (shared).

THE DISCRETE RULE (the generated C follows it too, THEORY 10): at control tick k the adaptation
vector g_k (omega s, plus gamma_f W1^T eps with the composite law) comes from the measurement,
theta_{k+1} = update(theta_k, g_k) (harness.oracle.adaptation: gradient or physical), and tau_k
is computed with theta_{k+1} and z_k; then z_{k+1} = z_k + dt (lambda_k - lambda_d,k).
`step` applies it. The continuous-time law (the ideal-sensor simulation) integrates the
controller state x = [theta; z; F^u; F^P; F^R] (`state`, `affine`, `derivative`).

Composite force learning (gains.gamma_f > 0, beyond the paper; codegen/composite.py states the
law): filters of Y_P = [M dq]_dep, Y_R = [G - C^T dq]_dep and u = tau1 + lambda, here from
Pinocchio (Reference.energy_regressors).

Shapes: n joints, r constraints, m = n - r, p = 10 n; q, dq, tau (n,); f (r,) newtons.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codegen import estimates
from codegen.errors import SpecError
from codegen.limits import Limits, limits, rejection
from codegen.spec import Spec
from codegen.status import DIAGNOSTICS, STATUS

from .adaptation import Update
from .reference import Reference

# --- gains -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Gains:
    k_r: float
    K_p: np.ndarray       # (m, m) diagonal
    K_v: np.ndarray       # (m, m)
    K_f: np.ndarray       # (r, r)
    K_fi: np.ndarray      # (r, r) integral force gain (0: the paper's kappa)
    sigma: float          # nonlinear damping of (3.10), le-desired
    mu: float             # NE damping of (C2)
    gamma_f: float        # composite force learning gain (0: the paper's law)
    a_f: float            # its filter bandwidth, 1/s


def gains(spec: Spec, ref: Reference) -> Gains:
    r, m = ref.r, ref.m
    return Gains(
        k_r=spec["gains.k_r"],
        K_p=np.diag(spec.vector("gains.K_p", m)),
        K_v=np.diag(spec.vector("gains.K_v", m)),
        K_f=np.diag(spec.vector("gains.K_f", r)),
        K_fi=np.diag(spec.vector("gains.K_fi", r)),
        sigma=spec["gains.sigma"], mu=spec["gains.mu"],
        gamma_f=spec["gains.gamma_f"], a_f=spec["gains.a_f"])


def update_rule(spec: Spec, ref: Reference, halves: int, env: Limits) -> Update:
    """The parameter update of the spec (codegen.estimates gives its numbers) for an estimate
    vector of `halves` x p numbers, each link's step bounded by the envelope."""
    urdf = ref.robot.theta_vector()
    rate = np.tile(estimates.rates(spec, ref.p), halves)
    if spec["controller.adaptation"] == "gradient":
        return Update("gradient", rate, env.theta_step)
    return Update("physical", rate, env.theta_step,
                  np.concatenate([estimates.metrics(spec, urdf)] * halves),
                  np.tile(estimates.floors(spec, urdf), halves),
                  np.tile(estimates.logdets(spec, urdf), halves))


class ControllerFault(RuntimeError):
    """A step that returned a negative status (codegen.status): tau is zeros and the
    controller's state is unchanged."""

    def __init__(self, status: int, message: str | None = None):
        super().__init__(f"status {status}: {message or STATUS[status][1]}")
        self.status = status


def initial_theta(spec: Spec, ref: Reference) -> np.ndarray:
    """theta0 (p,) from controller.theta0: the URDF values, zeros, or a scale of the URDF (in
    physical mode moved inside the physical set where it is not: codegen.estimates)."""
    return estimates.initial(spec, ref.robot.theta_vector())


# --- signals (THEORY 4) ----------------------------------------------------------------------

@dataclass
class Signals:
    """Everything the laws share at one (t, q, dq). Reference quantities are full-length."""
    q2e: np.ndarray       # (m,) q2~ = q2 - q2d
    s: np.ndarray         # (m,) s = dq2 - dq2r
    E: np.ndarray         # (r, m) at q
    X: np.ndarray         # (n, m)
    A: np.ndarray         # (r, n)
    Phi1: np.ndarray      # (r, r)
    dqr: np.ndarray       # (n,) X dq2r
    ddqr: np.ndarray      # (n,) X ddq2r + [F dq2r; 0]
    f_d: np.ndarray       # (r,) desired force, N


def signals(ref: Reference, traj, k_r: float, t: float, q: np.ndarray,
            dq: np.ndarray) -> Signals:
    q, dq = np.asarray(q, float), np.asarray(dq, float)
    q2, dq2 = q[ref.ind], dq[ref.ind]
    q2d, dq2d, ddq2d = traj.derivatives(t)[:3]
    q2e = q2 - q2d
    dq2r = dq2d - k_r * q2e
    ddq2r = ddq2d - k_r * (dq2 - dq2d)
    Phi = ref.Phi(q)
    Phi1 = Phi[:, ref.dep]
    E = -np.linalg.solve(Phi1, Phi[:, ref.ind])
    X = np.zeros((ref.n, ref.m))
    X[ref.dep], X[ref.ind] = E, np.eye(ref.m)
    A = np.zeros((ref.r, ref.n))
    A[:, ref.dep], A[:, ref.ind] = np.eye(ref.r), -E
    dqr = X @ dq2r
    ddqr = X @ ddq2r
    # F = dE/dt = -Phi1^{-1} dPhi/dt X along dq = X dq2 (as ref.F, reusing Phi)
    F = -np.linalg.solve(Phi1, ref.dPhi(q, X @ dq2) @ X)
    ddqr[ref.dep] += F @ dq2r
    return Signals(q2e, dq2 - dq2r, E, X, A, Phi1, dqr, ddqr, np.atleast_1d(traj.force_d(t)))


# --- what le-desired stores ------------------------------------------------------------------

class StoredSamples:
    """Any function of time as the generated le-desired code sees it: sampled at every D-th
    control step (table.decimation) and linearly interpolated between, so the reference and
    the C code agree for D > 1 too (D = 1: exact). With `steps` (N, the control steps the table
    covers) the last interval ends at the end sample N - 1, shorter than D when D does not
    divide N - 1, as codegen.emit.table keeps that sample. Samples are cached by step."""

    def __init__(self, D: int, dt: float, steps: int | None = None):
        self.D, self.dt, self.steps, self._cache = D, dt, steps, {}

    def __call__(self, key: str, fn, t: float):
        k = int(round(t / self.dt))
        j, off = divmod(k, self.D)

        def at(step):
            if (key, step) not in self._cache:
                self._cache[(key, step)] = fn(step * self.dt)
            return self._cache[(key, step)]
        if off == 0:
            return at(k)
        lo, hi = j * self.D, (j + 1) * self.D
        if self.steps is not None and lo < self.steps - 1 < hi:
            hi = self.steps - 1
        a = off / (hi - lo)
        return tuple(x + a * (y - x) for x, y in zip(at(lo), at(hi)))


class _StoredTrajectory:
    """The desired signals of `traj` as le-desired stores them (see StoredSamples)."""

    def __init__(self, traj, samples: StoredSamples):
        self._traj, self._s = traj, samples

    def derivatives(self, t: float):
        return np.array(self._s("ref", lambda u: tuple(self._traj.derivatives(u)), t))

    def force_d(self, t: float):
        return self._s("force", lambda u: (np.atleast_1d(self._traj.force_d(u)),), t)[0]

    def desired(self, t: float):
        return self._traj.desired(t)


# --- the controller --------------------------------------------------------------------------

class Controller:
    """One reference controller. `theta` holds the current estimates ([theta1; theta2] or
    theta), `z` the force integral, `comp` the composite filters; `step` is the sampled law
    with the discrete rule; `state`/`affine`/`derivative` the continuous law."""

    explicit = False    # True: tau_k with theta_k, the explicit Euler rule (docs' comparison only)

    def __init__(self, spec: Spec, ref: Reference, traj):
        self.spec, self.ref, self.traj = spec, ref, traj
        self.scheme = spec["controller.scheme"]
        self.split = spec["controller.estimates"] == "split"
        self.dt = 1.0 / spec["controller.rate"]
        self.gains = gains(spec, ref)
        self.limits = limits(spec, ref.robot, ref.r, 2 if self.split else 1)
        self.update = update_rule(spec, ref, 2 if self.split else 1, self.limits)
        th0 = initial_theta(spec, ref)
        self.theta = np.concatenate([th0, th0]) if self.split else th0
        self.z = np.zeros(ref.r)    # integral of lambda - lambda_d (used when K_fi != 0)
        self.comp = None            # composite filters: None until the first sample
        self.tau1_prev = None       # the torque of the dependent rows held since the last tick
        # the envelope's history and counters (codegen.status.DIAGNOSTICS)
        self.q_last, self.stale, self.no_contact = None, 0, 0
        self.diag = {key: 0 for key, _ in DIAGNOSTICS}
        self.last_status = 0
        self._stored = None
        if self.scheme == "le-desired" and spec["table.decimation"] > 1:
            self._stored = StoredSamples(spec["table.decimation"], self.dt, spec.steps)
            self.traj = _StoredTrajectory(traj, self._stored)

    # --- estimates ------------------------------------------------------------------------
    def estimates(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta1, theta2), each (p,): the estimates behind rows dep and rows ind of tau."""
        p = self.ref.p
        return (theta[:p], theta[p:]) if self.split else (theta, theta)

    # --- the regressor of each scheme -----------------------------------------------------
    def desired_state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q_d = [Omega(q2d); q2d], dq_d = X dq2d, ddq_d = X ddq2d + [F dq2d; 0] (all (n,))."""
        d = self.traj.desired(t)
        return d["q"], d["dq"], d["ddq"]

    def regressor(self, t: float, q: np.ndarray, dq: np.ndarray,
                  sig: Signals) -> tuple[np.ndarray, np.ndarray]:
        """(Y (n, p), E (r, m)) that the scheme uses in tau and in the adaptation."""
        if self.scheme == "le-desired":
            def table_row(u):
                qd, dqd, ddqd = self.desired_state(u)
                return self.ref.regressor(qd, dqd, dqd, ddqd), self.ref.E(qd)
            return table_row(t) if self._stored is None else self._stored("row", table_row, t)
        ddqr = sig.ddqr - self.gains.mu * (sig.X @ sig.s) if self.scheme == "ne" else sig.ddqr
        return self.ref.regressor(q, dq, sig.dqr, ddqr), sig.E

    def _tau_ne(self, q, dq, sig: Signals, theta: np.ndarray) -> np.ndarray:
        """Lemma 4.1 from Pinocchio at the estimates: M^ (ddqr - mu X s) + C^(q, dq) dqr + G^,
        rows dep at theta1 and rows ind at theta2."""
        a = sig.ddqr - self.gains.mu * (sig.X @ sig.s)
        tau = np.zeros(self.ref.n)
        th1, th2 = self.estimates(theta)
        for th, rows in ((th1, self.ref.dep), (th2, self.ref.ind)) if self.split else \
                ((th1, slice(None)),):
            est = self.ref.with_theta(th)
            tau[rows] = (est.M(q) @ a + est.C(q, dq) @ sig.dqr + est.G(q))[rows]
        return tau

    # --- the law, in pieces -----------------------------------------------------------------
    def terms(self, t: float, q: np.ndarray, dq: np.ndarray):
        """(sig, g, torque): the signals, the motion's adaptation vector g (like theta: omega s,
        [Y1^T E s; Y2^T s] split, their sum shared) and torque(theta, z) -> (tau0 (n,),
        B (n, r)), the torque affine in the measured force: tau = tau0 + B f."""
        ref, g = self.ref, self.gains
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        sig = signals(ref, self.traj, g.k_r, t, q, dq)
        Y, Ea = self.regressor(t, q, dq, sig)
        v1 = Y[ref.dep].T @ (Ea @ sig.s)
        v2 = Y[ref.ind].T @ sig.s
        grad = np.concatenate([v1, v2]) if self.split else v1 + v2
        lam_d = sig.Phi1.T @ sig.f_d
        B = sig.A.T @ (g.K_f - np.eye(ref.r)) @ sig.Phi1.T

        def torque(theta, z):
            th1, th2 = self.estimates(theta)
            if self.scheme == "ne":
                tau = self._tau_ne(q, dq, sig, theta)
            else:
                tau = np.empty(ref.n)
                tau[ref.dep] = Y[ref.dep] @ th1
                tau[ref.ind] = Y[ref.ind] @ th2 - g.K_v @ sig.s - g.K_p @ sig.q2e
                if self.scheme == "le-desired":
                    tau[ref.ind] -= g.sigma * float(sig.q2e @ sig.q2e) * sig.s
            return tau - sig.A.T @ (g.K_f @ lam_d - g.K_fi @ z), B
        return sig, grad, torque

    def _composite(self, q, dq, lam, theta1, filters, valid: bool, continuous: bool):
        """(W1^T eps (p,), the filters' next value or derivative) at one sample (discrete) or
        instant (continuous); filters = (F^u, F^P, F^R). See codegen/composite.py."""
        g = self.gains
        Y_P, Y_R = self.ref.energy_regressors(q, dq)
        if continuous:
            Fu, Fp, Fr = filters
            W1 = g.a_f * (Y_P - Fp) + Fr
            return W1.T @ (W1 @ theta1 - Fu), (Y_P, Y_R)    # and the filters' inputs
        if not valid:
            return np.zeros(theta1.size), (Y_R @ theta1, Y_P, Y_R)
        al = -np.expm1(-g.a_f * self.dt)
        Fu, Fp, Fr = filters
        u = self.tau1_prev + lam
        Fr_new, Fu_new = Fr + al * (Y_R - Fr), Fu + al * (u - Fu)
        W1 = (al / self.dt) * (Y_P - Fp) + Fr_new
        eps = W1 @ theta1 - Fu_new
        return W1.T @ eps, (Fu_new, Fp + al * (Y_P - Fp), Fr_new)

    # --- the discrete law ---------------------------------------------------------------------
    def _implausible(self, q, dq, f) -> int:
        """0, or the negative status that rejects the sample (the C step's checks)."""
        env = self.limits
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(f))):
            return -3
        if np.any(np.abs(dq) > env.dq_max):
            return -10
        if self.q_last is not None and np.any(np.abs(q - self.q_last)
                                              > self.dt * env.dq_max + env.q_jump):
            return -11
        if np.any(np.abs(f) > env.force_max):
            return -12
        return 0

    def step(self, t: float, q: np.ndarray, dq: np.ndarray, f_meas: np.ndarray) -> np.ndarray:
        """One control tick (the module docstring's discrete rule) inside the envelope
        (codegen.limits): tau, with `last_status` 0 or a warning; ControllerFault for a rejected
        sample, with everything unchanged but the composite filters (restarted)."""
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        f = np.atleast_1d(np.asarray(f_meas, float))
        code = self._implausible(q, dq, f)
        if code:
            self.diag["rejected"] += code != -3
            self.reset_composite()
            rob = self.ref.robot
            raise ControllerFault(code, rejection(code, dq, f, self.limits.dq_max,
                                                  self.limits.force_max, rob.joint_names,
                                                  rob.kinds))
        moving = np.any(self.traj.derivatives(t)[1] != 0.0)
        if self.q_last is not None and moving and np.array_equal(q, self.q_last):
            self.stale += 1
            if self.stale >= self.limits.stale_samples:
                self.reset_composite()
                raise ControllerFault(-13)
        else:
            self.stale = 0
        sig, grad, torque = self.terms(t, q, dq)
        p = self.ref.p
        comp = self.comp
        if self.gains.gamma_f > 0:
            lam = sig.Phi1.T @ f
            valid = self.comp is not None and self.tau1_prev is not None
            learn, comp = self._composite(q, dq, lam, self.theta[:p], self.comp, valid, False)
            grad = grad.copy()
            grad[:p] += self.gains.gamma_f * learn
        theta = self.update.step(self.theta, grad, self.dt)
        tau0, B = torque(self.theta if self.explicit else theta, self.z)
        tau_raw = tau0 + B @ f
        z_raw = self.z + self.dt * (sig.Phi1.T @ (f - sig.f_d))
        if not all(np.all(np.isfinite(x)) for x in (tau_raw, theta, z_raw)):
            self.reset_composite()       # as for every rejected step (the C: comp[0] = 0)
            raise ControllerFault(-7)    # checked before the bounds, which would hide it
        tau = np.clip(tau_raw, -self.limits.effort, self.limits.effort)
        self.theta, self.comp = theta, comp
        self.z = np.clip(z_raw, -self.limits.z_max, self.limits.z_max)
        self.tau1_prev = tau[self.ref.dep].copy()
        self.q_last = q.copy()
        self.no_contact = 0 if np.any(f >= self.limits.contact_min) else self.no_contact + 1
        d = self.diag
        d["steps"] += 1
        d["saturated"] += bool(np.any(np.abs(tau_raw) > self.limits.effort))
        d["theta_clamped"] += self.update.shortened
        d["refused"] += self.update.refused
        d["z_clamped"] += bool(np.any(np.abs(z_raw) > self.limits.z_max))
        self.last_status = 0
        if self.no_contact >= self.limits.contact_samples:
            d["contact_lost"] += 1
            self.last_status = 1
        return tau

    def seek(self) -> None:
        """Forget the q history of the plausibility checks (the C NAME_seek: a jump in time)."""
        self.q_last, self.stale, self.no_contact = None, 0, 0

    def reset_composite(self) -> None:
        """Forget the filters and the held torque (after a rejected sample: the torque applied
        is then unknown); the next tick starts them again."""
        self.comp, self.tau1_prev = None, None

    # --- the continuous law -------------------------------------------------------------------
    def state(self, t: float = 0.0, q=None, dq=None) -> np.ndarray:
        """x = [theta; z; F^u; F^P; F^R] (the filters only with gamma_f > 0, started from the
        state (q, dq) as at rest, like the discrete law's first sample)."""
        parts = [self.theta, self.z]
        if self.gains.gamma_f > 0:
            Y_P, Y_R = self.ref.energy_regressors(q, dq)
            parts += [Y_R @ self.theta[:self.ref.p], Y_P.reshape(-1), Y_R.reshape(-1)]
        return np.concatenate(parts)

    def _unpack(self, x: np.ndarray):
        P, r, p = self.theta.size, self.ref.r, self.ref.p
        theta, z = x[:P], x[P:P + r]
        if self.gains.gamma_f == 0:
            return theta, z, None
        k = P + r
        return theta, z, (x[k:k + r], x[k + r:k + r + r * p].reshape(r, p),
                          x[k + r + r * p:].reshape(r, p))

    def set_state(self, x: np.ndarray) -> None:
        theta, z, _ = self._unpack(x)
        self.theta, self.z = theta.copy(), z.copy()

    def affine(self, t: float, q: np.ndarray, dq: np.ndarray,
               x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """tau = tau0 + B f_meas at controller state x: (tau0 (n,), B (n, r)). The force enters
        only through kappa = (K_f - I) Phi1^T f - K_f Phi1^T f_d + K_fi z."""
        theta, z, _ = self._unpack(x)
        return self.terms(t, q, dq)[2](theta, z)

    def derivative(self, t: float, q: np.ndarray, dq: np.ndarray, x: np.ndarray,
                   tau: np.ndarray, f: np.ndarray) -> np.ndarray:
        """dx/dt of the continuous law at the closed loop's (tau, f)."""
        theta, z, filters = self._unpack(x)
        sig, grad, _ = self.terms(t, q, dq)
        lam = sig.Phi1.T @ np.atleast_1d(f)
        out_f = []
        if filters is not None:
            p, a = self.ref.p, self.gains.a_f
            learn, (Y_P, Y_R) = self._composite(q, dq, lam, theta[:p], filters, True, True)
            grad = grad.copy()
            grad[:p] += self.gains.gamma_f * learn
            Fu, Fp, Fr = filters
            u = np.asarray(tau, float)[self.ref.dep] + lam
            out_f = [a * (u - Fu), (a * (Y_P - Fp)).reshape(-1), (a * (Y_R - Fr)).reshape(-1)]
        return np.concatenate([self.update.rate_of(theta, grad), lam - sig.Phi1.T @ sig.f_d]
                              + out_f)

    # --- diagnostics ----------------------------------------------------------------------
    def prediction_error(self, t: float, q: np.ndarray, dq: np.ndarray, theta: np.ndarray,
                         theta_true: np.ndarray) -> np.ndarray:
        """(m,) omega^T theta~ = E^T Y1 (theta1^ - theta) + Y2 (theta2^ - theta), with the
        scheme's regressor and E (Thm 3.1 (2b))."""
        sig = signals(self.ref, self.traj, self.gains.k_r, t, q, dq)
        Y, Ea = self.regressor(t, q, dq, sig)
        th1, th2 = self.estimates(theta)
        return (Ea.T @ (Y[self.ref.dep] @ (th1 - theta_true))
                + Y[self.ref.ind] @ (th2 - theta_true))


def make_controller(spec: Spec, ref: Reference, traj) -> Controller:
    """The reference controller of spec's controller.scheme and controller.estimates."""
    if spec["controller.scheme"] not in ("le-online", "le-desired", "ne"):
        raise SpecError(f"spec field controller.scheme: {spec['controller.scheme']!r} is not "
                        f"one of le-online, le-desired, ne")
    return Controller(spec, ref, traj)
