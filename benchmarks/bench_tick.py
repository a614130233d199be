"""The control tick against its budget and its peers, interleaved in blocks (issue 13's protocol).

Run by hand from the repository root (pink is needed for its peers: ``pip install pin-pink``)::

    python benchmarks/bench_tick.py [--blocks 10] [--out benchmarks/results/bench_tick.json]

Protocol:

1. The closed-loop run of ``triangle_goal_b`` with the file's defaults is recorded (the joint
   angles and readings of every tick). Each configuration below gets a fresh controller that is
   fed the recorded ticks up to the end of the excitation phase (not timed: the probe, the
   lag check, the estimator's warm-up and the ticks before the first limit contact are other
   code), then the remaining ticks are split into ``--blocks`` blocks.
2. Blocks of every configuration are **interleaved** (A1 B1 C1 … A2 B2 C2 …), so a change of
   the machine's load or clock hits every configuration alike. Each ``step()`` is timed with
   ``time.perf_counter_ns``; garbage collection is frozen during the timed loop
   (``gc.freeze(); gc.disable()``). The JIT kernels are compiled (and the workspaces set up)
   before timing; the first call's cost — a fresh process building a controller and taking its
   first tick, JIT caches on disk warm or cold — is measured separately in subprocesses.
   The safe-manip configurations: the fused tick (:mod:`safe_manip.fused`) on the DAQP and the
   OSQP fast paths, the readable tick with the compiled QP (the fused tick off) and the readable
   parts (``planning.compiled = False``), both with DAQP.
3. Peers, timed in the same blocks on the same recorded joint angles: pink's ``solve_ik`` on the
   same Pinocchio PUMA 560 (a frame task to the goal, configuration and velocity limits; no
   wrench limit, no estimator) with DAQP and with OSQP; and two floors: the Pinocchio kinematics
   the tick cannot avoid (``Arm.fk_and_jacobian``) and DAQP's C solve of the tick's own arrays.
4. The machine's load average is recorded before and after.
5. A separate pass times the fused tick's stages inside ``step()`` (:func:`stage_breakdown`).

Prints a markdown table and writes a JSON file (machine, versions, commit, every number).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import safe_manip as sm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "benchmarks" / "results" / "bench_tick.json"


def _controller(
    problem: sm.ManipulationProblem, solver_object: Any = None, **planning: Any
) -> sm.SafeManipulator:
    robot = problem.make_robot()
    config = problem.controller.replace(planning=planning)
    goal = problem.task_frame(robot) * problem.goal
    return sm.SafeManipulator(robot, goal, config, solver=solver_object)


def _first_timed_tick(traj: bench_step.Trajectory) -> int:
    """The first tick after the excitation phase: not probing, not exploring."""
    moving = np.flatnonzero(~np.isin(traj.status, ["probing", "exploring"]))
    return int(moving[0])


class StepRunner:
    """One safe-manip configuration fed the recording tick by tick (``fused=False``: the
    readable tick, the fused one switched off)."""

    def __init__(
        self,
        label: str,
        problem,
        traj,
        first: int,
        fused: bool = True,
        solver_object: Any = None,
        **planning: Any,
    ) -> None:
        self.label = label
        self.manip = _controller(problem, solver_object, **planning)
        if not fused:
            self.manip.fused = None
        self.traj = traj
        for k in range(first):
            self.manip.step(traj.q[k], traj.wrench[k])

    def tick(self, k: int) -> None:
        self.manip.step(self.traj.q[k], self.traj.wrench[k])


class PinkRunner:
    """pink's solve_ik on the same arm: a frame task to the goal, configuration and velocity
    limits, with one qpsolvers backend."""

    def __init__(self, label: str, problem, traj, solver: str) -> None:
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask

        self.label = label
        self.pink = pink
        robot = problem.make_robot()
        self.robot = robot
        frame = robot.model.frames[robot.tool_frame_id].name
        self.configuration = pink.Configuration(robot.model, robot.data, traj.q[0].copy())
        task = FrameTask(frame, position_cost=1.0, orientation_cost=0.1)
        task.set_target(problem.task_frame(robot) * problem.goal)
        self.tasks = [task]
        self.limits = [ConfigurationLimit(robot.model), VelocityLimit(robot.model)]
        self.solver = solver
        self.dt = problem.controller.dt
        self.traj = traj

    def tick(self, k: int) -> None:
        self.configuration.update(self.traj.q[k])
        self.pink.solve_ik(
            self.configuration, self.tasks, self.dt, solver=self.solver, limits=self.limits
        )


class KinematicsFloor:
    """The Pinocchio call the tick cannot avoid: pose and Jacobian of the tool."""

    label = "floor: Pinocchio kinematics"

    def __init__(self, problem, traj) -> None:
        self.robot = problem.make_robot()
        self.traj = traj

    def tick(self, k: int) -> None:
        self.robot.fk_and_jacobian(self.traj.q[k])


class DaqpFloor:
    """DAQP's C solve of the tick's own arrays (built once per tick beforehand, not timed)."""

    label = "floor: DAQP solve of the tick's arrays"

    def __init__(self, problem, traj, first: int) -> None:
        import daqp

        from safe_manip import kernels

        self.daqp = daqp
        episode = sm.simulate(problem, record_qp=True)
        self.arrays = []
        for tick in episode.qp:
            A, lower, upper = tick.rows
            self.arrays.append(
                kernels.scaled_rows(tick.P, tick.q, A, lower, upper, tick.lb, tick.ub, tick.alpha)
            )
        self.n = len(self.arrays)

    def tick(self, k: int) -> None:
        P, q, rows, upper, lower, _ = self.arrays[k % self.n]
        self.daqp.solve(P, q, rows, upper, lower)


def stage_breakdown(problem, traj, first: int) -> dict[str, dict[str, float]]:
    """The fused tick's stages, timed inside ``step()`` on the DAQP path: the Pinocchio call,
    the one compiled call ``fused.advance_daqp`` (through ``advance_daqp_packed``: ``advance``,
    DAQP's C solve and ``finish``;
    or, with a daqp whose C structs are not mirrored, ``fused.advance``, ``daqp.solve`` and
    ``fused.finish``), and the rest (the Python around them).

    Each stage is wrapped in a timer for this run only (~0.3 µs per wrapper, counted in the
    stage): not interleaved with the peers, a separate pass over the same ticks.
    """
    import types

    import pinocchio as pin

    from safe_manip import fused

    manip = _controller(problem, solver="daqp")
    for k in range(first):
        manip.step(traj.q[k], traj.wrench[k])
    times: dict[str, list[int]] = {}
    clock = time.perf_counter_ns

    def timed(function: Any, label: str) -> Any:
        out = times.setdefault(label, [])

        def call(*args: Any) -> Any:
            t0 = clock()
            result = function(*args)
            out.append(clock() - t0)
            return result

        return call

    kinematics = types.SimpleNamespace(
        computeFrameJacobian=timed(pin.computeFrameJacobian, "Pinocchio: frame Jacobian (FK)"),
        updateFramePlacement=timed(pin.updateFramePlacement, "Pinocchio: tool placement"),
        ReferenceFrame=pin.ReferenceFrame,
        SE3=pin.SE3,
    )
    solver = types.SimpleNamespace(solve=timed(fused._daqp.solve, "DAQP solve (its Python call)"))
    saved = (fused.pin, fused._daqp, fused.advance, fused.finish, fused.advance_daqp_packed)
    fused.pin, fused._daqp = kinematics, solver  # type: ignore[assignment]
    fused.advance = timed(fused.advance, "fused.advance")  # type: ignore[assignment]
    fused.finish = timed(fused.finish, "fused.finish")  # type: ignore[assignment]
    fused.advance_daqp_packed = timed(  # type: ignore[assignment]
        fused.advance_daqp_packed, "fused.advance_daqp (advance, DAQP's C solve, finish)"
    )
    steps: list[int] = []
    gc.collect()
    gc.disable()
    try:
        for k in range(first, len(traj.q)):
            t0 = clock()
            manip.step(traj.q[k], traj.wrench[k])
            steps.append(clock() - t0)
    finally:
        gc.enable()
        fused.pin, fused._daqp, fused.advance, fused.finish, fused.advance_daqp_packed = saved
    # the stages of the fused ticks (a stage called on a few ticks only — the readable path's,
    # on the ticks handed over — is not one of them)
    medians = {
        label: float(np.median(v)) / 1e3 for label, v in times.items() if len(v) >= 0.5 * len(steps)
    }
    total = float(np.median(steps)) / 1e3
    result = {label: {"median": m} for label, m in medians.items()}
    result["step() total"] = {"median": total}
    result["the rest (Python around the calls)"] = {"median": total - sum(medians.values())}
    return result


def osqp_distribution(problem, traj, first: int) -> dict[str, Any]:
    """OSQP's own numbers on the one-call OSQP tick, a separate pass over the timed ticks:
    its iterations and its own clock (update, solve, polish; a cold retry's setup included),
    and how many ticks were retried cold or left unpolished."""
    from safe_manip import fused as sm_fused

    manip = _controller(problem, solver="osqp")
    for k in range(first):
        manip.step(traj.q[k], traj.wrench[k])
    workspace = manip.planner.solver  # type: ignore[attr-defined]
    fused = manip.fused
    iterations, seconds = [], []
    retried = unpolished = one_call = 0
    for k in range(first, len(traj.q)):
        result = manip.step(traj.q[k], traj.wrench[k])
        if workspace.native is None or result.status is sm.Status.GOAL_REACHED:
            continue
        iterations.append(int(workspace.native.info[0]["iter"]))
        seconds.append(result.solve_time)
        if fused is not None and fused.active and fused._osqp is not None:
            one_call += 1
            retried += bool(fused._osqp_report[sm_fused.O_RETRIED])
        unpolished += not workspace.polished
    return {
        "iterations": _percentiles(np.array(iterations, dtype=float)),
        "osqp_own_us": _percentiles(np.array(seconds) * 1e6),
        "one_call_ticks": one_call,
        "retried_cold": retried,
        "unpolished": unpolished,
    }


def _percentiles(us: np.ndarray) -> dict[str, float]:
    return {
        "median": float(np.median(us)),
        "p95": float(np.percentile(us, 95)),
        "p99": float(np.percentile(us, 99)),
        "max": float(us.max()),
        "n": int(us.size),
    }


def run_blocks(runners: list[Any], ticks: range, blocks: int) -> dict[str, dict[str, float]]:
    """Time every runner over ``ticks`` in interleaved blocks; GC frozen while timing."""
    chunks = np.array_split(np.asarray(ticks), blocks)
    times: dict[str, list[int]] = {r.label: [] for r in runners}
    clock = time.perf_counter_ns
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for chunk in chunks:
            for runner in runners:
                out = times[runner.label]
                tick = runner.tick
                for k in chunk.tolist():
                    t0 = clock()
                    tick(k)
                    out.append(clock() - t0)
    finally:
        gc.enable()
        gc.unfreeze()
    return {label: _percentiles(np.array(v) / 1e3) for label, v in times.items()}


FIRST_CALL = """
import time, sys
t0 = time.perf_counter()
import safe_manip as sm
t1 = time.perf_counter()
p = sm.load_problem("problems/triangle_goal_b.toml")
robot = p.make_robot()
m = sm.SafeManipulator(robot, p.task_frame(robot) * p.goal, p.controller)
q = p.q0
t2 = time.perf_counter()
m.step(q, [0.0] * 6)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def first_call(cold: bool) -> dict[str, float]:
    """A fresh process: import, build, first step() [s]; ``cold`` empties numba's disk cache."""
    env = dict(os.environ)
    if cold:
        env["NUMBA_CACHE_DIR"] = str(REPO / "build" / f"numba-cold-{os.getpid()}")
    out = subprocess.run(
        [sys.executable, "-c", FIRST_CALL],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return dict(zip(("import_s", "build_s", "first_step_s"), map(float, out), strict=True))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--blocks", type=int, default=10)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    problem = sm.load_problem(REPO / "problems" / "triangle_goal_b.toml")
    print("recording triangle_goal_b ...", file=sys.stderr)
    traj = bench_step.record_trajectory(problem)
    first = _first_timed_tick(traj)
    ticks = range(first, len(traj.q))
    runners: list[Any] = [
        StepRunner("step: DAQP fast path (fused tick)", problem, traj, first, solver="daqp"),
        StepRunner(
            "step: OSQP fast path (fused tick, one compiled call)",
            problem,
            traj,
            first,
            solver="osqp",
        ),
        StepRunner(
            "step: OSQP fast path (fused tick, osqp.OSQP called from Python: before)",
            problem,
            traj,
            first,
            solver_object=sm.planning.OsqpWorkspace(native=False),
            solver="osqp",
        ),
        StepRunner(
            "step: DAQP, readable tick (compiled QP)",
            problem,
            traj,
            first,
            fused=False,
            solver="daqp",
        ),
        StepRunner(
            "step: DAQP, readable parts", problem, traj, first, solver="daqp", compiled=False
        ),
        KinematicsFloor(problem, traj),
        DaqpFloor(problem, traj, first),
    ]
    try:
        runners += [
            PinkRunner("pink solve_ik: DAQP", problem, traj, "daqp"),
            PinkRunner("pink solve_ik: OSQP", problem, traj, "osqp"),
        ]
    except ImportError:
        print("pink is not installed (pip install pin-pink): no peers", file=sys.stderr)
    for runner in runners:  # warm every path (JIT, workspaces) on a few ticks, not timed
        for k in range(first, first + 20):
            runner.tick(k)
    print(
        f"timing {len(ticks)} ticks x {len(runners)} in {args.blocks} blocks ...", file=sys.stderr
    )
    timed = run_blocks(runners, ticks, args.blocks)
    results = {
        "problem": problem.name,
        "first_timed_tick": first,
        "blocks": args.blocks,
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "machine": bench_step.machine_info(),
        "git_commit": bench_step.git_commit(),
        "ticks_us": timed,
        "fused_stages_us": stage_breakdown(problem, traj, first),
        "osqp_one_call": osqp_distribution(problem, traj, first),
        "first_call": {"disk_cache_warm": first_call(False), "disk_cache_cold": first_call(True)},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2), encoding="utf-8")
    print(markdown(results))
    return 0


def markdown(results: dict[str, Any]) -> str:
    lines = [
        f"`{results['problem']}` after the excitation phase (from tick "
        f"{results['first_timed_tick']}), {results['blocks']} interleaved blocks, GC frozen, "
        f"load average {results['load_before'][0]:.2f} → {results['load_after'][0]:.2f}, "
        f"commit {results['git_commit']} — µs per call",
        "",
        "| what | calls | median | p95 | p99 | max |",
        "|---|--:|--:|--:|--:|--:|",
    ]
    for label, r in results["ticks_us"].items():
        lines.append(
            f"| {label} | {r['n']} | {r['median']:.1f} | {r['p95']:.1f} | {r['p99']:.1f} "
            f"| {r['max']:.0f} |"
        )
    lines += [
        "",
        "The fused tick's stages (DAQP path, medians, a separate instrumented pass):",
        "",
        "| stage | median µs |",
        "|---|--:|",
    ]
    for label, r in results["fused_stages_us"].items():
        lines.append(f"| {label} | {r['median']:.1f} |")
    o = results["osqp_one_call"]
    lines += [
        "",
        f"OSQP on the one-call tick ({o['one_call_ticks']} ticks; {o['retried_cold']} retried "
        f"cold, {o['unpolished']} unpolished): iterations median {o['iterations']['median']:.0f}, "
        f"p95 {o['iterations']['p95']:.0f}, max {o['iterations']['max']:.0f}; OSQP's own time "
        f"median {o['osqp_own_us']['median']:.1f} µs, p95 {o['osqp_own_us']['p95']:.1f}, "
        f"p99 {o['osqp_own_us']['p99']:.1f}",
    ]
    for which, r in results["first_call"].items():
        lines.append(
            f"\nfirst call ({which.replace('_', ' ')}): import {r['import_s']:.2f} s, "
            f"build {r['build_s']:.2f} s, first step() {r['first_step_s']:.2f} s"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
