"""The default controller's tick, fused: its state in arrays, the tick in a few compiled calls.

:meth:`SafeManipulator.step <safe_manip.SafeManipulator.step>` is written as readable stages
over readable parts — the safety layer's bound and monitor (:mod:`~safe_manip.safety`), the lag
compensation, the RLS estimator and its change detector (:mod:`~safe_manip.estimation`), the
excitation, the QP's parts and the arm's damped least squares. In Python each tick of that is
~400 calls on 6-vectors and 6 × 6 matrices, ~1 µs apiece whatever their size. For the default
configuration this module runs the same arithmetic as

1. one Pinocchio call (the tool's pose and Jacobian);
2. :func:`advance` = :func:`measure` (the measurement checks, the wrench bound, the assumption
   monitor, the energy, the lag compensation, the guard's motion budget, the RLS update and its
   change detector) then :func:`plan` (α̂, Algorithm 2's decimation, the excitation, the goal
   test, the QP's matrices — :func:`~safe_manip.kernels.assemble` — and, for DAQP, its scaled
   rows), handing back one flat array;
3. the solver (any tick solver but DAQP through the tick's ``TickQP``, so that wrappers that
   inject faults still see the tick they expect);
4. :func:`finish` — the answer's checks, twist → q̇, the budget and the limit re-checked, the
   status.

With DAQP, 2–4 are **one compiled call**, :func:`advance_daqp`: DAQP's C function is called from
the kernel (:mod:`~safe_manip.planning.daqp_native`; with a daqp release whose C structs are not
mirrored there, ``daqp.solve`` is called from Python between :func:`advance` and
:func:`finish`). With the OSQP workspace on its C solver
(:mod:`~safe_manip.planning.osqp_native`) they are one compiled call too, :func:`advance_osqp`:
the workspace's fill, update, warm solve and cold retry inside the kernel.

While the estimate warms up (excitation in place) the tick is :func:`measure` then
:func:`warm_up`; during the start-up lag check, :func:`measure` (no estimator update) then
:func:`lag_check` — but the check's verdict and its last tick, which run readable; during the
paper's probe, :func:`measure` then :func:`probe` — but its first tick and its last (the fit of
K̂), readable; once an assumption has failed, :func:`measure` (the bound distrusted) and a hold —
but the ticks whose bound asks for the way out. A reading the controller cannot use (a spike,
not finite, out of the sensor's range) is held still by :func:`measure` itself, the bound and
the monitor moving on without it. An estimator wrapped by pass-through wrappers (the
campaign's wrong estimates) runs :func:`measure` and :func:`plan` apart, so that the wrapper's
K̂ is read before and after the update, where the readable tick reads it. A tick solver inside
a pass-through wrapper (``passes_through``, ``inner``, ``intervening``: the campaign's injected
solver failures) is solved in one compiled call on the ticks the wrapper leaves to it, and
through the wrapper's ``solve`` from Python on the others.

**One state, two paths.** The readable parts stay the reference, and the path for everything
else: a tick that leaves the steady state (joint angles out of range, an assumption found
contradicted this tick, a bound that asks for the way out) is detected by :func:`measure`
*before it changes anything*, the arrays are written back into the readable parts
(:meth:`FusedTick.store`) and the readable tick runs; the fused path takes over again
(:meth:`FusedTick.load`) once the controller is back in its steady state (not retracing).
Meanwhile the readable parts' public state — the energy, the bound, α̂, K̂, the estimator's
counters and uncertainty — is kept current. ``tests/test_fused.py`` runs both paths over
recorded runs of every shipped problem and checks that they command the same q̇ with the same
status.

**What is fused.** The QP planner with its default parts (``planning.compiled``), the RLS
estimator (projection ``"none"``) with the multisine excitation or none — or the paper's probe
estimator (its probe, then K̂ fixed: no update, no excitation) —, either possibly inside
pass-through wrappers, an arm without null-space posture motion (six joints, or a zero posture
gain). Anything else — another planner, estimator or excitation, extra QP parts,
``compiled = False``, a planner or estimator replaced after construction — runs the readable
tick.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

import numba
import numpy as np
import pinocchio as pin
from numba import njit, types
from numba.experimental import structref

from . import kernels
from .arm import _LIMIT_MARGIN
from .estimation import (
    EXCITATION_RATE,
    GATE,
    NOISE_FACTOR,
    WARMUP_RETURN_RATE,
    ProbeEstimator,
    RecursiveLeastSquares,
)
from .exploration import MultiSine
from .manipulator import (
    ALPHA_RATE,
    MAX_JOINT_ANGLE,
    MAX_SPIKE_TICKS,
    RECOVERY_TOL,
    SPIKE_MOMENT_ARM,
    BadMeasurementError,
    SafeManipulator,
    Status,
    StepResult,
)
from .planning import daqp_native, osqp_native
from .planning.parts import Rows
from .planning.planner import QPPlanner
from .planning.qp import DEFAULT_ALPHA, N_TWIST, N_VARS, TickQP, assemble_params
from .planning.solvers import (
    FEASIBILITY_TOL,
    DaqpWorkspace,
    OsqpWorkspace,
    SolveOutcome,
    SolveStatus,
    TickSolver,
)
from .safety import CHECK_WINDOWS

__all__ = ["FusedState", "FusedTick", "advance", "advance_osqp", "exp3", "finish", "log3"]

try:
    import daqp as _daqp
except ImportError:  # pragma: no cover - optional
    _daqp = None

_SQRT8 = math.sqrt(8.0)

#: The ring buffers' arrays (``R_*``), one 2-D float array each.
Rings = tuple[np.ndarray, ...]
#: The state's arrays as the kernels take them (:attr:`FusedState.arrays`).
_Arrays = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, Rings, np.ndarray, np.ndarray
]

# ---------------------------------------------------------------------------- the state's slots

# Scalars (float64): the wrench bound, the monitor's path, the energy, α̂, the RLS filter's
# running residual and the change detector's powers, the excitation's running level.
F_VALUE, F_FRESH, F_UNSEEN, F_PATH, F_ENERGY, F_ALPHA = range(6)
F_RESIDUAL, F_RES_POWER, F_SIG_POWER, F_NOISE_POWER, F_EXC_LEVEL = range(6, 11)
F_READING_NORM = 11  # ‖Γ r‖ of this tick's reading [N] (an output)
F_BOUND_SEEN = 12  # the bound before an assumption's failure distrusts it [N] (an output)
N_FLOATS = 13
# Counters (int64).
I_REJECTED, I_TICKS, I_RLS_TICK, I_UPDATES, I_EXPLORE_UNTIL = range(5)
I_FLUSH_UNTIL, I_GATED, I_CHANGES, I_HAS_READING = range(5, 9)
# The start-up lag check's tick (−1 once it is done, or without one) and its two means' counts.
I_LAG_TICK, I_LAG_COUNT_FIRST, I_LAG_COUNT_SECOND = range(9, 12)
# The paper's probe, while it runs: its axis, direction (1 outward), tick in the leg, and the
# ticks the outward leg took (the way back takes as many).
I_PROBE_AXIS, I_PROBE_OUTWARD, I_PROBE_TICK, I_PROBE_OUT_TICKS = range(12, 16)
I_FAILED = 16  # 1 once an assumption was contradicted: the controller holds still for good
N_INTS = 17
# 6-vectors.
V_LAST_WRENCH, V_LAST_READING, V_LEAD, V_POSE_NOW, V_POSE_FILTERED = range(5)
V_ENERGY_WRENCH, V_SCALE, V_DISPLACEMENT, V_OMEGA = range(5, 9)
V_LAG_FIRST, V_LAG_SECOND, V_LAG_VELOCITY = range(9, 12)  # the lag check's sums, its step
V_PROBE_MOTION, V_PROBE_WRENCH = range(12, 14)  # the filtered motion and wrench a leg starts at
N_VECS = 14
# 6 × 6 matrices: the RLS covariance, Θ, K̂.
M_P, M_THETA, M_K = range(3)
# Poses as [R (row-major, 9); p (3)]: the last pose each part saw, the references, the goal.
P_BOUND, P_MONITOR, P_ENERGY, P_LAG_REF, P_RLS_REF, P_TRAIL, P_GOAL = range(7)
N_POSES = 7
# Ring buffers (oldest first; meta[r] = head, count): the bound's poses and pending motions,
# the monitor's readings, mean paths and samples, then the moving averages (each with its sum)
# and the RLS filter's readings and (filtered pose, filtered wrench) history.
R_BOUND_POSES, R_PENDING, R_READINGS, R_MEAN_PATH, R_SAMPLES = range(5)
R_LAG_SENSOR, R_LAG_POSE, R_LAG_WRENCH, R_RLS_SENSOR, R_RLS_POSE, R_RLS_WRENCH = range(5, 11)
R_RLS_READINGS, R_RLS_HISTORY = range(11, 13)
R_PROBE_LEGS = 13  # the probe's closed legs: [δξ; δw] (12,) each
N_RINGS = 14
# Moving averages' sums, by ring (rows of ``sums``).
S_LAG_SENSOR, S_LAG_POSE, S_LAG_WRENCH, S_RLS_SENSOR, S_RLS_POSE, S_RLS_WRENCH = range(6)
_MA_RINGS = (R_LAG_SENSOR, R_LAG_POSE, R_LAG_WRENCH, R_RLS_SENSOR, R_RLS_POSE, R_RLS_WRENCH)
# The probe estimator has no RLS: its reference pose and its filters (the same three moving
# averages, ``_Filters``) take the RLS's slots.
P_PROBE_REF = P_RLS_REF
R_PROBE_SENSOR, R_PROBE_POSE, R_PROBE_WRENCH = R_RLS_SENSOR, R_RLS_POSE, R_RLS_WRENCH
S_PROBE_SENSOR, S_PROBE_POSE, S_PROBE_WRENCH = S_RLS_SENSOR, S_RLS_POSE, S_RLS_WRENCH

# Constants (float64 ``params``).
(
    C_DT,
    C_W_MAX,
    C_LENGTH,
    C_KBAR,
    C_NOISE,
    C_WINDOW,
    C_DELAY,
    C_ENV_SPEED,
    C_LATENCY,
    C_SHARE,
    C_W_LIM,
    C_SPIKE,
    C_SPIKE_ARM,
    C_SPIKE_TICKS,
    C_RANGE,
    C_MAX_ANGLE,
    C_PAPER_METRIC,
    C_ALPHA_RATE,
    C_LAG_ACTIVE,
    C_RLS_LAG,
    C_WARMUP,
    C_SETTLE,
    C_FLUSH,
    C_THRESHOLD,
    C_RATE,
    C_FORGETTING,
    C_P0,
    C_RLS_ALPHA,
    C_EXPLORE_SPEED,
    C_CLASSIFY_EVERY,
    C_EXC_KIND,
    C_EXC_FLOOR,
    C_EXC_RATE,
    C_GOAL_TOL,
    C_TRAIL_SPACING,
    C_DAMP_THRESHOLD,
    C_MAX_DAMPING,
    C_RECOVERY_TOL,
    C_DAQP,
    C_WARM_DELAY,
    C_ESTIMATE,
    C_LAG_MOVE,
    C_LAG_SETTLE,
    C_LAG_FIRST_LOW,
    C_LAG_FIRST_HIGH,
    C_LAG_SECOND_LOW,
    C_LAG_SECOND_HIGH,
    C_LAG_HOLD,
    C_PROBE_LEG,
    C_PROBE_SPEED,
    C_PROBE_TURN,
) = range(51)
N_PARAMS = 51

# What advance() found.
ADVANCE_OK, ADVANCE_READABLE, ADVANCE_GOAL = 0, 1, 2
# ... or a reading the controller cannot use (the tick holds still; the bound and the monitor
# moved on without it): not finite or out of the sensor's range, or an isolated spike.
ADVANCE_BAD_READING, ADVANCE_SPIKE = 3, 4
# Flags advance() returns (``flags`` array).
G_CLASSIFY, G_TRAIL, G_EXPLORING, G_STALE = range(4)


# ---------------------------------------------------------------------------- spatial algebra


@njit(cache=True)
def log3(R: np.ndarray) -> np.ndarray:
    """Rotation vector φ (3,) with exp(φ) = R: ``pinocchio.log3`` (θ = atan2(sin θ, cos θ); the
    axis from R's symmetric part within 1e-2 rad of π, where the skew part vanishes)."""
    out = np.empty(3)
    _log3_into(R, out, 0)
    return out


@njit(cache=True)
def _log3_into(R: np.ndarray, into: np.ndarray, at: int) -> None:
    """:func:`log3` written to ``into[at : at + 3]``."""
    a0 = R[2, 1] - R[1, 2]
    a1 = R[0, 2] - R[2, 0]
    a2 = R[1, 0] - R[0, 1]
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    s = 0.5 * math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)  # sin θ
    theta = math.atan2(s, c)  # accurate at 0 and at π, where acos(c) is not
    if theta < math.pi - 1e-2:
        f = 0.5 * (1.0 + theta * theta / 6.0) if theta < 1e-4 else 0.5 * theta / s
        into[at], into[at + 1], into[at + 2] = f * a0, f * a1, f * a2
        return
    out = np.empty(3)
    # Near π the skew part vanishes: the axis a from B = (R + Rᵀ)/2 − c I = (1 − c) a aᵀ, by
    # its column k with the largest diagonal entry (B[:, k] = (1 − c) a_k a, no square root of
    # the small components), its sign from what is left of the skew part.
    k = 0
    for i in range(3):
        if R[i, i] > R[k, k]:
            k = i
    a_k = math.sqrt(max((R[k, k] - c) / (1.0 - c), 0.0))
    for i in range(3):
        b_ik = 0.5 * (R[i, k] + R[k, i]) - (c if i == k else 0.0)
        out[i] = b_ik / ((1.0 - c) * a_k)
    if out[0] * a0 + out[1] * a1 + out[2] * a2 < 0.0:
        out = -out
    into[at : at + 3] = out * (theta / math.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2))


