"""The MuJoCo plant (harness.sim.mujoco_plant, issue 10) against independent references.

- The model conversion: MuJoCo's inverse dynamics (mj_rne, mj_inverse) and mass matrix against
  Pinocchio on the built-in robots with the true-plant changes, random states, 1e-8 relative.
- The geometry: MuJoCo's signed distance and contact normal are phi(q) and the surface normal.
- The contact law: f = -K r - B v - m_a J ddq exactly when pressing, 0 when not (one-sided);
  static penetration = force / stiffness.
- Closed loop: with a very stiff frictionless contact the MuJoCo loop and the reference plant
  agree over 1 s of panda-plane, and the gap shrinks with stiffness; the compiled controller
  runs on MuJoCo through `ahc simulate` and agrees with the Python reference on the same plant.
"""
from __future__ import annotations

import json

import mujoco  # in the test extra: a missing install must fail here, not skip
import numpy as np
import pinocchio as pin
import pytest
from conftest import ROBOT_SPECS, pin_model_with, relerr

from codegen import spec
from codegen.errors import SpecError
from harness.cli import main as cli
from harness.oracle.plant import true_theta
from harness.oracle.reference import Reference
from harness.sim import simulate
from harness.sim.mujoco_plant import MujocoPlant

RNE_TOL = 1e-8          # relative, the bound for the model conversion
FRICTION = 0.3          # N m s/rad, a joint damping to check plant.friction -> MuJoCo damping


def plant_of(name: str, *overrides: str, f_preload=10.0):
    """(spec, Reference, MujocoPlant, q on the spec's surface at nominal q2, preloaded x0)."""
    s = spec.load(name).with_overrides(list(overrides))
    ref = Reference.from_spec(s)
    pl = MujocoPlant(s, ref, f_preload=np.array([f_preload]))
    q, dq, _ = ref.complete(ref.q_nominal[ref.ind], np.zeros(ref.m))
    return s, ref, pl, q, pl.initial_state(q, dq)


# --- the model conversion ----------------------------------------------------------------------

@pytest.mark.parametrize("robot", list(ROBOT_SPECS))
def test_inverse_dynamics_matches_pinocchio(robot):
    """mj_rne (M ddq + C dq + G), mj_inverse (+ joint damping D dq) and mj_fullM against
    Pinocchio's rnea / crba with the plant's true parameters (mass_scale, payload), on an
    independent Pinocchio model (conftest.pin_model_with)."""
    s, ref, pl, _, _ = plant_of(ROBOT_SPECS[robot], f"plant.friction={FRICTION}")
    m, d = pl.model, pl.data
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT     # free motion: no surface
    model = pin_model_with(ref.robot, true_theta(s, ref.robot))
    data = model.createData()
    rng = np.random.default_rng(10)
    worst = dict(rne=0.0, inverse=0.0, M=0.0)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, ref.n)
        dq, ddq = rng.standard_normal(ref.n), rng.standard_normal(ref.n)
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, dq, 0.0
        mujoco.mj_forward(m, d)
        d.qacc[:] = ddq
        out = np.zeros(ref.n)
        mujoco.mj_rne(m, d, 1, out)
        tau = pin.rnea(model, data, ref.robot.pin_q(q), dq, ddq)
        worst["rne"] = max(worst["rne"], relerr(out, tau))
        mujoco.mj_inverse(m, d)
        worst["inverse"] = max(worst["inverse"], relerr(d.qfrc_inverse, tau + FRICTION * dq))
        M = np.zeros((ref.n, ref.n))
        mujoco.mj_fullM(m, d, M)
        Mp = pin.crba(model, data, ref.robot.pin_q(q))
        worst["M"] = max(worst["M"], relerr(M, np.triu(Mp) + np.triu(Mp, 1).T))
    assert max(worst.values()) < RNE_TOL, worst


# --- geometry and the contact law ---------------------------------------------------------------

@pytest.mark.parametrize("name", ["panda-plane", "panda-sphere", "ur5-cylinder"])
def test_signed_distance_is_phi(name):
    """With a margin, MuJoCo reports the contact on both sides of the surface: its distance is
    phi(q) (1e-9 m) and its normal the surface's outward normal (the contact frame's normal
    points from geom1 to geom2; MuJoCo may swap the pair's order)."""
    s, ref, pl, q0, _ = plant_of(name)
    pl.model.pair_margin[0] = 0.05
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = q0 + 0.02 * rng.uniform(-1, 1, ref.n)
        pl.accel_and_force(q, np.zeros(ref.n), np.zeros(ref.n))
        (c,) = [pl.data.contact[k] for k in range(pl.data.ncon)]
        assert abs(c.dist - pl.ref_true.phi(q)[0]) < 1e-9
        towards_tip = 1.0 if c.geom2 == pl._tip else -1.0
        assert np.allclose(towards_tip * c.frame[:3], pl.ref_true.normals(q)[0], atol=1e-9)


