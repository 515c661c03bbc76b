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
