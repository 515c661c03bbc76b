"""The reference controllers (harness/controllers.py) against identities that follow from the
paper's laws, with the plant's true dynamics (Pinocchio at the true parameters) as the oracle:

- closed-loop error dynamics of each scheme (THEORY 5-7; the Lyapunov arguments rest on them);
- the force equation K_f (lambda - lambda_d) = rows dep of the true dynamics - omega1^T theta1^
  (Thm 3.1 (1b)); kappa never reaches the reduced motion (X^T A^T = 0);
- Lemma 4.1 (NE tau_r from Pinocchio at the estimates = the regressor form) and the per-link
  adaptation = the LE gradient with block-diagonal Gamma;
- split with theta1 = theta2 equals shared; the discrete rule of `step` (update, then use);
- the physical update keeps every link's pseudo-inertia positive definite; the composite
  law's regressors satisfy the force equation (2.9) in its momentum form.
"""
from __future__ import annotations

import numpy as np
import pytest

from codegen import spec as specmod
from codegen.errors import SpecError
from harness.oracle.adaptation import physical
from harness.oracle.controllers import Controller, make_controller, signals
from harness.oracle.plant import Plant
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory

SCHEMES = ("le-online", "le-desired", "ne")


def setup(name: str, scheme: str, estimates: str = "split", extra=()):
    """The paper's law (gradient update, no composite term) unless `extra` says otherwise."""
    s = specmod.load(name).with_overrides([f'controller.scheme="{scheme}"',
                                           f'controller.estimates="{estimates}"',
                                           "gains.K_f=1.7", "gains.gamma_f=0.0",
                                           'controller.adaptation="gradient"', *extra])
    ref = Reference.from_spec(s)
    traj = Trajectory(s, ref)
    plant = Plant(s, ref.robot, ref.surfaces, ref.dep, ref.ind)
    return s, ref, traj, make_controller(s, ref, traj), plant


def random_case(ref: Reference, ctrl: Controller, seed: int):
    """A state on the constraint near the nominal one, a time, and perturbed estimates."""
    rng = np.random.default_rng(seed)
    q0 = np.asarray(ctrl.spec["robot.nominal_q"], float)
    q, dq, _ = ref.complete(q0[ref.ind] + 0.1 * rng.standard_normal(ref.m),
                            rng.standard_normal(ref.m), None, q0[ref.dep])
    theta = ctrl.theta * (1 + 0.5 * rng.uniform(-1, 1, ctrl.theta.size)) \
        + 0.01 * rng.standard_normal(ctrl.theta.size)
    return float(rng.uniform(0.5, 3.0)), q, dq, theta


def state(ctrl: Controller, theta) -> np.ndarray:
    """The controller's continuous state with estimates theta (no composite filters)."""
    return np.concatenate([theta, ctrl.z])


def closed_loop(ctrl: Controller, plant: Plant, t, q, dq, theta):
    """Exact ideal loop: tau, f, ddq."""
    resp = plant.response(q, dq)
    tau0, B = ctrl.affine(t, q, dq, state(ctrl, theta))
    f = np.linalg.solve(np.eye(B.shape[1]) - resp.B_f @ B, resp.f0 + resp.B_f @ tau0)
    tau = tau0 + B @ f
    ddq, f_check = resp(tau)
    np.testing.assert_allclose(f_check, f, rtol=1e-10, atol=1e-10)
    return tau, f, ddq


def reduced_matrices(ref_true: Reference, q, dq):
    """Mbar, Cbar (m, m) at the true parameters; dX/dt = [F; 0]."""
    X = ref_true.X(q)
    dX = np.zeros_like(X)
    dX[ref_true.dep] = ref_true.F(q, dq[ref_true.ind])
    M = ref_true.M(q)
    return X.T @ M @ X, X.T @ (M @ dX + ref_true.C(q, dq) @ X)


