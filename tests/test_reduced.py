"""codegen.reduced against Pinocchio: Mbar, Cbar, Gbar of (2.12), with M, C, G from pinocchio.crba / computeCoriolisMatrix /
computeGeneralizedGravity as the oracle. X and dX/dt come from codegen.constraint (checked
against finite differences of Omega and Pinocchio's Jacobian in test_constraint.py)."""
from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest
from conftest import pin_MCG, random_theta, relerr
from test_constraint import assemble, case, omega, on_constraint, partition

from codegen import constraint as cn
from codegen import reduced as rd

SX = ca.SX
CASES = ("planar2-line", "planar3-line", "ur5-plane", "panda-plane", "panda-sphere",
         "panda-cylinder", "panda-2planes", "panda-3planes")
OUT = ("Mbar", "Cbar", "Gbar", "E", "X", "dX")


@functools.lru_cache(maxsize=None)
def reduced_fn(name: str) -> ca.Function:
    R, surfaces, _ = case(name)
    part = partition(name)
    m = len(part.ind)
    q, theta = SX.sym("q", R.n), SX.sym("theta", 10 * R.n)
    dq2, du, ddu = SX.sym("dq2", m), SX.sym("du", m), SX.sym("ddu", m)
    cq = cn.constraint_quantities(R, surfaces, part, q, dq2)
    args = (R, surfaces, part, q, dq2)
    Mbar, Cbar, Gbar = rd.reduced_dynamics(*args, theta, cq=cq)
    outs = [Mbar, Cbar, Gbar, cq["E"], cq["X"], cq["dX"]]
    return ca.Function("reduced", [q, dq2, du, ddu, theta], outs,
                       ["q", "dq2", "du", "ddu", "theta"], list(OUT))


def evaluate(name, q, dq2, du, ddu, theta) -> dict:
    res = reduced_fn(name).call({"q": q, "dq2": dq2, "du": du, "ddu": ddu, "theta": theta})
    return {k: np.array(v) for k, v in res.items()}


def states(name: str, count: int, seed: int):
    """(q on the constraint, dq2, du, ddu, theta) with fixed seeds."""
    R, _, _ = case(name)
    m = len(partition(name).ind)
    rng = np.random.default_rng(seed)
    for k in range(count):
        q = on_constraint(name, 1000 * seed + k, spread=0.3)
        dq2, du, ddu = (rng.standard_normal(m) for _ in range(3))
        yield q, dq2, du, ddu, random_theta(rng, R)


@pytest.mark.parametrize("name", CASES)
def test_reduced_dynamics_against_pinocchio(name):
    """Mbar = X^T M X, Cbar = X^T (M dX + C X), Gbar = X^T G with Pinocchio's M, C, G."""
    R, _, _ = case(name)
    for q, dq2, du, ddu, theta in states(name, 3, 1):
        V = evaluate(name, q, dq2, du, ddu, theta)
        X, dX = V["X"], V["dX"]
        M, C, G = pin_MCG(R, q, X @ dq2, theta)
        assert relerr(V["Mbar"], X.T @ M @ X) < 1e-9
        assert relerr(V["Cbar"], X.T @ (M @ dX + C @ X)) < 1e-9
        assert relerr(V["Gbar"].reshape(-1), X.T @ G) < 1e-9


@pytest.mark.parametrize("name", CASES)
def test_Mbar_symmetric_positive_definite(name):
    R, _, _ = case(name)
    theta = R.theta_vector()                     # physical parameters: M is positive definite
    for q, dq2, du, ddu, _ in states(name, 5, 2):
        Mbar = evaluate(name, q, dq2, du, ddu, theta)["Mbar"]
        assert relerr(Mbar, Mbar.T) < 1e-12
        assert np.linalg.eigvalsh(Mbar).min() > 1e-6 * np.abs(Mbar).max()


@pytest.mark.parametrize("name", CASES)
def test_dMbar_minus_2Cbar_is_skew(name):
    """N = dMbar/dt - 2 Cbar along a constrained motion q2(t) = q2 + t dq2, q1 = Omega(q2(t)):
    dMbar/dt by central differences (h = 1e-5);
    |N + N^T| < 1e-6 (|dMbar/dt| + 2 |Cbar|) (Frobenius; m = 1: N = 0). The wrong
    Cbar = X^T C X (dropping M dX/dt) must fail the same check, so the test has teeth."""
    R, _, _ = case(name)
    part = partition(name)
    theta = R.theta_vector()
    for q, dq2, du, ddu, _ in states(name, 3, 3):
        q1, q2 = q[part.dep], q[part.ind]

        def Mbar_at(t):
            q2t = q2 + t * dq2
            return evaluate(name, assemble(part, omega(name, q2t, q1), q2t), dq2, du, ddu,
                            theta)["Mbar"]
        h = 1e-5
        dMbar = (Mbar_at(h) - Mbar_at(-h)) / (2 * h)
        V = evaluate(name, q, dq2, du, ddu, theta)
        scale = np.linalg.norm(dMbar) + 2 * np.linalg.norm(V["Cbar"])
        N = dMbar - 2 * V["Cbar"]
        assert np.linalg.norm(N + N.T) < 1e-6 * scale
        X = V["X"]
        _, C, _ = pin_MCG(R, q, X @ dq2)
        N_wrong = dMbar - 2 * X.T @ C @ X
        assert np.linalg.norm(N_wrong + N_wrong.T) > 1e-3 * scale
