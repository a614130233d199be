"""The safety layer: a bound on the true wrench from declared assumptions, whatever K̂ is.

**The limit.** A fixed, physical limit on the wrench w = [f; m] that the environment exerts on
the gripper (about the gripper point, world axes):

.. math::

    \\|\\Gamma w\\| = \\|[f;\\ m / L]\\| \\le w_{max}, \\qquad \\Gamma = \\mathrm{diag}(1, 1, 1,
    1/L, 1/L, 1/L),

with w_max [N] and L [m] declared (``SafetyConfig.w_max``, ``limit_length``). Motions are
measured in the matching metric, ‖D δξ‖ = ‖[δp; L δθ]‖ [m], so that one number, the stiffness
bound k̄ ≥ ‖Γ K Γ‖₂ [N/m], bounds translational, rotational and coupling stiffness together.
The paper limits each spring's force; we limit what the gripper exerts, which needs no model of
the springs. The stiffness estimate K̂ never enters this module.

**Assumptions** (declared in :class:`~safe_manip.ControllerConfig`, nothing else is assumed):

1. the environment is elastic with ‖Γ K(x) Γ‖₂ <= k̄ at every pose x the gripper reaches
   (``stiffness_bound``), and moves by itself at most ``environment_speed`` v_e [m/s, metric];
2. each reading is the moving average of the last N samples of the wrench, the newest d ticks
   old (``sensor_filter_window`` N, ``sensor_delay`` d), plus an error of norm ‖Γ e‖ <= ε
   (``noise_bound``: noise after the filter, bias);
3. the joint angles are measured exactly, and the q̇ returned by a tick is executed ℓ ticks later
   (``command_latency``), for one tick;
4. the robot stood still at its first pose for the window before the first tick.

**The bound.** For a path from x_i to x_k with constant twist [Δp; φ] (the geodesic),
‖Γ(w(x_k) − w(x_i))‖ <= k̄ d(x_k, x_i) with d = ‖[Δp; L|φ|]‖, since dw/ds = −K ξ. The reading
r_k averages w at the poses x_{k−d−j}, j < N, so the true wrench now satisfies

.. math::

    \\|\\Gamma w(x_k)\\| \\le U_k^{fresh} = \\|\\Gamma r_k\\| + \\varepsilon
        + \\bar k \\big(\\tfrac1N \\textstyle\\sum_j d(x_k, x_{k-d-j})
        + v_e (d + \\tfrac{N-1}2)\\, dt\\big),

and, from the previous tick's bound, U_k^{prop} = U_{k−1} + k̄ (d(x_k, x_{k−1}) + v_e dt). The
running bound is U_k = min(U_k^fresh, U_k^prop) (a stale or missing reading gives only the
second).

**The promise.** A twist ξ commanded at tick k moves the gripper during tick k + ℓ; the
motions still pending are known (the last ℓ commands, of metric length p_k). If every tick keeps

.. math::

    U_k + \\bar k \\big(p_k + \\|D\\xi\\|\\,dt + v_e (\\ell + 1)\\, dt\\big) \\le w_{max}

— the motion *budget* of :meth:`WrenchBound.budget` — then by induction the true wrench stays
within w_max at every tick: at the poses up to x_{k+ℓ+1} it is bounded by U_k plus k̄ times the
motion that leads there. ξ = 0 satisfies it whenever U_k + k̄(p_k + v_e(ℓ+1)dt) <= w_max, so
the tick QP, which takes the budget as bounds on the twist, always has an answer. With a
latency a tick spends only :data:`LATENCY_BUDGET_SHARE` of its budget, so that executed motions
which deviate from the committed ones (servo tracking) do not leave the next tick below zero.
With v_e = 0, standing still always keeps the promise; with v_e > 0 it needs the way out of
:class:`PathRetrace` to outpace the environment, which this module does not promise.

**How filter, delay, latency and noise enter.** A filter of N samples and a delay d make the
reading old: the robot may approach the limit only as fast as the unseen motion term allows
(at 50 mm/s a 200-sample filter hides 5 mm, i.e. 5 mm × k̄ of wrench) — so the controller reads
the sensor raw and filters for the estimator on its own side. Latency adds the pending motions;
the noise bound is paid once, in every fresh bound.

**Checks of the assumptions online** (:class:`AssumptionMonitor`): measured changes of the
reading over a window must be explained by the declared stiffness bound and the motion of the
poses the readings averaged (from the cumulative path length, an upper bound of every
displacement), within 2ε; a larger change means a stiffer environment than declared, readings
that lag the motion more than the declared filter (they keep changing after the motion that
caused them has left the declared window), or an environment that moves faster than declared.
The controller then stops, with the failed assumption in its status.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .config import ControllerConfig
from .spatial import pose_error, weighted_wrench_norm

_SQRT8 = math.sqrt(8.0)


def motion_norm(motion: np.ndarray, limit_length: float) -> float:
    """‖D δξ‖ = ‖[δp; L δθ]‖ [m] of a small motion or twist (6,) in the limit's metric."""
    m = np.asarray(motion, dtype=float)
    return math.sqrt(float(m[:3] @ m[:3]) + limit_length**2 * float(m[3:] @ m[3:]))


