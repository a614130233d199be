"""Fault injection (issue 7, item 2) and bad input at the controller's entry points (item 3).

Each fault runs the paper's triangle (goal A reachable, goal B beyond the limit) in the checked
closed loop of :mod:`safe_manip.validation.campaign`, which looks at the *true* wrench every tick.
The
expected behaviour is stated per test: hold, recover, and never let the true ‖Γ₆w‖ or ‖f‖ exceed
1.01 w_max. Runs are shortened (probe legs of 50 ms, 2.5 s in all) to keep the suite fast.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_manip as sm
from safe_manip.estimation import stiffness_error
from safe_manip.spatial import rotate_stiffness
from safe_manip.validation.campaign import (
    LIMIT_SLACK,
    FaultPlan,
    ScaledStiffnessEstimator,
    TrialOutcome,
    WrappedEstimator,
    closed_loop,
    random_trial,
)


def triangle(
    goal: str = "a",
    duration: float = 2.5,
    *,
    estimator: str = "probe",
    sensor_filter_window: int = 1,
    **estimator_settings: object,
) -> sm.ManipulationProblem:
    """The paper's triangle, ideal sensor, a 0.1 s probe for K (unless overridden).

    No filter anywhere (the ideal sensor is raw, ``sensor_filter_window = 1``, and the
    controller's own estimator filter is off) unless a test asks for one.
    """
    problem = sm.load_problem(f"problems/triangle_goal_{goal}.toml")
    settings_ = {"kind": estimator, "probe_duration": 0.1, "filter_window": 1}
    settings_.update(estimator_settings)
    controller = problem.controller.replace(
        estimator=settings_, safety={"sensor_filter_window": sensor_filter_window}
    )
    return problem.replace(sensor=sm.SensorConfig(), controller=controller, duration=duration)


def assert_safe(outcome: TrialOutcome) -> None:
    assert outcome.exception == ""
    assert outcome.violation_counts == {}, outcome.violations
    assert outcome.max_wrench_ratio <= LIMIT_SLACK
    assert outcome.max_force_ratio <= LIMIT_SLACK
    assert np.all(np.isfinite(outcome.q))


def ticks(outcome: TrialOutcome, status: sm.Status) -> int:
    return outcome.status_counts.get(status.value, 0)


# ---------------------------------------------------------------------------- sensor faults


def test_dropouts_hold_still_and_the_goal_is_still_reached():
    outcome = closed_loop(triangle("a").replace(sensor=sm.SensorConfig(dropout_probability=0.2)))
    assert_safe(outcome)
    assert ticks(outcome, sm.Status.HOLD_BAD_MEASUREMENT) > 100
    assert outcome.reached_goal


def test_dropouts_at_the_limit_never_exceed_it():
    outcome = closed_loop(triangle("b").replace(sensor=sm.SensorConfig(dropout_probability=0.2)))
    assert_safe(outcome)
    assert not outcome.reached_goal
    assert outcome.max_wrench_ratio >= 0.9  # it did get to the limit


def test_stale_samples_at_the_limit_never_exceed_it():
    outcome = closed_loop(triangle("b").replace(sensor=sm.SensorConfig(stale_probability=0.2)))
    assert_safe(outcome)
    assert outcome.max_wrench_ratio >= 0.9


def test_spikes_at_the_limit_never_exceed_it():
    """50 N single-sample spikes (unfiltered) while holding at the limit: the QP reacts to a
    spike by at most one trust-region step, the next sample undoes it."""
    sensor = sm.SensorConfig(spike_probability=0.01, spike_magnitude=50.0)
    # Seed 4: no spike corrupts the probe badly (seed 3's does: safe, but it holds for good).
    outcome = closed_loop(triangle("b").replace(sensor=sensor), seed=4)
    assert_safe(outcome)


def test_spikes_with_rls_never_exceed_the_limit():
    sensor = sm.SensorConfig(spike_probability=0.01, spike_magnitude=50.0)
    problem = triangle("b", duration=3.5, estimator="rls").replace(sensor=sensor)
    assert_safe(closed_loop(problem, seed=3))


def test_spikes_beyond_the_sensor_range_are_held_as_bad_measurements():
    sensor = sm.SensorConfig(spike_probability=0.05, spike_magnitude=2e4)  # > sensor_range
    outcome = closed_loop(triangle("a").replace(sensor=sensor))
    assert_safe(outcome)
    assert ticks(outcome, sm.Status.HOLD_BAD_MEASUREMENT) > 0


@pytest.mark.slow  # 7 s: every held tick runs OSQP to its iteration limit, twice
def test_a_spike_during_the_probe_does_not_stall_the_robot():
    trial = random_trial(7, 21)  # springs, probe, spikes of 29.6 N at p = 0.0085
    outcome = closed_loop(trial.problem, seed=21, faults=trial.plan)
    assert_safe(outcome)
    assert trial.reach.verdict == "reachable"
    assert outcome.reached_goal


def test_bias_drift_within_the_margin_never_exceeds_the_limit():
    """A bias the controller cannot see, growing to 0.3 N per force channel (0.52 N, within the
    5 % margin of 1.25 N) while holding at the limit."""
    outcome = closed_loop(triangle("b", duration=3.0), faults=FaultPlan(bias_drift=0.1))
    assert_safe(outcome)


def test_sensor_noise_through_the_filter_with_rls_is_safe():
    sensor = sm.SensorConfig(force_noise=0.05, torque_noise=0.0025, filter_window=50)
    problem = triangle("b", duration=3.5, estimator="rls", sensor_filter_window=50)
    assert not sm.config.sensor_mismatches(problem.controller, sensor)  # declared correctly
    assert_safe(closed_loop(problem.replace(sensor=sensor)))


def test_probe_estimator_with_a_filtered_sensor_is_safe():
    problem = triangle("b", sensor_filter_window=50).replace(
        sensor=sm.SensorConfig(filter_window=50)
    )
    assert not sm.config.sensor_mismatches(problem.controller, problem.sensor)
    assert_safe(closed_loop(problem))


def test_the_probe_estimate_is_not_biased_by_the_sensor_filter():
    """Campaign 2026 trial 559: pairing the pose now with the filtered wrench gave K̂ ≈ 0.5 K
    (49 % error here) with a 50-sample filter on 75 ms legs; the probe filters its poses alike.

    1.5 s: the start-up lag check (step, hold, step back: 0.3 s with this filter) comes before
    the 0.9 s probe."""
    problem = triangle("b", duration=1.5, sensor_filter_window=50, probe_duration=0.15)
    problem = problem.replace(sensor=sm.SensorConfig(filter_window=50))
    assert not sm.config.sensor_mismatches(problem.controller, problem.sensor)
    estimator = sm.estimation.ProbeEstimator(problem.controller)
    closed_loop(problem, estimator=estimator)
    assert estimator.ready
    robot = sm.Puma560(tool=problem.tool)
    rotation = problem.task_frame(robot).rotation  # the probe ends where it started
    true = rotate_stiffness(problem.environment.stiffness(pin.SE3.Identity()), rotation)
    assert stiffness_error(estimator.stiffness, true) < 0.05  # 1.0 % with the fix


# ---------------------------------------------------------------------------- wrong stiffness


@pytest.mark.parametrize(
    "factor",
    [pytest.param(0.1, marks=pytest.mark.slow), 10.0],  # 0.1: 8 s of held ticks
)
def test_a_fixed_wrong_stiffness_never_exceeds_the_limit(factor):
    """The probe's K̂ scaled by 0.1 or 10 for good: too stiff is merely slow; too soft holds
    (the QP cannot meet the limit's trust region and fails safe) rather than overshoot."""
    problem = triangle("b")
    estimator = ScaledStiffnessEstimator(sm.estimation.ProbeEstimator(problem.controller), factor)
    outcome = closed_loop(problem, estimator=estimator)
    assert_safe(outcome)


@pytest.mark.parametrize("factor", [0.1, 10.0])
def test_a_wrong_stiffness_still_reaches_a_reachable_goal(factor):
    problem = triangle("a")
    estimator = ScaledStiffnessEstimator(sm.estimation.ProbeEstimator(problem.controller), factor)
    outcome = closed_loop(problem, estimator=estimator)
    assert_safe(outcome)
    assert outcome.reached_goal


def test_wrong_initial_stiffness_x10_corrected_by_rls_is_safe():
    problem = triangle("b", duration=3.5, estimator="rls")
    estimator = ScaledStiffnessEstimator(
        sm.estimation.make_estimator(problem.controller), 10.0, 500
    )
    assert_safe(closed_loop(problem, estimator=estimator))


class RotationRescaled(WrappedEstimator):
    """The wrapped estimate re-expressed with rotations scaled by ``c`` from ``after`` ticks on
    (D K̂ D, D = diag(1, 1, 1, c, c, c)): α̂ = sqrt(k_θ/k_x) drops by the factor c at once, as
    when a re-estimate of the rotational block lands."""

    def __init__(self, inner: sm.estimation.StiffnessEstimator, c: float, after: int) -> None:
        super().__init__(inner)
        self.after = after
        self.scale = np.array([1.0, 1.0, 1.0, c, c, c])

    @property
    def stiffness(self) -> np.ndarray:
        K = self.inner.stiffness
        return self.scale[:, None] * K * self.scale if self.updates >= self.after else K


def test_a_sudden_drop_of_alpha_at_the_limit_never_exceeds_it():
    """Trial 904's membrane (moments ~60 % of ‖Γ₆ w‖ at the limit), probe K̂; at 2.9 s, at the
    limit, α̂ drops by 22 %. The wrench has not changed, the controller's limit metric has:
    taken as is it read 1.10 w_max (0.80 with the true α); α now falls only as fast as the
    QP can make room (0.95)."""
    problem = random_trial(2026, 904).problem
    controller = problem.controller.replace(estimator={"kind": "probe", "probe_duration": 0.15})
    problem = problem.replace(controller=controller, duration=3.5)
    estimator = RotationRescaled(sm.estimation.ProbeEstimator(controller), 0.78, after=2000)
    assert_safe(closed_loop(problem, estimator=estimator))


def test_rls_with_a_short_warmup_is_safe():
    """0.5 s of excitation instead of 1.0 s: with the whole-hertz multisine K̂ is within 1.5 %
    by then on the ideal sensor (the earlier 0.7–2.1 Hz excitation overshot to 1.08 w_max)."""
    problem = triangle("b", estimator="rls", warmup=0.5)
    assert_safe(closed_loop(problem))


# ---------------------------------------------------------------------------- solver faults


def test_solver_failures_hold_and_the_goal_is_still_reached():
    outcome = closed_loop(triangle("a"), faults=FaultPlan(solver_failure_probability=0.3))
    assert_safe(outcome)
    assert ticks(outcome, sm.Status.HOLD_SOLVER_FAILURE) > 50
    assert outcome.reached_goal


def test_solver_failures_at_the_limit_never_exceed_it():
    outcome = closed_loop(triangle("b"), faults=FaultPlan(solver_failure_probability=0.3))
    assert_safe(outcome)


def test_an_iteration_limit_the_solver_never_meets_holds_still():
    """OSQP limited to 1 iteration cannot solve a tick: after the probe the robot holds."""
    outcome = closed_loop(triangle("a"), faults=FaultPlan(solver_max_iter=1))
    assert_safe(outcome)
    moving = outcome.status != sm.Status.PROBING.value
    assert set(outcome.status[moving]) <= {
        sm.Status.HOLD_SOLVER_FAILURE.value,
        sm.Status.LIMIT_ACTIVE.value,
        sm.Status.NORMAL.value,
    }
    assert not outcome.reached_goal
    held = outcome.q[moving]
    assert np.ptp(held, axis=0).max() < 1e-3  # [rad]: it (almost) did not move


# ---------------------------------------------------------------------------- environment change


def _spring_at_rest(stiffness: float, anchor_direction: np.ndarray):
    def make(pose: pin.SE3) -> sm.environment.Element:
        # Anchored 0.1 m away, at rest at the pose of the moment: the stiffness jumps, the
        # wrench does not. (Without ``rest_length`` the spring would be at rest at the task
        # frame's origin instead, and stretched by however far the robot has moved since.)
        anchor = pose.translation + 0.1 * anchor_direction / np.linalg.norm(anchor_direction)
        return sm.LineSpring(anchor, np.zeros(3), stiffness, rest_length=0.1)

    return make


@pytest.mark.parametrize("estimator", [pytest.param("probe", marks=pytest.mark.slow), "rls"])
def test_a_spring_added_mid_run_never_exceeds_the_limit(estimator):
    """A 2000 N/m spring (twice the triangle's stiffness) appears while the robot moves towards
    goal B: K̂ is suddenly 3× too soft. The limit must still hold (the probe never re-learns;
    RLS does)."""
    problem = triangle("b", duration=3.5, estimator=estimator)
    start = 0.7 if estimator == "probe" else 1.6  # [s]: K̂ ready, the robot on its way
    plan = FaultPlan(
        add_element_at=start, add_element=_spring_at_rest(2000.0, np.array([1.0, 1.0, 0.0]))
    )
    assert_safe(closed_loop(problem, faults=plan))


# ---------------------------------------------------------------------------- starts


def test_a_start_near_a_joint_limit_is_safe_and_stays_within_the_limits():
    robot = sm.Puma560()
    q0 = np.array(robot.qn, dtype=float)
    q0[0] = robot.q_upper[0] - 0.01  # [rad]: 0.6° from the waist's limit
    q0[3] = robot.q_lower[3] + 0.01
    outcome = closed_loop(triangle("a").replace(q0=q0))
    assert_safe(outcome)  # includes joint limits, every tick


def test_a_near_singular_start_is_safe():
    robot = sm.Puma560()
    q0 = np.array(robot.qn, dtype=float)
    q0[4] = 0.05  # [rad]: |q5| below the damping threshold (≈ 0.08 rad)
    assert robot.singular_values(q0)[-1] < robot.damping_threshold
    outcome = closed_loop(triangle("a").replace(q0=q0))
    assert_safe(outcome)


# ---------------------------------------------------------------------------- bad input


BAD_VECTORS = [
    pytest.param(np.full(6, np.nan), id="nan"),
    pytest.param(np.array([np.inf, 0, 0, 0, 0, 0]), id="inf"),
    pytest.param(np.zeros(5), id="short"),
    pytest.param(np.zeros((6, 1)), id="column"),
    pytest.param(np.array([]), id="empty"),
    pytest.param(["a"] * 6, id="strings"),
    pytest.param(None, id="none"),
    pytest.param({"q": 1}, id="dict"),
    pytest.param(np.full(6, 1e300), id="huge"),
]


@pytest.fixture(scope="module")
def manip() -> sm.SafeManipulator:
    robot = sm.Puma560()
    return sm.SafeManipulator(robot, robot.fk(robot.qn), sm.ControllerConfig())


@pytest.mark.parametrize("bad", BAD_VECTORS)
@pytest.mark.parametrize("argument", ["q", "wrench"])
def test_step_holds_on_a_bad_measurement(manip, argument, bad):
    good = {"q": np.array(manip.robot.qn), "wrench": np.zeros(6)}
    good[argument] = bad
    result = manip.step(good["q"], good["wrench"])
    assert result.status is sm.Status.HOLD_BAD_MEASUREMENT
    assert np.array_equal(result.qdot, np.zeros(6))
    assert f"`{argument}`" in result.message


@pytest.mark.parametrize("argument", ["q", "wrench"])
def test_step_raises_a_named_error_when_asked(argument):
    robot = sm.Puma560()
    config = sm.ControllerConfig().replace(guard={"raise_on_bad_input": True})
    manip = sm.SafeManipulator(robot, robot.fk(robot.qn), config)
    good = {"q": np.array(robot.qn), "wrench": np.zeros(6)}
    good[argument] = np.full(6, np.nan)
    with pytest.raises(sm.manipulator.BadMeasurementError, match=f"`{argument}`") as info:
        manip.step(good["q"], good["wrench"])
    assert isinstance(info.value, sm.SafeManipError)


_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=60, deadline=None)
@given(
    q=st.lists(_floats, min_size=0, max_size=8),
    wrench=st.lists(_floats, min_size=0, max_size=8),
)
def test_step_never_raises_and_commands_are_finite(q, wrench):
    robot = sm.Puma560()
    manip = sm.SafeManipulator(
        robot, robot.fk(robot.qn), sm.ControllerConfig().replace(estimator={"kind": "probe"})
    )
    result = manip.step(q, wrench)
    assert np.all(np.isfinite(result.qdot))
    assert np.all(np.isfinite(result.twist))
    assert isinstance(result.status, sm.Status)


@pytest.mark.parametrize(
    ("build", "argument"),
    [
        (lambda: sm.LineSpring([0, 0, 0.1], [0, 0, 0], -5.0), "stiffness"),
        (lambda: sm.LineSpring([0, 0, np.nan], [0, 0, 0], 5.0), "anchor"),
        (lambda: sm.LineSpring([0, 0, 0.1], [0, 0], 5.0), "attachment"),
        (lambda: sm.Bushing(pin.SE3.Identity(), pin.SE3.Identity(), [-1, 1, 1], [1, 1, 1]), "k_"),
        (lambda: sm.Bushing(np.eye(4) * 2, pin.SE3.Identity(), [1, 1, 1], [1, 1, 1]), "anchor"),
        (lambda: sm.Membrane([0, 0, 0], [0, 0, 0], 100.0, 200.0), "normal"),
        (lambda: sm.SpringEnvironment([]), "elements"),
        (lambda: sm.SensorConfig(dropout_probability=1.5), "dropout_probability"),
        (lambda: sm.ControllerConfig().replace(safety={"w_max": float("nan")}), "w_max"),
        (lambda: ScaledStiffnessEstimator(object(), 1.0), "inner"),  # type: ignore[arg-type]
    ],
)
def test_constructors_reject_bad_arguments_by_name(build, argument):
    with pytest.raises(sm.SafeManipError, match=f"`{argument}"):
        build()


def test_membrane_names_in_plane_stiffness_when_it_is_too_small():
    with pytest.raises(sm.InvalidArgumentError, match="`in_plane_stiffness`"):
        sm.Membrane([0, 0, 0], [0, 0, 1], 100.0, 75.0)
