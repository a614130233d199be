"""The compiled kernels (safe_manip.kernels) against the readable Python they replace."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import qpsolvers
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_manip as sm
from safe_manip import kernels
from safe_manip.planning.planner import QPPlanner
from safe_manip.planning.qp import N_TWIST, TickQP
from safe_manip.planning.solvers import constraint_violation, make_tick_solver
from safe_manip.recording import load_ticks

PROBLEMS = sorted(Path("problems").glob("*.toml"))


class _BothBuilds(QPPlanner):
    """Builds every tick's QP twice, compiled and from the parts, and keeps the differences."""

    def __init__(self) -> None:
        super().__init__(make_tick_solver("osqp", True))
        self.worst: dict[str, float] = {}
        self.ticks = 0

    def build(self, r):  # type: ignore[no-untyped-def]
        fused = QPPlanner.build(self, r)
        self.compiled = False
        parts = QPPlanner.build(self, r)
        self.compiled = True
        assert fused.part_rows == parts.part_rows
        for name, a, b in (
            ("P", fused.P, parts.P),
            ("q", fused.q, parts.q),
            ("lb", fused.lb, parts.lb),
            ("ub", fused.ub, parts.ub),
            ("A", fused.rows.A, parts.rows.A),
            ("lower", fused.rows.lower, parts.rows.lower),
            ("upper", fused.rows.upper, parts.rows.upper),
            ("limit_row", fused.limit_row, parts.limit_row),
            ("limit_value", np.array(fused.limit_value), np.array(parts.limit_value)),
        ):
            assert a.shape == b.shape, name
            assert np.array_equal(np.isinf(a), np.isinf(b)), f"{name}: other rows can bind"
            finite = np.isfinite(b)
            diff = float(np.max(np.abs(a[finite] - b[finite]), initial=0.0))
            self.worst[name] = max(self.worst.get(name, 0.0), diff / max(1.0, np.abs(b).max()))
        self.ticks += 1
        return fused


@pytest.mark.parametrize("path", PROBLEMS, ids=lambda p: p.stem)
def test_the_fused_qp_equals_the_parts_on_every_tick_of_every_problem(path):
    """build_default_qp (one compiled call) and build_qp from the parts build the same QP, tick
    by tick, along a closed-loop run of each shipped problem (relative to 1 N or 1 m/s)."""
    problem = sm.load_problem(path)
    problem = problem.replace(duration=min(problem.duration, 1.5))
    loop = sm.loop.ClosedLoop(problem)
    both = _BothBuilds()
    loop.manipulator.planner = both
    loop.run([], stop_at_goal=True)
    assert both.ticks > 100
    assert max(both.worst.values()) <= 1e-12, both.worst


def _replay_twists(problem, compiled: bool, solver: str) -> tuple[np.ndarray, np.ndarray]:
    """q̇ of a controller fed the recorded inputs of ``problem``'s closed-loop run."""
    recorded = sm.simulate(problem)
    config = problem.controller.replace(planning={"compiled": compiled, "solver": solver})
    robot = problem.make_robot()
    manip = sm.SafeManipulator(robot, problem.task_frame(robot) * problem.goal, config)
    qdots = np.array(
        [manip.step(q, w).qdot for q, w in zip(recorded.q, recorded.wrench, strict=True)]
    )
    return qdots, recorded.status


@pytest.mark.parametrize(
    ("solver", "tol"),
    [
        pytest.param(
            "daqp",
            1e-9,
            marks=pytest.mark.skipif(
                "daqp" not in qpsolvers.available_solvers, reason="pip install daqp"
            ),
        ),
        ("osqp", 1e-5),
    ],
)
@pytest.mark.parametrize("name", ["triangle_goal_b", "ur5_membrane", "panda_hinge"])
def test_compiled_and_reference_tick_command_the_same_joint_velocities(name, solver, tol):
    """Over the recorded inputs of a run, the compiled and the readable path give the same q̇
    (<= 1e-9 rad/s with an exact solver; at OSQP's tolerance with OSQP)."""
    problem = sm.load_problem(f"problems/{name}.toml")
    problem = problem.replace(duration=min(problem.duration, 2.0))
    fused, status = _replay_twists(problem, True, solver)
    parts, _ = _replay_twists(problem, False, solver)
    assert np.any(status != sm.Status.PROBING.value)  # the QP did run
    assert np.max(np.abs(fused - parts)) <= tol


