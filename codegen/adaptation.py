"""The discrete parameter update of the laws (THEORY 10): `gradient` (the paper's law) or
`physical` (the paper's law with a gain that respects the geometry of rigid bodies, kept
inside the set of physical bodies). The generated step runs it in C between its two CasADi
stages (templates/update.c.j2, over the constant tables of `tables`): the projection and the
certificate are branches there, so a step pays for them only where they act, and the update
is a loop over the links instead of straight-line code per link.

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
   a step. It is not 0: inside the layer's start (det J' down 10^3-fold, its smallest
   eigenvalue down to 1e-7 or less) one step of the frozen gain can cross it, and the link
   waits (`ahc simulate panda-plane --sensor sampled --duration 3` prints refused=1165 of
   42,000 link updates). Tried outside the product, a step halved until accepted and a layer
   10-fold tighter changed the position RMS by under 3 %. On other arms far more links wait
   (ur10: four links at 85-95 % of the steps, log det J' only 2.5-5 below theta0's: the frozen
   gain's step crosses the edge 10^3-fold). Taking the fraction of the refused step that keeps
   J' >= J'(theta_k) / 2 instead (a = 1 / (2 |M|_F), M = J'^{-1/2} J(y) J'^{-1/2}; also a
   stateful halving, an always-on scale and a tangent projection) lets them learn, with mixed
   results at 10 s (ur3's mispredicted force 2.1 -> 0.29 N, ur10's 0.62 -> 0.78 N, position
   RMS 7-19 % worse), and makes the estimates' sequence chaotic: two runs 1e-14 apart part to
   2e-4 (ur10) to 3e-3 (Panda) within 1 s, because the whole step scales with the distance to
   the edge in one direction. Refused links are fixed points, so C and reference closed loops
   stay together (verify, the float build against the double one); not adopted.

In both modes a link's step dt y is shortened to the envelope's bound (limits.theta_step x
|theta0_j|, codegen.limits) before the certificate, so that one bad sample cannot move an
estimate far; `shortened` counts those links. The gradient update first tests every y_i against
a cap, bound / sqrt(10) less CAP_MARGIN, in one vectorised pass over the links: within every cap
no step can exceed its bound, and |y|^2 (a serial sum) is needed only when some y_i is not.

Why not the natural adaptation itself (tried first): its gain J (x) J follows the estimate, so
an estimate that grows adapts faster and faster. Matched to the gradient law's rate along the
mass at theta0 it tracked planar3-line to 0.033 rad in continuous time against 0.0007 rad for
the gradient law (it slows the centre-of-mass directions a hundredfold), and diverged sampled.

Cost a link (templates/update.c.j2, `flops`): y = -dt R g (200 operations), |y|^2 against the
bound, and the LDL^T pivots of J'(theta_{k+1}) for the certificate, whose product (det J')
the state keeps for the next step's projection test (det < exp(log det0 - C_IN): no log); only
inside the boundary layer (f > 0) also a log, J'^{-1}, df and, when the rate points outwards,
R df. O(n). A link whose g is structurally zero (theta1 of the links before the dependent
joints: neither omega1 nor W1 reaches them) keeps theta exactly and is not visited.

For the design-time linearisation (codegen.stability), `gain` is the update's Jacobian dt R in
the interior of S, where neither the projection, the bound nor the certificate acts.
Shapes: theta (10 n,) link by link, Pinocchio's order (m, h_x, h_y, h_z, I_xx, I_xy, I_yy, I_xz,
I_yz, I_zz); g like theta.
"""
from __future__ import annotations

import math

import numpy as np

C_IN = 4 * math.log(10.0)    # the projection acts once det J' shrank 10^4-fold from theta0
C_OUT = 4 * math.log(100.0)  # and stops the shrinking at 10^8-fold (geometric mean: 1/100)
CAP_MARGIN = 1e-5             # gradient step_cap under bound / sqrt(10): float's rounding of |y|^2