@pytest.mark.parametrize("impedance", [0.01, 0.5, 0.9])
def test_contact_law_is_spring_damper_and_one_sided(impedance):
    """At random velocities and torques the normal force is f = max(0, -K r - B v - m_a a1),
    r = phi, v = Phi dq, a1 = Phi ddq (MuJoCo's constraint acceleration has no dPhi dq term),
    to 1e-9 relative: the calibration of harness.sim.mujoco_plant's docstring. At rest under
    tau = G - Phi^T F the tip sits at the preloaded penetration F / K with f = F and ddq = 0."""
    F, K = 10.0, 1e5
    _, ref, pl, _, x0 = plant_of("panda-plane", f"mujoco.impedance={impedance}",
                                 f"mujoco.stiffness={K}", f_preload=F)
    rt = pl.ref_true
    q = x0[:ref.n]
    assert abs(rt.phi(q)[0] + F / K) < 1e-12
    ddq, f = pl.accel_and_force(q, np.zeros(ref.n), rt.G(q) - rt.Phi(q)[0] * F)
    assert abs(f[0] - F) < 1e-9 * F and np.max(np.abs(ddq)) < 1e-9
    assert abs(pl.last_contact.penetration[0] - F / K) < 1e-12
    rng = np.random.default_rng(4)
    pressing = released = 0
    for _ in range(12):
        dq = 0.3 * rng.standard_normal(ref.n)
        ddq, f = pl.accel_and_force(q, dq, rt.G(q) + 5 * rng.standard_normal(ref.n))
        Phi = rt.Phi(q)[0]
        law = -K * rt.phi(q)[0] - pl.B[0] * (Phi @ dq) - pl.m_virtual * (Phi @ ddq)
        if law > 0:
            pressing += 1
            assert abs(f[0] - law) < 1e-9 * abs(law)
        else:
            released += 1
            assert f[0] == 0.0
    assert pressing and released


def test_printed_mjcf_reloads_with_the_calibration(capsys):
    """`python -m harness.sim.mujoco_plant SPEC` prints an MJCF that MuJoCo loads with the
    calibrated contact of the plant (exactly: repr of a float reads back)."""
    from harness.sim.mujoco_plant import main
    assert main(["panda-sphere"]) == 0
    m = mujoco.MjModel.from_xml_string(capsys.readouterr().out)
    _, _, pl, _, _ = plant_of("panda-sphere")
    pl._calibrate(pl.ref.q_nominal)
    assert np.array_equal(m.pair_solref, pl.model.pair_solref)
    assert np.array_equal(m.pair_solimp, pl.model.pair_solimp)
    assert np.array_equal(m.pair_solreffriction, pl.model.pair_solreffriction)
    assert m.opt.impratio == pl.model.opt.impratio == pl.softening
    assert m.nbody == pl.model.nbody and m.ngeom == pl.model.ngeom


def test_bad_mujoco_fields_name_the_field(capsys):
    def err(*args):
        code = cli(["simulate", "panda-plane", "--plant", "mujoco", "--quiet", "--duration",
                    "0.01", *args])
        out = capsys.readouterr().err.strip()
        assert code == 2 and len(out.splitlines()) == 1, out
        return out
    assert "mujoco.timestep" in err("--sensor", "sampled", "--set", "mujoco.timestep=3e-4")
    assert "mujoco.timestep" in err("--sensor", "sampled", "--set", "mujoco.stiffness=1e10")
    assert "mujoco.impedance" in err("--sensor", "sampled", "--set", "mujoco.impedance=1.0")
    assert "mujoco.initial" in err("--sensor", "sampled", "--set", 'mujoco.initial="x"')
    assert "mujoco.friction_softening" in err("--sensor", "sampled", "--set",
                                              "mujoco.friction_softening=0.5")
    assert "--sensor sampled" in err()
    with pytest.raises(SpecError, match="mujoco.tip_radius"):
        plant_of("panda-sphere", "mujoco.tip_radius=0.5")


# --- closed loop ----------------------------------------------------------------------------------

STIFF = ["mujoco.stiffness=1e8", "mujoco.timestep=2.5e-5"]
# The plant comparisons run the paper's law: composite force learning feeds the measured force
# back into the estimates, and would turn the plants' small force differences into motion.
PAPER = ['controller.adaptation="gradient"', "gains.gamma_f=0.0"]


def panda(*sets):
    return spec.load("panda-plane").with_overrides([*PAPER, *sets])


@pytest.fixture(scope="module")
def reference_run():
    return simulate.run(panda(), sensor="sampled", duration=1.0, progress=False,
                        diagnostics=False)


