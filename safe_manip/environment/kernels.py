"""Compiled evaluation of a :class:`~safe_manip.environment.SpringEnvironment` (numba).

The closed loop evaluates the environment once per tick. Through the readable elements
(:meth:`Element.state <safe_manip.environment.Element.state>`, one :class:`ElementState` per
element, each carried to the gripper point by Pinocchio's screw shift) that is ~50 Python
calls on 3-vectors and 6 × 6 matrices per element; here the shipped element kinds — line
springs, bushings, membranes, and any of them limited to a half-space or a box — are packed
into arrays once (:func:`~safe_manip.environment.spring_environment.pack`, cached by
:meth:`SpringEnvironment.packed`) and evaluated by one compiled call that returns the summed
wrench and stiffness, each element's energy and force magnitude:

- :func:`environment_state` — at an object pose in the task frame (what
  :meth:`SpringEnvironment.evaluate`, ``wrench_and_stiffness`` and friends use);
- :func:`loop_state_into` (:func:`loop_state` returns the row) — at a gripper pose in world:
  the pose in the task frame, then the environment there, the wrench and stiffness turned into
  world axes, all in one row of numbers (the loop's tick).

Same formulas as the elements (:mod:`safe_manip.environment.elements`), which stay the
reference and the only path for user-defined elements; ``tests/test_environment_kernels.py``
checks every kind against them (<= 1e-12 relative) on random poses. The order of floating-point
operations differs from numpy's BLAS products (fused multiply-adds), so results agree with the
readable path to rounding (~1e-16 relative), not bit for bit.

Packed layout (:class:`PackedEnvironment`): ``params`` (m,) float64 holds every element's
numbers, ``layout`` (n, 4) int64 says where — per element its kind (:data:`LINE_SPRING`,
:data:`BUSHING`, :data:`MEMBRANE`), the offset of its numbers in ``params``, its number of
ring springs (membranes; 1 otherwise) and the offset of its region (−1: everywhere):

- a line spring: anchor (3) [m] task frame, attachment (3) [m] object frame, k [N/m], rest
  length [m] (8 numbers);
- a bushing: anchor rotation (9, row-major) and translation (3) [m] in the task frame,
  attachment rotation (9) and translation (3) in the object frame, k_translation (3) [N/m],
  k_rotation (3) [N·m/rad] (30 numbers);
- a membrane: the energy it measures from [J] (its flat sheet), then its ring springs (8 each);
- a region: kind (0 half-space: point (3), normal (3); 1 box: lower (3), upper (3)) [m].

The loop's row (:func:`loop_state`, :func:`row_layout`): the world and task-frame transforms
(16 each, row-major), the true wrench (6) and K (36, row-major) in world axes, the elements'
energies (n) and forces (n), and 1.0 if the pose was finite (0.0 if not).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = [
    "BUSHING",
    "LINE_SPRING",
    "MEMBRANE",
    "PackedEnvironment",
    "RowLayout",
    "environment_state",
    "loop_state",
    "loop_state_into",
    "row_layout",
]

LINE_SPRING = 0
BUSHING = 1
MEMBRANE = 2

HALF_SPACE = 0
BOX = 1


SPRING_SIZE = 8
BUSHING_SIZE = 30
REGION_SIZE = 7


class PackedEnvironment(NamedTuple):
    """An environment's parameters as the kernels take them (module docstring)."""

    params: np.ndarray  # (m,)
    layout: np.ndarray  # (n, 4) int64


class RowLayout(NamedTuple):
    """Where the parts of :func:`loop_state`'s row are, for ``n`` elements."""

    transform_world: slice  # (16,) → (4, 4)
    transform_task: slice  # (16,) → (4, 4)
    wrench: slice  # (6,) [N, N·m], world axes
    stiffness: slice  # (36,) → (6, 6), world axes
    energy: slice  # (n,) [J]
    force: slice  # (n,) [N]
    finite: int  # 1.0 if the pose was finite
    size: int


