"""The closed loop: robot, force sensor and spring environment around one ``SafeManipulator``.

Each tick the sensor reads the environment's wrench at the current pose, the controller steps,
and the joints execute its velocity for dt (``latency`` ticks later when a command latency is
simulated). What happens between ticks is the **engine**'s (:mod:`safe_manip.engine`): the
quasi-static one by default, as the paper assumes (q ← q + q̇ dt, the reading is the true
wrench), or MuJoCo's arm dynamics with a wrist F/T sensor. The task frame is the object's
initial pose, FK(q₀). This is the only copy of the loop: :func:`~safe_manip.simulate` records
it into an ``Episode`` and the validation campaign checks it, both as **observers** of the
ticks; faults are **disturbances** (what the world does to the loop) or wrappers of the
controller's parts.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from .engine import Engine, make_engine
from .environment import SpringEnvironment
from .environment.motion import displaced
from .estimation import StiffnessEstimator
from .manipulator import SafeManipulator, Status, StepResult
from .planning.parts import QPConstraint
from .planning.solvers import TickSolver
from .problems import ManipulationProblem
from .sensing import ForceSensor
from .spatial import rotate_screw, rotate_stiffness

__all__ = ["ClosedLoop", "Disturbance", "MovingAnchors", "Observer", "TickRecord"]


@dataclass
class TickRecord:
    """What one tick of the loop saw and did (handed to every observer).

    Attributes:
        k: tick index; t: its time k·dt [s].
        q: joint angles the controller measured (n,) [rad].
        pose_world: gripper pose in world; pose_task: in the task frame.
        states: the environment elements' states at the pose (wrench, stiffness, energy, force).
        wrench_true: true wrench on the gripper (6,), world axes [N, N·m].
        stiffness_true: true K (6, 6), world axes.
        measured: the reading handed to ``step`` (6,).
        result: what ``step`` returned (None if it raised).
        tick_time: wall time of ``step`` [s].
        exception: text of an exception ``step`` raised (with ``catch``), else "".
    """

    k: int
    t: float
    q: np.ndarray
    pose_world: pin.SE3
    pose_task: pin.SE3
    states: list[Any] = field(repr=False)
    wrench_true: np.ndarray
    stiffness_true: np.ndarray
    measured: np.ndarray
    result: StepResult | None
    tick_time: float
    exception: str = ""


class Observer(Protocol):
    """Watches the loop; :meth:`observe` returning True ends the run after this tick."""

    def observe(self, loop: ClosedLoop, record: TickRecord) -> bool:
        """Look at one tick."""
        ...


class Disturbance(Protocol):
    """What the world does to the loop: change the environment, corrupt the reading."""

    def before_tick(self, loop: ClosedLoop, k: int) -> None:
        """Called at the start of tick ``k`` (may replace ``loop.environment``)."""
        ...

    def measure(self, loop: ClosedLoop, k: int, reading: np.ndarray) -> np.ndarray:
        """The reading the controller gets at tick ``k``, given the sensor's."""
        ...


