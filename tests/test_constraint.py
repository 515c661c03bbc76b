"""codegen.constraint against independent oracles: Pinocchio's kinematics (h(q) and its
Jacobian) with surface gradients written out in numpy, finite differences of Omega, and
numpy.linalg.svd. The helpers at the top (cases, Pinocchio point Jacobian, states on the
constraint) are also used by tests/test_reduced.py."""
from __future__ import annotations

import functools
import itertools

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from codegen import constraint as cn
from codegen import spec as specmod
from codegen.errors import SpecError
from codegen.kinematics import contact_point_numeric
from codegen.robot import load_robot
from codegen.spec import Surface

SX = ca.SX
EXAMPLES = ("planar2-line", "planar3-line", "ur5-plane", "panda-plane", "panda-sphere")
# Extra cases built around an example's nominal contact point p0: a cylinder, and r = 2, 3.
DERIVED = ("panda-cylinder", "ur5-cylinder", "panda-2planes", "panda-3planes")
CASES = EXAMPLES + DERIVED


# --- helpers (shared with test_reduced.py) ------------------------------------------------------

@functools.lru_cache(maxsize=None)
def robot_of(example: str):
    s = specmod.load(example)
    R = load_robot(s["robot.urdf"], s["robot.locked_joints"], s["robot.frame"], s["robot.offset"])
    return s, R


@functools.lru_cache(maxsize=None)
def case(name: str):
    """(robot, surfaces, nominal_q) for an example or a derived case."""
    if name in EXAMPLES:
        s, R = robot_of(name)
        return R, list(s.surfaces), np.array(s["robot.nominal_q"])
    base = {"panda": "panda-plane", "ur5": "ur5-plane"}[name.split("-")[0]]
    s, R = robot_of(base)
    q0 = np.array(s["robot.nominal_q"])
    p0 = contact_point_numeric(R, q0)
    ex, ey, ez = np.eye(3)
    if name.endswith("cylinder"):   # axis along y, 0.25 m below the point: p0 on top
        surfaces = [Surface("cylinder", tuple(p0 - 0.25 * ez), tuple(ey), 0.25)]
    else:
        k = int(name.split("-")[1][0])
        surfaces = [Surface("plane", tuple(p0), tuple(nrm)) for nrm in (ez, ex, ey)[:k]]
    return R, surfaces, q0


@functools.lru_cache(maxsize=None)
def partition(name: str) -> cn.Partition:
    R, surfaces, q0 = case(name)
    return cn.choose_partition(R, surfaces, q0)


@functools.lru_cache(maxsize=None)
def functions(name: str):
    """Numeric CasADi Functions of one case: quantities(q, dq2) and omega(q2, q1_guess, k)."""
    R, surfaces, _ = case(name)
    part = partition(name)
    r, m = len(part.dep), len(part.ind)
    q, dq2 = SX.sym("q", R.n), SX.sym("dq2", m)
    cq = cn.constraint_quantities(R, surfaces, part, q, dq2)
    keys = ("phi", "Phi", "Phi1", "E", "F", "A", "X", "dX")
    quant = ca.Function("quant", [q, dq2], [cq[k] for k in keys], ["q", "dq2"], list(keys))
    q2, g = SX.sym("q2", m), SX.sym("g", r)

    @functools.lru_cache(maxsize=None)
    def omega(iterations: int) -> ca.Function:
        return ca.Function("omega", [q2, g], [cn.omega_newton(R, surfaces, part, q2, g,
                                                              iterations)])
    return quant, omega


def quantities(name: str, q, dq2) -> dict:
    quant, _ = functions(name)
    return {k: np.array(v) for k, v in quant.call({"q": q, "dq2": dq2}).items()}


def assemble(part: cn.Partition, q1, q2) -> np.ndarray:
    q = np.zeros(len(part.dep) + len(part.ind))
    q[part.dep], q[part.ind] = q1, q2
    return q


def omega(name: str, q2, guess, iterations: int = 12) -> np.ndarray:
    _, om = functions(name)
    return np.array(om(iterations)(q2, guess)).reshape(-1)


