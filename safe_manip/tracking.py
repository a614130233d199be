r"""Tracking a stiffness that changes along the path (issue 15, item 3).

While the robot moves, plain recursive least squares (:class:`~safe_manip.estimation.
RecursiveLeastSquares`) averages K over its memory (λ = 0.998: ~500 updates) *and* over the
filters' delay (the 200-sample moving average: ~100 ticks): on the triangle, whose K changes by
~20 % in 100 ms at 50 mm/s, the estimate lags by 35–45 %. :class:`TrackingEstimator` fits a
stiffness that is linear along the path and reports it at the pose *now*.

**Path coordinate.** Let z = S ζ be the small motion from the first pose in excitation
amplitudes (S = diag(1/a, 1/a, 1/a, 1/a_θ, 1/a_θ, 1/a_θ)) and u the unit direction of the net
motion over the last :data:`DIRECTION_TICKS` (kept while that motion is below
:data:`DIRECTION_MIN`: the excitation alone is bounded by a few amplitudes). The path coordinate
integrates the motion along u, s_k = s_{k−1} + u_k·(z_k − z_{k−1}): it follows a curved path,
does not grow while the robot holds still (unlike an arc length, which the excitation's jitter
would inflate) and it passes through the same moving averages as the pose, giving s̄.

**Model.** Around a centre c, K(s) = K₀ + σ(s) K₁ with σ = (s − c)/ℓ (ℓ = :data:`PATH_SCALE`).
An increment between the filtered poses of two ticks ``lag`` apart, x = S δξ̄, has the wrench
increment y = −Δw̄ = K(s_m) S⁻¹ x with s_m the mid-point (exact to second order in the
increment). With Θ = [Θ₀; Θ₁] (12 × 6), Θᵢᵀ = Kᵢ S⁻¹,

.. math::

    y = \Theta^T \varphi, \qquad \varphi = \begin{bmatrix} x \\ \sigma_m x \end{bmatrix},

linear in Θ: multi-output RLS on the 12-vector φ, forgetting
λ_k = λ exp(−|Δs̄_k| / :data:`TRAVEL_MEMORY`) (data further back along the path than the model's
linear range count less) — and ∂y/∂σ = K₁ S⁻¹ x: K₁ is the derivative of K along the path.

**Re-centring.** Every tick the centre moves to the path coordinate of the *raw* pose now,
c' = c + δℓ: σ' = σ − δ, φ' = T φ with T = [[I, 0], [−δI, I]], so Θ' = T⁻ᵀ Θ (Θ₀' = Θ₀ + δ Θ₁,
Θ₁' = Θ₁) and P' = T⁻ᵀ P T⁻¹ — exact for the linear model. K̂ = Θ₀ᵀ S is then the stiffness
at the pose now, ahead of the filtered data by the filters' delay (~100 ticks of travel), which
plain RLS cannot see. The price is the extrapolation's variance, P₀₀' = P₀₀ + 2δ P₀₁ + δ² P₁₁:
unchecked, forgetting winds P₁₁ up while the robot holds still (σ does not vary, K₁ is not
excited) and the first metres of motion would hand that wind-up to K₀. So P₁₁ is capped at its
prior p₁ I (:data:`GRADIENT_PRIOR`; a congruence C P C, C = diag(I, cI), keeps P positive
definite): K₁ is then a ridge-regularised gradient, zero until the data along the path say
otherwise.

**What is kept from RLS** (the shared base :class:`~safe_manip.estimation.IncrementEstimator`,
one code path for both). The same filters on pose and wrench
(:class:`~safe_manip.estimation._Filters`), the warm-up in place
(:class:`~safe_manip.estimation.WarmupPolicy`), the change detector and its gate on wrench steps
(:class:`~safe_manip.estimation.ChangeDetector`, fed with the 12-parameter model's residual; on
a change P is reset and K₁ zeroed — the gradient across a region boundary means nothing), the
excitation with its floor. One change: at the wrench limit the excitation keeps
:data:`LIMIT_FLOOR` of its scale (RLS drops it to zero there): the QP passes only the part of it
the limit leaves room for, and the safety layer bounds every motion whatever K̂ is, so holding at
the limit still informs K̂ along the directions the limit allows. A non-finite update is never
published: K̂ keeps its last finite value.

**A conservative field.** An elastic environment's wrench is minus the gradient of an energy,
so its stiffness is symmetric but for the rotational block, whose skew part is [m]×
(:func:`conservative_part`). K̂ is projected on that set each tick, each pair K_ij, K_ji weighed
by its variance: while the robot moves, the increments along the path are ~25 times the filtered
excitation's, so the wrench per motion along the path is well measured and fixes its transpose,
the response to a rotation, which only the excitation informs (on the membrane the force along
the normal per rotation was 68 % of the largest coupling off at the goal, its transpose under 1 %).

**What limits it (measured on the shipped problems, scripts/estimation_table.py).** Not the
sensor noise: replayed with the noise-free wrench, the errors are within a few points of the
noisy ones. Not the filters' delay as such: K at the filtered pose, ~100 ticks behind, is 14 %
(triangle A) and 5 % (membrane) off the K now, and a line through the true K of 5–10 mm back
predicts the K now within 5 %. It is the rotational block, which changes most along these
paths (k_θz triples on triangle A, the membrane's k_θ falls by 60 % as the normal force grows
on the stylus' lever) and which only the rotational excitation informs: the 200-sample average
passes 0.76, 0.50 and 0.23 of its 2, 3 and 4 Hz, the filtered excitation is ~0.1 amplitude
per increment against ~2.4 along the path, and the six sines, 1 Hz apart, need ~1 s of data to
be told apart where the motion lasts 0.65–0.75 s. A batch fit of the same model on the
noise-free data of 0.2–0.4 s is worse still (ill-conditioned); the prior on K₁ and the
forgetting are what keep the recursive fit usable, and no setting of them (p₁ 0.3–10⁴, travel
memory 60 amplitudes to ∞) gets triangle A below 24 % while moving or α̂ within 17 %.

**Where α̂ is off (issue 15 item 3's "α̂ within 10 % at every settled tick").** α̂ errs with
the rotational block k_θ, not with k_x (within 7 % throughout), and while the robot moves: on
triangle A from the first 0.1 s of the motion (11 % at 1.40 s, 21 % at 1.56 s) to the goal,
on the membrane growing to 40 % as the robot slows down at the goal; the settle at the goal
takes both back within 3 %. The lag is of the fit itself, not only of the filters: on triangle A
at 1.45 s K̂'s k_θ is 0.70 N·m/rad, the K at the *filtered* pose (the data's) 0.81 and the K
now 1.04; meanwhile θ_z's covariance grows 50-fold (0.37 → 20) and the gradient's stays at its
prior, so neither K₀'s nor K₁'s rotational columns learn from the motion. It is not the noise
(noise-free: 20 % and 30 %) nor the memory (travel memory 15 or 30 amplitudes: 20 % and 46–60
%). While moving, the QP turns the object with the path (triangle A: a mean ω_z of −0.15 rad/s,
then +0.11, against the excitation's 0.2 rad/s rms), so the rotation increments are mostly
the path's, collinear with the translation. And the increments while moving are not those of
any one K: on triangle A (noise-free) the moment-z residual of the data against the true K at
any lag 0–200 ticks is 5–6·10⁻⁴ N·m rms, against 7–10·10⁻⁴ N·m of θ_z's own signal (under
2·10⁻⁵ at rest): the filters' window spans ~10 mm of a path along which k_θz grows by half,
and what that does to the path's moment increments (4–7·10⁻³ N·m) is as large as what the
excitation tells about k_θz. The prior p₀ of K₀ (10–10⁴) changes nothing. What did help is more
rotational excitation, and that was not kept (below).

**A step of the reading** (:meth:`TrackingEstimator._check_step`). The filters spread a step
of the wrench (the hinge of ``regions.toml`` snapping in) over their window, so the change
detector saw it a tick after the reading did, and that tick counted as settled with the old
region's K̂ (α̂ 85 % off, 3 ms after the true K stepped). The raw reading's change from the last
update, less −K̂ δξ of the motion between them, is the sensor's noise but for a step; more
than :data:`STEP_FACTOR` times its running rms (and than the predicted change) starts
exploring on that update. α̂'s worst settled tick on ``regions.toml`` is then 13 % (moving in
the line spring's region); no other shipped problem triggers it.

**The end of a run** (:meth:`TrackingEstimator.settle_at_goal`). K̂ arrives at the goal lagging
the K there by what the motion could not teach it (triangle A 25 %, the membrane 38 %: the
rotational block), and it stays there while the robot would hold still. So at the goal the
tracker asks the controller to hold and excite (status ``exploring``, K̂ not :attr:`settled`, so
the atlas does not classify the transition) until the band's widest axis is back to what it was
when K̂ was first ready — the estimate the motion started from — as long as that narrows it
(something every :data:`DRIFT_TICKS`) and for at most ``estimator.settle``: K no longer changes
along a path there, and the excitation in place re-identifies the rotational block once the data
of the motion are forgotten (triangle A 25 → 5 % in 0.6 s, the membrane 38 → 6 % in 0.8 s; the
line spring's band does not narrow at rest, its error wanders between 5 and 11 % there, so it
stops after DRIFT_TICKS at 8 %). RLS never settles (the base class' default).

What did not help, or not without breaking something (measured, not kept): rotational
excitation beyond its configured amplitude — ×2 from ready on takes triangle A to 12 % while
moving and α̂ to 13 % (the membrane's to 17 %), ×3 to 6 % and 8 %, but the 0.5 mm goal
tolerance is then out of reach (×3: triangle A, the membrane; ×2: the flexible hinge and
``regions.toml``). Gated by the rotational band (×1.5–3 where it is wide) ``regions.toml``
stops short or detects no change at the membrane's entry (two membrane regions), and the hinge
engages off its rest (max ‖[f; m/L]‖/w_max 0.38 → 0.69–1.32, a failed assumption at ×3); capped
besides at the translational excitation's share of the limit's metric, triangle A is 19 % while
moving and ``regions.toml`` stops short at 0.998 w_max.
The gradient's regressor taken exactly through the filters (the moving average of σδ instead
of σ̄ δ̄) takes triangle A to 21 % while moving but the membrane's α̂ to 44 % and loses
``regions.toml``'s membrane region; with p₁ 10 or 100 besides, triangle A 18–19 % while
moving, α̂ 17–21 %, the membrane 42–46 %. Slowing the nominal motion while the band is
wide (speed = 0.25 / the widest axis, within ``explore_speed``… 1) takes triangle A to 17 %
while moving and 11 % at the end, but ``regions.toml`` (goal reached at 4.70 of its 5 s) then
stops short; and the atlas founding regions only from a K̂ whose widest band axis is within Eq.
14's γ opens no region on triangle A and loses ``regions.toml``'s spring and membrane (its band
is 0.5–4 there while K̂ is 4 % off). With the running mean alone the atlas fed the *exact* K at
the same poses opened two regions on triangle A and three on the membrane; its regions now follow
a drifting K (:mod:`~safe_manip.atlas`, ``follow``) and the exact K is one region on each, but
K̂'s catch-up in bursts while it lags still looks like a step to it (three labels).

**The filter's window is the increments' baseline** (measured 2026-12-25, seed 0 unless said).
A W-sample moving average followed by the ``lag``-tick increment is the same linear filter as a
``lag``-sample average followed by a W-tick difference: each increment compares the last
``lag`` ticks' wrench with the wrench W ticks (~10 mm of path at W = 200) before. So W sets
both the smearing along the path (it grows with W) and the rotational signal per increment
(a sine of frequency f changes by 2 sin(π f W dt) of its amplitude over W ticks: 1.9 for the
2 Hz sine at W = 200, 0.62 at W = 50); the noise per increment, set by the ``lag`` ticks, is
about the same for any W ≥ ``lag``. The tracker's window alone (estimator.filter_window for it,
RLS untouched), triangle A / the membrane while moving, at the end, α̂: W = 200 26 / 13.5 %,
4.5 / 5.9 %, 21 / 40 %; W = 100 15.0 / 12.2 %, 2.8 / 5.4 %, 17 / 48 % (three membrane regions);
W = 50 13.3 / 18.9 %, 2.7 / 6.6 %, 15 / 55 %; W = 20 16.7 / 21 %; W = 140 18.5 / 10.6 % but
triangle A ends 10.3 % off. No single W gets both under 15 % with a margin, and a window of
fixed path length cannot tell them apart (both move at ~50 mm/s). Three fits side by side on
W, W/2 and W/4, combined entry by entry by inverse variance (the full window alone for the
change detector and the settle at the goal): triangle A 13.7 / 14.1 / 16.2 % while moving
(seeds 0, 1, 2), two labels, α̂ 17–18 %; the membrane 12.5 %, one region, but α̂ 35–50 %; and
``regions.toml`` (seed 0) opens the membrane twice and moves faster (30 against 23 mm/s) —
not kept. Below W ≈ 100 triangle A stops improving (13–16 %): what remains is the rotational
block, which only the rotational excitation informs.

**Uncertainty.** :attr:`TrackingEstimator.uncertainty_band` b (6,) bounds the per-axis relative
error e_j = ‖D(K̂ − K)D e_j‖ / ‖DKD‖_F (:func:`axis_errors`, D of
:func:`~safe_manip.estimation.stiffness_error`, with α̂ for α): the column of the D-scaled K that
answers a motion along axis j. It adds in quadrature

- the statistical part, var(K_ij) = σ_i² P_jj S_j² n_c: σ_i² the running mean square of output
  i's residual, n_c the filters' window (the residual is correlated over it, so the RLS's
  independent-sample P would be n_c times too optimistic);
- the drift part, ‖D(K̂ − K̂_{−T})D e_j‖ with T = :data:`DRIFT_TICKS`: how far K̂ moved while its
  data aged — what a tracker still lags by is of that order;
- the lead part, ‖S(ζ − ζ̄)‖ / :data:`TRAVEL_MEMORY` · ‖DK̂D e_j‖: the filtered data lag the pose
  now by the lead ζ − ζ̄, and over TRAVEL_MEMORY of travel K may change by its own size (the
  premise of the forgetting). Without it the band missed the first ~250 ms of every motion on
  the hinge (coverage 82 %), where K̂ has not yet seen the motion the pose has made,

times κ = :data:`BAND_FACTOR`, set once for all problems (the closed-loop coverage is measured in
``tests/test_tracking.py`` and ``scripts/estimation_table.py``). :attr:`uncertainty` is ‖b‖.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pinocchio as pin

from .config import ControllerConfig
from .estimation import (
    EXCITATION_RATE,
    IncrementEstimator,
    _MovingAverage,
    motion_increment,
    small_motion,
)
from .exploration import adaptive_scale
from .spatial import stiffness_alpha

#: Prior covariance p₁ of the gradient's parameters (in the filter's units).
GRADIENT_PRIOR = 1.0
#: Length [excitation amplitudes] over which the path coordinate σ changes by 1.
PATH_SCALE = 20.0
#: Ticks over which the path direction u is the net motion.
DIRECTION_TICKS = 250
#: Net motion [excitation amplitudes] below which the path direction is not updated.
DIRECTION_MIN = 8.0
#: Travel [excitation amplitudes] over which old data are discounted by e.
TRAVEL_MEMORY = 60.0


#: Ticks between the estimate now and the one the drift term of the band compares it with.
DRIFT_TICKS = 300
#: Coverage factor κ of the band (calibrated in closed loop, tests/test_tracking.py).
BAND_FACTOR = 1.5
#: Fraction of the excitation kept at the wrench limit: the QP keeps only what the limit allows.
LIMIT_FLOOR = 0.5
#: A raw reading whose change from the last one exceeds this many times the noise (and what K̂
#: predicts from the tick's motion) is a step of the environment: explore at once.
STEP_FACTOR = 5.0
#: Weight of one tick in the running mean square of the raw readings' unexplained change.
STEP_RATE = 0.01


def axis_errors(estimate: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-axis relative error (6,): the column norms of D(K̂ − K)D / ‖D K D‖_F.

    D is :func:`~safe_manip.estimation.stiffness_error`'s scaling (α of the true K); the
    squares of the six entries add up to that error squared. Column j is the error of the
    wrench response to a unit (D-scaled) motion along axis j.
    """
    alpha = stiffness_alpha(true)
    if not np.isfinite(alpha):
        alpha = 1.0
    d = np.array([1.0, 1.0, 1.0, 1.0 / alpha, 1.0 / alpha, 1.0 / alpha])
    scale = max(float(np.linalg.norm(d[:, None] * true * d)), 1e-12)
    return np.linalg.norm(d[:, None] * (estimate - true) * d, axis=0) / scale


