"""Closed-loop simulation (quasi-static, as the paper assumes) and the recorded ``Episode``."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._files import atomic_write
from .engine import Engine
from .environment.kernels import RowLayout
from .estimation import stiffness_error
from .exceptions import InvalidArgumentError, SafeManipError
from .loop import ClosedLoop, TickRecord
from .manipulator import Status
from .problems import ManipulationProblem


class EpisodeFileError(SafeManipError):
    """An episode file is missing, malformed or inconsistent."""


_ARRAYS = (
    "t",
    "q",
    "pose",
    "wrench",
    "wrench_true",
    "element_forces",
    "twist",
    "status",
    "task_error",
    "position_error",
    "orientation_error",
    "energy",
    "energy_estimate",
    "stiffness_estimate",
    "stiffness_true",
    "alpha",
    "wrench_ratio",
    "force_ratio",
    "solve_time",
    "tick_time",
)


@dataclass
class Episode:
    """One closed-loop run, tick by tick (N ticks).

    Frames: ``pose`` is the object (gripper) pose in the task frame (N, 4, 4); wrenches, twists
    and stiffnesses are in world axes about the gripper point, as the controller sees them.

    Attributes:
        t: time (N,) [s].
        q: joint angles (N, n) [rad], n joints.
        pose: object pose in the task frame (N, 4, 4).
        wrench: measured wrench (N, 6) (NaN where the sensor dropped out).
        wrench_true: true environment wrench (N, 6) [N, N·m].
        element_forces: force in each element (N, n) [N].
        twist: achieved gripper twist (N, 6) [m/s, rad/s].
        status: the tick's :class:`~safe_manip.Status` value (N,) str.
        task_error: α-weighted pose error ‖W ζ_d‖ (N,) [m].
        position_error: ‖r_g − r‖ (N,) [m]. orientation_error: rotation angle to goal (N,) [rad].
        energy: true stored energy (N,) [J], from its value at the start.
        energy_estimate: energy tracked by the controller from the work done (N,) [J].
        stiffness_estimate: K̂ used by the controller (N, 6, 6). stiffness_true: true K.
        alpha: α̂ weighing the controller's objective (N,) [m/rad].
        wrench_ratio: true ‖[f; m/L]‖ / w_max in the limit's fixed metric (N,).
        force_ratio: true ‖f‖ / w_max (N,).
        solve_time: QP solve time (N,) [s]. tick_time: wall time of ``step()`` (N,) [s].
        name, planner, solver, w_max: run metadata.
        qp: each tick's ``qpsolvers.Problem`` when simulated with ``record_qp=True``.
        atlas: the controller's :class:`~safe_manip.StiffnessAtlas` at the end of the run (the
            stiffness regions it found; not saved by :meth:`save`).
    """

    t: np.ndarray
    q: np.ndarray
    pose: np.ndarray
    wrench: np.ndarray
    wrench_true: np.ndarray
    element_forces: np.ndarray
    twist: np.ndarray
    status: np.ndarray
    task_error: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray
    energy: np.ndarray
    energy_estimate: np.ndarray
    stiffness_estimate: np.ndarray
    stiffness_true: np.ndarray
    alpha: np.ndarray
    wrench_ratio: np.ndarray
    force_ratio: np.ndarray
    solve_time: np.ndarray
    tick_time: np.ndarray
    name: str = ""
    planner: str = "qp"
    solver: str = "osqp"
    w_max: float = 25.0
    qp: list[Any] = field(default_factory=list, repr=False)
    atlas: Any = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def reached_goal(self) -> bool:
        """Whether the run ended with the stopping rule task(ζ) < ε² met."""
        return bool(len(self.status) and self.status[-1] == Status.GOAL_REACHED.value)

    @property
    def max_wrench_ratio(self) -> float:
        """max over ticks of the true ‖[f; m/L]‖ / w_max (the limit's fixed metric)."""
        return float(np.max(self.wrench_ratio))

    @property
    def max_force_ratio(self) -> float:
        """max over ticks of the true ‖f‖ / w_max."""
        return float(np.max(self.force_ratio))

    @property
    def stiffness_error(self) -> np.ndarray:
        """Relative error of the controller's estimate over ticks (N,), see
        :func:`~safe_manip.estimation.stiffness_error`."""
        return np.array(
            [
                stiffness_error(a, b)
                for a, b in zip(self.stiffness_estimate, self.stiffness_true, strict=True)
            ]
        )

    def summary(self) -> dict[str, Any]:
        """Headline numbers of the run."""
        moving = self.status != Status.PROBING.value
        tick_times = self.tick_time[moving] if np.any(moving) else self.tick_time
        return {
            "name": self.name,
            "planner": self.planner,
            "solver": self.solver,
            "ticks": len(self),
            "duration_s": float(self.t[-1]) if len(self) else 0.0,
            "reached_goal": self.reached_goal,
            "final_position_error_m": float(self.position_error[-1]),
            "final_orientation_error_rad": float(self.orientation_error[-1]),
            "max_wrench_ratio": self.max_wrench_ratio,
            "max_force_ratio": self.max_force_ratio,
            "max_element_force_N": float(np.max(self.element_forces)),
            "final_stiffness_error": float(self.stiffness_error[-1]),
            "tick_time_median_us": float(np.median(tick_times) * 1e6),
            "tick_time_p95_us": float(np.percentile(tick_times, 95) * 1e6),
        }

    # ------------------------------------------------------------------ files

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the episode to ``path`` (.npz, no pickle), atomically (temp file + rename)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays["status"] = np.asarray(self.status, dtype=str)
        meta = {"name": self.name, "planner": self.planner, "solver": self.solver}
        for key, value in meta.items():
            arrays[key] = np.array(value, dtype=str)
        arrays["w_max"] = np.array(self.w_max)
        with atomic_write(path) as handle:
            np.savez_compressed(handle, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Episode:
        """Read an episode written by :meth:`save`; validate what it reads.

        Every per-tick array must have one entry per tick of ``t`` (N >= 1) and the shape, dtype
        and values :func:`simulate` writes: floats, finite except where the simulator itself
        writes NaN (``wrench`` where the sensor dropped out, ``task_error`` on ticks that planned
        nothing, such as holds and retraces); ``t`` strictly increasing; every ``pose`` a rigid
        transform (SE(3) within 1e-6); every ``status`` a :class:`~safe_manip.Status` value.

        Args:
            path: the ``.npz`` file.

        Returns:
            The episode (``qp`` empty and ``atlas`` ``None``: they are not saved).

        Raises:
            EpisodeFileError: if the file is missing or unreadable, or an array is missing or of
                the wrong shape, dtype or value. The message names the file and the array.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                contents = {key: data[key] for key in data.files}
        except FileNotFoundError as exc:
            raise EpisodeFileError(f"{path}: no such file") from exc
        except Exception as exc:
            raise EpisodeFileError(f"{path}: not a readable .npz episode ({exc})") from exc
        missing = [
            name
            for name in (*_ARRAYS, "name", "planner", "solver", "w_max")
            if name not in contents
        ]
        if missing:
            raise EpisodeFileError(f"{path}: missing arrays {missing}")

        def fail(name: str, message: str) -> EpisodeFileError:
            return EpisodeFileError(f"{path}: `{name}`: {message}")

        for key, value in contents.items():
            if not isinstance(value, np.ndarray):  # NpzFile returns a non-.npy member as bytes
                raise fail(key, "is not a .npy array (corrupt member)")

        # Shape of one tick's entry; None: any size (one force per element, one angle per joint).
        tick_shapes: dict[str, tuple[int | None, ...]] = {name: () for name in _ARRAYS}
        tick_shapes.update(
            q=(None,),
            pose=(4, 4),
            wrench=(6,),
            wrench_true=(6,),
            element_forces=(None,),
            twist=(6,),
            stiffness_estimate=(6, 6),
            stiffness_true=(6, 6),
        )
        t = contents["t"]
        if t.ndim == 0:
            raise fail(
                "t", f"must be an array of shape (N,), one time per tick, got a 0-d array {t!r}"
            )
        if t.ndim != 1:
            raise fail("t", f"must have shape (N,), one time per tick, got shape {t.shape}")
        n = len(t)
        if n == 0:
            raise fail("t", "holds no ticks; an episode has at least one tick")
        for name, shape in tick_shapes.items():
            arr = contents[name]
            expected = "(" + ", ".join(["N", *("n" if s is None else str(s) for s in shape)])
            expected += ",)" if not shape else ")"
            if arr.ndim == 0:
                raise fail(name, f"must be an array of shape {expected}, got a 0-d array {arr!r}")
            if len(arr) != n:
                raise fail(name, f"has {len(arr)} ticks, `t` has {n}")
            if arr.ndim != 1 + len(shape) or any(
                s is not None and s != a for s, a in zip(shape, arr.shape[1:], strict=True)
            ):
                raise fail(name, f"has shape {arr.shape}, expected {expected} (N = {n} ticks)")
            if name == "q" and arr.shape[1] < 6:
                raise fail(name, f"has shape {arr.shape}: an arm has >= 6 joints, (N, n >= 6)")
            kind = "U" if name == "status" else "f"
            if arr.dtype.kind != kind:
                what = "strings (Status values)" if kind == "U" else "floats"
                raise fail(name, f"must hold {what}, got dtype {arr.dtype}")

        # Derived from the enum so that a new member is accepted without touching this.
        valid = {s.value for s in Status}
        status = contents["status"]
        unknown = ~np.isin(status, list(valid))
        if unknown.any():
            first = int(np.flatnonzero(unknown)[0])
            raise fail(
                "status",
                f"unknown status {str(status[first])!r} in tick {first}; expected one of "
                f"{sorted(valid)}",
            )

        # NaN is written only where there is no value: the measured wrench of a sensor dropout,
        # the task error of a tick that planned nothing (a hold or a retrace).
        may_be_nan = {
            "wrench": "NaN (sensor dropout)",
            "task_error": "NaN (a tick that planned nothing)",
        }
        for name in _ARRAYS:
            if name == "status":
                continue
            values = contents[name]
            bad = np.isinf(values) if name in may_be_nan else ~np.isfinite(values)
            if bad.any():
                first = int(np.argwhere(bad)[0][0])
                if name in may_be_nan:
                    message = f"±inf (first in tick {first}); only {may_be_nan[name]} is allowed"
                else:
                    message = f"non-finite values (first in tick {first})"
                raise fail(name, message)

        steps = np.diff(t)
        if (steps <= 0.0).any():
            k = int(np.flatnonzero(steps <= 0.0)[0])
            raise fail(
                "t",
                f"must be strictly increasing, got t[{k + 1}] = {t[k + 1]!r} <= t[{k}] = {t[k]!r}",
            )

        pose = contents["pose"]
        rotation = pose[:, :3, :3]
        last_row = np.abs(pose[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1)
        orthonormal = np.abs(np.swapaxes(rotation, 1, 2) @ rotation - np.eye(3)).max(axis=(1, 2))
        not_se3 = (last_row > 1e-6) | (orthonormal > 1e-6) | (np.linalg.det(rotation) <= 0.0)
        if not_se3.any():
            k = int(np.flatnonzero(not_se3)[0])
            raise fail(
                "pose",
                f"tick {k} is not a rigid transform (SE(3): last row [0, 0, 0, 1], rotation "
                f"orthonormal within 1e-6 with det +1), got {pose[k].tolist()}",
            )

        for key in ("name", "planner", "solver"):
            value = contents[key]
            if value.shape != () or value.dtype.kind != "U":
                raise fail(key, f"must be a 0-d string array, got {value!r}")
        w_max = contents["w_max"]
        if (
            w_max.shape != ()
            or w_max.dtype.kind not in "fiu"
            or not np.isfinite(w_max)
            or not w_max > 0.0
        ):
            raise fail("w_max", f"must be a finite positive scalar [N], got {w_max!r}")

        kwargs: dict[str, Any] = {name: contents[name] for name in _ARRAYS}
        kwargs["status"] = status.astype(str)
        for key in ("name", "planner", "solver"):
            kwargs[key] = str(contents[key])
        kwargs["w_max"] = float(w_max)
        return cls(**kwargs)


_STATUS_DTYPE = f"<U{max(len(s.value) for s in Status)}"

#: The per-tick scalars the recorder keeps, in the order of its scalar columns.
_SCALARS = ("t", "task_error", "energy_estimate", "alpha", "solve_time", "tick_time")


class EpisodeRecorder:
    """Observer of a :class:`~safe_manip.loop.ClosedLoop` that records an :class:`Episode`.

    Each tick is written into arrays allocated for the whole run at the first tick — the
    tick's environment row (:attr:`TickRecord.row <safe_manip.loop.TickRecord>`) as it is,
    the controller's vectors, its scalars in one row — and :meth:`episode` cuts them into the
    episode's arrays and derives the rest (the pose errors to the goal, the wrench ratios,
    the energy from its start) for all ticks at once.

    Args:
        record_qp: keep every tick's ``qpsolvers.Problem``.
    """

    def __init__(self, record_qp: bool = False) -> None:
        self.record_qp = record_qp
        self._n = 0
        self._layout: RowLayout | None = None
        self._qps: list[Any] = []

    def _allocate(self, loop: ClosedLoop, record: TickRecord) -> None:
        n = loop.n_ticks
        self._layout = record.layout
        self._rows = np.zeros((n, len(record.row)))
        self._q = np.zeros((n, len(record.q)))
        self._wrench = np.zeros((n, 6))
        self._twist = np.zeros((n, 6))
        self._stiffness = np.zeros((n, 6, 6))
        self._status = np.empty(n, dtype=object)  # Status members (their values at the end)
        self._scalars = np.zeros((n, len(_SCALARS)))

    def observe(self, loop: ClosedLoop, record: TickRecord) -> bool:
        result = record.result
        if result is None:  # step raised: nothing to record
            return True
        k = self._n
        if k == 0:
            self._allocate(loop, record)
        elif record.layout is not self._layout:
            raise InvalidArgumentError(
                "environment",
                f"has {len(record.element_force)} elements at tick {record.k}, another number "
                "at the start: an Episode records a fixed number of elements",
            )
        self._rows[k] = record.row
        self._q[k] = record.q
        self._wrench[k] = record.measured
        self._twist[k] = result.twist
        self._stiffness[k] = result.stiffness
        self._status[k] = result.status
        self._scalars[k] = (
            record.t,
            result.task_error,
            loop.manipulator.energy.energy,
            result.alpha,
            result.solve_time,
            record.tick_time,
        )
        self._n = k + 1
        if self.record_qp and result.problem is not None:
            self._qps.append(result.problem)
        return False

    def episode(self, loop: ClosedLoop) -> Episode:
        """The recorded :class:`Episode`."""
        n = self._n
        if n == 0 or self._layout is None:
            n_q, n_el = loop.robot.n_joints, len(loop.problem.environment)
            arrays = {name: np.zeros((0,)) for name in _ARRAYS}
            arrays.update(
                q=np.zeros((0, n_q)),
                pose=np.zeros((0, 4, 4)),
                element_forces=np.zeros((0, n_el)),
                status=np.zeros((0,), dtype=str),
            )
        else:
            rows, layout = self._rows[:n], self._layout
            arrays = {name: self._scalars[:n, i].copy() for i, name in enumerate(_SCALARS)}
            world = rows[:, layout.transform_world].reshape(n, 4, 4)
            arrays.update(
                q=self._q[:n].copy(),
                pose=rows[:, layout.transform_task].reshape(n, 4, 4).copy(),
                wrench=self._wrench[:n].copy(),
                wrench_true=rows[:, layout.wrench].copy(),
                element_forces=rows[:, layout.force].copy(),
                twist=self._twist[:n].copy(),
                status=np.array([s.value for s in self._status[:n]], dtype=_STATUS_DTYPE),
                stiffness_estimate=self._stiffness[:n].copy(),
                stiffness_true=rows[:, layout.stiffness].reshape(n, 6, 6).copy(),
                # Summed as the elements come (the energy of the whole environment) [J].
                energy=np.array([sum(e) for e in rows[:, layout.energy].tolist()]),
            )
            arrays.update(self._derived(loop, arrays, world))
        c = loop.config
        return Episode(
            **arrays,
            name=loop.problem.name,
            planner=c.planning.planner,
            solver=c.planning.solver,
            w_max=c.safety.w_max,
            qp=self._qps,
            atlas=loop.manipulator.atlas,
        )

    @staticmethod
    def _derived(
        loop: ClosedLoop, arrays: dict[str, np.ndarray], world: np.ndarray
    ) -> dict[str, np.ndarray]:
        """The per-tick values derived from the recorded ones, for all ticks at once."""
        c = loop.config
        goal = loop.goal_world
        # Rotation angle of R_g Rᵀ (the norm of pose_error's rotation vector), by atan2 of its
        # sine and cosine: accurate at every angle (arccos of the trace is not near 0).
        relative = np.asarray(goal.rotation) @ np.swapaxes(world[:, :3, :3], 1, 2)
        skew = np.stack(
            [
                relative[:, 2, 1] - relative[:, 1, 2],
                relative[:, 0, 2] - relative[:, 2, 0],
                relative[:, 1, 0] - relative[:, 0, 1],
            ],
            axis=1,
        )
        cosine = 0.5 * (np.trace(relative, axis1=1, axis2=2) - 1.0)
        sine = 0.5 * np.sqrt(np.einsum("ij,ij->i", skew, skew))
        w = arrays["wrench_true"]
        f2 = np.einsum("ij,ij->i", w[:, :3], w[:, :3])
        m2 = np.einsum("ij,ij->i", w[:, 3:], w[:, 3:])
        L = c.safety.limit_length
        return {
            "energy": arrays["energy"] - arrays["energy"][0],
            "position_error": np.linalg.norm(goal.translation - world[:, :3, 3], axis=1),
            "orientation_error": np.arctan2(sine, cosine),
            "wrench_ratio": np.sqrt(f2 + m2 / L**2) / c.safety.w_max,
            "force_ratio": np.sqrt(f2) / c.safety.w_max,
        }


def simulate(
    problem: ManipulationProblem,
    *,
    planner: str | None = None,
    solver: str | None = None,
    estimator: str | None = None,
    excitation: str | None = None,
    seed: int = 0,
    progress: bool = False,
    record_qp: bool = False,
    stop_at_goal: bool = True,
    latency: int | None = None,
    engine: str | Engine = "quasi_static",
) -> Episode:
    """Run ``problem`` in closed loop (:class:`~safe_manip.loop.ClosedLoop`) and record it.

    Quasi-static, as the paper assumes: each tick the sensor reads the environment's wrench at
    the current pose, the controller steps, and the joints integrate its velocity for ``dt``.
    The task frame is the object's initial pose, FK(q₀).

    Args:
        problem: what to run.
        planner: override ``problem.controller.planning.planner`` (``"qp"`` or ``"potential"``).
        solver: override ``problem.controller.planning.solver`` (any installed qpsolvers backend).
        estimator: override ``problem.controller.estimator.kind`` (``"rls"`` or ``"probe"``).
        excitation: override ``problem.controller.excitation.kind``.
        seed: seed of the sensor noise.
        progress: print a progress bar on stderr.
        record_qp: keep every tick's ``qpsolvers.Problem`` in ``Episode.qp``.
        stop_at_goal: end the run at the first tick that reports the goal reached.
        latency: ticks after which the simulated joints execute a command (default: the
            controller's declared ``command_latency``; another value tests a wrong declaration).
        engine: the physics between ticks (:mod:`safe_manip.engine`): ``"quasi_static"`` (the
            paper's assumption, default) or ``"mujoco"`` (arm dynamics, servos, wrist F/T
            sensor; ``pip install 'safe-manip[mujoco]'``), or an ``Engine``.

    Returns:
        The recorded :class:`Episode`.
    """
    if not isinstance(problem, ManipulationProblem):
        raise InvalidArgumentError(
            "problem", f"must be a ManipulationProblem, got {type(problem).__name__}"
        )
    config = problem.controller
    overrides = {
        ("planning", "planner"): planner,
        ("planning", "solver"): solver,
        ("estimator", "kind"): estimator,
        ("excitation", "kind"): excitation,
    }
    changes: dict[str, dict[str, Any]] = {}
    for (group, key), value in overrides.items():
        if value:
            changes.setdefault(group, {})[key] = value
    if changes:
        config = config.replace(**changes)
    loop = ClosedLoop(problem, config=config, seed=seed, latency=latency, engine=engine)
    recorder = EpisodeRecorder(record_qp)
    loop.run([recorder], stop_at_goal=stop_at_goal, progress=progress)
    return recorder.episode(loop)
