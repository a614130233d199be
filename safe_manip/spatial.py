"""Spatial conventions of safe-manip (DESIGN.md section 3) on top of ``pinocchio.SE3``.

Every vector here is expressed in world (or task-frame) axes, about the gripper point unless a
function says otherwise:

- twist ξ = [v; ω] (6,): linear velocity of the reference point and angular velocity
  (Pinocchio's ``LOCAL_WORLD_ALIGNED``); a small motion is δξ = ξ·dt.
- wrench w = [f; m] (6,): force and moment about the reference point that the environment
  exerts on the gripper.
- stiffness K (6, 6): δw = −K δξ, positive for a restoring environment.

A pose moves by a small motion δξ as p ← p + δp, R ← exp(δθ) R (rotation applied in world axes).

Screw moves and rotations are Pinocchio's own (``pin.Motion`` / ``pin.Force`` acted on by an
``SE3``, its action matrices, ``pin.skew``): a twist is a ``pin.Motion`` [v; ω] and a wrench a
``pin.Force`` [f; m], both in Plücker order as here. A change of reference point is the pure
translation ``SE3(I, a − b)``, a change of axes the pure rotation ``SE3(R, 0)``.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

#: Δ = [[0, I], [I, 0]]: the reciprocal product of screws, w·t = wᵀ Δ t in Plücker order.
DELTA = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])
DELTA.setflags(write=False)


_EYE3 = np.eye(3)
_EYE3.setflags(write=False)
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


def _translation(offset: np.ndarray) -> pin.SE3:
    """SE3(I, a − b) for ``offset`` = a − b: frame "a" seen from frame "b", same axes.

    It carries wrenches about a to b (``act``) and twists about b to a (``actInv``).
    """
    return pin.SE3(_EYE3, np.asarray(offset, dtype=float))


def _rotation(rotation: np.ndarray) -> pin.SE3:
    """SE3(R, 0): new axes from old for the rotation ``rotation`` (old → new), same point."""
    return pin.SE3(np.asarray(rotation, dtype=float), _ZERO3)


def _transport(K: np.ndarray, frame: pin.SE3) -> np.ndarray:
    """Stiffness in new coordinates: K' = X* K X⁻¹ (6, 6) for ``frame`` = SE3 new ← old.

    Wrenches move with the dual action X* (``toDualActionMatrix``), twists with the action X,
    so δw' = X* δw = −X* K X⁻¹ δξ'. Only the congruence: a preload's geometric term is the
    caller's (see :func:`shift_stiffness`).
    """
    return frame.toDualActionMatrix() @ np.asarray(K, dtype=float) @ frame.toActionMatrixInverse()


def apply_twist(pose: pin.SE3, twist: np.ndarray, dt: float = 1.0) -> pin.SE3:
    """Move ``pose`` by the twist ``twist`` [m/s, rad/s] held for ``dt`` [s].

    Translation moves the reference point in world axes; rotation is applied on the left
    (world axes), so this is exactly the motion whose velocity Pinocchio reports in
    ``LOCAL_WORLD_ALIGNED``.
    """
    delta = np.asarray(twist, dtype=float) * dt
    return pin.SE3(pin.exp3(delta[3:]) @ pose.rotation, pose.translation + delta[:3])


def pose_error(pose: pin.SE3, goal: pin.SE3) -> np.ndarray:
    """Pose error ζ_d = [r_g − r; φ] (6,) with exp(φ) R = R_g (rotation vector, world axes).

    The paper (Eqs. 4–5) uses the quaternion vector part of q⁻¹ q_g; the rotation vector has the
    same direction, is exact for large errors, and is what a twist integrates to: moving by
    ``apply_twist(pose, pose_error(pose, goal))`` lands on ``goal``.
    """
    dp = goal.translation - pose.translation
    dtheta = pin.log3(goal.rotation @ pose.rotation.T)
    return np.concatenate([dp, dtheta])


def stiffness_alpha(K: np.ndarray, floor: float = 1e-12) -> float:
    """Length scale α = sqrt(k_θ / k_x) [m/rad] of Eq. 8.

    k_x and k_θ are the Frobenius norms of the translational (upper-left) and rotational
    (lower-right) blocks of ``K``. Returns ``nan`` if either block is (numerically) zero, so the
    caller decides on a fallback rather than silently dividing by zero.
    """
    # Frobenius norms as np.linalg.norm computes them (sqrt of the dot of the raveled block).
    translational = K[:3, :3].ravel(order="K")
    rotational = K[3:, 3:].ravel(order="K")
    k_x = math.sqrt(float(translational @ translational))
    k_theta = math.sqrt(float(rotational @ rotational))
    if k_x <= floor or k_theta <= floor:
        return float("nan")
    return float(np.sqrt(k_theta / k_x))


def weighted_wrench_norm(wrench: np.ndarray, alpha: float) -> float:
    """‖Γ₆ w‖ = ‖[f; m / α]‖ [N]: moments turned into equivalent forces.

    The paper's Eq. 11 writes Γ₆ = diag(1, 1, 1, α, α, α); with α = sqrt(k_θ/k_x) [m/rad] that
    multiplies N·m by m and is not a force. Dividing by α (N·m → N) is the dimensionally
    consistent reading and is used throughout safe-manip.
    """
    w = np.asarray(wrench, dtype=float)
    return float(np.sqrt(w[:3] @ w[:3] + (w[3:] @ w[3:]) / alpha**2))


def wrench_weights(alpha: float) -> np.ndarray:
    """Diagonal of Γ₆ as used here: [1, 1, 1, 1/α, 1/α, 1/α] (6,)."""
    return np.array([1.0, 1.0, 1.0, 1.0 / alpha, 1.0 / alpha, 1.0 / alpha])


def shift_wrench(wrench: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Move a wrench's reference point: w about point a → w about point b.

    ``SE3(I, a − b).act(pin.Force(w))``.

    Args:
        wrench: [f; m] about point a (6,) [N, N·m].
        offset: a − b, from the new reference point b to the old one a (3,) [m].

    Returns:
        [f; m + (a − b) × f] (6,).
    """
    return _translation(offset).act(pin.Force(np.asarray(wrench, dtype=float))).vector


