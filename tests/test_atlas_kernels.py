"""The atlas' compiled decomposition (safe_manip.atlas_kernels) against the numpy one.

The match itself (eigenspaces and Eq. 14 over a table of sets) is checked against the
straightforward Eq. 14 in tests/test_atlas.py (``test_matching_equals_the_straightforward_eq14``)
and the atlas' behaviour by the rest of that file: both run on the kernels.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_data import PAPER_KINDS, paper_stiffness

from safe_manip import atlas, atlas_kernels, eigenscrew
from safe_manip.eigenscrew import DEFAULT_LENGTH_SCALE, _invariant_axes
from safe_manip.spatial import rotate_stiffness, shift_stiffness


def _numpy_axes(K: np.ndarray, wrench: np.ndarray | None) -> tuple[np.ndarray, ...]:
    axes, k_ref = _invariant_axes(K, wrench, DEFAULT_LENGTH_SCALE)
    return axes.values, axes.vectors, axes.translational, k_ref


def _compiled_axes(K: np.ndarray, wrench: np.ndarray | None) -> tuple[np.ndarray, ...]:
    w = np.zeros(6) if wrench is None else np.array(wrench, dtype=float)
    values, vectors, _, translational, k_ref, _, _, unique = atlas_kernels.invariant_axes(
        np.array(K, dtype=float, order="C"), w, wrench is not None, DEFAULT_LENGTH_SCALE
    )
    assert unique
    return values, vectors, translational, k_ref


def _assert_same_axes(K: np.ndarray, wrench: np.ndarray | None) -> None:
    """The same values, translational flags and stiffness; the same unit vectors where the
    value is single, the same eigenspace (its projector) where it is repeated — a repeated
    eigenvalue's basis is LAPACK's choice, and Eq. 14 reads only its span."""
    values, vectors, translational, k_ref = _numpy_axes(K, wrench)
    c_values, c_vectors, c_translational, c_k_ref = _compiled_axes(K, wrench)
    scale = np.abs(values).max(axis=1, keepdims=True)
    np.testing.assert_allclose(c_values / scale, values / scale, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(c_translational, translational)
    np.testing.assert_allclose(c_k_ref, k_ref, rtol=1e-12, atol=0)
    for b in range(K.shape[0]):
        for j in range(6):
            same = np.flatnonzero(np.abs(values[b] - values[b, j]) <= 1e-9 * scale[b])
            if same.size == 1:
                np.testing.assert_allclose(c_vectors[b, :, j], vectors[b, :, j], atol=1e-7)
            else:
                projector = vectors[b][:, same] @ vectors[b][:, same].T
                c_projector = c_vectors[b][:, same] @ c_vectors[b][:, same].T
                np.testing.assert_allclose(c_projector, projector, atol=1e-9)


def _random_stiffness(rng: np.random.Generator) -> np.ndarray:
    """A stiffness with K's usual blocks: N/m, N/rad, N·m/rad, a skew rotational part."""
    A = rng.normal(size=(6, 6))
    K = A @ A.T * rng.uniform(10.0, 2000.0)
    K[:3, 3:] *= 0.05
    K[3:, :3] *= 0.05
    K[3:, 3:] *= 2.5e-3
    K[3:, 3:] += rng.normal(size=(3, 3)) * 1e-3
    return K


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3), st.booleans())
def test_the_compiled_axes_are_numpys(seed, stack, preloaded):
    rng = np.random.default_rng(seed)
    K = np.array([_random_stiffness(rng) for _ in range(stack)])
    wrench = rng.normal(size=6) * 5.0 if preloaded else None
    _assert_same_axes(K, wrench)


@pytest.mark.parametrize("kind", PAPER_KINDS)
def test_the_compiled_axes_of_the_papers_stiffness(kind):
    """Indefinite and asymmetric, as printed (Eqs. 16–17, 20–21, 23–24)."""
    K = paper_stiffness(kind)
    _assert_same_axes(K[None], None)


