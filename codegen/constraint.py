"""The constraint side (THEORY 1): surfaces pi(p), phi(q) = pi(h(q)), the partition q = [q1; q2],
Phi1, Phi2, E, F, A, X and Omega(q2).

Conventions (docs/architecture.md): q is in URDF order; the partition is two index lists `dep`
(q1, r joints) and `ind` (q2, m joints). Full-length matrices stay in URDF row order, so the
paper's X = [E; I_m] is here the n x m matrix with X[dep, :] = E and X[ind, :] = I_m, and
A = [I_r, -E] is the r x n matrix with A[:, dep] = I_r and A[:, ind] = -E.

Phi1 is inverted in closed form (r <= 3): the generated C then holds a handful of multiplications
and one division by det(Phi1), no pivoting branches. The step guards that division with
`phi1_min_sv`.

Omega(q2) by Newton (`omega_newton`), tolerance measured (tests/test_constraint.py::
test_newton_iterations: 40 starts per case, q2 within 0.2 rad of nominal, the guess within 0.1 rad
of the solution in every q1 joint; worst |q1 - Omega(q2)| after k iterations):

    k              1        2        3        4
    planar2      4e-4     2e-9     1e-16    1e-16
    ur5 plane    1e-3     2e-7     3e-15    2e-16
    panda plane  3e-3     2e-6     9e-13    4e-16
    panda sphere 9e-3     6e-5     2e-9     4e-16
    panda r = 3  3e-2     3e-4     1e-7     5e-15

so 4 iterations reach 1e-12 from within 0.1 rad on every robot and surface tested (quadratic
convergence: the error roughly squares each step). The spec default of 8
(controller.newton_iterations) leaves 4 spare steps for guesses farther away.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import SpecError
from .kinematics import contact_point, contact_point_numeric, joint_transforms
from .robot import Robot
from .spatial import cross
from .spec import Surface

SX = ca.SX

SV_SINGULAR = 1e-6     # Phi1 with a smaller singular value at nominal_q is rejected
TIE = 1e-9             # relative: singular values this close count as a tie in choose_partition
TINY = 1e-300          # guards 0/0 in phi1_min_sv: a zero Phi1 gives 0, never NaN


# --- surfaces --------------------------------------------------------------------------------

def surface_pi(surface: Surface, p: SX) -> SX:
    """pi(p) (1,) for one surface, normalised so that on the surface its gradient is the unit
    outward normal: pi is then a signed distance in metres and the multiplier is in newtons."""
    d = p - ca.DM(surface.point)
    if surface.type == "plane":
        return ca.dot(ca.DM(surface.normal), d)
    if surface.type == "sphere":
        return ca.norm_2(d) - surface.radius
    if surface.type == "cylinder":
        a = ca.DM(surface.normal)
        return ca.norm_2(d - ca.dot(a, d) * a) - surface.radius
    raise SpecError(f"spec field constraint.type: {surface.type!r} is not supported")


def phi(robot: Robot, surfaces: list, q: SX) -> SX:
    """phi(q) = pi(h(q)), (r,)."""
    p = contact_point(robot, q)
    return ca.vertcat(*[surface_pi(s, p) for s in surfaces])


def _phi_numeric(robot: Robot, surfaces: list, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """phi (r,) and Phi = dphi/dq (r, n) at a numeric q."""
    qs = SX.sym("q", robot.n)
    ph = phi(robot, surfaces, qs)
    f = ca.Function("phi_Phi", [qs], [ph, ca.jacobian(ph, qs)])
    v, J = f(np.asarray(q, dtype=float))
    return np.array(v).reshape(-1), np.array(J)


# --- partition -------------------------------------------------------------------------------

@dataclass(frozen=True)
class Partition:
    """q1 = q[dep] (r dependent joints), q2 = q[ind] (m independent joints), both sorted."""
    dep: list[int]
    ind: list[int]

    @property
    def perm(self) -> list:
        """[dep; ind]: the paper's order of q as indices into URDF order."""
        return list(self.dep) + list(self.ind)


def _partition(n: int, dep) -> Partition:
    dep = sorted(dep)
    return Partition(dep=dep, ind=[i for i in range(n) if i not in dep])


def _min_sv(Phi: np.ndarray, dep) -> float:
    return float(np.linalg.svd(Phi[:, list(dep)], compute_uv=False)[-1])