def tables(data: dict, updated: list, dt: float) -> dict:
    """The constants of the C update (templates/update.c.j2) for the links `updated` (blocks of
    10 of the estimate vector; `data` is laws.adaptation_data, one entry a link of the whole
    vector): mode, links, width = C_OUT - C_IN, step_bound2 (the square of each link's
    limits.theta_step bound), shift (links[0] when the links are consecutive: link k is k +
    shift; else None), and
    - gradient: step_rate (links, 10) = -dt x rate (y = step_rate g); step_cap (links, 10),
      bound / sqrt(10) x (1 - CAP_MARGIN) (module docstring), and cap_margin; runs, the runs of
      consecutive links as (first link, its index in links, length);
    - physical: gain_cols (links, 10, 12) = the columns of dt R_j padded with zeros to 12
      (R_j is symmetric); floor; logdet_in = log det J'(theta0) - C_IN and det_in, its exp
      (one a link)."""
    links = [int(j) for j in updated]
    runs = _runs(links)
    out = {"mode": data["mode"], "links": links, "shift": runs[0][0] if len(runs) == 1 else None,
           "width": C_OUT - C_IN,
           "step_bound2": np.array([data["step_bound"][j] for j in links], float) ** 2}
    if data["mode"] == "gradient":
        out["step_rate"] = np.array([-dt * np.asarray(data["rate"][10 * j:10 * j + 10], float)
                                     for j in links]).reshape(len(links), 10)
        cap = np.sqrt(out["step_bound2"] / 10.0) * (1.0 - CAP_MARGIN)
        out["step_cap"], out["cap_margin"] = np.repeat(cap[:, None], 10, axis=1), CAP_MARGIN
        out["runs"] = runs
    else:
        cols = np.zeros((len(links), 10, 12))
        for k, j in enumerate(links):
            cols[k, :, :10] = dt * np.asarray(data["metric"][j], float).T
        out["gain_cols"] = cols
        out["floor"] = np.array([data["floor"][j] for j in links], float)
        out["logdet_in"] = np.array([data["logdet0"][j] - C_IN for j in links], float)
        out["det_in"] = np.exp(out["logdet_in"])
    return out


def _runs(links: list) -> list:
    """The consecutive runs of `links`: (first link, its index in links, length) each."""
    runs = []
    for k, j in enumerate(links):
        if runs and runs[-1][0] + runs[-1][2] == j:
            runs[-1][2] += 1
        else:
            runs.append([j, k, 1])
    return [tuple(r) for r in runs]


# Floating-point operations of the C update a link, on the path every step takes (outside the
# boundary layer: no projection, the step within its bound), counted from
# templates/update.c.j2: y = -(dt R) g (100 mul, 100 sub), the projection test (1 compare),
# |y|^2 against the bound (10 mul, 10 add, 1 compare), the candidate (10 add), its J' (5
# add/sub, 1 mul, 4 neg) and unrolled LDL^T pivots (3 div, 12 mul, 12 sub, 4 compares), det
# (3 mul).
BOUND_FLOPS = 21
PHYSICAL_FLOPS = 200 + 1 + BOUND_FLOPS + 10 + 10 + 31 + 3
# gradient: y = step_rate g (10 mul) and theta + y (10 add); on the common path each y_i is
# within its cap, an integer test of its bits, and the bound is not evaluated
GRADIENT_FLOPS = 10 + 10


def flops(tab: dict) -> int:
    """Operations of one update on the common path (module docstring)."""
    per = PHYSICAL_FLOPS if tab["mode"] == "physical" else GRADIENT_FLOPS
    return per * len(tab["links"])


def gain(data: dict, dt: float) -> np.ndarray:
    """(P, P) dt R of the whole estimate vector (laws.adaptation_data): theta_{k+1} = theta_k -
    dt R g_k inside S, where the projection, the step bound and the certificate are inactive
    (module docstring): diag(dt rate), or block-diagonal dt R_j (physical)."""
    if data["mode"] == "gradient":
        return np.diag(dt * np.asarray(data["rate"], float))
    P = len(data["rate"])
    out = np.zeros((P, P))
    for j, R in enumerate(data["metric"]):
        out[10 * j:10 * j + 10, 10 * j:10 * j + 10] = dt * np.asarray(R, float)
    return out
