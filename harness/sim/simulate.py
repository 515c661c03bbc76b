"""Closed-loop simulation of a reference controller (or the compiled C one) on the reference
plant: `ahc simulate SPEC`.

Two sensor modes (harness.oracle.plant.Sensor), both closed by harness.oracle.loop:
- ideal: continuous time. The state [plant state; theta; z] is integrated by scipy's solve_ivp
  (BDF: the K_v / Mbar mode is stiff; rtol = atol = 1e-8 by default); the controller is
  evaluated continuously and the algebraic force loop is solved exactly (`ideal_loop`).
- sampled: zero-order hold at the control rate (`sampled_ticks`), sim.substeps RK4 steps a
  period. Before t = 0 the torque is the ideal-loop torque at t = 0 (the robot is already
  pressing with the force the controller would ask for).

Plants (--plant): the reference plant (harness.oracle.plant, the rigid bilateral constraint the
laws assume), or MuJoCo (harness.sim.mujoco_plant: one-sided compliant contact with friction,
sampled mode only), both driven by the same sampled_ticks.

The run starts on the desired trajectory at rest (q = q_d(0), dq = 0): the errors come from the
wrong initial estimates and the payload (plus an optional initial offset q2_offset).

Divergence: a non-finite value, or a state, torque, force or estimate above DIVERGENCE_BOUNDS,
stops the run; the summary says when and in which quantity, and what was recorded is kept.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from threadpoolctl import threadpool_limits

from codegen.errors import SpecError
from codegen.spec import Spec, load
from harness.oracle.controllers import make_controller
from harness.oracle.loop import ideal_loop, sampled_ticks
from harness.oracle.plant import Plant, Sensor
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory, check_trajectory

from . import analysis

# quantity -> largest sane magnitude (rad, rad/s, N m, N, estimate units, m)
DIVERGENCE_BOUNDS = {"q": 1e2, "dq": 1e3, "tau": 1e5, "force": 1e6, "theta": 1e8,
                     "constraint": 1e-1}
IDEAL_RECORD_RATE = 200.0       # Hz, samples kept from an ideal-mode run
IDEAL_CHUNK = 1.0               # s, the ideal mode integrates (and checks) chunk by chunk
MAX_STEP = 0.01                 # s, keeps trial stages near the solution (Omega's warm start)
METHOD = "BDF"


@dataclass
class Result:
    """Time series of a run (N samples) and its summary."""
    t: np.ndarray              # (N,)
    q: np.ndarray              # (N, n)
    dq: np.ndarray             # (N, n)
    q_d: np.ndarray            # (N, n) desired, q1d = Omega(q2d)
    dq_d: np.ndarray           # (N, n)
    q2d: np.ndarray            # (N, m)
    tau: np.ndarray            # (N, n) applied torque
    f: np.ndarray              # (N, r) true contact force, N
    f_d: np.ndarray            # (N, r) desired force, N
    theta: np.ndarray          # (N, 2p | p) estimates
    prediction: np.ndarray     # (N, m) omega^T theta~
    phi: np.ndarray            # (N, r) constraint residual, m
    theta_true: np.ndarray     # (p,)
    summary: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)   # plant-specific series (N, k), e.g. MuJoCo's contact


class Diverged(Exception):
    def __init__(self, t: float, quantity: str, value: float):
        super().__init__(f"diverged at t = {t:.4f} s: |{quantity}| = {value:.3g}")
        self.t, self.quantity, self.value = t, quantity, value


def check_bounds(t: float, **values) -> None:
    """Raise Diverged for the first non-finite or too large quantity."""
    for name, v in values.items():
        a = np.abs(np.asarray(v, float))
        worst = float(np.max(a)) if a.size else 0.0
        if not math.isfinite(worst) or worst > DIVERGENCE_BOUNDS[name]:
            raise Diverged(t, name, worst)


class Progress:
    """A plain text bar on stderr (no dependency); silent when disabled."""

    def __init__(self, total: float, enabled: bool, label: str):
        self.total, self.enabled, self.label = total, enabled, label
        self.start, self.last = time.perf_counter(), -1

    def update(self, t: float) -> None:
        if not self.enabled:
            return
        frac = min(max(t / self.total, 0.0), 1.0)
        pct = int(100 * frac)
        if pct == self.last:
            return
        self.last = pct
        bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
        sys.stderr.write(f"\r{self.label} [{bar}] {pct:3d}% t = {t:6.2f} s "
                         f"({time.perf_counter() - self.start:5.1f} s wall)")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


# --- set-up ------------------------------------------------------------------------------------

def prepare(spec: Spec, scheme: str | None = None, sensor: str | None = None,
            duration: float | None = None) -> Spec:
    """The spec with the run's choices folded in (so every check sees them)."""
    sets = []
    if scheme is not None:
        sets.append(f'controller.scheme="{scheme}"')
    if sensor is not None:
        sets.append(f'sim.sensor="{sensor}"')
    if duration is not None:
        sets.append(f"trajectory.duration={float(duration)!r}")
    return spec.with_overrides(sets) if sets else spec


