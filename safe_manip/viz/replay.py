"""What the viewer draws: an :class:`~safe_manip.Episode` turned into a decimated scene.

:func:`build_replay` reads an episode together with the problem it was recorded on (the episode
stores neither the arm nor the environment's geometry, only per-tick arrays) and returns a
:class:`Replay`: a JSON-ready description of the scene, everything in **world** coordinates
[m] (the Pinocchio model's world frame, z up), frame by frame:

- the arm as a skeleton from its kinematic tree: one point per joint origin (Pinocchio forward
  kinematics of the model, ``data.oMi``), the end-effector frame and the tool frame, with a link
  between each joint and its parent and the joint axes (from the joint Jacobian, so any one-DoF
  joint type works). No meshes are needed: the PUMA 560 has none;
- the grasped object's pose (the tool frame, ``task frame · Episode.pose``) and its shape, the
  points of the object that the elements hold (object frame);
- every element of the environment with the force it carries (``Episode.element_forces``) and,
  for region-limited elements, whether it acts;
- the measured and true wrench (world axes, at the gripper point) and the limit w_max;
- the goal and task frames, the status, the true and measured wrench ratio in the limit's
  fixed metric ‖[f; m/L]‖ / w_max, the stiffness-estimate error and the stiffness region
  (:mod:`safe_manip.viz.regions`).

An episode has thousands of ticks (1 kHz); a replay keeps ``max_frames`` of them, evenly spaced,
plus the first, the last and the tick of the largest wrench ratio.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from ..arm import Arm
from ..environment import Bushing, Element, LineSpring, Membrane, RegionLimited
from ..estimation import stiffness_error
from ..exceptions import InvalidArgumentError, ReplayError
from ..manipulator import Status
from ..problems import ManipulationProblem
from ..simulation import Episode
from ..spatial import weighted_wrench_norm
from .regions import path_regions

__all__ = ["DEFAULT_MAX_FRAMES", "Replay", "build_replay", "frame_ticks"]

#: Frames kept by default: ~100 per simulated second for the shipped 4–5 s problems.
DEFAULT_MAX_FRAMES = 400

# Rounding of what is written: 10 µm, 1e-4 of a unit vector, 1 mN.
_POSITION_DIGITS = 5
_UNIT_DIGITS = 4
_FORCE_DIGITS = 3


@dataclass(frozen=True)
class Replay:
    """A decimated, JSON-ready scene of one episode (see the module docstring).

    Attributes:
        ticks: (F,) the episode ticks shown, increasing (read-only).
        data: the scene: ``meta``, ``arm``, ``object``, ``elements``, ``frames``, ``regions``,
            ``goal``, ``task_frame`` and ``camera``, in world coordinates [m].
    """

    ticks: np.ndarray
    data: dict[str, Any] = field(repr=False)

    def to_json(self) -> str:
        """The scene as compact JSON (no NaN: a missing value is ``null``)."""
        return json.dumps(self.data, separators=(",", ":"), allow_nan=False)


def frame_ticks(episode: Episode, max_frames: int = DEFAULT_MAX_FRAMES) -> np.ndarray:
    """The ticks a replay of ``episode`` keeps: evenly spaced, with the first, the last and
    the tick of the largest true wrench ratio (at most ``max_frames`` + 1 of them).

    Raises:
        InvalidArgumentError: if ``max_frames`` is not an integer >= 2.
    """
    if isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 2:
        raise InvalidArgumentError("max_frames", f"must be an integer >= 2, got {max_frames!r}")
    n = len(episode)
    even = np.round(np.linspace(0, n - 1, min(n, max_frames))).astype(int)
    peak = int(np.argmax(episode.wrench_ratio))
    ticks = np.unique(np.concatenate([even, [0, n - 1, peak]]))
    ticks.setflags(write=False)
    return ticks


# ---------------------------------------------------------------------- rounding helpers


def _rounded(values: Any, digits: int) -> Any:
    """Nested lists of floats rounded to ``digits``, NaN as None (JSON null)."""
    arr = np.round(np.asarray(values, dtype=float), digits)
    listed = arr.tolist()
    if np.all(np.isfinite(arr)):
        return listed
    return _nan_to_none(listed)


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, list):
        return [_nan_to_none(v) for v in value]
    return None if not math.isfinite(value) else value


def _quaternion(rotation: np.ndarray) -> list[float]:
    """[x, y, z, w] of a rotation matrix (three.js order)."""
    q = pin.Quaternion(np.asarray(rotation, dtype=float)).coeffs()  # x, y, z, w
    return list(np.round(q, 6).tolist())


def _pose(transform: pin.SE3) -> dict[str, list[float]]:
    return {
        "position": _rounded(transform.translation, _POSITION_DIGITS),
        "quaternion": _quaternion(transform.rotation),
    }


# ---------------------------------------------------------------------- the arm


@dataclass(frozen=True)
class _Skeleton:
    """Which points of the kinematic tree are drawn and how they are linked."""

    points: list[str]  # a name per point
    links: list[tuple[int, int, str]]  # (point a, point b, "link" | "tool")
    joints: list[tuple[int, int]]  # (point, velocity index) of each one-DoF joint


def _skeleton(arm: Arm) -> _Skeleton:
    model = arm.model
    names = ["base"]  # point 0: the world origin, where the tree is rooted
    point_of_joint = {0: 0}
    links: list[tuple[int, int, str]] = []
    joints: list[tuple[int, int]] = []
    for j in range(1, model.njoints):
        point_of_joint[j] = len(names)
        names.append(str(model.names[j]))
        links.append((point_of_joint[int(model.parents[j])], point_of_joint[j], "link"))
        joints.append((point_of_joint[j], int(model.joints[j].idx_v)))
    flange_joint = int(model.frames[arm.frame_id].parentJoint)
    names.append(arm.frame)
    links.append((point_of_joint[flange_joint], len(names) - 1, "link"))
    names.append("tool")
    links.append((len(names) - 2, len(names) - 1, "tool"))
    return _Skeleton(names, links, joints)


def _arm_frames(arm: Arm, skeleton: _Skeleton, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Skeleton points (F, P, 3) and joint axes (F, J, 3) in world for joint angles q (F, n)."""
    model, data = arm.model, arm.data
    points = np.zeros((len(q), len(skeleton.points), 3))
    axes = np.zeros((len(q), len(skeleton.joints), 3))
    for f, qf in enumerate(q):
        pin.forwardKinematics(model, data, qf)
        pin.updateFramePlacements(model, data)
        J = pin.computeJointJacobians(model, data, qf)  # world frame: angular rows are the axes
        for j in range(1, model.njoints):
            points[f, j] = data.oMi[j].translation
        points[f, -2] = data.oMf[arm.frame_id].translation
        points[f, -1] = data.oMf[arm.tool_frame_id].translation
        for i, (_, v) in enumerate(skeleton.joints):
            angular, linear = J[3:, v], J[:3, v]
            axis = angular if np.linalg.norm(angular) > 1e-9 else linear  # prismatic: linear
            axes[f, i] = axis / max(float(np.linalg.norm(axis)), 1e-12)
    return points, axes