def choose_partition(robot: Robot, surfaces: list, nominal_q,
                     dependent_names: list | None = None) -> Partition:
    """The partition: the given joint names (checked), or else the r joints whose Phi1 at
    nominal_q has the largest smallest singular value (ties: the first in URDF order)."""
    r, n = len(surfaces), robot.n
    if r >= n:
        raise SpecError(f"spec field constraint: {r} constraint(s) on a robot with {n} joints "
                        f"leave no independent joint (need r < n)")
    _, Phi = _phi_numeric(robot, surfaces, nominal_q)
    combos = list(itertools.combinations(range(n), r))
    ranked = sorted(combos, key=lambda c: -_min_sv(Phi, c))
    if dependent_names is None:
        # exact ties happen (symmetric poses); the first in URDF order wins, not rounding noise
        top = _min_sv(Phi, ranked[0])
        best = next(c for c in combos if _min_sv(Phi, c) >= top * (1 - TIE))
        if _min_sv(Phi, best) < SV_SINGULAR:
            raise SpecError(f"spec field constraint: dphi/dq at robot.nominal_q has rank < {r} "
                            f"(the constraints are redundant or the contact point cannot move "
                            f"off the surface there); change nominal_q or the constraints")
        return _partition(n, best)
    where = "spec field partition.dependent"
    unknown = [x for x in dependent_names if x not in robot.joint_names]
    if unknown:
        raise SpecError(f"{where}: no joint {unknown[0]!r} among the movable joints "
                        f"({', '.join(robot.joint_names)}; a joint of robot.locked_joints is "
                        f"not one)")
    if len(set(dependent_names)) != len(dependent_names) or len(dependent_names) != r:
        raise SpecError(f"{where}: expected {r} distinct joint name(s), one per constraint, "
                        f"got {list(dependent_names)}")
    dep = [robot.joint_names.index(x) for x in dependent_names]
    sv = _min_sv(Phi, dep)
    if sv < SV_SINGULAR:
        good = [c for c in ranked if _min_sv(Phi, c) >= SV_SINGULAR][:3]
        names = "; ".join(", ".join(robot.joint_names[i] for i in c)
                          + f" (sv {_min_sv(Phi, c):.3g})" for c in good)
        raise SpecError(f"{where}: Phi1 = dphi/dq1 is singular at robot.nominal_q (smallest "
                        f"singular value {sv:.2e} < {SV_SINGULAR:g}): these joints cannot keep "
                        f"the point on the surface; choose e.g. {names or 'none works'}, "
                        f"or omit the field")
    return _partition(n, dep)


# --- assembling full-length vectors and matrices in URDF order --------------------------------

def scatter_rows(part: Partition, top: SX, bottom: SX) -> SX:
    """The n-row matrix whose rows dep are `top` and rows ind are `bottom` (the paper's
    [top; bottom] put back in URDF order)."""
    stacked = ca.vertcat(top, bottom)
    inv = np.argsort(part.perm)
    return stacked[[int(i) for i in inv], :]


def scatter_cols(part: Partition, left: SX, right: SX) -> SX:
    """The n-column matrix whose columns dep are `left` and columns ind are `right`."""
    return scatter_rows(part, left.T, right.T).T


def inv_small(A: SX) -> SX:
    """Closed-form inverse of an r x r matrix, r <= 3 (adjugate over determinant)."""
    r = A.shape[0]
    if r == 1:
        return 1 / A
    if r == 2:
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        return ca.vertcat(ca.horzcat(A[1, 1], -A[0, 1]), ca.horzcat(-A[1, 0], A[0, 0])) / det
    if r == 3:
        c0, c1, c2 = A[:, 0], A[:, 1], A[:, 2]
        adj = ca.vertcat(cross(c1, c2).T, cross(c2, c0).T, cross(c0, c1).T)
        return adj / ca.dot(c0, cross(c1, c2))
    raise SpecError(f"spec field constraint: at most 3 constraints, got {r}")


def _det(A: SX) -> SX:
    r = A.shape[0]
    if r == 1:
        return A[0, 0]
    if r == 2:
        return A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return ca.dot(A[:, 0], cross(A[:, 1], A[:, 2]))


# --- the constraint quantities ---------------------------------------------------------------