def gap(res, ref_res) -> tuple[float, float]:
    """(max |q - q_ref| (rad), RMS of f - f_ref (N)) over the run."""
    return (float(np.max(np.abs(res.q - ref_res.q))),
            float(np.sqrt(np.mean((res.f - ref_res.f) ** 2))))


def test_stiff_frictionless_contact_agrees_with_reference_plant(reference_run):
    """1 s of panda-plane, Python NE controller (the paper's law), sampled at 1 kHz. Measured
    (MuJoCo 3.17):
    K = 1e8 N/m, h = 25 us: 1.5e-5 rad, 0.05 N; K = 1e6 N/m, h = 100 us: 4.2e-4 rad, 0.38 N.
    What is left at 1e8 is MuJoCo's first-order Euler step (halves with h) against RK4."""
    stiff = simulate.run(panda(*STIFF), sensor="sampled", duration=1.0, progress=False,
                         diagnostics=False, plant="mujoco")
    soft = simulate.run(panda(), sensor="sampled", duration=1.0, progress=False,
                        diagnostics=False, plant="mujoco")
    assert not stiff.summary["diverged"] and stiff.summary["contact_kept"]
    dq_stiff, df_stiff = gap(stiff, reference_run)
    dq_soft, df_soft = gap(soft, reference_run)
    assert dq_stiff < 1e-4 and df_stiff < 0.2, (dq_stiff, df_stiff)
    assert dq_stiff < dq_soft / 5 and df_stiff < df_soft / 3, (dq_soft, df_soft)


def test_compiled_controller_on_mujoco_through_the_cli(tmp_path, capsys):
    """`ahc simulate --plant mujoco --controller c` for 1 s: exit 0, contact kept, every series
    in the JSON (contact state, tangential force, penetration included), both PNG pages; and
    the compiled controller tracks like the Python reference on the same MuJoCo plant. Not to
    round-off as on the reference plant (1e-15 there): the two implementations differ off the
    constraint (q pressed in by f/K, a normal velocity), 1e-5 N m at 48 um in and 0.1 N m
    for a normal joint velocity of 0.01 (measured), and the loop grows that to 4e-4 rad in 1 s
    (measured); the bound is 5x that."""
    out = tmp_path / "run"
    code = cli(["simulate", "panda-plane", "--plant", "mujoco", "--controller", "c",
                "--sensor", "sampled", "--duration", "1", "--json", f"{out}.json",
                "--plot", f"{out}.png", "--quiet"])
    assert code == 0, capsys.readouterr().err
    doc = json.loads(out.with_suffix(".json").read_text())
    sm, series = doc["summary"], doc["series"]
    assert sm["contact_kept"] and not sm["diverged"] and sm["samples"] == 1001
    for key in ("t", "q", "f", "f_d", "theta", "phi", "in_contact", "f_tangential",
                "penetration"):
        assert len(series[key]) == 1001, key
    assert doc["meta"]["plant"] == "mujoco" and doc["meta"]["mujoco"]["stiffness"] == 1e6
    assert out.with_suffix(".png").stat().st_size > 0
    assert out.with_suffix(".contact.png").stat().st_size > 0
    py = simulate.run(spec.load("panda-plane"), sensor="sampled", duration=1.0,
                      progress=False, diagnostics=False, plant="mujoco")
    assert np.max(np.abs(py.q - np.array(series["q"]))) < 2e-3
    assert abs(py.summary["force_error_rms"] - sm["force_error_rms"]) < 0.1


def contact_slip(s, res) -> np.ndarray:
    """(N,) the contact point's slip speed at each sample of a MuJoCo run (the state and the
    held torque replayed through a fresh plant calibrated where the run's was)."""
    pl = MujocoPlant(s, Reference.from_spec(s), f_preload=res.f[0])
    pl._calibrate(res.q[0])
    out = np.zeros(len(res.t))
    for k in range(len(res.t)):
        pl.accel_and_force(res.q[k], res.dq[k], res.tau[k])
        out[k] = pl.last_contact.slip[0]
    return out


def test_friction_is_coulomb_while_sliding():
    """friction 0.5, the default friction_softening, 0.3 s from rest: the tangential force
    never exceeds mu f, and is mu f (to 1 %) whenever the contact point slides faster than
    20 mm/s. (Below the cone the friction rows are f_T = B v_t + X m_a a_t, a stick nearly rigid
    with a virtual mass X m_a = 66 kg, so a tip decelerating onto the surface is held below mu f
    at a few mm/s: measured 11 % off at 5 mm/s, 2.6 % at 10 mm/s, 2e-16 above 20 mm/s.)"""
    s = panda("mujoco.friction=0.5")
    res = simulate.run(s, sensor="sampled", duration=0.3, progress=False, diagnostics=False,
                       plant="mujoco")
    f, ft = res.f[:, 0], res.extra["f_tangential"][:, 0]
    assert res.summary["contact_kept"]
    assert np.all(ft <= 0.5 * f * (1 + 1e-6) + 1e-9)
    sliding = contact_slip(s, res) > 0.02
    assert sliding.sum() > 50                  # 100 measured
    assert np.allclose(ft[sliding], 0.5 * f[sliding], rtol=1e-2)


