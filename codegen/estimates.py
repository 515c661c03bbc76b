"""The estimates' data from the spec, shared by the generated law (codegen.laws) and the Python
reference (harness.oracle): initial estimates, adaptation rates, the mass floors and the gains
of the physical update. numpy only: no CasADi graph, so the oracle may use it.

- rates (p,): Gamma^{-1} (LE) or 1/sigma_j (NE), one a parameter;
- physical mode (controller.adaptation = "physical", codegen.adaptation):
  - floor_j = controller.mass_floor x m_ref_j, m_ref_j the URDF mass, or 1e-3 x the mean link
    mass for a link the URDF gives none (a flange): the estimate keeps J_j - floor_j e4 e4^T
    positive definite, so the estimated mass stays above floor_j;
  - initial estimates that are not inside that set (a massless link, a URDF point mass with
    no rotational inertia, controller.theta0 = "zero") are moved inside it by adding a small
    body: mass m_ref, gyration radius REG_RADIUS, at the link frame origin, scaled up until the
    margin holds;
  - R_j (10, 10), the gain of link j: the paper's rate where the body is thick, slower along
    the directions in which it is thin (`metrics`; codegen.adaptation says why);
  - logdet_j = log det (J_j - floor_j e4 e4^T) at the initial estimate: the projection keeps
    log det within a band below it.
"""
from __future__ import annotations

import numpy as np

from .errors import SpecError

REG_RADIUS = 0.01       # m, gyration radius of the body added to a non-physical initial estimate
MASSLESS_REF = 1e-3     # reference mass of a massless link, as a fraction of the mean link mass
MARGIN = 1e-6           # smallest eigenvalue of the scaled J' an initial estimate must have
SCALE_RADIUS = 0.1      # m, length that makes J' dimensionless for the margin test
THIN = 0.1               # physical mode: directions 1/THIN times "thinner" than the mass adapt at
                        # half the paper's rate, thinner ones slower still (`metrics`)


def pseudo_inertia(th: np.ndarray) -> np.ndarray:
    """(4, 4) J = [[1/2 tr(I) 1 - I, h], [h^T, m]] of one link's 10 parameters."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = th
    I3 = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    J = np.zeros((4, 4))
    J[:3, :3] = 0.5 * np.trace(I3) * np.eye(3) - I3
    J[:3, 3] = J[3, :3] = hx, hy, hz
    J[3, 3] = m
    return J


def _margin(J: np.ndarray, floor: float) -> float:
    """Smallest eigenvalue of S (J - floor e4 e4^T) S / m, S = diag(1/L, 1/L, 1/L, 1):
    dimensionless, so one MARGIN suits every link size."""
    S = np.diag([1 / SCALE_RADIUS] * 3 + [1.0])
    Jp = J.copy()
    Jp[3, 3] -= floor
    scale = max(abs(J[3, 3]), 1e-300)
    return float(np.linalg.eigvalsh(S @ Jp @ S / scale).min())


def reference_masses(theta_urdf: np.ndarray) -> np.ndarray:
    """(n,) m_ref: the URDF masses, MASSLESS_REF x their mean for a massless link."""
    m = np.asarray(theta_urdf, float).reshape(-1, 10)[:, 0]
    mean = float(np.mean(m[m > 0])) if np.any(m > 0) else 1.0
    return np.where(m > 0, m, MASSLESS_REF * mean)


def floors(spec, theta_urdf: np.ndarray) -> np.ndarray:
    """(n,) the mass floors of the physical update, kg."""
    return spec["controller.mass_floor"] * reference_masses(theta_urdf)


def initial(spec, theta_urdf: np.ndarray) -> np.ndarray:
    """(10 n,) the initial estimate of one estimate vector (theta, theta1 or theta2) from
    controller.theta0: the URDF values, zeros, or a scale of them; in physical mode moved inside
    the physical set where it is not (module docstring)."""
    t0 = spec["controller.theta0"]
    urdf = np.asarray(theta_urdf, float)
    th = {"urdf": 1.0, "zero": 0.0}.get(t0, t0) * urdf
    if spec["controller.adaptation"] != "physical":
        return th
    th = th.reshape(-1, 10).copy()
    m_ref, fl = reference_masses(urdf), floors(spec, urdf)
    body = np.zeros(10)
    for j in range(th.shape[0]):
        body[:] = 0.0
        body[0] = m_ref[j]
        body[[4, 6, 9]] = 2 * m_ref[j] * REG_RADIUS ** 2      # I about the centre: Sigma = m r^2 1
        add = 0.0
        while _margin(pseudo_inertia(th[j] + add * body), fl[j]) < MARGIN:
            add = 1e-3 if add == 0 else 2 * add
            if add > 1e3:
                raise SpecError(f"controller.theta0: the initial estimate of link {j + 1} cannot "
                                f"be made physical; check the URDF inertia of that link")
        th[j] += add * body
    return th.reshape(-1)


def logdets(spec, theta_urdf: np.ndarray) -> np.ndarray:
    """(n,) log det (J_j - floor_j e4 e4^T) at the initial estimate: the reference of the
    physical update's projection (codegen.adaptation)."""
    th0 = initial(spec, theta_urdf).reshape(-1, 10)
    out = []
    for th, fl in zip(th0, floors(spec, theta_urdf)):
        Jp = pseudo_inertia(th)
        Jp[3, 3] -= fl
        out.append(np.linalg.slogdet(Jp)[1])
    return np.array(out)


def rates(spec, p: int) -> np.ndarray:
    """(p,) the adaptation rate of each parameter: 1/Gamma (LE) or 1/sigma_j (NE)."""
    key = "gains.sigma_j" if spec["controller.scheme"] == "ne" else "gains.Gamma"
    return 1.0 / spec.vector(key, p, repeat=10)


def logdet_hessian(J: np.ndarray) -> np.ndarray:
    """(10, 10) H_ab = tr(J^{-1} J(e_a) J^{-1} J(e_b)): the Hessian of -log det J(theta), the
    metric in which a parameter change dtheta is the relative change of the body it makes."""
    D = np.linalg.inv(J)
    B = [D @ pseudo_inertia(e) for e in np.eye(10)]
    return np.array([[np.sum(a * b.T) for b in B] for a in B])


def metrics(spec, theta_urdf: np.ndarray) -> np.ndarray:
    """(n, 10, 10) R_j, the adaptation gain of each link in physical mode (theta_dot = -R g):
    R_j = (diag(rate_j)^{-1} + eps_j H_j)^{-1}, H_j the log-det Hessian at the initial estimate
    (less the mass floor) and eps_j = THIN x m0_j^2 / rate of the mass. Along directions in
    which the body is thick (H no larger than about 1 / (THIN m0^2)) it is the paper's rate;
    along the directions of a nearly flat or thin body (Panda's link 2: its pseudo-inertia's
    smallest eigenvalue is 1e-6 of its largest) the rate falls with the square of the
    thinness, so a sampled step cannot jump across the nearby boundary of physical bodies."""
    th0 = initial(spec, theta_urdf).reshape(-1, 10)
    rate = rates(spec, th0.size).reshape(-1, 10)
    out = []
    for th, fl, rj in zip(th0, floors(spec, theta_urdf), rate):
        Jp = pseudo_inertia(th)
        Jp[3, 3] -= fl
        eps = THIN * th[0] ** 2 / rj[0]
        M = np.diag(1.0 / rj) + eps * logdet_hessian(Jp)
        R = np.linalg.inv(M)
        out.append((R + R.T) / 2)
    return np.array(out)
