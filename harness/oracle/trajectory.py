"""Desired motion q2d(t) (and q1d = Omega(q2d)) and desired normal force f_d(t), with analytic
derivatives up to the third.

sinusoids: q2d_j(t) = c_j + s(t) sum_k a_jk sin(2 pi f_jk t + ph_jk), k < trajectory.harmonics,
f_jk = f_j * golden^k. With a scalar (or the default 0.3 Hz) frequency, joint j's base
frequency is f * rho_j, rho = (1, sqrt 2, sqrt 3, sqrt 5, sqrt 7, sqrt 11, ...): the square roots
of distinct primes are linearly independent over the rationals and no ratio of two of them is a
power of the golden ratio, so every f_jk is distinct and no two joints are phase-locked.
Why that makes the regressor persistently exciting: the motion is quasi-periodic on an
incommensurate torus, so over a long enough window it comes arbitrarily close to every phase
combination of the joints and keeps re-sampling (q, dq, ddq) in new combinations; a fixed linear
combination of theta that the stacked reduced regressor X^T Y missed would have to vanish on that
whole set, which only the unidentifiable ones do. Phase-locked (equal or commensurate)
frequencies confine the motion to a closed curve: the rank stays generic (the regressor is
nonlinear), but the weakest direction becomes poorly excited. Measured on planar3-line
(tests/test_trajectory.py): the default trajectory excites all 9 identifiable combinations with
a smallest singular value 5e-3 of the largest; one harmonic at equal frequencies, 6e-5.
Harmonic amplitudes fall as golden^-k and sum to the requested amplitude, so
|q2d - c| <= amplitude.

s(t) is the septic smoothstep over trajectory.ramp seconds (zero 1st..3rd derivatives at both
ends), so the motion starts at rest at c and dddq2d stays finite. c defaults to q2 of nominal_q.

surface-path: a straight stroke p(u) = p0 + u d, d the trajectory.path direction (default x)
projected on the tangent plane at p0 = h(nominal_q); on a curved surface each point is projected
back on it along the normal (a great-circle arc on a sphere),
u(t) = s(t) * amplitude * sin(2 pi f t) with amplitude a half-length in metres and f in Hz.
The stroke is mapped to joints by Gauss-Newton inverse kinematics at Chebyshev nodes in u (the
redundancy resolved towards nominal_q) and q2(u) fitted by a Chebyshev polynomial; q2d(t) is
that polynomial of u(t), so its derivatives are analytic (chain rule) and the contact point
follows the line to the fit error (checked in the tests).
"""
from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev as cheb

from codegen.errors import SpecError
from codegen.limits import urdf_limit
from codegen.spec import Spec

from .reference import Reference, surface_pi

GOLDEN = (1.0 + 5.0 ** 0.5) / 2.0
DEFAULT_FREQUENCY = 0.3                 # Hz, when the spec gives none
# Surface-path inverse kinematics (Gauss-Newton on the contact point):
IK_ITERATIONS = 100         # at most; quadratic convergence stops it in a handful
IK_NULL_GAIN = 0.5          # fraction of the way towards nominal_q a step, in the null space
IK_RCOND = 1e-8             # pseudo-inverse cut-off: a planar arm's out-of-plane row is zero
IK_STEP_TOL = 1e-13         # rad, converged
IK_REACH_TOL = 1e-6         # m, largest contact-point residual the arm can still correct
PROJECT_ITERATIONS = 50     # projection on the surfaces (exact in one for one surface)
PROJECT_TOL = 1e-14         # m


def _rho(m: int) -> np.ndarray:
    """(1, sqrt 2, sqrt 3, sqrt 5, ...): 1 and the square roots of the first m - 1 primes."""
    primes, k = [], 2
    while len(primes) < m - 1:
        if all(k % p for p in primes if p * p <= k):
            primes.append(k)
        k += 1
    return np.sqrt(np.array([1] + primes, float))


def smoothstep(t, T: float) -> np.ndarray:
    """(4,) s, s', s'', s''' of the septic smoothstep 35x^4 - 84x^5 + 70x^6 - 20x^7, x = t/T
    clipped to [0, 1]; (4, N) for N times t. At x = 0 and 1 the formulas give 0 and 1 exactly."""
    t = np.asarray(t, float)
    if T <= 0.0:
        return np.stack([np.ones_like(t), *(np.zeros_like(t),) * 3])
    x = np.clip(t / T, 0.0, 1.0)
    s = x**4 * (35 - 84 * x + 70 * x**2 - 20 * x**3)
    d1 = 140 * x**3 * (1 - x) ** 3
    d2 = 420 * x**2 * (1 - x) ** 2 * (1 - 2 * x)
    d3 = 840 * x * (1 - x) * (1 - 5 * x + 5 * x**2)
    return np.stack([s, d1 / T, d2 / T**2, d3 / T**3])