def on_constraint(name: str, seed: int, spread: float = 0.1) -> np.ndarray:
    """A configuration on the constraint: q2 within `spread` of nominal, q1 = Omega(q2)."""
    R, _, q0 = case(name)
    part = partition(name)
    rng = np.random.default_rng(seed)
    q2 = q0[part.ind] + rng.uniform(-spread, spread, len(part.ind))
    return assemble(part, omega(name, q2, q0[part.dep]), q2)


def pin_point(robot, q) -> tuple[np.ndarray, np.ndarray]:
    """Pinocchio's oracle: the contact point (3,) and its Jacobian (3, n), base frame."""
    model, data = robot.pin_model, robot.pin_model.createData()
    pq = robot.pin_q(q)
    pin.computeJointJacobians(model, data, pq)
    jid = robot.contact_joint + 1
    oMi = data.oMi[jid]
    p = oMi.act(robot.contact_p)
    J = pin.getJointJacobian(model, data, jid, pin.LOCAL_WORLD_ALIGNED)
    return p, J[:3] - pin.skew(p - oMi.translation) @ J[3:]


def surface_value_grad(s: Surface, p) -> tuple[float, np.ndarray]:
    """pi(p) and dpi/dp in plain numpy (the oracle's copy of the surface formulas)."""
    d = p - np.array(s.point)
    if s.type == "plane":
        return float(np.dot(s.normal, d)), np.array(s.normal)
    if s.type == "cylinder":
        a = np.array(s.normal)
        d = d - np.dot(a, d) * a
    return float(np.linalg.norm(d) - s.radius), d / np.linalg.norm(d)


def pin_phi(name: str, q) -> tuple[np.ndarray, np.ndarray]:
    R, surfaces, _ = case(name)
    p, Jp = pin_point(R, q)
    vg = [surface_value_grad(s, p) for s in surfaces]
    return np.array([v for v, _ in vg]), np.array([g for _, g in vg]) @ Jp


# --- surfaces and phi ---------------------------------------------------------------------------

@pytest.mark.parametrize("surface", [
    Surface("plane", (0.1, -0.2, 0.3), tuple(np.array([1.0, 2.0, -2.0]) / 3)),
    Surface("sphere", (0.1, -0.2, 0.3), radius=0.4),
    Surface("cylinder", (0.1, -0.2, 0.3), tuple(np.array([2.0, -1.0, 2.0]) / 3), 0.4),
])
def test_surface_pi_is_a_signed_distance(surface):
    """On the surface pi = 0 and its gradient is a unit vector; stepping t along it gives pi = t
    (outward positive). Points on the surface are found by stepping back along the gradient."""
    ps = SX.sym("p", 3)
    pi_ = ca.Function("pi", [ps], [cn.surface_pi(surface, ps),
                                   ca.jacobian(cn.surface_pi(surface, ps), ps)])
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.normal(size=3)
        v, g = (np.array(a).reshape(-1) for a in pi_(x))
        on = x - v * g / np.linalg.norm(g)          # exact projection for these three shapes
        v0, g0 = (np.array(a).reshape(-1) for a in pi_(on))
        assert abs(v0) < 1e-12
        assert abs(np.linalg.norm(g0) - 1) < 1e-12
        for t in (-0.05, 0.03):
            assert abs(float(pi_(on + t * g0)[0]) - t) < 1e-12


