"""Spatial conventions: identities and finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import fd_stiffness, random_pose
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from old_spatial import (
    old_rotate_screw,
    old_rotate_stiffness,
    old_shift_stiffness,
    old_shift_twist,
    old_shift_wrench,
    old_symmetric_psd_part,
    old_twist_shift_matrix,
)

from safe_manip import planning
from safe_manip.environment import LineSpring, SpringEnvironment
from safe_manip.planning import qp
from safe_manip.spatial import (
    DELTA,
    apply_twist,
    pose_error,
    rotate_screw,
    rotate_stiffness,
    shift_stiffness,
    shift_twist,
    shift_wrench,
    stiffness_alpha,
    symmetric_psd_part,
    twist_shift_matrix,
    weighted_wrench_norm,
)

vec3 = arrays(float, 3, elements=st.floats(-1.0, 1.0))


@given(vec3, vec3, st.floats(-0.5, 0.5))
def test_pose_error_is_the_twist_that_reaches_the_goal(p, axis, angle):
    pose = pin.SE3(pin.exp3(np.array([0.3, -0.2, 0.1])), np.array([0.1, 0.2, 0.3]))
    goal = pin.SE3(pin.exp3(axis * angle) @ pose.rotation, pose.translation + p)
    reached = apply_twist(pose, pose_error(pose, goal))
    assert np.allclose(reached.homogeneous, goal.homogeneous, atol=1e-9)


def test_pose_error_is_zero_at_goal(rng):
    pose = random_pose(rng)
    assert np.allclose(pose_error(pose, pose), 0.0)


@given(vec3, vec3, vec3)
def test_shifted_wrench_and_twist_keep_power(force_moment_a, omega, offset):
    wrench_a = np.concatenate([force_moment_a, omega[::-1]])
    twist_b = np.concatenate([omega, force_moment_a[::-1]])
    twist_a = shift_twist(twist_b, offset)
    wrench_b = shift_wrench(wrench_a, offset)
    # Power is independent of the reference point.
    assert np.isclose(wrench_a @ twist_a, wrench_b @ twist_b, atol=1e-12)
    assert np.allclose(twist_shift_matrix(offset) @ twist_b, twist_a)
    assert np.allclose(twist_shift_matrix(offset).T @ wrench_a, wrench_b)


def test_shift_wrench_moment_about_new_point():
    f = np.array([0.0, 0.0, 10.0])
    # force at a = (1, 0, 0); moment about b = origin is a × f = (0, -10, 0)
    w_b = shift_wrench(np.concatenate([f, np.zeros(3)]), np.array([1.0, 0.0, 0.0]))
    assert np.allclose(w_b, [0, 0, 10, 0, -10, 0])


@pytest.mark.parametrize("pretension", [False, True])
def test_shift_stiffness_matches_environment_seen_from_another_point(rng, pretension):
    """K about another body point: same springs, object frame moved by `offset`."""
    springs = []
    for _ in range(3):
        anchor = rng.normal(size=3) * 0.2
        attachment = rng.normal(size=3) * 0.05
        rest = np.linalg.norm(anchor - attachment) * (0.8 if pretension else 1.0)
        springs.append((anchor, attachment, 300.0 + 100.0 * rng.random(), rest))
    env_a = SpringEnvironment([LineSpring(*s) for s in springs])
    body_offset = np.array([0.03, -0.02, 0.05])  # point b in the object frame of a
    env_b = SpringEnvironment([LineSpring(a, att - body_offset, k, r) for a, att, k, r in springs])
    pose_a = random_pose(rng)
    pose_b = pose_a * pin.SE3(np.eye(3), body_offset)
    offset = pose_a.translation - pose_b.translation  # a − b in world
    K_b = shift_stiffness(env_a.stiffness(pose_a), offset, env_a.wrench(pose_a))
    assert np.allclose(env_b.wrench(pose_b), shift_wrench(env_a.wrench(pose_a), offset))
    assert np.allclose(K_b, env_b.stiffness(pose_b), rtol=1e-9, atol=1e-9)
    assert np.allclose(K_b, fd_stiffness(env_b.wrench, pose_b), rtol=1e-6, atol=1e-5)
    if pretension:
        # The congruence alone is wrong under preload: the geometric term matters.
        assert not np.allclose(shift_stiffness(env_a.stiffness(pose_a), offset), K_b, atol=1e-3)


def test_rotate_stiffness_is_a_change_of_axes(rng):
    K = rng.normal(size=(6, 6))
    R = pin.exp3(rng.normal(size=3))
    t, w = rng.normal(size=6), K @ rng.normal(size=6)
    t = rng.normal(size=6)
    # (R K Rᵀ)(R t) = R (K t)
    assert np.allclose(rotate_stiffness(K, R) @ rotate_screw(t, R), rotate_screw(K @ t, R))
    assert np.allclose(rotate_stiffness(rotate_stiffness(K, R), R.T), K)
    del w


def test_delta_is_the_reciprocal_product():
    assert np.allclose(DELTA @ DELTA, np.eye(6))
    assert not DELTA.flags.writeable


def test_alpha_eq8_and_weighted_norm():
    K = np.diag([400.0, 400.0, 400.0, 4.0, 4.0, 4.0])
    alpha = stiffness_alpha(K)
    assert np.isclose(alpha, 0.1)  # sqrt(4 / 400) m/rad
    # A moment of 1 N·m at α = 0.1 m counts as 10 N.
    assert np.isclose(weighted_wrench_norm(np.array([0, 0, 0, 1.0, 0, 0]), alpha), 10.0)
    assert np.isclose(weighted_wrench_norm(np.array([3.0, 4.0, 0, 0, 0, 0]), alpha), 5.0)
    assert np.isnan(stiffness_alpha(np.diag([1.0, 1, 1, 0, 0, 0])))


@settings(max_examples=50)
@given(st.floats(1e-3, 1e3), st.floats(1e-3, 1e3))
def test_alpha_has_units_of_length_per_radian(k_x, k_theta):
    """Rescaling lengths by s scales α by s (unit invariance of Eq. 8)."""
    K = np.diag([k_x] * 3 + [k_theta] * 3)
    s = 1000.0  # m → mm: N/m → N/mm (÷ s), N·m/rad → N·mm/rad (× s)
    K_mm = np.diag([k_x / s] * 3 + [k_theta * s] * 3)
    assert np.isclose(stiffness_alpha(K_mm), s * stiffness_alpha(K))


# --------------------------------------------------------------------------------------------
# Pinocchio implementations against verbatim copies of the hand-written ones they replaced
# --------------------------------------------------------------------------------------------


def _screw_samples(n=400, seed=20261214):
    """Wrenches/twists, offsets, stiffnesses and rotations over six decades, fixed seed."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        scale = 10.0 ** rng.uniform(-3.0, 3.0)
        vector = rng.normal(size=6) * scale
        offset = rng.normal(size=3) * 10.0 ** rng.uniform(-3.0, 1.0)
        K = rng.normal(size=(6, 6)) * scale
        rotation = pin.exp3(rng.normal(size=3) * rng.uniform(0.0, 3.0))
        yield vector, offset, K, rotation


