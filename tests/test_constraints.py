"""Constraint library (Algorithm 3), classify(), its invariance and robustness, the CLI."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_pose
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_data import PAPER_KINDS, paper_record, paper_stiffness

from safe_manip.cli import main
from safe_manip.constraints import (
    CONSTRAINT_KINDS,
    DEFAULT_LIBRARY,
    BlockAxes,
    ConstraintEstimate,
    FlexibleHingeConstraint,
    LibraryConstraint,
    MembraneConstraint,
    classify,
)
from safe_manip.eigenscrew import AxisThresholds, Line, axis_angle, line_distance
from safe_manip.environment import Bushing, LineSpring, Membrane, SpringEnvironment
from safe_manip.exceptions import InvalidArgumentError, SafeManipError
from safe_manip.problems import load_problem
from safe_manip.spatial import (
    apply_twist,
    pose_error,
    rotate_stiffness,
    shift_stiffness,
    shift_wrench,
)

MAX_ANGLE = math.radians(5.0)  # issue 5: direction error <= 5°
MAX_LINE_DISTANCE = 0.005  # [m], issue 5: hinge line within 5 mm

LINE_SPRING_N = np.array([0.15, 0.1, 0.071]) / np.linalg.norm([0.15, 0.1, 0.071])
X = np.array([1.0, 0.0, 0.0])
Z = np.array([0.0, 0.0, 1.0])
HINGE_LINE = Line(X, np.array([0.0, -0.1, 0.0]))  # flexible_hinge.toml, task frame
REGIONS_HINGE_LINE = Line(X, np.array([0.0, -0.09971888, -0.03746485]))  # regions.toml R3


def _mm(K: np.ndarray) -> np.ndarray:
    """K with lengths in mm: δw = −K δξ with f [N], m [N·mm], δp [mm], δθ [rad]."""
    return np.diag([1.0, 1.0, 1.0, 1e3, 1e3, 1e3]) @ K @ np.diag([1e-3] * 3 + [1.0] * 3)


def _world_line(estimate: ConstraintEstimate, pose: pin.SE3) -> Line:
    """The estimate's line in the task frame (K is about the gripper point, task axes)."""
    line = estimate.line
    assert line is not None
    return line.moved(offset=pose.translation)


def _regions_path(s: float) -> pin.SE3:
    problem = load_problem("problems/regions.toml")
    return apply_twist(pin.SE3.Identity(), s * pose_error(pin.SE3.Identity(), problem.goal))


# ------------------------------------------------------------------------------------------
# Acceptance: the shipped problems with the true K at the start pose
# ------------------------------------------------------------------------------------------


def test_line_spring_problem():
    K = load_problem("problems/line_spring.toml").environment.stiffness(pin.SE3.Identity())
    e = classify(K)
    assert e.kind == "linear_spring"
    assert axis_angle(e.axis, LINE_SPRING_N) <= MAX_ANGLE
    assert e.parameters["stiffness"] == pytest.approx(1617.0, rel=1e-6)
    # the paper's transverse stiffnesses (Eq. 17: 789.1, 650.4 N/m), averaged
    assert e.parameters["transverse_stiffness"] == pytest.approx(0.5 * (789.1 + 650.4), rel=1e-6)
    assert e.confidence == pytest.approx(math.log10(1617.0 / 789.1), abs=1e-6)  # 1617 vs 789


def test_flexible_hinge_problem():
    K = load_problem("problems/flexible_hinge.toml").environment.stiffness(pin.SE3.Identity())
    e = classify(K)
    assert e.kind == "flexible_hinge"
    assert axis_angle(e.axis, X) <= MAX_ANGLE
    assert line_distance(_world_line(e, pin.SE3.Identity()), HINGE_LINE) <= MAX_LINE_DISTANCE
    assert e.parameters["lever_arm"] == pytest.approx(0.1, rel=1e-9)
    assert e.parameters["bending_stiffness"] == pytest.approx(2.0, rel=1e-9)
    assert e.parameters["stiffness_at_reference"] == pytest.approx(200.0, rel=1e-9)  # Eq. 21
    # Bending (800 N/m at L = 5 cm) vs shear (2000 N/m): a 2.5× contrast, log10 2.5 = 0.4.
    assert e.confidence == pytest.approx(math.log10(2.5), abs=1e-6)


