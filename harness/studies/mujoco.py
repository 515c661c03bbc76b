"""Regenerate docs/mujoco.md and its plots (docs/img/mujoco-*.png): the generated controllers in
closed loop with MuJoCo's contact (issue 10). Run: `make mujoco` (python -m harness.studies.mujoco).
Every number in the document is computed here; a few minutes on one core.

Sections: the model conversion (MuJoCo's inverse dynamics against Pinocchio), the contact law,
the stiff frictionless contact against the reference plant, the compiled panda-plane controller
at a stiff and a compliant contact with and without friction, why the laws degrade, the sampled
force loop on a compliant contact (a gain bound), what holds contact, a second robot.
"""
from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.signal import cont2discrete

from codegen import spec as specmod
from codegen.emit import generate_c
from codegen.model import build as build_model
from harness.oracle.plant import true_theta
from harness.oracle.reference import Reference
from harness.sim import simulate
from harness.sim.mujoco_plant import MujocoPlant, mujoco
from harness.sim.plots import plot_contact, plt

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
IMG = DOCS / "img"

PANDA, SECOND = "panda-plane", "ur5-cylinder"
DURATION = 10.0                 # s, the compiled-controller runs
STIFF, COMPLIANT = 1e6, 1e4     # N/m
FRICTIONS = (0.0, 0.5)         # the main runs' mujoco.friction
# The conversion check: the robots of tests/conftest.py, random states.
ROBOTS = {"planar2": "planar2-line", "planar3": "planar3-line", "ur5": "ur5-plane",
          "panda": "panda-plane"}
STATES, SEED = 20, 7
# The agreement runs (1 s, Python controller, frictionless): (stiffness N/m, timestep s).
AGREEMENT = [(1e6, 1e-4), (1e7, 1e-4), (1e8, 1e-4), (1e8, 5e-5), (1e8, 2.5e-5)]
AGREE_S = 1.0
FLOOR = 20.0                    # N, the desired-force floor tried
PHI_TOL_COMPLIANT = 0.02        # m, controller.phi_tol for the compliant runs (> f_max / K)
FRICTION_FORCE = 40.0           # N, desired force of the friction remedies
SLOW_ADAPTATION = 100.0         # sigma_j x this: the NE adaptation 100 times slower
FROZEN = 1e12                   # sigma_j: adaptation rate 1e-12, the estimates frozen
# frozen at the true link parameters: theta0 = plant.mass_scale x URDF, payload removed
FROZEN_TRUE = [f"gains.sigma_j={FROZEN}",
               f"controller.theta0={specmod.load(PANDA)['plant.mass_scale']!r}",
               "plant.payload_mass=0.0"]
# Friction: the spec's friction_softening (a Coulomb contact) against MuJoCo's own friction rows
SOFTENING = float(specmod.FIELD_BY_KEY["mujoco.friction_softening"].default)
MUJOCO_CONE = "mujoco.friction_softening=1"
MU = 0.5                        # the friction of the main runs
THRESHOLD_S = 3.0               # s, the threshold runs (friction_softening 1)
THRESHOLD_MU = {10.0: (0.002, 0.004, 0.006, 0.01, 0.05), 40.0: (0.01, 0.015, 0.02, 0.03, 0.05)}


def fmt(x, digits=3) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{x:.{digits}g}"


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


# --- 1. the model conversion -----------------------------------------------------------------

def conversion_errors() -> dict:
    """robot -> max relative errors of mj_rne, mj_inverse (with joint damping) and mj_fullM
    against Pinocchio (rnea, rnea + D dq, crba) at the plant's true parameters, random states."""
    out = {}
    D = 0.3
    for robot, name in ROBOTS.items():
        s = specmod.load(name).with_overrides([f"plant.friction={D}"])
        ref = Reference.from_spec(s)
        pl = MujocoPlant(s, ref)
        m, d = pl.model, pl.data
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        model = pin.Model(ref.robot.pin_model)
        for j, th in enumerate(true_theta(s, ref.robot).reshape(ref.n, 10)):
            model.inertias[j + 1] = pin.Inertia.FromDynamicParameters(th)
        data = model.createData()
        rng = np.random.default_rng(SEED)
        err = dict(rne=0.0, inverse=0.0, M=0.0)
        for _ in range(STATES):
            q = rng.uniform(-np.pi, np.pi, ref.n)
            dq, ddq = rng.standard_normal(ref.n), rng.standard_normal(ref.n)
            d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, dq, 0.0
            mujoco.mj_forward(m, d)
            d.qacc[:] = ddq
            rne = np.zeros(ref.n)
            mujoco.mj_rne(m, d, 1, rne)
            tau = pin.rnea(model, data, ref.robot.pin_q(q), dq, ddq)
            mujoco.mj_inverse(m, d)
            M = np.zeros((ref.n, ref.n))
            mujoco.mj_fullM(m, d, M)
            Mp = pin.crba(model, data, ref.robot.pin_q(q))
            Mp = np.triu(Mp) + np.triu(Mp, 1).T
            rel = lambda a, b: float(np.linalg.norm(a - b) / np.linalg.norm(b))  # noqa: E731
            err["rne"] = max(err["rne"], rel(rne, tau))
            err["inverse"] = max(err["inverse"], rel(d.qfrc_inverse, tau + D * dq))
            err["M"] = max(err["M"], rel(M, Mp))
        out[robot] = dict(err, n=ref.n, spec=name)
    return out


def contact_law_check() -> dict:
    """The calibration of harness.sim.mujoco_plant on panda-plane at 1e5 N/m: static
    penetration and force under tau = G - Phi^T F, and the largest relative deviation of f
    from max(0, -K r - B v - m_a Phi ddq) at random velocities and torques."""
    F, K = 10.0, 1e5
    s = specmod.load(PANDA).with_overrides([f"mujoco.stiffness={K}"])
    ref = Reference.from_spec(s)
    pl = MujocoPlant(s, ref, f_preload=np.array([F]))
    q0, dq0, _ = ref.complete(ref.q_nominal[ref.ind], np.zeros(ref.m))
    q = pl.initial_state(q0, dq0)[:ref.n]
    rt = pl.ref_true
    ddq, f = pl.accel_and_force(q, np.zeros(ref.n), rt.G(q) - rt.Phi(q)[0] * F)
    out = dict(K=K, F=F, penetration=pl.last_contact.penetration[0], f=f[0],
               ddq=float(np.max(np.abs(ddq))), A_hat=pl.A_hat, m_a=pl.m_virtual,
               m_n=float(pl.normal_mass(q)[0]), B=float(pl.B[0]))
    rng = np.random.default_rng(SEED)
    worst, n_press, n_free = 0.0, 0, 0
    for _ in range(50):
        dq = 0.3 * rng.standard_normal(ref.n)
        ddq, f = pl.accel_and_force(q, dq, rt.G(q) + 5 * rng.standard_normal(ref.n))
        Phi = rt.Phi(q)[0]
        law = -K * rt.phi(q)[0] - pl.B[0] * (Phi @ dq) - pl.m_virtual * (Phi @ ddq)
        if law > 0:
            n_press += 1
            worst = max(worst, abs(f[0] - law) / law)
        else:
            n_free += 1
            worst = max(worst, abs(f[0]))
    out.update(law_error=worst, pressing=n_press, released=n_free)
    return out


# --- 2. agreement with the reference plant ---------------------------------------------------

def agreement() -> tuple[list, Path, dict]:
    base = specmod.load(PANDA)
    t0 = time.perf_counter()
    ref = simulate.run(base, sensor="sampled", duration=AGREE_S, progress=False,
                       diagnostics=False)
    log(f"agreement: reference plant {time.perf_counter() - t0:.1f} s")
    # the compiled controller against the Python one, on each plant (same run otherwise)
    c_ref = simulate.run(base, sensor="sampled", duration=AGREE_S, progress=False,
                         diagnostics=False, controller="c")
    py_mj, c_mj = (simulate.run(base, sensor="sampled", duration=AGREE_S, progress=False,
                                diagnostics=False, plant="mujoco", controller=c)
                   for c in ("python", "c"))
    c_vs_py = dict(reference=float(np.max(np.abs(c_ref.q - ref.q))),
                   mujoco=float(np.max(np.abs(c_mj.q - py_mj.q))))
    rows = []
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for K, h in AGREEMENT:
        res = simulate.run(base.with_overrides([f"mujoco.stiffness={K}", f"mujoco.timestep={h}"]),
                           sensor="sampled", duration=AGREE_S, progress=False,
                           diagnostics=False, plant="mujoco")
        dq = np.max(np.abs(res.q - ref.q), axis=1)
        df = (res.f - ref.f)[:, 0]
        rows.append(dict(K=K, h=h, dq=float(dq.max()), df_rms=float(np.sqrt(np.mean(df ** 2))),
                         df_max=float(np.abs(df).max()),
                         pen=res.summary["penetration_max_m"],
                         kept=res.summary["contact_kept"],
                         omega=res.meta["mujoco"]["contact_omega"]))
        label = f"K = {K:.0e} N/m, h = {h * 1e6:g} us"
        ax[0].semilogy(res.t, np.maximum(dq, 1e-12), lw=0.8, label=label)
        ax[1].plot(res.t, df, lw=0.8, label=label)
        log(f"agreement: K {K:g} h {h:g} done")
    ax[0].set_ylabel("max_j |q_j - q_ref,j| (rad)")
    ax[0].set_title(f"{PANDA}, {AGREE_S:g} s, Python NE controller, sampled 1 kHz: MuJoCo "
                    "(frictionless) against the reference plant")
    ax[0].legend(fontsize=7)
    ax[1].set_ylabel("f - f_ref (N)")
    ax[1].set_xlabel("t (s)")
    fig.tight_layout()
    png = IMG / "mujoco-agreement.png"
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return rows, png, c_vs_py