@pytest.mark.parametrize("name", ["planar3-line", "panda-plane"])
@pytest.mark.parametrize("scheme", SCHEMES)
def test_error_dynamics(name, scheme):
    """Substituting each law into the true reduced dynamics gives its error equation:
    le-online: Mbar s' + Cbar s + K_v s + K_p q2~ = omega^T theta~ (split: E^T Y1 th1~ + Y2 th2~)
    le-desired: ... + sigma |q2~|^2 s = omega_d^T theta^ - X^T Y(q, dq, dqr, ddqr) theta
    ne (4.6): Mbar (s' + mu s) + Cbar s = omega^T theta~ at ddqr - mu X s."""
    s, ref, traj, ctrl, plant = setup(name, scheme)
    tr = plant.ref_true
    for seed in range(2):
        t, q, dq, theta = random_case(ref, ctrl, seed)
        tau, f, ddq = closed_loop(ctrl, plant, t, q, dq, theta)
        sig = signals(ref, traj, ctrl.gains.k_r, t, q, dq)
        dq2d, ddq2d = traj.dq2d(t), traj.ddq2d(t)
        ds = ddq[ref.ind] - (ddq2d - ctrl.gains.k_r * (dq[ref.ind] - dq2d))
        Mbar, Cbar = reduced_matrices(tr, q, dq)
        th1, th2 = ctrl.estimates(theta)
        Y, Ea = ctrl.regressor(t, q, dq, sig)
        pred = sig.E.T @ (Y[ref.dep] @ th1) + Y[ref.ind] @ th2
        if scheme == "ne":
            lhs = Mbar @ (ds + ctrl.gains.mu * sig.s) + Cbar @ sig.s
            rhs = pred - sig.X.T @ (Y @ tr.theta)
        else:
            g = ctrl.gains
            lhs = Mbar @ ds + Cbar @ sig.s + g.K_v @ sig.s + g.K_p @ sig.q2e
            if scheme == "le-desired":
                lhs += g.sigma * (sig.q2e @ sig.q2e) * sig.s
            rhs = pred - sig.X.T @ (tr.regressor(q, dq, sig.dqr, sig.ddqr) @ tr.theta)
        np.testing.assert_allclose(lhs, rhs, rtol=1e-8, atol=1e-8 * np.abs(rhs).max())


@pytest.mark.parametrize("scheme", SCHEMES)
def test_force_equation(scheme):
    """Ideal loop: K_f (lambda - lambda_d) = D1 - omega1^T theta1^, D1 = rows dep of the true
    M ddq + C dq + G (what makes the force error scale with 1/K_f)."""
    s, ref, traj, ctrl, plant = setup("planar3-line", scheme)
    for seed in range(2):
        t, q, dq, theta = random_case(ref, ctrl, seed)
        tau, f, ddq = closed_loop(ctrl, plant, t, q, dq, theta)
        Phi1 = ref.Phi1(q)
        lam, lam_d = Phi1.T @ f, Phi1.T @ traj.force_d(t)
        D1 = plant.ref_true.rnea(q, dq, ddq)[ref.dep]
        kappa = ctrl.gains.K_f @ (lam - lam_d) - lam
        model1 = tau[ref.dep] - kappa          # omega1^T theta1^ (or tau_r rows dep for ne)
        np.testing.assert_allclose(ctrl.gains.K_f @ (lam - lam_d), D1 - model1,
                                   rtol=1e-9, atol=1e-9)
        assert np.abs(lam - lam_d).max() > 1e-3   # estimates are off: a non-trivial check


@pytest.mark.parametrize("scheme", SCHEMES)
def test_kappa_does_not_reach_the_motion(scheme):
    """tau is affine in the measured force, and X^T B = 0: the force loop does not move q2."""
    s, ref, traj, ctrl, plant = setup("panda-plane", scheme)
    t, q, dq, theta = random_case(ref, ctrl, 3)
    tau0, B = ctrl.affine(t, q, dq, state(ctrl, theta))
    assert np.abs(B).max() > 0.1                         # K_f = 1.7: the loop is there
    np.testing.assert_allclose(ref.X(q).T @ B, 0.0, atol=1e-12)


@pytest.mark.parametrize("estimates", ["split", "shared"])
def test_lemma_4_1_ne(estimates):
    """NE tau_r (Pinocchio's M^, C^, G^ at the estimates) = Y(q, dq, dqr, ddqr - mu X s) theta^
    (rows dep at theta1, rows ind at theta2 when split)."""
    s, ref, traj, ctrl, plant = setup("panda-plane", "ne", estimates)
    t, q, dq, theta = random_case(ref, ctrl, 5)
    sig = signals(ref, traj, ctrl.gains.k_r, t, q, dq)
    th1, th2 = ctrl.estimates(theta)
    Y, _ = ctrl.regressor(t, q, dq, sig)
    want = np.empty(ref.n)
    want[ref.dep], want[ref.ind] = (Y @ th1)[ref.dep], (Y @ th2)[ref.ind]
    got = ctrl._tau_ne(q, dq, sig, theta)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())


