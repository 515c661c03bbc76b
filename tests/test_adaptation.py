"""The adaptation issue's properties on 10 s runs: the compiled built-in controller (physical
adaptation, composite force learning), sampled at 1 kHz with realistic sensor noise, on the
compiled plant (held to the Pinocchio plant by tests/test_compiled_plant.py): no divergence,
every estimate physical at every recorded sample, the force learned. The C-against-reference
check of the rule, the projection and the composite term at 1e-9 per step is `ahc verify` on
the built-in examples (tests/test_verify.py), which use both."""
from __future__ import annotations

from codegen import spec as specmod
from harness.sim import simulate

NOISE = ["sim.force_noise=0.5", "sim.joint_noise=1e-4", "sim.force_bias=0.2"]


def test_ten_noisy_seconds_stay_physical_and_learn_the_force():
    """planar3-line, K_fi = 0 (the force is the composite law's alone). Measured: force RMS
    0.016 N in the last second without noise; with the noise the bias (0.2 N) and the noise
    that passes K_f = 1 set the floor."""
    sp = specmod.load("planar3-line").with_overrides(NOISE + ["gains.K_fi=0.0"])
    res = simulate.run(sp, sensor="sampled", duration=10.0, progress=False,
                       diagnostics=False, controller="c", plant="compiled")
    s = res.summary
    assert not s["diverged"] and s["nonphysical_fraction"] == 0.0
    assert s["force_error_rms_last_s"] < 0.5 and s["model_force_error_rms"] < 1.0, s
    assert s["theta_norm_last"] < 3 * s["theta_norm_first"]
