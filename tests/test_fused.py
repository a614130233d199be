"""The fused compiled tick (safe_manip.fused) against the readable tick it replaces.

The readable stages of ``SafeManipulator.step`` are the reference: both controllers are fed the
same recorded ticks (joint angles and readings of a closed-loop run) and must command the same
q̇ with the same status on every tick — to 1e-9 with DAQP's exact solve, to OSQP's tolerance
with OSQP — while the fused path really runs (it is checked to carry most ticks).
"""

from __future__ import annotations

import ctypes
import dataclasses
import inspect
import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_manip as sm
from safe_manip import fused, kernels
from safe_manip.manipulator import BadMeasurementError
from safe_manip.planning import daqp_native, osqp_native
from safe_manip.validation.campaign import (
    BlindStiffnessEstimator,
    FailingSolver,
    FixedStiffnessEstimator,
    RotatedStiffnessEstimator,
    ScaledStiffnessEstimator,
)

PROBLEMS = sorted((Path(__file__).resolve().parent.parent / "problems").glob("*.toml"))


def _controller(problem: sm.ManipulationProblem, backend: str, *, fused_tick: bool, **kw):
    robot = problem.make_robot()
    config = problem.controller.replace(planning={"solver": backend})
    manip = sm.SafeManipulator(robot, problem.task_frame(robot) * problem.goal, config, **kw)
    if not fused_tick:
        manip.fused = None
    return manip


_RECORDINGS: dict[tuple[str, str], sm.Episode] = {}


def _recording(path: Path, solver: str) -> sm.Episode:
    """A closed-loop run of the problem (the joint angles and readings the controller got)."""
    key = (str(path), solver)
    if key not in _RECORDINGS:
        problem = sm.load_problem(path)
        _RECORDINGS[key] = sm.simulate(problem, solver=solver, stop_at_goal=False)
    return _RECORDINGS[key]


def _replay_wrapped(
    problem, episode, wrap, solver: str = "daqp", tolerance: float = 1e-9
) -> tuple[int, sm.SafeManipulator, sm.SafeManipulator, int]:
    """Feed both controllers, each with ``wrap(its own estimator)``, the recording; check every
    tick (status, q̇ to ``tolerance``, the K̂ shown); return (fused ticks, fused, readable, the
    ticks of one compiled call through the wrappers' view of K̂)."""

    def estimator() -> sm.StiffnessEstimator:
        return wrap(sm.estimation.make_estimator(problem.controller))

    fast = _controller(problem, solver, fused_tick=True, estimator=estimator())
    slow = _controller(problem, solver, fused_tick=False, estimator=estimator())
    assert fast.fused is not None
    one_call, seen = fast.fused._one_call, []

    def counted(*args):
        seen.append(args[-1])  # mapped
        return one_call(*args)

    fast.fused._one_call = counted
    carried = 0
    for k in range(len(episode)):
        a = fast.step(episode.q[k], episode.wrench[k])
        b = slow.step(episode.q[k], episode.wrench[k])
        carried += fast.fused.active
        assert a.status == b.status, k
        assert np.max(np.abs(a.qdot - b.qdot)) <= tolerance, k
        np.testing.assert_allclose(a.stiffness, b.stiffness, rtol=1e-9, atol=1e-9)
    return carried, fast, slow, sum(seen)


def _replay(problem, episode, solver, tol, **kw) -> tuple[int, float]:
    """Feed both controllers the recording; return (fused ticks, max |Δq̇|)."""
    fast = _controller(problem, solver, fused_tick=True, **kw)
    slow = _controller(problem, solver, fused_tick=False, **kw)
    worst, carried = 0.0, 0
    for k in range(len(episode)):
        a = fast.step(episode.q[k], episode.wrench[k])
        b = slow.step(episode.q[k], episode.wrench[k])
        carried += fast.fused is not None and fast.fused.active
        difference = float(np.max(np.abs(a.qdot - b.qdot)))
        assert a.status == b.status, f"tick {k}: {a.status} vs {b.status} ({a.message!r})"
        assert difference <= tol, f"tick {k}: q̇ differs by {difference:.3g}"
        np.testing.assert_allclose(a.stiffness, b.stiffness, rtol=1e-6, atol=1e-6)
        worst = max(worst, difference)
    return carried, worst


@pytest.mark.parametrize("path", PROBLEMS, ids=[p.stem for p in PROBLEMS])
def test_fused_tick_commands_what_the_readable_tick_does(path: Path) -> None:
    problem = sm.load_problem(path)
    if _controller(problem, "daqp", fused_tick=True).fused is None:
        # the Panda's null-space posture motion is not fused: it runs the readable tick
        assert problem.make_robot().n_joints > 6
        return
    episode = _recording(path, "daqp")
    carried, _ = _replay(problem, episode, "daqp", 1e-9)
    moving = int(np.sum(episode.status != "probing"))
    assert carried >= 0.9 * moving, f"the fused path carried {carried} of {moving} ticks"


