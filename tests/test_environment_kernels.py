"""The compiled environment (safe_manip/environment/kernels.py) against the readable elements.

Tolerance: 1e-12 relative to the magnitude of what is summed. The kernels compute the same
formulas in another order than numpy's BLAS products (no fused multiply-adds), so they agree to
rounding, ~1e-16 relative per operation; a membrane's ring springs cancel at its centre (each
carries its pretension, the sum is ~0), so the scale is that of the springs, not of their sum.
Positions differ by rounding (~1e-16 × 1 m), and K times that enters the wrench and a force
times it the energy; so wrenches and forces are compared relative to |w| + |K| × 1 m, energies
relative to |E| + |w| × 1 m (a spring near its rest length has a tiny energy and force that are
differences of lengths).
"""

from __future__ import annotations

import glob
import pathlib

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_pose
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_manip.environment import (
    Box,
    Bushing,
    Element,
    ElementState,
    HalfSpace,
    LineSpring,
    Membrane,
    RegionLimited,
    SpringEnvironment,
    kernels,
)
from safe_manip.problems import load_problem
from safe_manip.spatial import rotate_screw, rotate_stiffness

PROBLEMS = pathlib.Path(__file__).resolve().parents[1] / "problems"
RTOL = 1e-12


def _line_spring(rng: np.random.Generator) -> LineSpring:
    anchor = rng.normal(size=3) * 0.2
    attachment = rng.normal(size=3) * 0.03
    installed = float(np.linalg.norm(anchor - attachment))
    rest = rng.uniform(0.0, 1.2) * installed
    return LineSpring(anchor, attachment, rng.uniform(10.0, 5000.0), rest)


def _bushing(rng: np.random.Generator) -> Bushing:
    return Bushing(
        random_pose(rng, 0.05, 0.5),
        random_pose(rng, 0.05, 0.5),
        rng.uniform(0.0, 5000.0, 3),
        rng.uniform(0.0, 50.0, 3),
    )


def _membrane(rng: np.random.Generator) -> Membrane:
    k_n = rng.uniform(100.0, 1000.0)
    return Membrane(
        rng.normal(size=3) * 0.02,
        rng.normal(size=3),
        k_n,
        k_n * rng.uniform(1.0, 3.0),
        rng.uniform(0.05, 0.15),
        rng.normal(size=3) * 0.02,
        int(rng.integers(3, 12)),
    )


def _region(rng: np.random.Generator) -> HalfSpace | Box:
    if rng.random() < 0.5:
        return HalfSpace(rng.normal(size=3) * 0.02, rng.normal(size=3))
    centre = rng.normal(size=3) * 0.02
    half = rng.uniform(0.0, 0.05, 3)
    return Box(centre - half, centre + half)


KINDS = {"line_spring": _line_spring, "bushing": _bushing, "membrane": _membrane}


def _random_environment(rng: np.random.Generator) -> SpringEnvironment:
    elements: list[Element] = []
    for _ in range(int(rng.integers(1, 7))):
        element = KINDS[str(rng.choice(sorted(KINDS)))](rng)
        if rng.random() < 0.3:
            element = RegionLimited(element, _region(rng))
        elements.append(element)
    return SpringEnvironment(elements)


def _scale(element: Element, state: ElementState, pose: pin.SE3) -> tuple[float, float]:
    """Magnitudes (wrench, stiffness) the element's result is a sum of."""
    inner = element.element if isinstance(element, RegionLimited) else element
    parts = [state]
    if isinstance(inner, Membrane) and element.is_active(pose):
        parts += [spring.state(pose) for spring in inner.springs]
    return (
        max(float(np.abs(p.wrench).max()) for p in parts),
        max(float(np.abs(p.stiffness).max()) for p in parts),
    )


def _assert_matches_the_elements(env: SpringEnvironment, pose: pin.SE3) -> None:
    assert env.compiled
    states = env.states(pose)
    got = env.evaluate(pose)
    wrench = np.zeros(6)
    K = np.zeros((6, 6))
    w_scale = K_scale = 1e-9
    for element, state in zip(env.elements, states, strict=True):
        wrench += state.wrench
        K += state.stiffness
        w, k = _scale(element, state, pose)
        w_scale, K_scale = w_scale + w, K_scale + k
    length = 1.0  # [m], the scale of the geometry (module docstring)
    assert np.abs(got.wrench - wrench).max() <= RTOL * (w_scale + K_scale * length)
    assert np.abs(got.stiffness - K).max() <= RTOL * K_scale
    energy = np.array([s.energy for s in states])
    force = np.array([s.force for s in states])
    # A membrane's energy is measured from its flat sheet: the difference of the ring's terms.
    e_scale = sum(
        abs(s.energy) + sum(abs(r.state(pose).energy) for r in getattr(inner, "springs", ()))
        for s, inner in (
            (s, e.element if isinstance(e, RegionLimited) else e)
            for e, s in zip(env.elements, states, strict=True)
        )
    )
    assert np.abs(got.energy - energy).max() <= RTOL * (e_scale + w_scale * length)
    assert np.abs(got.force - force).max() <= RTOL * (w_scale + K_scale * length)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_every_element_kind_matches_the_readable_elements(seed):
    rng = np.random.default_rng(seed)
    env = _random_environment(rng)
    for _ in range(3):
        _assert_matches_the_elements(env, random_pose(rng, 0.03, 0.4))


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("region", [None, "half_space", "box"])
def test_each_kind_alone_and_region_limited(kind, region):
    rng = np.random.default_rng(7)
    for _ in range(20):
        element: Element = KINDS[kind](rng)
        if region is not None:
            bound: HalfSpace | Box = _region(rng)
            while (region == "half_space") != isinstance(bound, HalfSpace):
                bound = _region(rng)
            element = RegionLimited(element, bound)
        env = SpringEnvironment([element])
        for _ in range(5):
            _assert_matches_the_elements(env, random_pose(rng, 0.03, 0.4))