class _Recorder:
    def __init__(self):
        self.rows: dict[str, list] = {}

    def add(self, **kw) -> None:
        for k, v in kw.items():
            self.rows.setdefault(k, []).append(np.array(v, dtype=float))

    def array(self, key: str, width: int) -> np.ndarray:
        rows = self.rows.get(key, [])
        return np.array(rows).reshape(len(rows), width) if rows else np.zeros((0, width))


def run(spec: Spec, scheme: str | None = None, sensor: str | None = None,
        duration: float | None = None, controller: str = "python", progress: bool = True,
        formulation: str = "reduced", q2_offset=None, record_rate: float = IDEAL_RECORD_RATE,
        rtol: float = 1e-8, atol: float = 1e-8, diagnostics: bool = True,
        c_dir: str | Path | None = None, plant: str = "reference") -> Result:
    """Simulate spec (with the given overrides) and summarise. `diagnostics` False skips the
    per-sample prediction error (faster sampled runs, e.g. the K_f bisection)."""
    # One BLAS thread: the loop solves many small systems (BDF's LU of ~150 x 150), and with
    # threads on a busy machine one LU took 300 ms instead of 0.2 ms.
    with threadpool_limits(1):
        return _run(spec, scheme, sensor, duration, controller, progress, formulation,
                    q2_offset, record_rate, rtol, atol, diagnostics, c_dir, plant)


