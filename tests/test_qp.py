"""The tick QP: convexity, the linearised wrench limit, feasibility, solvers and fallbacks."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers
from conftest import random_pose
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from safe_manip import ControllerConfig, load_problem
from safe_manip.environment import LineSpring, SpringEnvironment
from safe_manip.planning import OsqpWorkspace, SolveStatus, build_qp, solve_reference
from safe_manip.planning.qp import N_TWIST, symmetric_psd_part
from safe_manip.planning.solvers import FEASIBILITY_TOL, REFERENCE_SETTINGS, constraint_violation
from safe_manip.recording import load_ticks
from safe_manip.spatial import apply_twist, weighted_wrench_norm

CONFIG = ControllerConfig()
ROOT_POSE = pin.SE3(pin.exp3(np.array([0.1, -0.2, 0.3])), np.array([0.5, -0.1, 0.6]))


def _tick(rng: np.random.Generator, K: np.ndarray | None = None, wrench_scale: float = 8.0):
    pose = ROOT_POSE * random_pose(rng, 0.02, 0.1)
    goal = ROOT_POSE * random_pose(rng, 0.04, 0.1)
    if K is None:
        K = np.diag([600.0, 500.0, 400.0, 2.0, 3.0, 1.0]) + rng.normal(size=(6, 6))
    wrench = rng.normal(size=6) * wrench_scale * np.array([1, 1, 1, 0.01, 0.01, 0.01])
    return build_qp(pose, goal, wrench, K, CONFIG)


@settings(max_examples=60, deadline=None)
@given(arrays(float, (6, 6), elements=st.floats(-1e4, 1e4)))
def test_hessian_is_psd_for_any_estimate(K):
    """P ⪰ 0 whatever K̂ is: indefinite, asymmetric, zero."""
    tick = build_qp(
        ROOT_POSE, ROOT_POSE * pin.SE3(np.eye(3), np.ones(3) * 0.01), np.ones(6), K, CONFIG
    )
    eigenvalues = np.linalg.eigvalsh(tick.P[:N_TWIST, :N_TWIST])
    assert np.all(np.isfinite(tick.P))
    assert eigenvalues.min() >= 0.0
    assert np.allclose(tick.P, tick.P.T)


def test_psd_part_clips_negative_directions():
    K = np.diag([3.0, -2.0, 1.0, 0.0, -5.0, 4.0])
    K[0, 1] = 10.0  # asymmetric
    K_s = symmetric_psd_part(K)
    assert np.allclose(K_s, K_s.T)
    assert np.linalg.eigvalsh(K_s).min() >= -1e-12


def test_linearised_wrench_matches_the_true_wrench_for_small_steps():
    """w⁺ = w_e − K ξ dt predicts the environment to second order in the step."""
    env = SpringEnvironment(
        [
            LineSpring([0.1, 0.02, 0.0], [0.0, 0.01, 0.0], 600.0, 0.08),
            LineSpring([-0.05, 0.1, 0.03], [0.01, 0.0, 0.0], 400.0, 0.09),
            LineSpring([0.0, -0.1, -0.05], [0.0, 0.0, 0.02], 300.0, 0.1),
        ]
    )
    rng = np.random.default_rng(3)
    pose = random_pose(rng, 0.01, 0.05)
    w, K = env.wrench_and_stiffness(pose)
    tick = build_qp(pose, pin.SE3.Identity(), w, K, CONFIG)
    for scale in (1e-2, 1e-3):
        twist = rng.normal(size=6) * scale / CONFIG.dt * np.array([1, 1, 1, 10, 10, 10]) * 1e-3
        predicted = tick.predicted_wrench(twist, K, CONFIG.dt)
        true = env.wrench(apply_twist(pose, twist, CONFIG.dt))
        step = np.linalg.norm(twist * CONFIG.dt)
        # Residual is second order: |w_true − w_pred| <= C·|δ|², C ~ K/L ~ 1e4 N/m².
        assert np.linalg.norm(true - predicted) <= 1e5 * step**2
    # and the residual of the zeroth-order prediction is first order (the test can fail):
    assert np.linalg.norm(env.wrench(apply_twist(pose, twist, CONFIG.dt)) - w) > 1e5 * step**2


# HiGHS (installed with cvxpy) is left out: on these ticks its QP solver did not return within
# 10 minutes (seen with highspy 1.16); SCS is a first-order method too loose for 1e-5.
@pytest.mark.parametrize("solver", sorted(set(qpsolvers.available_solvers) & {"clarabel"}))
def test_reference_solvers_agree_with_osqp(solver):
    """Same QP, two backends: twists within 1e-5 (OSQP polished; Clarabel interior point at
    its default 1e-8 tolerances)."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        tick = _tick(rng)
        a = solve_reference(tick, "osqp")
        b = solve_reference(tick, solver)
        assert a.status is SolveStatus.OPTIMAL
        assert b.status is SolveStatus.OPTIMAL
        assert np.allclose(a.twist, b.twist, atol=1e-5)


