"""Stiffness estimation and energy tracking.

Estimators share one interface (:class:`StiffnessEstimator`): the paper's initial probe
(Algorithm 1's initialisation, :class:`ProbeEstimator`) and online recursive least squares on
pose and wrench increments (:class:`RecursiveLeastSquares`), which is made of three parts: the
least-squares fit (:class:`RlsFilter`), the change detector (:class:`ChangeDetector`) and the
motion until the fit is ready (:class:`WarmupPolicy`).
"""

from __future__ import annotations

import abc
from collections import deque
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from . import kernels
from .config import ControllerConfig
from .exceptions import InvalidArgumentError
from .exploration import Excitation, adaptive_scale, make_excitation
from .spatial import stiffness_alpha, symmetric_psd_part, weighted_wrench_norm

#: Time constant [s] of the running fit ρ of the RLS estimate (change detection).
FIT_TIME_CONSTANT = 0.05
#: A change needs a residual this many times the sensor noise's power (besides ρ).
NOISE_FACTOR = 10.0
#: Rate per tick of the running mean of the excitation's scale (~0.2 s).
EXCITATION_RATE = 5e-3
#: A residual more than this many times the change K̂ predicts (plus noise) is not fitted.
GATE = 5.0


def stiffness_error(estimate: np.ndarray, true: np.ndarray) -> float:
    """Relative error ‖D(K̂ − K)D‖_F / ‖D K D‖_F of a stiffness estimate.

    D = diag(1, 1, 1, 1/α, 1/α, 1/α) with α of the true K (Eq. 8) turns every entry into N/m:
    rows of moments become forces, columns of rotations become lengths, so rotational and
    coupling entries count as much as translational ones.
    """
    alpha = stiffness_alpha(true)
    if not np.isfinite(alpha):
        alpha = 1.0
    d = np.array([1.0, 1.0, 1.0, 1.0 / alpha, 1.0 / alpha, 1.0 / alpha])
    scale = float(np.linalg.norm(d[:, None] * true * d))
    return float(np.linalg.norm(d[:, None] * (estimate - true) * d) / max(scale, 1e-12))


def small_motion(pose: pin.SE3, reference: pin.SE3) -> np.ndarray:
    """δξ (6,) that moves ``reference`` to ``pose``: [Δp; log(R R_refᵀ)], world axes."""
    return np.concatenate(
        [pose.translation - reference.translation, pin.log3(pose.rotation @ reference.rotation.T)]
    )


