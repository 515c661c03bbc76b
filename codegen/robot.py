"""The robot: a URDF parsed by Pinocchio, locked joints removed, turned into a plain serial-chain
description (joint axes, placements, 10 inertial parameters a link) that the CasADi graphs are
built from. The Pinocchio model is kept beside it as the independent oracle.

Conventions (Pinocchio's, so the oracle compares one to one):
- joint i's frame is placed in its parent joint's frame by (R_i, p_i); its motion is about/along
  `axis_i` in its own frame;
- theta_i = (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz), the inertia about the
  joint frame origin, in the joint frame (Pinocchio's toDynamicParameters);
- continuous joints are plain angles here; `pin_q` maps to Pinocchio's (cos, sin) pair.
"""
from __future__ import annotations

import hashlib
import math
import sysconfig
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import SpecError

# Built-in model name -> path under example-robot-data's robots/ folder (or package data).
ERD_MODELS = {
    "panda": "panda_description/urdf/panda.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
}
SHIPPED_MODELS = ("planar2", "planar3")
BUILTIN_MODELS = SHIPPED_MODELS + tuple(ERD_MODELS)

_REVOLUTE = {"JointModelRX": "x", "JointModelRY": "y", "JointModelRZ": "z",
             "JointModelRUBX": "x", "JointModelRUBY": "y", "JointModelRUBZ": "z"}
_PRISMATIC = {"JointModelPX": "x", "JointModelPY": "y", "JointModelPZ": "z"}
_AXES = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}


@dataclass
class Robot:
    urdf: str                      # resolved path
    pin_model: pin.Model           # reduced: locked joints removed
    joint_names: list              # n
    kinds: list                    # "revolute" | "prismatic" per joint
    continuous: list               # bool per joint (Pinocchio stores cos, sin)
    axes: np.ndarray               # (n, 3) unit axis in the joint frame
    R: np.ndarray                  # (n, 3, 3) joint frame in parent joint frame
    p: np.ndarray                  # (n, 3)
    theta: np.ndarray              # (n, 10) inertial parameters from the URDF
    contact_joint: int             # index (0..n-1) of the joint whose frame carries the point
    contact_R: np.ndarray          # (3, 3) contact frame in that joint frame
    contact_p: np.ndarray          # (3,) contact point in that joint frame
    gravity: np.ndarray            # (3,) in the base frame
    lower: np.ndarray              # (n,) position limits (-inf/inf where none)
    upper: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def digest(self) -> str:
        """A hash of the numbers the symbolic model is built from (a URDF file may change under
        the same path): the keys of the caches of derived models."""
        parts = [np.asarray(x, float).ravel() for x in (
            self.R, self.p, self.axes, self.theta, self.contact_R, self.contact_p, self.gravity,
            [self.contact_joint], self.lower, self.upper, self.velocity_limit, self.effort_limit)]
        kinds = "".join(k[0] for k in self.kinds).encode()
        return hashlib.sha256(np.concatenate(parts).tobytes() + kinds).hexdigest()[:16]

    def pin_q(self, q: np.ndarray) -> np.ndarray:
        """Our q (angles, positions) -> Pinocchio's configuration vector."""
        out = np.zeros(self.pin_model.nq)
        for i, jm in enumerate(self.pin_model.joints[1:]):
            if self.continuous[i]:
                out[jm.idx_q], out[jm.idx_q + 1] = np.cos(q[i]), np.sin(q[i])
            else:
                out[jm.idx_q] = q[i]
        return out

    def inertia_conditions(self, qs: np.ndarray) -> np.ndarray:
        """(N,) the condition number of the joint-space inertia M(q) (URDF parameters) at each
        row of qs (N, n): how close each configuration is to one that moves no mass."""
        data = self.pin_model.createData()
        Ms = np.array([pin.crba(self.pin_model, data, self.pin_q(q)) for q in qs])
        lam = np.linalg.eigvalsh(Ms, UPLO="U")         # crba fills the upper triangle
        return lam[:, -1] / np.maximum(lam[:, 0], 1e-300)

    def theta_vector(self) -> np.ndarray:
        """(10 n,) URDF parameters, stacked link by link."""
        return self.theta.reshape(-1).copy()


def models_dir() -> Path:
    """example-robot-data installs its robots under <site-packages>/cmeel.prefix/share."""
    for base in (sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]):
        d = Path(base) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if d.is_dir():
            return d
    raise SpecError("robot.urdf: example-robot-data is not installed "
                    "(pip install example-robot-data)")


