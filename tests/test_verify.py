"""`ahc verify` on every committed example: the compiled C against the Python reference
(Pinocchio/numpy): exported functions on random inputs (1e-9), NAME_step on random states (1e-9
relative), a short sampled closed loop (1e-6). Plus the loader's checks and the CLI exit code."""
from __future__ import annotations

import ctypes
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import status_codes

from codegen.emit import EXAMPLES
from harness.compiled import verify
from harness.compiled.build import cached_build
from harness.compiled.cload import API, CLibrary, ControllerError
from harness.compiled.generate import example_dir

# (function samples, step samples, closed-loop seconds): the panda runs are slower in Python.
BUDGET = {"planar3": (1000, 200, 0.2), "panda": (300, 60, 0.1)}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("gen")
    cache = tmp_path_factory.getbasetemp().parent / "ahc-builds"
    return {d: cached_build(example_dir(d, root), cache) for d in EXAMPLES}


@pytest.mark.parametrize("dirname", list(EXAMPLES))
def test_verify_example(built, dirname, capsys):
    b = built[dirname]
    n_fun, n_step, loop = BUDGET[dirname.split("_")[0]]
    checks = verify.verify(b.directory, n_fun, n_step, loop, seed=1, build_dir=b.shared.parent)
    for c in checks:
        print(c.line())
    names = {c.name for c in checks}
    assert {"function regressor", "function ne_torque", "step tau", "step theta_next",
            "closed loop q", "closed loop theta"} <= names
    assert all(c.ok for c in checks), "\n".join(c.line() for c in checks if not c.ok)
    assert next(c for c in checks if c.name == "closed loop q").samples >= 20


def test_verify_detects_a_wrong_controller(built):
    """The oracle is independent: the C of one spec fails against a changed gain."""
    b = built["planar3_line_ne"]
    s = verify.Setup(b.directory, b.shared.parent)
    s.spec = s.spec.with_overrides(["gains.mu=11.0"])
    rng = np.random.default_rng(0)
    funcs = {c.name: c for c in verify.check_functions(s, rng, 20)}
    assert not funcs["function ne_torque"].ok and funcs["function regressor"].ok
    assert not all(c.ok for c in verify.check_step(s, rng, 5))


def test_loader_checks_and_status_codes(built):
    b = built["planar3_line_le_desired"]
    lib = CLibrary(b.directory, b.shared)
    code = status_codes(lib.manifest)
    assert set(API) <= {k for k in lib.api}
    assert lib.status_str(code["ERR_CONSTRAINT"]).startswith("|phi(q)|")
    assert lib.status_str(99) == "unknown status"
    c = lib.controller()
    theta0 = c.theta.copy()
    st, tau = c.step_raw(np.array([0.5, -1.0, -0.6]) + 0.1, np.zeros(3), [10.0])
    assert st == code["ERR_CONSTRAINT"] and np.all(tau == 0)                   # off the surface
    assert np.array_equal(c.theta, theta0)
    assert c.seek(10**9) == code["ERR_END_OF_TABLE"]
    with pytest.raises(ControllerError):
        c.init(np.full(lib.np, np.nan))
    assert c.seek(0) == code["ERR_NOT_INIT"]         # a failed init leaves it uninitialised
    c.init()
    steps = lib.manifest["table"]["steps"]
    assert c.seek(steps - 1) == code["OK"]
    q = np.array(lib.manifest["spec"]["robot"]["nominal_q"])
    st1, _ = c.step_raw(q, np.zeros(3), [10.0])
    st2, tau = c.step_raw(q, np.zeros(3), [10.0])
    assert st2 == code["ERR_END_OF_TABLE"] and np.all(tau == 0)   # past the end of the table
    bad = dict(lib.manifest, casadi_version="0.0.0")
    lib.manifest = bad
    with pytest.raises(RuntimeError, match="CasADi"):
        lib._check()
    assert ctypes.sizeof(ctypes.c_int) == lib.api["casadi_int_size"]()


