"""The closed loop's lean tick (compiled environment, poses as arrays, the sensor's ring buffer,
recording into arrays) against its readable tick (``ClosedLoop(compiled=False)``: Pinocchio
SE3 actions, the elements' own ``state``), and the campaign's checker.

The two ticks compute the environment in another order of floating-point operations (~1e-16
relative); the closed loop carries such a difference along, and on the triangle goal B it grows
to ~5e-13 rad over the full 5 s (measured: a 1-ulp change of the wrench alone gives 2e-13). So
the runs are compared to 1e-12 rad in q and 1e-11 relative in the recorded wrench and K (the
differences measured over the full runs are ~1e-13 relative), with
identical statuses (a status flip would be a real difference, not rounding).
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pinocchio as pin
import pytest

import safe_manip as sm
from safe_manip.environment import LineSpring, SpringEnvironment
from safe_manip.environment.motion import AnchorPath
from safe_manip.loop import ClosedLoop
from safe_manip.manipulator import Status
from safe_manip.simulation import EpisodeRecorder
from safe_manip.validation.campaign import LIMIT_SLACK, SafetyChecker

PROBLEMS = pathlib.Path(__file__).resolve().parents[1] / "problems"


def _run(problem: sm.ManipulationProblem, compiled: bool) -> sm.Episode:
    loop = ClosedLoop(problem, compiled=compiled)
    recorder = EpisodeRecorder()
    loop.run([recorder])
    return recorder.episode(loop)


def _assert_same_episode(a: sm.Episode, b: sm.Episode) -> None:
    assert len(a) == len(b)
    assert np.array_equal(a.status, b.status)
    assert np.abs(a.q - b.q).max() <= 1e-12  # [rad]
    for name in ("wrench_true", "stiffness_true", "element_forces", "wrench"):
        x, y = getattr(a, name), getattr(b, name)
        scale = max(float(np.nanmax(np.abs(y))), 1.0)
        assert np.nanmax(np.abs(x - y)) <= 1e-11 * scale, name
    assert np.abs(a.pose - b.pose).max() <= 1e-12
    assert np.abs(a.energy - b.energy).max() <= 1e-9 * max(np.abs(b.energy).max(), 1e-3)


@pytest.mark.parametrize(
    ("name", "duration"),
    [("triangle_goal_b", 1.0), ("regions", 1.0), ("flexible_hinge", 0.6)],
)
def test_lean_tick_runs_the_readable_ticks_episode(name, duration):
    """Three line springs; region-limited membranes; a bushing — with the files' sensors."""
    problem = sm.load_problem(PROBLEMS / f"{name}.toml")
    problem = dataclasses.replace(problem, duration=duration)
    lean, readable = _run(problem, True), _run(problem, False)
    assert ClosedLoop(problem).environment.compiled
    _assert_same_episode(lean, readable)


def test_moving_anchors_rebuild_the_environment_only_while_they_move():
    problem = sm.load_problem(PROBLEMS / "triangle_goal_a.toml")
    path = AnchorPath(np.array([0.0, 0.1, 0.3]), np.array([[0, 0, 0], [0, 0, 0], [0.01, 0, 0]]))
    controller = problem.controller.replace(safety={"environment_speed": path.max_speed})
    problem = dataclasses.replace(
        problem, duration=0.5, anchor_paths={0: path}, controller=controller
    )
    lean, readable = _run(problem, True), _run(problem, False)
    _assert_same_episode(lean, readable)
    loop = ClosedLoop(problem)
    built = []

    class Watch:
        def observe(self, loop, record):
            built.append(record.environment)
            return False

    loop.run([Watch()], stop_at_goal=False)
    distinct = len({id(env) for env in built})
    # Still until 0.1 s, moving (a new environment each tick) until 0.3 s, then still.
    assert 195 <= distinct <= 205