def test_cvxpy_reference_model_agrees():
    """A readable cvxpy statement of the same tick QP gives the same twist."""
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(5)
    tick = _tick(rng)
    x = cp.Variable(7)
    objective = 0.5 * cp.quad_form(x, cp.psd_wrap(tick.P)) + tick.q @ x
    constraints = [tick.G @ x <= tick.h, x >= tick.lb, x[:N_TWIST] <= tick.ub[:N_TWIST]]
    # to high accuracy: the nominal twist stops 1e-3 inside its bound, which an interior-point
    # method at its default tolerance keeps a few 1e-5 m/s away from
    tol = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}
    cp.Problem(cp.Minimize(objective), constraints).solve(solver="CLARABEL", **tol)
    assert np.allclose(x.value[:N_TWIST], solve_reference(tick, "osqp").twist, atol=1e-5)


def _recorded_ticks() -> list:
    """The committed ticks of the triangle goal-B run (``data/ticks``, scripts/record_ticks.py),
    after the probe and including ticks at the limit: a fixed set, where a fresh run's ticks
    would move with every change of rounding (the limit's degenerate ticks with them)."""
    ticks = load_ticks("data/ticks/triangle_goal_b.npz")
    assert len(ticks) >= 200
    return ticks


@pytest.fixture(scope="module")
def recorded_ticks():
    return _recorded_ticks()


def test_fast_path_matches_reference_on_recorded_ticks(recorded_ticks):
    """Same answers within 1e-6. The cold reference (qpsolvers → fresh OSQP) may, rarely, run
    out of iterations near a degenerate active set (1 of the 200 committed ticks); those ticks
    are counted, not compared, and must stay rare. The fast path must always converge."""
    workspace = OsqpWorkspace()
    worst = 0.0
    reference_failures = 0
    for tick in recorded_ticks:
        fast = workspace.solve(tick)
        ref = solve_reference(tick, "osqp")
        assert fast.status is SolveStatus.OPTIMAL
        if ref.status is not SolveStatus.OPTIMAL:
            reference_failures += 1
            continue
        worst = max(worst, float(np.abs(fast.twist - ref.twist).max()))
    assert reference_failures <= 0.01 * len(recorded_ticks)
    assert worst <= 1e-6


def test_solutions_satisfy_the_constraints_to_1e6(recorded_ticks):
    workspace = OsqpWorkspace()
    at_limit = 0
    for tick in recorded_ticks:
        out = workspace.solve(tick)
        x = np.concatenate([out.twist, [out.slack]])
        assert constraint_violation(tick, x) <= FEASIBILITY_TOL
        at_limit += out.limit_active
    assert at_limit > 0, "the recorded run should include ticks at the wrench limit"


