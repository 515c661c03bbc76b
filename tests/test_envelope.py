"""The runtime envelope of the generated step and of the reference controller (issue 9): the
same semantics in C and Python, status codes from codegen.status.

- torque saturation at limits.effort: counted, not an error;
- plausibility: a sample with an implausible velocity, q jump or force is rejected with
  nothing changed (estimates, force integral, trajectory clock);
- a glitch sample leaves the next normal step within 1 % of the run without it;
- a frozen sensor gives ERR_STALE_SENSOR, a lost contact the warning CONTACT_LOST;
- the C refuses to compile under -ffast-math.
"""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from codegen import spec as specmod
from codegen.emit import generate_c
from codegen.model import build as build_model
from codegen.status import STATUS
from harness.compiled.build import CFLAGS, build
from harness.compiled.cload import CLibrary, ControllerError
from harness.compiled.generate import sample_desired
from harness.oracle.controllers import ControllerFault, make_controller
from harness.oracle.reference import Reference
from harness.oracle.trajectory import Trajectory
from harness.sim import simulate

CODE = {macro: code for code, (macro, _) in STATUS.items()}


def spec(*sets):
    return specmod.load("planar3-line").with_overrides(["trajectory.duration=1.0", *sets])


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    """planar3-line ne (the built-in: physical adaptation, composite), compiled, with a low
    effort limit on joint 1 so that saturation happens in a short run."""
    sp = spec("limits.effort=[8.0, 200.0, 200.0]", 'name="env"')
    mdl = build_model(sp)
    d = generate_c(mdl, tmp_path_factory.mktemp("env") / "env", sample_desired(mdl))
    return sp, CLibrary(d, build(d).shared)


@pytest.fixture(scope="module")
def record(lib):
    """(t, q, dq, f) measurements of a 0.4 s sampled run of the reference controller."""
    sp, _ = lib
    res = simulate.run(sp, sensor="sampled", duration=0.4, progress=False, diagnostics=False)
    return res.t, res.q, res.dq, res.f


def pair(lib):
    sp, clib = lib
    ref = Reference.from_spec(sp)
    traj = Trajectory(sp, ref)
    return make_controller(sp, ref, traj), clib.controller(ref=ref, traj=traj)


def replay(ctrl, record, upto: int):
    t, q, dq, f = record
    for k in range(upto):
        ctrl.step(t[k], q[k], dq[k], f[k])


def test_saturation_is_counted_not_an_error(lib, record):
    py, c = pair(lib)
    t, q, dq, f = record
    for k in range(len(t)):
        tp, tc = py.step(t[k], q[k], dq[k], f[k]), c.step(t[k], q[k], dq[k], f[k])
        assert abs(tp[0]) <= 8.0 + 1e-12 and abs(tc[0]) <= 8.0 + 1e-12
        np.testing.assert_allclose(tc, tp, rtol=1e-9, atol=1e-9)
    assert py.diag["saturated"] > 10 and py.diag == c.diag
    assert py.diag["steps"] == len(t) and py.last_status == c.last_status == 0


def test_the_integral_clamp_is_counted_and_the_same(tmp_path, record):
    """K_fi z bounded at limits.integral_max (anti-windup, in the C wrapper after its finite
    check): the integral is clamped on the replayed run, in C as in the reference, with the same
    torques and counts."""
    sp = spec("gains.K_fi=50.0", "limits.integral_max=0.5", 'name="win"')
    d = generate_c(build_model(sp), tmp_path / "win", sample_desired(build_model(sp)))
    ref = Reference.from_spec(sp)
    traj = Trajectory(sp, ref)
    py = make_controller(sp, ref, traj)
    c = CLibrary(d, build(d).shared).controller(ref=ref, traj=traj)
    t, q, dq, f = record
    for k in range(len(t)):
        np.testing.assert_allclose(c.step(t[k], q[k], dq[k], f[k]), py.step(t[k], q[k], dq[k], f[k]),
                                   rtol=1e-9, atol=1e-9)
    assert py.diag["z_clamped"] > 10 and py.diag == c.diag
    assert np.all(np.abs(py.z) <= 0.5 / 50.0 + 1e-15)