def _product_derivs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Derivatives 0..3 of a product from those of its factors (Leibniz), along axis 0."""
    return np.array([a[0] * b[0],
                     a[1] * b[0] + a[0] * b[1],
                     a[2] * b[0] + 2 * a[1] * b[1] + a[0] * b[2],
                     a[3] * b[0] + 3 * a[2] * b[1] + 3 * a[1] * b[2] + a[0] * b[3]])


class Trajectory:
    """q2d(t) and f_d(t) of a spec; q1d = Omega(q2d) through the Reference."""

    def __init__(self, spec: Spec, ref: Reference):
        self.spec, self.ref = spec, ref
        m = ref.m
        self.duration = float(spec["trajectory.duration"])
        self.ramp = float(spec["trajectory.ramp"])
        self.kind = spec["trajectory.kind"]
        self.q_nominal = np.asarray(spec["robot.nominal_q"], float)
        self._q1_guess = self.q_nominal[ref.dep].copy()
        self.force_spec = spec["force.desired"]
        if self.kind == "sinusoids":
            self.center = (self.q_nominal[ref.ind].copy() if spec["trajectory.center"] is None
                           else spec.vector("trajectory.center", m))
            amp = spec.vector("trajectory.amplitude", m)
            freq = spec["trajectory.frequency"]
            if freq is None or np.isscalar(freq):
                base = DEFAULT_FREQUENCY if freq is None else float(freq)
                f0 = base * _rho(m)
            else:
                f0 = spec.vector("trajectory.frequency", m)
            H = int(spec["trajectory.harmonics"])
            w = GOLDEN ** -np.arange(H, dtype=float)
            self.amp = amp[:, None] * (w / w.sum())[None, :]            # (m, H)
            self.omega_ = 2 * np.pi * f0[:, None] * GOLDEN ** np.arange(H)[None, :]   # rad/s
            # Deterministic, well-spread phases (golden-angle sequence over all (j, k)).
            idx = np.arange(m * H, dtype=float).reshape(m, H)
            self.phase = 2 * np.pi * ((idx * (GOLDEN - 1)) % 1.0)
        else:
            self._build_surface_path(spec)

    # --- surface path -----------------------------------------------------------------------
    def _build_surface_path(self, spec: Spec, nodes: int = 17, degree: int = 12) -> None:
        ref, q0 = self.ref, self.q_nominal
        amp = spec["trajectory.amplitude"]
        freq = spec["trajectory.frequency"]
        self.half_length = float(amp if np.isscalar(amp) else amp[0])
        self.stroke_frequency = float(DEFAULT_FREQUENCY if freq is None
                                      else freq if np.isscalar(freq) else freq[0])
        q0 = ref.complete(q0[ref.ind], np.zeros(ref.m), None, q0[ref.dep])[0]
        p0, N = ref.h(q0), ref.normals(q0)
        d = np.asarray(spec["trajectory.path"] if spec["trajectory.path"] is not None
                       else [1.0, 0.0, 0.0], float)
        Q, _ = np.linalg.qr(N.T, mode="complete")           # columns r.. span the tangent space
        T = Q[:, ref.r:]
        d_norm = np.linalg.norm(d)
        if d_norm == 0.0:
            raise SpecError("spec field trajectory.path: must not be the zero vector")
        d = T @ (T.T @ d)
        if np.linalg.norm(d) < 0.1 * d_norm:
            raise SpecError("spec field trajectory.path: the direction is (nearly) normal to the "
                            "surface at the nominal contact point; give a tangent direction")
        self.path_point, self.path_dir = p0, d / np.linalg.norm(d)
        a = self.half_length
        u = a * np.cos(np.pi * (np.arange(nodes) + 0.5) / nodes)        # Chebyshev nodes
        order = np.argsort(np.abs(u))
        q2s = np.zeros((nodes, ref.m))
        last = {1: q0, -1: q0}
        for i in order:                                   # continuation outwards from u = 0
            side = 1 if u[i] >= 0 else -1
            q = self._ik(self.on_surface(self.path_point + u[i] * self.path_dir), last[side], q0)
            last[side] = q
            q2s[i] = q[ref.ind]
        self.path_coef = cheb.chebfit(u / a, q2s, min(degree, nodes - 1))      # (deg+1, m)
        self.center = cheb.chebval(0.0, self.path_coef)

    def on_surface(self, p: np.ndarray) -> np.ndarray:
        """(3,) p projected on the surfaces along their normals (Gauss-Newton; exact in one step
        for one normalised plane, sphere or cylinder)."""
        p = np.array(p, float)
        for _ in range(PROJECT_ITERATIONS):
            surf = [surface_pi(s, p) for s in self.ref.surfaces]
            v, N = np.array([x for x, _, _ in surf]), np.array([g for _, g, _ in surf])
            if np.max(np.abs(v)) < PROJECT_TOL:
                break
            p = p - N.T @ np.linalg.solve(N @ N.T, v)
        return p

    def _ik(self, target: np.ndarray, q: np.ndarray, q_rest: np.ndarray) -> np.ndarray:
        """q on the constraint with h(q) = target, redundancy resolved towards q_rest
        (Gauss-Newton on the task, null-space step to q_rest; the task residual is only in the
        directions the arm can move, so a planar arm's out-of-plane row does no harm)."""
        ref = self.ref
        q = np.array(q, float)
        for _ in range(IK_ITERATIONS):
            J = ref.Jh(q)
            err = target - ref.h(q)
            Jp = np.linalg.pinv(J, rcond=IK_RCOND)
            step = Jp @ err + IK_NULL_GAIN * (np.eye(ref.n) - Jp @ J) @ (q_rest - q)
            q = q + step
            if np.linalg.norm(step) < IK_STEP_TOL:
                break
        q = ref.complete(q[ref.ind], np.zeros(ref.m), None, q[ref.dep])[0]
        if np.linalg.norm(np.linalg.pinv(ref.Jh(q), rcond=IK_RCOND) @ (target - ref.h(q))) \
                > IK_REACH_TOL:
            raise SpecError(f"spec field trajectory.amplitude: the surface-path stroke of "
                            f"half-length {self.half_length} m leaves the arm's reach; shorten it")
        return q

    def _u(self, t: np.ndarray) -> np.ndarray:
        """(4, N) stroke coordinate u(t) and its 3 derivatives at times t (N,), metres."""
        w = 2 * np.pi * self.stroke_frequency
        sn, cs = np.sin(w * t), np.cos(w * t)
        base = self.half_length * np.stack([sn, w * cs, -w**2 * sn, -w**3 * cs])
        return _product_derivs(smoothstep(t, self.ramp), base)

    # --- q2d and derivatives ----------------------------------------------------------------
    def derivatives(self, t) -> np.ndarray:
        """(4, m) q2d, dq2d, ddq2d, dddq2d at time t; (N, 4, m) for N times t (one pass: how
        generate-c samples a whole trajectory)."""
        ts = np.asarray(t, float)
        out = self._derivatives(ts.reshape(-1))
        return out[0] if ts.ndim == 0 else out

    def _derivatives(self, t: np.ndarray) -> np.ndarray:
        if self.kind == "sinusoids":
            arg = self.omega_ * t[:, None, None] + self.phase                  # (N, m, H)
            sn, cs, w = np.sin(arg), np.cos(arg), self.omega_
            S = np.stack([(self.amp * sn).sum(2), (self.amp * w * cs).sum(2),
                          -(self.amp * w**2 * sn).sum(2), -(self.amp * w**3 * cs).sum(2)])
            out = _product_derivs(smoothstep(t, self.ramp)[:, :, None], S)   # (4, N, m)
            out[0] += self.center
            return out.transpose(1, 0, 2)
        u = self._u(t)                                                         # (4, N)
        a, c = self.half_length, self.path_coef
        g = [cheb.chebval(u[0] / a, cheb.chebder(c, k) if k else c).T / a**k for k in range(4)]
        u1, u2, u3 = (x[:, None] for x in u[1:])
        return np.stack([g[0],
                         g[1] * u1,
                         g[2] * u1 ** 2 + g[1] * u2,
                         g[3] * u1 ** 3 + 3 * g[2] * u1 * u2 + g[1] * u3], axis=1)

    def q2d(self, t: float) -> np.ndarray:
        return self.derivatives(t)[0]

    def dq2d(self, t: float) -> np.ndarray:
        return self.derivatives(t)[1]

    def ddq2d(self, t: float) -> np.ndarray:
        return self.derivatives(t)[2]

    def dddq2d(self, t: float) -> np.ndarray:
        return self.derivatives(t)[3]

    def force_d(self, t) -> np.ndarray:
        """(r,) desired normal force, N (pressing positive), the same for every constraint;
        (N, r) for N times t."""
        f, ts = self.force_spec, np.asarray(t, float)
        if f["kind"] == "constant":
            v = np.full(ts.shape, float(f["value"]))
        elif f["kind"] == "ramp":
            v = f["start"] + (f["end"] - f["start"]) * np.clip(ts / f["time"], 0.0, 1.0)
        else:
            v = f["mean"] + f["amplitude"] * np.sin(2 * np.pi * f["frequency"] * ts)
        return np.repeat(np.asarray(v, float)[..., None], self.ref.r, axis=-1)

    def desired(self, t: float) -> dict:
        """Full desired state: q, dq, ddq (n,) with q1d = Omega(q2d), their q2 parts (m,),
        dddq2 (m,) and force (r,) in newtons."""
        d = self.derivatives(t)
        q, dq, ddq = self.ref.complete(d[0], d[1], d[2], self._q1_guess)
        self._q1_guess = q[self.ref.dep]
        return dict(q=q, dq=dq, ddq=ddq, q2=d[0], dq2=d[1], ddq2=d[2], dddq2=d[3],
                    force=self.force_d(t))


def check_limits(robot, t: np.ndarray, q: np.ndarray, dq: np.ndarray) -> None:
    """SpecError at the first sample of q, dq (N, n), at times t (N,), outside the joint limits
    or faster than the URDF's velocity limits (which the controller's envelope enforces: a
    desired motion above them would have every sample rejected once it is tracked)."""
    lo, hi = robot.lower, robot.upper
    bad = np.argwhere((q < lo) | (q > hi))
    if bad.size:
        k, j = (int(x) for x in bad[0])
        raise SpecError(f"spec field trajectory.amplitude: at t = {t[k]:.3f} s joint "
                        f"{robot.joint_names[j]} reaches {q[k, j]:.4f}, outside its limits "
                        f"[{lo[j]:.4f}, {hi[j]:.4f}]; reduce the amplitude or move the centre")
    vmax = urdf_limit(robot.velocity_limit)
    bad = np.argwhere(np.abs(dq) > vmax)
    if bad.size:
        k, j = (int(x) for x in bad[0])
        peak = int(np.argmax(np.abs(dq[:, j])))       # the first sample over is barely over
        unit = "m/s" if robot.kinds[j] == "prismatic" else "rad/s"
        raise SpecError(f"spec field trajectory.amplitude: from t = {t[k]:.3f} s joint "
                        f"{robot.joint_names[j]} moves faster than its URDF velocity limit "
                        f"{vmax[j]:.4g} {unit}, at up to {abs(dq[peak, j]):.4g} {unit} "
                        f"({abs(dq[peak, j]) / vmax[j]:.0%}) at t = {t[peak]:.3f} s; reduce "
                        f"the amplitude or the frequency")


def off_surface(t: float) -> SpecError:
    """The error for a desired q2 with no point on the surface at time t."""
    return SpecError(f"spec field trajectory: at t = {t:.3f} s the desired q2 has no point on "
                     f"the surface (Omega fails); reduce trajectory.amplitude, or name in "
                     f"partition.dependent joints that move the contact point more along the "
                     f"surface normal")


def check_trajectory(spec: Spec, ref: Reference, traj: Trajectory, dt: float | None = None) -> None:
    """SpecError before the run if q_d leaves the joint limits, or sigma_min(Phi1) falls below
    10 x controller.phi1_min_sv, anywhere on [0, duration]. Sampled every dt (default: 1/40 of
    the shortest period, at most 5 ms), with Omega warm-started along the way."""
    if dt is None:
        if traj.kind == "sinusoids":
            fmax = float(np.max(traj.omega_)) / (2 * np.pi)
        else:
            fmax = traj.stroke_frequency
        dt = min(5e-3, 1.0 / (40.0 * max(fmax, 1e-9)))
    sv_min = 10.0 * float(spec["controller.phi1_min_sv"])
    guess = traj.q_nominal[ref.dep].copy()
    for t in np.arange(0.0, traj.duration + 0.5 * dt, dt):
        q2 = traj.q2d(t)
        try:
            q1 = ref.omega(q2, guess)
        except SpecError:
            raise off_surface(t) from None
        guess = q1
        q = ref.join(q1, q2)
        dq = ref.X(q) @ traj.dq2d(t)
        check_limits(ref.robot, np.array([t]), q[None, :], dq[None, :])
        sv = np.linalg.svd(ref.Phi1(q), compute_uv=False)[-1]
        if sv < sv_min:
            raise SpecError(f"spec field trajectory: at t = {t:.3f} s the smallest singular value "
                            f"of Phi1 is {sv:.2e} < 10 x controller.phi1_min_sv = {sv_min:.2e} "
                            f"(near-singular partition); reduce the amplitude or choose "
                            f"partition.dependent")
