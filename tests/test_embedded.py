"""The embedded deliverables: a controller without the embedded trajectory
(trajectory.embed = false) for callers that pass ref."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import status_codes

from codegen.emit import example_spec, generate_c
from codegen.emit.generate import renamed
from codegen.errors import SpecError
from codegen.model import build as build_model
from harness.compiled.build import cached_build
from harness.compiled import verify
from harness.compiled.cload import CLibrary
from harness.compiled.generate import example_dir, sample_desired

STEPS = 100        # 0.1 s along the desired trajectory


def _along(directory):
    """(q, dq, force, ref) of the first STEPS desired samples: on the surface, moving."""
    mdl = build_model(example_spec(directory.name))
    d = sample_desired(mdl, STEPS / mdl.spec["controller.rate"])
    ref = np.hstack([d.q2d, d.dq2d, d.ddq2d, d.f_d])
    return d.q_d, d.dq_d, d.f_d, ref


@pytest.mark.parametrize("dirname", ["planar3_line_ne", "planar3_line_le_online"])
def test_without_embedded_trajectory_the_step_needs_ref(dirname, tmp_path):
    """No arrays in NAME_traj.c; with the caller's ref the torque equals the embedding
    controller's bit for bit (tolerance 0: the same arithmetic); NULL ref is ERR_NULL, tau
    zeros, and the state unchanged."""
    embedded = example_dir(dirname, tmp_path / "gen")
    sp = renamed(example_spec(dirname).with_overrides(["trajectory.embed=false"]), "noref")
    mdl = build_model(sp)
    out = generate_c(mdl, tmp_path / "noref", sample_desired(mdl))
    traj_c = (out / "noref_traj.c").read_text()
    assert "noref_traj_ref" not in traj_c and len(traj_c) < 1000
    man = json.loads((out / "manifest.json").read_text())
    assert man["table"]["embedded"] is False and man["bytes"]["trajectory"] == 0
    cache = tmp_path / "builds"
    a = CLibrary(embedded, cached_build(embedded, cache).shared).controller()
    b = CLibrary(out, cached_build(out, cache).shared).controller()
    codes = status_codes(man)
    q, dq, f, ref = _along(embedded)
    for k in range(STEPS):
        sa, ta = a.step_raw(q[k], dq[k], f[k], None if k % 2 else ref[k])   # the table's = ref
        sb, tb = b.step_raw(q[k], dq[k], f[k], ref[k])
        assert sa == sb == 0 and np.array_equal(ta, tb), k
    theta = b.theta
    st, tau = b.step_raw(q[STEPS - 1], dq[STEPS - 1], f[STEPS - 1], None)
    assert st == codes["ERR_NULL"] and not tau.any() and np.array_equal(b.theta, theta)


def test_le_desired_needs_its_embedded_table():
    with pytest.raises(SpecError, match="^spec field trajectory.embed: le-desired"):
        example_spec("planar3_line_le_desired").with_overrides(["trajectory.embed=false"])


# build.real = "float" against the double controller. Each input and theta is rounded to float
# (relative u = 2^-24) and the step's operations each round at u; a forward-stable evaluation of
# depth d with cancellation c has a relative error of about d c u. Measured on the states below:
# tau up to 28 u (planar3 ne 1.7e-6, le-online 1.3e-6), theta next up to 0.65 u (it is theta,
# rounded, plus a small update). The tolerances leave 9x (tau) and 6x (theta):
U32 = verify.FLOAT32_ROUNDOFF
TAU_TOL = verify.step_tolerance(example_spec("planar3_line_ne").with_overrides(
    ['build.real="float"']))                    # 256 u = 1.5e-5, as `ahc verify` holds it
THETA_TOL = 4 * U32                             # 2.4e-7


@pytest.mark.parametrize("dirname", ["planar3_line_ne", "planar3_line_le_online"])
def test_float_build_against_the_double_one(dirname, tmp_path):
    from harness.bench import cases
    double_dir = example_dir(dirname, tmp_path / "gen")
    sp = renamed(example_spec(dirname).with_overrides(['build.real="float"']), "single")
    mdl = build_model(sp)
    out = generate_c(mdl, tmp_path / "single", sample_desired(mdl))
    assert "double" not in (out / "single_casadi.c").read_text()
    man = json.loads((out / "manifest.json").read_text())
    cache = tmp_path / "builds"
    a = CLibrary(double_dir, cached_build(double_dir, cache).shared).controller()
    lib = CLibrary(out, cached_build(out, cache).shared)
    assert lib.api["casadi_real_size"]() == 4 and man["build"]["real"] == "float"
    b = lib.controller()
    st = cases.make_states(cases.Case("planar3", dirname, sp, mdl), 100, seed=1)
    for k in range(100):
        a.init()
        b.init()
        sa, ta = a.step_raw(st["q"][k], st["dq"][k], st["force"][k], st["ref"][k])
        sb, tb = b.step_raw(st["q"][k], st["dq"][k], st["force"][k], st["ref"][k])
        assert sa == sb == 0
        assert np.linalg.norm(tb - ta) <= TAU_TOL * np.linalg.norm(ta), k
        assert np.linalg.norm(b.theta - a.theta) <= THETA_TOL * np.linalg.norm(a.theta), k


def test_float_needs_ne_or_le_online():
    with pytest.raises(SpecError, match="^spec field build.real"):
        example_spec("planar3_line_le_desired").with_overrides(['build.real="float"'])


def test_float_closed_loop_tracks_as_the_double_one(tmp_path, capsys, monkeypatch):
    """A 0.3 s sampled run (planar3-line, fixed seed) of the float controller against the double
    one: measured q 1.6e-7 rad apart, tau 7.2e-7 of its peak, force RMS 2.8e-7 relative; the
    bounds leave 12x, 14x and 35x."""
    from harness.cli import main
    monkeypatch.chdir(tmp_path)
    runs = {}
    for real in ("double", "float"):
        assert main(["generate-c", "planar3-line", "-o", real, "--set", f'build.real="{real}"',
                     "--set", "trajectory.duration=0.3"]) == 0
        assert main(["simulate", real, "--controller", "c", "--sensor", "sampled", "--quiet",
                     "--json", f"{real}.json"]) == 0, capsys.readouterr().err
        assert main(["verify", real, "--samples", "50"]) == 0, capsys.readouterr().out
        runs[real] = json.loads((tmp_path / f"{real}.json").read_text())
    d, f = runs["double"], runs["float"]
    assert not f["summary"]["diverged"]
    q_d, q_f = (np.array(r["series"]["q"]) for r in (d, f))
    tau_d, tau_f = (np.array(r["series"]["tau"]) for r in (d, f))
    assert np.abs(q_f - q_d).max() < 2e-6
    assert np.abs(tau_f - tau_d).max() < 1e-5 * np.abs(tau_d).max()
    assert abs(f["summary"]["force_error_rms"] - d["summary"]["force_error_rms"]) \
        < 1e-5 * d["summary"]["force_error_rms"] + 1e-9


Z1_TUNED = """
name = "z1_float"
[robot]
urdf = "{urdf}"
locked_joints = {{ jointGripper = 0.0 }}
frame = "link06"
offset = [0.05, 0.0, 0.0]
nominal_q = [0.0, 1.5, -1.0, -0.5, 0.0, 0.0]
[constraint]
type = "plane"
point = [0.3631, 0.0, 0.3981]
normal = [0.0, 0.0, 1.0]
[controller]
scheme = "le-online"
[build]
real = "float"
[gains]
gamma_f = 0.2642
Gamma = [0.0003393, 0.02007, 0.1464, 0.246, 0.271, 10.91]
K_v = [6.528, 34.67, 0.9427, 0.6862, 0.08222]
K_p = [6.038, 32.07, 0.8719, 0.6346, 0.07605]
mu = 10.0
sigma_j = 0.05
K_fi = 50.0
k_r = 10.0
K_f = 1.0
[trajectory]
amplitude = 0.1
duration = 1.0
"""


def test_verify_charges_the_float_step_with_its_arithmetic_not_its_inputs_rounding(tmp_path):
    """z1 le-online float with the gains `ahc tune` gave it (K_p 32 to 0.076, 1/Gamma up to
    2,947): those gains amplify the rounding of q, dq and the reference in s = dq2 - dq2r, and
    `ahc verify` failed a sound controller against a reference fed them in double (2.9e-5 over
    its 3 s and 200 samples; 256 u = 1.5e-5). Here, with q, dq and f rounded but not the
    reference, the step errs 5.0e-6; with both rounded, as verify now feeds them, 4.5e-7."""
    from codegen.robot import models_dir
    from codegen.spec import load
    path = tmp_path / "z1.toml"
    path.write_text(Z1_TUNED.format(urdf=models_dir() / "z1_description" / "urdf" / "z1.urdf"))
    mdl = build_model(load(str(path)))
    out = generate_c(mdl, tmp_path / "z1_float", sample_desired(mdl))
    s = verify.Setup(out, cached_build(out, tmp_path / "builds").shared.parent)
    tau = next(c for c in verify.check_step(s, np.random.default_rng(0), 100)
               if c.name == "step tau")
    assert tau.ok and tau.error < 0.25 * TAU_TOL, tau.error
