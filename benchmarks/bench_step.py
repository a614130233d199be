"""Benchmark of ``SafeManipulator.step`` per QP backend, and of ``simulate`` throughput.

Run by hand from the repository root::

    python benchmarks/bench_step.py [--problem P] [--ticks N] [--out results.json]
    python benchmarks/bench_step.py --compare old.json new.json

1. A closed-loop run of the problem (default ``triangle_goal_b``, which spends most of its
   moving ticks at the wrench limit) is recorded: the joint angles and measured wrench of every
   tick.
2. For each configuration (the persistent OSQP workspace, the qpsolvers reference path with
   OSQP, and every other installed backend among clarabel, daqp, proxqp, quadprog, piqp) a fresh
   ``SafeManipulator`` is fed the recorded probe ticks, then the recorded post-probe ticks in
   order. The controller's state evolves as in closed loop, but every configuration sees the same
   inputs. The first ``--warmup`` post-probe ticks are not counted; each counted ``step()`` is
   timed with ``time.perf_counter_ns``.
3. ``simulate(problem)`` is timed on triangle_goal_a and triangle_goal_b (ticks/s and the
   real-time factor at the problem's dt).

Everything goes through the public API. A markdown table is printed and a JSON file written
(machine, versions, git commit, all numbers) so that two versions can be compared.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import gc
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import qpsolvers

import safe_manip as sm

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "benchmarks" / "results" / "bench_step.json"
#: Reference-path backends benchmarked when installed, besides OSQP.
OTHER_SOLVERS = ("clarabel", "daqp", "proxqp", "quadprog", "piqp")
SIM_PROBLEMS = ("triangle_goal_a", "triangle_goal_b")
PACKAGES = (
    "numpy",
    "scipy",
    "pin",
    "osqp",
    "qpsolvers",
    "clarabel",
    "daqp",
    "proxsuite",
    "quadprog",
    "piqp",
    "highspy",
    "scs",
)
PROBING = sm.Status.PROBING.value


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Recorded closed-loop inputs of the controller (N ticks)."""

    q: np.ndarray  # (N, 6) [rad]
    wrench: np.ndarray  # (N, 6) [N, N·m], world axes, as measured
    twist: np.ndarray  # (N, 6) [m/s, rad/s], achieved twist of the recording run
    status: np.ndarray  # (N,) str
    n_probe: int  # ticks before the first non-probing one


def _resolve_problem(name: str) -> Path:
    """A .toml path as given (or relative to the repository), else a name under problems/."""
    for path in (Path(name), REPO / name, REPO / "problems" / f"{name}.toml"):
        if path.is_file():
            return path
    return Path(name)  # load_problem names the missing file


def record_trajectory(problem: sm.ManipulationProblem) -> Trajectory:
    """Run ``problem`` to its full duration and keep what the controller received."""
    episode = sm.simulate(problem, stop_at_goal=False)
    moving = np.flatnonzero(episode.status != PROBING)
    if len(moving) == 0:
        raise SystemExit(f"{problem.name}: the run never left the stiffness probe")
    return Trajectory(episode.q, episode.wrench, episode.twist, episode.status, int(moving[0]))


def _percentiles(values_us: np.ndarray) -> dict[str, float]:
    return {
        "median": float(np.median(values_us)),
        "p95": float(np.percentile(values_us, 95)),
        "p99": float(np.percentile(values_us, 99)),
        "mean": float(np.mean(values_us)),
        "max": float(np.max(values_us)),
    }


def bench_config(
    problem: sm.ManipulationProblem,
    config: sm.ControllerConfig,
    traj: Trajectory,
    warmup: int,
    ticks: int | None,
) -> dict[str, Any]:
    """Replay ``traj`` through a fresh controller built with ``config``; time post-probe ticks."""
    robot = problem.make_robot()
    goal = problem.task_frame(robot) * problem.goal
    manip = sm.SafeManipulator(robot, goal, config)
    # qpsolvers warns on every tick a backend stops early; record them instead of printing.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        return _replay(manip, traj, warmup, ticks, caught)


