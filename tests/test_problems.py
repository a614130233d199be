"""Problem files: loading, validation, and the physics each shipped problem promises."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safe_manip.config import (
    RENAMED_FIELDS,
    ControllerConfig,
    SensorConfig,
    sensor_mismatches,
    sensor_noise_bound,
)
from safe_manip.environment import Bushing, LineSpring, Membrane, RegionLimited
from safe_manip.exceptions import InvalidProblemError
from safe_manip.problems import ManipulationProblem, load_problem, problem_from_dict
from safe_manip.robot import Puma560
from safe_manip.spatial import stiffness_alpha, weighted_wrench_norm

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PROBLEMS_DIR = Path(__file__).resolve().parent.parent / "problems"
SHIPPED = sorted(PROBLEMS_DIR.glob("*.toml"))
W_MAX = 25.0  # [N], the paper's limit


def load(name: str) -> ManipulationProblem:
    return load_problem(PROBLEMS_DIR / f"{name}.toml")


def straight_path(goal: pin.SE3, s: float) -> pin.SE3:
    """Pose at fraction ``s`` of the straight path from the task origin to ``goal``."""
    return pin.SE3(pin.exp3(s * pin.log3(goal.rotation)), s * goal.translation)


def path_samples(goal: pin.SE3, n: int = 401) -> list[pin.SE3]:
    return [straight_path(goal, s) for s in np.linspace(0.0, 1.0, n)]


# ---------------------------------------------------------------------------- shipped problems


def test_all_problems_are_shipped() -> None:
    names = {p.stem for p in SHIPPED}
    assert names >= {
        "triangle_goal_a",
        "triangle_goal_b",
        "line_spring",
        "flexible_hinge",
        "membrane",
        "regions",
        "ur5_membrane",
        "panda_hinge",
    }


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_problem_loads(path: Path) -> None:
    problem = load_problem(path)
    assert problem.name == path.stem
    assert problem.source == str(path)
    assert problem.description
    assert problem.q0.shape == (problem.make_robot().n_joints,)
    assert not problem.q0.flags.writeable
    assert 0.0 < problem.duration <= 5.0  # keep closed-loop runs cheap
    assert problem.controller.dt == 1e-3
    assert problem.controller.safety.w_max == W_MAX
    assert problem.expect_reachable is not None
    # The declared sensor is the sensor (the loader refuses a mismatch).
    assert sensor_mismatches(problem.controller, problem.sensor) == []
    # The start is an equilibrium: the object rests at the task-frame origin.
    w0 = problem.environment.wrench(pin.SE3.Identity())
    assert np.linalg.norm(w0) < 1e-5
    # alpha is defined at the start (no problem leaves the rotational block empty).
    alpha0 = stiffness_alpha(problem.environment.stiffness(pin.SE3.Identity()))
    assert math.isfinite(alpha0)
    assert alpha0 > 0.0


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_expected_outcome_matches_the_wrench_along_the_path(path: Path) -> None:
    """Along the straight path, the limited ‖[f; m/L]‖ (and the paper's ‖Γ₆ w‖ with the local
    α) stays <= 0.8 w_max if reachable, and exceeds w_max if not."""
    problem = load_problem(path)
    length = problem.controller.safety.limit_length
    worst = worst_paper = 0.0
    for pose in path_samples(problem.goal):
        w, K = problem.environment.wrench_and_stiffness(pose)
        worst = max(worst, weighted_wrench_norm(w, length))
        worst_paper = max(worst_paper, weighted_wrench_norm(w, stiffness_alpha(K)))
    if problem.expect_reachable:
        assert worst <= 0.8 * W_MAX
        assert worst_paper <= 0.8 * W_MAX
    else:
        assert worst > W_MAX
        assert worst_paper > W_MAX


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_start_configuration_is_well_conditioned(path: Path) -> None:
    problem = load_problem(path)
    robot = problem.make_robot()
    q0 = problem.q0
    assert robot.within_limits(q0)
    assert not robot.is_singular(q0)
    if isinstance(robot, Puma560):
        assert abs(math.sin(q0[4])) > 0.2  # away from the wrist singularity
    assert robot.singular_values(q0)[-1] > 4 * robot.damping_threshold
    assert robot.condition_number(q0) < 20.0


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_straight_path_is_kinematically_feasible(path: Path) -> None:
    """Newton IK along the straight path stays within the limits and away from singularities."""
    problem = load_problem(path)
    robot = problem.make_robot()
    frame = problem.task_frame(robot)
    q = problem.q0.copy()
    for pose in path_samples(problem.goal, 60):
        target = frame * pose
        for _ in range(20):
            current = robot.fk(q)
            error = np.concatenate(
                [
                    target.translation - current.translation,
                    pin.log3(target.rotation @ current.rotation.T),
                ]
            )
            if np.linalg.norm(error) < 1e-10:
                break
            q = q + np.linalg.lstsq(robot.jacobian(q), error, rcond=None)[0]  # least norm
        assert np.linalg.norm(error) < 1e-8
        assert robot.within_limits(q)
        assert robot.singular_values(q)[-1] > 2 * robot.damping_threshold  # never damped
        if isinstance(robot, Puma560):
            assert abs(math.sin(q[4])) > 0.2


def test_task_frame_and_goal_in_world() -> None:
    problem = load("triangle_goal_b")
    robot = Puma560(tool=problem.tool)
    frame = problem.task_frame(robot)
    assert frame.isApprox(robot.fk(problem.q0))
    assert problem.goal_in_world(robot).isApprox(frame * problem.goal)
    # At qn with the default tool, task axes are world axes: the planar goal moves in world x-y.
    offset = problem.goal_in_world(robot).translation - frame.translation
    np.testing.assert_allclose(offset, [0.035, 0.04, 0.0], atol=1e-12)


# ---------------------------------------------------------------------------- calibration


def _weighted_norms(
    problem: ManipulationProblem, pose: pin.SE3, alphas: list[float]
) -> list[float]:
    w = problem.environment.wrench(pose)
    return [weighted_wrench_norm(w, a) for a in alphas]


def test_triangle_goal_a_is_within_the_limit_along_the_path() -> None:
    problem = load("triangle_goal_a")
    env = problem.environment
    alpha_start = stiffness_alpha(env.stiffness(pin.SE3.Identity()))
    alpha_goal = stiffness_alpha(env.stiffness(problem.goal))
    assert 0.0 < alpha_start < alpha_goal < 0.1  # [m]
    length = problem.controller.safety.limit_length
    for pose in path_samples(problem.goal):
        assert max(_weighted_norms(problem, pose, [alpha_start, alpha_goal])) <= 0.8 * W_MAX
        assert _weighted_norms(problem, pose, [length])[0] <= 0.8 * W_MAX  # the limit's metric
        assert np.max(env.element_forces(pose)) <= W_MAX
    assert problem.expect_reachable is True


def test_triangle_goal_b_is_beyond_the_limit() -> None:
    problem = load("triangle_goal_b")
    env = problem.environment
    alpha_start = stiffness_alpha(env.stiffness(pin.SE3.Identity()))
    alpha_goal = stiffness_alpha(env.stiffness(problem.goal))
    assert min(_weighted_norms(problem, problem.goal, [alpha_start, alpha_goal])) >= 1.15 * W_MAX
    # ... and in the limit's fixed metric ‖[f; m/L]‖.
    length = problem.controller.safety.limit_length
    assert _weighted_norms(problem, problem.goal, [length])[0] >= 1.15 * W_MAX
    # Even the force alone (any α) is beyond the limit.
    assert np.linalg.norm(env.wrench(problem.goal)[:3]) >= 1.15 * W_MAX
    assert problem.expect_reachable is False


def test_triangle_environments_are_identical_and_not_radial() -> None:
    a, b = load("triangle_goal_a"), load("triangle_goal_b")
    assert len(a.environment) == len(b.environment) == 3
    for sa, sb in zip(a.environment.elements, b.environment.elements, strict=True):
        assert isinstance(sa, LineSpring)
        assert isinstance(sb, LineSpring)
        np.testing.assert_array_equal(sa.anchor, sb.anchor)
        np.testing.assert_array_equal(sa.attachment, sb.attachment)
        assert sa.stiffness == sb.stiffness
        assert sa.rest_length == sb.rest_length
        # Moment arm about the centroid (the gripper point), and a pretension.
        u = (sa.anchor - sa.attachment) / np.linalg.norm(sa.anchor - sa.attachment)
        assert abs(np.cross(sa.attachment, u)[2]) > 1e-3  # [m]
        assert sa.rest_length < np.linalg.norm(sa.anchor - sa.attachment)
    K = a.environment.stiffness(pin.SE3.Identity())
    assert K[5, 5] > 0.3  # [N·m/rad] about z
    assert K[2, 2] > 10.0  # [N/m] out of plane, from the pretension


def test_line_spring_stiffest_axis_is_the_spring() -> None:
    problem = load("line_spring")
    K = problem.environment.stiffness(pin.SE3.Identity())
    values, vectors = np.linalg.eigh(0.5 * (K[:3, :3] + K[:3, :3].T))
    n = np.array([0.15, 0.1, 0.071])
    n /= np.linalg.norm(n)
    angle = math.degrees(math.acos(min(1.0, abs(float(vectors[:, -1] @ n)))))
    assert angle < 1.0
    # the paper's Eq. 17: 1617 N/m along the spring, 789.1 and 650.4 N/m across
    assert values == pytest.approx([650.4, 789.1, 1617.0], rel=0.01)


def test_flexible_hinge_is_compliant_along_z_at_the_gripper() -> None:
    problem = load("flexible_hinge")
    K = problem.environment.stiffness(pin.SE3.Identity())
    lever = 0.1  # [m], gripper to hinge line
    # Bending about the hinge line moves the gripper along z: 2 N·m/rad / 0.1² m² = 200 N/m.
    bend = np.array([0.0, 0.0, lever, 1.0, 0.0, 0.0])
    assert bend @ K @ bend / lever**2 == pytest.approx(200.0, rel=0.01)
    # With every other direction free (compliance), z is still about as soft.
    k_zz = 1.0 / np.linalg.inv(K)[2, 2]
    assert 180.0 <= k_zz <= 200.0
    # Every pure translation is stiff; the other rotations are tens of N·m/rad.
    assert np.min(np.linalg.eigvalsh(K[:3, :3])) >= 1000.0
    assert K[4, 4] >= 10.0
    assert K[5, 5] >= 10.0
    assert problem.goal.translation[2] < -0.01  # the goal bends the plate down
    # ... on the bending arc: bent, not stretched, so only a moment acts there.
    assert np.linalg.norm(problem.environment.wrench(problem.goal)[:3]) < 1e-3  # [N]


def test_membrane_stiffnesses() -> None:
    problem = load("membrane")
    K = problem.environment.stiffness(pin.SE3.Identity())
    values, vectors = np.linalg.eigh(0.5 * (K[:3, :3] + K[:3, :3].T))
    assert values[0] == pytest.approx(365.0, rel=1e-6)
    assert values[1:] == pytest.approx([1100.0, 1100.0], rel=1e-6)
    assert abs(vectors[2, 0]) == pytest.approx(1.0, abs=1e-9)  # softest along the normal z
    assert problem.goal.translation[2] <= -0.02  # press down a few cm


# ---------------------------------------------------------------------------- regions


def _dominant_kind(problem: ManipulationProblem, pose: pin.SE3) -> set[type]:
    active = problem.environment.active(pose)
    kinds = set()
    for element, on in zip(problem.environment.elements, active, strict=True):
        if on:
            inner = element.element if isinstance(element, RegionLimited) else element
            kinds.add(type(inner))
    return kinds


def test_regions_path_crosses_three_regions_without_jumps() -> None:
    problem = load("regions")
    env = problem.environment
    s_grid = np.linspace(0.0, 1.0, 601)
    sets = [tuple(env.active(straight_path(problem.goal, s))) for s in s_grid]
    distinct = list(dict.fromkeys(sets))
    assert len(distinct) >= 3
    # Each region is a different kind of constraint, in the intended order.
    kinds = []
    for i in range(1, len(sets)):
        if sets[i] != sets[i - 1] or i == 1:
            kinds.append(_dominant_kind(problem, straight_path(problem.goal, s_grid[i])))
    assert kinds == [{LineSpring}, {Membrane}, {Bushing}]
    # Locate each boundary by bisection; the wrench may change there by < 1 N.
    for i in range(1, len(sets)):
        if sets[i] == sets[i - 1]:
            continue
        lo, hi = s_grid[i - 1], s_grid[i]
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            if tuple(env.active(straight_path(problem.goal, mid))) == sets[i - 1]:
                lo = mid
            else:
                hi = mid
        w_before = env.wrench(straight_path(problem.goal, lo))
        w_after = env.wrench(straight_path(problem.goal, hi))
        assert np.linalg.norm(w_after[:3] - w_before[:3]) <= 1.0  # [N]
        assert np.linalg.norm(w_after[3:] - w_before[3:]) <= 0.05  # [N·m]


def test_regions_are_recognisable() -> None:
    problem = load("regions")
    env = problem.environment
    # R1, line spring: one translational axis (x) far stiffer than the other two.
    K1 = env.stiffness(straight_path(problem.goal, 1 / 6))
    t1 = np.linalg.eigvalsh(0.5 * (K1[:3, :3] + K1[:3, :3].T))
    assert t1[2] >= 10.0 * t1[1]
    # R2, membrane: one translational axis (z) far softer than the two in-plane ones.
    K2 = env.stiffness(straight_path(problem.goal, 1 / 2))
    t2 = np.linalg.eigvalsh(0.5 * (K2[:3, :3] + K2[:3, :3].T))
    assert t2[0] <= 0.1 * t2[1]
    assert t2[1] == pytest.approx(t2[2], rel=0.05)
    # R3, flexible hinge: bending about its line (∥ x) is soft, translations are stiff.
    pose3 = straight_path(problem.goal, 5 / 6)
    K3 = env.stiffness(pose3)
    hinge = problem.environment.elements[-1]
    assert isinstance(hinge, RegionLimited)
    assert isinstance(hinge.element, Bushing)
    axis_point = hinge.element.anchor.translation
    bend = np.concatenate([np.cross([1.0, 0.0, 0.0], pose3.translation - axis_point), [1, 0, 0]])
    assert bend @ K3 @ bend < 3.0  # [N·m/rad]
    assert np.min(np.linalg.eigvalsh(0.5 * (K3[:3, :3] + K3[:3, :3].T))) >= 1000.0


# ---------------------------------------------------------------------------- Python API


def _small_problem(**changes: Any) -> ManipulationProblem:
    base = load("membrane")
    return dataclasses.replace(base, **changes) if changes else base


def test_replace_keeps_and_revalidates() -> None:
    problem = _small_problem()
    longer = dataclasses.replace(problem, duration=2.5)
    assert longer.duration == 2.5
    assert longer.environment is problem.environment
    assert problem.replace(name="renamed").name == "renamed"
    bad_changes: list[tuple[dict[str, Any], str]] = [
        ({"duration": -1.0}, "duration"),
        ({"duration": float("nan")}, "duration"),
        ({"duration": 1e-4}, "duration"),  # shorter than one tick
        ({"duration": "long"}, "duration"),
        ({"q0": np.zeros(5)}, "q0"),
        ({"q0": [0.0, 0.0, math.inf, 0.0, 0.0, 0.0]}, "q0"),
        ({"name": ""}, "name"),
        ({"environment": None}, "environment"),
        ({"goal": np.eye(4)}, "goal"),
        ({"goal": pin.SE3(2.0 * np.eye(3), np.zeros(3))}, "goal.rotation"),
        ({"tool": "default"}, "tool"),
        ({"controller": {"dt": 1e-3}}, "controller"),
        ({"sensor": None}, "sensor"),
        ({"expect_reachable": "yes"}, "expect_reachable"),
        ({"description": 3}, "description"),
    ]
    for changes, key in bad_changes:
        with pytest.raises(InvalidProblemError) as info:
            dataclasses.replace(problem, **changes)
        assert info.value.key == key, changes
        assert info.value.path == problem.source
        assert problem.source in str(info.value)


def test_problem_can_be_built_in_python() -> None:
    env = load("membrane").environment
    problem = ManipulationProblem(
        name="pressed",
        environment=env,
        q0=[0.0, np.pi / 4, -np.pi, 0.0, np.pi / 4, 0.0],
        goal=pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.01])),
        duration=1.0,
        controller=ControllerConfig(dt=2e-3),
    )
    assert problem.source == "<python>"
    assert problem.tool is None
    assert problem.expect_reachable is None
    assert isinstance(problem.q0, np.ndarray)
    with pytest.raises(InvalidProblemError, match="<python>"):
        ManipulationProblem(
            name="x", environment=env, q0=np.zeros(6), goal=pin.SE3.Identity(), duration=0
        )


def test_readme_example_loads(tmp_path: Path) -> None:
    """The example in problems/README.md is a valid problem file."""
    readme = (PROBLEMS_DIR / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", readme, flags=re.DOTALL)
    assert blocks
    for i, block in enumerate(blocks):
        path = tmp_path / f"example_{i}.toml"
        path.write_text(block, encoding="utf-8")
        problem = load_problem(path)
        assert problem.tool is not None
        assert len(problem.environment) == 2


# ---------------------------------------------------------------------------- bad files

BASE_TOML = """\
name = "base"
description = "every feature of the format, once"
duration = 2.0
expect_reachable = true