def test_screw_shifts_are_bitwise_the_hand_written_ones():
    for vector, offset, K, _ in _screw_samples():
        np.testing.assert_array_equal(
            shift_wrench(vector, offset), old_shift_wrench(vector, offset)
        )
        np.testing.assert_array_equal(shift_twist(vector, offset), old_shift_twist(vector, offset))
        np.testing.assert_array_equal(twist_shift_matrix(offset), old_twist_shift_matrix(offset))
        np.testing.assert_array_equal(shift_stiffness(K, offset), old_shift_stiffness(K, offset))
        np.testing.assert_array_equal(
            shift_stiffness(K, offset, vector), old_shift_stiffness(K, offset, vector)
        )


def test_rotations_match_the_hand_written_ones():
    worst = 0.0
    for vector, _, K, R in _screw_samples():
        # B K Bᵀ: the same products on the same B, bit for bit.
        np.testing.assert_array_equal(rotate_stiffness(K, R), old_rotate_stiffness(K, R))
        # R v through Eigen instead of numpy: the sums are rounded differently (< 1e-15).
        old = old_rotate_screw(vector, R)
        worst = max(worst, float(np.max(np.abs(rotate_screw(vector, R) - old)) / np.abs(old).max()))
    assert worst <= 1e-12


def test_screw_functions_accept_sequences():
    offset, wrench = [0.1, -0.2, 0.3], [1.0, 2.0, 3.0, 0.4, 0.5, 0.6]
    np.testing.assert_array_equal(shift_wrench(wrench, offset), old_shift_wrench(wrench, offset))
    np.testing.assert_array_equal(shift_twist(wrench, offset), old_shift_twist(wrench, offset))
    np.testing.assert_array_equal(twist_shift_matrix(offset), old_twist_shift_matrix(offset))
    K = np.arange(36.0).reshape(6, 6)
    np.testing.assert_array_equal(
        shift_stiffness(K, offset, wrench), old_shift_stiffness(K, offset, wrench)
    )
    R = pin.exp3(np.array([0.1, 0.2, 0.3]))
    assert np.allclose(rotate_screw(wrench, R.tolist()), old_rotate_screw(wrench, R), rtol=1e-15)


def test_shifted_results_are_fresh_arrays():
    wrench, offset = np.arange(6.0), np.array([0.1, 0.2, 0.3])
    a, b = shift_wrench(wrench, offset), shift_wrench(wrench, offset)
    a[:] = 0.0
    np.testing.assert_array_equal(b, old_shift_wrench(wrench, offset))
    np.testing.assert_array_equal(wrench, np.arange(6.0))


def test_symmetric_psd_part_is_bitwise_the_qp_one_and_the_only_one():
    rng = np.random.default_rng(20261215)
    for _ in range(300):
        K = rng.normal(size=(6, 6)) * 10.0 ** rng.uniform(-3.0, 4.0)
        np.testing.assert_array_equal(symmetric_psd_part(K), old_symmetric_psd_part(K))
    K = np.diag([3.0, -1.0, 0.0, 2.0, -5.0, 1.0])
    assert np.allclose(symmetric_psd_part(K), np.diag([3.0, 0.0, 0.0, 2.0, 0.0, 1.0]))
    assert qp.symmetric_psd_part is symmetric_psd_part
    assert planning.symmetric_psd_part is symmetric_psd_part