def _replay(
    manip: sm.SafeManipulator,
    traj: Trajectory,
    warmup: int,
    ticks: int | None,
    caught: list[warnings.WarningMessage],
) -> dict[str, Any]:
    config = manip.config

    # The probe is deterministic given its inputs: replaying the recorded probe ticks must
    # reproduce the recorded statuses, and leaves the same stiffness estimate.
    for k in range(traj.n_probe):
        res = manip.step(traj.q[k], traj.wrench[k])
        if res.status.value != traj.status[k]:
            raise SystemExit(f"replay diverged from the recording at probe tick {k}")

    start = traj.n_probe
    for k in range(start, min(start + warmup, len(traj.q))):
        manip.step(traj.q[k], traj.wrench[k])
    first = start + warmup
    last = len(traj.q) if ticks is None else min(len(traj.q), first + ticks)
    if last <= first:
        raise SystemExit(
            f"no ticks left to time: {len(traj.q) - start} post-probe ticks, warm-up {warmup}"
        )

    n = last - first
    step_ns = np.zeros(n, dtype=np.int64)
    solve_s = np.zeros(n)
    twist_dev = 0.0
    statuses: collections.Counter[str] = collections.Counter()
    step = manip.step
    clock = time.perf_counter_ns
    n_warnings = len(caught)
    gc.collect()
    for i, k in enumerate(range(first, last)):
        q, w = traj.q[k], traj.wrench[k]
        t0 = clock()
        res = step(q, w)
        step_ns[i] = clock() - t0
        solve_s[i] = res.solve_time
        statuses[res.status.value] += 1
        twist_dev = max(twist_dev, float(np.max(np.abs(res.twist - traj.twist[k]))))

    step_us = step_ns / 1e3
    solve_us = solve_s * 1e6
    return {
        "solver": config.planning.solver,
        "fast_path": config.planning.fast_path,
        "ticks": n,
        "warmup": first - start,
        "step_us": _percentiles(step_us),
        "solve_us": _percentiles(solve_us),
        # Per tick, step() minus the solver call: FK/Jacobian, estimator, QP build, checks.
        "other_us": _percentiles(step_us - solve_us),
        "statuses": dict(sorted(statuses.items())),
        "warnings": dict(collections.Counter(str(w.message) for w in caught[n_warnings:])),
        # Largest deviation of the twist from the recording run (osqp-fast: ~0, a sanity check
        # of the replay; other backends: how far their answers drift in closed loop).
        "max_twist_deviation": twist_dev,
    }


def bench_simulate(name: str, repeats: int) -> dict[str, Any]:
    """Wall time of ``simulate(problem)`` (stops at the goal, as by default)."""
    problem = sm.load_problem(_resolve_problem(name))
    rates = []
    n_ticks = 0
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter_ns()
        episode = sm.simulate(problem)
        elapsed_s = (time.perf_counter_ns() - t0) / 1e9
        n_ticks = len(episode)
        rates.append(n_ticks / elapsed_s)
    rate = float(np.median(rates))
    return {
        "ticks": n_ticks,
        "repeats": repeats,
        "wall_s": n_ticks / rate,
        "ticks_per_s": rate,
        "real_time_factor": rate * problem.controller.dt,
        "reached_goal": bool(episode.reached_goal),
    }


def configurations(base: sm.ControllerConfig, solvers: list[str]) -> dict[str, Any]:
    """Label -> ControllerConfig for the fast path and each installed reference backend."""
    configs = {
        "osqp-fast": base.replace(planning={"solver": "osqp", "fast_path": True}),
        "osqp": base.replace(planning={"solver": "osqp", "fast_path": False}),
    }
    if "daqp" in qpsolvers.available_solvers:  # the other fast path: DAQP called directly
        configs["daqp-fast"] = base.replace(planning={"solver": "daqp", "fast_path": True})
    for solver in solvers:
        if solver in qpsolvers.available_solvers:
            configs[solver] = base.replace(planning={"solver": solver, "fast_path": False})
    return configs


def machine_info() -> dict[str, Any]:
    versions = {}
    for package in PACKAGES:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            cpu = next(
                (line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")),
                cpu,
            )
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "safe_manip": sm.__version__,
        "versions": versions,
        "qpsolvers_available": sorted(qpsolvers.available_solvers),
    }


def git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


# ---------------------------------------------------------------------- output


def _fmt(value: float) -> str:
    return f"{value:,.0f}" if value >= 100 else f"{value:.1f}"


def markdown(results: dict[str, Any]) -> str:
    lines = [
        f"`SafeManipulator.step` on `{results['problem']}`, {results['machine']['cpu_count']} "
        f"CPUs, commit {results['git_commit']} — times in µs",
        "",
        "| configuration | ticks | step median | p95 | p99 | mean "
        "| solve median | p95 | p99 | mean | statuses |",
        "|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|---|",
    ]
    for r in results["step"].values():
        s, v = r["step_us"], r["solve_us"]
        statuses = ", ".join(f"{k} {n}" for k, n in r["statuses"].items())
        fast = "persistent workspace" if r["solver"] == "osqp" else "called directly"
        path = fast if r["fast_path"] else "qpsolvers"
        lines.append(
            f"| {r['solver']} ({path}) | {r['ticks']} "
            f"| {_fmt(s['median'])} | {_fmt(s['p95'])} | {_fmt(s['p99'])} | {_fmt(s['mean'])} "
            f"| {_fmt(v['median'])} | {_fmt(v['p95'])} | {_fmt(v['p99'])} | {_fmt(v['mean'])} "
            f"| {statuses} |"
        )
    if not results["simulate"]:
        return "\n".join(lines)
    lines += [
        "",
        "`simulate(problem)` (stops at the goal)",
        "",
        "| problem | ticks | wall [s] | ticks/s | real-time factor |",
        "|---|--:|--:|--:|--:|",
    ]
    for name, r in results["simulate"].items():
        lines.append(
            f"| {name} | {r['ticks']} | {r['wall_s']:.2f} | {r['ticks_per_s']:,.0f} "
            f"| {r['real_time_factor']:.2f} |"
        )
    return "\n".join(lines)


