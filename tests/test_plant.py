"""harness.reference (the Pinocchio oracle) and harness.plant (the true constrained robot).

Oracles: Pinocchio's own algorithms on an independent model copy (conftest), finite differences,
the physics (energy conservation, static equilibrium) and the two plant formulations against each
other."""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pinocchio as pin
import pytest
from conftest import pin_MCG, relerr

from codegen import spec
from harness.oracle.plant import BAUMGARTE_ALPHA, Plant, Sensor, true_theta
from harness.oracle.reference import Reference

SPECS = ("planar3-line", "panda-plane", "panda-sphere", "ur5-plane")


@functools.lru_cache(maxsize=None)
def ref_of(name: str) -> Reference:
    return Reference.from_spec(spec.load(name))


def state_on_constraint(ref: Reference, rng, spread=0.1):
    """A random (q, dq, ddq) on the constraint near the spec's nominal configuration."""
    q0 = ref.q_nominal
    q2 = q0[ref.ind] + spread * rng.uniform(-1, 1, ref.m)
    return ref.complete(q2, rng.standard_normal(ref.m), rng.standard_normal(ref.m), q0[ref.dep])


@pytest.fixture(params=SPECS)
def ref(request) -> Reference:
    return ref_of(request.param)


# --- Reference: dynamics -----------------------------------------------------------------------

def test_M_C_G_match_pinocchio(ref):
    rng = np.random.default_rng(1)
    for _ in range(3):
        q, dq, ddq = (rng.standard_normal(ref.n) for _ in range(3))
        M, C, G = pin_MCG(ref.robot, q, dq)
        assert relerr(ref.M(q), M) < 1e-12 and np.allclose(ref.M(q), ref.M(q).T, atol=0)
        assert relerr(ref.C(q, dq), C) < 1e-12
        assert relerr(ref.G(q), G) < 1e-12
        assert relerr(ref.rnea(q, dq, ddq), M @ ddq + C @ dq + G) < 1e-10


def test_regressor_polarisation(ref):
    """At dqr = dq, ddqr = ddq it is Pinocchio's joint torque regressor; in general
    Y theta = M ddqr + C(q, dq) dqr + G with Pinocchio's Christoffel C."""
    rng = np.random.default_rng(2)
    pq = ref.robot.pin_q
    model = pin.Model(ref.robot.pin_model)
    data = model.createData()
    for _ in range(3):
        q, dq, dqr, ddqr = (rng.standard_normal(ref.n) for _ in range(4))
        Yp = pin.computeJointTorqueRegressor(model, data, pq(q), dq, ddqr)
        assert relerr(ref.regressor(q, dq, dq, ddqr), Yp) < 1e-12
        M, C, G = pin_MCG(ref.robot, q, dq)
        assert relerr(ref.regressor(q, dq, dqr, ddqr) @ ref.theta, M @ ddqr + C @ dqr + G) < 1e-10


def test_with_theta_and_nonphysical_theta(ref):
    """with_theta sets Pinocchio inertias (scaling theta scales M, C, G); a theta with zero
    masses (no Pinocchio Inertia exists) goes through the regressor and stays linear."""
    rng = np.random.default_rng(3)
    q, dq, ddq = (rng.standard_normal(ref.n) for _ in range(3))
    scaled = ref.with_theta(1.7 * ref.theta)
    assert scaled.physical and relerr(scaled.M(q), 1.7 * ref.M(q)) < 1e-12
    assert relerr(scaled.C(q, dq), 1.7 * ref.C(q, dq)) < 1e-12
    odd = ref.theta * np.where(np.arange(ref.p) % 10 == 0, 0.0, 1.0)   # masses zeroed
    other = ref.with_theta(odd)
    assert not other.physical
    Y = ref.regressor(q, dq, dq, ddq)
    assert relerr(other.rnea(q, dq, ddq), Y @ odd) < 1e-12
    assert relerr(other.M(q) @ ddq + other.C(q, dq) @ dq + other.G(q), Y @ odd) < 1e-10


