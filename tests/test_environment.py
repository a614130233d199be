"""Spring environment: stiffness by finite differences, energy consistency, symmetry."""

from __future__ import annotations

import glob
import pathlib
import re

import numpy as np
import pinocchio as pin
import pytest
from conftest import fd_gradient, fd_stiffness, random_pose
from hypothesis import given, settings
from hypothesis import strategies as st
from old_spatial import old_shift_stiffness, old_shift_wrench

from safe_manip.environment import (
    Box,
    Bushing,
    HalfSpace,
    LineSpring,
    Membrane,
    RegionLimited,
    SpringEnvironment,
)
from safe_manip.environment.elements import line_spring_states
from safe_manip.exceptions import InvalidArgumentError, SafeManipError
from safe_manip.problems import load_problem

PROBLEMS = pathlib.Path(__file__).resolve().parents[1] / "problems"

# Central differences with h = 1e-6: truncation O(h²·K''') ~ 1e-9 relative and round-off
# ~ eps·|w|/h ~ 1e-9 N per N/m; 1e-6 relative to ‖K‖ leaves three orders of margin.
FD_RTOL = 1e-6


def _random_bushing(rng: np.random.Generator) -> Bushing:
    anchor = random_pose(rng, 0.05, 0.5)
    attachment = random_pose(rng, 0.05, 0.5)
    return Bushing(anchor, attachment, 100.0 + 900.0 * rng.random(3), 1.0 + 9.0 * rng.random(3))


def _random_environment(rng: np.random.Generator) -> SpringEnvironment:
    elements = []
    for _ in range(3):
        anchor = rng.normal(size=3) * 0.2
        attachment = rng.normal(size=3) * 0.03
        rest = 0.7 * np.linalg.norm(anchor - attachment)
        elements.append(LineSpring(anchor, attachment, 200.0 + 800.0 * rng.random(), rest))
    elements.append(_random_bushing(rng))
    elements.append(Membrane([0.01, 0.0, -0.01], [0.1, 0.0, 1.0], 360.0, 1100.0))
    return SpringEnvironment(elements)


ELEMENT_FACTORIES = {
    "line_spring": lambda rng: LineSpring([0.1, 0.2, 0.05], [0.01, 0.02, 0.03], 500.0, 0.1),
    "bushing": _random_bushing,
    "membrane": lambda rng: Membrane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 360.0, 1100.0),
    "mixture": _random_environment,
}


def _environment(name: str, rng: np.random.Generator) -> SpringEnvironment:
    made = ELEMENT_FACTORIES[name](rng)
    return made if isinstance(made, SpringEnvironment) else SpringEnvironment([made])


@pytest.mark.parametrize("name", sorted(ELEMENT_FACTORIES))
def test_stiffness_is_finite_difference_of_wrench(name, rng):
    env = _environment(name, rng)
    for _ in range(5):
        pose = random_pose(rng)
        K = env.stiffness(pose)
        K_fd = fd_stiffness(env.wrench, pose)
        assert np.abs(K - K_fd).max() <= FD_RTOL * max(np.abs(K).max(), 1.0)


@pytest.mark.parametrize("name", sorted(ELEMENT_FACTORIES))
def test_wrench_is_minus_energy_gradient(name, rng):
    env = _environment(name, rng)
    for _ in range(5):
        pose = random_pose(rng)
        w = env.wrench(pose)
        assert np.allclose(w, -fd_gradient(env.energy, pose), atol=1e-6 * max(1.0, np.abs(w).max()))


