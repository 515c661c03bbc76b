"""The control step of each scheme (THEORY 4-7, 10) as two CasADi Functions with the parameter
update between them, plus the model functions the generated C exports by role. The Python
reference controllers (harness/oracle/controllers.py) compute the same discrete rule from
Pinocchio, never from these graphs.

The step runs, in the C wrapper (templates/controller.c.j2):
1. `NAME_law` (`Step.main`): inputs q (n), dq (n), f (r, measured normal force, N),
   ref = [q2d; dq2d; ddq2d; f_d] (3m + r), theta-hat (P = 2p split, p shared), z (r, the
   integral of lambda - lambda_d), for le-desired Ed (r, m) of the table row, and with
   gains.gamma_f > 0 the composite state comp (codegen.composite). Outputs: g (P, the
   adaptation vector), mid (what the torque needs besides the estimates: each link's W, its
   transform, the terms of tau that do not depend on theta), phi(q) (r), sigma_min(Phi1) (1),
   z_next (r, before the wrapper's clamp)[, comp_next (its tau1 entries are the wrapper's to
   fill)][, e (n): le-desired's table products g += Yd^T e];
2. le-desired only: g += Yd^T e over the table row, in C (templates/update.c.j2);
3. theta_next = update(theta, g), in C (codegen.adaptation: gradient or physical);
4. `NAME_law_tau` (`Step.torque`): tau (n) from theta_next and mid (le-desired: from the table
   product tau_y = Yd theta_next, row by row with the estimate half of that row, and mid).
The C wrapper checks phi and sigma_min, then that the outputs are finite; it clamps z_next at
limits.integral_max, saturates tau at limits.effort and commits the state. Splitting the step
there lets the update branch (the physical projection and certificate act on a few steps only)
and lets the table products run over the table row in place.

The laws are evaluated without forming a regressor (THEORY 3, 7): the NE law and le-online
both run one forward pass, form every link's W_j (dynamics.link_regressor) once, and get
Y theta from the inward pass over W_j theta_j and Y^T e from W_j^T (J_j e) (ne.adaptation);
le-online is that with mu = 0 plus the PD terms. The regressor Y itself is still exported by
role (`regressor`) for verify.

Signals (THEORY 4): q2~ = q2 - q2d, dq2r = dq2d - k_r q2~, ddq2r = ddq2d - k_r (dq2 - dq2d),
s = dq2 - dq2r; (C1) dqr = X dq2r, ddqr = X ddq2r + dX dq2r; lambda = Phi1^T f,
kappa = K_f (lambda - lambda_d) - lambda + K_fi z (K_fi = 0: the paper's (3.7)).

Discrete rule (THEORY 10): the adaptation vector g_k (omega s, plus gamma_f W1^T eps) depends on
the measured state only; theta_{k+1} = update(theta_k, g_k) (codegen.adaptation: gradient or
physical), and tau_k is built with theta_{k+1} ("update, then use"); z_{k+1} = z_k + dt
(lambda_k - lambda_d,k) and tau_k uses z_k. dt = 1 / controller.rate.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from . import adaptation, composite, constraint, dynamics, estimates, limits, ne
from .memo import Kept
from .model import Model, flops

SX = ca.SX
REF_PARTS = ("q2d", "dq2d", "ddq2d", "f_d")     # the layout of `ref`, m, m, m, r numbers


@dataclass
class Law:
    """The Functions of one controller. `functions` maps role -> Function; every Function's name
    is its C symbol (prefixed with the spec name). `table_sparsity` is the sparsity of the
    le-desired row Yd (None for the other schemes); `stages` what the C between the step's
    stages needs (Step)."""
    model: Model
    functions: dict
    table_sparsity: ca.Sparsity | None = None
    stages: "Step | None" = None

    @property
    def step_functions(self) -> list:
        """The CasADi stages of the step (NAME_law, NAME_law_tau)."""
        return [self.functions["step"], self.functions["step_tau"]]


def _diag(model: Model, key: str) -> ca.DM:
    return ca.diag(ca.DM(model.gain(key)))


def _dPhi_v(q: SX, cq: dict, v: SX) -> SX:
    """(dPhi/dt) v along cq's dq, v held fixed: cq's dPhi times v (the geometric and frame
    forms), or the directional derivative of Phi v (the derivatives of phi)."""
    if "dPhi" in cq:
        return cq["dPhi"] @ v
    vs = SX.sym("v", q.shape[0])
    return ca.substitute(ca.jtimes(cq["Phi"] @ vs, q, cq["dq"]), vs, v)


# the forms of phi, Phi and dPhi/dt (in the order that breaks a tie), as `ahc model` names them
CONSTRAINT_FORMS = {"derivatives": "derivatives of phi", "geometric": "geometric Jacobian",
                    "frames": "joint frames"}


def constraint_costs(model: Model) -> dict:
    """Operations of phi, Phi and dPhi/dt v in each form the step can take them in: from the
    derivatives of phi through the chain, from the geometric Jacobian (constraint.geometric_rates)
    and from the joint frames (constraint.frame_rates). `ahc model` prints them."""
    n, m = model.n, model.m
    q, dq2, v = SX.sym("q", n), SX.sym("dq2", m), SX.sym("v", n)
    cost = {}
    for form in CONSTRAINT_FORMS:
        cq = constraint.constraint_quantities(model.robot, model.surfaces, model.part, q, dq2,
                                              form)
        cost[form] = flops(ca.Function("c", [q, dq2, v], [ca.cse(ca.vertcat(
            cq["phi"], ca.vec(cq["Phi"]), _dPhi_v(q, cq, v)))]))
    return cost


def constraint_form(model: Model, costs: dict | None = None) -> str:
    """The form of phi, Phi and dPhi/dt the step takes: the one with the fewest operations
    (`constraint_costs`, or `costs` when the caller has them; the first of equals). The joint
    frames win on the examples' arms (panda-plane: derivatives 249, geometric 324, frames 199;
    panda-sphere 950, 629, 364), the geometric Jacobian on planar chains, whose frames compose
    into plane rotations (planar3-line 132, 55, 81; tests/test_constraint.py checks these
    choices)."""
    costs = constraint_costs(model) if costs is None else costs
    return min(costs, key=costs.get)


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
    form = constraint_form(model)
    cq = constraint.constraint_quantities(model.robot, model.surfaces, part, q, dq2, form)
    E = cq["E"]
    dqr = cq["X"] @ dq2r
    # F dq2r = -Phi1^{-1} (dPhi/dt) X dq2r: one directional derivative of Phi v (v = dqr held
    # fixed), not the m of E that F itself would take
    dPhi_v = _dPhi_v(q, cq, dqr)
    ddqr = cq["X"] @ ddq2r + constraint.scatter_rows(part, -cq["Phi1_inv"] @ dPhi_v,
                                                     SX.zeros(m, 1))
    lam, lam_d = cq["Phi1"].T @ f, cq["Phi1"].T @ f_d
    # (3.7), plus the integral term K_fi z (0 by default: the paper's kappa)
    kappa = _diag(model, "gains.K_f") @ (lam - lam_d) - lam + _diag(model, "gains.K_fi") @ z
    return {"q2t": q2t, "s": s, "dqr": dqr, "ddqr": ddqr, "kappa": kappa, "E": E, "X": cq["X"],
            "phi": cq["phi"], "sv": constraint.phi1_min_sv(cq["Phi1"]), "dz": lam - lam_d,
            "lam": lam}


def _halves(model: Model, theta: SX) -> tuple[SX, SX]:
    """(theta1, theta2): the estimates behind rows dep and rows ind (the same when shared)."""
    p = model.p
    return (theta[:p], theta[p:]) if theta.shape[0] == 2 * p else (theta, theta)


def _rest(model: Model, sig: dict, pd: bool, damping: SX | None = None) -> SX:
    """(n,) the part of tau that does not depend on the estimates: [kappa; -E^T kappa] in URDF
    order (C3), (3.7), and on rows ind the PD terms -K_v s - K_p q2~ of the LE laws (pd) and
    le-desired's -sigma |q2~|^2 s (damping)."""
    kappa, s = sig["kappa"], sig["s"]
    bottom = -sig["E"].T @ kappa
    if pd:
        bottom = bottom - _diag(model, "gains.K_v") @ s - _diag(model, "gains.K_p") @ sig["q2t"]
    if damping is not None:
        bottom = bottom - damping
    return constraint.scatter_rows(model.part, kappa, bottom)


