"""The integral force term (gains.K_fi, beyond the paper): kappa gets + K_fi z with z the
integral of lambda - lambda_d. It removes the steady force error K_f^-1 omega1^T theta1~ that the
motion-driven adaptation cannot remove, leaves the motion untouched (kappa never reaches the
reduced dynamics), is stable in the sampled loop iff dt K_fi < 1 (at K_f = 1), and the C step
computes it as the reference does."""
import numpy as np
import pytest

from codegen import spec as specmod
from codegen.emit import generate_c
from codegen.model import build as build_model
from harness.compiled import verify
from harness.compiled.build import build
from harness.oracle import analysis
from harness.sim import simulate
from harness.studies import boundary


def planar3(*sets):
    """The paper's law (gradient update, no composite term) plus K_fi."""
    return specmod.load("planar3-line").with_overrides(
        ['controller.adaptation="gradient"', "gains.gamma_f=0.0", *sets])


# Ideal: kappa never reaches the reduced motion (X^T A^T = 0). Sampled: tau is held while q moves
# within the period, so A(q_k)^T kappa leaks into X(q(t))^T tau at O(dt): 1.7e-6 rad measured.
@pytest.mark.parametrize("sensor,motion_tol", [("sampled", 1e-5), ("ideal", 1e-8)])
def test_integral_removes_the_steady_force_error(sensor, motion_tol):
    runs = {k: simulate.run(planar3(f"gains.K_fi={k}"), sensor=sensor, duration=2.0,
                            progress=False, diagnostics=False) for k in (0.0, 50.0)}
    paper, integral = runs[0.0].summary, runs[50.0].summary
    assert paper["force_error_rms_last_s"] > 10.0                   # the paper's law: ~20 N
    assert integral["force_error_rms_last_s"] < 0.02 * paper["force_error_rms_last_s"]
    np.testing.assert_allclose(runs[50.0].q, runs[0.0].q, atol=motion_tol)  # the same motion


def test_sampled_boundary_dt_K_fi_below_one():
    dt = 1e-3
    assert analysis.spectral_radius(np.eye(1), 0, np.eye(1) * 990.0, dt) < 1.0
    assert analysis.spectral_radius(np.eye(1), 0, np.eye(1) * 1010.0, dt) > 1.0
    assert analysis.check_gains(planar3("gains.K_fi=1100.0")) is not None
    assert analysis.check_gains(planar3("gains.K_fi=50.0")) is None
    stable = simulate.run(planar3("gains.K_fi=500.0"), sensor="sampled", duration=0.4,
                          progress=False, diagnostics=False)
    unstable = simulate.run(planar3("gains.K_fi=1100.0"), sensor="sampled", duration=0.4,
                            progress=False, diagnostics=False)
    assert not boundary.loop_grows(stable) and boundary.loop_grows(unstable)


def test_negative_K_fi_rejected():
    with pytest.raises(specmod.SpecError, match="gains.K_fi"):
        planar3("gains.K_fi=-1.0")


def test_c_step_matches_the_reference_with_the_integral(tmp_path):
    sp = planar3('name="planar3_fi"', "gains.K_fi=30.0", "trajectory.duration=0.3")
    b = build(generate_c(build_model(sp), tmp_path / sp.name))
    checks = verify.verify(b.directory, 20, 40, 0.3, seed=4, build_dir=b.shared.parent)
    assert all(c.ok for c in checks), "\n".join(c.line() for c in checks if not c.ok)
