"""The tick QP: one control tick of safe manipulation posed as a convex QP over the twist ξ.

Decision variable x = [ξ; s] (7,): the gripper twist ξ = [v; ω] [m/s, rad/s] (world axes) and a
slack s >= 0 [N] on the wrench limit.

**Objective — a damped Newton step on the paper's J.** The paper (Eqs. 2–10) minimises
J = task + κE + barrier by gradient descent. Over one tick's small motion δ = ξ·dt the task
(Eqs. 3–6) and the elastic energy (Eq. 9) are quadratic to second order:

.. math::

    \\mathrm{task}(\\delta) = \\| W (e - \\delta) \\|^2, \\qquad
    E(\\delta) \\approx E - w_e^T \\delta + \\tfrac12 \\delta^T K_s \\delta,

with e the pose error (rotation vector for the orientation), W = diag(1, 1, 1, α, α, α) and
K_s the symmetric positive-semidefinite part of the stiffness estimate. Their sum has gradient
g = −2W²e − κ w_e and Hessian H = 2W² + κK_s ≻ 0. The tick minimises
½ δᵀ(H + εI)δ + c·gᵀδ with c = min(1, task_gain·dt): a Newton step of length c towards the
minimum of the quadratic model. The closed loop therefore converges, at rate c per tick, to the
stationary point of the paper's J, i.e. the goal offset by κW⁻²w_e/2 (κ is kept small enough
that this bias is far below the goal tolerance). The barrier of Eq. 10 is replaced by the hard
constraint below. Dividing by dt² expresses the objective in ξ.

**Planning limit (Eq. 10), linearised — the estimate's part.** The wrench after the tick is
predicted as w⁺ = w_e − K̂ ξ dt. With h(w) = w_lim − ‖Γ₆ w‖ (w_lim = (1 − margin)·w_max,
Γ₆ = diag(1, 1, 1, 1/L, 1/L, 1/L) with the limit's fixed length L, or 1/α̂ with
``planning.metric = "paper"``, see :func:`~safe_manip.spatial.weighted_wrench_norm`) the row is the
first-order expansion of the discrete-time barrier h(w⁺) >= (1 − γ) h(w_e) about the measured
wrench — the tangent plane of the norm at w_e:

.. math::

    -n^T \\Gamma_6 \\hat K \\xi\\, dt - s \\le \\gamma\\, h(w_e), \\qquad
    n = \\Gamma_6 w_e / \\| \\Gamma_6 w_e \\|.

γ = 1 is the plain limit ‖Γ₆ w⁺‖ <= w_lim. The tangent half-space contains the ball, so alone it
would let ‖Γ₆ w⁺‖ exceed w_lim by the second-order term ‖P⊥ Γ₆ K̂ δ‖² / (2‖Γ₆ w_e‖). A
trust region on the predicted wrench change, ``|Γ₆ K̂ ξ dt|_i <= Δ_w`` per component, bounds that
term by 3Δ_w²/‖Γ₆ w_e‖ (≈ 5e-3 N at the defaults) and keeps every step inside the region where
the linear model is valid. Because each tick re-linearises about the *measured* wrench, model
errors do not accumulate. This row lets a good estimate drive the robot along the limit at
full speed; it is *not* what keeps the environment safe: a wrong K̂ (blind, scaled, stale)
makes it wrong. The guarantee is the safety layer's (:mod:`safe_manip.safety`): from declared
bounds alone it gives a motion budget per tick, which enters here as bounds on the twist
(``twist_limit``).

**Always feasible.** ξ = 0 with s = max(0, −γh) satisfies every row, so the QP is feasible even
when the measured wrench is already above the limit; the exact ℓ1 penalty ρ·s makes the tick
reduce the wrench as fast as the trust region allows instead of failing.

**Speed bounds** ``|v_i| <= v_max``, ``|ω_i| <= ω_max`` are box bounds on ξ. The Newton step's
twist is scaled as a whole to fit them (not clipped per axis), so the gripper moves along a
straight line in pose space.

**Joint limits** (with a robot): ``lower <= M(q) ξ <= upper`` with M the map
:meth:`~safe_manip.arm.Arm.twist_to_qdot` applies, for the joints whose position or speed limit
the tick could reach (:meth:`~safe_manip.arm.Arm.joint_rows`), so the gripper slides along a
joint limit instead of the final scaling stopping it.

**Made of parts.** The objective is the sum of its terms' quadratic models and the rows are the
constraint parts' rows, stacked (:mod:`safe_manip.planning.parts`): the wrench limit, the trust
region and the joint limits above by default, any user part after them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin
import qpsolvers

from .. import kernels
from ..arm import JOINT_ROW_MARGIN
from ..config import ControllerConfig
from ..spatial import pose_error, stiffness_alpha, symmetric_psd_part
from .parts import (
    N_TWIST,
    N_VARS,
    ElasticEnergy,
    JointLimits,
    Objective,
    ObjectiveTerm,
    PoseTask,
    QPConstraint,
    Rows,
    TickState,
    WrenchLimit,
    WrenchTrustRegion,
    task_weights,
)

__all__ = [
    "DEFAULT_ALPHA",
    "N_TWIST",
    "N_VARS",
    "TickQP",
    "assemble_params",
    "build_default_qp",
    "build_qp",
    "default_constraints",
    "default_objectives",
    "one_sided",
    "symmetric_psd_part",
    "task_weights",
]

#: Fallback α [m/rad] when the estimate has no translational or rotational stiffness.
DEFAULT_ALPHA = 0.05


def one_sided(A: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``lower <= A x <= upper`` as ``G x <= h``: the finite upper rows, then the finite lower
    rows negated (rows without a finite bound are left out)."""
    up = np.isfinite(upper)
    low = np.isfinite(lower)
    return np.vstack([A[up], -A[low]]), np.concatenate([upper[up], -lower[low]])


