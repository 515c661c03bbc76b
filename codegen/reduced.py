"""The reduced dynamics on the constraint (THEORY 2, (2.12)) and the paper's regressors
omega1, omega2, omega (THEORY 3, (3.1)-(3.3)), from codegen.dynamics and codegen.constraint.

Along the constraint dq = X dq2 and ddq = X ddq2 + dX/dt dq2 (X, dX/dt n x m, URDF row order:
dX/dt[dep] = F, dX/dt[ind] = 0). Substituting into M ddq + C dq + G = tau + A^T lambda and
multiplying by X^T (X^T A^T = 0) eliminates lambda:
    Mbar = X^T M X,  Cbar = X^T (M dX/dt + C X),  Gbar = X^T G          (m x m, m x m, m)
The regressors take the q2-side reference u: dqr = X du, ddqr = X ddu + dX/dt du, and
    omega1^T = Y[dep] (r x p),  omega2^T = Y[ind] (m x p),  Y = Y(q, X dq2, dqr, ddqr) (n x p)
    shared:  omega^T = X^T Y = E^T omega1^T + omega2^T             (m x p), acts on theta
    split:   omega^T = [E^T omega1^T, omega2^T]                    (m x 2p), on [theta1; theta2]
so that omega^T theta = Mbar ddu + Cbar du + Gbar (shared, or split with theta1 = theta2 = theta).

Every function takes an optional `cq`, the dict of constraint.constraint_quantities at the same
(q, dq2), so that a caller building several of them shares one constraint graph.
Shapes: q (n,), dq2, du, ddu (m,), theta (p,) = (10 n,).
"""
from __future__ import annotations

import casadi as ca

from . import dynamics
from .constraint import Partition, constraint_quantities
from .robot import Robot

SX = ca.SX


def _cq(robot: Robot, surfaces: list, part: Partition, q: SX, dq2: SX, cq: dict | None) -> dict:
    return constraint_quantities(robot, surfaces, part, q, dq2) if cq is None else cq


def reduced_dynamics(robot: Robot, surfaces: list, part: Partition, q: SX, dq2: SX, theta: SX,
                     cq: dict | None = None) -> tuple[SX, SX, SX]:
    """(Mbar (m, m), Cbar (m, m), Gbar (m,)) of (2.12); dMbar/dt - 2 Cbar is skew."""
    c = _cq(robot, surfaces, part, q, dq2, cq)
    X, dX = c["X"], c["dX"]
    M = dynamics.mass_matrix(robot, q, theta)
    C = dynamics.coriolis_matrix(robot, q, c["dq"], theta)
    G = dynamics.gravity_vector(robot, q, theta)
    return X.T @ M @ X, X.T @ (M @ dX + C @ X), X.T @ G


def reference_motion(cq: dict, du: SX, ddu: SX) -> tuple[SX, SX]:
    """Full-order reference (dqr, ddqr) (n,) from the q2-side (du, ddu): X du, X ddu + dX du."""
    return cq["X"] @ du, cq["X"] @ ddu + cq["dX"] @ du


def _regressor(robot, surfaces, part, q, dq2, du, ddu, cq) -> tuple[dict, SX]:
    c = _cq(robot, surfaces, part, q, dq2, cq)
    dqr, ddqr = reference_motion(c, du, ddu)
    return c, dynamics.regressor(robot, q, c["dq"], dqr, ddqr)


def omega_split(robot: Robot, surfaces: list, part: Partition, q: SX, dq2: SX, du: SX, ddu: SX,
                cq: dict | None = None) -> tuple[SX, SX]:
    """(omega1^T (r, p), omega2^T (m, p)) of (3.1)-(3.2): the dep and ind rows of Y."""
    _, Y = _regressor(robot, surfaces, part, q, dq2, du, ddu, cq)
    return Y[part.dep, :], Y[part.ind, :]


def omega_shared(robot: Robot, surfaces: list, part: Partition, q: SX, dq2: SX, du: SX,
                 ddu: SX, cq: dict | None = None) -> SX:
    """omega^T = X^T Y (m, p): one estimate theta for both row blocks."""
    c, Y = _regressor(robot, surfaces, part, q, dq2, du, ddu, cq)
    return c["X"].T @ Y


def omega_reduced_split(robot: Robot, surfaces: list, part: Partition, q: SX, dq2: SX, du: SX,
                        ddu: SX, cq: dict | None = None) -> SX:
    """omega^T = [E^T omega1^T, omega2^T] (m, 2p) of (3.3), acting on [theta1; theta2]."""
    c = _cq(robot, surfaces, part, q, dq2, cq)
    w1, w2 = omega_split(robot, surfaces, part, q, dq2, du, ddu, c)
    return ca.horzcat(c["E"].T @ w1, w2)
