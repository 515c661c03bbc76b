"""An independent plant: the robot of a spec in MuJoCo, with a one-sided, compliant, frictional
contact between a small sphere at the contact point and the surface (`--plant mujoco`).

The reference plant (harness.oracle.plant) enforces the same bilateral constraint phi(q) = 0
that the controller assumes. Here nothing does: the tip can press in, slide with friction and
lift off, and the force the controller reads is what MuJoCo's contact solver produces.

Model (written as MJCF from the Robot description, not imported from the URDF, so that locked
joints, merged fixed links and the true-plant changes are exactly those of the reference side):
- one body a joint of q, placed by (R_i, p_i), hinge or slide along axis_i, with the plant's TRUE
  inertial parameters (harness.oracle.plant.true_theta: plant.mass_scale and the payload);
  theta holds the inertia about the joint origin, MJCF wants it about the centre of mass;
- joint damping = plant.friction (MuJoCo's passive damper is -D dq: the reference plant's term);
  armature, joint stiffness, frictionloss 0, no joint limits (the reference plant has none);
- no meshes; one geom on the robot: a sphere of radius mujoco.tip_radius centred at the contact
  point. The surface geoms are shrunk by that radius (plane moved in along its normal, sphere and
  cylinder radius R - rho), so MuJoCo's signed distance is phi(q) and the normal force passes
  through the contact point, as in the controller's point-contact model;
- contacts only through explicit <pair>s tip-surface (every geom has contype = conaffinity = 0).

Contact law. MuJoCo's soft constraint (Computation chapter, "soft constraints"): for the normal
row, with residual r (the signed distance), its rate v, the normal acceleration a1 = J ddq
(MuJoCo's constraint acceleration has no dJ/dt dq term; tests/test_mujoco.py checks the law),
impedance d (solimp with dmin = dmax = d), and solref = (-k_s, -b_s) (direct stiffness and
damping), the force satisfies  R f = a_ref - a1,  a_ref = -(b_s/d) v - (k_s/d) r,
R = (1 - d)/d A^, where A^ is MuJoCo's constant approximation of the inverse inertia at the
contact (efc_diagA, from body_invweight0). In newtons and metres:
    f = -K r - B v - m_a a1,   K = k_s / ((1-d) A^),  B = b_s / ((1-d) A^),  m_a = d / ((1-d) A^).
So choosing k_s = K (1-d) A^, b_s = B (1-d) A^ gives a contact of static stiffness K
(mujoco.stiffness, N/m: penetration = force / K) and damping B = 2 zeta sqrt(K (m_n + m_a))
(mujoco.damping_ratio zeta, m_n the robot's effective mass along the normal at the initial
state), plus a virtual mass m_a that small d (mujoco.impedance) makes negligible. Large d makes
MuJoCo's contact rigid-like instead (it passes a fraction d of any push straight through).
Friction: an elliptic cone with coefficient mujoco.friction (MuJoCo's regularised Coulomb law).
The two friction rows are soft constraints too, with direct damping b_T (pair solreffriction)
and impedance R_T = R / impratio, so below the cone, in newtons,
    f_T = -B_T v_t - m_T a_t,   B_T = B (b_T / b_s) impratio,   m_T = m_a impratio
(v_t, a_t the contact point's slip velocity and acceleration). While sliding MuJoCo's solver
projects the unconstrained pair (f_N*, f_T*) on the cone in the metric of R, which gives
    f_N = (f_N* + mu f_T* / impratio) / (1 + mu^2 / impratio),
f_N* the normal row's own law above: a normal force beyond the law of about mu f_T* / impratio.
With MuJoCo's defaults (b_T = b_s, impratio 1) the friction is viscous with the normal row's
damping B below the cone and that excess is about mu B v_t: tens of newtons at a few cm/s, so
a sliding tip is pushed off the surface (docs/mujoco.md, "Friction"). The plant sets b_T = b_s / X
and impratio = X, X = mujoco.friction_softening: B_T stays B, the excess is X times smaller
(mu B v_t / X), and the rows' virtual mass m_T = X m_a makes them nearly rigid below the cone
(impedance X d / (X d + 1 - d), 0.91 at d = 0.01, X = 1000): stick, or slide with mu f, i.e.
Coulomb's law. X = 1 is MuJoCo's default.

Measured force: mj_contactForce of each tip-surface contact, turned into the world frame and
projected on the surface's outward normal at the contact point (newtons, pressing positive; 0
when the tip is off the surface). Tangential force: the rest of the contact force.

Stepping: MuJoCo's semi-implicit Euler at mujoco.timestep (a divisor of the control period),
the torque applied as qfrc_applied and held over the period. The state is (qpos, qvel) = (q, dq)
in URDF order (hinges are plain angles, like our continuous joints).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from codegen.errors import SpecError
from codegen.spec import Spec, Surface
from harness.oracle.plant import Plant, Response, true_theta
from harness.oracle.reference import Reference

try:
    import mujoco
except ImportError:     # an optional dependency: only `--plant mujoco` needs it
    mujoco = None

TIP = "ahc_tip"
SURFACE = "ahc_surface"
CYLINDER_HALF_LENGTH = 2.0      # m; MuJoCo's cylinder is finite, ours is not
PLANE_SIZE = 2.0                # m, drawing size only (a MuJoCo plane collides everywhere)
SOLVER_TOLERANCE = 1e-10        # Newton solver; default 1e-8 leaves visible force noise
STABLE_OMEGA_H = 0.5            # semi-implicit Euler on a critically damped spring: < 0.83
FRICTION_SOFTENING_RANGE = (1.0, 1e6)   # mujoco.friction_softening (1: MuJoCo's default)


def _require_mujoco() -> None:
    if mujoco is None:
        raise SpecError("--plant mujoco: the mujoco package is not installed "
                        "(pip install 'ahc[mujoco]')")


def friction_softening(spec: Spec) -> float:
    """X = mujoco.friction_softening, checked: the friction rows are damped X times less than
    the normal row and impratio is X (the module's docstring)."""
    x = float(spec["mujoco.friction_softening"])
    if not FRICTION_SOFTENING_RANGE[0] <= x <= FRICTION_SOFTENING_RANGE[1]:
        raise SpecError(f"spec field mujoco.friction_softening: {x:g} is outside "
                        f"[{FRICTION_SOFTENING_RANGE[0]:g}, {FRICTION_SOFTENING_RANGE[1]:g}]")
    return x


def _f(x) -> str:
    """Numbers as XML text that reads back exactly (repr of a float is round-trip exact)."""
    return " ".join(repr(float(v)) for v in np.atleast_1d(x))


def _quat(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (Shepperd's method: the largest of four pivots)."""
    t = np.trace(R)
    k = int(np.argmax([t, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        w = 0.5 * np.sqrt(1.0 + t)
        q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
             (R[1, 0] - R[0, 1]) / (4 * w)]
    else:
        i, j, l = [(0, 1, 2), (1, 2, 0), (2, 0, 1)][k - 1]
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[l, l])
        q = np.zeros(4)
        q[0] = (R[l, j] - R[j, l]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + l] = (R[l, i] + R[i, l]) / s
    q = np.asarray(q, float)
    return q / np.linalg.norm(q)


def _inertial(th: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, com (3,), fullinertia about the com in MJCF order ixx iyy izz ixy ixz iyz) from
    Pinocchio's 10 parameters (inertia about the joint frame origin)."""
    m, h = float(th[0]), np.asarray(th[1:4], float)
    Ixx, Ixy, Iyy, Ixz, Iyz, Izz = th[4:10]
    I_o = np.array([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]])
    c = h / m if m > 0 else np.zeros(3)      # massless: the caller refuses it by name
    I_c = I_o - m * (float(c @ c) * np.eye(3) - np.outer(c, c))   # parallel axis theorem
    return m, c, np.array([I_c[0, 0], I_c[1, 1], I_c[2, 2], I_c[0, 1], I_c[0, 2], I_c[1, 2]])


def _surface_geom(i: int, s: Surface, rho: float) -> str:
    """The surface shrunk by the tip radius rho, so that signed distance = phi(q)."""
    name = f'name="{SURFACE}{i}" contype="0" conaffinity="0" rgba="0.6 0.6 0.7 1"'
    if s.type == "plane":
        nrm = np.asarray(s.normal)
        return (f'<geom {name} type="plane" size="{_f([PLANE_SIZE, PLANE_SIZE, 0.1])}" '
                f'pos="{_f(np.asarray(s.point) - rho * nrm)}" zaxis="{_f(nrm)}"/>')
    if s.radius <= rho:
        raise SpecError(f"spec field mujoco.tip_radius: {rho} m is not smaller than the "
                        f"{s.type}'s radius {s.radius} m")
    if s.type == "sphere":
        return f'<geom {name} type="sphere" size="{_f(s.radius - rho)}" pos="{_f(s.point)}"/>'
    return (f'<geom {name} type="cylinder" size="{_f([s.radius - rho, CYLINDER_HALF_LENGTH])}" '
            f'pos="{_f(s.point)}" zaxis="{_f(s.normal)}"/>')


def mjcf(spec: Spec, ref: Reference, theta: np.ndarray | None = None) -> str:
    """The MJCF text of the spec's robot with the true parameters (10 n,) (default: the
    plant's, true_theta), the tip sphere and the surfaces. Contact parameters are placeholders
    here: MujocoPlant calibrates them on the compiled model."""
    robot = ref.robot
    theta = (true_theta(spec, robot) if theta is None else np.asarray(theta, float))
    theta = theta.reshape(robot.n, 10)
    D = spec.vector("plant.friction", robot.n)
    rho = float(spec["mujoco.tip_radius"])
    mu = float(spec["mujoco.friction"])
    L = [f'<mujoco model="{spec.name}">',
         '  <compiler angle="radian" inertiafromgeom="false" balanceinertia="false" '
         'boundmass="0" boundinertia="0"/>',
         f'  <option timestep="{_f(spec["mujoco.timestep"])}" gravity="{_f(robot.gravity)}" '
         f'integrator="Euler" cone="elliptic" impratio="{_f(friction_softening(spec))}" '
         f'tolerance="{SOLVER_TOLERANCE!r}"/>',
         '  <worldbody>']
    L += [f"    {_surface_geom(i, s, rho)}" for i, s in enumerate(ref.surfaces)]
    indent = "    "
    for i in range(robot.n):
        m, c, I = _inertial(theta[i])
        if m <= 0:
            raise SpecError(f"robot.urdf: link of joint {robot.joint_names[i]!r} has no mass; "
                            f"MuJoCo needs a positive mass on every moving body")
        kind = "hinge" if robot.kinds[i] == "revolute" else "slide"
        L += [f'{indent}<body name="{robot.joint_names[i]}" pos="{_f(robot.p[i])}" '
              f'quat="{_f(_quat(robot.R[i]))}">',
              f'{indent}  <joint name="{robot.joint_names[i]}" type="{kind}" '
              f'axis="{_f(robot.axes[i])}" damping="{_f(D[i])}" armature="0" stiffness="0" '
              f'frictionloss="0" limited="false"/>',
              f'{indent}  <inertial pos="{_f(c)}" mass="{_f(m)}" fullinertia="{_f(I)}"/>']
        if i == robot.contact_joint:
            L.append(f'{indent}  <geom name="{TIP}" type="sphere" size="{_f(rho)}" '
                     f'pos="{_f(robot.contact_p)}" contype="0" conaffinity="0" '
                     f'rgba="0.9 0.3 0.2 1"/>')
        indent += "  "
    for i in reversed(range(robot.n)):
        indent = indent[:-2]
        L.append(f"{indent}</body>")
    L.append("  </worldbody>")
    L.append("  <contact>")
    condim = 3 if mu > 0 else 1
    for i in range(len(ref.surfaces)):
        L.append(f'    <pair geom1="{TIP}" geom2="{SURFACE}{i}" condim="{condim}" '
                 f'friction="{_f([mu, mu, 0.0, 0.0, 0.0])}" margin="0" gap="0"/>')
    L += ["  </contact>", "</mujoco>", ""]
    return "\n".join(L)


@dataclass
class Contact:
    """The tip's contact at one state: per surface (r,) arrays."""
    in_contact: np.ndarray      # 1.0 where MuJoCo has an active tip-surface contact, else 0.0
    normal: np.ndarray          # N, along the surface's outward normal, pressing positive
    tangential: np.ndarray      # N, magnitude of the rest of the contact force
    penetration: np.ndarray     # m, max(0, -signed distance) (0 when apart)
    slip: np.ndarray            # m/s, tangential speed at the contact point (MuJoCo's friction
    #                             rows' velocity; 0 when apart or frictionless): not recorded

    def series(self) -> dict:
        """The recorded series (the normal force is the run's f)."""
        return dict(in_contact=self.in_contact, f_tangential=self.tangential,
                    penetration=self.penetration)


class MujocoPlant:
    """The spec's robot in MuJoCo with the duck-typed interface of harness.oracle.plant.Plant
    that harness.oracle.loop.sampled_ticks drives: state x = [q, dq] (2n,)."""

    def __init__(self, spec: Spec, ref: Reference, f_preload: np.ndarray | None = None):
        _require_mujoco()
        self.spec, self.ref = spec, ref
        # The rigid reference plant with the same true parameters: its Reference is the true
        # model (phi, normals, effective mass) and its response the torque before t = 0.
        self.rigid = Plant(spec, ref.robot, ref.surfaces, ref.dep, ref.ind, "reduced")
        self.ref_true = self.rigid.ref_true
        self.n, self.r, self.m = ref.n, ref.r, ref.m
        self.dep, self.ind = ref.dep, ref.ind
        self.period = 1.0 / float(spec["controller.rate"])
        h = float(spec["mujoco.timestep"])
        self.nstep = int(round(self.period / h))
        if self.nstep < 1 or abs(self.nstep * h - self.period) > 1e-9 * self.period:
            raise SpecError(f"spec field mujoco.timestep: {h} s does not divide the control "
                            f"period {self.period} s (1 / controller.rate)")
        self.d_imp = float(spec["mujoco.impedance"])
        if not 1e-4 <= self.d_imp <= 0.9999:
            raise SpecError(f"spec field mujoco.impedance: {self.d_imp} is outside MuJoCo's "
                            f"range [0.0001, 0.9999]")
        self.K = float(spec["mujoco.stiffness"])
        self.softening = friction_softening(spec)
        self.zeta = float(spec["mujoco.damping_ratio"])
        self.f_preload = (np.zeros(self.r) if f_preload is None
                          else np.atleast_1d(np.asarray(f_preload, float)))
        self.xml = mjcf(spec, ref)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.xml)
        except ValueError as e:
            raise SpecError(f"--plant mujoco: MuJoCo rejected the model: "
                            f"{str(e).splitlines()[0]}") from None
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, TIP)
        self._surf = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{SURFACE}{i}")
                      for i in range(self.r)]
        # A^: MuJoCo's constant approximation of the inverse inertia at a tip-world contact
        # (the tip body's translational invweight0; the world's is 0): what efc_diagA holds.
        self.A_hat = float(m.body_invweight0[m.geom_bodyid[self._tip], 0])
        self.m_virtual = self.d_imp / ((1 - self.d_imp) * self.A_hat)
        self.last_contact: Contact | None = None
        self._res6 = np.zeros(6)
        self._calibrate(np.asarray(spec["robot.nominal_q"], float))   # again at initial_state

    # --- calibration ----------------------------------------------------------------------
    def normal_mass(self, q: np.ndarray) -> np.ndarray:
        """(r,) the robot's effective mass along each surface normal at q: 1 / (n^T J M^-1 J^T n)."""
        Phi = self.ref_true.Phi(q)
        return 1.0 / np.einsum("ij,ij->i", Phi, np.linalg.solve(self.ref_true.M(q), Phi.T).T)

    def _calibrate(self, q: np.ndarray) -> None:
        """solref of each pair for stiffness K and damping 2 zeta sqrt(K (m_n + m_a)) at q, its
        solreffriction (the friction rows' damping b_s / X; with impratio X their viscous slope
        is B and the elliptic cone's normal-force excess mu B v_t / X), and the time-step check:
        semi-implicit Euler on the contact mode needs omega h small."""
        m_n = self.normal_mass(q) + self.m_virtual
        self.B = 2.0 * self.zeta * np.sqrt(self.K * m_n)
        scale = (1.0 - self.d_imp) * self.A_hat
        for i in range(self.r):
            self.model.pair_solref[i] = [-self.K * scale, -self.B[i] * scale]
            # the stiffness entry acts on no friction row (they have no residual)
            self.model.pair_solreffriction[i] = [-self.K * scale,
                                                 -self.B[i] * scale / self.softening]
            self.model.pair_solimp[i] = [self.d_imp, self.d_imp, 0.001, 0.5, 2.0]
        self.omega = float(np.sqrt(self.K / np.min(m_n)))
        h = self.model.opt.timestep
        if self.omega * h > STABLE_OMEGA_H:
            raise SpecError(f"spec field mujoco.timestep: {h} s is too long for the contact "
                            f"mode of mujoco.stiffness = {self.K:g} N/m (omega = "
                            f"{self.omega:.0f} rad/s, omega h = {self.omega * h:.2f} > "
                            f"{STABLE_OMEGA_H}); use at most {STABLE_OMEGA_H / self.omega:.2e} s")

    # --- states ---------------------------------------------------------------------------
    def initial_state(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """x0 from (q, dq) on the surface: with mujoco.initial = "preloaded", q1 moved so that
        phi(q) = -f_preload / K (the spring already carries the force, so the run starts near
        equilibrium); the contact is calibrated at that state."""
        q = np.array(q, float)
        if self.spec["mujoco.initial"] == "preloaded":
            target = -self.f_preload / self.K
            ref = self.ref_true
            for _ in range(50):       # Newton on phi(q1, q2) = target in q1
                res = ref.phi(q) - target
                if np.max(np.abs(res)) < 1e-14:
                    break
                q[self.dep] -= np.linalg.solve(ref.Phi1(q), res)
        self._calibrate(q)
        return np.concatenate([q, np.asarray(dq, float)])

    def full(self, x: np.ndarray, accept: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) (n,) each: MuJoCo's qpos, qvel are our q, dq."""
        return x[:self.n].copy(), x[self.n:].copy()

    # --- dynamics ---------------------------------------------------------------------------
    def _forward(self, q, dq, tau) -> None:
        d = self.data
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, dq, tau
        mujoco.mj_forward(self.model, d)

    def contact(self) -> Contact:
        """The tip-surface contact of the last forward pass."""
        m, d = self.model, self.data
        out = Contact(*(np.zeros(self.r) for _ in range(5)))
        for k in range(d.ncon):
            c = d.contact[k]
            if c.exclude != 0 or c.efc_address < 0:
                continue
            g = {c.geom1, c.geom2}
            i = next((i for i, s in enumerate(self._surf) if g == {self._tip, s}), None)
            if i is None:
                continue
            mujoco.mj_contactForce(m, d, k, self._res6)
            # contact frame rows: normal (from geom1 to geom2), two tangents; the force on geom2
            F = c.frame.reshape(3, 3).T @ self._res6[:3]
            F_tip = F if c.geom2 == self._tip else -F
            nrm = self.ref_true.normals(d.qpos)[i]
            fn = float(F_tip @ nrm)
            out.in_contact[i] = 1.0
            out.normal[i] += fn
            out.tangential[i] = float(np.linalg.norm(F_tip - fn * nrm))
            out.penetration[i] = max(out.penetration[i], -float(c.dist))
            if c.dim > 1:       # rows efc_address + 1, + 2: the tangents of the contact frame
                a = c.efc_address
                out.slip[i] = float(np.linalg.norm(d.efc_vel[a + 1:a + c.dim]))
        return out

    def friction_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Of the last forward pass, per surface: the friction rows' unconstrained force
        f_T* = |J_T ddq - a_ref_T| / R_T (N; what they would carry without the cone) and whether
        the contact is on the cone (sliding: MuJoCo's constraint state mjCNSTRSTATE_CONE). On
        the cone MuJoCo's normal force is (f_N* + mu f_T* / impratio) / (1 + mu^2 / impratio),
        f_N* the normal row's own law (the module's docstring)."""
        m, d = self.model, self.data
        f_t, cone = np.zeros(self.r), np.zeros(self.r, bool)
        if d.nefc == 0:
            return f_t, cone
        Jddq = np.zeros(d.nefc)
        mujoco.mj_mulJacVec(m, d, Jddq, d.qacc)
        jar = Jddq - d.efc_aref[:d.nefc]
        for k in range(d.ncon):
            c = d.contact[k]
            i = next((i for i, s in enumerate(self._surf) if {c.geom1, c.geom2} == {self._tip, s}),
                     None)
            if i is None or c.efc_address < 0 or c.dim < 3:
                continue
            a = c.efc_address
            f_t[i] = float(np.linalg.norm(jar[a + 1:a + c.dim] / d.efc_R[a + 1:a + c.dim]))
            cone[i] = int(d.efc_state[a]) == int(mujoco.mjtConstraintState.mjCNSTRSTATE_CONE)
        return f_t, cone

    def accel_and_force(self, q: np.ndarray, dq: np.ndarray,
                        tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ddq (n,) and the normal force f (r,), N, at (q, dq) under torque tau: one MuJoCo
        forward pass (contact detection, constraint solver). Keeps the contact in last_contact."""
        self._forward(q, dq, tau)
        self.last_contact = self.contact()
        return self.data.qacc.copy(), self.last_contact.normal.copy()

    def step_rk4(self, x: np.ndarray, tau: np.ndarray, dt: float,
                 substeps: int = 1) -> np.ndarray:
        """x after one control period dt with tau held: mujoco.timestep Euler steps (MuJoCo's
        own integrator; the name and `substeps` are the reference plant's interface, which
        sampled_ticks drives; the step count comes from mujoco.timestep)."""
        if abs(dt - self.period) > 1e-12:
            raise ValueError(f"dt {dt} is not the control period {self.period}")
        d = self.data
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = x[:self.n], x[self.n:], tau
        mujoco.mj_step(self.model, d, self.nstep)
        return np.concatenate([d.qpos, d.qvel])

    def response(self, q: np.ndarray, dq: np.ndarray) -> Response:
        """The RIGID plant's affine map tau -> (ddq, f) at (q, dq): only for the torque held
        before the first tick (the force the controller would ask for), so that a MuJoCo and a
        reference run start with the same torque."""
        return self.rigid.response(q, dq)

    def describe(self) -> dict:
        """The contact as built (for the run's meta): parameters, MuJoCo's solref and the
        derived damping, virtual mass and contact-mode frequency."""
        return dict(timestep=self.model.opt.timestep, steps_per_period=self.nstep,
                    stiffness=self.K, damping=self.B.tolist(), damping_ratio=self.zeta,
                    impedance=self.d_imp, virtual_mass=self.m_virtual,
                    friction=float(self.spec["mujoco.friction"]),
                    friction_softening=self.softening, impratio=float(self.model.opt.impratio),
                    solreffriction=self.model.pair_solreffriction[:self.r].tolist(),
                    tip_radius=float(self.spec["mujoco.tip_radius"]),
                    initial=self.spec["mujoco.initial"], contact_omega=self.omega,
                    solref=self.model.pair_solref[:self.r].tolist(),
                    mujoco_version=mujoco.__version__)

    def calibrated_mjcf(self) -> str:
        """The MJCF with each pair's calibrated solref / solreffriction / solimp written in
        (self.xml carries MuJoCo's defaults there: the calibration needs the compiled model)."""
        out = self.xml
        m = self.model
        for i in range(self.r):
            tag = f'geom2="{SURFACE}{i}"'
            out = out.replace(tag, f'{tag} solref="{_f(m.pair_solref[i])}" '
                                   f'solreffriction="{_f(m.pair_solreffriction[i])}" '
                                   f'solimp="{_f(m.pair_solimp[i])}"', 1)
        return out


def contact_summary(res) -> dict:
    """The contact figures of a MuJoCo run (simulate.Result with extra series): whether the tip
    pressed (normal force > 0) at every recorded sample, when it first did not, the worst
    penetration, the extreme forces."""
    f, ft = np.atleast_2d(res.f), res.extra["f_tangential"]
    lost = np.any(f <= 0.0, axis=1) if f.size else np.zeros(0, bool)
    ratio = np.where(f > 0, ft / np.where(f > 0, f, 1.0), np.nan)
    return dict(
        contact_kept=bool(f.size and not lost.any()),
        contact_lost_samples=int(lost.sum()),
        contact_lost_first_at_s=float(res.t[np.argmax(lost)]) if lost.any() else None,
        penetration_max_m=float(np.max(res.extra["penetration"])) if f.size else None,
        normal_force_min_N=float(np.min(f)) if f.size else None,
        tangential_force_max_N=float(np.max(ft)) if f.size else None,
        tangential_to_normal_max=(float(np.nanmax(ratio)) if np.any(np.isfinite(ratio))
                                  else None),
    )


def main(argv: list[str] | None = None) -> int:
    """`python -m harness.sim.mujoco_plant SPEC`: print the MJCF of a spec, contact calibrated
    at nominal_q (to look at it in MuJoCo's viewer, or to diff it)."""
    from codegen.spec import load
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m harness.sim.mujoco_plant SPEC", file=sys.stderr)
        return 2
    try:
        spec = load(argv[0])
        sys.stdout.write(MujocoPlant(spec, Reference.from_spec(spec)).calibrated_mjcf())
    except SpecError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
