"""A spec made concrete: the robot, the surfaces, the partition, and the checks that need the
robot's sizes (n, r, m). `build` is the one entry point the CLI, the emitters and the harness
use, so every size error is reported the same way before anything is written."""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import constraint, dynamics, estimates, ne
from .errors import SpecError
from .robot import Robot, load_robot
from .spec import Spec

_NON_FLOPS = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_PARAMETER, ca.OP_ASSIGN}


@dataclass
class Model:
    spec: Spec
    robot: Robot
    surfaces: list
    part: "constraint.Partition"
    nominal_q: np.ndarray     # spec's nominal_q projected onto the surface (q1 by Newton)

    @property
    def n(self) -> int:
        return self.robot.n

    @property
    def r(self) -> int:
        return len(self.surfaces)

    @property
    def m(self) -> int:
        return self.n - self.r

    @property
    def p(self) -> int:
        return 10 * self.n

    @property
    def n_estimates(self) -> int:
        """Length of theta-hat: 2p for the paper's split estimates, p when shared."""
        return 2 * self.p if self.spec["controller.estimates"] == "split" else self.p

    def gain(self, key: str) -> np.ndarray:
        """A scalar-or-list field of SIZES as a vector (lengths were checked in build)."""
        return _vector(self.spec, key, self.n, self.r)

    def theta0(self) -> np.ndarray:
        """Initial estimates per controller.theta0 (codegen.estimates), stacked as the
        controller holds them."""
        base = estimates.initial(self.spec, self.robot.theta_vector())
        return np.tile(base, 2) if self.spec["controller.estimates"] == "split" else base

    def functions(self) -> dict:
        """The CasADi Functions of the symbolic model, for `ahc model` and the tests."""
        n, rob = self.n, self.robot
        q = ca.SX.sym("q", n)
        dq2 = ca.SX.sym("dq2", self.m)
        cq = constraint.constraint_quantities(rob, self.surfaces, self.part, q, dq2)
        fs = dict(dynamics.functions(rob))
        fs["phi"] = ca.Function("phi", [q], [cq["phi"]], ["q"], ["phi"])
        fs["E"] = ca.Function("E", [q], [cq["E"]], ["q"], ["E"])
        fs["F"] = ca.Function("F", [q, dq2], [cq["F"]], ["q", "dq2"], ["F"])
        fs.update(ne.functions(rob))
        return fs


def flops(f: ca.Function) -> int:
    """Floating-point operations of an SX Function (inputs, outputs, constants not counted)."""
    return sum(1 for k in range(f.n_instructions()) if f.instruction_id(k) not in _NON_FLOPS)


# Scalar-or-list fields: what a list counts, and (per-parameter gains) how many parameters
# a per-link value covers.
SIZES = {
    "gains.K_p": ("q2 joint", 1), "gains.K_v": ("q2 joint", 1), "gains.K_f": ("constraint", 1),
    "gains.K_fi": ("constraint", 1), "gains.Gamma": ("parameter", 10),
    "gains.sigma_j": ("parameter", 10), "trajectory.center": ("q2 joint", 1),
    "trajectory.amplitude": ("q2 joint", 1), "trajectory.frequency": ("q2 joint", 1),
    "plant.mass_scale": ("link", 1), "plant.friction": ("joint", 1),
    "limits.effort": ("joint", 1),
}


def _vector(spec: Spec, key: str, n: int, r: int) -> np.ndarray:
    what, repeat = SIZES[key]
    size = {"q2 joint": n - r, "constraint": r, "link": n, "joint": n, "parameter": 10 * n}
    return spec.vector(key, size[what], repeat)


def build(spec: Spec) -> Model:
    """Load the robot and check every size-dependent field of the spec."""
    rob = load_robot(spec["robot.urdf"], spec["robot.locked_joints"], spec["robot.frame"],
                     spec["robot.offset"], spec.extra.get("base_dir"))
    n, r = rob.n, len(spec.surfaces)
    if r >= n:
        raise SpecError(f"spec field constraint: {r} constraints leave no free motion for "
                        f"{n} joints (need r < n)")
    nq = spec["robot.nominal_q"]
    if len(nq) != n:
        raise SpecError(f"spec field robot.nominal_q: has {len(nq)} values; the robot has {n} "
                        f"joints after locking ({', '.join(rob.joint_names)})")
    nq = np.array(nq)
    outside = [rob.joint_names[i] for i in range(n) if not rob.lower[i] - 1e-9 <= nq[i]
               <= rob.upper[i] + 1e-9]
    if outside:
        raise SpecError(f"spec field robot.nominal_q: outside the joint limits at "
                        f"{', '.join(outside)}")
    for key in SIZES:
        if spec[key] is not None and not isinstance(spec[key], str):    # "urdf": no length
            _vector(spec, key, n, r)    # raises on a wrong length
    constraint.surface_check(rob, spec.surfaces, nq)
    part = constraint.choose_partition(rob, spec.surfaces, nq, spec["partition.dependent"])
    nominal = nq.copy()
    nominal[part.dep] = _omega(rob, spec.surfaces, part, nq[part.ind], nq[part.dep],
                               spec["controller.newton_iterations"])
    return Model(spec=spec, robot=rob, surfaces=spec.surfaces, part=part, nominal_q=nominal)


def _omega(rob, surfaces, part, q2, q1_guess, iterations: int) -> np.ndarray:
    """q1 = Omega(q2) numerically, through the same Newton graph (and iteration count) the C
    code uses."""
    s2, s1 = ca.SX.sym("q2", len(part.ind)), ca.SX.sym("q1", len(part.dep))
    f = ca.Function("Omega", [s2, s1], [constraint.omega_newton(rob, surfaces, part, s2, s1, iterations)])
    return np.array(f(q2, q1_guess)).reshape(-1)


def phi1_min_sv(model: Model, q: np.ndarray) -> float:
    """Smallest singular value of Phi1 at q (numpy's SVD of the CasADi Phi1)."""
    qs = ca.SX.sym("q", model.n)
    cq = constraint.constraint_quantities(model.robot, model.surfaces, model.part, qs,
                                          ca.SX.zeros(model.m))
    phi1 = np.array(ca.Function("Phi1", [qs], [cq["Phi1"]])(q))
    return float(np.linalg.svd(phi1, compute_uv=False).min())


def summary(model: Model) -> str:
    """The text of `ahc model`: sizes, names, partition, conditioning, operation counts."""
    rob, part = model.robot, model.part
    sv = phi1_min_sv(model, model.nominal_q)
    lines = [
        f"model {model.spec.name}  ({rob.urdf})",
        f"  n = {model.n} joints, r = {model.r} constraints, m = {model.m} free, "
        f"p = {model.p} parameters ({model.n_estimates} estimates, "
        f"{model.spec['controller.estimates']})",
        f"  joints: {', '.join(rob.joint_names)}",
        f"  q1 (dependent):   {', '.join(rob.joint_names[i] for i in part.dep)}",
        f"  q2 (independent): {', '.join(rob.joint_names[i] for i in part.ind)}",
        f"  smallest singular value of Phi1 at nominal_q: {sv:.4g}",
        f"  scheme {model.spec['controller.scheme']} at {model.spec['controller.rate']:g} Hz",
        "  CasADi functions (instructions / flops):",
    ]
    for name, f in model.functions().items():
        lines.append(f"    {name:<12} {f.n_instructions():>8} / {flops(f):>8}")
    return "\n".join(lines)
