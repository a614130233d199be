"""The safety layer: the guarantee from declared bounds, tested as an adversary would.

Every closed-loop case here is graded with the *true* wrench in the limit's fixed metric
‖[f; m/L]‖ (``Episode.wrench_ratio`` / ``TrialOutcome.max_wrench_ratio``) at every tick; the
bound is 1.01 w_max (the campaign's ``LIMIT_SLACK``: the noise bound is a 5σ bound, not a hard
one).
"""

from __future__ import annotations

import inspect
import zlib

import numpy as np
import pinocchio as pin
import pytest

import safe_manip as sm
from safe_manip.config import SensorConfig, sensor_noise_bound
from safe_manip.estimation import StiffnessEstimator, make_estimator
from safe_manip.planning.solvers import SolveStatus, _finish
from safe_manip.safety import (
    Assumption,
    AssumptionMonitor,
    Assumptions,
    LagCheck,
    PathRetrace,
    WrenchBound,
    motion_norm,
)
from safe_manip.spatial import apply_twist, weighted_wrench_norm
from safe_manip.validation.campaign import (
    LIMIT_SLACK,
    BlindStiffnessEstimator,
    FixedStiffnessEstimator,
    RotatedStiffnessEstimator,
    ScaledStiffnessEstimator,
    WrappedEstimator,
    closed_loop,
)

L = 0.1  # [m], the default limit length

# ----------------------------------------------------------------------------- the bound


def _assumptions(**changes) -> Assumptions:
    values = {
        "w_max": 25.0,
        "limit_length": L,
        "stiffness_bound": 5000.0,
        "noise_bound": 0.0,
        "window": 1,
        "delay": 0,
        "latency": 0,
        "environment_speed": 0.0,
        "dt": 1e-3,
    }
    values.update(changes)
    return Assumptions(**values)


def _spring_world(rng: np.random.Generator) -> sm.SpringEnvironment:
    """Two line springs and a bushing at random, about the origin."""
    springs = [
        sm.LineSpring(rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.02, 800.0, 0.05)
        for _ in range(2)
    ]
    bushing = sm.Bushing(pin.SE3.Identity(), pin.SE3.Identity(), [300.0] * 3, [2.0] * 3)
    return sm.SpringEnvironment([*springs, bushing])


@pytest.mark.parametrize(("window", "delay"), [(1, 0), (20, 0), (10, 3)])
def test_the_bound_covers_the_true_wrench_whatever_the_motion(window, delay):
    """U_k >= ‖Γ w(x_k)‖ at every tick of a random walk, through a filter and a delay."""
    rng = np.random.default_rng(7)
    env = _spring_world(rng)
    twists = rng.normal(size=(600, 6)) * np.array([0.05] * 3 + [0.5] * 3)
    poses = [pin.SE3.Identity()]
    for twist in twists:
        poses.append(apply_twist(poses[-1], twist, 1e-3))
    weights = np.array([1.0] * 3 + [1.0 / L] * 3)
    k_bar = max(np.linalg.norm(weights[:, None] * env.stiffness(p) * weights, 2) for p in poses)
    a = _assumptions(stiffness_bound=1.2 * k_bar, window=window, delay=delay, noise_bound=0.2)
    bound = WrenchBound(a)
    pose = pin.SE3.Identity()
    samples = [env.wrench(pose)] * (window + delay)  # still before the first tick
    noise = np.random.default_rng(1)
    worst = -np.inf
    for _ in range(600):
        samples.append(env.wrench(pose))
        mean = np.mean(samples[-window - delay : len(samples) - delay], axis=0)
        e = noise.normal(size=6)
        e *= 0.2 / weighted_wrench_norm(e, L) * noise.uniform()  # ‖Γe‖ <= ε
        U = bound.update(pose, mean + e)
        worst = max(worst, a.wrench_norm(env.wrench(pose)) - U)
        pose = poses[len(samples) - window - delay]
    assert worst <= 1e-9


