"""Spec parsing, the built-in examples, and bad input: one line naming the field, exit 2."""
import json
import re
import tomllib

import pytest

from codegen import spec
from codegen.errors import SpecError
from harness.cli import main
from harness.compiled.generate import GENERATED

PLANAR = spec.example_text("planar2-line")


def run_cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_every_example_parses_and_round_trips(capsys):
    assert set(spec.examples()) >= {"planar2-line", "planar3-line", "ur5-plane", "panda-plane",
                                    "panda-sphere"}
    for name in spec.examples():
        s = spec.load(name)
        assert spec.check_name(s.name) is None
        code, out, _ = run_cli(capsys, "example", name)
        assert code == 0 and tomllib.loads(out) == s.raw


def test_examples_command_lists_all(capsys):
    code, out, _ = run_cli(capsys, "examples")
    assert code == 0
    assert [line.split()[0] for line in out.splitlines()] == spec.examples()


def test_defaults_filled_and_documented():
    s = spec.load("planar2-line")
    for f in spec.FIELDS:
        assert f.doc, f.key
        if f.default is not spec.REQUIRED and f.kind != "constraints":
            assert f.key in s.values
    assert s["gains.mu"] == 10.0 and s["controller.phi_tol"] == 5e-3


def test_overrides():
    s = spec.load("planar2-line").with_overrides(["gains.K_f=2.0", 'controller.scheme="ne"'])
    assert s["gains.K_f"] == 2.0 and s["controller.scheme"] == "ne"
    with pytest.raises(SpecError, match="gains.nope"):
        spec.load("planar2-line").with_overrides(["gains.nope=1"])


def test_model_summary(capsys):
    code, out, _ = run_cli(capsys, "model", "planar3-line")
    assert code == 0
    assert "n = 3 joints, r = 1 constraints, m = 2 free, p = 30" in out
    assert re.search(r"smallest singular value of Phi1 at nominal_q: [0-9.]+", out)
    assert "regressor" in out and "ne_torque" in out
    # the step's own operations, as the generated manifest counts them
    m = re.search(r"the step: (\d+) operations a sample \((\d+) in its CasADi stages, (\d+) in "
                  r"the C update, 0 in the table products\)", out)
    man = json.loads((GENERATED / "planar3_line_ne" / "manifest.json").read_text())["step_flops"]
    assert m and tuple(map(int, m.groups())) == (man["total"], man["casadi"], man["update"])


def test_model_refusing_a_spec_prints_no_half_summary(capsys):
    """A spec refused past the summary (here its trajectory leaves the joint limits) gets the
    one-line error and nothing on stdout."""
    code, out, err = run_cli(capsys, "model", "planar3-line", "--set", "trajectory.amplitude=3.0")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "trajectory.amplitude" in err


BAD = [
    # (description, edit of the planar2 spec text, field the message must name)
    ("missing urdf", ('urdf = "planar2"', 'urdf = "no/such.urdf"'), "robot.urdf"),
    ("unknown frame", ('frame = "tip"', 'frame = "nope"'), "robot.frame"),
    ("unknown locked joint", ('[robot]', '[robot]\nlocked_joints = { jointX = 0.0 }'),
     "robot.locked_joints"),
    ("malformed toml", ("[gains]", "[gains"), "malformed TOML"),
    ("wrong type", ("k_r = 5.0", 'k_r = "fast"'), "gains.k_r"),
    ("wrong length", ("nominal_q = [0.5, -1.2]", "nominal_q = [0.5, -1.2, 0.3]"),
     "robot.nominal_q"),
    ("offset length", ("offset = [0.0, 0.0, 0.0]", "offset = [0.0, 0.0]"), "robot.offset"),
    ("gain length", ("K_p = 100.0", "K_p = [100.0, 50.0]"), "gains.K_p"),
    ("far surface", ("point = [0.7447, 0.0, 0.0180]", "point = [0.7447, 0.0, 0.5]"),
     "constraint"),
    ("unknown partition joint", ("[controller]", '[partition]\ndependent = ["jointZ"]\n\n'
                                 "[controller]"), "partition.dependent"),
    ("bad name", ('name = "planar2_line"', 'name = "2bad-name"'), "name"),
    ("unknown field", ("[gains]", "[gains]\nK_x = 1.0"), "gains.K_x"),
    ("negative gain", ("K_v = 20.0", "K_v = -1.0"), "gains.K_v"),
    ("pulling force", ("desired = 10.0", "desired = -5.0"), "force.desired"),
    ("force dips below zero", ("desired = 10.0", 'desired = { kind = "sinusoid", mean = 2.0, '
                               "amplitude = 3.0, frequency = 1.0 }"), "force.desired"),
    ("massless plant", ("mass_scale = 1.2", "mass_scale = 0.0"), "plant.mass_scale"),
    ("negative friction", ("mass_scale = 1.2", "mass_scale = 1.2\nfriction = -1.0"),
     "plant.friction"),
    ("locked out of its limits", ('[robot]', '[robot]\nlocked_joints = { joint2 = 9.0 }'),
     "robot.locked_joints"),
]