# --- Reference: contact kinematics and the constraint ------------------------------------------

def test_contact_point_jacobians_by_finite_differences(ref):
    rng = np.random.default_rng(4)
    q, dq = rng.standard_normal(ref.n), rng.standard_normal(ref.n)
    eps = 1e-6
    J = np.column_stack([(ref.h(q + eps * e) - ref.h(q - eps * e)) / (2 * eps)
                         for e in np.eye(ref.n)])
    assert relerr(ref.Jh(q), J) < 1e-8
    Phi = np.column_stack([(ref.phi(q + eps * e) - ref.phi(q - eps * e)) / (2 * eps)
                           for e in np.eye(ref.n)])
    assert relerr(ref.Phi(q), Phi) < 1e-8
    dPhi = (ref.Phi(q + eps * dq) - ref.Phi(q - eps * dq)) / (2 * eps)
    assert relerr(ref.dPhi(q, dq), dPhi) < 1e-7
    assert relerr(ref.dPhi_dq_times(q, dq), dPhi @ dq) < 1e-7
    # the contact point is robot.contact_p in joint contact_joint + 1's frame
    model = pin.Model(ref.robot.pin_model)
    data = model.createData()
    pin.forwardKinematics(model, data, ref.robot.pin_q(q))
    oMi = data.oMi[ref.robot.contact_joint + 1]
    assert np.allclose(ref.h(q), oMi.act(ref.robot.contact_p), atol=1e-14)


def test_omega_E_F_X_A(ref):
    rng = np.random.default_rng(5)
    q, dq, ddq = state_on_constraint(ref, rng)
    q2, dq2 = q[ref.ind], dq[ref.ind]
    assert np.max(np.abs(ref.phi(q))) < 1e-12
    eps = 1e-6
    Efd = np.column_stack([(ref.omega(q2 + eps * e, q[ref.dep]) - ref.omega(q2 - eps * e, q[ref.dep]))
                           / (2 * eps) for e in np.eye(ref.m)])
    assert relerr(ref.E(q), Efd) < 1e-7
    qp = ref.complete(q2 + eps * dq2, dq2, None, q[ref.dep])[0]
    qm = ref.complete(q2 - eps * dq2, dq2, None, q[ref.dep])[0]
    assert relerr(ref.F(q, dq2), (ref.E(qp) - ref.E(qm)) / (2 * eps)) < 1e-6
    Phi, X, A = ref.Phi(q), ref.X(q), ref.A(q)
    assert np.max(np.abs(Phi @ X)) < 1e-12                       # dq = X dq2 keeps phi' = 0
    assert relerr(A, np.linalg.solve(Phi[:, ref.dep], Phi)) < 1e-12
    assert relerr(dq, X @ dq2) < 1e-14
    assert np.max(np.abs(Phi @ ddq + ref.dPhi_dq_times(q, dq))) < 1e-10   # phi'' = 0


# --- Plant: true parameters --------------------------------------------------------------------

def _spec(name: str, **plant) -> spec.Spec:
    s = spec.load(name)
    return s.with_overrides([f"plant.{k}={v}" for k, v in plant.items()]) if plant else s


def test_true_theta_payload_is_a_point_mass_at_the_contact_point():
    """G_true - scale * G_urdf = -Jh^T m_p g: the payload's weight acting at the contact point."""
    s = _spec("panda-plane", mass_scale=1.3, payload_mass=2.0, payload_com="[0.0, 0.0, 0.0]")
    ref = ref_of("panda-plane")
    true = ref.with_theta(true_theta(s, ref.robot))
    q = np.random.default_rng(6).standard_normal(ref.n)
    g = ref.robot.gravity
    assert relerr(true.G(q) - 1.3 * ref.G(q), -ref.Jh(q).T @ (2.0 * g)) < 1e-12
    with pytest.raises(spec.SpecError, match="plant.mass_scale"):
        true_theta(_spec("panda-plane", mass_scale="[1.0, 2.0]"), ref.robot)