class TickQP(qpsolvers.Problem):
    """One tick's QP: a ``qpsolvers.Problem`` that also carries what it was built from.

    Minimise ½xᵀPx + qᵀx subject to ``rows.lower <= rows.A x <= rows.upper`` and
    lb <= x <= ub over x = [ξ; s]; ``G``, ``h`` are the same rows one-sided
    (:func:`one_sided`). Being a ``qpsolvers.Problem``, it can be re-solved with any backend:
    ``qpsolvers.solve_problem(tick, solver="clarabel")``.

    Attributes:
        rows: the stacked two-sided rows of every constraint part (:class:`Rows`).
        part_rows: the rows of each part, by its name (slices into ``rows``).
        alpha: α used for the weights [m/rad].
        pose_error: e (6,) [m, rad].
        wrench: measured w_e (6,).
        wrench_limit: w_lim = (1 − margin)·w_max [N].
        limit_value: h(w_e) = w_lim − ‖Γ₆ w_e‖ [N] (negative above the limit).
        limit_row: the wrench-limit row a (6,): the constraint is a·ξ − s <= γ·h(w_e).
        wrench_rate: Γ₆ K̂ dt (6, 6): predicted change of Γ₆ w per unit twist [N per m/s].
        trust: Δ_w [N], bound on each component of the predicted change of Γ₆ w per tick.
        gamma: barrier rate γ (1 for the plain limit).
    """

    lb: np.ndarray
    ub: np.ndarray

    def __init__(
        self,
        P: np.ndarray,
        q: np.ndarray,
        rows: Rows,
        lb: np.ndarray,
        ub: np.ndarray,
        *,
        alpha: float,
        pose_error: np.ndarray,
        wrench: np.ndarray,
        wrench_limit: float,
        limit_value: float,
        limit_row: np.ndarray,
        wrench_rate: np.ndarray,
        trust: float,
        gamma: float,
        part_rows: dict[str, slice] | None = None,
    ) -> None:
        # Not qpsolvers.Problem.__init__: its one-sided G, h are made on first use (a tick's
        # solvers take the two-sided rows; recording or a qpsolvers backend asks for G, h).
        self.P, self.q, self.A, self.b, self.lb, self.ub = P, q, None, None, lb, ub
        self.rows = Rows(*(np.asarray(a, dtype=float) for a in rows))
        self._one_sided: tuple[np.ndarray, np.ndarray] | None = None
        self.part_rows = {} if part_rows is None else dict(part_rows)
        self.alpha = alpha
        self.pose_error = pose_error
        self.wrench = wrench
        self.wrench_limit = wrench_limit
        self.limit_value = limit_value
        self.limit_row = limit_row
        self.wrench_rate = wrench_rate
        self.trust = trust
        self.gamma = gamma

    @property
    def G(self) -> np.ndarray:  # type: ignore[override]  # noqa: N802 - qpsolvers' name
        """The rows one-sided, ``G x <= h`` (:func:`one_sided`)."""
        if self._one_sided is None:
            self._one_sided = one_sided(*self.rows)
        return self._one_sided[0]

    @property
    def h(self) -> np.ndarray:  # type: ignore[override]
        """Right-hand side of :attr:`G`."""
        if self._one_sided is None:
            self._one_sided = one_sided(*self.rows)
        return self._one_sided[1]

    @property
    def problem(self) -> qpsolvers.Problem:
        """The plain ``qpsolvers.Problem`` (P, q, G, h, lb, ub), without the extras."""
        return qpsolvers.Problem(self.P, self.q, self.G, self.h, lb=self.lb, ub=self.ub)

    @property
    def twist_lower(self) -> np.ndarray:
        return self.lb[:N_TWIST]

    @property
    def twist_upper(self) -> np.ndarray:
        return self.ub[:N_TWIST]

    def part(self, name: str) -> Rows:
        """The rows of the constraint part ``name``."""
        where = self.part_rows[name]
        return Rows(self.rows.A[where], self.rows.lower[where], self.rows.upper[where])

    def required_slack(self, twist: np.ndarray) -> float:
        """Smallest slack that makes ``twist`` satisfy the wrench-limit row [N]."""
        return max(0.0, float(self.limit_row @ twist) - self.gamma * self.limit_value)

    def predicted_wrench(self, twist: np.ndarray, stiffness: np.ndarray, dt: float) -> np.ndarray:
        """w⁺ = w_e − K̂ ξ dt (6,)."""
        return self.wrench - stiffness @ twist * dt

    def safe_scale(self, twist: np.ndarray, tol: float = 1e-9) -> float:
        """Largest t in [0, 1] such that t·``twist`` is feasible without extra slack.

        Feasible means: inside the box and every part's rows, with the slack that ξ = 0 already
        needs (so a scaled twist never asks for more wrench than standing still). Used to shrink
        a doubtful solver answer and to re-check the twist the joints actually achieve.
        """
        twist = np.asarray(twist, dtype=float)
        if not np.isfinite(twist).all():
            return 0.0
        A, lower, upper = self.rows
        x = np.append(twist, 0.0)
        limit_row, gamma, value = self.limit_row, self.gamma, self.limit_value
        return kernels.verify(A, lower, upper, self.lb, self.ub, limit_row, gamma, value, x, tol)[3]


