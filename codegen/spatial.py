"""Spatial algebra on CasADi SX, in Pinocchio's conventions so the oracle compares one to one:
motion vectors are (v, w) (linear first), force vectors are (f, n); a transform is a pair
(R, p): the child frame's orientation and origin in the parent frame.

Everything is written as products of 3-vectors rather than 6x6 matrices: SX keeps structural
zeros, and the emitted C then holds only the operations that are really needed.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

SX = ca.SX


def cross(a: SX, b: SX) -> SX:
    return ca.cross(a, b)


def skew(a: SX) -> SX:
    return ca.vertcat(ca.horzcat(0, -a[2], a[1]), ca.horzcat(a[2], 0, -a[0]),
                      ca.horzcat(-a[1], a[0], 0))


def axis_rotation(axis, angle: SX) -> SX:
    """Rodrigues: rotation by `angle` about the constant unit `axis` (numbers), as
    c 1 + s K + (1 - c) a a^T entry by entry, so that a coordinate axis gives c, +-s, 0 and 1
    exactly (the form 1 + s K + (1 - c) K^2 leaves 1 - (1 - c) on the diagonal: two operations
    and a rounding that SX does not simplify)."""
    a = np.asarray(axis, float)
    c, s = ca.cos(angle), ca.sin(angle)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    A = np.outer(a, a)
    R = ca.SX.zeros(3, 3)                        # dense, as the product it replaces
    for i in range(3):
        for j in range(3):
            if i == j and A[i, i] == 1.0:
                R[i, j] = 1.0                    # c + (1 - c): the axis itself
                continue
            e = c if i == j else 0
            if K[i, j] != 0:
                e = e + s * K[i, j]
            if A[i, j] != 0:
                e = e + (1 - c) * A[i, j]
            R[i, j] = e
    return R


# A motion or force is a pair of 3-vectors: (linear, angular).

def motion_to_parent(R: SX, p: SX, m):
    """Motion in the child frame -> parent frame (the action of the transform)."""
    v, w = m
    w0 = R @ w
    return (R @ v + cross(p, w0), w0)


def motion_to_child(R: SX, p: SX, m):
    """Motion in the parent frame -> child frame (the inverse action)."""
    v, w = m
    return (R.T @ (v - cross(p, w)), R.T @ w)


def force_to_parent(R: SX, p: SX, f):
    """Force in the child frame -> parent frame (dual action)."""
    lin, ang = f
    l0 = R @ lin
    return (l0, R @ ang + cross(p, l0))


def motion_cross_motion(a, b):
    """a x b for motions: (w_a x v_b + v_a x w_b, w_a x w_b)."""
    return (cross(a[1], b[0]) + cross(a[0], b[1]), cross(a[1], b[1]))


def motion_cross_force(a, f):
    """a x* f: (w x f, w x n + v x f)."""
    return (cross(a[1], f[0]), cross(a[1], f[1]) + cross(a[0], f[0]))


def force_crossbar(f, a):
    """The bar operator of Echeandia & Wensing: (f x-bar*) a := a x* f, linear in a."""
    return motion_cross_force(a, f)


def add(*xs):
    return (sum((x[0] for x in xs[1:]), xs[0][0]), sum((x[1] for x in xs[1:]), xs[0][1]))


def scale(c, x):
    return (c * x[0], c * x[1])


def inertia_parts(theta: SX):
    """theta = (m, mc_x, mc_y, mc_z, Ixx, Ixy, Iyy, Ixz, Iyz, Izz) -> (m, mc, I3 about origin)."""
    m, mc = theta[0], theta[1:4]
    Ixx, Ixy, Iyy, Ixz, Iyz, Izz = (theta[k] for k in range(4, 10))
    I3 = ca.vertcat(ca.horzcat(Ixx, Ixy, Ixz), ca.horzcat(Ixy, Iyy, Iyz),
                    ca.horzcat(Ixz, Iyz, Izz))
    return m, mc, I3


def inertia_times(theta: SX, m_):
    """Spatial inertia (from its 10 parameters) times a motion: (m v + w x mc, mc x v + I w)."""
    m, mc, I3 = inertia_parts(theta)
    v, w = m_
    return (m * v + cross(w, mc), cross(mc, v) + I3 @ w)


def inertia_pairing(w: tuple, a: tuple) -> SX:
    """(10,) d/dtheta of w . (I(theta) a), for motions w, a: the pairing of a motion with an
    inertia times a motion, as a row of the 10 parameters (m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz)."""
    (wv, ww), (av, aw) = w, a
    return ca.vertcat(
        ca.dot(wv, av),
        cross(wv, aw) + cross(av, ww),
        ww[0] * aw[0], ww[0] * aw[1] + ww[1] * aw[0], ww[1] * aw[1],
        ww[0] * aw[2] + ww[2] * aw[0], ww[1] * aw[2] + ww[2] * aw[1], ww[2] * aw[2])


def dot(a, b) -> SX:
    """Pairing of a motion with a force (power), or of two 6-vectors stored as pairs."""
    return ca.dot(a[0], b[0]) + ca.dot(a[1], b[1])


def vec6(x) -> SX:
    return ca.vertcat(x[0], x[1])
