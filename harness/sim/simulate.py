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
or a physically impossible one (`Limits`: a normal force pulling on the surface harder than the
desired force presses, a force FORCE_FACTOR times above the larger of the desired force and
the weight of arm and payload, a torque EFFORT_FACTOR times above the URDF effort limit), stops
the run; the summary says when, in which quantity and why, and what was recorded is kept. A
smaller negative force does not stop it, but the summary reports the least force
(force_min) and the CLI warns.

The recorded series are budgeted before the run (`record_budget`): --max-record-mb.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from threadpoolctl import threadpool_limits

from codegen.errors import SpecError
from codegen.spec import Spec, load, parse
from harness.oracle.adaptation import physical
from harness.oracle.controllers import ControllerFault, make_controller
from harness.oracle.loop import ideal_loop, sampled_ticks
from harness.oracle.plant import HOLDING_WARN, Plant, Sensor, holding_share
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory, check_trajectory

from ..oracle import analysis

# quantity -> largest sane magnitude (rad, rad/s, N m, N, estimate units, m)
DIVERGENCE_BOUNDS = {"q": 1e2, "dq": 1e3, "tau": 1e5, "force": 1e6, "theta": 1e8,
                     "constraint": 1e-1}
# Physical limits (see Limits): the rigid contact would lift off under a pulling force; a force
# far above both the task's and the robot's weight, or a torque far above what the motors give,
# is no longer a model of the robot.
FORCE_FACTOR = 10.0
EFFORT_FACTOR = 10.0
PULL_FACTOR = 1.0               # x the desired force scale: the largest pull tolerated
SATURATED_WARN = 0.1            # warn when more of the steps saturate the torque
IDEAL_RECORD_RATE = 200.0       # Hz, samples kept from an ideal-mode run
RECORD_BUDGET_MB = 1000.0       # recorded series in memory, and the JSON with --json
_ARRAY_OVERHEAD = 112           # bytes of one small numpy array besides its numbers
_JSON_NUMBER = 26               # at most: a repr of a double (24) and ", "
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
    """The run stops at t. cause: "diverged" (a quantity beyond its bound or not finite),
    "controller" (the step returned an error status: the envelope refused a sample, the
    constraint failed its check), "state" (the plant's state: a singular Phi1 or Mbar, Omega
    not converging)."""

    def __init__(self, t: float, quantity: str, value: float, reason: str | None = None,
                 cause: str = "diverged"):
        super().__init__(stop_text(cause, t, quantity, reason))
        self.t, self.quantity, self.value, self.reason = t, quantity, value, reason
        self.cause = cause


def stop_text(cause: str | None, t: float, quantity: str, reason: str | None = None) -> str:
    """How an early stop reads (the exception, the stderr line after the run)."""
    at = f"at t = {t:.4f} s"
    if cause == "controller":        # quantity: "controller status -9: ..."
        return f"stopped {at} on a controller error ({quantity.removeprefix('controller ')})"
    if cause == "state":
        return f"stopped {at}: the plant's {quantity}"
    return f"diverged {at} ({quantity}{f': {reason}' if reason else ''})"


def check_bounds(t: float, **values) -> None:
    """Raise Diverged for the first non-finite or too large quantity."""
    for name, v in values.items():
        a = np.abs(np.asarray(v, float))
        worst = float(np.max(a)) if a.size else 0.0
        if not math.isfinite(worst) or worst > DIVERGENCE_BOUNDS[name]:
            raise Diverged(t, name, worst, "not finite" if not math.isfinite(worst) else
                           f"|{name}| reached {worst:.3g}, above the divergence bound "
                           f"{DIVERGENCE_BOUNDS[name]:g}")