@pytest.mark.parametrize("estimator", ["rls", "probe"])
def test_the_start_up_lag_check_runs_fused(estimator: str) -> None:
    """The lag check's ticks run fused but its verdict's and its last (readable): the same q̇
    and status as the readable tick, with either estimator (neither updates meanwhile)."""
    problem = sm.load_problem(next(p for p in PROBLEMS if p.stem == "triangle_goal_b"))
    if estimator == "probe":
        problem = _probing(problem)
    episode = _recording(next(p for p in PROBLEMS if p.stem == "triangle_goal_b"), "daqp")
    fast = _controller(problem, "daqp", fused_tick=True)
    slow = _controller(problem, "daqp", fused_tick=False)
    check = fast.lag_check
    length = check._hold + check._move + check._settle + 2
    fused_checks = 0
    for k in range(length + 50):
        checking = not check.done
        a = fast.step(episode.q[k], episode.wrench[k])
        b = slow.step(episode.q[k], episode.wrench[k])
        fused_checks += checking and fast.fused.active
        assert a.status == b.status, k
        assert np.max(np.abs(a.qdot - b.qdot)) <= 1e-9, k
        np.testing.assert_allclose(a.stiffness, b.stiffness, rtol=1e-9, atol=1e-9)
        assert a.wrench_bound == pytest.approx(b.wrench_bound, rel=1e-12), k
    assert check.done
    assert slow.lag_check.done
    assert check._sums[0] == pytest.approx(slow.lag_check._sums[0], rel=1e-12)
    assert fused_checks >= length - 4  # the first tick, the verdict's and the last are readable
    assert fast.estimator.ready == slow.estimator.ready


def _probing(problem: sm.ManipulationProblem) -> sm.ManipulationProblem:
    """The problem with the paper's probe estimator (a fixed K̂ after the probe)."""
    return problem.replace(controller=problem.controller.replace(estimator={"kind": "probe"}))


@pytest.mark.parametrize("name", ["triangle_goal_b", "regions", "flexible_hinge"])
def test_fused_tick_with_the_probe_estimator(name: str) -> None:
    """The probe (its legs out and back along each axis) and, once it is done (K̂ fixed,
    nothing to update), the controller run fused, commanding what the readable tick does."""
    problem = _probing(sm.load_problem(next(p for p in PROBLEMS if p.stem == name)))
    episode = sm.simulate(problem, solver="daqp", stop_at_goal=False)
    carried, _ = _replay(problem, episode, "daqp", 1e-9)
    probing = int(np.sum(episode.status == "probing"))
    assert probing > 2000  # the lag check and the twelve legs
    assert carried >= 0.9 * len(episode), f"the fused path carried {carried} of {len(episode)}"


def test_the_probe_survives_store_and_load() -> None:
    """The probe's state handed back and forth every 7 ticks: the same legs, the same K̂."""
    problem = _probing(sm.load_problem(next(p for p in PROBLEMS if p.stem == "regions")))
    episode = sm.simulate(problem, solver="daqp", stop_at_goal=False)
    fast = _controller(problem, "daqp", fused_tick=True)
    slow = _controller(problem, "daqp", fused_tick=False)
    probing = 0
    for k in range(len(episode)):
        if fast.fused.active and k % 7 == 0:
            fast.fused.store()
        a = fast.step(episode.q[k], episode.wrench[k])
        b = slow.step(episode.q[k], episode.wrench[k])
        probing += fast.fused.active and a.status is sm.Status.PROBING
        assert a.status == b.status, k
        assert np.max(np.abs(a.qdot - b.qdot)) <= 1e-9, k
        assert fast.estimator.progress == slow.estimator.progress, k
        if b.status is not sm.Status.PROBING:
            break
    assert probing > 2000
    assert fast.estimator.ready
    assert slow.estimator.ready
    np.testing.assert_allclose(
        np.array(fast.estimator._motions), slow.estimator._motions, atol=1e-12
    )
    np.testing.assert_allclose(
        np.array(fast.estimator._changes), slow.estimator._changes, atol=1e-9
    )
    np.testing.assert_allclose(fast.estimator.stiffness, slow.estimator.stiffness, rtol=1e-9)


def test_a_wrapped_probe_estimate_keeps_the_fused_path() -> None:
    """The campaign's estimate faults wrap the probe estimator too."""
    problem = _probing(sm.load_problem(next(p for p in PROBLEMS if p.stem == "triangle_goal_b")))
    episode = sm.simulate(problem, solver="daqp", stop_at_goal=False)
    wrap = lambda inner: ScaledStiffnessEstimator(inner, 0.1, 500)  # noqa: E731
    carried, fast, slow, _ = _replay_wrapped(problem, episode, wrap)
    assert carried > 1000
    assert fast.estimator.updates == slow.estimator.updates


@pytest.mark.parametrize(
    "name", ["triangle_goal_b", pytest.param("membrane", marks=pytest.mark.slow)]
)
def test_fused_tick_with_osqp_agrees_to_its_tolerance(name: str) -> None:
    path = next(p for p in PROBLEMS if p.stem == name)
    problem = sm.load_problem(path)
    carried, _ = _replay(problem, _recording(path, "daqp"), "osqp", 1e-5)
    assert carried > 1000


