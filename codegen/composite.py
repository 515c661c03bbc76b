"""Composite force learning (beyond the paper, THEORY 10): the dependent-row equation (2.9) used
as a measurement of the estimates.

Rows dep of A^T are the identity, so rows dep of the full dynamics read
[M ddq + C dq + G]_dep = tau1 + lambda. With the Christoffel C, M ddq + C dq = d/dt(M dq) - C^T dq
and C^T dq = dT/dq (T the kinetic energy), so with the Lagrangian's pieces:
    d/dt [Y_P theta] + Y_R theta = tau1 + lambda,
    Y_P theta = [M dq]_dep = [dT/d(dq)]_dep,   Y_R theta = [G - C^T dq]_dep = [d(U - T)/dq]_dep,
both linear in theta and free of accelerations. T and U are sums over the links of a coefficient
row times the link's 10 parameters (`energy_coefficients`), so Y_P, Y_R are derivatives of those
rows, O(n) each.

Filtered by H = a/(s + a) (zero initial state) both sides give the residual
    eps = W1 theta^ - H[tau1 + lambda],   W1 = a (Y_P - H[Y_P]) + H[Y_R],
equal to W1 theta~ after the filter's transient. The composite law adds gamma_f W1^T eps to the
adaptation vector of the estimate behind the dependent rows (theta1, or the shared theta), so
the Lyapunov function of the motion law gets -gamma_f |W1 theta~|^2 and the force error goes to
zero without persistent excitation of the motion.

Discrete form (what the C step runs, at the samples t_k, alpha = 1 - exp(-a dt)):
    F_k = F_{k-1} + alpha (x_k - F_{k-1})           for x = Y_P, Y_R, u = tau1_{k-1} + lambda_k
    W1_k = (alpha / dt) (Y_P,k - F^P_{k-1}) + F^R_k,   eps_k = W1_k theta_k - F^u_k.
(alpha / dt)(Y_P,k - F^P_{k-1}) is exactly the filtered backward difference of Y_P; u pairs the
force measured at t_k with the torque held over the period before it. The first sample after
init (or after a rejected step, when the torque held is unknown) starts the filters from the
current sample as if the robot had been at rest: F^P = Y_P, F^R = Y_R, F^u = Y_R theta_k, so
eps starts at 0 and the learning fades in over 1/a seconds.

Written without selects (the same values): with keep = valid (1 - alpha),
F^P_next = Y_P + keep (F^P - Y_P) and F^R_next = Y_R + keep (F^R - Y_R) (= F^R_k when valid), so
W1 = (alpha / dt)(Y_P - F^P) + F^R_next; eps is 0 and F^u_next = Y_R theta at the first sample.

The state `comp`: [valid; tau1_prev (r); F^u (r); F^P; F^R], F^P and F^R only at the structural
nonzeros of Y_P and Y_R (column-major; a link before the dependent joints has none: its filter
entries would stay 0), so its length depends on the robot (`state_size`).
"""
from __future__ import annotations

import math

import casadi as ca

from . import spatial as sp
from .dynamics import forward_pass
from .kinematics import joint_poses
from .memo import Kept
from .robot import Robot

SX = ca.SX


def state_size(robot: Robot, dep: list) -> int:
    """Length of comp: 1 + 2 r + nnz(Y_P) + nnz(Y_R)."""
    sp_P, sp_R = sparsity(robot, dep)
    return 1 + 2 * len(dep) + sp_P.nnz() + sp_R.nnz()


def sparsity(robot: Robot, dep: list) -> tuple[ca.Sparsity, ca.Sparsity]:
    """The structural patterns of Y_P and Y_R (r, 10 n). Kept by robot and dep: the law, the
    stability check and the manifest each ask (80 ms a time for Panda)."""
    def make():
        q, dq = SX.sym("q", robot.n), SX.sym("dq", robot.n)
        Y_P, Y_R = energy_regressors(robot, list(dep), q, dq)
        return Y_P.sparsity(), Y_R.sparsity()
    return _SPARSITY.get((robot.digest(), tuple(dep)), make)


_SPARSITY = Kept(16)


def energy_coefficients(robot: Robot, q: SX, dq: SX) -> tuple[SX, SX]:
    """(t, u), each (10 n,): T = t . theta (kinetic energy, 1/2 v_j . I_j v_j a link) and
    U = u . theta (potential energy, -g . (m_j p_j + R_j h_j) a link, base frame)."""
    z = SX.zeros(robot.n)
    links = forward_pass(robot, q, dq, None, z, gravity=False)
    g = ca.DM(robot.gravity)
    t, u = [], []
    for lk, (R0, p0) in zip(links, joint_poses(robot, q)):
        t.append(0.5 * sp.inertia_pairing(lk.v, lk.v))
        u.append(ca.vertcat(-ca.dot(g, p0), -(R0.T @ g), SX.zeros(6)))
    return ca.vertcat(*t), ca.vertcat(*u)


def energy_regressors(robot: Robot, dep: list, q: SX, dq: SX) -> tuple[SX, SX]:
    """(Y_P, Y_R), each (r, 10 n): rows dep of the regressors of M dq and G - C^T dq."""
    t, u = energy_coefficients(robot, q, dq)
    Y_P = ca.jacobian(t, dq)[:, dep].T
    Y_R = ca.jacobian(u - t, q)[:, dep].T
    return Y_P, Y_R


def alpha(a: float, dt: float) -> float:
    """The filter's sampled gain 1 - exp(-a dt) (exact for an input held over the period)."""
    return -math.expm1(-a * dt)


def step(comp: SX, Y_P: SX, Y_R: SX, lam: SX, theta1: SX, a: float, dt: float,
         r: int) -> tuple[SX, SX, SX]:
    """(W1 (r, p), eps (r,), filters_next (comp without tau1_prev, to be completed by the
    caller)) at one sample; see the module docstring. lam: the measured multiplier (r,)."""
    al = alpha(a, dt)
    nP, nR = Y_P.nnz(), Y_R.nnz()
    valid = comp[0]
    tau1_prev, Fu = comp[1:1 + r], comp[1 + r:1 + 2 * r]
    Fp = SX(Y_P.sparsity(), comp[1 + 2 * r:1 + 2 * r + nP])
    Fr = SX(Y_R.sparsity(), comp[1 + 2 * r + nP:1 + 2 * r + nP + nR])
    keep = valid * (1 - al)
    Fr_next = Y_R + keep * (Fr - Y_R)
    Fu_new = Fu + al * (tau1_prev + lam - Fu)
    W1 = (al / dt) * (Y_P - Fp) + Fr_next
    # the first sample: filters from the sample itself (at rest), no learning yet
    eps = ca.if_else(valid, W1 @ theta1 - Fu_new, SX.zeros(r))
    Fu_next = ca.if_else(valid, Fu_new, Y_R @ theta1)
    Fp_next = Y_P + keep * (Fp - Y_P)
    return W1, eps, (Fu_next, _nonzeros(Fp_next), _nonzeros(Fr_next))


def _nonzeros(x: SX) -> SX:
    """The structural nonzeros of x as a column (column-major order)."""
    return ca.reshape(x.nz[:], x.nnz(), 1) if x.nnz() else SX(0, 1)


def pack(tau1: SX, filters: tuple) -> SX:
    """comp_next = [1; tau1 (r); F^u; F^P; F^R] (the filters' nonzeros)."""
    Fu, Fp, Fr = filters
    return ca.vertcat(SX(1.0), tau1, Fu, Fp, Fr)