def test_tangent_plane_keeps_predicted_wrench_under_the_limit(recorded_ticks):
    """‖Γ w⁺‖ <= w_lim + 3Δ²/‖Γ w_e‖ (the trust region bounds the tangent-plane error), in the
    planning row's metric: the limit's fixed ‖[f; m/L]‖ (``planning_metric="fixed"``)."""
    config = load_problem("problems/triangle_goal_b.toml").controller
    assert config.planning.metric == "fixed"
    length = config.safety.limit_length
    workspace = OsqpWorkspace()
    for tick in recorded_ticks:
        out = workspace.solve(tick)
        weighted_rate = tick.wrench_rate @ out.twist  # change of Γ w, per tick
        gamma_w = np.array([1, 1, 1] + [1 / length] * 3)
        w_next = gamma_w * tick.wrench - weighted_rate
        norm_now = weighted_wrench_norm(tick.wrench, length)
        bound = tick.wrench_limit + 3 * tick.trust**2 / max(norm_now, 1e-9)
        if tick.limit_value >= 0.0:
            assert np.linalg.norm(w_next) <= bound + 1e-6


def test_above_the_limit_the_qp_stays_feasible_and_reduces_the_wrench():
    rng = np.random.default_rng(2)
    K = np.diag([600.0, 600.0, 600.0, 3.0, 3.0, 3.0])
    wrench = np.array([30.0, 5.0, 0.0, 0.0, 0.0, 0.0])  # 30 N > 25 N
    goal = ROOT_POSE * pin.SE3(np.eye(3), np.array([-0.05, 0.0, 0.0]))  # pulling further in
    tick = build_qp(ROOT_POSE, goal, wrench, K, CONFIG)
    assert tick.limit_value < 0.0
    out = OsqpWorkspace().solve(tick)
    assert out.status is SolveStatus.OPTIMAL
    assert out.slack > 0.0
    predicted = tick.predicted_wrench(out.twist, K, CONFIG.dt)
    length = CONFIG.safety.limit_length  # the planning row's metric (planning_metric="fixed")
    assert weighted_wrench_norm(predicted, length) < weighted_wrench_norm(wrench, length)
    del rng