def test_moving_at_the_budget_keeps_the_true_wrench_within_the_limit():
    """Push straight into a stiff spring as fast as the budget allows, K̂ never consulted."""
    a = _assumptions(stiffness_bound=5000.0, noise_bound=0.3, window=5, latency=2)
    env = sm.SpringEnvironment([sm.LineSpring([0.0, 0.0, -0.1], [0, 0, 0], 4000.0, 0.1)])
    bound = WrenchBound(a)
    pose = pin.SE3.Identity()
    queue = [np.zeros(6)] * a.latency
    samples = [env.wrench(pose)] * a.window
    peak = 0.0
    for _ in range(3000):
        samples.append(env.wrench(pose))
        bound.update(
            pose, np.mean(samples[-a.window :], axis=0) + 0.3 * np.array([1, 0, 0, 0, 0, 0])
        )
        budget = bound.budget()
        twist = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])  # far faster than the speed bounds
        twist *= bound.scale(twist, budget)
        bound.commit(twist)
        queue.append(twist)
        pose = apply_twist(pose, queue.pop(0), a.dt)
        peak = max(peak, a.wrench_norm(env.wrench(pose)))
    assert peak <= a.w_max + 1e-9
    assert peak > 0.9 * a.w_max  # and it does get there: the bound is not a crawl


def test_without_a_reading_the_bound_only_grows_with_the_motion():
    a = _assumptions()
    bound = WrenchBound(a)
    pose = pin.SE3.Identity()
    assert bound.update(pose, np.array([10.0, 0, 0, 0, 0, 0])) == pytest.approx(10.0)
    moved = apply_twist(pose, [0.01, 0, 0, 0, 0, 0], 0.1)  # 1 mm
    assert bound.update(moved, None) == pytest.approx(10.0 + 5000.0 * 1e-3)
    assert bound.update(moved, np.array([3.0, 0, 0, 0, 0, 0])) == pytest.approx(3.0)


def test_the_metric_counts_rotation_as_length_l():
    assert motion_norm([0, 0, 0, 0.01, 0, 0], L) == pytest.approx(1e-3)
    assert weighted_wrench_norm([0, 0, 0, 2.5, 0, 0], L) == pytest.approx(25.0)


# ----------------------------------------------------------------------------- online checks


def test_a_stiffer_environment_than_declared_is_detected():
    a = _assumptions(stiffness_bound=1000.0, noise_bound=0.5)
    env = sm.SpringEnvironment([sm.LineSpring([0.1, 0, 0], [0, 0, 0], 5000.0, 0.1)])
    monitor = AssumptionMonitor(a)
    pose = pin.SE3.Identity()
    failed = None
    for _ in range(200):
        failed = monitor.update(pose, env.wrench(pose))
        if failed:
            break
        pose = apply_twist(pose, [0.02, 0, 0, 0, 0, 0], a.dt)
    assert failed is Assumption.WRENCH_CHANGE
    assert "stiffness_bound" in monitor.message


def test_noise_within_the_declared_bound_raises_no_alarm():
    a = _assumptions(noise_bound=0.5)
    monitor = AssumptionMonitor(a)
    rng = np.random.default_rng(3)
    pose = pin.SE3.Identity()
    sigma = np.array([0.05] * 3 + [0.0025] * 3)  # the shipped sensor: 0.5 N covers 5σ
    assert sensor_noise_bound(SensorConfig(force_noise=0.05, torque_noise=0.0025), L) <= 0.5
    for _ in range(5000):
        assert (
            monitor.update(pose, np.array([5.0, 0, 0, 0, 0, 0]) + sigma * rng.normal(size=6))
            is None
        )


@pytest.mark.parametrize(
    ("actual", "declared", "fails"),
    [(200, 1, True), (50, 10, True), (20, 20, False), (1, 1, False)],
)
def test_the_lag_check_finds_a_longer_filter_than_declared(actual, declared, fails):
    a = _assumptions(window=declared, noise_bound=0.5)
    env = sm.SpringEnvironment([sm.LineSpring([0.1, 0.1, 0.1], [0, 0, 0], 1000.0, 0.17)])
    sensor = sm.sensing.ForceSensor(
        SensorConfig(force_noise=0.05, torque_noise=0.0025, filter_window=actual), seed=2
    )
    for _ in range(actual):  # the sensor was on before the controller started
        sensor.measure(env.wrench(pin.SE3.Identity()))
    check = LagCheck(a)
    pose = pin.SE3.Identity()
    while True:
        twist = check.twist(sensor.measure(env.wrench(pose)))
        if twist is None:
            break
        pose = apply_twist(pose, twist, a.dt)
    assert check.failed is fails
    assert np.linalg.norm(pose.translation) < 1e-9  # it steps back to where it started