def conservative_part(K: np.ndarray, moment: np.ndarray, variance: np.ndarray) -> np.ndarray:
    r"""The stiffness of a conservative field nearest to K̂ (6, 6), entry variances weighing.

    For a wrench that is minus the gradient of an energy, in this package's coordinates (a
    twist about the gripper point in world axes, the moment about that point), the stiffness is
    symmetric but for the rotational block, whose skew part is the moment's cross-product
    matrix (a Lie bracket; Howard, Žefran & Kumar 1998):

    .. math::

        K - K^T = \begin{bmatrix} 0 & 0 \\ 0 & [m]_\times \end{bmatrix}.

    (``tests/test_tracking.py`` checks it on the simulator's K.) With A = K̂ − ½[0, 0; 0, [m]×]
    the estimate of the symmetric part, each pair A_ij, A_ji is replaced by its
    inverse-variance weighted mean: an entry the data determine well (the moment per motion
    along the path, say) fixes its transpose (the force per rotation, which only the small
    excitation informs).

    Args:
        K: the estimate K̂ (6, 6).
        moment: the moment m (3,) [N·m] about the gripper point, world axes.
        variance: the variance of each entry of K̂ (6, 6), > 0.
    """
    skew = np.zeros((6, 6))
    m = np.asarray(moment, dtype=float)
    skew[3:, 3:] = [[0.0, -m[2], m[1]], [m[2], 0.0, -m[0]], [-m[1], m[0], 0.0]]
    A = K - 0.5 * skew
    weight = 1.0 / variance
    return (A * weight + A.T * weight.T) / (weight + weight.T) + 0.5 * skew