def _arm_scene(arm: Arm, skeleton: _Skeleton, points: np.ndarray) -> dict[str, Any]:
    """The arm's static description; links shorter than 1 mm in every frame are dropped."""
    lengths = {
        (a, b): float(np.max(np.linalg.norm(points[:, b] - points[:, a], axis=1)))
        for a, b, _ in skeleton.links
    }
    links = [[a, b, kind] for a, b, kind in skeleton.links if lengths[(a, b)] > 1e-3]
    total = sum(length for (a, b), length in lengths.items() if length > 1e-3)
    return {
        "points": skeleton.points,
        "links": links,
        "joints": [point for point, _ in skeleton.joints],
        "radius": round(float(np.clip(0.014 * total, 0.008, 0.05)), 4),  # [m]
        "frame": arm.frame,
        "n_joints": arm.n_joints,
    }


# ---------------------------------------------------------------------- the environment


def _attachments(element: Element) -> list[np.ndarray]:
    """Points of the object (object frame) that ``element`` holds."""
    if isinstance(element, RegionLimited):
        return _attachments(element.element)
    if isinstance(element, LineSpring):
        return [element.attachment]
    if isinstance(element, Membrane):
        return [element.springs[0].attachment]
    if isinstance(element, Bushing):
        return [element.attachment.translation]
    return []