def _surfaces_at(surfaces: list, p: SX) -> tuple:
    """pi (r,), its gradient G^T (r, 3) and its Hessians (r of 3 x 3) at the point p."""
    ps = SX.sym("p", 3)
    pis = ca.vertcat(*[surface_pi(s, ps) for s in surfaces])
    at = [ca.jacobian(pis, ps)] + [ca.hessian(pis[j], ps)[0] for j in range(len(surfaces))]
    ph, Gt, *Hs = ca.substitute([pis] + at, [ps], [p])
    return ph, Gt, Hs


def geometric_rates(robot: Robot, surfaces: list, q: SX) -> tuple:
    """(phi (r,), Phi (r, n), dPhi) with dPhi(dq) -> (r, n) = dPhi/dt along dq, from the joint
    frames in the base frame (the geometric Jacobian) instead of differentiating phi through the
    chain. With z_i joint i's axis, o_i its origin, w_i, do_i their rates and p the contact point:
    the Jacobian's column i is z_i x (p - o_i) (revolute) or z_i (prismatic), its rate
    (w_i x z_i) x (p - o_i) + z_i x (dp - do_i) or w_i x z_i; Phi = G^T J with G^T = dpi/dp at p,
    whose rate is (H_s dp)^T a surface (H_s its Hessian; 0 for a plane). O(n); on planar
    chains, whose frames compose into plane rotations, the fewest operations of the three forms
    (laws.constraint_form picks the form)."""
    n, k = robot.n, robot.contact_joint
    R0, o = ca.DM.eye(3), SX.zeros(3)
    axes = []                                     # (revolute, z_i, o_i) of joints 0..k
    for i, (R, p, _) in enumerate(joint_transforms(robot, q)[:k + 1]):
        o = o + R0 @ p
        R0 = R0 @ R
        axes.append((robot.kinds[i] == "revolute", R0 @ ca.DM(robot.axes[i]), o))
    pc = o + R0 @ ca.DM(robot.contact_p)
    ph, Gt, Hs = _surfaces_at(surfaces, pc)
    cols = [cross(z, pc - oi) if rev else z for rev, z, oi in axes] + [SX.zeros(3)] * (n - k - 1)
    J = ca.horzcat(*cols)

    def dPhi(dq: SX) -> SX:
        w, do, o_prev, rates = SX.zeros(3), SX.zeros(3), SX.zeros(3), []
        for i, (rev, z, oi) in enumerate(axes):
            do = do + cross(w, oi - o_prev)      # w: the parent's rate here
            if rev:
                w = w + dq[i] * z
            else:
                do = do + dq[i] * z
            rates.append((rev, z, oi, w, do))
            o_prev = oi
        dpc = do + cross(w, pc - o_prev)
        dJ = ca.horzcat(*[cross(cross(wi, z), pc - oi) + cross(z, dpc - doi) if rev
                          else cross(wi, z) for rev, z, oi, wi, doi in rates],
                        SX.zeros(3, n - k - 1))
        dGt = ca.vertcat(*[(H @ dpc).T for H in Hs])
        return Gt @ dJ + dGt @ J

    return ph, Gt @ J, dPhi