def test_the_compiled_axes_of_repeated_eigenvalues():
    """Exactly repeated eigenvalues (a hinge's equal translations, an isotropic bushing): the
    eigenspaces' bases turned to pure translations and rotations, as numpy's."""
    hinge = np.diag([800.0, 800.0, 800.0, 0.5, 0.5, 0.0])
    bushing = np.diag([300.0, 300.0, 300.0, 2.0, 2.0, 2.0])
    turned = rotate_stiffness(hinge, pin.rpy.rpyToMatrix(0.3, -0.2, 0.9))
    moved = shift_stiffness(bushing, np.array([0.01, -0.02, 0.03]))
    _assert_same_axes(np.array([hinge, bushing, turned, moved]), None)


def test_a_k_without_a_unique_centre_is_decomposed_in_numpy():
    """One line spring: a translational block of rank 1, so G is singular and the centre is
    chosen by numpy's least squares (eigenscrew._centre_of_rank_one); the kernel says so and
    the atlas takes numpy's axes, bit for bit."""
    line = np.zeros((6, 6))
    line[0, 0] = 500.0
    line = shift_stiffness(line, np.array([0.0, 0.02, 0.01]))
    w = np.zeros(6)
    assert not atlas_kernels.invariant_axes(line[None], w, False, DEFAULT_LENGTH_SCALE)[-1]
    values, vectors, k_ref = atlas._stack_axes(line[None], None, DEFAULT_LENGTH_SCALE)
    expected = _numpy_axes(line[None], None)
    np.testing.assert_array_equal(values, expected[0])
    np.testing.assert_array_equal(vectors, expected[1])
    np.testing.assert_array_equal(k_ref, expected[3])


def test_the_mirrored_thresholds_are_eigenscrews():
    assert atlas_kernels.DEGENERATE_RTOL == eigenscrew._DEGENERATE_RTOL


def test_the_atlas_prepares_its_kernels_once_per_process():
    """A StiffnessAtlas loads the kernels for the types it gives them when it is built, so
    that no control tick's atlas slice stalls on loading or compiling one."""
    atlas.StiffnessAtlas()
    kernels = (
        atlas_kernels.invariant_axes,
        atlas_kernels.scaled_screws,
        atlas_kernels.eigenspaces,
        atlas_kernels.all_found,
    )
    prepared = [list(k.signatures) for k in kernels]
    assert all(len(s) == 1 for s in prepared)
    stream = [(K, None) for K in (paper_stiffness(kind) for kind in PAPER_KINDS)]
    a = atlas.StiffnessAtlas()
    pose = pin.SE3.Identity()
    for K, w in stream * 4:
        a.update(pose, K, w)
        a.update(pose, K, np.ones(6))
    assert [list(k.signatures) for k in kernels] == prepared


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_the_classifications_compiled_decomposition_is_numpys(seed, preloaded):
    """Algorithm 3's decomposition (the screws with their lines, and K about its centre) from
    the compiled axes: numpy's to rounding."""
    rng = np.random.default_rng(seed)
    K = _random_stiffness(rng)
    wrench = rng.normal(size=6) * 5.0 if preloaded else None
    expected, K_centre = eigenscrew._invariant_eigenscrews(K, wrench, DEFAULT_LENGTH_SCALE)
    screws, moved = atlas_kernels.invariant_eigenscrews(K, wrench, DEFAULT_LENGTH_SCALE)
    scale = float(np.abs(K_centre).max())
    np.testing.assert_allclose(moved, K_centre, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(screws.center, expected.center, rtol=0, atol=1e-12)
    np.testing.assert_allclose(screws.values, expected.values, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(screws.vectors, expected.vectors, rtol=0, atol=1e-7)
    np.testing.assert_allclose(screws.pitches, expected.pitches, rtol=1e-6)
    np.testing.assert_array_equal(screws.translational, expected.translational)
    for line, expected_line in zip(screws.lines, expected.lines, strict=True):
        np.testing.assert_allclose(line.direction, expected_line.direction, atol=1e-7)
        np.testing.assert_allclose(line.point, expected_line.point, atol=1e-7)
    assert screws.asymmetry == expected.asymmetry
    assert screws.translational_stiffness == pytest.approx(expected.translational_stiffness)
