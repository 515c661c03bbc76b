"""The parameter update of the reference controllers, in numpy (THEORY 10; the generated step's
is codegen.adaptation, built from CasADi graphs this module never imports).

- gradient: theta_{k+1} = theta_k - dt R g_k, R = diag(rate) (one rate a parameter);
- physical: each link's rate y = -R_j g_j with the constant gain R_j of
  codegen.estimates.metrics (numpy data shared with the generated law), projected (Ioannou &
  Sun; Lavretsky & Gibson) in that metric onto {log det J' - log det J'(theta0) >= -C_OUT}
  with the boundary layer from -C_IN, J' the link's pseudo-inertia less its mass floor; a
  sampled step whose J' is not positive definite is refused (the link keeps theta_k). Here
  d(log det J')/dtheta_i = tr(J'^{-1} J(e_i)) comes from numpy's inverse and the 4 x 4 J of
  each basis vector, and definiteness from numpy's Cholesky, not from the closed forms and
  LDL^T of the generated code.

`physical(theta)` says whether every link of an estimate vector has a positive definite J.
Shapes: theta, g (10 n,) (one estimate vector or both halves), rate like theta; metric
(n, 10, 10), floor and logdet0 (n,), one a link.
"""
from __future__ import annotations

import numpy as np

from codegen.estimates import pseudo_inertia

C_IN = 4 * np.log(10.0)      # as codegen.adaptation: the boundary layer of the projection set
C_OUT = 4 * np.log(100.0)
_BASIS = [pseudo_inertia(e) for e in np.eye(10)]
_E44 = np.diag([0.0, 0.0, 0.0, 1.0])


def _links(x) -> np.ndarray:
    return np.asarray(x, float).reshape(-1, 10)


def _positive_definite(A: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(A)
        return True
    except np.linalg.LinAlgError:
        return False


def physical(theta, floor=None) -> bool:
    """Whether every link's pseudo-inertia (less its mass floor, if given) is positive
    definite: a real mass distribution."""
    th = _links(theta)
    fl = np.zeros(len(th)) if floor is None else floor
    return all(_positive_definite(pseudo_inertia(t) - f * _E44) for t, f in zip(th, fl))


def projected(th, g, R, floor: float, logdet0: float) -> np.ndarray:
    """(10,) Proj(theta, -R g) of one link (continuous time)."""
    Jp = pseudo_inertia(th) - floor * _E44
    y = -R @ g
    sign, logdet = np.linalg.slogdet(Jp)
    width = C_OUT - C_IN
    f = (-(logdet - logdet0) - C_IN) / width if sign > 0 else 1.0
    Dinv = np.linalg.inv(Jp)
    df = -np.array([np.sum(Dinv * B) for B in _BASIS]) / width
    if f > 0 and df @ y > 0:
        return y - f * (df @ y) / (df @ R @ df) * (R @ df)
    return y


class Update:
    """The update of one controller's estimate vector (P,): mode, rate (P,), the envelope's
    step bound a link (P / 10,), and for physical mode metric (P / 10, 10, 10), floor and
    logdet0 (P / 10,). After `step`, `shortened` and `refused` count its links shortened to the
    bound and refused as non-physical."""

    def __init__(self, mode: str, rate, step_bound, metric=None, floor=None, logdet0=None):
        self.mode, self.rate = mode, np.asarray(rate, float)
        self.step_bound = np.asarray(step_bound, float)
        self.metric, self.floor, self.logdet0 = metric, floor, logdet0
        self.shortened = self.refused = 0

    def rate_of(self, theta: np.ndarray, g: np.ndarray) -> np.ndarray:
        """theta_dot of the continuous law (projected in physical mode)."""
        if self.mode == "gradient":
            return -self.rate * np.asarray(g, float)
        return np.concatenate([projected(th, gj, R, fl, l0) for th, gj, R, fl, l0 in
                               zip(_links(theta), _links(g), self.metric, self.floor,
                                   self.logdet0)])

    def step(self, theta: np.ndarray, g: np.ndarray, dt: float) -> np.ndarray:
        """theta_{k+1} from theta_k and the adaptation vector g_k."""
        steps = _links(dt * self.rate_of(theta, g)).copy()
        sizes = np.linalg.norm(steps, axis=1)
        long = sizes > self.step_bound
        steps[long] *= (self.step_bound[long] / sizes[long])[:, None]
        self.shortened = int(np.sum(long))
        out = _links(theta) + steps
        self.refused = 0
        if self.mode == "physical":
            for j, (th, fl) in enumerate(zip(_links(theta), self.floor)):
                if not physical(out[j], [fl]):
                    out[j] = th                      # refused: this link keeps theta_k
                    self.refused += 1
        return out.reshape(-1)