def resolve_urdf(name: str, base_dir: str | None = None) -> Path:
    if name in SHIPPED_MODELS:
        return Path(str(resources.files("codegen") / "robots" / f"{name}.urdf"))
    if name in ERD_MODELS:
        return models_dir() / ERD_MODELS[name]
    path = Path(name)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if not path.is_file():
        raise SpecError(f"spec field robot.urdf: {name!r} is neither a built-in model "
                        f"({', '.join(BUILTIN_MODELS)}) nor an existing file")
    return path


# Sanity ceilings of URDF inertial values (kg, kg m^2): finite but absurd values (1e300) would
# turn into estimates that overflow in the controller.
MASS_MAX = 1e6
INERTIA_MAX = 1e6
_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


def static_links(root: ET.Element, locked) -> set[str]:
    """The links that never move: every joint between them and the root is fixed or locked
    (a mobile base's antennas, the wheels once locked). Their inertia is in no dynamics."""
    parent = {j.find("child").get("link"): (j.find("parent").get("link"), j.get("name"),
                                            j.get("type"))
              for j in root.iter("joint")
              if j.find("child") is not None and j.find("parent") is not None}
    out = set()
    for link in root.iter("link"):
        name, seen = link.get("name"), set()
        while name in parent and name not in seen:
            seen.add(name)
            up, joint, kind = parent[name]
            if kind != "fixed" and joint not in locked:
                break
            name = up
        else:
            out.add(link.get("name"))
    return out


def check_inertials(path: Path, locked=()) -> None:
    """SpecError naming the link for a non-physical <inertial> in the URDF's XML: a mass that is
    not a finite number >= 0 (0 is a massless link such as a tool flange), an inertia that is not
    finite, or whose principal moments are negative or break the triangle inequality
    (I1 <= I2 + I3), or a non-finite COM origin. Read from the XML itself: urdfdom drops an
    inertial with mass="nan" without a word, and Pinocchio takes a negative mass. Links that
    never move (`static_links`, with the joints `locked`) are not checked: vendor URDFs carry
    rounding noise there (tiago's base_antenna_left_link: a moment of -3.5e-8 kg m^2)."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise SpecError(f"spec field robot.urdf: {path} could not be parsed: {e}") from None
    static = static_links(root, set(locked))
    for link in root.iter("link"):
        inertial = link.find("inertial")
        if inertial is None or link.get("name") in static:
            continue
        where = f"spec field robot.urdf: link {link.get('name')!r} of {path.name}"

        def number(elem, attr: str, default=None) -> float:
            raw = None if elem is None else elem.get(attr)
            tag = "<inertial>" if elem is None else f"<{elem.tag}>"
            if raw is None:
                if default is None:
                    raise SpecError(f"{where}: {tag} has no {attr}")
                return default
            try:
                x = float(raw)
            except ValueError:
                raise SpecError(f"{where}: {tag} {attr}={raw!r} is not a number") from None
            if not math.isfinite(x):
                raise SpecError(f"{where}: {tag} {attr}={raw!r} is not finite")
            return x

        if inertial.find("mass") is None:
            raise SpecError(f"{where}: <inertial> has no <mass>")
        mass = number(inertial.find("mass"), "value")
        if mass < 0 or mass > MASS_MAX:
            raise SpecError(f"{where}: mass {mass!r} kg is not physical (0 to {MASS_MAX:g} kg; "
                            f"0 for a massless link)")
        origin = inertial.find("origin")
        for attr in ("xyz", "rpy"):
            raw = "0 0 0" if origin is None else origin.get(attr, "0 0 0")
            try:
                vals = [float(x) for x in raw.split()]
            except ValueError:
                vals = []
            if len(vals) != 3 or not all(math.isfinite(x) for x in vals):
                raise SpecError(f"{where}: inertial origin {attr}={raw!r} is not 3 finite numbers")
        elem = inertial.find("inertia")
        v = {k: number(elem, k, 0.0) for k in _INERTIA_KEYS}
        I = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]],
                      [v["ixz"], v["iyz"], v["izz"]]])
        if np.max(np.abs(I)) > INERTIA_MAX:
            raise SpecError(f"{where}: inertia entries above {INERTIA_MAX:g} kg m^2 are not "
                            f"physical")
        e = np.linalg.eigvalsh(I)                      # ascending principal moments
        tol = 1e-6 * max(abs(e[-1]), 0.0) + 1e-12      # URDF values are rounded
        if e[0] < -tol or e[2] > e[0] + e[1] + tol:
            raise SpecError(f"{where}: the inertia is not physical: principal moments "
                            f"{', '.join(f'{x:.6g}' for x in e)} kg m^2 must be >= 0 and each at "
                            f"most the sum of the other two")


def _joint_kind(jm, jname: str) -> tuple[str, np.ndarray, bool]:
    name = jm.shortname()
    if jm.nv > 1:       # floating, planar, spherical: robot.locked_joints cannot hold them
        raise SpecError(f"robot.urdf: joint {jname!r} is a {jm.nv}-DOF joint ({name}); ahc "
                        f"takes single-axis joints and cannot lock a multi-axis one: give a URDF "
                        f"without it (a floating base: the arm fixed at its root link)")
    if name in _REVOLUTE:
        return "revolute", _AXES[_REVOLUTE[name]], name.startswith("JointModelRUB")
    if name in _PRISMATIC:
        return "prismatic", _AXES[_PRISMATIC[name]], False
    if name in ("JointModelRevoluteUnaligned", "JointModelRevoluteUnboundedUnaligned"):
        ax = np.array(jm.extract().axis, dtype=float)
        return "revolute", ax / np.linalg.norm(ax), "Unbounded" in name
    if name == "JointModelPrismaticUnaligned":
        ax = np.array(jm.extract().axis, dtype=float)
        return "prismatic", ax / np.linalg.norm(ax), False
    raise SpecError(f"robot.urdf: joint type {name} is not supported (revolute, continuous and "
                    f"prismatic joints only; lock the others with robot.locked_joints)")


def _snap(R: np.ndarray) -> np.ndarray:
    """Round rotation entries within 1e-14 of 0 or +-1 (rpy rounding, e.g. 2.2e-16 in Panda's
    URDF) to the exact value, so CasADi drops the terms they multiply. Real small values (UR5 has
    4.9e-12) are kept: snapping those would move the model away from Pinocchio's."""
    out = R.copy()
    for target in (-1.0, 0.0, 1.0):
        out[np.abs(out - target) < 1e-14] = target
    return out


