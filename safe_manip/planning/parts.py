"""The parts the tick QP is made of: objective terms and constraints.

Each part is a small object that reads the tick's :class:`TickState` and contributes either a
quadratic model of a cost (:class:`Objective`) or linear rows (:class:`Rows`) over the QP's
variable x = [ξ; s] (the gripper twist [m/s, rad/s], world axes, and the wrench-limit slack
[N]); :func:`~safe_manip.planning.qp.build_qp` stacks them (the pattern of pink's ``Task`` and
``Limit``). A part always returns the same number of rows (a row that cannot bind this tick gets
±inf bounds), so solver workspaces can fix their sparsity pattern once.

Adding a constraint is one class with ``rows(state) -> Rows`` and one entry in the controller's
``constraints`` (``examples/keep_out_plane.py`` shows one). A constraint must keep ξ = 0
feasible (with the slack that standing still needs): the tick QP then always has an answer,
and the safety layer, not the part, decides how far the gripper may move.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin

from ..config import ControllerConfig
from ..exceptions import InvalidArgumentError

__all__ = [
    "N_TWIST",
    "N_VARS",
    "ElasticEnergy",
    "JointLimits",
    "LimitGeometry",
    "Objective",
    "ObjectiveTerm",
    "PoseTask",
    "QPConstraint",
    "Rows",
    "TickState",
    "WrenchLimit",
    "WrenchTrustRegion",
    "task_weights",
]

N_TWIST = 6
N_VARS = 7  # ξ (6) + slack (1)


def task_weights(alpha: float) -> np.ndarray:
    """Diagonal of W = diag(1, 1, 1, α, α, α): orientation errors as lengths (Eq. 6)."""
    return np.array([1.0, 1.0, 1.0, alpha, alpha, alpha])


class Objective(NamedTuple):
    """Quadratic model ½ δᵀ H δ + gᵀ δ of a cost over the tick's motion δ = ξ·dt.

    Attributes:
        H: (6, 6) Hessian, symmetric positive semidefinite.
        g: (6,) gradient at δ = 0.
    """

    H: np.ndarray
    g: np.ndarray


class Rows(NamedTuple):
    """Linear rows ``lower <= A x <= upper`` over x = [ξ; s] (mink's ``Constraint``).

    Attributes:
        A: (m, 7) row matrix.
        lower: (m,) lower bounds (−inf: none).
        upper: (m,) upper bounds (+inf: none).
    """

    A: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


class LimitGeometry(NamedTuple):
    """The planning limit's linearisation at the measured wrench (module docstring of ``qp``).

    Attributes:
        gamma_w: Γ₆ diagonal (6,): [1, 1, 1, 1/L, 1/L, 1/L].
        limit_value: h(w_e) = w_lim − ‖Γ₆ w_e‖ [N].
        rate: Γ₆ K̂ dt (6, 6): predicted change of Γ₆ w per unit twist [N per m/s].
        row: the limit row a = −nᵀ Γ₆ K̂ dt (6,).
        gamma: barrier rate γ.
    """

    gamma_w: np.ndarray
    limit_value: float
    rate: np.ndarray
    row: np.ndarray
    gamma: float


@dataclass(frozen=True)
class TickState:
    """What the parts of one tick may read (nothing in it is changed by a part).

    Attributes:
        pose: gripper pose in world.
        goal: goal pose in world.
        wrench: the wrench w_e the estimate plans on (6,) [N, N·m], world axes.
        stiffness: the estimate K̂ (6, 6).
        stiffness_psd: symmetric PSD part of K̂ (6, 6).
        config: controller settings.
        alpha: α̂ [m/rad] weighing rotations in the objective.
        pose_error: e (6,) [m, rad] from ``pose`` to ``goal``.
        twist_bound: (6,) bounds on ``|ξ_i|`` [m/s, rad/s] the tick's box imposes.
        robot: the arm (:class:`~safe_manip.arm.Arm`), or None when the QP is built alone.
        q: (n,) joint angles [rad], with ``robot``.
        jacobian: (6, n) Jacobian at ``q``, with ``robot``.
    """

    pose: pin.SE3
    goal: pin.SE3
    wrench: np.ndarray
    stiffness: np.ndarray
    stiffness_psd: np.ndarray
    config: ControllerConfig
    alpha: float
    pose_error: np.ndarray
    twist_bound: np.ndarray
    robot: Any = None
    q: np.ndarray | None = None
    jacobian: np.ndarray | None = field(default=None, repr=False)

    @property
    def wrench_limit(self) -> float:
        """w_lim = (1 − margin)·w_max [N]: the planning limit."""
        return (1.0 - self.config.planning.safety_margin) * self.config.safety.w_max

    @cached_property
    def limit(self) -> LimitGeometry:
        """The planning limit's tangent plane at the measured wrench, in its metric."""
        c = self.config
        length = self.alpha if c.planning.metric == "paper" else c.safety.limit_length
        gamma_w = np.array([1.0, 1.0, 1.0, 1.0 / length, 1.0 / length, 1.0 / length])
        weighted = gamma_w * self.wrench
        norm = float(np.linalg.norm(weighted))
        normal = weighted / max(norm, 1e-9 * c.safety.w_max)
        rate = (gamma_w[:, None] * self.stiffness) * c.dt  # Γ₆ K̂ dt
        gamma = 1.0 if c.planning.barrier_gamma is None else c.planning.barrier_gamma
        return LimitGeometry(gamma_w, self.wrench_limit - norm, rate, -(normal @ rate), gamma)


@runtime_checkable
class ObjectiveTerm(Protocol):
    """A cost of the tick's motion, as a quadratic model."""

    def objective(self, state: TickState) -> Objective:
        """The term's :class:`Objective` this tick."""
        ...


@runtime_checkable
class QPConstraint(Protocol):
    """Linear rows on x = [ξ; s]; ξ = 0 must satisfy them (with the slack standing still needs)."""

    @property
    def name(self) -> str:
        """Short identifier (``TickQP.part_rows`` is keyed by it)."""
        ...

    def rows(self, state: TickState) -> Rows:
        """The part's :class:`Rows` this tick (always the same number of rows)."""
        ...


def _rows(A_twist: np.ndarray, lower: Any, upper: Any, slack: Any = 0.0) -> Rows:
    """Rows over ξ (slack column ``slack``)."""
    A = np.zeros((A_twist.shape[0], N_VARS))
    A[:, :N_TWIST] = A_twist
    A[:, N_TWIST] = slack
    m = A.shape[0]
    return Rows(
        A, np.broadcast_to(lower, (m,)).astype(float), np.broadcast_to(upper, (m,)).astype(float)
    )


# ---------------------------------------------------------------------------- objective terms


@dataclass(frozen=True)
class PoseTask:
    """The task of Eqs. 3–6, task(δ) = ‖W (e − δ)‖²: H = 2W², g = −2W²e."""

    def objective(self, state: TickState) -> Objective:
        w2 = task_weights(state.alpha) ** 2
        return Objective(2.0 * np.diag(w2), -2.0 * w2 * state.pose_error)


@dataclass(frozen=True)
class ElasticEnergy:
    """κ times the elastic energy (Eq. 9), E(δ) ≈ E − w_eᵀδ + ½ δᵀK_sδ: H = κK_s, g = −κw_e."""

    def objective(self, state: TickState) -> Objective:
        kappa = state.config.planning.kappa
        return Objective(kappa * state.stiffness_psd, -kappa * state.wrench)


# ---------------------------------------------------------------------------- constraints


@dataclass(frozen=True)
class WrenchLimit:
    """The planning limit (Eq. 10) linearised: a·ξ − s <= γ h(w_e) (one row, with the slack)."""

    name: str = "wrench_limit"

    def rows(self, state: TickState) -> Rows:
        limit = state.limit
        return _rows(limit.row[None, :], -np.inf, limit.gamma * limit.limit_value, slack=-1.0)


@dataclass(frozen=True)
class WrenchTrustRegion:
    """``|Γ₆ K̂ ξ dt|_i <= Δ_w``: the predicted wrench change stays where the linear model holds."""

    name: str = "trust_region"

    def rows(self, state: TickState) -> Rows:
        trust = state.config.planning.wrench_trust_region
        return _rows(state.limit.rate, -trust, trust)


@dataclass(frozen=True)
class JointLimits:
    """Joint position and speed limits as rows on ξ where they can bind
    (:meth:`~safe_manip.arm.Arm.joint_rows`): the gripper slides along a joint limit."""

    name: str = "joint_limits"

    def rows(self, state: TickState) -> Rows:
        robot = state.robot
        if robot is None or state.q is None:
            raise InvalidArgumentError("constraints", "JointLimits needs the tick's robot and q")
        joint = robot.joint_rows(
            state.q, state.config.dt, state.twist_bound, jacobian=state.jacobian
        )
        return _rows(joint.matrix, joint.lower, joint.upper)