class PathRls:
    r"""Multi-output RLS on y = Θ₀ᵀ x + σ Θ₁ᵀ x: a stiffness linear in the path coordinate σ.

    The update is :class:`~safe_manip.estimation.RlsFilter`'s on the 12-vector φ = [x; σx]
    (trace(P) capped at 12 p₀), with the gradient block of P capped at p₁ I besides.

    Args:
        p0: initial (and reset) covariance of Θ₀, p₀ I.
        p1: prior (and cap) of the covariance of Θ₁, p₁ I.
    """

    def __init__(self, p0: float = 1e2, p1: float = GRADIENT_PRIOR) -> None:
        self.p0 = p0
        self.p1 = p1
        self.P = p0 * np.eye(12)
        self.P[6:, 6:] = self.p1 * np.eye(6)
        self.theta = np.zeros((12, 6))

    @staticmethod
    def regressor(x: np.ndarray, sigma: float) -> np.ndarray:
        """φ = [x; σ x] (12,)."""
        return np.concatenate([x, sigma * x])

    def predict(self, phi: np.ndarray) -> np.ndarray:
        """Θᵀ φ (6,)."""
        return phi @ self.theta

    def residual(self, phi: np.ndarray, y: np.ndarray) -> np.ndarray:
        """y − Θᵀ φ."""
        return y - phi @ self.theta

    def update(self, phi: np.ndarray, residual: np.ndarray, forgetting: float) -> None:
        """One RLS step with regressor ``phi``, its :meth:`residual` and forgetting λ."""
        Pphi = self.P @ phi
        gain = Pphi / (forgetting + phi @ Pphi)
        self.theta += np.outer(gain, residual)
        P = (self.P - np.outer(gain, Pphi)) / forgetting
        P = 0.5 * (P + P.T)
        trace = np.trace(P)
        if trace > 12.0 * self.p0:
            P *= 12.0 * self.p0 / trace
        self.P = P
        self.cap()

    def cap(self) -> None:
        """The gradient's covariance never exceeds its prior p₁ I (no wind-up by forgetting)."""
        top = float(np.max(np.diag(self.P)[6:]))
        if top > self.p1:
            c = np.sqrt(self.p1 / top)
            self.P[6:] *= c
            self.P[:, 6:] *= c

    def recentre(self, delta: float) -> None:
        """Move σ's origin by ``delta`` (σ' = σ − δ): Θ₀ += δ Θ₁, P' = T⁻ᵀ P T⁻¹."""
        if delta == 0.0:
            return
        self.theta[:6] += delta * self.theta[6:]
        P = self.P
        top = P[:6] + delta * P[6:]  # rows of T⁻ᵀ P
        P = np.concatenate([top, P[6:]])
        P[:, :6] += delta * P[:, 6:]
        self.P = 0.5 * (P + P.T)
        self.cap()

    def reset(self) -> None:
        """A new region: P back to its prior, the gradient forgotten."""
        self.P = self.p0 * np.eye(12)
        self.P[6:, 6:] = self.p1 * np.eye(6)
        self.theta[6:] = 0.0


