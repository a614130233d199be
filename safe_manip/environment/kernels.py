"""Compiled evaluation of a :class:`~safe_manip.environment.SpringEnvironment` (numba).

The closed loop evaluates the environment once per tick. Through the readable elements
(:meth:`Element.state <safe_manip.environment.Element.state>`, one :class:`ElementState` per
element, each carried to the gripper point by Pinocchio's screw shift) that is ~50 Python
calls on 3-vectors and 6 × 6 matrices per element; here the shipped element kinds — line
springs, bushings, membranes, and any of them limited to a half-space or a box — are packed
into arrays once (:func:`pack`) and evaluated by one compiled call that returns the summed
wrench and stiffness, each element's energy and force magnitude:

- :func:`environment_state` — at an object pose in the task frame (what
  :meth:`SpringEnvironment.wrench_and_stiffness` and friends use);
- :func:`loop_state` — at a gripper pose in world: the pose in the task frame, then the
  environment there, the wrench and stiffness turned into world axes (the loop's tick).

Same formulas as the elements (:mod:`safe_manip.environment.elements`), which stay the
reference and the only path for user-defined elements; ``tests/test_environment_kernels.py``
checks every kind against them (<= 1e-12 relative) on random poses. The order of floating-point
operations differs from numpy's BLAS products (fused multiply-adds), so results agree with the
readable path to rounding (~1e-16 relative), not bit for bit.

Packed layout (every array C-contiguous float64 unless said):

- ``springs`` (n_s, 8): anchor (3) [m] task frame, attachment (3) [m] object frame, k [N/m],
  rest length [m] — the line springs and the membranes' ring springs;
- ``bushings`` (n_b, 30): anchor rotation (9, row-major) and translation (3) [m] in the task
  frame, attachment rotation (9) and translation (3) in the object frame, k_translation (3)
  [N/m], k_rotation (3) [N·m/rad];
- ``elements`` (n, 4) int64: kind (:data:`LINE_SPRING`, :data:`BUSHING`, :data:`MEMBRANE`),
  first row in ``springs``/``bushings``, number of rows, region row (−1: everywhere);
- ``flat_energy`` (n,): the energy a membrane measures from [J] (0 for the others);
- ``regions`` (n_r, 7): kind (0 half-space: point (3), normal (3); 1 box: lower (3),
  upper (3)) [m].
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = [
    "BUSHING",
    "LINE_SPRING",
    "MEMBRANE",
    "PackedEnvironment",
    "environment_state",
    "loop_state",
]

LINE_SPRING = 0
BUSHING = 1
MEMBRANE = 2

HALF_SPACE = 0
BOX = 1


class PackedEnvironment(NamedTuple):
    """An environment's parameters as the kernels take them (module docstring)."""

    springs: np.ndarray  # (n_s, 8)
    bushings: np.ndarray  # (n_b, 30)
    elements: np.ndarray  # (n, 4) int64
    flat_energy: np.ndarray  # (n,) [J]
    regions: np.ndarray  # (n_r, 7)


