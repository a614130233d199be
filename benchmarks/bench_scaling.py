"""Where ``SafeManipulator.step`` spends its time, and how the costs scale.

Run by hand from the repository root::

    python benchmarks/bench_scaling.py [--out results.json] [--sections stages env ...]

Sections (all by default, about 50 s on a 2-core machine):

``stages``
    A closed-loop run of ``triangle_goal_b`` is recorded (as in ``bench_step.py``) for two
    setups — the file's defaults (online RLS estimate) and the paper's (probe K, ideal sensor)
    — and its post-probe ticks are replayed through ``step()`` with the stage functions it calls
    wrapped in timers (in this script only; the library carries no timing code): kinematics
    (``robot.fk_and_jacobian``), the energy tracker and lag compensation, the estimator update,
    the atlas (``StiffnessAtlas.update``), the excitation, the PSD part of K̂, the QP build
    (``build_qp``), the solve (``OsqpWorkspace.solve``), the twist → q̇ mapping
    (``robot.twist_to_qdot``), and the rest (total − stages). A second, unwrapped replay of the
    same ticks gives the step time without the timers.
``profile``
    cProfile of the same replay (RLS): the functions with the most own time.
``env``
    N = 1 … 256 line springs with random anchors: one ``SpringEnvironment.wrench_and_stiffness``
    and one ``states`` call per tick, and ``simulate()`` ticks/s with that environment.
``atlas``
    ``StiffnessAtlas.update`` with N = 1 … 1000 distinct regions: a K that matches none (the
    whole list is scanned) and one that matches the last region.
``length``
    ``simulate(triangle_goal_b)`` over 1, 5 and 20 s of simulated time: ticks/s, the rate of
    the ticks each longer run adds, and the step time by quarter of the longest run.

Each scaling result gets a linear fit (time = a + b·N) and the exponent of its last step,
log(t₂/t₁) / log(N₂/N₁): 1 is linear, below 1 the fixed cost still dominates. Times are in µs,
with ``time.perf_counter_ns``, median/p95/p99/mean. A markdown summary is printed and a JSON
file written.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import cProfile
import gc
import itertools
import json
import pstats
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

import safe_manip as sm
import safe_manip.manipulator as manipulator_module
from safe_manip.atlas import Region as AtlasRegion

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_step import (  # a sibling script, not a package
    REPO,
    Trajectory,
    _percentiles,
    _resolve_problem,
    git_commit,
    machine_info,
    record_trajectory,
)

DEFAULT_OUT = REPO / "benchmarks" / "results" / "bench_scaling.json"
SECTIONS = ("stages", "profile", "env", "atlas", "length")
#: Configurations of the stage breakdown: the problem file's defaults (online RLS estimate,
#: noisy sensor, 200-sample filter) and the paper's setup (ideal sensor, K from the probe only).
SETUPS = ("file defaults", "paper setup")
#: Stages of one tick, in the order ``step()`` runs them.
STAGES = (
    "kinematics",
    "energy_lag",
    "estimator",
    "atlas",
    "excitation",
    "psd_part",
    "build_qp",
    "solve",
    "twist_to_qdot",
)
STAGE_LABELS = {
    "kinematics": "kinematics (`robot.fk_and_jacobian`)",
    "energy_lag": "energy tracker + lag compensation",
    "estimator": "estimator update (`estimator.update`)",
    "atlas": "classification / atlas (`StiffnessAtlas.update`)",
    "excitation": "excitation twist",
    "psd_part": "PSD part of K̂ (cached eigh)",
    "build_qp": "QP build (`build_qp`)",
    "solve": "solve (`OsqpWorkspace.solve`)",
    "twist_to_qdot": "twist → q̇ (`robot.twist_to_qdot`)",
    "rest": "rest (checks, α, answer re-check, result)",
}


# ---------------------------------------------------------------------- fits


def scaling_fit(sizes: list[int], times: list[float]) -> dict[str, float]:
    """Linear fit t = a + b·N, and the exponent of the last two points."""
    n = np.asarray(sizes, dtype=float)
    t = np.asarray(times, dtype=float)
    slope, intercept = np.polyfit(n, t, 1) if len(n) > 1 else (0.0, float(t[0]))
    exponent = float(np.log(t[-1] / t[-2]) / np.log(n[-1] / n[-2])) if len(n) > 1 else 0.0
    return {
        "intercept": float(intercept),
        "slope": float(slope),
        "exponent_last": exponent,
        "ratio_last_first": float(t[-1] / t[0]),
        "size_ratio": float(n[-1] / n[0]),
    }


# ---------------------------------------------------------------------- stages of step()


class StageTimer:
    """Wall time per stage [ns], summed within one tick, and the time of every call."""

    def __init__(self) -> None:
        self.tick: dict[str, int] = dict.fromkeys(STAGES, 0)
        self.calls: dict[str, list[int]] = {stage: [] for stage in STAGES}

    def wrap(self, stage: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.perf_counter_ns
        tick, calls = self.tick, self.calls[stage]

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = clock() - start
                tick[stage] += elapsed
                calls.append(elapsed)

        return timed

    def take(self) -> dict[str, int]:
        """This tick's stage times; resets them."""
        out = dict(self.tick)
        for stage in self.tick:
            self.tick[stage] = 0
        return out