[robot]
q0_deg = [0.0, 45.0, -180.0, 0.0, 45.0, 0.0]

[robot.tool]
translation = [0.0, 0.0, 0.1]
rotation = [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]

[goal]
translation = [0.0, 0.0, -0.01]
rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]

[[environment.elements]]
kind = "line_spring"
anchor = [0.0, 0.0, 0.2]
attachment = [0.0, 0.0, 0.0]
stiffness = 300.0
pretension = 1.0

[[environment.elements]]
kind = "bushing"
anchor = { translation = [0.0, -0.1, 0.0], rpy = [0.0, 0.0, 0.0] }
attachment = { translation = [0.0, -0.1, 0.0] }
k_translation = [2000.0, 2000.0, 4000.0]
k_rotation = [2.0, 30.0, 20.0]

[[environment.elements]]
kind = "membrane"
center = [0.0, 0.0, -0.02]
normal = [0.0, 0.0, 1.0]
normal_stiffness = 365.0
in_plane_stiffness = 1100.0
radius = 0.1
attachment = [0.0, 0.0, -0.02]
n_springs = 8
region = { kind = "half_space", point = [0.0, 0.0, 0.0], normal = [0.0, 0.0, -1.0] }

[[environment.elements]]
kind = "line_spring"
anchor = [0.2, 0.0, 0.0]
attachment = [0.0, 0.0, 0.0]
stiffness = 100.0
rest_length = 0.2
region = { kind = "box", lower = [-1.0, -1.0, -1.0], upper = [1.0, 1.0, 1.0] }

