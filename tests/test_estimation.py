"""Stiffness estimators, excitation, the force sensor and the estimate's accuracy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

import safe_manip as sm
from safe_manip.estimation import (
    LagCompensator,
    ProbeEstimator,
    RecursiveLeastSquares,
    StiffnessEstimator,
    motion_increment,
    small_motion,
)
from safe_manip.exploration import EXCITATIONS, adaptive_scale, make_excitation
from safe_manip.spatial import apply_twist, stiffness_alpha, symmetric_psd_part

CONFIG = sm.ControllerConfig()
K_TRUE = np.array(
    [
        [700.0, -150.0, 10.0, 0.5, 0.2, -3.0],
        [-150.0, 800.0, 5.0, -0.3, 0.1, 8.0],
        [10.0, 5.0, 300.0, -2.0, 1.5, 0.0],
        [0.5, -0.3, -2.0, 1.2, 0.1, 0.0],
        [0.2, 0.1, 1.5, 0.1, 1.5, 0.0],
        [-3.0, 8.0, 0.0, 0.0, 0.0, 2.0],
    ]
)
W0 = np.array([1.0, -2.0, 0.5, 0.01, 0.0, 0.02])


def relative_error(K_hat: np.ndarray, K: np.ndarray) -> float:
    """‖D(K̂ − K)D‖_F / ‖DKD‖_F, D = diag(1, 1, 1, 1/α, 1/α, 1/α): rotations count (issue 4)."""
    alpha = stiffness_alpha(K)
    d = np.array([1.0, 1.0, 1.0, 1.0 / alpha, 1.0 / alpha, 1.0 / alpha])
    return float(np.linalg.norm(d[:, None] * (K_hat - K) * d) / np.linalg.norm(d[:, None] * K * d))


def _linear_wrench(pose: pin.SE3) -> np.ndarray:
    return W0 - K_TRUE @ small_motion(pose, pin.SE3.Identity())


ESTIMATORS = {
    "probe": lambda: ProbeEstimator(CONFIG),
    "rls": lambda: RecursiveLeastSquares(CONFIG),
    "rls-symmetric": lambda: RecursiveLeastSquares(CONFIG, projection="symmetric"),
    "rls-psd": lambda: RecursiveLeastSquares(CONFIG, projection="psd"),
}


def _drive(estimator: StiffnessEstimator, ticks: int) -> pin.SE3:
    """Let the estimator drive (probe/excite) on the linear environment; then keep exciting."""
    pose = pin.SE3.Identity()
    for _ in range(ticks):
        wrench = _linear_wrench(pose)
        if estimator.ready:
            estimator.update(pose, wrench)
            twist = estimator.excitation_twist(limit_gap=20.0)
        else:
            twist = estimator.probe_twist(pose, wrench)
        assert np.all(np.isfinite(twist))
        pose = apply_twist(pose, twist, CONFIG.dt)
    return pose


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_every_estimator_recovers_a_linear_stiffness(name):
    estimator = ESTIMATORS[name]()
    assert not estimator.ready
    _drive(estimator, 3000)
    assert estimator.ready
    K_hat = estimator.stiffness
    assert K_hat.shape == (6, 6)
    assert np.all(np.isfinite(K_hat))
    target = K_TRUE
    if name == "rls-symmetric" or name == "rls-psd":
        target = 0.5 * (K_TRUE + K_TRUE.T)
    # noise-free: the probe's finite legs and the RLS's forgetting leave < 2 %
    assert relative_error(K_hat, target) < 0.02, relative_error(K_hat, target)


@pytest.mark.parametrize("name", ["rls-symmetric", "rls-psd"])
def test_projections(name):
    estimator = ESTIMATORS[name]()
    _drive(estimator, 1000)
    K_hat = estimator.stiffness
    assert np.allclose(K_hat, K_hat.T)
    if name == "rls-psd":
        assert np.linalg.eigvalsh(K_hat).min() >= -1e-9


def test_rls_does_not_wind_up_without_excitation():
    estimator = RecursiveLeastSquares(CONFIG)
    pose = _drive(estimator, 2000)
    for _ in range(CONFIG.estimator.filter_window + 50):  # let the increment window settle
        estimator.update(pose, _linear_wrench(pose))
    K_before = estimator.stiffness.copy()
    trace_before = np.trace(estimator.filter.P)
    for _ in range(5000):  # holding still: nothing to learn, nothing may grow
        estimator.update(pose, _linear_wrench(pose))
    assert np.array_equal(estimator.stiffness, K_before)
    assert np.trace(estimator.filter.P) <= max(trace_before, 6.0 * estimator.filter.p0) + 1e-9


def test_uncertainty_falls_as_the_estimate_improves():
    estimator = RecursiveLeastSquares(CONFIG)
    _drive(estimator, 300)
    early = estimator.uncertainty
    _drive(estimator, 3000)
    assert estimator.uncertainty < 0.5 * early


def _excite(
    estimator: RecursiveLeastSquares,
    stiffness: np.ndarray,
    ticks: int,
    sensor: sm.sensing.ForceSensor | None = None,
    offset: np.ndarray | None = None,
    pose: pin.SE3 | None = None,
) -> pin.SE3:
    """Excite in place from ``pose`` against w = W0 + offset − K δξ, read through ``sensor``
    (default: the noise of an ATI-class sensor after its 200-sample filter, without the lag)."""
    rng = np.random.default_rng(0)
    pose = pin.SE3.Identity() if pose is None else pose
    for _ in range(ticks):
        wrench = W0 - stiffness @ small_motion(pose, pin.SE3.Identity())
        if offset is not None:
            wrench = wrench + offset
        if sensor is None:
            wrench = wrench + rng.normal(0.0, [0.003] * 3 + [1.5e-4] * 3)
        else:
            wrench = sensor.measure(wrench)
        if estimator.ready:
            estimator.update(pose, wrench)
            twist = estimator.excitation_twist(limit_gap=20.0)
        else:
            twist = estimator.probe_twist(pose, wrench)
        pose = apply_twist(pose, twist, CONFIG.dt)
    return pose


def test_rls_detects_a_change_of_stiffness_and_reidentifies_it():
    estimator = RecursiveLeastSquares(CONFIG)
    pose = _excite(estimator, K_TRUE, 3000)
    assert estimator.changes == 0  # noise alone is no change
    assert estimator.misfit < 0.05
    assert not estimator.exploring
    assert estimator.settled
    other = K_TRUE.copy()
    other[:3, :3] = np.diag([100.0, 2000.0, 900.0])  # a new region: another constraint
    pose = _excite(estimator, other, 50, pose=pose)
    assert estimator.changes == 1
    assert estimator.exploring
    assert not estimator.settled
    _excite(estimator, other, 800, pose=pose)
    assert not estimator.exploring
    assert estimator.settled
    assert relative_error(estimator.stiffness, other) < 0.05, relative_error(
        estimator.stiffness, other
    )
    assert estimator.changes == 1


def test_a_wrench_step_is_not_taken_for_a_stiffness():
    """A 20 N step of the wrench at the same K (a preloaded contact snapping in), read through
    the 200-sample filter: 220 ticks of increments that no motion explains, which are skipped
    rather than fitted (fitted, they made K̂ ~30 000 N/m and the robot held for good)."""
    config = CONFIG.replace(safety={"sensor_filter_window": 200})
    sensor = sm.sensing.ForceSensor(
        sm.SensorConfig(force_noise=0.05, torque_noise=0.0025, filter_window=200), seed=1
    )
    estimator = RecursiveLeastSquares(config)
    pose = _excite(estimator, K_TRUE, 3000, sensor)
    assert relative_error(estimator.stiffness, K_TRUE) < 0.05
    step = np.array([20.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    peak = 0.0
    for _ in range(10):
        pose = _excite(estimator, K_TRUE, 50, sensor, offset=step, pose=pose)
        peak = max(peak, relative_error(estimator.stiffness, K_TRUE))
    assert peak < 0.2, peak


def test_a_much_stiffer_environment_is_learnt_after_the_gate():
    """A 30× stiffer K at a continuous wrench (contact with a stiff body): its increments are
    first gated as a step, then, persisting, fitted — within the gate plus the settling time."""
    estimator = RecursiveLeastSquares(CONFIG)
    pose = _excite(estimator, K_TRUE, 3000)
    _excite(estimator, 30.0 * K_TRUE, 1200, pose=pose)
    assert estimator.changes == 1
    assert relative_error(estimator.stiffness, 30.0 * K_TRUE) < 0.05


def test_rls_change_detection_can_be_disabled():
    estimator = RecursiveLeastSquares(CONFIG.replace(estimator={"change_threshold": np.inf}))
    pose = _excite(estimator, K_TRUE, 2000)
    _excite(estimator, 3.0 * K_TRUE, 500, pose=pose)
    assert estimator.changes == 0
    assert not estimator.exploring


def test_lag_compensation_recovers_the_current_wrench():
    """Through a 200-sample average the measured wrench lags by 100 ms; filtering the poses
    alike and moving the reading by K̂ puts it back where it is now."""
    compensator = LagCompensator(200)
    sensor = sm.sensing.ForceSensor(sm.SensorConfig(filter_window=200))
    pose = pin.SE3.Identity()
    for _ in range(600):
        compensator.update(pose)
        measured = sensor.measure(_linear_wrench(pose))
        pose = apply_twist(pose, np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0]), CONFIG.dt)
    compensator.update(pose)
    true = _linear_wrench(pose)
    measured = sensor.measure(true)
    assert np.linalg.norm(measured - true) > 1.0  # 700 N/m × 2 mm of lag
    assert np.linalg.norm(compensator.correct(measured, K_TRUE) - true) < 0.05
    assert np.array_equal(LagCompensator(1).correct(measured, K_TRUE), measured)


@pytest.mark.parametrize("name", sorted(EXCITATIONS))
def test_excitation_is_zero_mean_and_bounded(name):
    excitation = make_excitation(name, 5e-4, 0.01, 1e-3)
    assert excitation is not None
    displacement = np.zeros(6)
    peak = np.zeros(6)
    for tick in range(6000):
        displacement += excitation.twist(tick) * 1e-3
        peak = np.maximum(peak, np.abs(displacement))
    bound = np.array([5e-4] * 3 + [0.01] * 3)
    assert np.all(peak <= 2.0 * bound + 1e-9)
    assert np.all(peak >= 0.5 * bound)  # every axis is excited


def test_excitation_scale_adapts():
    assert adaptive_scale(10.0, 5.0, 1.0, 0.3) == 1.0
    assert adaptive_scale(0.0, 5.0, 1.0, 0.3) == 0.0  # at the limit: no excitation
    assert adaptive_scale(2.5, 5.0, 1.0, 0.3) == pytest.approx(0.5)
    assert adaptive_scale(10.0, 5.0, 0.0, 0.3) == pytest.approx(0.3)  # known well: the floor
    with pytest.raises(sm.InvalidArgumentError, match="excitation"):
        make_excitation("chirp", 1e-3, 1e-2, 1e-3)


def test_sensor_is_seeded_filtered_and_faulty_on_request():
    config = sm.SensorConfig(force_noise=0.5, torque_noise=0.01, force_bias=1.0)
    a = [sm.sensing.ForceSensor(config, seed=3).measure(np.zeros(6)) for _ in range(2)]
    assert np.array_equal(a[0], a[1])  # same seed, same reading
    raw = sm.sensing.ForceSensor(config, seed=1)
    samples = np.array([raw.measure(np.zeros(6)) for _ in range(4000)])
    assert np.mean(samples[:, 0]) == pytest.approx(1.0, abs=0.05)  # bias
    assert np.std(samples[:, 0]) == pytest.approx(0.5, rel=0.1)
    filtered = sm.sensing.ForceSensor(dataclasses.replace(config, filter_window=100), seed=1)
    smooth = np.array([filtered.measure(np.zeros(6)) for _ in range(4000)])[200:]
    assert np.std(smooth[:, 0]) < 0.2 * np.std(samples[:, 0])  # ≈ 1/√100
    drops = sm.sensing.ForceSensor(sm.SensorConfig(dropout_probability=0.5), seed=0)
    readings = np.array([drops.measure(np.ones(6)) for _ in range(200)])
    assert 40 < np.isnan(readings[:, 0]).sum() < 160
    stale = sm.sensing.ForceSensor(sm.SensorConfig(stale_probability=0.5), seed=0)
    values = np.array([stale.measure(np.full(6, float(k))) for k in range(200)])
    assert np.sum(np.diff(values[:, 0]) == 0.0) > 40


# Issue 4's acceptance, with each problem's default sensor (noise, 200-sample filter): the
# online estimate is within 10 % of the true K within 2 s (measured: 0.29–0.75 s, while the
# robot excites in place before moving). During fast motion the estimate lags a K that changes
# along the path (see the note on issue 4), which is not asserted here.
@pytest.mark.parametrize(
    "name",
    [
        "triangle_goal_a",
        "flexible_hinge",
        "membrane",
        "line_spring",
    ],
)
def test_online_estimate_within_10_percent_within_2_s(name):
    problem = sm.load_problem(f"problems/{name}.toml")
    problem = dataclasses.replace(problem, duration=2.0)
    episode = sm.simulate(problem, stop_at_goal=False)
    errors = [
        relative_error(K_hat, K)
        for K_hat, K in zip(episode.stiffness_estimate, episode.stiffness_true, strict=True)
    ]
    assert min(errors) <= 0.10, min(errors)
    assert episode.max_wrench_ratio <= 1.01


# Paper section VI.B with the online estimate under each problem's default sensor noise: the
# constraint is recognised from K̂ at the end of the in-place excitation (before the motion
# changes K), with the paper's accuracy (≤ 5°, hinge line ≤ 5 mm).
_LINE = np.array([0.15, 0.1, 0.071]) / np.linalg.norm([0.15, 0.1, 0.071])


@pytest.mark.parametrize(
    ("name", "kind", "axis"),
    [
        ("line_spring", "linear_spring", _LINE),
        ("flexible_hinge", "flexible_hinge", np.array([1.0, 0.0, 0.0])),
        ("membrane", "membrane", np.array([0.0, 0.0, 1.0])),
    ],
)
def test_constraint_recognised_from_the_online_estimate(name, kind, axis):
    problem = dataclasses.replace(
        sm.load_problem(f"problems/{name}.toml"), duration=1.9
    )  # 0.3 s: lag check
    episode = sm.simulate(problem, stop_at_goal=False)
    last_probe = int(np.flatnonzero(episode.status == sm.Status.PROBING.value)[-1])
    estimate = sm.classify(episode.stiffness_estimate[last_probe + 1])
    assert estimate.kind == kind
    assert np.degrees(sm.eigenscrew.axis_angle(estimate.axis, axis)) <= 5.0
    if kind == "linear_spring":  # 789.1 and 650.4 N/m across (problem file), 1617 N/m along
        assert estimate.parameters["transverse_stiffness"] == pytest.approx(719.75, rel=0.15)
        assert estimate.parameters["stiffness"] == pytest.approx(1617.0, rel=0.05)
    if kind == "flexible_hinge":
        # the true hinge line: parallel to x through (0, −0.1, 0) of the task frame
        gripper = episode.pose[last_probe + 1][:3, 3]  # K̂'s reference point, task frame
        offset = estimate.point - (np.array([0.0, -0.1, 0.0]) - gripper)
        distance = np.linalg.norm(np.cross(offset, axis))
        assert distance <= 5e-3


def test_estimate_reidentified_within_1_s_of_each_region_change():
    """regions.toml: each change of region is detected, the robot slows down and excites, and
    K̂ is within 10 % of the new region's K within 1 s of crossing its boundary (measured:
    0.58 s and 0.48 s); the limit holds throughout and the goal is still reached."""
    problem = sm.load_problem("problems/regions.toml")
    episode = sm.simulate(problem)
    assert episode.reached_goal
    assert episode.max_wrench_ratio <= 1.01
    errors = np.array(
        [
            relative_error(K_hat, K)
            for K_hat, K in zip(episode.stiffness_estimate, episode.stiffness_true, strict=True)
        ]
    )
    exploring = episode.status == sm.Status.EXPLORING.value
    z = episode.pose[:, 2, 3]
    for boundary in (-0.01498594, -0.02997188):  # R1 → R2 → R3 (see the problem file)
        crossing = int(np.flatnonzero(z < boundary)[0])
        assert exploring[crossing : crossing + 200].any()  # detected within 0.2 s
        assert errors[crossing : crossing + 1000].min() <= 0.10
    # exactly two explorations: one per change, no false alarm
    assert np.count_nonzero(np.diff(exploring.astype(int)) == 1) == 2


def _old_psd_projection(K: np.ndarray) -> np.ndarray:
    """The RLS "psd" projection as estimation.py wrote it before using spatial's."""
    sym = 0.5 * (K + K.T)
    values, vectors = np.linalg.eigh(sym)
    return (vectors * np.clip(values, 0.0, None)) @ vectors.T


