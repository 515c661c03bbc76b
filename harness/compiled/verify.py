"""`ahc verify DIR`: the compiled C of a generated directory against the Python reference.

1. every exported CasADi function on random inputs against Pinocchio/numpy
   (harness.oracle.reference): regressor (Slotine-Li Y), constraint (phi), E, ne_torque
   (M^ (ddqr - mu (dq - dqr)) + C^(q, dq) dqr + G^ at the given theta), omega (Newton's
   q1 = Omega(q2));
2. NAME_step on random states on the constraint and, a quarter of them, off it within phi_tol
   as a compliant contact leaves it (harness.oracle.controllers' step, the same discrete rule),
   torques and estimates to 1e-9 relative (float32 tables: 16 x 2^-24, see below; a
   build.real = "float" controller: 256 x 2^-24 against the reference fed the same
   float-rounded q, dq, force and desired trajectory, tests/test_embedded.py's derivation,
   without the increment check, which a float theta_next's own rounding exceeds);
3. a short sampled closed loop: the C controller and the Python one each in the reference plant
   from the same start, trajectories (q, dq, tau, theta) to 1000 x the step tolerance (1e-6).
Prints the max errors; exit status 1 when a check fails. Errors are relative:
|a - b| / max(|b|, floor), the floor (in the quantity's unit) keeping near-zero values absolute.

Tolerances by table storage (`step_tolerance`, `loop_tolerance`). dense and sparse le-desired
tables store the double values themselves (sparse only drops exact zeros), so they keep 1e-9:
the C and the reference then differ by double rounding only (about 1e-13 measured), and a table
that lost precision (for example float entries where doubles were asked for: 5e-8) fails.

`table.storage = "float32"` rounds every entry of the table row [Yd; vec(Ed)] to single
precision: entry y is stored as y (1 + d), |d| <= u = 2^-24 (round to nearest) ~ 6.0e-8. The
rest of the step runs in double, so the torque moves by

    d tau_dep = dY1 theta1,   d tau_ind = dY2 theta2 - dEd^T kappa,
    |d tau| <= u (|Y1| |theta1| ; |Y2| |theta2| + |Ed|^T |kappa|)     (elementwise),

i.e. ||d tau|| / ||tau|| <= u c with c = ||(|Y| |theta| + |Ed|^T |kappa|)|| / ||tau|| >= 1 the
cancellation number of those sums. The increment -dt Gamma^-1 (Y1^T Ed s; Y2^T s) is bounded the
same way by its own cancellation number; theta_next = theta + increment carries the increment's
absolute error, so relative to theta (much larger) it is smaller still. Measured on verify's
random states (300 each, planar3-line and panda-plane le-desired): c <= 3.2 for tau and <= 2.8
for the increment. Measured step errors (planar3, several seeds and decimation 4; Panda): tau
4.2e-8 to 6.0e-8 and 3.8e-8, theta_next up to 2.2e-9 (above 1e-9) and 7.9e-10, the increment up
to 1.0e-7 and 6.4e-8. The float32 tolerance is u x FLOAT32_CANCELLATION = 16 u ~ 9.5e-7: 5x the
largest c measured. It still catches a real bug: the table read one sample late moves tau by
1e-3 (Panda) to 5e-3 (planar3), three orders above it (tests/test_configs.py checks that on
planar3, and that the C equals the reference fed the float32-rounded table to 1e-9). The closed
loop's 1000 x (LOOP_GAIN) is the room for the loop's amplification of per-step differences:
measured 35x (planar3, dq at the slow start of the motion) and 6x (Panda), not growing over 2 s.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen import estimates
from codegen import spec as spec_mod
from codegen.errors import SpecError
from codegen.limits import limits
from codegen.model import build as build_model
from harness.oracle.adaptation import physical
from harness.oracle.controllers import ControllerFault, make_controller
from harness.oracle.loop import ideal_loop, sampled_ticks
from harness.oracle.plant import Plant, Sensor
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory

from .build import read_manifest, shared_library
from .cload import CLibrary

TOL_FUNCTION = 1e-9
TOL_STEP = 1e-9            # double tables (dense, sparse) and the schemes without a table
TOL_INCREMENT = 1e-6       # theta_next - theta, relative (16.8 u: covers float32 tables too)
LOOP_GAIN = 1000.0         # closed-loop tolerance / step tolerance (1e-6 for double)
TOL_LOOP = LOOP_GAIN * TOL_STEP
FLOAT32_ROUNDOFF = 2.0 ** -24      # unit roundoff of IEEE single precision, round to nearest
FLOAT32_CANCELLATION = 16.0        # allowed cancellation number c (measured <= 3.2)
FLOAT_BUILD_CANCELLATION = 256.0   # build.real = "float": d c allowed (measured <= 28)
DIVERGED_TORQUE = 1e6     # N m: a run past this has left any workspace


@dataclass
class Check:
    name: str
    error: float
    tol: float
    samples: int

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.error) and self.error <= self.tol)

    def line(self) -> str:
        return (f"  {'ok  ' if self.ok else 'FAIL'} {self.name:<28} max error {self.error:9.2e}"
                f"  (tol {self.tol:.3g}, {self.samples} samples)")


def step_tolerance(spec) -> float:
    """Relative tolerance of NAME_step (tau, theta_next) for the spec's scheme, table storage
    and build.real; see the module docstring for the float32 derivations."""
    if spec["build.real"] == "float":
        return FLOAT_BUILD_CANCELLATION * FLOAT32_ROUNDOFF
    if spec["controller.scheme"] == "le-desired" and spec["table.storage"] == "float32":
        return FLOAT32_CANCELLATION * FLOAT32_ROUNDOFF
    return TOL_STEP


DIAG_FLOAT = 1e-3     # a float build's counters may differ by this fraction of the counted


def loop_tolerance(spec) -> float:
    """Relative tolerance of the closed-loop comparison: LOOP_GAIN x the step tolerance."""
    return LOOP_GAIN * step_tolerance(spec)


LOOP_FLOOR = 1e-3      # of a signal's largest norm over the run: where rel stops being relative


def _loop_floor(run: np.ndarray) -> float:
    """rel's floor for a closed-loop signal: a sample of it far below its size over the run (dq
    at rest at the start) is compared relative to LOOP_FLOOR x that size, not to itself, where
    the step's rounding (a float32 table's 1e-9 rad/s against |dq| = 1e-6) would read as 1e-3."""
    peak = max((float(np.linalg.norm(x)) for x in run), default=0.0)
    return max(1e-6, LOOP_FLOOR * peak)


def rel(a, b, floor: float = 1e-6) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), floor))


class Setup:
    """The spec of a generated directory, its reference model, trajectory and library."""

    def __init__(self, directory: str | Path, build_dir: str | Path | None = None):
        directory = Path(directory)
        man = read_manifest(directory)
        self.lib = CLibrary(directory, shared_library(directory, build_dir))
        self.spec = spec_mod.parse(man["spec"], text="", source=str(directory / "manifest.json"))
        self.model = build_model(self.spec)
        part = self.model.part
        if list(part.dep) != man["partition"]["dep"]:
            raise RuntimeError("the manifest's partition differs from the spec's")
        self.ref = Reference(self.model.robot, self.model.surfaces, part.dep, part.ind)
        self.traj = Trajectory(self.spec, self.ref)
        self.man = man
        self.dt = 1.0 / self.spec["controller.rate"]
        self.steps = man["table"]["steps"]
        self.scheme = self.spec["controller.scheme"]
        self.decimation = self.spec["table.decimation"]

    def random_theta(self, rng) -> np.ndarray:
        """(10 n,) each link's initial estimate (codegen.estimates: the URDF's, made physical in
        physical mode) scaled by one factor in [0.5, 1.5]; in physical mode drawn again for a
        link the scaling makes non-physical (below the mass floor the update keeps). The
        gradient law has no such set (and Panda's URDF links 2, 3 and 6 are not in it)."""
        base = estimates.initial(self.spec, self.model.robot.theta_vector()).reshape(-1, 10)
        floor = estimates.floors(self.spec, self.model.robot.theta_vector())
        need = self.spec["controller.adaptation"] == "physical"
        out = []
        for th, fl in zip(base, floor):
            while True:
                cand = th * rng.uniform(0.5, 1.5)
                if not need or physical(cand, [fl]):
                    break
            out.append(cand)
        return np.concatenate(out)

    def random_config(self, rng, spread: float = 0.3) -> np.ndarray:
        return self.model.nominal_q + spread * rng.standard_normal(self.model.n)


OMEGA_TRIES = 6      # draws of a perturbed q2 before verify falls back on the centre itself


def on_surface(s: Setup, rng, q2c: np.ndarray, q1_guess: np.ndarray,
               spread: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(q2, q1 = Omega(q2)) with q2 = q2c + spread N(0, 1), drawn again with half the spread
    where Omega has no root: near a workspace edge a perturbation of q2 leaves the surface's
    reach (so100 on a cylinder, tests/test_verify.py), and the generated controller is not at
    fault there. The last try is q2c itself, on the constraint where
    generate-c checked it (nominal_q, the desired trajectory); if Omega fails there too, that is
    the error."""
    for k in range(OMEGA_TRIES - 1):
        q2 = q2c + spread / 2 ** k * rng.standard_normal(q2c.size)
        try:
            return q2, s.ref.omega(q2, q1_guess)
        except SpecError:
            pass
    return q2c.copy(), s.ref.omega(q2c, q1_guess)


def check_functions(s: Setup, rng, samples: int) -> list[Check]:
    lib, ref, mdl = s.lib, s.ref, s.model
    n, r = mdl.n, mdl.r
    mu = s.spec["gains.mu"]
    errs = {k: 0.0 for k in ("regressor", "constraint", "E", "ne_torque", "omega")}
    for _ in range(samples):
        q = s.random_config(rng)
        dq, dqr, ddqr = rng.standard_normal((3, n))
        Y = lib.call("regressor", q, dq, dqr, ddqr)[0]
        errs["regressor"] = max(errs["regressor"], rel(Y, ref.regressor(q, dq, dqr, ddqr)))
        errs["constraint"] = max(errs["constraint"],
                                 rel(lib.call("constraint", q)[0].reshape(-1), ref.phi(q), 1.0))
        errs["E"] = max(errs["E"], rel(lib.call("E", q)[0], ref.E(q)))
        th = s.random_theta(rng)
        est = ref.with_theta(th)
        tau_ref = est.M(q) @ (ddqr - mu * (dq - dqr)) + est.C(q, dq) @ dqr + est.G(q)
        tau_c = lib.call("ne_torque", q, dq, dqr, ddqr, th)[0].reshape(-1)
        errs["ne_torque"] = max(errs["ne_torque"], rel(tau_c, tau_ref))
        guess = mdl.nominal_q[mdl.part.dep] + 0.02 * rng.standard_normal(r)
        q2, q1_ref = on_surface(s, rng, mdl.nominal_q[mdl.part.ind], guess)
        q1 = lib.call("omega", q2, guess)[0].reshape(-1)
        errs["omega"] = max(errs["omega"], rel(q1, q1_ref, 1.0))
    return [Check(f"function {k}", v, TOL_FUNCTION, samples) for k, v in errs.items()]


OFF_PHI = 0.5        # x controller.phi_tol: how far off the surface an off-constraint state is
OFF_SPEED = 0.01     # m/s, its velocity along the normals
PLAUSIBLE_SPEED = 0.9  # x limits' dq_max: the largest joint speed of a random state


def random_state(s: Setup, rng, k: int, off: bool = False):
    """(t, q, dq, f) near the desired state at sample k, on the constraint (dq = X dq2), or,
    off, moved off it as a compliant contact or a noisy sensor leaves it: q by up to
    OFF_PHI x phi_tol along the normals, dq with a normal velocity of up to OFF_SPEED."""
    t = k * s.dt
    d = s.traj.desired(t)
    q2, q1 = on_surface(s, rng, d["q2"], d["q"][s.model.part.dep])
    q = s.ref.join(q1, q2)
    dq = s.ref.X(q) @ (d["dq2"] + 0.2 * rng.standard_normal(s.model.m))
    if off:
        P = np.linalg.pinv(s.ref.Phi(q))
        r = s.model.r
        q = q + P @ (OFF_PHI * s.spec["controller.phi_tol"] * rng.uniform(-1, 1, r))
        dq = dq + P @ (OFF_SPEED * rng.uniform(-1, 1, r))
    # inside the envelope's velocity bound (a slow-rated arm, kinova's 0.63 rad/s, would see
    # the noise above rejected as implausible): scaled, so it stays on or off the constraint
    dq_max = limits(s.spec, s.ref.robot, s.model.r, 1).dq_max
    dq = dq * min(1.0, PLAUSIBLE_SPEED * float(np.min(dq_max / np.maximum(np.abs(dq), 1e-300))))
    f = d["force"] + 2.0 * rng.standard_normal(s.model.r)
    return t, q, dq, f


class Float32Trajectory:
    """The desired signals as a build.real = "float" step reads them, rounded to single
    precision (its embedded trajectory, or the caller's ref); the rest of `traj` as it is."""

    def __init__(self, traj):
        self._traj = traj

    def derivatives(self, t: float) -> np.ndarray:
        return np.asarray(self._traj.derivatives(t), np.float32).astype(float)

    def force_d(self, t: float) -> np.ndarray:
        return np.atleast_1d(np.asarray(self._traj.force_d(t), np.float32)).astype(float)

    def __getattr__(self, name):
        return getattr(self._traj, name)


def check_step(s: Setup, rng, samples: int) -> list[Check]:
    """NAME_step against the reference controller's step from the same estimates. Half the
    samples pass ref explicitly, half take the embedded trajectory (when there is one)."""
    single = s.spec["build.real"] == "float"
    py = make_controller(s.spec, s.ref, Float32Trajectory(s.traj) if single else s.traj)
    c = s.lib.controller(ref=s.ref, traj=s.traj)
    e_tau = e_theta = e_dtheta = 0.0
    for i in range(samples):
        k = int(rng.integers(0, max(s.steps, 1))) if s.steps else int(rng.integers(0, 1000))
        t, q, dq, f = random_state(s, rng, k, off=i % 4 == 3)    # a quarter off the surface
        if single:      # the float step reads q, dq and f rounded (and its reference: py.traj)
            q, dq, f = (np.asarray(x, np.float32).astype(float) for x in (q, dq, f))
        theta = np.tile(s.random_theta(rng), py.theta.size // s.model.p)
        if single:              # the float state holds theta rounded: both start from it
            theta = theta.astype(np.float32).astype(float)
        py.theta = theta.copy()
        py.seek()           # unrelated random states: no q history for the plausibility checks
        tau_py = py.step(t, q, dq, f)
        c.theta = theta
        exact = not s.steps or i % 2 == 0
        if s.decimation > 1:   # interpolated samples: the Python law does so for le-desired only
            exact = s.scheme != "le-desired"
        ref = c.reference(t) if exact else None
        c.seek(k if s.steps else 0)
        st, tau_c = c.step_raw(q, dq, f, ref)
        if st < 0 or st != py.last_status:
            raise RuntimeError(f"step returned {st} ({s.lib.status_str(st)}) on a valid state")
        e_tau = max(e_tau, rel(tau_c, tau_py))
        e_theta = max(e_theta, rel(c.theta, py.theta))
        e_dtheta = max(e_dtheta, rel(c.theta - theta, py.theta - theta, 1e-12))
    tol = step_tolerance(s.spec)
    checks = [Check("step tau", e_tau, tol, samples),
              Check("step theta_next", e_theta, tol, samples)]
    # a float theta_next carries u |theta| of rounding, more than the increment itself
    return checks if single else checks + [Check("step theta increment", e_dtheta,
                                                 TOL_INCREMENT, samples)]


def closed_loop(s: Setup, controller, steps: int) -> dict:
    """`steps` ticks of the sampled loop (harness.oracle.loop) in the reference plant; starts on
    the desired trajectory at rest, with the Python law's ideal-mode torque held before the first
    sample (as `ahc simulate` does), the same for both controllers. A run that leaves the
    workspace stops early; "stopped" says why (None: it ran to the end)."""
    spec = s.spec
    plant = Plant(spec, s.ref.robot, s.ref.surfaces, s.ref.dep, s.ref.ind)
    d0 = s.traj.desired(0.0)
    q0, dq0, _ = s.ref.complete(d0["q2"], np.zeros(s.model.m), None, d0["q"][s.ref.dep])
    twin = make_controller(spec, s.ref, s.traj)
    tau0 = ideal_loop(twin, plant.response(q0, dq0), 0.0, q0, dq0,
                      twin.state(0.0, q0, dq0))[0]
    out = {"q": [], "dq": [], "tau": [], "theta": []}
    stopped = None
    ticks = sampled_ticks(plant, Sensor(spec, "sampled"), controller, plant.initial_state(q0, dq0),
                          tau0, s.dt, int(spec["sim.substeps"]), steps - 1)
    try:
        for tick in ticks:
            if not np.all(np.abs(tick.tau) < DIVERGED_TORQUE):
                stopped = f"|tau| above {DIVERGED_TORQUE:g} N m at t = {tick.t:.3f} s"
                break
            for key, v in (("q", tick.q), ("dq", tick.dq), ("tau", tick.tau),
                           ("theta", controller.theta)):
                out[key].append(np.array(v, float))
    except (SpecError, ControllerFault, np.linalg.LinAlgError) as e:
        stopped = str(e).splitlines()[0]      # the run left the workspace
    res = {k: np.array(v) for k, v in out.items()}
    res["stopped"], res["diag"] = stopped, dict(controller.diag)
    return res


def check_closed_loop(s: Setup, duration: float) -> list[Check]:
    steps = int(round(duration / s.dt))
    if s.steps:
        steps = min(steps, s.steps)
    py = closed_loop(s, make_controller(s.spec, s.ref, s.traj), steps)
    c = closed_loop(s, s.lib.controller(ref=s.ref, traj=s.traj), steps)
    n_py, n_c = len(py["q"]), len(c["q"])
    # A run that diverges (the law and gains, not the C, are then at fault) is compared over
    # the samples before it left the workspace; both runs must last equally long.
    n = min(n_py, n_c)
    checks = []
    for k in ("q", "dq", "tau", "theta"):
        floor = _loop_floor(py[k][:n])
        worst = max((rel(c[k][i], py[k][i], floor) for i in range(n)), default=np.inf)
        checks.append(Check(f"closed loop {k}", worst, loop_tolerance(s.spec), n))
    checks.append(Check("closed loop length (steps)", float(abs(n_py - n_c)), 0.0,
                        max(n_py, n_c)))
    # the envelope's counters (saturation, clamps, refusals, ...) must agree exactly; a float
    # build's decisions flip where their margin is within its rounding (so101, 5 s: one
    # certificate refusal of 5022), so it may miss DIAG_FLOAT of them, and at least one
    off = float(sum(abs(c["diag"][k] - py["diag"][k]) for k in py["diag"]))
    counted = sum(py["diag"][k] for k in py["diag"] if k != "steps")
    single = s.spec["build.real"] == "float"
    checks.append(Check("closed loop diagnostics", off,
                        max(1.0, DIAG_FLOAT * counted) if single else 0.0, max(n_py, n_c)))
    for who, run in (("Python", py), ("C", c)):
        if run["stopped"]:
            print(f"  note: the {who} {s.spec['controller.scheme']} run stopped after "
                  f"{len(run['q'])} of {steps} samples ({run['stopped']}); compared over those")
    return checks


def verify(directory: str | Path, samples: int = 1000, step_samples: int = 200,
           loop_duration: float = 0.2, seed: int = 0, build_dir=None,
           closed: bool = True) -> list[Check]:
    s = Setup(directory, build_dir)
    rng = np.random.default_rng(seed)
    checks = check_functions(s, rng, samples) + check_step(s, rng, step_samples)
    if closed:
        checks += check_closed_loop(s, loop_duration)
    return checks


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("directory", help="a generated directory (built with `ahc build` if needed)")
    p.add_argument("--samples", type=int, default=1000, help="random inputs per function")
    p.add_argument("--steps", type=int, default=200, help="random states for NAME_step")
    p.add_argument("--duration", type=float, default=0.2, help="closed-loop run, s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--build-dir", default=None, help="where the library was built "
                   "(default DIR/build; built there if missing)")


def command(args) -> int:
    for flag, v in (("--samples", args.samples), ("--steps", args.steps),
                    ("--duration", args.duration)):
        if not v > 0 or v == float("inf"):       # 0 samples would check nothing and pass
            raise SpecError(f"{flag}: expected a positive number, got {v!r}")
    checks = verify(args.directory, args.samples, args.steps, args.duration, args.seed,
                    args.build_dir)
    print(f"verify {args.directory}")
    for c in checks:
        print(c.line())
    bad = [c for c in checks if not c.ok]
    print("all checks passed" if not bad else f"{len(bad)} check(s) FAILED")
    return 0 if not bad else 1
