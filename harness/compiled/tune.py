"""`ahc tune SPEC -o TUNED.toml`: gains for a spec's robot, rate and task, chosen so that the
design-time check of the sampled closed loop (codegen.stability) passes with margin; written as
the spec with its [gains] replaced, each gain with the reason it was chosen.

The rules, at the spec's rate 1/dt and with the URDF's reduced inertia Mbar(q) on the desired
trajectory (diagonal shaping: a light wrist gets a small gain, a heavy shoulder a large one):
- the sliding variable's loop: rate w_v = V_DT / dt (dt w_v = 0.1). LE: K_v,i proportional to
  m_i = 1 / [Mbar^-1]_ii, joint i's effective inertia, its smallest on the trajectory, scaled
  so that the largest dt eig(Mbar^-1 K_v) on the trajectory is EIG_DT (0.2) x w_v / (V_DT /
  dt), well below the sampled motion loop's limit of 2 (this shape bounds the eigenvalues by
  m w_v whatever the coupling; Mbar_ii, used before, put them at 28 w_v on panda-plane);
  NE: mu = w_v, the NE law's own inertia-shaped damping;
- the position error: k_r = w_v / 10, K_p,i = k_r^2 m_i (LE); le-desired, whose torque takes
  gravity at q_d, also K_p,i >= GRAVITY_MARGIN x joint i's gravity stiffness (the row sums of
  |X^T dG/dq X|: the Sadegh-Horowitz condition of THEORY 6);
- the adaptation: link j's rate such that its exchange with s, the eigenvalues of
  Mbar^-1 X^T Y_j Y_j^T X rate_j, stays at A_DT^2 / (n dt^2) (together dt w_a ~ A_DT): the
  wrist mode of the adaptation issue was this exchange at dt w_a = 0.6; a link the motion
  does not excite (its exchange rounding, below EX_ROUNDING of the largest) gets the fastest
  excited link's rate instead of one that divides by rounding;
- the composite force learning: gamma_f with dt gamma_f |W1|^2_R = COMPOSITE (0.4; the sampled
  update diverges at 2);
- the force loop: K_f = 1 (deadbeat in the sampled loop, THEORY 9); K_fi kept from the spec
  within dt K_fi <= 0.1 (the integral loop is stable below 1 and does not oscillate below 1/4),
  or dt K_fi = 0.05 where the spec has none.
Then the check runs; while its spectral radius is >= 1 - MARGIN for an oscillating mode, or
>= 1 at all, w_v and w_a shrink by SHRINK and the gains are chosen again.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from codegen import spec as spec_mod
from codegen import limits, stability
from codegen.errors import SpecError
from codegen.model import build
from harness.oracle.plant import HOLDING_WARN, Plant, holding_share
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory
from harness.oracle import analysis

from .generate import reference_of, sample_desired

V_DT = 0.1             # dt w_v
EIG_DT = 0.2           # LE: the largest dt eig(Mbar^-1 K_v) on the trajectory
A_DT = 0.3             # dt w_a, the adaptation's exchange with s, all links together
COMPOSITE = 0.4        # dt gamma_f |W1|^2_R
K_FI_DT = 0.1          # the largest dt K_fi kept
K_FI_DEFAULT_DT = 0.05  # dt K_fi where the spec has none (the built-in examples' 50 1/s at 1 kHz)
MARGIN = 0.01          # an oscillating mode must stay below 1 - MARGIN
SHRINK = 0.7
TRIES = 6
POINTS = 8             # trajectory points for the inertia and regressor scales
FD_STEP = 1e-6         # rad, central differences of the gravity torque
GRAVITY_MARGIN = 2.0   # le-desired: K_p,i >= this x joint i's gravity stiffness
EX_ROUNDING = 1e-9     # a link's exchange below this x the largest is rounding, not excitation


def _scales(ref: Reference, traj: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                             float]:
    """(each joint's effective inertia 1 / [Mbar^-1]_ii (m,), the smallest over POINTS samples
    of the desired trajectory; per-link exchange lambda_max(Mbar^-1 X^T Y_j Y_j^T X) (n,), the
    largest, regressor at the desired motion; lam = the largest eig(Mbar^-1 diag(m_i)) there;
    the gravity stiffness each joint must overcome, the row sums of |X^T dG/dq X| (m,), the
    largest: le-desired's torque takes gravity at q_d, so K_p has to hold the rest). With
    K_v,i = w_v / [Mbar^-1]_ii, Mbar^-1 K_v is similar to a symmetric matrix whose diagonal is
    w_v: its eigenvalues lie in (0, m w_v] whatever the coupling (tests/test_tune.py). Mbar_ii
    (the joint's inertia with the others locked) is larger, and on a coupled arm K_v = w_v Mbar_ii
    put dt eig(Mbar^-1 K_v) far above dt w_v."""
    n, m = ref.n, ref.m
    mbar = np.full(m, np.inf)
    ex = np.zeros(n)
    kg = np.zeros(m)
    Ms = []
    for t in np.linspace(0.0, traj.duration, POINTS):
        d = traj.desired(t)
        q, dq, ddq = d["q"], d["dq"], d["ddq"]
        X = ref.X(q)
        Mbar = X.T @ ref.M(q) @ X
        Ms.append(Mbar)
        Mi = np.linalg.inv(Mbar)
        mbar = np.minimum(mbar, 1.0 / np.diag(Mi))
        dG = np.array([(ref.G(q + h) - ref.G(q - h)) / (2 * FD_STEP)
                       for h in FD_STEP * np.eye(n)]).T          # dG/dq, column by column
        kg = np.maximum(kg, np.abs(X.T @ dG @ X).sum(axis=1))
        Y = ref.regressor(q, dq, dq, ddq)
        for j in range(n):
            W = X.T @ Y[:, 10 * j:10 * j + 10]
            ex[j] = max(ex[j], float(np.max(np.abs(np.linalg.eigvals(Mi @ W @ W.T)))))
    lam = max(float(np.max(np.linalg.eigvals(np.linalg.solve(M, np.diag(mbar))).real))
              for M in Ms)
    return mbar, ex, kg, lam


def _excited_floor(ex: np.ndarray) -> float:
    """The smallest exchange of a link the motion excites (above EX_ROUNDING x the largest). A
    link below it (solo12's hip abduction when a line holds the leg in its plane: 1e-17 of the
    knee's) is seen only through rounding; at the rate its own exchange gives (3e16 there) the
    update amplified rounding into O(1) steps, and the composite gain it set was 1e-16."""
    excited = ex[ex > EX_ROUNDING * float(np.max(ex, initial=0.0))]
    return float(excited.min()) if excited.size else 1e-12


def choose(spec, w_v: float, w_a: float, mbar: np.ndarray, ex: np.ndarray,
           kg: np.ndarray | None = None, lam: float = 1.0) -> tuple[dict, dict]:
    """(gains, reasons): the [gains] table for the rates w_v, w_a (module docstring)."""
    dt = 1.0 / spec["controller.rate"]
    n = ex.size
    k_r = w_v / 10.0
    g, why = {}, {}
    g["k_r"] = _r(k_r)
    why["k_r"] = f"w_v / 10: the position error decays 10x slower than s (w_v = {w_v:.4g} 1/s)"
    if spec["controller.scheme"] == "ne":
        g["mu"] = _r(w_v)
        why["mu"] = f"w_v = {w_v / spec['controller.rate']:.3g} / dt: the NE law's damping"
    else:
        g["K_v"] = [_r(w_v * (EIG_DT / V_DT) / lam * x) for x in mbar]
        why["K_v"] = (f"shaped by 1 / [Mbar^-1]_ii, the largest dt eig(Mbar^-1 K_v) on the "
                      f"trajectory {EIG_DT * w_v * dt / V_DT:.3g} (the sampled loop diverges "
                      f"at 2)")
        g["K_p"] = [_r(k_r ** 2 * x) for x in mbar]
        why["K_p"] = "k_r^2 / [Mbar^-1]_ii"
        if spec["controller.scheme"] == "le-desired" and kg is not None:
            g["K_p"] = [_r(max(p, GRAVITY_MARGIN * k)) for p, k in zip(g["K_p"], kg)]
            why["K_p"] += (f", at least {GRAVITY_MARGIN:g} x the gravity stiffness (le-desired "
                           f"takes gravity at q_d: the Sadegh-Horowitz condition)")
    floor = _excited_floor(ex)
    rates = (w_a ** 2 / n) / np.maximum(ex, floor)
    key = "sigma_j" if spec["controller.scheme"] == "ne" else "Gamma"
    g[key] = [_r(1.0 / x) for x in rates]
    why[key] = (f"one a link: its exchange with s at (dt w_a)^2 / n, dt w_a = {w_a * dt:.3g} "
                f"(the adaptation's wrist mode diverged at dt w_a = 0.6 with explicit Euler)")
    if np.any(ex < floor):
        why[key] += ("; links the motion does not excite (exchange at rounding level) at the "
                     "fastest excited link's rate")
    g["K_f"] = 1.0
    why["K_f"] = "deadbeat in the sampled force loop (stable for 0 < K_f < 2)"
    K_fi = float(np.max(spec.vector("gains.K_fi", len(spec.surfaces))))
    if K_fi > 0:
        g["K_fi"] = _r(min(K_fi, K_FI_DT / dt))
        why["K_fi"] = (f"the spec's, at most {K_FI_DT:g} / dt (stable below 1 / dt, smooth "
                       f"below 0.25 / dt)")
    else:
        g["K_fi"] = _r(K_FI_DEFAULT_DT / dt)
        why["K_fi"] = (f"{K_FI_DEFAULT_DT:g} / dt: the spec has none (the paper's law), and "
                       f"without it what the model cannot explain (unmodelled friction, a "
                       f"model still learning) stays as force error (not a force sensor's own "
                       f"bias: the loop holds the measured force); 0 switches it off")
    return g, why


def _r(x: float) -> float:
    """Four significant digits: gains are not precise quantities."""
    return float(f"{x:.4g}")


def with_gains(spec, gains: dict):
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in spec.raw.items()}
    raw["gains"] = dict(raw.get("gains", {}), **gains)
    out = spec_mod.parse(raw, text=to_toml(raw), source=spec.source)
    out.extra.update(spec.extra)
    return out


def tune(spec, progress=print) -> tuple[object, dict, stability.Result]:
    """(tuned spec, reasons, the check's result)."""
    model = build(spec)
    ref = reference_of(model)
    traj = Trajectory(spec, ref)
    mbar, ex, kg, lam = _scales(ref, traj)
    rate = spec["controller.rate"]
    w_v, w_a = V_DT * rate, A_DT * rate
    radii = []
    for attempt in range(TRIES):
        gains, why = choose(spec, w_v, w_a, mbar, ex, kg, lam)
        # the composite force learning, scaled to these adaptation rates
        b = analysis.composite_number(with_gains(spec, dict(gains, gamma_f=1.0)))
        gains["gamma_f"] = _r(COMPOSITE / b) if b > 0 else 0.0
        why["gamma_f"] = (f"dt gamma_f |W1|^2_R = {COMPOSITE:g} (the sampled composite update "
                          f"diverges at 2)")
        cand = with_gains(spec, gains)
        mdl = build(cand)
        res = stability.check(mdl, sample_desired(mdl))
        progress(f"  try {attempt + 1}: dt w_v = {w_v / rate:.3g}, dt w_a = {w_a / rate:.3g}: "
                 f"{res.line()}")
        if res.radius < 1.0 and not (res.frequency > stability.OSCILLATING_HZ
                                      and res.radius >= 1.0 - MARGIN):
            return cand, why, res
        radii.append(res.radius)
        w_v, w_a = SHRINK * w_v, SHRINK * w_a
    if radii[-1] >= radii[0]:
        # a mode the gains do not set: the arm or the task (pr2's arm that cannot hold itself,
        # human.urdf's shoulder near gimbal lock), which neither smaller gains nor a faster rate
        # remove
        hint = (f"smaller gains did not help (radius {radii[0]:.6f} -> {radii[-1]:.6f}), so "
                f"the gains do not set that mode: look at the arm and the task near t = "
                f"{res.t:.3f} s (a configuration close to a singularity, an effort the arm "
                f"cannot give)")
    else:
        hint = "raise controller.rate"
    raise SpecError(f"no gains found that keep the sampled loop stable at "
                    f"{rate:g} Hz after {TRIES} tries ({res.line()}); {hint}")


# --- TOML out ---------------------------------------------------------------------------------

def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) and math.isfinite(v) else repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def to_toml(raw: dict, comments: dict | None = None) -> str:
    """A spec as TOML (tables for sections, [[constraint]] for several), with a comment line
    before the keys of `comments` ({"gains.K_v": "why"})."""
    comments = comments or {}
    lines = [f"{k} = {_value(v)}" for k, v in raw.items() if not isinstance(v, (dict, list))
             or (isinstance(v, list) and k != "constraint")]
    for sec, tbl in raw.items():
        if sec == "constraint":
            for c in (tbl if isinstance(tbl, list) else [tbl]):
                head = "[[constraint]]" if isinstance(tbl, list) else "[constraint]"
                lines += ["", head] + [f"{k} = {_value(v)}" for k, v in c.items()]
        elif isinstance(tbl, dict):
            lines += ["", f"[{sec}]"]
            for k, v in tbl.items():
                if f"{sec}.{k}" in comments:
                    lines.append(f"# {comments[f'{sec}.{k}']}")
                lines.append(f"{k} = {_value(v)}")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="a spec file or a built-in example name")
    p.add_argument("-o", "--output", required=True, metavar="TUNED.toml",
                   help="the tuned spec to write (the same spec, its [gains] replaced)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one spec field before tuning (e.g. controller.rate=2000.0)")


def command(args) -> int:
    out = Path(args.output)
    if out.suffix != ".toml":
        raise SpecError(f"-o {args.output!r}: the tuned spec is a .toml file")
    if not out.parent.is_dir():
        raise SpecError(f"-o {args.output!r}: {str(out.parent)!r} is not a directory")
    spec = spec_mod.load(args.spec).with_overrides(args.set)
    print(f"tuning {spec.name} at {spec['controller.rate']:g} Hz ({spec['controller.scheme']})")
    plant = Plant.from_spec(spec)
    share, joint = holding_share(plant.ref_true, np.asarray(spec["robot.nominal_q"], float),
                                 np.full(plant.r, limits.desired_force_range(spec)[1]))
    if share > HOLDING_WARN:     # no gain makes up for a motor that cannot hold the arm
        print(f"ahc tune: warning: holding the arm still at robot.nominal_q, pressing with the "
              f"largest desired force, takes {share:.0%} of joint {joint}'s URDF effort limit "
              f"with the spec's plant masses (plant.mass_scale, plant.payload_mass); the torque "
              f"will saturate", file=sys.stderr)
    tuned, why, res = tune(spec)
    gains = tuned.raw["gains"]
    for k, v in gains.items():
        print(f"  gains.{k} = {_value(v)}: {why.get(k, 'from the spec')}")
    print(f"  {res.line()}")
    text = (f"# Tuned by `ahc tune` from {spec.source}: the gains below, each with the reason it "
            f"was chosen;\n# the design-time check: {res.line()}.\n"
            + to_toml(tuned.raw, {f"gains.{k}": v for k, v in why.items()}))
    out.write_text(text)
    print(f"wrote {out}")
    return 0
