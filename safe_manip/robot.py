"""The PUMA 560 as a Pinocchio model: one :class:`~safe_manip.arm.Arm`.

The model is Corke's standard-DH PUMA 560 (Robotics Toolbox for Python,
``roboticstoolbox/models/DH/Puma560.py``; Corke & Armstrong-Hélouvry, ICRA 1994), built
programmatically in Pinocchio. Twists follow DESIGN.md section 3: ξ = [v; ω] (6,), the linear
velocity of the tool-frame origin and the angular velocity, both in world axes
(``LOCAL_WORLD_ALIGNED``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from ._validation import as_se3, as_vector
from .arm import Arm, ToolKinematics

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


class Puma560(Arm):
    """Unimation PUMA 560 (Corke's standard-DH model) with a tool frame: one :class:`Arm`.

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
            to ``|q5| ≈ 0.08`` rad near ``qn``.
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
        model, _ = _build_model()
        super().__init__(
            model,
            "flange",
            tool,
            velocity_limit=_V_MAX,
            characteristic_length=CHARACTERISTIC_LENGTH,
            posture=_QN,
            damping_threshold=damping_threshold,
            max_damping=max_damping,
        )
        self.flange_frame_id: int = self.frame_id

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

    def wrist_singularity_margin(self, q: Any) -> float:
        """``|sin q5|``: zero at the wrist singularity (axes of joints 4 and 6 aligned).

        Args:
            q: (6,) joint angles [rad].

        Returns:
            ``|sin q5|`` in [0, 1].

        Raises:
            InvalidArgumentError: If ``q`` is not a finite (6,) vector.
        """
        q = as_vector(q, "q", 6)
        return float(abs(np.sin(q[4])))