def _run(spec, scheme, sensor, duration, controller, progress, formulation, q2_offset,
         record_rate, rtol, atol, diagnostics, c_dir, plant_kind="reference") -> Result:
    spec = prepare(spec, scheme, sensor, duration)
    T = float(spec["trajectory.duration"])
    ref = Reference.from_spec(spec)
    traj = Trajectory(spec, ref)
    check_trajectory(spec, ref, traj)
    sens = Sensor(spec)
    if plant_kind == "mujoco":
        if sens.ideal:
            raise SpecError("--plant mujoco: MuJoCo is a sampled plant; use --sensor sampled "
                            "(sim.sensor = \"sampled\")")
        from .mujoco_plant import MujocoPlant
        plant = MujocoPlant(spec, ref)
    elif plant_kind == "reference":
        plant = Plant(spec, ref.robot, ref.surfaces, ref.dep, ref.ind, formulation)
    else:
        raise SpecError(f"--plant: {plant_kind!r} is not reference or mujoco")
    ctrl_errors: tuple = ()
    if controller == "python":
        ctrl = make_controller(spec, ref, traj)
    elif controller == "c":
        if sens.ideal:
            raise SpecError("--controller c: the compiled controller is a sampled one; use "
                            "--sensor sampled (sim.sensor = \"sampled\")")
        from harness.compiled.cload import ControllerError, c_controller
        ctrl_errors = (ControllerError,)
        # a generated directory (already built, e.g. by `ahc demo`), or generate from the spec
        ctrl = c_controller(c_dir if c_dir is not None else spec, ref, traj)
    else:
        raise SpecError(f"--controller: {controller!r} is not python or c")
    # A Python twin for diagnostics (prediction error) whatever controller runs.
    diag = ctrl if controller == "python" else make_controller(spec, ref, traj)
    theta_true = plant.ref_true.theta

    d0 = traj.desired(0.0)
    q2_0 = d0["q2"] + (0.0 if q2_offset is None else np.asarray(q2_offset, float))
    q0, dq0, _ = ref.complete(q2_0, np.zeros(ref.m), None, d0["q"][ref.dep])
    if plant_kind == "mujoco":   # pressed in by the force the first torque makes on a rigid contact
        plant.f_preload = ideal_loop(diag, plant.response(q0, dq0), 0.0, q0, dq0, diag.theta)[1]
    x0 = plant.initial_state(q0, dq0)
    rec = _Recorder()
    bar = Progress(T, progress, f"{spec.name} {spec['controller.scheme']} {sens.mode}")
    div: Diverged | None = None
    wall = time.perf_counter()

    def record(t, q, dq, tau, f, theta):
        d = traj.desired(t)
        pred = (diag.prediction_error(t, q, dq, theta, theta_true) if diagnostics
                else np.full(ref.m, np.nan))
        rec.add(t=t, q=q, dq=dq, q_d=d["q"], dq_d=d["dq"], q2d=d["q2"], tau=tau, f=f,
                f_d=d["force"], theta=theta, prediction=pred, phi=plant.ref_true.phi(q))
        if getattr(plant, "last_contact", None) is not None:   # MuJoCo: the tick's contact
            rec.add(**plant.last_contact.series())

    try:
        if sens.ideal:
            _run_ideal(spec, ctrl, plant, x0, T, record, bar, record_rate, rtol, atol)
        else:
            _run_sampled(spec, ctrl, diag, plant, sens, x0, T, record, bar)
    except Diverged as e:
        div = e
    except (np.linalg.LinAlgError, SpecError) as e:
        # A singular Phi1 / Mbar or Omega failing mid-run is a divergence of the state too.
        t_last = float(rec.rows["t"][-1]) if rec.rows.get("t") else 0.0
        div = Diverged(t_last, f"state ({str(e).splitlines()[0][:80]})", float("nan"))
    except ctrl_errors as e:
        # a compiled controller's error status, e.g. |phi| above controller.phi_tol when a
        # one-sided contact lets go: the run stops there, like a divergence
        t_last = float(rec.rows["t"][-1]) if rec.rows.get("t") else 0.0
        div = Diverged(t_last, f"controller {e}", float("nan"))
    bar.close()

    n, m, r = ref.n, ref.m, ref.r
    res = Result(t=rec.array("t", 1).reshape(-1), q=rec.array("q", n), dq=rec.array("dq", n),
                 q_d=rec.array("q_d", n), dq_d=rec.array("dq_d", n), q2d=rec.array("q2d", m),
                 tau=rec.array("tau", n), f=rec.array("f", r), f_d=rec.array("f_d", r),
                 theta=rec.array("theta", ctrl.theta.size if hasattr(ctrl, "theta") else 0),
                 prediction=rec.array("prediction", m), phi=rec.array("phi", r),
                 theta_true=theta_true)
    res.extra = {k: rec.array(k, r) for k in ("in_contact", "f_tangential", "penetration")
                 if k in rec.rows}
    res.meta = dict(name=spec.name, spec_hash=spec.hash, scheme=spec["controller.scheme"],
                    estimates=spec["controller.estimates"], sensor=sens.mode,
                    controller=controller, formulation=formulation, duration=T,
                    rate=float(spec["controller.rate"]), joint_names=ref.robot.joint_names,
                    dep=ref.dep, ind=ref.ind, K_f=spec["gains.K_f"],
                    wall_time_s=time.perf_counter() - wall, plant=plant_kind)
    res.summary = summarise(res, div)
    if res.extra:
        from .mujoco_plant import contact_summary
        res.summary.update(contact_summary(res))
        res.meta["mujoco"] = plant.describe()
    return res