def motion_increment(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """The exact motion δξ (6,) from ``old`` to ``new``, both small motions from one reference.

    ``new`` and ``old`` are [Δp; φ] as :func:`small_motion` returns them (φ the rotation vector
    from the reference, world axes). The translation part is the difference; the rotation part
    is the relative rotation, ``log3(exp3(φ_new) exp3(φ_old)ᵀ)`` in world axes — not
    ``φ_new − φ_old``, which is first-order only: for a small rotation ω a distance ``|φ|`` from
    the reference that difference is J⁻¹(φ) ω, which mixes in ½ φ × ω (a cross-axis error of
    ``|φ|/2``: 2.5 % at 0.05 rad, 10 % at 0.2 rad, 25 % at 0.5 rad) and rescales the part of ω
    across φ by ~``|φ|²/12``, so a regressor built from it sees a rotational stiffness rotated and
    rescaled the further the robot has turned from where the estimator started.
    """
    rotation = pin.exp3(new[3:]) @ pin.exp3(old[3:]).T
    return np.concatenate([new[:3] - old[:3], pin.log3(rotation)])


class StiffnessEstimator(abc.ABC):
    """Interface of stiffness estimators.

    An estimator may need to drive the robot (a probe) before its first estimate: while
    :attr:`ready` is false the controller asks it for :meth:`probe_twist` instead of planning.
    """

    @property
    @abc.abstractmethod
    def ready(self) -> bool:
        """Whether :attr:`stiffness` holds an estimate."""

    @property
    @abc.abstractmethod
    def stiffness(self) -> np.ndarray:
        """Current estimate K̂ (6, 6), δw = −K̂ δξ, world axes about the gripper point."""

    @abc.abstractmethod
    def probe_twist(self, pose: pin.SE3, wrench: np.ndarray) -> np.ndarray:
        """Twist to command this tick while not :attr:`ready` (6,) [m/s, rad/s]."""

    def update(self, pose: pin.SE3, wrench: np.ndarray) -> None:  # noqa: B027
        """Take one tick's measurement once :attr:`ready` (default: nothing to learn)."""

    @property
    def uncertainty(self) -> float:
        """Relative uncertainty of :attr:`stiffness` (≈ expected relative error); 0 if unknown."""
        return 0.0

    @property
    def exploring(self) -> bool:
        """Whether the estimator asks the robot to hold its nominal motion and excite.

        True after a change of the environment was detected, until the estimate has settled
        again (the controller keeps the wrench limit and the excitation, but not the task).
        """
        return False

    @property
    def settled(self) -> bool:
        """Whether :attr:`stiffness` is a settled estimate of the local K (worth classifying)."""
        return self.ready

    def settle_at_goal(self) -> bool:
        """Called on each tick the controller finds itself at the goal: whether to hold there
        and excite a while longer before the goal is declared reached (default: no)."""
        return False

    def excitation_twist(self, limit_gap: float) -> np.ndarray:
        """Excitation to superpose this tick (6,), given the margin h(w_e) [N] (default none)."""
        return np.zeros(6)


class ProbeEstimator(StiffnessEstimator):
    """The paper's initial probe: K = δw / (ξ dt) from a small motion along each axis.

    For each of the six twist axes the robot moves out by the probe amplitude over half of
    ``probe_duration`` and back over the other half. Every leg gives a pair (δξ, δw) measured
    from the actual pose (so imperfect tracking does not bias it); K̂ is the least-squares fit
    of δw = −K̂ δξ over the twelve legs. A leg whose measured wrench nears the limit turns back
    early, so probing never drives the environment past the limit. The poses pass through the
    same moving averages as the wrench (the sensor's and the estimator's), so that each leg
    pairs a filtered wrench change with the filtered motion that caused it: pairing it with
    the motion now made K̂ ≈ 0.5 K with a 50-sample filter on 75 ms legs (campaign trial 559).

    Args:
        config: controller settings (``dt``, ``w_max``, ``safety_margin``,
            ``probe_amplitude`` [m], ``probe_rotation`` [rad], ``probe_duration`` [s]).
        alpha: length scale [m/rad] used to weigh moments before K is known.
    """

    def __init__(self, config: ControllerConfig, alpha: float = 0.05) -> None:
        self._config = config
        self._alpha = alpha
        self._leg_ticks = max(1, round(0.5 * config.estimator.probe_duration / config.dt))
        amplitudes = np.array(
            [config.estimator.probe_amplitude] * 3 + [config.estimator.probe_rotation] * 3
        )
        self._speeds = amplitudes / (self._leg_ticks * config.dt)
        self._axis = 0
        self._outward = True
        self._tick = 0
        self._out_ticks = 0
        self._start: tuple[np.ndarray, np.ndarray] | None = None
        self._filters = _Filters(config)
        self._reference: pin.SE3 | None = None
        self._motions: list[np.ndarray] = []
        self._changes: list[np.ndarray] = []
        self._K = np.zeros((6, 6))
        self._ready = False

    @property
    def ready(self) -> bool:
        return self._ready

    @property
    def stiffness(self) -> np.ndarray:
        return self._K

    @property
    def progress(self) -> float:
        """Fraction of the probe done, in [0, 1]."""
        return min(1.0, self._axis / 6.0)

    def _close_leg(self, motion: np.ndarray, wrench: np.ndarray) -> None:
        assert self._start is not None
        start_motion, start_wrench = self._start
        self._motions.append(motion_increment(motion, start_motion))
        self._changes.append(wrench - start_wrench)
        self._start = (motion, wrench.copy())
        self._tick = 0

    def probe_twist(self, pose: pin.SE3, wrench: np.ndarray) -> np.ndarray:
        if self._ready:
            return np.zeros(6)
        if self._reference is None:
            self._reference = pose.copy()
        motion = self._filters.pose(small_motion(pose, self._reference))  # as the wrench lags
        limit = (1.0 - self._config.planning.safety_margin) * self._config.safety.w_max
        near_limit = weighted_wrench_norm(wrench, self._config.safety.limit_length) > 0.9 * limit
        wrench = self._filters.wrench(wrench)
        if self._start is None:
            self._start = (motion, wrench.copy())
        if self._outward and (self._tick >= self._leg_ticks or (near_limit and self._tick > 0)):
            self._out_ticks = self._tick
            self._close_leg(motion, wrench)
            self._outward = False
        elif not self._outward and self._tick >= self._out_ticks:
            self._close_leg(motion, wrench)
            self._outward = True
            self._axis += 1
            if self._axis == 6:
                self._finish()
                return np.zeros(6)
        self._tick += 1
        twist = np.zeros(6)
        twist[self._axis] = self._speeds[self._axis] * (1.0 if self._outward else -1.0)
        return twist

    def _finish(self) -> None:
        motions = np.array(self._motions)  # (legs, 6)
        changes = np.array(self._changes)
        # δw = −K δξ for every leg: motions @ Kᵀ = −changes.
        K_T, *_ = np.linalg.lstsq(motions, -changes, rcond=1e-9)
        self._K = np.ascontiguousarray(K_T.T)
        self._ready = True


class _MovingAverage:
    """Moving average of vectors over ``window`` samples (the sensor's filter, for poses)."""

    def __init__(self, window: int, size: int = 6) -> None:
        self._samples: deque[np.ndarray] = deque(maxlen=window)
        self._sum = np.zeros(size)

    def push(self, value: np.ndarray) -> np.ndarray:
        if self._samples.maxlen == 1:
            return value
        if len(self._samples) == self._samples.maxlen:
            self._sum -= self._samples[0]
        self._samples.append(value)
        self._sum += value
        return self._sum / len(self._samples)


class _Filters:
    """The estimator's view of the sensor: its own moving average on the readings, and the
    sensor's and its own on the poses, so that pose and wrench lag alike."""

    def __init__(self, config: ControllerConfig) -> None:
        self._sensor = _MovingAverage(config.safety.sensor_filter_window)
        self._pose = _MovingAverage(config.estimator.filter_window)
        self._wrench = _MovingAverage(config.estimator.filter_window)
        #: ticks of lag of the filtered wrench behind the raw samples, both filters
        self.delay = 0.5 * (config.safety.sensor_filter_window + config.estimator.filter_window - 2)
        #: ticks for which a step of the wrench still shows in the increments
        self.window = config.safety.sensor_filter_window + config.estimator.filter_window - 1

    def pose(self, value: np.ndarray) -> np.ndarray:
        return self._pose.push(self._sensor.push(value))

    def wrench(self, value: np.ndarray) -> np.ndarray:
        return self._wrench.push(np.array(value, dtype=float))


class LagCompensator:
    """The wrench the planner linearises about: readings smoothed, their lag undone with K̂.

    The readings pass through the controller's short moving average (``window``) on top of the
    sensor's own (``sensor_window``). The filtered wrench is (for a locally linear environment)
    the wrench at the filtered pose ζ̄, the same moving averages of the poses. The wrench now is
    therefore the filtered one moved by K̂ along the motion the filters have not caught up
    with: w ≈ w̄ − K̂ (ζ − ζ̄). With a 200-sample filter at 50 mm/s against 600 N/m that is
    ~3 N the planner would otherwise not see coming. This is the estimate's contribution to
    planning only; the safety bound never uses it.

    Args:
        sensor_window: the sensor filter's length [samples]; 1 for raw readings.
        window: the controller's own smoothing [samples]; 1 for none.
    """

    def __init__(self, sensor_window: int, window: int = 1) -> None:
        self._sensor = _MovingAverage(sensor_window)
        self._pose = _MovingAverage(window)
        self._wrench = _MovingAverage(window)
        self._active = sensor_window > 1 or window > 1
        self._reference: pin.SE3 | None = None
        self._lead = np.zeros(6)

    def update(self, pose: pin.SE3) -> None:
        """Take this tick's pose (call once per tick, before :meth:`correct`)."""
        if not self._active:
            return
        if self._reference is None:
            self._reference = pose.copy()
        now = small_motion(pose, self._reference)
        self._lead = motion_increment(now, self._pose.push(self._sensor.push(now)))

    def correct(self, wrench: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
        """The wrench now (6,), from this tick's reading and the estimate K̂."""
        if not self._active:
            return wrench
        return self._wrench.push(np.array(wrench, dtype=float)) - stiffness @ self._lead


#: Rate [1/s] at which the warm-up returns to its start pose when the margin to the limit
#: leaves no room for the excitation (time constant 0.2 s; at most ~2.5 mm/s, 0.05 rad/s).
WARMUP_RETURN_RATE = 5.0


class RlsFilter:
    r"""Multi-output recursive least squares with forgetting: y = Θᵀ x (REFERENCE.md).

    .. math::

        g = \frac{P x}{\lambda + x^T P x}, \quad
        \Theta \leftarrow \Theta + g\,(y^T - x^T \Theta), \quad
        P \leftarrow (P - g x^T P) / \lambda,

    with trace(P) capped at 6 p₀ against covariance wind-up in unexcited directions.

    Args:
        forgetting: λ in (0, 1].
        p0: initial (and reset) covariance p₀ I.
        size: dimension n of x and y.
    """

    def __init__(self, forgetting: float, p0: float = 1e2, size: int = 6) -> None:
        self.forgetting = forgetting
        self.p0 = p0
        self.P = p0 * np.eye(size)  #: covariance (n, n)
        self.theta = np.zeros((size, size))  #: Θ (n, n)

    def residual(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """y − Θᵀx: what the current estimate does not explain."""
        return y - x @ self.theta

    def update(self, x: np.ndarray, residual: np.ndarray) -> None:
        """One RLS step with regressor ``x`` and its :meth:`residual` (the formulas above, one
        compiled call: :func:`~safe_manip.kernels.rls_update`)."""
        kernels.rls_update(self.P, self.theta, x, residual, self.forgetting, self.p0)

    def reset(self) -> None:
        """P = p₀ I: new data outweigh the old (a new stiffness region)."""
        self.P = self.p0 * np.eye(len(self.P))


class ChangeVerdict(NamedTuple):
    """What the :class:`ChangeDetector` makes of one increment.

    Attributes:
        skip: do not fit this increment (the onset of a step of the wrench).
        change: a change of the environment: start exploring.
        reset: reset the filter's covariance now.
    """

    skip: bool = False
    change: bool = False
    reset: bool = False


class ChangeDetector:
    """Change detection for the RLS estimate (a new stiffness region, Algorithm 2).

    Each increment is first predicted with the current estimate; ρ, the ratio of the running
    mean squares of the α-weighted prediction residual and of the α-weighted wrench increment
    (over ~50 ms), is the fraction of the wrench changes the model fails to explain: ~0.01
    (sensor noise) while the estimate fits, 0.3–0.7 after the gripper enters a region with
    another constraint. A change is declared when ρ exceeds ``threshold`` and the residual is
    also well above the sensor's noise (its slow running mean while the estimate fits) — where
    the excitation is scaled down near the limit the increments are pure noise and ρ alone
    means nothing.

    A residual more than ``GATE`` times the change K̂ predicts (plus noise) is not fitted: it is
    the onset of a step of the wrench itself (a contact made with preload, a spring snapping in)
    passing through the filter, or a far stiffer environment; fitted, a step made K̂ ~30 000 N/m
    and a robot holding still never corrected it. Either way exploring starts at once. A step
    leaves the increments after ``flush`` of them; if they stay that large longer, the
    environment really is that much stiffer, and they are fitted from then on.

    Args:
        threshold: ρ above which a change is declared.
        rate: weight of one increment in the running means (dt / time constant).
        flush: increments that straddle a change (the filters' window plus the lag).
    """

    def __init__(self, threshold: float, rate: float, flush: int) -> None:
        self.threshold = threshold
        self.rate = rate
        self.flush = flush
        self.residual_power = 0.0  # running mean square of the weighted residual [N²]
        self.signal_power = 0.0  # running mean square of the weighted increment [N²]
        self.noise_power = 0.0  # slow running mean square of the residual while settled [N²]
        self.gated = 0  # consecutive increments skipped as a step of the wrench

    @property
    def misfit(self) -> float:
        """ρ: fraction of the recent wrench changes the estimate fails to predict, in [0, ~1]."""
        return self.residual_power / max(self.signal_power, 1e-300)

    def observe(
        self,
        increment: np.ndarray,
        residual: np.ndarray,
        alpha: float,
        *,
        ready: bool,
        exploring: bool,
        fitting: bool,
    ) -> ChangeVerdict:
        """Track ρ with one increment and say what to do with it.

        Args:
            increment: the wrench increment y (6,).
            residual: its part the estimate does not predict (6,).
            alpha: α [m/rad] weighing moments.
            ready: the estimate is past its warm-up.
            exploring: a change is being re-identified.
            fitting: in the second half of an exploration (the noise floor is re-learnt).
        """
        inv = 1.0 / alpha**2
        rate = self.rate
        power = float(residual[:3] @ residual[:3] + inv * (residual[3:] @ residual[3:]))
        signal = float(increment[:3] @ increment[:3] + inv * (increment[3:] @ increment[3:]))
        predicted = increment - residual
        expected = float(predicted[:3] @ predicted[:3] + inv * (predicted[3:] @ predicted[3:]))
        change = False
        if ready and power > GATE**2 * (expected + self.noise_power):
            self.gated += 1
            change = self.gated == 1 and not exploring  # K̂ cannot explain it: slow down
            if self.gated <= self.flush:
                return ChangeVerdict(skip=True, change=change)
        else:
            self.gated = 0
        self.residual_power += rate * (power - self.residual_power)
        self.signal_power += rate * (signal - self.signal_power)
        if not ready or exploring:
            if fitting:
                self.noise_power += rate * (self.residual_power - self.noise_power)
            return ChangeVerdict(change=change)
        misfit = self.misfit
        if misfit < 0.5 * self.threshold:
            self.noise_power += 0.02 * rate * (self.residual_power - self.noise_power)
        elif misfit > self.threshold and self.residual_power > NOISE_FACTOR * self.noise_power:
            return ChangeVerdict(change=True, reset=True)  # adapt at once: the old K̂ is gone
        return ChangeVerdict(change=change)


class WarmupPolicy:
    """Until the estimate is ready: excite in place, scaled by the margin to the limit *now*.

    The filtered reading is (N − 1)/2 ticks late: on a stiff hinge a 50-sample filter hid
    14 N of the rotational excitation (campaign 2026 trial 832: 1.15 w_max). The wrench now is
    the larger of the reading and the reading extrapolated along its own slope over the
    filter's delay (exact on a ramp). Scaling the twist down leaves the robot off the
    excitation's centre; the lost part of the excitation is replaced by a return towards the
    start pose, so that a reading at (or past) the limit moves the robot back instead of
    holding it there, without information, for good.

    Args:
        config: controller settings (``w_max``, ``safety_margin``, ``limit_length``,
            ``sensor_filter_window``).
        lag: ticks between the two readings of an increment.
    """

    def __init__(self, config: ControllerConfig, lag: int) -> None:
        self.limit = (1.0 - config.planning.safety_margin) * config.safety.w_max
        self.band = 0.2 * config.safety.w_max
        self.length = config.safety.limit_length
        self.delay = 0.5 * (config.safety.sensor_filter_window - 1)  # [ticks]
        self.lag = lag

    def twist(
        self,
        reading: np.ndarray,
        earlier: np.ndarray | None,
        pose: np.ndarray,
        excite: Callable[[float], np.ndarray],
    ) -> np.ndarray:
        """The warm-up twist (6,).

        Args:
            reading: the wrench as delivered (6,).
            earlier: the reading ``lag`` ticks before, if there is one.
            pose: the small motion from the start pose (6,) [m, rad].
            excite: the excitation for a margin [N] to the limit.
        """
        candidates = [reading]
        if self.delay > 0.0 and earlier is not None:
            candidates.append(reading + (reading - earlier) * (self.delay / self.lag))
        gap = self.limit - max(weighted_wrench_norm(w, self.length) for w in candidates)
        twist = excite(gap)
        lost = 1.0 - min(1.0, max(0.0, gap / self.band))
        return twist - (lost * WARMUP_RETURN_RATE) * pose


class IncrementEstimator(StiffnessEstimator):
    """What the online estimators on pose and wrench increments share (RLS and tracking).

    The filters (:class:`_Filters`), the warm-up (:class:`WarmupPolicy`), the change detector
    (:class:`ChangeDetector`) and the schedule it drives: on a change the fit's covariance is
    reset at once — K̂ must follow the new region for the limit's sake — and again once the
    increments that straddle the change (the filters' window plus the lag) have passed, and the
    estimator is :attr:`exploring` for ``estimator.settle`` seconds of updates. A subclass
    builds its increments and its fit (``self.filter``, with ``reset()``), and calls
    :meth:`_admit` with each increment's residual, then :meth:`_count` once it has fitted it.

    Args:
        config: controller settings (see :class:`RecursiveLeastSquares`).
        alpha: length scale [m/rad] for weighing moments before K is known.
    """

    filter: Any  #: the fit; ``reset()`` on a change

    def __init__(self, config: ControllerConfig, alpha: float = 0.05) -> None:
        self._config = config
        self._alpha = alpha
        self._lag = max(1, round(config.estimator.lag / config.dt))
        self._warmup = max(1, round(config.estimator.warmup / config.dt))
        self._settle = max(1, round(config.estimator.settle / config.dt))
        self._explore_until = 0  # update count until which the estimator is exploring
        self._flush_until = -1  # update count at which the increments after a change are clean
        self._filters = _Filters(config)
        # Increments that mix both sides of a change: the sensor filter's window plus the lag.
        self._flush = self._filters.window + self._lag
        self.detector = ChangeDetector(  #: change detection
            config.estimator.change_threshold, min(1.0, config.dt / FIT_TIME_CONSTANT), self._flush
        )
        self.warmup = WarmupPolicy(config, self._lag)  #: the motion until ready
        self.changes = 0  #: changes of the environment detected so far
        self._excitation_level = 1.0  # running mean of the excitation's adaptive scale
        self._scale = 1.0 / np.array(
            [config.excitation.amplitude] * 3 + [config.excitation.rotation] * 3
        )
        self._readings: deque[np.ndarray] = deque(maxlen=self._lag + 1)  # as delivered
        self._reference: pin.SE3 | None = None
        self._pose_now = np.zeros(6)
        self._residual = 0.0  # running mean square of the prediction residual [N²]
        self._updates = 0
        self._tick = 0
        self._K = np.zeros((6, 6))
        self._excitation: Excitation | None = make_excitation(
            config.excitation.kind,
            config.excitation.amplitude,
            config.excitation.rotation,
            config.dt,
        )

    @property
    def ready(self) -> bool:
        return self._updates >= self._warmup

    @property
    def stiffness(self) -> np.ndarray:
        return self._K

    @property
    def exploring(self) -> bool:
        return self._updates < self._explore_until

    @property
    def settled(self) -> bool:
        # Not in the first half of an exploration (the straddling data are out and K̂ has
        # converged by the second), nor while the excitation is scaled down near the limit:
        # then only the motion informs K̂, and only along itself.
        converged = self._updates >= self._explore_until - self._settle // 2
        excited = self._excitation is None or (
            self._excitation_level >= 0.5 * self._config.excitation.floor
        )
        return self.ready and converged and excited

    @property
    def misfit(self) -> float:
        """ρ: fraction of the recent wrench changes the estimate fails to predict, in [0, ~1]."""
        return self.detector.misfit

    def probe_twist(self, pose: pin.SE3, wrench: np.ndarray) -> np.ndarray:
        """Update with this tick, then the :class:`WarmupPolicy`'s twist."""
        self.update(pose, wrench)
        earlier = self._readings[0] if len(self._readings) > self._lag else None
        reading = np.array(wrench, dtype=float)
        return self.warmup.twist(reading, earlier, self._pose_now, self.excitation_twist)

    def _admit(self, y: np.ndarray, residual: np.ndarray) -> bool:
        """Show one increment to the change detector, act on its verdict; fit it or not.

        Args:
            y: the wrench increment (6,).
            residual: its part the current fit does not predict (6,).

        Returns:
            Whether to fit the increment (not the onset of a step of the wrench).
        """
        alpha = stiffness_alpha(self._K) if self._updates else self._alpha
        verdict = self.detector.observe(
            y,
            residual,
            alpha if np.isfinite(alpha) and alpha > 0.0 else self._alpha,
            ready=self.ready,
            exploring=self.exploring,
            fitting=self._updates > self._explore_until - self._settle // 2,
        )
        if verdict.reset:
            self.filter.reset()
        if verdict.change:
            self._start_exploring()
        if verdict.skip:
            return False  # a step of the wrench, not a stiffness: nothing to fit
        if self._updates == self._flush_until:  # the data that straddled the change are out
            self.filter.reset()
        return True

    def _start_exploring(self) -> None:
        """A change of the environment: explore for ``estimator.settle`` seconds of updates,
        the fit reset again once the increments that straddle the change are out."""
        self._explore_until = self._updates + self._settle
        self._flush_until = self._updates + self._flush
        self.changes += 1

    def _count(self, residual: np.ndarray) -> None:
        """One increment fitted: the running mean square of the residual, the update count."""
        self._residual += 0.01 * (float(residual @ residual) - self._residual)
        self._updates += 1


class RecursiveLeastSquares(IncrementEstimator):
    r"""Online K from pose and wrench increments: an :class:`RlsFilter`, a
    :class:`ChangeDetector` and a :class:`WarmupPolicy`.

    Each tick the reading passes through the estimator's own moving average
    (``config.estimator.filter_window``) and the pose ζ (a small motion from the first pose,
    [m, rad]) through the sensor's and the estimator's, so both lag alike; the increments over
    ``lag`` ticks, x = δξ̄ (the exact relative motion between the two filtered poses,
    :func:`motion_increment`) and y = Δw, obey y = −K x. The filter fits the scaled regressor
    S x (S = 1/excitation amplitude per axis, so every direction weighs alike), with
    K̂ = −(Θᵀ) S.
    No update is made while the increment is too small to carry information.

    While fewer than ``warmup`` updates have been made the estimator is not :attr:`ready` and
    :meth:`probe_twist` follows the :class:`WarmupPolicy` (hold in place and excite).

    On a change (:class:`ChangeDetector`) the covariance is reset at once — K̂ must follow the
    new region for the limit's sake — and again once the increments that straddle the change
    (the filter's window plus the lag) have passed, and the estimator is :attr:`exploring` for
    ``estimator.settle`` seconds of updates: meanwhile the controller slows the nominal motion
    to ``estimator.explore_speed`` of its bounds, so that the excitation dominates the
    increments and K is re-identified just inside the new region (moving on at full speed
    would cross a 15 mm region in 0.3 s, before any estimate could settle).

    Args:
        config: controller settings: ``dt``; ``estimator.forgetting`` λ, ``.lag`` [s],
            ``.warmup`` [s], ``.filter_window`` [samples], ``.change_threshold``, ``.settle``
            [s]; ``safety.sensor_filter_window`` [samples], ``.limit_length`` [m], ``.w_max``;
            ``planning.safety_margin``; the excitation amplitudes.
        projection: ``"none"`` (the general, possibly asymmetric K̂), ``"symmetric"`` or
            ``"psd"`` (symmetric positive-semidefinite part).
        alpha: length scale [m/rad] for weighing moments before K is known.
    """

    PROJECTIONS = ("none", "symmetric", "psd")

    def __init__(
        self, config: ControllerConfig, projection: str = "none", alpha: float = 0.05
    ) -> None:
        if projection not in self.PROJECTIONS:
            raise InvalidArgumentError(
                "projection", f"must be one of {self.PROJECTIONS}, got {projection!r}"
            )
        super().__init__(config, alpha)
        self._projection = projection
        self.filter = RlsFilter(config.estimator.forgetting)  #: the least-squares fit
        self._history: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self._lag + 1)
        self._pose_filtered = np.zeros(6)

    @property
    def uncertainty(self) -> float:
        size = float(np.linalg.norm(self.filter.theta))
        if size <= 1e-12:
            return 1.0
        return float(np.sqrt(self._residual * np.trace(self.filter.P)) / size)

    def excitation_twist(self, limit_gap: float) -> np.ndarray:
        """This tick's excitation (6,), scaled by the margin ``limit_gap`` [N] and uncertainty."""
        if self._excitation is None:
            return np.zeros(6)
        band = 0.2 * self._config.safety.w_max
        uncertainty = self.uncertainty if self.ready and not self.exploring else 1.0
        scale = adaptive_scale(limit_gap, band, uncertainty, self._config.excitation.floor)
        self._excitation_level += EXCITATION_RATE * (scale - self._excitation_level)
        return scale * self._excitation.twist(self._tick)

    def update(self, pose: pin.SE3, wrench: np.ndarray) -> None:
        self._tick += 1
        if self._reference is None:
            self._reference = pose.copy()
        self._pose_now = small_motion(pose, self._reference)
        self._pose_filtered = self._filters.pose(self._pose_now)
        self._readings.append(np.array(wrench, dtype=float))
        wrench = self._filters.wrench(wrench)
        self._history.append((self._pose_filtered, wrench))
        if len(self._history) <= self._lag:
            return
        old_pose, old_wrench = self._history[0]
        x = self._scale * motion_increment(self._pose_filtered, old_pose)
        y = -(wrench - old_wrench)  # y = K x_physical = (K S⁻¹) x
        if float(x @ x) < 1e-6:  # no information in this increment: do not wind up P
            return
        residual = self.filter.residual(x, y)
        if not self._admit(y, residual):
            return
        self.filter.update(x, residual)
        self._count(residual)
        K = self.filter.theta.T * self._scale  # K = (K S⁻¹) S
        if self._projection == "symmetric":
            K = 0.5 * (K + K.T)
        elif self._projection == "psd":
            K = symmetric_psd_part(K)
        self._K = K


def make_estimator(config: ControllerConfig) -> StiffnessEstimator:
    """The estimator that ``config.estimator.kind`` names (``"rls"`` or ``"probe"``)."""
    if config.estimator.kind == "probe":
        return ProbeEstimator(config)
    if config.estimator.kind == "tracking":
        from .tracking import TrackingEstimator  # builds on this module

        return TrackingEstimator(config)
    return RecursiveLeastSquares(config, projection=config.estimator.projection)


class EnergyTracker:
    """Elastic energy E from the work done on the environment (Eq. 9's E, E(0) = 0).

    E += −½(w_k + w_{k+1})·δξ: the environment's wrench does work −w·δξ on the gripper's
    motion, so the energy stored grows by the work the robot does against it (trapezoidal rule).
    """

    def __init__(self) -> None:
        self.energy = 0.0  # [J]
        self._last: tuple[pin.SE3, np.ndarray] | None = None

    def update(self, pose: pin.SE3, wrench: np.ndarray) -> float:
        """Account for the motion since the previous call; return E [J]."""
        if self._last is not None:
            last_pose, last_wrench = self._last
            motion = small_motion(pose, last_pose)
            self.energy -= 0.5 * float((last_wrench + wrench) @ motion)
        self._last = (pose.copy(), np.array(wrench, dtype=float))
        return self.energy