def _frame_id(model: pin.Model, frame: str, path: Path) -> int:
    """The frame robot.frame names. It names a link, so among frames of that name the BODY one
    is taken: vendor URDFs often give a fixed joint the name of its child link, and Pinocchio's
    getFrameId then fails with 'Several frames match the filter'."""
    ids = [i for i, f in enumerate(model.frames) if f.name == frame]
    if not ids:
        names = list(dict.fromkeys(f.name for f in model.frames[1:]))
        raise SpecError(f"spec field robot.frame: no frame {frame!r} in {path.name} "
                        f"(frames: {', '.join(names)})")
    if len(ids) == 1:
        return ids[0]
    body = [i for i in ids if model.frames[i].type == pin.FrameType.BODY]
    if len(body) == 1:
        return body[0]
    kinds = ", ".join(f"{str(model.frames[i].type).rsplit('.', 1)[-1]} (parent joint "
                      f"{model.names[model.frames[i].parentJoint]!r})" for i in ids)
    raise SpecError(f"spec field robot.frame: {frame!r} names {len(ids)} frames of {path.name} "
                    f"and not exactly one link: {kinds}; rename one in the URDF")


LOCKED_SUFFIX = "__locked"


def _rename_shared_joint_frames(model: pin.Model, joint_ids: list[int]) -> None:
    """Rename each locked joint (and its joint frame) whose name a link also carries: Pinocchio
    looks the joint's frame up by name alone when it locks it, and a vendor URDF's link and
    joint often share one ("gripper" in so100.urdf), which it refuses as ambiguous."""
    for jid in joint_ids:
        name = model.names[jid]
        if sum(f.name == name for f in model.frames) < 2:
            continue
        model.names[jid] = name + LOCKED_SUFFIX
        for i, f in enumerate(model.frames):
            if f.name == name and f.type == pin.FrameType.JOINT:
                f.name = name + LOCKED_SUFFIX
                model.frames[i] = f