def test_preload_makes_stiffness_asymmetric_and_unloaded_symmetric():
    anchors = [np.array([0.1, 0.0, 0.0]), np.array([-0.05, 0.09, 0.0]), np.array([0, 0, 0.1])]
    attachments = [np.array([0.0, 0.02, 0.0]), np.array([0.01, 0.0, 0.0]), np.zeros(3)]
    unloaded = SpringEnvironment(
        [LineSpring(a, b, 500.0) for a, b in zip(anchors, attachments, strict=True)]
    )
    loaded = SpringEnvironment(
        [
            LineSpring(a, b, 500.0, 0.5 * np.linalg.norm(a - b))
            for a, b in zip(anchors, attachments, strict=True)
        ]
    )
    rest = pin.SE3.Identity()
    K_u = unloaded.stiffness(rest)
    K_l = loaded.stiffness(rest)
    assert np.allclose(K_u, K_u.T, atol=1e-12)
    # Geometric stiffness of the preload: the skew part is ~|f|·|lever| = 50 N × 0.02 m.
    assert np.abs(K_l - K_l.T).max() > 0.1
    assert np.allclose(unloaded.wrench(rest), 0.0, atol=1e-12)
    assert np.linalg.norm(loaded.wrench(rest)) > 1.0


def test_unloaded_bushing_and_membrane_are_symmetric_at_rest():
    bushing = Bushing(pin.SE3.Identity(), pin.SE3.Identity(), [1e3, 2e3, 3e3], [1.0, 2.0, 3.0])
    env = SpringEnvironment([bushing])
    rest = pin.SE3.Identity()
    assert np.allclose(env.wrench(rest), 0.0)
    assert np.allclose(env.stiffness(rest), np.diag([1e3, 2e3, 3e3, 1.0, 2.0, 3.0]))
    membrane = SpringEnvironment([Membrane([0, 0, 0], [0, 0, 1], 365.0, 1100.0)])
    K = membrane.stiffness(rest)
    assert np.allclose(membrane.wrench(rest), 0.0, atol=1e-12)
    assert np.allclose(np.diag(K)[:3], [1100.0, 1100.0, 365.0])
    assert np.allclose(K[3:, :], 0.0, atol=1e-12)  # no rotational stiffness at the contact point
    assert np.isclose(membrane.energy(rest), 0.0)


def test_line_spring_is_rank_one_screw_when_unloaded():
    """K = k w wᵀ with w = [n; r × n] (REFERENCE.md)."""
    anchor, attachment, k = np.array([0.3, 0.1, 0.2]), np.array([0.0, 0.05, 0.0]), 800.0
    env = SpringEnvironment([LineSpring(anchor, attachment, k)])
    n = (anchor - attachment) / np.linalg.norm(anchor - attachment)
    w = np.concatenate([n, np.cross(attachment, n)])
    assert np.allclose(env.stiffness(pin.SE3.Identity()), k * np.outer(w, w))


def test_hinge_bushing_gives_compliant_translation_through_the_lever():
    lever = 0.1  # [m] from the hinge line to the gripper
    hinge = pin.SE3(np.eye(3), np.array([0.0, -lever, 0.0]))
    env = SpringEnvironment([Bushing(hinge, hinge, [5e3, 5e3, 5e3], [2.0, 50.0, 50.0])])
    # Pure z translation at the gripper is resisted by the bushing's z translation; the
    # compliant motion is the rotation about the hinge line, seen at the gripper as
    # ω = e_x with v = ω × (gripper − hinge) = e_x × (0, lever, 0) = (0, 0, lever).
    K = env.stiffness(pin.SE3.Identity())
    twist = np.array([0.0, 0.0, lever, 1.0, 0.0, 0.0])
    assert np.isclose(twist @ K @ twist, 2.0)


def test_region_limited_element_engages_only_inside():
    membrane = Membrane([0, 0, 0], [0, 0, 1], 365.0, 1100.0)
    below = RegionLimited(membrane, HalfSpace([0, 0, 0], [0, 0, -1]))
    env = SpringEnvironment([below])
    above = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.01]))
    under = pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.01]))
    assert not env.active(above)[0]
    assert env.active(under)[0]
    assert np.allclose(env.wrench(above), 0.0)
    assert np.allclose(env.stiffness(above), 0.0)
    assert np.isclose(env.wrench(under)[2], 365.0 * 0.01, rtol=0.05)  # pushes back up
    box = RegionLimited(membrane, Box([-1, -1, -1], [1, 1, 0]))
    assert SpringEnvironment([box]).active(under)[0]