@dataclass(frozen=True)
class Assumptions:
    """What the safety layer may assume (see the module docstring), from the controller config.

    Attributes:
        w_max: limit [N]. limit_length: L [m]. stiffness_bound: k̄ [N/m].
        noise_bound: ε [N]. window: N [samples]. delay: d [ticks]. latency: ℓ [ticks].
        environment_speed: v_e [m/s]. dt: tick [s].
    """

    w_max: float
    limit_length: float
    stiffness_bound: float
    noise_bound: float
    window: int
    delay: int
    latency: int
    environment_speed: float
    dt: float

    @classmethod
    def from_config(cls, config: ControllerConfig) -> Assumptions:
        return cls(
            config.safety.w_max,
            config.safety.limit_length,
            config.safety.stiffness_bound,
            config.safety.noise_bound,
            config.safety.sensor_filter_window,
            config.safety.sensor_delay,
            config.safety.command_latency,
            config.safety.environment_speed,
            config.dt,
        )

    def wrench_norm(self, wrench: np.ndarray) -> float:
        """‖Γ w‖ = ‖[f; m/L]‖ [N]."""
        return weighted_wrench_norm(wrench, self.limit_length)


#: With a command latency, the share of its motion budget a tick may spend. The promise's
#: induction needs each tick's executed motion to be at most the motion committed ℓ ticks before;
#: a real joint servo smears a command over several ticks (MuJoCo, issue #14) and the kinematics
#: differ from J q̇ dt at second order, so a tick that spent its whole budget could leave the next
#: one a budget just below zero, and the way out (a retrace until the bound is back under the
#: planning limit) then made a limit cycle at the limit (peak-to-peak 0.13 of w_max with 3 ticks).
#: Spending half leaves the other half for that deviation. Without a latency nothing changes.
LATENCY_BUDGET_SHARE = 0.5


def yield_twist(wrench: np.ndarray, speed: float, limit_length: float) -> np.ndarray | None:
    r"""The way out of an environment that moves by itself: give way along the measured wrench.

    Retracing the recorded path (:class:`PathRetrace`) relies on the wrench being a function of
    the pose, which a moving anchor breaks: the recorded poses are no longer within the limit.
    Moving along the wrench the environment exerts lowers its elastic energy whatever its
    stiffness, dE = −wᵀ ξ dt < 0, and follows a moving anchor; no K̂ is needed. In the limit's
    metric the steepest such motion is D ξ ∝ Γ w:

    .. math::
        \xi = \frac{s}{\|\Gamma w\|} \,[f;\ m / L^2],

    at the metric speed s [m/s] (the planner's ``max_linear_speed``).

    Args:
        wrench: the reading w = [f; m] (6,) [N, N·m], world axes about the gripper point.
        speed: s [m/s].
        limit_length: L [m].

    Returns:
        The twist (6,) [m/s, rad/s], or ``None`` if the reading is zero or not finite.
    """
    w = np.asarray(wrench, dtype=float)
    norm = float(np.linalg.norm(np.concatenate([w[:3], w[3:] / limit_length])))
    if not (math.isfinite(norm) and norm > 0.0):
        return None
    return speed / norm * np.concatenate([w[:3], w[3:] / limit_length**2])


