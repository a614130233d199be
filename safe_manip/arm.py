"""Any fixed-base serial arm on Pinocchio: forward kinematics, Jacobian, twist → joint velocity.

An :class:`Arm` is a ``pinocchio.Model`` (built in code, or read from a URDF) and the name of its
end-effector frame, plus an optional tool placement. Everything the controller needs from a robot
goes through it: the tool pose, the ``LOCAL_WORLD_ALIGNED`` Jacobian, joint position and velocity
limits, a conditioning measure and the map from a gripper twist to joint velocities. Twists follow
DESIGN.md section 3: ξ = [v; ω] (6,), the linear velocity of the tool-frame origin and the angular
velocity, both in world axes.

**Redundant arms.** With n > 6 joints the twist fixes q̇ only up to the Jacobian's null space.
:meth:`Arm.twist_to_qdot` realises ξ with the (damped) least-squares q̇ and adds a posture motion
k (q_posture − q) projected onto the null space, scaled into whatever room the speed and position
limits leave. The projection uses the exact null space of J, so the posture motion cannot change
the gripper's twist, and so cannot touch the wrench guarantee (the controller re-checks the twist
J q̇ the joints achieve anyway).

**Joint limits as rows on ξ.** :meth:`Arm.joint_rows` gives, for the joints whose position or
velocity limit the next tick could reach, the linear rows lower <= M(q) ξ <= upper on the twist,
with M the same map :meth:`twist_to_qdot` uses. The tick QP includes them, so the gripper slides
along a joint limit instead of stopping at it.
"""

from __future__ import annotations

import os
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from . import kernels
from ._validation import as_positive, as_se3, as_vector
from .exceptions import InvalidArgumentError

__all__ = ["Arm", "JointRows", "ToolKinematics"]

# Keep q + q̇·dt this far [rad] inside a limit so rounding can never push it past the limit.
_LIMIT_MARGIN = 1e-12
#: A joint-limit row's bounds are moved this much [rad/s] inside the room the joint has, so that a
#: solver answer feasible to its tolerance still fits the final uniform scaling without loss.
JOINT_ROW_MARGIN = 1e-9


def _readonly(values: Any) -> np.ndarray:
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr


class ToolKinematics(NamedTuple):
    """Tool pose and Jacobian computed in one pass.

    Attributes:
        pose: Tool pose in world.
        jacobian: (6, n) ``LOCAL_WORLD_ALIGNED`` Jacobian, rows [v; ω] of the tool origin.
    """

    pose: pin.SE3
    jacobian: np.ndarray


class JointRows(NamedTuple):
    """Joint limits as rows on the twist: ``lower <= matrix @ ξ <= upper``.

    Attributes:
        matrix: (n, 6) map M(q) from ξ to q̇ [rad/s per m/s, rad/s per rad/s].
        lower: (n,) [rad/s]; −inf for a joint whose limits cannot bind this tick.
        upper: (n,) [rad/s]; +inf for a joint whose limits cannot bind this tick.
    """

    matrix: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def _default_length(model: pin.Model, frame_id: int) -> float:
    """Half the summed lengths of the kinematic chain from the first joint to the frame [m]."""
    lengths = 0.0
    joint = model.frames[frame_id].parentJoint
    lengths += float(np.linalg.norm(model.frames[frame_id].placement.translation))
    while model.parents[joint] > 0:
        lengths += float(np.linalg.norm(model.jointPlacements[joint].translation))
        joint = model.parents[joint]
    return max(0.5 * lengths, 1e-3)