def test_element_forces_report_each_element():
    env = SpringEnvironment(
        [LineSpring([0.1, 0, 0], [0, 0, 0], 100.0, 0.05), LineSpring([0, 0.2, 0], [0, 0, 0], 10.0)]
    )
    assert np.allclose(env.element_forces(pin.SE3.Identity()), [5.0, 0.0])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_random_compositions_are_consistent(seed):
    rng = np.random.default_rng(seed)
    env = _random_environment(rng)
    pose = random_pose(rng)
    K = env.stiffness(pose)
    assert np.all(np.isfinite(K))
    assert np.abs(K - fd_stiffness(env.wrench, pose)).max() <= FD_RTOL * np.abs(K).max()
    assert np.isclose(env.energy(pose), sum(s.energy for s in env.states(pose)))


@pytest.mark.parametrize(
    ("factory", "argument"),
    [
        (lambda: LineSpring([0, 0, np.nan], [0, 0, 0], 1.0), "anchor"),
        (lambda: LineSpring([0, 0, 1], [0, 0], 1.0), "attachment"),
        (lambda: LineSpring([0, 0, 1], [0, 0, 0], -5.0), "stiffness"),
        (lambda: LineSpring([0, 0, 1], [0, 0, 0], np.inf), "stiffness"),
        (lambda: LineSpring([0, 0, 1], [0, 0, 0], 5.0, -0.1), "rest_length"),
        (lambda: Bushing("frame", pin.SE3.Identity(), [1, 1, 1], [1, 1, 1]), "anchor"),
        (
            lambda: Bushing(pin.SE3.Identity(), pin.SE3.Identity(), [1, -1, 1], [1, 1, 1]),
            "k_translation",
        ),
        (lambda: Membrane([0, 0, 0], [0, 0, 0], 10.0, 100.0), "normal"),
        (lambda: Membrane([0, 0, 0], [0, 0, 1], 400.0, 100.0), "in_plane_stiffness"),
        (lambda: SpringEnvironment([]), "elements"),
        (lambda: SpringEnvironment([42]), "elements[0]"),
    ],
)
def test_bad_arguments_raise_naming_the_argument(factory, argument):
    with pytest.raises(InvalidArgumentError, match=re.escape(f"`{argument}`")) as info:
        factory()
    assert isinstance(info.value, SafeManipError)


def test_bad_pose_raises():
    env = SpringEnvironment([LineSpring([0.1, 0, 0], [0, 0, 0], 100.0)])
    with pytest.raises(InvalidArgumentError, match="`pose`"):
        env.wrench(np.eye(4))


# --------------------------------------------------------------------------------------------
# Elements through Pinocchio's screw shift against verbatim copies of the hand-written code
# --------------------------------------------------------------------------------------------


def _old_at_gripper(pose, attachment_in_world, wrench_at_attachment, stiffness_at_attachment):
    offset = attachment_in_world - pose.translation  # attachment − gripper, world axes
    wrench = old_shift_wrench(wrench_at_attachment, offset)
    stiffness = old_shift_stiffness(stiffness_at_attachment, offset, wrench_at_attachment)
    return wrench, stiffness


_OLD_EYE3 = np.eye(3)
_OLD_SKEW_BASIS = np.array([pin.skew(e).ravel() for e in np.eye(3)])


def _old_skew_rows(v):
    return (v @ _OLD_SKEW_BASIS).reshape(-1, 3, 3)