@pytest.mark.parametrize("name", CASES)
def test_phi_and_jacobian_match_pinocchio(name):
    R, surfaces, q0 = case(name)
    rng = np.random.default_rng(11)
    for _ in range(5):
        q = q0 + rng.uniform(-0.3, 0.3, R.n)
        Q = quantities(name, q, np.zeros(len(partition(name).ind)))
        ph, Phi = pin_phi(name, q)
        np.testing.assert_allclose(Q["phi"].reshape(-1), ph, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Q["Phi"], Phi, rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """test_dynamics' chain with a continuous, a prismatic and an unaligned revolute joint, with
    a sphere around a contact point: at the tip ("mixed"), or on the prismatic joint's link l2
    ("mixed-l2": the contact joint is not the last, so Phi's last column is zero)."""
    from test_dynamics import LINK, MIXED_URDF
    links = "\n".join(LINK.format(name=f"l{i}", c="0.05 0.02 0.1", m=1.0) for i in (1, 2, 3))
    path = tmp_path_factory.mktemp("urdf") / "mixed.urdf"
    path.write_text(MIXED_URDF.format(links=links))
    q0 = np.array([0.3, 0.2, 0.4])
    out = {}
    for name, frame, offset in (("mixed", "tip", [0.0, 0.0, 0.0]),
                                ("mixed-l2", "l2", [0.1, 0.05, -0.02])):
        R = load_robot(str(path), {}, frame, offset)
        p0 = contact_point_numeric(R, q0)
        out[name] = R, [Surface("sphere", tuple(p0 - np.array([0.0, 0.0, 0.3])), None, 0.3)], q0
    return out


@pytest.mark.parametrize("form", sorted(cn.RATES))
@pytest.mark.parametrize("name", CASES + ("mixed", "mixed-l2"))
def test_rates_match_the_derivatives_of_phi(name, form, request):
    """geometric_rates (the geometric Jacobian and its rate) and frame_rates (the same from the
    joint frames) against phi, its CasADi Jacobian and the directional derivative of Phi v along
    dq: the same numbers to 1e-12 relative."""
    R, surfaces, q0 = (request.getfixturevalue("mixed")[name] if name.startswith("mixed")
                       else case(name))
    if name == "mixed-l2":
        assert R.contact_joint == 1 < R.n - 1 and R.kinds[1] == "prismatic"
    q, dq, v = SX.sym("q", R.n), SX.sym("dq", R.n), SX.sym("v", R.n)
    ph, Phi, rate = cn.RATES[form](R, surfaces, q)
    ph_ad = cn.phi(R, surfaces, q)
    Phi_ad = ca.jacobian(ph_ad, q)
    f = ca.Function("f", [q, dq, v], [ph, Phi, rate(dq) @ v])
    f_ad = ca.Function("f_ad", [q, dq, v], [ph_ad, Phi_ad, ca.jtimes(Phi_ad @ v, q, dq)])
    rng = np.random.default_rng(13)
    for _ in range(5):
        x = (q0 + rng.uniform(-0.3, 0.3, R.n), rng.normal(size=R.n), rng.normal(size=R.n))
        for a, b in zip(f(*x), f_ad(*x)):
            a, b = np.array(a), np.array(b)
            assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max()), name


@pytest.mark.parametrize("example, costs, form", [
    ("panda-plane", (249, 324, 199), "frames"),
    ("panda-sphere", (950, 629, 364), "frames"),
    ("planar3-line", (132, 55, 81), "geometric")])
def test_the_step_takes_the_cheapest_constraint_form(example, costs, form):
    """laws.constraint_costs (what `ahc model` prints and laws.constraint_form's docstring
    quotes): the joint frames win on Panda, plane and sphere; the geometric Jacobian on
    planar3, whose frames compose into plane rotations."""
    from codegen import laws
    from codegen.model import build
    mdl = build(specmod.load(example))
    assert laws.constraint_costs(mdl) == dict(zip(("derivatives", "geometric", "frames"), costs))
    assert laws.constraint_form(mdl) == form


# --- Omega, E, F, A, X -------------------------------------------------------------------------

@pytest.mark.parametrize("name", CASES)
def test_omega_solves_the_constraint(name):
    R, _, q0 = case(name)
    for seed in range(5):
        q = on_constraint(name, seed)
        assert np.max(np.abs(pin_phi(name, q)[0])) < 1e-10
        assert np.max(np.abs(q - q0)) < 0.5          # the branch near nominal, not another one