def test_psd_projection_is_bitwise_the_hand_written_one():
    rng = np.random.default_rng(20261220)
    for _ in range(300):
        K = rng.normal(size=(6, 6)) * 10.0 ** rng.uniform(-3.0, 4.0)
        np.testing.assert_array_equal(symmetric_psd_part(K), _old_psd_projection(K))
    estimator = RecursiveLeastSquares(CONFIG, projection="psd")
    _drive(estimator, 1000)
    raw = estimator.filter.theta.T * estimator._scale  # the unprojected estimate of the last update
    np.testing.assert_array_equal(estimator.stiffness, _old_psd_projection(raw))


# ---------------------------------------------------------------------- the RLS parts


def test_rls_filter_recovers_a_linear_map_and_caps_its_covariance() -> None:
    from safe_manip.estimation import RlsFilter

    rng = np.random.default_rng(5)
    truth = rng.normal(size=(6, 6))
    rls = RlsFilter(forgetting=1.0)
    for _ in range(1000):
        x = rng.normal(size=6)
        rls.update(x, rls.residual(x, x @ truth))
    # the prior Θ = 0, weighted by 1/p0 = 0.01, biases the fit by ~0.01/N relative
    np.testing.assert_allclose(rls.theta, truth, atol=1e-4)
    assert np.trace(rls.P) <= 6.0 * rls.p0 + 1e-9
    rls.reset()
    np.testing.assert_array_equal(rls.P, rls.p0 * np.eye(6))


