"""Regenerate the recorded-tick dataset ``data/ticks/<problem>.npz`` from the shipped problems.

Run from the repository root, with the package importable (installed, or ``PYTHONPATH=.``)::

    python scripts/record_ticks.py                 # every problems/*.toml -> data/ticks/
    python scripts/record_ticks.py --check         # regenerate in memory, compare with the files
    python scripts/record_ticks.py --per-problem 300 --out /tmp/ticks

For each problem, one closed-loop run ``simulate(problem, record_qp=True)`` (default controller:
QP planner, persistent OSQP workspace, sensor seed 0) records every tick's QP. At most
``--per-problem`` of them are kept, each group evenly spaced in time, in this order of priority:

1. *hard* ticks, on which OSQP through qpsolvers (``solve_reference(tick, "osqp")``, a cold
   start, so deterministic) does not return a verified optimum: up to a quarter of the budget;
2. ticks *at the wrench limit*, whose measured wrench is within ``LIMIT_BAND`` of the planning
   limit (h(w_e) <= LIMIT_BAND·w_lim, which includes ticks above it): up to half of what is left;
3. the other ticks: the rest.

A group with fewer ticks than its share leaves the remainder to the next. The dataset therefore
over-represents hard and at-limit ticks; the metadata says how many of each the full run had.
The files are written with :func:`safe_manip.recording.save_ticks` (physical, unscaled TickQPs;
provenance in the metadata), deterministically: the same code gives the same bytes.

The dataset is produced by this script only; never edit the files by hand.
"""

from __future__ import annotations

import argparse
import filecmp
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

import safe_manip as sm
from safe_manip.planning import SolveStatus, solve_reference
from safe_manip.recording import load_ticks, save_ticks

REPO = Path(__file__).resolve().parent.parent
PROBLEMS = REPO / "problems"
DEFAULT_OUT = REPO / "data" / "ticks"
#: Ticks kept per problem.
PER_PROBLEM = 200
#: A tick is "at the limit" when h(w_e) = w_lim − ‖Γ₆ w_e‖ <= LIMIT_BAND · w_lim.
LIMIT_BAND = 0.01
SEED = 0