@njit(cache=True)
def _shift_into(
    offset: np.ndarray,
    w_att: np.ndarray,
    K_att: np.ndarray,
    wrench: np.ndarray,
    stiffness: np.ndarray,
) -> None:
    """Add a wrench and stiffness about the attachment point, carried to the gripper point, to
    ``wrench`` (6,) and ``stiffness`` (6, 6) (:func:`~safe_manip.spatial.shift_wrench`,
    :func:`~safe_manip.spatial.shift_stiffness` with the preload term).

    ``offset`` is attachment − gripper (3,) [m]. With S = [offset]× and K = [[A, B], [C, D]]:
    K_g = [[A, B − A S], [S A + C, S B + D − (S A + C) S − [f]× S].
    """
    o0, o1, o2 = offset[0], offset[1], offset[2]
    S = np.zeros((3, 3))
    S[0, 1] = -o2
    S[0, 2] = o1
    S[1, 0] = o2
    S[1, 2] = -o0
    S[2, 0] = -o1
    S[2, 1] = o0
    f0, f1, f2 = w_att[0], w_att[1], w_att[2]
    F = np.zeros((3, 3))
    F[0, 1] = -f2
    F[0, 2] = f1
    F[1, 0] = f2
    F[1, 2] = -f0
    F[2, 0] = -f1
    F[2, 1] = f0
    wrench[0] += f0
    wrench[1] += f1
    wrench[2] += f2
    wrench[3] += w_att[3] + (o1 * f2 - o2 * f1)
    wrench[4] += w_att[4] + (o2 * f0 - o0 * f2)
    wrench[5] += w_att[5] + (o0 * f1 - o1 * f0)
    # C' = S A + C (the lower-left block after the left factor)
    lower = np.empty((3, 3))
    upper_right = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            sa = S[i, 0] * K_att[0, j] + S[i, 1] * K_att[1, j] + S[i, 2] * K_att[2, j]
            lower[i, j] = sa + K_att[3 + i, j]
    for i in range(3):
        for j in range(3):
            a_s = K_att[i, 0] * S[0, j] + K_att[i, 1] * S[1, j] + K_att[i, 2] * S[2, j]
            upper_right[i, j] = K_att[i, 3 + j] - a_s
    for i in range(3):
        for j in range(3):
            stiffness[i, j] += K_att[i, j]
            stiffness[i, 3 + j] += upper_right[i, j]
            stiffness[3 + i, j] += lower[i, j]
            sb = S[i, 0] * K_att[0, 3 + j] + S[i, 1] * K_att[1, 3 + j] + S[i, 2] * K_att[2, 3 + j]
            cs = lower[i, 0] * S[0, j] + lower[i, 1] * S[1, j] + lower[i, 2] * S[2, j]
            fs = F[i, 0] * S[0, j] + F[i, 1] * S[1, j] + F[i, 2] * S[2, j]
            stiffness[3 + i, 3 + j] += ((sb + K_att[3 + i, 3 + j]) - cs) - fs


@njit(cache=True)
def _spring_at_attachment(
    row: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    offset: np.ndarray,
    w_att: np.ndarray,
    K_att: np.ndarray,
) -> float:
    """One line spring at its attachment point (``LineSpring``'s physics): writes the offset
    attachment − gripper (3,), the pure force [f; 0] (6,) and [[K_d, 0], [0, 0]] (6, 6);
    returns the energy [J]."""
    k = row[6]
    rest = row[7]
    d = np.empty(3)
    for i in range(3):
        lever = row[3] * rotation[i, 0] + row[4] * rotation[i, 1] + row[5] * rotation[i, 2]
        x = translation[i] + lever
        offset[i] = x - translation[i]
        d[i] = row[i] - x
    length = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if length < 1e-12:  # only with rest_length == 0: no direction
        u = np.zeros(3)
        ratio = 1.0
    else:
        u = d / length
        ratio = 1.0 - rest / length
    kr = k * ratio
    w_att[:] = 0.0
    K_att[:, :] = 0.0
    for i in range(3):
        w_att[i] = kr * d[i]
        for j in range(3):
            uu = u[i] * u[j]
            eye = 1.0 if i == j else 0.0
            K_att[i, j] = k * (uu + ratio * (eye - uu))
    return 0.5 * k * (length - rest) ** 2


