"""Forward kinematics of the serial chain: joint frames, the contact point p = h(q) and its
Jacobian. Shared by the dynamics (joint transforms) and the constraint (h)."""
from __future__ import annotations

import casadi as ca
import numpy as np

from .robot import Robot
from .spatial import axis_rotation


def joint_transforms(robot: Robot, q: ca.SX) -> list:
    """For each joint i, (R, p) of its frame in the parent joint frame at configuration q
    (placement, then the joint's own motion), and the joint's motion subspace S_i as
    (linear, angular) constants in its own frame."""
    out = []
    for i in range(robot.n):
        Rp, pp = ca.DM(robot.R[i]), ca.DM(robot.p[i])
        ax = robot.axes[i]
        if robot.kinds[i] == "revolute":
            R = Rp @ axis_rotation(ax, q[i])
            p = pp
            S = (ca.DM.zeros(3), ca.DM(ax))
        else:
            R = Rp
            p = pp + Rp @ ca.DM(ax) * q[i]
            S = (ca.DM(ax), ca.DM.zeros(3))
        out.append((R, p, S))
    return out


def joint_poses(robot: Robot, q: ca.SX) -> list:
    """(R, p) of each joint frame in the base frame."""
    poses, R0, p0 = [], ca.DM.eye(3), ca.DM.zeros(3)
    for R, p, _ in joint_transforms(robot, q):
        p0 = p0 + R0 @ p
        R0 = R0 @ R
        poses.append((R0, p0))
    return poses


def contact_point(robot: Robot, q: ca.SX) -> ca.SX:
    """p = h(q): the contact point in the base frame."""
    R0, p0 = joint_poses(robot, q)[robot.contact_joint]
    return p0 + R0 @ ca.DM(robot.contact_p)


def contact_point_numeric(robot: Robot, q: np.ndarray) -> np.ndarray:
    """h(q) evaluated numerically (for spec checks and plots)."""
    qs = ca.SX.sym("q", robot.n)
    f = ca.Function("h", [qs], [contact_point(robot, qs)])
    return np.array(f(q)).reshape(-1)