def test_cli_exit_code(built, capsys):
    import argparse
    p = argparse.ArgumentParser()
    verify.add_arguments(p)
    b = built["planar3_line_ne"]
    args = p.parse_args([str(b.directory), "--samples", "20", "--steps", "5",
                         "--duration", "0.02", "--build-dir", str(b.shared.parent)])
    assert verify.command(args) == 0
    assert "all checks passed" in capsys.readouterr().out


def test_verify_decimated_table(tmp_path):
    """table.decimation = 4: the reference controller interpolates the stored samples as the C
    step does, so verify holds to the same tolerances."""
    from codegen import spec as specmod
    from codegen.emit import generate_c
    from codegen.model import build as build_model
    from harness.compiled.build import build
    from harness.compiled.generate import sample_desired
    sp = specmod.load("planar3-line").with_overrides(
        ['controller.scheme="le-desired"', "table.decimation=4", "trajectory.duration=0.3",
         'name="planar3_dec4"'])
    model = build_model(sp)
    directory = generate_c(model, tmp_path / sp.name, sample_desired(model))
    b = build(directory)
    checks = verify.verify(b.directory, 50, 40, 0.2, seed=2, build_dir=b.shared.parent)
    assert all(c.ok for c in checks), "\n".join(c.line() for c in checks if not c.ok)


def test_closed_loop_rel_is_relative_to_the_signals_size():
    """A loop that starts at rest: the first samples of dq are 1e-17 .. 1e-6 rad/s, so the
    step's rounding (a float32 table: 1e-9 rad/s) read as 1e-3 against each sample itself, above
    the float tolerance (z1, le-desired, float32 table: 2.5e-3). Against LOOP_FLOOR x the run's
    largest |dq| it is 2e-6; an error in a sample of that size still reads as itself."""
    run = np.array([[1e-17, 0.0], [1e-9, 1e-9], [1e-6, 0.0], [0.1, 0.3], [0.5, -0.2]])
    floor = verify._loop_floor(run)
    assert floor == pytest.approx(verify.LOOP_FLOOR * np.linalg.norm(run[4]))
    off = np.array([1e-9, 0.0])
    assert verify.rel(run[2] + off, run[2]) == pytest.approx(1e-3)
    assert verify.rel(run[2] + off, run[2], floor) < 3e-6
    assert verify.rel(run[3] * 1.01, run[3], floor) == pytest.approx(0.01)
    assert verify._loop_floor(np.zeros((3, 2))) == 1e-6


XARM7_PLANE = """
name = "xarm7_plane"
[robot]
urdf = "{urdf}"
frame = "link_eef"
offset = [0.0, 0.0, 0.05]
nominal_q = [-0.436, -0.805, -0.34, 0.852, -0.264, 1.612, 0.906]
[constraint]
type = "plane"
point = [0.1391, -0.22271, 0.45382]
normal = [0.0, 0.0, 1.0]
"""


def test_verify_xarm7_whose_placements_are_not_axis_aligned(tmp_path):
    """xarm7.urdf places its joints at rpy 1.5708, not pi/2: each torque enters the next
    joint's through a cosine of -3.7e-6, the torque stage reads a torque back from its result,
    and the scheduler once moved that read before the store (the step used the previous call's
    torque: step tau 2e-8, closed-loop dq 1e-4). Found on no built-in example."""
    from codegen import spec as specmod
    from codegen.emit import generate_c
    from codegen.model import build as build_model
    from codegen.robot import models_dir
    from harness.compiled.build import build
    from harness.compiled.generate import sample_desired
    path = tmp_path / "xarm7.toml"
    path.write_text(XARM7_PLANE.format(
        urdf=models_dir() / "xarm_description" / "urdf" / "xarm7.urdf"))
    model = build_model(specmod.load(str(path)).with_overrides(["trajectory.duration=0.3"]))
    directory = generate_c(model, tmp_path / "xarm7_plane", sample_desired(model))
    b = build(directory)
    checks = verify.verify(b.directory, 50, 40, 0.1, seed=1, build_dir=b.shared.parent)
    assert all(c.ok for c in checks), "\n".join(c.line() for c in checks if not c.ok)