def test_ne_adaptation_per_link():
    """NE: theta_dot of link j = -(1/sigma_j) [Y^T X s]_j, a different sigma_j per link
    (block-diagonal Gamma); split: theta1 from Y1^T E s, theta2 from Y2^T s."""
    sig_j = [3.0, 5.0, 7.0]
    s, ref, traj, ctrl, plant = setup("planar3-line", "ne", "shared",
                                      [f"gains.sigma_j={sig_j}"])
    t, q, dq, theta = random_case(ref, ctrl, 7)
    sig = signals(ref, traj, ctrl.gains.k_r, t, q, dq)
    Y = ref.regressor(q, dq, sig.dqr, sig.ddqr - ctrl.gains.mu * (sig.X @ sig.s))
    grad = Y.T @ (sig.X @ sig.s)
    got = ctrl.update.rate_of(theta, ctrl.terms(t, q, dq)[1])
    for j, sj in enumerate(sig_j):
        np.testing.assert_allclose(got[10 * j:10 * j + 10], -grad[10 * j:10 * j + 10] / sj,
                                   rtol=1e-12, atol=1e-14)


def torque(ctrl: Controller, t, q, dq, theta, f) -> np.ndarray:
    tau0, B = ctrl.terms(t, q, dq)[2](theta, ctrl.z)
    return tau0 + B @ f


@pytest.mark.parametrize("scheme", SCHEMES)
def test_split_with_equal_estimates_is_shared(scheme):
    """theta1 = theta2 = theta: the same torque, and the shared law's adaptation vector is the
    sum of the split law's two halves (omega^T = X^T Y)."""
    _, ref, _, split, _ = setup("planar3-line", scheme, "split")
    _, _, _, shared, _ = setup("planar3-line", scheme, "shared")
    t, q, dq, theta = random_case(ref, shared, 11)
    f = np.array([4.0])
    np.testing.assert_allclose(torque(split, t, q, dq, np.concatenate([theta, theta]), f),
                               torque(shared, t, q, dq, theta, f), rtol=1e-12, atol=1e-12)
    g_sp, g_sh = split.terms(t, q, dq)[1], shared.terms(t, q, dq)[1]
    np.testing.assert_allclose(g_sp[:ref.p] + g_sp[ref.p:], g_sh, rtol=1e-10, atol=1e-12)
    assert np.abs(g_sp[:ref.p] - g_sp[ref.p:]).max() > 1e-6   # the halves do differ


