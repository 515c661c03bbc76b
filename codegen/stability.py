"""The design-time stability check (THEORY 10): the sampled closed loop that the generated code
will run, linearised along the desired trajectory with the nominal model, as one linear map a
control period; its spectral radius above 1 means the loop diverges, whatever the
continuous-time proof says.

The map acts on xi = (q2, dq2, tau_prev, theta, z, comp):
- the plant is the nominal robot (URDF parameters, no payload, no friction) on the rigid
  surface, in the reduced form of codegen.reduced: Mbar ddq2 + Cbar dq2 + Gbar = X^T tau,
  q1 = Omega(q2), force from (2.9); linearised at the trajectory point and discretised exactly
  for the torque held over the period (zero-order hold: the matrix exponential);
- at the tick the sensor sees (q, dq) and the force the held torque tau_prev makes;
- the controller is the generated step Function itself (codegen.laws: the same graph the C
  runs, envelope included), differentiated by CasADi with respect to its state inputs.
The estimates are at the nominal parameters (what the adaptation converges to, s = 0 on the
trajectory), the force integral at 0, the composite filters at their steady values.

Parameter directions the motion does not excite have eigenvalue 1 exactly (theta_{k+1} =
theta_k there): they are neutral, not unstable, and left out (|lambda - 1| < NEUTRAL). The
radius reported is the largest of the others.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import composite, constraint, dynamics, laws
from .errors import SpecError
from .model import Model
from .reduced import reduced_dynamics

SX = ca.SX
NEUTRAL = 1e-9         # eigenvalues this close to 1: unexcited parameter directions
POINTS = 12            # trajectory points of the check (the radius is flat along them)
WARN = 0.99            # generate-c warns above for an oscillating mode, refuses at or above 1
OSCILLATING_HZ = 1.0   # modes slower than this count as the slow, real modes of the design
NEWTON = 12            # iterations of Omega in the plant model (from the desired q1)
PARTS = ("q2", "dq2", "tau_prev", "theta", "z", "comp")


@dataclass
class Result:
    radius: float          # the worst spectral radius over the points (neutral modes left out)
    t: float               # where, s
    mode: str              # the state block the worst mode lives in most
    eigenvalue: complex    # that mode's eigenvalue
    dt: float
    radii: np.ndarray      # (POINTS,) radius at each point
    times: np.ndarray      # (POINTS,)

    @property
    def frequency(self) -> float:
        """Hz of the worst mode (0: a real, non-oscillating one)."""
        return abs(np.angle(self.eigenvalue)) / (2 * np.pi * self.dt)

    @property
    def lightly_damped(self) -> bool:
        """Above WARN and oscillating: a fast mode close to instability (slow real modes, such
        as the position error's e^{-k_r dt} = 0.995 at 1 kHz, sit that close to 1 by design)."""
        return self.radius > WARN and self.frequency > OSCILLATING_HZ

    def line(self) -> str:
        what = f"{self.frequency:.1f} Hz" if self.frequency > OSCILLATING_HZ else "not oscillating"
        # within 5e-7 of 1 six decimals print 1.000000 for a stable and an unstable radius alike
        near = abs(self.radius - 1.0) < 5e-7
        rho = (f"1 {'-' if self.radius < 1 else '+'} {abs(self.radius - 1.0):.1e}" if near
               else f"{self.radius:.6f}")
        return (f"sampled closed loop: spectral radius {rho} (worst at t = "
                f"{self.t:.3f} s, a mode in {self.mode}, {what}); stable below 1")


def _plant(model: Model):
    """(x = [q2; dq2], tau, q1_guess) -> (xdot, f, q, dq): the nominal reduced plant."""
    rob, part, m, r, n = model.robot, model.part, model.m, model.r, model.n
    qs, dq2, tau = SX.sym("q", n), SX.sym("dq2", m), SX.sym("tau", n)
    theta = ca.DM(rob.theta_vector())
    cq = constraint.constraint_quantities(rob, model.surfaces, part, qs, dq2)
    Mbar, Cbar, Gbar = reduced_dynamics(rob, model.surfaces, part, qs, dq2, theta, cq)
    ddq2 = ca.solve(Mbar, cq["X"].T @ tau - Cbar @ dq2 - Gbar)
    dq = cq["dq"]
    ddq = cq["X"] @ ddq2 + cq["dX"] @ dq2
    lam = (dynamics.rnea(rob, qs, dq, ddq, theta) - tau)[part.dep]
    f = ca.solve(cq["Phi1"].T, lam)
    at_q = ca.Function("plant_at_q", [qs, dq2, tau], [ddq2, f, dq])
    x, g = SX.sym("x", 2 * m), SX.sym("q1_guess", r)
    q1 = constraint.omega_newton(rob, model.surfaces, part, x[:m], g, NEWTON)
    q = constraint.scatter_rows(part, q1, x[:m])
    ddq2_x, f_x, dq_x = at_q(q, x[m:], tau)
    return ca.Function("plant", [x, tau, g], [ca.vertcat(x[m:], ddq2_x), f_x, q, dq_x])


# Pade [13/13] coefficients of e^x (Higham 2005, "The scaling and squaring method for the
# matrix exponential revisited"): with ||M||_1 <= THETA_13 its error is below the unit roundoff.
PADE_13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
THETA_13 = 5.371920351148152


def expm(M: np.ndarray) -> np.ndarray:
    """e^M by scaling and squaring with the [13/13] Pade approximant. Ours, not scipy's: the
    check needs it for one small matrix a point, and importing scipy.linalg costs generate-c a
    quarter of a second."""
    norm = np.linalg.norm(M, 1)
    s = int(np.ceil(np.log2(norm / THETA_13))) if norm > THETA_13 else 0
    A = M / 2.0 ** s
    b, eye = PADE_13, np.eye(M.shape[0])
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2
             + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 \
        + b[0] * eye
    E = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        E = E @ E
    return E


class Check:
    """The map's pieces for one model, built once (the CasADi graphs), evaluated per point."""

    def __init__(self, model: Model, explicit: bool = False):
        self.model = model
        spec = model.spec
        self.step, self.table_sp = laws.composed_step(model, explicit)
        self.dt = 1.0 / spec["controller.rate"]
        self.plant = _plant(model)
        m, n, r, P = model.m, model.n, model.r, model.n_estimates
        self.comp_n = (composite.state_size(model.robot, model.part.dep)
                       if spec["gains.gamma_f"] > 0 else 0)
        self.sizes = dict(q2=m, dq2=m, tau_prev=n, theta=P, z=r, comp=self.comp_n)
        # The tick's Jacobian by the chain rule, taken numerically: the sensor (q, dq, f from the
        # plant state and the held torque) and the step differentiated apart, their Jacobians
        # multiplied at each point. Differentiating the composed graph instead, through the
        # Newton iterations of Omega for every column, costs twice as much.
        x, tau, g = SX.sym("x", 2 * m), SX.sym("tau", n), SX.sym("q1_guess", r)
        xdot, f, q, dq = self.plant(x, tau, g)
        read = ca.vertcat(q, dq, f)
        self.sense = ca.Function("sense", [x, tau, g],
                                 [q, dq, f, ca.jacobian(read, ca.vertcat(x, tau))])
        self.lin = ca.Function("lin", [x, tau, g], [ca.jacobian(xdot, x), ca.jacobian(xdot, tau)])
        ins = [SX.sym(self.step.name_in(i), self.step.sparsity_in(i))
               for i in range(self.step.n_in())]
        own = [ins[4], ins[5]] + ([ins[-1]] if self.comp_n else [])   # theta, z[, comp]
        nxt = self._next(self.step(*ins))
        self.tick = ca.Function("tick", ins, [nxt, ca.jacobian(nxt, ca.vertcat(*ins[:3], *own))])

    def _next(self, outs: list):
        """The state the step hands on: (tau, theta_next, z_next[, comp_next])."""
        return ca.vertcat(outs[0], outs[1], outs[4], *([outs[5]] if self.comp_n else []))

    def _inputs(self, xi: np.ndarray, data: list) -> tuple[list, np.ndarray]:
        """The step's inputs at the state xi (q, dq, f the sensor reads off the plant), and the
        Jacobian of (q, dq, f) with respect to (q2, dq2, tau_prev)."""
        parts, k = {}, 0
        for name in PARTS:
            parts[name] = xi[k:k + self.sizes[name]]
            k += self.sizes[name]
        g, ref, *extra = data
        q, dq, f, J_read = self.sense(np.concatenate([parts["q2"], parts["dq2"]]),
                                      parts["tau_prev"], g)
        ins = [q, dq, f, ref, parts["theta"], parts["z"], *extra]
        return ins + ([parts["comp"]] if self.comp_n else []), J_read.full()

    def advance(self, xi: np.ndarray, data: list) -> np.ndarray:
        """The tick's next (tau, theta, z[, comp]) at the state xi."""
        return self._next(self.step(*self._inputs(xi, data)[0])).full().reshape(-1)

    def state(self, d: dict, table_row=None) -> tuple[np.ndarray, list]:
        """(xi, data) at a desired sample d (q, dq2, ...): the nominal operating point."""
        model, part = self.model, self.model.part
        m, r = model.m, model.r
        ref = np.concatenate([d["q2"], d["dq2"], d["ddq2"], d["force"]])
        g = d["q"][part.dep]
        extra = list(table_row) if self.table_sp else []
        theta = np.tile(model.robot.theta_vector(), model.n_estimates // model.p)
        xi = np.concatenate([d["q2"], d["dq2"], np.zeros(model.n), theta, np.zeros(r),
                             np.zeros(self.comp_n)])
        # a steady operating point: the torque held is the law's at this point (two passes)
        # and the composite filters sit at their inputs
        for _ in range(3):
            nxt = self.advance(xi, [g, ref, *extra])
            k = 2 * m
            xi[k:k + model.n] = nxt[:model.n]
            if self.comp_n:
                c0 = k + model.n + self.sizes["theta"] + r
                xi[c0:] = nxt[model.n + self.sizes["theta"] + r:]
        return xi, [g, ref, *extra]

    def transition(self, xi: np.ndarray, data: list) -> np.ndarray:
        """T: the linear map of one control period at the operating point (xi, data)."""
        m, n = self.model.m, self.model.n
        ins, J_read = self._inputs(xi, data)
        nxt, J = (v.full() for v in self.tick(*ins))
        nxt = nxt.reshape(-1)
        # through the sensor for (q2, dq2, tau_prev), directly for the step's own state
        J_nxt = np.hstack([J[:, :J_read.shape[0]] @ J_read, J[:, J_read.shape[0]:]])
        A, B = (v.full() for v in self.lin(xi[:2 * m], nxt[:n], data[0]))
        if not all(np.all(np.isfinite(v)) for v in (J_nxt, A, B)):
            raise SpecError("the linearised closed loop is not finite there (a singular Phi1 or "
                            "Mbar on the desired trajectory, or gains that overflow)")
        J_tau = J_nxt[:n]                  # tau leads the next state (the torque held)
        # the plant over one period, torque held: exact ZOH of the linearisation
        ns = 2 * m
        big = np.zeros((ns + n, ns + n))
        big[:ns, :ns], big[:ns, ns:] = A, B
        with np.errstate(over="ignore", invalid="ignore"):
            E = expm(big * self.dt)
        if not np.all(np.isfinite(E)):    # finite A whose period overflows: M near singular
            raise SpecError("the sampled plant is not finite there (its inertia is close to "
                            "singular on the desired trajectory)")
        Ad, Bd = E[:ns, :ns], E[:ns, ns:]
        T = np.zeros((xi.size, xi.size))
        T[:ns] = Bd @ J_tau
        T[:ns, :ns] += Ad
        T[ns:] = J_nxt
        return T

    def radius(self, xi: np.ndarray, data: list, mode: bool = True
               ) -> tuple[float, str, complex]:
        """(spectral radius without the neutral modes, the block its mode lives in, the
        eigenvalue). mode=False: no eigenvectors (a third less time), no block ("")."""
        T = self.transition(xi, data)
        N = xi.size
        # a state component the tick leaves as it is (a row e_i: the parameters of a link no
        # adaptation vector reaches) has eigenvalue 1 and no say in the others (det(T - lam I)
        # = (1 - lam) det of the minor): dropped before the eigendecomposition, exactly
        fixed = np.all(T == np.eye(N), axis=1)
        keep = np.flatnonzero(~fixed)
        minor = T[np.ix_(keep, keep)]
        lam, V = np.linalg.eig(minor) if mode else (np.linalg.eigvals(minor), None)
        live = np.abs(lam - 1.0) > NEUTRAL
        if not np.any(live):
            return 0.0, "none", 0j
        k = int(np.argmax(np.where(live, np.abs(lam), -1.0)))
        if not mode:
            return float(np.abs(lam[k])), "", complex(lam[k])
        weight, start = {}, 0
        v = np.zeros(N)
        v[keep] = np.abs(V[:, k])
        for name in PARTS:
            weight[name] = float(np.sum(v[start:start + self.sizes[name]] ** 2))
            start += self.sizes[name]
        return float(np.abs(lam[k])), max(weight, key=weight.get), complex(lam[k])


def least_conditioned(model: Model, q_d: np.ndarray) -> int:
    """The sample of the desired motion where the arm's inertia M(q) is closest to singular
    (its largest condition number), a point `check` adds to its evenly spaced ones. A loop can
    fail within tens of ms of such a point and be sound elsewhere: human.urdf's shoulder, three
    joints with massless links between them, passes gimbal lock at t = 1.404 s (M's condition
    2e12), and its loop diverged at 1.13 s while the radius at the points 0.909 s apart was
    0.99999."""
    return int(np.argmax(model.robot.inertia_conditions(q_d)))


def check(model: Model, desired, points: int = POINTS, explicit: bool = False) -> Result:
    """The worst spectral radius along `desired` (codegen.emit.Desired at the control rate; the
    full desired state q_d, dq_d and, for le-desired, the table rows are needed). explicit:
    the explicit Euler rule instead of the generated one (docs only)."""
    chk = Check(model, explicit)
    N = len(desired)
    idx = np.unique(np.append(np.linspace(0, N - 1, points).round().astype(int),
                              least_conditioned(model, desired.q_d)))
    row_fn = laws.table_regressor(model) if chk.table_sp else None

    def at(i: int):
        row = None
        if row_fn is not None:      # le-desired: the table row of the sample, as the C stores it
            Yd, Ed = row_fn(desired.q_d[i], desired.dq_d[i], desired.ddq_d[i])
            row = [ca.project(Yd, chk.table_sp), Ed]
        return chk.state({"q": desired.q_d[i], "q2": desired.q2d[i], "dq2": desired.dq2d[i],
                          "ddq2": desired.ddq2d[i], "force": desired.f_d[i]}, row)
    times = idx / model.spec["controller.rate"]

    def radius(k: int, mode: bool):
        try:
            return chk.radius(*at(idx[k]), mode=mode)
        except SpecError as e:
            raise SpecError(f"stability check at t = {times[k]:.3f} s: {e}") from None
    radii = np.array([radius(k, False)[0] for k in range(idx.size)])
    k = int(np.argmax(radii))
    radii[k], mode, lam = radius(k, True)        # the worst point's mode
    return Result(float(radii[k]), float(times[k]), mode, lam, chk.dt, radii, times)
