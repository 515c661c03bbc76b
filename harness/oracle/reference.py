"""One numeric model of the constrained robot, from Pinocchio and numpy only (the oracle).

It never imports codegen's CasADi graphs: it uses the spec, the Robot description (which carries
the Pinocchio model) and Pinocchio's own algorithms, so comparing the generated code to it tests
something. Names and equations as in THEORY.md:

- h(q), Jh(q): the contact point and its Jacobian (LOCAL_WORLD_ALIGNED, linear part);
- pi(p): normalised surface functions (unit gradient = outward normal), phi(q) = pi(h(q));
- Phi = d(phi)/dq, Phi1 = Phi[:, dep], Phi2 = Phi[:, ind];
- E = -Phi1^{-1} Phi2, F = dE/dt, X = [E; I] (rows dep, ind), A = [I, -E] (columns dep, ind);
- M (crba, symmetrised), C (computeCoriolisMatrix: the Christoffel C of THEORY 2), G;
- the Slotine-Li regressor Y(q, dq, dqr, ddqr) by polarisation of Pinocchio's torque regressor.

Full-length vectors are in URDF order; "rows 1..r" of the paper are rows `dep`.
Shapes: n joints, r constraints, m = n - r, p = 10 n parameters.
"""
from __future__ import annotations

import copy
import itertools

import numpy as np
import pinocchio as pin

from codegen.errors import SpecError
from codegen.robot import Robot, load_robot
from codegen.spec import Spec, Surface

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
OMEGA_TOL = 1e-12       # |phi| at which the Newton solve of Omega stops
OMEGA_MAX_ITER = 50
PHYSICAL_MASS = 1e-9    # kg; below it a link's mass is handled through the regressor


# --- surfaces: pi(p), its gradient (the unit outward normal) and its Hessian --------------------

