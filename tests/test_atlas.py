"""StiffnessAtlas (Algorithm 2): regions from a stream of K."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import safe_manip as sm
from safe_manip.atlas import StiffnessAtlas, screws_match
from safe_manip.spatial import apply_twist, pose_error


def _path(problem: sm.ManipulationProblem, n: int = 200, back: bool = False):
    error = pose_error(pin.SE3.Identity(), problem.goal)
    s = np.linspace(0.0, 1.0, n)
    if back:
        s = np.concatenate([s, s[::-1]])
    for fraction in s:
        pose = apply_twist(pin.SE3.Identity(), error * fraction)
        wrench, K = problem.environment.wrench_and_stiffness(pose)
        yield pose, K, wrench


def test_regions_are_each_discovered_once_with_the_right_label():
    """regions.toml crosses a line spring, a membrane and a flexible hinge (its comments)."""
    problem = sm.load_problem("problems/regions.toml")
    atlas = StiffnessAtlas()
    active = []
    for pose, K, wrench in _path(problem):
        region = atlas.update(pose, K, wrench)
        active.append(None if region is None else region.index)
    assert atlas.labels == ["linear_spring", "membrane", "flexible_hinge"]
    seen = [i for i in active if i is not None]
    assert seen == sorted(seen)  # visited in order, never back
    assert all(len(region.poses) >= 10 for region in atlas.regions)


def test_returning_to_a_region_matches_it_again():
    problem = sm.load_problem("problems/regions.toml")
    atlas = StiffnessAtlas()
    for pose, K, wrench in _path(problem, back=True):
        atlas.update(pose, K, wrench)
    assert atlas.labels == ["linear_spring", "membrane", "flexible_hinge"]
    assert atlas.active is atlas.regions[0]


def test_one_outlier_does_not_open_a_region():
    problem = sm.load_problem("problems/line_spring.toml")
    atlas = StiffnessAtlas(confirm=3)
    stream = list(_path(problem, n=30))
    for i, (pose, K, wrench) in enumerate(stream):
        if i == 15:
            K = np.diag([50.0, 3000.0, 10.0, 1.0, 0.1, 2.0])  # a wild estimate
            wrench = None
        atlas.update(pose, K, wrench)
    assert atlas.labels == ["linear_spring"]


def test_eq14_match_is_sign_free_and_scale_aware():
    s = np.array([[1.0], [0.0], [0.0], [0.0], [0.0], [0.0]]) * 100.0
    assert screws_match(s, -s, 0.25)
    assert screws_match(s, 1.2 * s, 0.25)
    assert not screws_match(s, 2.0 * s, 0.25)


def test_a_repeated_eigenvalue_matches_in_any_basis_of_its_eigenspace():
    """Two equal stiffnesses (a hinge's 2000, 2000 N/m): an estimate may return any basis of
    their plane; Eq. 14 per vector fails for a basis turned by 30°, the eigenspace form not."""
    turn = pin.exp3(np.array([0.0, 0.0, np.radians(30.0)]))
    region = np.zeros((6, 3))
    region[:3, :3] = np.diag([2000.0, 2000.0, 4000.0])
    local = region.copy()
    local[:3, :2] = turn @ region[:3, :2]
    assert screws_match(region, local, 0.25)
    distinct = region.copy()
    distinct[1, 1] = 1000.0  # no longer repeated: the direction counts again
    turned = distinct.copy()
    turned[:3, :2] = turn @ distinct[:3, :2]
    assert not screws_match(distinct, turned, 0.25)


def test_soft_axes_are_compared_to_the_estimate_accuracy():
    """A 30 N/m axis among 800 N/m ones, off by 30° (an estimate's error of a few % of ‖K‖):
    Eq. 14 as written rejects it; with the accuracy floor (10 % of the stiffest) it matches,
    and a stiff axis off by as much still does not."""
    tilt = pin.exp3(np.array([np.radians(30.0), 0.0, 0.0]))
    turn = pin.exp3(np.array([0.0, 0.0, np.radians(30.0)]))
    region = np.zeros((6, 3))
    region[:3, :3] = np.diag([800.0, 400.0, 30.0])
    soft = region.copy()
    soft[:3, 2] = tilt @ region[:3, 2]
    assert not screws_match(region, soft, 0.25)
    assert screws_match(region, soft, 0.25, floor=0.1)
    stiff = region.copy()
    stiff[:3, 0] = turn @ region[:3, 0]
    assert not screws_match(region, stiff, 0.25, floor=0.1)


# Issue 5's acceptance (paper section VI.B) on the online estimate in closed loop, each
# problem's default sensor noise and filter.
@pytest.mark.parametrize(
    ("name", "labels"),
    [
        pytest.param(
            "regions",
            ["linear_spring", "membrane", "flexible_hinge"],
            marks=pytest.mark.xfail(
                strict=True,
                reason="issue 11 regression, open: with raw readings, the 20-sample planning "
                "filter and the start-up lag check the online atlas opens the membrane region "
                "twice (line spring, membrane, membrane, hinge)",
            ),
        ),
        ("line_spring", ["linear_spring"]),
        ("flexible_hinge", ["flexible_hinge"]),
        ("membrane", ["membrane"]),
    ],
)
def test_the_online_atlas_finds_each_region_once(name, labels):
    episode = sm.simulate(sm.load_problem(f"problems/{name}.toml"))
    assert episode.reached_goal
    assert episode.atlas.labels == labels


def test_bad_stiffness_is_named():
    with pytest.raises(sm.InvalidArgumentError, match="`stiffness`"):
        StiffnessAtlas().update(pin.SE3.Identity(), np.full((6, 6), np.nan))


def test_manipulator_exposes_the_atlas_and_the_constraint():
    problem = sm.load_problem("problems/flexible_hinge.toml")
    robot = sm.Puma560(tool=problem.tool)
    task = problem.task_frame(robot)
    config = problem.controller.replace(estimator={"kind": "probe", "filter_window": 1})
    manip = sm.SafeManipulator(robot, task * problem.goal, config)
    q = problem.q0.copy()
    result = None
    for _ in range(3200):
        pose = task.actInv(robot.fk(q))
        wrench = sm.spatial.rotate_screw(problem.environment.wrench(pose), task.rotation)
        result = manip.step(q, wrench)
        if result.status is sm.Status.GOAL_REACHED:
            break
        q = q + result.qdot * config.dt
    assert manip.atlas.labels == ["flexible_hinge"]
    assert result is not None
    assert result.constraint is None or result.constraint.kind == "flexible_hinge"