def test_the_step_bound_is_counted_and_the_same(tmp_path, record):
    """The gradient update's step bound (limits.theta_step) at 0.2: on the replayed run each of
    the C's three paths is taken by some steps (every link's y_i within its cap, bound /
    sqrt(10): the first pass alone; some y_i above its cap but no link beyond its bound; some
    link shortened); C and reference give the same torques and the same count."""
    sp = spec('controller.adaptation="gradient"', "gains.gamma_f=0.0", "limits.theta_step=0.2",
              'name="stb"')
    d = generate_c(build_model(sp), tmp_path / "stb", sample_desired(build_model(sp)))
    ref = Reference.from_spec(sp)
    traj = Trajectory(sp, ref)
    py = make_controller(sp, ref, traj)
    c = CLibrary(d, build(d).shared).controller(ref=ref, traj=traj)
    upd, paths, shortened = py.update, np.zeros(3, int), 0
    step = upd.step

    def recorded(theta, g, dt):
        nonlocal shortened
        y = (dt * upd.rate_of(theta, g)).reshape(-1, 10)
        over = np.abs(y).max(axis=1) > upd.step_bound / np.sqrt(10)
        short = np.linalg.norm(y, axis=1) > upd.step_bound
        paths[2 if short.any() else int(over.any())] += 1
        shortened += int(short.sum())
        return step(theta, g, dt)

    upd.step = recorded
    t, q, dq, f = record
    for k in range(len(t)):
        np.testing.assert_allclose(c.step(t[k], q[k], dq[k], f[k]), py.step(t[k], q[k], dq[k], f[k]),
                                   rtol=1e-9, atol=1e-9)
    assert np.all(paths >= 10), paths                 # 16, 14 and 371 of the 401 steps
    assert shortened == py.diag["theta_clamped"] and py.diag == c.diag


def test_an_overflowing_torque_is_an_error_not_a_saturation(tmp_path, record):
    """Estimates near the largest double (the paper's law: set_theta checks finiteness only)
    make the torque overflow. The C step returns ERR_NONFINITE_OUTPUT with tau zeroed, and the
    reference controller raises it; saturating first (fmin/fmax) turned the overflow into a
    finite torque at limits.effort and reported success."""
    sp = spec('controller.adaptation="gradient"', "gains.gamma_f=0.0", 'name="ovf"')
    d = generate_c(build_model(sp), tmp_path / "ovf", sample_desired(build_model(sp)))
    ref = Reference.from_spec(sp)
    traj = Trajectory(sp, ref)
    c = CLibrary(d, build(d).shared).controller(ref=ref, traj=traj)
    py = make_controller(sp, ref, traj)
    t, q, dq, f = record
    c.theta = py.theta = c.theta * (1e308 / np.abs(c.theta).max())
    st, tau = c.step_raw(q[0], dq[0], f[0], c.reference(t[0]))
    assert st == CODE["ERR_NONFINITE_OUTPUT"]
    np.testing.assert_array_equal(tau, 0.0)
    with pytest.raises(ControllerFault) as err, np.errstate(invalid="ignore", over="ignore"):
        py.step(t[0], q[0], dq[0], f[0])
    assert err.value.status == CODE["ERR_NONFINITE_OUTPUT"]


@pytest.mark.parametrize("glitch, code", [
    ({"dq": 10.0}, "ERR_IMPLAUSIBLE_VELOCITY"),
    ({"dq": 1e3}, "ERR_IMPLAUSIBLE_VELOCITY"),
    ({"q": 0.5}, "ERR_IMPLAUSIBLE_JUMP"),
    ({"f": 1e4}, "ERR_IMPLAUSIBLE_FORCE"),
])
def test_a_glitch_is_rejected_and_forgotten(lib, record, glitch, code):
    """At tick K a sample with dq[0] + 10 rad/s (or 1e3), q[0] + 0.5 rad or a force of 1e4 N
    instead of the true one: the step returns the status, tau = 0, nothing changes (theta, z;
    with the embedded reference the clock too: the next step takes the sample the glitch
    would have); the next true sample's torque is within 1 % of the run without the glitch."""
    t, q, dq, f = record
    K = 200
    for which in ("python", "c"):
        hit = pair(lib)[0 if which == "python" else 1]
        replay(hit, record, K)
        th = hit.theta.copy()
        z = hit.z.copy() if which == "python" else None
        bad_q, bad_dq, bad_f = q[K].copy(), dq[K].copy(), f[K].copy()
        bad_q[0] += glitch.get("q", 0.0)
        bad_dq[0] += glitch.get("dq", 0.0)
        if "f" in glitch:
            bad_f[:] = glitch["f"]
        with pytest.raises(ControllerFault) as err:
            hit.step(t[K], bad_q, bad_dq, bad_f)
        assert err.value.status == CODE[code]
        # the message names the joint (or the force) and the numbers, in C as in Python
        words = {"dq": f"joint joint1 at {abs(bad_dq[0]):.3g} rad/s, above its",
                 "f": f"a force of {abs(bad_f).max():.3g} N, above limits.force_max"}
        for key, text in words.items():
            assert (text in str(err.value)) == (key in glitch), (str(err.value), which)
        np.testing.assert_array_equal(hit.theta, th)
        if which == "python":
            np.testing.assert_array_equal(hit.z, z)
        assert hit.diag["rejected"] == 1
        tau_hit = hit.step(t[K + 1], q[K + 1], dq[K + 1], f[K + 1])   # the next true sample
        tau_clean = clean_tau(lib, record, K + 1, which)
        assert np.linalg.norm(tau_hit - tau_clean) <= 0.01 * np.linalg.norm(tau_clean), which