def _element_scene(element: Element, task_frame: pin.SE3) -> dict[str, Any]:
    """One element's static description in world coordinates (fixed parts) and in the object
    frame (the parts that move with the object)."""
    limited = isinstance(element, RegionLimited)
    inner = element.element if isinstance(element, RegionLimited) else element
    scene: dict[str, Any] = {"limited": limited}
    if isinstance(inner, LineSpring):
        scene.update(
            kind="line_spring",
            anchor=_rounded(task_frame.act(inner.anchor), _POSITION_DIGITS),
            attachment=_rounded(inner.attachment, _POSITION_DIGITS),
            stiffness=inner.stiffness,
        )
    elif isinstance(inner, Membrane):
        scene.update(
            kind="membrane",
            ring=[
                _rounded(task_frame.act(spring.anchor), _POSITION_DIGITS)
                for spring in inner.springs
            ],
            center=_rounded(task_frame.act(inner.center), _POSITION_DIGITS),
            attachment=_rounded(inner.springs[0].attachment, _POSITION_DIGITS),
            normal_stiffness=inner.normal_stiffness,
        )
    elif isinstance(inner, Bushing):
        scene.update(
            kind="bushing",
            anchor=_pose(task_frame * inner.anchor),
            attachment=_pose(inner.attachment),
            k_translation=inner.k_translation.tolist(),
            k_rotation=inner.k_rotation.tolist(),
        )
    else:  # an element kind the viewer does not know how to draw: listed, not drawn
        scene.update(kind="other", name=type(inner).__name__)
    return scene


def _object_shape(elements: Sequence[Element]) -> dict[str, Any]:
    """The grasped object: the gripper point and the points the elements hold (object frame),
    with the triangles of their convex hull (flat hulls included) when they span an area."""
    points = [np.zeros(3)]
    for element in elements:
        for p in _attachments(element):
            if min(float(np.linalg.norm(p - q)) for q in points) > 1e-6:
                points.append(np.asarray(p, dtype=float))
    triangles: list[list[int]] = []
    arr = np.array(points)
    spread = arr[1:] - arr[0]
    rank = np.linalg.matrix_rank(spread, tol=1e-6) if len(arr) >= 3 else 0
    if rank >= 2:
        from scipy.spatial import ConvexHull, QhullError

        try:
            if rank == 3:
                triangles = ConvexHull(arr).simplices.tolist()
            else:  # flat: the hull in the points' plane, one sheet of triangles (a fan)
                basis = np.linalg.svd(spread)[2][:2]  # (2, 3): the plane's axes
                ring = ConvexHull((arr - arr[0]) @ basis.T).vertices.tolist()
                triangles = [[ring[0], b, c] for b, c in itertools.pairwise(ring[1:])]
        except (QhullError, ValueError):  # pragma: no cover - degenerate beyond the rank test
            triangles = []
    return {"points": _rounded(arr, _POSITION_DIGITS), "triangles": triangles}


def _active(element: Element, pose_task: np.ndarray) -> list[bool]:
    """Whether ``element`` acts at each pose (F, 4, 4), task frame."""
    if not isinstance(element, RegionLimited):
        return [True] * len(pose_task)
    return [bool(element.region.contains(p[:3, 3])) for p in pose_task]


# ---------------------------------------------------------------------- checks