def frame_rates(robot: Robot, surfaces: list, q: SX) -> tuple:
    """(phi, Phi, dPhi) as `geometric_rates` returns them, from the joint frames themselves: every
    vector stays in the frame it is built in, so no frame is composed into the base frame (the
    3 x 3 product R0 R a joint that `geometric_rates` pays). With r_i the contact point in
    frame i (inward: r_{i-1} = p_i + R_i r_i), g_i the surface gradient G^T rotated out to frame
    i (g_i = R_i^T g_{i-1}), a_i joint i's axis and l_i = a_i x r_i (revolute) or a_i (prismatic)
    its lever: Phi_i = g_i^T l_i. Along dq, with w_i frame i's angular velocity in frame i and
    dr_i the rate of r_i (inward: dr_{i-1} = R_i (dr_i + dq_i l_i)), the lever's rate is
    w_i x l_i + a_i x dr_i (revolute) or w_i x a_i, and the gradient's rate in the base frame
    H dp (H the surface's Hessian, 0 for a plane), rotated out as g: dPhi_i = g_i^T (rate of
    l_i) + h_i^T l_i."""
    n, k = robot.n, robot.contact_joint
    T = joint_transforms(robot, q)[:k + 1]
    rev = [robot.kinds[i] == "revolute" for i in range(k + 1)]
    ax = [ca.DM(robot.axes[i]) for i in range(k + 1)]
    pts, x = [None] * (k + 1), ca.DM(robot.contact_p)      # r_i: the contact point in frame i
    for i in reversed(range(k + 1)):
        pts[i] = x
        x = T[i][1] + T[i][0] @ x
    pc = x
    ph, Gt, Hs = _surfaces_at(surfaces, pc)

    def outward(M: SX) -> list:
        """M (3, r) in the base frame, then in each frame 0..k."""
        out = []
        for R, _, _ in T:
            M = R.T @ M
            out.append(M)
        return out

    g = outward(Gt.T)
    lever = [cross(ax[i], pts[i]) if rev[i] else ax[i] for i in range(k + 1)]
    zeros = SX.zeros(len(surfaces), n - k - 1)
    Phi = ca.horzcat(*[g[i].T @ lever[i] for i in range(k + 1)], zeros)

    def dPhi(dq: SX) -> SX:
        w, ws = SX.zeros(3), []
        for i, (R, _, _) in enumerate(T):
            w = (R.T @ w + dq[i] * ax[i]) if rev[i] else R.T @ w
            ws.append(w)
        dr, drs = SX.zeros(3), [None] * (k + 1)
        for i in reversed(range(k + 1)):
            drs[i] = dr
            dr = T[i][0] @ (dr + dq[i] * lever[i])
        h = outward(ca.horzcat(*[H @ dr for H in Hs]))        # dr is now the contact's rate
        cols = [g[i].T @ (cross(ws[i], lever[i]) + (cross(ax[i], drs[i]) if rev[i] else 0))
                + h[i].T @ lever[i] for i in range(k + 1)]
        return ca.horzcat(*cols, zeros)

    return ph, Phi, dPhi


RATES = {"geometric": geometric_rates, "frames": frame_rates}


def constraint_quantities(robot: Robot, surfaces: list, part: Partition, q: SX,
                          dq2: SX, form: str = "derivatives") -> dict:
    """SX expressions at (q (n,), dq2 (m,)), with r = len(surfaces), m = n - r:
    'phi' (r,), 'Phi' (r, n), 'Phi1' (r, r), 'Phi2' (r, m), 'Phi1_inv' (r, r),
    'E' (r, m) = -Phi1^{-1} Phi2, 'F' (r, m) = dE/dt along dq = X dq2,
    'A' (r, n) = Phi1^{-1} Phi, 'X' (n, m), 'dX' (n, m) = dX/dt, 'dq' (n,) = X dq2.
    Full-length ones are in URDF order (module docstring). form "geometric" or "frames": phi
    and Phi from `geometric_rates` or `frame_rates` (RATES), and 'dPhi' (r, n) = dPhi/dt along dq
    too; "derivatives": from phi through the chain and CasADi's Jacobian."""
    if form != "derivatives":
        ph, Phi, rate = RATES[form](robot, surfaces, q)
    else:
        ph = phi(robot, surfaces, q)
        Phi = ca.jacobian(ph, q)
    Phi1, Phi2 = Phi[:, part.dep], Phi[:, part.ind]
    Phi1_inv = inv_small(Phi1)
    E = -Phi1_inv @ Phi2
    r, m = E.shape
    X = scatter_rows(part, E, SX.eye(m))
    dq = X @ dq2
    # F = dE/dt: the directional derivative of E along dq (exact, not a numeric difference).
    F = ca.reshape(ca.jtimes(ca.vec(E), q, dq), r, m)
    out = {"phi": ph, "Phi": Phi, "Phi1": Phi1, "Phi2": Phi2, "Phi1_inv": Phi1_inv,
           "E": E, "F": F, "A": Phi1_inv @ Phi, "X": X,
           "dX": scatter_rows(part, F, SX.zeros(m, m)), "dq": dq}
    if form != "derivatives":
        out["dPhi"] = rate(dq)
    return out


