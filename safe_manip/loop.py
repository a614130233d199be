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
from collections.abc import Iterator, Sequence
from typing import Any, Protocol, overload

import numpy as np
import pinocchio as pin

from .arm import Arm
from .engine import Engine, make_engine
from .environment import ElementState, SpringEnvironment
from .environment.kernels import RowLayout, loop_state_into, row_layout
from .environment.motion import displaced
from .estimation import StiffnessEstimator
from .exceptions import InvalidArgumentError
from .manipulator import SafeManipulator, Status, StepResult
from .planning.parts import QPConstraint
from .planning.solvers import TickSolver
from .problems import ManipulationProblem
from .sensing import ForceSensor
from .spatial import rotate_screw, rotate_stiffness

__all__ = ["ClosedLoop", "Disturbance", "MovingAnchors", "Observer", "TickRecord", "TickStates"]


class TickStates(Sequence[ElementState]):
    """The environment elements' states at one tick's pose, evaluated on first use.

    The loop's tick evaluates the environment with the compiled kernels (summed wrench and
    stiffness, each element's energy and force); an observer or an engine that asks for the
    per-element states gets the readable elements' (:meth:`SpringEnvironment.states`), equal
    to the kernels' to rounding.
    """

    __slots__ = ("_environment", "_pose", "_states")

    def __init__(
        self,
        environment: SpringEnvironment,
        pose_task: pin.SE3 | np.ndarray,
        states: list[ElementState] | None = None,
    ) -> None:
        """``pose_task``: the object pose in the task frame (SE3, or its homogeneous matrix
        (4, 4) or that matrix's 16 entries row by row)."""
        self._environment = environment
        self._pose = pose_task
        self._states = states

    def _list(self) -> list[ElementState]:
        if self._states is None:
            pose = self._pose
            pose = pose if isinstance(pose, pin.SE3) else pin.SE3(np.reshape(pose, (4, 4)))
            self._states = self._environment.states(pose, check=False)
        return self._states

    def __len__(self) -> int:
        return len(self._environment.elements)

    @overload
    def __getitem__(self, index: int) -> ElementState: ...

    @overload
    def __getitem__(self, index: slice) -> list[ElementState]: ...

    def __getitem__(self, index: int | slice) -> ElementState | list[ElementState]:
        return self._list()[index]

    def __iter__(self) -> Iterator[ElementState]:
        return iter(self._list())