def clean_tau(lib, record, k, which):
    ctrl = pair(lib)[0 if which == "python" else 1]
    t, q, dq, f = record
    replay(ctrl, record, k)
    return ctrl.step(t[k], q[k], dq[k], f[k])


def test_rejection_keeps_the_clock(lib, record):
    """C, embedded reference (ref = NULL): after a rejected sample the next step uses the
    sample the rejected one would have, so it equals the clean run's step at that sample."""
    _, clib = lib
    t, q, dq, f = record
    a, b = clib.controller(), clib.controller()
    for k in range(50):
        a.step_raw(q[k], dq[k], f[k])
        b.step_raw(q[k], dq[k], f[k])
    st, tau = a.step_raw(q[50], dq[50] + 100.0, f[50])
    assert st == CODE["ERR_IMPLAUSIBLE_VELOCITY"] and not tau.any()
    np.testing.assert_array_equal(a.step_raw(q[50], dq[50], f[50])[1],
                                  b.step_raw(q[50], dq[50], f[50])[1])


def test_frozen_sensor_and_lost_contact(lib, record):
    """q bit-identical for limits.stale_samples (50) samples while the reference moves:
    ERR_STALE_SENSOR (C and Python, at the same sample); a force below limits.contact_min for
    limits.contact_samples (20) samples: CONTACT_LOST, a warning with the torque computed."""
    t, q, dq, f = record
    py, c = pair(lib)
    replay(py, record, 150)
    replay(c, record, 150)
    codes = {}
    for name, ctrl in (("python", py), ("c", c)):
        for k in range(150, 260):
            try:
                ctrl.step(t[k], q[149], dq[k], f[k])      # the joint sensors froze at 149
            except ControllerFault as e:
                codes[name] = (k, e.status)
                break
    assert codes["python"] == codes["c"] == (149 + 50, CODE["ERR_STALE_SENSOR"])
    py, c = pair(lib)
    for ctrl in (py, c):
        replay(ctrl, record, 100)
        for k in range(100, 130):
            tau = ctrl.step(t[k], q[k], dq[k], np.zeros_like(f[k]))     # lifted off
            assert (ctrl.last_status == CODE["CONTACT_LOST"]) == (k >= 100 + 19)
        assert np.abs(tau).max() > 0.1
    assert py.diag == c.diag and py.diag["contact_lost"] == 11


def test_fast_math_is_refused(lib, tmp_path):
    _, clib = lib
    src = clib.directory / f"{clib.name}.c"
    res = subprocess.run(["gcc", *CFLAGS, "-ffast-math", "-I", str(clib.directory), "-c",
                          str(src), "-o", str(tmp_path / "x.o")], capture_output=True, text=True)
    assert res.returncode != 0 and "fast-math" in res.stderr


def test_c_error_type_is_the_fault_type():
    assert issubclass(ControllerError, ControllerFault)


def test_simulate_reports_the_steps_own_account():
    """A sampled run's summary carries the step's counters and its first CONTACT_LOST: with
    limits.contact_min above every force the warning fires at the contact_samples-th tick."""
    sp = spec("limits.contact_min=400.0", "limits.contact_samples=5")
    res = simulate.run(sp, sensor="sampled", duration=0.05, progress=False, diagnostics=False)
    s, dt = res.summary, 1.0 / float(sp["controller.rate"])
    assert not s["diverged"] and s["controller_diagnostics"]["steps"] == s["samples"]
    assert s["contact_lost_status_first_at_s"] == pytest.approx(4 * dt)
    assert s["controller_diagnostics"]["contact_lost"] == s["samples"] - 4