class WrenchBound:
    """The running bound U_k on the true ‖Γ w‖ and the motion budget it leaves.

    Call :meth:`update` once per tick with the measured pose and reading (``None`` if the
    reading is unusable), then :meth:`budget`, and :meth:`commit` with the twist the tick
    commands.

    Args:
        assumptions: the declared bounds.
    """

    def __init__(self, assumptions: Assumptions) -> None:
        a = assumptions
        self.assumptions = a
        # The reading's samples are of x_{k−d−N+1} .. x_{k−d}: N + d poses, now included.
        self._span = a.window + a.delay - 1  # poses the window reaches back, before now
        self._translations: deque[np.ndarray] = deque(maxlen=self._span + 1)
        self._rotations: deque[np.ndarray] = deque(maxlen=self._span + 1)
        self._pending: deque[float] = deque(maxlen=max(a.latency, 1))
        self._last_pose: pin.SE3 | None = None
        self.value = math.inf  #: U_k [N]; inf until the first usable reading
        self.fresh = math.inf  #: U_k^fresh [N] of the last reading
        self.unseen = 0.0  #: mean metric distance from now to the window's poses [m]
        #: Share of the budget a tick may spend (:data:`LATENCY_BUDGET_SHARE` with a latency).
        self.share = LATENCY_BUDGET_SHARE if a.latency else 1.0

    def _unseen_motion(self, pose: pin.SE3) -> float:
        """(1/N) Σ_j d(x_k, x_{k−d−j}) [m] over the reading's samples."""
        a = self.assumptions
        if self._span == 0:
            return 0.0
        translations = np.array(self._translations)[: a.window]  # oldest first: the samples
        rotations = np.array(self._rotations)[: a.window]
        dp = translations - pose.translation
        dr = (rotations - pose.rotation.reshape(9)).reshape(len(rotations), 9)
        chord = np.sqrt(np.einsum("ij,ij->i", dr, dr)) / _SQRT8
        angle = 2.0 * np.arcsin(np.minimum(chord, 1.0))
        dist = np.sqrt(np.einsum("ij,ij->i", dp, dp) + (a.limit_length * angle) ** 2)
        return float(dist.sum() / a.window)

    def update(self, pose: pin.SE3, reading: np.ndarray | None) -> float:
        """Take this tick's pose and reading; return the bound U_k [N]."""
        a = self.assumptions
        if not self._translations:  # assumption 4: still at the first pose before
            for _ in range(self._span):
                self._translations.append(pose.translation.copy())
                self._rotations.append(pose.rotation.reshape(9).copy())
        self._translations.append(pose.translation.copy())
        self._rotations.append(pose.rotation.reshape(9).copy())
        step = 0.0
        if self._last_pose is not None:
            step = motion_norm(pose_error(self._last_pose, pose), a.limit_length)
        self._last_pose = pose
        env = a.environment_speed * a.dt
        propagated = self.value + a.stiffness_bound * (step + env)
        if reading is None:
            self.fresh = math.inf
        else:
            self.unseen = self._unseen_motion(pose)
            age = a.delay + 0.5 * (a.window - 1)  # mean age of the samples [ticks]
            self.fresh = (
                a.wrench_norm(reading)
                + a.noise_bound
                + a.stiffness_bound * (self.unseen + a.environment_speed * age * a.dt)
            )
        self.value = min(self.fresh, propagated)
        return self.value

    @property
    def pending(self) -> float:
        """Metric length [m] of the commanded motions not yet executed (latency)."""
        return float(sum(self._pending)) if self.assumptions.latency else 0.0

    def distrust(self) -> float:
        """Forget the propagated bound (its assumptions failed): U = the fresh bound [N]."""
        self.value = self.fresh
        return self.value

    def budget(self) -> float:
        """Metric length [m] this tick's motion ‖D ξ‖ dt may have (< 0: over the limit)."""
        a = self.assumptions
        horizon = a.environment_speed * (a.latency + 1) * a.dt
        room = a.w_max - self.value - a.stiffness_bound * (self.pending + horizon)
        return room / a.stiffness_bound

    def twist_bounds(self, budget: float) -> np.ndarray:
        """Per-axis bounds on ``|ξ_i|`` (6,) [m/s, rad/s] that keep ‖D ξ‖ dt <= ``budget``.

        A box inside the ball: ``|[v; Lω]_i| <= budget / (√6 dt)``, so the QP stays a QP.
        """
        a = self.assumptions
        per_axis = max(budget, 0.0) * self.share / (math.sqrt(6.0) * a.dt)
        return np.array([per_axis] * 3 + [per_axis / a.limit_length] * 3)

    def scale(self, twist: np.ndarray, budget: float) -> float:
        """Largest t in [0, 1] with ‖D (t ξ)‖ dt <= ``budget``."""
        length = motion_norm(twist, self.assumptions.limit_length) * self.assumptions.dt
        if budget <= 0.0:
            return 0.0 if length > 0.0 else 1.0
        budget *= self.share
        return 1.0 if length <= budget else budget / length

    def commit(self, twist: np.ndarray) -> None:
        """Record the twist this tick commands (executed ``latency`` ticks later)."""
        if self.assumptions.latency:
            length = motion_norm(twist, self.assumptions.limit_length) * self.assumptions.dt
            self._pending.append(length)