# --- 3. compiled-controller runs ---------------------------------------------------------------

@dataclass
class Case:
    label: str
    plant: str                  # reference | mujoco
    sets: list
    slug: str = ""


class Compiled:
    """Generated C controllers in one temporary directory, one per distinct controller spec
    (the [mujoco], [plant], [force] and [sim] fields do not change the generated code)."""

    def __init__(self, root: Path):
        self.root, self.dirs = root, {}

    def dir_for(self, sp) -> Path:
        # the controller's fields: all but the plant's, the force's (the reference carries
        # force_d) and the simulation's
        key = tuple(sorted((k, repr(v)) for k, v in sp.values.items()
                           if not k.startswith(("mujoco.", "plant.", "force.", "sim."))))
        if key not in self.dirs:
            from harness.compiled.generate import sample_desired
            model = build_model(sp)
            desired = sample_desired(model) if sp["controller.scheme"] == "le-desired" else None
            self.dirs[key] = generate_c(model, self.root / f"{sp.name}_{len(self.dirs)}",
                                        desired)
        return self.dirs[key]


def run_case(compiled: Compiled, name: str, case: Case, duration: float = DURATION):
    sp = specmod.load(name).with_overrides(case.sets)
    t0 = time.perf_counter()
    res = simulate.run(sp, sensor="sampled", duration=duration, progress=False,
                       diagnostics=False, plant=case.plant, controller="c",
                       c_dir=compiled.dir_for(sp))
    log(f"{name}: {case.label} ({case.plant}) {time.perf_counter() - t0:.1f} s")
    return res


def row(case: Case, res) -> dict:
    s = res.summary
    mj = res.meta.get("mujoco", {})
    return dict(label=case.label, plant=case.plant, K=mj.get("stiffness"),
                mu=mj.get("friction"), pos=s["position_error_rms_last_s"],
                f_rms=s["force_error_rms"], f_last=s["force_error_rms_last_s"],
                kept=s.get("contact_kept", None if case.plant == "mujoco" else
                           bool(np.min(res.f) > 0)),
                lost=s.get("contact_lost_samples", int(np.sum(res.f <= 0))),
                first=s.get("contact_lost_first_at_s", float(res.t[np.argmax(res.f[:, 0] <= 0)])
                            if np.any(res.f <= 0) else None),
                t_fmin=float(res.t[np.argmin(res.f[:, 0])]) if res.f.size else None,
                t_fmax=float(res.t[np.argmax(res.f[:, 0])]) if res.f.size else None,
                fmin=float(np.min(res.f)) if res.f.size else None,
                fmax=float(np.max(res.f)) if res.f.size else None,
                pen=(s.get("penetration_max_m") if case.plant == "mujoco"
                     else float(np.max(np.abs(res.phi)))),
                diverged=s["diverged"], at=s["diverged_at"], what=s["diverged_quantity"],
                end=s["simulated_s"], warned=s.get("contact_lost_status_first_at_s"),
                refused=s.get("controller_diagnostics", {}).get("refused"))


def main_cases() -> list[Case]:
    cases = [Case("reference plant (rigid, bilateral)", "reference", [], "reference")]
    for K, kname in ((STIFF, "stiff"), (COMPLIANT, "compliant")):
        for mu in FRICTIONS:
            sets = [f"mujoco.stiffness={K}", f"mujoco.friction={mu}"]
            cases.append(Case(f"MuJoCo {kname}, friction {mu:g}", "mujoco", sets,
                              f"{kname}-mu{mu:g}".replace(".", "")))
    return cases


def table(rows: list[dict]) -> list[str]:
    L = ["| run | stiffness (N/m) | friction | pos. RMS last s (rad) | force RMS (N) | "
         "force RMS last s (N) | contact kept | samples f <= 0 | first (s) | CONTACT_LOST (s) | "
         "min f (N) | max f (N) | worst penetration (mm) | stopped |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    # a stopped run's RMS columns cover what ran (its last second ends where it stopped)
    for r in rows:
        stop = "no" if not r["diverged"] else f"{r['at']:.3f} s: {r['what']}"
        pen = "-" if r["plant"] != "mujoco" else fmt(1e3 * r["pen"])
        L.append(f"| {r['label']} | {fmt(r['K']) if r['K'] else 'rigid'} | "
                 f"{fmt(r['mu']) if r['mu'] is not None else '-'} | {fmt(r['pos'])} | "
                 f"{fmt(r['f_rms'])} | {fmt(r['f_last'])} | {fmt(r['kept'])} | "
                 f"{fmt(r['lost'])} | {fmt(r['first'])} | {fmt(r['warned'])} | {fmt(r['fmin'])} | "
                 f"{fmt(r['fmax'])} | {pen} | {stop} |")
    return L


def force_figure(runs: list, png: Path, title: str) -> Path:
    """Normal force against desired, one axis a run; red ticks where f <= 0."""
    fig, ax = plt.subplots(len(runs), 1, figsize=(11, 2.0 * len(runs) + 0.6), sharex=True,
                           squeeze=False)
    for a, (label, res) in zip(ax[:, 0], runs):
        a.plot(res.t, res.f[:, 0], lw=0.6, label="normal force")
        a.plot(res.t, res.f_d[:, 0], "k--", lw=0.8, label="desired")
        lost = res.f[:, 0] <= 0
        if lost.any():
            a.plot(res.t[lost], np.zeros(lost.sum()), "r|", ms=6, label="f <= 0")
        top = max(3 * float(np.max(res.f_d)), 1.0)
        a.set_ylim(min(-0.1 * top, float(np.min(res.f)) - 1), top)
        stop = (f" - stopped at {res.summary['diverged_at']:.3f} s"
                if res.summary["diverged"] else "")
        a.set_title(label + stop, fontsize=9)
        a.set_ylabel("N")
        a.legend(fontsize=7, loc="upper right")
    ax[-1, 0].set_xlabel("t (s)")
    ax[-1, 0].set_xlim(0, DURATION)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.3 / fig.get_figheight()))
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return png


# --- 4. the sampled force loop on a compliant contact ------------------------------------------

def force_loop_radius(K: float, m: float, zeta: float, K_f: float, K_fi: float,
                      dt: float) -> float:
    """Spectral radius of the sampled force loop on a compliant contact: the normal direction
    as m r'' + B r' + K r = p (r pressed depth, B = 2 zeta sqrt(K m)), f = K r + B r', p held
    over the period (ZOH), the law's force channel p_k = K_f f_d - (K_f - 1) f_k - K_fi z_k,
    z_{k+1} = z_k + dt (f_k - f_d). As K -> inf it is harness.oracle.analysis's rigid loop
    e_{k+1} = (1 - K_f) e_k - K_fi z_k."""
    B = 2 * zeta * np.sqrt(K * m)
    A = np.array([[0.0, 1.0], [-K / m, -B / m]])
    Bc = np.array([[0.0], [1.0 / m]])
    C = np.array([[K, B]])
    Ad, Bd, _, _, _ = cont2discrete((A, Bc, C, np.zeros((1, 1))), dt, method="zoh")
    Acl = np.zeros((3, 3))
    Acl[:2, :2] = Ad - (K_f - 1.0) * Bd @ C
    Acl[:2, 2] = -K_fi * Bd[:, 0]
    Acl[2, :2] = dt * C[0]
    Acl[2, 2] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(Acl))))


def largest_stable(fun, hi: float, lo: float = 0.0, iters: int = 60) -> float:
    """Bisection for the largest x in [lo, hi] with fun(x) < 1 (fun(lo) < 1 assumed)."""
    if fun(hi) < 1:
        return hi
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fun(mid) < 1 else (lo, mid)
    return lo


def continuous_K_fi_bound(K: float, m: float, zeta: float, K_f: float) -> float:
    """Routh on m s^3 + K_f B s^2 + (K_f K + K_fi B) s + K_fi K: stable iff
    K_fi (1 - 4 zeta^2 K_f) < 2 zeta omega K_f^2 (omega = sqrt(K / m)); inf if 4 zeta^2 K_f >= 1."""
    omega = np.sqrt(K / m)
    den = 1.0 - 4.0 * zeta ** 2 * K_f
    return float("inf") if den <= 0 else 2 * zeta * omega * K_f ** 2 / den


def friction_ratio(res, rt: Reference, every: int = 10) -> float:
    """Largest abs(g) over a run's sliding samples, g = n^T A_c t / n^T A_c n (A_c = J M^-1 J^T,
    t the sliding direction): on a rigid contact with friction mu the normal force is
    f0 / (1 - mu g), f0 the frictionless one (Painleve's ratio; mu g >= 1 has no solution)."""
    worst = 0.0
    for q, dq in zip(res.q[::every], res.dq[::every]):
        J = rt.Jh(q)
        n = rt.normals(q)[0]
        v = J @ dq
        vt = v - (v @ n) * n
        if np.linalg.norm(vt) < 1e-3:
            continue
        A = J @ np.linalg.solve(rt.M(q), J.T)
        worst = max(worst, abs(n @ A @ vt) / np.linalg.norm(vt) / (n @ A @ n))
    return worst