def default_objectives() -> tuple[ObjectiveTerm, ...]:
    """The paper's objective terms: the pose task and κ × the elastic energy."""
    return (PoseTask(), ElasticEnergy())


def default_constraints(with_robot: bool = True) -> tuple[QPConstraint, ...]:
    """The default constraint parts: planning limit, trust region and (with a robot) joints."""
    parts: tuple[QPConstraint, ...] = (WrenchLimit(), WrenchTrustRegion())
    return (*parts, JointLimits()) if with_robot else parts


def build_qp(
    pose: pin.SE3,
    goal: pin.SE3,
    wrench: np.ndarray,
    stiffness: np.ndarray,
    config: ControllerConfig,
    alpha: float | None = None,
    stiffness_psd: np.ndarray | None = None,
    excitation: np.ndarray | None = None,
    speed_scale: float = 1.0,
    twist_limit: np.ndarray | None = None,
    *,
    robot: Any = None,
    q: np.ndarray | None = None,
    jacobian: np.ndarray | None = None,
    constraints: Sequence[QPConstraint] | None = None,
    objectives: Sequence[ObjectiveTerm] | None = None,
) -> TickQP:
    """Build one tick's QP from its parts (see the module docstring for the formulation).

    Args:
        pose: gripper pose in world.
        goal: goal pose in world.
        wrench: measured w_e (6,) [N, N·m], world axes, about the gripper point.
        stiffness: current estimate K̂ (6, 6), δw_e = −K̂ δξ, world axes; may be asymmetric or
            indefinite (only its symmetric PSD part enters the objective).
        config: controller settings.
        alpha: α [m/rad]; default from ``stiffness`` (Eq. 8), with :data:`DEFAULT_ALPHA` as
            fallback when the estimate has an empty block.
        stiffness_psd: :func:`symmetric_psd_part` of ``stiffness`` if the caller has it
            (saves an eigendecomposition per tick while the estimate does not change).
        excitation: excitation twist ξ_e (6,) [m/s, rad/s] to superpose: the objective's
            minimiser moves by ξ_e, (ξ − ξ_e)ᵀH(ξ − ξ_e)/2 + ..., while every constraint still
            applies to the total twist, so the wrench limit holds with the excitation included.
        speed_scale: fraction in [0, 1] of the speed bounds the twist may use, the excitation
            coming on top; less than 1 while re-identifying K.
        twist_limit: per-axis bounds on ``|ξ_i|`` (6,) [m/s, rad/s] on top of the speed bounds:
            the safety layer's motion budget (:meth:`~safe_manip.safety.WrenchBound.twist_bounds`),
            which every twist, excitation included, must respect.
        robot: the arm (:class:`~safe_manip.arm.Arm`), for parts that need it (joint limits).
        q: (n,) joint angles [rad], with ``robot``.
        jacobian: (6, n) Jacobian at ``q``, with ``robot``.
        constraints: the constraint parts (:class:`~safe_manip.planning.parts.QPConstraint`),
            in row order; default :func:`default_constraints` (joint limits with a robot).
        objectives: the objective terms; default :func:`default_objectives`.

    Returns:
        The tick's :class:`TickQP`.
    """
    if alpha is None:
        alpha = stiffness_alpha(stiffness)
    if not np.isfinite(alpha) or alpha <= 0.0:
        alpha = DEFAULT_ALPHA
    K_s = symmetric_psd_part(stiffness) if stiffness_psd is None else stiffness_psd
    wrench = np.asarray(wrench, dtype=float)

    # The box: speed bounds, within the safety layer's budget. Below full speed it shrinks too
    # (around the excitation): recovering from above the limit with a K̂ known to be wrong must
    # be slow as well.
    v, w = config.planning.max_linear_speed, config.planning.max_angular_speed
    bound = np.array([v, v, v, w, w, w])
    if twist_limit is not None:
        bound = np.minimum(bound, twist_limit)
    shift = np.zeros(N_TWIST) if excitation is None else np.asarray(excitation, dtype=float)
    box = np.minimum(bound, speed_scale * bound + np.abs(shift)) if speed_scale < 1.0 else bound
    state = TickState(
        pose,
        goal,
        wrench,
        stiffness,
        K_s,
        config,
        float(alpha),
        pose_error(pose, goal),
        box,
        robot,
        q,
        jacobian,
    )

    terms = [term.objective(state) for term in (objectives or default_objectives())]
    P, q_cost = _objective(terms, config, bound, shift, speed_scale)
    parts = default_constraints(robot is not None) if constraints is None else constraints
    rows, part_rows = _stack(parts, state)

    limit = state.limit
    ub = np.append(box, np.inf)
    lb = np.append(-box, 0.0)
    return TickQP(
        P,
        q_cost,
        rows,
        lb,
        ub,
        alpha=float(alpha),
        pose_error=state.pose_error,
        wrench=wrench,
        wrench_limit=state.wrench_limit,
        limit_value=limit.limit_value,
        limit_row=limit.row,
        wrench_rate=limit.rate,
        trust=config.planning.wrench_trust_region,
        gamma=limit.gamma,
        part_rows=part_rows,
    )


