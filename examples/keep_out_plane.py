"""Adding a constraint to the tick QP: one class, and one line where the controller is set up.

A constraint part reads the tick's state and returns linear rows ``lower <= A [ξ; s] <= upper``
on the gripper twist ξ (and the wrench-limit slack s); it must keep ξ = 0 feasible. Here: a
keep-out plane the gripper point may not cross, n·(p + v dt) >= d, i.e. −n·v <= (n·p − d)/dt.
The goal of ``triangle_goal_a.toml`` lies beyond the plane; the gripper slides along it instead.

Run: ``python examples/keep_out_plane.py``
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import safe_manip as sm
from safe_manip.loop import ClosedLoop
from safe_manip.planning.parts import N_VARS, Rows, TickState

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


@dataclass(frozen=True)
class KeepOutPlane:
    """The gripper point stays on the side of the plane {p : n·p = d} that ``normal`` points to."""

    normal: tuple[float, float, float]  # world axes
    offset: float  # d [m]
    name: str = "keep_out_plane"

    def rows(self, state: TickState) -> Rows:
        n = np.asarray(self.normal) / np.linalg.norm(self.normal)
        distance = float(n @ state.pose.translation) - self.offset  # [m], >= 0 on the good side
        A = np.zeros((1, N_VARS))
        A[0, :3] = -n  # −n·v
        upper = max(distance, 0.0) / state.config.dt  # behind the plane already: may not go further
        return Rows(A, np.array([-np.inf]), np.array([upper]))


def main() -> None:
    problem = sm.load_problem(PROBLEMS / "triangle_goal_a.toml")
    task = problem.task_frame(problem.make_robot())
    # A plane 10 mm from the start along the task frame's y, which the goal (y = 30 mm) is beyond.
    normal = -task.rotation[:, 1]
    offset = float(normal @ task.translation) - 0.010
    plane = KeepOutPlane(tuple(normal), offset)

    loop = ClosedLoop(problem, constraints=[plane])  # the one line
    recorder = sm.simulation.EpisodeRecorder()
    loop.run([recorder])
    episode = recorder.episode(loop)
    y = episode.pose[:, 1, 3]  # the gripper's y in the task frame [m]
    print(f"max y {1000 * y.max():.2f} mm (plane at 10 mm); goal reached: {episode.reached_goal}")
    print(
        f"final position error {1000 * episode.position_error[-1]:.1f} mm; peak wrench "
        f"{episode.max_wrench_ratio:.3f} × limit"
    )
    assert y.max() <= 0.010 + 1e-6, "the gripper crossed the plane"


if __name__ == "__main__":
    main()
