"""The controller spec: a TOML file, read with tomllib and checked field by field.

Every field, its type, default and meaning lives in one table (`FIELDS`); the README's spec
section and the checks are both driven by it, so they cannot disagree. Sizes that depend on the
robot (how many joints q2 has, ...) are checked later, where the robot is known
(`codegen.model.build`), with the same error type.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SpecError

# The controller name prefixes every generated symbol and names the CasADi functions
# (NAME_law, ...), so it must pass CasADi's Function::check_name (a letter, then letters, digits
# and single underscores; not null, jac, hess), also with a suffix appended: hence no trailing
# underscore. That rules out C's reserved identifiers too (a leading underscore, a double
# underscore). fullmatch, not match: "$" would accept a trailing newline.
C_IDENT = re.compile(r"[A-Za-z](?:[A-Za-z0-9]|_(?=[A-Za-z0-9])){0,39}")
NAME_MAX = 40
C_KEYWORDS = {   # C99's keywords (the _-ones fail C_IDENT), and CasADi's reserved names
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
    "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
    "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch", "typedef",
    "union", "unsigned", "void", "volatile", "while", "casadi", "null", "jac", "hess",
}
# Last words that would make NAME declare what a controller named by the rest declares:
# "pa_traj" has the include guard PA_TRAJ_H of pa's trajectory header, "pa_hal" that of pa's
# HAL header, "pa_set" the symbol pa_set_theta. Other suffixes share at most a file name
# (pa_casadi.h, pa_loop.c) in another directory (tests/test_hardening.py checks both).
RESERVED_LAST_WORDS = ("traj", "hal", "set")


def check_name(v) -> str | None:
    """Why `v` cannot be a controller name (None: it can)."""
    if not isinstance(v, str) or not v:
        return "expected a non-empty string"
    if len(v) > NAME_MAX:
        return f"at most {NAME_MAX} characters"
    if not C_IDENT.fullmatch(v):
        return ("letters, digits and single underscores, starting with a letter and not ending "
                "with an underscore (CasADi's function-name rule; C reserves leading and double "
                "underscores)")
    if v.lower() in C_KEYWORDS:
        return "a C/C++ keyword or a name CasADi reserves"
    last = v.rsplit("_", 1)[-1].lower() if "_" in v else None
    if last in RESERVED_LAST_WORDS:
        return (f"ending in _{last}: its generated files or symbols would clash with those of "
                f"a controller named {v.rsplit('_', 1)[0]!r}")
    return None


SCHEMES = ("le-online", "le-desired", "ne")
NONNEGATIVE_GAINS = {"gains.K_fi"}     # 0 switches the term off
SURFACES = ("plane", "sphere", "cylinder")


@dataclass(frozen=True)
class Field:
    key: str          # dotted: section.name
    kind: str         # see _check
    default: Any      # REQUIRED: must be given; None: optional, absent
    doc: str
    choices: tuple = ()


REQUIRED = object()

# One row a field. Kinds: ident, str, num, pos (> 0), nonneg (>= 0), int (>= 1), bool,
# vec3, nums (list of numbers), num_or_nums (scalar or list), names (list of strings),
# joint_map (table name -> number), choice, theta0 ("urdf" | "zero" | number), force (number or table).
FIELDS: tuple[Field, ...] = (
    Field("name", "ident", REQUIRED, "C identifier; prefixes every generated symbol"),
    Field("robot.urdf", "str", REQUIRED,
          "a built-in model (planar2, planar3, panda, ur5, ur3, ur10) or a path to a URDF "
          "file, relative to the spec file"),
    Field("robot.locked_joints", "joint_map", {},
          "joints held fixed at the given value (rad or m); removed from q"),
    Field("robot.frame", "str", REQUIRED, "frame that carries the contact point"),
    Field("robot.offset", "vec3", [0.0, 0.0, 0.0], "contact point in that frame, metres"),
    Field("robot.nominal_q", "nums", REQUIRED,
          "a configuration near the task, one value per joint of q (URDF order)"),
    Field("constraint", "constraints", REQUIRED,
          "one table, or an array of tables for r > 1 (see below)"),
    Field("partition.dependent", "names", None,
          "q1: the r dependent joints; omitted: the r joints that maximise the smallest "
          "singular value of Phi1 at nominal_q"),
    Field("controller.scheme", "choice", "ne", "le-online | le-desired | ne", SCHEMES),
    Field("controller.estimates", "choice", "split",
          "split (the paper's theta1, theta2) | shared (one theta)", ("split", "shared")),
    Field("controller.rate", "pos", 1000.0, "control rate, Hz"),
    Field("controller.theta0", "theta0", "urdf",
          "initial estimates: \"urdf\", \"zero\", or a number scaling the URDF values"),
    Field("controller.phi_tol", "pos", 5e-3,
          "largest |phi(q)| the step accepts, metres; above it the step returns an error"),
    Field("controller.phi1_min_sv", "pos", 1e-3,
          "smallest singular value of Phi1 the step accepts"),
    Field("controller.newton_iterations", "int", 8,
          "fixed Newton iterations of Omega(q2): 4 reach 1e-12 from a guess within 0.1 rad "
          "on the built-in examples (measured); 8 leave a margin"),
    Field("controller.adaptation", "choice", "physical",
          "physical: every link's estimate stays a physical body (log-det natural adaptation, "
          "update then use) | gradient: the paper's law (explicit Euler, update then use)",
          ("physical", "gradient")),
    Field("controller.mass_floor", "pos", 0.02,
          "physical: each link's estimated mass stays above this fraction of its URDF mass "
          "(1e-3 of the mean link mass for a massless link)"),
    Field("limits.effort", "effort", "urdf",
          "torque saturation, N m: \"urdf\" (the URDF's effort limits; none where it gives "
          "none), a number, or one per joint; never an error: the diagnostics count it"),
    Field("limits.velocity_factor", "pos", 1.5,
          "a sample with |dq_i| above this x the URDF velocity limit is rejected, and so is a q "
          "that moved more than that allows since the last sample (plus limits.q_jump)"),
    Field("limits.q_jump", "nonneg", 1e-3,
          "rad (m), slack of the q-jump check for encoder noise and quantisation"),
    Field("limits.force_max", "auto_pos", "auto",
          "N, a sample with |force| above it is rejected; auto: 20 x the largest desired force, "
          "at least 100 N"),
    Field("limits.theta_step", "pos", 0.5,
          "largest change of a link's estimate a step, as a fraction of the norm of its initial "
          "estimate: what one bad sample can do (the built-in examples' nominal runs step up "
          "to 0.03-0.19)"),
    Field("limits.integral_max", "auto_pos", "auto",
          "N, the force integral's correction |K_fi z| is clamped to it (anti-windup); auto: "
          "limits.force_max"),
    Field("limits.stale_samples", "int", 50,
          "a bit-identical q for this many samples while the reference moves: the step "
          "returns ERR_STALE_SENSOR"),
    Field("limits.contact_min", "auto_pos", "auto",
          "N, a measured force below it counts as no contact; auto: 10 % of the smallest "
          "desired force"),
    Field("limits.contact_samples", "int", 20,
          "no contact for this many samples in a row: the step returns CONTACT_LOST (positive: "
          "tau is still computed, the HAL decides)"),
    Field("gains.k_r", "pos", 5.0, "reference velocity gain of (3.4), 1/s"),
    Field("gains.K_p", "num_or_nums", 100.0, "position gain, scalar or one per q2 joint"),
    Field("gains.K_v", "num_or_nums", 20.0, "sliding-variable gain, scalar or one per q2 joint"),
    Field("gains.K_f", "num_or_nums", 1.0, "force gain, scalar or one per constraint"),
    Field("gains.K_fi", "num_or_nums", 0.0,
          "integral force gain, 1/s, scalar or one per constraint (beyond the paper): kappa gets "
          "+ K_fi z, z = the integral of lambda - lambda_d; it removes the steady force error "
          "that the motion-driven adaptation cannot; 0: the paper's law"),
    Field("gains.gamma_f", "nonneg", 0.0,
          "composite force learning (beyond the paper): the adaptation also descends the "
          "prediction error of the force equation (2.9), 1/(N m s); 0: the paper's law"),
    Field("gains.a_f", "pos", 20.0,
          "bandwidth a of the composite law's filter a/(s + a), 1/s"),
    Field("gains.Gamma", "num_or_nums", 100.0,
          "the paper's Gamma of (3.8)/(3.11), scalar or one per link or parameter: the "
          "adaptation rate is its inverse (physical: the rate of each link's mass at theta0)"),
    Field("gains.sigma", "nonneg", 1.0, "nonlinear damping of (3.10), le-desired only"),
    Field("gains.mu", "nonneg", 10.0, "NE inertia-weighted damping of (C2), 1/s"),
    Field("gains.sigma_j", "num_or_nums", 100.0,
          "NE adaptation gains of (C2), scalar or one per link or parameter: the rate is "
          "1/sigma_j (physical: of each link's mass at theta0)"),
    Field("trajectory.kind", "choice", "sinusoids", "sinusoids | surface-path",
          ("sinusoids", "surface-path")),
    Field("trajectory.center", "nums", None, "q2 centre, rad; default: q2 of nominal_q"),
    Field("trajectory.amplitude", "num_or_nums", 0.2,
          "rad; scalar or one per q2 joint (surface-path: stroke half-length, m)"),
    Field("trajectory.frequency", "num_or_nums", None,
          "Hz; scalar or one per q2 joint; a scalar f becomes f sqrt(1, 2, 3, 5, ...) so "
          "every joint moves at its own frequency; default 0.3 (surface-path: stroke frequency)"),
    Field("trajectory.harmonics", "int", 2,
          "sinusoids per joint (frequency, 1.618 x frequency, ...): more excitation"),
    Field("trajectory.duration", "pos", 10.0, "seconds"),
    Field("trajectory.ramp", "nonneg", 1.0,
          "seconds over which the motion fades in from rest (smooth start)"),
    Field("trajectory.embed", "bool", True,
          "embed the desired trajectory in NAME_traj.c; false (ne, le-online): no arrays, the "
          "caller passes ref to every NAME_step (NULL is ERR_NULL)"),
    Field("trajectory.path", "nums", None,
          "surface-path: tangent direction of a straight Cartesian stroke, 3 numbers"),
    Field("force.desired", "force", 10.0,
          "N along the surface normal (pressing is positive); a number, or a table "
          "{kind = \"ramp\" | \"sinusoid\", ...}"),
    Field("plant.payload_mass", "nonneg", 0.0, "kg, rigidly held at the contact frame"),
    Field("plant.payload_com", "vec3", [0.0, 0.0, 0.0], "payload centre of mass in that frame, m"),
    Field("plant.mass_scale", "num_or_nums", 1.0,
          "true link masses (and inertias) / URDF values; scalar or one per link"),
    Field("plant.friction", "num_or_nums", 0.0,
          "unmodelled viscous friction, N m s/rad; scalar or one per joint"),
    Field("sim.sensor", "choice", "ideal", "ideal | sampled", ("ideal", "sampled")),
    Field("sim.substeps", "int", 4, "RK4 substeps per control period in the sampled mode"),
    Field("sim.force_noise", "nonneg", 0.0, "force sensor noise std, N"),
    Field("sim.force_bias", "num", 0.0, "force sensor bias, N"),
    Field("sim.joint_noise", "nonneg", 0.0, "joint position noise std, rad"),
    Field("sim.delay", "nonneg_int", 0, "extra measurement delay, samples"),
    Field("sim.quantisation", "nonneg", 0.0, "joint encoder resolution, rad (0: none)"),
    Field("sim.seed", "nonneg_int", 0, "noise seed"),
    Field("table.storage", "choice", "dense", "le-desired table: dense | sparse | float32",
          ("dense", "sparse", "float32")),
    Field("table.decimation", "int", 1,
          "le-desired table: store every k-th sample and interpolate linearly between them"),
    # --- [mujoco]: the MuJoCo plant of `ahc simulate --plant mujoco` (docs/mujoco.md) ---
    Field("mujoco.timestep", "pos", 1e-4,
          "MuJoCo time step, s; must divide the control period 1 / controller.rate"),
    Field("mujoco.stiffness", "pos", 1e6,
          "normal contact stiffness, N/m (static penetration = force / stiffness)"),
    Field("mujoco.damping_ratio", "nonneg", 1.0,
          "contact damping relative to critical, for the robot's effective mass along the "
          "normal at the initial state"),
    Field("mujoco.impedance", "pos", 0.01,
          "MuJoCo solimp impedance d (dmin = dmax), 0 < d < 1: small keeps the contact a pure "
          "spring-damper; near 1 it passes a fraction d of any push straight through (rigid-like)"),
    Field("mujoco.friction", "nonneg", 0.0,
          "Coulomb friction coefficient at the contact (elliptic cone); 0: frictionless"),
    Field("mujoco.friction_softening", "pos", 1000.0,
          "friction rows damped this many times less than the normal row (pair "
          "solreffriction), with impratio this: a Coulomb-like friction whose normal force is "
          "the spring-damper law's; 1 is MuJoCo's default, whose elliptic cone then adds a "
          "normal force of about mu B v (B the normal damping, v the sliding speed) that "
          "pushes a sliding tip off the surface (docs/mujoco.md); from 1 to 1e6"),
    Field("mujoco.tip_radius", "pos", 0.005,
          "radius of the sphere at the contact point, m (the surface geoms are shrunk by it)"),
    Field("mujoco.initial", "choice", "preloaded",
          "preloaded: start at rest pressed in by f0 / stiffness, f0 the force that the torque "
          "held before the first tick makes on a rigid contact (the run starts in equilibrium "
          "along the normal, as on the reference plant) | surface: on the surface, unloaded",
          ("preloaded", "surface")),
    Field("build.profile", "choice", "portable",
          "compiler flags of `ahc build` and the generated Makefile and CMakeLists.txt: "
          "portable (C99, -O2: any compiler, any target) | native (also -O3 -march=native "
          "-ffp-contract=fast: this machine's vector units and fused multiply-adds; results "
          "move by rounding, about 1e-16)", ("portable", "native")),
    Field("build.real", "choice", "double",
          "the controller's number type: double | float (single precision, for MCUs with a "
          "single-precision FPU such as the Cortex-M4F: ne and le-online; the API takes and "
          "returns float; `ahc verify` and tests/test_embedded.py hold its step to 256 x 2^-24)",
          ("double", "float")),
)
FIELD_BY_KEY = {f.key: f for f in FIELDS}

# Inclusive bounds (None: open) of the fields that size the work: every one of them once ran
# for minutes into gigabytes (rate 1e9, duration 1e6, harmonics 1e9, newton_iterations 1e6) or
# emitted nonsense (rate 1e-300: DT 1e300). Checked in parse, shown in the README's spec table;
# element-wise for lists. The sizes they lead to are budgeted again where the work is done
# (the table at generate-c, the recorded series at simulate).
RANGES: dict[str, tuple] = {
    "controller.rate": (1.0, 1e5),
    "controller.newton_iterations": (1, 50),
    "trajectory.duration": (None, 3600.0),
    "trajectory.ramp": (None, 3600.0),
    "trajectory.frequency": (None, 10.0),
    "trajectory.harmonics": (1, 8),
    "sim.substeps": (1, 100),
    "sim.delay": (0, 1000),
    "table.decimation": (1, 1000),
    "limits.stale_samples": (2, 100000),
    "limits.contact_samples": (1, 100000),
    "limits.theta_step": (None, 1.0),
}


def _bound(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def range_text(key: str) -> str:
    """'from 1 to 100000', 'at most 3600', ... ('' for a field without a range)."""
    if key not in RANGES:
        return ""
    lo, hi = RANGES[key]
    if lo is None:
        return f"at most {_bound(hi)}"
    if hi is None:
        return f"at least {_bound(lo)}"
    return f"from {_bound(lo)} to {_bound(hi)}"


def _check_range(key: str, v) -> None:
    if v is None or key not in RANGES:
        return
    lo, hi = RANGES[key]
    for x in (v if isinstance(v, list) else [v]):
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            raise SpecError(f"spec field {key}: {x!r} is out of range ({range_text(key)})")
SECTIONS = sorted({f.key.split(".")[0] for f in FIELDS if "." in f.key})
CONSTRAINT_KEYS = {
    "plane": {"point": "vec3", "normal": "vec3"},
    "sphere": {"center": "vec3", "radius": "pos"},
    "cylinder": {"point": "vec3", "axis": "vec3", "radius": "pos"},
}


@dataclass(frozen=True)
class Surface:
    """One scalar constraint pi(p) = 0 whose gradient is the unit outward normal."""
    type: str
    point: tuple = (0.0, 0.0, 0.0)     # plane, cylinder: a point (on the plane, on the axis)
    normal: tuple = (0.0, 0.0, 1.0)    # plane: unit normal; cylinder: unit axis
    radius: float = 0.0                # sphere, cylinder


@dataclass
class Spec:
    """A checked spec. `values` maps every dotted key of FIELDS to its value (defaults filled);
    `raw` is the TOML as read (for the manifest and the hash)."""
    values: dict
    surfaces: list
    raw: dict
    text: str
    source: str
    extra: dict = field(default_factory=dict)

    def __getitem__(self, key: str):
        return self.values[key]

    @property
    def name(self) -> str:
        return self.values["name"]

    def vector(self, key: str, size: int, repeat: int = 1) -> np.ndarray:
        """A scalar-or-list field as `size` numbers. With repeat > 1 a list of size / repeat
        numbers is taken too, each repeated (one value per link of a per-parameter gain).
        Another length raises SpecError naming the field."""
        v = self.values[key]
        if isinstance(v, float):
            return np.full(size, v)
        v = np.asarray(v, float)
        if v.size == size:
            return v
        if repeat > 1 and v.size * repeat == size:
            return np.repeat(v, repeat)
        also = f" or {size // repeat} (one per link)" if repeat > 1 else ""
        raise SpecError(f"spec field {key}: has {v.size} values; expected a number or "
                        f"{size}{also}")

    @property
    def steps(self) -> int:
        """N: control steps t_k = k / rate, k = 0..N-1, covering [0, trajectory.duration]."""
        return desired_steps(self.values["trajectory.duration"], self.values["controller.rate"])

    @property
    def hash(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    @property
    def digest(self) -> str:
        """A hash of the fields as given (hash is the text's, and a spec parsed from a table,
        as verify's from a manifest, has none): the key of caches of what a spec derives."""
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True, default=repr).encode()
                              ).hexdigest()[:16]

    def with_overrides(self, pairs: list[str]) -> "Spec":
        """`section.key=value` pairs (value in TOML syntax), as `ahc simulate --set` gives them."""
        raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.raw.items()}
        for pair in pairs:
            key, eq, value = pair.partition("=")
            key = key.strip()
            if not eq or key not in FIELD_BY_KEY or FIELD_BY_KEY[key].kind == "constraints":
                raise SpecError(f"--set {pair!r}: expected section.key=value with a known key "
                                f"(e.g. gains.K_f=2.0)")
            try:
                parsed = tomllib.loads(f"v = {value.strip()}")["v"]
            except tomllib.TOMLDecodeError:
                parsed = value.strip()
            sec, _, name = key.rpartition(".")
            (raw.setdefault(sec, {}) if sec else raw)[name] = parsed
        out = parse(raw, text=self.text + "\n# overrides: " + " ".join(pairs), source=self.source)
        out.extra.update(self.extra)  # base_dir: a relative robot.urdf stays resolvable
        return out