def build_default_qp(
    pose: pin.SE3,
    goal: pin.SE3,
    wrench: np.ndarray,
    stiffness: np.ndarray,
    config: ControllerConfig,
    alpha: float,
    stiffness_psd: np.ndarray,
    excitation: np.ndarray | None,
    speed_scale: float,
    twist_limit: np.ndarray | None,
    *,
    robot: Any,
    q: np.ndarray,
    jacobian: np.ndarray,
    error: np.ndarray | None = None,
) -> TickQP:
    """:func:`build_qp` with the default parts, fused and compiled (:func:`.kernels.assemble`).

    The same QP as ``build_qp(..., robot=robot, q=q, jacobian=jacobian)`` with the default
    objective terms and constraints (equal to <= 1e-12, ``tests/test_kernels.py``), in one
    compiled call. ``alpha`` and ``stiffness_psd`` are required (the controller has them);
    ``error`` is ``pose_error(pose, goal)`` if the caller has it.
    """
    if not np.isfinite(alpha) or alpha <= 0.0:
        alpha = DEFAULT_ALPHA
    c = config.planning
    length = alpha if c.metric == "paper" else config.safety.limit_length
    wrench_limit = (1.0 - c.safety_margin) * config.safety.w_max
    gamma = 1.0 if c.barrier_gamma is None else c.barrier_gamma
    params = assemble_params(config, speed_scale, length)
    error = pose_error(pose, goal) if error is None else error
    wrench = np.asarray(wrench, dtype=float)
    P, q_cost, A, lower, upper, lb, ub, limit_value = kernels.assemble(
        error,
        wrench,
        np.asarray(stiffness, dtype=float),
        stiffness_psd,
        float(alpha),
        _NO_LIMIT if twist_limit is None else twist_limit,
        _NO_EXCITATION if excitation is None else np.asarray(excitation, dtype=float),
        params,
        robot.velocity_map(q, jacobian=jacobian),
        q,
        robot.q_lower,
        robot.q_upper,
        robot.v_max,
    )
    n = robot.n_joints
    return TickQP(
        P,
        q_cost,
        Rows(A, lower, upper),
        lb,
        ub,
        alpha=float(alpha),
        pose_error=error,
        wrench=wrench,
        wrench_limit=wrench_limit,
        limit_value=limit_value,
        limit_row=A[0, :N_TWIST],
        wrench_rate=A[1 : 1 + N_TWIST, :N_TWIST],
        trust=c.wrench_trust_region,
        gamma=gamma,
        part_rows={
            "wrench_limit": slice(0, 1),
            "trust_region": slice(1, 1 + N_TWIST),
            "joint_limits": slice(1 + N_TWIST, 1 + N_TWIST + n),
        },
    )


