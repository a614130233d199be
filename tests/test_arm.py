"""Tests of safe_manip.arm: any Pinocchio arm (URDF, example-robot-data), its Jacobian against
finite differences, the redundant arm's null-space posture motion, joint limits as QP rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import safe_manip as sm
from safe_manip.arm import Arm
from safe_manip.planning import build_qp, solve_reference
from safe_manip.planning.parts import JointLimits, WrenchLimit, WrenchTrustRegion
from safe_manip.robots import RobotSpec

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "examples" / "six_dof_arm.urdf"
URDF_Q = np.array([0.0, -0.6, 1.4, 0.0, 0.8, 0.0])
UR5_Q = np.deg2rad([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
PANDA_Q = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
TOOL = pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.3), np.array([0.01, 0.02, 0.1]))

erd = pytest.importorskip("example_robot_data", reason="pip install 'safe-manip[robots]'")


def _arms() -> list[tuple[str, Arm, np.ndarray]]:
    return [
        ("urdf", Arm.from_urdf(URDF, "flange", TOOL), URDF_Q),
        ("ur5", RobotSpec("ur5").build(TOOL), UR5_Q),
        ("panda", RobotSpec("panda").build(TOOL), PANDA_Q),
        ("puma", sm.Puma560(), sm.Puma560().qn),
    ]


ARMS = _arms()
IDS = [name for name, _, _ in ARMS]


def _fd_jacobian(arm: Arm, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of the tool pose: v = dp/dq, ω from dR Rᵀ, both in world axes."""
    n = arm.n_joints
    J = np.zeros((6, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        plus, minus = arm.fk(q + e), arm.fk(q - e)
        J[:3, i] = (plus.translation - minus.translation) / (2 * h)
        J[3:, i] = pin.log3(plus.rotation @ minus.rotation.T) / (2 * h)
    return J


@pytest.mark.parametrize(("name", "arm", "q"), ARMS, ids=IDS)
def test_jacobian_matches_finite_differences(name: str, arm: Arm, q: np.ndarray) -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        qi = np.clip(q + rng.uniform(-0.3, 0.3, arm.n_joints), arm.q_lower, arm.q_upper)
        # central differences: O(h²) truncation ~1e-12, round-off ~1e-16/1e-6 = 1e-10
        np.testing.assert_allclose(arm.jacobian(qi), _fd_jacobian(arm, qi), atol=1e-8)


@pytest.mark.parametrize(("name", "arm", "q"), ARMS, ids=IDS)
def test_twist_is_realised_exactly_away_from_singularities(
    name: str, arm: Arm, q: np.ndarray
) -> None:
    """q̇ = J⁺ξ (plus null-space motion for the Panda) gives J q̇ = ξ to round-off."""
    twist = np.array([0.01, -0.02, 0.005, 0.05, 0.0, -0.03])
    qdot = arm.twist_to_qdot(q, twist, dt=1e-3)
    assert qdot.shape == (arm.n_joints,)
    np.testing.assert_allclose(arm.jacobian(q) @ qdot, twist, atol=1e-12)


def test_redundant_arm_moves_towards_its_posture_in_the_null_space() -> None:
    posture = PANDA_Q + np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    arm = RobotSpec("panda").build(posture=posture, posture_gain=2.0)
    q = PANDA_Q.copy()
    start = float(np.linalg.norm(posture - q))
    pose = arm.fk(q)
    for _ in range(2000):  # 2 s at ξ = 0
        qdot = arm.twist_to_qdot(q, np.zeros(6), dt=1e-3)
        assert np.abs(arm.jacobian(q) @ qdot).max() < 1e-12  # exactly in the null space
        q = q + qdot * 1e-3
    moved = arm.fk(q)
    # the gripper did not move: only Euler integration's second-order drift, ~(q̇ dt)² per tick
    assert np.linalg.norm(moved.translation - pose.translation) < 1e-5
    assert np.linalg.norm(pin.log3(moved.rotation @ pose.rotation.T)) < 1e-5

    # ... and the posture error's null-space part (the only part it can reduce) shrank
    def null_part(q: np.ndarray) -> float:
        basis = np.linalg.svd(arm.jacobian(q))[2][6:]
        return float(np.linalg.norm(basis @ (posture - q)))

    assert null_part(q) < 0.05 * null_part(PANDA_Q)
    assert np.linalg.norm(posture - q) < start


def test_six_joint_arms_have_no_null_space_motion() -> None:
    arm = RobotSpec("ur5").build()
    assert np.array_equal(arm.twist_to_qdot(UR5_Q, np.zeros(6), dt=1e-3), np.zeros(6))


def test_puma560_is_an_arm_with_its_own_limits() -> None:
    puma = sm.Puma560()
    assert isinstance(puma, Arm)
    assert puma.n_joints == 6
    assert puma.characteristic_length == sm.robot.CHARACTERISTIC_LENGTH
    np.testing.assert_array_equal(puma.v_max, [1.0, 1.0, 1.0, 2.0, 2.0, 2.0])


def test_limits_come_from_the_model() -> None:
    arm = Arm.from_urdf(URDF, "flange")
    np.testing.assert_array_equal(arm.q_upper, [2.9, 2.0, 2.6, 3.0, 2.0, 3.0])
    np.testing.assert_array_equal(arm.v_max, [1.5, 1.5, 1.5, 2.5, 2.5, 2.5])
    assert arm.within_limits(URDF_Q)
    assert not arm.within_limits(np.array([3.0, 0, 0, 0, 0, 0]))


# ---------------------------------------------------------------------- joint limits as rows


def _qp_near_a_limit(with_limits: bool) -> tuple[Arm, np.ndarray, object]:
    """The URDF arm with its elbow 0.1 µrad below its upper limit, asked to fold it further."""
    arm = Arm.from_urdf(URDF, "flange", pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0])))
    q = URDF_Q.copy()
    q[2] = arm.q_upper[2] - 1e-7
    pose, J = arm.fk_and_jacobian(q)
    # half along the motion the elbow makes (outward, past its limit), half across it
    along = J[:3, 2] / np.linalg.norm(J[:3, 2])
    across = np.cross(along, [0.0, 1.0, 0.0])
    goal = pin.SE3(
        pose.rotation, pose.translation + 0.03 * (along + across / np.linalg.norm(across))
    )
    config = sm.ControllerConfig()
    parts = [WrenchLimit(), WrenchTrustRegion()] + ([JointLimits()] if with_limits else [])
    tick = build_qp(
        pose,
        goal,
        np.zeros(6),
        np.eye(6) * 100.0,
        config,
        robot=arm,
        q=q,
        jacobian=J,
        constraints=parts,
    )
    return arm, q, tick


