"""harness.peer_build and the C++ Pinocchio peer.

The fast tests (always run) check the states file and the build command lines. One small
correctness test always runs too (CI included): the linked peer (about 50 s to build on one
core, cached by hash under $AHC_PEER_DIR, default <tmp>/ahc-peer, so a second run costs nothing)
against pinocchio-python on planar2 and UR5, rnea and the joint-torque regressor, plus the
Slotine-Li outputs on planar2. It skips without a C++ compiler or the peer's headers
(cmeel-eigen, cmeel-urdfdom-headers: the `test` extra installs them), except where
AHC_REQUIRE_PEER=1 (.ci/run sets it): there it fails. The full peer tests (Panda, UR5, a 5-joint
chain, all outputs, timing records) run only with AHC_PEER_TEST=1;
AHC_PEER_MODES=linked,header-only picks their builds (default linked). They compare the C++
outputs on 3 random states with pinocchio-python, to 1e-9 relative: rnea and the joint-torque
regressor one to one; the le-online route's torque with M ddqr + C dqr + G at theta^; its
Slotine-Li regressor (two regressor calls by polarisation in C++) with the one built column by
column from M, C, G at unit parameter steps (linear in theta); and its adaptation product Y^T
(dq - dqr).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import example_robot, pin_MCG, random_theta, relerr

from harness.bench import chains, peer_build
from harness.bench.peer_build import STATE_KEYS

TOL = 1e-9
LOCKED = {"panda": {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}, "ur5": {}}
IMPLS = ["pinocchio-rnea", "pinocchio-regressor", "pinocchio-le-online",
         "pinocchio-le-online-regressor"]
RUN = os.environ.get("AHC_PEER_TEST") == "1"
MODES = os.environ.get("AHC_PEER_MODES", "linked").split(",")
needs_peer = pytest.mark.skipif(not RUN, reason="builds C++ for a minute; set AHC_PEER_TEST=1")


def random_states(robot, n_states: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = robot.n
    out = {"q": rng.uniform(-np.pi, np.pi, (n_states, n))}
    for key in ("dq", "dqr", "ddqr"):
        out[key] = rng.standard_normal((n_states, n))
    out["theta"] = np.array([random_theta(rng, robot) for _ in range(n_states)])
    return out


def test_states_file_layout(tmp_path):
    rng = np.random.default_rng(1)
    st = {k: rng.standard_normal((5, 30 if k == "theta" else 3)) for k in STATE_KEYS}
    peer_build.write_states(tmp_path / "s.bin", st)
    raw = (tmp_path / "s.bin").read_bytes()
    head = np.frombuffer(raw[:32], dtype=np.int64)
    assert list(head) == [peer_build.STATES_MAGIC, 5, 3, 30]
    body = np.frombuffer(raw[32:], dtype=np.float64)
    np.testing.assert_array_equal(body, np.concatenate([st[k].ravel() for k in STATE_KEYS]))
    st["theta"] = st["theta"][:, :29]
    with pytest.raises(ValueError, match="theta"):
        peer_build.write_states(tmp_path / "t.bin", st)


def require_toolchain() -> None:
    """Skip without a C++ compiler or the peer's headers; fail instead where AHC_REQUIRE_PEER=1."""
    if not peer_build.have_toolchain():
        if os.environ.get("AHC_REQUIRE_PEER") == "1":
            pytest.fail("no C++ compiler or peer headers (pip install -e '.[test]'), but "
                        "AHC_REQUIRE_PEER=1 (CI) requires the peer test")
        pytest.skip("no C++ compiler or peer headers")


def peer_dir() -> Path:
    return Path(os.environ.get("AHC_PEER_DIR", Path(tempfile.gettempdir()) / "ahc-peer"))


def test_compile_commands():
    require_toolchain()
    linked = peer_build.compile_command("linked", Path("x"))
    header = peer_build.compile_command("header-only", Path("x"))
    assert "-lpinocchio_default" in linked and "-march=native" not in linked
    assert "-march=native" in header and "-lpinocchio_default" not in header
    with pytest.raises(ValueError, match="mode"):
        peer_build.compile_command("fast", Path("x"))


@pytest.fixture(scope="module", params=MODES)
def binary(request):
    return peer_build.build_peer(peer_dir(), request.param)


def slotine_li_oracle(robot, q, dq, dqr, ddqr) -> np.ndarray:
    """(n, 10 n): column k is tau(theta0 + e_k) - tau(theta0), tau = M ddqr + C dqr + G linear in
    theta (theta0 the URDF values: Pinocchio's inertia needs a nonzero mass)."""
    theta0 = robot.theta_vector()

    def tau(theta):
        M, C, G = pin_MCG(robot, q, dq, theta)
        return M @ ddqr + C @ dqr + G

    base = tau(theta0)
    return np.array([tau(theta0 + e) - base for e in np.eye(theta0.size)]).T


def peer_cases(tmp_dir: Path):
    yield "panda", example_robot("panda"), LOCKED["panda"]
    yield "ur5", example_robot("ur5"), LOCKED["ur5"]
    s = chains.write_chain(tmp_dir, 5, 0)
    from codegen import spec
    from codegen.robot import load_robot
    sp = spec.load(s)
    yield "chain5", load_robot(sp["robot.urdf"], {}, "tip", [0, 0, 0], sp.extra["base_dir"]), {}


