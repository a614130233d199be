"""A UR5 (from example-robot-data) pressing a membrane: a shipped problem file, run and checked.

``problems/ur5_membrane.toml`` names the arm (``model = "ur5"``, frame ``tool0``, a 0.1 m tool)
and the environment (the paper's membrane). :func:`safe_manip.simulate` runs the closed loop;
the recorded :class:`~safe_manip.Episode` says whether the goal was reached and how close the
true wrench came to its limit. Needs ``pip install 'safe-manip[robots]'``.

Run: ``python examples/ur5_membrane.py``
"""

from pathlib import Path

import safe_manip as sm

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


def main() -> None:
    problem = sm.load_problem(PROBLEMS / "ur5_membrane.toml")
    arm = problem.make_robot()
    print(f"{problem.name}: {arm.n_joints}-joint arm, end effector {arm.frame!r}")
    episode = sm.simulate(problem)
    print(
        f"goal reached: {episode.reached_goal} after {episode.t[-1]:.2f} s; peak true wrench "
        f"{episode.max_wrench_ratio:.3f} × limit; final status {episode.status[-1]}"
    )
    assert episode.reached_goal
    assert episode.max_wrench_ratio <= 1.01


if __name__ == "__main__":
    main()
