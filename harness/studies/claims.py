"""Regenerate docs/paper-claims.md and its plots (docs/img/claims-*.png): the claims of Jean &
Fu (THEORY 8) measured with the reference controllers on the reference plant, and the sampled
force loop (THEORY 9). Run: `make paper-claims` (python -m harness.studies.claims).
Takes several minutes on one core."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from codegen import spec as specmod
from harness.oracle.controllers import make_controller, signals
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory
from harness.oracle import analysis
from harness.sim import simulate
from harness.sim.plots import plot, plt

from . import boundary

ROOT = Path(__file__).resolve().parents[2]

DOCS = ROOT / "docs"
IMG = DOCS / "img"
SCHEMES = ("le-online", "le-desired", "ne")
# The runs' choices (stated in the document): LE adaptation rate 10 (Gamma = 0.1), NE rate 50
# (sigma_j = 0.02), everything else from the built-in specs; start 0.1 rad off in every q2 joint.
GAINS = ["gains.Gamma=0.1", "gains.sigma_j=0.02", "gains.K_fi=0.0", "gains.gamma_f=0.0",
         'controller.adaptation="gradient"']                        # the paper's law
# the paper's adaptation (gradient, no composite term, no integral) with the specs' own rates:
# what the sections on the sampled loop start from
PAPER = ["gains.K_fi=0.0", "gains.gamma_f=0.0", 'controller.adaptation="gradient"']
TARGETS = ("panda-plane", "planar3-line", "ur5-plane")     # the adaptation issue's targets
OFFSET = 0.1
ROBOTS = {"planar3-line": 10.0, "panda-plane": 5.0}       # spec -> duration, s
RANK_TOL = (1e-1, 1e-2)         # singular value / largest: strongly, moderately excited


def fmt(x, digits=3) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return f"{x:.{digits}g}"


def identifiable(spec, res, every: int = 5) -> dict:
    """Project theta~ on the row space of the adaptation's regressor omega^T ((m, P) a sample:
    [E^T Y1, Y2] split, E^T Y1 + Y2 shared) stacked along the run: the combinations of theta
    the motion can identify. Returns ranks and |projection| at the start and the end."""
    s = spec.with_overrides([f'controller.scheme="{res.meta["scheme"]}"'])
    ref = Reference.from_spec(s)
    traj = Trajectory(s, ref)
    ctrl = make_controller(s, ref, traj)
    rows = []
    for k in range(0, res.t.size, every):
        t, q, dq = float(res.t[k]), res.q[k], res.dq[k]
        sig = signals(ref, traj, ctrl.gains.k_r, t, q, dq)
        Y, Ea = ctrl.regressor(t, q, dq, sig)
        W1, W2 = Ea.T @ Y[ref.dep], Y[ref.ind]
        rows.append(np.hstack([W1, W2]) if ctrl.split else W1 + W2)
    W = np.vstack(rows)
    _, sv, Vt = np.linalg.svd(W, full_matrices=False)
    true = np.concatenate([res.theta_true] * (2 if ctrl.split else 1))
    e0, e1 = res.theta[0] - true, res.theta[-1] - true
    out = {"P": W.shape[1], "full": (float(np.linalg.norm(e0)), float(np.linalg.norm(e1)))}
    for tol in RANK_TOL:
        k = int(np.sum(sv > tol * sv[0]))
        V = Vt[:k]
        out[tol] = (k, float(np.linalg.norm(V @ e0)), float(np.linalg.norm(V @ e1)))
    return out


def case(name: str, scheme: str, duration: float) -> dict:
    spec = specmod.load(name).with_overrides(GAINS)
    t0 = time.perf_counter()
    res = simulate.run(spec, scheme=scheme, duration=duration, progress=True, q2_offset=OFFSET)
    png = IMG / f"claims-{name}-{scheme}.png"
    plot(res, png)
    ident = identifiable(spec, res)
    print(f"{name} {scheme}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return {"name": name, "scheme": scheme, "res": res, "png": png.name, "ident": ident}


def kf_doubling(name: str, scheme: str, duration: float) -> dict:
    spec = specmod.load(name).with_overrides(GAINS)
    runs = [simulate.run(spec.with_overrides([f"gains.K_f={k}"]), scheme=scheme,
                         duration=duration, progress=False, rtol=1e-10, atol=1e-10)
            for k in (1.0, 2.0)]
    return {"name": name, "scheme": scheme, "duration": duration,
            "e1": runs[0].summary["force_error_rms"], "e2": runs[1].summary["force_error_rms"],
            "dq": float(np.max(np.abs(runs[0].q - runs[1].q))),
            "ddq": float(np.max(np.abs(runs[0].dq - runs[1].dq)))}


def sampled_section() -> tuple[list, list, Path]:
    rows = []
    for name, extra in (("planar3-line", ["sim.substeps=1"]),
                        ("planar3-line", ["sim.substeps=1", "sim.delay=2"]),
                        ("panda-plane", ["sim.substeps=1"])):
        spec = specmod.load(name).with_overrides(extra + PAPER)
        out = boundary.bisect_boundary(spec, lo=1.5, hi=2.5, tol=0.01, duration=0.5)
        rows.append((name, int(spec["sim.delay"]), out))
    # force error time series at a few gains, planar3, sampled
    fig, ax = plt.subplots(1, 1, figsize=(9, 4))
    series = []
    for K in (0.5, 1.0, 1.9, 1.98, 2.02):
        spec = specmod.load("planar3-line").with_overrides(["sim.substeps=1", *PAPER,
                                                            f"gains.K_f={K}"])
        res = simulate.run(spec, sensor="sampled", duration=0.5, progress=False,
                           diagnostics=False)
        e = np.linalg.norm(res.f - res.f_d, axis=1)
        ax.semilogy(res.t, np.maximum(e, 1e-6), lw=0.8, label=f"K_f = {K}")
        series.append((K, res.summary))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|f - f_d| (N)")
    ax.set_title("planar3-line, sampled sensor at 1 kHz: force error against K_f")
    ax.legend(fontsize=8)
    fig.tight_layout()
    png = IMG / "claims-sampled-force-loop.png"
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return rows, series, png


def integral_section() -> list:
    """Beyond the paper: the integral force term K_fi, sampled sensor, the specs' other gains."""
    rows = []
    for name, dur in (("planar3-line", 3.0), ("panda-plane", 2.0)):
        for K in (0.0, 50.0):
            res = simulate.run(specmod.load(name).with_overrides([*PAPER, f"gains.K_fi={K}"]),
                               sensor="sampled", duration=dur, progress=False,
                               diagnostics=False)
            rows.append((name, dur, K, res.summary))
    return rows


