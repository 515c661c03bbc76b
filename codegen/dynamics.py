"""Rigid-body dynamics of the serial chain as CasADi SX graphs: RNEA, the Slotine-Li form
M ddqr + C(q, dq) dqr + G with the Christoffel C (THEORY 2), the regressor Y (THEORY 3), M, C, G.

One body-frame Newton-Euler recursion serves them all (Pinocchio's conventions, spatial.py):
- forward pass: actual link velocities v_i (from dq), reference velocities vr_i (from dqr) and
  reference accelerations a_i = iXp a_p + S_i ddqr_i + v_i x (S_i dqr_i), with a_0 = -gravity so
  that G comes out of the same pass. a_i is iX0 (J0_i ddqr + dJ0_i dqr), J0_i the base-frame
  Jacobian (its columns move with v_k). The body-frame derivative would give vr_i x (S_i dq_i)
  instead; that C reproduces C dq but is not the Christoffel one (dM/dt - 2C is not skew; the
  tests catch it);
- link force f_i = I_i a_i + B(I_i, v_i) vr_i with
  B(I, v) = 1/2 [v x* I - I (v x) + (I v) xbar*]   (Echeandia & Wensing 2021, Niemeyer &
  Slotine 1991). B + B^T = v x* I - I v x = dI/dt in base coordinates, which is what makes
  dM/dt - 2C skew; B(I, v) v = v x* I v gives back the ordinary RNEA at dqr = dq;
- the per-link W form: f_i is linear in link i's 10 parameters, f_i = W_i theta_i, and W_i
  (6 x 10, 39 structural nonzeros) is formed once from the forward pass (`link_regressor`);
  the torque of every estimate (theta1, theta2) and the adjoint W_i^T w of the adaptation
  then share it;
- inward pass: f_p += pXi f_i; tau_i = S_i^T f_i.
The cost is O(n). Everything is linear in theta, so Y is the exact Jacobian with respect to theta.

Shapes: q, dq, dqr, ddqr (n,); theta (10 n,), link by link in Pinocchio's order; tau (n,).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from . import spatial as sp
from .kinematics import joint_transforms
from .robot import Robot

SX = ca.SX


@dataclass
class Link:
    """What the forward pass knows about link i (all in link i's frame)."""
    R: SX           # (3, 3) frame in the parent frame
    p: SX           # (3,)
    S: tuple        # motion subspace (linear, angular), constants
    v: tuple        # actual spatial velocity
    vr: tuple       # reference velocity (v itself when dqr is dq)
    a: tuple        # reference acceleration J ddqr + dJ dqr (with a_0 = -gravity if asked)


def _zero_motion() -> tuple:
    return (SX.zeros(3), SX.zeros(3))


def forward_pass(robot: Robot, q: SX, dq: SX, dqr: SX | None, ddqr: SX,
                 gravity: bool = True) -> list[Link]:
    """Link velocities and reference accelerations. dqr None: dqr = dq (plain RNEA; saves the
    second velocity pass). gravity False drops the base acceleration (for M and C)."""
    g = ca.DM(robot.gravity)
    v_p, vr_p = _zero_motion(), _zero_motion()
    a_p = (-g, SX.zeros(3)) if gravity else _zero_motion()
    links = []
    for i, (R, p, S) in enumerate(joint_transforms(robot, q)):
        v = sp.add(sp.motion_to_child(R, p, v_p), sp.scale(dq[i], S))
        vr = v if dqr is None else sp.add(sp.motion_to_child(R, p, vr_p), sp.scale(dqr[i], S))
        dqr_i = dq[i] if dqr is None else dqr[i]
        a = sp.add(sp.motion_to_child(R, p, a_p), sp.scale(ddqr[i], S),
                   sp.motion_cross_motion(v, sp.scale(dqr_i, S)))
        links.append(Link(R, p, S, v, vr, a))
        v_p, vr_p, a_p = v, vr, a
    return links


def link_regressor(link: Link) -> SX:
    """(6, 10) W with W theta_i = I a + B(I, v) vr, the link's force (lin; ang) for parameters
    theta_i (module docstring). Written out, with w = omega, wr = omega_r, and
    P = sym(w wr^T) (P_kl = (w_k wr_l + wr_k w_l) / 2):
        b = a_lin + wr x v_lin                      (column m: (b; 0); at vr = v: a + w x v)
        c = a_ang - 1/2 w x wr                      (the angular acceleration the inertia sees)
        columns h:  lin [c]x + P - tr(P) 1,  ang -[b]x
        columns I:  ang L(c) + (w x I(e_k) wr + wr x I(e_k) w) / 2,  L(x) iota = I3(iota) x.
    39 structural nonzeros, about 70 operations; the linear velocity v_r,lin does not enter."""
    (vl, w), (_, wr), (al, aw) = link.v, link.vr, link.a
    same = link.vr is link.v
    wr = w if same else wr
    x = [[w[k] * wr[l] for l in range(3)] for k in range(3)]      # w_k wr_l
    P = [[x[k][l] if (k == l or same) else 0.5 * (x[k][l] + x[l][k]) for l in range(3)]
         for k in range(3)]
    b = al + sp.cross(wr, vl)
    c = aw if same else aw - 0.5 * ca.vertcat(x[1][2] - x[2][1], x[2][0] - x[0][2],
                                               x[0][1] - x[1][0])
    W = SX(6, 10)
    W[0:3, 0] = b
    W[0, 1], W[0, 2], W[0, 3] = -(P[1][1] + P[2][2]), P[0][1] - c[2], P[0][2] + c[1]
    W[1, 1], W[1, 2], W[1, 3] = P[0][1] + c[2], -(P[0][0] + P[2][2]), P[1][2] - c[0]
    W[2, 1], W[2, 2], W[2, 3] = P[0][2] - c[1], P[1][2] + c[0], -(P[0][0] + P[1][1])
    W[3, 2], W[3, 3] = b[2], -b[1]
    W[4, 1], W[4, 3] = -b[2], b[0]
    W[5, 1], W[5, 2] = b[1], -b[0]
    # columns Ixx, Ixy, Iyy, Ixz, Iyz, Izz (rows: the angular part)
    cols = [(c[0], P[0][2], -P[0][1]),
            (c[1] - P[0][2], c[0] + P[1][2], P[0][0] - P[1][1]),
            (-P[1][2], c[1], P[0][1]),
            (c[2] + P[0][1], P[2][2] - P[0][0], c[0] - P[1][2]),
            (P[1][1] - P[2][2], c[2] - P[0][1], c[1] + P[0][2]),
            (P[1][2], -P[0][2], c[2])]
    for k, col in enumerate(cols):
        for i, e in enumerate(col):
            W[3 + i, 4 + k] = e
    return W


def link_force(theta_i: SX, link: Link, W: SX | None = None) -> tuple:
    """(lin, ang) = W theta_i, W = link_regressor(link) unless given."""
    f = (link_regressor(link) if W is None else W) @ theta_i
    return (f[0:3], f[3:6])


def link_regressors(links: list[Link]) -> list[SX]:
    """W_i of every link (`link_regressor`)."""
    return [link_regressor(lk) for lk in links]


def inward_pass(links: list[Link], forces: list[tuple]) -> SX:
    """Accumulate link forces towards the base; tau_i = S_i^T f_i. Returns (n,)."""
    n = len(links)
    tau = [None] * n
    acc = None
    for i in reversed(range(n)):
        f = forces[i] if acc is None else sp.add(forces[i], acc)
        tau[i] = sp.dot(links[i].S, f)
        acc = sp.force_to_parent(links[i].R, links[i].p, f)
    return ca.vertcat(*tau)


def link_parameters(theta: SX, i: int) -> SX:
    """theta_i, link i's 10 parameters, from the stacked (10 n,) vector."""
    return theta[10 * i:10 * i + 10]


def joint_torques(links: list[Link], theta: SX, Ws: list[SX] | None = None) -> SX:
    """(n,) the inward pass over the link forces W_i theta_i with parameters theta (10 n,);
    Ws: the links' W (link_regressors) when the caller has them already."""
    Ws = link_regressors(links) if Ws is None else Ws
    return inward_pass(links, [link_force(link_parameters(theta, i), lk, W)
                               for i, (lk, W) in enumerate(zip(links, Ws))])


def _recursion(robot: Robot, q, dq, dqr, ddqr, theta, gravity: bool = True) -> SX:
    return joint_torques(forward_pass(robot, q, dq, dqr, ddqr, gravity), theta)


def rnea(robot: Robot, q: SX, dq: SX, ddq: SX, theta: SX) -> SX:
    """(n,) inverse dynamics M ddq + C dq + G (gravity as a base acceleration)."""
    return _recursion(robot, q, dq, None, ddq, theta)


def slotine_li(robot: Robot, q: SX, dq: SX, dqr: SX, ddqr: SX, theta: SX) -> SX:
    """(n,) M(q) ddqr + C(q, dq) dqr + G(q), C the Christoffel factorisation; O(n)."""
    return _recursion(robot, q, dq, dqr, ddqr, theta)


def regressor(robot: Robot, q: SX, dq: SX, dqr: SX, ddqr: SX) -> SX:
    """(n, 10 n) Y with Y theta = slotine_li(q, dq, dqr, ddqr, theta). The recursion is linear
    in theta, so its Jacobian does not depend on theta."""
    theta = SX.sym("theta", 10 * robot.n)
    return ca.jacobian(slotine_li(robot, q, dq, dqr, ddqr, theta), theta)


def mass_matrix(robot: Robot, q: SX, theta: SX) -> SX:
    """(n, n) M(q): the recursion at rest, without gravity, differentiated in ddqr."""
    ddq = SX.sym("ddq", robot.n)
    z = SX.zeros(robot.n)
    return ca.jacobian(_recursion(robot, q, z, None, ddq, theta, gravity=False), ddq)


def coriolis_matrix(robot: Robot, q: SX, dq: SX, theta: SX) -> SX:
    """(n, n) the Christoffel C(q, dq): the recursion's part linear in dqr."""
    dqr = SX.sym("dqr", robot.n)
    z = SX.zeros(robot.n)
    return ca.jacobian(_recursion(robot, q, dq, dqr, z, theta, gravity=False), dqr)


def gravity_vector(robot: Robot, q: SX, theta: SX) -> SX:
    """(n,) G(q)."""
    z = SX.zeros(robot.n)
    return _recursion(robot, q, z, None, z, theta)


def symbols(n: int) -> dict[str, SX]:
    """The named inputs of the dynamics and NE Functions: q, dq, ddq, dqr, ddqr, e (n,),
    theta (10 n,), mu (scalar)."""
    out = {k: SX.sym(k, n) for k in ("q", "dq", "ddq", "dqr", "ddqr", "e")}
    out["theta"], out["mu"] = SX.sym("theta", 10 * n), SX.sym("mu")
    return out


def make_functions(robot: Robot, table: dict) -> dict[str, ca.Function]:
    """name -> casadi Function from a table name -> (input names, output names, builder);
    builder(robot, *inputs) returns one SX or a tuple of them."""
    s = symbols(robot.n)
    out = {}
    for name, (ins, res, build) in table.items():
        args = [s[k] for k in ins]
        val = build(robot, *args)
        vals = list(val) if isinstance(val, tuple) else [val]
        out[name] = ca.Function(name, args, vals, list(ins), list(res))
    return out


FUNCTIONS = {
    "rnea": (("q", "dq", "ddq", "theta"), ("tau",), rnea),
    "slotine_li": (("q", "dq", "dqr", "ddqr", "theta"), ("tau",), slotine_li),
    "regressor": (("q", "dq", "dqr", "ddqr"), ("Y",), regressor),
    "M": (("q", "theta"), ("M",), mass_matrix),
    "C": (("q", "dq", "theta"), ("C",), coriolis_matrix),
    "G": (("q", "theta"), ("G",), gravity_vector),
}


def functions(robot: Robot) -> dict[str, ca.Function]:
    """'rnea', 'slotine_li', 'regressor', 'M', 'C', 'G' as casadi Functions with named inputs
    (q, dq, ddq, dqr, ddqr, theta as above) and named outputs (tau, Y, M, C, G)."""
    return make_functions(robot, FUNCTIONS)