def test_true_theta_keeps_a_massless_link_and_refuses_a_scale_that_is_not_positive():
    """human.urdf's shoulder is three joints with massless links between them: such an arm's
    plant is the bodies its joints move. It was refused, and the error blamed plant.mass_scale,
    which the spec did not set."""
    ref = ref_of("panda-plane")
    th = ref.robot.theta.copy()
    th[1] = 0.0
    true = true_theta(_spec("panda-plane", mass_scale=1.2),
                      dataclasses.replace(ref.robot, theta=th)).reshape(-1, 10)
    assert np.all(true[1] == 0.0) and relerr(true[2], 1.2 * th[2]) < 1e-15
    for bad in ("0.0", "-1.0"):
        with pytest.raises(spec.SpecError, match="plant.mass_scale: .*must be positive"):
            true_theta(_spec("panda-plane", mass_scale=bad), ref.robot)


# --- Plant: the two formulations ----------------------------------------------------------------

def _pd_program(ref: Reference, q_star: np.ndarray):
    """A PD-stabilised torque program with a sinusoidal excitation (open loop in time)."""
    def tau(t, q, dq):
        return ref.G(q) - 30.0 * (q - q_star) - 6.0 * dq + 3.0 * np.sin(2.0 * t + np.arange(ref.n))
    return tau


@pytest.mark.parametrize("name", ["planar3-line", "panda-plane"])
def test_formulations_agree_over_2s(name):
    """reduced (2.12)+(2.9) and KKT + Baumgarte, same torque program, RK4 at 1 ms over 2 s:
    q, dq and the contact force agree to 1e-6; the reduced residual stays at the Newton
    tolerance, the KKT one small."""
    s = _spec(name, friction=0.3)
    plants = {f: Plant.from_spec(s, f) for f in ("reduced", "kkt")}
    ref = plants["reduced"].ref_true
    q0 = np.asarray(s["robot.nominal_q"], float)
    q0, dq0, _ = ref.complete(q0[ref.ind], 0.3 * np.ones(ref.m), None, q0[ref.dep])
    program = _pd_program(ref, q0)
    dt, steps = 1e-3, 2000
    out = {}
    for f, pl in plants.items():
        x, resid = pl.initial_state(q0, dq0), 0.0
        for k in range(steps):
            q, dq = pl.full(x)
            x = pl.step_rk4(x, program(k * dt, q, dq), dt, 1)
            resid = max(resid, pl.constraint_residual(x))
        q, dq = pl.full(x)
        out[f] = (q, dq, pl.accel_and_force(q, dq, program(2.0, q, dq))[1], resid)
    (qr, dqr, fr, rr), (qk, dqk, fk, rk) = out["reduced"], out["kkt"]
    assert np.max(np.abs(qr - qk)) < 1e-6 and np.max(np.abs(dqr - dqk)) < 1e-6
    assert np.max(np.abs(fr - fk)) < 1e-6
    assert np.max(np.abs(qr - q0)) > 1e-2          # it did move
    assert rr < 1e-11 and rk < 1e-8


@pytest.mark.parametrize("name", ["planar3-line", "panda-plane", "panda-sphere"])
def test_reduced_force_equation_equals_kkt_multiplier(name):
    s = _spec(name, friction=0.2)
    red, kkt = Plant.from_spec(s, "reduced"), Plant.from_spec(s, "kkt")
    ref = red.ref_true
    rng = np.random.default_rng(7)
    for _ in range(4):
        q, dq, _ = state_on_constraint(ref, rng)
        tau = 5.0 * rng.standard_normal(ref.n)
        ddq_r, f_r = red.accel_and_force(q, dq, tau)
        ddq_k, f_k = kkt.accel_and_force(q, dq, tau)
        assert relerr(f_r, f_k) < 1e-9 and relerr(ddq_r, ddq_k) < 1e-9
        # the equation of motion with the force applied holds, in newtons along the normal
        lhs = ref.rnea(q, dq, ddq_r) + red.D * dq
        assert relerr(lhs, tau + ref.Phi(q).T @ f_r) < 1e-9
        assert relerr(lhs, tau + ref.A(q).T @ (ref.Phi1(q).T @ f_r)) < 1e-9   # lambda = Phi1^T f