def test_tick_record_parts_are_the_readable_values():
    problem = sm.load_problem(PROBLEMS / "triangle_goal_b.toml")
    loop = ClosedLoop(problem)
    records = []

    class Keep:
        def observe(self, loop, record):
            records.append(record)
            return record.k >= 20

    loop.run([Keep()])
    for record in records[::5]:
        fk = loop.robot.fk(record.q)
        assert np.array_equal(record.pose_world.homogeneous, fk.homogeneous)
        pose_task = loop.task_frame.actInv(fk)
        assert np.abs(record.transform_task - pose_task.homogeneous).max() <= 1e-15
        states = record.states
        assert len(states) == len(problem.environment)
        w = sum(s.wrench for s in states)
        w_world = sm.spatial.rotate_screw(w, loop.task_frame.rotation)
        assert np.abs(record.wrench_true - w_world).max() <= 1e-12 * np.abs(w_world).max()
        assert np.abs(record.element_force - [s.force for s in states]).max() <= 1e-12
        assert np.abs(record.element_energy - [s.energy for s in states]).max() <= 1e-12


def test_a_non_finite_joint_angle_is_refused_naming_q():
    problem = sm.load_problem(PROBLEMS / "triangle_goal_a.toml")
    loop = ClosedLoop(problem)
    loop.q = np.full(6, np.nan)
    with pytest.raises(sm.InvalidArgumentError, match="`q`"):
        loop.run([])


class _Result:
    """The part of a StepResult the checker reads."""

    def __init__(self, status: Status, qdot: np.ndarray | None = None) -> None:
        self.status = status
        self.alpha = 0.05
        self.qdot = np.zeros(6) if qdot is None else qdot
        self.twist = np.zeros(6)


def test_checker_reports_violations_in_tick_order():
    """The checks run over all ticks at the end, in the order a tick-by-tick check takes them."""
    problem = sm.load_problem(PROBLEMS / "triangle_goal_a.toml")
    loop = ClosedLoop(problem)
    checker = SafetyChecker(loop)
    w_max = loop.config.safety.w_max
    env = SpringEnvironment([LineSpring([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], 100.0)])
    q0 = np.array(loop.q)
    plan = [  # (status, force along x [N], q offset on joint 0 [rad], qdot)
        (Status.NORMAL, 0.5 * w_max, 0.0, None),
        (Status.NORMAL, 1.02 * w_max, 0.0, None),  # wrench and force limit
        (Status.GOAL_REACHED, 1.005 * w_max, 0.0, None),  # goal above the limit (within slack)
        (Status.NORMAL, 0.1 * w_max, 10.0, None),  # joint limit (reported at the tick before)
        (Status.NORMAL, 0.1 * w_max, 0.0, np.full(6, np.nan)),  # non-finite command: stops
    ]
    for k, (status, force, dq, qdot) in enumerate(plan):
        q = q0.copy()
        q[0] += dq
        pose = pin.SE3.Identity()
        row = np.concatenate(
            [
                pose.homogeneous.ravel(),
                pose.homogeneous.ravel(),
                [force, 0, 0, 0, 0, 0],
                np.eye(6).ravel(),
                [0.0],
                [force],
                [1.0],
            ]
        )
        record = sm.loop.TickRecord(
            k,
            k * loop.config.dt,
            q,
            row,
            sm.environment.kernels.row_layout(1),
            env,
            sm.loop.TickStates(env, pose),
            np.zeros(6),
            _Result(status, qdot),  # type: ignore[arg-type]
            0.0,
        )
        stop = checker.observe(loop, record)
        assert stop == (k == len(plan) - 1)
    outcome = checker.outcome(True)
    kinds = [(v["kind"], v["tick"]) for v in outcome.violations]
    assert kinds == [
        ("wrench_limit", 1),
        ("force_limit", 1),
        ("goal_above_limit", 2),
        ("joint_limit", 2),
        ("non_finite_command", 4),
    ]
    assert outcome.violations[3]["status"] == Status.GOAL_REACHED.value
    assert outcome.max_force_ratio == pytest.approx(1.02)
    assert 1.0 < outcome.force_ratio[2] <= LIMIT_SLACK
    assert outcome.ticks == len(plan)
