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
``planning_metric="paper"``, see :func:`~safe_manip.spatial.weighted_wrench_norm`) the row is the
first-order expansion of the discrete-time barrier h(w⁺) >= (1 − γ) h(w_e) about the measured
wrench — the tangent plane of the norm at w_e:

.. math::

    -n^T \\Gamma_6 \\hat K \\xi\\, dt - s \\le \\gamma\\, h(w_e), \\qquad
    n = \\Gamma_6 w_e / \\| \\Gamma_6 w_e \\|.

γ = 1 is the plain limit ‖Γ₆ w⁺‖ <= w_lim. The tangent half-space contains the ball, so alone it
would let ‖Γ₆ w⁺‖ exceed w_lim by the second-order term ‖P⊥ Γ₆ K̂ δ‖² / (2‖Γ₆ w_e‖). A
trust region on the predicted wrench change, |Γ₆ K̂ ξ dt|_i <= Δ_w per component, bounds that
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

**Speed bounds** |v_i| <= v_max, |ω_i| <= ω_max are box bounds on ξ. The Newton step's
twist is scaled as a whole to fit them (not clipped per axis), so the gripper moves along a
straight line in pose space.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import qpsolvers

from ..config import ControllerConfig
from ..spatial import pose_error, stiffness_alpha

N_TWIST = 6
N_VARS = 7  # ξ (6) + slack (1)
N_ROWS = 1 + N_TWIST  # wrench limit + wrench-change trust region (two-sided in OSQP form)

#: Fallback α [m/rad] when the estimate has no translational or rotational stiffness.
DEFAULT_ALPHA = 0.05


def symmetric_psd_part(K: np.ndarray) -> np.ndarray:
    """K_s: the symmetric part of K with negative eigenvalues clipped to zero (6, 6)."""
    sym = 0.5 * (K + K.T)
    values, vectors = np.linalg.eigh(sym)
    return (vectors * np.maximum(values, 0.0)) @ vectors.T  # = np.clip(values, 0, None)


def task_weights(alpha: float) -> np.ndarray:
    """Diagonal of W = diag(1, 1, 1, α, α, α): orientation errors as lengths (Eq. 6)."""
    return np.array([1.0, 1.0, 1.0, alpha, alpha, alpha])