@pytest.mark.parametrize(
    ("inner", "tolerance"),
    [
        pytest.param(
            sm.planning.solvers.DaqpWorkspace,
            1e-9,
            marks=pytest.mark.skipif(
                not daqp_native.AVAILABLE, reason="this daqp's C structs are not mirrored"
            ),
        ),
        pytest.param(
            sm.planning.OsqpWorkspace,
            1e-5,
            marks=pytest.mark.skipif(
                not osqp_native.AVAILABLE, reason="this OSQP's C API is not mirrored here"
            ),
        ),
    ],
    ids=["daqp", "osqp"],
)
def test_a_failing_solver_wrapper_keeps_the_fused_path(inner, tolerance) -> None:
    """Fault wrappers see the tick's TickQP and answer it; the trial stays compiled — in one
    call, the wrapped solver's, on the ticks the wrapper does not fail."""
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    solver_name = "daqp" if inner is sm.planning.solvers.DaqpWorkspace else "osqp"

    def wrapped(seed: int) -> FailingSolver:
        return FailingSolver(inner(), 0.2, np.random.default_rng(seed))

    fast_solver, slow_solver = wrapped(3), wrapped(3)
    fast = _controller(problem, solver_name, fused_tick=True, solver=fast_solver)
    slow = _controller(problem, solver_name, fused_tick=False, solver=slow_solver)
    assert fast.fused is not None
    one_call, calls = fast.fused._one_call, []

    def counted(*args):
        calls.append(fast_solver.failing)
        return one_call(*args)

    fast.fused._one_call = counted
    failures = carried = 0
    for k in range(len(episode)):
        for solver in (fast_solver, slow_solver):
            solver.failing = bool(solver.rng.random() < solver.probability)
        a = fast.step(episode.q[k], episode.wrench[k])
        b = slow.step(episode.q[k], episode.wrench[k])
        carried += fast.fused.active
        failures += a.status is sm.Status.HOLD_SOLVER_FAILURE
        assert a.status == b.status, k
        assert np.max(np.abs(a.qdot - b.qdot)) <= tolerance, k
    assert failures > 100
    assert carried > 3000
    assert len(calls) > 2000  # the ticks the wrapper left alone: one compiled call
    assert not any(calls)  # the failed ones through its solve()


_TILT = pin.exp3(np.array([0.3, -0.2, 0.5]))
_NEAR_ZERO = 1e-3 * np.diag([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3])


def _rotated(inner: sm.StiffnessEstimator) -> RotatedStiffnessEstimator:
    return RotatedStiffnessEstimator(inner, _TILT)


@pytest.mark.parametrize(
    ("wrap", "solver"),
    [
        (lambda inner: ScaledStiffnessEstimator(inner, 0.1, 500), "daqp"),
        (lambda inner: BlindStiffnessEstimator(inner, np.array([1, 1, 0, 0, 0, 0.2])), "daqp"),
        (lambda inner: FixedStiffnessEstimator(inner), "daqp"),  # frozen at its first read
        (lambda inner: FixedStiffnessEstimator(inner, _NEAR_ZERO), "daqp"),
        (lambda inner: RotatedStiffnessEstimator(inner, _TILT), "daqp"),
        (lambda inner: ScaledStiffnessEstimator(_rotated(inner), 10.0, 300), "daqp"),
        pytest.param(
            lambda inner: ScaledStiffnessEstimator(inner, 0.1, 500),
            "osqp",
            marks=pytest.mark.skipif(not osqp_native.AVAILABLE, reason="OSQP's C API"),
        ),
    ],
    ids=["scaled", "blind", "frozen", "near-zero", "rotated", "rotated-then-scaled", "osqp"],
)
def test_a_wrong_estimate_keeps_the_fused_path(wrap, solver) -> None:
    """The campaign's estimate faults wrap the RLS: the fused tick runs it and shows the
    controller the wrapper's K̂, read when the readable tick reads it — in one compiled call
    (the wrappers' K̂ as the map A K̂ B + C they declare, ``linear_view``) once they can say."""
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    tolerance = 1e-9 if solver == "daqp" else 1e-5
    carried, fast, slow, one_call = _replay_wrapped(problem, episode, wrap, solver, tolerance)
    assert carried > 3000
    assert one_call > 2000
    assert fast.estimator.updates == slow.estimator.updates


