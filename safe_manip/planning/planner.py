"""Planners: what turns a tick's state into a twist — the safe QP, or the paper's potential field.

A planner gets a :class:`PlanRequest` (the measured pose and wrench, the estimate, the safety
layer's twist bounds) and returns a :class:`Plan`. The controller scales whatever it returns
into the safety budget, so a planner only decides how well the robot moves, never whether the
environment is safe. :data:`PLANNERS` maps ``PlanningConfig.planner`` names to factories.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin

from ..config import ControllerConfig
from ..exceptions import InvalidArgumentError
from ..spatial import weighted_wrench_norm
from .parts import ObjectiveTerm, QPConstraint
from .potential import potential_twist
from .qp import TickQP, build_default_qp, build_qp, default_constraints
from .solvers import SolveStatus, TickSolver, make_tick_solver

__all__ = ["PLANNERS", "Plan", "PlanRequest", "Planner", "PotentialPlanner", "QPPlanner"]


@dataclass(frozen=True)
class PlanRequest:
    """What a planner may read in one tick.

    Attributes:
        pose: gripper pose in world.
        goal: goal pose in world.
        wrench: the wrench to plan on (6,) [N, N·m], world axes.
        stiffness: the estimate K̂ (6, 6).
        stiffness_psd: its symmetric PSD part (6, 6).
        config: controller settings.
        alpha: α̂ [m/rad].
        excitation: excitation twist to superpose (6,) [m/s, rad/s].
        speed_scale: fraction of the speed bounds the twist may use.
        twist_limit: the safety layer's per-axis twist bounds (6,) [m/s, rad/s].
        energy: the tracked elastic energy [J] (the potential field's E).
        robot: the arm; q (n,) and jacobian (6, n) at this tick.
        pose_error: e (6,) [m, rad] from ``pose`` to ``goal`` if the caller has it.
    """

    pose: pin.SE3
    goal: pin.SE3
    wrench: np.ndarray
    stiffness: np.ndarray
    stiffness_psd: np.ndarray
    config: ControllerConfig
    alpha: float
    excitation: np.ndarray
    speed_scale: float
    twist_limit: np.ndarray
    energy: float
    robot: Any = None
    q: np.ndarray | None = None
    jacobian: np.ndarray | None = field(default=None, repr=False)
    pose_error: np.ndarray | None = None


@dataclass
class Plan:
    """A planner's answer.

    Attributes:
        twist: ξ (6,) [m/s, rad/s]; zeros when it failed.
        status: :class:`~safe_manip.planning.solvers.SolveStatus`.
        limit_value: h(w) = w_lim − ‖Γ w‖ of the planning limit [N] (negative above it).
        slack: wrench-limit slack [N].
        limit_active: the planning limit binds.
        solve_time: wall time [s].
        message: why it fell back, else empty.
        problem: the tick QP (:class:`~safe_manip.planning.TickQP`), None without one.
    """

    twist: np.ndarray
    status: SolveStatus
    limit_value: float
    slack: float = 0.0
    limit_active: bool = False
    solve_time: float = 0.0
    message: str = ""
    problem: TickQP | None = None

    def safe_scale(self, twist: np.ndarray) -> float:
        """Largest t in [0, 1] with t·``twist`` within the plan's constraints (1 without a QP)."""
        return 1.0 if self.problem is None else self.problem.safe_scale(twist, tol=1e-9)


@runtime_checkable
class Planner(Protocol):
    """Turns a :class:`PlanRequest` into a :class:`Plan`.

    Attributes:
        slows_to_explore: whether it honours ``speed_scale`` to re-identify K after a change.
    """

    slows_to_explore: bool

    def plan(self, request: PlanRequest) -> Plan:
        """This tick's plan; never raises for a solver failure (status ``FAILED``)."""
        ...


class QPPlanner:
    """The safe tick QP (:func:`~safe_manip.planning.build_qp`) solved by a tick solver.

    Args:
        solver: the tick solver (:func:`~safe_manip.planning.solvers.make_tick_solver`).
        constraints: extra constraint parts after the defaults (wrench limit, trust region,
            joint limits).
        objectives: the objective terms (default: pose task and elastic energy).
        compiled: build the QP of the default parts with the fused compiled kernel
            (:mod:`~safe_manip.planning.compiled`; ``False``: the readable parts, the reference).
    """

    slows_to_explore = True

    def __init__(
        self,
        solver: TickSolver,
        constraints: Sequence[QPConstraint] = (),
        objectives: Sequence[ObjectiveTerm] | None = None,
        *,
        compiled: bool = True,
    ) -> None:
        if not isinstance(solver, TickSolver):
            raise InvalidArgumentError("solver", "must have solve(tick) -> SolveOutcome")
        for part in constraints:
            if not isinstance(part, QPConstraint):
                raise InvalidArgumentError(
                    "constraints", f"{part!r} has no `name` and `rows(state)`: not a constraint"
                )
        self.solver = solver
        self.extra_constraints = tuple(constraints)
        self.objectives = None if objectives is None else tuple(objectives)
        #: the fused compiled kernel builds the QP (only with the default parts)
        self.compiled = compiled and not self.extra_constraints and self.objectives is None

    def build(self, r: PlanRequest) -> TickQP:
        """The tick's QP (inspectable, re-solvable with any qpsolvers backend).

        With only the default parts and ``compiled``, the fused compiled kernel builds it
        (:func:`~safe_manip.planning.qp.build_default_qp`); otherwise the parts do.
        """
        tick = (r.pose, r.goal, r.wrench, r.stiffness, r.config)
        inputs = {
            "alpha": r.alpha,
            "stiffness_psd": r.stiffness_psd,
            "excitation": r.excitation,
            "speed_scale": r.speed_scale,
            "twist_limit": r.twist_limit,
            "robot": r.robot,
            "q": r.q,
            "jacobian": r.jacobian,
        }
        if self.compiled and r.robot is not None and r.q is not None and r.jacobian is not None:
            return build_default_qp(*tick, **inputs, error=r.pose_error)
        parts = (*default_constraints(r.robot is not None), *self.extra_constraints)
        return build_qp(*tick, **inputs, constraints=parts, objectives=self.objectives)

    def plan(self, request: PlanRequest) -> Plan:
        tick = self.build(request)
        outcome = self.solver.solve(tick)
        return Plan(
            outcome.twist,
            outcome.status,
            tick.limit_value,
            outcome.slack,
            outcome.limit_active,
            outcome.solve_time,
            outcome.message,
            tick,
        )


class PotentialPlanner:
    """The paper's potential field (Algorithm 1's gradient step) as a baseline."""

    slows_to_explore = False  # it has no notion of slowing down to re-identify K

    def plan(self, r: PlanRequest) -> Plan:
        c = r.config
        length = r.alpha if c.planning.metric == "paper" else c.safety.limit_length
        limit_value = (1.0 - c.planning.safety_margin) * c.safety.w_max - weighted_wrench_norm(
            r.wrench, length
        )
        start = time.perf_counter()
        twist = potential_twist(r.pose, r.goal, r.wrench, r.stiffness, r.energy, c)
        elapsed = time.perf_counter() - start
        if not np.all(np.isfinite(twist)):
            return Plan(np.zeros(6), SolveStatus.FAILED, limit_value, solve_time=elapsed)
        return Plan(twist, SolveStatus.OPTIMAL, limit_value, solve_time=elapsed)


def _qp_planner(config: ControllerConfig) -> Planner:
    solver = make_tick_solver(config.planning.solver, config.planning.fast_path)
    return QPPlanner(solver, compiled=config.planning.compiled)


def _potential_planner(config: ControllerConfig) -> Planner:
    return PotentialPlanner()


#: Planners by ``PlanningConfig.planner`` name: factories of the config.
PLANNERS: dict[str, Callable[[ControllerConfig], Planner]] = {
    "qp": _qp_planner,
    "potential": _potential_planner,
}
