"""Manipulation problems: a :class:`Problem` record and the TOML files that describe one.

A problem is everything a closed-loop run needs: the elastic environment (task frame), the
robot's initial joint angles, the goal pose (task frame), the run's duration and the controller
and sensor settings. The **task frame** is the object's initial pose, FK(q₀) (DESIGN.md
section 3): anchors, regions and goals are written in it, and the object starts at its origin.

The file format is documented in ``problems/README.md``; :func:`load_problem` reads it and names
the file, the dotted key path (``environment.elements[2].stiffness``) and what was expected in
every error.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ._validation import as_rotation
from .arm import Arm
from .config import (
    GROUPS,
    RENAMED_FIELDS,
    ControllerConfig,
    DynamicsConfig,
    SensorConfig,
    sensor_mismatches,
)
from .environment import (
    Box,
    Bushing,
    Element,
    HalfSpace,
    LineSpring,
    Membrane,
    Region,
    RegionLimited,
    SpringEnvironment,
)
from .environment.motion import AnchorPath, displaced
from .exceptions import InvalidArgumentError, InvalidProblemError
from .robot import Puma560
from .robots import KNOWN_ROBOTS, RobotSpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[import-not-found, unused-ignore]

__all__ = [
    "ELEMENT_KINDS",
    "REGION_KINDS",
    "ManipulationProblem",
    "load_problem",
    "problem_from_dict",
]

#: Element kinds a problem file may use (``kind = "..."`` of ``[[environment.elements]]``).
ELEMENT_KINDS = ("line_spring", "bushing", "membrane")
#: Region kinds of an element's optional ``region`` table.
REGION_KINDS = ("half_space", "box")

_PYTHON_SOURCE = "<python>"


@dataclass(frozen=True, eq=False)
class ManipulationProblem:
    """One manipulation problem (every field validated on creation, also by ``replace``).

    ``eq=False``: a problem holds arrays and an environment, which have no meaningful ``==``;
    problems compare (and hash) by identity.

    Attributes:
        name: short identifier, e.g. ``"triangle_goal_a"``.
        environment: the elastic elements holding the object, in the task frame.
        q0: (n,) initial joint angles [rad] (read-only copy), one per joint of the arm.
        goal: goal pose of the object in the task frame.
        duration: length of a closed-loop run [s], >= ``controller.dt``.
        controller: settings of the safe manipulator.
        sensor: settings of the simulated force/torque sensor.
        tool: end-effector frame → tool placement; ``None`` selects the
            :class:`~safe_manip.robot.Puma560` default tool (identity for other arms).
        robot: which arm (:class:`~safe_manip.robots.RobotSpec`; default the PUMA 560).
        description: free text: the physics and the intent.
        source: where the problem came from (file path, or ``"<python>"``); errors name it.
        expect_reachable: the intended outcome, if known: ``True`` if the goal can be reached
            within the wrench limit, ``False`` if the limit must stop the robot short of it
            (the paper's triangle goal B), ``None`` if not stated.
        dynamics: what a dynamic engine simulates (gripper, servos; :class:`DynamicsConfig`);
            the quasi-static engine ignores it.
        anchor_paths: element index → :class:`~safe_manip.environment.motion.AnchorPath`, the
            elements whose anchors move (empty: a static environment).

    Raises:
        InvalidProblemError: If a field has the wrong type or value (``path`` = ``source``,
            ``key`` = the field's name).
    """

    name: str
    environment: SpringEnvironment
    q0: np.ndarray
    goal: pin.SE3
    duration: float
    controller: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)
    sensor: SensorConfig = dataclasses.field(default_factory=SensorConfig)
    tool: pin.SE3 | None = None
    robot: RobotSpec = dataclasses.field(default_factory=RobotSpec)
    description: str = ""
    source: str = _PYTHON_SOURCE
    expect_reachable: bool | None = None
    dynamics: DynamicsConfig = dataclasses.field(default_factory=DynamicsConfig)
    anchor_paths: Mapping[int, AnchorPath] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        source = self.source if isinstance(self.source, str) else _PYTHON_SOURCE
        if not isinstance(self.source, str):
            raise InvalidProblemError(source, "source", f"must be a str, got {self.source!r}")

        def fail(key: str, message: str) -> InvalidProblemError:
            return InvalidProblemError(source, key, message)

        if not isinstance(self.name, str) or not self.name.strip():
            raise fail("name", f"must be a non-empty str, got {self.name!r}")
        if not isinstance(self.description, str):
            raise fail("description", f"must be a str, got {self.description!r}")
        if not isinstance(self.environment, SpringEnvironment):
            raise fail(
                "environment",
                f"must be a SpringEnvironment, got {type(self.environment).__name__}",
            )
        try:
            q0 = np.array(self.q0, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise fail("q0", "must be a numeric array of shape (n,) [rad]") from exc
        if q0.ndim != 1 or len(q0) < 6 or not np.all(np.isfinite(q0)):
            raise fail("q0", f"must be a finite array of shape (n,), n >= 6 [rad], got {self.q0!r}")
        if not isinstance(self.robot, RobotSpec):
            raise fail("robot", f"must be a RobotSpec, got {type(self.robot).__name__}")
        q0.setflags(write=False)
        object.__setattr__(self, "q0", q0)
        object.__setattr__(self, "goal", _checked_se3(self.goal, "goal", fail))
        if self.tool is not None:
            object.__setattr__(self, "tool", _checked_se3(self.tool, "tool", fail))
        if not isinstance(self.controller, ControllerConfig):
            raise fail(
                "controller",
                f"must be a ControllerConfig, got {type(self.controller).__name__}",
            )
        if not isinstance(self.sensor, SensorConfig):
            raise fail("sensor", f"must be a SensorConfig, got {type(self.sensor).__name__}")
        duration = self.duration
        if isinstance(duration, bool) or not isinstance(duration, int | float):
            raise fail("duration", f"must be a number [s], got {duration!r}")
        if not math.isfinite(duration) or duration < self.controller.dt:
            raise fail(
                "duration",
                f"must be finite and >= controller.dt = {self.controller.dt} s, got {duration!r}",
            )
        object.__setattr__(self, "duration", float(duration))
        if self.expect_reachable is not None and not isinstance(self.expect_reachable, bool):
            raise fail("expect_reachable", f"must be a bool or None, got {self.expect_reachable!r}")
        if not isinstance(self.dynamics, DynamicsConfig):
            raise fail("dynamics", f"must be a DynamicsConfig, got {type(self.dynamics).__name__}")
        if not isinstance(self.anchor_paths, Mapping):
            raise fail("anchor_paths", "must be a mapping element index → AnchorPath")
        n_elements = len(self.environment)
        for i, path in self.anchor_paths.items():
            key = f"environment.elements[{i}].anchor_path"
            if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < n_elements:
                raise fail("anchor_paths", f"index {i!r} is not an element (0..{n_elements - 1})")
            if not isinstance(path, AnchorPath):
                raise fail(key, f"must be an AnchorPath, got {type(path).__name__}")
            try:
                displaced(self.environment.elements[i], np.ones(3))
            except InvalidArgumentError as exc:
                raise fail(key, str(exc)) from exc
            declared = self.controller.safety.environment_speed
            if path.max_speed > declared * (1.0 + 1e-9):
                raise fail(
                    key,
                    f"moves at up to {path.max_speed:.6g} m/s, faster than the declared "
                    f"controller.safety.environment_speed = {declared:.6g} m/s: declare at least "
                    "the speed the anchors move at",
                )
        object.__setattr__(self, "anchor_paths", dict(self.anchor_paths))

    def replace(self, **changes: Any) -> ManipulationProblem:
        """A copy with ``changes`` applied (and validated), as ``dataclasses.replace``."""
        return dataclasses.replace(self, **changes)

    def make_robot(self) -> Arm:
        """This problem's arm carrying its tool (a redundant arm keeps q₀ as its posture).

        Raises:
            InvalidProblemError: if the arm cannot be built or ``q0`` does not fit it.
        """
        try:
            arm = self.robot.build(self.tool)
            if arm.n_joints > 6 and arm.n_joints == len(self.q0):
                arm = self.robot.build(self.tool, posture=self.q0)
        except InvalidArgumentError as exc:
            raise InvalidProblemError(self.source, "robot", str(exc)) from exc
        if arm.n_joints != len(self.q0):
            raise InvalidProblemError(
                self.source,
                "q0",
                f"has {len(self.q0)} angles, the arm has {arm.n_joints} joints",
            )
        return arm

    def task_frame(self, robot: Arm) -> pin.SE3:
        """Task frame in world: the object's initial pose, FK(q₀) of ``robot``."""
        return robot.fk(self.q0)

    def goal_in_world(self, robot: Arm) -> pin.SE3:
        """Goal pose in world: task frame · goal."""
        return self.task_frame(robot) * self.goal


def _checked_se3(value: Any, key: str, fail: Callable[[str, str], InvalidProblemError]) -> pin.SE3:
    if not isinstance(value, pin.SE3):
        raise fail(key, f"must be a pinocchio.SE3, got {type(value).__name__}")
    try:
        as_rotation(value.rotation, f"{key}.rotation")
    except InvalidArgumentError as exc:
        raise fail(key + ".rotation", "must be a rotation matrix (orthonormal, det = +1)") from exc
    if not np.all(np.isfinite(value.translation)):
        raise fail(key + ".translation", "must be finite")
    return pin.SE3(value)


# ---------------------------------------------------------------------------- file reading


def load_problem(path: str | os.PathLike[str]) -> ManipulationProblem:
    """Read a problem from a TOML file (schema: ``problems/README.md``).

    Args:
        path: the ``.toml`` file.

    Returns:
        The validated :class:`Problem`, with ``source`` set to ``path``.

    Raises:
        InvalidProblemError: If the file cannot be read, is not valid TOML, or a key is missing,
            unknown, of the wrong type or has an invalid value. The message names the file, the
            dotted key path and what was expected.
    """
    source = os.fspath(path)
    if not isinstance(source, str):
        source = os.fsdecode(source)
    try:
        with open(source, "rb") as handle:
            raw = handle.read()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InvalidProblemError(
            source, "<file>", f"cannot read the problem file: {reason}"
        ) from exc
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise InvalidProblemError(source, "<file>", f"must be UTF-8 text: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise InvalidProblemError(source, "<file>", f"malformed TOML: {exc}") from exc
    return problem_from_dict(data, source=source)


def problem_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> ManipulationProblem:
    """Build a :class:`Problem` from the parsed contents of a problem file.

    Args:
        data: the TOML document as a mapping (what ``tomllib.load`` returns).
        source: named in errors and stored as ``Problem.source``.

    Returns:
        The validated problem.

    Raises:
        InvalidProblemError: As :func:`load_problem`.
    """
    reader = _Reader(source)
    try:
        # Absurd magnitudes (1e300) overflow inside the constructors; the resulting inf/NaN is
        # rejected there with a key path, so the floating-point warnings add nothing.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return reader.problem(data)
    except InvalidProblemError:
        raise
    except (ArithmeticError, LookupError, TypeError, ValueError, RuntimeError) as exc:
        # Safety net: every expected failure is reported with its key path above; anything
        # that slips through still becomes an InvalidProblemError naming the innermost key reached.
        raise InvalidProblemError(source, reader.where, f"invalid value ({exc})") from exc


def _type_name(value: Any) -> str:
    names = {bool: "boolean", int: "integer", float: "float", str: "string"}
    if isinstance(value, Mapping):
        return "table"
    if isinstance(value, list):
        return "array"
    return names.get(type(value), type(value).__name__)


class _Reader:
    """Parses one problem document; every check names ``source`` and the dotted key path."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.where = "<document>"  # innermost key being read, for the safety net
        self.paths: dict[int, AnchorPath] = {}  # anchor paths by element index

    def fail(self, key: str, message: str) -> InvalidProblemError:
        return InvalidProblemError(self.source, key, message)

    # -------------------------------------------------------------- scalar and array types

    def table(self, value: Any, key: str) -> Mapping[str, Any]:
        self.where = key
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a table, got {_type_name(value)} {value!r}")
        return value

    def keys(
        self,
        table: Mapping[str, Any],
        key: str,
        required: tuple[str, ...],
        optional: tuple[str, ...] = (),
    ) -> None:
        allowed = required + optional
        for name in table:
            if name not in allowed:
                listed = ", ".join(sorted(allowed))
                raise self.fail(_join(key, name), f"unknown key (allowed here: {listed})")
        for name in required:
            if name not in table:
                raise self.fail(_join(key, name), "missing required key")

    def exclusive(self, table: Mapping[str, Any], key: str, *names: str) -> None:
        given = [n for n in names if n in table]
        if len(given) > 1:
            raise self.fail(
                _join(key, given[1]), f"give at most one of {', '.join(names)}, not several"
            )

    def number(self, value: Any, key: str, unit: str = "") -> float:
        self.where = key
        suffix = f" [{unit}]" if unit else ""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number{suffix}, got {_type_name(value)} {value!r}")
        try:
            x = float(value)
        except OverflowError as exc:
            raise self.fail(key, f"must be a finite number{suffix}, got {value!r}") from exc
        if not math.isfinite(x):
            raise self.fail(key, f"must be a finite number{suffix}, got {value!r}")
        return x

    def nonnegative(self, value: Any, key: str, unit: str, *, positive: bool = False) -> float:
        x = self.number(value, key, unit)
        if x < 0.0 or (positive and x == 0.0):
            bound = "> 0" if positive else ">= 0"
            raise self.fail(key, f"must be finite and {bound} [{unit}], got {value!r}")
        return x

    def integer(self, value: Any, key: str, minimum: int, maximum: int) -> int:
        self.where = key
        if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= maximum:
            raise self.fail(key, f"must be an integer in [{minimum}, {maximum}], got {value!r}")
        return value

    def string(self, value: Any, key: str) -> str:
        self.where = key
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {_type_name(value)} {value!r}")
        return value

    def boolean(self, value: Any, key: str) -> bool:
        self.where = key
        if not isinstance(value, bool):
            raise self.fail(key, f"must be a boolean (true/false), got {value!r}")
        return value

    def vector(self, value: Any, key: str, size: int, unit: str = "") -> np.ndarray:
        self.where = key
        suffix = f" [{unit}]" if unit else ""
        if not isinstance(value, list) or len(value) != size:
            raise self.fail(
                key,
                f"must be an array of {size} numbers{suffix}, got {_type_name(value)} {value!r}",
            )
        return np.array([self.number(v, f"{key}[{i}]", unit) for i, v in enumerate(value)])

    def rotation(self, value: Any, key: str) -> np.ndarray:
        self.where = key
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(key, f"must be a 3×3 array of arrays (rows), got {value!r}")
        R = np.array([self.vector(row, f"{key}[{i}]", 3) for i, row in enumerate(value)])
        try:
            if np.max(np.abs(R)) > 1.5:  # no rotation has such entries; also avoids overflow
                raise InvalidArgumentError(key, "has entries > 1")
            return as_rotation(R, key)
        except InvalidArgumentError as exc:
            raise self.fail(
                key,
                f"must be a rotation matrix (orthonormal within 1e-6, det = +1), got {R.tolist()}",
            ) from exc

    def orientation(self, table: Mapping[str, Any], key: str) -> np.ndarray:
        """``rotation`` (3×3 rows) or ``rpy`` [rad] of ``table``; identity if neither.

        Each rpy angle must be finite and within [−2π, 2π] rad: a larger one is almost surely
        an angle in degrees (the format has no degree form of ``rpy``).
        """
        self.exclusive(table, key, "rotation", "rpy")
        if "rotation" in table:
            return self.rotation(table["rotation"], _join(key, "rotation"))
        if "rpy" in table:
            rpy_key = _join(key, "rpy")
            rpy = self.vector(table["rpy"], rpy_key, 3, "rad")
            for i, angle in enumerate(rpy):
                if abs(angle) > 2.0 * math.pi:
                    raise self.fail(
                        f"{rpy_key}[{i}]",
                        f"must be an angle in [-2π, 2π] rad, got {angle!r} (rpy is in radians, "
                        f"not degrees: {angle!r}° would be {math.radians(angle):.6g} rad)",
                    )
            return np.asarray(pin.rpy.rpyToMatrix(*rpy))
        return np.eye(3)

    def pose(self, value: Any, key: str) -> pin.SE3:
        table = self.table(value, key)
        self.keys(table, key, ("translation",), ("rotation", "rpy"))
        translation = self.vector(table["translation"], _join(key, "translation"), 3, "m")
        return pin.SE3(self.orientation(table, key), translation)

    # -------------------------------------------------------------- sections

    def problem(self, data: Mapping[str, Any]) -> ManipulationProblem:
        doc = self.table(data, "<document>")
        self.keys(
            doc,
            "",
            ("name", "duration", "robot", "goal", "environment"),
            ("description", "expect_reachable", "controller", "sensor", "dynamics"),
        )
        name = self.string(doc["name"], "name")
        if not name.strip():
            raise self.fail("name", "must be a non-empty string")
        description = self.string(doc.get("description", ""), "description")
        expect = doc.get("expect_reachable")
        expect_reachable = None if expect is None else self.boolean(expect, "expect_reachable")
        q0, tool, robot = self.robot(doc["robot"])
        goal = self.goal(doc["goal"])
        environment = self.environment(doc["environment"])
        controller = self.controller(doc.get("controller", {}))
        sensor = self.config(doc.get("sensor", {}), "sensor", SensorConfig)
        for key, why in sensor_mismatches(controller, sensor):
            raise self.fail(key, why)
        dynamics = self.config(doc.get("dynamics", {}), "dynamics", DynamicsConfig)
        duration = self.nonnegative(doc["duration"], "duration", "s", positive=True)
        if duration < controller.dt:
            raise self.fail("duration", f"must be >= controller.dt = {controller.dt} s")
        self.where = "<document>"
        return ManipulationProblem(
            name=name,
            environment=environment,
            q0=q0,
            goal=goal,
            duration=duration,
            controller=controller,
            sensor=sensor,
            tool=tool,
            robot=robot,
            description=description,
            source=self.source,
            expect_reachable=expect_reachable,
            dynamics=dynamics,
            anchor_paths=self.paths,
        )

    def robot(self, value: Any) -> tuple[np.ndarray, pin.SE3 | None, RobotSpec]:
        """``q0`` (or ``q0_deg``), ``tool`` and the arm of the ``robot`` table.

        The arm is ``model`` (``"puma560"``, the default, or an example-robot-data name) or a
        ``urdf`` file (relative to the problem file), with ``frame`` and ``locked_joints``.
        ``q0`` must have one angle per joint, lie within the arm's joint limits and keep the
        scaled Jacobian's σ_min at or above the arm's damping threshold (0.05): from closer to
        a singularity the arm could not follow the planned twist exactly. For the PUMA 560 that
        is |sin q5| >= sin 5°, away from the wrist singularity (q5 = 0, joints 4 and 6
        aligned), just above the ≈ 4.6° (0.08 rad) where ``Puma560.twist_to_qdot`` starts
        damping near ``qn``. The shipped problems start at |q5| = 45°, the campaign's random
        starts at |q5| >= 20°.
        """
        table = self.table(value, "robot")
        self.keys(
            table, "robot", (), ("q0", "q0_deg", "tool", "model", "urdf", "frame", "locked_joints")
        )
        spec = self.robot_spec(table)
        tool = self.pose(table["tool"], "robot.tool") if "tool" in table else None
        try:
            robot = spec.build(tool)
        except InvalidArgumentError as exc:
            key = "robot.frame" if exc.argument == "frame" else "robot.model"
            if exc.argument == "locked_joints":
                key = "robot.locked_joints"
            elif exc.argument == "path":
                key = "robot.urdf"
            raise self.fail(key, str(exc)) from exc
        n = robot.n_joints
        if ("q0" in table) == ("q0_deg" in table):
            both = "q0" in table
            raise self.fail(
                "robot.q0_deg" if both else "robot.q0",
                "give exactly one of q0 [rad] or q0_deg [deg]"
                + (", not both" if both else " (missing)"),
            )
        if "q0" in table:
            key = "robot.q0"
            q0 = self.vector(table["q0"], key, n, "rad")
        else:
            key = "robot.q0_deg"
            q0 = np.deg2rad(self.vector(table["q0_deg"], key, n, "deg"))
        name = "PUMA 560" if spec.is_puma else f"arm ({spec.urdf or spec.model})"
        if not robot.within_limits(q0):
            lower, upper = robot.q_lower, robot.q_upper
            i = int(np.flatnonzero((q0 < lower) | (q0 > upper))[0])
            raise self.fail(
                f"{key}[{i}]",
                f"joint {i + 1} at {math.degrees(q0[i]):.6g}° ({q0[i]:.6g} rad) is outside the "
                f"{name}'s limits [{math.degrees(lower[i]):.6g}°, {math.degrees(upper[i]):.6g}°]"
                f" = [{lower[i]:.6g}, {upper[i]:.6g}] rad",
            )
        if isinstance(robot, Puma560):
            margin = robot.wrist_singularity_margin(q0)  # |sin q5|
            min_margin = math.sin(math.radians(5.0))
            if margin < min_margin:
                raise self.fail(
                    f"{key}[4]",
                    f"q5 = {math.degrees(q0[4]):.6g}° ({q0[4]:.6g} rad) is too close to the wrist"
                    f" singularity (q5 = 0: the axes of joints 4 and 6 align): |sin q5| = "
                    f"{margin:.3g} < sin 5° = {min_margin:.3g}; start with 5° <= |q5| <= 100°",
                )
        sigma_min = float(robot.singular_values(q0)[-1])
        if sigma_min < robot.damping_threshold:
            raise self.fail(
                key,
                f"is too close to a singularity of the {name}: the scaled Jacobian's smallest "
                f"singular value is {sigma_min:.3g} < {robot.damping_threshold:g}, where the "
                "arm starts damping and could not follow the planned twist exactly",
            )
        return q0, tool, spec

    def robot_spec(self, table: Mapping[str, Any]) -> RobotSpec:
        """The arm named by the ``robot`` table."""
        model = self.string(table.get("model", "puma560"), "robot.model")
        urdf = None
        if "urdf" in table:
            urdf_path = self.string(table["urdf"], "robot.urdf")
            base = os.path.dirname(self.source) if self.source != _PYTHON_SOURCE else ""
            urdf = os.path.join(base, urdf_path)
            if not os.path.isfile(urdf):
                raise self.fail("robot.urdf", f"no such file {urdf!r}")
        elif model != "puma560" and model not in KNOWN_ROBOTS and "frame" not in table:
            raise self.fail(
                "robot.model",
                f"unknown robot {model!r}: use 'puma560', one of {sorted(KNOWN_ROBOTS)} "
                "(example-robot-data), another example-robot-data name with `frame`, or `urdf`",
            )
        frame = self.string(table["frame"], "robot.frame") if "frame" in table else None
        locked = None
        if "locked_joints" in table:
            joints = self.table(table["locked_joints"], "robot.locked_joints")
            locked = tuple(
                (str(name), self.number(angle, f"robot.locked_joints.{name}", "rad or m"))
                for name, angle in joints.items()
            )
        return RobotSpec(model, urdf, frame, locked)

    def goal(self, value: Any) -> pin.SE3:
        table = self.table(value, "goal")
        if "planar" in table:
            self.keys(table, "goal", ("planar",))
            x, y, theta = self.vector(table["planar"], "goal.planar", 3, "m, m, rad")
            return pin.SE3(np.asarray(pin.rpy.rpyToMatrix(0.0, 0.0, theta)), np.array([x, y, 0.0]))
        if "translation" not in table and not set(table) - {"rotation", "rpy"}:
            raise self.fail("goal.translation", "missing: give `planar` or `translation`")
        return self.pose(table, "goal")

    def environment(self, value: Any) -> SpringEnvironment:
        table = self.table(value, "environment")
        self.keys(table, "environment", ("elements",))
        elements = table["elements"]
        self.where = "environment.elements"
        if not isinstance(elements, list) or not elements:
            raise self.fail(
                "environment.elements",
                "must be a non-empty array of tables ([[environment.elements]])",
            )
        built = []
        for i, e in enumerate(elements):
            key = f"environment.elements[{i}]"
            if isinstance(e, Mapping) and "anchor_path" in e:
                self.paths[i] = self.anchor_path(e["anchor_path"], _join(key, "anchor_path"))
                e = {k: v for k, v in e.items() if k != "anchor_path"}
            built.append(self.element(e, key))
        return SpringEnvironment(built)

    def anchor_path(self, value: Any, key: str) -> AnchorPath:
        """``anchor_path = [[t, dx, dy, dz], ...]``: the anchor's displacement [m] (task frame)
        at times t [s], strictly increasing from >= 0; linear in between, held outside."""
        self.where = key
        if not isinstance(value, list) or not value:
            raise self.fail(
                key, f"must be a non-empty array of [t, dx, dy, dz] rows [s, m], got {value!r}"
            )
        rows = [self.vector(row, f"{key}[{i}]", 4, "s, m, m, m") for i, row in enumerate(value)]
        times = np.array([row[0] for row in rows])
        for i in range(len(rows)):
            if times[i] < 0.0 or (i and times[i] <= times[i - 1]):
                raise self.fail(
                    f"{key}[{i}][0]",
                    f"times must be >= 0 and strictly increasing, got {times[: i + 1].tolist()}",
                )
        return AnchorPath(times, np.array([row[1:] for row in rows]))

    def element(self, value: Any, key: str) -> Element:
        table = self.table(value, key)
        if "kind" not in table:
            raise self.fail(_join(key, "kind"), f"missing required key (one of {ELEMENT_KINDS})")
        kind = table["kind"]
        if kind not in ELEMENT_KINDS:
            raise self.fail(
                _join(key, "kind"),
                f"unknown element kind {kind!r}; expected one of {ELEMENT_KINDS}",
            )
        builders = {
            "line_spring": self.line_spring,
            "bushing": self.bushing,
            "membrane": self.membrane,
        }
        element = self.construct(builders[kind], table, key)
        if "region" in table:
            region = self.region(table["region"], _join(key, "region"))
            element = RegionLimited(element, region)
        return element

    def construct(
        self, build: Callable[[Mapping[str, Any], str], Element], table: Mapping[str, Any], key: str
    ) -> Element:
        """Run ``build`` and turn the constructor's argument errors into key-path errors."""
        try:
            return build(table, key)
        except InvalidArgumentError as exc:
            argument = exc.argument.split(".")[0].split("[")[0]
            where = _join(key, argument) if argument in table else key
            message = str(exc)
            raise self.fail(where, f"invalid {table['kind']}: {message}") from exc
        except ArithmeticError as exc:  # e.g. a radius of 1e299 overflows the energy
            raise self.fail(key, f"invalid {table['kind']}: values out of range ({exc})") from exc

    def line_spring(self, table: Mapping[str, Any], key: str) -> Element:
        self.keys(
            table,
            key,
            ("kind", "anchor", "attachment", "stiffness"),
            ("rest_length", "pretension", "region"),
        )
        self.exclusive(table, key, "rest_length", "pretension")
        anchor = self.vector(table["anchor"], _join(key, "anchor"), 3, "m")
        attachment = self.vector(table["attachment"], _join(key, "attachment"), 3, "m")
        stiffness = self.nonnegative(
            table["stiffness"], _join(key, "stiffness"), "N/m", positive=True
        )
        rest_length: float | None = None
        if "rest_length" in table:
            rest_length = self.nonnegative(table["rest_length"], _join(key, "rest_length"), "m")
        elif "pretension" in table:
            pkey = _join(key, "pretension")
            pretension = self.nonnegative(table["pretension"], pkey, "N")
            installed = float(np.linalg.norm(anchor - attachment))
            rest_length = installed - pretension / stiffness
            if rest_length < 0.0:
                raise self.fail(
                    pkey,
                    f"must be <= stiffness × installed length = {stiffness * installed:.6g} N "
                    f"(the rest length would be negative), got {pretension!r}",
                )
        return LineSpring(anchor, attachment, stiffness, rest_length)

    def bushing(self, table: Mapping[str, Any], key: str) -> Element:
        self.keys(
            table,
            key,
            ("kind", "k_translation", "k_rotation"),
            ("anchor", "attachment", "region"),
        )
        identity = {"translation": [0.0, 0.0, 0.0]}
        anchor = self.pose(table.get("anchor", identity), _join(key, "anchor"))
        attachment = self.pose(table.get("attachment", identity), _join(key, "attachment"))
        k_t = self.stiffness_vector(table["k_translation"], _join(key, "k_translation"), "N/m")
        k_r = self.stiffness_vector(table["k_rotation"], _join(key, "k_rotation"), "N·m/rad")
        return Bushing(anchor, attachment, k_t, k_r)

    def stiffness_vector(self, value: Any, key: str, unit: str) -> np.ndarray:
        k = self.vector(value, key, 3, unit)
        for i, ki in enumerate(k):
            if ki < 0.0:
                raise self.fail(f"{key}[{i}]", f"must be >= 0 [{unit}], got {ki!r}")
        return k

    def membrane(self, table: Mapping[str, Any], key: str) -> Element:
        self.keys(
            table,
            key,
            ("kind", "center", "normal", "normal_stiffness", "in_plane_stiffness"),
            ("radius", "attachment", "n_springs", "region"),
        )
        center = self.vector(table["center"], _join(key, "center"), 3, "m")
        normal = self.vector(table["normal"], _join(key, "normal"), 3)
        k_n = self.nonnegative(
            table["normal_stiffness"], _join(key, "normal_stiffness"), "N/m", positive=True
        )
        k_in = self.nonnegative(
            table["in_plane_stiffness"], _join(key, "in_plane_stiffness"), "N/m", positive=True
        )
        radius = 0.1
        if "radius" in table:
            radius = self.nonnegative(table["radius"], _join(key, "radius"), "m", positive=True)
        attachment = None
        if "attachment" in table:
            attachment = self.vector(table["attachment"], _join(key, "attachment"), 3, "m")
        n_springs = 8
        if "n_springs" in table:
            n_springs = self.integer(table["n_springs"], _join(key, "n_springs"), 3, 1000)
        return Membrane(center, normal, k_n, k_in, radius, attachment, n_springs)

    def region(self, value: Any, key: str) -> Region:
        table = self.table(value, key)
        kind = table.get("kind")
        if kind not in REGION_KINDS:
            what = "missing required key" if kind is None else f"unknown region kind {kind!r}"
            raise self.fail(_join(key, "kind"), f"{what}; expected one of {REGION_KINDS}")
        try:
            if kind == "half_space":
                self.keys(table, key, ("kind", "point", "normal"))
                point = self.vector(table["point"], _join(key, "point"), 3, "m")
                normal = self.vector(table["normal"], _join(key, "normal"), 3)
                return HalfSpace(point, normal)
            self.keys(table, key, ("kind", "lower", "upper"))
            lower = self.vector(table["lower"], _join(key, "lower"), 3, "m")
            upper = self.vector(table["upper"], _join(key, "upper"), 3, "m")
            return Box(lower, upper)
        except InvalidArgumentError as exc:
            where = _join(key, exc.argument) if exc.argument in table else key
            raise self.fail(where, f"invalid {kind} region: {exc}") from exc

    def controller(self, value: Any) -> ControllerConfig:
        """``[controller]``: ``dt`` and one sub-table per component (``[controller.safety]``, …)."""
        table = self.table(value, "controller")
        for old in table:
            if old in RENAMED_KEYS["controller"]:
                raise self.fail(
                    _join("controller", old), f"was renamed: use {RENAMED_KEYS['controller'][old]}"
                )
            if old in GROUPS and isinstance(table[old], str):  # estimator = "rls", ...
                new = f"{old}.kind"
            elif old in RENAMED_FIELDS:
                new = RENAMED_FIELDS[old]
            else:
                continue
            if not isinstance(table[old], Mapping):
                raise self.fail(
                    _join("controller", old),
                    f"moved: use controller.{new} (a [controller.{new.split('.')[0]}] table)",
                )
        self.keys(table, "controller", (), ("dt", *GROUPS))
        groups = {
            name: self.config(table[name], _join("controller", name), cls)
            for name, cls in GROUPS.items()
            if name in table
        }
        try:
            top = {"dt": table["dt"]} if "dt" in table else {}
            return ControllerConfig(**top, **groups)
        except InvalidArgumentError as exc:
            raise self.fail(_join("controller", exc.argument), str(exc)) from exc

    def config(self, value: Any, key: str, cls: type[Any]) -> Any:
        table = self.table(value, key)
        names = tuple(f.name for f in dataclasses.fields(cls))
        self.keys(table, key, (), names)
        try:
            return cls(**table)
        except InvalidArgumentError as exc:
            raise self.fail(_join(key, exc.argument), str(exc)) from exc
        except (TypeError, ValueError, ArithmeticError) as exc:
            raise self.fail(key, f"invalid {cls.__name__}: {exc}") from exc


#: Keys of earlier schemas in ``[controller]`` that are not simply a field moved into a
#: component's table (those are :data:`~safe_manip.config.RENAMED_FIELDS`): what replaces them.
RENAMED_KEYS = {
    "controller": {
        "wrench_filter_window": (
            "controller.safety.sensor_filter_window (the filter inside the sensor, = "
            "sensor.filter_window) or controller.estimator.filter_window (the controller's own "
            "filter for the estimator)"
        ),
    },
}


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name