@pytest.mark.skipif(not daqp_native.AVAILABLE, reason="this daqp's C structs are not mirrored")
def test_the_one_call_tick_is_the_python_called_daqp_tick() -> None:
    """With DAQP the tick after the kinematics is one compiled call (DAQP's C function called
    from the kernel): bit for bit what the fused tick does calling ``daqp.solve`` from Python."""
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    native = _controller(problem, "daqp", fused_tick=True)
    python = _controller(problem, "daqp", fused_tick=True)
    assert native.fused._native is not None
    python.fused._native = None  # the solve through daqp.solve, between two compiled calls
    calls = []
    solve = fused._daqp.solve

    def counted(*args):
        calls.append(1)
        return solve(*args)

    fused._daqp.solve = counted
    native_ticks = 0
    try:
        for k in range(len(episode)):
            before, ready = len(calls), native.estimator.ready  # (ready before the tick)
            a = native.step(episode.q[k], episode.wrench[k])
            one_call = native.fused.active and ready
            if one_call:  # (the readable tick, between, calls daqp.solve)
                assert len(calls) == before, k
            b = python.step(episode.q[k], episode.wrench[k])
            assert a.status == b.status, k
            np.testing.assert_array_equal(a.qdot, b.qdot)
            np.testing.assert_array_equal(a.twist, b.twist)
            assert a.message == b.message, k
            if one_call and a.status is not sm.Status.GOAL_REACHED:
                assert 0.0 < a.solve_time < 0.01, k  # DAQP's own clock
                native_ticks += 1
    finally:
        fused._daqp.solve = solve
    assert native_ticks > 3000


def _fused_on_goal_b(solver: str, ticks: int) -> tuple[sm.SafeManipulator, sm.Episode]:
    """A controller fed the first ``ticks`` of the goal-B recording, on the fused path."""
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    episode = _recording(path, "daqp")
    manip = _controller(sm.load_problem(path), solver, fused_tick=True)
    for k in range(ticks):
        manip.step(episode.q[k], episode.wrench[k])
    assert manip.fused.active
    return manip, episode


@pytest.mark.skipif(not daqp_native.AVAILABLE, reason="this daqp's C structs are not mirrored")
def test_a_daqp_failure_inside_the_one_call_tick_holds_still(monkeypatch) -> None:
    """DAQP's exit flag < 1 (here a stand-in C function that reports -3) makes the tick hold
    still with the reason, as the readable tick does."""
    manip, episode = _fused_on_goal_b("daqp", 2500)

    @ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)
    def failing(result, problem, settings):
        daqp_native._Result.from_address(result).exitflag = -3

    monkeypatch.setattr(daqp_native, "ADDRESS", ctypes.cast(failing, ctypes.c_void_p).value)
    a = manip.step(episode.q[2500], episode.wrench[2500])
    assert a.status is sm.Status.HOLD_SOLVER_FAILURE
    assert a.message == "daqp exit flag -3"
    assert not np.any(a.qdot)
    assert manip.fused.active  # a failed solve is a fused tick's outcome, not a hand-over


def test_replacing_a_part_hands_over_to_the_readable_tick() -> None:
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    fast = _controller(problem, "daqp", fused_tick=True)
    for k in range(2000):
        fast.step(episode.q[k], episode.wrench[k])
    assert fast.fused.active
    calls = []

    class Counting(sm.planning.planner.QPPlanner):
        def plan(self, request):
            calls.append(1)
            return super().plan(request)

    fast.planner = Counting(sm.planning.solvers.DaqpWorkspace())
    fast.step(episode.q[2000], episode.wrench[2000])
    assert calls == [1]
    assert not fast.fused.active


@pytest.mark.parametrize("estimator", ["rls", "probe"])
def test_spikes_and_bad_readings_hold_still_on_the_fused_path(estimator: str) -> None:
    """Spiking readings, a NaN and an out-of-range reading — during the lag check, the probe or
    the warm-up and while moving — hold the tick still on the fused path, the bound and the
    monitor moving on without them, exactly as the readable tick does (status, q̇, message,
    bound); the tick after one carries on fused."""
    path = next(p for p in PROBLEMS if p.stem == "membrane")
    problem = sm.load_problem(path)
    if estimator == "probe":
        problem = _probing(problem)
    episode = _recording(path, "daqp")
    fast = _controller(problem, "daqp", fused_tick=True)
    slow = _controller(problem, "daqp", fused_tick=False)
    bad = {100: 50.0, 900: np.nan, 2000: 50.0, 2001: 50.0, 2600: np.nan, 3000: 1e9}
    handed, held = [], 0
    for k in range(len(episode)):
        wrench = episode.wrench[k].copy()
        if k in bad:
            wrench[0] += bad[k]
        before = fast.fused.active
        a = fast.step(episode.q[k], wrench)
        b = slow.step(episode.q[k], wrench)
        if before and not fast.fused.active:
            handed.append(k)
        if b.status is sm.Status.HOLD_BAD_MEASUREMENT:
            held += 1
            assert fast.fused.active, k
        assert a.status == b.status, k
        assert np.max(np.abs(a.qdot - b.qdot)) <= 1e-9, k
        assert a.message == b.message, k
        # (the bound: the same arithmetic in another order, ~1e-12 apart after 3000 ticks)
        assert a.wrench_bound == pytest.approx(b.wrench_bound, rel=1e-9), k
    assert held == len(bad)
    # Handed over: the lag check's verdict and its last tick (one later for the bad reading
    # held during it), and the probe's last (its fit) — no bad reading.
    check = fast.lag_check
    verdict = check._hold + 1
    assert handed[:2] == [verdict, verdict + check._move + check._settle + 1], handed
    assert len(handed) == (3 if estimator == "probe" else 2), handed
    assert fast.fused.active
    fast.fused.store()  # (the monitor's path lives in the arrays while fused)
    assert fast.monitor._path == pytest.approx(slow.monitor._path, rel=1e-9)