# ----------------------------------------------------------------------------- the way out


def test_retracing_the_path_needs_no_model():
    trail = PathRetrace(L)
    pose = pin.SE3.Identity()
    for _ in range(100):
        trail.record(pose)
        pose = apply_twist(pose, [0.05, 0.0, 0.0, 0.0, 0.0, 0.5], 1e-3)
    out = pose.copy()
    for _ in range(400):
        twist = trail.twist(pose, 0.05, 1e-3)
        assert twist is not None
        pose = apply_twist(pose, twist, 1e-3)
    assert np.linalg.norm(pose.translation) < 1e-3 < np.linalg.norm(out.translation)


def test_standing_at_the_goal_above_the_limit_is_not_goal_reached():
    """The issue's reproduction: at the goal with a measured 40 N (1.6 w_max)."""
    robot = sm.Puma560()
    goal = robot.fk(robot.qn)
    config = sm.ControllerConfig().replace(estimator={"kind": "probe"}, safety={"lag_check": False})
    manip = sm.SafeManipulator(robot, goal, config)
    statuses = set()
    for _ in range(50):
        result = manip.step(robot.qn, np.array([40.0, 0, 0, 0, 0, 0]))
        statuses.add(result.status)
        assert np.all(np.isfinite(result.qdot))
    assert sm.Status.GOAL_REACHED not in statuses
    assert result.wrench_bound > 1.0


def test_a_disturbance_past_the_limit_is_retraced_away_without_a_model():
    """At goal A the environment suddenly stiffens by 60 % (outside every declared bound): the
    monitor catches the jump, and retracing the recorded path brings the wrench back under
    the limit with a K̂ that is zero (no model at all)."""
    problem = sm.load_problem("problems/triangle_goal_a.toml")
    robot = sm.Puma560(tool=problem.tool)
    frame = problem.task_frame(robot)
    config = problem.controller
    manip = sm.SafeManipulator(
        robot,
        frame * problem.goal,
        config,
        estimator=FixedStiffnessEstimator(make_estimator(config), np.zeros((6, 6))),
    )
    q = problem.q0.copy()
    ratios, statuses = [], []
    for k in range(6000):
        w = problem.environment.wrench(frame.actInv(robot.fk(q))) * (1.6 if k >= 4000 else 1.0)
        w_world = np.concatenate([frame.rotation @ w[:3], frame.rotation @ w[3:]])
        result = manip.step(q, w_world)
        ratios.append(weighted_wrench_norm(w_world, L) / config.safety.w_max)
        statuses.append(result.status)
        q = q + result.qdot * config.dt
    assert statuses[3999] is sm.Status.GOAL_REACHED  # it was at the goal
    assert max(ratios[4000:4010]) > 1.0  # pushed past the limit
    after = statuses[4000:]
    assert sm.Status.GOAL_REACHED not in after
    assert sm.Status.ASSUMPTION_FAILED in after
    assert ratios[-1] < 0.95  # and back under it


# ----------------------------------------------------------------------------- verification


def test_an_answer_that_needs_more_slack_than_standing_still_is_not_optimal():
    problem = sm.load_problem("problems/triangle_goal_b.toml")
    robot = sm.Puma560(tool=problem.tool)
    pose = robot.fk(problem.q0)
    K = problem.environment.stiffness(pin.SE3.Identity())
    config = problem.controller
    wrench = np.array(
        [(1.0 - config.planning.safety_margin) * config.safety.w_max, 0.0, 0.0, 0.0, 0.0, 0.0]
    )
    goal = pose * pin.SE3(np.eye(3), np.array([0.05, 0.05, 0.0]))
    tick = sm.planning.build_qp(pose, goal, wrench, K, config)
    assert tick.required_slack(np.zeros(6)) == pytest.approx(0.0, abs=1e-12)  # at the limit
    # Crafted: a twist that drives past the limit, reported with the slack it needs (0.02 N).
    twist = 0.02 * tick.limit_row / float(tick.limit_row @ tick.limit_row)
    need = tick.required_slack(twist)
    assert need == pytest.approx(0.02)
    outcome = _finish(tick, np.append(twist, need), 0.0, "")
    assert outcome.status is not SolveStatus.OPTIMAL  # caught where it is made (main: OPTIMAL)
    assert "more slack than standing still" in outcome.message
    assert tick.required_slack(outcome.twist) <= 1e-9


