"""Eigenscrew decomposition, screw axes, centre of stiffness and Table II classes."""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_pose
from hypothesis import given, settings
from hypothesis import strategies as st
from old_spatial import old_cross3, old_shift_stiffness, old_shift_wrench

from safe_manip.eigenscrew import (
    DEFAULT_LENGTH_SCALE,
    AxisClass,
    AxisThresholds,
    Line,
    _cross_columns,
    _invariant_axes,
    axis_angle,
    centre_of_stiffness,
    classify_axes,
    eigenscrews,
    invariant_eigenscrews,
    line_distance,
)
from safe_manip.environment import Bushing, LineSpring, SpringEnvironment
from safe_manip.exceptions import InvalidArgumentError, SafeManipError
from safe_manip.problems import load_problem
from safe_manip.spatial import rotate_stiffness, shift_stiffness, shift_wrench

# Decompositions of 6 × 6 matrices with entries up to ~1e4: eigenvectors of well-separated
# eigenvalues are accurate to ~1e-12; 1e-9 (relative to the largest |λ|) leaves margin.
RTOL = 1e-9


def _mm(K: np.ndarray) -> np.ndarray:
    """K with lengths in mm: δw = −K δξ with f [N], m [N·mm], δp [mm], δθ [rad]."""
    P = np.diag([1.0, 1.0, 1.0, 1e3, 1e3, 1e3])  # w_mm = P w
    Q = np.diag([1e-3, 1e-3, 1e-3, 1.0, 1.0, 1.0])  # δξ = Q δξ_mm
    return P @ K @ Q


def _line_spring_k(k: float, n: np.ndarray, r: np.ndarray, pitch: float = 0.0) -> np.ndarray:
    """A (screw) spring k along the unit n through r: K = k w wᵀ, w = [n; r × n + h n]."""
    w = np.concatenate([n, np.cross(r, n) + pitch * n])
    return k * np.outer(w, w)


def _environment(draw_rng: np.random.Generator, n_springs: int, n_bushings: int):
    elements = []
    for _ in range(n_springs):
        anchor = draw_rng.normal(size=3) * 0.2
        attachment = draw_rng.normal(size=3) * 0.03
        rest = draw_rng.uniform(0.5, 1.0) * np.linalg.norm(anchor - attachment)
        elements.append(LineSpring(anchor, attachment, draw_rng.uniform(100.0, 5000.0), rest))
    for _ in range(n_bushings):
        elements.append(
            Bushing(
                random_pose(draw_rng, 0.05, 0.5),
                random_pose(draw_rng, 0.05, 0.5),
                draw_rng.uniform(100.0, 5000.0, 3),
                draw_rng.uniform(0.1, 50.0, 3),
            )
        )
    return SpringEnvironment(elements)


# ------------------------------------------------------------------------------------------
# The paper's decomposition
# ------------------------------------------------------------------------------------------


def test_line_spring_problem_in_the_papers_layout():
    """Eqs. 16–19: the stiffest axis is translational (h ≈ 0) along the spring, listed first."""
    K = load_problem("problems/line_spring.toml").environment.stiffness(pin.SE3.Identity())
    s = eigenscrews(K)
    n = np.array([0.15, 0.1, 0.071]) / np.linalg.norm([0.15, 0.1, 0.071])
    assert s.values[0] == pytest.approx(1617.0, rel=1e-9)
    assert abs(s.pitches[0]) < 1e-12
    assert np.degrees(axis_angle(s.lines[0].direction, n)) < 1e-4  # file's 8-digit anchors
    assert list(s.translational) == [True] * 3 + [False] * 3
    for group in (s.values[:3], s.values[3:]):
        assert np.all(np.diff(group) <= 1e-9)  # stiffest first within each group
    assert not s.invariant
    assert s.length_scale == 1.0


@pytest.mark.parametrize("name", ["line_spring", "flexible_hinge", "membrane", "regions"])
def test_eigen_identity_and_orthonormal_vectors(name):
    K = load_problem(f"problems/{name}.toml").environment.stiffness(pin.SE3.Identity())
    s = eigenscrews(K)
    Ks = 0.5 * (K + K.T)
    scale = np.abs(s.values).max()
    assert np.allclose(Ks @ s.vectors, s.vectors * s.values, atol=RTOL * scale)
    assert np.allclose(s.vectors.T @ s.vectors, np.eye(6), atol=1e-12)
    # The sign convention: largest-magnitude entry of each column positive.
    assert np.all(s.vectors[np.abs(s.vectors).argmax(axis=0), range(6)] > 0)
    assert not s.values.flags.writeable
    assert not s.vectors.flags.writeable