def test_change_detector_declares_a_change_only_when_the_model_stops_fitting() -> None:
    from safe_manip.estimation import ChangeDetector

    rng = np.random.default_rng(6)
    detector = ChangeDetector(threshold=0.1, rate=0.02, flush=5)
    kwargs = {"ready": True, "exploring": False, "fitting": False}
    for _ in range(500):  # the estimate explains the increments, up to noise
        y = rng.normal(size=6)
        verdict = detector.observe(y, 0.01 * rng.normal(size=6), 0.05, **kwargs)
        assert verdict == (False, False, False)
    assert detector.misfit < 0.01
    changes = []
    for _ in range(200):  # the environment changed: half of every increment is unexplained
        y = rng.normal(size=6)
        changes.append(detector.observe(y, 0.7 * y, 0.05, **kwargs).change)
    assert any(changes)
    assert detector.misfit > 0.1


def test_change_detector_skips_the_onset_of_a_wrench_step() -> None:
    from safe_manip.estimation import ChangeDetector

    detector = ChangeDetector(threshold=0.1, rate=0.02, flush=3)
    kwargs = {"ready": True, "exploring": False, "fitting": False}
    small = np.full(6, 1e-3)
    for _ in range(100):
        detector.observe(small, 1e-4 * small, 0.05, **kwargs)
    step = np.full(6, 5.0)  # 1000× the predicted change: a step, not a stiffness
    verdicts = [detector.observe(step, step, 0.05, **kwargs) for _ in range(5)]
    assert verdicts[0].skip  # do not fit it ...
    assert verdicts[0].change  # ... and slow down at once
    assert all(v.skip for v in verdicts[:3])
    assert not verdicts[3].skip  # it persists: a stiffer environment, fitted from now on


