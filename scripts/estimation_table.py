"""Print the estimation targets of issue 15 item 3 for one or more estimators, measured here.

Run from the repository root with the package importable (``PYTHONPATH=.``)::

    python scripts/estimation_table.py                       # tracking and rls, every problem
    python scripts/estimation_table.py --kinds rls --problems membrane triangle_goal_b

Each problem file runs as shipped except ``estimator.kind``. Columns: "while moving" is the
median of :func:`safe_manip.estimation.stiffness_error` over the ticks that move towards the
goal (status normal or limit active, gripper speed above 2 mm/s), "at end" its value at the
last tick, "held at limit" its median over goal B's last second (holding at the wrench limit),
"α̂ error" the largest |α̂/α − 1| over the settled ticks (normal, limit active, goal reached),
"regions" the atlas' labels at the end, "coverage" the fraction of settled ticks whose true
per-axis error lies within the estimator's band (:attr:`uncertainty_band`, — if it has none).
"""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

import safe_manip as sm
from safe_manip.estimation import stiffness_error
from safe_manip.loop import ClosedLoop, TickRecord
from safe_manip.simulation import EpisodeRecorder
from safe_manip.spatial import stiffness_alpha
from safe_manip.tracking import axis_errors

PROBLEMS = (
    "triangle_goal_a",
    "triangle_goal_b",
    "membrane",
    "regions",
    "line_spring",
    "flexible_hinge",
    "ur5_membrane",
    "panda_hinge",
)
SETTLED = (sm.Status.NORMAL.value, sm.Status.LIMIT_ACTIVE.value, sm.Status.GOAL_REACHED.value)


class BandRecorder:
    """Observer: the estimator's per-axis band and the true per-axis error, every tick."""

    def __init__(self) -> None:
        self.bands: list[np.ndarray] = []
        self.errors: list[np.ndarray] = []

    def observe(self, loop: ClosedLoop, record: TickRecord) -> bool:
        estimator = loop.manipulator.estimator
        band = getattr(estimator, "uncertainty_band", None)
        self.bands.append(np.full(6, np.nan) if band is None else np.array(band, dtype=float))
        K_hat = estimator.stiffness if record.result is None else record.result.stiffness
        self.errors.append(axis_errors(K_hat, record.stiffness_true))
        return False


def run(name: str, kind: str, seed: int = 0) -> dict[str, Any]:
    """Closed-loop run of ``problems/<name>.toml`` with ``estimator.kind = kind``: the targets."""
    problem = sm.load_problem(Path("problems") / f"{name}.toml")
    config = problem.controller.replace(estimator={"kind": kind})
    problem = dataclasses.replace(problem, controller=config)
    loop = ClosedLoop(problem, seed=seed)
    recorder, bands = EpisodeRecorder(), BandRecorder()
    loop.run([recorder, bands], stop_at_goal=True)
    episode = recorder.episode(loop)
    K_hat, K = episode.stiffness_estimate, episode.stiffness_true
    errors = np.array([stiffness_error(a, b) for a, b in zip(K_hat, K, strict=True)])
    status = np.asarray(episode.status)
    nominal = np.isin(status, SETTLED[:2])
    moving = nominal & (np.linalg.norm(episode.twist[:, :3], axis=1) > 2e-3)
    settled = np.isin(status, SETTLED)
    alpha = np.array(
        [stiffness_alpha(a) / stiffness_alpha(b) - 1.0 for a, b in zip(K_hat, K, strict=True)]
    )
    band, axis = np.array(bands.bands), np.array(bands.errors)
    covered = np.all(axis <= band, axis=1)[settled] if np.isfinite(band).all() else None
    last = episode.t >= episode.t[-1] - 1.0
    return {
        "problem": name,
        "kind": kind,
        "reached": bool(episode.reached_goal),
        "moving": float(np.median(errors[moving])) if moving.any() else float("nan"),
        "end": float(errors[-1]),
        "held": float(np.median(errors[last & settled])) if name == "triangle_goal_b" else None,
        "alpha": float(np.max(np.abs(alpha[settled]))) if settled.any() else float("nan"),
        "regions": list(episode.atlas.labels),
        "coverage": None if covered is None else float(np.mean(covered)),
        "max_ratio": float(episode.max_wrench_ratio),
        "ticks": len(episode),
    }


def _pct(value: float | None) -> str:
    return "—" if value is None or not np.isfinite(value) else f"{100 * value:.0f} %"


def row(result: dict[str, Any]) -> str:
    """One markdown row of :data:`HEADER`."""
    r = result
    return (
        f"| {r['problem']} | {r['kind']} | {'reached' if r['reached'] else 'stopped short'} "
        f"| {_pct(r['moving'])} | {_pct(r['end'])} | {_pct(r['held'])} | {_pct(r['alpha'])} "
        f"| {', '.join(r['regions']) or '—'} | {_pct(r['coverage'])} | {r['max_ratio']:.3f} "
        f"| {r['ticks']} |"
    )


HEADER = (
    "| problem | estimator | outcome | K error while moving | K error at end "
    "| held at limit | max α̂ error | atlas regions | band coverage | max ‖[f; m/L]‖/w_max "
    "| ticks |\n|---|---|---|--:|--:|--:|--:|---|--:|--:|--:|"
)


def _job(job: tuple[str, str]) -> dict[str, Any]:
    return run(*job)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinds", nargs="+", default=["tracking", "rls"])
    parser.add_argument("--problems", nargs="+", default=list(PROBLEMS))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    jobs = [(name, kind) for name in args.problems for kind in args.kinds]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(_job, jobs))
    print(HEADER)
    print("\n".join(row(r) for r in results))


if __name__ == "__main__":
    main()