def _adapt_vectors(model: Model, sig: dict, E_adapt: SX) -> tuple[SX, SX]:
    """(e1, e2), each (n,): split, g = [Y^T e1; Y^T e2] with e1 = E s on rows dep (Y1^T E s)
    and e2 = s on rows ind (Y2^T s); shared, g = Y^T (e1 + e2) = Y^T X s."""
    part, m, r = model.part, model.m, model.r
    e1 = constraint.scatter_rows(part, E_adapt @ sig["s"], SX.zeros(m, 1))
    e2 = constraint.scatter_rows(part, SX.zeros(r, 1), sig["s"])
    return e1, e2


@dataclass
class _Recursion:
    """The torque side of the NE and le-online laws, before the estimates are known: the
    forward pass's links and W_j, the terms of tau without theta, and (split) the regressor
    rows Y1 of the dependent joints (ne.joint_rows)."""
    links: list
    Ws: list
    rest: SX
    Y1: SX | None = None


def _recursive(model: Model, q: SX, dq: SX, sig: dict, mu, pd: bool) -> tuple[SX, _Recursion]:
    """NE law (C1)-(C3) (mu = gains.mu, pd False) or le-online (3.6)-(3.8) without forming Y
    (mu = 0, pd True): (g, torque parts). One forward pass at ddqr - mu X s and the links'
    W_j serve both estimate halves, the torque and the adaptation: split, g = [Y1^T E s;
    W^T w(e2)] with the dependent joints' regressor rows Y1 (which also give tau1 = Y1 theta1)
    and w(e)_j = J_j e; shared, g = W^T w(X s)."""
    links = ne.forward(model.robot, q, dq, sig["dqr"], sig["ddqr"], mu, sig["X"] @ sig["s"])
    Ws = dynamics.link_regressors(links)
    e1, e2 = _adapt_vectors(model, sig, sig["E"])
    if model.spec["controller.estimates"] == "split":
        Y1 = ne.joint_rows(links, model.part.dep, Ws)
        g = ca.vertcat(Y1.T @ (sig["E"] @ sig["s"]), ne.adaptation(links, e2, Ws))
        return g, _Recursion(links, Ws, _rest(model, sig, pd), Y1)
    g = ne.adaptation(links, e1 + e2, Ws)
    return g, _Recursion(links, Ws, _rest(model, sig, pd))


