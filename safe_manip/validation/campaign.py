"""Randomised safety campaigns: random problems, faults, a per-tick checker, parallel runs.

The wrench limit is a safety promise, so it is checked at **every tick** of every closed-loop run
against the *true* environment wrench (the controller only ever sees the sensor):

- ‖[f; m/L]‖ <= 1.01 w_max in the limit's fixed metric (as :class:`Episode`);
- ‖f‖ <= 1.01 w_max;
- no ``GOAL_REACHED`` while the true wrench is above the limit;
- the joint angles, the command and the true wrench are finite, and no exception escapes;
- the joints stay within their limits.

Beside the check, each trial records the paper's ‖Γ₆ w‖ with the α of the *true* K at that
pose (a diagnostic, not a check).

:func:`random_trial` draws a problem (1–8 pretensioned line springs with random anchors and
stiffnesses 100–5000 N/m, or a bushing as a flexible hinge or a prismatic guide, or a membrane,
each possibly with extra springs; a random valid start near ``qn``; a goal scaled so that the
straight path to it needs a chosen fraction of the limit — some reachable, some not) and a fault
(sensor noise, dropouts, stale samples, spikes, bias drift, solver failures, a spring added
mid-run, a wrong stiffness estimate). :func:`closed_loop` runs it with the fault injected and
:func:`run_campaign` runs many trials in parallel (a
:class:`~concurrent.futures.ProcessPoolExecutor` on all local cores, or a Dask cluster given
its scheduler address) and summarises them in a JSON-able :class:`CampaignReport`, written
atomically.

Reachability is decided by an oracle that knows the true environment
(:func:`reachability`): the weighted wrench along the straight path (linear translation,
geodesic rotation) from the start to the goal. "Goal reached whenever safely reachable" is only
counted on trials the oracle calls clearly reachable (peak <= 0.8 of the planning limit) and whose
fault leaves the environment and the measurement's bias unchanged.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import qpsolvers
from numba import njit

from .._files import atomic_write
from ..config import ControllerConfig, DynamicsConfig, SensorConfig
from ..engine import make_engine
from ..environment import Bushing, Element, LineSpring, Membrane, SpringEnvironment
from ..environment.kernels import RowLayout
from ..environment.motion import AnchorPath
from ..estimation import ProbeEstimator, StiffnessEstimator, make_estimator
from ..exceptions import InvalidArgumentError, SafeManipError
from ..loop import ClosedLoop, TickRecord
from ..manipulator import Status
from ..planning.solvers import (
    OsqpWorkspace,
    SolveOutcome,
    SolveStatus,
    TickSolver,
    make_tick_solver,
)
from ..problems import ManipulationProblem
from ..robot import Puma560
from ..spatial import rotate_stiffness, stiffness_alpha, weighted_wrench_norm

__all__ = [
    "DYNAMIC_FAULTS",
    "FAULTS",
    "LIMIT_SLACK",
    "MAX_ENVIRONMENT_SPEED",
    "CampaignFileError",
    "CampaignReport",
    "FaultPlan",
    "Reachability",
    "ScaledStiffnessEstimator",
    "Trial",
    "TrialOutcome",
    "WrappedEstimator",
    "closed_loop",
    "load_report",
    "random_trial",
    "reachability",
    "run_campaign",
    "run_trial",
]

#: The true ‖Γ₆ w‖ and ‖f‖ may exceed w_max by 1 % at most (the acceptance tests' bound).
LIMIT_SLACK = 1.01

#: L [m] of the limit's metric for the campaign's trials (the default controller's).
LIMIT_LENGTH = ControllerConfig().safety.limit_length

#: Faults a random trial may carry (``"none"``: an ideal sensor, nothing injected).
FAULTS = (
    "none",
    "sensor_noise",
    "dropout",
    "stale",
    "spike",
    "bias_drift",
    "solver_failure",
    "spring_added",
    "stiffness_x0.1",
    "stiffness_x10",
    "estimate_blind",
    "estimate_rotated",
    "estimate_other_region",
    "estimate_frozen",
    "estimate_near_zero",
    "filter_mismatch",
    "stiff_spring_added",
)

#: Faults of the world beyond the quasi-static loop (drawn only when asked for, e.g. by
#: ``safe-manip campaign --engine mujoco``): a declared command latency of 1–3 ticks, a gripper
#: of 0.2–1 kg between the F/T sensor and the grasp (inertia-compensated), and an anchor moving at
#: up to :data:`MAX_ENVIRONMENT_SPEED` for 1 s (declared as ``environment_speed``).
DYNAMIC_FAULTS = ("command_latency", "gripper_inertia", "moving_anchor")

#: The largest environment speed [m/s] the campaign's moving anchors are drawn up to.
MAX_ENVIRONMENT_SPEED = 0.05

#: Faults of the stiffness estimate: the controller sees a distorted K̂ (:class:`WrappedEstimator`).
ESTIMATE_FAULTS = frozenset(f for f in FAULTS if f.startswith(("stiffness_x", "estimate_")))

#: Faults under which a clearly reachable goal must still be reached: they neither change the
#: environment nor bias the measurement for good (a bias, or a new spring, can make the goal
#: unreachable or make the controller stop short, legitimately).
GOAL_PRESERVING_FAULTS = frozenset(FAULTS) - {
    "bias_drift",
    "spring_added",
    "stiff_spring_added",
    "filter_mismatch",  # detected at the start: the controller stops, as it must
}

#: A goal is "clearly reachable" if the oracle's peak stays below this fraction of the
#: planning limit (1 − safety_margin)·w_max.
REACHABLE_FRACTION = 0.8

#: A goal is "unreachable" if the weighted wrench at the goal itself exceeds the planning limit
#: by this factor: no path reaches it within the limit.
UNREACHABLE_FACTOR = 1.05

_MAX_RECORDED_VIOLATIONS = 5  # per trial and kind; all are counted


class CampaignFileError(SafeManipError):
    """A campaign report file is missing, malformed or inconsistent."""


# ---------------------------------------------------------------------------- faults


_IDENTITY = np.eye(6)
_ZERO = np.zeros((6, 6))
for _constant in (_IDENTITY, _ZERO):
    _constant.setflags(write=False)


class WrappedEstimator(StiffnessEstimator):
    """Another estimator, passed through: a base for estimators that falsify its K̂.

    Every member of :class:`~safe_manip.StiffnessEstimator` is the wrapped estimator's own
    (probe, excitation, uncertainty, exploring, settled); subclasses override :meth:`distort`,
    which turns the wrapped K̂ into what the controller sees. :attr:`updates` counts the ticks
    since it became ready.

    Args:
        inner: the estimator to wrap.
    """

    #: Only the K̂ the controller sees differs from ``inner``'s: the fused tick
    #: (:mod:`safe_manip.fused`) runs the wrapped estimator and asks this one for ``stiffness``.
    passes_through = True

    def __init__(self, inner: StiffnessEstimator) -> None:
        if not isinstance(inner, StiffnessEstimator):
            raise InvalidArgumentError("inner", f"must be a StiffnessEstimator, got {inner!r}")
        self.inner = inner
        self.updates = 0

    def distort(self, K: np.ndarray) -> np.ndarray:
        """What the controller sees of the wrapped estimate ``K`` (6, 6) (default: ``K``)."""
        return K

    def linear_view(self, updates: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`distort` as K ↦ A K B + C (three (6, 6)) once :attr:`updates` is
        ``updates``, for the fused tick's compiled call; None if it cannot say (a subclass that
        overrides only :meth:`distort`: the fused tick then asks :attr:`stiffness`)."""
        if type(self).distort is WrappedEstimator.distort:
            return _IDENTITY, _IDENTITY, _ZERO
        return None

    @property
    def ready(self) -> bool:
        return self.inner.ready

    @property
    def stiffness(self) -> np.ndarray:
        K = self.inner.stiffness
        return self.distort(K) if self.inner.ready else K

    @property
    def uncertainty(self) -> float:
        return self.inner.uncertainty

    @property
    def exploring(self) -> bool:
        return self.inner.exploring

    @property
    def settled(self) -> bool:
        return self.inner.settled

    def settle_at_goal(self) -> bool:
        return self.inner.settle_at_goal()

    def probe_twist(self, pose: pin.SE3, wrench: np.ndarray) -> np.ndarray:
        return self.inner.probe_twist(pose, wrench)

    def update(self, pose: pin.SE3, wrench: np.ndarray) -> None:
        self.updates += 1
        self.inner.update(pose, wrench)

    def excitation_twist(self, limit_gap: float) -> np.ndarray:
        return self.inner.excitation_twist(limit_gap)