class Arm:
    """A fixed-base serial arm (n >= 6 one-degree-of-freedom joints) with a tool frame.

    Instances keep a single ``pinocchio.Data`` and are **not thread-safe**: use one instance per
    thread.

    Args:
        model: the arm's ``pinocchio.Model`` (copied). Fixed base, n >= 6 one-DoF joints
            (revolute or prismatic, ``nq == nv``) once ``locked_joints`` are removed.
        frame: name of the end-effector frame (the flange) in ``model``.
        tool: end-effector frame → tool placement (F/T sensor + gripper); ``None`` = identity.
            The controller works at the tool frame's origin.
        locked_joints: joints to remove from the model, by name, with the value [rad or m] at
            which each is locked (e.g. a gripper's fingers), by ``pin.buildReducedModel``.
        velocity_limit: (n,) joint speed limits [rad/s]; ``None`` reads ``model.velocityLimit``
            (which must then be finite and > 0).
        characteristic_length: L [m] that makes the Jacobian dimensionless for conditioning and
            damping (translational rows divided by L); ``None``: half the summed link lengths from
            the first joint to ``frame``.
        posture: (n,) joint angles [rad] the null-space motion of a redundant arm moves towards;
            ``None``: the middle of the joint limits (unused when n = 6).
        posture_gain: k [1/s] of the posture motion, >= 0 (0 disables it).
        damping_threshold: ε, smallest singular value of the scaled Jacobian below which
            :meth:`twist_to_qdot` starts damping (dimensionless).
        max_damping: λ_max, damping factor reached at an exact singularity (dimensionless).
            With λ_max = ε (default) the gain σ / (σ² + λ²) of every singular direction is
            continuous and never exceeds 1/ε.

    Raises:
        InvalidArgumentError: if the model is not a fixed-base arm of >= 6 one-DoF joints, the
            frame does not exist (the message lists the frames), a limit is missing or invalid,
            or a parameter is out of range.
    """

    def __init__(
        self,
        model: pin.Model,
        frame: str,
        tool: pin.SE3 | None = None,
        *,
        locked_joints: dict[str, float] | None = None,
        velocity_limit: Any = None,
        characteristic_length: float | None = None,
        posture: Any = None,
        posture_gain: float = 1.0,
        damping_threshold: float = 0.05,
        max_damping: float = 0.05,
    ) -> None:
        if not isinstance(model, pin.Model):
            raise InvalidArgumentError("model", f"must be a pinocchio.Model, got {type(model)}")
        model = _locked(pin.Model(model), locked_joints)
        if model.nq != model.nv or model.nv < 6:
            raise InvalidArgumentError(
                "model",
                f"must be a fixed-base arm of >= 6 one-DoF joints (nq == nv >= 6), got "
                f"nq = {model.nq}, nv = {model.nv}",
            )
        for joint in list(model.joints)[1:]:
            if joint.nq != 1:
                raise InvalidArgumentError(
                    "model", f"joint {joint.shortname()} has {joint.nq} coordinates, expected 1"
                )
        if not isinstance(frame, str) or not model.existFrame(frame):
            names = sorted({f.name for f in model.frames})
            raise InvalidArgumentError("frame", f"{frame!r} is not a frame of the model: {names}")
        tool = pin.SE3.Identity() if tool is None else pin.SE3(as_se3(tool, "tool"))
        n = model.nv
        self.model: pin.Model = model
        self.frame: str = frame
        self.frame_id: int = model.getFrameId(frame)
        parent = model.frames[self.frame_id]
        tool_name = "tool" if not model.existFrame("tool") else f"{frame}_tool"
        self.tool_frame_id: int = model.addFrame(
            pin.Frame(
                tool_name,
                parent.parentJoint,
                self.frame_id,
                parent.placement * tool,
                pin.FrameType.OP_FRAME,
            ),
            False,
        )
        self.data: pin.Data = model.createData()
        self._tool = tool
        self._n = n

        lower = np.array(model.lowerPositionLimit, dtype=float)
        upper = np.array(model.upperPositionLimit, dtype=float)
        if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or np.any(lower > upper):
            raise InvalidArgumentError("model", "position limits must satisfy lower <= upper")
        if velocity_limit is None:
            v_max = np.array(model.velocityLimit, dtype=float)
            name = "model.velocityLimit"
        else:
            v_max = as_vector(velocity_limit, "velocity_limit", n)
            name = "velocity_limit"
        if not (np.all(np.isfinite(v_max)) and np.all(v_max > 0.0)):
            raise InvalidArgumentError(name, f"must be finite and > 0 for every joint, got {v_max}")
        self._q_lower = _readonly(lower)
        self._q_upper = _readonly(upper)
        self._v_max = _readonly(v_max)
        self._no_motion = _readonly(np.zeros(n))

        if characteristic_length is None:
            characteristic_length = _default_length(model, self.frame_id)
        self._length = as_positive(characteristic_length, "characteristic_length")
        # diag(1/L, 1/L, 1/L, 1, 1, 1): makes [v; ω] rows commensurable.
        self._row_scale = np.array([1.0 / self._length] * 3 + [1.0] * 3)
        self._row_scale_column = self._row_scale[:, None]
        if posture is None:
            middle = 0.5 * (np.clip(lower, -np.pi, np.pi) + np.clip(upper, -np.pi, np.pi))
            posture = middle
        self._posture = _readonly(as_vector(posture, "posture", n))
        self._posture_gain = as_positive(posture_gain, "posture_gain", allow_zero=True)
        self._damping_threshold = as_positive(damping_threshold, "damping_threshold")
        self._max_damping = as_positive(max_damping, "max_damping")
        self._last_inverse: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike[str],
        frame: str,
        tool: pin.SE3 | None = None,
        **kwargs: Any,
    ) -> Arm:
        """An arm from a URDF file (kinematics and limits only: no meshes are loaded).

        Args:
            path: the ``.urdf`` file.
            frame: the end-effector frame's name.
            tool: end-effector frame → tool placement, ``None`` = identity.
            kwargs: passed to :class:`Arm` (e.g. ``locked_joints``).

        Raises:
            InvalidArgumentError: if the file cannot be read as a URDF, a locked joint does not
                exist, or the arm is invalid (see :class:`Arm`).
        """
        path = os.fspath(path)
        try:
            model = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError, OSError) as exc:
            raise InvalidArgumentError("path", f"cannot read {path!r} as a URDF: {exc}") from exc
        return cls(model, frame, tool, **kwargs)

    # ------------------------------------------------------------------ attributes

    @property
    def n_joints(self) -> int:
        """n, the number of joints (6 for a non-redundant arm)."""
        return self._n

    @property
    def tool(self) -> pin.SE3:
        """End-effector frame → tool placement (a copy)."""
        return self._tool.copy()

    @property
    def q_lower(self) -> np.ndarray:
        """(n,) lower joint limits [rad] (read-only)."""
        return self._q_lower

    @property
    def q_upper(self) -> np.ndarray:
        """(n,) upper joint limits [rad] (read-only)."""
        return self._q_upper

    @property
    def v_max(self) -> np.ndarray:
        """(n,) joint speed limits [rad/s] (read-only)."""
        return self._v_max

    @property
    def characteristic_length(self) -> float:
        """L [m] of the scaled Jacobian diag(1/L, 1/L, 1/L, 1, 1, 1) · J."""
        return self._length

    @property
    def posture(self) -> np.ndarray:
        """(n,) posture [rad] of the null-space motion (read-only)."""
        return self._posture

    @property
    def posture_gain(self) -> float:
        """k [1/s] of the null-space posture motion."""
        return self._posture_gain

    @property
    def damping_threshold(self) -> float:
        """ε of the variable damping (dimensionless)."""
        return self._damping_threshold

    @property
    def max_damping(self) -> float:
        """λ_max of the variable damping (dimensionless)."""
        return self._max_damping

    # ------------------------------------------------------------------ kinematics

    def _q(self, q: Any, name: str = "q") -> np.ndarray:
        return as_vector(q, name, self._n)

    def fk(self, q: Any) -> pin.SE3:
        """Tool pose in world.

        Args:
            q: (n,) joint angles [rad].

        Returns:
            The tool pose (a copy, not a reference into ``data``).

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (n,) vector.
        """
        q = self._q(q)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.SE3(pin.updateFramePlacement(self.model, self.data, self.tool_frame_id))

    def jacobian(self, q: Any) -> np.ndarray:
        """Tool Jacobian, ``LOCAL_WORLD_ALIGNED``.

        Args:
            q: (n,) joint angles [rad].

        Returns:
            (6, n) matrix J with ξ = J q̇, rows [v; ω]: linear velocity [m/s] of the tool
            origin and angular velocity [rad/s], both in world axes.

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (n,) vector.
        """
        return self._jacobian(self._q(q))

    def _jacobian(self, q: np.ndarray) -> np.ndarray:
        # computeFrameJacobian runs forwardKinematics itself and returns a fresh array.
        return np.asarray(
            pin.computeFrameJacobian(
                self.model, self.data, q, self.tool_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
        )

    def fk_and_jacobian(self, q: Any) -> ToolKinematics:
        """Tool pose and Jacobian from a single forward-kinematics pass.

        Args:
            q: (n,) joint angles [rad].

        Returns:
            ``ToolKinematics(pose, jacobian)`` as :meth:`fk` and :meth:`jacobian` would return.

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (n,) vector.
        """
        q = self._q(q)
        J = self._jacobian(q)
        pose = pin.SE3(pin.updateFramePlacement(self.model, self.data, self.tool_frame_id))
        return ToolKinematics(pose, J)

    def qdot_to_twist(self, q: Any, qdot: Any) -> np.ndarray:
        """Tool twist ξ = J(q) q̇.

        Args:
            q: (n,) joint angles [rad].
            qdot: (n,) joint velocities [rad/s].

        Returns:
            (6,) twist [v; ω] [m/s, rad/s] of the tool origin, world axes.

        Raises:
            InvalidArgumentError: If ``q`` or ``qdot`` is not a finite (n,) vector.
        """
        q = self._q(q)
        qdot = self._q(qdot, "qdot")
        return self._jacobian(q) @ qdot

    # ------------------------------------------------------------------ conditioning

    def singular_values(self, q: Any) -> np.ndarray:
        """Singular values of the scaled Jacobian diag(1/L, 1/L, 1/L, 1, 1, 1) · J.

        Translational rows are divided by :attr:`characteristic_length` L so that every row is
        in rad/s per rad/s and the values do not mix units.

        Args:
            q: (n,) joint angles [rad].

        Returns:
            (6,) singular values, descending (dimensionless).

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (n,) vector.
        """
        J_scaled = self._row_scale_column * self._jacobian(self._q(q))
        return np.asarray(np.linalg.svd(J_scaled, compute_uv=False))

    def condition_number(self, q: Any) -> float:
        """Condition number σ_max / σ_min of the scaled Jacobian (see :meth:`singular_values`).

        Args:
            q: (n,) joint angles [rad].

        Returns:
            The condition number (>= 1, ``inf`` at an exact singularity).

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (n,) vector.
        """
        s = self.singular_values(q)
        return float(s[0] / s[-1]) if s[-1] > 0.0 else float("inf")

    def manipulability(self, q: Any) -> float:
        """Yoshikawa manipulability sqrt(det(J_s J_sᵀ)) of the scaled Jacobian.

        Args:
            q: (n,) joint angles [rad].

        Returns:
            The manipulability (>= 0, dimensionless).

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (n,) vector.
        """
        return float(np.prod(self.singular_values(q)))

    def is_singular(self, q: Any, tol: float = 1e-3) -> bool:
        """Whether the smallest singular value of the scaled Jacobian is below ``tol``.

        Args:
            q: (n,) joint angles [rad].
            tol: Threshold on σ_min (dimensionless, > 0).

        Returns:
            ``True`` if σ_min < ``tol``.

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (n,) vector or ``tol`` is not > 0.
        """
        tol = as_positive(tol, "tol")
        return bool(self.singular_values(q)[-1] < tol)

    def within_limits(self, q: Any, tol: float = 0.0) -> bool:
        """Whether every joint is within [q_lower − tol, q_upper + tol].

        Args:
            q: (n,) joint angles [rad].
            tol: Allowed excess [rad], >= 0.

        Returns:
            ``True`` if all joints are within their limits.

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (n,) vector or ``tol`` < 0.
        """
        q = self._q(q)
        tol = as_positive(tol, "tol", allow_zero=True)
        return bool(np.all(q >= self._q_lower - tol) and np.all(q <= self._q_upper + tol))

    # ------------------------------------------------------------------ differential IK

    def _scaled_inverse(self, J_s: np.ndarray) -> np.ndarray:
        """(n, 6) J_sᵀ (J_s J_sᵀ + λ² I)⁻¹, variable damping λ (J_s⁻¹ when λ = 0 and n = 6).

        A tick asks for it twice with the same Jacobian (the QP's joint-limit rows, then
        :meth:`twist_to_qdot`): the last one is kept and reused when J_s is the same.
        """
        last = self._last_inverse
        if last is not None and np.array_equal(J_s, last[0]):
            return last[1]
        inverse = self._compute_scaled_inverse(J_s)
        inverse.setflags(write=False)
        self._last_inverse = (J_s.copy(), inverse)
        return inverse

    def _compute_scaled_inverse(self, J_s: np.ndarray) -> np.ndarray:
        # J_sᵀ (J_s J_sᵀ + λ² I)⁻¹ = V diag(σ / (σ² + λ²)) Uᵀ, without forming the SVD.
        return kernels.damped_inverse(J_s, self._damping_threshold, self._max_damping)

    def velocity_map(self, q: Any, *, jacobian: Any = None) -> np.ndarray:
        """M(q) (n, 6): the joint velocity q̇ = M ξ that :meth:`twist_to_qdot` starts from.

        Damped least squares on the scaled Jacobian (see :meth:`twist_to_qdot`, step 1), before
        any speed or position limit scales it.

        Args:
            q: (n,) joint angles [rad].
            jacobian: the (6, n) Jacobian at ``q`` if already computed.
        """
        J = self._jacobian(self._q(q)) if jacobian is None else np.asarray(jacobian, dtype=float)
        return self._scaled_inverse(self._row_scale_column * J) * self._row_scale

    def joint_rows(self, q: Any, dt: float, twist_bound: Any, *, jacobian: Any = None) -> JointRows:
        """Joint position and velocity limits as rows on the twist, where they can bind.

        Joint i's row is lower_i <= M_i ξ <= upper_i with M = :meth:`velocity_map`, the speed
        limit ±v_max_i and the position room (q_upper_i − q_i)/dt, (q_lower_i − q_i)/dt; a joint
        at or beyond a limit gets 0 on that side (it may stay, or move back inwards). A joint
        whose room cannot be used up by any twist inside ``twist_bound`` (Σ_j ``|M_ij|`` b_j below
        both sides) gets ±inf: its row cannot bind this tick.

        Args:
            q: (n,) joint angles [rad].
            dt: the tick [s], > 0.
            twist_bound: (6,) bounds b on ``|ξ_j|`` [m/s, rad/s] the tick QP already imposes.
            jacobian: the (6, n) Jacobian at ``q`` if already computed.

        Returns:
            :class:`JointRows`.
        """
        q = self._q(q)
        dt = as_positive(dt, "dt")
        bound = np.asarray(twist_bound, dtype=float)
        M = self.velocity_map(q, jacobian=jacobian)
        upper = (
            np.minimum(self._v_max, np.maximum((self._q_upper - q) / dt, 0.0)) - JOINT_ROW_MARGIN
        )
        lower = (
            np.maximum(-self._v_max, np.minimum((self._q_lower - q) / dt, 0.0)) + JOINT_ROW_MARGIN
        )
        upper = np.maximum(upper, 0.0)
        lower = np.minimum(lower, 0.0)
        reach = np.abs(M) @ bound
        free = (reach < upper) & (-reach > lower)
        upper[free] = np.inf
        lower[free] = -np.inf
        return JointRows(M, lower, upper)

    def _null_space_motion(self, q: np.ndarray, J_s: np.ndarray) -> np.ndarray:
        """Posture motion k (q_posture − q) projected onto the exact null space of J."""
        if self._n == 6 or self._posture_gain == 0.0:
            return np.zeros(self._n)
        _, _, vt = np.linalg.svd(J_s)
        basis = vt[6:]  # (n − 6, n): rows span the null space of J_s (and of J)
        return np.asarray(basis.T @ (basis @ (self._posture_gain * (self._posture - q))))

    def twist_to_qdot(
        self,
        q: Any,
        twist: Any,
        dt: float | None = None,
        *,
        jacobian: Any = None,
        check: bool = True,
    ) -> np.ndarray:
        r"""Joint velocity that realises ``twist``, damped near singularities, within limits.

        1. Damped least squares on the scaled Jacobian J_s = S J, S = diag(1/L, 1/L, 1/L, 1, 1, 1)
           (minimises ``|S (J q̇ − ξ)|² + λ² |q̇|²``):

           .. math::
               \dot q = J_s^T (J_s J_s^T + \lambda^2 I)^{-1} S \xi,\qquad
               \lambda^2 = \begin{cases} 0 & \sigma_{min} \ge \varepsilon \\
               (1 - (\sigma_{min}/\varepsilon)^2)\, \lambda_{max}^2 & \text{otherwise}
               \end{cases}

           (variable damping of Nakamura & Hanafusa 1986 / Chiaverini 1997), so q̇ = J⁻¹ξ
           exactly away from singularities (the least-norm q̇ for n > 6).
        2. Uniform scaling of q̇ (direction kept, never per-joint clipping) so that
           ``|q̇_i| <= v_max_i``.
        3. If ``dt`` is given, further uniform scaling so that q + q̇·dt stays within
           [q_lower, q_upper]. A joint at (or beyond) a limit with an outward velocity component
           makes the scale 0: the robot holds still rather than violate the limit. A joint
           already beyond a limit may still move back inwards.
        4. For n > 6, the null-space posture motion (module docstring), scaled into the room
           steps 2–3 leave; it does not change J q̇.

        Use :meth:`qdot_to_twist` to check the twist actually achieved.

        Args:
            q: (n,) joint angles [rad].
            twist: (6,) desired tool twist [v; ω] [m/s, rad/s], world axes.
            dt: Time step [s] over which q̇ will be applied, > 0; ``None`` skips step 3.
            jacobian: Optional (6, n) Jacobian at ``q`` already computed (e.g. by
                :meth:`fk_and_jacobian`) to save a kinematics pass; it is trusted to belong
                to ``q``.
            check: validate the arguments. A control loop that has already validated its
                inputs (and passes ``jacobian``) may skip it on its hot path.

        Returns:
            (n,) joint velocity [rad/s], always finite.

        Raises:
            InvalidArgumentError: If ``q``, ``twist`` or ``jacobian`` is not finite or has the
                wrong shape, or ``dt`` is not > 0.
        """
        n = self._n
        if check or jacobian is None:
            q = self._q(q)
            twist = as_vector(twist, "twist", 6)
            if dt is not None:
                dt = as_positive(dt, "dt")
        if jacobian is None:
            J = self._jacobian(q)
        else:
            J = np.asarray(jacobian, dtype=float)
            if check and (J.shape != (6, n) or not np.all(np.isfinite(J))):
                raise InvalidArgumentError(
                    "jacobian", f"must be a finite (6, {n}) array, got shape {J.shape}"
                )
        q = np.asarray(q, dtype=float)
        J_s = self._row_scale_column * J
        twist_scaled = self._row_scale * twist
        # Everything below is linear in ξ up to the final magnitude: work on a unit-size ξ so
        # that no intermediate overflows, then choose the magnitude.
        magnitude = float(np.abs(twist_scaled).max())
        qdot = np.zeros(n)
        if magnitude > 0.0:
            direction = self._scaled_inverse(J_s) @ (twist_scaled / magnitude)
            scale = self._room(q, direction, magnitude, dt)
            qdot = scale * direction
        if n > 6:
            extra = self._null_space_motion(q, J_s)
            if np.any(extra):
                qdot = qdot + self._room(q, extra, 1.0, dt, start=qdot) * extra
        return qdot

    def _room(
        self,
        q: np.ndarray,
        direction: np.ndarray,
        wanted: float,
        dt: float | None,
        start: np.ndarray | None = None,
    ) -> float:
        """Largest s in [0, wanted] with start + s·direction within the speed (and, given dt,
        position) limits; start (default 0) is itself within them."""
        base = self._no_motion if start is None else start
        return float(
            kernels.joint_room(
                q,
                direction,
                wanted,
                0.0 if dt is None else dt,
                base,
                self._q_lower,
                self._q_upper,
                self._v_max,
                _LIMIT_MARGIN,
            )
        )


def _locked(model: pin.Model, locked_joints: dict[str, float] | None) -> pin.Model:
    """``model`` with ``locked_joints`` (name → value) removed by ``pin.buildReducedModel``."""
    if not locked_joints:
        return model
    if not isinstance(locked_joints, dict):
        raise InvalidArgumentError("locked_joints", "must be a dict of joint name → value")
    q_ref = pin.neutral(model)
    ids = []
    for name, value in locked_joints.items():
        if not model.existJointName(name):
            names = [n for n in model.names][1:]
            raise InvalidArgumentError("locked_joints", f"{name!r} is not a joint: {names}")
        joint_id = model.getJointId(name)
        ids.append(joint_id)
        joint = model.joints[joint_id]
        if joint.nq != 1:
            raise InvalidArgumentError("locked_joints", f"{name!r} is not a one-DoF joint")
        as_positive(abs(value), f"locked_joints[{name!r}]", allow_zero=True)  # finite
        q_ref[joint.idx_q] = float(value)
    return pin.buildReducedModel(model, ids, q_ref)