def test_pitch_and_axis_of_a_screw_spring():
    """h = f·m/|f|² and the axis point f × m/|f|² (REFERENCE.md) of K = k w wᵀ."""
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    r = np.array([0.05, -0.02, 0.01])
    for h in (0.0, 0.003, -0.01):
        s = eigenscrews(_line_spring_k(800.0, n, r, h))
        i = int(np.argmax(s.values))
        assert s.pitches[i] == pytest.approx(h, abs=1e-12)
        assert s.translational[i]
        assert np.degrees(axis_angle(s.lines[i].direction, n)) < 1e-6
        assert line_distance(s.lines[i], Line(n, r)) < 1e-12


def test_pure_moment_has_infinite_pitch_and_pure_force_zero():
    K = np.diag([100.0, 200.0, 300.0, 1.0, 2.0, 3.0])
    s = eigenscrews(K)
    assert np.all(s.pitches[:3] == 0.0)
    assert np.all(np.isposinf(s.pitches[3:]))
    assert np.all(np.isinf(s.twist_pitches[:3]))
    assert np.all(s.twist_pitches[3:] == 0.0)


def test_rotation_about_an_offset_line_is_read_as_a_twist():
    """The flexure's bending at the gripper: f ⊥ m gives h = 0, yet it is a rotation.

    Read as a wrench it would be a force 10 m away; the moment-dominated reading gives the
    hinge line, 0.1 m from the gripper — to 0.05 mm only: unweighted eig(K) (L = 1 m) mixes
    the bending with the 4000 N/m shear a little; the invariant decomposition gets it exactly.
    """
    K = load_problem("problems/flexible_hinge.toml").environment.stiffness(pin.SE3.Identity())
    s = eigenscrews(K)
    i = int(np.argmin(s.values))
    assert not s.translational[i]
    assert abs(s.pitches[i]) < 1e-12
    assert abs(s.twist_pitches[i]) < 1e-12
    hinge = Line(np.array([1.0, 0.0, 0.0]), np.array([0.0, -0.1, 0.0]))
    assert line_distance(s.lines[i], hinge) < 1e-4
    inv = invariant_eigenscrews(K)
    assert line_distance(inv.lines[int(np.argmin(inv.values))], hinge) < 1e-12


def test_asymmetric_stiffness_uses_the_symmetric_part_and_says_so():
    """A preloaded K (complex eigenvalues possible) decomposes its symmetric part, flagged."""
    rng = np.random.default_rng(3)
    S = rng.normal(size=(6, 6))
    K = S @ S.T + 5.0 * (np.eye(6, k=1) - np.eye(6, k=-1))  # antisymmetric part
    assert np.iscomplexobj(np.linalg.eigvals(K))  # eig(K) itself would give complex pairs
    s = eigenscrews(K)
    ref = eigenscrews(0.5 * (K + K.T))
    assert np.allclose(s.values, ref.values)
    assert np.allclose(s.vectors, ref.vectors)
    assert np.isrealobj(s.values)
    assert np.all(np.isfinite(s.values))
    assert 0.0 < s.asymmetry <= 1.0
    assert ref.asymmetry == 0.0
    # A loaded environment: its K is asymmetric, the decomposition still real and finite.
    env = SpringEnvironment([LineSpring([0.2, 0.0, 0.0], [0.0, 0.02, 0.0], 500.0, 0.1)])
    s = invariant_eigenscrews(env.stiffness(pin.SE3.Identity()))
    assert s.asymmetry > 1e-3
    assert np.all(np.isfinite(s.values))


