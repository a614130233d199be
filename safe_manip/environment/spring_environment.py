"""``SpringEnvironment``: the elastic elements that hold the grasped object, summed."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypeGuard

import numpy as np
import pinocchio as pin

from .._validation import as_se3
from ..exceptions import InvalidArgumentError
from .elements import Element, ElementState, LineSpring, line_spring_states


def _vectorised(element: Element) -> TypeGuard[LineSpring]:
    """Whether ``element`` is evaluated by :func:`line_spring_states` (its state is unchanged)."""
    return isinstance(element, LineSpring) and type(element).state is LineSpring.state


class SpringEnvironment:
    """Elastic elements acting in parallel on the grasped object (task frame).

    ``pose`` arguments are the object (gripper) pose in the task frame; results are about the
    gripper point, in task-frame axes. K is the true stiffness, δw_e = −K δξ, with the
    geometric stiffness of preload included (so it is asymmetric under load).

    Args:
        elements: the elastic elements; at least one.
    """

    def __init__(self, elements: Iterable[Element]) -> None:
        self.elements: tuple[Element, ...] = tuple(elements)
        if not self.elements:
            raise InvalidArgumentError("elements", "must hold at least one element")
        for i, element in enumerate(self.elements):
            if not isinstance(element, Element):
                raise InvalidArgumentError(
                    f"elements[{i}]", f"must be an Element, got {type(element).__name__}"
                )
        # Line springs (the common element, often many) are evaluated together, vectorised.
        self._batched = tuple(_vectorised(e) for e in self.elements)
        self._springs = [e for e in self.elements if _vectorised(e)]

    def __len__(self) -> int:
        return len(self.elements)

    def states(self, pose: pin.SE3, *, check: bool = True) -> list[ElementState]:
        """Each element's wrench, stiffness, energy and force at ``pose``.

        ``check=False`` skips the validation of ``pose``: for a caller whose poses are valid by
        construction (the closed loop's, from forward kinematics), once per tick.
        """
        if check:
            as_se3(pose, "pose")
        springs = iter(line_spring_states(self._springs, pose) if self._springs else ())
        return [
            next(springs) if batched else element.state(pose)
            for element, batched in zip(self.elements, self._batched, strict=True)
        ]

    def wrench_and_stiffness(self, pose: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
        """w_e (6,) and K (6, 6) in one pass."""
        wrench = np.zeros(6)
        K = np.zeros((6, 6))
        for s in self.states(pose):
            wrench += s.wrench
            K += s.stiffness
        return wrench, K

    def wrench(self, pose: pin.SE3) -> np.ndarray:
        """w_e = [f; m] (6,) [N, N·m] on the gripper, about the gripper point."""
        return self.wrench_and_stiffness(pose)[0]

    def stiffness(self, pose: pin.SE3) -> np.ndarray:
        """True stiffness K (6, 6) at ``pose``, δw_e = −K δξ."""
        return self.wrench_and_stiffness(pose)[1]

    def energy(self, pose: pin.SE3) -> float:
        """Stored elastic energy [J]."""
        return float(sum(s.energy for s in self.states(pose)))

    def element_forces(self, pose: pin.SE3) -> np.ndarray:
        """Force magnitude in each element (n,) [N]."""
        return np.array([s.force for s in self.states(pose)])

    def active(self, pose: pin.SE3) -> np.ndarray:
        """Which elements act at ``pose`` (n,) bool: the stiffness region, as ground truth."""
        as_se3(pose, "pose")
        return np.array([element.is_active(pose) for element in self.elements])
