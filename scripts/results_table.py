"""Print the README's closed-loop results tables, measured at this commit.

Run from the repository root, with the package importable (installed, or ``PYTHONPATH=.``)::

    python scripts/results_table.py            # both tables, ~1 min on 2 cores
    python scripts/results_table.py --setup defaults

Two setups, each problem of ``problems/`` with the QP and the potential-field planner:

- ``paper``: section VI.A — ideal sensor (``SensorConfig()``), no filter, K from the paper's
  initial probe only (``estimator="probe"``);
- ``defaults``: the problem files as shipped (raw sensor noise, the paper's 200-sample average
  in the controller for the estimator, the online RLS estimate with excitation, change
  detection).

Ratios are of the true wrench in the limit's fixed metric ‖[f; m/L]‖; "K error" is
:func:`safe_manip.estimation.stiffness_error` of the estimate: "while moving" its median over the
ticks that move towards the goal (status normal or limit active, gripper speed above 2 mm/s),
"at end" at the last tick; "α̂ error" is the largest |α̂/α − 1| (Eq. 8, estimate against true K)
over the settled ticks (status normal, limit active or goal reached: not probing, exploring,
recovering or holding); "re-identifications" counts the changes of the environment the
estimator detected (``Status.EXPLORING`` phases).
"""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import safe_manip as sm
from safe_manip.estimation import stiffness_error
from safe_manip.spatial import stiffness_alpha

PROBLEMS = (
    "triangle_goal_a",
    "triangle_goal_b",
    "line_spring",
    "flexible_hinge",
    "membrane",
    "regions",
    "ur5_membrane",
    "panda_hinge",
)
HEADER = (
    "| problem | planner | outcome | final position error [mm] | final orientation error [rad] "
    "| max ‖[f; m/L]‖/w_max | max ‖f‖/w_max | K error while moving | K error at end | α̂ error "
    "| re-identifications | ticks |\n"
    "|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|"
)


def _problem(name: str, setup: str, planner: str) -> sm.ManipulationProblem:
    problem = sm.load_problem(Path("problems") / f"{name}.toml")
    controller = problem.controller.replace(planning={"planner": planner})
    if setup == "paper":
        controller = controller.replace(estimator={"kind": "probe", "filter_window": 1})
        return dataclasses.replace(problem, controller=controller, sensor=sm.SensorConfig())
    return dataclasses.replace(problem, controller=controller)


def _row(job: tuple[str, str, str]) -> str:
    name, setup, planner = job
    episode = sm.simulate(_problem(name, setup, planner))
    errors = np.array(
        [
            stiffness_error(K_hat, K)
            for K_hat, K in zip(episode.stiffness_estimate, episode.stiffness_true, strict=True)
        ]
    )
    error = errors[-1]
    nominal = np.isin(episode.status, [sm.Status.NORMAL.value, sm.Status.LIMIT_ACTIVE.value])
    speed = np.linalg.norm(episode.twist[:, :3], axis=1)
    moving = nominal & (speed > 2e-3)
    moving_error = f"{100 * np.median(errors[moving]):.0f} %" if moving.any() else "—"
    settled = nominal | (episode.status == sm.Status.GOAL_REACHED.value)
    alpha_error = "—"
    if settled.any():
        ratios = [
            stiffness_alpha(K_hat) / stiffness_alpha(K)
            for K_hat, K in zip(
                episode.stiffness_estimate[settled], episode.stiffness_true[settled], strict=True
            )
        ]
        alpha_error = f"{100 * float(np.max(np.abs(np.array(ratios) - 1.0))):.0f} %"
    exploring = (episode.status == sm.Status.EXPLORING.value).astype(int)
    phases = int(np.count_nonzero(np.diff(exploring) == 1)) + int(exploring[0])
    outcome = "reached" if episode.reached_goal else "stopped short"
    return (
        f"| {name} | {planner} | {outcome} | {1e3 * episode.position_error[-1]:.2f} "
        f"| {episode.orientation_error[-1]:.4f} | {episode.max_wrench_ratio:.3f} "
        f"| {float(np.max(episode.force_ratio)):.3f} | {moving_error} | {100 * error:.0f} % "
        f"| {alpha_error} | {phases} "
        f"| {len(episode)} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--setup", choices=("paper", "defaults", "both"), default="both")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    setups = ("paper", "defaults") if args.setup == "both" else (args.setup,)
    for setup in setups:
        jobs = [(name, setup, planner) for name in PROBLEMS for planner in ("qp", "potential")]
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(pool.map(_row, jobs))
        print(f"\n**{setup}**\n\n{HEADER}")
        print("\n".join(rows))


if __name__ == "__main__":
    main()