def _run_ideal(spec, ctrl, plant, x0, T, record, bar, record_rate, rtol, atol):
    """The ODE state is [plant state, theta, z]: estimates and force integral in continuous
    time, integrated with the plant."""
    ns, P = x0.size, np.size(ctrl.theta)
    theta0 = np.concatenate([np.array(ctrl.theta, float), ctrl.z])

    def parts(x, accept=False):
        q, dq = plant.full(x[:ns], accept)
        return q, dq, x[ns:ns + P], x[ns + P:]

    def rhs(t, x):
        # No bound checks here: trial stages of a rejected step may be wild; the recorded
        # samples are checked.
        q, dq, theta, z = parts(x)
        tau, f, ddq, theta_dot = ideal_loop(ctrl, plant.response(q, dq), t, q, dq, theta, z)
        xd = (np.concatenate([dq[plant.ind], ddq[plant.ind]]) if plant.formulation == "reduced"
              else np.concatenate([dq, ddq]))
        return np.concatenate([xd, theta_dot, ctrl.lambda_error(t, q, f)])

    def sample(t, x):
        q, dq, theta, z = parts(x, accept=True)
        tau, f, _, _ = ideal_loop(ctrl, plant.response(q, dq), t, q, dq, theta, z)
        check_bounds(t, q=q, dq=dq, theta=theta, tau=tau, force=f,
                     constraint=plant.ref_true.phi(q))
        record(t, q, dq, tau, f, theta)

    x = np.concatenate([x0, theta0])
    n_rec = int(round(T * record_rate))
    t_rec = np.linspace(0.0, T, n_rec + 1)
    sample(0.0, x)
    t0 = 0.0
    while t0 < T - 1e-12:
        t1 = min(T, t0 + IDEAL_CHUNK)
        ev = t_rec[(t_rec > t0 + 1e-12) & (t_rec <= t1 + 1e-12)]
        sol = solve_ivp(rhs, (t0, t1), x, method=METHOD, t_eval=ev, rtol=rtol, atol=atol,
                        first_step=1e-4, max_step=MAX_STEP)
        if sol.status != 0:
            raise Diverged(float(sol.t[-1]) if sol.t.size else t0,
                           f"integration ({sol.message})", float("nan"))
        for k, tk in enumerate(sol.t):
            sample(float(tk), sol.y[:, k])
        x = sol.y[:, -1] if sol.t.size and abs(sol.t[-1] - t1) < 1e-12 else x
        t0 = t1
        bar.update(t0)
    ctrl.theta, ctrl.z = x[ns:ns + P].copy(), x[ns + P:].copy()


def _run_sampled(spec, ctrl, twin, plant, sens, x0, T, record, bar):
    """ZOH at the control rate (harness.oracle.loop). Before the first tick the held torque is
    the one the law gives at t = 0 with the exact force (from the Python twin, so a C and a
    Python run start alike)."""
    dt = 1.0 / float(spec["controller.rate"])
    q, dq = plant.full(x0)
    tau0 = ideal_loop(twin, plant.response(q, dq), 0.0, q, dq, twin.theta)[0]

    def check(t, q, dq, f):
        check_bounds(t, q=q, dq=dq, force=f, constraint=plant.ref_true.phi(q))

    ticks = sampled_ticks(plant, sens, ctrl, x0, tau0, dt, int(spec["sim.substeps"]),
                          int(round(T / dt)), check)
    for tick in ticks:
        # theta after the tick: the estimate the torque applied from t on was computed with
        record(tick.t, tick.q, tick.dq, tick.tau_held, tick.f, np.array(ctrl.theta, float))
        check_bounds(tick.t, tau=tick.tau, theta=ctrl.theta)
        if tick.k % 50 == 0:
            bar.update(tick.t)


# --- summary -------------------------------------------------------------------------------

def _rms(x: np.ndarray, mask: np.ndarray) -> float | None:
    """RMS over the masked samples of the Euclidean norm of each row."""
    if not np.any(mask):
        return None
    return float(np.sqrt(np.mean(np.sum(np.atleast_2d(x[mask]) ** 2, axis=-1))))


def summarise(res: Result, div: Diverged | None) -> dict:
    t = res.t
    end = float(t[-1]) if t.size else 0.0
    first = t < min(1.0, end) + 1e-12 if t.size else np.zeros(0, bool)
    last = t >= end - 1.0 - 1e-12 if t.size else np.zeros(0, bool)
    allm = np.ones(t.size, bool)
    e_q, e_dq, e_f = res.q - res.q_d, res.dq - res.dq_d, res.f - res.f_d
    pos_first, pos_last = _rms(e_q, first), _rms(e_q, last)
    vel_first, vel_last = _rms(e_dq, first), _rms(e_dq, last)
    s = dict(
        position_error_rms_first_s=pos_first, position_error_rms_last_s=pos_last,
        velocity_error_rms_first_s=vel_first, velocity_error_rms_last_s=vel_last,
        force_error_rms_first_s=_rms(e_f, first), force_error_rms_last_s=_rms(e_f, last),
        force_error_rms=_rms(e_f, allm),
        prediction_error_rms_first_s=_rms(res.prediction, first),
        prediction_error_rms_last_s=_rms(res.prediction, last),
        constraint_residual_max=float(np.max(np.abs(res.phi))) if t.size else None,
        torque_max=float(np.max(np.abs(res.tau))) if t.size else None,
        position_decay=(pos_first / pos_last if pos_first and pos_last else None),
        velocity_decay=(vel_first / vel_last if vel_first and vel_last else None),
        diverged=div is not None, diverged_at=None if div is None else div.t,
        diverged_quantity=None if div is None else div.quantity,
        simulated_s=end, samples=int(t.size), wall_time_s=res.meta.get("wall_time_s"),
    )
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in s.items()}


