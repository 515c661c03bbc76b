"""Issue 12, generator and CLI hardening: names, ranges and budgets, URDF checks, output paths,
generated directories as simulate input. Bad input is one line naming what is wrong, exit 2."""
from __future__ import annotations

import random
import re
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from codegen import spec
from codegen.emit import render_files
from codegen.emit.generate import renamed
from codegen.errors import SpecError
from codegen.model import build
from codegen.robot import _frame_id, load_robot, resolve_urdf
from harness.cli import main

PLANAR3_URDF = resolve_urdf("planar3").read_text()


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(code, err, *words):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ahc "), err
    for w in words:
        assert w in lines[0], (w, lines[0])


def planar3(*sets) -> spec.Spec:
    return spec.load("planar3-line").with_overrides(list(sets))


# --- 4. controller names ---------------------------------------------------------------------

@pytest.mark.parametrize("bad", ["_z1", "z1_", "a__b", "_Bool", "abc\n", "9lives", "static",
                                 "null", "a" * 41, "pa_traj", "pa_hal", "pa_set", "", "a-b"])
def test_unusable_names_are_refused(bad):
    with pytest.raises(SpecError, match="name"):
        renamed(planar3(), bad)


def test_name_rule_is_casadis_function_name_rule():
    """Every name we accept passes CasADi's Function::check_name, also as NAME_law; every name
    CasADi accepts so is ours unless a keyword or a reserved last word (seeded random names)."""
    rng = random.Random(0)
    alphabet = "aZ0_"
    names = {"".join(rng.choice(alphabet) for _ in range(rng.randint(1, 6))) for _ in range(3000)}
    names |= {"pa", "pa_casadi", "x1_y2", "A", "jac", "hess", "null"}
    for n in names:
        ours = spec.check_name(n) is None
        theirs = ca.Function.check_name(n) and ca.Function.check_name(n + "_law")
        if ours:
            assert theirs, n
        elif theirs:
            assert n.lower() in spec.C_KEYWORDS or \
                n.rsplit("_", 1)[-1].lower() in spec.RESERVED_LAST_WORDS, n


def test_bad_name_on_the_command_line_is_one_line(capsys, tmp_path):
    for bad in ("z1_", "_Bool", "a__b"):
        code, _, err = run_cli(capsys, "generate-c", "planar3-line", "--name", bad, "-o",
                               tmp_path / "x")
        one_line_error(code, err, "name")
    assert not (tmp_path / "x").exists()


def _declared(files: dict[str, str], name: str) -> set[str]:
    """Identifiers of a controller's namespace in its headers (functions, arrays, types, macros,
    include guards), and its file names."""
    pat = re.compile(rf"\b(?:{name}|{name.upper()})(?:_\w+)?\b")
    out = {f"file:{f}" for f in files if f.startswith(name)}
    for f, text in files.items():
        if f.endswith(".h"):
            code = re.sub(r"^#include .*$", " ", re.sub(r"/\*.*?\*/", " ", text, flags=re.S),
                          flags=re.M)
            out |= set(pat.findall(code))
    return out


def test_prefix_names_share_no_identifier(monkeypatch):
    """A controller named pa_<word> declares nothing that pa declares (headers, guards), except
    the file name pa_casadi.c/.h (separate directories); the reserved last words do clash, which
    is why they are refused."""
    base = build(planar3())
    files = {}

    def files_of(name):
        if name not in files:
            monkeypatch.setattr(spec, "check_name", lambda v: None)    # render refused names too
            sp = renamed(base.spec, name)
            monkeypatch.undo()
            files[name] = render_files(build(sp))
        return files[name]

    pa = _declared(files_of("pa"), "pa")
    for word in ("casadi", "loop", "law", "table", "state"):
        clash = pa & _declared(files_of(f"pa_{word}"), f"pa_{word}")
        allowed = {"file:pa_casadi.c", "file:pa_casadi.h"} if word == "casadi" else \
            {"file:pa_loop.c"} if word == "loop" else set()
        assert clash <= allowed, (word, clash)
    for word in spec.RESERVED_LAST_WORDS:
        clash = {c for c in pa & _declared(files_of(f"pa_{word}"), f"pa_{word}")
                 if not c.startswith("file:")}
        assert clash, word


_BOTH = r"""
#include <stdio.h>
#include "pa.h"
#include "pa_casadi.h"
int main(void)
{
    static pa_state a;
    static pa_casadi_state b;
    if (pa_init(&a, NULL) != pa_OK || pa_casadi_init(&b, NULL) != pa_casadi_OK) return 1;
    printf("%s\n%s\n", pa_version(), pa_casadi_version());
    return 0;
}
"""


