"""``SafeManipulator``: one control tick — measurements in, joint velocities out.

The same object serves a simulated robot and a real one: it only sees the joint angles and the
measured wrench, and it never returns anything non-finite.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
import qpsolvers

from . import kernels
from ._validation import as_se3
from .arm import Arm
from .atlas import StiffnessAtlas
from .config import ControllerConfig
from .estimation import EnergyTracker, LagCompensator, StiffnessEstimator, make_estimator
from .exceptions import InvalidArgumentError, SafeManipError
from .planning.parts import QPConstraint, task_weights
from .planning.planner import PLANNERS, Plan, Planner, PlanRequest, QPPlanner
from .planning.qp import DEFAULT_ALPHA
from .planning.solvers import SolveStatus, TickSolver, make_tick_solver
from .safety import (
    Assumption,
    AssumptionMonitor,
    Assumptions,
    LagCheck,
    PathRetrace,
    WrenchBound,
    yield_twist,
)
from .spatial import pose_error, stiffness_alpha, symmetric_psd_part, weighted_wrench_norm

#: Joint angles beyond this [rad] cannot come from an encoder: the measurement is bad.
MAX_JOINT_ANGLE = 100.0

#: Consecutive readings rejected as spikes before a jump is taken as real.
MAX_SPIKE_TICKS = 3
#: Lever arm [m] that turns ``max_wrench_jump`` [N] into the limit on a moment jump [N·m].
SPIKE_MOMENT_ARM = 0.1

#: Largest relative decrease of α per tick [1/tick] when a faster one would push the measured
#: wrench past the planning limit (‖Γ₆ w‖ then grows by <= ALPHA_RATE·‖Γ₆ w‖ ≈ 0.024 N a tick).
ALPHA_RATE = 1e-3

#: Relative distance to the planning limit (fraction of w_max) that still counts as "at it".
RECOVERY_TOL = 1e-3


class BadMeasurementError(SafeManipError):
    """A measurement handed to ``step`` was unusable (raised only if the config asks to)."""


class Status(enum.Enum):
    """What a tick did."""

    PROBING = "probing"  #: initial probe motion to estimate K (Algorithm 1's initialisation)
    NORMAL = "normal"  #: moving towards the goal, wrench limit not binding
    LIMIT_ACTIVE = "limit_active"  #: moving, the planning limit or the safety budget binds
    #: a change of the environment was detected: moving slowly, exciting to re-identify K
    EXPLORING = "exploring"
    #: above the planning limit (slack), or retracing the path because the safety bound
    #: left no room even to stand still
    RECOVERING = "recovering"
    HOLD_BAD_MEASUREMENT = "hold_bad_measurement"  #: q or wrench was NaN/inf/wrong shape
    HOLD_SOLVER_FAILURE = "hold_solver_failure"  #: no usable QP answer: holding still
    #: measurements contradict a declared assumption (the message says which): stopped
    ASSUMPTION_FAILED = "assumption_failed"
    GOAL_REACHED = "goal_reached"  #: task(ζ) < ε² within the limit: holding at the goal

    @property
    def holding(self) -> bool:
        return self in (
            Status.HOLD_BAD_MEASUREMENT,
            Status.HOLD_SOLVER_FAILURE,
            Status.ASSUMPTION_FAILED,
        )


@dataclass
class StepResult:
    """Everything one tick decided, and why.

    Attributes:
        qdot: joint velocity command (n,) [rad/s], one per joint of the arm; always finite.
        twist: gripper twist the command achieves, J q̇ (6,) [m/s, rad/s], world axes.
        status: :class:`Status`.
        predicted_wrench: w⁺ = w_e − K̂ ξ dt expected after the tick (6,) [N, N·m].
        stiffness: the estimate K̂ used this tick (6, 6).
        constraint: the constraint of the active stiffness region
            (:class:`~safe_manip.constraints.ConstraintEstimate`), None while unknown; as of
            the atlas' last complete update, which ``step()`` spreads over the few ticks after
            each sample (:meth:`~safe_manip.atlas.StiffnessAtlas.submit`).
        problem: the tick's QP, a :class:`~safe_manip.planning.TickQP` — a
            ``qpsolvers.Problem`` that any backend can re-solve (None when no QP was posed).
        solve_time: wall time of the solver [s].
        alpha: α̂ weighing rotations in the objective this tick [m/rad].
        wrench_ratio: measured ‖[f; m/L]‖ / w_max of the reading (the limit's fixed metric).
        wrench_bound: U / w_max: the safety layer's bound on the *true* wrench
            (:class:`~safe_manip.safety.WrenchBound`).
        task_error: α-weighted pose error ‖W ζ_d‖ [m].
        slack: wrench-limit slack [N].
        message: why the tick held, fell back or scaled, else empty.
    """

    qdot: np.ndarray
    twist: np.ndarray
    status: Status
    predicted_wrench: np.ndarray
    stiffness: np.ndarray
    constraint: Any = None
    problem: qpsolvers.Problem | None = None
    solve_time: float = 0.0
    alpha: float = float("nan")
    wrench_ratio: float = float("nan")
    wrench_bound: float = float("nan")
    task_error: float = float("nan")
    slack: float = 0.0
    message: str = ""


def _measurement(value: Any, size: int, bound: float) -> np.ndarray | None:
    """``value`` as a finite (size,) vector within ±bound, else None."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    if arr.shape != (size,) or not np.all(np.abs(arr) <= bound):  # also rejects NaN
        return None
    return arr


@dataclass
class _Tick:
    """What one tick has measured and decided so far (private to :meth:`SafeManipulator.step`)."""

    q: np.ndarray
    pose: pin.SE3
    J: np.ndarray
    reading: np.ndarray
    w_plan: np.ndarray
    K: np.ndarray
    info: dict[str, Any]
    failed: bool
    budget: float = 0.0
    twist_limit: np.ndarray = field(default_factory=lambda: np.zeros(6))
    exploring: bool = False


class SafeManipulator:
    """Safe manipulation of an elastically held object towards a goal pose.

    Each :meth:`step` is one tick of Algorithm 1 with the paper's gradient step replaced by the
    safe QP of :mod:`safe_manip.planning.qp` (or, with ``planner="potential"``, the paper's
    potential field as a baseline). Until the stiffness estimate is ready the tick executes the
    estimator's probe motion.

    Every motion — probe, excitation, QP, potential field, recovery — passes one safety layer
    (:mod:`safe_manip.safety`): a bound on the true wrench from the declared assumptions and the
    measured motion, which gives each tick a motion budget whatever K̂ is. The estimate only
    shapes the motion inside that budget. Priorities, highest first: measurements usable; the
    declared assumptions hold (else stop); standing still keeps the promise (else retrace the
    recorded path); the goal.

    Args:
        robot: the arm.
        goal: goal pose of the gripper in world (``pinocchio.SE3``).
        config: controller settings.
        estimator: stiffness estimator; default the one ``config.estimator.kind`` names.
        constraints: extra constraint parts of the tick QP
            (:class:`~safe_manip.planning.parts.QPConstraint`), after the defaults.
        solver: the QP's tick solver (default from ``config.planning.solver`` and
            ``config.planning.fast_path``; :mod:`safe_manip.planning.solvers`); a wrapper may
            inject faults here.
        planner: replaces the planner (``config.planning.planner``) altogether.

    Raises:
        InvalidArgumentError: if ``goal`` is not a valid SE3 or ``config`` is not a
            :class:`ControllerConfig`.
    """

    def __init__(
        self,
        robot: Arm,
        goal: pin.SE3,
        config: ControllerConfig | None = None,
        estimator: StiffnessEstimator | None = None,
        *,
        constraints: Sequence[QPConstraint] = (),
        solver: TickSolver | None = None,
        planner: Planner | None = None,
    ) -> None:
        if not isinstance(robot, Arm):
            raise InvalidArgumentError(
                "robot", f"must be a safe_manip.Arm (e.g. Puma560), got {type(robot).__name__}"
            )
        self.robot = robot
        self.goal = as_se3(goal, "goal").copy()
        self.config = ControllerConfig() if config is None else config
        if not isinstance(self.config, ControllerConfig):
            raise InvalidArgumentError("config", "must be a ControllerConfig")
        if self.config.planning.solver not in qpsolvers.available_solvers:
            raise InvalidArgumentError(
                "config.planning.solver",
                f"{self.config.planning.solver!r} is not installed; installed qpsolvers backends: "
                f"{sorted(qpsolvers.available_solvers)}",
            )
        self.estimator = make_estimator(self.config) if estimator is None else estimator
        self.energy = EnergyTracker()
        self.assumptions = Assumptions.from_config(self.config)
        self.bound = WrenchBound(self.assumptions)  #: the safety layer's wrench bound
        self.monitor = AssumptionMonitor(self.assumptions)
        self.trail = PathRetrace(self.config.safety.limit_length)
        self.lag_check = LagCheck(self.assumptions) if self.config.safety.lag_check else None
        self._retracing = False
        self._lag = LagCompensator(
            self.config.safety.sensor_filter_window, self.config.planning.filter_window
        )
        self._last_wrench: np.ndarray | None = None
        self._last_reading: np.ndarray | None = None
        self._rejected = 0
        if planner is None:
            if self.config.planning.planner == "qp":
                tick_solver = solver or make_tick_solver(
                    self.config.planning.solver, self.config.planning.fast_path
                )
                planner = QPPlanner(
                    tick_solver, constraints, compiled=self.config.planning.compiled
                )
            else:
                planner = PLANNERS[self.config.planning.planner](self.config)
        elif solver is not None or constraints:
            raise InvalidArgumentError("planner", "give `planner` or `solver`/`constraints`")
        if not isinstance(planner, Planner):
            raise InvalidArgumentError("planner", "must have plan(request) -> Plan")
        self.planner = planner  #: turns each tick's state into a twist (:mod:`.planning.planner`)
        self.atlas = StiffnessAtlas()
        self._classify_every = max(1, round(self.config.estimator.classify_period / self.config.dt))
        self._ticks = 0
        self._settling = False  # holding at the goal for the estimator (settle_at_goal)
        self.alpha = DEFAULT_ALPHA  #: α̂ [m/rad] of the last tick (weighs the objective)
        self._psd_cache: tuple[np.ndarray, np.ndarray] | None = None
        v, w = self.config.planning.max_linear_speed, self.config.planning.max_angular_speed
        self._speed = np.array([v, v, v, w, w, w])  # the twist's speed bounds
        from .fused import FusedTick  # (it builds on this module)

        #: the fused compiled tick of the default configuration (:mod:`safe_manip.fused`)
        self.fused = FusedTick(self) if FusedTick.supports(self) else None

    # ------------------------------------------------------------------ helpers

    def _alpha(self, K: np.ndarray, wrench: np.ndarray) -> float:
        """α of the estimate (Eq. 8), for the objective's weights.

        With ``planning.metric = "paper"`` α̂ is also the planning limit's metric, which must not
        jump: a 22 % drop of α̂ in 10 ticks raises ‖Γ₆ w‖ of an unchanged wrench by ~10 %, faster
        than any tick can follow. α then moves freely only while the measured ``wrench`` stays
        within the planning limit (or no further beyond it) under the new α, and otherwise by
        at most :data:`ALPHA_RATE` per tick.
        """
        target = stiffness_alpha(K)
        last = self.alpha
        if not (np.isfinite(target) and target > 0.0):
            return last
        if target < last and self.config.planning.metric == "paper":
            w_lim = (1.0 - self.config.planning.safety_margin) * self.config.safety.w_max
            allowed = max(w_lim, weighted_wrench_norm(wrench, last))
            f2 = float(wrench[:3] @ wrench[:3])
            m = float(np.linalg.norm(wrench[3:]))
            # Smallest α with ‖Γ₆ w‖ <= allowed: ‖m‖ / sqrt(allowed² − ‖f‖²).
            room = allowed**2 - f2
            fit = m / np.sqrt(room) if room > 0.0 else np.inf
            target = max(target, min(fit, last * (1.0 - ALPHA_RATE)))
        self.alpha = float(target)
        return self.alpha

    def _spike(self, w: np.ndarray) -> str:
        """Why ``w`` is an isolated spike (a jump no motion of one tick can cause), else ''.

        At most ``MAX_SPIKE_TICKS`` consecutive readings are rejected: a jump that persists is
        a real change of the environment, and is then accepted.
        """
        last = self._last_wrench
        limit = self.config.guard.max_wrench_jump
        if last is not None and self._rejected < MAX_SPIKE_TICKS:
            force = float(np.linalg.norm(w[:3] - last[:3]))
            moment = float(np.linalg.norm(w[3:] - last[3:]))
            if force > limit or moment > limit * SPIKE_MOMENT_ARM:
                self._rejected += 1
                return (
                    f"`wrench` jumped by {force:.3g} N, {moment:.3g} N·m in one tick "
                    f"(limit {limit:g} N): a spike, holding still"
                )
        self._rejected = 0
        self._last_wrench = w.copy()
        return ""

    def _psd_part(self, K: np.ndarray) -> np.ndarray:
        """K_s of the estimate, recomputed only when the estimate changes."""
        if self._psd_cache is None or not np.array_equal(K, self._psd_cache[0]):
            K = np.ascontiguousarray(K, dtype=float)
            psd = kernels.psd_part if self.config.planning.compiled else symmetric_psd_part
            self._psd_cache = (K.copy(), psd(K))
        return self._psd_cache[1]

    def _ratios(self, reading: np.ndarray | None) -> dict[str, float]:
        w_max = self.config.safety.w_max
        measured = np.nan if reading is None else self.assumptions.wrench_norm(reading) / w_max
        return {"wrench_ratio": measured, "wrench_bound": self.bound.value / w_max}

    def _hold(self, status: Status, message: str, K: np.ndarray, **extra: Any) -> StepResult:
        if status is Status.HOLD_BAD_MEASUREMENT and self.config.guard.raise_on_bad_input:
            raise BadMeasurementError(message)
        self.bound.commit(np.zeros(6))
        zeros = np.zeros(6)
        extra.setdefault("alpha", self.alpha)
        return StepResult(
            np.zeros(self.robot.n_joints),
            zeros,
            status,
            extra.pop("wrench", zeros.copy()),
            K.copy(),
            message=message,
            **extra,
        )

    def _command(self, tick: _Tick, twist: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """q̇ for ``twist`` and the twist J q̇ it achieves, both scaled into the tick's budget.

        The joints may not realise ξ exactly (damping, joint limits), so the budget is checked
        on what they achieve. Returns (q̇, achieved twist, the scale applied).
        """
        qdot = self.robot.twist_to_qdot(tick.q, twist, self.config.dt, jacobian=tick.J, check=False)
        achieved = tick.J @ qdot
        scale = self.bound.scale(achieved, tick.budget)
        if scale < 1.0:
            qdot, achieved = scale * qdot, scale * achieved
        return qdot, achieved, scale

    def _retrace(self, tick: _Tick, status: Status, why: str) -> StepResult:
        """The model-free way out: back along the recorded path (:class:`PathRetrace`), or, in an
        environment declared to move by itself, along the measured wrench (:func:`yield_twist`)."""
        c = self.config
        if c.safety.environment_speed > 0.0:
            twist = yield_twist(tick.reading, c.planning.max_linear_speed, c.safety.limit_length)
        else:
            twist = self.trail.twist(tick.pose, c.planning.max_linear_speed, c.dt)
        info: dict[str, Any] = {"alpha": self.alpha, **self._ratios(self._last_reading)}
        if twist is None:
            return self._hold(
                status, f"{why}; no pose measured within the limit to go back to", tick.K, **info
            )
        limits = np.array([c.planning.max_linear_speed] * 3 + [c.planning.max_angular_speed] * 3)
        peak = float(np.max(np.abs(twist) / limits))
        if peak > 1.0:
            twist = twist / peak
        qdot = self.robot.twist_to_qdot(tick.q, twist, c.dt, jacobian=tick.J, check=False)
        achieved = tick.J @ qdot
        if not (np.all(np.isfinite(qdot)) and np.all(np.isfinite(achieved))):
            return self._hold(
                Status.HOLD_SOLVER_FAILURE, "non-finite retrace command", tick.K, **info
            )
        self.bound.commit(achieved)
        return StepResult(
            qdot,
            achieved,
            status,
            np.zeros(6),
            tick.K.copy(),
            message=f"{why}; retracing the path",
            **info,
        )

    def task_error(self, pose: pin.SE3, alpha: float) -> float:
        """‖W ζ_d‖ [m]: the α-weighted pose error whose square is Algorithm 1's task."""
        return float(np.linalg.norm(task_weights(alpha) * pose_error(pose, self.goal)))

    # ------------------------------------------------------------------ the tick

    def step(self, q: Any, wrench: Any) -> StepResult:
        """One control tick (Algorithm 1, with the safe QP for the gradient step).

        Args:
            q: measured joint angles (n,) [rad].
            wrench: the sensor's reading w_e = [f; m] (6,) [N, N·m] on the gripper, about the
                gripper point, world axes, gravity-compensated, as delivered (through the
                sensor's own filter, ``config.safety.sensor_filter_window``, if it has one).

        Returns:
            The tick's :class:`StepResult`. A NaN/inf/wrong-shaped ``q`` or ``wrench`` gives a
            zero joint velocity with status ``HOLD_BAD_MEASUREMENT`` (or raises
            :class:`BadMeasurementError` if ``config.guard.raise_on_bad_input``).
        """
        if self.fused is not None:  # the same tick in two compiled calls, when it can
            result = self.fused.step(q, wrench)
            if result is not None:
                return result
        tick = self._measure(q, wrench)  # measurements usable?
        if isinstance(tick, StepResult):
            return tick
        stop = self._guard(tick)  # the declared assumptions hold; standing still is safe
        if stop is not None:
            return stop
        probe = self._probe(tick)  # the declared filter tested; K̂ identified
        if probe is not None:
            return probe
        request = self._identify(tick)  # K̂, α̂ and the atlas (Algorithm 2) from this tick
        at_goal = tick.info["task_error"] < self.config.planning.goal_tolerance
        if at_goal or self._settling:  # the goal, within the limit (or near it, settling)
            # The estimator may ask to hold at the goal and excite first, K̂ settling there;
            # the excitation may take the pose off the tolerance meanwhile: still settling
            # until back at the goal.
            self._settling = self.estimator.settle_at_goal() or not at_goal
            if self._settling:
                tick.exploring = True
                return self._execute(tick, request, self.planner.plan(request))
        if at_goal:
            return self._hold(
                Status.GOAL_REACHED, "", tick.K, wrench=tick.w_plan.copy(), **tick.info
            )
        return self._execute(tick, request, self.planner.plan(request))

    # ------------------------------------------------------------------ the tick's stages

    def _measure(self, q: Any, wrench: Any) -> _Tick | StepResult:
        """Validate the measurements, update the safety bound and monitor with them."""
        c = self.config
        K = self.estimator.stiffness
        n = self.robot.n_joints
        q_arr = _measurement(q, n, MAX_JOINT_ANGLE)
        if q_arr is None:
            return self._hold(
                Status.HOLD_BAD_MEASUREMENT,
                f"`q` is not a finite ({n},) vector within ±{MAX_JOINT_ANGLE} rad: holding still",
                K,
            )
        pose, J = self.robot.fk_and_jacobian(q_arr)
        w = _measurement(wrench, 6, c.guard.sensor_range)
        if w is None:
            bad = (
                f"`wrench` is not a finite (6,) vector within the sensor range "
                f"±{c.guard.sensor_range:g}: holding still"
            )
        else:
            bad = self._spike(w)
        reading = None if bad else w
        # A reading equal to the last one bit for bit is stale (or the robot and the world
        # stood still, when it says nothing new): it refreshes no bound.
        stale = reading is not None and (
            self._last_reading is not None and np.array_equal(reading, self._last_reading)
        )
        fresh = None if stale else reading
        self.bound.update(pose, fresh)
        failed = self.monitor.update(pose, fresh)
        if reading is not None:
            self._last_reading = reading
        info: dict[str, Any] = {"alpha": self.alpha, **self._ratios(reading)}
        if reading is None:
            return self._hold(Status.HOLD_BAD_MEASUREMENT, bad, K, **info)
        self.energy.update(pose, reading)
        self._lag.update(pose)
        w_plan = self._lag.correct(reading, K)  # the estimate may plan on a smooth, lag-free wrench
        return _Tick(q_arr, pose, J, reading, w_plan, K, info, failed is not None)

    def _guard(self, tick: _Tick) -> StepResult | None:
        """Priorities 2 and 3: the declared assumptions, then a promise standing still keeps.

        Contradicted assumptions stop the robot for good (the bound means nothing then: only
        the reading is left to go by). When even standing still would break the promise, the
        tick retraces the recorded path (no K̂ needed) until the bound is back within the
        planning limit. Otherwise the tick's motion budget becomes ``tick.twist_limit``.
        """
        c = self.config
        w_lim = (1.0 - c.planning.safety_margin) * c.safety.w_max
        bound = self.bound.distrust() if tick.failed else self.bound.value
        budget = self.bound.budget()
        if tick.failed:
            if bound > w_lim:
                return self._retrace(tick, Status.ASSUMPTION_FAILED, self.monitor.message)
            return self._hold(Status.ASSUMPTION_FAILED, self.monitor.message, tick.K, **tick.info)
        if budget < 0.0:
            self._retracing = True
        elif bound <= w_lim:
            self._retracing = False
        if self._retracing:
            why = f"the wrench bound is {bound / c.safety.w_max:.3f} w_max"
            return self._retrace(tick, Status.RECOVERING, why)
        if bound <= w_lim:
            self.trail.record(tick.pose)
        tick.budget = budget
        tick.twist_limit = self.bound.twist_bounds(budget)
        return None

    def _probe(self, tick: _Tick) -> StepResult | None:
        """The start-up lag check, then the estimator's probe until K̂ is ready."""
        check = self.lag_check
        if check is not None and not check.done:  # the declared filter, tested first
            twist = check.twist(tick.reading)
            if check.failed:
                self.monitor.failed = Assumption.SENSOR_LAG
                self.monitor.message = check.message
                return self._hold(Status.ASSUMPTION_FAILED, check.message, tick.K, **tick.info)
            if twist is not None:
                return self._move(tick, twist, Status.PROBING)
        if self.estimator.ready:
            self.estimator.update(tick.pose, tick.reading)
            return None
        # The estimator drives (probe, or excitation in place), inside the same budget.
        twist = self.estimator.probe_twist(tick.pose, tick.reading)
        tick.K = self.estimator.stiffness
        if self.estimator.ready:
            return None
        tick.info["task_error"] = self.task_error(tick.pose, self.alpha)
        return self._move(tick, twist * self.bound.scale(twist, tick.budget), Status.PROBING)

    def _identify(self, tick: _Tick) -> PlanRequest:
        """K̂ and α̂ for this tick, Algorithm 2 on the atlas, and the planner's request."""
        c = self.config
        K = tick.K = self.estimator.stiffness
        alpha = self._alpha(K, tick.w_plan)
        self._ticks += 1
        # Algorithm 2, decimated, on settled estimates only (not while K̂ is re-identified
        # after a change: it is between two regions' stiffnesses then and would found a
        # spurious region); one slice a tick from the next on, the tick reports the last
        # complete update.
        if self._ticks % self._classify_every == 0 and self.estimator.settled:
            self.atlas.submit(tick.pose, K, tick.w_plan)
        else:
            self.atlas.advance()
        region = self.atlas.active_so_far
        w_lim = (1.0 - c.planning.safety_margin) * c.safety.w_max
        length = alpha if c.planning.metric == "paper" else c.safety.limit_length
        room = w_lim - weighted_wrench_norm(tick.w_plan, length)
        exploring = self.estimator.exploring and self.planner.slows_to_explore
        tick.exploring = exploring
        error = pose_error(tick.pose, self.goal)
        tick.info.update(
            alpha=alpha,
            task_error=float(np.linalg.norm(task_weights(alpha) * error)),
            constraint=region.constraint if region is not None else None,
        )
        return PlanRequest(
            tick.pose,
            self.goal,
            tick.w_plan,
            K,
            self._psd_part(K),
            c,
            alpha,
            self.estimator.excitation_twist(room),
            c.estimator.explore_speed if exploring else 1.0,
            tick.twist_limit,
            self.energy.energy,
            self.robot,
            tick.q,
            tick.J,
            error,
        )

    def _execute(self, tick: _Tick, request: PlanRequest, plan: Plan) -> StepResult:
        """The plan's twist to joint velocities, scaled into the budget, re-checked, sent."""
        c = self.config
        info: dict[str, Any] = {
            **tick.info,
            "problem": plan.problem,
            "solve_time": plan.solve_time,
        }
        if plan.status is SolveStatus.FAILED:
            message = plan.message or "solver failed: holding still"
            return self._hold(
                Status.HOLD_SOLVER_FAILURE, message, tick.K, wrench=tick.w_plan, **info
            )
        message = plan.message
        qdot, achieved, scale = self._command(tick, plan.twist)
        if scale < 1.0:
            message = message or f"twist scaled by {scale:.6g} into the safety budget"
        # The joints may not realise ξ exactly (damping, joint limits): re-check.
        plan_scale = plan.safe_scale(achieved)
        if plan_scale < 1.0:
            qdot, achieved = plan_scale * qdot, plan_scale * achieved
            message = message or f"achieved twist scaled by {plan_scale:.3g} to respect the limit"
        if not (np.all(np.isfinite(qdot)) and np.all(np.isfinite(achieved))):
            return self._hold(Status.HOLD_SOLVER_FAILURE, "non-finite command", tick.K, **info)
        self.bound.commit(achieved)

        # Within RECOVERY_TOL of the planning limit is "at the limit" (second-order overshoot
        # of the linearisation is ~1e-4 N); beyond it the tick is recovering with slack.
        tol = RECOVERY_TOL * c.safety.w_max
        speed = self._speed
        limit = tick.twist_limit
        budget_binds = scale < 1.0 or bool(
            np.any((limit < speed) & (np.abs(achieved) >= limit * (1 - 1e-6)))
        )
        if plan.limit_value < -tol or plan.slack > tol:
            status = Status.RECOVERING
        elif plan.limit_active or plan.limit_value < tol or budget_binds:
            status = Status.LIMIT_ACTIVE
        else:
            status = Status.EXPLORING if tick.exploring else Status.NORMAL
        return StepResult(
            qdot,
            achieved,
            status,
            request.wrench - tick.K @ achieved * c.dt,
            tick.K.copy(),
            slack=plan.slack,
            message=message,
            **info,
        )

    def _move(self, tick: _Tick, twist: np.ndarray, status: Status) -> StepResult:
        """Send ``twist`` (a probe or check motion) scaled into the budget."""
        qdot, achieved, _ = self._command(tick, twist)
        self.bound.commit(achieved)
        return StepResult(qdot, achieved, status, tick.reading.copy(), tick.K.copy(), **tick.info)