def _cut(exprs: list[SX]) -> tuple[list[SX], list[SX], list[SX]]:
    """Each expression rebuilt on fresh symbols for its non-constant nonzeros (one symbol a
    distinct node; a negated node reuses the symbol of its operand): (the rebuilt expressions,
    the symbols, their values). The values leave the first stage in `mid`; the second stage is
    built on the symbols."""
    syms, vals, seen, out = [], [], {}, []
    for ex in exprs:
        nz = []
        for k in range(ex.nnz()):
            e = ex.nz[k]
            if e.is_constant():
                nz.append(e)
                continue
            neg = e.is_op(ca.OP_NEG)
            base = e.dep(0) if neg else e
            key = base.element_hash()
            if key not in seen:
                seen[key] = SX.sym(f"mid_{len(syms)}")
                syms.append(seen[key])
                vals.append(base)
            nz.append(-seen[key] if neg else seen[key])
        out.append(SX(ex.sparsity(), ca.vertcat(*nz)) if nz else SX(ex.sparsity()))
    return out, syms, vals


def _used(expr: SX, syms: list[SX], vals: list[SX]) -> tuple[SX, SX]:
    """(symbols, values) stacked, only those `expr` depends on, in their order."""
    used = {s.element_hash() for s in ca.symvar(expr)}
    keep = [k for k, s in enumerate(syms) if s.element_hash() in used]
    return (ca.vertcat(*[syms[k] for k in keep]) if keep else SX(0, 1),
            ca.vertcat(*[vals[k] for k in keep]) if keep else SX(0, 1))


def _recursive_torque(model: Model, rec: _Recursion, theta: SX) -> tuple[SX, SX, SX]:
    """(tau, mid symbols, mid values): tau (n) from estimates theta (a symbol) on the cut torque
    parts: split, Y1 theta1 for rows dep and the inward pass over W_j theta2_j for rows ind;
    shared, one inward pass; plus the rest."""
    links, Ws, rest = rec.links, rec.Ws, rec.rest
    n = len(links)
    Y1 = rec.Y1 if rec.Y1 is not None else SX(0, 0)
    cut, syms, vals = _cut(list(Ws) + [lk.R for lk in links] + [lk.p for lk in links]
                           + [rest, Y1])
    Wc, Rc, pc, restc, Y1c = cut[:n], cut[n:2 * n], cut[2 * n:3 * n], cut[3 * n], cut[3 * n + 1]
    lc = [replace(lk, R=R, p=p) for lk, R, p in zip(links, Rc, pc)]
    th1, th2 = _halves(model, theta)
    part = model.part
    if rec.Y1 is not None:
        top, bottom = Y1c @ th1, dynamics.joint_torques(lc, th2, Wc)[part.ind]
    else:
        both = dynamics.joint_torques(lc, th1, Wc)
        top, bottom = both[part.dep], both[part.ind]
    tau = constraint.scatter_rows(part, top, bottom) + restc
    msym, mval = _used(tau, syms, vals)
    return tau, msym, mval