[controller]
dt = 1e-3

[controller.safety]
w_max = 25.0
sensor_filter_window = 10
noise_bound = 0.5

[controller.planning]
planner = "qp"
fast_path = true

[controller.estimator]
filter_window = 20

[sensor]
force_noise = 0.01
filter_window = 10
"""

# Each case: (text to replace in BASE_TOML, replacement, expected key path).
BAD_CASES = [
    pytest.param("duration = 2.0\n", "", "duration", id="missing key"),
    pytest.param('name = "base"\n', "", "name", id="missing name"),
    pytest.param("duration = 2.0", 'duration = "two"', "duration", id="wrong type"),
    pytest.param(
        "stiffness = 300.0",
        "stiffness = [300.0]",
        "environment.elements[0].stiffness",
        id="wrong type vector",
    ),
    pytest.param(
        "q0_deg = [0.0, 45.0, -180.0, 0.0, 45.0, 0.0]",
        "q0_deg = [0.0, 45.0]",
        "robot.q0_deg",
        id="wrong length",
    ),
    pytest.param(
        "q0_deg = [0.0, 45.0, -180.0",
        "q0_deg = [0.0, 45.0, nan",
        "robot.q0_deg[2]",
        id="non-finite q0",
    ),
    pytest.param(
        'kind = "bushing"',
        'kind = "rubber_band"',
        "environment.elements[1].kind",
        id="unknown element kind",
    ),
    pytest.param(
        "stiffness = 300.0",
        "stifness = 300.0",
        "environment.elements[0].stifness",
        id="unknown key",
    ),
    pytest.param(
        'name = "base"', 'name = "base"\nduraton = 3.0', "duraton", id="unknown top-level key"
    ),
    pytest.param(
        "w_max = 25.0", "wmax = 25.0", "controller.safety.wmax", id="unknown controller key"
    ),
    pytest.param(
        "stiffness = 300.0",
        "stiffness = nan",
        "environment.elements[0].stiffness",
        id="nan stiffness",
    ),
    pytest.param(
        "stiffness = 300.0",
        "stiffness = inf",
        "environment.elements[0].stiffness",
        id="inf stiffness",
    ),
    pytest.param(
        "stiffness = 300.0",
        "stiffness = -300.0",
        "environment.elements[0].stiffness",
        id="negative stiffness",
    ),
    pytest.param(
        "k_translation = [2000.0",
        "k_translation = [-2000.0",
        "environment.elements[1].k_translation[0]",
        id="negative bushing stiffness",
    ),
    pytest.param(
        "normal_stiffness = 365.0",
        "normal_stiffness = nan",
        "environment.elements[2].normal_stiffness",
        id="nan membrane stiffness",
    ),
    pytest.param(
        "in_plane_stiffness = 1100.0",
        "in_plane_stiffness = 100.0",
        "environment.elements[2].in_plane_stiffness",
        id="membrane too soft in plane",
    ),
    pytest.param(
        "pretension = 1.0",
        "pretension = 1000.0",
        "environment.elements[0].pretension",
        id="pretension too large",
    ),
    pytest.param(
        "pretension = 1.0",
        "pretension = 1.0\nrest_length = 0.1",
        "environment.elements[0].pretension",
        id="rest length and pretension",
    ),
    pytest.param(
        "[0, 1, 0], [0, 0, 1]]", "[0, 2, 0], [0, 0, 1]]", "goal.rotation", id="non-rotation matrix"
    ),
    pytest.param("[0, 0, 1]]", "[0, 0, -1]]", "goal.rotation", id="reflection"),
    pytest.param(
        "[0, 0, 1]]\n", "[0, 0, 1]]\nrpy = [0.0, 0.0, 0.0]\n", "goal.rpy", id="rotation and rpy"
    ),
    pytest.param(
        "[robot]\n",
        "[robot]\nq0 = [0.0, 0.78, -3.14, 0.0, 0.78, 0.0]\n",
        "robot.q0_deg",
        id="both q0 and q0_deg",
    ),
    pytest.param(
        "q0_deg = [0.0, 45.0, -180.0, 0.0, 45.0, 0.0]\n", "", "robot.q0", id="neither q0 nor q0_deg"
    ),
    pytest.param(
        'kind = "half_space"',
        'kind = "sphere"',
        "environment.elements[2].region.kind",
        id="unknown region kind",
    ),
    pytest.param(
        "lower = [-1.0, -1.0, -1.0]",
        "lower = [2.0, -1.0, -1.0]",
        "environment.elements[3].region.lower",
        id="box upside down",
    ),
    pytest.param(
        "normal = [0.0, 0.0, -1.0] }",
        "normal = [0.0, 0.0, 0.0] }",
        "environment.elements[2].region.normal",
        id="zero region normal",
    ),
    pytest.param(
        "w_max = 25.0", "w_max = -25.0", "controller.safety.w_max", id="bad controller value"
    ),
    pytest.param(
        'planner = "qp"', "planner = 3", "controller.planning.planner", id="bad controller type"
    ),
    pytest.param(
        "dt = 1e-3\n", "dt = 1e-3\nw_max = 25.0\n", "controller.w_max", id="flat controller key"
    ),
    pytest.param(
        "[controller.planning]",
        "[controller.qp]",
        "controller.qp",
        id="unknown controller table",
    ),
    pytest.param(
        "\nfilter_window = 10",
        "\nfilter_window = 10.5",
        "sensor.filter_window",
        id="bad sensor type",
    ),
    pytest.param("duration = 2.0", "duration = 1e-4", "duration", id="duration shorter than dt"),
    pytest.param(
        "dt = 1e-3\n",
        "dt = 1e-3\nwrench_filter_window = 10\n",
        "controller.wrench_filter_window",
        id="renamed controller key",
    ),
    pytest.param(
        "sensor_filter_window = 10",
        "sensor_filter_window = 1",
        "controller.safety.sensor_filter_window",
        id="sensor filter not declared",
    ),
    pytest.param(
        "noise_bound = 0.5",
        "noise_bound = 0.01",
        "controller.safety.noise_bound",
        id="noise bound too small",
    ),
    pytest.param(
        "[goal]\n",
        "[goal]\nplanar = [0.0, 0.0, 0.0]\n",
        "goal.translation",
        id="planar with translation",
    ),
    pytest.param(
        "expect_reachable = true",
        'expect_reachable = "yes"',
        "expect_reachable",
        id="expect_reachable not bool",
    ),
    pytest.param('name = "base"', 'name = "base', "<file>", id="malformed TOML"),
]


def _apply(text: str, old: str, new: str) -> str:
    assert text.count(old) >= 1, old
    return text.replace(old, new, 1)


def test_base_toml_is_valid(tmp_path: Path) -> None:
    path = tmp_path / "base.toml"
    path.write_text(BASE_TOML, encoding="utf-8")
    problem = load_problem(path)
    assert len(problem.environment) == 4
    assert problem.sensor.filter_window == 10
    assert problem.controller.safety.sensor_filter_window == 10
    assert problem.controller.estimator.filter_window == 20


@pytest.mark.parametrize(("old", "new", "key"), BAD_CASES)
def test_bad_file_names_file_and_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    path = tmp_path / "bad_problem.toml"
    path.write_text(_apply(BASE_TOML, old, new), encoding="utf-8")
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    assert info.value.key == key
    assert info.value.path == str(path)
    message = str(info.value)
    assert "bad_problem.toml" in message
    assert key in message


def test_wrench_filter_window_is_refused_naming_its_replacements(tmp_path: Path) -> None:
    """The old ``controller.wrench_filter_window`` is refused, naming the keys that replace it
    (the sensor's filter and the controller's own), whatever its value."""
    for value in (1, 200):
        path = tmp_path / f"old_schema_{value}.toml"
        text = _apply(BASE_TOML, "dt = 1e-3\n", f"dt = 1e-3\nwrench_filter_window = {value}\n")
        path.write_text(text, encoding="utf-8")
        with pytest.raises(InvalidProblemError) as info:
            load_problem(path)
        assert info.value.key == "controller.wrench_filter_window"
        message = str(info.value)
        assert "controller.safety.sensor_filter_window" in message
        assert "controller.estimator.filter_window" in message
        assert f"old_schema_{value}.toml" in message


@pytest.mark.parametrize(("old", "new"), sorted(RENAMED_FIELDS.items()))
def test_a_flat_controller_key_is_refused_naming_its_new_place(
    tmp_path: Path, old: str, new: str
) -> None:
    """Today's schema of ``[controller]`` (one flat table) fails naming where each key went."""
    path = tmp_path / "flat.toml"
    path.write_text(_apply(BASE_TOML, "dt = 1e-3\n", f"dt = 1e-3\n{old} = 1\n"), "utf-8")
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    assert info.value.key == f"controller.{old}"
    assert f"controller.{new}" in str(info.value)