def test_le_desired_on_the_trajectory_equals_le_online():
    """At q = q_d, dq = dq_d (so s = 0, dqr = dq_d, ddqr = ddq_d) both LE laws coincide."""
    _, ref, traj, des, _ = setup("planar3-line", "le-desired")
    _, _, _, onl, _ = setup("planar3-line", "le-online")
    t = 1.7
    d = traj.desired(t)
    f = np.array([9.0])
    np.testing.assert_allclose(torque(des, t, d["q"], d["dq"], des.theta, f),
                               torque(onl, t, d["q"], d["dq"], onl.theta, f),
                               rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("mode", ["gradient", "physical"])
def test_discrete_rule(mode):
    """step, update then use: theta_{k+1} = update(theta_k, g_k) (gradient: theta_k - dt R g_k),
    tau_k with theta_{k+1} and z_k, then z_{k+1} = z_k + dt (lambda_k - lambda_d,k)."""
    _, ref, traj, ctrl, _ = setup("planar3-line", "le-online",
                                  extra=[f'controller.adaptation="{mode}"', "gains.K_fi=3.0",
                                         "limits.theta_step=1.0"])     # the bound far away
    t, q, dq, _ = random_case(ref, ctrl, 13)
    ctrl.z = np.array([0.25])
    th_k, z_k = ctrl.theta.copy(), ctrl.z.copy()
    f = np.array([10.5])
    g = ctrl.terms(t, q, dq)[1]
    th_next = ctrl.update.step(th_k, g, ctrl.dt)
    if mode == "gradient":
        np.testing.assert_allclose(th_next, th_k - ctrl.dt * ctrl.update.rate * g, rtol=0,
                                   atol=1e-15)
    tau0, B = ctrl.terms(t, q, dq)[2](th_next, z_k)
    tau = ctrl.step(t, q, dq, f)
    np.testing.assert_allclose(tau, tau0 + B @ f, rtol=1e-14, atol=1e-13)
    np.testing.assert_array_equal(ctrl.theta, th_next)
    np.testing.assert_allclose(ctrl.z, z_k + ctrl.dt * ref.Phi1(q).T @ (f - traj.force_d(t)))
    assert ctrl.dt == 1.0 / 1000.0 and np.abs(th_next - th_k).max() > 0


def test_theta0_and_gain_sizes():
    s, ref, traj, ctrl, _ = setup("planar3-line", "le-online", "shared")
    np.testing.assert_allclose(ctrl.theta, 0.5 * ref.robot.theta_vector())   # spec: 0.5
    z = Controller(s.with_overrides(['controller.theta0="zero"']), ref, traj)
    assert not z.theta.any()
    u = Controller(s.with_overrides(['controller.theta0="urdf"']), ref, traj)
    np.testing.assert_array_equal(u.theta, ref.robot.theta_vector())
    with pytest.raises(SpecError, match="gains.K_p"):
        Controller(s.with_overrides(["gains.K_p=[1.0, 2.0, 3.0]"]), ref, traj)
    with pytest.raises(SpecError, match="gains.Gamma"):
        Controller(s.with_overrides(["gains.Gamma=[1.0, 2.0]"]), ref, traj)
    per_link = Controller(s.with_overrides(["gains.Gamma=[1.0, 2.0, 4.0]"]), ref, traj)
    np.testing.assert_allclose(per_link.update.rate, np.repeat([1.0, 0.5, 0.25], 10))
    # physical mode: a zero initial estimate becomes small physical bodies, one a link
    zp = Controller(s.with_overrides(['controller.theta0="zero"',
                                      'controller.adaptation="physical"']), ref, traj)
    assert physical(zp.theta, zp.update.floor) and np.all(zp.theta[0::10] > 0)


def test_physical_update_stays_physical():
    """physical: from estimates on the edge of the physical set, driven hard outwards by
    random adaptation vectors for many steps, every link's pseudo-inertia (less its mass floor)
    stays positive definite; the gradient law's same steps leave the set."""
    _, ref, traj, ctrl, _ = setup("panda-plane", "ne", "shared",
                                  ['controller.adaptation="physical"'])
    _, _, _, grad, _ = setup("panda-plane", "ne", "shared")
    rng = np.random.default_rng(17)
    th_p = th_g = ctrl.theta.copy()
    left = False
    for _ in range(300):
        g = 50.0 * rng.standard_normal(th_p.size)
        th_p = ctrl.update.step(th_p, g, ctrl.dt)
        th_g = grad.update.step(th_g, g, grad.dt)
        assert physical(th_p, ctrl.update.floor)
        left = left or not physical(th_g)
    assert left and np.abs(th_p - ctrl.theta).max() > 1e-3    # it did move


def test_energy_regressors_give_the_force_equation():
    """d/dt (Y_P theta) + Y_R theta = rows dep of M ddq + C dq + G (= tau1 + lambda) along a
    motion (Pinocchio; d/dt by central differences, h = 1e-6): what the composite law uses."""
    _, ref, traj, ctrl, plant = setup("panda-plane", "ne")
    tr = plant.ref_true
    rng = np.random.default_rng(19)
    q0 = np.asarray(ctrl.spec["robot.nominal_q"], float)
    q, dq = q0 + 0.2 * rng.standard_normal(ref.n), rng.standard_normal(ref.n)
    ddq = rng.standard_normal(ref.n)
    h = 1e-6

    def P(t):
        return tr.energy_regressors(q + t * dq + 0.5 * t * t * ddq, dq + t * ddq)[0] @ tr.theta
    dP = (P(h) - P(-h)) / (2 * h)
    Y_R = tr.energy_regressors(q, dq)[1]
    want = tr.rnea(q, dq, ddq)[ref.dep]
    np.testing.assert_allclose(dP + Y_R @ tr.theta, want, rtol=1e-7, atol=1e-7)
