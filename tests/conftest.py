"""Shared test fixtures: the robots of the built-in specs, and Pinocchio as the oracle.

The Pinocchio helpers here use the Robot's Pinocchio model only, never codegen's CasADi graphs.
Import plain helpers with `from conftest import ...` (tests/ has no __init__.py).
"""
from __future__ import annotations

import functools

# as harness.cli does for `ahc`, before numpy loads: OpenBLAS single-threaded (two test workers
# share two cores), and numpy's and OpenBLAS's vector loops those of generated/ (subprocesses
# inherit them, and compare their output with this process's)
from harness import numerics

numerics.before_numpy()

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import pytest  # noqa: E402

from codegen import spec  # noqa: E402
from codegen.robot import Robot, load_robot  # noqa: E402

# Robot name -> the built-in spec its load_robot arguments come from.
ROBOT_SPECS = {"planar2": "planar2-line", "planar3": "planar3-line", "ur5": "ur5-plane",
               "panda": "panda-plane"}
ROBOT_NAMES = tuple(ROBOT_SPECS)


@functools.lru_cache(maxsize=None)
def example_robot(name: str) -> Robot:
    """The Robot of a built-in spec (planar2, planar3, ur5, panda), loaded once per session.
    Callers must not mutate it (copy robot.pin_model before changing inertias)."""
    s = spec.load(ROBOT_SPECS[name])
    return load_robot(s["robot.urdf"], s["robot.locked_joints"], s["robot.frame"],
                      s["robot.offset"], s.extra.get("base_dir"))


@pytest.fixture(scope="session")
def robots() -> dict[str, Robot]:
    """name -> Robot for all of ROBOT_NAMES."""
    return {name: example_robot(name) for name in ROBOT_NAMES}


def locked_except(urdf, keep: tuple[str, ...]) -> str:
    """A TOML inline table's body locking at 0 every joint of urdf whose name does not start
    with one of keep: one arm (or leg) of a whole robot."""
    return ", ".join(f"{j} = 0.0" for j in pin.buildModelFromUrdf(str(urdf)).names[1:]
                     if not j.startswith(keep))


def relerr(a, b) -> float:
    """||a - b|| / ||b|| (Frobenius), b the oracle; absolute when b is zero."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    nb = np.linalg.norm(b)
    return float(np.linalg.norm(a - b) / (nb if nb > 0 else 1.0))


def pin_model_with(robot: Robot, theta: np.ndarray | None = None) -> pin.Model:
    """A copy of the robot's Pinocchio model with link parameters theta ((10 n,), stacked)."""
    model = pin.Model(robot.pin_model)
    if theta is not None:
        for j, th in enumerate(np.asarray(theta, dtype=float).reshape(robot.n, 10)):
            model.inertias[j + 1] = pin.Inertia.FromDynamicParameters(th)
    return model


def pin_MCG(robot: Robot, q, dq, theta=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pinocchio's M(q) (n, n), Christoffel C(q, dq) (n, n), G(q) (n,) at parameters theta
    (the URDF values if None). q, dq in our convention (angles)."""
    model = pin_model_with(robot, theta)
    data = model.createData()
    pq = robot.pin_q(np.asarray(q, dtype=float))
    M = pin.crba(model, data, pq)
    M = np.triu(M) + np.triu(M, 1).T   # crba may fill only the upper triangle
    C = pin.computeCoriolisMatrix(model, data, pq, np.asarray(dq, dtype=float)).copy()
    G = pin.computeGeneralizedGravity(model, data, pq).copy()
    return M, C, G


def pin_regressor(robot: Robot, q, dq, dqr, ddqr) -> np.ndarray:
    """(n, 10 n) Slotine-Li regressor from Pinocchio's computeJointTorqueRegressor Yp(q, v, a)
    by polarisation (Gamma_ijk symmetric in j, k): Y = Yp(q, 0, ddqr)
    + 1/2 [Yp(q, dq + dqr, 0) - Yp(q, dq, 0) - Yp(q, dqr, 0) + Yp(q, 0, 0)]."""
    model = robot.pin_model
    data = model.createData()
    pq = robot.pin_q(np.asarray(q, dtype=float))
    z = np.zeros(robot.n)
    dq, dqr, ddqr = (np.asarray(x, dtype=float) for x in (dq, dqr, ddqr))

    def Yp(v, a):
        return pin.computeJointTorqueRegressor(model, data, pq, v, a).copy()

    return Yp(z, ddqr) + 0.5 * (Yp(dq + dqr, z) - Yp(dq, z) - Yp(dqr, z) + Yp(z, z))


def random_state(rng: np.random.Generator, n: int, k: int) -> list[np.ndarray]:
    """q uniform in [-pi, pi) and k - 1 further (n,) vectors ~ N(0, 1) (velocities, ...)."""
    return [rng.uniform(-np.pi, np.pi, n)] + [rng.standard_normal(n) for _ in range(k - 1)]


def random_theta(rng: np.random.Generator, robot: Robot, spread: float = 0.5) -> np.ndarray:
    """(10 n,) the URDF parameters, each scaled by a factor in [1 - spread, 1 + spread], plus
    spread x 10% of the link's mass on every entry, so that zeros (products of inertia) move
    too. Not necessarily physical: the identities under test are linear in theta."""
    th = robot.theta.copy()
    th = th * (1.0 + spread * rng.uniform(-1.0, 1.0, th.shape))
    th += 0.1 * spread * np.abs(robot.theta[:, :1]) * rng.uniform(-1.0, 1.0, th.shape)
    return th.reshape(-1)


def status_codes(manifest: dict) -> dict[str, int]:
    """Macro suffix (OK, ERR_CONSTRAINT, ...) -> status code, from a generated manifest.json's
    "status" table (the one source of the codes: codegen.emit.manifest.STATUS)."""
    prefix = manifest["name"] + "_"
    return {v["macro"][len(prefix):]: int(code) for code, v in manifest["status"].items()}