@contextlib.contextmanager
def instrumented(manip: sm.SafeManipulator, timer: StageTimer) -> Iterator[list[str]]:
    """Wrap the stage functions ``step()`` calls with timers; yield the stages wrapped.

    Instance attributes shadow the methods; ``build_qp`` is looked up in the manipulator's
    module. Private attributes that a later version renames are skipped, not guessed.
    """
    targets: list[tuple[object | None, str, str]] = [
        (manip.robot, "fk_and_jacobian", "kinematics"),
        (manip.robot, "twist_to_qdot", "twist_to_qdot"),
        (manip.energy, "update", "energy_lag"),
        (getattr(manip, "_lag", None), "update", "energy_lag"),
        (getattr(manip, "_lag", None), "correct", "energy_lag"),
        (manip.estimator, "update", "estimator"),
        (manip.estimator, "excitation_twist", "excitation"),
        (manip, "_psd_part", "psd_part"),
        (getattr(manip, "_workspace", None), "solve", "solve"),
        (manip.atlas, "submit", "atlas"),  # Algorithm 2, one slice a tick
        (manip.atlas, "advance", "atlas"),
    ]
    patched: list[tuple[object, str]] = []
    wrapped: list[str] = []
    original_build = manipulator_module.build_qp
    try:
        for obj, name, stage in targets:
            if obj is None or not callable(getattr(obj, name, None)):
                continue
            setattr(obj, name, timer.wrap(stage, getattr(obj, name)))
            patched.append((obj, name))
            wrapped.append(stage)
        manipulator_module.build_qp = timer.wrap("build_qp", original_build)  # type: ignore[assignment]
        wrapped.append("build_qp")
        yield sorted(set(wrapped), key=STAGES.index)
    finally:
        manipulator_module.build_qp = original_build  # type: ignore[assignment]
        for obj, name in patched:
            delattr(obj, name)


def configure(problem: sm.ManipulationProblem, setup: str) -> sm.ManipulationProblem:
    """``problem`` as the setup names it (see :data:`SETUPS`)."""
    if setup == "paper setup":  # as notebooks/paper_reproduction.ipynb runs the paper
        controller = problem.controller.replace(estimator={"kind": "probe", "filter_window": 1})
        return problem.replace(sensor=sm.SensorConfig(), controller=controller)
    return problem


def _fresh_controller(
    problem: sm.ManipulationProblem, traj: Trajectory, warmup: int
) -> sm.SafeManipulator:
    """A controller fed the recorded probe and ``warmup`` post-probe ticks."""
    robot = problem.make_robot()
    manip = sm.SafeManipulator(robot, problem.task_frame(robot) * problem.goal, problem.controller)
    for k in range(min(traj.n_probe + warmup, len(traj.q))):
        manip.step(traj.q[k], traj.wrench[k])
    return manip


def _wrapper_overhead_ns() -> float:
    """Extra time one wrapped call costs [ns] (a timed no-op against the bare no-op)."""
    timer = StageTimer()

    def noop() -> None:
        return None

    timed = timer.wrap("solve", noop)
    clock = time.perf_counter_ns
    best = np.inf
    for _ in range(5):
        t0 = clock()
        for _ in range(20000):
            noop()
        bare = clock() - t0
        timer.calls["solve"].clear()
        t0 = clock()
        for _ in range(20000):
            timed()
        best = min(best, (clock() - t0 - bare) / 20000)
    return float(best)


