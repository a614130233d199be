"""``SpringEnvironment``: the elastic elements that hold the grasped object, summed."""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple, TypeGuard

import numpy as np
import pinocchio as pin

from .._validation import as_se3
from ..exceptions import InvalidArgumentError
from . import elements as _elements
from . import kernels
from .elements import (
    Box,
    Bushing,
    Element,
    ElementState,
    HalfSpace,
    LineSpring,
    Membrane,
    RegionLimited,
    line_spring_states,
)


def _vectorised(element: Element) -> TypeGuard[LineSpring]:
    """Whether ``element`` is evaluated by :func:`line_spring_states` (its state is unchanged)."""
    return isinstance(element, LineSpring) and type(element).state is LineSpring.state


class EnvironmentState(NamedTuple):
    """The environment at one pose: the sum over its elements, and each element's scalars.

    Attributes:
        wrench: w_e (6,) [N, N·m] on the gripper, about the gripper point.
        stiffness: K (6, 6), δw_e = −K δξ.
        energy: each element's stored energy (n,) [J].
        force: each element's force magnitude (n,) [N].
    """

    wrench: np.ndarray
    stiffness: np.ndarray
    energy: np.ndarray
    force: np.ndarray


def _unchanged(element: object, cls: type, *methods: str) -> bool:
    """Whether ``element`` is a ``cls`` whose ``methods`` are ``cls``'s own (not overridden)."""
    return isinstance(element, cls) and all(
        getattr(type(element), m) is getattr(cls, m) for m in methods
    )


def _region_row(region: object) -> list[float] | None:
    if type(region) is HalfSpace:
        return [float(kernels.HALF_SPACE), *region.point, *region.normal]
    if type(region) is Box:
        return [float(kernels.BOX), *region.lower, *region.upper]
    return None


def _spring_row(spring: LineSpring) -> list[float]:
    return [*spring.anchor, *spring.attachment, spring.stiffness, spring.rest_length]


def pack(elements: Iterable[Element]) -> kernels.PackedEnvironment | None:
    """The elements' parameters as the compiled kernels take them
    (:class:`~safe_manip.environment.kernels.PackedEnvironment`), or None if one of them is
    not a shipped kind evaluated by its own ``state`` (a user-defined element, a subclass that
    overrides ``state``, a region-limited element inside another): such an environment is
    evaluated by the readable elements."""
    params: list[float] = []
    layout: list[list[int]] = []
    for element in elements:
        region = -1
        if _unchanged(element, RegionLimited, "state", "is_active"):
            region_row = _region_row(element.region)  # type: ignore[attr-defined]
            if region_row is None:
                return None
            region = len(params)
            params.extend(region_row)
            element = element.element  # type: ignore[attr-defined]
        first = len(params)
        if _unchanged(element, LineSpring, "state"):
            layout.append([kernels.LINE_SPRING, first, 1, region])
            params.extend(_spring_row(element))  # type: ignore[arg-type]
        elif _unchanged(element, Bushing, "state"):
            b: Bushing = element  # type: ignore[assignment]
            layout.append([kernels.BUSHING, first, 1, region])
            params.extend(
                [
                    *np.asarray(b.anchor.rotation).ravel(),
                    *b.anchor.translation,
                    *np.asarray(b.attachment.rotation).ravel(),
                    *b.attachment.translation,
                    *b.k_translation,
                    *b.k_rotation,
                ]
            )
        elif _unchanged(element, Membrane, "state"):
            m: Membrane = element  # type: ignore[assignment]
            layout.append([kernels.MEMBRANE, first, len(m.springs), region])
            params.append(m._flat_energy)
            for spring in m.springs:
                params.extend(_spring_row(spring))
        else:
            return None
    packed = kernels.PackedEnvironment(
        params=np.array(params, dtype=float),
        layout=np.array(layout, dtype=np.int64).reshape(-1, 4),
    )
    for array in packed:
        array.setflags(write=False)
    return packed


class SpringEnvironment:
    """Elastic elements acting in parallel on the grasped object (task frame).

    ``pose`` arguments are the object (gripper) pose in the task frame; results are about the
    gripper point, in task-frame axes. K is the true stiffness, δw_e = −K δξ, with the
    geometric stiffness of preload included (so it is asymmetric under load).

    The shipped element kinds are evaluated by one compiled call
    (:mod:`safe_manip.environment.kernels`, see :meth:`packed`); :meth:`states` is the
    readable per-element path, the reference the kernels are tested against, and the path
    for environments with a user-defined element.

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
        self._packed: kernels.PackedEnvironment | None = None
        self._packed_generation = -1

    def packed(self) -> kernels.PackedEnvironment | None:
        """The elements' parameters packed for the compiled kernels (None: an element is not
        a shipped kind, see :func:`pack`). Packed again after any change of an element's
        parameters (assignments are tracked), else cached."""
        if self._packed_generation != _elements._generation:
            self._packed = pack(self.elements)
            self._packed_generation = _elements._generation
        return self._packed

    @property
    def compiled(self) -> bool:
        """Whether the compiled kernels evaluate this environment."""
        return self.packed() is not None

    def evaluate(self, pose: pin.SE3, *, check: bool = True) -> EnvironmentState:
        """The summed wrench and stiffness and each element's energy and force at ``pose``,
        in one pass (compiled for the shipped element kinds).

        ``check=False`` skips the validation of ``pose``, as for :meth:`states`: for a caller
        whose poses are valid by construction (``pin.exp3`` of a path, forward kinematics).
        """
        if check:
            as_se3(pose, "pose")
        packed = self.packed()
        if packed is not None:
            return EnvironmentState(
                *kernels.environment_state(pose.rotation, pose.translation, *packed)
            )
        states = self.states(pose, check=False)
        wrench = np.zeros(6)
        K = np.zeros((6, 6))
        for s in states:
            wrench += s.wrench
            K += s.stiffness
        energy = np.array([s.energy for s in states])
        force = np.array([s.force for s in states])
        return EnvironmentState(wrench, K, energy, force)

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
        state = self.evaluate(pose)
        return state.wrench, state.stiffness

    def wrench(self, pose: pin.SE3) -> np.ndarray:
        """w_e = [f; m] (6,) [N, N·m] on the gripper, about the gripper point."""
        return self.wrench_and_stiffness(pose)[0]

    def stiffness(self, pose: pin.SE3) -> np.ndarray:
        """True stiffness K (6, 6) at ``pose``, δw_e = −K δξ."""
        return self.wrench_and_stiffness(pose)[1]

    def energy(self, pose: pin.SE3) -> float:
        """Stored elastic energy [J]."""
        return float(sum(self.evaluate(pose).energy.tolist()))

    def element_forces(self, pose: pin.SE3) -> np.ndarray:
        """Force magnitude in each element (n,) [N]."""
        return self.evaluate(pose).force

    def active(self, pose: pin.SE3) -> np.ndarray:
        """Which elements act at ``pose`` (n,) bool: the stiffness region, as ground truth."""
        as_se3(pose, "pose")
        return np.array([element.is_active(pose) for element in self.elements])
