"""The paper's claims as measured checks on short closed-loop runs (harness/simulate.py).
Fixed seeds, planar3-line for speed, one short Panda run; the long versions with plots are in
docs/paper-claims.md (harness/studies/claims.py).

Every run takes its spec's values with FAST on top. planar3-line: k_r = 5, K_p = 50, K_v = 10,
K_f = 1, mu = 10, Gamma = sigma_j = 0.1, initial estimates 0.5 x the URDF values, true masses
x 1.2 and a 0.5 kg payload. FAST sets Gamma = sigma_j = 0.1 (planar3-line's own; on panda-plane
it raises sigma_j from 0.05) and K_fi = 0, the paper's law (panda-plane ships K_fi = 50; its
run also has K_p = 25, K_v = 5 and a 1 kg payload). A test that changes a gain (K_f, sigma_j,
sim.substeps, ...) says so; test_the_gains_stated_here checks these numbers against the specs.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from codegen import spec as specmod
from harness.oracle import analysis
from harness.sim import simulate
from harness.studies import boundary

FAST = ["gains.Gamma=0.1", "gains.sigma_j=0.1", "gains.K_fi=0.0", "gains.gamma_f=0.0",
        'controller.adaptation="gradient"']                        # the paper's law


def planar3(*sets: str):
    return specmod.load("planar3-line").with_overrides([*FAST, *sets])


def test_the_gains_stated_here():
    """The module docstring's numbers are the specs' (so it cannot go stale silently)."""
    p = planar3()
    assert [p[k] for k in ("gains.k_r", "gains.K_p", "gains.K_v", "gains.K_f", "gains.mu",
                           "gains.Gamma", "gains.sigma_j", "gains.K_fi")] == \
        [5.0, 50.0, 10.0, 1.0, 10.0, 0.1, 0.1, 0.0]
    assert (p["controller.theta0"], p["plant.mass_scale"], p["plant.payload_mass"]) == \
        (0.5, 1.2, 0.5)
    panda = specmod.load("panda-plane")
    assert (panda["gains.sigma_j"], panda["gains.K_fi"], panda["gains.K_p"],
            panda["gains.K_v"], panda["plant.payload_mass"]) == (0.05, 50.0, 25.0, 5.0, 1.0)
    fast = panda.with_overrides(FAST)
    assert (fast["gains.Gamma"], fast["gains.sigma_j"], fast["gains.K_fi"]) == (0.1, 0.1, 0.0)


@pytest.mark.parametrize("scheme, extra", [("le-online", []), ("ne", ["gains.sigma_j=0.02"])])
def test_position_and_velocity_errors_decay_100x(scheme, extra):
    """Thm 3.1 (1a), (2a) (le-online) and Thm 4.2 (ne): from 0.1 rad off in every q2 joint, the
    last-second RMS of |q - q_d| and |dq - dq_d| is >= 100x below the first-second RMS (4 s,
    ideal sensor). Measured: le-online 131x / 148x; ne 125x / 137x, with sigma_j = 0.02 (at
    0.1 the NE floor after the first second is higher: 30x-60x only)."""
    res = simulate.run(planar3(*extra), scheme=scheme, duration=4.0, progress=False,
                       q2_offset=0.1)
    s = res.summary
    assert not s["diverged"]
    assert s["position_decay"] >= 100.0, s
    assert s["velocity_decay"] >= 100.0, s
    assert s["prediction_error_rms_last_s"] < 0.05 * s["prediction_error_rms_first_s"]
    assert s["constraint_residual_max"] < 1e-9


def test_force_error_halves_when_K_f_doubles():
    """Thm 3.1 (1b), ideal sensor: K_f 1 -> 2 halves the RMS force error over the run (within
    5 %) and leaves the joint trajectories the same (1e-8). The two runs differ only by
    rounding (X^T A^T kappa = 0), which the adaptive integrator turns into differences of the
    order of its tolerance: hence rtol = atol = 1e-10 here."""
    runs = [simulate.run(planar3(f"gains.K_f={k}"), scheme="le-online", duration=1.5,
                         progress=False, rtol=1e-10, atol=1e-10) for k in (1.0, 2.0)]
    ratio = runs[0].summary["force_error_rms"] / runs[1].summary["force_error_rms"]
    assert abs(ratio - 2.0) < 0.05 * 2.0, ratio
    assert runs[0].summary["force_error_rms"] > 1.0       # the estimates are off: not trivial
    np.testing.assert_allclose(runs[1].q, runs[0].q, rtol=0, atol=1e-8)
    np.testing.assert_allclose(runs[1].dq, runs[0].dq, rtol=0, atol=1e-8)


def test_force_error_halves_panda_ne():
    """The same on Panda with the NE law (short: 0.3 s)."""
    s = specmod.load("panda-plane").with_overrides(FAST)
    runs = [simulate.run(s.with_overrides([f"gains.K_f={k}"]), duration=0.3, progress=False,
                         rtol=1e-10, atol=1e-10) for k in (1.0, 2.0)]
    ratio = runs[0].summary["force_error_rms"] / runs[1].summary["force_error_rms"]
    assert abs(ratio - 2.0) < 0.1, ratio
    np.testing.assert_allclose(runs[1].q, runs[0].q, rtol=0, atol=1e-8)


def test_force_loop_analysis():
    """The sampled loop e_{k+1} = (I - K_f) e_{k-d}: radius |1 - K_f|^(1/(d+1))."""
    assert analysis.spectral_radius(np.array([[1.5]])) == pytest.approx(0.5)
    assert analysis.spectral_radius(np.array([[2.5]])) == pytest.approx(1.5)
    assert analysis.spectral_radius(np.array([[1.5]]), 2) == pytest.approx(0.5 ** (1 / 3))
    assert analysis.spectral_radius(np.diag([0.5, 2.1])) == pytest.approx(1.1)
    seq = analysis.predicted_error_sequence(1.5, 1.0, 4, delay=1)
    np.testing.assert_allclose(seq, [-0.5, -0.5, 0.25, 0.25])
    assert analysis.check_gains(planar3("gains.K_f=2.5")) is not None
    assert analysis.check_gains(planar3("gains.K_f=1.0")) is None


@pytest.mark.parametrize("delay", [0, 2])
def test_sampled_K_f_boundary_by_simulation(delay):
    """Sampled sensor: bisection on K_f with closed-loop runs finds the analysed boundary
    K_f = 2 (0.5 s runs, 1 RK4 substep), with or without extra delay."""
    s = planar3("sim.substeps=1", f"sim.delay={delay}")
    out = boundary.bisect_boundary(s, lo=1.5, hi=2.5, tol=0.02, duration=0.5)
    assert out["K_f_stable"] is not None, out
    assert 1.96 <= out["K_f_stable"] < out["K_f_unstable"] <= 2.04 + 0.02 * delay, out


def test_divergence_is_detected_and_reported(tmp_path):
    """An unstable force loop (sampled, K_f = 3) stops the run, says when and in which
    quantity, and the JSON still holds what was simulated."""
    res = simulate.run(planar3("gains.K_f=3.0", "sim.substeps=1"), sensor="sampled",
                       duration=1.0, progress=False, diagnostics=False)
    s = res.summary
    assert s["diverged"] and 0.0 < s["diverged_at"] < 1.0
    assert s["diverged_quantity"] in ("force", "tau")
    assert res.t.size > 10 and res.t[-1] <= s["diverged_at"]
    path = simulate.write_json(res, tmp_path / "run.json")
    doc = json.loads(path.read_text())
    assert doc["summary"]["diverged"] is True
    assert len(doc["series"]["t"]) == res.t.size
    ok = simulate.run(planar3("gains.K_f=1.5", "sim.substeps=1"), sensor="sampled",
                      duration=0.3, progress=False, diagnostics=False)
    assert not ok.summary["diverged"] and ok.summary["diverged_at"] is None


def test_cli_warns_about_K_f_and_reports_divergence(tmp_path, capsys):
    """`ahc simulate --sensor sampled` with K_f outside (0, 2): a warning before the run, exit
    status 1 after the divergence, the summary table and the JSON written anyway."""
    from harness.cli import main
    out = tmp_path / "run.json"
    rc = main(["simulate", "planar3-line", "--sensor", "sampled", "--duration", "0.3",
               "--set", "gains.K_f=2.5", "--set", "sim.substeps=1", "--json", str(out),
               "--quiet"])
    err = capsys.readouterr()
    assert rc == 1
    assert "warning: gains.K_f = 2.5" in err.err and "diverged at" in err.err
    assert "diverged_at" in err.out
    assert json.loads(out.read_text())["summary"]["diverged"] is True
    with pytest.raises(SystemExit):
        main(["simulate", "planar3-line", "--sensor", "nonsense"])
    assert main(["simulate", "planar3-line", "--set", "gains.nope=1"]) == 2


def test_sampled_motion_loop_warning_matches_a_divergence():
    """Panda with a scalar K_v = 20 under le-online: dt eig(Mbar^-1 K_v) = 3.2 > 2 at 1 kHz, and
    the sampled run does diverge (in dq, within 0.1 s); the spec's own K_v = 5 and planar2
    (1 link on q2, heavy) are fine."""
    spec_gains = specmod.load("panda-plane").with_overrides(['controller.scheme="le-online"'])
    assert analysis.motion_loop_warning(spec_gains) is None
    panda = spec_gains.with_overrides(["gains.K_v=20.0"])
    assert "gains.K_v" in (analysis.motion_loop_warning(panda) or "")
    assert analysis.motion_loop_warning(specmod.load("planar2-line")) is None
    res = simulate.run(panda.with_overrides(["sim.substeps=1"]), sensor="sampled",
                       duration=0.1, progress=False, diagnostics=False)
    # (the physical limits see it first in the force: the contact pulls at t = 0.015 s)
    assert res.summary["diverged"] and res.summary["diverged_quantity"] in ("dq", "tau", "force")
