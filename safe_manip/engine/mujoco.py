"""The MuJoCo engine: the same problems with full arm dynamics and a real wrist F/T sensor.

**The model** (:func:`arm_mjcf`) is generated from the controller's own Pinocchio model
(:class:`~safe_manip.arm.Arm`): one body per joint at the joint's placement, the joint's axis
from its motion subspace, each link's mass, centre of mass and inertia, the armature (reflected
motor inertia), joint limits, gravity. Link inertias that violate the triangle inequality (the
PUMA 560's published link 1 and link 3 do: they are not a physical body, which MuJoCo refuses)
are made physical by :func:`physical_inertia`, which raises the smallest principal moments just
enough; for link 1, which turns about a fixed axis, this changes nothing in the dynamics, for
the PUMA's link 3 it adds 0.0075 kg m² to one moment (the mass matrix then differs from
Pinocchio's by that amount at most, see ``tests/test_mujoco.py``). Every body is gravity
compensated (``gravcomp``), as a robot controller compensates its known arm and gripper.

A **gripper** body with mass and inertia (:class:`~safe_manip.config.DynamicsConfig`) is welded
to the flange; a force and a torque sensor at the flange site measure what the flange exerts on
it, and :class:`~safe_manip.compensation.GripperCompensation` turns that into the environment's
wrench before ``step()``. The **joint servos** track the commanded q̇: a velocity actuator (kv,
implicit in MuJoCo's ``implicitfast`` integrator) on q̇ and a position actuator (kp) on the
reference q_ref = q₀ + ∫ q̇ dt, the path the quasi-static loop would follow.

**The environment** acts through the project's own :class:`~safe_manip.SpringEnvironment`: each
physics step its wrench at the gripper's current pose is applied to the gripper body
(``xfrc_applied``, moved from the tool point to the body's COM), so every element kind works.
With ``springs = "tendons"`` the plain line springs are native MuJoCo spatial tendons between a
(mocap) anchor body and a site on the gripper. Whether MuJoCo's wrist sensor sees a tendon's
force (it acts in joint space) is probed once at the start, with the tendons' stiffness on and
off at a stretched pose (MuJoCo 4 does); if it does not, the engine adds each tendon's force at
its attachment to the reading, which is what a sensor between flange and object measures.

**Moving anchors** (``anchor_path`` in a problem file) move with the environment the loop holds
each tick; as tendons their anchors are mocap bodies.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np
import pinocchio as pin

from ..arm import Arm
from ..compensation import GripperCompensation, gripper_inertia
from ..config import DynamicsConfig
from ..environment import LineSpring, SpringEnvironment
from ..spatial import rotate_screw

if TYPE_CHECKING:
    from ..loop import ClosedLoop

__all__ = ["MuJoCoEngine", "arm_mjcf", "physical_inertia", "tendon_springs"]

GRIPPER = "gripper"
SENSOR_SITE = "ft_sensor"
TOOL_SITE = "tool"


def physical_inertia(inertia: np.ndarray) -> np.ndarray:
    """A rotational inertia (3, 3) made physical: principal moments raised just enough that each
    is at most the sum of the other two (triangle inequality); unchanged if it already is."""
    moments, axes = np.linalg.eigh(0.5 * (inertia + inertia.T))
    moments = np.maximum(moments, 1e-9)  # [kg m²]: MuJoCo needs positive moments
    for _ in range(3):
        for i in range(3):
            others = moments.sum() - moments[i]
            if others < moments[i]:
                j = [k for k in range(3) if k != i]
                smallest = min(j, key=lambda k: moments[k])
                moments[smallest] += moments[i] - others
    return np.asarray(axes @ np.diag(moments) @ axes.T)


def _vec(values: Any) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.ravel(values))


def _quat(rotation: np.ndarray) -> str:
    q = pin.Quaternion(np.asarray(rotation, dtype=float))
    return _vec([q.w, q.x, q.y, q.z])


def _joint_axis(model: pin.Model, joint_id: int) -> tuple[str, np.ndarray]:
    """("hinge" or "slide", axis (3,)) of a one-DoF joint, from its motion subspace."""
    joint = model.joints[joint_id]
    data = joint.createData()
    joint.calc(data, np.zeros(joint.nq))
    S = np.asarray(data.S).reshape(6)
    if np.linalg.norm(S[3:]) > 1e-9:
        return "hinge", S[3:] / np.linalg.norm(S[3:])
    return "slide", S[:3] / np.linalg.norm(S[:3])


def tendon_springs(environment: SpringEnvironment) -> list[int]:
    """Indices of the elements ``springs = "tendons"`` makes MuJoCo tendons (plain line
    springs)."""
    return [i for i, e in enumerate(environment.elements) if type(e) is LineSpring]


def arm_mjcf(
    arm: Arm,
    dynamics: DynamicsConfig | None = None,
    *,
    dt: float = 1e-3,
    q0: Any = None,
    environment: SpringEnvironment | None = None,
    task_frame: pin.SE3 | None = None,
) -> str:
    """The MJCF (XML text) of ``arm`` with its gripper, F/T sensor and servos.

    Args:
        arm: the controller's arm (its Pinocchio model is the source of every number).
        dynamics: gripper, servos, substeps (default :class:`DynamicsConfig`).
        dt: the control period [s]; the physics timestep is dt / ``dynamics.substeps``.
        q0: joint angles [rad] where the servo gains take the joints' inertia (default zeros).
        environment, task_frame: with ``dynamics.springs == "tendons"``, the line springs to
            make tendons (anchors in the task frame, placed in world by ``task_frame``).
    """
    dyn = DynamicsConfig() if dynamics is None else dynamics
    model = arm.model
    n = model.nv
    children: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        children.setdefault(model.parents[j], []).append(j)
    flange_joint = model.frames[arm.frame_id].parentJoint
    gains = _servo_gains(arm, dyn, q0)

    def body(j: int, indent: str) -> list[str]:
        placement = model.jointPlacements[j]
        kind, axis = _joint_axis(model, j)
        inertia = model.inertias[j]
        rot = physical_inertia(np.asarray(inertia.inertia))
        mass = max(float(inertia.mass), 1e-9)
        I_full = [rot[0, 0], rot[1, 1], rot[2, 2], rot[0, 1], rot[0, 2], rot[1, 2]]
        lines = [
            f"{indent}<body name={quoteattr(model.names[j])} pos='{_vec(placement.translation)}'"
            f" quat='{_quat(placement.rotation)}' gravcomp='1'>",
            f"{indent}  <joint name={quoteattr(model.names[j])} type='{kind}' axis='{_vec(axis)}'"
            f" range='{_vec([model.lowerPositionLimit[j - 1], model.upperPositionLimit[j - 1]])}'"
            f" limited='true' armature='{model.armature[j - 1]:.17g}' damping='0'/>",
            f"{indent}  <inertial pos='{_vec(inertia.lever)}' mass='{mass:.17g}'"
            f" fullinertia='{_vec(I_full)}'/>",
        ]
        if j == flange_joint:
            lines += _gripper(arm, dyn, indent + "  ", environment)
        for child in children.get(j, []):
            lines += body(child, indent + "  ")
        lines.append(f"{indent}</body>")
        return lines

    world: list[str] = []
    for j in children.get(0, []):
        world += body(j, "    ")
    tendons: list[str] = []
    if dyn.springs == "tendons" and environment is not None:
        frame = pin.SE3.Identity() if task_frame is None else task_frame
        for i in tendon_springs(environment):
            spring = environment.elements[i]
            assert isinstance(spring, LineSpring)
            world.append(
                f"    <body name='anchor{i}' mocap='true' pos='{_vec(frame.act(spring.anchor))}'>"
                f"<site name='anchor{i}'/></body>"
            )
            tendons.append(
                f"    <spatial name='spring{i}' stiffness='{spring.stiffness:.17g}'"
                f" springlength='{spring.rest_length:.17g}' damping='0'>"
                f"<site site='anchor{i}'/><site site='attachment{i}'/></spatial>"
            )
    actuators = []
    for j in range(1, model.njoints):
        name = quoteattr(model.names[j])
        kp, kv = gains[j - 1]
        actuators.append(f"    <position joint={name} kp='{kp:.17g}' ctrllimited='false'/>")
        actuators.append(f"    <velocity joint={name} kv='{kv:.17g}' ctrllimited='false'/>")
    g = np.asarray(model.gravity.linear)
    timestep = dt / dyn.substeps
    xml = [
        f"<mujoco model={quoteattr(model.name or 'arm')}>",
        "  <compiler angle='radian' autolimits='true' balanceinertia='false'/>",
        f"  <option timestep='{timestep:.17g}' gravity='{_vec(g)}' integrator='implicitfast'>",
        "    <flag contact='disable'/>",
        "  </option>",
        "  <worldbody>",
        *world,
        "  </worldbody>",
    ]
    if tendons:
        xml += ["  <tendon>", *tendons, "  </tendon>"]
    xml += [
        "  <actuator>",
        *actuators,
        "  </actuator>",
        "  <sensor>",
        f"    <force name='ft_force' site='{SENSOR_SITE}'/>",
        f"    <torque name='ft_torque' site='{SENSOR_SITE}'/>",
        "  </sensor>",
        "</mujoco>",
    ]
    del n
    return "\n".join(xml)


def _gripper(
    arm: Arm, dyn: DynamicsConfig, indent: str, environment: SpringEnvironment | None
) -> list[str]:
    flange = arm.model.frames[arm.frame_id].placement
    tool = arm.tool
    com = _gripper_com(arm, dyn)
    lines = [
        f"{indent}<body name='{GRIPPER}' pos='{_vec(flange.translation)}'"
        f" quat='{_quat(flange.rotation)}' gravcomp='1'>",
    ]
    if dyn.gripper_mass > 0.0:
        lines.append(
            f"{indent}  <inertial pos='{_vec(com)}' mass='{dyn.gripper_mass:.17g}'"
            f" diaginertia='{_vec(dyn.gripper_inertia)}'/>"
        )
    lines.append(f"{indent}  <site name='{SENSOR_SITE}'/>")
    lines.append(
        f"{indent}  <site name='{TOOL_SITE}' pos='{_vec(tool.translation)}'"
        f" quat='{_quat(tool.rotation)}'/>"
    )
    if dyn.springs == "tendons" and environment is not None:
        for i in tendon_springs(environment):
            spring = environment.elements[i]
            assert isinstance(spring, LineSpring)
            lines.append(
                f"{indent}  <site name='attachment{i}' pos='{_vec(tool.act(spring.attachment))}'/>"
            )
    lines.append(f"{indent}</body>")
    return lines


def _gripper_com(arm: Arm, dyn: DynamicsConfig) -> np.ndarray:
    if dyn.gripper_com is not None:
        return np.array(dyn.gripper_com)
    return 0.5 * np.asarray(arm.tool.translation)


def _servo_gains(arm: Arm, dyn: DynamicsConfig, q0: Any) -> list[tuple[float, float]]:
    """(kp, kv) per joint from the diagonal of the arm's joint-space inertia at q₀ (with the
    gripper and the armature)."""
    model = pin.Model(arm.model)
    inertia = gripper_inertia(dyn.gripper_mass, _gripper_com(arm, dyn), dyn.gripper_inertia)
    frame = model.frames[arm.frame_id]
    model.appendBodyToJoint(frame.parentJoint, frame.placement.act(inertia), pin.SE3.Identity())
    q = np.zeros(model.nq) if q0 is None else np.asarray(q0, dtype=float)
    M = pin.crba(model, model.createData(), q)
    omega = 2.0 * np.pi * dyn.servo_frequency
    return [
        (float(M[i, i] * omega**2), float(2.0 * dyn.servo_damping * M[i, i] * omega))
        for i in range(model.nv)
    ]


class MuJoCoEngine:
    """Full arm dynamics in MuJoCo (module docstring); an :class:`~safe_manip.engine.Engine`.

    Attributes (after :meth:`start`): ``model``, ``data`` (MuJoCo), ``xml`` (the MJCF),
    ``compensation``, ``qdot`` and ``qddot`` (measured at the last reading).
    """

    name = "mujoco"

    def start(self, loop: ClosedLoop) -> np.ndarray:
        problem = loop.problem
        dyn: DynamicsConfig = problem.dynamics
        self.dynamics = dyn
        self.arm = loop.robot
        self.xml = arm_mjcf(
            loop.robot,
            dyn,
            dt=loop.config.dt,
            q0=problem.q0,
            environment=problem.environment,
            task_frame=loop.task_frame,
        )
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m, d = self.model, self.data
        self._gripper = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, GRIPPER)
        self._tool_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, TOOL_SITE)
        self._tendons = tendon_springs(problem.environment) if dyn.springs == "tendons" else []
        self._tendon_ids = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, f"spring{i}") for i in self._tendons
        ]
        self._attachment_sites = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"attachment{i}") for i in self._tendons
        ]
        self._anchor_bodies = [
            int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"anchor{i}")])
            for i in self._tendons
        ]
        self._tendon_set = set(self._tendons)
        self._add_tendons = bool(self._tendons) and not self._sensor_sees_tendons(problem.q0)
        inertia = gripper_inertia(
            dyn.gripper_mass, _gripper_com(loop.robot, dyn), dyn.gripper_inertia
        )
        self.compensation = GripperCompensation(loop.robot, inertia, dyn.compensation)
        n = loop.robot.n_joints
        d.qpos[:] = problem.q0
        d.qvel[:] = 0.0
        self._q_ref = np.array(problem.q0, dtype=float)
        self._set_ctrl(np.zeros(n))
        self.qdot = np.zeros(n)
        self.qddot = np.zeros(n)
        self._task_frame = loop.task_frame
        return np.array(d.qpos, dtype=float)

    # ------------------------------------------------------------------ the loop's hooks

    def reading(
        self, loop: ClosedLoop, states: Sequence[Any], wrench_true: np.ndarray
    ) -> np.ndarray:
        m, d = self.model, self.data
        self._move_anchors(loop)
        mujoco.mj_kinematics(m, d)
        self._apply(self._applied_wrench(loop, states))
        mujoco.mj_forward(m, d)
        self.qdot = np.array(d.qvel, dtype=float)
        self.qddot = np.array(d.qacc, dtype=float)
        return self.environment_reading(np.array(d.qpos, dtype=float))

    def advance(self, loop: ClosedLoop, qdot: np.ndarray, dt: float) -> np.ndarray:
        m, d = self.model, self.data
        h = dt / self.dynamics.substeps
        for _ in range(self.dynamics.substeps):
            mujoco.mj_step1(m, d)
            pose = self._task_frame.actInv(self.tool_pose())
            states = loop.environment.states(pose, check=False)
            self._apply(self._applied_wrench(loop, states))
            self._q_ref = self._q_ref + qdot * h
            self._set_ctrl(qdot)
            mujoco.mj_step2(m, d)
        return np.array(d.qpos, dtype=float)

    # ------------------------------------------------------------------ pieces

    def tool_pose(self) -> pin.SE3:
        """The tool site's pose in world (from MuJoCo's last kinematics)."""
        d = self.data
        i = self._tool_site
        return pin.SE3(np.array(d.site_xmat[i]).reshape(3, 3), np.array(d.site_xpos[i]))

    def sensor_wrench(self) -> np.ndarray:
        """What the F/T sensor measures (6,): [f; m] the flange exerts on the gripper, flange
        frame, moment about the flange origin."""
        # MuJoCo's force/torque sensors report the interaction force the parent (flange) exerts
        # on the child (gripper) subtree, in the site frame (checked at rest: + the weight's
        # support, tests/test_mujoco.py).
        return np.array(self.data.sensordata[:6], dtype=float)

    def environment_reading(self, q: np.ndarray) -> np.ndarray:
        """The compensated reading: the environment's wrench (6,), world axes, tool point."""
        wrench = self.compensation.environment_wrench(
            q, self.qdot, self.qddot, self.sensor_wrench()
        )
        return wrench + self.tendon_wrench() if self._add_tendons else wrench

    def _sensor_sees_tendons(self, q0: Any) -> bool:
        """Whether the wrist sensor's reading includes the tendons' forces (MuJoCo's semantics
        of tendon forces in sensors have changed across versions): stretch them by moving their
        anchors 10 mm, read the sensor with their stiffness on and off, restore everything."""
        m, d = self.model, self.data
        stiffness = np.array(m.tendon_stiffness)
        mocap = np.array(d.mocap_pos)
        d.qpos[:] = q0
        d.qvel[:] = 0.0
        d.mocap_pos[:] = mocap + 0.01
        mujoco.mj_forward(m, d)
        on = self.sensor_wrench()
        m.tendon_stiffness[:] = 0.0
        mujoco.mj_forward(m, d)
        off = self.sensor_wrench()
        m.tendon_stiffness[:] = stiffness
        d.mocap_pos[:] = mocap
        mujoco.mj_forward(m, d)
        return bool(np.linalg.norm(on - off) > 1e-6)

    def tendon_wrench(self) -> np.ndarray:
        """The tendons' wrench on the gripper (6,), world axes about the tool point (zero
        without tendons): k (L − L₀) along each tendon from its attachment to its anchor."""
        w = np.zeros(6)
        if not self._tendons:
            return w
        m, d = self.model, self.data
        tool = np.array(d.site_xpos[self._tool_site])
        for tendon, site, mocap in zip(
            self._tendon_ids, self._attachment_sites, self._anchor_bodies, strict=True
        ):
            attachment = np.array(d.site_xpos[site])
            direction = np.array(d.mocap_pos[mocap]) - attachment
            length = float(d.ten_length[tendon])
            stretch = length - float(m.tendon_lengthspring[tendon][0])
            f = float(m.tendon_stiffness[tendon]) * stretch * direction / max(length, 1e-12)
            w[:3] += f
            w[3:] += np.cross(attachment - tool, f)
        return w

    def _applied_wrench(self, loop: ClosedLoop, states: Sequence[Any]) -> np.ndarray:
        w_task = np.zeros(6)
        # Every element but the tendons, including any a disturbance added since the start.
        for i, state in enumerate(states):
            if i not in self._tendon_set:
                w_task += state.wrench
        return rotate_screw(w_task, self._task_frame.rotation)

    def _apply(self, wrench_at_tool: np.ndarray) -> None:
        """Apply a wrench (world axes, about the tool point) to the gripper body at its COM."""
        d = self.data
        tool = np.array(d.site_xpos[self._tool_site])
        com = np.array(d.xipos[self._gripper])
        force = wrench_at_tool[:3]
        torque = wrench_at_tool[3:] + np.cross(tool - com, force)
        d.xfrc_applied[self._gripper, :3] = force
        d.xfrc_applied[self._gripper, 3:] = torque

    def _move_anchors(self, loop: ClosedLoop) -> None:
        if not self._tendons:
            return
        elements = loop.environment.elements
        for i, mocap in zip(self._tendons, self._anchor_bodies, strict=True):
            anchor = getattr(elements[i], "anchor", None)
            if anchor is not None:
                self.data.mocap_pos[mocap] = self._task_frame.act(np.asarray(anchor))

    def _set_ctrl(self, qdot: np.ndarray) -> None:
        ctrl = self.data.ctrl
        ctrl[0::2] = self._q_ref
        ctrl[1::2] = qdot