def test_joint_limit_rows_let_the_gripper_slide_along_the_limit() -> None:
    """Without the rows the QP's twist drives the elbow outward and twist_to_qdot scales the
    whole motion to (almost) nothing; with them the twist keeps the elbow within its room and
    the rest of the motion goes on."""
    dt = sm.ControllerConfig().dt
    speeds = []
    for with_limits in (False, True):
        arm, q, tick = _qp_near_a_limit(with_limits)
        twist = solve_reference(tick, "clarabel").twist
        qdot = arm.twist_to_qdot(q, twist, dt=dt)
        achieved = arm.jacobian(q) @ qdot
        assert arm.within_limits(q + qdot * dt)
        speeds.append(float(np.linalg.norm(achieved[:3])))
        if with_limits:
            rows = tick.part("joint_limits")
            assert np.isfinite(rows.upper[2])  # the elbow's row binds ...
            assert np.all(np.isinf(rows.upper[[0, 3, 5]]))  # ... joints far from limits don't
            np.testing.assert_allclose(achieved, twist, atol=1e-9)  # realised, not scaled
    assert speeds[0] < 0.05 * speeds[1]
    assert speeds[1] > 0.005  # [m/s]: it still moves


def test_joint_rows_keep_standing_still_feasible_beyond_a_limit() -> None:
    arm = Arm.from_urdf(URDF, "flange")
    q = URDF_Q.copy()
    q[1] = arm.q_upper[1] + 0.01  # already beyond
    rows = arm.joint_rows(q, 1e-3, np.full(6, 0.05))
    assert rows.upper[1] == 0.0  # may not move further out
    assert rows.lower[1] < 0.0  # may move back in
    assert np.all(rows.lower <= 0.0)
    assert np.all(rows.upper >= 0.0)


# ---------------------------------------------------------------------- bad input


def test_unknown_frame_lists_the_frames() -> None:
    with pytest.raises(sm.InvalidArgumentError, match=r"'nope' is not a frame.*flange"):
        Arm.from_urdf(URDF, "nope")


def test_free_flyer_and_short_models_are_refused() -> None:
    model = pin.buildModelFromUrdf(str(URDF), pin.JointModelFreeFlyer())
    with pytest.raises(sm.InvalidArgumentError, match="fixed-base arm"):
        Arm(model, "flange")
    reduced = pin.buildReducedModel(
        pin.buildModelFromUrdf(str(URDF)), [6], pin.neutral(pin.buildModelFromUrdf(str(URDF)))
    )
    with pytest.raises(sm.InvalidArgumentError, match=">= 6"):
        Arm(reduced, "flange")
    with pytest.raises(sm.InvalidArgumentError, match=r"pinocchio\.Model"):
        Arm("model.urdf", "flange")  # type: ignore[arg-type]


def test_bad_urdf_and_locked_joints_are_named(tmp_path: Path) -> None:
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name=", encoding="utf-8")
    with pytest.raises(sm.InvalidArgumentError, match="cannot read"):
        Arm.from_urdf(bad, "flange")
    with pytest.raises(sm.InvalidArgumentError, match="'finger' is not a joint"):
        Arm.from_urdf(URDF, "flange", locked_joints={"finger": 0.0})


def test_missing_velocity_limits_are_refused(tmp_path: Path) -> None:
    text = URDF.read_text(encoding="utf-8").replace('velocity="1.5"', 'velocity="0"')
    path = tmp_path / "slow.urdf"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(sm.InvalidArgumentError, match="velocityLimit"):
        Arm.from_urdf(path, "flange")
    assert Arm.from_urdf(path, "flange", velocity_limit=np.ones(6)).v_max[0] == 1.0


def test_q_of_the_wrong_length_is_refused() -> None:
    arm = RobotSpec("panda").build()
    with pytest.raises(sm.InvalidArgumentError, match=r"shape \(7,\)"):
        arm.fk(np.zeros(6))