def off_constraint_gap(compiled: "Compiled", name: str, depths, speeds) -> dict:
    """max abs(tau_C - tau_Python) of the first step from fresh controllers at q_d(0) pressed
    in by each depth (m), and at q_d(0) with each normal speed (m/s) added to a tangential
    dq = X dq2: states a real contact produces and the reference plant never does."""
    from harness.compiled.cload import c_controller
    from harness.oracle.controllers import make_controller
    from harness.oracle.trajectory import Trajectory
    sp = specmod.load(name).with_overrides(['sim.sensor="sampled"'])
    ref = Reference.from_spec(sp)
    traj = Trajectory(sp, ref)
    c = c_controller(compiled.dir_for(sp), ref, traj)
    q0 = traj.desired(0.0)["q"]
    normal = np.linalg.pinv(ref.Phi(q0))[:, 0]         # joint velocity of unit normal speed
    dq_t = ref.X(q0) @ np.full(ref.m, 0.1)
    f = np.atleast_1d(traj.force_d(0.0))

    def gap(q, dq):
        py = make_controller(sp, ref, traj)
        c.init()
        return float(np.max(np.abs(c.step(0.0, q, dq, f) - py.step(0.0, q, dq, f))))
    out = {"on": gap(q0, dq_t)}
    for dep in depths:
        q = q0 - dep * normal          # Phi normal = 1: phi(q) is about -dep
        out[("depth", dep)] = (gap(q, dq_t), float(ref.phi(q)[0]))
    for v in speeds:
        out[("speed", v)] = gap(q0, dq_t + v * normal)
    return out


# --- 5. friction: MuJoCo's elliptic cone and a Coulomb contact --------------------------------

def replay(name: str, sets: list, res, every: int = 1) -> dict:
    """A MuJoCo run's states and held torques replayed (every `every`-th sample) through fresh
    plants calibrated where the run's was: the run's own contact (its normal force f, the
    contact point's slip speed, the friction rows' unconstrained force f_T* and whether the
    contact is on the cone), the same contact frictionless (the spring-damper law f_N*,
    unclipped: -K r - B v - m_a a1 with the frictionless acceleration), and the same contact with
    the default friction_softening (its normal force f_default)."""
    sp = specmod.load(name).with_overrides(sets)
    ref = Reference.from_spec(sp)

    def plant(extra):
        pl = MujocoPlant(sp.with_overrides(extra), ref, f_preload=res.f[0])
        pl._calibrate(res.q[0])
        return pl
    own = plant([])
    law = plant(["mujoco.friction=0.0"])
    default = plant([f"mujoco.friction_softening={SOFTENING}"])
    rt = law.ref_true
    idx = np.arange(0, len(res.t), every)
    out = {k: np.zeros(len(idx)) for k in ("f", "slip", "f_t_star", "cone", "law", "f_default")}
    for j, k in enumerate(idx):
        q, dq, tau = res.q[k], res.dq[k], res.tau[k]
        _, f = own.accel_and_force(q, dq, tau)
        f_t, cone = own.friction_rows()
        out["f"][j], out["slip"][j] = f[0], own.last_contact.slip[0]
        out["f_t_star"][j], out["cone"][j] = f_t[0], cone[0]
        ddq0, _ = law.accel_and_force(q, dq, tau)
        Phi = rt.Phi(q)[0]
        out["law"][j] = (-law.K * rt.phi(q)[0] - law.B[0] * (Phi @ dq)
                         - law.m_virtual * (Phi @ ddq0))
        out["f_default"][j] = default.accel_and_force(q, dq, tau)[1][0]
    out["t"] = res.t[idx]
    out["B"] = float(own.B[0])
    out["m_a"] = float(own.m_virtual)
    out["d"] = float(own.d_imp)
    return out


def desired_tip_speeds(name: str, until: float, step: float = 0.01) -> np.ndarray:
    """Speed of the contact point along the desired trajectory on [0, until], every step, m/s."""
    from harness.oracle.trajectory import Trajectory
    sp = specmod.load(name)
    ref = Reference.from_spec(sp)
    traj = Trajectory(sp, ref)
    return np.array([float(np.linalg.norm(ref.Jh(traj.desired(t)["q"]) @ traj.desired(t)["dq"]))
                     for t in np.arange(0.0, until + 1e-12, step)])


def threshold_mu(f_d: float, B: float, v: float) -> float:
    """The smaller root of mu^2 f_d - mu B v + f_d = 0: steady sliding at v holds f_d on the
    elliptic cone of MuJoCo's default friction rows only for mu below it (about f_d / (B v))."""
    disc = (B * v) ** 2 - 4 * f_d ** 2
    return float("inf") if disc < 0 else (B * v - np.sqrt(disc)) / (2 * f_d)


def cone_figure(rp: dict, res, lost_at: float, mu: float, png: Path) -> Path:
    """MuJoCo's normal force (friction_softening 1) against the spring-damper law and the
    default contact at the same states; the slip speed against the steady-sliding limit."""
    t_end = lost_at + 0.03
    w = rp["t"] <= t_end
    f_d = float(res.f_d[0, 0])
    fig, ax = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    ax[0].plot(rp["t"][w], rp["f"][w], lw=1.2, label="MuJoCo, friction_softening 1 (the run)")
    ax[0].plot(rp["t"][w], rp["law"][w], lw=1.0, label="spring-damper law f_N* (friction off, "
               "same state and torque)")
    ax[0].plot(rp["t"][w], rp["f_default"][w], "--", lw=1.0,
               label=f"MuJoCo, friction_softening {SOFTENING:g} (same state and torque)")
    cone = (rp["cone"] > 0) & w
    ax[0].plot(rp["t"][cone], np.zeros(cone.sum()), "k|", ms=5, label="on the cone (sliding)")
    ax[0].axhline(f_d, color="k", lw=0.6, ls=":")
    ax[0].set_ylabel("normal force (N)")
    ax[0].set_title(f"{PANDA}, stiff contact, friction {mu:g}: the elliptic cone's normal force")
    ax[0].legend(fontsize=7, loc="lower left")
    ax[1].semilogy(rp["t"][w], np.maximum(1e3 * rp["slip"][w], 1e-3), lw=1.0,
                   label="slip speed of the contact point")
    v_lim = (1 + mu ** 2) * f_d / (mu * rp["B"])
    ax[1].axhline(1e3 * v_lim, color="r", ls="--", lw=0.8,
                  label=f"(1 + mu^2) f_d / (mu B) = {1e3 * v_lim:.3g} mm/s")
    ax[1].set_ylabel("mm/s")
    ax[1].set_xlabel("t (s)")
    ax[1].set_xlim(0, t_end)
    ax[1].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return png


def slip_rms(name: str, sets: list, res, every: int = 10) -> float:
    """RMS of the contact point's slip speed over a MuJoCo run, m/s."""
    return float(np.sqrt(np.mean(replay(name, sets, res, every)["slip"] ** 2)))


# --- the document -----------------------------------------------------------------------------