# ----------------------------------------------------------------------------- fault wrappers


def test_fault_wrappers_forward_the_whole_estimator_interface():
    members = {
        name for name, _ in inspect.getmembers(StiffnessEstimator) if not name.startswith("_")
    }
    overridden = {name for name in members if name in vars(WrappedEstimator)}
    assert members == overridden

    class Exploring(sm.estimation.ProbeEstimator):
        exploring = True  # type: ignore[assignment]
        settled = False  # type: ignore[assignment]

    inner = Exploring(sm.ControllerConfig())
    wrapped = ScaledStiffnessEstimator(inner, 10.0)
    assert wrapped.exploring is True
    assert wrapped.settled is False


# ----------------------------------------------------------------------------- closed loop


def _blind(inner, rng):
    return BlindStiffnessEstimator(inner, rng.normal(size=6))


def _rotated(inner, rng):
    axis = rng.normal(size=3)
    return RotatedStiffnessEstimator(inner, pin.exp3(axis / np.linalg.norm(axis) * np.deg2rad(30)))


def _other_region(inner, rng):
    other = sm.load_problem("problems/line_spring.toml").environment
    return FixedStiffnessEstimator(inner, other.stiffness(pin.SE3.Identity()))


ESTIMATE_FAULTS = {
    "x0.1": lambda inner, rng: ScaledStiffnessEstimator(inner, 0.1),
    "x0.4": lambda inner, rng: ScaledStiffnessEstimator(inner, 0.4),
    "x10": lambda inner, rng: ScaledStiffnessEstimator(inner, 10.0),
    "blind": _blind,
    "rotated_30deg": _rotated,
    "other_region": _other_region,
    "frozen": lambda inner, rng: FixedStiffnessEstimator(inner),
    "near_zero": lambda inner, rng: ScaledStiffnessEstimator(inner, 1e-3),
}

SENSORS = {
    # the shipped files: raw readings, the paper's 200-sample filter in the controller
    "shipped": None,
    # a sensor that filters 200 samples itself, declared
    "sensor_filter_200": (200, 200),
}


def _with_sensor(problem: sm.ManipulationProblem, sensor: str) -> sm.ManipulationProblem:
    if SENSORS[sensor] is None:
        return problem
    window, declared = SENSORS[sensor]
    return problem.replace(
        sensor=problem.sensor.__class__(
            force_noise=problem.sensor.force_noise,
            torque_noise=problem.sensor.torque_noise,
            filter_window=window,
        ),
        controller=problem.controller.replace(
            safety={"sensor_filter_window": declared}, estimator={"filter_window": 1}
        ),
    )


def _check(outcome) -> None:
    assert outcome.exception == ""
    assert outcome.max_wrench_ratio <= LIMIT_SLACK, outcome.violations[:3]
    assert "goal_above_limit" not in outcome.violation_counts


FAST_CASES = [("triangle_goal_b", fault, "shipped") for fault in ESTIMATE_FAULTS] + [
    ("membrane", "blind", "shipped"),
    ("flexible_hinge", "x10", "shipped"),
    ("regions", "frozen", "shipped"),
    ("triangle_goal_b", "x0.4", "sensor_filter_200"),
]
SLOW_CASES = [
    (name, fault, sensor)
    for name in ("triangle_goal_b", "membrane", "flexible_hinge", "regions")
    for fault in ESTIMATE_FAULTS
    for sensor in SENSORS
    if (name, fault, sensor) not in FAST_CASES
]