@dataclass(frozen=True)
class Limits:
    """What the robot and the contact can physically do, for one run."""
    force_min: float          # N: below it the contact pulls harder than the task presses
    force_max: float          # N
    tau_max: np.ndarray       # (n,) N m, N for a prismatic joint (inf where the URDF gives none)
    joint_names: tuple
    units: tuple              # (n,) "N m" or "N", tau's unit at each joint

    def check(self, t: float, f=None, tau=None) -> None:
        if f is not None:
            f = np.atleast_1d(np.asarray(f, float))
            if f.size and float(f.min()) < self.force_min:
                raise Diverged(t, "force", float(f.min()), f"a normal force of {f.min():.4g} N "
                               f"pulls on the surface (the limit is {self.force_min:.4g} N)")
            if f.size and float(np.abs(f).max()) > self.force_max:
                raise Diverged(t, "force", float(np.abs(f).max()),
                               f"above {self.force_max:.4g} N, {FORCE_FACTOR:g} x the desired "
                               f"force and the weight of arm and payload")
        if tau is not None:
            ratio = np.abs(np.asarray(tau, float)) / self.tau_max
            if ratio.size and float(ratio.max()) > 1.0:
                i = int(np.argmax(ratio))
                raise Diverged(t, "tau", float(abs(tau[i])),
                               f"joint {self.joint_names[i]} above {EFFORT_FACTOR:g} x its URDF "
                               f"effort limit of {self.tau_max[i] / EFFORT_FACTOR:.4g} "
                               f"{self.units[i]}")


def force_scale(spec: Spec) -> float:
    """The largest |desired normal force| of the spec, N (at least 1 N)."""
    f = spec["force.desired"]
    if f["kind"] == "constant":
        peak = abs(f["value"])
    elif f["kind"] == "ramp":
        peak = max(abs(f["start"]), abs(f["end"]))
    else:
        peak = abs(f["mean"]) + abs(f["amplitude"])
    return max(peak, 1.0)


def physical_limits(spec: Spec, robot) -> Limits:
    desired = force_scale(spec)
    masses = robot.theta[:, 0] * spec.vector("plant.mass_scale", robot.n)
    weight = (float(np.sum(masses)) + spec["plant.payload_mass"]) \
        * float(np.linalg.norm(robot.gravity))
    effort = np.asarray(robot.effort_limit, float)
    tau_max = np.where(np.isfinite(effort) & (effort > 0), EFFORT_FACTOR * effort, np.inf)
    return Limits(-PULL_FACTOR * desired, FORCE_FACTOR * max(desired, weight), tau_max,
                  tuple(robot.joint_names),
                  tuple("N" if k == "prismatic" else "N m" for k in robot.kinds))


def record_budget(spec: Spec, n: int, m: int, r: int, n_theta: int, ideal: bool,
                  record_rate: float, max_mb: float, json_out: bool) -> None:
    """SpecError before a run whose recorded series (or JSON) would exceed max_mb."""
    T, rate = float(spec["trajectory.duration"]), float(spec["controller.rate"])
    samples = int(round(T * (record_rate if ideal else rate))) + 1
    width = 1 + 5 * n + 2 * m + 3 * r + n_theta
    memory = samples * (11 * _ARRAY_OVERHEAD + 16 * width)    # the rows, then the arrays
    for what, size in (("recorded series", memory),
                       ("JSON", samples * width * _JSON_NUMBER if json_out else 0)):
        if size > max_mb * 1e6:
            raise SpecError(f"the {what} of {samples} samples x {width} numbers would take "
                            f"about {size / 1e6:.4g} MB, above the budget of {max_mb:g} MB: "
                            f"shorten the run (--duration) or raise --max-record-mb")