def hf_rms(res, window: float = 0.02, after: float = 0.5) -> float:
    """RMS of the force error's high-frequency part (minus its moving average over `window`),
    after `after` seconds: the bursts of the explicit rule."""
    e = np.linalg.norm(res.f - res.f_d, axis=1)
    k = max(1, int(round(window * res.meta["rate"])) if res.meta["sensor"] == "sampled"
            else int(round(window * 200)))
    smooth = np.convolve(e, np.ones(k) / k, mode="same")
    m = res.t >= after
    m[:k] = m[-k:] = False
    return float(np.sqrt(np.mean((e - smooth)[m] ** 2)))


def discrete_rule_section() -> dict:
    """panda-plane, the paper's law with the spec's rates: the linearised sampled map along the
    trajectory under the explicit rule and update-then-use (codegen.stability), and the force's
    high-frequency RMS sampled (both rules, the Python reference) against ideal."""
    from codegen import stability
    from codegen.model import build
    from harness.compiled.generate import sample_desired
    from harness.oracle.controllers import Controller
    spec = specmod.load("panda-plane").with_overrides(PAPER + ["trajectory.duration=5.0"])
    mdl = build(spec)
    des = sample_desired(mdl)
    checks = {ex: stability.check(mdl, des, points=40, explicit=ex) for ex in (True, False)}
    fig, ax = plt.subplots(1, 1, figsize=(9, 3.5))
    for ex, res in checks.items():
        ax.plot(res.times, res.radii, "o-", ms=3,
                label="explicit Euler (tau_k with theta_k)" if ex else "update, then use")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("spectral radius")
    ax.set_title("panda-plane, the paper's law at 1 kHz: the linearised sampled closed loop")
    ax.legend(fontsize=8)
    fig.tight_layout()
    png = IMG / "claims-discrete-rule.png"
    fig.savefig(png, dpi=90)
    plt.close(fig)
    runs = {}
    for label, sensor, explicit in (("sampled, explicit", "sampled", True),
                                    ("sampled, update then use", "sampled", False),
                                    ("ideal (continuous)", "ideal", False)):
        Controller.explicit = explicit
        try:
            res = simulate.run(spec, sensor=sensor, duration=3.0, progress=False,
                               diagnostics=False)
        finally:
            Controller.explicit = False
        runs[label] = res
    return {"checks": checks, "png": png, "runs": runs}


