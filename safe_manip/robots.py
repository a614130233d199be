"""The arms a problem can name: the PUMA 560, robots of ``example-robot-data``, any URDF.

:class:`RobotSpec` is what a problem file's ``[robot]`` table says about the arm (its model, end
effector frame and locked joints); :meth:`RobotSpec.build` makes the :class:`~safe_manip.arm.Arm`.
``example-robot-data`` ships URDFs offline (``pip install 'safe-manip[robots]'``; its Python
loader is the separate ``example-robot-data-loaders`` package). Only kinematics and limits are
read from it: no meshes, no viewer.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field
from typing import Any

import pinocchio as pin

from .arm import Arm
from .exceptions import InvalidArgumentError
from .robot import Puma560

__all__ = ["KNOWN_ROBOTS", "RobotSpec", "example_robot_model"]

#: Defaults of the example-robot-data arms the shipped problems use: end-effector frame and
#: joints to lock (name → value [rad or m]). Other example-robot-data names need ``frame``.
KNOWN_ROBOTS: dict[str, tuple[str, dict[str, float]]] = {
    "ur5": ("tool0", {}),
    # The Panda's 2 finger joints are locked (closed on the object): 7 arm joints remain.
    "panda": ("panda_hand_tcp", {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}),
}


@functools.lru_cache(maxsize=8)
def _example_model(name: str) -> pin.Model:
    try:
        import example_robot_data
    except ImportError as exc:
        raise InvalidArgumentError(
            "robot",
            f"{name!r} comes from example-robot-data, which is not installed "
            "(pip install 'safe-manip[robots]', or example-robot-data-loaders)",
        ) from exc
    try:
        robot = example_robot_data.load(name)
    except Exception as exc:  # the loader raises ValueError, OSError, ... for unknown names
        raise InvalidArgumentError(
            "robot", f"example-robot-data has no robot {name!r} ({exc})"
        ) from exc
    return robot.model


def example_robot_model(name: str) -> pin.Model:
    """The ``pinocchio.Model`` of example-robot-data's robot ``name`` (a fresh copy).

    Raises:
        InvalidArgumentError: if example-robot-data is not installed or has no such robot.
    """
    return pin.Model(_example_model(name))


@dataclass(frozen=True)
class RobotSpec:
    """Which arm a problem runs.

    Attributes:
        model: ``"puma560"`` (built in), or an example-robot-data name (``"ur5"``,
            ``"panda"``, ...); ignored when ``urdf`` is given.
        urdf: path of a URDF file (absolute, or relative to the working directory; the problem
            loader resolves it relative to the problem file).
        frame: end-effector frame; default from :data:`KNOWN_ROBOTS` (``flange`` for the PUMA).
        locked_joints: joints removed at a fixed value, as (name, value) pairs; default from
            :data:`KNOWN_ROBOTS`.
    """

    model: str = "puma560"
    urdf: str | None = None
    frame: str | None = None
    locked_joints: tuple[tuple[str, float], ...] | None = field(default=None)

    @property
    def is_puma(self) -> bool:
        return self.urdf is None and self.model == "puma560"

    def build(self, tool: pin.SE3 | None = None, **kwargs: Any) -> Arm:
        """The :class:`~safe_manip.arm.Arm` (``tool``: end-effector frame → tool placement;
        ``None``: the PUMA's default tool, identity for other arms).

        Raises:
            InvalidArgumentError: for an unknown robot or frame, or an invalid model.
        """
        if self.is_puma:
            if self.frame not in (None, "flange") or self.locked_joints:
                raise InvalidArgumentError(
                    "robot", "the built-in puma560 has frame 'flange' and no joints to lock"
                )
            return Puma560(tool=tool, **kwargs)
        default_frame, default_locked = KNOWN_ROBOTS.get(self.model, (None, {}))
        if self.urdf is not None:
            default_frame, default_locked = None, {}
        frame = self.frame or default_frame
        if frame is None:
            raise InvalidArgumentError(
                "robot.frame", "name the end-effector frame (no default for this robot)"
            )
        locked = default_locked if self.locked_joints is None else dict(self.locked_joints)
        if self.urdf is not None:
            return Arm.from_urdf(os.fspath(self.urdf), frame, tool, locked_joints=locked, **kwargs)
        return Arm(example_robot_model(self.model), frame, tool, locked_joints=locked, **kwargs)
