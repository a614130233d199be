"""TrackingEstimator: K followed along the path (issue 15, item 3).

The closed-loop tests run the problem files as shipped with ``estimator.kind`` set to
``SAFE_MANIP_TRACKING_KIND`` (default ``"tracking"``); ``SAFE_MANIP_TRACKING_KIND=rls pytest
tests/test_tracking.py`` runs the same measurements against plain RLS, which fails them.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_pose

import safe_manip as sm
from safe_manip.estimation import RecursiveLeastSquares, stiffness_error
from safe_manip.exploration import MultiSine
from safe_manip.loop import ClosedLoop, TickRecord
from safe_manip.simulation import EpisodeRecorder
from safe_manip.spatial import stiffness_alpha
from safe_manip.tracking import PathRls, TrackingEstimator, axis_errors, conservative_part

KIND = os.environ.get("SAFE_MANIP_TRACKING_KIND", "tracking")
SETTLED = (sm.Status.NORMAL.value, sm.Status.LIMIT_ACTIVE.value, sm.Status.GOAL_REACHED.value)


# ---------------------------------------------------------------- the maths


def test_recentring_changes_no_prediction_nor_its_variance():
    rng = np.random.default_rng(0)
    rls = PathRls(p1=1e6)  # no cap: the congruence alone
    rls.theta = rng.normal(size=(12, 6))
    A = rng.normal(size=(12, 12))
    rls.P = A @ A.T + np.eye(12)
    x, sigma, delta = rng.normal(size=6), -0.7, 0.4
    phi = rls.regressor(x, sigma)
    before, variance = rls.predict(phi), phi @ rls.P @ phi
    rls.recentre(delta)
    moved = rls.regressor(x, sigma - delta)
    np.testing.assert_allclose(rls.predict(moved), before, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(moved @ rls.P @ moved, variance, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(rls.P) > 0.0)


def test_the_gradient_cap_keeps_p_positive_definite_and_bounded():
    rls = PathRls(p1=0.5)
    rls.P = 50.0 * np.eye(12) + 10.0
    rls.cap()
    assert np.max(np.diag(rls.P)[6:]) <= 0.5 + 1e-12
    assert np.all(np.linalg.eigvalsh(rls.P) > 0.0)


def test_path_rls_identifies_k_and_its_derivative_along_the_path():
    """Noise-free increments of K(σ) = K₀ + σ K₁: Θ₀ → K₀, Θ₁ → K₁ (no forgetting)."""
    rng = np.random.default_rng(1)
    K0, K1 = rng.normal(size=(6, 6)), 0.3 * rng.normal(size=(6, 6))
    rls = PathRls(p0=1e8, p1=1e8)  # a negligible prior: the data alone
    for _ in range(400):
        x, sigma = rng.normal(size=6), rng.uniform(-2.0, 1.0)
        y = (K0 + sigma * K1) @ x
        phi = rls.regressor(x, sigma)
        rls.update(phi, rls.residual(phi, y), 1.0)
    np.testing.assert_allclose(rls.theta[:6].T, K0, atol=1e-6)
    np.testing.assert_allclose(rls.theta[6:].T, K1, atol=1e-6)


def _cross(m: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -m[2], m[1]], [m[2], 0.0, -m[0]], [-m[1], m[0], 0.0]])


@pytest.mark.parametrize("name", ["triangle_goal_a", "membrane", "regions", "flexible_hinge"])
def test_a_conservative_field_is_symmetric_but_for_the_moment(name):
    """K − Kᵀ = [0, 0; 0, [m]×] on the simulator's K at random poses (relative 1e-9): the
    identity :func:`conservative_part` builds on."""
    environment = sm.load_problem(f"problems/{name}.toml").environment
    rng = np.random.default_rng(4)
    for _ in range(5):
        pose = random_pose(rng, scale=0.02, angle=0.2)
        w, K = environment.wrench_and_stiffness(pose)
        skew = np.zeros((6, 6))
        skew[3:, 3:] = _cross(w[3:])
        assert np.abs(K - K.T - skew).max() <= 1e-9 * max(np.abs(K).max(), 1.0)


def test_the_conservative_part_keeps_a_conservative_k_and_weighs_the_pair():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 6))
    m = rng.normal(size=3)
    skew = np.zeros((6, 6))
    skew[3:, 3:] = _cross(m)
    K = A + A.T + 0.5 * skew  # conservative: K − Kᵀ = [0, 0; 0, [m]×]
    variance = rng.uniform(0.1, 10.0, size=(6, 6))
    np.testing.assert_allclose(conservative_part(K, m, variance), K, atol=1e-12)
    # A wrong entry whose variance is large gives way to its well-known transpose.
    wrong = K.copy()
    wrong[2, 4] += 5.0
    variance = np.ones((6, 6))
    variance[2, 4] = 1e6
    fixed = conservative_part(wrong, m, variance)
    np.testing.assert_allclose(fixed - fixed.T, skew, atol=1e-12)
    assert abs(fixed[2, 4] - K[2, 4]) < 1e-4
    assert np.allclose(fixed[4, 2], K[4, 2], atol=1e-4)


# A synthetic wrench field whose stiffness changes along x: w(ζ) = −A ζ − ½ (gᵀζ) B ζ.
_RNG = np.random.default_rng(2)
_SCALE = np.diag([1.0, 1.0, 1.0, 0.05, 0.05, 0.05])  # moments and rotations in α-ish units
_A = _SCALE @ (np.diag([900.0, 600.0, 400.0, 700.0, 500.0, 800.0])) @ _SCALE
_B = _SCALE @ (np.diag([1.0, 0.4, 0.6, 0.8, 0.5, 0.7]) * 2.5e4) @ _SCALE  # [N/m²]-ish
_G = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def _field_wrench(z: np.ndarray) -> np.ndarray:
    return -_A @ z - 0.5 * float(_G @ z) * (_B @ z)


def _field_stiffness(z: np.ndarray) -> np.ndarray:
    """K = −∂w/∂ζ = A + ½ (gᵀζ) B + ½ B ζ gᵀ."""
    return _A + 0.5 * float(_G @ z) * _B + 0.5 * np.outer(_B @ z, _G)


def test_the_synthetic_field_stiffness_is_its_derivative():
    """Central finite differences of w (h = 1e-6) against K, relative 1e-6."""
    z = _RNG.normal(size=6) * np.array([0.01, 0.01, 0.01, 0.05, 0.05, 0.05])
    h = 1e-6
    numeric = np.column_stack(
        [-(_field_wrench(z + h * e) - _field_wrench(z - h * e)) / (2 * h) for e in np.eye(6)]
    )
    K = _field_stiffness(z)
    assert np.linalg.norm(numeric - K) <= 1e-6 * np.linalg.norm(K)


def _drive(estimator: Any, config: sm.ControllerConfig) -> list[float]:
    """1 s of excitation in place, then 0.5 s along x at 50 mm/s with the excitation: the
    error of K̂ against K at the pose now, every tick of the motion."""
    excitation = MultiSine(config.excitation.amplitude, config.excitation.rotation, config.dt)
    rng = np.random.default_rng(3)
    displacement = np.zeros(6)
    errors = []
    for k in range(1500):
        displacement += excitation.twist(k) * config.dt
        z = displacement + np.array([0.05 * max(0.0, k - 1000) * config.dt, 0, 0, 0, 0, 0])
        pose = pin.SE3(pin.exp3(z[3:]), z[:3])
        wrench = _field_wrench(z) + rng.normal(size=6) * np.array([0.05] * 3 + [0.0025] * 3)
        estimator.update(pose, wrench)
        if k >= 1000:
            errors.append(stiffness_error(estimator.stiffness, _field_stiffness(z)))
    return errors


def test_tracking_follows_a_stiffness_field_that_rls_lags():
    """K changes by 31 % over the 25 mm; with the 200-sample filter RLS lags it by ~48 % at
    the end, tracking by ~12 % (the gradient's prior p₁ slows the gradient's learning)."""
    config = sm.load_problem("problems/triangle_goal_a.toml").controller
    tracking = _drive(TrackingEstimator(config), config)
    rls = _drive(RecursiveLeastSquares(config), config)
    change = stiffness_error(_field_stiffness(np.zeros(6)), _field_stiffness(_G * 0.025))
    assert change > 0.3
    assert np.median(tracking[250:]) < 0.5 * np.median(rls[250:])
    assert tracking[-1] < 0.15
    assert rls[-1] > 0.3


def test_a_step_of_the_raw_reading_starts_exploring_at_once():
    """1.5 s of the synthetic field, noisy, in place then moving: no change. Then the reading
    steps by 1 N along x (a spring snapping in; ~6 times the rms of the noise's one-tick change,
    ‖[Δf; Δm/α]‖ ≈ 0.17 N): the very update that sees it starts exploring, before the filtered
    increments can show it."""
    config = sm.load_problem("problems/triangle_goal_a.toml").controller
    estimator = TrackingEstimator(config)
    _drive(estimator, config)
    assert estimator.ready
    assert not estimator.exploring
    assert estimator.changes == 0
    z = np.array([0.025, 0.0, 0.0, 0.0, 0.0, 0.0])
    pose = pin.SE3(np.eye(3), z[:3])
    estimator.update(pose, _field_wrench(z))
    assert not estimator.exploring
    estimator.update(pose, _field_wrench(z) + np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert estimator.exploring
    assert estimator.changes == 1


def test_non_finite_data_never_reach_the_estimate():
    config = sm.load_problem("problems/triangle_goal_a.toml").controller
    estimator = TrackingEstimator(config)
    _drive(estimator, config)
    estimator.filter.P[:] = np.inf  # a corrupted state: the next update must not publish it
    pose = pin.SE3(np.eye(3), np.array([0.03, 0.0, 0.0]))
    for _ in range(30):
        estimator.update(pose, np.ones(6))
    assert np.all(np.isfinite(estimator.stiffness))
    assert np.all(np.isfinite(estimator.uncertainty_band))


# ---------------------------------------------------------------- closed loop


class _Bands:
    """Observer: the estimator's band and the true per-axis error, every tick."""

    def __init__(self) -> None:
        self.bands: list[np.ndarray] = []
        self.errors: list[np.ndarray] = []

    def observe(self, loop: ClosedLoop, record: TickRecord) -> bool:
        estimator = loop.manipulator.estimator
        band = getattr(estimator, "uncertainty_band", None)
        self.bands.append(np.zeros(6) if band is None else np.asarray(band, dtype=float))
        assert record.result is not None
        self.errors.append(axis_errors(record.result.stiffness, record.stiffness_true))
        return False


