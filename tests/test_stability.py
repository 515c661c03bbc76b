"""The design-time stability check (codegen.stability) against what is known of the sampled loop:
the force loop's boundary K_f = 2 (harness.oracle.analysis: radius |1 - K_f| without the integral),
the refusal and the report of `ahc generate-c` / `ahc model`, and the explicit Euler rule's
unstable mode that update-then-use removes (planar3-line, the paper's law: 1.017 against 0.995
measured; the Panda case, 1.09-1.23 against 0.995, is in docs/paper-claims.md)."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import locked_except

from codegen import laws, stability
from codegen.errors import SpecError
from codegen import spec as specmod
from codegen.model import build
from harness.cli import main
from harness.compiled.generate import sample_desired


def radius(*sets, explicit=False):
    sp = specmod.load("planar3-line").with_overrides(["trajectory.duration=2.0", *sets])
    mdl = build(sp)
    return stability.check(mdl, sample_desired(mdl), points=4, explicit=explicit)


@pytest.mark.parametrize("K_f", [1.999, 2.001, 2.2])
def test_force_loop_boundary(K_f):
    """Without K_fi the sampled force loop has the eigenvalue 1 - K_f (THEORY 9): the check
    finds |1 - K_f| when it is the worst mode, and puts the boundary at K_f = 2."""
    res = radius(f"gains.K_f={K_f}", "gains.K_fi=0.0")
    if K_f > 2.0:
        assert res.radius == pytest.approx(K_f - 1, abs=1e-6)
        assert res.frequency == pytest.approx(500.0)      # a period-2 oscillation at 1 kHz
    assert (res.radius >= 1.0) == (K_f > 2.0)


def test_builtin_is_stable_and_slow_modes_do_not_warn():
    res = radius()
    assert 0.99 < res.radius < 1.0                       # e^{-k_r dt}, the position error
    assert not res.lightly_damped and res.frequency < stability.OSCILLATING_HZ


def test_refusal_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "x"
    code = main(["generate-c", "planar3-line", "-o", str(out), "--set", "gains.K_f=3.0",
                 "--set", "trajectory.duration=1.0"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and not out.exists()
    assert "spectral radius 2.00" in err and "gains.K_f" in err and "limit" in err
    code = main(["generate-c", "planar3-line", "-o", str(out), "--set", "gains.K_f=3.0",
                 "--set", "trajectory.duration=1.0", "--allow-unstable"])
    assert code == 0 and (out / "manifest.json").is_file()
    assert "warning" in capsys.readouterr().err


def test_model_prints_the_radius(capsys):
    assert main(["model", "planar3-line", "--set", "trajectory.duration=1.0"]) == 0
    assert "sampled closed loop: spectral radius 0.99" in capsys.readouterr().out


def test_a_radius_next_to_one_prints_on_its_side_of_one():
    from codegen.stability import Result
    line = lambda rho: Result(rho, 1.0, "theta", complex(rho), 1e-3, np.ones(1), np.ones(1)).line()
    assert "radius 1 - 4.0e-07 " in line(1 - 4e-7) and "radius 1 + 4.0e-07 " in line(1 + 4e-7)
    assert "radius 0.999000 " in line(0.999)


def test_update_then_use_removes_the_explicit_rules_unstable_mode():
    paper = ('controller.adaptation="gradient"', "gains.gamma_f=0.0")
    assert radius(*paper, explicit=True).radius > 1.0 > radius(*paper).radius


def test_dropping_the_rows_the_tick_leaves_alone_keeps_the_spectrum():
    """radius() leaves out, before its eigendecomposition, the state components whose row of T
    is a unit row (estimates no adaptation vector reaches): the worst live eigenvalue is the
    full matrix's. Panda ne, whose first links' estimates are such rows."""
    mdl = build(specmod.load("panda-plane").with_overrides(["trajectory.duration=0.5"]))
    des = sample_desired(mdl)
    chk = stability.Check(mdl)
    d = {"q": des.q_d[200], "q2": des.q2d[200], "dq2": des.dq2d[200], "ddq2": des.ddq2d[200],
         "force": des.f_d[200]}
    xi, data = chk.state(d)
    T = chk.transition(xi, data)
    fixed = np.all(T == np.eye(xi.size), axis=1)
    assert 20 <= fixed.sum() < xi.size
    lam = np.linalg.eigvals(T)
    live = lam[np.abs(lam - 1.0) > stability.NEUTRAL]
    rho, mode, ev = chk.radius(xi, data)
    assert rho == pytest.approx(np.abs(live).max(), rel=1e-12)
    assert np.min(np.abs(live - ev)) < 1e-10 and mode in stability.PARTS


def test_transition_is_the_derivative_of_the_sampled_loop():
    """T (the chain rule through the sensor and the step's Jacobian, then the ZOH of the
    linearised plant) against central differences of the nonlinear sampled loop: the step at xi,
    then the plant integrated over the period (RK4) with the new torque held. The step's rows
    must match to the differences' own error; the plant's to O(dt |dx/dt|), as the ZOH takes
    the plant's linearisation at the start of the period, not along it (2e-6 of max |T|
    here). planar3-line as shipped (composite filters included) and le-desired (the table row
    as data)."""
    for sets in ([], ['controller.scheme="le-desired"']):
        mdl = build(specmod.load("planar3-line").with_overrides(["trajectory.duration=0.5",
                                                                  *sets]))
        des = sample_desired(mdl)
        chk = stability.Check(mdl)
        i, m, n = 250, mdl.m, mdl.n
        row = None
        if chk.table_sp:
            Yd, Ed = laws.table_regressor(mdl)(des.q_d[i], des.dq_d[i], des.ddq_d[i])
            row = [ca.project(Yd, chk.table_sp), Ed]
        xi, data = chk.state({"q": des.q_d[i], "q2": des.q2d[i], "dq2": des.dq2d[i],
                              "ddq2": des.ddq2d[i], "force": des.f_d[i]}, row)

        def loop(v):
            nxt = chk.advance(v, data)
            x, h = v[:2 * m], chk.dt / 20
            f = lambda y: np.array(chk.plant(y, nxt[:n], data[0])[0]).reshape(-1)
            for _ in range(20):
                k1 = f(x)
                k2 = f(x + h / 2 * k1)
                k3 = f(x + h / 2 * k2)
                k4 = f(x + h * k3)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return np.concatenate([x, nxt])
        T = chk.transition(xi, data)
        fd = np.empty_like(T)
        for j in range(xi.size):
            e = np.zeros(xi.size)
            e[j] = 1e-6 * max(1.0, abs(xi[j]))
            fd[:, j] = (loop(xi + e) - loop(xi - e)) / (2 * e[j])
        err, ns = np.abs(T - fd) / np.max(np.abs(T)), 2 * m
        assert np.max(err[ns:]) <= 1e-8 and np.max(err[:ns]) <= 2e-5, sets


def test_expm_against_scipy():
    from scipy.linalg import expm
    rng = np.random.default_rng(3)
    for n, scale in [(1, 0.5), (4, 1e-4), (14, 0.3), (14, 8.0), (26, 40.0)]:
        M = rng.standard_normal((n, n)) * scale / np.sqrt(n)
        ref = expm(M)
        assert np.max(np.abs(stability.expm(M) - ref)) <= 1e-13 * np.max(np.abs(ref))


def test_a_non_finite_linearisation_is_a_one_line_error(monkeypatch):
    """A plant linearisation that is not finite at a point (unreachable with a physical URDF and
    a regular Phi1, so forced here) is a SpecError naming the time, not a LAPACK traceback."""
    mdl = build(specmod.load("planar3-line").with_overrides(["trajectory.duration=0.5"]))
    des = sample_desired(mdl)
    init = stability.Check.__init__

    def broken(self, *a, **k):
        init(self, *a, **k)
        real = self.lin
        self.lin = lambda *v: [x * np.inf for x in real(*v)]
    monkeypatch.setattr(stability.Check, "__init__", broken)
    with pytest.raises(SpecError, match=r"^stability check at t = 0\.000 s: the "
                                                   r"linearised closed loop is not finite"):
        stability.check(mdl, des, points=3)


HUMAN_RARM_SPHERE = """
name = "human_rarm"
[robot]
urdf = "{urdf}"
locked_joints = {{ {locked} }}
frame = "right_hand"
nominal_q = [-0.996, 1.748, 1.64, 1.894, 1.657, -0.207, 0.068]
[constraint]
type = "sphere"
center = [-0.199175, 0.212222, 0.13981]
radius = 0.3
[controller]
scheme = "ne"
"""


def test_the_check_looks_where_the_arms_inertia_is_closest_to_singular(tmp_path, capsys):
    """human.urdf's right shoulder is three joints with massless links between them; this task
    takes it through gimbal lock at t = 1.404 s (M's condition 2e12). At the evenly spaced points
    (0.909 s apart) the radius was 0.99999, tune passed, and the loop diverged at 1.13 s. The
    check adds the least-conditioned sample, where the sampled plant overflows: a one-line
    refusal naming the time."""
    from codegen.robot import models_dir
    urdf = models_dir() / "human_description" / "robots" / "human.urdf"
    path = tmp_path / "human.toml"
    path.write_text(HUMAN_RARM_SPHERE.format(urdf=urdf, locked=locked_except(
        urdf, ("right_shoulder", "right_elbow", "right_wrist"))))
    mdl = build(specmod.load(str(path)))
    des = sample_desired(mdl)
    assert stability.least_conditioned(mdl, des.q_d) == 1404
    assert main(["tune", str(path), "-o", str(tmp_path / "tuned.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stability check at t = 1.404 s" in err[0] \
        and "inertia is close to singular" in err[0]
    assert not (tmp_path / "tuned.toml").exists()
    assert main(["model", str(path)]) == 0          # the model still prints, the check says why
    assert "sampled closed loop: not checked: stability check at t = 1.404 s" in \
        capsys.readouterr().out
