"""The one-hour soak (`make soak`, not CI): the compiled panda-plane controller, sampled at its
rate with realistic sensor noise, for an hour of simulated time on the compiled twin of the
reference plant (harness.sim.compiled_plant). It must not diverge, every estimate must stay
physical, and |theta| must stay bounded; the force and position RMS are reported minute by
minute. Writes docs/soak.md and docs/img/soak.png.

The loop is a lean copy of harness.oracle.loop.sampled_ticks: per-minute sums instead of
per-sample series (an hour is 3.6 million samples), the reference from the trajectory's analytic
q2d(t) (no Omega solve a sample), so the position error is that of the independent joints q2.
Usage: python -m harness.studies.soak [--spec panda-plane] [--minutes 60] [--out docs]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from codegen import spec as specmod
from codegen.emit import generate_c
from codegen.model import build as build_model
from harness.compiled.build import build
from harness.compiled.cload import CLibrary
from harness.oracle.adaptation import physical
from harness.oracle.controllers import make_controller
from harness.oracle.loop import ideal_loop
from harness.oracle.plant import Sensor
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory, check_trajectory
from harness.sim.compiled_plant import CompiledPlant
from harness.sim.plots import plt

ROOT = Path(__file__).resolve().parents[2]
# the sensor the adaptation issue measured the divergence with
NOISE = ["sim.force_noise=0.5", "sim.joint_noise=1e-4", "sim.force_bias=0.2", "sim.seed=1"]
CHECK_SECONDS = 60.0        # the trajectory is checked (limits, Phi1) over its first minute
PHYSICAL_EVERY = 100        # samples between the physical-consistency checks of the estimates
DIVERGED_TORQUE = 1e4       # N m


def soak(spec_name: str, minutes: float, progress: bool = True) -> dict:
    T = 60.0 * minutes
    spec = specmod.load(spec_name).with_overrides(
        NOISE + ['sim.sensor="sampled"', f"trajectory.duration={T!r}"])
    model = build_model(spec)
    ref = Reference(model.robot, model.surfaces, model.part.dep, model.part.ind)
    traj = Trajectory(spec, ref)
    check_trajectory(spec.with_overrides([f"trajectory.duration={CHECK_SECONDS}"]), ref,
                     Trajectory(spec.with_overrides([f"trajectory.duration={CHECK_SECONDS}"]),
                                ref))
    with tempfile.TemporaryDirectory(prefix="ahc-soak-") as tmp:
        directory = generate_c(model.spec.with_overrides(["trajectory.duration=1.0"]),
                               Path(tmp) / spec.name)
        lib = CLibrary(directory, build(directory).shared)
        ctrl = lib.controller()
    plant = CompiledPlant(spec, model)
    sensor = Sensor(spec)
    dt, steps = plant.dt, int(round(T * spec["controller.rate"]))
    d0 = traj.desired(0.0)
    q, dq, _ = ref.complete(d0["q2"], np.zeros(ref.m), None, d0["q"][ref.dep])
    x = plant.initial_state(q, dq)
    twin = make_controller(spec, ref, traj)
    tau = ideal_loop(twin, plant.response(q, dq), 0.0, q, dq, twin.state(0.0, q, dq))[0]
    per_min = int(round(60.0 * spec["controller.rate"]))
    rows, acc = [], _Acc()
    ind = ref.ind
    wall, status, diverged = time.perf_counter(), None, None
    for k in range(steps + 1):
        t = k * dt
        q, dq = x[:ref.n], x[ref.n:]
        _, f = plant.accel_and_force(q, dq, tau)
        qm, dqm, fm = sensor.measure(q, dq, f)
        der = traj.derivatives(t)
        fd = traj.force_d(t)
        st, tau_new = ctrl.step_raw(qm, dqm, fm, np.concatenate([der[0], der[1], der[2], fd]))
        if st != 0:
            status = (t, st, lib.status_str(st))
            break
        acc.add(q[ind] - der[0], f - fd, tau_new)
        if k % PHYSICAL_EVERY == 0:
            acc.physical(physical(ctrl.theta))
        if not np.all(np.abs(tau_new) < DIVERGED_TORQUE) or not np.all(np.isfinite(x)):
            diverged = t
            break
        if k and k % per_min == 0:
            rows.append(acc.row(t, ctrl.theta))
            acc = _Acc()
            if progress:
                print(f"  minute {len(rows):3d}: force RMS {rows[-1]['force_rms']:.3f} N, q2 RMS "
                      f"{rows[-1]['position_rms']:.2e} rad, |theta| {rows[-1]['theta_norm']:.4f}"
                      f" ({time.perf_counter() - wall:.0f} s wall)", file=sys.stderr)
        if k == steps:
            break
        x = plant.step_rk4(x, tau_new, dt, plant.substeps)
        tau = tau_new
    return {"spec": spec_name, "minutes": minutes, "rows": rows, "status": status,
            "diverged_at": diverged, "wall_s": time.perf_counter() - wall, "noise": NOISE,
            "theta_initial_norm": float(np.linalg.norm(twin.theta))}


class _Acc:
    """Sums of one minute."""

    def __init__(self):
        self.n = 0
        self.e_q = self.e_f = 0.0
        self.tau_max = 0.0
        self.checks = self.bad = 0

    def add(self, e_q, e_f, tau):
        self.n += 1
        self.e_q += float(e_q @ e_q)
        self.e_f += float(e_f @ e_f)
        self.tau_max = max(self.tau_max, float(np.max(np.abs(tau))))

    def physical(self, ok: bool):
        self.checks += 1
        self.bad += not ok

    def row(self, t, theta) -> dict:
        return {"minute": round(t / 60.0), "force_rms": (self.e_f / self.n) ** 0.5,
                "position_rms": (self.e_q / self.n) ** 0.5, "torque_max": self.tau_max,
                "theta_norm": float(np.linalg.norm(theta)),
                "nonphysical": self.bad, "physical_checks": self.checks}


def write(result: dict, out: Path) -> None:
    rows = result["rows"]
    img = out / "img" / "soak.png"
    img.parent.mkdir(parents=True, exist_ok=True)
    m = np.array([r["minute"] for r in rows], float)
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax[0].plot(m, [r["force_rms"] for r in rows], "o-", ms=3)
    ax[0].set_ylabel("force RMS (N)")
    ax[1].semilogy(m, [r["position_rms"] for r in rows], "o-", ms=3)
    ax[1].set_ylabel("q2 RMS (rad)")
    ax[2].plot(m, [r["theta_norm"] for r in rows], "o-", ms=3)
    ax[2].set_ylabel("|theta|")
    ax[2].set_xlabel("minute")
    fig.suptitle(f"{result['spec']}: compiled controller, sampled, noise; one value a minute")
    fig.tight_layout()
    fig.savefig(img, dpi=90)
    plt.close(fig)
    th = np.array([r["theta_norm"] for r in rows])
    growth = np.diff(th) if th.size > 1 else np.zeros(0)
    late = growth[len(growth) // 2:] if growth.size else growth
    lines = [
        "# One-hour soak",
        "",
        f"Generated by `harness/studies/soak.py` (`make soak`); do not edit by hand. Wall time "
        f"{result['wall_s'] / 60:.1f} min for {result['minutes']:g} simulated minutes.",
        "",
        f"The compiled `{result['spec']}` controller (the built-in spec: physical adaptation, "
        f"composite force learning, K_fi as in the spec), sampled at 1 kHz on the compiled "
        f"twin of the reference plant (KKT form, 4 RK4 substeps; held to the Pinocchio plant by "
        f"tests/test_compiled_plant.py), with the sensor noise of the adaptation issue: "
        f"`{', '.join(result['noise'])}`. The position error is that of the independent joints "
        f"q2 against q2d(t); the force error is the true normal force against the desired one.",
        "",
        f"- Diverged: {'no' if result['diverged_at'] is None else 'at %.1f s' % result['diverged_at']}"
        f"; controller status: {'0 at every sample' if result['status'] is None else result['status']}.",
        f"- Estimates checked physical every {PHYSICAL_EVERY} samples: "
        f"{sum(r['nonphysical'] for r in rows)} non-physical of "
        f"{sum(r['physical_checks'] for r in rows)} checks.",
        f"- |theta|: {result['theta_initial_norm']:.4f} at the start, "
        + (f"{th[0]:.4f} after one minute, {th[-1]:.4f} at the end; change per minute over the "
           f"second half {np.mean(late):+.2e} (mean), {np.max(np.abs(late)):.2e} (largest)."
           if th.size else "no full minute."),
        "",
        "![soak](img/soak.png)",
        "",
        "| minute | force RMS (N) | q2 RMS (rad) | max torque (N m) | abs(theta) | non-physical |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(f"| {r['minute']} | {r['force_rms']:.3f} | {r['position_rms']:.2e} | "
                     f"{r['torque_max']:.1f} | {r['theta_norm']:.4f} | {r['nonphysical']} |")
    (out / "soak.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spec", default="panda-plane")
    p.add_argument("--minutes", type=float, default=60.0)
    p.add_argument("--out", default=str(ROOT / "docs"))
    args = p.parse_args(argv)
    result = soak(args.spec, args.minutes)
    write(result, Path(args.out))
    print(f"wrote {Path(args.out) / 'soak.md'}")
    return 0 if result["diverged_at"] is None and result["status"] is None else 1


if __name__ == "__main__":
    sys.exit(main())