def assemble_params(config: ControllerConfig, speed_scale: float, length: float) -> np.ndarray:
    """The scalar settings :func:`~safe_manip.kernels.assemble` takes, in the order of
    :data:`~safe_manip.kernels.PARAMS` (``length``: the planning limit's metric length L, α̂ for
    the paper's metric)."""
    c = config.planning
    return np.array(
        [
            config.dt,
            c.max_linear_speed,
            c.max_angular_speed,
            speed_scale,
            c.kappa,
            c.regularization,
            c.task_gain,
            c.slack_weight,
            (1.0 - c.safety_margin) * config.safety.w_max,
            length,
            config.safety.w_max,
            1.0 if c.barrier_gamma is None else c.barrier_gamma,
            c.wrench_trust_region,
            JOINT_ROW_MARGIN,
        ]
    )


_NO_LIMIT = np.full(N_TWIST, np.inf)
_NO_LIMIT.setflags(write=False)
_NO_EXCITATION = np.zeros(N_TWIST)
_NO_EXCITATION.setflags(write=False)


def _objective(
    terms: list[Objective],
    config: ControllerConfig,
    bound: np.ndarray,
    shift: np.ndarray,
    speed_scale: float,
) -> tuple[np.ndarray, np.ndarray]:
    """P (7, 7) and q (7,) of the Newton step on the terms' summed quadratic model.

    In ξ after dividing by dt²: ½ ξᵀ H ξ + (c/dt) gᵀ ξ + ρ s, H and g the sums of the terms'.
    """
    dt = config.dt
    hessian = sum((term.H for term in terms[1:]), terms[0].H)
    hessian = hessian + config.planning.regularization * np.eye(N_TWIST)
    gradient = sum((term.g for term in terms[1:]), terms[0].g)
    step = min(1.0, config.planning.task_gain * dt)
    P = np.zeros((N_VARS, N_VARS))
    P[:N_TWIST, :N_TWIST] = 0.5 * (hessian + hessian.T)
    # A tiny curvature on the slack makes P positive definite (dual active-set solvers such
    # as quadprog need it) without spoiling the exact ℓ1 penalty.
    P[N_TWIST, N_TWIST] = config.planning.regularization
    # The quadratic's minimiser, the nominal twist ν = −(c/dt) H⁻¹ g, scaled as a whole into
    # the speed bounds (less the excitation's share) rather than clipped per axis by the
    # solver: the gripper then moves straight in pose space, translation and rotation in step,
    # whatever bound binds — and stays on that line when it stops and resumes.
    nominal = -(step / dt) * np.linalg.solve(P[:N_TWIST, :N_TWIST], gradient)
    # (just inside the box, so that the bound is not degenerate-active at the optimum)
    room = np.clip(bound - np.abs(shift), 0.0, speed_scale * bound) * (1.0 - 1e-3)
    peak = np.abs(nominal)
    scale = float(np.min(room[peak > 0] / peak[peak > 0], initial=1.0))
    target = min(1.0, scale) * nominal + shift
    return P, np.concatenate([-(P[:N_TWIST, :N_TWIST] @ target), [config.planning.slack_weight]])


def _stack(parts: Sequence[QPConstraint], state: TickState) -> tuple[Rows, dict[str, slice]]:
    """The parts' rows stacked in order, and each part's slice of them."""
    blocks: list[Rows] = []
    part_rows: dict[str, slice] = {}
    start = 0
    for part in parts:
        block = part.rows(state)
        blocks.append(block)
        part_rows[part.name] = slice(start, start + block.A.shape[0])
        start += block.A.shape[0]
    if not blocks:
        return Rows(np.zeros((0, N_VARS)), np.zeros(0), np.zeros(0)), part_rows
    rows = Rows(
        np.vstack([b.A for b in blocks]),
        np.concatenate([b.lower for b in blocks]),
        np.concatenate([b.upper for b in blocks]),
    )
    return rows, part_rows