def load_robot(urdf: str, locked_joints: dict, frame: str, offset,
               base_dir: str | None = None) -> Robot:
    path = resolve_urdf(urdf, base_dir)
    check_inertials(path, locked_joints)
    try:
        full = pin.buildModelFromUrdf(str(path))
    except Exception as e:  # Pinocchio raises plain RuntimeError/ValueError on bad XML
        raise SpecError(f"spec field robot.urdf: {path} could not be parsed: "
                        f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    names = list(full.names)
    q_ref = pin.neutral(full)
    lock_ids = []
    for jname, value in locked_joints.items():
        if jname not in names[1:]:
            raise SpecError(f"spec field robot.locked_joints: no joint {jname!r} in {path.name} "
                            f"(joints: {', '.join(names[1:])})")
        jid = full.getJointId(jname)
        jm = full.joints[jid]
        if jm.nq == 2:  # continuous joint: cos, sin
            q_ref[jm.idx_q], q_ref[jm.idx_q + 1] = np.cos(value), np.sin(value)
        elif jm.nq == 1:
            lo, hi = full.lowerPositionLimit[jm.idx_q], full.upperPositionLimit[jm.idx_q]
            if lo < hi and not lo - 1e-9 <= value <= hi + 1e-9:    # lo < hi: the URDF has limits
                raise SpecError(f"spec field robot.locked_joints: {jname} = {value:g} is outside "
                                f"its limits [{lo:g}, {hi:g}]")
            q_ref[jm.idx_q] = value
        else:
            raise SpecError(f"spec field robot.locked_joints: joint {jname!r} is a "
                            f"{jm.nv}-DOF joint ({jm.shortname()}); only single-axis joints "
                            f"lock: give a URDF without it (a floating base: the arm fixed at "
                            f"its root link)")
        lock_ids.append(jid)
    _rename_shared_joint_frames(full, lock_ids)
    model = pin.buildReducedModel(full, sorted(lock_ids), q_ref) if lock_ids else full
    n = model.njoints - 1
    if n < 2:
        raise SpecError(f"robot.urdf: {path.name} has {n} movable joint(s) after locking; "
                        f"at least 2 are needed")
    for j in range(2, model.njoints):
        if model.parents[j] != j - 1:      # j starts a branch beside the one j - 1 is on
            at = model.names[model.parents[j]] if model.parents[j] else "the base"
            raise SpecError(f"robot.urdf: {path.name} is not a serial chain: joints "
                            f"{model.names[j - 1]!r} and {model.names[j]!r} are on two branches "
                            f"from {at}; lock the joints of the branch the task does not use "
                            f"with robot.locked_joints")
    kinds, axes, cont = [], [], []
    for jm, jname in zip(model.joints[1:], model.names[1:]):
        k, ax, c = _joint_kind(jm, jname)
        kinds.append(k), axes.append(ax), cont.append(c)
    fr = model.frames[_frame_id(model, frame, path)]
    if fr.parentJoint == 0:
        raise SpecError(f"spec field robot.frame: {frame!r} is fixed to the base; choose a frame "
                        f"on the moving chain")
    offset = np.asarray(offset, dtype=float)
    lo = np.array(model.lowerPositionLimit, dtype=float)
    hi = np.array(model.upperPositionLimit, dtype=float)
    lower, upper = np.full(n, -np.inf), np.full(n, np.inf)
    for i, jm in enumerate(model.joints[1:]):
        # lower = upper (URDF's default 0, 0 when <limit> gives only effort and velocity, as in
        # double_pendulum.urdf) reads as no position limit, not as a joint that cannot move
        if not cont[i] and lo[jm.idx_q] < hi[jm.idx_q]:
            lower[i], upper[i] = lo[jm.idx_q], hi[jm.idx_q]
    return Robot(
        urdf=str(path), pin_model=model, joint_names=list(model.names)[1:],
        kinds=kinds, continuous=cont, axes=np.array(axes),
        R=_snap(np.array([model.jointPlacements[j].rotation for j in range(1, n + 1)])),
        p=np.array([model.jointPlacements[j].translation for j in range(1, n + 1)]),
        theta=np.array([model.inertias[j].toDynamicParameters() for j in range(1, n + 1)]),
        contact_joint=fr.parentJoint - 1,
        contact_R=np.array(fr.placement.rotation),
        contact_p=np.array(fr.placement.act(offset)),
        gravity=np.array(model.gravity.linear),
        lower=lower, upper=upper,
        velocity_limit=np.array([model.velocityLimit[jm.idx_v] for jm in model.joints[1:]]),
        effort_limit=np.array([model.effortLimit[jm.idx_v] for jm in model.joints[1:]]),
    )