def test_static_press_gives_the_commanded_force():
    """At rest, tau = G - Phi^T f0 (pressing into the surface with f0 N) gives ddq = 0, f = f0:
    the sign convention (pressing positive, newtons)."""
    for name in ("planar3-line", "panda-sphere"):
        pl = Plant.from_spec(_spec(name))
        ref = pl.ref_true
        q0 = np.asarray(spec.load(name)["robot.nominal_q"], float)
        q = ref.complete(q0[ref.ind], np.zeros(ref.m), None, q0[ref.dep])[0]
        ddq, f = pl.accel_and_force(q, np.zeros(ref.n), ref.G(q) - ref.Phi(q).T @ [10.0])
        assert np.max(np.abs(ddq)) < 1e-10 and abs(f[0] - 10.0) < 1e-10


def test_response_is_affine_and_AT_kappa_moves_only_the_force():
    """The ideal-loop map: ddq, f affine in tau; adding A^T kappa to tau changes lambda by
    -kappa and leaves the motion unchanged (what the force loop of (3.6) relies on)."""
    pl = Plant.from_spec(_spec("panda-plane", friction=0.1))
    ref = pl.ref_true
    rng = np.random.default_rng(8)
    q, dq, _ = state_on_constraint(ref, rng)
    resp = pl.response(q, dq)
    tau, kappa = rng.standard_normal(ref.n), rng.standard_normal(ref.r)
    ddq, f = pl.accel_and_force(q, dq, tau)
    assert np.allclose(resp(tau)[0], ddq, atol=1e-12) and np.allclose(resp(tau)[1], f, atol=1e-12)
    ddq2, f2 = resp(tau + ref.A(q).T @ kappa)
    Phi1 = ref.Phi1(q)
    assert np.max(np.abs(ddq2 - ddq)) < 1e-10
    assert np.max(np.abs(Phi1.T @ f2 - (Phi1.T @ f - kappa))) < 1e-10


def test_energy_is_conserved_under_gravity_compensation():
    """tau = G(q), no friction: gravity is cancelled and the constraint does no work, so
    Pinocchio's kinetic energy stays constant along an RK4 solution of
    Plant.derivative (1 s, 0.5 ms)."""
    pl = Plant.from_spec(_spec("planar3-line"))
    ref = pl.ref_true
    q0 = ref.q_nominal
    q, dq, _ = ref.complete(q0[ref.ind], np.array([0.6, -0.4]), None, q0[ref.dep])
    model, data = ref.model, ref.data

    def kinetic(q, dq):
        return pin.computeKineticEnergy(model, data, ref.robot.pin_q(q), dq)

    def rhs(x):      # the torque follows the state inside the step (not held)
        return pl.derivative(x, ref.G(pl.full(x)[0]))

    x, e0, h = pl.initial_state(q, dq), kinetic(q, dq), 5e-4
    for _ in range(2000):
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * h * k1)
        k3 = rhs(x + 0.5 * h * k2)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + rhs(x + h * k3))
    q1, dq1 = pl.full(x)
    assert abs(kinetic(q1, dq1) - e0) < 1e-9 * e0
    assert np.max(np.abs(q1 - q)) > 0.1