@njit(cache=True)
def _bushing_into(
    row: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    wrench: np.ndarray,
    stiffness: np.ndarray,
) -> tuple[float, float]:
    """Add one bushing (``Bushing.state``) to ``wrench``, ``stiffness``; (energy, force)."""
    Ra = row[0:9].reshape((3, 3))
    pa = row[9:12]
    Rt = row[12:21].reshape((3, 3))
    pt = row[21:24]
    kt = row[24:27]
    kr = row[27:30]
    offset = rotation @ pt.copy()  # the lever, attachment − gripper
    e_p = np.empty(3)
    for i in range(3):
        e_p[i] = (
            Ra[0, i] * (translation[0] + offset[0] - pa[0])
            + Ra[1, i] * (translation[1] + offset[1] - pa[1])
            + Ra[2, i] * (translation[2] + offset[2] - pa[2])
        )
    R_rel = (Ra.T @ rotation) @ Rt
    e_r = np.empty(3)
    e_r[0] = 0.5 * (R_rel[2, 1] - R_rel[1, 2])
    e_r[1] = 0.5 * (R_rel[0, 2] - R_rel[2, 0])
    e_r[2] = 0.5 * (R_rel[1, 0] - R_rel[0, 1])
    trace = R_rel[0, 0] + R_rel[1, 1] + R_rel[2, 2]
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = 0.5 * ((trace if i == j else 0.0) - R_rel[i, j])
    torque = kr * e_r
    w_anchor = np.empty(6)
    for i in range(3):
        w_anchor[i] = -(kt[i] * e_p[i])
        w_anchor[3 + i] = -(M[0, i] * torque[0] + M[1, i] * torque[1] + M[2, i] * torque[2])
    T = np.zeros((3, 3))  # [torque]×
    T[0, 1] = -torque[2]
    T[0, 2] = torque[1]
    T[1, 0] = torque[2]
    T[1, 2] = -torque[0]
    T[2, 0] = -torque[1]
    T[2, 1] = torque[0]
    K_rr = (M.T * kr) @ M - np.outer(torque, e_r) - 0.5 * (R_rel.T @ T)
    # The anchor's axes → task axes: w = [Ra f; Ra m], K = diag(Ra, Ra) K diag(Ra, Ra)ᵀ.
    w_att = np.empty(6)
    w_att[0:3] = Ra @ w_anchor[0:3].copy()
    w_att[3:6] = Ra @ w_anchor[3:6].copy()
    K_att = np.zeros((6, 6))
    K_att[0:3, 0:3] = (Ra * kt) @ Ra.T
    K_att[3:6, 3:6] = (Ra @ K_rr) @ Ra.T
    _shift_into(offset, w_att, K_att, wrench, stiffness)
    energy = 0.5 * (
        (e_p[0] * kt[0] * e_p[0] + e_p[1] * kt[1] * e_p[1] + e_p[2] * kt[2] * e_p[2])
        + (e_r[0] * kr[0] * e_r[0] + e_r[1] * kr[1] * e_r[1] + e_r[2] * kr[2] * e_r[2])
    )
    force = math.sqrt(w_att[0] * w_att[0] + w_att[1] * w_att[1] + w_att[2] * w_att[2])
    return energy, force


@njit(cache=True)
def _inside(region: np.ndarray, translation: np.ndarray) -> bool:
    """Whether the gripper point is in the region (``HalfSpace.contains``, ``Box.contains``)."""
    if region[0] == HALF_SPACE:
        side = 0.0
        for i in range(3):
            side += (translation[i] - region[1 + i]) * region[4 + i]
        return side >= 0.0
    for i in range(3):  # noqa: SIM110 - a generator in all() does not compile in numba
        if not (region[1 + i] <= translation[i] <= region[4 + i]):
            return False
    return True


