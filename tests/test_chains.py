"""harness.chains: the synthetic serial chains load as robots, are physical (Pinocchio's M(q) is
positive definite, every link inertia satisfies the triangle inequality), respect the drawn
geometry, and their spec puts the tip on the plane with a well-conditioned Phi1. The plane is
computed with Pinocchio; it is checked with codegen's CasADi kinematics (an independent route)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from codegen import spec
from codegen.constraint import choose_partition, phi
from codegen.robot import load_robot
from harness.bench import chains

SIZES = (2, 8, 32)
SEED = 3


@pytest.fixture(scope="module", params=SIZES)
def chain(request, tmp_path_factory):
    n = request.param
    path = chains.write_chain(tmp_path_factory.mktemp(f"chain{n}"), n, SEED)
    s = spec.load(path)
    robot = load_robot(s["robot.urdf"], s["robot.locked_joints"], s["robot.frame"],
                       s["robot.offset"], s.extra.get("base_dir"))
    return n, s, robot


def test_spec_parses_and_names(chain, tmp_path):
    n, s, robot = chain
    text = chains.chain_spec(n, SEED, tmp_path / "c.urdf")
    parsed = spec.parse(tomllib.loads(text), text=text)
    assert parsed.name == f"chain{n}" and parsed["robot.urdf"] == str(tmp_path / "c.urdf")
    assert (tmp_path / "c.urdf").read_text() == chains.chain_urdf(n, SEED)
    assert robot.n == n and robot.kinds == ["revolute"] * n and not any(robot.continuous)
    assert len(s["robot.nominal_q"]) == n


def test_mass_matrix_positive_definite(chain):
    n, _, robot = chain
    model = robot.pin_model
    data = model.createData()
    rng = np.random.default_rng(0)
    for _ in range(5):
        M = pin.crba(model, data, robot.pin_q(rng.uniform(-np.pi, np.pi, n)))
        M = np.triu(M) + np.triu(M, 1).T
        assert np.linalg.eigvalsh(M).min() > 1e-8 * np.abs(M).max()


def test_link_inertias_physical(chain):
    n, _, robot = chain
    for j in range(1, n + 1):
        inertia = robot.pin_model.inertias[j]
        lo, hi = chains.MASS
        assert lo <= inertia.mass <= hi
        ev = np.sort(np.linalg.eigvalsh(inertia.inertia))      # about the centre of mass
        assert ev[0] > 0 and ev[0] + ev[1] > ev[2] * (1 + 1e-9)


def test_geometry(chain):
    n, _, robot = chain
    lengths = np.r_[np.linalg.norm(robot.p[1:], axis=1), np.linalg.norm(robot.contact_p)]
    assert lengths.min() >= chains.LENGTH[0] - 1e-12 and lengths.max() <= chains.LENGTH[1] + 1e-12
    np.testing.assert_allclose(robot.p[0], [0, 0, 0.1])
    # axes are unit x/y/z, never the same twice in a row
    assert np.all(np.isin(np.abs(robot.axes), [0.0, 1.0]))
    assert np.all(np.abs(robot.axes).sum(1) == 1)
    assert np.all(np.abs(np.sum(robot.axes[1:] * robot.axes[:-1], axis=1)) < 0.5)


def test_tip_on_plane_and_phi1_conditioned(chain):
    n, s, robot = chain
    q0 = np.array(s["robot.nominal_q"])
    qs = ca.SX.sym("q", n)
    ph = phi(robot, s.surfaces, qs)               # codegen's kinematics, not Pinocchio
    f = ca.Function("phi", [qs], [ph, ca.jacobian(ph, qs)])
    value, Phi = (np.array(x) for x in f(q0))
    assert abs(value.item()) < 1e-12
    Phi = Phi.reshape(-1)
    dep = robot.joint_names.index(s["partition.dependent"][0])
    # the normal is the leading left singular vector of the tip Jacobian: |Phi| = sigma1, and
    # the chosen joint carries the largest share of it
    sigma1 = np.linalg.svd(chains.tip_kinematics(robot.pin_model, robot.pin_q(q0))[1],
                           compute_uv=False)[0]
    assert np.linalg.norm(Phi) == pytest.approx(sigma1, rel=1e-9)
    assert abs(Phi[dep]) >= sigma1 / np.sqrt(n) - 1e-12 and abs(Phi[dep]) > 0.02
    assert choose_partition(robot, s.surfaces, q0).dep == [dep]


def test_deterministic_and_seeded(tmp_path):
    """The same (n, seed) gives the same URDF and spec text, also in a fresh interpreter under
    another PYTHONHASHSEED (a one-process comparison cannot see hash-order dependence)."""
    urdf = str(tmp_path / "chain8.urdf")         # chain_spec writes the URDF there
    here = {"urdf": chains.chain_urdf(8, 0), "spec": chains.chain_spec(8, 0, urdf)}
    env = dict(os.environ, PYTHONHASHSEED="3")
    res = subprocess.run([sys.executable, "-c", (
        "import json; from harness.bench import chains; print(json.dumps({"
        f"'urdf': chains.chain_urdf(8, 0), 'spec': chains.chain_spec(8, 0, {urdf!r})}}))")],
        capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert json.loads(res.stdout) == here
    assert chains.chain_urdf(8, 0) == here["urdf"]
    assert chains.chain_urdf(8, 0) != chains.chain_urdf(8, 1)
    assert chains.chain_urdf(4, 0)[:400] != chains.chain_urdf(5, 0)[:400]
    with pytest.raises(ValueError):
        chains.chain_urdf(0, 0)
