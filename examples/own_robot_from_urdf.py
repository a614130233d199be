"""Your own robot from a URDF, in your own control loop: measurements in, joint velocities out.

The arm is ``six_dof_arm.urdf`` (next to this file); the "robot" is a few lines of Euler
integration and the "world" a bushing (a 6-DoF spring) that holds the grasped object, standing in
for your robot's driver and F/T sensor. Each tick hands ``SafeManipulator.step`` the measured
joint angles and wrench and applies the joint velocity it returns. The controller knows nothing
about the spring: it identifies its stiffness online and keeps the wrench on it below 25 N.

Run: ``python examples/own_robot_from_urdf.py``
"""

from pathlib import Path

import numpy as np
import pinocchio as pin

import safe_manip as sm
from safe_manip.config import SafetyConfig

HERE = Path(__file__).resolve().parent
DT = 1e-3  # [s]: a 1 kHz loop


def main() -> None:
    # The arm: a Pinocchio model from the URDF, its end-effector frame, a 0.1 m tool.
    tool = pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0]))
    arm = sm.Arm.from_urdf(HERE / "six_dof_arm.urdf", "flange", tool)
    q = np.array([0.0, -0.6, 1.4, 0.0, 0.8, 0.0])  # [rad]
    start = arm.fk(q)

    # The world, unknown to the controller: the object on a bushing, written in the task frame
    # (the object's start pose): stiff across, soft along x.
    spring = sm.Bushing(
        pin.SE3.Identity(), pin.SE3.Identity(), [400.0, 2000.0, 2000.0], [20.0, 20.0, 20.0]
    )
    world = sm.SpringEnvironment([spring])

    def measure_wrench(q: np.ndarray) -> np.ndarray:
        """The F/T reading in world axes: the spring's wrench at the object's pose."""
        pose_task = start.actInv(arm.fk(q))
        w_task = world.wrench(pose_task)
        return np.concatenate([start.rotation @ w_task[:3], start.rotation @ w_task[3:]])

    # The goal: 8 cm along the task frame's x, the soft direction: 32 N on this spring, more
    # than the limit allows, so the controller must stop short of it (near 6 cm).
    goal = start * pin.SE3(np.eye(3), np.array([0.08, 0.0, 0.0]))
    # The declared bounds the guarantee rests on: the limit and the stiffest spring it may meet.
    safety = SafetyConfig(w_max=25.0, stiffness_bound=25000.0)
    config = sm.ControllerConfig(dt=DT, safety=safety)
    controller = sm.SafeManipulator(arm, goal, config)

    peak = 0.0
    for tick in range(3500):
        wrench = measure_wrench(q)  # your sensor
        result = controller.step(q, wrench)  # one control tick
        q = q + result.qdot * DT  # your robot
        ratio = np.linalg.norm(np.r_[wrench[:3], wrench[3:] / config.safety.limit_length]) / 25.0
        peak = max(peak, ratio)
        if tick % 500 == 0:
            moved = np.linalg.norm(arm.fk(q).translation - start.translation)
            print(
                f"t = {tick * DT:4.1f} s  {result.status.value:13s}  moved {1000 * moved:5.1f} mm"
                f"  wrench {ratio:.3f} × limit"
            )
        if result.status is sm.Status.GOAL_REACHED:
            break
    print(f"peak wrench {peak:.3f} × limit (must stay <= 1), final status {result.status.value}")
    assert peak <= 1.01, "the wrench limit was exceeded"


if __name__ == "__main__":
    main()