def desired_steps(duration: float, rate: float) -> int:
    """Samples t_k = k / rate for k = 0..N-1 covering [0, duration]."""
    return int(np.floor(duration * rate + 1e-9)) + 1


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check(f: Field, v):
    """Return the value in canonical form or raise SpecError naming the field."""
    where = f"spec field {f.key}"
    k = f.kind
    if k == "ident":
        why = check_name(v)
        if why is not None:
            raise SpecError(f"{where}: {v!r} is not a usable controller name: {why}")
        return v
    if k == "str":
        if not isinstance(v, str) or not v:
            raise SpecError(f"{where}: expected a non-empty string, got {v!r}")
        return v
    if k == "choice":
        if v not in f.choices:
            raise SpecError(f"{where}: {v!r} is not one of {', '.join(f.choices)}")
        return v
    if k == "bool":
        if not isinstance(v, bool):
            raise SpecError(f"{where}: expected true or false, got {v!r}")
        return v
    if k == "auto_pos":
        if v == "auto":
            return v
        if not _num(v) or v <= 0:
            raise SpecError(f"{where}: expected \"auto\" or a positive number, got {v!r}")
        return float(v)
    if k == "effort":
        if v == "urdf":
            return v
        vals = [v] if _num(v) else v
        if not isinstance(vals, list) or not vals or not all(_num(x) and x > 0 for x in vals):
            raise SpecError(f"{where}: expected \"urdf\", a positive number or one per joint, "
                            f"got {v!r}")
        return float(v) if _num(v) else [float(x) for x in vals]
    if k in ("num", "pos", "nonneg"):
        if not _num(v):
            raise SpecError(f"{where}: expected a finite number, got {v!r}")
        if k == "pos" and v <= 0 or k == "nonneg" and v < 0:
            raise SpecError(f"{where}: expected a {'positive' if k == 'pos' else 'non-negative'} "
                            f"number, got {v!r}")
        return float(v)
    if k in ("int", "nonneg_int"):
        if not isinstance(v, int) or isinstance(v, bool) or v < (1 if k == "int" else 0):
            raise SpecError(f"{where}: expected a whole number >= {1 if k == 'int' else 0}, "
                            f"got {v!r}")
        return v
    if k in ("vec3", "nums"):
        if not isinstance(v, list) or not all(_num(x) for x in v) or not v:
            raise SpecError(f"{where}: expected a list of finite numbers, got {v!r}")
        if k == "vec3" and len(v) != 3:
            raise SpecError(f"{where}: expected 3 numbers, got {len(v)}")
        return [float(x) for x in v]
    if k == "num_or_nums":
        vals = [float(v)] if _num(v) else _check(Field(f.key, "nums", None, ""), v)
        if f.key in NONNEGATIVE_GAINS and min(vals) < 0:
            raise SpecError(f"{where}: must not be negative, got {v!r}")
        if f.key.startswith("gains.") and f.key not in NONNEGATIVE_GAINS and min(vals) <= 0:
            raise SpecError(f"{where}: gains must be positive, got {v!r}")
        if f.key == "plant.mass_scale" and min(vals) <= 0:      # a true link mass <= 0
            raise SpecError(f"{where}: every scale must be positive, got {v!r}")
        if f.key == "plant.friction" and min(vals) < 0:         # it would feed energy in
            raise SpecError(f"{where}: viscous friction must not be negative, got {v!r}")
        return vals[0] if _num(v) else vals
    if k == "names":
        if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
            raise SpecError(f"{where}: expected a list of joint names, got {v!r}")
        return list(v)
    if k == "joint_map":
        if not isinstance(v, dict) or not all(_num(x) for x in v.values()):
            raise SpecError(f"{where}: expected a table joint_name = value, got {v!r}")
        return {str(a): float(b) for a, b in v.items()}
    if k == "theta0":
        if v in ("urdf", "zero"):
            return v
        if _num(v) and v >= 0:
            return float(v)
        raise SpecError(f"{where}: expected \"urdf\", \"zero\" or a non-negative scale, got {v!r}")
    if k == "force":
        return _check_force(where, v)
    raise AssertionError(k)


