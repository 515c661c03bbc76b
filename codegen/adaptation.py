"""The discrete parameter update of the laws (THEORY 10): `gradient` (the paper's law) or
`physical` (the paper's law with a gain that respects the geometry of rigid bodies, kept
inside the set of physical bodies).

Both are "update, then use": theta_{k+1} is computed from theta_k and the adaptation vector g_k
(which depends on the measured state only, so nothing is circular) and the step's torque is
built with theta_{k+1}. For the fast exchange between s and theta~ this acts like symplectic
Euler (stable for omega dt < 2) where the explicit rule needs omega dt < 2 zeta.

gradient: theta_{k+1} = theta_k - dt R g_k, R = Gamma^{-1} = diag(rate), one rate a parameter.

physical: link j's parameters are physical iff its pseudo-inertia
J = [[1/2 tr(I) 1 - I, h], [h^T, m]] is positive definite (Wensing, Kim & Slotine 2017); with a
mass floor, J' = J - floor e4 e4^T must be. Three things keep the estimate there:
1. the gain: theta_dot = -R_j g with the constant, symmetric positive definite
   R_j = (diag(rate)^{-1} + eps_j H_j)^{-1}, H_j the Hessian of -log det J' at the initial
   estimate (the metric of Lee, Wensing & Park's natural adaptation, frozen at theta0;
   codegen.estimates.metrics). It is the paper's rate where the body is thick and slows the
   directions in which it is thin (Panda's link 2 is within 1e-6 of flat: with the paper's rate
   the gradient law left the physical set within a few samples on 99.7 % of a 3 s run). A
   constant block-diagonal gain keeps the paper's Lyapunov proof as it is;
2. the smooth parameter projection of Ioannou & Sun (1996) and Lavretsky & Gibson (2011), in
   that gain's metric, onto the convex set S = {ell >= -C_OUT}, ell(theta) = log det J'(theta)
   - log det J'(theta0) (log det is concave, and S lies inside the physical set):
       f = (-ell - C_IN) / (C_OUT - C_IN)   (f <= 0 inside, 0 < f <= 1 in the boundary layer),
       y <- y - f R df (df . y) / (df . R df)   when f > 0 and df . y > 0,   y = -R g,
   df = -T*(J'^{-1}) / (C_OUT - C_IN) the gradient of f. It slides the estimate along the
   boundary instead of stopping it, is the paper's law exactly wherever f <= 0, and keeps its
   Lyapunov function (theta~^T R^{-1} (Proj y - y) <= 0 when the true parameters are in
   {f <= 0});
3. a certificate: a sampled step can overshoot S by O(dt), so a link's step is accepted only
   if J'(theta_{k+1}) has positive LDL^T pivots, else that link keeps theta_k. Every committed
   estimate is physical by construction, not by luck; `refused` counts the links refused at
   a step (a diagnostic: with the gain and the projection it should stay 0).

Why not the natural adaptation itself (tried first): its gain J (x) J follows the estimate, so
an estimate that grows adapts faster and faster. Matched to the gradient law's rate along the
mass at theta0 it tracked planar3-line to 0.033 rad in continuous time against 0.0007 rad for
the gradient law (it slows the centre-of-mass directions a hundredfold), and diverged sampled.

Cost: per link a 10 x 10 constant gain (twice), two 4 x 4 LDL^T and one inverse; O(n).
Shapes: theta (10 n,) link by link, Pinocchio's order (m, h_x, h_y, h_z, I_xx, I_xy, I_yy, I_xz,
I_yz, I_zz); g like theta.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

SX = ca.SX
C_IN = 4 * math.log(10.0)    # the projection acts once det J' shrank 10^4-fold from theta0
C_OUT = 4 * math.log(100.0)  # and stops the shrinking at 10^8-fold (geometric mean: 1/100)


def pseudo_inertia(th: SX) -> SX:
    """(4, 4) J of one link's 10 parameters."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = (th[k] for k in range(10))
    sxx, syy, szz = 0.5 * (-ixx + iyy + izz), 0.5 * (ixx - iyy + izz), 0.5 * (ixx + iyy - izz)
    return ca.vertcat(ca.horzcat(sxx, -ixy, -ixz, hx), ca.horzcat(-ixy, syy, -iyz, hy),
                      ca.horzcat(-ixz, -iyz, szz, hz), ca.horzcat(hx, hy, hz, m))


def adjoint(S: SX) -> SX:
    """(10,) T*(S) of a symmetric 4 x 4 S: x . T*(S) = <S, J(x)> for every x."""
    return ca.vertcat(S[3, 3], 2 * S[0, 3], 2 * S[1, 3], 2 * S[2, 3],
                      0.5 * (-S[0, 0] + S[1, 1] + S[2, 2]), -2 * S[0, 1],
                      0.5 * (S[0, 0] - S[1, 1] + S[2, 2]), -2 * S[0, 2], -2 * S[1, 2],
                      0.5 * (S[0, 0] + S[1, 1] - S[2, 2]))