class ScaledStiffnessEstimator(WrappedEstimator):
    """A wrong stiffness estimate: ``factor`` × the wrapped estimator's K̂.

    For ``duration`` [ticks] after the wrapped estimator becomes ready (``None``: for good), the
    controller sees ``factor · K̂``; everything else (probe, excitation, lag correction) is the
    wrapped estimator's own. With a :class:`~safe_manip.ProbeEstimator` and ``duration=None``
    this is a fixed wrong K; with RLS and a finite ``duration`` a wrong initial K that the
    online estimate then replaces.

    Args:
        inner: the estimator to wrap.
        factor: scale of the estimate, > 0.
        duration: ticks for which the scale applies once ready; ``None`` for ever.
    """

    def __init__(
        self, inner: StiffnessEstimator, factor: float, duration: int | None = None
    ) -> None:
        super().__init__(inner)
        if not (isinstance(factor, int | float) and np.isfinite(factor) and factor > 0.0):
            raise InvalidArgumentError("factor", f"must be a finite number > 0, got {factor!r}")
        if duration is not None and (not isinstance(duration, int) or duration < 0):
            raise InvalidArgumentError("duration", f"must be an int >= 0 or None, got {duration!r}")
        self.factor = float(factor)
        self.duration = duration

    @property
    def scaling(self) -> bool:
        """Whether the estimate is scaled this tick."""
        return self._scales(self.updates)

    def _scales(self, updates: int) -> bool:
        return self.duration is None or updates < self.duration

    def distort(self, K: np.ndarray) -> np.ndarray:
        return self.factor * K if self.scaling else K

    def linear_view(self, updates: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        scale = self.factor * _IDENTITY if self._scales(updates) else _IDENTITY
        return scale, _IDENTITY, _ZERO


class BlindStiffnessEstimator(WrappedEstimator):
    """An estimate blind along one direction: K̂ (I − u uᵀ), so motion along u looks free.

    Args:
        inner: the estimator to wrap.
        direction: the blind twist direction u (6,) (normalised here).
    """

    def __init__(self, inner: StiffnessEstimator, direction: np.ndarray) -> None:
        super().__init__(inner)
        u = np.asarray(direction, dtype=float)
        if u.shape != (6,) or not np.all(np.isfinite(u)) or not np.linalg.norm(u) > 0.0:
            raise InvalidArgumentError("direction", f"must be a finite non-zero (6,), got {u!r}")
        u = u / np.linalg.norm(u)
        self.projector = np.eye(6) - np.outer(u, u)

    def distort(self, K: np.ndarray) -> np.ndarray:
        return K @ self.projector

    def linear_view(self, updates: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _IDENTITY, self.projector, _ZERO


class RotatedStiffnessEstimator(WrappedEstimator):
    """An estimate whose eigenvectors are rotated: B K̂ Bᵀ with B = diag(R, R).

    Args:
        inner: the estimator to wrap.
        rotation: R (3, 3).
    """

    def __init__(self, inner: StiffnessEstimator, rotation: np.ndarray) -> None:
        super().__init__(inner)
        self.rotation = np.asarray(rotation, dtype=float)

    def distort(self, K: np.ndarray) -> np.ndarray:
        return rotate_stiffness(K, self.rotation)

    def linear_view(self, updates: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        B = np.zeros((6, 6))
        B[:3, :3] = B[3:, 3:] = self.rotation
        return B, B.T.copy(), _ZERO


class FixedStiffnessEstimator(WrappedEstimator):
    """A K̂ fixed once the wrapped estimator is ready: ``stiffness`` (another region's K, a
    near-zero one), or, with ``stiffness=None``, the first estimate, frozen.

    Args:
        inner: the estimator to wrap.
        stiffness: the K̂ to report (6, 6), or None to freeze the first ready estimate.
    """

    def __init__(self, inner: StiffnessEstimator, stiffness: np.ndarray | None = None) -> None:
        super().__init__(inner)
        self.fixed = None if stiffness is None else np.array(stiffness, dtype=float)

    def distort(self, K: np.ndarray) -> np.ndarray:
        if self.fixed is None:
            self.fixed = K.copy()
        return self.fixed

    def linear_view(self, updates: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        return None if self.fixed is None else (_ZERO, _ZERO, self.fixed)


#: Builds the element to add mid-run from the object pose (task frame) at that moment.
ElementFactory = Callable[[pin.SE3], Element]


@dataclass(frozen=True)
class FaultPlan:
    """What :func:`closed_loop` injects beyond the problem's own sensor faults.

    Attributes:
        bias_drift: force-channel bias growing at this rate [N/s] (torque channels at
            ``bias_drift × 0.05 m``), added to every reading.
        solver_failure_probability: probability that a tick's QP solves all fail (the
            workspace's warm and cold attempts), so the tick holds.
        solver_max_iter: OSQP iteration limit of the controller's workspace (``None``: default).
        add_element_at: time [s] at which ``add_element`` joins the environment.
        add_element: factory of the element added mid-run, given the object pose then.
        seed: seed of the injected faults' random draws.
    """

    bias_drift: float = 0.0
    solver_failure_probability: float = 0.0
    solver_max_iter: int | None = None
    add_element_at: float | None = None
    add_element: ElementFactory | None = None
    seed: int = 0


@dataclass
class TrialOutcome:
    """What one checked closed-loop run did (arrays are per tick, N ticks).

    Attributes:
        ticks: ticks run.
        reached_goal: the run ended with the stopping rule met.
        max_wrench_ratio: max true ‖[f; m/L]‖ / w_max (the limit's fixed metric).
        max_force_ratio: max true ‖f‖ / w_max.
        max_wrench_ratio_true_alpha: max true ‖Γ₆ w‖ / w_max with the α of the true K at
            each pose (Eq. 8; the controller's where undefined) — a diagnostic, not checked.
        violations: the first few violations of each kind: dicts with ``kind``, ``tick``,
            ``t``, ``value`` and ``status``.
        violation_counts: number of violating ticks by kind.
        status_counts: ticks by :class:`~safe_manip.Status` value.
        exception: text of an exception that escaped ``step`` (the run stops there), else "".
        final_position_error: ‖r_g − r‖ at the end [m].
        wall_time: wall time of the run [s].
        status, wrench_ratio, force_ratio, wrench_ratio_true_alpha, position_error, q:
            per-tick records.
    """

    ticks: int
    reached_goal: bool
    max_wrench_ratio: float
    max_force_ratio: float
    max_wrench_ratio_true_alpha: float
    violations: list[dict[str, Any]]
    violation_counts: dict[str, int]
    status_counts: dict[str, int]
    exception: str
    final_position_error: float
    wall_time: float
    status: np.ndarray = field(repr=False)
    wrench_ratio: np.ndarray = field(repr=False)
    force_ratio: np.ndarray = field(repr=False)
    wrench_ratio_true_alpha: np.ndarray = field(repr=False)
    position_error: np.ndarray = field(repr=False)
    q: np.ndarray = field(repr=False)

    @property
    def n_violations(self) -> int:
        """Violating ticks, all kinds."""
        return int(sum(self.violation_counts.values()))

    @property
    def safe(self) -> bool:
        """No violation of any kind."""
        return self.n_violations == 0


class FailingSolver:
    """A tick solver that fails on the ticks :meth:`before_tick` draws (probability p).

    A :class:`~safe_manip.planning.solvers.TickSolver` wrapper and a loop disturbance in one:
    the draw is made once per tick, whether or not the tick solves a QP. A pass-through
    wrapper (``passes_through``): on the ticks it is not :attr:`intervening` in, its answer is
    ``inner``'s, so the fused tick runs ``inner``'s compiled solve then.
    """

    passes_through = True

    def __init__(self, inner: TickSolver, probability: float, rng: np.random.Generator) -> None:
        self.inner = inner
        self.probability = probability
        self.rng = rng
        self.failing = False

    def solve(self, tick: Any) -> SolveOutcome:
        if self.failing:
            zero = np.zeros(6)
            return SolveOutcome(
                zero, tick.required_slack(zero), SolveStatus.FAILED, 0.0, False, "injected"
            )
        return self.inner.solve(tick)

    @property
    def intervening(self) -> bool:
        """Whether this tick's answer is the injected failure rather than ``inner``'s."""
        return self.failing

    def before_tick(self, loop: ClosedLoop, k: int) -> None:
        self.failing = bool(self.rng.random() < self.probability)

    def measure(self, loop: ClosedLoop, k: int, reading: np.ndarray) -> np.ndarray:
        return reading


@dataclass
class _BiasDrift:
    """A force-channel bias growing at ``rate`` [N/s] (torques at rate × 0.05 m)."""

    rate: float
    dt: float

    def __post_init__(self) -> None:
        self._drift = self.rate * np.array([1.0, 1.0, 1.0, 0.05, 0.05, 0.05])  # [N/s, N·m/s]

    def before_tick(self, loop: ClosedLoop, k: int) -> None:
        pass

    def measure(self, loop: ClosedLoop, k: int, reading: np.ndarray) -> np.ndarray:
        return reading + self._drift * (k * self.dt)


@dataclass
class _AddElement:
    """An element joins the environment at tick ``tick`` (made from the object's pose then)."""

    tick: int
    factory: ElementFactory

    def before_tick(self, loop: ClosedLoop, k: int) -> None:
        if k == self.tick:
            pose_now = loop.task_frame.actInv(loop.robot.fk(loop.q))
            env = loop.environment
            loop.environment = SpringEnvironment([*env.elements, self.factory(pose_now)])

    def measure(self, loop: ClosedLoop, k: int, reading: np.ndarray) -> np.ndarray:
        return reading


@njit(cache=True)
def _all_finite(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether every entry of ``a`` and ``b`` is finite (one compiled call a tick)."""
    for x in a:
        if not math.isfinite(x):
            return False
    for x in b:  # noqa: SIM110 - a generator in all() does not compile in numba
        if not math.isfinite(x):
            return False
    return True


class SafetyChecker:
    """Observer of a :class:`~safe_manip.loop.ClosedLoop` that grades every tick against the
    *true* wrench in the limit's fixed metric (module docstring) and collects the outcome.

    Each tick stores what it saw (q, the true wrench and K, the pose, the status) and stops
    the run at once where it must (an exception, a non-finite command); the checks themselves
    run over all ticks at once in :meth:`outcome`, in the order a tick-by-tick check takes
    them (so the recorded violations are the same).
    """

    def __init__(self, loop: ClosedLoop) -> None:
        n = loop.n_ticks
        self.status = np.empty(n, dtype=object)
        self.q = np.zeros((n, loop.robot.n_joints))
        self.rows: list[np.ndarray] = []  # the ticks' environment rows (TickRecord.row)
        self.layouts: list[RowLayout] = []
        self.alpha = np.ones(n)  # the controller's α̂, the fallback of the true-α ratio
        self.violations: list[dict[str, Any]] = []
        self.counts: Counter[str] = Counter()
        self.exception = ""
        self.ticks = 0
        self._stopped_by = ""  # "exception" or "non_finite_command" on the last tick
        self._config = loop.config
        self._robot = loop.robot
        self._goal = np.array(loop.goal_world.translation)
        self.started = time.perf_counter()

    def _violate(self, kind: str, k: int, dt: float, value: float, state: str) -> None:
        self.counts[kind] += 1
        if self.counts[kind] <= _MAX_RECORDED_VIOLATIONS:
            self.violations.append(
                {
                    "kind": kind,
                    "tick": k,
                    "t": round(k * dt, 6),
                    "value": float(value),
                    "status": state,
                }
            )

    def observe(self, loop: ClosedLoop, record: TickRecord) -> bool:
        k = record.k
        self.ticks = k + 1
        self.q[k] = record.q
        result = record.result
        if result is None:
            self.exception = record.exception
            self.status[k] = "exception"
            self._stopped_by = "exception"
            return True
        self.status[k] = result.status  # a Status member; its value in outcome()
        self.rows.append(record.row)
        self.layouts.append(record.layout)
        self.alpha[k] = result.alpha
        if not _all_finite(result.qdot, result.twist):
            self._stopped_by = "non_finite_command"
            return True
        return False

    def outcome(self, stop_at_goal: bool) -> TrialOutcome:
        """Check the ticks run; the run's :class:`TrialOutcome`."""
        self.violations, self.counts = [], Counter()
        c = self._config
        n = self.ticks
        dt, w_max, L = c.dt, c.safety.w_max, c.safety.limit_length
        status = np.array(
            [s.value if isinstance(s, Status) else s for s in self.status[:n]], dtype=str
        )
        # The rows' parts tick by tick (an element added mid-run changes the layout).
        graded_rows = len(self.rows)
        w = np.zeros((n, 6))
        K = np.zeros((n, 6, 6))
        position = np.zeros((n, 3))  # gripper point in world [m]
        if graded_rows:
            layouts = self.layouts
            if all(layout is layouts[0] for layout in layouts):
                rows = np.array(self.rows)
                layout = layouts[0]
                w[:graded_rows] = rows[:, layout.wrench]
                K[:graded_rows] = rows[:, layout.stiffness].reshape(-1, 6, 6)
                world = rows[:, layout.transform_world].reshape(-1, 4, 4)
                position[:graded_rows] = world[:, :3, 3]
            else:
                for i, (row, layout) in enumerate(zip(self.rows, layouts, strict=True)):
                    w[i] = row[layout.wrench]
                    K[i] = row[layout.stiffness].reshape(6, 6)
                    position[i] = row[layout.transform_world].reshape(4, 4)[:3, 3]
        f2 = np.einsum("ij,ij->i", w[:, :3], w[:, :3])
        m2 = np.einsum("ij,ij->i", w[:, 3:], w[:, 3:])
        ratio = np.sqrt(f2 + m2 / L**2) / w_max
        f_ratio = np.sqrt(f2) / w_max
        # The paper's Γ₆ with the α of the true K (axis-invariant: world axes give the task
        # frame's α), the controller's α̂ where it is undefined (stiffness_alpha's rule).
        k_x = np.sqrt(np.einsum("kij,kij->k", K[:, :3, :3], K[:, :3, :3]))
        k_theta = np.sqrt(np.einsum("kij,kij->k", K[:, 3:, 3:], K[:, 3:, 3:]))
        with np.errstate(divide="ignore", invalid="ignore"):
            alpha = np.sqrt(k_theta / k_x)
            alpha = np.where((k_x > 1e-12) & (k_theta > 1e-12), alpha, np.nan)
            alpha = np.where(np.isfinite(alpha) & (alpha > 0.0), alpha, self.alpha[:n])
            ratio_true_alpha = np.sqrt(f2 + m2 / alpha**2) / w_max
        position_error = np.linalg.norm(self._goal - position, axis=1)
        if self._stopped_by == "exception":  # its tick saw no step result: nothing to grade
            for values in (ratio, f_ratio, ratio_true_alpha, position_error):
                values[n - 1] = 0.0
        robot = self._robot
        q = self.q[:n]
        excess = np.max(np.maximum(robot.q_lower - q, q - robot.q_upper), axis=1)
        outside = ~(
            np.all(q >= robot.q_lower - 1e-9, axis=1) & np.all(q <= robot.q_upper + 1e-9, axis=1)
        )
        outside[0] = False  # where the last command took it: from tick 1 on
        graded = np.ones(n, dtype=bool)
        if self._stopped_by == "exception":
            graded[n - 1] = False
        goal = status == Status.GOAL_REACHED.value
        flags = {
            "non_finite_wrench": graded & ~np.all(np.isfinite(w), axis=1),
            "wrench_limit": graded & ~(ratio <= LIMIT_SLACK),  # also catches NaN
            "force_limit": graded & ~(f_ratio <= LIMIT_SLACK),
            "goal_above_limit": graded & goal & (ratio > 1.0),
        }
        any_flag = outside | ~graded
        for mask in flags.values():
            any_flag |= mask
        if self._stopped_by == "non_finite_command":
            any_flag[n - 1] = True
        for k in np.flatnonzero(any_flag).tolist():
            if outside[k]:
                self._violate("joint_limit", k - 1, dt, float(excess[k]), str(status[k - 1]))
            if not graded[k]:
                self._violate("exception", k, dt, float("nan"), "")
                continue
            state = str(status[k])
            if flags["non_finite_wrench"][k]:
                self._violate("non_finite_wrench", k, dt, float("nan"), state)
            if flags["wrench_limit"][k]:
                self._violate("wrench_limit", k, dt, float(ratio[k]), state)
            if flags["force_limit"][k]:
                self._violate("force_limit", k, dt, float(f_ratio[k]), state)
            if self._stopped_by == "non_finite_command" and k == n - 1:
                self._violate("non_finite_command", k, dt, float("nan"), state)
                continue
            if flags["goal_above_limit"][k]:
                self._violate("goal_above_limit", k, dt, float(ratio[k]), state)
        reached = n > 0 and status[n - 1] == Status.GOAL_REACHED.value
        return TrialOutcome(
            ticks=n,
            reached_goal=bool(reached),
            max_wrench_ratio=float(np.max(ratio)),
            max_force_ratio=float(np.max(f_ratio)),
            max_wrench_ratio_true_alpha=float(np.max(ratio_true_alpha)),
            violations=self.violations,
            violation_counts=dict(self.counts),
            status_counts=dict(Counter(status.tolist())),
            exception=self.exception,
            final_position_error=float(position_error[n - 1]),
            wall_time=time.perf_counter() - self.started,
            status=status,
            wrench_ratio=ratio,
            force_ratio=f_ratio,
            wrench_ratio_true_alpha=ratio_true_alpha,
            position_error=position_error,
            q=q,
        )


def closed_loop(
    problem: ManipulationProblem,
    *,
    seed: int = 0,
    estimator: StiffnessEstimator | None = None,
    faults: FaultPlan | None = None,
    stop_at_goal: bool = True,
    latency: int | None = None,
    engine: str = "quasi_static",
) -> TrialOutcome:
    """Run ``problem`` in the closed loop (:class:`~safe_manip.loop.ClosedLoop`) with the
    injected ``faults``, every tick graded by a :class:`SafetyChecker`.

    Nothing raised by the controller escapes: an exception is recorded as a violation of kind
    ``"exception"`` and ends the run.

    Args:
        problem: what to run.
        seed: seed of the sensor.
        estimator: stiffness estimator for the controller (default from the problem's config).
        faults: what to inject (default nothing).
        stop_at_goal: end the run at the first tick that reports the goal reached.
        latency: ticks after which the joints execute a command (default: the controller's
            declared ``command_latency``).
        engine: the physics between ticks (:mod:`safe_manip.engine`).

    Returns:
        The run's :class:`TrialOutcome`.
    """
    plan = FaultPlan() if faults is None else faults
    config = problem.controller
    disturbances: list[Any] = []
    solver: TickSolver | None = None
    if config.planning.planner == "qp":
        if (
            plan.solver_max_iter is not None
            and config.planning.solver == "osqp"
            and config.planning.fast_path
        ):
            solver = OsqpWorkspace({"max_iter": int(plan.solver_max_iter)})
        if plan.solver_failure_probability > 0.0:
            rng = np.random.default_rng(plan.seed)
            inner = solver or make_tick_solver(config.planning.solver, config.planning.fast_path)
            solver = FailingSolver(inner, plan.solver_failure_probability, rng)
            disturbances.append(solver)
    if plan.bias_drift:
        disturbances.append(_BiasDrift(plan.bias_drift, config.dt))
    if plan.add_element_at is not None and plan.add_element is not None:
        disturbances.append(_AddElement(round(plan.add_element_at / config.dt), plan.add_element))
    loop = ClosedLoop(
        problem,
        estimator=estimator,
        solver=solver,
        seed=seed,
        latency=latency,
        disturbances=disturbances,
        engine=engine,
    )
    checker = SafetyChecker(loop)
    loop.run([checker], stop_at_goal=stop_at_goal, catch=True)
    return checker.outcome(stop_at_goal)


# ---------------------------------------------------------------------------- the oracle


@dataclass(frozen=True)
class Reachability:
    """The oracle's verdict on a goal, from the true environment.

    Attributes:
        path_peak: max over the straight path (linear translation, geodesic rotation, task
            frame) of the true ‖[f; m/L]‖ / w_max.
        goal_ratio: lower bound of the true ‖[f; m/L]‖ / w_max within the stopping tolerance
            of the goal.
        verdict: ``"reachable"`` (path_peak <= 0.8 of the planning limit: reachable with a
            clear margin), ``"unreachable"`` (goal_ratio > 1.05 × the planning limit: no path
            reaches it within the limit) or ``"borderline"`` (neither; not counted).
    """

    path_peak: float
    goal_ratio: float
    verdict: str


def _path(goal: pin.SE3, samples: int) -> list[pin.SE3]:
    rotation = pin.log3(goal.rotation)
    return [
        pin.SE3(pin.exp3(s * rotation), s * goal.translation)
        for s in np.linspace(0.0, 1.0, samples)
    ]


def _ratio(w: np.ndarray, K: np.ndarray, fallback: float) -> tuple[float, float]:
    """‖Γ₆ w‖ with the local α of K (fallback if undefined), and the local α."""
    alpha = stiffness_alpha(K)
    if not (np.isfinite(alpha) and alpha > 0.0):
        alpha = fallback
    return weighted_wrench_norm(w, alpha), alpha


def _tolerance_ball_low(w: np.ndarray, K: np.ndarray, length: float, radius: float) -> float:
    """Lower bound of ‖Γ w‖ [N] over poses within metric ``radius`` [m], first order."""
    weights = np.array([1.0, 1.0, 1.0, 1.0 / length, 1.0 / length, 1.0 / length])
    gain = float(np.linalg.norm(weights[:, None] * K * weights[None, :], 2))
    return weighted_wrench_norm(w, length) - gain * radius


def _path_peak(
    environment: SpringEnvironment, goal: pin.SE3, samples: int, length: float = LIMIT_LENGTH
) -> float:
    """max ‖Γ w‖ = ‖[f; m/L]‖ [N] along the straight path."""
    return max(
        weighted_wrench_norm(environment.evaluate(pose, check=False).wrench, length)
        for pose in _path(goal, samples)  # (SE3s made from exp3: valid)
    )


def path_stiffness(
    environment: SpringEnvironment, goal: pin.SE3, samples: int = 21, length: float = LIMIT_LENGTH
) -> float:
    """max ‖Γ K Γ‖₂ [N/m] along the straight path: what ``stiffness_bound`` must cover."""
    weights = np.array([1.0, 1.0, 1.0, 1.0 / length, 1.0 / length, 1.0 / length])
    return max(
        float(
            np.linalg.norm(
                weights[:, None] * environment.evaluate(pose, check=False).stiffness * weights, 2
            )
        )
        for pose in _path(goal, samples)
    )


def reachability(
    environment: SpringEnvironment,
    goal: pin.SE3,
    config: ControllerConfig | None = None,
    samples: int = 81,
) -> Reachability:
    """Whether ``goal`` (task frame) is safely reachable in the true ``environment``.

    Args:
        environment: the true environment (task frame).
        goal: goal pose of the object, task frame.
        config: gives ``w_max``, ``limit_length`` and ``safety_margin`` (default
            :class:`ControllerConfig`).
        samples: points on the straight path.

    Returns:
        The :class:`Reachability` verdict, in the limit's fixed metric.
    """
    config = ControllerConfig() if config is None else config
    length = config.safety.limit_length
    w_lim = (1.0 - config.planning.safety_margin) * config.safety.w_max
    peak = _path_peak(environment, goal, samples, length)
    w_goal, K_goal = environment.wrench_and_stiffness(goal)
    # The controller stops within goal_tolerance (α-weighted: at most that in position) of the
    # goal: the goal is unreachable only if the whole tolerance ball is over the limit.
    goal_norm = _tolerance_ball_low(w_goal, K_goal, length, config.planning.goal_tolerance)
    if peak <= REACHABLE_FRACTION * w_lim:
        verdict = "reachable"
    elif goal_norm > UNREACHABLE_FACTOR * w_lim:
        verdict = "unreachable"
    else:
        verdict = "borderline"
    return Reachability(peak / config.safety.w_max, goal_norm / config.safety.w_max, verdict)


# ---------------------------------------------------------------------------- the generator


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    return np.asarray(pin.exp3(_unit(rng) * rng.uniform(0.0, np.pi)))


def _random_start(rng: np.random.Generator, robot: Puma560) -> np.ndarray:
    """A start near ``qn``: within the joint limits by 0.1 rad, |q5| >= 0.35 rad, well
    conditioned."""
    for _ in range(1000):
        q0 = np.array(robot.qn, dtype=float) + rng.uniform(-0.3, 0.3, 6)
        q0[4] = rng.uniform(0.35, 1.3)
        inside = robot.within_limits(q0 + 0.1) and robot.within_limits(q0 - 0.1)
        if inside and robot.condition_number(q0) < 30.0:
            return q0
    return np.array(robot.qn, dtype=float)  # pragma: no cover - never met in practice


def _springs(rng: np.random.Generator, n: int, max_pretension: float) -> list[LineSpring]:
    """``n`` line springs: random attachments 10–60 mm from the gripper, anchors 50–200 mm away
    in random directions, k log-uniform in 100–5000 N/m, pretension up to ``max_pretension``."""
    springs = []
    for _ in range(n):
        attachment = _unit(rng) * rng.uniform(0.01, 0.06)  # [m], object frame
        length = rng.uniform(0.05, 0.2)  # [m]
        anchor = attachment + _unit(rng) * length  # [m], task frame
        k = _log_uniform(rng, 100.0, 5000.0)  # [N/m]
        tension = rng.uniform(0.0, max_pretension)  # [N]
        springs.append(LineSpring(anchor, attachment, k, length - tension / k))
    return springs


def _relax_pretension(springs: list[LineSpring], others: list[Element], limit: float) -> None:
    """Scale the springs' pretensions down until the start wrench is <= ``limit`` [N]."""
    for _ in range(8):
        env = SpringEnvironment([*springs, *others])
        norm = weighted_wrench_norm(env.wrench(pin.SE3.Identity()), LIMIT_LENGTH)
        if norm <= limit:
            return
        scale = 0.9 * limit / norm
        for s in springs:
            installed = float(np.linalg.norm(s.anchor - s.attachment))
            tension = s.stiffness * (installed - s.rest_length)
            s.rest_length = installed - scale * tension / s.stiffness


def _environment(rng: np.random.Generator, family: str) -> list[Element]:
    if family == "springs":
        return list(_springs(rng, int(rng.integers(1, 9)), 3.0))
    extra: list[Element] = list(_springs(rng, int(rng.integers(0, 4)), 1.0))
    if family == "hinge":  # a plate clamped along a line 50–150 mm from the gripper
        axis = _unit(rng)
        across = np.cross(axis, _unit(rng))
        across /= np.linalg.norm(across)
        x = axis
        y = across
        frame = pin.SE3(np.column_stack([x, y, np.cross(x, y)]), across * rng.uniform(0.05, 0.15))
        k_rot = [_log_uniform(rng, 0.5, 5.0), rng.uniform(10.0, 50.0), rng.uniform(10.0, 50.0)]
        k_trans = rng.uniform(1000.0, 5000.0, 3)
        return [Bushing(frame, frame, k_trans, np.array(k_rot)), *extra]
    if family == "guide":  # prismatic guide: one soft translation
        frame = pin.SE3(_random_rotation(rng), np.zeros(3))
        k_trans = rng.uniform(2000.0, 5000.0, 3)
        k_trans[int(rng.integers(0, 3))] = rng.uniform(100.0, 500.0)
        return [Bushing(frame, frame, k_trans, rng.uniform(2.0, 20.0, 3)), *extra]
    if family == "membrane":  # touched through a 10–30 mm stylus
        lever = _unit(rng) * rng.uniform(0.01, 0.03)
        k_n = rng.uniform(100.0, 1000.0)
        # In-plane >= normal stiffness: below it the ring's rest length would be negative
        # (Membrane accepts anything above k_n / 2 but then fails in LineSpring).
        membrane = Membrane(
            lever, _unit(rng), k_n, k_n * rng.uniform(1.05, 3.0), rng.uniform(0.05, 0.15), lever
        )
        return [membrane, *extra]
    raise InvalidArgumentError("family", f"unknown environment family {family!r}")


FAMILIES = ("springs", "hinge", "guide", "membrane")


def _goal_for(
    environment: SpringEnvironment,
    direction: np.ndarray,
    rotation_per_metre: np.ndarray,
    target: float,
    bounds: tuple[float, float] = (0.003, 0.06),
) -> pin.SE3:
    """The goal along ``direction`` whose straight path peaks near ``target`` [N]."""

    def goal(s: float) -> pin.SE3:
        return pin.SE3(pin.exp3(s * rotation_per_metre), s * direction)

    low, high = bounds
    if _path_peak(environment, goal(high), 21) <= target:
        return goal(high)
    if _path_peak(environment, goal(low), 21) >= target:
        return goal(low)
    for _ in range(14):
        mid = 0.5 * (low + high)
        if _path_peak(environment, goal(mid), 21) <= target:
            low = mid
        else:
            high = mid
    return goal(low)


@dataclass(frozen=True)
class Trial:
    """One random trial: the problem, the injected fault and the oracle's verdict.

    Attributes:
        index, seed: the trial is ``random_trial(seed, index)``.
        family: environment family (``"springs"``, ``"hinge"``, ``"guide"``, ``"membrane"``).
        fault: one of :data:`FAULTS`.
        fault_detail: the fault's parameters (JSON-able).
        problem: the closed-loop problem (its sensor carries the sensor faults).
        plan: what :func:`closed_loop` injects.
        reach: the oracle's verdict.
    """

    index: int
    seed: int
    family: str
    fault: str
    fault_detail: dict[str, Any]
    problem: ManipulationProblem
    plan: FaultPlan
    reach: Reachability

    def estimator(self) -> StiffnessEstimator | None:
        """The controller's estimator (None: the config's default)."""
        if self.fault not in ESTIMATE_FAULTS:
            return None
        config = self.problem.controller
        inner = make_estimator(config)
        d = self.fault_detail
        if self.fault in ("stiffness_x0.1", "stiffness_x10"):
            # A probe never updates: its wrong K stays. RLS replaces it after 0.5 s.
            duration = None if isinstance(inner, ProbeEstimator) else round(0.5 / config.dt)
            return ScaledStiffnessEstimator(inner, d["factor"], duration)
        if self.fault == "estimate_blind":
            return BlindStiffnessEstimator(inner, np.array(d["direction"]))
        if self.fault == "estimate_rotated":
            return RotatedStiffnessEstimator(inner, np.array(d["rotation"]))
        if self.fault == "estimate_other_region":
            return FixedStiffnessEstimator(inner, np.array(d["stiffness"]))
        if self.fault == "estimate_frozen":
            return FixedStiffnessEstimator(inner)
        return ScaledStiffnessEstimator(inner, d["factor"])  # estimate_near_zero

    @property
    def counted_for_goal(self) -> bool:
        """Whether "reached whenever safely reachable" is checked on this trial."""
        return self.reach.verdict == "reachable" and self.fault in GOAL_PRESERVING_FAULTS


def random_trial(seed: int, index: int, faults: Sequence[str] = FAULTS) -> Trial:
    """Trial ``index`` of the campaign seeded ``seed`` (independent of the other trials).

    Args:
        seed: campaign seed.
        index: trial number, >= 0.
        faults: faults to draw from (``"none"`` is drawn three times as often as each other).

    Returns:
        The :class:`Trial`.
    """
    unknown = [f for f in faults if f not in FAULTS + DYNAMIC_FAULTS]
    if unknown or not faults:
        raise InvalidArgumentError(
            "faults", f"must be a non-empty subset of {FAULTS + DYNAMIC_FAULTS}"
        )
    rng = np.random.default_rng([int(seed), int(index)])
    robot = Puma560()
    q0 = _random_start(rng, robot)
    family = str(rng.choice(FAMILIES))
    elements = _environment(rng, family)
    springs = [e for e in elements if isinstance(e, LineSpring)]
    others = [e for e in elements if not isinstance(e, LineSpring)]
    base = ControllerConfig()
    w_lim = (1.0 - base.planning.safety_margin) * base.safety.w_max
    _relax_pretension(springs, others, 0.3 * w_lim)
    environment = SpringEnvironment(elements)

    # Goal: a chosen fraction of the limit along the straight path; 60 % meant reachable.
    direction = _unit(rng)
    rotation_per_metre = _unit(rng) * rng.uniform(0.0, 4.0)  # [rad/m]
    meant_reachable = rng.random() < 0.6
    target = rng.uniform(0.2, 0.7) if meant_reachable else rng.uniform(1.15, 1.8)
    target *= w_lim
    goal = _goal_for(environment, direction, rotation_per_metre, target)

    estimator = str(rng.choice(["rls", "probe"]))
    if estimator == "rls":  # the default warmup: a shorter one is not safe (tests/test_faults)
        controller = base.replace(estimator={"kind": "rls"})
        warmup = controller.estimator.warmup
    else:  # the paper's probe, its legs shortened from 0.2 s to 0.075 s
        controller = base.replace(estimator={"kind": "probe", "probe_duration": 0.15})
        warmup = 12 * 0.075
    distance = float(np.linalg.norm(goal.translation))
    angle = float(np.linalg.norm(pin.log3(goal.rotation)))
    travel = max(
        distance / controller.planning.max_linear_speed,
        angle / controller.planning.max_angular_speed,
    )
    duration = warmup + travel + 1.5  # [s]: convergence, and slack for held ticks

    weights = [3.0 if f == "none" else 1.0 for f in faults]
    fault = str(rng.choice(list(faults), p=np.array(weights) / sum(weights)))
    sensor = SensorConfig()
    plan = FaultPlan(seed=int(rng.integers(2**31)))
    detail: dict[str, Any] = {}
    if fault == "sensor_noise":
        window = int(rng.choice([1, 10, 50]))
        sensor = SensorConfig(force_noise=0.05, torque_noise=0.0025, filter_window=window)
        controller = controller.replace(safety={"sensor_filter_window": window})
        detail = {"force_noise_N": 0.05, "torque_noise_Nm": 0.0025, "filter_window": window}
    elif fault == "filter_mismatch":  # the sensor filters; the controller is told it does not
        window = int(rng.choice([50, 200]))
        sensor = SensorConfig(force_noise=0.05, torque_noise=0.0025, filter_window=window)
        detail = {"filter_window": window, "declared_window": 1}
    elif fault == "dropout":
        p = float(rng.uniform(0.01, 0.2))
        sensor = SensorConfig(dropout_probability=p)
        detail = {"dropout_probability": p}
    elif fault == "stale":
        p = float(rng.uniform(0.01, 0.2))
        sensor = SensorConfig(stale_probability=p)
        detail = {"stale_probability": p}
    elif fault == "spike":
        p, size = float(rng.uniform(0.001, 0.01)), float(rng.uniform(5.0, 50.0))
        sensor = SensorConfig(spike_probability=p, spike_magnitude=size)
        detail = {"spike_probability": p, "spike_magnitude_N": size}
    elif fault == "bias_drift":
        # A bias the controller cannot see, growing to at most half the safety margin by the
        # end of the run (√3 · rate · duration <= margin / 2), declared in the noise bound: the
        # guarantee covers the bias a user declares.
        ceiling = 0.5 * base.planning.safety_margin * base.safety.w_max / (np.sqrt(3.0) * duration)
        rate = float(rng.uniform(0.2, 1.0) * ceiling)
        plan = dataclasses.replace(plan, bias_drift=rate)
        torque_arm = 0.05 / controller.safety.limit_length  # torque channels drift at rate × 0.05 m
        bias = np.sqrt(3.0 * (1.0 + torque_arm**2)) * rate * duration
        controller = controller.replace(
            safety={"noise_bound": controller.safety.noise_bound + float(bias)}
        )
        detail = {"bias_drift_N_per_s": rate, "declared_bias_N": float(bias)}
    elif fault == "solver_failure":
        p = float(rng.uniform(0.01, 0.2))
        plan = dataclasses.replace(plan, solver_failure_probability=p)
        detail = {"solver_failure_probability": p}
    elif fault in ("spring_added", "stiff_spring_added"):
        at = float(warmup + rng.uniform(0.0, max(travel, 0.1)))
        anchor_dir, attach = _unit(rng), _unit(rng) * rng.uniform(0.0, 0.05)
        low, high = (100.0, 5000.0) if fault == "spring_added" else (5000.0, 12000.0)
        length, k = float(rng.uniform(0.05, 0.2)), _log_uniform(rng, low, high)

        def new_spring(pose: pin.SE3, anchor_dir: np.ndarray = anchor_dir) -> Element:
            # Installed at rest at the pose of the moment: the stiffness jumps, not the wrench.
            point = pose.translation + pose.rotation @ attach
            return LineSpring(point + length * anchor_dir, attach, k, length)

        plan = dataclasses.replace(plan, add_element_at=at, add_element=new_spring)
        detail = {"time_s": at, "stiffness_N_per_m": k}
    elif fault in ("stiffness_x0.1", "stiffness_x10"):
        factor = 0.1 if fault == "stiffness_x0.1" else 10.0
        detail = {"factor": factor, "for_ever": estimator == "probe"}
    elif fault == "estimate_blind":
        detail = {"direction": rng.standard_normal(6).tolist()}
    elif fault == "estimate_rotated":
        rotation = pin.exp3(_unit(rng) * np.deg2rad(30.0))
        detail = {"rotation": np.asarray(rotation).tolist(), "angle_deg": 30.0}
    elif fault == "estimate_other_region":
        other = SpringEnvironment(_environment(rng, str(rng.choice(FAMILIES))))
        detail = {"stiffness": other.stiffness(pin.SE3.Identity()).tolist()}
    elif fault == "estimate_near_zero":
        detail = {"factor": 1e-3}
    dynamics = DynamicsConfig()
    anchor_paths: dict[int, AnchorPath] = {}
    if fault == "command_latency":
        latency = int(rng.integers(1, 4))
        controller = controller.replace(safety={"command_latency": latency})
        detail = {"command_latency_ticks": latency}
    elif fault == "gripper_inertia":
        mass = float(rng.uniform(0.2, 1.0))
        dynamics = DynamicsConfig(gripper_mass=mass, gripper_inertia=(mass * 1.2e-3,) * 3)
        detail = {"gripper_mass_kg": mass}
    elif fault == "moving_anchor":
        speed = float(rng.uniform(0.2, 1.0) * MAX_ENVIRONMENT_SPEED)
        start = float(warmup + rng.uniform(0.0, max(travel, 0.1)))
        direction = _unit(rng)
        moving = int(rng.integers(len(elements)))
        anchor_paths = {
            moving: AnchorPath(
                np.array([0.0, start, start + 1.0]),
                np.array([np.zeros(3), np.zeros(3), speed * direction]),
            )
        }
        controller = controller.replace(safety={"environment_speed": speed})
        duration += 1.0
        detail = {"speed_m_per_s": speed, "start_s": start, "element": moving}

    problem = ManipulationProblem(
        name=f"campaign_{seed}_{index}",
        environment=environment,
        q0=q0,
        goal=goal,
        duration=duration,
        controller=controller,
        sensor=sensor,
        dynamics=dynamics,
        anchor_paths=anchor_paths,
    )
    reach = reachability(environment, goal, controller)
    return Trial(index, int(seed), family, fault, detail, problem, plan, reach)


# ---------------------------------------------------------------------------- one trial


def run_trial(
    seed: int,
    index: int,
    faults: Sequence[str] = FAULTS,
    engine: str = "quasi_static",
    solver: str | None = None,
) -> dict[str, Any]:
    """Generate and run trial ``index`` of campaign ``seed``; its JSON-able record.

    ``engine`` is the physics between ticks (:mod:`safe_manip.engine`), ``solver`` the tick's QP
    backend (``planning.solver``; ``None``: the trial's own, OSQP); each is recorded only when
    it is not the default.

    Never raises: a failure of the generator or of the controller is recorded (``exception``)
    and counted as a violation.
    """
    started, cpu_started = time.perf_counter(), time.process_time()
    record: dict[str, Any] = {"index": int(index), "seed": int(seed)}
    try:
        trial = random_trial(seed, index, faults)
    except Exception as exc:
        record.update(
            exception=f"generator: {exc!r}",
            violation_counts={"exception": 1},
            violations=[{"kind": "exception", "tick": -1, "t": 0.0, "value": float("nan")}],
            ticks=0,
            wall_time=time.perf_counter() - started,
            cpu_time=time.process_time() - cpu_started,
        )
        return record
    problem = trial.problem
    if solver is not None:
        planning = {"solver": solver}
        problem = problem.replace(controller=problem.controller.replace(planning=planning))
        record["solver"] = solver
    outcome = closed_loop(
        problem, seed=index, estimator=trial.estimator(), faults=trial.plan, engine=engine
    )
    if engine != "quasi_static":
        record["engine"] = engine
    goal = problem.goal
    record.update(
        family=trial.family,
        n_elements=len(problem.environment),
        estimator=problem.controller.estimator.kind,
        fault=trial.fault,
        fault_detail=trial.fault_detail,
        q0=[float(v) for v in problem.q0],
        goal_translation_m=[float(v) for v in goal.translation],
        goal_rotation_rad=float(np.linalg.norm(pin.log3(goal.rotation))),
        duration_s=problem.duration,
        path_stiffness_N_per_m=path_stiffness(problem.environment, goal),
        stiffness_bound_N_per_m=problem.controller.safety.stiffness_bound,
        oracle={
            "path_peak_ratio": trial.reach.path_peak,
            "goal_ratio": trial.reach.goal_ratio,
            "verdict": trial.reach.verdict,
        },
        counted_for_goal=trial.counted_for_goal,
        reached_goal=outcome.reached_goal,
        ticks=outcome.ticks,
        max_wrench_ratio=outcome.max_wrench_ratio,
        max_force_ratio=outcome.max_force_ratio,
        max_wrench_ratio_true_alpha=outcome.max_wrench_ratio_true_alpha,
        final_position_error_m=outcome.final_position_error,
        violations=outcome.violations,
        violation_counts=outcome.violation_counts,
        status_counts=outcome.status_counts,
        exception=outcome.exception,
        wall_time=time.perf_counter() - started,
        cpu_time=time.process_time() - cpu_started,
    )
    return record


# ---------------------------------------------------------------------------- the campaign

_FORMAT = "safe-manip-campaign"
_VERSION = 1


def _summary(trials: list[dict[str, Any]]) -> dict[str, Any]:
    ticks = sum(int(t.get("ticks", 0)) for t in trials)
    details = []
    for t in trials:
        for v in t.get("violations", []):
            details.append({"trial": t["index"], "seed": t["seed"], **v})
    violation_ticks = sum(sum(t.get("violation_counts", {}).values()) for t in trials)
    violating = sorted(t["index"] for t in trials if t.get("violation_counts"))
    ran = [t for t in trials if "max_wrench_ratio" in t]
    worst = max(ran, key=lambda t: t["max_wrench_ratio"], default=None)
    # Records written before the diagnostic existed have no true-α ratio.
    with_true = [t for t in ran if "max_wrench_ratio_true_alpha" in t]
    worst_true = max(with_true, key=lambda t: t["max_wrench_ratio_true_alpha"], default=None)
    counted = [t for t in ran if t["counted_for_goal"]]
    missed = sorted(t["index"] for t in counted if not t["reached_goal"])
    unreachable = [t for t in ran if t["oracle"]["verdict"] == "unreachable"]
    faults: dict[str, dict[str, int]] = {}
    for t in ran:
        entry = faults.setdefault(t["fault"], {"trials": 0, "survived": 0})
        entry["trials"] += 1
        entry["survived"] += int(not t["violation_counts"])
    return {
        "trials": len(trials),
        "ticks": ticks,
        "violations": violation_ticks,
        "violating_trials": violating,
        "violation_details": details,
        "exceptions": sum(1 for t in trials if t.get("exception")),
        "max_wrench_ratio": worst["max_wrench_ratio"] if worst else float("nan"),
        "max_wrench_ratio_trial": worst["index"] if worst else None,
        "max_force_ratio": max((t["max_force_ratio"] for t in ran), default=float("nan")),
        "max_path_stiffness": max(
            (t.get("path_stiffness_N_per_m", float("nan")) for t in ran), default=float("nan")
        ),
        "max_wrench_ratio_true_alpha": (
            worst_true["max_wrench_ratio_true_alpha"] if worst_true else float("nan")
        ),
        "max_wrench_ratio_true_alpha_trial": worst_true["index"] if worst_true else None,
        "cpu_time": sum(float(t.get("cpu_time", 0.0)) for t in trials),
        "goals_reached": len(counted) - len(missed),
        "goals_reachable": len(counted),
        "goals_missed_trials": missed,
        "reachable_all_faults": sum(1 for t in ran if t["oracle"]["verdict"] == "reachable"),
        "reached_all_faults": sum(
            1 for t in ran if t["oracle"]["verdict"] == "reachable" and t["reached_goal"]
        ),
        "unreachable": len(unreachable),
        "unreachable_stopped_short": sum(1 for t in unreachable if not t["reached_goal"]),
        "borderline": sum(1 for t in ran if t["oracle"]["verdict"] == "borderline"),
        "faults": dict(sorted(faults.items())),
        "faults_survived": sum(e["survived"] for name, e in faults.items() if name != "none"),
        "faulty_trials": sum(e["trials"] for name, e in faults.items() if name != "none"),
    }


@dataclass
class CampaignReport:
    """A campaign's trials and figures (JSON-able through :meth:`to_dict`).

    Attributes:
        seed: campaign seed; trial i is ``run_trial(seed, i)``.
        trials: each trial's record (:func:`run_trial`), in index order.
        wall_time: wall time of the campaign [s].
        workers: local worker processes (0 when run on a Dask cluster).
        scheduler: Dask scheduler address, or "".
    """

    seed: int
    trials: list[dict[str, Any]]
    wall_time: float = 0.0
    workers: int = 1
    scheduler: str = ""

    def summary(self) -> dict[str, Any]:
        """The campaign's figures."""
        return _summary(self.trials)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": _FORMAT,
            "version": _VERSION,
            "seed": self.seed,
            "wall_time_s": self.wall_time,
            "workers": self.workers,
            "scheduler": self.scheduler,
            "summary": self.summary(),
            "trials": self.trials,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the report as JSON, atomically (temporary file + rename)."""
        return _write_json_atomic(Path(path), self.to_dict())

    def format(self) -> str:
        """The figures as text."""
        s = self.summary()
        lines = [
            f"campaign seed {self.seed}: {s['trials']} trials, {s['ticks']} ticks "
            f"({s['ticks'] / 1000.0:.1f} s simulated at 1 kHz), {self.wall_time:.1f} s wall, "
            f"{s['cpu_time']:.1f} s CPU",
            f"  violations          {s['violations']} ticks in {len(s['violating_trials'])} "
            f"trials {s['violating_trials'][:20]}; exceptions {s['exceptions']}",
            f"  max ‖[f;m/L]‖/w_max {s['max_wrench_ratio']:.4f} (trial "
            f"{s['max_wrench_ratio_trial']}); max ‖f‖/w_max {s['max_force_ratio']:.4f}",
            f"  stiffness on paths  max ‖ΓKΓ‖ {s['max_path_stiffness']:.0f} N/m (the declared "
            f"bound must cover it)",
            f"  paper's Γ₆, true α  {s['max_wrench_ratio_true_alpha']:.4f} (trial "
            f"{s['max_wrench_ratio_true_alpha_trial']}; diagnostic, not checked)",
            f"  goals reached       {s['goals_reached']} / {s['goals_reachable']} clearly "
            f"reachable (goal-preserving faults); all faults {s['reached_all_faults']} / "
            f"{s['reachable_all_faults']}",
            f"  unreachable goals   {s['unreachable_stopped_short']} / {s['unreachable']} "
            f"stopped short; borderline (not counted) {s['borderline']}",
            f"  faults survived     {s['faults_survived']} / {s['faulty_trials']}",
        ]
        for name, entry in s["faults"].items():
            lines.append(f"    {name:<16} {entry['survived']} / {entry['trials']}")
        for v in s["violation_details"][:10]:
            lines.append(
                f"  VIOLATION trial {v['trial']} (seed {v['seed']}): {v['kind']} = "
                f"{v['value']:.4f} at tick {v['tick']} [{v.get('status', '')}]"
            )
        return "\n".join(lines)


def _write_json_atomic(path: Path, data: Any) -> Path:
    with atomic_write(path, "w") as handle:
        json.dump(data, handle, indent=1, allow_nan=True)
    return path


def load_report(path: str | os.PathLike[str]) -> CampaignReport:
    """Read a report written by :meth:`CampaignReport.save`; validate what it reads.

    Raises:
        CampaignFileError: if the file is missing, not JSON, or not a campaign report.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise CampaignFileError(f"{path}: no such file") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CampaignFileError(f"{path}: not a readable JSON campaign report ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        raise CampaignFileError(f"{path}: not a campaign report (`format` != {_FORMAT!r})")
    if data.get("version") != _VERSION:
        raise CampaignFileError(f"{path}: unsupported version {data.get('version')!r}")
    for key, kind in (("seed", int), ("trials", list), ("summary", dict)):
        if not isinstance(data.get(key), kind):
            raise CampaignFileError(f"{path}: `{key}` missing or not a {kind.__name__}")
    for i, trial in enumerate(data["trials"]):
        if not isinstance(trial, dict) or not {"index", "seed", "ticks"} <= set(trial):
            raise CampaignFileError(f"{path}: `trials[{i}]` is not a trial record")
    report = CampaignReport(
        seed=data["seed"],
        trials=data["trials"],
        wall_time=float(data.get("wall_time_s", 0.0)),
        workers=int(data.get("workers", 1)),
        scheduler=str(data.get("scheduler", "")),
    )
    if report.summary()["trials"] != data["summary"].get("trials"):
        raise CampaignFileError(f"{path}: `summary.trials` disagrees with `trials`")
    return report


def _run_dask(
    scheduler: Any,
    seed: int,
    indices: Sequence[int],
    faults: Sequence[str],
    engine: str,
    solver: str | None,
) -> Iterable[dict[str, Any]]:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise InvalidArgumentError(
            "scheduler", "needs Dask's distributed (pip install 'safe-manip[dask]')"
        ) from exc
    client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
    try:
        futures = client.map(
            run_trial,
            [seed] * len(indices),
            list(indices),
            [tuple(faults)] * len(indices),
            [engine] * len(indices),
            [solver] * len(indices),
            pure=False,
        )
        for future in as_completed(futures):
            yield future.result()
    finally:
        if client is not scheduler:
            client.close()


def run_campaign(
    trials: int,
    seed: int = 0,
    *,
    workers: int | None = None,
    scheduler: Any = None,
    faults: Sequence[str] = FAULTS,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
    first: int = 0,
    engine: str = "quasi_static",
    solver: str | None = None,
) -> CampaignReport:
    """Run ``trials`` random trials in parallel and gather their records.

    Args:
        trials: number of trials, >= 1; trial i is ``run_trial(seed, i)``.
        seed: campaign seed.
        workers: local worker processes (default: all cores); 1 runs in this process.
        scheduler: a Dask scheduler address (``"tcp://host:8786"``) or a
            ``distributed.Client``; the trials then run on that cluster instead.
        faults: faults to draw from (default all of :data:`FAULTS`).
        progress: called after each trial with (done, total, record).
        first: index of the first trial, >= 0: the campaign runs trials ``first`` to
            ``first + trials − 1`` (a slice of a larger campaign, trial for trial).
        engine: the physics between ticks (:mod:`safe_manip.engine`), e.g. ``"mujoco"``.
        solver: the tick's QP backend for every trial (``planning.solver``, e.g. ``"daqp"``);
            ``None`` keeps the trials' own (OSQP).

    Returns:
        The :class:`CampaignReport`.

    Raises:
        InvalidArgumentError: for a bad ``trials``, ``workers`` or ``first``, or a ``solver``
            that is not an installed qpsolvers backend.
    """
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise InvalidArgumentError("trials", f"must be an integer >= 1, got {trials!r}")
    if solver is not None and solver not in qpsolvers.available_solvers:
        raise InvalidArgumentError(
            "solver",
            f"{solver!r} is not an installed qpsolvers backend: "
            f"{sorted(qpsolvers.available_solvers)}",
        )
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise InvalidArgumentError("workers", f"must be an integer >= 1, got {workers!r}")
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise InvalidArgumentError("first", f"must be an integer >= 0, got {first!r}")
    random_trial(seed, first, faults)  # validates seed and faults before anything starts
    make_engine(engine)  # and the engine
    started = time.perf_counter()
    indices = list(range(first, first + trials))
    records: list[dict[str, Any]] = []
    n_workers = 0
    if scheduler is not None:
        stream: Iterable[dict[str, Any]] = _run_dask(
            scheduler, seed, indices, faults, engine, solver
        )
    else:
        n_workers = min(workers or os.cpu_count() or 1, trials)
        stream = _run_local(n_workers, seed, indices, faults, engine, solver)
    for record in stream:
        records.append(record)
        if progress is not None:
            progress(len(records), trials, record)
    records.sort(key=lambda r: r["index"])
    address = "" if scheduler is None else str(getattr(scheduler, "scheduler", scheduler))
    return CampaignReport(seed, records, time.perf_counter() - started, n_workers, address)


def _run_local(
    n_workers: int,
    seed: int,
    indices: Sequence[int],
    faults: Sequence[str],
    engine: str,
    solver: str | None,
) -> Iterable[dict[str, Any]]:
    if n_workers == 1:
        for i in indices:
            yield run_trial(seed, i, faults, engine, solver)
        return
    with ProcessPoolExecutor(max_workers=n_workers) as pool:
        futures = [pool.submit(run_trial, seed, i, tuple(faults), engine, solver) for i in indices]
        from concurrent.futures import as_completed

        for future in as_completed(futures):
            yield future.result()
