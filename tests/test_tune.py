"""`ahc tune` on a built-in example: the tuned spec is the same spec with new gains, each with
its reason in the file, and it passes the design-time check the way tune says it does; a spec
whose gains the check refuses comes out stable."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest
from conftest import locked_except

from codegen import spec as specmod
from codegen import stability
from codegen.errors import SpecError
from codegen.model import build
from harness.cli import main
from harness.compiled.generate import sample_desired
from harness.compiled.tune import choose


def test_tune_writes_a_stable_spec_with_reasons(tmp_path, capsys):
    out = tmp_path / "tuned.toml"
    # start from gains the check refuses: K_f past the force loop's bound
    assert main(["tune", "planar3-line", "-o", str(out), "--set", "gains.K_f=3.0",
                 "--set", "trajectory.duration=2.0"]) == 0
    text = out.read_text()
    printed = capsys.readouterr().out
    raw = tomllib.loads(text)
    base = specmod.load("planar3-line")
    assert {k: v for k, v in raw.items() if k != "gains"} == \
        {k: (dict(v, duration=2.0) if k == "trajectory" else v)
         for k, v in base.raw.items() if k != "gains"}
    g = raw["gains"]
    assert g["K_f"] == 1.0 and len(g["sigma_j"]) == 3 and g["gamma_f"] > 0
    for key in ("K_f", "sigma_j", "mu", "k_r", "gamma_f"):
        assert f"gains.{key} = " in printed                       # said why
        assert text.split(f"\n{key} = ")[0].rsplit("\n", 1)[-1].startswith("# ")
    tuned = specmod.load(str(out))
    res = stability.check(build(tuned), sample_desired(build(tuned)))
    assert res.radius < 1.0 and not res.lightly_damped
    assert f"{res.radius:.6f}" in printed


def test_tune_refuses_a_bad_output(tmp_path, capsys):
    assert main(["tune", "planar3-line", "-o", str(tmp_path / "x.txt")]) == 2
    assert "toml" in capsys.readouterr().err


def test_tune_gives_a_force_integral_where_the_spec_has_none():
    """K_fi: the spec's, capped at 0.1 / dt; 0.05 / dt where it is 0 (the paper's default)."""
    base = specmod.load("planar3-line")       # 1 kHz
    one = np.ones(3)
    for given, chosen in ((0.0, 50.0), (30.0, 30.0), (500.0, 100.0)):
        g, why = choose(base.with_overrides([f"gains.K_fi={given}"]), 100.0, 300.0, one, one)
        assert g["K_fi"] == chosen and why["K_fi"]


def test_velocity_gains_bound_the_sampled_motion_loop():
    """K_v,i = w_v / [Mbar^-1]_ii (the smallest on the trajectory): dt eig(Mbar^-1 K_v) stays
    within m dt w_v at every point, however coupled the arm. On panda-plane the shape used
    before (the largest Mbar_ii) reaches 28 w_v at these points, against the bound m = 6."""
    from harness.compiled.tune import _scales
    from harness.oracle.reference import Reference
    from harness.oracle.trajectory import Trajectory
    sp = specmod.load("panda-plane").with_overrides(['controller.scheme="le-online"'])
    mdl = build(sp)
    ref = Reference(mdl.robot, mdl.surfaces, mdl.part.dep, mdl.part.ind)
    traj = Trajectory(sp, ref)
    mbar, _, kg, _ = _scales(ref, traj)
    assert np.all(kg >= 0)
    for t in np.linspace(0.0, traj.duration, 8):
        q = traj.desired(t)["q"]
        X = ref.X(q)
        Mbar = X.T @ ref.M(q) @ X
        lam = np.linalg.eigvals(np.linalg.solve(Mbar, np.diag(mbar))).real
        assert lam.min() > 0 and lam.max() <= mdl.m * (1 + 1e-9)


SOLO_FL_LINE = """
name = "solo_fl_line"
[robot]
urdf = "{urdf}"
locked_joints = {{ {locked} }}
frame = "FL_FOOT"
nominal_q = [-0.287, -1.491, -1.545]
[[constraint]]
type = "plane"
point = [0.370954, 0.185948, 0.12354]
normal = [0.0, 0.0, 1.0]
[[constraint]]
type = "plane"
point = [0.370954, 0.185948, 0.12354]
normal = [0.0, 1.0, 0.0]
"""


def test_a_link_the_motion_does_not_excite_gets_an_excited_links_rate(tmp_path):
    """solo12's front leg held on a line (two planes, m = 1): the reduced dynamics see the hip
    abduction's parameters only through rounding (its exchange 1e-17 of the knee's). Its rate
    from that exchange was 3e16: verify's step check then parted C and reference by 0.2 in theta's
    increment (rounding, amplified), and the composite gain it set came out 1e-16. It now gets
    the fastest excited link's rate; a weakly but truly excited link keeps its own."""
    from codegen.robot import models_dir
    from harness.compiled.tune import EX_ROUNDING, _scales
    from harness.oracle.reference import Reference
    from harness.oracle.trajectory import Trajectory
    urdf = models_dir() / "solo_description" / "robots" / "solo12.urdf"
    path = tmp_path / "solo.toml"
    path.write_text(SOLO_FL_LINE.format(urdf=urdf, locked=locked_except(urdf, ("FL_",))))
    sp = specmod.load(str(path))
    mdl = build(sp)
    ref = Reference(mdl.robot, mdl.surfaces, mdl.part.dep, mdl.part.ind)
    mbar, ex, kg, lam = _scales(ref, Trajectory(sp, ref))
    assert ex[0] < EX_ROUNDING * ex.max() < ex[1:].min()
    g, why = choose(sp, 100.0, 300.0, mbar, ex, kg, lam)
    assert g["sigma_j"][0] == min(g["sigma_j"][1:]) and "does not excite" in why["sigma_j"]
    weak = np.array([1e-6, 0.5, 2.0])                  # ur10's spread is 1e-6: a real exchange
    g, _ = choose(sp, 100.0, 300.0, mbar, weak)
    assert g["sigma_j"][0] < g["sigma_j"][1] / 1e5


@pytest.mark.parametrize("radii, hint", [((1.002, 1.004, 1.005, 1.005, 1.006, 1.006),
                                          "smaller gains did not help"),
                                         ((1.3, 1.2, 1.1, 1.05, 1.02, 1.01),
                                          "raise controller.rate")])
def test_tune_says_what_to_change_when_it_finds_no_gains(monkeypatch, radii, hint):
    """A mode that smaller gains make no better (pr2's arm that cannot hold itself, human.urdf's
    shoulder 10 degrees from gimbal lock: 1.0031 -> 1.0062) is not one a faster rate removes;
    one that shrinks with the gains but not enough is."""
    from harness.compiled import tune as tune_mod
    left = list(radii)
    monkeypatch.setattr(tune_mod.stability, "check", lambda *a, **k: stability.Result(
        left.pop(0), 1.0, "dq2", 1.0 + 0j, 1e-3, np.ones(1), np.zeros(1)))
    with pytest.raises(SpecError, match=hint) as err:
        tune_mod.tune(specmod.load("planar3-line").with_overrides(["trajectory.duration=1.0"]),
                      progress=lambda line: None)
    assert not left and not str(err.value).startswith("ahc tune")