def main() -> int:
    if mujoco is None:
        print("make mujoco: the mujoco package is not installed (pip install 'ahc[mujoco]')",
              file=sys.stderr)
        return 2
    IMG.mkdir(parents=True, exist_ok=True)
    wall = time.perf_counter()
    conv = conversion_errors()
    law = contact_law_check()
    agree, agree_png, c_vs_py = agreement()
    panda = specmod.load(PANDA)
    dt = 1.0 / panda["controller.rate"]
    with tempfile.TemporaryDirectory(prefix="ahc-mujoco-") as tmp:
        compiled = Compiled(Path(tmp))
        # 3. the compiled panda-plane controller as it is
        cases = main_cases()
        runs = [(c, run_case(compiled, PANDA, c)) for c in cases]
        main_rows = [row(c, r) for c, r in runs]
        pngs = {}
        for c, r in runs:
            if c.plant == "mujoco":
                pngs[c.slug] = plot_contact(r, IMG / f"mujoco-panda-{c.slug}.png",
                                            f"{PANDA}, compiled NE controller, {c.label}")
        force_png = force_figure([(c.label, r) for c, r in runs], IMG / "mujoco-panda-force.png",
                                 f"{PANDA}: compiled controller, sampled 1 kHz, {DURATION:g} s")
        ref_run = runs[0][1]
        true_model = MujocoPlant(panda, Reference.from_spec(panda))
        m_n = float(true_model.normal_mass(ref_run.q[0])[0])
        g_max = friction_ratio(runs[1][1], true_model.ref_true)
        f0 = float(ref_run.f[0, 0])
        gap = off_constraint_gap(compiled, PANDA, (f0 / STIFF, f0 / COMPLIANT), (1e-3, 1e-2))
        # 4. friction: MuJoCo's own friction rows (friction_softening 1) against the default
        cone_runs = {}
        for robot in (PANDA, SECOND):
            for K, kname in ((STIFF, "stiff"), (COMPLIANT, "compliant")):
                c = Case(f"{robot}: MuJoCo {kname}, friction {MU:g}, friction_softening 1",
                         "mujoco", [f"mujoco.stiffness={K}", f"mujoco.friction={MU}",
                                    MUJOCO_CONE])
                cone_runs[(robot, kname)] = (c, run_case(compiled, robot, c))
        c_st, r_st = cone_runs[(PANDA, "stiff")]
        timeline = replay(PANDA, c_st.sets, r_st)
        lost_at = r_st.summary["contact_lost_first_at_s"]
        cone_png = (cone_figure(timeline, r_st, lost_at, MU, IMG / "mujoco-friction-cone.png")
                    if lost_at is not None else None)
        thr_rows = []
        for f_d, mus in THRESHOLD_MU.items():
            for mu in mus:
                c = Case(f"friction {mu:g}, desired {f_d:g} N, friction_softening 1", "mujoco",
                         [f"mujoco.stiffness={STIFF}", f"mujoco.friction={mu}",
                          f"force.desired={f_d}", MUJOCO_CONE])
                thr_rows.append(dict(row(c, run_case(compiled, PANDA, c, THRESHOLD_S)),
                                     f_d=f_d))
        fric = dict(timeline=timeline, lost_at=lost_at, cone_png=cone_png, thr_rows=thr_rows,
                    v_peak=float(np.max(desired_tip_speeds(PANDA, THRESHOLD_S))),
                    cone_rows={k: row(c, r) for k, (c, r) in cone_runs.items()})
        # 5. the force loop on a compliant contact
        loop_rows = []
        K_f, K_fi = float(panda["gains.K_f"]), float(panda["gains.K_fi"])
        for K in (1e4, 1e5, 1e6, 1e8):
            for zeta in (0.1, 0.3, 1.0):
                loop_rows.append(dict(
                    K=K, zeta=zeta, omega=np.sqrt(K / m_n),
                    rho=force_loop_radius(K, m_n, zeta, K_f, K_fi, dt),
                    K_fi_max=largest_stable(
                        lambda k: force_loop_radius(K, m_n, zeta, K_f, k, dt), 5.0 / dt),
                    K_fi_cont=continuous_K_fi_bound(K, m_n, zeta, K_f)))
        validation = []
        zeta_v = 0.1
        for k_fi in (K_fi, 5.0):
            c = Case(f"compliant {COMPLIANT:g} N/m, damping ratio {zeta_v:g}, K_fi = {k_fi:g}",
                     "mujoco", [f"mujoco.stiffness={COMPLIANT}", f"mujoco.damping_ratio={zeta_v}",
                                f"gains.K_fi={k_fi}", f"controller.phi_tol={PHI_TOL_COMPLIANT}"])
            validation.append((c, run_case(compiled, PANDA, c)))
        loop_png = force_figure([(c.label, r) for c, r in validation],
                                IMG / "mujoco-force-loop.png",
                                "the force integral on a lightly damped compliant contact")
        # 6. what holds contact
        remedies = [
            Case(f"stiff, friction 0, desired force {FLOOR:g} N", "mujoco",
                 [f"mujoco.stiffness={STIFF}", f"force.desired={FLOOR}"]),
            Case(f"compliant, friction 0, desired force {FLOOR:g} N, phi_tol "
                 f"{PHI_TOL_COMPLIANT * 1e3:g} mm", "mujoco",
                 [f"mujoco.stiffness={COMPLIANT}", f"force.desired={FLOOR}",
                  f"controller.phi_tol={PHI_TOL_COMPLIANT}"]),
            Case(f"reference plant, desired force {FLOOR:g} N", "reference",
                 [f"force.desired={FLOOR}"]),
            Case(f"stiff, friction 0.5, desired {FRICTION_FORCE:g} N, adapting", "mujoco",
                 [f"mujoco.stiffness={STIFF}", "mujoco.friction=0.5",
                  f"force.desired={FRICTION_FORCE}"]),
            Case(f"stiff, friction 0.5, desired {FRICTION_FORCE:g} N, adapting "
                 f"{SLOW_ADAPTATION:g}x slower", "mujoco",
                 [f"mujoco.stiffness={STIFF}", "mujoco.friction=0.5",
                  f"force.desired={FRICTION_FORCE}",
                  f"gains.sigma_j={panda['gains.sigma_j'] * SLOW_ADAPTATION}"]),
            Case(f"stiff, friction 0.5, desired {FRICTION_FORCE:g} N, frozen at theta0",
                 "mujoco", [f"mujoco.stiffness={STIFF}", "mujoco.friction=0.5",
                            f"force.desired={FRICTION_FORCE}", f"gains.sigma_j={FROZEN}"]),
            Case(f"stiff, friction 0.5, desired {FRICTION_FORCE:g} N, frozen at the true "
                 f"links", "mujoco", [f"mujoco.stiffness={STIFF}", "mujoco.friction=0.5",
                                      f"force.desired={FRICTION_FORCE}", *FROZEN_TRUE]),
            Case(f"stiff, friction 0.5, desired {FRICTION_FORCE:g} N, frozen at the true "
                 f"links, friction_softening 1", "mujoco",
                 [f"mujoco.stiffness={STIFF}", "mujoco.friction=0.5",
                  f"force.desired={FRICTION_FORCE}", *FROZEN_TRUE, MUJOCO_CONE]),
            Case(f"compliant, friction 0.5, desired {FRICTION_FORCE:g} N, adapting", "mujoco",
                 [f"mujoco.stiffness={COMPLIANT}", "mujoco.friction=0.5",
                  f"force.desired={FRICTION_FORCE}", f"controller.phi_tol={PHI_TOL_COMPLIANT}"]),
            Case(f"compliant, friction 0.5, desired {FRICTION_FORCE:g} N, frozen at theta0",
                 "mujoco", [f"mujoco.stiffness={COMPLIANT}", "mujoco.friction=0.5",
                            f"force.desired={FRICTION_FORCE}", f"gains.sigma_j={FROZEN}",
                            f"controller.phi_tol={PHI_TOL_COMPLIANT}"]),
            Case(f"compliant, friction 0.5, desired {FRICTION_FORCE:g} N, frozen at the true "
                 f"links", "mujoco", [f"mujoco.stiffness={COMPLIANT}", "mujoco.friction=0.5",
                                      f"force.desired={FRICTION_FORCE}", *FROZEN_TRUE,
                                      f"controller.phi_tol={PHI_TOL_COMPLIANT}"]),
        ]
        rem_runs = [(c, run_case(compiled, PANDA, c)) for c in remedies]
        rem_rows = [row(c, r) for c, r in rem_runs]
        for (c, r), rr in zip(rem_runs, rem_rows):
            if "friction 0.5" in c.label:
                rr["slip_rms"] = slip_rms(PANDA, c.sets, r)
        fric["v_desired_rms"] = float(np.sqrt(np.mean(desired_tip_speeds(PANDA, DURATION) ** 2)))
        rem_png = force_figure([(c.label, r) for c, r in rem_runs],
                               IMG / "mujoco-remedies.png", "what holds contact")
        # 7. a second robot
        second = [(c, run_case(compiled, SECOND, c)) for c in main_cases()]
        second_rows = [row(c, r) for c, r in second]
        # the default contact's normal force against the law along the friction runs
        fric["excess"] = {}
        for robot, rr in ((PANDA, runs), (SECOND, second)):
            for c, r in rr:
                if c.plant == "mujoco" and f"mujoco.friction={MU}" in c.sets:
                    rp = replay(robot, c.sets, r, every=10)
                    on = rp["f"] > 0
                    fric["excess"][(robot, c.label)] = (rp["f"] - rp["law"])[on]
        fric["effect"] = []
        for robot, rr in ((PANDA, runs), (SECOND, second)):
            for kname in ("stiff", "compliant"):
                c, r = next((c, r) for c, r in rr if c.slug == f"{kname}-mu{MU:g}".replace(".", ""))
                fric["effect"].append(row(Case(f"{robot}: {c.label}, friction_softening "
                                               f"{SOFTENING:g}", c.plant, c.sets), r))
                fric["effect"].append(fric["cone_rows"][(robot, kname)])
        second_png = force_figure([(c.label, r) for c, r in second], IMG / "mujoco-ur5.png",
                                  f"{SECOND}: compiled LE controller, sampled 1 kHz, "
                                  f"{DURATION:g} s")
    write_doc(conv, law, agree, agree_png, main_rows, pngs, force_png, m_n, loop_rows,
              [row(c, r) for c, r in validation], loop_png, rem_rows, rem_png, second_rows,
              second_png, time.perf_counter() - wall, g_max, gap, c_vs_py, fric)
    return 0


