"""F/T compensation: the environment's wrench from what a wrist sensor measures.

A 6-axis sensor between the flange and the gripper measures the wrench the flange exerts on the
gripper, not the environment's. Newton–Euler for the gripper (spatial inertia I, body velocity
v, spatial acceleration a, all in the sensor frame; gravity as the spatial acceleration a_g):

.. math::

    w_{sensor} + w_{env} = I (a - a_g) + v \\times^* I v
    \\quad\\Rightarrow\\quad
    w_{env} = I (a - a_g) + v \\times^* I v - w_{sensor}.

``"gravity"`` compensation keeps only the weight, w_env = −I a_g − w_sensor, so that on a
spring of stiffness K the gripper's inertia makes the reading look like K − mω² at frequency ω
(issue #14). ``"inertia"`` compensation uses the full formula with v and a from Pinocchio's
forward kinematics of the joint motion the robot measures (q, q̇, q̈): the controller then sees
the environment's stiffness. :class:`GripperCompensation` runs *before*
:meth:`~safe_manip.SafeManipulator.step`; the controller itself is unchanged.

The result is in the controller's convention (DESIGN.md §3): [f; m] about the tool frame's
origin, world axes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from ._validation import as_vector
from .arm import Arm
from .config import COMPENSATIONS
from .exceptions import InvalidArgumentError

__all__ = ["GripperCompensation", "gripper_inertia"]


def gripper_inertia(mass: float, com: Any, principal: Any) -> pin.Inertia:
    """The gripper's spatial inertia in the flange frame (principal axes = flange axes)."""
    return pin.Inertia(
        float(mass),
        as_vector(com, "gripper_com", 3),
        np.diag(as_vector(principal, "gripper_inertia", 3)),
    )


class GripperCompensation:
    """Remove the gripper's weight (and inertial wrench) from a wrist F/T reading.

    Args:
        arm: the arm; the sensor sits at its end-effector frame (the flange), the controller's
            point is its tool frame's origin.
        inertia: the gripper's spatial inertia in the flange frame (:func:`gripper_inertia`).
        mode: ``"inertia"`` (weight and inertial wrench) or ``"gravity"`` (weight only).

    Raises:
        InvalidArgumentError: for an unknown ``mode``.
    """

    def __init__(self, arm: Arm, inertia: pin.Inertia, mode: str = "inertia") -> None:
        if mode not in COMPENSATIONS:
            raise InvalidArgumentError("mode", f"must be one of {COMPENSATIONS}, got {mode!r}")
        self.arm = arm
        self.inertia = pin.Inertia(inertia)
        self.mode = mode
        self._model = arm.model
        self._data = arm.model.createData()
        self._gravity = np.array(arm.model.gravity.linear, dtype=float)  # [m/s²], world

    def environment_wrench(
        self, q: Any, qdot: Any, qddot: Any, sensor_wrench: np.ndarray
    ) -> np.ndarray:
        """w_e (6,) [N, N·m] about the tool point, world axes.

        Args:
            q, qdot, qddot: measured joint angles [rad], velocities [rad/s], accelerations
                [rad/s²] (n,).
            sensor_wrench: (6,) [f; m] the flange exerts on the gripper, in the flange frame,
                moment about the flange origin (what the sensor measures).
        """
        model, data = self._model, self._data
        fid = self.arm.frame_id
        if self.mode == "inertia":
            pin.forwardKinematics(model, data, q, qdot, qddot)
        else:
            pin.forwardKinematics(model, data, q)
        flange = pin.updateFramePlacement(model, data, fid)
        rotation = flange.rotation
        a_g = pin.Motion(rotation.T @ self._gravity, np.zeros(3))
        inertia = self.inertia
        if self.mode == "inertia":
            v = pin.getFrameVelocity(model, data, fid, pin.ReferenceFrame.LOCAL)
            a = pin.getFrameAcceleration(model, data, fid, pin.ReferenceFrame.LOCAL)
            net = inertia * (a - a_g) + v.cross(inertia * v)
        else:
            net = inertia * (pin.Motion.Zero() - a_g)
        w_env_flange = net - pin.Force(np.asarray(sensor_wrench, dtype=float))
        # Flange frame → world axes about the tool point.
        tool = pin.updateFramePlacement(model, data, self.arm.tool_frame_id)
        at_tool = pin.SE3(np.eye(3), tool.translation).actInv(flange.act(w_env_flange))
        return np.asarray(at_tool.vector, dtype=float)
