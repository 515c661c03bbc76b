"""codegen.dynamics against Pinocchio: RNEA, M, C, G, the regressor, the Slotine-Li form, and
the skew symmetry of dM/dt - 2C. Relative error 1e-9 on random states (fixed seeds)."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import (
    ROBOT_NAMES,
    pin_MCG,
    pin_model_with,
    pin_regressor,
    random_state,
    random_theta,
    relerr,
)

from codegen import dynamics
from codegen.robot import load_robot

TOL = 1e-9
STATES = 4          # random states per robot and test

# A chain the built-in robots do not cover: a continuous joint, a prismatic joint, an unaligned
# revolute axis and rotated placements.
MIXED_URDF = """<?xml version="1.0"?>
<robot name="mixed">
  <link name="base"/>
  {links}
  <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 0 0.2"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="100" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0.2 0.1" rpy="0 0.5 0"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-3" upper="3" effort="100" velocity="1"/></joint>
  <link name="tip"/>
  <joint name="tip_joint" type="fixed"><parent link="l3"/><child link="tip"/>
    <origin xyz="0.3 0 0"/></joint>
</robot>"""
LINK = """<link name="{name}"><inertial><origin xyz="{c}" rpy="0.1 0.2 0.3"/><mass value="{m}"/>
  <inertia ixx="0.02" ixy="0.001" ixz="0.002" iyy="0.03" iyz="0.003" izz="0.04"/>
</inertial></link>"""


@pytest.fixture(scope="module")
def arms(robots, tmp_path_factory):
    """name -> (Robot, its dynamics Functions), built once for this module."""
    links = "\n".join(LINK.format(name=f"l{i}", c=c, m=m) for i, c, m in
                      ((1, "0.05 0.02 0.1", 2.0), (2, "0.1 0 0.05", 1.5), (3, "0.15 0.01 0", 1.0)))
    path = tmp_path_factory.mktemp("urdf") / "mixed.urdf"
    path.write_text(MIXED_URDF.format(links=links))
    all_robots = dict(robots, mixed=load_robot(str(path), {}, "tip", [0.0, 0.0, 0.0]))
    return {name: (r, dynamics.functions(r)) for name, r in all_robots.items()}


NAMES = ROBOT_NAMES + ("mixed",)


def num(x) -> np.ndarray:
    x = x.full()
    return x.reshape(-1) if x.shape[1] == 1 else x


def test_mixed_chain_has_the_joint_kinds(arms):
    robot, _ = arms["mixed"]
    assert robot.kinds == ["revolute", "prismatic", "revolute"]
    assert robot.continuous == [True, False, False]


def test_functions_have_named_inputs(arms):
    _, f = arms["planar2"]
    assert f["rnea"].name_in() == ["q", "dq", "ddq", "theta"]
    assert f["slotine_li"].name_in() == ["q", "dq", "dqr", "ddqr", "theta"]
    assert f["regressor"].name_in() == ["q", "dq", "dqr", "ddqr"]
    assert f["regressor"].size_out(0) == (2, 20)
    assert [f[k].name_in() for k in ("M", "C", "G")] == [["q", "theta"], ["q", "dq", "theta"],
                                                         ["q", "theta"]]


@pytest.mark.parametrize("name", NAMES)
def test_rnea_M_C_G_match_pinocchio(arms, name):
    robot, f = arms[name]
    rng = np.random.default_rng(1)
    model = pin_model_with(robot)
    data = model.createData()
    for _ in range(STATES):
        q, dq, ddq = random_state(rng, robot.n, 3)
        theta = robot.theta_vector()
        M, C, G = pin_MCG(robot, q, dq)
        tau = pin.rnea(model, data, robot.pin_q(q), dq, ddq)
        assert relerr(num(f["rnea"](q, dq, ddq, theta)), tau) < TOL
        assert relerr(num(f["M"](q, theta)), M) < TOL
        assert relerr(num(f["C"](q, dq, theta)), C) < TOL
        assert relerr(num(f["G"](q, theta)), G) < TOL


@pytest.mark.parametrize("name", NAMES)
def test_regressor_matches_pinocchio_at_dqr_equal_dq(arms, name):
    robot, f = arms[name]
    rng = np.random.default_rng(2)
    model = robot.pin_model
    data = model.createData()
    for _ in range(STATES):
        q, dq, ddq = random_state(rng, robot.n, 3)
        Yp = pin.computeJointTorqueRegressor(model, data, robot.pin_q(q), dq, ddq)
        assert relerr(num(f["regressor"](q, dq, dq, ddq)), Yp) < TOL


@pytest.mark.parametrize("name", NAMES)
def test_slotine_li_form_at_random_parameters(arms, name):
    """Y theta and slotine_li both equal M ddqr + C(q, dq) dqr + G for dqr != dq, with
    Pinocchio's M, C, G at the same (random) parameters."""
    robot, f = arms[name]
    rng = np.random.default_rng(3)
    for _ in range(STATES):
        q, dq, dqr, ddqr = random_state(rng, robot.n, 4)
        theta = random_theta(rng, robot)
        M, C, G = pin_MCG(robot, q, dq, theta)
        want = M @ ddqr + C @ dqr + G
        assert relerr(num(f["regressor"](q, dq, dqr, ddqr)) @ theta, want) < TOL
        assert relerr(num(f["slotine_li"](q, dq, dqr, ddqr, theta)), want) < TOL


