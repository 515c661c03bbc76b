"""The sampled loop's stability boundary found by closed-loop simulation, against the analysis of
harness.sim.analysis (THEORY 9): `loop_grows` judges a run, `bisect_boundary` bisects a gain.
It runs simulations, so it sits above harness.sim."""
from __future__ import annotations

import numpy as np

from codegen.spec import Spec
from harness.sim.simulate import run


def loop_grows(res, window: float = 0.1) -> bool:
    """Whether a sampled run's force loop is unstable: it diverged, or the sample-to-sample
    change of the force error (the fast loop mode; the slow motion barely contributes) is
    larger at the end of the run than in the window after the start."""
    if res.summary["diverged"]:
        return True
    e = np.linalg.norm(res.f - res.f_d, axis=1)
    de = np.abs(np.diff(e))
    k = max(2, int(round(window * res.meta["rate"])))
    early, late = de[k:2 * k], de[-k:]
    return bool(np.max(late) > 2.0 * np.max(early) + 1e-9)


def bisect_boundary(spec: Spec, lo: float = 1.0, hi: float = 3.0, tol: float = 0.01,
                    duration: float = 0.6, **run_kw) -> dict:
    """The largest stable scalar K_f in sampled mode, by bisection on closed-loop runs.
    Returns {"K_f_stable": lo, "K_f_unstable": hi, "runs": [(K_f, grows), ...]}."""
    runs = []

    def grows(K):
        s = spec.with_overrides([f"gains.K_f={K!r}", 'sim.sensor="sampled"'])
        res = run(s, duration=duration, progress=False, diagnostics=False, **run_kw)
        g = loop_grows(res)
        runs.append((K, g))
        return g

    if grows(lo) or not grows(hi):
        return {"K_f_stable": None, "K_f_unstable": None, "runs": runs}
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if grows(mid):
            hi = mid
        else:
            lo = mid
    return {"K_f_stable": lo, "K_f_unstable": hi, "runs": runs}