def _old_line_spring_states(springs, pose):
    """(wrench, stiffness, energy, force) per spring, as ``line_spring_states`` computed them."""
    n = len(springs)
    anchors = np.array([spring.anchor for spring in springs])
    attachments = np.array([spring.attachment for spring in springs])
    k = np.array([spring.stiffness for spring in springs])
    rest = np.array([spring.rest_length for spring in springs])
    p = pose.translation
    x = p + attachments @ pose.rotation.T
    d = anchors - x
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    degenerate = length < 1e-12
    any_degenerate = bool(degenerate.any())
    safe_length = np.where(degenerate, 1.0, length) if any_degenerate else length
    u = d / safe_length[:, None]
    ratio = 1.0 - rest / safe_length
    if any_degenerate:
        u[degenerate] = 0.0
        ratio[degenerate] = 1.0
    force = (k * ratio)[:, None] * d
    uu = u[:, :, None] * u[:, None, :]
    K_d = k[:, None, None] * (uu + ratio[:, None, None] * (_OLD_EYE3 - uu))
    offset = x - p
    S = _old_skew_rows(offset)
    SK = S @ K_d
    K = np.empty((n, 6, 6))
    K[:, :3, :3] = K_d
    K[:, :3, 3:] = -(K_d @ S)
    K[:, 3:, :3] = SK
    K[:, 3:, 3:] = -(SK @ S) - _old_skew_rows(force) @ S
    wrench = np.concatenate([force, (S @ force[:, :, None])[:, :, 0]], axis=1)
    energy = 0.5 * k * (length - rest) ** 2
    magnitude = np.sqrt(np.einsum("ij,ij->i", force, force))
    return list(zip(wrench, K, energy.tolist(), magnitude.tolist(), strict=True))


def _old_bushing_state(self, pose):
    Ra = self.anchor.rotation
    lever = pose.rotation @ self.attachment.translation
    x = pose.translation + lever
    e_p = Ra.T @ (x - self.anchor.translation)
    R_rel = Ra.T @ pose.rotation @ self.attachment.rotation
    skew_part = 0.5 * (R_rel - R_rel.T)
    e_r = np.array([skew_part[2, 1], skew_part[0, 2], skew_part[1, 0]])
    Kt = np.diag(self.k_translation)
    Kr = np.diag(self.k_rotation)
    M = 0.5 * (np.trace(R_rel) * np.eye(3) - R_rel)
    torque_r = Kr @ e_r
    force = -Ra @ Kt @ e_p
    moment = -Ra @ M.T @ torque_r
    K_rot = M.T @ Kr @ M - np.outer(torque_r, e_r) - 0.5 * R_rel.T @ pin.skew(torque_r)
    K_att = np.zeros((6, 6))
    K_att[:3, :3] = Ra @ Kt @ Ra.T
    K_att[3:, 3:] = Ra @ K_rot @ Ra.T
    wrench, K = _old_at_gripper(pose, x, np.concatenate([force, moment]), K_att)
    energy = 0.5 * float(e_p @ Kt @ e_p + e_r @ Kr @ e_r)
    return wrench, K, energy, float(np.linalg.norm(force))


def _old_membrane_state(self, pose):
    wrench = np.zeros(6)
    K = np.zeros((6, 6))
    energy = -self._flat_energy
    for w_i, K_i, e_i, _ in _old_line_spring_states(self.springs, pose):
        wrench += w_i
        K += K_i
        energy += e_i
    return wrench, K, energy, float(np.linalg.norm(wrench[:3]))


def _membrane_scales(membrane, pose):
    """Largest |wrench| and |K| entries of the ring springs the membrane sums."""
    states = _old_line_spring_states(membrane.springs, pose)
    return sum(np.abs(s[0]).max() for s in states), sum(np.abs(s[1]).max() for s in states)


def _active(element, pose):
    while isinstance(element, RegionLimited):
        if not element.is_active(pose):
            return None
        element = element.element
    return element


def _old_state(element, pose):
    if isinstance(element, RegionLimited):
        if element.is_active(pose):
            return _old_state(element.element, pose)
        return np.zeros(6), np.zeros((6, 6)), 0.0, 0.0
    if isinstance(element, Bushing):
        return _old_bushing_state(element, pose)
    if isinstance(element, Membrane):
        return _old_membrane_state(element, pose)
    return _old_line_spring_states([element], pose)[0]