@pytest.mark.parametrize(
    "K",
    [
        np.zeros((6, 6)),
        np.eye(6),
        np.diag([1000.0, 1000.0, 1000.0, 0.0, 0.0, 0.0]),
        _line_spring_k(500.0, np.array([0.0, 0.6, 0.8]), np.array([0.1, 0.0, 0.0])),
    ],
    ids=["zero", "identity", "ball", "rank_one"],
)
def test_degenerate_stiffness_does_not_crash_or_lie(K):
    for s in (eigenscrews(K), invariant_eigenscrews(K)):
        assert np.all(np.isfinite(s.values))
        assert np.allclose(s.vectors.T @ s.vectors, np.eye(6), atol=1e-12)
        assert all(np.all(np.isfinite(line.point)) for line in s.lines)
        assert np.allclose(np.linalg.norm(s.directions, axis=1), 1.0)
        Kt = s.vectors @ np.diag(s.values) @ s.vectors.T  # the basis still diagonalises K̃
        W = np.diag([1, 1, 1, 1 / s.length_scale, 1 / s.length_scale, 1 / s.length_scale])
        Kc = shift_stiffness(K, -s.center)
        assert np.allclose(Kt, W @ (0.5 * (Kc + Kc.T)) @ W, atol=1e-9 * max(1.0, np.abs(K).max()))


def test_degenerate_eigenspace_gets_the_purest_basis():
    """A rank-one spring leaves a 5-dimensional null space; its basis is pure, not round-off."""
    n = np.array([0.0, 0.6, 0.8])
    R = pin.exp3(np.array([0.3, -0.2, 0.5]))
    K = rotate_stiffness(_line_spring_k(500.0, n, np.zeros(3)), R)
    s = eigenscrews(K)
    share = np.sum(s.vectors[:3] ** 2, axis=0)
    assert np.allclose(np.minimum(share, 1.0 - share), 0.0, atol=1e-12)
    assert sum(s.translational) == 3


# ------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------

BAD_K = [
    ("nan", np.full((6, 6), np.nan)),
    ("inf", np.diag([np.inf, 1, 1, 1, 1, 1])),
    ("shape", np.eye(5)),
    ("vector", np.ones(36)),
    ("text", "stiff"),
    ("none", None),
]


@pytest.mark.parametrize("fn", [eigenscrews, invariant_eigenscrews, centre_of_stiffness])
@pytest.mark.parametrize(("label", "K"), BAD_K, ids=[b[0] for b in BAD_K])
def test_bad_stiffness_raises_naming_k(fn, label, K):
    with pytest.raises(InvalidArgumentError, match="`K`") as info:
        fn(K)
    assert isinstance(info.value, SafeManipError)
    assert info.value.argument == "K"


def test_bad_wrench_and_length_scale_raise_naming_them():
    with pytest.raises(InvalidArgumentError, match="`wrench`"):
        invariant_eigenscrews(np.eye(6), np.full(6, np.nan))
    with pytest.raises(InvalidArgumentError, match="`length_scale`"):
        invariant_eigenscrews(np.eye(6), length_scale=0.0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"gamma_c": 0.5, "gamma_r": 0.4}, "gamma_c"),
        ({"gamma_r": -1.0}, "gamma_r"),
        ({"gamma_x": float("nan")}, "gamma_x"),
        ({"length_scale": 0.0}, "length_scale"),
        ({"length_unit": -1.0}, "length_unit"),
        ({"contrast": 1.0}, "contrast"),
        ({"similar": 1.5}, "similar"),
    ],
)
def test_bad_thresholds_raise_naming_the_field(kwargs, name):
    with pytest.raises(InvalidArgumentError, match=f"`{name}`"):
        AxisThresholds(**kwargs)


# ------------------------------------------------------------------------------------------
# Lines
# ------------------------------------------------------------------------------------------


