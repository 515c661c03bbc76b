"""The physical update in C (templates/update.c.j2) against the reference update
(harness.oracle.adaptation) on the branches a normal step never takes: inside the projection's
boundary layer (log det J' more than C_IN below its value at theta0) and at the certificate
(a candidate that leaves the physical set is refused, the link keeps theta). NAME_step on states
whose estimates are shrunk towards the boundary, torque and estimates to 1e-9 relative."""
from __future__ import annotations

import numpy as np
import pytest

from codegen import estimates
from harness.compiled import verify
from harness.compiled.build import cached_build
from harness.compiled.generate import example_dir
from harness.oracle.adaptation import C_IN, C_OUT
from harness.oracle.controllers import make_controller

SEED = 4


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen")
    cache = tmp_path_factory.getbasetemp().parent / "ahc-builds"
    b = cached_build(example_dir("planar3_line_ne", root), cache)
    return verify.Setup(b.directory, b.shared.parent)


def _step_pair(s, theta, rng, k):
    """(C theta_next, C tau, reference theta_next, reference tau, the reference's update) from
    the same estimates and state."""
    py = make_controller(s.spec, s.ref, s.traj)
    c = s.lib.controller(ref=s.ref, traj=s.traj)
    t, q, dq, f = verify.random_state(s, rng, k)
    py.theta = theta.copy()
    tau_py = py.step(t, q, dq, f)
    c.theta = theta
    c.seek(k)
    st, tau_c = c.step_raw(q, dq, f, c.reference(t))
    assert st == 0
    return c.theta, tau_c, py.theta, tau_py, py


def _shrunk(s, factor: float) -> np.ndarray:
    """Both halves' estimates at theta0 with every link scaled by `factor` about the mass floor:
    J' = factor J'(theta0), so log det J' drops by -4 log(factor)."""
    urdf = s.model.robot.theta_vector()
    th0 = estimates.initial(s.spec, urdf).reshape(-1, 10)
    fl = estimates.floors(s.spec, urdf)
    out = th0 * factor
    out[:, 0] = fl + factor * (th0[:, 0] - fl)
    return np.tile(out.reshape(-1), 2)


@pytest.fixture
def count_projections(monkeypatch):
    """Counts the reference's projections that change the rate (a wrapper around
    harness.oracle.adaptation.projected; its result is returned unchanged)."""
    from harness.oracle import adaptation
    seen = {"active": 0}
    original = adaptation.projected

    def counted(th, g, R, floor, logdet0):
        y = original(th, g, R, floor, logdet0)
        seen["active"] += not np.array_equal(y, -R @ g)
        return y
    monkeypatch.setattr(adaptation, "projected", counted)
    return seen


def test_projection_inside_the_boundary_layer(setup, count_projections):
    """log det J' is 0.5 below the layer's start on every link: the projection acts wherever
    the rate points outwards, and C and reference agree."""
    s = setup
    theta = _shrunk(s, np.exp(-(C_IN + 0.5) / 4))
    rng = np.random.default_rng(SEED)
    for i in range(40):
        k = int(rng.integers(0, s.steps))
        th_c, tau_c, th_py, tau_py, _ = _step_pair(s, theta, rng, k)
        assert verify.rel(th_c, th_py) < 1e-9 and verify.rel(tau_c, tau_py) < 1e-9, i
    assert count_projections["active"] >= 20, count_projections


def test_refused_candidate_keeps_theta(setup):
    """Far past the set's edge (log det J' 4 C_OUT below theta0's) a sampled step can leave the
    physical set; the certificate refuses it in C as in the reference."""
    s = setup
    theta = _shrunk(s, np.exp(-C_OUT))
    rng = np.random.default_rng(SEED + 1)
    refused = 0
    for i in range(40):
        k = int(rng.integers(0, s.steps))
        th_c, tau_c, th_py, tau_py, py = _step_pair(s, theta, rng, k)
        assert verify.rel(th_c, th_py) < 1e-9 and verify.rel(tau_c, tau_py) < 1e-9, i
        refused += py.update.refused
    assert refused >= 1, refused


def test_refusals_in_a_sequence_keep_the_current_theta(setup):
    """Stepping one controller on, nearer the edge (log det J' 1.2 C_OUT below theta0's: about
    half the link updates are refused, many right after the link moved): the C step writes
    theta_next into the other half of its double buffer, which holds the estimates of two steps
    ago, so a refused link must be copied there."""
    s = setup
    py = make_controller(s.spec, s.ref, s.traj)
    c = s.lib.controller(ref=s.ref, traj=s.traj)
    py.theta = _shrunk(s, np.exp(-0.3 * C_OUT))
    c.theta = py.theta
    rng = np.random.default_rng(SEED + 2)
    refused = 0
    for i in range(40):
        k = int(rng.integers(0, s.steps))
        t, q, dq, f = verify.random_state(s, rng, k)
        py.seek()
        tau_py = py.step(t, q, dq, f)
        refused += py.update.refused                 # this step's
        c.seek(k)
        st, tau_c = c.step_raw(q, dq, f, c.reference(t))
        assert st == 0
        assert verify.rel(c.theta, py.theta) < 1e-9 and verify.rel(tau_c, tau_py) < 1e-9, i
    assert 20 <= refused <= 180, refused