def test_membrane_problem():
    K = load_problem("problems/membrane.toml").environment.stiffness(pin.SE3.Identity())
    e = classify(K)
    assert e.kind == "membrane"
    assert axis_angle(e.axis, Z) <= MAX_ANGLE
    assert np.allclose(e.point, [0.0, 0.0, -0.02], atol=1e-9)  # the stylus tip
    assert e.parameters["normal_stiffness"] == pytest.approx(365.0, rel=1e-6)
    assert e.parameters["in_plane_stiffness"] == pytest.approx(1100.0, rel=1e-6)
    assert 0.4 < e.confidence < 0.6  # 1100 / 365 = 3×


# Along the straight path of regions.toml, away from the two region boundaries (s = 1/3, 2/3).
REGION_SAMPLES = [
    s for s in np.linspace(0.0, 1.0, 31) if min(abs(s - 1 / 3), abs(s - 2 / 3)) > 0.02
]


def test_regions_along_the_path():
    problem = load_problem("problems/regions.toml")
    env = problem.environment
    seen = set()
    for s in REGION_SAMPLES:
        pose = _regions_path(s)
        active = tuple(int(i) for i in np.flatnonzero(env.active(pose)))
        w, K = env.wrench_and_stiffness(pose)
        for e in (classify(K, w), classify(K)):  # with and without the preload term
            if active == (0, 1):  # R1: line spring along x
                assert e.kind == "linear_spring", s
                assert axis_angle(e.axis, X) <= MAX_ANGLE
            elif active == (2,):  # R2: horizontal membrane
                assert e.kind == "membrane", s
                assert axis_angle(e.axis, Z) <= MAX_ANGLE
            else:  # R3: flexible hinge about a line ∥ x
                assert active == (3,)
                assert e.kind == "flexible_hinge", s
                assert axis_angle(e.axis, X) <= MAX_ANGLE
                assert line_distance(_world_line(e, pose), REGIONS_HINGE_LINE) <= MAX_LINE_DISTANCE
        seen.add(active)
    assert seen == {(0, 1), (2,), (3,)}


# ------------------------------------------------------------------------------------------
# Every library entry on a synthetic environment
# ------------------------------------------------------------------------------------------

ANCHOR = pin.SE3(pin.exp3(np.array([0.4, -0.3, 0.2])), np.array([0.04, -0.03, 0.06]))
ANCHOR_X, ANCHOR_Z = ANCHOR.rotation[:, 0], ANCHOR.rotation[:, 2]


def _bushing(k_translation, k_rotation) -> np.ndarray:
    env = SpringEnvironment([Bushing(ANCHOR, ANCHOR, k_translation, k_rotation)])
    return env.stiffness(pin.SE3.Identity())


@pytest.mark.parametrize(
    ("kt", "kr", "kind", "axis"),
    [
        ([3000, 2500, 2000], [30, 40, 50], "rigid", None),
        ([3000, 2500, 20], [30, 40, 50], "prismatic", ANCHOR_Z),
        ([30, 20, 3000], [30, 40, 0.01], "planar", ANCHOR_Z),
        ([3000, 2500, 2000], [0, 0, 0], "ball", None),
        ([3000, 2500, 2000], [1, 40, 50], "flexible_hinge", ANCHOR_X),
    ],
)
def test_bushing_constraints(kt, kr, kind, axis):
    e = classify(_bushing(kt, kr))
    assert e.kind == kind
    if axis is None:
        assert e.axis is None
    else:
        assert axis_angle(e.axis, axis) < 1e-9
        # The guide, plane normal or hinge line passes through the bushing's frame.
        assert line_distance(e.line, Line(axis, ANCHOR.translation)) < 1e-9
    if kind == "ball":
        assert np.allclose(e.point, ANCHOR.translation, atol=1e-12)
    if kind == "flexible_hinge":
        assert e.parameters["bending_stiffness"] == pytest.approx(1.0, rel=1e-9)
        assert e.parameters["lever_arm"] == pytest.approx(
            np.linalg.norm(np.cross(ANCHOR_X, ANCHOR.translation)), rel=1e-9
        )
    assert 0.0 < e.confidence <= 1.0