@pytest.mark.parametrize("name", CASES)
def test_E_F_against_finite_differences_of_omega(name):
    """E = dOmega/dq2 (central differences, h = 1e-6); F = dE/dt along q2(t) = q2 + t dq2
    (central differences of E along the constrained path); F dq2 = d^2 Omega / dt^2."""
    R, _, _ = case(name)
    part = partition(name)
    rng = np.random.default_rng(5)
    for seed in range(3):
        q = on_constraint(name, seed)
        q1, q2 = q[part.dep], q[part.ind]
        dq2 = rng.normal(size=len(part.ind))
        Q = quantities(name, q, dq2)
        h = 1e-6
        E_fd = np.column_stack([(omega(name, q2 + h * e, q1) - omega(name, q2 - h * e, q1))
                                / (2 * h) for e in np.eye(len(q2))])
        np.testing.assert_allclose(Q["E"], E_fd, rtol=0, atol=1e-8 * (1 + np.abs(E_fd).max()))

        def E_at(t):
            q2t = q2 + t * dq2
            return quantities(name, assemble(part, omega(name, q2t, q1), q2t), dq2)["E"]
        h = 1e-5
        F_fd = (E_at(h) - E_at(-h)) / (2 * h)
        np.testing.assert_allclose(Q["F"], F_fd, rtol=0, atol=1e-7 * (1 + np.abs(F_fd).max()))
        h = 1e-4
        acc_fd = (omega(name, q2 + h * dq2, q1) - 2 * q1 + omega(name, q2 - h * dq2, q1)) / h ** 2
        np.testing.assert_allclose(Q["F"] @ dq2, acc_fd, rtol=0,
                                   atol=1e-5 * (1 + np.abs(acc_fd).max()))


@pytest.mark.parametrize("name", CASES)
def test_A_X_layout(name):
    """A = Phi1^{-1} dphi/dq (Pinocchio's Phi), A X = 0, and X, dX in URDF row order."""
    part = partition(name)
    r, m = len(part.dep), len(part.ind)
    q = on_constraint(name, 7)
    dq2 = np.random.default_rng(7).normal(size=m)
    Q = quantities(name, q, dq2)
    _, Phi = pin_phi(name, q)
    np.testing.assert_allclose(Q["A"], np.linalg.solve(Phi[:, part.dep], Phi), atol=1e-10)
    np.testing.assert_allclose(Q["A"][:, part.dep], np.eye(r), atol=1e-12)
    np.testing.assert_allclose(Q["A"][:, part.ind], -Q["E"], atol=1e-12)
    np.testing.assert_allclose(Q["A"] @ Q["X"], np.zeros((r, m)), atol=1e-12)
    np.testing.assert_allclose(Phi @ Q["X"], np.zeros((r, m)), atol=1e-10)
    assert np.array_equal(Q["X"][part.dep], Q["E"]) and np.array_equal(Q["X"][part.ind], np.eye(m))
    assert np.array_equal(Q["dX"][part.dep], Q["F"]) and not Q["dX"][part.ind].any()
    np.testing.assert_allclose(Q["Phi1"], Phi[:, part.dep], atol=1e-12)


# --- partition ----------------------------------------------------------------------------------

# The automatic choice on each example (and the derived cases), by joint name.
EXPECTED_PARTITION = {
    "planar2-line": ["joint1"],
    "planar3-line": ["joint1"],
    "ur5-plane": ["shoulder_lift_joint"],
    "panda-plane": ["panda_joint4"],
    "panda-sphere": ["panda_joint4"],
    "panda-cylinder": ["panda_joint4"],
    "ur5-cylinder": ["shoulder_lift_joint"],
    "panda-2planes": ["panda_joint2", "panda_joint4"],
    "panda-3planes": ["panda_joint1", "panda_joint2", "panda_joint4"],
}


@pytest.mark.parametrize("name", CASES)
def test_automatic_partition_maximises_min_singular_value(name):
    R, surfaces, q0 = case(name)
    part = partition(name)
    r = len(surfaces)
    _, Phi = pin_phi(name, q0)
    svs = {c: np.linalg.svd(Phi[:, list(c)], compute_uv=False)[-1]
           for c in itertools.combinations(range(R.n), r)}
    best = max(svs.values())
    assert svs[tuple(part.dep)] == pytest.approx(best, rel=1e-9)   # ties: first in URDF order
    assert sorted(part.dep + part.ind) == list(range(R.n))
    names = [R.joint_names[i] for i in part.dep]
    print(f"{name}: dependent {names}, min sv of Phi1 {best:.4g}")
    assert names == EXPECTED_PARTITION[name]