def _check_matches(
    episode: Episode, problem: ManipulationProblem, arm: Arm, task_frame: pin.SE3, label: str
) -> None:
    """The problem's arm must reproduce the episode's recorded poses."""

    def fail(message: str) -> ReplayError:
        return ReplayError(label, problem.source, message)

    if episode.q.shape[1] != arm.n_joints:
        raise fail(
            f"the episode has {episode.q.shape[1]} joint angles per tick, the problem's arm "
            f"has {arm.n_joints} joints: the episode was not recorded on this problem"
        )
    if len(episode.element_forces[0]) != len(problem.environment):
        raise fail(
            f"the episode records {len(episode.element_forces[0])} element forces per tick, the "
            f"problem's environment has {len(problem.environment)} elements: the episode was not "
            "recorded on this problem"
        )
    for k in sorted({0, len(episode) - 1}):
        recorded = episode.pose[k]
        replayed = task_frame.actInv(arm.fk(episode.q[k])).homogeneous
        error = float(np.max(np.abs(replayed - recorded)))
        if error > 1e-6:
            raise fail(
                f"the problem's arm and start pose do not reproduce the recorded pose of tick "
                f"{k} (differ by {error:.3g} m): the episode was not recorded on this problem "
                f"(episode {episode.name!r}, problem {problem.name!r})"
            )
        pose = pin.SE3(recorded[:3, :3], recorded[:3, 3])
        forces = problem.environment.element_forces(pose)
        error = float(np.max(np.abs(forces - episode.element_forces[k])))
        if error > 1e-6 * max(1.0, float(np.max(np.abs(forces)))):
            raise fail(
                f"the problem's environment does not reproduce the recorded element forces of "
                f"tick {k} (differ by {error:.3g} N): the episode was not recorded on this "
                f"problem (episode {episode.name!r}, problem {problem.name!r})"
            )


# ---------------------------------------------------------------------- build