def _check_force(where: str, v):
    if _num(v):
        v = {"kind": "constant", "value": v}
    if not isinstance(v, dict):
        raise SpecError(f"{where}: expected a number or a table with kind = ramp | sinusoid")
    kinds = {"constant": ("value",), "ramp": ("start", "end", "time"),
             "sinusoid": ("mean", "amplitude", "frequency")}
    kind = v.get("kind")
    if kind not in kinds:
        raise SpecError(f"{where}.kind: {kind!r} is not one of {', '.join(kinds)}")
    out = {"kind": kind}
    for key in kinds[kind]:
        if not _num(v.get(key)):
            raise SpecError(f"{where}.{key}: expected a number for a {kind} force, got "
                            f"{v.get(key)!r}")
        out[key] = float(v[key])
    unknown = set(v) - set(kinds[kind]) - {"kind"}
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} for a {kind} force")
    if kind == "ramp" and out["time"] <= 0:
        raise SpecError(f"{where}.time: the ramp time must be positive")
    lowest = {"constant": lambda: out["value"], "ramp": lambda: min(out["start"], out["end"]),
              "sinusoid": lambda: out["mean"] - abs(out["amplitude"])}[kind]()
    if lowest < 0:
        raise SpecError(f"{where}: the desired normal force goes down to {lowest:g} N; it must "
                        f"not be negative (positive presses on the surface, a contact cannot "
                        f"pull)")
    return out