def _safe_scale_reference(tick, twist, tol=1e-9):
    """TickQP.safe_scale as it was written before it became a kernel call."""
    if not np.isfinite(twist).all():
        return 0.0
    t = 1.0
    over = twist > tick.twist_upper + tol
    under = twist < tick.twist_lower - tol
    if over.any():
        t = min(t, float(np.min(tick.twist_upper[over] / twist[over])))
    if under.any():
        t = min(t, float(np.min(tick.twist_lower[under] / twist[under])))
    A, lower, upper = tick.rows
    demand = A[:, :N_TWIST] @ twist
    base = A[:, N_TWIST] * tick.required_slack(np.zeros(N_TWIST))
    high = demand + base > upper + tol
    low = demand + base < lower - tol
    if high.any():
        room = np.maximum(upper[high] - base[high], 0.0)
        t = min(t, float(np.min(room / demand[high])))
    if low.any():
        room = np.minimum(lower[low] - base[low], 0.0)
        t = min(t, float(np.min(room / demand[low])))
    return max(0.0, t)


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_verify_equals_the_python_checks(seed):
    """kernels.verify = constraint_violation, the wrench-limit row and the safe scale, on
    random QPs and random answers (feasible, infeasible, above the limit)."""
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 12))
    A = rng.normal(size=(m, 7))
    A[0, N_TWIST] = -1.0  # the wrench limit's slack column
    upper = rng.uniform(-0.5, 2.0, m)
    lower = upper - rng.uniform(0.0, 3.0, m)
    upper[rng.random(m) < 0.2] = np.inf
    lower[rng.random(m) < 0.5] = -np.inf
    lower[0] = -np.inf
    box = rng.uniform(0.01, 1.0, N_TWIST)
    lb, ub = np.append(-box, 0.0), np.append(box, np.inf)
    limit_value = float(rng.normal())
    gamma = float(rng.uniform(0.1, 1.0))
    upper[0] = gamma * limit_value
    tick = TickQP(
        np.eye(7),
        np.zeros(7),
        sm.planning.parts.Rows(A, lower, upper),
        lb,
        ub,
        alpha=0.05,
        pose_error=np.zeros(6),
        wrench=np.zeros(6),
        wrench_limit=25.0,
        limit_value=limit_value,
        limit_row=A[0, :N_TWIST],
        wrench_rate=np.eye(6),
        trust=0.2,
        gamma=gamma,
    )
    x = np.append(rng.normal(size=N_TWIST) * rng.choice([1e-3, 0.1, 2.0]), abs(rng.normal()))
    violation, row_value, still, scale = kernels.verify(
        A, lower, upper, lb, ub, tick.limit_row, gamma, limit_value, x, 1e-9
    )
    assert violation == pytest.approx(constraint_violation(tick, x), abs=1e-12)
    assert row_value == pytest.approx(float(tick.limit_row @ x[:N_TWIST]), abs=1e-12)
    assert still == tick.required_slack(np.zeros(N_TWIST))
    assert scale == pytest.approx(_safe_scale_reference(tick, x[:N_TWIST]), abs=1e-12)
    assert tick.safe_scale(x[:N_TWIST]) == scale


def test_verify_on_the_committed_ticks():
    """The same checks on real ticks (goal B at the limit), with the solvers' answers."""
    solver = make_tick_solver("osqp", True)
    for tick in load_ticks("data/ticks/triangle_goal_b.npz"):
        out = solver.solve(tick)
        x = np.append(out.twist, out.slack)
        A, lower, upper = tick.rows
        violation, _, _, scale = kernels.verify(
            A, lower, upper, tick.lb, tick.ub, tick.limit_row, tick.gamma, tick.limit_value, x, 1e-9
        )
        assert violation == pytest.approx(constraint_violation(tick, x), abs=1e-12)
        assert scale == pytest.approx(_safe_scale_reference(tick, out.twist), abs=1e-12)