def build_replay(
    episode: Episode,
    problem: ManipulationProblem,
    *,
    max_frames: int = DEFAULT_MAX_FRAMES,
    label: str | None = None,
) -> Replay:
    """The scene of ``episode`` as recorded on ``problem`` (see the module docstring).

    Args:
        episode: the recorded run.
        problem: the problem it was recorded on (the arm, the environment, the goal).
        max_frames: how many evenly spaced ticks to keep (>= 2), see :func:`frame_ticks`.
        label: how errors name the episode (default: its name).

    Returns:
        The :class:`Replay`.

    Raises:
        InvalidArgumentError: if ``episode`` or ``problem`` has the wrong type, or
            ``max_frames`` is not an integer >= 2.
        ReplayError: if the problem's arm and task frame do not reproduce the episode's
            recorded poses (the episode was recorded on another problem).
    """
    if not isinstance(episode, Episode):
        raise InvalidArgumentError("episode", f"must be an Episode, got {type(episode).__name__}")
    if not isinstance(problem, ManipulationProblem):
        raise InvalidArgumentError(
            "problem", f"must be a ManipulationProblem, got {type(problem).__name__}"
        )
    label = label or f"episode {episode.name!r}"
    ticks = frame_ticks(episode, max_frames)
    arm = problem.make_robot()
    task_frame = problem.task_frame(arm)
    _check_matches(episode, problem, arm, task_frame, label)
    config = problem.controller
    elements = problem.environment.elements

    skeleton = _skeleton(arm)
    points, axes = _arm_frames(arm, skeleton, episode.q[ticks])
    world = np.einsum("ij,njk->nik", task_frame.homogeneous, episode.pose[ticks])
    wrench = episode.wrench[ticks]  # world axes, at the gripper point (as recorded)
    wrench_true = episode.wrench_true[ticks]
    limit_length = config.safety.limit_length
    measured_ratio = [
        weighted_wrench_norm(w, limit_length) / episode.w_max if np.all(np.isfinite(w)) else np.nan
        for w in wrench
    ]
    k_error = [
        stiffness_error(episode.stiffness_estimate[k], episode.stiffness_true[k]) for k in ticks
    ]
    regions = path_regions(
        episode, task_frame, max(1, round(config.estimator.classify_period / config.dt))
    )
    region_of_frame = regions.per_tick[ticks]
    first_frame = {
        int(r): int(np.flatnonzero(region_of_frame == r)[0])
        for r in np.unique(region_of_frame)
        if r >= 0
    }
    statuses = [s.value for s in Status]
    status_index = {s: i for i, s in enumerate(statuses)}
    forces = episode.element_forces[ticks]
    active = np.array([_active(e, episode.pose[ticks]) for e in elements]).T  # (F, n)

    goal_world = task_frame * problem.goal
    arm_scene = _arm_scene(arm, skeleton, points)
    shape = _object_shape(elements)
    element_scenes = [_element_scene(e, task_frame) for e in elements]
    force_scale = float(np.max(episode.element_forces)) if episode.element_forces.size else 0.0

    # Camera: the bounding sphere of the arm over the run, and of the environment.
    env_points = [world[0, :3, 3], goal_world.translation]
    for scene in element_scenes:
        if scene["kind"] == "line_spring":
            env_points.append(np.array(scene["anchor"]))
        elif scene["kind"] == "membrane":
            env_points.extend(np.array(p) for p in scene["ring"])
        elif scene["kind"] == "bushing":
            env_points.append(np.array(scene["anchor"]["position"]))
    env_points.extend(task_frame.act(p) for p in np.array(shape["points"]))
    env = np.array(env_points)
    everything = np.concatenate([points.reshape(-1, 3), env])

    def sphere(p: np.ndarray) -> dict[str, Any]:
        center = 0.5 * (p.min(axis=0) + p.max(axis=0))
        radius = float(np.max(np.linalg.norm(p - center, axis=1)))
        return {"center": _rounded(center, _POSITION_DIGITS), "radius": round(radius, 4)}

    env_sphere = sphere(env)
    env_sphere["radius"] = max(env_sphere["radius"], 0.1)  # [m]: a hinge alone is tiny
    # Look at the environment from beyond it, 0.5 rad to the side of the direction base → env,
    # so that the arm reaches in from behind rather than between the camera and the springs.
    reach = np.asarray(env_sphere["center"]) - points[0, 1]
    azimuth = math.atan2(reach[1], reach[0]) + 0.5 if np.linalg.norm(reach[:2]) > 1e-6 else -1.2
    summary = episode.summary()
    t = episode.t[ticks]
    data: dict[str, Any] = {
        "meta": {
            "name": episode.name,
            "description": problem.description,
            "planner": episode.planner,
            "solver": episode.solver,
            "robot": problem.robot.urdf or problem.robot.model,
            "w_max": episode.w_max,  # [N]
            "limit_length": limit_length,  # [m]
            "dt": config.dt,  # [s]
            "ticks": len(episode),
            "duration": round(float(episode.t[-1]), 6),  # [s]
            "reached_goal": episode.reached_goal,
            "expect_reachable": problem.expect_reachable,
            "max_wrench_ratio": round(episode.max_wrench_ratio, 4),
            "max_wrench_ratio_time": round(float(episode.t[np.argmax(episode.wrench_ratio)]), 6),
            "final_position_error": round(summary["final_position_error_m"], 6),  # [m]
            "force_scale": round(force_scale, 3),  # [N], the colour map's top
            # [m/N]: w_max is drawn as a sphere of 0.8 times the environment's size
            "wrench_scale": round(0.8 * env_sphere["radius"] / episode.w_max, 6),
            "statuses": statuses,
            "region_source": regions.source,
        },
        "arm": arm_scene,
        "object": shape,
        "elements": element_scenes,
        "goal": _pose(goal_world),
        "task_frame": _pose(task_frame),
        "regions": [
            {"index": i, "label": label_i, "frame": first_frame.get(i)}
            for i, label_i in enumerate(regions.labels)
        ],
        "camera": {
            "all": sphere(everything),
            "environment": env_sphere,
            "azimuth": round(azimuth, 4),  # [rad] about world z, of the camera seen from the target
        },
        "frames": {
            "t": _rounded(t, 6),
            "tick": ticks.tolist(),
            "status": [status_index[str(s)] for s in episode.status[ticks]],
            "wrench_ratio": _rounded(episode.wrench_ratio[ticks], 4),
            "measured_ratio": _rounded(measured_ratio, 4),
            "force": _rounded(np.linalg.norm(wrench_true[:, :3], axis=1), _FORCE_DIGITS),
            "stiffness_error": _rounded(k_error, 4),
            "position_error": _rounded(episode.position_error[ticks], 6),
            "orientation_error": _rounded(episode.orientation_error[ticks], 5),
            "region": region_of_frame.tolist(),
            "points": _rounded(points, _POSITION_DIGITS),
            "axes": _rounded(axes, _UNIT_DIGITS),
            "object": [
                _rounded(w[:3, 3], _POSITION_DIGITS) + _quaternion(w[:3, :3]) for w in world
            ],
            "wrench": _rounded(wrench, _FORCE_DIGITS),
            "wrench_true": _rounded(wrench_true, _FORCE_DIGITS),
            "element_force": _rounded(forces, _FORCE_DIGITS),
            "active": active.astype(int).tolist(),
        },
    }
    return Replay(ticks, data)