def _check_surface(i: int, tbl) -> Surface:
    where = f"spec field constraint[{i}]" if i >= 0 else "spec field constraint"
    if not isinstance(tbl, dict):
        raise SpecError(f"{where}: expected a table with type = plane | sphere | cylinder")
    typ = tbl.get("type")
    if typ not in CONSTRAINT_KEYS:
        raise SpecError(f"{where}.type: {typ!r} is not one of {', '.join(SURFACES)}")
    keys = CONSTRAINT_KEYS[typ]
    unknown = set(tbl) - set(keys) - {"type"}
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} for a {typ} "
                        f"(it takes {', '.join(keys)})")
    vals = {}
    for key, kind in keys.items():
        if key not in tbl:
            raise SpecError(f"{where}.{key}: missing; a {typ} needs {', '.join(keys)}")
        vals[key] = _check(Field(f"{where[11:]}.{key}", kind, None, ""), tbl[key])
    for key in ("normal", "axis"):
        if key in vals:
            nrm = math.sqrt(sum(x * x for x in vals[key]))
            if nrm < 1e-9:
                raise SpecError(f"{where}.{key}: must not be the zero vector")
            vals[key] = [x / nrm for x in vals[key]]
    if typ == "plane":
        return Surface("plane", tuple(vals["point"]), tuple(vals["normal"]))
    if typ == "sphere":
        return Surface("sphere", tuple(vals["center"]), radius=vals["radius"])
    return Surface("cylinder", tuple(vals["point"]), tuple(vals["axis"]), vals["radius"])