def adaptation_data(model: Model) -> dict:
    """The numbers of the update for the estimate vector as the controller holds it (P,):
    mode, rate (P,), step_bound (the envelope's limits.theta_step, one a link of each half),
    and for physical mode metric (10 x 10), floor and logdet0, one a link of each half."""
    spec, urdf = model.spec, model.robot.theta_vector()
    halves = model.n_estimates // model.p
    out = {"mode": spec["controller.adaptation"],
           "rate": np.tile(estimates.rates(spec, model.p), halves),
           "step_bound": limits.limits(spec, model.robot, model.r, halves).theta_step}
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


@dataclass
class Step:
    """The step's stages (module docstring): `main` (NAME_law), `torque` (NAME_law_tau), and
    what the C between them needs: the links (blocks of 10 of the P estimates) whose g is not
    structurally zero (the others keep theta: their update is the identity), the le-desired
    table's sparsity (n, p) and which estimate half each row of tau uses (0: theta1, 1: theta2;
    shared: 0)."""
    main: ca.Function
    torque: ca.Function
    updated: list
    table_sparsity: ca.Sparsity | None = None
    row_half: list | None = None


def update_tables(law: Law) -> dict:
    """The constants of the C parameter update of a law (codegen.adaptation.tables)."""
    mdl = law.model
    return adaptation.tables(adaptation_data(mdl), law.stages.updated,
                             1.0 / mdl.spec["controller.rate"])


def step_flops(law: Law, table_entries: int = 0) -> dict:
    """Floating-point operations of one step by part: the CasADi stages, the table products
    (le-desired: a multiply and an add per stored Yd entry, for g and for tau) and the C update
    on its common path (codegen.adaptation.flops)."""
    out = {"casadi": sum(flops(f) for f in law.step_functions),
           "table_products": 4 * table_entries,
           "update": adaptation.flops(update_tables(law))}
    out["total"] = sum(out.values())
    return out