def long_runs(name: str, sets: list) -> dict:
    """10 s of the compiled controller, sampled at 1 kHz, on the compiled plant."""
    res = simulate.run(specmod.load(name).with_overrides(sets), sensor="sampled",
                       duration=10.0, progress=False, diagnostics=False, controller="c",
                       plant="compiled")
    return res.summary


def adaptation_section() -> dict:
    """The targets of the adaptation issue: every built-in target spec, K_fi = 0, with the
    spec's adaptation (physical, composite) and with the paper's law."""
    rows = []
    for name in TARGETS:
        for label, sets in (("paper's law (gradient, gamma_f = 0)", PAPER),
                            ("gradient + composite", ["gains.K_fi=0.0",
                                                      'controller.adaptation="gradient"']),
                            ("spec: physical + composite", ["gains.K_fi=0.0"])):
            print(f"{name}: {label}", file=sys.stderr)
            rows.append((name, label, long_runs(name, sets)))
    return {"rows": rows}


def check_section() -> list:
    """The design-time check's boundary against the boundary found by simulation."""
    base = specmod.load("panda-plane").with_overrides(
        PAPER + ['controller.scheme="le-online"', "limits.effort=1e6"])
    nominal = base.with_overrides(["plant.mass_scale=1.0", "plant.payload_mass=0.0",
                                   'controller.theta0="urdf"'])
    rows = []
    p3 = specmod.load("planar3-line").with_overrides(PAPER + ["trajectory.duration=2.0"])
    rows.append(("planar3-line ne", "gains.K_f", "spec's plant",
                 boundary.predicted_boundary(p3, "gains.K_f", 1.5, 2.5, 0.005),
                 boundary.bisect_boundary(p3, lo=1.5, hi=2.5, tol=0.01, duration=0.5,
                                          plant="compiled")))
    pred = boundary.predicted_boundary(base.with_overrides(["trajectory.duration=1.0"]),
                                       "gains.K_v", 5.0, 40.0, 0.05)
    for label, sp in (("nominal plant, theta0 = URDF", nominal), ("spec's plant", base)):
        rows.append(("panda-plane le-online", "gains.K_v", label, pred,
                     boundary.bisect_boundary(sp, lo=8.0, hi=20.0, tol=0.05, duration=1.0,
                                              key="gains.K_v", plant="compiled",
                                              diverged_only=True)))
    return rows


def main() -> int:
    IMG.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    cases = [case(name, scheme, dur) for name, dur in ROBOTS.items() for scheme in SCHEMES]
    doubling = [kf_doubling("planar3-line", s, 2.0) for s in SCHEMES]
    doubling.append(kf_doubling("panda-plane", "ne", 0.5))
    bis, sampled, sampled_png = sampled_section()
    integral = integral_section()
    beyond = {"rule": discrete_rule_section(), "adapt": adaptation_section(),
              "check": check_section()}
    write(cases, doubling, bis, sampled, sampled_png, integral, beyond,
          time.perf_counter() - t_start)
    return 0