def test_a_bad_reading_raises_on_the_fused_path_when_asked() -> None:
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    problem = problem.replace(
        controller=problem.controller.replace(guard={"raise_on_bad_input": True})
    )
    episode = _recording(path, "daqp")
    fast = _controller(problem, "daqp", fused_tick=True)
    for k in range(2000):
        fast.step(episode.q[k], episode.wrench[k])
    assert fast.fused.active
    with pytest.raises(BadMeasurementError, match="not a finite"):
        fast.step(episode.q[2000], np.full(6, np.nan))


@pytest.mark.parametrize(
    ("estimator", "assumption"), [("rls", "sensor_lag"), ("probe", "wrench_change")]
)
def test_holding_after_a_failed_assumption_runs_fused(estimator: str, assumption: str) -> None:
    """A contradicted assumption stops the controller for good: readings through a 100-sample
    filter the problem does not declare (the lag check fails), or a declared stiffness bound
    of 300 N/m against the triangle's ~600 (the monitor fails). The hold runs fused (the bound
    distrusted, as the readable tick does) but for the ticks whose fresh bound asks for the
    way out: the same q̇, status, message and bound on every tick."""
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    if estimator == "probe":
        problem = _probing(problem)
    episode = _recording(path, "daqp")
    wrench = episode.wrench
    if assumption == "sensor_lag":
        wrench = np.array([wrench[max(0, k - 99) : k + 1].mean(axis=0) for k in range(len(wrench))])
    else:
        controller = problem.controller.replace(safety={"stiffness_bound": 300.0})
        problem = problem.replace(controller=controller)
    fast = _controller(problem, "daqp", fused_tick=True)
    slow = _controller(problem, "daqp", fused_tick=False)
    w_lim = (1.0 - problem.controller.planning.safety_margin) * problem.controller.safety.w_max
    held = carried = 0
    for k in range(len(episode)):
        a = fast.step(episode.q[k], wrench[k])
        b = slow.step(episode.q[k], wrench[k])
        assert a.status == b.status, k
        assert a.message == b.message, k
        assert np.max(np.abs(a.qdot - b.qdot)) <= 1e-9, k
        assert a.wrench_bound == pytest.approx(b.wrench_bound, rel=1e-12), k
        np.testing.assert_allclose(a.stiffness, b.stiffness, rtol=1e-9, atol=1e-9)
        # holding (not retracing: the distrusted bound within the planning limit)
        if b.status is sm.Status.ASSUMPTION_FAILED and slow.bound.value <= w_lim:
            held += 1
            carried += fast.fused.active
    assert fast.monitor.failed is sm.safety.Assumption(assumption)
    assert held > 500
    assert carried >= held - 2, f"{carried} of {held} holding ticks fused"
    assert fast.energy.energy == pytest.approx(slow.energy.energy, rel=1e-9)
    assert fast.bound.value == pytest.approx(slow.bound.value, rel=1e-12)


def test_the_problem_is_built_on_demand_and_equals_the_readable_one() -> None:
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    fast = _controller(problem, "daqp", fused_tick=True)
    slow = _controller(problem, "daqp", fused_tick=False)
    for k in range(2500):
        a = fast.step(episode.q[k], episode.wrench[k])
        b = slow.step(episode.q[k], episode.wrench[k])
    assert fast.fused.active
    assert "_problem" in a.__dict__
    tick, reference = a.problem, b.problem
    assert isinstance(tick, sm.planning.TickQP)
    for name in ("P", "q", "G", "h", "lb", "ub"):
        np.testing.assert_allclose(getattr(tick, name), getattr(reference, name), atol=1e-9)
    assert tick.part_rows == reference.part_rows


def test_store_and_load_leave_the_controller_as_it_was() -> None:
    """Handing the state back and forth every tick changes nothing."""
    path = next(p for p in PROBLEMS if p.stem == "regions")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    fast = _controller(problem, "daqp", fused_tick=True)
    slow = _controller(problem, "daqp", fused_tick=False)
    for k in range(len(episode)):
        if fast.fused.active and k % 7 == 0:
            fast.fused.store()  # the next tick loads it again
        a = fast.step(episode.q[k], episode.wrench[k])
        b = slow.step(episode.q[k], episode.wrench[k])
        assert a.status == b.status, k
        assert np.max(np.abs(a.qdot - b.qdot)) <= 1e-9, k
    assert fast.atlas.labels == slow.atlas.labels
    assert fast.energy.energy == pytest.approx(slow.energy.energy, rel=1e-9)


