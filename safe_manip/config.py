"""Validated configuration records: the controller's and the force sensor's settings."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from .exceptions import InvalidArgumentError

PLANNERS = ("qp", "potential")
ESTIMATORS = ("rls", "probe")
EXCITATIONS = ("multisine", "prbs", "axis", "none")
PROJECTIONS = ("none", "symmetric", "psd")
PLANNING_METRICS = ("fixed", "paper")


def _check_range(
    obj: Any, name: str, low: float, high: float, *, low_open: bool = False, high_open: bool = False
) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidArgumentError(name, f"must be a number, got {value!r}")
    value = float(value)
    ok = math.isfinite(value) or (high == math.inf and value == math.inf)
    ok = ok and (value > low if low_open else value >= low)
    ok = ok and (value < high if high_open else value <= high)
    if not ok:
        lb = "(" if low_open else "["
        ub = ")" if high_open else "]"
        raise InvalidArgumentError(name, f"must be in {lb}{low}, {high}{ub}, got {value!r}")
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of :class:`~safe_manip.SafeManipulator` (every field validated on creation).

    Attributes:
        dt: control period [s] (the paper's 1 kHz loop).
        w_max: the wrench limit ‖[f; m/L]‖ <= w_max [N] on the wrench at the gripper (Eq. 10
            in a fixed metric, see :mod:`safe_manip.safety`).
        limit_length: L [m] of the limit's metric: a moment m counts as the force m/L, the
            force that would exert it at L from the grasp. 0.1 m (the default tool's length)
            is of the size of the grasped objects' lever arms (10–150 mm here).
        stiffness_bound: k̄ [N/m], declared upper bound on the environment's stiffness in the
            limit's metric, ‖Γ K Γ‖₂ with Γ = diag(1, 1, 1, 1/L, 1/L, 1/L) (so a rotational
            stiffness counts as k_θ/L²), at every pose the robot may reach.
        noise_bound: ε [N], declared bound on ‖Γ(reading − filtered true wrench)‖ of every
            reading as delivered (noise after the sensor's filter, plus bias).
        sensor_filter_window: length of the moving average the *sensor* applies before the
            controller sees a reading [samples] (declared; 1 = raw readings).
        sensor_delay: age of the newest sample in a reading [ticks] (declared).
        command_latency: ticks between ``step()`` returning q̇ and the joints executing it
            (declared).
        environment_speed: how fast the environment may move by itself [m/s in the limit's
            metric] (declared; 0 for a static environment).
        planning_metric: the metric of the QP's *planning* limit: ``"fixed"`` (the limit's own
            metric) or ``"paper"`` (the paper's Γ₆ with α̂ of the estimate, to reproduce it).
            The safety bound always uses the fixed metric.
        lag_check: start with a 1 mm step and a hold that tests the declared filter and delay
            (:class:`~safe_manip.safety.LagCheck`).
        safety_margin: fraction of ``w_max`` the QP plans below (the planning limit is
            (1 − margin)·w_max); the guarantee itself does not rely on it.
        barrier_gamma: if set, the discrete-time barrier h(w⁺) >= (1 − γ) h(w_e) with
            h = w_max − ‖Γ₆ w‖ is used instead of the plain limit, so that the limit is
            approached smoothly; in (0, 1]. ``None`` for the plain limit.
        kappa: weight κ of the elastic energy in the objective (Eq. 9) [m²/J].
        task_gain: proportional gain on the weighted pose error [1/s]: the task asks for the
            twist that would remove ``task_gain·dt`` of the error in one tick.
        max_linear_speed: bound on ``|v_i|`` of the gripper [m/s].
        max_angular_speed: bound on ``|ω_i|`` of the gripper [rad/s].
        regularization: Tikhonov weight on the twist [s²]: keeps the QP strictly convex.
        wrench_trust_region: bound Δ_w on each component of the predicted change of Γ₆ w
            in one tick [N]; keeps steps inside the region where the linear model holds.
        slack_weight: exact ℓ1 penalty on the wrench-limit slack [1/N]: large enough that the
            slack is zero whenever the limit can be met.
        barrier_rho: ρ of the potential planner's barrier ρ / (w_lim − ‖Γ₆ w_e‖) (Eq. 10)
            [m²·N]; its radius of influence.
        goal_tolerance: stopping rule task(ζ) < ε² with ε [m] on the α-weighted pose error
            (Algorithm 1).
        planner: ``"qp"`` (the per-tick safe QP) or ``"potential"`` (the paper's potential
            field, Algorithm 1, as a baseline).
        solver: a ``qpsolvers`` backend name; ``"osqp"`` by default.
        fast_path: with ``solver == "osqp"``, keep a persistent OSQP workspace and update it each
            tick instead of a fresh setup through qpsolvers; with ``solver == "daqp"``, call
            DAQP directly (the fastest exact solve of the tick, see the README's benchmark).
        probe_amplitude: size of each translational probe motion [m] (Algorithm 1's
            initialisation).
        probe_rotation: size of each rotational probe motion [rad].
        probe_duration: duration of each probe motion [s] (the paper's dt = 0.4 s).
        estimator: ``"rls"`` (online recursive least squares, default) or ``"probe"`` (the
            paper's initial probe, then K fixed).
        estimator_projection: ``"none"``, ``"symmetric"`` or ``"psd"`` projection of the RLS
            estimate.
        forgetting: RLS forgetting factor λ per update, in (0, 1]; memory ≈ 1/(1 − λ) ticks.
        estimator_lag: span of the pose and wrench increments the RLS fits [s].
        estimator_warmup: RLS updates [s of ticks] before the estimate is used; until then
            the robot holds in place and excites.
        change_threshold: fraction ρ of the recent wrench changes the RLS estimate may fail
            to predict before a change of the environment is declared (then the covariance is
            reset and the robot re-identifies K in place), in (0, inf); ``inf`` disables it.
        estimator_settle: how long [s of updates] the robot slows down and excites after a
            detected change.
        explore_speed: fraction of the speed bounds the nominal motion keeps meanwhile, in
            [0, 1]: enough to leave the boundary (where the excitation would straddle both
            regions), slow enough for the excitation to dominate the increments.
        planning_filter_window: length of the controller's moving average of the readings for
            the QP's linearisation point [samples]; its lag is undone with K̂.
        estimator_filter_window: length of the controller's own moving average of the readings
            for the estimator [samples] (the paper's 200-point filter was in its own loop); the
            estimator filters poses alike. The safety bound reads the readings unfiltered.
        excitation: excitation generator: ``"multisine"``, ``"prbs"``, ``"axis"`` or ``"none"``.
        excitation_amplitude: translational excitation amplitude [m].
        excitation_rotation: rotational excitation amplitude [rad].
        excitation_floor: smallest fraction of the excitation kept once K is known, so a change
            of stiffness region is still noticed, in [0, 1].
        classify_period: how often the stiffness estimate is added to the atlas and
            classified (Algorithm 2) [s]; decimated to keep ``step()`` within its budget.
        max_wrench_jump: change of the measured force between two ticks [N] beyond which a
            reading is rejected as a spike (and the moment's, × 0.1 m); an elastic environment
            moved by one tick changes by ~0.25 N at most at the default speeds.
        sensor_range: largest plausible reading of any wrench channel [N or N·m]; a reading
            beyond it is treated as a bad measurement (saturated or corrupt sensor).
        raise_on_bad_input: raise instead of holding still when a measurement is bad.
    """

    dt: float = 1e-3
    w_max: float = 25.0
    limit_length: float = 0.1
    stiffness_bound: float = 25000.0
    noise_bound: float = 0.5
    sensor_filter_window: int = 1
    sensor_delay: int = 0
    command_latency: int = 0
    environment_speed: float = 0.0
    planning_metric: str = "fixed"
    lag_check: bool = True
    safety_margin: float = 0.05
    barrier_gamma: float | None = None
    kappa: float = 1e-5
    task_gain: float = 20.0
    max_linear_speed: float = 0.05
    max_angular_speed: float = 0.5
    regularization: float = 1e-6
    wrench_trust_region: float = 0.2
    slack_weight: float = 100.0
    barrier_rho: float = 2e-6
    goal_tolerance: float = 5e-4
    planner: str = "qp"
    solver: str = "osqp"
    fast_path: bool = True
    probe_amplitude: float = 2e-3
    probe_rotation: float = 0.01
    probe_duration: float = 0.4
    estimator: str = "rls"
    estimator_projection: str = "none"
    forgetting: float = 0.998
    estimator_lag: float = 0.02
    estimator_warmup: float = 1.0
    change_threshold: float = 0.2
    estimator_settle: float = 0.8
    explore_speed: float = 0.1
    planning_filter_window: int = 20
    estimator_filter_window: int = 1
    excitation: str = "multisine"
    excitation_amplitude: float = 3e-4
    excitation_rotation: float = 0.012
    excitation_floor: float = 0.5
    classify_period: float = 0.05
    max_wrench_jump: float = 2.0
    sensor_range: float = 1e4
    raise_on_bad_input: bool = False

    def __post_init__(self) -> None:
        _check_range(self, "dt", 0.0, 1.0, low_open=True)
        _check_range(self, "w_max", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "limit_length", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "stiffness_bound", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "noise_bound", 0.0, math.inf, high_open=True)
        _check_range(self, "environment_speed", 0.0, math.inf, high_open=True)
        _check_range(self, "safety_margin", 0.0, 1.0, high_open=True)
        if self.barrier_gamma is not None:
            _check_range(self, "barrier_gamma", 0.0, 1.0, low_open=True)
        _check_range(self, "kappa", 0.0, math.inf, high_open=True)
        _check_range(self, "task_gain", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "max_linear_speed", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "max_angular_speed", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "regularization", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "wrench_trust_region", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "slack_weight", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "barrier_rho", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "goal_tolerance", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "probe_amplitude", 0.0, 0.1, low_open=True)
        _check_range(self, "probe_rotation", 0.0, 0.5, low_open=True)
        _check_range(self, "probe_duration", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "classify_period", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "max_wrench_jump", 0.0, math.inf, low_open=True)
        _check_range(self, "sensor_range", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "forgetting", 0.0, 1.0, low_open=True)
        _check_range(self, "estimator_lag", 0.0, 1.0, low_open=True)
        _check_range(self, "estimator_warmup", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "change_threshold", 0.0, math.inf, low_open=True)
        _check_range(self, "estimator_settle", 0.0, math.inf, high_open=True)
        _check_range(self, "explore_speed", 0.0, 1.0)
        _check_range(self, "excitation_amplitude", 0.0, 0.01, low_open=True)
        _check_range(self, "excitation_rotation", 0.0, 0.2, low_open=True)
        _check_range(self, "excitation_floor", 0.0, 1.0)
        for name, allowed in (
            ("estimator", ESTIMATORS),
            ("estimator_projection", PROJECTIONS),
            ("excitation", EXCITATIONS),
        ):
            if getattr(self, name) not in allowed:
                raise InvalidArgumentError(
                    name, f"must be one of {allowed}, got {getattr(self, name)!r}"
                )
        for name, low in (
            ("sensor_filter_window", 1),
            ("estimator_filter_window", 1),
            ("planning_filter_window", 1),
            ("sensor_delay", 0),
            ("command_latency", 0),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise InvalidArgumentError(name, f"must be an integer >= {low}, got {value!r}")
        if self.planning_metric not in PLANNING_METRICS:
            raise InvalidArgumentError(
                "planning_metric",
                f"must be one of {PLANNING_METRICS}, got {self.planning_metric!r}",
            )
        if self.planner not in PLANNERS:
            raise InvalidArgumentError(
                "planner", f"must be one of {PLANNERS}, got {self.planner!r}"
            )
        if not isinstance(self.solver, str) or not self.solver:
            raise InvalidArgumentError(
                "solver", f"must be a qpsolvers backend name, got {self.solver!r}"
            )
        for name in ("fast_path", "raise_on_bad_input", "lag_check"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidArgumentError(name, f"must be a bool, got {getattr(self, name)!r}")

    def replace(self, **changes: Any) -> ControllerConfig:
        """A copy with ``changes`` applied (and validated)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class SensorConfig:
    """Settings of the simulated 6-axis force/torque sensor.

    Defaults describe an ATI Gamma-class sensor after gravity compensation, read at 1 kHz
    through the paper's 200-sample moving average.

    Attributes:
        force_noise: white-noise standard deviation of each force channel [N].
        torque_noise: white-noise standard deviation of each torque channel [N·m].
        force_bias: constant bias of each force channel [N].
        torque_bias: constant bias of each torque channel [N·m].
        filter_window: length of the moving-average filter [samples]; 1 disables it.
        dropout_probability: probability that a sample is lost (reported as NaN).
        stale_probability: probability that a sample repeats the previous one.
        spike_probability: probability of a spike on a sample.
        spike_magnitude: size of a spike [N] (torque channels get it × 0.05 m).
    """

    force_noise: float = 0.0
    torque_noise: float = 0.0
    force_bias: float = 0.0
    torque_bias: float = 0.0
    filter_window: int = 1
    dropout_probability: float = 0.0
    stale_probability: float = 0.0
    spike_probability: float = 0.0
    spike_magnitude: float = 0.0

    def __post_init__(self) -> None:
        for name in ("force_noise", "torque_noise", "spike_magnitude"):
            _check_range(self, name, 0.0, math.inf, high_open=True)
        for name in ("force_bias", "torque_bias"):
            _check_range(self, name, -math.inf, math.inf, low_open=True, high_open=True)
        for name in ("dropout_probability", "stale_probability", "spike_probability"):
            _check_range(self, name, 0.0, 1.0, high_open=True)
        w = self.filter_window
        if isinstance(w, bool) or not isinstance(w, int) or w < 1:
            raise InvalidArgumentError("filter_window", f"must be an integer >= 1, got {w!r}")


#: The declared noise bound must cover the sensor's white noise at this many standard deviations.
NOISE_SIGMAS = 5.0


def sensor_noise_bound(sensor: SensorConfig, limit_length: float) -> float:
    """ε [N] that covers ``sensor``'s readings in the limit's metric: 5σ of the noise plus bias.

    Per channel the noise of a reading is σ/√N after the sensor's N-sample average; in the
    metric ‖[f; m/L]‖ the three force and three torque channels give
    σ_w = sqrt(3σ_f² + 3(σ_t/L)²)/√N, and a constant bias adds its own norm.
    """
    sigma = math.sqrt(3.0 * sensor.force_noise**2 + 3.0 * (sensor.torque_noise / limit_length) ** 2)
    bias = math.sqrt(3.0 * sensor.force_bias**2 + 3.0 * (sensor.torque_bias / limit_length) ** 2)
    return NOISE_SIGMAS * sigma / math.sqrt(sensor.filter_window) + bias


def sensor_mismatches(controller: ControllerConfig, sensor: SensorConfig) -> list[tuple[str, str]]:
    """Where the controller's declared sensor disagrees with ``sensor``: (key, why) pairs.

    The safety bound is only as good as what it is told: the filter the readings come through
    and a noise bound that covers them.
    """
    problems = []
    if controller.sensor_filter_window != sensor.filter_window:
        problems.append(
            (
                "controller.sensor_filter_window",
                f"is {controller.sensor_filter_window} but the sensor filters over "
                f"sensor.filter_window = {sensor.filter_window} samples: the safety bound must "
                "be told the filter the readings come through",
            )
        )
    needed = sensor_noise_bound(sensor, controller.limit_length)
    if controller.noise_bound < needed:
        problems.append(
            (
                "controller.noise_bound",
                f"is {controller.noise_bound:g} N but the sensor's readings need >= {needed:.4g} N "
                f"({NOISE_SIGMAS:g}σ of its noise after its filter, plus its bias, in the "
                f"limit's metric with limit_length = {controller.limit_length:g} m)",
            )
        )
    return problems