def test_warmup_policy_returns_towards_the_start_at_the_limit() -> None:
    from safe_manip.estimation import WarmupPolicy

    config = sm.ControllerConfig()
    policy = WarmupPolicy(config, lag=10)
    pose = np.array([0.002, 0.0, 0.0, 0.0, 0.0, 0.0])
    excite = lambda gap: np.full(6, 0.01) * min(1.0, max(0.0, gap / 5.0))  # noqa: E731
    free = policy.twist(np.zeros(6), None, pose, excite)
    np.testing.assert_allclose(free, np.full(6, 0.01))  # far from the limit: excitation only
    at_limit = policy.twist(np.array([config.safety.w_max, 0, 0, 0, 0, 0]), None, pose, excite)
    assert at_limit[0] < 0.0  # back towards the start pose
    np.testing.assert_allclose(at_limit[1:], 0.0)


# ---------------------------------------------------------------------- exact increments

BUSHING = sm.SpringEnvironment(
    [sm.Bushing(pin.SE3.Identity(), pin.SE3.Identity(), [700.0, 800.0, 300.0], [1.2, 1.5, 2.0])]
)


def test_motion_increment_is_the_exact_relative_motion() -> None:
    """The increment between two poses given as small motions from a third is the motion
    between them (what a stiffness maps), whatever their distance from the reference."""
    rng = np.random.default_rng(11)
    reference = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
    for angle in (0.05, 0.2, 0.5, 1.5):
        axis = rng.normal(size=3)
        old = pin.SE3(pin.exp3(angle * axis / np.linalg.norm(axis)), rng.normal(size=3) * 0.1)
        old = old * reference
        new = apply_twist(old, rng.normal(size=6) * 1e-2)
        exact = small_motion(new, old)
        got = motion_increment(small_motion(new, reference), small_motion(old, reference))
        np.testing.assert_allclose(got, exact, atol=1e-12)


