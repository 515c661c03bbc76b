"""codegen.ne: Lemma 4.1 against Pinocchio's M, C, G at the estimates, and the per-link
adaptation vectors against the LE gradient Y^T e (Pinocchio's regressor by polarisation).
Relative error 1e-9 on random states (fixed seeds)."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import (
    ROBOT_NAMES,
    pin_MCG,
    pin_regressor,
    random_state,
    random_theta,
    relerr,
)

from codegen import dynamics, ne

TOL = 1e-9
STATES = 4


@pytest.fixture(scope="module")
def laws(robots):
    """name -> (Robot, tau_r Function, adaptation Function, slotine_li Function), built once
    for this module."""
    out = {}
    for name, r in robots.items():
        f = ne.functions(r)
        sl = dynamics.make_functions(r, {"slotine_li": dynamics.FUNCTIONS["slotine_li"]})
        out[name] = (r, f["ne_torque"], f["ne_adaptation"], sl["slotine_li"])
    return out


def vec(x) -> np.ndarray:
    return x.full().reshape(-1)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_lemma_4_1(laws, name):
    """tau_r = M^ (ddqr - mu (dq - dqr)) + C^(q, dq) dqr + G^, hats: Pinocchio at theta^."""
    robot, tau_r, *_ = laws[name]
    rng = np.random.default_rng(11)
    for _ in range(STATES):
        q, dq, dqr, ddqr = random_state(rng, robot.n, 4)
        theta, mu = random_theta(rng, robot), rng.uniform(0.5, 20.0)
        M, C, G = pin_MCG(robot, q, dq, theta)
        want = M @ (ddqr - mu * (dq - dqr)) + C @ dqr + G
        assert relerr(vec(tau_r(q, dq, dqr, ddqr, theta, mu)), want) < TOL


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_mu_zero_is_the_slotine_li_form(laws, name):
    robot, tau_r, _, sl = laws[name]
    rng = np.random.default_rng(12)
    q, dq, dqr, ddqr = random_state(rng, robot.n, 4)
    theta = random_theta(rng, robot)
    assert relerr(vec(tau_r(q, dq, dqr, ddqr, theta, 0.0)),
                  vec(sl(q, dq, dqr, ddqr, theta))) < TOL


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_adaptation_is_the_block_LE_gradient(laws, name):
    """Stacked W_j^T (J_j e) = Y(q, dq, dqr, ddqr - mu (dq - dqr))^T e, block by block, for
    e = dq - dqr (shared estimates), a general e, and e zero outside a joint subset (split)."""
    robot, _, adapt, *_ = laws[name]
    rng = np.random.default_rng(13)
    n = robot.n
    for k in range(STATES):
        q, dq, dqr, ddqr, e = random_state(rng, n, 5)
        mu = rng.uniform(0.5, 20.0)
        Y = pin_regressor(robot, q, dq, dqr, ddqr - mu * (dq - dqr))
        mask = np.zeros(n)
        mask[rng.permutation(n)[: max(1, n // 2)]] = 1.0
        for ek in (dq - dqr, e, mask * e):
            assert relerr(vec(adapt(q, dq, dqr, ddqr, mu, ek)), Y.T @ ek) < TOL


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_adaptation_is_the_power_gradient(laws, name):
    """sum_j theta_j . W_j^T v~_j = v~ . tau_r (the power of the NE forces) at e = dq - dqr:
    ties the adaptation vectors to the same recursion as tau_r."""
    robot, tau_r, adapt, *_ = laws[name]
    rng = np.random.default_rng(14)
    q, dq, dqr, ddqr = random_state(rng, robot.n, 4)
    theta, mu = random_theta(rng, robot), 7.0
    e = dq - dqr
    lhs = theta @ vec(adapt(q, dq, dqr, ddqr, mu, e))
    rhs = e @ vec(tau_r(q, dq, dqr, ddqr, theta, mu))
    assert abs(lhs - rhs) < TOL * abs(rhs)


def test_ne_terms_share_one_forward_pass(laws):
    """tau_r and the adaptation vector from one forward pass (ne.forward) equal the separate functions, with fewer
    instructions than the two together (one forward pass, not two)."""
    robot, tau_r, adapt, *_ = laws["panda"]
    s = dynamics.symbols(robot.n)
    q, dq, dqr, ddqr, mu, theta, e = (s[k] for k in ("q", "dq", "dqr", "ddqr", "mu", "theta", "e"))
    links = ne.forward(robot, q, dq, dqr, ddqr, mu)
    t, w = dynamics.joint_torques(links, theta), ne.adaptation(links, e)
    law = ca.Function("terms", [q, dq, dqr, ddqr, theta, mu, e], [t, w])
    rng = np.random.default_rng(15)
    qv, dqv, dqrv, ddqrv, ev = random_state(rng, robot.n, 5)
    thv, muv = random_theta(rng, robot), 3.0
    tv, wv = law(qv, dqv, dqrv, ddqrv, thv, muv, ev)
    assert relerr(vec(tv), vec(tau_r(qv, dqv, dqrv, ddqrv, thv, muv))) < 1e-14
    assert relerr(vec(wv), vec(adapt(qv, dqv, dqrv, ddqrv, muv, ev))) < 1e-14
    assert law.n_instructions() < 0.9 * (tau_r.n_instructions() + adapt.n_instructions())


def test_ne_terms_for_the_split_law(laws):
    """Two estimate vectors and two error vectors from one forward pass equal the separate
    calls (what the split law computes)."""
    robot, tau_r, adapt, *_ = laws["ur5"]
    n = robot.n
    s = dynamics.symbols(n)
    q, dq, dqr, ddqr, mu = (s[k] for k in ("q", "dq", "dqr", "ddqr", "mu"))
    th = [ca.SX.sym(f"theta{k}", 10 * n) for k in (1, 2)]
    es = [ca.SX.sym(f"e{k}", n) for k in (1, 2)]
    links = ne.forward(robot, q, dq, dqr, ddqr, mu)
    taus = [dynamics.joint_torques(links, t) for t in th]
    ws = [ne.adaptation(links, e) for e in es]
    f = ca.Function("terms", [q, dq, dqr, ddqr, mu] + th + es, taus + ws)
    rng = np.random.default_rng(16)
    x = random_state(rng, n, 4)
    thv = [random_theta(rng, robot) for _ in th]
    ev = [rng.standard_normal(n) for _ in es]
    mu_v = 5.0
    out = f(*x, mu_v, *thv, *ev)
    for k in range(2):
        assert relerr(vec(out[k]), vec(tau_r(*x, thv[k], mu_v))) < 1e-14
        assert relerr(vec(out[2 + k]), vec(adapt(*x, mu_v, ev[k]))) < 1e-14