def surface_pi(s: Surface, p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(pi(p), d(pi)/dp (3,), d2(pi)/dp2 (3, 3)) for one normalised surface.
    plane: n.(p - point); sphere: |p - c| - R; cylinder: |P (p - point)| - R, P = I - a a^T."""
    p = np.asarray(p, dtype=float)
    if s.type == "plane":
        nrm = np.asarray(s.normal)
        return float(nrm @ (p - np.asarray(s.point))), nrm, np.zeros((3, 3))
    if s.type == "sphere":
        P = np.eye(3)
        d = p - np.asarray(s.point)
    elif s.type == "cylinder":
        a = np.asarray(s.normal)
        P = np.eye(3) - np.outer(a, a)
        d = P @ (p - np.asarray(s.point))
    else:
        raise SpecError(f"spec field constraint.type: {s.type!r} is not supported")
    rho = np.linalg.norm(d)
    if rho < 1e-9:
        raise SpecError(f"spec field constraint: the contact point is at the {s.type}'s centre, "
                        f"where its normal is undefined; move the surface or nominal_q")
    u = d / rho
    return float(rho - s.radius), u, (P - np.outer(u, u)) / rho


def solve_small(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A^{-1} B for the small r x r systems here; r = 1 by division (numpy's solve costs
    microseconds of overhead, and the plant calls this many times a step)."""
    if A.shape == (1, 1):
        return B / A[0, 0]
    return np.linalg.solve(A, B)


# --- partition --------------------------------------------------------------------------------

def choose_partition(Phi: np.ndarray, names: list[str] | None = None,
                     dependent: list[str] | None = None,
                     min_sv: float = 1e-3) -> tuple[list[int], list[int]]:
    """dep, ind index lists. Given `dependent` joint names, use them; otherwise the r columns of
    Phi (r, n) that maximise the smallest singular value of Phi1 (the issue-2 rule). SpecError
    if that value is below min_sv (controller.phi1_min_sv)."""
    r, n = Phi.shape
    if dependent is not None:
        names = list(names or [])
        missing = [d for d in dependent if d not in names]
        if missing or len(dependent) != r:
            raise SpecError(f"spec field partition.dependent: expected {r} joint name(s) of "
                            f"{', '.join(names)}; got {dependent!r}")
        dep = [names.index(d) for d in dependent]
    else:
        dep = list(max(itertools.combinations(range(n), r),
                       key=lambda c: np.linalg.svd(Phi[:, list(c)], compute_uv=False)[-1]))
    sv = np.linalg.svd(Phi[:, dep], compute_uv=False)[-1]
    if sv < min_sv:
        raise SpecError(f"spec field partition.dependent: Phi1 is singular at nominal_q "
                        f"(smallest singular value {sv:.2e} < {min_sv:.0e}) for dependent joints "
                        f"{[names[i] for i in dep] if names else dep}; choose other joints or "
                        f"move nominal_q")
    ind = [i for i in range(n) if i not in dep]
    return dep, ind


# --- the model ---------------------------------------------------------------------------------

class Reference:
    """Numeric M, C, G, regressor, constraint quantities of one robot + surfaces + partition.

    theta (10 n,) selects the inertial parameters (default: the URDF's). Not thread-safe: one
    pinocchio.Data is reused by every call."""

    def __init__(self, robot: Robot, surfaces: list[Surface], dep: list[int], ind: list[int],
                 theta: np.ndarray | None = None):
        self.robot, self.surfaces = robot, list(surfaces)
        self.dep, self.ind = list(dep), list(ind)
        self.n, self.r = robot.n, len(self.surfaces)
        self.m, self.p = self.n - self.r, 10 * self.n
        if sorted(self.dep + self.ind) != list(range(self.n)) or len(self.dep) != self.r:
            raise SpecError(f"partition: dep {dep} and ind {ind} must split the {self.n} joints "
                            f"into {self.r} dependent and {self.m} independent ones")
        self.model = pin.Model(robot.pin_model)
        # The contact point as its own frame: joint robot.contact_joint+1, placement from Robot.
        place = pin.SE3(np.asarray(robot.contact_R), np.asarray(robot.contact_p))
        self.frame_id = self.model.addFrame(
            pin.Frame("ahc_contact_point", robot.contact_joint + 1, place, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()
        self.q_nominal: np.ndarray | None = None      # (n,) spec's nominal_q, set by from_spec
        jm = list(self.model.joints)[1:]
        cont = np.asarray(robot.continuous, bool)
        self._plain = not cont.any()
        self._plain_j, self._cont_j = np.nonzero(~cont)[0], np.nonzero(cont)[0]
        self._iq = np.array([jm[int(j)].idx_q for j in self._plain_j], dtype=int)
        self._ic = np.array([jm[int(j)].idx_q for j in self._cont_j], dtype=int)
        self._lower = np.tril_indices(self.n, -1)
        self._set_theta(theta)

    def _set_theta(self, theta: np.ndarray | None) -> None:
        self._cache_key, self._cache = None, None
        self.theta = (self.robot.theta_vector() if theta is None
                      else np.asarray(theta, float).copy())
        if self.theta.shape != (self.p,):
            raise ValueError(f"theta: expected shape ({self.p},), got {self.theta.shape}")
        # Pinocchio needs a positive mass to build an Inertia; other theta (estimates that went
        # non-physical, "zero") are handled exactly through the regressor, linear in theta.
        # Non-positive-definite inertias with positive masses are fine: CRBA, RNEA and the
        # Coriolis matrix are linear in the inertia entries.
        self.physical = bool(np.all(self.theta[0::10] > PHYSICAL_MASS))
        if self.physical:
            for j in range(self.n):
                self.model.inertias[j + 1] = pin.Inertia.FromDynamicParameters(
                    self.theta[10 * j:10 * j + 10])

    @classmethod
    def from_spec(cls, spec: Spec, theta: np.ndarray | None = None) -> "Reference":
        """Load the robot of a spec, choose its partition (spec or automatic) and build."""
        robot = load_robot(spec["robot.urdf"], spec["robot.locked_joints"], spec["robot.frame"],
                           spec["robot.offset"], spec.extra.get("base_dir"))
        q0 = np.asarray(spec["robot.nominal_q"], float)
        if q0.shape != (robot.n,):
            raise SpecError(f"spec field robot.nominal_q: expected {robot.n} values "
                            f"({', '.join(robot.joint_names)}), got {q0.size}")
        probe = cls(robot, spec.surfaces, list(range(len(spec.surfaces))),
                    list(range(len(spec.surfaces), robot.n)))
        dep, ind = choose_partition(probe.Phi(q0), robot.joint_names, spec["partition.dependent"],
                                    spec["controller.phi1_min_sv"])
        out = cls(robot, spec.surfaces, dep, ind, theta)
        out.q_nominal = q0
        return out

    def with_theta(self, theta: np.ndarray) -> "Reference":
        """Same robot, surfaces and partition; other inertial parameters (10 n,). Cheap (about
        40 us: a Model copy), so a controller may call it every step; the copy shares this
        object's pinocchio.Data, which holds no state between calls."""
        out = copy.copy(self)              # shares robot, frame and Data (a workspace only)
        out.model = pin.Model(self.model)  # its own inertias
        out._set_theta(theta)
        return out

    def _pq(self, q: np.ndarray) -> np.ndarray:
        """Our q -> Pinocchio's configuration (continuous joints as cos, sin), vectorised."""
        q = np.asarray(q, dtype=float)
        if self._plain:
            return q
        out = np.empty(self.model.nq)
        out[self._iq] = q[self._plain_j]
        out[self._ic] = np.cos(q[self._cont_j])
        out[self._ic + 1] = np.sin(q[self._cont_j])
        return out

    def _contact(self, q: np.ndarray):
        """(p (3,), Jh (3, n), pi (r,), N (r, 3), [H_pi (3, 3)] * r) at q; one Pinocchio pass,
        cached for the last q (Newton, Phi and phi at one q reuse it)."""
        key = np.asarray(q, dtype=float).tobytes()
        if key != self._cache_key:
            J = pin.computeFrameJacobian(self.model, self.data, self._pq(q), self.frame_id, _LWA)
            p = np.array(self.data.oMf[self.frame_id].translation)
            surf = [surface_pi(s, p) for s in self.surfaces]
            self._cache = (p, np.array(J[:3]), np.array([v for v, _, _ in surf]),
                           np.array([g for _, g, _ in surf]), [H for _, _, H in surf])
            self._cache_key = key
        return self._cache

    # --- dynamics ---------------------------------------------------------------------------
    def Yp(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """(n, p) Pinocchio's torque regressor: Yp theta = M ddq + C(q, dq) dq + G."""
        return np.array(pin.computeJointTorqueRegressor(self.model, self.data, self._pq(q),
                                                        np.asarray(dq, float),
                                                        np.asarray(ddq, float)))

    def regressor(self, q, dq, dqr, ddqr) -> np.ndarray:
        """(n, p) Slotine-Li Y: Y theta = M ddqr + C(q, dq) dqr + G. The Christoffel form
        C(q, a) b is symmetric bilinear in (a, b), so it follows by polarisation of the quadratic
        form C(q, v) v that Pinocchio's regressor gives."""
        z = np.zeros(self.n)
        dq, dqr = np.asarray(dq, float), np.asarray(dqr, float)
        return self.Yp(q, z, ddqr) + 0.5 * (self.Yp(q, dq + dqr, z) - self.Yp(q, dq, z)
                                            - self.Yp(q, dqr, z) + self.Yp(q, z, z))

    def energy_regressors(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        """(Y_P, Y_R), each (r, p): rows dep of the regressors of M dq and of G - C^T dq
        (composite force learning, THEORY 10). M dq from Pinocchio's regressor at zero velocity
        with dq as the acceleration; row i of C^T dq is dq^T C e_i, the Christoffel C e_i
        from the Slotine-Li regressor with dqr = e_i (polarisation, as `regressor`)."""
        z = np.zeros(self.n)
        dq = np.asarray(dq, float)
        Yg = self.Yp(q, z, z)
        Y_P = (self.Yp(q, z, dq) - Yg)[self.dep]
        Yq = self.Yp(q, dq, z)
        rows = []
        for i in self.dep:
            e = np.zeros(self.n)
            e[i] = 1.0
            Ce = 0.5 * (self.Yp(q, dq + e, z) - Yq - self.Yp(q, e, z) + Yg)    # C(q, dq) e_i
            rows.append(Yg[i] - dq @ Ce)
        return Y_P, np.array(rows)

    def M(self, q: np.ndarray) -> np.ndarray:
        """(n, n) joint-space inertia matrix."""
        if not self.physical:
            z, G = np.zeros(self.n), self.G(q)
            return np.column_stack([self.Yp(q, z, e) @ self.theta - G for e in np.eye(self.n)])
        Mq = np.array(pin.crba(self.model, self.data, self._pq(q)))
        Mq[self._lower] = Mq.T[self._lower]           # crba fills the upper triangle only
        return Mq

    def C(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """(n, n) Christoffel Coriolis matrix (dM/dt - 2 C skew)."""
        if not self.physical:
            z = np.zeros(self.n)
            return np.column_stack([self.regressor(q, dq, e, z) @ self.theta - self.G(q)
                                    for e in np.eye(self.n)])
        return np.array(pin.computeCoriolisMatrix(self.model, self.data, self._pq(q),
                                                  np.asarray(dq, float)))

    def G(self, q: np.ndarray) -> np.ndarray:
        """(n,) generalised gravity."""
        if not self.physical:
            z = np.zeros(self.n)
            return self.Yp(q, z, z) @ self.theta
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, self._pq(q)))

    def rnea(self, q, dq, ddq) -> np.ndarray:
        """(n,) M ddq + C dq + G."""
        if not self.physical:
            return self.Yp(q, dq, ddq) @ self.theta
        return np.array(pin.rnea(self.model, self.data, self._pq(q), np.asarray(dq, float),
                                 np.asarray(ddq, float)))

    # --- contact kinematics -----------------------------------------------------------------
    def h(self, q: np.ndarray) -> np.ndarray:
        """(3,) contact point in the base frame."""
        return self._contact(q)[0].copy()

    def Jh(self, q: np.ndarray) -> np.ndarray:
        """(3, n) d h / dq."""
        return self._contact(q)[1].copy()

    def dJh(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """(3, n) d(Jh)/dt at (q, dq)."""
        pin.computeJointJacobiansTimeVariation(self.model, self.data, self._pq(q),
                                               np.asarray(dq, float))
        pin.updateFramePlacements(self.model, self.data)
        return np.array(pin.getFrameJacobianTimeVariation(self.model, self.data, self.frame_id,
                                                          _LWA)[:3])

    def phi(self, q: np.ndarray) -> np.ndarray:
        """(r,) phi(q) = pi(h(q)), metres."""
        return self._contact(q)[2].copy()

    def normals(self, q: np.ndarray) -> np.ndarray:
        """(r, 3) unit outward normals d(pi)/dp at h(q)."""
        return self._contact(q)[3].copy()

    def Phi(self, q: np.ndarray) -> np.ndarray:
        """(r, n) d(phi)/dq = N Jh."""
        _, J, _, N, _ = self._contact(q)
        return N @ J

    def dPhi(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """(r, n) d(Phi)/dt = N dJh/dt + (H_pi Jh dq)^T Jh, one row a surface."""
        dJ = self.dJh(q, dq)
        _, J, _, N, Hs = self._contact(q)
        v = J @ np.asarray(dq, float)
        return N @ dJ + np.array([(H @ v) @ J for H in Hs])

    def dPhi_dq_times(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """(r,) d(Phi)/dt dq: d2(phi)/dt2 = Phi ddq + this. The dJh dq part is the contact
        point's classical acceleration at ddq = 0."""
        dq = np.asarray(dq, float)
        pin.forwardKinematics(self.model, self.data, self._pq(q), dq, np.zeros(self.n))
        a = pin.getFrameClassicalAcceleration(self.model, self.data, self.frame_id, _LWA).linear
        _, J, _, N, Hs = self._contact(q)
        v = J @ dq
        return N @ np.asarray(a) + np.array([v @ H @ v for H in Hs])

    # --- partitioned constraint quantities --------------------------------------------------
    def Phi1(self, q: np.ndarray) -> np.ndarray:
        """(r, r) d(phi)/d(q1)."""
        return self.Phi(q)[:, self.dep]

    def E(self, q: np.ndarray) -> np.ndarray:
        """(r, m) dOmega/dq2 = -Phi1^{-1} Phi2."""
        Ph = self.Phi(q)
        return -solve_small(Ph[:, self.dep], Ph[:, self.ind])

    def X(self, q: np.ndarray) -> np.ndarray:
        """(n, m) dq = X dq2: rows dep = E, rows ind = I."""
        return self._embed_X(self.E(q))

    def _embed_X(self, E: np.ndarray) -> np.ndarray:
        X = np.zeros((self.n, self.m))
        X[self.dep], X[self.ind] = E, np.eye(self.m)
        return X

    def A(self, q: np.ndarray) -> np.ndarray:
        """(r, n) Phi1^{-1} Phi: columns dep = I, columns ind = -E."""
        A = np.zeros((self.r, self.n))
        A[:, self.dep], A[:, self.ind] = np.eye(self.r), -self.E(q)
        return A

    def F(self, q: np.ndarray, dq2: np.ndarray) -> np.ndarray:
        """(r, m) dE/dt along dq = X dq2: -Phi1^{-1} dPhi/dt X."""
        Ph = self.Phi(q)
        X = self._embed_X(-solve_small(Ph[:, self.dep], Ph[:, self.ind]))
        return -solve_small(Ph[:, self.dep], self.dPhi(q, X @ np.asarray(dq2, float)) @ X)

    def join(self, q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
        """(n,) full vector from its dep and ind parts."""
        q = np.zeros(self.n)
        q[self.dep], q[self.ind] = q1, q2
        return q

    def omega(self, q2: np.ndarray, q1_guess: np.ndarray) -> np.ndarray:
        """(r,) q1 = Omega(q2): Newton on phi(q1, q2) = 0 from q1_guess, to |phi| <= 1e-12."""
        q2 = np.asarray(q2, float)
        q1 = np.array(q1_guess, dtype=float)
        for _ in range(OMEGA_MAX_ITER):
            q = self.join(q1, q2)
            res = self.phi(q)
            if np.max(np.abs(res)) <= OMEGA_TOL:
                return q1
            step = solve_small(self.Phi1(q), res)
            q1 = q1 - step
            if np.max(np.abs(step)) < 1e-15 and np.max(np.abs(res)) < 1e-10:
                return q1                      # rounding floor above the tolerance: converged
        raise SpecError(f"constraint: Omega(q2) did not converge (|phi| = "
                        f"{np.max(np.abs(res)):.2e} m at q2 = {np.round(q2, 4).tolist()}); the "
                        f"surface is out of reach there, or Phi1 is singular")

    def complete(self, q2: np.ndarray, dq2: np.ndarray, ddq2: np.ndarray | None = None,
                 q1_guess: np.ndarray | None = None):
        """Full state on the constraint: q (n,), dq = X dq2, ddq = X ddq2 + [F dq2; 0]
        (ddq is None when ddq2 is). q1_guess defaults to q1 of q_nominal (zeros without it)."""
        if q1_guess is None:
            q1_guess = np.zeros(self.r) if self.q_nominal is None else self.q_nominal[self.dep]
        guess = q1_guess
        q = self.join(self.omega(q2, guess), q2)
        Ph = self.Phi(q)
        E = -solve_small(Ph[:, self.dep], Ph[:, self.ind])
        X = self._embed_X(E)
        dq2 = np.asarray(dq2, float)
        dq = X @ dq2
        if ddq2 is None:
            return q, dq, None
        Fdq2 = -solve_small(Ph[:, self.dep], self.dPhi_dq_times(q, dq))
        ddq = X @ np.asarray(ddq2, float)
        ddq[self.dep] += Fdq2
        return q, dq, ddq