class Progress:
    """Progress on stderr: a redrawn bar on a terminal; elsewhere (a log, a pipe) a plain line
    every PROGRESS_STEP percent, so the output holds no carriage returns. Silent when disabled."""

    PROGRESS_STEP = 10

    def __init__(self, total: float, enabled: bool, label: str, stream=None):
        self.stream = sys.stderr if stream is None else stream
        self.total, self.enabled, self.label = total, enabled, label
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.start, self.last = time.perf_counter(), -1

    def update(self, t: float) -> None:
        if not self.enabled:
            return
        frac = min(max(t / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        pct = int(100 * frac)
        if not self.tty:
            pct -= pct % self.PROGRESS_STEP
        if pct <= self.last:
            return
        self.last = pct
        wall = time.perf_counter() - self.start
        if self.tty:
            bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
            self.stream.write(f"\r{self.label} [{bar}] {pct:3d}% t = {t:6.2f} s "
                              f"({wall:5.1f} s wall)")
        else:
            self.stream.write(f"{self.label}: {pct:3d}% t = {t:.2f} s ({wall:.1f} s wall)\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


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
        c_dir: str | Path | None = None, max_record_mb: float = RECORD_BUDGET_MB,
        json_out: bool = False, plant: str = "reference") -> Result:
    """Simulate spec (with the given overrides) and summarise. `diagnostics` False skips the
    per-sample prediction error (faster sampled runs, e.g. the K_f bisection). The recorded
    series (and, json_out, their JSON) must fit max_record_mb: SpecError before the run."""
    # One BLAS thread: the loop solves many small systems (BDF's LU of ~150 x 150), and with
    # threads on a busy machine one LU took 300 ms instead of 0.2 ms.
    with threadpool_limits(1):
        return _run(spec, scheme, sensor, duration, controller, progress, formulation,
                    q2_offset, record_rate, rtol, atol, diagnostics, c_dir, max_record_mb,
                    json_out, plant)


def _run(spec, scheme, sensor, duration, controller, progress, formulation, q2_offset,
         record_rate, rtol, atol, diagnostics, c_dir, max_record_mb, json_out,
         plant_kind="reference") -> Result:
    spec = prepare(spec, scheme, sensor, duration)
    T = float(spec["trajectory.duration"])
    ref = Reference.from_spec(spec)
    n_theta = (2 if spec["controller.estimates"] == "split" else 1) * ref.p
    record_budget(spec, ref.n, ref.m, ref.r, n_theta, spec["sim.sensor"] == "ideal",
                  record_rate, max_record_mb, json_out)
    limits = physical_limits(spec, ref.robot)
    traj = Trajectory(spec, ref)
    check_trajectory(spec, ref, traj)
    sens = Sensor(spec)
    if plant_kind != "reference" and sens.ideal:
        raise SpecError(f"--plant {plant_kind}: a sampled plant; use --sensor sampled "
                        f"(sim.sensor = \"sampled\")")
    if plant_kind == "mujoco":
        from .mujoco_plant import MujocoPlant
        plant = MujocoPlant(spec, ref)
    elif plant_kind == "compiled":
        from codegen.model import build as build_model

        from .compiled_plant import CompiledPlant
        plant = CompiledPlant(spec, build_model(spec))
    elif plant_kind == "reference":
        plant = Plant(spec, ref.robot, ref.surfaces, ref.dep, ref.ind, formulation)
    else:
        raise SpecError(f"--plant: {plant_kind!r} is not reference, compiled or mujoco")
    if controller == "python":
        ctrl = make_controller(spec, ref, traj)
    elif controller == "c":
        if sens.ideal:
            raise SpecError("--controller c: the compiled controller is a sampled one; use "
                            "--sensor sampled (sim.sensor = \"sampled\")")
        from harness.compiled.cload import c_controller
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
        plant.f_preload = ideal_loop(diag, plant.response(q0, dq0), 0.0, q0, dq0,
                                     diag.state(0.0, q0, dq0))[1]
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

    warned: dict[int, float] = {}       # a warning status of the step -> its first tick
    try:
        if sens.ideal:
            _run_ideal(spec, ctrl, plant, x0, T, record, bar, record_rate, rtol, atol, limits)
        else:
            _run_sampled(spec, ctrl, diag, plant, sens, x0, T, record, bar, limits, warned)
    except Diverged as e:
        div = e
    except (np.linalg.LinAlgError, SpecError, ControllerFault) as e:
        # A singular Phi1 / Mbar or Omega failing mid-run is a divergence of the state too; a
        # controller's error status (C or reference), e.g. |phi| above controller.phi_tol when a
        # one-sided contact lets go, or a rejected sample, stops the run there
        t_last = float(rec.rows["t"][-1]) if rec.rows.get("t") else 0.0
        fault = isinstance(e, ControllerFault)
        what = f"controller {e}" if fault else f"state ({str(e).splitlines()[0][:80]})"
        div = Diverged(t_last, what, float("nan"), cause="controller" if fault else "state")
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
                    controller=controller, c_dir=None if c_dir is None else str(c_dir),
                    formulation=formulation, duration=T,
                    rate=float(spec["controller.rate"]), joint_names=ref.robot.joint_names,
                    dep=ref.dep, ind=ref.ind, K_f=spec["gains.K_f"],
                    wall_time_s=time.perf_counter() - wall, plant=plant_kind)
    res.summary = summarise(res, div)
    res.summary["holding_effort_share"], res.summary["holding_effort_joint"] = \
        holding_share(plant.ref_true, q0, d0["force"])
    if not sens.ideal:
        # what the step itself reported: its counters and its first CONTACT_LOST
        res.summary["controller_diagnostics"] = dict(ctrl.diag)
        res.summary["contact_lost_status_first_at_s"] = warned.get(1)
    if res.theta.shape[0]:
        res.summary["model_force_error_rms"] = analysis.model_force_error_rms(
            ref, traj, plant.ref_true, spec.vector("plant.friction", n), res.theta[-1][:ref.p])
    if res.extra:
        from .mujoco_plant import contact_summary
        res.summary.update(contact_summary(res))
        res.meta["mujoco"] = plant.describe()
    return res


def _run_ideal(spec, ctrl, plant, x0, T, record, bar, record_rate, rtol, atol, limits):
    """The ODE state is [plant state, controller state] (harness.oracle.controllers: estimates,
    force integral, composite filters) in continuous time, integrated with the plant."""
    ns, P = x0.size, np.size(ctrl.theta)
    q_start, dq_start = plant.full(x0)
    xc0 = ctrl.state(0.0, q_start, dq_start)

    def parts(x, accept=False):
        q, dq = plant.full(x[:ns], accept)
        return q, dq, x[ns:]

    def rhs(t, x):
        # No bound checks here: trial stages of a rejected step may be wild; the recorded
        # samples are checked.
        q, dq, xc = parts(x)
        tau, f, ddq = ideal_loop(ctrl, plant.response(q, dq), t, q, dq, xc)
        xd = (np.concatenate([dq[plant.ind], ddq[plant.ind]]) if plant.formulation == "reduced"
              else np.concatenate([dq, ddq]))
        return np.concatenate([xd, ctrl.derivative(t, q, dq, xc, tau, f)])

    def sample(t, x):
        q, dq, xc = parts(x, accept=True)
        tau, f, _ = ideal_loop(ctrl, plant.response(q, dq), t, q, dq, xc)
        theta = xc[:P]
        check_bounds(t, q=q, dq=dq, theta=theta, tau=tau, force=f,
                     constraint=plant.ref_true.phi(q))
        limits.check(t, f, tau)
        record(t, q, dq, tau, f, theta)

    x = np.concatenate([x0, xc0])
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
    ctrl.set_state(x[ns:])


def _run_sampled(spec, ctrl, twin, plant, sens, x0, T, record, bar, limits, warned):
    """ZOH at the control rate (harness.oracle.loop). Before the first tick the held torque is
    the one the law gives at t = 0 with the exact force (from the Python twin, so a C and a
    Python run start alike). `warned` collects the first tick of each warning status."""
    dt = 1.0 / float(spec["controller.rate"])
    q, dq = plant.full(x0)
    tau0 = ideal_loop(twin, plant.response(q, dq), 0.0, q, dq, twin.state(0.0, q, dq))[0]

    def check(t, q, dq, f):
        check_bounds(t, q=q, dq=dq, force=f, constraint=plant.ref_true.phi(q))
        limits.check(t, f)

    ticks = sampled_ticks(plant, sens, ctrl, x0, tau0, dt, int(spec["sim.substeps"]),
                          int(round(T / dt)), check)
    for tick in ticks:
        # theta after the tick: the estimate the torque applied from t on was computed with
        record(tick.t, tick.q, tick.dq, tick.tau_held, tick.f, np.array(ctrl.theta, float))
        if ctrl.last_status > 0:
            warned.setdefault(ctrl.last_status, tick.t)
        check_bounds(tick.t, tau=tick.tau, theta=ctrl.theta)
        limits.check(tick.t, tau=tick.tau)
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
        force_min=float(np.min(res.f)) if res.f.size else None,
        diverged=div is not None, diverged_at=None if div is None else div.t,
        diverged_quantity=None if div is None else div.quantity,
        diverged_reason=None if div is None else getattr(div, "reason", None),
        stop_cause=None if div is None else div.cause,
        controller=res.meta.get("controller"),
        simulated_s=end, samples=int(t.size), wall_time_s=res.meta.get("wall_time_s"),
        nonphysical_fraction=(float(np.mean([not physical(th) for th in res.theta]))
                              if res.theta.shape[0] else None),
        theta_norm_first=float(np.linalg.norm(res.theta[0])) if res.theta.shape[0] else None,
        theta_norm_last=float(np.linalg.norm(res.theta[-1])) if res.theta.shape[0] else None,
    )
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in s.items()}