@pytest.mark.parametrize("old", ["estimator", "excitation"])
def test_a_flat_kind_is_refused_naming_its_new_place(tmp_path: Path, old: str) -> None:
    """``estimator = "probe"`` (today's schema) names ``controller.estimator.kind``."""
    path = tmp_path / "flat.toml"
    text = _apply(BASE_TOML, "[controller.estimator]\nfilter_window = 20\n", "")
    text = _apply(text, "dt = 1e-3\n", f'dt = 1e-3\n{old} = "probe"\n')
    path.write_text(text, "utf-8")
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    assert info.value.key == f"controller.{old}"
    assert f"controller.{old}.kind" in str(info.value)


@pytest.mark.parametrize(("declared", "actual"), [(1, 10), (10, 1), (50, 200)])
def test_a_sensor_filter_mismatch_is_refused(tmp_path: Path, declared: int, actual: int) -> None:
    """The controller must be told the filter the readings come through: either way wrong."""
    controller = ControllerConfig().replace(safety={"sensor_filter_window": declared})
    sensor = SensorConfig(filter_window=actual)
    keys = [key for key, _ in sensor_mismatches(controller, sensor)]
    assert keys == ["controller.safety.sensor_filter_window"]
    assert (
        sensor_mismatches(controller.replace(safety={"sensor_filter_window": actual}), sensor) == []
    )
    path = tmp_path / "mismatch.toml"
    text = _apply(BASE_TOML, "sensor_filter_window = 10", f"sensor_filter_window = {declared}")
    text = _apply(text, "\nfilter_window = 10\n", f"\nfilter_window = {actual}\n")
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    assert info.value.key == "controller.safety.sensor_filter_window"
    assert f"sensor.filter_window = {actual}" in str(info.value)


