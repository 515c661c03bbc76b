"""The reduced dynamics on the constraint (THEORY 2, (2.12)), from codegen.dynamics and
codegen.constraint: the nominal plant of the design-time stability check (codegen.stability).

Along the constraint dq = X dq2 and ddq = X ddq2 + dX/dt dq2 (X, dX/dt n x m, URDF row order:
dX/dt[dep] = F, dX/dt[ind] = 0). Substituting into M ddq + C dq + G = tau + A^T lambda and
multiplying by X^T (X^T A^T = 0) eliminates lambda:
    Mbar = X^T M X,  Cbar = X^T (M dX/dt + C X),  Gbar = X^T G          (m x m, m x m, m)
Every function takes an optional `cq`, the dict of constraint.constraint_quantities at the same
(q, dq2), so that a caller building several of them shares one constraint graph.
Shapes: q (n,), dq2 (m,), theta (p,) = (10 n,).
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