def test_zero_length_spring_and_membrane_centre():
    # A zero-length spring at its anchor has no direction; a membrane at its centre cancels.
    spring = LineSpring([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 100.0, 0.0)
    membrane = Membrane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 360.0, 1100.0)
    env = SpringEnvironment([spring, membrane])
    _assert_matches_the_elements(env, pin.SE3.Identity())
    for pose in (random_pose(np.random.default_rng(3), 0.02, 0.2) for _ in range(5)):
        _assert_matches_the_elements(env, pose)


@pytest.mark.parametrize("path", sorted(glob.glob(str(PROBLEMS / "*.toml"))))
def test_shipped_environments_are_compiled_and_match(path):
    env = load_problem(path).environment
    rng = np.random.default_rng(11)
    for pose in (pin.SE3.Identity(), *(random_pose(rng, 0.03, 0.3) for _ in range(20))):
        _assert_matches_the_elements(env, pose)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_loop_state_is_the_task_frame_pose_and_world_axes(seed):
    """``loop_state`` = ``task_frame.actInv``, the environment, ``rotate_screw``/``_stiffness``."""
    rng = np.random.default_rng(seed)
    env = _random_environment(rng)
    frame = random_pose(rng, 0.5, np.pi)
    pose_task = random_pose(rng, 0.03, 0.4)
    pose_world = frame * pose_task
    row = kernels.loop_state(pose_world.homogeneous, frame.homogeneous, *env.packed())
    layout = kernels.row_layout(len(env))
    assert len(row) == layout.size
    assert row[layout.finite] == 1.0
    assert np.array_equal(row[layout.transform_world], pose_world.homogeneous.ravel())
    H = row[layout.transform_task].reshape(4, 4)
    R, p = H[:3, :3], H[:3, 3]
    assert np.array_equal(H[3], [0.0, 0.0, 0.0, 1.0])
    w, K = row[layout.wrench], row[layout.stiffness].reshape(6, 6)
    energy, force = row[layout.energy], row[layout.force]
    expected = frame.actInv(pose_world)
    assert np.abs(R - expected.rotation).max() <= 1e-15
    assert np.abs(p - expected.translation).max() <= 1e-15 * 10
    at_task = env.evaluate(pin.SE3(R, p))
    w_ref = rotate_screw(at_task.wrench, frame.rotation)
    K_ref = rotate_stiffness(at_task.stiffness, frame.rotation)
    assert np.abs(w - w_ref).max() <= RTOL * max(np.abs(w_ref).max(), 1.0)
    assert np.abs(K - K_ref).max() <= RTOL * max(np.abs(K_ref).max(), 1.0)
    assert np.array_equal(energy, at_task.energy)
    assert np.array_equal(force, at_task.force)


def test_a_non_finite_pose_is_flagged():
    env = SpringEnvironment([LineSpring([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], 100.0)])
    for row, column in ((0, 3), (1, 1)):
        transform = np.eye(4)
        transform[row, column] = np.nan if row == 0 else np.inf
        row = kernels.loop_state(transform, np.eye(4), *env.packed())
        assert row[kernels.row_layout(1).finite] == 0.0


def test_changed_parameters_are_packed_again():
    spring = LineSpring([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], 100.0, 0.05)
    membrane = Membrane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 360.0, 1100.0, attachment=[0, 0, 0.02])
    env = SpringEnvironment([spring, membrane])
    pose = random_pose(np.random.default_rng(5), 0.02, 0.2)
    before = env.evaluate(pose).wrench
    spring.rest_length = 0.02  # an assignment after the environment was built
    _assert_matches_the_elements(env, pose)
    assert not np.allclose(env.evaluate(pose).wrench, before)
    # A ring spring moved off the contact point: the springs are shifted one by one.
    membrane.springs[2].attachment = np.array([0.01, -0.02, 0.0])
    _assert_matches_the_elements(env, pose)
    # Arrays are stored read-only: an in-place change cannot go unnoticed.
    with pytest.raises(ValueError, match="read-only"):
        spring.anchor[0] = 1.0


class _Custom(Element):
    """A user-defined element: a constant force."""

    def state(self, pose: pin.SE3) -> ElementState:
        return ElementState(np.array([1.0, 0, 0, 0, 0, 0]), np.zeros((6, 6)), 0.0, 1.0)


class _OwnSpring(LineSpring):
    def state(self, pose: pin.SE3) -> ElementState:
        return super().state(pose)


@pytest.mark.parametrize(
    "odd",
    [
        lambda: _Custom(),
        lambda: _OwnSpring([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], 50.0),
        lambda: RegionLimited(
            RegionLimited(LineSpring([0.1, 0, 0], [0, 0, 0], 50.0), Box([-1] * 3, [1] * 3)),
            HalfSpace([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ),
    ],
)
def test_other_elements_take_the_readable_path(odd):
    env = SpringEnvironment([LineSpring([0.1, 0.2, 0.0], [0.0, 0.0, 0.01], 300.0), odd()])
    assert not env.compiled
    assert env.packed() is None
    pose = random_pose(np.random.default_rng(2), 0.02, 0.2)
    states = env.states(pose)
    got = env.evaluate(pose)
    assert np.array_equal(got.wrench, states[0].wrench + states[1].wrench)
    assert np.array_equal(got.force, [s.force for s in states])
