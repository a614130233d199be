"""The PUMA 560 as a Pinocchio model: forward kinematics, Jacobian, twist → joint velocity.

The model is Corke's standard-DH PUMA 560 (Robotics Toolbox for Python,
``roboticstoolbox/models/DH/Puma560.py``; Corke & Armstrong-Hélouvry, ICRA 1994), built
programmatically in Pinocchio. Twists follow DESIGN.md section 3: ξ = [v; ω] (6,), the linear
velocity of the tool-frame origin and the angular velocity, both in world axes
(``LOCAL_WORLD_ALIGNED``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from ._validation import as_positive, as_se3, as_vector
from .exceptions import InvalidArgumentError

__all__ = ["CHARACTERISTIC_LENGTH", "Puma560", "ToolKinematics", "default_tool"]

_DEG = np.pi / 180.0
_INCH = 0.0254  # [m]

# Standard DH parameters and link dynamics of RTB's Puma560 (SI units, all joint offsets 0).
# COM and inertia (about the COM) are expressed in DH link frame i.
_DH_D = (26.45 * _INCH, 0.0, 0.15005, 0.4318, 0.0, 0.0)  # [m]; d1 = pedestal height
_DH_A = (0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0)  # [m]
_DH_ALPHA = (np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0)  # [rad]
_LINK_MASS = (0.0, 17.4, 4.8, 0.82, 0.34, 0.09)  # [kg]
_LINK_COM = (  # [m], in DH frame i
    (0.0, 0.0, 0.0),
    (-0.3638, 0.006, 0.2275),
    (-0.0203, -0.0141, 0.070),
    (0.0, 0.019, 0.0),
    (0.0, 0.0, 0.0),
    (0.0, 0.0, 0.032),
)
_LINK_INERTIA = (  # [kg m²] principal moments Ixx, Iyy, Izz about the COM (products are all 0)
    (0.0, 0.35, 0.0),
    (0.13, 0.524, 0.539),
    (0.066, 0.086, 0.0125),
    (1.8e-3, 1.3e-3, 1.8e-3),
    (0.3e-3, 0.4e-3, 0.3e-3),
    (0.15e-3, 0.15e-3, 0.04e-3),
)
_MOTOR_INERTIA = (200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6)  # Jm [kg m²], motor side
_GEAR_RATIO = (-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686)  # G

# Joint limits as printed by the PyPI release roboticstoolbox-python 1.x (Wang & Chen 1991); the
# newest repository file uses ±160, ±110, ±135, ±266, ±100, ±266 deg instead.
_Q_LOWER = np.array([-160.0, -45.0, -225.0, -110.0, -100.0, -266.0]) * _DEG  # [rad]
_Q_UPPER = np.array([160.0, 225.0, 45.0, 170.0, 100.0, 266.0]) * _DEG  # [rad]

# Joint speed limits. RTB carries none and we found no primary Unimation source we could verify,
# so these are a deliberately conservative choice (well below the PUMA's rated speeds) for slow,
# force-limited manipulation: 1 rad/s on the arm joints, 2 rad/s on the wrist.
_V_MAX = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])  # [rad/s]

#: Characteristic length L [m] (a2 = d4 = 0.4318 m, upper arm and forearm) that makes the
#: Jacobian dimensionless for conditioning and damping: translational rows are divided by L.
CHARACTERISTIC_LENGTH = 0.4318

# Keep q + q̇·dt this far [rad] inside a limit so rounding can never push it past the limit.
_LIMIT_MARGIN = 1e-12


def _readonly(values: Any) -> np.ndarray:
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr


_QZ = _readonly(np.zeros(6))
_QR = _readonly([0.0, np.pi / 2, -np.pi / 2, 0.0, 0.0, 0.0])
_QS = _readonly([0.0, 0.0, -np.pi / 2, 0.0, 0.0, 0.0])
_QN = _readonly([0.0, np.pi / 4, -np.pi, 0.0, np.pi / 4, 0.0])

#: Flange rotation at qn (world ← flange); the default tool undoes it.
_R_FLANGE_QN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _dh_constant(i: int) -> pin.SE3:
    """Constant part Tz(d_i)·Tx(a_i)·Rx(α_i) of the standard-DH link transform of link i."""
    ca, sa = np.cos(_DH_ALPHA[i]), np.sin(_DH_ALPHA[i])
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    return pin.SE3(rotation, np.array([_DH_A[i], 0.0, _DH_D[i]]))


def default_tool() -> pin.SE3:
    """Flange → tool placement of the default tool (F/T sensor + gripper).

    Translation 0.10 m along the flange z axis; rotation R_qnᵀ, where R_qn is the flange rotation
    at ``qn``, so that at ``qn`` the tool axes coincide with the world axes.
    """
    return pin.SE3(_R_FLANGE_QN.T.copy(), np.array([0.0, 0.0, 0.10]))


def _build_model() -> tuple[pin.Model, int]:
    """Build the Pinocchio model; return it with the id of the ``flange`` frame."""
    model = pin.Model()
    model.name = "puma560"
    parent = 0
    previous_frame = 0  # universe
    # Revolute joint i turns about z of DH frame i−1: joint 1 sits at the base origin, joint i+1
    # at DH frame i, i.e. Tz(d_i)Tx(a_i)Rx(α_i) after joint i.
    placement = pin.SE3.Identity()
    big = np.full(1, 1e10)  # effort limits are unknown: effectively unlimited
    for i in range(6):
        joint_id = model.addJoint(
            parent,
            pin.JointModelRZ(),
            placement,
            f"joint{i + 1}",
            big,
            _V_MAX[i : i + 1].copy(),
            _Q_LOWER[i : i + 1].copy(),
            _Q_UPPER[i : i + 1].copy(),
        )
        joint_frame = model.addJointFrame(joint_id, previous_frame)
        # Link i's body frame is DH frame i, where RTB gives its COM and inertia.
        link_frame = _dh_constant(i)
        inertia = pin.Inertia(
            _LINK_MASS[i], np.array(_LINK_COM[i]), np.diag(np.array(_LINK_INERTIA[i]))
        )
        model.appendBodyToJoint(joint_id, inertia, link_frame)
        previous_frame = model.addBodyFrame(f"link{i + 1}", joint_id, link_frame, joint_frame)
        parent = joint_id
        placement = link_frame
    # Flange = DH frame 6.
    flange_id = model.addFrame(
        pin.Frame("flange", parent, previous_frame, placement, pin.FrameType.OP_FRAME),
        False,
    )
    # Armature reflected through the gear train, as RTB's rne adds Jm·G²·q̈.
    model.armature = np.array(_MOTOR_INERTIA) * np.array(_GEAR_RATIO) ** 2  # [kg m²]
    return model, flange_id


class ToolKinematics(NamedTuple):
    """Tool pose and Jacobian computed in one pass.

    Attributes:
        pose: Tool pose in world.
        jacobian: (6, 6) ``LOCAL_WORLD_ALIGNED`` Jacobian, rows [v; ω] of the tool origin.
    """

    pose: pin.SE3
    jacobian: np.ndarray


class Puma560:
    """Unimation PUMA 560 (Corke's standard-DH model) with a tool frame, on Pinocchio.

    Gravity is Pinocchio's default, −9.81 m/s² along world z. The armature Jm·G² of each motor
    is in ``model.armature`` (used by RNEA/CRBA); friction is not modelled.

    Frames: ``flange`` is DH frame 6; ``tool`` = flange · ``tool``. The tool frame carries no
    inertia, so the dynamics do not depend on it.

    Instances keep a single ``pinocchio.Data`` and are **not thread-safe**: use one instance
    per thread.

    Args:
        tool: Flange → tool placement. ``None`` selects the default tool: translation
            [0, 0, 0.10] m along the flange z axis (F/T sensor + gripper) and rotation R_qnᵀ,
            where R_qn = [[0, 0, 1], [0, 1, 0], [−1, 0, 0]] is the flange rotation at ``qn``, so
            that at ``qn`` the tool axes coincide with the world axes.
            ``pin.SE3.Identity()`` gives the bare DH end effector.
        damping_threshold: ε, smallest singular value of the scaled Jacobian below which
            ``twist_to_qdot`` starts damping (dimensionless). The default 0.05 corresponds
            to |q5| ≈ 0.08 rad near ``qn``.
        max_damping: λ_max, damping factor reached at an exact singularity (dimensionless).
            With λ_max = ε (default) the gain σ / (σ² + λ²) of every singular direction is
            continuous and never exceeds 1/ε.

    Raises:
        InvalidArgumentError: If ``tool`` is not a valid ``pinocchio.SE3`` or a damping
            parameter is not positive.
    """

    def __init__(
        self,
        tool: pin.SE3 | None = None,
        *,
        damping_threshold: float = 0.05,
        max_damping: float = 0.05,
    ) -> None:
        tool = default_tool() if tool is None else pin.SE3(as_se3(tool, "tool"))
        self._damping_threshold = as_positive(damping_threshold, "damping_threshold")
        self._max_damping = as_positive(max_damping, "max_damping")
        self._tool = tool
        self.model: pin.Model
        self.model, self.flange_frame_id = _build_model()
        flange = self.model.frames[self.flange_frame_id]
        self.tool_frame_id: int = self.model.addFrame(
            pin.Frame(
                "tool",
                flange.parentJoint,
                self.flange_frame_id,
                flange.placement * tool,
                pin.FrameType.OP_FRAME,
            ),
            False,
        )
        self.data: pin.Data = self.model.createData()
        # diag(1/L, 1/L, 1/L, 1, 1, 1): makes [v; ω] rows commensurable.
        self._row_scale = np.array([1.0 / CHARACTERISTIC_LENGTH] * 3 + [1.0] * 3)
        self._row_scale_column = self._row_scale[:, None]
        self._q_lower = _readonly(_Q_LOWER)
        self._q_upper = _readonly(_Q_UPPER)
        self._q_lower_list: list[float] = _Q_LOWER.tolist()
        self._q_upper_list: list[float] = _Q_UPPER.tolist()
        self._v_max = _readonly(_V_MAX)

    # ------------------------------------------------------------------ attributes

    @property
    def tool(self) -> pin.SE3:
        """Flange → tool placement (a copy)."""
        return self._tool.copy()

    @property
    def q_lower(self) -> np.ndarray:
        """(6,) lower joint limits [rad] (read-only)."""
        return self._q_lower

    @property
    def q_upper(self) -> np.ndarray:
        """(6,) upper joint limits [rad] (read-only)."""
        return self._q_upper

    @property
    def v_max(self) -> np.ndarray:
        """(6,) joint speed limits [rad/s] (read-only); a conservative choice, see module."""
        return self._v_max

    @property
    def damping_threshold(self) -> float:
        """ε of the variable damping (dimensionless)."""
        return self._damping_threshold

    @property
    def max_damping(self) -> float:
        """λ_max of the variable damping (dimensionless)."""
        return self._max_damping

    @property
    def qz(self) -> np.ndarray:
        """(6,) zero angles, 'L' shape [rad] (wrist-singular)."""
        return _QZ

    @property
    def qr(self) -> np.ndarray:
        """(6,) 'ready', arm straight up [rad] (wrist-singular)."""
        return _QR

    @property
    def qs(self) -> np.ndarray:
        """(6,) arm stretched out along x [rad] (wrist-singular)."""
        return _QS

    @property
    def qn(self) -> np.ndarray:
        """(6,) nominal, non-singular table-top pose [rad] (q3 = −π keeps it within limits)."""
        return _QN

    # ------------------------------------------------------------------ kinematics

    def fk(self, q: Any) -> pin.SE3:
        """Tool pose in world.

        Args:
            q: (6,) joint angles [rad].

        Returns:
            The tool pose (a copy, not a reference into ``data``).

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector.
        """
        q = as_vector(q, "q", 6)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.SE3(pin.updateFramePlacement(self.model, self.data, self.tool_frame_id))

    def jacobian(self, q: Any) -> np.ndarray:
        """Tool Jacobian, ``LOCAL_WORLD_ALIGNED``.

        Args:
            q: (6,) joint angles [rad].

        Returns:
            (6, 6) matrix J with ξ = J q̇, rows [v; ω]: linear velocity [m/s] of the tool
            origin and angular velocity [rad/s], both in world axes.

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector.
        """
        q = as_vector(q, "q", 6)
        return self._jacobian(q)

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
            q: (6,) joint angles [rad].

        Returns:
            ``ToolKinematics(pose, jacobian)`` as :meth:`fk` and :meth:`jacobian` would return.

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector.
        """
        q = as_vector(q, "q", 6)
        J = self._jacobian(q)
        pose = pin.SE3(pin.updateFramePlacement(self.model, self.data, self.tool_frame_id))
        return ToolKinematics(pose, J)

    def qdot_to_twist(self, q: Any, qdot: Any) -> np.ndarray:
        """Tool twist ξ = J(q) q̇.

        Args:
            q: (6,) joint angles [rad].
            qdot: (6,) joint velocities [rad/s].

        Returns:
            (6,) twist [v; ω] [m/s, rad/s] of the tool origin, world axes.

        Raises:
            InvalidArgumentError: If ``q`` or ``qdot`` is not a finite (6,) vector.
        """
        q = as_vector(q, "q", 6)
        qdot = as_vector(qdot, "qdot", 6)
        return self._jacobian(q) @ qdot

    # ------------------------------------------------------------------ conditioning

    def singular_values(self, q: Any) -> np.ndarray:
        """Singular values of the scaled Jacobian diag(1/L, 1/L, 1/L, 1, 1, 1) · J.

        Translational rows are divided by ``CHARACTERISTIC_LENGTH`` L = 0.4318 m so that every
        row is in rad/s per rad/s and the values do not mix units.

        Args:
            q: (6,) joint angles [rad].

        Returns:
            (6,) singular values, descending (dimensionless).

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector.
        """
        q = as_vector(q, "q", 6)
        J_scaled = self._row_scale[:, None] * self._jacobian(q)
        return np.asarray(np.linalg.svd(J_scaled, compute_uv=False))

    def condition_number(self, q: Any) -> float:
        """Condition number σ_max / σ_min of the scaled Jacobian (see :meth:`singular_values`).

        Args:
            q: (6,) joint angles [rad].

        Returns:
            The condition number (≥ 1, ``inf`` at an exact singularity).

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector.
        """
        s = self.singular_values(q)
        return float(s[0] / s[-1]) if s[-1] > 0.0 else float("inf")

    def manipulability(self, q: Any) -> float:
        """Yoshikawa manipulability sqrt(det(J_s J_sᵀ)) = |det J_s| of the scaled Jacobian.

        Equals |det J| / L³ (see :meth:`singular_values`).

        Args:
            q: (6,) joint angles [rad].

        Returns:
            The manipulability (≥ 0, dimensionless).

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector.
        """
        return float(np.prod(self.singular_values(q)))

    def is_singular(self, q: Any, tol: float = 1e-3) -> bool:
        """Whether the smallest singular value of the scaled Jacobian is below ``tol``.

        Covers the wrist (sin q5 = 0), elbow and shoulder singularities alike.

        Args:
            q: (6,) joint angles [rad].
            tol: Threshold on σ_min (dimensionless, > 0). Near ``qn``, σ_min ≈ 0.63·|sin q5|.

        Returns:
            ``True`` if σ_min < ``tol``.

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector or ``tol`` is not > 0.
        """
        tol = as_positive(tol, "tol")
        return bool(self.singular_values(q)[-1] < tol)

    def wrist_singularity_margin(self, q: Any) -> float:
        """|sin q5|: zero at the wrist singularity (axes of joints 4 and 6 aligned).

        Args:
            q: (6,) joint angles [rad].

        Returns:
            |sin q5| in [0, 1].

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector.
        """
        q = as_vector(q, "q", 6)
        return float(abs(np.sin(q[4])))

    def within_limits(self, q: Any, tol: float = 0.0) -> bool:
        """Whether every joint is within [q_lower − tol, q_upper + tol].

        Args:
            q: (6,) joint angles [rad].
            tol: Allowed excess [rad], ≥ 0.

        Returns:
            ``True`` if all joints are within their limits.

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector or ``tol`` < 0.
        """
        q = as_vector(q, "q", 6)
        tol = as_positive(tol, "tol", allow_zero=True)
        return bool(np.all(q >= self._q_lower - tol) and np.all(q <= self._q_upper + tol))

    # ------------------------------------------------------------------ differential IK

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
           (minimises |S (J q̇ − ξ)|² + λ² |q̇|²):

           .. math::
               \dot q = J_s^T (J_s J_s^T + \lambda^2 I)^{-1} S \xi,\qquad
               \lambda^2 = \begin{cases} 0 & \sigma_{min} \ge \varepsilon \\
               (1 - (\sigma_{min}/\varepsilon)^2)\, \lambda_{max}^2 & \text{otherwise}
               \end{cases}

           (variable damping of Nakamura & Hanafusa 1986 / Chiaverini 1997), so q̇ = J⁻¹ξ
           exactly away from singularities.
        2. Uniform scaling of q̇ (direction kept, never per-joint clipping) so that
           |q̇_i| ≤ v_max_i.
        3. If ``dt`` is given, further uniform scaling so that q + q̇·dt stays within
           [q_lower, q_upper]. A joint at (or beyond) a limit with an outward velocity component
           makes the scale 0: the robot holds still rather than violate the limit. A joint
           already beyond a limit may still move back inwards.

        Use :meth:`qdot_to_twist` to check the twist actually achieved.

        Args:
            q: (6,) joint angles [rad].
            twist: (6,) desired tool twist [v; ω] [m/s, rad/s], world axes.
            dt: Time step [s] over which q̇ will be applied, > 0; ``None`` skips step 3.
            jacobian: Optional (6, 6) Jacobian at ``q`` already computed (e.g. by
                :meth:`fk_and_jacobian`) to save a kinematics pass; it is trusted to belong
                to ``q``.
            check: validate the arguments. A control loop that has already validated its
                inputs (and passes ``jacobian``) may skip it on its hot path.

        Returns:
            (6,) joint velocity [rad/s], always finite.

        Raises:
            InvalidArgumentError: If ``q``, ``twist`` or ``jacobian`` is not finite or has the
                wrong shape, or ``dt`` is not > 0.
        """
        if check or jacobian is None:
            q = as_vector(q, "q", 6)
            twist = as_vector(twist, "twist", 6)
            if dt is not None:
                dt = as_positive(dt, "dt")
        if jacobian is None:
            J = self._jacobian(q)
        else:
            J = np.asarray(jacobian, dtype=float)
            if check and (J.shape != (6, 6) or not np.all(np.isfinite(J))):
                raise InvalidArgumentError(
                    "jacobian", f"must be a finite (6, 6) array, got shape {J.shape}"
                )

        twist_scaled = self._row_scale * twist
        # Everything below is linear in ξ up to the final magnitude: work on a unit-size ξ so
        # that no intermediate overflows, then choose the magnitude.
        magnitude = float(np.abs(twist_scaled).max())
        if magnitude == 0.0:
            return np.zeros(6)
        unit = twist_scaled / magnitude
        J_s = self._row_scale_column * J
        sigma_min = float(np.linalg.svd(J_s, compute_uv=False)[-1])
        eps = self._damping_threshold
        if sigma_min >= eps:
            direction = np.linalg.solve(J_s, unit)  # λ = 0: the exact inverse
        else:
            lam2 = (1.0 - (sigma_min / eps) ** 2) * self._max_damping**2
            # J_sᵀ (J_s J_sᵀ + λ² I)⁻¹ = V diag(σ / (σ² + λ²)) Uᵀ, without forming the SVD.
            direction = J_s.T @ np.linalg.solve(J_s @ J_s.T + lam2 * np.eye(6), unit)

        abs_dir = np.abs(direction)
        peak = float((abs_dir / self._v_max).max())
        if peak == 0.0:
            return np.zeros(6)
        scale = min(magnitude, 1.0 / peak)
        if dt is not None:
            # Per joint in plain floats (six of them: numpy's per-call cost would dominate).
            for d_i, a_i, q_i, lower, upper in zip(
                direction.tolist(),
                abs_dir.tolist(),
                np.asarray(q, dtype=float).tolist(),
                self._q_lower_list,
                self._q_upper_list,
                strict=True,
            ):
                if a_i > 0.0:  # joints that do not move never limit the scale
                    room = upper - q_i - _LIMIT_MARGIN if d_i > 0.0 else q_i - lower - _LIMIT_MARGIN
                    scale = min(scale, max(room, 0.0) / max(a_i * dt, 1e-300))
        return np.asarray(scale * direction)