def bench_stages(problem: sm.ManipulationProblem, traj: Trajectory, warmup: int) -> dict[str, Any]:
    """Stage breakdown of the post-probe ticks of ``traj`` (and the unwrapped step time)."""
    first = traj.n_probe + warmup
    ticks = range(first, len(traj.q))
    if len(ticks) == 0:
        raise SystemExit(f"{problem.name}: no post-probe ticks left after a warm-up of {warmup}")
    clock = time.perf_counter_ns

    # Unwrapped: the reference step time.
    manip = _fresh_controller(problem, traj, warmup)
    plain = np.zeros(len(ticks), dtype=np.int64)
    gc.collect()
    for i, k in enumerate(ticks):
        t0 = clock()
        manip.step(traj.q[k], traj.wrench[k])
        plain[i] = clock() - t0

    manip = _fresh_controller(problem, traj, warmup)
    timer = StageTimer()
    total = np.zeros(len(ticks), dtype=np.int64)
    per_tick = {stage: np.zeros(len(ticks), dtype=np.int64) for stage in STAGES}
    statuses: dict[str, int] = {}
    with instrumented(manip, timer) as wrapped:
        timer.take()
        for stage in STAGES:
            timer.calls[stage].clear()
        gc.collect()
        for i, k in enumerate(ticks):
            t0 = clock()
            res = manip.step(traj.q[k], traj.wrench[k])
            total[i] = clock() - t0
            for stage, ns in timer.take().items():
                per_tick[stage][i] = ns
            statuses[res.status.value] = statuses.get(res.status.value, 0) + 1

    n_calls = sum(len(timer.calls[stage]) for stage in STAGES)
    overhead = _wrapper_overhead_ns()
    rest = total - sum(per_tick.values())
    stages: dict[str, Any] = {}
    for stage in STAGES:
        calls = np.asarray(timer.calls[stage], dtype=float) / 1e3
        stages[stage] = {
            "per_tick_us": _percentiles(per_tick[stage] / 1e3),
            "calls": len(calls),
            "per_call_us": _percentiles(calls) if len(calls) else None,
            "share_of_mean": float(per_tick[stage].mean() / total.mean()),
        }
    stages["rest"] = {
        "per_tick_us": _percentiles(rest / 1e3),
        "calls": len(ticks),
        "per_call_us": None,
        "share_of_mean": float(rest.mean() / total.mean()),
    }
    return {
        "estimator": problem.controller.estimator.kind,
        "ticks": len(ticks),
        "warmup": warmup,
        "statuses": dict(sorted(statuses.items())),
        "wrapped": wrapped,
        "step_us": _percentiles(plain / 1e3),
        "step_instrumented_us": _percentiles(total / 1e3),
        "timer_overhead_us_per_tick": overhead * n_calls / len(ticks) / 1e3,
        "stages": stages,
    }


def bench_profile(
    problem: sm.ManipulationProblem, traj: Trajectory, warmup: int, top: int = 20
) -> list[dict[str, Any]]:
    """cProfile of the post-probe replay: the ``top`` functions by own time."""
    manip = _fresh_controller(problem, traj, warmup)
    ticks = range(traj.n_probe + warmup, len(traj.q))
    profiler = cProfile.Profile()
    profiler.enable()
    for k in ticks:
        manip.step(traj.q[k], traj.wrench[k])
    profiler.disable()
    stats = pstats.Stats(profiler)
    rows = []
    for (path, line, name), (_, ncalls, tottime, cumtime, _) in stats.stats.items():  # type: ignore[attr-defined]
        short = path.split("site-packages/")[-1].replace(str(REPO) + "/", "")
        rows.append(
            {
                "function": f"{short}:{line}({name})",
                "calls_per_tick": ncalls / len(ticks),
                "own_us_per_tick": tottime / len(ticks) * 1e6,
                "cumulative_us_per_tick": cumtime / len(ticks) * 1e6,
            }
        )
    rows.sort(key=lambda row: -row["own_us_per_tick"])
    return rows[:top]


# ---------------------------------------------------------------------- environment size


