"""The runtime envelope's numbers from the spec ([limits]) and the robot, shared by the generated
step (templates, codegen.laws) and the Python reference (harness.oracle): numpy only, no graph.

What they bound (the same semantics in C and Python):
- effort (n,): the torque is saturated there (not an error; counted in the diagnostics);
- dq_max (n,): a sample with |dq_i| > dq_max_i is rejected, and so is one whose q moved more
  than dt dq_max + q_jump since the last accepted sample;
- force_max: a sample with |force| > force_max is rejected (force_max as a bound on |f|: the
  sensor reading, newtons);
- theta_step (n links,): the largest change of a link's estimate vector a step (Euclidean);
- z_max (r,): the force integral is clamped to |z| <= z_max (|K_fi z| <= integral_max);
- stale_samples, contact_min, contact_samples: see codegen.spec's FIELDS.
Where the URDF gives no limit (0 or infinite), the bound is NONE, a finite stand-in that no real
value reaches, so the C needs no infinity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import estimates

NONE = 1e300                  # "no bound": finite, so it prints as a C literal
FORCE_MAX_FACTOR = 20.0       # auto force_max: x the largest desired force,
FORCE_MAX_FLOOR = 100.0       # and at least this, N
CONTACT_FRACTION = 0.1        # auto contact_min: x the smallest desired force
CONTACT_FLOOR = 0.05          # N, contact_min never below this (noise around zero is no contact)


@dataclass(frozen=True)
class Limits:
    effort: np.ndarray        # (n,) N m
    dq_max: np.ndarray        # (n,) rad/s or m/s
    q_jump: float
    force_max: float
    theta_step: np.ndarray    # (links of every estimate half,)
    z_max: np.ndarray         # (r,)
    stale_samples: int
    contact_min: float
    contact_samples: int


def desired_force_range(spec) -> tuple[float, float]:
    """(smallest, largest) desired normal force of force.desired, N."""
    f = spec["force.desired"]
    if f["kind"] == "constant":
        vals = [f["value"]]
    elif f["kind"] == "ramp":
        vals = [f["start"], f["end"]]
    else:
        vals = [f["mean"] - abs(f["amplitude"]), f["mean"] + abs(f["amplitude"])]
    return min(vals), max(vals)


def urdf_limit(values: np.ndarray) -> np.ndarray:
    """The URDF's limits, NONE (no limit) where it gives none (0, or not finite)."""
    v = np.asarray(values, float)
    return np.where(np.isfinite(v) & (v > 0), v, NONE)


def limits(spec, robot, r: int, halves: int) -> Limits:
    """The envelope of a spec on its robot (r constraints, `halves` estimate vectors)."""
    n = robot.n
    eff = spec["limits.effort"]
    effort = urdf_limit(robot.effort_limit) if eff == "urdf" else spec.vector("limits.effort", n)
    vmax = urdf_limit(robot.velocity_limit)
    dq_max = np.where(vmax < NONE, spec["limits.velocity_factor"] * vmax, NONE)
    lo, hi = desired_force_range(spec)
    fmax = spec["limits.force_max"]
    force_max = max(FORCE_MAX_FACTOR * max(abs(lo), abs(hi)), FORCE_MAX_FLOOR) \
        if fmax == "auto" else fmax
    imax = spec["limits.integral_max"]
    integral_max = force_max if imax == "auto" else imax
    K_fi = spec.vector("gains.K_fi", r)
    z_max = np.where(K_fi > 0, integral_max / np.where(K_fi > 0, K_fi, 1.0), NONE)
    cmin = spec["limits.contact_min"]
    contact_min = max(CONTACT_FRACTION * lo, CONTACT_FLOOR) if cmin == "auto" else cmin
    th0 = estimates.initial(spec, robot.theta_vector()).reshape(-1, 10)
    step = spec["limits.theta_step"] * np.linalg.norm(th0, axis=1)
    return Limits(effort=effort, dq_max=dq_max, q_jump=spec["limits.q_jump"],
                  force_max=float(force_max), theta_step=np.tile(step, halves),
                  z_max=z_max, stale_samples=spec["limits.stale_samples"],
                  contact_min=float(contact_min), contact_samples=spec["limits.contact_samples"])


def rejection(code: int, dq, f, dq_max, force_max: float, joint_names, kinds=None) -> str | None:
    """The message of a step rejected for an implausible velocity (-10) or force (-12), with the
    joint and the numbers (None for any other status: its table text says it all). kinds: the
    joints' "revolute" | "prismatic", for the unit. The velocity bounds are
    limits.velocity_factor x the URDF's limits, so a URDF with placeholder limits (so100: 1
    rad/s everywhere) makes a real transient implausible."""
    dq, f, dq_max = (np.abs(np.atleast_1d(np.asarray(x, float))) for x in (dq, f, dq_max))
    if code == -10:
        i = int(np.argmax(dq > dq_max))
        unit = "m/s" if kinds is not None and kinds[i] == "prismatic" else "rad/s"
        return (f"joint {joint_names[i]} at {dq[i]:.3g} {unit}, above its {dq_max[i]:.3g} "
                f"(limits.velocity_factor x its URDF velocity limit): sample rejected")
    if code == -12:
        return (f"a force of {f.max():.3g} N, above limits.force_max {force_max:.3g} N: sample "
                f"rejected")
    return None