def test_barrier_form_approaches_the_limit_gradually():
    """With γ < 1 the allowed growth of ‖Γ₆w‖ per tick is γ·h(w_e), smaller than the gap."""
    K = np.diag([600.0, 600.0, 600.0, 3.0, 3.0, 3.0])
    wrench = np.array([20.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    goal = ROOT_POSE * pin.SE3(np.eye(3), np.array([-0.05, 0.0, 0.0]))
    plain = build_qp(ROOT_POSE, goal, wrench, K, CONFIG)
    barrier = build_qp(ROOT_POSE, goal, wrench, K, CONFIG.replace(planning={"barrier_gamma": 0.01}))
    assert np.isclose(barrier.h[0], 0.01 * plain.h[0])
    growth = barrier.limit_row @ OsqpWorkspace().solve(barrier).twist
    assert growth <= 0.01 * barrier.limit_value + 1e-6


def test_non_finite_solver_answer_holds_still(monkeypatch):
    rng = np.random.default_rng(0)
    tick = _tick(rng)

    class Broken:
        found = True
        x = np.full(7, np.nan)

    monkeypatch.setattr(qpsolvers, "solve_problem", lambda *a, **k: Broken())
    out = solve_reference(tick, "osqp")
    assert out.status is SolveStatus.FAILED
    assert np.all(out.twist == 0.0)


def test_infeasible_answer_is_shrunk_to_feasibility(monkeypatch):
    rng = np.random.default_rng(0)
    tick = _tick(rng)

    class TooFast:
        found = True
        x = np.concatenate([tick.ub[:N_TWIST] * 3.0, [0.0]])

    monkeypatch.setattr(qpsolvers, "solve_problem", lambda *a, **k: TooFast())
    out = solve_reference(tick, "osqp")
    assert out.status in (SolveStatus.SHRUNK, SolveStatus.FAILED)
    x = np.concatenate([out.twist, [out.slack]])
    assert constraint_violation(tick, x) <= FEASIBILITY_TOL


def test_crashing_backend_is_reported_not_raised(monkeypatch):
    rng = np.random.default_rng(0)
    tick = _tick(rng)

    def boom(*args, **kwargs):
        raise RuntimeError("backend crashed")

    monkeypatch.setattr(qpsolvers, "solve_problem", boom)
    out = solve_reference(tick, "osqp")
    assert out.status is SolveStatus.FAILED
    assert "crashed" in out.message


def test_unknown_solver_is_named():
    from safe_manip.exceptions import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match="`solver`"):
        solve_reference(_tick(np.random.default_rng(0)), "no_such_solver")


def test_tick_is_a_resolvable_qpsolvers_problem():
    """The tick, as a plain ``qpsolvers.Problem``, re-solved by another backend. Clarabel is
    asked for the accuracy the comparison needs (as in the cvxpy test): the nominal twist stops
    1e-3 inside its bound (5e-5 m/s here), which an interior-point method at its default 1e-8
    gap keeps ~1e-5 m/s away from (1.09e-5 on this tick)."""
    tick = _tick(np.random.default_rng(1))
    assert isinstance(tick, qpsolvers.Problem)
    accurate = REFERENCE_SETTINGS["clarabel"]
    solution = qpsolvers.solve_problem(tick.problem, solver="clarabel", **accurate)
    assert solution.found
    assert np.allclose(solution.x[:N_TWIST], solve_reference(tick).twist, atol=1e-5)


@pytest.mark.parametrize("speed_scale", [1.0, 0.1])
def test_nominal_twist_moves_straight_in_pose_space(speed_scale):
    """Far from the goal, away from the limit, the twist is the pose error scaled as a whole
    into the speed bounds (times ``speed_scale``): translation and rotation stay in step."""
    goal = ROOT_POSE * pin.SE3(pin.exp3(np.array([-0.3, 0.1, 0.05])), np.array([0.02, -0.04, 0.01]))
    K = np.diag([600.0, 500.0, 400.0, 2.0, 3.0, 1.0])
    config = CONFIG.replace(
        planning={"kappa": 0.0}
    )  # κE would tilt the Newton step by κK_s (0.3 % here)
    tick = build_qp(ROOT_POSE, goal, np.zeros(6), K, config, speed_scale=speed_scale)
    twist = solve_reference(tick, "clarabel").twist
    bound = np.array(
        [CONFIG.planning.max_linear_speed] * 3 + [CONFIG.planning.max_angular_speed] * 3
    )
    direction = tick.pose_error / np.max(np.abs(tick.pose_error) / bound)
    assert np.allclose(twist, speed_scale * direction, rtol=2e-3, atol=1e-7)
    assert np.max(np.abs(twist) / bound) == pytest.approx(speed_scale, rel=2e-3)


def test_daqp_fast_path_matches_the_osqp_fast_path(recorded_ticks):
    """DAQP called directly (``solver="daqp"``) solves the same ticks to the same twists."""
    pytest.importorskip("daqp")
    from safe_manip.planning.solvers import DaqpWorkspace

    osqp, daqp = OsqpWorkspace(), DaqpWorkspace()
    worst = 0.0
    for tick in recorded_ticks:
        a, b = osqp.solve(tick), daqp.solve(tick)
        assert b.status is SolveStatus.OPTIMAL
        worst = max(worst, float(np.abs(a.twist - b.twist).max()))
    assert worst <= 1e-6


@pytest.mark.skipif("daqp" not in qpsolvers.available_solvers, reason="pip install daqp")
def test_a_fallback_chain_answers_the_ticks_osqp_fails(recorded_ticks):
    """An OSQP workspace held to 30 iterations fails on the recorded ticks at the limit;
    ``FallbackSolver(that, DaqpWorkspace())`` answers every tick, and where OSQP succeeds the
    chain's answer is OSQP's own."""
    from safe_manip.planning.solvers import DaqpWorkspace, FallbackSolver

    short = {"max_iter": 30}
    alone = OsqpWorkspace(short)
    chain = FallbackSolver(OsqpWorkspace(short), DaqpWorkspace())
    failed = 0
    for tick in recorded_ticks:
        first = alone.solve(tick)
        answer = chain.solve(tick)
        assert answer.status is not SolveStatus.FAILED
        if first.status is SolveStatus.FAILED:
            failed += 1
            assert "fallback 1 (DaqpWorkspace)" in answer.message
        else:
            np.testing.assert_allclose(answer.twist, first.twist, atol=1e-12)
    assert failed >= 1  # the chain was exercised