def summary_table(res: Result) -> str:
    """The summary as an aligned two-column table."""
    rows = [("spec", res.meta["name"]), ("scheme", f"{res.meta['scheme']} "
            f"({res.meta['estimates']})"), ("sensor", res.meta["sensor"])]
    units = {"position": "rad", "velocity": "rad/s", "force": "N", "prediction": "N m",
             "constraint": "m", "torque": "N m", "wall": "s", "simulated": "s"}
    for k, v in res.summary.items():
        unit = next((u for key, u in units.items() if k.startswith(key)), "")
        if "decay" in k:
            unit = "x"
        if isinstance(v, float):
            v = f"{v:.4g}"
        rows.append((k, f"{v} {unit}".strip() if v is not None else "-"))
    w = max(len(a) for a, _ in rows)
    return "\n".join(f"{a:<{w}}  {b}" for a, b in rows)


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_json(res: Result, path: str | Path) -> Path:
    """{"summary", "meta", "series": {name: list}} with non-finite numbers as null."""
    series = {k: getattr(res, k) for k in ("t", "q", "dq", "q_d", "dq_d", "tau", "f", "f_d",
                                           "theta", "prediction", "phi")}
    series.update(res.extra)
    doc = {"summary": res.summary, "meta": res.meta, "theta_true": res.theta_true,
           "series": series}
    path = Path(path)
    path.write_text(json.dumps(_jsonable(doc)))
    return path


# --- CLI -----------------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="a spec file or a built-in example name")
    p.add_argument("--scheme", choices=("le-online", "le-desired", "ne"),
                   help="override controller.scheme")
    p.add_argument("--sensor", choices=("ideal", "sampled"), help="override sim.sensor")
    p.add_argument("--duration", type=float, help="seconds (overrides trajectory.duration)")
    p.add_argument("--plot", metavar="FILE.png", help="write the plot page")
    p.add_argument("--json", metavar="FILE", help="write summary and time series as JSON")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one spec field, e.g. gains.K_f=2.0 (repeatable)")
    p.add_argument("--controller", choices=("python", "c"), default="python",
                   help="the reference controller or the compiled C one (sampled mode)")
    p.add_argument("--formulation", choices=("reduced", "kkt"), default="reduced",
                   help="plant formulation")
    p.add_argument("--plant", choices=("reference", "mujoco"), default="reference",
                   help="the rigid reference plant, or MuJoCo's one-sided compliant contact "
                        "(sampled mode; [mujoco] spec fields)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def command(args) -> int:
    spec = prepare(load(args.spec).with_overrides(args.set), args.scheme, args.sensor,
                   args.duration)
    if spec["sim.sensor"] == "sampled":
        for warning in (analysis.check_gains(spec), analysis.motion_loop_warning(spec)):
            if warning:
                print(f"ahc simulate: warning: {warning}", file=sys.stderr)
    res = run(spec, controller=args.controller, progress=not args.quiet,
              formulation=args.formulation, plant=args.plant)
    print(summary_table(res))
    if args.json:
        write_json(res, args.json)
        print(f"wrote {args.json}")
    if args.plot:
        from .plots import plot
        plot(res, args.plot)
        print(f"wrote {args.plot}")
        if res.extra:
            from .plots import plot_contact
            print(f"wrote {plot_contact(res, Path(args.plot).with_suffix('.contact.png'))}")
    if res.summary["diverged"]:
        print(f"ahc simulate: the run diverged at t = {res.summary['diverged_at']:.4f} s "
              f"({res.summary['diverged_quantity']})", file=sys.stderr)
        return 1
    return 0