def test_the_public_state_stays_current_while_fused() -> None:
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    fast = _controller(problem, "daqp", fused_tick=True)
    slow = _controller(problem, "daqp", fused_tick=False)
    for k in range(3000):
        fast.step(episode.q[k], episode.wrench[k])
        slow.step(episode.q[k], episode.wrench[k])
    assert fast.fused.active
    assert fast.energy.energy == pytest.approx(slow.energy.energy, rel=1e-9)
    assert fast.bound.value == pytest.approx(slow.bound.value, rel=1e-9)
    assert fast.alpha == pytest.approx(slow.alpha, rel=1e-9)
    np.testing.assert_allclose(fast.estimator.stiffness, slow.estimator.stiffness, rtol=1e-9)
    assert fast.estimator.uncertainty == pytest.approx(slow.estimator.uncertainty, rel=1e-9)
    assert (fast.estimator.ready, fast.estimator.exploring, fast.estimator.settled) == (
        slow.estimator.ready,
        slow.estimator.exploring,
        slow.estimator.settled,
    )


def test_other_configurations_run_the_readable_tick() -> None:
    robot = sm.Puma560()
    goal = robot.fk(robot.qn)
    for change in (
        {"planning": {"compiled": False}},
        {"planning": {"planner": "potential"}},
        {"estimator": {"projection": "psd"}},
        {"excitation": {"kind": "prbs"}},
    ):
        config = sm.ControllerConfig().replace(**change)
        assert sm.SafeManipulator(robot, goal, config).fused is None, change
    assert sm.SafeManipulator(robot, goal).fused is not None


# ---------------------------------------------------------------------------- the kernels

rotations = st.tuples(
    st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(0.0, np.pi)
)


@settings(max_examples=300, deadline=None)
@given(rotations)
def test_log3_and_exp3_are_pinocchios(r) -> None:
    axis = np.array(r[:3])
    if np.linalg.norm(axis) < 1e-6:
        axis = np.array([0.0, 0.0, 1.0])
    v = axis / np.linalg.norm(axis) * r[3]
    np.testing.assert_allclose(fused.exp3(v), pin.exp3(v), atol=1e-15)
    R = pin.exp3(v)
    np.testing.assert_allclose(fused.log3(R), pin.log3(R), atol=1e-11)
    np.testing.assert_allclose(pin.exp3(fused.log3(R)), R, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, 1e-3, 0.5, 3.0, np.pi - 1e-3, np.pi])
def test_log3_at_the_edges(angle: float) -> None:
    v = angle * np.array([0.6, -0.48, 0.64])
    R = pin.exp3(v)
    np.testing.assert_allclose(pin.exp3(fused.log3(R)), R, atol=1e-12)
    if angle < np.pi - 1e-6:  # at exactly π the two opposite vectors are the same rotation
        np.testing.assert_allclose(fused.log3(R), pin.log3(R), atol=1e-10)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10_000), st.floats(-2.0, 2.0))
def test_positive_definite_is_the_sign_of_the_smallest_eigenvalue(seed: int, shift: float) -> None:
    A = np.random.default_rng(seed).normal(size=(6, 6))
    M = A @ A.T / 6.0 + shift * np.eye(6)
    smallest = np.linalg.eigvalsh(M)[0]
    if abs(smallest) > 1e-9:
        assert kernels.positive_definite(M) == (smallest > 0.0)
    assert not kernels.positive_definite(np.full((6, 6), np.nan))


# ---------------------------------------------------------------------------- OSQP in one call


@pytest.mark.skipif(not osqp_native.AVAILABLE, reason="this osqp's C structs are not mirrored")
def test_the_one_call_osqp_tick_is_the_python_called_osqp_tick() -> None:
    """With the OSQP workspace the tick after the kinematics is one compiled call (OSQP's C API
    called from the kernel, the workspace's fill, warm start and cold retry in it): bit for bit
    what the fused tick does calling ``osqp.OSQP`` from Python, messages included."""
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    native = _controller(problem, "osqp", fused_tick=True)
    python = _controller(
        problem, "osqp", fused_tick=True, solver=sm.planning.OsqpWorkspace(native=False)
    )
    assert native.fused._osqp is not None
    assert python.fused._osqp is None
    one_call = 0
    for k in range(len(episode)):
        ready = native.estimator.ready
        a = native.step(episode.q[k], episode.wrench[k])
        b = python.step(episode.q[k], episode.wrench[k])
        assert a.status == b.status, k
        np.testing.assert_array_equal(a.qdot, b.qdot)
        np.testing.assert_array_equal(a.twist, b.twist)
        assert a.message == b.message, k
        if native.fused.active and ready and a.status is not sm.Status.GOAL_REACHED:
            assert 0.0 < a.solve_time < 0.05, k  # OSQP's own clock
            one_call += 1
    assert one_call > 3000
    assert native.planner.solver.polished == python.planner.solver.polished