def test_line_distance_and_axis_angle():
    x = Line(np.array([1.0, 0.0, 0.0]), np.zeros(3))
    skew = Line(np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 0.25]))
    parallel = Line(np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.03, 0.04]))
    assert line_distance(x, skew) == pytest.approx(0.25)
    assert line_distance(x, parallel) == pytest.approx(0.05)
    assert line_distance(x, x) == 0.0
    assert axis_angle(x.direction, parallel.direction) == 0.0  # undirected
    assert axis_angle(x.direction, skew.direction) == pytest.approx(np.pi / 2)
    assert np.allclose(x.plucker, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    moved = skew.moved(pin.exp3(np.array([0.0, 0.0, 0.4])), np.array([0.1, 0.2, 0.3]))
    assert line_distance(moved, x.moved(pin.exp3(np.array([0.0, 0.0, 0.4])), [0.1, 0.2, 0.3])) == (
        pytest.approx(0.25)
    )


# ------------------------------------------------------------------------------------------
# Centre of stiffness and the invariant decomposition
# ------------------------------------------------------------------------------------------


def test_centre_closed_form_matches_least_squares(rng):
    for _ in range(20):
        S = rng.normal(size=(6, 6))
        K = S @ S.T * 100.0
        A, B = K[:3, :3], K[:3, 3:]
        M = np.stack([(A @ pin.skew(e)).ravel() for e in np.eye(3)], axis=1)
        offset = np.linalg.lstsq(M, B.ravel(), rcond=None)[0]
        assert np.allclose(centre_of_stiffness(K), -offset, atol=1e-10)


def test_centre_of_a_bushing_is_its_frame(rng):
    for _ in range(5):
        anchor = random_pose(rng, 0.1, 1.0)
        env = SpringEnvironment(
            [Bushing(anchor, anchor, rng.uniform(100, 5000, 3), rng.uniform(1, 50, 3))]
        )
        assert np.allclose(
            centre_of_stiffness(env.stiffness(pin.SE3.Identity())), anchor.translation, atol=1e-12
        )


def test_invariant_eigenscrews_reproduce_k():
    """Eigenscrews.twist/wrench: K t_i = λ_i w_i about K's own point (unloaded K)."""
    K = load_problem("problems/flexible_hinge.toml").environment.stiffness(pin.SE3.Identity())
    s = invariant_eigenscrews(K)
    for i in range(6):
        assert np.allclose(K @ s.twist(i), s.values[i] * s.wrench(i), atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_springs=st.integers(0, 3),
    n_bushings=st.integers(0, 2),
)
def test_invariant_decomposition_is_frame_invariant(seed, n_springs, n_bushings):
    """Same eigenvalues and world lines about another body point (with the preload term),
    in rotated axes and, with L in mm, in mm (values ÷ 1000)."""
    if n_springs + n_bushings == 0:
        n_springs = 1
    rng = np.random.default_rng(seed)
    env = _environment(rng, n_springs, n_bushings)
    pose = random_pose(rng, 0.02, 0.2)
    w, K = env.wrench_and_stiffness(pose)
    ref = invariant_eigenscrews(K, w)
    scale = max(np.abs(ref.values).max(), 1.0)

    offset = rng.normal(size=3) * 0.05  # gripper − other point b
    K_b = shift_stiffness(K, offset, w)
    w_b = shift_wrench(w, offset)
    at_b = invariant_eigenscrews(K_b, w_b)
    assert np.allclose(at_b.values, ref.values, atol=1e-7 * scale)
    assert np.allclose(at_b.center - offset, ref.center, atol=1e-9)

    R = pin.exp3(rng.normal(size=3))
    rotated = invariant_eigenscrews(rotate_stiffness(K, R), np.concatenate([R @ w[:3], R @ w[3:]]))
    assert np.allclose(rotated.values, ref.values, atol=1e-7 * scale)
    assert np.allclose(rotated.center, R @ ref.center, atol=1e-9)

    w_mm = np.concatenate([w[:3], 1e3 * w[3:]])
    in_mm = invariant_eigenscrews(_mm(K), w_mm, length_scale=50.0)
    assert np.allclose(1e3 * in_mm.values, ref.values, atol=1e-7 * scale)
    assert np.allclose(in_mm.center, 1e3 * ref.center, atol=1e-6)

    # Lines of well-separated eigenvalues are the same lines in the world.
    gaps = np.abs(ref.values[:, None] - ref.values[None, :]) + np.eye(6) * scale
    for i in np.flatnonzero(gaps.min(axis=1) > 1e-3 * scale):
        j = int(np.argmin(np.abs(at_b.values - ref.values[i])))
        assert line_distance(at_b.lines[j].moved(offset=-offset), ref.lines[i]) < 1e-6
        j = int(np.argmin(np.abs(rotated.values - ref.values[i])))
        assert line_distance(rotated.lines[j], ref.lines[i].moved(R)) < 1e-6


# ------------------------------------------------------------------------------------------
# Table II
# ------------------------------------------------------------------------------------------


def test_table_ii_labels():
    assert AxisClass("spring", "rotation").label == "torsion spring"
    assert AxisClass("spring", "translation").label == "linear spring"
    assert AxisClass("rigid", "screw").label == "rigid screw"
    assert AxisClass("free", "translation").label == "free translation"


@pytest.mark.parametrize("k", [100.0, 800.0, 5000.0])
def test_relative_thresholds_hold_from_100_to_5000_n_per_m(k):
    """A bushing with one soft rotation: the same classes whatever the overall stiffness."""
    anchor = pin.SE3(pin.exp3(np.array([0.2, 0.1, -0.3])), np.array([0.03, -0.08, 0.02]))
    ratio = k / 2000.0
    env = SpringEnvironment(
        [
            Bushing(
                anchor,
                anchor,
                ratio * np.array([2000.0, 3000.0, 4000.0]),
                ratio * np.array([2.0, 30.0, 20.0]),
            )
        ]
    )
    classes = classify_axes(invariant_eigenscrews(env.stiffness(pin.SE3.Identity())))
    assert [c.label for c in classes] == ["rigid translation"] * 3 + [
        "rigid rotation",
        "rigid rotation",
        "torsion spring",
    ]


def test_negative_and_tiny_eigenvalues_are_free():
    K = np.diag([1000.0, 1000.0, 1000.0, -1.0, 1e-9, 0.0])
    classes = classify_axes(invariant_eigenscrews(K))
    assert [c.compliance for c in classes] == ["rigid"] * 3 + ["free"] * 3
    assert all(
        c.compliance == "free" for c in classify_axes(invariant_eigenscrews(np.zeros((6, 6))))
    )


def test_screw_class():
    """A screw spring with pitch comparable to L is neither a translation nor a rotation."""
    n = np.array([0.0, 0.0, 1.0])
    K = _line_spring_k(1000.0, n, np.zeros(3), pitch=0.05) + np.diag([1, 1, 1, 0, 0, 0]) * 1e-3
    s = invariant_eigenscrews(K)
    classes = classify_axes(s)
    i = int(np.argmax(s.values))
    assert classes[i] == AxisClass("rigid", "screw")


# ------------------------------------------------------------------------------------------
# Pinocchio screw operations against verbatim copies of the hand-written ones they replaced
# ------------------------------------------------------------------------------------------


def _old_cross(a, b):
    return np.array(
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    )


def _old_moment(line):
    return old_cross3(line.point, line.direction)


def _old_plucker(line):
    return np.concatenate([line.direction, _old_moment(line)])


def _old_line_distance(a, b, parallel_tol=1e-9):
    cross = old_cross3(a.direction, b.direction)
    s = float(np.linalg.norm(cross))
    if s <= parallel_tol:
        return float(np.linalg.norm(old_cross3(a.direction, b.point - a.point)))
    return abs(float(a.direction @ _old_moment(b) + b.direction @ _old_moment(a))) / s


def _old_twist(screws, i):
    a, b = screws.vectors[:3, i], screws.vectors[3:, i] / screws.length_scale
    return np.concatenate([a - old_cross3(b, screws.center), b])


def _old_wrench(screws, i):
    f, m = screws.vectors[:3, i], screws.vectors[3:, i] * screws.length_scale
    return np.concatenate([f, m + old_cross3(screws.center, f)])


def _old_sym3(M):
    return 0.5 * (M + M.T)


def _old_centre(Ks, K, wrench):
    A = Ks[:3, :3]
    A2 = A @ A
    G = np.trace(A2) * np.eye(3) - A2
    C = A @ Ks[:3, 3:]
    g = np.array([C[2, 1] - C[1, 2], C[0, 2] - C[2, 0], C[1, 0] - C[0, 1]])
    w, U = np.linalg.eigh(G)
    keep = w > 1e-12 * max(float(w[-1]), 1e-300)
    inv = np.zeros(3)
    inv[keep] = 1.0 / w[keep]
    c = -(U @ (inv * (U.T @ g)))
    if keep.all():
        return c
    N = U[:, ~keep]
    K0 = old_shift_stiffness(K, -c, wrench)
    w0 = None if wrench is None else old_shift_wrench(wrench, -c)
    D0 = _old_sym3(K0[3:, 3:])
    E = np.stack(
        [(_old_sym3(old_shift_stiffness(K0, -u, w0)[3:, 3:]) - D0).ravel() for u in N.T], axis=1
    )
    t = np.linalg.lstsq(E, -D0.ravel(), rcond=1e-10)[0]
    return np.asarray(c + N @ t, dtype=float)


def _old_line_feet(screws):
    """The lines' points as the old ``_decompose`` computed them, from the public fields."""
    L = screws.length_scale
    f, r = screws.vectors[:3], screws.vectors[3:]
    ff = np.einsum("ij,ij->j", f, f)
    translational = screws.translational
    sign = np.where(translational, 1.0, -1.0)
    norm2 = np.where(translational, ff, 1.0 - ff)
    directions = np.where(translational, f, r) / np.sqrt(norm2)
    points = screws.center[:, None] + _old_cross(f, r) * (L * sign / norm2)
    return (points - np.einsum("ij,ij->j", points, directions) * directions).T


def _stiffness_samples(n=60, seed=20261216):
    """(K, wrench) of random spring environments at random poses, fixed seed; every fifth a
    single untensioned spring (rank-1 translational block: the centre's second branch)."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        if i % 5 == 0:
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            K = _line_spring_k(rng.uniform(100.0, 5000.0), direction, rng.normal(size=3) * 0.1)
            yield K, None
            continue
        env = _environment(rng, int(rng.integers(1, 4)), int(rng.integers(0, 2)))
        w, K = env.wrench_and_stiffness(random_pose(rng, 0.02, 0.2))
        yield K, w


def test_lines_match_the_hand_written_cross_products():
    rng = np.random.default_rng(20261217)
    for _ in range(500):
        scale = 10.0 ** rng.uniform(-3.0, 1.0)
        a = Line(*_unit_and_point(rng, scale))
        b = Line(*_unit_and_point(rng, scale))
        np.testing.assert_array_equal(a.moment, _old_moment(a))
        np.testing.assert_array_equal(a.plucker, _old_plucker(a))
        assert line_distance(a, b) == pytest.approx(_old_line_distance(a, b), rel=1e-12, abs=0.0)
        parallel = Line(a.direction, b.point)
        assert line_distance(a, parallel) == pytest.approx(
            _old_line_distance(a, parallel), rel=1e-12, abs=1e-12 * scale
        )


def _unit_and_point(rng, scale):
    d = rng.normal(size=3)
    return d / np.linalg.norm(d), rng.normal(size=3) * scale


def test_column_cross_matches_the_hand_written_one():
    rng = np.random.default_rng(20261218)
    for _ in range(300):
        a = rng.normal(size=(3, 6)) * 10.0 ** rng.uniform(-3.0, 3.0)
        b = rng.normal(size=(3, 6)) * 10.0 ** rng.uniform(-3.0, 3.0)
        old = _old_cross(a, b)
        # [a]× b through numpy's matmul: rounded once less or in another order (<= 1 ulp of |a||b|).
        bound = 1e-15 * np.linalg.norm(a, axis=0) * np.linalg.norm(b, axis=0)
        assert np.all(np.abs(_cross_columns(a, b) - old) <= bound)


def test_eigenscrew_screws_match_the_hand_written_shifts():
    for K, w in _stiffness_samples():
        np.testing.assert_array_equal(centre_of_stiffness(K, w), _old_centre(0.5 * (K + K.T), K, w))
        for screws in (eigenscrews(K), invariant_eigenscrews(K, w)):
            for i in range(6):
                np.testing.assert_array_equal(screws.twist(i), _old_twist(screws, i))
                np.testing.assert_array_equal(screws.wrench(i), _old_wrench(screws, i))
            np.testing.assert_allclose(screws.points, _old_line_feet(screws), rtol=0.0, atol=1e-12)


def test_a_stack_of_k_decomposes_as_each_k_alone():
    """The internals take stacks so the atlas decomposes two K in one pass; each slice must be
    the single K's decomposition bit for bit (the same products and LAPACK calls per matrix)."""
    samples = list(_stiffness_samples(n=40, seed=20261219))
    for (K1, w), (K2, _) in itertools.pairwise(samples):
        axes, translational = _invariant_axes(np.stack([K1, K2]), w, DEFAULT_LENGTH_SCALE)
        for k, K in enumerate((K1, K2)):
            alone = invariant_eigenscrews(K, w)
            np.testing.assert_array_equal(axes.values[k], alone.values)
            np.testing.assert_array_equal(axes.vectors[k], alone.vectors)
            assert translational[k] == alone.translational_stiffness
            np.testing.assert_array_equal(centre_of_stiffness(K, w), alone.center)
