"""The NE law (C1)-(C3) of Jean & Fu, THEORY 7: the control torque tau_r from one Newton-Euler
recursion with the estimated inertias, and the per-link adaptation vectors.

(C2) in the mixed-velocity reading that makes Lemma 4.1 exact: the recursion of dynamics.py with
the reference acceleration a_j - mu v~_j (v~_j = v_j - vr_j = J_j (dq - dqr)), i.e. with the joint
argument ddqr - mu (dq - dqr), so
    tau_r = M^ (ddqr - mu (dq - dqr)) + C^(q, dq) dqr + G^,
C^ the Christoffel factorisation built from the estimates.

Adaptation: link j's force F_j = W_j theta_j is linear in its 10 parameters (W_j formed once,
dynamics.link_regressor); the law needs W_j^T v~_j, the gradient of the power v~_j . F_j with
respect to theta_j. Stacked over the links
this is Y(q, dq, dqr, ddqr - mu (dq - dqr))^T e with v~_j = J_j e: the LE gradient with a
block-diagonal gain. (C1), the reference on the dependent joints, is the caller's (constraint).

Shapes: q, dq, dqr, ddqr, e (n,); theta (10 n,); mu a scalar (SX or number).
"""
from __future__ import annotations

import casadi as ca

from . import spatial as sp
from .dynamics import Link, forward_pass, joint_torques, link_regressors, make_functions
from .robot import Robot

SX = ca.SX


def forward(robot: Robot, q: SX, dq: SX, dqr: SX, ddqr: SX, mu,
            e: SX | None = None) -> list[Link]:
    """The forward pass at the joint acceleration ddqr - mu e, e the velocity error (default
    dq - dqr; the control step passes X s, the same on the constraint and what the paper's
    reduced analysis (4.6) uses when a measured dq leaves its tangent): in every link the
    reference acceleration becomes a_j - mu v~_j, since the pass is linear in it. It does not
    depend on the estimates: the step evaluates it once for both estimate halves, the torque
    and the adaptation."""
    return forward_pass(robot, q, dq, dqr, ddqr - mu * (dq - dqr if e is None else e))


def ne_torque(robot: Robot, q: SX, dq: SX, dqr: SX, ddqr: SX, theta: SX, mu) -> SX:
    """(n,) tau_r of (C2) with the estimates theta."""
    return joint_torques(forward(robot, q, dq, dqr, ddqr, mu), theta)


def adaptation(links: list[Link], e: SX, Ws: list[SX] | None = None) -> SX:
    """(10 n,) W_j^T (J_j e), j = 1..n, stacked, from the forward pass (Ws: the links' W, see
    dynamics.link_regressors, when the caller has them). With e = dq - dqr, J_j e is link j's
    velocity error v~_j; the split law passes e zero outside the joints it adapts for (the
    links before them then get structural zeros)."""
    Ws = link_regressors(links) if Ws is None else Ws
    out, w = [], (SX.zeros(3), SX.zeros(3))
    for j, (lk, W) in enumerate(zip(links, Ws)):
        w = sp.add(sp.motion_to_child(lk.R, lk.p, w), sp.scale(e[j], lk.S))   # J_j e
        out.append(W.T @ sp.vec6(w))
    return ca.vertcat(*out)


def joint_rows(links: list[Link], rows: list, Ws: list[SX] | None = None) -> SX:
    """(len(rows), 10 n) the rows `rows` of the recursion's regressor: tau_i = sum_j
    (W_j^T S_i^(j)) . theta_j over the links j >= i, S_i^(j) joint i's axis seen from link j
    (the inward pass's dual). The split laws' dependent rows use them twice: tau1 = Y1 theta1
    and the adaptation Y1^T (E s), each link's row formed once."""
    Ws = link_regressors(links) if Ws is None else Ws
    n = len(links)
    out = []
    for i in rows:
        w = (ca.DM(links[i].S[0]), ca.DM(links[i].S[1]))
        blocks = [SX(1, 10) for _ in range(i)]
        for j in range(i, n):
            if j > i:
                w = sp.motion_to_child(links[j].R, links[j].p, w)
            blocks.append((Ws[j].T @ sp.vec6(w)).T)
        out.append(ca.horzcat(*blocks))
    return ca.vertcat(*out)


def ne_adaptation(robot: Robot, q: SX, dq: SX, dqr: SX, ddqr: SX, mu, e: SX) -> SX:
    """(10 n,) `adaptation` at the arguments of ne_torque."""
    return adaptation(forward(robot, q, dq, dqr, ddqr, mu), e)


FUNCTIONS = {
    "ne_torque": (("q", "dq", "dqr", "ddqr", "theta", "mu"), ("tau_r",), ne_torque),
    "ne_adaptation": (("q", "dq", "dqr", "ddqr", "mu", "e"), ("w",), ne_adaptation),
}


def functions(robot: Robot) -> dict[str, ca.Function]:
    """'ne_torque' -> tau_r (n,), 'ne_adaptation' -> w (10 n,), as casadi Functions with the
    named inputs listed in FUNCTIONS."""
    return make_functions(robot, FUNCTIONS)