class Assumption(enum.Enum):
    """A declared assumption that measurements contradicted."""

    #: readings changed more than k̄ times the motion of the samples they average, plus 2ε:
    #: a stiffer environment than declared, a larger noise or bias, a longer filter or delay,
    #: or an environment that moves by itself faster than declared
    WRENCH_CHANGE = "wrench_change"
    #: the readings kept changing after a step for longer than the declared filter and delay
    SENSOR_LAG = "sensor_lag"


#: Windows [ticks] over which the monitor compares reading changes with the motion.
CHECK_WINDOWS = (10, 50, 250)


class AssumptionMonitor:
    """Online check that the readings are explained by the declared assumptions.

    For windows n of :data:`CHECK_WINDOWS`, the change of the reading
    ‖Γ(r_k − r_{k−n})‖ must stay within 2ε + k̄ (S̄_k − S̄_{k−n} + v_e n dt), where S is the
    cumulative metric path length of the gripper and S̄ its average over the reading's samples:
    S̄_k − S̄_{k−n} bounds the mean displacement between the samples of the two readings. A change
    beyond it contradicts assumption 1 or 2 of :mod:`safe_manip.safety` — whichever it is, the
    bound can no longer be trusted.

    Args:
        assumptions: the declared bounds.
    """

    def __init__(self, assumptions: Assumptions) -> None:
        self.assumptions = assumptions
        horizon = max(CHECK_WINDOWS) + 1
        self._readings: deque[np.ndarray] = deque(maxlen=horizon)
        self._mean_path: deque[float] = deque(maxlen=horizon)
        self._path = 0.0
        self._samples: deque[float] = deque(maxlen=assumptions.window + assumptions.delay)
        self._last_pose: pin.SE3 | None = None
        self.failed: Assumption | None = None  #: the first assumption contradicted, latched
        self.message = ""

    def update(self, pose: pin.SE3, reading: np.ndarray | None) -> Assumption | None:
        """Take this tick's pose and reading (``None``: unusable); the failure, if any."""
        a = self.assumptions
        if self._last_pose is not None:
            self._path += motion_norm(pose_error(self._last_pose, pose), a.limit_length)
        self._last_pose = pose
        if not self._samples:  # assumption 4: still at the first pose before
            self._samples.extend([self._path] * (a.window + a.delay - 1))
        self._samples.append(self._path)
        if reading is None or self.failed is not None:  # skipped: compared across the gap
            return self.failed
        window = list(self._samples)[: a.window]  # the samples this reading averages
        self._readings.append(reading.copy())
        self._mean_path.append(float(sum(window) / a.window))
        for n in CHECK_WINDOWS:
            if len(self._readings) <= n:
                break
            change = a.wrench_norm(self._readings[-1] - self._readings[-1 - n])
            motion = self._mean_path[-1] - self._mean_path[-1 - n]
            allowed = 2.0 * a.noise_bound + a.stiffness_bound * (
                motion + a.environment_speed * n * a.dt
            )
            if change > allowed:
                self.failed = Assumption.WRENCH_CHANGE
                self.message = (
                    f"the reading changed by {change:.3g} N in {n} ticks while the declared "
                    f"bounds allow {allowed:.3g} N (stiffness_bound {a.stiffness_bound:g} N/m "
                    f"× {motion * 1e3:.3g} mm of motion + 2 × noise_bound {a.noise_bound:g} N): "
                    "the environment is stiffer, the noise larger, the sensor's filter or delay "
                    "longer, or the environment faster than declared"
                )
                return self.failed
        return None