def test_free():
    e = classify(np.zeros((6, 6)))
    assert e.kind == "free"
    assert e.confidence == 1.0
    assert e.axis is None
    weak = SpringEnvironment([LineSpring([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], 0.01)])
    assert classify(weak.stiffness(pin.SE3.Identity())).kind == "free"  # below 1 N/m


def test_preloaded_line_spring_off_the_gripper():
    """One stretched spring attached 3 cm from the gripper: its line, through the attachment."""
    anchor, attachment = np.array([0.2, 0.1, 0.05]), np.array([0.0, 0.03, 0.0])
    length = np.linalg.norm(anchor - attachment)
    env = SpringEnvironment([LineSpring(anchor, attachment, 1500.0, 0.9 * length)])
    w, K = env.wrench_and_stiffness(pin.SE3.Identity())
    assert np.linalg.norm(w[:3]) > 10.0  # loaded: K is asymmetric
    e = classify(K, w)
    n = (anchor - attachment) / length
    assert e.kind == "linear_spring"
    assert axis_angle(e.axis, n) < 1e-9
    assert line_distance(e.line, Line(n, attachment)) < 1e-9
    assert classify(K).kind == "linear_spring"


def test_tilted_membrane_with_a_long_stylus():
    normal = np.array([0.1, -0.05, 1.0])
    tip = np.array([0.01, 0.0, -0.04])
    env = SpringEnvironment([Membrane(tip, normal, 300.0, 1200.0, attachment=tip)])
    e = classify(env.stiffness(pin.SE3.Identity()))
    assert e.kind == "membrane"
    assert axis_angle(e.axis, normal) < 1e-9
    assert np.allclose(e.point, tip, atol=1e-12)


def test_unknown_reports_the_axis_classes():
    """Two held rotations and nothing else: no library entry has that pattern."""
    e = classify(_bushing([0, 0, 0], [30, 30, 0]))
    assert e.kind == "unknown"
    assert e.confidence == 0.0
    assert e.axis is None
    assert e.point is None
    assert sorted(c.label for c in e.axis_classes if c.compliance == "rigid") == [
        "rigid rotation",
        "rigid rotation",
    ]


def test_library_structure_and_custom_library():
    kinds = [entry.kind for entry in DEFAULT_LIBRARY]
    assert len(set(kinds)) == len(kinds)
    assert set(kinds) | {"unknown"} == set(CONSTRAINT_KINDS)
    assert all(isinstance(entry, LibraryConstraint) for entry in DEFAULT_LIBRARY)
    K = load_problem("problems/flexible_hinge.toml").environment.stiffness(pin.SE3.Identity())
    assert classify(K, library=[MembraneConstraint()]).kind == "unknown"
    assert (
        classify(K, library=[FlexibleHingeConstraint(max_lever=0.05)]).kind == "unknown"
    )  # r_l = 0.1
    assert classify(K, library=[FlexibleHingeConstraint(min_lever=0.05, max_lever=0.2)]).kind == (
        "flexible_hinge"
    )
    with pytest.raises(InvalidArgumentError, match="`library\\[0\\]`"):
        classify(K, library=[object()])  # type: ignore[list-item]
    with pytest.raises(InvalidArgumentError, match="`min_lever`"):
        FlexibleHingeConstraint(min_lever=0.2, max_lever=0.1)


def test_estimate_is_read_only():
    K = load_problem("problems/flexible_hinge.toml").environment.stiffness(pin.SE3.Identity())
    e = classify(K)
    assert not e.axis.flags.writeable
    assert not e.point.flags.writeable
    with pytest.raises(TypeError):
        e.parameters["lever_arm"] = 1.0  # type: ignore[index]


# ------------------------------------------------------------------------------------------
# Invariance (issue item 6): units, reference point, axes
# ------------------------------------------------------------------------------------------