def parse(raw: dict, text: str = "", source: str = "<spec>") -> Spec:
    """Check a TOML document (as a dict) against FIELDS; fill defaults."""
    if not isinstance(raw, dict):
        raise SpecError("spec: expected a TOML document")
    known_top = {f.key for f in FIELDS if "." not in f.key} | set(SECTIONS)
    for key in raw:
        if key not in known_top:
            raise SpecError(f"spec: unknown section or field {key!r} (known: "
                            f"{', '.join(sorted(known_top))})")
    for sec in SECTIONS:
        if sec in raw:
            if not isinstance(raw[sec], dict):
                raise SpecError(f"spec field {sec}: expected a table [{sec}]")
            for key in raw[sec]:
                if f"{sec}.{key}" not in FIELD_BY_KEY:
                    names = [f.key.split('.', 1)[1] for f in FIELDS if f.key.startswith(sec + ".")]
                    raise SpecError(f"spec field {sec}.{key}: unknown (known in [{sec}]: "
                                    f"{', '.join(names)})")
    values = {}
    for f in FIELDS:
        if f.kind == "constraints":
            continue
        sec, _, name = f.key.rpartition(".")
        tbl = raw.get(sec, {}) if sec else raw
        if name in tbl:
            values[f.key] = _check(f, tbl[name])
            _check_range(f.key, values[f.key])
        elif f.default is REQUIRED:
            raise SpecError(f"spec field {f.key}: missing ({f.doc})")
        else:   # defaults take the canonical form of given values (force.desired: a table)
            values[f.key] = None if f.default is None else _check(f, copy.deepcopy(f.default))
    cons = raw.get("constraint")
    if cons is None:
        raise SpecError("spec field constraint: missing; add a [constraint] table "
                        "(type = plane | sphere | cylinder)")
    if isinstance(cons, list):
        if not cons:
            raise SpecError("spec field constraint: the array of tables is empty")
        surfaces = [_check_surface(i, c) for i, c in enumerate(cons)]
    else:
        surfaces = [_check_surface(-1, cons)]
    if len(surfaces) > 3:
        raise SpecError("spec field constraint: at most 3 constraints on a contact point")
    if not values["trajectory.embed"] and values["controller.scheme"] == "le-desired":
        raise SpecError("spec field trajectory.embed: le-desired needs its embedded table; "
                        "false is for ne and le-online")
    if values["build.real"] == "float" and values["controller.scheme"] == "le-desired":
        raise SpecError("spec field build.real: \"float\" is for ne and le-online (le-desired's "
                        "table has its own table.storage = \"float32\")")
    return Spec(values=values, surfaces=surfaces, raw=raw, text=text, source=source)