class TickRecord:
    """What one tick of the loop saw and did (handed to every observer).

    The environment's numbers of the tick are one array, ``row`` (laid out as
    :func:`~safe_manip.environment.kernels.row_layout` says, ``layout``); the properties that
    name its parts — :attr:`transform_world`, :attr:`transform_task`, :attr:`wrench_true`,
    :attr:`stiffness_true`, :attr:`element_energy`, :attr:`element_force` — are views into it,
    and :attr:`pose_world`, :attr:`pose_task` the poses as ``pinocchio.SE3`` (built on first
    use).

    Attributes:
        k: tick index; t: its time k·dt [s].
        q: joint angles the controller measured (n,) [rad].
        row, layout: the tick's environment numbers and their layout.
        environment: the environment at this tick.
        states: the elements' states at the pose (:class:`TickStates`, evaluated on first use).
        measured: the reading handed to ``step`` (6,).
        result: what ``step`` returned (None if it raised).
        tick_time: wall time of ``step`` [s].
        exception: text of an exception ``step`` raised (with ``catch``), else "".
    """

    __slots__ = (
        "_pose_task",
        "_pose_world",
        "environment",
        "exception",
        "k",
        "layout",
        "measured",
        "q",
        "result",
        "row",
        "states",
        "t",
        "tick_time",
    )

    def __init__(
        self,
        k: int,
        t: float,
        q: np.ndarray,
        row: np.ndarray,
        layout: RowLayout,
        environment: SpringEnvironment,
        states: TickStates,
        measured: np.ndarray,
        result: StepResult | None,
        tick_time: float,
        exception: str = "",
    ) -> None:
        self.k = k
        self.t = t
        self.q = q
        self.row = row
        self.layout = layout
        self.environment = environment
        self.states = states
        self.measured = measured
        self.result = result
        self.tick_time = tick_time
        self.exception = exception
        self._pose_world: pin.SE3 | None = None
        self._pose_task: pin.SE3 | None = None

    @property
    def transform_world(self) -> np.ndarray:
        """Gripper pose in world (4, 4)."""
        return self.row[self.layout.transform_world].reshape(4, 4)

    @property
    def transform_task(self) -> np.ndarray:
        """Gripper (object) pose in the task frame (4, 4)."""
        return self.row[self.layout.transform_task].reshape(4, 4)

    @property
    def wrench_true(self) -> np.ndarray:
        """True wrench on the gripper (6,), world axes [N, N·m]."""
        return self.row[self.layout.wrench]

    @property
    def stiffness_true(self) -> np.ndarray:
        """True K (6, 6), world axes."""
        return self.row[self.layout.stiffness].reshape(6, 6)

    @property
    def element_energy(self) -> np.ndarray:
        """Each element's stored energy (n_el,) [J]."""
        return self.row[self.layout.energy]

    @property
    def element_force(self) -> np.ndarray:
        """Each element's force magnitude (n_el,) [N]."""
        return self.row[self.layout.force]

    @property
    def pose_world(self) -> pin.SE3:
        """Gripper pose in world."""
        if self._pose_world is None:
            self._pose_world = pin.SE3(self.transform_world)
        return self._pose_world

    @property
    def pose_task(self) -> pin.SE3:
        """Gripper (object) pose in the task frame."""
        if self._pose_task is None:
            self._pose_task = pin.SE3(self.transform_task)
        return self._pose_task

    def __repr__(self) -> str:
        status = None if self.result is None else self.result.status.value
        return f"TickRecord(k={self.k}, t={self.t}, status={status!r})"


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
        compiled: evaluate the environment with the compiled kernels
            (:mod:`safe_manip.environment.kernels`; environments of the shipped element kinds)
            and keep the tick's poses as arrays. ``False`` runs the readable tick — Pinocchio
            SE3 actions and the elements' own ``state`` — the reference it is tested against.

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
        compiled: bool = True,
    ) -> None:
        self.problem = problem
        self.compiled = bool(compiled)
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
        robot = self.robot
        model, data, tool = robot.model, robot.data, robot.tool_frame_id
        own_fk = type(robot).fk is not Arm.fk  # an arm with its own kinematics: ask it
        frame = np.ascontiguousarray(self.task_frame.homogeneous)
        packed_for: Any = None  # the packed environment `layout` is for
        layout = row_layout(0)
        # The joints execute each command `latency` ticks after step() returned it.
        commands: deque[np.ndarray] = deque([np.zeros(robot.n_joints)] * self.latency)
        started = time.perf_counter()
        every = max(1, self.n_ticks // 100)
        n = 0
        for k in range(self.n_ticks):
            n = k + 1
            for disturbance in self.disturbances:
                disturbance.before_tick(self, k)
            environment = self.environment
            packed = environment.packed() if self.compiled else None
            if packed is not None:
                # Forward kinematics of q (finite: checked once, here, in the kernel).
                if own_fk:
                    transform_world = robot.fk(self.q).homogeneous
                else:
                    pin.forwardKinematics(model, data, self.q)
                    transform_world = pin.updateFramePlacement(model, data, tool).homogeneous
                if packed is not packed_for:
                    layout, packed_for = row_layout(len(packed.layout)), packed
                row = np.zeros(layout.size)
                loop_state_into(transform_world, frame, packed.params, packed.layout, row)
                if row[layout.finite] != 1.0:
                    raise InvalidArgumentError("q", f"must be finite, got {self.q}")
                states = TickStates(environment, row[layout.transform_task])
            else:
                row, layout, states = self._readable(environment)
            w_true = row[layout.wrench]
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
                row,
                layout,
                environment,
                states,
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

    def _readable(self, environment: SpringEnvironment) -> tuple[np.ndarray, RowLayout, TickStates]:
        """The tick's environment through the readable path, as the compiled tick's row: the
        transforms, w_true and K_true in world axes, the elements' energies and forces (and
        the elements' states)."""
        rotation = self.task_frame.rotation
        pose_world = self.robot.fk(self.q)
        pose_task = self.task_frame.actInv(pose_world)
        states = environment.states(pose_task, check=False)  # FK: a valid pose
        w_task, K_task = np.zeros(6), np.zeros((6, 6))
        for state in states:
            w_task += state.wrench
            K_task += state.stiffness
        row = np.concatenate(
            [
                pose_world.homogeneous.ravel(),
                pose_task.homogeneous.ravel(),
                rotate_screw(w_task, rotation),
                rotate_stiffness(K_task, rotation).ravel(),
                [s.energy for s in states],
                [s.force for s in states],
                [1.0],
            ]
        )
        return row, row_layout(len(states)), TickStates(environment, pose_task, states)


class MovingAnchors:
    """The problem's anchor paths (``ManipulationProblem.anchor_paths``) as a disturbance: at
    tick k each moving element is the problem's, displaced by its path at t = k·dt (piecewise
    constant over a tick). Elements other disturbances added are kept. While no anchor moves
    (before a path starts, after it ends) the environment of the last tick is kept."""

    def __init__(self) -> None:
        self._offsets: list[np.ndarray] = []
        self._built: SpringEnvironment | None = None

    def before_tick(self, loop: ClosedLoop, k: int) -> None:
        t = k * loop.config.dt
        paths = loop.problem.anchor_paths
        offsets = [path.offset(t) for path in paths.values()]
        if loop.environment is self._built and all(
            np.array_equal(a, b) for a, b in zip(offsets, self._offsets, strict=True)
        ):
            return
        elements = list(loop.environment.elements)
        original = loop.problem.environment.elements
        for i, offset in zip(paths, offsets, strict=True):
            elements[i] = displaced(original[i], offset)
        loop.environment = self._built = SpringEnvironment(elements)
        self._offsets = offsets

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