class TickQP(qpsolvers.Problem):
    """One tick's QP: a ``qpsolvers.Problem`` that also carries what it was built from.

    Minimise ½xᵀPx + qᵀx subject to Gx <= h and lb <= x <= ub over x = [ξ; s]. Being a
    ``qpsolvers.Problem``, it can be re-solved with any backend:
    ``qpsolvers.solve_problem(tick, solver="clarabel")``.

    Attributes:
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

    G: np.ndarray
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    def __init__(
        self,
        P: np.ndarray,
        q: np.ndarray,
        G: np.ndarray,
        h: np.ndarray,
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
    ) -> None:
        super().__init__(P, q, G, h, lb=lb, ub=ub)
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
    def problem(self) -> qpsolvers.Problem:
        """The plain ``qpsolvers.Problem`` (P, q, G, h, lb, ub), without the extras."""
        return qpsolvers.Problem(self.P, self.q, self.G, self.h, lb=self.lb, ub=self.ub)

    @property
    def twist_lower(self) -> np.ndarray:
        return self.lb[:N_TWIST]

    @property
    def twist_upper(self) -> np.ndarray:
        return self.ub[:N_TWIST]

    def required_slack(self, twist: np.ndarray) -> float:
        """Smallest slack that makes ``twist`` satisfy the wrench-limit row [N]."""
        return max(0.0, float(self.limit_row @ twist) - self.gamma * self.limit_value)

    def predicted_wrench(self, twist: np.ndarray, stiffness: np.ndarray, dt: float) -> np.ndarray:
        """w⁺ = w_e − K̂ ξ dt (6,)."""
        return self.wrench - stiffness @ twist * dt

    def safe_scale(self, twist: np.ndarray, tol: float = 1e-9) -> float:
        """Largest t in [0, 1] such that t·``twist`` is feasible without extra slack.

        Feasible means: inside the speed bounds and the trust region, and the wrench-limit row
        holds with the slack that ξ = 0 already needs (so a scaled twist never asks for more
        wrench than standing still). Used to shrink a doubtful solver answer and to re-check
        the twist the joints actually achieve.
        """
        if not np.isfinite(twist).all():
            return 0.0
        t = 1.0
        over = twist > self.twist_upper + tol
        under = twist < self.twist_lower - tol
        if over.any():
            t = min(t, float(np.min(self.twist_upper[over] / twist[over])))
        if under.any():
            t = min(t, float(np.min(self.twist_lower[under] / twist[under])))
        rate = self.wrench_rate @ twist
        peak = float(np.abs(rate).max())
        if peak > self.trust + tol:
            t = min(t, self.trust / peak)
        demand = float(self.limit_row @ twist)  # predicted growth of ‖Γ₆ w‖ per tick [N]
        allowance = max(0.0, self.gamma * self.limit_value)
        if demand > allowance + tol:
            t = min(t, allowance / demand)
        return max(0.0, t)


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
) -> TickQP:
    """Build one tick's QP (see the module docstring for the formulation).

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
        twist_limit: per-axis bounds on |ξ_i| (6,) [m/s, rad/s] on top of the speed bounds:
            the safety layer's motion budget (:meth:`~safe_manip.safety.WrenchBound.twist_bounds`),
            which every twist, excitation included, must respect.

    Returns:
        The tick's :class:`TickQP`.
    """
    if alpha is None:
        alpha = stiffness_alpha(stiffness)
    if not np.isfinite(alpha) or alpha <= 0.0:
        alpha = DEFAULT_ALPHA
    dt = config.dt
    weights = task_weights(alpha)
    error = pose_error(pose, goal)
    K_s = symmetric_psd_part(stiffness) if stiffness_psd is None else stiffness_psd

    # Objective, in ξ after dividing by dt²: ½ ξᵀ H ξ + (c/dt) gᵀ ξ + ρ s.
    hessian = 2.0 * np.diag(weights**2) + config.kappa * K_s
    hessian += config.regularization * np.eye(N_TWIST)
    gradient = -2.0 * weights**2 * error - config.kappa * wrench
    step = min(1.0, config.task_gain * dt)
    P = np.zeros((N_VARS, N_VARS))
    P[:N_TWIST, :N_TWIST] = 0.5 * (hessian + hessian.T)
    # A tiny curvature on the slack makes P positive definite (dual active-set solvers such
    # as quadprog need it) without spoiling the exact ℓ1 penalty.
    P[N_TWIST, N_TWIST] = config.regularization
    # The quadratic's minimiser, the nominal twist ν = −(c/dt) H⁻¹ g, scaled as a whole into
    # the speed bounds (less the excitation's share) rather than clipped per axis by the
    # solver: the gripper then moves straight in pose space, translation and rotation in step,
    # whatever bound binds — and stays on that line when it stops and resumes.
    v, w = config.max_linear_speed, config.max_angular_speed
    bound = np.array([v, v, v, w, w, w])
    if twist_limit is not None:
        bound = np.minimum(bound, twist_limit)
    shift = np.zeros(N_TWIST) if excitation is None else np.asarray(excitation, dtype=float)
    nominal = -(step / dt) * np.linalg.solve(P[:N_TWIST, :N_TWIST], gradient)
    # (just inside the box, so that the bound is not degenerate-active at the optimum)
    room = np.clip(bound - np.abs(shift), 0.0, speed_scale * bound) * (1.0 - 1e-3)
    peak = np.abs(nominal)
    scale = float(np.min(room[peak > 0] / peak[peak > 0], initial=1.0))
    target = min(1.0, scale) * nominal + shift
    q = np.concatenate([-(P[:N_TWIST, :N_TWIST] @ target), [config.slack_weight]])

    # Planning limit: tangent plane of ‖Γ w‖ at the measured wrench, in the limit's fixed
    # metric (or, to reproduce the paper, its Γ₆ with α̂).
    length = alpha if config.planning_metric == "paper" else config.limit_length
    gamma_w = np.array([1.0, 1.0, 1.0, 1.0 / length, 1.0 / length, 1.0 / length])
    weighted = gamma_w * wrench
    norm = float(np.linalg.norm(weighted))
    w_lim = (1.0 - config.safety_margin) * config.w_max
    limit_value = w_lim - norm
    normal = weighted / max(norm, 1e-9 * config.w_max)
    rate = (gamma_w[:, None] * stiffness) * dt  # Γ₆ K̂ dt
    limit_row = -(normal @ rate)
    gamma = 1.0 if config.barrier_gamma is None else config.barrier_gamma
    trust = config.wrench_trust_region

    G = np.zeros((1 + 2 * N_TWIST, N_VARS))
    h = np.zeros(1 + 2 * N_TWIST)
    G[0, :N_TWIST] = limit_row
    G[0, N_TWIST] = -1.0
    h[0] = gamma * limit_value
    G[1 : 1 + N_TWIST, :N_TWIST] = rate
    G[1 + N_TWIST :, :N_TWIST] = -rate
    h[1:] = trust

    # Below full speed the box shrinks too (around the excitation): recovering from above the
    # limit with a K̂ known to be wrong must be slow as well.
    box = np.minimum(bound, speed_scale * bound + np.abs(shift)) if speed_scale < 1.0 else bound
    ub = np.append(box, np.inf)
    lb = np.append(-box, 0.0)
    return TickQP(
        P,
        q,
        G,
        h,
        lb,
        ub,
        alpha=float(alpha),
        pose_error=error,
        wrench=np.asarray(wrench, dtype=float),
        wrench_limit=w_lim,
        limit_value=limit_value,
        limit_row=limit_row,
        wrench_rate=rate,
        trust=trust,
        gamma=gamma,
    )