class LagCheck:
    """A start-up check of the declared filter and delay: a small step, a hold, two means.

    The gripper steps by ``step`` [m] along ``direction`` at ``speed`` and holds still. Under
    the declared filter (N samples, delay d) the readings are constant from N + d ticks after
    the step ended; a longer filter or delay shows as a change between the mean of the next
    M ticks and the mean of M ticks a further M later. The threshold is 3 × the RMS of the
    difference of two means of M readings with the declared noise (σ = ε/5 per reading, in the
    limit's metric): a false alarm needs a > 6σ-per-channel excursion of white noise. A change
    K·step too small to see also makes the lag harmless: the wrench the lag can hide, K × speed
    × lag, scales with the same K.

    The gripper then steps back, holds until the step-back has left the declared window, and the
    check ends (:attr:`done`); :meth:`twist` gives the motion of each tick, ``None`` once done.

    Args:
        assumptions: the declared bounds.
        direction: step direction (3,) in world axes; default (1, 1, 1)/√3.
        step: step length [m]. speed: [m/s]. samples: M [ticks].
    """

    def __init__(
        self,
        assumptions: Assumptions,
        direction: np.ndarray | None = None,
        step: float = 1e-3,
        speed: float = 0.02,
        samples: int = 50,
    ) -> None:
        self.assumptions = assumptions
        a = assumptions
        u = np.ones(3) / math.sqrt(3.0) if direction is None else np.asarray(direction, float)
        self._velocity = np.concatenate([speed * u / np.linalg.norm(u), np.zeros(3)])
        self._move = max(1, round(step / (speed * a.dt)))
        settle = a.window + a.delay + a.latency
        self._settle = settle
        self._first = (self._move + settle, self._move + settle + samples)
        self._second = (self._move + settle + 2 * samples, self._move + settle + 3 * samples)
        self._hold = self._second[1]
        self._threshold = 3.0 * (a.noise_bound / 5.0) * math.sqrt(2.0 / samples)
        self._tick = 0
        self._sums = [np.zeros(6), np.zeros(6)]
        self._counts = [0, 0]
        self.done = False
        self.failed = False
        self.message = ""

    def twist(self, reading: np.ndarray | None) -> np.ndarray | None:
        """This tick's twist (6,) given its usable reading (or None); None once done."""
        if self.done:
            return None
        k = self._tick
        self._tick += 1
        for i, (low, high) in enumerate((self._first, self._second)):
            if low <= k < high and reading is not None:
                self._sums[i] += reading
                self._counts[i] += 1
        if k == self._hold and min(self._counts) > 0:
            first, second = (total / n for total, n in zip(self._sums, self._counts, strict=True))
            change = self.assumptions.wrench_norm(second - first)
            if change > self._threshold:
                self.failed = True
                self.message = (
                    f"the readings still changed by {change:.3g} N (threshold "
                    f"{self._threshold:.3g} N) more than {self._first[0] - self._move} ticks "
                    f"after a {self._move}-tick step: the sensor's filter or delay is longer than "
                    f"declared (sensor_filter_window {self.assumptions.window}, sensor_delay "
                    f"{self.assumptions.delay})"
                )
        if k < self._move:
            return self._velocity.copy()
        if k <= self._hold:
            return np.zeros(6)
        if k <= self._hold + self._move:
            return -self._velocity
        if k <= self._hold + self._move + self._settle:  # let the step-back leave the filter
            return np.zeros(6)
        self.done = True
        return None


class PathRetrace:
    """The model-free way out: retrace the recorded path to poses measured within the limit.

    For a static elastic environment the wrench is a function of the pose, so a pose where the
    bound U was within the limit is still such a pose; retracing the recorded path towards it
    needs no stiffness model and works for indefinite or asymmetric K alike. The trail keeps a
    pose every ``spacing`` of metric motion while the bound is within the planning limit, and
    the start pose.

    Recovery: the gripper moves back along the trail at ``speed`` [m/s, metric] (no faster than
    the controller's speed bounds), breadcrumb by breadcrumb; in a static environment the
    wrench on arrival at a breadcrumb is what was measured there. Recovery therefore takes at
    most (trail length back to the last pose whose bound was within the limit) / speed; if the
    environment itself changed, the retrace continues back towards the start. With no pose on
    the trail (a start above the limit) it holds still and says so.

    Args:
        limit_length: L [m] of the metric.
        spacing: metric distance between breadcrumbs [m].
        max_points: trail length kept (oldest dropped first, the start pose always kept).
    """

    def __init__(self, limit_length: float, spacing: float = 5e-4, max_points: int = 20000) -> None:
        self._length = limit_length
        self._spacing = spacing
        self._trail: deque[pin.SE3] = deque(maxlen=max_points)
        self._start: pin.SE3 | None = None

    def __len__(self) -> int:
        return len(self._trail) + (self._start is not None)

    def record(self, pose: pin.SE3) -> None:
        """Add ``pose`` (whose bound is within the planning limit) if it is new enough."""
        if self._start is None:
            self._start = pose.copy()
            return
        last = self._trail[-1] if self._trail else self._start
        if motion_norm(pose_error(last, pose), self._length) >= self._spacing:
            self._trail.append(pose.copy())

    def twist(self, pose: pin.SE3, speed: float, dt: float) -> np.ndarray | None:
        """Twist (6,) [m/s, rad/s] back along the trail, or None with no pose to go back to."""
        while True:
            target = self._trail[-1] if self._trail else self._start
            if target is None:
                return None
            error = pose_error(pose, target)
            distance = motion_norm(error, self._length)
            if distance > 0.5 * self._spacing or not self._trail:
                break
            self._trail.pop()  # reached: on to the previous breadcrumb
        if distance <= 1e-9:
            return np.zeros(6)
        # Full speed along the way back, landing on the breadcrumb rather than past it.
        return error * (min(speed, distance / dt) / distance)