class TrackingEstimator(IncrementEstimator):
    """Online K that follows a stiffness changing along the path (the module's maths).

    Same interface and inputs as :class:`~safe_manip.estimation.RecursiveLeastSquares`
    (``config.estimator.kind = "tracking"``); besides it reports :attr:`uncertainty_band`.

    Args:
        config: controller settings: ``dt``; ``estimator.forgetting`` λ, ``.lag`` [s],
            ``.warmup`` [s], ``.filter_window`` [samples], ``.change_threshold``, ``.settle``
            [s]; ``safety.sensor_filter_window`` [samples], ``.limit_length`` [m], ``.w_max``;
            ``planning.safety_margin``; the excitation.
        alpha: length scale [m/rad] for weighing moments before K is known.
    """

    def __init__(self, config: ControllerConfig, alpha: float = 0.05) -> None:
        super().__init__(config, alpha)
        self.filter = PathRls()
        self._path_filters = (
            _MovingAverage(config.safety.sensor_filter_window, 1),
            _MovingAverage(config.estimator.filter_window, 1),
        )
        self._history: deque[tuple[np.ndarray, np.ndarray, float]] = deque(maxlen=self._lag + 1)
        self._poses: deque[np.ndarray] = deque(maxlen=DIRECTION_TICKS + 1)
        self._direction = np.zeros(6)
        self._path = 0.0  # σ-coordinate of the raw pose now [amplitudes]
        self._centre = 0.0  # path coordinate where σ = 0 [amplitudes]
        self._residual_axes = np.zeros(6)  # running mean square of each output's residual
        self._estimates: deque[np.ndarray] = deque(maxlen=DRIFT_TICKS // 10 + 1)
        self._band = np.ones(6)
        self._ready_band = np.inf  # the band's widest axis when K̂ was first ready
        self._goal_ticks = 0  # ticks spent settling at the goal
        self._settle_band = np.inf  # the band's widest axis DRIFT_TICKS of settling ago
        self._settling = False
        self._step_noise = 0.0  # running mean square of the readings' unexplained change [N²]

    def settle_at_goal(self) -> bool:
        """At the goal, hold and excite until the band's widest axis is back to what it was
        when K̂ was first ready (the estimate the motion started from), while that narrows it
        (by something over every :data:`DRIFT_TICKS`) and for at most ``estimator.settle``
        seconds: K there no longer changes along a path, and K̂ converges on it once the data
        from the motion (which informed it mostly along the path) are forgotten. Meanwhile K̂
        is not :attr:`settled` (it is between the K̂ of the path and the K at the goal: the
        atlas would found a spurious region on it)."""
        widest = float(np.max(self._band))
        if self._goal_ticks % DRIFT_TICKS == 0:
            if widest >= self._settle_band:  # no narrower than DRIFT_TICKS ago: no progress
                self._goal_ticks = self._settle
            self._settle_band = widest
        self._settling = (
            self.ready
            and not self.exploring
            and self._goal_ticks < self._settle
            and widest > self._ready_band
        )
        self._goal_ticks += int(self._settling)
        return self._settling

    @property
    def settled(self) -> bool:
        return super().settled and not self._settling

    @property
    def uncertainty(self) -> float:
        return float(np.linalg.norm(self._band))

    @property
    def uncertainty_band(self) -> np.ndarray:
        """Band b (6,) on the per-axis relative error (:func:`axis_errors`) of K̂."""
        return self._band.copy()

    def _update_band(self) -> None:
        K = self._K
        alpha = stiffness_alpha(K)
        if not (np.isfinite(alpha) and alpha > 0.0):
            self._band = np.ones(6)
            return
        d = np.array([1.0, 1.0, 1.0, 1.0 / alpha, 1.0 / alpha, 1.0 / alpha])
        DKD = d[:, None] * K * d
        size = float(np.linalg.norm(DKD))
        if size <= 1e-12 or not self._history:
            self._band = np.ones(6)
            return
        # Statistical part: var K_ij = σ_i² P_jj S_j², increments correlated over ``lag``.
        noise = float(d**2 @ self._residual_axes) * self._filters.window
        stat = d * self._scale * np.sqrt(noise * np.clip(np.diag(self.filter.P)[:6], 0.0, None))
        # Drift part: how far K̂ moved over the last DRIFT_TICKS (what the data lag behind).
        if self._tick % 10 == 0 or not self._estimates:
            self._estimates.append(K.copy())
        drift = np.linalg.norm(d[:, None] * (K - self._estimates[0]) * d, axis=0)
        # Lead part: the data lag the pose now by the lead; over TRAVEL_MEMORY of travel K may
        # change by its own size (the forgetting's premise), over the lead by that share.
        lead = self._scale * motion_increment(self._pose_now, self._history[-1][0])
        ahead = float(np.linalg.norm(lead)) / TRAVEL_MEMORY * np.linalg.norm(DKD, axis=0)
        band = BAND_FACTOR * np.sqrt(stat**2 + drift**2 + ahead**2) / size
        self._band = np.where(np.isfinite(band), np.minimum(band, 10.0), 10.0)

    def excitation_twist(self, limit_gap: float) -> np.ndarray:
        if self._excitation is None:
            return np.zeros(6)
        band = 0.2 * self._config.safety.w_max
        uncertainty = self.uncertainty if self.ready and not self.exploring else 1.0
        floor = self._config.excitation.floor
        scale = adaptive_scale(limit_gap, band, uncertainty, floor)
        # At the limit keep a share: the QP passes only the part the limit leaves room for.
        scale = max(scale, LIMIT_FLOOR * adaptive_scale(band, band, uncertainty, floor))
        self._excitation_level += EXCITATION_RATE * (scale - self._excitation_level)
        return scale * self._excitation.twist(self._tick)

    def _advance_path(self, scaled: np.ndarray) -> float:
        """Path coordinate of the pose now: s += u·Δz, u the direction of the net motion."""
        if self._poses:
            net = scaled - self._poses[0]
            size = float(np.linalg.norm(net))
            if size > DIRECTION_MIN:
                self._direction = net / size
            step = scaled - self._poses[-1]
            self._path += float(self._direction @ step)
        self._poses.append(scaled)
        return self._path

    def update(self, pose: pin.SE3, wrench: np.ndarray) -> None:
        self._tick += 1
        if self._reference is None:
            self._reference = pose.copy()
        pose_before, self._pose_now = self._pose_now, small_motion(pose, self._reference)
        reading = np.array(wrench, dtype=float)
        self._check_step(reading, motion_increment(self._pose_now, pose_before))
        path = self._advance_path(self._scale * self._pose_now)
        sensor, own = self._path_filters
        path_filtered = float(own.push(sensor.push(np.array([path])))[0])
        pose_filtered = self._filters.pose(self._pose_now)
        self._readings.append(reading)
        wrench = self._filters.wrench(wrench)
        self._history.append((pose_filtered, wrench, path_filtered))
        # Re-centre the model on the pose now: K̂ = K(s now), ahead of the filtered data.
        self.filter.recentre((path - self._centre) / PATH_SCALE)
        self._centre = path
        if len(self._history) > self._lag:
            self._fit(pose_filtered, wrench, path_filtered)
        self._K = self._estimate()
        self._update_band()
        if self.ready and not np.isfinite(self._ready_band):
            self._ready_band = float(np.max(self._band))

    def _check_step(self, reading: np.ndarray, motion: np.ndarray) -> None:
        """Explore at once if the raw reading stepped (a spring snapping in, a contact made).

        The filters spread a step of the wrench over their window: the change detector sees
        it in the filtered increments a tick or more after the reading showed it, and K̂ (the
        old region's) meanwhile counts as settled. The raw reading's change since the last
        update, less the change K̂ predicts from the motion in between (−K̂ δξ), is the
        sensor's noise but for a step; a step is a change more than :data:`STEP_FACTOR` times
        the running rms of that unexplained change and than the predicted one (a retrace or a
        hold between two updates moves the pose further than a tick).
        """
        if not self._readings:
            return
        alpha = stiffness_alpha(self._K) if self._updates else self._alpha
        if not (np.isfinite(alpha) and alpha > 0.0):
            alpha = self._alpha
        weight = np.array([1.0, 1.0, 1.0, 1.0 / alpha, 1.0 / alpha, 1.0 / alpha])
        predicted = -self._K @ motion
        unexplained = weight * (reading - self._readings[-1] - predicted)
        power = float(unexplained @ unexplained)
        expected = float((weight * predicted) @ (weight * predicted))
        if not np.isfinite(power):
            return
        if self._step_noise > 0.0 and power > STEP_FACTOR**2 * (self._step_noise + expected):
            if self.ready and not self.exploring:
                self.filter.reset()
                self._start_exploring()
            return  # a step is not noise: the running mean square does not learn it
        if self._step_noise == 0.0:
            self._step_noise = power
        self._step_noise += STEP_RATE * (power - self._step_noise)

    def _fit(self, pose_filtered: np.ndarray, wrench: np.ndarray, path_filtered: float) -> None:
        old_pose, old_wrench, old_path = self._history[0]
        x = self._scale * motion_increment(pose_filtered, old_pose)
        y = -(wrench - old_wrench)
        if float(x @ x) < 1e-6:
            return
        sigma = (0.5 * (path_filtered + old_path) - self._centre) / PATH_SCALE
        phi = self.filter.regressor(x, sigma)
        residual = self.filter.residual(phi, y)
        if not self._admit(y, residual):
            return
        travel = abs(path_filtered - self._history[-2][2]) if len(self._history) > 1 else 0.0
        forgetting = self._config.estimator.forgetting * float(np.exp(-travel / TRAVEL_MEMORY))
        theta, P = self.filter.theta.copy(), self.filter.P.copy()
        self.filter.update(phi, residual, forgetting)
        if not (np.all(np.isfinite(self.filter.theta)) and np.all(np.isfinite(self.filter.P))):
            self.filter.theta, self.filter.P = theta, P  # never publish a non-finite K̂
            self.filter.reset()
            return
        self._residual_axes += 0.01 * (residual**2 - self._residual_axes)
        self._count(residual)

    def _estimate(self) -> np.ndarray:
        K = self.filter.theta[:6].T * self._scale
        if not np.all(np.isfinite(K)):
            return self._K
        moment = self._history[-1][1][3:] if self._history else np.zeros(3)
        variance = (
            np.where(self._residual_axes > 0.0, self._residual_axes, 1.0)[:, None]
            * (np.clip(np.diag(self.filter.P)[:6], 1e-300, None) * self._scale**2)[None, :]
        )
        K = conservative_part(K, moment, variance)
        if not np.all(np.isfinite(K)):
            return self._K
        return np.ascontiguousarray(K)