class ClosedLoop:
    """One run of ``problem``: the arm, its controller, the sensor and the environment.

    Args:
        problem: what to run.
        config: controller settings (default ``problem.controller``).
        estimator: the controller's stiffness estimator (default from the config).
        solver: the controller's tick solver (default from the config).
        constraints: extra constraint parts of the tick QP.
        seed: seed of the sensor noise.
        latency: ticks after which the joints execute a command (default: the controller's
            declared ``command_latency``; another value tests a wrong declaration).
        disturbances: faults the world injects (:class:`Disturbance`).
        engine: the physics between ticks (:mod:`safe_manip.engine`): ``"quasi_static"``
            (default), ``"mujoco"``, or an :class:`~safe_manip.engine.Engine`.

    Attributes:
        robot, manipulator, sensor, environment, task_frame, goal_world, q, engine: the loop's
        parts and state (``environment`` may be replaced by a disturbance between ticks; the
        problem's moving anchors are the first disturbance).
    """

    def __init__(
        self,
        problem: ManipulationProblem,
        *,
        config: Any = None,
        estimator: StiffnessEstimator | None = None,
        solver: TickSolver | None = None,
        constraints: Sequence[QPConstraint] = (),
        seed: int = 0,
        latency: int | None = None,
        disturbances: Sequence[Disturbance] = (),
        engine: str | Engine = "quasi_static",
    ) -> None:
        self.problem = problem
        self.config = problem.controller if config is None else config
        self.robot = problem.make_robot()
        self.task_frame = problem.task_frame(self.robot)
        self.goal_world = self.task_frame * problem.goal
        self.manipulator = SafeManipulator(
            self.robot,
            self.goal_world,
            self.config,
            estimator=estimator,
            solver=solver,
            constraints=constraints,
        )
        self.sensor = ForceSensor(problem.sensor, seed=seed)
        self.environment = problem.environment
        moving = (MovingAnchors(),) if problem.anchor_paths else ()
        self.disturbances = (*moving, *disturbances)
        self.engine = make_engine(engine)
        self.q = np.array(self.engine.start(self), dtype=float)
        self.latency = self.config.safety.command_latency if latency is None else latency
        self.n_ticks = max(1, round(problem.duration / self.config.dt))

    def run(
        self,
        observers: Sequence[Observer] = (),
        *,
        stop_at_goal: bool = True,
        catch: bool = False,
        progress: bool = False,
    ) -> int:
        """Run up to ``problem.duration``; return the number of ticks run.

        Args:
            observers: each sees every tick (:class:`Observer`); one returning True stops.
            stop_at_goal: end the run at the first tick that reports the goal reached.
            catch: an exception from ``step`` ends the run and is handed to the observers as
                ``TickRecord.exception`` instead of propagating.
            progress: a progress bar on stderr.
        """
        dt = self.config.dt
        rotation = self.task_frame.rotation
        # The joints execute each command `latency` ticks after step() returned it.
        commands: deque[np.ndarray] = deque([np.zeros(self.robot.n_joints)] * self.latency)
        started = time.perf_counter()
        every = max(1, self.n_ticks // 100)
        n = 0
        for k in range(self.n_ticks):
            n = k + 1
            for disturbance in self.disturbances:
                disturbance.before_tick(self, k)
            pose_world = self.robot.fk(self.q)
            pose_task = self.task_frame.actInv(pose_world)
            states = self.environment.states(pose_task, check=False)  # FK: a valid pose
            w_task, K_task = np.zeros(6), np.zeros((6, 6))
            for state in states:
                w_task += state.wrench
                K_task += state.stiffness
            w_true = rotate_screw(w_task, rotation)
            measured = self.sensor.measure(self.engine.reading(self, states, w_true))
            for disturbance in self.disturbances:
                measured = disturbance.measure(self, k, measured)
            tick_start = time.perf_counter()
            exception = ""
            result: StepResult | None
            try:
                result = self.manipulator.step(self.q, measured)
            except Exception as exc:
                if not catch:
                    raise
                exception = "".join(traceback.format_exception_only(type(exc), exc)).strip()
                result = None
            record = TickRecord(
                k,
                k * dt,
                self.q.copy(),
                pose_world,
                pose_task,
                states,
                w_true,
                rotate_stiffness(K_task, rotation),
                measured,
                result,
                time.perf_counter() - tick_start,
                exception,
            )
            stop = False
            for observer in observers:
                stop = bool(observer.observe(self, record)) or stop
            if progress and (k % every == 0 or k == self.n_ticks - 1):
                _progress(k + 1, self.n_ticks, started)
            if result is None or stop:
                break
            if stop_at_goal and result.status is Status.GOAL_REACHED:
                break
            commands.append(result.qdot)
            self.q = self.engine.advance(self, commands.popleft(), dt)
        if progress and n < self.n_ticks:
            _progress(self.n_ticks, self.n_ticks, started)
        return n


class MovingAnchors:
    """The problem's anchor paths (``ManipulationProblem.anchor_paths``) as a disturbance: at
    tick k each moving element is the problem's, displaced by its path at t = k·dt (piecewise
    constant over a tick). Elements other disturbances added are kept."""

    def before_tick(self, loop: ClosedLoop, k: int) -> None:
        t = k * loop.config.dt
        elements = list(loop.environment.elements)
        original = loop.problem.environment.elements
        for i, path in loop.problem.anchor_paths.items():
            elements[i] = displaced(original[i], path.offset(t))
        loop.environment = SpringEnvironment(elements)

    def measure(self, loop: ClosedLoop, k: int, reading: np.ndarray) -> np.ndarray:
        return reading


def _progress(done: int, total: int, started: float) -> None:
    width = 30
    filled = int(width * done / max(total, 1))
    rate = done / max(time.perf_counter() - started, 1e-9)
    sys.stderr.write(
        f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} ticks ({rate:,.0f} ticks/s)"
    )
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()