def test_pa_and_pa_casadi_link_into_one_program(tmp_path):
    """pa's CasADi file once exported pa_casadi_version, the NAME_version of pa_casadi."""
    from codegen.emit import generate_c
    from harness.compiled.build import CFLAGS
    from harness.compiled.build import build as cbuild
    mdl = build(planar3())
    libs = {}
    for name in ("pa", "pa_casadi"):
        d = generate_c(build(renamed(mdl.spec, name)), tmp_path / name)
        libs[name] = cbuild(d)
    (tmp_path / "both.c").write_text(_BOTH)
    exe = tmp_path / "both"
    # pa_casadi's directory first: "pa_casadi.h" is also pa's CasADi header (README)
    res = subprocess.run(["gcc", *CFLAGS, "-I", str(tmp_path / "pa_casadi"), "-I",
                          str(tmp_path / "pa"), str(tmp_path / "both.c"),
                          str(libs["pa"].static), str(libs["pa_casadi"].static), "-lm",
                          "-o", str(exe)], capture_output=True, text=True)
    assert res.returncode == 0 and not res.stderr, res.stderr
    res = subprocess.run([str(exe)], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.count("ahc ") == 2, res.stdout


# --- 3. a fixed joint named like its link ----------------------------------------------------

def test_frame_named_by_a_link_and_a_fixed_joint(tmp_path):
    urdf = tmp_path / "dup.urdf"
    urdf.write_text(PLANAR3_URDF.replace('<joint name="tip_joint"', '<joint name="tip"'))
    model = pin.buildModelFromUrdf(str(urdf))
    with pytest.raises(ValueError, match="Several frames"):
        model.getFrameId("tip")                  # what the user saw before
    rob = load_robot(str(urdf), {}, "tip", [0.0, 0.0, 0.0])
    ref = load_robot("planar3", {}, "tip", [0.0, 0.0, 0.0])
    assert rob.contact_joint == ref.contact_joint
    assert (rob.contact_p == ref.contact_p).all()


def test_locked_joint_named_like_a_link(tmp_path):
    """so100.urdf's "gripper" is a joint and a link: Pinocchio's lock looked the joint's frame
    up by name and refused it as ambiguous."""
    urdf = tmp_path / "dup.urdf"
    urdf.write_text(PLANAR3_URDF.replace('<joint name="joint3"', '<joint name="link3"'))
    model = pin.buildModelFromUrdf(str(urdf))
    with pytest.raises(ValueError, match="Several frames"):   # what the user saw before
        pin.buildReducedModel(model, [model.getJointId("link3")], pin.neutral(model))
    rob = load_robot(str(urdf), {"link3": 0.3}, "tip", [0.0, 0.0, 0.0])
    ref = load_robot("planar3", {"joint3": 0.3}, "tip", [0.0, 0.0, 0.0])
    assert rob.n == ref.n == 2
    assert np.allclose(rob.contact_p, ref.contact_p, atol=1e-15)


def test_frame_matching_several_non_links_is_one_clear_error():
    model = pin.buildModelFromUrdf(str(resolve_urdf("planar3")))
    for kind in (pin.FrameType.OP_FRAME, pin.FrameType.SENSOR):
        model.addFrame(pin.Frame("probe", 3, 0, pin.SE3.Identity(), kind))
    with pytest.raises(SpecError, match="robot.frame: 'probe' names 2 frames") as e:
        _frame_id(model, "probe", Path("x.urdf"))
    assert "OP_FRAME" in str(e.value) and "\n" not in str(e.value)


# --- 9. URDF inertial values -----------------------------------------------------------------

@pytest.mark.parametrize("old, new, words", [
    ('<mass value="2"/>', '<mass value="nan"/>', ("link1", "not finite")),
    ('<mass value="2"/>', '<mass value="-5"/>', ("link1", "mass -5.0")),
    ('<mass value="1"/>', '<mass value="1e300"/>', ("link3", "not physical")),
    ('ixx="0.002"', 'ixx="1e300"', ("link1", "inertia")),
    ('iyy="0.02"', 'iyy="-0.02"', ("link2", "principal moments")),
    ('iyy="0.02"', 'iyy="0.5"', ("link2", "sum of the other two")),
    ('ixx="0.001"', 'ixx="x"', ("link3", "not a number")),
])
def test_non_physical_inertials_are_refused(tmp_path, capsys, old, new, words):
    urdf = tmp_path / "bad.urdf"
    assert old in PLANAR3_URDF
    urdf.write_text(PLANAR3_URDF.replace(old, new, 1))
    toml = spec.example_text("planar3-line").replace('urdf = "planar3"', 'urdf = "bad.urdf"')
    (tmp_path / "s.toml").write_text(toml)
    code, _, err = run_cli(capsys, "generate-c", tmp_path / "s.toml", "-o", tmp_path / "out")
    one_line_error(code, err, "robot.urdf", *words)
    assert not (tmp_path / "out").exists()


BAD_LINK = ('<link name="antenna"><inertial><mass value="0.01"/><inertia ixx="-1e-7" ixy="0" '
            'ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial></link>'
            '<joint name="antenna_joint" type="{kind}"><parent link="{parent}"/>'
            '<child link="antenna"/><axis xyz="0 0 1"/>'
            '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>')


@pytest.mark.parametrize("parent, kind, locked, refused", [
    ("base", "fixed", {}, False),               # never moves: not in the dynamics
    ("base", "revolute", {"antenna_joint": 0.0}, False),
    ("link2", "fixed", {}, True),               # carried by joint 2
])
def test_inertials_are_checked_where_they_move(tmp_path, parent, kind, locked, refused):
    """A mobile base's antenna with rounding noise (tiago) does not refuse the arm's URDF."""
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(PLANAR3_URDF.replace('<link name="tip"/>', '<link name="tip"/>'
                                         + BAD_LINK.format(parent=parent, kind=kind)))
    if refused:
        with pytest.raises(SpecError, match="link 'antenna'.*principal moments"):
            load_robot(str(urdf), locked, "tip", [0.0, 0.0, 0.0])
    else:
        assert load_robot(str(urdf), locked, "tip", [0.0, 0.0, 0.0]).n == 3


def test_zero_width_limits_read_as_none(tmp_path):
    """double_pendulum.urdf gives lower = upper = 0 (URDF's default): no position limit."""
    urdf = tmp_path / "arm.urdf"
    text = re.sub(r'lower="[^"]*" upper="[^"]*"', 'lower="0" upper="0"', PLANAR3_URDF)
    assert text != PLANAR3_URDF
    urdf.write_text(text)
    rob = load_robot(str(urdf), {}, "tip", [0.0, 0.0, 0.0])
    assert np.all(rob.lower == -np.inf) and np.all(rob.upper == np.inf)


@pytest.mark.parametrize("joint2, words", [
    # position: limited to its nominal -1.0 +- 0.05 rad, amplitude 0.2 rad
    ('<limit lower="-1.05" upper="-0.95" effort="200" velocity="5"/>', "outside its limits"),
    # velocity: 0.05 rad/s (tiago's torso, 0.07 m/s, was asked for 0.39 m/s)
    ('<limit lower="-3.0" upper="3.0" effort="200" velocity="0.05"/>',
     "faster than its URDF velocity limit"),
])
def test_generate_refuses_a_trajectory_outside_the_limits(tmp_path, capsys, joint2, words):
    """As simulate does: a desired motion that leaves joint 2's limits is refused up front."""
    urdf = tmp_path / "arm.urdf"
    limit = '<limit lower="-3.0" upper="3.0" effort="200" velocity="5"/>'
    assert PLANAR3_URDF.count(limit) == 3
    parts = PLANAR3_URDF.split(limit)
    urdf.write_text(parts[0] + limit + parts[1] + joint2 + parts[2] + limit + parts[3])
    toml = spec.example_text("planar3-line").replace('urdf = "planar3"', 'urdf = "arm.urdf"')
    (tmp_path / "s.toml").write_text(toml)
    for cmd in (["generate-c", tmp_path / "s.toml", "-o", tmp_path / "out"],
                ["simulate", tmp_path / "s.toml"]):
        code, _, err = run_cli(capsys, *cmd, "--set", "trajectory.duration=2.0")
        one_line_error(code, err, "trajectory.amplitude", "joint2", words)
    assert not (tmp_path / "out").exists()


def test_massless_link_stays_allowed(tmp_path):
    urdf = tmp_path / "flange.urdf"
    flange = ('<link name="tip"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" '
              'iyy="0" iyz="0" izz="0"/></inertial></link>')
    urdf.write_text(PLANAR3_URDF.replace('<link name="tip"/>', flange))
    assert load_robot(str(urdf), {}, "tip", [0.0, 0.0, 0.0]).n == 3


# --- 5. ranges -------------------------------------------------------------------------------

@pytest.mark.parametrize("pair", ["controller.rate=1e9", "controller.rate=1e-300",
                                  "trajectory.duration=1e6", "trajectory.duration=1e300",
                                  "controller.newton_iterations=1000000",
                                  "trajectory.harmonics=1000000000", "sim.delay=1000000000000",
                                  "trajectory.frequency=[0.3, 1e6]", "sim.substeps=100000"])
def test_fields_that_size_the_work_have_ranges(capsys, pair):
    code, _, err = run_cli(capsys, "model", "planar3-line", "--set", pair)
    one_line_error(code, err, pair.split("=")[0], "out of range")


def test_simulate_duration_out_of_range(capsys):
    code, _, err = run_cli(capsys, "simulate", "planar3-line", "--duration", "1e300", "--quiet")
    one_line_error(code, err, "trajectory.duration", "out of range")


def test_ranges_are_in_the_readme_table():
    assert set(spec.RANGES) <= set(spec.FIELD_BY_KEY)
    table = spec.fields_markdown()
    for key in spec.RANGES:
        row = next(line for line in table.splitlines() if line.startswith(f"| `{key}`"))
        assert spec.range_text(key) in row


# --- 11. table.decimation keeps the end sample -----------------------------------------------

def test_decimated_table_keeps_the_end_sample(tmp_path):
    """decimation 7 over 101 steps (100 = 14 x 7 + 2): every step is covered, the end sample is
    exact, and the C step equals the reference controller (StoredSamples) on the short last
    interval."""
    import numpy as np

    from codegen.emit import generate_c
    from harness.compiled import verify
    from harness.compiled.build import build as cbuild
    from harness.compiled.generate import sample_desired
    from harness.oracle.controllers import make_controller
    sp = planar3('controller.scheme="le-desired"', "table.decimation=7",
                 "trajectory.duration=0.1", 'name="planar3_dec7"')
    mdl = build(sp)
    des = sample_desired(mdl)
    assert len(des) == 101
    b = cbuild(generate_c(mdl, tmp_path / sp.name, des))
    s = verify.Setup(b.directory, b.shared.parent)
    assert s.man["table"] == dict(s.man["table"], samples=16, steps=101)
    ref_all = np.hstack([des.q2d, des.dq2d, des.ddq2d, des.f_d])
    rng = np.random.default_rng(3)
    py = make_controller(s.spec, s.ref, s.traj)
    c = s.lib.controller(ref=s.ref, traj=s.traj)
    for k in (97, 98, 99, 100):                 # the last interval: steps 98 .. 100
        t, q, dq, f = verify.random_state(s, rng, k)
        theta = np.tile(s.random_theta(rng), 2)
        py.theta, c.theta = theta.copy(), theta
        py.seek()                               # unrelated random states: no q history
        tau_py = py.step(t, q, dq, f)
        c.seek(k)
        st, tau_c = c.step_raw(q, dq, f, None)
        assert st == 0
        assert verify.rel(tau_c, tau_py) < 1e-9, k
        assert verify.rel(c.theta, py.theta) < 1e-9, k
    # the end sample itself: the stored reference interpolates to it exactly (to rounding)
    a, e = s.lib.controller(), s.lib.controller()
    a.seek(100)
    e.seek(100)                                  # the same table row, the exact ref given
    q, dq, f = mdl.nominal_q, np.zeros(3), np.array([10.0])
    st_a, tau_a = a.step_raw(q, dq, f, None)
    st_e, tau_e = e.step_raw(q, dq, f, ref_all[100])
    np.testing.assert_allclose(tau_a, tau_e, rtol=1e-12, atol=1e-12)
    assert a.seek(101) == -6                     # past the end: ERR_END_OF_TABLE


# --- 5. the size budget of generate-c --------------------------------------------------------

def test_table_budget_refuses_before_sampling(capsys, tmp_path, monkeypatch):
    import harness.compiled.generate as hgen

    def never(*a, **k):
        raise AssertionError("sampled the trajectory before checking its size")

    monkeypatch.setattr(hgen, "sample_desired", never)
    code, _, err = run_cli(capsys, "generate-c", "panda-plane", "--set",
                           'controller.scheme="le-desired"', "--set", "trajectory.duration=5.0",
                           "-o", tmp_path / "p")
    one_line_error(code, err, "20.6 MB", "budget of 8 MB", "--max-table-mb")
    assert not (tmp_path / "p").exists()
    code, _, err = run_cli(capsys, "generate-c", "panda-plane", "--max-table-mb", "nan", "-o",
                           tmp_path / "p")
    one_line_error(code, err, "--max-table-mb")


def test_table_estimate_matches_what_is_written(capsys, tmp_path):
    import json

    from codegen.emit.generate import estimate_sizes
    from codegen.laws import build_law
    sets = ('--set', 'controller.scheme="le-desired"', "--set", "trajectory.duration=0.5",
            "--set", 'table.storage="sparse"')
    code, _, err = run_cli(capsys, "generate-c", "planar3-line", *sets, "--max-table-mb", "0.01",
                           "-o", tmp_path / "p")
    one_line_error(code, err, "budget of 0.01 MB")
    assert "planar3_line_traj.c up to" in err          # the file's name, not NAME_traj.c
    code, _, err = run_cli(capsys, "generate-c", "planar3-line", *sets, "-o", tmp_path / "p")
    assert code == 0, err
    man = json.loads((tmp_path / "p" / "manifest.json").read_text())
    sp = planar3(*sets[1::2])
    est = estimate_sizes(build_law(build(sp)), sp.steps)
    assert est.samples == man["table"]["samples"] == 501
    assert est.array_bytes == man["bytes"]["trajectory"] + man["bytes"]["table"]
    actual = (tmp_path / "p" / "planar3_line_traj.c").stat().st_size
    assert 0.3 * est.c_bytes_max < actual <= est.c_bytes_max


# --- 6. output paths are checked before the work; OS errors are one line ---------------------

@pytest.fixture
def no_simulation(monkeypatch):
    import harness.sim.simulate as sim

    def never(*a, **k):
        raise AssertionError("simulated before checking the output paths")

    monkeypatch.setattr(sim, "run", never)


def test_simulate_output_paths_checked_first(capsys, tmp_path, no_simulation):
    (tmp_path / "file.txt").write_text("x")
    cases = [
        (("--plot", tmp_path / "x.txt"), ("--plot", "suffix")),
        (("--plot", "/nonexistent/x.png"), ("--plot", "does not exist")),
        (("--json", "/nonexistent/x.json"), ("--json", "does not exist")),
        (("--json", tmp_path / "file.txt" / "x.json"), ("--json", "is not a directory")),
        (("--json", tmp_path / ("a" * 300 + ".json")), ("--json", "longer than")),
        (("--json", tmp_path), ("--json", "is a directory")),
    ]
    for args, words in cases:
        code, out, err = run_cli(capsys, "simulate", "planar3-line", "--quiet", *args)
        one_line_error(code, err, *words)
        assert out == ""


def test_os_errors_are_one_line_in_every_command(capsys, tmp_path):
    (tmp_path / "file.txt").write_text("x")
    for out in (tmp_path / "file.txt" / "sub", tmp_path / ("a" * 300)):
        code, _, err = run_cli(capsys, "generate-c", "planar3-line", "-o", out)
        one_line_error(code, err, "generate-c")
    # an OSError the checks cannot foresee: the central handler
    import harness.cli as cli

    def raise_oserror(args):
        raise OSError(28, "No space left on device", str(tmp_path / "x"))

    code = None
    try:
        cli.LOCAL["examples"], saved = raise_oserror, cli.LOCAL["examples"]
        code, _, err = run_cli(capsys, "examples")
    finally:
        cli.LOCAL["examples"] = saved
    one_line_error(code, err, "No space left on device", str(tmp_path / "x"))
    # a closed stdout: one line, and no second error when Python flushes at exit
    import sys
    p = subprocess.Popen([sys.executable, "-m", "harness.cli", "example", "panda-plane"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    one_line_error(p.wait(timeout=60), err, "Broken pipe")


# --- 7, 8. simulate a generated directory; a relative URDF from any directory ----------------

def test_generated_directory_from_any_cwd(capsys, tmp_path, monkeypatch):
    """A spec with a relative robot.urdf: generate-c from another directory, then verify and
    simulate the generated directory (--controller c: its own build, no regeneration) from a
    third one."""
    import json

    import codegen.emit
    specdir, gen, third = tmp_path / "spec", tmp_path / "gen", tmp_path / "third"
    for d in (specdir, gen, third):
        d.mkdir()
    (specdir / "arm.urdf").write_text(PLANAR3_URDF)
    toml = spec.example_text("planar3-line").replace('urdf = "planar3"', 'urdf = "arm.urdf"')
    (specdir / "arm.toml").write_text(toml)
    monkeypatch.chdir(gen)
    code, _, err = run_cli(capsys, "generate-c", "../spec/arm.toml", "-o", "out", "--set",
                           "trajectory.duration=0.2")
    assert code == 0, err
    out = gen / "out"
    monkeypatch.chdir(third)
    code, printed, err = run_cli(capsys, "verify", out, "--samples", "5", "--steps", "4",
                                 "--duration", "0.02")
    assert code == 0 and "all checks passed" in printed, printed + err

    def never(*a, **k):
        raise AssertionError("regenerated instead of using the directory")

    monkeypatch.setattr(codegen.emit, "generate_c", never)
    code, printed, err = run_cli(capsys, "simulate", out, "--controller", "c", "--sensor",
                                 "sampled", "--duration", "0.05", "--quiet", "--set",
                                 "plant.payload_mass=0.5", "--json", "run.json")
    assert code == 0, err
    assert re.search(rf"controller\s+c \(compiled, {re.escape(str(out))}\)", printed)
    doc = json.loads((third / "run.json").read_text())
    assert doc["meta"]["controller"] == "c" and doc["meta"]["c_dir"] == str(out)
    assert doc["summary"]["controller"] == "c"
    code, _, err = run_cli(capsys, "simulate", out, "--controller", "c", "--sensor", "sampled",
                           "--set", "gains.K_f=2.0")
    one_line_error(code, err, "gains.K_f", "built into")
    code, _, err = run_cli(capsys, "simulate", tmp_path, "--quiet")
    one_line_error(code, err, "manifest.json")


# --- 13. the smaller things ----------------------------------------------------------------

def test_help_is_a_whole_sentence(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    from harness.cli import DESCRIPTION
    assert DESCRIPTION in out and DESCRIPTION.endswith(".")


def test_builtin_models_are_documented_as_in_the_code():
    from codegen.robot import BUILTIN_MODELS
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    doc = spec.FIELD_BY_KEY["robot.urdf"].doc
    listed = re.search(r"urdf = \"panda\"\s+# ([\w |]+), or a URDF path", readme).group(1)
    assert set(listed.replace(" ", "").split("|")) == set(BUILTIN_MODELS)
    assert set(re.search(r"\(([^)]*)\)", doc).group(1).replace(" ", "").split(",")) \
        == set(BUILTIN_MODELS)


def test_summary_says_grew_and_which_controller():
    from harness.sim import simulate
    res = simulate.run(planar3(), duration=0.1, progress=False, diagnostics=False)
    table = simulate.summary_table(res)
    assert re.search(r"controller\s+python \(reference\)", table)
    summary = {"position_decay": 0.2, "position_error_rms_first_s": 1e-3,
               "position_error_rms_last_s": 5e-3}
    assert simulate._change(summary, "position_decay").startswith("grew 5x (RMS 0.001 -> 0.005")
    summary["position_decay"] = 4.0
    assert simulate._change(summary, "position_decay").startswith("fell 4x")
    from harness.sim.plots import figure, plt
    fig = figure(res)
    try:
        assert "Python reference" in fig._suptitle.get_text()
        mass = fig.axes[2]
        texts = [t.get_text() for a in mass.get_children() if hasattr(a, "get_texts")
                 for t in a.get_texts()]
        assert texts == ["link 1", "link 2", "link 3", "theta1", "theta2", "true"]
    finally:
        plt.close(fig)
    res.meta["controller"] = "c"
    fig = figure(res)
    assert "C controller" in fig._suptitle.get_text()
    plt.close(fig)


def test_progress_is_a_bar_on_a_terminal_and_lines_elsewhere():
    import io

    from harness.sim.simulate import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    for stream, tty in ((io.StringIO(), False), (Tty(), True)):
        bar = Progress(2.0, True, "run", stream)
        for k in range(201):
            bar.update(k * 0.01)
        bar.close()
        text = stream.getvalue()
        assert ("\r" in text) == tty
        if not tty:
            assert len(text.splitlines()) == 11 and text.splitlines()[-1].startswith("run: 100%")


def test_a_rejected_sample_stops_the_run_and_is_not_called_divergence():
    """A sample the envelope rejects (dq above limits.velocity_factor x the URDF limit) stops the
    run on the controller's status: stop_cause "controller", and the stderr line says so
    instead of "diverged". A real divergence keeps its wording (below)."""
    from harness.sim import simulate
    res = simulate.run(planar3("limits.velocity_factor=0.01"), sensor="sampled", duration=0.5,
                       progress=False, diagnostics=False)
    s = res.summary
    assert s["diverged"] and s["stop_cause"] == "controller" and s["diverged_at"] < 0.1
    line, = simulate.after_run(s)
    assert "stopped" in line and "controller error (status -10" in line
    assert "diverged" not in line and "sample rejected" in line


def test_a_divergence_says_what_crossed_which_bound():
    """human.urdf's loop through gimbal lock stopped with 'diverged at t = 1.1330 s (dq)' and
    diverged_reason '-': now the value and the bound it crossed."""
    import numpy as np

    from harness.sim import simulate
    with pytest.raises(simulate.Diverged) as div:
        simulate.check_bounds(1.133, q=np.zeros(2), dq=np.array([0.1, -2.5e3]))
    assert div.value.quantity == "dq" and str(div.value) == (
        "diverged at t = 1.1330 s (dq: |dq| reached 2.5e+03, above the divergence bound 1000)")
    with pytest.raises(simulate.Diverged, match=r"\(tau: not finite\)"):
        simulate.check_bounds(0.0, tau=np.array([np.nan]))


def test_pulling_and_unphysical_values_are_divergence(capsys):
    """A force loop just past its boundary (K_f = 2.02) swings to +-100 N and pulls on the
    surface within 0.5 s; the bounds of 1e6 N and 1e5 N m never saw it."""
    import numpy as np

    from harness.sim import simulate
    res = simulate.run(planar3("gains.K_f=2.02", "sim.substeps=1"), sensor="sampled",
                       duration=0.5, progress=False, diagnostics=False)
    s = res.summary
    assert s["diverged"] and s["diverged_quantity"] == "force" and "pulls" in s["diverged_reason"]
    assert s["stop_cause"] == "diverged" and "diverged at" in simulate.after_run(s)[-1]
    assert s["force_min"] >= -10.0 * 1.0001 and 0 < s["diverged_at"] < 0.5
    lim = simulate.physical_limits(planar3(), load_robot("planar3", {}, "tip", [0, 0, 0]))
    # 10 x the weight: 4.5 kg of links (true masses x plant.mass_scale) and the payload
    assert lim.force_min == -10.0 and 10 * 4.5 * 9.81 < lim.force_max < 1000.0
    with pytest.raises(simulate.Diverged, match="effort limit"):
        lim.check(0.1, tau=np.array([0.0, 2001.0, 0.0]))
    with pytest.raises(simulate.Diverged, match="weight"):
        lim.check(0.1, f=np.array([600.0]))
    lim.check(0.1, f=np.array([-9.0]), tau=np.array([1999.0, 0.0, 0.0]))   # within the limits


def test_recorded_series_budget(capsys, tmp_path):
    code, _, err = run_cli(capsys, "simulate", "panda-plane", "--sensor", "sampled",
                           "--duration", "3600", "--quiet")
    one_line_error(code, err, "recorded series of 3600001 samples", "budget of 1000 MB")
    # 2001 samples: about 8.6 MB in memory, 9.9 MB of JSON
    code, _, err = run_cli(capsys, "simulate", "panda-plane", "--sensor", "sampled",
                           "--duration", "2", "--quiet", "--max-record-mb", "9", "--json",
                           tmp_path / "x.json")
    one_line_error(code, err, "JSON of 2001 samples", "budget of 9 MB")
    assert not (tmp_path / "x.json").exists()


# --- found by a sweep of example-robot-data arms (baxter, so101, pr2, ...) --------------------

def test_a_branch_names_both_joints(tmp_path, capsys):
    """A second arm from the base (baxter's head_pan beside left_s0): the message names the two
    joints on different branches and where they part, so the user knows what to lock."""
    branch = ('  <link name="head"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" '
              'ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>\n'
              '  <joint name="head_pan" type="revolute"><parent link="base"/><child link="head"/>'
              '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/>'
              '</joint>\n')
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(PLANAR3_URDF.replace('  <link name="link1">', branch + '  <link name="link1">',
                                         1))
    toml = spec.example_text("planar3-line").replace('urdf = "planar3"', 'urdf = "arm.urdf"')
    (tmp_path / "s.toml").write_text(toml)
    code, _, err = run_cli(capsys, "model", tmp_path / "s.toml")
    one_line_error(code, err, "not a serial chain", "'head_pan' and 'joint1'", "from the base",
                   "robot.locked_joints")


@pytest.mark.parametrize("flag", ["--samples", "--steps", "--duration"])
@pytest.mark.parametrize("value", ["0", "-5"])
def test_verify_refuses_a_count_that_checks_nothing(capsys, flag, value):
    """`verify --samples -5` printed 'all checks passed' over -5 samples; `--duration 0`
    reported the closed loop as failed. Both are usage errors: one line, exit 2."""
    code, _, err = run_cli(capsys, "verify", Path(__file__).parents[1] / "generated" /
                           "planar3_line_ne", flag, value)
    one_line_error(code, err, flag, "positive")


def test_an_arm_that_cannot_hold_itself_is_warned_about(tmp_path, capsys):
    """Holding planar3 still at nominal_q pressing with 10 N takes 21.4 N m at joint 1 with the
    spec's plant masses; with an 18 N m URDF effort limit tune and simulate warn (baxter's
    left_s1 at 107 % saturated 97 % of the steps and simulate said nothing); at 25 N m (86 %)
    neither does."""
    urdf = tmp_path / "arm.urdf"
    toml = spec.example_text("planar3-line").replace('urdf = "planar3"', 'urdf = "arm.urdf"')
    (tmp_path / "s.toml").write_text(toml)
    limit = '<limit lower="-3.0" upper="3.0" effort="200" velocity="5"/>'
    for effort, warned in (("18", True), ("25", False)):
        urdf.write_text(PLANAR3_URDF.replace(limit, limit.replace('"200"', f'"{effort}"'), 1))
        code, _, err = run_cli(capsys, "tune", tmp_path / "s.toml", "-o", tmp_path / "t.toml")
        assert code == 0 and ("warning: holding the arm still at robot.nominal_q" in err) == warned
        code, _, err = run_cli(capsys, "simulate", tmp_path / "s.toml", "--sensor", "sampled",
                               "--duration", "0.05", "--quiet")
        assert bool(re.search(r"warning: holding the arm still at the start, pressing with the "
                              r"desired force, takes 1\d\d% of joint joint1's", err)) == warned, err


def test_a_run_that_saturates_most_steps_is_warned_about(capsys):
    """A torque saturated on more than a tenth of the steps: simulate says so on stderr (the
    errors it reports are then the saturation's), not only in the diagnostics' count."""
    for effort, warned in (("5.0", True), ("200.0", False)):
        code, _, err = run_cli(capsys, "simulate", "planar3-line", "--sensor", "sampled",
                               "--duration", "0.1", "--quiet", "--set",
                               f"limits.effort=[{effort}, 200.0, 200.0]")
        assert bool(re.search(r"warning: the torque was saturated at limits.effort on \d+ of "
                              r"101 steps", err)) == warned, err


def test_a_prismatic_joints_effort_is_in_newtons():
    """simulate's effort check names a prismatic joint's limit in N, a revolute one's in N m
    (pr2's torso was reported in N m)."""
    from types import SimpleNamespace

    from harness.sim.simulate import EFFORT_FACTOR, Diverged, physical_limits
    robot = SimpleNamespace(theta=np.ones((2, 10)), effort_limit=np.array([10.0, 20.0]),
                            gravity=np.array([0.0, 0.0, -9.81]), joint_names=["torso", "elbow"],
                            kinds=["prismatic", "revolute"], n=2)
    lim = physical_limits(spec.load("planar3-line"), robot)
    with pytest.raises(Diverged, match=r"joint torso above .* limit of 10 N\)$"):
        lim.check(0.0, tau=np.array([11.0 * EFFORT_FACTOR, 0.0]))
    with pytest.raises(Diverged, match=r"joint elbow above .* limit of 20 N m\)$"):
        lim.check(0.0, tau=np.array([0.0, 21.0 * EFFORT_FACTOR]))


@pytest.mark.parametrize("kind, dof", [("floating", 6), ("planar", 3)])
def test_a_multi_axis_root_joint_is_refused_with_advice_that_works(tmp_path, kind, dof):
    """solo12 with its floating root joint: the advice was to lock it, and locking it then said
    only that it 'is not a single-axis joint'. Neither can be done; the URDF must drop it."""
    urdf = tmp_path / "floating.urdf"
    urdf.write_text(PLANAR3_URDF.replace(
        '<link name="base"/>', '<link name="world"/><link name="base"/>'
        f'<joint name="root_joint" type="{kind}"><parent link="world"/><child link="base"/>'
        '<axis xyz="0 0 1"/></joint>', 1))
    for locked, words in (({}, "robot.urdf: joint 'root_joint' is a"),
                          ({"root_joint": 0.0}, "robot.locked_joints: joint 'root_joint' is a")):
        with pytest.raises(SpecError, match=f"{words} {dof}-DOF joint.*give a URDF without it"):
            load_robot(str(urdf), locked, "tip", [0.0, 0.0, 0.0])
