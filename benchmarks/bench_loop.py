"""The closed loop's own cost per tick: everything in a tick that is not ``SafeManipulator.step``.

For each problem, ``simulate()``'s loop (:class:`~safe_manip.loop.ClosedLoop` with its
:class:`~safe_manip.simulation.EpisodeRecorder`) and, for campaign trials, the campaign's loop
(with its :class:`~safe_manip.validation.campaign.SafetyChecker`; the trial's problem and estimator,
not its injected disturbances) run with one more observer
that stamps ``time.perf_counter_ns`` at each tick; the loop's cost of a tick is the wall time
between two stamps minus that tick's ``TickRecord.tick_time`` (the wall time of ``step``): the
forward kinematics, the environment, the sensor, the disturbances, the record and the observers,
the engine's step. One warm-up run per problem first (JIT, caches); median/p95/p99 over ticks.

``--stub-step`` replaces ``step`` by its first result (the arm holds still): the loop's cost
without a 0.4–0.8 ms Python step running between its parts (which evicts their code and data
from the caches and makes them 2–3× slower).

    python benchmarks/bench_loop.py                      # the four problems and 3 trials
    python benchmarks/bench_loop.py --problems triangle_goal_b --stub-step
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

import safe_manip as sm
from safe_manip.loop import ClosedLoop
from safe_manip.simulation import EpisodeRecorder
from safe_manip.validation.campaign import SafetyChecker, random_trial

ROOT = Path(__file__).resolve().parents[1]


class _Stamps:
    """Observer: a timestamp and step's wall time per tick."""

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.step: list[float] = []

    def observe(self, loop: ClosedLoop, record: Any) -> bool:
        self.stamps.append(time.perf_counter_ns())
        self.step.append(record.tick_time)
        return False


def _stub(loop: ClosedLoop) -> None:
    real = loop.manipulator.step
    first: list[Any] = []

    def step(q: np.ndarray, wrench: np.ndarray) -> Any:
        if not first:
            first.append(real(q, wrench))
        return first[0]

    loop.manipulator.step = step  # type: ignore[method-assign]


def _percentiles(us: np.ndarray) -> dict[str, float]:
    return {
        "median": round(float(np.median(us)), 1),
        "p95": round(float(np.percentile(us, 95)), 1),
        "p99": round(float(np.percentile(us, 99)), 1),
    }


def measure(problem: sm.ManipulationProblem, observer: str, stub: bool, **kw: Any) -> dict:
    """One timed run (after one warm-up run) of ``problem``'s loop."""
    result: dict[str, Any] = {}
    for _ in range(2):  # warm-up, then timed
        loop = ClosedLoop(problem, **kw)
        if stub:
            _stub(loop)
        watched = EpisodeRecorder() if observer == "recorder" else SafetyChecker(loop)
        stamps = _Stamps()
        started = time.perf_counter()
        loop.run([watched, stamps], stop_at_goal=not stub, catch=observer == "checker")
        wall = time.perf_counter() - started
        ticks = len(stamps.stamps)
        between = np.diff(np.array(stamps.stamps)) * 1e-3  # [µs]
        step = np.array(stamps.step[1:]) * 1e6
        result = {
            "ticks": ticks,
            "loop_us": _percentiles(between - step),
            "step_us": _percentiles(step),
            "real_time_factor": round(ticks * problem.controller.dt / wall, 2),
        }
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--problems",
        nargs="*",
        default=["triangle_goal_b", "triangle_goal_a", "membrane", "regions"],
    )
    parser.add_argument("--trials", type=int, default=3, help="campaign trials (seed 2026)")
    parser.add_argument(
        "--stub-step", action="store_true", help="step() replaced by its first result"
    )
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_loop.json"))
    args = parser.parse_args(argv)
    results: dict[str, Any] = {}
    for name in args.problems:
        problem = sm.load_problem(ROOT / "problems" / f"{name}.toml")
        results[f"simulate/{name}"] = measure(problem, "recorder", args.stub_step)
        print(name, results[f"simulate/{name}"], flush=True)
    for i in range(args.trials):
        trial = random_trial(2026, i)
        entry = measure(
            trial.problem, "checker", args.stub_step, seed=i, estimator=trial.estimator()
        )
        entry.update(family=trial.family, fault=trial.fault)
        results[f"campaign/2026/{i}"] = entry
        print(f"trial {i}", entry, flush=True)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT
    ).stdout.strip()
    meta = {"commit": commit, "machine": platform.machine(), "stub_step": args.stub_step}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"meta": meta, "results": results}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
