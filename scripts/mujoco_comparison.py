"""Goal B in the quasi-static loop and in MuJoCo: position error and true wrench ratio vs time.

Writes ``docs/figures/mujoco_goal_b.png`` and ``docs/figures/mujoco_goal_b.json`` (the numbers
the README quotes). Needs ``pip install 'safe-manip[mujoco]'``; about a minute.

    python scripts/mujoco_comparison.py
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import safe_manip as sm

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    problem = sm.load_problem(ROOT / "problems" / "triangle_goal_b.toml")
    late = problem.replace(controller=problem.controller.replace(safety={"command_latency": 3}))
    runs = {
        "simulate() (quasi-static)": sm.simulate(problem),
        "MuJoCo (0.5 kg gripper, servos)": sm.simulate(problem, engine="mujoco"),
        "MuJoCo, command latency 3 ticks": sm.simulate(late, engine="mujoco"),
    }
    fig, (ax_e, ax_w) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True, constrained_layout=True)
    numbers = {}
    for label, episode in runs.items():
        ax_e.plot(episode.t, 1e3 * episode.position_error, label=label)
        ax_w.plot(episode.t, episode.wrench_ratio, label=label)
        last = episode.wrench_ratio[episode.t >= episode.t[-1] - 1.0]
        numbers[label] = {
            "reached_goal": episode.reached_goal,
            "max_wrench_ratio": episode.max_wrench_ratio,
            "final_position_error_mm": float(1e3 * episode.position_error[-1]),
            "last_second_peak_to_peak": float(np.ptp(last)),
        }
    ax_w.axhline(1.0, color="k", lw=0.8, ls="--", label="limit w_max")
    ax_e.set_ylabel("position error [mm]")
    ax_w.set_ylabel("true ‖[f; m/L]‖ / w_max")
    ax_w.set_xlabel("time [s]")
    ax_e.set_title("Triangle, goal B: quasi-static loop vs MuJoCo arm dynamics")
    for ax in (ax_e, ax_w):
        ax.grid(True, alpha=0.3)
    ax_e.legend(fontsize=8)
    out = ROOT / "docs" / "figures"
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "mujoco_goal_b.png", dpi=110)
    (out / "mujoco_goal_b.json").write_text(json.dumps(numbers, indent=2) + "\n")
    print(json.dumps(numbers, indent=2))


if __name__ == "__main__":
    main()