def write(cases, doubling, bis, sampled, sampled_png, integral, beyond, wall) -> None:
    L = []
    add = L.append
    add("# The paper's claims, measured")
    add("")
    add("Generated by `harness/studies/claims.py` (`make paper-claims`); do not edit by hand. "
        f"Wall time of the generation: {wall / 60:.1f} min.")
    add("")
    add("Every number below is measured with the reference controllers "
        "(`harness/controllers.py`) on the reference plant (`harness/plant.py`, reduced "
        "formulation) in the ideal sensor mode (continuous time, the force loop solved "
        "exactly) unless the section says *sampled*.")
    add("")
    add("## Set-up")
    add("")
    add("- Specs: the built-in `planar3-line` (n = 3, m = 2) and `panda-plane` (n = 7, m = 6), "
        "split estimates (the paper's theta1, theta2).")
    add("- Wrong model: initial estimates 50 % of the URDF values (`controller.theta0 = 0.5`); "
        "true link masses and inertias x 1.2 (`plant.mass_scale`) plus a payload at the "
        "contact point (0.5 kg planar3, 1 kg Panda).")
    add(f"- Start: {OFFSET} rad off the desired trajectory in every q2 joint, at rest.")
    gain_keys = ("k_r", "K_p", "K_v", "K_f", "sigma", "mu")
    for name in ROBOTS:
        sp = specmod.load(name)
        add(f"- Gains of `{name}` (its spec): " + ", ".join(
            f"{k} = {sp['gains.' + k]}" for k in gain_keys) + ".")
    add("- Overrides for these runs: `" + "`, `".join(GAINS) + "` (adaptation rates 10 and "
        "50, faster than the specs' so convergence shows within seconds; NE gets the faster "
        "rate because its s-dynamics Mbar (ds/dt + mu s) = omega^T theta~ have no K_v, so the "
        "same prediction error leaves a larger tracking error).")
    add("- Durations: " + ", ".join(f"{k} {v:g} s" for k, v in ROBOTS.items()) + ".")
    add("- RMS values are over the first and the last second of the run, of the Euclidean "
        "norm over joints of q - q_d (rad, all n joints, q1d = Omega(q2d)), dq - dq_d, "
        "f - f_d (N) and the prediction error omega^T theta~ (N m).")
    add("")
    add("## Thm 3.1 (1a), (2a), (2b), (3b); Cor 3.2 (le-desired); Thm 4.2 (ne)")
    add("")
    add("| spec | scheme | pos. RMS first s | last s | decay | vel. decay | "
        "pred. RMS first s | last s | force RMS first s | last s | max torque | "
        "max abs(phi) |")
    add("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for c in cases:
        s = c["res"].summary
        add(f"| {c['name']} | {c['scheme']} | {fmt(s['position_error_rms_first_s'])} | "
            f"{fmt(s['position_error_rms_last_s'])} | {fmt(s['position_decay'])}x | "
            f"{fmt(s['velocity_decay'])}x | {fmt(s['prediction_error_rms_first_s'])} | "
            f"{fmt(s['prediction_error_rms_last_s'])} | {fmt(s['force_error_rms_first_s'])} | "
            f"{fmt(s['force_error_rms_last_s'])} | {fmt(s['torque_max'])} | "
            f"{fmt(s['constraint_residual_max'])} |")
    add("")
    ok = [c for c in cases if (c["res"].summary["position_decay"] or 0) >= 100]
    add(f"The 100x decay of the position error holds in {len(ok)} of {len(cases)} runs "
        "(the decay column). What limits it: after the first second the tracking error sits "
        "at a floor set by the parameter directions the trajectory excites only weakly "
        "(the prediction error stops falling); the floor moves with the trajectory's "
        "content, so a longer run does not push it down much.")
    add("")
    add("**Force error (1b), (3b).** The force error hardly moves during the runs. "
        "The reason is structural, not numerical: the adaptation laws (3.8), (3.11), (C2) are "
        "driven by the motion error s only, and K_f (lambda - lambda_d) = omega1^T theta1~ "
        "(the rows dep of the model error). Parameter directions whose effect is carried by "
        "the surface (the weight of the links and of the payload along the normal) do not "
        "reach the reduced motion, so s never sees them, and with split estimates any error "
        "in E^T omega1^T theta1~ can be compensated by theta2 in the motion without fixing "
        "omega1^T theta1~. (3b) therefore needs persistent excitation of the full 2p-dimensional "
        "omega, which a joint-space sinusoid trajectory on a constraint gives only weakly; "
        "in these runs the force error converges to K_f^{-1} omega1^T theta1~, bounded as (1b) "
        "says, not to zero.")
    add("")
    add("### Identifiable parameter errors (3a)")
    add("")
    add("theta~ = theta^ - theta (2p numbers, split) projected on the row space of the "
        "adaptation regressor omega^T (m x 2p a sample: [E^T omega1^T, omega2^T]) stacked over "
        "the run (every 5th recorded sample): those are the combinations the motion can "
        "identify. Ranks at two thresholds on the singular values (relative to the largest).")
    add("")
    add(f"| spec | scheme | P | abs(theta~) start | end | rank ({RANK_TOL[0]:g}) | proj. start "
        f"| end | rank ({RANK_TOL[1]:g}) | proj. start | end |")
    add("|---|---|---|---|---|---|---|---|---|---|---|")
    for c in cases:
        i = c["ident"]
        a, b = i[RANK_TOL[0]], i[RANK_TOL[1]]
        add(f"| {c['name']} | {c['scheme']} | {i['P']} | {fmt(i['full'][0])} | "
            f"{fmt(i['full'][1])} | {a[0]} | {fmt(a[1])} | {fmt(a[2])} | {b[0]} | "
            f"{fmt(b[1])} | {fmt(b[2])} |")
    add("")
    falls = [c["res"].summary["prediction_error_rms_first_s"]
             / c["res"].summary["prediction_error_rms_last_s"] for c in cases]
    shrink = [f"{c['name']} {c['scheme']}" for c in cases
              if c["ident"][RANK_TOL[0]][2] < 0.5 * c["ident"][RANK_TOL[0]][1]]
    add("Measured: the strongly excited combinations (singular value above "
        f"{RANK_TOL[0]:g} of the largest) shrink by at least half in "
        f"{len(shrink)} of {len(cases)} runs" + (f" ({', '.join(shrink)})" if shrink else "")
        + ". The prediction error (the table above) falls by far more than these projections "
        f"(by {min(falls):.0f}x to {max(falls):.0f}x): what the adaptation removes is the error along the directions the "
        "trajectory excites at each instant, which the time-averaged subspace of the stacked "
        "regressor does not single out. The full parameter error does not go to "
        "zero (and under the NE law's faster rate it grows in unexcited directions): without "
        "persistent excitation of all 2p directions the theory promises only omega^T theta~ -> 0.")
    add("")
    add("### Plots")
    add("")
    for c in cases:
        add(f"![{c['name']} {c['scheme']}](img/{c['png']})")
        add("")
    add("## Thm 3.1 (1b): the force error scales with 1/K_f, the motion does not change")
    add("")
    add("Ideal sensor, K_f = 1 and K_f = 2, no initial offset, everything else as above.")
    add("")
    add("| spec | scheme | duration | RMS force error K_f = 1 | K_f = 2 | ratio | "
        "max abs(q diff) | max abs(dq diff) |")
    add("|---|---|---|---|---|---|---|---|")
    for d in doubling:
        add(f"| {d['name']} | {d['scheme']} | {d['duration']:g} s | {fmt(d['e1'], 5)} | "
            f"{fmt(d['e2'], 5)} | {fmt(d['e1'] / d['e2'], 5)} | {fmt(d['dq'])} | "
            f"{fmt(d['ddq'])} |")
    add("")
    add("Why it is exact: kappa enters the torque as A^T kappa and X^T A^T = 0, so the reduced "
        "motion (2.12) never sees it; the force equation (2.9) then gives K_f (lambda - "
        "lambda_d) = omega1^T theta1~ with a right-hand side that does not depend on K_f.")
    add("")
    add("## Beyond the paper: the sampled force loop")
    add("")
    add("**Analysis** (harness/analysis.py). With the force measured at the sample instant, "
        "the force produced during period k is the one the torque tau_k makes, and kappa does "
        "not move the motion, so with e = lambda - lambda_d and the slowly varying "
        "u = omega1^T theta1~:")
    add("")
    add("    e_{k+1} = (I - K_f) e_k + u_k                  (no extra delay)")
    add("    e_{k+1} = (I - K_f) e_{k-d} + u_k              (d samples of extra delay)")
    add("")
    add("The loop is stable iff every eigenvalue of I - K_f is inside the unit circle: "
        "**0 < K_f < 2** for a scalar (or per constraint, diagonal) gain. The roots of "
        "z^{d+1} = 1 - K_f have modulus abs(1 - K_f)^{1/(d+1)}, so extra delay does not move "
        "the boundary; it slows the decay. K_f = 1 is deadbeat (kappa = -lambda_d does not use "
        "the measurement: bias and noise do not enter). The fixed point is "
        "e = K_f^{-1} u - (I - K_f^{-1}) b for a sensor bias b. Noise of std s gives a "
        "stationary error std abs(1 - K_f) s / sqrt(1 - (1 - K_f)^2), unbounded as K_f -> 2.")
    add("")
    add("| K_f | spectral radius d = 0 | d = 1 | d = 2 |")
    add("|---|---|---|---|")
    for K in (0.5, 1.0, 1.5, 1.9, 2.0, 2.1):
        add(f"| {K} | " + " | ".join(fmt(analysis.spectral_radius(np.array([[K]]), d), 4)
                                     for d in (0, 1, 2)) + " |")
    add("")
    add("**Simulation.** Bisection on K_f with 0.5 s closed-loop runs, sampled sensor at 1 kHz "
        "(one RK4 substep), the specs' own gains (ne law) with K_fi = 0 (with the fast "
        "adaptation of the sections above, sigma_j = 0.02, the *motion* loop of planar3 "
        "already diverges at 1 kHz under the discrete rule, whatever K_f); a run counts as "
        "unstable when it diverges or the "
        "sample-to-sample change of the force error grows from the start to the end of the run "
        "(`boundary.loop_grows`).")
    add("")
    add("| spec | extra delay | largest stable K_f found | smallest unstable | runs |")
    add("|---|---|---|---|---|")
    for name, d, out in bis:
        add(f"| {name} | {d} | {fmt(out['K_f_stable'], 4)} | {fmt(out['K_f_unstable'], 4)} | "
            f"{len(out['runs'])} |")
    add("")
    add("| K_f (planar3, sampled) | force RMS over the 0.5 s run | diverged |")
    add("|---|---|---|")
    for K, s in sampled:
        add(f"| {K} | {fmt(s['force_error_rms_last_s'])} | {fmt(s['diverged'])}"
            + (f" at {s['diverged_at']:.3f} s ({s['diverged_quantity']})" if s["diverged"]
               else "") + " |")
    add("")
    add(f"![sampled force loop](img/{sampled_png.name})")
    add("")
    add("`ahc simulate --sensor sampled` warns when the spec's K_f is outside (0, 2) or its "
        "spectral radius exceeds 0.95 (`analysis.check_gains`).")
    add("")
    add("## Beyond the paper: integral force action (gains.K_fi)")
    add("")
    add("The force error of the paper's law is K_f^{-1} omega1^T theta1~, and the adaptation "
        "cannot remove it (above); in a sampled loop K_f < 2 bounds how far K_f can shrink it. "
        "`gains.K_fi` adds K_fi z to kappa, z the integral of lambda - lambda_d (explicit Euler "
        "at the control rate, like theta; zero at init; committed only on a successful step). "
        "kappa still never reaches the reduced motion, so the motion is unchanged (to O(dt) in "
        "the sampled loop, where tau is held while q moves), and the sampled loop "
        "e_{k+1} = (I - K_f) e_k - K_fi z_k + u_k, z_{k+1} = z_k + dt e_k rejects a constant "
        "u; at K_f = 1 it is stable iff dt K_fi < 1 (free of oscillation for dt K_fi <= 1/4). "
        "The built-in panda-plane spec uses K_fi = 50 (dt K_fi = 0.05); 0 is the paper's law.")
    add("")
    add("| spec | duration | K_fi | force RMS first s (N) | last s (N) | pos. RMS last s (rad) "
        "| max torque (N m) |")
    add("|---|---|---|---|---|---|---|")
    for name, dur, K, s in integral:
        add(f"| {name} | {dur:g} s | {K:g} | {fmt(s['force_error_rms_first_s'])} | "
            f"{fmt(s['force_error_rms_last_s'])} | {fmt(s['position_error_rms_last_s'])} | "
            f"{fmt(s['torque_max'])} |")
    add("")
    write_beyond(add, beyond)
    (DOCS / "paper-claims.md").write_text("\n".join(L))
    print(f"wrote {DOCS / 'paper-claims.md'}")


def write_beyond(add, b: dict) -> None:
    """The sections of the adaptation and safety-envelope issues."""
    rule = b["rule"]
    ex, ut = rule["checks"][True], rule["checks"][False]
    add("## Beyond the paper: the discrete adaptation rule")
    add("")
    add("The adaptation vector g_k (omega s) depends on the measured state only, not on the "
        "estimates, so the step can compute theta_{k+1} first and build tau_k with it "
        "(\"update, then use\", THEORY 10) at no cost. For the fast exchange between s and "
        "theta~ it behaves like symplectic Euler, stable for omega dt < 2, where the explicit "
        "rule (tau_k with theta_k) needs omega dt < 2 zeta. The generated step and the "
        "reference use update-then-use for every scheme and both adaptation modes.")
    add("")
    add("**The linearised sampled loop** (`codegen/stability.py`, the design-time check of "
        "`ahc generate-c`): the generated step itself and the nominal plant held over the "
        "period, at 40 points of panda-plane's trajectory and where its inertia is least "
        "well conditioned (paper's law, spec rates "
        "sigma_j = 0.05, 1 kHz):")
    add("")
    add("| rule | spectral radius, smallest over the points | largest | its mode |")
    add("|---|---|---|---|")
    for label, r in (("explicit Euler", ex), ("update, then use", ut)):
        add(f"| {label} | {fmt(float(np.min(r.radii)), 4)} | {fmt(r.radius, 4)} | "
            f"{r.mode}, {r.frequency:.0f} Hz |")
    add("")
    add(f"![discrete rule](img/{rule['png'].name})")
    add("")
    add("**The force's high-frequency content** (panda-plane, 3 s, the Python reference, the "
        "force error minus its 20 ms moving average, RMS after 0.5 s):")
    add("")
    add("| run | HF force RMS (N) | force RMS last s (N) | pos. RMS last s (rad) |")
    add("|---|---|---|---|")
    for label, res in rule["runs"].items():
        s = res.summary
        add(f"| {label} | {fmt(hf_rms(res))} | {fmt(s['force_error_rms_last_s'])} | "
            f"{fmt(s['position_error_rms_last_s'])} |")
    add("")
    add("## Beyond the paper: physically consistent estimates and composite force learning")
    add("")
    add("**Physical estimates** (`controller.adaptation = \"physical\"`, the built-in "
        "examples; `codegen/adaptation.py`). A link's 10 parameters are a real body iff its "
        "pseudo-inertia J = [[tr(I)/2 1 - I, h], [h^T, m]] is positive definite (Wensing, "
        "Kim & Slotine 2017). The update keeps J - floor e4 e4^T so with: (1) a constant gain "
        "per link, the paper's rate where the body is thick, slowed along the directions in "
        "which it is thin (the Hessian of -log det J at theta0: the metric of Lee, Wensing & "
        "Park's natural adaptation, frozen), which keeps the paper's Lyapunov proof; (2) the "
        "smooth parameter projection of Ioannou & Sun and Lavretsky & Gibson onto a log-det "
        "sublevel set inside the physical set, which slides the estimate along the boundary; "
        "(3) an LDL^T certificate that refuses a link's step if it would leave the set anyway. "
        "The log-det natural adaptation itself was tried first and dropped: its gain grows "
        "with the estimate (J (x) J), and matched to the paper's rate it tracked planar3 20x "
        "worse and diverged sampled.")
    add("")
    add("**Composite force learning** (`gains.gamma_f`, `codegen/composite.py`). Rows dep of "
        "A^T are the identity, so rows dep of the dynamics read [M ddq + C dq + G]_dep = "
        "tau1 + lambda: a measurement of the model every sample. With the Christoffel C, "
        "M ddq + C dq = d/dt(M dq) - C^T dq, and both Y_P theta = [M dq]_dep and "
        "Y_R theta = [G - C^T dq]_dep are linear in theta and need no acceleration. Filtered "
        "by H = a/(s + a): eps = W1 theta^ - H[tau1 + lambda], W1 = a (Y_P - H[Y_P]) + "
        "H[Y_R], and eps = W1 theta~ after the filter's transient. The law adds "
        "gamma_f W1^T eps to the adaptation vector of theta1 (shared: theta). "
        "Lyapunov: with V = 1/2 s^T Mbar s + 1/2 q2~^T K_p q2~ + 1/2 theta~^T R^{-1} theta~ "
        "(R the adaptation gain), the paper's V_dot <= -s^T K s gains the term "
        "theta~^T R^{-1} (-R gamma_f W1^T W1 theta~) = -gamma_f |W1 theta~|^2 <= 0: the "
        "model error of the force equation goes to zero without persistent excitation of the "
        "motion, and with it the force error (which differs from -eps by terms in s and ds/dt). "
        "Discrete bound: the sampled term alone maps theta~ to (I - dt gamma_f R W1^T W1) "
        "theta~, which diverges unless dt gamma_f lambda_max(W1 R W1^T) < 2 and is well "
        "behaved below 1; `ahc simulate` warns outside (`analysis.composite_warning`, W1 "
        "estimated along the desired trajectory) and the built-in specs sit at about 0.4.")
    add("")
    add("**Measured** (10 s, the compiled controller, sampled at 1 kHz, on the compiled plant; "
        "K_fi = 0; `model_force_error_rms`: the RMS over the whole desired trajectory of the "
        "force the final estimate mispredicts in the force equation, against the true plant):")
    add("")
    add("| spec | adaptation | force RMS last s (N) | mispredicted force (N) | "
        "non-physical fraction | pos. RMS last s (rad) | abs(theta) first | last |")
    add("|---|---|---|---|---|---|---|---|")
    for name, label, s in b["adapt"]["rows"]:
        add(f"| {name} | {label} | {fmt(s['force_error_rms_last_s'])} | "
            f"{fmt(s['model_force_error_rms'])} | {fmt(s['nonphysical_fraction'])} | "
            f"{fmt(s['position_error_rms_last_s'])} | {fmt(s['theta_norm_first'])} | "
            f"{fmt(s['theta_norm_last'])} |")
    add("")
    add("## Beyond the paper: the design-time stability check, against simulation")
    add("")
    add("`ahc generate-c` refuses gains whose linearised sampled loop has a spectral radius "
        ">= 1 (`--allow-unstable` overrides). The boundary it predicts, by bisection of the "
        "check's radius, against the boundary found by bisection of closed-loop runs (compiled "
        "plant; the K_v runs without torque saturation, which would turn the divergence into a "
        "bounded limit cycle; a K_v run counts as unstable when it diverges within 1 s):")
    add("")
    add("| spec | gain | simulated plant | predicted boundary | largest stable found | "
        "smallest unstable |")
    add("|---|---|---|---|---|---|")
    for spec, gain, label, pred, out in b["check"]:
        add(f"| {spec} | {gain} | {label} | {fmt(pred, 4)} | {fmt(out['K_f_stable'], 4)} | "
            f"{fmt(out['K_f_unstable'], 4)} |")
    add("")
    add("The check linearises at the nominal model (the URDF's inertia, estimates at the "
        "URDF values). On the nominal plant the K_v boundary agrees within the runs' "
        "resolution (a loop just past the boundary grows too slowly to diverge in 1 s); the "
        "spec's plant (masses x 1.2 and a 1 kg payload) is heavier, so the sampled motion loop "
        "dt eig(Mbar^-1 K_v) < 2 holds to a larger K_v, as it should: the check is conservative "
        "for a heavier robot and optimistic for a lighter one.")
    add("")


if __name__ == "__main__":
    sys.exit(main())