@pytest.mark.parametrize("what,edit,field", BAD, ids=[b[0] for b in BAD])
def test_bad_input_one_line_exit_2(tmp_path, capsys, what, edit, field):
    """`ahc model` and `ahc generate-c -o DIR` on a bad spec: one line naming the field, exit 2;
    generate-c creates neither DIR nor its parent, and writes nothing anywhere under tmp."""
    old, new = edit
    assert old in PLANAR
    path = write(tmp_path, PLANAR.replace(old, new, 1))
    code, out, err = run_cli(capsys, "model", path)
    assert code == 2, (what, out, err)
    assert len(err.strip().splitlines()) == 1 and field in err, err
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    target = tmp_path / "out" / "ctrl"
    code, out, err = run_cli(capsys, "generate-c", path, "-o", str(target))
    assert code == 2, (what, out, err)
    assert len(err.strip().splitlines()) == 1 and field in err, err
    assert not target.parent.exists()
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before   # nothing written


def test_an_unknown_dependent_joint_says_locked_joints_are_not_movable(tmp_path, capsys):
    """partition.dependent naming a joint that is not movable (an unknown or a locked one): the
    message lists the movable joints and says a joint of robot.locked_joints is not one."""
    path = write(tmp_path, PLANAR.replace("[controller]", '[partition]\ndependent = ["gripper"]'
                                          "\n\n[controller]", 1))
    code, _, err = run_cli(capsys, "model", path)
    assert code == 2 and "joint1, joint2" in err and "robot.locked_joints" in err, err


def test_singular_partition_rejected(tmp_path, capsys):
    # With link 2 horizontal (q1 + q2 = 0), turning joint 2 moves the tip only vertically:
    # against a wall with normal x, d(phi)/d(q_joint2) = 0 and joint2 cannot be q1.
    text = PLANAR.replace("nominal_q = [0.5, -1.2]", "nominal_q = [0.5, -0.5]")
    text = text.replace("point = [0.7447, 0.0, 0.0180]", "point = [0.838791, 0.0, -0.239713]")
    text = text.replace("normal = [0.0, 0.0, 1.0]", "normal = [1.0, 0.0, 0.0]")
    text = text.replace("[controller]", '[partition]\ndependent = ["joint2"]\n\n[controller]')
    code, _, err = run_cli(capsys, "model", write(tmp_path, text))
    assert code == 2 and "partition.dependent" in err and len(err.strip().splitlines()) == 1


def test_readme_documents_every_field():
    """The README's spec table is codegen.spec.fields_markdown() verbatim (paste it after
    changing FIELDS)."""
    from pathlib import Path
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert spec.fields_markdown() in readme


MINIMAL = """name = "mini"
[robot]
urdf = "planar3"
frame = "tip"
nominal_q = [0.5, -1.0, -0.6]
[constraint]
type = "plane"
point = [0.9259, 0.0, 0.2194]
normal = [0.0, 0.0, 1.0]
"""


def test_minimal_spec_works_end_to_end(tmp_path, capsys, monkeypatch):
    """Only the fields the README calls required: model, simulate, generate-c, build and
    verify all run (defaults such as force.desired are normalised like given values)."""
    monkeypatch.chdir(tmp_path)
    path = write(tmp_path, MINIMAL, "mini.toml")
    assert spec.load(path)["force.desired"] == {"kind": "constant", "value": 10.0}
    assert run_cli(capsys, "model", path)[0] == 0
    code, out, err = run_cli(capsys, "simulate", path, "--sensor", "sampled", "--duration",
                             "0.2", "--quiet")
    assert code == 0, err
    assert run_cli(capsys, "generate-c", path, "-o", "out/mini")[0] == 0
    assert run_cli(capsys, "build", "out/mini")[0] == 0
    code, out, err = run_cli(capsys, "verify", "out/mini", "--samples", "20", "--steps", "20",
                             "--duration", "0.05")
    assert code == 0 and "all checks passed" in out, out + err