@pytest.mark.skipif(not osqp_native.AVAILABLE, reason="this osqp's C structs are not mirrored")
def test_osqp_that_does_not_converge_inside_the_one_call_tick_holds_still() -> None:
    """OSQP out of iterations (max_iter 1: the warm solve and its cold retry fail) makes the
    one-call tick hold still with the reason the workspace gives, as the readable tick does."""
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    problem = sm.load_problem(path)
    episode = _recording(path, "daqp")
    settings = {"max_iter": 1}
    fast = _controller(problem, "osqp", fused_tick=True, solver=sm.planning.OsqpWorkspace(settings))
    slow = _controller(
        problem,
        "osqp",
        fused_tick=False,
        solver=sm.planning.OsqpWorkspace(settings, native=False),
    )
    assert fast.fused._osqp is not None
    held = 0
    for k in range(1500):
        a = fast.step(episode.q[k], episode.wrench[k])
        b = slow.step(episode.q[k], episode.wrench[k])
        assert a.status == b.status, k
        assert a.message == b.message, k
        assert np.max(np.abs(a.qdot - b.qdot)) <= 1e-9, k  # (the readable QP: ~1e-16 apart)
        if a.status is sm.Status.HOLD_SOLVER_FAILURE:
            held += 1
            assert not np.any(a.qdot)
            assert a.message == "osqp status: maximum iterations reached"
    assert held > 100
    assert fast.fused.active  # a failed solve is a fused tick's outcome, not a hand-over


@pytest.mark.skipif(not osqp_native.AVAILABLE, reason="this osqp's C structs are not mirrored")
def test_a_c_error_inside_the_one_call_osqp_tick_holds_still() -> None:
    """osqp_solve returning an error code (here a stand-in C function that returns 7) holds the
    tick still with the code; the solver is dropped and the next tick set up afresh."""
    manip, episode = _fused_on_goal_b("osqp", 2500)
    handle = manip.planner.solver.native.handle
    real = int(handle[osqp_native.H_SOLVE])
    setups = int(handle[osqp_native.H_SETUPS])

    @ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p)
    def failing(solver):
        return 7

    handle[osqp_native.H_SOLVE] = ctypes.cast(failing, ctypes.c_void_p).value
    a = manip.step(episode.q[2500], episode.wrench[2500])
    assert a.status is sm.Status.HOLD_SOLVER_FAILURE
    assert a.message == "osqp's C API failed (code 7)"
    assert not np.any(a.qdot)
    assert handle[osqp_native.H_SOLVER] == 0  # dropped
    handle[osqp_native.H_SOLVE] = real
    b = manip.step(episode.q[2501], episode.wrench[2501])
    assert b.status is not sm.Status.HOLD_SOLVER_FAILURE
    assert handle[osqp_native.H_SETUPS] == setups + 1


def test_readings_that_crossed_a_process_stay_on_the_fused_path() -> None:
    """An unpickled float64 array (from a worker process, Dask, a file) has its own copy of the
    dtype object: the fused tick must take it as numpy's own float64, not hand every such
    tick to the readable path (10× slower)."""
    manip, episode = _fused_on_goal_b("daqp", 2500)
    reference, _ = _fused_on_goal_b("daqp", 2500)
    for k in range(2500, 2510):
        q, wrench = pickle.loads(pickle.dumps((episode.q[k], episode.wrench[k])))
        assert q.dtype is not np.dtype(np.float64)  # the case under test
        a = manip.step(q, wrench)
        b = reference.step(episode.q[k], episode.wrench[k])
        assert manip.fused.active, k
        assert type(a) is type(b)
        np.testing.assert_array_equal(a.qdot, b.qdot)


def _read_only(x: np.ndarray) -> np.ndarray:
    x = x.copy()
    x.setflags(write=False)
    return x


def _strided(x: np.ndarray) -> np.ndarray:
    return np.repeat(x, 2)[::2]  # every other entry of a longer array: a view, not contiguous


@pytest.mark.parametrize("make", [_read_only, _strided], ids=["read-only", "strided"])
def test_a_read_only_or_strided_reading_stays_on_the_fused_path(make) -> None:
    """A float64 array of the right shape that numba types apart (read-only: a message buffer,
    ``np.frombuffer``; strided: a column of a log) is copied, not handed to the readable path
    every tick (~10× slower) nor compiled for in the middle of the motion."""
    manip, episode = _fused_on_goal_b("daqp", 2500)
    reference, _ = _fused_on_goal_b("daqp", 2500)
    signatures = {name: len(getattr(fused, name).signatures) for name in ("advance_daqp_packed",)}
    for k in range(2500, 2510):
        q, wrench = make(episode.q[k]), make(episode.wrench[k])
        assert not (q.flags.writeable and q.flags.c_contiguous)  # the case under test
        a = manip.step(q, wrench)
        b = reference.step(episode.q[k], episode.wrench[k])
        assert manip.fused.active, k
        assert type(a) is type(b)
        np.testing.assert_array_equal(a.qdot, b.qdot)
    assert {n: len(getattr(fused, n).signatures) for n in signatures} == signatures


def test_the_fused_result_is_a_step_result() -> None:
    """``_FusedResult.of`` sets the dataclass' fields without its ``__init__``: it takes every
    field of ``StepResult`` by name, in order, and gives what ``StepResult(...)`` gives
    (``StepResult`` has no ``__post_init__`` it would skip)."""
    names = [f.name for f in dataclasses.fields(sm.StepResult)]
    assert list(inspect.signature(fused._FusedResult.of).parameters) == names
    assert not hasattr(sm.StepResult, "__post_init__")
    rng = np.random.default_rng(0)
    values = {name: rng.normal(size=6) for name in names}
    values.update(status=sm.Status.LIMIT_ACTIVE, constraint=None, problem=None, message="m")
    for name in ("solve_time", "alpha", "wrench_ratio", "wrench_bound", "task_error", "slack"):
        values[name] = float(rng.normal())
    fast, plain = fused._FusedResult.of(**values), sm.StepResult(**values)
    assert isinstance(fast, sm.StepResult)
    for name in names:
        a, b = getattr(fast, name), getattr(plain, name)
        assert a is b, name
    assert repr(fast).replace("_FusedResult", "StepResult") == repr(plain)