@njit(cache=True)
def _evaluate(
    rotation: np.ndarray,
    translation: np.ndarray,
    springs: np.ndarray,
    bushings: np.ndarray,
    elements: np.ndarray,
    flat_energy: np.ndarray,
    regions: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n = elements.shape[0]
    wrench = np.zeros(6)
    stiffness = np.zeros((6, 6))
    energy = np.zeros(n)
    force = np.zeros(n)
    offset = np.empty(3)
    w_att = np.empty(6)
    K_att = np.empty((6, 6))
    for e in range(n):
        kind, first, count, region = elements[e, 0], elements[e, 1], elements[e, 2], elements[e, 3]
        if region >= 0 and not _inside(regions[region], translation):
            continue
        if kind == LINE_SPRING:
            energy[e] = _spring_at_attachment(
                springs[first], rotation, translation, offset, w_att, K_att
            )
            force[e] = math.sqrt(w_att[0] * w_att[0] + w_att[1] * w_att[1] + w_att[2] * w_att[2])
            _shift_into(offset, w_att, K_att, wrench, stiffness)
        elif kind == BUSHING:
            energy[e], force[e] = _bushing_into(
                bushings[first], rotation, translation, wrench, stiffness
            )
        else:  # MEMBRANE: its ring springs meet at the contact point (unless moved since)
            w_sum = np.zeros(6)
            K_sum = np.zeros((6, 6))
            offsets = np.empty((count, 3))
            w_rows = np.empty((count, 6))
            K_rows = np.empty((count, 6, 6))
            total = -flat_energy[e]
            meet = True
            for s in range(count):
                total += _spring_at_attachment(
                    springs[first + s], rotation, translation, offset, w_att, K_att
                )
                offsets[s] = offset
                w_rows[s] = w_att
                K_rows[s] = K_att
                w_sum += w_att
                K_sum += K_att
                for i in range(3):
                    meet = meet and offset[i] == offsets[0, i]
            w_element = np.zeros(6)
            K_element = np.zeros((6, 6))
            if meet:
                _shift_into(offsets[0], w_sum, K_sum, w_element, K_element)
            else:
                for s in range(count):
                    _shift_into(offsets[s], w_rows[s], K_rows[s], w_element, K_element)
            wrench += w_element
            stiffness += K_element
            energy[e] = total
            force[e] = math.sqrt(
                w_element[0] * w_element[0]
                + w_element[1] * w_element[1]
                + w_element[2] * w_element[2]
            )
    return wrench, stiffness, energy, force


@njit(cache=True)
def environment_state(
    rotation: np.ndarray,
    translation: np.ndarray,
    springs: np.ndarray,
    bushings: np.ndarray,
    elements: np.ndarray,
    flat_energy: np.ndarray,
    regions: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The environment at the object pose (``rotation`` (3, 3), ``translation`` (3,) [m], task
    frame): (wrench (6,) [N, N·m], K (6, 6), energy (n,) [J], force (n,) [N]), the wrench and
    K summed over the elements, about the gripper point in task-frame axes."""
    return _evaluate(
        np.ascontiguousarray(rotation),
        np.ascontiguousarray(translation),
        springs,
        bushings,
        elements,
        flat_energy,
        regions,
    )


@njit(cache=True)
def loop_state(
    rotation_world: np.ndarray,
    translation_world: np.ndarray,
    frame_rotation: np.ndarray,
    frame_translation: np.ndarray,
    springs: np.ndarray,
    bushings: np.ndarray,
    elements: np.ndarray,
    flat_energy: np.ndarray,
    regions: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """One tick's environment from the gripper pose in world.

    Args:
        rotation_world, translation_world: gripper pose in world (3, 3), (3,) [m].
        frame_rotation, frame_translation: the task frame in world (3, 3), (3,) [m].
        springs, bushings, elements, flat_energy, regions: the packed environment.

    Returns:
        (rotation_task (3, 3), translation_task (3,) [m]: the pose in the task frame,
        ``task_frame.actInv(pose)``; wrench (6,) [N, N·m] and K (6, 6) in world axes about the
        gripper point; energy (n,) [J]; force (n,) [N]; whether the pose was finite — if not,
        nothing else is meaningful).
    """
    finite = True
    for i in range(3):
        finite = finite and math.isfinite(translation_world[i])
        for j in range(3):
            finite = finite and math.isfinite(rotation_world[i, j])
    R_f = frame_rotation
    rotation = np.empty((3, 3))
    translation = np.empty(3)
    for i in range(3):
        for j in range(3):
            rotation[i, j] = (
                R_f[0, i] * rotation_world[0, j]
                + R_f[1, i] * rotation_world[1, j]
                + R_f[2, i] * rotation_world[2, j]
            )
        translation[i] = (
            R_f[0, i] * (translation_world[0] - frame_translation[0])
            + R_f[1, i] * (translation_world[1] - frame_translation[1])
            + R_f[2, i] * (translation_world[2] - frame_translation[2])
        )
    wrench, K, energy, force = _evaluate(
        rotation, translation, springs, bushings, elements, flat_energy, regions
    )
    # Task axes → world axes: w = [R f; R m], K = diag(R, R) K diag(R, R)ᵀ.
    R_c = np.ascontiguousarray(R_f)
    wrench_world = np.empty(6)
    wrench_world[0:3] = R_c @ wrench[0:3].copy()
    wrench_world[3:6] = R_c @ wrench[3:6].copy()
    K_world = np.empty((6, 6))
    for a in range(2):
        for b in range(2):
            block = np.ascontiguousarray(K[3 * a : 3 * a + 3, 3 * b : 3 * b + 3])
            K_world[3 * a : 3 * a + 3, 3 * b : 3 * b + 3] = (R_c @ block) @ R_c.T
    return rotation, translation, wrench_world, K_world, energy, force, finite
