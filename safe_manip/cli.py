"""The ``safe-manip`` command."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from .engine import ENGINES
from .exceptions import SafeManipError
from .problems import ManipulationProblem, load_problem
from .simulation import Episode, simulate


def _format_summary(episode: Episode, problem: ManipulationProblem) -> str:
    s = episode.summary()
    outcome = "reached the goal" if s["reached_goal"] else "stopped short of the goal"
    lines = [
        f"{s['name']} [{s['planner']}/{s['solver']}]: {outcome}",
        f"  final error       {1e3 * s['final_position_error_m']:.3f} mm, "
        f"{s['final_orientation_error_rad']:.4f} rad",
        f"  max ‖Γ₆w‖/w_max   {s['max_wrench_ratio']:.4f}  (force only "
        f"{s['max_force_ratio']:.4f}; limit {problem.controller.safety.w_max:g} N)",
        f"  max element force {s['max_element_force_N']:.2f} N",
        f"  K estimate error  {100 * s['final_stiffness_error']:.1f} % (α-weighted, at the end)",
        f"  ticks             {s['ticks']} ({s['duration_s']:.3f} s simulated)",
        f"  step() time       median {s['tick_time_median_us']:.0f} µs, "
        f"p95 {s['tick_time_p95_us']:.0f} µs",
    ]
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    from .plotting import plot_position_error, plot_stiffness_error, plot_wrench_ratio

    out = Path(args.out)
    episodes = []
    summaries = []
    for path in args.problems:
        problem = load_problem(path)
        episode = simulate(
            problem,
            planner=args.planner,
            solver=args.solver,
            estimator=args.estimator,
            excitation=args.excitation,
            seed=args.seed,
            progress=not args.quiet and sys.stderr.isatty(),
            engine=args.engine,
        )
        print(_format_summary(episode, problem))
        suffix = "" if args.engine == "quasi_static" else f"_{args.engine}"
        episode.save(out / f"{problem.name}_{episode.planner}{suffix}.npz")
        episodes.append(episode)
        summaries.append(episode.summary())
    stem = "_".join(e.name for e in episodes) + f"_{episodes[0].planner}"
    fig5 = plot_position_error(episodes, out / f"fig5_position_error_{stem}.png")
    fig6 = plot_wrench_ratio(episodes, out / f"fig6_wrench_{stem}.png")
    fig_k = plot_stiffness_error(episodes, out / f"stiffness_error_{stem}.png")
    (out / f"summary_{stem}.json").write_text(json.dumps(summaries, indent=2))
    print(f"figures: {fig5}, {fig6}, {fig_k}")
    return 0


def _show(args: argparse.Namespace) -> int:
    problem = load_problem(args.problem)
    robot = problem.make_robot()
    print(f"{problem.name}: {problem.description}".strip())
    print(f"  arm: {robot.n_joints} joints, end effector {robot.frame!r}")
    print(f"  elements: {', '.join(type(e).__name__ for e in problem.environment.elements)}")
    rest = pin.SE3.Identity()
    with np.printoptions(precision=3, suppress=True, linewidth=120):
        print(f"  wrench at start [N, N·m]: {problem.environment.wrench(rest)}")
        print("  true stiffness K at start (task frame, δw = −K δξ):")
        print(problem.environment.stiffness(rest))
        print(
            f"  goal (task frame): p = {problem.goal.translation}, "
            f"θ = {np.linalg.norm(pin.log3(problem.goal.rotation)):.4f} rad"
        )
        print(f"  start tool pose in world: p = {problem.task_frame(robot).translation}")
    return 0


def _classify(args: argparse.Namespace) -> int:
    from .constraints import ConstraintEstimate, classify
    from .eigenscrew import AxisThresholds, eigenscrews
    from .spatial import apply_twist, pose_error

    def clean(x: np.ndarray) -> np.ndarray:  # round-off to 0, no "-0."
        return np.where(np.isfinite(x), np.round(x, 9), x) + 0.0

    def row(values: np.ndarray, fmt: str) -> str:
        return "(" + ", ".join(fmt.format(v) for v in clean(values)) + ")"

    def constraint(estimate: ConstraintEstimate) -> str:
        axis = "" if estimate.axis is None else f", axis {clean(estimate.axis)}"
        point = "" if estimate.point is None else f", point {clean(estimate.point)} m"
        return f"{estimate.kind} (confidence {estimate.confidence:.2f}){axis}{point}"

    problem = load_problem(args.problem)
    thresholds = AxisThresholds(length_scale=args.length_scale)
    rest = pin.SE3.Identity()
    wrench, K = problem.environment.wrench_and_stiffness(rest)
    paper = eigenscrews(K)
    estimate = classify(K, wrench, thresholds=thresholds)
    inv = estimate.screws
    print(f"{problem.name}: true stiffness K at the start pose (task axes, gripper point, SI)")
    with np.printoptions(precision=3, suppress=True, linewidth=120):
        print("eigenscrews as in the paper (Eqs. 16-18; translational axes first, stiffest first):")
        print("  eigenvectors (columns) [f; m]:")
        for vector_row in clean(paper.vectors):
            print("    " + "  ".join(f"{v:7.3f}" for v in vector_row))
        print(f"  eigenvalues [N/m x3 | N·m/rad x3]: {row(paper.values, '{:.4g}')}")
        print(f"  pitches h = f·m/|f|² [m]:          {row(paper.pitches, '{:.4f}')}")
        if paper.asymmetry > 1e-9:
            print(f"  (symmetric part; asymmetry ‖K − Kᵀ‖/2‖K‖ = {paper.asymmetry:.2e})")
        print(
            f"frame-invariant eigenscrews: about the centre of stiffness c = {clean(inv.center)} m,"
            f" rotations weighted by L = {inv.length_scale:g} m"
        )
        print(f"  {'#':>2} {'λ [N/m]':>10} {'λ/k_ref':>8} {'h [m]':>8}  {'class':18} axis")
        ratios = clean(inv.values / max(inv.translational_stiffness, 1e-300))
        pitches = clean(inv.pitches)
        for i, (cls, line) in enumerate(zip(estimate.axis_classes, inv.lines, strict=True)):
            print(
                f"  {i + 1:>2} {inv.values[i]:10.2f} {ratios[i]:8.3f} {pitches[i]:8.4f}  "
                f"{cls.label:18} direction {clean(line.direction)}, "
                f"through {clean(line.point)} m"
            )
        print(f"recognised constraint: {constraint(estimate)}")
        units = {"lever_arm": "m", "bending_stiffness": "N·m/rad", "tilt_stiffness": "N·m/rad"}
        for name, value in estimate.parameters.items():
            print(f"  {name:24} {value:.4g} {units.get(name, 'N/m')}")
        for kind, confidence in estimate.alternatives:
            print(f"  also matched: {kind} (confidence {confidence:.2f})")
        if args.path > 0:
            print(f"along the straight path to the goal ({args.path} poses, s = 0 … 1):")
            error = pose_error(rest, problem.goal)
            for s in np.linspace(0.0, 1.0, args.path):
                pose = apply_twist(rest, s * error)
                w, K_s = problem.environment.wrench_and_stiffness(pose)
                print(f"  s = {s:.3f}: {constraint(classify(K_s, w, thresholds=thresholds))}")
    return 0


def _campaign(args: argparse.Namespace) -> int:
    from .validation import run_campaign
    from .validation.campaign import DYNAMIC_FAULTS, FAULTS

    started = time.perf_counter()
    # A line per 5 % when stderr is a log file rather than a terminal.
    every = max(1, args.trials // 20)

    def progress(done: int, total: int, record: dict[str, object]) -> None:
        if args.quiet:
            return
        elapsed = time.perf_counter() - started
        eta = elapsed * (total - done) / done
        line = f"{done}/{total} trials, {elapsed:.0f} s, ~{eta:.0f} s left"
        if sys.stderr.isatty():
            sys.stderr.write(f"\r{line}" + ("\n" if done == total else ""))
        elif done % every == 0 or done == total:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    report = run_campaign(
        args.trials,
        args.seed,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=progress,
        engine=args.engine,
        solver=args.solver,
        faults=FAULTS if args.engine == "quasi_static" else FAULTS + DYNAMIC_FAULTS,
    )
    print(report.format())
    path = report.save(args.out)
    print(f"report: {path}")
    return 1 if report.summary()["violations"] else 0


def _view(args: argparse.Namespace) -> int:
    from .viz import DEFAULT_MAX_FRAMES, view  # the viewer is optional: import it only here

    max_frames = DEFAULT_MAX_FRAMES if args.max_frames is None else args.max_frames
    if args.html is not None:  # write the page and exit
        path = view(
            args.episode, args.problem, html=args.html, open_browser=False, max_frames=max_frames
        )
        print(f"replay: {path} ({path.stat().st_size / 1e6:.2f} MB, self-contained)")
        return 0
    path = view(args.episode, args.problem, open_browser=not args.no_open, max_frames=max_frames)
    print(f"replay: {path}" + ("" if args.no_open else " (opened in the web browser)"))
    return 0


_ENGINE_HELP = (
    "physics between ticks: quasi_static (the paper's, default) or mujoco (arm dynamics, "
    "servos, wrist F/T sensor; pip install 'safe-manip[mujoco]')"
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="safe-manip", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate problems in closed loop, print and plot")
    run.add_argument("problems", nargs="+", help="problem TOML files")
    run.add_argument("--planner", choices=["qp", "potential"], default=None)
    run.add_argument("--solver", default=None, help="qpsolvers backend (default: the problem's)")
    run.add_argument("--estimator", choices=["rls", "probe"], default=None)
    run.add_argument("--excitation", choices=["multisine", "prbs", "axis", "none"], default=None)
    run.add_argument("--out", default="out", help="directory for episodes and figures")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--engine", choices=sorted(ENGINES), default="quasi_static", help=_ENGINE_HELP)
    run.set_defaults(func=_run)
    show = sub.add_parser("show", help="print a problem's environment and its stiffness")
    show.add_argument("problem")
    show.set_defaults(func=_show)
    cls = sub.add_parser(
        "classify",
        help="eigenscrews of a problem's true stiffness at the start and the recognised constraint",
    )
    cls.add_argument("problem")
    cls.add_argument(
        "--length-scale",
        type=float,
        default=0.05,
        help="characteristic length L [m] that weighs rotations (default 0.05)",
    )
    cls.add_argument(
        "--path",
        type=int,
        default=0,
        metavar="N",
        help="also classify N poses along the straight path to the goal",
    )
    cls.set_defaults(func=_classify)
    camp = sub.add_parser(
        "campaign",
        help="randomised safety campaign: random problems and faults, every tick checked",
    )
    camp.add_argument("--trials", type=int, default=50, help="number of random trials")
    camp.add_argument("--seed", type=int, default=0, help="campaign seed")
    camp.add_argument(
        "--workers", type=int, default=None, help="local worker processes (default: all cores)"
    )
    camp.add_argument(
        "--scheduler", default=None, metavar="ADDRESS", help="run on this Dask scheduler instead"
    )
    camp.add_argument("--out", default="campaign.json", help="JSON report (written atomically)")
    camp.add_argument("--quiet", action="store_true", help="no progress on stderr")
    camp.add_argument(
        "--engine",
        choices=sorted(ENGINES),
        default="quasi_static",
        help=_ENGINE_HELP + "; with mujoco the trials also draw the dynamic faults "
        "(command latency, gripper inertia, moving anchor)",
    )
    camp.add_argument(
        "--solver",
        default=None,
        help="the tick's QP backend in every trial (planning.solver, e.g. daqp; default: the "
        "trials' own, osqp)",
    )
    camp.set_defaults(func=_campaign)
    viewer = sub.add_parser(
        "view",
        help="3D replay of an episode in the web browser (a self-contained HTML page)",
        description="Replay an episode (.npz written by `safe-manip run`) in 3D: the arm, the "
        "object, the elements coloured by force, the wrench against its limit, the goal, the "
        "path and its stiffness regions, with a time slider and a status panel.",
    )
    viewer.add_argument("episode", help="episode .npz file")
    viewer.add_argument(
        "--problem",
        default=None,
        metavar="FILE",
        help="the problem .toml it was recorded on (default: <episode name>.toml next to the "
        "episode, in ./problems or in the shipped problems)",
    )
    viewer.add_argument(
        "--html", default=None, metavar="FILE", help="write the page to FILE and exit (no browser)"
    )
    viewer.add_argument(
        "--no-open", action="store_true", help="write the page to a temporary file, do not open it"
    )
    viewer.add_argument(
        "--max-frames",
        type=int,
        default=None,
        metavar="N",
        help="ticks kept in the page, evenly spaced (default 400)",
    )
    viewer.set_defaults(func=_view)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except SafeManipError as exc:
        print(f"safe-manip: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
