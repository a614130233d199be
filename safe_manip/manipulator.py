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
    LIMIT_ACTIVE = "limit_active"  #: moving, the wrench limit binds
    #: a change of the environment was detected: moving slowly, exciting to re-identify K
    EXPLORING = "exploring"
    RECOVERING = "recovering"  #: measured wrench above the limit: moving to reduce it (slack)
    HOLD_BAD_MEASUREMENT = "hold_bad_measurement"  #: q or wrench was NaN/inf/wrong shape
    HOLD_SOLVER_FAILURE = "hold_solver_failure"  #: no usable QP answer: holding still
    GOAL_REACHED = "goal_reached"  #: task(ζ) < ε²: holding at the goal (Algorithm 1's stop)

    @property
    def holding(self) -> bool:
        return self in (Status.HOLD_BAD_MEASUREMENT, Status.HOLD_SOLVER_FAILURE)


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
        alpha: α used this tick [m/rad].
        wrench_ratio: measured ‖Γ₆ w_e‖ / w_max.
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
        self._lag = LagCompensator(self.config.wrench_filter_window)
        self._last_wrench: np.ndarray | None = None
        self._rejected = 0
        # Fast paths: a persistent OSQP workspace, or DAQP called directly.
        fast = self.config.fast_path
        self._workspace = OsqpWorkspace() if fast and self.config.solver == "osqp" else None
        self._daqp = DaqpWorkspace() if fast and self.config.solver == "daqp" else None
        self.atlas = StiffnessAtlas()
        self._classify_every = max(1, round(self.config.classify_period / self.config.dt))
        self._ticks = 0
        self._last_alpha = DEFAULT_ALPHA
        self._psd_cache: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ helpers

    def _alpha(self, K: np.ndarray, wrench: np.ndarray) -> float:
        """α of the estimate (Eq. 8), updated so that the limit's metric never jumps.

        A smaller α weighs the same moment more: a 22 % drop of α̂ in 10 ticks (the estimate
        changing as the motion does) raises ‖Γ₆ w‖ of an unchanged wrench by ~10 %, faster than
        any tick can follow. α therefore moves freely only while the measured ``wrench`` stays
        within the planning limit (or no further beyond it) under the new α, and otherwise by
        at most :data:`ALPHA_RATE` per tick, each tick's QP making room for the next.
        """
        target = stiffness_alpha(K)
        last = self._last_alpha
        if not (np.isfinite(target) and target > 0.0):
            return last
        if target < last:
            w_lim = (1.0 - self.config.safety_margin) * self.config.w_max
            allowed = max(w_lim, weighted_wrench_norm(wrench, last))
            f2 = float(wrench[:3] @ wrench[:3])
            m = float(np.linalg.norm(wrench[3:]))
            # Smallest α with ‖Γ₆ w‖ <= allowed: ‖m‖ / sqrt(allowed² − ‖f‖²).
            room = allowed**2 - f2
            fit = m / np.sqrt(room) if room > 0.0 else np.inf
            target = max(target, min(fit, last * (1.0 - ALPHA_RATE)))
        self._last_alpha = float(target)
        return self._last_alpha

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

    def _hold(self, status: Status, message: str, K: np.ndarray, **extra: Any) -> StepResult:
        if status is Status.HOLD_BAD_MEASUREMENT and self.config.raise_on_bad_input:
            raise BadMeasurementError(message)
        zeros = np.zeros(6)
        return StepResult(
            zeros,
            zeros.copy(),
            status,
            extra.pop("wrench", zeros.copy()),
            K.copy(),
            message=message,
            **extra,
        )

    def task_error(self, pose: pin.SE3, alpha: float) -> float:
        """‖W ζ_d‖ [m]: the α-weighted pose error whose square is Algorithm 1's task."""
        return float(np.linalg.norm(task_weights(alpha) * pose_error(pose, self.goal)))

    # ------------------------------------------------------------------ the tick

    def step(self, q: Any, wrench: Any) -> StepResult:
        """One control tick.

        Args:
            q: measured joint angles (6,) [rad].
            wrench: measured w_e = [f; m] (6,) [N, N·m] on the gripper, about the gripper point,
                world axes, gravity-compensated.

        Returns:
            The tick's :class:`StepResult`. A NaN/inf/wrong-shaped ``q`` or ``wrench`` gives a
            zero joint velocity with status ``HOLD_BAD_MEASUREMENT`` (or raises
            :class:`BadMeasurementError` if ``config.raise_on_bad_input``).
        """
        K = self.estimator.stiffness
        q_arr = _measurement(q, 6, MAX_JOINT_ANGLE)
        w = _measurement(wrench, 6, self.config.sensor_range)
        if q_arr is None:
            return self._hold(
                Status.HOLD_BAD_MEASUREMENT,
                f"`q` is not a finite (6,) vector within ±{MAX_JOINT_ANGLE} rad: holding still",
                K,
            )
        if w is None:
            return self._hold(
                Status.HOLD_BAD_MEASUREMENT,
                f"`wrench` is not a finite (6,) vector within the sensor range "
                f"±{self.config.sensor_range:g}: holding still",
                K,
            )
        spike = self._spike(w)
        if spike:
            return self._hold(Status.HOLD_BAD_MEASUREMENT, spike, K)
        pose, J = self.robot.fk_and_jacobian(q_arr)
        self.energy.update(pose, w)
        self._lag.update(pose)

        if self.estimator.ready:
            self.estimator.update(pose, w)
        else:  # the estimator drives (probe, or excitation in place) and learns from this tick
            twist = self.estimator.probe_twist(pose, w)
            K = self.estimator.stiffness
            if not self.estimator.ready:
                qdot = self.robot.twist_to_qdot(q_arr, twist, self.config.dt, jacobian=J)
                alpha = self._last_alpha
                return StepResult(
                    qdot,
                    J @ qdot,
                    Status.PROBING,
                    w.copy(),
                    K.copy(),
                    alpha=alpha,
                    wrench_ratio=weighted_wrench_norm(w, alpha) / self.config.w_max,
                    task_error=self.task_error(pose, alpha),
                )
        K = self.estimator.stiffness
        w = self._lag.correct(w, K)  # the sensor filter's lag, undone with K̂
        alpha = self._alpha(K, w)
        self._ticks += 1
        # Algorithm 2, decimated, on settled estimates only (not while K̂ is re-identified
        # after a change: it is between two regions' stiffnesses then and would found a
        # spurious region).
        if self._ticks % self._classify_every == 0 and self.estimator.settled:
            self.atlas.update(pose, K, w)
        region = self.atlas.active
        constraint = region.constraint if region is not None else None
        w_lim = (1.0 - self.config.safety_margin) * self.config.w_max
        weighted = weighted_wrench_norm(w, alpha)
        excitation = self.estimator.excitation_twist(w_lim - weighted)
        # (the potential-field baseline has no notion of slowing down to re-identify K)
        exploring = self.estimator.exploring and self.config.planner == "qp"
        tick = build_qp(
            pose,
            self.goal,
            w,
            K,
            self.config,
            alpha=alpha,
            stiffness_psd=self._psd_part(K),
            excitation=excitation,
            speed_scale=self.config.explore_speed if exploring else 1.0,
        )
        ratio = weighted / self.config.w_max
        task_error = float(np.linalg.norm(task_weights(alpha) * tick.pose_error))
        info: dict[str, Any] = {
            "alpha": alpha,
            "wrench_ratio": ratio,
            "task_error": task_error,
            "constraint": constraint,
        }
        if task_error < self.config.goal_tolerance:
            return self._hold(Status.GOAL_REACHED, "", K, wrench=w.copy(), **info)

        if self.config.planner == "potential":
            start = time.perf_counter()
            twist = potential_twist(pose, self.goal, w, K, self.energy.energy, self.config)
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
                outcome = solve_reference(tick, self.config.solver)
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
                wrench=w.copy(),
                problem=tick,
                solve_time=solve_time,
                **info,
            )

        qdot = self.robot.twist_to_qdot(q_arr, twist, self.config.dt, jacobian=J, check=False)
        achieved = J @ qdot
        if self.config.planner == "qp":
            # The joints may not realise ξ exactly (damping, joint limits): re-check.
            scale = tick.safe_scale(achieved, tol=1e-9)
            if scale < 1.0:
                qdot, achieved = scale * qdot, scale * achieved
                message = message or f"achieved twist scaled by {scale:.3g} to respect the limit"
        if not (np.all(np.isfinite(qdot)) and np.all(np.isfinite(achieved))):
            return self._hold(Status.HOLD_SOLVER_FAILURE, "non-finite command", K, **info)

        # Within RECOVERY_TOL of the planning limit is "at the limit" (second-order overshoot
        # of the linearisation is ~1e-4 N); beyond it the tick is recovering with slack.
        tol = RECOVERY_TOL * self.config.w_max
        if tick.limit_value < -tol or slack > tol:
            status = Status.RECOVERING
        elif limit_active or tick.limit_value < tol:
            status = Status.LIMIT_ACTIVE
        else:
            status = Status.EXPLORING if exploring else Status.NORMAL
        return StepResult(
            qdot,
            achieved,
            status,
            tick.predicted_wrench(achieved, K, self.config.dt),
            K.copy(),
            problem=tick,
            solve_time=solve_time,
            slack=slack,
            message=message,
            **info,
        )