CASES = [
    ("line_spring", 0.0),
    ("flexible_hinge", 0.0),
    ("membrane", 0.0),
    ("regions", 0.15),
    ("regions", 0.5),
    ("regions", 0.85),
]


def _case(name: str, s: float) -> tuple[pin.SE3, np.ndarray, np.ndarray]:
    pose = _regions_path(s) if name == "regions" else pin.SE3.Identity()
    w, K = load_problem(f"problems/{name}.toml").environment.wrench_and_stiffness(pose)
    return pose, w, K


def _same(
    a: ConstraintEstimate, b: ConstraintEstimate, tol: float, skip: tuple[str, ...] = ()
) -> None:
    assert a.kind == b.kind
    assert a.confidence == pytest.approx(b.confidence, abs=tol)
    assert a.axis_classes == b.axis_classes
    assert set(a.parameters) - set(skip) == set(b.parameters) - set(skip)
    for key in set(a.parameters) - set(skip):
        assert a.parameters[key] == pytest.approx(b.parameters[key], rel=tol, abs=tol * 1e-3)


@pytest.mark.parametrize(("name", "s"), CASES)
def test_millimetres(name, s):
    _, w, K = _case(name, s)
    ref = classify(K, w)
    e = classify(
        _mm(K), np.concatenate([w[:3], 1e3 * w[3:]]), thresholds=AxisThresholds(length_unit=1e-3)
    )
    _same(e, ref, 1e-6)
    if ref.axis is not None:
        assert axis_angle(e.axis, ref.axis) < 1e-6
    if ref.point is not None:
        assert np.allclose(1e-3 * e.point, ref.point, atol=1e-9)


@pytest.mark.parametrize(("name", "s"), CASES)
@pytest.mark.parametrize(
    "point", [[0.03, -0.02, 0.04], [-0.05, 0.08, -0.01], [0.0, -0.1, 0.0]], ids=str
)
def test_other_point_of_the_grasped_body(name, s, point):
    """K about a point b of the body: same kind and the same line in the world."""
    pose, w, K = _case(name, s)
    offset = -np.asarray(point)  # gripper − b
    K_b = shift_stiffness(K, offset, w)
    w_b = shift_wrench(w, offset)
    ref = classify(K, w)
    exact = classify(K_b, w_b)
    # The lever arm is measured from K's reference point, so it changes with it.
    _same(exact, ref, 1e-6, skip=("lever_arm", "stiffness_at_reference"))
    loose = classify(K_b)  # without the wrench: the preload term |f| |b| is not undone
    assert loose.kind == ref.kind
    if ref.axis is not None:
        assert axis_angle(exact.axis, ref.axis) < 1e-6
        assert axis_angle(loose.axis, ref.axis) < math.radians(0.5)
    if ref.line is not None:
        world = ref.line.moved(offset=pose.translation)
        assert line_distance(exact.line.moved(offset=pose.translation + point), world) < 1e-9
        assert line_distance(loose.line.moved(offset=pose.translation + point), world) < 1e-3


@pytest.mark.parametrize(("name", "s"), CASES)
def test_rotated_axes(name, s):
    _, w, K = _case(name, s)
    R = pin.exp3(np.array([0.7, -1.1, 0.4]))
    ref = classify(K, w)
    e = classify(rotate_stiffness(K, R), np.concatenate([R @ w[:3], R @ w[3:]]))
    _same(e, ref, 1e-6)
    if ref.axis is not None:
        assert axis_angle(e.axis, R @ ref.axis) < 1e-6
    if ref.point is not None:
        assert np.allclose(e.point, R @ ref.point, atol=1e-9)


# ------------------------------------------------------------------------------------------
# Robustness: random compositions of springs and bushings, bad input
# ------------------------------------------------------------------------------------------


