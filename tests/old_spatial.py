"""Verbatim copies of the hand-written spatial algebra that Pinocchio replaced (issue 12): the
reference the equality tests of test_spatial, test_environment and test_eigenscrew compare the
new implementations with. Not part of the package."""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def old_cross3(a, b):
    a0, a1, a2 = np.asarray(a, dtype=float).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def old_shift_wrench(wrench, offset):
    w = np.asarray(wrench, dtype=float)
    return np.concatenate([w[:3], w[3:] + old_cross3(offset, w[:3])])


def old_shift_twist(twist, offset):
    t = np.asarray(twist, dtype=float)
    return np.concatenate([t[:3] + old_cross3(t[3:], offset), t[3:]])


def old_twist_shift_matrix(offset):
    X = np.eye(6)
    X[:3, 3:] = -pin.skew(np.asarray(offset, dtype=float))
    return X


def old_shift_stiffness(K, offset, wrench=None):
    X = old_twist_shift_matrix(offset)
    K_b = X.T @ np.asarray(K, dtype=float) @ X
    if wrench is not None:
        f = np.asarray(wrench, dtype=float)[:3]
        K_b[3:, 3:] -= pin.skew(f) @ pin.skew(np.asarray(offset, dtype=float))
    return K_b


def old_rotate_stiffness(K, rotation):
    B = np.zeros((6, 6))
    B[:3, :3] = rotation
    B[3:, 3:] = rotation
    return B @ np.asarray(K, dtype=float) @ B.T


def old_rotate_screw(vector, rotation):
    v = np.asarray(vector, dtype=float)
    return np.concatenate([rotation @ v[:3], rotation @ v[3:]])


def old_symmetric_psd_part(K):  # safe_manip.planning.qp before it re-exported spatial's
    sym = 0.5 * (K + K.T)
    values, vectors = np.linalg.eigh(sym)
    return (vectors * np.maximum(values, 0.0)) @ vectors.T  # = np.clip(values, 0, None)
