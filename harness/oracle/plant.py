"""The constrained robot with its TRUE parameters, its sensors and its integrators.

True parameters (spec [plant]): each link's 10 parameters scaled by plant.mass_scale (m, m c
and I scale together: same centre of mass and radii of gyration); a point payload of
plant.payload_mass at plant.payload_com, given in the contact frame (robot.frame's axes, origin at
the contact point), added to the contact link; viscous joint friction D = plant.friction, which
the controllers do not model:  M ddq + C dq + G + D dq = tau + A^T lambda,  lambda = Phi1^T f.

Two formulations, cross-checked in tests/test_plant.py:
- "reduced": state (q2, dq2), q1 = Omega(q2) solved each evaluation (warm-started), so the
  constraint never drifts; motion from (2.12), Mbar ddq2 = X^T (tau - D dq - C dq - G - M [F dq2; 0]),
  force from (2.9), lambda = rows dep of (M ddq + C dq + G + D dq - tau).
- "kkt": state (q, dq), [M -Phi^T; Phi 0] [ddq; f] = [tau - C dq - G - D dq; -dPhi dq - 2 alpha
  Phi dq - beta^2 phi]: Baumgarte stabilisation, phi'' + 2 alpha phi' + beta^2 phi = 0, with
  alpha = beta = 20 1/s (critically damped, drift decays in about 1/alpha = 50 ms; slow against a
  1 ms control period and 4 RK4 substeps, so the stabilisation itself is not stiff).

Both are affine in tau at a given state (`response`): an ideal controller whose torque depends on
the measured force can solve that algebraic loop exactly.

Integrators: `step_rk4` (classical RK4, torque held over the control period: the sampled mode);
`derivative` is the right-hand side for an adaptive scipy solver (the ideal mode).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from codegen.errors import SpecError
from codegen.robot import Robot
from codegen.spec import Spec, Surface

from .reference import Reference, solve_small

BAUMGARTE_ALPHA = 20.0      # 1/s, damping of the drift
BAUMGARTE_BETA = 20.0       # 1/s, stiffness of the drift


def true_theta(spec: Spec, robot: Robot) -> np.ndarray:
    """(10 n,) the plant's inertial parameters: URDF x plant.mass_scale per link, plus the
    payload point mass on the contact link."""
    scale = spec.vector("plant.mass_scale", robot.n)
    if np.any(scale <= 0):
        raise SpecError(f"spec field plant.mass_scale: {scale.min():g}; each link's scale "
                        f"must be positive")
    # a massless URDF link stays massless (human.urdf's shoulder is three joints, two of them
    # between massless links): the plant's inertia is that of the bodies the joints move
    th = robot.theta * scale[:, None]
    mp = float(spec["plant.payload_mass"])
    if mp > 0:
        c = robot.contact_p + robot.contact_R @ np.asarray(spec["plant.payload_com"], float)
        th[robot.contact_joint] += pin.Inertia(mp, c, np.zeros((3, 3))).toDynamicParameters()
    return th.reshape(-1)


HOLDING_WARN = 0.9     # simulate and tune warn above this share of an effort limit


def holding_share(ref_true: Reference, q: np.ndarray, f: np.ndarray) -> tuple[float, str]:
    """(the largest |tau_i| / URDF effort limit_i, joint i's name) of the torque that holds the
    arm still at q pressing with the normal force f (r,), tau = G(q) - Phi(q)^T f, with the
    plant's (true) masses; joints without an effort limit count 0. Above 1 no gain can do the
    task: the torque saturates."""
    rob = ref_true.robot
    tau = ref_true.G(q) - ref_true.Phi(q).T @ np.atleast_1d(np.asarray(f, float))
    effort = np.asarray(rob.effort_limit, float)
    has = np.isfinite(effort) & (effort > 0)
    share = np.where(has, np.abs(tau) / np.where(has, effort, 1.0), 0.0)
    i = int(np.argmax(share))
    return float(share[i]), rob.joint_names[i]


@dataclass
class Response:
    """The plant's accelerations and contact force as affine functions of the torque at one
    state: ddq = ddq0 + B_ddq tau (n,), f = f0 + B_f tau (r,), f in newtons."""
    ddq0: np.ndarray        # (n,)
    B_ddq: np.ndarray       # (n, n)
    f0: np.ndarray          # (r,)
    B_f: np.ndarray         # (r, n)

    def __call__(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.ddq0 + self.B_ddq @ tau, self.f0 + self.B_f @ tau


class Plant:
    """The true constrained robot. state: [q2, dq2] (2m,) for "reduced", [q, dq] (2n,) for "kkt"."""

    def __init__(self, spec: Spec, robot: Robot, surfaces: list[Surface], dep: list[int],
                 ind: list[int], formulation: str = "reduced"):
        if formulation not in ("reduced", "kkt"):
            raise ValueError(f"formulation: {formulation!r} is not reduced or kkt")
        self.formulation = formulation
        self.ref_true = Reference(robot, surfaces, dep, ind, true_theta(spec, robot))
        ref = self.ref_true
        ref.q_nominal = np.asarray(spec["robot.nominal_q"], float)
        self.n, self.r, self.m = ref.n, ref.r, ref.m
        self.dep, self.ind = ref.dep, ref.ind
        self.D = spec.vector("plant.friction", self.n)
        self.alpha, self.beta = BAUMGARTE_ALPHA, BAUMGARTE_BETA
        self._q1_guess = np.asarray(spec["robot.nominal_q"], float)[ref.dep].copy()

    @classmethod
    def from_spec(cls, spec: Spec, formulation: str = "reduced") -> "Plant":
        ref = Reference.from_spec(spec)
        return cls(spec, ref.robot, ref.surfaces, ref.dep, ref.ind, formulation)

    # --- states -------------------------------------------------------------------------------
    def initial_state(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """A state from full coordinates (q on the constraint, dq = X dq2)."""
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        if self.formulation == "reduced":
            self._q1_guess = q[self.dep].copy()
            return np.concatenate([q[self.ind], dq[self.ind]])
        return np.concatenate([q, dq])

    def full(self, state: np.ndarray, accept: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) (n,) each, in URDF order. Omega's Newton solve starts from q1 of the last
        accepted state: `accept` only for states the integrator kept, never for the trial
        stages of a rejected step, which may lie far away and would pull the guess onto
        another branch of Omega."""
        if self.formulation == "reduced":
            m = self.m
            q, dq, _ = self.ref_true.complete(state[:m], state[m:], None, self._q1_guess)
            if accept:
                self._q1_guess = q[self.dep]
            return q, dq
        return state[:self.n].copy(), state[self.n:].copy()

    def constraint_residual(self, state: np.ndarray) -> float:
        """max |phi(q)|, metres (0 to the Newton tolerance in "reduced")."""
        return float(np.max(np.abs(self.ref_true.phi(self.full(state)[0]))))

    # --- dynamics -----------------------------------------------------------------------------
    def response(self, q: np.ndarray, dq: np.ndarray) -> Response:
        """The affine map tau -> (ddq, f) at (q, dq)."""
        ref = self.ref_true
        M = ref.M(q)
        b = ref.rnea(q, dq, np.zeros(self.n)) + self.D * dq          # C dq + G + D dq
        Ph = ref.Phi(q)
        Phi1 = Ph[:, self.dep]
        if self.formulation == "reduced":
            E = -solve_small(Phi1, Ph[:, self.ind])
            X = ref._embed_X(E)
            c = np.zeros(self.n)
            c[self.dep] = -solve_small(Phi1, ref.dPhi_dq_times(q, dq))   # [F dq2; 0]
            # Mbar [ddq2 per tau | ddq2 at tau = 0] = X^T [I | -(b + M c)]
            sol = np.linalg.solve(X.T @ M @ X, np.column_stack([X.T, -X.T @ (b + M @ c)]))
            ddq0, B_ddq = X @ sol[:, -1] + c, X @ sol[:, :-1]
            # (2.9): lambda = rows dep of (M ddq + b - tau); f = Phi1^{-T} lambda
            MB = M @ np.column_stack([B_ddq, ddq0])
            lam = MB[self.dep]
            lam[:, -1] += b[self.dep]
            lam[:, self.dep] -= np.eye(self.r)
            f = solve_small(Phi1.T, lam)
            f0, B_f = f[:, -1], f[:, :-1]
            return Response(ddq0, B_ddq, f0, B_f)
        n, r = self.n, self.r
        K = np.block([[M, -Ph.T], [Ph, np.zeros((r, r))]])
        rhs0 = np.concatenate([-b, -ref.dPhi_dq_times(q, dq) - 2 * self.alpha * Ph @ dq
                               - self.beta ** 2 * ref.phi(q)])
        Kinv = np.linalg.inv(K)
        sol0 = Kinv @ rhs0
        B = Kinv[:, :n]
        return Response(sol0[:n], B[:n], sol0[n:], B[n:])

    def accel_and_force(self, q: np.ndarray, dq: np.ndarray,
                        tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ddq (n,) and the normal force f (r,) in newtons, pressing positive."""
        return self.response(q, dq)(np.asarray(tau, float))

    def derivative(self, state: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """d(state)/dt under torque tau (n,)."""
        q, dq = self.full(state)
        ddq, _ = self.accel_and_force(q, dq, tau)
        if self.formulation == "reduced":
            return np.concatenate([dq[self.ind], ddq[self.ind]])
        return np.concatenate([dq, ddq])

    def step_rk4(self, state: np.ndarray, tau: np.ndarray, dt: float,
                 substeps: int = 1) -> np.ndarray:
        """Classical RK4 over dt in `substeps` equal steps, tau held constant (zero-order hold)."""
        h = dt / substeps
        x = np.asarray(state, float)
        for _ in range(substeps):
            k1 = self.derivative(x, tau)
            k2 = self.derivative(x + 0.5 * h * k1, tau)
            k3 = self.derivative(x + 0.5 * h * k2, tau)
            k4 = self.derivative(x + h * k3, tau)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x


class Sensor:
    """Joint and force measurements. "ideal": exact, continuous time (the caller solves the
    force loop with Plant.response). "sampled": called once per control sample with the true
    (q, dq, f); adds joint noise (std sim.joint_noise, rad, on q), encoder quantisation
    (sim.quantisation, rad, on q), force noise (sim.force_noise, N) and bias (sim.force_bias, N),
    then returns the measurement taken sim.delay samples earlier (the oldest one until the
    buffer fills). dq is passed through exactly (a velocity estimate is the controller's own
    business). Noise comes from numpy's default_rng(sim.seed)."""

    def __init__(self, spec: Spec, mode: str | None = None):
        self.mode = mode or spec["sim.sensor"]
        if self.mode not in ("ideal", "sampled"):
            raise SpecError(f"spec field sim.sensor: {self.mode!r} is not ideal or sampled")
        self.period = 1.0 / float(spec["controller.rate"])
        self.force_noise = float(spec["sim.force_noise"])
        self.force_bias = float(spec["sim.force_bias"])
        self.joint_noise = float(spec["sim.joint_noise"])
        self.quantisation = float(spec["sim.quantisation"])
        self.delay = int(spec["sim.delay"])
        self.seed = int(spec["sim.seed"])
        self.reset()

    @property
    def ideal(self) -> bool:
        return self.mode == "ideal"

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self._buffer: list = []

    def measure(self, q: np.ndarray, dq: np.ndarray, f: np.ndarray):
        """(q_m, dq_m, f_m) from the true values at this sample instant."""
        q, dq, f = (np.array(x, dtype=float) for x in (q, dq, f))
        if self.ideal:
            return q, dq, f
        if self.joint_noise > 0:
            q = q + self.joint_noise * self.rng.standard_normal(q.shape)
        if self.quantisation > 0:
            q = self.quantisation * np.round(q / self.quantisation)
        f = f + self.force_bias
        if self.force_noise > 0:
            f = f + self.force_noise * self.rng.standard_normal(f.shape)
        self._buffer.append((q, dq, f))
        if len(self._buffer) > self.delay + 1:
            self._buffer.pop(0)
        return self._buffer[0]