def test_baumgarte_pulls_an_off_surface_state_back():
    """KKT from a state 1 mm off the surface: phi obeys phi'' + 2 a phi' + a^2 phi = 0, so after
    0.25 s it is below 1 mm * (1 + a t) exp(-a t) (plus integration error)."""
    pl = Plant.from_spec(_spec("planar3-line"), "kkt")
    ref = pl.ref_true
    q0 = np.asarray(spec.load("planar3-line")["robot.nominal_q"], float)
    q = ref.complete(q0[ref.ind], np.zeros(ref.m), None, q0[ref.dep])[0]
    q = q + 1e-3 * ref.Jh(q).T @ ref.normals(q)[0] / np.linalg.norm(ref.Jh(q).T @ ref.normals(q)[0]) ** 2
    assert abs(ref.phi(q)[0] - 1e-3) < 1e-5
    x = pl.initial_state(q, np.zeros(ref.n))
    for _ in range(250):
        x = pl.step_rk4(x, ref.G(x[:ref.n]), 1e-3, 2)
    a, t = BAUMGARTE_ALPHA, 0.25
    bound = 1e-3 * (1 + a * t) * np.exp(-a * t)
    assert pl.constraint_residual(x) < 1.2 * bound + 1e-9


# --- Sensor ------------------------------------------------------------------------------------

def test_sensor_ideal_and_sampled():
    s = _spec("planar3-line")
    ideal = Sensor(s)
    q, dq, f = np.array([0.1, 0.2, 0.3]), np.ones(3), np.array([5.0])
    assert ideal.ideal and all(np.array_equal(a, b) for a, b in zip(ideal.measure(q, dq, f), (q, dq, f)))
    s2 = s.with_overrides(["sim.sensor=\"sampled\"", "sim.delay=2", "sim.force_bias=0.5",
                           "sim.quantisation=0.01"])
    sens = Sensor(s2)
    outs = [sens.measure(q + k, dq, f + k) for k in range(5)]
    assert not sens.ideal and sens.period == pytest.approx(1e-3)
    assert np.allclose(outs[4][2], f + 2 + 0.5) and np.allclose(outs[0][2], f + 0.5)   # 2 samples late
    assert np.allclose(outs[4][0], np.round((q + 2) / 0.01) * 0.01)
    noisy = Sensor(s.with_overrides(["sim.sensor=\"sampled\"", "sim.force_noise=2.0", "sim.seed=3"]))
    fm = np.array([noisy.measure(q, dq, f)[2][0] for _ in range(4000)])
    assert abs(fm.mean() - 5.0) < 0.15 and abs(fm.std() - 2.0) < 0.1
    noisy.reset()
    assert noisy.measure(q, dq, f)[2][0] == pytest.approx(fm[0])          # seeded, reproducible


# --- Reference: partition and Omega failure ----------------------------------------------------

def test_partition_automatic_given_and_singular():
    from harness.oracle.reference import choose_partition
    auto = spec.load("ur5-plane")                 # automatic: the max smallest singular value
    auto.values["partition.dependent"] = None
    ref = Reference.from_spec(auto)
    Phi = ref.Phi(ref.q_nominal)
    assert ref.dep == [int(np.argmax(np.abs(Phi[0])))]
    assert ref_of("ur5-plane").dep == [2]        # the spec's elbow_joint
    assert ref_of("panda-plane").dep == [3]      # the spec's panda_joint4
    names = ["a", "b", "c"]
    assert choose_partition(np.array([[1.0, 0.0, 2.0]]), names) == ([2], [0, 1])
    with pytest.raises(spec.SpecError, match="partition.dependent.*singular"):
        choose_partition(np.array([[1.0, 0.0, 2.0]]), names, ["b"])
    with pytest.raises(spec.SpecError, match="partition.dependent"):
        choose_partition(np.array([[1.0, 0.0, 2.0]]), names, ["z"])


def test_omega_out_of_reach_is_a_spec_error():
    base = ref_of("planar3-line")
    far = Reference(base.robot, [spec.Surface("plane", (0.0, 0.0, 5.0), (0.0, 0.0, 1.0))],
                    base.dep, base.ind)          # 5 m up: the 1.2 m arm cannot reach it
    with pytest.raises(spec.SpecError, match="constraint: Omega"):
        far.omega(base.q_nominal[base.ind], base.q_nominal[base.dep])