def test_a_too_small_noise_bound_is_refused(tmp_path: Path) -> None:
    """``noise_bound`` must cover the sensor's noise after its filter, plus its bias."""
    sensor = SensorConfig(force_noise=0.05, torque_noise=0.0025, force_bias=0.1, filter_window=10)
    needed = sensor_noise_bound(sensor, 0.1)
    # 5σ of sqrt(3 σ_f² + 3 (σ_t/L)²) / √N, plus the bias's norm √3 · 0.1 N.
    sigma = math.sqrt(3 * 0.05**2 + 3 * (0.0025 / 0.1) ** 2) / math.sqrt(10)
    assert needed == pytest.approx(5 * sigma + math.sqrt(3) * 0.1, rel=1e-12)
    controller = ControllerConfig().replace(
        safety={"sensor_filter_window": 10, "limit_length": 0.1}
    )
    assert sensor_mismatches(controller.replace(safety={"noise_bound": needed}), sensor) == []
    too_small = controller.replace(safety={"noise_bound": 0.99 * needed})
    assert [key for key, _ in sensor_mismatches(too_small, sensor)] == [
        "controller.safety.noise_bound"
    ]
    # Both wrong: both named.
    both = too_small.replace(safety={"sensor_filter_window": 1})
    assert [key for key, _ in sensor_mismatches(both, sensor)] == [
        "controller.safety.sensor_filter_window",
        "controller.safety.noise_bound",
    ]
    path = tmp_path / "noisy.toml"
    text = _apply(BASE_TOML, "force_noise = 0.01", "force_noise = 0.5")  # needs ~1.37 N
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    assert info.value.key == "controller.safety.noise_bound"
    assert "noisy.toml" in str(info.value)
    covered = _apply(text, "noise_bound = 0.5", "noise_bound = 1.5")
    path.write_text(covered, encoding="utf-8")
    assert load_problem(path).controller.safety.noise_bound == 1.5


