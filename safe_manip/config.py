"""Validated configuration records: the controller's settings, grouped by component, and the
force sensor's.

:class:`ControllerConfig` holds the control period and one frozen record per component of the
controller: the declared assumptions the safety guarantee rests on (:class:`SafetyConfig`), the
tick's planner and QP (:class:`PlanningConfig`), the stiffness estimator (:class:`EstimatorConfig`),
the excitation (:class:`ExcitationConfig`) and the measurement guard (:class:`GuardConfig`). Every
field is validated on creation. Change a few fields with :meth:`ControllerConfig.replace`::

    config = ControllerConfig().replace(safety={"w_max": 20.0}, estimator={"kind": "probe"})
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .exceptions import InvalidArgumentError

PLANNERS = ("qp", "potential")
ESTIMATORS = ("rls", "probe", "tracking")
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


def _check_positive(obj: Any, *names: str) -> None:
    for name in names:
        _check_range(obj, name, 0.0, math.inf, low_open=True, high_open=True)


def _check_integer(obj: Any, name: str, low: int) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise InvalidArgumentError(name, f"must be an integer >= {low}, got {value!r}")


def _check_choice(obj: Any, name: str, allowed: tuple[str, ...]) -> None:
    if getattr(obj, name) not in allowed:
        raise InvalidArgumentError(name, f"must be one of {allowed}, got {getattr(obj, name)!r}")


def _check_bool(obj: Any, *names: str) -> None:
    for name in names:
        if not isinstance(getattr(obj, name), bool):
            raise InvalidArgumentError(name, f"must be a bool, got {getattr(obj, name)!r}")


class _Record:
    """``replace`` for the frozen records below."""

    def replace(self, **changes: Any) -> Any:
        """A copy with ``changes`` applied (and validated)."""
        try:
            return dataclasses.replace(self, **changes)  # type: ignore[type-var]
        except TypeError as exc:  # an unknown field: name it
            known = [f.name for f in dataclasses.fields(self)]  # type: ignore[arg-type]
            unknown = sorted(set(changes) - set(known))
            if not unknown:
                raise
            raise InvalidArgumentError(
                unknown[0], f"is not a field of {type(self).__name__} (fields: {known})"
            ) from exc


@dataclass(frozen=True)
class SafetyConfig(_Record):
    """The wrench limit and the declared assumptions its guarantee rests on
    (:mod:`safe_manip.safety`; DESIGN.md §6).

    Attributes:
        w_max: the wrench limit ‖[f; m/L]‖ <= w_max [N] on the wrench at the gripper (Eq. 10
            in a fixed metric).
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
        lag_check: start with a 1 mm step and a hold that tests the declared filter and delay
            (:class:`~safe_manip.safety.LagCheck`).
    """

    w_max: float = 25.0
    limit_length: float = 0.1
    stiffness_bound: float = 25000.0
    noise_bound: float = 0.5
    sensor_filter_window: int = 1
    sensor_delay: int = 0
    command_latency: int = 0
    environment_speed: float = 0.0
    lag_check: bool = True

    def __post_init__(self) -> None:
        _check_positive(self, "w_max", "limit_length", "stiffness_bound")
        _check_range(self, "noise_bound", 0.0, math.inf, high_open=True)
        _check_range(self, "environment_speed", 0.0, math.inf, high_open=True)
        _check_integer(self, "sensor_filter_window", 1)
        _check_integer(self, "sensor_delay", 0)
        _check_integer(self, "command_latency", 0)
        _check_bool(self, "lag_check")


@dataclass(frozen=True)
class PlanningConfig(_Record):
    """The tick's planner: the safe QP (:mod:`safe_manip.planning`) or the potential field.

    Attributes:
        planner: ``"qp"`` (the per-tick safe QP) or ``"potential"`` (the paper's potential
            field, Algorithm 1, as a baseline).
        solver: a ``qpsolvers`` backend name; ``"osqp"`` by default.
        fast_path: with ``solver == "osqp"``, keep a persistent OSQP workspace and update it each
            tick instead of a fresh setup through qpsolvers; with ``solver == "daqp"``, call
            DAQP directly (the fastest exact solve of the tick, see the README's benchmark).
        metric: the metric of the QP's *planning* limit: ``"fixed"`` (the limit's own metric)
            or ``"paper"`` (the paper's Γ₆ with α̂ of the estimate, to reproduce it). The
            safety bound always uses the fixed metric.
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
        filter_window: length of the controller's moving average of the readings for the QP's
            linearisation point [samples]; its lag is undone with K̂.
        compiled: build the QP of the default parts with the fused compiled kernel
            (:mod:`safe_manip.planning.compiled`); ``False`` builds it from the readable parts
            (the reference; the two are tested equal). User-defined parts always use the
            readable path.
    """

    planner: str = "qp"
    solver: str = "osqp"
    fast_path: bool = True
    metric: str = "fixed"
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
    filter_window: int = 20
    compiled: bool = True

    def __post_init__(self) -> None:
        _check_choice(self, "planner", PLANNERS)
        if not isinstance(self.solver, str) or not self.solver:
            raise InvalidArgumentError(
                "solver", f"must be a qpsolvers backend name, got {self.solver!r}"
            )
        _check_bool(self, "fast_path", "compiled")
        _check_choice(self, "metric", PLANNING_METRICS)
        _check_range(self, "safety_margin", 0.0, 1.0, high_open=True)
        if self.barrier_gamma is not None:
            _check_range(self, "barrier_gamma", 0.0, 1.0, low_open=True)
        _check_range(self, "kappa", 0.0, math.inf, high_open=True)
        _check_positive(
            self,
            "task_gain",
            "max_linear_speed",
            "max_angular_speed",
            "regularization",
            "wrench_trust_region",
            "slack_weight",
            "barrier_rho",
            "goal_tolerance",
        )
        _check_integer(self, "filter_window", 1)


@dataclass(frozen=True)
class EstimatorConfig(_Record):
    """The stiffness estimator (:mod:`safe_manip.estimation`) and the atlas it feeds.

    Attributes:
        kind: ``"rls"`` (online recursive least squares, default) or ``"probe"`` (the paper's
            initial probe, then K fixed).
        projection: ``"none"``, ``"symmetric"`` or ``"psd"`` projection of the RLS estimate.
        forgetting: RLS forgetting factor λ per update, in (0, 1]; memory ≈ 1/(1 − λ) ticks.
        lag: span of the pose and wrench increments the RLS fits [s].
        warmup: RLS updates [s of ticks] before the estimate is used; until then the robot
            holds in place and excites.
        change_threshold: fraction ρ of the recent wrench changes the RLS estimate may fail
            to predict before a change of the environment is declared (then the covariance is
            reset and the robot re-identifies K in place), in (0, inf); ``inf`` disables it.
        settle: how long [s of updates] the robot slows down and excites after a detected
            change.
        explore_speed: fraction of the speed bounds the nominal motion keeps meanwhile, in
            [0, 1]: enough to leave the boundary (where the excitation would straddle both
            regions), slow enough for the excitation to dominate the increments.
        filter_window: length of the controller's own moving average of the readings for the
            estimator [samples] (the paper's 200-point filter was in its own loop); the
            estimator filters poses alike. The safety bound reads the readings unfiltered.
        probe_amplitude: size of each translational probe motion [m] (Algorithm 1's
            initialisation).
        probe_rotation: size of each rotational probe motion [rad].
        probe_duration: duration of each probe motion [s] (the paper's dt = 0.4 s).
        classify_period: how often the stiffness estimate is added to the atlas and
            classified (Algorithm 2) [s]; decimated, and each update spread over the ticks
            that follow, one slice (a decomposition, a match or a classification's part) a tick,
            to keep ``step()`` within its budget.
    """

    kind: str = "rls"
    projection: str = "none"
    forgetting: float = 0.998
    lag: float = 0.02
    warmup: float = 1.0
    change_threshold: float = 0.2
    settle: float = 0.8
    explore_speed: float = 0.1
    filter_window: int = 1
    probe_amplitude: float = 2e-3
    probe_rotation: float = 0.01
    probe_duration: float = 0.4
    classify_period: float = 0.05

    def __post_init__(self) -> None:
        _check_choice(self, "kind", ESTIMATORS)
        _check_choice(self, "projection", PROJECTIONS)
        _check_range(self, "forgetting", 0.0, 1.0, low_open=True)
        _check_range(self, "lag", 0.0, 1.0, low_open=True)
        _check_positive(self, "warmup", "probe_duration", "classify_period")
        _check_range(self, "change_threshold", 0.0, math.inf, low_open=True)
        _check_range(self, "settle", 0.0, math.inf, high_open=True)
        _check_range(self, "explore_speed", 0.0, 1.0)
        _check_integer(self, "filter_window", 1)
        _check_range(self, "probe_amplitude", 0.0, 0.1, low_open=True)
        _check_range(self, "probe_rotation", 0.0, 0.5, low_open=True)


@dataclass(frozen=True)
class ExcitationConfig(_Record):
    """The excitation added to the nominal twist so that K is identified online
    (:mod:`safe_manip.exploration`).

    Attributes:
        kind: excitation generator: ``"multisine"``, ``"prbs"``, ``"axis"`` or ``"none"``.
        amplitude: translational excitation amplitude [m].
        rotation: rotational excitation amplitude [rad].
        floor: smallest fraction of the excitation kept once K is known, so a change of
            stiffness region is still noticed, in [0, 1].
    """

    kind: str = "multisine"
    amplitude: float = 3e-4
    rotation: float = 0.012
    floor: float = 0.5

    def __post_init__(self) -> None:
        _check_choice(self, "kind", EXCITATIONS)
        _check_range(self, "amplitude", 0.0, 0.01, low_open=True)
        _check_range(self, "rotation", 0.0, 0.2, low_open=True)
        _check_range(self, "floor", 0.0, 1.0)


@dataclass(frozen=True)
class GuardConfig(_Record):
    """The measurement guard: which readings the controller refuses to act on.

    Attributes:
        max_wrench_jump: change of the measured force between two ticks [N] beyond which a
            reading is rejected as a spike (and the moment's, × 0.1 m); an elastic environment
            moved by one tick changes by ~0.25 N at most at the default speeds.
        sensor_range: largest plausible reading of any wrench channel [N or N·m]; a reading
            beyond it is treated as a bad measurement (saturated or corrupt sensor).
        raise_on_bad_input: raise instead of holding still when a measurement is bad.
    """

    max_wrench_jump: float = 2.0
    sensor_range: float = 1e4
    raise_on_bad_input: bool = False

    def __post_init__(self) -> None:
        _check_range(self, "max_wrench_jump", 0.0, math.inf, low_open=True)
        _check_positive(self, "sensor_range")
        _check_bool(self, "raise_on_bad_input")


#: The component records of :class:`ControllerConfig`, by field name.
GROUPS: dict[str, type[_Record]] = {
    "safety": SafetyConfig,
    "planning": PlanningConfig,
    "estimator": EstimatorConfig,
    "excitation": ExcitationConfig,
    "guard": GuardConfig,
}


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of :class:`~safe_manip.SafeManipulator`: the control period and one validated
    record per component.

    Attributes:
        dt: control period [s] (the paper's 1 kHz loop).
        safety: the wrench limit and the declared assumptions of its guarantee.
        planning: the tick's planner, QP and solver.
        estimator: the stiffness estimator and the atlas.
        excitation: the identification excitation.
        guard: the measurement guard.
    """

    dt: float = 1e-3
    safety: SafetyConfig = dataclasses.field(default_factory=SafetyConfig)
    planning: PlanningConfig = dataclasses.field(default_factory=PlanningConfig)
    estimator: EstimatorConfig = dataclasses.field(default_factory=EstimatorConfig)
    excitation: ExcitationConfig = dataclasses.field(default_factory=ExcitationConfig)
    guard: GuardConfig = dataclasses.field(default_factory=GuardConfig)

    def __post_init__(self) -> None:
        _check_range(self, "dt", 0.0, 1.0, low_open=True)
        for name, cls in GROUPS.items():
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise InvalidArgumentError(
                    name, f"must be a {cls.__name__}, got {type(value).__name__}"
                )

    if not TYPE_CHECKING:  # hidden from type checkers, so they still flag the old names

        def __getattr__(self, name: str) -> Any:
            where = RENAMED_FIELDS.get(name)
            hint = f": it is now config.{where}" if where else ""
            raise AttributeError(f"ControllerConfig has no field {name!r}{hint}")

    def replace(self, **changes: Any) -> ControllerConfig:
        """A copy with ``changes`` applied (and validated).

        A component may be given as its record or as a mapping of the fields to change in it:
        ``config.replace(dt=2e-3, planning={"solver": "daqp"})``.
        """
        for name, value in changes.items():
            if name in GROUPS and isinstance(value, Mapping):
                changes[name] = getattr(self, name).replace(**value)
        try:
            return dataclasses.replace(self, **changes)
        except TypeError as exc:
            unknown = sorted(set(changes) - {"dt", *GROUPS})
            if not unknown:
                raise
            where = RENAMED_FIELDS.get(unknown[0])
            hint = f": it is now {where}" if where else f" (fields: dt, {', '.join(GROUPS)})"
            raise InvalidArgumentError(
                unknown[0], f"is not a field of ControllerConfig{hint}"
            ) from exc


#: Fields of the earlier flat ControllerConfig that were renamed inside their component.
_RENAMED_IN_GROUP = {
    "planning_metric": "planning.metric",
    "planning_filter_window": "planning.filter_window",
    "estimator_projection": "estimator.projection",
    "estimator_lag": "estimator.lag",
    "estimator_warmup": "estimator.warmup",
    "estimator_settle": "estimator.settle",
    "estimator_filter_window": "estimator.filter_window",
    "excitation_amplitude": "excitation.amplitude",
    "excitation_rotation": "excitation.rotation",
    "excitation_floor": "excitation.floor",
}
_NEW_NAMES = {new.split(".")[1] for new in _RENAMED_IN_GROUP.values()} | {"kind"}

#: Where each field of the earlier flat ControllerConfig lives now (``group.field``): the
#: component's field of the same name, or the renamed one. (``estimator`` and ``excitation``,
#: once the kinds, are now the components: their kind is ``estimator.kind``, ``excitation.kind``.)
RENAMED_FIELDS: dict[str, str] = {
    **{
        f.name: f"{group}.{f.name}"
        for group, cls in GROUPS.items()
        for f in dataclasses.fields(cls)  # type: ignore[arg-type]
        if f.name not in _NEW_NAMES
    },
    **_RENAMED_IN_GROUP,
}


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
    if controller.safety.sensor_filter_window != sensor.filter_window:
        problems.append(
            (
                "controller.safety.sensor_filter_window",
                f"is {controller.safety.sensor_filter_window} but the sensor filters over "
                f"sensor.filter_window = {sensor.filter_window} samples: the safety bound must "
                "be told the filter the readings come through",
            )
        )
    needed = sensor_noise_bound(sensor, controller.safety.limit_length)
    if controller.safety.noise_bound < needed:
        problems.append(
            (
                "controller.safety.noise_bound",
                f"is {controller.safety.noise_bound:g} N but the sensor's readings need "
                f">= {needed:.4g} N "
                f"({NOISE_SIGMAS:g}σ of its noise after its filter, plus its bias, in the "
                f"limit's metric with limit_length = {controller.safety.limit_length:g} m)",
            )
        )
    return problems


SPRING_MODELS = ("applied", "tendons")
COMPENSATIONS = ("inertia", "gravity")


def _check_triple(obj: Any, name: str, *, nonnegative: bool = False) -> None:
    value = getattr(obj, name)
    if value is None:
        return
    try:
        triple = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(name, f"must be 3 numbers, got {value!r}") from exc
    if len(triple) != 3 or not all(math.isfinite(v) for v in triple):
        raise InvalidArgumentError(name, f"must be 3 finite numbers, got {value!r}")
    if nonnegative and any(v < 0.0 for v in triple):
        raise InvalidArgumentError(name, f"must be 3 numbers >= 0, got {value!r}")
    object.__setattr__(obj, name, triple)


@dataclass(frozen=True)
class DynamicsConfig(_Record):
    """What a dynamic engine (:mod:`safe_manip.engine`, MuJoCo) simulates beyond the
    quasi-static loop: the gripper's inertia, the joint servos and how the springs are made.

    The quasi-static engine ignores this record. A problem file's ``[dynamics]`` table sets it.

    Attributes:
        gripper_mass: m [kg] of the gripper between the F/T sensor and the grasp, >= 0.
        gripper_com: its centre of mass in the flange (sensor) frame (3,) [m]; ``None``: half
            way from the flange to the tool frame's origin.
        gripper_inertia: principal moments about the COM, flange axes (3,) [kg m²]; they must
            satisfy the triangle inequality (a physical body).
        servo_frequency: bandwidth f [Hz] of each joint servo: gains kp = M_ii ω², kv =
            2 ζ M_ii ω with ω = 2π f and M_ii the joint's diagonal inertia at q₀.
        servo_damping: ζ of the servos (dimensionless, > 0).
        substeps: physics steps per control tick (timestep dt / substeps).
        springs: ``"applied"`` (every element's wrench from the project's own
            :class:`~safe_manip.SpringEnvironment`, applied to the gripper body each physics
            step) or ``"tendons"`` (line springs as native MuJoCo tendons, other elements
            applied).
        compensation: what the F/T compensation in front of ``step()`` removes from the
            reading: ``"inertia"`` (the gripper's weight and its inertial wrench from the
            measured joint motion) or ``"gravity"`` (its weight only, what the issue measured).
    """

    gripper_mass: float = 0.5
    gripper_com: tuple[float, float, float] | None = None
    gripper_inertia: tuple[float, float, float] = (6.2e-4, 6.2e-4, 4.0e-4)
    servo_frequency: float = 50.0
    servo_damping: float = 1.0
    substeps: int = 2
    springs: str = "applied"
    compensation: str = "inertia"

    def __post_init__(self) -> None:
        _check_range(self, "gripper_mass", 0.0, math.inf, high_open=True)
        _check_triple(self, "gripper_com")
        _check_triple(self, "gripper_inertia", nonnegative=True)
        a, b, c = self.gripper_inertia
        if a + b < c * (1 - 1e-9) or b + c < a * (1 - 1e-9) or a + c < b * (1 - 1e-9):
            raise InvalidArgumentError(
                "gripper_inertia",
                f"must satisfy the triangle inequality (a physical body), got {(a, b, c)}",
            )
        _check_range(self, "servo_frequency", 0.0, math.inf, low_open=True, high_open=True)
        _check_range(self, "servo_damping", 0.0, math.inf, low_open=True, high_open=True)
        _check_integer(self, "substeps", 1)
        _check_choice(self, "springs", SPRING_MODELS)
        _check_choice(self, "compensation", COMPENSATIONS)