def describe_controller(meta: dict) -> str:
    """Which controller ran: the Python reference or the compiled C (and from where)."""
    if meta.get("controller") == "c":
        return "c (compiled" + (f", {meta['c_dir']})" if meta.get("c_dir") else ")")
    return "python (reference)"


def _change(summary: dict, key: str) -> str:
    """A decay as what it means: the error fell or grew, first and last second."""
    what = key.split("_decay")[0]
    first = summary.get(f"{what}_error_rms_first_s")
    last = summary.get(f"{what}_error_rms_last_s")
    ratio = summary[key]
    word = f"fell {ratio:.4g}x" if ratio >= 1 else f"grew {1 / ratio:.4g}x"
    return f"{word} (RMS {first:.4g} -> {last:.4g}, first -> last second)"


def summary_table(res: Result) -> str:
    """The summary as an aligned two-column table."""
    rows = [("spec", res.meta["name"]), ("scheme", f"{res.meta['scheme']} "
            f"({res.meta['estimates']})"), ("sensor", res.meta["sensor"]),
            ("controller", describe_controller(res.meta))]
    units = {"position": "rad", "velocity": "rad/s", "force": "N", "prediction": "N m",
             "constraint": "m", "torque": "N m", "wall": "s", "simulated": "s",
             "model_force": "N"}
    for k, v in res.summary.items():
        if k == "controller":
            continue
        if "decay" in k and v is not None:
            rows.append((k, _change(res.summary, k)))
            continue
        unit = next((u for key, u in units.items() if k.startswith(key)), "")
        if isinstance(v, float):
            v = f"{v:.4g}"
        elif isinstance(v, dict):
            v = " ".join(f"{a}={b}" for a, b in v.items())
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
    p.add_argument("spec", help="a spec file, a built-in example name, or a directory written "
                                "by `ahc generate-c` (the spec of its manifest; with --controller "
                                "c, its compiled controller)")
    p.add_argument("--scheme", choices=("le-online", "le-desired", "ne"),
                   help="override controller.scheme")
    p.add_argument("--sensor", choices=("ideal", "sampled"), help="override sim.sensor")
    p.add_argument("--duration", type=float, help="seconds (overrides trajectory.duration)")
    p.add_argument("--plot", metavar="FILE.png", help="write the plot page (format from the "
                   "suffix: png, pdf, svg, ...)")
    p.add_argument("--json", metavar="FILE", help="write summary and time series as JSON")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one spec field, e.g. gains.K_f=2.0 (repeatable)")
    p.add_argument("--controller", choices=("python", "c"), default="python",
                   help="the reference controller or the compiled C one (sampled mode)")
    p.add_argument("--formulation", choices=("reduced", "kkt"), default="reduced",
                   help="formulation of the reference plant")
    p.add_argument("--plant", choices=("reference", "compiled", "mujoco"), default="reference",
                   help="the rigid reference plant (Pinocchio), its compiled twin (KKT, about "
                        "15x faster, sampled mode) or MuJoCo's one-sided compliant contact "
                        "(sampled mode; [mujoco] spec fields)")
    p.add_argument("--max-record-mb", type=float, default=RECORD_BUDGET_MB, metavar="MB",
                   help=f"largest recorded series in memory, and JSON (default "
                        f"{RECORD_BUDGET_MB:g}); refused above it before the run")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def check_output(path: str | Path, option: str, formats: tuple | None = None) -> Path:
    """SpecError now, before any work, for an output file that cannot be written later: a
    format the suffix does not name, a directory in its place, a missing or unwritable
    directory, a name too long."""
    p = Path(path)
    where = f"{option} {str(path)!r}"
    if formats is not None and p.suffix.lower().lstrip(".") not in formats:
        raise SpecError(f"{where}: the format comes from the suffix; use one of "
                        f"{', '.join('.' + f for f in formats)}")
    parent = p.parent
    if not parent.is_dir():
        raise SpecError(f"{where}: {str(parent)!r} "
                        f"{'is not a directory' if parent.exists() else 'does not exist'}")
    try:
        name_max = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    if len(p.name.encode()) > name_max:       # before is_dir: stat would fail on it
        raise SpecError(f"{where}: the file name is longer than {name_max} bytes")
    if p.is_dir():
        raise SpecError(f"{where}: is a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SpecError(f"{where}: cannot write in {str(parent)!r}")
    return p


# What a compiled controller has built in: with a generated directory and --controller c, only
# the plant, the sensor and the run's length may change.
_RUN_FIELDS = ("plant.", "sim.", "trajectory.duration")


def load_source(arg: str) -> tuple[Spec, Path | None]:
    """(spec, generated directory or None) of simulate's first argument."""
    p = Path(arg)
    if p.is_dir():
        if not (p / "manifest.json").is_file():
            raise SpecError(f"spec {arg!r}: a directory without manifest.json, not written by "
                            f"`ahc generate-c`")
        from harness.compiled.build import read_manifest
        man = read_manifest(p)
        raw = man.get("spec")
        if not isinstance(raw, dict):
            raise SpecError(f"{p / 'manifest.json'}: holds no spec; regenerate it")
        sp = parse(raw, text=json.dumps(raw, sort_keys=True), source=str(p / "manifest.json"))
        sp.extra["base_dir"] = str(p.resolve())   # robot.urdf is stored resolved; in case
        return sp, p
    return load(arg), None


def _check_c_dir_overrides(args, base: Spec, c_dir: Path) -> None:
    if args.scheme is not None and args.scheme != base["controller.scheme"]:
        raise SpecError(f"--scheme {args.scheme}: the controller in {c_dir} is "
                        f"{base['controller.scheme']}; generate another one for {args.scheme}")
    for pair in args.set:
        key = pair.partition("=")[0].strip()
        if not key.startswith(_RUN_FIELDS):
            raise SpecError(f"--set {key}: built into the compiled controller in {c_dir}; "
                            f"regenerate it (`ahc generate-c --set ...`), or change only plant.*, "
                            f"sim.* or trajectory.duration")


def command(args) -> int:
    from .plots import FORMATS
    if args.plot:
        check_output(args.plot, "--plot", FORMATS)
    if args.json:
        check_output(args.json, "--json")
    if not 0 < args.max_record_mb < float("inf"):
        raise SpecError(f"--max-record-mb: expected a positive number of MB, got "
                        f"{args.max_record_mb!r}")
    base, c_dir = load_source(args.spec)
    if c_dir is not None and args.controller == "c":
        _check_c_dir_overrides(args, base, c_dir)
    else:
        c_dir = None
    spec = prepare(base.with_overrides(args.set), args.scheme, args.sensor, args.duration)
    if c_dir is not None and spec["controller.scheme"] == "le-desired":
        from harness.compiled.build import read_manifest
        steps = read_manifest(c_dir)["table"]["steps"]
        if spec.steps > steps:
            raise SpecError(f"--duration: the table in {c_dir} covers "
                            f"{(steps - 1) / spec['controller.rate']:g} s")
    if spec["sim.sensor"] == "sampled":
        for warning in (analysis.check_gains(spec), analysis.motion_loop_warning(spec),
                        analysis.composite_warning(spec)):
            if warning:
                print(f"ahc simulate: warning: {warning}", file=sys.stderr)
    res = run(spec, controller=args.controller, progress=not args.quiet,
              formulation=args.formulation, c_dir=c_dir, max_record_mb=args.max_record_mb,
              json_out=bool(args.json), plant=args.plant)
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
    for line in after_run(res.summary):
        print(f"ahc simulate: {line}", file=sys.stderr)
    return 1 if res.summary["diverged"] else 0


def after_run(s: dict) -> list[str]:
    """What a run's summary must tell on stderr: a pull on the surface that did not stop it,
    a divergence and why."""
    out = []
    if s["force_min"] is not None and s["force_min"] < 0 and not s["diverged"]:
        out.append(f"warning: the normal force went down to {s['force_min']:.4g} N: the rigid "
                   f"contact pulled on the surface (a real one would lift off)")
    share = s.get("holding_effort_share") or 0.0
    if share > HOLDING_WARN:
        out.append(f"warning: holding the arm still at the start, pressing with the desired "
                   f"force, takes {share:.0%} of joint {s['holding_effort_joint']}'s URDF "
                   f"effort limit (with the plant's masses: plant.mass_scale, "
                   f"plant.payload_mass); little or nothing is left to track")
    steps = (s.get("controller_diagnostics") or {}).get("steps") or 0
    saturated = (s.get("controller_diagnostics") or {}).get("saturated") or 0
    if steps and saturated > SATURATED_WARN * steps:
        out.append(f"warning: the torque was saturated at limits.effort on {saturated} of "
                   f"{steps} steps: the arm cannot do the task within its effort limits, and "
                   f"the errors above are the saturation's, not the law's")
    if s["diverged"]:
        out.append("the run " + stop_text(s.get("stop_cause"), s["diverged_at"],
                                          s["diverged_quantity"], s["diverged_reason"]))
    return out