def write_doc(conv, law, agree, agree_png, main_rows, pngs, force_png, m_n, loop_rows,
              val_rows, loop_png, rem_rows, rem_png, second_rows, second_png, wall, g_max,
              gap, c_vs_py, fric) -> None:
    panda = specmod.load(PANDA)
    second = specmod.load(SECOND)
    L: list[str] = []
    add = L.append
    ref_row = main_rows[0]
    stiff0 = next(r for r in main_rows if r["K"] == STIFF and r["mu"] == 0.0)
    stiff_mu = next(r for r in main_rows if r["K"] == STIFF and r["mu"] and r["mu"] > 0)
    comp0 = next(r for r in main_rows if r["K"] == COMPLIANT and r["mu"] == 0.0)
    add("# The controllers on an independent plant: MuJoCo's contact")
    add("")
    add(f"Generated by `make mujoco` (`python -m harness.studies.mujoco`, {wall / 60:.1f} min, "
        f"MuJoCo {mujoco.__version__}); every number below comes from that run. "
        "`ahc simulate SPEC --plant mujoco --sensor sampled` runs any spec the same way "
        "(`--controller c` for the compiled controller); `[mujoco]` in the spec sets the "
        "contact (README, spec table).")
    add("")
    add("Every other closed-loop result of the project runs on the reference plant, which "
        "enforces the same bilateral rigid constraint phi(q) = 0 that the laws assume. Here "
        "the plant is MuJoCo: the tip is a small sphere that can press in (compliance), slide "
        "with friction and lift off, and the controller reads the normal force that MuJoCo's "
        "contact solver produces (mj_contactForce projected on the surface normal), through "
        "the spec's sensor model.")
    add("")
    add("## The model")
    add("")
    add("`harness/sim/mujoco_plant.py` writes the MJCF itself from the Robot description "
        "(not MuJoCo's URDF import, which would fuse fixed links on its own and know nothing "
        "of locked joints): one body a joint of q placed by (R_i, p_i), the plant's true "
        "inertial parameters (mass_scale, payload) moved from the joint origin to the centre "
        "of mass, joint damping = plant.friction, armature, joint stiffness, frictionloss 0, "
        "no joint limits, no meshes; one sphere of radius mujoco.tip_radius at the contact "
        "point, and the surface (plane, sphere or cylinder geom) shrunk by that radius so that "
        "MuJoCo's signed distance is phi(q). Only the tip-surface pair collides. "
        "`python -m harness.sim.mujoco_plant SPEC` prints the MJCF.")
    add("")
    add(f"**Model conversion.** MuJoCo's inverse dynamics against Pinocchio at {STATES} random "
        "states (q uniform in [-pi, pi], dq, ddq normal; contacts off), largest relative "
        "error (tests/test_mujoco.py asserts < 1e-8):")
    add("")
    add("| robot | n | mj_rne vs rnea | mj_inverse vs rnea + D dq | mj_fullM vs crba |")
    add("|---|---|---|---|---|")
    for robot, e in conv.items():
        add(f"| {robot} ({e['spec']}) | {e['n']} | {e['rne']:.1e} | {e['inverse']:.1e} | "
            f"{e['M']:.1e} |")
    add("")
    add("**Contact law.** MuJoCo's soft constraint, for the normal row with impedance d "
        "(solimp, dmin = dmax = d) and direct solref (-k_s, -b_s), gives "
        "R f = a_ref - a1, a_ref = -(b_s/d) v - (k_s/d) r, R = (1 - d)/d A^ (A^ = MuJoCo's "
        "constant estimate of the inverse inertia at the contact, efc_diagA), r the signed "
        "distance, v its rate, a1 = J ddq. In newtons:")
    add("")
    add("    f = max(0, -K r - B v - m_a a1),   K = k_s / ((1 - d) A^),  B = b_s / ((1 - d) A^),"
        "  m_a = d / ((1 - d) A^)")
    add("")
    add("so the plant sets k_s, b_s for the spec's stiffness K (mujoco.stiffness, N/m) and "
        "damping B = 2 zeta sqrt(K (m_n + m_a)) (mujoco.damping_ratio zeta; m_n the robot's "
        "effective mass along the normal at the start), with a small d (mujoco.impedance = 0.01) so that "
        f"the virtual mass m_a stays negligible (panda-plane: A^ = {law['A_hat']:.4g} 1/kg, "
        f"m_a = {law['m_a']:.3g} kg against m_n = {law['m_n']:.3g} kg). Checked on panda-plane "
        f"at K = {law['K']:g} N/m: pressed in by F/K = {1e3 * law['F'] / law['K']:g} mm under "
        f"tau = G - Phi^T F (F = {law['F']:g} N), MuJoCo gives f = {law['f']:.12g} N and "
        f"max abs(ddq) = {law['ddq']:.1e}; at {law['pressing'] + law['released']} random "
        f"velocities and torques ({law['pressing']} pressing, {law['released']} released) the "
        f"force follows the law to {law['law_error']:.1e} (relative), and is exactly 0 when "
        "the law is negative: the contact is one-sided. Friction: elliptic cone, coefficient "
        "mujoco.friction, its two rows damped mujoco.friction_softening times less than the "
        f"normal row and impratio that number (default {SOFTENING:g}), so that it is Coulomb's "
        "law: stick, or slide with mu f (the section on friction below; at 1, MuJoCo's "
        "default, the cone adds a normal force that grows with the sliding speed). "
        "Stepping: MuJoCo's semi-implicit "
        "Euler at mujoco.timestep (default 0.1 ms, 10 steps a control period), the torque "
        "held over the period; the force the controller reads at tick k is computed at the "
        "state of tick k under the torque held from tick k-1, as on the reference plant "
        "(harness.oracle.loop.sampled_ticks drives both).")
    add("")
    add("The run starts at rest on the desired trajectory (as on the reference plant), "
        "pressed in by f0/K, f0 the force that the torque held before the first tick makes on "
        "a rigid contact, so it starts in equilibrium along the normal (mujoco.initial = "
        "\"preloaded\"). For panda-plane f0 is "
        f"{ref_row['fmax']:.3g} N, not the desired {panda['force.desired']['value']:g} N: the "
        "initial estimates (0.5 x the URDF) miss the weight the surface carries.")
    add("")
    add("## A stiff frictionless contact agrees with the reference plant")
    add("")
    add(f"{PANDA}, {AGREE_S:g} s, Python NE controller, sampled at 1 kHz, frictionless, the "
        "spec as it is (reference plant: 4 RK4 substeps a period):")
    add("")
    add("| stiffness (N/m) | timestep (us) | contact mode omega h | max abs(q - q_ref) (rad) | "
        "RMS f - f_ref (N) | max abs(f - f_ref) (N) | worst penetration (um) | contact kept |")
    add("|---|---|---|---|---|---|---|---|")
    for a in agree:
        add(f"| {a['K']:.0e} | {a['h'] * 1e6:g} | {a['omega'] * a['h']:.3f} | {a['dq']:.2e} | "
            f"{a['df_rms']:.3g} | {a['df_max']:.3g} | {1e6 * a['pen']:.3g} | "
            f"{fmt(a['kept'])} |")
    add("")
    best = min(agree, key=lambda a: a["dq"])
    add(f"At {best['K']:.0e} N/m and {best['h'] * 1e6:g} us the two plants agree to "
        f"{best['dq']:.1e} rad and {best['df_rms']:.2g} N RMS (of "
        f"{panda['force.desired']['value']:g} N) over the second. Why they differ at all: "
        "(1) compliance: the contact is a spring, so the normal direction has its own mode "
        "(omega = sqrt(K/m_n)), the tip sits f/K inside the surface, and the force follows "
        "the torque through that mode instead of instantly; the gap falls as the stiffness "
        "rises (first rows); (2) the integrator: MuJoCo's semi-implicit Euler is first order, "
        "so at high stiffness what is left halves with the time step (last rows), against "
        "the reference plant's RK4. tests/test_mujoco.py asserts the 1e8 N/m, 25 us "
        "row below 1e-4 rad and 0.2 N, and that it is well below the 1e6 N/m row.")
    add("")
    add(f"![agreement](img/{agree_png.name})")
    add("")
    add(f"## {PANDA}: the compiled controller on MuJoCo")
    add("")
    add(f"The compiled NE controller of `{PANDA}` as it is (generated C, the spec's gains, "
        f"K_fi = {panda['gains.K_fi']:g}, phi_tol = {panda['controller.phi_tol'] * 1e3:g} mm), "
        f"sampled at 1 kHz, {DURATION:g} s, true plant 1.2 x the URDF masses plus a 1 kg "
        f"payload, estimates starting at 0.5 x the URDF. Stiff contact {STIFF:.0e} N/m, "
        f"compliant {COMPLIANT:.0e} N/m, both critically damped; friction with the default "
        f"mujoco.friction_softening = {SOFTENING:g} (a Coulomb contact; the friction section "
        "below runs MuJoCo's own friction rows). "
        "\"contact kept\": normal force > 0 at every 1 kHz sample; on the reference plant "
        "(bilateral) the same column says whether its force stayed positive, i.e. whether a "
        "one-sided contact could have produced it. \"CONTACT_LOST\": when the C step "
        "first returned its warning status 1 (the measured force below limits.contact_min "
        "for limits.contact_samples samples; README, the status contract). \"stopped\": the "
        "run ended early (a divergence bound, or an error status of the C step, e.g. -4 when "
        "|phi(q)| exceeds phi_tol, -12 when a force sample is above limits.force_max; the "
        "harness stops at the first, where a HAL would apply its safe torque).")
    add("")
    L += table(main_rows)
    add("")
    add(f"![force](img/{force_png.name})")
    add("")
    for slug, png in pngs.items():
        add(f"![{slug}](img/{png.name})")
        add("")
    add("## Where the laws degrade, and why")
    add("")
    add("The laws assume a bilateral rigid constraint: the normal force is whatever "
        "lambda = rows dep of (M ddq + C dq + G) - tau1 comes to, positive or negative, "
        "instantly, and no tangential force exists.")
    add("")
    sep = ref_row["fmin"] is not None and ref_row["fmin"] <= 0
    add(f"**Separation.** On the reference plant the force ranges from {fmt(ref_row['fmin'])} "
        f"N (at t = {fmt(ref_row['t_fmin'])} s) to {fmt(ref_row['fmax'])} N (at t = "
        f"{fmt(ref_row['t_fmax'])} s) around "
        f"the desired {panda['force.desired']['value']:g} N"
        + (": the bilateral constraint *pulls* at times. A one-sided contact cannot; there "
           "the tip lets go." if sep else ": it never pulls.")
        + " On the stiff frictionless MuJoCo contact the force was 0 at "
        + (f"{fmt(stiff0['lost'])} samples (first at {fmt(stiff0['first'])} s)."
           if stiff0["lost"] else "no sample.")
        + " The criterion is "
        "plant-independent: a one-sided contact holds only where the law's force on the "
        "rigid plant stays positive, with a margin for the contact's own dynamics.")
    add("")
    add(f"**Compliance.** At {COMPLIANT:.0e} N/m the tip sits f/K inside the surface: "
        f"{fmt(1e3 * comp0['pen'])} mm at the worst, which is f0/K at the start "
        f"({fmt(ref_row['fmax'])} N / {COMPLIANT:.0e} N/m), "
        f"{'under' if comp0['pen'] < panda['controller.phi_tol'] else 'over'} the C step's "
        f"phi_tol of {panda['controller.phi_tol'] * 1e3:g} mm; beyond it the step reads 'off the "
        "surface' (status -4). The laws compute E, X and Omega at a q that is off the "
        "constraint, and nothing in them damps the normal mode (omega = sqrt(K/m_n) = "
        f"{np.sqrt(COMPLIANT / m_n):.3g} rad/s here): the contact's own damping must. The "
        "force follows the torque through that mode instead of instantly; the next section "
        "derives what this does to the force gains. Critically damped, the compliant contact "
        f"tracks the force {'better' if comp0['f_last'] < ref_row['f_last'] else 'worse'} "
        "in the last second than the rigid plant "
        f"({fmt(comp0['f_last'])} N against {fmt(ref_row['f_last'])} N RMS)"
        + ".")
    add("")
    fr = [r for r in main_rows if r["mu"] and r["mu"] > 0]
    kept_fr = [r for r in fr if r["kept"]]
    lost_fr = [r for r in fr if not r["kept"]]

    def where(r):
        return r["label"].replace("MuJoCo ", "")
    comp_mu = next(r for r in main_rows if r["K"] == COMPLIANT and r["mu"] and r["mu"] > 0)
    txt = (f"**Friction.** With friction {fmt(MU)} (a Coulomb contact: the default "
           "friction_softening, next section) ")
    if kept_fr:
        txt += ("the contact is kept (" + "; ".join(f"{where(r)}: min f {fmt(r['fmin'])} N"
                                                   for r in kept_fr) + ")")
    if lost_fr:
        txt += (("; " if kept_fr else "") + "it is lost (" + "; ".join(
            f"{where(r)}: first f <= 0 at {fmt(r['first'])} s"
            + (f", stopped at {r['at']:.3f} s, {r['what'].split(':')[0]}" if r["diverged"]
               else "") for r in lost_fr) + ")")
    add(txt + ". The tangential force mu f is in no regressor: it is a disturbance of the "
        "motion, which the laws meet only through the motion error s it creates, and the "
        "adaptation, driven by s, moves the estimates to explain a force the regressor cannot "
        "represent; the position error over the last second is "
        f"{fmt(stiff_mu['pos'])} rad with friction against {fmt(stiff0['pos'])} rad without "
        f"(stiff), {fmt(comp_mu['pos'])} against {fmt(comp0['pos'])} rad (compliant), and the "
        "friction runs of the last section (adapting against frozen estimates) separate the "
        "two. The rigid-body effect of friction on the normal force is small here: on a rigid "
        "contact f = f0 / (1 - mu g), g = n^T A_c t / n^T A_c n with A_c = J M^-1 J^T the "
        "contact point's inverse inertia and t the sliding direction (Painlevé's ratio; "
        f"mu g >= 1 would jam); along the stiff run max abs(g) = {g_max:.3g}, so mu g <= "
        f"{MU * g_max:.2g} at mu = {MU:g}.")
    add("")
    # --- the friction section
    tl, lost_at = fric["timeline"], fric["lost_at"]
    B, m_a, d_imp = tl["B"], tl["m_a"], tl["d"]
    f_d = float(panda["force.desired"]["value"])
    add("## Friction: MuJoCo's elliptic cone and a Coulomb contact")
    add("")
    add("MuJoCo's friction is two more soft-constraint rows of the contact, like the normal row "
        "of the model section: direct damping b_T (the pair's solreffriction), impedance "
        "R_T = R / impratio. Below the cone, in newtons, with v_t and a_t the contact point's "
        "slip velocity and acceleration:")
    add("")
    add("    f_T = -B_T v_t - m_T a_t,   B_T = B (b_T / b_s) impratio,   m_T = m_a impratio")
    add("")
    add("While the contact slides, the solver projects the unconstrained forces (f_N*, f_T*) "
        "(f_N* the normal row's spring-damper law, f_T* what the friction rows would carry "
        "without the cone) on the cone |f_T| <= mu f_N in the metric of R:")
    add("")
    add("    f_N = (f_N* + mu f_T* / impratio) / (1 + mu^2 / impratio),   |f_T| = mu f_N")
    add("")
    add("MuJoCo's defaults (solreffriction = solref, impratio 1: mujoco.friction_softening = 1 "
        "here) make the friction viscous with the normal row's damping below the cone, "
        f"f_T* about B v_t (B = {B:.4g} N s/m on {PANDA}'s stiff contact), so the cone adds "
        f"about mu B v_t / (1 + mu^2) to the normal force, {1e-3 * MU * B / (1 + MU ** 2):.3g} N "
        f"per mm/s of slip at mu = {MU:g}: a force the spring-damper law does not have. The "
        "controller keeps pressing with the force it measures, so the spring unloads and the "
        "tip moves out of the surface while the measured force stays near the desired one, "
        "until the projection cannot hold it and the contact lets go.")
    add("")
    if lost_at is not None:
        cone_i = np.flatnonzero(tl["cone"] > 0)
        first_cone = float(tl["t"][cone_i[0]]) if cone_i.size else None
        k_lost = int(np.argmax(tl["t"] >= lost_at))
        t0 = max(0.0, (first_cone if first_cone is not None else lost_at) - 0.010)
        rows_i = [k for k in range(len(tl["t"])) if t0 - 1e-9 <= tl["t"][k] <= lost_at + 1e-9
                  and round(tl["t"][k] * 1e3) % 2 == round(lost_at * 1e3) % 2]
        add(f"{PANDA}, stiff contact, friction {MU:g}, friction_softening 1, the compiled "
            "controller (the run of the table below); the run's states and held torques "
            "replayed: f_N* from the same contact without friction (unclipped), f_T* from "
            "MuJoCo's friction rows, and the normal force the default friction_softening "
            f"({SOFTENING:g}) gives at the same state and torque:")
        add("")
        add("| t (s) | slip (mm/s) | on the cone | MuJoCo f (N) | law f_N* (N) | f_T* (N) | "
            "(f_N* + mu f_T*) / (1 + mu^2) (N) | f, friction_softening "
            f"{SOFTENING:g} (N) |")
        add("|---|---|---|---|---|---|---|---|")
        for k in rows_i:
            on = tl["cone"][k] > 0
            pred = (tl["law"][k] + MU * tl["f_t_star"][k]) / (1 + MU ** 2)
            add(f"| {tl['t'][k]:.3f} | {1e3 * tl['slip'][k]:.3g} | {fmt(bool(on))} | "
                f"{tl['f'][k]:.3f} | {tl['law'][k]:.3f} | {tl['f_t_star'][k]:.3g} | "
                + (f"{pred:.3f}" if on else "-") + f" | {tl['f_default'][k]:.3f} |")
        add("")
        pre = slice(0, max(1, cone_i[0]) if cone_i.size else k_lost)
        on_c = cone_i[cone_i < k_lost]
        formula = np.abs(tl["f"] - (tl["law"] + MU * tl["f_t_star"]) / (1 + MU ** 2))
        k_big = int(on_c[np.argmax((tl["f"] - tl["law"])[on_c])]) if on_c.size else None
        add("Inside the cone the tip creeps (slip at most "
            f"{1e3 * np.max(tl['slip'][pre]):.2g} mm/s until "
            f"{tl['t'][pre][-1]:.3f} s) and the "
            "normal force is the law's (to "
            f"{np.max(np.abs(tl['f'] - tl['law'])[pre]):.2g} N); "
            + (f"on the cone from {first_cone:.3f} s the formula gives MuJoCo's force to "
               f"{np.max(formula[on_c]):.2g} N, and the excess grows with the slip: at "
               f"{tl['t'][k_big]:.3f} s MuJoCo gives {tl['f'][k_big]:.3g} N where the law "
               f"gives {tl['law'][k_big]:.3g} N"
               + (" (the tip moving out of the surface)" if tl["law"][k_big] < 0 else "")
               + f", the default friction_softening {tl['f_default'][k_big]:.3g} N; "
               if k_big is not None else "")
            + f"the contact is lost at {lost_at:.3f} s. The tip then bounces, each return "
            "an impact of the slip speed's size (the runs of the table below).")
        add("")
        add(f"![friction cone](img/{fric['cone_png'].name})")
        add("")
    v_lim = (1 + MU ** 2) * f_d / (MU * B)
    v_peak = fric["v_peak"]
    add("**A threshold.** Sliding steadily at v_t (a_t = 0, f_T* = B v_t) on the cone holds the "
        "desired force f_d only if f_N* = (1 + mu^2) f_d - mu B v_t >= 0:")
    add("")
    add("    v_t < (1 + mu^2) f_d / (mu B)")
    add("")
    add(f"{1e3 * v_lim:.3g} mm/s at mu = {MU:g} and f_d = {f_d:g} N, while the desired "
        f"speed of {PANDA}'s contact point reaches {1e3 * v_peak:.0f} mm/s in the first "
        f"{THRESHOLD_S:g} s. A run that follows the trajectory keeps contact only for mu "
        "below the smaller root mu* of mu^2 f_d - mu B v_peak + f_d = 0 (about "
        f"f_d / (B v_peak)). Measured: stiff contact, friction_softening 1, compiled "
        f"controller, {THRESHOLD_S:g} s:")
    add("")
    add("| desired force (N) | friction | predicted mu* | contact kept | first f <= 0 (s) | "
        "min f (N) | max f (N) | stopped |")
    add("|---|---|---|---|---|---|---|---|")
    verdicts = []
    for fd in THRESHOLD_MU:
        rs = [r for r in fric["thr_rows"] if r["f_d"] == fd]
        mu_star = threshold_mu(fd, B, v_peak)
        for r in rs:
            stop = "no" if not r["diverged"] else f"{r['at']:.3f} s ({r['what'].split(':')[0]})"
            add(f"| {fd:g} | {fmt(r['mu'])} | {mu_star:.3f} | {fmt(r['kept'])} | "
                f"{fmt(r['first'])} | {fmt(r['fmin'])} | {fmt(r['fmax'])} | {stop} |")
        kept_mu = [r["mu"] for r in rs if r["kept"]]
        lost_mu = [r["mu"] for r in rs if not r["kept"]]
        v = f"at {fd:g} N "
        if kept_mu and lost_mu and max(kept_mu) < min(lost_mu):
            v += (f"kept up to {fmt(max(kept_mu))} and lost from {fmt(min(lost_mu))}, predicted "
                  f"{mu_star:.3f}"
                  + (" (inside)" if max(kept_mu) <= mu_star <= min(lost_mu) else
                     " (outside that interval)"))
        else:
            v += ("kept at " + (", ".join(fmt(m) for m in kept_mu) or "none") + ", lost at "
                  + (", ".join(fmt(m) for m in lost_mu) or "none")
                  + f", predicted {mu_star:.3f}")
        verdicts.append(v)
    add("")
    add("Contact " + "; ".join(verdicts) + ". With MuJoCo's own friction rows a sliding "
        "contact holds only a friction coefficient of the order f_d / (B v), far below any "
        "real tool's.")
    add("")
    X = SOFTENING
    d_T = X * d_imp / (X * d_imp + 1 - d_imp)
    add(f"**The remedy** (`mujoco.friction_softening` = X, default {X:g}): the plant sets "
        "b_T = b_s / X and impratio = X. B_T stays B; the normal-force excess mu f_T* / X is "
        f"X times smaller; and the rows' virtual mass m_T = X m_a ({X * m_a:.3g} kg here) makes "
        f"them nearly rigid below the cone (impedance X d / (X d + 1 - d) = {d_T:.2f}, against "
        f"d = {d_imp:g} of the normal row): the contact sticks, or slides with f_T = mu f_N, "
        "Coulomb's law (tests/test_mujoco.py: mu f to 1 % above 20 mm/s of slip). Neither "
        "change alone does it: impratio alone raises f_T* with it (B_T = B impratio), so "
        "mu f_T* / impratio stays mu B v_t; solreffriction alone divides B_T by X, a viscous "
        f"friction up to X times the slip speed (mu f_d / B_T = {MU * f_d * X / B:.3g} m/s "
        f"at {f_d:g} N), not Coulomb's. Along the default runs, every 10 ms while in "
        "contact, MuJoCo's normal force exceeds the spring-damper law by "
        + "; ".join(f"{robot} {label.replace('MuJoCo ', '')}: median {np.median(e):+.2g} N, "
                    f"largest {np.max(e):+.2g} N"
                    for (robot, label), e in fric["excess"].items() if e.size)
        + f". The runs, compiled controllers, {DURATION:g} s, both robots, the default "
        "against MuJoCo's own friction rows:")
    add("")
    L.extend(table(fric["effect"]))
    add("")
    eff = fric["effect"]
    pairs = [(eff[i], eff[i + 1]) for i in range(0, len(eff), 2)]

    def verdict(r):
        return ("kept contact" if r["kept"] else f"lost contact at {fmt(r['first'])} s"
                + (f" and stopped at {r['at']:.3f} s" if r["diverged"] else ""))
    add("By run: " + "; ".join(
        f"{a['label'].split(',')[0]}: {verdict(a)} with the default, {verdict(b)} with "
        "friction_softening 1" for a, b in pairs) + ".")
    add("")
    comp_lost = [(a, robot) for (a, _), robot in zip(pairs, [PANDA, PANDA, SECOND, SECOND])
                 if a["K"] == COMPLIANT and not a["kept"]]
    if comp_lost:
        msg = []
        for a, robot in comp_lost:
            rows0 = main_rows if robot == PANDA else second_rows
            c0 = next(r for r in rows0 if r["K"] == COMPLIANT and r["mu"] == 0.0)
            msg.append(f"{robot}: first f <= 0 at {fmt(a['first'])} s with friction, where the "
                       f"frictionless compliant run dips to {fmt(c0['fmin'])} N (at "
                       f"{fmt(c0['t_fmin'])} s)")
        add("The compliant contacts still let go with friction (" + "; ".join(msg) + "): the "
            "compliant contact's own thin margin at the start, which a small tangential "
            "disturbance closes (the desired-force floor of the last section widens it).")
        add("")
    add("## The force loop on a compliant contact: a gain bound")
    add("")
    add("Along the normal the contact is m_n r'' + B r' + K r = p, f = K r + B r' (r the "
        "pressed depth, p the pressing force the torque makes), and the laws' force channel "
        "is p_k = K_f f_d - (K_f - 1) f_k - K_fi z_k, z_{k+1} = z_k + dt (f_k - f_d) "
        "(kappa, with the integral term). Continuous time (Routh on "
        "m s^3 + K_f B s^2 + (K_f K + K_fi B) s + K_fi K):")
    add("")
    add("    stable  iff  K_f > 0, K_fi >= 0 and  K_fi (1 - 4 zeta^2 K_f) < 2 zeta omega K_f^2,"
        "   omega = sqrt(K / m_n)")
    add("")
    add("so with K_f = 1 any K_fi is stable for zeta >= 1/2, and K_fi < 2 zeta omega / "
        "(1 - 4 zeta^2) below it: a lightly damped soft contact caps the integral gain near "
        "2 zeta omega. The sampled loop (ZOH at 1 kHz, the force read at the tick) adds the "
        "rigid limits of harness/oracle/analysis.py (0 < K_f < 2, dt K_fi < 1) as K grows. "
        f"Spectral radius of the sampled loop at the spec's K_f = {panda['gains.K_f']:g}, "
        f"K_fi = {panda['gains.K_fi']:g}, and the largest stable K_fi (sampled, by "
        f"bisection; continuous bound beside it), m_n = {m_n:.3g} kg:")
    add("")
    add("| stiffness (N/m) | damping ratio | omega (rad/s) | spectral radius | "
        "largest stable K_fi, sampled (1/s) | continuous bound (1/s) |")
    add("|---|---|---|---|---|---|")
    for r in loop_rows:
        add(f"| {r['K']:.0e} | {r['zeta']:g} | {r['omega']:.3g} | {r['rho']:.4f} | "
            f"{r['K_fi_max']:.3g} | {fmt(r['K_fi_cont'])} |")
    add("")
    add("The analysis takes the normal direction alone (the motion loop and the adaptation "
        "as slow disturbances). Closed-loop check on MuJoCo (frictionless, compliant, lightly "
        f"damped; phi_tol {PHI_TOL_COMPLIANT * 1e3:g} mm so that the pressed-in tip is not "
        "read as off the surface):")
    add("")
    L += table(val_rows)
    add("")
    add(f"![force loop](img/{loop_png.name})")
    add("")
    add("## What the controller needs to hold contact")
    add("")
    L += table(rem_rows)
    add("")
    add(f"![remedies](img/{rem_png.name})")
    add("")
    floor = {r["label"]: r for r in rem_rows if f"desired force {FLOOR:g} N" in r["label"]}
    ref_floor = next(r for r in floor.values() if r["plant"] == "reference")
    add("- **A desired-force floor.** The desired force must exceed the largest dip of the "
        "law's force below it (on the reference plant: f_d - min f) with a margin: "
        f"at {FLOOR:g} N the rigid plant's minimum is {fmt(ref_floor['fmin'])} N, and on "
        "MuJoCo " + "; ".join(f"{r['label'].split(',')[0]}: contact kept {fmt(r['kept'])} "
                               f"(min f {fmt(r['fmin'])} N)"
                               for r in floor.values() if r["plant"] == "mujoco")
        + ". Check it on the reference plant before hardware: min f > 0 there is necessary.")
    add("- **phi_tol above the compression.** The C step refuses |phi(q)| > "
        "controller.phi_tol; on a compliant contact phi = -f/K while pressing, so phi_tol "
        "must exceed the largest force over K (here the start: f0/K = "
        f"{1e3 * ref_row['fmax'] / COMPLIANT:.3g} mm at {COMPLIANT:.0e} N/m, "
        f"{1e3 * (ref_row['fmax'] + FLOOR - panda['force.desired']['value']) / COMPLIANT:.3g}"
        f" mm with the {FLOOR:g} N floor), or the controller stops a healthy run.")
    unstable = [r for r in loop_rows if r["rho"] >= 1]
    add("- **Force gains within the compliant bound** of the previous section: K_fi below "
        "2 zeta omega / (1 - 4 zeta^2) on a soft, lightly damped contact. The spec's "
        f"K_fi = {panda['gains.K_fi']:g} 1/s is unstable at "
        + (", ".join(f"{r['K']:.0e} N/m with damping ratio {r['zeta']:g}" for r in unstable)
           if unstable else "none of the tabulated contacts")
        + "; and damping along the normal must come from the contact or the tool (the laws "
        "add none).")
    fric_rem = [r for r in rem_rows if "friction 0.5" in r["label"]]
    cone_rem = [r for r in fric_rem if "friction_softening" in r["label"]]
    fric_rem = [r for r in fric_rem if r not in cone_rem]
    adapting = [r for r in fric_rem if "adapting" in r["label"]]
    frozen = [r for r in fric_rem if "frozen" in r["label"]]
    true_links = [r for r in frozen if "true links" in r["label"]]

    def short(r):
        return f"{r['label'].split(',')[0]} {r['label'].split(', ')[-1]}"

    def kind(r):
        return r["label"].split(",")[0]
    better = [(a, t) for a in adapting for t in true_links
              if kind(a) == kind(t) and "slower" not in a["label"]]
    summary = ""
    if adapting and all(r["kept"] for r in adapting):
        summary = "Every adapting run keeps contact"
        if better and all(a["pos"] < t["pos"] for a, t in better):
            summary += (" and tracks better than the estimates frozen at the true links ("
                        + "; ".join(f"{kind(a)}: {fmt(a['pos'])} against {fmt(t['pos'])} rad"
                                    for a, t in better) + ")")
        summary += ". "
    elif adapting:
        summary = ("Adapting runs that lost contact: "
                   + ", ".join(short(r) for r in adapting if not r["kept"]) + ". ")
    stiff_true = next((r for r in true_links if kind(r) == "stiff"), None)
    stiff_adapt = next((r for r in adapting if kind(r) == "stiff"), None)
    history = ""
    if cone_rem and stiff_true is not None:
        c = cone_rem[0]
        history = (
            "An earlier version of this document ran these rows on MuJoCo's own friction rows "
            "(friction_softening 1), where every adapting run lost contact and the runs frozen "
            "at the true links kept it, and concluded that friction must be kept out of the "
            "adaptation. It was the elliptic cone's normal force of the friction section, "
            "which grows with the slip speed, not the adaptation: the stiff run frozen at the "
            f"true links, run again at friction_softening 1, {'kept' if c['kept'] else 'lost'} "
            f"contact with its contact point slipping {1e3 * c['slip_rms']:.2g} mm/s RMS, "
            f"against {1e3 * stiff_true['slip_rms']:.3g} mm/s for the same estimates on the "
            "Coulomb contact"
            + (f" and {1e3 * stiff_adapt['slip_rms']:.3g} mm/s adapting" if stiff_adapt else "")
            + f" (desired {1e3 * fric['v_desired_rms']:.3g} mm/s): the frozen arm "
            + ("hardly slid, so the cone had little to add."
               if c["kept"] and c["slip_rms"] < 0.1 * fric["v_desired_rms"] else
               "slid.")
            + " ")
    add(f"- **Friction and the adaptation.** Under friction {MU:g} at {FRICTION_FORCE:g} N "
        "(the default friction_softening): "
        + "; ".join(f"{short(r)}: {'kept' if r['kept'] else 'lost'} contact, "
                    f"{fmt(r['pos'])} rad RMS" for r in adapting + frozen) + ". "
        + summary + history
        + ("Frozen at the initial estimates the arm hardly tracks. "
           if all(r["pos"] > 0.5 for r in frozen if "theta0" in r["label"]) and frozen else "")
        + "The physical adaptation keeps the estimates physical meanwhile (its certificate "
        + (f"refused {fmt(stiff_mu['refused'])} link updates in the {stiff_mu['end']:.3g} s "
           "of the stiff friction run of the main table" if stiff_mu["refused"]
           else "refused no update in the stiff friction run of the main table")
        + ").")
    add("- **Next: a Coulomb friction term in the law.** The tangential force is mu f along "
        "the slip, linear in mu, and f is measured: a term tau += J^T (f t_hat) mu_hat, "
        "t_hat = v_t / sqrt(|v_t|^2 + (5 mm/s)^2), with mu_hat known or adapted from s like "
        "the inertial estimates, would take out the disturbance the regressor cannot "
        "represent (the position error friction leaves in the tables above). Not built: work "
        "for codegen/laws.py.")
    warned = [(robot, r) for robot, rows in ((PANDA, main_rows), (SECOND, second_rows))
              for r in rows if r["warned"] is not None]
    add("- **The contact-loss status.** The C step returns CONTACT_LOST (status 1, a "
        "warning: the torque is still computed) once the measured force has stayed below "
        f"limits.contact_min for limits.contact_samples samples ({panda['limits.contact_samples']} "
        "here); the HAL decides what to do (retract, stop the task, re-approach). "
        + ("In the runs above it fired " + "; ".join(
            f"{robot} {r['label'].replace('MuJoCo ', '')}: at {fmt(r['warned'])} s (first f <= 0 at "
            f"{fmt(r['first'])} s" + (f", stopped at {r['at']:.3f} s)" if r["diverged"] else ")")
            for robot, r in warned) + ": before the error statuses, which come only once the tip is "
           "phi_tol away or hits back." if warned else "It never fired in the runs above.")
        + " The adaptation and the force integral still run while it holds; a HAL that "
        "keeps the controller in the loop without contact should stop calling step, or "
        "seek it back to the trajectory after re-approaching.")
    add("")
    add("## The compiled controller and its reference off the constraint")
    add("")
    add("On the reference plant the compiled controller and the Python reference agree to "
        f"round-off (`ahc verify`; over {AGREE_S:g} s of closed loop "
        f"{c_vs_py['reference']:.1e} rad). A real contact "
        "produces states the rigid plant never does: q pressed in (phi = -f/K) and a normal "
        "velocity (dq not equal to X dq2). The two implementations must agree there too "
        f"(first step of fresh controllers at q_d(0) of {PANDA}): "
        f"on the surface {gap['on']:.1e} N m; "
        + "; ".join(f"pressed in by {-1e3 * v[1]:.3g} mm: {v[0]:.1e} N m"
                    for k, v in gap.items() if isinstance(k, tuple) and k[0] == "depth")
        + "; " + "; ".join(f"normal speed {1e3 * k[1]:g} mm/s: {v:.1e} N m"
                           for k, v in gap.items() if isinstance(k, tuple) and k[0] == "speed")
        + f"; in closed loop on MuJoCo ({STIFF:.0e} N/m) they drift apart by "
        f"{c_vs_py['mujoco']:.1e} rad in {AGREE_S:g} s (tests/test_mujoco.py bounds it). "
        "An earlier version differed here by 0.1 N m at a 1 cm/s normal speed: the NE recursion's damping "
        "term took the measured dq where the reference took X s, which agree only on the "
        "constraint; both now take X s, and `ahc verify` samples a quarter of its states off "
        "the surface so that such a term cannot hide again.")
    add("")
    add(f"## A second robot: {SECOND}")
    add("")
    sc = second.surfaces[0]
    add(f"UR5, a point 5 cm beyond tool0 pressing on a horizontal cylinder (radius "
        f"{sc.radius:g} m, axis {list(sc.normal)}), compiled {second['controller.scheme']} "
        f"controller ({second['controller.estimates']} estimates, K_fi = "
        f"{second['gains.K_fi']:g}), same true-plant changes, sampled at 1 kHz, "
        f"{DURATION:g} s. MuJoCo's sphere-cylinder contact; the cylinder is "
        "finite in MuJoCo (4 m long), far longer than the stroke.")
    add("")
    L += table(second_rows)
    add("")
    add(f"![ur5](img/{second_png.name})")
    add("")
    (DOCS / "mujoco.md").write_text("\n".join(L))
    print(f"wrote {DOCS / 'mujoco.md'}")


if __name__ == "__main__":
    sys.exit(main())