def compare(old_path: Path, new_path: Path) -> str:
    """Markdown table of new/old ratios of the step and simulate numbers."""
    old = json.loads(old_path.read_text(encoding="utf-8"))
    new = json.loads(new_path.read_text(encoding="utf-8"))
    lines = [
        f"old: {old_path} (commit {old.get('git_commit')}), "
        f"new: {new_path} (commit {new.get('git_commit')}); ratio new/old, < 1 is faster",
        "",
        "| configuration | step median old → new | ratio | step p99 old → new | ratio "
        "| solve median old → new | ratio |",
        "|---|--:|--:|--:|--:|--:|--:|",
    ]
    notes = []
    for key in ("problem", "settings"):
        if old.get(key) != new.get(key):
            notes.append(f"different {key}: {old.get(key)} vs {new.get(key)}")
    old_cpu, new_cpu = old["machine"], new["machine"]
    if (old_cpu["cpu"], old_cpu["cpu_count"]) != (new_cpu["cpu"], new_cpu["cpu_count"]):
        notes.append("different machines: compare ratios with care")
    for label in new["step"]:
        if label not in old["step"]:
            continue
        o, n = old["step"][label], new["step"][label]
        cells = []
        for group, stat in (("step_us", "median"), ("step_us", "p99"), ("solve_us", "median")):
            a, b = o[group][stat], n[group][stat]
            cells.append(f"{_fmt(a)} → {_fmt(b)} | {b / a:.2f}" if a > 0 else "n/a | n/a")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
        if o["statuses"] != n["statuses"]:
            notes.append(f"{label}: statuses changed {o['statuses']} → {n['statuses']}")
    lines += ["", "| problem | ticks/s old → new | ratio |", "|---|--:|--:|"]
    for name in new["simulate"]:
        if name in old["simulate"]:
            a = old["simulate"][name]["ticks_per_s"]
            b = new["simulate"][name]["ticks_per_s"]
            lines.append(f"| {name} | {a:,.0f} → {b:,.0f} | {b / a:.2f} |")
    if notes:
        lines += ["", *(f"note: {note}" for note in notes)]
    return "\n".join(lines)


# ---------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--problem", default="triangle_goal_b", help="problem name or .toml path to replay"
    )
    parser.add_argument(
        "--ticks", type=int, default=None, help="timed ticks per configuration (default: all)"
    )
    parser.add_argument("--warmup", type=int, default=200, help="post-probe ticks not timed")
    parser.add_argument(
        "--solvers",
        nargs="*",
        default=list(OTHER_SOLVERS),
        help="reference-path backends besides osqp, benchmarked if installed",
    )
    parser.add_argument("--sim-repeats", type=int, default=1, help="runs of each simulate()")
    parser.add_argument("--no-sim", action="store_true", help="skip the simulate() throughput")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON file to write")
    parser.add_argument(
        "--compare", nargs=2, type=Path, metavar=("OLD", "NEW"), help="compare two JSON files"
    )
    args = parser.parse_args(argv)

    if args.compare:
        print(compare(*args.compare))
        return 0
    if args.ticks is not None and args.ticks < 1:
        parser.error("--ticks must be >= 1")
    if args.warmup < 0 or args.sim_repeats < 1:
        parser.error("--warmup must be >= 0 and --sim-repeats >= 1")

    started = time.perf_counter()
    try:
        problem = sm.load_problem(_resolve_problem(args.problem))
    except sm.InvalidProblemError as exc:
        parser.error(str(exc))
    print(f"recording {problem.name} ...", file=sys.stderr)
    traj = record_trajectory(problem)
    n_post = len(traj.q) - traj.n_probe
    print(
        f"  {len(traj.q)} ticks, {traj.n_probe} probing, {n_post} post-probe",
        file=sys.stderr,
    )

    results: dict[str, Any] = {
        "benchmark": "bench_step",
        "problem": problem.name,
        "git_commit": git_commit(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": machine_info(),
        "settings": {
            "warmup": args.warmup,
            "ticks": args.ticks,
            "probe_ticks": traj.n_probe,
            "post_probe_ticks": n_post,
            "dt": problem.controller.dt,
        },
        "step": {},
        "simulate": {},
    }
    for label, config in configurations(problem.controller, args.solvers).items():
        print(f"step(): {label} ...", file=sys.stderr)
        results["step"][label] = bench_config(problem, config, traj, args.warmup, args.ticks)
    if not args.no_sim:
        for name in SIM_PROBLEMS:
            print(f"simulate(): {name} ...", file=sys.stderr)
            results["simulate"][name] = bench_simulate(name, args.sim_repeats)
    results["total_wall_s"] = time.perf_counter() - started

    print(markdown(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    print(f"\nwrote {args.out} ({results['total_wall_s']:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