def test_element_not_a_table_names_the_element(tmp_path: Path) -> None:
    path = tmp_path / "bad_problem.toml"
    text = BASE_TOML.split("[[environment.elements]]")[0]
    text = text + "[environment]\nelements = [1.5]\n"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    assert info.value.key == "environment.elements[0]"


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "no_such_problem.toml"
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    assert info.value.key == "<file>"
    assert "no_such_problem.toml" in str(info.value)


def test_directory_instead_of_file(tmp_path: Path) -> None:
    with pytest.raises(InvalidProblemError, match=re.escape(str(tmp_path))):
        load_problem(tmp_path)


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE_TOML.replace("every", "\xe9very").encode("latin-1"))
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    assert info.value.key == "<file>"


# ---------------------------------------------------------------------------- fuzzing


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _toml_value(value: Any) -> str:
    """Inline TOML for a value (floats include nan/inf; tables become inline tables)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
        return "{" + items + "}"
    raise TypeError(type(value))


def to_toml(document: dict[str, Any]) -> str:
    return "".join(f"{_toml_key(k)} = {_toml_value(v)}\n" for k, v in document.items())


def _node_paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    paths = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            paths += _node_paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            paths += _node_paths(v, (*prefix, i))
    return paths


def _parent(document: Any, path: tuple[Any, ...]) -> Any:
    node = document
    for step in path[:-1]:
        node = node[step]
    return node


_plain_text = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_ ", max_size=8)
_weird_values = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-308, 0.0, -1.0, 10**30]),
    _plain_text,
    st.sampled_from(["line_spring", "bushing", "membrane", "half_space", "box", "qp"]),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.lists(st.integers(min_value=-5, max_value=5), min_size=3, max_size=3),
    st.dictionaries(st.sampled_from(["kind", "translation", "x"]), st.integers(), max_size=2),
)


@st.composite
def mutated_documents(draw: st.DrawFn) -> dict[str, Any]:
    document = tomllib.loads(BASE_TOML)
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        paths = _node_paths(document)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _parent(document, path)
        action = draw(st.sampled_from(["delete", "replace", "negate", "scale"]))
        current = parent[path[-1]]
        if action == "delete":
            del parent[path[-1]]
        elif action in ("negate", "scale") and isinstance(current, int | float):
            factor = -1.0 if action == "negate" else draw(st.sampled_from([1e300, 1e-300, 0.0]))
            parent[path[-1]] = current * factor
        else:
            parent[path[-1]] = draw(_weird_values)
    return document


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(document=mutated_documents())
def test_mutated_files_load_or_raise_problem_error(
    tmp_path: Path, document: dict[str, Any]
) -> None:
    path = tmp_path / "mutated.toml"
    path.write_text(to_toml(document), encoding="utf-8")
    try:
        problem = load_problem(path)
    except InvalidProblemError as exc:
        error = exc
    else:
        assert isinstance(problem, ManipulationProblem)
        return
    assert "mutated.toml" in str(error)
    assert error.key


@settings(max_examples=100, deadline=None)
@given(document=mutated_documents())
def test_mutated_dicts_build_or_raise_problem_error(document: dict[str, Any]) -> None:
    """Without the TOML round trip (values TOML cannot hold, e.g. nested non-table types)."""
    try:
        problem_from_dict(document, source="<fuzz>")
    except InvalidProblemError as exc:
        error = exc
    else:
        return
    assert error.path == "<fuzz>"


def test_toml_writer_round_trips() -> None:
    document = tomllib.loads(BASE_TOML)
    assert tomllib.loads(to_toml(document)) == document
    assert problem_from_dict(document).name == "base"