def shift_twist(twist: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Move a twist's reference point on the same rigid body: ξ about b → ξ about a.

    ``SE3(I, a − b).actInv(pin.Motion(ξ))``.

    Args:
        twist: [v_b; ω] (6,).
        offset: a − b (3,) [m].

    Returns:
        [v_b + ω × (a − b); ω] (6,).
    """
    return _translation(offset).actInv(pin.Motion(np.asarray(twist, dtype=float))).vector


def twist_shift_matrix(offset: np.ndarray) -> np.ndarray:
    """X (6, 6) with ξ_a = X ξ_b for ``offset`` = a − b; wrenches move as w_b = Xᵀ w_a.

    ``SE3(I, a − b).toActionMatrixInverse()`` = [[I, −[a − b]×], [0, I]].
    """
    return _translation(offset).toActionMatrixInverse()


def shift_stiffness(
    K: np.ndarray, offset: np.ndarray, wrench: np.ndarray | None = None
) -> np.ndarray:
    """Express a stiffness about another point of the same body.

    .. math::

        K_b = X^T K_a X - \\begin{bmatrix} 0 & 0 \\\\ 0 & [f]_\\times [a-b]_\\times \\end{bmatrix}

    with X = :func:`twist_shift_matrix` (Xᵀ is the dual action matrix of SE3(I, a − b)). The
    second term is the geometric stiffness of the preload: the lever arm a − b rotates with
    the body, so a force f already acting at a changes its moment about b. Without ``wrench``
    (an unloaded body) only the congruence is applied.

    Args:
        K: stiffness about point a (6, 6), δw_a = −K δξ_a.
        offset: a − b (3,) [m], world axes.
        wrench: the wrench about a at this pose (6,); only its force matters.

    Returns:
        Stiffness about point b (6, 6).
    """
    o = np.asarray(offset, dtype=float)
    K_b = _transport(K, _translation(o))
    if wrench is not None:
        f = np.asarray(wrench, dtype=float)[:3]
        rotational = K_b[3:, 3:]  # a view: subtract in place
        rotational -= pin.skew(f) @ pin.skew(o)
    return K_b


def rotate_stiffness(K: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Change the axes of a stiffness: K' = B K Bᵀ with B = diag(R, R); R maps old to new axes.

    B and Bᵀ are the action matrices of SE3(R, 0) (dual and inverse).
    """
    return _transport(K, _rotation(rotation))


def rotate_screw(vector: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Change the axes of a twist or wrench (6,) by the rotation ``rotation`` (old → new).

    ``SE3(R, 0).act``: [R v; R ω]. Without a translation a motion and a force move alike.
    """
    return _rotation(rotation).act(pin.Motion(np.asarray(vector, dtype=float))).vector


def symmetric_psd_part(K: np.ndarray) -> np.ndarray:
    """K_s: the symmetric part of K with negative eigenvalues clipped to zero (6, 6).

    The nearest symmetric positive-semidefinite matrix to K in the Frobenius norm: symmetrise,
    then clip the eigenvalues at 0. The one implementation of this projection (the QP's energy
    term, the RLS estimator's ``"psd"`` projection).
    """
    sym = 0.5 * (K + K.T)
    values, vectors = np.linalg.eigh(sym)
    return (vectors * np.maximum(values, 0.0)) @ vectors.T  # = np.clip(values, 0, None)