@pytest.mark.parametrize("name", NAMES)
def test_regressor_matches_polarised_pinocchio_regressor(arms, name):
    """The whole general Y (every column) against Pinocchio's regressor by polarisation."""
    robot, f = arms[name]
    rng = np.random.default_rng(4)
    for _ in range(STATES):
        q, dq, dqr, ddqr = random_state(rng, robot.n, 4)
        assert relerr(num(f["regressor"](q, dq, dqr, ddqr)),
                      pin_regressor(robot, q, dq, dqr, ddqr)) < TOL


@pytest.mark.parametrize("name", NAMES)
def test_dMdt_minus_2C_is_skew(arms, name):
    """Central differences of our M along dq (h = 1e-6); the skew part is exact, the
    symmetric part is finite-difference error only."""
    robot, f = arms[name]
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(STATES):
        q, dq = random_state(rng, robot.n, 2)
        theta = random_theta(rng, robot)
        dM = (num(f["M"](q + h * dq, theta)) - num(f["M"](q - h * dq, theta))) / (2 * h)
        N = dM - 2 * num(f["C"](q, dq, theta))
        assert np.linalg.norm(N + N.T) < 1e-6 * np.linalg.norm(dM)
        assert np.linalg.norm(N) > 1e-3 * np.linalg.norm(dM)   # not trivially zero


def test_coriolis_is_not_the_reference_velocity_form(arms):
    """C(q, dq) dqr differs from C(q, dqr) dqr (the printed bias term): the test states above
    would catch a recursion that used reference velocities only."""
    robot, f = arms["panda"]
    rng = np.random.default_rng(6)
    q, dq, dqr = random_state(rng, robot.n, 3)
    theta = robot.theta_vector()
    a = num(f["C"](q, dq, theta)) @ dqr
    b = num(f["C"](q, dqr, theta)) @ dqr
    assert relerr(a, b) > 1e-2


@pytest.mark.parametrize("name", NAMES)
def test_coriolis_is_the_christoffel_form(arms, name):
    """C_ij = sum_k Gamma_ijk dq_k, Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2, with
    dM/dq_k from central differences (h = 1e-6) of Pinocchio's crba: pins C down completely
    (skew symmetry alone does not)."""
    robot, f = arms[name]
    rng = np.random.default_rng(7)
    n, h = robot.n, 1e-6
    q, dq = random_state(rng, n, 2)
    theta = random_theta(rng, robot)
    dM = np.array([(pin_MCG(robot, q + h * ek, dq, theta)[0]
                    - pin_MCG(robot, q - h * ek, dq, theta)[0]) / (2 * h) for ek in np.eye(n)])
    # dM[k, i, j] = dM_ij / dq_k
    gamma = 0.5 * (np.einsum("kij->ijk", dM) + np.einsum("jik->ijk", dM)
                   - np.einsum("ijk->ijk", dM))
    C = np.einsum("ijk,k->ij", gamma, dq)
    assert relerr(num(f["C"](q, dq, theta)), C) < 1e-7
