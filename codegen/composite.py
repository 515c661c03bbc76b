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

The state `comp`: [valid; tau1_prev (r); F^u (r); F^P (r p, column-major); F^R (r p)].
"""
from __future__ import annotations

import math

import casadi as ca

from . import spatial as sp
from .dynamics import forward_pass
from .kinematics import joint_poses
from .robot import Robot

SX = ca.SX


def state_size(r: int, p: int) -> int:
    return 1 + 2 * r + 2 * r * p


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
         r: int, p: int) -> tuple[SX, SX, SX]:
    """(W1 (r, p), eps (r,), filters_next (comp without tau1_prev, to be completed by the
    caller)) at one sample; see the module docstring. lam: the measured multiplier (r,)."""
    al = alpha(a, dt)
    valid = comp[0]
    tau1_prev, Fu = comp[1:1 + r], comp[1 + r:1 + 2 * r]
    Fp = ca.reshape(comp[1 + 2 * r:1 + 2 * r + r * p], r, p)
    Fr = ca.reshape(comp[1 + 2 * r + r * p:], r, p)
    Fr_new = Fr + al * (Y_R - Fr)
    Fu_new = Fu + al * (tau1_prev + lam - Fu)
    W1 = (al / dt) * (Y_P - Fp) + Fr_new
    eps = W1 @ theta1 - Fu_new
    # the first sample: filters from the sample itself (at rest), no learning yet
    start = 1 - valid
    Fp_next = ca.if_else(start, Y_P, Fp + al * (Y_P - Fp))
    Fr_next = ca.if_else(start, Y_R, Fr_new)
    Fu_next = ca.if_else(start, Y_R @ theta1, Fu_new)
    eps = ca.if_else(start, SX.zeros(r), eps)
    return W1, eps, (Fu_next, ca.vec(Fp_next), ca.vec(Fr_next))


def pack(tau1: SX, filters: tuple) -> SX:
    """comp_next = [1; tau1 (r); F^u; F^P; F^R]."""
    Fu, Fp, Fr = filters
    return ca.vertcat(SX(1.0), tau1, Fu, Fp, Fr)