def random_springs(
    n: int, rng: np.random.Generator, total_stiffness: float
) -> sm.SpringEnvironment:
    """``n`` line springs, anchors 0.1–0.2 m away in random directions, k = total / n."""
    springs = []
    for _ in range(n):
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        anchor = rng.uniform(0.1, 0.2) * direction
        attachment = rng.uniform(-0.05, 0.05, 3)  # [m], object frame
        installed = float(np.linalg.norm(anchor - attachment))
        springs.append(
            sm.LineSpring(anchor, attachment, total_stiffness / n, 0.98 * installed)
        )  # 2 % pretension
    return sm.SpringEnvironment(springs)


def _random_poses(rng: np.random.Generator, count: int) -> list[pin.SE3]:
    return [
        pin.SE3(pin.exp3(rng.uniform(-0.05, 0.05, 3)), rng.uniform(-0.02, 0.02, 3))
        for _ in range(count)
    ]


def bench_environment(
    problem: sm.ManipulationProblem, sizes: list[int], sim_duration: float, seed: int
) -> dict[str, Any]:
    """Environment evaluation per tick and ``simulate()`` ticks/s against the element count."""
    rng = np.random.default_rng(seed)
    clock = time.perf_counter_ns
    rows = []
    for n in sizes:
        env = random_springs(n, rng, total_stiffness=1500.0)
        poses = _random_poses(rng, max(30, min(2000, 20000 // n)))
        for pose in poses[:5]:  # warm-up
            env.wrench_and_stiffness(pose)
        wrench_ns, states_ns = [], []
        gc.collect()
        for pose in poses:
            t0 = clock()
            env.wrench_and_stiffness(pose)
            t1 = clock()
            env.states(pose)
            t2 = clock()
            wrench_ns.append(t1 - t0)
            states_ns.append(t2 - t1)
        run = problem.replace(name=f"springs_{n}", environment=env, duration=sim_duration)
        gc.collect()
        t0 = clock()
        episode = sm.simulate(run, stop_at_goal=False)
        wall = (clock() - t0) / 1e9
        rows.append(
            {
                "elements": n,
                "evaluations": len(poses),
                "wrench_and_stiffness_us": _percentiles(np.asarray(wrench_ns) / 1e3),
                "states_us": _percentiles(np.asarray(states_ns) / 1e3),
                "simulate_ticks": len(episode),
                "simulate_wall_s": wall,
                "simulate_ticks_per_s": len(episode) / wall,
                "simulate_us_per_tick": wall / len(episode) * 1e6,
                "step_median_us": float(np.median(episode.tick_time) * 1e6),
                "statuses": dict(collections.Counter(episode.status.tolist())),
            }
        )
        print(
            f"  {n:4d} elements: {rows[-1]['wrench_and_stiffness_us']['median']:8.1f} µs/eval, "
            f"simulate {rows[-1]['simulate_ticks_per_s']:,.0f} ticks/s",
            file=sys.stderr,
        )
    return {
        "sim_duration_s": sim_duration,
        "rows": rows,
        "fit_wrench_and_stiffness_us": scaling_fit(
            sizes, [r["wrench_and_stiffness_us"]["median"] for r in rows]
        ),
        "fit_states_us": scaling_fit(sizes, [r["states_us"]["median"] for r in rows]),
        "fit_simulate_us_per_tick": scaling_fit(sizes, [r["simulate_us_per_tick"] for r in rows]),
    }


# ---------------------------------------------------------------------- atlas size


def random_stiffness(rng: np.random.Generator, length_scale: float) -> np.ndarray:
    """A random symmetric positive-definite K (6, 6): eigenvalues 100–5000 N/m in K̃ = W K W."""
    Q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    K_tilde = (Q * 10 ** rng.uniform(2.0, np.log10(5000.0), 6)) @ Q.T  # [N/m]
    w_inv = np.array([1.0, 1.0, 1.0, length_scale, length_scale, length_scale])
    return w_inv[:, None] * K_tilde * w_inv  # rotations back to N·m/rad


def _fill_atlas(atlas: sm.StiffnessAtlas, count: int, rng: np.random.Generator) -> None:
    """Add random, mutually distinct regions through the public ``update`` until ``count``."""
    atlas.confirm = 1
    pose = pin.SE3.Identity()
    while len(atlas.regions) < count:
        atlas.update(pose, random_stiffness(rng, atlas.thresholds.length_scale))


def _time_updates(
    atlas: sm.StiffnessAtlas, K: np.ndarray, calls: int, expect: AtlasRegion | None
) -> np.ndarray:
    pose = pin.SE3.Identity()
    clock = time.perf_counter_ns
    out = np.zeros(calls, dtype=np.int64)
    gc.collect()
    for i in range(calls):
        t0 = clock()
        active = atlas.update(pose, K)
        out[i] = clock() - t0
        if active is not expect:
            raise SystemExit(f"atlas benchmark: update matched {active!r}, expected {expect!r}")
    return out / 1e3


def bench_atlas(counts: list[int], seed: int) -> dict[str, Any]:
    """``StiffnessAtlas.update`` against the number of regions already known."""
    rng = np.random.default_rng(seed)
    atlas = sm.StiffnessAtlas()
    L = atlas.thresholds.length_scale
    rows = []
    for n in counts:
        _fill_atlas(atlas, n, rng)
        calls = max(50, min(500, 20000 // n))
        # No match: every region is compared; a huge `confirm` keeps new regions from opening.
        atlas.confirm = 10**9
        miss = _time_updates(atlas, random_stiffness(rng, L), calls, None)
        # A match with the last region (found after comparing all the others).
        last = atlas.regions[-1]
        hit = _time_updates(atlas, last.stiffness.copy(), calls, last)
        rows.append(
            {
                "regions": n,
                "calls": calls,
                "no_match_us": _percentiles(miss),
                "match_last_us": _percentiles(hit),
            }
        )
        print(
            f"  {n:5d} regions: no match {rows[-1]['no_match_us']['median']:9.1f} µs, "
            f"match last {rows[-1]['match_last_us']['median']:9.1f} µs",
            file=sys.stderr,
        )
    return {
        "rows": rows,
        "fit_no_match_us": scaling_fit(counts, [r["no_match_us"]["median"] for r in rows]),
        "fit_match_last_us": scaling_fit(counts, [r["match_last_us"]["median"] for r in rows]),
    }


# ---------------------------------------------------------------------- episode length


def bench_length(problem: sm.ManipulationProblem, durations: list[float]) -> dict[str, Any]:
    """``simulate()`` ticks/s against the simulated duration (runs to the end)."""
    rows = []
    for duration in durations:
        run = problem.replace(duration=duration)
        gc.collect()
        t0 = time.perf_counter_ns()
        episode = sm.simulate(run, stop_at_goal=False)
        wall = (time.perf_counter_ns() - t0) / 1e9
        moving = episode.status != sm.Status.PROBING.value
        step_s = float(np.sum(episode.tick_time))
        rows.append(
            {
                "duration_s": duration,
                "ticks": len(episode),
                "probe_ticks": int(np.sum(~moving)),
                "wall_s": wall,
                "ticks_per_s": len(episode) / wall,
                "real_time_factor": len(episode) / wall * run.controller.dt,
                "step_share": step_s / wall,
                "step_median_moving_us": (
                    float(np.median(episode.tick_time[moving]) * 1e6) if moving.any() else None
                ),
                "simulator_us_per_tick": (wall - step_s) / len(episode) * 1e6,
            }
        )
        print(
            f"  {duration:5.1f} s: {rows[-1]['ticks_per_s']:,.0f} ticks/s, "
            f"real-time factor {rows[-1]['real_time_factor']:.2f}",
            file=sys.stderr,
        )
    for prev, row in itertools.pairwise(rows):
        row["added_ticks_per_s"] = (row["ticks"] - prev["ticks"]) / (row["wall_s"] - prev["wall_s"])
    # Within the longest run: the step time of the moving ticks, quarter by quarter (flat if
    # nothing accumulates; independent of the machine's load drifting between runs).
    quarters = []
    for part, ticks in zip(
        np.array_split(episode.tick_time, 4), np.array_split(moving, 4), strict=True
    ):
        quarters.append(float(np.median(part[ticks]) * 1e6) if ticks.any() else None)
    return {
        "problem": problem.name,
        "rows": rows,
        "longest_run_step_median_by_quarter_us": quarters,
    }


# ---------------------------------------------------------------------- output


def _f(value: float) -> str:
    return f"{value:,.0f}" if abs(value) >= 100 else f"{value:.1f}"


def markdown(results: dict[str, Any]) -> str:
    lines: list[str] = [
        f"{results['machine']['cpu']}, {results['machine']['cpu_count']} CPUs, commit "
        f"{results['git_commit']}; this process got {100 * results['cpu_share']:.0f} % of a "
        "CPU over the run",
        "",
    ]
    for label, r in results.get("stages", {}).items():
        s = r["step_us"]
        lines += [
            f"`step()` stages, {results['problem']}, {label} (estimator {r['estimator']}): "
            f"{r['ticks']} ticks "
            f"({', '.join(f'{k} {n}' for k, n in r['statuses'].items())}); step median "
            f"{_f(s['median'])}, p95 {_f(s['p95'])}, p99 {_f(s['p99'])} µs unwrapped; timers "
            f"add ~{r['timer_overhead_us_per_tick']:.1f} µs/tick",
            "",
            "| stage | calls/tick | median [µs] | p95 | p99 | mean | share of mean |",
            "|---|--:|--:|--:|--:|--:|--:|",
        ]
        for stage in (*STAGES, "rest"):
            st = r["stages"][stage]
            t = st["per_tick_us"]
            lines.append(
                f"| {STAGE_LABELS[stage]} | {st['calls'] / r['ticks']:.2f} | {_f(t['median'])} "
                f"| {_f(t['p95'])} | {_f(t['p99'])} | {_f(t['mean'])} "
                f"| {100 * st['share_of_mean']:.0f} % |"
            )
        t = r["step_instrumented_us"]
        lines += [
            f"| **total (instrumented)** | | {_f(t['median'])} | {_f(t['p95'])} "
            f"| {_f(t['p99'])} | {_f(t['mean'])} | 100 % |",
            "",
        ]
        atlas = r["stages"]["atlas"]["per_call_us"]
        if atlas:
            lines += [
                f"Atlas, per call (every {r['ticks'] / r['stages']['atlas']['calls']:.0f} ticks): "
                f"median {_f(atlas['median'])} µs, p95 {_f(atlas['p95'])}, max {_f(atlas['max'])}.",
                "",
            ]
    if results.get("profile"):
        lines += [
            f"cProfile of the {SETUPS[0]} replay (profiler overhead included), by own time",
            "",
            "| function | calls/tick | own [µs/tick] | cumulative [µs/tick] |",
            "|---|--:|--:|--:|",
        ]
        for row in results["profile"][:15]:
            lines.append(
                f"| `{row['function']}` | {row['calls_per_tick']:.1f} "
                f"| {row['own_us_per_tick']:.1f} | {row['cumulative_us_per_tick']:.1f} |"
            )
        lines.append("")
    if "env" in results:
        env = results["env"]
        lines += [
            f"Environment size (random line springs; simulate {env['sim_duration_s']:g} s)",
            "",
            "| elements | wrench_and_stiffness [µs] | states [µs] | simulate ticks/s "
            "| simulate µs/tick |",
            "|--:|--:|--:|--:|--:|",
        ]
        for row in env["rows"]:
            lines.append(
                f"| {row['elements']} | {_f(row['wrench_and_stiffness_us']['median'])} "
                f"| {_f(row['states_us']['median'])} | {row['simulate_ticks_per_s']:,.0f} "
                f"| {_f(row['simulate_us_per_tick'])} |"
            )
        for key in ("fit_wrench_and_stiffness_us", "fit_simulate_us_per_tick"):
            fit = env[key]
            lines.append(
                f"\n{key}: {fit['intercept']:.1f} + {fit['slope']:.2f}·N µs, "
                f"exponent of the last step {fit['exponent_last']:.2f}"
            )
        lines.append("")
    if "atlas" in results:
        atlas = results["atlas"]
        lines += [
            "Atlas size (`StiffnessAtlas.update`, median µs)",
            "",
            "| regions | no match | p95 | match last | p95 |",
            "|--:|--:|--:|--:|--:|",
        ]
        for row in atlas["rows"]:
            a, b = row["no_match_us"], row["match_last_us"]
            lines.append(
                f"| {row['regions']} | {_f(a['median'])} | {_f(a['p95'])} | {_f(b['median'])} "
                f"| {_f(b['p95'])} |"
            )
        for key in ("fit_no_match_us", "fit_match_last_us"):
            fit = atlas[key]
            lines.append(
                f"\n{key}: {fit['intercept']:.1f} + {fit['slope']:.3f}·N µs, "
                f"exponent of the last step {fit['exponent_last']:.2f}"
            )
        lines.append("")
    if "length" in results:
        lines += [
            f"Episode length (`simulate({results['length']['problem']})`, to the end)",
            "",
            "| simulated [s] | ticks | wall [s] | ticks/s | real-time factor | added ticks/s "
            "| step share | step median (moving) [µs] | simulator µs/tick |",
            "|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
        ]
        for row in results["length"]["rows"]:
            added = row.get("added_ticks_per_s")
            moving = row["step_median_moving_us"]
            lines.append(
                f"| {row['duration_s']:g} | {row['ticks']} | {row['wall_s']:.2f} "
                f"| {row['ticks_per_s']:,.0f} | {row['real_time_factor']:.2f} "
                f"| {'' if added is None else f'{added:,.0f}'} | {100 * row['step_share']:.0f} % "
                f"| {'' if moving is None else _f(moving)} | {_f(row['simulator_us_per_tick'])} |"
            )
        quarters = results["length"]["longest_run_step_median_by_quarter_us"]
        lines.append(
            "\nLongest run, step median of the moving ticks by quarter [µs]: "
            + ", ".join("-" if q is None else _f(q) for q in quarters)
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", default="triangle_goal_b", help="problem name or .toml path")
    parser.add_argument("--sections", nargs="*", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--warmup", type=int, default=200, help="post-probe ticks not timed")
    parser.add_argument("--env-sizes", nargs="*", type=int, default=[1, 4, 16, 64, 256])
    parser.add_argument(
        "--env-sim-duration", type=float, default=2.0, help="simulated s per environment size"
    )
    parser.add_argument("--region-counts", nargs="*", type=int, default=[1, 10, 100, 1000])
    parser.add_argument("--durations", nargs="*", type=float, default=[1.0, 5.0, 20.0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the random springs/regions")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON file to write")
    args = parser.parse_args(argv)
    if args.warmup < 0:
        parser.error("--warmup must be >= 0")
    for name in ("env_sizes", "region_counts", "durations"):
        values = getattr(args, name)
        if not values or min(values) <= 0 or sorted(values) != values:
            parser.error(f"--{name.replace('_', '-')} must be positive and increasing")

    started = time.perf_counter()
    cpu_started = time.process_time()
    try:
        problem = sm.load_problem(_resolve_problem(args.problem))
    except sm.InvalidProblemError as exc:
        parser.error(str(exc))
    results: dict[str, Any] = {
        "benchmark": "bench_scaling",
        "problem": problem.name,
        "git_commit": git_commit(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": machine_info(),
        "settings": {key: value for key, value in vars(args).items() if key != "out"},
    }
    if "stages" in args.sections or "profile" in args.sections:
        results["stages"] = {}
        for setup in SETUPS:
            run = configure(problem, setup)
            print(f"recording {problem.name}, {setup} ...", file=sys.stderr)
            traj = record_trajectory(run)
            if "stages" in args.sections:
                results["stages"][setup] = bench_stages(run, traj, args.warmup)
            if "profile" in args.sections and setup == SETUPS[0]:
                print("profiling ...", file=sys.stderr)
                results["profile"] = bench_profile(run, traj, args.warmup)
    if "env" in args.sections:
        print("environment size ...", file=sys.stderr)
        results["env"] = bench_environment(
            problem, args.env_sizes, args.env_sim_duration, args.seed
        )
    if "atlas" in args.sections:
        print("atlas size ...", file=sys.stderr)
        results["atlas"] = bench_atlas(args.region_counts, args.seed)
    if "length" in args.sections:
        print("episode length ...", file=sys.stderr)
        results["length"] = bench_length(problem, args.durations)
    results["total_wall_s"] = time.perf_counter() - started
    # CPU time this process got per wall second: well below 1 means other processes shared
    # the cores, and the tails (p95, p99) then hold their time slices.
    results["cpu_share"] = (time.process_time() - cpu_started) / results["total_wall_s"]

    print(markdown(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    print(f"\nwrote {args.out} ({results['total_wall_s']:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