def test_redundant_constraints_are_rejected():
    R, surfaces, q0 = case("panda-plane")
    twice = [surfaces[0], Surface("plane", surfaces[0].point, surfaces[0].normal)]
    with pytest.raises(SpecError, match="spec field constraint: dphi/dq .* rank < 2"):
        cn.choose_partition(R, twice, q0)
    with pytest.raises(SpecError, match="leave no independent joint"):
        cn.choose_partition(*case("planar2-line")[:1], [surfaces[0]] * 2, np.zeros(2))


def test_given_partition_is_kept():
    R, surfaces, q0 = case("panda-plane")
    part = cn.choose_partition(R, surfaces, q0, ["panda_joint2"])
    assert part.dep == [1] and part.ind == [0, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("name, joints", [
    ("panda-plane", ["panda_joint1"]),          # base yaw: the height does not change
    ("panda-plane", ["panda_joint7"]),          # the point is on the flange axis
    ("panda-2planes", ["panda_joint1", "panda_joint7"]),
])
def test_singular_partition_is_rejected(name, joints):
    R, surfaces, q0 = case(name)
    with pytest.raises(SpecError) as e:
        cn.choose_partition(R, surfaces, q0, joints)
    msg = str(e.value)
    assert "partition.dependent" in msg and "singular" in msg and "\n" not in msg
    best = partition(name)
    assert ", ".join(R.joint_names[i] for i in best.dep) in msg   # suggests a working choice


@pytest.mark.parametrize("joints, what", [
    (["panda_joint9"], "no joint 'panda_joint9'"),
    (["panda_finger_joint1"], "no joint"),          # locked: not a movable joint
    (["panda_joint2", "panda_joint4"], "expected 1 distinct"),
    (["panda_joint2", "panda_joint2"], "expected 2 distinct"),
])
def test_bad_partition_names_are_rejected(joints, what):
    name = "panda-2planes" if joints == ["panda_joint2", "panda_joint2"] else "panda-plane"
    R, surfaces, q0 = case(name)
    with pytest.raises(SpecError, match="partition.dependent") as e:
        cn.choose_partition(R, surfaces, q0, joints)
    assert what in str(e.value)


# --- smallest singular value of Phi1 ------------------------------------------------------------

def _with_svs(rng, svs) -> np.ndarray:
    r = len(svs)
    U, _ = np.linalg.qr(rng.normal(size=(r, r)))
    V, _ = np.linalg.qr(rng.normal(size=(r, r)))
    return U @ np.diag(svs) @ V.T


@pytest.mark.parametrize("r", [1, 2, 3])
def test_phi1_min_sv_closed_form(r):
    """Random matrices and chosen spectra against numpy.linalg.svd. A single small singular value
    (the near-singular Phi1 the guard is for) keeps 1e-10 relative accuracy down to 1e-7; where
    two singular values coincide, a closed form from invariants resolves them only to about
    sqrt(eps) sigma_max (absolute), so those cases get 1e-7 sigma_max.""" 
    A = SX.sym("A", r, r)
    f = ca.Function("sv", [A], [cn.phi1_min_sv(A)])
    rng = np.random.default_rng(r)
    tight = [rng.normal(size=(r, r)) for _ in range(200)]
    # chosen spectra: the last r values of each row (r = 2: (0.7, 1e-7), ...)
    tight += [_with_svs(rng, s[-r:]) for s in ([2.0, 0.7, 1e-7], [50.0, 1.0, 1e-3],
                                               [1.0, 1e-4, 1e-7], [3.0, 1.0, 1e-4],
                                               [1.0, 0.5, 0.25])]
    repeated = [_with_svs(rng, s[-r:]) for s in ([1.0] * 3, [3.0, 1e-5, 1e-5], [1.0, 1.0, 0.5],
                                                 [2.0, 1e-3, 1e-3])]
    repeated += [np.eye(r), 2 * np.eye(r), np.diag(np.arange(1.0, r + 1))]
    worst = [0.0, 0.0]
    for M in tight:      # the stored M carries eps sigma_max of rounding, numpy's svd as much
        sv = np.linalg.svd(M, compute_uv=False)
        worst[0] = max(worst[0], abs(float(f(M)) - sv[-1]) / (sv[-1] + 1e-4 * sv[0]))
    for M in repeated:
        sv = np.linalg.svd(M, compute_uv=False)
        worst[1] = max(worst[1], abs(float(f(M)) - sv[-1]) / sv[0])
    print(f"r = {r}: worst error {worst[0]:.1e} of sv_min + 1e-4 sv_max (one small sv), "
          f"{worst[1]:.1e} of sigma_max (repeated svs)")
    assert worst[0] < 1e-10 and worst[1] < 1e-7
    assert float(f(np.zeros((r, r)))) == 0.0      # never NaN: the step compares it to a bound
    assert float(f(_with_svs(rng, [1.0, 1.0, 0.0][-r:]))) < 1e-7


@pytest.mark.parametrize("name", ["panda-plane", "panda-sphere", "panda-2planes", "panda-3planes"])
def test_phi1_min_sv_on_the_robot(name):
    part = partition(name)
    Phi1 = SX.sym("P", len(part.dep), len(part.dep))
    f = ca.Function("sv", [Phi1], [cn.phi1_min_sv(Phi1)])
    for seed in range(3):
        q = on_constraint(name, seed)
        _, Phi = pin_phi(name, q)
        ref = np.linalg.svd(Phi[:, part.dep], compute_uv=False)[-1]
        assert float(f(quantities(name, q, np.zeros(len(part.ind)))["Phi1"])) == \
            pytest.approx(ref, rel=1e-10)


# --- Newton tolerance ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", CASES)
def test_newton_iterations(name):
    """Newton's Omega(q2) from a guess within 0.1 rad of the solution in every q1 joint (40
    states a case, q2 within 0.2 rad of nominal_q): 4 iterations reach 1e-12, and so do 8 (the
    spec default); 2 do not (worst error above 1e-12), so the measurement resolves the
    convergence. codegen.constraint's docstring tabulates the worst error after k = 1..4."""
    R, _, _ = case(name)
    part = partition(name)
    rng = np.random.default_rng(17)
    worst = np.zeros(9)
    for seed in range(40):
        q = on_constraint(name, 100 + seed, spread=0.2)
        q1, q2 = q[part.dep], q[part.ind]
        guess = q1 + rng.uniform(-0.1, 0.1, len(q1))
        for k in range(1, 9):
            worst[k] = max(worst[k], np.max(np.abs(omega(name, q2, guess, k) - q1)))
    print(name, "worst |q1 - Omega| after k = 1..8 iterations:",
          " ".join(f"{w:.1e}" for w in worst[1:]))
    assert worst[4] < 1e-12 and worst[8] < 1e-12
    assert worst[2] > 1e-12      # the measurement resolves the convergence: 2 are not enough


# --- surface check ------------------------------------------------------------------------------

def test_surface_check():
    R, surfaces, q0 = case("panda-plane")
    cn.surface_check(R, surfaces, q0)
    cn.surface_check(R, case("panda-3planes")[1], q0)
    far = Surface("plane", (0.0, 0.0, 0.5), (0.0, 0.0, 1.0))       # p0 z = 0.416: 0.084 m off
    with pytest.raises(SpecError, match=r"spec field constraint: .* is 0\.08\d+ m from the plane"):
        cn.surface_check(R, [far], q0)
    with pytest.raises(SpecError, match=r"spec field constraint\[1\]: .* from the sphere"):
        cn.surface_check(R, [surfaces[0], Surface("sphere", (0.0, 0.0, 0.0), radius=0.2)], q0)
    cn.surface_check(R, [far], q0, tol=0.1)