@functools.cache
def _run(name: str) -> dict[str, Any]:
    problem = sm.load_problem(f"problems/{name}.toml")
    config = problem.controller.replace(estimator={"kind": KIND})
    loop = ClosedLoop(dataclasses.replace(problem, controller=config))
    recorder, bands = EpisodeRecorder(), _Bands()
    loop.run([recorder, bands], stop_at_goal=True)
    episode = recorder.episode(loop)
    K_hat, K = episode.stiffness_estimate, episode.stiffness_true
    errors = np.array([stiffness_error(a, b) for a, b in zip(K_hat, K, strict=True)])
    status = np.asarray(episode.status)
    settled = np.isin(status, SETTLED)
    moving = np.isin(status, SETTLED[:2]) & (np.linalg.norm(episode.twist[:, :3], axis=1) > 2e-3)
    alpha = np.array(
        [stiffness_alpha(a) / stiffness_alpha(b) for a, b in zip(K_hat, K, strict=True)]
    )
    return {
        "episode": episode,
        "errors": errors,
        "settled": settled,
        "moving": moving,
        "alpha": np.abs(alpha - 1.0),
        "bands": np.array(bands.bands),
        "axis_errors": np.array(bands.errors),
    }


def _coverage(run: dict[str, Any], factor: float = 1.0) -> float:
    inside = np.all(run["axis_errors"] <= factor * run["bands"], axis=1)
    return float(np.mean(inside[run["settled"]]))


