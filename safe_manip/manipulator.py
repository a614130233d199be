"""``SafeManipulator``: one control tick — measurements in, joint velocities out.

The same object serves a simulated robot and a real one: it only sees the joint angles and the
measured wrench, and it never returns anything non-finite.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
import qpsolvers

from ._validation import as_se3
from .atlas import StiffnessAtlas
from .config import ControllerConfig
from .estimation import EnergyTracker, LagCompensator, StiffnessEstimator, make_estimator
from .exceptions import InvalidArgumentError, SafeManipError
from .planning.potential import potential_twist
from .planning.qp import DEFAULT_ALPHA, build_qp, symmetric_psd_part, task_weights
from .planning.solvers import DaqpWorkspace, OsqpWorkspace, SolveStatus, solve_reference
from .robot import Puma560
from .safety import Assumption, AssumptionMonitor, Assumptions, LagCheck, PathRetrace, WrenchBound
from .spatial import pose_error, stiffness_alpha, weighted_wrench_norm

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
        qdot: joint velocity command (6,) [rad/s]; always finite.
        twist: gripper twist the command achieves, J q̇ (6,) [m/s, rad/s], world axes.
        status: :class:`Status`.
        predicted_wrench: w⁺ = w_e − K̂ ξ dt expected after the tick (6,) [N, N·m].
        stiffness: the estimate K̂ used this tick (6, 6).
        constraint: the constraint of the active stiffness region
            (:class:`~safe_manip.constraints.ConstraintEstimate`), None while unknown.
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
        estimator: stiffness estimator; default the paper's probe.

    Raises:
        InvalidArgumentError: if ``goal`` is not a valid SE3 or ``config`` is not a
            :class:`ControllerConfig`.
    """

    def __init__(
        self,
        robot: Puma560,
        goal: pin.SE3,
        config: ControllerConfig | None = None,
        estimator: StiffnessEstimator | None = None,
    ) -> None:
        if not isinstance(robot, Puma560):
            raise InvalidArgumentError("robot", f"must be a Puma560, got {type(robot).__name__}")
        self.robot = robot
        self.goal = as_se3(goal, "goal").copy()
        self.config = ControllerConfig() if config is None else config
        if not isinstance(self.config, ControllerConfig):
            raise InvalidArgumentError("config", "must be a ControllerConfig")
        if self.config.solver not in qpsolvers.available_solvers:
            raise InvalidArgumentError(
                "config.solver",
                f"{self.config.solver!r} is not installed; installed qpsolvers backends: "
                f"{sorted(qpsolvers.available_solvers)}",
            )
        self.estimator = make_estimator(self.config) if estimator is None else estimator
        self.energy = EnergyTracker()
        self.assumptions = Assumptions.from_config(self.config)
        self.bound = WrenchBound(self.assumptions)  #: the safety layer's wrench bound
        self.monitor = AssumptionMonitor(self.assumptions)
        self.trail = PathRetrace(self.config.limit_length)
        self.lag_check = LagCheck(self.assumptions) if self.config.lag_check else None
        self._retracing = False
        self._lag = LagCompensator(
            self.config.sensor_filter_window, self.config.planning_filter_window
        )
        self._last_wrench: np.ndarray | None = None
        self._last_reading: np.ndarray | None = None
        self._rejected = 0
        # Fast paths: a persistent OSQP workspace, or DAQP called directly.
        fast = self.config.fast_path
        self._workspace = OsqpWorkspace() if fast and self.config.solver == "osqp" else None
        self._daqp = DaqpWorkspace() if fast and self.config.solver == "daqp" else None
        self.atlas = StiffnessAtlas()
        self._classify_every = max(1, round(self.config.classify_period / self.config.dt))
        self._ticks = 0
        self.alpha = DEFAULT_ALPHA  #: α̂ [m/rad] of the last tick (weighs the objective)
        self._psd_cache: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ helpers

    def _alpha(self, K: np.ndarray, wrench: np.ndarray) -> float:
        """α of the estimate (Eq. 8), for the objective's weights.

        With ``planning_metric="paper"`` α̂ is also the planning limit's metric, which must not
        jump: a 22 % drop of α̂ in 10 ticks raises ‖Γ₆ w‖ of an unchanged wrench by ~10 %, faster
        than any tick can follow. α then moves freely only while the measured ``wrench`` stays
        within the planning limit (or no further beyond it) under the new α, and otherwise by
        at most :data:`ALPHA_RATE` per tick.
        """
        target = stiffness_alpha(K)
        last = self.alpha
        if not (np.isfinite(target) and target > 0.0):
            return last
        if target < last and self.config.planning_metric == "paper":
            w_lim = (1.0 - self.config.safety_margin) * self.config.w_max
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
        limit = self.config.max_wrench_jump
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
            self._psd_cache = (K.copy(), symmetric_psd_part(K))
        return self._psd_cache[1]

    def _ratios(self, reading: np.ndarray | None) -> dict[str, float]:
        w_max = self.config.w_max
        measured = np.nan if reading is None else self.assumptions.wrench_norm(reading) / w_max
        return {"wrench_ratio": measured, "wrench_bound": self.bound.value / w_max}

    def _hold(self, status: Status, message: str, K: np.ndarray, **extra: Any) -> StepResult:
        if status is Status.HOLD_BAD_MEASUREMENT and self.config.raise_on_bad_input:
            raise BadMeasurementError(message)
        self.bound.commit(np.zeros(6))
        zeros = np.zeros(6)
        extra.setdefault("alpha", self.alpha)
        return StepResult(
            zeros,
            zeros.copy(),
            status,
            extra.pop("wrench", zeros.copy()),
            K.copy(),
            message=message,
            **extra,
        )

    def _command(
        self, q: np.ndarray, J: np.ndarray, twist: np.ndarray, budget: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """q̇ for ``twist`` and the twist J q̇ it achieves, both scaled into ``budget``.

        The joints may not realise ξ exactly (damping, joint limits), so the budget is checked
        on what they achieve. Returns (q̇, achieved twist, the scale applied).
        """
        qdot = self.robot.twist_to_qdot(q, twist, self.config.dt, jacobian=J, check=False)
        achieved = J @ qdot
        scale = self.bound.scale(achieved, budget)
        if scale < 1.0:
            qdot, achieved = scale * qdot, scale * achieved
        return qdot, achieved, scale

    def _retrace(
        self, pose: pin.SE3, q: np.ndarray, J: np.ndarray, K: np.ndarray, status: Status, why: str
    ) -> StepResult:
        """The model-free way out: back along the recorded path (:class:`PathRetrace`)."""
        c = self.config
        twist = self.trail.twist(pose, c.max_linear_speed, c.dt)
        info: dict[str, Any] = {"alpha": self.alpha, **self._ratios(self._last_reading)}
        if twist is None:
            return self._hold(
                status, f"{why}; no pose measured within the limit to go back to", K, **info
            )
        limits = np.array([c.max_linear_speed] * 3 + [c.max_angular_speed] * 3)
        peak = float(np.max(np.abs(twist) / limits))
        if peak > 1.0:
            twist = twist / peak
        qdot = self.robot.twist_to_qdot(q, twist, c.dt, jacobian=J, check=False)
        achieved = J @ qdot
        if not (np.all(np.isfinite(qdot)) and np.all(np.isfinite(achieved))):
            return self._hold(Status.HOLD_SOLVER_FAILURE, "non-finite retrace command", K, **info)
        self.bound.commit(achieved)
        return StepResult(
            qdot,
            achieved,
            status,
            np.zeros(6),
            K.copy(),
            message=f"{why}; retracing the path",
            **info,
        )

    def task_error(self, pose: pin.SE3, alpha: float) -> float:
        """‖W ζ_d‖ [m]: the α-weighted pose error whose square is Algorithm 1's task."""
        return float(np.linalg.norm(task_weights(alpha) * pose_error(pose, self.goal)))

    # ------------------------------------------------------------------ the tick

    def step(self, q: Any, wrench: Any) -> StepResult:
        """One control tick.

        Args:
            q: measured joint angles (6,) [rad].
            wrench: the sensor's reading w_e = [f; m] (6,) [N, N·m] on the gripper, about the
                gripper point, world axes, gravity-compensated, as delivered (through the
                sensor's own filter, ``config.sensor_filter_window``, if it has one).

        Returns:
            The tick's :class:`StepResult`. A NaN/inf/wrong-shaped ``q`` or ``wrench`` gives a
            zero joint velocity with status ``HOLD_BAD_MEASUREMENT`` (or raises
            :class:`BadMeasurementError` if ``config.raise_on_bad_input``).
        """
        c = self.config
        K = self.estimator.stiffness
        q_arr = _measurement(q, 6, MAX_JOINT_ANGLE)
        if q_arr is None:
            return self._hold(
                Status.HOLD_BAD_MEASUREMENT,
                f"`q` is not a finite (6,) vector within ±{MAX_JOINT_ANGLE} rad: holding still",
                K,
            )
        pose, J = self.robot.fk_and_jacobian(q_arr)
        w = _measurement(wrench, 6, c.sensor_range)
        bad = ""
        if w is None:
            bad = (
                f"`wrench` is not a finite (6,) vector within the sensor range "
                f"±{c.sensor_range:g}: holding still"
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
        bound = self.bound.update(pose, fresh)
        failed = self.monitor.update(pose, fresh)
        if reading is not None:
            self._last_reading = reading
        info: dict[str, Any] = {"alpha": self.alpha, **self._ratios(reading)}
        if reading is None:
            return self._hold(Status.HOLD_BAD_MEASUREMENT, bad, K, **info)
        self.energy.update(pose, reading)
        self._lag.update(pose)
        w_plan = self._lag.correct(reading, K)  # the estimate may plan on a smooth, lag-free wrench

        # 1. The declared assumptions: contradicted, the bound means nothing: stop for good.
        w_lim = (1.0 - c.safety_margin) * c.w_max
        if failed is not None:  # only the reading itself is left to go by
            bound = self.bound.distrust()
        budget = self.bound.budget()
        if failed is not None:
            if bound > w_lim:
                return self._retrace(
                    pose, q_arr, J, K, Status.ASSUMPTION_FAILED, self.monitor.message
                )
            return self._hold(Status.ASSUMPTION_FAILED, self.monitor.message, K, **info)
        # 2. Standing still must keep the promise; if it cannot, retrace the recorded path
        #    (no K̂ needed) until the bound is back within the planning limit.
        if budget < 0.0:
            self._retracing = True
        elif bound <= w_lim:
            self._retracing = False
        if self._retracing:
            why = f"the wrench bound is {bound / c.w_max:.3f} w_max"
            return self._retrace(pose, q_arr, J, K, Status.RECOVERING, why)
        if bound <= w_lim:
            self.trail.record(pose)
        twist_limit = self.bound.twist_bounds(budget)

        check = self.lag_check
        if check is not None and not check.done:  # the declared filter, tested first
            twist = check.twist(reading)
            if check.failed:
                self.monitor.failed = Assumption.SENSOR_LAG
                self.monitor.message = check.message
                return self._hold(Status.ASSUMPTION_FAILED, check.message, K, **info)
            if twist is not None:
                qdot, achieved, _ = self._command(q_arr, J, twist, budget)
                self.bound.commit(achieved)
                return StepResult(qdot, achieved, Status.PROBING, reading.copy(), K.copy(), **info)

        if not self.estimator.ready:  # the estimator drives (probe, or excitation in place)
            twist = self.estimator.probe_twist(pose, reading)
            K = self.estimator.stiffness
            if not self.estimator.ready:
                twist = twist * self.bound.scale(twist, budget)
                qdot, achieved, _ = self._command(q_arr, J, twist, budget)
                self.bound.commit(achieved)
                return StepResult(
                    qdot,
                    achieved,
                    Status.PROBING,
                    reading.copy(),
                    K.copy(),
                    task_error=self.task_error(pose, self.alpha),
                    **info,
                )
        else:
            self.estimator.update(pose, reading)
        K = self.estimator.stiffness
        alpha = self._alpha(K, w_plan)
        info["alpha"] = alpha
        self._ticks += 1
        # Algorithm 2, decimated, on settled estimates only (not while K̂ is re-identified
        # after a change: it is between two regions' stiffnesses then and would found a
        # spurious region).
        if self._ticks % self._classify_every == 0 and self.estimator.settled:
            self.atlas.update(pose, K, w_plan)
        region = self.atlas.active
        constraint = region.constraint if region is not None else None
        length = alpha if c.planning_metric == "paper" else c.limit_length
        excitation = self.estimator.excitation_twist(w_lim - weighted_wrench_norm(w_plan, length))
        # (the potential-field baseline has no notion of slowing down to re-identify K)
        exploring = self.estimator.exploring and c.planner == "qp"
        tick = build_qp(
            pose,
            self.goal,
            w_plan,
            K,
            c,
            alpha=alpha,
            stiffness_psd=self._psd_part(K),
            excitation=excitation,
            speed_scale=c.explore_speed if exploring else 1.0,
            twist_limit=twist_limit,
        )
        task_error = float(np.linalg.norm(task_weights(alpha) * tick.pose_error))
        info.update(task_error=task_error, constraint=constraint)
        # 3. The goal, once the limit is respected (the bound at most w_max here).
        if task_error < c.goal_tolerance:
            return self._hold(Status.GOAL_REACHED, "", K, wrench=w_plan.copy(), **info)

        if c.planner == "potential":
            start = time.perf_counter()
            twist = potential_twist(pose, self.goal, w_plan, K, self.energy.energy, c)
            solve_time = time.perf_counter() - start
            solved_status, slack, message, limit_active = SolveStatus.OPTIMAL, 0.0, "", False
            if not np.all(np.isfinite(twist)):
                twist, solved_status = np.zeros(6), SolveStatus.FAILED
        else:
            if self._workspace is not None:
                outcome = self._workspace.solve(tick)
            elif self._daqp is not None:
                outcome = self._daqp.solve(tick)
            else:
                outcome = solve_reference(tick, c.solver)
            twist, slack, solved_status = outcome.twist, outcome.slack, outcome.status
            solve_time, message, limit_active = (
                outcome.solve_time,
                outcome.message,
                outcome.limit_active,
            )
        if solved_status is SolveStatus.FAILED:
            return self._hold(
                Status.HOLD_SOLVER_FAILURE,
                message or "solver failed: holding still",
                K,
                wrench=w_plan.copy(),
                problem=tick,
                solve_time=solve_time,
                **info,
            )

        qdot, achieved, scale = self._command(q_arr, J, twist, budget)
        if scale < 1.0:
            message = message or f"twist scaled by {scale:.6g} into the safety budget"
        if c.planner == "qp":
            # The joints may not realise ξ exactly (damping, joint limits): re-check.
            plan_scale = tick.safe_scale(achieved, tol=1e-9)
            if plan_scale < 1.0:
                qdot, achieved = plan_scale * qdot, plan_scale * achieved
                message = (
                    message or f"achieved twist scaled by {plan_scale:.3g} to respect the limit"
                )
        if not (np.all(np.isfinite(qdot)) and np.all(np.isfinite(achieved))):
            return self._hold(Status.HOLD_SOLVER_FAILURE, "non-finite command", K, **info)
        self.bound.commit(achieved)

        # Within RECOVERY_TOL of the planning limit is "at the limit" (second-order overshoot
        # of the linearisation is ~1e-4 N); beyond it the tick is recovering with slack.
        tol = RECOVERY_TOL * c.w_max
        budget_binds = scale < 1.0 or bool(
            np.any((twist_limit < tick.ub[:6]) & (np.abs(achieved) >= twist_limit * (1 - 1e-6)))
        )
        if tick.limit_value < -tol or slack > tol:
            status = Status.RECOVERING
        elif limit_active or tick.limit_value < tol or budget_binds:
            status = Status.LIMIT_ACTIVE
        else:
            status = Status.EXPLORING if exploring else Status.NORMAL
        return StepResult(
            qdot,
            achieved,
            status,
            tick.predicted_wrench(achieved, K, c.dt),
            K.copy(),
            problem=tick,
            solve_time=solve_time,
            slack=slack,
            message=message,
            **info,
        )
