"""A Franka Panda (7 joints, fingers locked) bending a flexible hinge, and what it learned.

``problems/panda_hinge.toml`` names the arm (``model = "panda"``, its two finger joints locked)
and the paper's flexible hinge. The seventh joint is redundant: the controller plans the gripper's
twist (the safety guarantee is written in it) and moves in the null space towards the start
posture, which cannot change that twist. After the run the estimate is decomposed into
eigenscrews and classified (Algorithm 3). Needs ``pip install 'safe-manip[robots]'``.

Run: ``python examples/panda_hinge.py``
"""

from pathlib import Path

import numpy as np

import safe_manip as sm

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


def main() -> None:
    problem = sm.load_problem(PROBLEMS / "panda_hinge.toml")
    episode = sm.simulate(problem)
    print(
        f"goal reached: {episode.reached_goal} after {episode.t[-1]:.2f} s; peak true wrench "
        f"{episode.max_wrench_ratio:.3f} × limit"
    )
    posture_drift = np.abs(episode.q[-1] - problem.q0).max()
    print(f"joints moved at most {posture_drift:.3f} rad from the start posture")
    estimate = sm.classify(episode.stiffness_estimate[-1], episode.wrench[-1])
    print(f"the last estimate reads as: {estimate.kind} (confidence {estimate.confidence:.2f})")
    assert episode.reached_goal
    assert episode.max_wrench_ratio <= 1.01


if __name__ == "__main__":
    main()