@njit(cache=True)
def exp3(v: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the rotation vector v: ``pinocchio.exp3`` (Rodrigues)."""
    t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    if t2 < 1e-8:
        a = 1.0 - t2 / 6.0 * (1.0 - t2 / 20.0)
        b = 0.5 - t2 / 24.0 * (1.0 - t2 / 30.0)
    else:
        theta = math.sqrt(t2)
        a = math.sin(theta) / theta
        half = math.sin(0.5 * theta)
        b = 2.0 * half * half / t2
    x, y, z = v[0], v[1], v[2]
    R = np.empty((3, 3))
    R[0, 0] = 1.0 - b * (y * y + z * z)
    R[1, 1] = 1.0 - b * (x * x + z * z)
    R[2, 2] = 1.0 - b * (x * x + y * y)
    R[0, 1] = -a * z + b * x * y
    R[1, 0] = a * z + b * x * y
    R[0, 2] = a * y + b * x * z
    R[2, 0] = -a * y + b * x * z
    R[1, 2] = -a * x + b * y * z
    R[2, 1] = a * x + b * y * z
    return R


@njit(cache=True)
def _mul_t(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A Bᵀ of two 3 × 3 matrices (written out: a BLAS call costs ~1 µs at this size)."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[j, 0] + A[i, 1] * B[j, 1] + A[i, 2] * B[j, 2]
    return out


_matvec = kernels._matvec
_dot = kernels._dot


@njit(cache=True)
def _small_motion(R: np.ndarray, p: np.ndarray, R_ref: np.ndarray, p_ref: np.ndarray) -> np.ndarray:
    """[p − p_ref; log3(R R_refᵀ)] (6,): :func:`~safe_manip.estimation.small_motion`, and
    :func:`~safe_manip.spatial.pose_error` from the reference to the pose."""
    out = np.empty(6)
    for i in range(3):
        out[i] = p[i] - p_ref[i]
    _log3_into(_mul_t(R, R_ref), out, 3)
    return out


@njit(cache=True)
def _increment(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """:func:`~safe_manip.estimation.motion_increment`: the exact motion from ``old`` to ``new``."""
    out = np.empty(6)
    for i in range(3):
        out[i] = new[i] - old[i]
    _log3_into(_mul_t(exp3(new[3:]), exp3(old[3:])), out, 3)
    return out


@njit(cache=True)
def _motion_norm(m: np.ndarray, length: float) -> float:
    """‖[δp; L δθ]‖ (:func:`~safe_manip.safety.motion_norm`)."""
    lin = m[0] * m[0] + m[1] * m[1] + m[2] * m[2]
    rot = m[3] * m[3] + m[4] * m[4] + m[5] * m[5]
    return math.sqrt(lin + length * length * rot)


@njit(cache=True)
def _wrench_norm(w: np.ndarray, length: float) -> float:
    """‖[f; m/L]‖ (:func:`~safe_manip.spatial.weighted_wrench_norm`)."""
    f2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    m2 = w[3] * w[3] + w[4] * w[4] + w[5] * w[5]
    return math.sqrt(f2 + m2 / (length * length))


@njit(cache=True)
def _alpha_of(K: np.ndarray) -> float:
    """α = sqrt(k_θ/k_x) of Eq. 8 (:func:`~safe_manip.spatial.stiffness_alpha`), NaN if a
    block is (numerically) zero."""
    kx = 0.0
    kt = 0.0
    for i in range(3):
        for j in range(3):
            kx += K[i, j] * K[i, j]
            kt += K[3 + i, 3 + j] * K[3 + i, 3 + j]
    kx = math.sqrt(kx)
    kt = math.sqrt(kt)
    if kx <= 1e-12 or kt <= 1e-12:
        return np.nan
    return math.sqrt(kt / kx)


@njit(cache=True)
def _pose(poses: np.ndarray, row: int) -> tuple[np.ndarray, np.ndarray]:
    return poses[row, :9].reshape(3, 3), poses[row, 9:]


@njit(cache=True)
def _same_pose(poses: np.ndarray, a: int, b: int) -> bool:
    for i in range(12):  # noqa: SIM110 - numba compiles no all() of a generator
        if poses[a, i] != poses[b, i]:
            return False
    return True


@njit(cache=True)
def _relative(R: np.ndarray, p: np.ndarray, poses: np.ndarray, row: int) -> np.ndarray:
    R_ref, p_ref = _pose(poses, row)
    return _small_motion(R, p, R_ref, p_ref)


@njit(cache=True)
def _set_pose(poses: np.ndarray, row: int, R: np.ndarray, p: np.ndarray) -> None:
    poses[row, :9] = R.ravel()
    poses[row, 9:] = p


# ---------------------------------------------------------------------------- ring buffers


@njit(cache=True)
def _at(ring: np.ndarray, meta: np.ndarray, r: int, i: int) -> np.ndarray:
    """Entry i (0 = oldest) of ring r."""
    return ring[(meta[r, 0] + i) % ring.shape[0]]


@njit(cache=True)
def _push(ring: np.ndarray, meta: np.ndarray, r: int, value: np.ndarray) -> None:
    """Append ``value`` to ring r, dropping the oldest entry when full (a deque's maxlen)."""
    ring[_slot(ring, meta, r)] = value


@njit(cache=True)
def _slot(ring: np.ndarray, meta: np.ndarray, r: int) -> int:
    """The row of ring r a new entry goes to, taken (the oldest one's when full)."""
    cap = ring.shape[0]
    head, count = meta[r, 0], meta[r, 1]
    if count == cap:
        meta[r, 0] = (head + 1) % cap
        return head
    meta[r, 1] = count + 1
    return (head + count) % cap


@njit(cache=True)
def _push_scalar(ring: np.ndarray, meta: np.ndarray, r: int, value: float) -> None:
    """:func:`_push` of a one-number entry (no array made for it)."""
    ring[_slot(ring, meta, r), 0] = value


@njit(cache=True)
def _push_pair(ring: np.ndarray, meta: np.ndarray, r: int, a: np.ndarray, b: np.ndarray) -> None:
    """:func:`_push` of the entry [a; b] (no array made for it)."""
    row = ring[_slot(ring, meta, r)]
    n = a.shape[0]
    for i in range(n):
        row[i] = a[i]
    for i in range(b.shape[0]):
        row[n + i] = b[i]


@njit(cache=True)
def _average(
    ring: np.ndarray, meta: np.ndarray, r: int, total: np.ndarray, value: np.ndarray
) -> np.ndarray:
    """:class:`~safe_manip.estimation._MovingAverage`'s push: the mean of the last samples."""
    cap = ring.shape[0]
    if cap == 1:
        return value.copy()
    if meta[r, 1] == cap:
        total -= _at(ring, meta, r, 0)
    _push(ring, meta, r, value)
    total += value
    return total / meta[r, 1]


# ---------------------------------------------------------------------------- advance


@njit(cache=True)
def _spike(w: np.ndarray, F: np.ndarray, ints: np.ndarray, vecs: np.ndarray, c: np.ndarray) -> bool:
    """Whether ``w`` is an isolated spike (SafeManipulator._spike), without changing anything."""
    if ints[I_REJECTED] >= c[C_SPIKE_TICKS]:
        return False
    last = vecs[V_LAST_WRENCH]
    df = 0.0
    dm = 0.0
    for i in range(3):
        df += (w[i] - last[i]) ** 2
        dm += (w[3 + i] - last[3 + i]) ** 2
    return math.sqrt(df) > c[C_SPIKE] or math.sqrt(dm) > c[C_SPIKE] * c[C_SPIKE_ARM]


@njit(cache=True)
def _unseen(R: np.ndarray, p: np.ndarray, rings: Rings, meta: np.ndarray, c: np.ndarray) -> float:
    """(1/N) Σ_j d(x_k, x_{k−d−j}) [m] after this pose is pushed (WrenchBound._unseen_motion)."""
    ring = rings[R_BOUND_POSES]
    cap = ring.shape[0]
    if cap == 1:
        return 0.0
    window = int(c[C_WINDOW])
    count = meta[R_BOUND_POSES, 1]
    drop = 1 if count == cap else 0  # the push drops the oldest
    total = 0.0
    for j in range(window):
        i = j + drop
        row = _at(ring, meta, R_BOUND_POSES, i) if i < count else np.concatenate((R.ravel(), p))
        chord = 0.0
        dp = 0.0
        for k in range(9):
            chord += (row[k] - R.ravel()[k]) ** 2
        for k in range(3):
            dp += (row[9 + k] - p[k]) ** 2
        angle = 2.0 * math.asin(min(math.sqrt(chord) / _SQRT8, 1.0))
        total += math.sqrt(dp + (c[C_LENGTH] * angle) ** 2)
    return total / window


@njit(cache=True)
def _monitor_fails(
    reading: np.ndarray, path: float, rings: Rings, meta: np.ndarray, c: np.ndarray
) -> bool:
    """Whether AssumptionMonitor.update would find the readings unexplained, given the path
    length after this pose (without changing anything)."""
    samples = rings[R_SAMPLES]
    window = int(c[C_WINDOW])
    cap = samples.shape[0]
    count = meta[R_SAMPLES, 1]
    drop = 1 if count == cap else 0
    mean = 0.0
    for j in range(window):
        i = j + drop
        mean += _at(samples, meta, R_SAMPLES, i)[0] if i < count else path
    mean = mean / window
    readings = rings[R_READINGS]
    cap_r = readings.shape[0]
    count_r = meta[R_READINGS, 1]
    drop_r = 1 if count_r == cap_r else 0
    size = min(count_r + 1, cap_r)  # entries after the push; the newest is this reading
    for n in CHECK_WINDOWS:
        if size <= n:
            break
        i = size - 1 - n + drop_r  # entry −1 − n after the push, in today's ring
        old = _at(readings, meta, R_READINGS, i)
        old_mean = _at(rings[R_MEAN_PATH], meta, R_MEAN_PATH, i)[0]
        change = _wrench_norm(reading - old, c[C_LENGTH])
        motion = mean - old_mean
        allowed = 2.0 * c[C_NOISE] + c[C_KBAR] * (motion + c[C_ENV_SPEED] * n * c[C_DT])
        if change > allowed:
            return True
    return False


@njit(cache=True)
def _observe(
    y: np.ndarray,
    residual: np.ndarray,
    alpha: float,
    ready: bool,
    exploring: bool,
    fitting: bool,
    F: np.ndarray,
    ints: np.ndarray,
    c: np.ndarray,
) -> tuple[bool, bool, bool]:
    """ChangeDetector.observe: (skip, change, reset) for one increment, updating its powers."""
    inv = 1.0 / alpha**2
    rate = c[C_RATE]
    predicted = y - residual
    power = _dot(residual[:3], residual[:3]) + inv * _dot(residual[3:], residual[3:])
    signal = _dot(y[:3], y[:3]) + inv * _dot(y[3:], y[3:])
    expected = _dot(predicted[:3], predicted[:3]) + inv * _dot(predicted[3:], predicted[3:])
    change = False
    if ready and power > GATE**2 * (expected + F[F_NOISE_POWER]):
        ints[I_GATED] += 1
        change = ints[I_GATED] == 1 and not exploring
        if ints[I_GATED] <= c[C_FLUSH]:
            return True, change, False
    else:
        ints[I_GATED] = 0
    F[F_RES_POWER] += rate * (power - F[F_RES_POWER])
    F[F_SIG_POWER] += rate * (signal - F[F_SIG_POWER])
    if not ready or exploring:
        if fitting:
            F[F_NOISE_POWER] += rate * (F[F_RES_POWER] - F[F_NOISE_POWER])
        return False, change, False
    misfit = F[F_RES_POWER] / max(F[F_SIG_POWER], 1e-300)
    if misfit < 0.5 * c[C_THRESHOLD]:
        F[F_NOISE_POWER] += 0.02 * rate * (F[F_RES_POWER] - F[F_NOISE_POWER])
    elif misfit > c[C_THRESHOLD] and F[F_RES_POWER] > NOISE_FACTOR * F[F_NOISE_POWER]:
        return False, True, True
    return False, change, False


@njit(cache=True)
def _estimate(
    R: np.ndarray,
    p: np.ndarray,
    reading: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    mats: np.ndarray,
    poses: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    sums: np.ndarray,
    c: np.ndarray,
) -> None:
    """RecursiveLeastSquares.update (its filters, increments, change detector and RLS step)."""
    ints[I_RLS_TICK] += 1
    R_ref, p_ref = _pose(poses, P_RLS_REF)
    now = _small_motion(R, p, R_ref, p_ref)
    vecs[V_POSE_NOW] = now
    sensed = _average(rings[R_RLS_SENSOR], meta, R_RLS_SENSOR, sums[S_RLS_SENSOR], now)
    filtered = _average(rings[R_RLS_POSE], meta, R_RLS_POSE, sums[S_RLS_POSE], sensed)
    vecs[V_POSE_FILTERED] = filtered
    _push(rings[R_RLS_READINGS], meta, R_RLS_READINGS, reading)
    wrench = _average(rings[R_RLS_WRENCH], meta, R_RLS_WRENCH, sums[S_RLS_WRENCH], reading)
    _push_pair(rings[R_RLS_HISTORY], meta, R_RLS_HISTORY, filtered, wrench)
    lag = int(c[C_RLS_LAG])
    if meta[R_RLS_HISTORY, 1] <= lag:
        return
    old = _at(rings[R_RLS_HISTORY], meta, R_RLS_HISTORY, 0)
    scale = vecs[V_SCALE]
    x = scale * _increment(filtered, old[:6])
    y = -(wrench - old[6:])
    if _dot(x, x) < 1e-6:  # no information in this increment
        return
    P, theta = mats[M_P], mats[M_THETA]
    residual = y - _matvec(theta.T, x)
    updates = ints[I_UPDATES]
    alpha = _alpha_of(mats[M_K]) if updates else c[C_RLS_ALPHA]
    if not (math.isfinite(alpha) and alpha > 0.0):
        alpha = c[C_RLS_ALPHA]
    explore_until = ints[I_EXPLORE_UNTIL]
    skip, change, reset = _observe(
        y,
        residual,
        alpha,
        updates >= c[C_WARMUP],
        updates < explore_until,
        updates > explore_until - int(c[C_SETTLE]) // 2,
        F,
        ints,
        c,
    )
    if reset:
        P[:, :] = c[C_P0] * np.eye(6)
    if change:
        ints[I_EXPLORE_UNTIL] = updates + int(c[C_SETTLE])
        ints[I_FLUSH_UNTIL] = updates + int(c[C_FLUSH])
        ints[I_CHANGES] += 1
    if skip:
        return
    if updates == ints[I_FLUSH_UNTIL]:
        P[:, :] = c[C_P0] * np.eye(6)
    kernels.rls_update(P, theta, x, residual, c[C_FORGETTING], c[C_P0])
    F[F_RESIDUAL] += 0.01 * (_dot(residual, residual) - F[F_RESIDUAL])
    ints[I_UPDATES] = updates + 1
    mats[M_K] = theta.T * scale


@njit(cache=True)
def _alpha(K: np.ndarray, wrench: np.ndarray, F: np.ndarray, c: np.ndarray) -> float:
    """SafeManipulator._alpha: α̂ of the estimate, rate-limited downwards in the paper's metric."""
    target = _alpha_of(K)
    last = F[F_ALPHA]
    if not (math.isfinite(target) and target > 0.0):
        return last
    if target < last and c[C_PAPER_METRIC] > 0.0:
        allowed = max(c[C_W_LIM], _wrench_norm(wrench, last))
        f2 = _dot(wrench[:3], wrench[:3])
        m = math.sqrt(_dot(wrench[3:], wrench[3:]))
        room = allowed**2 - f2
        fit = m / math.sqrt(room) if room > 0.0 else np.inf
        target = max(target, min(fit, last * (1.0 - c[C_ALPHA_RATE])))
    F[F_ALPHA] = target
    return target


@njit(cache=True)
def _excitation(
    room: float,
    ready: bool,
    exploring: bool,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    mats: np.ndarray,
    c: np.ndarray,
) -> np.ndarray:
    """RecursiveLeastSquares.excitation_twist: the multisine, scaled by margin and uncertainty."""
    if c[C_EXC_KIND] == 0.0:
        return np.zeros(6)
    theta = mats[M_THETA]
    size = math.sqrt(np.sum(theta * theta))
    if ready and not exploring:
        spread = math.sqrt(F[F_RESIDUAL] * np.trace(mats[M_P]))
        uncertainty = 1.0 if size <= 1e-12 else spread / size
    else:
        uncertainty = 1.0
    margin = min(1.0, max(0.0, room / (0.2 * c[C_W_MAX])))
    scale = margin * min(1.0, max(c[C_EXC_FLOOR], uncertainty / 0.1))
    F[F_EXC_LEVEL] += c[C_EXC_RATE] * (scale - F[F_EXC_LEVEL])
    t = ints[I_RLS_TICK] * c[C_DT]
    omega = vecs[V_OMEGA]
    return scale * (vecs[V_DISPLACEMENT] * omega * np.cos(omega * t))


@njit(cache=True)
def _move_on_blind(
    R: np.ndarray,
    p: np.ndarray,
    F: np.ndarray,
    poses: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    c: np.ndarray,
) -> None:
    """The wrench bound and the monitor on a tick without a usable reading
    (``WrenchBound.update`` and ``AssumptionMonitor.update`` with ``None``): the bound
    propagated along the motion, the monitor's path extended; nothing else moves."""
    motion, motion_m = _motions(R, p, poses)
    F[F_VALUE] = _propagated(F, motion, c)
    F[F_FRESH] = np.inf
    F[F_BOUND_SEEN] = F[F_VALUE]
    F[F_PATH] += _motion_norm(motion_m, c[C_LENGTH])
    _record_pose(R, p, F[F_PATH], poses, rings, meta)


@njit(cache=True)
def _motions(R: np.ndarray, p: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The motion since the pose the bound last saw, and since the monitor's (the same pose,
    in the steady state: one relative motion for both then)."""
    R_b, p_b = _pose(poses, P_BOUND)
    motion = _small_motion(R, p, R_b, p_b)
    if _same_pose(poses, P_MONITOR, P_BOUND):
        return motion, motion
    return motion, _relative(R, p, poses, P_MONITOR)


@njit(cache=True)
def _propagated(F: np.ndarray, motion: np.ndarray, c: np.ndarray) -> float:
    """The bound carried along ``motion`` and the environment's own motion over a tick."""
    return F[F_VALUE] + c[C_KBAR] * (_motion_norm(motion, c[C_LENGTH]) + c[C_ENV_SPEED] * c[C_DT])


@njit(cache=True)
def _record_pose(
    R: np.ndarray, p: np.ndarray, path: float, poses: np.ndarray, rings: Rings, meta: np.ndarray
) -> None:
    """This tick's pose as the bound and the monitor keep it, and the monitor's path sample."""
    _push_pair(rings[R_BOUND_POSES], meta, R_BOUND_POSES, R.ravel(), p)
    _set_pose(poses, P_BOUND, R, p)
    _set_pose(poses, P_MONITOR, R, p)
    _push_scalar(rings[R_SAMPLES], meta, R_SAMPLES, path)


@njit(cache=True)
def measure(
    q: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    wrench: np.ndarray,
    K_lag: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    mats: np.ndarray,
    poses: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    sums: np.ndarray,
    c: np.ndarray,
    out: np.ndarray,
    flags: np.ndarray,
) -> tuple[int, float]:
    """The tick's measurements, up to and with the estimator's update — or
    ``ADVANCE_READABLE`` with nothing changed (the tick belongs to the readable path), or
    ``ADVANCE_BAD_READING`` / ``ADVANCE_SPIKE`` with only the bound and the monitor moved on
    (the tick holds still).

    The measurement checks, the spike guard, the wrench bound and the assumption monitor, the
    energy, the lag compensation (with ``K_lag``, the K̂ the controller saw before this tick's
    update), the guard's motion budget and the trail, then the RLS update. Once an assumption
    has failed (``I_FAILED``: the controller holds for good) only the bound — distrusted: the
    fresh one —, the monitor's path, the energy and the lag compensation move on, and a bound
    above the planning limit (the way out) is the readable path's.

    Args:
        q, R, p: joint angles (n,), the tool's rotation (3, 3) and position (3,) at q.
        wrench: the reading (6,).
        K_lag: K̂ before the update (6, 6).
        F, ints, vecs, mats, poses, rings, meta, sums: the state (:class:`FusedState`).
        c: the constants (``C_*``).
        out: (5, 6) rows written: 0 w_plan, 2 the twist limit.
        flags: (4,) written: ``G_TRAIL``, ``G_STALE``.

    Returns:
        (code, the motion budget [m]).
    """
    n = q.shape[0]
    R = np.ascontiguousarray(R)  # Pinocchio's is column-major
    # --- Checks that send the tick to the readable path, before anything changes.
    for i in range(n):
        if not abs(q[i]) <= c[C_MAX_ANGLE]:
            return ADVANCE_READABLE, 0.0
    bad = ADVANCE_OK
    for i in range(6):
        if not abs(wrench[i]) <= c[C_RANGE]:
            bad = ADVANCE_BAD_READING
    if bad == ADVANCE_OK and _spike(wrench, F, ints, vecs, c):
        bad = ADVANCE_SPIKE
        ints[I_REJECTED] += 1
    if bad != ADVANCE_OK:  # SafeManipulator._measure without a reading, then its hold
        _move_on_blind(R, p, F, poses, rings, meta, c)
        F[F_READING_NORM] = np.nan
        return bad, 0.0
    failed = ints[I_FAILED] == 1
    stale = ints[I_HAS_READING] == 1
    for i in range(6):
        if wrench[i] != vecs[V_LAST_READING, i]:
            stale = False
    length = c[C_LENGTH]
    kbar = c[C_KBAR]
    reading_norm = _wrench_norm(wrench, length)
    # The bound, the monitor and the energy each move on from the last pose they saw — the
    # same pose, in the steady state: one relative motion for the three then.
    motion, motion_m = _motions(R, p, poses)
    motion_e = motion if _same_pose(poses, P_ENERGY, P_BOUND) else _relative(R, p, poses, P_ENERGY)
    propagated = _propagated(F, motion, c)
    fresh = np.inf
    unseen = F[F_UNSEEN]
    if not stale:
        unseen = _unseen(R, p, rings, meta, c)
        age = c[C_DELAY] + 0.5 * (c[C_WINDOW] - 1.0)
        fresh = reading_norm + c[C_NOISE] + kbar * (unseen + c[C_ENV_SPEED] * age * c[C_DT])
    value = min(fresh, propagated)
    seen = value
    if failed:
        value = fresh  # WrenchBound.distrust
        if value > c[C_W_LIM]:  # the way out (retrace): the readable path
            return ADVANCE_READABLE, 0.0
    path = F[F_PATH] + _motion_norm(motion_m, length)
    if not stale and not failed and _monitor_fails(wrench, path, rings, meta, c):
        return ADVANCE_READABLE, 0.0
    pending = 0.0
    if c[C_LATENCY] > 0.0:
        for i in range(meta[R_PENDING, 1]):
            pending += _at(rings[R_PENDING], meta, R_PENDING, i)[0]
    horizon = c[C_ENV_SPEED] * (c[C_LATENCY] + 1.0) * c[C_DT]
    budget = (c[C_W_MAX] - value - kbar * (pending + horizon)) / kbar
    if budget < 0.0 and not failed:  # the way out (retrace): the readable path
        return ADVANCE_READABLE, 0.0

    # --- Commit: the spike guard, the bound, the monitor, the energy, the lag compensation.
    F[F_READING_NORM] = reading_norm
    F[F_BOUND_SEEN] = seen
    ints[I_REJECTED] = 0
    vecs[V_LAST_WRENCH] = wrench
    F[F_FRESH] = fresh
    F[F_UNSEEN] = unseen
    F[F_VALUE] = value
    F[F_PATH] = path
    _record_pose(R, p, path, poses, rings, meta)
    if not stale and not failed:
        window = int(c[C_WINDOW])
        mean = 0.0
        for j in range(window):
            mean += _at(rings[R_SAMPLES], meta, R_SAMPLES, j)[0]
        _push(rings[R_READINGS], meta, R_READINGS, wrench)
        _push_scalar(rings[R_MEAN_PATH], meta, R_MEAN_PATH, mean / window)
    vecs[V_LAST_READING] = wrench
    ints[I_HAS_READING] = 1
    F[F_ENERGY] -= 0.5 * _dot(vecs[V_ENERGY_WRENCH] + wrench, motion_e)
    _set_pose(poses, P_ENERGY, R, p)
    vecs[V_ENERGY_WRENCH] = wrench
    w_plan = wrench.copy()
    if c[C_LAG_ACTIVE] > 0.0:
        R_l, p_l = _pose(poses, P_LAG_REF)
        now = _small_motion(R, p, R_l, p_l)
        sensed = _average(rings[R_LAG_SENSOR], meta, R_LAG_SENSOR, sums[S_LAG_SENSOR], now)
        lagged = _average(rings[R_LAG_POSE], meta, R_LAG_POSE, sums[S_LAG_POSE], sensed)
        vecs[V_LEAD] = _increment(now, lagged)
        smooth = _average(rings[R_LAG_WRENCH], meta, R_LAG_WRENCH, sums[S_LAG_WRENCH], wrench)
        w_plan = smooth - _matvec(K_lag, vecs[V_LEAD])

    # --- The guard's motion budget, and the trail of poses within the planning limit.
    per_axis = max(budget, 0.0) * c[C_SHARE] / (math.sqrt(6.0) * c[C_DT])
    twist_limit = out[2]
    for i in range(6):
        twist_limit[i] = per_axis if i < 3 else per_axis / length
    flags[G_TRAIL] = 0
    if value <= c[C_W_LIM] and not failed:
        R_t, p_t = _pose(poses, P_TRAIL)
        if _motion_norm(_small_motion(R, p, R_t, p_t), length) >= c[C_TRAIL_SPACING]:
            _set_pose(poses, P_TRAIL, R, p)
            flags[G_TRAIL] = 1

    flags[G_STALE] = 1 if stale else 0
    out[0] = w_plan
    if c[C_ESTIMATE] > 0.0 and ints[I_LAG_TICK] < 0 and not failed:  # (nor does the lag check)
        _estimate(R, p, wrench, F, ints, vecs, mats, poses, rings, meta, sums, c)
    return ADVANCE_OK, budget


@njit(cache=True)
def plan(
    q: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    J: np.ndarray,
    K: np.ndarray,
    budget: float,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    mats: np.ndarray,
    poses: np.ndarray,
    c: np.ndarray,
    qp: np.ndarray,
    arm: np.ndarray,
    out: np.ndarray,
    flags: np.ndarray,
) -> tuple[Any, ...]:
    """After :func:`measure`: α̂, Algorithm 2's decimation, the excitation, the goal test and the
    tick QP (``build_default_qp``) with the arm's damped least squares.

    Args:
        q, R, p, J: joint angles (n,), the tool's rotation, position and Jacobian (6, n)
            (``LOCAL_WORLD_ALIGNED``).
        K: the K̂ the controller sees this tick (6, 6).
        budget: from :func:`measure`.
        F, ints, vecs, mats, poses: the state; c: the constants; qp:
            :data:`~safe_manip.kernels.PARAMS` but the α-dependent entries; arm: rows q_lower,
            q_upper, v_max, S (4, n).
        out: (5, 6) rows read: 0 w_plan, 2 the twist limit; written: 1 the pose error,
            3 the excitation.
        flags: written: ``G_CLASSIFY``, ``G_EXPLORING``.

    Returns:
        (code ``ADVANCE_OK`` or ``ADVANCE_GOAL``, budget, α̂, task error, limit value, k, flat):
        ``flat`` holds the damped inverse of S J and the tick QP (:func:`qp_views`) and, with
        DAQP, its scaled rows, k of them (:func:`daqp_views`); empty with ``ADVANCE_GOAL``.
        One array rather than fourteen: each array handed back to Python costs ~0.3 µs.
    """
    R = np.ascontiguousarray(R)
    length = c[C_LENGTH]
    w_plan = out[0]
    twist_limit = out[2]
    alpha = _alpha(K, w_plan, F, c)
    ints[I_TICKS] += 1
    updates = ints[I_UPDATES]
    explore_until = ints[I_EXPLORE_UNTIL]
    ready = updates >= c[C_WARMUP]
    exploring = updates < explore_until
    converged = updates >= explore_until - int(c[C_SETTLE]) // 2
    excited = c[C_EXC_KIND] == 0.0 or F[F_EXC_LEVEL] >= 0.5 * c[C_EXC_FLOOR]
    settled = ready and converged and excited
    flags[G_CLASSIFY] = 1 if (ints[I_TICKS] % int(c[C_CLASSIFY_EVERY]) == 0 and settled) else 0
    flags[G_EXPLORING] = 1 if exploring else 0
    metric_length = alpha if c[C_PAPER_METRIC] > 0.0 else length
    room = c[C_W_LIM] - _wrench_norm(w_plan, metric_length)
    R_g, p_g = _pose(poses, P_GOAL)
    error = _small_motion(R_g, p_g, R, p)
    task = 0.0
    for i in range(6):
        weight = 1.0 if i < 3 else alpha
        task += (weight * error[i]) ** 2
    task_error = math.sqrt(task)
    excitation = _excitation(room, ready, exploring, F, ints, vecs, mats, c)
    out[1] = error
    out[3] = excitation
    if task_error < c[C_GOAL_TOL]:
        return ADVANCE_GOAL, budget, alpha, task_error, 0.0, 0, np.zeros(0)

    # --- The tick QP (build_default_qp), with the arm's damped least squares.
    row_scale = arm[3, :6]
    J_s = np.empty_like(J)
    for i in range(6):
        J_s[i] = row_scale[i] * J[i]
    inverse = kernels.damped_inverse(J_s, c[C_DAMP_THRESHOLD], c[C_MAX_DAMPING])
    qp_alpha = alpha if math.isfinite(alpha) and alpha > 0.0 else DEFAULT_ALPHA
    params = qp.copy()
    params[3] = c[C_EXPLORE_SPEED] if exploring else 1.0
    params[9] = qp_alpha if c[C_PAPER_METRIC] > 0.0 else length
    P, q_cost, A, lower, upper, lb, ub, limit_value = kernels.assemble(
        error,
        w_plan,
        K,
        kernels.psd_part(K),
        qp_alpha,
        twist_limit,
        excitation,
        params,
        inverse * row_scale,
        q,
        arm[0],
        arm[1],
        arm[2],
    )
    n, m = q.shape[0], A.shape[0]
    k = 0
    if c[C_DAQP] > 0.0:  # DaqpWorkspace's arrays
        P_y, q_y, rows, up, low, d = kernels.scaled_rows(
            P, q_cost, A, lower, upper, lb, ub, qp_alpha
        )
        k = rows.shape[0]
    flat = np.empty(_flat_size(n, m, k, c[C_DAQP] > 0.0))
    at = _put(flat, 0, np.ascontiguousarray(inverse).ravel())
    at = _put(flat, at, P.ravel())
    at = _put(flat, at, A.ravel())
    for vector in (q_cost, lower, upper, lb, ub):
        at = _put(flat, at, vector)
    if c[C_DAQP] > 0.0:
        at = _put(flat, at, P_y.ravel())
        at = _put(flat, at, rows.ravel())
        for vector in (q_y, up, low, d):
            at = _put(flat, at, vector)
    return ADVANCE_OK, budget, alpha, task_error, limit_value, k, flat


@njit(cache=True)
def _put(flat: np.ndarray, at: int, values: np.ndarray) -> int:
    for i in range(values.shape[0]):  # (a loop: numba's slice assignment costs ~0.1 µs a call)
        flat[at + i] = values[i]
    return at + values.shape[0]


@njit(cache=True)
def _flat_size(n: int, m: int, k: int, daqp: bool) -> int:
    size = 6 * n + 49 + 7 * m + 7 + 2 * m + 14
    return size + (49 + 7 * k + 7 + 2 * (7 + k) + 7 if daqp else 0)


@njit(cache=True)
def qp_views(flat: np.ndarray, n: int, m: int) -> tuple[Any, ...]:
    """The damped inverse of S J and the tick QP in :func:`plan`'s flat array: (inverse (n, 6),
    P (7, 7), A (m, 7), q (7,), lower (m,), upper (m,), lb (7,), ub (7,))."""
    at = 0
    inverse = flat[at : at + 6 * n].reshape(n, 6)
    at += 6 * n
    P = flat[at : at + 49].reshape(7, 7)
    at += 49
    A = flat[at : at + 7 * m].reshape(m, 7)
    at += 7 * m
    q_cost = flat[at : at + 7]
    at += 7
    lower = flat[at : at + m]
    at += m
    upper = flat[at : at + m]
    at += m
    return inverse, P, A, q_cost, lower, upper, flat[at : at + 7], flat[at + 7 : at + 14]


@njit(cache=True)
def daqp_views(flat: np.ndarray, n: int, m: int, k: int) -> tuple[np.ndarray, ...]:
    """DAQP's arrays in :func:`plan`'s flat array: (P_y, q_y, rows (k, 7), upper, lower, d)."""
    at = 6 * n + 49 + 7 * m + 7 + 2 * m + 14
    P_y = flat[at : at + 49].reshape(7, 7)
    at += 49
    rows = flat[at : at + 7 * k].reshape(k, 7)
    at += 7 * k
    q_y = flat[at : at + 7]
    at += 7
    up = flat[at : at + 7 + k]
    at += 7 + k
    low = flat[at : at + 7 + k]
    return P_y, q_y, rows, up, low, flat[at + 7 + k : at + 14 + k]


@njit(cache=True)
def advance(
    q: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    J: np.ndarray,
    wrench: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    mats: np.ndarray,
    poses: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    sums: np.ndarray,
    c: np.ndarray,
    qp: np.ndarray,
    arm: np.ndarray,
    out: np.ndarray,
    flags: np.ndarray,
    seen: np.ndarray,
    mapped: bool,
) -> tuple[Any, ...]:
    """:func:`measure` then :func:`plan` in one call: :func:`plan`'s answer and the K̂ planned
    with, or ``ADVANCE_READABLE`` with nothing changed.

    The K̂ is the estimator's own, or with ``mapped`` the one the controller sees through
    pass-through wrappers (:meth:`FusedTick._see_through`): ``seen[0]`` before this tick's
    update (what the lag compensation undoes), and after it seen[1] K̂ seen[2] + seen[3] (what
    the plan and the answer's checks use), written into ``seen[0]``.
    """
    # One call site of measure() and of plan() each: the kernel inlines its callees, and with
    # two (a branch for each case) the DAQP tick's kernel took ~4 µs longer (measured).
    K_lag = seen[0].copy() if mapped else mats[M_K].copy()
    code, budget = measure(
        q, R, p, wrench, K_lag, F, ints, vecs, mats, poses, rings, meta, sums, c, out, flags
    )
    if code != ADVANCE_OK:
        return code, 0.0, 0.0, 0.0, 0.0, 0, np.zeros(0), mats[M_K]
    if mapped:
        K = seen[1] @ mats[M_K] @ seen[2] + seen[3]
        seen[0] = K
    else:
        K = mats[M_K]
    code, budget, alpha, task_error, limit_value, k, flat = plan(
        q, R, p, J, K, budget, F, ints, vecs, mats, poses, c, qp, arm, out, flags
    )
    return code, budget, alpha, task_error, limit_value, k, flat, K


# ---------------------------------------------------------------------------- finish

# Solve outcomes, as finish() codes them (SolveStatus).
S_OPTIMAL, S_SHRUNK, S_FAILED = 0, 1, 2
# Why finish() changed the answer (``notes``): 1 violated rows, 2 more slack than standing still.
N_WHY, N_VIOLATION, N_EXCESS, N_SOLVE_SCALE, N_BUDGET_SCALE, N_PLAN_SCALE = range(6)
# Status codes finish() returns.
T_NORMAL, T_EXPLORING, T_LIMIT, T_RECOVERING, T_SOLVER_FAILURE, T_NON_FINITE = range(6)


@njit(cache=True)
def _budget_scale(twist: np.ndarray, budget: float, c: np.ndarray) -> float:
    """WrenchBound.scale: the largest t in [0, 1] with ‖D (t ξ)‖ dt within the budget."""
    length = _motion_norm(twist, c[C_LENGTH]) * c[C_DT]
    if budget <= 0.0:
        return 0.0 if length > 0.0 else 1.0
    share = budget * c[C_SHARE]
    return 1.0 if length <= share else share / length


@njit(cache=True)
def _command(
    q: np.ndarray,
    J: np.ndarray,
    inverse: np.ndarray,
    twist: np.ndarray,
    budget: float,
    arm: np.ndarray,
    c: np.ndarray,
    qdot: np.ndarray,
) -> tuple[np.ndarray, float]:
    """SafeManipulator._command: q̇ (written) for ``twist`` (Arm.twist_to_qdot with the damped
    ``inverse`` of S J), then both scaled into the budget on the twist the joints achieve.
    Returns (the achieved twist, the budget's scale)."""
    n = q.shape[0]
    scaled = arm[3, :6] * twist
    magnitude = np.max(np.abs(scaled))
    qdot[:] = 0.0
    if magnitude > 0.0:
        direction = _matvec(inverse, scaled / magnitude)
        room = kernels.joint_room(
            q, direction, magnitude, c[C_DT], np.zeros(n), arm[0], arm[1], arm[2], 1e-12
        )
        qdot[:] = room * direction
    achieved = _matvec(J, qdot)
    budget_scale = _budget_scale(achieved, budget, c)
    if budget_scale < 1.0:
        qdot *= budget_scale
        achieved = budget_scale * achieved
    return achieved, budget_scale


@njit(cache=True)
def _move(
    q: np.ndarray,
    J: np.ndarray,
    twist: np.ndarray,
    budget: float,
    rings: Rings,
    meta: np.ndarray,
    c: np.ndarray,
    arm: np.ndarray,
    out: np.ndarray,
    qdot: np.ndarray,
) -> None:
    """SafeManipulator._move: ``twist`` (a probe's, the warm-up's or the lag check's, already
    in the budget) commanded through the arm's damped least squares, the achieved twist
    re-scaled into the budget and committed (WrenchBound.commit). Writes q̇ and ``out[0]``
    (the achieved twist)."""
    row_scale = arm[3, :6]
    J_s = np.empty_like(J)
    for i in range(6):
        J_s[i] = row_scale[i] * J[i]
    inverse = kernels.damped_inverse(J_s, c[C_DAMP_THRESHOLD], c[C_MAX_DAMPING])
    achieved, _ = _command(q, J, inverse, twist, budget, arm, c, qdot)
    if c[C_LATENCY] > 0.0:
        moved = _motion_norm(achieved, c[C_LENGTH]) * c[C_DT]
        _push_scalar(rings[R_PENDING], meta, R_PENDING, moved)
    out[0] = achieved


@njit(cache=True)
def warm_up(
    q: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    J: np.ndarray,
    reading: np.ndarray,
    budget: float,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    mats: np.ndarray,
    poses: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    c: np.ndarray,
    arm: np.ndarray,
    out: np.ndarray,
    qdot: np.ndarray,
) -> float:
    """After :func:`measure`, while the estimate is not ready: the warm-up's motion
    (RecursiveLeastSquares.probe_twist after its update: WarmupPolicy.twist, excite in place
    scaled by the margin to the limit *now*, with a return towards the start pose), scaled into
    the budget and commanded (SafeManipulator._move).

    Writes q̇ and ``out[0]`` (the achieved twist); returns the task error with the last α̂.
    """
    length = c[C_LENGTH]
    peak = _wrench_norm(reading, length)
    lag = int(c[C_RLS_LAG])
    if c[C_WARM_DELAY] > 0.0 and meta[R_RLS_READINGS, 1] > lag:
        earlier = _at(rings[R_RLS_READINGS], meta, R_RLS_READINGS, 0)
        ahead = reading + (reading - earlier) * (c[C_WARM_DELAY] / lag)
        peak = max(peak, _wrench_norm(ahead, length))
    gap = c[C_W_LIM] - peak
    twist = _excitation(gap, False, False, F, ints, vecs, mats, c)
    lost = 1.0 - min(1.0, max(0.0, gap / (0.2 * c[C_W_MAX])))
    twist = twist - (lost * WARMUP_RETURN_RATE) * vecs[V_POSE_NOW]
    twist = twist * _budget_scale(twist, budget, c)
    _move(q, J, twist, budget, rings, meta, c, arm, out, qdot)
    return _task_error(R, p, poses, F[F_ALPHA])


@njit(cache=True)
def _task_error(R: np.ndarray, p: np.ndarray, poses: np.ndarray, alpha: float) -> float:
    """SafeManipulator.task_error: ‖W ζ_d‖ [m], the α-weighted pose error to the goal."""
    R_g, p_g = _pose(poses, P_GOAL)
    error = _small_motion(R_g, p_g, np.ascontiguousarray(R), p)
    task = 0.0
    for i in range(6):
        weight = 1.0 if i < 3 else alpha
        task += (weight * error[i]) ** 2
    return math.sqrt(task)


@njit(cache=True)
def lag_check(
    q: np.ndarray,
    J: np.ndarray,
    reading: np.ndarray,
    budget: float,
    ints: np.ndarray,
    vecs: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    c: np.ndarray,
    arm: np.ndarray,
    out: np.ndarray,
    qdot: np.ndarray,
) -> None:
    """After :func:`measure`, a tick of the start-up lag check (LagCheck.twist, then
    SafeManipulator._move) — not its verdict's tick (``C_LAG_HOLD``) nor the tick it ends on,
    which run readable: the step out, the hold, the step back, the settling, with the readings
    of the two windows summed. Writes q̇ and ``out[0]`` (the achieved twist)."""
    k = ints[I_LAG_TICK]
    ints[I_LAG_TICK] = k + 1
    if c[C_LAG_FIRST_LOW] <= k < c[C_LAG_FIRST_HIGH]:
        vecs[V_LAG_FIRST] += reading
        ints[I_LAG_COUNT_FIRST] += 1
    if c[C_LAG_SECOND_LOW] <= k < c[C_LAG_SECOND_HIGH]:
        vecs[V_LAG_SECOND] += reading
        ints[I_LAG_COUNT_SECOND] += 1
    twist = np.zeros(6)
    if k < c[C_LAG_MOVE]:
        twist[:] = vecs[V_LAG_VELOCITY]
    elif c[C_LAG_HOLD] < k <= c[C_LAG_HOLD] + c[C_LAG_MOVE]:
        twist[:] = -vecs[V_LAG_VELOCITY]
    _move(q, J, twist, budget, rings, meta, c, arm, out, qdot)


@njit(cache=True)
def probe(
    q: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    J: np.ndarray,
    reading: np.ndarray,
    budget: float,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    poses: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    sums: np.ndarray,
    c: np.ndarray,
    arm: np.ndarray,
    out: np.ndarray,
    qdot: np.ndarray,
) -> float:
    """After :func:`measure`, a tick of the paper's probe (ProbeEstimator.probe_twist, then
    SafeManipulator._move) — not its first, nor its last, which fits K̂ and runs readable: the
    pose and the reading through the estimator's filters, a leg closed when it has run its
    course (or, outward, when the reading nears the limit), the probe's twist along this axis
    scaled into the budget and commanded. Writes q̇ and ``out[0]`` (the achieved twist); returns
    the task error with the last α̂."""
    R = np.ascontiguousarray(R)  # Pinocchio's is column-major
    R_r, p_r = _pose(poses, P_PROBE_REF)
    now = _small_motion(R, p, R_r, p_r)
    sensed = _average(rings[R_PROBE_SENSOR], meta, R_PROBE_SENSOR, sums[S_PROBE_SENSOR], now)
    motion = _average(rings[R_PROBE_POSE], meta, R_PROBE_POSE, sums[S_PROBE_POSE], sensed)
    near_limit = _wrench_norm(reading, c[C_LENGTH]) > 0.9 * c[C_W_LIM]
    wrench = _average(rings[R_PROBE_WRENCH], meta, R_PROBE_WRENCH, sums[S_PROBE_WRENCH], reading)
    k = ints[I_PROBE_TICK]
    outward = ints[I_PROBE_OUTWARD] == 1
    closes = (outward and (k >= c[C_PROBE_LEG] or (near_limit and k > 0))) or (
        not outward and k >= ints[I_PROBE_OUT_TICKS]
    )
    if closes:
        leg = np.empty(12)
        leg[:6] = _increment(motion, vecs[V_PROBE_MOTION])
        leg[6:] = wrench - vecs[V_PROBE_WRENCH]
        _push(rings[R_PROBE_LEGS], meta, R_PROBE_LEGS, leg)
        vecs[V_PROBE_MOTION] = motion
        vecs[V_PROBE_WRENCH] = wrench
        if outward:
            ints[I_PROBE_OUT_TICKS] = k
            ints[I_PROBE_OUTWARD] = 0
        else:  # back at the start: the next axis (the sixth's return is the readable tick's)
            ints[I_PROBE_OUTWARD] = 1
            ints[I_PROBE_AXIS] += 1
        k = 0
    ints[I_PROBE_TICK] = k + 1
    axis = ints[I_PROBE_AXIS]
    twist = np.zeros(6)
    speed = c[C_PROBE_SPEED] if axis < 3 else c[C_PROBE_TURN]
    twist[axis] = speed if ints[I_PROBE_OUTWARD] == 1 else -speed
    twist = twist * _budget_scale(twist, budget, c)
    _move(q, J, twist, budget, rings, meta, c, arm, out, qdot)
    return _task_error(R, p, poses, F[F_ALPHA])


@njit(cache=True)
def finish(
    raw: bool,
    x: np.ndarray,
    status: int,
    slack: float,
    active: bool,
    flat: np.ndarray,
    limit_value: float,
    gamma: float,
    q: np.ndarray,
    J: np.ndarray,
    arm: np.ndarray,
    c: np.ndarray,
    budget: float,
    exploring: bool,
    K: np.ndarray,
    w_plan: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    out: np.ndarray,
    qdot: np.ndarray,
    notes: np.ndarray,
) -> tuple[int, float]:
    """The solver's answer to the tick's command: checks, q̇, the budget, the status.

    Args:
        raw: ``x`` (7,) is the solver's raw answer (NaN: none) to verify as
            ``planning.solvers._finish`` does; otherwise ``x[:6]``, ``status`` (``S_*``),
            ``slack`` and ``active`` are an already verified outcome.
        flat, limit_value, gamma: the tick QP (:func:`plan`'s flat array, its h(w_e) and γ).
        q, J, arm: the joints, the Jacobian and the arm's rows (q_lower, q_upper, v_max, S).
        c: the constants; budget, exploring: from :func:`advance`; K, w_plan: K̂ and the wrench
            planned on.
        rings, meta: the state (the pending motions, with a latency).
        out: (5, 6) rows written: 0 the achieved twist, 1 the predicted wrench; rows 2 (the
            twist limit) and 4 (the speed bounds) are read.
        qdot: (n,) written: the command.
        notes: (6,) written: why the answer changed (``N_*``).

    Returns:
        (status code ``T_*``, slack).
    """
    notes[:] = 0.0
    n = q.shape[0]
    inverse, _, A, _, lower, upper, lb, ub = qp_views(flat, n, 1 + N_TWIST + n)
    twist = np.zeros(6)
    if raw:
        finite = True
        for i in range(N_VARS):
            if not math.isfinite(x[i]):
                finite = False
        if not finite:
            status = S_FAILED
            slack = max(0.0, 0.0 - gamma * limit_value)
        else:
            violation, row_value, still, scale = kernels.verify(
                A, lower, upper, lb, ub, A[0, :N_TWIST], gamma, limit_value, x, 1e-9
            )
            bound = gamma * limit_value
            required = max(0.0, row_value - bound)
            excess = required - still
            if violation <= FEASIBILITY_TOL and excess <= FEASIBILITY_TOL:
                twist[:] = x[:N_TWIST]
                slack = max(x[N_TWIST], required)
                active = abs(row_value - slack - bound) < 1e-6
                status = S_OPTIMAL
            else:
                twist[:] = scale * x[:N_TWIST]
                slack = max(0.0, _dot(A[0, :N_TWIST], twist) - bound)
                status = S_SHRUNK if scale > 0.0 else S_FAILED
                active = True
                notes[N_WHY] = 1.0 if violation > FEASIBILITY_TOL else 2.0
                notes[N_VIOLATION] = violation
                notes[N_EXCESS] = excess
                notes[N_SOLVE_SCALE] = scale
    else:
        twist[:] = x[:N_TWIST]
    if status == S_FAILED:
        qdot[:] = 0.0
        return T_SOLVER_FAILURE, slack

    # Twist → q̇ (Arm.twist_to_qdot), then scaled into the budget on what the joints achieve.
    dt = c[C_DT]
    achieved, budget_scale = _command(q, J, inverse, twist, budget, arm, c, qdot)
    if budget_scale < 1.0:
        notes[N_BUDGET_SCALE] = budget_scale
    # The joints may not realise ξ exactly (damping, joint limits): re-check.
    plan_scale = 1.0
    finite = True
    for i in range(6):
        if not math.isfinite(achieved[i]):
            finite = False
    if finite:
        check = np.zeros(N_VARS)
        check[:N_TWIST] = achieved
        plan_scale = kernels.verify(
            A, lower, upper, lb, ub, A[0, :N_TWIST], gamma, limit_value, check, 1e-9
        )[3]
    else:
        plan_scale = 0.0
    if plan_scale < 1.0:
        qdot *= plan_scale
        achieved = plan_scale * achieved
        notes[N_PLAN_SCALE] = plan_scale
    for i in range(n):
        if not math.isfinite(qdot[i]):
            finite = False
    if not finite:
        return T_NON_FINITE, slack
    if c[C_LATENCY] > 0.0:  # WrenchBound.commit
        moved = _motion_norm(achieved, c[C_LENGTH]) * dt
        _push_scalar(rings[R_PENDING], meta, R_PENDING, moved)
    out[0] = achieved
    out[1] = w_plan - _matvec(K, achieved) * dt

    tol = c[C_RECOVERY_TOL] * c[C_W_MAX]
    limit = out[2]
    speed = out[4]
    binds = budget_scale < 1.0
    for i in range(6):
        if limit[i] < speed[i] and abs(achieved[i]) >= limit[i] * (1 - 1e-6):
            binds = True
    if limit_value < -tol or slack > tol:
        return T_RECOVERING, slack
    if active or limit_value < tol or binds:
        return T_LIMIT, slack
    return (T_EXPLORING if exploring else T_NORMAL), slack


@njit(cache=True)
def _finish_answer(
    x: np.ndarray,
    flat: np.ndarray,
    limit_value: float,
    gamma: float,
    q: np.ndarray,
    J: np.ndarray,
    arm: np.ndarray,
    c: np.ndarray,
    budget: float,
    flags: np.ndarray,
    K: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    out: np.ndarray,
    qdot: np.ndarray,
    notes: np.ndarray,
) -> tuple[int, float]:
    """:func:`finish` on a C solver's raw answer ``x`` (NaN: none), checked in full, after
    :func:`advance` (``out[5]`` keeps the wrench planned on; ``K`` the K̂ planned with)."""
    return finish(
        True,
        x,
        S_OPTIMAL,
        0.0,
        False,
        flat,
        limit_value,
        gamma,
        q,
        J,
        arm,
        c,
        budget,
        flags[G_EXPLORING] == 1,
        K,
        out[5].copy(),
        rings,
        meta,
        out,
        qdot,
        notes,
    )


@njit(cache=True)
def advance_daqp(
    address: int,
    q: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    J: np.ndarray,
    wrench: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    mats: np.ndarray,
    poses: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    sums: np.ndarray,
    c: np.ndarray,
    qp: np.ndarray,
    arm: np.ndarray,
    out: np.ndarray,
    flags: np.ndarray,
    qdot: np.ndarray,
    notes: np.ndarray,
    solver: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    seen: np.ndarray,
    mapped: bool,
) -> tuple[Any, ...]:
    """The whole tick after the kinematics in one call: :func:`advance` (with ``seen`` and
    ``mapped``), DAQP's C solve
    (:func:`~safe_manip.planning.daqp_native.solve`, its buffers in ``solver``: problem,
    result, x, λ, sense) and :func:`finish`.

    ``out`` rows 5 and 6 keep the wrench planned on and the pose error (``finish`` writes rows
    0 and 1 over them).

    Returns:
        (:func:`advance`'s code, :func:`finish`'s code, budget, α̂, task error, limit value, k,
        flat, slack, DAQP's exit flag, its solve time [s]); with a code other than
        ``ADVANCE_OK`` only the first six mean anything.
    """
    code, budget, alpha, task_error, limit_value, k, flat, K = advance(
        q, R, p, J, wrench, F, ints, vecs, mats, poses, rings, meta, sums, c, qp, arm, out, flags,
        seen, mapped,
    )  # fmt: skip
    out[5] = out[0]
    out[6] = out[1]
    if code != ADVANCE_OK:
        return code, T_NORMAL, budget, alpha, task_error, limit_value, k, flat, 0.0, 0, 0.0
    n = q.shape[0]
    P_y, q_y, rows, up, low, d = daqp_views(flat, n, 1 + N_TWIST + n, k)
    problem, result, x, lam, sense = solver
    flag, seconds = daqp_native.solve(
        address, P_y, q_y, rows, up, low, problem, result, x, lam, sense
    )
    answer = x / d if flag >= 1 else np.full(N_VARS, np.nan)
    status, slack = _finish_answer(
        answer, flat, limit_value, qp[11], q, J, arm, c, budget, flags, K, rings, meta, out,
        qdot, notes,
    )  # fmt: skip
    return code, status, budget, alpha, task_error, limit_value, k, flat, slack, flag, seconds


# The arrays advance_daqp() takes besides the tick's measurements, as one argument.


@structref.register
class _TickArraysType(types.StructRef):
    def preprocess_fields(self, fields: Any) -> tuple[Any, ...]:
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class TickArrays(structref.StructRefProxy):
    """The state, constants, outputs and DAQP buffers :func:`advance_daqp` takes, in one
    argument of :func:`advance_daqp_packed`. numba types every argument of a call from Python
    (~0.15 µs an array: ~3 µs for advance_daqp's twenty), a struct of references ~1 µs. The
    arrays are shared, not copied: :class:`FusedState` writes its arrays in place, never
    replaces them, and so does :class:`FusedTick` its own."""


structref.define_proxy(
    TickArrays,
    _TickArraysType,
    # the state (FusedState.arrays), then the constants, the outputs and DAQP's buffers
    ["F", "ints", "vecs", "mats", "poses", "rings", "meta", "sums"]  # noqa: RUF005
    + ["c", "qp", "arm", "out", "flags", "notes", "solver", "seen"],
)


@njit(cache=True)
def advance_daqp_packed(
    address: int,
    q: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    J: np.ndarray,
    wrench: np.ndarray,
    qdot: np.ndarray,
    mapped: bool,
    t: Any,
) -> tuple[Any, ...]:
    """:func:`advance_daqp` with its other arrays in ``t``, a :class:`TickArrays`."""
    return advance_daqp(
        address, q, R, p, J, wrench, t.F, t.ints, t.vecs, t.mats, t.poses, t.rings, t.meta,
        t.sums, t.c, t.qp, t.arm, t.out, t.flags, qdot, t.notes, t.solver, t.seen, mapped,
    )  # fmt: skip


# OSQP's one-call tick: what advance_osqp() reports (``report``), for the messages and the
# workspace's state — the warm solve's (W_) and the cold retry's (R_) outcome: O_* kind, OSQP's
# status value, its polishing (or the C error code), the verdict S_* and the verification.
(
    O_W_KIND,
    O_W_STATUS,
    O_W_CODE,
    O_W_VERDICT,
    O_W_WHY,
    O_W_VIOLATION,
    O_W_EXCESS,
    O_W_SCALE,
    O_W_ITER,
    O_RETRIED,
    O_R_KIND,
    O_R_STATUS,
    O_R_CODE,
    O_R_ITER,
    O_R_VERDICT,
    O_R_WHY,
    O_R_VIOLATION,
    O_R_EXCESS,
    O_R_SCALE,
    O_POLISHED,  # the workspace's ``polished`` afterwards (−1: unchanged)
    O_SECONDS,  # OSQP's own time, both solves [s]
) = range(21)
N_OSQP_REPORT = 21
# Outcome kinds: the C API failed (the solver is dropped), a status that is not "solved", an
# answer (verified: the verdict).
K_C_ERROR, K_STATUS, K_ANSWER = 0, 1, 2
_SOLVED = np.frombuffer(b"solved", dtype=np.uint8).copy()


@njit(cache=True)
def _is(text: np.ndarray, word: np.ndarray) -> bool:
    """Whether the NUL-terminated bytes ``text`` are ``word`` (OSQP's status strings include
    "unsolved" and "solved inaccurate": only "solved" itself is an answer)."""
    n = word.shape[0]
    if text.shape[0] <= n or text[n] != 0:
        return False
    for j in range(n):  # noqa: SIM110 - a loop numba compiles
        if text[j] != word[j]:
            return False
    return True


@njit(cache=True)
def _osqp_fill(
    P: np.ndarray,
    q_cost: np.ndarray,
    A: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    alpha: float,
    A_dense: np.ndarray,
    low: np.ndarray,
    up: np.ndarray,
    P_rows: np.ndarray,
    P_cols: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``OsqpWorkspace._fill`` (``scaled_qp``, the bounds as identity rows, the patterns'
    order), the same arithmetic: (Px, Ax, q_y, d); ``A_dense``, ``low``, ``up`` written."""
    d = np.ones(N_VARS)
    d[3:N_TWIST] = alpha
    inv = 1.0 / d
    m = A.shape[0]
    for r in range(m):
        for j in range(N_VARS):
            A_dense[r, j] = A[r, j] * inv[j]
        low[r] = lower[r]
        up[r] = upper[r]
    for i in range(N_VARS):
        low[m + i] = lb[i] * d[i]
        up[m + i] = ub[i] * d[i]
    Px = np.empty(P_rows.shape[0])
    for k in range(P_rows.shape[0]):
        i, j = P_rows[k], P_cols[k]
        Px[k] = P[i, j] * (inv[i] * inv[j])
    total = A_dense.shape[0]
    Ax = np.empty(total * N_VARS)
    for j in range(N_VARS):
        for r in range(total):
            Ax[j * total + r] = A_dense[r, j]
    return Px, Ax, q_cost * inv, d


@njit(cache=True)
def _osqp_once(
    solver: tuple[Any, ...],
    Px: np.ndarray,
    Ax: np.ndarray,
    q_y: np.ndarray,
    low: np.ndarray,
    up: np.ndarray,
    d: np.ndarray,
    flat: np.ndarray,
    n: int,
    gamma: float,
    limit_value: float,
) -> tuple[int, int, int, int, float, np.ndarray, int, float, float, float, float]:
    """``OsqpWorkspace._solve`` on the native solver: (kind, status, polishing or error code,
    iterations, seconds, x (NaN: none), verdict ``S_*``, why, violation, excess, scale) — the
    verdict that of ``planning.solvers._finish``."""
    handle, csc, settings, last_Px, bounds, x_buffer, y_buffer, info = solver[:8]
    status, code, iters, seconds = osqp_native.solve_warm(
        handle, csc, settings, Px, last_Px, Ax, q_y, low, up, bounds, x_buffer, y_buffer, info
    )
    x = np.full(N_VARS, np.nan)
    if status == osqp_native.C_ERROR or status == osqp_native.MISFIT:
        return K_C_ERROR, status, code, 0, 0.0, x, S_FAILED, 0.0, 0.0, 0.0, 0.0
    text = info[0].status
    if not _is(text, _SOLVED):
        return K_STATUS, status, code, iters, seconds, x, S_FAILED, 0.0, 0.0, 0.0, 0.0
    x[:] = x_buffer[:N_VARS] / d
    for i in range(N_VARS):
        if not math.isfinite(x[i]):
            return K_ANSWER, status, code, iters, seconds, x, S_FAILED, 0.0, 0.0, 0.0, 0.0
    _, _, A, _, lower, upper, lb, ub = qp_views(flat, n, 1 + N_TWIST + n)
    violation, row_value, still, scale = kernels.verify(
        A, lower, upper, lb, ub, A[0, :N_TWIST], gamma, limit_value, x, 1e-9
    )
    excess = max(0.0, row_value - gamma * limit_value) - still
    if violation <= FEASIBILITY_TOL and excess <= FEASIBILITY_TOL:
        return K_ANSWER, status, code, iters, seconds, x, S_OPTIMAL, 0.0, 0.0, 0.0, 0.0
    why = 1.0 if violation > FEASIBILITY_TOL else 2.0
    verdict = S_SHRUNK if scale > 0.0 else S_FAILED
    return K_ANSWER, status, code, iters, seconds, x, verdict, why, violation, excess, scale


@njit(cache=True)
def advance_osqp(
    q: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    J: np.ndarray,
    wrench: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    vecs: np.ndarray,
    mats: np.ndarray,
    poses: np.ndarray,
    rings: Rings,
    meta: np.ndarray,
    sums: np.ndarray,
    c: np.ndarray,
    qp: np.ndarray,
    arm: np.ndarray,
    out: np.ndarray,
    flags: np.ndarray,
    qdot: np.ndarray,
    notes: np.ndarray,
    solver: tuple[Any, ...],
    fill: tuple[np.ndarray, ...],
    report: np.ndarray,
    seen: np.ndarray,
    mapped: bool,
) -> tuple[Any, ...]:
    """The whole tick after the kinematics in one call with the persistent OSQP workspace on
    its C solver: :func:`advance`, ``OsqpWorkspace.solve`` — the QP filled as ``_fill`` fills
    it, updated and solved warm (:func:`~safe_manip.planning.osqp_native.solve_warm`), and a
    failed or unpolished warm solve retried cold, set up afresh — and :func:`finish`.

    Args:
        solver: the workspace's :class:`~safe_manip.planning.osqp_native.NativeOsqp` arrays
            (handle, csc, settings, last_Px, bounds, x, y, info, and an OSQPInfo buffer that
            keeps the warm solve's info when it is retried).
        fill: the workspace's A (with the identity rows), l, u, and P's pattern (rows, cols).
        report: (``N_OSQP_REPORT``,) written: the ``O_*`` slots.
        seen, mapped: the K̂ seen through pass-through wrappers (:func:`advance`).
        The rest: as :func:`advance_daqp`.

    Returns:
        (:func:`advance`'s code, :func:`finish`'s code, budget, α̂, task error, limit value, k,
        flat, slack); with a code other than ``ADVANCE_OK`` only the first six mean anything.
    """
    code, budget, alpha, task_error, limit_value, k, flat, K = advance(
        q, R, p, J, wrench, F, ints, vecs, mats, poses, rings, meta, sums, c, qp, arm, out, flags,
        seen, mapped,
    )  # fmt: skip
    out[5] = out[0]
    out[6] = out[1]
    if code != ADVANCE_OK:
        return code, T_NORMAL, budget, alpha, task_error, limit_value, k, flat, 0.0
    n = q.shape[0]
    _, P, A, q_cost, lower, upper, lb, ub = qp_views(flat, n, 1 + N_TWIST + n)
    qp_alpha = alpha if math.isfinite(alpha) and alpha > 0.0 else DEFAULT_ALPHA
    A_dense, low, up, P_rows, P_cols = fill
    Px, Ax, q_y, d = _osqp_fill(
        P, q_cost, A, lower, upper, lb, ub, qp_alpha, A_dense, low, up, P_rows, P_cols
    )
    gamma = qp[11]
    handle, info, info_warm = solver[0], solver[7], solver[8]
    report[:] = 0.0
    report[O_POLISHED] = -1.0
    kind, status, error, iters, seconds, x, verdict, why, violation, excess, scale = _osqp_once(
        solver, Px, Ax, q_y, low, up, d, flat, n, gamma, limit_value
    )
    report[O_W_KIND], report[O_W_STATUS], report[O_W_CODE] = kind, status, error
    report[O_W_VERDICT], report[O_W_WHY], report[O_W_VIOLATION] = verdict, why, violation
    report[O_W_EXCESS], report[O_W_SCALE], report[O_W_ITER] = excess, scale, iters
    report[O_SECONDS] = seconds
    polished = True
    if kind == K_ANSWER:
        polished = error == 1
        report[O_POLISHED] = 1.0 if polished else 0.0
    if (verdict == S_FAILED or not polished) and handle[osqp_native.H_SOLVER] != 0:
        info_warm[0] = info[0]
        osqp_native.cleanup(handle)  # OsqpWorkspace._drop: set up afresh, cold
        handle[osqp_native.H_LAST_P] = 0
        kind, status, error, iters, seconds, x, verdict, why, violation, excess, scale = _osqp_once(
            solver, Px, Ax, q_y, low, up, d, flat, n, gamma, limit_value
        )
        report[O_RETRIED] = 1.0
        report[O_R_KIND], report[O_R_STATUS], report[O_R_CODE] = kind, status, error
        report[O_R_VERDICT], report[O_R_WHY], report[O_R_VIOLATION] = verdict, why, violation
        report[O_R_EXCESS], report[O_R_SCALE], report[O_R_ITER] = excess, scale, iters
        report[O_SECONDS] += seconds
        if kind == K_ANSWER:
            report[O_POLISHED] = 1.0 if error == 1 else 0.0
    done, slack = _finish_answer(
        x, flat, limit_value, gamma, q, J, arm, c, budget, flags, K, rings, meta, out, qdot,
        notes,
    )  # fmt: skip
    return code, done, budget, alpha, task_error, limit_value, k, flat, slack


# ---------------------------------------------------------------------------- the Python side


def _unwrap(estimator: Any) -> tuple[list[Any], Any]:
    """(the pass-through wrappers, outermost first; the estimator they wrap).

    A pass-through wrapper (``passes_through = True``, e.g. the campaign's fault injectors)
    has ``inner``, counts its ``updates`` and changes only the K̂ the controller sees
    (``stiffness``): everything else is the inner estimator's own.
    """
    layers = []
    while getattr(type(estimator), "passes_through", False):
        layers.append(estimator)
        estimator = estimator.inner
    return layers, estimator


def _ring_rows(ring: np.ndarray, meta: np.ndarray, r: int) -> np.ndarray:
    """Ring r's entries, oldest first: a (count, width) copy (its rows are the entries)."""
    head, count = meta[r]
    return ring[(head + np.arange(count)) % len(ring)]


def _fill_ring(ring: np.ndarray, meta: np.ndarray, r: int, rows: Any) -> None:
    """Ring r ← ``rows`` (equal-sized arrays, or numbers), oldest first, in one copy: a
    hand-over between the two paths copies every ring, some of them 200 entries long."""
    n = len(rows)
    if n > len(ring):
        raise ValueError("more entries than the ring holds")  # pragma: no cover - a bug
    ring[:] = 0.0
    if n:
        ring[:n] = np.array(list(rows), dtype=float).reshape(n, -1)
    meta[r] = (0, n)


def _pose_row(pose: pin.SE3) -> np.ndarray:
    return np.concatenate([pose.rotation.reshape(9), pose.translation])


def _se3(row: np.ndarray) -> pin.SE3:
    return pin.SE3(row[:9].reshape(3, 3).copy(), row[9:].copy())


class FusedState:
    """The state the fused tick reads and writes, as arrays (the ``F_*``, ``I_*``, ``V_*``,
    ``M_*``, ``P_*``, ``R_*`` and ``S_*`` slots of this module), sized for one controller.

    :meth:`load` copies it from the readable parts, :meth:`store` back into them.
    """

    def __init__(self, manip: SafeManipulator) -> None:
        c = manip.config
        a = manip.assumptions
        est = _unwrap(manip.estimator)[1]
        lag = est._lag if isinstance(est, RecursiveLeastSquares) else 0
        caps = {
            R_BOUND_POSES: (a.window + a.delay, 12),
            R_PENDING: (max(a.latency, 1), 1),
            R_READINGS: (max(CHECK_WINDOWS) + 1, 6),
            R_MEAN_PATH: (max(CHECK_WINDOWS) + 1, 1),
            R_SAMPLES: (a.window + a.delay, 1),
            R_LAG_SENSOR: (c.safety.sensor_filter_window, 6),
            R_LAG_POSE: (c.planning.filter_window, 6),
            R_LAG_WRENCH: (c.planning.filter_window, 6),
            R_RLS_SENSOR: (c.safety.sensor_filter_window, 6),
            R_RLS_POSE: (c.estimator.filter_window, 6),
            R_RLS_WRENCH: (c.estimator.filter_window, 6),
            R_RLS_READINGS: (lag + 1, 6),
            R_RLS_HISTORY: (lag + 1, 12),
            R_PROBE_LEGS: (12, 12),  # two legs (out and back) along each of the six axes
        }
        self.F = np.zeros(N_FLOATS)
        self.ints = np.zeros(N_INTS, dtype=np.int64)
        self.vecs = np.zeros((N_VECS, 6))
        self.mats = np.zeros((3, 6, 6))
        self.poses = np.zeros((N_POSES, 12))
        self.rings = tuple(np.zeros(caps[r]) for r in range(N_RINGS))
        self.meta = np.zeros((N_RINGS, 2), dtype=np.int64)
        self.sums = np.zeros((len(_MA_RINGS), 6))
        self.rls_loaded = False  #: whether the arrays hold an RLS estimator's state
        self.probe_loaded = False  #: whether they hold a running probe's (ProbeEstimator)
        #: (F, ints, vecs, mats, poses, rings, meta, sums), as :func:`measure` takes them (the
        #: arrays are written in place, never replaced)
        self.arrays: _Arrays = (
            self.F, self.ints, self.vecs, self.mats, self.poses, self.rings, self.meta, self.sums
        )  # fmt: skip

    # The readable parts' private state is read and written here, and only here: the two
    # descriptions of one state, kept next to each other (tests/test_fused.py checks the round
    # trip on every shipped problem).

    def load(self, manip: SafeManipulator) -> None:
        """Copy the readable parts' state into the arrays."""
        F, ints, vecs, mats, poses, rings, meta, _ = self.arrays
        bound, monitor, energy, lag = manip.bound, manip.monitor, manip.energy, manip._lag
        est = _unwrap(manip.estimator)[1]
        assert bound._last_pose is not None
        assert monitor._last_pose is not None
        assert energy._last is not None
        F[:] = 0.0
        ints[:] = 0
        vecs[:] = 0.0
        mats[:] = 0.0
        F[F_VALUE], F[F_FRESH], F[F_UNSEEN] = bound.value, bound.fresh, bound.unseen
        F[F_PATH] = monitor._path
        F[F_ENERGY] = energy.energy
        F[F_ALPHA] = manip.alpha
        ints[I_REJECTED] = manip._rejected
        ints[I_TICKS] = manip._ticks
        ints[I_HAS_READING] = manip._last_reading is not None
        vecs[V_LAST_WRENCH] = manip._last_wrench
        if manip._last_reading is not None:
            vecs[V_LAST_READING] = manip._last_reading
        vecs[V_LEAD] = lag._lead
        vecs[V_ENERGY_WRENCH] = energy._last[1]
        mats[M_K] = est._K
        poses[P_BOUND] = _pose_row(bound._last_pose)
        poses[P_MONITOR] = _pose_row(monitor._last_pose)
        poses[P_ENERGY] = _pose_row(energy._last[0])
        poses[P_LAG_REF] = 0.0 if lag._reference is None else _pose_row(lag._reference)
        # The RLS state exists from its first update on (after the lag check).
        self.rls_loaded = isinstance(est, RecursiveLeastSquares) and est._reference is not None
        if self.rls_loaded:
            self._load_rls(est)
        # A probe runs in the arrays from its second tick (its first sets its reference and
        # the start of its first leg) until its last (readable: it fits K̂).
        self.probe_loaded = (
            isinstance(est, ProbeEstimator) and not est.ready and est._start is not None
        )
        if self.probe_loaded:
            self._load_probe(est)
        check = manip.lag_check
        ints[I_LAG_TICK] = -1
        ints[I_FAILED] = monitor.failed is not None  # (a failed lag check is over too)
        if check is not None and not check.done and not ints[I_FAILED]:
            ints[I_LAG_TICK] = check._tick
            ints[I_LAG_COUNT_FIRST], ints[I_LAG_COUNT_SECOND] = check._counts
            vecs[V_LAG_FIRST], vecs[V_LAG_SECOND] = check._sums
            vecs[V_LAG_VELOCITY] = check._velocity
        trail = manip.trail
        last = trail._trail[-1] if trail._trail else trail._start
        assert last is not None
        poses[P_TRAIL] = _pose_row(last)
        poses[P_GOAL] = _pose_row(manip.goal)
        n = len(bound._rotations)
        pose_rows = np.hstack(
            (
                np.reshape(list(bound._rotations), (n, 9)),
                np.reshape(list(bound._translations), (len(bound._translations), 3)),
            )
        )
        _fill_ring(rings[R_BOUND_POSES], meta, R_BOUND_POSES, pose_rows)
        _fill_ring(rings[R_PENDING], meta, R_PENDING, bound._pending)
        _fill_ring(rings[R_READINGS], meta, R_READINGS, monitor._readings)
        _fill_ring(rings[R_MEAN_PATH], meta, R_MEAN_PATH, monitor._mean_path)
        _fill_ring(rings[R_SAMPLES], meta, R_SAMPLES, monitor._samples)
        for s, (r, average) in enumerate(zip(_MA_RINGS[:3], _lag_averages(lag), strict=True)):
            _fill_ring(rings[r], meta, r, average._samples)
            self.sums[s] = average._sum

    def _load_rls(self, est: RecursiveLeastSquares) -> None:
        F, ints, vecs, mats, poses, rings, meta, _ = self.arrays
        assert est._reference is not None
        F[F_RESIDUAL] = est._residual
        d = est.detector
        F[F_RES_POWER], F[F_SIG_POWER], F[F_NOISE_POWER] = (
            d.residual_power,
            d.signal_power,
            d.noise_power,
        )
        F[F_EXC_LEVEL] = est._excitation_level
        ints[I_RLS_TICK] = est._tick
        ints[I_UPDATES] = est._updates
        ints[I_EXPLORE_UNTIL] = est._explore_until
        ints[I_FLUSH_UNTIL] = est._flush_until
        ints[I_GATED] = d.gated
        ints[I_CHANGES] = est.changes
        vecs[V_POSE_NOW] = est._pose_now
        vecs[V_POSE_FILTERED] = est._pose_filtered
        vecs[V_SCALE] = est._scale
        excitation = est._excitation
        if isinstance(excitation, MultiSine):
            vecs[V_DISPLACEMENT] = excitation._displacement
            vecs[V_OMEGA] = excitation._omega
        mats[M_P] = est.filter.P
        mats[M_THETA] = est.filter.theta
        poses[P_RLS_REF] = _pose_row(est._reference)
        rls_rings = zip(_MA_RINGS[3:], _rls_averages(est), strict=True)
        for s, (r, average) in enumerate(rls_rings, start=3):
            _fill_ring(rings[r], meta, r, average._samples)
            self.sums[s] = average._sum
        _fill_ring(rings[R_RLS_READINGS], meta, R_RLS_READINGS, est._readings)
        history = np.reshape(list(est._history), (len(est._history), 12))  # (pose, wrench) pairs
        _fill_ring(rings[R_RLS_HISTORY], meta, R_RLS_HISTORY, history)

    def _load_probe(self, est: ProbeEstimator) -> None:
        ints, vecs, poses, rings, meta = self.ints, self.vecs, self.poses, self.rings, self.meta
        assert est._start is not None
        assert est._reference is not None
        ints[I_PROBE_AXIS] = est._axis
        ints[I_PROBE_OUTWARD] = est._outward
        ints[I_PROBE_TICK] = est._tick
        ints[I_PROBE_OUT_TICKS] = est._out_ticks
        vecs[V_PROBE_MOTION], vecs[V_PROBE_WRENCH] = est._start
        poses[P_PROBE_REF] = _pose_row(est._reference)
        probe_rings = zip(_MA_RINGS[3:], _filter_averages(est._filters), strict=True)
        for s, (r, average) in enumerate(probe_rings, start=3):
            _fill_ring(rings[r], meta, r, average._samples)
            self.sums[s] = average._sum
        legs = [np.concatenate(leg) for leg in zip(est._motions, est._changes, strict=True)]
        _fill_ring(rings[R_PROBE_LEGS], meta, R_PROBE_LEGS, legs)

    def store(self, manip: SafeManipulator) -> None:
        """Copy the arrays back into the readable parts."""
        F, ints, vecs, _, poses, rings, meta, _ = self.arrays
        bound, monitor, energy, lag = manip.bound, manip.monitor, manip.energy, manip._lag
        est = _unwrap(manip.estimator)[1]
        bound.value, bound.fresh, bound.unseen = (
            float(F[F_VALUE]),
            float(F[F_FRESH]),
            float(F[F_UNSEEN]),
        )
        monitor._path = float(F[F_PATH])
        energy.energy = float(F[F_ENERGY])
        manip.alpha = float(F[F_ALPHA])
        manip._rejected = int(ints[I_REJECTED])
        manip._ticks = int(ints[I_TICKS])
        manip._last_wrench = vecs[V_LAST_WRENCH].copy()
        if ints[I_HAS_READING]:
            manip._last_reading = vecs[V_LAST_READING].copy()
        lag._lead = vecs[V_LEAD].copy()
        if self.rls_loaded:
            self._store_rls(est)
        if self.probe_loaded:
            self._store_probe(est)
        check = manip.lag_check
        if check is not None and ints[I_LAG_TICK] >= 0:
            check._tick = int(ints[I_LAG_TICK])
            check._counts = [int(ints[I_LAG_COUNT_FIRST]), int(ints[I_LAG_COUNT_SECOND])]
            check._sums = [vecs[V_LAG_FIRST].copy(), vecs[V_LAG_SECOND].copy()]
        manip._psd_cache = None
        bound._last_pose = _se3(poses[P_BOUND])
        monitor._last_pose = _se3(poses[P_MONITOR])
        energy._last = (_se3(poses[P_ENERGY]), vecs[V_ENERGY_WRENCH].copy())
        rows = _ring_rows(rings[R_BOUND_POSES], meta, R_BOUND_POSES)
        bound._rotations.clear()
        bound._rotations.extend(rows[:, :9])
        bound._translations.clear()
        bound._translations.extend(rows[:, 9:])
        bound._pending.clear()
        bound._pending.extend(_ring_rows(rings[R_PENDING], meta, R_PENDING)[:, 0].tolist())
        monitor._readings.clear()
        monitor._readings.extend(_ring_rows(rings[R_READINGS], meta, R_READINGS))
        monitor._mean_path.clear()
        monitor._mean_path.extend(_ring_rows(rings[R_MEAN_PATH], meta, R_MEAN_PATH)[:, 0].tolist())
        monitor._samples.clear()
        monitor._samples.extend(_ring_rows(rings[R_SAMPLES], meta, R_SAMPLES)[:, 0].tolist())
        for s, (r, average) in enumerate(zip(_MA_RINGS[:3], _lag_averages(lag), strict=True)):
            average._samples.clear()
            average._samples.extend(_ring_rows(rings[r], meta, r))
            average._sum = self.sums[s].copy()

    def _store_rls(self, est: RecursiveLeastSquares) -> None:
        F, ints, vecs, mats, _, rings, meta, _ = self.arrays
        est._residual = float(F[F_RESIDUAL])
        d = est.detector
        d.residual_power = float(F[F_RES_POWER])
        d.signal_power = float(F[F_SIG_POWER])
        d.noise_power = float(F[F_NOISE_POWER])
        est._excitation_level = float(F[F_EXC_LEVEL])
        est._tick = int(ints[I_RLS_TICK])
        est._updates = int(ints[I_UPDATES])
        est._explore_until = int(ints[I_EXPLORE_UNTIL])
        est._flush_until = int(ints[I_FLUSH_UNTIL])
        d.gated = int(ints[I_GATED])
        est.changes = int(ints[I_CHANGES])
        est._pose_now = vecs[V_POSE_NOW].copy()
        est._pose_filtered = vecs[V_POSE_FILTERED].copy()
        est.filter.P = mats[M_P].copy()
        est.filter.theta = mats[M_THETA].copy()
        est._K = mats[M_K].copy()
        rls_rings = zip(_MA_RINGS[3:], _rls_averages(est), strict=True)
        for s, (r, average) in enumerate(rls_rings, start=3):
            average._samples.clear()
            average._samples.extend(_ring_rows(rings[r], meta, r))
            average._sum = self.sums[s].copy()
        est._readings.clear()
        est._readings.extend(_ring_rows(rings[R_RLS_READINGS], meta, R_RLS_READINGS))
        est._history.clear()
        history = _ring_rows(rings[R_RLS_HISTORY], meta, R_RLS_HISTORY)
        est._history.extend(zip(history[:, :6], history[:, 6:], strict=True))

    def _store_probe(self, est: ProbeEstimator) -> None:
        ints, vecs, rings, meta = self.ints, self.vecs, self.rings, self.meta
        est._axis = int(ints[I_PROBE_AXIS])
        est._outward = bool(ints[I_PROBE_OUTWARD])
        est._tick = int(ints[I_PROBE_TICK])
        est._out_ticks = int(ints[I_PROBE_OUT_TICKS])
        est._start = (vecs[V_PROBE_MOTION].copy(), vecs[V_PROBE_WRENCH].copy())
        probe_rings = zip(_MA_RINGS[3:], _filter_averages(est._filters), strict=True)
        for s, (r, average) in enumerate(probe_rings, start=3):
            average._samples.clear()
            average._samples.extend(_ring_rows(rings[r], meta, r))
            average._sum = self.sums[s].copy()
        legs = _ring_rows(rings[R_PROBE_LEGS], meta, R_PROBE_LEGS)
        est._motions = [leg[:6] for leg in legs]
        est._changes = [leg[6:] for leg in legs]


def _constants(manip: SafeManipulator, daqp: bool) -> np.ndarray:
    c = manip.config
    a = manip.assumptions
    est = _unwrap(manip.estimator)[1]
    robot = manip.robot
    values = {
        C_DT: c.dt,
        C_W_MAX: a.w_max,
        C_LENGTH: a.limit_length,
        C_KBAR: a.stiffness_bound,
        C_NOISE: a.noise_bound,
        C_WINDOW: a.window,
        C_DELAY: a.delay,
        C_ENV_SPEED: a.environment_speed,
        C_LATENCY: a.latency,
        C_SHARE: manip.bound.share,
        C_W_LIM: (1.0 - c.planning.safety_margin) * c.safety.w_max,
        C_SPIKE: c.guard.max_wrench_jump,
        C_SPIKE_ARM: SPIKE_MOMENT_ARM,
        C_SPIKE_TICKS: MAX_SPIKE_TICKS,
        C_RANGE: c.guard.sensor_range,
        C_MAX_ANGLE: MAX_JOINT_ANGLE,
        C_PAPER_METRIC: c.planning.metric == "paper",
        C_ALPHA_RATE: ALPHA_RATE,
        C_LAG_ACTIVE: manip._lag._active,
        C_EXPLORE_SPEED: c.estimator.explore_speed,
        C_CLASSIFY_EVERY: manip._classify_every,
        C_EXC_FLOOR: c.excitation.floor,
        C_EXC_RATE: EXCITATION_RATE,
        C_GOAL_TOL: c.planning.goal_tolerance,
        C_TRAIL_SPACING: manip.trail._spacing,
        C_DAMP_THRESHOLD: robot.damping_threshold,
        C_MAX_DAMPING: robot.max_damping,
        C_RECOVERY_TOL: RECOVERY_TOL,
        C_DAQP: daqp,
    }
    check = manip.lag_check
    if check is not None:
        values.update(
            {
                C_LAG_MOVE: check._move,
                C_LAG_SETTLE: check._settle,
                C_LAG_FIRST_LOW: check._first[0],
                C_LAG_FIRST_HIGH: check._first[1],
                C_LAG_SECOND_LOW: check._second[0],
                C_LAG_SECOND_HIGH: check._second[1],
                C_LAG_HOLD: check._hold,
            }
        )
    if isinstance(est, RecursiveLeastSquares):
        values.update(
            {
                C_ESTIMATE: True,
                C_RLS_LAG: est._lag,
                C_WARMUP: est._warmup,
                C_SETTLE: est._settle,
                C_FLUSH: est.detector.flush,
                C_THRESHOLD: est.detector.threshold,
                C_RATE: est.detector.rate,
                C_FORGETTING: est.filter.forgetting,
                C_P0: est.filter.p0,
                C_RLS_ALPHA: est._alpha,
                C_EXC_KIND: est._excitation is not None,
                C_WARM_DELAY: est.warmup.delay,
            }
        )
    else:  # the probe's legs; once it is done, K̂ fixed: no update (C_ESTIMATE 0), no
        # excitation, no warm-up (the zero counters make plan() see it ready, settled, not
        # exploring)
        values[C_PROBE_LEG] = est._leg_ticks
        values[C_PROBE_SPEED], values[C_PROBE_TURN] = est._speeds[0], est._speeds[3]
    params = np.zeros(N_PARAMS)
    for slot, value in values.items():
        params[slot] = float(value)
    return params


_SOLVE_STATUS = {
    SolveStatus.OPTIMAL: S_OPTIMAL,
    SolveStatus.SHRUNK: S_SHRUNK,
    SolveStatus.FAILED: S_FAILED,
}


class FusedTick:
    """The fused tick of one :class:`~safe_manip.SafeManipulator` (see the module docstring).

    :meth:`step` returns the tick's :class:`~safe_manip.StepResult`, or ``None`` when this tick
    belongs to the readable path (the state is then back in the readable parts).
    """

    def __init__(self, manip: SafeManipulator) -> None:
        self.manip = manip
        #: the estimator's pass-through wrappers (outermost first) and the RLS they wrap
        self._layers, self._inner = _unwrap(manip.estimator)
        self._rls = isinstance(self._inner, RecursiveLeastSquares)  # else a probe
        self._planner, self._estimator = manip.planner, manip.estimator
        robot = manip.robot
        self.state = FusedState(manip)
        self.active = False  #: whether the state lives in the arrays (this tick runs fused)
        self._model, self._data, self._frame = robot.model, robot.data, robot.tool_frame_id
        self._n = robot.n_joints
        self._arm = np.zeros((4, max(self._n, 6)))
        self._arm[0, : self._n] = robot.q_lower
        self._arm[1, : self._n] = robot.q_upper
        self._arm[2, : self._n] = robot.v_max
        self._arm[3, :6] = robot._row_scale
        self._arm_rows = self._arm  # (supports() asks for n >= 6)
        c = manip.config
        # assemble()'s settings; plan() sets the speed scale and, for the paper's metric, L = α̂
        self._qp = assemble_params(c, 1.0, c.safety.limit_length)
        self._gamma = float(self._qp[11])  # the barrier rate γ
        self._out = np.zeros((7, 6))  # rows: see plan(), finish() and advance_daqp()
        self._out[4] = manip._speed
        self._flags = np.zeros(4, dtype=np.int64)
        self._notes = np.zeros(6)
        solver = manip.planner.solver  # type: ignore[attr-defined]
        self._solver: TickSolver = solver  # what a tick solved from Python asks
        #: a pass-through solver wrapper (e.g. the campaign's injected failures), if any: the
        #: compiled solve of the solver it wraps runs on the ticks it does not intervene in
        self._wrapper = solver if getattr(type(solver), "passes_through", False) else None
        if self._wrapper is not None:
            solver = self._wrapper.inner
        self._daqp = type(solver) is DaqpWorkspace and not solver.settings and _daqp is not None
        #: DAQP's C buffers when the whole tick is one compiled call (advance_daqp)
        self._native: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None
        self._native = None
        if self._daqp and daqp_native.AVAILABLE:
            b = daqp_native.NativeDaqp(N_VARS, 1 + N_TWIST + self._n)
            self._native = (b.problem, b.result, b.x, b.lam, b.sense)
        self._packed: TickArrays | None = None  # the arrays of advance_daqp_packed
        #: the OSQP workspace whose C solver the one-call tick drives (advance_osqp), if any
        self._osqp: OsqpWorkspace | None = None
        if type(solver) is OsqpWorkspace and solver.is_native:
            self._osqp = solver
        self._osqp_arrays: tuple[Any, ...] = ()  # (its NativeOsqp, the solver and fill tuples)
        self._osqp_report = np.zeros(N_OSQP_REPORT)
        self.constants = _constants(manip, self._daqp)
        self._w_max, self._warmup = self.constants.item(C_W_MAX), self.constants.item(C_WARMUP)
        # Built, and the kernels loaded (or compiled), here rather than at the first tick that
        # calls each, with the robot standing or barely moving: the first struct in a process is
        # typed in ~0.3 s, a kernel loads from numba's disk cache in ~10-100 ms or compiles in
        # seconds.
        #: the K̂ the controller sees through the estimator's wrappers: before the update, and
        #: the map A K̂ B + C after it (advance)
        self._seen = np.zeros((4, 6, 6))
        if self._native is not None:
            own = (self.constants, self._qp, self._arm_rows, self._out, self._flags, self._notes)
            self._packed = TickArrays(*self.state.arrays, *own, self._native, self._seen)
        self._prepare_kernels()

    def _prepare_kernels(self) -> None:
        """Load (or compile) every kernel the ticks call from Python, for the argument types
        they will give it: the fused tick's entry points, and the readable tick's (the first
        tick, and the ones each phase ends on). The kinematics of the robot's neutral
        configuration give Pinocchio's layouts; the other arguments are the arrays the ticks
        pass, or arrays made as the ticks make theirs. Once per configuration and process:
        typing the arguments is most of its cost (~4 ms, once the kernels are loaded), and the
        types depend on which kernels a configuration calls, not on its robot or sizes."""
        key = (
            self._daqp,
            self._native is not None,
            self._osqp is not None,
            self.manip.lag_check is not None,
            self._rls,
            self.constants.item(C_LATENCY) > 0.0,
        )
        if key in _PREPARED:
            return
        model, data = self._model, self._model.createData()  # (the robot's own data untouched)
        q = pin.neutral(model)
        J = pin.computeFrameJacobian(
            model, data, q, self._frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        placement = pin.updateFramePlacement(model, data, self._frame)
        R, p = placement.rotation, placement.translation
        n, rows, s, c = self._n, 1 + N_TWIST + self._n, self.state, self.constants
        F, ints, vecs, mats, poses, rings, meta, sums = s.arrays
        out, flags, arm, qp, notes = self._out, self._flags, self._arm_rows, self._qp, self._notes
        qdot, wrench, K, x = np.zeros(n), np.zeros(6), mats[M_K].copy(), np.zeros(N_VARS)
        budget = 0.0  # (a float a kernel returned)
        flat = np.zeros(1)  # (plan's flat array, made in the kernel)
        robot = self.manip.robot
        calls: list[tuple[Any, tuple[Any, ...]]] = [
            (measure, (q, R, p, wrench, K, *s.arrays, c, out, flags)),
            # the tick the warm-up ends on (and every tick through the estimator's wrappers)
            (plan, (q, R, p, J, K, budget, *s.arrays[:5], c, qp, arm, out, flags)),
            (finish, (self._daqp, x, S_OPTIMAL, 0.0, False, flat, budget, self._gamma, q, J, arm,
                      c, budget, False, K, out[0].copy(), rings, meta, out, qdot, notes)),
            (qp_views, (flat, n, rows)),  # (_LazyTick.problem)
            # the readable tick's robot.twist_to_qdot(tick.q, ..., jacobian=tick.J)
            (kernels.damped_inverse, (robot._row_scale_column * J, robot._damping_threshold,
                                      robot._max_damping)),
            (kernels.joint_room, (q, qdot, 1.0, self.manip.config.dt, robot._no_motion,
                                  robot._q_lower, robot._q_upper, robot._v_max, _LIMIT_MARGIN)),
        ]  # fmt: skip
        args: tuple[Any, ...]
        if self.manip.lag_check is not None:
            args = (q, J, wrench, budget, ints, vecs, rings, meta, c, arm, out, qdot)
            calls.append((lag_check, args))
        if self._rls:
            args = (q, R, p, J, wrench, budget, F, ints, vecs, mats, poses, rings, meta, c, arm)
            calls.append((warm_up, (*args, out, qdot)))
        else:
            args = (q, R, p, J, wrench, budget, F, ints, vecs, poses, rings, meta, sums, c, arm)
            calls.append((probe, (*args, out, qdot)))
        if c[C_LATENCY] > 0.0:  # (_commit_still)
            calls.append((_push, (rings[R_PENDING], meta, R_PENDING, np.zeros(1))))
        if self._daqp:
            calls.append((daqp_views, (flat, n, rows, rows)))
        else:  # the tick solver's own solve: _finish checks its answer
            A, bounds, row = np.zeros((rows, N_VARS)), np.zeros(rows), np.zeros(N_TWIST)
            args = (A, bounds, bounds, x, x, row, self._gamma, budget, x, 1e-9)
            calls.append((kernels.verify, args))
        kinematics = (qdot, R, p, J, wrench)
        if self._native is not None:
            calls.append((advance_daqp_packed, (0, *kinematics, qdot, False, self._packed)))
        elif self._osqp is not None:
            solver, fill = self._osqp_buffers()
            args = (*kinematics, *s.arrays, c, qp, arm, out, flags, qdot, notes, solver, fill)
            calls.append((advance_osqp, (*args, self._osqp_report, self._seen, False)))
            ws, b = self._osqp, self._osqp.native
            assert b is not None
            # OsqpWorkspace._solve_native: P's values in pattern order, A's in Fortran order
            P_x, A_x = np.zeros(len(ws._P_rows)), ws._A_dense.ravel(order="F")
            args = (b.handle, b.csc, b.settings, P_x, b.last_Px, A_x, x, ws._l, ws._u, b.bounds)
            calls.append((osqp_native.solve_warm, (*args, b.x, b.y, b.info)))
        else:
            args = (*kinematics, *s.arrays, c, qp, arm, out, flags, self._seen, False)
            calls.append((advance, args))
        for kernel, arguments in calls:
            kernel.compile(tuple(numba.typeof(a) for a in arguments))
        _PREPARED.add(key)

    @staticmethod
    def supports(manip: SafeManipulator) -> bool:
        """Whether ``manip``'s configuration is the one this module fuses."""
        planner, est, robot = manip.planner, _unwrap(manip.estimator)[1], manip.robot
        return (
            type(planner) is QPPlanner
            and planner.compiled
            and (
                (
                    type(est) is RecursiveLeastSquares
                    and est._projection == "none"
                    and (est._excitation is None or type(est._excitation) is MultiSine)
                )
                or type(est) is ProbeEstimator  # once ready: K̂ fixed
            )
            and (robot.n_joints == 6 or robot.posture_gain == 0.0)
            and robot.n_joints >= 6
        )

    def _steady(self) -> bool:
        """Whether the controller is in the steady state the fused tick runs."""
        m = self.manip
        est = self._inner
        check = m.lag_check
        checking = check is not None and not check.done and not check.failed
        # RLS from its first update on; the probe from its second tick on (see FusedState.load)
        ready = est._reference is not None if self._rls else est.ready or est._start is not None
        failed = m.monitor.failed is not None  # holding still for good (the estimator waits)
        return bool(
            (
                (checking and not self._lag_verdict_or_end(check._tick))  # type: ignore[union-attr]
                or ((check is None or (check.done and not check.failed)) and ready)
                or failed
            )
            and not m._retracing
            and m._last_wrench is not None
            and m.bound._last_pose is not None
            and m.monitor._last_pose is not None
            and m.energy._last is not None
            and (m.trail._trail or m.trail._start is not None)
            and math.isfinite(m.bound.value)
        )

    def _lag_verdict_or_end(self, k: int) -> bool:
        """Whether the lag check's tick k is its verdict's or the one it ends on (readable)."""
        c = self.constants
        return bool(k == c[C_LAG_HOLD] or k > c[C_LAG_HOLD] + c[C_LAG_MOVE] + c[C_LAG_SETTLE])

    def _probe_ends(self) -> bool:
        """Whether this tick closes the probe's last leg (the way back along the sixth axis)."""
        ints = self.state.ints
        return bool(
            ints[I_PROBE_AXIS] == 5
            and ints[I_PROBE_OUTWARD] == 0
            and ints[I_PROBE_TICK] >= ints[I_PROBE_OUT_TICKS]
        )

    def load(self) -> None:
        """Take the state over from the readable parts."""
        self.state.load(self.manip)
        self.active = True
        if self.state.rls_loaded:  # the filter works on the arrays (its uncertainty stays current)
            self._inner.filter.P = self.state.mats[M_P]
            self._inner.filter.theta = self.state.mats[M_THETA]

    def _publish(self, K: np.ndarray) -> None:
        """Keep what the readable parts show in public current while the arrays hold the state:
        the energy, the bound, α̂, K̂ and the estimator's counters."""
        m, F, ints = self.manip, self.state.F, self.state.ints
        est = self._inner
        m.energy.energy = F.item(F_ENERGY)
        m.bound.value = F.item(F_VALUE)
        m.alpha = F.item(F_ALPHA)
        if self.state.probe_loaded:  # its progress
            est._axis = ints.item(I_PROBE_AXIS)
        if not self.state.rls_loaded:  # a probe's K̂ is fixed; no RLS state before its first update
            return
        est._K = K
        est._updates = ints.item(I_UPDATES)
        est._explore_until = ints.item(I_EXPLORE_UNTIL)
        est._residual = F.item(F_RESIDUAL)
        est.changes = ints.item(I_CHANGES)
        est._excitation_level = F.item(F_EXC_LEVEL)

    def store(self) -> None:
        """Hand the state back to the readable parts."""
        if self.active:
            self.state.store(self.manip)
            self.active = False

    def step(self, q: Any, wrench: Any) -> StepResult | None:
        """This tick, fused; ``None`` if it belongs to the readable path."""
        m = self.manip
        if m.planner is not self._planner or m.estimator is not self._estimator:
            self.store()  # the controller's parts were replaced: only the readable tick knows
            return None
        if not self.active:
            if not self._steady():
                return None
            self.load()
        n = self._n
        if not (
            type(q) is np.ndarray
            and (q.dtype is _FLOAT64 or q.dtype == _FLOAT64)
            and q.shape == (n,)
            and (q_flags := q.flags).c_contiguous
            and q_flags.writeable
            and type(wrench) is np.ndarray
            and (wrench.dtype is _FLOAT64 or wrench.dtype == _FLOAT64)
            and wrench.shape == (6,)
            and (w_flags := wrench.flags).c_contiguous
            and w_flags.writeable
        ):
            # A float64 array of the right shape that is read-only (a message buffer) or
            # strided (a column of a log) is another numba type: copied, not compiled for.
            q, wrench = _tick_array(q, n), _tick_array(wrench, 6)
            if q is None or wrench is None:  # anything else: the readable tick validates it
                self.store()
                return None
        s = self.state
        ints = s.ints
        lag_tick = ints.item(I_LAG_TICK)
        if lag_tick >= 0 and self._lag_verdict_or_end(lag_tick):
            self.store()  # the lag check's verdict, or its end: the readable tick
            return None
        if s.probe_loaded and self._probe_ends():
            self.store()  # the probe's last tick fits K̂: the readable tick
            return None
        J = pin.computeFrameJacobian(
            self._model, self._data, q, self._frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        placement = pin.updateFramePlacement(self._model, self._data, self._frame)
        R, p = placement.rotation, placement.translation
        out, flags, c = self._out, self._flags, self.constants
        qdot = np.zeros(n)
        if ints.item(I_FAILED):
            return self._hold_failed(q, R, p, wrench)
        if lag_tick >= 0:
            return self._lag_check(q, R, p, J, wrench, qdot)
        if s.probe_loaded:
            return self._probe(q, R, p, J, wrench, qdot)
        warm = ints.item(I_UPDATES) >= self._warmup  # the estimate was ready before this tick
        wrapper = self._wrapper
        layers = self._layers
        if (
            warm
            and (self._native is not None or self._osqp is not None)
            and (wrapper is None or not wrapper.intervening)
            and (not layers or self._see_through())
        ):
            code, done, alpha, task_error, limit_value, flat, slack, message, seconds = (
                self._one_call(q, R, p, J, wrench, qdot, bool(layers))
            )
            if code == ADVANCE_READABLE:
                self.store()
                return None
            if code >= ADVANCE_BAD_READING:
                K = self._seen[0].copy() if layers else s.mats[M_K].copy()
                return self._bad_reading(code, wrench, K)
            if layers:  # as the two calls below: the wrappers count the update, show K̂
                self._publish(s.mats[M_K].copy())
                for layer in layers:
                    layer.updates += 1
                K = np.array(self.manip.estimator.stiffness, dtype=float)
            else:
                K = s.mats[M_K].copy()
                self._publish(K)
            rows = out.copy()  # one copy for the twist, w⁺, the wrench planned on, the error
            w_plan = rows[5]
            context = self._context(R, p, K, w_plan, alpha, task_error)
            if code == ADVANCE_GOAL:
                return self._goal(context)
            tick = _LazyTick(flat, n, rows[6], w_plan, alpha, limit_value, self._qp)
            return self._conclude(done, slack, True, message, qdot, tick, seconds, context, rows)
        if warm and not self._layers:
            arrays = (c, self._qp, self._arm_rows, out, flags, self._seen)
            answer = advance(q, R, p, J, wrench, *s.arrays, *arrays, False)[:7]
            if answer[0] == ADVANCE_READABLE:
                self.store()
                return None
            if answer[0] >= ADVANCE_BAD_READING:
                return self._bad_reading(answer[0], wrench, s.mats[M_K].copy())
            K = s.mats[M_K].copy()
            self._publish(K)
        else:  # K̂ as the wrappers show it, before and after the update (as the readable tick)
            estimator = self.manip.estimator
            K_lag = (
                np.ascontiguousarray(estimator.stiffness, dtype=float)
                if self._layers
                else s.mats[M_K].copy()
            )
            code, budget = measure(q, R, p, wrench, K_lag, *s.arrays, c, out, flags)
            if code == ADVANCE_READABLE:
                self.store()
                return None
            if code >= ADVANCE_BAD_READING:
                return self._bad_reading(code, wrench, K_lag)
            self._publish(s.mats[M_K].copy())
            if warm:  # the readable tick calls the wrappers' update() only once it is ready
                for layer in self._layers:
                    layer.updates += 1
            K = np.array(estimator.stiffness, dtype=float)
            if s.ints[I_UPDATES] < c[C_WARMUP]:  # still warming up: excite in place
                return self._warm_up(q, R, p, J, wrench, budget, K, flags)
            state = s.arrays[:5]  # F, ints, vecs, mats, poses
            answer = plan(q, R, p, J, K, budget, *state, c, self._qp, self._arm_rows, out, flags)
        code, budget, alpha, task_error, limit_value, k, flat = answer
        w_plan = out[0].copy()
        context = self._context(R, p, K, w_plan, alpha, task_error)
        if code == ADVANCE_GOAL:
            return self._goal(context)
        tick = _LazyTick(flat, n, out[1].copy(), w_plan, alpha, limit_value, self._qp)
        message = ""
        if self._daqp and wrapper is None:
            P_y, q_y, rows, up, low, d = daqp_views(flat, n, 1 + N_TWIST + n, k)
            start = time.perf_counter()
            try:
                x, _, flag, _ = _daqp.solve(P_y, q_y, rows, up, low)
            except Exception as exc:  # never let a backend error reach the control loop
                x, flag, message = None, 0, f"daqp raised {exc!r}"
            solve_time = time.perf_counter() - start
            if x is not None and flag < 1:
                message = f"daqp exit flag {flag}"
            x_answer = x / d if x is not None and flag >= 1 else _NAN7
            raw, status, slack, active = True, S_OPTIMAL, 0.0, False
        else:
            outcome: SolveOutcome = self._solver.solve(tick.problem)
            x_answer = np.append(outcome.twist, 0.0)
            raw = False
            status = _SOLVE_STATUS[outcome.status]
            slack, active = float(outcome.slack), bool(outcome.limit_active)
            message, solve_time = outcome.message, outcome.solve_time
        done, slack = finish(
            raw,
            x_answer,
            status,
            slack,
            active,
            flat,
            limit_value,
            self._gamma,
            q,
            J,
            self._arm_rows,
            c,
            budget,
            bool(flags[G_EXPLORING]),
            K,
            w_plan,
            s.rings,
            s.meta,
            out,
            qdot,
            self._notes,
        )
        return self._conclude(done, slack, raw, message, qdot, tick, solve_time, context)

    def _see_through(self) -> bool:
        """The K̂ the estimator's pass-through wrappers show, for :func:`advance`, into
        ``_seen``: what they show now (before this tick's update), and the map A K̂ B + C they
        apply once they have counted it (``linear_view``, composed innermost first); False
        (nothing written) if one cannot say."""
        A, B, C = _EYE6, _EYE6, _ZEROS66
        for layer in reversed(self._layers):
            view = getattr(layer, "linear_view", None)
            mapping = None if view is None else view(layer.updates + 1)
            if mapping is None:
                return False
            A_l, B_l, C_l = mapping
            A, B, C = A_l @ A, B @ B_l, A_l @ C @ B_l + C_l
        seen = self._seen
        seen[0] = self.manip.estimator.stiffness
        seen[1], seen[2], seen[3] = A, B, C
        return True

    def _one_call(
        self,
        q: np.ndarray,
        R: np.ndarray,
        p: np.ndarray,
        J: np.ndarray,
        wrench: np.ndarray,
        qdot: np.ndarray,
        mapped: bool,
    ) -> tuple[int, int, float, float, float, np.ndarray, float, str, float]:
        """The tick after the kinematics as one compiled call, with DAQP's C solve
        (:func:`advance_daqp`) or the OSQP workspace's (:func:`advance_osqp`), and the K̂ the
        wrappers show if ``mapped`` (:meth:`_see_through`): (advance's code, finish's code,
        α̂, task error, limit value, flat, slack, the solver's message, its own time [s]); the
        last two only with ``ADVANCE_OK``."""
        s, c = self.state, self.constants
        if self._native is not None:
            assert self._packed is not None
            packed = self._packed
            code, done, _, alpha, task_error, limit_value, _, flat, slack, flag, seconds = (
                advance_daqp_packed(daqp_native.ADDRESS, q, R, p, J, wrench, qdot, mapped, packed)
            )
            message = f"daqp exit flag {flag}" if flag < 1 else ""
            return code, done, alpha, task_error, limit_value, flat, slack, message, seconds
        assert self._osqp is not None
        head = (q, R, p, J, wrench, *s.arrays, c, self._qp, self._arm_rows, self._out)
        tail = (self._flags, qdot, self._notes)
        solver, fill = self._osqp_buffers()
        code, done, _, alpha, task_error, limit_value, _, flat, slack = advance_osqp(
            *head, *tail, solver, fill, self._osqp_report, self._seen, mapped
        )
        if code != ADVANCE_OK:
            return code, done, alpha, task_error, limit_value, flat, slack, "", 0.0
        report = self._osqp_report
        if report[O_POLISHED] >= 0.0:
            self._osqp.polished = bool(report[O_POLISHED])
        message, seconds = self._osqp_message(), float(report[O_SECONDS])
        return code, done, alpha, task_error, limit_value, flat, slack, message, seconds

    def _osqp_buffers(self) -> tuple[tuple[Any, ...], tuple[np.ndarray, ...]]:
        """The OSQP workspace's arrays for :func:`advance_osqp` (its patterns shaped for this
        robot's rows first: a workspace that had another number sets up afresh)."""
        ws = self._osqp
        assert ws is not None
        rows = 1 + N_TWIST + self._n
        if ws._n_rows != rows:
            ws._shape(rows)
        native = ws.native
        if not self._osqp_arrays or self._osqp_arrays[0] is not native:
            assert native is not None
            info_warm = np.zeros(1, dtype=osqp_native.INFO)
            solver = (
                native.handle,
                native.csc,
                native.settings,
                native.last_Px,
                native.bounds,
                native.x,
                native.y,
                native.info,
                info_warm,
            )
            P_rows = np.ascontiguousarray(ws._P_rows, dtype=np.int64)
            P_cols = np.ascontiguousarray(ws._P_cols, dtype=np.int64)
            fill = (ws._A_dense, ws._l, ws._u, P_rows, P_cols)
            self._osqp_arrays = (native, solver, fill)
        return self._osqp_arrays[1], self._osqp_arrays[2]

    def _osqp_message(self) -> str:
        """The message ``OsqpWorkspace.solve`` gives the outcome :func:`advance_osqp` reports."""
        r = self._osqp_report
        infos = self._osqp_arrays[1]
        warm_info = infos[8] if r[O_RETRIED] else infos[7]
        warm = _osqp_outcome_message(
            r[O_W_KIND], r[O_W_CODE], r[O_W_VERDICT], r[O_W_WHY], r[O_W_VIOLATION],
            r[O_W_EXCESS], r[O_W_SCALE], warm_info,
        )  # fmt: skip
        if not r[O_RETRIED]:
            return warm
        retry = _osqp_outcome_message(
            r[O_R_KIND], r[O_R_CODE], r[O_R_VERDICT], r[O_R_WHY], r[O_R_VIOLATION],
            r[O_R_EXCESS], r[O_R_SCALE], infos[7],
        )  # fmt: skip
        return retry or f"warm start failed ({warm}); solved cold"

    def _context(
        self,
        R: np.ndarray,
        p: np.ndarray,
        K: np.ndarray,
        w_plan: np.ndarray,
        alpha: float,
        task_error: float,
    ) -> _Context:
        """After the plan: α̂ published, the trail and the atlas (Algorithm 2) updated; what
        every result of this tick reports."""
        m, F, flags = self.manip, self.state.F, self._flags
        alpha = float(alpha)
        m.alpha = alpha
        trail, classify = flags.item(G_TRAIL), flags.item(G_CLASSIFY)
        if trail or classify:
            pose = pin.SE3(R.copy(), p.copy())
            if trail:
                m.trail._trail.append(pose)
            if classify:
                m.atlas.submit(pose, K, w_plan)
        atlas = m.atlas
        if not classify:
            atlas.advance()  # Algorithm 2 one slice a tick, as the readable tick does
        region = atlas.active_so_far
        w_max = self._w_max
        return _Context(
            K,
            w_plan,
            region.constraint if region is not None else None,
            alpha,
            F.item(F_READING_NORM) / w_max,
            F.item(F_VALUE) / w_max,
            float(task_error),
        )

    def _goal(self, t: _Context) -> StepResult:
        self._commit_still()
        return _FusedResult(
            np.zeros(self._n),
            np.zeros(6),
            Status.GOAL_REACHED,
            t.w_plan,
            t.K.copy(),
            t.constraint,
            alpha=t.alpha,
            wrench_ratio=t.ratio,
            wrench_bound=t.bound,
            task_error=t.task_error,
        )

    def _conclude(
        self,
        done: int,
        slack: float,
        raw: bool,
        message: str,
        qdot: np.ndarray,
        tick: _LazyTick,
        solve_time: float,
        t: _Context,
        rows: np.ndarray | None = None,
    ) -> StepResult:
        """The tick's result from :func:`finish`'s code and notes; ``rows``, a copy of the
        outputs finish wrote (else copied here)."""
        why, violation, excess, solve_scale, budget_scale, plan_scale = self._notes.tolist()
        if raw and why:
            reason = (
                f"answer violated constraints by {violation:.3g}"
                if why == 1.0
                else f"answer needs {excess:.3g} N more slack than standing still"
            )
            message = f"{reason}; scaled by {solve_scale:.3g}"
        elif raw and done == T_SOLVER_FAILURE and not message:
            message = "solver returned no finite solution"
        if done in (T_SOLVER_FAILURE, T_NON_FINITE):
            self._commit_still()
            failed = done == T_SOLVER_FAILURE
            return _FusedResult(
                np.zeros(self._n),
                np.zeros(6),
                Status.HOLD_SOLVER_FAILURE,
                t.w_plan if failed else np.zeros(6),
                t.K.copy(),
                t.constraint,
                tick,  # type: ignore[arg-type]  # read back as a TickQP (_FusedResult.problem)
                solve_time,
                t.alpha,
                t.ratio,
                t.bound,
                t.task_error,
                message=(message or "solver failed: holding still")
                if failed
                else ("non-finite command"),
            )
        if budget_scale:
            message = message or f"twist scaled by {budget_scale:.6g} into the safety budget"
        if plan_scale:
            message = message or f"achieved twist scaled by {plan_scale:.3g} to respect the limit"
        if rows is None:
            twist, predicted = self._out[0].copy(), self._out[1].copy()
        else:
            twist, predicted = rows[0], rows[1]
        return _FusedResult.of(
            qdot,
            twist,
            _STATUSES[done],
            predicted,
            t.K.copy(),
            t.constraint,
            tick,
            solve_time,
            t.alpha,
            t.ratio,
            t.bound,
            t.task_error,
            slack,
            message,
        )

    def _lag_check(
        self,
        q: np.ndarray,
        R: np.ndarray,
        p: np.ndarray,
        J: np.ndarray,
        wrench: np.ndarray,
        qdot: np.ndarray,
    ) -> StepResult | None:
        """A tick of the start-up lag check: :func:`measure` (no estimator update), then
        :func:`lag_check`; the probing status. K̂ is read once, as the readable tick reads it."""
        m, s, c, flags = self.manip, self.state, self.constants, self._flags
        K = np.array(m.estimator.stiffness, dtype=float) if self._layers else s.mats[M_K].copy()
        code, budget = measure(q, R, p, wrench, K, *s.arrays, c, self._out, flags)
        if code == ADVANCE_READABLE:
            self.store()
            return None
        if code >= ADVANCE_BAD_READING:
            return self._bad_reading(code, wrench, K)
        lag_check(
            q,
            J,
            wrench,
            budget,
            s.ints,
            s.vecs,
            s.rings,
            s.meta,
            c,
            self._arm_rows,
            self._out,
            qdot,
        )
        self._publish(K)
        if flags[G_TRAIL]:
            m.trail._trail.append(pin.SE3(R.copy(), p.copy()))
        w_max = c[C_W_MAX]
        return _FusedResult(
            qdot,
            self._out[0].copy(),
            Status.PROBING,
            wrench.copy(),
            K,
            alpha=m.alpha,
            wrench_ratio=s.F[F_READING_NORM] / w_max,
            wrench_bound=s.F[F_VALUE] / w_max,
        )

    def _bad_reading(self, code: int, wrench: np.ndarray, K: np.ndarray) -> StepResult:
        """A tick whose reading :func:`measure` could not use (the bound and the monitor moved
        on without it): hold still, with SafeManipulator._measure's message (or raise it, with
        ``guard.raise_on_bad_input``). ``K``: K̂ as the tick read it."""
        m, s = self.manip, self.state
        guard = m.config.guard
        if code == ADVANCE_SPIKE:
            last = s.vecs[V_LAST_WRENCH]
            force = float(np.linalg.norm(wrench[:3] - last[:3]))
            moment = float(np.linalg.norm(wrench[3:] - last[3:]))
            message = (
                f"`wrench` jumped by {force:.3g} N, {moment:.3g} N·m in one tick "
                f"(limit {guard.max_wrench_jump:g} N): a spike, holding still"
            )
        else:
            message = (
                f"`wrench` is not a finite (6,) vector within the sensor range "
                f"±{guard.sensor_range:g}: holding still"
            )
        self._publish(s.mats[M_K].copy())
        if guard.raise_on_bad_input:
            raise BadMeasurementError(message)
        self._commit_still()
        return _FusedResult(
            np.zeros(self._n),
            np.zeros(6),
            Status.HOLD_BAD_MEASUREMENT,
            np.zeros(6),
            K,
            alpha=m.alpha,
            wrench_ratio=np.nan,
            wrench_bound=s.F.item(F_VALUE) / self.constants.item(C_W_MAX),
            message=message,
        )

    def _hold_failed(
        self, q: np.ndarray, R: np.ndarray, p: np.ndarray, wrench: np.ndarray
    ) -> StepResult | None:
        """A tick after an assumption failed: :func:`measure` (the bound distrusted, no
        estimator update), then hold still with the monitor's message."""
        m, s, c = self.manip, self.state, self.constants
        K = np.array(m.estimator.stiffness, dtype=float) if self._layers else s.mats[M_K].copy()
        code, _ = measure(q, R, p, wrench, K, *s.arrays, c, self._out, self._flags)
        if code == ADVANCE_READABLE:
            self.store()
            return None
        if code >= ADVANCE_BAD_READING:
            return self._bad_reading(code, wrench, K)
        self._publish(K)
        self._commit_still()
        w_max = c[C_W_MAX]
        return _FusedResult(
            np.zeros(self._n),
            np.zeros(6),
            Status.ASSUMPTION_FAILED,
            np.zeros(6),
            K,
            alpha=m.alpha,
            wrench_ratio=s.F[F_READING_NORM] / w_max,
            wrench_bound=s.F[F_BOUND_SEEN] / w_max,
            message=m.monitor.message,
        )

    def _probe(
        self,
        q: np.ndarray,
        R: np.ndarray,
        p: np.ndarray,
        J: np.ndarray,
        wrench: np.ndarray,
        qdot: np.ndarray,
    ) -> StepResult | None:
        """A tick of the paper's probe: :func:`measure` (no estimator update), then
        :func:`probe`; the probing status. K̂ is read before and after the probe's step, as the
        readable tick reads it (through the wrappers, if any)."""
        m, s, c, flags = self.manip, self.state, self.constants, self._flags
        K = np.array(m.estimator.stiffness, dtype=float) if self._layers else s.mats[M_K].copy()
        code, budget = measure(q, R, p, wrench, K, *s.arrays, c, self._out, flags)
        if code == ADVANCE_READABLE:
            self.store()
            return None
        if code >= ADVANCE_BAD_READING:
            return self._bad_reading(code, wrench, K)
        task_error = probe(
            q,
            R,
            p,
            J,
            wrench,
            budget,
            s.F,
            s.ints,
            s.vecs,
            s.poses,
            s.rings,
            s.meta,
            s.sums,
            c,
            self._arm_rows,
            self._out,
            qdot,
        )
        self._publish(K)
        if self._layers:
            K = np.array(m.estimator.stiffness, dtype=float)
        if flags[G_TRAIL]:
            m.trail._trail.append(pin.SE3(R.copy(), p.copy()))
        w_max = c[C_W_MAX]
        return _FusedResult(
            qdot,
            self._out[0].copy(),
            Status.PROBING,
            wrench.copy(),
            K,
            alpha=m.alpha,
            wrench_ratio=s.F[F_READING_NORM] / w_max,
            wrench_bound=s.F[F_VALUE] / w_max,
            task_error=task_error,
        )

    def _warm_up(
        self,
        q: np.ndarray,
        R: np.ndarray,
        p: np.ndarray,
        J: np.ndarray,
        wrench: np.ndarray,
        budget: float,
        K: np.ndarray,
        flags: np.ndarray,
    ) -> StepResult:
        """A warm-up tick after :func:`measure` (:func:`warm_up`): the probing status."""
        m, s, c = self.manip, self.state, self.constants
        if flags[G_TRAIL]:
            m.trail._trail.append(pin.SE3(R.copy(), p.copy()))
        qdot = np.zeros(self._n)
        task_error = warm_up(
            q,
            R,
            p,
            J,
            wrench,
            budget,
            s.F,
            s.ints,
            s.vecs,
            s.mats,
            s.poses,
            s.rings,
            s.meta,
            c,
            self._arm_rows,
            self._out,
            qdot,
        )
        w_max = c[C_W_MAX]
        return _FusedResult(
            qdot,
            self._out[0].copy(),
            Status.PROBING,
            wrench.copy(),
            K,
            alpha=m.alpha,
            wrench_ratio=s.F[F_READING_NORM] / w_max,
            wrench_bound=s.F[F_VALUE] / w_max,
            task_error=task_error,
        )

    def _commit_still(self) -> None:
        """WrenchBound.commit(0) on the arrays (a tick that holds still)."""
        if self.constants[C_LATENCY] > 0.0:
            _push(self.state.rings[R_PENDING], self.state.meta, R_PENDING, np.zeros(1))


_STATUSES = {
    T_NORMAL: Status.NORMAL,
    T_EXPLORING: Status.EXPLORING,
    T_LIMIT: Status.LIMIT_ACTIVE,
    T_RECOVERING: Status.RECOVERING,
}

_NAN7 = np.full(N_VARS, np.nan)  # (writeable: a read-only array is another numba type)
# Arrays numpy makes share this dtype object (the fast identity test); an unpickled array (from
# another process, Dask, a file) has an equal copy of it, which the equality test accepts.
_FLOAT64 = np.dtype(np.float64)


def _osqp_outcome_message(
    kind: float,
    code: float,
    verdict: float,
    why: float,
    violation: float,
    excess: float,
    scale: float,
    info: np.ndarray,
) -> str:
    """``OsqpWorkspace._solve``'s message for one solve :func:`advance_osqp` reported."""
    if kind == K_C_ERROR:
        return f"osqp's C API failed (code {int(code)})"
    if kind == K_STATUS:
        status = bytes(info[0]["status"]).split(b"\0")[0].decode(errors="replace")
        return f"osqp status: {status}"
    message = ""
    if verdict != S_OPTIMAL and why:
        reason = (
            f"answer violated constraints by {violation:.3g}"
            if why == 1.0
            else f"answer needs {excess:.3g} N more slack than standing still"
        )
        message = f"{reason}; scaled by {scale:.3g}"
    elif verdict == S_FAILED:
        message = "solver returned no finite solution"
    if code != 1:
        message = message or "osqp: polishing failed, ADMM answer used"
    return message


#: The configurations whose kernels this process has prepared (FusedTick._prepare_kernels).
_PREPARED: set[tuple[bool, ...]] = set()

_EYE6 = np.eye(6)
_ZEROS66 = np.zeros((6, 6))
for _constant in (_EYE6, _ZEROS66):
    _constant.setflags(write=False)


def _tick_array(x: Any, size: int) -> np.ndarray | None:
    """``x`` as the kernels take it, a writable C-contiguous copy, if it is a float64 array of
    shape (size,); else None."""
    if type(x) is np.ndarray and x.dtype == _FLOAT64 and x.shape == (size,):
        return np.array(x)
    return None


class _Context(NamedTuple):
    """What every result of a planned tick reports (:meth:`FusedTick._context`)."""

    K: np.ndarray
    w_plan: np.ndarray
    constraint: Any
    alpha: float
    ratio: float
    bound: float
    task_error: float


class _LazyTick:
    """The tick's ``TickQP``, built from :func:`plan`'s flat array on first use (a solver
    wrapper, a recorder or the user asking for ``StepResult.problem``)."""

    __slots__ = ("_flat", "_n", "_tick", "alpha", "error", "limit_value", "qp", "wrench")

    def __init__(
        self,
        flat: np.ndarray,
        n: int,
        error: np.ndarray,
        wrench: np.ndarray,
        alpha: float,
        limit_value: float,
        qp: np.ndarray,
    ) -> None:
        self._flat, self._n, self.error, self.wrench = flat, n, error, wrench
        self.alpha, self.limit_value, self.qp = alpha, limit_value, qp
        self._tick: TickQP | None = None

    @property
    def problem(self) -> TickQP:
        if self._tick is None:
            n, qp, alpha = self._n, self.qp, self.alpha
            _, P, A, q_cost, lower, upper, lb, ub = qp_views(self._flat, n, 1 + N_TWIST + n)
            self._tick = TickQP(
                P,
                q_cost,
                Rows(A, lower, upper),
                lb,
                ub,
                alpha=float(alpha if math.isfinite(alpha) and alpha > 0.0 else DEFAULT_ALPHA),
                pose_error=self.error,
                wrench=self.wrench,
                wrench_limit=float(qp[8]),
                limit_value=float(self.limit_value),
                limit_row=A[0, :N_TWIST],
                wrench_rate=A[1 : 1 + N_TWIST, :N_TWIST],
                trust=float(qp[12]),
                gamma=float(qp[11]),
                part_rows={
                    "wrench_limit": slice(0, 1),
                    "trust_region": slice(1, 1 + N_TWIST),
                    "joint_limits": slice(1 + N_TWIST, 1 + N_TWIST + n),
                },
            )
        return self._tick


class _FusedResult(StepResult):
    """A :class:`StepResult` whose ``problem`` (the tick's ``TickQP``) is built when read."""

    @classmethod
    def of(
        cls,
        qdot: np.ndarray,
        twist: np.ndarray,
        status: Status,
        predicted_wrench: np.ndarray,
        stiffness: np.ndarray,
        constraint: Any,
        problem: Any,
        solve_time: float,
        alpha: float,
        wrench_ratio: float,
        wrench_bound: float,
        task_error: float,
        slack: float,
        message: str,
    ) -> _FusedResult:
        """The result with every field given, its attributes set in one dict update (the
        dataclass' ``__init__`` costs ~2 µs a tick on the fused path). ``StepResult`` has no
        ``__post_init__``; ``test_the_fused_result_is_a_step_result`` keeps the two in step."""
        result = cls.__new__(cls)
        result.__dict__.update(
            qdot=qdot,
            twist=twist,
            status=status,
            predicted_wrench=predicted_wrench,
            stiffness=stiffness,
            constraint=constraint,
            _problem=problem,
            solve_time=solve_time,
            alpha=alpha,
            wrench_ratio=wrench_ratio,
            wrench_bound=wrench_bound,
            task_error=task_error,
            slack=slack,
            message=message,
        )
        return result

    @property  # type: ignore[override]
    def problem(self) -> TickQP | None:
        value = self.__dict__.get("_problem")
        return value.problem if isinstance(value, _LazyTick) else value

    @problem.setter
    def problem(self, value: Any) -> None:
        self.__dict__["_problem"] = value


def _lag_averages(lag: Any) -> tuple[Any, Any, Any]:
    return lag._sensor, lag._pose, lag._wrench


def _rls_averages(est: RecursiveLeastSquares) -> tuple[Any, Any, Any]:
    return _filter_averages(est._filters)


def _filter_averages(f: Any) -> tuple[Any, Any, Any]:
    """An estimator's ``_Filters``: its moving averages (sensor, pose, wrench)."""
    return f._sensor, f._pose, f._wrench