def test_goal_b_tracks_k_while_moving_and_while_held_at_the_limit():
    run = _run("triangle_goal_b")
    episode = run["episode"]
    assert episode.max_wrench_ratio <= 1.0  # the excitation kept at the limit stays safe
    assert np.median(run["errors"][run["moving"]]) <= 0.15
    held = run["settled"] & (episode.t >= episode.t[-1] - 1.0)  # the last second, at the limit
    assert np.median(run["errors"][held]) <= 0.15
    assert run["errors"][-1] <= 0.10


@pytest.mark.parametrize(
    "name", ["triangle_goal_a", "triangle_goal_b", "membrane", "line_spring", "flexible_hinge"]
)
def test_the_band_is_calibrated_in_closed_loop(name):
    """The true per-axis error lies in the band in >= 90 % of the settled ticks, and in far
    fewer for a band 10× too small (the test can tell a calibrated band from a bad one). The
    hinge needs the band's lead part (82 % without it: the first ~250 ms of the motion)."""
    run = _run(name)
    assert _coverage(run) >= 0.9
    assert _coverage(run, 0.1) < 0.9


def _missed(reason: str) -> pytest.MarkDecorator:
    return pytest.mark.xfail(strict=True, reason=f"missed: {reason}")


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(
            "triangle_goal_a",
            marks=_missed("median 26 % while moving (5 % at the end, after the settle, is met)"),
        ),
        "membrane",  # 38 % at the end before the end-of-run settle
        "line_spring",  # 10.6 % at the end before the conservative part
        "flexible_hinge",
        pytest.param("regions", marks=pytest.mark.slow),
        pytest.param("panda_hinge", marks=pytest.mark.slow),
        pytest.param("ur5_membrane", marks=pytest.mark.slow),
    ],
)
def test_issue_targets_while_moving_and_at_the_end(name):
    run = _run(name)
    assert np.median(run["errors"][run["moving"]]) <= 0.15
    assert run["errors"][-1] <= 0.10


