"""The compiled plant (harness.sim.compiled_plant: the reference plant's KKT form as compiled C,
for long runs) against the Pinocchio plant (harness.oracle.plant, KKT): a closed-loop sampled
run of the reference controller on each, 0.5 s of panda-plane with a payload and friction.
The two integrate the same equations with the same RK4; they differ by rounding only (measured:
q 4.4e-16 rad, dq 2.2e-15 rad/s, f 6.7e-13 N at most; the bounds leave about 1000x)."""
from __future__ import annotations

import numpy as np

from codegen import spec as specmod
from harness.sim import simulate


def test_compiled_plant_is_the_reference_plant():
    sp = specmod.load("panda-plane").with_overrides(["plant.friction=0.3"])
    runs = {kind: simulate.run(sp, sensor="sampled", duration=0.5, progress=False,
                               diagnostics=False, formulation="kkt", plant=kind)
            for kind in ("reference", "compiled")}
    a, b = runs["reference"], runs["compiled"]
    assert a.t.size == b.t.size == 501
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.dq, a.dq, rtol=0, atol=1e-11)
    np.testing.assert_allclose(b.f, a.f, rtol=0, atol=1e-9)
    assert np.abs(a.f - a.f[0]).max() > 1.0              # the run is not trivial