def _assert_state_close(new, old, rel=1e-12, scales=None):
    """Wrench and stiffness within ``rel`` of their largest entry (or of ``scales``, the size
    of the terms they sum: a membrane at rest sums large forces to ~0); energy and force too."""
    if scales is None:
        scales = (np.abs(old[0]).max(), np.abs(old[1]).max())
    for a, b, scale in zip(new[:2], old[:2], scales, strict=True):
        np.testing.assert_allclose(a, b, rtol=0.0, atol=rel * max(scale, 1e-300))
    for a, b, scale in zip(new[2:], old[2:], (max(abs(old[2]), 1e-6), abs(old[3])), strict=True):
        assert abs(a - b) <= rel * scale


def _poses(seed, n):
    rng = np.random.default_rng(seed)
    return [random_pose(rng, 0.03, 0.3) for _ in range(n)]


def test_line_springs_match_the_hand_written_closed_form():
    rng = np.random.default_rng(20261219)
    for _ in range(50):
        springs = [
            LineSpring(
                rng.normal(size=3) * 0.2,
                rng.normal(size=3) * 0.03,
                rng.uniform(10.0, 5000.0),
                rng.uniform(0.0, 1.2) * 0.2,
            )
            for _ in range(int(rng.integers(1, 12)))
        ]
        pose = random_pose(rng, 0.03, 0.3)
        old = _old_line_spring_states(springs, pose)
        new = line_spring_states(springs, pose)
        for s, o in zip(new, old, strict=True):
            _assert_state_close(s, o)
            np.testing.assert_array_equal(s.wrench[:3], o[0][:3])  # the force itself: untouched
            assert s.energy == o[2]
            assert s.force == o[3]


def test_zero_length_spring_matches_the_hand_written_closed_form():
    spring = LineSpring([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 100.0, 0.0)
    for pose in (pin.SE3.Identity(), *_poses(3, 3)):
        _assert_state_close(spring.state(pose), _old_line_spring_states([spring], pose)[0])


def test_bushing_matches_the_hand_written_rotation_and_shift(rng):
    for _ in range(20):
        bushing = _random_bushing(rng)
        for pose in _poses(int(rng.integers(2**31)), 5):
            _assert_state_close(bushing.state(pose), _old_bushing_state(bushing, pose))


def test_membrane_sum_at_the_contact_point_matches_the_sum_of_shifted_springs():
    membrane = Membrane([0.01, 0.0, -0.01], [0.1, 0.0, 1.0], 360.0, 1100.0, attachment=[0, 0, 0.02])
    for pose in (pin.SE3(np.eye(3), np.array([0.01, 0.0, -0.03])), *_poses(4, 20)):
        old = _old_membrane_state(membrane, pose)
        _assert_state_close(membrane.state(pose), old, scales=_membrane_scales(membrane, pose))
    # A ring spring moved off the contact point after construction: springs shifted one by one.
    membrane.springs[2].attachment = np.array([0.01, -0.02, 0.0])
    for pose in _poses(5, 5):
        old = _old_membrane_state(membrane, pose)
        _assert_state_close(membrane.state(pose), old, scales=_membrane_scales(membrane, pose))


@pytest.mark.parametrize("path", sorted(glob.glob(str(PROBLEMS / "*.toml"))))
def test_shipped_environments_match_the_hand_written_elements(path):
    env = load_problem(path).environment
    for pose in (pin.SE3.Identity(), *_poses(6, 10)):
        for new, element in zip(env.states(pose), env.elements, strict=True):
            active = _active(element, pose)
            scales = _membrane_scales(active, pose) if isinstance(active, Membrane) else None
            _assert_state_close(new, _old_state(element, pose), scales=scales)