def test_friction_softening_keeps_a_sliding_tip_on_the_surface():
    """The mechanism of docs/mujoco.md, "Friction". panda-plane, friction 0.5, 0.3 s, the
    spec's controller. With MuJoCo's default friction rows (friction_softening = 1: damped like
    the normal row, impratio 1) the tip starts sliding and the elliptic cone's projection adds
    a normal force mu f_T* / (1 + mu^2) to the spring-damper law f_N* (the frictionless contact
    at the same state and torque): measured at 0.080 s, f = 8.46 N where the law gives -3.56 N
    (the tip moving out), cone formula 8.51 N; largest excess 14.5 N, the formula to 0.054 N;
    contact lost at 0.082 s. With the default (1000) at the same states the normal force is the
    law's (0.078 N at most), and the run keeps contact (min f 5.49 N). Asserted: lost before
    0.15 s, excess > 5 N, the formula to 0.2 N, the default's excess < 0.3 N and its run's
    min f > 2 N."""
    mu = 0.5
    base = spec.load("panda-plane")
    faithful = base.with_overrides([f"mujoco.friction={mu}", "mujoco.friction_softening=1"])
    run = simulate.run(faithful, sensor="sampled", duration=0.3, progress=False,
                       diagnostics=False, plant="mujoco")
    first = run.summary["contact_lost_first_at_s"]
    assert not run.summary["contact_kept"] and first < 0.15, first
    ref = Reference.from_spec(base)

    def plant(*sets):
        pl = MujocoPlant(base.with_overrides(list(sets)), ref, f_preload=run.f[0])
        pl._calibrate(run.q[0])
        return pl
    cone1 = plant(f"mujoco.friction={mu}", "mujoco.friction_softening=1")
    cone = plant(f"mujoco.friction={mu}")
    law = plant("mujoco.friction=0.0")
    excess1, excess, formula = [], [], []
    rt = law.ref_true
    for k in np.flatnonzero(run.t < first):
        q, dq, tau = run.q[k], run.dq[k], run.tau[k]
        ddq0, _ = law.accel_and_force(q, dq, tau)
        Phi = rt.Phi(q)[0]
        f_law = -law.K * rt.phi(q)[0] - law.B[0] * (Phi @ dq) - law.m_virtual * (Phi @ ddq0)
        _, f1 = cone1.accel_and_force(q, dq, tau)
        f_t, on_cone = cone1.friction_rows()
        if on_cone[0]:
            excess1.append(f1[0] - f_law)
            formula.append(abs(f1[0] - (f_law + mu * f_t[0]) / (1 + mu ** 2)))
        _, f = cone.accel_and_force(q, dq, tau)
        excess.append(f[0] - max(f_law, 0.0))
    assert max(excess1) > 5.0, max(excess1)
    assert max(formula) < 0.2, max(formula)
    assert max(np.abs(excess)) < 0.3, max(np.abs(excess))
    kept = simulate.run(base.with_overrides([f"mujoco.friction={mu}"]), sensor="sampled",
                        duration=0.3, progress=False, diagnostics=False, plant="mujoco")
    assert kept.summary["contact_kept"] and kept.summary["normal_force_min_N"] > 2.0


def test_contact_is_one_sided(monkeypatch):
    """Asked to pull (force.desired = -5 N) the reference plant's bilateral constraint pulls;
    MuJoCo's contact lets go: the force never goes negative and the summary says when contact
    was lost. A spec may not ask that (force.desired must not be negative): the test lets a
    constant -5 N past the spec's check, for the plant's sake."""
    from codegen import spec as spec_module
    checked = spec_module._check_force
    monkeypatch.setattr(spec_module, "_check_force", lambda where, v: (
        {"kind": "constant", "value": float(v)} if isinstance(v, float) else checked(where, v)))
    res = simulate.run(spec.load("panda-plane").with_overrides(["force.desired=-5.0"]),
                       sensor="sampled", duration=0.2, progress=False, diagnostics=False,
                       plant="mujoco")
    assert np.min(res.f) >= 0.0
    assert not res.summary["contact_kept"] and res.summary["contact_lost_first_at_s"] < 0.1
    assert np.max(res.phi) > 0          # the tip has left the surface
