"""The paper's planner as a baseline: gradient descent on the potential J (Algorithm 1).

J(δ) = task + κE + ρ / (w_lim − ‖Γ₆ w‖) (Eqs. 2–11), each term predicted for a small motion δ
from the current measurements with the local model (w(δ) = w_e − K̂δ, E(δ) = E − w_eᵀδ +
½δᵀK_sδ). ∇J is evaluated numerically by central differences, as the paper does, and the
twist is ξ ∝ −∇J, scaled uniformly into the speed bounds. Its barrier can overshoot; the
twist still passes the controller's safety layer (:mod:`safe_manip.safety`), like every motion.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..config import ControllerConfig
from ..spatial import (
    apply_twist,
    pose_error,
    stiffness_alpha,
    symmetric_psd_part,
    weighted_wrench_norm,
)
from .qp import DEFAULT_ALPHA, task_weights

#: Step of the numerical gradient [m or rad].
GRADIENT_STEP = 1e-6


def _limit_length(config: ControllerConfig, alpha: float) -> float:
    """Length [m] of the planning limit's metric: the fixed L, or α̂ as in the paper."""
    return alpha if config.planning.metric == "paper" else config.safety.limit_length


def potential(
    delta: np.ndarray,
    pose: pin.SE3,
    goal: pin.SE3,
    wrench: np.ndarray,
    stiffness: np.ndarray,
    energy: float,
    config: ControllerConfig,
    alpha: float,
) -> float:
    """J after the small motion ``delta`` (6,) [m²]; ``inf`` at or beyond the wrench limit."""
    error = pose_error(apply_twist(pose, delta), goal)
    task = float(np.sum((task_weights(alpha) * error) ** 2))
    K_s = symmetric_psd_part(stiffness)
    predicted_energy = energy - float(wrench @ delta) + 0.5 * float(delta @ K_s @ delta)
    w_lim = (1.0 - config.planning.safety_margin) * config.safety.w_max
    gap = w_lim - weighted_wrench_norm(wrench - stiffness @ delta, _limit_length(config, alpha))
    if gap <= 0.0:
        return float("inf")
    return task + config.planning.kappa * predicted_energy + config.planning.barrier_rho / gap


def potential_twist(
    pose: pin.SE3,
    goal: pin.SE3,
    wrench: np.ndarray,
    stiffness: np.ndarray,
    energy: float,
    config: ControllerConfig,
) -> np.ndarray:
    """ξ = −(task_gain / 2)·∇J, scaled uniformly into the speed bounds (6,) [m/s, rad/s].

    The gain makes ξ ≈ task_gain·e near the goal, as the QP planner's step. At or beyond the
    limit (J infinite) the twist descends ‖Γ₆ w‖ instead.
    """
    alpha = stiffness_alpha(stiffness)
    if not np.isfinite(alpha) or alpha <= 0.0:
        alpha = DEFAULT_ALPHA
    args = (pose, goal, wrench, stiffness, energy, config, alpha)
    gradient = np.zeros(6)
    if np.isfinite(potential(np.zeros(6), *args)):
        for i in range(6):
            e = np.zeros(6)
            e[i] = GRADIENT_STEP
            plus, minus = potential(e, *args), potential(-e, *args)
            if not (np.isfinite(plus) and np.isfinite(minus)):
                gradient = np.zeros(6)
                break
            gradient[i] = (plus - minus) / (2.0 * GRADIENT_STEP)
    if not np.any(gradient):
        # On the barrier: move down the wrench norm, ∇‖Γ₆(w − K̂δ)‖ = −K̂ᵀΓ₆² w / ‖Γ₆ w‖.
        length = _limit_length(config, alpha)
        weights = np.array([1.0, 1.0, 1.0, 1.0 / length, 1.0 / length, 1.0 / length])
        gradient = -stiffness.T @ (weights**2 * wrench)
        gradient /= max(float(np.linalg.norm(gradient)), 1e-12)
    twist = -0.5 * config.planning.task_gain * gradient
    limits = np.array(
        [config.planning.max_linear_speed] * 3 + [config.planning.max_angular_speed] * 3
    )
    peak = float(np.max(np.abs(twist) / limits))
    return twist / peak if peak > 1.0 else twist