@st.composite
def environments(draw):
    """1–5 springs and bushings at a random pose; hypothesis picks the structure (which
    stiffnesses vanish), a seeded generator the values, so that no value sits exactly on a
    threshold (where any classifier may flip on round-off)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n_springs = draw(st.integers(0, 3))
    n_bushings = draw(st.integers(0 if n_springs else 1, 2))
    elements = []
    for _ in range(n_springs):
        anchor = rng.normal(size=3) * 0.2
        attachment = rng.normal(size=3) * 0.03
        rest = rng.uniform(0.3, 1.0) * np.linalg.norm(anchor - attachment)
        elements.append(LineSpring(anchor, attachment, rng.uniform(100.0, 5000.0), rest))
    for _ in range(n_bushings):
        held_t = np.array(draw(st.lists(st.booleans(), min_size=3, max_size=3)))
        held_r = np.array(draw(st.lists(st.booleans(), min_size=3, max_size=3)))
        kt = rng.uniform(100.0, 5000.0, 3) * held_t
        kr = rng.uniform(0.1, 50.0, 3) * held_r
        elements.append(Bushing(random_pose(rng, 0.05, 0.5), random_pose(rng, 0.05, 0.5), kt, kr))
    return SpringEnvironment(elements), random_pose(rng, 0.02, 0.2), rng


def _check_estimate(e: ConstraintEstimate) -> None:
    assert e.kind in CONSTRAINT_KINDS
    assert 0.0 <= e.confidence <= 1.0
    assert e.axis is None or (
        np.all(np.isfinite(e.axis)) and np.linalg.norm(e.axis) == (pytest.approx(1.0, abs=1e-12))
    )
    assert e.point is None or np.all(np.isfinite(e.point))
    assert all(math.isfinite(v) for v in e.parameters.values())
    assert len(e.axis_classes) == 6
    assert np.all(np.isfinite(e.screws.values))
    assert np.all(np.isfinite(e.screws.center))
    assert all(np.all(np.isfinite(line.point)) for line in e.screws.lines)


@settings(max_examples=40, deadline=None)
@given(environments())
def test_random_compositions(case):
    env, pose, rng = case
    w, K = env.wrench_and_stiffness(pose)
    e = classify(K, w)
    _check_estimate(e)
    _check_estimate(classify(K))
    _check_estimate(classify(_mm(K), thresholds=AxisThresholds(length_unit=1e-3)))
    # Frame invariance holds for any K, not only the shipped ones.
    offset = rng.normal(size=3) * 0.05
    R = pin.exp3(rng.normal(size=3))
    moved = classify(
        rotate_stiffness(shift_stiffness(K, offset, w), R),
        np.concatenate([R @ w[:3], R @ (w[3:] + np.cross(offset, w[:3]))]),
    )
    assert moved.kind == e.kind
    if e.axis is not None:
        assert axis_angle(moved.axis, R @ e.axis) < 1e-6


# One bushing holding one translation, preloaded by 140 N, at a random pose (hypothesis found it:
# test_random_compositions with reproduce_failure('6.177.0', b'AEFBQQBBAQAAAQAAAA==')). Its
# translational block has one stiff axis (1942 N/m) and two that are zero but for round-off,
# whose ratio decided the rules (the same K read in a rotated, shifted frame was a membrane)
# until constraints.ROUND_OFF floored them.
_ROUND_OFF_CASE = {
    "K": np.array(
        [
            [
                263.7865483686904,
                -212.7509869523591,
                -629.330833046007,
                -10.988411126176413,
                33.81806789909632,
                -16.038340782592723,
            ],
            [
                -212.75098695235909,
                171.58942610651815,
                507.5723408873423,
                8.862450820899387,
                -27.275186573572114,
                12.935355694505438,
            ],
            [
                -629.3308330460071,
                507.57234088734236,
                1501.430986044133,
                26.215688292881193,
                -80.68172154555108,
                38.26359769974854,
            ],
            [
                -10.988411126176414,
                8.862450820899387,
                26.215688292881193,
                -5.455989365615595,
                -4.5053667729384586,
                -8.491914971238037,
            ],
            [
                33.81806789909633,
                -27.27518657357212,
                -80.68172154555108,
                -1.3467045729651914,
                -5.467661194568168,
                -2.2041567968851266,
            ],
            [
                -16.03834078259272,
                12.935355694505438,
                38.26359769974853,
                -1.831634197996066,
                -0.040050214258429584,
                -2.814285130121299,
            ],
        ]
    ),
    "wrench": np.array(
        [
            -51.951296614044566,
            41.900126054360285,
            123.94321461092929,
            2.1641065826266965,
            -6.660280773241972,
            3.158662199973267,
        ]
    ),
    "offset": np.array([0.007547466147787634, -0.01208570071580851, 0.04938194720473471]),
    "rotation": np.array(
        [
            [0.3081931478869079, 0.3904183153242974, -0.8675197534666839],
            [-0.600714249448113, -0.6272414712164012, -0.4956919681579224],
            [-0.7376715896017338, 0.673900345633998, 0.04121832176143414],
        ]
    ),
}


def test_round_off_zeros_do_not_decide_the_kind():
    case = _ROUND_OFF_CASE
    K, w, offset, R = case["K"], case["wrench"], case["offset"], case["rotation"]
    e = classify(K, w)
    moved = classify(
        rotate_stiffness(shift_stiffness(K, offset, w), R),
        np.concatenate([R @ w[:3], R @ (w[3:] + np.cross(offset, w[:3]))]),
    )
    assert moved.kind == e.kind, (e.kind, moved.kind)


@pytest.mark.parametrize(
    "K",
    [np.full((6, 6), np.nan), np.diag([1.0, 1, 1, 1, 1, -np.inf]), np.eye(3), [[1.0] * 6] * 5, "K"],
    ids=["nan", "inf", "3x3", "5x6", "text"],
)
def test_bad_stiffness_raises_naming_k(K):
    with pytest.raises(InvalidArgumentError, match="`K`") as info:
        classify(K)
    assert isinstance(info.value, SafeManipError)


def test_bad_wrench_and_thresholds_raise_naming_them():
    with pytest.raises(InvalidArgumentError, match="`wrench`"):
        classify(np.eye(6), np.zeros(3))
    with pytest.raises(InvalidArgumentError, match="`thresholds`"):
        classify(np.eye(6), thresholds={"gamma_r": 0.4})  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------


def test_cli_classify(capsys):
    assert main(["classify", "problems/flexible_hinge.toml"]) == 0
    out = capsys.readouterr().out
    assert "eigenvectors (columns)" in out
    assert "pitches h = f·m/|f|²" in out
    assert "recognised constraint: flexible_hinge" in out
    assert "lever_arm" in out
    assert "bending_stiffness" in out


def test_cli_classify_along_the_path(capsys):
    assert main(["classify", "problems/regions.toml", "--path", "7"]) == 0
    out = capsys.readouterr().out
    for kind in ("linear_spring", "membrane", "flexible_hinge"):
        assert f": {kind} (" in out
    assert main(["classify", "problems/missing.toml"]) == 2


# ------------------------------------------------------------------------------------------
# The paper's own measured stiffnesses (section VI-B, Eqs. 16–25; tests/data)
# ------------------------------------------------------------------------------------------

# The axes the paper reports: the bold columns of Eqs. 16, 20, 23 (force part for a
# translation, moment part for a rotation).
PAPER_AXES = {
    "linear_spring": np.array([-0.648, -0.734, 0.200]),  # Eq. 16, column 1: the spring
    "flexible_hinge": np.array([0.655, 0.007, 0.753]),  # Eq. 20, column 6: the xz diagonal
    "membrane": np.array([-0.269, 0.003, 0.961]),  # Eq. 23, column 3: the normal (≈ z)
}


def _paper_rotations(n: int = 8) -> list[np.ndarray]:
    rng = np.random.default_rng(1617)
    return [pin.exp3(rng.normal(size=3)) for _ in range(n)]


@pytest.mark.parametrize("kind", PAPER_KINDS)
def test_the_papers_measured_stiffness_is_recognised(kind):
    """Algorithm 3 on K = V Λ V⁻¹ rebuilt from the printed data: the paper says all three
    were recognised (line spring, flexible hinge, membrane), with the axes it reports."""
    e = classify(paper_stiffness(kind))
    assert e.kind == kind
    assert axis_angle(e.axis, PAPER_AXES[kind]) <= MAX_ANGLE
    assert 0.0 < e.confidence <= 1.0
    if kind == "flexible_hinge":  # "the most compliant axis is a vector in the xz diagonal"
        assert axis_angle(e.axis, np.array([1.0, 0.0, 1.0])) <= math.radians(10.0)
        assert e.parameters["bending_stiffness"] == pytest.approx(0.344, rel=0.01)  # Eq. 21
        assert e.parameters["translational_stiffness"] == pytest.approx(200.3, rel=0.01)
    if kind == "linear_spring":
        assert e.parameters["stiffness"] == pytest.approx(1617.0, rel=0.01)  # Eq. 17
        assert e.parameters["transverse_stiffness"] == pytest.approx(0.5 * (789.1 + 650.4), 0.01)
    if kind == "membrane":
        assert axis_angle(e.axis, Z) <= math.radians(20.0)  # "the least stiff direction is z"
        assert e.parameters["normal_stiffness"] == pytest.approx(365.2, rel=0.01)  # Eq. 24


@pytest.mark.parametrize("kind", PAPER_KINDS)
def test_the_papers_stiffness_under_rotations_and_millimetres(kind):
    """The paper's K is about an unknown reference point, so it is moved by rotations (and
    units), not by point shifts: the same kind and the rotated axis."""
    K = paper_stiffness(kind)
    ref = classify(K)
    for R in _paper_rotations():
        e = classify(rotate_stiffness(K, R))
        assert e.kind == kind
        assert axis_angle(e.axis, R @ ref.axis) < 1e-6
        assert e.confidence == pytest.approx(ref.confidence, abs=1e-9)
    e = classify(_mm(K), thresholds=AxisThresholds(length_unit=1e-3))
    assert e.kind == kind
    assert axis_angle(e.axis, ref.axis) < 1e-6


def test_what_the_printed_data_are_like():
    """Why a literal Algorithm 3 on the frame-invariant decomposition fails on them."""
    hinge, membrane = paper_stiffness("flexible_hinge"), paper_stiffness("membrane")
    # Indefinite: the printed negative eigenvalues survive in the symmetric part.
    assert np.linalg.eigvalsh(0.5 * (hinge + hinge.T))[0] == pytest.approx(-1.78, abs=0.01)
    assert np.linalg.eigvalsh(0.5 * (membrane + membrane.T))[0] == pytest.approx(-3.27, abs=0.01)
    # The generalized (Patterson–Lipkin) eigenscrews of the hinge come out complex.
    delta = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])
    values = np.linalg.eigvals(delta @ hinge)
    assert np.max(np.abs(values.imag)) == pytest.approx(13.6, abs=0.05)
    # A literal "min(R) ≪ avg(R)" on the signed values: avg(R) = −0.075 < min's 0.344.
    assert np.mean(paper_record("flexible_hinge")["values"][3:]) == pytest.approx(-0.075, abs=1e-3)
    # The printed pitches do not follow from the printed vectors (29.2 printed, −23.9 here).
    V = np.array(paper_record("linear_spring")["vectors"])
    h = V[:3, 3] @ V[3:, 3] / (V[:3, 3] @ V[:3, 3])
    assert h == pytest.approx(-23.9, abs=0.05)
    assert paper_record("linear_spring")["pitches"][3] == pytest.approx(29.18, abs=0.01)


@pytest.mark.parametrize("kind", PAPER_KINDS)
def test_block_axes_reproduce_the_printed_eigenvalues(kind):
    """T (translations, rotations held) and R (rotations, translations free) are the printed
    translational and rotational eigenvalues within 1 %: the reading Algorithm 3 sees."""
    e = classify(paper_stiffness(kind))
    printed = np.array(paper_record(kind)["values"])
    blocks = BlockAxes.from_stiffness(
        0.5 * (paper_stiffness(kind) + paper_stiffness(kind).T), np.zeros(3)
    )
    np.testing.assert_allclose(np.sort(blocks.t_values), np.sort(printed[:3]), rtol=1e-2)
    np.testing.assert_allclose(np.sort(blocks.r_values), np.sort(printed[3:]), rtol=1e-2)
    assert e.screws.asymmetry < 0.01


# Measured with seed 20261215: line spring 197/200, hinge 200/200, membrane 200/200.
PAPER_NOISE_DRAWS = 200
PAPER_NOISE_MIN_RATE = 0.95


@pytest.mark.parametrize("kind", PAPER_KINDS)
def test_the_papers_stiffness_with_5_percent_noise(kind):
    """Every entry of K multiplied by (1 + 0.05 ε), ε ~ N(0, 1), seeded: still recognised in
    at least 95 % of 200 draws."""
    K = paper_stiffness(kind)
    rng = np.random.default_rng(20261215)
    hits = 0
    for _ in range(PAPER_NOISE_DRAWS):
        e = classify(K * (1.0 + 0.05 * rng.standard_normal((6, 6))))
        hits += e.kind == kind and axis_angle(e.axis, PAPER_AXES[kind]) <= math.radians(15.0)
    assert hits >= PAPER_NOISE_MIN_RATE * PAPER_NOISE_DRAWS, hits


def test_rules_run_in_library_order():
    """The paper's hinge also shows a membrane's translations (two ≈ stiff, one ≪): the hinge
    rule runs first, and the membrane is reported as an alternative."""
    kinds = [entry.kind for entry in DEFAULT_LIBRARY]
    assert kinds.index("flexible_hinge") < kinds.index("membrane")
    assert kinds.index("planar") < kinds.index("flexible_hinge")
    e = classify(paper_stiffness("flexible_hinge"))
    assert e.kind == "flexible_hinge"
    assert "membrane" in dict(e.alternatives)


def _block_axes_one_by_one(K_centre: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, ...]:
    """BlockAxes written axis by axis (each direction oriented, each line's point computed
    alone), as the reference of the vectorised reading."""
    A, B, D = K_centre[:3, :3], K_centre[:3, 3:], K_centre[3:, 3:]
    tv, tu = np.linalg.eigh(A)
    a_top = max(float(np.max(np.abs(tv))), 1e-300)
    keep = np.abs(tv) > 1e-9 * a_top
    inv = np.zeros(3)
    inv[keep] = 1.0 / tv[keep]
    A_pinv = (tu * inv) @ tu.T
    S = D - B.T @ A_pinv @ B
    rv, ru = np.linalg.eigh(0.5 * (S + S.T))

    def oriented(v):
        u = np.array(v, dtype=float)
        u /= np.linalg.norm(u)
        return -u if u[np.argmax(np.abs(u))] < 0.0 else u

    def feet(directions, points):
        return points - np.einsum("ij,ij->i", points, directions)[:, None] * directions

    t_dirs = np.array([oriented(u) for u in tu.T])
    t_points = [
        centre + (np.cross(d, B.T @ d) / value if abs(value) > 1e-9 * a_top else np.zeros(3))
        for value, d in zip(tv.tolist(), t_dirs, strict=True)
    ]
    r_dirs = np.array([oriented(u) for u in ru.T])
    deltas = [-A_pinv @ (B @ u) for u in r_dirs]
    r_points = [centre + np.cross(u, delta) for u, delta in zip(r_dirs, deltas, strict=True)]
    r_pitches = [float(u @ delta) for u, delta in zip(r_dirs, deltas, strict=True)]
    return (
        tv,
        t_dirs,
        feet(t_dirs, np.array(t_points)),
        rv,
        r_dirs,
        feet(r_dirs, np.array(r_points)),
        np.array(r_pitches),
    )


@settings(max_examples=60, deadline=None)
@given(environments())
def test_block_axes_equal_their_axis_by_axis_reading(case):
    env, pose, _ = case
    w, K = env.wrench_and_stiffness(pose)
    for wrench in (w, None):
        screws = classify(K, wrench).screws
        K_centre = shift_stiffness(K, -screws.center, wrench)
        K_centre = 0.5 * (K_centre + K_centre.T)
        blocks = BlockAxes.from_stiffness(K_centre, screws.center)
        expected = _block_axes_one_by_one(K_centre, screws.center)
        for field, value in zip(BlockAxes._fields, expected, strict=True):
            np.testing.assert_array_equal(getattr(blocks, field), value, err_msg=field)