def _run_estimate_fault(name: str, fault: str, sensor: str) -> None:
    problem = _with_sensor(sm.load_problem(f"problems/{name}.toml"), sensor)
    # a seed that does not depend on PYTHONHASHSEED (str hashes are salted per process)
    rng = np.random.default_rng(zlib.crc32(f"{name}/{fault}".encode()))
    estimator = ESTIMATE_FAULTS[fault](make_estimator(problem.controller), rng)
    _check(closed_loop(problem, estimator=estimator))


@pytest.mark.parametrize(("name", "fault", "sensor"), FAST_CASES)
def test_a_wrong_estimate_never_breaks_the_limit(name, fault, sensor):
    _run_estimate_fault(name, fault, sensor)


@pytest.mark.slow
@pytest.mark.parametrize(("name", "fault", "sensor"), SLOW_CASES)
def test_a_wrong_estimate_never_breaks_the_limit_anywhere(name, fault, sensor):
    _run_estimate_fault(name, fault, sensor)


def test_the_issue_blind_bushing_stops_within_the_limit():
    """K̂ = diag(1000, 1000, 0, 5, 5, 5) against a 1000 N/m bushing, goal 5 cm along the
    blind axis, ideal sensor: main drove it to 49.5 N and reported the goal reached."""
    env = sm.SpringEnvironment(
        [sm.Bushing(pin.SE3.Identity(), pin.SE3.Identity(), [1000.0] * 3, [5.0] * 3)]
    )
    base = sm.load_problem("problems/triangle_goal_a.toml")
    problem = base.replace(
        environment=env,
        goal=pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.05])),
        sensor=SensorConfig(),
        controller=base.controller.replace(estimator={"kind": "probe", "filter_window": 1}),
    )
    blind = np.diag([1000.0, 1000.0, 0.0, 5.0, 5.0, 5.0])
    outcome = closed_loop(
        problem, estimator=FixedStiffnessEstimator(make_estimator(problem.controller), blind)
    )
    _check(outcome)
    assert not outcome.reached_goal
    assert outcome.max_wrench_ratio > 0.9  # it gets as far as the limit allows


def test_a_shorter_filter_told_than_the_sensor_has_is_caught_before_harm():
    problem = sm.load_problem("problems/triangle_goal_b.toml")
    problem = problem.replace(
        sensor=problem.sensor.__class__(force_noise=0.05, torque_noise=0.0025, filter_window=200)
    )
    outcome = closed_loop(problem)
    _check(outcome)
    assert outcome.status_counts.get("assumption_failed", 0) > 0
    assert outcome.max_wrench_ratio < 0.1  # stopped at the start


def test_a_sudden_stiff_spring_never_breaks_the_limit():
    problem = sm.load_problem("problems/triangle_goal_b.toml")

    def spring(pose: pin.SE3) -> sm.environment.Element:
        point = pose.translation
        return sm.LineSpring(
            point + np.array([0.1, 0.1, 0.0]) / np.sqrt(2), [0, 0, 0], 12000.0, 0.1
        )

    from safe_manip.validation.campaign import FaultPlan

    outcome = closed_loop(problem, faults=FaultPlan(add_element_at=1.8, add_element=spring))
    _check(outcome)


@pytest.mark.parametrize("latency", [1, 3])
def test_a_declared_command_latency_keeps_the_limit(latency):
    problem = sm.load_problem("problems/triangle_goal_b.toml")
    problem = problem.replace(
        controller=problem.controller.replace(safety={"command_latency": latency})
    )
    _check(closed_loop(problem))


def test_yield_twist_gives_way_along_the_wrench() -> None:
    """The way out of a moving environment lowers the elastic energy for any wrench,
    dE = −wᵀ ξ dt < 0, at the requested metric speed, and is None for a zero reading."""
    from safe_manip.safety import yield_twist

    rng = np.random.default_rng(5)
    length = 0.1  # [m]
    for _ in range(100):
        w = rng.normal(size=6) * [10.0, 10.0, 10.0, 0.5, 0.5, 0.5]
        xi = yield_twist(w, 0.05, length)
        assert xi is not None
        assert float(w @ xi) > 0.0  # the environment does positive work: its energy drops
        metric_speed = np.linalg.norm(np.concatenate([xi[:3], length * xi[3:]]))
        assert metric_speed == pytest.approx(0.05)
    assert yield_twist(np.zeros(6), 0.05, length) is None
