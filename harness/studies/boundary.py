"""The sampled loop's stability boundary found by closed-loop simulation, against the analysis of
harness.oracle.analysis (THEORY 9): `loop_grows` judges a run, `bisect_boundary` bisects a gain.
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
                    duration: float = 0.6, key: str = "gains.K_f", diverged_only: bool = False,
                    **run_kw) -> dict:
    """The largest stable value of a scalar gain `key` (default K_f) in sampled mode, by
    bisection on closed-loop runs: unstable when `loop_grows` (the force loop's fast mode), or,
    diverged_only, when the run diverges (a motion mode, whose growth the force may not show
    first). Returns {"K_f_stable": lo, "K_f_unstable": hi, "runs": [(value, grows), ...]} (the
    K_f names kept whatever the key)."""
    runs = []

    def grows(K):
        s = spec.with_overrides([f"{key}={K!r}", 'sim.sensor="sampled"'])
        res = run(s, duration=duration, progress=False, diagnostics=False, **run_kw)
        g = res.summary["diverged"] if diverged_only else loop_grows(res)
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


def predicted_boundary(spec: Spec, key: str, lo: float, hi: float, tol: float,
                       points: int = 4) -> float:
    """The value of a scalar gain at which the design-time check's spectral radius crosses 1
    (codegen.stability), by bisection between lo (stable) and hi (unstable)."""
    from codegen import stability
    from codegen.model import build
    from harness.compiled.generate import sample_desired

    def radius(K):
        mdl = build(spec.with_overrides([f"{key}={K!r}"]))
        return stability.check(mdl, sample_desired(mdl), points=points).radius
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid) < 1.0 else (lo, mid)
    return 0.5 * (lo + hi)