@pytest.mark.parametrize(
    ("solver", "kernel", "available"),
    [
        ("daqp", "advance_daqp_packed", daqp_native.AVAILABLE),
        ("osqp", "advance_osqp", osqp_native.AVAILABLE),
    ],
)
def test_the_one_call_kernel_is_ready_before_the_first_tick_that_calls_it(
    solver: str, kernel: str, available: bool
) -> None:
    """Constructing the controller loads (or compiles) the one-call kernel for the types the
    ticks give it, so that the first warm tick does not stall the loop (~0.1 s from the disk
    cache, ~15 s compiling): in a fresh process it is there before any tick, and the ticks add
    no signature to the one it prepared."""
    if not available:
        pytest.skip(f"{solver}'s C API is not mirrored here")
    fresh_process = (
        "import safe_manip as sm; from safe_manip import fused\n"
        "problem = sm.load_problem('problems/triangle_goal_b.toml')\n"
        "robot = problem.make_robot()\n"
        f"config = problem.controller.replace(planning={{'solver': '{solver}'}})\n"
        "sm.SafeManipulator(robot, problem.task_frame(robot) * problem.goal, config)\n"
        f"print(len(fused.{kernel}.signatures))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", fresh_process], capture_output=True, text=True, check=True
    )
    assert done.stdout.split()[-1] == "1"  # loaded at construction, before any tick
    _controller(sm.load_problem("problems/triangle_goal_b.toml"), solver, fused_tick=True)
    prepared = list(getattr(fused, kernel).signatures)
    manip, _ = _fused_on_goal_b(solver, 2500)  # past the warm-up: one-call ticks ran
    assert manip.fused.state.ints[fused.I_UPDATES] >= manip.fused.constants[fused.C_WARMUP]
    assert getattr(fused, kernel).signatures == prepared


# A fresh process: the controller built, then fed the ticks of a file (q, wrench); it prints the
# package's compiled functions that gained a signature during the ticks, and the phases they went
# through.
_FRESH_TICKS = """
import json, sys
import numpy as np
from numba.extending import is_jitted
import safe_manip as sm
from safe_manip import fused

path, solver, ticks = sys.argv[1:]
problem = sm.load_problem(path)
robot = problem.make_robot()
config = problem.controller.replace(planning={"solver": solver})
manip = sm.SafeManipulator(robot, problem.task_frame(robot) * problem.goal, config)
compiled = {
    f"{v.py_func.__module__}.{v.py_func.__qualname__}": v
    for name, module in list(sys.modules.items()) if name.startswith("safe_manip")
    for v in vars(module).values() if is_jitted(v)
}
before = {name: len(f.signatures) for name, f in compiled.items()}
recorded = np.load(ticks)
statuses = [manip.step(q, w).status.value for q, w in zip(recorded["q"], recorded["wrench"])]
print(json.dumps({
    "gained": sorted(name for name, f in compiled.items() if len(f.signatures) != before[name]),
    "kernels": len(compiled),
    "statuses": sorted(set(statuses)),
    "lag_check_done": bool(manip.lag_check.done),
    "warm": bool(manip.fused.state.ints[fused.I_UPDATES] >= manip.fused.constants[fused.C_WARMUP]),
    "fused": bool(manip.fused.active),
}))
"""


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_no_tick_of_the_first_phases_loads_or_compiles_a_kernel(solver: str, tmp_path) -> None:
    """Constructing the controller loads (or compiles) every kernel a tick calls from Python —
    the fused tick's and the readable tick's — for the types the ticks give it, so that no tick
    stalls the loop on one (~10-100 ms from numba's disk cache, seconds compiling), least of all
    the first tick of a phase, with the robot standing or barely moving: in a fresh process,
    through goal B's lag check, warm-up and first moving ticks, no compiled function of the
    package gains a signature."""
    path = next(p for p in PROBLEMS if p.stem == "triangle_goal_b")
    episode = _recording(path, "daqp")
    ticks = tmp_path / "ticks.npz"
    np.savez(ticks, q=episode.q[:2500], wrench=episode.wrench[:2500])
    command = [sys.executable, "-c", _FRESH_TICKS, str(path), solver, str(ticks)]
    done = subprocess.run(command, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.splitlines()[-1])
    assert seen["kernels"] > 50  # (the package's compiled functions were found)
    assert seen["lag_check_done"]
    assert seen["warm"]
    assert seen["fused"]
    assert {"probing", "normal"} <= set(seen["statuses"])
    assert not seen["gained"], f"loaded or compiled during the ticks: {seen['gained']}"