@functools.lru_cache(maxsize=64)
def row_layout(n: int) -> RowLayout:
    """The layout of :func:`loop_state`'s row for ``n`` elements."""
    return RowLayout(
        slice(0, 16),
        slice(16, 32),
        slice(32, 38),
        slice(38, 74),
        slice(74, 74 + n),
        slice(74 + n, 74 + 2 * n),
        74 + 2 * n,
        75 + 2 * n,
    )


@njit(cache=True)
def _mul3(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A B for 3 × 3 matrices (``out`` distinct from both)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _mul3_bt(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A Bᵀ for 3 × 3 matrices (``out`` distinct from both)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[j, 0] + A[i, 1] * B[j, 1] + A[i, 2] * B[j, 2]


@njit(cache=True)
def _shift_into(
    offset: np.ndarray,
    w_att: np.ndarray,
    K_att: np.ndarray,
    wrench: np.ndarray,
    stiffness: np.ndarray,
    work: np.ndarray,
) -> None:
    """Add a wrench and stiffness about the attachment point, carried to the gripper point, to
    ``wrench`` (6,) and ``stiffness`` (6, 6) (:func:`~safe_manip.spatial.shift_wrench`,
    :func:`~safe_manip.spatial.shift_stiffness` with the preload term).

    ``offset`` is attachment − gripper (3,) [m]; ``work`` is scratch (3, 3). With S = [offset]×
    and K = [[A, B], [C, D]]:
    K_g = [[A, B − A S], [S A + C, S B + D − (S A + C) S − [f]× S]].
    """
    o0, o1, o2 = offset[0], offset[1], offset[2]
    f0, f1, f2 = w_att[0], w_att[1], w_att[2]
    wrench[0] += f0
    wrench[1] += f1
    wrench[2] += f2
    wrench[3] += w_att[3] + (o1 * f2 - o2 * f1)
    wrench[4] += w_att[4] + (o2 * f0 - o0 * f2)
    wrench[5] += w_att[5] + (o0 * f1 - o1 * f0)
    # Row i of [v]× is (v × e_i)ᵀ...; written out: S = [[0, −o2, o1], [o2, 0, −o0], [−o1, o0, 0]].
    lower = work  # S A + C
    for j in range(3):
        a0, a1, a2 = K_att[0, j], K_att[1, j], K_att[2, j]
        lower[0, j] = (o1 * a2 - o2 * a1) + K_att[3, j]
        lower[1, j] = (o2 * a0 - o0 * a2) + K_att[4, j]
        lower[2, j] = (o0 * a1 - o1 * a0) + K_att[5, j]
    for i in range(3):
        # A S, row i: (a_i1 o2 − a_i2 o1, a_i2 o0 − a_i0 o2, a_i0 o1 − a_i1 o0)
        a0, a1, a2 = K_att[i, 0], K_att[i, 1], K_att[i, 2]
        stiffness[i, 0] += a0
        stiffness[i, 1] += a1
        stiffness[i, 2] += a2
        stiffness[i, 3] += K_att[i, 3] - (a1 * o2 - a2 * o1)
        stiffness[i, 4] += K_att[i, 4] - (a2 * o0 - a0 * o2)
        stiffness[i, 5] += K_att[i, 5] - (a0 * o1 - a1 * o0)
        c0, c1, c2 = lower[i, 0], lower[i, 1], lower[i, 2]
        stiffness[3 + i, 0] += c0
        stiffness[3 + i, 1] += c1
        stiffness[3 + i, 2] += c2
        # (S B)[i, j] + D[i, j] − (C' S)[i, j] − ([f]× S)[i, j]
        if i == 0:
            s0, s1, s2 = 0.0, -o2, o1
            g0, g1, g2 = 0.0, -f2, f1
        elif i == 1:
            s0, s1, s2 = o2, 0.0, -o0
            g0, g1, g2 = f2, 0.0, -f0
        else:
            s0, s1, s2 = -o1, o0, 0.0
            g0, g1, g2 = -f1, f0, 0.0
        cs = (c1 * o2 - c2 * o1, c2 * o0 - c0 * o2, c0 * o1 - c1 * o0)
        fs = (g1 * o2 - g2 * o1, g2 * o0 - g0 * o2, g0 * o1 - g1 * o0)
        for j in range(3):
            sb = s0 * K_att[0, 3 + j] + s1 * K_att[1, 3 + j] + s2 * K_att[2, 3 + j]
            stiffness[3 + i, 3 + j] += ((sb + K_att[3 + i, 3 + j]) - cs[j]) - fs[j]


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
    d0 = d1 = d2 = 0.0
    for i in range(3):
        lever = row[3] * rotation[i, 0] + row[4] * rotation[i, 1] + row[5] * rotation[i, 2]
        x = translation[i] + lever
        offset[i] = x - translation[i]
        if i == 0:
            d0 = row[0] - x
        elif i == 1:
            d1 = row[1] - x
        else:
            d2 = row[2] - x
    length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if length < 1e-12:  # only with rest_length == 0: no direction
        u = (0.0, 0.0, 0.0)
        ratio = 1.0
    else:
        u = (d0 / length, d1 / length, d2 / length)
        ratio = 1.0 - rest / length
    kr = k * ratio
    w_att[0] = kr * d0
    w_att[1] = kr * d1
    w_att[2] = kr * d2
    w_att[3] = w_att[4] = w_att[5] = 0.0
    K_att[:, :] = 0.0
    for i in range(3):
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
    w_att: np.ndarray,
    K_att: np.ndarray,
    work: np.ndarray,
) -> tuple[float, float]:
    """Add one bushing (``Bushing.state``) to ``wrench``, ``stiffness``; (energy, force).

    ``w_att`` (6,), ``K_att`` (6, 6), ``work`` (3, 3) are scratch.
    """
    Ra = row[0:9].reshape((3, 3))
    pa = row[9:12]
    Rt = row[12:21].reshape((3, 3))
    pt = row[21:24]
    kt = row[24:27]
    kr = row[27:30]
    offset = np.empty(3)  # the lever, attachment − gripper
    for i in range(3):
        offset[i] = rotation[i, 0] * pt[0] + rotation[i, 1] * pt[1] + rotation[i, 2] * pt[2]
    e_p = np.empty(3)
    for i in range(3):
        e_p[i] = (
            Ra[0, i] * (translation[0] + offset[0] - pa[0])
            + Ra[1, i] * (translation[1] + offset[1] - pa[1])
            + Ra[2, i] * (translation[2] + offset[2] - pa[2])
        )
    RaT_R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            RaT_R[i, j] = (
                Ra[0, i] * rotation[0, j] + Ra[1, i] * rotation[1, j] + Ra[2, i] * rotation[2, j]
            )
    R_rel = np.empty((3, 3))
    _mul3(RaT_R, Rt, R_rel)
    e_r = np.empty(3)
    e_r[0] = 0.5 * (R_rel[2, 1] - R_rel[1, 2])
    e_r[1] = 0.5 * (R_rel[0, 2] - R_rel[2, 0])
    e_r[2] = 0.5 * (R_rel[1, 0] - R_rel[0, 1])
    trace = R_rel[0, 0] + R_rel[1, 1] + R_rel[2, 2]
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = 0.5 * ((trace if i == j else 0.0) - R_rel[i, j])
    torque = np.empty(3)
    for i in range(3):
        torque[i] = kr[i] * e_r[i]
    # K_rr = Mᵀ Kr M − torque e_rᵀ − ½ R_relᵀ [torque]×, in anchor axes.
    K_rr = np.empty((3, 3))
    t0, t1, t2 = torque[0], torque[1], torque[2]
    for i in range(3):
        # Row i of R_relᵀ [t]×: (r × ...) with r = column i of R_rel.
        r0, r1, r2 = R_rel[0, i], R_rel[1, i], R_rel[2, i]
        rt = (r1 * t2 - r2 * t1, r2 * t0 - r0 * t2, r0 * t1 - r1 * t0)
        for j in range(3):
            mkm = M[0, i] * kr[0] * M[0, j] + M[1, i] * kr[1] * M[1, j] + M[2, i] * kr[2] * M[2, j]
            K_rr[i, j] = (mkm - torque[i] * e_r[j]) - 0.5 * rt[j]
    # The anchor's axes → task axes: w = [Ra f; Ra m], K = diag(Ra, Ra) K diag(Ra, Ra)ᵀ.
    for i in range(3):
        f_i = 0.0
        m_i = 0.0
        for j in range(3):
            f_i += Ra[i, j] * -(kt[j] * e_p[j])
            m_i += Ra[i, j] * -(M[0, j] * torque[0] + M[1, j] * torque[1] + M[2, j] * torque[2])
        w_att[i] = f_i
        w_att[3 + i] = m_i
    K_att[:, :] = 0.0
    for i in range(3):
        for j in range(3):
            K_att[i, j] = (
                Ra[i, 0] * kt[0] * Ra[j, 0]
                + Ra[i, 1] * kt[1] * Ra[j, 1]
                + Ra[i, 2] * kt[2] * Ra[j, 2]
            )
    _mul3(Ra, K_rr, work)
    rotated = np.empty((3, 3))
    _mul3_bt(work, Ra, rotated)
    K_att[3:6, 3:6] = rotated
    _shift_into(offset, w_att, K_att, wrench, stiffness, work)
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
    params: np.ndarray,
    layout: np.ndarray,
    wrench: np.ndarray,
    stiffness: np.ndarray,
    energy: np.ndarray,
    force: np.ndarray,
) -> None:
    """The environment at the object pose into ``wrench`` (6,) and ``stiffness`` (6, 6)
    (summed, zero on entry) and ``energy``, ``force`` (n,) (zero on entry)."""
    offset = np.empty(3)
    w_att = np.empty(6)
    K_att = np.empty((6, 6))
    work = np.empty((3, 3))
    for e in range(layout.shape[0]):
        kind, first, count, region = layout[e, 0], layout[e, 1], layout[e, 2], layout[e, 3]
        if region >= 0 and not _inside(params[region : region + REGION_SIZE], translation):
            continue
        if kind == LINE_SPRING:
            energy[e] = _spring_at_attachment(
                params[first : first + SPRING_SIZE], rotation, translation, offset, w_att, K_att
            )
            force[e] = math.sqrt(w_att[0] * w_att[0] + w_att[1] * w_att[1] + w_att[2] * w_att[2])
            _shift_into(offset, w_att, K_att, wrench, stiffness, work)
        elif kind == BUSHING:
            energy[e], force[e] = _bushing_into(
                params[first : first + BUSHING_SIZE],
                rotation,
                translation,
                wrench,
                stiffness,
                w_att,
                K_att,
                work,
            )
        else:  # MEMBRANE: its ring springs meet at the contact point (unless moved since)
            w_sum = np.zeros(6)
            K_sum = np.zeros((6, 6))
            offsets = np.empty((count, 3))
            w_rows = np.empty((count, 6))
            K_rows = np.empty((count, 6, 6))
            total = -params[first]
            meet = True
            for s in range(count):
                start = first + 1 + SPRING_SIZE * s
                total += _spring_at_attachment(
                    params[start : start + SPRING_SIZE], rotation, translation, offset, w_att, K_att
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
                _shift_into(offsets[0], w_sum, K_sum, w_element, K_element, work)
            else:
                for s in range(count):
                    _shift_into(offsets[s], w_rows[s], K_rows[s], w_element, K_element, work)
            wrench += w_element
            stiffness += K_element
            energy[e] = total
            force[e] = math.sqrt(
                w_element[0] * w_element[0]
                + w_element[1] * w_element[1]
                + w_element[2] * w_element[2]
            )


@njit(cache=True)
def environment_state(
    rotation: np.ndarray, translation: np.ndarray, params: np.ndarray, layout: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The environment at the object pose (``rotation`` (3, 3), ``translation`` (3,) [m], task
    frame): (wrench (6,) [N, N·m], K (6, 6), energy (n,) [J], force (n,) [N]), the wrench and
    K summed over the elements, about the gripper point in task-frame axes."""
    n = layout.shape[0]
    wrench = np.zeros(6)
    stiffness = np.zeros((6, 6))
    energy = np.zeros(n)
    force = np.zeros(n)
    _evaluate(
        np.ascontiguousarray(rotation),
        np.ascontiguousarray(translation),
        params,
        layout,
        wrench,
        stiffness,
        energy,
        force,
    )
    return wrench, stiffness, energy, force


@njit(cache=True)
def loop_state(
    transform_world: np.ndarray, frame: np.ndarray, params: np.ndarray, layout: np.ndarray
) -> np.ndarray:
    """One tick's environment from the gripper pose in world, as one row.

    Args:
        transform_world: gripper pose in world, homogeneous (4, 4) [m].
        frame: the task frame in world, homogeneous (4, 4) [m].
        params, layout: the packed environment (:class:`PackedEnvironment`).

    Returns:
        The row (:func:`row_layout`): ``transform_world``; the pose in the task frame,
        ``task_frame.actInv(pose)``; the wrench (6,) [N, N·m] and K (6, 6) in world axes about
        the gripper point; each element's energy [J] and force [N]; 1.0 if the pose was finite
        (if not, nothing else is meaningful).
    """
    row = np.zeros(75 + 2 * layout.shape[0])
    loop_state_into(transform_world, frame, params, layout, row)
    return row


@njit(cache=True)
def loop_state_into(
    transform_world: np.ndarray,
    frame: np.ndarray,
    params: np.ndarray,
    layout: np.ndarray,
    row: np.ndarray,
) -> None:
    """:func:`loop_state` into ``row``, zeros of :func:`row_layout`'s size on entry (the loop
    hands a fresh row: returning an array from compiled code costs more than filling one)."""
    n = layout.shape[0]
    finite = True
    for i in range(4):
        for j in range(4):
            value = transform_world[i, j]
            row[4 * i + j] = value
            finite = finite and math.isfinite(value)
    rotation_world = transform_world[0:3, 0:3]
    translation_world = transform_world[0:3, 3]
    R_f = frame[0:3, 0:3]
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
            R_f[0, i] * (translation_world[0] - frame[0, 3])
            + R_f[1, i] * (translation_world[1] - frame[1, 3])
            + R_f[2, i] * (translation_world[2] - frame[2, 3])
        )
    for i in range(3):
        for j in range(3):
            row[16 + 4 * i + j] = rotation[i, j]
        row[16 + 4 * i + 3] = translation[i]
    row[31] = 1.0
    wrench = np.zeros(6)
    K = np.zeros((6, 6))
    _evaluate(
        rotation, translation, params, layout, wrench, K, row[74 : 74 + n], row[74 + n : 74 + 2 * n]
    )
    # Task axes → world axes: w = [R f; R m], K = diag(R, R) K diag(R, R)ᵀ.
    for i in range(3):
        row[32 + i] = R_f[i, 0] * wrench[0] + R_f[i, 1] * wrench[1] + R_f[i, 2] * wrench[2]
        row[35 + i] = R_f[i, 0] * wrench[3] + R_f[i, 1] * wrench[4] + R_f[i, 2] * wrench[5]
    block = np.empty((3, 3))
    left = np.empty((3, 3))
    out = np.empty((3, 3))
    for a in range(2):
        for b in range(2):
            for i in range(3):
                for j in range(3):
                    block[i, j] = K[3 * a + i, 3 * b + j]
            _mul3(R_f, block, left)
            _mul3_bt(left, R_f, out)
            for i in range(3):
                for j in range(3):
                    row[38 + 6 * (3 * a + i) + 3 * b + j] = out[i, j]
    row[74 + 2 * n] = 1.0 if finite else 0.0