def phi1_min_sv(Phi1: SX) -> SX:
    """Smallest singular value of Phi1 (r x r, r <= 3), branch-free closed form (emittable C).

    The smallest one is computed as |det| / (product of the larger ones), which keeps its
    relative accuracy when Phi1 is nearly singular (where a direct eigenvalue formula would lose
    it to cancellation). r = 3: the largest eigenvalue of B = Phi1^T Phi1 by the trigonometric
    formula (Smith 1961), the other two from the remaining quadratic.
    Accuracy (tests/test_constraint.py, against numpy.linalg.svd): one small singular value,
    error below 1e-10 of it plus 1e-14 sv_max; two nearly equal singular values, an absolute
    error up to ~sqrt(eps) sv_max (1e-9 measured), harmless for a guard at 1e-3. A zero Phi1
    gives 0, never NaN."""
    r = Phi1.shape[0]
    if r == 1:
        return ca.fabs(Phi1[0, 0])
    det2 = _det(Phi1) ** 2                      # = det(B) = product of the eigenvalues
    B = Phi1.T @ Phi1
    tr = ca.trace(B)
    if r == 2:
        lmax = (tr + ca.sqrt(ca.fmax(tr ** 2 - 4 * det2, 0))) / 2
        return ca.sqrt(det2 / ca.fmax(lmax, TINY))
    if r != 3:
        raise SpecError(f"spec field constraint: at most 3 constraints, got {r}")
    c = tr / 3
    D = B - c * SX.eye(3)
    p = ca.sqrt(ca.sumsqr(D) / 6)
    h = ca.fmin(ca.fmax(_det(D / ca.fmax(p, TINY)) / 2, -1), 1)
    l1 = c + 2 * p * ca.cos(ca.acos(h) / 3)     # the largest eigenvalue
    # l2 + l3 and l2 l3 from the invariants: prod = det(B) / l1 and, by Cauchy-Binet,
    # l1 l2 + l1 l3 + l2 l3 = sum of the squared 2x2 minors of Phi1 (no cancellation when two
    # singular values are small, unlike tr(B) - l1).
    c0, c1, c2 = Phi1[:, 0], Phi1[:, 1], Phi1[:, 2]
    minors2 = ca.sumsqr(cross(c0, c1)) + ca.sumsqr(cross(c1, c2)) + ca.sumsqr(cross(c2, c0))
    prod = det2 / ca.fmax(l1, TINY)
    s = (minors2 - prod) / ca.fmax(l1, TINY)
    l2 = (s + ca.sqrt(ca.fmax(s ** 2 - 4 * prod, 0))) / 2
    return ca.sqrt(prod / ca.fmax(l2, TINY))


def omega_newton(robot: Robot, surfaces: list, part: Partition, q2: SX, q1_guess: SX,
                 iterations: int) -> SX:
    """Omega(q2) (r,): `iterations` Newton steps q1 <- q1 - Phi1^{-1} phi on phi(q1, q2) = 0,
    from q1_guess (r,), unrolled so that CasADi emits it as straight-line C. Tolerance: see the
    module docstring (4 steps reach 1e-12 from a guess within 0.1 rad)."""
    r = len(surfaces)
    q1s, q2s = SX.sym("q1", r), SX.sym("q2", len(part.ind))
    qs = scatter_rows(part, q1s, q2s)
    ph = phi(robot, surfaces, qs)
    step = ca.Function("newton_step", [q1s, q2s],
                       [q1s - inv_small(ca.jacobian(ph, q1s)) @ ph])
    q1 = q1_guess
    for _ in range(iterations):
        q1 = step(q1, q2)
    return q1


def surface_check(robot: Robot, surfaces: list, nominal_q, tol: float = 0.01) -> None:
    """SpecError if the contact point at nominal_q is farther than `tol` (m) from a surface."""
    p = contact_point_numeric(robot, np.asarray(nominal_q, dtype=float))
    for i, s in enumerate(surfaces):
        ps = SX.sym("p", 3)
        dist = float(ca.Function("pi", [ps], [surface_pi(s, ps)])(p))
        if not math.isfinite(dist) or abs(dist) > tol:
            where = f"constraint[{i}]" if len(surfaces) > 1 else "constraint"
            raise SpecError(f"spec field {where}: the contact point at robot.nominal_q, "
                            f"({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m, is {abs(dist):.4g} m from "
                            f"the {s.type} (tolerance {tol:g} m); move the {s.type} or change "
                            f"nominal_q")