def evenly(indices: np.ndarray, k: int) -> np.ndarray:
    """``k`` of ``indices`` (sorted), evenly spaced, first and last included (all if fewer)."""
    n = len(indices)
    if k >= n:
        return indices
    if k <= 0:
        return indices[:0]
    if k == 1:
        return indices[n // 2 : n // 2 + 1]
    # floor(x + 1/2) of a sequence with step >= 1 is strictly increasing: no duplicates.
    picks = np.floor(np.linspace(0, n - 1, k) + 0.5).astype(int)
    return indices[picks]


def is_hard(tick: sm.planning.TickQP) -> bool:
    """OSQP through qpsolvers (cold start) gives no verified optimum for ``tick``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # qpsolvers: "OSQP exited with status ..."
        return solve_reference(tick, "osqp").status is not SolveStatus.OPTIMAL


def select(ticks: list[sm.planning.TickQP], budget: int) -> tuple[np.ndarray, dict[str, int]]:
    """Indices of the ticks to keep (sorted) and the size of each group in the full run."""
    hard = np.array([is_hard(t) for t in ticks], dtype=bool)
    at_limit = np.array([t.limit_value <= LIMIT_BAND * t.wrench_limit for t in ticks], dtype=bool)
    hard_idx = np.flatnonzero(hard)
    limit_idx = np.flatnonzero(at_limit & ~hard)
    other_idx = np.flatnonzero(~at_limit & ~hard)
    n_hard = min(len(hard_idx), budget // 4)
    left = budget - n_hard
    n_limit = min(len(limit_idx), max(left // 2, left - len(other_idx)))
    n_other = min(len(other_idx), left - n_limit)
    keep = np.sort(
        np.concatenate(
            [evenly(hard_idx, n_hard), evenly(limit_idx, n_limit), evenly(other_idx, n_other)]
        )
    )
    counts = {"hard": int(hard.sum()), "at_limit": int(at_limit.sum())}
    return keep, counts


def record(problem_file: Path, out_dir: Path, budget: int) -> tuple[Path, str]:
    """Run one problem, write its tick file; returns the path and a one-line summary."""
    problem = sm.load_problem(problem_file)
    episode = sm.simulate(problem, record_qp=True, seed=SEED)
    ticks = list(episode.qp)
    if not ticks:
        raise SystemExit(f"{problem_file}: the run recorded no QP tick")
    keep, counts = select(ticks, budget)
    metadata = {
        "problem": problem.name,
        "problem_file": problem_file.relative_to(REPO).as_posix()
        if problem_file.is_relative_to(REPO)
        else str(problem_file),
        "generator": "scripts/record_ticks.py",
        "safe_manip_version": sm.__version__,
        "controller": {
            "planner": problem.controller.planning.planner,
            "solver": problem.controller.planning.solver,
            "fast_path": problem.controller.planning.fast_path,
            "dt": problem.controller.dt,
            "w_max": problem.controller.safety.w_max,
        },
        "seed": SEED,
        "episode_ticks": len(episode),
        "qp_ticks": len(ticks),
        "qp_ticks_at_limit": counts["at_limit"],
        "qp_ticks_hard": counts["hard"],
        "limit_band": LIMIT_BAND,
        "selection": (
            f"at most {budget} of the episode's QP ticks, each group evenly spaced: up to "
            f"{budget // 4} hard ticks (solve_reference(tick, 'osqp') not OPTIMAL), then up to "
            f"half of the rest at the limit (h(w_e) <= {LIMIT_BAND} w_lim), then the others"
        ),
        # Position of each saved tick in Episode.qp (the run's QP ticks, probing excluded).
        "qp_index": [int(i) for i in keep],
    }
    path = save_ticks([ticks[i] for i in keep], out_dir / f"{problem.name}.npz", metadata=metadata)
    saved = load_ticks(path)  # read back: the file must validate
    kept_limit = sum(t.limit_value <= LIMIT_BAND * t.wrench_limit for t in saved)
    kept_hard = sum(is_hard(t) for t in saved)
    summary = (
        f"{problem.name}: {len(episode)} ticks, {len(ticks)} QP ticks ({counts['at_limit']} at "
        f"the limit, {counts['hard']} hard) -> kept {len(keep)} ({kept_limit} at the limit, "
        f"{kept_hard} hard), {path.stat().st_size / 1e3:.0f} kB"
    )
    return path, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output directory")
    parser.add_argument(
        "--per-problem", type=int, default=PER_PROBLEM, help="ticks kept per problem"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="regenerate into a temporary directory and compare with --out (exit 1 if different)",
    )
    args = parser.parse_args(argv)
    if args.per_problem < 1:
        parser.error("--per-problem must be >= 1")
    problem_files = sorted(PROBLEMS.glob("*.toml"))
    if not problem_files:
        raise SystemExit(f"no problems found in {PROBLEMS}")

    with tempfile.TemporaryDirectory() as scratch:
        target = Path(scratch) if args.check else args.out
        written = []
        for problem_file in problem_files:
            path, summary = record(problem_file, target, args.per_problem)
            written.append(path)
            print(summary, file=sys.stderr)
        if args.check:
            differ = [
                p.name
                for p in written
                if not (args.out / p.name).exists()
                or not filecmp.cmp(p, args.out / p.name, shallow=False)
            ]
            if differ:
                print(f"out of date in {args.out}: {differ}", file=sys.stderr)
                return 1
            print(f"{args.out}: up to date", file=sys.stderr)
    stale = sorted({p.name for p in args.out.glob("*.npz")} - {p.name for p in written})
    if stale:
        print(f"note: {args.out} also holds {stale}, from no shipped problem", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
