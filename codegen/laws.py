"""The control step of each scheme as ONE CasADi Function (THEORY 4-7, 10), plus the model
functions the generated C exports by role. The Python reference controllers
(harness/oracle/controllers.py) compute the same discrete rule from Pinocchio, never from these
graphs.

The step: inputs q (n), dq (n), f (r, measured normal force, N), ref = [q2d; dq2d; ddq2d; f_d]
(3m + r), theta-hat (P = 2p split, p shared), z (r, the integral of lambda - lambda_d), for
le-desired the table row Yd (n, p; the regressor along the desired trajectory, dense or with
its structural zeros dropped) and Ed (r, m), and with gains.gamma_f > 0 the composite state
comp (codegen.composite). Outputs: tau (n, saturated at limits.effort), theta_next (P), phi(q)
(r), sigma_min(Phi1) (1), z_next (r, clamped), diag (4: joints saturated, link updates
shortened to limits.theta_step, link updates refused as non-physical, integrals clamped)
[, comp_next]. The C wrapper checks the inputs (the envelope's plausibility checks) before and
phi and sigma_min after, before it commits the state.

Signals (THEORY 4): q2~ = q2 - q2d, dq2r = dq2d - k_r q2~, ddq2r = ddq2d - k_r (dq2 - dq2d),
s = dq2 - dq2r; (C1) dqr = X dq2r, ddqr = X ddq2r + dX dq2r; lambda = Phi1^T f,
kappa = K_f (lambda - lambda_d) - lambda + K_fi z (K_fi = 0: the paper's (3.7)).

Discrete rule (THEORY 10): the adaptation vector g_k (omega s, plus gamma_f W1^T eps) depends on
the measured state only; theta_{k+1} = update(theta_k, g_k) (codegen.adaptation: gradient or
physical), and tau_k is built with theta_{k+1} ("update, then use"); z_{k+1} = z_k + dt
(lambda_k - lambda_d,k) and tau_k uses z_k. dt = 1 / controller.rate.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import adaptation, composite, constraint, dynamics, estimates, limits, ne
from .model import Model

SX = ca.SX
REF_PARTS = ("q2d", "dq2d", "ddq2d", "f_d")     # the layout of `ref`, m, m, m, r numbers


@dataclass
class Law:
    """The Functions of one controller. `functions` maps role -> Function; every Function's name
    is its C symbol (prefixed with the spec name). `table_sparsity` is the sparsity of the
    le-desired row Yd (None for the other schemes)."""
    model: Model
    functions: dict
    table_sparsity: ca.Sparsity | None = None

    @property
    def step(self) -> ca.Function:
        return self.functions["step"]


def _diag(model: Model, key: str) -> ca.DM:
    return ca.diag(ca.DM(model.gain(key)))


def _signals(model: Model, q: SX, dq: SX, f: SX, ref: SX, z: SX) -> dict:
    """Everything the three laws share: THEORY 4 signals, constraint quantities, kappa."""
    spec, part = model.spec, model.part
    m, r = model.m, model.r
    q2d, dq2d, ddq2d, f_d = ref[:m], ref[m:2 * m], ref[2 * m:3 * m], ref[3 * m:3 * m + r]
    q2, dq2 = q[part.ind], dq[part.ind]
    k_r = spec["gains.k_r"]
    q2t = q2 - q2d
    dq2r = dq2d - k_r * q2t
    ddq2r = ddq2d - k_r * (dq2 - dq2d)
    s = dq2 - dq2r
    # F = dE/dt along the actual motion X dq2 (the measured dq2; dq1 is implied by it).
    cq = constraint.constraint_quantities(model.robot, model.surfaces, part, q, dq2)
    E, F = cq["E"], cq["F"]
    dqr = cq["X"] @ dq2r
    ddqr = cq["X"] @ ddq2r + constraint.scatter_rows(part, F @ dq2r, SX.zeros(m, 1))
    lam, lam_d = cq["Phi1"].T @ f, cq["Phi1"].T @ f_d
    # (3.7), plus the integral term K_fi z (0 by default: the paper's kappa)
    kappa = _diag(model, "gains.K_f") @ (lam - lam_d) - lam + _diag(model, "gains.K_fi") @ z
    return {"q2t": q2t, "s": s, "dqr": dqr, "ddqr": ddqr, "kappa": kappa, "E": E, "X": cq["X"],
            "phi": cq["phi"], "sv": constraint.phi1_min_sv(cq["Phi1"]), "dz": lam - lam_d,
            "lam": lam}


def _assemble(model: Model, sig: dict, top: SX, bottom: SX, E: SX) -> SX:
    """tau in URDF order: rows dep = top + kappa, rows ind = bottom - E^T kappa."""
    kappa = sig["kappa"]
    return constraint.scatter_rows(model.part, top + kappa, bottom - E.T @ kappa)


def _halves(model: Model, theta: SX) -> tuple[SX, SX]:
    """(theta1, theta2): the estimates behind rows dep and rows ind (the same when shared)."""
    p = model.p
    return (theta[:p], theta[p:]) if theta.shape[0] == 2 * p else (theta, theta)


def _le(model: Model, sig: dict, Y: SX, E_adapt: SX, extra_damping: SX | None):
    """LE laws (3.6)-(3.8) and (3.9)-(3.11) from a regressor Y (n, p): (g, torque(theta)).
    Split: tau1 = Y1 theta1, tau2 = Y2 theta2, g = [Y1^T E s; Y2^T s]. Shared: Y theta and
    g = Y1^T E s + Y2^T s = Y^T X s. tau2 also gets -K_v s - K_p q2~ (and the damping)."""
    part, s = model.part, sig["s"]
    Y1, Y2 = Y[part.dep, :], Y[part.ind, :]
    g1, g2 = Y1.T @ (E_adapt @ s), Y2.T @ s
    split = model.spec["controller.estimates"] == "split"

    def torque(theta):
        th1, th2 = _halves(model, theta)
        bottom = (Y2 @ th2 - _diag(model, "gains.K_v") @ s
                  - _diag(model, "gains.K_p") @ sig["q2t"])
        if extra_damping is not None:
            bottom = bottom - extra_damping
        return _assemble(model, sig, Y1 @ th1, bottom, sig["E"])
    return (ca.vertcat(g1, g2) if split else g1 + g2), torque


def _ne(model: Model, q: SX, dq: SX, sig: dict):
    """NE law (C1)-(C3): (g, torque(theta)). tau_r by the recursion at the estimates, per-link
    adaptation vectors W_j^T v~_j (the rate 1/sigma_j is the update's). Split: rows dep of tau_r
    from theta1 with e = (E s in rows dep), rows ind from theta2 with e = (s in rows ind);
    shared: e = X s. One forward pass serves both halves, the torque and the adaptation."""
    rob, part, m = model.robot, model.part, model.m
    s = sig["s"]
    links = ne.forward(rob, q, dq, sig["dqr"], sig["ddqr"], model.spec["gains.mu"],
                       sig["X"] @ s)
    if model.spec["controller.estimates"] == "split":
        e1 = constraint.scatter_rows(part, sig["E"] @ s, SX.zeros(m, 1))
        e2 = constraint.scatter_rows(part, SX.zeros(model.r, 1), s)
        g = ca.vertcat(ne.adaptation(links, e1), ne.adaptation(links, e2))
    else:
        g = ne.adaptation(links, sig["X"] @ s)

    def torque(theta):
        th1, th2 = _halves(model, theta)
        top = dynamics.joint_torques(links, th1)[part.dep]
        bottom = dynamics.joint_torques(links, th2)[part.ind]
        # (C3): tau = tau_r + [kappa; -E^T kappa]; the PD terms of (3.7) are not in the NE law
        return _assemble(model, sig, top, bottom, sig["E"])
    return g, torque


def adaptation_data(model: Model) -> dict:
    """The numbers of the update for the estimate vector as the controller holds it (P,):
    mode, rate (P,), and for physical mode metric (10 x 10), floor and logdet0, one a link
    of each half."""
    spec, urdf = model.spec, model.robot.theta_vector()
    halves = model.n_estimates // model.p
    out = {"mode": spec["controller.adaptation"],
           "rate": np.tile(estimates.rates(spec, model.p), halves)}
    if out["mode"] == "physical":
        out["floor"] = np.tile(estimates.floors(spec, urdf), halves)
        out["metric"] = np.concatenate([estimates.metrics(spec, urdf)] * halves)
        out["logdet0"] = np.tile(estimates.logdets(spec, urdf), halves)
    return out


def table_regressor(model: Model) -> ca.Function:
    """(q_d, dq_d, ddq_d) -> (Yd = Y(q_d, dq_d, dq_d, ddq_d) (n, p), Ed = E(q_d) (r, m)): one row
    of the le-desired table."""
    n, m = model.n, model.m
    qd, dqd, ddqd = (SX.sym(k, n) for k in ("q_d", "dq_d", "ddq_d"))
    Y = dynamics.regressor(model.robot, qd, dqd, dqd, ddqd)
    cq = constraint.constraint_quantities(model.robot, model.surfaces, model.part, qd,
                                          SX.zeros(m))
    return ca.Function("table_row", [qd, dqd, ddqd], [Y, cq["E"]],
                       ["q_d", "dq_d", "ddq_d"], ["Yd", "Ed"])


def step_function(model: Model, name: str,
                  explicit: bool = False) -> tuple[ca.Function, ca.Sparsity | None]:
    """The one step Function of the spec's scheme; see the module docstring for its I/O.
    explicit: tau_k with theta_k, the explicit Euler rule this project used before (for the
    stability analysis of docs/paper-claims.md only; never generated)."""
    spec, rob, part = model.spec, model.robot, model.part
    n, r, m, p, P = model.n, model.r, model.m, model.p, model.n_estimates
    scheme = spec["controller.scheme"]
    dt = 1.0 / spec["controller.rate"]
    q, dq, f = SX.sym("q", n), SX.sym("dq", n), SX.sym("f", r)
    ref, theta, z = SX.sym("ref", 3 * m + r), SX.sym("theta", P), SX.sym("z", r)
    sig = _signals(model, q, dq, f, ref, z)
    ins, names = [q, dq, f, ref, theta, z], ["q", "dq", "f", "ref", "theta", "z"]
    table_sp = None
    if scheme == "le-online":
        Y = dynamics.regressor(rob, q, dq, sig["dqr"], sig["ddqr"])
        g, torque = _le(model, sig, Y, sig["E"], None)
    elif scheme == "le-desired":
        # sparse storage keeps only Y's structural nonzeros; dense and float32 keep all n p
        table_sp = (table_regressor(model).sparsity_out(0) if spec["table.storage"] == "sparse"
                    else ca.Sparsity.dense(n, p))
        Yd, Ed = SX.sym("Yd", table_sp), SX.sym("Ed", r, m)
        ins, names = ins + [Yd, Ed], names + ["Yd", "Ed"]
        damping = spec["gains.sigma"] * ca.sumsqr(sig["q2t"]) * sig["s"]
        g, torque = _le(model, sig, ca.densify(Yd), Ed, damping)
    else:
        g, torque = _ne(model, q, dq, sig)
    outs_extra, names_extra = [], []
    if spec["gains.gamma_f"] > 0:
        comp = SX.sym("comp", composite.state_size(r, p))
        ins, names = ins + [comp], names + ["comp"]
        Y_P, Y_R = composite.energy_regressors(rob, part.dep, q, dq)
        W1, eps, filters = composite.step(comp, Y_P, Y_R, sig["lam"], theta[:p], spec["gains.a_f"],
                                          dt, r, p)
        g = ca.vertcat(g[:p] + spec["gains.gamma_f"] * (W1.T @ eps), g[p:])
    data = adaptation_data(model)
    env = limits.limits(spec, rob, r, P // p)
    theta_next, shortened, refused = adaptation.update(
        theta, g, data["rate"], dt, data["mode"], env.theta_step, data.get("metric"),
        data.get("floor"), data.get("logdet0"))
    # the envelope: torque saturated at limits.effort (what the HAL applies, so the composite
    # filters pair it with the next force), the force integral clamped (anti-windup)
    effort = ca.DM(env.effort)
    tau_raw = torque(theta if explicit else theta_next)
    tau = ca.fmin(ca.fmax(tau_raw, -effort), effort)
    z_raw = z + dt * sig["dz"]
    z_max = ca.DM(env.z_max)
    z_next = ca.fmin(ca.fmax(z_raw, -z_max), z_max)
    diag = ca.vertcat(ca.sum1(ca.fabs(tau_raw) > effort), shortened, refused,
                      ca.sum1(ca.fabs(z_raw) > z_max))
    if spec["gains.gamma_f"] > 0:
        outs_extra, names_extra = [composite.pack(tau[part.dep], filters)], ["comp_next"]
    outs = ca.cse([tau, theta_next, sig["phi"], sig["sv"], z_next, diag] + outs_extra)
    fn = ca.Function(name, ins, outs, names,
                     ["tau", "theta_next", "phi", "phi1_sv", "z_next", "diag"] + names_extra)
    return fn, table_sp


def role_functions(model: Model, prefix: str) -> dict:
    """The model functions exported by role: regressor, constraint, E, ne_torque, omega."""
    rob, n, m, r = model.robot, model.n, model.m, model.r
    q, dq, dqr, ddqr = (SX.sym(k, n) for k in ("q", "dq", "dqr", "ddqr"))
    theta = SX.sym("theta", model.p)
    q2, q1g = SX.sym("q2", m), SX.sym("q1_guess", r)
    cq = constraint.constraint_quantities(rob, model.surfaces, model.part, q, SX.zeros(m))
    mu = model.spec["gains.mu"]
    iters = model.spec["controller.newton_iterations"]
    return {
        "regressor": ca.Function(f"{prefix}regressor", [q, dq, dqr, ddqr],
                                 [dynamics.regressor(rob, q, dq, dqr, ddqr)],
                                 ["q", "dq", "dqr", "ddqr"], ["Y"]),
        "constraint": ca.Function(f"{prefix}constraint", [q], [cq["phi"]], ["q"], ["phi"]),
        "E": ca.Function(f"{prefix}E", [q], [cq["E"]], ["q"], ["E"]),
        "ne_torque": ca.Function(f"{prefix}ne_torque", [q, dq, dqr, ddqr, theta],
                                 [ne.ne_torque(rob, q, dq, dqr, ddqr, theta, mu)],
                                 ["q", "dq", "dqr", "ddqr", "theta"], ["tau_r"]),
        "omega": ca.Function(f"{prefix}omega", [q2, q1g],
                             [constraint.omega_newton(rob, model.surfaces, model.part, q2, q1g,
                                                      iters)],
                             ["q2", "q1_guess"], ["q1"]),
    }


def build_law(model: Model) -> Law:
    """All Functions of the spec's controller, named `NAME_<role>` (the step: `NAME_law`, since
    `NAME_step` is the template's checked entry point)."""
    prefix = model.spec.name + "_"
    fns = role_functions(model, prefix)
    step, table_sp = step_function(model, prefix + "law")
    fns = {"step": step, **fns}
    return Law(model=model, functions=fns, table_sparsity=table_sp)