def ldl(A: SX) -> tuple[list, list]:
    """A = L diag(d) L^T of a symmetric 4 x 4 matrix, unrolled, no pivoting: (L as rows, unit
    lower triangular; d). A is positive definite iff every d is positive."""
    n = A.shape[0]
    L = [[SX(1.0) if i == j else SX(0.0) for j in range(n)] for i in range(n)]
    d = []
    for j in range(n):
        d.append(A[j, j] - sum((L[j][k] ** 2 * d[k] for k in range(j)), SX(0.0)))
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] * d[k] for k in range(j)), SX(0.0))) / d[j]
    return L, d


def ldl_inverse(L: list, d: list) -> SX:
    """A^{-1} = L^{-T} diag(1/d) L^{-1} from A's LDL^T, only the upper triangle formed."""
    n = len(d)
    N = [[SX(1.0) if i == j else SX(0.0) for j in range(n)] for i in range(n)]   # L^{-1}
    for i in range(n):
        for j in range(i - 1, -1, -1):
            N[i][j] = -sum((L[i][k] * N[k][j] for k in range(j, i)), SX(0.0))
    dinv = [1 / dk for dk in d]
    out = SX(n, n)
    for i in range(n):
        for j in range(i, n):
            out[i, j] = sum((N[k][i] * N[k][j] * dinv[k] for k in range(j, n)), SX(0.0))
            out[j, i] = out[i, j]
    return out


def _shifted(th: SX, floor: float) -> SX:
    J = pseudo_inertia(th)
    J[3, 3] = J[3, 3] - floor
    return J


def projected_rate(th: SX, g: SX, R: np.ndarray, floor: float, logdet0: float) -> SX:
    """(10,) Proj(theta, -R g) of one link (item 2 of the module docstring)."""
    L, d = ldl(_shifted(th, floor))
    ell = sum((ca.log(ca.fmax(dk, 1e-300)) for dk in d), SX(0.0)) - logdet0
    width = C_OUT - C_IN
    f = (-ell - C_IN) / width
    df = -adjoint(ldl_inverse(L, d)) / width
    Rm = ca.DM(R)
    y, Rdf = -(Rm @ g), Rm @ df
    dfy = ca.dot(df, y)
    active = ca.logic_and(f > 0, dfy > 0)
    return y - ca.if_else(active, f * dfy / ca.fmax(ca.dot(df, Rdf), 1e-300), 0) * Rdf


def bounded(step: SX, bound: float) -> tuple[SX, SX]:
    """(step shortened to Euclidean length <= bound, shortened 0/1): the envelope's
    limits.theta_step, so that one bad sample cannot move an estimate far."""
    size = ca.sqrt(ca.sumsqr(step) + 1e-300)     # + 1e-300: differentiable at 0 (the check)
    return step * (bound / ca.fmax(size, bound)), size > bound


def certified_step(th: SX, step: SX, floor: float) -> tuple[SX, SX]:
    """(theta_{k+1}, refused 0/1) of one link: th + step if J' stays positive definite."""
    _, d = ldl(_shifted(th + step, floor))
    ok = ca.logic_and(ca.logic_and(d[0] > 0, d[1] > 0), ca.logic_and(d[2] > 0, d[3] > 0))
    return ca.if_else(ok, th + step, th), 1 - ok


def update(theta: SX, g: SX, rate: np.ndarray, dt: float, mode: str, step_bound: np.ndarray,
           metric: np.ndarray | None = None, floor: np.ndarray | None = None,
           logdet0: np.ndarray | None = None) -> tuple[SX, SX, SX]:
    """(theta_{k+1} like theta, links shortened, links refused) from theta_k and g_k: gradient
    (rate: one a parameter) or physical (metric (n, 10, 10), floor and logdet0 (n,): one a
    link, from codegen.estimates); every link's step at most step_bound[j] long."""
    out, shortened, refused = [], SX(0.0), SX(0.0)
    for j in range(theta.shape[0] // 10):
        blk = slice(10 * j, 10 * j + 10)
        if mode == "gradient":
            y = -ca.DM(rate[blk]) * g[blk]
        else:
            y = projected_rate(theta[blk], g[blk], metric[j], float(floor[j]), float(logdet0[j]))
        step, short = bounded(dt * y, float(step_bound[j]))
        shortened = shortened + short
        if mode == "gradient":
            out.append(theta[blk] + step)
            continue
        nxt, bad = certified_step(theta[blk], step, float(floor[j]))
        out.append(nxt)
        refused = refused + bad
    return ca.vertcat(*out), shortened, refused