SO100_CYLINDER = """
name = "so100_cyl"
[robot]
urdf = "{urdf}"
locked_joints = {{ gripper = 0.0 }}
frame = "gripper"
nominal_q = [0.0, 1.5, -1.5, 0.5, 0.0]
[constraint]
type = "cylinder"
point = [0.0, -0.3395, 0.2257]
axis = [1.0, 0.0, 0.0]
radius = 0.1
"""


def test_verify_draws_states_where_the_surface_is_in_reach(tmp_path):
    """so100 on a cylinder at the edge of its workspace: q2 perturbed by 0.05 rad about nominal_q
    often has no q1 on the surface (verify stopped at the first such draw with 'Omega(q2) did
    not converge', on a spec generate-c accepts); on_surface draws again, closer, and every
    state it returns is on the constraint."""
    from codegen.errors import SpecError
    from codegen.robot import models_dir
    from codegen.spec import load
    from harness.oracle.reference import Reference
    path = tmp_path / "so100.toml"
    path.write_text(SO100_CYLINDER.format(
        urdf=models_dir() / "so_arm_description" / "urdf" / "so100.urdf"))
    sp = load(str(path))
    ref = Reference.from_spec(sp)
    ind, dep = ref.ind, ref.dep
    q2c, guess = np.asarray(sp["robot.nominal_q"])[ind], np.asarray(sp["robot.nominal_q"])[dep]
    rng = np.random.default_rng(0)
    unreachable = 0
    for _ in range(200):
        try:
            ref.omega(q2c + 0.05 * rng.standard_normal(q2c.size), guess)
        except SpecError:
            unreachable += 1
    assert unreachable >= 3, unreachable    # verify's 1000 draws of the omega check met some

    misses = []

    def counted(q2, q1_guess):       # ref.omega, with its failures counted
        try:
            return ref.omega(q2, q1_guess)
        except SpecError:
            misses.append(q2)
            raise
    s = SimpleNamespace(ref=SimpleNamespace(omega=counted))    # on_surface reads s.ref only
    for _ in range(200):
        q2, q1 = verify.on_surface(s, rng, q2c, guess)
        assert np.max(np.abs(ref.phi(ref.join(q1, q2)))) <= 1e-10
    assert misses, "no draw needed a second one: the retry went untested"

    def no_root(q2, q1_guess):
        raise SpecError("constraint: no root")
    with pytest.raises(SpecError, match="no root"):    # not even at the centre: the error
        verify.on_surface(SimpleNamespace(ref=SimpleNamespace(omega=no_root)), rng, q2c, guess)


@pytest.mark.parametrize("real, off, counted, ok", [
    ("double", 0, 5022, True), ("double", 1, 5022, False),
    ("float", 1, 5022, True), ("float", 5, 5022, True), ("float", 6, 5022, False),
    ("float", 1, 0, True), ("float", 2, 0, False),
])
def test_a_float_builds_counters_may_miss_a_rounding_decision(monkeypatch, real, off, counted,
                                                              ok):
    """so101's float controller, 5 s: one certificate refusal of 5022 differed from the
    reference and verify failed a valid build. A float build's counters may differ by
    DIAG_FLOAT (1e-3) of the counted events, at least 1; a double build's by none."""
    py = {"steps": 100, "refused": counted, "saturated": 0}
    c = dict(py, refused=counted + off)
    runs = iter([{"q": [], "dq": [], "tau": [], "theta": [], "diag": d, "stopped": None}
                 for d in (py, c)])
    monkeypatch.setattr(verify, "closed_loop", lambda s, ctrl, steps: next(runs))
    monkeypatch.setattr(verify, "make_controller", lambda *a: None)
    s = SimpleNamespace(spec={"build.real": real, "controller.scheme": "ne",
                              "table.storage": "dense"},
                        dt=1e-3, steps=0, ref=None, traj=None,
                        lib=SimpleNamespace(controller=lambda **k: None))
    diag = next(c for c in verify.check_closed_loop(s, 0.1) if c.name == "closed loop diagnostics")
    assert diag.ok == ok, diag.line()