def _nonzero_links(g: SX) -> list:
    """Blocks of 10 of g with an entry that is not a structural zero."""
    return [j for j in range(g.shape[0] // 10)
            if any(not g[10 * j + k].is_zero() for k in range(10))]


_UNARY = {ca.OP_NEG, ca.OP_SQ, ca.OP_TWICE, ca.OP_SQRT, ca.OP_SIN, ca.OP_COS, ca.OP_TAN,
          ca.OP_ASIN, ca.OP_ACOS, ca.OP_ATAN, ca.OP_EXP, ca.OP_LOG, ca.OP_FABS, ca.OP_SIGN,
          ca.OP_NOT, ca.OP_INV, ca.OP_FLOOR, ca.OP_CEIL}


def trig_as_input(fn: ca.Function, q_input: int = 0) -> ca.Function:
    """`fn` with every sin(q_i) and cos(q_i) of its input `q_input` read from one more input,
    sc = [sin q; cos q] (2n, appended last): the C wrapper computes them for all joints at once
    (templates/trig.c.j2) instead of a libm call each. The instructions are replayed as they
    are (CasADi's AD made the cosines of the Jacobians the same nodes), so the Function
    computes the same, less its trigonometric calls."""
    n = fn.sparsity_in(q_input).nnz()
    ins = [SX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    sc = SX.sym("sc", 2 * n)
    outs = [SX(fn.sparsity_out(i)) for i in range(fn.n_out())]
    out_nz = [[SX(0)] * fn.sparsity_out(i).nnz() for i in range(fn.n_out())]
    w, joint = {}, {}                   # work slot -> value, and -> i where it holds q_i
    for k in range(fn.n_instructions()):
        op, o, a = fn.instruction_id(k), fn.instruction_output(k), fn.instruction_input(k)
        if op == ca.OP_OUTPUT:
            out_nz[o[0]][o[1]] = w[a[0]]
            continue
        if op == ca.OP_CONST:
            val = SX(fn.instruction_constant(k))
        elif op == ca.OP_INPUT:
            val = ins[a[0]].nz[a[1]]
        elif op in (ca.OP_SIN, ca.OP_COS) and a[0] in joint:
            val = sc[joint[a[0]] + (0 if op == ca.OP_SIN else n)]
        elif op in _UNARY:
            val = SX.unary(op, w[a[0]])
        else:
            val = SX.binary(op, w[a[0]], w[a[1]])
        w[o[0]] = val
        joint.pop(o[0], None)
        if op == ca.OP_INPUT and a[0] == q_input:
            joint[o[0]] = a[1]
    for i, nz in enumerate(out_nz):
        outs[i] = SX(fn.sparsity_out(i), ca.vertcat(*nz)) if nz else outs[i]
    return ca.Function(fn.name(), ins + [sc], outs, fn.name_in() + ["sc"], fn.name_out())


def step_function(model: Model, name: str) -> Step:
    """The stages of the spec's scheme; see the module docstring for their I/O."""
    spec, rob, part = model.spec, model.robot, model.part
    n, r, m, p, P = model.n, model.r, model.m, model.p, model.n_estimates
    scheme = spec["controller.scheme"]
    split = spec["controller.estimates"] == "split"
    dt = 1.0 / spec["controller.rate"]
    q, dq, f = SX.sym("q", n), SX.sym("dq", n), SX.sym("f", r)
    ref, theta, z = SX.sym("ref", 3 * m + r), SX.sym("theta", P), SX.sym("z", r)
    sig = _signals(model, q, dq, f, ref, z)
    ins, names = [q, dq, f, ref, theta, z], ["q", "dq", "f", "ref", "theta", "z"]
    outs_extra, names_extra = [], []
    table_sp = row_half = None
    if scheme == "le-desired":
        Yd_pattern = table_regressor(model).sparsity_out(0)
        table_sp = Yd_pattern if spec["table.storage"] == "sparse" else ca.Sparsity.dense(n, p)
        Ed = SX.sym("Ed", r, m)
        ins, names = ins + [Ed], names + ["Ed"]
        damping = spec["gains.sigma"] * ca.sumsqr(sig["q2t"]) * sig["s"]
        e1, e2 = _adapt_vectors(model, sig, Ed)
        e = e1 + e2                                   # rows dep: Ed s, rows ind: s
        rest = _rest(model, sig, True, damping)
        g = SX.zeros(P, 1)
        row_half = [0 if (i in part.dep or not split) else 1 for i in range(n)]
        # the links the table products reach: Yd's pattern on the rows of each half
        pat = np.array(ca.DM(Yd_pattern, 1)) != 0
        halves = [pat[part.dep].any(axis=0), pat[part.ind].any(axis=0)] if split else \
            [pat.any(axis=0)]
        reach = sorted({int(h * (p // 10) + c // 10) for h, hv in enumerate(halves)
                        for c in np.flatnonzero(hv)})
    else:
        mu = spec["gains.mu"] if scheme == "ne" else 0.0
        g, rec = _recursive(model, q, dq, sig, mu, pd=scheme == "le-online")
        reach = []
    if spec["gains.gamma_f"] > 0:
        comp = SX.sym("comp", composite.state_size(rob, part.dep))
        ins, names = ins + [comp], names + ["comp"]
        Y_P, Y_R = composite.energy_regressors(rob, part.dep, q, dq)
        W1, eps, filters = composite.step(comp, Y_P, Y_R, sig["lam"], theta[:p],
                                          spec["gains.a_f"], dt, r)
        g = ca.vertcat(g[:p] + W1.T @ (spec["gains.gamma_f"] * eps), g[p:])
        # tau1 of this sample: the wrapper writes it into comp_next[1 .. r] after the torque
        outs_extra, names_extra = [composite.pack(SX.zeros(r), filters)], ["comp_next"]
    updated = sorted(set(_nonzero_links(g)) | set(reach))
    if scheme == "le-desired":
        tau_y = SX.sym("tau_y", n)
        cut, syms, vals = _cut([rest])
        tau = tau_y + cut[0]
        msym, mval = _used(tau, syms, vals)
        tau_in, tau_name = tau_y, "tau_y"
        outs_extra, names_extra = outs_extra + [e], names_extra + ["e"]
    else:
        theta_next = SX.sym("theta_next", P)
        tau, msym, mval = _recursive_torque(model, rec, theta_next)
        tau_in, tau_name = theta_next, "theta_next"
    # the force integral; its clamp at limits.integral_max (anti-windup) and the torque's
    # saturation at limits.effort are the C wrapper's, after its finite checks (an fmin/fmax
    # here would turn a NaN into a finite bound)
    z_next = z + dt * sig["dz"]
    # dense outputs: the C reads them as full arrays (a structural zero would not be written)
    outs = ca.cse([ca.densify(x) for x in [g, mval, sig["phi"], sig["sv"], z_next] + outs_extra])
    main = trig_as_input(ca.Function(name, ins, outs, names,
                                     ["g", "mid", "phi", "phi1_sv", "z_next"] + names_extra))
    torque = ca.Function(name + "_tau", [tau_in, msym], [ca.cse(ca.densify(tau))],
                         [tau_name, "mid"], ["tau"])
    return Step(main, torque, updated, table_sp, row_half)


def law_stages(model: Model) -> Step:
    """step_function(model, NAME_law), built once for a spec and robot: the C's stages and
    codegen.stability's composed step are the same graphs (half a second for Panda)."""
    return _STAGES.get((model.spec.digest, model.spec.name, model.robot.digest()),
                       lambda: step_function(model, model.spec.name + "_law"))


_STAGES = Kept(4)


def composed_step(model: Model, explicit: bool = False) -> tuple[ca.Function, ca.Sparsity | None]:
    """The step as one Function, for codegen.stability's linearisation: the two stages, the
    le-desired table products and the wrapper's tau1 into the composite state, as the C runs
    them, with the update as its Jacobian in the interior of the physical set
    (adaptation.gain: there the projection, the step bound and the certificate do not act).
    Inputs q, dq, f, ref, theta, z[, Yd, Ed][, comp]; outputs tau, theta_next, phi, phi1_sv,
    z_next[, comp_next]; and the table's sparsity (le-desired). explicit: tau_k from theta_k,
    the explicit Euler rule this project used before (docs/paper-claims.md only; never
    generated)."""
    st = law_stages(model)
    p, dt = model.p, 1.0 / model.spec["controller.rate"]
    main = st.main
    ins = [SX.sym(main.name_in(i), main.sparsity_in(i)) for i in range(main.n_in() - 1)]
    q, theta = ins[0], ins[4]
    out = dict(zip(main.name_out(), main(*ins, ca.vertcat(ca.sin(q), ca.cos(q)))))
    g, names = out["g"], main.name_in()[:-1]
    if st.table_sparsity is not None:
        Yd = SX.sym("Yd", st.table_sparsity)
        ins.insert(6, Yd)
        names.insert(6, "Yd")
        Ydd = ca.densify(Yd)
        for i, h in enumerate(st.row_half):
            g[h * p:(h + 1) * p] += Ydd[i, :].T * out["e"][i]
    theta_next = theta - ca.DM(adaptation.gain(adaptation_data(model), dt)) @ g
    used = theta if explicit else theta_next
    tau_in = used if st.table_sparsity is None else ca.vertcat(
        *[Ydd[i, :] @ used[h * p:(h + 1) * p] for i, h in enumerate(st.row_half)])
    env = limits.limits(model.spec, model.robot, model.r, theta.shape[0] // p)
    effort, z_max = ca.DM(env.effort), ca.DM(env.z_max)
    tau = ca.fmin(ca.fmax(st.torque(tau_in, out["mid"]), -effort), effort)
    z_next = ca.fmin(ca.fmax(out["z_next"], -z_max), z_max)
    res = [tau, theta_next, out["phi"], out["phi1_sv"], z_next]
    if "comp_next" in out:
        r = model.r
        c = out["comp_next"]
        res.append(ca.vertcat(c[0], tau[model.part.dep], c[1 + r:]))
    return ca.Function("composed_step", ins, res, names,
                       ["tau", "theta_next", "phi", "phi1_sv", "z_next"]
                       + (["comp_next"] if "comp_next" in out else [])), st.table_sparsity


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
    """All Functions of the spec's controller, named `NAME_<role>` (the step's stages:
    `NAME_law` and `NAME_law_tau`, since `NAME_step` is the template's checked entry point)."""
    prefix = model.spec.name + "_"
    st = law_stages(model)
    fns = {"step": st.main, "step_tau": st.torque, **role_functions(model, prefix)}
    return Law(model=model, functions=fns, table_sparsity=st.table_sparsity, stages=st)