@pytest.mark.parametrize("angle", [0.2, 0.5])
def test_rls_recovers_a_rotational_stiffness_far_from_its_first_pose(angle) -> None:
    """A bushing (torsion 1.2–2 N·m/rad) turned by 0.2 or 0.5 rad about (1, 1, 0)/√2 from
    where the estimator started, then excited in place: K̂ is the true K there within 1 %
    (measured 0.46 % and 0.57 %). With the difference of rotation vectors as the regressor's
    rotation (first order) it was 6.3 % and 16.7 % off: a cross-axis error of angle/2."""
    estimator = RecursiveLeastSquares(CONFIG)
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    turn = np.concatenate([np.zeros(3), axis * angle])  # over 1 s
    rng = np.random.default_rng(0)
    pose = pin.SE3.Identity()
    for tick in range(6000):
        wrench = BUSHING.wrench(pose) + rng.normal(0.0, [0.003] * 3 + [1.5e-4] * 3)
        if estimator.ready:
            estimator.update(pose, wrench)
            twist = estimator.excitation_twist(limit_gap=20.0)
        else:
            twist = estimator.probe_twist(pose, wrench)
        if 500 <= tick < 1500:
            twist = twist + turn
        pose = apply_twist(pose, twist, CONFIG.dt)
    assert np.linalg.norm(pin.log3(pose.rotation)) == pytest.approx(angle, abs=0.01)
    error = relative_error(estimator.stiffness, BUSHING.stiffness(pose))
    assert error < 0.01, error
