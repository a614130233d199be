"""Engines: what moves the arm between two ticks of the one closed loop.

:class:`~safe_manip.loop.ClosedLoop` is the only loop; an :class:`Engine` is the physics it
closes around the controller. Each tick the loop asks the engine for the F/T reading at the
current state (before the sensor model's noise and filter), steps the controller, and hands the
engine the joint-velocity command due now (after the command latency); the engine returns the
joint angles the robot then measures.

- ``"quasi_static"`` (:class:`QuasiStaticEngine`, the default): the paper's assumption. The
  joints integrate the command exactly, q ← q + q̇ dt, and the reading is the environment's
  wrench at the pose.
- ``"mujoco"`` (:class:`~safe_manip.engine.mujoco.MuJoCoEngine`, ``pip install
  'safe-manip[mujoco]'``): full rigid-body dynamics of the same arm, joint servos tracking the
  command, a gripper with mass between a simulated F/T sensor and the grasp, gravity, springs
  applied to the gripper body each physics step (or line springs as MuJoCo tendons), moving
  anchors. The reading is the compensated wrist F/T sensor
  (:class:`~safe_manip.compensation.GripperCompensation`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..exceptions import SafeManipError

if TYPE_CHECKING:
    from ..loop import ClosedLoop

__all__ = ["ENGINES", "Engine", "EngineUnavailableError", "QuasiStaticEngine", "make_engine"]


class EngineUnavailableError(SafeManipError):
    """An engine is unknown, or its optional dependency is not installed."""


class Engine(Protocol):
    """The physics between two ticks of :class:`~safe_manip.loop.ClosedLoop`."""

    name: str

    def start(self, loop: ClosedLoop) -> np.ndarray:
        """Set up for ``loop``; return the measured joint angles at the start (n,) [rad]."""
        ...

    def reading(
        self, loop: ClosedLoop, states: Sequence[Any], wrench_true: np.ndarray
    ) -> np.ndarray:
        """The wrench reading (6,) [N, N·m] at the current state, world axes about the tool
        point, before the sensor model's noise and filter.

        Args:
            loop: the loop (its ``environment`` holds now).
            states: the environment elements' states at the current pose (task frame).
            wrench_true: their wrench on the gripper (6,), world axes.
        """
        ...

    def advance(self, loop: ClosedLoop, qdot: np.ndarray, dt: float) -> np.ndarray:
        """Execute the joint-velocity command ``qdot`` (n,) [rad/s] for ``dt`` [s]; return the
        joint angles the robot measures afterwards (n,) [rad]."""
        ...


class QuasiStaticEngine:
    """The paper's quasi-static physics: q ← q + q̇ dt, reading = the environment's wrench."""

    name = "quasi_static"

    def start(self, loop: ClosedLoop) -> np.ndarray:
        return np.array(loop.problem.q0, dtype=float)

    def reading(
        self, loop: ClosedLoop, states: Sequence[Any], wrench_true: np.ndarray
    ) -> np.ndarray:
        return wrench_true

    def advance(self, loop: ClosedLoop, qdot: np.ndarray, dt: float) -> np.ndarray:
        return np.asarray(loop.q + qdot * dt)


def _mujoco_engine() -> Engine:
    try:
        from .mujoco import MuJoCoEngine
    except ImportError as exc:
        raise EngineUnavailableError(
            "engine 'mujoco' needs the mujoco package: pip install 'safe-manip[mujoco]'"
        ) from exc
    return MuJoCoEngine()


#: Engine names → factories (``ClosedLoop(..., engine=name)``, ``simulate(..., engine=name)``).
ENGINES = {"quasi_static": QuasiStaticEngine, "mujoco": _mujoco_engine}


def make_engine(engine: str | Engine) -> Engine:
    """An engine from its name in :data:`ENGINES` (an :class:`Engine` is returned as is).

    Raises:
        EngineUnavailableError: for an unknown name (the message lists the known ones) or an
            engine whose dependency is missing.
    """
    if not isinstance(engine, str):
        if all(hasattr(engine, name) for name in ("start", "reading", "advance")):
            return engine
        raise EngineUnavailableError(
            f"`engine` must be one of {sorted(ENGINES)} or an Engine, got {type(engine).__name__}"
        )
    if engine not in ENGINES:
        raise EngineUnavailableError(
            f"`engine` {engine!r} is unknown; expected one of {sorted(ENGINES)}"
        )
    factory: Any = ENGINES[engine]
    result: Engine = factory()
    return result
