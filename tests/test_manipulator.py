"""SafeManipulator.step(): bad measurements, statuses, config validation, nothing non-finite."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import safe_manip as sm
from safe_manip.manipulator import BadMeasurementError


def _probed_manipulator(config: sm.ControllerConfig | None = None) -> sm.SafeManipulator:
    """A manipulator whose estimator already holds a stiffness (probe skipped)."""
    robot = sm.Puma560()
    goal = robot.fk(robot.qn) * pin.SE3(np.eye(3), np.array([0.02, 0.01, 0.0]))
    config = (config or sm.ControllerConfig()).replace(
        estimator={"kind": "probe"}, safety={"lag_check": False}
    )
    manip = sm.SafeManipulator(robot, goal, config)
    estimator = manip.estimator
    assert isinstance(estimator, sm.estimation.ProbeEstimator)
    estimator._K = np.diag([600.0, 600.0, 600.0, 3.0, 3.0, 3.0])
    estimator._ready = True
    return manip


@pytest.mark.parametrize(
    ("q", "wrench", "culprit"),
    [
        (np.full(6, np.nan), np.zeros(6), "q"),
        (np.array([0, 0, 0, np.inf, 0, 0]), np.zeros(6), "q"),
        (np.zeros(5), np.zeros(6), "q"),
        ("not a vector", np.zeros(6), "q"),
        (None, np.zeros(6), "q"),
        (None, None, "q"),
        (np.zeros(6) + 0.5, np.array([1, 2, np.nan, 0, 0, 0]), "wrench"),
        (np.zeros(6) + 0.5, np.zeros((6, 1)), "wrench"),
        (np.zeros(6) + 0.5, np.full(6, -np.inf), "wrench"),
        (np.zeros(6) + 0.5, np.full(6, 1e300), "wrench"),  # beyond the sensor range
    ],
)
def test_bad_measurement_holds_still_and_says_why(q, wrench, culprit):
    manip = _probed_manipulator()
    result = manip.step(q, wrench)
    assert result.status is sm.Status.HOLD_BAD_MEASUREMENT
    assert np.array_equal(result.qdot, np.zeros(6))
    assert f"`{culprit}`" in result.message
    assert np.all(np.isfinite(result.twist))
    assert np.all(np.isfinite(result.predicted_wrench))


def test_bad_measurement_raises_when_asked():
    manip = _probed_manipulator(sm.ControllerConfig().replace(guard={"raise_on_bad_input": True}))
    with pytest.raises(BadMeasurementError, match="wrench"):
        manip.step(manip.robot.qn, np.full(6, np.nan))


@settings(max_examples=60, deadline=None)
@given(arrays(float, 6, elements=st.floats(allow_nan=True, allow_infinity=True, width=64)))
def test_nothing_non_finite_ever_leaves_step(wrench):
    manip = _probed_manipulator()
    result = manip.step(manip.robot.qn, wrench)
    assert np.all(np.isfinite(result.qdot))
    assert np.all(np.isfinite(result.twist))
    assert np.all(np.abs(result.qdot) <= manip.robot.v_max + 1e-12)


def test_goal_reached_holds_still():
    manip = _probed_manipulator()
    robot = manip.robot
    q_goal = robot.qn.copy()
    manip.goal = robot.fk(q_goal)
    result = manip.step(q_goal, np.zeros(6))
    assert result.status is sm.Status.GOAL_REACHED
    assert np.array_equal(result.qdot, np.zeros(6))


def test_moves_towards_the_goal_without_load():
    manip = _probed_manipulator()
    q = manip.robot.qn.copy()
    result = manip.step(q, np.zeros(6))
    assert result.status is sm.Status.NORMAL
    error = sm.spatial.pose_error(manip.robot.fk(q), manip.goal)
    assert result.twist[:3] @ error[:3] > 0.0
    assert isinstance(result.problem, sm.planning.TickQP)


def test_probe_runs_first_and_yields_a_stiffness():
    robot = sm.Puma560()
    manip = sm.SafeManipulator(robot, robot.fk(robot.qn), sm.ControllerConfig())
    assert manip.step(robot.qn, np.zeros(6)).status is sm.Status.PROBING


def test_above_the_planning_limit_the_tick_recovers():
    manip = _probed_manipulator()
    q = manip.robot.qn.copy()
    # 24.2 N pulling towards −x (above the 23.75 N planning limit, the bound 24.7 N within
    # w_max) while the goal is at +x: the wrench must come down first.
    result = manip.step(q, np.array([-24.2, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert result.status is sm.Status.RECOVERING
    assert result.slack > 0.0
    assert np.linalg.norm(result.predicted_wrench[:3]) < 24.2


def test_a_start_above_the_limit_holds_and_says_why():
    """No pose was ever measured within the limit: the way out has nowhere to go."""
    manip = _probed_manipulator()
    result = manip.step(manip.robot.qn.copy(), np.array([-30.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert result.status is sm.Status.RECOVERING
    assert not np.any(result.qdot)
    assert "no pose measured within the limit" in result.message


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("dt", 0.0),
        ("dt", float("nan")),
        ("safety.w_max", -1.0),
        ("safety.command_latency", 1.5),
        ("planning.safety_margin", 1.0),
        ("planning.barrier_gamma", 0.0),
        ("planning.kappa", float("inf")),
        ("planning.max_linear_speed", 0.0),
        ("planning.planner", "gradient"),
        ("planning.solver", ""),
        ("planning.fast_path", "yes"),
        ("planning.wrench_trust_region", -0.1),
        ("estimator.probe_rotation", 1.0),
        ("estimator.kind", "kalman"),
        ("excitation.floor", 2.0),
        ("guard.raise_on_bad_input", 1),
    ],
)
def test_bad_config_field_is_named(field, value):
    group, _, name = field.rpartition(".")
    changes = {group: {name: value}} if group else {name: value}
    with pytest.raises(sm.InvalidArgumentError, match=f"`{name}`"):
        sm.ControllerConfig().replace(**changes)


def test_config_names_an_unknown_or_moved_field():
    config = sm.ControllerConfig()
    with pytest.raises(sm.InvalidArgumentError, match=r"it is now safety\.w_max"):
        config.replace(w_max=20.0)
    with pytest.raises(sm.InvalidArgumentError, match=r"`wmax`.*SafetyConfig"):
        config.replace(safety={"wmax": 20.0})
    with pytest.raises(AttributeError, match=r"config\.estimator\.filter_window"):
        _ = config.estimator_filter_window
    with pytest.raises(sm.InvalidArgumentError, match=r"`planning`.*PlanningConfig"):
        sm.ControllerConfig(planning={"solver": "daqp"})
    changed = config.replace(planning={"solver": "daqp"}, estimator={"kind": "probe"})
    assert (changed.planning.solver, changed.estimator.kind) == ("daqp", "probe")
    assert changed.planning.task_gain == config.planning.task_gain  # the rest kept
    assert changed.safety is config.safety


def test_unknown_solver_is_rejected_up_front():
    robot = sm.Puma560()
    with pytest.raises(sm.InvalidArgumentError, match="not installed"):
        sm.SafeManipulator(
            robot, robot.fk(robot.qn), sm.ControllerConfig().replace(planning={"solver": "nope"})
        )


def test_bad_goal_is_named():
    with pytest.raises(sm.InvalidArgumentError, match="`goal`"):
        sm.SafeManipulator(sm.Puma560(), np.eye(4))


def test_an_isolated_spike_is_rejected_and_a_lasting_jump_accepted():
    manip = _probed_manipulator()
    q = manip.robot.qn.copy()
    quiet = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert manip.step(q, quiet).status is sm.Status.NORMAL
    spike = manip.step(q, quiet + np.array([40.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert spike.status is sm.Status.HOLD_BAD_MEASUREMENT
    assert "spike" in spike.message
    assert np.array_equal(spike.qdot, np.zeros(6))
    assert manip.step(q, quiet).status is sm.Status.NORMAL  # back to normal at once
    jumped = quiet + np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0])  # a real, lasting change
    statuses = [manip.step(q, jumped).status for _ in range(5)]
    assert statuses[:3] == [sm.Status.HOLD_BAD_MEASUREMENT] * 3
    assert statuses[3] is not sm.Status.HOLD_BAD_MEASUREMENT


# ---------------------------------------------------------------------- the parts are replaceable


class _CountingSolver:
    """A tick solver that forwards to the OSQP fast path and counts its calls."""

    def __init__(self) -> None:
        self.inner = sm.planning.solvers.make_tick_solver("osqp")
        self.calls = 0

    def solve(self, tick):
        self.calls += 1
        return self.inner.solve(tick)


def test_a_given_tick_solver_and_constraint_are_used() -> None:
    solver = _CountingSolver()

    class NoMotionAlongX:
        name = "no_x"

        def rows(self, state):
            A = np.zeros((1, 7))
            A[0, 0] = 1.0
            return sm.planning.parts.Rows(A, np.zeros(1), np.zeros(1))  # v_x = 0

    robot = sm.Puma560()
    goal = robot.fk(robot.qn) * pin.SE3(np.eye(3), np.array([0.02, 0.01, 0.0]))
    config = sm.ControllerConfig().replace(estimator={"kind": "probe"}, safety={"lag_check": False})
    manip = sm.SafeManipulator(robot, goal, config, solver=solver, constraints=[NoMotionAlongX()])
    manip.estimator._K = np.diag([600.0, 600.0, 600.0, 3.0, 3.0, 3.0])
    manip.estimator._ready = True
    result = manip.step(robot.qn, np.zeros(6))
    assert solver.calls == 1
    assert "no_x" in result.problem.part_rows
    assert abs(result.twist[0]) < 1e-9  # the constraint held ...
    assert result.twist[1] > 0.0  # ... and the rest of the motion went on


def test_planner_excludes_solver_and_constraints() -> None:
    robot = sm.Puma560()
    planner = sm.planning.planner.PotentialPlanner()
    with pytest.raises(sm.InvalidArgumentError, match="planner"):
        sm.SafeManipulator(robot, robot.fk(robot.qn), planner=planner, solver=_CountingSolver())
    with pytest.raises(sm.InvalidArgumentError, match="solve"):
        sm.SafeManipulator(robot, robot.fk(robot.qn), solver=object())  # type: ignore[arg-type]