def _damped_inverse_reference(J_s, threshold, max_damping):
    sigma_min = float(np.linalg.svd(J_s, compute_uv=False)[-1])
    if sigma_min >= threshold:
        if J_s.shape[1] == 6:
            return np.linalg.inv(J_s)
        lam2 = 0.0
    else:
        lam2 = (1.0 - (sigma_min / threshold) ** 2) * max_damping**2
    return J_s.T @ np.linalg.inv(J_s @ J_s.T + lam2 * np.eye(6))


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([6, 7]), st.sampled_from([1.0, 1e-2, 1e-5]))
def test_damped_inverse_equals_numpy(seed, n, smallest):
    """Away from, near and at a singularity, for 6 and 7 joints."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    sigma = np.sort(rng.uniform(0.5, 3.0, 6))[::-1]
    sigma[-1] = smallest
    J_s = U @ np.hstack([np.diag(sigma), np.zeros((6, n - 6))]) @ V.T
    expected = _damped_inverse_reference(J_s, 0.05, 0.02)
    got = kernels.damped_inverse(J_s, 0.05, 0.02)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def _joint_room_reference(q, direction, wanted, dt, base, q_lower, q_upper, v_max, margin):
    scale = wanted
    for d_i, b_i, q_i, lo, hi, v_i in zip(direction, base, q, q_lower, q_upper, v_max, strict=True):
        if d_i == 0.0:
            continue
        room = (v_i - b_i) if d_i > 0.0 else (v_i + b_i)
        if dt is not None:
            if d_i > 0.0:
                position = (hi - q_i - margin) / dt - b_i
            else:
                position = (q_i - lo - margin) / dt + b_i
            room = min(room, position)
        scale = min(scale, max(room, 0.0) / max(abs(d_i), 1e-300))
    return scale


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_joint_room_equals_the_python_loop(seed, with_dt):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(6, 8))
    q_lower, q_upper = -rng.uniform(0.5, 3.0, n), rng.uniform(0.5, 3.0, n)
    q = rng.uniform(q_lower - 0.01, q_upper + 0.01)  # sometimes just past a limit
    direction = rng.normal(size=n) * (rng.random(n) < 0.8)
    base = rng.normal(size=n) * 0.1 * rng.integers(0, 2)
    v_max = rng.uniform(0.5, 3.0, n)
    dt = 1e-3 if with_dt else None
    expected = _joint_room_reference(q, direction, 2.0, dt, base, q_lower, q_upper, v_max, 1e-12)
    got = kernels.joint_room(
        q, direction, 2.0, 0.0 if dt is None else dt, base, q_lower, q_upper, v_max, 1e-12
    )
    assert got == expected


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0, 1, 3]))
def test_psd_part_equals_the_reference(seed, negative):
    """kernels.psd_part = spatial.symmetric_psd_part on asymmetric, indefinite and repeated-
    eigenvalue K."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    values = rng.choice([1.0, 1.0, 50.0, 2000.0], size=6)  # repeated eigenvalues too
    values[:negative] *= -1.0
    K = (Q * values) @ Q.T + rng.normal(scale=5.0, size=(6, 6)) * rng.integers(0, 2)
    expected = sm.spatial.symmetric_psd_part(K)
    np.testing.assert_allclose(kernels.psd_part(K), expected, atol=1e-10 * np.abs(K).max())


def test_psd_part_of_a_stiffness_with_a_tiny_negative_direction():
    """An RLS K̂ on the triangle (symmetric part: one eigenvalue −0.025 beside 973): the clipped
    direction only, everything else kept."""
    rng = np.random.default_rng(7)
    Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    values = np.array([-2.49e-2, 0.216, 0.328, 56.3, 545.0, 973.0])
    K = (Q * values) @ Q.T + 0.3 * rng.normal(size=(6, 6)) * np.array([1, 1, 1, 0, 0, 0])
    expected = sm.spatial.symmetric_psd_part(K)
    got = kernels.psd_part(K)
    np.testing.assert_allclose(got, expected, atol=1e-12 * 973.0)
    assert np.linalg.eigvalsh(got).min() > -1e-12 * 973.0


def _rls_reference(P, theta, x, residual, forgetting, p0):
    """RlsFilter.update as it was written before it became a kernel call, with P x and xᵀ P x
    summed in index order as the kernel sums them (BLAS sums in its own order, which drifts
    ~1e-13 from it over 20 steps on these scales)."""
    Px = np.array([sum(P[i, j] * x[j] for j in range(6)) for i in range(6)])
    gain = Px / (forgetting + sum(x[i] * Px[i] for i in range(6)))
    theta = theta + np.outer(gain, residual)
    P = (P - np.outer(gain, Px)) / forgetting
    P = 0.5 * (P + P.T)
    trace = float(np.trace(P))
    if trace > 6.0 * p0:
        P *= 6.0 * p0 / trace
    return P, theta


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1.0, 0.998, 0.9]))
def test_rls_update_equals_the_reference(seed, forgetting):
    """A run of RLS steps (the trace cap included) through the kernel and through numpy."""
    rng = np.random.default_rng(seed)
    P, theta = 100.0 * np.eye(6), np.zeros((6, 6))
    filt = sm.estimation.RlsFilter(forgetting, p0=100.0)
    for _ in range(20):
        x = rng.normal(size=6) * rng.choice([1e-3, 1.0, 10.0])
        residual = rng.normal(size=6) - x @ filt.theta
        P, theta = _rls_reference(P, theta, x, residual, forgetting, 100.0)
        filt.update(x, residual)
    np.testing.assert_allclose(filt.P, P, rtol=1e-12, atol=1e-12 * np.abs(P).max())
    np.testing.assert_allclose(filt.theta, theta, rtol=1e-12, atol=1e-12 * np.abs(theta).max())