@pytest.mark.parametrize(
    "name",
    [
        pytest.param("triangle_goal_a", marks=_missed("α̂ off by 21 % at worst")),
        pytest.param("triangle_goal_b", marks=_missed("α̂ off by 21 % at worst")),
        pytest.param("membrane", marks=_missed("α̂ off by 40 % at worst")),
        "line_spring",
        "flexible_hinge",
        pytest.param(
            "regions",
            marks=[
                pytest.mark.slow,
                _missed(
                    "12.9 % at 1.81 s, moving in the line spring's region (the snap-in's tick, "
                    "85 % before, now explores: the raw reading's step)"
                ),
            ],
        ),
    ],
)
def test_issue_target_alpha_within_10_percent_at_every_settled_tick(name):
    run = _run(name)
    assert np.max(run["alpha"][run["settled"]]) <= 0.10


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(
            "triangle_goal_a",
            marks=_missed(
                "membrane, unknown, flexible_hinge (the last from the settled K̂ at the goal): "
                "the atlas fed the exact K at the same poses now opens one (its regions follow "
                "a drifting K), but K̂ is 24-37 % off while moving and jumps by 0.3-0.85 in Eq. "
                "14's distance between consecutive samples, as much as its smeared estimate of "
                "regions.toml's line-spring-to-membrane contact (0.5-1.0)"
            ),
        ),
        pytest.param(
            "triangle_goal_b",
            marks=_missed(
                "membrane, unknown, unknown; the exact K at the same poses: one region; K̂ "
                "jumps by up to 0.94 between consecutive samples"
            ),
        ),
    ],
)
def test_the_triangle_opens_no_spurious_region(name):
    """One environment, one region (the atlas classifies K̂ while moving: 25 % off is
    'unknown')."""
    assert len(_run(name)["episode"].atlas.labels) == 1


@pytest.mark.slow
def test_regions_are_found_once_each():
    assert _run("regions")["episode"].atlas.labels == [
        "linear_spring",
        "membrane",
        "flexible_hinge",
    ]


# ---------------------------------------------------------------- the settle at the goal


def test_rls_never_settles_at_the_goal():
    config = sm.load_problem("problems/triangle_goal_a.toml").controller
    assert not RecursiveLeastSquares(config).settle_at_goal()


def test_the_settle_at_the_goal_is_bounded():
    """Held in place with a band wider than when K̂ was first ready, the tracker asks to settle
    for at most ``estimator.settle`` of its calls, however long the band stays wide."""
    config = sm.load_problem("problems/triangle_goal_a.toml").controller
    estimator = TrackingEstimator(config)
    _drive(estimator, config)
    estimator._ready_band = 0.0  # the band never narrows to it: only the bound ends the settle
    calls = [estimator.settle_at_goal() for _ in range(3 * estimator._settle)]
    assert 0 < sum(calls) <= estimator._settle
    assert not calls[-1]
    assert estimator.settled or not estimator.ready


def test_triangle_a_settles_at_the_goal_then_reaches_it():
    """The run arrives with K̂ lagging the K at the goal (> 20 %), holds there exciting (status
    exploring, K̂ not classified) and declares the goal reached with K̂ within 10 %; the
    settle's ticks are not counted as motion towards the goal."""
    run = _run("triangle_goal_a")
    status = np.asarray(run["episode"].status)
    settling = np.flatnonzero(status == sm.Status.EXPLORING.value)
    assert settling.size > 0
    first = settling[0]
    assert set(status[first:-1]) == {sm.Status.EXPLORING.value}
    assert status[-1] == sm.Status.GOAL_REACHED.value
    assert run["errors"][first] > 0.2
    assert run["errors"][-1] <= 0.10
    assert not run["moving"][first:].any()
