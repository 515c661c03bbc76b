"""codegen.reduced against Pinocchio: Mbar, Cbar, Gbar of (2.12) and the regressors of
(3.1)-(3.3), with M, C, G from pinocchio.crba / computeCoriolisMatrix /
computeGeneralizedGravity as the oracle. X and dX/dt come from codegen.constraint (checked
against finite differences of Omega and Pinocchio's Jacobian in test_constraint.py)."""
from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest

from codegen import constraint as cn
from codegen import reduced as rd
from conftest import pin_MCG, random_theta, relerr
from test_constraint import assemble, case, omega, on_constraint, partition

SX = ca.SX
CASES = ("planar2-line", "planar3-line", "ur5-plane", "panda-plane", "panda-sphere",
         "panda-cylinder", "panda-2planes", "panda-3planes")
OUT = ("Mbar", "Cbar", "Gbar", "w1", "w2", "w_shared", "w_split", "E", "X", "dX")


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
    w1, w2 = rd.omega_split(*args, du, ddu, cq=cq)
    outs = [Mbar, Cbar, Gbar, w1, w2, rd.omega_shared(*args, du, ddu, cq=cq),
            rd.omega_reduced_split(*args, du, ddu, cq=cq), cq["E"], cq["X"], cq["dX"]]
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


@pytest.mark.parametrize("name", CASES)
def test_omega_identities(name):
    """(3.1)-(3.3) against Pinocchio's Y theta = M ddqr + C dqr + G with dqr = X du,
    ddqr = X ddu + dX du; split form with two different estimates theta1, theta2; and
    omega^T theta = Mbar ddu + Cbar du + Gbar (Mbar, Cbar, Gbar from Pinocchio's M, C, G)."""
    R, _, _ = case(name)
    part = partition(name)
    rng = np.random.default_rng(4)
    for q, dq2, du, ddu, theta in states(name, 3, 4):
        theta2 = random_theta(rng, R)
        V = evaluate(name, q, dq2, du, ddu, theta)
        X, dX, E = V["X"], V["dX"], V["E"]
        dq, dqr, ddqr = X @ dq2, X @ du, X @ ddu + dX @ du

        def Ytheta(th):
            M, C, G = pin_MCG(R, q, dq, th)
            return M @ ddqr + C @ dqr + G, (M, C, G)
        y1, (M, C, G) = Ytheta(theta)
        y2, _ = Ytheta(theta2)
        assert relerr(V["w1"] @ theta, y1[part.dep]) < 1e-9
        assert relerr(V["w2"] @ theta2, y2[part.ind]) < 1e-9
        assert relerr(V["w_shared"] @ theta, X.T @ y1) < 1e-9
        assert relerr(V["w_split"] @ np.concatenate([theta, theta2]),
                      E.T @ y1[part.dep] + y2[part.ind]) < 1e-9
        reduced = X.T @ M @ X @ ddu + X.T @ (M @ dX + C @ X) @ du + X.T @ G
        assert relerr(V["w_shared"] @ theta, reduced) < 1e-9
        assert relerr(V["w_split"] @ np.concatenate([theta, theta]), reduced) < 1e-9
        # and the same against codegen's own Mbar, Cbar, Gbar (consistency of the two routes)
        assert relerr(V["w_shared"] @ theta,
                      V["Mbar"] @ ddu + V["Cbar"] @ du + V["Gbar"].reshape(-1)) < 1e-9