def fields_markdown() -> str:
    """The README's table of spec fields, written from FIELDS."""
    rows = ["| field | default | meaning |", "| --- | --- | --- |"]
    for f in FIELDS:
        d = ("required" if f.default is REQUIRED else "—" if f.default is None
             else str(f.default).lower() if isinstance(f.default, bool)     # TOML's spelling
             else repr(f.default).replace("'", '"'))
        rng = range_text(f.key)
        rows.append(f"| `{f.key}` | {d} | {f.doc}{'; ' + rng if rng else ''} |")
    return "\n".join(rows)


# --- built-in examples ---------------------------------------------------------------------

def examples() -> list[str]:
    """Names of the built-in specs shipped with the package."""
    folder = resources.files("codegen") / "specs"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def example_text(name: str) -> str:
    if name not in examples():
        raise SpecError(f"example {name!r}: unknown; built-in examples: {', '.join(examples())}")
    return (resources.files("codegen") / "specs" / f"{name}.toml").read_text()


def load(source: str | Path) -> Spec:
    """A spec from a file path or a built-in example name."""
    path = Path(source)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise SpecError(f"spec file {str(path)!r}: not found")
        text, src = path.read_text(), str(path)
    elif str(source) in examples():
        text, src = example_text(str(source)), f"example:{source}"
    else:
        raise SpecError(f"spec {str(source)!r}: neither a file nor a built-in example "
                        f"({', '.join(examples())})")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"spec {src}: malformed TOML: {e}") from None
    spec = parse(raw, text=text, source=src)
    if src.startswith(("/", ".")) or not src.startswith("example:"):
        spec.extra["base_dir"] = str(path.resolve().parent)
    return spec