def test_linked_peer_rnea_and_regressor_match_pinocchio_python():
    """The CI check of the C++ peer: its source, built linked against the wheel's library (the
    cheapest build, about 50 s; `ahc bench` times the header-only build of the same source by
    default, about 4 minutes), on 3 random states of planar2 and UR5: rnea and
    computeJointTorqueRegressor one to one with pinocchio-python, and on planar2 also the
    le-online torque, the Slotine-Li regressor and the adaptation product, to TOL = 1e-9
    relative (measured: 0 for rnea and the regressor, the same library code; below 1e-15 for
    the others). A wrong argument order or state layout gives O(1) errors."""
    import pinocchio as pin
    require_toolchain()
    binary = peer_build.build_peer(peer_dir(), "linked")
    for name in ("planar2", "ur5"):
        robot = example_robot(name)
        st = random_states(robot, 3, seed=11)
        out = peer_build.check_peer(binary, robot.urdf, {}, st, k=3)
        assert len(out) == 3, name
        model = robot.pin_model
        data = model.createData()
        for i, rec in enumerate(out):
            q, dq, dqr, ddqr, th = (st[k][i] for k in STATE_KEYS)
            pq = robot.pin_q(q)
            assert relerr(rec["rnea"], pin.rnea(model, data, pq, dq, ddqr)) < TOL, name
            Yp = pin.computeJointTorqueRegressor(model, data, pq, dq, ddqr)
            assert relerr(rec["regressor"], Yp) < TOL, name
            if name == "planar2":
                M, C, G = pin_MCG(robot, q, dq, th)
                assert relerr(rec["le_tau"], M @ ddqr + C @ dqr + G) < TOL
                Y = slotine_li_oracle(robot, q, dq, dqr, ddqr)
                assert relerr(rec["slotine_li"], Y) < TOL
                assert relerr(rec["le_dtheta"], Y.T @ (dq - dqr)) < TOL


@needs_peer
def test_peer_matches_pinocchio_python(binary, tmp_path):
    import pinocchio as pin
    for name, robot, locked in peer_cases(tmp_path):
        st = random_states(robot, 4, seed=7)
        out = peer_build.check_peer(binary, robot.urdf, locked, st, k=3)
        assert len(out) == 3, name
        model = robot.pin_model
        data = model.createData()
        for i, rec in enumerate(out):
            q, dq, dqr, ddqr, th = (st[k][i] for k in STATE_KEYS)
            pq = robot.pin_q(q)
            assert relerr(rec["rnea"], pin.rnea(model, data, pq, dq, ddqr)) < TOL, name
            Yp = pin.computeJointTorqueRegressor(model, data, pq, dq, ddqr)
            assert relerr(rec["regressor"], Yp) < TOL, name
            M, C, G = pin_MCG(robot, q, dq, th)
            assert relerr(rec["le_tau"], M @ ddqr + C @ dqr + G) < TOL, name
            Y = slotine_li_oracle(robot, q, dq, dqr, ddqr)
            assert relerr(rec["slotine_li"], Y) < TOL, name
            assert relerr(rec["le_dtheta"], Y.T @ (dq - dqr)) < TOL, name
            assert relerr(rec["ler_tau"], Y @ th) < TOL, name
            assert relerr(rec["ler_dtheta"], rec["le_dtheta"]) < TOL, name


@needs_peer
def test_peer_timing_records(binary):
    robot = example_robot("panda")
    recs = peer_build.run_peer(binary, robot.urdf, LOCKED["panda"], random_states(robot, 16, 3),
                               repeats=3, target_ms=2.0)
    assert [r["impl"] for r in recs] == IMPLS
    info = peer_build.peer_info(binary)
    for r in recs:
        assert r["n"] == 7 and r["repeats"] == 3 and r["build"] == info["build"]
        assert 0 < r["ns_per_call_min"] <= r["ns_per_call_median"] <= r["ns_per_call_max"]
        assert len(r["blocks"]) == 3 and min(r["blocks"]) == r["ns_per_call_min"]
        assert max(r["blocks"]) == r["ns_per_call_max"]
        assert np.isfinite(r["checksum"])
    with pytest.raises(RuntimeError, match="no joint"):
        peer_build.run_peer(binary, robot.urdf, {"nope": 0.0}, random_states(robot, 2, 3))


@needs_peer
def test_peer_paired_blocks(binary, tmp_path):
    """`paired`: our step (a planar2 controller's timing plugin) and rnea alternate block by
    block, every state returning status 0; an unknown implementation is refused."""
    from dataclasses import replace

    from harness.bench import cases, driver
    from harness.bench.run import QUICK
    from harness.compiled import build as cbuild
    case = cases.load_case("planar2", tmp_path)
    ctrl = cases.generate_and_build(case, "ne", tmp_path, replace(QUICK, count=False), "paper")
    states = cases.make_states(case, 32, seed=2)
    ours = tmp_path / "ours.bin"
    cases.write_states(ours, states, walk=False)
    plugin = driver.compile_plugin(ctrl.name, ctrl.directory, ctrl.directory / "build",
                                   tuple(cbuild.flags_of(ctrl.profile)))
    pst, locked = peer_build.peer_states(case, states), case.spec["robot.locked_joints"]
    out = peer_build.run_paired(binary, case.model.robot.urdf, locked, pst, plugin, ours,
                                "pinocchio-rnea", 4, 1.0)
    assert out["impl"] == "pinocchio-rnea" and out["n"] == 2 and out["nonzero"] == 0
    assert len(out["ours"]) == len(out["peer"]) == 4
    assert min(out["ours"]) > 0 and min(out["peer"]) > 0 and np.isfinite(out["checksum"])
    with pytest.raises(RuntimeError, match="unknown implementation"):
        peer_build.run_paired(binary, case.model.robot.urdf, locked, pst, plugin, ours,
                              "pinocchio-nope", 2, 1.0)

